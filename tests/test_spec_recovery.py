"""QP mode's recovery (QPMode._recovery, _proven_retreat, _recovery_candidates), stated as what a
caller sees (docs/qp.md "Recovery"; proofs/Loop.v's decision tree, proofs/Progress.v's ask).

A state is unsafe when some row rejects q̇ = 0. Then, in this order:

1. the barrier QP's answer under the proven rows with the true d → path "qp" inside a margin,
   "recovery" inside a region (a pair's true clearance below 0 or a joint outside its range);
2. the proven-row retreat: the slowest command under the same rows, blended toward the QP's
   answer by a bisection of RETREAT_BISECTIONS = 6 steps (t on the grid k/64);
3. the recovery rows (every violated row strictly away, every healthy row held), each candidate
   tried on the ladder s₀, s₀/2, ..., s₀·2⁻³⁹ (RECOVERY_HALVINGS = 40 rungs);
4. none → "stop", the zero command.

An unsafe tick with dt below the proven dt_min, or a row distance below −d_abs_max, is refused
before any of it. The tests hand the tick chosen commands through a 'solver' that returns what it
is told (the rig of tests/test_qp_path_check.py: the MPL's control points only, γ = 1).
"""

from __future__ import annotations

import numpy as np
import pytest

import qpsafe
from qpsafe.laws.qp import SolveResult
from qpsafe.monitor import CONSTANTS

from .conftest import CONFIGS
from .test_qp_path_check import SETUP, Truth, desired, points_only_arm, points_only_config


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    cfg = points_only_config(tmp_path_factory.mktemp("recovery"))
    ctl = qpsafe.SafetyController(cfg)
    ctl.native = None                    # the Python tick (its solver is the one handed to it)
    return ctl, Truth(cfg, ctl.arm)


class Told:
    """A 'solver' that returns the command it is told: ``x`` for the barrier QP (eq. 9's cost),
    ``retreat`` for the proven-row retreat's QP (its diagonal cost), ``others`` for the rest."""

    name = "told"

    def __init__(self, x, retreat=None, others=None, ok=True):
        self.x, self.retreat, self.others, self.ok = x, retreat, others, ok
        self.calls: list[str] = []
        self.inputs: list[tuple] = []          # (H, g, C, u, lb, ub) of each call, copied

    def solve(self, H, g, C, u, lb, ub):
        diag = bool(np.array_equal(H, np.diag(np.diag(H))))
        if not self.calls:
            kind, x = "barrier", self.x
        elif diag and self.retreat is not None:
            kind, x = "retreat", self.retreat
        else:
            kind, x = "other", self.others if self.others is not None else np.full(len(lb), np.nan)
        self.calls.append(kind)
        self.inputs.append(tuple(np.array(a, float) for a in (H, g, C, u, lb, ub)))
        ok = self.ok if kind == "barrier" else True
        return SolveResult(np.array(x, float), ok, "told" if ok else "told failed", 3, 0.0)


def _roomy(ctl, truth, rng, room=0.05, fix=None):
    """A state with every clearance above ``room`` and every joint 0.1 rad inside its range, but
    for the joints ``fix = {i: value}``."""
    q0, arm = np.array(ctl.cfg.start_q), ctl.arm
    for _ in range(20000):
        q = np.clip(q0 + rng.normal(scale=0.5, size=arm.nq), arm.q_min + 0.1, arm.q_max - 0.1)
        for i, v in (fix or {}).items():
            q[i] = v
        if truth.clearances(q, euclid=True).min() > room:
            return q
    raise AssertionError(f"no roomy state with {fix}")


def _in_margin(ctl, i, up):
    arm, p = ctl.arm, ctl.cfg.qp
    return arm.q_max[i] - 0.5 * p.joint_margin if up else arm.q_min[i] + 0.5 * p.joint_margin


def _step(ctl, solver, q, dt, rng):
    ctl.qp.solver = solver
    qd = ctl.step(q, desired(rng), dt)
    return qd, ctl.last


# -- 0: refused before recovery ---------------------------------------------------------------------

def test_an_unsafe_tick_below_the_proven_dt_min_is_refused_and_one_at_dt_min_is_not(rig):
    """Inside a margin (one joint, every joint and end), a tick of dt below dt_min = 2⁻¹² s (its rows
    would be checked with dt raised to dt_min, which an unsafe state does not make sound) is the
    zero command with scale 0 and no iterations, and says why; at exactly dt_min recovery runs."""
    ctl, truth = rig
    rng = np.random.default_rng(1701)
    n = ctl.arm.nq
    dmin = CONSTANTS.dt_min
    for i in range(n):
        for up in (True, False):
            q = _roomy(ctl, truth, rng, fix={i: _in_margin(ctl, i, up)})
            qd, rec = _step(ctl, Told(np.zeros(n)), q, np.nextafter(dmin, 0.0), rng)
            assert rec.path == "stop", (i, up, rec.path, rec.why)
            assert rec.why.startswith("unsafe state with dt = ") and "below the monitor's proven dt_min" in rec.why, rec.why
            assert rec.why.endswith(": recovery refused"), rec.why
            assert rec.fallback_scale == 0.0 and rec.iterations == 0, (rec.fallback_scale, rec.iterations)
            np.testing.assert_array_equal(qd, np.zeros(n))
            away = np.zeros(n)                 # out of the margin in one tick of dt_min: > m_j/2 / dt_min rad/s
            vlim = min(ctl.qp.vmax[i], CONSTANTS.qdot_abs_max)
            away[i] = -0.98 * vlim if up else 0.98 * vlim
            qd, rec = _step(ctl, Told(away), q, dmin, rng)
            assert rec.path == "qp" and rec.why is None, (i, up, rec.path, rec.why)
            np.testing.assert_array_equal(qd, away)


def test_a_row_distance_below_minus_d_abs_max_is_named_at_any_dt(rig):
    """A joint 4.5 rad past its range (a row distance below −d_abs_max = −4 m, outside the proven
    range) stops the tick whatever dt is, at exactly dt_min and at 100 Hz: the why names the
    distance, not the dt; the record's scale is 0 and its iterations 0."""
    ctl, truth = rig
    rng = np.random.default_rng(1702)
    arm, n = ctl.arm, ctl.arm.nq
    for i in range(n):
        for up in (True, False):
            q = _roomy(ctl, truth, rng, room=0.0)
            q[i] = arm.q_max[i] + 4.5 if up else arm.q_min[i] - 4.5
            for dt in (CONSTANTS.dt_min, 0.01):
                qd, rec = _step(ctl, Told(np.zeros(n)), q, dt, rng)
                assert rec.path == "stop", (i, up, dt, rec.path)
                assert rec.why == (f"unsafe state with a row distance below −{CONSTANTS.d_abs_max} m (outside the "
                                   "proven range): recovery refused"), (i, up, dt, rec.why)
                assert rec.fallback_scale == 0.0 and rec.iterations == 0, (rec.fallback_scale, rec.iterations)
                np.testing.assert_array_equal(qd, np.zeros(n))


