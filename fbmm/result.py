"""Simulation results: time series, the inputs that produced them, ``.npz`` + JSON files."""

from __future__ import annotations

import json
import math
import os
import threading
import zipfile
import zlib
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from fbmm.errors import ResultFileError
from fbmm.files import atomic_write, check_size, output_file
from fbmm.robot import Robot
from fbmm.run_metrics import run_metrics

__all__ = ["Result", "LazySeries", "load_result", "SCHEMA", "MAX_SERIES_BYTES", "MAX_META_BYTES", "json_default"]

#: Schema of saved results; :func:`load_result` refuses other versions.
SCHEMA = "fbmm-result/1"


class Result:
    """Time series of one run (rows = recorded samples, ``t`` from 0 to the duration inclusive).

    Attributes:
        arrays: every series by name; the main ones are also attributes: ``t`` [s], ``q`` (N, nq),
            ``v`` (N, nv), ``tau`` (N, nv) applied actuation, ``ee_position`` / ``ee_velocity`` (N, 3),
            ``contact_normal_force`` (N,) [N], ``contact_friction`` (N, 3) [N], ``contact_force`` (N, 3)
            (total surface force on the EE), ``ee_force_sensor`` (N, 3) (the first surface's normal force plus
            the AVEE force of the same step, noise-free: not what the sensor reads, which adds friction and the
            AVEE force one step late, over every surface the EE touches). Per surface
            ``contact.<name>.<channel>`` (``normal_force``, ``penetration``, ``friction``, ``force``, ``sticking``,
            ``in_contact``); passive-element channels are
            ``force.<element>.<channel>``, actuator forces ``active.<name>``, controller signals ``info.<key>``
            (see :mod:`fbmm.core.recorder`). ``meta["aliases"]`` maps the 0.1 names to channels (same arrays, saved
            once).
        meta: JSON-serialisable inputs: robot name, parameters and URDF text, dt, duration, controller
            description, scenario (when run through ``sims``), status.
    """

    def __init__(self, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any], *,
                 robot: Robot | None = None) -> None:
        self.arrays: Mapping[str, np.ndarray]
        if isinstance(arrays, LazySeries):  # a loaded result: read on use, read-only already
            self.arrays = arrays
        else:
            self.arrays = {k: np.asarray(v) for k, v in arrays.items()}
            for arr in self.arrays.values():
                arr.setflags(write=False)
        self.meta = dict(meta)
        self._robot = robot  # the robot of the run that made this result (not saved; see robot())
        #: The folder of the file it was loaded from (None for a result computed here): its robot's meshes may be
        #: read from there (:meth:`robot`).
        self.folder: Path | None = None

    def __getstate__(self) -> dict[str, Any]:
        # Pickled as it is saved: the arrays and the metadata. The robot object stays behind (it holds native
        # caches that do not pickle); robot() rebuilds it from meta['urdf'] on the other side. A loaded result's
        # series are read now, so that the pickle holds them rather than a path.
        return {"arrays": dict(self.arrays), "meta": self.meta}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.arrays = state["arrays"]
        for arr in self.arrays.values():
            arr.setflags(write=False)
        self.meta = state["meta"]
        self._robot = None
        self.folder = None

    def __getattr__(self, name: str) -> np.ndarray:
        arrays = self.__dict__.get("arrays", {})
        if name in arrays:
            return arrays[name]
        raise AttributeError(f"Result has no series {name!r}; series: {sorted(arrays)}")

    def __len__(self) -> int:
        return len(self.arrays["t"])

    def series(self, prefix: str) -> dict[str, np.ndarray]:
        """All series whose name starts with ``prefix + '.'`` (prefix stripped)."""
        p = prefix + "."
        return {k[len(p):]: v for k, v in self.arrays.items() if k.startswith(p)}

    @property
    def active_force(self) -> np.ndarray:
        """The active force per sample [N]: ``Σ_i |F_i|`` over every point of every actuator (``active.*``).

        The one definition of "active force" that the metrics (peak, window) and the figures use: the total
        magnitude of force the vibration actuators exert. For a one-point actuator (AVEE, planar AVCB) it is
        ``|F|``; for the four-point spatial AVCB, the sum of the four magnitudes (a signed sum would let
        corners pushing against each other cancel).
        """
        act = self.series("active")
        total = np.zeros(len(self))
        for a in act.values():
            total += np.sum(np.abs(np.reshape(a, (len(self), -1))), axis=1)
        return total

    def added_actuators(self) -> list[dict[str, Any]]:
        """The point actuators the run had beside its robot's: ``name``, ``frames``, ``direction``, ``gate``.

        As :meth:`fbmm.Simulator.added_actuators` recorded them (``meta["added_actuators"]``). A result written
        before fbmm recorded them ran with the paper's AVEE actuator at the EE on its first surface whenever its
        actuators name ``"avee"`` (``fbmm.Simulator`` added it then): that one is described.

        Raises:
            ResultFileError: ``meta["added_actuators"]`` is not a list of such descriptions (an edited file).
        """
        meta = self.meta
        if "added_actuators" in meta:
            raw = meta["added_actuators"] or []
            if not isinstance(raw, list) or not all(isinstance(d, dict) and isinstance(d.get("name"), str)
                                                    for d in raw):
                raise ResultFileError("the result's meta['added_actuators'] is not a list of actuators (each a dict "
                                      "with a name, frames, direction and gate)")
            return [dict(d) for d in raw]
        surfaces = meta.get("surfaces") or []
        if "avee" in (meta.get("actuators") or []) and surfaces:
            return [{"name": "avee", "frames": [meta.get("ee_frame")], "direction": list(surfaces[0]["normal"]),
                     "gate": surfaces[0].get("name", "contact")}]
        return []

    def robot(self, mesh_dirs: Iterable[str | Path] = ()) -> Robot:
        """The :class:`fbmm.Robot` this result was computed with.

        For a result a simulator made in this process, the robot object it ran (so computing the metrics of a
        fresh run does not rebuild the model); for a loaded one, rebuilt from ``meta['urdf']``.

        A rebuilt robot's URDF goes through fbmm's own checks (:func:`fbmm.description.check_urdf`; yourdfpy's are
        skipped), and its meshes may come from the result's :attr:`folder` and ``mesh_dirs`` besides fbmm's and
        example-robot-data's (docs/design.md, "Trust model").

        Raises:
            ResultFileError: the result carries no URDF text, or its robot's metadata is malformed.
            ModelError: the URDF text is not a valid, physical robot.
        """
        if self._robot is not None:
            return self._robot
        urdf = self.meta.get("urdf")
        if not urdf:
            raise ResultFileError("the result carries no URDF text (meta['urdf']); its robot cannot be rebuilt")
        name, params = self.meta.get("robot", "robot"), self.meta.get("robot_params")
        ee_frame, root = self.meta.get("ee_frame", "ee"), self.meta.get("root")
        kinds: dict[str, tuple[Any, type | tuple[type, ...]]] = {
            "urdf": (urdf, str), "robot": (name, str), "robot_params": (params, (dict, type(None))),
            "ee_frame": (ee_frame, str), "root": (root, (str, type(None)))}
        for key, (value, kind) in kinds.items():
            if not isinstance(value, kind):
                raise ResultFileError(f"the result's meta[{key!r}] is a {type(value).__name__}, which is not what "
                                      "fbmm.Result.save writes; its robot cannot be rebuilt")
        if root not in (None, "free_flyer", "fixed"):
            raise ResultFileError(f"the result's meta['root'] = {root!r} is not 'free_flyer' or 'fixed'")
        return Robot(name, urdf, params=params, source=f"the URDF of result {name!r}", ee_frame=ee_frame, root=root,
                     validate=False, mesh_dirs=(*(() if self.folder is None else (self.folder,)), *mesh_dirs))

    @classmethod
    def concatenate(cls, parts: list[Result], *, overlap: bool = True) -> Result:
        """One result from runs that continued each other.

        With ``overlap`` (runs with their final sample, ``Simulator.run``'s default) each later part starts with
        the previous one's last sample, which is kept once; without (``final_sample=False`` runs) the parts tile
        time and are joined as they are. A channel missing from a part (a controller signal that appeared later)
        is zero there. The metadata is the first part's, with the total duration and the last part's status.
        """
        if not parts:
            raise ResultFileError("Result.concatenate needs at least one result")
        aliases = parts[0].meta.get("aliases") or {}
        names = [k for k in dict.fromkeys(k for p in parts for k in p.arrays) if k not in aliases]
        arrays: dict[str, np.ndarray] = {}
        for name in names:
            chunks = []
            for i, p in enumerate(parts):
                rows = slice(0, None) if i == 0 or not overlap else slice(1, None)
                if name in p.arrays:
                    chunks.append(p.arrays[name][rows])
                else:
                    like = next(q.arrays[name] for q in parts if name in q.arrays)
                    chunks.append(np.zeros((len(p), *like.shape[1:]), dtype=like.dtype)[rows])
            arrays[name] = np.concatenate(chunks)
        for alias, name in aliases.items():
            if name in arrays:
                arrays[alias] = arrays[name]
        meta = {**parts[0].meta, "duration": float(sum(p.meta.get("duration", 0.0) for p in parts)),
                "status": parts[-1].meta.get("status", "ok")}
        return cls(arrays, meta, robot=parts[0]._robot)

    def metrics(self, **kwargs: Any) -> dict[str, Any]:
        """The docs/design.md §7 metrics of this run (see :func:`fbmm.run_metrics.run_metrics`)."""
        return run_metrics(self, **kwargs)

    # ------------------------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write ``path`` (``.npz``, arrays) and ``path`` with ``.json`` (metadata), each atomically.

        The folder is created if need be; one that cannot be (a path under a file, no permission) is a
        :class:`~fbmm.errors.ParameterError` about ``path`` (:func:`fbmm.files.output_folder`).

        The ``.npz`` is stored without compression: the float64 series of a run compress by only about a quarter
        (5.6 MB instead of 7.4 MB for a 10 s spatial run), and compressing them took 20 times as long as writing.
        """
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(".npz")
        output_file(path, "path")
        meta = {"schema": SCHEMA, **self.meta}
        aliases = self.meta.get("aliases") or {}
        stored = {k: v for k, v in self.arrays.items() if not (k in aliases and aliases[k] in self.arrays)}
        atomic_write(path, lambda f: np.savez(f, **stored))  # type: ignore[arg-type]
        atomic_write(path.with_suffix(".json"), json.dumps(meta, indent=2, default=json_default))
        return path

    def __repr__(self) -> str:
        t = self.arrays.get("t", np.zeros(1))
        return f"Result({self.meta.get('robot', '?')!r}, {len(t)} samples, t = 0..{t[-1]:g} s)"


def json_default(obj: Any) -> Any:
    """``json.dumps`` hook for numpy arrays and scalars and paths (used for every JSON fbmm writes)."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


