"""Binding tests for proofs/Progress.v: recovery's weak ticks and their own progress bound.

``weak_tick_progress``: on a tick that takes Loop.v's branch BWeak (recovery's weaker rows, d := m)
each violated row's command moves away, away = −(Σ g_i q̇_i)·dt ≥ 0, and the row's true distance
moves by at least away − E_e. Checked here on QP mode's own ticks (exact plant: E_e is the
linearisation alone, bounded by Curvature.v's proven E_lin = K·H²/2, K = Σ_i w_i, H = |q̇|·dt) out of
the issue's witness start 21 mm inside the torso, for every violated row whose distance is a plane's
or a point's Euclidean distance (the face rows, keep-out max-face rows — Progress.v
``switching_decision_tree``, the row's d is the max-face distance — and the capsule rows, each an end
against the pair's witness plane, Body.v ``body_ask_closed_loop``). ``recovery_climbs``: the figures printed are
the weak ticks' least away and the clearance they gained.
"""

from __future__ import annotations

import inspect
import logging
import math
import sys
import re
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import qpsafe
from qpsafe import qpmode
from qpsafe.barriers import evaluate
from qpsafe.barriers.capsule import CapsuleKeepOut
from qpsafe.barriers.segment_box import TOUCH
from qpsafe.fixtures import box_signed_distance
from qpsafe.monitor import CONSTANTS as C
from qpsafe.monitor import row_holds
from qpsafe.prove import PROOFS
from qpsafe.qpmode import reach_weights

from .conftest import CONFIGS
from .conftest import law_config
from .test_adversarial_plant import loop_branch
from .test_qp_liveness import Q_IN_TORSO


@pytest.fixture(autouse=True)
def _quiet():
    logging.disable(logging.WARNING)
    yield
    logging.disable(logging.NOTSET)


@pytest.mark.parametrize("rate, seconds", [(1000, 0.3), (2000, 0.15)])
def test_weak_ticks_move_away_and_keep_their_progress_bound(rate, seconds):
    ctl = qpsafe.SafetyController(law_config("seated.toml"), mode="qp")
    ctl.native = None            # loop_branch reads the Python tick's rows after each step (docs/native.md)
    qp = ctl.qp
    cap = next(b for b in qp.barriers if isinstance(b, CapsuleKeepOut))
    c0 = qp.rows.slices[qp.rows.barriers.index(cap)].start        # the capsule rows: end a block, end b block
    P = len(cap.pairs)
    labels = list(qp.rows.labels)
    K = float(reach_weights(ctl.arm, [f for b in qp.barriers if not b.box for f in b.frame_ids]).sum())
    q, dt = Q_IN_TORSO.copy(), 1.0 / rate
    pending = None                  # the last weak tick's (violated rows, their d, away, E_lin bound)
    weak = checked = 0
    least_away, gained = np.inf, 0.0

    def ends(q):
        kin = evaluate(ctl.arm, cap.frame_ids, q)
        return kin, (kin.P[kin.rows_of(cap._fa)][cap._ci], kin.P[kin.rows_of(cap._fb)][cap._ci])

    for _ in range(int(seconds * rate)):
        qd = ctl.step(q, np.array([0.0, 0.0, 0.1]), dt)
        rows = qp._trows()
        if pending is not None:
            idx, d0, away, e_lin = pending
            for i, a, d, e in zip(idx, away, d0, e_lin):
                # weak_tick_progress: the next tick's distance >= d + away - E_e (a face row, or a
                # keep-out's max face: the next max face >= this face's next distance)
                assert rows.d[i] >= d + a - e - 1e-12, (labels[i], rows.d[i], d, a, e)
                gained += rows.d[i] - d
                checked += 1
            pending = None
        branch = loop_branch(ctl, qd)
        if branch == "BWeak":
            weak += 1
            zero = [0.0] * len(qd)
            x = [float(v) for v in qd]
            idx, d0, away, e_lin = [], [], [], []
            H = float(np.linalg.norm(qd)) * rows.dt
            kin, _ = ends(q)
            wit = cap.distance(kin)
            _, after = ends(q + qd * dt)               # the exact plant: the next tick's ends
            for i, (g, d, m) in enumerate(zip(rows.G, rows.d, rows.m)):
                if row_holds(g, zero, rows.dt, d, m, rows.gamma, C.eps):
                    continue                         # a healthy row: its proven row, Loop.v's BProven step
                a = -sum(gi * xi for gi, xi in zip(g, x)) * rows.dt
                assert a >= 0.0, labels[i]           # recovery_row_sound: not toward the element
                least_away = min(least_away, a)
                if c0 <= i < c0 + 3 * P:             # a capsule row
                    e, p = divmod(i - c0, P)
                    if e == 2:                       # the witness row inside the box: not a fixed
                        continue                     # point against a fixed face (nor claimed so)
                    if wit.distance[p] > TOUCH:      # apart: an end against THIS tick's witness plane
                        P1 = wit.distance[p] + float(wit.normal[p] @ (after[e][p] - wit.witness[p]))
                    else:                            # inside: the end's own signed distance, next tick
                        P1 = float(box_signed_distance(after[e][p][None], cap.lo[p][None], cap.hi[p][None])[0])
                    assert P1 >= d + a - K * H * H / 2 - 1e-12, (labels[i], P1, d, a)
                    checked += 1
                    continue
                idx.append(i), d0.append(d), away.append(a), e_lin.append(K * H * H / 2)
            pending = (idx, d0, away, e_lin)
        q = q + qd * dt
    assert weak > 0 and checked > 0, (weak, checked)
    print(f"\nseated torso witness @ {rate} Hz: {weak} BWeak ticks, {checked} violated-row steps checked, "
          f"least away {least_away:.3g} m, clearance gained on them {gained * 1000:.3f} mm (summed over rows)")


