"""qpsafe serve / replay-can on the command line: a short real-time run, its replay, refusals on one line."""

from __future__ import annotations

import uuid

from qpsafe.cli import main


def _channel() -> str:
    return f"qpsafe-cli-{uuid.uuid4().hex}"


def test_serve_with_sim_arm_and_input_then_replay(tmp_path, capsys):
    log = tmp_path / "log"
    assert main(["serve", "--config", "seated", "--interface", "virtual", "--channel", _channel(), "--sim-arm",
                 "--sim-input", "series2_along", "--duration", "1", "--log-dir", str(log)]) == 0
    out = capsys.readouterr().out
    assert "lateness p50" in out and "closest approach" in out and "final state running" in out
    assert main(["replay-can", str(log / "frames.blf"), "--config", "seated", "--no-plot"]) == 0
    assert "reproduced bit for bit" in capsys.readouterr().out


def test_serve_at_another_rate_replays_with_the_same_rate(tmp_path, capsys):
    log = tmp_path / "log"
    assert main(["serve", "--config", "seated", "--rate", "100", "--interface", "virtual", "--channel", _channel(),
                 "--sim-arm", "--sim-input", "series1_boundary", "--duration", "0.6", "--log-dir", str(log)]) == 0
    assert "at 100 Hz" in capsys.readouterr().out
    assert main(["replay-can", str(log / "frames.blf"), "--config", "seated", "--rate", "100", "--no-plot"]) == 0
    assert main(["replay-can", str(log / "frames.blf"), "--config", "seated", "--no-plot"]) == 1  # 50 Hz: other dt


def test_serve_refusals_are_one_line_exit_2(tmp_path, capsys):
    cases = [
        (["--config", str(tmp_path / "none.toml"), "--interface", "virtual", "--channel", _channel()], "cannot read"),
        (["--config", "seated", "--interface", "no-such-interface", "--channel", "x"], "cannot open the CAN bus"),
        (["--config", "seated", "--rate", "5000", "--interface", "virtual", "--channel", _channel()], "--rate"),
    ]
    for args, text in cases:
        assert main(["serve", *args, "--duration", "0.1", "--log-dir", str(tmp_path / "l")]) == 2, args
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and text in err[0], (args, err)
