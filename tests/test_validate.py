"""qpsafe validate: summary.json, report.html, exit status, and the numbers behind them."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest

from qpsafe import native
from qpsafe.cli import main
from qpsafe.config import load_config
from qpsafe.loop import load_commands
from qpsafe.sim.validate import point_clearances, run_series, speed_zones, GuardedPoint

from .conftest import without_table

ROOT = Path(__file__).resolve().parent.parent
SEATED = without_table((ROOT / "configs" / "seated.toml").read_text(), "sensing")   # tests add their own
KEYS = {"series", "ticks", "truth_breaches", "percept_breaches", "truth_min_clearance_m",
        "percept_min_clearance_m", "endpoint_error_m", "speed_m_s"}


@pytest.fixture()
def push_down(tmp_path) -> Path:
    p = tmp_path / "push_down.csv"
    p.write_text("t,vx,vy,vz\n0,0,-0.15,0\n6,0,0,0\n")
    return p


def miscalibrated(tmp_path, extra: str = "") -> Path:
    """The seated set-up on an MPL whose shoulder reads 10° more flexed than it is."""
    p = tmp_path / "miscal.toml"
    p.write_text(SEATED + "\n[sensors]\ncalibration_offsets_deg = [-10, 0, 0, 0, 0, 0, 0]\n" + extra)
    return p


def test_validate_writes_the_summary_and_a_self_contained_report(tmp_path, capsys):
    out = tmp_path / "v"
    rc = main(["validate", "--config", "seated", "--mode", "paper", "--series", "series3_circumvent",
               "--duration", "1", "--out", str(out), "--quiet", "--uncalibrated"])
    doc = json.loads((out / "summary.json").read_text())
    assert set(doc) == {"config", "mode", "paper_engine", "calibration", "runs"} and doc["mode"] == "paper"
    assert doc["paper_engine"] == ("native" if native.available() and os.environ.get("QPSAFE_NATIVE") != "0" else "python")
    assert doc["calibration"] is None and not (out / "calibrated_arm.toml").exists()
    assert [r["series"] for r in doc["runs"]] == ["series3_circumvent"]
    for r in doc["runs"]:
        assert set(r) == KEYS
        assert r["ticks"] == 51
        assert set(r["endpoint_error_m"]) == {"mean", "std", "max"}
        assert set(r["truth_min_clearance_m"]) == {"workspace", "head", "torso", "wheelchair", "mount"}
        assert set(r["speed_m_s"]) == {"near_fixtures", "open_space"}
        assert 0.005 < r["endpoint_error_m"]["mean"] < 0.08      # the uncalibrated MPL's centimetres
    assert rc == (1 if any(r["truth_breaches"] for r in doc["runs"]) else 0)
    page = (out / "report.html").read_text()
    assert len(re.findall(r"src='data:image/png;base64,[A-Za-z0-9+/=]{1000,}'", page)) == 3   # Fig. 7, 8, 9
    assert not re.search(r"(src|href)=['\"]?(https?:|/|file:)", page)                         # nothing outside
    for fig in ("Fig. 7", "Fig. 8", "Fig. 9", "Closest approach", "open space"):
        assert fig in page
    assert "series3_circumvent" in capsys.readouterr().out


def test_by_default_validate_calibrates_first_and_checks_the_sensing_hypothesis(tmp_path, capsys):
    """The protocol's first step is qpsafe calibrate --sim's loop: its arm file is what the controller
    believes, the summary says how well it recovered the plant's offsets and whether that meets the
    set-up's [sensing] calibration_deg; the endpoint error falls from centimetres to millimetres."""
    out = tmp_path / "v"
    main(["validate", "--config", "seated", "--mode", "paper", "--series", "series1_boundary",
          "--duration", "1", "--out", str(out), "--quiet"])
    doc = json.loads((out / "summary.json").read_text())
    c = doc["calibration"]
    assert (out / "calibrated_arm.toml").exists()
    assert c["rms_before_m"] > 0.02 and c["rms_after_m"] < 0.002 and c["rounds"] >= 2
    assert c["sensing_calibration_deg"] == pytest.approx([0.1] * 7)
    assert c["within_sensing"] is True and max(c["offset_error_deg"]) == c["worst_offset_error_deg"] <= 0.1
    assert doc["runs"][0]["endpoint_error_m"]["mean"] < 0.005
    assert "calibrated first" in capsys.readouterr().out
    # an offset error beyond the stated bound is reported as such
    cfg = tmp_path / "tight.toml"
    cfg.write_text(SEATED + "\n[sensing]\ncalibration_deg = 0.0001\n")
    main(["validate", "--config", str(cfg), "--mode", "paper", "--series", "series1_boundary",
          "--duration", "0.2", "--out", str(tmp_path / "t"), "--quiet"])
    assert json.loads((tmp_path / "t" / "summary.json").read_text())["calibration"]["within_sensing"] is False
    assert "NOT within" in capsys.readouterr().out


