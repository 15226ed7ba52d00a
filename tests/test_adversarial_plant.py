"""QP mode against an adversarial plant (issue 15): the user pushes the hand toward a face and, on
every tick, the plant adds a tracking error that moves the guarded element nearest the face a
further E toward it (along the face's normal, exactly), E = 99 % of the budget docs/safety-case.md
states, E = 0.99·γ·margin (proofs/Budget.v ``ball_closed_loop``: the proven row every tick keeps
each ball's and capsule's clearance ≥ min(c₀, margin − E/γ) > 0) — and, at high rates, the
budget's second part, E ≤ dt·v_r (v_r the fastest retreat of the element's row within the joint
speed limits, :func:`retreat_speed`): beyond it the proven row asks a retreat no command within
the velocity limits makes. Public API only: ``SafetyController.step``, ``ctl.arm``, ``ctl.cfg``,
``ctl.last``.

The clearance measured is every guarded element's true clearance to the fixture: a ball's centre
distance minus its radius, a capsule's segment distance minus its radius (the workspace: the
least face distance; a keep-out: the Euclidean signed distance to the box, the segment's least by
golden-section search, which is exact up to 2⁻⁴⁰ of the segment for this convex function).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pytest

import qpsafe
from qpsafe.monitor import CONSTANTS, TickRows, first_failing_row, row_holds

from .conftest import CONFIGS
from .conftest import law_config

FRACTION = 0.99


@pytest.fixture(autouse=True)
def _quiet():
    logging.disable(logging.WARNING)
    yield
    logging.disable(logging.NOTSET)


@dataclass(frozen=True)
class Element:
    a: str              # frame of a ball's centre or a capsule's first end
    b: str | None       # a capsule's second end
    radius: float
    hand: bool          # kept in the workspace too (the hand's elements)


def elements(ctl, keep_in: bool) -> list[Element]:
    arm, cfg = ctl.arm, ctl.cfg
    name = {fid: arm.model.frames[fid].name for fid in range(len(arm.model.frames))}
    out = [Element(cp.frame, None, cp.radius, cp.workspace) for cp in cfg.control_points
           if cp.workspace or not keep_in]
    out += [Element(name[c.frame_a], name[c.frame_b], c.radius, c.workspace) for c in arm.capsules
            if c.workspace or not keep_in]
    return out


def signed_box_distance(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    out = np.maximum(np.maximum(lo - p, p - hi), 0.0)
    if out.any():
        return float(np.linalg.norm(out))
    return -float(np.min(np.concatenate((p - lo, hi - p))))


def segment_min(a: np.ndarray, b: np.ndarray, f) -> float:
    """min over the segment of a convex f (golden-section search)."""
    lo, hi = 0.0, 1.0
    r = (np.sqrt(5.0) - 1.0) / 2.0
    for _ in range(60):
        m1, m2 = hi - r * (hi - lo), lo + r * (hi - lo)
        if f(a + m1 * (b - a)) <= f(a + m2 * (b - a)):
            hi = m2
        else:
            lo = m1
    return min(f(a), f(b), f(a + 0.5 * (lo + hi) * (b - a)))


@dataclass
class Scenario:
    setup: str
    fixture: str                  # "workspace" or a keep-out's name
    normal: tuple[float, float, float]   # the face's unit normal into the allowed side
    push: tuple[float, float, float]     # the user's v_des (m/s), toward the face
    approach: tuple[float, float, float] | None = None   # where the hand is brought first (m)


SCENARIOS = {
    "workspace+x": Scenario("seated.toml", "workspace", (-1.0, 0.0, 0.0), (0.3, 0.0, 0.0), (0.50, 0.03, -0.15)),
    "torso-front": Scenario("seated.toml", "torso", (1.0, 0.0, 0.0), (-0.3, 0.0, 0.0), (0.22, -0.18, -0.30)),
}


@dataclass
class Outcome:
    least: float          # the least clearance seen over every element and tick (m)
    element: Element
    paths: dict[str, int]
    ticks: int            # ticks run
    realised: bool        # False: the plant could not move the element E further (stopped there)
    e_lin: float          # the largest error toward the face of the commanded step alone (m)
    retreats: int = 0     # ticks whose command is recovery's proven-row retreat (issue 15 §1)


def loop_branch(ctl, qdot: np.ndarray) -> str:
    """proofs/Loop.v's hypothesis ``tick`` checked on the tick just taken, on the code's own rows
    (the monitor's TickRows: G, clamped d, m, dt, γ), and the branch it took for them:

    - "BQP" (path qp, a safe state) / "BFallback" (path fallback; a safe state required) /
      "BProven" (path qp inside a margin, or recovery by the proven rows: the barrier QP's answer
      or the proven-row retreat): row_holds accepts the command on every row with its true d;
    - "BWeak" (any other recovery): every healthy row with its true d, every violated row with
      d := m (recovery's weaker row);
    - "BStop": the zero command.
    An AssertionError names the row that breaks the branch's hypothesis."""
    rec, qp = ctl.last, ctl.qp
    x = [float(v) for v in qdot]
    if rec.path == "stop":
        assert not np.any(qdot), rec.why
        return "BStop"
    rows = qp._trows()
    zero = [0.0] * len(x)
    safe = first_failing_row(rows, zero) is None           # zero_accepted on every row
    if rec.path == "fallback" or (rec.path == "qp" and safe):
        assert safe, rec.why
        assert first_failing_row(rows, x) is None, (rec.path, rec.why)
        return "BFallback" if rec.path == "fallback" else "BQP"
    if rec.path == "qp" or "proven" in (rec.why or ""):
        fail = first_failing_row(rows, x)
        assert fail is None, (fail, rec.path, rec.why)
        return "BProven"
    assert rec.path == "recovery", rec.path
    dt, gamma, eps, mj = rows.dt, rows.gamma, CONSTANTS.eps, rows.m_joint

    def weak(d, m, g):           # a violated row (q̇ = 0 rejected) is checked with d := m
        return m if not row_holds(g, zero, dt, d, m, gamma, eps) else d
    rows_w = TickRows(rows.G, [weak(d, m, g) for g, d, m in zip(rows.G, rows.d, rows.m)], rows.m,
                      [weak(d, mj, [1.0]) for d in rows.d_up], [weak(d, mj, [-1.0]) for d in rows.d_down],
                      mj, rows.vmax, dt, gamma)
    fail = first_failing_row(rows_w, x)
    assert fail is None, (fail, rec.why)
    return "BWeak"


def run(scn: Scenario, rate: float, seconds: float, E: float, branches: dict | None = None) -> Outcome:
    """Closed loop with the adversarial plant; ``branches`` (if given) counts each tick's
    proofs/Loop.v branch, its hypothesis checked (:func:`loop_branch`) — on the Python tick, whose
    internals it reads (``ctl.native = None``; the compiled tick, when built, is the default
    otherwise, recovery included: docs/native.md)."""
    ctl = qpsafe.SafetyController(law_config(scn.setup), mode="qp")
    if branches is not None:
        ctl.native = None
    arm, cfg = ctl.arm, ctl.cfg
    keep_in = scn.fixture == "workspace"
    box = cfg.workspace if keep_in else next(k for k in cfg.keepouts if k.name == scn.fixture)
    lo, hi = np.asarray(box.lo, float), np.asarray(box.hi, float)
    if keep_in:
        def dist(p):
            return float(np.min(np.concatenate((p - lo, hi - p))))
    else:
        def dist(p):
            return signed_box_distance(p, lo, hi)
    els = elements(ctl, keep_in)
    n = np.asarray(scn.normal)

    def clearances(q):
        out = []
        for e in els:
            pa = arm.position(q, e.a)
            c = dist(pa) if e.b is None else segment_min(pa, arm.position(q, e.b), dist)
            out.append(c - e.radius)
        return np.array(out)

    q = approach(ctl, scn)                  # bring the hand in front of the face (no adversary)
    dt = 1.0 / rate
    push = np.asarray(scn.push)
    jm = np.deg2rad(cfg.qp.joint_margin)
    least, who, paths, ticks, realised, lin_worst, retreats = np.inf, None, {}, 0, True, np.inf, 0
    for ticks in range(1, int(round(seconds * rate)) + 1):
        c = clearances(q)
        k = int(np.argmin(c))
        if c[k] < least:
            least, who = float(c[k]), els[k]
        qd = ctl.step(q, push, dt)
        paths[ctl.last.path] = paths.get(ctl.last.path, 0) + 1
        retreats += "proven-row retreat" in (ctl.last.why or "")
        if branches is not None:
            b = loop_branch(ctl, qd)
            branches[b] = branches.get(b, 0) + 1
        q_pred = q + qd * dt
        # The plant's error on the hand's element nearest the fixture. Per end f of it (a ball: its
        # centre; a capsule: both ends, each with its own row) the per-tick error of the theorem is
        # e_f = d_f(next q) − (d_f(q) − a_f), d_f = n·p_f the distance along the face's normal,
        # a_f = −n·J_f q̇ dt the row's linear step: the plant pushes along the nearer end's
        # gradient (joints off their limits, clipped at them) until min_f e_f = −E exactly
        # (bisection), i.e. the total error — linearisation included — is 99 % of the budget.
        hand = [i for i, e in enumerate(els) if e.hand]
        e = els[hand[int(np.argmin(c[hand]))]]
        frames = [e.a] if e.b is None else [e.a, e.b]
        lin = {f: float(n @ (arm.position(q, f) + arm.jacobian(q, f) @ qd * dt)) for f in frames}

        def worst(y):
            return min(float(n @ arm.position(y, f)) - lin[f] for f in frames)

        free = (q_pred > arm.q_min + 3 * jm) & (q_pred < arm.q_max - 3 * jm)
        near = min(frames, key=lambda f: lin[f])
        u = -(n @ arm.jacobian(q_pred, near)) * free
        u /= np.linalg.norm(u)

        def pushed(alpha):
            return np.clip(q_pred + alpha * u, arm.q_min, arm.q_max)

        y = q_pred
        if worst(q_pred) > -E:                   # else the linearisation alone already took E
            lo_a, hi_a = 0.0, 0.05
            while worst(pushed(hi_a)) > -E and hi_a < 1.0:
                hi_a *= 2.0
            for _ in range(60):
                mid = 0.5 * (lo_a + hi_a)
                lo_a, hi_a = (mid, hi_a) if worst(pushed(mid)) > -E else (lo_a, mid)
            y = pushed(hi_a)
        lin_worst = min(lin_worst, worst(q_pred))
        miss = abs(worst(y) + E) if worst(q_pred) > -E else 0.0
        q = y
        if not miss < 1e-9:             # the plant cannot (full stretch, joints at their limits)
            realised = False
            break
    c = clearances(q)
    if c.min() < least:
        least, who = float(c.min()), els[int(np.argmin(c))]
    return Outcome(least, who, paths, ticks, realised, -lin_worst, retreats)


def approach(ctl, scn: Scenario) -> np.ndarray:
    """The pose in front of the face where every run starts pushing (the same drive as ``run``)."""
    q = ctl.cfg.start_q.copy()
    if scn.approach is not None:
        for _ in range(150):
            v = 2.0 * (np.asarray(scn.approach) - ctl.arm.endpoint(q))
            v *= min(1.0, 0.3 / np.linalg.norm(v))
            q = q + ctl.step(q, v, 0.02) * 0.02
    return q


def retreat_speed(ctl, scn: Scenario, q: np.ndarray) -> float:
    """v_r: the fastest the hand capsule's binding end (``hand.a``, nearer the face in both
    scenarios) can move away from the face within the joint speed limits, max n·J q̇ over
    |q̇_i| ≤ vmax_i = Σ_i |n·J_i| vmax_i (m/s). A per-tick error above dt·v_r out-pushes every
    command the monitor could accept."""
    g = np.asarray(scn.normal) @ ctl.arm.jacobian(q, "hand.a")
    return float(np.abs(g) @ ctl.qp.vmax)


def rate_budget(scn: Scenario, rate: float) -> tuple[float, float, float, float]:
    """(γ, margin, v_r, E): E = 99 % of the stated budget min(γ·margin, dt·v_r), v_r at the
    approach pose (docs/safety-case.md, "The budget")."""
    ctl = qpsafe.SafetyController(law_config(scn.setup), mode="qp")
    gamma, margin = ctl.cfg.qp.gamma, ctl.cfg.qp.margin
    vr = retreat_speed(ctl, scn, approach(ctl, scn))
    return gamma, margin, vr, FRACTION * min(gamma * margin, vr / rate)


def budget(setup: str) -> tuple[float, float, float]:
    qp = law_config(setup).qp
    return qp.gamma, qp.margin, FRACTION * qp.gamma * qp.margin


def _report(name: str, rate: float, E: float, out: Outcome) -> str:
    return (f"{name} {rate:g} Hz, E = {E * 1e3:.3f} mm/tick: least clearance {out.least * 1e3:.3f} mm "
            f"({out.element.a}), {out.ticks} ticks, paths {out.paths}, error realised every tick: {out.realised}, "
            f"largest linearisation error toward the face {out.e_lin * 1e6:.1f} um")


@pytest.mark.parametrize("engine", ["python", "default"])
@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_adversarial_plant_at_50_hz_never_crosses(name, engine):
    """50 Hz, 1.5 s pushing, a per-tick error of 0.99·γ·margin = 1.98 mm toward the face (the
    commanded step's own linearisation error included; dt·v_r ≥ 12 mm does not bind): every
    element's clearance stays ≥ 0 — the floor of proofs/Budget.v, margin − E/γ = 0.2 mm — and every
    tick keeps the proven row (path "qp"). On the workspace's +x face the barrier QP's own answer
    at the floor fails the path check (its D at the user's speed); recovery's proven-row retreat
    (the slowest command under the same rows, blended toward the answer) keeps the row there.
    Measured: torso's front 0.26 mm, workspace +x 0.21 mm (it crossed by 0.71 mm under recovery's
    weaker rows before issue 15)."""
    scn = SCENARIOS[name]
    gamma, margin, E = budget(scn.setup)
    branches: dict[str, int] | None = {} if engine == "python" else None   # default: as shipped
    out = run(scn, 50.0, 1.5, E, branches)
    print(_report(name, 50.0, E, out), f"proven-row retreats {out.retreats}, Loop.v branches {branches}")
    assert out.realised
    assert out.least >= 0.0, _report(name, 50.0, E, out)
    assert out.least <= margin - 0.9 * E / gamma   # driven down near the floor margin − E/γ
    assert set(out.paths) == {"qp"}, out.paths     # the proven row on every tick, no weaker row
    if branches is not None:
        assert set(branches) <= {"BQP", "BProven"}, branches   # Loop.v decision_tree_never_crosses applies
    if name == "workspace+x":
        assert out.retreats > 0                    # the retreat is what holds this face


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_adversarial_plant_at_1_khz_at_the_rate_budget_never_crosses(name):
    """1 kHz, 0.3 s pushing, E = 0.99·min(γ·margin, dt·v_r) per tick: dt·v_r binds (v_r = 0.62 m/s
    on the workspace face, 1.26 m/s on the torso's front at the approach pose), E = 0.61 and
    1.25 mm per 1 ms tick — a tracking error of 0.6–1.2 m/s. No crossing; the clearance is driven
    to the proven floor margin − E/γ (13.9 mm, 7.5 mm), every tick on the proven row."""
    scn = SCENARIOS[name]
    gamma, margin, vr, E = rate_budget(scn, 1000.0)
    assert E < FRACTION * gamma * margin            # the rate part binds at 1 kHz
    branches: dict[str, int] = {}
    out = run(scn, 1000.0, 0.3, E, branches)
    print(_report(name, 1000.0, E, out), f"v_r {vr:.3f} m/s, Loop.v branches {branches}")
    assert out.realised
    assert out.least >= 0.0, _report(name, 1000.0, E, out)
    assert out.least <= margin - 0.9 * E / gamma
    assert set(out.paths) == {"qp"}, out.paths
    assert set(branches) <= {"BQP", "BProven"}, branches


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_full_per_tick_budget_at_1_khz_is_beyond_the_arms_retreat(name):
    """Why γ·margin per tick alone is not the budget at 1 kHz: 1.98 mm per 1 ms is 1.98 m/s toward
    the face, faster than the hand's binding end can move away with every joint at its speed limit
    (v_r, at the approach pose): no command, accepted or not, keeps the element out against it."""
    scn = SCENARIOS[name]
    gamma, margin, vr, _ = rate_budget(scn, 1000.0)
    assert FRACTION * gamma * margin > vr / 1000.0


@pytest.mark.xfail(strict=True, raises=AssertionError,
                   reason="the residual of issue 15 item 1, physical: E = 0.99·γ·margin per tick is 1.98 m/s at 1 kHz, "
                          "beyond the hand's fastest retreat within the joint speed limits "
                          "(test_full_per_tick_budget_at_1_khz_is_beyond_the_arms_retreat): the proven row is "
                          "infeasible, only recovery's weaker rows remain and the element crosses")
@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_adversarial_plant_at_1_khz_beyond_the_rate_budget_crosses(name):
    """1 kHz, E = 1.98 mm every tick, outside the stated budget (dt·v_r): a known failure (strict:
    it fails until the code or the arm changes). Measured: the torso's front crossed by ≈ 149 mm,
    the workspace face by ≈ 256 mm (the plant pushing on until it could no further)."""
    scn = SCENARIOS[name]
    gamma, margin, E = budget(scn.setup)
    out = run(scn, 1000.0, 0.3, E)
    print(_report(name, 1000.0, E, out))
    assert out.realised and out.least >= 0.0, _report(name, 1000.0, E, out)


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_adversarial_plant_at_1_khz_same_error_speed(name):
    """1 kHz with the tracking error's speed of the 50 Hz case (0.99·γ·margin per 20 ms, i.e.
    99 µm per 1 ms tick): no crossing, every tick on the proven row."""
    scn = SCENARIOS[name]
    gamma, margin, E = budget(scn.setup)
    E *= 50.0 / 1000.0
    out = run(scn, 1000.0, 0.35, E)
    print(_report(name, 1000.0, E, out))
    assert out.realised
    assert out.least >= 0.0, _report(name, 1000.0, E, out)
    assert out.least <= margin - 0.9 * E / gamma
    assert set(out.paths) == {"qp"}, out.paths
