"""Untrusted files and non-physical models (issue #28, items 4, 5, 6, 10 and 11): refused by name, never read blindly.

* Replays read meshes only from fbmm's robots, example-robot-data and the result's own folder, and only files that
  are meshes (docs/design.md, "Trust model").
* Results are loaded lazily, and what a series' header claims is held against a limit and the archive's own
  sizes before anything is allocated.
* URDF numbers that urdfdom would silently drop (``inf``, ``nan``, a missing component) and non-physical inertias
  are ModelErrors, and so is a model whose mass matrix is singular.
* The ``fbmm`` command keeps its contract on all of these: one ``fbmm: error:`` line, exit code 2.
"""

from __future__ import annotations

import io
import json
import os
import struct
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest

import fbmm
from fbmm.description import INERTIA_FLOOR, MASS_MAX, check_urdf, mesh_roots
from fbmm.errors import ModelError, ResultFileError
from fbmm.result import MAX_SERIES_BYTES, load_result
from sims.cli import main

SECRET = b"solid secret\nthe private key of someone\nendsolid secret\n"


def _binary_stl(header: bytes = b"") -> bytes:
    """One triangle as a binary STL: an 80-byte header, the count, 50 bytes per triangle."""
    tri = struct.pack("<12fH", 0, 0, 1, 0, 0, 0, 0.1, 0, 0, 0, 0.1, 0, 0)
    return header.ljust(80, b"\0") + struct.pack("<I", 1) + tri


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short planar run saved once; tests copy it into their own folder."""
    folder = tmp_path_factory.mktemp("saved")
    result = fbmm.simulate(fbmm.load_robot("planar"), duration=0.02, dt=1e-3)
    return result.save(folder / "run.npz")


def _copy(saved: Path, folder: Path, *, urdf_edit=None, drop: tuple[str, ...] = ()) -> Path:
    """``saved`` copied to ``folder`` with its URDF edited and the series ``drop`` left out."""
    meta = json.loads(saved.with_suffix(".json").read_text())
    if urdf_edit is not None:
        meta["urdf"] = urdf_edit(meta["urdf"])
    (folder / "run.json").write_text(json.dumps(meta))
    with np.load(saved) as npz:
        arrays = {k: npz[k] for k in npz.files if k not in drop}
    np.savez(folder / "run.npz", **arrays)
    return folder / "run.npz"


def _with_mesh(filename: str):
    """A URDF edit: the vehicle link gets a visual mesh ``filename``."""
    visual = f'<visual><geometry><mesh filename="{filename}"/></geometry></visual>'
    return lambda urdf: urdf.replace('<link name="vehicle">', f'<link name="vehicle">{visual}', 1)


def _cli(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """Run ``fbmm`` and check its error contract: exit code 2 and one ``fbmm: error:`` line. Returns that line."""
    rc = main(args)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.startswith("fbmm: error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    return err


# --------------------------------------------------------------------------------------------------------------
# Meshes of a replay (item 4)
def test_a_mesh_outside_the_robot_packages_is_refused_and_not_embedded(saved: Path, tmp_path: Path) -> None:
    elsewhere = tmp_path / "home"
    elsewhere.mkdir()
    secret = elsewhere / "id_rsa.stl"
    secret.write_bytes(_binary_stl(b"PRIVATE KEY of someone"))  # a mesh, so Pinocchio and meshcat would embed it
    run = tmp_path / "run"
    run.mkdir()
    result = load_result(_copy(saved, run, urdf_edit=_with_mesh(str(secret))))
    from fbmm.viz.result_replay import replay_from_result

    with pytest.raises(ModelError, match="outside the folders fbmm reads meshes from") as info:
        replay_from_result(result, run / "replay.html")
    assert "'vehicle'" in str(info.value) and "id_rsa.stl" in str(info.value)
    assert not (run / "replay.html").exists()
    for uri in (f"file://{secret}", f"package://{secret}", f"../home/{secret.name}"):  # other spellings of it
        with pytest.raises(ModelError, match="outside"):
            load_result(_copy(saved, run, urdf_edit=_with_mesh(uri))).robot().visual_model  # noqa: B018


def test_a_symbolic_link_in_the_results_folder_is_followed_before_the_check(saved: Path, tmp_path: Path) -> None:
    secret = tmp_path / "secret.stl"
    secret.write_bytes(_binary_stl())  # a real mesh, but not the result's
    run = tmp_path / "run"
    run.mkdir()
    os.symlink(secret, run / "part.stl")
    result = load_result(_copy(saved, run, urdf_edit=_with_mesh("part.stl")))
    with pytest.raises(ModelError, match="outside"):
        result.robot().visual_model  # noqa: B018


def test_a_mesh_in_the_results_own_folder_is_read(saved: Path, tmp_path: Path) -> None:
    (tmp_path / "part.stl").write_bytes(_binary_stl())
    result = load_result(_copy(saved, tmp_path, urdf_edit=_with_mesh("part.stl")))
    visual = result.robot().visual_model
    assert [Path(g.meshPath).name for g in visual.geometryObjects if g.meshPath.endswith(".stl")] == ["part.stl"]
    assert result.folder == tmp_path.resolve() and tmp_path.resolve() in mesh_roots([tmp_path])


@pytest.mark.parametrize(("name", "content", "words"), [
    ("notes.stl", SECRET.replace(b"endsolid", b"end"), "is not an STL mesh"),
    ("notes.obj", b"root:x:0:0:root:/root:/bin/bash\n", "is not an OBJ mesh"),
    ("notes.dae", b"<html><body>not collada</body></html>", "is not a DAE mesh"),
    ("notes.txt", b"v 0 0 0\n", "is not a mesh format fbmm reads"),
    ("broken.stl", _binary_stl()[:-1], "is not an STL mesh"),
], ids=["text-as-stl", "text-as-obj", "html-as-dae", "txt", "short-binary-stl"])
def test_a_file_that_is_not_a_mesh_is_refused_by_name(saved: Path, tmp_path: Path, name: str, content: bytes,
                                                      words: str) -> None:
    (tmp_path / name).write_bytes(content)
    result = load_result(_copy(saved, tmp_path, urdf_edit=_with_mesh(str(tmp_path / name))))
    with pytest.raises(ModelError, match=words) as info:
        result.robot().visual_model  # noqa: B018
    assert name in str(info.value)


def test_a_collada_mesh_may_not_embed_a_texture_from_elsewhere(saved: Path, tmp_path: Path) -> None:
    secret = tmp_path / "secret.png"
    secret.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 16)
    run = tmp_path / "run"
    run.mkdir()
    (run / "part.dae").write_text(
        '<?xml version="1.0"?><COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">'
        f'<library_images><image id="i"><init_from>{secret}</init_from></image></library_images></COLLADA>')
    result = load_result(_copy(saved, run, urdf_edit=_with_mesh("part.dae")))
    with pytest.raises(ModelError, match="texture"):
        result.robot().visual_model  # noqa: B018


def test_the_replay_of_a_non_mesh_keeps_the_cli_contract(saved: Path, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "notes.stl").write_text("not a mesh at all\n")
    run = _copy(saved, tmp_path, urdf_edit=_with_mesh("notes.stl"))
    line = _cli(["replay", str(run), "--html", str(tmp_path / "x.html")], capsys)
    assert "notes.stl" in line and "is not an STL mesh" in line
    assert not (tmp_path / "x.html").exists()


def test_example_robot_data_arms_still_resolve_their_meshes() -> None:
    visual = fbmm.load_robot("ur5").visual_model
    roots = mesh_roots()
    paths = [Path(g.meshPath) for g in visual.geometryObjects if g.meshPath.endswith(".dae")]
    assert paths and all(any(p.is_relative_to(r) for r in roots) for p in paths)


# --------------------------------------------------------------------------------------------------------------
# Results: lazy, with limits on what a header claims (items 5 and 10)
def _npz_member(header_shape: tuple[int, ...], data: bytes, dtype: str = "<f8") -> bytes:
    """A .npy member whose header claims ``header_shape`` whatever ``data`` holds."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": dtype, "fortran_order": False, "shape": header_shape})
    return buf.getvalue() + data


