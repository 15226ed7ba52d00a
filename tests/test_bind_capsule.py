"""Binding tests for proofs/Capsule.v: each Coq definition the capsule theorems use is the code's
(qpsafe/barriers/capsule.py, segment_box.py, qpmode.py), checked on the code's own numbers, with an
exact Fraction oracle where the statement is an exact identity or inequality.

- ``capsule_g`` (g_i = −n·((1 − t) Ja_i + t Jb_i)) is every capsule row's g: witness rows at the
  code's t*, end rows at t = 0 / 1 with the end's own normal; a witness at an end is the FREE row
  (g = 0, d = d_abs_max) — ``free_row_any_command``: accepted for every command iff for q̇ = 0.
- ``clampc``/``proj``, ``wnormal``/``wplane`` and ``seg_min``: segment_box's Π, its normal at an
  outside witness, the plane it spans (``witness_plane``: unit, below the box, realising D), D the
  attained minimum over the segment; ``witness_opt``: the code's t* is a first-order minimiser
  along its own normal (slack ρ ≤ 1e-12 m).
- ``capsule_plane_bound`` and ``capsule_tick``: on a closed-loop drive of the code's QP mode, the
  next tick's true distance is at least this tick's plane bound, and at least σ − a − E_e − S with
  the hypotheses' own quantities measured on that tick.
- The hypotheses of ``Section CapsuleLoop`` are exactly those docs/safety-case.md names.
"""

from __future__ import annotations

import inspect
import re
from fractions import Fraction as Q

import numpy as np
import pytest

import qpsafe
from qpsafe.barriers import evaluate
from qpsafe.barriers.base import RowBlock
from qpsafe.barriers.capsule import END_T, FREE, CapsuleKeepOut
from qpsafe.barriers.segment_box import ROUNDING, TOUCH, segment_box
from qpsafe.monitor import CONSTANTS as C
from qpsafe.monitor import row_holds, zero_accepted
from qpsafe.prove import PROOFS

from .conftest import CONFIGS, unhurried


def _capsule_barrier(setup: str):
    ctl = qpsafe.SafetyController(qpsafe.load_config(CONFIGS / setup), mode="qp")
    cap = next(b for b in ctl.qp.barriers if isinstance(b, CapsuleKeepOut))
    return ctl, cap


def _rows(cap, kin):
    n3 = len(cap.labels)
    out = RowBlock(G=np.zeros((n3, kin.J.shape[-1])), d=np.zeros(n3))
    cap.rows(kin, out)
    return out


def _ends(cap, kin):
    ia, ib = kin.rows_of(cap._fa), kin.rows_of(cap._fb)
    return (kin.P[ia][cap._ci], kin.P[ib][cap._ci], kin.J[ia][cap._ci], kin.J[ib][cap._ci])


def _capsule_g_exact(n, t, Ja, Jb):
    """Capsule.v ``capsule_g`` in exact rationals from the code's floats: −n·((1 − t) Ja_i + t Jb_i)."""
    t = Q(float(t))
    return [-sum(Q(float(n[c])) * ((1 - t) * Q(float(Ja[c, i])) + t * Q(float(Jb[c, i]))) for c in range(3))
            for i in range(Ja.shape[1])]


@pytest.mark.parametrize("setup", ["seated.toml", "lying.toml"])
def test_every_capsule_row_is_capsule_g_at_its_witness_or_end(setup):
    """Row order witness | end a | end b, pair by pair; each row's g is Capsule.v's ``capsule_g``
    (t = the code's t*, 0, 1; n the witness's or that end's normal) to within the float rounding
    of the code's (1 − t)·Ja + t·Jb and dot (which E_grad covers); d is the matching distance; a
    witness within END_T of an end is the FREE row."""
    ctl, cap = _capsule_barrier(setup)
    arm = ctl.arm
    rng = np.random.default_rng(11)
    P = len(cap.pairs)
    seen_end = seen_mid = 0
    for _ in range(12):
        q = rng.uniform(arm.q_min, arm.q_max)
        kin = evaluate(arm, cap.frame_ids, q)
        a, b, Ja, Jb = _ends(cap, kin)
        rows = _rows(cap, kin)
        wit = segment_box(a, b, cap.lo, cap.hi)
        ea = segment_box(a, a, cap.lo, cap.hi)
        eb = segment_box(b, b, cap.lo, cap.hi)
        for p in range(P):
            for k, (res, t) in enumerate(((wit, wit.t[p]), (ea, 0.0), (eb, 1.0))):
                row = k * P + p
                if k == 0 and (t <= END_T or t >= 1 - END_T):
                    assert rows.G[row].tolist() == [0.0] * arm.nq and rows.d[row] == FREE
                    seen_end += 1
                    continue
                seen_mid += k == 0
                exact = _capsule_g_exact(res.normal[p], t, Ja[p], Jb[p])
                scale = float(np.abs(Ja[p]).sum() + np.abs(Jb[p]).sum())
                assert rows.d[row] == res.distance[p]
                for gi, ei in zip(rows.G[row], exact):
                    assert abs(Q(float(gi)) - ei) <= Q(4e-16) * Q(scale) + Q(1e-300), (row, gi, float(ei))
    assert seen_end > 0 and seen_mid > 0


