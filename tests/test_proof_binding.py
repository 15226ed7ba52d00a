"""Binding the proofs to the code: the same constants, the proven evaluation order, the
theorem's claim held against exact rationals, and the ranges enforced.

proofs/Monitor.v, monitor_row_sound_constants: over the ranges of proofs/constants.toml,
row_holds(g, qdot, dt, d, m, gamma) accepting implies the exact (Σ g_i q̇_i)·dt ≤ γ·(d − m).
"""

import ast
import inspect
import math
import random
import re
import textwrap
import tomllib
from fractions import Fraction as Q

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qpsafe import monitor
from qpsafe.monitor import CONSTANTS as C
from qpsafe.monitor import in_range, row_holds
from qpsafe.prove import PROOFS

TOML = tomllib.loads((PROOFS / "constants.toml").read_text())["monitor"]


def coq_definitions() -> dict[str, str]:
    """NAME -> VALUE of every one-line ``Definition NAME : TYPE := VALUE.`` in proofs/Constants.v."""
    text = (PROOFS / "Constants.v").read_text()
    return dict(re.findall(r"^Definition (\w+) : \w+ := (-?\d+)\.$", text, re.M))


def exact_row(g, qdot, dt, d, m, gamma) -> bool:
    """(Σ g_i q̇_i)·dt ≤ γ·(d − m) in exact rational arithmetic on the floats' exact values."""
    s = sum((Q(a) * Q(b) for a, b in zip(g, qdot)), Q(0))
    return s * Q(dt) <= Q(gamma) * (Q(d) - Q(m))


# -- the constants -------------------------------------------------------------------------------

def test_coq_states_the_numbers_of_constants_toml():
    coq = coq_definitions()
    assert set(coq) >= {"eps_log2", "max_terms", "g_abs_max", "qdot_abs_max", "dt_min_log2", "dt_max_log2",
                        "d_abs_max", "m_min", "m_max", "gamma_min", "gamma_max", "eps_proven_log2"}
    assert TOML["eps"] == 2.0 ** int(coq["eps_log2"])
    assert TOML["dt_min"] == 2.0 ** int(coq["dt_min_log2"])
    assert TOML["dt_max"] == 2.0 ** int(coq["dt_max_log2"])
    for key in ("max_terms", "g_abs_max", "qdot_abs_max", "d_abs_max", "m_min", "m_max", "gamma_min", "gamma_max"):
        assert TOML[key] == int(coq[key]), key
    # the allowance the code uses lies in the interval the general theorem proves: [2^-45, 1]
    assert 2.0 ** int(coq["eps_proven_log2"]) <= TOML["eps"] <= 1.0


def test_the_code_reads_the_same_file():
    assert C == monitor.load_constants(PROOFS / "constants.toml")
    assert inspect.signature(row_holds).parameters["eps"].default == TOML["eps"] == C.eps


def test_the_coq_range_uses_every_constant():
    text = (PROOFS / "Monitor.v").read_text()
    body = re.search(r"Definition in_range .*?\.\n", text, re.S).group(0)
    for name in ("max_terms", "g_abs_max", "qdot_abs_max", "dt_min", "dt_max", "d_abs_max", "m_min", "m_max",
                 "gamma_min", "gamma_max"):
        assert re.search(rf"\b{name}\b", body), name
    main = re.search(r"Theorem monitor_row_sound_constants .*?Proof\.", text, re.S).group(0)
    assert "in_range" in main and re.search(r"\beps\b", main)


# -- the proven evaluation order -----------------------------------------------------------------

PROVEN_BODY = """
s = 0.0
for i in range(len(g)):
    s = s + g[i] * qdot[i]
lhs = s * dt
rhs = gamma * (d - m)
return lhs <= rhs - eps
"""


def test_row_holds_evaluates_in_the_proven_order():
    fn = ast.parse(textwrap.dedent(inspect.getsource(row_holds))).body[0]
    body = [n for n in fn.body if not (isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant))]
    want = ast.parse(PROVEN_BODY).body
    assert [ast.dump(n) for n in body] == [ast.dump(n) for n in want]


# -- accept implies the exact row -----------------------------------------------------------------

