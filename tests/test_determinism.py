"""Same inputs (seed included) give bit-identical results, in-process and across processes."""

import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np

import sims

CODE = """
import hashlib, numpy as np, sims
r = sims.run(sims.load_scenario("planar", "avee", duration=0.6, noise_force=0.05, noise_accel=0.1, seed=7))
h = hashlib.sha256()
for k in sorted(r.arrays):
    h.update(k.encode()); h.update(np.ascontiguousarray(r.arrays[k]).tobytes())
print(h.hexdigest())
"""


def _digest(result) -> str:
    h = hashlib.sha256()
    for k in sorted(result.arrays):
        h.update(k.encode())
        h.update(np.ascontiguousarray(result.arrays[k]).tobytes())
    return h.hexdigest()


def _run(seed: int):
    return sims.run(sims.load_scenario("planar", "avee", duration=0.6, noise_force=0.05, noise_accel=0.1,
                                       seed=seed))


def test_same_seed_bit_identical_in_process():
    a, b = _run(7), _run(7)
    assert a.arrays.keys() == b.arrays.keys()
    for k in a.arrays:
        assert np.array_equal(a.arrays[k], b.arrays[k]), k


def test_different_seed_differs():
    assert _digest(_run(7)) != _digest(_run(8))


def test_same_seed_bit_identical_across_processes():
    here = _digest(_run(7))
    proc = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True, check=True)
    assert proc.stdout.strip() == here


# The examples a derandomised Hypothesis test draws, printed by a fresh process after importing ``{imports}`` (the
# pool of constants Hypothesis reads from the loaded local modules is what differs, see conftest.py).
EXAMPLES = """
import sys
sys.path.insert(0, {tests!r})
{imports}
from hypothesis import given, settings, strategies as st
seen = []
@settings(derandomize=True, database=None, max_examples=200)
@given(st.floats(), st.integers(), st.text(max_size=3))
def probe(x, i, s):
    seen.append(repr((x, i, s)))
probe()
print("|".join(seen))
"""


def _examples(imports: str) -> str:
    tests = str(Path(__file__).resolve().parent)
    code = EXAMPLES.format(tests=tests, imports=imports)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout


def test_hypothesis_draws_the_same_examples_whatever_the_tests_imported_before():
    """The suite imports every local module before its first test (conftest.import_local_modules), so a test draws
    the same examples alone, after another file, or in the whole suite."""
    everything = _examples("from conftest import import_local_modules; import_local_modules()")
    some_first = _examples("import fbmm.forces, sims.scenario\nfrom conftest import import_local_modules\n"
                           "import_local_modules()")
    assert everything == some_first
