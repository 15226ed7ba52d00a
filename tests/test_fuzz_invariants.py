"""The fuzz campaign's invariants: the between-tick bound, the limits, the monitor, the tolerance."""

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import qpsafe
from qpsafe.fuzz.case import Case, Segment
from qpsafe.fuzz.invariants import TOLERANCE, Checker, monitor_bypassed, reach_bounds
from qpsafe.fuzz.plant import Tick
from qpsafe.fuzz.replay import run_case

from .conftest import CONFIGS, law_config_file
from .test_fuzz_checker_known_breaches import farthest_arc
from .test_spec_invariants import only as _only

SEATED = CONFIGS / "seated.toml"
TEXT = SEATED.read_text()


@pytest.fixture(scope="module")
def cfg():
    return qpsafe.load_config(SEATED)


@pytest.fixture(scope="module")
def checker(cfg):
    return Checker(cfg, qpsafe.mpl_arm())


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=14, max_size=14), st.sampled_from(["endpoint", "wrist", "elbow"]))
def test_reach_bound_holds_for_every_pose_pair(u, frame):
    """|p(qa) − p(qb)| ≤ Σ R_i |Δq_i|: the bound the between-tick check rests on."""
    arm = qpsafe.mpl_arm()
    qa = arm.q_min + (np.array(u[:7]) + 1) / 2 * (arm.q_max - arm.q_min)
    qb = arm.q_min + (np.array(u[7:]) + 1) / 2 * (arm.q_max - arm.q_min)
    R = reach_bounds(arm, arm.named[frame])
    gap = np.linalg.norm(arm.position(qa, frame) - arm.position(qb, frame))
    assert gap <= R @ np.abs(qa - qb) + 1e-12


def test_reach_bound_is_tight_enough_to_be_useful():
    arm = qpsafe.mpl_arm()
    R = reach_bounds(arm, arm.named["endpoint"])
    assert 0.6 < R[0] < 0.75 and R[6] < 0.11  # shoulder: the whole arm; wrist flexion: the hand


def test_thin_box_between_ticks_is_caught(cfg, arm):
    """A 2 mm plate stepped over in one 10 Hz tick: neither tick is inside it, the path is."""
    p = arm.endpoint(cfg.start_q)
    plate = ("plate", (p[0] + 0.03, p[1] - 0.1, p[2] - 0.1), (p[0] + 0.032, p[1] + 0.1, p[2] + 0.1))
    case = Case(str(SEATED), TEXT, "paper", tuple(cfg.start_q), (Segment(1, "paper", 10.0, v=(1.0, 0, 0)),),
                extra_keepouts=(plate,))
    out = run_case(case)
    assert out.ticks == 1
    tunnel = [v for v in out.violations if v.what == "plate" and v.point == "endpoint"]
    assert tunnel and tunnel[0].tau < 1.0 and tunnel[0].key == "keepout/between-ticks/tunnel"
    assert out.p[-1][0] > p[0] + 0.032  # the tick ended beyond the plate
    # the same tick without the plate breaches nothing
    assert not [v for v in run_case(Case(str(SEATED), TEXT, "paper", tuple(cfg.start_q), case.segments)).violations
                if v.point == "endpoint"]


def _tick(q, q_next, qdot, record=None, mode="paper"):
    return Tick(0, 0.0, 0, mode, q, q_next, q, np.zeros(3), qdot, 0.02, 0.02, record)


def test_joint_limits_and_finite_outputs(cfg, checker):
    q = np.array(cfg.start_q)
    arm = checker.arm
    over = q.copy()
    over[3] = arm.q_max[3] + 1e-6
    kinds = {v.kind for v in checker.check(_tick(q, over, np.zeros(7)))}
    assert "joint-position" in kinds
    fast = np.zeros(7)
    fast[0] = 2.2  # > 120°/s
    assert "joint-velocity" in {v.kind for v in checker.check(_tick(q, q, fast))}
    nan = np.zeros(7)
    nan[2] = np.nan
    assert {v.kind for v in checker.check(_tick(q, q, nan))} == {"non-finite"}
    assert checker.check(_tick(q, q, np.zeros(7))) == []


def test_tolerance_is_one_nanometre_and_applies(cfg, checker):
    """A control point 2 nm inside the workspace's far face is a breach, 0.5 nm is forgiven."""
    assert TOLERANCE == 1e-9
    ws = next(f for f in checker.points[0].fixtures if f.keep_in)
    p = np.array([ws.hi[0] + 2e-9, 0.0, 0.0])
    assert ws.clearance(p) < -TOLERANCE
    assert ws.clearance(np.array([ws.hi[0] + 0.5e-9, 0.0, 0.0])) >= -TOLERANCE