@pytest.mark.parametrize("setup", ["seated", "lying"])
def test_with_the_defaults_qp_mode_keeps_the_truth_clear(tmp_path, setup):
    """Issue 11 §4: the shipped set-up and its [sensing], the default simulated MPL, the default
    protocol (calibrate, then the series): no truth breach, every guarded element clear by truth —
    on the series that dashes at the fixtures (the full protocol: docs/validation.md)."""
    out = tmp_path / "v"
    rc = main(["validate", "--config", setup, "--mode", "qp", "--series", "series3_circumvent", "--out", str(out),
               "--quiet"])
    r = json.loads((out / "summary.json").read_text())["runs"][0]
    assert rc == 0 and r["truth_breaches"] == 0
    assert min(r["truth_min_clearance_m"].values()) > 0.0
    assert r["speed_m_s"]["open_space"]["mean"] > 0.05          # not held still: the hand goes where it may
    assert set(r) == KEYS | {"budget"}                          # QP mode: the theorem's hypotheses, measured
    b = r["budget"]
    assert b["gamma_margin_m"] == pytest.approx(0.1 * 0.02)
    assert "capsule_turn_m" not in b                            # Body.v's budget has no turn term
    for k in ("point_motion_error_m", "capsule_motion_error_m"):
        assert 0.0 < b[k]["median"] <= b[k]["p99"] <= b[k]["max"] < 0.05
    assert 0.0 < b["ticks_within_budget"] < 1.0                 # (measured: not met on every tick)
    assert 0 <= b["near_ticks"] <= r["ticks"]
    assert 0.0 < b["tracking_m"]["median"] <= b["tracking_m"]["max"] <= b["point_motion_error_m"]["max"] + 0.01
    assert b["sensing_tracking_m"] == 0.0 and b["within_tracking"] is False   # the shipped set-ups state none
    assert b["z_source"].startswith("[sensing]")
    assert 0.9 < b["ticks_within_rate"] <= 1.0 and b["rate_slack_m"] is not None
    page = (out / "report.html").read_text()
    assert "error budget per tick" in page and "tracking alone" in page


def test_a_qp_summary_names_its_engine_and_is_reproduced_byte_for_byte(tmp_path, monkeypatch):
    """Two runs of the same code on the same engine write the same summary.json; the engine is named
    (the compiled and the Python tick differ in the last bits, docs/native.md)."""
    from qpsafe import native
    args = ["validate", "--config", "seated", "--mode", "qp", "--series", "series1_boundary",
            "--duration", "1", "--quiet"]
    texts = []
    for k in range(2):
        main(args + ["--out", str(tmp_path / f"n{k}")])
        texts.append((tmp_path / f"n{k}" / "summary.json").read_text())
    assert texts[0] == texts[1]
    assert json.loads(texts[0])["qp_engine"] == ("native" if native.available() else "python")
    monkeypatch.setenv("QPSAFE_NATIVE", "0")
    main(args + ["--out", str(tmp_path / "p")])
    assert json.loads((tmp_path / "p" / "summary.json").read_text())["qp_engine"] == "python"


