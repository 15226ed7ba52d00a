"""The fuzz checker against breaches made on purpose, of each kind and at several depths.

A QP campaign that finds nothing cannot tell a sound controller from a blind checker, so the
checker (qpsafe.fuzz.invariants.Checker) gets its own known answers: ticks built by hand whose true
path ends inside a box, leaves the workspace, crosses a 2 mm plate between the two tick ends, dips
1 mm into a box only mid-arc, moves a joint past its range or above its speed, outputs NaN, or
carries a record that shows the monitor bypassed — each at depths from just above the 1e-9
tolerance to centimetres, with the clear twin of each (just inside the tolerance) not reported.
The body too: each capsule (upper arm, forearm, hand) a given depth into a box beside the middle
of its axis, the hand's fingertips past the workspace, the fingertips dipping into a box only
mid-arc — and the set-up's radii and exemptions obeyed.
"""

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

import qpsafe
from qpsafe.config import ControlPointConfig
from qpsafe.fixtures import Box
from qpsafe.fuzz.invariants import JOINT_TOLERANCE, TOLERANCE, VELOCITY_RTOL, Checker
from qpsafe.fuzz.plant import Tick

from .conftest import CONFIGS

# every test twice: Checker.check as written, and through check_many (conftest.through_check_many)
pytestmark = pytest.mark.usefixtures("through_check_many")

DEPTHS = [2e-9, 5e-7, 1e-3, 1e-2]          # beyond the tolerance: each must be reported, as deep as it is
SHALLOW = [0.0, 0.5e-9, 0.75e-9]           # within it (rounding): never reported


@pytest.fixture(scope="module")
def seated():
    return qpsafe.load_config(CONFIGS / "seated.toml")


@pytest.fixture(scope="module")
def mpl():
    return qpsafe.mpl_arm()


@pytest.fixture(scope="module")
def q0(seated):
    return np.array(seated.start_q)


def tick(q, q_next, qdot=None, record=None, mode="paper", dt=0.02):
    qdot = np.zeros(len(q)) if qdot is None else qdot
    return Tick(0, 0.0, 0, mode, np.asarray(q, float), np.asarray(q_next, float), np.asarray(q, float),
                np.zeros(3), qdot, dt, dt, record)


def only(cfg, *boxes):
    """The set-up with exactly these keep-outs and a workspace far from every pose used here."""
    ws = Box(cfg.workspace.name, np.full(3, -1.5), np.full(3, 1.5))
    return dataclasses.replace(cfg, keepouts=tuple(boxes), workspace=ws)


def box_around(p, depth_x):
    """A small box that holds p depth_x inside its +x face and deeper inside every other face (it
    stays ≥ 6 cm from the wrist, 8.5 cm up the hand, when that is a control point)."""
    room = max(2 * depth_x, 0.01)
    return Box("probe", p - room, p + np.array([depth_x, room, room]))


def fixture_findings(found, name, body=False):
    """The fixture findings on ``name``: of control points (body=False) or of capsules (body=True)."""
    return [v for v in found if v.what == name and v.kind in ("keepout", "workspace")
            and bool(v.detail.get("body")) == body]


@pytest.mark.parametrize("depth", DEPTHS)
def test_a_pose_inside_a_keepout_is_reported_at_its_depth(seated, mpl, q0, depth):
    p = mpl.endpoint(q0)
    checker = Checker(only(seated, box_around(p, depth)), mpl)
    found = fixture_findings(checker.check(tick(q0, q0)), "probe")
    assert [v.point for v in found] == ["endpoint"]
    v = found[0]
    assert v.kind == "keepout" and v.tau == 1.0
    assert v.amount == pytest.approx(depth, rel=1e-6, abs=1e-12)


@pytest.mark.parametrize("depth", SHALLOW)
def test_a_pose_within_the_tolerance_of_a_keepout_is_not_reported(seated, mpl, q0, depth):
    p = mpl.endpoint(q0)
    checker = Checker(only(seated, box_around(p, depth)), mpl)
    assert fixture_findings(checker.check(tick(q0, q0)), "probe") == []
    assert depth <= TOLERANCE