PROGRESS_HYPOTHESES = ["gamma_pos", "linearisation", "gradient_error", "tracking", "percept", "budget",
                       "dt_rule", "recovery_dt", "clamp", "tick"]
SWITCHING_HYPOTHESES = ["gamma_pos", "max_attained", "max_bound", "chosen_in", "chosen_max", "percept", "error",
                        "budget", "dt_rule", "recovery_dt", "clamp", "tick"]


def test_progress_theorems_have_exactly_loops_hypotheses():
    """WeakProgress takes Loop.v's DecisionTree hypotheses word for word (the same ``tick``, Loop.v's
    ``code_tick``, the decision tree's one home, as Capsule.v's and SwitchingTree's);
    SwitchingTree Loop.v's Switching geometry plus the decision tree on the chosen face's row; each
    hypothesis named in docs/safety-case.md."""
    text = (PROOFS / "Progress.v").read_text()
    loop = (PROOFS / "Loop.v").read_text()

    def section(src, name):
        return src[src.index(f"Section {name}."):src.index(f"End {name}.")]

    weak = section(text, "WeakProgress")
    assert re.findall(r"^Hypothesis (\w+)", weak, re.M) == PROGRESS_HYPOTHESES
    tree = section(loop, "DecisionTree")
    for name in PROGRESS_HYPOTHESES:
        mine = re.search(rf"^Hypothesis {name} :(.*?)\.$", weak, re.M | re.S).group(1)
        theirs = re.search(rf"^Hypothesis {name} :(.*?)\.$", tree, re.M | re.S).group(1)
        assert " ".join(mine.split()) == " ".join(theirs.split()), name
    sw = section(text, "SwitchingTree")
    assert re.findall(r"^Hypothesis (\w+)", sw, re.M) == SWITCHING_HYPOTHESES
    body = section((PROOFS / "Body.v").read_text(), "BodyLoop")
    assert "Definition code_tick" in loop and "match br" not in tree + weak + sw + body
    assert "Hypothesis tick : forall k, code_tick choice gamma m g qd dc dtr br rows xq cands k." in tree
    assert ("Hypothesis tick : forall k e, In e ends -> code_tick choice gamma m (g e) qd (dc e) dtr (br e) rows xq cands k."
            in body)
    assert "Hypothesis tick : forall k, code_tick choice gamma m gf qd dc dtr br rows xq cands k." in sw
    case = (PROOFS.parent / "docs" / "safety-case.md").read_text()
    part = case[case.index("### Weak ticks and face switching"):]
    for name in set(PROGRESS_HYPOTHESES + SWITCHING_HYPOTHESES):
        assert f"`{name}`" in part, name


def _weak_ticks(rate: int, ticks: int, until_safe: bool = False):
    """QP mode's own ticks out of the torso witness (exact plant, 0.1 m/s out) at ``rate``: for each
    BWeak tick, (least away over its violated rows, the tick's proven linearisation bound K·H²/2
    (Curvature.v, H = |q̇|·dt), the slowest violated row's label, why); and the first tick index in a
    safe state (BQP) or None. ``until_safe`` stops 10 ticks after it."""
    ctl = qpsafe.SafetyController(law_config("seated.toml"), mode="qp")
    ctl.native = None
    qp = ctl.qp
    labels = list(qp.rows.labels)
    K = float(reach_weights(ctl.arm, [f for b in qp.barriers if not b.box for f in b.frame_ids]).sum())
    q, dt = Q_IN_TORSO.copy(), 1.0 / rate
    weak, first_safe = [], None
    for k in range(ticks):
        qd = ctl.step(q, np.array([0.0, 0.0, 0.1]), dt)
        rows = qp._trows()
        branch = loop_branch(ctl, qd)
        if branch == "BWeak":
            H = float(np.linalg.norm(qd)) * rows.dt
            least, label = np.inf, None
            for i, (g, d, m) in enumerate(zip(rows.G, rows.d, rows.m)):
                if row_holds(g, [0.0] * len(qd), rows.dt, d, m, rows.gamma, C.eps):
                    continue
                away = -sum(gi * float(xi) for gi, xi in zip(g, qd)) * rows.dt
                if away < least:
                    least, label = away, labels[i]
            weak.append((least, K * H * H / 2, label, ctl.last.why))
        elif branch == "BQP" and first_safe is None:
            first_safe = k
        q = q + qd * dt
        if until_safe and first_safe is not None and k >= first_safe + 10:
            break
    return weak, first_safe


