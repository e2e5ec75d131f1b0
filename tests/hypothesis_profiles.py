"""The suite's Hypothesis profiles, chosen by ``FBMM_HYPOTHESIS_PROFILE`` (loaded by ``tests/conftest.py``).

* ``deterministic`` (the default, ``make test`` and CI): every example is derived from the test itself
  (``derandomize``), no example database is read or written and no time limit applies, so every machine and
  every run tests the same examples: a ``make test`` that passes in CI passes on a user's machine.
* ``fuzz`` (``make fuzz``): random exploration, ``FBMM_FUZZ_SCALE`` (default 10) times each test's examples,
  failures kept in ``.hypothesis/`` and tried first by the next ``make fuzz``, and the reproduction blob printed.
  What it finds becomes an ``@example`` of the test, so that ``make test`` keeps checking it.

A test states its budget for ``make test`` with :func:`examples`, which the fuzz profile scales.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

PROFILES = ("deterministic", "fuzz")
PROFILE = os.environ.get("FBMM_HYPOTHESIS_PROFILE") or "deterministic"
if PROFILE not in PROFILES:
    raise RuntimeError(f"FBMM_HYPOTHESIS_PROFILE={PROFILE!r}: one of {', '.join(PROFILES)}")
SCALE = int(os.environ.get("FBMM_FUZZ_SCALE") or 10) if PROFILE == "fuzz" else 1

# Hypothesis's own defaults otherwise, except the timing checks (deadline, too_slow): on a loaded machine they
# would make a test's outcome depend on its speed.
settings.register_profile("deterministic", derandomize=True, database=None, deadline=None, print_blob=True,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("fuzz", derandomize=False, deadline=None, print_blob=True,
                          suppress_health_check=[HealthCheck.too_slow])


def examples(n: int) -> int:
    """A test's number of examples: ``n`` under ``make test``, ``FBMM_FUZZ_SCALE`` × ``n`` under ``make fuzz``."""
    return n * SCALE
