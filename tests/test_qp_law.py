"""QP law: eq. 9 when unconstrained, the barrier rows, and ProxSuite against every qpsolvers backend."""

import numpy as np
import pytest
import qpsolvers

import qpsafe
from qpsafe.fixtures import Box, compile_planes
from qpsafe.laws.qp import ControlPoint, ProxQP, QPParams, QpSolversQP, eq9_hessian
from qpsafe.laws.resolved_rate import joint_velocity

from .conftest import unhurried

BACKENDS = [s for s in ("daqp", "quadprog", "osqp", "proxqp") if s in qpsolvers.available_solvers]


@pytest.mark.parametrize("params", [QPParams(polish=True), QPParams(eps_abs=1e-12)], ids=["polish", "tight"])
def test_unconstrained_qp_is_eq9(arm, rng, params):
    n = arm.nq
    qp = ProxQP(n, 2, params)
    H, g = np.zeros((n, n)), np.zeros(n)
    C = rng.normal(size=(2, n))
    for _ in range(200):
        q = rng.uniform(arm.q_min, arm.q_max)
        J = arm.jacobian(q)
        v = rng.uniform(-0.5, 0.5, 3)
        lam = rng.choice([0.005, 0.05])
        eq9_hessian(J, lam, H, g, v)
        res = qp.solve(H, g, C, np.full(2, 1e6), np.full(n, -1e6), np.full(n, 1e6))
        assert res.ok
        np.testing.assert_allclose(res.x, joint_velocity(J, v, lam), atol=1e-6, rtol=0)


@pytest.mark.parametrize("polish", ["off", "not certifying"])
def test_a_solve_keeps_its_answer_when_the_solver_solves_again(polish, monkeypatch):
    """ProxQP.solve's answer is its own array: ProxSuite's next solve rewrites ``qp.results.x`` in
    place, and recovery solves again (the retreat, the move-away QPs) while it still holds the
    barrier QP's answer — with a view, the blend toward it and its candidate were the later answer's.
    With polish off, and with polish on when it does not certify the answer (then it returns the
    solver's own; when it certifies, its own array, and the next solve may not call ProxSuite)."""
    from qpsafe.laws import qp as qp_law

    if polish == "not certifying":
        monkeypatch.setattr(qp_law, "polish", lambda H, g, C, u, lb, ub, x, z: (x, None))
    prox = ProxQP(2, 1, QPParams(polish=polish != "off"))
    H = np.eye(2)
    C = np.array([[1.0, 1.0]])
    first = prox.solve(H, np.array([-1.0, -2.0]), C, np.array([1.0]), np.full(2, -5.0), np.full(2, 5.0))
    kept = np.array(first.x)
    second = prox.solve(H, np.array([3.0, -4.0]), C, np.array([0.5]), np.full(2, -5.0), np.full(2, 5.0))
    assert first.ok and second.ok
    np.testing.assert_array_equal(first.x, kept)
    np.testing.assert_allclose(kept, [0.0, 1.0], atol=1e-7)      # min ½|x|² − x₁ − 2x₂, x₁ + x₂ ≤ 1
    assert not np.allclose(second.x, kept)


def test_controller_in_open_space_commands_eq9(write_config, arm, rng):
    path = write_config("""
        [controller]
        mode = "qp"
        damping = 0.01
        max_joint_velocity = 200.0
        [fixtures]
        slowdown_distance = 0.10
        pushback_distance = 0.025
        pushback_speed = 1.0
        [workspace]
        min = [-2.0, -2.0, -2.0]
        max = [2.0, 2.0, 2.0]
        [qp]
        gamma = 1.0
        margin = 0.01
        time_budget_ms = 10000.0
    """)
    ctl = qpsafe.SafetyController(qpsafe.load_config(path))
    assert ctl.mode == "qp"
    checked = 0
    for _ in range(300):
        q = rng.uniform(arm.q_min + 0.3, arm.q_max - 0.3)
        v = rng.uniform(-0.05, 0.05, 3)
        ref = joint_velocity(arm.jacobian(q), v, 0.01)
        if np.max(np.abs(ref)) > 0.5:      # keep every box and joint row inactive
            continue
        qd = ctl.step(q, v, 0.02)
        assert ctl.last.path == "qp", ctl.last.why
        np.testing.assert_allclose(qd, ref, atol=1e-6, rtol=0)
        checked += 1
    assert checked > 100


