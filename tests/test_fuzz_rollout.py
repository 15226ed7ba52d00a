"""The compiled closed loop of the fuzz campaigns (qpsafe/fuzz/rollout.py) and the checker's compiled
helpers (native/check.cpp): the same ticks, records and findings as the Python plant and checker,
bit for bit; every way a tick is handed back to the Python plant; the Python paths when the
extension is off."""

from __future__ import annotations

import dataclasses
import logging
import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from qpsafe import native
from qpsafe.controller import TickRecord
from qpsafe.fuzz.bench import bench_cases
from qpsafe.fuzz.case import Case, Segment
from qpsafe.fuzz.invariants import Checker, segment_minimum, segment_minimum_numpy
from qpsafe.fuzz.plant import TickList, make_plant
from qpsafe.fuzz.rollout import Batch, Rollout
from qpsafe.fuzz.strategies import RATES

from .conftest import CONFIGS
from .test_native import needs_native

CORPUS = Path(__file__).parent / "corpus"
RECORD = [f.name for f in dataclasses.fields(TickRecord) if f.name != "solve_seconds"]   # (a measurement)
TICK = ("k", "t", "segment", "mode", "q", "q_next", "q_measured", "v_des", "qdot", "dt", "hold")


def same(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def differences(case: Case, size: int = 32) -> tuple[int, int, list[str], bool]:
    """(ticks, ticks the Python plant ran inside the chunks, differences, whether a chunk was
    compiled): ``case`` through Plant.run (the reference) and through Plant.chunks, field by field."""
    a, b = make_plant(case), make_plant(case)
    ticks, python, diffs, compiled = 0, 0, [], False
    for p in (a, b):
        if p.ctl.native is not None:
            p.ctl.native._t.set_profile(True)        # counts the C++ tick's calls (ST_TICK)
    for i, seg in enumerate(case.segments):
        ref = list(a.run(seg, i))
        got = []
        for chunk in b.chunks(seg, i, size):
            compiled = compiled or isinstance(chunk, Batch)
            python += len(getattr(chunk, "python", {}))
            got += [chunk.tick(j) for j in range(len(chunk))]
        assert len(got) == len(ref) == seg.ticks
        for r, g in zip(ref, got):
            ticks += 1
            diffs += [f"tick {r.k}: {f}" for f in TICK if not same(getattr(r, f), getattr(g, f))]
            diffs += [f"tick {r.k}: record.{f}" for f in RECORD if not same(getattr(r.record, f), getattr(g.record, f))]
        assert np.array_equal(a.q, b.q) and a.k == b.k and a.t == b.t
        assert same(a.ctl.last.qdot, b.ctl.last.qdot) and a.ctl.last.path == b.ctl.last.path
    na, nb = a.ctl.native, b.ctl.native
    if na is not None:       # the engines' counters and the C++ tick's calls: each tick run once, as in Plant.run
        assert (na.ticks, na.delegated) == (nb.ticks, nb.delegated)
        assert na._t.profile()[0][1] == nb._t.profile()[0][1]
    return ticks, python, diffs, compiled


@needs_native
@pytest.mark.parametrize("mode", ["qp", "paper"])
@pytest.mark.parametrize("setup", ["seated", "lying"])
def test_compiled_closed_loop_gives_the_python_plants_ticks(setup, mode):
    """The bench's cases (aim, slide, dash at every fixture): every tick and record bit for bit."""
    ticks, python, diffs, compiled = 0, 0, [], False
    for case in bench_cases(str(CONFIGS / f"{setup}.toml"), mode, 600):
        t, p, d, c = differences(case)
        ticks, python, diffs, compiled = ticks + t, python + p, diffs + d, compiled or c
    assert compiled and ticks >= 500
    assert diffs == []


@needs_native
@pytest.mark.parametrize("mode", ["qp", "paper"])
def test_every_disturbance_of_the_plant_runs_compiled_as_in_python(mode):
    """Jitter (a dt told to the controller), hold error (the arm moving longer or shorter than
    told: the draw w), tracking and percept noise at and above a campaign's bounds, odd chunk sizes."""
    for case in bench_cases(str(CONFIGS / "lying.toml"), mode, 240):
        segs = tuple(dataclasses.replace(s, jitter=0.2, hold_error=0.3, tracking=0.05, noise=1e-3, seed=9 + j)
                     for j, s in enumerate(case.segments))
        ticks, python, diffs, compiled = differences(dataclasses.replace(case, segments=segs), size=13)
        assert compiled and diffs == []


@needs_native
def test_a_dt_the_controller_refuses_is_refused_as_it_does():
    """A jitter of 1.5 makes some dt ≤ 0: the controller raises ValueError on it (a refused call),
    so the compiled loop hands that tick to the Python plant, which raises the same."""
    case = bench_cases(str(CONFIGS / "seated.toml"), "qp", 40)[0]
    seg = Segment(20, "qp", 50.0, v=(0.05, 0.0, 0.0), jitter=1.5, seed=3)
    with pytest.raises(ValueError, match="dt must be"):
        list(make_plant(case).run(seg, 0))
    plant = make_plant(case)
    with pytest.raises(ValueError, match="dt must be"):
        for _ in plant.chunks(seg, 0, 32):
            pass


@needs_native
def test_a_batch_flags_exactly_the_records_that_show_a_violation():
    """Batch.bad() is record_shows_violation of each tick's record: planted in a compiled chunk's
    arrays — a broken min slack, a fallback without a why, a non-finite V_cmd — and in a Python
    tick's record (a bypassed monitor)."""
    from qpsafe.fuzz.invariants import record_shows_violation

    case = bench_cases(str(CONFIGS / "seated.toml"), "qp", 40)[0]
    plant = make_plant(case)
    batch = next(plant.chunks(Segment(12, "qp", 50.0, v=(0.05, 0.0, 0.0)), 0, 12))
    assert isinstance(batch, Batch) and not batch.bad().any()
    n = batch.roll.n
    batch.SC[2, 2] = -1.0                       # a row broken by 1 m
    batch.SC[4, 4], batch.whys[4] = 1.0, ""     # "fallback" with no reason
    batch.OUT[6, n + 3] = np.nan                # V_cmd not finite, no fault
    made = batch.tick(8)                        # a Python tick whose record bypasses the monitor
    batch.python[8] = dataclasses.replace(made, record=dataclasses.replace(made.record, path="recovery", why=None))
    want = [record_shows_violation(batch.tick(i).record, "qp") for i in range(len(batch))]
    assert batch.bad().tolist() == want
    assert [i for i, w in enumerate(want) if w] == [2, 4, 6, 8]


@needs_native
@pytest.mark.parametrize("name, recovery", [("qp-lying-joint-position-qp-overshoot.json", 150),
                                            ("false-alarms/qp-seated-keepout-grazing.json", 100)])
def test_recovery_runs_compiled_as_the_python_plant_runs_it(name, recovery):
    """Corpus cases that go through recovery (inside a margin or a region: the proven rows, the
    retreat, the recovery rows' candidates, the stop): answered inside the compiled chunks (none
    handed to the Python plant, none delegated), the same ticks as Plant.run."""
    case = Case.load(CORPUS / name).with_current_config()
    ticks, python, diffs, compiled = differences(case)
    assert compiled and python == 0
    assert diffs == []
    plant = make_plant(case)
    seen = [t.record for i, seg in enumerate(case.segments) for ch in plant.chunks(seg, i, 32)
            for t in (ch.tick(j) for j in range(len(ch)))]
    rec = [r for r in seen if r.path in ("recovery", "stop") or (r.path == "qp" and r.why)]
    assert len(rec) >= recovery, len(rec)
    assert plant.ctl.native.delegated == 0


@needs_native
def test_recovery_in_the_closed_loop_is_the_python_ticks():
    """The compiled tick against the Python tick (not the rollout against the plant: both of those
    run the C++ tick) over a closed loop that lives in recovery — a joint past its limit, 243 of 262
    ticks recovery: every record's path, why, solver status and iterations identical, the arm within
    1e-12 rad of the Python tick's all along. (On the corpus's seated keep-out grazing case the two
    ProxSuite builds part on a degenerate move-away QP, one "solved", one "infeasible", at tick 6,
    and the loops diverge from there: each answer passes its own monitor.)"""
    case = Case.load(CORPUS / "qp-lying-joint-position-qp-overshoot.json").with_current_config()
    nat, py = make_plant(case), make_plant(case)
    py.ctl.attach_engine(None)
    assert nat.ctl.engine == "native" and py.ctl.engine == "python"
    recovery = 0
    for i, seg in enumerate(case.segments):
        for a, b in zip(nat.run(seg, i), py.run(seg, i)):
            ra, rb = a.record, b.record
            assert (ra.path, ra.why, ra.solver_status, ra.iterations) == (rb.path, rb.why, rb.solver_status,
                                                                          rb.iterations), a.k
            assert np.abs(a.q_next - b.q_next).max() <= 1e-12, a.k
            recovery += ra.path == "recovery"
    assert recovery >= 200 and nat.ctl.native.delegated == 0


@needs_native
@pytest.mark.parametrize("level", [logging.INFO, logging.WARNING])
def test_the_compiled_loop_logs_the_lines_the_controller_logs(caplog, level):
    """A compiled chunk logs, tick by tick, the line the controller's own tick would (qpmode.log_outcome:
    fallbacks and recovery at INFO, stops at WARNING), at whichever level the logger is set to."""
    case = Case.load(CORPUS / "qp-lying-joint-position-qp-overshoot.json").with_current_config()
    # then 5 Hz ticks: a dt above the monitor's range, the stop (REFUSED, logged at WARNING)
    case = dataclasses.replace(case, segments=(*case.segments, Segment(4, "qp", 5.0, v=(0.05, 0.0, 0.0))))
    seen = []
    for chunked in (False, True):
        plant = make_plant(case)
        caplog.clear()
        with caplog.at_level(level, logger="qpsafe"):
            for i, seg in enumerate(case.segments):
                if chunked:
                    for _ in plant.chunks(seg, i, 32):
                        pass
                else:
                    list(plant.run(seg, i))
        seen.append([(r.levelno, r.getMessage()) for r in caplog.records if r.name == "qpsafe"])
    assert seen[0] == seen[1]
    assert seen[0] and all(lv >= level for lv, _ in seen[0])
    assert sum("above the monitor's proven range" in m for _, m in seen[0]) == 4
    if level == logging.INFO:
        assert any("recovery" in m for _, m in seen[0])


@needs_native
def test_paper_mode_hand_backs_run_as_the_python_plant_runs_them():
    """A paper-mode corpus case whose ticks paper mode hands back (a non-finite command): the same ticks."""
    case = Case.load(CORPUS / "paper-seated-joint-position-overshoot.json").with_current_config()
    ticks, python, diffs, compiled = differences(case)
    assert compiled and python >= 1
    assert diffs == []


@needs_native
def test_input_the_controller_refuses_is_its_own_answer():
    """A command above max_input_speed (the controller's bad-input stop), one exactly at it (the
    controller's call, not the C++'s: passed), one a hair below it: the same ticks as the Python plant."""
    case = bench_cases(str(CONFIGS / "seated.toml"), "qp", 40)[0]
    segs = (Segment(10, "qp", 50.0, v=(6.0, 0.0, 0.0)),                    # 6 m/s > 5 m/s: stops
            Segment(10, "qp", 50.0, v=(5.0, 0.0, 0.0)),                    # at the limit exactly
            Segment(10, "qp", 50.0, v=(0.0, 0.0, np.nextafter(5.0, 0.0))),  # just below
            Segment(10, "qp", 50.0, v=(0.0, 0.1, 0.0), jitter=0.2, tracking=0.01, noise=2e-4, seed=4))
    case = dataclasses.replace(case, segments=segs)
    ticks, python, diffs, compiled = differences(case)
    assert diffs == []
    assert python >= 30 and ticks == 40          # the first three segments: the Python plant's ticks
    a = make_plant(case)
    recs = [t.record for t in a.run(segs[0], 0)]
    assert all(r.bad_input and r.path == "stop" for r in recs)


@needs_native
def test_the_compiled_loop_is_used_only_where_the_tick_is_compiled(monkeypatch):
    case = bench_cases(str(CONFIGS / "seated.toml"), "qp", 40)[0]
    plant = make_plant(case)
    assert isinstance(Rollout.of(plant), Rollout)
    plant.ctl.attach_engine(None)
    assert Rollout.of(plant) is None
    plant = make_plant(case)
    plant.ctl.qp.damping = plant.ctl.qp.damping         # a QPMode changed after start-up: not intact
    plant.ctl.qp.extra = 1
    assert Rollout.of(plant) is None


def test_without_the_extension_the_chunks_are_the_python_plants(monkeypatch):
    """QPSAFE_NATIVE=0: no compiled loop, FK or segment kernel; the chunks are Plant.tick's ticks."""
    monkeypatch.setenv("QPSAFE_NATIVE", "0")
    assert native.frame_positions(make_plant(bench_cases(str(CONFIGS / "seated.toml"), "qp", 40)[0]).arm.model,
                                  [1]) is None
    assert native.segment_minimum_kernel() is None
    case = bench_cases(str(CONFIGS / "seated.toml"), "qp", 200)[0]
    a, b = make_plant(case), make_plant(case)
    for i, seg in enumerate(case.segments):
        ref = list(a.run(seg, i))
        chunks = list(b.chunks(seg, i, 7))
        assert all(isinstance(c, TickList) for c in chunks)
        got = [c.tick(j) for c in chunks for j in range(len(c))]
        assert [t.k for t in got] == [t.k for t in ref]
        assert all(np.array_equal(r.q_next, g.q_next) for r, g in zip(ref, got))


@needs_native
def test_compiled_segment_minimum_is_the_numpys_bit_for_bit():
    rng = np.random.default_rng(11)
    P = 4000
    a = rng.uniform(-0.5, 0.5, (P, 3))
    b = a + rng.uniform(-0.3, 0.3, (P, 3)) * rng.choice([0.0, 1e-9, 1.0], (P, 1))
    c = rng.uniform(-0.3, 0.3, (P, 3))
    h = rng.uniform(0.0, 0.2, (P, 3))
    lo, hi = c - h, c + h
    refine = rng.choice([-np.inf, 0.0, 0.05, np.inf], P)
    got = segment_minimum(a, b, lo, hi, refine)
    ref = segment_minimum_numpy(a, b, lo, hi, refine)
    assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])
    assert (refine == np.inf).any() and (got[0] < 0).any() and (got[0] > 0).any()
    one = segment_minimum(a[:5], b[:5], lo[0], hi[0], 0.05)       # one box and one refine, broadcast
    ref1 = segment_minimum_numpy(a[:5], b[:5], np.tile(lo[0], (5, 1)), np.tile(hi[0], (5, 1)), np.full(5, 0.05))
    assert np.array_equal(one[0], ref1[0]) and np.array_equal(one[1], ref1[1])


