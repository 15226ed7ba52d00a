"""Joint position limits: two one-joint rows per joint (Table I's ranges).

    upper:  g = +e_i,  d = q_max,i − q_i        lower:  g = −e_i,  d = q_i − q_min,i

g·q̇·dt ≤ γ (d − m_j), m_j = ``qp.joint_margin`` (radians): q̇_i dt ≤ γ (q_max,i − q_i − m_j). These
rows are exact (d is affine in q), so the solver takes them as box constraints (``box = True``)
and the path check needs no samples for them. Clearance: per joint min(q_max − q, q − q_min)
(radians), 1-Lipschitz in q_i alone (reach: the unit vector e_i). docs/qp.md "The barrier rows".
"""

from __future__ import annotations

import numpy as np

from ..arm import Arm
from .base import Barrier, Kinematics, RowBlock


class JointLimits(Barrier):
    """Rows: every joint's upper row (joints 1..n), then every joint's lower row."""

    box = True

    def __init__(self, q_min: np.ndarray, q_max: np.ndarray, joint_margin: float):
        self.q_min, self.q_max = np.asarray(q_min, float).copy(), np.asarray(q_max, float).copy()
        n = len(self.q_min)
        self.n = n
        self.labels = tuple([f"joint {i + 1} upper" for i in range(n)] + [f"joint {i + 1} lower" for i in range(n)])
        self.margins = np.full(2 * n, float(joint_margin))
        self.pairs = tuple(f"joint {i + 1}" for i in range(n))
        self._G = np.concatenate((np.eye(n), -np.eye(n)))

    def rows(self, kin: Kinematics, out: RowBlock) -> None:
        n = self.n
        out.G[:] = self._G
        np.subtract(self.q_max, kin.q, out=out.d[:n])
        np.subtract(kin.q, self.q_min, out=out.d[n:])

    def clearance(self, kin: Kinematics) -> np.ndarray:
        return np.minimum(self.q_max - kin.q, kin.q - self.q_min)

    def reach(self, arm: Arm) -> np.ndarray:
        return np.eye(self.n)
