"""``DIR/report.html`` of ``qpsafe validate``: one self-contained page (figures as base64 PNG).

Fig. 7 analogue: the endpoint by percepts and by truth per axis over time. Fig. 8 analogue: the
percept path in three views coloured by speed, with the fixtures (:func:`qpsafe.report.plot_path`).
Fig. 9 analogue: per-axis and Euclidean error with mean ± sd and the maximum. Tables: the closest
approach per fixture by percepts and by truth, and the speed near fixtures against open space.
"""

from __future__ import annotations

import base64
import html
import io

import numpy as np

from ..config import Config
from ..report import plot_path
from .validate import RunResult, run_details


def _png(fig) -> str:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def fig7(r: RunResult) -> str:
    """Percepts and truth of the endpoint, x, y, z against time."""
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(10, 6.5), sharex=True, constrained_layout=True)
    for i, ax in enumerate(axes):
        ax.plot(r.t, r.p_truth_tick[:, 0, i], color="k", lw=1.2, label="truth (Vicon's place)")
        ax.plot(r.t, r.p_percept[:, 0, i], color="tab:orange", lw=1.0, ls="--", label="percepts")
        ax.set_ylabel(f"{'xyz'[i]} [m]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"{r.series}: endpoint by percepts and by truth (cf. Fig. 7)")
    return _png(fig)


def fig8(cfg: Config, r: RunResult) -> str:
    p = r.p_percept[:, 0]
    v = np.linalg.norm(np.diff(p, axis=0), axis=1) / r.dt
    buf = io.BytesIO()
    plot_path(buf, cfg, p, np.append(v, v[-1] if len(v) else 0.0), f"{r.series}: percept path (cf. Fig. 8)")
    return base64.b64encode(buf.getvalue()).decode("ascii")


def fig9(r: RunResult) -> str:
    """Error (truth − percept) per axis and Euclidean, mean ± sd and max marked."""
    plt = _plt()
    err = r.endpoint_error
    e = np.linalg.norm(err, axis=1)
    fig, axes = plt.subplots(4, 1, figsize=(10, 7.5), sharex=True, constrained_layout=True)
    for i, (ax, y, lab) in enumerate(zip(axes, [err[:, 0], err[:, 1], err[:, 2], e], ["x", "y", "z", "Euclidean"])):
        y = 100 * y
        ax.plot(r.t, y, color="tab:blue", lw=1.0)
        m, s = float(np.mean(y)), float(np.std(y))
        ax.axhline(m, color="k", lw=1)
        ax.axhspan(m - s, m + s, color="k", alpha=0.1)
        k = int(np.argmax(np.abs(y)))
        ax.plot(r.t[k], y[k], "rv")
        ax.set_ylabel(f"{lab} [cm]")
        ax.set_title(f"{lab}: mean {m:.2f} ± {s:.2f} cm, max |·| {abs(y[k]):.2f} cm", fontsize=9, loc="left")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"{r.series}: endpoint error, truth − percepts (cf. Fig. 9; the paper: 3.3 ± 1.0 cm, max 6.3 cm)")
    return _png(fig)


def _cm(v) -> str:
    return "—" if v is None else f"{100 * v:.2f}"


