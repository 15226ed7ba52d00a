"""The compiled QP tick (qpsafe._native, docs/native.md) against the Python tick, its reference.

Rows, kinematics and clearances bit for bit, the monitor's verdicts identical, paths and whys
identical and commands within 1e-12 on random, fuzz-corpus and closed-loop states of both shipped
set-ups; the C++ row check is row_holds (the proven order, the same constants); the engine choice
([qp] engine, QPSAFE_NATIVE=0) and the optional build (QPSAFE_NATIVE_BUILD=0).

The extension must be built here (make test builds it): these tests fail when it is missing,
unless QPSAFE_NATIVE=0 says this run is the Python-only one (CI's second pass).
"""

from __future__ import annotations

import math
import os
import random
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from qpsafe import native
from qpsafe.config import load_config, parse_config
from qpsafe.controller import SafetyController
from qpsafe.errors import ConfigError
from qpsafe.monitor import CONSTANTS as C
from qpsafe.monitor import row_holds

from .conftest import law_config, law_config_file

ROOT = Path(__file__).resolve().parent.parent
PYTHON_ONLY = os.environ.get("QPSAFE_NATIVE", "") == "0"


def needs_native(fn):
    """A test of the compiled tick itself: marked ``native`` (CI's Python-only pass deselects them with
    ``-m "not native"``: they ran in the first pass) and, in a manual QPSAFE_NATIVE=0 run, skipped."""
    return pytest.mark.native(pytest.mark.skipif(PYTHON_ONLY, reason="QPSAFE_NATIVE=0: the Python-only pass")(fn))


@needs_native
def test_the_extension_is_built():
    assert native.available(), native.why_unavailable()


def test_corpus_inputs_are_empty_without_a_checkout(monkeypatch, tmp_path):
    """An installed wheel has no tests/corpus: the differential test then runs without corpus inputs
    (counted as corpus_ticks = 0) instead of reaching for a checkout that is not there."""
    monkeypatch.setattr(native, "__file__", str(tmp_path / "qpsafe" / "native.py"))
    assert native.corpus_inputs("seated", 10) == []


@needs_native
@pytest.mark.parametrize("setup", ["seated", "lying"])
def test_native_tick_matches_the_python_tick(setup, tmp_path):
    """On the law's set-up (law_config: the arm file's element sizes), 900 ticks at seed 3 (random
    states, corpus cases, closed-loop drives): every tick natively, recovery and the stops included;
    rows, kinematics, clearances and verdicts bit for bit; path, why, solver status and iterations
    identical; commands to 1e-10 (most to 1e-12)."""
    c = native.diff(str(law_config_file(tmp_path, setup)), ticks=900, seed=3)
    t = c["ticks"]
    assert t == 900 and c["corpus_ticks"] > 0         # the checkout's fuzz corpus is among the inputs
    assert c["bad"] == []
    assert c["rows_equal"] == c["kinematics_equal"] == c["clearances_equal"] == t
    assert c["verdicts_equal"] == c["verdicts"] > t
    k = c["compared"]
    assert c["paths_equal"] == c["why_equal"] == k >= t - 5
    # every outcome's solver status and iterations (recovery's: its candidate's own solve): both
    # engines solved the same problems in the same order
    assert c["status_equal"] == c["iterations_equal"] == k
    # commands (but where neither solver solved, counted apart: both go on from an unconverged
    # answer the two builds round differently)
    solved = k - c["both_unsolved"]
    assert c["commands_within_loose"] == solved and c["both_unsolved"] <= 5
    assert c["commands_within"] >= 0.95 * solved and c["max_command_diff"] <= native.CMD_LOOSE
    assert c["solver_disagreements"] == t - k
    # the comparison covers what matters: both paths of a safe state natively, constrained ticks
    assert c["fallbacks_equal"] == c["fallbacks"] > t // 3          # the fallback, on injected commands
    assert c["paths"].get("qp", 0) > t // 3
    # unsafe states: recovery natively, its path check from the true clearances bit for bit, every
    # branch of its decision tree among the ticks compared (the weak rows' candidates: two or more)
    assert c["recovery_native"] > 0 and c["delegated"] == 0
    assert c["recovery_checks_equal"] == c["recovery_checks"] > 0
    b = c["branches"]
    assert {"proven rows, inside a margin", "proven rows, inside a region", "no recovery command passed",
            "dt above the range"} <= set(b), b
    weak = ("barrier QP", "linearisation-ask QP", "push away", "move-away QP")   # QPMode._recovery_candidates
    assert sum(b.get(k, 0) > 0 for k in weak) >= 2, b


