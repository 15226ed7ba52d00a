"""The paper law's discrete-time condition (proofs/PaperLaw.v, paper_step_safe) for a set-up,
against a numerical scan of the one-element, one-tick map (not a proof).

paper_step_safe: (alpha dt)^2 <= d* s dt and 2 (alpha dt)^2 <= d* d_c* keep d >= 0, i.e.
alpha <= sqrt(d* min(s dt, d_c*/2)) / dt.  The scan bisects for the smallest alpha from which
some d >= 0 crosses the plane in one tick of d' = d - dt toward(alpha, d).

    .venv/bin/python proofs/paper_threshold.py --config configs/seated.toml
"""

from __future__ import annotations

import argparse
import math

import numpy as np

import qpsafe


def next_d(alpha: np.ndarray | float, d: np.ndarray, ds: float, dc: float, s: float, dt: float) -> np.ndarray:
    """One tick of eq. 10-12 for one element (the point in its footprint, exact tracking)."""
    toward = alpha * np.ones_like(d)
    slow = (d >= 0) & (d < ds) & (alpha >= 0)
    toward = toward - np.where(slow, alpha * (1 - np.sqrt(np.clip(d, 0, None) / ds)), 0.0)
    push = (d >= 0) & (d < dc)
    toward = toward - np.where(push, s * ((dc - d) / dc) ** 2, 0.0)
    return d - dt * toward


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/seated.toml")
    args = ap.parse_args()
    cfg = qpsafe.load_config(args.config)
    fx = cfg.fixtures
    ds, dc, s = fx.slowdown_distance, fx.pushback_distance, fx.pushback_speed
    dt = 1.0 / cfg.controller.rate
    sufficient = math.sqrt(ds * min(s * dt, dc / 2)) / dt
    grid = np.linspace(0.0, 2 * ds, 200001)
    lo, hi = 0.0, 100.0
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        if np.min(next_d(mid, grid, ds, dc, s, dt)) < 0:
            hi = mid
        else:
            lo = mid
    print(f"d* = {ds} m, d_c* = {dc} m, s = {s} m/s, {cfg.controller.rate:g} Hz")
    print(f"paper_step_safe allows alpha <= {sufficient:.3f} m/s; the scan's first crossing: alpha ~ {hi:.3f} m/s")


if __name__ == "__main__":
    main()
