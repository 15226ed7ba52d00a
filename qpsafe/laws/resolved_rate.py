"""Resolved-rate endpoint control (paper Sec. II-A.2): eq. 7, and eq. 8 with eq. 5 or eq. 9."""

from __future__ import annotations

import math

import numpy as np

try:    # LAPACK gesv for one right-hand side: np.linalg.solve's own kernel (private to numpy: optional)
    from numpy.linalg._umath_linalg import solve1 as _solve1
except ImportError:  # pragma: no cover — another numpy: np.linalg.solve alone
    _solve1 = None


def velocity_toward(target: np.ndarray, x: np.ndarray, k_v: float) -> np.ndarray:
    """Eq. 7: V_cmd = k_v (x* − h(q)), a desired endpoint velocity from a position target."""
    return k_v * (np.asarray(target, dtype=float) - x)


def joint_velocity(jac: np.ndarray, v: np.ndarray, damping: float) -> np.ndarray:
    """Eq. 8: q̇ = J‡ V with the damped pseudo-inverse of eq. 9, J‡ = Jᵀ (J Jᵀ + λ² I)⁻¹.

    ``damping`` is λ (metres). λ = 0 selects the Moore-Penrose pseudo-inverse J† of eq. 5
    (computed by SVD, so a rank-deficient J J ᵀ still gives the least-norm answer).

    The solve is ``np.linalg.solve``'s own kernel called without its wrapper (the same LAPACK call,
    the same bits, a fraction of the overhead on a 3×3); an answer that is not finite (a singular or
    non-finite J Jᵀ + λ² I; numpy warns of the invalid value) is recomputed by ``np.linalg.solve``,
    which raises or answers as ever.
    """
    if damping == 0.0:
        return np.linalg.pinv(jac) @ v
    jjt = jac @ jac.T
    jjt.flat[:: jjt.shape[0] + 1] += damping * damping
    if _solve1 is not None and isinstance(v, np.ndarray) and v.dtype == jjt.dtype == np.float64 and v.ndim == 1:
        x = _solve1(jjt, v, signature="dd->d")
        if math.isfinite(sum(x.tolist())):
            return jac.T @ x
    return jac.T @ np.linalg.solve(jjt, v)
