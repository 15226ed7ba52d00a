"""SafetyController: closed-loop behaviour of paper mode, joint limits, and bad input."""

import logging
import warnings

import numpy as np
import pytest

import qpsafe
from qpsafe.limits import scale_to_velocity_limits, stop_at_position_limits
from qpsafe.loop import Commands, run_closed_loop

HOME = np.deg2rad([40, 0, 20, 100, 0, 0, 0])  # endpoint ≈ (0.373, 0.031, -0.150)


def config_with_face(write_config, xmax, extra=""):
    return qpsafe.load_config(write_config(f"""
        [controller]
        damping = 0.005
        {extra}
        [fixtures]
        slowdown_distance = 0.10
        pushback_distance = 0.025
        pushback_speed = 1.0
        [workspace]
        min = [-0.5, -0.8, -0.8]
        max = [{xmax}, 0.8, 0.8]
        """))


def run(cfg, v, seconds, q0=HOME, dt=0.02):
    ctl = qpsafe.SafetyController(cfg)
    cmds = Commands(np.array([0.0, seconds]), np.array([v, v], float), "velocity", "test")
    return ctl, run_closed_loop(ctl, q0, cmds, dt)


def test_approach_slows_with_distance_and_never_crosses(write_config, arm):
    xmax = 0.55
    cfg = config_with_face(write_config, xmax)
    _, tr = run(cfg, [0.1, 0, 0], 6.0)
    d = xmax - tr.p[:, 0]
    far = d >= 0.10
    assert far[0] and not far[-1]
    # Beyond d*: the law changes nothing.
    np.testing.assert_array_equal(tr.v_law[far], tr.v_des[far])
    # Inside d*: the commanded approach speed is α √(d/d*) on every tick (eq. 10, no push-back yet).
    slow = (d < 0.10) & (d >= 0.025)
    np.testing.assert_allclose(tr.v_law[slow, 0], 0.1 * np.sqrt(d[slow] / 0.10), rtol=1e-12)
    # The actual approach speed falls as the distance falls, and the face is never crossed.
    speed = np.diff(tr.p[:, 0]) / tr.dt
    inside = d[:-1] < 0.10
    assert np.all(np.diff(speed[inside]) < 1e-4)
    assert d.min() > 0
    assert speed[inside][-1] < 0.3 * speed[~inside].mean()


def test_pushback_inside_critical_distance(write_config, arm):
    x0 = arm.endpoint(HOME)[0]
    cfg = config_with_face(write_config, x0 + 0.01)  # start 1 cm from the face: inside d_c*
    ctl, tr = run(cfg, [0, 0, 0], 0.5)
    assert tr.v_law[0, 0] == pytest.approx(-((0.025 - 0.01) / 0.025) ** 2, rel=1e-9)
    assert tr.pushing[0] == 1                # the face's push-back acts on the first tick
    assert tr.p[-1, 0] < tr.p[0, 0] - 0.005  # pushed away


def test_joint_velocity_limit_scales_without_turning(write_config, arm):
    cfg = config_with_face(write_config, 0.9)
    ctl = qpsafe.SafetyController(cfg)
    qd = ctl.step(HOME, np.array([3.0, 0.0, 0.0]), 0.02)  # far too fast for 120°/s
    assert np.max(np.abs(qd)) == pytest.approx(np.deg2rad(120))
    assert ctl.last.velocity_scale < 1
    unscaled = qd / ctl.last.velocity_scale
    v = arm.jacobian(HOME) @ unscaled
    np.testing.assert_allclose(v / np.linalg.norm(v), [1, 0, 0], atol=1e-3)


def test_velocity_scaling_keeps_direction():
    qd, s = scale_to_velocity_limits(np.array([4.0, -1.0, 0.5]), np.array([2.0, 2.0, 2.0]))
    np.testing.assert_allclose(qd, [2.0, -0.5, 0.25])
    assert s == 0.5


