"""Per-tick latency of the filter: a script that prints figures (never a timed test).

One closed-loop trajectory of the MPL is drawn first (QP mode, 50 Hz by default; the desired
velocity changes every half second, half of the time toward a random point of the workspace, half
of the time a random push of up to 0.5 m/s, often into a fixture). Then every law is timed on the
same (q, V_des) states, interleaved tick by tick so that machine noise falls on all alike:

* paper mode (eq. 10-12, eq. 9, limits) on the Python tick and on the compiled one, and its Pinocchio kinematics alone;
* QP mode with the persistent ProxSuite object (rows, solve, monitor, fallback), and its kinematics;
* QP mode with the same problem through qpsolvers' daqp, quadprog and proxqp when installed (osqp
  is left out: on the whole-arm problems it stops at its iteration limit after seconds per solve);
* pink (``pin-pink``, the ``bench`` extra): the same MPL model, a FrameTask on the endpoint whose
  target moves by V_des·dt, its ``PositionBarrier`` on the workspace box, and its configuration and
  velocity limits (``solve_ik`` on daqp, and on proxqp);
* mink (``mink``, the ``bench`` extra): the same arm as MuJoCo sees it — the MJCF that
  :func:`qpsafe.sim.mjcf.scene_mjcf` generates from the arm file (Table I), its capsules at the
  set-up's radii and the keep-out boxes made collision geoms — a FrameTask on the ``endpoint`` site
  (target moved by V_des·dt), its ``ConfigurationLimit``, ``VelocityLimit`` and
  ``CollisionAvoidanceLimit`` on every guarded (capsule, keep-out) pair (QP mode's per-tick rate γ
  and margin), on daqp; a second row adds the workspace as six slabs outside its faces, so that
  the hand capsule is kept inside it as QP mode keeps it;
* the native QP tick (``qpsafe.native``), when it is built; the table says so when it is not.

Every peer runs its own whole tick on the same (q, V_des): its own kinematics, its own rows, its
own solve; nothing is carried from one tick to the next that the peer would not carry itself.

``breakdown`` times the stages of the QP tick separately (one more pass, not interleaved), and
``solver_study`` times the solvers alone on the very problems QP mode handed its solver on that
trajectory: ProxSuite as QP mode calls it, ProxSuite's own clock (``solve_time``), and daqp called
directly; with each answer's distance from the exact optimum (daqp's active-set answer).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np

from .config import Config
from .controller import SafetyController

PINK_SOLVERS = ("daqp", "proxqp")
#: qpsolvers backends QP mode's own problem is also timed through (cross-checks of the solve).
QPSOLVERS_BACKENDS = ("daqp", "quadprog", "proxqp")


def python_qp(cfg: Config) -> SafetyController:
    """A QP-mode controller on the Python tick (the reference), whatever ``[qp] engine`` would pick."""
    ctl = SafetyController(cfg, mode="qp")
    ctl.native = None           # the controller's compiled engine, when there is one (docs/native.md)
    return ctl


def three_ball(cfg: Config) -> Config:
    """The set-up as QP mode guarded it before the whole arm (issue 10): the endpoint kept in the
    workspace, a wrist ball (4 cm) and an elbow ball (5 cm) kept out of the keep-outs, and no capsule
    — every capsule/fixture pair exempted, through the set-up's own ``[[exemption]]`` mechanism."""
    from .arm import load_arm
    from .barriers.setup import BodySetup, Exemption
    from .config import ControlPointConfig

    arm = load_arm(cfg.arm_file)
    why = "the bench's three-ball tick (the layout before the whole arm)"
    ex = [Exemption(c.name, k.name, why) for c in arm.capsules for k in cfg.keepouts]
    ex += [Exemption(c.name, cfg.workspace.name, why) for c in arm.capsules if c.workspace]
    points = (ControlPointConfig("endpoint"), ControlPointConfig("wrist", 0.04, False),
              ControlPointConfig("elbow", 0.05, False))
    return dataclasses.replace(cfg, control_points=points, body=BodySetup(cfg.body.radius, tuple(ex)))


def rows_per_tick(ctl: SafetyController) -> int:
    """The QP's barrier rows on the controller's set-up (QPMode.R: the g·q̇·dt ≤ γ(d − m) rows)."""
    return int(ctl.qp.R)


