"""`qpsafe bench` runs end to end with every peer it can (a smoke test of the command; its figures
are never asserted), and each peer solves the problem it is said to solve."""

import importlib.util
import os
import sys

import mujoco
import numpy as np
import pytest

from qpsafe.bench import (captured_problems, mink_scene, mink_tick, native_tick, print_bench, python_qp, run_bench,
                          solver_study, trajectory, workspace_slabs)
from qpsafe.cli import main
from qpsafe.controller import SafetyController

from .conftest import CONFIGS



def native_built() -> bool:
    """Whether the controller runs the compiled QP tick here (built, and not QPSAFE_NATIVE=0)."""
    if importlib.util.find_spec("qpsafe.native") is None or os.environ.get("QPSAFE_NATIVE", "") == "0":
        return False
    from qpsafe import native

    return native.available()


def test_bench_command_prints_every_table_and_every_peer(capsys):
    assert main(["bench", "--config", str(CONFIGS / "seated.toml"), "--ticks", "30"]) == 0
    out = capsys.readouterr().out
    for text in ("per-tick latency", "paper mode", "qp mode, Python tick, ProxSuite", "where the QP tick's time goes",
                 "QP mode paths on this trajectory", "pink daqp (PositionBarrier box + limits)",
                 "mink daqp (12 capsule–box pairs + limits)",
                 "mink daqp (18 capsule–box pairs, workspace as 6 slabs + limits)",
                 "pink daqp ÷ this", "mink daqp ÷ this", "each law alone (30 ticks × 2 rounds"):
        assert text in out, text
    if native_built():
        assert "qp mode, native tick" in out and "ticks handed to the Python tick" in out
    else:
        assert "native tick: not " in out and "qp mode, native tick" not in out
    assert "not installed" not in out      # the bench extra is installed by make test and make bench


def test_the_python_rows_run_the_python_tick_and_the_native_row_the_native_one(seated):
    ctl = python_qp(seated)
    assert ctl.native is None
    tick, why = native_tick(seated, 0.02)
    if native_built():
        assert tick is not None and tick.controller.native is not None
        q, v = seated.start_q, np.array([0.1, 0.0, 0.0])
        np.testing.assert_allclose(tick(q, v), ctl.step(q, v, 0.02), atol=1e-12)   # the same answer
    else:
        assert tick is None and why.startswith("native tick: not")


def test_a_peer_that_is_not_installed_is_reported(seated, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "mink", None)    # import mink → ImportError
    monkeypatch.setitem(sys.modules, "pink", None)
    res = run_bench(seated, ticks=5)
    assert not any(k.startswith(("mink", "pink")) for k in res)
    missing = res["__missing__"]
    assert any(m.startswith("mink: not installed") for m in missing)
    assert any(m.startswith("pink: not installed") for m in missing)
    print_bench(res)
    out = capsys.readouterr().out
    assert "mink: not installed" in out and "pink: not installed" in out


def test_mink_scene_is_the_set_up(seated):
    ctl = SafetyController(seated, mode="qp")
    scene = mink_scene(seated, ctl.arm)
    m = scene.model
    assert m.nq == ctl.arm.nq                       # no lash hinges: the arm as the controller sees it
    caps = {c.name: c for c in ctl.arm.capsules}
    assert sorted(scene.pairs) == sorted((c, "keepout_" + b.name) for c in caps for b in seated.keepouts)
    for name, c in caps.items():
        g = m.geom(name)
        assert g.size[0] == seated.body.radius_of(c) and g.contype[0] == 1 and g.conaffinity[0] == 1
    for b in seated.keepouts:
        g = m.geom("keepout_" + b.name)
        np.testing.assert_allclose(g.pos, (b.lo + b.hi) / 2)
        np.testing.assert_allclose(g.size, (b.hi - b.lo) / 2)
    # MuJoCo's kinematics of that model are the controller's (Pinocchio) at random poses
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(ctl.arm.q_min, ctl.arm.q_max)
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(d.site("endpoint").xpos, ctl.arm.endpoint(q), atol=1e-9)
    ws = mink_scene(seated, ctl.arm, workspace=True)
    hand = [c for c in caps.values() if c.workspace]
    assert len(ws.pairs) == len(scene.pairs) + 6 * len(hand)


def test_workspace_slabs_cover_the_outside_and_spare_the_inside(seated):
    slabs = workspace_slabs(seated)
    lo, hi = seated.workspace.lo, seated.workspace.hi
    rng = np.random.default_rng(1)
    inside = rng.uniform(lo, hi, (200, 3))
    assert not any(s.contains(p) for s in slabs for p in inside[1:-1] if np.all((p > lo) & (p < hi)))
    for axis in range(3):
        for end, step in ((lo, -0.01), (hi, 0.01)):
            p = (lo + hi) / 2
            p[axis] = end[axis] + step
            assert any(s.contains(p) for s in slabs), (axis, step)
    corner = hi + 0.05                                      # past an edge and a corner as well
    assert any(s.contains(corner) for s in slabs)


def test_mink_tracks_the_same_task_in_free_space(seated):
    ctl = SafetyController(seated, mode="qp")
    tick = mink_tick(ctl, 0.02)
    q, v = seated.start_q, np.array([0.1, -0.05, 0.02])     # open space, well inside every limit
    qdot = tick(q, v)
    J = ctl.arm.kinematics(q, [ctl.arm.named["endpoint"]])[1][0]
    np.testing.assert_allclose(J @ qdot, v, atol=2e-3)       # damped least squares: close to V, not equal
    assert tick.failures == [0]


