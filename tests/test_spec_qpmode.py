"""QP mode's fallback, stated as what a caller sees (docs/qp.md "Runtime monitor").

When the path check rejects a command x that passes the linear rows, the fallback bisects s on
[0, s0] (s0 the rows' bound, here 1 − 1e-12) ten times: the answer s·x is itself a command the tick
accepts as it stands (path "qp"), and one more step of 2⁻¹⁰·s0 is not (path "fallback", the
nonlinear check). Checked by handing the tick those very commands through a solver that returns
a given answer.

Also the path check's rule itself (QPMode._clear) on made-up clearances with exact values: sums
exactly on a piece's bound, the finest sampling, and the recovery form's breached pairs (below).
"""

from __future__ import annotations

import numpy as np
import pytest

from qpsafe.monitor import CONSTANTS

import qpsafe

from .conftest import CONFIGS
from .test_qp_path_check import SETUP, DT, Truth, desired, points_only_arm, points_only_config, rig, safe_states  # noqa: F401  (rig is a fixture)

S0 = 1.0 - 1e-12


class _Fixed:
    """A 'solver' that returns the command it is told."""

    name = "adversary"

    def __init__(self):
        self.x = None
        self.ok = True

    def solve(self, H, g, C, u, lb, ub):
        from qpsafe.laws.qp import SolveResult

        return SolveResult(self.x.copy(), self.ok, "adversary" if self.ok else "adversary failed", 1, 0.0)


def test_the_fallback_is_accepted_as_it_stands_and_one_bisection_step_more_is_not(rig):  # noqa: F811
    ctl, adv, truth = rig
    rng = np.random.default_rng(1016)
    adv.ok, adv.plan = True, "saturate"
    fixed = _Fixed()
    checked = 0
    try:
        for q in safe_states(ctl, truth, rng, 320):
            ctl.qp.solver = adv
            v = desired(rng)
            ctl.step(q, v, DT)
            rec = ctl.last
            if rec.path != "fallback" or not rec.why.startswith("nonlinear check") or rec.fallback_scale <= 0:
                continue
            x, s = adv.x.copy(), rec.fallback_scale
            k = round(s / S0 * 1024)
            assert s == k * S0 / 1024 or abs(s - k * S0 / 1024) <= 1e-15, (s, k)
            ctl.qp.solver = fixed
            fixed.x = x * s
            ctl.step(q, v, DT)
            assert ctl.last.path == "qp", (ctl.last.path, ctl.last.why)      # the answer passes as it stands
            up = (k + 1) * S0 / 1024
            if up < S0:
                fixed.x = x * up
                ctl.step(q, v, DT)
                assert ctl.last.path == "fallback" and ctl.last.why.startswith("nonlinear check"), \
                    (k, ctl.last.path, ctl.last.why)                          # one step more does not
            checked += 1
            if checked >= 20:
                break
    finally:
        ctl.qp.solver = adv
    assert checked >= 10, checked


# -- the path check's rule, on exact values (QPMode._clear; proofs/Sampling.v) -----------------------
#
# The tick's path is q + τ·x·dt. Here q = 0, x = e₀ and dt = 1 with reach weights (1, 0, ..., 0), so
# D = dt·Σ wᵢ|xᵢ| = 1 exactly and the configuration's first entry is τ itself; each pair's clearance
# along the path is a function of τ given by the test (dyadic values: every sum below is exact).
# The rule: a pair is clear on a piece [a, b] of N equal pieces if f(a) + f(b) ≥ D/N, with N = 1, 2,
# 4, ..., 64 tried; f(0) is the tick's least clearance (safe state, c0 None) or c0 (recovery); in
# recovery a pair already breached (c0 < 0; c0 = 0 is not breached) must only not be worse at τ = 1.


class _PathOf:
    """QPMode's path check on made-up clearances f_k(τ): ``check(pairs, c0)`` runs QPMode._clear on
    a copy of the rig's QPMode whose FK returns the configuration and whose clearances are the f_k."""

    def __init__(self, qp):
        import copy

        self.qp = copy.copy(qp)               # the rig's own object is left as it was
        n = self.qp.n
        self.n = n
        self.qp.reach_w = np.eye(n)[0]
        self.taus: list[float] = []

    def check(self, pairs, c0=None, low=np.inf):
        qp, self.taus = self.qp, []

        def positions(q):
            return np.array(q, float)

        def clearances(P):
            tau = float(P[0])
            self.taus.append(tau)
            return np.array([float(f(tau)) for f in pairs])

        qp.positions, qp.clearances = positions, clearances
        qp._low_now = low                    # safe state: the tick's least clearance; recovery: stale
        x = np.eye(self.n)[0]
        c0 = None if c0 is None else np.asarray(c0, float)
        return qp._clear(np.zeros(self.n), x, 1.0, c0)


@pytest.fixture
def path(rig):  # noqa: F811
    return _PathOf(rig[0].qp)


def test_a_path_that_touches_zero_at_the_lipschitz_bound_is_clear_in_one_piece(path):
    """f(0) = f(1) = D/2: f(0) + f(1) = D exactly, so one piece proves f ≥ 0 (the tightest such f,
    D-Lipschitz, touches 0 at τ = 1/2: touching is clear). One FK, at τ = 1. The same path 2⁻⁴⁰ lower
    dips below 0 at τ = 1/2 and is rejected at every N."""
    v = lambda t: 0.5 - min(t, 1.0 - t)
    assert path.check([v], low=0.5)
    assert path.taus == [1.0]
    assert not path.check([lambda t: v(t) - 2.0 ** -40], low=0.5)


def test_a_piece_between_two_samples_exactly_on_the_bound_is_clear(path):
    """One piece does not prove it (f(0) + f(1) = 0.75 < D); two do: [1/2, 1] has f(1/2) + f(1) =
    1/2 = D/2 exactly and [0, 1/2] more. f ends exactly at 0 (touching) and is D-Lipschitz."""
    f = lambda t: 0.75 - 0.5 * t if t <= 0.5 else 1.0 - t
    assert path.check([f], low=0.75)
    assert sorted(set(path.taus)) == [0.5, 1.0]
    assert not path.check([lambda t: f(t) - 2.0 ** -40], low=0.75)


def test_the_finest_sampling_is_64_pieces(path):
    """A clearance held at 3/256 of D all along: f(a) + f(b) = 6/256 ≥ D/N only for N = 64, so it is
    proven by 64 pieces and by no coarser sampling; held at 3/512 of D it would need 128 pieces,
    which the check never takes (rejected; every sample at some j/64)."""
    assert path.check([lambda t: 3.0 / 256], low=3.0 / 256)
    assert set(path.taus) == {j / 64 for j in range(1, 65)}
    assert not path.check([lambda t: 3.0 / 512], low=3.0 / 512)
    assert set(path.taus) <= {j / 64 for j in range(1, 65)}


def test_recovery_a_breached_pair_must_not_end_worse(path):
    """In recovery (c0 given) a pair already breached (c0 < 0) passes when its clearance at τ = 1 is
    no lower than c0 (equal included) and fails when it is lower, whichever breached pair it is; the
    healthy pair is proven by its samples (0.6 + 0.6 ≥ D). The safe state's least clearance left
    from an earlier tick (here inf) plays no part."""
    healthy = lambda t: 0.6
    for last in (True, False):
        for f1, ok in ((-0.01, True), (-0.01 + 2.0 ** -20, True), (-0.01 - 2.0 ** -20, False)):
            ends_at = lambda t, f1=f1: -0.01 + t * (f1 + 0.01)
            steady = lambda t: -0.02
            pairs = [healthy, steady, ends_at] if last else [healthy, ends_at, steady]
            c0 = [0.6, -0.02, -0.01] if last else [0.6, -0.01, -0.02]
            assert path.check(pairs, c0=c0, low=np.inf) is ok, (last, f1)
            assert path.check(pairs, c0=c0, low=0.0) is ok, (last, f1)


