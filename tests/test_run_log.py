"""`qpsafe run`'s streamed log, its header and columns, the output folder, signals, the liveness
exit status, and `qpsafe replay` of a run log (issue 9, items 1 and 4)."""

import hashlib
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import qpsafe
from qpsafe.cli import main
from qpsafe.fixtures import box_signed_distance
from qpsafe.report import LOG_MAGIC, RunLog, read_log

from .conftest import BASE_TOML, CONFIGS, ROOT

SEATED = CONFIGS / "seated.toml"
SERIES1 = CONFIGS / "commands" / "series1_boundary.csv"


def run(tmp_path, *extra, out="o", config=SEATED, commands=SERIES1):
    return main(["run", "--config", str(config), "--commands", str(commands), "--out", str(tmp_path / out), *extra])


# -- header and columns --------------------------------------------------------------------------------
def test_header_names_the_setup_its_hash_mode_rate_and_version(tmp_path, capsys):
    assert run(tmp_path, "--mode", "qp", "--rate", "100", "--duration", "0.5") == 0
    log = read_log(tmp_path / "o" / "log.csv")
    h = log.header
    assert h["setup"] == str(SEATED.resolve()) and h["setup_sha256"] == hashlib.sha256(SEATED.read_bytes()).hexdigest()
    assert h["mode"] == "qp" and float(h["rate_hz"]) == 100.0 and float(h["dt"]) == 0.01
    assert h["commands_sha256"] == hashlib.sha256(SERIES1.read_bytes()).hexdigest()
    assert h["qpsafe"] and h["qpsafe"] != ""
    assert len(log.rows) == 51 and not log.cut


def test_columns_hold_state_command_path_and_every_guarded_point(tmp_path, capsys, arm):
    """QP mode guards every control point: each one against the workspace (when kept in it) and each
    keep-out. The logged clearance is the Euclidean distance to the box less the point's radius
    (checked against fixtures.box_signed_distance), on a set-up with three points."""
    text = BASE_TOML + ('\n[start]\nq_deg = [40, 0, 20, 100, 0, 0, 0]\n'
                        '\n[[control_point]]\nframe = "endpoint"\n'
                        '\n[[control_point]]\nframe = "wrist"\nradius = 0.04\nworkspace = false\n'
                        '\n[[control_point]]\nframe = "elbow"\nradius = 0.05\nworkspace = false\n')
    setup = tmp_path / "three.toml"
    setup.write_text(text)
    cfg = qpsafe.load_config(setup)
    points = [(cp.frame, cp.radius, cp.workspace) for cp in cfg.control_points]
    assert [p[0] for p in points] == ["endpoint", "wrist", "elbow"]
    assert run(tmp_path, "--mode", "qp", "--duration", "1", config=setup) == 0
    log = read_log(tmp_path / "o" / "log.csv")
    ko = [k.name for k in cfg.keepouts]
    clear = [c for c in log.columns if c.startswith("clear_")]
    assert clear == ([f"clear_{f}_workspace" for f, _, w in points if w]
                     + [f"clear_{f}_{k}" for f, _, _ in points for k in ko])
    for c in ("t", "q1", "q7", "qdot1", "qdot7", "vdes_x", "vcmd_z", "vlaw_x", "path", "why", "fault", "bad_input"):
        assert c in log.columns
    Q = log.matrix("q", 7)
    for k in (0, len(Q) - 1):
        for point, radius, _ in points:
            p = arm.position(Q[k], point)
            for box in cfg.keepouts:
                expect = box_signed_distance(p, box.lo, box.hi) - radius
                assert float(log.rows[k][log.columns.index(f"clear_{point}_{box.name}")]) == pytest.approx(expect, abs=1e-8)
    assert set(log.text("path")) <= {"qp", "fallback", "recovery", "stop"}


def test_paper_mode_logs_the_endpoint_and_eq12_apart_from_j_qdot(tmp_path, capsys):
    assert run(tmp_path, "--duration", "1") == 0
    log = read_log(tmp_path / "o" / "log.csv")
    assert [c for c in log.columns if c.startswith("clear_")][0] == "clear_endpoint_workspace"
    assert len([c for c in log.columns if c.startswith("clear_")]) == 5
    assert set(log.text("path")) == {"paper"}
    assert np.isfinite(log.column("vlaw_x")).all() and np.isfinite(log.column("vcmd_x")).all()


