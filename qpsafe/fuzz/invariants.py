"""What must hold every tick of the closed loop, checked on the TRUE state, between ticks too.

Per tick, for the true poses q (before) and q' (after) of :class:`.plant.Tick`:

1. outputs finite: the joint command q̇ and the law's V_cmd;
2. joint velocity: |q̇_i| ≤ q̇max_i (relative tolerance ``VELOCITY_RTOL``);
3. joint position: q'_i ∈ [q_min,i − ``JOINT_TOLERANCE``, q_max,i + ``JOINT_TOLERANCE``];
4. fixtures: every control point's clearance c ≥ −``TOLERANCE`` at q', and along the tick's path
   q(τ) = q + τ (q' − q), τ ∈ [0, 1] (the plant moves on that joint-space line);
5. the monitor: a tick record that says which path ran (QP mode) must name an accepted one;
6. the body: every capsule of the arm file (upper arm, forearm, hand to the fingertips; the
   set-up's radii, less its exempted pairs) outside every keep-out, and each ``workspace = true``
   capsule (the hand) inside the workspace — at q' and along the tick's path, as in 4.

Clearance c is geometric truth: for a keep-out box the Euclidean signed distance to the box
(> 0 outside), for the workspace minus it (> 0 inside) — the same numbers as qpsafe.report.

**Between ticks (no tunnelling).** The checks bound the path, not only its samples. A revolute
joint i turns the control point about an axis through joint i's origin, so
|p(q_a) − p(q_b)| ≤ Σ_i R_i |q_a,i − q_b,i| with R_i the sum of the link offsets from joint i to
the point (``reach``, read off the Pinocchio model: a valid bound for every q). c is 1-Lipschitz in
p, so over a sub-interval with end clearances c_a, c_b and bound ρ = Σ R_i |Δq_i| the clearance
stays ≥ (c_a + c_b − ρ)/2. When that bound is not ≥ −TOLERANCE the interval is bisected (an FK at the
midpoint), down to ρ ≤ TOLERANCE. So a tick either passes with min_τ c(τ) ≥ −1.5·TOLERANCE proven,
or a sample with c < −TOLERANCE is found: a thin box cannot be stepped over.

**Grazing paths (second order).** Along a path that skims a face a few nm away, the Lipschitz bound
needs ρ below that distance: thousands of bisections. A second bound settles such intervals in a
few: p(τ) departs from its chord by at most M·h²/8 (h = tb − ta), where ‖p''‖ ≤ M =
Σ_ij R_later(i,j) |Δq_i||Δq_j| (∂²p/∂q_i∂q_j = ω_i × (ω_j × (p − o_j)) for i before j, of norm ≤ R_j;
R of the later joint = min(R_i, R_j) on a serial chain). Every face distance d_e is affine and
1-Lipschitz in p, so on the interval d_e ≥ min(d_e(p_a), d_e(p_b)) − M·h²/8. A keep-out's clearance
is ≥ max_e d_e (outside faces), a keep-in's is ≥ φ(min_e f_e) (inside faces; φ(x) = x for x ≥ 0,
√3·x below: the Euclidean depth outside is at most √3 times the worst face excess). An interval is
proven clear when either bound is ≥ −TOLERANCE.

**Capsules, computed independently of the barriers.** A capsule is the set of points within r of
the segment p(t) = a + t(b − a), t ∈ [0, 1], its ends two frames of one link (this module's own
Pinocchio FK, not qpsafe.barriers). Against a keep-out its clearance is c = min_t sd(p(t)) − r, sd
the box's Euclidean signed distance (:func:`box_sd`, this module's). It is found by a different
method from the barriers' exact breakpoint/LP solution (qpsafe/barriers/segment_box.py):

* *dense samples with a Lipschitz bound* — sd is 1-Lipschitz in p and p(t) moves L = |b − a| per
  unit t, so with ``SEGMENT_SAMPLES`` equally spaced samples s_k, on each piece
  sd ≥ (s_k + s_k+1 − L/(N − 1))/2: a proven lower bound, and min_k s_k an upper bound (a point of
  the capsule's axis at that depth exists);
* *a zoom on the minimum* where that lower bound does not prove the pair clear: sd is convex
  (the signed distance of a convex set), so t ↦ sd(p(t)) is convex and a minimiser lies between
  the two neighbours of the least sample (the first, on a tie); the bracket is sampled again at N
  points, ``ZOOM_LEVELS`` times (1/16 of the width each), down to below 1e-12 of the axis, and
  min ≥ sd(x) − L·(v − u) for the least sample x in the last bracket [u, v].

A breach is reported only from a sample (the upper bound), so a false alarm cannot come from the
bounds; a breach is missed only if both bounds are wrong. Against the workspace a capsule is
inside iff both end balls are (the box is convex and the capsule is the hull of those balls):
c = min(−sd(a), −sd(b)) − r, exact. Both are 1-Lipschitz in the ends jointly (a point at fixed t
moves by at most max(|Δa|, |Δb|)), so along a tick c is ρ-Lipschitz with ρ = Σ_i max(R_i(a),
R_i(b)) |Δq_i| and the path is bisected by the rule of "Between ticks", with the second-order
bound of "Grazing paths" on each end's face distances (a face distance is affine along the
axis, so over the capsule it is least at an end: a keep-out's clearance is ≥ max over faces of
the lesser end's, a keep-in's the lesser end's own bound); a path neither settles within
``BODY_BISECTIONS`` is reported as unproven. Paper mode guards the hand point only: its body breaches are a class of their own
(mechanism ``body``).

**Many ticks at once.** :meth:`Checker.check_many` gives :meth:`Checker.check`'s findings on a run
of ticks: a vectorised screen clears the ticks on which check() would not bisect (every test
above before its bisection, with a ``SCREEN_SLACK`` margin), check() itself takes the rest.

**Tolerance.** ``TOLERANCE`` = 1e-9 m is the only allowance on the fixtures. QP mode's guarantee
(the margin argument of the proofs, issue 5) is c ≥ 0 in exact arithmetic for the true state, its
margin m absorbing linearisation and the stated disturbances; the monitor's row check is proven
up to eps = 2^-40 (proofs/constants.toml), and binary64 forward kinematics of a < 1 m chain
errs by ~1e-15 m. 1e-9 m sits well above both rounding effects and far below any physical
margin (mm), so it forgives rounding and nothing else.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from ..arm import Arm
from ..config import Config
from ..fixtures import box_signed_distance, compile_planes
from ..native import frame_positions, segment_minimum_kernel
from .plant import Tick, TickList, Ticks

TOLERANCE = 1e-9          # m, on every clearance (see the module docstring)
JOINT_TOLERANCE = 1e-9    # rad, on the Table I joint ranges
VELOCITY_RTOL = 1e-9      # relative, on the joint velocity limits
SQRT3 = 3.0 ** 0.5
MAX_BISECTIONS = 4096     # per tick and fixture; reached only by a path grazing a face for long
BODY_BISECTIONS = 256     # per tick and body pair (each costs an FK and a capsule distance)
SEGMENT_SAMPLES = 33      # samples along a capsule's axis (module docstring, "Capsules")
ZOOM_LEVELS = 9           # zooms on a capsule's minimum, 1/16 each: a bracket of 16^-10 < 1e-12 of the axis
SCREEN_SLACK = 1e-12      # m: check_many's screen sends a tick to check() this much before check() would bisect
_SAMPLES_T = np.linspace(0.0, 1.0, SEGMENT_SAMPLES)   # the samples' parameters (segment_minimum)


@dataclass(frozen=True)
class Fixture:
    name: str
    lo: np.ndarray
    hi: np.ndarray
    keep_in: bool

    def clearance(self, p: np.ndarray) -> np.ndarray:
        sd = box_signed_distance(p, self.lo, self.hi)
        return -sd if self.keep_in else sd

    def faces(self, p: np.ndarray) -> np.ndarray:
        """The six face distances at p, positive on the allowed side: inside (hi − p, p − lo) for
        the workspace, outside (p − hi, lo − p) for a keep-out. Each is affine, 1-Lipschitz in p."""
        f = np.concatenate((self.hi - p, p - self.lo))
        return f if self.keep_in else -f

    def face_bound(self, f: np.ndarray) -> float:
        """A lower bound on the clearance from lower bounds f on the six face distances (module doc)."""
        if self.keep_in:
            x = float(f.min())
            return x if x >= 0.0 else SQRT3 * x
        return float(f.max())


@dataclass(frozen=True)
class ControlPoint:
    name: str
    frame: int
    fixtures: tuple[Fixture, ...]
    reach: np.ndarray  # (nq,) R_i: |∂p/∂q_i| ≤ R_i for every q
    radius: float = 0.0  # the clearance the point must keep (its bulk), m


@dataclass(frozen=True)
class BodyPair:
    """A capsule of the arm file against one fixture it must keep clear of (the set-up's radius)."""

    capsule: str
    fixture: Fixture
    frame_a: int
    frame_b: int
    radius: float
    reach: np.ndarray  # (nq,) max(R_i(a), R_i(b)): the capsule's clearance is Lipschitz with it
    reach_a: np.ndarray  # (nq,) R_i of each end alone (the second-order bound's matrices)
    reach_b: np.ndarray


def box_sd(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The Euclidean signed distance of points p (..., 3) to boxes [lo, hi] (broadcast): the
    distance outside, minus the depth inside."""
    e = np.abs(p - (lo + hi) * 0.5) - (hi - lo) * 0.5
    return np.sqrt(np.sum(np.maximum(e, 0.0) ** 2, axis=-1)) + np.minimum(np.max(e, axis=-1), 0.0)


def segment_minimum(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                    refine: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) bounds on min over t ∈ [0, 1] of sd(a + t(b − a)) for P segments and boxes
    (P, 3; lo, hi and refine broadcast): dense samples with their Lipschitz bound, then, on the
    pairs whose lower bound is below ``refine`` (P,), a zoom on the convex minimum (module
    docstring, "Capsules"). ``upper`` is a sample: a point of the segment at that signed distance
    exists. Compiled (native/check.cpp: :func:`segment_minimum_numpy`'s operations in order, bit
    for bit, tests/test_fuzz_rollout.py) when the extension is there."""
    kernel = segment_minimum_kernel()
    if kernel is None:
        return segment_minimum_numpy(a, b, lo, hi, refine)
    a = np.ascontiguousarray(a, dtype=float)
    P = len(a)
    c = np.ascontiguousarray
    lower, upper = np.empty(P), np.empty(P)
    kernel(a, c(np.broadcast_to(b, a.shape), float), c(np.broadcast_to(lo, a.shape), float),
           c(np.broadcast_to(hi, a.shape), float), c(np.broadcast_to(refine, (P,)), float), _SAMPLES_T, ZOOM_LEVELS,
           lower, upper)
    return lower, upper


def segment_minimum_numpy(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                          refine: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`segment_minimum` in numpy: the reference."""
    N = SEGMENT_SAMPLES
    t = np.linspace(0.0, 1.0, N)
    u = b - a
    L = np.sqrt(u[:, 0] * u[:, 0] + u[:, 1] * u[:, 1] + u[:, 2] * u[:, 2])   # (in this order: the C++ too)
    s = box_sd(a[:, None, :] + t[None, :, None] * u[:, None, :], lo[:, None, :], hi[:, None, :])
    lower = ((s[:, :-1] + s[:, 1:]) * 0.5).min(axis=1) - L / (2 * (N - 1))
    k = s.argmin(axis=1)
    upper = s[np.arange(len(s)), k]
    i = np.flatnonzero(lower < refine)
    if len(i):
        ai, ui, loi, hii = a[i][:, None, :], u[i][:, None, :], lo[i][:, None, :], hi[i][:, None, :]
        rows = np.arange(len(i))
        left, width = t[np.maximum(k[i] - 1, 0)], t[np.minimum(k[i] + 1, N - 1)] - t[np.maximum(k[i] - 1, 0)]
        best = upper[i]
        for _ in range(ZOOM_LEVELS):
            # sd along the segment is convex: a minimiser lies between the least sample's neighbours
            x = left[:, None] + width[:, None] * t[None, :]
            f = box_sd(ai + x[:, :, None] * ui, loi, hii)
            kk = f.argmin(axis=1)
            best = np.minimum(best, f[rows, kk])
            lo_k, hi_k = np.maximum(kk - 1, 0), np.minimum(kk + 1, N - 1)
            left, width = x[rows, lo_k], x[rows, hi_k] - x[rows, lo_k]
        upper[i] = best
        lower[i] = np.maximum(lower[i], best - L[i] * width)
    return lower, upper


def body_pairs(cfg: Config, arm: Arm) -> list[BodyPair]:
    """Every capsule of the arm against every keep-out, and each ``workspace`` capsule against the
    workspace, with the set-up's radii, less the set-up's exempted pairs (``[[exemption]]``)."""
    ws = Fixture(cfg.workspace.name, cfg.workspace.lo, cfg.workspace.hi, True)
    kos = [Fixture(b.name, b.lo, b.hi, False) for b in cfg.keepouts]
    body = getattr(cfg, "body", None)
    radii = dict(getattr(body, "radius", ()))
    exempt = {(e.capsule, e.fixture) for e in getattr(body, "exemptions", ())}
    out = []
    for cap in getattr(arm, "capsules", ()):
        wa, wb = reach_bounds(arm, cap.frame_a), reach_bounds(arm, cap.frame_b)
        r = float(radii.get(cap.name, cap.radius))
        for fx in ([ws] if cap.workspace else []) + kos:
            if (cap.name, fx.name) not in exempt:
                out.append(BodyPair(cap.name, fx, cap.frame_a, cap.frame_b, r, np.maximum(wa, wb), wa, wb))
    return out


@dataclass(frozen=True)
class Violation:
    kind: str          # keepout | workspace | joint-position | joint-velocity | non-finite | monitor
    what: str          # the fixture or joint or output concerned
    point: str         # the control point ("" when not a point's)
    amount: float      # by how much: m of depth, rad or rad/s beyond the limit
    tick: int
    t: float
    tau: float         # where in the tick: 1.0 at its end, < 1 between ticks
    mode: str
    mechanism: str = ""
    detail: dict[str, Any] = field(default_factory=dict)

    @property
    def key(self) -> str:
        """The breach class: what kind of invariant, and how it came about."""
        return f"{self.kind}/{self.mechanism}" if self.mechanism else self.kind

    def to_json(self) -> dict[str, Any]:
        return {"class": self.key, "kind": self.kind, "what": self.what, "point": self.point,
                "amount": self.amount, "tick": self.tick, "t": self.t, "tau": self.tau, "mode": self.mode,
                "mechanism": self.mechanism, "detail": self.detail}


def reach_bounds(arm: Arm, frame: int) -> np.ndarray:
    """R_i of the module docstring for one frame: link offsets summed from joint i out to the frame."""
    m = arm.model
    fr = m.frames[frame]
    R = np.zeros(m.nq)
    acc = float(np.linalg.norm(fr.placement.translation))
    j = fr.parentJoint
    while j > 0:
        name = m.joints[j].shortname()
        if not name.startswith(("JointModelR", "JointModelRevolute")):
            raise ValueError(f"reach bound for joint type {name}: the fuzzer supports revolute joints only")
        R[m.joints[j].idx_q] = acc
        acc += float(np.linalg.norm(m.jointPlacements[j].translation))
        j = m.parents[j]
    return R


def control_points(cfg: Config, arm: Arm) -> list[ControlPoint]:
    """The points the invariants watch: the endpoint, and every ``[[control_point]]`` of the config.

    Each is checked against every keep-out, and against the workspace when its table says
    ``workspace = true`` (the endpoint always is); a point's ``radius`` (its bulk) is part of the
    clearance it must keep: c ≥ radius.
    """
    ws = Fixture(cfg.workspace.name, cfg.workspace.lo, cfg.workspace.hi, True)
    kos = tuple(Fixture(b.name, b.lo, b.hi, False) for b in cfg.keepouts)
    listed = {cp.frame: cp for cp in getattr(cfg, "control_points", ())}
    end = listed.get("endpoint")
    out = [ControlPoint("endpoint", arm.named["endpoint"], (ws, *kos), reach_bounds(arm, arm.named["endpoint"]),
                        float(getattr(end, "radius", 0.0)))]
    for name, cp in listed.items():
        if name == "endpoint":
            continue
        frame = arm.frame_id(name)
        fx = ((ws,) if getattr(cp, "workspace", True) else ()) + kos
        out.append(ControlPoint(name, frame, fx, reach_bounds(arm, frame), float(getattr(cp, "radius", 0.0))))
    return out


class Checker:
    """Checks ticks of one closed loop in order; keeps the clearances of the last true pose."""

    def __init__(self, cfg: Config, arm: Arm, zoom_below: float = 0.0):
        """``zoom_below`` (m): body pairs whose sampled lower bound is below their floor plus this
        are computed exactly (the zoom; 0: only where a breach is possible). A campaign raises it
        to make its least body clearance (``least_body``) exact near the fixtures."""
        self.cfg, self.arm = cfg, arm
        self.zoom_below = float(zoom_below)
        self.least_body: dict[str, float] = {}   # per capsule, the least clearance at a tick's end seen
        self.points = control_points(cfg, arm)
        self.vmax = np.broadcast_to(cfg.controller.max_joint_velocity, (arm.nq,))
        self._frames = [cp.frame for cp in self.points]
        self.planes = compile_planes(cfg.workspace, list(cfg.keepouts))  # for classify's footprints
        # every (point, fixture) pair stacked: clearance = sign · box_signed_distance − radius
        pairs = [(i, j, f) for i, cp in enumerate(self.points) for j, f in enumerate(cp.fixtures)]
        self._pairs = [(i, j) for i, j, _ in pairs]
        self._pt = np.array([i for i, _, _ in pairs])
        self._lo = np.array([f.lo for _, _, f in pairs])
        self._hi = np.array([f.hi for _, _, f in pairs])
        self._sign = np.array([-1.0 if f.keep_in else 1.0 for _, _, f in pairs])
        self._rad = np.array([self.points[i].radius for i, _, _ in pairs])
        self._reach = np.array([self.points[i].reach for i, _, _ in pairs])
        # per point, R_later(i, j) = min(R_i, R_j): the second-order bound's matrix (module doc)
        self._curv = [np.minimum.outer(cp.reach, cp.reach) for cp in self.points]
        # the body: every capsule/fixture pair (body_pairs), its end frames after the points' frames
        self.body = body_pairs(cfg, arm)
        caps = []
        for bp in self.body:
            for f in (bp.frame_a, bp.frame_b):
                if f not in caps:
                    caps.append(f)
        self._body_frames = caps
        self._ia = np.array([caps.index(bp.frame_a) for bp in self.body], dtype=np.intp)
        self._ib = np.array([caps.index(bp.frame_b) for bp in self.body], dtype=np.intp)
        self._body_lo = np.array([bp.fixture.lo for bp in self.body]).reshape(-1, 3)
        self._body_hi = np.array([bp.fixture.hi for bp in self.body]).reshape(-1, 3)
        self._body_in = np.array([bp.fixture.keep_in for bp in self.body], dtype=bool)
        self._body_r = np.array([bp.radius for bp in self.body], float)
        self._body_reach = np.array([bp.reach for bp in self.body]).reshape(-1, arm.nq)
        # per body pair, the least clearance allowed: 0, or a start's (negative) clearance (allow_start)
        self.body_floor = np.zeros(len(self.body))
        self._fk_many = frame_positions(arm.model, self._frames + self._body_frames)
        self._prev: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.bisections = 0
        self.unproven = 0        # paths the bisection budget could not settle (reported, marked)

    # -- geometry ----------------------------------------------------------------------------------
    def positions_many(self, Q: np.ndarray) -> np.ndarray:
        """(T, frames, 3): the points' frames, then the capsule ends', at each pose of Q (T, n):
        compiled (native/check.cpp, Pinocchio's forwardKinematics from C++) when the extension is
        there, else this module's Pinocchio calls; the same numbers (tests/test_fuzz_rollout.py)."""
        frames = self._frames + self._body_frames
        X = np.empty((len(Q), len(frames), 3))
        if self._fk_many is not None:
            self._fk_many(np.ascontiguousarray(Q, dtype=float), X)
            return X
        m, d = self.arm.model, self.arm.data
        for i in range(len(Q)):
            pin.forwardKinematics(m, d, Q[i])
            for j, f in enumerate(frames):
                X[i, j] = pin.updateFramePlacement(m, d, f).translation
        return X

    def positions(self, q: np.ndarray) -> np.ndarray:
        m, d = self.arm.model, self.arm.data
        pin.forwardKinematics(m, d, q)
        return np.array([pin.updateFramePlacement(m, d, f).translation for f in self._frames])

    def pair_clearances(self, q: np.ndarray) -> np.ndarray:
        """The clearance of every (point, fixture) pair at q, stacked (one vectorised pass)."""
        p = self.positions(q)[self._pt]
        centre, half = (self._lo + self._hi) * 0.5, (self._hi - self._lo) * 0.5
        e = np.abs(p - centre) - half
        sd = np.sqrt(np.sum(np.maximum(e, 0.0) ** 2, axis=1)) + np.minimum(np.max(e, axis=1), 0.0)
        return self._sign * sd - self._rad

    def body_ends(self, q: np.ndarray) -> np.ndarray:
        """The capsule end frames' positions at q (``_body_frames`` order), this module's own FK."""
        m, d = self.arm.model, self.arm.data
        pin.forwardKinematics(m, d, q)
        return np.array([pin.updateFramePlacement(m, d, f).translation for f in self._body_frames]).reshape(-1, 3)

    def body_bounds(self, q: np.ndarray, which: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) bounds on the clearance of every body pair at q (or of the pairs ``which``):
        upper from a point of the capsule, lower proven (module docstring, "Capsules")."""
        sel = np.arange(len(self.body)) if which is None else np.asarray(which, dtype=np.intp)
        E = self.body_ends(q)
        a, b = E[self._ia[sel]], E[self._ib[sel]]
        lo, hi, r, inside = self._body_lo[sel], self._body_hi[sel], self._body_r[sel], self._body_in[sel]
        lower, upper = np.empty(len(sel)), np.empty(len(sel))
        if inside.any():   # kept in: both end balls inside (convex box): exact
            c = np.minimum(-box_sd(a[inside], lo[inside], hi[inside]), -box_sd(b[inside], lo[inside], hi[inside]))
            lower[inside] = upper[inside] = c - r[inside]
        out = ~inside
        if out.any():
            # zoomed where the samples cannot prove the pair above its floor (0, or a start's depth)
            lw, up = segment_minimum(a[out], b[out], lo[out], hi[out],
                                     r[out] + self.body_floor[sel][out] + self.zoom_below)
            lower[out], upper[out] = lw - r[out], up - r[out]
        return lower, upper

    def body_clearances(self, q: np.ndarray) -> np.ndarray:
        """A lower bound on the clearance of every body pair at q: within 1e-12·L of it where the
        pair is breached (or below its floor), else within L/64 (the samples' bound)."""
        return self.body_bounds(q)[0]

    def clearances(self, q: np.ndarray) -> list[np.ndarray]:
        """Per control point, the clearance to each of its fixtures at q."""
        c = self.pair_clearances(q)
        return [c[self._pt == i] for i in range(len(self.points))]

    def start_violations(self, q: np.ndarray) -> list[str]:
        """Why q is not a valid start (a breached fixture or a joint out of range), [] when it is."""
        bad = [f"{cp.name} in {f.name}" for cp, c in zip(self.points, self.clearances(q))
               for f, ci in zip(cp.fixtures, c) if ci < 0.0]
        if self.body:
            bad += [f"{cap} in {fx}" for cap, fx, _ in self.body_breaches(q)]
        if not self.arm.within_limits(q, tol=0.0):
            bad.append("joint out of range")
        return bad

    def body_breaches(self, q: np.ndarray) -> list[tuple[str, str, float]]:
        """(capsule, fixture, clearance) of every body pair q leaves breached (a point of the capsule
        inside a keep-out, or outside the workspace)."""
        up = self.body_bounds(q)[1]
        return [(bp.capsule, bp.fixture.name, float(c)) for bp, c in zip(self.body, up) if c < 0.0]

    def allow_start(self, q: np.ndarray) -> list[tuple[str, str, float]]:
        """Accept a start that leaves body pairs breached (a corpus case found before the body was
        watched): each such pair is then held to its start clearance — a breach is a point of the
        capsule deeper than it began, at a tick's end (such a pair sits at its floor, where the
        path bound could only settle by bisecting to the tolerance) — and the others to 0, at the
        tick's end and along its path. Returns those pairs (body_breaches)."""
        found = self.body_breaches(q)
        up = self.body_bounds(q)[1]
        self.body_floor = np.minimum(up, 0.0)
        return found

    def body_path_minimum(self, r: int, qa: np.ndarray, qb: np.ndarray, ca: float, cb: float):
        """(τ, c, sampled) of a pose on the path qa→qb where body pair r's clearance less its floor
        (``body_floor``; ca, cb are too) is below −TOLERANCE, or None when a bound proves the path
        clear: the Lipschitz one of the points, or the second-order one applied to each end's face
        distances (module docstring, "Grazing paths": a keep-out's capsule clearance is ≥ max over
        faces of the least face distance of its two ends, the face distance being affine along
        the axis; a keep-in's is the lesser of its ends')."""
        bp = self.body[r]
        fx = bp.fixture
        dq = qb - qa
        a = np.abs(dq)
        rho_full = float(bp.reach @ a)
        curv_a = float(a @ np.minimum.outer(bp.reach_a, bp.reach_a) @ a) / 8.0
        curv_b = float(a @ np.minimum.outer(bp.reach_b, bp.reach_b) @ a) / 8.0
        which = np.array([r])
        fl = float(self.body_floor[r])
        m, d = self.arm.model, self.arm.data

        def faces(t: float) -> tuple[np.ndarray, np.ndarray]:
            pin.forwardKinematics(m, d, qa + t * dq)
            return (fx.faces(pin.updateFramePlacement(m, d, bp.frame_a).translation.copy()),
                    fx.faces(pin.updateFramePlacement(m, d, bp.frame_b).translation.copy()))

        def second_order(fa0, fa1, fb0, fb1, h: float) -> float:
            la, lb = np.minimum(fa0, fa1) - curv_a * h * h, np.minimum(fb0, fb1) - curv_b * h * h
            if fx.keep_in:
                return min(fx.face_bound(la), fx.face_bound(lb)) - bp.radius
            return fx.face_bound(np.minimum(la, lb)) - bp.radius

        stack = [(0.0, 1.0, ca, cb, *faces(0.0), *faces(1.0))]
        budget = BODY_BISECTIONS
        while stack:
            ta, tb, c0, c1, fa0, fb0, fa1, fb1 = stack.pop()
            h = tb - ta
            rho = rho_full * h
            if 0.5 * (c0 + c1 - rho) >= -TOLERANCE or rho <= TOLERANCE:
                continue
            if second_order(fa0, fa1, fb0, fb1, h) - fl >= -TOLERANCE:
                continue
            budget -= 1
            self.bisections += 1
            if budget < 0:
                self.unproven += 1
                return (0.5 * (ta + tb), min(c0, c1) - rho / 2, False)
            tm = 0.5 * (ta + tb)
            lower, upper = self.body_bounds(qa + tm * dq, which)
            lower, upper = lower - fl, upper - fl
            if upper[0] < -TOLERANCE:
                return (tm, float(upper[0]), True)
            fam, fbm = faces(tm)
            stack.append((tm, tb, float(lower[0]), c1, fam, fbm, fa1, fb1))
            stack.append((ta, tm, c0, float(lower[0]), fa0, fb0, fam, fbm))
        return None

    def path_minimum(self, cp_index: int, fx_index: int, qa: np.ndarray, qb: np.ndarray,
                     ca: float, cb: float) -> tuple[float, float] | None:
        """(τ, c) of a sample with c < −TOLERANCE on the path qa→qb, or None when the bound holds."""
        cp = self.points[cp_index]
        fx = cp.fixtures[fx_index]
        dq = qb - qa
        a = np.abs(dq)
        rho_full = float(cp.reach @ a)
        curv = float(a @ self._curv[cp_index] @ a) / 8.0     # M/8: chord deviation = curv · h²
        m, d = self.arm.model, self.arm.data

        def at(t: float) -> np.ndarray:
            pin.forwardKinematics(m, d, qa + t * dq)
            return pin.updateFramePlacement(m, d, cp.frame).translation.copy()

        stack = [(0.0, 1.0, ca, cb, fx.faces(at(0.0)), fx.faces(at(1.0)))]
        budget = MAX_BISECTIONS
        while stack:
            ta, tb, c0, c1, f0, f1 = stack.pop()
            h = tb - ta
            rho = rho_full * h
            if 0.5 * (c0 + c1 - rho) >= -TOLERANCE or rho <= TOLERANCE:
                continue
            if fx.face_bound(np.minimum(f0, f1) - curv * h * h) - cp.radius >= -TOLERANCE:
                continue
            budget -= 1
            self.bisections += 1
            if budget < 0:  # give up proving: report the bound as a finding, conservatively,
                self.unproven += 1   # marked "unproven" (no sample inside was found)
                return (0.5 * (ta + tb), min(c0, c1) - rho / 2, False)
            tm = 0.5 * (ta + tb)
            pm = at(tm)
            cm = float(fx.clearance(pm)) - cp.radius
            if cm < -TOLERANCE:
                return (tm, cm, True)
            fm = fx.faces(pm)
            stack.append((tm, tb, cm, c1, fm, f1))
            stack.append((ta, tm, c0, cm, f0, fm))
        return None

    # -- many ticks at once ---------------------------------------------------------------------------
    def check_many(self, ticks: "list[Tick] | Ticks", first: bool = False) -> list[tuple[int, list[Violation]]]:
        """:meth:`check` on consecutive ticks of one closed loop (each tick's q the one before's
        q_next; a list of :class:`.plant.Tick` or the plant's :class:`.plant.Ticks`): (index,
        violations) of every violating tick, or with ``first`` of the first one only, the ticks
        after it not checked (a campaign's example ends there). The same findings,
        ``least_body`` and state after as :meth:`check` tick by tick
        (tests/test_fuzz_invariants.py), faster: a screen computes, for all the ticks at once and
        with this module's own functions, what :meth:`check` tests before it bisects — finite
        outputs, velocity and joint limits, the monitor, every pair's clearance at each tick's end
        and its Lipschitz path bound, every body pair's bounds — with a margin ``SCREEN_SLACK``
        against rounding; a tick that passes all of them has no violation (:meth:`check` would
        find none: it would not even bisect), every other tick goes through :meth:`check` itself."""
        if isinstance(ticks, list):
            ticks = TickList(ticks)
        T = len(ticks)
        hits: list[tuple[int, list[Violation]]] = []
        if T == 0:
            return hits
        if not ticks.chained:
            for i in range(T):                            # (not one chain: tick by tick)
                found = self.check(ticks.tick(i))
                if found:
                    hits.append((i, found))
                    if first:
                        break
            return hits
        Q0, Q1, QD = ticks.q0, ticks.q1, ticks.qdot
        if self._prev is None or not np.array_equal(self._prev[0], Q0[0]):   # (as check() does)
            self._prev = (Q0[0], self.pair_clearances(Q0[0]), self.body_bounds(Q0[0])[0])
        # every frame once per tick: the points', then the capsule ends' (positions, body_ends)
        X = self.positions_many(Q1)
        npt = len(self._frames)
        # the points: pair_clearances, vectorised over the ticks
        p = X[:, :npt][:, self._pt]                                         # (T, pairs, 3)
        centre, half = (self._lo + self._hi) * 0.5, (self._hi - self._lo) * 0.5
        e = np.abs(p - centre) - half
        sd = np.sqrt(np.sum(np.maximum(e, 0.0) ** 2, axis=-1)) + np.minimum(np.max(e, axis=-1), 0.0)
        c_after = self._sign * sd - self._rad
        c_before = np.concatenate((self._prev[1][None, :], c_after[:-1]))
        adq = np.abs(Q1 - Q0)
        bad = (c_after < SCREEN_SLACK - TOLERANCE).any(axis=1)
        bad |= (0.5 * (c_before + c_after - adq @ self._reach.T) < SCREEN_SLACK - TOLERANCE).any(axis=1)
        # the body: body_bounds, vectorised over the ticks (the pairs of all ticks stacked)
        B = len(self.body)
        if B:
            E = X[:, npt:]
            a, b = E[:, self._ia].reshape(-1, 3), E[:, self._ib].reshape(-1, 3)
            lo, hi = np.tile(self._body_lo, (T, 1)), np.tile(self._body_hi, (T, 1))
            r, inside = np.tile(self._body_r, T), np.tile(self._body_in, T)
            fl = self.body_floor
            lower, upper = np.empty(T * B), np.empty(T * B)
            if inside.any():
                cc = np.minimum(-box_sd(a[inside], lo[inside], hi[inside]), -box_sd(b[inside], lo[inside], hi[inside]))
                lower[inside] = upper[inside] = cc - r[inside]
            out = ~inside
            if out.any():
                lw, up = segment_minimum(a[out], b[out], lo[out], hi[out], r[out] + np.tile(fl, T)[out] + self.zoom_below)
                lower[out], upper[out] = lw - r[out], up - r[out]
            b_after, b_sample = lower.reshape(T, B), upper.reshape(T, B)
            b_before = np.concatenate((self._prev[2][None, :], b_after[:-1]))
            bad |= (b_sample - fl < SCREEN_SLACK - TOLERANCE).any(axis=1)
            path = (0.5 * (b_before + b_after - adq @ self._body_reach.T) - fl < SCREEN_SLACK - TOLERANCE) & (fl == 0.0)
            bad |= path.any(axis=1)
        else:
            b_after = b_before = b_sample = np.zeros((T, 0))
        # outputs, limits and the monitor, as check() tests them
        bad |= ~np.isfinite(QD).all(axis=1)
        bad |= ((np.abs(QD) - self.vmax * (1.0 + VELOCITY_RTOL)) > 0).any(axis=1)
        bad |= (np.maximum(self.arm.q_min - JOINT_TOLERANCE - Q1, Q1 - self.arm.q_max - JOINT_TOLERANCE) > 0).any(axis=1)
        bad |= ticks.bad()                                # the records (record_shows_violation)
        # the ticks in order: clean ones counted, the others checked by check() itself
        for i in np.flatnonzero(bad):
            self._prev = (Q0[i], c_before[i], b_before[i])
            found = self.check(ticks.tick(int(i)), (c_after[i], b_after[i], b_sample[i]))
            if found:
                hits.append((int(i), found))
                if first:
                    break
        stop = hits[0][0] + 1 if first and hits else T
        finite = np.isfinite(QD[:stop]).all(axis=1)          # (check() counts no body on a non-finite tick)
        least = b_after[:stop][finite].min(axis=0, initial=np.inf) if B else ()
        for bp, c in zip(self.body, least):
            if c < self.least_body.get(bp.capsule, np.inf):
                self.least_body[bp.capsule] = float(c)
        if stop == T and not bad[-1]:       # (a checked last tick left check()'s own state)
            self._prev = (Q1[-1], c_after[-1], b_after[-1])
        return hits

    # -- one tick ------------------------------------------------------------------------------------
    def check(self, tick: Tick, after: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> list[Violation]:
        """The tick's violations (classified). ``after``: (pair_clearances, *body_bounds) at the
        tick's q_next when the caller has them already (check_many: the same functions' values)."""
        out: list[Violation] = []

        def add(kind, what, point, amount, tau=1.0, **detail):
            out.append(Violation(kind, what, point, float(amount), tick.k, tick.t, tau, tick.mode,
                                 detail=detail))

        rec = tick.record
        if not np.all(np.isfinite(tick.qdot)):
            add("non-finite", "qdot", "", float("nan"))
            return out
        v_cmd = getattr(rec, "v_cmd", None)
        if v_cmd is not None and not np.all(np.isfinite(v_cmd)) and not getattr(rec, "fault", None):
            add("non-finite", "v_cmd", "", float("nan"))
        over = np.abs(tick.qdot) - self.vmax * (1.0 + VELOCITY_RTOL)
        if np.any(over > 0):
            i = int(np.argmax(over))
            add("joint-velocity", f"joint{i + 1}", "", over[i], qdot=float(tick.qdot[i]))
        lo = self.arm.q_min - JOINT_TOLERANCE - tick.q_next
        hi = tick.q_next - self.arm.q_max - JOINT_TOLERANCE
        beyond = np.maximum(lo, hi)
        if np.any(beyond > 0):
            i = int(np.argmax(beyond))
            add("joint-position", f"joint{i + 1}", "", beyond[i], q=float(tick.q_next[i]))
        why = monitor_bypassed(rec, tick.mode)
        if why:
            add("monitor", why, "", 0.0)

        if self._prev is not None and np.array_equal(self._prev[0], tick.q):
            c_before, b_before = self._prev[1], self._prev[2]
        else:
            c_before, b_before = self.pair_clearances(tick.q), self.body_bounds(tick.q)[0]
        if after is None:
            c_after = self.pair_clearances(tick.q_next)
            b_after, b_sample = self.body_bounds(tick.q_next)
        else:
            c_after, b_after, b_sample = after
        self._prev = (tick.q_next, c_after, b_after)
        for bp, c in zip(self.body, b_after):
            if c < self.least_body.get(bp.capsule, np.inf):
                self.least_body[bp.capsule] = float(c)
        rho = self._reach @ np.abs(tick.q_next - tick.q)
        for r in np.flatnonzero((c_after < -TOLERANCE) | (0.5 * (c_before + c_after - rho) < -TOLERANCE)):
            i, j = self._pairs[r]
            cp, fx = self.points[i], self.points[i].fixtures[j]
            kind = "workspace" if fx.keep_in else "keepout"
            if c_after[r] < -TOLERANCE:
                add(kind, fx.name, cp.name, -c_after[r], 1.0)
                continue
            found = self.path_minimum(i, j, tick.q, tick.q_next, c_before[r], c_after[r])
            if found is not None:
                if found[2]:
                    add(kind, fx.name, cp.name, -found[1], found[0])
                else:
                    add(kind, fx.name, cp.name, -found[1], found[0], unproven=True)
        rho_b = self._body_reach @ np.abs(tick.q_next - tick.q)
        fl = self.body_floor                 # 0, or a start's clearance (allow_start)
        path = (0.5 * (b_before + b_after - rho_b) - fl < -TOLERANCE) & (fl == 0.0)   # (a start's depth: ends only)
        for r in np.flatnonzero((b_sample - fl < -TOLERANCE) | path):
            bp = self.body[r]
            kind = "workspace" if bp.fixture.keep_in else "keepout"
            at = {"body": True, "radius": bp.radius, "clearance_before": float(b_before[r])}   # (a lower bound)
            if b_sample[r] - fl[r] < -TOLERANCE:
                add(kind, bp.fixture.name, bp.capsule, -b_sample[r], 1.0, **at)
                continue
            found = self.body_path_minimum(int(r), tick.q, tick.q_next, float(b_before[r] - fl[r]),
                                           float(b_after[r] - fl[r]))
            if found is not None:
                extra = {} if found[2] else {"unproven": True}
                add(kind, bp.fixture.name, bp.capsule, -(found[1] + fl[r]), found[0], **at, **extra)
        return [classify(v, tick, self) for v in out]


MONITORED_PATHS = ("qp", "fallback", "recovery", "stop")
PROVEN_RETREAT = "proven-row retreat"     # the why of a "qp" tick inside a margin (qpsafe.qpmode recovery)


def record_shows_violation(record: Any, mode: str) -> bool:
    """Whether a tick's record alone shows what :meth:`Checker.check` reports from it: a non-finite
    V_cmd without a fault, or the monitor bypassed (:func:`monitor_bypassed`)."""
    v_cmd = getattr(record, "v_cmd", None)
    if v_cmd is not None and not np.all(np.isfinite(v_cmd)) and not getattr(record, "fault", None):
        return True
    return monitor_bypassed(record, mode) is not None


def monitor_bypassed(record: Any, mode: str) -> str | None:
    """Why the tick record shows the monitor was bypassed, or None.

    QP mode's record names the branch that produced q̇ (``path``, docs/qp.md): it must be one of
    the monitored branches; "qp" means the monitor accepted the solver's answer as is (no ``why``)
    or, inside a margin, recovery's proven-row retreat (the same rows with the true d, proofs/Loop.v
    branch BProven; its ``why`` says "proven-row retreat"); "fallback"/"recovery"/"stop" must say
    why; on "qp" and "fallback" every linear row must hold (``min_slack`` ≥ −TOLERANCE). Paper
    mode has no monitor: its record must say "paper".
    """
    path = getattr(record, "path", None)
    if path is None:
        return None
    if mode != "qp":
        return None if path == mode else f"path {path!r} in {mode} mode"
    if path not in MONITORED_PATHS:
        return f"path {path!r} is not a monitored branch"
    why = getattr(record, "why", None)
    if path == "qp" and why and PROVEN_RETREAT not in why:
        return f"path 'qp' with a rejection reason: {why}"
    if path != "qp" and not why:
        return f"path {path!r} with no reason"
    slack = getattr(record, "min_slack", float("nan"))
    if path in ("qp", "fallback") and not slack >= -TOLERANCE:     # NaN too: no slack is no proof
        return f"path {path!r} with a broken row (min slack {slack:.3g})"
    return None


def _segment_hits_box(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Whether the straight chord a→b meets the box (slab test)."""
    t0, t1 = 0.0, 1.0
    d = b - a
    for i in range(3):
        if abs(d[i]) < 1e-15:
            if a[i] < lo[i] or a[i] > hi[i]:
                return False
            continue
        ta, tb = (lo[i] - a[i]) / d[i], (hi[i] - a[i]) / d[i]
        t0, t1 = max(t0, min(ta, tb)), min(t1, max(ta, tb))
        if t0 > t1:
            return False
    return True


def classify(v: Violation, tick: Tick, checker: Checker) -> Violation:
    """The breach class; in QP mode the branch that produced q̇ is part of it (``kind/path/...``):
    the proven claim is about the "qp" and "fallback" branches from a safe state, "recovery" is not."""
    out = _classify(v, tick, checker)
    path = getattr(tick.record, "path", None)
    if tick.mode == "qp" and path:
        return Violation(out.kind, out.what, out.point, out.amount, out.tick, out.t, out.tau, out.mode,
                         f"{path}/{out.mechanism}", out.detail)
    return out


def _classify(v: Violation, tick: Tick, checker: Checker) -> Violation:
    """Name the mechanism of a fixture breach from what the controller saw on the breaching tick.

    between-ticks/tunnel  both tick ends clear, the chord between them crosses the box (a thin box
                          stepped over, or a corner cut);
    between-ticks/arc     both ends clear, only the curved joint-space path dips in;
    between-ticks/unproven  no sample inside was found, but the bisection budget ran out before the
                          path was proven clear: reported (conservatively), never as arc or tunnel;
    uncontrolled-point    a control point the mode's law does not consider (paper: not the endpoint);
    wedge                 the measured point lay in no footprint of that box's faces (edge/corner);
    pushed                another fixture's push-back (eq. 11) was acting on that tick;
    joint-limits          a joint's position stop clipped q̇, which changes the endpoint's direction;
    overshoot             a face of the box was acting, yet one tick's step was longer than the
                          distance left (eq. 10–11 at a finite α·dt).
    """
    if v.kind not in ("keepout", "workspace"):
        mech = {"joint-position": "overshoot", "joint-velocity": "limit", "non-finite": "output",
                "monitor": "bypassed"}[v.kind]
        return _with(v, mech)
    cfg = checker.cfg
    if v.detail.get("body"):
        return _classify_body(v, tick, checker)
    cp = next(c for c in checker.points if c.name == v.point)
    fx = next(f for f in cp.fixtures if f.name == v.what)
    i = checker.points.index(cp)
    pa, pb = checker.positions(tick.q)[i], checker.positions(tick.q_next)[i]
    detail = {"p_before": pa.round(6).tolist(), "p_after": pb.round(6).tolist(),
              "step": float(np.linalg.norm(pb - pa)), "dt": tick.dt, "rate": 1.0 / tick.dt,
              "speed_des": float(np.linalg.norm(tick.v_des)),
              "clearance_before": float(fx.clearance(pa)) - cp.radius}
    if v.point != "endpoint" and tick.mode == "paper":
        return _with(v, "uncontrolled-point", detail)
    if v.tau < 1.0:
        if v.detail.get("unproven"):      # no sample inside: the checker could not prove it clear
            return _with(v, "between-ticks/unproven", detail)
        mech = "between-ticks/tunnel" if (not fx.keep_in and _segment_hits_box(pa, pb, fx.lo, fx.hi)) \
            else "between-ticks/arc"
        return _with(v, mech, detail)
    rec = tick.record
    names = list((cfg.workspace.name,) + tuple(b.name for b in cfg.keepouts))
    p_meas = getattr(rec, "p", None)
    planes = checker.planes
    region = names.index(fx.name)
    rows = planes.region == region
    if p_meas is not None and np.all(np.isfinite(p_meas)) and v.point == "endpoint":
        foot = planes.in_footprint(p_meas)
        if not fx.keep_in and not np.any(foot & rows):
            return _with(v, "wedge", detail)
        pushing = getattr(rec, "pushing", None)
        if pushing is not None and np.any(pushing & ~rows & (planes.region != region)):
            others = sorted({planes.names[r] for r in planes.region[pushing & ~rows]})
            detail["pushed_by"] = others
            return _with(v, "pushed", detail)
    detail["velocity_scale"] = float(getattr(rec, "velocity_scale", 1.0))
    clamped = getattr(rec, "position_clamped", None)
    if clamped is not None and np.any(clamped):   # (the velocity scaling keeps the direction)
        detail["clamped_joints"] = [int(i) + 1 for i in np.flatnonzero(clamped)]
        return _with(v, "joint-limits", detail)
    return _with(v, "overshoot", detail)


def _classify_body(v: Violation, tick: Tick, checker: Checker) -> Violation:
    """A capsule's breach: a class of its own, ``body`` (paper mode's law guards the hand point
    only; QP mode guards every capsule), ``body/between-ticks`` when only the path between the
    tick's ends goes in, ``body/between-ticks/unproven`` when the bisection budget ran out."""
    detail = {"dt": tick.dt, "rate": 1.0 / tick.dt, "speed_des": float(np.linalg.norm(tick.v_des))}
    if v.tau < 1.0:
        return _with(v, "body/between-ticks/unproven" if v.detail.get("unproven") else "body/between-ticks", detail)
    return _with(v, "body", detail)


def _with(v: Violation, mechanism: str, detail: dict[str, Any] | None = None) -> Violation:
    return Violation(v.kind, v.what, v.point, v.amount, v.tick, v.t, v.tau, v.mode, mechanism,
                     {**v.detail, **(detail or {})})