def test_recovery_a_pair_exactly_at_zero_is_held_to_the_sampling_rule(path):
    """c0 = 0 is not breached: the pair must be proven clear by its samples, not only not be worse.
    Staying at 0 is not proven (0 + 0 < D/N for every N); moving straight away at the bound,
    f(τ) = D·τ, is proven in one piece (f(0) + f(1) = D), with f(0) = c0 and no FK at τ = 0."""
    far = lambda t: 0.6
    assert not path.check([lambda t: 0.0, far], c0=[0.0, 0.6])
    assert path.check([lambda t: t, far], c0=[0.0, 0.6])
    assert path.taus == [1.0]


# -- the monitor's velocity limits and a non-finite answer, through the tick ---------------------------

def _roomy_states(ctl, truth, rng, count, room=0.06, fix=None, near=np.inf):
    """States with every clearance above ``room`` (and the least below ``near``) and every joint
    0.1 rad inside its range, but for the joints ``fix = {i: value}`` if given."""
    q0, arm = np.array(ctl.cfg.start_q), ctl.arm
    out = []
    for _ in range(20000):
        q = np.clip(q0 + rng.normal(scale=0.5, size=arm.nq), arm.q_min + 0.1, arm.q_max - 0.1)
        for i, v in (fix or {}).items():
            q[i] = v
        if room < truth.clearances(q, euclid=True).min() < near:
            out.append(q)
            if len(out) == count:
                return out
    raise AssertionError(f"no roomy state with {fix}")


def test_a_joint_exactly_at_its_velocity_limit_passes_and_one_ulp_above_does_not(rig):  # noqa: F811
    """|q̇_i| ≤ vmax_i is the monitor's velocity limit (first_failing_row), closed: a command with
    joint i at exactly ±vmax_i is the tick's answer as it stands (path "qp"), one ulp faster is
    refused by the linear check naming that joint, on every joint and both signs."""
    ctl, adv, truth = rig
    rng = np.random.default_rng(1601)
    fixed = _Fixed()
    dt = 0.01
    vlim = np.minimum(ctl.qp.vmax, CONSTANTS.qdot_abs_max)
    states = _roomy_states(ctl, truth, rng, 3)
    try:
        ctl.qp.solver = fixed
        for i in range(ctl.arm.nq):
            for sign in (1.0, -1.0):
                q = states[(i + int(sign > 0)) % len(states)]
                x = np.zeros(ctl.arm.nq)
                x[i] = sign * vlim[i]
                fixed.x = x
                qd = ctl.step(q, desired(rng), dt)
                assert ctl.last.path == "qp", (i, sign, ctl.last.path, ctl.last.why)
                np.testing.assert_array_equal(qd, x)
                x[i] = np.nextafter(x[i], sign * np.inf)
                fixed.x = x
                ctl.step(q, desired(rng), dt)
                assert ctl.last.path == "fallback", (i, sign, ctl.last.path)
                assert ctl.last.why == f"linear check: joint {i + 1} velocity limit", ctl.last.why
    finally:
        ctl.qp.solver = adv


def test_a_non_finite_answer_falls_back_on_the_scaled_eq9_command(rig):  # noqa: F811
    """A solver answer with a NaN or inf (reported solved or not) is not used: the fallback scales
    the unconstrained eq. 9 command, the damped least squares (JᵀJ + λ²I)⁻¹Jᵀv of the endpoint's
    Jacobian, to the rows and the path check (s > 0 in these roomy states), and says so."""
    ctl, adv, truth = rig
    rng = np.random.default_rng(1602)
    fixed = _Fixed()
    lam = ctl.qp.damping
    moved = 0
    try:
        ctl.qp.solver = fixed
        for k, q in enumerate(_roomy_states(ctl, truth, rng, 6)):
            bad = np.zeros(ctl.arm.nq)
            bad[k % ctl.arm.nq] = (np.nan, np.inf, -np.inf)[k % 3]
            fixed.x, fixed.ok = bad, k % 2 == 0
            v = desired(rng)
            qd = ctl.step(q, v, DT)
            rec = ctl.last
            assert rec.path == "fallback", (rec.path, rec.why)
            assert rec.why.endswith("non-finite answer, eq. 9 command scaled instead"), rec.why
            assert rec.why.startswith("solver") and ("adversary" in rec.why) == (not fixed.ok), rec.why
            J = ctl.arm.jacobian(q)
            eq9 = np.linalg.solve(J.T @ J + lam ** 2 * np.eye(ctl.arm.nq), J.T @ v)
            s = rec.fallback_scale
            assert np.all(np.isfinite(qd))
            if s > 0:
                np.testing.assert_allclose(qd, s * eq9, rtol=1e-9, atol=1e-12)
                moved += 1
    finally:
        ctl.qp.solver = adv
    assert moved >= 3, moved


def test_inside_a_joint_margin_a_retreat_at_exactly_the_velocity_limit_is_taken_as_it_stands(rig):  # noqa: F811
    """Recovery's first step (a joint inside its margin of a limit: that joint row rejects q̇ = 0)
    takes the barrier QP's answer when it passes the proven rows: a retreat of that joint at exactly
    vmax_i is the answer as it stands (path "qp", the state being in a margin, not a region); one
    ulp faster is not, and the tick's answer then keeps within the limit. Every joint, both ends."""
    ctl, adv, truth = rig
    rng = np.random.default_rng(1603)
    fixed = _Fixed()
    arm, p = ctl.arm, ctl.cfg.qp
    dt = 0.01
    vlim = np.minimum(ctl.qp.vmax, CONSTANTS.qdot_abs_max)
    checked = 0
    try:
        ctl.qp.solver = fixed
        for i in range(arm.nq):
            for up in (True, False):
                edge = arm.q_max[i] - 0.5 * p.joint_margin if up else arm.q_min[i] + 0.5 * p.joint_margin
                q, = _roomy_states(ctl, truth, rng, 1, room=0.05, fix={i: edge})   # joint i in its margin
                x = np.zeros(arm.nq)
                x[i] = -vlim[i] if up else vlim[i]
                fixed.x = x
                qd = ctl.step(q, desired(rng), dt)
                assert ctl.last.path == "qp" and ctl.last.why is None, (i, up, ctl.last.path, ctl.last.why)
                np.testing.assert_array_equal(qd, x)
                x[i] = np.nextafter(x[i], x[i] * np.inf)
                fixed.x = x
                qd = ctl.step(q, desired(rng), dt)
                assert not np.array_equal(qd, x), (i, up, ctl.last.path)
                assert np.all(np.abs(qd) <= vlim), (i, up, qd)
                checked += 1
    finally:
        ctl.qp.solver = adv
    assert checked == 2 * arm.nq, checked


def _joint_slacks(ctl, q, x, dt):
    """γ(d − m_j) − g·q̇·dt of every joint row (upper rows, then lower), as row_holds rounds them."""
    arm, p = ctl.arm, ctl.cfg.qp
    up = ((arm.q_max - q) - p.joint_margin) * p.gamma - (x + 0.0) * dt
    down = ((q - arm.q_min) - p.joint_margin) * p.gamma - (0.0 - x) * dt
    return np.concatenate((up, down))


