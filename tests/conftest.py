"""Shared test configuration.

Hypothesis runs a fixed, derandomised set of examples everywhere (``make test``, CI): the same examples on every
machine and run. ``make fuzz`` (``FBMM_HYPOTHESIS_PROFILE=fuzz``) explores new random examples, more of them
(``tests/hypothesis_profiles.py``).
"""

import atexit
import os
import shutil
import tempfile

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
