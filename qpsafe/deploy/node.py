"""The CAN node: percepts and intent in, the safety controller's command out (docs/deploy.md).

The decision of one tick is :func:`node_tick`, a function of the node's state, the frames the tick
consumes and the set-up (plus the controller's own deterministic state): no clock inside. The
runner :class:`Node` only paces the loop, measures lateness, moves frames between the bus and
``node_tick`` and logs. So a logged run replays bit for bit (:mod:`qpsafe.deploy.replay`).

Per tick, in this order: check and use the frames received since the last tick (E2E check,
protocol.py); decide the state (e-stop > re-arm > percept timeout > start-up > intent timeout);
step the controller on the latest percepts and the intent (zero when stale); send ArmCommand,
Heartbeat (every ``heartbeat_every`` ticks, 10 Hz) and Status.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import queue
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping

import can
import numpy as np

from ..config import Config
from ..controller import SafetyController
from ..errors import ConfigError
from .durations import Durations, us
from .protocol import (N_JOINTS, PATHS, Drop, Fault, NodeState, Protocol, counter_check, joint_signals,
                       joint_vector, to_f32_toward_zero)

HEARTBEAT_RATE = 10.0       # Hz
STATS_WINDOW = 1000         # ticks of lateness behind Status's p50 and p99
CAN_ERR_BUSOFF = 0x40       # linux/can/error.h: the error class bit of a bus-off error frame
LATE_FRACTION = 0.5         # a tick that starts more than half a period after its deadline is late
RUN_FILE = "run.json"       # beside the logs: mode, rate and the QP tick that ran (replay-can re-runs the same)
SWITCH_FRACTION = 0.1       # while the node runs, a thread holding the GIL yields it within 1/10 of a period

log = logging.getLogger("qpsafe.deploy")


# -- the pure tick -----------------------------------------------------------------------------

@dataclass(frozen=True)
class Frame:
    """One received frame as the tick sees it."""
    arbitration_id: int
    data: bytes
    is_error_frame: bool = False


@dataclass(frozen=True)
class Timing:
    """What the runner measured; carried into Status, never used for a decision."""
    p50_us: int = 0
    p99_us: int = 0
    max_us: int = 0
    late_ticks: int = 0
    bus_errors: int = 0
    missed: int = 0          # deadlines skipped after an overrun (the runner re-bases its schedule)


@dataclass(frozen=True)
class TickInputs:
    frames: tuple[Frame, ...] = ()
    timing: Timing = Timing()


@dataclass(frozen=True)
class NodeParams:
    """The set-up's numbers for the node, in ticks (docs/deploy.md, Timeouts)."""
    mode: str
    dt: float
    percept_timeout: int      # ticks
    intent_timeout: int       # ticks
    max_counter_jump: int
    heartbeat_every: int      # ticks

    @classmethod
    def from_config(cls, cfg: Config, mode: str | None = None) -> "NodeParams":
        rate = cfg.controller.rate
        n = cfg.node
        return cls(mode=mode or cfg.controller.mode, dt=1.0 / rate, percept_timeout=n.percept_timeout,
                   intent_timeout=max(1, math.ceil(n.intent_timeout * rate - 1e-9)),
                   max_counter_jump=n.max_counter_jump,
                   heartbeat_every=max(1, round(rate / HEARTBEAT_RATE)))


@dataclass(frozen=True)
class State:
    """Everything the node remembers from one tick to the next (besides the controller's own state)."""
    tick: int = 0
    counters: Mapping[int, int] = field(default_factory=dict)   # last accepted Counter per arbitration ID
    q: np.ndarray | None = None          # latest valid ArmPercepts positions, rad
    percept_tick: int | None = None
    intent: np.ndarray | None = None     # latest valid intent: Intent (Vx..Vz m/s, Wx..Wz rad/s) or JointIntent (rad/s)
    intent_tick: int | None = None
    intent_kind: str = "endpoint"        # "endpoint" (Intent) or "joint" (JointIntent): the latest one is in force
    estop: bool = False                  # latched
    rearm: bool = False                  # released, waiting for a zero intent
    tx: Mapping[str, int] = field(default_factory=dict)         # next Counter per sent message
    dropped: int = 0
    node_state: NodeState = NodeState.STARTING
    fault: Fault = Fault.NONE