def test_a_qp_answer_is_recorded_whole_with_its_least_row_slack(rig):  # noqa: F811
    """A command the monitor accepts as it stands has fallback scale 1 and the record's min_slack is
    the least over every row of γ(d − m) − g·q̇·dt, whichever row it is: here each joint's upper
    and lower row in turn, the joint 0.01 rad outside its margin and moving toward its limit."""
    ctl, adv, truth = rig
    rng = np.random.default_rng(1604)
    fixed = _Fixed()
    arm, p = ctl.arm, ctl.cfg.qp
    try:
        ctl.qp.solver = fixed
        for i in range(arm.nq):
            for up in (True, False):
                edge = arm.q_max[i] - p.joint_margin - 0.01 if up else arm.q_min[i] + p.joint_margin + 0.01
                q, = _roomy_states(ctl, truth, rng, 1, fix={i: edge})
                x = 0.01 * rng.uniform(-1.0, 1.0, size=arm.nq)
                x[i] = 0.05 if up else -0.05
                fixed.x = x
                qd = ctl.step(q, desired(rng), DT)
                rec = ctl.last
                assert rec.path == "qp" and rec.why is None, (i, up, rec.path, rec.why)
                np.testing.assert_array_equal(qd, x)
                assert rec.fallback_scale == 1.0
                slacks = _joint_slacks(ctl, q, x, DT)
                assert int(np.argmin(slacks)) == i + (0 if up else arm.nq)
                assert rec.min_slack == pytest.approx(slacks.min(), abs=1e-15), (i, up)
    finally:
        ctl.qp.solver = adv


def test_a_row_breaking_answer_is_scaled_exactly_to_its_binding_row(rig):  # noqa: F811
    """A command that breaks one linear row (joint j toward a limit 0.02 rad beyond its margin at
    0.5 rad/s, dt = 0.1) is scaled to that row's bound, s = (γ(d − m) − 2 eps)/(g·x·dt)·(1 − 1e-12),
    when the path check accepts s·x: rows x does not move play no part, also one resting 1.5 eps
    above its bound (γ(d − m) < 2 eps, g·x·dt = 0). The record's min_slack is the least row slack
    of the command returned. Every joint, both limits."""
    ctl, adv, truth = rig
    rng = np.random.default_rng(1605)
    fixed = _Fixed()
    arm, p = ctl.arm, ctl.cfg.qp
    eps = CONSTANTS.eps
    try:
        ctl.qp.solver = fixed
        for j in range(arm.nq):
            for up in (True, False):
                k = 6 if j != 6 else 5                     # a wrist joint resting on its upper bound
                rest = arm.q_max[k] - (p.joint_margin + 1.5 * eps / p.gamma)
                h_k = ((arm.q_max[k] - rest) - p.joint_margin) * p.gamma
                assert 1.25 * eps <= h_k <= 1.75 * eps, h_k / eps
                edge = arm.q_max[j] - p.joint_margin - 0.02 if up else arm.q_min[j] + p.joint_margin + 0.02
                q, = _roomy_states(ctl, truth, rng, 1, fix={j: edge, k: rest})
                x = np.zeros(arm.nq)
                x[j] = 0.5 if up else -0.5
                fixed.x = x
                qd = ctl.step(q, desired(rng), DT)
                rec = ctl.last
                assert rec.path == "fallback", (j, up, rec.path, rec.why)
                assert rec.why == f"linear check: joint {j + 1} {'upper' if up else 'lower'} limit row", rec.why
                d = (arm.q_max[j] - q[j]) if up else (q[j] - arm.q_min[j])
                a = (x[j] + 0.0) * DT if up else (0.0 - x[j]) * DT
                s = (((d - p.joint_margin) * p.gamma - 2 * eps) / a) * (1.0 - 1e-12)
                assert rec.fallback_scale == s, (j, up, rec.fallback_scale, s)
                np.testing.assert_array_equal(qd, x * s)
                assert rec.min_slack == pytest.approx(_joint_slacks(ctl, q, x * s, DT).min(), abs=1e-15)
    finally:
        ctl.qp.solver = adv


SLOW = [20.0, 25.0, 30.0, 35.0, 40.0, 45.0, 50.0]     # deg/s, a different limit per joint, all < 1 rad/s


@pytest.fixture(scope="module")
def slow_rig(tmp_path_factory):
    """The rig's set-up with per-joint velocity limits below 1 rad/s."""
    path = tmp_path_factory.mktemp("slow") / "setup.toml"
    mpl = qpsafe.load_config(CONFIGS / "seated.toml").arm_file.read_text()
    (path.parent / "arm_points_only.toml").write_text(points_only_arm(mpl))
    assert "max_joint_velocity = 229.0" in SETUP
    path.write_text(SETUP.replace("max_joint_velocity = 229.0", f"max_joint_velocity = {SLOW}"))
    cfg = qpsafe.load_config(path)
    ctl = qpsafe.SafetyController(cfg)
    return ctl, _Fixed(), Truth(cfg, ctl.arm)


def test_a_command_over_a_joints_velocity_limit_is_scaled_exactly_to_it(slow_rig):
    """Joint i at 1.5·vmax_i (either sign; vmax_i < 1 rad/s, its own per joint), the others at a
    quarter of theirs: the linear check names joint i's velocity limit and the fallback scales the
    command to it, s = vmax_i/|x_i|·(1 − 1e-12), when the rows and the path check allow it."""
    ctl, fixed, truth = slow_rig
    rng = np.random.default_rng(1606)
    vmax = ctl.qp.vmax
    np.testing.assert_allclose(vmax, np.deg2rad(SLOW))
    ctl.qp.solver = fixed
    states = _roomy_states(ctl, truth, rng, 4)
    for i in range(ctl.arm.nq):
        for sign in (1.0, -1.0):
            x = 0.25 * vmax * rng.choice([-1.0, 1.0], size=ctl.arm.nq)
            x[i] = 1.5 * sign * vmax[i]
            fixed.x = x
            qd = ctl.step(states[i % len(states)], desired(rng), 0.02)
            rec = ctl.last
            assert rec.path == "fallback" and rec.why == f"linear check: joint {i + 1} velocity limit", rec.why
            s = (vmax[i] / abs(x[i])) * (1.0 - 1e-12)
            assert rec.fallback_scale == s, (i, sign, rec.fallback_scale, s)
            np.testing.assert_array_equal(qd, x * s)
            assert np.all(np.abs(qd) <= vmax)


def test_a_command_toward_a_row_resting_on_its_bound_gets_the_zero_command(rig):  # noqa: F811
    """A joint resting 1.5 eps above its bound (γ(d − m) < 2 eps: the state is safe, q̇ = 0 passes)
    and a command that moves it toward its limit: no s > 0 passes that row, so the fallback's scale
    is 0 and the command zero (not a negative multiple of x, which would pass that row)."""
    ctl, adv, truth = rig
    rng = np.random.default_rng(1607)
    fixed = _Fixed()
    arm, p = ctl.arm, ctl.cfg.qp
    eps = CONSTANTS.eps
    try:
        ctl.qp.solver = fixed
        for k in range(arm.nq):
            for up in (True, False):
                off = p.joint_margin + 1.5 * eps / p.gamma
                rest = arm.q_max[k] - off if up else arm.q_min[k] + off
                q, = _roomy_states(ctl, truth, rng, 1, room=0.03, fix={k: rest})
                x = 0.05 * rng.uniform(-1.0, 1.0, size=arm.nq)
                x[k] = 0.01 if up else -0.01
                fixed.x = x
                qd = ctl.step(q, desired(rng), DT)
                rec = ctl.last
                assert rec.path == "fallback", (k, up, rec.path, rec.why)
                assert rec.why == f"linear check: joint {k + 1} {'upper' if up else 'lower'} limit row", rec.why
                assert rec.fallback_scale == 0.0
                np.testing.assert_array_equal(qd, np.zeros(arm.nq))
    finally:
        ctl.qp.solver = adv


