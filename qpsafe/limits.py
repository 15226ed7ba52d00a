"""Joint limits applied to every law's joint command.

* Velocity (paper Sec. I-B "configurable joint velocity limits", 120°/s in Sec. V): the whole
  vector is scaled by one factor so no |q̇_i| exceeds its limit — the direction is kept.
* Position (Table I): after scaling, each joint is clipped so that q_i + q̇_i·dt stays in
  [q_min, q_max]; a joint already outside its range may only move back toward it, never be
  driven further out (and is never thrown back faster than the scaled command).
"""

from __future__ import annotations

import numpy as np


def scale_to_velocity_limits(qdot: np.ndarray, vmax: np.ndarray) -> tuple[np.ndarray, float]:
    """Return (s·q̇, s) with the largest s ∈ (0, 1] such that |s·q̇_i| ≤ vmax_i for all i."""
    peak = float(np.max(np.abs(qdot) / vmax))
    if peak <= 1.0:
        return qdot, 1.0
    s = 1.0 / peak
    return qdot * s, s


def stop_at_position_limits(
    qdot: np.ndarray, q: np.ndarray, q_min: np.ndarray, q_max: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """Clip q̇ to [min((q_min − q)/dt, 0), max((q_max − q)/dt, 0)]; return it and the clipped mask."""
    lo = np.minimum((q_min - q) / dt, 0.0)
    hi = np.maximum((q_max - q) / dt, 0.0)
    out = np.clip(qdot, lo, hi)
    return out, out != qdot