def test_truth_breach_exits_1_while_the_percepts_stay_clear(tmp_path, push_down):
    out = tmp_path / "v"
    rc = main(["validate", "--config", str(miscalibrated(tmp_path)), "--mode", "paper", "--series", str(push_down),
               "--duration", "3", "--out", str(out), "--quiet", "--uncalibrated"])
    r = json.loads((out / "summary.json").read_text())["runs"][0]
    assert rc == 1
    assert r["truth_breaches"] > 0 and r["percept_breaches"] == 0
    assert r["truth_min_clearance_m"]["wheelchair"] < -0.01 < 0.01 < r["percept_min_clearance_m"]["wheelchair"]


def test_qp_mode_with_a_sensing_margin_that_covers_the_error_keeps_the_truth_clear(tmp_path, push_down):
    cfg = miscalibrated(tmp_path, "[sensing]\ncalibration_deg = [10.2, 0, 0, 0, 0, 0, 0]\n"
                                  "backlash_deg = [2.6, 2.6, 2.6, 2.6, 1.6, 1.6, 1.6]\nencoder_deg = 0.1\n")
    out = tmp_path / "v"
    rc = main(["validate", "--config", str(cfg), "--mode", "qp", "--series", str(push_down),
               "--duration", "3", "--out", str(out), "--quiet", "--uncalibrated"])
    r = json.loads((out / "summary.json").read_text())["runs"][0]
    assert rc == 0 and r["truth_breaches"] == 0
    assert min(r["truth_min_clearance_m"].values()) >= 0


def test_the_endpoint_error_is_truth_minus_percept_at_the_host_ticks():
    cfg = load_config("seated")
    r = run_series(cfg, "paper", load_commands("series1_boundary"), duration=0.5)
    e = np.linalg.norm(r.p_truth_tick[:, 0] - r.p_percept[:, 0], axis=1)
    s = r.summary["endpoint_error_m"]
    assert s == {"mean": pytest.approx(e.mean()), "std": pytest.approx(e.std()), "max": pytest.approx(e.max())}
    # the plant's fusion-rate truth is sampled 10 times per 50 Hz tick and ends where the tick truth does
    assert len(r.t_truth) == 10 * (len(r.t) - 1) + 10 + 1
    assert np.allclose(r.p_truth[10, 0], r.p_truth_tick[1, 0])
    # percepts and truth of the same instant: the FK of the percept differs by the sensing error only
    assert 0.005 < e.mean() < 0.08


def test_clearances_count_radii_and_skip_the_workspace_for_body_points():
    cfg = load_config("seated")
    pts = np.array([[[0.30, 0.0, 0.0], [0.30, 0.29, 0.0]]])       # endpoint; a body point 1 cm under the top face
    c = point_clearances(cfg, pts, [GuardedPoint("endpoint", 0.0, True), GuardedPoint("elbow", 0.05, False)])
    assert c["workspace"][0] == pytest.approx(0.25)                # the endpoint's: the elbow's is not counted
    c = point_clearances(cfg, pts, [GuardedPoint("endpoint", 0.0, True), GuardedPoint("elbow", 0.05, True)])
    assert c["workspace"][0] == pytest.approx(0.01 - 0.05)


def test_speed_zones_split_near_fixtures_from_open_space():
    cfg = load_config("seated")
    p = np.zeros((11, 3))
    p[:, 0] = 0.30 + 0.001 * np.arange(11)                         # 5 cm/s in open space (x 0.30..0.31)
    z = speed_zones(cfg, p, 0.02)
    assert z["open_space"]["mean"] == pytest.approx(0.05) and z["near_fixtures"]["seconds"] == 0
    p[:, 1] = 0.25                                                 # 5 cm under the workspace's top: near
    z = speed_zones(cfg, p, 0.02)
    assert z["near_fixtures"]["mean"] == pytest.approx(0.05) and z["open_space"]["seconds"] == 0