@needs_native
def test_native_recovery_takes_the_proven_row_retreat_as_the_python_tick_does(tmp_path):
    """The proven-row retreat (the barrier QP's answer fails the path check from the true clearances,
    the slowest command under the same rows passes), natively: random states of seed 4 (one of them
    takes it on the seated set-up), every outcome the reference's, why included; a dt below dt_min in
    an unsafe state (the refusal) is test_recovery_and_its_refusals_run_natively's."""
    c = native.diff(str(law_config_file(tmp_path, "seated")), ticks=90, seed=4, corpus=False)
    assert c["bad"] == [] and c["delegated"] == 0
    assert c["compared"] == c["paths_equal"] == c["why_equal"] == c["status_equal"] == c["iterations_equal"] == 90
    assert c["commands_within_loose"] == 90 - c["both_unsolved"]
    assert c["branches"].get("proven-row retreat", 0) >= 1, c["branches"]
    assert c["branches"].get("linearisation-ask QP", 0) >= 1, c["branches"]


@needs_native
def test_controller_runs_the_native_tick_by_default_and_records_the_same():
    cfg = law_config("seated")
    nat, py = SafetyController(cfg, mode="qp"), SafetyController(cfg, mode="qp")
    assert isinstance(nat.native, native.NativeQP)
    py.native = None
    q = np.array(nat.arm.home if cfg.start_q is None else cfg.start_q, float)
    target = np.array([0.05, -0.05, -0.30])          # toward the torso and head: constrained ticks
    paths, close = set(), 0
    for _ in range(150):
        p = nat.arm.endpoint(q)
        v = np.clip(2.0 * (target - p), -0.4, 0.4)
        a, b = nat.step(q, v, 0.02), py.step(q, v, 0.02)
        ra, rb = nat.last, py.last
        assert ra.path == rb.path and ra.why == rb.why
        # the diff's tolerance: every command to CMD_LOOSE, nearly all to 1e-12 (two ProxSuite builds)
        assert np.max(np.abs(a - b)) <= native.CMD_LOOSE
        assert np.max(np.abs(ra.v_cmd - rb.v_cmd)) <= native.CMD_LOOSE
        close += bool(np.max(np.abs(a - b)) <= 1e-12)
        assert np.array_equal(ra.p, rb.p) and np.array_equal(ra.distance, rb.distance)
        paths.add(ra.path)
        q = q + 0.02 * b
    assert nat.native.ticks == 150 and close >= 0.95 * 150
    assert "qp" in paths


@needs_native
def test_the_native_record_owns_its_arrays():
    """The record of a native tick takes the tick's fresh arrays read-only (no copies) and copies the
    caller's v_des: neither the caller nor a later tick changes it."""
    ctl = SafetyController(law_config("seated"), mode="qp")
    q = np.array(ctl.arm.home, float)
    v = np.array([0.05, 0.0, 0.0])
    out = ctl.step(q, v, 0.02)
    rec = ctl.last
    assert ctl.native.ticks == 1 and ctl.native.delegated == 0
    keep = {f: getattr(rec, f).copy() for f in ("p", "v_des", "v_cmd", "qdot", "distance")}
    assert not any(getattr(rec, f).flags.writeable for f in keep)
    out[:] = 99.0
    v[:] = 7.0
    ctl.step(q + 0.01, np.array([0.0, 0.1, 0.0]), 0.02)
    for f, a in keep.items():
        assert np.array_equal(getattr(rec, f), a), f


