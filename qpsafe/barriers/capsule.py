"""Capsule against a keep-out box: three rows per (capsule, box) pair. Apart from the box, each end
against the witness plane (proofs/Body.v ``body_closed_loop``); touching or inside it, recovery's
rows at each end's own normal and at the witness.

A capsule is the set of points within r of the segment [a(q), b(q)], both ends fixed to one link
(``qpsafe.arm.Capsule``). Its clearance to a box is D − r, D = min over t ∈ [0, 1] of the box's
signed distance at p(t) = a + t(b − a), found exactly with its witness t*, w = p(t*), and the
outward unit normal n̂ at w (``qpsafe.barriers.segment_box``).

**Apart from the box** (D > ``TOUCH`` = 1 nm: segment_box's Euclidean branch) the witness plane is
the plane through w's foot with normal n̂: the plane distance of a point x is D + n̂·(x − w). It
supports the box, so the box's distance at any point is at least its plane distance
(``plane_lower_bound``), and at the exact minimiser the plane distance along the segment is at least
D (the derivative of sd along the segment at t* is n̂·u, and it points uphill; ``capsule_level``,
the slack ρ a few ulp of |u|/D). Each end e ∈ {a, b} gets the row of a point against that fixed
plane (v̂ = −n̂, into the box):

    g = −n̂ᵀ J_e,    d = D + n̂·(e − w),    m = margin + r:        −n̂ᵀ J_e q̇ · dt ≤ γ (d − m),

and the third row is the one that holds for every q̇, g = 0 and d = ``FREE`` (the monitor's
d_abs_max, 4 m; ``free_row_any_command``). The same form as every other row, so row_holds, RowCheck
and their proofs apply unchanged, and each is exact to first order (a fixed point against a fixed
plane: Curvature.v's premise, as a point's keep-out row). Why both ends on one plane: next tick the
capsule's distance is at least the smaller of its two ends' distances to this tick's plane (the
plane distance is affine along the segment; ``capsule_plane_bound``), whatever the next witness is
— it may jump between the ends, slide along a segment parallel to a face, or see another face, edge
or corner. So the two rows bound the next distance the way a point's max-face row bounds the
point's, and one theorem covers points and capsules (proofs/Body.v). An earlier design (the
recovery rows below, everywhere) left the segment's turn toward the plane outside every row: up to
6.9 mm per tick at 50 Hz, above the 2 mm budget.

**Touching or inside the box** (D ≤ TOUCH: the linear programme, D minus the depth of the deepest
point) the theorem does not apply — from a safe start the capsule never gets there — and a single
plane is a poor guide: the far end's distance to the deepest point's face can be far below its own
depth, and where two faces tie at the deepest point one plane leaves the other free (a grown hand
10 cm inside the torso froze so). The rows are then recovery's: each end at its own normal,
g = −n̂_eᵀ J_e with d = sd(e) (segment_box of [e, e]), and the witness point, J_w = (1 − t*) J_a +
t* J_b (exact: a point at fixed t is fixed to the link), g = −n̂ᵀ J_w with d = D; a witness that is
an end (t* within ``END_T`` = 1e-9 of 0 or 1) would repeat that end's row, which makes the QP's
active set degenerate, so it is then the FREE row. Recovery's monitor judges "not worse" by the
true clearance D − r, never by these rows.

Row order: every pair's a row, then every pair's b row, then every pair's third row (its label the
pair's). Clearance: D − r − ROUNDING (the floating-point allowance of segment_box). Reach: D is
1-Lipschitz in the ends jointly — moving a and b by at most δ moves every p(t) by at most δ — so
per joint w_i = max(w_i(a), w_i(b)) of the ends' reach weights.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np

from ..arm import Arm
from .base import Barrier, Kinematics, RowBlock, point_reach
from ..monitor import CONSTANTS
from .segment_box import ROUNDING, TOUCH, segment_box

FREE = CONSTANTS.d_abs_max   # d of the row that holds for every q̇ (g = 0)
END_T = 1e-9                 # inside: a witness with t* ≤ END_T or ≥ 1 − END_T is that end


def _along(n: np.ndarray, v: np.ndarray) -> np.ndarray:
    """n̂·v per pair from normals (P, 3) and vectors (P, 3) or Jacobians (P, 3, n), summed over
    x, y, z in that order (native/tick.cpp's rows write the same sums)."""
    n = n.reshape(n.shape + (1,) * (v.ndim - 2))
    return (n[:, 0] * v[:, 0] + n[:, 1] * v[:, 1]) + n[:, 2] * v[:, 2]


class CapsuleSpec(NamedTuple):
    """A capsule as a barrier reads it: its name, its segment's end frames, its radius (metres)."""

    name: str
    frame_a: int
    frame_b: int
    radius: float


class CapsuleKeepOut(Barrier):
    """Rows: three per (capsule, box) pair not exempted — end a, end b, and the third (FREE apart
    from the box, the witness inside it: module docstring); pairs (one clearance each) capsule-major."""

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
        self.labels = (tuple(f"{self.capsules[i].name}.{e}@{boxes[j][0]}" for e in "ab" for i, j in pairs)
                       + self.pairs)
        self.radius = np.array([self.capsules[i].radius for i, _ in pairs], float)
        self.margins = np.tile(margin + self.radius, 3)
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
            out.d[k * P:(k + 1) * P] = r.distance + _along(n, e - r.witness)
            out.G[k * P:(k + 1) * P] = -_along(n, Je)
        out.G[2 * P:] = 0.0
        out.d[2 * P:] = FREE
        inside = np.flatnonzero(r.distance <= TOUCH)        # touching or inside: recovery's rows (module docstring)
        if len(inside):
            i = inside
            own = segment_box(np.concatenate((a[i], b[i])), np.concatenate((a[i], b[i])),
                              np.concatenate((self.lo[i], self.lo[i])), np.concatenate((self.hi[i], self.hi[i])))
            k = len(i)
            out.G[i], out.d[i] = -_along(own.normal[:k], Ja[i]), own.distance[:k]
            out.G[P + i], out.d[P + i] = -_along(own.normal[k:], Jb[i]), own.distance[k:]
            mid = i[(r.t[i] > END_T) & (r.t[i] < 1.0 - END_T)]
            t = r.t[mid][:, None, None]
            out.G[2 * P + mid] = -_along(n[mid], (1.0 - t) * Ja[mid] + t * Jb[mid])
            out.d[2 * P + mid] = r.distance[mid]

    def clearance(self, kin: Kinematics) -> np.ndarray:
        if not len(self._ci):
            return np.zeros(0)
        return self.distance(kin).distance - self.radius - ROUNDING

    def reach(self, arm: Arm) -> np.ndarray:
        wa, wb = point_reach(arm, self._fa), point_reach(arm, self._fb)
        return np.maximum(wa, wb)[self._ci] if len(self._ci) else np.zeros((0, arm.nq))