def test_a_stop_logs_its_path_and_fault(tmp_path, capsys):
    script = tmp_path / "glitch.csv"
    script.write_text("t,vx,vy,vz\n0,0.05,0,0\n0.2,9.0,0,0\n0.4,0.05,0,0\n1,0.05,0,0\n")
    run(tmp_path, commands=script)
    log = read_log(tmp_path / "o" / "log.csv")
    path, why = log.text("path"), log.text("why")
    stops = [i for i, p in enumerate(path) if p == "stop"]
    assert len(stops) == 10 and all("max_input_speed" in why[i] for i in stops)
    assert log.text("fault") == why and [int(b) for b in log.text("bad_input")] == [p == "stop" for p in path]
    assert "," not in "".join(why)


def _summary(text):
    """The run summary's table rows and counts (not its title line)."""
    return [ln for ln in text.splitlines() if "│" in ln or "ticks" in ln and not ln.startswith("wrote")]


def test_report_of_a_log_prints_the_runs_summary(tmp_path, capsys):
    """qpsafe report LOG: the same per-fixture table, counts, causes and exit status as the run."""
    script = tmp_path / "glitch.csv"
    script.write_text("t,vx,vy,vz\n0,0.05,0,0\n0.2,9.0,0,0\n0.4,0.05,0,0\n2,0.05,0,0\n")
    rc = run(tmp_path, commands=script)
    ran = capsys.readouterr().out
    assert main(["report", str(tmp_path / "o" / "log.csv")]) == rc == 0
    again = capsys.readouterr().out
    assert _summary(again) == _summary(ran) and "zero command ×10" in again


# -- streaming -----------------------------------------------------------------------------------------
def test_the_log_is_flushed_at_least_every_half_second(tmp_path, monkeypatch):
    clock = [100.0]
    monkeypatch.setattr(time, "monotonic", lambda: clock[0])
    path = tmp_path / "log.csv"
    log = RunLog(path, [("setup", "x")], ["a", "b"])
    on_disk = lambda: path.read_text().count("\n")  # noqa: E731
    assert on_disk() == 3                                # magic, header line, column line: at once
    log.add(["1", "2"])
    assert on_disk() == 3                                # buffered
    clock[0] += 0.49
    log.add(["3", "4"])
    assert on_disk() == 3
    clock[0] += 0.02
    log.add(["5", "6"])
    assert on_disk() == 6                                # 0.51 s since the last flush: all three lines
    log.add(["7", "8"])
    log.close()
    assert on_disk() == 7 and path.read_text().endswith("7,8\n")


def test_read_log_drops_a_partial_last_line(tmp_path, capsys):
    assert run(tmp_path, "--duration", "0.5") == 0
    path = tmp_path / "o" / "log.csv"
    text = path.read_text()
    path.write_text(text + text.splitlines()[-1][:25])   # a kill in the middle of a write
    log = read_log(path)
    assert log.cut and len(log.rows) == 26
    assert main(["replay", str(path)]) == 0


# -- the output folder ---------------------------------------------------------------------------------
def test_out_an_existing_file_is_refused(tmp_path, capsys):
    (tmp_path / "o").write_text("not a folder")
    assert run(tmp_path) == 2
    err = capsys.readouterr().err
    assert "exists and is not a folder" in err and err.count("\n") == 1


def test_out_a_foreign_folder_is_refused_and_left_alone(tmp_path, capsys):
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "notes.txt").write_text("mine")
    assert run(tmp_path) == 2
    assert "not a qpsafe run folder" in capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["notes.txt"]


def test_out_a_previous_run_folder_is_replaced_whole(tmp_path, capsys):
    """A rerun into a previous run's folder replaces its log and plot; a previous run's folder with
    anything else in it is refused (a run never mixes its files with others)."""
    assert run(tmp_path, "--duration", "2") == 0
    old = read_log(tmp_path / "o" / "log.csv")
    assert run(tmp_path, "--duration", "1") == 0
    new = read_log(tmp_path / "o" / "log.csv")
    assert len(old.rows) == 101 and len(new.rows) == 51
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["log.csv", "path.png"]
    (tmp_path / "o" / "extra.csv").write_text("x")
    assert run(tmp_path, "--duration", "1") == 2
    assert "not a qpsafe run folder" in capsys.readouterr().err


def test_out_that_cannot_be_created_is_refused_before_any_work(tmp_path, capsys):
    (tmp_path / "f").write_text("a file")
    assert run(tmp_path, out="f/sub") == 2
    assert "cannot create" in capsys.readouterr().err