class _Rec:
    def __init__(self, path, why=None, min_slack=0.0):
        self.path, self.why, self.min_slack = path, why, min_slack


def test_monitor_bypass_is_flagged():
    assert monitor_bypassed(_Rec("paper"), "paper") is None
    assert monitor_bypassed(_Rec("qp"), "qp") is None
    assert monitor_bypassed(_Rec("fallback", "linear check"), "qp") is None
    assert monitor_bypassed(_Rec("raw-solver"), "qp")
    assert monitor_bypassed(_Rec("qp", "rejected"), "qp")
    assert monitor_bypassed(_Rec("fallback"), "qp")
    assert monitor_bypassed(_Rec("qp", None, -1e-6), "qp")
    assert monitor_bypassed(_Rec("qp", None, float("nan")), "qp")
    assert monitor_bypassed(_Rec("fallback", "linear check", float("nan")), "qp")
    assert monitor_bypassed(_Rec("stop", "dt", float("nan")), "qp") is None   # a stop has no rows
    assert monitor_bypassed(_Rec("qp"), "paper")


def test_case_json_round_trip(cfg, tmp_path):
    case = Case("configs/seated.toml", TEXT, "paper", tuple(cfg.start_q),
                (Segment(5, "paper", 50.0, v=(0.1, 0, 0), jitter=0.1, seed=3),
                 Segment(3, "paper", 20.0, target=(0.3, 0, 0), gain=2.0, cap=0.5)),
                extra_keepouts=(("thin", (0.3, 0.0, 0.0), (0.31, 0.1, 0.1)),), variation="thin")
    path = tmp_path / "c.json"
    case.save(path)
    back = Case.load(path)
    assert back == case
    a, b = run_case(case), run_case(back)
    np.testing.assert_array_equal(a.p, b.p)  # deterministic, jitter included


def test_case_outside_its_bounds_is_refused(cfg):
    case = Case("configs/seated.toml", TEXT, "paper", tuple(cfg.start_q), (Segment(5, "paper", 2000.0),))
    with pytest.raises(qpsafe.ConfigError, match="rate"):
        Case.from_json(case.to_json())


def test_second_order_bound_is_sound(checker, rng):
    """‖p''‖ ≤ M along any joint-space line, and the chord bound never exceeds the true minimum
    clearance of the segment (dense sampling), for every point and fixture of the seated set-up."""
    arm = checker.arm
    m, d = arm.model, arm.data
    worst_ratio, tight = 0.0, 0
    for _ in range(60):
        qa = rng.uniform(arm.q_min, arm.q_max)
        dq = rng.normal(size=arm.nq) * rng.choice([0.01, 0.1, 0.5])
        a = np.abs(dq)
        ts = np.linspace(0.0, 1.0, 401)
        for ci, cp in enumerate(checker.points):
            P = []
            for t in ts:
                pin.forwardKinematics(m, d, qa + t * dq)
                P.append(pin.updateFramePlacement(m, d, cp.frame).translation.copy())
            P = np.array(P)
            M = float(a @ checker._curv[ci] @ a)
            h = ts[1] - ts[0]
            second = np.linalg.norm(P[2:] - 2 * P[1:-1] + P[:-2], axis=1) / h ** 2
            assert second.max() <= M * (1 + 1e-6) + 1e-12
            worst_ratio = max(worst_ratio, second.max() / M if M > 0 else 0.0)
            for fx in cp.fixtures:
                bound = fx.face_bound(np.minimum(fx.faces(P[0]), fx.faces(P[-1])) - M / 8.0) - cp.radius
                true_min = min(float(fx.clearance(p)) for p in P) - cp.radius
                assert bound <= true_min + 1e-12, (cp.name, fx.name, bound, true_min)
                tight += bound > true_min - 0.1 * abs(true_min) - 1e-6
    assert worst_ratio > 0.05 and tight > 0          # the bounds are not vacuous


FALSE_ALARMS = sorted((Path(__file__).parent / "corpus" / "false-alarms").glob("*.json"))
# The paper-mode ones: their paths depend on the published law alone, so each still grazes its face.
# (qp-seated-keepout-grazing's graze belonged to an earlier QP recovery; with the whole-arm layout
# that case takes another path — no graze left at its tick — and its 460 ticks from a start inside
# several margins cost about a second each in recovery on a loaded 2-core machine, 540 s for a test
# that no longer tests its graze. The file stays as the record of what the checker once reported.)
PAPER_FALSE_ALARMS = [p for p in FALSE_ALARMS if Case.load(p).mode == "paper"]


