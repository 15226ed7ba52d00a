"""Throughput of the campaigns: a script that prints figures (``qpsafe fuzz-bench``; never a test).

1. Closed-loop ticks per second on one core, per mode and set-up: the same fixed cases (approach,
   slide, dash and aim segments at 50 Hz, from the set-up's start pose) run through the plant, the
   controller and every invariant, as campaigns run them (the compiled closed loop of
   :mod:`.rollout` where the controller's tick is compiled) and with the plant in Python tick by
   tick; and the controller's ``step`` alone within the latter.
2. Time to the first paper-mode breach: fresh campaigns (no database, one worker, seeds 0..k-1)
   on each set-up, timed from the start to the first breach being hit (before shrinking), with a
   budget after which the campaign gives up.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..config import MODES
from .campaign import run_campaign
from .case import Case, Segment, relative_config_path
from .invariants import Checker
from .machine import CHECK_EVERY
from .plant import make_plant
from .rollout import Batch


def bench_cases(config: str, mode: str, ticks: int) -> list[Case]:
    """Fixed cases of about ``ticks`` ticks in all that touch every fixture's slow-down zone."""
    from .case import base_config

    text = Path(config).read_text()
    rel = relative_config_path(config)
    cfg = base_config(rel, text)
    q0 = tuple(cfg.start_q) if cfg.start_q is not None else None
    cases = []
    per = max(1, ticks // (4 * (1 + len(cfg.keepouts))))
    for box in (cfg.workspace, *cfg.keepouts):
        c = (box.lo + box.hi) / 2
        segs = (Segment(per, mode, 50.0, target=tuple(c), gain=3.0, cap=0.3, note="aim"),
                Segment(per, mode, 50.0, v=(0.0, 0.0, 0.4), note="slide"),
                Segment(per, mode, 50.0, v=(0.0, 0.3, 0.0), note="slide"),
                Segment(per, mode, 50.0, target=tuple(c), gain=10.0, cap=1.0, note="dash"))
        cases.append(Case(rel, text, mode, q0, segs))
    return cases


class Rates(NamedTuple):
    """Closed-loop throughput on one core over the same ticks (:func:`closed_loop_rate`)."""

    loop: float           # ticks/s as a campaign runs them: Plant.chunks (the compiled closed loop where there is one)
    python_plant: float   # ticks/s with the plant in Python (Plant.run, controller.step each tick)
    step: float           # controller.step calls/s within python_plant's loop
    ticks: int
    compiled: bool        # whether ``loop`` ran the compiled closed loop (qpsafe/fuzz/rollout.py)


def closed_loop_rate(config: str, mode: str, ticks: int) -> Rates:
    """The bench cases' ticks through the plant, the controller and every invariant, twice: as a
    campaign runs them (:meth:`.plant.Plant.chunks`) and with the plant in Python tick by tick
    (:meth:`.plant.Plant.run`, the controller's ``step`` timed alone)."""
    total, t_loop, t_py, t_step, compiled = 0, 0.0, 0.0, 0.0, False
    for case in bench_cases(config, mode, ticks):
        plant = make_plant(case)
        checker = Checker(plant.cfg, plant.arm)
        t0 = time.perf_counter()
        for i, seg in enumerate(case.segments):        # as a campaign checks them (FuzzMachine.run)
            for chunk in plant.chunks(seg, i, CHECK_EVERY):
                checker.check_many(chunk)
                total += len(chunk)
                compiled = compiled or isinstance(chunk, Batch)
        t_loop += time.perf_counter() - t0
        plant = make_plant(case)
        checker = Checker(plant.cfg, plant.arm)
        step = plant.ctl.step
        spent = [0.0]

        def timed(q, v, dt, _step=step):
            t = time.perf_counter()
            out = _step(q, v, dt)
            spent[0] += time.perf_counter() - t
            return out

        plant.ctl.step = timed  # type: ignore[method-assign]
        t0 = time.perf_counter()
        for i, seg in enumerate(case.segments):
            ticks_ = list(plant.run(seg, i))
            for k in range(0, len(ticks_), CHECK_EVERY):
                checker.check_many(ticks_[k:k + CHECK_EVERY])
        t_py += time.perf_counter() - t0
        t_step += spent[0]
    return Rates(total / t_loop, total / t_py, total / t_step, total, compiled)


def run_bench(configs: list[str], ticks: int = 3000, budget: float = 60.0, seeds: int = 3) -> dict:
    import logging

    logging.getLogger("qpsafe").setLevel(logging.ERROR)
    rates = {}
    for cfg in configs:
        for mode in MODES:
            rates[(cfg, mode)] = closed_loop_rate(cfg, mode, ticks)
    first = {}
    for cfg in configs:
        times = []
        for s in range(seeds):
            res = run_campaign(cfg, "paper", budget, seed=s, shrink_seconds=2.0, stop_on_breach=True)
            times.append((res.first_breach_seconds, res.first_report_seconds,
                          sorted({b["class"] for b in res.breaches})))
        first[cfg] = times
    return {"rates": rates, "first": first, "budget": budget}


def print_bench(r: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    con = Console(width=140)
    t = Table(title="closed-loop ticks per second on one core (plant + controller + every invariant)")
    for col in ("config", "mode", "ticks", "closed loop, as campaigns run it (ticks/s)", "its plant",
                "plant in Python (ticks/s)", "controller.step alone (calls/s)"):
        t.add_column(col)
    for (cfg, mode), x in r["rates"].items():
        t.add_row(cfg, mode, str(x.ticks), f"{x.loop:.0f}", "compiled" if x.compiled else "Python",
                  f"{x.python_plant:.0f}", f"{x.step:.0f}")
    con.print(t)
    t = Table(title=f"fresh paper-mode campaign: time to the first breach (one worker, budget {r['budget']:g} s)")
    for col in ("config", "seed", "first breach hit (s)", "first shrunk case (s)", "classes found"):
        t.add_column(col)
    for cfg, runs in r["first"].items():
        for s, (hit, rep, classes) in enumerate(runs):
            t.add_row(cfg, str(s), "none" if hit is None else f"{hit:.2f}", "—" if rep is None else f"{rep:.2f}",
                      ", ".join(classes) or "—")
        hits = [h for h, _, _ in runs if h is not None]
        if hits:
            t.add_row(cfg, "median", f"{float(np.median(hits)):.2f}", "", "")
    con.print(t)