@needs_native
def test_the_native_record_is_the_record_the_fields_make():
    """The native tick's record (the dict taken as it is, no copies) names every TickRecord field
    and equals ``TickRecord(**its fields)``; its distances are the planes' d_e(p) bit for bit, from
    points inside, outside and on every box over random poses (the C++ twin of Planes.distance)."""
    import dataclasses

    from qpsafe.controller import TickRecord

    cfg = law_config("seated")
    ctl = SafetyController(cfg, mode="qp")
    rng = np.random.default_rng(3)
    lo, hi = ctl.arm.q_min, ctl.arm.q_max
    seen = 0
    for _ in range(300):
        q = lo + (hi - lo) * rng.uniform(0.05, 0.95, ctl.arm.nq)
        st = ctl.native.step(q, np.array([0.05, -0.02, 0.01]), 0.02)
        assert not st.delegated            # (recovery too: most random poses are unsafe)
        seen += 1
        assert np.array_equal(st.distance, ctl.planes.distance(st.outcome.p_end))
        assert np.array_equal(st.v_des, [0.05, -0.02, 0.01])
    assert seen == 300
    q = np.array(ctl.arm.home, float)
    before = ctl.native.delegated
    ctl.step(q, np.array([0.05, 0.0, 0.0]), 0.02)
    rec = ctl.last
    assert ctl.native.delegated == before
    assert set(vars(rec)) == {f.name for f in dataclasses.fields(TickRecord)}
    ref = TickRecord(**vars(rec))
    for f in dataclasses.fields(TickRecord):
        a, b = getattr(rec, f.name), getattr(ref, f.name)
        assert (np.array_equal(a, b, equal_nan=a.dtype.kind == "f") if isinstance(a, np.ndarray) else a == b), f.name


@needs_native
def test_the_native_planes_must_be_box_faces():
    """The C++ distances are exact only for axis normals (module comment of set_planes): any other
    normal is refused at set-up, never evaluated differently."""
    nat = SafetyController(law_config("seated"), mode="qp").native
    with pytest.raises(ValueError, match="not an axis"):
        nat._t.set_planes(np.array([[0.6, 0.8, 0.0]]), np.array([0.1]))
    with pytest.raises(ValueError, match="not an axis"):
        nat._t.set_planes(np.array([[0.0, 0.0, 0.0]]), np.array([0.1]))


def _reference_outcome(cfg, q, v, dt=0.02):
    ref = SafetyController(cfg, mode="qp").qp
    pos, jac = ref.arm.kinematics(q, ref.frames)
    return ref.tick(q, v, dt, pos, jac), jac[ref.end_index]


@needs_native
def test_recovery_first_step_runs_natively():
    """Inside a margin (here a joint's: a row rejects q̇ = 0, no joint outside its range) the native
    tick answers recovery's first step itself — the barrier QP under the proven rows and the path
    check from the true clearances — with the reference's outcome."""
    cfg = law_config("seated")
    ctl = SafetyController(cfg, mode="qp")
    q = np.array(ctl.arm.home, float)
    q[-1] = ctl.arm.q_max[-1] - 1e-4              # inside the joint margin, inside the range
    v = np.array([0.02, 0.0, 0.0])
    st = ctl.native.step(q, v, 0.02)
    assert not st.delegated and ctl.native.delegated == 0
    assert not ctl.native.rows_at(q, 0.02)["safe"]
    out, J = _reference_outcome(cfg, q, v)
    assert st.outcome.path == out.path == "qp" and st.outcome.why == out.why is None
    assert np.max(np.abs(st.outcome.qdot - out.qdot)) <= 1e-12
    assert np.abs(st.v_cmd - J @ st.outcome.qdot).max() <= 1e-15    # J(q)·q̇ of the answer


@needs_native
@pytest.mark.parametrize("case", ["outside the range", "far outside the range", "deep", "dt below dt_min",
                                  "dt above the range"])
def test_recovery_and_its_refusals_run_natively(case):
    """Recovery past its first step runs in C++ too (native/tick.cpp ``recovery``): a joint outside
    its range (inside a region: the recovery rows' candidates), an unsafe state at a dt below the
    monitor's dt_min (recovery refused: the stop) and a dt above its range (no rows: the stop) are
    answered without the Python tick, with the reference's outcome, why included."""
    cfg = law_config("seated")
    ctl = SafetyController(cfg, mode="qp")
    q = np.array(ctl.arm.home, float)
    dt = 0.02
    if case == "outside the range":
        q[-1] = ctl.arm.q_max[-1] + 1e-3          # outside the range: inside a region (step 1 takes it)
    elif case == "far outside the range":
        q[-1] = ctl.arm.q_max[-1] + 0.5           # the recovery rows' candidates, no face row violated
    elif case == "deep":
        q[2] = ctl.arm.q_max[2] + 4.5             # a joint row's d clamped up: recovery refused
    elif case == "dt below dt_min":
        q[-1] = ctl.arm.q_max[-1] - 1e-4          # inside the joint margin (unsafe)
        dt = 1e-4
    else:
        dt = 0.3
    v = np.array([0.02, 0.0, 0.0])
    st = ctl.native.step(q, v, dt)
    assert not st.delegated and ctl.native.delegated == 0
    out, J = _reference_outcome(cfg, q, v, dt)
    assert st.outcome.path == out.path and st.outcome.why == out.why, (st.outcome.why, out.why)
    assert out.path == ("recovery" if "outside" in case else "stop")
    if case == "far outside the range":
        assert out.why.endswith("; barrier QP") and "joint 7 upper" in out.why, out.why
    if case == "deep":
        assert "row distance below" in out.why, out.why
    assert st.outcome.status == out.status and st.outcome.iterations == out.iterations
    assert st.outcome.scale == out.scale
    assert np.max(np.abs(st.outcome.qdot - out.qdot)) <= 1e-12
    assert np.abs(st.v_cmd - J @ st.outcome.qdot).max() <= 1e-15    # J(q)·q̇ of the answer


