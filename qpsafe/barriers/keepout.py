"""Keep-out box: one row per point and box, on the face of largest signed distance (max-face rule).

For a point p (Jacobian J) and a box [lo, hi], the six outside face gaps in the order
+x, −x, +y, −y, +z, −z are e = (p_x − hi_x, lo_x − p_x, p_y − hi_y, …). The row is on the face
e* = argmax e (the first on a tie), chosen afresh every tick:

    +a face:  d = p_a − hi_a,   g = −J_a        (v̂ = −e_a, into the box)
    −a face:  d = lo_a − p_a,   g = +J_a        (v̂ = +e_a)

g·q̇·dt ≤ γ (d − m), m = margin + radius. The outside of a box is not convex; the max-face row is a
convex inner approximation, and H = max_e e − m is a discrete barrier whichever face is chosen next
(proofs/Invariance.v ``keep_out_invariant``; docs/qp.md "Keep-out boxes"). max e never exceeds the
Euclidean distance, so the row's d is never optimistic.

Clearance: the Euclidean signed distance from p to the box (``qpsafe.fixtures.box_signed_distance``:
outside the distance, inside minus the depth) minus the radius — the true clearance of the point's
ball, ≥ the row's d − radius, 1-Lipschitz in p.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..arm import Arm
from ..fixtures import box_signed_distance
from .base import Barrier, Kinematics, RowBlock, point_reach
from .workspace import Point

_AXIS6 = np.array([0, 0, 1, 1, 2, 2])
_SIGN6 = np.array([-1.0, 1.0, -1.0, 1.0, -1.0, 1.0])     # g = sign · J_axis on face f


class KeepOutBox(Barrier):
    """Keep-out rows: one per point and box, point-major (module docstring)."""

    def __init__(self, points: Sequence[Point], boxes: Sequence[tuple[str, np.ndarray, np.ndarray]], margin: float):
        self.points = [Point(p.name, p.frame_id, float(p.radius)) for p in points]
        self.names = [b[0] for b in boxes]
        self.lo = np.array([b[1] for b in boxes], float).reshape(-1, 3)
        self.hi = np.array([b[2] for b in boxes], float).reshape(-1, 3)
        k, K = len(self.points), len(self.names)
        self.frame_ids = tuple(p.frame_id for p in self.points)
        self.labels = tuple(f"{p.name}@{name}" for p in self.points for name in self.names)
        self.pairs = self.labels
        self.margins = np.array([margin + p.radius for p in self.points for _ in range(K)], float)
        self.radius = np.repeat(np.array([p.radius for p in self.points], float), K)
        self._pt = np.repeat(np.arange(k), K)          # row → point
        self._ar = np.arange(k * K)
        self._k, self._K = k, K

    def _gaps(self, P: np.ndarray) -> np.ndarray:
        E = np.empty((self._k, self._K, 6))
        np.subtract(P[:, None, :], self.hi[None], out=E[..., 0::2])
        np.subtract(self.lo[None], P[:, None, :], out=E[..., 1::2])
        return E.reshape(-1, 6)

    def rows(self, kin: Kinematics, out: RowBlock) -> None:
        if not self._k * self._K:
            return
        sel = kin.rows_of(self.frame_ids)
        E = self._gaps(kin.P[sel])
        face = E.argmax(axis=1)
        out.d[:] = E[self._ar, face]
        J = kin.J[sel]
        np.multiply(J[self._pt, _AXIS6[face]], _SIGN6[face][:, None], out=out.G)

    def clearance(self, kin: Kinematics) -> np.ndarray:
        if not self._k * self._K:
            return np.zeros(0)
        P = kin.P[kin.rows_of(self.frame_ids)]
        return box_signed_distance(P[self._pt], self.lo[np.tile(np.arange(self._K), self._k)],
                                   self.hi[np.tile(np.arange(self._K), self._k)]) - self.radius

    def reach(self, arm: Arm) -> np.ndarray:
        return np.repeat(point_reach(arm, self.frame_ids), self._K, axis=0)