#: The first bytes of a zip archive (``.npz`` files are zip archives of ``.npy`` members); an empty archive's too.
_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")
#: Largest series :func:`load_result` reads [bytes]: what a member's ``.npy`` header claims (its shape times its
#: item size) is checked against this before anything is allocated. 1 GiB: the largest series a run records
#: (``fbmm.simulator.MAX_RECORDS`` = 2e6 samples of 17 coordinates of 8 bytes) is 0.27 GB.
MAX_SERIES_BYTES = 2**30
#: Largest metadata file (``.json``) :func:`load_result` reads [bytes]: 64 MiB (a run's is a few hundred kB, its
#: URDF text included).
MAX_META_BYTES = 64 * 2**20
#: Largest ``.npy`` header read [bytes] (numpy's own default; fbmm's are 128 bytes).
_MAX_HEADER_BYTES = 10_000
#: The kinds of numbers a result's series hold: booleans, integers, unsigned integers, floats, complex numbers.
_NUMBER_KINDS = "biufc"


class _Member:
    """What the central directory and the ``.npy`` header of one member say: checked, not yet read."""

    __slots__ = ("info", "dtype", "shape", "fortran", "offset", "nbytes")

    def __init__(self, info: zipfile.ZipInfo, dtype: np.dtype, shape: tuple[int, ...], fortran: bool,
                 offset: int, nbytes: int) -> None:
        self.info, self.dtype, self.shape, self.fortran, self.offset, self.nbytes = (info, dtype, shape, fortran,
                                                                                     offset, nbytes)


