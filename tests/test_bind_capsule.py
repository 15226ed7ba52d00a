"""Binding tests for the capsule's part of proofs/Body.v (and the geometry of proofs/Capsule.v it
uses): each Coq definition is the code's (qpsafe/barriers/capsule.py, segment_box.py, qpmode.py),
checked on the code's own numbers, with an exact Fraction oracle where the statement is an exact
identity or inequality.

- ``capsule_g`` at t = 0 and t = 1 (g_i = −n·Ja_i, −n·Jb_i: ``capsule_end_rows``) is every capsule
  end row's g apart from the box, n the pair's witness normal; d is the end's distance to the
  witness plane, D + n·(e − w); the third row is FREE (``free_row_any_command``: accepted for every
  command iff for q̇ = 0). Touching or inside the box, recovery's rows: capsule_g at t = 0, 1 with
  each end's own normal, and at the witness t*.
- ``clampc``/``proj``, ``wnormal``/``wplane`` and ``seg_min``: segment_box's Π, its normal at an
  outside witness, the plane it spans (``witness_plane``: unit, below the box, realising D), D the
  attained minimum over the segment; ``witness_opt``: the code's t* is a first-order minimiser
  along its own normal (slack ρ ≤ 1e-12 m), so both rows' d ≥ D − ρ (``capsule_level``).
- ``capsule_plane_bound`` (Body.v's ``next`` for a capsule) and the per-tick step of
  ``body_closed_loop``: on a closed-loop drive of the code's QP mode, the next tick's true distance
  is at least the smaller end's distance to this tick's plane, and at least
  min over ends of (d_e − a_e − E_e), with the hypotheses' own quantities measured on that tick.
- The hypotheses of ``Section BodyLoop`` are exactly those docs/safety-case.md names.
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
def test_every_capsule_row_is_an_end_against_the_witness_plane(setup):
    """Row order end a | end b | third, pair by pair. Apart from the box (D > TOUCH) each end row's
    g is ``capsule_g`` at t = 0 (end a) or t = 1 (end b) with n the pair's witness normal
    (``capsule_end_rows``), to within the float rounding of the code's dot (which E_grad covers),
    and d that end's distance to the witness plane, D + n·(e − w), within 1e-15 m of its exact value
    from the code's floats (``capsule_end_d``); the third row is FREE. Touching or inside the box:
    ``capsule_g`` at t = 0, 1 with each end's own normal and d = sd(e), and at the code's t* for the
    third row (FREE within END_T of an end)."""
    ctl, cap = _capsule_barrier(setup)
    arm = ctl.arm
    rng = np.random.default_rng(11)
    P = len(cap.pairs)
    seen = {"apart": 0, "inside": 0}
    for _ in range(40):
        q = rng.uniform(arm.q_min, arm.q_max)
        kin = evaluate(arm, cap.frame_ids, q)
        a, b, Ja, Jb = _ends(cap, kin)
        rows = _rows(cap, kin)
        wit = segment_box(a, b, cap.lo, cap.hi)
        for p in range(P):
            n, w, D = wit.normal[p], wit.witness[p], wit.distance[p]
            scale = float(np.abs(Ja[p]).sum() + np.abs(Jb[p]).sum())
            apart = D > TOUCH
            seen["apart" if apart else "inside"] += 1
            for k, (t, e) in enumerate(((0.0, a[p]), (1.0, b[p]))):
                row = k * P + p
                if apart:
                    normal = n
                    d_exact = Q(float(D)) + _qdot(_qv(n), [Q(float(x)) - Q(float(y)) for x, y in zip(e, w)])
                    assert abs(Q(float(rows.d[row])) - d_exact) <= Q(1e-15), (row, float(rows.d[row]), float(d_exact))
                else:
                    own = segment_box(e[None], e[None], cap.lo[p][None], cap.hi[p][None])
                    normal = own.normal[0]
                    assert rows.d[row] == own.distance[0]
                exact = _capsule_g_exact(normal, t, Ja[p], Jb[p])
                for gi, ei in zip(rows.G[row], exact):
                    assert abs(Q(float(gi)) - ei) <= Q(4e-16) * Q(scale) + Q(1e-300), (row, gi, float(ei))
            third = 2 * P + p
            t = wit.t[p]
            if apart or t <= END_T or t >= 1 - END_T:
                assert rows.G[third].tolist() == [0.0] * arm.nq and rows.d[third] == FREE
            else:
                assert rows.d[third] == D
                for gi, ei in zip(rows.G[third], _capsule_g_exact(n, t, Ja[p], Jb[p])):
                    assert abs(Q(float(gi)) - ei) <= Q(4e-16) * Q(scale) + Q(1e-300), (third, gi, float(ei))
    assert seen["apart"] > 0 and seen["inside"] > 0, seen


def test_the_free_row_accepts_every_command():
    """``free_row_any_command``: g = 0 is accepted for every q̇ iff for q̇ = 0; the code's FREE =
    d_abs_max makes q̇ = 0 accepted for every capsule row's m at any γ in range, so a pair's third
    row apart from the box holds for every command (and is in the proven range)."""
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
def test_the_body_step_holds_for_capsules_on_the_codes_closed_loop(setup, box, rate, seconds):
    """Body.v on QP mode's own ticks (exact plant), every pair of the box within 3 cm of its margin:
    ``level`` (each row's d, the end's distance to this tick's witness plane, ≥ σ − ρ), ``next`` (the
    next distance σ' ≥ the smaller end's distance to THIS tick's plane after the step:
    ``capsule_plane_bound``) and ``motion`` (|P'_e − (d_e − a_e)| ≤ E_e, a_e = g_e·q̇·dt from the code's own row (= −n·J_e q̇·dt), the row's
    exact approach: a fixed point against a fixed plane, the linearisation only here), hence the step
    σ' ≥ min_e (d_e − a_e − E_e). Every drive meets the theorem's budget E_e ≤ γ·margin (with Z = 0:
    the plant is exact) — the old single witness row needed a turn term S on top, up to 6.9 mm per
    tick at 50 Hz, which the rows now leave out. Prints the largest E_e and the true shortfall
    min_e(d_e − a_e) − σ' seen (docs/safety-case.md quotes them)."""
    worst = {"Ee": 0.0, "shortfall": 0.0, "level slack": 0.0}
    checked = 0
    for cap, kin, kin1, qd, dt in _drive_ticks(setup, box, rate=rate, seconds=seconds):
        a, b, Ja, Jb = _ends(cap, kin)
        a1, b1, _, _ = _ends(cap, kin1)
        rows = _rows(cap, kin)
        r, r1 = cap.distance(kin), cap.distance(kin1)
        P = len(cap.pairs)
        for p, label in enumerate(cap.pairs):
            if not label.endswith("@" + box) or r.distance[p] <= TOUCH or r.distance[p] - cap.radius[p] > 0.03:
                continue
            n, w, D, s1 = r.normal[p], r.witness[p], float(r.distance[p]), float(r1.distance[p])
            pred, after = [], []
            for k, (e, e1, Je) in enumerate(((a[p], a1[p], Ja[p]), (b[p], b1[p], Jb[p]))):
                d = float(rows.d[k * P + p])
                assert d >= D - 1e-12, label                                   # level (rho <= 1e-12)
                worst["level slack"] = max(worst["level slack"], D - d)
                approach = float(rows.G[k * P + p] @ qd) * dt                 # the code's row, exactly
                assert approach == pytest.approx(-float(n @ (Je @ qd)) * dt, rel=1e-12, abs=1e-15)
                P1 = D + float(n @ (e1 - w))                                    # P'_e: this plane, next tick
                worst["Ee"] = max(worst["Ee"], abs(P1 - (d - approach)))       # motion
                pred.append(d - approach)
                after.append(P1)
            assert min(after) <= s1 + 1e-12, (label, after, s1)                # next
            worst["shortfall"] = max(worst["shortfall"], min(pred) - s1)
            checked += 1
    assert checked > 20
    print(f"\n{setup} {box} @ {rate:g} Hz, 0.3 m/s ({checked} pair-ticks within 3 cm of the margin): "
          + ", ".join(f"max {k} {v * 1000:.4f} mm" for k, v in worst.items()))
    cfg = qpsafe.load_config(CONFIGS / setup)
    assert worst["Ee"] <= cfg.qp.gamma * cfg.qp.margin, worst
    assert worst["shortfall"] <= worst["Ee"] + 1e-12, worst


