"""``qpsafe mud-bench``: the latency from a MUD frame to the ArmCommand it causes, and the node's tick
lateness with and without a flood of MUD datagrams (docs/deploy.md, MUD). Figures are printed, never
asserted.

One process runs the node, the kinematic sim arm and the MUD front end on an in-process virtual bus
(CAN FD); a watcher on the same channel time-stamps Intent and ArmCommand frames. A latency sample:
the arm held still by zero commands, one non-zero endpoint-velocity frame is sent at t0 (and re-sent
at the host rate until answered); the first Intent and the first non-zero ArmCommand after t0 end it.
The flood comes from a separate process (as a real host would), 127.0.0.1 only.
"""

from __future__ import annotations

import dataclasses
import random
import socket
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass

import can
import numpy as np

from ..config import load_config
from . import mud
from .durations import Snapshot, between
from .mudbridge import MudBridge, MudSettings, MudStats
from .node import Node
from .protocol import Decoded, Protocol, joint_vector
from .simarm import SimArm

_FLOOD = r"""
import socket, sys, time
host, port, rate, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
frames = [bytes.fromhex(h) for h in sys.argv[6:]]
final = bytes.fromhex(sys.argv[5])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
n, t0, i = int(rate * seconds), time.monotonic(), 0
batch = max(1, int(rate / 1000))
while i < n:
    for _ in range(min(batch, n - i)):
        s.sendto(frames[i % len(frames)], (host, port)); i += 1
    wait = t0 + i / rate - time.monotonic()
    if wait > 0:
        time.sleep(wait)
time.sleep(0.05)
s.sendto(final, (host, port))
print(i + 1, time.monotonic() - t0)
"""


@dataclass(frozen=True)
class Percentiles:
    p50: float
    p99: float
    max: float
    n: int

    @classmethod
    def of(cls, x) -> "Percentiles":
        a = np.asarray(x, dtype=float)
        if a.size == 0:
            return cls(float("nan"), float("nan"), float("nan"), 0)
        p50, p99 = np.percentile(a, [50, 99])
        return cls(float(p50), float(p99), float(a.max()), int(a.size))

    @classmethod
    def between(cls, a: Snapshot, b: Snapshot) -> "Percentiles":
        """The node's tick lateness between two snapshots of its bounded record (to 1 µs)."""
        s = between(a, b)
        return cls(s.p50, s.p99, s.max, s.n)

    def ms(self) -> str:
        return f"p50 {self.p50 * 1e3:.2f} ms, p99 {self.p99 * 1e3:.2f} ms, max {self.max * 1e3:.2f} ms ({self.n})"


@dataclass(frozen=True)
class MudBench:
    rate: float
    to_intent: Percentiles          # MUD datagram sent → Intent frame on the bus
    to_command: Percentiles         # MUD datagram sent → first ArmCommand that carries it
    lateness_quiet: Percentiles     # node tick lateness without flood
    lateness_flood: Percentiles     # during the flood
    missed_quiet: int
    missed_flood: int
    flood_sent: int
    flood_seconds: float
    stats: MudStats
    latest_wins: bool               # after the flood the node's intent is the flood's last (valid) frame
    samples: tuple[tuple[float, float], ...] = ()   # (to Intent, to ArmCommand) of each sample, s


class _Watch:
    """Time-stamps Intent frames and the non-zero-ness of ArmCommand frames on the channel."""

    def __init__(self, bus: can.BusABC):
        self.bus, self.proto = bus, Protocol()
        self.intents: list[float] = []
        self.commands: list[tuple[float, bool]] = []
        self.lock = threading.Lock()

    def run(self, stop: threading.Event) -> None:
        cmd_id, intent_id = self.proto.id["ArmCommand"], self.proto.id["Intent"]
        while not stop.is_set():
            msg = self.bus.recv(timeout=0.05)
            if msg is None:
                continue
            t = time.monotonic()
            if msg.arbitration_id == intent_id:
                with self.lock:
                    self.intents.append(t)
            elif msg.arbitration_id == cmd_id:
                res = self.proto.check(msg.arbitration_id, bytes(msg.data))
                if isinstance(res, Decoded):
                    with self.lock:
                        self.commands.append((t, bool(joint_vector(res.signals, "Velocity").any())))

    def first_intent(self, t0: float) -> float | None:
        with self.lock:
            return next((t for t in self.intents if t >= t0), None)

    def first_command(self, t0: float, moving: bool) -> float | None:
        with self.lock:
            return next((t for t, m in self.commands if t >= t0 and m == moving), None)


