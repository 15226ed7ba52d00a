"""The true closed loop a case runs in: the controller sees a measured state, the arm moves.

One tick k of segment s, with rng = default_rng(s.seed) drawn in this order each tick:

    u ~ U(−1, 1)                 dt_k   = (1 + s.jitter·u) / s.rate          (told to the controller)
    w ~ U(−1, 1)                 hold_k = dt_k (1 + s.hold_error·w)          (how long the arm really moves)
    r ~ U(0, 1)^n                σ_i    = 1 − s.tracking·r_i                 (tracking: realised fraction)
    e ~ U(−1, 1)^n               q̂      = q + s.noise·e                      (percept noise)
    v_des = s.command(h(q̂));  q̇ = controller.step(q̂, v_des, dt_k)
    q ← q + hold_k · σ ⊙ q̇       (joint-space straight line over the tick: what the checks bound)

The true q is what the invariants are checked on (:mod:`.invariants`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from ..arm import Arm, load_arm
from ..config import Config
from ..controller import SafetyController
from .case import Case, Segment

_ARMS: dict[str, Arm] = {}


def cached_arm(cfg: Config) -> Arm:
    """One Arm per arm file per process (its Pinocchio data is reused tick after tick)."""
    key = str(cfg.arm_file)
    if key not in _ARMS:
        _ARMS[key] = load_arm(cfg.arm_file)
    return _ARMS[key]


@dataclass(frozen=True)
class Tick:
    """One tick of the closed loop: true state before and after, and what the controller did."""

    k: int                 # tick index in the case
    t: float               # true time at the start of the tick
    segment: int
    mode: str
    q: np.ndarray          # true pose before
    q_next: np.ndarray     # true pose after
    q_measured: np.ndarray
    v_des: np.ndarray
    qdot: np.ndarray       # the controller's command
    dt: float              # the dt the controller was told
    hold: float            # the true hold time
    record: Any            # controller.last (TickRecord)


class Plant:
    """Controller + true arm state. ``run(segment)`` yields ticks; the caller checks each."""

    def __init__(self, cfg: Config, mode: str, q0: np.ndarray):
        self.cfg = cfg
        self.arm = cached_arm(cfg)
        self.ctl = SafetyController(cfg, mode=mode, arm=self.arm)
        self.q = np.array(q0, dtype=float)
        self.k = 0
        self.t = 0.0
        self.endpoint = self.arm.named["endpoint"]

    def run(self, seg: Segment, index: int = 0):
        """Run a segment tick by tick (a generator of :class:`Tick`)."""
        self.ctl.mode = seg.mode
        rng = np.random.default_rng(seg.seed)
        n = self.arm.nq
        for _ in range(seg.ticks):
            u, w = rng.uniform(-1.0, 1.0, 2)
            r = rng.uniform(0.0, 1.0, n)
            e = rng.uniform(-1.0, 1.0, n)
            dt = (1.0 + seg.jitter * u) / seg.rate
            hold = dt * (1.0 + seg.hold_error * w)
            q_meas = self.q + seg.noise * e
            pin.forwardKinematics(self.arm.model, self.arm.data, q_meas)
            p_meas = pin.updateFramePlacement(self.arm.model, self.arm.data, self.endpoint).translation
            v_des = seg.command(p_meas)
            qdot = self.ctl.step(q_meas, v_des, dt)
            q_next = self.q + hold * (1.0 - seg.tracking * r) * qdot
            tick = Tick(self.k, self.t, index, seg.mode, self.q, q_next, q_meas, v_des, qdot, dt, hold,
                        self.ctl.last)
            self.q, self.k, self.t = q_next, self.k + 1, self.t + hold
            yield tick


def make_plant(case: Case) -> Plant:
    cfg = case.build_config()
    first = case.segments[0].mode if case.segments else case.mode
    return Plant(cfg, first, np.array(case.q0))