def _write_npz(path: Path, members: dict[str, bytes], compress: int = zipfile.ZIP_STORED) -> None:
    with zipfile.ZipFile(path, "w", compression=compress) as zf:
        for name, raw in members.items():
            zf.writestr(f"{name}.npy", raw)


def _forged(saved: Path, folder: Path, members: dict[str, bytes]) -> Path:
    """``saved``'s metadata with an archive of ``t`` and ``members``."""
    (folder / "run.json").write_text(saved.with_suffix(".json").read_text())
    with np.load(saved) as npz:
        t = npz["t"]
    _write_npz(folder / "run.npz", {"t": _npz_member(t.shape, t.tobytes()), **members})
    return folder / "run.npz"


def test_a_header_claiming_1e12_elements_is_refused_before_allocating(saved: Path, tmp_path: Path,
                                                                      capsys: pytest.CaptureFixture[str]) -> None:
    path = _forged(saved, tmp_path, {"q": _npz_member((10**12,), b"\0" * 64)})
    with pytest.raises(ResultFileError) as info:
        load_result(path)
    msg = str(info.value)
    assert "'q'" in msg and str(MAX_SERIES_BYTES) in msg and "MAX_SERIES_BYTES" in msg
    line = _cli(["replay", str(path), "--html", str(tmp_path / "x.html")], capsys)
    assert "'q'" in line and "MAX_SERIES_BYTES" in line


