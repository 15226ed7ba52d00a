"""QP mode in the controller: rows hold after every tick, degenerate cases end in the fallback,
wrist and elbow control points, bad input. Every tick is re-checked here independently of
qpsafe.monitor (rows re-derived from the boxes, true distances from Pinocchio at q + q̇·dt; the
arm's capsules from dense samples along each segment, tests/body_check.py)."""

import dataclasses

import numpy as np
import pytest

import qpsafe
from qpsafe.fixtures import Box
from qpsafe.monitor import CONSTANTS as C

from . import qp_record
from .body_check import capsule_clearances
from .conftest import CONFIGS, unhurried
from .conftest import law_config

PATHS = {"qp", "fallback", "recovery", "stop"}


def face_distance_max(p, box):
    """max over the six faces of the outside distance (> 0 iff outside the box)."""
    return float(np.max(np.concatenate((p - box.hi, box.lo - p))))


def independent_check(ctl, q, qd, dt):
    """Re-derive every row of the tick and the true clearances; return whether the state was safe."""
    cfg, arm, p = ctl.cfg, ctl.arm, ctl.cfg.qp
    assert np.all(np.isfinite(qd)) and qd.shape == (arm.nq,)
    assert np.all(np.abs(qd) <= ctl.vmax + 1e-12)
    g, m0, dtr = p.gamma, p.margin, max(dt, C.dt_min)
    rows = []   # (lhs, rhs) with lhs = g·q̇·dt, rhs = γ(d − m)
    for cp in cfg.control_points:
        x = arm.position(q, cp.frame)
        J = arm.jacobian(q, cp.frame)
        m = m0 + cp.radius
        if cp.workspace:
            for a in range(3):
                rows.append((J[a] @ qd * dtr, g * (min(cfg.workspace.hi[a] - x[a], 4.0) - m)))
                rows.append((-J[a] @ qd * dtr, g * (min(x[a] - cfg.workspace.lo[a], 4.0) - m)))
        for box in cfg.keepouts:
            dist = np.concatenate((x - box.hi, box.lo - x))
            e = int(np.argmax(dist))
            vhat = np.zeros(3)
            vhat[e % 3] = -1.0 if e < 3 else 1.0
            rows.append((vhat @ J @ qd * dtr, g * (min(dist[e], 4.0) - m)))
    for i in range(arm.nq):
        rows.append((qd[i] * dtr, g * (min(arm.q_max[i] - q[i], 4.0) - p.joint_margin)))
        rows.append((-qd[i] * dtr, g * (min(q[i] - arm.q_min[i], 4.0) - p.joint_margin)))
    lhs, rhs = np.array(rows).T
    safe = bool(np.all(rhs > 1e-12))
    qn = q + qd * dt
    intrusion, breach = -np.inf, -np.inf
    for cp in cfg.control_points:
        xn, x0 = arm.position(qn, cp.frame), arm.position(q, cp.frame)
        dists = [face_distance_max(xn, b) for b in cfg.keepouts]
        now = [face_distance_max(x0, b) for b in cfg.keepouts]
        if cp.workspace:
            dists.append(float(np.min(np.concatenate((cfg.workspace.hi - xn, xn - cfg.workspace.lo)))))
            now.append(float(np.min(np.concatenate((cfg.workspace.hi - x0, x0 - cfg.workspace.lo)))))
        for dn, d0 in zip(dists, now):
            if d0 >= cp.radius:          # not breached now: must not be breached next
                breach = max(breach, cp.radius - dn)
            else:                         # already breached: must not get worse
                assert dn >= d0 - 1e-12, (cp.frame, d0, dn)
            if d0 >= m0 + cp.radius:
                intrusion = max(intrusion, m0 + cp.radius - dn)
    # ... and on the way there: the joint-space path q + τ q̇ dt bends the task-space path
    for tau in (0.25, 0.5, 0.75):
        qt = q + qd * (tau * dt)
        for cp in cfg.control_points:
            x0, xt = arm.position(q, cp.frame), arm.position(qt, cp.frame)
            for b in cfg.keepouts:
                if face_distance_max(x0, b) >= cp.radius:
                    breach = max(breach, cp.radius - face_distance_max(xt, b))
    # the capsules (issue 10): (lower, upper) bounds of every guarded pair's true clearance; safe
    # for the capsules iff each keeps the margin (undecided within the sampling bound)
    cap0 = capsule_clearances(cfg, arm, q)
    cap_safe = True if bool((cap0[:, 0] > m0 + 1e-9).all()) else (False if bool((cap0[:, 1] < m0 - 1e-9).any()) else None)
    for qt in (qn, q + qd * (0.5 * dt)):
        capt = capsule_clearances(cfg, arm, qt)
        clear0 = cap0[:, 0] >= 0.0
        breach = max(breach, float(np.max(-capt[clear0, 1], initial=-np.inf)))   # not breached now: not next
        assert np.all(capt[~clear0, 1] >= cap0[~clear0, 0] - 1e-12)               # breached: not worse
    qp_record.WORST["ticks checked"] += 1
    qp_record.note("breach at q + q̇·dt (m)", breach)
    assert breach <= 0.0, breach                   # no fixture breached that was not already
    if safe:
        viol = float(np.max(lhs - rhs))
        qp_record.note("linear row, safe state (m)", viol)
        assert viol <= 0.0, viol                   # the points' rows hold on every path here
        if cap_safe:
            assert ctl.last.path in ("qp", "fallback"), ctl.last.why
            qp_record.note("margin intrusion at q + q̇·dt (m)", intrusion)
        elif cap_safe is False:                    # a capsule inside its margin: the proven rows or recovery
            assert ctl.last.path in ("qp", "recovery", "stop"), ctl.last.why
    elif ctl.last.path == "qp":
        # inside a margin only (no region): the proven rows with the true d, i.e. every violated
        # row moves away by at least γ(m − d) this tick (the barrier's own decrease)
        assert inside_margin_only(ctl, q), ctl.last.why
        assert np.all(lhs <= rhs + 1e-15), float(np.max(lhs - rhs))
    else:
        assert ctl.last.path in ("recovery", "stop"), ctl.last.path
        bad = rhs <= 1e-12
        assert np.all(lhs[bad] <= 0.0)             # violated rows: only away
        assert np.all(lhs[~bad] <= rhs[~bad] + 1e-15)
    return safe