class LazySeries(Mapping[str, np.ndarray]):
    """The series of a loaded result: each read from the ``.npz`` the first time it is used, then kept.

    :func:`load_result` checks every member's header when the file is opened (names, dtypes, what the sizes claim,
    :data:`MAX_SERIES_BYTES`) and reads a member's numbers only on access, so a replay of a large result reads
    only ``t``, ``q`` and the few series it draws. The arrays are read-only. Reading a member whose bytes are
    corrupted, or after the file was replaced, raises :class:`~fbmm.errors.ResultFileError`.
    """

    def __init__(self, path: Path, members: dict[str, _Member], aliases: Mapping[str, str], stamp: tuple[int, int]
                 ) -> None:
        self._path = path
        self._members = members
        self._aliases = {a: n for a, n in aliases.items() if n in members and a not in members}
        self._stamp = stamp
        self._read: dict[str, np.ndarray] = {}
        self._lock = threading.Lock()

    def __getitem__(self, key: str) -> np.ndarray:
        name = self._aliases.get(key, key)
        arr = self._read.get(name)
        if arr is not None:
            return arr
        if name not in self._members:
            raise KeyError(key)
        with self._lock:
            arr = self._read.get(name)
            if arr is None:
                arr = self._read[name] = self._load(name)
        return arr

    def __iter__(self) -> Iterator[str]:
        yield from self._members
        yield from self._aliases

    def __len__(self) -> int:
        return len(self._members) + len(self._aliases)

    def __contains__(self, key: object) -> bool:
        return key in self._members or key in self._aliases

    def loaded(self) -> list[str]:
        """The members read so far."""
        return list(self._read)

    def _load(self, name: str) -> np.ndarray:
        m = self._members[name]
        bad = f"{self._path.name} is not a readable fbmm result"
        try:
            st = self._path.stat()
        except OSError as exc:
            raise ResultFileError(f"{bad}: it cannot be read any more ({exc.strerror or exc})") from exc
        if (st.st_size, st.st_mtime_ns) != self._stamp:
            raise ResultFileError(f"{self._path.name} changed after it was loaded; load it again")
        try:
            with zipfile.ZipFile(self._path) as zf, zf.open(m.info) as fh:
                fh.read(m.offset)  # the header, checked when the file was loaded
                data = fh.read(m.nbytes)
                if len(data) != m.nbytes or fh.read(1):
                    raise ResultFileError(f"{bad}: its series {name!r} is shorter or longer than its header says")
        except ResultFileError:
            raise
        except (zipfile.BadZipFile, OSError, EOFError, ValueError, zlib.error) as exc:  # a bad CRC, a bad stream
            raise ResultFileError(f"{bad}: its series {name!r} is corrupted ({type(exc).__name__})") from exc
        arr = np.frombuffer(data, dtype=m.dtype)
        arr = arr.reshape(m.shape, order="F" if m.fortran else "C")
        arr.setflags(write=False)
        return arr


