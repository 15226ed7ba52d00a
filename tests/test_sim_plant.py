"""The plant and the sensor model (Sec. II-B): percepts against truth, backlash, fusion, slip, seeds."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from qpsafe.config import load_config
from qpsafe.errors import ConfigError
from qpsafe.sim.params import SensorParams, SimParams, load_sim_sections
from qpsafe.sim.plant import LASH_STOP, Plant
from qpsafe.sim.sensors import Sensors

ROOT = Path(__file__).resolve().parent.parent
CFG = load_config(ROOT / "configs" / "seated.toml")
NO_LASH = replace(SimParams(), backlash=np.zeros(7))
IDEAL = SensorParams().ideal()


def drive(plant: Plant, seconds: float, cmd_of_t, dt: float = 0.02):
    """Run the plant under a command schedule; stack every fusion sample (truth q and percepts)."""
    qs, ps, ts = [], [], []
    for k in range(int(round(seconds / dt))):
        s = plant.step(cmd_of_t(k * dt), dt)
        qs.append(s.q)
        ps.append(s.percepts)
        ts.append(s.t)
    return np.concatenate(ts), np.concatenate(qs), np.concatenate(ps)


def quantisation(plant: Plant) -> float:
    return plant.sensors.error_bound() + plant.sensors.hall_quantum


def wave(amplitude: float, period: float):
    return lambda t: np.full(7, amplitude * np.sign(np.sin(2 * np.pi * t / period) + 1e-12))


def test_ideal_sensors_without_backlash_see_the_truth_within_quantisation():
    p = Plant(CFG, sim=NO_LASH, sensors=IDEAL)
    p.reset(CFG.start_q)
    rng = np.random.default_rng(0)
    cmds = rng.uniform(-0.6, 0.6, (50, 7))
    _, q, perc = drive(p, 2.0, lambda t: cmds[int(t / 0.04)])
    err = np.abs(perc - q).max(axis=0)
    assert err.max() <= quantisation(p)
    assert err.max() < np.deg2rad(0.1)           # a 12-bit code is 0.088°
    assert np.abs(p.truth().q - q[-1]).max() == 0.0


def test_truth_sites_are_the_forward_kinematics_of_the_true_angles():
    p = Plant(CFG)
    p.reset(CFG.start_q)
    drive(p, 0.5, wave(0.4, 0.3))
    tr = p.truth()
    for name in ("endpoint", "elbow", "wrist"):
        assert np.abs(tr.sites[name] - p.arm.position(tr.q, name)).max() < 1e-9
    assert np.abs(tr.q - tr.q_motor).max() <= SimParams().backlash.max() / 2 + 1e-3   # the lash, in its gap


def test_backlash_on_the_hall_path_is_at_most_half_the_gap_and_shows_on_reversals():
    """Motor angle as percept (no correction toward the encoder, lash centred at power-up): the error
    is the lash angle, within ±b/2, and it changes sign when the motion reverses."""
    b = np.deg2rad(1.5)
    sim = replace(SimParams(), backlash=np.full(7, b), gravity=False, settle=0.0)
    sens = replace(IDEAL, correction_rate=0.0)
    p = Plant(CFG, sim=sim, sensors=sens)
    p.reset(CFG.start_q)
    _, q, perc = drive(p, 1.6, wave(0.5, 0.8))
    e = perc - q
    assert np.abs(e).max() <= b / 2 + LASH_STOP + quantisation(p)     # the gap, its compliant stop
    for j in range(7):                          # both flanks of every joint's gap are reached
        assert e[:, j].max() > 0.8 * b / 2 and e[:, j].min() < -0.8 * b / 2, j


def test_the_lash_stop_overshoots_by_less_than_lash_stop_even_at_120_deg_s():
    b = np.deg2rad(2.0)
    for gravity in (False, True):
        p = Plant(CFG, sim=replace(SimParams(), backlash=np.full(7, b), gravity=gravity, settle=0.0), sensors=IDEAL)
        p.reset(CFG.start_q)
        worst = 0.0
        for amp in (0.3, 1.0, np.deg2rad(120)):
            for k in range(60):
                s = p.step(np.full(7, amp * np.sign(np.sin(2 * np.pi * k * 0.02 / 0.6) + 1e-12)), 0.02)
                worst = max(worst, float(np.abs(s.q - s.q_motor).max()))
        assert b / 2 < worst <= b / 2 + LASH_STOP


def test_with_the_papers_fusion_the_error_stays_within_the_gap_and_decays_at_most_1_deg_s():
    b = np.deg2rad(2.0)
    sim = replace(SimParams(), backlash=np.full(7, b), gravity=False, settle=0.0)
    p = Plant(CFG, sim=sim, sensors=IDEAL)
    p.reset(CFG.start_q)
    _, q, perc = drive(p, 3.0, wave(0.5, 1.0))
    assert np.abs(perc - q).max() <= b + 2 * LASH_STOP + quantisation(p)
    qs, ps, qms = [], [], []
    for _ in range(125):                                         # 2.5 s at rest: the fusion closes the gap
        s = p.step(np.zeros(7), 0.02)
        qs.append(s.q), ps.append(s.percepts), qms.append(s.q_motor)
    q, perc, qm = np.concatenate(qs), np.concatenate(ps), np.concatenate(qms)
    e = np.abs(perc - q)
    assert e[-1].max() <= quantisation(p)                        # ≤ b at 1°/s: gone within 2.5 s
    assert e[50].max() > 0.3 * b                                 # and it was there after the motion stopped
    # the correction (percept − motor angle) moves by at most 1°/s: over every 0.5 s window
    corr = perc - qm
    w = 250
    step = np.abs(corr[w:] - corr[:-w]).max()
    assert step <= 0.5 * np.deg2rad(1.0) + 2 * p.sensors.hall_quantum
    assert step > 0.3 * 0.5 * np.deg2rad(1.0)                    # and it does move


def test_calibration_offsets_are_true_minus_percept():
    cal = np.deg2rad([1.0, -2.0, 0.5, 3.0, -1.0, 0.25, -0.75])
    p = Plant(CFG, sim=NO_LASH, sensors=replace(IDEAL, calibration=cal))
    p.reset(CFG.start_q)
    _, q, perc = drive(p, 0.4, lambda t: np.zeros(7))
    assert np.abs((q - perc) - cal).max() <= quantisation(p)


def test_the_lookup_table_undoes_the_encoders_nonlinearity():
    arm_min, arm_max = CFG_ARM_LIMITS
    sp = replace(IDEAL, nonlinearity=np.deg2rad(3.0))
    s = Sensors(arm_min, arm_max, sp)
    q = np.linspace(arm_min, arm_max, 2001)
    err = np.abs(s.encoder.read(q, s.rng) - q)
    assert err.max() <= s.error_bound()
    # without the table (raw code read linearly) the same sensor is off by about A = 3°
    u = q + s.encoder.zero
    raw = u + s.encoder.amp * np.sin(u + s.encoder.psi) - s.encoder.zero
    assert np.abs(raw - q).max() > np.deg2rad(2.5)
    coarse = Sensors(arm_min, arm_max, replace(sp, lut_entries=8))
    assert coarse.lut_residual() > 20 * s.lut_residual()      # fewer entries, worse interpolation


def test_hall_resolution_is_96_counts_per_electrical_revolution_before_the_gears():
    s = Sensors(*CFG_ARM_LIMITS, SensorParams())
    assert s.hall_quantum == pytest.approx(2 * np.pi / (96 * 4 * 160))


def test_slip_on_fast_reversals_only():
    sim = replace(SimParams(), backlash=np.zeros(7), gravity=False)
    fast = replace(IDEAL, slip=np.deg2rad(0.5), correction_rate=0.0)
    errs = {}
    for label, amp in (("fast", 1.5), ("slow", 0.3)):
        p = Plant(CFG, sim=sim, sensors=fast)
        p.reset(CFG.start_q)
        _, q, perc = drive(p, 1.0, wave(amp, 0.5))
        errs[label] = np.abs(perc - q).max()
    assert errs["fast"] > np.deg2rad(0.2)                       # a reversal from 86°/s slipped
    assert errs["slow"] <= quantisation(p)                      # one from 17°/s did not


def test_noise_is_seeded():
    def run(seed):
        p = Plant(CFG, sensors=replace(SensorParams(), seed=seed, encoder_noise=2.0))
        p.reset(CFG.start_q)
        return drive(p, 0.3, wave(0.3, 0.2))[2]

    a, b, c = run(1), run(1), run(2)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_step_refuses_a_dt_off_the_timestep_and_holds_on_a_non_finite_command():
    p = Plant(CFG, sim=NO_LASH, sensors=IDEAL)
    p.reset(CFG.start_q)
    with pytest.raises(ValueError, match="timestep"):
        p.step(np.zeros(7), 0.0025)
    before = p.truth().q
    p.step(np.full(7, np.nan), 0.1)
    after = p.truth().q
    assert np.isfinite(after).all() and np.abs(after - before).max() < np.deg2rad(0.5)


def test_motors_keep_the_percepts_inside_table_i():
    """The motor controllers limit their own (perceived) angle: with a calibration error, pushing
    into a limit stops the percept at Table I's value, not past it."""
    p = Plant(CFG, sim=NO_LASH, sensors=replace(IDEAL, calibration=np.deg2rad([0, -3.0, 0, 0, 0, 0, 0])))
    p.reset(CFG.start_q)
    up = np.zeros(7)
    up[1] = 1.0                                  # shoulder_ab_ad toward its +20° limit
    drive(p, 1.5, lambda t: up)
    assert p.percepts()[1] <= p.arm.q_max[1] + quantisation(p)
    assert p.percepts()[1] > p.arm.q_max[1] - np.deg2rad(0.3)