def test_the_free_row_accepts_every_command():
    """``free_row_any_command``: g = 0 is accepted for every q̇ iff for q̇ = 0; the code's FREE =
    d_abs_max makes q̇ = 0 accepted for every capsule row's m at any γ in range, so the FREE row
    holds for every command (and is in the proven range)."""
    assert FREE == C.d_abs_max
    rng = np.random.default_rng(12)
    for setup in ("seated.toml", "lying.toml"):
        ctl, cap = _capsule_barrier(setup)
        for m in set(cap.margins.tolist()):
            for gamma in (C.gamma_max, ctl.qp.p.gamma, 1e-3):
                assert bool(zero_accepted(np.array([FREE]), m, gamma)[0])
                for _ in range(20):
                    qd = rng.uniform(-C.qdot_abs_max, C.qdot_abs_max, ctl.arm.nq).tolist()
                    dt = float(rng.uniform(C.dt_min, C.dt_max))
                    assert row_holds([0.0] * ctl.arm.nq, qd, dt, FREE, m, gamma, C.eps)


def _random_pairs(rng, P):
    lo = rng.uniform(-0.3, 0.1, (P, 3))
    hi = lo + rng.uniform(0.01, 0.3, (P, 3))
    a = rng.uniform(-0.6, 0.6, (P, 3))
    b = a + rng.uniform(-0.4, 0.4, (P, 3))
    # some segments parallel to a face (the witness is then anywhere on an interval)
    par = rng.random(P) < 0.3
    ax = rng.integers(0, 3, P)
    b[par, ax[par]] = a[par, ax[par]]
    return a, b, lo, hi


def _qv(v):
    return [Q(float(x)) for x in v]


def _qdot(u, v):
    return sum(x * y for x, y in zip(u, v))


def test_the_clamp_is_coqs_clampc():
    """segment_box's Π is ``clampc`` l h x = min(max(x, l), h), per coordinate (the order matters
    only for an empty box, which ``box_ok`` excludes)."""
    src = inspect.getsource(segment_box)
    assert "cw = w - np.minimum(np.maximum(w, lo), hi)" in src
    assert "np.minimum(np.maximum(pts, lo[:, None, :]), hi[:, None, :])" in src


def test_the_codes_normal_spans_coqs_witness_plane():
    """``witness_plane``: at an outside witness (D > TOUCH) the code's normal is
    n = (w − Π(w))/D (``wnormal``), |n| = 1, n·y ≤ h = n·Π(w) on the box (checked exactly on its
    eight corners: n·y is affine), and n·w − h = D; ``seg_min``: D is attained at w and at most
    the box distance of every point of the segment; ``witness_opt``: (s − t*)·n·u ≥ −ρ for s = 0, 1
    (the extremes of an affine function of s) with ρ ≤ 1e-12 m."""
    rng = np.random.default_rng(13)
    a, b, lo, hi = _random_pairs(rng, 400)
    r = segment_box(a, b, lo, hi)
    outside = np.flatnonzero(r.distance > TOUCH)
    assert len(outside) > 200
    for p in outside:
        w = r.witness[p]
        proj = np.minimum(np.maximum(w, lo[p]), hi[p])
        D = float(r.distance[p])
        n = r.normal[p]
        assert np.allclose(n, (w - proj) / D, rtol=0, atol=1e-15)
        assert abs(float(np.linalg.norm(n)) - 1.0) <= 1e-15
        nq, pq = _qv(n), _qv(proj)
        h = _qdot(nq, pq)
        for corner in range(8):
            y = [hi[p][c] if corner >> c & 1 else lo[p][c] for c in range(3)]
            assert _qdot(nq, _qv(y)) <= h + Q(1e-15)
        assert abs(float(_qdot(nq, _qv(w)) - h) - D) <= 1e-15
        u = b[p] - a[p]
        nu = _qdot(nq, _qv(u))
        t = Q(float(r.t[p]))
        rho = max(Q(0), -(0 - t) * nu, -(1 - t) * nu)
        assert rho <= Q(ROUNDING), (p, float(rho))
        # seg_min: attained, and a minimum over the segment
        assert abs(float(np.linalg.norm(w - proj)) - D) <= 1e-15
        s = np.linspace(0.0, 1.0, 201)[:, None]
        pts = a[p] + s * u
        bd = np.linalg.norm(pts - np.minimum(np.maximum(pts, lo[p]), hi[p]), axis=1)
        assert D <= bd.min() + ROUNDING