@pytest.mark.parametrize("rate, ticks", [(1000, 1700), (2000, 300)])
def test_every_weak_tick_moves_every_violated_row_away_by_its_proven_linearisation_error(rate, ticks):
    """``weak_ask_met`` / ``decision_tree_ask_progress`` charge a weak tick only E_grad + E_track when
    every violated face row moves away by at least the tick's own linearisation bound (with the exact
    plant E_e is Curvature.v's E_lin = K·H²/2): QPMode._recovery asks it of every weak tick, and its
    ``ask_scale`` meets it twice over. Before the ask (δ = 1e-9 m of away per violated row) the hand
    capsule's rows against the torso fell short on 47 of 1500 weak ticks at 1 kHz, 82 at 2 kHz, and
    the arm had not left the torso after 1.5 s at 1 kHz; with the ask it was clear (a safe state) in
    < 0.7 s. Since the capsule rows hold both ends against the witness plane (Body.v) it takes
    1.49 s: out of the box on recovery's rows it then lies along the torso's top-front edge, wedged under the head's margin, and its
    far end may no longer approach the edge's plane, so it crawls out by push-away commands.
    The hand capsule's rows (``hand.a@torso``, ``hand.b@torso``: its ends against the witness
    plane) are the slowest violated rows on many of them: Body.v's ``body_ask_met`` premise (each
    weak tick's end rows move away by ≥ ee_j − A0, with ee_j = e_j + A0, A0 = E_grad + E_track)
    holds on the code's own weak ticks, so ``body_ask_closed_loop`` charges each at most A0 + c."""
    weak, first_safe = _weak_ticks(rate, ticks, until_safe=True)
    assert len(weak) > 100, len(weak)
    assert sum(label in ("hand.a@torso", "hand.b@torso") for _, _, label, _ in weak) > 10
    short = [(a, e, label, why) for a, e, label, why in weak if a < 2.0 * e * (1 - 1e-9)]
    assert not short, short[:3]
    assert all("short of the linearisation ask" not in why for *_, why in weak)
    ratio = min(a / e for a, e, *_ in weak if e > 0)
    climb = min(a - e for a, e, *_ in weak)
    assert climb > 1e-8, climb           # a rate, not a standstill (asking only δ: 1.4e-12 m at 2 kHz)
    if rate == 1000:
        assert first_safe is not None and first_safe < 1600, first_safe
    print(f"\nseated torso witness @ {rate} Hz: {len(weak)} BWeak ticks, least away {min(a for a, *_ in weak):.3g} m, "
          f"least away / its K·H²/2 {ratio:.3g}, least proven climb away − K·H²/2 {climb:.3g} m, "
          f"first safe tick {first_safe}")


def test_a_weak_tick_that_cannot_meet_the_ask_still_moves_away(monkeypatch):
    """The best away-motion (``decision_tree_progress`` then applies, a loss of max(0, E_e − away)):
    with an ask no command can meet (a linearisation bound of 1 m, ``ask_scale`` 0) recovery still
    takes, of the candidates on the ladder s = 1, 1/2, ..., the one whose slowest violated row moves
    away the most — never the stop while one passes the monitor (issue "liveness") — and says so in
    ``why``. Likewise with the true bound and only ``ask_scale`` forced to 0."""
    monkeypatch.setattr(qpmode, "ask_scale", lambda away, e: 0.0)
    free, _ = _weak_ticks(1000, 20)
    monkeypatch.setattr(qpmode, "linearisation_bound", lambda K, v, dt: 1.0)
    weak, _ = _weak_ticks(1000, 20)
    assert len(weak) == 20, len(weak)                      # every tick BWeak, none a stop (loop_branch)
    assert all(a > 0.0 for a, *_ in weak)
    assert all(why.endswith(", short of the linearisation ask") for *_, why in weak), weak[0][3]
    assert len(free) == 20 and all(a > 0.0 for a, *_ in free)


