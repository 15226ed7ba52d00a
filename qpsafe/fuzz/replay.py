"""Re-run a case on the true closed loop with every invariant, and draw it (``qpsafe replay``)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from .case import Case
from .invariants import Checker, Violation
from .plant import make_plant


def finding(violations: list[Violation]) -> Violation | None:
    """The finding a run is named by: at its first violating tick, the deepest fixture breach (or,
    with none there, the largest other violation). The campaign names a breach class by it
    (qpsafe.fuzz.machine) and ``qpsafe replay`` and the fuzz table describe it (:func:`describe`)."""
    if not violations:
        return None
    first = violations[0].tick
    return max((v for v in violations if v.tick == first),
               key=lambda x: (x.kind in ("keepout", "workspace"), x.amount))


def describe(v: Violation) -> str:
    """One line for a finding, the same in the fuzz table and in ``qpsafe replay``."""
    amount = f"{1000 * v.amount:.2f} mm" if v.kind in ("keepout", "workspace") else f"{v.amount:.3g}"
    who = f"{v.point} in {v.what}" if v.point else v.what
    return f"{v.key}: {who} by {amount} at tick {v.tick} ({v.mode} mode)"


def violation_from_json(d: dict) -> Violation:
    """A Violation from its to_json() form (a report's or a case's "breach")."""
    return Violation(kind=d["kind"], what=d["what"], point=d["point"], amount=float(d["amount"]), tick=int(d["tick"]),
                     t=float(d["t"]), tau=float(d["tau"]), mode=d["mode"], mechanism=d.get("mechanism", ""),
                     detail=d.get("detail", {}))


@dataclass(frozen=True)
class Outcome:
    violations: list[Violation]   # every violation found (all ticks), in order
    ticks: int
    p: np.ndarray                 # (ticks + 1, 3) true endpoint path
    t: np.ndarray                 # (ticks + 1,) true time
    modes: list[str]              # per tick
    paths: list[str] = dataclasses.field(default_factory=list)   # per tick, the record's path ("paper" in paper mode)
    body_at_start: list[tuple[str, str, float]] = dataclasses.field(default_factory=list)
    # (capsule, fixture, clearance) of the body pairs the start left breached (a case found before
    # the body was watched): each was held to its start clearance (Checker.allow_start)

    def counting(self, mode: str) -> list[Violation]:
        """The violations on ticks run in ``mode`` (a campaign counts only its own mode's)."""
        return [v for v in self.violations if v.mode == mode]

    @property
    def speed(self) -> np.ndarray:
        dt = np.diff(self.t)
        v = np.linalg.norm(np.diff(self.p, axis=0), axis=1) / np.where(dt > 0, dt, 1.0)
        return np.append(v, v[-1] if len(v) else 0.0)


def check_case(case: Case) -> None:
    """What a case needs of its set-up, checked before it runs (ConfigError): q0 has one angle per joint."""
    from .plant import cached_arm

    arm = cached_arm(case.build_config())
    if len(case.q0) != arm.nq:
        raise ConfigError(f"q0 has {len(case.q0)} values, the arm {arm.nq} joints")


def run_case(case: Case, stop_at_first: bool = False) -> Outcome:
    """Run every segment of ``case``; collect violations (all of them, or up to the first one)."""
    check_case(case)
    plant = make_plant(case)
    checker = Checker(plant.cfg, plant.arm)
    body_start = checker.allow_start(plant.q)      # body pairs breached at the start: held to it
    start = [s for s in checker.start_violations(plant.q) if s not in {f"{c} in {f}" for c, f, _ in body_start}]
    if start:
        raise ConfigError(f"the case's start pose is not valid: {', '.join(start)}")
    ep = plant.arm.named["endpoint"]
    ps = [plant.arm.position(plant.q, "endpoint")]
    ts, modes, found, paths = [0.0], [], [], []
    for i, seg in enumerate(case.segments):
        for tick in plant.run(seg, i):
            vs = checker.check(tick)
            ps.append(checker.positions(tick.q_next)[0] if checker.points[0].frame == ep
                      else plant.arm.position(tick.q_next, "endpoint"))
            ts.append(tick.t + tick.hold)
            modes.append(tick.mode)
            paths.append(str(getattr(tick.record, "path", tick.mode)))
            found += vs
            if vs and stop_at_first:
                return Outcome(found, len(modes), np.array(ps), np.array(ts), modes, paths, body_start)
    return Outcome(found, len(modes), np.array(ps), np.array(ts), modes, paths, body_start)


def draw_case(case: Case, outcome: Outcome, path: Path, title: str) -> None:
    """The three-view PNG of the run command (qpsafe.report.plot_path), for the case's set-up."""
    from ..report import plot_path

    plot_path(path, case.build_config(), outcome.p, outcome.speed, title)
