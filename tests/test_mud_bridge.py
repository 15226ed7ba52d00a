"""The MUD front end (qpsafe/deploy/mudbridge.py) on 127.0.0.1 (ports the OS picks) and python-can's
virtual bus: commands become the node's Intent frames, percepts and heartbeats go out, malformed
datagrams are counted by reason, the latest valid command wins, a flood leaves the node ticking."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time
import uuid

import can
import numpy as np
import pytest

import qpsafe
from qpsafe.deploy import mud
from qpsafe.deploy.mudbridge import MudBridge, MudSettings, intent_of
from qpsafe.deploy.node import Node
from qpsafe.deploy.protocol import Decoded, Protocol, joint_signals
from qpsafe.deploy.simarm import SimArm
from qpsafe.deploy.siminput import Sender

PROTO = Protocol()


@pytest.fixture(scope="module")
def cfg():
    return qpsafe.load_config("configs/seated.toml")


def wait_for(pred, timeout=3.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.005)
    return bool(pred())


class Rig:
    """The front end on its own virtual channel, a bus listener, a percept sink and a UDP client."""

    def __init__(self, cfg, **settings):
        self.channel = f"qpsafe-mud-{uuid.uuid4().hex}"
        self.buses = [can.Bus(interface="virtual", channel=self.channel, fd=True) for _ in range(3)]
        self.sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sink.bind(("127.0.0.1", 0))
        self.sink.settimeout(0.05)
        s = MudSettings(port=0, percept_port=self.sink.getsockname()[1], **settings)
        self.bridge = MudBridge(cfg, self.buses[0], s)
        self.arm_side = Sender(self.buses[1])          # plays the arm: ArmPercepts
        self.listen = self.buses[2]
        self.client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.bridge.run, args=(self.stop,), daemon=True)
        self.intents: list[Decoded] = []
        self.udp: list[bytes] = []
        self.readers = [threading.Thread(target=self._read_bus, daemon=True),
                        threading.Thread(target=self._read_udp, daemon=True)]

    def _read_bus(self):
        while not self.stop.is_set():
            m = self.listen.recv(timeout=0.05)
            if m is not None and m.arbitration_id in (PROTO.id["Intent"], PROTO.id["JointIntent"]):
                self.intents.append(PROTO.check(m.arbitration_id, bytes(m.data)))

    def _read_udp(self):
        while not self.stop.is_set():
            try:
                self.udp.append(self.sink.recv(1 << 16))
            except (socket.timeout, OSError):
                continue

    def send(self, data: bytes):
        self.client.sendto(data, self.bridge.address)

    def percept(self, q):
        self.arm_side.send("ArmPercepts", {**joint_signals("Position", q), **joint_signals("Velocity", np.zeros(7))})

    def __enter__(self):
        self.thread.start()
        for t in self.readers:
            t.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(timeout=2.0)
        for t in self.readers:
            t.join(timeout=2.0)
        for b in self.buses:
            b.shutdown()
        self.sink.close()
        self.client.close()


def intent_vector(d: Decoded) -> np.ndarray:
    assert d.name == "Intent"
    return np.array([d.signals[k] for k in ("Vx", "Vy", "Vz", "Wx", "Wy", "Wz")])


def joint_intent(d: Decoded) -> np.ndarray:
    assert d.name == "JointIntent"
    return np.array([d.signals[f"Velocity{i + 1}"] for i in range(7)])


def test_listens_where_asked_and_refuses_a_taken_port(cfg):
    with Rig(cfg) as rig:
        host, port = rig.bridge.address
        assert host == "127.0.0.1" and port > 0
        with pytest.raises(OSError):
            MudBridge(cfg, rig.buses[1], MudSettings(port=port))


def test_settings_are_checked():
    for bad in ({"host": "localhost"}, {"port": 70000}, {"percept_port": 0}, {"percept_rate": 0.0},
                {"percept_rate": float("nan")}, {"byte_order": "middle"}):
        with pytest.raises(ValueError):
            MudSettings(**bad)


def test_endpoint_velocity_becomes_one_intent_with_counter_and_crc(cfg):
    with Rig(cfg) as rig:
        for k, sub in enumerate((0, 3, 5)):
            rig.send(mud.endpoint_velocity((0.05, -0.02, 0.01 * k), (0.1, 0.2, 0.3), sub_id=sub))
            assert wait_for(lambda: len(rig.intents) == k + 1)
            time.sleep(0.03)
        assert all(isinstance(d, Decoded) for d in rig.intents)       # E2E CRC checked by Protocol.check
        assert [d.counter for d in rig.intents] == [0, 1, 2]
        for k, d in enumerate(rig.intents):
            assert np.array_equal(intent_vector(d), np.float32([0.05, -0.02, 0.01 * k, 0.1, 0.2, 0.3]))
        time.sleep(0.1)
        assert len(rig.intents) == 3                                    # forwarded once: no repeats
        assert rig.bridge.stats.valid == 3 and rig.bridge.stats.intents == 3


def test_joint_commands_become_joint_intents_positions_after_a_percept(cfg):
    q = np.deg2rad([40.0, 0, 20, 100, 0, 0, 0]).astype(np.float32).astype(float)
    qd = np.array([0.1, -0.2, 0.05, 0.3, 0.0, 0.1, -0.1])
    target = q + np.deg2rad([5.0, 0, 0, -10, 0, 0, 0])
    with Rig(cfg) as rig:
        rig.send(mud.all_joints_pv(target))
        assert wait_for(lambda: rig.bridge.stats.unformed == 1)
        assert rig.intents == []                                        # a position, no percept yet: nothing formed
        time.sleep(0.03)
        rig.send(mud.arm_velocity(qd))                                  # a velocity needs no percept
        assert wait_for(lambda: len(rig.intents) == 1)
        assert np.array_equal(joint_intent(rig.intents[0]), np.float32(qd))
        rig.percept(q)
        assert wait_for(lambda: rig.bridge.stats.percepts_in == 1)
        time.sleep(0.03)
        rig.send(mud.all_joints_pv(target))
        assert wait_for(lambda: len(rig.intents) == 2)
        qdot = cfg.controller.position_gain * (np.float32(target) - q)      # eq. 7 in joint space
        assert np.array_equal(joint_intent(rig.intents[1]), qdot.astype(np.float32))


def test_intent_of_directly(cfg):
    q = np.deg2rad([40.0, 0, 20, 100, 0, 0, 0])
    ev = mud.decode_command(mud.endpoint_velocity((0.1, 0, 0), (0, 0, 0.5)))
    got = intent_of(ev, None, 2.0)
    assert got.message == "Intent" and np.array_equal(got.values, np.float32([0.1, 0, 0, 0, 0, 0.5]))
    jv = mud.decode_command(mud.arm_velocity(np.full(7, 0.25)))
    got = intent_of(jv, None, 2.0)
    assert got.message == "JointIntent" and np.array_equal(got.values, np.full(7, 0.25))
    huge = mud.decode_command(mud.all_joints_pv(np.full(7, 3e38)))
    assert intent_of(huge, q, 2.0) is None                       # k_v (q* − q) past float32: not formed
    pv = mud.decode_command(mud.all_joints_pv(q, np.full(7, 0.1)))
    assert intent_of(pv, None, 2.0) is None                      # a position needs the percept q
    q32 = q.astype(np.float32).astype(float)
    got = intent_of(pv, q32, 2.0)
    assert got.message == "JointIntent" and np.allclose(got.values, np.full(7, np.float32(0.1)), atol=1e-7)  # feed-forward only


MALFORMED = {
    "truncated": mud.endpoint_velocity((0.1, 0, 0))[:-2],
    "oversize": bytes(mud.MAX_FRAME + 1),
    "length": mud.endpoint_velocity((0.1, 0, 0)) + b"\x00",
    "checksum": mud.endpoint_velocity((0.1, 0, 0))[:-1] + b"\x00",
    "unknown_id": mud.frame(3, b""),
    "unknown_sub_id": mud.frame(5, bytes([2]) + bytes(24)),
    "nonfinite": mud.endpoint_velocity((float("nan"), 0, 0)),
    "bad_roc": mud.frame(5, bytes([7]) + bytes(28) + bytes([1, 0, 9]) + bytes(8)),
}


def test_every_malformed_class_is_dropped_counted_and_logged(cfg, caplog):
    with caplog.at_level("WARNING", logger="qpsafe.deploy.mud"), Rig(cfg) as rig:
        for reason, data in MALFORMED.items():
            for _ in range(3):
                rig.send(data)
        rig.send(b"")
        assert wait_for(lambda: rig.bridge.stats.received == 3 * len(MALFORMED) + 1)
        counts = dict(rig.bridge.stats.dropped)
        print("malformed datagrams dropped, by reason:", counts)
        assert counts == {**{r: 3 for r in MALFORMED}, "truncated": 4}
        assert rig.bridge.stats.valid == 0 and rig.intents == []
        rig.send(mud.endpoint_velocity((0.0, 0.03, 0.0)))             # still alive, still forwarding
        assert wait_for(lambda: len(rig.intents) == 1)
    logged = caplog.text
    assert all(reason in logged for reason in MALFORMED)


def test_latest_valid_command_wins_a_burst(cfg):
    with Rig(cfg) as rig:
        for k in range(300):
            rig.send(mud.endpoint_velocity((0.001 * (k % 7), 0, 0)))
            rig.send(MALFORMED["checksum"])
        rig.send(mud.endpoint_velocity((0.0, 0.0, 0.0425)))
        rig.send(MALFORMED["nonfinite"])                                  # a malformed last one changes nothing
        assert wait_for(lambda: rig.bridge.stats.received == 602)
        assert wait_for(lambda: bool(rig.intents) and intent_vector(rig.intents[-1])[2] == np.float32(0.0425))
        s = rig.bridge.stats
        assert s.valid == 301 and s.dropped == {"checksum": 300, "nonfinite": 1}
        assert s.intents + s.superseded == s.valid and len(rig.intents) == s.intents < s.valid


@pytest.mark.parametrize("order", ["big", "little"])
def test_percepts_at_the_host_rate_and_a_heartbeat(cfg, order):
    q = np.deg2rad([40.0, 0, 20, 100, 0, 0, 0])
    with Rig(cfg, byte_order=order) as rig:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.6:
            rig.percept(q)
            time.sleep(0.01)
        time.sleep(0.05)
    percepts = [mud.decode_percepts(d, order) for d in rig.udp if len(d) == mud.PERCEPT_BYTES]
    beats = [mud.decode_heartbeat(d, order) for d in rig.udp if len(d) == mud.HEARTBEAT_BYTES]
    assert len(percepts) + len(beats) == len(rig.udp)
    assert 10 <= len(percepts) <= 40                   # 50 Hz for 0.6 s
    assert np.array_equal(percepts[-1].positions[:7], np.float32(q)) and not percepts[-1].positions[7:].any()
    assert len(beats) == 1                            # 1 Hz: one at start


def test_no_percepts_sent_without_arm_percepts(cfg):
    with Rig(cfg) as rig:
        time.sleep(0.3)
    assert all(len(d) == mud.HEARTBEAT_BYTES for d in rig.udp) and rig.bridge.stats.percepts_out == 0


FLOOD = r"""
import socket, sys, time
port, n, rate = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
frames = [bytes.fromhex(h) for h in sys.argv[5:]]
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
t0 = time.monotonic()
for i in range(n):
    s.sendto(frames[i % len(frames)], ("127.0.0.1", port))
    if i % 10 == 9:
        w = t0 + (i + 1) / rate - time.monotonic()
        if w > 0:
            time.sleep(w)
