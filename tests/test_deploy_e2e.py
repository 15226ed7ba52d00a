"""The node in real time on python-can's virtual bus (CAN FD) with the sim arm and scripted inputs.

Each test runs the node for about a second at the seated set-up's 50 Hz. Assertions are about the
order of events in the node's own record (which tick consumed what), not about wall-clock timing.
"""

from __future__ import annotations

import threading
import time
import uuid

import can
import numpy as np
import pytest

import qpsafe
from qpsafe.deploy.node import Node
from qpsafe.deploy.protocol import Drop, Fault, NodeState, Protocol, frame_crc
from qpsafe.deploy.simarm import SimArm
from qpsafe.deploy.siminput import Sender
from qpsafe.report import clearances

UP = (0.0, 0.0, 0.0625)
ZERO = (0.0, 0.0, 0.0)


def vbus(channel: str) -> can.BusABC:
    return can.Bus(interface="virtual", channel=channel, fd=True)


@pytest.fixture(scope="module")
def cfg():
    return qpsafe.load_config("configs/seated.toml")


class Rig:
    """Node, sim arm and an input device on one virtual channel, each on its own bus object."""

    def __init__(self, cfg, tmp_path, node_bus=None, bus_factory=None, mode=None, plant="kinematic",
                 reopen_interval=0.05):
        self.channel = f"qpsafe-test-{uuid.uuid4().hex}"
        self.cfg = cfg
        self.buses = []
        self.node_bus = node_bus(self.channel) if node_bus else self._bus()
        self.node = Node(cfg, self.node_bus, mode=mode, log_dir=tmp_path / "log",
                         bus_factory=(lambda: bus_factory(self.channel)) if bus_factory else None,
                         reopen_interval=reopen_interval)
        self.node.keep_outputs = True
        self.arm = SimArm(cfg, self._bus(), plant_kind=plant)
        self.input = Sender(self._bus())
        self.stop = threading.Event()
        self.threads = [threading.Thread(target=self.node.run, args=(self.stop,), daemon=True),
                        threading.Thread(target=self.arm.run, args=(self.stop,), daemon=True)]

    def _bus(self):
        b = vbus(self.channel)
        self.buses.append(b)
        return b

    def __enter__(self):
        for t in self.threads:
            t.start()
        return self

    def play(self, seconds: float, v=UP, rate=50.0):
        """Send Intent frames at ``rate`` for ``seconds`` (v None: send nothing, wait)."""
        t0, k = time.monotonic(), 0
        while (t := time.monotonic() - t0) < seconds:
            if v is not None:
                self.input.intent(v)
            k += 1
            time.sleep(max(0.0, k / rate - t))

    def __exit__(self, *exc):
        self.stop.set()
        for t in self.threads:
            t.join(timeout=2.0)
        for b in self.buses:
            b.shutdown()
        if self.node_bus not in self.buses:
            self.node_bus.shutdown()

    # the node's own record
    @property
    def outs(self):
        return self.node.outputs

    def first(self, text: str, after: int = 0) -> int:
        return next(k for k, o in enumerate(self.outs) if k >= after and any(text in e for e in o.events))

    def states(self) -> list[NodeState]:
        return [NodeState(self.node.ctx.protocol.check(0x200, o.frames[-1][1]).signals["State"]) for o in self.outs]


def moving(out) -> bool:
    return bool(np.any(out.qdot != 0))


