"""Shared test configuration.

Hypothesis runs a fixed, derandomised set of examples everywhere (``make test``, CI): the same examples on every
machine and run. ``make fuzz`` (``FBMM_HYPOTHESIS_PROFILE=fuzz``) explores new random examples, more of them
(``tests/hypothesis_profiles.py``).
"""

import atexit
import importlib
import os
import pkgutil
import shutil
import signal
import sys
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import settings
from hypothesis_profiles import PROFILE

# fbmm keeps recomputable verdicts on disk (fbmm.description.cache_dir); the suite, and every process it starts,
# uses a folder of its own instead of the user's cache.
if "FBMM_CACHE_DIR" not in os.environ:
    os.environ["FBMM_CACHE_DIR"] = tempfile.mkdtemp(prefix="fbmm-test-cache-")
    atexit.register(shutil.rmtree, os.environ["FBMM_CACHE_DIR"], ignore_errors=True)

# Loaded before any test module is imported, so every test's @settings inherits it; pytest's
# --hypothesis-profile=NAME still overrides it.
settings.load_profile(PROFILE)

#: The packages whose every module the suite imports before its first test (:func:`import_local_modules`), and
#: the folder of scripts whose modules import each other by name (``import bench_step``).
LOCAL_PACKAGES = ("fbmm", "controllers", "sims")
SCRIPTS = Path(__file__).resolve().parent.parent / "benchmarks"


def _import(name: str) -> bool:
    """Import ``name``; False if a third-party dependency of it is not installed (an optional extra)."""
    try:
        with warnings.catch_warnings():  # a dependency's import-time deprecation is not the suite's concern
            warnings.simplefilter("ignore", DeprecationWarning)
            importlib.import_module(name)
    except ModuleNotFoundError as exc:
        if (exc.name or "").split(".")[0] in LOCAL_PACKAGES or (SCRIPTS / f"{exc.name}.py").exists():
            raise
        return False
    return True


def import_local_modules() -> list[str]:
    """Import every module of :data:`LOCAL_PACKAGES` (``__main__`` modules excepted) and every script of
    :data:`SCRIPTS`, as the scripts import each other (their folder on ``sys.path``); return their names.

    Hypothesis mixes constants read from the source of every *local* module in ``sys.modules`` (its "local
    constants": every non-test file outside site-packages) into the values it draws, and rescans whenever a module
    is added. So a derandomised test drew other examples depending on which modules earlier tests had imported:
    ``pytest tests/test_fuzz_boundary.py`` and the whole suite tested different examples. With every local module
    imported first, the pool is the same for any selection and order of tests. A module whose third-party
    dependency is not installed (an optional extra) is left out.
    """
    names = []
    for package in LOCAL_PACKAGES:
        root = importlib.import_module(package)
        names += [info.name for info in pkgutil.walk_packages(root.__path__, package + ".")
                  if info.name.rsplit(".", 1)[-1] != "__main__" and _import(info.name)]
    if str(SCRIPTS) not in sys.path:
        sys.path.insert(0, str(SCRIPTS))
    names += [path.stem for path in sorted(SCRIPTS.glob("*.py")) if _import(path.stem)]
    return names


LOCAL_MODULES = import_local_modules()


@pytest.fixture
def default_sigint() -> Iterator[None]:
    """Python's own SIGINT handler for the test (a Ctrl-C test).

    A process started with SIGINT ignored (a background job of a non-interactive shell, ``nohup``) inherits the
    ignore, and Python then installs no handler: Ctrl-C would never raise KeyboardInterrupt there.
    """
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@pytest.fixture(params=["native", "reference"])
def both_engines(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Run the test once per engine: ``fbmm.simulate`` defaults to that engine for the test's duration.

    The physics tests (closed forms, independent derivations, invariants) opt in with
    ``pytestmark = pytest.mark.usefixtures("both_engines")``, so every reference holds for both engines.
    """
    import functools

    import fbmm
    import fbmm.simulator

    monkeypatch.setattr(fbmm, "simulate", functools.partial(fbmm.simulator.simulate, engine=request.param))
    return str(request.param)
