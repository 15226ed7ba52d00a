"""A simulated input device on the bus: Intent frames from a command script, and an e-stop button.

``Sender`` keeps one rolling counter per message (python-can's cyclic tasks cannot count, #970);
``ScriptedInput.run`` plays a velocity command script (``t,vx,vy,vz``, qpsafe.loop) as Intent
frames at ``rate`` Hz, then stops sending (the device vanishes: the node holds still).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Mapping

import can
import numpy as np

from ..loop import Commands
from .protocol import Protocol


@dataclass
class Sender:
    """Encode and send DBC messages with their own rolling counters."""

    bus: can.BusABC
    protocol: Protocol = field(default_factory=Protocol)
    counters: dict[str, int] = field(default_factory=dict)

    def frame(self, name: str, signals: Mapping[str, float], counter: int | None = None) -> can.Message:
        c = self.counters.get(name, 0) if counter is None else counter
        if counter is None:
            self.counters[name] = (c + 1) & 0xFF
        data = self.protocol.encode(name, signals, c)
        return can.Message(arbitration_id=self.protocol.id[name], data=data, is_fd=True, bitrate_switch=True,
                           is_extended_id=False)

    def send(self, name: str, signals: Mapping[str, float], counter: int | None = None) -> can.Message:
        msg = self.frame(name, signals, counter)
        self.bus.send(msg)
        return msg

    def intent(self, v: np.ndarray | tuple[float, float, float]) -> can.Message:
        vx, vy, vz = (float(x) for x in v)
        return self.send("Intent", {"Vx": vx, "Vy": vy, "Vz": vz})

    def estop(self, engaged: bool) -> can.Message:
        return self.send("EStop", {"Engaged": int(engaged)})


@dataclass
class ScriptedInput:
    """Plays a velocity command script as Intent frames."""

    sender: Sender
    commands: Commands
    rate: float = 50.0

    def __post_init__(self) -> None:
        if self.commands.kind != "velocity":
            raise ValueError(f"{self.commands.source}: the input device plays velocity scripts (t,vx,vy,vz) only")

    def velocity(self, t: float) -> np.ndarray:
        i = int(np.searchsorted(self.commands.t, t, side="right")) - 1
        return np.zeros(3) if i < 0 else self.commands.value[i]

    def run(self, stop: threading.Event, duration: float | None = None) -> int:
        """Send until stop, the script's end or ``duration``; return the number of frames sent."""
        end = self.commands.duration if duration is None else duration
        dt, t0, k = 1.0 / self.rate, time.monotonic(), 0
        while not stop.is_set() and k * dt <= end:
            wait = t0 + k * dt - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            try:
                self.sender.intent(self.velocity(k * dt))
            except can.CanError:
                pass
            k += 1
        return k
