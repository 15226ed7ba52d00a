"""qpsafe calibrate: offsets from tracked frames (least squares), the calibrated arm file, --sim."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from qpsafe.arm import load_arm, mpl_arm
from qpsafe.cli import main
from qpsafe.config import load_config
from qpsafe.errors import ConfigError
from qpsafe.sim.calibrate import calibrate_sim, fit, read_tracking_csv

ARM_FILE = load_config("seated").arm_file


def marker_csv(path: Path, offsets_deg, n=60, noise=0.0003, seed=1, points=("endpoint", "elbow", "wrist")) -> np.ndarray:
    """Tracked frames made here, with our own FK: percepts q̂ = q_true − δ, markers at FK(q_true) + noise."""
    arm = mpl_arm()
    rng = np.random.default_rng(seed)
    q_true = rng.uniform(arm.q_min + 0.2, arm.q_max - 0.2, (n, 7))
    q_hat = q_true - np.deg2rad(offsets_deg)
    cols = ["t", *[f"q{i}" for i in range(1, 8)], *[f"{p}_{a}" for p in points for a in "xyz"]]
    rows = []
    for k in range(n):
        pts = [arm.position(q_true[k], p) + rng.normal(0, noise, 3) for p in points]
        rows.append([0.02 * k, *q_hat[k], *np.concatenate(pts)])
    path.write_text("# a tracker export\n" + ",".join(cols) + "\n" + "\n".join(",".join(repr(float(x)) for x in r) for r in rows) + "\n")
    return q_hat


def test_offsets_are_recovered_from_tracked_frames(tmp_path, capsys):
    delta = [2.0, -1.0, 3.0, -2.5, 1.5, -1.2, 0.8]
    data = tmp_path / "track.csv"
    marker_csv(data, delta)
    out = tmp_path / "cal.toml"
    assert main(["calibrate", "--data", str(data), "--out", str(out)]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert np.abs(np.array(rep["offsets_deg"]) - delta).max() < 0.05
    assert all(0 < s < 0.05 for s in rep["offsets_stderr_deg"])
    assert rep["rms_before_m"] > 0.01 and rep["rms_after_m"] < 0.001
    # the calibrated arm file, fed the percepts, puts the hand where the nominal arm puts the truth
    cal, nom = load_arm(out), mpl_arm()
    rng = np.random.default_rng(5)
    for _ in range(20):
        q_true = rng.uniform(nom.q_min + 0.2, nom.q_max - 0.2)
        q_hat = q_true - np.deg2rad(delta)
        assert np.linalg.norm(cal.endpoint(q_hat) - nom.endpoint(q_true)) < 0.002
    assert np.allclose(np.rad2deg(cal.q_max - nom.q_max), -np.array(rep["offsets_deg"]))   # limits in percepts


def test_endpoint_alone_and_lengths(tmp_path):
    data = tmp_path / "track.csv"
    marker_csv(data, [1.0, 0, 0, -1.0, 0, 0, 0], points=("endpoint",), noise=0.0001, n=80)
    d = read_tracking_csv(data, 7)
    assert list(d.points) == ["endpoint"]
    res = fit(ARM_FILE, d)
    assert np.abs(np.rad2deg(res.offsets) - [1.0, 0, 0, -1.0, 0, 0, 0]).max() < 0.05
    res = fit(ARM_FILE, read_tracking_csv(data, 7), lengths=True)
    assert set(res.lengths) >= {"L_upper", "L_lower"} and res.rms_after < 0.0005


@pytest.mark.parametrize("text, what", [
    ("t,q1\n0,0\n", "missing columns"),
    ("t,q1,q2,q3,q4,q5,q6,q7,endpoint_x,endpoint_y,endpoint_z,elbow_x\n" + "0," * 11 + "0\n", "elbow needs"),
    ("t,q1,q2,q3,q4,q5,q6,q7,endpoint_x,endpoint_y,endpoint_z,hand\n" + "0," * 11 + "0\n", "unknown"),
    ("t,q1,q2,q3,q4,q5,q6,q7,endpoint_x,endpoint_y,endpoint_z\n0,0,0,0,0,0,0,0,0,0,x\n", "not a number"),
    ("t,q1,q2,q3,q4,q5,q6,q7,endpoint_x,endpoint_y,endpoint_z\n0,0,0,0,0,0,0,0,0,0,nan\n", "non-finite"),
])
def test_bad_csv_is_a_config_error(tmp_path, text, what):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(ConfigError, match=what):
        read_tracking_csv(p, 7)


def test_bad_csv_exits_2_on_one_line(tmp_path, capsys):
    p = tmp_path / "bad.csv"
    p.write_text("t,q1\n0,0\n")
    assert main(["calibrate", "--data", str(p)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_sim_recovers_the_plants_offsets_to_5_hundredths_of_a_degree():
    """Measure → fit → update on the simulated MPL (backlash, sensor noise and quantisation included)."""
    res = calibrate_sim(load_config("seated"), poses=60, threshold=0.001)
    err = np.rad2deg(res.offsets - res.injected)
    assert np.abs(err).max() <= 0.05, err
    assert res.rms_before > 0.02 and res.rms_after < 0.001
    assert len(res.rounds) >= 2 and res.rounds[-1]["endpoint_rms_m"] < res.rounds[0]["endpoint_rms_m"]


def test_the_calibrated_arm_closes_the_loop_in_validate(tmp_path):
    """calibrate --sim writes an arm file; with it as the controller's arm (validate --arm) the
    simulated MPL's endpoint error falls from centimetres to the backlash's millimetres."""
    from qpsafe.loop import load_commands
    from qpsafe.sim.calibrate import write_calibrated_arm
    from qpsafe.sim.validate import run_series

    cfg = load_config("seated")
    out = tmp_path / "cal.toml"
    write_calibrated_arm(cfg.arm_file, out, calibrate_sim(cfg, poses=30, threshold=0.001))
    cmds = load_commands("series2_along")
    before = run_series(cfg, "paper", cmds, duration=2.0).summary["endpoint_error_m"]
    after = run_series(cfg, "paper", cmds, duration=2.0, controller_arm=out).summary["endpoint_error_m"]
    assert before["mean"] > 0.015 and after["mean"] < 0.006 and after["max"] < 0.015
