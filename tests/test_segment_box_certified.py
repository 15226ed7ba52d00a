"""segment_box's float error against exact certificates (docs/safety-case.md, claims 23 and 25: the
capsule clearance the path check reads is D − ROUNDING, ROUNDING = 1e-12 m).

Per pair, in rational arithmetic on the float inputs and outputs — no sampling, no other library:

* **apart** (D > TOUCH): σ² exactly — between the breakpoints where a coordinate of the segment
  crosses lo or hi the squared distance is a quadratic in t, least at a breakpoint or at its vertex,
  all rational — so σ within one ulp either side (lower, upper: its square root rounded down, up);
* **meets** (D ≤ TOUCH): min over t of the largest face gap g, exactly — a maximum of six affine
  functions of t is least at t = 0, t = 1 or where two of them cross (the 17 candidates of the
  module docstring, evaluated exactly); g ≤ the signed distance everywhere, so D is never optimistic.

Measured on 6 000 random and grazing pairs (2 883 apart, 3 117 meeting), 3 750 of the arm's own
capsule–box pairs and 3 000 oblique grazing ones (the family an independent review found, where
before the breakpoint check segment_box overstated D by up to 2.6e-9 m): the bracket within
2.2e-16 m, the code's D within 4.4e-16 m of the exact value — ROUNDING covers it more than 2000
times. Not a proof for every input (claim 25 says so): a certificate for each pair checked."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest

import qpsafe
from qpsafe.barriers import segment_box
from qpsafe.barriers.segment_box import ROUNDING, TOUCH

from .conftest import CONFIGS

F = Fraction


def _sqrt_bounds(x: Fraction) -> tuple[float, float]:
    """(lo, hi) floats with lo² ≤ x ≤ hi², x ≥ 0 rational."""
    if x == 0:
        return 0.0, 0.0
    r = math.sqrt(float(x))
    lo, hi = r, r
    while F(lo) * F(lo) > x:
        lo = math.nextafter(lo, 0.0)
    while F(hi) * F(hi) < x:
        hi = math.nextafter(hi, math.inf)
    return lo, hi


def _box_dist2(p, lo, hi) -> Fraction:
    return sum((max(l - x, F(0), x - h) ** 2 for x, l, h in zip(p, lo, hi)), F(0))


def _gap_max(p, lo, hi) -> Fraction:
    return max(max(x - h, l - x) for x, l, h in zip(p, lo, hi))


def certify(a, b, lo, hi, D: float) -> tuple[float, float]:
    """(lower, upper) on the exact value segment_box computes (module docstring), in rationals."""
    a, b, lo, hi = ([F(float(v)) for v in x] for x in (a, b, lo, hi))
    u = [y - x for x, y in zip(a, b)]
    if D > TOUCH:
        # the squared distance is quadratic in t between the breakpoints where a coordinate crosses
        # lo or hi: its least value is at a breakpoint or at a piece's vertex, all rational
        T = {F(0), F(1)}
        for x, du, l, h in zip(a, u, lo, hi):
            if du != 0:
                T |= {min(max((bound - x) / du, F(0)), F(1)) for bound in (l, h)}
        T = sorted(T)
        cands = set(T)
        for t0, t1 in zip(T, T[1:]):
            tm = (t0 + t1) / 2
            A = B = F(0)
            for x, du, l, h in zip(a, u, lo, hi):
                xm = x + tm * du
                off = x - l if xm < l else x - h if xm > h else None
                if off is not None:
                    A += du * du
                    B += 2 * du * off
            if A > 0 and t0 < -B / (2 * A) < t1:
                cands.add(-B / (2 * A))
        return _sqrt_bounds(min(_box_dist2([x + tc * du for x, du in zip(a, u)], lo, hi) for tc in cands))
    cands = {F(0), F(1)}
    alpha = [x for x0, l, h in zip(a, lo, hi) for x in (x0 - h, l - x0)]
    beta = [x for du in u for x in (du, -du)]
    for j in range(6):
        for k in range(j + 1, 6):
            if beta[k] != beta[j]:
                tc = (alpha[j] - alpha[k]) / (beta[k] - beta[j])
                cands.add(min(max(tc, F(0)), F(1)))
    exact = min(_gap_max([x + tc * du for x, du in zip(a, u)], lo, hi) for tc in cands)
    return float(exact), float(exact)   # (exact: a rational; its float within half an ulp)


def random_pairs(rng, P: int):
    """Generic pairs, and grazing ones: a segment through a point at 1e-11 .. 0.1 m outside a face,
    parallel to it or not, and segments through the box."""
    c = rng.uniform(-0.5, 0.5, (P, 3))
    h = rng.uniform(0.01, 0.3, (P, 3))
    lo, hi = c - h, c + h
    kind = rng.integers(0, 3, P)
    a = rng.uniform(-1.0, 1.0, (P, 3))
    b = a + rng.uniform(-0.4, 0.4, (P, 3))
    for i in np.flatnonzero(kind == 1):                      # grazing a face
        ax, side = rng.integers(0, 3), rng.integers(0, 2)
        p = rng.uniform(lo[i], hi[i])
        d = 10.0 ** rng.uniform(-11, -1)
        p[ax] = hi[i, ax] + d if side else lo[i, ax] - d
        v = rng.normal(size=3)
        if rng.random() < 0.5:
            v[ax] = 0.0                                      # parallel to the face
        v *= rng.uniform(0.01, 0.3) / np.linalg.norm(v)
        s = rng.uniform(0.0, 1.0)
        a[i], b[i] = p - s * v, p + (1 - s) * v
    for i in np.flatnonzero(kind == 2):                      # through the box
        p = rng.uniform(lo[i], hi[i])
        v = rng.normal(size=3) * 0.3
        a[i], b[i] = p - 0.5 * v, p + 0.5 * v
    return a, b, lo, hi


def arm_pairs(rng, n_poses: int):
    """The arm's capsules (their ends at random poses) against the seated set-up's boxes."""
    cfg = qpsafe.load_config(CONFIGS / "seated.toml")
    arm = qpsafe.mpl_arm()
    boxes = [(cfg.workspace.lo, cfg.workspace.hi)] + [(k.lo, k.hi) for k in cfg.keepouts]
    A, B, LO, HI = [], [], [], []
    for _ in range(n_poses):
        q = rng.uniform(arm.q_min, arm.q_max)
        pos, _ = arm.kinematics(q, [f for c in arm.capsules for f in (c.frame_a, c.frame_b)])
        for i in range(len(arm.capsules)):
            for lo, hi in boxes:
                A.append(pos[2 * i]), B.append(pos[2 * i + 1]), LO.append(lo), HI.append(hi)
    return (np.array(x) for x in (A, B, LO, HI))


def oblique_pairs(rng, P: int):
    """The family an independent review found (segment_box overstated D by up to 2.6e-9 m before the
    breakpoint check): a segment approaching the +y face very obliquely — 1e-9.5 .. 1e-7.5 m toward it
    over its whole length, a few nm from it — while it leaves the box's z-slab part-way."""
    w = 10.0 ** rng.uniform(-9.5, -7.5, P)
    dk = w * rng.uniform(0.1, 1.0, P)
    lo = np.tile([-0.3, -0.2, -0.1], (P, 1)).astype(float)
    hi = np.column_stack([np.full(P, 0.3), rng.uniform(0.1, 0.4, P), rng.uniform(0.5, 1.5, P)])
    a = np.column_stack([np.full(P, 0.0), hi[:, 1] + dk + w, hi[:, 2] - rng.uniform(0.3, 0.7, P)])
    b = np.column_stack([np.full(P, 0.05), hi[:, 1] + dk, hi[:, 2] + rng.uniform(0.3, 0.7, P)])
    for axis, pick in ((1, rng.random(P) < 0.5), (2, rng.random(P) < 0.5)):   # mirrored: the −y face, the −z slab
        a[pick, axis], b[pick, axis] = -a[pick, axis], -b[pick, axis]
        lo[pick, axis], hi[pick, axis] = -hi[pick, axis], -lo[pick, axis].copy()
    return a, b, lo, hi