@pytest.mark.parametrize("depth", DEPTHS)
@pytest.mark.parametrize("axis", range(3))
def test_a_pose_outside_the_workspace_is_reported_on_every_axis(seated, mpl, q0, depth, axis):
    p = mpl.endpoint(q0)
    lo, hi = p - 0.2, p + 0.2
    hi[axis] = p[axis] - depth                 # p lies depth beyond the workspace's +axis face
    cfg = dataclasses.replace(only(seated), workspace=Box(seated.workspace.name, lo, hi))
    found = fixture_findings(Checker(cfg, mpl).check(tick(q0, q0)), seated.workspace.name)
    assert [v.kind for v in found] == ["workspace"]
    assert found[0].amount == pytest.approx(depth, rel=1e-6, abs=1e-12)


def test_a_point_with_a_radius_must_keep_that_clearance(seated, mpl, q0):
    """A wrist control point with a 4 cm radius: 3 cm from a box is a 1 cm breach."""
    seated = dataclasses.replace(seated, control_points=tuple(seated.control_points) + (
        ControlPointConfig(frame="wrist", radius=0.04, workspace=False),))
    w, p = mpl.position(q0, "wrist"), mpl.endpoint(q0)
    a = int(np.argmax(np.abs(w - p)))           # on the far side of the wrist from the hand
    s = np.sign((w - p)[a])

    def slab(gap):
        lo, hi = w - 0.02, w + 0.02
        lo[a], hi[a] = sorted((w[a] + s * gap, w[a] + s * (gap + 0.03)))
        return Box("probe", lo, hi)

    found = fixture_findings(Checker(only(seated, slab(0.03)), mpl).check(tick(q0, q0)), "probe")
    assert [v.point for v in found] == ["wrist"]
    assert found[0].amount == pytest.approx(0.01, rel=1e-9)
    far = slab(0.05)
    assert fixture_findings(Checker(only(seated, far), mpl).check(tick(q0, q0)), "probe") == []


# -- between the two ends of a tick ---------------------------------------------------------------

def _arc(mpl, span):
    """A joint-1 rotation of ``span`` rad centred where the endpoint is farthest along +x: joint 1
    turns about frame 0's z axis, so the endpoint runs on a circle (radius ≈ 0.61 m with the elbow
    at 30°), at (r, 0, z) mid-tick."""
    q0 = np.deg2rad([40.0, 0, 20, 30, 0, 0, 0])
    grid = np.linspace(-0.5, 2.5, 3001)
    xs = []
    for a in grid:
        q = q0.copy()
        q[0] = a
        xs.append(mpl.endpoint(q)[0])
    q_mid = q0.copy()
    q_mid[0] = grid[int(np.argmax(xs))]
    qa, qb = q_mid.copy(), q_mid.copy()
    qa[0] -= span / 2
    qb[0] += span / 2
    return qa, q_mid, qb


def test_a_thin_plate_crossed_between_ticks_is_reported(seated, mpl, q0):
    """Both ends 7.5 cm clear of a 2 mm plate, the tick's path through it (a tunnel)."""
    qa, qm, qb = _arc(mpl, 0.25)
    pa, pm, pb = mpl.endpoint(qa), mpl.endpoint(qm), mpl.endpoint(qb)
    assert abs(pm[1]) < 1e-3 and pa[1] < -0.05 and pb[1] > 0.05
    plate = Box("plate", pm - np.array([0.02, 0.001, 0.05]), pm + np.array([0.02, 0.001, 0.05]))
    checker = Checker(only(seated, plate), mpl)
    ends = checker.pair_clearances(qa), checker.pair_clearances(qb)
    assert min(ends[0].min(), ends[1].min()) > -TOLERANCE       # neither end is inside anything
    found = fixture_findings(checker.check(tick(qa, qb)), "plate")
    assert found and found[0].point == "endpoint" and 0.0 < found[0].tau < 1.0
    assert found[0].key == "keepout/between-ticks/tunnel"
    assert found[0].amount > TOLERANCE
    # the same plate beside the path: nothing
    aside = Box("plate", plate.lo + np.array([0.0, 0.0, 0.2]), plate.hi + np.array([0.0, 0.0, 0.2]))
    assert fixture_findings(Checker(only(seated, aside), mpl).check(tick(qa, qb)), "plate") == []