def test_near_a_fixture_the_rows_bound_is_kept_when_the_path_check_accepts_it(rig):  # noqa: F811
    """The path check is first asked about s·x at the rows' bound s: when it accepts (here: the
    least clearance now, at least D = dt·Σ wᵢ|s·xᵢ|), that s is the answer, also a few centimetres
    from a fixture, whatever the check would say of a faster command. Joint j breaks its row
    (0.5 rad/s toward a limit 0.02 rad beyond its margin), every joint, both limits."""
    ctl, adv, truth = rig
    rng = np.random.default_rng(1608)
    fixed = _Fixed()
    arm, p = ctl.arm, ctl.cfg.qp
    eps = CONSTANTS.eps
    kept = 0
    try:
        ctl.qp.solver = fixed
        for j in range(arm.nq):
            for up in (True, False):
                edge = arm.q_max[j] - p.joint_margin - 0.02 if up else arm.q_min[j] + p.joint_margin + 0.02
                for q in _roomy_states(ctl, truth, rng, 4, room=0.005, near=0.03, fix={j: edge}):
                    x = np.zeros(arm.nq)
                    x[j] = 0.5 if up else -0.5
                    d = (arm.q_max[j] - q[j]) if up else (q[j] - arm.q_min[j])
                    a = (x[j] + 0.0) * DT if up else (0.0 - x[j]) * DT
                    s = (((d - p.joint_margin) * p.gamma - 2 * eps) / a) * (1.0 - 1e-12)
                    if truth.clearances(q).min() - 1e-6 < DT * float(truth.w @ np.abs(x * s)):
                        continue                   # the least clearance does not settle it at once
                    fixed.x = x
                    ctl.step(q, desired(rng), DT)
                    rec = ctl.last
                    assert rec.path == "fallback" and rec.why.startswith("linear check"), (rec.path, rec.why)
                    assert rec.fallback_scale == s, (j, up, rec.fallback_scale, s)
                    kept += 1
    finally:
        ctl.qp.solver = adv
    assert kept >= 20, kept


def test_when_the_path_check_accepts_no_fraction_of_the_command_the_fallback_is_zero(rig):  # noqa: F811
    """A path check that accepts nothing but standing still (as the real one does with a fixture
    in the way at every scale: D = 0 is always clear): every bisection step is rejected, so the
    fallback's scale is 0 and its command zero, never the command the check refused."""
    ctl, adv, truth = rig
    rng = np.random.default_rng(1609)
    fixed = _Fixed()
    asked = []

    def only_standing_still(q, x, dt, c0):
        asked.append(float(np.abs(x).max()))
        return not np.any(x)

    try:
        ctl.qp.solver = fixed
        ctl.qp._clear = only_standing_still
        for q in _roomy_states(ctl, truth, rng, 3):
            fixed.x = 0.1 * rng.uniform(-1.0, 1.0, size=ctl.arm.nq)
            asked.clear()
            qd = ctl.step(q, desired(rng), DT)
            rec = ctl.last
            assert rec.path == "fallback" and rec.why.startswith("nonlinear check"), (rec.path, rec.why)
            assert rec.fallback_scale == 0.0
            np.testing.assert_array_equal(qd, np.zeros(ctl.arm.nq))
            assert len(asked) >= 2 and min(asked) > 0.0        # it was asked about fractions of x
    finally:
        ctl.qp.solver = adv
        del ctl.qp._clear


# -- the path check's reach weights, a stopped tick's record, the damping floor -----------------------

SLIDE_URDF = """<?xml version="1.0"?>
<robot name="slide">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="tip"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="l1"/><origin xyz="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" effort="1" velocity="2"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="l1"/><child link="l2"/><origin xyz="0.1 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-3.1" upper="3.1" effort="1" velocity="2"/>
  </joint>
  <joint name="j3" type="prismatic">
    <parent link="l2"/><child link="tip"/><origin xyz="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.5" upper="0.2" effort="1" velocity="0.5"/>
  </joint>
</robot>
"""


def test_reach_weights_take_a_prismatic_joints_travel_either_way_and_reach_bound_their_max(tmp_path):
    """A last prismatic joint travelling [−0.5, 0.2] m lengthens the chain by max(|lo|, |hi|) =
    0.5 m (the larger end is the negative one): w = (0.1 + 0.5, 0.5, 1) m/rad, the prismatic joint
    at unit rate, and every Jacobian column stays within them (joint 1's lever reaches 0.6 m with
    the slide at −0.5 m folded back, beyond the 0.3 m of the positive travel alone). reach_bound is the
    largest weight (here the last joint's), and 0 for no frame at all."""
    from qpsafe.qpmode import reach_bound, reach_weights

    (tmp_path / "slide.urdf").write_text(SLIDE_URDF)
    (tmp_path / "slide.toml").write_text('urdf = "slide.urdf"\nendpoint = "tip"\n')
    arm = qpsafe.load_arm(tmp_path / "slide.toml")
    tip = [arm.frame_id("endpoint")]
    w = reach_weights(arm, tip)
    np.testing.assert_allclose(w, [0.6, 0.5, 1.0], atol=1e-12)
    rng = np.random.default_rng(1610)
    for q in [*rng.uniform(arm.q_min, arm.q_max, size=(300, 3)), np.array([0.0, 3.1, -0.5])]:
        col = np.linalg.norm(arm.jacobian(q), axis=0)
        assert np.all(col <= w + 1e-12), (q, col, w)
    assert col[0] > 0.59         # folded back at −0.5 m: the negative travel counts
    assert reach_bound(arm, tip) == float(w.max()) == 1.0
    assert reach_bound(arm, []) == 0.0
    mpl = qpsafe.load_config(CONFIGS / "seated.toml")
    ctl = qpsafe.SafetyController(mpl, mode="qp")
    ids = [cp.frame_id for cp in ctl.qp.points]
    assert reach_bound(ctl.arm, ids) == float(reach_weights(ctl.arm, ids).max()) < 1.0


def test_a_tick_whose_dt_is_above_the_proven_range_stops_before_the_solver(rig):  # noqa: F811
    """dt > dt_max: the zero command, path "stop", scale 0, and no solver iterations or time
    recorded (it was not called)."""
    ctl, adv, truth = rig
    rng = np.random.default_rng(1611)
    q, = _roomy_states(ctl, truth, rng, 1)
    adv.x = None
    qd = ctl.step(q, desired(rng), 2.0 * CONSTANTS.dt_max)
    rec = ctl.last
    assert rec.path == "stop" and "above the monitor's proven range" in rec.why, (rec.path, rec.why)
    np.testing.assert_array_equal(qd, np.zeros(ctl.arm.nq))
    assert rec.fallback_scale == 0.0 and rec.solver_status == "not solved"
    assert rec.iterations == 0 and rec.solve_seconds == 0.0 and adv.x is None


def test_a_damping_of_zero_is_raised_to_a_strictly_convex_cost(rig, tmp_path):  # noqa: F811
    """damping = 0 (eq. 5) is not a strictly convex QP: QP mode uses λ = 1e-4 m instead, so the
    tick's Hessian is JᵀJ + 1e-8·I; a positive damping is used as given."""
    ctl0, _, _ = rig
    path = tmp_path / "setup.toml"
    mpl = qpsafe.load_config(CONFIGS / "seated.toml").arm_file.read_text()
    (tmp_path / "arm_points_only.toml").write_text(points_only_arm(mpl))
    assert "damping = 0.005" in SETUP
    for text, lam in ((SETUP.replace("damping = 0.005", "damping = 0.0"), 1e-4), (SETUP, 0.005)):
        path.write_text(text)
        ctl = qpsafe.SafetyController(qpsafe.load_config(path))
        ctl.native = None                    # the Python tick's H is read below
        q = np.array(ctl.cfg.start_q)
        ctl.step(q, np.array([0.01, 0.0, 0.0]), DT)
        J = ctl.arm.jacobian(q)
        np.testing.assert_allclose(ctl.qp.H, J.T @ J + lam ** 2 * np.eye(ctl.arm.nq), rtol=0, atol=1e-15)