def test_a_header_claiming_more_than_the_archive_stores_is_refused(saved: Path, tmp_path: Path) -> None:
    path = _forged(saved, tmp_path, {"q": _npz_member((1000, 4), b"\0" * 64)})
    with pytest.raises(ResultFileError, match=r"series 'q' claims 32000 bytes of numbers, but the archive stores 64"):
        load_result(path)


def test_loading_reads_only_the_series_used(saved: Path, tmp_path: Path) -> None:
    """A 100 MB series of zeros, compressed to 0.1 MB, is not decompressed while unused (it was, eagerly)."""
    (tmp_path / "run.json").write_text(saved.with_suffix(".json").read_text())
    with np.load(saved) as npz:
        arrays = {k: npz[k] for k in npz.files}
    with zipfile.ZipFile(tmp_path / "run.npz", "w", compression=zipfile.ZIP_STORED) as zf:
        for k, v in arrays.items():
            with zf.open(f"{k}.npy", "w") as fh:
                np.lib.format.write_array(fh, v)
        rows = 100 * 2**20 // 8
        zf.writestr("bomb.npy", _npz_member((rows,), bytes(8 * rows)), compress_type=zipfile.ZIP_DEFLATED)
    assert (tmp_path / "run.npz").stat().st_size < 2 * 2**20
    tracemalloc.start()
    try:
        result = load_result(tmp_path / "run.npz")
        np.testing.assert_array_equal(result.q, arrays["q"])
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 10 * 2**20, f"loading took {peak / 2**20:.0f} MB"
    assert "bomb" in result.arrays and sorted(result.arrays.loaded()) == ["q"]  # type: ignore[attr-defined]
    assert result.arrays["bomb"].shape == (rows,)  # read on use, and whole


def test_a_corrupted_series_is_named_when_it_is_read(saved: Path, tmp_path: Path) -> None:
    path = _copy(saved, tmp_path)
    with np.load(path) as npz:
        arrays = {k: npz[k] for k in npz.files}
    np.savez(path, **arrays, big=np.arange(10_000.0))  # larger than zipfile's first read of a member
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo("big.npy")
    data[info.header_offset + 30 + len(info.filename) + info.file_size - 8] ^= 0xFF  # its last number
    path.write_bytes(bytes(data))
    result = load_result(path)  # the headers are intact
    assert len(result) == 21 and result.q.shape == (21, 4)
    with pytest.raises(ResultFileError, match="its series 'big' is corrupted"):
        result.big  # noqa: B018


def test_a_replaced_file_is_not_read_as_the_one_loaded(saved: Path, tmp_path: Path) -> None:
    path = _copy(saved, tmp_path)
    result = load_result(path)
    np.savez(path, t=np.arange(3.0))
    with pytest.raises(ResultFileError, match="changed after it was loaded"):
        result.q  # noqa: B018


def test_a_loaded_result_pickles_with_its_series(saved: Path) -> None:
    import pickle

    result = load_result(saved)
    back = pickle.loads(pickle.dumps(result))
    assert isinstance(back.arrays, dict) and sorted(back.arrays) == sorted(result.arrays)
    np.testing.assert_array_equal(back.q, result.q)
    with pytest.raises(ValueError, match="read-only"):
        result.q[0, 0] = 1.0


@pytest.mark.parametrize("missing", ["q", "ee_position"])
def test_a_result_without_a_series_a_replay_needs_keeps_the_cli_contract(saved: Path, tmp_path: Path,
                                                                         capsys: pytest.CaptureFixture[str],
                                                                         missing: str) -> None:
    path = _copy(saved, tmp_path, drop=(missing,))
    line = _cli(["replay", str(path), "--html", str(tmp_path / "x.html")], capsys)
    assert f"no series {missing!r}" in line


def test_a_result_with_a_series_of_the_wrong_shape_keeps_the_cli_contract(saved: Path, tmp_path: Path,
                                                                          capsys: pytest.CaptureFixture[str]) -> None:
    path = _copy(saved, tmp_path)
    with np.load(path) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["active.avcb"] = np.ones((len(arrays["t"]), 7))  # the planar robot has one suspension point
    np.savez(path, **arrays)
    line = _cli(["replay", str(path), "--html", str(tmp_path / "x.html")], capsys)
    assert "'active.avcb'" in line


