"""Runtime monitor: independent checks of a proposed joint command (the Simplex monitor).

The linear row check is small on purpose: it is the function the proofs are about. Its scalar
evaluation order and its rounding allowance ``eps`` are fixed in ``proofs/constants.toml``.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

CONSTANTS_FILE = Path(__file__).resolve().parent.parent / "proofs" / "constants.toml"


@dataclass(frozen=True)
class MonitorConstants:
    eps: float
    max_terms: int
    g_abs_max: float
    qdot_abs_max: float
    dt_min: float
    dt_max: float
    d_abs_max: float
    m_min: float
    m_max: float
    gamma_min: float
    gamma_max: float


def load_constants(path: Path = CONSTANTS_FILE) -> MonitorConstants:
    raw = tomllib.loads(path.read_text())["monitor"]
    return MonitorConstants(**{k: (int(v) if k == "max_terms" else float(v)) for k, v in raw.items()})


CONSTANTS = load_constants()


def row_holds(g: list[float], qdot: list[float], dt: float, d: float, m: float, gamma: float,
              eps: float = CONSTANTS.eps) -> bool:
    """Accept iff fl((Σ g_i q̇_i) dt) ≤ fl(γ (d − m)) − eps, in the order of proofs/constants.toml.

    Proven (proofs/, theorem named in docs/safety-case.md): over the ranges of proofs/constants.toml
    an accepted row satisfies the exact real-number row (Σ g_i q̇_i) dt ≤ γ (d − m).
    Callers pass Python floats and must first check the inputs lie in those ranges (in_range).
    """
    s = 0.0
    for i in range(len(g)):
        s = s + g[i] * qdot[i]
    lhs = s * dt
    rhs = gamma * (d - m)
    return lhs <= rhs - eps


def in_range(g: list[float], qdot: list[float], dt: float, d: float, m: float, gamma: float,
             c: MonitorConstants = CONSTANTS) -> bool:
    """Whether a row's inputs lie in the ranges the proof covers (outside: the monitor rejects)."""
    return (
        len(g) == len(qdot) <= c.max_terms
        and all(abs(x) <= c.g_abs_max for x in g)
        and all(abs(x) <= c.qdot_abs_max for x in qdot)
        and c.dt_min <= dt <= c.dt_max
        and abs(d) <= c.d_abs_max
        and c.m_min <= m <= c.m_max
        and c.gamma_min <= gamma <= c.gamma_max
    )


# -------------------------------------------------------------------------------------------------
# The rest of the monitor, built around row_holds / in_range (docs/qp.md, "Runtime monitor").
#
# A tick's linear rows, all in the one form  g·q̇·dt ≤ γ (d − m)  that row_holds decides:
#   * face rows: g = v̂ᵀJ_c (the row of the QP), d the element's signed distance, m = margin + radius;
#   * joint rows: g = [+1] with d = q_max,i − q_i and g = [−1] with d = q_i − q_min,i, m = joint margin
#     (one-term rows: Σ over the other, zero, coefficients adds only exact zeros, so this is the
#     same floating-point value as the seven-term row with g = ±e_i).
# d is clamped into [−d_abs_max, d_abs_max] before the check: lowering a large d only makes a row
# stricter, and a d below −d_abs_max marks the row violated either way (recovery then decides).
# dt below dt_min is raised to dt_min (a longer horizon bounds more motion: stricter); a dt above
# dt_max cannot be checked and the tick stops.

import numpy as np  # noqa: E402

Vector = list[float]


@dataclass
class TickRows:
    """The rows of one tick as the monitor sees them (Python floats where row_holds reads them)."""

    G: list[list[float]]      # face-row coefficients g_r
    d: list[float]            # face-row distances (clamped)
    m: list[float]            # face-row margins
    d_up: list[float]         # q_max − q (clamped), per joint
    d_down: list[float]       # q − q_min (clamped), per joint
    m_joint: float
    vmax: list[float]         # |q̇_i| ≤ vmax_i
    dt: float                 # the dt the rows use (max(dt, dt_min))
    gamma: float


def clamp_distance(d: np.ndarray, c: MonitorConstants = CONSTANTS) -> np.ndarray:
    """d clamped into [−d_abs_max, d_abs_max] (see the module note: never less strict on accept)."""
    return np.clip(d, -c.d_abs_max, c.d_abs_max)


