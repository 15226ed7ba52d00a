"""QP mode is live at every accepted rate, recovery always makes progress, and a tick is a pure
function of state, input and set-up (issue: QP mode liveness and hardening, items 1-3)."""

import logging

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import qpsafe
from qpsafe.monitor import CONSTANTS as C

from .conftest import CONFIGS
from .conftest import law_config

# the seated start 21 mm inside the torso (the witness of the recovery deadlock)
Q_IN_TORSO = np.array([0.9532459044465148, -0.38772115143411856, 1.2694730451536291, 2.3245235250842624,
                       -0.5517072887115181, -0.15446683760028002, 0.5002879151317143])


@pytest.fixture(autouse=True)
def _quiet():
    logging.disable(logging.WARNING)
    yield
    logging.disable(logging.NOTSET)


def box_clearance(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Signed Euclidean distance of a point from a box: > 0 outside, < 0 inside (depth)."""
    out = np.maximum(np.maximum(lo - p, p - hi), 0.0)
    if out.any():
        return float(np.linalg.norm(out))
    return -float(np.min(np.concatenate((p - lo, hi - p))))


def outward(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The unit normal of the box face nearest to p, pointing out of the box."""
    e = np.concatenate((p - hi, lo - p))
    k = int(np.argmax(e))
    n = np.zeros(3)
    n[k % 3] = 1.0 if k < 3 else -1.0
    return n


def drive(ctl, q, v_of_t, rate, seconds, until=None):
    """Closed loop q ← q + q̇·dt; returns (q, paths, longest run of consecutive stop ticks, ticks)."""
    dt = 1.0 / rate
    paths: dict[str, int] = {}
    run = longest = 0
    k = 0
    for k in range(int(round(seconds * rate))):
        qd = ctl.step(q, v_of_t(k * dt), dt)
        path = ctl.last.path
        paths[path] = paths.get(path, 0) + 1
        run = run + 1 if path == "stop" else 0
        longest = max(longest, run)
        q = q + qd * dt
        if until is not None and until(q):
            break
    return q, paths, longest, k + 1


def test_accepted_rate_range_is_the_proven_dt_range():
    """8 Hz – 4096 Hz: dt ∈ [2^-12, 2^-3] s, the range of proofs/constants.toml (no dt is raised)."""
    assert C.dt_min == 2.0 ** -12 and C.dt_max == 2.0 ** -3
    assert 1.0 / 4000 >= C.dt_min and 1.0 / 8 <= C.dt_max


# The default tick (the compiled one, recovery included, where it is built) and the Python tick,
# the reference: recovery is liveness's subject, and the compiled tick no longer hands it back.
ENGINES = ["default", "python"]


def _controller(setup: str, engine: str) -> qpsafe.SafetyController:
    ctl = qpsafe.SafetyController(law_config(setup if setup.endswith(".toml") else f"{setup}.toml"), mode="qp")
    if engine == "python":
        ctl.native = None
    return ctl


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("rate", [1100, 2000, 4000])
def test_move_away_after_resting_on_a_margin_is_live(rate, engine):
    """Seated, 1 s toward the torso then 1 s away: no tick holds still (at 1.1–4 kHz every
    move-away tick used to stop: recovery refused every dt below 2^-10 s)."""
    ctl = _controller("seated.toml", engine)
    torso = next(b for b in ctl.cfg.keepouts if b.name == "torso")
    q0 = ctl.cfg.start_q.copy()
    p0 = ctl.arm.endpoint(q0)
    toward = np.array([torso.hi[0], p0[1], torso.hi[2]]) - p0
    toward = 0.3 * toward / np.linalg.norm(toward)
    q, paths, _, _ = drive(ctl, q0, lambda t: toward, rate, 1.0)
    assert paths.get("stop", 0) == 0, paths
    end_in = box_clearance(ctl.arm.endpoint(q), torso.lo, torso.hi)
    assert end_in < 0.06                                # the arm is held at the torso's margins
    q, paths, _, _ = drive(ctl, q, lambda t: -toward, rate, 1.0)
    assert paths.get("stop", 0) == 0, paths
    assert box_clearance(ctl.arm.endpoint(q), torso.lo, torso.hi) > end_in + 0.1


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("rate", [10, 50, 1000])
def test_start_inside_the_torso_gets_out(rate, engine):
    """The issue's witness: 21 mm inside the torso, 0.1 m/s straight out (+z). It used to stop for
    good 0.3 mm outside at 50 Hz (the path check could not certify any motion that close)."""
    ctl = _controller("seated.toml", engine)
    torso = next(b for b in ctl.cfg.keepouts if b.name == "torso")
    assert box_clearance(ctl.arm.endpoint(Q_IN_TORSO), torso.lo, torso.hi) == pytest.approx(-0.021, abs=1e-3)
    m = ctl.cfg.qp.margin
    q, paths, longest, _ = drive(ctl, Q_IN_TORSO, lambda t: np.array([0.0, 0.0, 0.1]), rate, 4.0)
    assert longest == 0, paths
    assert box_clearance(ctl.arm.endpoint(q), torso.lo, torso.hi) >= m


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("rate, within", [(50, 150), (1000, 1200)])
def test_start_inside_the_torso_gets_the_whole_grown_arm_clear(rate, within, engine):
    """The issue's witness on the shipped set-up as deployed (its ``[sensing]``: every element grown
    by its percept bound, the hand capsule 10 cm into the torso): 0.1 m/s out (+z), the whole body —
    every pair of every barrier, grown — clear by the margin, with no stop on the way. Found by a
    review: with both of a capsule's ends against the witness plane also inside the box, the deepest
    point's two tied faces left one free and every command deepened the hand (a stop on every tick,
    for good); inside the box the rows are now recovery's (qpsafe.barriers.capsule). Measured: clear
    at tick 76 (50 Hz) and 830 (1 kHz); the bound leaves room."""
    ctl = qpsafe.SafetyController(qpsafe.load_config(CONFIGS / "seated.toml"), mode="qp")
    if engine == "python":
        ctl.native = None
    assert ctl.cfg.sensing is not None
    qp, m = ctl.qp, ctl.cfg.qp.margin
    assert float(qp.clearances(qp.positions(Q_IN_TORSO)).min()) < -0.05
    _, paths, longest, ticks = drive(ctl, Q_IN_TORSO, lambda t: np.array([0.0, 0.0, 0.1]), rate, within / rate,
                                     until=lambda q: float(qp.clearances(qp.positions(q)).min()) >= m)
    assert paths.get("stop", 0) == 0, paths
    assert ticks < within, (ticks, paths)


def test_on_the_margin_is_not_recovery():
    """Pushing against a face, the QP parks the hand on its margin (a hair inside, from the
    linearisation): those ticks keep the proven row and are labelled "qp", not "recovery"."""
    ctl = qpsafe.SafetyController(law_config("seated.toml"), mode="qp")
    q = ctl.cfg.start_q.copy()
    ws = ctl.cfg.workspace
    rate = 50
    q, paths, longest, ticks = drive(ctl, q, lambda t: np.array([0.3, 0.0, 0.0]), rate, 4.0)
    # the body reached the +x workspace face's margin and stayed there: the hand capsule (issue 10;
    # the endpoint itself before the arm's capsules were guarded), its nearer end's ball
    hand = next(c for c in ctl.arm.capsules if c.name == "hand")
    gap = min(ws.hi[0] - ctl.arm.position(q, e)[0] for e in ("hand.a", "hand.b")) - hand.radius
    assert gap == pytest.approx(ctl.cfg.qp.margin, abs=1e-3)
    assert longest == 0
    assert paths.get("recovery", 0) <= 0.01 * ticks, paths
    for why in (ctl.last.why or "",):
        assert "region" not in why


def test_ticks_do_not_depend_on_the_wall_clock(monkeypatch):
    """The same drive twice, the second with a clock that jumps 1 s at every reading (as if the
    machine were loaded beyond any budget): bit-identical commands and paths."""
    import time as _time

    def run():
        ctl = qpsafe.SafetyController(law_config("seated.toml"), mode="qp")
        q = ctl.cfg.start_q.copy()
        out = []
        for k in range(300):
            v = np.array([0.3, -0.1, -0.2]) if k < 200 else np.array([-0.2, 0.0, 0.3])
            qd = ctl.step(q, v, 0.02)
            out.append((qd.tobytes(), ctl.last.path))
            q = q + qd * 0.02
        return out

    calm = run()
    real = _time.perf_counter
    state = {"t": real()}

    def jumpy():
        state["t"] += 1.0
        return state["t"]

    monkeypatch.setattr(_time, "perf_counter", jumpy)
    loaded = run()
    assert sum(a != b for a, b in zip(calm, loaded)) == 0
    assert {p for _, p in calm} >= {"qp"}


def _start_in_band(ctl, rng, lo_depth, hi_depth):
    """A random q with the endpoint inside a keep-out by up to lo_depth, or inside its margin,
    the endpoint in the workspace, no other guarded point inside a region: of the arm's capsules
    (issue 10), only the hand may be inside that keep-out, by up to lo_depth too, and every other
    pair keeps the margin (a start wedged between two fixtures' margins is the gap case, which
    recovery leaves only slowly: docs/qp.md, "Capsules")."""
    arm, cfg = ctl.arm, ctl.cfg
    m = cfg.qp.margin
    pairs = ctl.qp.pair_labels
    for _ in range(200000):
        q = rng.uniform(arm.q_min, arm.q_max)
        p = arm.endpoint(q)
        if not cfg.workspace.contains(p):
            continue
        for box in cfg.keepouts:
            c = box_clearance(p, box.lo, box.hi)
            if -lo_depth <= c < hi_depth * m:
                body = dict(zip(pairs, ctl.qp.clearances(ctl.qp.positions(q))))
                need = {k: (-lo_depth if k == f"hand@{box.name}" else 0.0 if k.endswith(f"@{box.name}") else m)
                        for k in body if not k.startswith("endpoint@")}
                if all(body[k] >= v for k, v in need.items()):
                    return q, box
    raise AssertionError("no start found")


@settings(max_examples=12, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(setup=st.sampled_from(["seated", "lying"]), rate=st.sampled_from([10, 50, 200, 1000, 4000]),
       seed=st.integers(0, 2 ** 32 - 1), engine=st.sampled_from(ENGINES))
def test_commanded_away_gets_clear_by_the_margin(setup, rate, seed, engine):
    """From a start inside a keep-out (up to 3 cm) or its margin, the user commanding the hand
    straight out of the nearest face at 0.1 m/s: clear by the margin within 4 s, never more than
    a few consecutive stop ticks (on the default tick and on the Python tick, the reference)."""
    ctl = _controller(setup, engine)
    rng = np.random.default_rng(seed)
    q0, box = _start_in_band(ctl, rng, 0.03, 1.0)
    v = 0.1 * outward(ctl.arm.endpoint(q0), box.lo, box.hi)
    m = ctl.cfg.qp.margin
    q, paths, longest, ticks = drive(ctl, q0, lambda t: v, rate, 4.0,
                                     until=lambda q: box_clearance(ctl.arm.endpoint(q), box.lo, box.hi) >= m)
    assert longest <= 3, (paths, ctl.last.why)
    assert box_clearance(ctl.arm.endpoint(q), box.lo, box.hi) >= m, (paths, ctl.last.why)


@pytest.mark.parametrize("rate, seconds", [(10, 4.0), (50, 4.0), (1000, 0.5)])
def test_every_tick_out_of_the_torso_keeps_its_loop_v_branch(rate, seconds):
    """proofs/Loop.v's hypothesis ``tick`` (the decision tree qp → fallback → recovery → stop) on
    the code's own rows, every tick of the issue's witness (21 mm inside the torso, 0.1 m/s out)
    until 10 ticks in a safe state (the whole arm clear by its margins): recovery by the proven rows (BProven)
    accepts every row with its true d, recovery's weaker rows (BWeak) every healthy row with its
    true d and every violated row with d := m; out past the margin the ticks are BQP. At 1 kHz deep
    inside the box the proven row asks γ(m − d) ≈ 4 mm per 1 ms (4 m/s): infeasible, so the ticks
    there are BWeak — Loop.v's bound then loses up to E per such tick (``weak_count``); there only
    the hypothesis is checked, over 0.5 s."""
    from .test_adversarial_plant import loop_branch

    ctl = qpsafe.SafetyController(law_config("seated.toml"), mode="qp")
    ctl.native = None            # loop_branch reads the Python tick's rows after each step (docs/native.md)
    q, dt, seen, after = Q_IN_TORSO.copy(), 1.0 / rate, {}, 0
    for _ in range(int(seconds * rate)):
        qd = ctl.step(q, np.array([0.0, 0.0, 0.1]), dt)
        b = loop_branch(ctl, qd)
        seen[b] = seen.get(b, 0) + 1
        q = q + qd * dt
        after += b == "BQP"                 # a safe state: every row accepts q̇ = 0
        if after >= 10:
            break
    assert "BStop" not in seen and seen.get("BWeak", 0) + seen.get("BProven", 0) > 0, seen
    if rate <= 50:                          # (at 1 kHz the whole arm takes longer than 0.5 s)
        assert after >= 10, seen
