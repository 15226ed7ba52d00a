"""The MUD front end: VulcanX's UDP commands in, the node's Intent out on the bus, percepts back (docs/deploy.md, MUD).

Like VulcanX it is a bridge, and the node is unchanged: each valid ACTUATE_MPL command becomes one
``Intent`` or ``JointIntent`` frame (the node's DBC message, with its own rolling Counter and E2E CRC, sent through
:class:`~qpsafe.deploy.siminput.Sender`), and the node's ``ArmPercepts`` frames become MUD percepts
(msgId 200) sent to the host at the host rate, with a heartbeat (msgId 203) at 1 Hz.

Three threads, none of them the node's: one drains the UDP socket (decode, count, keep the latest
valid command: a flood costs only this thread), one reads the bus (the latest ArmPercepts and the
node's Status), and :meth:`MudBridge.run` forwards the latest command — at most one Intent per half
node period, so a flood of datagrams never becomes a flood of frames for the node's tick — and sends
percepts and heartbeats. A command is forwarded once: when the host falls silent, no Intent comes
and the node's own ``intent_timeout`` holds the arm still.

Joint commands become ``JointIntent`` frames (joint positions through eq. 7 at the latest percept ``q``,
:func:`intent_of`): the node's filter takes them as joint-space intents.
"""

from __future__ import annotations

import ipaddress
import logging
import math
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, NamedTuple

import can
import numpy as np

from ..config import Config
from ..laws.resolved_rate import velocity_toward
from .mud import (BYTE_ORDERS, COMMAND_PORT, HOST_RATE, PERCEPT_PORT, ByteOrder, Command, EndpointVelocity, Heartbeat, JointPositions, JointVelocities,
                  Malformed, decode_command, encode_heartbeat, encode_percepts)
from .protocol import Decoded, Protocol, counter_check, joint_vector
from .siminput import Sender

log = logging.getLogger("qpsafe.deploy.mud")

HEARTBEAT_PERIOD = 1.0       # s
PERCEPT_STALE = 0.25         # s: no ArmPercepts for this long → no MUD percepts sent (the host sees the arm gone)
F32_MAX = float(np.finfo(np.float32).max)   # the Intent's signals are float32
RECV_BUFFER = 1 << 16
BATCH, BATCH_WINDOW, YIELD = 32, 0.01, 0.001   # 32 datagrams within 10 ms: sleep 1 ms (the GIL to the node)        # a whole datagram, however large, is read (and dropped as oversize)


def ipv4_address(host: str) -> str:
    """An IPv4 address literal (the front end resolves no names)."""
    try:
        return str(ipaddress.IPv4Address(host))
    except ValueError:
        raise ValueError(f"not an IPv4 address: {host!r}") from None


@dataclass(frozen=True)
class MudSettings:
    """Where the front end listens and sends; the percepts' byte order."""
    host: str = "127.0.0.1"
    port: int = COMMAND_PORT                # 0: the OS picks one (MudBridge.address says which)
    percept_host: str = "127.0.0.1"
    percept_port: int = PERCEPT_PORT
    percept_rate: float = HOST_RATE
    byte_order: ByteOrder = "big"

    def __post_init__(self) -> None:
        ipv4_address(self.host), ipv4_address(self.percept_host)
        if not 0 <= self.port <= 65535 or not 1 <= self.percept_port <= 65535:
            raise ValueError("ports are 0-65535 (commands; 0: any) and 1-65535 (percepts)")
        if not (math.isfinite(self.percept_rate) and 0 < self.percept_rate <= 1000):
            raise ValueError(f"percept rate must be in (0, 1000] Hz, got {self.percept_rate!r}")
        if self.byte_order not in BYTE_ORDERS:
            raise ValueError(f"byte order must be 'big' or 'little', got {self.byte_order!r}")


class IntentFrame(NamedTuple):
    """The node message one MUD command becomes: ``Intent`` (Vx, Vy, Vz m/s, Wx, Wy, Wz rad/s) or
    ``JointIntent`` (q̇*, rad/s, one per arm joint), with its values."""

    message: str
    values: np.ndarray


def intent_of(cmd: Command, q: np.ndarray | None, k_v: float) -> IntentFrame | None:
    """The node message for a MUD command; None when it cannot be formed.

    Endpoint velocity: an ``Intent``, linear and angular as sent (the node's filter uses both:
    issue 13 §2). Joint velocities q̇*: a ``JointIntent`` as sent. Joint positions q*, q̇*: q̇ =
    k_v (q* − q) + q̇* (eq. 7 in joint space at the latest percept q, k_v = controller.position_gain),
    a ``JointIntent``: the node's filter takes it as a joint-space intent (``step_joint``), so QP mode
    keeps the teleoperation's null-space motion. A position command before any percept, or any
    command whose values are not finite float32 numbers, gives None.
    """
    if isinstance(cmd, EndpointVelocity):
        out = IntentFrame("Intent", np.concatenate([cmd.linear, cmd.angular]))
    elif isinstance(cmd, JointVelocities):
        out = IntentFrame("JointIntent", np.asarray(cmd.qdot, dtype=float))
    elif isinstance(cmd, JointPositions):
        if q is None:
            return None
        with np.errstate(over="ignore", invalid="ignore"):
            out = IntentFrame("JointIntent", velocity_toward(cmd.q, q, k_v) + cmd.qdot)
    else:  # pragma: no cover - Command is a closed union
        raise TypeError(type(cmd).__name__)
    v = out.values
    return out if np.isfinite(v).all() and np.abs(v).max(initial=0.0) <= F32_MAX else None


