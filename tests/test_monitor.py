"""The monitor around row_holds: range check, the q̇ = 0 rule, the row order. (The clearances the
monitor judges by are the barriers' own, tested in tests/test_barrier_kinds.py and
tests/test_barriers.py; the old Clearances map and barriers() function were removed with RowSet.)"""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qpsafe.monitor import (CONSTANTS, RowCheck, TickRows, clamp_distance, first_failing_row, in_range,
                            row_dt, row_holds, rows_in_range, static_in_range, zero_accepted)

C = CONSTANTS


def random_rows(rng, n=7, R=5, scale=1.0):
    G = (rng.uniform(-2.05, 2.05, (R, n)) * scale).tolist()
    return TickRows(G, rng.uniform(-4.05, 4.05, R).tolist(), rng.uniform(-0.01, 1.01, R).tolist(),
                    rng.uniform(-4.02, 4.02, n).tolist(), rng.uniform(-4.02, 4.02, n).tolist(),
                    float(rng.uniform(-0.01, 1.01)), [4.0] * n, float(rng.choice([0.0005, 0.002, 0.02, 0.2])),
                    float(rng.uniform(-0.01, 1.01)))


def test_rows_in_range_equals_in_range_on_every_row(rng):
    agree = {True: 0, False: 0}
    for _ in range(3000):
        rows = random_rows(rng, scale=rng.choice([0.5, 1.0]))
        qd = rng.uniform(-4.02, 4.02, 7) * rng.choice([0.5, 1.0])
        qd = qd.tolist()
        every = (all(in_range(g, qd, rows.dt, rows.d[r], rows.m[r], rows.gamma) for r, g in enumerate(rows.G))
                 and all(in_range([1.0], [x], rows.dt, rows.d_up[i], rows.m_joint, rows.gamma) for i, x in enumerate(qd))
                 and all(in_range([-1.0], [x], rows.dt, rows.d_down[i], rows.m_joint, rows.gamma) for i, x in enumerate(qd))
                 and all(abs(x) <= C.qdot_abs_max for x in qd))
        got = rows_in_range(rows, qd)
        assert got == every
        fast = dataclasses.replace(rows, n=7, static_ok=static_in_range(
            np.array(rows.G), np.array(rows.d), np.array(rows.m), np.array(rows.d_up), np.array(rows.d_down),
            rows.m_joint, rows.dt, rows.gamma))
        assert rows_in_range(fast, qd) == every          # the once-per-tick numpy half agrees too
        agree[got] += 1
    assert agree[True] > 20 and agree[False] > 20   # both outcomes exercised


def test_nan_is_out_of_range():
    rows = TickRows([[0.1] * 7], [0.5], [0.02], [1.0] * 7, [1.0] * 7, 0.0, [4.0] * 7, 0.02, 0.1)
    assert rows_in_range(rows, [0.0] * 7)
    assert not rows_in_range(rows, [0.0] * 6 + [float("nan")])
    assert first_failing_row(rows, [0.0] * 6 + [float("nan")]) == "inputs outside the proven ranges"


@given(st.floats(-4, 4), st.floats(0, 1), st.floats(0, 1))
@settings(max_examples=400, deadline=None)
def test_zero_accepted_is_row_holds_at_zero(d, m, gamma):
    want = row_holds([0.3, -1.2, 0.0, 2.0, 0.5, -0.7, 1.1], [0.0] * 7, 0.02, d, m, gamma)
    assert bool(zero_accepted(np.array([d]), np.array([m]), gamma)[0]) == want


def test_zero_accepted_edge():
    # exactly on the margin: fl(γ (d − m)) − eps < 0 → not accepted (the edge case of docs/qp.md)
    assert not zero_accepted(np.array([0.02]), np.array([0.02]), 0.1)[0]
    assert zero_accepted(np.array([0.02 + 1e-9]), np.array([0.02]), 0.1)[0]


def test_first_failing_row_names_the_row_and_matches_the_exact_row(rng):
    fails = 0
    for _ in range(2000):
        n = 7
        G = rng.uniform(-1, 1, (4, n))
        qd = rng.uniform(-1, 1, n)
        dt = 0.02
        d = rng.uniform(-0.05, 0.3, 4)
        rows = TickRows(G.tolist(), d.tolist(), [0.02] * 4, [1.0] * n, [1.0] * n, 0.0, [2.0] * n, dt, 0.2)
        why = first_failing_row(rows, qd.tolist())
        exact = (G @ qd) * dt <= 0.2 * (d - 0.02)
        if why is None:
            assert exact.all()   # accepted ⇒ the real-number rows hold (here up to numpy's rounding)
        else:
            fails += 1
            r = int(why.split()[-1])
            assert not row_holds(G[r].tolist(), qd.tolist(), dt, d[r], 0.02, 0.2)
    assert fails > 100