def _read_members(path: Path) -> tuple[dict[str, _Member], tuple[int, int]]:
    """The checked members of the ``.npz`` at ``path`` (nothing read but the headers), and the file's stamp.

    The messages are fbmm's: numpy's own would suggest ``allow_pickle=True`` for a member that is not plain numbers,
    which is bad advice for a file that did not come from :meth:`Result.save` (unpickling runs arbitrary code).
    """
    bad = f"{path.name} is not a readable fbmm result"
    with open(path, "rb") as fh:
        if fh.read(4) not in _ZIP_MAGIC:
            raise ResultFileError(f"{bad}: it is not a .npz (zip) archive (truncated, corrupted, or not written by "
                                  "fbmm.Result.save)")
        st = os.fstat(fh.fileno())
    members: dict[str, _Member] = {}
    try:
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                if not info.filename.endswith(".npy") or info.is_dir():
                    raise ResultFileError(f"{bad}: its member {info.filename!r} is not a .npy series")
                key = info.filename[:-4]
                if key in members:
                    raise ResultFileError(f"{bad}: it holds the series {key!r} twice")
                with zf.open(info) as member:
                    members[key] = _read_header(member, info, key, bad)
    except ResultFileError:
        raise
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, zlib.error) as exc:
        raise ResultFileError(f"{bad}: the archive is truncated or corrupted ({type(exc).__name__})") from exc
    return members, (st.st_size, st.st_mtime_ns)


