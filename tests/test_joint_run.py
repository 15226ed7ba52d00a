"""qpsafe run --commands with a joint-angle script (t,q1..q7 in degrees; issue 13 §3): eq. 7 in joint
space toward each row's q*, step_joint in both modes, and the log replays bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

import qpsafe
from qpsafe.cli import main
from qpsafe.errors import ConfigError
from qpsafe.loop import load_commands, run_closed_loop

from .conftest import law_config

SCRIPT = "t,q1,q2,q3,q4,q5,q6,q7\n0,40,0,20,100,0,0,0\n0.5,50,5,20,80,10,0,0\n1.5,50,5,20,80,10,0,0\n"


def test_joint_script_is_read_in_degrees(tmp_path):
    p = tmp_path / "j.csv"
    p.write_text(SCRIPT)
    c = load_commands(p)
    assert c.kind == "joint" and np.allclose(c.value[1], np.deg2rad([50, 5, 20, 80, 10, 0, 0]))
    p.write_text("t,q1,q2,q3,q4,q5,q6,q7\n0,1,2,3\n")
    with pytest.raises(ConfigError, match="need 8 finite numbers"):
        load_commands(p)


@pytest.mark.parametrize("mode", ["paper", "qp"])
def test_the_loop_tracks_the_joint_targets(tmp_path, mode):
    p = tmp_path / "j.csv"
    p.write_text(SCRIPT)
    cfg = law_config("seated.toml")
    ctl = qpsafe.SafetyController(cfg, mode=mode)
    tr = run_closed_loop(ctl, cfg.start_q, load_commands(p), 0.02)
    err0 = np.abs(np.deg2rad([50, 5, 20, 80, 10, 0, 0]) - tr.q[25])
    err1 = np.abs(np.deg2rad([50, 5, 20, 80, 10, 0, 0]) - tr.q[-1])
    if mode == "qp":                              # QP: the joint cost, the joints close in
        assert np.linalg.norm(err1) < 0.5 * np.linalg.norm(err0)
    goal = ctl.arm.endpoint(np.deg2rad([50, 5, 20, 80, 10, 0, 0]))   # paper: the hand (J q̇*) closes in
    assert np.linalg.norm(tr.p[-1] - goal) < 0.5 * np.linalg.norm(tr.p[25] - goal)
    assert np.allclose(tr.v_des[30], ctl.arm.jacobian(tr.q[30]) @ (cfg.controller.position_gain *
                       (np.deg2rad([50, 5, 20, 80, 10, 0, 0]) - tr.q[30])))


@pytest.mark.parametrize("mode", ["paper", "qp"])
def test_run_with_a_joint_script_and_its_replay(tmp_path, mode, capsys):
    p = tmp_path / "j.csv"
    p.write_text(SCRIPT)
    out = tmp_path / f"out-{mode}"
    assert main(["run", "--config", "configs/seated.toml", "--mode", mode, "--commands", str(p), "--out", str(out)]) == 0
    assert main(["replay", str(out / "log.csv")]) == 0
    assert "bit for bit" in capsys.readouterr().out
    p.write_text(SCRIPT.replace("80,10", "81,10"))            # the script changed: replay refuses
    assert main(["replay", str(out / "log.csv")]) == 2