def sample_states(ctl: SafetyController, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Independent random joint poses whose endpoint lies in the workspace, random V_des ≤ 0.5 m/s."""
    rng = np.random.default_rng(seed)
    arm, ws = ctl.arm, ctl.cfg.workspace
    qs, vs = [], []
    while len(qs) < n:
        q = rng.uniform(arm.q_min, arm.q_max)
        if ws.contains(arm.endpoint(q)):
            qs.append(q)
            vs.append(rng.uniform(-0.5, 0.5, 3))
    return np.array(qs), np.array(vs)


def trajectory(cfg: Config, n: int, seed: int = 0, dt: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """n consecutive closed-loop states (q_k, V_des,k) of QP mode from the set-up's start pose."""
    rng = np.random.default_rng(seed)
    ctl = python_qp(cfg)
    dt = dt or 1.0 / cfg.controller.rate
    q = (ctl.arm.home if cfg.start_q is None else cfg.start_q).copy()
    ws = cfg.workspace
    hold = max(1, int(round(0.5 / dt)))
    qs, vs = np.empty((n, ctl.arm.nq)), np.empty((n, 3))
    target, push = None, np.zeros(3)
    for k in range(n):
        if k % hold == 0:
            if rng.random() < 0.5:
                target, push = rng.uniform(ws.lo, ws.hi), None
            else:
                target, push = None, rng.uniform(-0.5, 0.5, 3)
        v = push if target is None else np.clip(2.0 * (target - ctl.arm.endpoint(q)), -0.5, 0.5)
        qs[k], vs[k] = q, v
        q = q + ctl.step(q, v, dt) * dt
    return qs, vs


def time_ticks(fns: dict[str, Callable[[np.ndarray, np.ndarray], object]], qs: np.ndarray,
               vs: np.ndarray, warmup: int = 200) -> dict[str, np.ndarray]:
    """Per-call wall time (µs) of each function on each state, interleaved."""
    for name, fn in fns.items():
        for k in range(min(warmup, len(qs))):
            fn(qs[k], vs[k])
    out = {name: np.empty(len(qs)) for name in fns}
    clock = time.perf_counter_ns
    for k in range(len(qs)):
        for name, fn in fns.items():
            t0 = clock()
            fn(qs[k], vs[k])
            out[name][k] = (clock() - t0) / 1000.0
    return out


#: the rows timed again each on its own (time_alone): the laws a reader compares (run_bench's row names)
ALONE = ("paper mode, Python tick (FK, J, eq. 10-12, eq. 9, limits)", "paper mode, native tick (qpsafe._native; same record)",
         "qp mode, Python tick, ProxSuite (FK, J, rows, solve, monitor)",
         "qp mode, native tick (qpsafe._native; same checks and record)", "pink daqp (PositionBarrier box + limits)")


def alone_rows(names) -> list[str]:
    """The rows of the alone table: ALONE's, and mink's capsule pairs without the workspace slabs."""
    return [k for k in names if k in ALONE or (k.startswith("mink daqp (") and "slabs" not in k)]


def time_alone(fns: dict[str, Callable[[np.ndarray, np.ndarray], object]], qs: np.ndarray,
               vs: np.ndarray, rounds: int = 2) -> dict[str, np.ndarray]:
    """Per-call wall time (µs) of each function run alone over the whole trajectory, ``rounds`` times
    with the order of the functions reversed every round (so a drift of the machine's speed does not
    favour one); the calls of all rounds together. Interleaving (time_ticks) hands each function the
    caches the others have just filled; here each runs warm on its own, as in a control loop."""
    out: dict[str, list[np.ndarray]] = {name: [] for name in fns}
    clock = time.perf_counter_ns
    names = list(fns)
    for r in range(rounds):
        for name in (names if r % 2 == 0 else names[::-1]):
            fn, t = fns[name], np.empty(len(qs))
            for k in range(len(qs)):
                t0 = clock()
                fn(qs[k], vs[k])
                t[k] = (clock() - t0) / 1000.0
            out[name].append(t)
    return {name: np.concatenate(ts) for name, ts in out.items()}


def pink_tick(ctl: SafetyController, dt: float, solver: str) -> Callable[[np.ndarray, np.ndarray], object] | None:
    """pink's differential IK on the same MPL problem, or None if pink is not installed."""
    try:
        import pink
        import pinocchio as pin
        from pink.barriers import PositionBarrier
        from pink.limits import ConfigurationLimit, VelocityLimit
        from pink.tasks import FrameTask
    except ImportError:
        return None
    model = pin.Model(ctl.arm.model)            # a copy: pink reads the velocity limits from it
    model.velocityLimit = ctl.vmax.copy()
    conf = pink.Configuration(model, model.createData(), ctl.arm.home)
    frame = model.frames[ctl.arm.named["endpoint"]].name
    task = FrameTask(frame, position_cost=1.0, orientation_cost=0.0)
    # pink's barrier is continuous-time, ḣ ≥ −gain·h: gain = γ/dt is the same per-tick rate
    barrier = PositionBarrier(frame, p_min=ctl.cfg.workspace.lo, p_max=ctl.cfg.workspace.hi,
                              gain=ctl.cfg.qp.gamma / dt)
    limits = [ConfigurationLimit(model), VelocityLimit(model)]
    damping = ctl.damping ** 2
    failures = [0]

    def tick(q: np.ndarray, v: np.ndarray) -> object:
        conf.update(q)
        target = conf.get_transform_frame_to_world(frame).copy()
        target.translation = target.translation + v * dt
        task.set_target(target)
        try:
            return pink.solve_ik(conf, [task], dt, solver=solver, damping=damping, limits=limits,
                                 barriers=[barrier], safety_break=False)
        except pink.exceptions.NoSolutionFound:
            failures[0] += 1
            return None

    tick.failures = failures  # type: ignore[attr-defined]
    return tick


#: mink's collision pairs are evaluated (``mj_geomDistance``) only within this distance (m). QP mode's
#: rows are always on; beyond 0.3 m a mink row at γ = 0.1 still allows ≥ 1.4 m/s at 50 Hz, more
#: than the bench's commands move any capsule, so the rows left out could not bind.
MINK_DETECTION_DISTANCE = 0.3
#: Thickness (m) of the six slabs that stand for the workspace box in mink's scene (a keep-in box as
#: six keep-outs: a capsule inside the box is clear of every slab; one that leaves it meets a slab).
WORKSPACE_SLAB = 0.5


@dataclasses.dataclass(frozen=True)
class MinkScene:
    """The MuJoCo model mink works on and its collision pairs ((capsule geom, box geom) names)."""

    model: object                     # mujoco.MjModel
    pairs: tuple[tuple[str, str], ...]


def workspace_slabs(cfg: Config) -> tuple:
    """The workspace [lo, hi] as six boxes just outside its faces, each ``WORKSPACE_SLAB`` thick and
    reaching ``WORKSPACE_SLAB`` past the other faces (so the edges and corners are covered too)."""
    from .fixtures import Box

    lo, hi, t = cfg.workspace.lo, cfg.workspace.hi, WORKSPACE_SLAB
    out = []
    for axis in range(3):
        for side, name in ((0, "min"), (1, "max")):
            a, b = lo - t, hi + t
            a, b = a.copy(), b.copy()
            if side == 0:
                b[axis] = lo[axis]
            else:
                a[axis] = hi[axis]
            out.append(Box(f"workspace_{'xyz'[axis]}{name}", a, b))
    return tuple(out)


def mink_scene(cfg: Config, arm, workspace: bool = False) -> MinkScene:
    """The set-up for mink: :func:`qpsafe.sim.mjcf.scene_mjcf`'s MJCF of the arm (no backlash, no
    gravity: kinematics only) with the keep-outs (and, with ``workspace``, the six slabs of
    :func:`workspace_slabs`) as boxes; the capsules get the set-up's radii and, with the boxes, contact
    flags so that mink's ``CollisionAvoidanceLimit`` sees them. Pairs: every capsule against every
    keep-out but the set-up's exemptions; with ``workspace``, each capsule QP mode keeps inside the
    workspace against every slab."""
    import mujoco

    from .sim.mjcf import scene_mjcf

    slabs = workspace_slabs(cfg) if workspace else ()
    xml = scene_mjcf(arm, dataclasses.replace(cfg, keepouts=tuple(cfg.keepouts) + slabs), gravity=False)
    spec = mujoco.MjSpec.from_string(xml)
    exempt = cfg.body.exempt
    pairs: list[tuple[str, str]] = []
    for c in arm.capsules:
        g = spec.geom(c.name)
        g.size[0] = cfg.body.radius_of(c)
        g.contype = g.conaffinity = 1
        pairs += [(c.name, "keepout_" + b.name) for b in cfg.keepouts if (c.name, b.name) not in exempt]
        if c.workspace and (c.name, cfg.workspace.name) not in exempt:
            pairs += [(c.name, "keepout_" + b.name) for b in slabs]
    for b in tuple(cfg.keepouts) + slabs:
        g = spec.geom("keepout_" + b.name)
        g.contype = g.conaffinity = 1
    return MinkScene(spec.compile(), tuple(pairs))


def mink_tick(ctl: SafetyController, dt: float, solver: str = "daqp",
              workspace: bool = False) -> Callable[[np.ndarray, np.ndarray], object] | None:
    """mink's differential IK on the same MPL problem (:func:`mink_scene`), or None if mink is not
    installed. ``tick.pairs``: the collision pairs; ``tick.failures``: ticks mink found no answer."""
    try:
        import mink
    except ImportError:
        return None
    scene = mink_scene(ctl.cfg, ctl.arm, workspace)
    model = scene.model
    conf = mink.Configuration(model, ctl.arm.home)
    task = mink.FrameTask("endpoint", "site", position_cost=1.0, orientation_cost=0.0)
    joints = [model.joint(j).name for j in range(model.njnt)]
    # mink's variable is the displacement Δq = q̇·dt, and its collision row bounds the approach of a
    # pair by gain·(d − d_min)/dt (mink/limits/collision_avoidance_limit.py): gain = γ·dt is QP mode's
    # per-tick rate, n·J·q̇·dt ≤ γ (d − margin) (tests/test_bench.py checks it on mink's answers).
    collision = mink.CollisionAvoidanceLimit(model, [([a], [b]) for a, b in scene.pairs], gain=ctl.cfg.qp.gamma * dt,
                                             minimum_distance_from_collisions=ctl.cfg.qp.margin,
                                             collision_detection_distance=MINK_DETECTION_DISTANCE)
    limits = [mink.ConfigurationLimit(model), mink.VelocityLimit(model, dict(zip(joints, ctl.vmax))), collision]
    damping = ctl.damping ** 2
    failures = [0]

    def tick(q: np.ndarray, v: np.ndarray) -> object:
        conf.update(q)
        here = conf.get_transform_frame_to_world("endpoint", "site")
        task.set_target(mink.SE3.from_rotation_and_translation(here.rotation(), here.translation() + v * dt))
        try:
            return mink.solve_ik(conf, [task], dt, solver, damping=damping, limits=limits)
        except mink.NoSolutionFound:
            failures[0] += 1
            return None

    tick.failures = failures  # type: ignore[attr-defined]
    tick.pairs = scene.pairs  # type: ignore[attr-defined]
    tick.mink_pairs = len(collision.geom_id_pairs)  # type: ignore[attr-defined]  # the pairs mink kept
    tick.configuration = conf  # type: ignore[attr-defined]
    return tick


def native_tick(cfg: Config, dt: float) -> tuple[Callable[[np.ndarray, np.ndarray], object] | None, str]:
    """The controller's QP step on the compiled tick (``qpsafe.native``: kinematics, rows, solve,
    monitor in C++; the same input checks and record as the Python row), and a line saying what it
    is; (None, why) when it is not built or does not run this set-up. ``tick.controller``: the
    controller (its ``native.delegated`` counts the ticks handed back to the Python tick)."""
    try:
        from . import native
    except ImportError:
        return None, "native tick: not built (no qpsafe.native)"
    if not native.available():
        return None, f"native tick: not built ({native.why_unavailable()})"
    ctl = SafetyController(cfg, mode="qp")
    if getattr(ctl, "native", None) is None:
        why = native.unsupported(ctl.qp) or "[qp] engine or QPSAFE_NATIVE=0 chose the Python tick"
        return None, f"native tick: not used ({why})"

    def tick(q: np.ndarray, v: np.ndarray) -> object:
        return ctl.step(q, v, dt)

    tick.controller = ctl  # type: ignore[attr-defined]
    return tick, "native tick: qpsafe._native"


def run_bench(cfg: Config, ticks: int = 5000, seed: int = 0) -> dict[str, np.ndarray]:
    """All laws on one trajectory, interleaved; the keys are the table's rows."""
    import qpsolvers

    if isinstance(ticks, bool) or not isinstance(ticks, int) or ticks < 1:
        raise ValueError(f"ticks must be a whole number ≥ 1, got {ticks!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a whole number ≥ 0, got {seed!r}")

    # every law guards the arm file's elements: pink and mink know no [sensing], so QP mode's grown
    # elements (qpsafe.sensing) would be a larger problem than theirs
    cfg = dataclasses.replace(cfg, sensing=None)
    dt = 1.0 / cfg.controller.rate
    qs, vs = trajectory(cfg, ticks, seed, dt)
    paper = SafetyController(cfg, mode="paper")
    paper_nat = paper.paper_engine == "native"
    if paper_nat:
        native_paper = SafetyController(cfg, mode="paper")       # the controller's default: the compiled tick
        paper.attach_engine(None)                                # the Python tick, the reference
    qp = python_qp(cfg)
    fns: dict[str, Callable[[np.ndarray, np.ndarray], object]] = {
        "paper mode, Python tick (FK, J, eq. 10-12, eq. 9, limits)": lambda q, v: paper.step(q, v, dt),
        "  of which kinematics (Pinocchio FK + J, endpoint)": lambda q, v: paper.arm.kinematics(q, paper._frames),
        "qp mode, Python tick, ProxSuite (FK, J, rows, solve, monitor)": lambda q, v: qp.step(q, v, dt),
        f"  of which kinematics ({len(qp.qp.frames)} points)": lambda q, v: qp.arm.kinematics(q, qp.qp.frames),
    }
    # the problem pink solves: the endpoint only, the workspace box only (no keep-outs)
    from .config import ControlPointConfig

    same = python_qp(dataclasses.replace(cfg, keepouts=(), control_points=(ControlPointConfig("endpoint"),)))
    fns["qp mode, ProxSuite, pink's problem (endpoint, workspace only)"] = lambda q, v: same.step(q, v, dt)
    three = python_qp(three_ball(cfg))
    fns["qp mode, Python tick, three balls (endpoint, wrist 4 cm, elbow 5 cm; no capsules)"] = \
        lambda q, v: three.step(q, v, dt)
    rows = {"whole arm (capsules + endpoint)": rows_per_tick(qp), "three balls": rows_per_tick(three),
            "pink's problem": rows_per_tick(same)}
    # osqp is left out: on the whole-arm problems it ends at its iteration limit after seconds per solve
    for name in QPSOLVERS_BACKENDS:
        if name in qpsolvers.available_solvers:
            c = python_qp(dataclasses.replace(cfg, qp=dataclasses.replace(cfg.qp, solver=name)))
            fns[f"qp mode, qpsolvers {name}"] = lambda q, v, c=c: c.step(q, v, dt)
    missing: list[str] = []
    if paper_nat:
        fns["paper mode, native tick (qpsafe._native; same record)"] = lambda q, v: native_paper.step(q, v, dt)
    nat, why = native_tick(cfg, dt)
    if nat is not None:
        fns["qp mode, native tick (qpsafe._native; same checks and record)"] = nat
        nat3, _ = native_tick(three_ball(cfg), dt)
        if nat3 is not None:
            fns["qp mode, native tick, three balls"] = nat3
    else:
        missing.append(why)
    for s in PINK_SOLVERS:
        t = pink_tick(qp, dt, s)
        if t is None:
            missing.append("pink: not installed (the bench extra: pip install -e '.[bench]'; make bench does it)")
            break
        if s in qpsolvers.available_solvers:
            fns[f"pink {s} (PositionBarrier box + limits)"] = t
        else:
            missing.append(f"pink {s}: qpsolvers has no {s}")
    for ws in (False, True):
        t = mink_tick(qp, dt, "daqp", workspace=ws) if "daqp" in qpsolvers.available_solvers else None
        if t is None:
            missing.append("mink: not installed (the bench extra: pip install -e '.[bench]'; make bench does it)"
                           if "daqp" in qpsolvers.available_solvers else "mink: qpsolvers has no daqp")
            break
        n_pairs = t.mink_pairs  # type: ignore[attr-defined]
        what = f"{n_pairs} capsule–box pairs" + (", workspace as 6 slabs" if ws else "") + " + limits"
        fns[f"mink daqp ({what})"] = t
    out = time_ticks(fns, qs, vs)
    if nat is not None:                 # (counted on the interleaved pass: warm-up and timed ticks)
        c = nat.controller.native  # type: ignore[attr-defined]
        missing.append(f"native tick: {c.delegated} of {c.ticks} ticks handed to the Python tick (delegated)")
    out["__alone__"] = time_alone({k: fns[k] for k in alone_rows(fns)}, qs, vs)  # type: ignore[assignment]
    out["__missing__"] = missing  # type: ignore[assignment]
    out["__rows__"] = rows  # type: ignore[assignment]
    out["__paths__"] = _paths(qp, qs, vs, dt)  # type: ignore[assignment]
    out["__stages__"] = breakdown(cfg, qs, vs)  # type: ignore[assignment]
    if nat is not None:                 # the native row's stages (qpsafe.native.stage_profile, separate pass)
        from .native import stage_profile

        out["__native_stages__"] = stage_profile(cfg, qs, vs, dt)  # type: ignore[assignment]
    out["__solvers__"] = solver_study(cfg, qs, vs)  # type: ignore[assignment]
    return out


def captured_problems(cfg: Config, qs: np.ndarray, vs: np.ndarray) -> list[tuple[np.ndarray, ...]]:
    """(H, g, C, u, lb, ub) of every tick on which QP mode called its solver, in order."""
    dt = 1.0 / cfg.controller.rate
    ctl = python_qp(cfg)
    solve = ctl.qp.solver.solve
    probs: list[tuple[np.ndarray, ...]] = []

    def capture(*a: np.ndarray) -> object:
        probs.append(tuple(np.array(x, float) for x in a))
        return solve(*a)

    ctl.qp.solver.solve = capture  # type: ignore[method-assign]
    for q, v in zip(qs, vs):
        ctl.step(q, v, dt)
    return probs


def solver_study(cfg: Config, qs: np.ndarray, vs: np.ndarray) -> dict[str, object]:
    """The solvers alone on QP mode's constrained problems: µs per solve, and accuracy.

    Rows: ProxSuite as QP mode calls it (``ProxQP.solve``: update, warm-started solve, one cold
    retry), ProxSuite's own C++ clock for its solve (a second object with ``compute_timings``), and
    daqp's own Python call (no qpsolvers layer) if installed. Accuracy is max |x − x*| against
    daqp's answer x* (an active-set solver: exact to rounding on these strictly convex QPs).
    """
    from .laws.qp import INF, ProxQP

    probs = captured_problems(cfg, qs, vs)
    out: dict[str, object] = {"problems": len(probs)}
    if not probs:
        return out
    n, m = probs[0][0].shape[0], probs[0][2].shape[0]
    prox = ProxQP(n, m, cfg.qp)
    timed = ProxQP(n, m, cfg.qp)
    timed.timings = timed.qp.settings.compute_timings = True
    wall, own, xs = [], [], []
    for H, g, C, u, lb, ub in probs:
        prox._last = timed._last = None      # ProxSuite on every problem (not the last solve's active set)
        r = prox.solve(H, g, C, u, lb, ub)
        wall.append(r.seconds * 1e6)
        xs.append(np.array(r.x) if r.ok else None)
        timed.solve(H, g, C, u, lb, ub)
        own.append(float(timed.qp.results.info.solve_time) + float(timed.qp.results.info.setup_time))
    out["ProxSuite, as QP mode calls it (wall)"] = np.array(wall)
    out["ProxSuite, its own clock (setup + solve)"] = np.array(own)
    try:
        import daqp
    except ImportError:
        return out
    lo, sense = np.full(m, -INF), np.zeros(m + n, dtype=np.int32)
    t, err = [], []
    for (H, g, C, u, lb, ub), x in zip(probs, xs):
        A = np.ascontiguousarray(C)
        t0 = time.perf_counter()
        xd, _, flag, _ = daqp.solve(H, g, A, np.concatenate((ub, u)), np.concatenate((lb, lo)), sense)
        t.append((time.perf_counter() - t0) * 1e6)
        if flag > 0 and x is not None:
            err.append(float(np.abs(x - xd).max()))
    out["daqp, its Python call"] = np.array(t)
    out["__error__"] = np.array(err)
    return out


def _paths(ctl: SafetyController, qs: np.ndarray, vs: np.ndarray, dt: float) -> dict[str, int]:
    counts: dict[str, int] = {}
    for q, v in zip(qs, vs):
        ctl.step(q, v, dt)
        counts[ctl.last.path] = counts.get(ctl.last.path, 0) + 1
    return counts


def breakdown(cfg: Config, qs: np.ndarray, vs: np.ndarray) -> dict[str, float]:
    """Mean µs per tick of each stage of the QP tick (stages timed by wrapping them; one pass).

    Means, so that the stages add up to the whole tick's mean; the whole tick's median follows.
    """
    from . import qpmode

    dt = 1.0 / cfg.controller.rate
    ctl = python_qp(cfg)
    m = ctl.qp
    clock = time.perf_counter_ns
    acc: dict[str, float] = {}

    def wrap(name: str, fn: Callable) -> Callable:
        def inner(*a, **k):
            t0 = clock()
            r = fn(*a, **k)
            acc[name] = acc.get(name, 0.0) + (clock() - t0) / 1000.0
            return r
        return inner

    saved = qpmode.first_failing_row
    ctl.arm.kinematics = wrap("kinematics (Pinocchio, all points)", ctl.arm.kinematics)  # type: ignore[method-assign]
    m.rows.build = wrap("barrier rows (faces, max-face choice)", m.rows.build)  # type: ignore[method-assign]
    m._solve = wrap("QP answer: eq. 9 shortcut check, else the solver", m._solve)  # type: ignore[method-assign]
    m.solver.solve = wrap("  of which ProxQP.solve (dual steps from the last set, else ProxSuite)", m.solver.solve)  # type: ignore[method-assign]
    m._accepts = wrap("monitor: row_holds on every row", m._accepts)  # type: ignore[method-assign]
    m._clear = wrap("monitor: FK along the tick, clearances", m._clear)  # type: ignore[method-assign]
    qpmode.first_failing_row = wrap("monitor: row_holds on every row", saved)
    names = ["kinematics (Pinocchio, all points)", "barrier rows (faces, max-face choice)",
             "QP answer: eq. 9 shortcut check, else the solver", "  of which ProxQP.solve (dual steps from the last set, else ProxSuite)",
             "monitor: row_holds on every row", "monitor: FK along the tick, clearances"]
    per: dict[str, list[float]] = {k: [] for k in names}
    called = 0
    try:
        for q, v in zip(qs, vs):
            acc.clear()
            t0 = clock()
            ctl.step(q, v, dt)
            total = (clock() - t0) / 1000.0
            called += "  of which ProxQP.solve (dual steps from the last set, else ProxSuite)" in acc
            for k in names:
                per[k].append(acc.get(k, 0.0))
            inner = sum(v for k, v in acc.items() if not k.startswith("  "))
            per.setdefault("rest (input checks, QP data, record)", []).append(total - inner)
            per.setdefault("whole tick (mean)", []).append(total)
    finally:
        qpmode.first_failing_row = saved
    out = {k: float(np.mean(v)) for k, v in per.items()}
    out["whole tick (median)"] = float(np.median(per["whole tick (mean)"]))
    out[f"ticks that called ProxQP.solve: {called} of {len(qs)}"] = float("nan")
    return out


def _latency_table(console, results: dict[str, np.ndarray], title: str) -> float | None:
    """One latency table (median, p99, max and the ratios to pink's and mink's daqp rows); pink's median."""
    from rich.table import Table

    ref_name = next((k for k in results if k.startswith("pink") and "daqp" in k), None)
    ref = float(np.median(results[ref_name])) if ref_name else None
    mink_name = next((k for k in results if k.startswith("mink")), None)
    mref = float(np.median(results[mink_name])) if mink_name else None
    table = Table(title=title)
    for col in ("path", "median", "p99", "max", "pink daqp ÷ this", "mink daqp ÷ this"):
        table.add_column(col, justify="right" if col != "path" else "left")
    for name, t in results.items():
        med = float(np.median(t))
        ratio = "" if ref is None or name.startswith("  ") else f"{ref / med:.2f}×"
        mratio = "" if mref is None or name.startswith("  ") else f"{mref / med:.2f}×"
        table.add_row(name, f"{med:.1f}", f"{np.percentile(t, 99):.1f}", f"{t.max():.1f}", ratio, mratio)
    console.print(table)
    return ref


def print_bench(results: dict[str, np.ndarray], stages: dict[str, float] | None = None) -> None:
    from rich.console import Console
    from rich.table import Table

    paths = results.pop("__paths__", None)  # type: ignore[arg-type]
    solvers = results.pop("__solvers__", None)  # type: ignore[arg-type]
    stages = results.pop("__stages__", None) or stages  # type: ignore[arg-type]
    missing = results.pop("__missing__", None) or []  # type: ignore[arg-type]
    rows = results.pop("__rows__", None) or {}  # type: ignore[arg-type]
    native_stages = results.pop("__native_stages__", None) or []  # type: ignore[arg-type]
    alone = results.pop("__alone__", None) or {}  # type: ignore[arg-type]
    n = len(next(iter(results.values())))
    console = Console(width=150)
    ref = _latency_table(console, results, f"per-tick latency, µs ({n} ticks, one trajectory, interleaved tick by tick)")
    if alone:
        rounds = len(next(iter(alone.values()))) // max(n, 1)
        _latency_table(console, alone, f"per-tick latency, µs, each law alone ({n} ticks × {rounds} rounds, "
                                       "the order reversed every round)")
    for line in missing:
        console.print(line, markup=False)
    if rows:
        console.print("QP barrier rows per tick: " + ", ".join(f"{k} {v}" for k, v in rows.items()),
                      markup=False)
    if paths:
        console.print("QP mode paths on this trajectory: " + ", ".join(f"{k} {v}" for k, v in sorted(paths.items())))
    if stages:
        st = Table(title="where the QP tick's time goes (mean µs per tick, separate pass)")
        st.add_column("stage")
        st.add_column("µs", justify="right")
        for k, v in stages.items():
            st.add_row(k, "" if v != v else f"{v:.1f}")
        console.print(st)
    if native_stages:
        st = Table(title="where the native tick's time goes (mean µs per tick, separate pass; C++ stage profile)")
        for col in ("stage", "ticks", "µs"):
            st.add_column(col, justify="left" if col == "stage" else "right")
        for row in native_stages:
            st.add_row(row.name, str(row.calls), "" if row.us_per_tick != row.us_per_tick else f"{row.us_per_tick:.1f}")
        console.print(st)
    if solvers and solvers.get("problems"):
        sv = Table(title=f"the solver alone, on the {solvers['problems']} problems QP mode sent it above (µs per solve)")
        for col in ("solver", "median", "p99", "max"):
            sv.add_column(col, justify="right" if col != "solver" else "left")
        for k, t in solvers.items():
            if isinstance(t, np.ndarray) and not k.startswith("__"):
                sv.add_row(k, f"{np.median(t):.1f}", f"{np.percentile(t, 99):.1f}", f"{t.max():.1f}")
        console.print(sv)
        err = solvers.get("__error__")
        if isinstance(err, np.ndarray) and err.size:
            console.print(f"ProxSuite's answer vs daqp's (exact): max |Δq̇| {err.max():.2e} rad/s; "
                          f"{int((err > 1e-6).sum())} of {err.size} differ by more than 1e-6", markup=False)
        if ref is not None:
            console.print(f"budget of the 5× target: pink daqp median / 5 = {ref / 5:.1f} µs for the whole tick",
                          markup=False)