def test_joint_rows_and_velocity_limits():
    rows = TickRows([], [], [], [0.01] * 7, [0.01] * 7, 0.0, [1.0] * 7, 0.02, 0.5)
    assert first_failing_row(rows, [0.0] * 7) is None
    # q̇ dt ≤ γ (q_max − q): 0.25 rad/s · 0.02 s = 0.005 ≤ 0.5·0.01 → on the edge; 0.26 fails
    assert first_failing_row(rows, [0.24] + [0.0] * 6) is None
    assert first_failing_row(rows, [0.26] + [0.0] * 6) == "joint 1 upper limit row"
    assert first_failing_row(rows, [0.0, -0.26] + [0.0] * 5) == "joint 2 lower limit row"
    assert first_failing_row(rows, [0.0] * 6 + [1.5]) == "joint 7 velocity limit"


def test_dt_rule():
    assert row_dt(C.dt_max * 1.01) is None
    assert row_dt(1e-5) == C.dt_min          # a shorter tick is checked over dt_min: stricter
    assert row_dt(0.02) == 0.02


def test_raising_dt_is_unsound_for_a_row_inside_its_margin():
    """Why recovery refuses dt < dt_min (proofs/Monitor.v row_exact_dt_mono needs S ≥ 0 or
    γ(d − m) ≥ 0): moving away (S < 0) inside the margin, the row passes at dt_min, not at dt."""
    g, qd, d, m, gamma, dt = [1.0], [-1.0], 0.0, C.dt_min / 2, 1.0, C.dt_min / 4
    assert row_holds(g, qd, C.dt_min, d, m, gamma)          # checked at the raised dt: accepted
    assert not (g[0] * qd[0]) * dt <= gamma * (d - m)       # the exact row at the true dt: broken
    # recovery's form of a violated row (d = m, right side 0) stays sound at the raised dt
    assert row_holds(g, qd, C.dt_min, m, m, gamma) and (g[0] * qd[0]) * dt <= 0.0


def scalar_lhs(g, qdot, dt):
    """row_holds' own lhs, the same statements (tests/test_proof_binding.py binds the order)."""
    s = 0.0
    for i in range(len(g)):
        s = s + g[i] * qdot[i]
    return s * dt


def edge_floats(rng, size, lim):
    pool = np.array([0.0, -0.0, lim, -lim, 5e-324, -5e-324, 2.2250738585072014e-308, 1.0, -1.0,
                     np.nextafter(lim, 0), -np.nextafter(lim, 0), 0.1, 1 / 3])
    out = rng.uniform(-lim, lim, size) * rng.choice([1.0, 1e-8, 1e-150], size)
    pick = rng.random(size) < 0.3
    out[pick] = rng.choice(pool, int(pick.sum()))
    return out


def test_rowcheck_is_bit_identical_to_row_holds(rng):
    """RowCheck (numpy, all rows at once) decides and rounds every row exactly as row_holds."""
    import struct

    bits = lambda v: struct.pack("<d", float(v))   # noqa: E731 — equal bits, signed zeros too
    accepted = rejected = 0
    for trial in range(1500):
        n = int(rng.integers(1, C.max_terms + 1))
        R = int(rng.integers(0, 25))
        G = edge_floats(rng, (R, n), C.g_abs_max).reshape(R, n)
        qd = edge_floats(rng, n, C.qdot_abs_max)
        dt = float(rng.choice([C.dt_min, C.dt_max, 0.02, rng.uniform(C.dt_min, C.dt_max)]))
        gamma = float(rng.choice([0.0, 1.0, rng.uniform(0, 1)]))
        m = rng.uniform(0, 0.1, R + 2 * n)
        if trial % 2:      # near the boundary: d with γ(d − m) within a few eps of the row's lhs
            lhs = np.array([scalar_lhs(G[r], qd, dt) for r in range(R)] + list(qd * dt) + list(-qd * dt))
            d = m + lhs / max(gamma, 1e-3) + rng.choice([-2, -1, 0, 1, 2], R + 2 * n) * C.eps
        else:
            d = edge_floats(rng, R + 2 * n, C.d_abs_max)
        d = np.clip(d, -C.d_abs_max, C.d_abs_max)
        rhs_eps = gamma * (d - m) - C.eps
        chk = RowCheck(R, n)
        got = chk.holds(G, qd, dt, rhs_eps).copy()
        L = chk.L
        ql = qd.tolist()
        for r in range(R):
            g = G[r].tolist()
            assert bits(L[r]) == bits(scalar_lhs(g, ql, dt))
            assert got[r] == row_holds(g, ql, dt, float(d[r]), float(m[r]), gamma)
        for i, x in enumerate(ql):
            for k, g in ((R + i, [1.0]), (R + n + i, [-1.0])):
                assert bits(L[k]) == bits(scalar_lhs(g, [x], dt))
                assert got[k] == row_holds(g, [x], dt, float(d[k]), float(m[k]), gamma)
        accepted += int(got.sum())
        rejected += int((~got).sum())
    assert accepted > 1000 and rejected > 1000


def test_clamp_only_makes_accepting_stricter(rng):
    d = rng.uniform(-10, 10, 1000)
    dc = clamp_distance(d)
    assert np.all(np.abs(dc) <= C.d_abs_max)
    assert np.all(dc[d > 0] <= d[d > 0])      # a positive distance is never raised
    assert np.all((dc < 0) == (d < 0))        # violated rows stay violated