# -- the why: inside a region or a margin, and which rows ---------------------------------------------

def _retreat_of(ctl, q, dt, rows, extra=1e-6):
    """A retreat that moves each violated joint row (i, up) away by exactly its proven row's ask
    γ(m_j − d) plus ``extra``: that row's slack γ(d − m_j) − g·q̇·dt is then ``extra``."""
    arm, p = ctl.arm, ctl.cfg.qp
    v = np.zeros(arm.nq)
    for i, up in rows:
        d = arm.q_max[i] - q[i] if up else q[i] - arm.q_min[i]
        speed = (p.gamma * (p.joint_margin - d) + extra) / dt
        v[i] = -speed if up else speed
    return v


def test_the_why_names_the_first_four_violated_rows_in_row_order_and_marks_more(rig):
    """The why of an unsafe tick names the violated rows in the rows' order — face rows, then every
    joint's upper row, then every joint's lower row — the first four of them, followed by " ..."
    only when there are more than four. Here joints inside their margins (4, then 5, alternating
    ends), the barrier QP's answer unusable (NaN) and the proven-row retreat taken (t = 0)."""
    ctl, truth = rig
    rng = np.random.default_rng(1703)
    n, dt = ctl.arm.nq, 0.01
    U, L = True, False
    for rows, tail in (([(1, U), (2, L), (4, U), (5, L)], ""), ([(6, L), (4, U), (5, U), (1, L), (2, L)], " ..."),
                       ([(6, U), (5, L), (4, L), (3, U)], "")):
        q = _roomy(ctl, truth, rng, room=0.02, fix={i: _in_margin(ctl, i, up) for i, up in rows})
        names = [f"joint {i + 1} upper" for i in sorted(i for i, up in rows if up)]
        names += [f"joint {i + 1} lower" for i in sorted(i for i, up in rows if not up)]
        v0 = _retreat_of(ctl, q, dt, rows)
        qd, rec = _step(ctl, Told(np.full(n, np.nan), retreat=v0), q, dt, rng)
        assert rec.why == ("inside a margin: " + ", ".join(names[:4]) + tail
                           + "; proven-row retreat (t = 0 of the barrier QP's answer)"), (rows, rec.why)
        assert rec.path == "qp" and rec.fallback_scale == 1.0, (rec.path, rec.fallback_scale)
        np.testing.assert_array_equal(qd, v0)


def test_the_proven_rows_answer_records_its_least_row_slack_whichever_joint(rig):
    """Steps 1 and 2 (the barrier QP's answer under the proven rows; else the proven-row retreat)
    record the command as the solver gave it, scale 1, and min_slack the least γ(d − m) − g·q̇·dt
    over every row — here the violated joint's row, left 1e-6 rad of slack (every joint, both ends:
    the last row of all is joint 7's lower row). Inside the margin the path is "qp", past the range
    (by 1 mrad: a region) "recovery", and the why says which step gave the command."""
    ctl, truth = rig
    rng = np.random.default_rng(1704)
    arm, n, dt, p = ctl.arm, ctl.arm.nq, 0.01, ctl.cfg.qp
    for i in range(n):
        for up in (True, False):
            end = "upper" if up else "lower"
            for place in ("margin", "region"):
                edge = _in_margin(ctl, i, up) if place == "margin" else (
                    arm.q_max[i] + 1e-3 if up else arm.q_min[i] - 1e-3)
                q = _roomy(ctl, truth, rng, fix={i: edge})
                v0 = _retreat_of(ctl, q, dt, [(i, up)])
                for step in ("barrier", "retreat"):
                    told = Told(v0) if step == "barrier" else Told(np.full(n, np.nan), retreat=v0)
                    qd, rec = _step(ctl, told, q, dt, rng)
                    assert rec.path == ("qp" if place == "margin" else "recovery"), (i, up, place, step, rec.path, rec.why)
                    if step == "retreat":
                        assert rec.why == (f"inside a {place}: joint {i + 1} {end}; proven-row retreat "
                                           "(t = 0 of the barrier QP's answer)"), rec.why
                    elif place == "region":
                        assert rec.why == f"inside a region: joint {i + 1} {end}; barrier QP (proven rows)", rec.why
                    else:
                        assert rec.why is None, rec.why
                    np.testing.assert_array_equal(qd, v0)
                    assert rec.fallback_scale == 1.0
                    up_s = ((arm.q_max - q) - p.joint_margin) * p.gamma - (v0 + 0.0) * dt
                    down_s = ((q - arm.q_min) - p.joint_margin) * p.gamma - (0.0 - v0) * dt
                    rows = ctl.qp.rows
                    face_s = (rows.d - rows.m) * p.gamma - (rows.G @ v0) * dt
                    slacks = np.concatenate((face_s, up_s, down_s))
                    assert np.argmin(slacks) == ctl.qp.R + i + (0 if up else n), (i, up, np.argmin(slacks))
                    assert rec.min_slack == pytest.approx(1e-6, abs=1e-12), (i, up, place, step, rec.min_slack)


def test_a_joint_outside_its_range_is_inside_a_region_and_one_exactly_on_its_limit_is_not(rig):
    """A joint past either end of its range (by 1 mrad; every joint and end) puts the arm inside a
    region: the barrier QP's answer that retreats it by the proven row is taken whole (scale 1) as
    path "recovery", why naming the row. Exactly on the limit (q = q_max or q_min: distance 0) it is
    only inside the margin: the same kind of answer is path "qp"."""
    ctl, truth = rig
    rng = np.random.default_rng(1705)
    arm, n, dt = ctl.arm, ctl.arm.nq, 0.01
    vlim = np.minimum(ctl.qp.vmax, CONSTANTS.qdot_abs_max)
    for i in range(n):
        for up in (True, False):
            end = "upper" if up else "lower"
            for past, path in ((1e-3, "recovery"), (0.0, "qp")):
                q = _roomy(ctl, truth, rng, fix={i: arm.q_max[i] + past if up else arm.q_min[i] - past})
                x = np.zeros(n)
                x[i] = -0.9 * vlim[i] if up else 0.9 * vlim[i]
                qd, rec = _step(ctl, Told(x), q, dt, rng)
                assert rec.path == path, (i, up, past, rec.path, rec.why)
                if path == "recovery":
                    assert rec.why == f"inside a region: joint {i + 1} {end}; barrier QP (proven rows)", rec.why
                else:
                    assert rec.why is None, rec.why
                assert rec.fallback_scale == 1.0
                np.testing.assert_array_equal(qd, x)