def _drive_ticks(setup, box, speed=0.3, rate=50.0, seconds=2.0):
    """QP mode drives the hand toward a keep-out's centre; per tick, for every pair of that box
    near its margin: this tick's geometry, the command and the next tick's geometry."""
    cfg = unhurried(qpsafe.load_config(CONFIGS / setup))
    ctl = qpsafe.SafetyController(cfg, mode="qp")
    arm = ctl.arm
    cap = next(b for b in ctl.qp.barriers if isinstance(b, CapsuleKeepOut))
    target = next(b for b in cfg.keepouts if b.name == box)
    goal = (target.lo + target.hi) / 2
    q, dt = cfg.start_q.copy(), 1.0 / rate
    for _ in range(int(seconds * rate)):
        kin = evaluate(arm, cap.frame_ids, q)
        v = goal - arm.endpoint(q)
        v *= speed / np.linalg.norm(v)
        qd = ctl.step(q, v, dt)
        q1 = q + qd * dt
        yield cap, kin, evaluate(arm, cap.frame_ids, q1), qd, dt
        q = q1


@pytest.mark.parametrize("setup, box, rate, seconds", [("seated.toml", "torso", 50.0, 2.0), ("lying.toml", "head", 50.0, 2.0),
                                                  ("lying.toml", "head", 1000.0, 1.0)])
def test_capsule_tick_holds_on_the_codes_closed_loop(setup, box, rate, seconds):
    """``capsule_plane_bound`` and ``capsule_tick`` on QP mode's own ticks (exact plant): the next
    distance σ' ≥ min(n·a' − h, n·b' − h) ≥ σ − a − E_e − S, with a the carrying row's exact
    approach −n·J_w q̇·dt (``capsule_g_approach``), E_e = |n·(w'_t − w − dt J_w q̇)| (the
    hypothesis ``motion_error``, here linearisation only) and S = max(t, 1 − t)|n·(u' − u)| + ρ
    (``turn``). Prints the largest S, the plane bound's loss below the witness point and the
    true shortfall σ − a − σ' seen (docs/safety-case.md quotes them). At 1 kHz the turn is 1/20 of the 50 Hz one per tick and the
    theorem's budget E_e + S <= gamma*margin holds on the drive (at 50 Hz it does not: S up to 6.9 mm)."""
    worst = {"S": 0.0, "loss": 0.0, "shortfall": 0.0, "Ee": 0.0}
    checked = 0
    for cap, kin, kin1, qd, dt in _drive_ticks(setup, box, rate=rate, seconds=seconds):
        a, b, Ja, Jb = _ends(cap, kin)
        a1, b1, _, _ = _ends(cap, kin1)
        r, r1 = cap.distance(kin), cap.distance(kin1)
        for p, label in enumerate(cap.pairs):
            if not label.endswith("@" + box) or r.distance[p] <= TOUCH or r.distance[p] - cap.radius[p] > 0.03:
                continue
            t, n = float(r.t[p]), r.normal[p]
            proj = np.minimum(np.maximum(r.witness[p], cap.lo[p]), cap.hi[p])
            h = float(n @ proj)
            Jw = (1 - t) * Ja[p] + t * Jb[p]
            approach = -float(n @ (Jw @ qd)) * dt
            w1 = (1 - t) * a1[p] + t * b1[p]
            Ee = abs(float(n @ (w1 - r.witness[p] - dt * (Jw @ qd))))
            u0, u1 = b[p] - a[p], b1[p] - a1[p]
            rho = max(0.0, t * float(n @ u0), -(1 - t) * float(n @ u0))
            S = max(t, 1 - t) * abs(float(n @ (u1 - u0))) + rho
            plane = min(float(n @ a1[p]) - h, float(n @ b1[p]) - h)
            s1 = float(r1.distance[p])
            assert plane <= s1 + 1e-12, (label, plane, s1)
            assert r.distance[p] - approach - Ee - S <= s1 + 1e-12, label
            worst["S"] = max(worst["S"], S)
            worst["Ee"] = max(worst["Ee"], Ee)
            worst["loss"] = max(worst["loss"], float(n @ w1) - h - plane)
            worst["shortfall"] = max(worst["shortfall"], float(r.distance[p] - approach - s1))
            checked += 1
    assert checked > 20
    print(f"\n{setup} {box} @ {rate:g} Hz, 0.3 m/s ({checked} pair-ticks within 3 cm of the margin): "
          + ", ".join(f"max {k} {v * 1000:.3f} mm" for k, v in worst.items()))
    if rate >= 1000.0:
        cfg = qpsafe.load_config(CONFIGS / setup)
        assert worst["Ee"] + worst["S"] <= cfg.qp.gamma * cfg.qp.margin, worst


