"""Capsule against a keep-out box: two rows per (capsule, box) pair — each end against the witness
plane (proofs/Body.v ``body_closed_loop``).

A capsule is the set of points within r of the segment [a(q), b(q)], both ends fixed to one link
(``qpsafe.arm.Capsule``). Its clearance to a box is D − r, D = min over t ∈ [0, 1] of the box's
signed distance at p(t) = a + t(b − a), found exactly with its witness t*, w = p(t*), and the
outward unit normal n̂ at w (``qpsafe.barriers.segment_box``). The witness plane is the plane
through w's foot with normal n̂: the plane distance of a point x is D + n̂·(x − w). It supports the
box, so the box's distance at any point is at least its plane distance (``plane_lower_bound``), and
at the exact minimiser the plane distance along the segment is at least D (the directional
derivative at t* is ≥ 0; ``capsule_level``). Each end e ∈ {a, b} gets the row of a point against
that fixed plane (v̂ = −n̂, into the box):

    g = −n̂ᵀ J_e,    d = D + n̂·(e − w),    m = margin + r:        −n̂ᵀ J_e q̇ · dt ≤ γ (d − m).

The same form as every other row, so row_holds, RowCheck and their proofs apply unchanged, and each
is exact to first order (a fixed point against a fixed plane: Curvature.v's premise, as a point's
keep-out row). Why both ends on one plane: next tick the capsule's distance is at least the smaller
of its two ends' distances to this tick's plane (the plane distance is affine along the segment;
``capsule_plane_bound``), whatever the next witness is — it may jump between the ends, slide along a
segment parallel to a face, or see another face, edge or corner. So the two rows bound the next
distance the way a point's max-face row bounds the point's, and one theorem covers points and
capsules (proofs/Body.v). An earlier design (a row at the witness point plus end rows on each end's
own normal) left the segment's turn toward the plane outside every row: up to 6.9 mm per tick at
50 Hz, above the 2 mm budget. At an interior witness n̂·(b − a) = 0, so both rows' d is D; at a
witness at an end that end's row is its own point row and the other end's d is larger.

Clearance: D − r − ROUNDING (the floating-point allowance of segment_box). Reach: D is
1-Lipschitz in the ends jointly — moving a and b by at most δ moves every p(t) by at most δ — so
per joint w_i = max(w_i(a), w_i(b)) of the ends' reach weights.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np

from ..arm import Arm
from .base import Barrier, Kinematics, RowBlock, point_reach
from .segment_box import ROUNDING, segment_box


class CapsuleSpec(NamedTuple):
    """A capsule as a barrier reads it: its name, its segment's end frames, its radius (metres)."""

    name: str
    frame_a: int
    frame_b: int
    radius: float


class CapsuleKeepOut(Barrier):
    """Rows: two per (capsule, box) pair not exempted — end a, then end b, each against the pair's
    witness plane (module docstring); pairs (one clearance each) capsule-major."""

    def __init__(self, capsules: Sequence[CapsuleSpec], boxes: Sequence[tuple[str, np.ndarray, np.ndarray]],
                 margin: float, exempt: frozenset[tuple[str, str]] = frozenset()):
        self.capsules = [CapsuleSpec(c.name, c.frame_a, c.frame_b, float(c.radius)) for c in capsules]
        pairs = [(i, j) for i, c in enumerate(self.capsules) for j, b in enumerate(boxes)
                 if (c.name, b[0]) not in exempt]
        self._ci = np.array([p[0] for p in pairs], dtype=np.intp)
        bj = np.array([p[1] for p in pairs], dtype=np.intp)
        lo = np.array([b[1] for b in boxes], float).reshape(-1, 3)
        hi = np.array([b[2] for b in boxes], float).reshape(-1, 3)
        self.lo, self.hi = lo[bj], hi[bj]                    # per pair
        self.pairs = tuple(f"{self.capsules[i].name}@{boxes[j][0]}" for i, j in pairs)
        self.labels = tuple(f"{self.capsules[i].name}.{e}@{boxes[j][0]}" for e in "ab" for i, j in pairs)
        self.radius = np.array([self.capsules[i].radius for i, _ in pairs], float)
        self.margins = np.tile(margin + self.radius, 2)
        self.frame_ids = tuple(f for c in self.capsules for f in (c.frame_a, c.frame_b))
        self._fa = [c.frame_a for c in self.capsules]
        self._fb = [c.frame_b for c in self.capsules]

    def distance(self, kin: Kinematics):
        """segment_box of every pair at kin.q (D, t*, w, n̂)."""
        a = kin.P[kin.rows_of(self._fa)][self._ci]
        b = kin.P[kin.rows_of(self._fb)][self._ci]
        return segment_box(a, b, self.lo, self.hi)

    def rows(self, kin: Kinematics, out: RowBlock) -> None:
        if not len(self._ci):
            return
        ia, ib = kin.rows_of(self._fa), kin.rows_of(self._fb)
        a, b = kin.P[ia][self._ci], kin.P[ib][self._ci]
        Ja, Jb = kin.J[ia][self._ci], kin.J[ib][self._ci]
        r = segment_box(a, b, self.lo, self.hi)
        P, n = len(self._ci), r.normal
        for k, (e, Je) in enumerate(((a, Ja), (b, Jb))):    # rows k·P … k·P + P − 1: end a, then end b
            x = e - r.witness
            out.d[k * P:(k + 1) * P] = r.distance + ((n[:, 0] * x[:, 0] + n[:, 1] * x[:, 1]) + n[:, 2] * x[:, 2])
            np.negative(np.einsum("pc,pcn->pn", n, Je), out=out.G[k * P:(k + 1) * P])

    def clearance(self, kin: Kinematics) -> np.ndarray:
        if not len(self._ci):
            return np.zeros(0)
        return self.distance(kin).distance - self.radius - ROUNDING

    def reach(self, arm: Arm) -> np.ndarray:
        wa, wb = point_reach(arm, self._fa), point_reach(arm, self._fb)
        return np.maximum(wa, wb)[self._ci] if len(self._ci) else np.zeros((0, arm.nq))
