"""segment_box (qpsafe.barriers.segment_box) against its definition on segments where the answer is
known exactly, and on exactly representable ("grid") segments against an independent minimiser.

* A segment passing a box corner or edge at distance δ, perpendicular to an outward normal n of the
  normal cone there: the box lies in the half-space (x − c)·n ≤ 0, so every point of the segment is
  at least δ away, and only c + δn (the point of the segment nearest c) is exactly δ away. So
  D = δ, w = c + δn, n̂ = n, t* where the segment is nearest c — at an interior point, at its start
  or at its end, for every corner and edge, many pairs in one call (every pair index).
* Grid segments (coordinates multiples of 1/4, direction components often exactly 0 or ±1, ends on
  faces): D within ROUNDING of the minimum of the box's signed distance along the segment, found by
  a ternary search (the signed distance is convex along a segment).
* ``TOUCH`` is inclusive: a pair whose outside distance comes out at exactly TOUCH takes the linear
  programme's value (the largest face gap), one ulp above it keeps the Euclidean distance.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from qpsafe.barriers import segment_box
from qpsafe.barriers.segment_box import ROUNDING, TOUCH
from qpsafe.fixtures import box_signed_distance

LO, HI = np.array([-0.2, 0.1, -0.4]), np.array([0.3, 0.5, 0.2])


def _corners_and_edges():
    """(c, n): each of the 8 corners with its diagonal normal, each of the 12 edges' midpoints with
    the normal halfway between its two faces (and, on the edges, tilted towards one face)."""
    out = []
    for signs in itertools.product((-1, 1), repeat=3):
        c = np.where(np.array(signs) > 0, HI, LO)
        out.append((c, np.array(signs, float) / math.sqrt(3)))
    for axis in range(3):                                   # the edge runs along this axis
        for s1, s2 in itertools.product((-1, 1), repeat=2):
            others = [k for k in range(3) if k != axis]
            c = (LO + HI) / 2
            n = np.zeros(3)
            for k, s in zip(others, (s1, s2)):
                c[k] = HI[k] if s > 0 else LO[k]
                n[k] = s
            out.append((c, n / np.linalg.norm(n)))
            tilted = n.copy()
            tilted[others[0]] *= 3.0
            out.append((c, tilted / np.linalg.norm(tilted)))
    return out


def _perpendicular(n, rng):
    """A random unit vector e ⊥ n, not along any box axis (so the nearest point is unique)."""
    while True:
        e = rng.normal(size=3)
        e -= (e @ n) * n
        e /= np.linalg.norm(e)
        if np.abs(e).min() > 0.1:
            return e


@pytest.mark.parametrize("where", ["interior", "start", "end"])
def test_a_segment_passing_a_corner_or_edge_at_a_known_distance(where):
    rng = np.random.default_rng({"interior": 1, "start": 2, "end": 3}[where])
    a, b, want_w, want_n, want_t, want_d = [], [], [], [], [], []
    for c, n in _corners_and_edges():
        for delta in (2e-9, 1e-6, 1e-3, 0.05, 0.4):
            for _ in range(3):
                e = _perpendicular(n, rng)
                L = rng.uniform(0.05, 2.0)
                w = c + delta * n
                if where == "interior":
                    t0 = rng.uniform(0.05, 0.95)
                    p, q = w - t0 * L * e, w + (1 - t0) * L * e
                else:                                  # leaving (or arriving) at an angle, away from the box
                    away = (e + rng.uniform(0.1, 1.0) * n)
                    away /= np.linalg.norm(away)
                    p, q = w, w + L * away
                    t0 = 0.0
                    if where == "end":
                        p, q, t0 = q, p, 1.0
                a.append(p), b.append(q), want_w.append(w), want_n.append(n), want_t.append(t0), want_d.append(delta)
    P = len(a)
    r = segment_box(np.array(a), np.array(b), np.tile(LO, (P, 1)), np.tile(HI, (P, 1)))
    want_d = np.array(want_d)
    np.testing.assert_allclose(r.distance, want_d, rtol=1e-9, atol=2e-15)
    np.testing.assert_allclose(r.witness, np.array(want_w), rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.normal, np.array(want_n), rtol=0, atol=1e-6)
    np.testing.assert_allclose(r.t, np.array(want_t), rtol=0, atol=1e-9)
    assert P > 400


def _reference_min(a, b, lo, hi, iterations=120):
    """min over t ∈ [0, 1] of box_signed_distance(a + t (b − a)): ternary search (the function is
    convex in t), vectorised over the pairs, plus the two ends."""
    u = b - a
    f = lambda t: box_signed_distance(a + t[:, None] * u, lo, hi)   # noqa: E731
    left, right = np.zeros(len(a)), np.ones(len(a))
    for _ in range(iterations):
        m1 = left + (right - left) / 3
        m2 = right - (right - left) / 3
        lower = f(m1) < f(m2)
        right = np.where(lower, m2, right)
        left = np.where(lower, left, m1)
    return np.min([f(left), f((left + right) / 2), f(right), f(np.zeros(len(a))), f(np.ones(len(a)))], axis=0)


def test_grid_segments_with_exact_unit_and_zero_components_are_the_exact_minimum():
    """Segments between points of a quarter-metre grid around the unit box: direction components
    exactly 0, ±0.25, ±1, ..., ends on faces, edges and corners, crossing slabs at breakpoints."""
    rng = np.random.default_rng(16)
    grid = np.arange(-1.0, 2.01, 0.25)
    P = 6000
    a = rng.choice(grid, (P, 3))
    b = rng.choice(grid, (P, 3))
    # a family with one component exactly 1: from inside one slab to outside it, passing an edge
    extra_a = [[0.5, 1.5, 0.5], [0.5, -0.5, 0.5], [0.25, 1.75, -0.5], [0.5, 1.5, 1.5]]
    extra_b = [[1.5, 0.7, 0.5], [1.5, 0.3, 0.5], [1.25, 1.25, 0.25], [-0.5, 0.75, 1.25]]
    a = np.vstack([extra_a, a])
    b = np.vstack([extra_b, b])
    lo, hi = np.zeros((len(a), 3)), np.ones((len(a), 3))
    r = segment_box(a, b, lo, hi)
    ref = _reference_min(a, b, lo, hi)
    assert np.isfinite(r.distance).all() and np.isfinite(r.t).all()
    assert (r.distance <= ref + ROUNDING).all()            # never above the minimum (it is one)
    assert (r.distance >= ref - ROUNDING).all(), np.flatnonzero(r.distance < ref - ROUNDING)[:5]
    assert ((r.t >= 0) & (r.t <= 1)).all()
    np.testing.assert_array_equal(r.witness, a + r.t[:, None] * (b - a))
    np.testing.assert_allclose(box_signed_distance(r.witness, lo, hi), r.distance, rtol=0, atol=1e-15)
    assert (np.abs(b - a) == 1.0).any(axis=1).sum() > 500 and ((b - a) == 0.0).any(axis=1).sum() > 500


def _at_distance(x, y):
    """A point outside a box's edge at offsets (x, y) from it (the box [−1, 0]³): its segment of
    length 0 and a short segment along the edge (z), as two pairs."""
    p = np.array([x, y, -0.5])
    a = np.array([p, p])
    b = np.array([p, p + [0.0, 0.0, 0.25]])
    lo, hi = np.full((2, 3), -1.0), np.zeros((2, 3))
    return a, b, lo, hi


def test_touch_is_inclusive_a_pair_at_exactly_touch_takes_the_linear_programme():
    """At a computed outside distance of exactly TOUCH the pair goes to the linear programme, whose
    value is the largest face gap (≤ the Euclidean distance: never optimistic); just above TOUCH the
    Euclidean distance stays."""
    found = None
    for x in np.linspace(5.0e-10, 7.0e-10, 20001):     # offsets whose Euclidean norm rounds to TOUCH exactly
        y = math.sqrt(TOUCH**2 - x * x)
        for yy in (y, math.nextafter(y, 0), math.nextafter(y, 1)):
            if math.sqrt(x * x + yy * yy) == TOUCH and abs(x - yy) > 1e-10:
                found = (float(x), yy)
                break
        if found:
            break
    assert found is not None
    x, y = found
    r = segment_box(*_at_distance(x, y))
    assert (r.distance == max(x, y)).all()                   # the linear programme: the larger gap
    assert (r.distance < TOUCH).all()
    # just outside TOUCH: the Euclidean distance
    bigger = (x * (1 + 1e-6), y * (1 + 1e-6))
    r = segment_box(*_at_distance(*bigger))
    assert (r.distance == math.sqrt(bigger[0] ** 2 + bigger[1] ** 2)).all()
    assert (r.distance > TOUCH).all()