@pytest.mark.parametrize("depth", [1e-3, 2e-5])
def test_a_dip_into_a_box_only_mid_arc_is_reported(seated, mpl, q0, depth):
    """The chord and both ends clear, the arc's bulge `depth` deep inside a box (between-ticks/arc)."""
    qa, qm, qb = _arc(mpl, 0.5)
    pm = mpl.endpoint(qm)
    r = pm[0]
    box = Box("bump", np.array([r - depth, -0.01, pm[2] - 0.05]), np.array([r + 0.1, 0.01, pm[2] + 0.05]))
    checker = Checker(only(seated, box), mpl)
    found = fixture_findings(checker.check(tick(qa, qb)), "bump")
    assert found, "a mid-arc dip was not reported"
    v = found[0]
    assert v.point == "endpoint" and 0.0 < v.tau < 1.0 and v.key == "keepout/between-ticks/arc"
    assert TOLERANCE < v.amount <= depth * (1 + 1e-6)
    # moved out by twice the depth, the arc clears it: nothing (no false alarm from the bound)
    clear = Box("bump", box.lo + np.array([2 * depth, 0, 0]), box.hi + np.array([2 * depth, 0, 0]))
    assert fixture_findings(Checker(only(seated, clear), mpl).check(tick(qa, qb)), "bump") == []


# -- the body: capsules ------------------------------------------------------------------------------

def _hanging(mpl):
    """q = 0: every capsule's axis hangs down (−y) in a plane z = const (upper arm, forearm, hand)."""
    q = np.zeros(7)
    ends = mpl.capsule_ends(q)
    caps = {c.name: (c, a, b) for c, a, b in zip(mpl.capsules, ends.a, ends.b)}
    for c, a, b in caps.values():
        assert abs(a[2] - b[2]) < 1e-15 and b[1] < a[1] - 0.15       # in a plane z = const, downward
    return q, caps


def beside_the_middle(c, a, b, depth):
    """A box beside the middle of capsule c's axis, on its +z side, ``depth`` inside its radius: its
    −z face at z = axis + r − depth, and the middle 2 cm of the axis in its shadow (so the closest
    points of the capsule lie on that face: the clearance is exactly −depth)."""
    mid = (a + b) / 2
    lo = np.array([mid[0] - 0.03, mid[1] - 0.01, mid[2] + c.radius - depth])
    return Box("probe", lo, lo + np.array([0.06, 0.02, 0.03]))


@pytest.mark.parametrize("depth", [2e-9, 5e-7, 1e-3, 1e-2])
@pytest.mark.parametrize("capsule", ["upper_arm", "forearm", "hand"])
def test_a_capsule_inside_a_keepout_is_reported_at_its_depth(seated, mpl, capsule, depth):
    q, caps = _hanging(mpl)
    checker = Checker(only(seated, beside_the_middle(*caps[capsule], depth)), mpl)
    found = fixture_findings(checker.check(tick(q, q)), "probe", body=True)
    assert [v.point for v in found] == [capsule]                  # that capsule alone
    v = found[0]
    assert v.kind == "keepout" and v.tau == 1.0 and v.key == "keepout/body"
    assert v.amount == pytest.approx(depth, rel=1e-6, abs=1e-12)
    assert fixture_findings(checker.check(tick(q, q)), "probe") == []   # no control point is in it


