"""The monitor's range checks at the edges of the proven ranges (proofs/constants.toml).

The proof covers closed ranges: every bound is itself inside (dt = dt_min, |g| = g_abs_max, m = m_max,
...), the next binary64 number beyond it is not, and NaN is never inside. The reference is the
definition: a tick is in range iff ``in_range`` holds on each of its rows (the face rows g_r with
d_r, m_r; per joint the one-term rows [+1] with q_max − q and [−1] with q − q_min, margin m_joint).
``static_in_range`` (the q̇-independent half, numpy) and ``rows_in_range`` (with and without the
static verdict) must agree with it on every quantity, at every index, on both sides of each bound.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from qpsafe.monitor import CONSTANTS as C
from qpsafe.monitor import (TickRows, first_failing_row, in_range, row_holds, rows_in_range, static_in_range,
                            zero_accepted)

N = 7      # joints
R = 3      # face rows


def _good():
    """A tick well inside every range."""
    return dict(G=np.full((R, N), 0.1), d=np.full(R, 0.3), m=np.full(R, 0.02), d_up=np.full(N, 0.5),
                d_down=np.full(N, 0.5), m_joint=0.001, dt=0.02, gamma=0.5, qdot=np.full(N, 0.1))


def _reference(t) -> bool:
    """all(in_range(row)) over the tick's face and joint rows: the definition."""
    q = [float(x) for x in t["qdot"]]
    ok = True
    for r in range(len(t["d"])):
        ok &= in_range([float(x) for x in t["G"][r]], q, t["dt"], float(t["d"][r]), float(t["m"][r]), t["gamma"])
    for i in range(len(q)):
        ok &= in_range([1.0], [q[i]], t["dt"], float(t["d_up"][i]), t["m_joint"], t["gamma"])
        ok &= in_range([-1.0], [q[i]], t["dt"], float(t["d_down"][i]), t["m_joint"], t["gamma"])
    return bool(ok)


def _static(t) -> bool:
    return static_in_range(t["G"], t["d"], t["m"], t["d_up"], t["d_down"], t["m_joint"], t["dt"], t["gamma"])


def _rows(t, with_static: bool) -> TickRows:
    rows = TickRows([list(map(float, g)) for g in t["G"]], list(map(float, t["d"])), list(map(float, t["m"])),
                    list(map(float, t["d_up"])), list(map(float, t["d_down"])), t["m_joint"],
                    [C.qdot_abs_max] * N, t["dt"], t["gamma"])
    if with_static:
        rows.static_ok, rows.n = _static(t), t["G"].shape[1]
    return rows


# (field, lower bound, upper bound): the closed range each quantity must lie in
SCALARS = [("dt", C.dt_min, C.dt_max), ("gamma", C.gamma_min, C.gamma_max), ("m_joint", C.m_min, C.m_max)]
ARRAYS = [("G", -C.g_abs_max, C.g_abs_max), ("d", -C.d_abs_max, C.d_abs_max), ("m", C.m_min, C.m_max),
          ("d_up", -C.d_abs_max, C.d_abs_max), ("d_down", -C.d_abs_max, C.d_abs_max),
          ("qdot", -C.qdot_abs_max, C.qdot_abs_max)]


def _edges(lo: float, hi: float):
    """(value, inside?) at each bound, one ulp beyond each, and NaN."""
    return [(lo, True), (hi, True), (math.nextafter(lo, -math.inf), False), (math.nextafter(hi, math.inf), False),
            (math.nan, False)]


def _check(t, inside: bool, what: str):
    assert _reference(t) is inside, what              # the definition itself, as the test reads it
    if what.startswith("qdot"):                       # q̇ is not part of the static half
        assert _static(t), what
    else:
        assert _static(t) is inside, what
    for with_static in (False, True):
        rows = _rows(t, with_static)
        assert rows_in_range(rows, list(map(float, t["qdot"]))) is inside, (what, with_static)
        why = first_failing_row(rows, list(map(float, t["qdot"])))
        assert (why == "inputs outside the proven ranges") is (not inside), (what, with_static, why)


