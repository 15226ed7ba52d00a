"""Workspace box (keep-in): all six faces of an axis-aligned box, for every point kept inside it.

For a point p with translational Jacobian J (eq. 6) and the box [lo, hi], face by face in the order
+x, −x, +y, −y, +z, −z (the paper's primary fixture, Sec. II-C; docs/qp.md "The barrier rows"):

    +a face:  d = hi_a − p_a,   g = +J_a        (v̂ = +e_a, the outward normal)
    −a face:  d = p_a − lo_a,   g = −J_a        (v̂ = −e_a)

each row g·q̇·dt ≤ γ (d − m) with m = margin + the point's radius: the linearised discrete barrier
d_{k+1} ≈ d_k − v̂ᵀJ q̇ dt ≥ m + (1 − γ)(d_k − m). The inside of a box is convex, so the six rows
together are exact up to the kinematics' linearisation. Clearance of the point's ball: min over the
six d minus the radius, 1-Lipschitz in p (the distance to the complement of a convex set), so its
reach in q is the point's (|∂p/∂q_i| ≤ w_i, ``qpsafe.qpmode.reach_weights``).

A capsule is kept inside the box by keeping both of its segment ends' balls inside: the box shrunk
by r is convex, so a segment whose ends lie in it lies in it (docs/qp.md, "Capsules").
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np

from ..arm import Arm
from .base import Barrier, Kinematics, RowBlock, point_reach


class Point(NamedTuple):
    """A guarded point: a frame of the arm and the radius of the ball around it (metres)."""

    name: str
    frame_id: int
    radius: float = 0.0


class WorkspaceBox(Barrier):
    """Keep-in rows: six per point, point-major, faces +x, −x, +y, −y, +z, −z (module docstring)."""

    def __init__(self, points: Sequence[Point], lo: np.ndarray, hi: np.ndarray, margin: float):
        self.points = [Point(p.name, p.frame_id, float(p.radius)) for p in points]
        self.lo, self.hi = np.asarray(lo, float).copy(), np.asarray(hi, float).copy()
        self.frame_ids = tuple(p.frame_id for p in self.points)
        self.labels = tuple(f"{p.name}@workspace:{s}{a}" for p in self.points for a in "xyz" for s in "+-")
        self.margins = np.array([margin + p.radius for p in self.points for _ in range(6)], float)
        self.pairs = tuple(f"{p.name}@workspace" for p in self.points)
        self.radius = np.array([p.radius for p in self.points], float)

    def _gaps(self, P: np.ndarray) -> np.ndarray:
        d = np.empty((len(P), 6))
        np.subtract(self.hi, P, out=d[:, 0::2])
        np.subtract(P, self.lo, out=d[:, 1::2])
        return d

    def rows(self, kin: Kinematics, out: RowBlock) -> None:
        k = len(self.points)
        if not k:
            return
        sel = kin.rows_of(self.frame_ids)
        out.d[:] = self._gaps(kin.P[sel]).reshape(-1)
        G = out.G.reshape(k, 6, -1)
        J = kin.J[sel]
        G[:, 0::2] = J
        np.negative(J, out=G[:, 1::2])

    def clearance(self, kin: Kinematics) -> np.ndarray:
        if not self.points:
            return np.zeros(0)
        return self._gaps(kin.P[kin.rows_of(self.frame_ids)]).min(axis=1) - self.radius

    def reach(self, arm: Arm) -> np.ndarray:
        return point_reach(arm, self.frame_ids)