@needs_native
def test_compiled_frame_positions_are_pinocchios_bit_for_bit():
    case = bench_cases(str(CONFIGS / "lying.toml"), "qp", 40)[0]
    plant = make_plant(case)
    chk = Checker(plant.cfg, plant.arm)
    assert chk._fk_many is not None
    arm = plant.arm
    Q = arm.q_min + np.random.default_rng(2).uniform(0, 1, (300, arm.nq)) * (arm.q_max - arm.q_min)
    X = chk.positions_many(Q)
    frames = chk._frames + chk._body_frames
    for i in range(len(Q)):
        pin.forwardKinematics(arm.model, arm.data, Q[i])
        ref = np.array([pin.updateFramePlacement(arm.model, arm.data, f).translation for f in frames])
        assert np.array_equal(X[i], ref)


@needs_native
@pytest.mark.parametrize("name", ["paper-seated-50hz-keepout-body-forearm.json", "paper-lying-keepout-pushed.json",
                                  "paper-seated-joint-position-overshoot.json"])
def test_checking_a_compiled_chunk_finds_what_checking_its_ticks_finds(name):
    """check_many on a Batch (the screen on its arrays, ticks made on demand) and on the list of
    the same ticks: the same findings in the same ticks, the same least body clearances."""
    case = Case.load(CORPUS / name).with_current_config()
    plant = make_plant(case)
    one, two = Checker(plant.cfg, plant.arm), Checker(plant.cfg, plant.arm)
    found = 0
    for i, seg in enumerate(case.segments):
        for chunk in plant.chunks(seg, i, 32):
            assert isinstance(chunk, Batch)
            h1 = one.check_many(chunk)
            h2 = two.check_many([chunk.tick(j) for j in range(len(chunk))])
            assert [(k, [v.to_json() for v in vs]) for k, vs in h1] == [(k, [v.to_json() for v in vs]) for k, vs in h2]
            found += len(h1)
    assert found > 0
    assert one.least_body == two.least_body


