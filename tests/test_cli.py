"""The main job: `qpsafe run` on the shipped set-ups and command scripts."""

import csv

import pytest

from qpsafe.cli import main
from qpsafe.errors import ConfigError
from qpsafe.loop import load_commands

from .conftest import CONFIGS

SERIES = ["series1_boundary", "series2_along", "series3_circumvent"]


@pytest.mark.parametrize("setup", ["seated", "lying"])
@pytest.mark.parametrize("series", SERIES)
def test_run_writes_log_and_plot(tmp_path, capsys, setup, series):
    out = tmp_path / "out"
    rc = main(["run", "--config", str(CONFIGS / f"{setup}.toml"), "--mode", "paper",
               "--commands", str(CONFIGS / "commands" / f"{series}.csv"), "--out", str(out)])
    text = capsys.readouterr().out
    assert "closest" in text and "workspace" in text and "head" in text
    assert (out / "path.png").stat().st_size > 10_000
    with open(out / "log.csv") as fh:
        rows = list(csv.DictReader(ln for ln in fh if not ln.startswith("#")))
    assert len(rows) > 100 and "clear_endpoint_head" in rows[0]
    clear = [k for k in rows[0] if k.startswith("clear_")]
    assert len(clear) == 5                                   # paper mode: the endpoint; the workspace, four keep-outs
    breached = any(float(r[k]) < 0 for r in rows for k in clear)
    assert rc == (1 if breached else 0)
    if setup == "seated":
        assert rc == 0                                       # `make run`: the paper's series pass here


def test_run_reports_config_errors(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[controller]\nmode = 3\n")
    rc = main(["run", "--config", str(bad), "--commands", str(CONFIGS / "commands" / "series1_boundary.csv")])
    assert rc == 2
    assert "controller.mode" in capsys.readouterr().err


def test_command_script_errors(tmp_path):
    f = tmp_path / "c.csv"
    f.write_text("t,vx,vy\n0,1,2\n")
    with pytest.raises(ConfigError, match="header"):
        load_commands(f)
    f.write_text("t,vx,vy,vz\n0,1,2,x\n")
    with pytest.raises(ConfigError, match="not numbers"):
        load_commands(f)
    f.write_text("t,vx,vy,vz\n0,0,0,0\n1,0,0,0\n0.5,0,0,0\n")
    with pytest.raises(ConfigError, match="increase"):
        load_commands(f)


def test_target_scripts_use_eq7(tmp_path, capsys):
    f = tmp_path / "targets.csv"
    f.write_text("t,x,y,z\n0,0.45,0.0,-0.1\n3,0.45,0.0,-0.1\n")
    out = tmp_path / "o"
    assert main(["run", "--config", str(CONFIGS / "seated.toml"), "--commands", str(f), "--out", str(out)]) == 0
    with open(out / "log.csv") as fh:
        last = list(csv.DictReader(ln for ln in fh if not ln.startswith("#")))[-1]
    assert abs(float(last["x"]) - 0.45) < 0.01 and abs(float(last["z"]) + 0.1) < 0.01


@pytest.mark.parametrize("rate", ["5", "7.9", "4001", "1e12"])
def test_run_refuses_a_rate_outside_8_hz_to_4_khz(tmp_path, capsys, rate):
    """Below 8 Hz QP mode's monitor cannot check a tick and paper mode breaches; above 4 kHz is beyond
    the proven dt range: exit 2 before any work (no log written)."""
    rc = main(["run", "--config", str(CONFIGS / "seated.toml"), "--mode", "qp", "--rate", rate,
               "--commands", str(CONFIGS / "commands" / "series1_boundary.csv"), "--out", str(tmp_path / "o")])
    assert rc == 2 and "--rate must be from 8 Hz to 4000 Hz" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("flag, value", [("--rate", "-50"), ("--rate", "0"), ("--duration", "-1"), ("--rate", "nan")])
def test_run_refuses_non_positive_rate_or_duration(tmp_path, capsys, flag, value):
    with pytest.raises(SystemExit) as exc:
        main(["run", "--config", str(CONFIGS / "seated.toml"), "--commands",
              str(CONFIGS / "commands" / "series1_boundary.csv"), "--out", str(tmp_path), flag, value])
    assert exc.value.code == 2 and "> 0" in capsys.readouterr().err


def test_run_refuses_a_start_pose_of_the_wrong_length(tmp_path, capsys):
    text = (CONFIGS / "seated.toml").read_text()
    start = next(ln for ln in text.splitlines() if ln.startswith("q_deg"))
    cfg = tmp_path / "short.toml"
    cfg.write_text(text.replace(start, "q_deg = [0.0, 10.0]"))
    rc = main(["run", "--config", str(cfg), "--commands", str(CONFIGS / "commands" / "series1_boundary.csv"),
               "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "start.q_deg has 2 values, the arm 7 joints" in err, err


def test_run_counts_zero_command_ticks_apart_from_velocity_scaling(tmp_path, capsys):
    """An implausible speed in the script is a fault on every tick: the run says every tick was the
    zero command (exit 1), does not count those ticks as velocity scaling, and logs the true path."""
    script = tmp_path / "glitch.csv"
    script.write_text("t,vx,vy,vz\n0,9.0,0,0\n1,9.0,0,0\n")
    rc = main(["run", "--config", str(CONFIGS / "seated.toml"), "--commands", str(script), "--out", str(tmp_path / "o")])
    out = capsys.readouterr().out
    assert rc == 1 and "every tick ended in the zero command" in out and "max_input_speed" in out
    assert "zero command on 51 ticks" in out and "joint-velocity scaling on 0 ticks" in out
    with open(tmp_path / "o" / "log.csv") as fh:
        rows = list(csv.DictReader(ln for ln in fh if not ln.startswith("#")))
    assert all(abs(float(r["x"])) < 1.0 for r in rows)          # a position, not NaN


def test_prove_without_coq_sources_is_one_line_and_exit_2(tmp_path, capsys):
    """`qpsafe prove` where there are no proofs (an installed wheel, a wrong --proofs): refused before
    any work, one line on stderr naming the folder."""
    assert main(["prove", "--proofs", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no Coq proofs at" in err[0] and str(tmp_path) in err[0]


def test_a_qp_run_counts_the_answers_over_the_time_budget(tmp_path, capsys):
    """qp.time_budget_ms is a measurement: QP mode's answers that took longer are counted in the run's
    summary (a 1 fs budget: every tick; 11.6 days: none), and the commands are the same either way."""
    text = (CONFIGS / "seated.toml").read_text()
    assert "time_budget_ms = 2.0" in text
    commands = {}
    for budget_ms, late in (("1e-12", 51), ("1e9", 0)):
        cfg = tmp_path / f"seated-{late}.toml"
        cfg.write_text(text.replace("time_budget_ms = 2.0", f"time_budget_ms = {budget_ms}"))
        out = tmp_path / f"out-{late}"
        assert main(["run", "--config", str(cfg), "--mode", "qp", "--duration", "1",
                     "--commands", str(CONFIGS / "commands" / "series1_boundary.csv"), "--out", str(out)]) == 0
        said = capsys.readouterr().out
        assert f"QP answers over qp.time_budget_ms ({float(budget_ms):g} ms): {late} of 51 ticks" in said
        with open(out / "log.csv") as fh:
            rows = list(csv.DictReader(ln for ln in fh if not ln.startswith("#")))
        commands[late] = [[r[f"qdot{i}"] for i in range(1, 8)] for r in rows]
    assert commands[51] == commands[0] and len(commands[0]) == 51