@pytest.mark.parametrize("depth", [-5e-7, -2e-9, 0.0, 0.5e-9])
@pytest.mark.parametrize("capsule", ["upper_arm", "forearm", "hand"])
def test_a_capsule_just_outside_or_within_the_tolerance_is_not_reported(seated, mpl, capsule, depth):
    q, caps = _hanging(mpl)
    checker = Checker(only(seated, beside_the_middle(*caps[capsule], depth)), mpl)
    assert fixture_findings(checker.check(tick(q, q)), "probe", body=True) == []


@pytest.mark.parametrize("depth", [2e-9, 5e-7, 1e-3])
def test_the_fingertips_past_the_workspace_are_reported(seated, mpl, depth):
    """The hand capsule's far end (10 cm past frame 7) keeps its radius inside the workspace."""
    q, caps = _hanging(mpl)
    c, a, b = caps["hand"]
    lo, hi = np.full(3, -1.5), np.full(3, 1.5)
    lo[1] = b[1] - c.radius + depth
    cfg = dataclasses.replace(only(seated), workspace=Box(seated.workspace.name, lo, hi))
    found = fixture_findings(Checker(cfg, mpl).check(tick(q, q)), seated.workspace.name, body=True)
    assert [(v.point, v.kind) for v in found] == [("hand", "workspace")]
    assert found[0].amount == pytest.approx(depth, rel=1e-6, abs=1e-12)
    lo[1] = b[1] - c.radius - 5e-7                                  # 0.5 µm inside: clear
    cfg = dataclasses.replace(only(seated), workspace=Box(seated.workspace.name, lo, hi))
    assert fixture_findings(Checker(cfg, mpl).check(tick(q, q)), seated.workspace.name, body=True) == []


def test_the_setups_radius_and_exemption_are_obeyed(seated, mpl):
    """A set-up that enlarges the forearm to 6 cm: 1 cm beyond the arm file's 4 cm is a 1 cm breach;
    an exemption of that pair: not reported."""
    from qpsafe.barriers import BodySetup, Exemption

    q, caps = _hanging(mpl)
    c, a, b = caps["forearm"]
    box = beside_the_middle(c, a, b, -0.01)                         # 1 cm clear of the 4 cm capsule
    base = only(seated, box)
    assert fixture_findings(Checker(base, mpl).check(tick(q, q)), "probe", body=True) == []
    big = dataclasses.replace(base, body=BodySetup(radius=(("forearm", 0.06),)))
    found = fixture_findings(Checker(big, mpl).check(tick(q, q)), "probe", body=True)
    assert [v.point for v in found] == ["forearm"] and found[0].amount == pytest.approx(0.01, rel=1e-9)
    exempt = dataclasses.replace(big, body=BodySetup(radius=(("forearm", 0.06),),
                                                     exemptions=(Exemption("forearm", "probe", "test"),)))
    assert fixture_findings(Checker(exempt, mpl).check(tick(q, q)), "probe", body=True) == []


def farthest_arc(mpl, span, frame="hand.b", q_deg=(40.0, 0, 20, 30, 0, 0, 0)):
    """A joint-1 rotation of ``span`` rad from ``q_deg`` centred where ``frame`` is farthest along +x:
    (start, middle, end) of the tick."""
    q0 = np.deg2rad(q_deg)
    grid = np.linspace(-0.5, 2.5, 601)
    xs = []
    for g in grid:
        q = q0.copy()
        q[0] = g
        xs.append(mpl.position(q, frame)[0])
    q_mid = q0.copy()
    q_mid[0] = grid[int(np.argmax(xs))]
    qa, qb = q_mid.copy(), q_mid.copy()
    qa[0] -= span / 2
    qb[0] += span / 2
    return qa, q_mid, qb