def in_range_inputs():
    n = st.integers(0, C.max_terms)
    g = st.floats(-C.g_abs_max, C.g_abs_max)
    q = st.floats(-C.qdot_abs_max, C.qdot_abs_max)
    return n.flatmap(lambda k: st.tuples(
        st.lists(g, min_size=k, max_size=k), st.lists(q, min_size=k, max_size=k),
        st.floats(C.dt_min, C.dt_max), st.floats(-C.d_abs_max, C.d_abs_max),
        st.floats(C.m_min, C.m_max), st.floats(C.gamma_min, C.gamma_max)))


@given(in_range_inputs())
@settings(max_examples=3000, deadline=None)
def test_accept_implies_exact_row(args):
    assert in_range(*args)
    if row_holds(*args):
        assert exact_row(*args)


def near_boundary(rnd: random.Random, tight: bool):
    """Inputs in range whose exact row is within a few ulps (tight) or a few eps of equality.

    Half the cases use γ = 1, m = 0 (rhs = d exactly), half a random γ and m with d = m + S·dt/γ.
    """
    n = rnd.randint(1, C.max_terms)
    g = [rnd.uniform(-C.g_abs_max, C.g_abs_max) for _ in range(n)]
    q = [rnd.uniform(-C.qdot_abs_max, C.qdot_abs_max) for _ in range(n)]
    dt = rnd.choice([C.dt_min, C.dt_max, rnd.uniform(C.dt_min, C.dt_max)])
    exact = sum((Q(a) * Q(b) for a, b in zip(g, q)), Q(0)) * Q(dt)
    gamma, m = (1.0, 0.0) if rnd.random() < 0.5 else (rnd.uniform(0.05, C.gamma_max), rnd.uniform(C.m_min, C.m_max))
    d = float(Q(m) + exact / Q(gamma))
    for _ in range(rnd.randint(0, 3) if tight else 0):
        d = math.nextafter(d, -math.inf)
    if not tight:
        d += rnd.choice([-1, 1]) * rnd.uniform(0.5, 4) * C.eps
    return g, q, dt, max(-C.d_abs_max, min(C.d_abs_max, d)), m, gamma


def test_near_boundary_accept_implies_exact_row():
    rnd = random.Random(5)
    accepted = rejected = 0
    for k in range(20000):
        args = near_boundary(rnd, tight=k % 2 == 0)
        assert in_range(*args)
        if row_holds(*args):
            accepted += 1
            assert exact_row(*args), args
        else:
            rejected += 1
    assert accepted > 1000 and rejected > 1000


def test_without_eps_the_oracle_finds_accepted_violations():
    """The same oracle catches the monitor with eps = 0: the allowance is needed, the test can fail."""
    rnd = random.Random(7)
    bad = 0
    for _ in range(20000):
        args = near_boundary(rnd, tight=True)
        if row_holds(*args, eps=0.0) and not exact_row(*args):
            bad += 1
            assert not row_holds(*args)  # the proven eps refuses every one of them
    assert bad > 0


def test_a_clear_margin_is_accepted():
    """Not a vacuous monitor: an exact margin of 2 eps or more is always accepted."""
    rnd = random.Random(9)
    for _ in range(5000):
        g, q, dt, _, m, gamma = near_boundary(rnd, tight=True)
        exact = sum((Q(a) * Q(b) for a, b in zip(g, q)), Q(0)) * Q(dt)
        d = math.nextafter(float(Q(m) + (exact + 2 * Q(C.eps)) / Q(gamma)), math.inf)
        if abs(d) <= C.d_abs_max:
            assert row_holds(g, q, dt, d, m, gamma)


EDGE_G = [-C.g_abs_max, -1.0, -0.0, 0.0, 5e-324, 1.0, C.g_abs_max]
EDGE_Q = [-C.qdot_abs_max, -1e-300, 0.0, 0.5, C.qdot_abs_max]


def test_edge_inputs():
    rnd = random.Random(11)
    for _ in range(20000):
        n = rnd.choice([0, 1, C.max_terms, rnd.randint(0, C.max_terms)])
        g = [rnd.choice(EDGE_G) for _ in range(n)]
        q = [rnd.choice(EDGE_Q) for _ in range(n)]
        dt = rnd.choice([C.dt_min, C.dt_max])
        d = rnd.choice([-C.d_abs_max, -0.0, 0.0, 1e-12, C.eps, 2 * C.eps, C.d_abs_max])
        m = rnd.choice([C.m_min, C.m_max, 0.5])
        gamma = rnd.choice([C.gamma_min, C.gamma_max, 1e-3])
        args = (g, q, dt, d, m, gamma)
        assert in_range(*args)
        if row_holds(*args):
            assert exact_row(*args), args