def random_feasible(rng, n=7, m=12):
    J = rng.normal(size=(3, n)) * 0.3
    H, g = np.zeros((n, n)), np.zeros(n)
    eq9_hessian(J, 0.01, H, g, rng.normal(size=3))
    C = rng.normal(size=(m, n)) * 0.3
    u = rng.uniform(0.01, 0.5, m)          # x = 0 is feasible: a safe state
    lb, ub = -rng.uniform(0.1, 2.0, n), rng.uniform(0.1, 2.0, n)
    return H, g, C, u, lb, ub


@pytest.mark.parametrize("params", [QPParams(polish=True), QPParams(eps_abs=1e-12)], ids=["polish", "tight"])
@pytest.mark.parametrize("backend", BACKENDS)
def test_proxsuite_agrees_with_qpsolvers(backend, rng, params):
    """The cross-check settings: ProxSuite polished, or at eps_abs 1e-12 (the default 1e-9 answer
    is within eps_abs/λ² of the optimum, here 1e-5 rad/s: see the next test)."""
    assert BACKENDS, "no qpsolvers backend installed"
    prox = ProxQP(7, 12, params)
    other = QpSolversQP(backend, 7, 12, QPParams())
    active = declined = 0
    for _ in range(100):
        H, g, C, u, lb, ub = random_feasible(rng)
        a, b = prox.solve(H, g, C, u, lb, ub), other.solve(H, g, C, u, lb, ub)
        assert a.ok, a.status               # ours (warm start, cold retry) solves every one
        if not b.ok:
            # qpsolvers' own proxqp (a fresh object per call) declines about 1 in 100 of these
            # feasible problems; that is the backend's answer, and QP mode would fall back on it.
            declined += 1
            continue
        np.testing.assert_allclose(a.x, b.x, atol=1e-6, rtol=0)
        active += int(np.any(C @ a.x > u - 1e-7) or np.any(a.x > ub - 1e-7) or np.any(a.x < lb + 1e-7))
    assert declined <= (3 if backend == "proxqp" else 0)
    assert active > 30                      # the constraints do bind, on many problems


@pytest.mark.parametrize("params", [QPParams(polish=True), QPParams()], ids=["polish", "default"])
def test_proxsuite_answers_do_not_depend_on_the_clock(rng, monkeypatch, params):
    """The cause of an order-dependent failure of test_proxsuite_agrees_with_qpsolvers[osqp-polish]
    (it failed after test_qp_config.py and test_qp_controller.py, passed alone): about 1 in 5 of
    these feasible problems ends in a false PRIMAL_INFEASIBLE from the warm start, and ProxQP.solve
    used to retry it from scratch only while less than half of the 2 ms time budget had passed;
    on a loaded machine (or after a slow first solve) the retry was skipped and the problem reported
    infeasible. The retry is now bounded by iteration counts alone: with a clock that jumps a whole
    second at every reading, every problem is still solved, feasible, and to the answer of a steady
    clock within the solver's accuracy (two ProxSuite objects fed the same problems can differ in
    the last bits, and a warm start then takes a different number of iterations)."""
    import itertools

    import qpsafe.laws.qp as qp_module

    problems = [random_feasible(rng) for _ in range(100)]
    steady = ProxQP(7, 12, params)
    expect = []
    for pb in problems:
        e = steady.solve(*pb)
        expect.append((e.ok, e.status, np.array(e.x), e.iterations))   # (x may be the solver's own buffer)
    ticks = itertools.count()
    monkeypatch.setattr(qp_module.time, "perf_counter", lambda: float(next(ticks)))   # +1 s a reading
    jumpy = ProxQP(7, 12, params)
    for pb, (ok, status, x, iterations) in zip(problems, expect):
        a = jumpy.solve(*pb)
        assert a.ok and ok, (a.status, status)
        np.testing.assert_allclose(a.x, x, rtol=0, atol=1e-4)     # eps_abs / λ² = 1e-5 each
        H, g, C, u, lb, ub = pb
        assert np.all(C @ a.x <= u + 1e-8) and np.all(a.x <= ub + 1e-8) and np.all(a.x >= lb - 1e-8)


