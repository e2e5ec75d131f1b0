"""The native build (issue 12, build hygiene): the compiled engine sees the same models as Python, was built
against the installed pin, refuses another pin, and finds libpinocchio without pip's build environment."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import fbmm
from fbmm.core import extension

ROOT = Path(__file__).resolve().parent.parent


def _python_summary(model: pin.Model) -> dict:
    """The same quantities as _engine.model_summary, read from the Python pin.Model."""
    return {
        "name": model.name,
        "nq": model.nq,
        "nv": model.nv,
        "njoints": model.njoints,
        "nframes": model.nframes,
        "joint_names": list(model.names),
        "frame_names": [f.name for f in model.frames],
        "body_masses": np.array([inertia.mass for inertia in model.inertias]),
        "frame_placements": np.array([f.placement.homogeneous for f in model.frames]),
    }


def _assert_same_model(model: pin.Model) -> None:
    native_summary = extension.engine().model_summary(model.saveToString())
    python_summary = _python_summary(model)
    assert native_summary.keys() == python_summary.keys()
    for key in ("name", "nq", "nv", "njoints", "nframes", "joint_names", "frame_names"):
        assert native_summary[key] == python_summary[key], key
    for key in ("body_masses", "frame_placements"):
        got, want = native_summary[key], python_summary[key]
        assert got.dtype == np.float64 and got.shape == want.shape, key
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-15, err_msg=key)
        # The text archive writes every double with enough digits to round-trip: the copy is bit-exact.
        assert np.array_equal(got.view(np.uint64), want.view(np.uint64)), key


@pytest.mark.parametrize("name", ["planar", "spatial"])
def test_builtin_robot_model_crosses_to_cpp_unchanged(name):
    robot = fbmm.load_robot(name)
    assert robot.model.nframes > robot.model.njoints  # frames beyond the joints' own: the order is checked
    _assert_same_model(robot.model)


def test_mounted_ur5_model_crosses_to_cpp_unchanged():
    robot = fbmm.mount("ur5")
    assert robot.model.njoints >= 8  # the tyre base's joints plus the arm's six
    _assert_same_model(robot.model)


def test_archive_round_trips_awkward_doubles_bit_exactly():
    """Doubles that a short decimal form would not give back: 1/3, π, a subnormal, the largest finite, −0."""
    rng = np.random.default_rng(12)
    model = pin.Model()
    parent = 0
    awkward = [1.0 / 3.0, np.pi, 5e-324, np.finfo(float).max, -0.0, float(np.nextafter(1.0, 2.0))]
    for k in range(len(awkward)):
        placement = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3) * 10.0 ** rng.integers(-12, 12))
        parent = model.addJoint(parent, pin.JointModelRX(), placement, f"j{k}")
        inertia = pin.Inertia(float(rng.uniform(1e-9, 1e3)), rng.normal(size=3), np.diag(rng.uniform(0.1, 1, 3)))
        model.appendBodyToJoint(parent, inertia, pin.SE3.Identity())
        frame_placement = pin.SE3(np.eye(3), np.array([awkward[k], awkward[k - 1], rng.normal()]))
        model.addFrame(pin.Frame(f"f{k}", parent, frame_placement, pin.FrameType.OP_FRAME))
    _assert_same_model(model)


def test_not_an_archive_is_a_clear_value_error():
    with pytest.raises(ValueError, match=r"not a pinocchio\.Model text archive"):
        extension.engine().model_summary("this is not a Boost text archive")


def test_compiled_against_the_installed_pin():
    info = extension.build_info()
    assert info["pinocchio_version"] == pin.__version__
    assert info["cxx_standard"] >= 201703
    flags = info["cxx_flags"].split()
    # `make sanitize` tests a checked build (Debug, with the sanitizers it names) in a venv of its own and says so
    # in FBMM_CHECKED_BUILD; every other build, the wheel above all, is Release without sanitizers.
    checked = os.environ.get("FBMM_CHECKED_BUILD")
    sanitizers = [f for f in flags if f.startswith("-fsanitize=")]
    if checked is None:
        assert info["build_type"] == "Release" and not sanitizers, (info["build_type"], sanitizers)
    else:
        assert info["build_type"] == "Debug" and "-DNDEBUG" not in flags
        assert sanitizers == ([f"-fsanitize={checked}"] if checked else []), (checked, sanitizers)
    # No fused multiply-add contraction in our code: the engine's arithmetic is the same on every machine.
    assert "-ffp-contract=off" in flags
    for key in ("eigen_version", "boost_version", "nanobind_version"):
        assert re.fullmatch(r"\d+\.\d+\.\d+", info[key]), key


def test_build_and_runtime_requirements_name_the_same_pin():
    tomllib = pytest.importorskip("tomllib")
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())

    def pins(requirements: list[str]) -> list[str]:
        return [r.replace(" ", "") for r in requirements if re.match(r"pin\s*[=<>~!]", r)]

    build, runtime = pins(project["build-system"]["requires"]), pins(project["project"]["dependencies"])
    assert build == runtime == [f"pin=={pin.__version__}"]


def test_another_pin_is_refused_naming_both_versions(monkeypatch):
    compiled = extension.build_info()["pinocchio_version"]
    monkeypatch.setattr(extension, "_engine", None)
    monkeypatch.setattr(pin, "__version__", "3.9.0")
    with pytest.raises(ImportError) as excinfo:
        extension.engine()
    message = str(excinfo.value)
    assert f"compiled against Pinocchio {compiled}" in message and "pinocchio 3.9.0 is installed" in message
    assert f"pin=={compiled}" in message
    assert not extension.available()


def test_missing_extension_says_how_to_build_it(monkeypatch):
    monkeypatch.setattr(extension, "_engine", None)

    def missing(name: str):
        raise ModuleNotFoundError(f"No module named {name!r}", name=name)

    monkeypatch.setattr(extension.importlib, "import_module", missing)
    with pytest.raises(ImportError, match=r"fbmm\._engine is not built.*C\+\+17 compiler"):
        extension.engine()
    assert not extension.available()


def _dynamic_entries(library: Path, tag: str) -> list[str]:
    out = subprocess.run(["readelf", "-d", str(library)], capture_output=True, text=True, check=True).stdout
    return [m for line in out.splitlines() if f"({tag})" in line for m in re.findall(r"\[(.*?)\]", line)]


@pytest.mark.skipif(shutil.which("readelf") is None, reason="readelf (binutils) is not installed")
def test_extension_finds_pinocchio_through_its_origin_not_the_build_environment():
    library = Path(extension.engine().__file__).resolve()
    assert library.parent.name == "fbmm"
    paths = [p for tag in ("RPATH", "RUNPATH") for entry in _dynamic_entries(library, tag) for p in entry.split(":")]
    assert paths == ["$ORIGIN/../cmeel.prefix/lib"]
    libdir = library.parent.parent / "cmeel.prefix" / "lib"
    # Every library the extension needs from the pin wheel is where that entry points.
    needed = _dynamic_entries(library, "NEEDED")
    assert "libpinocchio_default.so" in needed
    for name in needed:
        if name.startswith(("libpinocchio", "libboost", "libcoal")):
            assert (libdir / name).is_file(), name


def test_extension_loads_without_pinocchio_imported_first():
    """The RPATH alone resolves libpinocchio: a fresh interpreter loads the .so before any pinocchio import."""
    library = Path(extension.engine().__file__).resolve()
    code = ("import importlib.util, sys\n"
            "spec = importlib.util.spec_from_file_location('fbmm._engine', sys.argv[1])\n"
            "engine = importlib.util.module_from_spec(spec)\n"
            "spec.loader.exec_module(engine)\n"
            "assert 'pinocchio' not in sys.modules, 'pinocchio was imported'\n"
            "print(engine.build_info()['pinocchio_version'])\n")
    out = subprocess.run([sys.executable, "-c", code, str(library)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == pin.__version__
