"""Binding tests for proofs/Progress.v: recovery's weak ticks and their own progress bound.

``weak_tick_progress``: on a tick that takes Loop.v's branch BWeak (recovery's weaker rows, d := m)
each violated row's command moves away, away = −(Σ g_i q̇_i)·dt ≥ 0, and the row's true distance
moves by at least away − E_e. Checked here on QP mode's own ticks (exact plant: E_e is the
linearisation alone, bounded by Curvature.v's proven E_lin = K·H²/2, K = Σ_i w_i, H = |q̇|·dt) out of
the issue's witness start 21 mm inside the torso, for every violated row whose distance is a plane's
or a point's Euclidean distance (the face rows, keep-out max-face rows — Progress.v
``switching_decision_tree``, the row's d is the max-face distance — and capsule end rows, whose
Euclidean distance is convex, Capsule.v ``plane_lower_bound``); the capsule witness rows need the turn
term of Capsule.v and are left to test_bind_capsule.py. ``recovery_climbs``: the figures printed are
the weak ticks' least away and the clearance they gained.
"""

from __future__ import annotations

import logging
import re

import numpy as np
import pytest

import qpsafe
from qpsafe.barriers.capsule import CapsuleKeepOut
from qpsafe.monitor import CONSTANTS as C
from qpsafe.monitor import row_holds
from qpsafe.prove import PROOFS
from qpsafe.qpmode import reach_weights

from .conftest import CONFIGS
from .test_adversarial_plant import loop_branch
from .test_qp_liveness import Q_IN_TORSO


@pytest.fixture(autouse=True)
def _quiet():
    logging.disable(logging.WARNING)
    yield
    logging.disable(logging.NOTSET)


@pytest.mark.parametrize("rate, seconds", [(1000, 0.3), (2000, 0.15)])
def test_weak_ticks_move_away_and_keep_their_progress_bound(rate, seconds):
    ctl = qpsafe.SafetyController(qpsafe.load_config(CONFIGS / "seated.toml"), mode="qp")
    ctl.native = None            # loop_branch reads the Python tick's rows after each step (docs/native.md)
    qp = ctl.qp
    witness_rows = {p for b in qp.barriers if isinstance(b, CapsuleKeepOut) for p in b.pairs}
    labels = list(qp.rows.labels)
    K = float(reach_weights(ctl.arm, [f for b in qp.barriers if not b.box for f in b.frame_ids]).sum())
    q, dt = Q_IN_TORSO.copy(), 1.0 / rate
    pending = None                  # the last weak tick's (violated rows, their d, away, E_lin bound)
    weak = checked = 0
    least_away, gained = np.inf, 0.0
    for _ in range(int(seconds * rate)):
        qd = ctl.step(q, np.array([0.0, 0.0, 0.1]), dt)
        rows = qp._trows()
        if pending is not None:
            idx, d0, away, e_lin = pending
            for i, a, d, e in zip(idx, away, d0, e_lin):
                # weak_tick_progress: the next tick's distance >= d + away - E_e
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
            for i, (g, d, m) in enumerate(zip(rows.G, rows.d, rows.m)):
                if row_holds(g, zero, rows.dt, d, m, rows.gamma, C.eps):
                    continue                         # a healthy row: its proven row, Loop.v's BProven step
                a = -sum(gi * xi for gi, xi in zip(g, x)) * rows.dt
                assert a >= 0.0, labels[i]           # recovery_row_sound: not toward the element
                least_away = min(least_away, a)
                if labels[i] in witness_rows:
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
    """WeakProgress takes Loop.v's DecisionTree hypotheses word for word (the same ``tick``);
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
    case = (PROOFS.parent / "docs" / "safety-case.md").read_text()
    part = case[case.index("### Weak ticks and face switching"):]
    for name in set(PROGRESS_HYPOTHESES + SWITCHING_HYPOTHESES):
        assert f"`{name}`" in part, name


@pytest.mark.xfail(strict=True, reason="recovery's weak ticks ask only delta = 1e-9 m of away per violated row "
                   "(QPMode._recovery step 3): on the torso witness at 1 kHz the hand capsule's rows against the "
                   "torso (hand@torso, hand.b@torso) move away by less than the tick's proven E_lin on 24 of 300 "
                   "weak ticks, so decision_tree_progress charges those ticks; a proven progress rate needs "
                   "recovery to ask away >= E_e of every violated row (a change to the safety code, not made here)")
def test_every_weak_tick_moves_every_violated_row_away_by_its_proven_linearisation_error():
    """``decision_tree_progress`` charges a weak tick nothing when away >= E_e; with the exact plant
    E_e is Curvature.v's E_lin = K·H²/2. Would every weak tick of the torso witness at 1 kHz meet it?"""
    ctl = qpsafe.SafetyController(qpsafe.load_config(CONFIGS / "seated.toml"), mode="qp")
    ctl.native = None
    qp = ctl.qp
    labels = list(qp.rows.labels)
    K = float(reach_weights(ctl.arm, [f for b in qp.barriers if not b.box for f in b.frame_ids]).sum())
    q, dt = Q_IN_TORSO.copy(), 1e-3
    short = {}
    for _ in range(300):
        qd = ctl.step(q, np.array([0.0, 0.0, 0.1]), dt)
        rows = qp._trows()
        if loop_branch(ctl, qd) == "BWeak":
            H = float(np.linalg.norm(qd)) * rows.dt
            for i, (g, d, m) in enumerate(zip(rows.G, rows.d, rows.m)):
                if row_holds(g, [0.0] * len(qd), rows.dt, d, m, rows.gamma, C.eps):
                    continue
                away = -sum(gi * float(xi) for gi, xi in zip(g, qd)) * rows.dt
                if away < K * H * H / 2:
                    short[labels[i]] = short.get(labels[i], 0) + 1
        q = q + qd * dt
    assert not short, short
