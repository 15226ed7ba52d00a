"""A simulated arm on the bus (hardware in the loop without hardware): ``qpsafe sim-arm``.

It answers each valid ``ArmCommand`` (E2E-checked like the node does): the plant advances one
period (1/rate) under it and ``ArmPercepts`` (positions, and the velocities it applied) go back.
With no command for a period it holds still (a drive's own watchdog) and reports anyway.

Plants: :func:`kinematic_step`, q ← clip(q + q̇·dt, q_min, q_max) (a perfect velocity-controlled
drive with hard stops), or :class:`MujocoPlant`, the simulated MPL of ``qpsafe.sim`` (backlash,
the paper's sensors): ArmPercepts then carry what its sensors see.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Protocol as TypingProtocol

import can
import numpy as np

from ..arm import Arm, load_arm
from ..config import Config
from ..errors import ConfigError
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


class MujocoPlant:
    """The simulated MPL of ``qpsafe.sim`` (backlash, the paper's sensors; docs/sim.md) as the arm.

    ArmPercepts carry what its sensors report (``Plant.percepts``, the fused angles), not the truth;
    ``true_q`` keeps the true output angles for the hand's real clearance.
    """

    def __init__(self, cfg: Config, q0: np.ndarray, rate: float):
        from ..sim import Plant as MjPlant   # MuJoCo is loaded only for this plant

        self.plant = MjPlant(cfg)
        steps = 1.0 / rate / self.plant.sim.timestep
        if abs(steps - round(steps)) > 1e-6 or round(steps) < 1:
            raise ValueError(f"the MuJoCo plant needs a period (1/{rate:g} s) that is a whole number of its "
                             f"timesteps ({self.plant.sim.timestep:g} s)")
        self.plant.reset(np.asarray(q0, float))
        self.true_q = self.plant.truth().q
        self._last = self.plant.percepts()

    def step(self, qdot: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        self.plant.step(qdot, dt)
        q = self.plant.percepts()
        v = (q - self._last) / dt
        self._last = q
        self.true_q = self.plant.truth().q
        return q, v


PLANTS = ("kinematic", "mujoco")


def make_plant(kind: str, cfg: Config, arm: Arm, q0: np.ndarray, rate: float) -> Plant:
    if kind == "kinematic":
        return KinematicPlant(np.array(q0, float), arm.q_min.copy(), arm.q_max.copy())
    if kind == "mujoco":
        return MujocoPlant(cfg, q0, rate)
    raise ValueError(f"unknown plant {kind!r}: one of {', '.join(PLANTS)}")


@dataclass
class SimArm:
    """The arm on a python-can bus. ``run(stop)`` ticks at ``rate`` until stop is set."""

    cfg: Config
    bus: can.BusABC
    rate: float | None = None
    q0: np.ndarray | None = None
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
        try:
            self.plant = make_plant(self.plant_kind, self.cfg, self.arm, self.q, self.rate)
        except ValueError as exc:
            raise ConfigError(f"{self.cfg.path}: sim arm: {exc}") from exc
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

    def run(self, stop: threading.Event) -> None:
        """Answer each valid ArmCommand: advance the plant one period under it, send ArmPercepts.

        With no command for a period the arm holds (its drive's watchdog) and still reports, so
        a node that starts later finds percepts on the bus.
        """
        dt = 1.0 / self.rate  # type: ignore[operator]
        while not stop.is_set():
            try:
                msg = self.bus.recv(timeout=dt)
            except Exception as exc:  # noqa: BLE001 - keep simulating
                log.warning("sim arm: receive error %s", exc)
                time.sleep(dt)
                continue
            if msg is None:
                q, v = self.q, np.zeros(N_JOINTS)
            else:
                res = self._command(msg)
                if res is None:
                    continue
                self.commands += 1
                q, v = self.plant.step(joint_vector(res.signals, "Velocity"), dt)
                self.q = q
                if self.keep_history:   # the true angles where the plant has a sensor model
                    self.history.append(getattr(self.plant, "true_q", q))
            if self.send_percepts.is_set():
                self._send(q, v)

    def _send(self, q: np.ndarray, v: np.ndarray) -> None:
        data = self.protocol.encode("ArmPercepts", {**joint_signals("Position", q), **joint_signals("Velocity", v)},
                                    self._counter, strict=False)
        self._counter = (self._counter + 1) & 0xFF
        try:
            self.bus.send(can.Message(arbitration_id=self.protocol.id["ArmPercepts"], data=data, is_fd=True,
                                      bitrate_switch=True, is_extended_id=False))
        except Exception as exc:  # noqa: BLE001
            log.warning("sim arm: send error %s", exc)