LOOP_HYPOTHESES = ["gamma_pos", "dt_rule", "recovery_dt", "clamp", "tick", "jac_len", "box_valid", "sig_min",
                   "plane", "witness", "witness_opt", "motion_error", "turn", "percept", "budget"]


def test_the_capsule_theorem_has_exactly_the_named_hypotheses():
    text = (PROOFS / "Capsule.v").read_text()
    section = text[text.index("Section CapsuleLoop."):text.index("End CapsuleLoop.")]
    assert re.findall(r"^Hypothesis (\w+)", section, re.M) == LOOP_HYPOTHESES
    assert "Local Notation g := (fun k => capsule_g (n k) (t k) (Ja k) (Jb k))." in section
    assert "Hypothesis budget : Ee + St + gamma * Z <= gamma * margin." in section
    case = (PROOFS.parent / "docs" / "safety-case.md").read_text()
    part = case[case.index("### The capsule theorem"):]
    for name in LOOP_HYPOTHESES:
        assert f"`{name}`" in part, name


@pytest.mark.parametrize("setup", ["seated.toml", "lying.toml"])
def test_the_capsule_reach_is_both_ends_and_inside_the_path_checks_D(setup):
    """``capsule_path_lipschitz`` needs D above both ends' path bounds: the capsule's reach is
    per joint max(w(a), w(b)) of Reach.v's weights, and QP mode's path check weights cover it."""
    from qpsafe.qpmode import reach_weights

    ctl, cap = _capsule_barrier(setup)
    reach = cap.reach(ctl.arm)
    for p, (i, _) in enumerate(zip(cap._ci, cap.pairs)):
        c = cap.capsules[i]
        both = np.maximum(reach_weights(ctl.arm, [c.frame_a]), reach_weights(ctl.arm, [c.frame_b]))
        assert reach[p].tolist() == both.tolist()
        assert (ctl.qp.reach_w >= both).all()


def test_both_ends_of_every_capsule_are_one_chain_and_turn_within_the_proven_bound():
    """``chain_diff`` / ``segment_turn`` need both ends on one chain L (the same joints and
    placements, offsets tfa, tfb: Reach.v's model, as test_proof_binding checks for every frame);
    then |n·(u' − u)| ≤ |u|·Σ_i |Δ_i| over the chain's joints, checked on random pose pairs of the
    MPL with steps up to the joint speed limit at 8 Hz, for random unit n."""
    from qpsafe.arm import mpl_arm

    from .test_proof_binding import _coq_chain

    arm = mpl_arm()
    rng = np.random.default_rng(14)
    for c in arm.capsules:
        ja, la, tfa = _coq_chain(arm, c.frame_a)
        jb, lb, tfb = _coq_chain(arm, c.frame_b)
        assert ja == jb, c.name
        for (Pa, ta), (Pb, tb) in zip(la, lb):
            assert Pa.tolist() == Pb.tolist() and ta.tolist() == tb.tolist()
        idx = [arm.model.joints[j].idx_q for j in ja]
        for _ in range(200):
            q = rng.uniform(arm.q_min, arm.q_max)
            delta = rng.uniform(-1, 1, arm.nq) * C.qdot_abs_max * C.dt_max
            n = rng.normal(size=3)
            n /= np.linalg.norm(n)
            k0 = evaluate(arm, (c.frame_a, c.frame_b), q)
            k1 = evaluate(arm, (c.frame_a, c.frame_b), q + delta)
            u0 = k0.P[k0.rows_of([c.frame_b])][0] - k0.P[k0.rows_of([c.frame_a])][0]
            u1 = k1.P[k1.rows_of([c.frame_b])][0] - k1.P[k1.rows_of([c.frame_a])][0]
            assert float(np.linalg.norm(u0)) > 0.05, c.name
            bound = float(np.linalg.norm(u0)) * float(np.abs(delta[idx]).sum())
            assert abs(float(n @ (u1 - u0))) <= bound * (1 + 1e-12) + 1e-15, c.name
