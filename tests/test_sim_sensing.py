"""[sensing]: the per-joint bound through the reach weights (the lemma), and QP mode's margin."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from qpsafe.config import load_config
from qpsafe.controller import SafetyController
from qpsafe.errors import ConfigError
from qpsafe.qpmode import reach_weights
from qpsafe.sensing import SensingConfig, parse_sensing, sensed_elements, sensing_bound

LASH_STOP_AT_DEFAULT = float(np.deg2rad(0.15))   # the stop's overshoot at the default 0.25° gap (measured 0.125°)

from .conftest import without_table

ROOT = Path(__file__).resolve().parent.parent
SEATED = without_table((ROOT / "configs" / "seated.toml").read_text(), "sensing")


def with_sensing(tmp_path, text: str, name="s.toml") -> Path:
    p = tmp_path / name
    p.write_text(SEATED + "\n[sensing]\n" + text + "\n")
    return p


def test_the_bound_holds_for_every_guarded_point_and_any_error_within_the_per_joint_bounds():
    """|p_c(q + Δ) − p_c(q)| ≤ Σ w_i δ_i whenever |Δ_i| ≤ δ_i: random poses, worst-corner errors, for
    the control points and for each capsule's ends on the capsule's own weights."""
    cfg = load_config(ROOT / "configs" / "seated.toml")
    ctl = SafetyController(cfg, mode="qp")
    arm = ctl.arm
    groups = [[arm.frame_id(c.frame) for c in cfg.control_points]] + [[c.frame_a, c.frame_b] for c in arm.capsules]
    rng = np.random.default_rng(0)
    delta = np.deg2rad([3.0, 2.0, 2.0, 2.5, 1.0, 1.0, 1.0])
    for ids in groups:
        beta = sensing_bound(reach_weights(arm, ids), delta)
        worst = 0.0
        for _ in range(300):
            q = rng.uniform(arm.q_min, arm.q_max)
            d = delta * rng.choice([-1.0, 1.0], 7) * rng.uniform(0.8, 1.0, 7)
            a, _ = arm.kinematics(q, ids)
            b, _ = arm.kinematics(q + d, ids)
            worst = max(worst, float(np.linalg.norm(b - a, axis=1).max()))
        assert worst <= beta, ids
        assert worst > 0.3 * beta, ids        # not vacuous: the bound is within a few times the worst case


def test_sensing_grows_each_guarded_element_by_its_own_bound(tmp_path):
    (tmp_path / "none.toml").write_text(SEATED)
    base = load_config(tmp_path / "none.toml")
    assert base.sensing is None
    cfg = load_config(with_sensing(tmp_path, "backlash_deg = 0.3\ncalibration_deg = 0.05\nencoder_deg = [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]"))
    ctl, plain = SafetyController(cfg, mode="qp"), SafetyController(base, mode="qp")
    arm, delta = ctl.arm, np.deg2rad(np.full(7, 0.45))
    assert arm.capsules and ctl.qp.p.margin == base.qp.margin      # the tick's budget γ·margin is untouched
    sensed = sensed_elements(cfg, arm, plain.qp.points)
    for p, grown in zip(plain.qp.points, ctl.qp.points):
        beta = float(reach_weights(arm, [p.frame_id]) @ delta)
        assert grown.radius == pytest.approx(p.radius + beta) and sensed.beta[p.name] == pytest.approx(beta)
    for c in arm.capsules:
        beta = float(reach_weights(arm, [c.frame_a, c.frame_b]) @ delta)
        assert ctl.qp.body.radius_of(c) == pytest.approx(base.body.radius_of(c) + beta)
        assert sensed.beta[c.name] == pytest.approx(beta)
    # each its own: the upper arm's ends move less than the hand's, so it grows less
    assert sensed.beta["upper_arm"] < 0.4 * sensed.beta["hand"]
    # every face row's m is margin + the grown radius of the element it guards
    grown_r = {p.name: p.radius for p in ctl.qp.points} | {c.name: ctl.qp.body.radius_of(c) for c in arm.capsules}
    rows = 0
    for b in ctl.qp.barriers:
        for label, m in zip(getattr(b, "labels", ()), getattr(b, "margins", ())):
            if b.box:
                continue
            el = label.split("@")[0].split(".")[0]
            assert m == pytest.approx(cfg.qp.margin + grown_r[el]), label
            rows += 1
    assert rows > 20
    # without [sensing] nothing changes
    assert sensed_elements(base, arm, plain.qp.points).points == plain.qp.points
    # the QP keeps the grown endpoint: from the start pose, driving at a face stops farther from it
    gaps = []
    for c in (base, cfg):
        ctl = SafetyController(c, mode="qp")
        q = c.start_q.copy()
        for _ in range(400):
            q = q + ctl.step(q, np.array([0.0, 0.0, 0.2]), 0.02) * 0.02      # outward, +z
        gaps.append(c.workspace.hi[2] - ctl.arm.endpoint(q)[2])
    beta_end = sensed.beta["endpoint"]
    assert gaps[1] >= base.qp.margin + beta_end - 1e-3
    assert gaps[1] > gaps[0] + 0.5 * beta_end


def test_the_shipped_sensing_covers_the_simulated_mpl_once_calibrated():
    """The set-ups' [sensing] states bounds the default simulated MPL meets: the whole lash gap, its
    stop's overshoot each side and the Hall slip; the encoder's error bound; the calibration loop's
    residual (tests/test_sim_calibrate.py recovers the offsets far inside it)."""
    from qpsafe.sim.params import SensorParams, SimParams
    from qpsafe.sim.plant import Plant

    for name in ("seated", "lying"):
        cfg = load_config(ROOT / "configs" / f"{name}.toml")
        s = cfg.sensing
        sim, sens = SimParams(), SensorParams()
        assert np.all(s.backlash >= sim.backlash + 2 * LASH_STOP_AT_DEFAULT + sens.slip)
        assert np.all(s.encoder >= Plant(cfg).sensors.error_bound())
        assert np.all(s.calibration >= np.deg2rad(0.1))


def test_at_the_default_backlash_the_lash_stop_overshoots_by_less_than_its_stated_bound():
    from dataclasses import replace

    from qpsafe.sim.params import SimParams
    from qpsafe.sim.plant import Plant

    cfg = load_config(ROOT / "configs" / "seated.toml")
    b = SimParams().backlash
    for gravity in (False, True):
        p = Plant(cfg, sim=replace(SimParams(), gravity=gravity, settle=0.0))
        p.reset(cfg.start_q)
        worst = 0.0
        for amp in (0.3, 1.0, np.deg2rad(120)):
            for k in range(60):
                s = p.step(np.full(7, amp * np.sign(np.sin(2 * np.pi * k * 0.02 / 0.6) + 1e-12)), 0.02)
                worst = max(worst, float((np.abs(s.q - s.q_motor) - b / 2).max()))
        assert 0 < worst <= LASH_STOP_AT_DEFAULT, gravity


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


def test_sensing_values_edges_and_spreading(tmp_path):
    """[0, 30]° each, both ends included; a scalar key beside a per-joint list is spread to the list's
    length, each value its own; all scalars stay one value each (spread over the arm later)."""
    assert np.allclose(parse_sensing({"backlash_deg": 30}, "x").backlash, np.deg2rad([30.0]))
    assert np.allclose(parse_sensing({"backlash_deg": 0}, "x").backlash, [0.0])
    for bad in (30.0001, 31, -0.0001):
        with pytest.raises(ConfigError, match="backlash_deg"):
            parse_sensing({"backlash_deg": bad}, "x")
    s = parse_sensing({"backlash_deg": [1, 2, 3, 4, 5, 6, 7], "calibration_deg": 0.5}, "x")
    assert np.allclose(s.backlash, np.deg2rad([1, 2, 3, 4, 5, 6, 7]))
    assert s.calibration.shape == (7,) and np.allclose(s.calibration, np.deg2rad(0.5))
    assert s.encoder.shape == (7,) and not s.encoder.any()
    assert np.allclose(s.per_joint, np.deg2rad([1.5, 2.5, 3.5, 4.5, 5.5, 6.5, 7.5]))
    s = parse_sensing({"backlash_deg": 1.0, "encoder_deg": 0.25}, "x")
    assert s.backlash.shape == s.calibration.shape == s.encoder.shape == (1,)
    s.backlash[0] = 9.0                          # each key its own array (no shared broadcast view)
    assert s.calibration[0] == 0.0 and s.encoder[0] == np.deg2rad(0.25)
    with pytest.raises(ConfigError, match="must be a table"):
        parse_sensing(3, "x")
    (tmp_path / "n.toml").write_text("sensing = 3\n" + SEATED)      # (a top-level key, before any table)
    with pytest.raises(ConfigError, match="must be a table"):
        load_config(tmp_path / "n.toml")


def test_the_bound_needs_one_weight_per_joint():
    assert sensing_bound(np.array([0.5, 0.25]), np.array([2.0, 4.0])) == 2.0
    with pytest.raises(ValueError, match="differ in length"):
        sensing_bound(np.ones(3), np.ones(2))


def test_a_grown_element_beyond_the_monitors_range_is_named(tmp_path):
    """17° per joint: the hand capsule (r 5 cm, weights Σ 3.6 m/rad) leaves the proven 1 m while
    the endpoint and the forearm stay inside: the refusal names the hand; without [sensing] every
    β is 0 and nothing grows."""
    cfg = load_config(with_sensing(tmp_path, "backlash_deg = 17"))
    with pytest.raises(ConfigError, match="hand's sensing bound"):
        SafetyController(cfg, mode="qp")
    (tmp_path / "none.toml").write_text(SEATED)
    base = load_config(tmp_path / "none.toml")
    ctl = SafetyController(base, mode="qp")
    s = sensed_elements(base, ctl.arm, ctl.qp.points)
    assert set(s.beta) == {"endpoint", "upper_arm", "forearm", "hand"} and not any(s.beta.values())
    assert s.body is base.body and s.points == ctl.qp.points


def test_a_setups_sim_and_sensors_sections_are_checked_at_load(tmp_path):
    """[sim] and [sensors] (the simulator's) are validated when the set-up loads, each on its own."""
    for extra, what in (("[sim]\nbacklash_deg = 20\n", "backlash_deg"), ("[sensors]\nencoder_bits = 2\n", "encoder_bits"),
                        ("[sim]\nbogus = 1\n", "bogus"), ("[sensors]\nbogus = 1\n", "bogus")):
        p = tmp_path / "s.toml"
        p.write_text(SEATED + "\n" + extra)
        with pytest.raises(ConfigError, match=what):
            load_config(p)
    p.write_text(SEATED + "\n[sim]\nbacklash_deg = 0.5\n[sensors]\nencoder_bits = 14\n")
    assert load_config(p).sensing is None


def test_a_control_point_named_like_a_capsule_is_refused(tmp_path):
    """β (and every row label) is keyed by the element's name: a point and a capsule may not share one."""
    import dataclasses

    cfg = load_config(with_sensing(tmp_path, "backlash_deg = 0.3"))
    ctl = SafetyController(cfg, mode="qp")
    twin = [dataclasses.replace(ctl.qp.points[0], name="hand")]
    with pytest.raises(ConfigError, match="control_point 'hand': the arm has a capsule of that name"):
        sensed_elements(cfg, ctl.arm, twin)


def test_tracking_m_grows_every_element_once_more(tmp_path, capsys):
    """``tracking_m`` = A adds A to every guarded element's radius on top of its own β (the path
    check clears the grown element along the commanded path, so the element itself along any path
    within A of it); its range [0, 0.1] m, a number; the CLI refuses a bad one in one line."""
    text = "backlash_deg = 0.3\ncalibration_deg = 0.05\nencoder_deg = 0.1"
    base = load_config(with_sensing(tmp_path, text, "a.toml"))
    cfg = load_config(with_sensing(tmp_path, text + "\ntracking_m = 0.012", "b.toml"))
    assert base.sensing.tracking == 0.0 and cfg.sensing.tracking == 0.012
    arm = SafetyController(base, mode="qp").arm
    plain = SafetyController(load_config(with_sensing(tmp_path, "", "c.toml")), mode="qp")
    s0, s1 = sensed_elements(base, arm, plain.qp.points), sensed_elements(cfg, arm, plain.qp.points)
    assert s0.beta == s1.beta and s1.tracking == 0.012 and s0.tracking == 0.0
    for a, b in zip(s0.points, s1.points):
        assert b.radius == pytest.approx(a.radius + 0.012)
    for (na, ra), (nb, rb) in zip(s0.body.radius, s1.body.radius):
        assert na == nb and rb == pytest.approx(ra + 0.012)
    ctl = SafetyController(cfg, mode="qp")            # the controller's rows guard the grown elements
    assert [p.radius for p in ctl.qp.points] == [p.radius for p in s1.points]
    for bad in (-0.001, 0.1001, "x", True, float("nan")):
        with pytest.raises(ConfigError, match="tracking_m"):
            parse_sensing({"tracking_m": bad}, "x")
    assert parse_sensing({"tracking_m": 0.1}, "x").tracking == 0.1
    from qpsafe.cli import main

    bad = with_sensing(tmp_path, text + "\ntracking_m = -1", "d.toml")
    assert main(["run", "--config", str(bad), "--mode", "qp", "--commands", "series1_boundary", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "tracking_m" in err[0]