# -- outside the proven ranges: refused ----------------------------------------------------------

GOOD = ([1.0] * 3, [1.0] * 3, 0.02, 0.5, 0.1, 0.5)


def _with(i, value):
    args = list(GOOD)
    args[i] = value
    return tuple(args)


def _just_outside(lo, hi):
    return [math.nextafter(lo, -math.inf), math.nextafter(hi, math.inf), math.nan, math.inf, -math.inf]


@pytest.mark.parametrize("args", [
    *[_with(2, x) for x in _just_outside(C.dt_min, C.dt_max)],
    *[_with(3, x) for x in _just_outside(-C.d_abs_max, C.d_abs_max)],
    *[_with(4, x) for x in _just_outside(C.m_min, C.m_max)],
    *[_with(5, x) for x in _just_outside(C.gamma_min, C.gamma_max)],
    *[_with(0, [1.0, 1.0, x]) for x in _just_outside(-C.g_abs_max, C.g_abs_max)],
    *[_with(1, [1.0, 1.0, x]) for x in _just_outside(-C.qdot_abs_max, C.qdot_abs_max)],
    _with(0, [1.0] * 2),                                        # lengths differ
    ([0.0] * (C.max_terms + 1), [0.0] * (C.max_terms + 1), 0.02, 0.5, 0.1, 0.5),   # too many terms
])
def test_outside_the_proven_ranges_is_refused(args):
    assert not in_range(*args)


def test_the_bounds_themselves_are_in_range():
    n = C.max_terms
    assert in_range(*GOOD)
    assert in_range([C.g_abs_max] * n, [-C.qdot_abs_max] * n, C.dt_max, -C.d_abs_max, C.m_max, C.gamma_max)
    assert in_range([-C.g_abs_max] * n, [C.qdot_abs_max] * n, C.dt_min, C.d_abs_max, C.m_min, C.gamma_min)


# -- proofs/Reach.v and proofs/Curvature.v: the chain model is the code's kinematics ---------------

def _coq_chain(arm, fid):
    """The Coq chain of frame ``fid`` (Reach.v ``ppos``): per joint from the root, the placement
    (P, t) of Pinocchio's ``jointPlacements``, and the frame's offset t_f in its parent joint."""
    m = arm.model
    f = m.frames[fid]
    joints = []
    j = f.parentJoint
    while j > 0:
        joints.append(j)
        j = m.parents[j]
    joints.reverse()
    links = [(np.array(m.jointPlacements[j].rotation), np.array(m.jointPlacements[j].translation)) for j in joints]
    return joints, links, np.array(f.placement.translation)


def _rotz(th, v):
    c, s = math.cos(th), math.sin(th)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


def _ppos(links, tf, qs):
    """Reach.v ``ppos`` at tau = 0: t_1 + P_1 Rz(q_1) (t_2 + ... (t_n + P_n Rz(q_n) t_f))."""
    p = tf
    for (P, t), qi in reversed(list(zip(links, qs))):
        p = t + P @ _rotz(qi, p)
    return p


def _reach(links, tf):
    """Reach.v ``reach``: |t_1| + (|t_2| + ... + (|t_n| + |t_f|))."""
    r = float(np.linalg.norm(tf))
    for _, t in reversed(links):
        r = float(np.linalg.norm(t)) + r
    return r


def _weights(links, tf):
    """Reach.v ``weights``: w_i = reach of the links after joint i."""
    return [_reach(links[i + 1:], tf) for i in range(len(links))]


def _guarded_frames(arm):
    return {name: fid for name, fid in arm.named.items()}


def test_the_coq_chain_is_the_arms_kinematics():
    """Every named frame of the MPL arm file: each joint revolves about its own z (the model of
    Reach.v), each placement rotation is orthogonal (the hypothesis ``all_orthogonal``), and the
    Coq ``ppos`` evaluated on Pinocchio's placements is Pinocchio's forward kinematics."""
    from qpsafe.arm import load_arm
    from qpsafe.data import arm_file

    arm = load_arm(arm_file("mpl_right"))
    rng = np.random.default_rng(3)
    for name, fid in _guarded_frames(arm).items():
        joints, links, tf = _coq_chain(arm, fid)
        assert joints, name
        for j in joints:
            assert arm.model.joints[j].shortname() == "JointModelRZ", (name, j)
        for P, _ in links:
            assert np.allclose(P.T @ P, np.eye(3), atol=1e-12)
        for _ in range(50):
            q = rng.uniform(arm.q_min, arm.q_max)
            qs = [q[arm.model.joints[j].idx_q] for j in joints]
            assert np.allclose(_ppos(links, tf, qs), arm.position(q, name), atol=1e-12), name


