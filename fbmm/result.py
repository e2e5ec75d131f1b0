"""Simulation results: time series, the inputs that produced them, ``.npz`` + JSON files."""

from __future__ import annotations

import json
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from fbmm.errors import ResultFileError
from fbmm.files import atomic_write, output_file
from fbmm.robot import Robot
from fbmm.run_metrics import run_metrics

__all__ = ["Result", "load_result", "SCHEMA", "json_default"]

#: Schema of saved results; :func:`load_result` refuses other versions.
SCHEMA = "fbmm-result/1"


class Result:
    """Time series of one run (rows = recorded samples, ``t`` from 0 to the duration inclusive).

    Attributes:
        arrays: every series by name; the main ones are also attributes: ``t`` [s], ``q`` (N, nq),
            ``v`` (N, nv), ``tau`` (N, nv) applied actuation, ``ee_position`` / ``ee_velocity`` (N, 3),
            ``contact_normal_force`` (N,) [N], ``contact_friction`` (N, 3) [N], ``contact_force`` (N, 3)
            (total surface force on the EE), ``ee_force_sensor`` (N, 3) (surface + AVEE, as the sensor
            reads it). Per surface ``contact.<name>.<channel>`` (``normal_force``, ``penetration``,
            ``friction``, ``force``, ``sticking``, ``in_contact``); passive-element channels are
            ``force.<element>.<channel>``, actuator forces ``active.<name>``, controller signals ``info.<key>``
            (see :mod:`fbmm.recorder`). ``meta["aliases"]`` maps the 0.1 names to channels (same arrays, saved
            once).
        meta: JSON-serialisable inputs: robot name, parameters and URDF text, dt, duration, controller
            description, scenario (when run through ``sims``), status.
    """

    def __init__(self, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any], *,
                 robot: Robot | None = None) -> None:
        self.arrays = {k: np.asarray(v) for k, v in arrays.items()}
        for arr in self.arrays.values():
            arr.setflags(write=False)
        self.meta = dict(meta)
        self._robot = robot  # the robot of the run that made this result (not saved; see robot())

    def __getstate__(self) -> dict[str, Any]:
        # Pickled as it is saved: the arrays and the metadata. The robot object stays behind (it holds native
        # caches that do not pickle); robot() rebuilds it from meta['urdf'] on the other side.
        return {"arrays": self.arrays, "meta": self.meta}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.arrays = state["arrays"]
        for arr in self.arrays.values():
            arr.setflags(write=False)
        self.meta = state["meta"]
        self._robot = None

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

    def robot(self) -> Robot:
        """The :class:`fbmm.Robot` this result was computed with.

        For a result a simulator made in this process, the robot object it ran (so computing the metrics of a
        fresh run does not rebuild the model); for a loaded one, rebuilt from ``meta['urdf']``.

        Raises:
            ResultFileError: the result carries no URDF text.
        """
        if self._robot is not None:
            return self._robot
        urdf = self.meta.get("urdf")
        if not urdf:
            raise ResultFileError("the result carries no URDF text (meta['urdf']); its robot cannot be rebuilt")
        return Robot(self.meta.get("robot", "robot"), urdf, params=self.meta.get("robot_params"),
                     ee_frame=self.meta.get("ee_frame", "ee"), root=self.meta.get("root"), validate=False)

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


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    """The arrays of the ``.npz`` at ``path``, or a :class:`ResultFileError` saying what is wrong with the file.

    The messages are fbmm's: numpy's own would suggest ``allow_pickle=True`` for a member that is not plain numbers,
    which is bad advice for a file that did not come from :meth:`Result.save` (unpickling runs arbitrary code).
    """
    bad = f"{path.name} is not a readable fbmm result"
    with open(path, "rb") as fh:
        if fh.read(4) not in _ZIP_MAGIC:
            raise ResultFileError(f"{bad}: it is not a .npz (zip) archive (truncated, corrupted, or not written by "
                                  "fbmm.Result.save)")
    try:
        # Open the file ourselves: np.load(path) leaks its file handle when the zip is unreadable.
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as npz:
            arrays = {}
            for key in npz.files:
                try:
                    arrays[key] = npz[key]
                except ValueError as exc:  # an object (pickled) member: refused, whatever numpy suggests
                    if "pickle" not in str(exc):
                        raise
                    raise ResultFileError(f"{bad}: its series {key!r} holds Python objects, not numbers (fbmm "
                                          "results hold numbers only; the file was not written by fbmm)") from None
    except ResultFileError:
        raise
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise ResultFileError(f"{bad}: the archive is truncated or corrupted ({type(exc).__name__})") from exc
    return arrays


def load_result(path: str | Path) -> Result:
    """Read a result written by :meth:`Result.save`.

    Raises:
        ResultFileError: a file is missing, truncated or corrupted, or of another schema version.
    """
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_suffix(".npz")
    meta_path = path.with_suffix(".json")
    for p in (path, meta_path):
        if not p.is_file():
            raise ResultFileError(f"result file {str(p)!r} does not exist")
    try:
        meta = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ResultFileError(f"{meta_path.name} is not valid JSON (truncated or corrupted?): {exc}") from exc
    if not isinstance(meta, dict) or meta.get("schema") != SCHEMA:
        found = meta.get("schema") if isinstance(meta, dict) else None
        raise ResultFileError(f"{meta_path.name} has schema {found!r}; this fbmm reads {SCHEMA!r}")
    arrays = _read_npz(path)
    if "t" not in arrays:
        raise ResultFileError(f"{path.name} has no time series 't'")
    meta.pop("schema")
    for alias, name in (meta.get("aliases") or {}).items():
        if name in arrays and alias not in arrays:
            arrays[alias] = arrays[name]
    return Result(arrays, meta)