@needs_native
def test_a_joint_space_intent_runs_natively():
    cfg = law_config("lying")
    nat, py = SafetyController(cfg, mode="qp"), SafetyController(cfg, mode="qp")
    py.native = None
    q = np.array(nat.arm.home if cfg.start_q is None else cfg.start_q, float)
    qd = np.linspace(-0.5, 0.5, nat.arm.nq)
    for _ in range(40):
        a, b = nat.step_joint(q, qd, 0.02), py.step_joint(q, qd, 0.02)
        assert nat.last.path == py.last.path and np.max(np.abs(a - b)) <= 1e-12
        q = q + 0.02 * b
    assert nat.native.ticks == 40 and nat.native.delegated == 0


# -- the row check is row_holds --------------------------------------------------------------------

@needs_native
def test_native_row_holds_is_row_holds_bit_for_bit():
    rnd = random.Random(11)
    from qpsafe import _native  # type: ignore[attr-defined]

    cases = 0
    for k in range(20000):
        n = rnd.randint(1, C.max_terms)
        g = [rnd.uniform(-C.g_abs_max, C.g_abs_max) for _ in range(n)]
        q = [rnd.uniform(-C.qdot_abs_max, C.qdot_abs_max) for _ in range(n)]
        dt = rnd.choice([C.dt_min, C.dt_max, rnd.uniform(C.dt_min, C.dt_max)])
        gamma, m = rnd.uniform(C.gamma_min, C.gamma_max), rnd.uniform(C.m_min, C.m_max)
        s = 0.0
        for a, b in zip(g, q):
            s = s + a * b
        d = m + s * dt / gamma + rnd.choice([-1, 0, 1]) * rnd.uniform(0, 4) * C.eps
        for _ in range(rnd.randint(0, 3)):
            d = math.nextafter(d, rnd.choice([-math.inf, math.inf]))
        d = max(-C.d_abs_max, min(C.d_abs_max, d))
        want = row_holds(g, q, dt, d, m, gamma)
        assert _native.row_holds(g, q, dt, d, m, gamma, C.eps) is want
        cases += want
    assert 2000 < cases < 18000           # both verdicts near the boundary


def test_native_row_check_keeps_the_proven_order_and_build_flags():
    """The C++ row_holds is the proven body (s from 0.0, s = s + g_i q̇_i, lhs = s·dt, rhs = γ(d − m),
    lhs ≤ rhs − eps), its per-row twin Tick::lhs the same operations, eps read from the constants
    (no literal in C++), and the build keeps every operation rounded: -ffp-contract=off, no fast-math."""
    src = (ROOT / "native" / "tick.cpp").read_text()
    body = re.search(r"static bool row_holds\(.*?\) \{(.*?)\n\}", src, re.S).group(1)
    lines = [ln.strip() for ln in body.strip().splitlines()]
    assert lines == ["double s = 0.0;", "for (int i = 0; i < n; ++i) s = s + g[i] * qdot[i];",
                     "double lhs = s * dt;", "double rhs = gamma * (d - m);", "return lhs <= rhs - eps;"]
    twin = re.search(r"void lhs\(.*?\) \{(.*?)\n  \}", src, re.S).group(1)
    assert "s = s + G_(r, i) * x[i];" in twin and "L_[r] = s * dt;" in twin and "double s = 0.0;" in twin
    assert "(x[i] + 0.0) * dt" in twin and "(0.0 - x[i]) * dt" in twin
    assert "hm_[r] = h_[r] - c_.eps;" in src and "h_[r] = (D_[r] - M_[r]) * gamma_;" in src
    assert not re.search(r"\b(1e-12|2\.0?\*\*-40|9\.094947017729282e-13)\b.*eps", src)
    cm = (ROOT / "native" / "CMakeLists.txt").read_text()
    assert "-ffp-contract=off" in cm and "-fno-fast-math" in cm
    flags = re.search(r"target_compile_options\(_native PRIVATE (.*?)\)", cm).group(1).split()
    assert flags == ["-O3", "-ffp-contract=off", "-fno-fast-math"] and "-Ofast" not in cm and "-ffast-math" not in cm