@pytest.mark.parametrize(("key", "value"), [("surfaces", [{"name": "roof"}]), ("surfaces", "roof"),
                                            ("robot_params", [1, 2]), ("urdf", 5), ("root", "floating")])
def test_malformed_metadata_keeps_the_cli_contract(saved: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                   key: str, value: object) -> None:
    path = _copy(saved, tmp_path)
    meta = json.loads(path.with_suffix(".json").read_text())
    meta[key] = value
    path.with_suffix(".json").write_text(json.dumps(meta))
    line = _cli(["replay", str(path), "--html", str(tmp_path / "x.html")], capsys)
    assert key in line


def test_deeply_nested_metadata_is_a_result_file_error(saved: Path, tmp_path: Path) -> None:
    path = _copy(saved, tmp_path)
    path.with_suffix(".json").write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ResultFileError, match="nests too deeply"):
        load_result(path)


# --------------------------------------------------------------------------------------------------------------
# URDF numbers and physics (items 6, 11 and 12)
ROBOT = """<robot name="r">
  <link name="a"><inertial><mass value="1"/><inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/>
  </inertial></link>
  <link name="b"><inertial><origin xyz="{com}" rpy="0 0 0"/><mass value="{mass}"/>
    <inertia ixx="{ixx}" iyy="{iyy}" izz="{izz}" ixy="{ixy}" ixz="0" iyz="0"/></inertial></link>
  <link name="ee"/>
  <joint name="j" type="revolute"><origin xyz="0 0 0.5" rpy="{rpy}"/><parent link="a"/><child link="b"/>
    <axis xyz="{axis}"/><limit lower="-1" upper="{upper}" effort="1" velocity="1"/></joint>
  <joint name="ee_joint" type="fixed"><parent link="b"/><child link="ee"/></joint>
</robot>
"""
GOOD = {"com": "0.1 0 0", "mass": "1", "ixx": "0.1", "iyy": "0.1", "izz": "0.1", "ixy": "0", "rpy": "0 0 0",
        "axis": "0 0 1", "upper": "1"}


def _robot(**changes: str) -> str:
    return ROBOT.format(**{**GOOD, **changes})


def test_the_reference_robot_loads() -> None:
    assert fbmm.Robot("r", _robot()).nv == 1


@pytest.mark.parametrize(("changes", "words"), [
    ({"mass": "inf"}, ["link 'b'", "<inertial><mass>", "'value'", "'inf'", "not a finite number"]),
    ({"mass": "nan"}, ["link 'b'", "'value'", "'nan'"]),
    ({"mass": "1e400"}, ["link 'b'", "'1e400'"]),
    ({"com": "0 nan 0"}, ["link 'b'", "<inertial><origin>", "'xyz'", "not 3 finite numbers"]),
    ({"com": "0 0"}, ["link 'b'", "'xyz'", "'0 0'", "not 3 numbers"]),
    ({"ixx": "inf"}, ["link 'b'", "<inertia>", "'ixx'"]),
    ({"rpy": "0 0 -inf"}, ["joint 'j'", "<origin>", "'rpy'"]),
    ({"axis": "0 0 NaN"}, ["joint 'j'", "<axis>", "'xyz'"]),
    ({"upper": "inf"}, ["joint 'j'", "<limit>", "'upper'"]),
], ids=["mass-inf", "mass-nan", "mass-overflow", "com-nan", "com-short", "ixx-inf", "rpy-inf", "axis-nan", "limit"])
def test_numbers_urdfdom_would_drop_are_refused_by_name(changes: dict[str, str], words: list[str]) -> None:
    with pytest.raises(ModelError) as info:
        fbmm.Robot("r", _robot(**changes))
    for w in words:
        assert w in str(info.value), str(info.value)


def test_a_result_with_a_massless_robot_is_refused_although_results_skip_yourdfpy(saved: Path, tmp_path: Path) -> None:
    result = load_result(_copy(saved, tmp_path, urdf_edit=lambda u: u.replace('<mass value="5.0"/>',
                                                                               '<mass value="inf"/>', 1)))
    with pytest.raises(ModelError, match="link 'vehicle'.*'inf'"):
        result.robot()


def test_force_tag_numbers_must_be_finite() -> None:
    text = _robot().replace("<link name=\"a\">", '<fbmm_suspension joint="j" k="inf" c="1"/><link name="a">', 1)
    with pytest.raises(ModelError, match="fbmm_suspension.*'k'"):
        check_urdf(text, "r")


