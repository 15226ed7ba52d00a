"""A simulated arm on the bus (hardware in the loop without hardware): ``qpsafe sim-arm``.

Each of its ticks it takes the latest valid ``ArmCommand`` (E2E-checked like the node does; a
command older than ``command_timeout`` ticks counts as zero, the drive's own watchdog), advances its
plant over one tick and answers ``ArmPercepts`` (positions, and the velocities it applied).

Plants: :func:`kinematic_step`, q ← clip(q + q̇·dt, q_min, q_max) (a perfect velocity-controlled
drive with hard stops).
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Protocol as TypingProtocol

import can
import numpy as np

from ..arm import Arm, load_arm
from ..config import Config
from .protocol import N_JOINTS, Decoded, Protocol, counter_check, joint_signals, joint_vector

log = logging.getLogger("qpsafe.deploy.simarm")


def kinematic_step(q: np.ndarray, qdot: np.ndarray, dt: float, q_min: np.ndarray, q_max: np.ndarray) -> np.ndarray:
    """One tick of the kinematic plant: forward Euler of the commanded velocity, held at the joint stops."""
    return np.clip(q + qdot * dt, q_min, q_max)


class Plant(TypingProtocol):
    def step(self, qdot: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Advance one tick under the commanded velocity; return (q, q̇) as sensed."""
        ...


@dataclass
class KinematicPlant:
    q: np.ndarray
    q_min: np.ndarray
    q_max: np.ndarray

    def step(self, qdot: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        q_new = kinematic_step(self.q, qdot, dt, self.q_min, self.q_max)
        v = (q_new - self.q) / dt
        self.q = q_new
        return q_new.copy(), v


def make_plant(kind: str, cfg: Config, arm: Arm, q0: np.ndarray) -> Plant:
    if kind == "kinematic":
        return KinematicPlant(np.array(q0, float), arm.q_min.copy(), arm.q_max.copy())
    raise ValueError(f"unknown plant {kind!r}: kinematic")


@dataclass
class SimArm:
    """The arm on a python-can bus. ``run(stop)`` ticks at ``rate`` until stop is set."""

    cfg: Config
    bus: can.BusABC
    rate: float | None = None
    q0: np.ndarray | None = None
    command_timeout: int = 3            # ticks: an older ArmCommand counts as zero
    max_counter_jump: int | None = None
    plant_kind: str = "kinematic"
    keep_history: bool = True
    history: list[np.ndarray] = field(default_factory=list)   # q after each tick
    commands: int = 0
    dropped: int = 0
    send_percepts: threading.Event = field(default_factory=threading.Event)   # cleared: the sensors are mute

    def __post_init__(self) -> None:
        self.arm = load_arm(self.cfg.arm_file)
        self.rate = self.rate or self.cfg.controller.rate
        q0 = self.q0 if self.q0 is not None else (self.cfg.start_q if self.cfg.start_q is not None else self.arm.home)
        self.q = np.array(q0, float)
        self.plant = make_plant(self.plant_kind, self.cfg, self.arm, self.q)
        self.protocol = Protocol()
        self.max_counter_jump = self.max_counter_jump or self.cfg.node.max_counter_jump
        self.send_percepts.set()
        self._last_counter: int | None = None
        self._counter = 0

    def _command(self, msg: can.Message) -> Decoded | None:
        if msg.is_error_frame or msg.arbitration_id != self.protocol.id["ArmCommand"]:
            return None
        res = self.protocol.check(msg.arbitration_id, bytes(msg.data))
        if not isinstance(res, Decoded):
            self.dropped += 1
            return None
        why = counter_check(self._last_counter, res.counter, self.max_counter_jump)  # type: ignore[arg-type]
        if why is not None and why.name == "REPEATED":
            self.dropped += 1
            return None
        self._last_counter = res.counter
        if why is not None:
            self.dropped += 1
            return None
        return res

    def run(self, stop: threading.Event, clock: Callable[[], float] = time.monotonic) -> None:
        dt = 1.0 / self.rate  # type: ignore[operator]
        cmd, cmd_tick = np.zeros(N_JOINTS), None
        t0, k = clock(), 0
        while not stop.is_set():
            wait = t0 + k * dt - clock()
            if wait > 0:
                time.sleep(wait)
            while True:
                try:
                    msg = self.bus.recv(timeout=0)
                except Exception as exc:  # noqa: BLE001 - keep simulating
                    log.warning("sim arm: receive error %s", exc)
                    break
                if msg is None:
                    break
                res = self._command(msg)
                if res is not None:
                    cmd, cmd_tick = joint_vector(res.signals, "Velocity"), k
                    self.commands += 1
            qdot = cmd if cmd_tick is not None and k - cmd_tick < self.command_timeout else np.zeros(N_JOINTS)
            q, v = self.plant.step(qdot, dt)
            self.q = q
            if self.keep_history:
                self.history.append(q)
            if self.send_percepts.is_set():
                data = self.protocol.encode("ArmPercepts", {**joint_signals("Position", q), **joint_signals("Velocity", v)},
                                            self._counter)
                self._counter = (self._counter + 1) & 0xFF
                try:
                    self.bus.send(can.Message(arbitration_id=self.protocol.id["ArmPercepts"], data=data, is_fd=True,
                                              bitrate_switch=True, is_extended_id=False))
                except Exception as exc:  # noqa: BLE001
                    log.warning("sim arm: send error %s", exc)
            k += 1