def _read_header(fh: Any, info: zipfile.ZipInfo, key: str, bad: str) -> _Member:
    """Check one member's ``.npy`` header against :data:`MAX_SERIES_BYTES` and the zip entry's stated size."""
    try:
        version = np.lib.format.read_magic(fh)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh, max_header_size=_MAX_HEADER_BYTES)
        elif version == (2, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh, max_header_size=_MAX_HEADER_BYTES)
        else:
            raise ResultFileError(f"{bad}: its series {key!r} is a .npy of version {version}, which fbmm does not "
                                  "read (1.0 or 2.0)")
    except ResultFileError:
        raise
    except (ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise ResultFileError(f"{bad}: the header of its series {key!r} is malformed ({exc})") from None
    if dtype.hasobject:
        raise ResultFileError(f"{bad}: its series {key!r} holds Python objects, not numbers (fbmm results hold "
                              "numbers only; the file was not written by fbmm)")
    if dtype.kind not in _NUMBER_KINDS or dtype.fields is not None or dtype.subdtype is not None:
        raise ResultFileError(f"{bad}: its series {key!r} holds {dtype} values, not numbers (fbmm results hold "
                              "booleans, integers and floats)")
    if not all(isinstance(n, int) and n >= 0 for n in shape):
        raise ResultFileError(f"{bad}: the header of its series {key!r} gives the shape {shape!r}")
    nbytes = math.prod(shape) * dtype.itemsize  # Python integers: no overflow whatever the header says
    if nbytes > MAX_SERIES_BYTES:
        raise ResultFileError(f"{bad}: the header of its series {key!r} claims shape {shape} of {dtype} "
                              f"({nbytes:.3g} bytes); fbmm reads series of at most {MAX_SERIES_BYTES} bytes "
                              "(MAX_SERIES_BYTES)")
    offset = fh.tell()
    if offset + nbytes != info.file_size:
        raise ResultFileError(f"{bad}: the header of its series {key!r} claims {nbytes} bytes of numbers, but the "
                              f"archive stores {info.file_size - offset} (truncated, corrupted or forged)")
    return _Member(info, dtype, tuple(shape), bool(fortran), offset, nbytes)


def load_result(path: str | Path) -> Result:
    """Read a result written by :meth:`Result.save`.

    Lazily: the metadata and every series' header are read and checked now, a series' numbers when it is first
    used (:class:`LazySeries`), so a large file costs only what is used of it. What a header claims is held against
    :data:`MAX_SERIES_BYTES` and against the size the archive states before anything is allocated, and the metadata
    file against :data:`MAX_META_BYTES`. The robot a loaded result rebuilds (:meth:`Result.robot`) may read its
    meshes from the result's own folder besides fbmm's and example-robot-data's (docs/design.md, "Trust model").

    Raises:
        ResultFileError: a file is missing, truncated or corrupted, of another schema version, or claims more
            than the limits.
    """
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_suffix(".npz")
    meta_path = path.with_suffix(".json")
    for p in (path, meta_path):
        if not p.is_file():
            raise ResultFileError(f"result file {str(p)!r} does not exist")
    check_size(meta_path, MAX_META_BYTES, "MAX_META_BYTES", "result metadata", meta_path.name, ResultFileError)
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ResultFileError(f"{meta_path.name} is not valid JSON (truncated or corrupted?): {exc}") from exc
    except RecursionError:
        raise ResultFileError(f"{meta_path.name} is not fbmm metadata: it nests too deeply") from None
    if not isinstance(meta, dict) or meta.get("schema") != SCHEMA:
        found = meta.get("schema") if isinstance(meta, dict) else None
        raise ResultFileError(f"{meta_path.name} has schema {found!r}; this fbmm reads {SCHEMA!r}")
    aliases = meta.get("aliases") or {}
    if not isinstance(aliases, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in aliases.items()):
        raise ResultFileError(f"{meta_path.name}: 'aliases' is not a mapping of series names to series names")
    members, stamp = _read_members(path)
    if "t" not in members:
        raise ResultFileError(f"{path.name} has no time series 't'")
    if len(members["t"].shape) != 1:
        raise ResultFileError(f"{path.name}: its time series 't' has shape {members['t'].shape}, not (samples,)")
    meta.pop("schema")
    result = Result(LazySeries(path, members, aliases, stamp), meta)
    result.folder = path.resolve().parent
    return result
