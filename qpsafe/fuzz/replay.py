"""Re-run a case on the true closed loop with every invariant, and draw it (``qpsafe replay``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .case import Case
from .invariants import Checker, Violation
from .plant import make_plant


@dataclass(frozen=True)
class Outcome:
    violations: list[Violation]   # every violation found (all ticks), in order
    ticks: int
    p: np.ndarray                 # (ticks + 1, 3) true endpoint path
    t: np.ndarray                 # (ticks + 1,) true time
    modes: list[str]              # per tick

    def counting(self, mode: str) -> list[Violation]:
        """The violations on ticks run in ``mode`` (a campaign counts only its own mode's)."""
        return [v for v in self.violations if v.mode == mode]

    @property
    def speed(self) -> np.ndarray:
        dt = np.diff(self.t)
        v = np.linalg.norm(np.diff(self.p, axis=0), axis=1) / np.where(dt > 0, dt, 1.0)
        return np.append(v, v[-1] if len(v) else 0.0)


def run_case(case: Case, stop_at_first: bool = False) -> Outcome:
    """Run every segment of ``case``; collect violations (all of them, or up to the first one)."""
    plant = make_plant(case)
    checker = Checker(plant.cfg, plant.arm)
    start = checker.start_violations(plant.q)
    if start:
        raise ValueError(f"the case's start pose is not valid: {', '.join(start)}")
    ep = plant.arm.named["endpoint"]
    ps = [plant.arm.position(plant.q, "endpoint")]
    ts, modes, found = [0.0], [], []
    for i, seg in enumerate(case.segments):
        for tick in plant.run(seg, i):
            vs = checker.check(tick)
            ps.append(checker.positions(tick.q_next)[0] if checker.points[0].frame == ep
                      else plant.arm.position(tick.q_next, "endpoint"))
            ts.append(tick.t + tick.hold)
            modes.append(tick.mode)
            found += vs
            if vs and stop_at_first:
                return Outcome(found, len(modes), np.array(ps), np.array(ts), modes)
    return Outcome(found, len(modes), np.array(ps), np.array(ts), modes)


def draw_case(case: Case, outcome: Outcome, path: Path, title: str) -> None:
    """The three-view PNG of the run command (qpsafe.report.plot_path), for the case's set-up."""
    from ..report import plot_path

    plot_path(path, case.build_config(), outcome.p, outcome.speed, title)