def inside_margin_only(ctl, q) -> bool:
    """No guarded point inside a region (its true clearance ≥ 0) and every joint in its range."""
    arm, cfg = ctl.arm, ctl.cfg
    if not arm.within_limits(q):
        return False
    for cp in cfg.control_points:
        x = arm.position(q, cp.frame)
        # the true (Euclidean) ball-to-box clearance: at a box's edges and corners it exceeds the
        # largest face distance
        if any(np.linalg.norm(np.maximum(np.maximum(b.lo - x, x - b.hi), 0.0)) < cp.radius for b in cfg.keepouts):
            return False
        if cp.workspace and float(np.min(np.concatenate((cfg.workspace.hi - x, x - cfg.workspace.lo)))) < cp.radius:
            return False
    return True


def workspace_states(ctl, rng, n):
    arm, cfg = ctl.arm, ctl.cfg
    out = []
    while len(out) < n:
        q = rng.uniform(arm.q_min, arm.q_max)
        if cfg.workspace.contains(arm.endpoint(q)):
            out.append(q)
    return out


@pytest.fixture(scope="module")
def seated_qp():
    return qpsafe.SafetyController(law_config("seated.toml"), mode="qp")


def test_no_row_violated_after_any_tick_on_random_states(seated_qp, rng):
    ctl = seated_qp
    paths = {}
    for q in workspace_states(ctl, rng, 600):
        dt = float(rng.choice([0.002, 0.01, 0.02, 0.1]))
        v = rng.uniform(-1.0, 1.0, 3)
        qd = ctl.step(q, v, dt)
        independent_check(ctl, q, qd, dt)
        paths[ctl.last.path] = paths.get(ctl.last.path, 0) + 1
    assert paths.get("qp", 0) > 100 and paths.get("recovery", 0) > 10, paths


