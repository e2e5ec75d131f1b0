"""Same inputs (seed included) give bit-identical results, in-process and across processes."""

import hashlib
import subprocess
import sys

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