def test_joints_stop_at_position_limits():
    q = np.array([0.99, -0.5, 1.2])
    qmin, qmax = -np.ones(3), np.ones(3)
    out, clamped = stop_at_position_limits(np.array([1.0, -1.0, 1.0]), q, qmin, qmax, 0.02)
    assert out[0] == pytest.approx(0.5) and out[1] == -1.0 and out[2] == 0.0
    assert clamped.tolist() == [True, False, True]
    # A joint outside its range may move back at the commanded speed, not be thrown back.
    out, _ = stop_at_position_limits(np.array([0.0, 0.0, -0.3]), q, qmin, qmax, 0.02)
    assert out[2] == -0.3


def test_closed_loop_respects_joint_limits(write_config, arm):
    cfg = config_with_face(write_config, 0.9)
    _, tr = run(cfg, [0, -0.3, 0.0], 4.0)  # drive hard toward the hanging pose
    assert np.all(tr.q >= arm.q_min - 1e-12) and np.all(tr.q <= arm.q_max + 1e-12)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_gives_zero_command(base_config, bad, caplog):
    ctl = qpsafe.SafetyController(qpsafe.load_config(base_config))
    with caplog.at_level(logging.WARNING, logger="qpsafe"):
        qd = ctl.step(HOME, np.array([0.1, bad, 0.0]), 0.02)
    np.testing.assert_array_equal(qd, np.zeros(7))
    assert ctl.last.fault == "non-finite q or v_des"
    assert "zero command" in caplog.text
    q = HOME.copy()
    q[3] = bad
    np.testing.assert_array_equal(ctl.step(q, np.zeros(3), 0.02), np.zeros(7))


@pytest.mark.parametrize("mode", ["paper", "qp"])
@pytest.mark.parametrize("speed", [5.01, 1e3, 1e12, 1e300])
def test_implausible_desired_speed_gives_zero_command(base_config, mode, speed, caplog):
    """|v_des| above controller.max_input_speed (5 m/s) is a decoder fault in both modes: the zero
    command at once (no QP is built from it), a fault, a log line, no numpy warning."""
    ctl = qpsafe.SafetyController(qpsafe.load_config(base_config), mode=mode)
    v = np.array([0.6, 0.8, 0.0]) * speed
    with caplog.at_level(logging.WARNING, logger="qpsafe"), warnings.catch_warnings():
        warnings.simplefilter("error")
        qd = ctl.step(HOME, v, 0.02)
    np.testing.assert_array_equal(qd, np.zeros(7))
    assert ctl.last.path == "stop" and "max_input_speed" in ctl.last.fault
    assert "zero command" in caplog.text
    ok = ctl.step(HOME, np.array([0.6, 0.8, 0.0]) * 4.99, 0.02)     # below the bound: a command
    assert ctl.last.fault is None and np.abs(ok).max() > 0


def test_q_outside_limits_never_moves_further_out(base_config, arm, caplog):
    ctl = qpsafe.SafetyController(qpsafe.load_config(base_config))
    q = HOME.copy()
    q[3] = arm.q_max[3] + 0.1  # elbow past 150°
    with caplog.at_level(logging.WARNING, logger="qpsafe"):
        for v in ([0.3, 0, 0], [-0.3, 0, 0], [0, 0.3, 0], [0, -0.3, 0]):
            qd = ctl.step(q, np.array(v), 0.02)
            assert qd[3] <= 0.0 and np.all(np.isfinite(qd))
    assert ctl.last.fault == "q outside the joint limits"
    assert "outside the joint limits" in caplog.text


@pytest.mark.parametrize("dt", [0.0, -0.01, np.nan, np.inf, True, "0.02"])
def test_bad_dt_is_an_error(base_config, dt):
    ctl = qpsafe.SafetyController(qpsafe.load_config(base_config))
    with pytest.raises(ValueError, match="dt"):
        ctl.step(HOME, np.zeros(3), dt)