def test_mink_keeps_a_capsule_out_of_a_keep_out(seated):
    """Driving the arm into the fixtures: mink's collision rows bound each capsule's approach per tick
    to its discrete barrier γ·(d − margin) (first order, to 1 mm), where the command alone would not."""
    ctl = SafetyController(seated, mode="qp")
    dt, gamma, margin = 0.02, seated.qp.gamma, seated.qp.margin
    tick = mink_tick(ctl, dt)
    m = mink_scene(seated, ctl.arm).model
    d = mujoco.MjData(m)
    ft = np.empty(6)

    def dist(q, a, b):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        return mujoco.mj_geomDistance(m, d, m.geom(a).id, m.geom(b).id, 10.0, ft)

    qs, vs = trajectory(seated, 400, seed=2)
    bound = 0
    for q, v in zip(qs, vs):
        qdot = tick(q, v)
        if qdot is None:
            continue
        for a, b in tick.pairs:
            d0 = dist(q, a, b)
            if d0 > 0.1:
                continue
            d1 = dist(q + qdot * dt, a, b)
            assert d1 >= d0 - gamma * (d0 - margin) - 1e-3, (a, b, d0, d1)
            bound += 1
    assert bound > 20, "the trajectory pushes capsules near the fixtures"


def test_solver_study_sees_the_ticks_that_called_the_solver(seated):
    qs, vs = trajectory(seated, 300, seed=3)
    probs = captured_problems(seated, qs, vs)
    assert probs, "the bench trajectory pushes into the fixtures: some ticks need the solver"
    H, g, C, u, lb, ub = probs[0]
    assert H.shape == (7, 7) and C.shape[1] == 7 and len(u) == len(C) and len(lb) == len(ub) == 7
    study = solver_study(seated, qs, vs)
    assert study["problems"] == len(probs)
    wall = study["ProxSuite, as QP mode calls it (wall)"]
    assert wall.shape == (len(probs),) and (wall > 0).all()
    err = study["__error__"]                       # ProxSuite vs daqp, the exact active-set answer
    assert err.size and np.isfinite(err).all() and err.max() < 1e-2
    print_bench({"x": np.ones(3), "__solvers__": study})


def test_the_three_ball_row_guards_three_points_and_no_capsule(seated):
    """The bench's three-ball set-up: endpoint in the workspace, wrist 4 cm and elbow 5 cm out of the
    keep-outs, every capsule pair exempted; fewer rows than the whole arm, and its ticks are safe."""
    from qpsafe.bench import rows_per_tick, three_ball
    cfg3 = three_ball(seated)
    assert [(c.frame, c.radius, c.workspace) for c in cfg3.control_points] == \
        [("endpoint", 0.0, True), ("wrist", 0.04, False), ("elbow", 0.05, False)]
    whole, three = python_qp(seated), python_qp(cfg3)
    def capsule_rows(ctl):
        return sum(b.count for b in ctl.qp.barriers if type(b).__name__ == "CapsuleKeepOut")
    assert capsule_rows(three) == 0 < capsule_rows(whole)
    # 6 workspace faces for the endpoint + one max-face row per ball and keep-out
    assert rows_per_tick(three) == 6 + 3 * len(seated.keepouts)
    assert rows_per_tick(three) < rows_per_tick(whole)
    res = run_bench(seated, ticks=5)
    assert res["__rows__"]["three balls"] == rows_per_tick(three)
    assert any("three balls" in k for k in res if not k.startswith("__"))


def test_time_alone_runs_each_law_over_every_state_and_reverses_the_order_each_round():
    from qpsafe.bench import time_alone

    calls: list[tuple[str, float]] = []
    fns = {name: (lambda q, v, name=name: calls.append((name, float(q[0])))) for name in ("a", "b", "c")}
    qs, vs = np.arange(4.0).reshape(4, 1), np.zeros((4, 3))
    out = time_alone(fns, qs, vs, rounds=3)
    assert sorted(out) == ["a", "b", "c"] and all(t.shape == (12,) and (t >= 0).all() for t in out.values())
    runs = [calls[i][0] for i in range(0, len(calls), 4)]
    assert runs == ["a", "b", "c", "c", "b", "a", "a", "b", "c"]        # alone: four states in a row each
    assert all(calls[i][1] == i % 4 for i in range(len(calls)))


def test_the_alone_table_has_the_six_compared_laws():
    from qpsafe.bench import alone_rows

    names = ["paper mode, Python tick (FK, J, eq. 10-12, eq. 9, limits)", "paper mode, native tick (qpsafe._native; same record)", "  of which kinematics (Pinocchio FK + J, endpoint)",
             "qp mode, Python tick, ProxSuite (FK, J, rows, solve, monitor)",
             "qp mode, native tick (qpsafe._native; same checks and record)", "qp mode, native tick, three balls",
             "pink daqp (PositionBarrier box + limits)", "pink proxqp (PositionBarrier box + limits)",
             "mink daqp (12 capsule–box pairs + limits)",
             "mink daqp (18 capsule–box pairs, workspace as 6 slabs + limits)"]
    assert alone_rows(names) == [names[0], names[1], names[3], names[4], names[6], names[8]]