def test_a_velocity_limit_above_the_proven_range_is_held_to_it(rig):  # noqa: F811
    """QPMode given joint limits of 7 rad/s (the config refuses them; QPMode itself must not rely
    on that) holds every joint to qdot_abs_max = 4 rad/s, the range the monitor's theorem covers:
    a command with one joint at 6 rad/s is refused by the linear check and scaled exactly to
    4 rad/s, s = 4/6·(1 − 1e-12)."""
    from qpsafe.qpmode import QPMode

    ctl0, _, truth = rig
    cfg = ctl0.cfg
    ctl = qpsafe.SafetyController(cfg)
    old = ctl.qp
    ctl.qp = QPMode(ctl.arm, old.p, old.points, old.damping, np.full(ctl.arm.nq, 7.0), cfg.workspace.lo,
                    cfg.workspace.hi, [(k.name, k.lo, k.hi) for k in cfg.keepouts], body=cfg.body,
                    workspace_name=cfg.workspace.name)
    ctl.native = None
    np.testing.assert_array_equal(ctl.qp.vmax, np.full(ctl.arm.nq, CONSTANTS.qdot_abs_max))
    fixed = _Fixed()
    ctl.qp.solver = fixed
    rng = np.random.default_rng(1612)
    for i, q in zip(range(ctl.arm.nq), _roomy_states(ctl, truth, rng, ctl.arm.nq)):
        x = np.zeros(ctl.arm.nq)
        x[i] = 6.0 if i % 2 else -6.0
        fixed.x = x
        ctl.step(q, desired(rng), 0.005)
        rec = ctl.last
        assert rec.path == "fallback" and rec.why.startswith("linear check"), (i, rec.path, rec.why)
        assert rec.fallback_scale == (CONSTANTS.qdot_abs_max / 6.0) * (1.0 - 1e-12), (i, rec.fallback_scale)


def test_a_joint_more_than_d_abs_max_outside_its_range_is_outside_the_proven_range(rig):  # noqa: F811
    """A row distance below −d_abs_max (here a joint 4.5 rad beyond either end of its range; every
    joint, both ends) is outside the range the monitor's theorems cover: recovery is refused and
    the command is zero, whichever row it is."""
    ctl, adv, truth = rig
    rng = np.random.default_rng(1613)
    arm = ctl.arm
    for i in range(arm.nq):
        for up in (True, False):
            q, = _roomy_states(ctl, truth, rng, 1, room=0.0)
            q[i] = arm.q_max[i] + 4.5 if up else arm.q_min[i] - 4.5
            qd = ctl.step(q, desired(rng), DT)
            rec = ctl.last
            assert rec.path == "stop", (i, up, rec.path, rec.why)
            assert f"row distance below −{CONSTANTS.d_abs_max} m" in rec.why, (i, up, rec.why)
            np.testing.assert_array_equal(qd, np.zeros(arm.nq))


def test_a_joint_row_above_d_abs_max_is_clamped_down_and_recovery_goes_on(rig):  # noqa: F811
    """A row distance *above* d_abs_max alone (a joint d_abs_max + 0.1 rad above its lower limit, so
    past its upper one by less than d_abs_max; every joint, the last row of all included) is clamped
    down to d_abs_max in the rows the monitor reads (clamp_distance; a large d only loosens its row)
    and recovery goes on: not the refusal of a distance clamped up."""
    ctl, adv, truth = rig
    ctl.native = None                              # the Python tick, whose rows this reads
    rng = np.random.default_rng(1614)
    arm, qp = ctl.arm, ctl.qp
    R, n = qp.R, arm.nq
    for i in range(n):
        q, = _roomy_states(ctl, truth, rng, 1, room=0.0)
        q[i] = arm.q_min[i] + CONSTANTS.d_abs_max + 0.1
        assert arm.q_max[i] - q[i] > -CONSTANTS.d_abs_max           # (the upper row is not clamped up)
        ctl.step(q, desired(rng), DT)
        rec = ctl.last
        assert qp.D[R + n + i] == CONSTANTS.d_abs_max, (i, qp.D[R + n + i])
        assert float(np.abs(qp.D).max()) <= CONSTANTS.d_abs_max and not qp._deep
        assert rec.path in ("recovery", "stop") and "row distance below" not in (rec.why or ""), (i, rec.why)


def test_qp_mode_guards_the_set_ups_own_body_keys(write_config):
    """The set-up's [[exemption]] removes exactly that capsule's pair with that fixture from QP
    mode's rows and clearances, and its [[capsule]] radius enlarges that capsule's rows' margin."""
    from .conftest import BASE_TOML

    plain = qpsafe.SafetyController(qpsafe.load_config(write_config(BASE_TOML)), mode="qp").qp
    body = qpsafe.SafetyController(qpsafe.load_config(write_config(BASE_TOML + """
[[capsule]]
name = "hand"
radius = 0.09

[[exemption]]
capsule = "upper_arm"
fixture = "head"
reason = "the head box is only a placeholder in this test"
""")), mode="qp").qp
    assert "upper_arm@head" in plain.pair_labels
    assert set(plain.pair_labels) - set(body.pair_labels) == {"upper_arm@head"}
    assert set(body.pair_labels) <= set(plain.pair_labels)
    hand = [i for i, lab in enumerate(body.rows.labels) if lab.startswith("hand")]
    assert hand and all(body.rows.m[i] > plain.rows.m[plain.rows.labels.index(body.rows.labels[i])] for i in hand)


def test_a_joint_inside_its_margin_is_recovery_whichever_joint(rig):  # noqa: F811
    """One joint inside its margin (half of it left) makes the state unsafe whichever joint and
    end it is: a QP answer of zero (which that row refuses) goes to recovery, whose why names the
    row, not to the safe state's fallback."""
    ctl, adv, truth = rig
    rng = np.random.default_rng(1614)
    fixed = _Fixed()
    arm, p = ctl.arm, ctl.cfg.qp
    try:
        ctl.qp.solver = fixed
        for i in range(arm.nq):
            for up in (True, False):
                edge = arm.q_max[i] - 0.5 * p.joint_margin if up else arm.q_min[i] + 0.5 * p.joint_margin
                q, = _roomy_states(ctl, truth, rng, 1, room=0.05, fix={i: edge})
                fixed.x = np.zeros(arm.nq)
                ctl.step(q, desired(rng), 0.01)
                rec = ctl.last
                assert rec.path != "fallback", (i, up, rec.path, rec.why)
                assert f"inside a margin: joint {i + 1} {'upper' if up else 'lower'}" in rec.why, (i, up, rec.why)
    finally:
        ctl.qp.solver = adv


# -- the QP's problem and the unconstrained shortcut (QPMode.tick, _solve, _violation) ----------------

class _Recording(_Fixed):
    """A _Fixed 'solver' that also keeps each problem it is given (H, g, C, u, lb, ub), copied."""

    def __init__(self):
        super().__init__()
        self.inputs = []

    def solve(self, H, g, C, u, lb, ub):
        self.inputs.append(tuple(np.array(a, float) for a in (H, g, C, u, lb, ub)))
        return super().solve(H, g, C, u, lb, ub)


