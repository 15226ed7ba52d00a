"""Joint-space intents (issue 13 §3): step_joint(q, q̇*, dt).

QP mode: the cost ‖q̇ − q̇*‖² with the same rows (free space: q̇* itself; near a fixture: limited, the
hand stays out). Paper mode: V_des = J q̇* through eq. 10-12 and eq. 9, so null-space motion is lost.
"""

from __future__ import annotations

import numpy as np
import pytest

import qpsafe
from qpsafe.laws.resolved_rate import velocity_toward
from qpsafe.report import clearances

DT = 0.02


@pytest.fixture(scope="module")
def cfg():
    return qpsafe.load_config("configs/seated.toml")


def null_vector(J: np.ndarray) -> np.ndarray:
    _, _, vt = np.linalg.svd(J)
    return vt[-1]


def test_qp_free_space_answers_the_joint_intent(cfg):
    ctl = qpsafe.SafetyController(cfg, mode="qp")
    qd_star = np.deg2rad([5.0, -3.0, 4.0, -6.0, 10.0, 2.0, -4.0])
    qd = ctl.step_joint(cfg.start_q, qd_star, DT)
    assert ctl.last.path == "qp" and np.allclose(qd, qd_star, atol=1e-6)
    assert np.allclose(ctl.last.v_des, ctl.arm.jacobian(cfg.start_q) @ qd_star)


def test_paper_mode_is_step_on_J_qdot_and_loses_the_null_space(cfg):
    paper = qpsafe.SafetyController(cfg, mode="paper")
    ref = qpsafe.SafetyController(cfg, mode="paper")
    q = np.array(cfg.start_q, float)
    J = paper.arm.jacobian(q)
    qd_star = np.deg2rad([5.0, -3.0, 4.0, -6.0, 10.0, 2.0, -4.0])
    assert paper.step_joint(q, qd_star, DT).tobytes() == ref.step(q, J @ qd_star, DT).tobytes()
    swivel = 0.3 * null_vector(J)                       # J swivel = 0: a pure null-space motion
    assert np.linalg.norm(J @ swivel) < 1e-12
    assert np.linalg.norm(paper.step_joint(q, swivel, DT)) < 1e-9          # lost in paper mode
    qp = qpsafe.SafetyController(cfg, mode="qp")
    assert np.allclose(qp.step_joint(q, swivel, DT), swivel, atol=1e-6)    # kept in QP mode


def test_qp_joint_drive_into_the_head_is_limited_and_stays_out(cfg):
    """A joint-position target whose hand is inside the head box, tracked by eq. 7 in joint space."""
    ctl = qpsafe.SafetyController(cfg, mode="qp")
    arm = ctl.arm
    q = np.array(cfg.start_q, float)
    head = next(k for k in cfg.keepouts if k.name == "head")
    target = q.copy()                                   # walk the target's hand into the head by least squares
    goal = (head.lo + head.hi) / 2
    for _ in range(200):
        target = np.clip(target + np.linalg.pinv(arm.jacobian(target)) @ (goal - arm.endpoint(target)) * 0.2,
                         arm.q_min, arm.q_max)
    assert head.contains(arm.endpoint(target))
    ends, limited = [], 0
    for _ in range(300):
        qd_star = velocity_toward(target, q, cfg.controller.position_gain)
        qd = ctl.step_joint(q, qd_star, DT)
        assert ctl.last.path != "stop", ctl.last.why
        limited += not np.allclose(qd, qd_star, atol=1e-6)
        q = q + qd * DT
        ends.append(arm.endpoint(q))
    worst = {n: float(c.min()) for n, c in clearances(cfg, np.array(ends)).items()}
    assert min(worst.values()) > 0, worst
    assert limited > 10                               # the rows did act on the joint intent


@pytest.mark.parametrize("mode", ["paper", "qp"])
def test_bad_joint_intents(cfg, mode):
    ctl = qpsafe.SafetyController(cfg, mode=mode)
    with pytest.raises(ValueError):
        ctl.step_joint(cfg.start_q, np.zeros(6), DT)
    assert ctl.last is None
    for bad in (np.nan, np.inf):
        qd = ctl.step_joint(cfg.start_q, np.array([0.0, 0, 0, bad, 0, 0, 0]), DT)
        assert not qd.any() and ctl.last.path == "stop" and ctl.last.bad_input
    qd = ctl.step_joint(cfg.start_q, np.full(7, 1e300), DT)   # J q̇* beyond max_input_speed: bad input
    assert not qd.any() and ctl.last.bad_input