# -- liveness (item 1) ---------------------------------------------------------------------------------
@pytest.mark.parametrize("every, rc", [(40, 1), (200, 0)])
def test_run_fails_when_the_arm_held_still_on_over_1_percent_of_moving_ticks(tmp_path, capsys, monkeypatch,
                                                                               every, rc):
    """A zero command that does not answer bad input (here: an internal error of the law on every
    40th tick, 2.5 %; or every 200th, 0.5 %) counts against liveness; the summary counts the stops
    by cause."""
    import qpsafe.controller as controller

    real, calls = controller.paper_velocity, [0]

    def flaky(*a, **k):
        calls[0] += 1
        if calls[0] % every == 0:
            raise RuntimeError("injected")
        return real(*a, **k)

    monkeypatch.setattr(controller, "paper_velocity", flaky)
    monkeypatch.setenv("QPSAFE_NATIVE", "0")      # the Python paper tick, where the fault is injected
    assert run(tmp_path, "--duration", "10") == rc
    out = capsys.readouterr().out
    held = 501 // every
    assert f"held still on {held} of 501 ticks asked to move" in out
    assert f"zero command ×{held}: stop: paper mode internal error: RuntimeError: injected" in out
    assert ("NOT LIVE" in out) == (rc == 1)


def test_zero_commands_answering_bad_input_do_not_count_against_liveness(tmp_path, capsys):
    """10 of 51 ticks ask for 9 m/s (above max_input_speed): zero commands that answer bad input."""
    script = tmp_path / "glitch.csv"
    script.write_text("t,vx,vy,vz\n0,0.05,0,0\n0.2,9.0,0,0\n0.4,0.05,0,0\n1,0.05,0,0\n")
    assert run(tmp_path, commands=script) == 0
    out = capsys.readouterr().out
    assert "held still on 0 of 41 ticks asked to move" in out and "bad input on 10 ticks" in out
    assert "zero command ×10: stop: desired speed # m/s above controller.max_input_speed (# m/s)" in out


def test_ticks_with_no_motion_asked_do_not_count(tmp_path, capsys):
    script = tmp_path / "still.csv"
    script.write_text("t,vx,vy,vz\n0,0,0,0\n2,0,0,0\n")
    assert run(tmp_path, commands=script) == 0
    assert "held still on 0 of 0 ticks asked to move" in capsys.readouterr().out


# -- signals and kills (subprocesses) ------------------------------------------------------------------
def _long_script(tmp_path):
    rows = ["t,vx,vy,vz"] + [f"{2 * i},{0.05 if i % 2 else -0.05},0,0" for i in range(300)]
    path = tmp_path / "long.csv"
    path.write_text("\n".join(rows) + "\n")
    return path


def _start(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "qpsafe.cli", "run", "--config", str(SEATED), "--commands",
           str(_long_script(tmp_path)), "--out", str(tmp_path / "o")]
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    log = tmp_path / "o" / "log.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:               # until the streamed log shows ticks
        if log.exists() and log.read_text().count("\n") > 40:
            return proc, log
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.2)
    proc.kill()
    pytest.fail("the run wrote no ticks to its log within 120 s")


@pytest.mark.parametrize("sig, rc", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_sigterm_and_sigint_end_the_run_cleanly(tmp_path, sig, rc):
    proc, log = _start(tmp_path)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == rc, (out, err)
    assert "Traceback" not in err
    assert f"ended by {signal.Signals(sig).name}" in out and "closest" in out      # the summary so far
    data = read_log(log)
    assert not data.cut and log.read_text().endswith("\n")
    assert f"{len(data.rows)} ticks" in out                                        # the log is complete
    assert (tmp_path / "o" / "path.png").exists()


def test_sigkill_leaves_a_log_cut_at_a_line_boundary_that_replays(tmp_path, capsys):
    proc, log = _start(tmp_path)
    time.sleep(0.7)
    proc.kill()
    proc.communicate(timeout=60)
    text = log.read_text()
    assert text.startswith(LOG_MAGIC) and text.endswith("\n")
    data = read_log(log)
    assert not data.cut and len(data.rows) > 30
    assert main(["replay", str(log)]) == 0
    assert f"{len(data.rows)} ticks replayed" in capsys.readouterr().out
    assert main(["report", str(log)]) == 0
    assert f"{len(data.rows)} ticks" in capsys.readouterr().out


# -- replay of a run log -------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["paper", "qp"])
def test_a_run_log_replays_bit_for_bit(tmp_path, capsys, mode):
    assert run(tmp_path, "--mode", mode, "--duration", "3") == 0
    path = tmp_path / "o" / "log.csv"
    assert main(["replay", str(path)]) == 0
    assert "151 ticks replayed" in capsys.readouterr().out
    lines = path.read_text().splitlines(keepends=True)        # change one logged command: found
    k = len(lines) - 40
    fields = lines[k].split(",")
    fields[9] = repr(float(fields[9]) + 1e-12)                 # qdot1
    lines[k] = ",".join(fields)
    path.write_text("".join(lines))
    assert main(["replay", str(path)]) == 1
    assert "differs" in capsys.readouterr().out


def test_a_run_log_whose_setup_changed_is_refused(tmp_path, capsys):
    cfg = tmp_path / "setup.toml"
    cfg.write_text(SEATED.read_text())
    assert run(tmp_path, "--duration", "0.5", config=cfg) == 0
    cfg.write_text(SEATED.read_text().replace("rate = 50.0", "rate = 60.0"))
    assert main(["replay", str(tmp_path / "o" / "log.csv")]) == 2
    assert "changed since the run" in capsys.readouterr().err


def test_a_log_of_a_relative_setup_path_replays_from_elsewhere(tmp_path, capsys, monkeypatch):
    """The header names the set-up and script by absolute path: replay and report work from any folder."""
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "setup.toml").write_text(SEATED.read_text())
    monkeypatch.chdir(tmp_path / "a")
    assert main(["run", "--config", "setup.toml", "--commands", str(SERIES1), "--duration", "0.5", "--out", "../o"]) == 0
    monkeypatch.chdir(tmp_path)
    assert read_log(tmp_path / "o" / "log.csv").header["setup"] == str((tmp_path / "a" / "setup.toml").resolve())
    assert main(["replay", "o/log.csv"]) == 0
    assert main(["report", "o/log.csv"]) == 0