def row_dt(dt: float, c: MonitorConstants = CONSTANTS) -> float | None:
    """The dt the rows are checked with: max(dt, dt_min); None when dt > dt_max (not checkable)."""
    if not dt <= c.dt_max:
        return None
    return max(float(dt), c.dt_min)


def rows_in_range(rows: TickRows, qdot: Vector, c: MonitorConstants = CONSTANTS) -> bool:
    """all(in_range(row) for every face and joint row of the tick), evaluated once per quantity.

    Equal to calling in_range on each row (tests/test_monitor.py checks it): every row shares q̇,
    dt and γ, and each row's own inputs are tested against the same bounds.
    """
    n = len(qdot)
    if n > c.max_terms or not (c.dt_min <= rows.dt <= c.dt_max and c.gamma_min <= rows.gamma <= c.gamma_max):
        return False
    if not all(abs(x) <= c.qdot_abs_max for x in qdot):   # written so that NaN fails too
        return False
    if not c.m_min <= rows.m_joint <= c.m_max:
        return False
    for g in rows.G:
        if len(g) != n or not all(abs(x) <= c.g_abs_max for x in g):
            return False
    return (all(abs(x) <= c.d_abs_max for x in rows.d) and all(c.m_min <= x <= c.m_max for x in rows.m)
            and all(abs(x) <= c.d_abs_max for x in rows.d_up)
            and all(abs(x) <= c.d_abs_max for x in rows.d_down))


def first_failing_row(rows: TickRows, qdot: Vector, c: MonitorConstants = CONSTANTS) -> str | None:
    """None when every row accepts q̇ (row_holds, proven), else which row failed first.

    Order: input ranges, joint velocity limits, face rows, joint position rows.
    """
    if not rows_in_range(rows, qdot, c):
        return "inputs outside the proven ranges"
    for i, x in enumerate(qdot):
        if not abs(x) <= rows.vmax[i]:
            return f"joint {i + 1} velocity limit"
    dt, gamma, eps = rows.dt, rows.gamma, c.eps
    for r, g in enumerate(rows.G):
        if not row_holds(g, qdot, dt, rows.d[r], rows.m[r], gamma, eps):
            return f"face row {r}"
    mj = rows.m_joint
    for i, x in enumerate(qdot):
        if not row_holds([1.0], [x], dt, rows.d_up[i], mj, gamma, eps):
            return f"joint {i + 1} upper limit row"
        if not row_holds([-1.0], [x], dt, rows.d_down[i], mj, gamma, eps):
            return f"joint {i + 1} lower limit row"
    return None


def zero_accepted(d: np.ndarray, m: np.ndarray | float, gamma: float, c: MonitorConstants = CONSTANTS) -> np.ndarray:
    """Per row: does row_holds accept q̇ = 0?  i.e. 0 ≤ fl(fl(γ·fl(d − m)) − eps).

    With q̇ = 0 the sum is an exact ±0 and lhs = ±0·dt = ±0, so row_holds reduces to this;
    numpy's elementwise −, ·, − are the same correctly rounded binary64 operations (checked against
    row_holds in tests/test_monitor.py). The current state is *safe* iff every row accepts q̇ = 0.
    """
    return (gamma * (d - m)) - c.eps >= 0.0


def barriers(P: np.ndarray, radius: np.ndarray, in_ws: np.ndarray, ws_lo: np.ndarray, ws_hi: np.ndarray,
             ko_lo: np.ndarray, ko_hi: np.ndarray) -> np.ndarray:
    """The true clearances of every control point to every fixture, (k, 1 + K), metres.

    Column 0: the workspace, min over its faces of (distance inside − radius) (+inf for a point not
    kept in the workspace); column 1 + j: keep-out j, max over its faces of the outside distance,
    minus the radius. A value ≥ 0 means that fixture is not breached by that point's ball's
    face-distance test (max face distance ≤ Euclidean distance, so this is conservative).
    """
    r = radius[:, None]
    ws = np.minimum(P - ws_lo, ws_hi - P).min(axis=1)
    ws = np.where(in_ws, ws - radius, np.inf)
    if len(ko_lo):
        D = np.maximum(P[:, None, :] - ko_hi[None], ko_lo[None] - P[:, None, :]).max(axis=2) - r
        return np.concatenate((ws[:, None], D), axis=1)
    return ws[:, None]