@pytest.mark.parametrize("setup", ["seated", "lying"])
@pytest.mark.parametrize("rate", [10.0, 50.0, 500.0])
def test_closed_loop_random_walk_never_breaches(setup, rate, rng):
    cfg = unhurried(law_config(setup))
    ctl = qpsafe.SafetyController(cfg, mode="qp")
    q, dt = cfg.start_q.copy(), 1.0 / rate
    v = np.zeros(3)
    paths: dict[str, int] = {}
    ticks = int(6.0 * rate) if rate < 500 else 1500
    for k in range(ticks):
        if k % max(1, int(0.5 * rate)) == 0:
            v = rng.uniform(-0.6, 0.6, 3)         # a new push every half second, often into a fixture
        qd = ctl.step(q, v, dt)
        independent_check(ctl, q, qd, dt)          # rows hold, nothing breached
        q = q + qd * dt
        paths[ctl.last.path] = paths.get(ctl.last.path, 0) + 1
    # Linearisation error may leave a point a fraction of a millimetre inside its margin (then a
    # recovery tick moves it out); it never breaches, and the QP answer is used on most ticks.
    assert paths.get("stop", 0) == 0 and paths["qp"] > 0.8 * ticks, paths


def make(write_config, body, **qp):
    text = """
        [controller]
        mode = "qp"
        damping = 0.005
        [fixtures]
        slowdown_distance = 0.10
        pushback_distance = 0.025
        pushback_speed = 1.0
        [workspace]
        min = [0.0, -0.40, -0.50]
        max = [0.60, 0.30, 0.25]
    """ + body
    cfg = qpsafe.load_config(write_config(text))
    if qp:
        cfg = dataclasses.replace(cfg, qp=dataclasses.replace(cfg.qp, **qp))
    return qpsafe.SafetyController(cfg)


def test_start_inside_a_box_recovers(write_config, arm):
    q0 = arm.home.copy()
    p = arm.endpoint(q0)
    body = f"""
        [[keepout]]
        name = "block"
        min = [{p[0] - 0.05}, {p[1] - 0.05}, {p[2] - 0.02}]
        max = [{p[0] + 0.05}, {p[1] + 0.05}, {p[2] + 0.10}]
    """
    ctl = make(write_config, body)
    box = ctl.cfg.keepouts[0]
    q, dt = q0.copy(), 0.02
    depth = face_distance_max(p, box)
    recovering = 0
    for _ in range(200):
        qd = ctl.step(q, np.array([0.0, 0.0, 0.2]), dt)     # the user pushes deeper in
        safe = independent_check(ctl, q, qd, dt)
        q = q + qd * dt
        new = face_distance_max(arm.endpoint(q), box)
        if not safe:                                          # inside the box or its margin
            recovering += 1
            # inside the box: recovery; only inside its margin, the proven row may hold as is (qp)
            assert ctl.last.path == "recovery" or (ctl.last.path == "qp" and inside_margin_only(ctl, q - qd * dt)), \
                (ctl.last.path, ctl.last.why)
            assert new > depth                                # only away, every tick
        depth = new
    assert recovering > 5
    assert depth >= ctl.cfg.qp.margin - 1e-3                  # out, and past the margin


def test_two_boxes_pinching_a_gap(write_config, arm):
    q0 = arm.home.copy()
    p = arm.endpoint(q0)
    # two boxes 3 cm apart along z around the hand: a gap narrower than twice the 2 cm margin
    body = f"""
        [[keepout]]
        name = "left"
        min = [{p[0] - 0.2}, {p[1] - 0.2}, {p[2] - 0.3}]
        max = [{p[0] + 0.2}, {p[1] + 0.2}, {p[2] - 0.015}]
        [[keepout]]
        name = "right"
        min = [{p[0] - 0.2}, {p[1] - 0.2}, {p[2] + 0.015}]
        max = [{p[0] + 0.2}, {p[1] + 0.2}, {p[2] + 0.3}]
    """
    ctl = make(write_config, body)
    q, dt = q0.copy(), 0.02
    seen = set()
    for k in range(150):
        v = np.array([0.0, 0.0, 0.3 if k % 40 < 20 else -0.3])
        qd = ctl.step(q, v, dt)
        independent_check(ctl, q, qd, dt)
        seen.add(ctl.last.path)
        q = q + qd * dt
    assert seen <= PATHS and seen & {"recovery", "stop"}
    x = arm.endpoint(q)
    assert all(face_distance_max(x, b) >= 0.0 for b in ctl.cfg.keepouts)   # never inside