def test_reach_weights_are_the_lemma_weights():
    """qpmode.reach_weights (the code's D) is Reach.v's ``weights`` of each guarded frame's chain,
    bit for bit, and the max over frames for several; |∂p/∂q_i| <= w_i holds on the Jacobian."""
    from qpsafe.arm import load_arm
    from qpsafe.data import arm_file
    from qpsafe.qpmode import reach_weights

    arm = load_arm(arm_file("mpl_right"))
    rng = np.random.default_rng(4)
    union = np.zeros(arm.nq)
    frames = _guarded_frames(arm)
    for name, fid in frames.items():
        joints, links, tf = _coq_chain(arm, fid)
        w = np.zeros(arm.nq)
        for j, wi in zip(joints, _weights(links, tf)):
            w[arm.model.joints[j].idx_v] = wi
        assert reach_weights(arm, [fid]).tolist() == w.tolist(), name
        union = np.maximum(union, w)
        for _ in range(50):
            q = rng.uniform(arm.q_min, arm.q_max)
            cols = np.linalg.norm(arm.jacobian(q, name), axis=0)
            assert (cols <= w + 1e-12).all(), (name, cols, w)
    assert reach_weights(arm, list(frames.values())).tolist() == union.tolist()


@pytest.mark.parametrize("setup", ["seated.toml", "lying.toml"])
def test_the_path_checks_weights_cover_every_guarded_frame(setup):
    """The weights QP mode's path check uses (``QPMode.reach_w``, its D = dt·Σ w_i|q̇_i|) are
    Reach.v's weights over every frame a face barrier reads — the capsules' ends included, not the
    control points alone (whose weights are smaller than the hand capsule's far end's: 0.678 against
    0.766 m/rad on joint 1 of the MPL, a D too small by 13 %)."""
    import qpsafe
    from qpsafe.qpmode import reach_weights

    from .conftest import CONFIGS

    ctl = qpsafe.SafetyController(qpsafe.load_config(CONFIGS / setup), mode="qp")
    frames = [f for b in ctl.qp.barriers if not b.box for f in b.frame_ids]
    assert {ctl.arm.model.frames[f].name for f in frames} >= {"hand.a", "hand.b", "forearm.a", "forearm.b"}
    assert ctl.qp.reach_w.tolist() == reach_weights(ctl.arm, frames).tolist()
    for f in frames:
        assert (ctl.qp.reach_w >= reach_weights(ctl.arm, [f])).all(), ctl.arm.model.frames[f].name