@pytest.mark.parametrize("source", ["random", "arm", "oblique"])
def test_segment_box_is_within_its_certified_bracket(source):
    rng = np.random.default_rng(31)
    a, b, lo, hi = (random_pairs(rng, 6000) if source == "random" else arm_pairs(rng, 250) if source == "arm"
                    else oblique_pairs(rng, 3000))
    r = segment_box(a, b, lo, hi)
    if source == "oblique":          # pair by pair the same values as in one call (none depends on its neighbours)
        one = np.array([segment_box(a[i:i + 1], b[i:i + 1], lo[i:i + 1], hi[i:i + 1]).distance[0] for i in range(len(a))])
        assert np.array_equal(one, r.distance)
    worst_err, worst_width, kinds = 0.0, 0.0, {"apart": 0, "meets": 0}
    for i in range(len(a)):
        D = float(r.distance[i])
        lower, upper = certify(a[i], b[i], lo[i], hi[i], D)
        kinds["apart" if D > TOUCH else "meets"] += 1
        assert lower <= upper + 1e-300
        worst_width = max(worst_width, upper - lower)
        err = max(D - lower, upper - D, 0.0)              # |D − σ| ≤ this, σ ∈ [lower, upper]
        worst_err = max(worst_err, err)
        assert D - ROUNDING <= lower, (i, D, lower)        # the path check's value is below the truth
    print(f"{source}: {kinds}, bracket width ≤ {worst_width:.3g} m, |D − exact| ≤ {worst_err:.3g} m")
    assert min(kinds.values()) > 50 or source == "oblique"   # both cases exercised
    assert worst_err <= 1e-15 and worst_width <= 1e-15     # (ROUNDING = 1e-12 m covers it 1000 times)