def test_wrong_shapes_are_errors(base_config):
    ctl = qpsafe.SafetyController(qpsafe.load_config(base_config))
    with pytest.raises(ValueError, match="q must have shape"):
        ctl.step(HOME[:6], np.zeros(3), 0.02)
    with pytest.raises(ValueError, match="v_des must have shape"):
        ctl.step(HOME, np.zeros(2), 0.02)


def test_mode_validation(base_config):
    ctl = qpsafe.SafetyController(qpsafe.load_config(base_config), mode="paper")
    assert ctl.mode == "paper"
    with pytest.raises(ValueError, match="unknown mode"):
        ctl.mode = "magic"


def test_record_fields(base_config, arm):
    ctl = qpsafe.SafetyController(qpsafe.load_config(base_config))
    qd = ctl.step(HOME, np.array([0.05, 0, 0]), 0.02)
    rec = ctl.last
    np.testing.assert_allclose(rec.p, arm.endpoint(HOME))
    assert rec.distance.shape == (12,) and rec.fault is None
    np.testing.assert_array_equal(rec.qdot, qd)


def test_numpy_integer_dt_is_accepted(base_config):
    ctl = qpsafe.SafetyController(qpsafe.load_config(base_config))
    assert np.all(np.isfinite(ctl.step(HOME, np.zeros(3), np.int64(1))))


@pytest.mark.parametrize("engine", ["python", pytest.param("native", marks=pytest.mark.native)])
def test_internal_error_in_paper_mode_gives_zero_command(base_config, monkeypatch, caplog, engine):
    ctl = qpsafe.SafetyController(qpsafe.load_config(base_config))

    def broken(*args):
        raise RuntimeError("kinematics failed")

    if engine == "python":
        ctl._native_paper = False                  # the Python tick (the reference) as it runs without the extension
        monkeypatch.setattr(ctl.arm, "kinematics", broken)
    elif ctl.native is None:
        pytest.skip("the compiled tick is not in use (QPSAFE_NATIVE=0: the Python-only pass)")
    else:
        monkeypatch.setattr(ctl.native, "paper", broken)
    with caplog.at_level(logging.WARNING, logger="qpsafe"):
        qd = ctl.step(HOME, np.array([0.1, 0, 0]), 0.02)
    np.testing.assert_array_equal(qd, np.zeros(7))
    assert "internal error" in ctl.last.fault


def test_tiny_dt_gives_a_finite_command_without_warnings(base_config):
    import warnings

    ctl = qpsafe.SafetyController(qpsafe.load_config(base_config))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert np.all(np.isfinite(ctl.step(HOME, np.array([0.1, 0, 0]), 1e-300)))


# -- the tick record (issue 9, item 6) ---------------------------------------------------------------
@pytest.mark.parametrize("mode", ["paper", "qp"])
def test_record_owns_read_only_copies(base_config, mode):
    """Changing the caller's q or v_des after the tick, or running another tick, changes nothing in
    the record; every array of the record is read-only."""
    ctl = qpsafe.SafetyController(qpsafe.load_config(base_config), mode=mode)
    q, v = HOME.copy(), np.array([0.1, 0.0, 0.0])
    qd = ctl.step(q, v, 0.02)
    rec = ctl.last
    v[:] = 9.0
    q[:] = 0.0
    qd[:] = 7.0
    np.testing.assert_array_equal(rec.v_des, [0.1, 0.0, 0.0])
    assert np.all(rec.qdot != 7.0)
    ctl.step(HOME, np.array([0.0, 0.2, 0.0]), 0.02)
    np.testing.assert_array_equal(rec.v_des, [0.1, 0.0, 0.0])
    for name in ("p", "v_des", "v_cmd", "v_law", "qdot", "distance", "slowing", "pushing", "position_clamped"):
        arr = getattr(rec, name)
        assert not arr.flags.writeable, name
        with pytest.raises(ValueError):
            arr[...] = 0
    ro = np.array([0.05, 0.0, 0.0])
    ro.setflags(write=False)                      # a caller's read-only array is copied too
    ctl.step(HOME, ro, 0.02)
    ro.setflags(write=True)
    ro[:] = 3.0
    np.testing.assert_array_equal(ctl.last.v_des, [0.05, 0.0, 0.0])
    stop = ctl.step(HOME, v, 0.02)               # 9 m/s: a stop's record too
    assert ctl.last.path == "stop" and not ctl.last.v_des.flags.writeable and not np.any(stop)
    v[:] = 1.0
    assert ctl.last.v_des[0] == 9.0