@dataclass(frozen=True)
class TickOutputs:
    frames: tuple[tuple[str, bytes], ...]     # (message, data) in send order: ArmCommand, [Heartbeat], Status
    qdot: np.ndarray                          # the command sent (float32 values), rad/s
    v_des: np.ndarray                         # the hand's linear intent given to the controller (zeros when none or joint)
    path: str                                 # PATHS; "none" when the controller was not asked
    drops: tuple[tuple[int, Drop], ...]       # (arbitration ID, reason) of each frame not used
    ignored: int                              # frames of IDs the node does not listen to
    events: tuple[str, ...]                   # state changes, e-stop steps, controller faults
    omega: np.ndarray = field(default_factory=lambda: np.zeros(3))   # the hand's angular intent, rad/s
    qdot_des: np.ndarray | None = None        # a joint-space intent given to the controller (step_joint), rad/s


@dataclass
class NodeContext:
    """The set-up side of a tick: protocol, parameters, the (deterministic) controller."""
    protocol: Protocol
    params: NodeParams
    controller: SafetyController

    @classmethod
    def build(cls, cfg: Config, mode: str | None = None) -> "NodeContext":
        ctl = SafetyController(cfg, mode=mode)
        if ctl.arm.nq != N_JOINTS:
            raise ConfigError(f"{cfg.path}: the CAN protocol carries {N_JOINTS} joints, the arm has {ctl.arm.nq}")
        return cls(Protocol(), NodeParams.from_config(cfg, ctl.mode), ctl)


def _sat(x: int, bits: int) -> int:
    return max(0, min(int(x), (1 << bits) - 1))