def _one_pair_breached(ctl, truth, rng, k, depth=0.01):
    """A state with pair k's true clearance in [−depth, 0) and every other pair's above 0.01, every
    joint 0.1 rad inside its range."""
    q0, arm = np.array(ctl.cfg.start_q), ctl.arm
    for _ in range(40000):
        q = np.clip(q0 + rng.normal(scale=0.8, size=arm.nq), arm.q_min + 0.1, arm.q_max - 0.1)
        c = truth.clearances(q, euclid=True)
        if -depth <= c[k] < 0.0 and np.delete(c, k).min() > 0.01:
            return q
    raise AssertionError(f"no state with only pair {k} breached")


def test_any_one_pair_breached_is_inside_a_region(rig):
    """Whichever pair (point, fixture) alone has a true clearance below 0 — the endpoint out of the
    workspace or in a keep-out, the wrist ball in a keep-out, the last pair included — the state is
    inside a region and the why names one of that pair's rows, whatever recovery then does."""
    ctl, truth = rig
    rng = np.random.default_rng(1706)
    n = ctl.arm.nq
    for k, pair in enumerate(ctl.qp.pair_labels):
        q = _one_pair_breached(ctl, truth, rng, k)
        qd, rec = _step(ctl, Told(np.zeros(n)), q, 0.01, rng)
        assert rec.why is not None and rec.why.startswith(f"inside a region: {pair}"), (pair, rec.path, rec.why)


def test_a_point_exactly_on_a_workspace_face_is_in_the_margin_and_one_ulp_past_it_in_a_region(tmp_path, rig):
    """The region is open: a pair whose true clearance is exactly 0 (here the endpoint exactly on
    the workspace's +x face, the face moved onto it) is only inside the margin; the face one ulp
    nearer (the endpoint one ulp outside the workspace) puts it inside a region."""
    ctl0, truth = rig
    rng = np.random.default_rng(1707)
    mpl = qpsafe.load_config(CONFIGS / "seated.toml").arm_file.read_text()
    (tmp_path / "arm_points_only.toml").write_text(points_only_arm(mpl))
    n = ctl0.arm.nq
    for _ in range(3):
        q = _roomy(ctl0, truth, rng, room=0.03)
        px = float(ctl0.qp.positions(q)[ctl0.qp.end_index][0])
        assert px > 0.1
        for hi, place in ((px, "margin"), (float(np.nextafter(px, -np.inf)), "region")):
            text = SETUP.replace("max = [0.60, 0.30, 0.25]", f"max = [{hi!r}, 0.30, 0.25]")
            assert text != SETUP
            (tmp_path / "setup.toml").write_text(text)
            ctl = qpsafe.SafetyController(qpsafe.load_config(tmp_path / "setup.toml"))
            ctl.native = None
            c = ctl.qp.clearances(ctl.qp.positions(q))
            assert c[0] == (0.0 if place == "margin" else -(px - hi)) and (c[1:] > 0).all(), c
            qd, rec = _step(ctl, Told(np.zeros(n)), q, 0.01, rng)
            assert rec.why.startswith(f"inside a {place}: endpoint@workspace:+x"), (place, rec.why)


# -- 2: the proven-row retreat ------------------------------------------------------------------------

def test_the_retreat_is_the_slowest_command_under_the_barrier_qps_own_rows(rig):
    """The retreat's QP: H = diag(w_i² + λ²) (w the path check's reach weights, λ the damping),
    g = 0, and the barrier QP's rows, bounds and velocity box unchanged (every joint, both ends)."""
    ctl, truth = rig
    rng = np.random.default_rng(1708)
    n, dt = ctl.arm.nq, 0.01
    w, lam = ctl.qp.reach_w, ctl.qp.damping          # (the set-up's damping = 0.005)
    assert lam == 0.005 and (w > 0).all()
    for i in range(n):
        for up in (True, False):
            q = _roomy(ctl, truth, rng, fix={i: _in_margin(ctl, i, up)})
            told = Told(np.full(n, np.nan), retreat=_retreat_of(ctl, q, dt, [(i, up)]))
            _step(ctl, told, q, dt, rng)
            assert told.calls[:2] == ["barrier", "retreat"], told.calls
            (H0, g0, *rows0), (H, g, *rows) = told.inputs[:2]
            np.testing.assert_allclose(H, np.diag(w * w + lam * lam), rtol=1e-15, atol=0)
            np.testing.assert_array_equal(g, np.zeros(n))
            for a, b in zip(rows0, rows):
                np.testing.assert_array_equal(a, b)


def _blend_case(ctl, truth, rng, i, k, dt, share):
    """Joint i inside its upper margin, the retreat v₀ moving it out (1e-6 rad to spare), and a
    barrier QP answer x = v₀ + c·e_k whose joint k runs at vlim_k/share: a blend v₀ + t(x − v₀) keeps
    joint k within its velocity limit exactly when t ≤ share."""
    q = _roomy(ctl, truth, rng, room=0.06, fix={i: _in_margin(ctl, i, True)})
    v0 = _retreat_of(ctl, q, dt, [(i, True)])
    vlim = min(ctl.qp.vmax[k], CONSTANTS.qdot_abs_max)
    x = v0.copy()
    x[k] = vlim / share
    return q, v0, x


def test_the_retreat_blends_toward_the_qps_answer_on_the_grid_of_sixty_fourths(rig):
    """When the QP's answer x fails the monitor and the retreat v₀ passes, the command is the blend
    v₀ + t(x − v₀) with t the largest multiple of 1/64 whose blend passes (six bisection steps on
    [0, 1]): with blends passing exactly for t ≤ 0.305, t = 19/64 (0.3047 = 39/128 would pass too,
    and is not on the grid); with blends passing only for t ≤ 0.01 (< 1/64), t = 0: v₀ itself."""
    ctl, truth = rig
    rng = np.random.default_rng(1709)
    n, dt = ctl.arm.nq, 0.01
    for i, k in ((0, 1), (3, 6), (6, 2), (4, 5)):
        for share, t, shown in ((0.305, 19 / 64, "0.297"), (0.01, 0.0, "0")):
            q, v0, x = _blend_case(ctl, truth, rng, i, k, dt, share)
            qd, rec = _step(ctl, Told(x, retreat=v0), q, dt, rng)
            assert rec.path == "qp", (i, k, share, rec.path, rec.why)
            assert rec.why == (f"inside a margin: joint {i + 1} upper; proven-row retreat (t = {shown} of the "
                               "barrier QP's answer)"), (i, k, share, rec.why)
            np.testing.assert_array_equal(qd, v0 + t * (x - v0) if t else v0)
            assert rec.fallback_scale == 1.0