def test_replay_re_runs_the_qp_engine_the_run_used(tmp_path, capsys, monkeypatch):
    """The header names the QP tick (native or python); replay uses that one, and refuses (exit 2, one
    line) a native run where the native tick cannot run, rather than compare two engines' last bits."""
    from qpsafe import native
    monkeypatch.setenv("QPSAFE_NATIVE", "0")
    assert run(tmp_path, "--mode", "qp", "--duration", "1", out="py") == 0
    head = (tmp_path / "py" / "log.csv").read_text()
    assert "qp_engine" in head and "python" in head.split("qp_engine", 1)[1].splitlines()[0]
    monkeypatch.delenv("QPSAFE_NATIVE")
    assert main(["replay", str(tmp_path / "py" / "log.csv")]) == 0      # a Python run replays on Python
    assert native.available(), native.why_unavailable()               # make test builds it (docs/native.md)
    assert run(tmp_path, "--mode", "qp", "--duration", "1", out="nat") == 0
    nat = tmp_path / "nat" / "log.csv"
    assert "native" in nat.read_text().split("qp_engine", 1)[1].splitlines()[0]
    assert main(["replay", str(nat)]) == 0
    capsys.readouterr()
    monkeypatch.setenv("QPSAFE_NATIVE", "0")
    assert main(["replay", str(nat)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "native QP tick" in err[0]


def test_replay_re_runs_the_paper_tick_the_run_used(tmp_path, capsys, monkeypatch):
    """Paper mode's tick is named too (``paper_engine``): a native paper run replays on the native
    paper tick and is refused where it cannot run; a log without the line (written before paper mode
    was compiled) replays on the Python paper tick, the one that wrote it."""
    from qpsafe import native
    assert native.available(), native.why_unavailable()
    assert run(tmp_path, "--mode", "paper", "--duration", "1", out="nat") == 0
    nat = tmp_path / "nat" / "log.csv"
    assert "native" in nat.read_text().split("paper_engine", 1)[1].splitlines()[0]
    assert main(["replay", str(nat)]) == 0
    capsys.readouterr()
    monkeypatch.setenv("QPSAFE_NATIVE", "0")
    assert main(["replay", str(nat)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "native paper tick" in err[0], err
    assert run(tmp_path, "--mode", "paper", "--duration", "1", out="py") == 0     # the Python paper tick
    monkeypatch.delenv("QPSAFE_NATIVE")
    old = tmp_path / "py" / "log.csv"
    lines = old.read_text().splitlines(keepends=True)
    assert any("paper_engine" in ln and "python" in ln for ln in lines)
    old.write_text("".join(ln for ln in lines if "paper_engine" not in ln))
    assert main(["replay", str(old)]) == 0            # (on the native paper tick its last bits would differ)


@pytest.mark.parametrize("mode", ["paper", "qp"])
def test_a_start_pose_in_breach_is_refused_before_any_work(tmp_path, capsys, mode):
    """The arm hanging straight down (the hand 40 cm below the workspace): exit 2, one line, no log —
    as validate and the fuzz campaigns refuse it."""
    import re

    bad = tmp_path / "hanging.toml"
    bad.write_text(re.sub(r"q_deg = \[[^\]]*\]", "q_deg = [0, 0, 0, 0, 0, 0, 0]", SEATED.read_text()))
    assert run(tmp_path, "--mode", mode, config=bad) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "start pose leaves endpoint in workspace" in err[0], err
    assert not (tmp_path / "o").exists()
