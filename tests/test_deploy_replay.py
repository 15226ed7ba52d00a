"""qpsafe replay-can: a logged real-time run of the node is reproduced bit for bit, and a change is caught."""

from __future__ import annotations

import threading
import time
import uuid
from pathlib import Path

import can
import numpy as np
import pytest

import qpsafe
from qpsafe.cli import main
from qpsafe.deploy.node import Node, NodeState
from qpsafe.deploy.protocol import Protocol, joint_signals
from qpsafe.deploy.replay import read_log, replay
from qpsafe.deploy.simarm import SimArm
from qpsafe.deploy.siminput import Sender

CONFIG = "configs/seated.toml"


def _run(log_dir: Path, mode: str, seconds: float) -> Node:
    """Node + sim arm + input on a virtual bus; intents, an e-stop and a corrupted frame along the way."""
    cfg = qpsafe.load_config(CONFIG)
    ch = f"qpsafe-replay-{uuid.uuid4().hex}"
    buses = [can.Bus(interface="virtual", channel=ch, fd=True) for _ in range(3)]
    node = Node(cfg, buses[0], mode=mode, log_dir=log_dir)
    arm, inp = SimArm(cfg, buses[1]), Sender(buses[2])
    stop = threading.Event()
    threads = [threading.Thread(target=node.run, args=(stop,)), threading.Thread(target=arm.run, args=(stop,))]
    for t in threads:
        t.start()
    t0, k, released, rearmed = time.monotonic(), 0, False, False
    while (t := time.monotonic() - t0) < seconds:
        # Closed loop, so that a loaded machine that drains several sends in one tick still logs each
        # state: the release goes out once the node is seen in ESTOP (from k 14), and no zero intent
        # goes out before the node is seen waiting for one (REARM), so a tick that ends in REARM is
        # logged whatever the timing. (The hold at the end used to be a zero intent by the clock alone:
        # CI drained the release and such a zero intent in one tick, and REARM never appeared.)
        waiting = released and not rearmed and node.state.node_state is NodeState.REARM
        zero = waiting or (rearmed and t >= 0.6 * seconds)
        inp.intent((0.0, 0.0, 0.0) if zero else (0.0, 0.08, 0.03))
        rearmed |= waiting
        if k == 10:
            inp.estop(True)
        if k >= 14 and not released and node.state.node_state is NodeState.ESTOP:
            inp.estop(False)
            released = True
        if k == 20:
            bad = bytearray(inp.frame("Intent", {"Vx": 1.0}).data)
            bad[3] ^= 1
            buses[2].send(can.Message(arbitration_id=0x120, data=bytes(bad), is_fd=True, is_extended_id=False))
        k += 1
        time.sleep(max(0.0, k / 50 - (time.monotonic() - t0)))
    stop.set()
    for t in threads:
        t.join(timeout=2)
    for b in buses:
        b.shutdown()
    return node


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("paper")
    node = _run(d, "paper", 1.2)
    return d, node


def test_replay_reproduces_the_run_bit_for_bit(paper_run):
    d, node = paper_run
    r = replay(d / "frames.blf", qpsafe.load_config(CONFIG))
    assert r.ok, r.mismatches[:3]
    assert r.ticks == node.stats.ticks and r.mode == "paper"
    assert node.stats.dropped.get("crc") == 1
    assert {3, 5} <= set(r.state.tolist())                # the e-stop and the re-arm wait are in it
    assert np.abs(r.qdot).sum() > 0


def test_replay_can_command_exit_0_and_draws(paper_run, tmp_path, capsys):
    d, _ = paper_run
    assert main(["replay-can", str(d / "frames.blf"), "--config", CONFIG, "--out", str(tmp_path)]) == 0
    assert "reproduced bit for bit" in capsys.readouterr().out
    assert (tmp_path / "replay.png").stat().st_size > 10_000 and (tmp_path / "path.png").is_file()


def _rewrite(src: Path, dst: Path, change) -> None:
    msgs = list(can.LogReader(str(src)))
    with can.Logger(str(dst)) as w:
        for i, m in enumerate(msgs):
            m2 = change(i, m)
            if m2 is not None:
                w.on_message_received(m2)