# -- the engine choice -------------------------------------------------------------------------------

def test_qpsafe_native_0_forces_the_python_tick(monkeypatch):
    monkeypatch.setenv("QPSAFE_NATIVE", "0")
    ctl = SafetyController(law_config("seated"), mode="qp")
    assert ctl.native is None
    ctl.step(np.array(ctl.arm.home, float), np.array([0.1, 0.0, 0.0]), 0.02)
    assert ctl.last.path in ("qp", "fallback", "recovery", "stop")


def _with_qp_line(line: str):
    p = ROOT / "configs" / "seated.toml"
    text = re.sub(r"^solver = .*$", "", p.read_text(), count=1, flags=re.M)     # the line may set it
    return parse_config(text.replace("[qp]", "[qp]\n" + line, 1), p)


def test_engine_key_is_read_and_checked():
    assert law_config("seated").qp_engine == "auto"
    assert _with_qp_line('engine = "python"').qp_engine == "python"
    cfg = _with_qp_line('engine = "python"')
    assert SafetyController(cfg, mode="qp").native is None
    with pytest.raises(ConfigError, match="engine"):
        _with_qp_line('engine = "fast"')


def test_engine_native_refuses_what_it_cannot_run(monkeypatch):
    monkeypatch.delenv("QPSAFE_NATIVE", raising=False)      # (QPSAFE_NATIVE=0 would override the key)
    cfg = _with_qp_line('engine = "native"\nsolver = "daqp"')
    with pytest.raises(ConfigError, match="qp.engine"):
        SafetyController(cfg, mode="qp")
    auto = _with_qp_line('solver = "daqp"')           # auto: the Python tick, no error
    assert SafetyController(auto, mode="qp").native is None


@needs_native
def test_engine_native_is_the_native_tick():
    ctl = SafetyController(_with_qp_line('engine = "native"'), mode="qp")
    assert isinstance(ctl.native, native.NativeQP)


def test_the_build_without_the_extension_configures_python_only(tmp_path):
    """QPSAFE_NATIVE_BUILD=0: the top-level CMake project installs the package data and no module."""
    env = dict(os.environ, QPSAFE_NATIVE_BUILD="0")
    r = subprocess.run(["cmake", "-S", str(ROOT), "-B", str(tmp_path / "b")], env=env, capture_output=True,
                       text=True, check=True)
    assert "QPSAFE_NATIVE_BUILD=0: the native tick is not built" in r.stdout
    subprocess.run(["cmake", "--install", str(tmp_path / "b"), "--prefix", str(tmp_path / "i")], check=True,
                   capture_output=True)
    got = sorted(p.relative_to(tmp_path / "i").as_posix() for p in (tmp_path / "i").rglob("*") if p.is_file())
    assert "qpsafe/data/constants.toml" in got and "qpsafe/data/configs/seated.toml" in got
    assert not [g for g in got if "_native" in g]


@needs_native
def test_a_changed_qpmode_is_run_by_the_python_tick():
    """Tests inject solvers and faults into ctl.qp: the native tick, built from the original, then
    hands the tick to the Python tick rather than ignore the change."""
    from qpsafe.laws.qp import SolveResult

    ctl = SafetyController(law_config("seated"), mode="qp")
    q = np.array(ctl.arm.home, float)
    ctl.step(q, np.array([0.05, 0.0, 0.0]), 0.02)
    assert ctl.native.delegated == 0
    ctl.qp._solve = lambda *a: SolveResult(np.full(ctl.arm.nq, 2.0), True, "PROXQP_SOLVED", 1, 0.0)
    ctl.step(q, np.array([0.05, 0.0, 0.0]), 0.02)
    assert ctl.native.delegated == 1 and ctl.last.path == "fallback"   # the injected answer, refused
    del ctl.qp._solve
    ctl.qp.damping = 0.01
    ctl.step(q, np.array([0.05, 0.0, 0.0]), 0.02)
    assert ctl.native.delegated == 2