def test_default_proxsuite_answer_is_near_optimal_and_feasible(rng):
    prox = ProxQP(7, 12, QPParams())
    worst = 0.0
    for _ in range(100):
        H, g, C, u, lb, ub = random_feasible(rng)
        a = prox.solve(H, g, C, u, lb, ub)
        b = qpsolvers.solve_qp(H, g, C, u, lb=lb, ub=ub, solver="quadprog")
        assert a.ok
        worst = max(worst, float(np.abs(a.x - b).max()))
        assert np.all(C @ a.x <= u + 1e-8) and np.all(a.x <= ub + 1e-8) and np.all(a.x >= lb - 1e-8)
    assert worst < 1e-3      # eps_abs / λ_min(H) = 1e-9 / 1e-4 = 1e-5, with room


def test_unknown_backend():
    with pytest.raises(ValueError, match="no solver"):
        QpSolversQP("nonesuch", 7, 1, QPParams())


def test_solver_option_routes_through_qpsolvers(seated, rng):
    import dataclasses

    # (a generous time budget: on a loaded machine a late solve would only change the path's name)
    cfg = dataclasses.replace(seated, qp=dataclasses.replace(seated.qp, solver=BACKENDS[0], time_budget=10.0))
    # ProxSuite polished (exact on its active set): its default answer is only near the optimum
    # (docs/qp.md), and from the start pose the hand capsule's workspace rows are often active
    a = qpsafe.SafetyController(dataclasses.replace(seated, qp=dataclasses.replace(seated.qp, time_budget=10.0,
                                                                                   polish=True)), mode="qp")
    b = qpsafe.SafetyController(cfg, mode="qp")
    assert b.qp.solver.name == BACKENDS[0]
    q = seated.start_q
    for _ in range(50):
        v = rng.uniform(-0.5, 0.5, 3)
        np.testing.assert_allclose(a.step(q, v, 0.02), b.step(q, v, 0.02), atol=1e-6)
        assert a.last.path == b.last.path


def test_rows_are_vhat_J_and_keepout_face_is_the_farthest(arm, rng):
    ws = Box("ws", np.array([0.0, -0.4, -0.5]), np.array([0.6, 0.3, 0.25]))
    ko = [Box("a", np.array([0.1, -0.1, -0.3]), np.array([0.3, 0.1, -0.1])),
          Box("b", np.array([-0.3, -1.0, -0.1]), np.array([-0.1, -0.1, 0.1]))]
    planes = compile_planes(ws, ko)
    from qpsafe.barriers import BarrierRows, KeepOutBox, Point, WorkspaceBox, evaluate

    pts = [ControlPoint("endpoint", arm.named["endpoint"], 0.0, True),
           ControlPoint("elbow", arm.named["elbow"], 0.05, False)]
    points = [Point(c.name, c.frame_id, c.radius) for c in pts]
    rows = BarrierRows([WorkspaceBox(points[:1], ws.lo, ws.hi, 0.02),
                        KeepOutBox(points, [(b.name, b.lo, b.hi) for b in ko], 0.02)], arm.nq)
    assert rows.count == 6 + 2 * 2
    for _ in range(100):
        q = rng.uniform(arm.q_min, arm.q_max)
        P, Jc = arm.kinematics(q, [c.frame_id for c in pts])
        rows.build(evaluate(arm, rows.frame_ids, q))
        # workspace rows of the endpoint = the workspace planar elements: g = v̂ᵀJ, d = b − v̂·p
        np.testing.assert_allclose(rows.G[:6], planes.vhat[:6] @ Jc[0], atol=1e-15)
        np.testing.assert_allclose(rows.d[:6], planes.distance(P[0])[:6], atol=1e-15)
        for i in range(2):
            for j, box in enumerate(ko):
                r = 6 + 2 * i + j
                faces = slice(6 + 6 * j, 12 + 6 * j)
                dist = planes.distance(P[i])[faces]
                e = int(np.argmax(dist))
                assert rows.d[r] == pytest.approx(dist[e], abs=1e-15)
                np.testing.assert_allclose(rows.G[r], planes.vhat[faces][e] @ Jc[i], atol=1e-15)
                # the chosen face's distance is > 0 exactly when the point is outside the box
                assert (rows.d[r] > 0) == (box.signed_distance(P[i]) > 0)
        np.testing.assert_allclose(rows.m, [0.02] * 6 + [0.02, 0.02, 0.07, 0.07])