def test_the_qps_velocity_box_is_just_inside_the_monitors_and_the_joint_rows_bound_it(rig):  # noqa: F811
    """The solver's box: away from the joint limits ±vmax·(1 − 1e-7) on every joint (inside the
    monitor's |q̇| ≤ vmax); near a limit the joint row's bound (γ(q_max − q − m_j) − δ)/dt above and
    −(γ(q − q_min − m_j) − δ)/dt below, whichever joint it is."""
    from qpsafe.laws.qp import TIGHTEN

    ctl, adv, truth = rig
    rng = np.random.default_rng(1630)
    rec = _Recording()
    n, p, arm = ctl.arm.nq, ctl.cfg.qp, ctl.arm
    vbox = ctl.qp.vmax * (1.0 - 1e-7)
    try:
        ctl.qp.solver = rec
        rec.x = np.zeros(n)
        for q in _roomy_states(ctl, truth, rng, 3):
            ctl.step(q, desired(rng), 0.01)
            *_, lb, ub = rec.inputs[-1]
            np.testing.assert_array_equal(ub, vbox)
            np.testing.assert_array_equal(lb, -vbox)
        dt = 0.1
        for i in range(n):
            for up in (True, False):
                near = arm.q_max[i] - 0.05 if up else arm.q_min[i] + 0.05
                q, = _roomy_states(ctl, truth, rng, 1, room=0.03, fix={i: near})
                ctl.step(q, desired(rng), dt)
                *_, lb, ub = rec.inputs[-1]
                row_up = (p.gamma * ((arm.q_max - q) - p.joint_margin) - TIGHTEN) / dt
                row_down = -(p.gamma * ((q - arm.q_min) - p.joint_margin) - TIGHTEN) / dt
                np.testing.assert_allclose(ub, np.minimum(vbox, row_up), rtol=1e-14, atol=0)
                np.testing.assert_allclose(lb, np.maximum(-vbox, row_down), rtol=1e-14, atol=0)
                if up:
                    assert row_up[i] < vbox[i] and ub[i] == pytest.approx(row_up[i], rel=1e-14), (i, ub[i])
                else:
                    assert row_down[i] > -vbox[i] and lb[i] == pytest.approx(row_down[i], rel=1e-14), (i, lb[i])
    finally:
        ctl.qp.solver = adv


def test_the_unconstrained_optimum_is_taken_exactly_when_it_meets_every_bound(rig, monkeypatch):  # noqa: F811
    """A joint-space intent's optimum is q̇* itself (H = I): it is the answer without the solver
    (status 'unconstrained ...', 0 iterations) when it meets every row and bound — here a joint at
    exactly ±vmax_i·(1 − 1e-7), the box's edge, on every joint and sign — and the solver is asked
    when it is 1e-9 of that beyond (between the box and the monitor's limit). Either way the record's
    solve_seconds is the clock's advance over the whole solve, eq. 9's attempt included."""
    from qpsafe import qpmode

    ctl, adv, truth = rig
    rng = np.random.default_rng(1631)
    rec = _Recording()
    n = ctl.arm.nq
    vbox = ctl.qp.vmax * (1.0 - 1e-7)
    clock = {"t": 1000.0}

    def tick_clock():
        clock["t"] += 0.25
        return clock["t"]

    states = _roomy_states(ctl, truth, rng, 4)
    try:
        ctl.qp.solver = rec
        monkeypatch.setattr(qpmode.time, "perf_counter", tick_clock)
        for i in range(n):
            for sign in (1.0, -1.0):
                q = states[(2 * i + int(sign > 0)) % len(states)]
                want = np.zeros(n)
                want[i] = sign * vbox[i]
                calls = len(rec.inputs)
                qd = ctl.step_joint(q, want, 0.01)
                last = ctl.last
                assert len(rec.inputs) == calls, (i, sign, "the solver was asked")
                assert last.solver_status == qpmode.UNCONSTRAINED and last.iterations == 0, (i, sign, last.solver_status)
                assert last.path == "qp", (i, sign, last.path, last.why)
                np.testing.assert_array_equal(qd, want)
                assert last.solve_seconds == 0.25
                want[i] = sign * vbox[i] * (1.0 + 1e-9)
                rec.x = want.copy()
                ctl.step_joint(q, want, 0.01)
                assert len(rec.inputs) == calls + 1, (i, sign, "the solver was not asked")
                assert ctl.last.solver_status == "adversary" and ctl.last.iterations == 1, (i, sign, ctl.last.solver_status)
                assert ctl.last.solve_seconds == 0.25
    finally:
        monkeypatch.undo()
        ctl.qp.solver = adv


def test_a_six_dof_intents_angular_part_is_in_the_cost(rig):  # noqa: F811
    """A 6-DoF intent (v, ω) adds w²·J_ωᵀJ_ω to the cost's H (w the orientation weight), and only the
    linear part drives eq. 9's term: H = JᵀJ + λ²I + w²J_ωᵀJ_ω."""
    ctl, adv, truth = rig
    rng = np.random.default_rng(1632)
    w, lam = ctl.cfg.qp.orientation_weight, ctl.qp.damping
    assert w > 0 and w != 1.0
    for q in _roomy_states(ctl, truth, rng, 2):
        v6 = np.concatenate((desired(rng) * 0.01, [0.2, -0.1, 0.3]))
        ctl.step(q, v6, DT)
        J, Jw = ctl.arm.jacobian(q), ctl.arm.angular_jacobian(q)
        want = J.T @ J + lam ** 2 * np.eye(ctl.arm.nq) + w * w * Jw.T @ Jw
        np.testing.assert_allclose(ctl.qp.H, want, rtol=0, atol=1e-14)


def _far_setup(margin, radius, joint_margin=None):
    """The rig's arm with only its endpoint guarded, in a 6 m workspace and no keep-out (every face
    more than 2 m away), the given QP margin, endpoint radius and joint margin (deg)."""
    text = SETUP.split("[[keepout]]")[0].replace("min = [0.00, -0.40, -0.50]", "min = [-3.0, -3.0, -3.0]").replace(
        "max = [0.60, 0.30, 0.25]", "max = [3.0, 3.0, 3.0]")
    text += f"[qp]\ngamma = 1.0\nmargin = {margin!r}\n" + ("" if joint_margin is None else f"joint_margin = {joint_margin!r}\n")
    text += f"[[control_point]]\nframe = \"endpoint\"\nradius = {radius!r}\n[start]\nq_deg = [40, 0, 20, 100, 0, 0, 0]\n"
    return text


def test_margins_at_the_ends_of_the_proven_range_are_accepted_and_beyond_them_nothing_passes(tmp_path):
    """The monitor's theorems cover margins m ∈ [0, 1] m (rad for joints) and γ ∈ [0, 1]: a joint
    margin of exactly 0 and a point's margin + radius of exactly 1 m are in range (a small QP answer
    is the command as it stands, path "qp"); a QPMode built past the config's checks with a margin of
    1.5 m, or a γ of 1.5, is not, and passes nothing but the zero command."""
    import dataclasses

    from qpsafe.qpmode import QPMode

    mpl = qpsafe.load_config(CONFIGS / "seated.toml").arm_file.read_text()
    (tmp_path / "arm_points_only.toml").write_text(points_only_arm(mpl))
    fixed = _Fixed()
    x = np.array([0.01, -0.02, 0.015, 0.01, -0.01, 0.02, 0.01])
    for margin, radius, jm in ((0.0005, 0.0, 0.0), (0.5, 0.5, None)):
        assert margin + radius <= 1.0
        (tmp_path / "setup.toml").write_text(_far_setup(margin, radius, jm))
        ctl = qpsafe.SafetyController(qpsafe.load_config(tmp_path / "setup.toml"))
        ctl.native = None
        assert ctl.qp.M.min() >= 0.0 and ctl.qp.M.max() <= 1.0 and (ctl.qp.M.min() == 0.0 or ctl.qp.M.max() == 1.0)
        ctl.qp.solver, fixed.x = fixed, x
        qd = ctl.step(np.array(ctl.cfg.start_q), np.array([4.5, 0.0, 0.0]), DT)
        assert ctl.last.path == "qp", (margin, radius, jm, ctl.last.path, ctl.last.why)
        np.testing.assert_array_equal(qd, x)
    (tmp_path / "setup.toml").write_text(_far_setup(0.5, 0.0))
    ctl = qpsafe.SafetyController(qpsafe.load_config(tmp_path / "setup.toml"))
    qp0 = ctl.qp
    cfg = ctl.cfg
    for change in ({"margin": 1.5}, {"gamma": 1.5}):        # (a γ above 1 is outside the range too)
        qp = QPMode(ctl.arm, dataclasses.replace(qp0.p, **change), qp0.points, qp0.damping, qp0.vmax, cfg.workspace.lo,
                    cfg.workspace.hi, [], body=cfg.body, workspace_name=cfg.workspace.name)
        qp.solver, fixed.x = fixed, x
        q = np.array(cfg.start_q)
        pos, jac = ctl.arm.kinematics(q, qp.frames)
        out = qp.tick(q, np.array([4.5, 0.0, 0.0]), DT, pos, jac)
        assert out.path != "qp", (change, out.path, out.why)
        np.testing.assert_array_equal(out.qdot, np.zeros(ctl.arm.nq))