@needs_native
def test_every_qpmode_attribute_is_set_at_start_up():
    """NativeQP._intact counts QPMode's attributes: it relies on __init__ setting every attribute a
    tick uses, so that only a change (a method or builder replaced, an attribute added) alters the
    count. Python ticks down every branch (qp, fallback, recovery inside a region, a stop on a dt
    above the monitor's range) add none, and the native tick stays in charge after them; an added
    attribute, and a row builder replaced, hand the tick to the Python tick."""
    cfg = law_config("seated")
    ctl = SafetyController(cfg, mode="qp")
    before = set(vars(ctl.qp))
    py = ctl.qp
    q0 = np.array(ctl.arm.home, float)
    deep = np.zeros(ctl.arm.nq)
    deep[3] = 1.0                                   # the hand inside the wheelchair box: recovery
    paths = set()
    for q, v, dt in ((q0, np.array([0.05, 0.0, 0.0]), 0.02), (q0, np.array([0.0, 0.0, -2.0]), 0.02),
                     (deep, np.zeros(3), 0.02), (q0, np.zeros(3), 5.0)):
        pos, jac = py.arm.kinematics(q, py.frames)
        paths.add(py.tick(q, v, dt, pos, jac).path)
    assert {"qp", "recovery", "stop"} <= paths, paths
    assert set(vars(ctl.qp)) == before
    ctl.step(q0, np.array([0.05, 0.0, 0.0]), 0.02)
    assert ctl.native.delegated == 0
    ctl.qp.extra = 1                                # an attribute added
    ctl.step(q0, np.array([0.05, 0.0, 0.0]), 0.02)
    assert ctl.native.delegated == 1
    del ctl.qp.extra
    ctl.step(q0, np.array([0.05, 0.0, 0.0]), 0.02)
    assert ctl.native.delegated == 1
    ctl.qp.rows.build = ctl.qp.rows.build           # a row builder replaced on the instance
    ctl.step(q0, np.array([0.05, 0.0, 0.0]), 0.02)
    assert ctl.native.delegated == 2


def test_without_the_extension_auto_is_python_and_native_is_refused(monkeypatch):
    """The extension absent (not built, or failed to build): auto runs the Python tick, engine =
    "native" is a ConfigError naming why."""
    monkeypatch.delenv("QPSAFE_NATIVE", raising=False)
    monkeypatch.setattr(native, "_native", None)
    assert not native.available() and native.why_unavailable()
    ctl = SafetyController(law_config("seated"), mode="qp")
    assert ctl.native is None
    ctl.step(np.array(ctl.arm.home, float), np.array([0.1, 0.0, 0.0]), 0.02)
    assert ctl.last.path == "qp"
    with pytest.raises(ConfigError, match="not available"):
        SafetyController(_with_qp_line('engine = "native"'), mode="qp")


# -- the stage profile and the solver settings ------------------------------------------------------

@needs_native
def test_the_stage_profile_counts_stages_and_changes_no_answer():
    """Tick.set_profile is a measurement only: the same outcomes with it on; each stage counted on the
    ticks that ran it (ProxSuite on the ticks whose status is ProxSuite's); nothing counted when off."""
    from qpsafe.bench import trajectory

    cfg = law_config("seated")
    qs, vs = trajectory(cfg, 120, 0, 0.02)
    on, off = SafetyController(cfg, mode="qp"), SafetyController(cfg, mode="qp")
    on.native._t.set_profile(True)
    prox = 0
    for q, v in zip(qs, vs):
        a, b = on.step(q, v, 0.02), off.step(q, v, 0.02)
        assert np.array_equal(a, b) and on.last.path == off.last.path and on.last.why == off.last.why
        prox += on.last.solver_status.startswith("PROXQP")
    assert on.native.delegated == 0 and prox > 0
    got = {name: calls for name, calls, _ in on.native._t.profile()}
    assert got["tick (C++, all)"] == got["kinematics (FK, J of every frame)"] == len(qs)
    assert got["ProxSuite (prox.cpp)"] == got["of which solve"] == prox
    assert all(ns == 0 for _, _, ns in off.native._t.profile())
    rows = native.stage_profile(cfg, qs[:30], vs[:30], 0.02)
    assert rows[0].calls == 30 and rows[3].name.strip() == "C++ tick" and rows[3].calls == 30
    assert rows[0].us_per_tick >= rows[3].us_per_tick > 0


