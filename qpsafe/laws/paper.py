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

    Eq. 10 and eq. 11 are evaluated on the elements that apply them only (usually none or a few):
    each element's sum ``where(slowing, eq. 10, 0) + where(pushing, eq. 11, 0)`` is the same
    elementwise arithmetic as over all of them, and every other element's is 0.0 + 0.0.
    """
    d = planes.distance(p)
    alpha = planes.vhat @ v_des
    near = planes.in_footprint(p) & (d >= 0.0)
    slowing = near & (d < k.slowdown_distance) & (alpha >= 0.0)
    pushing = near & (d < k.pushback_distance)
    gain = np.zeros(len(d))
    act = np.flatnonzero(slowing | pushing)
    if act.size:
        a, da = alpha[act], d[act]
        gain[act] = (np.where(slowing[act], slowdown_gain(a, da, k.slowdown_distance), 0.0)
                     + np.where(pushing[act], pushback_gain(da, k.pushback_distance, k.pushback_speed), 0.0))
    v_cmd = v_des + gain @ planes.vhat
    return PaperResult(v_cmd, d, alpha, slowing, pushing)
