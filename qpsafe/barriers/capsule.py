"""Capsule against a keep-out box: three rows per (capsule, box) pair — at the segment's witness
point and at each of its two ends.

A capsule is the set of points within r of the segment [a(q), b(q)], both ends fixed to one link
(``qpsafe.arm.Capsule``). Its clearance to a box is D − r, D = min over t ∈ [0, 1] of the box's
signed distance at p(t) = a + t(b − a), found exactly with its witness t* and the outward unit
normal n̂ at w = p(t*) (``qpsafe.barriers.segment_box``). A point at a fixed t is fixed to the link,
so its Jacobian is J_w = (1 − t*) J_a + t* J_b (exact). The row, the discrete barrier of D − m
linearised at the witness (v̂ = −n̂, into the box):

    g = −n̂ᵀ J_w,    d = D,    m = margin + r:        −n̂ᵀ J_w q̇ · dt ≤ γ (D − r − margin).

The same form as every other row, so row_holds, RowCheck and their proofs apply unchanged. By
Danskin's theorem (D is a minimum over t of functions smooth in q away from ties) −n̂ᵀJ_w is a
(sub)gradient of D, so the row is the first-order barrier condition; unlike the keep-out max-face
rule it is not exact in q beyond first order — when the witness moves along the segment (or jumps
between the ends, or the closest box feature switches), D at the next tick can be lower than its
linearisation at this witness predicts. That second-order gap is what the margin absorbs and what
the runtime monitor closes: it re-checks the true capsule clearance D − r at q + q̇·dt and along
the tick (docs/barriers.md, "Capsules").

The two end rows are the same construction for the zero-length segments [a, a] and [b, b]:
g = −n̂_aᵀ J_a with d = sd(a) (≥ D), and likewise for b. They matter where the witness alone fails
worst: a segment parallel to a face, whose minimiser jumps between the ends from tick to tick
(seen in closed loop: the end not chosen crept 11 mm into the margin at 0.3 m/s, 50 Hz). Beside a
face the signed distance is affine along the segment, so its minimum is at an end and the two end
rows together are exact to first order; the witness row covers a box edge or corner reaching the
middle of the segment. Row order: every pair's witness row, then every pair's a row, then b row.
When the witness is an end (t* within 1e-9 of 0 or 1) its row would repeat that end's row, which
makes the QP's active set degenerate (the KKT system singular); it is then written as the row that
holds for every q̇, g = 0 and d = ``FREE`` (the monitor's d_abs_max, 4 m), so the end row alone
carries the pair (its d is then D itself).

Clearance: D − r − ROUNDING (the floating-point allowance of segment_box). Reach: D is
1-Lipschitz in the ends jointly — moving a and b by at most δ moves every p(t) by at most δ — so
per joint w_i = max(w_i(a), w_i(b)) of the ends' reach weights.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np

from ..arm import Arm
from .base import Barrier, Kinematics, RowBlock, point_reach
from ..monitor import CONSTANTS
from .segment_box import ROUNDING, segment_box

FREE = CONSTANTS.d_abs_max   # d of a witness row that repeats an end row: g = 0, holds for every q̇
END_T = 1e-9                 # a witness with t* ≤ END_T or ≥ 1 − END_T is that end


class CapsuleSpec(NamedTuple):
    """A capsule as a barrier reads it: its name, its segment's end frames, its radius (metres)."""

    name: str
    frame_a: int
    frame_b: int
    radius: float


class CapsuleKeepOut(Barrier):
    """Rows: three per (capsule, box) pair not exempted — witness, end a, end b (module docstring);
    pairs (one clearance each) capsule-major."""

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
        self.labels = self.pairs + tuple(f"{self.capsules[i].name}.{e}@{boxes[j][0]}"
                                         for e in "ab" for i, j in pairs)
        self.radius = np.array([self.capsules[i].radius for i, _ in pairs], float)
        self.margins = np.tile(margin + self.radius, 3)
        self._lo3, self._hi3 = np.tile(self.lo, (3, 1)), np.tile(self.hi, (3, 1))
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
        # the segments [a, b] (witness rows), [a, a] and [b, b] (end rows) in one call
        r = segment_box(np.concatenate((a, a, b)), np.concatenate((b, a, b)), self._lo3, self._hi3)
        P = len(self._ci)
        t = r.t[:P, None, None]
        Jw = np.concatenate(((1.0 - t) * Ja + t * Jb, Ja, Jb))   # (3P, 3, n): each row's point Jacobian
        np.negative(np.einsum("pc,pcn->pn", r.normal, Jw), out=out.G)
        out.d[:] = r.distance
        at_end = np.flatnonzero((r.t[:P] <= END_T) | (r.t[:P] >= 1.0 - END_T))
        out.G[at_end] = 0.0
        out.d[at_end] = FREE

    def clearance(self, kin: Kinematics) -> np.ndarray:
        if not len(self._ci):
            return np.zeros(0)
        return self.distance(kin).distance - self.radius - ROUNDING

    def reach(self, arm: Arm) -> np.ndarray:
        wa, wb = point_reach(arm, self._fa), point_reach(arm, self._fb)
        return np.maximum(wa, wb)[self._ci] if len(self._ci) else np.zeros((0, arm.nq))
