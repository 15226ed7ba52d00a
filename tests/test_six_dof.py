"""6-DoF intents (issue 13 §2, our extension): step(q, v6, dt) with v6 = (linear m/s, angular rad/s).

A zero angular part is the 3-D tick bit for bit in both modes; paper mode tracks the angular part
through eq. 9 on the 6-row Jacobian; QP mode puts it in the cost with [qp] orientation_weight and
keeps every row (the hand still stays out of the fixtures).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import qpsafe
from qpsafe.errors import ConfigError
from qpsafe.report import clearances

DT = 0.02


@pytest.fixture(scope="module")
def cfg():
    return qpsafe.load_config("configs/seated.toml")


def drive(ctl, q0, v_of_k, ticks):
    q, out = np.array(q0, float), []
    for k in range(ticks):
        qd = ctl.step(q, v_of_k(k), DT)
        out.append((qd.tobytes(), ctl.last.path, ctl.last.v_cmd.tobytes()))
        q = q + qd * DT
    return out, q


@pytest.mark.parametrize("mode", ["paper", "qp"])
def test_zero_angular_part_is_the_3d_tick_bit_for_bit(cfg, mode):
    """Toward the head keep-out and along it (the law slows and pushes): 3-vectors vs 6-vectors with zeros."""
    v = lambda k: np.array([-0.15, 0.05, -0.2]) if k < 60 else np.array([0.0, 0.1, -0.1])  # noqa: E731
    a, qa = drive(qpsafe.SafetyController(cfg, mode=mode), cfg.start_q, v, 120)
    b, qb = drive(qpsafe.SafetyController(cfg, mode=mode), cfg.start_q,
                  lambda k: np.concatenate([v(k), np.zeros(3)]), 120)
    assert a == b and qa.tobytes() == qb.tobytes()


def test_paper_mode_tracks_the_angular_part_through_eq9_on_six_rows(cfg):
    ctl = qpsafe.SafetyController(cfg, mode="paper")
    arm = ctl.arm
    q = cfg.start_q
    v6 = np.array([0.02, 0.0, 0.0, 0.0, 0.0, 0.3])
    qd = ctl.step(q, v6, DT)
    assert ctl.last.path == "paper"
    assert np.allclose(arm.angular_jacobian(q) @ qd, v6[3:], atol=0.01)   # λ = 5 mm: close, not exact
    assert np.allclose(arm.jacobian(q) @ qd, v6[:3], atol=0.005)
    qd3 = ctl.step(q, v6[:3], DT)
    assert np.linalg.norm(arm.angular_jacobian(q) @ qd3 - v6[3:]) > 0.1     # the 3-D tick ignores ω


def test_qp_mode_weighs_the_angular_part_and_keeps_the_rows(cfg):
    arm = qpsafe.mpl_arm()
    q = cfg.start_q
    v6 = np.array([0.02, 0.0, 0.0, 0.0, 0.0, 0.3])
    err = {}
    for w in (0.0, 0.1, 1.0):
        c = dataclasses.replace(cfg, qp=dataclasses.replace(cfg.qp, orientation_weight=w))
        ctl = qpsafe.SafetyController(c, mode="qp")
        qd = ctl.step(q, v6, DT)
        assert ctl.last.path == "qp"
        err[w] = float(np.linalg.norm(arm.angular_jacobian(q) @ qd - v6[3:]))
        if w == 0.0:            # weight 0: the angular part has no effect, the 3-D answer bit for bit
            ref = qpsafe.SafetyController(c, mode="qp")
            assert qd.tobytes() == ref.step(q, v6[:3], DT).tobytes()
    assert err[1.0] < err[0.1] < err[0.0]


def test_qp_mode_with_rotation_keeps_the_hand_out(cfg):
    """Drive into the head box while asking for a fast wrist rotation: every fixture stays clear."""
    ctl = qpsafe.SafetyController(cfg, mode="qp")
    q = np.array(cfg.start_q, float)
    ends = []
    for k in range(250):
        v6 = np.array([-0.2, 0.0, -0.25, 0.0, 0.0, 1.0 if (k // 25) % 2 else -1.0])
        q = q + ctl.step(q, v6, DT) * DT
        ends.append(ctl.arm.endpoint(q))
        assert ctl.last.path != "stop", ctl.last.why
    worst = {n: float(c.min()) for n, c in clearances(cfg, np.array(ends)).items()}
    assert min(worst.values()) > 0, worst


@pytest.mark.parametrize("mode", ["paper", "qp"])
def test_bad_six_vectors(cfg, mode):
    ctl = qpsafe.SafetyController(cfg, mode=mode)
    with pytest.raises(ValueError):
        ctl.step(cfg.start_q, np.zeros(5), DT)
    assert ctl.last is None
    for bad in (np.nan, np.inf):
        qd = ctl.step(cfg.start_q, np.array([0.0, 0, 0, 0, bad, 0]), DT)
        assert not qd.any() and ctl.last.path == "stop" and ctl.last.bad_input


def test_orientation_weight_key(tmp_path):
    text = open("configs/seated.toml").read()
    for value, ok in (("0.5", True), ("0", True), ("-0.1", False), ("11", False), ("\"x\"", False)):
        p = tmp_path / "s.toml"
        p.write_text(text.replace("[qp]", f"[qp]\norientation_weight = {value}", 1))
        if ok:
            assert qpsafe.load_config(p).qp.orientation_weight == float(value)
        else:
            with pytest.raises(ConfigError, match="orientation_weight"):
                qpsafe.load_config(p)
    assert qpsafe.load_config("configs/seated.toml").qp.orientation_weight == 0.1