@needs_native
def test_the_python_ticks_prox_settings_reach_the_native_solver():
    """qpsafe.laws.qp.PROX_SETTINGS is the one home of ProxSuite's settings: the native tick applies
    each (a different initial guess changes its iteration count: polish off, so that ProxSuite
    answers every constrained tick), and refuses a name it does not know."""
    import dataclasses

    from qpsafe.bench import trajectory
    from qpsafe.laws.qp import PROX_SETTINGS

    assert PROX_SETTINGS["initial_guess"] == "COLD_START_WITH_PREVIOUS_RESULT"
    cfg = law_config("seated")
    qs, vs = trajectory(cfg, 200, 0, 0.02)
    cfg = dataclasses.replace(cfg, qp=dataclasses.replace(cfg.qp, polish=False))
    iters = {}
    for guess in ("COLD_START_WITH_PREVIOUS_RESULT", "NO_INITIAL_GUESS"):
        ctl = SafetyController(cfg, mode="qp")
        ctl.native._t.solver_setting("initial_guess", guess)
        iters[guess] = sum(ctl.native.step(q, v, 0.02).outcome.iterations for q, v in zip(qs, vs))
    assert iters["COLD_START_WITH_PREVIOUS_RESULT"] < iters["NO_INITIAL_GUESS"]
    t = SafetyController(cfg, mode="qp").native._t
    with pytest.raises(ValueError, match="not supported"):
        t.solver_setting("eps_refact", "1e-6")
    with pytest.raises(ValueError):
        t.solver_setting("nb_iterative_refinement", "0")


# -- paper mode in C++ (native/tick.cpp ``paper``) -----------------------------------------------------
def _paper_pair(setup: str):
    from qpsafe import SafetyController, load_config

    cfg = load_config(setup)
    nat, py = SafetyController(cfg, mode="paper"), SafetyController(cfg, mode="paper")
    py._native_paper = False                   # the Python tick, the reference
    return cfg, nat, py


@needs_native
@pytest.mark.parametrize("setup", ["seated", "lying"])
def test_native_paper_tick_matches_the_python_tick(setup):
    """20 000 ticks, random poses and poses about the start (near the fixtures, where eq. 10-12 act),
    random intents and rates: d_e, p and the flags of eq. 10-12 and the joint limits bit for bit, the
    command and its scale to 1e-12 (the 3×3 solve and BLAS products round their own way)."""
    cfg, nat, py = _paper_pair(setup)
    assert nat._native_paper and not py._native_paper
    arm = nat.arm
    rng = np.random.default_rng(11)
    worst, acting, clamped, scaled = 0.0, 0, 0, 0
    for k in range(20000):
        q = rng.uniform(arm.q_min, arm.q_max) if k % 2 else np.clip(cfg.start_q + rng.normal(0, 0.5, 7),
                                                                     arm.q_min, arm.q_max)
        v = rng.normal(0, 0.3, 3)
        dt = float(rng.choice([0.002, 0.02, 0.1]))
        a, b = nat.step(q, v, dt), py.step(q, v, dt)
        ra, rb = nat.last, py.last
        assert ra.path == rb.path == "paper"
        # the C++ tick answered (its record is views of the one buffer it wrote), the reference did not
        assert ra.qdot.base is not None and ra.qdot.base is ra.distance.base is ra.p.base, k
        assert rb.qdot.base is None or rb.qdot.base is not rb.distance.base
        for f in ("p", "distance", "slowing", "pushing", "position_clamped", "v_des"):
            assert np.array_equal(getattr(ra, f), getattr(rb, f)), (k, f)
        assert abs(ra.velocity_scale - rb.velocity_scale) <= 1e-12
        for f in ("v_law", "v_cmd"):
            assert np.abs(getattr(ra, f) - getattr(rb, f)).max() <= 1e-12, (k, f)
        worst = max(worst, float(np.abs(a - b).max()))
        acting += bool(ra.slowing.any() or ra.pushing.any())
        clamped += bool(ra.position_clamped.any())
        scaled += ra.velocity_scale < 1.0
    assert worst <= 1e-12, worst
    assert acting > 1000 and clamped > 100 and scaled > 1000, (acting, clamped, scaled)   # every branch taken
    assert nat.native.delegated == 0            # (the QP engine's count: paper ticks never touch it)


