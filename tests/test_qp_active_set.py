"""The last solve's active set, continued by dual steps before ProxSuite (qpsafe.laws.qp: kkt_optimum,
continue_active_set, ProxQP.solve).

A set's KKT point is the QP's optimum exactly when it is primal feasible with every multiplier ≥ 0;
a wrong set (a slack row forced active, an active row left out) never passes. On QP mode's own
constrained problems the answer is the one ProxSuite + polish gives, and a set that no longer holds
goes to ProxSuite. The compiled tick does the same (same status, same answers).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pytest

import qpsafe
from qpsafe.laws import qp as law
from qpsafe.laws.qp import LAST_ACTIVE_SET, ActiveSet, ProxQP, QPParams, kkt_optimum

ROOT = Path(__file__).resolve().parent.parent
NONE = np.zeros(0, int)


def _random_qp(rng: np.random.Generator, n: int = 7, m: int = 20):
    """A strictly convex QP whose optimum has some rows active (the unconstrained minimiser is far out)."""
    A = rng.normal(size=(n, n))
    H = A @ A.T + 0.1 * np.eye(n)
    C = rng.normal(size=(m, n))
    u = rng.uniform(0.1, 1.0, m)
    g = -H @ (rng.normal(size=n) * 5.0)
    return H, g, C, u, np.full(n, -1.0), np.full(n, 1.0)


def _exact(H, g, C, u, lb, ub):
    """The optimum by an independent active-set solver (qpsolvers' quadprog)."""
    import qpsolvers

    return np.asarray(qpsolvers.solve_qp(H, g, C, u, lb=lb, ub=ub, solver="quadprog"), float)


def _set_at(x, C, u, lb, ub, tol=1e-9) -> ActiveSet:
    return ActiveSet(np.flatnonzero(u - C @ x < tol), np.flatnonzero(ub - x < tol), np.flatnonzero(x - lb < tol))


def test_the_kkt_point_of_the_optimums_active_set_is_the_optimum_and_a_wrong_set_never_passes():
    rng = np.random.default_rng(7)
    seen = wrong = 0
    for _ in range(60):
        H, g, C, u, lb, ub = _random_qp(rng)
        x = _exact(H, g, C, u, lb, ub)
        A = _set_at(x, C, u, lb, ub)
        if A.size == 0 or A.size > 7:
            continue
        seen += 1
        xp = kkt_optimum(H, g, C, u, lb, ub, A, 0.0)
        assert xp is not None and np.abs(xp - x).max() <= 1e-7
        slack = np.flatnonzero(u - C @ x > 1e-3)         # a row clearly not active, forced active
        if len(slack) and A.size < 7:
            forced = A._replace(rows=np.sort(np.append(A.rows, slack[0])))
            assert kkt_optimum(H, g, C, u, lb, ub, forced, 0.0) is None
            wrong += 1
        if len(A.rows):                                   # an active row left out
            assert kkt_optimum(H, g, C, u, lb, ub, A._replace(rows=A.rows[1:]), 0.0) is None
            wrong += 1
    assert seen >= 30 and wrong >= 30


def test_kkt_optimum_refuses_more_constraints_than_variables_a_singular_system_and_nan():
    n = 2
    H, g = np.eye(n), np.array([-2.0, -2.0])
    C, u = np.array([[1.0, 0.0], [1.0, 0.0]]), np.array([1.0, 1.0])
    lb, ub = np.full(n, -5.0), np.full(n, 5.0)
    assert kkt_optimum(H, g, C, u, lb, ub, ActiveSet(np.array([0, 1]), NONE, NONE), 0.0) is None   # singular
    assert kkt_optimum(H, g, C, u, lb, ub, ActiveSet(np.array([0]), np.array([0, 1]), NONE), 0.0) is None  # 3 > 2
    assert kkt_optimum(H, np.array([np.nan, 0.0]), C, u, lb, ub, ActiveSet(np.array([0]), NONE, NONE), 0.0) is None
    # three rows through one point of the plane with ν = ½ each: their KKT system solves, yet a set of
    # more constraints than variables is refused (docstring): ProxSuite decides such a tick
    x0, M = np.array([0.001, 0.299]), np.array([[-0.274, -0.891], [-0.455, -0.992], [0.06, 1.34]])
    three = ActiveSet(np.arange(3), NONE, NONE)
    assert kkt_optimum(np.eye(2), -x0 - M.T @ np.full(3, 0.5), M, M @ x0, np.full(2, -9.0), np.full(2, 9.0),
                       three, 0.0) is None
    x = kkt_optimum(H, g, C, u, lb, ub, ActiveSet(np.array([0]), NONE, NONE), 0.0)
    assert x is not None and x.tolist() == [1.0, 2.0]


def test_a_multiplier_below_minus_the_tolerance_is_refused():
    """ν ≥ −dual_tol: the row x₀ ≤ 1 forced active while the optimum is x₀ = 0.5 has ν = −0.5."""
    H, g = np.eye(1), np.array([-0.5])
    C, u, lb, ub = np.array([[1.0]]), np.array([1.0]), np.array([-5.0]), np.array([5.0])
    A = ActiveSet(np.array([0]), NONE, NONE)
    assert kkt_optimum(H, g, C, u, lb, ub, A, 0.0) is None
    assert kkt_optimum(H, g, C, u, lb, ub, A, 0.49) is None
    assert kkt_optimum(H, g, C, u, lb, ub, A, 0.51) is not None


def test_a_set_that_no_longer_holds_is_changed_by_dual_steps_and_proxsuite_is_called_past_the_bound(monkeypatch):
    n = 2
    H, C, u = np.eye(n), np.eye(n), np.array([1.0, 1.0])
    lb, ub = np.full(n, -5.0), np.full(n, 5.0)
    qp = ProxQP(n, 2, QPParams())
    r = qp.solve(H, np.array([-3.0, 0.0]), C, u, lb, ub)           # optimum (1, 0): row 0 active
    assert r.ok and r.status == "PROXQP_SOLVED" and r.x.tolist() == [1.0, 0.0]
    r = qp.solve(H, np.array([-4.0, 0.5]), C, u, lb, ub)           # still row 0: no ProxSuite call
    assert r.ok and r.status == LAST_ACTIVE_SET and r.iterations == 0 and r.x.tolist() == [1.0, -0.5]
    r = qp.solve(H, np.array([0.0, -3.0]), C, u, lb, ub)           # row 1 now: row 0 dropped, row 1 added
    assert r.ok and r.status == LAST_ACTIVE_SET and r.iterations == 2 and r.x.tolist() == [0.0, 1.0]
    r = qp.solve(H, np.array([0.5, -2.0]), C, u, lb, ub)
    assert r.status == LAST_ACTIVE_SET and r.iterations == 0 and r.x.tolist() == [-0.5, 1.0]
    monkeypatch.setattr(law, "SET_CHANGES", 1)                      # two changes needed, one allowed
    r = qp.solve(H, np.array([-3.0, 0.0]), C, u, lb, ub)
    assert r.ok and r.status == "PROXQP_SOLVED" and r.x.tolist() == [1.0, 0.0]
    off = ProxQP(n, 2, QPParams(polish=False))                      # without polish, ProxSuite every time
    for gg in ([-3.0, 0.0], [-4.0, 0.5]):
        assert off.solve(H, np.array(gg), C, u, lb, ub).status == "PROXQP_SOLVED"


def test_dual_steps_from_any_start_set_reach_the_optimum_and_return_its_certified_set():
    """continue_active_set from the empty set, the optimum's own set, that set with a slack row forced
    in or an active one left out, and a random subset: the optimum of an independent solver
    (quadprog), with a set whose kkt_optimum is the returned point bit for bit; from the optimum's
    own set no change and step 1's point itself."""
    rng = np.random.default_rng(11)
    seen = 0
    for _ in range(60):
        H, g, C, u, lb, ub = _random_qp(rng)
        x = _exact(H, g, C, u, lb, ub)
        A = _set_at(x, C, u, lb, ub)
        if A.size > 7:
            continue
        starts = [ActiveSet(NONE, NONE, NONE), A, A._replace(rows=A.rows[1:]),
                  ActiveSet(np.sort(rng.choice(len(u), 3, replace=False)), NONE, NONE)]
        slack = np.flatnonzero(u - C @ x > 1e-3)
        if len(slack) and A.size < 7:
            starts.append(A._replace(rows=np.sort(np.append(A.rows, slack[0]))))
        for start in starts:
            r = law.continue_active_set(H, g, C, u, lb, ub, start, 64)
            assert r is not None, (start, A)
            assert np.abs(r.x - x).max() <= 1e-7
            xp = kkt_optimum(H, g, C, u, lb, ub, r.active, 0.0)
            assert xp is not None and xp.tobytes() == r.x.tobytes()
            assert all((np.diff(a) > 0).all() for a in r.active)      # ActiveSet's order: sorted, no repeats
        own = law.continue_active_set(H, g, C, u, lb, ub, A, 0)
        if own is not None:                                         # (A as read off quadprog may be off by rounding)
            assert own.changes == 0 and own.x.tobytes() == kkt_optimum(H, g, C, u, lb, ub, A, 0.0).tobytes()
            seen += 1
    assert seen >= 30


def test_dual_steps_stop_at_their_bound_and_on_an_infeasible_qp_a_nan_or_too_many_rows():
    """max_changes bounds the work: a problem that takes k changes is answered with k and not with
    k − 1. An infeasible QP (x₀ ≤ −1 and −x₀ ≤ −1), a NaN in g, and a start with more rows than
    variables give None (ProxSuite then decides)."""
    H, lb, ub = np.eye(2), np.full(2, -5.0), np.full(2, 5.0)
    C, u = np.eye(2), np.array([1.0, 1.0])
    g = np.array([-3.0, -3.0])                                       # optimum (1, 1): both rows
    start = ActiveSet(NONE, NONE, NONE)
    r = law.continue_active_set(H, g, C, u, lb, ub, start, 2)
    assert r is not None and r.changes == 2 and r.x.tolist() == [1.0, 1.0] and r.active.rows.tolist() == [0, 1]
    assert law.continue_active_set(H, g, C, u, lb, ub, start, 1) is None
    bad = np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([-1.0, -1.0])
    assert law.continue_active_set(H, np.zeros(2), *bad, lb, ub, start, 64) is None
    assert law.continue_active_set(H, np.array([np.nan, 0.0]), C, u, lb, ub, start, 64) is None
    three = ActiveSet(np.array([0, 1]), np.array([0]), NONE)
    assert law.continue_active_set(H, g, C, u, lb, ub, three, 64) is None
    # a dependent start (row 0 twice, as rows 0 and 2): steps begin from the empty set and still arrive
    C3, u3 = np.vstack((C, C[:1])), np.append(u, u[0])
    r = law.continue_active_set(H, g, C3, u3, lb, ub, ActiveSet(np.array([0, 2]), NONE, NONE), 64)
    assert r is not None and r.x.tolist() == [1.0, 1.0]
    assert r.changes == 3 and r.active.rows.tolist() == [0, 1]     # the reset to ∅ is a change, then rows 0, 1 added


def test_a_constraint_held_with_a_zero_multiplier_is_kept():
    """Step 1 drops only negative multipliers: min ½‖x‖² − x₀ with x₀ ≤ 1 has its unconstrained optimum
    exactly on the row, so from the set {row 0} the multiplier is exactly 0 and the set is kept as is."""
    H, C, u, lb, ub = np.eye(2), np.array([[1.0, 0.0]]), np.array([1.0]), np.full(2, -5.0), np.full(2, 5.0)
    r = law.continue_active_set(H, np.array([-1.0, 0.0]), C, u, lb, ub, ActiveSet(np.array([0]), NONE, NONE), 64)
    assert r is not None and r.x.tolist() == [1.0, 0.0] and r.changes == 0 and r.active.rows.tolist() == [0]


@pytest.fixture(scope="module")
def problems():
    from qpsafe import bench

    cfg = qpsafe.load_config("configs/seated.toml")
    qs, vs = bench.trajectory(cfg, 600, 0)
    return cfg, bench.captured_problems(cfg, qs, vs)


def test_on_qp_modes_own_problems_the_last_set_gives_proxsuite_and_polishs_answer(problems):
    """The bench trajectory's constrained ticks: the answer with the last set tried first equals the
    answer of ProxSuite + polish with no set (bit for bit seen; 1e-12 asserted), on most ticks
    without calling ProxSuite."""
    cfg, probs = problems
    n, m = probs[0][0].shape[0], probs[0][2].shape[0]
    warm, ref = ProxQP(n, m, cfg.qp), ProxQP(n, m, cfg.qp)
    used = 0
    for H, g, C, u, lb, ub in probs:
        ref._last = None                                   # the reference: ProxSuite, then polish
        a, b = warm.solve(H, g, C, u, lb, ub), ref.solve(H, g, C, u, lb, ub)
        assert a.ok and b.ok and b.status == "PROXQP_SOLVED"
        assert a.status in (LAST_ACTIVE_SET, "PROXQP_SOLVED")
        assert np.abs(a.x - b.x).max() <= 1e-12
        used += a.status == LAST_ACTIVE_SET
    assert len(probs) > 300 and used >= len(probs) - 2            # ProxSuite on the first (no set yet)


@pytest.mark.native
@pytest.mark.skipif(os.environ.get("QPSAFE_NATIVE", "") == "0", reason="QPSAFE_NATIVE=0: the Python-only pass")
def test_the_native_tick_tries_the_last_set_too_with_the_same_status_and_answers():
    from qpsafe import bench, native
    from qpsafe.controller import SafetyController

    cfg = qpsafe.load_config("configs/seated.toml")
    qs, vs = bench.trajectory(cfg, 400, 0)
    nat, py = SafetyController(cfg, mode="qp"), SafetyController(cfg, mode="qp")
    py.native = None
    assert nat.native is not None
    both = close = stepped = 0
    for q, v in zip(qs, vs):
        a, b = nat.step(q, v, 0.02), py.step(q, v, 0.02)
        d = np.abs(a - b).max()
        assert d <= native.CMD_LOOSE                  # the differential test's bounds (docs/native.md)
        close += d <= native.CMD_TOL
        assert nat.last.solver_status == py.last.solver_status        # the same shortcut or solver, every tick
        if py.last.solver_status == LAST_ACTIVE_SET:
            assert nat.last.iterations == py.last.iterations          # the same changes from the same set
            both += 1
            stepped += py.last.iterations > 0
    assert both > 100 and stepped > 50 and close >= 0.95 * len(qs)
    src = (ROOT / "native" / "tick.cpp").read_text()            # the constant's one value, in both ticks
    tol = float(re.search(r"POLISH_DUAL_TOL = ([0-9.e+-]+);", src).group(1))
    assert tol == law.POLISH_DUAL_TOL
    assert int(re.search(r"constexpr int SET_CHANGES = ([0-9]+);", src).group(1)) == law.SET_CHANGES
    assert float(re.search(r"constexpr double PRIMAL_TOL = ([0-9.e+-]+);", src).group(1)) == law.PRIMAL_TOL == 1e-13


def test_polish_keeps_the_exact_point_when_every_multiplier_is_above_minus_1e_10():
    """polish's dual tolerance (POLISH_DUAL_TOL = 1e-10): min ½x² + g x s.t. x ≤ 1 with ProxSuite's
    answer reporting the row active. Forced onto the row, ν = −(1 + g): at −7e-11 the exact point
    x = 1 is kept (with its set); at −1.3e-10 the solver's own answer is returned (no set)."""
    assert law.POLISH_DUAL_TOL == 1e-10
    H, C, u, lb, ub = np.eye(1), np.array([[1.0]]), np.array([1.0]), np.array([-5.0]), np.array([5.0])
    z = np.array([1e-8, 0.0])                       # the row's dual > 1e-9, the bound's 0
    for nu, kept in ((7e-11, True), (1.3e-10, False)):
        g = np.array([-1.0 + nu])
        x0 = np.array([1.0 - nu])                   # the solver's answer: the unconstrained optimum
        x, A = law.polish(H, g, C, u, lb, ub, x0, z)
        if kept:
            assert x.tolist() == [1.0] and A is not None and A.rows.tolist() == [0]
        else:
            assert x is x0 and A is None


def test_a_solve_reports_its_wall_time_and_proxsuite_starts_from_the_last_answer():
    """SolveResult.seconds is the call's own wall time (qp.time_budget_ms counts it); after the first
    solve (a cold one, from ProxSuite's init) the object is updated and starts from the previous
    answer: the same problem again takes fewer iterations (polish off, so ProxSuite runs each time)."""
    import time

    rng = np.random.default_rng(3)
    H, g, C, u, lb, ub = _random_qp(rng)
    qp = ProxQP(7, len(u), QPParams(polish=False))
    t0 = time.perf_counter()
    first = qp.solve(H, g, C, u, lb, ub)
    wall = time.perf_counter() - t0
    assert first.ok and 0.0 < first.seconds <= wall
    again = qp.solve(H, g, C, u, lb, ub)
    assert again.ok and again.iterations < first.iterations and np.abs(again.x - first.x).max() <= 1e-6
    warm = ProxQP(7, len(u), QPParams())                  # polish on: the second answer is the last set's
    warm.solve(H, g, C, u, lb, ub)
    t0 = time.perf_counter()
    r = warm.solve(H, g, C, u, lb, ub)
    wall = time.perf_counter() - t0
    assert r.status == LAST_ACTIVE_SET and 0.0 < r.seconds <= wall


def test_the_active_set_is_read_off_duals_above_1e_9_and_slacks_below_1e_4():
    """active_set: a face row is active when its dual is > 1e-9 and its slack u − C x < 1e-4; an upper
    bound when its dual is > 1e-9 and ub − x < 1e-4; a lower one when its dual is < −1e-9 and
    x − lb < 1e-4 (ProxSuite's box duals carry the sign of the side)."""
    from qpsafe.laws.qp import active_set

    C = np.eye(3)
    x = np.zeros(3)
    lb, ub = np.array([-7e-5, -1.3e-4, -7e-5]), np.array([7e-5, 1.3e-4, 2e-9])
    u = np.array([7e-5, 1.3e-4, 7e-5])
    z = np.array([2e-9, 2e-9, 1e-9,   2e-9, 2e-9, -2e-9])
    A = active_set(C, u, lb, ub, x, z)
    assert A.rows.tolist() == [0] and A.upper.tolist() == [0] and A.lower.tolist() == [2]
    B = active_set(C, u, lb, ub, x, -z)          # the duals' signs flipped: only lower bounds can be active
    assert B.rows.tolist() == [] and B.upper.tolist() == [2] and B.lower.tolist() == [0]
    assert A.size == 3 and B.size == 2 and ActiveSet(NONE, NONE, NONE).size == 0
    # each threshold exactly, the other condition clearly met: per component, a dual of exactly 1e-9
    # (slack 0), a slack of exactly 1e-4 (dual 5e-9), and both clearly met (the only one active)
    lim = np.array([0.0, 1e-4, 0.0])
    up = active_set(C, lim, -lim, lim, x, np.array([1e-9, 5e-9, 5e-9] * 2))
    assert up.rows.tolist() == [2] and up.upper.tolist() == [2] and up.lower.tolist() == []
    down = active_set(C, lim, -lim, lim, x, np.array([1e-9, 5e-9, 5e-9, -1e-9, -5e-9, -5e-9]))
    assert down.rows.tolist() == [2] and down.upper.tolist() == [] and down.lower.tolist() == [2]


def test_the_certificate_accepts_exactly_up_to_1e_13_outside_and_a_multiplier_of_exactly_zero():
    """kkt_optimum's primal tolerance is 1e-13 on every row and bound, both sides, the last row too, and
    with one row (m = 1) the row is checked; ν = 0 exactly passes (dual_tol 0: ν ≥ −0)."""
    one, wide = np.eye(1), (np.array([-5.0]), np.array([5.0]))
    empty = ActiveSet(NONE, NONE, NONE)
    for ub in (0.25, 1.0):                  # the unconstrained optimum exactly 1e-13 above ub, then more
        for over, ok in ((1e-13, True), (2e-13, False)):
            x = kkt_optimum(one, np.array([-(ub + over)]), np.zeros((0, 1)), np.zeros(0), np.array([-5.0]),
                            np.array([ub]), empty, 0.0)
            assert (x is not None) == ok, (ub, over)
            x = kkt_optimum(one, np.array([ub + over]), np.zeros((0, 1)), np.zeros(0), np.array([-ub]),
                            np.array([5.0]), empty, 0.0)
            assert (x is not None) == ok, ("lower", ub, over)
            x = kkt_optimum(one, np.array([-(ub + over)]), np.array([[1.0]]), np.array([ub]), *wide, empty, 0.0)
            assert (x is not None) == ok, ("row", ub, over)
    # two rows, only the last one violated: refused
    C2, u2 = np.array([[1.0], [1.0]]), np.array([5.0, 0.5])
    assert kkt_optimum(one, np.array([-1.0]), C2, u2, *wide, empty, 0.0) is None
    assert kkt_optimum(one, np.array([-1.0]), C2[:1], u2[:1], *wide, empty, 0.0) is not None
    # the row x ≤ 1 forced active at the unconstrained optimum x = 1: ν = 0 exactly, accepted
    x = kkt_optimum(one, np.array([-1.0]), np.array([[1.0]]), np.array([1.0]), *wide,
                    ActiveSet(np.array([0]), NONE, NONE), 0.0)
    assert x is not None and x.tolist() == [1.0]


def test_a_problem_set_changes_away_is_continued_and_one_more_goes_to_proxsuite():
    """SET_CHANGES = 32 bounds the dual steps (docs/qp.md): min ½‖x‖² − 3·Σx s.t. x_i ≤ 1 has all n
    rows active; from the empty set of the last solve (an unconstrained optimum) that is n additions.
    n = 32: answered from the last set in 32 changes; n = 33: ProxSuite."""
    assert law.SET_CHANGES == 32
    for n, continued in ((32, True), (33, False)):
        qp = ProxQP(n, n, QPParams())
        C, u, lb, ub = np.eye(n), np.ones(n), np.full(n, -5.0), np.full(n, 5.0)
        first = qp.solve(np.eye(n), np.zeros(n), C, u, lb, ub)          # optimum 0: nothing active
        assert first.status == "PROXQP_SOLVED" and qp._last is not None and qp._last.size == 0
        r = qp.solve(np.eye(n), np.full(n, -3.0), C, u, lb, ub)
        assert r.ok and r.x.tolist() == [1.0] * n
        if continued:
            assert r.status == LAST_ACTIVE_SET and r.iterations == n
        else:
            assert r.status == "PROXQP_SOLVED"


def test_a_violation_up_to_1e_13_adds_nothing_and_the_certificate_takes_it():
    """Step 2 adds a constraint only when it is violated by more than 1e-13, the certificate's own
    primal tolerance: min ½‖x‖² − c·x₀ with x₀ ≤ 0 from the empty set, c = 1e-13 (exactly the
    tolerance) and c = 0.75e-13, is the unconstrained point, no change; c = 2e-13 adds the row."""
    H, C, u, lb, ub = np.eye(2), np.array([[1.0, 0.0]]), np.array([0.0]), np.full(2, -5.0), np.full(2, 5.0)
    empty = ActiveSet(NONE, NONE, NONE)
    for c, added in ((1e-13, False), (0.75e-13, False), (2e-13, True)):
        r = law.continue_active_set(H, np.array([-c, 0.0]), C, u, lb, ub, empty, 64)
        assert r is not None
        if added:
            assert r.changes == 1 and r.active.rows.tolist() == [0] and r.x.tolist() == [0.0, 0.0]
        else:
            assert r.changes == 0 and r.active.size == 0 and r.x.tolist() == [c, 0.0]


def test_a_violated_row_parallel_to_an_active_one_replaces_it_by_a_dual_step():
    """a_p in the span of the set (dx = 0, a_p·dx = 0: no primal step): a pure dual step drops the row
    whose multiplier reaches 0 first, then p is added. min ½‖x‖² − 3x₀ with x₀ ≤ 1 active and the
    tighter 2x₀ ≤ 1.5 violated: row 0 dropped (multiplier 2 → 0 at t = 1), row 1 added at x₀ = 0.75."""
    H, lb, ub = np.eye(2), np.full(2, -5.0), np.full(2, 5.0)
    C, u = np.array([[1.0, 0.0], [2.0, 0.0]]), np.array([1.0, 1.5])
    r = law.continue_active_set(H, np.array([-3.0, 0.0]), C, u, lb, ub, ActiveSet(np.array([0]), NONE, NONE), 64)
    assert r is not None and r.x.tolist() == [0.75, 0.0] and r.active.rows.tolist() == [1] and r.changes == 2


def test_a_singular_step_system_gives_none_not_an_exception():
    """H = diag(1, 0) (semidefinite: no QP of QP mode's, but continue_active_set's contract): from
    {x₁ ≤ 1}, x₀ + x₁ ≤ 2.5 is violated; its step first drops x₁ ≤ 1 (multiplier 1 → 0 at t = 1), and
    the next step system is H alone, singular: None (ProxSuite then decides), never an exception."""
    H, lb, ub = np.diag([1.0, 0.0]), np.full(2, -5.0), np.full(2, 5.0)
    C, u = np.array([[0.0, 1.0], [1.0, 1.0]]), np.array([1.0, 2.5])
    assert law.continue_active_set(H, np.array([-3.0, -1.0]), C, u, lb, ub,
                                   ActiveSet(np.array([0]), NONE, NONE), 64) is None


def test_only_a_certified_point_is_returned_whatever_the_steps_did(monkeypatch):
    """docs/qp.md: the steps are a search, the certificate decides. With every step direction
    corrupted (its sign flipped), continue_active_set returns the optimum (quadprog's) or None —
    never the KKT point of a wrong set — and the corruption does send some to None."""
    real = law.kkt_point

    def wrong_way(H, g, M, b):
        r = real(H, g, M, b)
        if r is not None and len(b) and not b.any():          # a step direction (right-hand side 0)
            return -r[0], -r[1]
        return r

    rng = np.random.default_rng(21)
    cases = [(_random_qp(rng), rng) for _ in range(40)]
    exact = [_exact(*qp) for qp, _ in cases]
    monkeypatch.setattr(law, "kkt_point", wrong_way)
    refused = 0
    for (qp, _), x in zip(cases, exact):
        r = law.continue_active_set(*qp, ActiveSet(NONE, NONE, NONE), 64)
        if r is None:
            refused += 1
        else:
            assert np.abs(r.x - x).max() <= 1e-7
    assert refused >= 10


def test_the_change_bound_counts_every_change_and_stops_past_it():
    """max_changes bounds drops and additions alike: from {row 0, row 1} with the optimum at 0, two
    drops (the most negative multiplier first, row 0); one allowed gives None. From a dependent start
    the reset to the empty set is a change: with none allowed, None."""
    H, C, u, lb, ub = np.eye(2), np.eye(2), np.ones(2), np.full(2, -5.0), np.full(2, 5.0)
    both = ActiveSet(np.array([0, 1]), NONE, NONE)
    r = law.continue_active_set(H, np.zeros(2), C, u, lb, ub, both, 2)
    assert r is not None and r.changes == 2 and r.active.size == 0 and r.x.tolist() == [0.0, 0.0]
    assert law.continue_active_set(H, np.zeros(2), C, u, lb, ub, both, 1) is None
    # the most negative multiplier goes first: ν = (−1, 2) drops row 0 only
    r = law.continue_active_set(H, np.array([0.0, -3.0]), C, u, lb, ub, both, 2)
    assert r is not None and r.changes == 1 and r.active.rows.tolist() == [1] and r.x.tolist() == [0.0, 1.0]
    C3, u3 = np.vstack((C, C[:1])), np.append(u, u[0])
    dependent = ActiveSet(np.array([0, 2]), NONE, NONE)
    assert law.continue_active_set(H, np.array([-3.0, -3.0]), C3, u3, lb, ub, dependent, 0) is None


def test_a_start_set_of_velocity_bounds_is_continued_as_it_is():
    """The start set's bounds stack after the rows (upper m + i, lower m + n + i): min ½‖x‖² − 3x₁ + 3x₂
    with |x| ≤ 1 has x₁ at its upper and x₂ at its lower bound; from exactly that set, no change."""
    H, C, u, lb, ub = np.eye(3), np.array([[1.0, 1.0, 1.0]]), np.array([5.0]), np.full(3, -1.0), np.full(3, 1.0)
    start = ActiveSet(NONE, np.array([1]), np.array([2]))
    r = law.continue_active_set(H, np.array([0.0, -3.0, 3.0]), C, u, lb, ub, start, 64)
    assert r is not None and r.changes == 0 and r.x.tolist() == [0.0, 1.0, -1.0]
    assert r.active.upper.tolist() == [1] and r.active.lower.tolist() == [2] and r.active.rows.size == 0


def test_a_singular_hessian_from_the_empty_set_gives_none():
    """H = 0 (no QP of QP mode's): the empty set's system is singular and there is nothing to drop: None."""
    H, C, u, lb, ub = np.zeros((2, 2)), np.eye(2), np.ones(2), np.full(2, -5.0), np.full(2, 5.0)
    assert law.continue_active_set(H, np.array([-1.0, 0.0]), C, u, lb, ub, ActiveSet(NONE, NONE, NONE), 64) is None


def test_a_set_member_the_step_does_not_load_stays():
    """A step direction with dν_j = 0 exactly (x₀ ≤ 1 added beside an orthogonal x₁ ≤ 1) never blocks:
    the full step adds the row, one change, both rows active at (1, 1)."""
    H, C, u, lb, ub = np.eye(2), np.eye(2), np.ones(2), np.full(2, -5.0), np.full(2, 5.0)
    r = law.continue_active_set(H, np.array([-3.0, -3.0]), C, u, lb, ub, ActiveSet(np.array([1]), NONE, NONE), 64)
    assert r is not None and r.changes == 1 and r.active.rows.tolist() == [0, 1] and r.x.tolist() == [1.0, 1.0]


def test_polish_reads_rows_within_1e_4_of_their_bound_as_active():
    """polish's default slack tolerance 1e-4: an answer 7e-5 inside x₀ ≤ 1 with the row's dual above
    1e-9 is polished onto the row (exactly (1, 0)); with 1.3e-4 the row is not read, and the set's
    point (3, 0) is infeasible: the answer comes back unchanged, no set."""
    H, C, u, lb, ub = np.eye(2), np.array([[1.0, 0.0]]), np.array([1.0]), np.full(2, -5.0), np.full(2, 5.0)
    g, z = np.array([-3.0, 0.0]), np.array([1e-8, 0.0, 0.0])
    x, A = law.polish(H, g, C, u, lb, ub, np.array([1.0 - 7e-5, 0.0]), z)
    assert x.tolist() == [1.0, 0.0] and A is not None and A.rows.tolist() == [0]
    x0 = np.array([1.0 - 1.3e-4, 0.0])
    x, A = law.polish(H, g, C, u, lb, ub, x0, z)
    assert x is x0 and A is None


def test_a_bound_beside_an_orthogonal_one_is_added_without_a_block():
    """Only a negative dν_j blocks a step: min ¼‖x‖² − 3x₀ + 3x₁ with |x| ≤ 5 and x₀ + 2x₁ ≤ 0.5 from
    the empty set adds x₀ ≤ 5, then x₁ ≥ −5, whose step leaves the first bound's multiplier unchanged
    (dν = +0 exactly): the optimum (5, −5) in two changes."""
    H, C, u, lb, ub = 0.5 * np.eye(2), np.array([[1.0, 2.0]]), np.array([0.5]), np.full(2, -5.0), np.full(2, 5.0)
    r = law.continue_active_set(H, np.array([-3.0, 3.0]), C, u, lb, ub, ActiveSet(NONE, NONE, NONE), 64)
    assert r is not None and r.x.tolist() == [5.0, -5.0] and r.changes == 2
    assert r.active.upper.tolist() == [0] and r.active.lower.tolist() == [1] and r.active.rows.size == 0


def test_two_multipliers_reaching_zero_together_drop_the_first_in_the_set():
    """Ties go to the first: at the vertex of x₀ ≤ 1 and −x₀ + x₁ ≤ 1 (ν = 3, 1), the violated
    2x₀ + x₁ ≤ 3 takes both multipliers to 0 at t = 1 (dν = −3, −1). Dropping the first (row 0)
    leaves row 1 with a rising multiplier, and row 2 joins it in one more change: {1, 2} after 2
    changes. Dropping row 1 instead would go through the empty set and add row 1 back (4 changes).
    The compiled tick breaks the tie the same way (native/tick.cpp, `t < t1`), so both ticks go on
    from the same set."""
    H, lb, ub = np.eye(2), np.full(2, -5.0), np.full(2, 5.0)
    C, u = np.array([[1.0, 0.0], [-1.0, 1.0], [2.0, 1.0]]), np.array([1.0, 1.0, 3.0])
    r = law.continue_active_set(H, np.array([-3.0, -3.0]), C, u, lb, ub, ActiveSet(np.array([0, 1]), NONE, NONE), 64)
    assert r is not None and r.active.rows.tolist() == [1, 2] and r.changes == 2
    assert np.abs(r.x - [2 / 3, 5 / 3]).max() <= 1e-15


def test_a_full_step_that_ties_with_a_drop_is_taken_whole():
    """From x₁ ≤ 1 (x = (0, 1), ν = 1), the violated x₀ + x₁ ≤ 0 is met by a full step of t = 1
    exactly when row 0's multiplier reaches 0: the full step wins the tie (`t2 <= t1`), row 1 joins
    and row 0 stays with ν = 0 — one change. A drop first would take two changes and end on {1}."""
    H, lb, ub = np.eye(2), np.full(2, -5.0), np.full(2, 5.0)
    C, u = np.array([[0.0, 1.0], [1.0, 1.0]]), np.array([1.0, 0.0])
    r = law.continue_active_set(H, np.array([0.0, -2.0]), C, u, lb, ub, ActiveSet(np.array([0]), NONE, NONE), 64)
    assert r is not None and r.x.tolist() == [-1.0, 1.0] and r.active.rows.tolist() == [0, 1] and r.changes == 1


def test_a_set_reached_from_a_wrong_point_is_refused_by_its_certificate(monkeypatch):
    """The last step's certificate is exact (ν ≥ 0, no tolerance): min ½(x − 2.5)² with x ≤ 3 has its
    optimum at 2.5, inside. A corrupted start point (3.5 for 2.5) makes step 2 add x ≤ 3, and that
    set's KKT point x = 3 has ν = −0.5: not the optimum, so None (ProxSuite then answers), never
    x = 3 and never a result without a point."""
    real = law.kkt_point
    g = np.array([-2.5])

    def wrong_start(H, gg, M, b):
        if gg is g and len(b) == 0:               # step 1's point of the empty set
            return np.array([3.5]), np.zeros(0)
        return real(H, gg, M, b)

    monkeypatch.setattr(law, "kkt_point", wrong_start)
    H, C, u, lb, ub = np.eye(1), np.eye(1), np.array([3.0]), np.array([-10.0]), np.array([10.0])
    assert law.continue_active_set(H, g, C, u, lb, ub, ActiveSet(NONE, NONE, NONE), 64) is None
    monkeypatch.setattr(law, "kkt_point", real)
    r = law.continue_active_set(H, g, C, u, lb, ub, ActiveSet(NONE, NONE, NONE), 64)
    assert r is not None and r.x.tolist() == [2.5] and r.active.size == 0


def test_a_singular_system_for_the_set_reached_gives_none(monkeypatch):
    """The set reached after a step is certified on its own KKT system; when that system is singular
    (here made so: kkt_point answers None for it), the answer is None (ProxSuite then decides), never
    an exception. Unpatched, min ½(x − 2.5)² with x ≤ 2 adds the row and answers x = 2."""
    H, C, u, lb, ub = np.eye(1), np.eye(1), np.array([2.0]), np.array([-10.0]), np.array([10.0])
    g = np.array([-2.5])
    r = law.continue_active_set(H, g, C, u, lb, ub, ActiveSet(NONE, NONE, NONE), 64)
    assert r is not None and r.x.tolist() == [2.0] and r.active.rows.tolist() == [0]
    real = law.kkt_point

    def singular_at_the_end(H, gg, M, b):
        return None if gg is g and len(b) else real(H, gg, M, b)   # the set's own system, after the step

    monkeypatch.setattr(law, "kkt_point", singular_at_the_end)
    assert law.continue_active_set(H, g, C, u, lb, ub, ActiveSet(NONE, NONE, NONE), 64) is None