@settings(max_examples=200, deadline=None)
@given(a=st.floats(-1e-3, 1e-2), e=st.floats(0.0, 1e-3), t=st.floats(0.0, 1.0))
@example(a=5e-324, e=0.00016496530496992227, t=0.0)     # a subnormal quotient (found by Hypothesis in CI)
def test_ask_scale_is_progress_v_s_scale(a, e, t):
    """``ask_scale_meets_ask`` (2·s·e ≤ a ⇒ s·v moves away by ≥ 2·s²·e, twice its own bound),
    ``ask_climb_mono`` and ``ask_scale_best`` (no t ∈ [0, 1] climbs more than s), in exact rationals."""
    s = qpmode.ask_scale(a, e)
    assert 0.0 <= s <= 1.0
    if a <= 0.0:
        assert s == 0.0
        return
    A, E, S, T = (Fraction(v) for v in (a, e, s, t))
    assert 2 * S * E <= A * (1 + Fraction(1, 10**12))        # the lemma's premise (one rounding of a/(2e))
    assert 2 * S * S * E <= S * A * (1 + Fraction(1, 10**12))
    assert T * A - T * T * E <= S * A - S * S * E + Fraction(1, 10**30)
    assert qpmode.ask_scale(a, 0.0) == 1.0 and qpmode.ask_scale(math.inf, e) == 1.0
    assert qpmode.ask_scale(math.nan, e) == 0.0


@settings(max_examples=2000, deadline=None)
@given(a=st.floats(0.0, allow_nan=False, allow_infinity=False, allow_subnormal=True),
       e=st.floats(0.0, allow_nan=False, allow_infinity=False, allow_subnormal=True))
@example(a=5e-324, e=5e-324)
@example(a=1.7976931348623157e308, e=5e-324)            # a/(2e) overflows: s = 1 (2e < a)
@example(a=1.0, e=1.7976931348623157e308)                # 2e overflows: s = 0
@example(a=2.2250738585072014e-308, e=0.5)               # a/(2e) just below the smallest normal: s = 0
def test_ask_scale_keeps_the_lemmas_premise_over_every_float(a, e):
    """The audit for subnormals and overflow (ask_scale's one rounding of a/(2e)): over every pair of
    finite floats a, e ≥ 0, s ∈ [0, 1] and 2·s·e ≤ a·(1 + 2⁻⁵²) in exact rationals —
    ``ask_scale_meets_ask``'s premise up to that one rounding; s = 0 (no move, the premise trivial)
    wherever the quotient leaves the normal range or 2e overflows, s = 1 only where 2e ≤ a."""
    s = qpmode.ask_scale(a, e)
    assert 0.0 <= s <= 1.0
    A, E, S = Fraction(a), Fraction(e), Fraction(s)
    assert 2 * S * E <= A * (1 + Fraction(1, 2**52))
    if s == 1.0 and e > 0.0:
        assert 2 * E <= A
    if a > 0.0 and e > 0.0 and 2.0 * e < math.inf and Fraction(sys.float_info.min) <= A / (2 * E) <= 1:
        assert s > 0.0                                   # (not vacuous: a normal quotient below 1 is kept;
        #  where 2e overflows, s = a/inf = 0: conservative, no move asked)


def test_linearisation_bound_is_curvature_v_s():
    """E_lin = K·|Δ|²/2, Δ = q̇·dt, Euclidean norm (Curvature.v ``geometric_linearisation``); quadratic in
    q̇ (the s² of ``ask_scale_meets_ask``); QPMode's K is Σ_i w_i of the weights its path check uses."""
    ctl = qpsafe.SafetyController(law_config("seated.toml"), mode="qp")
    qp = ctl.qp
    v = np.array([0.3, -1.2, 0.5, 2.0, -0.1, 0.0, 0.7])
    K = float(qp.reach_w.sum())
    assert K == float(reach_weights(ctl.arm, [f for b in qp.barriers if not b.box for f in b.frame_ids]).sum())
    e = qpmode.linearisation_bound(K, v, 1e-3)
    assert e == pytest.approx(K * float(v @ v) * 1e-6 / 2, rel=1e-14)
    assert qpmode.linearisation_bound(K, 0.25 * v, 1e-3) == pytest.approx(e / 16, rel=1e-14)
    assert qpmode.linearisation_bound(K, np.zeros(7), 1e-3) == 0.0


def test_recovery_cites_the_progress_theorems_it_keeps():
    """The code's one-line references (QPMode._recovery step 3, ask_scale) name theorems of Progress.v."""
    text = (PROOFS / "Progress.v").read_text()
    src = inspect.getsource(qpmode.QPMode._recovery) + inspect.getsource(qpmode.ask_scale)
    for name in ("weak_ask_met", "decision_tree_ask_progress", "decision_tree_progress", "ask_scale_meets_ask"):
        assert f"`{name}`" in src, name
        assert re.search(rf"^(Theorem|Lemma|Corollary) {name}\b", text, re.M), name