@dataclass
class MudStats:
    """Counts of one run of the front end."""
    received: int = 0            # datagrams read
    valid: int = 0               # decoded commands
    dropped: dict[str, int] = field(default_factory=dict)    # Malformed reason → count
    superseded: int = 0          # valid commands replaced by a later one before forwarding (latest wins)
    unformed: int = 0            # position commands with no percept yet, or values past float32
    intents: int = 0             # Intent and JointIntent frames sent
    percepts_in: int = 0         # ArmPercepts frames taken from the bus
    percepts_out: int = 0        # MUD percept datagrams sent
    heartbeats: int = 0
    send_errors: int = 0

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    def line(self) -> str:
        return (f"MUD: {self.received} datagrams, {self.valid} valid commands, {self.dropped_total} dropped "
                f"{dict(sorted(self.dropped.items()))}, {self.superseded} superseded, {self.unformed} not formed; "
                f"{self.intents} Intent frames; {self.percepts_out} percepts and {self.heartbeats} heartbeats sent")


@dataclass(frozen=True)
class _Latest:
    cmd: Command
    seq: int


class MudBridge:
    """The front end on a python-can bus: ``MudBridge(cfg, bus, settings).run(stop)``.

    The UDP sockets are bound in the constructor (OSError when the port is taken); ``address`` is
    the bound (host, port). The bus passed in stays the caller's to shut.
    """

    def __init__(self, cfg: Config, bus: can.BusABC, settings: MudSettings = MudSettings(), *,
                 clock: Callable[[], float] = time.monotonic):
        self.cfg, self.bus, self.settings = cfg, bus, settings
        self.k_v = cfg.controller.position_gain
        self.min_interval = 0.5 / cfg.controller.rate
        self.sender = Sender(bus)
        self.protocol: Protocol = self.sender.protocol
        self.stats = MudStats()
        self._clock = clock
        self._latest: _Latest | None = None
        self._seq = 0
        self._new = threading.Event()
        self._q: np.ndarray | None = None
        self._percept: tuple[np.ndarray, np.ndarray, float] | None = None    # q, q̇, receive time
        self._node = (0, 0, 0)                                               # state, fault, tick (Status)
        self._counters: dict[int, int] = {}
        self._last_log: dict[str, float] = {}
        self.rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            self.rx.bind((settings.host, settings.port))
            self.rx.settimeout(0.05)
            self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        except OSError:
            self.rx.close()
            raise
        self.address: tuple[str, int] = self.rx.getsockname()[:2]

    # -- UDP in ------------------------------------------------------------------------------
    def _drop(self, why: Malformed, addr: object) -> None:
        key = why.name.lower()
        self.stats.dropped[key] = self.stats.dropped.get(key, 0) + 1
        now = self._clock()
        if now - self._last_log.get(key, -math.inf) >= 1.0:     # a flood gets one line a second per reason
            self._last_log[key] = now
            log.warning("dropped MUD datagram from %s: %s (%d so far)", addr, key, self.stats.dropped[key])

    def take(self, data: bytes, addr: object = "?") -> Command | Malformed:
        """Decode one datagram and keep it as the latest command if valid (the UDP thread's step)."""
        self.stats.received += 1
        res = decode_command(data)
        if isinstance(res, Malformed):
            self._drop(res, addr)
            return res
        self.stats.valid += 1
        self._seq += 1
        self._latest = _Latest(res, self._seq)
        self._new.set()
        return res

    def _udp_loop(self, stop: threading.Event) -> None:
        """Drain the socket. Under a flood it hands the GIL over after every BATCH datagrams (a 1 ms
        sleep): otherwise the node's threads could wait a whole switch interval (5 ms) for it at each
        of their own blocking calls. Datagrams past the kernel's buffer are dropped by the kernel."""
        buf = bytearray(RECV_BUFFER)
        view = memoryview(buf)
        batch, t_batch = 0, self._clock()
        while not stop.is_set():
            batch += 1
            if batch >= BATCH:
                if self._clock() - t_batch < BATCH_WINDOW:
                    time.sleep(YIELD)
                batch, t_batch = 0, self._clock()
            try:
                n, addr = self.rx.recvfrom_into(buf)
            except socket.timeout:
                continue
            except OSError as exc:
                if stop.is_set():
                    break
                log.warning("MUD receive error: %s", exc)
                time.sleep(0.01)
                continue
            try:
                self.take(bytes(view[:n]), addr)
            except Exception as exc:  # noqa: BLE001 - a datagram never ends the front end
                log.error("MUD datagram handling raised %s: %s", type(exc).__name__, exc)

    # -- the bus -----------------------------------------------------------------------------
    def _bus_loop(self, stop: threading.Event) -> None:
        percepts, status = self.protocol.id["ArmPercepts"], self.protocol.id["Status"]
        jump = self.cfg.node.max_counter_jump
        while not stop.is_set():
            try:
                msg = self.bus.recv(timeout=0.05)
            except Exception as exc:  # noqa: BLE001 - keep listening
                log.warning("MUD bridge: bus receive error %s", exc)
                time.sleep(0.01)
                continue
            if msg is None or msg.is_error_frame or msg.arbitration_id not in (percepts, status):
                continue
            res = self.protocol.check(msg.arbitration_id, bytes(msg.data))
            if not isinstance(res, Decoded):
                continue
            why = counter_check(self._counters.get(msg.arbitration_id), res.counter, jump)
            self._counters[msg.arbitration_id] = res.counter
            if why is not None:
                continue
            if msg.arbitration_id == percepts:
                q = joint_vector(res.signals, "Position")
                self._q = q
                self._percept = (q, joint_vector(res.signals, "Velocity"), self._clock())
                self.stats.percepts_in += 1
            else:
                s = res.signals
                self._node = (int(s["State"]), int(s["Fault"]), int(s["Tick"]))

    def forward(self, latest: _Latest) -> bool:
        """Send the Intent or JointIntent of one command; False when it cannot be formed (counted)."""
        f = intent_of(latest.cmd, self._q, self.k_v)
        if f is None:
            self.stats.unformed += 1
            return False
        names = ("Vx", "Vy", "Vz", "Wx", "Wy", "Wz") if f.message == "Intent" else \
            tuple(f"Velocity{i + 1}" for i in range(len(f.values)))
        try:
            self.sender.send(f.message, {n: float(x) for n, x in zip(names, f.values.astype(np.float32))})
            self.stats.intents += 1
        except (can.CanError, ValueError) as exc:     # ValueError: outside float32 (cantools strict)
            self.stats.send_errors += 1
            log.warning("MUD bridge: %s not sent: %s", f.message, exc)
            return False
        return True

    def _send_udp(self, data: bytes) -> bool:
        try:
            self.tx.sendto(data, (self.settings.percept_host, self.settings.percept_port))
            return True
        except OSError as exc:
            self.stats.send_errors += 1
            if self.stats.send_errors == 1:
                log.warning("MUD percepts not sent: %s", exc)
            return False

    def run(self, stop: threading.Event) -> MudStats:
        """Forward commands, send percepts and heartbeats until ``stop`` is set; close the sockets."""
        halt = threading.Event()          # ends the two helper threads (the caller's stop is not ours to set)
        threads = [threading.Thread(target=self._udp_loop, args=(halt,), name="qpsafe-mud-udp", daemon=True),
                   threading.Thread(target=self._bus_loop, args=(halt,), name="qpsafe-mud-bus", daemon=True)]
        for t in threads:
            t.start()
        s = self.settings
        period = 1.0 / s.percept_rate
        now = self._clock()
        next_percept, next_hb, last_sent, sent_seq = now, now, -math.inf, 0
        try:
            while not stop.is_set():
                now = self._clock()
                due = min(next_percept, next_hb)
                if self._new.is_set() and now >= last_sent + self.min_interval:
                    self._new.clear()
                    latest = self._latest
                    if latest is not None and latest.seq != sent_seq:
                        self.stats.superseded += latest.seq - sent_seq - 1    # valid ones never forwarded
                        sent_seq = latest.seq
                        self.forward(latest)
                        last_sent = now
                    continue
                if self._new.is_set():                # rate-limited: sleep to the next slot or the next send
                    time.sleep(max(0.0, min(last_sent + self.min_interval, due) - now))
                else:
                    self._new.wait(max(0.0, min(due - now, 0.05)))
                now = self._clock()
                if now >= next_percept:
                    p = self._percept
                    if p is not None and now - p[2] <= PERCEPT_STALE:
                        if self._send_udp(encode_percepts(p[0], p[1], byte_order=s.byte_order)):
                            self.stats.percepts_out += 1
                    next_percept = max(next_percept + period, now - period)   # no burst after a stall
                if now >= next_hb:
                    state, fault, tick = self._node
                    hb = Heartbeat(state=state, fault=fault, bus_voltage=0.0, tick=tick,
                                   commands=self.stats.intents, dropped=self.stats.dropped_total)
                    if self._send_udp(encode_heartbeat(hb, s.byte_order)):
                        self.stats.heartbeats += 1
                    next_hb = max(next_hb + HEARTBEAT_PERIOD, now - HEARTBEAT_PERIOD)
        finally:
            halt.set()
            for t in threads:
                t.join(timeout=1.0)
            self.close()
        return self.stats

    def close(self) -> None:
        for sock in (self.rx, self.tx):
            try:
                sock.close()
            except OSError:
                pass