def test_a_changed_command_in_the_log_is_caught(paper_run, tmp_path, capsys):
    d, _ = paper_run
    proto = Protocol()
    cmd_ids = [i for i, m in enumerate(can.LogReader(str(d / "frames.blf")))
               if not m.is_rx and m.arbitration_id == proto.id["ArmCommand"]]
    target = cmd_ids[len(cmd_ids) // 3]

    def change(i, m):
        if i == target:   # a well-formed ArmCommand (valid CRC) with other velocities
            m.data = bytearray(proto.encode("ArmCommand", joint_signals("Velocity", np.full(7, 0.01)), m.data[1]))
        return m

    _rewrite(d / "frames.blf", tmp_path / "changed.blf", change)
    r = replay(tmp_path / "changed.blf", qpsafe.load_config(CONFIG))
    assert len(r.mismatches) == 1 and "ArmCommand" in r.mismatches[0]
    assert main(["replay-can", str(tmp_path / "changed.blf"), "--config", CONFIG, "--no-plot"]) == 1
    assert "1 of" in capsys.readouterr().out


def test_a_missing_input_frame_is_caught(paper_run, tmp_path):
    d, _ = paper_run
    proto = Protocol()
    rx = [(i, proto.check(m.arbitration_id, bytes(m.data))) for i, m in enumerate(can.LogReader(str(d / "frames.blf")))
          if m.is_rx and m.arbitration_id == proto.id["ArmPercepts"]]
    pos = [tuple(v for k, v in sorted(dec.signals.items()) if k.startswith("Position")) for _, dec in rx]
    # a percept from a third of the way on whose joint angles differ from the one before (the arm moved
    # between them: without it the next tick uses an older q), whatever the machine's load did to the run
    gone = next(rx[j][0] for j in range(max(1, len(rx) // 3), len(rx)) if pos[j] != pos[j - 1])
    _rewrite(d / "frames.blf", tmp_path / "cut.blf", lambda i, m: None if i == gone else m)
    assert not replay(tmp_path / "cut.blf", qpsafe.load_config(CONFIG)).ok


def test_replay_in_qp_mode_re_runs_the_qp_tick_the_node_ran(tmp_path, monkeypatch):
    """run.json beside the log names the node's QP tick; replay-can re-runs that one (the compiled and
    the Python tick differ in the last bits), and refuses on one line when it cannot run it here."""
    import json

    from qpsafe import native
    from qpsafe.errors import ConfigError
    node = _run(tmp_path, "qp", 0.8)
    run = json.loads((tmp_path / "run.json").read_text())
    ran = "native" if node.ctx.controller.native is not None else "python"
    assert run == {"mode": "qp", "rate_hz": 50.0, "qp_engine": ran, "paper_engine": ran}
    r = replay(tmp_path / "frames.blf", qpsafe.load_config(CONFIG))
    assert r.mode == "qp" and r.ok, r.mismatches[:3]
    assert r.ticks == node.stats.ticks and "qp" in r.path and r.engine == ran
    if ran == "native":
        monkeypatch.setenv("QPSAFE_NATIVE", "0")      # a machine without the compiled tick
        with pytest.raises(ConfigError, match="native QP tick, which cannot run here"):
            replay(tmp_path / "frames.blf", qpsafe.load_config(CONFIG))
        monkeypatch.delenv("QPSAFE_NATIVE")
    # a run made on the Python tick is re-run on it, whatever the set-up's engine picks
    (tmp_path / "run.json").write_text(json.dumps({**run, "qp_engine": "python"}))
    r = replay(tmp_path / "frames.blf", qpsafe.load_config(CONFIG))
    assert r.engine == "python"
    (tmp_path / "run.json").write_text("{not json")
    with pytest.raises(ConfigError, match="run.json: not the node's run record"):
        replay(tmp_path / "frames.blf", qpsafe.load_config(CONFIG))


def test_read_log_groups_ticks(paper_run):
    d, node = paper_run
    ticks = read_log(d / "frames.blf")
    assert len(ticks) == node.stats.ticks
    assert all(t.sent[0][0] == "ArmCommand" and t.sent[-1][0] == "Status" for t in ticks)


def test_replay_can_refuses_a_missing_log_on_one_line(tmp_path, capsys):
    assert main(["replay-can", str(tmp_path / "none.blf"), "--config", CONFIG]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no such CAN log" in err[0]