@needs_native
def test_fuzz_bench_reports_the_compiled_loop(capsys):
    """qpsafe fuzz-bench's closed-loop figures: the loop as campaigns run it (compiled here), the
    Python plant's and the step's, over the same ticks; its table prints them."""
    from qpsafe.fuzz.bench import closed_loop_rate, print_bench

    r = closed_loop_rate(str(CONFIGS / "seated.toml"), "qp", 80)
    assert r.compiled and r.ticks >= 60 and min(r.loop, r.python_plant, r.step) > 0
    print_bench({"rates": {("seated", "qp"): r}, "first": {}, "budget": 1.0})
    out = capsys.readouterr().out
    assert "compiled" in out and f"{r.loop:.0f}" in out


_vec = st.tuples(*[st.floats(-1.2, 1.2)] * 3)


@needs_native
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(setup=st.sampled_from(["seated", "lying"]), mode=st.sampled_from(["qp", "paper"]),
       rate=st.sampled_from(RATES), v=_vec, aim=st.booleans(), target=_vec, gain=st.floats(0.0, 10.0),
       cap=st.one_of(st.just(0.0), st.floats(0.01, 2.0)), jitter=st.floats(0.0, 0.2),
       hold_error=st.floats(0.0, 0.3), tracking=st.floats(0.0, 0.05), noise=st.floats(0.0, 1e-3),
       ticks=st.integers(1, 70), size=st.integers(1, 40), seed=st.integers(0, 2**16))
def test_any_segment_runs_compiled_as_in_python(setup, mode, rate, v, aim, target, gain, cap, jitter, hold_error,
                                                tracking, noise, ticks, size, seed):
    """A property over the segments a campaign draws (and beyond: hold error, any chunk size): the
    compiled loop's ticks, records and counters are the Python plant's, bit for bit."""
    case = bench_cases(str(CONFIGS / f"{setup}.toml"), mode, 40)[0]
    seg = Segment(ticks, mode, rate, v=v, target=target if aim else None, gain=gain, cap=cap, jitter=jitter,
                  hold_error=hold_error, tracking=tracking, noise=noise, seed=seed)
    n, python, diffs, compiled = differences(dataclasses.replace(case, segments=(seg,)), size=size)
    assert compiled and n == ticks
    assert diffs == []
