"""The exact signed distance between a segment and an axis-aligned box, with its witness point.

For the segment p(t) = a + t·u, u = b − a, t ∈ [0, 1], and the box [lo, hi], the result is

    D = min over t of sd(p(t)),        t* a minimiser,    w = p(t*),

sd the box's Euclidean signed distance (the distance outside, minus the depth inside;
``qpsafe.fixtures.box_signed_distance``). sd is convex (the signed distance to a convex set), so
t ↦ sd(p(t)) is convex on [0, 1] and its minimum is found exactly, in two cases:

* **the segment meets the box** — inside the closed box sd = g, g(p) = max of the six affine face
  gaps (p_x − hi_x, lo_x − p_x, …), and g > 0 outside it. g(p(t)) is a maximum of six affine
  functions of t, so its minimum over [0, 1] lies at t = 0, t = 1 or where two of them cross
  (15 pairs): 17 candidates, the exact minimum of a 1-D linear programme. If that minimum is ≤ 0
  the segment meets the box and D = min g (every point outside has sd > 0 ≥ D): minus the depth of
  the segment's deepest point. (This is not coal's penetration depth, the least translation that
  separates the capsule: that is at least as large.)
* **the segment misses the box** (computed first; a pair whose result is ≤ ``TOUCH`` = 1 nm, where
  rounding at a breakpoint could hide an entry into the box, goes to the linear programme above,
  whose min g is then ≤ the Euclidean value: never optimistic) — f(t) = ‖p(t) − Π(p(t))‖², Π the projection on the box (the
  clamp), is convex and C¹ with f'(t)/2 = s(t) = (p(t) − Π(p(t)))·u, continuous and
  non-decreasing, and affine between the breakpoints where one coordinate of p(t) crosses lo or hi
  (at most six). With the breakpoints and 0, 1 sorted, t* = 0 if s(0) ≥ 0, t* = 1 if s(1) ≤ 0,
  else the zero of s on the first piece where s changes sign, found by linear interpolation — exact
  because s is affine there — or, where a breakpoint's computed point is strictly nearer the box
  (rounding at a breakpoint can give s there the wrong sign when the segment approaches a face very
  obliquely; found by an independent review, tests/test_segment_box_certified.py), the first such
  breakpoint. D = ‖w − Π(w)‖.

The normal ``n`` is the outward unit gradient of sd at the witness: (w − Π(w))/‖w − Π(w)‖ outside;
inside or on the surface, the outward normal of the face whose gap attains g (the first of
+x, −x, +y, −y, +z, −z on a tie). Where the witness is not unique (the segment parallel to a face,
or lying in the box), t* is the first minimiser found, a deterministic function of the inputs.

Everything is vectorised over P pairs (leading axis). Rounding: D is computed from correctly
rounded operations on coordinates of at most a few metres, so it is within a few 1e-16 m of the
exact minimum (an interpolated t* off by δ changes f by O(δ²) only); callers that need a
conservative clearance subtract ``ROUNDING`` (1e-12 m), which covers it with room to spare.
Checked against dense sampling and against coal (hpp-fcl) in tests/test_barriers.py.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

ROUNDING = 1e-12          # metres: an upper bound on |computed D − exact D| (module docstring)
TOUCH = 1e-9              # metres: a pair whose outside distance comes out at most this runs the LP

# the 15 pairs (j, k) of the six face gaps, and the face axes and signs (+x, −x, +y, −y, +z, −z)
_J, _K = np.triu_indices(6, 1)
_SIGN = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
_AXIS = np.array([0, 0, 1, 1, 2, 2])
_FACE_N = np.zeros((6, 3))
_FACE_N[np.arange(6), _AXIS] = _SIGN


class SegmentBoxDistance(NamedTuple):
    """The signed distance of P segments to P boxes (all arrays have the pairs on axis 0)."""

    distance: np.ndarray   # (P,) D, metres: > 0 apart, ≤ 0 when the segment meets the box
    t: np.ndarray          # (P,) t* ∈ [0, 1]: the witness w = a + t*·(b − a)
    witness: np.ndarray    # (P, 3) w
    normal: np.ndarray     # (P, 3) outward unit normal of the box's signed distance at w


def _gaps(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The six face gaps (..., 6): p_x − hi_x, lo_x − p_x, p_y − hi_y, … (max = g, module doc)."""
    out = np.empty(p.shape[:-1] + (6,))
    out[..., 0::2] = p - hi
    out[..., 1::2] = lo - p
    return out


