"""Resolved-rate endpoint control (paper Sec. II-A.2): eq. 7, and eq. 8 with eq. 5 or eq. 9."""

from __future__ import annotations

import numpy as np


def velocity_toward(target: np.ndarray, x: np.ndarray, k_v: float) -> np.ndarray:
    """Eq. 7: V_cmd = k_v (x* − h(q)), a desired endpoint velocity from a position target."""
    return k_v * (np.asarray(target, dtype=float) - x)


def joint_velocity(jac: np.ndarray, v: np.ndarray, damping: float) -> np.ndarray:
    """Eq. 8: q̇ = J‡ V with the damped pseudo-inverse of eq. 9, J‡ = Jᵀ (J Jᵀ + λ² I)⁻¹.

    ``damping`` is λ (metres). λ = 0 selects the Moore-Penrose pseudo-inverse J† of eq. 5
    (computed by SVD, so a rank-deficient J J ᵀ still gives the least-norm answer).
    """
    if damping == 0.0:
        return np.linalg.pinv(jac) @ v
    jjt = jac @ jac.T
    jjt.flat[:: jjt.shape[0] + 1] += damping * damping
    return jac.T @ np.linalg.solve(jjt, v)
