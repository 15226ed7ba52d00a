"""``qpsafe validate``: the paper's protocol (Sec. III) re-run against ground truth.

The controller runs at the host rate (the set-up's ``controller.rate``) on the plant's percepts;
the plant (:class:`~qpsafe.sim.plant.Plant`) runs at its timestep with the fusion at 500 Hz and
records the truth at every fusion sample — what Vicon gave the paper. Per series:

* ``truth_breaches``: fusion-rate (500 Hz) samples at which a guarded point is inside a fixture
  by the truth; ``percept_breaches``: host ticks at which it is by the percepts;
* closest approach per fixture, by truth and by percepts, of what the mode guards: the endpoint in
  paper mode (the only point the published law guards); in QP mode the set-up's control points,
  each less its radius, and the arm's capsules (the whole arm). The capsules' closest approach is
  reported in paper mode too, beside, as what the published law leaves unguarded;
* the endpoint error |p_true − p_percept| at the host ticks: mean, sd, max, per axis (Fig. 9);
* the endpoint speed (by percepts, as the paper's Fig. 7 inset) near fixtures (within d* of one)
  against open space.

Distances are :func:`qpsafe.report.clearances` (the one home of the box clearances).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..config import Config
from ..controller import SafetyController
from ..laws.resolved_rate import velocity_toward
from ..loop import Commands, load_commands, tick_count
from ..report import clearances
from .plant import Plant

PROGRESS_EVERY = 10     # host ticks between progress calls (0.2 s of simulated time at 50 Hz)
SERIES = ("series1_boundary", "series2_along", "series3_circumvent", "series4_teleop")   # 4: joint-angle teleoperation (ours)


@dataclass(frozen=True)
class GuardedPoint:
    name: str
    radius: float
    workspace: bool


@dataclass
class RunResult:
    """One series in the loop: host-tick percepts and truths, fusion-rate truths."""

    series: str
    dt: float
    t: np.ndarray                 # (T,) host ticks
    p_percept: np.ndarray         # (T, P, 3) guarded points by percepts
    p_truth_tick: np.ndarray      # (T, P, 3) guarded points by truth at the host ticks
    t_truth: np.ndarray           # (M,) fusion samples
    p_truth: np.ndarray           # (M, P, 3)
    points: list[GuardedPoint]
    stopped: np.ndarray           # (T,) the zero command
    faults: list[str]
    wall: float                   # s, wall clock
    cpu: float = float("nan")     # s, this process's CPU time (the wall clock counts other load too)
    body_truth: dict = field(default_factory=dict)     # fixture → (M,) capsules by truth (500 Hz)
    body_percept: dict = field(default_factory=dict)   # fixture → (T,) capsules by percepts
    body_guarded: bool = False                         # QP mode guards the capsules; paper mode does not
    engine: str = ""                                   # the tick that ran, "native" | "python" (docs/native.md)
    budget: dict | None = None                         # QP mode: budget_terms per tick (None: paper mode)
    summary: dict = field(default_factory=dict)

    @property
    def endpoint_error(self) -> np.ndarray:
        """(T, 3) truth − percept of the endpoint at the host ticks."""
        return self.p_truth_tick[:, 0] - self.p_percept[:, 0]


def guarded_points(cfg: Config, mode: str) -> list[GuardedPoint]:
    """Paper mode: the endpoint (eq. 10–12 guard it alone). QP mode: the set-up's control points.
    The endpoint comes first in both."""
    if mode == "paper":
        return [GuardedPoint("endpoint", 0.0, True)]
    pts = [GuardedPoint(c.frame, c.radius, c.workspace) for c in cfg.control_points]
    if "endpoint" not in [p.name for p in pts]:
        pts.insert(0, GuardedPoint("endpoint", 0.0, True))
    pts.sort(key=lambda p: p.name != "endpoint")
    return pts


def point_clearances(cfg: Config, pts: np.ndarray, points: list[GuardedPoint]) -> dict[str, np.ndarray]:
    """Per fixture, (N,) the smallest clearance over the guarded points of (N, P, 3) positions: a
    point's clearance less its radius; the workspace only for points kept inside it."""
    out: dict[str, np.ndarray] = {}
    for j, gp in enumerate(points):
        for name, c in clearances(cfg, pts[:, j]).items():
            if name == cfg.workspace.name and not gp.workspace:
                continue
            c = c - gp.radius
            out[name] = c if name not in out else np.minimum(out[name], c)
    return out