def test_a_start_pose_in_breach_is_refused_before_any_work(tmp_path, capsys):
    """Hanging straight down the hand is 40 cm below the workspace: exit 2, one line, no output."""
    bad = tmp_path / "hanging.toml"
    bad.write_text(re.sub(r"q_deg = \[[^\]]*\]", "q_deg = [0, 0, 0, 0, 0, 0, 0]", SEATED))
    assert main(["validate", "--config", str(bad), "--mode", "qp", "--out", str(tmp_path / "v"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "start pose leaves endpoint in workspace" in err[0], err
    assert not (tmp_path / "v").exists()


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    assert main(["validate", "--config", "seated", "--mode", "paper", "--series", str(tmp_path / "none.csv"),
                 "--out", str(tmp_path / "v"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "none.csv" in err[0]
    assert not (tmp_path / "v").exists()


def test_sim_bench_prints_speed_against_real_time(capsys):
    assert main(["sim-bench", "--config", "seated", "--seconds", "0.2"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"plant alone .*: [0-9.]+× real time", out)
    assert re.search(r"closed loop, paper mode.*: [0-9.]+× real time", out)


def test_body_clearance_is_the_capsules_distance_less_radius_and_counts_in_qp_mode_only():
    from qpsafe.arm import load_arm
    from qpsafe.fixtures import box_signed_distance
    from qpsafe.sim.validate import body_clearances, run_details

    cfg = load_config("seated")
    r = run_series(cfg, "paper", load_commands("series3_circumvent"), duration=0.3)
    arm = load_arm(cfg.arm_file)
    rng = np.random.default_rng(2)
    qs = rng.uniform(arm.q_min, arm.q_max, (20, 7))
    got = body_clearances(cfg, arm, qs)
    s = np.linspace(0, 1, 2001)[:, None]
    for k, q in enumerate(qs):                      # independent: dense samples along each segment
        ends = arm.capsule_ends(q)
        for box in cfg.keepouts:
            want = min(float(box_signed_distance(ends.a[i] + s * (ends.b[i] - ends.a[i]), box.lo, box.hi).min())
                       - cfg.body.radius_of(c) for i, c in enumerate(arm.capsules)
                       if (c.name, box.name) not in cfg.body.exempt)
            assert got[box.name][k] == pytest.approx(want, abs=1e-3)
    det = run_details(r)
    assert not r.body_guarded and det["body_truth_min_clearance_m"]          # reported beside, paper mode
    assert "capsules" not in det["guarded_points"]
    q = run_series(cfg, "qp", load_commands("series3_circumvent"), duration=0.3)
    assert q.body_guarded and "capsules" in run_details(q)["guarded_points"]
    for k, v in q.summary["truth_min_clearance_m"].items():
        assert v <= run_details(q)["body_truth_min_clearance_m"].get(k, np.inf) + 1e-12


def test_teleoperation_series_runs_through_step_joint_against_the_truth():
    """series4_teleop (joint angles, issue 13 §3) in QP mode: each tick is step_joint toward the row's
    q* (eq. 7 in joint space) on the plant's percepts; the hand is carried toward the head and the
    filter slows it (the closest percept approach to the head stays above the margin less sensing)."""
    from qpsafe.sim.validate import SERIES
    assert SERIES[-1] == "series4_teleop" and load_commands("series4_teleop").kind == "joint"
    cfg = load_config("configs/seated.toml")
    r = run_series(cfg, "qp", load_commands("series4_teleop"), duration=3.0, series="series4_teleop")
    assert r.summary["ticks"] == 151 and not r.faults
    p = r.p_percept[:, [g.name for g in r.points].index("endpoint")]
    assert np.linalg.norm(p[-1] - p[0]) > 0.1                    # the teleoperation moved the hand
    assert r.summary["percept_min_clearance_m"]["head"] > 0.0     # and the filter kept it out of the head


def test_the_budgets_terms_are_the_theorems_with_an_exact_plant_and_with_a_tracking_error():
    """budget_terms on a made-up percept sequence: with q̂ₖ₊₁ = q̂ₖ + dt·q̇ₖ exactly, the motion error
    is the linearisation alone, within Curvature.v's K·|Δ|²/2 (K = Σ reach weights over the guarded
    frames), for the capsules' ends as for the points (each capsule row is an end against a fixed
    plane: Body.v, no turn term); a tracking error ε on one joint adds about |J·ε| to it."""
    from qpsafe.qpmode import curvature_bound, linearisation_bound, reach_weights
    from qpsafe.sim.validate import budget_terms, guarded_points

    cfg = load_config(ROOT / "configs" / "seated.toml")
    from qpsafe.arm import load_arm

    arm = load_arm(cfg.arm_file)
    points = guarded_points(cfg, "qp")
    rng = np.random.default_rng(3)
    dt, T = 0.02, 60
    qdot = rng.uniform(-1.0, 1.0, (T, arm.nq)) * 0.8
    q = np.empty((T, arm.nq))
    q[0] = cfg.start_q
    for k in range(T - 1):
        q[k + 1] = q[k] + dt * qdot[k]
    b = budget_terms(cfg, arm, q, qdot, dt, points)
    fids = [arm.frame_id(p.name) for p in points] + [f for c in arm.capsules for f in (c.frame_a, c.frame_b)]
    K = curvature_bound(reach_weights(arm, fids))
    lin = np.array([linearisation_bound(K, qdot[k], dt) for k in range(T - 1)])
    assert (b["e_point"] <= lin).all() and (b["e_capsule"] <= lin).all()
    assert b["e_point"].max() > 0.02 * lin.max()               # (not vacuous: the curvature is seen)
    assert "turn" not in b
    eps = 1e-3                                                  # a tracking error: joint 1 lags by 1 mrad a tick
    q2 = q.copy()
    for k in range(T - 1):
        q2[k + 1] = q2[k] + dt * qdot[k] - np.r_[eps, np.zeros(arm.nq - 1)]
    b2 = budget_terms(cfg, arm, q2, qdot, dt, points)
    J1 = np.array([np.linalg.norm(arm.kinematics(q2[k], [arm.named["endpoint"]])[1][0][:, 0]) for k in range(T - 1)])
    assert (b2["e_point"] >= eps * J1 - lin - 1e-12).all()
    assert b2["e_point"].mean() > 2 * b["e_point"].mean()


def test_the_rate_parts_normal_is_the_direction_of_fastest_clearance():
    """_retreat_normal: the clearance it returns is the box clearance (qpsafe.report's), and a small
    step along its normal raises it by the step (a keep-out outside and inside, the workspace inside
    and outside), so v_r = Σ|n·Jᵢ|·q̇maxᵢ is the fastest retreat."""
    from qpsafe.fixtures import box_signed_distance
    from qpsafe.sim.validate import _retreat_normal

    lo, hi = np.array([-0.1, -0.2, -0.3]), np.array([0.2, 0.1, 0.3])
    rng = np.random.default_rng(4)
    p = rng.uniform(-0.6, 0.6, (400, 3))
    for keep_in in (False, True):
        c, n = _retreat_normal(p, lo, hi, keep_in)
        sd = box_signed_distance(p, lo, hi)
        assert np.allclose(c, -sd if keep_in else sd, atol=1e-15)
        assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
        c2, _ = _retreat_normal(p + 1e-6 * n, lo, hi, keep_in)
        assert (c2 - c > 0.999e-6 - 1e-12).all() and (c2 - c < 1.001e-6).all()
