"""The true closed loop a case runs in: the controller sees a measured state, the arm moves.

One tick k of segment s, from one row x = rng.random(2 + 2n) of rng = default_rng(s.seed) per tick
(numpy's uniform(a, b) is a + (b − a)·random(), so these are the draws u, w ~ U(−1, 1), r ~ U(0, 1)^n,
e ~ U(−1, 1)^n in this order):

    u = 2x₀ − 1                  dt_k   = (1 + s.jitter·u) / s.rate          (told to the controller)
    w = 2x₁ − 1                  hold_k = dt_k (1 + s.hold_error·w)          (how long the arm really moves)
    r = x[2 : 2 + n]             σ_i    = 1 − s.tracking·r_i                 (tracking: realised fraction)
    e = 2x[2 + n :] − 1          q̂      = q + s.noise·e                      (percept noise)
    v_des = s.command(h(q̂));  q̇ = controller.step(q̂, v_des, dt_k)
    q ← q + hold_k · σ ⊙ q̇       (joint-space straight line over the tick: what the checks bound)

The true q is what the invariants are checked on (:mod:`.invariants`). :meth:`Plant.tick` is this
tick in Python, the reference; :meth:`Plant.chunks` runs a segment a chunk at a time, through the
compiled closed loop where the controller's tick is compiled (:mod:`.rollout`: the same ticks, bit
for bit, tests/test_fuzz_rollout.py).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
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
        """Run a segment tick by tick in Python (a generator of :class:`Tick`)."""
        self.ctl.mode = seg.mode
        rng = np.random.default_rng(seg.seed)
        for _ in range(seg.ticks):
            yield self.tick(seg, index, rng.random(2 + 2 * self.arm.nq))

    def chunks(self, seg: Segment, index: int = 0, size: int = 32):
        """Run a segment ``size`` ticks at a time: a generator of :class:`Ticks` (the same ticks as
        :meth:`run`). Through the compiled closed loop (:mod:`.rollout`) when the controller's tick
        for the segment's mode is compiled, else :meth:`tick` by tick."""
        from .rollout import Rollout

        self.ctl.mode = seg.mode
        rng = np.random.default_rng(seg.seed)
        n = self.arm.nq
        roll = Rollout.of(self)
        left = seg.ticks
        while left > 0:
            T = min(size, left)
            left -= T
            draws = rng.random((T, 2 + 2 * n))
            yield roll.run(seg, index, draws) if roll is not None else \
                TickList([self.tick(seg, index, x) for x in draws])

    def tick(self, seg: Segment, index: int, x: np.ndarray) -> Tick:
        """One tick of the closed loop from one row of draws x (the module docstring), in Python."""
        n = self.arm.nq
        u, w = -1.0 + 2.0 * x[:2]
        r = x[2:2 + n]
        e = -1.0 + 2.0 * x[2 + n:]
        dt = (1.0 + seg.jitter * u) / seg.rate
        hold = dt * (1.0 + seg.hold_error * w)
        q_meas = self.q + seg.noise * e
        pin.forwardKinematics(self.arm.model, self.arm.data, q_meas)
        p_meas = pin.updateFramePlacement(self.arm.model, self.arm.data, self.endpoint).translation
        v_des = seg.command(p_meas)
        qdot = self.ctl.step(q_meas, v_des, dt)
        return self.moved(seg, index, r, q_meas, v_des, qdot, dt, hold)

    def moved(self, seg: Segment, index: int, r: np.ndarray, q_meas: np.ndarray, v_des: np.ndarray,
              qdot: np.ndarray, dt: float, hold: float) -> Tick:
        """The arm's move over one tick (q ← q + hold·σ ⊙ q̇) and its :class:`Tick`."""
        q_next = self.q + hold * (1.0 - seg.tracking * r) * qdot
        tick = Tick(self.k, self.t, index, seg.mode, self.q, q_next, q_meas, v_des, qdot, dt, hold, self.ctl.last)
        self.q, self.k, self.t = q_next, self.k + 1, self.t + hold
        return tick


class Ticks(ABC):
    """Consecutive ticks of one closed loop, as :meth:`.invariants.Checker.check_many` reads them:
    the true poses before and after (``q0``, ``q1``: (T, n)), the commands (``qdot``), ``bad``
    (per tick: its record alone shows a violation — a non-finite V_cmd without a fault, or the
    monitor bypassed), ``chained`` (each tick's q the one before's q_next) and :meth:`tick`."""

    q0: np.ndarray
    q1: np.ndarray
    qdot: np.ndarray
    chained: bool

    def __len__(self) -> int:
        return len(self.q0)

    @abstractmethod
    def tick(self, i: int) -> Tick:
        """Tick i, as :meth:`Plant.tick` makes it."""

    @abstractmethod
    def bad(self) -> np.ndarray:
        """(T,) bool: record_shows_violation of each tick's record."""


class TickList(Ticks):
    """:class:`Ticks` of a list of :class:`Tick` (the Python plant's)."""

    def __init__(self, ticks: list[Tick]):
        from .invariants import record_shows_violation

        self.ticks = ticks
        self.q0 = np.array([t.q for t in ticks])
        self.q1 = np.array([t.q_next for t in ticks])
        self.qdot = np.array([t.qdot for t in ticks])
        self.chained = all(np.array_equal(a.q_next, b.q) for a, b in zip(ticks, ticks[1:]))
        self._bad = np.array([record_shows_violation(t.record, t.mode) for t in ticks], dtype=bool)

    def tick(self, i: int) -> Tick:
        return self.ticks[i]

    def bad(self) -> np.ndarray:
        return self._bad


def make_plant(case: Case) -> Plant:
    cfg = case.build_config()
    first = case.segments[0].mode if case.segments else case.mode
    return Plant(cfg, first, np.array(case.q0))
