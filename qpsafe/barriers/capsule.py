"""Capsule against a keep-out box: one row per (capsule, box) pair, at the segment's witness point.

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
the tick (docs/qp.md, "Capsules").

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
    """Rows: one per (capsule, box) pair not exempted, capsule-major (module docstring)."""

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
        self.labels = tuple(f"{self.capsules[i].name}@{boxes[j][0]}" for i, j in pairs)
        self.pairs = self.labels
        self.radius = np.array([self.capsules[i].radius for i, _ in pairs], float)
        self.margins = margin + self.radius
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
        r = self.distance(kin)
        Ja = kin.J[kin.rows_of(self._fa)][self._ci]
        Jb = kin.J[kin.rows_of(self._fb)][self._ci]
        t = r.t[:, None, None]
        Jw = (1.0 - t) * Ja + t * Jb                         # (P, 3, n), the witness's Jacobian
        np.negative(np.einsum("pc,pcn->pn", r.normal, Jw), out=out.G)
        out.d[:] = r.distance

    def clearance(self, kin: Kinematics) -> np.ndarray:
        if not len(self._ci):
            return np.zeros(0)
        return self.distance(kin).distance - self.radius - ROUNDING

    def reach(self, arm: Arm) -> np.ndarray:
        wa, wb = point_reach(arm, self._fa), point_reach(arm, self._fb)
        return np.maximum(wa, wb)[self._ci] if len(self._ci) else np.zeros((0, arm.nq))