def test_smoke_real_time_hand_stays_out_logs_readable(cfg, tmp_path):
    with Rig(cfg, tmp_path) as r:
        r.play(1.0, (0.0, 0.08, 0.0))             # toward the head's side
    st = r.node.stats
    assert 20 <= st.ticks <= 60 and not st.dropped and st.bus_errors == 0   # 50 Hz for 1 s (a loaded CI host skips some)
    assert sum(moving(o) for o in r.outs) > st.ticks // 2
    assert r.node.state.node_state in (NodeState.RUNNING, NodeState.HOLDING)
    p = np.array([r.arm.arm.endpoint(q) for q in r.arm.history])
    assert np.linalg.norm(p[-1] - p[0]) > 0.02   # the arm moved
    assert min(c.min() for c in clearances(cfg, p).values()) >= 0
    frames = list(can.LogReader(str(tmp_path / "log" / "frames.blf")))
    proto = Protocol()
    sent = [m for m in frames if not m.is_rx]
    assert sum(m.arbitration_id == proto.id["Status"] for m in sent) == st.ticks
    assert sum(m.arbitration_id == proto.id["ArmCommand"] for m in sent) == st.ticks
    assert sum(m.arbitration_id == proto.id["Heartbeat"] for m in sent) == (st.ticks + 4) // 5
    assert any(m.is_rx and m.arbitration_id == proto.id["ArmPercepts"] for m in frames)
    assert all(m.is_fd for m in frames)
    rows = (tmp_path / "log" / "ticks.csv").read_text().splitlines()
    assert len(rows) == st.ticks + 1 and rows[0].startswith("tick,t,lateness_us,state")
    assert "lateness p50" in (tmp_path / "log" / "node.log").read_text()


def test_estop_zero_from_the_next_tick_until_released_and_a_zero_intent(cfg, tmp_path):
    with Rig(cfg, tmp_path) as r:
        r.play(0.3)
        r.input.estop(True)
        r.play(0.3)                               # still pushing: must stay zero
        r.input.estop(False)
        r.play(0.2)                               # released, but no zero intent: still zero
        r.input.intent(ZERO)
        r.play(0.3)
    k_on, k_off, k_arm = r.first("e-stop engaged"), r.first("e-stop released"), r.first("re-armed")
    assert moving(r.outs[k_on - 1])
    assert k_on < k_off < k_arm
    assert not any(moving(o) for o in r.outs[k_on:k_arm])   # zero from the tick that consumed it
    assert all(o.frames and r.node.ctx.protocol.check(0x200, o.frames[-1][1]).signals["State"]
               in (NodeState.ESTOP, NodeState.REARM) for o in r.outs[k_on:k_arm])
    assert any(moving(o) for o in r.outs[k_arm + 1:])


def test_stale_intent_holds_still_vanished_device_too(cfg, tmp_path):
    with Rig(cfg, tmp_path) as r:
        r.play(0.4)
        r.play(0.5, v=None)                       # the input device vanishes
        q_still = r.arm.q.copy()
        r.play(0.2, v=None)
        q_after = r.arm.q.copy()
    states = r.states()
    k_hold = max(k for k in range(1, len(states)) if states[k] is NodeState.HOLDING
                 and states[k - 1] is not NodeState.HOLDING)          # the final hold (a loaded host may add others)
    assert len(states) - k_hold >= 10
    assert all(not moving(o) for o in r.outs[k_hold:])
    assert all(np.array_equal(o.v_des, ZERO) for o in r.outs[k_hold:])
    assert r.node.state.fault is Fault.NONE and r.node.state.node_state is NodeState.HOLDING
    assert np.array_equal(q_still, q_after)


def test_stale_percepts_zero_command_and_a_fault(cfg, tmp_path):
    with Rig(cfg, tmp_path) as r:
        r.play(0.3)
        k_mute = len(r.outs)
        r.arm.send_percepts.clear()               # the arm's sensors go mute
        r.play(0.3)
        faulted = r.node.state.fault
        k_back = len(r.outs)
        r.arm.send_percepts.set()
        r.play(0.3)
    assert faulted is Fault.PERCEPT_TIMEOUT
    k = r.first("fault percept_timeout", after=k_mute)
    assert k <= k_mute + 3                         # two ticks without percepts (+1 for the frame in flight)
    assert not any(moving(o) for o in r.outs[k:k_back])
    assert all(s is NodeState.FAULT for s in r.states()[k:k_back])
    assert any(moving(o) for o in r.outs[k_back:])  # percepts back: commands again