def test_a_tick_at_exactly_either_end_of_the_proven_dt_range_is_checked_as_any_other(rig):  # noqa: F811
    """dt = 2⁻³ s (8 Hz) and dt = 2⁻¹² s (4096 Hz) are in the monitor's proven range: a small answer
    in a roomy state is the command as it stands."""
    ctl, adv, truth = rig
    rng = np.random.default_rng(1633)
    fixed = _Fixed()
    try:
        ctl.qp.solver = fixed
        for dt in (CONSTANTS.dt_max, CONSTANTS.dt_min):
            for q in _roomy_states(ctl, truth, rng, 3, room=0.1):
                fixed.x = rng.normal(size=ctl.arm.nq) * 0.01
                qd = ctl.step(q, desired(rng), dt)
                assert ctl.last.path == "qp", (dt, ctl.last.path, ctl.last.why)
                np.testing.assert_array_equal(qd, fixed.x)
    finally:
        ctl.qp.solver = adv


def test_qp_modes_path_check_reaches_every_frame_the_face_barriers_read(seated):
    """reach_w, the path check's weights, covers every frame a face barrier reads (the capsules'
    ends included), not only the control points, whose weights are smaller."""
    from qpsafe.qpmode import reach_weights

    ctl = qpsafe.SafetyController(seated, mode="qp")
    qp = ctl.qp
    frames = [f for b in qp.barriers if not b.box for f in b.frame_ids]
    np.testing.assert_array_equal(qp.reach_w, reach_weights(ctl.arm, frames))
    points = reach_weights(ctl.arm, [c.frame_id for c in qp.points])
    assert (qp.reach_w >= points).all() and (qp.reach_w > points).any()


def test_a_non_finite_answer_on_any_joint_the_last_too_is_not_used(rig):  # noqa: F811
    """A NaN or ±inf in any one joint of the solver's answer — whichever joint, the last included —
    makes the tick fall back on the scaled eq. 9 command, and say so."""
    ctl, adv, truth = rig
    rng = np.random.default_rng(1634)
    fixed = _Fixed()
    n = ctl.arm.nq
    try:
        ctl.qp.solver = fixed
        for i, q in zip(range(n), _roomy_states(ctl, truth, rng, n)):
            for bad_value in (np.nan, np.inf, -np.inf):
                bad = np.full(n, 0.01)
                bad[i] = bad_value
                fixed.x = bad
                qd = ctl.step(q, desired(rng), DT)
                assert ctl.last.path == "fallback", (i, bad_value, ctl.last.path)
                assert ctl.last.why.endswith("non-finite answer, eq. 9 command scaled instead"), (i, ctl.last.why)
                assert np.all(np.isfinite(qd))
    finally:
        ctl.qp.solver = adv


def test_the_path_checks_starting_bound_is_the_least_face_distance_less_its_radius(rig):  # noqa: F811
    """In a safe state the path check starts from the tick's least clearance bound: min over the face
    rows of d − the row's radius (the endpoint's workspace faces, the max face of each keep-out for
    the endpoint and for the wrist ball of radius 0.03), less ROUNDING — whichever pair is least,
    the last (the wrist and the post) included."""
    from qpsafe.barriers.segment_box import ROUNDING

    ctl, adv, truth = rig
    rng = np.random.default_rng(1635)
    fixed = _Fixed()
    seen = set()
    q0, arm = np.array(ctl.cfg.start_q), ctl.arm
    try:
        ctl.qp.solver = fixed
        fixed.x = np.zeros(arm.nq)
        for _ in range(20000):
            q = np.clip(q0 + rng.normal(scale=0.8, size=arm.nq), arm.q_min + 0.1, arm.q_max - 0.1)
            c = truth.clearances(q)
            k = int(np.argmin(c))
            if k in seen or not truth.safe(q, ctl.cfg.qp.margin, ctl.cfg.qp.joint_margin):
                continue
            ctl.step(q, desired(rng), DT)
            assert ctl.last.path == "qp", (k, ctl.last.path, ctl.last.why)
            assert ctl.qp._low_now == pytest.approx(c.min() - ROUNDING, rel=0, abs=1e-15), (k, ctl.qp._low_now, c.min())
            seen.add(k)
            if len(seen) == len(c):
                break
    finally:
        ctl.qp.solver = adv
    assert len(c) - 1 in seen and len(seen) >= 4, seen


def test_a_set_up_with_no_face_rows_has_only_the_joint_rows(tmp_path):
    """With no face barrier at all (the only control point not kept in the workspace, no keep-out,
    no capsule) QP mode has no face rows: a QP answer inside the joint rows and velocity limits is
    the command as it stands."""
    mpl = qpsafe.load_config(CONFIGS / "seated.toml").arm_file.read_text()
    (tmp_path / "arm_points_only.toml").write_text(points_only_arm(mpl))
    text = SETUP.split("[[keepout]]")[0] + """[qp]
gamma = 1.0
margin = 0.0005
[[control_point]]
frame = "endpoint"
workspace = false
[start]
q_deg = [40, 0, 20, 100, 0, 0, 0]
"""
    (tmp_path / "setup.toml").write_text(text)
    ctl = qpsafe.SafetyController(qpsafe.load_config(tmp_path / "setup.toml"))
    ctl.native = None
    assert ctl.qp.R == 0 and ctl.qp.pair_labels == []
    fixed = _Fixed()
    ctl.qp.solver = fixed
    rng = np.random.default_rng(1636)
    for _ in range(3):
        fixed.x = rng.normal(size=ctl.arm.nq) * 0.05
        qd = ctl.step(np.array(ctl.cfg.start_q), desired(rng), DT)
        assert ctl.last.path == "qp", (ctl.last.path, ctl.last.why)
        np.testing.assert_array_equal(qd, fixed.x)


def _beyond_d_abs_max(folder):
    """The rig's arm with the default control points in an 11 m workspace and no keep-out (every
    face 5 to 6 m from the endpoint, beyond d_abs_max = 4 m), γ = 1, margin 0.5 mm; its controller
    on the Python tick."""
    text = SETUP.split("[[keepout]]")[0].replace("min = [0.00, -0.40, -0.50]", "min = [-5.5, -5.5, -5.5]").replace(
        "max = [0.60, 0.30, 0.25]", "max = [5.5, 5.5, 5.5]")
    text += "[qp]\ngamma = 1.0\nmargin = 0.0005\n[start]\nq_deg = [40, 0, 20, 100, 0, 0, 0]\n"
    ctl = qpsafe.SafetyController(points_only_config(folder, text))
    ctl.native = None
    return ctl