@pytest.mark.parametrize("path", PAPER_FALSE_ALARMS, ids=[p.stem for p in PAPER_FALSE_ALARMS])
def test_checker_false_alarms_stay_settled(path):
    """Cases that an earlier checker reported as between-ticks breaches after running out of
    bisections on a path grazing a face: dense sampling of the true path at the reported tick shows
    it clear, and the checker now proves it so (no violation of that pair on that tick)."""
    case = Case.load(path)
    b = case.breach
    from qpsafe.fuzz.plant import make_plant

    # one run of the closed loop, checked tick by tick as run_case does, up to the reported tick
    plant = make_plant(case)
    ck = Checker(plant.cfg, plant.arm)
    ck.allow_start(plant.q)
    pair = next(k for k, (i, j) in enumerate(ck._pairs)
                if ck.points[i].name == b["point"] and ck.points[i].fixtures[j].name == b["what"])
    reached = False
    for s, seg in enumerate(case.segments):
        for tick in plant.run(seg, s):
            found = [v for v in ck.check(tick) if v.point == b["point"] and v.what == b["what"]]
            if tick.k == b["tick"]:
                ts = np.linspace(0.0, 1.0, 4001)
                c = [ck.pair_clearances(tick.q + t * (tick.q_next - tick.q))[pair] for t in ts]
                assert min(c) > 0.0, min(c)             # truly clear (as sampled)
                assert found == [], [v.to_json() for v in found]
                reached = True
                break
        if reached:
            break
    assert reached


def test_an_exhausted_bisection_budget_is_reported_as_unproven(monkeypatch):
    """When the budget runs out before a path is settled, the finding is kept (conservative) but
    named between-ticks/unproven, never arc or tunnel: no sample inside was found."""
    import qpsafe.fuzz.invariants as inv

    monkeypatch.setattr(inv, "MAX_BISECTIONS", 0)
    # the paper-mode false alarms: their paths depend on the published law alone (the QP one's
    # graze belonged to an earlier QP recovery, which now takes another path)
    for path in FALSE_ALARMS:
        case = Case.load(path)
        if case.mode != "paper":
            continue
        b = case.breach
        found = [v for v in run_case(case).violations if v.tick == b["tick"] and v.what == b["what"]
                 and v.point == b["point"]]
        assert found and all(v.key.endswith("between-ticks/unproven") and v.detail["unproven"]
                             for v in found), (path.name, [v.key for v in found])


def _closed_loop_ticks(setup: str | Path, mode: str, per: int):
    """The fuzz bench's fixed cases (aim, slide, dash at every fixture) run through the plant."""
    from qpsafe.fuzz.bench import bench_cases
    from qpsafe.fuzz.plant import make_plant

    for case in bench_cases(str(CONFIGS / setup), mode, per):
        plant = make_plant(case)
        yield plant, [t for i, seg in enumerate(case.segments) for t in plant.run(seg, i)]


def _same_state(a: Checker, b: Checker) -> bool:
    return (a.least_body == b.least_body and a.bisections == b.bisections and a.unproven == b.unproven
            and all(np.array_equal(x, y) for x, y in zip(a._prev, b._prev)))


@pytest.mark.parametrize("setup, mode", [("seated.toml", "paper"), ("seated.toml", "qp"), ("lying.toml", "paper"),
                                         ("lying.toml", "qp")])
def test_check_many_is_check_tick_by_tick(setup, mode):
    """Checker.check_many (the campaigns' and the bench's: a vectorised screen, then check() on the
    ticks it cannot clear) finds what check() finds tick by tick — the same violations in the same
    order, their amounts and classes to the bit (JSON), the same least_body, bisection counts and
    state after — in paper mode (breaches on most fixtures) and QP mode (none); with ``first`` only
    the first violating tick, the checker then as check() leaves it there; in chunks of a run (the
    state carried from one call to the next) as in one call."""
    import json

    violating = 0
    for plant, ticks in _closed_loop_ticks(setup, mode, 1000):
        ref, many, chunks, once = (Checker(plant.cfg, plant.arm) for _ in range(4))
        want = [(i, found) for i, t in enumerate(ticks) if (found := ref.check(t))]
        got = many.check_many(ticks)
        assert json.dumps([(i, [v.to_json() for v in f]) for i, f in got], default=str) == \
            json.dumps([(i, [v.to_json() for v in f]) for i, f in want], default=str)
        assert _same_state(ref, many)
        parts = []
        for k in range(0, len(ticks), 37):
            parts += [(k + i, [v.to_json() for v in f]) for i, f in chunks.check_many(ticks[k:k + 37])]
        assert parts == [(i, [v.to_json() for v in f]) for i, f in want] and _same_state(ref, chunks)
        violating += len(want)
        first = once.check_many(ticks, first=True)
        if want:
            head = Checker(plant.cfg, plant.arm)
            for t in ticks[:want[0][0] + 1]:
                head.check(t)
            assert len(first) == 1 and first[0][0] == want[0][0] and _same_state(head, once)
        else:
            assert first == []
    assert (violating > 0) == (mode == "paper")