@pytest.mark.parametrize("depth", [1e-3, 2e-5])
def test_a_capsule_dipping_into_a_box_only_mid_arc_is_reported(seated, mpl, depth):
    """Both tick ends clear, the fingertips' ball `depth` inside a box at the middle of the arc:
    a between-ticks body breach, no deeper than it is; the box moved out by twice that: nothing."""
    qa, qm, qb = farthest_arc(mpl, 0.5)            # the fingertips farthest along +x mid-tick
    tip = mpl.position(qm, "hand.b")                               # the capsule's farthest +x point
    r = next(c.radius for c in mpl.capsules if c.name == "hand")
    lo = np.array([tip[0] + r - depth, tip[1] - 0.01, tip[2] - 0.05])
    box = Box("bump", lo, lo + np.array([0.1, 0.02, 0.1]))
    checker = Checker(only(seated, box), mpl)
    ends = [fixture_findings(checker.check(tick(q, q)), "bump", body=True) for q in (qa, qb)]
    assert ends == [[], []]                                         # neither end of the tick is in it
    found = fixture_findings(Checker(only(seated, box), mpl).check(tick(qa, qb)), "bump", body=True)
    assert [v.point for v in found] == ["hand"], found
    v = found[0]
    assert 0.0 < v.tau < 1.0 and v.key == "keepout/body/between-ticks"
    assert TOLERANCE < v.amount <= depth * (1 + 1e-6)
    clear = Box("bump", box.lo + np.array([2 * depth, 0, 0]), box.hi + np.array([2 * depth, 0, 0]))
    assert fixture_findings(Checker(only(seated, clear), mpl).check(tick(qa, qb)), "bump", body=True) == []


def test_a_capsule_clearance_agrees_with_the_barriers_exact_distance(seated, mpl, rng):
    """The oracle's capsule clearances (dense samples, Lipschitz bound, zoom) against the barriers'
    exact segment-to-box distance (breakpoints and a 1-D LP: a different method) at random poses,
    boxes placed near the capsules: the proven bounds hold, and near or inside they agree to 1e-11 m."""
    from qpsafe.barriers.segment_box import segment_box

    checker = Checker(seated, mpl)
    for _ in range(40):
        q = rng.uniform(mpl.q_min, mpl.q_max)
        lower, upper = checker.body_bounds(q)
        E = checker.body_ends(q)
        for k, bp in enumerate(checker.body):
            a, b = E[checker._ia[k]], E[checker._ib[k]]
            if bp.fixture.keep_in:
                continue
            exact = segment_box(a[None], b[None], bp.fixture.lo[None], bp.fixture.hi[None]).distance[0] - bp.radius
            assert lower[k] <= exact + 1e-12 and exact <= upper[k] + 1e-12, (bp.capsule, bp.fixture.name)
            if lower[k] < 0.0:                                       # zoomed: tight
                assert upper[k] - lower[k] < 1e-11


# -- joints, outputs, the monitor ------------------------------------------------------------------

@pytest.mark.parametrize("joint", range(7))
@pytest.mark.parametrize("side", ["upper", "lower"])
def test_a_joint_past_its_range_is_reported(seated, mpl, q0, joint, side):
    checker = Checker(only(seated), mpl)
    for beyond, reported in ((1e-8, True), (1e-3, True), (0.5 * JOINT_TOLERANCE, False), (0.0, False)):
        q1 = q0.copy()
        q1[joint] = mpl.q_max[joint] + beyond if side == "upper" else mpl.q_min[joint] - beyond
        found = [v for v in checker.check(tick(q1, q1)) if v.kind == "joint-position"]
        assert bool(found) == reported, (beyond, found)
        if reported:
            assert found[0].what == f"joint{joint + 1}"
            assert found[0].amount == pytest.approx(beyond - JOINT_TOLERANCE, rel=1e-6, abs=1e-15)


@pytest.mark.parametrize("joint", range(7))
def test_a_joint_above_its_speed_limit_is_reported(seated, mpl, q0, joint):
    checker = Checker(only(seated), mpl)
    vmax = checker.vmax[joint]
    for factor, reported in ((1 + 1e-7, True), (1.5, True), (1 + 0.5 * VELOCITY_RTOL, False), (1.0, False)):
        for sign in (1.0, -1.0):
            qd = np.zeros(7)
            qd[joint] = sign * vmax * factor
            found = [v for v in checker.check(tick(q0, q0, qd)) if v.kind == "joint-velocity"]
            assert bool(found) == reported, (factor, sign)
            if reported:
                assert found[0].what == f"joint{joint + 1}"


