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