def test_corrupted_and_replayed_frames_on_the_bus_are_dropped(cfg, tmp_path):
    proto = Protocol()
    with Rig(cfg, tmp_path) as r:
        r.play(0.2, ZERO)
        recorded = r.input.frame("Intent", {"Vz": 0.25})   # built, not sent yet (counter n)
        r.play(0.2, ZERO)                                   # the genuine sender moves on
        bad = bytearray(r.input.frame("Intent", {"Vz": 0.25}).data)
        bad[4] ^= 0x10
        r.input.bus.send(can.Message(arbitration_id=proto.id["Intent"], data=bytes(bad), is_fd=True,
                                     is_extended_id=False))
        r.input.bus.send(recorded)                          # an old frame, replayed
        nan = bytearray(r.input.frame("Intent", {}).data)
        nan[10:14] = b"\x00\x00\x80\x7f"                    # Vz = +inf, CRC re-sealed
        nan[0] = frame_crc(proto.id["Intent"], bytes(nan))
        r.input.bus.send(can.Message(arbitration_id=proto.id["Intent"], data=bytes(nan), is_fd=True,
                                     is_extended_id=False))
        r.play(0.3, ZERO)
    d = r.node.stats.dropped
    assert d.get("crc") == 1 and d.get("nonfinite") == 1 and d.get("counter_jump", 0) >= 1
    assert not any(moving(o) for o in r.outs)               # the fast intents were never used
    assert "dropped frame 0x120: crc" in (tmp_path / "log" / "node.log").read_text()


class FlakyBus(can.BusABC):
    """A virtual bus whose recv raises now and then (and send on every 7th call)."""

    def __init__(self, channel, fail_recv_every=25, fail_send_every=7, dead_after=None):
        self.inner = vbus(channel)
        self.n_recv = self.n_send = 0
        self.fail_recv_every, self.fail_send_every, self.dead_after = fail_recv_every, fail_send_every, dead_after
        self.t0 = time.monotonic()
        super().__init__(channel=channel)

    def _dead(self):
        return self.dead_after is not None and time.monotonic() - self.t0 > self.dead_after

    def _recv_internal(self, timeout):
        self.n_recv += 1
        if self._dead() or (self.fail_recv_every and self.n_recv % self.fail_recv_every == 0):
            raise can.CanOperationError("simulated receive failure (bus-off)")
        return self.inner.recv(timeout), False

    def send(self, msg, timeout=None):
        self.n_send += 1
        if self._dead() or (self.fail_send_every and self.n_send % self.fail_send_every == 0):
            raise can.CanOperationError("simulated send failure")
        self.inner.send(msg, timeout)

    def shutdown(self):
        self.inner.shutdown()
        super().shutdown()


def test_receive_and_send_exceptions_do_not_end_the_node(cfg, tmp_path):
    with Rig(cfg, tmp_path, node_bus=lambda ch: FlakyBus(ch)) as r:
        r.play(1.0)
    st = r.node.stats
    assert st.bus_errors >= 5 and st.send_errors >= 5
    assert st.reopens == 0                        # no factory: the same bus is tried again
    late = r.outs[-10:]
    assert sum(moving(o) for o in late) >= 7      # percepts still arrive after many receive failures
    assert "bus error on receive" in (tmp_path / "log" / "node.log").read_text()


def test_a_dead_bus_is_reopened(cfg, tmp_path):
    with Rig(cfg, tmp_path, node_bus=lambda ch: FlakyBus(ch, 0, 0, dead_after=0.3),
             bus_factory=lambda ch: vbus(ch)) as r:
        r.play(1.0)
    st = r.node.stats
    assert st.reopens >= 1 and st.bus_errors >= 1
    assert any(moving(o) for o in r.outs[-5:])
    assert "bus reopened" in (tmp_path / "log" / "node.log").read_text()