def test_unconstrained_shortcut_is_the_qp_optimum(seated, rng):
    """When eq. 9 meets every row and bound QP mode skips the solver: ProxSuite agrees with it."""
    from qpsafe.qpmode import UNCONSTRAINED

    ctl = qpsafe.SafetyController(unhurried(seated), mode="qp")
    ctl.native = None            # this test reads the Python tick's H, g and bounds after each step
    m = ctl.qp
    exact = ProxQP(m.n, m.R, QPParams(polish=True))
    took = solved = 0
    q = seated.start_q.copy()
    for k in range(300):
        v = rng.uniform(-0.6, 0.6, 3)
        qd = ctl.step(q, v, 0.02)
        if ctl.last.solver_status == UNCONSTRAINED:
            took += 1
            ref = exact.solve(m.H, m.g, m.rows.G, m.u, m.lb, m.ub)
            assert ref.ok
            np.testing.assert_allclose(qd, ref.x, atol=1e-6, rtol=0)
        elif ctl.last.path == "qp":
            solved += 1
        q = q + qd * 0.02
    assert took > 30 and solved > 30


def test_solver_iterations_are_bounded_on_a_wild_problem(arm):
    """ProxSuite's max_iter counts outer iterations only; max_iter_in (1500 by default) once let a
    huge g run 600 400 iterations (1.4 s) in one tick. Now: at most max_iterations · (INNER + 1),
    no cold retry after running out, and the answer is not called solved. (Polish off: with it on,
    the last solve's active set is tried first and may certify the optimum without ProxSuite.)"""
    from qpsafe.laws.qp import INNER_ITERATIONS

    p = QPParams(polish=False)
    n = arm.nq
    qp = ProxQP(n, 3, p)
    q = (arm.q_min + arm.q_max) / 2
    J = arm.jacobian(q)
    H, g = np.zeros((n, n)), np.zeros(n)
    C = np.vstack([J[0], -J[0], J[1]])
    u = np.array([1e-3, 1e-3, 1e-3])
    lb, ub = np.full(n, -2.0), np.full(n, 2.0)
    worst = 0
    for scale in (1.0, 1e12, 1e300, 1.0):
        eq9_hessian(J, 0.005, H, g, np.array([scale, 0.0, 0.0]))
        res = qp.solve(H, g, C, u, lb, ub)
        worst = max(worst, res.iterations)
        if scale > 1e6:
            assert not res.ok and res.status in ("PROXQP_MAX_ITER_REACHED", "PROXQP_PRIMAL_INFEASIBLE",
                                                 "PROXQP_DUAL_INFEASIBLE"), res.status
    assert worst <= p.max_iterations * (INNER_ITERATIONS + 1), worst
    assert res.ok                            # and the next ordinary problem is solved again