def node_tick(ctx: NodeContext, s: State, inp: TickInputs) -> tuple[State, TickOutputs]:
    """One tick of the node: the next state and the frames to send. No wall clock inside."""
    p, proto = ctx.params, ctx.protocol
    k = s.tick
    counters = dict(s.counters)
    q, pt, v, it, estop, rearm, kind = s.q, s.percept_tick, s.intent, s.intent_tick, s.estop, s.rearm, s.intent_kind
    drops: list[tuple[int, Drop]] = []
    events: list[str] = []
    ignored = 0
    for f in inp.frames:
        if f.is_error_frame:
            drops.append((f.arbitration_id, Drop.ERROR_FRAME))
            continue
        res = proto.check(f.arbitration_id, f.data)
        if res is None or (not isinstance(res, Drop) and res.name not in Protocol.INPUTS):
            ignored += 1          # another ID, or another sender's output: not for the node
            continue
        if isinstance(res, Drop):
            drops.append((f.arbitration_id, res))
            continue
        why = counter_check(counters.get(f.arbitration_id), res.counter, p.max_counter_jump)
        if why is not Drop.REPEATED:
            counters[f.arbitration_id] = res.counter   # a jump resynchronises (protocol.counter_check)
        if why is not None:
            drops.append((f.arbitration_id, why))
            continue
        sig = res.signals
        if res.name == "ArmPercepts":
            q, pt = joint_vector(sig, "Position"), k
        elif res.name in ("Intent", "JointIntent"):
            if res.name == "Intent":
                v, kind = np.array([sig[n] for n in ("Vx", "Vy", "Vz", "Wx", "Wy", "Wz")]), "endpoint"
            else:
                v, kind = joint_vector(sig, "Velocity"), "joint"
            it = k
            if rearm and not estop and not v.any():
                rearm = False
                events.append("re-armed: zero intent after the e-stop release")
        elif res.name == "EStop":
            if sig["Engaged"]:
                if not estop:
                    events.append("e-stop engaged: zero command, latched")
                estop, rearm = True, False
            elif estop:
                estop, rearm = False, True
                events.append("e-stop released: waiting for a zero intent to re-arm")

    percepts_fresh = pt is not None and k - pt < p.percept_timeout
    intent_fresh = it is not None and k - it < p.intent_timeout
    qdot = np.zeros(N_JOINTS)
    v_des, omega, qdot_des = np.zeros(3), np.zeros(3), None
    path, fault = "none", Fault.NONE
    if estop:
        state = NodeState.ESTOP
    elif rearm:
        state = NodeState.REARM
    elif pt is not None and not percepts_fresh:
        state, fault = NodeState.FAULT, Fault.PERCEPT_TIMEOUT
    elif pt is None or it is None:
        state = NodeState.STARTING
    else:
        state = NodeState.RUNNING if intent_fresh else NodeState.HOLDING
        if intent_fresh and kind == "joint":
            qdot_des = v
        elif intent_fresh:
            v_des, omega = v[:3], v[3:]  # type: ignore[index]
        try:
            if qdot_des is not None:      # teleoperation, scripts: the joint-space cost (issue 13 §3)
                qdot = np.asarray(ctx.controller.step_joint(q, qdot_des, p.dt), dtype=float)
            elif omega.any():             # a 6-DoF intent (issue 13 §2); a zero angular part is the 3-D tick
                qdot = np.asarray(ctx.controller.step(q, np.concatenate((v_des, omega)), p.dt), dtype=float)
            else:
                qdot = np.asarray(ctx.controller.step(q, v_des, p.dt), dtype=float)
            rec = ctx.controller.last
            path = rec.path if rec is not None else "stop"
            if path == "stop" or not np.isfinite(qdot).all():
                state, fault, path = NodeState.FAULT, Fault.CONTROLLER, "stop"
                qdot = np.zeros(N_JOINTS)
                if s.fault is not Fault.CONTROLLER:
                    events.append(f"controller stop: {rec.fault if rec is not None else 'no record'}")
        except Exception as exc:  # noqa: BLE001 - never let one tick end the node; zero command
            state, fault, path, qdot = NodeState.FAULT, Fault.INTERNAL, "stop", np.zeros(N_JOINTS)
            events.append(f"controller raised {type(exc).__name__}: {exc}")
    if state is not s.node_state or fault is not s.fault:
        events.append(f"state {s.node_state.name.lower()} -> {state.name.lower()}"
                      + (f" (fault {fault.name.lower()})" if fault else ""))

    cmd = to_f32_toward_zero(qdot)
    tx = dict(s.tx)

    def frame(name: str, signals: Mapping[str, float]) -> tuple[str, bytes]:
        c = tx.get(name, 0)
        tx[name] = (c + 1) & 0xFF
        return name, proto.encode(name, signals, c, strict=False)   # in range by construction (_sat, float32)

    dropped = s.dropped + len(drops)
    out = [frame("ArmCommand", joint_signals("Velocity", cmd))]
    if k % p.heartbeat_every == 0:
        out.append(frame("Heartbeat", {"State": int(state), "Fault": int(fault), "Tick": _sat(k, 32)}))
    t = inp.timing
    out.append(frame("Status", {
        "State": int(state), "Mode": 0 if p.mode == "paper" else 1, "Path": PATHS.index(path),
        "Fault": int(fault), "Tick": _sat(k, 32), "LatenessP50": _sat(t.p50_us, 16),
        "LatenessP99": _sat(t.p99_us, 16), "LatenessMax": _sat(t.max_us, 16), "LateTicks": _sat(t.late_ticks, 32),
        "Dropped": _sat(dropped, 32), "BusErrors": _sat(t.bus_errors, 16),
        "MissedDeadlines": _sat(t.missed, 32)}))
    new = State(tick=k + 1, counters=counters, q=q, percept_tick=pt, intent=v, intent_tick=it, intent_kind=kind,
                estop=estop, rearm=rearm, tx=tx, dropped=dropped, node_state=state, fault=fault)
    return new, TickOutputs(tuple(out), cmd.astype(np.float64), v_des, path, tuple(drops), ignored, tuple(events),
                            omega=omega, qdot_des=qdot_des)


# -- the runner --------------------------------------------------------------------------------