def test_joint_limit_against_a_face(write_config, arm, rng):
    # elbow at its Table I minimum (0°, straight), hand 3 cm from the workspace's -y face
    q0 = np.deg2rad([60.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    p = arm.endpoint(q0)
    body = f"""
        [workspace]
        min = [{p[0] - 0.5}, {p[1] - 0.03}, {p[2] - 0.5}]
        max = [{p[0] + 0.3}, {p[1] + 0.5}, {p[2] + 0.5}]
    """
    text_ctl = make(write_config, "").cfg
    cfg = dataclasses.replace(text_ctl, workspace=Box("workspace", p - [0.5, 0.03, 0.5], p + [0.3, 0.5, 0.5]))
    ctl = qpsafe.SafetyController(cfg, mode="qp")
    q, dt = q0.copy(), 0.02
    for _ in range(150):
        qd = ctl.step(q, np.array([0.1, -0.4, 0.0]), dt)
        independent_check(ctl, q, qd, dt)
        q = q + qd * dt
    assert q[3] >= arm.q_min[3] - 1e-12
    assert body


def test_singular_pose_is_finite_and_safe(write_config, arm, rng):
    q = np.zeros(arm.nq)
    q[0] = np.deg2rad(90)                      # arm straight out forward: J loses rank along x
    q[3] = 0.01                                # (the elbow's limit is 0: stay just inside it and its margin)
    p = arm.endpoint(q)
    cfg = make(write_config, "").cfg
    cfg = dataclasses.replace(cfg, workspace=Box("workspace", p - 0.3, p + 0.05 + [0.3, 0, 0]))
    ctl = qpsafe.SafetyController(cfg, mode="qp")
    for damping in (0.005, 0.0):
        ctl.qp.damping = damping if damping > 0 else 1e-4
        for _ in range(50):
            v = rng.uniform(-1, 1, 3)
            v[0] = abs(v[0])                    # pull along the singular direction
            qd = ctl.step(q, v, 0.02)
            assert independent_check(ctl, q, qd, 0.02)


def test_joint_outside_its_limit_moves_back(seated_qp):
    q = seated_qp.cfg.start_q.copy()
    q[3] = seated_qp.arm.q_max[3] + 0.01        # elbow 0.6° past its limit
    qd = seated_qp.step(q, np.array([0.0, 0.0, 0.0]), 0.02)
    assert seated_qp.last.path == "recovery" and "joint 4" in seated_qp.last.why
    assert qd[3] < 0
    independent_check(seated_qp, q, qd, 0.02)


def test_recovery_refuses_a_dt_below_dt_min(seated_qp):
    """In an unsafe state a dt below dt_min is not checked at the raised dt (unsound there,
    proofs/Monitor.v row_exact_dt_mono): the tick stops. The old code recovered at dt_min."""
    q = seated_qp.cfg.start_q.copy()
    q[3] = seated_qp.arm.q_max[3] + 0.01        # unsafe: a joint past its limit
    qd = seated_qp.step(q, np.zeros(3), C.dt_min / 2)
    assert np.all(qd == 0) and seated_qp.last.path == "stop" and "dt_min" in seated_qp.last.why
    qd = seated_qp.step(q, np.zeros(3), C.dt_min)  # at dt_min itself recovery runs as before
    assert seated_qp.last.path == "recovery" and qd[3] < 0
    q = seated_qp.cfg.start_q.copy()             # a safe state below dt_min: checked at dt_min (sound)
    seated_qp.step(q, np.array([0.05, 0.0, 0.0]), C.dt_min / 2)
    assert seated_qp.last.path in ("qp", "fallback")


def test_recovery_refuses_a_distance_below_minus_d_abs_max(write_config, arm):
    """A point more than d_abs_max = 4 m inside a box: the clamp to −4 m would be less strict, so
    recovery is refused (stop). The old code clamped and recovered."""
    cfg = qpsafe.load_config(write_config("""
        [controller]
        mode = "qp"
        damping = 0.005
        [fixtures]
        slowdown_distance = 0.10
        pushback_distance = 0.025
        pushback_speed = 1.0
        [workspace]
        min = [-30.0, -30.0, -30.0]
        max = [30.0, 30.0, 30.0]
        [[keepout]]
        name = "huge"
        min = [-20.0, -20.0, -20.0]
        max = [20.0, 20.0, 20.0]
    """))
    ctl = qpsafe.SafetyController(cfg)
    q = arm.home.copy()
    qd = ctl.step(q, np.array([0.1, 0.0, 0.0]), 0.02)
    assert np.all(qd == 0) and ctl.last.path == "stop" and "below −4" in ctl.last.why


def test_bad_input_in_qp_mode(seated_qp):
    q = seated_qp.cfg.start_q.copy()
    qd = seated_qp.step(np.full(7, np.nan), np.zeros(3), 0.02)
    assert np.all(qd == 0) and seated_qp.last.fault
    qd = seated_qp.step(q, np.array([np.inf, 0, 0]), 0.02)
    assert np.all(qd == 0) and seated_qp.last.path == "stop"
    qd = seated_qp.step(q, np.array([0.1, 0, 0]), 0.2)         # 5 Hz: above the proven dt range
    assert np.all(qd == 0) and seated_qp.last.path == "stop" and "dt" in seated_qp.last.why
    qd = seated_qp.step(q, np.array([1e6, 0, 0]), 0.02)         # absurd request: a decoder fault
    assert np.all(qd == 0) and seated_qp.last.path == "stop" and "max_input_speed" in seated_qp.last.fault
    qd = seated_qp.step(q, np.array([4.9, 0, 0]), 0.02)         # fast but plausible: limited, finite
    assert np.all(np.isfinite(qd)) and np.all(np.abs(qd) <= seated_qp.vmax)
    independent_check(seated_qp, q, qd, 0.02)


def test_solver_failure_goes_to_the_fallback(seated_qp, monkeypatch):
    from qpsafe.laws.qp import SolveResult

    ctl = qpsafe.SafetyController(seated_qp.cfg, mode="qp")
    q = ctl.cfg.start_q
    for x, status in ((np.full(7, np.nan), "exception: boom"), (np.full(7, 3.0), "PROXQP_MAX_ITER_REACHED")):
        monkeypatch.setattr(ctl.qp, "_solve", lambda *a, x=x, s=status: SolveResult(x, False, s, 0, 0.0))
        qd = ctl.step(q, np.array([0.3, 0.0, 0.0]), 0.02)
        assert ctl.last.path == "fallback" and status in ctl.last.why
        independent_check(ctl, q, qd, 0.02)
    # a solver that says "solved" but returns a row-breaking answer: the monitor catches it
    monkeypatch.setattr(ctl.qp, "_solve", lambda *a: SolveResult(np.full(7, 2.0), True, "PROXQP_SOLVED", 1, 0.0))
    q2 = q.copy()
    qd = ctl.step(q2, np.array([0.3, 0.0, 0.0]), 0.1)
    assert ctl.last.path == "fallback" and ctl.last.fallback_scale < 1
    independent_check(ctl, q2, qd, 0.1)
    # a slow solve (1 s by the wall clock) is only measured: the answer is the same as a fast one's
    # (a tick is a pure function of state, input and set-up; the work is bounded by iterations)
    answers = []
    for seconds in (1e-6, 1.0):
        monkeypatch.setattr(ctl.qp, "_solve", lambda *a, t=seconds: SolveResult(np.zeros(7), True, "PROXQP_SOLVED", 1, t))
        answers.append(ctl.step(q, np.array([0.3, 0.0, 0.0]), 0.02))
        assert ctl.last.path == "qp" and ctl.last.why is None
        assert ctl.last.solve_seconds == seconds        # measured and recorded, nothing more
    assert np.array_equal(answers[0], answers[1])


def test_elbow_and_wrist_points_are_guarded(write_config, arm):
    """A box where the elbow goes but the hand does not: paper mode lets the elbow in, QP does not."""
    q0 = arm.home.copy()
    goal = arm.endpoint(q0) + np.array([-0.05, -0.25, 0.10])     # hand down, out and back
    free = make(write_config, "")
    free.mode = "paper"
    q, hand, elbow = q0.copy(), [], []
    for _ in range(150):
        q = q + free.step(q, 2.0 * (goal - arm.endpoint(q)), 0.02) * 0.02
        hand.append(arm.endpoint(q))
        elbow.append(arm.position(q, "elbow"))
    e_mid = elbow[40]                              # a box around the elbow's path, half way
    box = f"""
        [[keepout]]
        name = "post"
        min = [{e_mid[0] - 0.03}, {e_mid[1] - 0.03}, {e_mid[2] - 0.03}]
        max = [{e_mid[0] + 0.03}, {e_mid[1] + 0.03}, {e_mid[2] + 0.03}]
        [[control_point]]
        frame = "endpoint"
        [[control_point]]
        frame = "wrist"
        radius = 0.03
        workspace = false
        [[control_point]]
        frame = "elbow"
        radius = 0.04
        workspace = false
    """
    ctl = make(write_config, box)
    post = ctl.cfg.keepouts[0]
    # the hand's path stays clear of the post (beyond the slow-down distance): only the elbow meets it
    assert min(face_distance_max(x, post) for x in hand) > 0.1
    for mode in ("paper", "qp"):
        ctl.mode = mode
        q, dt = q0.copy(), 0.02
        closest = np.inf
        for _ in range(150):
            v = 2.0 * (goal - arm.endpoint(q))   # eq. 7 toward the hand's goal
            qd = ctl.step(q, v, dt)
            if mode == "qp":
                independent_check(ctl, q, qd, dt)
            q = q + qd * dt
            closest = min(closest, face_distance_max(arm.position(q, "elbow"), post))
        if mode == "paper":
            assert closest < 0.0                 # the literal law guards the hand only
        else:
            assert closest >= 0.04               # the elbow's radius is kept


def test_internal_error_is_a_stop_not_an_exception(seated_qp, monkeypatch):
    ctl = qpsafe.SafetyController(seated_qp.cfg, mode="qp")

    def boom(*a):
        raise RuntimeError("solver crashed")

    monkeypatch.setattr(ctl.qp.rows, "build", boom)
    qd = ctl.step(ctl.cfg.start_q, np.array([0.1, 0.0, 0.0]), 0.02)
    assert np.all(qd == 0) and ctl.last.path == "stop" and "solver crashed" in ctl.last.fault


def test_tick_range_check_equals_static_in_range(seated_qp, rng):
    """QP mode's inlined once-per-tick range check is qpsafe.monitor.static_in_range."""
    from qpsafe.monitor import static_in_range

    ctl = seated_qp
    ctl.native = None            # this test reads the Python tick's internals after each step (docs/native.md)
    m = ctl.qp
    R, n = m.R, m.n
    for q in workspace_states(ctl, rng, 50):
        for dt in (0.0005, 0.02, 0.125):
            ctl.step(q, rng.uniform(-1, 1, 3), dt)
            tr = m._trows()                 # the Python-float rows the tick's monitor reads
            assert tr.static_ok == m._static_ok == static_in_range(
                m.rows.G, m.D[:R], m.rows.m, m.D[R:R + n], m.D[R + n:], ctl.cfg.qp.joint_margin,
                max(dt, C.dt_min), ctl.cfg.qp.gamma)
            assert tr.G == m.rows.G.tolist() and tr.d == m.D[:R].tolist() and tr.dt == max(dt, C.dt_min)
    # and with a distance and a dt out of range
    m.D[0] = 5.0
    assert not static_in_range(m.rows.G, m.D[:R], m.rows.m, m.D[R:R + n], m.D[R + n:], 0.0, 0.02, 0.1)
    assert not m._tick_static_ok(False, 0.02, 0.1) and not m._tick_static_ok(True, 0.2, 0.1)
    assert m.rows.count > 0


def test_random_setups_rows_hold_and_nothing_breaches(arm, rng):
    """Random boxes, control points, radii, γ, margins, rates and pushes: every tick re-checked."""
    from qpsafe.config import ControlPointConfig
    from qpsafe.laws.qp import QPParams

    base = law_config("seated.toml")
    frames = ["endpoint", "wrist", "elbow", "frame4", "frame7"]
    checked = 0
    for trial in range(12):
        q0 = rng.uniform(arm.q_min + 0.1, arm.q_max - 0.1)
        p0 = arm.endpoint(q0)
        ws = Box("workspace", p0 - rng.uniform(0.1, 0.5, 3), p0 + rng.uniform(0.1, 0.5, 3))
        boxes = []
        for j in range(int(rng.integers(0, 4))):
            c = p0 + rng.uniform(-0.4, 0.4, 3)
            h = rng.uniform(0.02, 0.2, 3)
            boxes.append(Box(f"k{j}", c - h, c + h))
        points = tuple(ControlPointConfig(f, float(rng.uniform(0, 0.05)), bool(f == "endpoint" or rng.random() < 0.3))
                       for f in rng.choice(frames, size=int(rng.integers(1, 4)), replace=False))
        qp = QPParams(gamma=float(rng.uniform(0.05, 1.0)), margin=float(rng.uniform(0.005, 0.05)),
                      joint_margin=float(np.deg2rad(rng.uniform(0, 2))), time_budget=10.0)
        cfg = dataclasses.replace(base, workspace=ws, keepouts=tuple(boxes), control_points=points, qp=qp)
        ctl = qpsafe.SafetyController(cfg, mode="qp")
        q, dt = q0.copy(), 1.0 / float(rng.choice([10.0, 50.0, 200.0, 500.0]))
        v = np.zeros(3)
        for k in range(60):
            if k % 10 == 0:
                v = rng.uniform(-1.0, 1.0, 3)
            qd = ctl.step(q, v, dt)
            assert ctl.last.path in PATHS
            independent_check(ctl, q, qd, dt)
            q = q + qd * dt
            checked += 1
    assert checked == 12 * 60


def test_reach_weights_bound_every_jacobian_column(arm, rng):
    """The path check's speed bound: |∂p_c/∂q_i| ≤ w_i for every control point, at random poses."""
    from qpsafe.qpmode import reach_weights

    names = ["endpoint", "wrist", "elbow", "frame2"]
    w = reach_weights(arm, [arm.frame_id(n) for n in names])
    worst = 0.0
    for _ in range(500):
        q = rng.uniform(arm.q_min, arm.q_max)
        for n in names:
            col = np.linalg.norm(arm.jacobian(q, n), axis=0)
            assert np.all(col <= w + 1e-12)
            worst = max(worst, float(np.max(col / np.maximum(w, 1e-12))))
    assert worst > 0.8          # and not absurdly loose


PRISMATIC_URDF = """<?xml version="1.0"?>
<robot name="slide">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="tip"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="l1"/><origin xyz="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" effort="1" velocity="2"/>
  </joint>
  <joint name="j2" type="prismatic">
    <parent link="l1"/><child link="l2"/><origin xyz="0.1 0 0"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="0.4" effort="1" velocity="0.5"/>
  </joint>
  <joint name="j3" type="revolute">
    <parent link="l2"/><child link="tip"/><origin xyz="0.2 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="1" velocity="2"/>
  </joint>
</robot>
"""


def test_reach_weights_count_a_later_prismatic_joints_travel(tmp_path, rng):
    """A revolute joint's lever grows with a later prismatic joint's extension: without its travel
    the path bound D would be too small (w_1 would be 0.3 m, the true lever reaches 0.7 m)."""
    from qpsafe.qpmode import reach_weights

    (tmp_path / "slide.urdf").write_text(PRISMATIC_URDF)
    (tmp_path / "slide.toml").write_text('urdf = "slide.urdf"\nendpoint = "tip"\n')
    arm_s = qpsafe.load_arm(tmp_path / "slide.toml")
    w = reach_weights(arm_s, [arm_s.frame_id("endpoint")])
    np.testing.assert_allclose(w, [0.1 + 0.4 + 0.2, 1.0, 0.0], atol=1e-12)   # j3: frame at its origin
    worst = 0.0
    for _ in range(300):
        q = rng.uniform(arm_s.q_min, arm_s.q_max)
        col = np.linalg.norm(arm_s.jacobian(q), axis=0)
        assert np.all(col <= w + 1e-12), (q, col, w)
        worst = max(worst, col[0] / w[0])
    assert worst > 0.9


def test_the_ticks_row_decision_is_first_failing_row(rng):
    """What decides every safe-path tick — QPMode._accepts on the tick's own inline right-hand
    side (h = D − M, h·γ, hm = h − eps) through RowCheck — agrees with the proven reference
    first_failing_row(TickRows of the tick, q̇) on the tick's real rows: random states of both
    set-ups, random commands, and commands scaled to lie on a row's boundary."""
    from qpsafe.monitor import first_failing_row

    agree = rejected = 0
    for setup in ("seated", "lying"):
        ctl = qpsafe.SafetyController(unhurried(law_config(setup)), mode="qp")
        ctl.native = None              # the Python tick, whose arrays (m) this reads
        m = ctl.qp
        for _ in range(150):
            q = rng.uniform(ctl.arm.q_min, ctl.arm.q_max)
            dt = float(rng.choice([0.02, 0.1, 2.0 ** -10, rng.uniform(0.002, 0.125)]))
            ctl.step(q, rng.uniform(-0.5, 0.5, 3), dt)          # fills the tick's rows, h, hm
            if ctl.last.path == "stop":
                continue
            hm = m._hm.copy()
            for k in range(8):
                x = rng.normal(size=m.n) * rng.choice([1e-3, 0.1, 1.0, 3.0])
                if k >= 4:              # on the boundary of the tightest face row (a rounding race)
                    a = m.check.lhs(m.rows.G, x, m._dtr)[:m.R]
                    r = int(np.argmax(a / np.maximum(m._h[:m.R], 1e-300)))
                    if a[r] > 0:
                        x = x * (m._h[r] - 2 ** -40) / a[r]
                fast = m._accepts(x, m._dtr, hm)
                ref = first_failing_row(m._trows(), x.tolist()) is None
                assert fast == ref, (setup, q.tolist(), x.tolist(), dt)
                agree += 1
                rejected += not ref
    assert agree > 1000 and 0 < rejected < agree


def test_link_points_as_control_points_are_kept_clear(write_config, rng):
    """The arm file's link points (forearm_mid, upper_arm_mid) as [[control_point]]s: QP mode builds
    their rows and keeps them, like the wrist and elbow, out of every keep-out on a random walk."""
    text = (CONFIGS / "seated.toml").read_text() + (
        '\n[[control_point]]\nframe = "forearm_mid"\nradius = 0.04\nworkspace = false\n'
        '\n[[control_point]]\nframe = "upper_arm_mid"\nradius = 0.05\nworkspace = false\n')
    cfg = unhurried(qpsafe.load_config(write_config(text)))      # (the default arm: the MPL file)
    ctl = qpsafe.SafetyController(cfg, mode="qp")
    names = [p.name for p in ctl.qp.points]
    assert "forearm_mid" in names and "upper_arm_mid" in names
    assert any("forearm_mid@" in label for label in ctl.qp.rows.labels)
    q, dt = cfg.start_q.copy(), 0.02
    paths: dict[str, int] = {}
    for k in range(300):
        if k % 25 == 0:
            v = rng.uniform(-0.6, 0.6, 3)
        qd = ctl.step(q, v, dt)
        independent_check(ctl, q, qd, dt)          # every control point's rows and clearances
        q = q + qd * dt
        paths[ctl.last.path] = paths.get(ctl.last.path, 0) + 1
    assert paths.get("stop", 0) == 0 and paths.get("qp", 0) > 150, paths