def test_the_mujoco_plant_as_the_arm(cfg, tmp_path):
    """The simulated MPL (qpsafe.sim: backlash, sensors) answers on the bus; the true hand stays out."""
    with Rig(cfg, tmp_path, plant="mujoco") as r:
        r.play(1.0, (0.0, 0.08, 0.0))
    assert r.node.state.node_state is NodeState.RUNNING and not r.node.stats.dropped
    assert sum(moving(o) for o in r.outs) > r.node.stats.ticks // 2
    true_p = np.array([r.arm.arm.endpoint(q) for q in r.arm.history])
    assert np.linalg.norm(true_p[-1] - true_p[0]) > 0.02
    assert min(c.min() for c in clearances(cfg, true_p).values()) >= 0
    assert not np.array_equal(r.arm.history[-1], r.node.state.q)    # percepts are the sensors', not the truth


def test_sim_arm_refuses_a_period_off_the_plant_timestep(capsys):
    from qpsafe.cli import main

    assert main(["sim-arm", "--config", "configs/seated.toml", "--interface", "virtual", "--channel",
                 f"qpsafe-test-{uuid.uuid4().hex}", "--plant", "mujoco", "--rate", "333", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "whole number of its timesteps" in err[0]


def test_a_bus_off_error_frame_reopens_the_bus(cfg, tmp_path):
    # (a reopen interval longer than the rest of the run: a second copy of the frame, however late, is
    # counted but cannot reopen the bus again)
    with Rig(cfg, tmp_path, bus_factory=lambda ch: vbus(ch), reopen_interval=2.0) as r:
        r.play(0.3)
        r.input.bus.send(can.Message(arbitration_id=0x40, is_error_frame=True, is_extended_id=False))
        r.play(0.5)
    st = r.node.stats
    # One frame sent; the node may receive it twice: python-can's virtual send loops over the channel's
    # queue list while the node's reopen appends its new bus's queue to it (seen on a loaded machine).
    # Each one received is counted once as a bus error and dropped once; the bus is reopened once.
    assert st.reopens == 1 and st.bus_errors == st.dropped["error_frame"] in (1, 2) and set(st.dropped) == {"error_frame"}
    assert moving(r.outs[-1])
    assert "bus error on bus-off" in (tmp_path / "log" / "node.log").read_text()


def test_the_gil_is_handed_over_within_a_tenth_of_a_period_while_the_node_runs(cfg, tmp_path):
    """CPython's default switch interval (5 ms) would let another thread of the process keep the GIL
    for a quarter of a 50 Hz period after the tick thread wakes: the node shortens it to dt/10 while
    it runs and gives the process its own back when it stops."""
    import sys
    before = sys.getswitchinterval()
    seen = []
    with Rig(cfg, tmp_path) as r:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.5:
            seen.append(sys.getswitchinterval())
            time.sleep(0.01)
    assert r.node.stats.ticks > 0
    assert min(seen) <= 0.1 / cfg.controller.rate + 1e-12
    assert sys.getswitchinterval() == before


def test_a_log_that_cannot_be_written_does_not_stop_the_commands(cfg, tmp_path, monkeypatch):
    """Writing the logs fails (a full disk) from the tenth tick on: every failure is counted, the first
    is logged once, and the node goes on commanding the arm (docs/deploy.md's fault table)."""
    from qpsafe.deploy import node as node_mod

    real, calls = node_mod._Logs.tick, []

    def full_disk(self, k, *a, **kw):
        calls.append(k)
        if len(calls) > 10:
            raise OSError(28, "No space left on device")
        return real(self, k, *a, **kw)

    monkeypatch.setattr(node_mod._Logs, "tick", full_disk)
    with Rig(cfg, tmp_path) as r:
        r.play(1.0)
    st = r.node.stats
    assert st.log_errors == len(calls) - 10 and st.log_errors >= 5
    assert sum(moving(o) for o in r.outs[-10:]) >= 7           # commands go on after the logs failed
    text = (tmp_path / "log" / "node.log").read_text()
    assert text.count("writing the logs failed: OSError") == 1