def test_record_is_built_by_keyword():
    with pytest.raises(TypeError):
        qpsafe.TickRecord("paper", "paper", *[np.zeros(3)] * 9)


@pytest.mark.parametrize("mode", ["paper", "qp"])
def test_v_cmd_is_the_endpoint_velocity_of_the_command_in_both_modes(base_config, arm, mode):
    """v_cmd = J(q)·q̇ of the returned command in both modes; eq. 12's output is v_law (paper mode
    only, NaN in QP mode); a stop's v_cmd is 0 and its v_law NaN."""
    from qpsafe.laws.paper import paper_velocity

    ctl = qpsafe.SafetyController(qpsafe.load_config(base_config), mode=mode)
    q = HOME.copy()
    for v in ([0.3, 0.0, 0.0], [0.0, 0.2, -0.1], [3.0, 0.0, 0.0]):   # the last is scaled by the joint limits
        qd = ctl.step(q, np.array(v), 0.02)
        rec = ctl.last
        np.testing.assert_allclose(rec.v_cmd, arm.jacobian(q) @ qd, atol=1e-12)
        if mode == "paper":
            law = paper_velocity(arm.endpoint(q), np.array(v), ctl.planes, ctl.paper).v_cmd
            np.testing.assert_array_equal(rec.v_law, law)
        else:
            assert np.isnan(rec.v_law).all()
    ctl.step(q, np.array([np.nan, 0, 0]), 0.02)
    assert ctl.last.path == "stop" and ctl.last.bad_input
    np.testing.assert_array_equal(ctl.last.v_cmd, np.zeros(3))
    assert np.isnan(ctl.last.v_law).all()


@pytest.mark.parametrize("bad", [dict(dt=0.0), dict(dt=10**400), dict(dt="0.02"), dict(q=HOME[:6]),
                                 dict(v=np.zeros(2)), dict(q=[10**400] * 7)])
def test_a_refused_call_leaves_no_record(base_config, bad):
    """A refused call (ValueError, never OverflowError) is no tick: ``last`` is None after it."""
    ctl = qpsafe.SafetyController(qpsafe.load_config(base_config))
    ctl.step(HOME, np.array([0.1, 0.0, 0.0]), 0.02)
    assert ctl.last is not None
    with pytest.raises(ValueError):
        ctl.step(bad.get("q", HOME), bad.get("v", np.zeros(3)), bad.get("dt", 0.02))
    assert ctl.last is None
    ctl.step(HOME, np.zeros(3), 0.02)
    assert ctl.last is not None and ctl.last.path == "paper"


def test_every_record_names_the_mode_of_its_tick():
    """A record's ``mode`` is the mode its tick ran in: the paper tick (compiled or Python), the QP
    tick; and the record builders the fuzz rollout calls take the tick's mode when given it."""
    from .conftest import law_config

    ctl = qpsafe.SafetyController(law_config("seated.toml"), mode="paper")
    q = np.array(ctl.cfg.start_q)
    ctl.step(q, np.array([0.05, 0.0, 0.0]), 0.02)
    assert ctl.last.mode == "paper" and ctl.last.path == "paper"
    if ctl.native is not None:
        st = ctl.native.paper(q, np.array([0.05, 0.0, 0.0]), 0.02)
        assert ctl.paper_record(st, None).mode == "paper"
        assert ctl.paper_record(st, None, "qp").mode == "qp"
    ctl.mode = "qp"
    ctl.step(q, np.array([0.05, 0.0, 0.0]), 0.02)
    assert ctl.last.mode == "qp"