def test_check_many_on_ticks_that_do_not_chain_checks_them_one_by_one(cfg):
    """A list whose ticks are not one chain (a tick's q not the one before's q_next) is checked
    tick by tick: each tick against its own start, as check() does."""
    arm = qpsafe.mpl_arm()
    q0 = np.array(arm.home, float)
    far = q0.copy()
    far[0] += 0.5
    rec = None

    def tick(qa, qb, k):
        return Tick(k, 0.0, 0, "qp", qa, qb, qa, np.zeros(3), (qb - qa) / 0.02, 0.02, 0.02, rec)

    ticks = [tick(q0, q0, 0), tick(far, far, 1)]
    a, b = Checker(cfg, arm), Checker(cfg, arm)
    want = [(i, f) for i, t in enumerate(ticks) if (f := a.check(t))]
    got = b.check_many(ticks)
    assert [(i, [v.to_json() for v in f]) for i, f in got] == [(i, [v.to_json() for v in f]) for i, f in want]
    assert _same_state(a, b)


def test_check_many_hands_check_only_the_ticks_its_screen_cannot_clear(monkeypatch, tmp_path):
    """The screen is what makes check_many fast: on QP mode's closed loop (no violation) it clears
    most ticks itself (about four in five on the seated bench cases without [sensing]: the rest ride
    a capsule margin at speed, where check() bisects; with the shipped [sensing] the grown capsules
    keep the real ones so far off that it clears them all), a run far from every fixture entirely;
    an empty run is nothing, the state unchanged."""
    calls = []
    orig = Checker.check

    def counted(self, tick, after=None):
        calls.append(tick.k)
        return orig(self, tick, after)

    monkeypatch.setattr(Checker, "check", counted)
    total = 0
    for plant, ticks in _closed_loop_ticks(law_config_file(tmp_path, "seated.toml"), "qp", 1000):
        c = Checker(plant.cfg, plant.arm)
        assert c.check_many(ticks) == []
        total += len(ticks)
    assert 0 < len(calls) < 0.4 * total, (len(calls), total)
    cfg = qpsafe.load_config(SEATED)
    arm = qpsafe.mpl_arm()
    q = np.array(cfg.start_q if cfg.start_q is not None else arm.home, float)
    still = [Tick(k, 0.02 * k, 0, "paper", q, q, q, np.zeros(3), np.zeros(arm.nq), 0.02, 0.02, None)
             for k in range(20)]
    c = Checker(cfg, arm)
    assert not c.start_violations(q)
    del calls[:]
    assert c.check_many(still) == [] and calls == []
    before = (c._prev, dict(c.least_body))
    assert c.check_many([]) == [] and (c._prev, c.least_body) == before


def _chain(qs, mode="paper", dt=0.02):
    return [Tick(k, dt * k, 0, mode, np.asarray(a, float), np.asarray(b, float), np.asarray(a, float), np.zeros(3),
                 (np.asarray(b, float) - np.asarray(a, float)) / dt, dt, dt, None)
            for k, (a, b) in enumerate(zip(qs, qs[1:]))]


def _per_tick(checker, ticks, first=False):
    out = []
    for i, t in enumerate(ticks):
        found = checker.check(t)
        if found:
            out.append((i, [v.to_json() for v in found]))
            if first:
                break
    return out