@dataclass
class NodeStats:
    """Counts of one run (also in Status and the log)."""
    ticks: int = 0
    late_ticks: int = 0
    missed: int = 0          # deadlines skipped: a tick ran more than a period late, the schedule moved on
    dropped: dict[str, int] = field(default_factory=dict)
    ignored: int = 0
    bus_errors: int = 0
    send_errors: int = 0
    reopens: int = 0
    log_errors: int = 0
    lateness: Durations = field(default_factory=lambda: Durations(STATS_WINDOW))   # seconds, every tick
    busy: Durations = field(default_factory=lambda: Durations(STATS_WINDOW))       # wake-up to frames sent and logged
    cpu: Durations = field(default_factory=lambda: Durations(STATS_WINDOW))        # the same, the tick thread's CPU time

    def cpu_us(self) -> tuple[int, int, int]:
        """(p50, p99, max) CPU time of one tick's work, microseconds (what a core of its own would take)."""
        return us(self.cpu.summary())

    def busy_us(self) -> tuple[int, int, int]:
        """(p50, p99, max) of the work of one tick, microseconds: the rate the node can sustain here."""
        return us(self.busy.summary())

    def lateness_us(self, recent: bool = False) -> tuple[int, int, int]:
        """(p50, p99, max) in microseconds: over the run (to 1 µs), or over the last STATS_WINDOW
        ticks (``recent``, exact); max over the run either way."""
        s = self.lateness.summary()
        return us(s, self.lateness.recent() if recent else None)


