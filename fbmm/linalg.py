"""Small dense linear algebra on the hot path, straight through LAPACK (``scipy.linalg.lapack``).

numpy's and scipy's high-level wrappers (``np.linalg.pinv``, ``scipy.linalg.solve``) validate and dispatch
for microseconds per call, which dominates on the 2×2 to 10×10 matrices of one simulation step; these call
the same LAPACK routines directly (measured on this machine: pinv of a 2×2 symmetric matrix 33 µs →
about 2 µs, SVD of 2×2 7.7 µs → 1.9 µs, a 3×3 solve 4.2 µs → 0.8 µs).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

from fbmm.errors import SimulationError

__all__ = ["pinv_symmetric", "solve", "svd"]


def pinv_symmetric(a: np.ndarray, rcond: float = 1e-10) -> np.ndarray:
    """Pseudo-inverse of a symmetric positive semi-definite matrix (eigenvalues below ``rcond·max`` dropped)."""
    w, v, info = lapack.dsyevd(a)
    if info != 0:
        raise SimulationError(f"LAPACK dsyevd failed (info = {info}) on a {a.shape} matrix")
    cut = rcond * max(float(np.max(np.abs(w))), 0.0)
    inv_w = np.zeros_like(w)
    keep = np.abs(w) > cut
    inv_w[keep] = 1.0 / w[keep]
    return (v * inv_w) @ v.T


def svd(a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Thin SVD ``a = u·diag(s)·vt`` (singular values descending)."""
    u, s, vt, info = lapack.dgesdd(a, full_matrices=0)
    if info != 0:
        raise SimulationError(f"LAPACK dgesdd failed (info = {info}) on a {a.shape} matrix")
    return u, s, vt


def solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solution of ``a x = b`` for a square non-singular ``a`` (LU with partial pivoting)."""
    _, _, x, info = lapack.dgesv(a, b)
    if info != 0:
        raise SimulationError(f"singular matrix in a solve (LAPACK dgesv info = {info}), shape {a.shape}")
    return x