@pytest.mark.parametrize(("changes", "words"), [
    ({"mass": "1e300"}, ["link 'b'", "mass 1e+300", f"<= {MASS_MAX:g} kg"]),
    ({"mass": "0"}, ["link 'b'", "masses must be > 0"]),
    ({"ixy": "0.5"}, ["link 'b'", "not positive semi-definite"]),
    ({"ixx": "0.01", "iyy": "0.01", "izz": "0.5"}, ["link 'b'", "triangle inequality"]),
    ({"izz": "2.2250738585072014e-308"}, ["link 'b'", "izz", f"[{INERTIA_FLOOR:g}, "]),
], ids=["mass-1e300", "mass-0", "not-psd", "triangle", "below-floor"])
def test_non_physical_inertias_are_model_errors(changes: dict[str, str], words: list[str]) -> None:
    with pytest.raises(ModelError) as info:
        fbmm.Robot("r", _robot(**changes))
    for w in words:
        assert w in str(info.value), str(info.value)


def test_limits_within_the_tolerance_and_a_welded_point_mass_are_accepted() -> None:
    fbmm.Robot("r", _robot(ixx="0.1", iyy="0.1", izz="0.2000001"))  # the triangle, to INERTIA_RTOL of the trace
    fbmm.Robot("r", _robot(ixx="0", iyy="0.1", izz="0.1"))  # a rod about its axis
    welded = _robot().replace('<link name="a"><inertial><mass value="1"/><inertia ixx="0.1" iyy="0.1" izz="0.1"',
                              '<link name="a"><inertial><mass value="1"/><inertia ixx="0" iyy="0" izz="0"', 1)
    fbmm.Robot("r", welded)  # the fixed root of a fixed-base robot does not move: a point mass there is harmless
    fbmm.Robot("r", _robot(ixx="0", iyy="0", izz="0"))  # a point mass on a pendulum: M(q0) = m·l² > 0
    with pytest.raises(ModelError, match=r"the mass matrix M\(q0\) is not positive definite"):
        fbmm.Robot("r", welded, root="free_flyer")  # the same point mass as a free body cannot be turned


def test_a_singular_mass_matrix_is_refused_by_name() -> None:
    """Each link is physical (a rod, ``0, I, I``), but the joint turns the rod about its own axis: M = 0."""
    with pytest.raises(ModelError, match=r"mass matrix M\(q0\) is not positive definite"):
        fbmm.Robot("r", _robot(com="0 0 0", ixx="0", iyy="0.1", izz="0.1", axis="1 0 0"))


def test_the_fuzz_tests_subnormal_base_inertia_is_refused_by_name() -> None:
    with pytest.raises(ModelError, match=r"link 'base' has izz = 2\.2250738585072014e-308"):
        fbmm.load_robot("spatial", Ib_z=2.2250738585072014e-308)
    with pytest.raises(ModelError, match="triangle inequality"):
        fbmm.load_robot("spatial", Ib_z=1e-6)


def test_a_ros_package_layout_may_use_its_meshes_folder_and_mesh_dirs_widen_the_roots(saved: Path,
                                                                                     tmp_path: Path) -> None:
    package = tmp_path / "my_robot"
    (package / "urdf").mkdir(parents=True)
    (package / "meshes").mkdir()
    (package / "meshes" / "base.stl").write_bytes(_binary_stl())
    text = _robot().replace('<link name="ee"/>', '<link name="ee"><visual><geometry>'
                            '<mesh filename="../meshes/base.stl"/></geometry></visual></link>')
    (package / "urdf" / "r.urdf").write_text(text)
    assert fbmm.load_robot(package / "urdf" / "r.urdf").visual_model.ngeoms == 1
    (package / "urdf").rename(package / "description")  # not a urdf/ folder: ../meshes is outside its folder
    with pytest.raises(ModelError, match="outside"):
        fbmm.load_robot(package / "description" / "r.urdf").visual_model  # noqa: B018
    assert fbmm.load_robot(package / "description" / "r.urdf", mesh_dirs=[package]).visual_model.ngeoms == 1
    run = tmp_path / "run"
    run.mkdir()
    result = load_result(_copy(saved, run, urdf_edit=_with_mesh(str(package / "meshes" / "base.stl"))))
    with pytest.raises(ModelError, match="outside"):
        result.robot().visual_model  # noqa: B018
    assert main(["replay", str(run / "run.npz"), "--html", str(run / "x.html"), "--mesh-dir", str(package)]) == 0
    assert (run / "x.html").is_file()