def test_a_retreat_that_does_not_keep_the_proven_row_is_not_taken(rig):
    """A retreat v₀ that moves the violated joint away by 1e-6 rad less than its proven row asks
    (and a barrier QP answer that cannot be used) is not the command: recovery's weaker rows decide
    (here the push along the row), and the why does not name the retreat."""
    ctl, truth = rig
    rng = np.random.default_rng(1710)
    n, dt = ctl.arm.nq, 0.01
    for i in range(n):
        for up in (True, False):
            q = _roomy(ctl, truth, rng, fix={i: _in_margin(ctl, i, up)})
            v0 = _retreat_of(ctl, q, dt, [(i, up)], extra=-1e-6)
            qd, rec = _step(ctl, Told(np.full(n, np.nan), retreat=v0), q, dt, rng)
            assert "proven-row retreat" not in rec.why, (i, up, rec.why)
            assert not np.array_equal(qd, v0), (i, up)
            assert rec.path == "recovery", (i, up, rec.path, rec.why)


# -- 3: recovery's weaker rows: the candidates' ladder and the choice among them ----------------------
#
# Here recovery's candidate list is replaced by chosen commands (QPMode._recovery_candidates is the
# generator of (name, q̇, solver result) that _recovery draws from), the barrier QP's answer and the
# retreat's are unusable (NaN), and the one violated row is joint i's upper row (inside its margin):
# with no face row violated the ask's scale s₀ is 1, so every candidate's ladder is 1, 1/2, 1/4, ...

def _weak(ctl, truth, rng, monkeypatch, cands, i=2, dt=0.01, up=True):
    """One tick in joint i's upper (or lower) margin with recovery's candidates ``cands`` [(name, q̇)]."""
    q = _roomy(ctl, truth, rng, room=0.06, fix={i: _in_margin(ctl, i, up)})
    n = ctl.arm.nq
    given = [(name, np.array(v, float), SolveResult(np.array(v, float), True, f"status of {name}", 7 + k, 0.0))
             for k, (name, v) in enumerate(cands)]
    monkeypatch.setattr(ctl.qp, "_recovery_candidates", lambda x, finite, res, zero_ok, dt: iter(given))
    try:
        return _step(ctl, Told(np.full(n, np.nan)), q, dt, rng)
    finally:
        monkeypatch.undo()


def _away(ctl, i, speed):
    """q̇ moving joint i down (away from its upper limit) at ``speed`` rad/s."""
    v = np.zeros(ctl.arm.nq)
    v[i] = -speed
    return v


def test_each_candidate_is_tried_on_forty_rungs_from_its_scale(rig, monkeypatch):
    """A candidate is tried at s = 1, 1/2, ..., 2⁻³⁹ (RECOVERY_HALVINGS = 40 rungs) and the first
    rung whose s·q̇ passes the recovery monitor is taken: a retreat 1.5·2³⁸ times over joint i's
    velocity limit passes first at 2⁻³⁹ (0.75 of the limit) and is the command, scale 2⁻³⁹, with
    that candidate's solver status and iterations; one 1.5·2³⁹ times over would pass only at 2⁻⁴⁰,
    which is not tried: no command passes and the tick stops. One within the limit is taken whole."""
    ctl, truth = rig
    rng = np.random.default_rng(1711)
    for i in (0, 2, 6):
        vlim = min(ctl.qp.vmax[i], CONSTANTS.qdot_abs_max)
        v = _away(ctl, i, 1.5 * 2.0 ** 38 * vlim)
        qd, rec = _weak(ctl, truth, rng, monkeypatch, [("push away", v)], i=i)
        assert rec.path == "recovery" and rec.fallback_scale == 2.0 ** -39, (i, rec.path, rec.fallback_scale, rec.why)
        assert rec.why == f"inside a margin: joint {i + 1} upper; push away", rec.why
        assert (rec.solver_status, rec.iterations) == ("status of push away", 7)
        np.testing.assert_array_equal(qd, v * 2.0 ** -39)
        qd, rec = _weak(ctl, truth, rng, monkeypatch, [("push away", _away(ctl, i, 1.5 * 2.0 ** 39 * vlim))], i=i)
        assert rec.path == "stop" and rec.fallback_scale == 0.0 and rec.iterations == 0, (i, rec.path, rec.why)
        assert rec.why == f"inside a margin: joint {i + 1} upper; no recovery command passed the monitor", rec.why
        np.testing.assert_array_equal(qd, np.zeros(ctl.arm.nq))
        v = _away(ctl, i, 0.75 * vlim)
        qd, rec = _weak(ctl, truth, rng, monkeypatch, [("move-away QP", v)], i=i)
        assert rec.fallback_scale == 1.0 and rec.why.endswith("; move-away QP"), (rec.fallback_scale, rec.why)
        np.testing.assert_array_equal(qd, v)


def test_a_candidate_that_leaves_a_violated_row_where_it_is_is_not_taken(rig, monkeypatch):
    """The recovery monitor asks every violated row to move strictly away (g·q̇·dt ≤ −eps): a
    command that moves another joint only (joint i's row still) passes no rung, even as the barrier
    QP's answer; nor does one moving joint i toward its limit. Then the next candidate is taken."""
    ctl, truth = rig
    rng = np.random.default_rng(1712)
    for i, k in ((2, 4), (6, 0)):
        vlim = min(ctl.qp.vmax[i], CONSTANTS.qdot_abs_max)
        still = np.zeros(ctl.arm.nq)
        still[k] = 0.5
        for first in (still, -_away(ctl, i, 0.5 * vlim)):
            qd, rec = _weak(ctl, truth, rng, monkeypatch, [("barrier QP", first), ("move-away QP", _away(ctl, i, 0.1))], i=i)
            assert rec.why.endswith("; move-away QP") and rec.fallback_scale == 1.0, (i, rec.why)
            np.testing.assert_array_equal(qd, _away(ctl, i, 0.1))
        qd, rec = _weak(ctl, truth, rng, monkeypatch, [("barrier QP", still)], i=i)
        assert rec.path == "stop", (i, rec.path, rec.why)