@pytest.mark.parametrize("joint", range(7))
def test_a_non_finite_command_is_reported(seated, mpl, q0, joint):
    checker = Checker(only(seated), mpl)
    qd = np.zeros(7)
    qd[joint] = np.nan
    assert [v.kind for v in checker.check(tick(q0, q0, qd))] == ["non-finite"]


def test_a_non_finite_v_cmd_without_a_fault_is_reported(seated, mpl, q0):
    checker = Checker(only(seated), mpl)
    rec = SimpleNamespace(v_cmd=np.array([0.0, np.nan, 0.0]), fault=None, path="paper")
    assert "non-finite" in [v.kind for v in checker.check(tick(q0, q0, record=rec))]
    faulted = SimpleNamespace(v_cmd=np.array([0.0, np.nan, 0.0]), fault="non-finite q or v_des", path="paper")
    assert "non-finite" not in [v.kind for v in checker.check(tick(q0, q0, record=faulted))]


@pytest.mark.parametrize("path,why,slack,bypassed", [
    ("qp", None, 0.0, False),
    ("qp", None, -0.5 * TOLERANCE, False),
    ("qp", None, -1e-6, True),                 # a broken row
    ("qp", None, float("nan"), True),          # no slack is no proof
    ("qp", "linear check: face row 3", 0.0, True),
    ("qp", "inside a margin: hand.a@workspace:-x; proven-row retreat (t = 0 of the barrier QP's answer)", 0.0, False),
    ("qp", "inside a margin: hand.a@workspace:-x; proven-row retreat (t = 0 of the barrier QP's answer)", -1e-6, True),
    ("fallback", "solver: failed", 1e-3, False),
    ("fallback", None, 1e-3, True),            # a fallback must say why
    ("fallback", "solver: failed", -1e-3, True),
    ("recovery", "inside a margin", -1.0, False),   # recovery's violated rows are negative by definition
    ("recovery", None, -1.0, True),
    ("stop", "dt above the range", float("nan"), False),
    ("paper", None, 0.0, True),                # an unmonitored path in QP mode
])
def test_a_record_that_shows_the_monitor_bypassed_is_reported(seated, mpl, q0, path, why, slack, bypassed):
    checker = Checker(only(seated), mpl)
    rec = SimpleNamespace(path=path, why=why, min_slack=slack, v_cmd=np.zeros(3), fault=None)
    kinds = [v.kind for v in checker.check(tick(q0, q0, record=rec, mode="qp"))]
    assert ("monitor" in kinds) == bypassed


def test_paper_mode_records_must_say_paper(seated, mpl, q0):
    checker = Checker(only(seated), mpl)
    ok = SimpleNamespace(path="paper", v_cmd=np.zeros(3), fault=None)
    bad = SimpleNamespace(path="qp", why=None, min_slack=0.0, v_cmd=np.zeros(3), fault=None)
    assert "monitor" not in [v.kind for v in checker.check(tick(q0, q0, record=ok))]
    assert "monitor" in [v.kind for v in checker.check(tick(q0, q0, record=bad))]


def test_the_clearance_before_the_tick_is_the_last_pose_s(seated, mpl, q0):
    """Consecutive ticks reuse the last pose's clearances only when the pose is the same one."""
    p = mpl.endpoint(q0)
    checker = Checker(only(seated, box_around(p, 1e-3)), mpl)
    q_far = q0.copy()
    q_far[3] -= 0.4
    assert fixture_findings(checker.check(tick(q_far, q_far)), "probe") == []
    assert fixture_findings(checker.check(tick(q0, q0)), "probe")       # a new pose: measured afresh