def _meets(a: np.ndarray, u: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """min over t ∈ [0, 1] of g(a + t u) and a minimiser: the 1-D linear programme (module doc)."""
    P = a.shape[0]
    alpha = _gaps(a, lo, hi)                               # (P, 6): g's six affine pieces at t = 0
    beta = np.empty((P, 6))
    beta[:, 0::2] = u
    beta[:, 1::2] = -u
    den = beta[:, _K] - beta[:, _J]
    cand = np.zeros((P, 17))
    cand[:, 1] = 1.0
    np.divide(alpha[:, _J] - alpha[:, _K], den, out=cand[:, 2:], where=den != 0.0)   # the 15 crossings
    np.maximum(cand, 0.0, out=cand)
    np.minimum(cand, 1.0, out=cand)
    gval = (alpha[:, None, :] + beta[:, None, :] * cand[:, :, None]).max(axis=2)
    best = gval.argmin(axis=1)
    rows = np.arange(P)
    return gval[rows, best], cand[rows, best]


def _sqnorm(v: np.ndarray) -> np.ndarray:
    """|v|² of rows v (..., 3) as ``segment_box`` sums them: (x² + z²) + y² (np.einsum's order; the C++ twin's)."""
    return np.einsum("pc,pc->p", v.reshape(-1, 3), v.reshape(-1, 3)).reshape(v.shape[:-1])


def segment_box(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> SegmentBoxDistance:
    """D, t*, w and n of segments [a, b] (P, 3) against boxes [lo, hi] (P, 3) (module docstring)."""
    a = np.asarray(a, float)
    u = np.asarray(b, float) - a
    P = a.shape[0]
    rows8 = np.arange(0, 8 * P, 8)

    # the segment misses the box: the zero of s(t) = (p − Π(p))·u over the sorted breakpoints
    ts = np.zeros((P, 8))
    ts[:, 7] = 1.0
    nz = u != 0.0
    np.divide(lo - a, u, out=ts[:, 1:4], where=nz)         # (where u_c = 0: no breakpoint, t = 0)
    np.divide(hi - a, u, out=ts[:, 4:7], where=nz)
    np.maximum(ts, 0.0, out=ts)
    np.minimum(ts, 1.0, out=ts)
    ts.sort(axis=1)
    pts = a[:, None, :] + ts[:, :, None] * u[:, None, :]                     # (P, 8, 3)
    off = pts - np.minimum(np.maximum(pts, lo[:, None, :]), hi[:, None, :])  # p − Π(p)
    s = np.einsum("pkc,pc->pk", off, u)                                      # (P, 8), non-decreasing
    up = s >= 0.0
    k = np.where(up[:, 7], up.argmax(axis=1), 7)          # first breakpoint with s ≥ 0 (none: t* = 1)
    km = np.maximum(k - 1, 0)
    k += rows8
    km += rows8
    sf, tf = s.ravel(), ts.ravel()
    s0, s1 = sf[km], sf[k]
    t0, t1 = tf[km], tf[k]
    t = t1.copy()                                         # k = 0 (s(0) ≥ 0): t* = 0; no zero: t* = 1
    lin = (k > 0) & (s1 > s0)
    np.divide(s0 * (t1 - t0), s1 - s0, out=t, where=lin)
    np.subtract(t0, t, out=t, where=lin)                  # t0 − s0 (t1 − t0)/(s1 − s0): the zero of s
    np.minimum(np.maximum(t, t0, out=t), t1, out=t)
    # a breakpoint nearer than the interpolated t* wins (rounding: at a breakpoint the computed point
    # can land one rounding outside the slab it leaves, giving s there the wrong sign; t* then sits
    # on a piece the segment is still approaching the box along — D overstated by up to ~1e-16 m²/D)
    w = a + t[:, None] * u
    cw = w - np.minimum(np.maximum(w, lo), hi)
    d2 = _sqnorm(cw)
    dk = _sqnorm(off)                                     # (P, 8) squared distances at the breakpoints
    kb = dk.argmin(axis=1)
    rows = np.arange(P)
    nearer = dk[rows, kb] < d2                            # (the first least breakpoint; a + t·u there is pts)
    if nearer.any():
        t = np.where(nearer, ts[rows, kb], t)
        w[nearer], cw[nearer], d2[nearer] = pts[rows, kb][nearer], off[rows, kb][nearer], dk[rows, kb][nearer]
    distance = np.sqrt(d2)
    apart = distance > TOUCH
    if not apart.all():
        # the segment meets the box, or (rounding) may: D = min g, the deepest point (module doc)
        i = np.flatnonzero(~apart)
        g_min, t_in = _meets(a[i], u[i], lo[i], hi[i])
        distance[i] = g_min
        t[i] = t_in
        w[i] = a[i] + t_in[:, None] * u[i]
    normal = _FACE_N[_gaps(w, lo, hi).argmax(axis=1)]     # inside or on the surface: the max face
    np.divide(cw, distance[:, None], out=normal, where=apart[:, None])
    return SegmentBoxDistance(distance=distance, t=t, witness=w, normal=normal)