def test_of_the_candidates_that_pass_the_largest_proven_climb_is_taken(rig, monkeypatch):
    """Of the candidates that pass, the one whose slowest violated row moves away the most (its
    proven climb; a joint row is linear: no bound taken off) is the command, whatever the order; on
    a tie the first. The barrier QP's answer is taken at once if it passes whole (s = 1), even when
    a later candidate would climb more, but not when it passes only at s = 1/2. A non-finite
    candidate is passed over."""
    ctl, truth = rig
    rng = np.random.default_rng(1713)
    i = 3
    vlim = min(ctl.qp.vmax[i], CONSTANTS.qdot_abs_max)
    slow, fast = _away(ctl, i, 0.3 * vlim), _away(ctl, i, 0.6 * vlim)
    nan = np.full(ctl.arm.nq, np.nan)
    cases = [
        ([("A", slow), ("B", fast)], "B", 1.0),
        ([("B", fast), ("A", slow)], "B", 1.0),
        ([("A", slow), ("A again", slow.copy())], "A", 1.0),
        ([("barrier QP", slow), ("B", fast)], "barrier QP", 1.0),
        ([("barrier QP", _away(ctl, i, 1.5 * vlim)), ("B", _away(ctl, i, 0.9 * vlim))], "B", 1.0),
        ([("barrier QP", _away(ctl, i, 1.5 * vlim)), ("B", slow)], "barrier QP", 0.5),
        ([("N", nan), ("A", slow)], "A", 1.0),
    ]
    for cands, name, s in cases:
        qd, rec = _weak(ctl, truth, rng, monkeypatch, cands, i=i)
        assert rec.why == f"inside a margin: joint {i + 1} upper; {name}", ([c for c, _ in cands], rec.why)
        assert rec.fallback_scale == s, ([c for c, _ in cands], rec.fallback_scale)
        v = dict(cands)[name]
        np.testing.assert_array_equal(qd, v * s)
        assert rec.solver_status == f"status of {name}"


@pytest.fixture(scope="module")
def face(tmp_path_factory, rig):
    """The endpoint 0.2 mm inside the workspace's +x face (margin 0.5 mm: that face row is violated,
    every other row healthy and roomy): the rig's set-up with that face moved, the state, the row's
    g (the endpoint Jacobian's x row) and K = Σ reach weights."""
    ctl0, truth = rig
    rng = np.random.default_rng(1714)
    q = _roomy(ctl0, truth, rng, room=0.06)
    px = float(ctl0.qp.positions(q)[ctl0.qp.end_index][0])
    path = tmp_path_factory.mktemp("face") / "setup.toml"
    mpl = qpsafe.load_config(CONFIGS / "seated.toml").arm_file.read_text()
    (path.parent / "arm_points_only.toml").write_text(points_only_arm(mpl))
    path.write_text(SETUP.replace("max = [0.60, 0.30, 0.25]", f"max = [{px + 2e-4!r}, 0.30, 0.25]"))
    ctl = qpsafe.SafetyController(qpsafe.load_config(path))
    ctl.native = None
    g = ctl.arm.jacobian(q)[0]
    return ctl, q, g, float(ctl.qp.reach_w.sum())


def _face_tick(face, monkeypatch, cands, dt, rng):
    ctl, q, g, K = face
    given = [(name, np.array(v, float), SolveResult(np.array(v, float), True, f"status of {name}", 1, 0.0))
             for name, v in cands]
    monkeypatch.setattr(ctl.qp, "_recovery_candidates", lambda x, finite, res, zero_ok, dt: iter(given))
    try:
        qd, rec = _step(ctl, Told(np.full(ctl.arm.nq, np.nan)), q, dt, rng)
    finally:
        monkeypatch.undo()
    assert rec.why.startswith("inside a margin: endpoint@workspace:+x;"), rec.why
    np.testing.assert_allclose(ctl.qp.rows.G[0], g, rtol=1e-12, atol=1e-15)   # the violated row's g
    return qd, rec


def _face_cmd(face, away, spin, dt, seed):
    """A command moving the +x face row away by ``away`` metres this tick (−g·q̇·dt), plus a motion
    of norm ``spin`` rad/s that the row does not see (⊥ g): it only adds to |q̇|, so to the bound."""
    ctl, q, g, K = face
    r = np.random.default_rng(seed).normal(size=len(g))
    u = r - (r @ g) / (g @ g) * g
    return -(away / dt) * g / (g @ g) + spin * u / np.linalg.norm(u)


def _ask(face, v, dt):
    """(a, e, ask_scale): the row's move away, the linearisation bound K·|q̇·dt|²/2, min(1, a/(2e))."""
    ctl, q, g, K = face
    a = -float(g @ v) * dt
    e = 0.5 * K * float(v @ v) * dt * dt
    return a, e, min(1.0, a / (2.0 * e))


def test_a_candidate_is_scaled_to_its_ask_when_that_is_below_one(face, monkeypatch):
    """Inside a face's margin a candidate's ladder starts at s₀ = min(1, a/(2e)) (a: the violated face
    row's move away, e: the command's linearisation bound K·|q̇·dt|²/2): a command whose bound is
    large beside its move away is taken at exactly s₀ < 1, meeting the ask (no "short of ..."); one
    whose bound is small is taken whole."""
    rng = np.random.default_rng(1715)
    dt = 0.002
    for away, spin, seed in ((1e-5, 2.0, 1), (5e-6, 1.5, 2), (1e-5, 0.2, 3)):
        v = _face_cmd(face, away, spin, dt, seed)
        a, e, s0 = _ask(face, v, dt)
        qd, rec = _face_tick(face, monkeypatch, [("push away", v)], dt, rng)
        assert rec.path == "recovery" and rec.why.endswith("; push away"), (away, spin, rec.path, rec.why)
        assert rec.fallback_scale == pytest.approx(s0, rel=1e-9), (away, spin, rec.fallback_scale, s0)
        np.testing.assert_allclose(qd, v * s0, rtol=1e-9, atol=1e-15)
        if spin >= 1.0:
            assert s0 < 0.5, s0
        else:
            assert s0 == 1.0, s0


def test_a_candidate_moving_a_violated_face_row_toward_its_fixture_is_never_taken(face, monkeypatch):
    """A command that moves the violated face row toward the face (a < 0: its ask's scale is 0) or
    leaves it (a = 0) passes no rung of any ladder: alone, it is the stop; beside one that moves away,
    that one is taken."""
    rng = np.random.default_rng(1716)
    dt = 0.002
    good = _face_cmd(face, 1e-5, 0.2, dt, 4)
    for away in (-1e-5, 0.0):
        bad = _face_cmd(face, away, 0.2, dt, 5)
        qd, rec = _face_tick(face, monkeypatch, [("barrier QP", bad)], dt, rng)
        assert rec.path == "stop", (away, rec.path, rec.why)
        qd, rec = _face_tick(face, monkeypatch, [("barrier QP", bad), ("move-away QP", good)], dt, rng)
        assert rec.why.endswith("; move-away QP"), (away, rec.why)
        np.testing.assert_array_equal(qd, good)