@needs_native
def test_native_paper_record_is_the_record_its_fields_make_and_stays_read_only():
    import dataclasses

    from qpsafe.controller import TickRecord

    cfg, nat, _ = _paper_pair("seated")
    q = np.array(cfg.start_q, float)
    out = nat.step(q, np.array([0.1, 0.0, 0.0]), 0.02)
    rec = nat.last
    made = TickRecord(**{f.name: getattr(rec, f.name) for f in dataclasses.fields(TickRecord)})
    for f in dataclasses.fields(TickRecord):
        a, b = getattr(rec, f.name), getattr(made, f.name)
        assert (np.array_equal(a, b) and a.dtype == b.dtype and a.shape == b.shape) if isinstance(a, np.ndarray) \
            else (a == b or a != a and b != b), f.name          # (min_slack: NaN in paper mode)
    for f in ("p", "v_des", "v_cmd", "v_law", "qdot", "distance", "slowing", "pushing", "position_clamped"):
        assert not getattr(rec, f).flags.writeable, f
    out[0] = 99.0                               # the caller's copy: the record keeps its own
    assert rec.qdot[0] != 99.0


@needs_native
def test_native_paper_hands_back_a_non_finite_command_and_eq_5_stays_python(write_config):
    """A non-finite Jacobian (NaN q reaching the C++ tick directly) is handed back (None): the
    controller's Python tick answers it, with its zero command. λ = 0 (eq. 5, SVD) is never compiled."""
    import qpsafe

    cfg, nat, _ = _paper_pair("seated")
    assert nat.native.paper(np.full(7, np.nan), np.array([0.1, 0.0, 0.0]), 0.02) is None
    assert nat.paper_engine == nat.qp_engine == "native"
    from .conftest import BASE_TOML

    zero = qpsafe.SafetyController(qpsafe.load_config(write_config(BASE_TOML.replace("damping = 0.005", "damping = 0"))))
    assert zero.qp_engine == "native" and zero.paper_engine == "python" and not zero._native_paper
    nat.attach_engine(nat.native, paper=False)          # (replay of a log the Python paper tick wrote)
    assert (nat.qp_engine, nat.paper_engine) == ("native", "python")
    nat.attach_engine(None)
    assert (nat.qp_engine, nat.paper_engine) == ("python", "python")


def test_paper_mode_on_the_python_tick_when_the_engine_is_off(monkeypatch):
    """QPSAFE_NATIVE=0 (and [qp] engine = "python"): paper mode's Python tick, the reference."""
    from qpsafe import SafetyController, load_config

    monkeypatch.setenv("QPSAFE_NATIVE", "0")
    ctl = SafetyController(load_config("seated"), mode="paper")
    assert ctl.native is None and not ctl._native_paper
    ctl.step(np.array(ctl.cfg.start_q, float), np.array([0.1, 0.0, 0.0]), 0.02)
    assert ctl.last.path == "paper"


@needs_native
def test_a_paper_tick_between_qp_ticks_changes_no_qp_answer():
    """The compiled paper tick evaluates the endpoint alone in the engine's shared kinematics buffers;
    a QP tick after it evaluates its own: switching modes every tick gives the QP ticks of a controller
    that never switched, bit for bit."""
    from qpsafe import SafetyController, load_config

    cfg = law_config("seated")
    a, b = SafetyController(cfg, mode="qp"), SafetyController(cfg, mode="qp")
    rng = np.random.default_rng(1)
    for k in range(300):
        q = np.clip(cfg.start_q + rng.normal(0, 0.3, 7), a.arm.q_min, a.arm.q_max)
        v = rng.normal(0, 0.2, 3)
        a.mode = "paper"
        a.step(rng.uniform(a.arm.q_min, a.arm.q_max), v, 0.02)
        assert a.last.path == "paper" and a.paper_engine == "native"
        a.mode = "qp"
        assert np.array_equal(a.step(q, v, 0.02), b.step(q, v, 0.02)), k
        assert a.last.path == b.last.path and a.last.why == b.last.why