def test_check_many_counts_the_least_body_clearance_up_to_the_first_breach(cfg):
    """The least body clearance at a clean tick's end just before the first breaching tick counts
    (first=True: the ticks up to and including the breach, as check() tick by tick)."""
    from qpsafe.fixtures import Box

    arm = qpsafe.mpl_arm()
    q0 = np.array(cfg.start_q, float)
    q1 = q0.copy()
    q1[3] += 0.02
    tip = arm.position(q1, "hand.b")
    box = Box("near", tip + np.array([0.06, -0.05, -0.05]), tip + np.array([0.2, 0.05, 0.05]))
    q2 = q0.copy()
    q2[3] -= 0.3                                    # away from the box ...
    q2[6] = arm.q_max[6] + 1e-3                     # ... and past joint 7's range
    c = _only(cfg, box)
    ticks = _chain([q0, q1, q2])
    ref, many = Checker(c, arm), Checker(c, arm)
    want = _per_tick(ref, ticks, first=True)
    got = [(i, [v.to_json() for v in f]) for i, f in many.check_many(ticks, first=True)]
    assert want == got and [i for i, _ in got] == [1]
    assert ref.least_body == many.least_body
    assert many.least_body["hand"] < float(Checker(c, arm).body_bounds(q2)[0].min())   # the least: q1's


def test_check_many_with_no_body_pair_and_with_a_zoom(cfg):
    """Every capsule pair exempted (no body pair at all), a checker that zooms below 5 cm, and a
    start with the fingertips inside a box (allow_start: that pair held to its start depth): the
    same findings, least_body and state as check() tick by tick."""
    from qpsafe.fixtures import Box

    arm = qpsafe.mpl_arm()
    q0 = np.array(cfg.start_q, float)
    qs = [q0 + np.array([0.0, 0.0, 0.0, 0.01 * k, 0.0, 0.0, 0.0]) for k in range(8)]
    tip = arm.position(qs[4], "hand.b")
    box = Box("near", tip + np.array([0.01, -0.05, -0.05]), tip + np.array([0.2, 0.05, 0.05]))
    ticks = _chain(qs)
    none = _only(cfg, box, exempt=[(cap.name, f) for cap in arm.capsules for f in ("near", cfg.workspace.name)])
    inside = Box("inside", tip - 0.03, tip + 0.03)          # the fingertips in it from the start ...
    out = _chain([q0 - np.array([0.0, 0.0, 0.0, 0.04 * k, 0.0, 0.0, 0.0]) for k in range(8)], dt=0.05)  # ... leaving
    for c, zoom, run in ((none, 0.0, ticks), (_only(cfg, box), 0.05, ticks), (_only(cfg, inside), 0.0, out)):
        ref, many = Checker(c, arm, zoom_below=zoom), Checker(c, arm, zoom_below=zoom)
        assert (len(ref.body) == 0) == (c is none)
        if run is out:                                     # a start's depth held (allow_start: floor < 0)
            assert ref.allow_start(run[0].q) and many.allow_start(run[0].q) and (many.body_floor < 0).any()
            fl = many.body_floor.min()
            assert fl < float(ref.body_bounds(run[-1].q_next)[0].min()) < -fl   # out of its start depth
        want = _per_tick(ref, run)
        got = [(i, [v.to_json() for v in f]) for i, f in many.check_many(run)]
        assert want == got and ref.least_body == many.least_body
        assert all(np.array_equal(x, y) and x.shape == y.shape for x, y in zip(ref._prev, many._prev))


def test_check_many_sees_a_capsule_dip_no_point_is_near(cfg):
    """The elbow's capsules dip into a box at the middle of a shoulder arc, both tick ends clear, the
    hand folded back far from it: only the body pairs' path bound sees it, and check_many reports
    what check() reports."""
    from qpsafe.fixtures import Box

    arm = qpsafe.mpl_arm()
    qa, qm, qb = farthest_arc(arm, 0.5, "upper_arm.b", (40.0, 0, 20, 120, 0, 0, 0))
    elbow = arm.position(qm, "upper_arm.b")
    r = max(cap.radius for cap in arm.capsules if cap.name in ("upper_arm", "forearm"))
    lo = np.array([elbow[0] + r - 1e-3, elbow[1] - 0.01, elbow[2] - 0.05])
    box = Box("bump", lo, lo + np.array([0.1, 0.02, 0.1]))
    c = _only(cfg, box)
    ref, many = Checker(c, arm), Checker(c, arm)
    assert ref.pair_clearances(qm).min() > 0.1                    # the endpoint is far from the box
    t = _chain([qa, qb], dt=0.5)                                  # (1 rad/s: within joint 1's limit)
    want = _per_tick(ref, t)
    assert want and {v["class"] for v in want[0][1]} == {"keepout/body/between-ticks"}
    assert [(i, [v.to_json() for v in f]) for i, f in many.check_many(t)] == want