def test_the_larger_proven_climb_counts_the_bound_against_the_move_away(face, monkeypatch):
    """The proven climb of s·q̇ is a·s − e·s² (the move away less the bound, Progress.v): of a slow
    command with a small bound (taken whole) and one that moves away faster with a large bound
    (taken at s₀ = a/(2e), climb a²/(4e)), the larger climb is the command, whichever that is."""
    rng = np.random.default_rng(1717)
    dt = 0.002
    fast = _face_cmd(face, 1e-5, 2.0, dt, 6)
    a, e, s0 = _ask(face, fast, dt)
    assert s0 < 1.0
    climb_fast = a * a / (4 * e)
    for share, winner in ((0.5, "fast"), (2.0, "slow")):
        slow = _face_cmd(face, share * climb_fast, 0.0, dt, 7)
        a2, e2, s2 = _ask(face, slow, dt)
        assert s2 == 1.0 and a2 - e2 == pytest.approx(share * climb_fast, rel=1e-3)
        for cands in ([("slow", slow), ("fast", fast)], [("fast", fast), ("slow", slow)]):
            qd, rec = _face_tick(face, monkeypatch, cands, dt, rng)
            assert rec.why.endswith(f"; {winner}"), (share, [c for c, _ in cands], rec.why)


def test_when_no_candidate_meets_the_ask_the_best_away_motion_is_taken_and_said(face, monkeypatch):
    """A command whose move away a is so small beside its bound that a·s₀ (s₀ = a/(2e)) is below the
    monitor's eps fails every rung from s₀; then each such candidate is tried on the ladder from
    s = 1, and the one whose violated row moves away the most is the command (on a tie the first),
    its why ending ", short of the linearisation ask"."""
    rng = np.random.default_rng(1718)
    dt = 0.002
    tiny = _face_cmd(face, 2e-9, 2.0, dt, 8)
    more = _face_cmd(face, 4e-9, 2.0, dt, 9)
    for v in (tiny, more):
        a, e, s0 = _ask(face, v, dt)
        assert a * s0 < CONSTANTS.eps and a > CONSTANTS.eps, (a, s0)
    for cands, name in (([("tiny", tiny), ("more", more)], "more"), ([("more", more), ("tiny", tiny)], "more"),
                        ([("tiny", tiny), ("tiny again", tiny.copy())], "tiny")):
        qd, rec = _face_tick(face, monkeypatch, cands, dt, rng)
        assert rec.path == "recovery" and rec.fallback_scale == 1.0, (rec.path, rec.fallback_scale, rec.why)
        assert rec.why.endswith(f"; {name}, short of the linearisation ask"), rec.why
        np.testing.assert_array_equal(qd, dict(cands)[name])


# -- recovery's candidates (QPMode._recovery_candidates), as problems handed to the solver -----------

class Answers:
    """A 'solver' for the candidates' QPs: returns the given answers in turn, records each problem."""

    name = "answers"

    def __init__(self, *answers):
        self.answers = list(answers)
        self.inputs: list[tuple] = []

    def solve(self, H, g, C, u, lb, ub):
        self.inputs.append(tuple(np.array(a, float) for a in (H, g, C, u, lb, ub)))
        x, ok = self.answers[len(self.inputs) - 1]
        return SolveResult(np.array(x, float), ok, "answer ok" if ok else "answer failed", 2, 0.0)


def _candidates(ctl, q, dt, rng, solver, x=None, ok=True):
    """Run one tick at q (so that the QP's rows and bounds are this tick's), then list recovery's
    candidates for the barrier QP answer x (ok or not) with ``solver`` for their QPs."""
    n = ctl.arm.nq
    _step(ctl, Told(np.full(n, np.nan)), q, dt, rng)
    qp = ctl.qp
    zero_ok = qp._hm >= 0.0
    x = np.full(n, np.nan) if x is None else np.asarray(x, float)
    res = SolveResult(x.copy(), ok, "barrier", 5, 0.0)
    qp.solver = solver
    out = list(qp._recovery_candidates(x, bool(np.isfinite(x).all()), res, zero_ok, dt))
    return qp, zero_ok, out


def test_the_candidates_in_order_and_the_move_away_qps_problem(rig):
    """Inside joint i's upper or lower margin: the barrier QP's answer first (only when finite and
    solved), then the linearisation-ask QP, the push and the move-away QP. The move-away QP is the
    barrier QP's problem (H, g, rows) with each violated joint row only asked to move away by δ:
    upper bound max(−δ/dt, lb) above, lower bound min(δ/dt, ub) below, every other bound and row
    unchanged; the push moves that joint alone away at its velocity limit."""
    from qpsafe.laws.qp import TIGHTEN

    ctl, truth = rig
    rng = np.random.default_rng(1719)
    n, dt = ctl.arm.nq, 0.01
    vmax = ctl.qp.vmax
    for i in range(n):
        for up in (True, False):
            q = _roomy(ctl, truth, rng, fix={i: _in_margin(ctl, i, up)})
            x2, x3 = rng.normal(size=n) * 0.1, rng.normal(size=n) * 0.1
            for x, ok in ((np.ones(n) * 0.01, True), (np.ones(n) * 0.01, False), (None, True)):
                solver = Answers((x2, True), (x3, True))
                qp, zero_ok, out = _candidates(ctl, q, dt, rng, solver, x, ok)
                names = [c[0] for c in out]
                first = ["barrier QP"] if x is not None and ok else []
                assert names == first + ["linearisation-ask QP", "push away", "move-away QP"], (i, up, names)
                if first:
                    np.testing.assert_array_equal(out[0][1], x)
                byname = {c[0]: c for c in out}
                np.testing.assert_array_equal(byname["move-away QP"][1], x2)
                np.testing.assert_array_equal(byname["linearisation-ask QP"][1], x3)
                push = np.zeros(n)
                push[i] = -vmax[i] if up else vmax[i]
                # at 1 − PUSH_ROOM = 1 − 1e-12 of the velocity limit, strictly inside it
                np.testing.assert_allclose(byname["push away"][1], push * (1.0 - 1e-12), rtol=4e-16, atol=0)
                assert np.abs(byname["push away"][1][i]) < vmax[i]
                assert byname["push away"][2].status == "answer ok"          # the move-away QP's record
                H, g, C, u, lb, ub = solver.inputs[0]
                np.testing.assert_array_equal(H, qp.H)
                np.testing.assert_array_equal(g, qp.g)
                np.testing.assert_array_equal(C, qp.rows.G)
                np.testing.assert_array_equal(u, qp.u)                       # no face row violated
                want_ub, want_lb = qp.ub.copy(), qp.lb.copy()
                if up:
                    want_ub[i] = max(-TIGHTEN / dt, qp.lb[i])
                else:
                    want_lb[i] = min(TIGHTEN / dt, qp.ub[i])
                np.testing.assert_array_equal(ub, want_ub)
                np.testing.assert_array_equal(lb, want_lb)
                np.testing.assert_array_equal(solver.inputs[1][4], want_lb)   # the ask QP: the same bounds
                np.testing.assert_array_equal(solver.inputs[1][5], want_ub)