def frame_positions(arm, frame_ids: list[int], data=None):
    """A function q ↦ (k, 3) positions in frame 0 of ``frame_ids``: Pinocchio's forward kinematics and
    frame placements, no Jacobians — the same positions as :meth:`qpsafe.arm.Arm.kinematics`, bit
    for bit (the same pass: oMi from the parents, oMf = oMi·placement; tests/test_sim_speed.py), at a
    fraction of its cost. ``data``: a Pinocchio data of ``arm.model`` to work in (default: a fresh
    one, the controller's ``arm.data`` untouched)."""
    import pinocchio as pin

    m = arm.model
    d = m.createData() if data is None else data
    fk, place, k = pin.forwardKinematics, pin.updateFramePlacement, len(frame_ids)

    def positions(q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        out = np.empty((k, 3)) if out is None else out
        fk(m, d, q)
        for i, fid in enumerate(frame_ids):
            out[i] = place(m, d, fid).translation
        return out

    return positions


def body_clearances(cfg: Config, arm, q: np.ndarray, chunk: int = 4000) -> dict[str, np.ndarray]:
    """Per fixture, (N,) the least clearance of the arm's capsules at the poses q (N, n)
    (:func:`capsule_clearances` of their ends, this arm's FK)."""
    caps = list(arm.capsules)
    if not caps or len(q) == 0:
        return {}
    out: dict[str, list[np.ndarray]] = {}
    C = len(caps)
    ends = frame_positions(arm, [c.frame_a for c in caps] + [c.frame_b for c in caps])   # capsule_ends' points
    for lo_k in range(0, len(q), chunk):
        qs = np.asarray(q[lo_k:lo_k + chunk], dtype=float)
        AB = np.empty((len(qs), 2 * C, 3))
        for i in range(len(qs)):
            ends(qs[i], AB[i])
        for k, v in capsule_clearances(cfg, caps, AB[:, :C], AB[:, C:]).items():
            out.setdefault(k, []).append(v)
    return {k: np.concatenate(v) for k, v in out.items()}


def capsule_clearances(cfg: Config, caps: list, A: np.ndarray, B: np.ndarray) -> dict[str, np.ndarray]:
    """Per fixture, (N,) the least clearance of the capsules ``caps`` with ends A, B (N, C, 3): the
    exact segment-to-box distance less the radius (:func:`qpsafe.barriers.segment_box.segment_box`)
    for each keep-out, the ends' inside distance less the radius for the workspace (capsules kept in
    it: a segment is inside a box iff its ends are); the set-up's exemptions and radii
    (``cfg.body``) apply."""
    from ..barriers.segment_box import segment_box

    exempt = cfg.body.exempt
    radius = np.array([cfg.body.radius_of(c) for c in caps])
    N = len(A)
    out: dict[str, np.ndarray] = {}
    for box in cfg.keepouts:
        use = [i for i, c in enumerate(caps) if (c.name, box.name) not in exempt]
        if not use:
            continue
        a, b = A[:, use].reshape(-1, 3), B[:, use].reshape(-1, 3)
        lo, hi = np.broadcast_to(box.lo, a.shape), np.broadcast_to(box.hi, a.shape)
        d = segment_box(a, b, lo, hi).distance.reshape(N, len(use)) - radius[use]
        out[box.name] = d.min(axis=1)
    ws = [i for i, c in enumerate(caps) if c.workspace and (c.name, cfg.workspace.name) not in exempt]
    if ws:
        ends_ws = np.concatenate([A[:, ws], B[:, ws]], axis=1)              # (N, 2W, 3)
        c = clearances(cfg, ends_ws.reshape(-1, 3))[cfg.workspace.name].reshape(N, -1)
        out[cfg.workspace.name] = (c - np.concatenate([radius[ws], radius[ws]])).min(axis=1)
    return out


def budget_terms(cfg: Config, arm, q_hat: np.ndarray, qdot: np.ndarray, dt: float,
                 points: list[GuardedPoint], within: list | None = None) -> dict | None:
    """QP mode's end-to-end theorem's physical hypotheses as this run met them, per host tick
    (docs/safety-case.md, "Its hypotheses"; proofs/Body.v's ``motion``), in the world
    the theorem is read in — the controller's arm at its percepts q̂ (with ``[sensing]`` the grown
    elements there, Z = 0) — from tick k to k + 1:

    * ``point_motion_error_m``: max over the guarded points of ‖p(q̂ₖ₊₁) − p(q̂ₖ) − dt·J(q̂ₖ)·q̇ₖ‖,
      the linearisation, gradient and tracking errors together (E_e; the percept error's change
      from tick to tick included): an upper bound on |n·(…)| along every face normal n;
    * ``capsule_motion_error_m``: max over the capsules of the larger of their two ends' (apart
      from the box each capsule row is an end against a fixed plane: an upper bound on ``motion``
      for every normal; the witness point inside it is a convex combination of the ends);
    * ``tracking_m``: the tracking part alone, max over the points and the capsules' ends of
      ‖p(q̂ₖ₊₁) − p(q̂ₖ + dt·q̇ₖ)‖ and, with ``within`` (per tick the fusion samples' times into the
      tick τ and their percepts q̂(τ)), of ‖p(q̂(τ)) − p(q̂ₖ + τ·q̇ₖ)‖: how far from the commanded
      path (exactly, no linearisation) each element was, at the 500 Hz samples and the tick's end —
      what the nonlinear path check, which checks the commanded path, does not see unless
      ``[sensing] tracking_m`` grows the elements by it
      (``within_tracking``: whether the run stayed within the stated tracking_m; None without
      ``[sensing]``);
    * ``ticks_within_budget``: the share of ticks on which max(point_motion_error,
      capsule_motion_error) + (2 − γ)·Z ≤ γ·margin (Body.v's budget with its level slack c = 2Z;
      Z = 0 with ``[sensing]``, else the endpoint's percept error at the tick, as measured:
      ``endpoint_error``, which bounds the endpoint's Z only: without ``[sensing]`` "within budget"
      is not sound for the other elements);
      ``near_ticks``, the ticks that start with a guarded element, as the rows see it (grown by
      ``[sensing]``), within 2·margin of a fixture by the percepts (where a row binds),
      ``near_ticks_within_budget`` the share of those; ``worst_m`` and ``near_worst_m``
      the largest left-hand side, max(point, capsule) + (2 − γ)·Z, over all ticks and over those;
    * each as ``max``, ``p99``, ``median``; ``gamma_margin_m`` = γ·margin.

    * the budget's rate part (:func:`_rate_part`): an element can out-retreat its error E only if
      E ≤ dt·v_r; ``ticks_within_rate`` is the share of ticks on which every pair a row binds on (within
      2·margin) met it with the element's own measured motion error, ``rate_slack_m`` the least
      dt·v_r − E seen (negative: a tick on which some element's error outran its fastest retreat).

    The bounds are direction- and witness-free, so "within budget" is sound and "outside" may be
    pessimistic. None in paper mode."""
    caps = list(arm.capsules)
    fids = [arm.frame_id(p.name) for p in points] + [c.frame_a for c in caps] + [c.frame_b for c in caps]
    T, P, C = len(q_hat), len(points), len(caps)
    if T < 2:
        return None
    pos, jac = np.empty((T, len(fids), 3)), np.empty((T, len(fids), 3, arm.nq))
    cmd = np.empty((T - 1, len(fids), 3))                  # where the command would have put them
    for k in range(T):
        pos[k], jac[k] = arm.kinematics(q_hat[k], fids)
        if k + 1 < T:
            cmd[k] = arm.kinematics(q_hat[k] + dt * qdot[k], fids)[0]
    m = pos[1:] - pos[:-1] - dt * np.einsum("kfcj,kj->kfc", jac[:-1], qdot[:-1])   # (T − 1, F, 3)
    track = np.linalg.norm(pos[1:] - cmd, axis=2).max(axis=1)
    if within is not None:            # along the tick too: the fusion-rate percepts against the commanded path
        at = frame_positions(arm, fids)
        for k in range(T - 1):
            taus, percs = within[k]
            for tau, qp in zip(taus, percs):
                dev = np.linalg.norm(at(qp) - at(q_hat[k] + tau * qdot[k]), axis=1).max()
                if dev > track[k]:
                    track[k] = dev
    err = np.linalg.norm(m, axis=2)
    e_pt = err[:, :P].max(axis=1)
    e_cap = np.maximum(err[:, P:P + C], err[:, P + C:]).max(axis=1) if C else np.zeros(T - 1)
    gm = cfg.qp.gamma * cfg.qp.margin
    sensed = _grown(cfg, arm, points)
    rate = _rate_part(cfg, arm, sensed, pos[:-1], jac[:-1], err, dt, points)
    c = point_clearances(cfg, pos[:-1, :P], [GuardedPoint(g.name, g.radius, g.workspace) for g in sensed.points])
    if C:
        c = _merge(c, capsule_clearances(replace(cfg, body=sensed.body), caps, pos[:-1, P:P + C], pos[:-1, P + C:]))
    near = np.min(np.stack(list(c.values())), axis=0) < 2.0 * cfg.qp.margin
    return {"e_point": e_pt, "e_capsule": e_cap, "tracking": track, "rate": rate, "near": near,
            "gamma_margin": gm}


def _grown(cfg: Config, arm, points: list[GuardedPoint]):
    """The guarded elements as QP mode's rows see them: :func:`qpsafe.sensing.sensed_elements`
    (the one home of the growth) of the guarded points and the arm's capsules."""
    from ..laws.qp import ControlPoint
    from ..sensing import sensed_elements

    return sensed_elements(cfg, arm, [ControlPoint(p.name, arm.frame_id(p.name), p.radius, p.workspace)
                                      for p in points])


def _retreat_normal(p: np.ndarray, lo: np.ndarray, hi: np.ndarray, keep_in: bool) -> tuple[np.ndarray, np.ndarray]:
    """(clearance (T,), unit normal (T, 3) along which it grows fastest) of points p (T, 3) to a box:
    outside a keep-out (p − Π(p))/|p − Π(p)|, inside it the outward normal of the face of largest gap;
    inside the workspace the inward normal of the nearest face, outside it −(p − Π(p))/|p − Π(p)|."""
    proj = np.minimum(np.maximum(p, lo), hi)
    off = p - proj
    dist = np.linalg.norm(off, axis=1)
    gaps = np.concatenate((p - hi, lo - p), axis=1)                    # +x, +y, +z, −x, −y, −z faces' gaps
    faces = np.concatenate((np.eye(3), -np.eye(3)))
    outside = dist > 0.0
    n = np.empty_like(p)
    if keep_in:                                                        # clearance: the inside distance
        c = np.where(outside, -dist, -gaps.max(axis=1))
        n[:] = -faces[gaps.argmax(axis=1)]                             # away from the nearest face, inward
        n[outside] = -off[outside] / dist[outside, None]
    else:
        c = np.where(outside, dist, gaps.max(axis=1))
        n[:] = faces[gaps.argmax(axis=1)]                              # out through the face of largest gap
        n[outside] = off[outside] / dist[outside, None]
    return c, n


def _rate_part(cfg: Config, arm, sensed, pos: np.ndarray, jac: np.ndarray, err: np.ndarray, dt: float,
               points: list[GuardedPoint]) -> np.ndarray:
    """(T,) the budget's rate part per tick (docs/safety-case.md, "The budget, and its rate part"):
    the least, over the (element, fixture) pairs a row binds on — every guarded point and capsule end
    against every fixture it is kept from (or in), grown by ``[sensing]`` as the rows see it, within
    2·margin by the percepts at the tick's start — of dt·v_r − Eₑ, v_r = Σᵢ |n·Jᵢ|·q̇maxᵢ the pair's
    fastest retreat along its normal n within the joint speed limits and Eₑ the element's measured
    motion error that tick (``err``): ≥ 0 where the element could out-retreat its own error; +inf
    on a tick with no such pair. ``sensed``: :func:`_grown`."""
    caps = list(arm.capsules)
    radius = [c.radius for c in sensed.points] + [sensed.body.radius_of(c) for c in caps] * 2
    names = [p.name for p in points] + [c.name for c in caps] * 2
    keep_in = [p.workspace for p in points] + [c.workspace for c in caps] * 2
    exempt = cfg.body.exempt
    vmax = np.broadcast_to(cfg.controller.max_joint_velocity, (arm.nq,))
    worst = np.full(len(pos), np.inf)
    for e in range(pos.shape[1]):
        boxes = ([(cfg.workspace, True)] if keep_in[e] else []) + [(k, False) for k in cfg.keepouts]
        for box, inside in boxes:
            if e >= len(points) and (names[e], box.name) in exempt:
                continue
            c, n = _retreat_normal(pos[:, e], box.lo, box.hi, inside)
            v = np.abs(np.einsum("kc,kcj->kj", n, jac[:, e])) @ vmax
            slack = np.where(c - radius[e] < 2.0 * cfg.qp.margin, dt * v - err[:, e], np.inf)
            worst = np.minimum(worst, slack)
    return worst


def _budget_summary(b: dict, z: np.ndarray, near: np.ndarray) -> dict:
    """summary.json's ``budget`` block of :func:`budget_terms` (z: the (2 − γ)·Z term per tick; near: the
    ticks that start with a guarded element within 2·margin of a fixture by the percepts)."""
    def st(x: np.ndarray) -> dict:
        return {"max": float(x.max()), "p99": float(np.percentile(x, 99)), "median": float(np.median(x))}

    gm = b["gamma_margin"]
    lhs = np.maximum(b["e_point"], b["e_capsule"]) + z     # Body.v's budget's left-hand side per tick
    ok = lhs <= gm
    return {"gamma_margin_m": gm, "point_motion_error_m": st(b["e_point"]),
            "capsule_motion_error_m": st(b["e_capsule"]),
            "tracking_m": st(b["tracking"]),
            "rate_slack_m": float(b["rate"].min()) if np.isfinite(b["rate"]).any() else None,
            "ticks_within_rate": float((b["rate"] >= 0.0).mean()),
            "worst_m": float(lhs.max()), "ticks_within_budget": float(ok.mean()), "near_ticks": int(near.sum()),
            "near_ticks_within_budget": float(ok[near].mean()) if near.any() else None,
            "near_worst_m": float(lhs[near].max()) if near.any() else None}


def _merge(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k: np.minimum(a[k], b[k]) if k in a and k in b else (a[k] if k in a else b[k]) for k in {**a, **b}}


def run_series(cfg: Config, mode: str, commands: Commands, *, plant: Plant | None = None,
               duration: float | None = None, progress=None, series: str = "",
               controller_arm: Path | None = None) -> RunResult:
    """The controller on percepts at the host rate, the plant in between; ``progress(k, steps)`` every
    ``PROGRESS_EVERY`` ticks and after the last (a display's update costs as much as a tick's sensors).
    ``controller_arm``: the arm file the controller believes (a calibrated one, from ``qpsafe
    calibrate``); the plant keeps the set-up's, the true arm."""
    plant = plant or Plant(cfg)
    ctl = SafetyController(cfg if controller_arm is None else replace(cfg, arm_file=Path(controller_arm)), mode=mode)
    arm = ctl.arm
    dt = 1.0 / cfg.controller.rate
    steps = tick_count(commands.duration if duration is None else duration, dt)
    q0 = arm.home if cfg.start_q is None else cfg.start_q
    plant.reset(q0)
    points = guarded_points(cfg, mode)
    fids = [arm.frame_id(p.name) for p in points]                       # the controller's belief
    true_arm = plant.arm                                                # the truth's kinematics
    true_fids = [true_arm.frame_id(p.name) for p in points]
    sites = [plant.site_names.index(p.name) if p.name in plant.site_names else -1 for p in points]
    P = len(points)
    p_perc, p_tick = np.empty((steps, P, 3)), np.empty((steps, P, 3))
    stopped = np.zeros(steps, bool)
    t_tr, p_tr, q_tr, faults = [], [], [], []
    q_hats = np.empty((steps, arm.nq))
    qdots = np.empty((steps, arm.nq))
    within: list = []                  # QP mode: per tick the fusion samples' τ and percepts (budget_terms)
    truth = plant.truth()
    q_tr.append(truth.q[None])

    def true_points(q: np.ndarray, site_pos: np.ndarray | None) -> np.ndarray:
        if site_pos is not None and min(sites) >= 0:
            return site_pos[sites]
        return true_arm.kinematics(q, true_fids)[0]

    last = true_points(truth.q, np.array([truth.sites[n] for n in plant.site_names]))
    t_tr.append(np.array([0.0]))
    p_tr.append(last[None])
    believed = frame_positions(arm, fids)          # the guarded points by percepts; fids[0] is the endpoint
    # Paper mode guards the endpoint alone, and its tick evaluates h(q̂) itself (the same FK, bit for
    # bit: tests/test_sim_speed.py): unless eq. 7 needs h(q̂) before the tick (a target script), the
    # record's endpoint is the percept, and the tick's kinematics are the only ones.
    from_record = mode == "paper" and fids == [arm.named["endpoint"]] and commands.kind != "target"
    all_sites = min(sites) >= 0
    wall, cpu = time.perf_counter(), time.process_time()
    for k in range(steps):
        t = k * dt
        q_hat = plant.percepts()
        cmd = commands.at(t)
        if not from_record:
            believed(q_hat, p_perc[k])             # one FK per tick, for the record and for eq. 7's h(q̂)
        if commands.kind == "joint":               # teleoperation: eq. 7 in joint space toward the row's q*
            qdot = ctl.step_joint(q_hat, velocity_toward(cmd, q_hat, cfg.controller.position_gain), dt)
        else:
            if commands.kind == "target":
                v_des = velocity_toward(cmd, p_perc[k, 0], cfg.controller.position_gain)
            else:
                v_des = cmd
            qdot = ctl.step(q_hat, v_des, dt)
        rec = ctl.last
        if from_record:
            if rec is not None and rec.path == "paper":
                p_perc[k, 0] = rec.p
            else:                                  # a stop records no position: the FK
                believed(q_hat, p_perc[k])
        stopped[k] = not any(qdot.tolist())        # (np.any's values: NaN counts as moving)
        if rec is not None and rec.fault:
            faults.append(f"t={t:.3f}: {rec.fault}")
        q_hats[k] = q_hat
        qdots[k] = qdot
        p_tick[k] = last
        s = plant.step(qdot, dt)
        if mode == "qp":
            within.append((s.t - t, s.percepts))
        if len(s.t):
            pts = (s.sites[:, sites] if all_sites
                   else np.array([true_arm.kinematics(q, true_fids)[0] for q in s.q]))
            t_tr.append(s.t)
            p_tr.append(pts)
            q_tr.append(s.q)
            last = pts[-1]
        if progress is not None and ((k + 1) % PROGRESS_EVERY == 0 or k + 1 == steps):
            progress(k + 1, steps)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    res = RunResult(series or Path(commands.source).stem, dt, np.arange(steps) * dt, p_perc, p_tick,
                    np.concatenate(t_tr), np.concatenate(p_tr), points, stopped, faults, wall, cpu)
    if arm.capsules:
        res.body_truth = body_clearances(cfg, true_arm, np.concatenate(q_tr))
        res.body_percept = body_clearances(cfg, arm, q_hats)
        res.body_guarded = mode == "qp"
    res.engine = ctl.engine                                             # the tick that ran
    if mode == "qp":                                                    # the theorem's hypotheses, measured
        res.budget = budget_terms(cfg, arm, q_hats, qdots, dt, points, within)
    res.summary = summarize_run(cfg, res)
    return res


def _stats(x: np.ndarray) -> dict[str, float]:
    return {"mean": float(np.mean(x)), "std": float(np.std(x)), "max": float(np.max(x))}


def speed_zones(cfg: Config, p: np.ndarray, dt: float) -> dict[str, dict[str, float]]:
    """Endpoint speed (m/s, over each host tick) within d* of any fixture against open space:
    mean and the 5th–95th percentile range (the paper: ~0–0.03 near, 0.03–0.08 m/s in open space).
    Ticks with the zero speed count (the paper's 'velocity forced to zero' areas)."""
    v = np.linalg.norm(np.diff(p, axis=0), axis=1) / dt
    c = clearances(cfg, p[:-1])
    near = np.min(np.stack(list(c.values())), axis=0) < cfg.fixtures.slowdown_distance
    out = {}
    for key, m in (("near_fixtures", near), ("open_space", ~near)):
        x = v[m]
        out[key] = ({"mean": float(x.mean()), "p5": float(np.percentile(x, 5)), "p95": float(np.percentile(x, 95)),
                     "seconds": float(m.sum() * dt)} if x.size else
                    {"mean": None, "p5": None, "p95": None, "seconds": 0.0})
    return out


def summarize_run(cfg: Config, r: RunResult) -> dict:
    """The run's entry of summary.json, exactly the issue's keys (docs/validation.md)."""
    ct = point_clearances(cfg, r.p_truth, r.points)
    cp = point_clearances(cfg, r.p_percept, r.points)
    if r.body_guarded:                                   # QP mode: the whole arm
        ct, cp = _merge(ct, r.body_truth), _merge(cp, r.body_percept)
    tb = np.min(np.stack(list(ct.values())), axis=0) < 0
    pb = np.min(np.stack(list(cp.values())), axis=0) < 0
    out = {
        "series": r.series,
        "ticks": int(len(r.t)),
        "truth_breaches": int(tb.sum()),
        "percept_breaches": int(pb.sum()),
        "truth_min_clearance_m": {k: float(v.min()) for k, v in ct.items()},
        "percept_min_clearance_m": {k: float(v.min()) for k, v in cp.items()},
        "endpoint_error_m": _stats(np.linalg.norm(r.endpoint_error, axis=1)),
        "speed_m_s": speed_zones(cfg, r.p_percept[:, 0], r.dt),
    }
    if r.budget is not None:                             # QP mode: the theorem's hypotheses, measured
        z = (np.zeros(len(r.t) - 1) if cfg.sensing is not None
             else (2.0 - cfg.qp.gamma) * np.linalg.norm(r.endpoint_error, axis=1)[:-1])
        out["budget"] = _budget_summary(r.budget, z, r.budget["near"])
        out["budget"]["z_source"] = (
            "the endpoint's percept error (no [sensing]): not a bound for the other elements" if cfg.sensing is None
            else "[sensing]: Z = 0 on the grown elements, while its hypothesis holds (calibration.within_sensing)")
        out["budget"]["sensing_tracking_m"] = None if cfg.sensing is None else cfg.sensing.tracking
        out["budget"]["within_tracking"] = (None if cfg.sensing is None
                                            else bool(r.budget["tracking"].max() <= cfg.sensing.tracking))
    return out


def run_details(r: RunResult) -> dict:
    """What the terminal table and the report add to summary.json: per-axis error, guarded points,
    zero-command ticks, speed against real time."""
    err = r.endpoint_error
    return {
        "endpoint_error_axis_max_m": {a: float(np.abs(err[:, i]).max()) for i, a in enumerate("xyz")},
        "guarded_points": [p.name for p in r.points] + (["capsules"] if r.body_guarded else []),
        "body_truth_min_clearance_m": {k: float(v.min()) for k, v in r.body_truth.items()},
        "body_percept_min_clearance_m": {k: float(v.min()) for k, v in r.body_percept.items()},
        "zero_command_ticks": int(r.stopped.sum()),
        "real_time_factor": float(r.t[-1] / r.wall) if r.wall > 0 else float("nan"),
        "real_time_factor_cpu": float(r.t[-1] / r.cpu) if r.cpu > 0 else float("nan"),
    }


def calibration_summary(cfg: Config, res) -> dict:
    """summary.json's ``calibration``: the automated loop's result (qpsafe.sim.calibrate.calibrate_sim)
    and whether it meets the hypothesis the controller's ``[sensing]`` states, |δ̂ − δ| ≤
    calibration_deg per joint (None without a ``[sensing]`` section)."""
    from ..sensing import for_arm

    err = np.abs(np.rad2deg(res.offsets - res.injected))
    bound = None if cfg.sensing is None else np.rad2deg(for_arm(cfg.sensing, err.size, cfg.path).calibration)
    return {"offsets_deg": np.rad2deg(res.offsets).tolist(), "offset_error_deg": err.tolist(),
            "worst_offset_error_deg": float(err.max()), "rms_before_m": res.rms_before, "rms_after_m": res.rms_after,
            "rounds": len(res.rounds),
            "sensing_calibration_deg": None if bound is None else bound.tolist(),
            "within_sensing": None if bound is None else bool((err <= bound).all())}


def summary_document(cfg: Config, mode: str, runs: list[RunResult], calibration: dict | None = None) -> dict:
    """summary.json: ``{"config", "mode", ["qp_engine",] "calibration", "runs": [...]}``. QP mode names
    the tick that ran: the compiled and the Python tick agree to about 1e-12 (docs/native.md), so two
    summaries compare bit for bit only on the same engine; paper mode names its tick as ``paper_engine``.
    ``calibration``: :func:`calibration_summary`
    when validate calibrated first, else null (``--arm`` or ``--uncalibrated``)."""
    doc: dict = {"config": str(cfg.path), "mode": mode}
    engines = sorted({r.engine for r in runs if r.engine})
    if engines:
        doc["qp_engine" if mode == "qp" else "paper_engine"] = engines[0] if len(engines) == 1 else engines
    doc["calibration"] = calibration
    doc["runs"] = [r.summary for r in runs]
    return doc
