"""Runtime monitor: independent checks of a proposed joint command (the Simplex monitor).

The linear row check is small on purpose: it is the function the proofs are about. Its scalar
evaluation order and its rounding allowance ``eps`` are fixed in ``proofs/constants.toml``.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

from .data import CONSTANTS_FILE  # package data: qpsafe/data/constants.toml (proofs/constants.toml in the checkout)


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


def path_bound(w: list[float], qdot: list[float], dt: float) -> float:
    """D = fl(fl(Σ w_i |q̇_i|) · dt), the sum from 0.0 left to right: proofs/PathFloat.v ``D_fl``
    (``path_D_float``: within eD ≈ 1.3e-14 m of the exact D over its ranges) — the path check's
    bound on how far any guarded point moves in one tick (qpsafe.qpmode.QPMode._clear). Written out,
    not ``w @ |q̇|``: numpy hands a dot to BLAS, whose order and FMA use are not the proven ones."""
    s = 0.0
    for i in range(len(w)):
        s = s + w[i] * abs(qdot[i])
    return s * dt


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
# d is clamped into [−d_abs_max, d_abs_max] before the check and dt below dt_min raised to dt_min.
# Lowering a large d only makes a row stricter (proofs/Monitor.v row_exact_d_mono). Raising dt, and
# raising a d below −d_abs_max, are sound only for a row with γ(d − m) ≥ 0 or Σ g q̇ ≥ 0
# (row_exact_dt_mono): true on every row of a safe state, not in recovery, which therefore stops
# on such a tick (qpsafe.qpmode). A dt above dt_max cannot be checked and the tick stops.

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
    static_ok: bool | None = None   # the q̇-independent half of the range check, once per tick
    n: int = -1                     # the row length static_in_range saw (with static_ok)


def static_in_range(G: np.ndarray, d: np.ndarray, m: np.ndarray, d_up: np.ndarray, d_down: np.ndarray,
                    m_joint: float, dt: float, gamma: float, c: MonitorConstants = CONSTANTS) -> bool:
    """The part of all(in_range(row)) that does not depend on q̇, in numpy, once per tick.

    NaN fails every comparison here, as in in_range. Checked against in_range in the tests.
    """
    n = G.shape[1] if G.ndim == 2 else len(d_up)
    return bool(
        n <= c.max_terms
        and len(d_up) == len(d_down) == n
        and c.dt_min <= dt <= c.dt_max
        and c.gamma_min <= gamma <= c.gamma_max
        and c.m_min <= m_joint <= c.m_max
        and (G.size == 0 or np.abs(G).max() <= c.g_abs_max)
        and (d.size == 0 or (np.abs(d).max() <= c.d_abs_max and m.min() >= c.m_min and m.max() <= c.m_max))
        and np.abs(d_up).max() <= c.d_abs_max and np.abs(d_down).max() <= c.d_abs_max
    )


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
    if rows.static_ok is not None:            # set by static_in_range, which also checked len(g) == n
        return rows.static_ok and rows.n == n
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
    up, down = _PLUS, _MINUS
    for i, x in enumerate(qdot):
        xi = [x]
        if not row_holds(up, xi, dt, rows.d_up[i], mj, gamma, eps):
            return f"joint {i + 1} upper limit row"
        if not row_holds(down, xi, dt, rows.d_down[i], mj, gamma, eps):
            return f"joint {i + 1} lower limit row"
    return None


_PLUS, _MINUS = [1.0], [-1.0]   # the one-term joint rows' g (row_holds only reads them)


class RowCheck:
    """row_holds on every row of a tick at once, in numpy: the same binary64 operations, same order.

    Rows: the face rows of G (R, n), then the joint rows g = [+1] and g = [−1] per joint, as in
    :func:`first_failing_row`. For face row r the scalar loop computes s = 0.0, s = s + g_r0·q̇_0,
    ..., s = s + g_r,n−1·q̇_n−1, lhs = s·dt. Here T[:, 0] = 0.0, T[:, 1 + i] = G[:, i]·q̇_i (one
    correctly rounded product per element), np.add.accumulate along the row (defined as the
    recurrence out_j = out_{j−1} + T_j, left to right; accumulate is never pairwise, unlike
    np.sum), then ·dt: per row the very same operations on the same operands (numpy's elementwise
    ufuncs do not contract into FMA). Joint rows: 0.0 + 1.0·x = 0.0 + x and 0.0 + (−1.0)·x = 0.0 − x,
    times dt. ``rhs_eps`` is fl(fl(γ·fl(d − m)) − eps) per row, computed once per tick. row_holds
    stays the reference (it is what the proofs bind); tests/test_monitor.py checks this twin
    against it bit for bit on random and edge inputs.
    """

    def __init__(self, R: int, n: int):
        self.R, self.n = R, n
        self.T = np.zeros((R, n + 1))          # column 0 stays 0.0: the loop's initial s
        self.A = np.empty((R, n + 1))
        self.L = np.empty(R + 2 * n)           # lhs of every row: faces, joint up, joint down

    def lhs(self, G: np.ndarray, qdot: np.ndarray, dt: float) -> np.ndarray:
        """fl((Σ g_i q̇_i)·dt) of every row, in row_holds' order (a view of a reused buffer)."""
        R, n, L = self.R, self.n, self.L
        if R:
            np.multiply(G, qdot, out=self.T[:, 1:])
            np.add.accumulate(self.T, axis=1, out=self.A)
            np.multiply(self.A[:, n], dt, out=L[:R])
        up = L[R:R + n]
        np.add(qdot, 0.0, out=up)              # s = 0.0 + 1.0·x
        np.subtract(0.0, qdot, out=L[R + n:])  # s = 0.0 + (−1.0)·x = 0.0 − x (the same rounding)
        up *= dt
        L[R + n:] *= dt
        return L

    def holds(self, G: np.ndarray, qdot: np.ndarray, dt: float, rhs_eps: np.ndarray) -> np.ndarray:
        """Per row, row_holds(g, q̇, dt, d, m, γ): lhs ≤ rhs − eps (bool array, faces then joints)."""
        return self.lhs(G, qdot, dt) <= rhs_eps


def zero_accepted(d: np.ndarray, m: np.ndarray | float, gamma: float, c: MonitorConstants = CONSTANTS) -> np.ndarray:
    """Per row: does row_holds accept q̇ = 0?  i.e. 0 ≤ fl(fl(γ·fl(d − m)) − eps).

    With q̇ = 0 the sum is an exact ±0 and lhs = ±0·dt = ±0, so row_holds reduces to this;
    numpy's elementwise −, ·, − are the same correctly rounded binary64 operations (checked against
    row_holds in tests/test_monitor.py). The current state is *safe* iff every row accepts q̇ = 0.
    """
    return (gamma * (d - m)) - c.eps >= 0.0