def test_the_linearisation_ask_qp_asks_each_violated_face_row_for_twice_the_bound(face, rig):
    """Inside a face's margin: the move-away QP asks the violated face row only to move away by δ
    (bound −δ/dt), the linearisation-ask QP by δ + 2·K·|x₂·dt|²/2 with x₂ the move-away QP's answer
    (bound −(δ + K·|x₂·dt|²)/dt); every healthy row keeps its barrier bound. The push is the
    least-norm command moving that row away (along −g), scaled to the velocity limit at its fastest
    joint. The ask QP is left out when the move-away QP's answer is not finite, and its own answer
    when neither solved nor finite; an unsolved but finite answer is still a candidate."""
    from qpsafe.laws.qp import TIGHTEN

    ctl, q, g, K = face
    rng = np.random.default_rng(1720)
    n, dt = ctl.arm.nq, 0.002
    x2, x3 = rng.normal(size=n) * 0.2, rng.normal(size=n) * 0.2
    solver = Answers((x2, True), (x3, True))
    qp, zero_ok, out = _candidates(ctl, q, dt, rng, solver)
    assert [c[0] for c in out] == ["linearisation-ask QP", "push away", "move-away QP"]
    assert not zero_ok[0] and zero_ok[1:].all()
    u2, u3 = solver.inputs[0][3], solver.inputs[1][3]
    np.testing.assert_array_equal(u2[1:], qp.u[1:])
    np.testing.assert_array_equal(u3[1:], qp.u[1:])
    assert u2[0] == -TIGHTEN / dt
    h = float(np.linalg.norm(x2)) * dt
    assert u3[0] == pytest.approx(-(TIGHTEN + K * h * h) / dt, rel=1e-12)
    for k in (0, 1, 2, 4, 5):                   # H, g, rows, lb, ub: the move-away QP's
        np.testing.assert_array_equal(solver.inputs[1][k], solver.inputs[0][k])
    push = dict((c[0], c[1]) for c in out)["push away"]
    want = -g / (g @ g)
    want = want / np.max(np.abs(want) / qp.vmax)
    np.testing.assert_allclose(push, want, rtol=1e-9, atol=1e-12)
    assert np.max(np.abs(push) / qp.vmax) == pytest.approx(1.0 - 1e-12, rel=1e-15, abs=0)
    # which candidates there are, by the answers' finiteness and status
    nan = x2.copy()
    nan[-1] = np.nan                            # (the last joint only: every entry counts)
    for a2, a3, names in (((nan, True), (x3, True), ["push away", "move-away QP"]),
                          ((nan, False), (x3, True), ["push away"]),
                          ((x2, False), (x3, True), ["linearisation-ask QP", "push away", "move-away QP"]),
                          ((x2, True), (nan, True), ["linearisation-ask QP", "push away", "move-away QP"]),
                          ((x2, True), (nan, False), ["push away", "move-away QP"]),
                          ((x2, True), (x3, False), ["linearisation-ask QP", "push away", "move-away QP"])):
        solver = Answers(a2, a3)
        qp, zero_ok, out = _candidates(ctl, q, dt, rng, solver)
        assert [c[0] for c in out] == names, (a2[1], a3[1], [c[0] for c in out])


def test_the_push_of_the_last_joint_is_scaled_by_that_joints_limit(rig):
    """The push's scale is the largest |push_i|/vmax_i over every joint, the last too: joint 7 alone
    inside its margin gets a push at exactly its velocity limit."""
    ctl, truth = rig
    rng = np.random.default_rng(1721)
    n = ctl.arm.nq
    for up in (True, False):
        q = _roomy(ctl, truth, rng, fix={n - 1: _in_margin(ctl, n - 1, up)})
        qp, zero_ok, out = _candidates(ctl, q, 0.01, rng, Answers((np.zeros(n), True), (np.zeros(n), True)))
        push = dict((c[0], c[1]) for c in out)["push away"]
        want = np.zeros(n)
        want[n - 1] = -qp.vmax[n - 1] if up else qp.vmax[n - 1]
        np.testing.assert_allclose(push, want, rtol=1e-12, atol=1e-12)


def test_a_candidate_short_of_its_ask_at_a_scale_above_one_half_is_tried_from_one(face, monkeypatch):
    """Every candidate whose ask's scale s₀ is below 1, however near, goes to the ladder from s = 1
    when none meets the ask: here a command moving the face row away by 1.4e-12 m (above eps) with a
    bound e of 0.9 of that (s₀ = a/(2e) ≈ 0.56): s₀·a is below eps, so every rung from s₀ fails, and
    the whole command passes."""
    ctl, q, g, K = face
    rng = np.random.default_rng(1722)
    dt = 0.002
    a_want = 1.4e-12
    spin = np.sqrt(2 * 0.9 * a_want / K) / dt          # |q̇|·dt for e = 0.9·a (the part along g is tiny)
    v = _face_cmd(face, a_want, spin, dt, 10)
    a, e, s0 = _ask(face, v, dt)
    assert 0.5 <= s0 < CONSTANTS.eps / a and a > CONSTANTS.eps, (a, e, s0)
    qd, rec = _face_tick(face, monkeypatch, [("move-away QP", v)], dt, rng)
    assert rec.path == "recovery" and rec.fallback_scale == 1.0, (rec.path, rec.why)
    assert rec.why.endswith("; move-away QP"), rec.why
    np.testing.assert_array_equal(qd, v)


def test_the_best_away_motion_is_judged_at_the_scale_each_candidate_passes(face, monkeypatch):
    """On the ladder from s = 1 each candidate is judged by its violated row's move away at the
    scale it passes: a command passing whole with a move away of 6e-9 m beats one moving away by
    1e-8 m whole that passes only at s = 1/2 (over its velocity limit at 1), i.e. by 5e-9 m."""
    ctl, q, g, K = face
    rng = np.random.default_rng(1723)
    dt = 0.002
    vlim = np.minimum(ctl.qp.vmax, CONSTANTS.qdot_abs_max)

    def cmd(away, peak, seed):
        v = _face_cmd(face, away, 1.0, dt, seed)
        u = v + (away / dt) * g / (g @ g)            # the part the row does not see
        return -(away / dt) * g / (g @ g) + u * (peak / np.max(np.abs(u)))

    whole, half = cmd(6e-9, 0.5 * vlim.min(), 11), cmd(1e-8, 1.5 * vlim.min(), 12)
    assert np.all(np.abs(whole) <= vlim) and np.any(np.abs(half) > vlim) and np.all(np.abs(half) <= 2 * vlim)
    for v in (whole, half):
        a, e, s0 = _ask(face, v, dt)
        assert a * s0 < CONSTANTS.eps < 0.5 * a, (a, s0)
    for cands in ([("whole", whole), ("half", half)], [("half", half), ("whole", whole)]):
        qd, rec = _face_tick(face, monkeypatch, cands, dt, rng)
        assert rec.why.endswith("; whole, short of the linearisation ask"), ([c for c, _ in cands], rec.why)
        assert rec.fallback_scale == 1.0
        np.testing.assert_array_equal(qd, whole)
        qd, rec = _face_tick(face, monkeypatch, cands[1:] if cands[0][0] == "whole" else cands[:1], dt, rng)
        assert rec.why.endswith("; half, short of the linearisation ask") and rec.fallback_scale == 0.5, rec.why


