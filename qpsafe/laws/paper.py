"""Paper mode: the slow-down and push-back law of Wester et al., eq. 10-12, summed over elements.

For every planar element e (see :mod:`qpsafe.fixtures`), with α_e = V_des · v̂_e the component of
the user's velocity toward the element and d_e its distance:

  eq. 10  V_s,e  = −α_e (1 − √(d_e / d*)) v̂_e
  eq. 11  V_pb,e = −s ((d_c* − d_e) / d_c*)² v̂_e        (s = pushback_speed, m/s)
  eq. 12  V_s,e applies when 0 ≤ d_e < d* and α_e ≥ 0;  V_pb,e applies when 0 ≤ d_e < d_c*;
          outside those cases the element adds nothing (including d_e < 0: past the plane).

"the velocity reductions due to each safety region are added together" (Sec. II-C), so
V_cmd = V_des + Σ_e (V_s,e + V_pb,e), every α_e taken from the same V_des. An element takes part
only while the point projects inside its face rectangle (its footprint).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..fixtures import Planes


@dataclass(frozen=True)
class PaperParams:
    slowdown_distance: float  # d*
    pushback_distance: float  # d_c*
    pushback_speed: float     # s


@dataclass(frozen=True)
class PaperResult:
    v_cmd: np.ndarray     # (3,) the limited velocity command of eq. 12
    distance: np.ndarray  # (F,) d_e
    alpha: np.ndarray     # (F,) α_e
    slowing: np.ndarray   # (F,) bool, V_s,e applied
    pushing: np.ndarray   # (F,) bool, V_pb,e applied


def slowdown_gain(alpha: np.ndarray, d: np.ndarray, d_star: float) -> np.ndarray:
    """Eq. 10 as the signed length along v̂: −α (1 − √(d/d*)), for d ≥ 0."""
    return -alpha * (1.0 - np.sqrt(np.maximum(d, 0.0) / d_star))


def pushback_gain(d: np.ndarray, d_c: float, speed: float) -> np.ndarray:
    """Eq. 11 as the signed length along v̂: −s ((d_c* − d)/d_c*)²."""
    r = (d_c - d) / d_c
    return -speed * r * r


def paper_velocity(p: np.ndarray, v_des: np.ndarray, planes: Planes, k: PaperParams) -> PaperResult:
    """Eq. 12 over every planar element, reductions summed: the V_cmd that feeds eq. 8.

    Only an element with 0 ≤ d_e < d* or 0 ≤ d_e < d_c* can apply eq. 10 or eq. 11: those few (usually
    none) are tested for their footprint and evaluated one by one, each with the same arithmetic as
    the vectorised ``where(slowing, eq. 10, 0) + where(pushing, eq. 11, 0)``; every other element's
    reduction is 0.0 (tests/test_paper_speed.py holds the two bit for bit).
    """
    d = planes.distance(p)
    alpha = planes.vhat @ v_des
    n = len(d)
    slowing, pushing, gain = np.zeros(n, bool), np.zeros(n, bool), np.zeros(n)
    cand = ((d >= 0.0) & ((d < k.slowdown_distance) | (d < k.pushback_distance))).nonzero()[0]
    if cand.size:
        xyz = np.asarray(p, dtype=float).tolist()
        for e in cand.tolist():
            if not planes.footprint_holds(e, xyz):
                continue
            de, ae = d[e], alpha[e]
            s = bool(de < k.slowdown_distance and ae >= 0.0)
            u = bool(de < k.pushback_distance)
            slowing[e], pushing[e] = s, u
            gain[e] = ((slowdown_gain(ae, de, k.slowdown_distance) if s else 0.0)
                       + (pushback_gain(de, k.pushback_distance, k.pushback_speed) if u else 0.0))
    v_cmd = v_des + gain @ planes.vhat
    return PaperResult(v_cmd, d, alpha, slowing, pushing)
