"""Evidence from a closed-loop run: per-fixture summary, per-tick log, and the Fig. 8 style plot.

Distances here are geometric truth, independent of any law: for a keep-out box the Euclidean
distance from the endpoint to the box (negative inside, the depth), for the workspace the distance
to its nearest face (negative outside). Zones use the config's d* and d_c*:
slow-down d_c* ≤ c < d*, push-back 0 ≤ c < d_c*, breach c < 0; open space is c ≥ d* for all.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import Config
from .fixtures import box_signed_distance
from .loop import Trace


@dataclass(frozen=True)
class FixtureSummary:
    name: str
    closest: float          # min clearance, m (negative: breach depth)
    t_slowdown: float       # s in the slow-down zone
    t_pushback: float       # s in the push-back zone
    speed_slowdown: float   # mean endpoint speed there, m/s (nan if never)
    speed_pushback: float
    speed_open: float       # mean speed in open space (all fixtures ≥ d*)
    breach_ticks: int


def clearances(cfg: Config, p: np.ndarray) -> dict[str, np.ndarray]:
    """Per fixture, the signed clearance of each point in p (T, 3)."""
    out = {cfg.workspace.name: -box_signed_distance(p, cfg.workspace.lo, cfg.workspace.hi)}
    for box in cfg.keepouts:
        out[box.name] = box_signed_distance(p, box.lo, box.hi)
    return out


def _mean(x: np.ndarray, m: np.ndarray) -> float:
    return float(np.mean(x[m])) if np.any(m) else float("nan")


def summarize(cfg: Config, trace: Trace) -> list[FixtureSummary]:
    ds, dc = cfg.fixtures.slowdown_distance, cfg.fixtures.pushback_distance
    c = clearances(cfg, trace.p)
    speed = trace.speed
    open_space = np.all(np.stack([v >= ds for v in c.values()]), axis=0)
    rows = []
    for name, cl in c.items():
        slow = (cl >= dc) & (cl < ds)
        push = (cl >= 0) & (cl < dc)
        rows.append(FixtureSummary(
            name, float(cl.min()), float(slow.sum() * trace.dt), float(push.sum() * trace.dt),
            _mean(speed, slow), _mean(speed, push), _mean(speed, open_space), int((cl < 0).sum()),
        ))
    return rows


def print_summary(rows: list[FixtureSummary], title: str) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    for col in ("fixture", "closest (cm)", "slow-down (s)", "push-back (s)", "speed slow (cm/s)",
                "speed push (cm/s)", "speed open (cm/s)", "breach"):
        table.add_column(col, justify="right")
    for r in rows:
        f = lambda v: "—" if np.isnan(v) else f"{100 * v:.1f}"  # noqa: E731
        table.add_row(r.name, f"{100 * r.closest:.2f}", f"{r.t_slowdown:.2f}", f"{r.t_pushback:.2f}",
                      f(r.speed_slowdown), f(r.speed_pushback), f(r.speed_open),
                      "[red]YES[/red] ({} ticks)".format(r.breach_ticks) if r.breach_ticks else "no")
    Console(width=140).print(table)


def write_log(path: Path, cfg: Config, trace: Trace) -> None:
    """Per-tick CSV: time, joints, endpoint, desired and commanded velocity, clearances, faults."""
    c = clearances(cfg, trace.p)
    n = trace.q.shape[1]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", *[f"q{i + 1}" for i in range(n)], "x", "y", "z", "vdes_x", "vdes_y", "vdes_z",
                    "vcmd_x", "vcmd_y", "vcmd_z", "speed", "slowing", "pushing", "vel_scale",
                    *[f"clear_{k}" for k in c]])
        speed = trace.speed
        for k in range(len(trace.t)):
            w.writerow([f"{trace.t[k]:.4f}", *[f"{v:.6f}" for v in trace.q[k]],
                        *[f"{v:.6f}" for v in trace.p[k]], *[f"{v:.5f}" for v in trace.v_des[k]],
                        *[f"{v:.5f}" for v in trace.v_cmd[k]], f"{speed[k]:.5f}", trace.slowing[k],
                        trace.pushing[k], f"{trace.scale[k]:.4f}", *[f"{v[k]:.5f}" for v in c.values()]])


def plot_path(path: Path, cfg: Config, p: np.ndarray, speed: np.ndarray, title: str) -> None:
    """Three orthographic views of the endpoint path, coloured by speed, boxes drawn (cf. Fig. 8)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    views = [((0, 1), "front: x–y"), ((0, 2), "top: x–z"), ((2, 1), "side: z–y")]
    fig, axes = plt.subplots(1, 3, figsize=(16, 5.5), constrained_layout=True)
    boxes = [(cfg.workspace, "red", "--")] + [(b, "tab:blue", "-") for b in cfg.keepouts]
    for ax, ((i, j), label) in zip(axes, views):
        for box, colour, ls in boxes:
            ax.add_patch(Rectangle((box.lo[i], box.lo[j]), box.hi[i] - box.lo[i], box.hi[j] - box.lo[j],
                                   fill=box is not cfg.workspace, alpha=0.15 if box is not cfg.workspace else 1,
                                   edgecolor=colour, facecolor=colour, linestyle=ls, lw=1.5))
            if box is not cfg.workspace:
                ax.text((box.lo[i] + box.hi[i]) / 2, (box.lo[j] + box.hi[j]) / 2, box.name,
                        ha="center", va="center", fontsize=8, color=colour)
        sc = ax.scatter(p[:, i], p[:, j], c=speed, s=3, cmap="jet", vmin=0, vmax=max(float(np.max(speed)), 1e-6))
        ax.set_xlabel("xyz"[i] + " [m]")
        ax.set_ylabel("xyz"[j] + " [m]")
        ax.set_title(label)
        ax.set_aspect("equal")
        ws = cfg.workspace
        ax.set_xlim(ws.lo[i] - 0.25, ws.hi[i] + 0.15)
        ax.set_ylim(ws.lo[j] - 0.25, ws.hi[j] + 0.15)
    fig.colorbar(sc, ax=axes, label="endpoint speed [m/s]", shrink=0.8)
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