def test_a_tick_well_inside_is_in_range():
    _check(_good(), True, "good")


@pytest.mark.parametrize("field, lo, hi", SCALARS, ids=[s[0] for s in SCALARS])
def test_each_scalar_bound_is_inside_and_one_ulp_beyond_is_not(field, lo, hi):
    for value, inside in _edges(lo, hi):
        t = _good()
        t[field] = value
        _check(t, inside, f"{field} = {value!r}")


@pytest.mark.parametrize("field, lo, hi", ARRAYS, ids=[a[0] for a in ARRAYS])
def test_each_entry_at_its_bound_is_inside_and_one_ulp_beyond_is_not(field, lo, hi):
    """Every index of every array (every face row and column of G, every joint), both bounds."""
    shape = _good()[field].shape
    for idx in np.ndindex(*shape):
        for value, inside in _edges(lo, hi):
            t = _good()
            t[field] = t[field].copy()
            t[field][idx] = value
            _check(t, inside, f"{field}{list(idx)} = {value!r}")


def test_every_entry_of_every_array_at_its_bound_at_once_is_inside():
    """All quantities at their upper (then lower) bounds together: still inside."""
    for pick in (0, 1):
        t = _good()
        for field, lo, hi in SCALARS:
            t[field] = (lo, hi)[pick]
        for field, lo, hi in ARRAYS:
            t[field] = np.full(t[field].shape, (lo, hi)[pick])
        _check(t, True, f"all at bound {pick}")


def test_dt_and_gamma_are_checked_whatever_the_static_verdict_says():
    """rows_in_range checks the per-tick dt and γ itself before it trusts static_ok."""
    t = _good()
    for field, lo, hi in SCALARS[:2]:
        for value, inside in _edges(lo, hi):
            rows = _rows(t, True)
            setattr(rows, field, value)
            assert rows_in_range(rows, [0.0] * N) is inside, (field, value)


@pytest.mark.parametrize("joint", range(N))
def test_a_joint_exactly_at_its_velocity_limit_is_accepted_and_one_ulp_over_is_not(joint):
    """|q̇_i| ≤ vmax_i is closed, on every joint and in both directions; each joint has its own limit."""
    vmax = [0.5 + 0.25 * i for i in range(N)]
    rows = TickRows([], [], [], [1.0] * N, [1.0] * N, 0.0, vmax, 0.02, 1.0)
    for sign in (1.0, -1.0):
        q = [0.0] * N
        q[joint] = sign * vmax[joint]
        assert first_failing_row(rows, q) is None
        q[joint] = sign * math.nextafter(vmax[joint], math.inf)
        assert first_failing_row(rows, q) == f"joint {joint + 1} velocity limit"


def test_the_zero_command_is_accepted_exactly_at_the_rounding_allowance():
    """q̇ = 0 is accepted iff 0 ≤ fl(γ(d − m)) − eps, equality included: d − m = eps exactly with
    γ = 1 is accepted (by row_holds and zero_accepted alike), one ulp less is not."""
    g = [0.3, -1.2, 0.0, 2.0, 0.5, -0.7, 1.1]
    for m in (0.0, 0.5):
        d = m + C.eps
        assert (1.0 * (d - m)) - C.eps == 0.0                # the edge is hit exactly in binary64
        assert in_range(g, [0.0] * N, 0.02, d, m, 1.0)
        assert row_holds(g, [0.0] * N, 0.02, d, m, 1.0)
        assert bool(zero_accepted(np.array([d]), np.array([m]), 1.0)[0])
        below = math.nextafter(d, 0.0)
        assert not row_holds(g, [0.0] * N, 0.02, below, m, 1.0)
        assert not bool(zero_accepted(np.array([below]), np.array([m]), 1.0)[0])