time.sleep(0.05)
s.sendto(bytes.fromhex(sys.argv[4]), ("127.0.0.1", port))
"""


def test_flood_of_10000_datagrams_a_second_leaves_the_node_ticking(cfg):
    """A bounded flood (10 000 datagrams at 10 000/s from another process) while node and sim arm run:
    the node's lateness during it is measured and printed; the last valid frame is the node's intent."""
    channel = f"qpsafe-mud-flood-{uuid.uuid4().hex}"
    buses = [can.Bus(interface="virtual", channel=channel, fd=True) for _ in range(3)]
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    node = Node(cfg, buses[0])
    arm = SimArm(cfg, buses[1], keep_history=False)
    bridge = MudBridge(cfg, buses[2], MudSettings(port=0, percept_port=sink.getsockname()[1]))
    stop = threading.Event()
    threads = [threading.Thread(target=f, args=(stop,), daemon=True) for f in (node.run, arm.run, bridge.run)]
    t_start = time.monotonic()
    for t in threads:
        t.start()
    mix = [mud.endpoint_velocity((0.0, 0.0, 0.0))] + [MALFORMED[k] for k in sorted(MALFORMED)]
    final = mud.endpoint_velocity((0.0, -0.0125, 0.0))
    try:
        time.sleep(0.3)
        s0 = node.stats.lateness.snapshot()
        proc = subprocess.run([sys.executable, "-c", FLOOD, str(bridge.address[1]), "10000", "10000", final.hex()]
                              + [m.hex() for m in mix], timeout=60)
        assert proc.returncode == 0
        late = node.stats.lateness.since(s0)
        assert wait_for(lambda: node.state.intent is not None and node.state.intent[1] == np.float32(-0.0125), 1.0)
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=2.0)
        elapsed = time.monotonic() - t_start
        for b in buses:
            b.shutdown()
        sink.close()
    s = bridge.stats
    print(f"node lateness during the flood: p50 {late.p50 * 1e3:.2f} ms, max {late.max * 1e3:.2f} ms over "
          f"{late.n} ticks; front end read {s.received}, dropped {s.dropped}, forwarded {s.intents}")
    assert late.n >= 25                         # the node kept ticking through ~1 s of flood at 50 Hz
    assert s.received <= 10001 and s.valid + s.dropped_total == s.received
    # at most one Intent per half node period reached the bus, over the whole run (a loaded host
    # skips node deadlines, so the bound is on the run's wall time, not on the ticks that ran)
    assert s.intents <= 2.0 * cfg.controller.rate * elapsed + 2
    assert set(s.dropped) <= set(MALFORMED)
