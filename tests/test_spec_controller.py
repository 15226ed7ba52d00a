"""The controller's input checks (qpsafe.controller.SafetyController.step / step_joint), stated per
argument, per axis and per joint, in both modes.

* step_joint refuses a q or a q̇* of any other shape than (n,) — either one alone — with a
  ValueError that names the shapes, before any tick (``last`` is None).
* A non-finite angular velocity in a 6-vector intent, on any of its three axes (NaN, +inf, −inf),
  is bad input: the zero command, path "stop", flagged.
* A finite 6-vector intent with a zero angular part is the 3-D tick; a non-zero one is not refused.
"""

from __future__ import annotations

import numpy as np
import pytest

import qpsafe

DT = 0.02


@pytest.fixture(scope="module")
def cfg():
    return qpsafe.load_config("configs/seated.toml")


@pytest.mark.parametrize("mode", ["paper", "qp"])
def test_step_joint_refuses_a_wrong_shape_of_either_argument(cfg, mode):
    ctl = qpsafe.SafetyController(cfg, mode=mode)
    q = np.array(cfg.start_q, float)
    good = np.zeros(7)
    wrong = [np.zeros(6), np.zeros(8), np.zeros((7, 1)), np.zeros((1, 7)), np.float64(0.0)]
    for bad in wrong:
        for args in ((bad, good), (q, bad)):
            with pytest.raises(ValueError, match=r"must have shape \(7,\)"):
                ctl.step_joint(args[0], args[1], DT)
            assert ctl.last is None
    ctl.step_joint(q, good, DT)                                  # the right shapes are a tick
    assert ctl.last is not None and not ctl.last.bad_input


@pytest.mark.parametrize("mode", ["paper", "qp"])
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_a_non_finite_angular_velocity_on_any_axis_is_bad_input(cfg, mode, axis):
    ctl = qpsafe.SafetyController(cfg, mode=mode)
    q = np.array(cfg.start_q, float)
    for bad in (np.nan, np.inf, -np.inf):
        v = np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.0])
        v[3 + axis] = bad
        qd = ctl.step(q, v, DT)
        assert not qd.any() and np.isfinite(qd).all()
        assert ctl.last.path == "stop" and ctl.last.bad_input, (axis, bad, ctl.last.path)
    v = np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.0])
    v[3 + axis] = 0.2
    qd = ctl.step(q, v, DT)                                      # a finite one is a tick
    assert not ctl.last.bad_input and np.isfinite(qd).all()