def run_bench(config: str = "seated", *, rate: float | None = None, samples: int = 50, flood: int = 10000,
              flood_seconds: float = 2.0) -> MudBench:
    cfg = load_config(config)
    if rate is not None:
        cfg = dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, rate=rate))
    channel = f"qpsafe-mud-bench-{uuid.uuid4().hex}"
    buses = [can.Bus(interface="virtual", channel=channel, fd=True) for _ in range(4)]
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.settimeout(0.05)
    node = Node(cfg, buses[0])
    arm = SimArm(cfg, buses[1], keep_history=False)
    bridge = MudBridge(cfg, buses[2], MudSettings(port=0, percept_port=sink.getsockname()[1]))
    watch = _Watch(buses[3])
    stop = threading.Event()

    def drain() -> None:
        while not stop.is_set():
            try:
                sink.recv(1 << 16)
            except (socket.timeout, OSError):
                continue

    threads = [threading.Thread(target=f, args=(stop,), daemon=True) for f in (node.run, arm.run, bridge.run, watch.run)]
    threads.append(threading.Thread(target=drain, daemon=True))
    for t in threads:
        t.start()
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    addr = bridge.address
    period = 1.0 / cfg.controller.rate
    host_dt = 1.0 / 50.0
    zero = mud.endpoint_velocity((0.0, 0.0, 0.0))

    def hold(seconds: float, frame: bytes = zero) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            client.sendto(frame, addr)
            time.sleep(host_dt)

    def until(moving: bool, frame: bytes, t0: float, timeout: float = 1.0) -> float | None:
        end = t0 + timeout
        next_send = t0
        while time.monotonic() < end:
            t = watch.first_command(t0, moving)
            if t is not None:
                return t
            if time.monotonic() >= next_send:
                client.sendto(frame, addr)
                next_send += host_dt
            time.sleep(0.0005)
        return None

    to_intent, to_command = [], []
    rng = random.Random(0)
    try:
        hold(0.5)
        for i in range(samples):
            v = 0.02 if i % 2 == 0 else -0.02
            go = mud.endpoint_velocity((v, 0.0, 0.0))
            t0 = time.monotonic()
            t1 = until(True, go, t0)
            ti = watch.first_intent(t0)
            if t1 is not None and ti is not None:
                to_command.append(t1 - t0)
                to_intent.append(ti - t0)
            until(False, zero, time.monotonic())
            time.sleep(rng.uniform(0.0, period) + 2 * host_dt)   # a random phase against the node's tick
        s0 = node.stats.lateness.snapshot()
        m0 = node.stats.missed
        hold(flood_seconds)
        s1, m1 = node.stats.lateness.snapshot(), node.stats.missed
        final = mud.endpoint_velocity((0.0, 0.0, 0.01))
        nan = bytearray(mud.endpoint_velocity((0.0, 0.0, 0.0)))
        nan[4:8] = np.array([np.nan], "<f4").tobytes()
        nan[-1] = mud.checksum(bytes(nan[:-1]))
        bad_sum = bytearray(zero)
        bad_sum[-1] ^= 0xFF
        mix = [zero, bytes(bad_sum), zero[:-3], mud.frame(3, b""), bytes(nan), bytes(mud.MAX_FRAME + 1), zero]
        proc = subprocess.run([sys.executable, "-c", _FLOOD, addr[0], str(addr[1]), str(flood), str(flood_seconds),
                               final.hex()] + [f.hex() for f in mix], capture_output=True, text=True, timeout=60)
        sent = int(proc.stdout.split()[0]) if proc.returncode == 0 and proc.stdout else 0
        s2, m2 = node.stats.lateness.snapshot(), node.stats.missed
        want = np.array([0.0, 0.0, np.float32(0.01), 0.0, 0.0, 0.0])
        end = time.monotonic() + 1.0          # the front end's backlog, then one node tick
        while not (wins := node.state.intent is not None and np.array_equal(node.state.intent, want)) \
                and time.monotonic() < end:
            time.sleep(0.005)
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=2.0)
        for b in buses:
            b.shutdown()
        client.close()
        sink.close()
    return MudBench(rate=cfg.controller.rate, to_intent=Percentiles.of(to_intent), to_command=Percentiles.of(to_command),
                    lateness_quiet=Percentiles.between(s0, s1), lateness_flood=Percentiles.between(s1, s2),
                    missed_quiet=m1 - m0, missed_flood=m2 - m1, flood_sent=sent, flood_seconds=flood_seconds,
                    stats=bridge.stats, latest_wins=bool(wins), samples=tuple(zip(to_intent, to_command)))


def print_bench(b: MudBench) -> None:
    print(f"node at {b.rate:g} Hz (period {1e3 / b.rate:.2f} ms), kinematic sim arm, virtual CAN FD bus, MUD on 127.0.0.1")
    print(f"MUD frame -> Intent on the bus:        {b.to_intent.ms()}")
    print(f"MUD frame -> the ArmCommand it causes: {b.to_command.ms()}")
    print(f"tick lateness, no flood:               {b.lateness_quiet.ms()}; deadlines skipped {b.missed_quiet}")
    print(f"tick lateness, flood:                  {b.lateness_flood.ms()}; deadlines skipped {b.missed_flood}")
    print(f"flood: {b.flood_sent} datagrams in {b.flood_seconds:g} s from another process; front end read "
          f"{b.stats.received} in all, dropped {dict(sorted(b.stats.dropped.items()))}")
    print(f"the flood's last valid frame is the node's intent: {'yes' if b.latest_wins else 'NO'}")
