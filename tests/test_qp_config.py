"""[qp] and [[control_point]]: defaults, the shipped set-ups, one test per class of error."""

import dataclasses

import numpy as np
import pytest

import qpsafe
from qpsafe.laws.qp import QPParams

from .conftest import BASE_TOML, CONFIGS
from .test_config import bad


def test_defaults(base_config):
    cfg = qpsafe.load_config(base_config)
    assert cfg.qp == QPParams()
    assert [c.frame for c in cfg.control_points] == ["endpoint"]
    assert cfg.control_points[0].radius == 0 and cfg.control_points[0].workspace


def test_values_and_units(write_config):
    cfg = qpsafe.load_config(write_config(BASE_TOML.replace('mode = "paper"', 'mode = "qp"') + """
[qp]
gamma = 0.3
margin = 0.01
joint_margin = 2.0
solver = "daqp"
max_iterations = 50
time_budget_ms = 0.5
tolerance = 1e-10
polish = true

[[control_point]]
frame = "endpoint"

[[control_point]]
frame = "frame7"
radius = 0.03
workspace = false
"""))
    assert cfg.controller.mode == "qp"
    assert cfg.qp == QPParams(0.3, 0.01, np.deg2rad(2.0), "daqp", 50, 0.0005, 1e-10, True)
    assert cfg.control_points[1].frame == "frame7" and not cfg.control_points[1].workspace
    ctl = qpsafe.SafetyController(cfg)
    # the points' rows (6 + 2), then the capsules (the default, issue 10): the hand's two segment
    # ends in the workspace (2 × 6) and three rows (both ends, a third: qpsafe.barriers.capsule) per
    # capsule and keep-out (3 × 3)
    assert ctl.mode == "qp" and ctl.qp.rows.count == 6 + 2 + 2 * 6 + 3 * 3


@pytest.mark.parametrize("name", ["seated.toml", "lying.toml"])
def test_shipped_setups_guard_the_whole_arm_and_start_clear(name, arm):
    """The endpoint as a control point, the arm's body as its capsules (issue 10: the wrist and
    elbow balls of the three-point layout are gone), every pair well clear at the start."""
    cfg = qpsafe.load_config(CONFIGS / name)
    assert [c.frame for c in cfg.control_points] == ["endpoint"]
    cfg = dataclasses.replace(cfg, qp=dataclasses.replace(cfg.qp, time_budget=10.0))  # a loaded machine
    ctl = qpsafe.SafetyController(cfg, mode="qp")
    clear = ctl.qp.clearances(ctl.qp.positions(cfg.start_q))
    pairs = ctl.qp.pair_labels
    assert len(clear) == len(pairs) and {f"{c}@{b.name}" for c in ("upper_arm", "forearm", "hand")
                                         for b in cfg.keepouts} <= set(pairs)
    assert cfg.sensing is not None                    # clearances of the elements grown by [sensing]'s β
    assert np.all(clear >= cfg.qp.margin + 0.01)      # every point and capsule clear of every fixture, 1 cm to spare
    ctl.step(cfg.start_q, np.zeros(3), 0.02)
    assert ctl.last.path == "qp"


def test_gamma_out_of_range(write_config):
    bad(write_config, None, "\n[qp]\ngamma = 1.5\n", "qp.gamma", "(0, 1]")
    bad(write_config, None, "\n[qp]\ngamma = 0\n", "qp.gamma", "> 0")


def test_margin_out_of_range(write_config):
    bad(write_config, None, "\n[qp]\nmargin = 0\n", "qp.margin", "> 0")
    bad(write_config, None, "\n[qp]\nmargin = 2.0\n", "qp.margin", "≤ 1 m")


def test_joint_margin_out_of_range(write_config):
    bad(write_config, None, "\n[qp]\njoint_margin = 30\n", "qp.joint_margin", "≤ 10 deg")


def test_unknown_qp_key(write_config):
    bad(write_config, None, "\n[qp]\nslack = 3\n", "qp.slack", "unknown key")


def test_unknown_solver(write_config):
    bad(write_config, None, '\n[qp]\nsolver = "cplex"\n', "qp.solver", "proxsuite")


def test_iterations_not_a_count(write_config):
    bad(write_config, None, "\n[qp]\nmax_iterations = 2.5\n", "qp.max_iterations", "whole number")
    bad(write_config, None, "\n[qp]\nmax_iterations = 0\n", "qp.max_iterations", "whole number")


def test_budget_and_tolerance(write_config):
    bad(write_config, None, "\n[qp]\ntime_budget_ms = 0\n", "qp.time_budget_ms", "> 0")
    bad(write_config, None, "\n[qp]\ntolerance = 1e-3\n", "qp.tolerance", "≤ 1e-6")


def test_qp_mode_name(write_config):
    bad(write_config, 'mode = "paper"', 'mode = "QP"', "controller.mode", "paper, qp")


def test_control_point_not_an_array(write_config):
    path = write_config("control_point = 3\n" + BASE_TOML)
    with pytest.raises(qpsafe.ConfigError, match="control_point: must be a non-empty array of tables"):
        qpsafe.load_config(path)


def test_control_point_missing_frame(write_config):
    bad(write_config, None, "\n[[control_point]]\nradius = 0.1\n", "control_point[0].frame", "missing")


def test_control_point_twice(write_config):
    bad(write_config, None, '\n[[control_point]]\nframe = "wrist"\n[[control_point]]\nframe = "wrist"\n',
        "control_point[1].frame", "twice")


def test_control_point_radius(write_config):
    bad(write_config, None, '\n[[control_point]]\nframe = "wrist"\nradius = -1\n', "control_point[0].radius", "≥ 0")
    bad(write_config, None, '\n[[control_point]]\nframe = "wrist"\nradius = 0.99\n', "control_point[0].radius", "≤ 1 m")


def test_control_point_workspace_flag(write_config):
    bad(write_config, None, '\n[[control_point]]\nframe = "wrist"\nworkspace = "yes"\n',
        "control_point[0].workspace", "true or false")


def test_control_point_unknown_key(write_config):
    bad(write_config, None, '\n[[control_point]]\nframe = "wrist"\nsize = 1\n', "control_point[0].size", "unknown key")


def test_control_point_unknown_frame(write_config):
    cfg = qpsafe.load_config(write_config(BASE_TOML + '\n[[control_point]]\nframe = "knee"\n'))
    with pytest.raises(qpsafe.ConfigError, match="control_point 'knee'.*no frame"):
        qpsafe.SafetyController(cfg)


def test_polish_flag(write_config):
    bad(write_config, None, "\n[qp]\npolish = 1\n", "qp.polish", "true or false")
