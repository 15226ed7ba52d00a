"""[sensing]: the per-joint bound through the reach weights (the lemma), and QP mode's margin."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from qpsafe.config import load_config
from qpsafe.controller import SafetyController
from qpsafe.errors import ConfigError
from qpsafe.qpmode import reach_weights
from qpsafe.sensing import SensingConfig, parse_sensing, sensing_bound, sensing_margin

ROOT = Path(__file__).resolve().parent.parent
SEATED = (ROOT / "configs" / "seated.toml").read_text()


def with_sensing(tmp_path, text: str, name="s.toml") -> Path:
    p = tmp_path / name
    p.write_text(SEATED + "\n[sensing]\n" + text + "\n")
    return p


def test_the_bound_holds_for_every_guarded_point_and_any_error_within_the_per_joint_bounds():
    """|p_c(q + Δ) − p_c(q)| ≤ Σ w_i δ_i whenever |Δ_i| ≤ δ_i: random poses, worst-corner errors."""
    cfg = load_config(ROOT / "configs" / "seated.toml")
    ctl = SafetyController(cfg, mode="qp")
    arm = ctl.arm
    ids = [arm.frame_id(c.frame) for c in cfg.control_points]
    rng = np.random.default_rng(0)
    delta = np.deg2rad([3.0, 2.0, 2.0, 2.5, 1.0, 1.0, 1.0])
    beta = sensing_bound(reach_weights(arm, ids), delta)
    worst = 0.0
    for _ in range(400):
        q = rng.uniform(arm.q_min, arm.q_max)
        d = delta * rng.choice([-1.0, 1.0], 7) * rng.uniform(0.8, 1.0, 7)
        a, _ = arm.kinematics(q, ids)
        b, _ = arm.kinematics(q + d, ids)
        worst = max(worst, float(np.linalg.norm(b - a, axis=1).max()))
    assert worst <= beta
    assert worst > 0.3 * beta            # not vacuous: the bound is within a few times the worst case


def test_sensing_raises_qp_modes_margin_by_the_bound(tmp_path):
    base = load_config(ROOT / "configs" / "seated.toml")
    cfg = load_config(with_sensing(tmp_path, "backlash_deg = 0.3\ncalibration_deg = 0.05\nencoder_deg = [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]"))
    ctl = SafetyController(cfg, mode="qp")
    ids = [c.frame_id for c in ctl.qp.points] + [f for c in ctl.arm.capsules for f in (c.frame_a, c.frame_b)]
    assert ctl.arm.capsules                       # the whole arm: control points and both ends of every capsule
    beta = float(reach_weights(ctl.arm, ids) @ np.deg2rad(np.full(7, 0.45)))
    assert beta > float(reach_weights(ctl.arm, ids[:len(ctl.qp.points)]) @ np.deg2rad(np.full(7, 0.45)))
    assert beta == pytest.approx(sensing_margin(ctl.arm, ids, cfg.sensing))
    assert ctl.qp.p.margin == pytest.approx(base.qp.margin + beta)
    assert SafetyController(base, mode="qp").qp.p.margin == base.qp.margin     # no [sensing]: unchanged
    # the QP keeps the larger margin: from the start pose, driving at a face stops farther from it
    q = cfg.start_q.copy()
    for c in (base, cfg):
        ctl = SafetyController(c, mode="qp")
        q = c.start_q.copy()
        for _ in range(400):
            q = q + ctl.step(q, np.array([0.0, 0.0, 0.2]), 0.02) * 0.02      # outward, +z
        end = ctl.arm.endpoint(q)
        if c is base:
            gap_base = c.workspace.hi[2] - end[2]
        else:
            gap_sense = c.workspace.hi[2] - end[2]
    assert gap_sense >= base.qp.margin + beta - 1e-3
    assert gap_sense > gap_base + 0.5 * beta


def test_sensing_section_errors(tmp_path):
    for text, what in (("bogus = 1", "bogus"), ("backlash_deg = -1", "backlash_deg"),
                       ("backlash_deg = [1, 2]\ncalibration_deg = [1, 2, 3]", "different lengths"),
                       ("calibration_deg = \"x\"", "calibration_deg")):
        with pytest.raises(ConfigError, match=what):
            load_config(with_sensing(tmp_path, text))
    cfg = load_config(with_sensing(tmp_path, "backlash_deg = [1, 1]"))
    with pytest.raises(ConfigError, match="7 joints"):
        SafetyController(cfg, mode="qp")
    cfg = load_config(with_sensing(tmp_path, "backlash_deg = 20\ncalibration_deg = 20\nencoder_deg = 20"))
    with pytest.raises(ConfigError, match="1 m"):
        SafetyController(cfg, mode="qp")
    assert parse_sensing(None, "x") is None
    s = parse_sensing({"backlash_deg": 1.0}, "x")
    assert isinstance(s, SensingConfig) and np.allclose(s.per_joint, np.deg2rad(1.0))