BODY_HYPOTHESES = ["gamma_pos", "dt_rule", "recovery_dt", "clamp", "tick", "weak_flag", "motion", "percept", "level",
                   "next", "c_nonneg", "budget"]


def test_the_body_theorem_has_exactly_the_named_hypotheses():
    text = (PROOFS / "Body.v").read_text()
    section = text[text.index("Section BodyLoop."):text.index("End BodyLoop.")]
    assert re.findall(r"^Hypothesis (\w+)", section, re.M) == BODY_HYPOTHESES
    assert "Hypothesis budget : Ee + gamma * Z + (1 - gamma) * c <= gamma * margin." in section
    assert "Hypothesis next : forall k, r <= X k -> exists e, In e ends /\\ P' e k <= X (S k)." in section
    # the geometric and physical hypotheses only while the body is clear (apart from the box)
    for name in ("motion", "level", "next"):
        assert re.search(rf"^Hypothesis {name} : forall k[ e,]*(In e ends -> )?r <= X k ->", section, re.M), name
    assert "turn" not in section and "St" not in re.findall(r"\w+", section)
    case = (PROOFS.parent / "docs" / "safety-case.md").read_text()
    part = case[case.index("### One theorem for points and capsules"):]
    for name in BODY_HYPOTHESES:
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
