"""What must hold every tick of the closed loop, checked on the TRUE state, between ticks too.

Per tick, for the true poses q (before) and q' (after) of :class:`.plant.Tick`:

1. outputs finite: the joint command q̇ and the law's V_cmd;
2. joint velocity: |q̇_i| ≤ q̇max_i (relative tolerance ``VELOCITY_RTOL``);
3. joint position: q'_i ∈ [q_min,i − ``JOINT_TOLERANCE``, q_max,i + ``JOINT_TOLERANCE``];
4. fixtures: every control point's clearance c ≥ −``TOLERANCE`` at q', and along the tick's path
   q(τ) = q + τ (q' − q), τ ∈ [0, 1] (the plant moves on that joint-space line);
5. the monitor: a tick record that says which path ran (QP mode) must name an accepted one.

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
from .plant import Tick

TOLERANCE = 1e-9          # m, on every clearance (see the module docstring)
JOINT_TOLERANCE = 1e-9    # rad, on the Table I joint ranges
VELOCITY_RTOL = 1e-9      # relative, on the joint velocity limits
SQRT3 = 3.0 ** 0.5
MAX_BISECTIONS = 4096     # per tick and fixture; reached only by a path grazing a face for long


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

    def __init__(self, cfg: Config, arm: Arm):
        self.cfg, self.arm = cfg, arm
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
        self._prev: tuple[np.ndarray, list[np.ndarray]] | None = None
        self.bisections = 0
        self.unproven = 0        # paths the bisection budget could not settle (reported, marked)

    # -- geometry ----------------------------------------------------------------------------------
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

    def clearances(self, q: np.ndarray) -> list[np.ndarray]:
        """Per control point, the clearance to each of its fixtures at q."""
        c = self.pair_clearances(q)
        return [c[self._pt == i] for i in range(len(self.points))]

    def start_violations(self, q: np.ndarray) -> list[str]:
        """Why q is not a valid start (a breached fixture or a joint out of range), [] when it is."""
        bad = [f"{cp.name} in {f.name}" for cp, c in zip(self.points, self.clearances(q))
               for f, ci in zip(cp.fixtures, c) if ci < 0.0]
        if not self.arm.within_limits(q, tol=0.0):
            bad.append("joint out of range")
        return bad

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

    # -- one tick ------------------------------------------------------------------------------------
    def check(self, tick: Tick) -> list[Violation]:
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
            c_before = self._prev[1]
        else:
            c_before = self.pair_clearances(tick.q)
        c_after = self.pair_clearances(tick.q_next)
        self._prev = (tick.q_next, c_after)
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
        return [classify(v, tick, self) for v in out]


MONITORED_PATHS = ("qp", "fallback", "recovery", "stop")


def monitor_bypassed(record: Any, mode: str) -> str | None:
    """Why the tick record shows the monitor was bypassed, or None.

    QP mode's record names the branch that produced q̇ (``path``, docs/qp.md): it must be one of
    the monitored branches; "qp" means the monitor accepted the solver's answer as is (no ``why``),
    "fallback"/"recovery"/"stop" must say why; on "qp" and "fallback" every linear row must hold
    (``min_slack`` ≥ −TOLERANCE). Paper mode has no monitor: its record must say "paper".
    """
    path = getattr(record, "path", None)
    if path is None:
        return None
    if mode != "qp":
        return None if path == mode else f"path {path!r} in {mode} mode"
    if path not in MONITORED_PATHS:
        return f"path {path!r} is not a monitored branch"
    why = getattr(record, "why", None)
    if path == "qp" and why:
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


def _with(v: Violation, mechanism: str, detail: dict[str, Any] | None = None) -> Violation:
    return Violation(v.kind, v.what, v.point, v.amount, v.tick, v.t, v.tau, v.mode, mechanism,
                     {**v.detail, **(detail or {})})