@pytest.mark.parametrize("setup", ["seated.toml", "lying.toml"])
def test_the_budget_is_against_the_margin_alone(setup):
    """proofs/Budget.v ``ball_budget_invariant`` / Loop.v ``decision_tree_closed_loop``: the row of an
    element of radius r uses m = margin + r (hypotheses ``row`` / ``tick``), and the budget its
    conclusion needs is γ·margin (hypothesis ``budget``), not γ·(margin + r). Bound here: every
    face row's m is the QP's margin plus the radius of the element the row guards (the set-up's
    control point or the arm's capsule, by the row's label), and the margin the budget uses is that
    same number, ``[qp] margin``. A ``[sensing]`` section grows r, never the margin: each
    element's r is its radius plus its own bound β (qpsafe.sensing.sensed_elements), so the theorems'
    percept error Z is 0 for the sensing part — a grown element clear by the percepts is the element
    clear by the truth (the lemma) — and the budget stays whole for the tick's own errors; the
    theorems state exactly these shapes."""
    import qpsafe
    from qpsafe.sensing import sensed_elements

    from .conftest import CONFIGS

    ctl = qpsafe.SafetyController(qpsafe.load_config(CONFIGS / setup), mode="qp")
    cfg, qp = ctl.cfg, ctl.qp
    own = [qpsafe.laws.qp.ControlPoint(cp.frame, ctl.arm.frame_id(cp.frame), cp.radius, cp.workspace)
           for cp in cfg.control_points]
    beta = sensed_elements(cfg, ctl.arm, own).beta
    assert cfg.sensing is not None and min(beta.values()) > 0      # the shipped set-ups state their sensors
    radius = {cp.frame: cp.radius + beta[cp.frame] for cp in cfg.control_points}
    radius |= {c.name: c.radius + beta[c.name] for c in ctl.arm.capsules}
    radius |= {f"{c.name}.{e}": c.radius + beta[c.name] for c in ctl.arm.capsules for e in "ab"}
    margin = qp.p.margin
    assert margin == cfg.qp.margin
    rows = 0
    for b in qp.barriers:
        if b.box:
            continue
        for label, m in zip(b.labels, b.margins):
            element = label.split("@")[0]
            assert m == margin + radius[element], (label, m, margin, radius[element])
            rows += 1
    assert rows == qp.R and any(r > 0 for r in radius.values())
    budget = (PROOFS / "Budget.v").read_text()
    loop = (PROOFS / "Loop.v").read_text()
    for text in (budget, loop):
        assert "Hypothesis budget : E_lin + E_grad + E_track + gamma * Z <= gamma * margin." in text
    assert "Hypothesis row : forall k, a k <= gamma * (dhat k - (margin + r))." in budget
    assert "Local Notation m := (margin + r)." in loop


def test_the_path_bound_holds_along_sampled_ticks():
    """Reach.v ``chain_lipschitz``: |p(s) − p(t)| ≤ (Σ w_i |Δ_i|)·|s − t| along q + τΔ, for steps
    up to the joint speed limit at 8 Hz (the largest proven dt)."""
    from qpsafe.qpmode import reach_weights

    arm = qpsafe_arm()
    rng = np.random.default_rng(5)
    fid = arm.named["endpoint"]
    w = reach_weights(arm, [fid])
    for _ in range(200):
        q = rng.uniform(arm.q_min, arm.q_max)
        delta = rng.uniform(-1, 1, arm.nq) * C.qdot_abs_max * C.dt_max
        D = float(w @ np.abs(delta))
        s, t = sorted(rng.uniform(0, 1, 2))
        gap = np.linalg.norm(arm.endpoint(q + s * delta) - arm.endpoint(q + t * delta))
        assert gap <= D * (t - s) * (1 + 1e-9) + 1e-15


def qpsafe_arm():
    from qpsafe.arm import mpl_arm

    return mpl_arm()


def _curv(w, delta):
    """Curvature.v ``curv``: Σ_{i,k} |Δ_i| |Δ_k| w_max(i,k) (chain order)."""
    a = np.abs(delta)
    n = len(w)
    return float(sum(a[i] * a[k] * w[max(i, k)] for i in range(n) for k in range(n)))


def test_proven_K_of_the_mpl_bounds_the_sampled_K():
    """Curvature.v: K = Σ_i w_i (``K_of``) for the MPL endpoint from the arm file, ≥ the sampled
    max |p''[u, u]| of proofs/estimate_K.py (0.79 m/rad²); curv(Δ) bounds the sampled second
    difference and is ≤ K |Δ|² (``curvature_bound``); docs/safety-case.md states the figure."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("estimate_K", PROOFS / "estimate_K.py")
    est = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(est)
    arm = qpsafe_arm()
    _, links, tf = _coq_chain(arm, arm.named["endpoint"])
    w = _weights(links, tf)
    K = float(sum(w))
    assert K == pytest.approx(2.9705, abs=1e-4)
    sampled = est.sampled_K(arm, 4000)
    assert 0.7 < sampled <= K
    rng = np.random.default_rng(6)
    step = 1e-4
    for _ in range(200):
        q = rng.uniform(arm.q_min, arm.q_max)
        u = rng.normal(size=arm.nq)
        u /= np.linalg.norm(u)
        acc = (arm.endpoint(q + step * u) - 2 * arm.endpoint(q) + arm.endpoint(q - step * u)) / step ** 2
        c = _curv(w, u)
        assert np.linalg.norm(acc) <= c * (1 + 1e-4)
        assert c <= K * float(u @ u) * (1 + 1e-12)
    text = (PROOFS.parent / "docs" / "safety-case.md").read_text()
    assert f"K = {K:.2f} m/rad²" in text
