"""Per-tick latency of the filter: a script that prints figures (never a timed test).

States are drawn once (random joint poses within the limits whose endpoint lies in the workspace,
random desired velocities up to 0.5 m/s), then every law is timed on the same states, interleaved
tick by tick so that machine noise falls on all of them alike.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from .config import Config
from .controller import SafetyController


def sample_states(ctl: SafetyController, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    arm, ws = ctl.arm, ctl.cfg.workspace
    qs, vs = [], []
    while len(qs) < n:
        q = rng.uniform(arm.q_min, arm.q_max)
        if ws.contains(arm.endpoint(q)):
            qs.append(q)
            vs.append(rng.uniform(-0.5, 0.5, 3))
    return np.array(qs), np.array(vs)


def time_ticks(fns: dict[str, Callable[[np.ndarray, np.ndarray], object]], qs: np.ndarray,
               vs: np.ndarray, warmup: int = 200) -> dict[str, np.ndarray]:
    """Per-call wall time (µs) of each function on each state, interleaved."""
    for name, fn in fns.items():
        for k in range(min(warmup, len(qs))):
            fn(qs[k], vs[k])
    out = {name: np.empty(len(qs)) for name in fns}
    clock = time.perf_counter_ns
    for k in range(len(qs)):
        for name, fn in fns.items():
            t0 = clock()
            fn(qs[k], vs[k])
            out[name][k] = (clock() - t0) / 1000.0
    return out


def run_bench(cfg: Config, ticks: int = 5000, seed: int = 0) -> dict[str, np.ndarray]:
    dt = 1.0 / cfg.controller.rate
    paper = SafetyController(cfg, mode="paper")
    qs, vs = sample_states(paper, ticks, seed)
    fns: dict[str, Callable[[np.ndarray, np.ndarray], object]] = {
        "paper mode (FK, J, eq. 10-12, eq. 9, limits)": lambda q, v: paper.step(q, v, dt),
        "  of which kinematics (Pinocchio FK + J)": lambda q, v: paper.arm.kinematics(q, paper._frames),
    }
    return time_ticks(fns, qs, vs)


def print_bench(results: dict[str, np.ndarray]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"per-tick latency, µs ({len(next(iter(results.values())))} ticks)")
    for col in ("path", "median", "p99", "max"):
        table.add_column(col, justify="right" if col != "path" else "left")
    for name, t in results.items():
        table.add_row(name, f"{np.median(t):.1f}", f"{np.percentile(t, 99):.1f}", f"{t.max():.1f}")
    Console(width=120).print(table)