def test_sim_sections_parse_and_refuse_bad_values(tmp_path):
    base = (ROOT / "configs" / "seated.toml").read_text()
    good = tmp_path / "good.toml"
    good.write_text(base + "\n[sim]\nbacklash_deg = [1, 1, 1, 1, 0.5, 0.5, 0.5]\ntimestep = 0.001\n"
                    "[sensors]\ncalibration_offsets_deg = 0.5\nseed = 3\ncorrection_rate_deg_s = 2\n")
    sim, sens = load_sim_sections(good)
    assert np.allclose(np.rad2deg(sim.backlash), [1, 1, 1, 1, 0.5, 0.5, 0.5]) and sim.timestep == 0.001
    assert np.allclose(np.rad2deg(sens.calibration), 0.5) and sens.seed == 3
    assert sens.correction_rate == pytest.approx(np.deg2rad(2))
    load_config(good)                            # the set-up itself accepts the sections
    for bad, what in (("[sim]\nbacklash_deg = [1, 2]\n", "backlash_deg"), ("[sim]\nbogus = 1\n", "bogus"),
                      ("[sensors]\nencoder_bits = 40\n", "encoder_bits"), ("[sim]\ntimestep = 0.01\n", "timestep"),
                      ("[sensors]\nnonlinearity_deg = -1\n", "nonlinearity_deg")):
        f = tmp_path / "bad.toml"
        f.write_text(base + "\n" + bad)
        with pytest.raises(ConfigError, match=what):
            load_config(f)


_ARM = Plant(CFG, sim=NO_LASH, sensors=IDEAL).arm
CFG_ARM_LIMITS = (_ARM.q_min, _ARM.q_max)