class Node:
    """The node on a python-can bus: ``Node(cfg, bus, mode=..., log_dir=...).run(stop_event)``.

    ``bus_factory`` (optional) builds a fresh bus: after a receive or send error the node shuts the
    bus down and opens a new one (at most every ``reopen_interval`` s). Without it errors are
    counted, logged and the same bus is tried again. The bus passed in stays the caller's to shut.
    """

    def __init__(self, cfg: Config, bus: can.BusABC, *, mode: str | None = None, log_dir: str | Path | None = None,
                 bus_factory: Callable[[], can.BusABC] | None = None, reopen_interval: float = 0.5,
                 clock: Callable[[], float] = time.monotonic):
        self.cfg = cfg
        self.ctx = NodeContext.build(cfg, mode)
        self.params = self.ctx.params
        self.state = State()
        self.stats = NodeStats()
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self._bus, self._own_bus = bus, False
        self._factory, self._reopen_interval = bus_factory, reopen_interval
        self._last_reopen = -math.inf
        self._bus_lock = threading.Lock()
        self._rx: queue.SimpleQueue[can.Message] = queue.SimpleQueue()
        self._clock = clock
        self.outputs: list[TickOutputs] = []   # kept only when keep_outputs (tests)
        self.keep_outputs = False

    @property
    def mode(self) -> str:
        return self.params.mode

    # bus faults: count, log, reopen
    def _bus_fault(self, where: str, exc: BaseException, count: bool = True) -> None:
        if count:
            self.stats.bus_errors += 1
        log.warning("bus error on %s: %s: %s", where, type(exc).__name__, exc)
        now = self._clock()
        if self._factory is None or now - self._last_reopen < self._reopen_interval:
            time.sleep(0.005)
            return
        with self._bus_lock:
            self._last_reopen = now
            old = self._bus
            try:
                if self._own_bus:
                    old.shutdown()
            except Exception as e:  # noqa: BLE001
                log.warning("bus shutdown failed: %s", e)
            try:
                self._bus, self._own_bus = self._factory(), True
                self.stats.reopens += 1
                log.warning("bus reopened (%d)", self.stats.reopens)
            except Exception as e:  # noqa: BLE001 - keep the old one and try again later
                log.warning("bus reopen failed: %s: %s", type(e).__name__, e)

    def _receive(self, stop: threading.Event) -> None:
        """Reception thread: never ends on an exception (python-can's Notifier would, #1643)."""
        while not stop.is_set():
            try:
                msg = self._bus.recv(timeout=0.01)
            except Exception as exc:  # noqa: BLE001 - any receive failure is a bus fault, not the end
                self._bus_fault("receive", exc)
                continue
            if msg is not None:
                self._rx.put(msg)
                if msg.is_error_frame:
                    self.stats.bus_errors += 1
                    if msg.arbitration_id & CAN_ERR_BUSOFF:   # SocketCAN's bus-off error class
                        self._bus_fault("bus-off", can.CanOperationError("bus-off error frame"), count=False)

    def _send(self, name: str, data: bytes) -> can.Message:
        msg = can.Message(arbitration_id=self.ctx.protocol.id[name], data=data, is_fd=True, bitrate_switch=True,
                          is_extended_id=False, is_rx=False, timestamp=time.time())
        try:
            self._bus.send(msg, timeout=0.005)
        except Exception as exc:  # noqa: BLE001
            self.stats.send_errors += 1
            self._bus_fault(f"send {name}", exc)
        return msg

    def run(self, stop: threading.Event, *, duration: float | None = None, ticks: int | None = None) -> NodeStats:
        """Tick at the set-up's rate until ``stop`` is set, ``duration`` seconds (wall clock) have passed
        or ``ticks`` ticks have run."""
        p = self.params
        rx_stop = threading.Event()
        rx = threading.Thread(target=self._receive, args=(rx_stop,), name="qpsafe-node-rx", daemon=True)
        logs = _Logs(self.log_dir, self) if self.log_dir is not None else None
        rx.start()
        log.info("node started: %s mode, %g Hz, percept_timeout %d ticks, intent_timeout %d ticks",
                 p.mode, 1 / p.dt, p.percept_timeout, p.intent_timeout)
        timing = Timing()
        # CPython hands the GIL to a waiting thread only every sys.getswitchinterval() (5 ms by
        # default): the tick thread, woken at its deadline, could wait that long for another thread
        # (reception, a simulated arm in the same process) to let go. Shorter while the node runs.
        switch = sys.getswitchinterval()
        sys.setswitchinterval(min(switch, SWITCH_FRACTION * p.dt))
        t0 = self._clock()
        end = math.inf if duration is None else t0 + duration
        last_late_log = -math.inf
        k = 0
        try:
            while not stop.is_set() and (ticks is None or k < ticks) and self._clock() < end:
                deadline = t0 + k * p.dt
                wait = deadline - self._clock()
                if wait > 0:
                    time.sleep(wait)
                woke, woke_cpu = self._clock(), time.thread_time()
                late = woke - deadline
                self.stats.lateness.append(late)
                if late > LATE_FRACTION * p.dt:   # every tick's lateness is in ticks.csv; node.log gets
                    self.stats.late_ticks += 1     # one line a second at most (logging costs ~1 ms a line)
                    missed = int(late // p.dt)
                    if missed:                     # whole periods lost: skip their deadlines, no burst of ticks
                        self.stats.missed += missed
                        t0 += missed * p.dt
                    if self._clock() - last_late_log >= 1.0:
                        log.warning("tick %d late by %.3f ms (%d late ticks, %d deadlines skipped so far)", k,
                                    late * 1e3, self.stats.late_ticks, self.stats.missed)
                        last_late_log = self._clock()
                msgs = []
                while True:
                    try:
                        msgs.append(self._rx.get_nowait())
                    except queue.Empty:
                        break
                frames = tuple(Frame(m.arbitration_id, bytes(m.data), m.is_error_frame) for m in msgs)
                if k % p.heartbeat_every == 0:
                    p50, p99, mx = self.stats.lateness_us(recent=True)
                    timing = Timing(p50, p99, mx, self.stats.late_ticks, self.stats.bus_errors, self.stats.missed)
                self.state, out = node_tick(self.ctx, self.state, TickInputs(frames, timing))
                sent = [self._send(name, data) for name, data in out.frames]
                self.stats.ticks += 1
                self.stats.ignored += out.ignored
                for fid, why in out.drops:
                    self.stats.dropped[why.name.lower()] = self.stats.dropped.get(why.name.lower(), 0) + 1
                    log.warning("tick %d: dropped frame 0x%03X: %s", k, fid, why.name.lower())
                for e in out.events:
                    log.warning("tick %d: %s", k, e)
                if logs is not None:
                    try:
                        logs.tick(k, deadline - t0, late, msgs, sent, out, self.state)
                    except Exception as exc:  # noqa: BLE001 - a full disk must not stop the arm's commands
                        self.stats.log_errors += 1
                        if self.stats.log_errors == 1:
                            log.error("tick %d: writing the logs failed: %s: %s", k, type(exc).__name__, exc)
                if self.keep_outputs:
                    self.outputs.append(out)
                self.stats.busy.append(self._clock() - woke)
                self.stats.cpu.append(time.thread_time() - woke_cpu)
                k += 1
        finally:
            sys.setswitchinterval(switch)
            rx_stop.set()
            rx.join(timeout=1.0)
            p50, p99, mx = self.stats.lateness_us()
            log.info("node stopped after %d ticks: lateness p50 %d us, p99 %d us, max %d us; late %d, deadlines "
                     "skipped %d; dropped %s; bus errors %d", self.stats.ticks, p50, p99, mx, self.stats.late_ticks,
                     self.stats.missed, self.stats.dropped, self.stats.bus_errors)
            if logs is not None:
                logs.close(self.stats)
            if self._own_bus:
                try:
                    self._bus.shutdown()
                except Exception:  # noqa: BLE001
                    pass
        return self.stats


class _Logs:
    """frames.blf (every frame in and out, python-can), ticks.csv (one row a tick), node.log (events)."""

    def __init__(self, folder: Path, node: Node):
        folder.mkdir(parents=True, exist_ok=True)
        self.folder = folder
        self.frames = can.Logger(str(folder / "frames.blf"))
        self._csv_file = open(folder / "ticks.csv", "w", newline="")
        self.csv = csv.writer(self._csv_file)
        self.csv.writerow(["tick", "t", "lateness_us", "state", "fault", "path", "n_in", "dropped",
                           "vx", "vy", "vz"] + [f"q{i + 1}" for i in range(N_JOINTS)]
                          + [f"qdot{i + 1}" for i in range(N_JOINTS)] + ["wx", "wy", "wz"]
                          + [f"qdot_des{i + 1}" for i in range(N_JOINTS)])
        ctl = node.ctx.controller
        (folder / RUN_FILE).write_text(json.dumps({
            "mode": node.params.mode, "rate_hz": 1.0 / node.params.dt,
            "qp_engine": ctl.qp_engine, "paper_engine": ctl.paper_engine},     # the ticks that ran (docs/native.md)
            indent=1) + "\n")
        self.handler = logging.FileHandler(folder / "node.log")
        self.handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        self.handler.setLevel(logging.INFO)
        log.addHandler(self.handler)
        if log.getEffectiveLevel() > logging.INFO:
            log.setLevel(logging.INFO)
        self.every = node.params.heartbeat_every

    def tick(self, k: int, t: float, late: float, msgs: list[can.Message], sent: list[can.Message],
             out: TickOutputs, s: State) -> None:
        for m in msgs:
            if m.channel is not None and not isinstance(m.channel, int):   # BLF channels are numbers
                m = can.Message(timestamp=m.timestamp, arbitration_id=m.arbitration_id, is_extended_id=m.is_extended_id,
                                is_error_frame=m.is_error_frame, is_remote_frame=m.is_remote_frame, dlc=m.dlc,
                                data=m.data, is_fd=m.is_fd, bitrate_switch=m.bitrate_switch,
                                error_state_indicator=m.error_state_indicator, is_rx=True)
            self.frames.on_message_received(m)
        for m in sent:
            self.frames.on_message_received(m)
        q = s.q if s.q is not None else np.full(N_JOINTS, np.nan)
        self.csv.writerow([k, f"{t:.6f}", round(late * 1e6), s.node_state.name.lower(), s.fault.name.lower(),
                           out.path, len(msgs), len(out.drops)] + [repr(float(x)) for x in out.v_des]
                          + [repr(float(x)) for x in q] + [repr(float(x)) for x in out.qdot]
                          + [repr(float(x)) for x in out.omega]
                          + ([repr(float(x)) for x in out.qdot_des] if out.qdot_des is not None else [""] * N_JOINTS))
        if k % self.every == 0:
            self._csv_file.flush()

    def close(self, stats: NodeStats) -> None:
        p50, p99, mx = stats.lateness_us()
        self.frames.stop()
        self._csv_file.close()
        log.info("lateness p50 %d us p99 %d us max %d us over %d ticks", p50, p99, mx, stats.ticks)
        log.removeHandler(self.handler)
        self.handler.close()