def test_a_face_farther_than_d_abs_max_is_held_at_d_abs_max_in_the_qps_rows(tmp_path):
    """Row distances are clamped to the monitor's proven |d| ≤ d_abs_max = 4 m: with the workspace's
    faces 5 to 6 m from the endpoint, every workspace row's bound handed to the solver is
    (γ(4 − m) − δ)/dt, and a small answer is still the command as it stands."""
    from qpsafe.laws.qp import TIGHTEN

    ctl = _beyond_d_abs_max(tmp_path)
    rec = _Recording()
    ctl.qp.solver = rec
    q = np.array(ctl.cfg.start_q)
    rec.x = np.full(ctl.arm.nq, 0.01)
    qd = ctl.step(q, np.array([4.5, 0.0, 0.0]), DT)
    assert ctl.last.path == "qp", (ctl.last.path, ctl.last.why)
    np.testing.assert_array_equal(qd, rec.x)
    p = ctl.arm.endpoint(q)
    assert np.all(5.5 - np.abs(p) > CONSTANTS.d_abs_max)
    labels = ctl.qp.rows.labels
    ws = [k for k, lab in enumerate(labels) if lab.startswith("endpoint@workspace")]
    assert len(ws) == 6
    u = rec.inputs[-1][3]
    m = ctl.qp.rows.m
    for k in ws:
        assert u[k] == pytest.approx((ctl.cfg.qp.gamma * (CONSTANTS.d_abs_max - m[k]) - TIGHTEN) / DT, rel=1e-14), labels[k]


def test_a_row_gradient_beyond_g_abs_max_is_outside_the_proven_range(rig, monkeypatch):  # noqa: F811
    """The monitor's theorems cover |g_i| ≤ g_abs_max = 2 m/rad: a tick whose rows hold an entry of
    exactly ±2 (here put into the first or the last face row, either sign) checks its answer as any
    other (q̇ = 0 passes whole in a safe state); one ulp beyond it refuses every command but zero."""
    ctl, adv, truth = rig
    rng = np.random.default_rng(1637)
    fixed = _Fixed()
    rows = ctl.qp.rows
    build = rows.build
    q, = _roomy_states(ctl, truth, rng, 1, room=0.1)
    try:
        ctl.qp.solver = fixed
        fixed.x = np.zeros(ctl.arm.nq)
        for r in (0, ctl.qp.R - 1):
            for j in (0, ctl.arm.nq - 1):
                for sign in (1.0, -1.0):
                    for value, path in ((2.0, "qp"), (float(np.nextafter(2.0, 3.0)), "fallback")):

                        def bent(kin, r=r, j=j, v=sign * value):
                            build(kin)
                            rows.G[r, j] = v

                        monkeypatch.setattr(rows, "build", bent)
                        qd = ctl.step(q, desired(rng), DT)
                        monkeypatch.undo()
                        assert ctl.last.path == path, (r, j, sign, value, ctl.last.path, ctl.last.why)
                        if path == "fallback":
                            assert ctl.last.why == "linear check: inputs outside the proven ranges", ctl.last.why
                        np.testing.assert_array_equal(qd, np.zeros(ctl.arm.nq))
    finally:
        ctl.qp.solver = adv


def test_with_a_face_beyond_d_abs_max_only_a_distance_below_minus_d_abs_max_refuses_recovery(tmp_path):
    """Clamping a far face (workspace faces 5 to 6 m away) is not a deep row: a joint inside its
    margin, or exactly 4 m (rad) past its limit — a row distance of exactly −d_abs_max, in range —
    still goes to recovery; only a distance below −d_abs_max refuses it."""
    ctl = _beyond_d_abs_max(tmp_path)
    arm, p = ctl.arm, ctl.cfg.qp
    q0 = np.array(ctl.cfg.start_q)
    exact = 0
    for i in range(arm.nq):
        q = q0.copy()
        q[i] = arm.q_max[i] - 0.5 * p.joint_margin
        ctl.step(q, np.array([0.1, 0.0, 0.0]), DT)
        assert ctl.last.path != "stop" and "inside a margin" in (ctl.last.why or "inside a margin"), (i, ctl.last.why)
        q[i] = arm.q_max[i] + 4.0
        if arm.q_max[i] - q[i] != -CONSTANTS.d_abs_max:
            continue
        exact += 1
        ctl.step(q, np.array([0.1, 0.0, 0.0]), DT)
        assert "row distance below" not in (ctl.last.why or ""), (i, ctl.last.why)
        q[i] = np.nextafter(q[i], np.inf)
        ctl.step(q, np.array([0.1, 0.0, 0.0]), DT)
        assert ctl.last.path == "stop" and "row distance below" in ctl.last.why, (i, ctl.last.why)
    assert exact >= 2, exact


def test_a_qpmode_built_without_a_body_set_up_guards_the_default_body(seated):
    """QPMode(..., body omitted) is QPMode(..., body=BodySetup()): the arm's capsules with their
    default radii and no exemption — the same pairs and the same margins."""
    from qpsafe.barriers import BodySetup
    from qpsafe.qpmode import QPMode

    ctl = qpsafe.SafetyController(seated, mode="qp")
    qp0, cfg = ctl.qp, seated
    args = (ctl.arm, qp0.p, qp0.points, qp0.damping, qp0.vmax, cfg.workspace.lo, cfg.workspace.hi,
            [(k.name, k.lo, k.hi) for k in cfg.keepouts])
    plain, default = QPMode(*args), QPMode(*args, body=BodySetup())
    assert any(lab.startswith(c.name + "@") for c in ctl.arm.capsules for lab in plain.pair_labels)
    assert plain.pair_labels == default.pair_labels and len(plain.pair_labels) > len(cfg.keepouts)
    np.testing.assert_array_equal(plain.rows.m, default.rows.m)


def test_a_row_exactly_at_the_rounding_allowance_accepts_standing_still(tmp_path):
    """q̇ = 0 passes a row exactly when γ(d − m) ≥ eps (row_holds: 0 ≤ γ(d − m) − eps), closed: with a
    joint margin of 0 and γ = 1, a joint exactly eps = 2⁻⁴⁰ rad inside its upper limit leaves the
    state safe (a command toward the limit falls back to zero, as in any safe state), and beside
    another joint past its range that row is not named among the violated ones (every joint)."""
    mpl = qpsafe.load_config(CONFIGS / "seated.toml").arm_file.read_text()
    (tmp_path / "arm_points_only.toml").write_text(points_only_arm(mpl))
    (tmp_path / "setup.toml").write_text(_far_setup(0.0005, 0.0, 0.0))
    ctl = qpsafe.SafetyController(qpsafe.load_config(tmp_path / "setup.toml"))
    ctl.native = None
    arm, eps, n = ctl.arm, CONSTANTS.eps, ctl.arm.nq
    assert ctl.cfg.qp.joint_margin == 0.0 and ctl.cfg.qp.gamma == 1.0
    fixed = _Fixed()
    ctl.qp.solver = fixed
    q0 = np.array(ctl.cfg.start_q)
    for i in range(n):
        q = q0.copy()
        q[i] = arm.q_max[i] - eps
        assert arm.q_max[i] - q[i] == eps
        x = np.zeros(n)
        x[i] = 0.01
        fixed.x = x
        qd = ctl.step(q, np.array([4.5, 0.0, 0.0]), DT)
        assert ctl.last.path == "fallback" and ctl.last.fallback_scale == 0.0, (i, ctl.last.path, ctl.last.why)
        np.testing.assert_array_equal(qd, np.zeros(n))
        k = (i + 1) % n
        q[k] = arm.q_max[k] + 1e-3
        fixed.x = np.zeros(n)
        ctl.step(q, np.array([4.5, 0.0, 0.0]), DT)
        assert ctl.last.why.startswith(f"inside a region: joint {k + 1} upper;"), (i, k, ctl.last.why)