def render(cfg: Config, mode: str, runs: list[RunResult], sim_note: str) -> str:
    parts = [f"<h1>qpsafe validate — {html.escape(cfg.path.name)}, {mode} mode</h1>",
             f"<p>{html.escape(sim_note)}</p>",
             "<p>Truth: the plant's true output angles and MuJoCo's site positions, sampled at 500 Hz. "
             "Percepts: what the controller saw at the host rate. A breach is a guarded point inside a "
             "fixture (less its radius). How to read this page: docs/validation.md.</p>",
             "<table><tr><th>series</th><th>ticks</th><th>truth breaches (500 Hz samples)</th>"
             "<th>percept breaches (ticks)</th><th>endpoint error mean ± sd (cm)</th><th>max (cm)</th>"
             "<th>guarded points</th></tr>"]
    for r in runs:
        s = r.summary
        e = s["endpoint_error_m"]
        bad = ' class="bad"' if s["truth_breaches"] else ""
        parts.append(f"<tr><td>{html.escape(r.series)}</td><td>{s['ticks']}</td><td{bad}>{s['truth_breaches']}</td>"
                     f"<td>{s['percept_breaches']}</td><td>{100 * e['mean']:.2f} ± {100 * e['std']:.2f}</td>"
                     f"<td>{100 * e['max']:.2f}</td><td>{html.escape(', '.join(run_details(r)['guarded_points']))}</td></tr>")
    parts.append("</table>")
    for r in runs:
        s = r.summary
        parts.append(f"<h2>{html.escape(r.series)}</h2>")
        parts.append("<h3>Closest approach per fixture (cm; negative: inside)</h3><table>"
                     "<tr><th>fixture</th><th>by percepts</th><th>by truth</th></tr>")
        for k, v in s["truth_min_clearance_m"].items():
            pv = s["percept_min_clearance_m"][k]
            bad = ' class="bad"' if v < 0 else ""
            parts.append(f"<tr><td>{html.escape(k)}</td><td>{_cm(pv)}</td><td{bad}>{_cm(v)}</td></tr>")
        parts.append("</table>")
        det = run_details(r)
        if det["body_truth_min_clearance_m"] and not r.body_guarded:
            parts.append("<h3>The arm's capsules (not guarded by the published law): closest approach (cm)</h3><table>"
                         "<tr><th>fixture</th><th>by percepts</th><th>by truth</th></tr>")
            for k, v in det["body_truth_min_clearance_m"].items():
                bad = ' class="bad"' if v < 0 else ""
                parts.append(f"<tr><td>{html.escape(k)}</td><td>{_cm(det['body_percept_min_clearance_m'].get(k))}</td>"
                             f"<td{bad}>{_cm(v)}</td></tr>")
            parts.append("</table>")
        sp = s["speed_m_s"]
        parts.append("<h3>Endpoint speed (by percepts, m/s; the paper: ~0–0.03 near fixtures, 0.03–0.08 in open space)</h3>"
                     "<table><tr><th></th><th>mean</th><th>5th–95th percentile</th><th>time (s)</th></tr>")
        for key, label in (("near_fixtures", "within d* of a fixture"), ("open_space", "open space")):
            z = sp[key]
            rng = "—" if z["mean"] is None else f"{z['p5']:.3f} – {z['p95']:.3f}"
            mean = "—" if z["mean"] is None else f"{z['mean']:.3f}"
            parts.append(f"<tr><td>{label}</td><td>{mean}</td><td>{rng}</td><td>{z['seconds']:.1f}</td></tr>")
        parts.append("</table>")
        b = s.get("budget")
        if b is not None:            # QP mode: the end-to-end theorem's hypotheses as this run met them
            parts.append(f"<h3>QP mode's error budget per tick (γ·margin = {1000 * b['gamma_margin_m']:.2f} mm): "
                         f"met on {100 * b['ticks_within_budget']:.0f} % of the ticks"
                         + ("" if b["near_ticks_within_budget"] is None else
                            f", {100 * b['near_ticks_within_budget']:.0f} % of the {b['near_ticks']} near a fixture")
                         + " (docs/validation.md)</h3><table><tr><th>mm per tick</th><th>median</th><th>p99</th>"
                         "<th>max</th></tr>")
            for key, label in (("point_motion_error_m", "points: motion error (linearisation + tracking)"),
                               ("capsule_motion_error_m", "capsules' ends: motion error"),
                               ("tracking_m", "tracking alone")):
                z = b[key]
                bad = ' class="bad"' if z["max"] > b["gamma_margin_m"] else ""
                parts.append(f"<tr><td>{label}</td><td>{1000 * z['median']:.2f}</td><td>{1000 * z['p99']:.2f}</td>"
                             f"<td{bad}>{1000 * z['max']:.2f}</td></tr>")
            parts.append("</table>")
        for title, b64 in (("Fig. 7 analogue", fig7(r)), ("Fig. 8 analogue", fig8(cfg, r)), ("Fig. 9 analogue", fig9(r))):
            parts.append(f"<h3>{title}</h3><img alt='{title}' src='data:image/png;base64,{b64}'/>")
    style = ("body{font-family:sans-serif;max-width:1100px;margin:auto}table{border-collapse:collapse;margin:8px 0}"
             "td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}.bad{color:#b00;font-weight:bold}"
             "img{max-width:100%}")
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>qpsafe validate</title>"
            f"<style>{style}</style></head><body>{''.join(parts)}</body></html>\n")