def test_a_recovery_record_holds_its_least_row_slack_the_last_row_too(rig, monkeypatch):
    """The recovery command's record: min_slack is the least γ(d − m) − g·q̇·dt over every row — here
    the violated joint's own row, still negative after a slow retreat of 0.01 rad/s (joint 7's lower
    row, the last row of all, and joint 1's upper row)."""
    ctl, truth = rig
    rng = np.random.default_rng(1724)
    p, dt, n = ctl.cfg.qp, 0.01, ctl.arm.nq
    for i, up in ((n - 1, False), (0, True)):
        v = np.zeros(n)
        v[i] = -0.01 if up else 0.01
        qd, rec = _weak(ctl, truth, rng, monkeypatch, [("move-away QP", v)], i=i, up=up)
        assert rec.path == "recovery" and rec.fallback_scale == 1.0, (i, rec.path, rec.why)
        want = p.gamma * (0.5 * p.joint_margin - p.joint_margin) + 0.01 * dt
        assert rec.min_slack == pytest.approx(want, rel=1e-9), (i, up, rec.min_slack, want)


def test_the_move_away_qps_joint_bounds_keep_the_box_non_empty_at_a_tiny_velocity_limit(tmp_path, rig):
    """With velocity limits far below δ/dt (1e-6 °/s: the box ±1.7e-8 rad/s inside ±δ/dt = ±1e-7) the
    move-away QP's bound on a violated joint is the box's own edge where that is nearer than δ/dt:
    above (inside the upper margin), max(−δ/dt, lb) = lb = −vbox; below, for a joint 1e-13 rad
    outside its lower margin (violated: γ(d − m) < eps), whose box the lower row raises to
    [(δ − γ(d − m))/dt, the same], min(δ/dt, ub) = ub < δ/dt — never an empty box (every joint)."""
    from qpsafe.laws.qp import TIGHTEN

    _, truth = rig
    mpl = qpsafe.load_config(CONFIGS / "seated.toml").arm_file.read_text()
    (tmp_path / "arm_points_only.toml").write_text(points_only_arm(mpl))
    (tmp_path / "setup.toml").write_text(SETUP.replace("max_joint_velocity = 229.0", "max_joint_velocity = 1e-6"))
    ctl = qpsafe.SafetyController(qpsafe.load_config(tmp_path / "setup.toml"))
    ctl.native = None
    rng = np.random.default_rng(1725)
    n, dt = ctl.arm.nq, 0.01
    assert ctl.qp.vmax.max() < TIGHTEN / dt
    p = ctl.cfg.qp
    for i in range(n):
        for up in (True, False):
            edge = _in_margin(ctl, i, True) if up else ctl.arm.q_min[i] + p.joint_margin + 1e-13
            q = _roomy(ctl, truth, rng, fix={i: edge})
            solver = Answers((np.zeros(n), True), (np.zeros(n), True))
            qp, zero_ok, out = _candidates(ctl, q, dt, rng, solver)
            assert not zero_ok[qp.R + i + (0 if up else n)], (i, up)
            H, g, C, u, lb, ub = solver.inputs[0]
            if up:
                assert ub[i] == qp.lb[i] == -qp.vbox[i], (i, ub[i], qp.lb[i])
            else:
                assert lb[i] == qp.ub[i] and qp.vbox[i] < lb[i] < TIGHTEN / dt, (i, lb[i], qp.ub[i])
            assert (lb <= ub).all()


def test_a_refusal_of_an_unknown_kind_is_an_error():
    """qpmode.refusal words the three stops the monitor cannot certify; any other kind (a compiled
    tick out of step with this module) is a ValueError, not one of their whys."""
    from qpsafe.qpmode import refusal

    assert refusal("dt_max", 0.3).startswith("dt = 0.3 s is above the monitor's proven range")
    assert refusal("dt_min", 1e-4).endswith(": recovery refused") and "dt = 0.0001 s" in refusal("dt_min", 1e-4)
    assert "row distance below" in refusal("deep", 0.02)
    assert refusal("dt_max", np.float64(0.3)) == refusal("dt_max", 0.3)     # a numpy dt as a float
    with pytest.raises(ValueError, match="unknown kind"):
        refusal("dt_above", 0.3)


def _expected_line(out) -> list[tuple[int, str]]:
    """The one log line an outcome is documented to give (docs/native.md: the same for both ticks)."""
    import logging

    if out.path == "fallback":
        return [(logging.INFO, f"qpsafe: QP fallback (s = {out.scale:.3g}): {out.why}")]
    if out.path == "recovery":
        return [(logging.INFO, f"qpsafe: recovery (s = {out.scale:.3g}): {out.why}")]
    if out.path == "stop":
        return [(logging.WARNING, f"qpsafe: {out.why}: zero command")]
    return [(logging.INFO, f"qpsafe: {out.why}")] if out.why else []


@pytest.mark.parametrize("setup, seed", [("seated", 4), ("lying", 3)])
def test_each_python_tick_logs_its_outcomes_line(caplog, tmp_path, setup, seed):
    """The Python tick logs, per tick, exactly its outcome's line — its path, why and scale as the
    outcome records them — on every branch: the fallback, recovery (the proven rows inside a region,
    the proven-row retreat on a margin and in a region, the weak rows' candidates), the stop and the
    refusals (random states: every branch among them)."""
    import logging

    from qpsafe import native
    from qpsafe.config import load_config

    from .conftest import law_config_file

    cfg = load_config(str(law_config_file(tmp_path, setup)))
    ctl = qpsafe.SafetyController(cfg, mode="qp")
    qp = ctl.qp
    seen = set()
    for s in native.random_inputs(cfg, ctl.arm, 120, seed):
        pos, jac = ctl.arm.kinematics(s.q, qp.frames)
        caplog.clear()
        with caplog.at_level(logging.INFO, logger="qpsafe"):
            out = qp.tick(s.q, s.v, s.dt, pos, jac)
        got = [(r.levelno, r.getMessage()) for r in caplog.records if r.name == "qpsafe"]
        assert got == _expected_line(out), (out.path, out.why, got)
        seen.add("retreat" if out.why and "proven-row retreat" in out.why else out.path)
    assert {"recovery", "stop", "retreat"} <= seen, seen
