"""The fuzz checker (qpsafe/fuzz/invariants.py), clause by clause: its stated tolerances by their
numbers, its face bounds on the side of every face, its capsule bounds at their stated resolution
and its bisection budgets at their stated size.

Written against tools/mutate.py's invariants target (issue 16): the checker is the oracle of every
campaign, so a weaker checker must fail a test of its own. Each test states a documented property
at its value: a joint 1.5e-9 rad past its range (reported) and 0.75e-9 (not), a point outside the
workspace on a corner's diagonal (where the √3 face bound is exact), a segment whose sampled
bound is exactly L/64 below its minimum, a zoom that ends 16^-10 of the axis wide, a path no bound
settles that costs exactly the budget.
"""

from __future__ import annotations

import dataclasses
import types

import numpy as np
import pytest

import qpsafe
from qpsafe.barriers import BodySetup, Exemption
from qpsafe.fixtures import Box
from qpsafe.fuzz.invariants import (TOLERANCE, Checker, Fixture, body_pairs, box_sd, control_points, reach_bounds,
                                    segment_minimum)
from qpsafe.fuzz.plant import Tick

from .conftest import CONFIGS

# every test twice: Checker.check as written, and through check_many (conftest.through_check_many)
pytestmark = pytest.mark.usefixtures("through_check_many")


@pytest.fixture(scope="module")
def seated():
    return qpsafe.load_config(CONFIGS / "seated.toml")


@pytest.fixture(scope="module")
def mpl():
    return qpsafe.mpl_arm()


def tick(q, q_next, qdot=None):
    qdot = np.zeros(len(q)) if qdot is None else np.asarray(qdot, float)
    return Tick(0, 0.0, 0, "paper", np.asarray(q, float), np.asarray(q_next, float), np.asarray(q, float),
                np.zeros(3), qdot, 0.02, 0.02, None)


def only(cfg, *boxes, exempt=()):
    """The set-up with exactly these keep-outs, a workspace far from every pose used here, and
    the (capsule, box) pairs ``exempt`` not watched."""
    ws = Box(cfg.workspace.name, np.full(3, -1.5), np.full(3, 1.5))
    body = BodySetup(exemptions=tuple(Exemption(c, f, "test") for c, f in exempt))
    return dataclasses.replace(cfg, keepouts=tuple(boxes), workspace=ws, body=body)


CAPSULES = ("upper_arm", "forearm", "hand")


# -- the tolerances, by their numbers ---------------------------------------------------------------

@pytest.mark.parametrize("joint", range(7))
def test_a_joint_is_allowed_one_nanoradian_past_its_range_and_no_more(seated, mpl, joint):
    checker = Checker(only(seated), mpl)
    q0 = np.array(seated.start_q)
    for side in (1.0, -1.0):
        for beyond, reported in ((0.75e-9, False), (1.5e-9, True)):
            q1 = q0.copy()
            q1[joint] = (mpl.q_max[joint] + beyond) if side > 0 else (mpl.q_min[joint] - beyond)
            kinds = [v.kind for v in checker.check(tick(q1, q1))]
            assert ("joint-position" in kinds) == reported, (side, beyond)


@pytest.mark.parametrize("joint", range(7))
def test_a_joint_speed_is_allowed_one_part_in_a_billion_over_its_limit_and_no_more(seated, mpl, joint):
    checker = Checker(only(seated), mpl)
    q0 = np.array(seated.start_q)
    vmax = float(checker.vmax[joint])
    for over, reported in ((0.75e-9, False), (1.5e-9, True)):
        for sign in (1.0, -1.0):
            qd = np.zeros(7)
            qd[joint] = sign * vmax * (1 + over)
            kinds = [v.kind for v in checker.check(tick(q0, q0, qd))]
            assert ("joint-velocity" in kinds) == reported, (over, sign)


# -- the face bounds ---------------------------------------------------------------------------

LO, HI = np.array([-0.3, -0.2, 0.1]), np.array([0.4, 0.5, 0.6])


def test_face_distances_are_positive_on_the_allowed_side_of_every_face():
    ws, ko = Fixture("ws", LO, HI, True), Fixture("ko", LO, HI, False)
    inside = (LO + HI) / 2
    assert (ws.faces(inside) > 0).all() and (ko.faces(inside) < 0).all()
    for axis in range(3):
        for side, face in ((1.0, axis), (-1.0, axis + 3)):
            p = inside.copy()
            p[axis] = (HI if side > 0 else LO)[axis] + side * 0.01       # 1 cm beyond that face
            f_ws, f_ko = ws.faces(p), ko.faces(p)
            assert f_ws[face] == pytest.approx(-0.01) and f_ko[face] == pytest.approx(0.01)
            assert (np.delete(f_ws, face) > 0).all() and (np.delete(f_ko, face) < 0).all()


@pytest.mark.parametrize("depth", [1e-6, 1e-3, 0.05])
def test_the_workspace_face_bound_is_exact_on_a_corners_diagonal_and_below_the_clearance(depth):
    """Outside the workspace by e on all three faces of a corner, the Euclidean depth is √3·e: the
    face bound φ(−e) = √3·(−e) is that clearance exactly; elsewhere outside it is below it."""
    ws = Fixture("ws", LO, HI, True)
    rng = np.random.default_rng(1)
    for corner in range(8):
        c = np.where([(corner >> i) & 1 for i in range(3)], HI, LO)
        out = np.where(c == HI, 1.0, -1.0)
        p = c + out * depth
        assert ws.face_bound(ws.faces(p)) == pytest.approx(float(ws.clearance(p)), rel=1e-9)
        assert float(ws.clearance(p)) == pytest.approx(-np.sqrt(3) * depth, rel=1e-9)
        for _ in range(20):
            q = c + out * depth * rng.uniform(0.0, 1.0, 3)
            assert ws.face_bound(ws.faces(q)) <= float(ws.clearance(q)) + 1e-15
    inside = (LO + HI) / 2
    assert ws.face_bound(ws.faces(inside)) == pytest.approx(0.25)      # inside: the nearest face, as is
    assert ws.face_bound(np.full(6, 0.0)) == 0.0


def test_the_keepout_face_bound_is_its_farthest_face_distance():
    ko = Fixture("ko", LO, HI, False)
    for axis in range(3):
        for side in (1.0, -1.0):
            p = (LO + HI) / 2
            p[axis] = (HI if side > 0 else LO)[axis] + side * 0.02
            assert ko.face_bound(ko.faces(p)) == pytest.approx(0.02) == pytest.approx(float(ko.clearance(p)))
    assert ko.face_bound(ko.faces((LO + HI) / 2)) == pytest.approx(float(ko.clearance((LO + HI) / 2)))


# -- the capsule bounds at their stated resolution ------------------------------------------------

def test_box_sd_is_the_euclidean_distance_outside_and_minus_the_depth_inside():
    c = (LO + HI) / 2
    assert box_sd(c, LO, HI) == pytest.approx(-0.25)                  # 0.25 from the nearest face
    for axis in range(3):
        for side in (1.0, -1.0):
            p = c.copy()
            p[axis] = (HI if side > 0 else LO)[axis] + side * 0.03
            assert box_sd(p, LO, HI) == pytest.approx(0.03)
            p[axis] -= side * 0.05                                     # 2 cm inside that face
            assert box_sd(p, LO, HI) == pytest.approx(-min(0.02, *(np.delete(np.minimum(HI - p, p - LO), axis))))
    corner = HI + np.array([0.03, 0.04, 0.12])
    assert box_sd(corner, LO, HI) == pytest.approx(0.13)              # 3-4-12: a corner's distance
    many = np.array([corner, c])
    assert np.allclose(box_sd(many, LO, HI), [0.13, -0.25])


def test_an_unzoomed_segments_lower_bound_is_its_samples_less_L_over_64():
    """A segment parallel to a face, in its shadow, at distance d: every sample is d, the proven
    lower bound is d − L/64 (33 samples, pieces of L/32 whose middle is at most L/64 from a sample)."""
    d, L = 0.02, 0.3
    a = np.array([[-0.1, -0.1, HI[2] + d]])
    b = a + np.array([[L, 0.0, 0.0]])
    lower, upper = segment_minimum(a, b, LO[None], HI[None], np.array([-np.inf]))
    assert upper[0] == pytest.approx(d, abs=1e-15)
    assert lower[0] == pytest.approx(d - L / 64, abs=1e-15)


@pytest.mark.parametrize("t_star", [0.37, 0.5, 0.81])
def test_a_zoomed_segments_bounds_are_16_to_the_minus_10_of_the_axis_apart(t_star):
    """A segment passing an edge of the box (a unique, interior minimum at t*): the zoom brackets
    the minimum in nine steps of 1/16 each from 1/16, so upper − lower = L·16^-10 < 1e-12·L, and
    upper is the true minimum to that width."""
    d = 0.015
    edge = np.array([HI[0], HI[1]])                                    # the edge x = HI_x, y = HI_y
    p_star = np.array([edge[0] + d / np.sqrt(2), edge[1] + d / np.sqrt(2), 0.3])
    u = np.array([1.0, -1.0, 0.4]) / np.linalg.norm([1.0, -1.0, 0.4]) * 0.25   # ⟂ to the edge's normal
    a, b = p_star - t_star * u, p_star + (1 - t_star) * u
    L = float(np.linalg.norm(b - a))
    lower, upper = segment_minimum(a[None], b[None], LO[None], HI[None], np.array([np.inf]))
    assert upper[0] - lower[0] == pytest.approx(L * 16.0 ** -10, rel=1e-3, abs=0.0)
    assert lower[0] <= d <= upper[0] + 1e-15 and upper[0] - d < L * 16.0 ** -10
    no_zoom = segment_minimum(a[None], b[None], LO[None], HI[None], np.array([-np.inf]))
    assert no_zoom[0][0] < lower[0] - 1e-6 and no_zoom[1][0] >= upper[0]


@pytest.mark.parametrize("t_star", [0.0, 1e-6, 0.01, 0.02, 0.98, 0.99, 1 - 1e-6, 1.0])
def test_a_zoom_on_a_minimum_at_or_near_an_end_keeps_it_in_its_bracket(t_star):
    """The least sample at an end of the axis (t* = 0 or 1, or within its first or last piece): the
    bracket is the end's piece, so the zoom still holds the minimum: lower ≤ min ≤ upper, upper the
    minimum to 16^-10 of the axis."""
    d = 0.015
    p_star = np.array([HI[0] + d / np.sqrt(2), HI[1] + d / np.sqrt(2), 0.3])
    u = np.array([1.0, -1.0, 0.4]) / np.linalg.norm([1.0, -1.0, 0.4]) * 0.25
    a, b = p_star - t_star * u, p_star + (1 - t_star) * u
    L = float(np.linalg.norm(b - a))
    lower, upper = segment_minimum(a[None], b[None], LO[None], HI[None], np.array([np.inf]))
    assert lower[0] <= d + 1e-16 and d <= upper[0] + 1e-16
    assert 0.0 <= upper[0] - lower[0] <= L * 16.0 ** -10 * (1 + 1e-6) and upper[0] - d <= L * 16.0 ** -10


def test_the_lower_bound_is_the_better_of_the_samples_and_the_zoom():
    """A segment straight through a 2 cm slab (sd = |z − z_c| − h along all of it, a V of slope L with
    its tip on a sample): the samples prove the minimum −h exactly, the zoom only to L·16^-10; the
    lower bound is the better one, −h."""
    h, L = 0.01, 0.4
    lo, hi = np.array([-0.5, -0.5, -h]), np.array([0.5, 0.5, h])
    a, b = np.array([[0.1, 0.2, -L / 2]]), np.array([[0.1, 0.2, L / 2]])
    lower, upper = segment_minimum(a, b, lo[None], hi[None], np.array([np.inf]))
    assert upper[0] == pytest.approx(-h, abs=1e-15) and lower[0] == pytest.approx(-h, abs=1e-15)


def test_only_the_pairs_below_their_refine_level_are_zoomed():
    d, L = 0.02, 0.3
    a = np.array([[-0.1, -0.1, HI[2] + d], [-0.1, -0.1, HI[2] + d]])
    b = a + np.array([[L, 0.0, 0.0], [L, 0.0, 0.0]])
    los, his = np.array([LO, LO]), np.array([HI, HI])
    just = segment_minimum(a, b, los, his, np.full(2, -np.inf))[0][0]  # the sampled lower bound, d − L/64
    assert just == pytest.approx(d - L / 64, abs=1e-15)
    lower, _ = segment_minimum(a, b, los, his, np.array([just, np.nextafter(just, 1.0)]))
    assert lower[0] == just                                            # not below its refine level: as sampled
    assert lower[1] > just + 0.9 * L / 64                              # below: zoomed (flat: tight at once)


# -- the bisection budgets, at their stated size ---------------------------------------------------

def _sliding():
    """Joint 1 turns the arm about the base's vertical axis: every frame keeps its height."""
    q = np.deg2rad([40.0, 0, 20, 30, 0, 0, 0])
    qb = q.copy()
    qb[0] += 0.5
    return q, qb


def test_a_point_path_no_bound_settles_costs_exactly_4096_bisections_then_is_unproven(seated, mpl):
    """The endpoint slides 0.5 nm inside a box's top face for a whole tick (within the tolerance:
    never a sample below −1e-9, yet no bound proves ≥ −1e-9 on pieces longer than ~1e-4): the
    checker bisects its budget, 4096, and reports the path unproven, conservatively."""
    q, qb = _sliding()
    z = mpl.endpoint(q)[2]
    assert abs(mpl.endpoint(qb)[2] - z) < 1e-15
    lid = Box("lid", np.full(3, -1.4), np.array([1.4, 1.4, z + 0.5e-9]))
    checker = Checker(only(seated, lid, exempt=[(c, "lid") for c in CAPSULES]), mpl)
    found = [v for v in checker.check(tick(q, qb)) if v.what == "lid"]
    assert checker.bisections == 4097 and checker.unproven == 1            # 4096 allowed, the next refused
    assert [(v.point, v.key, v.detail.get("unproven")) for v in found] == \
        [("endpoint", "keepout/between-ticks/unproven", True)]
    assert 0.0 < found[0].tau < 1.0


def test_a_capsule_path_no_bound_settles_costs_exactly_256_bisections_then_is_unproven(seated, mpl):
    """The hanging hand (q = 0) turned by joint 1, its capsule 0.5 nm into a box's bottom face the
    whole way: 256 bisections, then unproven."""
    q = np.zeros(7)
    qb = q.copy()
    qb[0] = 0.5
    ends = mpl.capsule_ends(q)
    hand = next(i for i, c in enumerate(mpl.capsules) if c.name == "hand")
    r = mpl.capsules[hand].radius
    z = ends.a[hand][2]
    assert abs(ends.b[hand][2] - z) < 1e-15
    lid = Box("lid", np.array([-1.4, -1.4, z + r - 0.5e-9]), np.full(3, 1.4))
    checker = Checker(only(seated, lid, exempt=[("upper_arm", "lid"), ("forearm", "lid")]), mpl)
    found = [v for v in checker.check(tick(q, qb)) if v.what == "lid"]
    assert checker.bisections == 257 and checker.unproven == 1
    assert [(v.point, v.key, v.detail.get("unproven")) for v in found] == \
        [("hand", "keepout/body/between-ticks/unproven", True)]


# -- the reach bounds and what the checker watches -----------------------------------------------

def _chain(joints):
    """A pinocchio chain of (joint model, offset from the parent) with a frame 0.1 m past the last."""
    import pinocchio as pin

    m = pin.Model()
    parent = 0
    for jm, off in joints:
        parent = m.addJoint(parent, jm, pin.SE3(np.eye(3), np.asarray(off, float)), f"j{parent + 1}")
    m.addFrame(pin.Frame("tip", parent, 0, pin.SE3(np.eye(3), np.array([0.1, 0.0, 0.0])), pin.FrameType.OP_FRAME))
    return types.SimpleNamespace(model=m), m.getFrameId("tip")


def test_a_reach_bound_sums_the_link_offsets_from_each_joint_out_to_the_point():
    import pinocchio as pin

    arm, tip = _chain([(pin.JointModelRZ(), [0.0, 0.0, 0.5]), (pin.JointModelRY(), [0.3, 0.0, 0.0]),
                       (pin.JointModelRX(), [0.0, 0.4, 0.0])])
    # joint 3 is 0.1 from the tip, joint 2 0.4 + 0.1 from it, joint 1 0.3 + 0.4 + 0.1 (its own offset from the base not)
    assert np.allclose(reach_bounds(arm, tip), [0.8, 0.5, 0.1], rtol=0, atol=1e-15)


def test_a_reach_bound_is_refused_for_a_joint_that_is_not_revolute():
    import pinocchio as pin

    arm, tip = _chain([(pin.JointModelRZ(), [0.0, 0.0, 0.5]), (pin.JointModelPX(), [0.3, 0.0, 0.0])])
    with pytest.raises(ValueError, match="revolute joints only"):
        reach_bounds(arm, tip)


def test_a_capsules_reach_is_the_larger_of_its_ends_on_every_joint(seated, mpl):
    pairs = body_pairs(seated, mpl)
    assert {bp.capsule for bp in pairs} == set(CAPSULES)
    for bp in pairs:
        ra, rb = reach_bounds(mpl, bp.frame_a), reach_bounds(mpl, bp.frame_b)
        assert np.array_equal(bp.reach_a, ra) and np.array_equal(bp.reach_b, rb)
        assert np.array_equal(bp.reach, np.maximum(ra, rb)), bp.capsule
        assert (ra != rb).any()                        # (the ends differ: which one is larger matters)


def test_the_endpoint_keeps_no_clearance_when_the_setup_does_not_list_it(seated, mpl):
    """Without an endpoint table the endpoint is watched with radius 0: 1 mm from a box is clear,
    1 mm inside it a breach."""
    cfg = dataclasses.replace(only(seated), control_points=())
    (end,) = control_points(cfg, mpl)
    assert end.name == "endpoint" and end.radius == 0.0
    q = np.array(seated.start_q)
    p = mpl.endpoint(q)
    for gap, reported in ((1e-3, False), (-1e-3, True)):
        box = Box("probe", p + np.array([gap, -0.02, -0.02]), p + np.array([gap + 0.03, 0.02, 0.02]))
        c = dataclasses.replace(cfg, keepouts=(box,))
        found = [v for v in Checker(c, mpl).check(tick(q, q)) if v.what == "probe" and not v.detail.get("body")]
        assert bool(found) == reported, gap


@pytest.mark.parametrize("in_workspace", [True, False])
def test_a_listed_point_is_held_inside_the_workspace_exactly_when_its_table_says_so(seated, mpl, in_workspace):
    from qpsafe.config import ControlPointConfig

    q = np.array(seated.start_q)
    w = mpl.position(q, "wrist")
    ws = Box(seated.workspace.name, w - 0.5, w + np.array([0.5, 0.5, -0.01]))     # the wrist 1 cm above it
    cfg = dataclasses.replace(only(seated), workspace=ws, body=BodySetup(
        exemptions=tuple(Exemption(c, seated.workspace.name, "test") for c in CAPSULES)),
        control_points=(ControlPointConfig(frame="wrist", workspace=in_workspace),))
    points = {cp.name: cp for cp in control_points(cfg, mpl)}
    assert [f.name for f in points["wrist"].fixtures] == ([seated.workspace.name] if in_workspace else [])
    found = [v for v in Checker(cfg, mpl).check(tick(q, q)) if v.point == "wrist"]
    assert [v.kind for v in found] == (["workspace"] if in_workspace else [])
    if in_workspace:
        assert found[0].amount == pytest.approx(0.01, rel=1e-9)


def test_body_pairs_are_zoomed_only_where_a_breach_is_possible_by_default(seated, mpl):
    """zoom_below = 0 (the default): a capsule far from every box keeps its sampled bounds (its
    lower bound up to L/64 under the sample); zoom_below = 10 m zooms every pair to 1e-12 of its axis."""
    q = np.array(seated.start_q)
    p = mpl.endpoint(q)
    far = only(seated, Box("near", p + np.array([0.2, -0.05, -0.05]), p + np.array([0.3, 0.05, 0.05])))
    plain = Checker(far, mpl)
    lower, upper = plain.body_bounds(q)
    assert (lower >= 0.0).all() and (lower < 0.5).any()             # clear (some within 0.5 m): nothing to zoom
    assert (upper - lower).max() > 1e-4
    zoomed = Checker(far, mpl, zoom_below=10.0)
    lz, uz = zoomed.body_bounds(q)
    assert (uz - lz).max() < 1e-12 and np.allclose(uz, upper, rtol=0, atol=1e-9)


# -- the checks of a start pose and the floor of a start left breached ----------------------------

def test_a_start_is_refused_for_a_point_a_capsule_or_a_joint_and_accepted_on_a_face(seated, mpl):
    q = np.array(seated.start_q)
    p = mpl.endpoint(q)
    checker = Checker(only(seated), mpl)
    assert checker.start_violations(q) == []
    # the endpoint exactly on a keep-out's face (dyadic offsets: box_sd is exactly 0 there)
    on = Box("probe", p - np.array([0.125, 0.0625, 0.0625]), p + np.array([0.0, 0.0625, 0.0625]))
    ck = Checker(only(seated, on, exempt=[(c, "probe") for c in CAPSULES]), mpl)
    assert float(ck.pair_clearances(q)[-1]) == 0.0
    assert ck.start_violations(q) == []
    inside = Box("probe", on.lo, on.hi + np.array([1e-6, 0.0, 0.0]))
    ck = Checker(only(seated, inside, exempt=[(c, "probe") for c in CAPSULES]), mpl)
    assert ck.start_violations(q) == ["endpoint in probe"]
    # a capsule alone in a box (the hand's middle, beside it; the endpoint 8 cm away)
    qh = np.zeros(7)
    ends = mpl.capsule_ends(qh)
    k = next(i for i, c in enumerate(mpl.capsules) if c.name == "forearm")
    mid, r = (ends.a[k] + ends.b[k]) / 2, mpl.capsules[k].radius
    box = Box("probe", mid + np.array([-0.02, -0.01, r - 1e-3]), mid + np.array([0.02, 0.01, r + 0.02]))
    ck = Checker(only(seated, box), mpl)
    assert ck.start_violations(qh) == ["forearm in probe"]
    # a joint past its range, by a micro-radian, either side, every joint
    for j in range(7):
        for side in (1.0, -1.0):
            qj = q.copy()
            qj[j] = (mpl.q_max[j] + 1e-6) if side > 0 else (mpl.q_min[j] - 1e-6)
            assert checker.start_violations(qj) == ["joint out of range"], (j, side)
            qj[j] = mpl.q_max[j] if side > 0 else mpl.q_min[j]          # on the limit: a valid start
            assert checker.start_violations(qj) == [], (j, side)


def test_body_breaches_name_exactly_the_capsules_inside_and_body_clearances_are_the_lower_bounds(seated, mpl):
    q = np.zeros(7)
    ends = mpl.capsule_ends(q)
    k = next(i for i, c in enumerate(mpl.capsules) if c.name == "forearm")
    mid, r = (ends.a[k] + ends.b[k]) / 2, mpl.capsules[k].radius
    box = Box("probe", mid + np.array([-0.02, -0.01, r - 1e-3]), mid + np.array([0.02, 0.01, r + 0.02]))
    ck = Checker(only(seated, box), mpl)
    found = ck.body_breaches(q)
    assert [(c, f) for c, f, _ in found] == [("forearm", "probe")]
    assert found[0][2] == pytest.approx(-1e-3, rel=1e-6)
    lower, upper = ck.body_bounds(q)
    assert np.array_equal(ck.body_clearances(q), lower) and (lower <= upper).all()
    i = next(i for i, bp in enumerate(ck.body) if bp.capsule == "forearm" and bp.fixture.name == "probe")
    assert ck.body_clearances(q)[i] == pytest.approx(-1e-3, rel=1e-6)
    assert (np.delete(upper, i) > 0.005).all()                      # every other pair clear, and not listed


def test_a_start_left_breached_holds_that_pair_to_its_depth_and_the_others_to_zero(seated, mpl):
    """allow_start: the forearm starts 1 mm into a box; deeper is a breach, as deep or shallower not;
    the clear pairs keep the floor 0 (coming closer, still clear, is no breach)."""
    q = np.zeros(7)
    ends = mpl.capsule_ends(q)
    k = next(i for i, c in enumerate(mpl.capsules) if c.name == "forearm")
    mid, r = (ends.a[k] + ends.b[k]) / 2, mpl.capsules[k].radius
    box = Box("probe", mid + np.array([-0.02, -0.01, r - 1e-3]), mid + np.array([0.02, 0.01, r + 0.02]))
    ck = Checker(only(seated, box), mpl)
    assert [(c, f) for c, f, _ in ck.allow_start(q)] == [("forearm", "probe")]
    i = next(i for i, bp in enumerate(ck.body) if bp.capsule == "forearm" and bp.fixture.name == "probe")
    assert ck.body_floor[i] == pytest.approx(-1e-3, rel=1e-6)
    assert (np.delete(ck.body_floor, i) == 0.0).all()
    assert [v for v in ck.check(tick(q, q)) if v.detail.get("body")] == []      # as deep as it began
    for dz, reported in ((+5e-4, True), (-5e-4, False)):           # the box moved 0.5 mm down (deeper) / up
        deeper = Box("probe", box.lo - np.array([0.0, 0.0, dz]), box.hi)
        c2 = Checker(only(seated, deeper), mpl)
        c2.body_floor = ck.body_floor.copy()
        assert bool([v for v in c2.check(tick(q, q)) if v.detail.get("body")]) == reported, dz


# -- the second-order bound, where it is tight -------------------------------------------------------

def _wrist_arc(mpl, frame, q_deg, axis, sign, span=0.4):
    """Joint 7 alone turns ``frame`` on a circle whose radius is its reach bound (the link offset is
    at right angles to the axis): the arc's sagitta s is the second-order bound M/8 to 1 %. At the
    poses used here the bulge points along ``sign``·``axis`` (chosen so): returns the tick's ends,
    s, and the ends' and the middle's coordinates along that direction."""
    q = np.deg2rad(q_deg)
    qa, qb = q.copy(), q.copy()
    qa[6], qb[6] = -span / 2, span / 2
    pa, pm, pb = (mpl.position(x, frame) for x in (qa, q, qb))
    s = float(np.linalg.norm(pm - (pa + pb) / 2))
    return qa, qb, pa, s, max(sign * pa[axis], sign * pb[axis]), sign * pm[axis]


def _face_box(p_end, axis, sign, at, name="wall"):
    """A big box beside p_end whose face toward the arm is at sign·x_axis = ``at``."""
    lo, hi = p_end - 0.3, p_end + 0.3
    if sign > 0:
        lo[axis] = at
    else:
        hi[axis] = -at
    return Box(name, lo, hi)


@pytest.mark.parametrize("radius", [0.0, 0.002])
def test_the_second_order_bound_settles_a_clear_arc_at_once_and_misses_no_dip(seated, mpl, radius):
    """The endpoint's arc bulges s toward a face (0.93·s past its ends along x): with the face 1.2·s
    beyond the ends the arc is clear and the second-order bound proves it without a bisection; with
    the face 0.6·s beyond them the arc dips 0.33·s into the box, which is found, either way along it:
    the first bisection's sample, the arc's middle (τ = ½), as deep as it is there. The endpoint
    with a radius (its bulk, 2 mm): the same, the faces that much farther."""
    from qpsafe.config import ControlPointConfig

    axis, sign = 0, 1.0
    qa, qb, pa, s, ends, mid = _wrist_arc(mpl, "endpoint", [0, 0, 20, 120, 90, 30, 0], axis, sign)
    assert mid - ends > 0.9 * s and s > 1e-3
    exempt = [(c, "wall") for c in CAPSULES]

    def setup(gap):
        cfg = only(seated, _face_box(pa, axis, sign, ends + radius + gap), exempt=exempt)
        return dataclasses.replace(cfg, control_points=(ControlPointConfig(frame="endpoint", radius=radius),))

    clear = Checker(setup(1.2 * s), mpl)
    assert clear.points[0].radius == radius
    assert [v for v in clear.check(tick(qa, qb)) if v.what == "wall"] == []
    assert clear.bisections == 0
    for a, b in ((qa, qb), (qb, qa)):
        dip = Checker(setup(0.6 * s), mpl)
        found = [v for v in dip.check(tick(a, b)) if v.what == "wall"]
        assert [(v.key, v.tau) for v in found] == [("keepout/between-ticks/arc", 0.5)], found
        assert found[0].amount == pytest.approx(mid - ends - 0.6 * s, rel=0.0, abs=1e-12)


def _swapped(mpl):
    """The same arm with every capsule's ends named the other way round (frame_a ↔ frame_b)."""
    return dataclasses.replace(mpl, capsules=tuple(dataclasses.replace(c, frame_a=c.frame_b, frame_b=c.frame_a)
                                                   for c in mpl.capsules))


@pytest.mark.parametrize("swap", [False, True])
def test_the_capsules_second_order_bound_settles_a_clear_arc_at_once_and_misses_no_dip(seated, mpl, swap):
    """The same for the hand capsule's fingertips, their arc bulging straight down (joint 7 turns
    them; the wrist end stays on its axis): the face 1.2·s below the fingertip ball, clear without a
    bisection; 0.6·s below it, a dip found, either way along the arc — whichever end of the capsule
    is its frame_a (the bound is the capsule's, not its first end's)."""
    arm = _swapped(mpl) if swap else mpl
    axis, sign = 2, -1.0
    qa, qb, pa, s, ends, mid = _wrist_arc(mpl, "hand.b", [0, 0, 60, 90, 90, -30, 0], axis, sign)
    assert mid - ends > 0.99 * s and s > 1e-3
    r = next(c.radius for c in mpl.capsules if c.name == "hand")
    exempt = [("upper_arm", "wall"), ("forearm", "wall")]
    clear = Checker(only(seated, _face_box(pa, axis, sign, ends + r + 1.2 * s), exempt=exempt), arm)
    assert [v for v in clear.check(tick(qa, qb)) if v.what == "wall"] == []
    assert clear.bisections == 0
    for a, b in ((qa, qb), (qb, qa)):
        dip = Checker(only(seated, _face_box(pa, axis, sign, ends + r + 0.6 * s), exempt=exempt), arm)
        found = [v for v in dip.check(tick(a, b)) if v.what == "wall"]
        assert [(v.point, v.key, v.tau) for v in found] == [("hand", "keepout/body/between-ticks", 0.5)], found
        assert found[0].amount == pytest.approx(mid - ends - 0.6 * s, rel=0.0, abs=1e-12)   # the ball's depth there


@pytest.mark.parametrize("swap", [False, True])
def test_the_fingertips_leaving_the_workspace_only_mid_arc_are_found_and_a_clear_arc_settled(seated, mpl, swap):
    """The workspace's floor 0.6·s below the fingertip ball's lowest end: the arc (bulging s down)
    takes the ball 0.4·s out of the workspace mid-tick: found, either way along it; the floor 1.2·s
    below: clear, settled by the second-order bound without a bisection (whichever end is frame_a)."""
    arm = _swapped(mpl) if swap else mpl
    axis, sign = 2, -1.0
    qa, qb, pa, s, ends, mid = _wrist_arc(mpl, "hand.b", [0, 0, 60, 90, 90, -30, 0], axis, sign)
    r = next(c.radius for c in mpl.capsules if c.name == "hand")

    def setup(gap):
        lo, hi = np.full(3, -1.5), np.full(3, 1.5)
        lo[axis] = -(ends + r + gap)                                  # the floor, below the ball
        return dataclasses.replace(only(seated), workspace=Box(seated.workspace.name, lo, hi))

    clear = Checker(setup(1.2 * s), arm)
    assert [v for v in clear.check(tick(qa, qb)) if v.detail.get("body")] == []
    assert clear.bisections == 0
    for a, b in ((qa, qb), (qb, qa)):
        out = Checker(setup(0.6 * s), arm)
        found = [v for v in out.check(tick(a, b)) if v.detail.get("body")]
        assert [(v.point, v.key, v.tau) for v in found] == [("hand", "workspace/body/between-ticks", 0.5)], found
        assert found[0].amount == pytest.approx(mid - ends - 0.6 * s, rel=0.0, abs=1e-12)


@pytest.mark.parametrize("body", [False, True])
def test_an_exhausted_budget_reports_the_bound_of_the_interval_it_stopped_on(seated, mpl, monkeypatch, body):
    """With no bisection allowed, the finding is the whole tick's bound: at τ = ½, as deep as
    ρ/2 − min(c(0), c(1)) (the Lipschitz bound's least value on the interval), marked unproven."""
    import qpsafe.fuzz.invariants as inv

    monkeypatch.setattr(inv, "BODY_BISECTIONS" if body else "MAX_BISECTIONS", 0)
    frame = "hand.b" if body else "endpoint"
    qa, qb, pa, s, ends, mid = _wrist_arc(mpl, frame, [0, 0, 60, 90, 90, -30, 0], 2, -1.0)
    qb = qb.copy()
    qb[6] += 0.05                                                     # unequal ends
    r = next(c.radius for c in mpl.capsules if c.name == "hand") if body else 0.0
    box = _face_box(pa, 2, -1.0, ends + r + 0.6 * s)
    exempt = [(c, "wall") for c in CAPSULES if not (body and c == "hand")]
    ck = Checker(only(seated, box, exempt=exempt), mpl)
    if body:
        i = next(i for i, bp in enumerate(ck.body) if bp.capsule == "hand" and bp.fixture.name == "wall")
        c0, c1 = ck.body_bounds(qa)[0][i], ck.body_bounds(qb)[0][i]
        rho = float(ck.body[i].reach @ np.abs(qb - qa))
    else:
        i = [k for k, (p, f) in enumerate(ck._pairs) if ck.points[p].fixtures[f].name == "wall"][0]
        c0, c1 = ck.pair_clearances(qa)[i], ck.pair_clearances(qb)[i]
        rho = float(ck._reach[i] @ np.abs(qb - qa))
    for a, b in ((qa, qb), (qb, qa)):                                 # the lesser end first, then last
        found = [v for v in ck.check(tick(a, b)) if v.what == "wall" and bool(v.detail.get("body")) == body]
        assert len(found) == 1 and found[0].detail.get("unproven") and found[0].tau == 0.5
        assert found[0].amount == pytest.approx(rho / 2 - min(c0, c1), rel=1e-12)
    assert abs(c0 - c1) > 1e-4                                        # (the lesser end counts)


def test_a_capsules_reach_is_the_larger_of_its_ends_whichever_end_is_a(seated, mpl):
    swapped = types.SimpleNamespace(model=mpl.model, capsules=tuple(
        dataclasses.replace(c, frame_a=c.frame_b, frame_b=c.frame_a) for c in mpl.capsules))
    for bp in body_pairs(seated, swapped):
        ra, rb = reach_bounds(mpl, bp.frame_a), reach_bounds(mpl, bp.frame_b)
        assert np.array_equal(bp.reach, np.maximum(ra, rb)), bp.capsule
        assert (ra > rb).any()                         # (here a is the far end)


@pytest.mark.parametrize("depth", [2e-9, 1e-3])
def test_the_hands_wrist_end_past_the_workspace_is_reported(seated, mpl, depth):
    """The hanging hand's upper (wrist) end ball past the workspace's +y face, its fingertips
    inside: the capsule is outside by that depth (both end balls must be inside)."""
    q = np.zeros(7)
    ends = mpl.capsule_ends(q)
    k = next(i for i, c in enumerate(mpl.capsules) if c.name == "hand")
    a, b, r = ends.a[k], ends.b[k], mpl.capsules[k].radius
    assert a[1] > b[1] + 0.15
    lo, hi = np.full(3, -1.5), np.full(3, 1.5)
    hi[1] = a[1] + r - depth
    cfg = dataclasses.replace(only(seated), workspace=Box(seated.workspace.name, lo, hi))
    found = [v for v in Checker(cfg, mpl).check(tick(q, q)) if v.detail.get("body")]
    assert [(v.point, v.kind) for v in found] == [("hand", "workspace")]
    assert found[0].amount == pytest.approx(depth, rel=1e-6, abs=0.0)


@pytest.mark.parametrize("axis", range(3))
def test_a_non_finite_v_cmd_is_reported_on_every_axis(seated, mpl, axis):
    from types import SimpleNamespace

    q = np.array(seated.start_q)
    v = np.zeros(3)
    v[axis] = np.nan
    t = dataclasses.replace(tick(q, q), record=SimpleNamespace(v_cmd=v, fault=None, path="paper"))
    assert "non-finite" in [x.kind for x in Checker(only(seated), mpl).check(t)]


@pytest.mark.parametrize("joint", range(7))
def test_a_joint_speed_finding_is_as_large_as_the_excess(seated, mpl, joint):
    q = np.array(seated.start_q)
    checker = Checker(only(seated), mpl)
    qd = np.zeros(7)
    qd[joint] = -1.25 * checker.vmax[joint]
    (v,) = [x for x in checker.check(tick(q, q, qd)) if x.kind == "joint-velocity"]
    assert v.what == f"joint{joint + 1}"
    assert v.amount == pytest.approx(0.25 * checker.vmax[joint], rel=1e-6, abs=0.0)


# -- what a tick's findings say, and what the checker keeps between ticks ----------------------------

def test_a_start_left_breached_is_held_at_the_ticks_ends_only(seated, mpl):
    """allow_start: a pair left breached by the start is held to its start depth at a tick's end
    only (at its floor the path bound could settle only by bisecting to the tolerance): the
    fingertip ball starts 0.3·s into a box and its arc dips 0.9·s deeper mid-tick, back to its start
    depth at the end: not reported, and its path not searched."""
    axis, sign = 2, -1.0
    qa, qb, pa, s, ends, mid = _wrist_arc(mpl, "hand.b", [0, 0, 60, 90, 90, -30, 0], axis, sign)
    r = next(c.radius for c in mpl.capsules if c.name == "hand")
    ck = Checker(only(seated, _face_box(pa, axis, sign, ends + r - 0.3 * s),
                      exempt=[("upper_arm", "wall"), ("forearm", "wall")]), mpl)
    (start,) = ck.allow_start(qa)
    assert start[:2] == ("hand", "wall") and start[2] == pytest.approx(-0.3 * s, rel=1e-6)
    i = next(i for i, bp in enumerate(ck.body) if bp.capsule == "hand" and bp.fixture.name == "wall")
    assert ck.body_bounds(qb)[1][i] - ck.body_floor[i] >= -1e-12        # back at (or above) its start depth
    assert mid - ends > 0.9 * s                                       # the arc: 0.9·s deeper mid-tick
    assert [v for v in ck.check(tick(qa, qb)) if v.detail.get("body")] == []
    assert ck.bisections == 0


def test_least_body_is_each_capsules_least_lower_bound_at_the_ticks_ends(seated, mpl):
    """least_body (the campaigns' per-capsule minimum): per capsule, the least of its pairs' proven
    lower bounds at the end of every tick checked so far, whichever pair and tick it came from
    (zoomed here: exact to 1e-12 of the axis)."""
    q0 = np.zeros(7)
    ends = mpl.capsule_ends(q0)
    k = next(i for i, c in enumerate(mpl.capsules) if c.name == "forearm")
    mid, r = (ends.a[k] + ends.b[k]) / 2, mpl.capsules[k].radius
    near = Box("near", mid + np.array([-0.02, -0.01, r + 0.01]), mid + np.array([0.02, 0.01, r + 0.05]))
    far = Box("far", mid + np.array([-0.02, -0.01, r + 0.20]), mid + np.array([0.02, 0.01, r + 0.25]))
    ck = Checker(only(seated, near, far), mpl, zoom_below=1.0)
    q1 = q0.copy()
    q1[0] = 0.3                                                       # turned away from the boxes
    ticks = [tick(q0, q0), tick(q0, q1), tick(q1, q1)]
    seen = {}
    for t in ticks:
        assert [v for v in ck.check(t) if v.detail.get("body")] == []
        lower = Checker(only(seated, near, far), mpl, zoom_below=1.0).body_bounds(t.q_next)[0]
        for bp, c in zip(ck.body, lower):
            seen[bp.capsule] = min(seen.get(bp.capsule, np.inf), float(c))
    assert set(ck.least_body) == set(CAPSULES) and ck.least_body == seen
    assert ck.least_body["forearm"] == pytest.approx(0.01, rel=1e-9)   # the near box, from the first tick
    forearm = [float(c) for bp, c in zip(ck.body, Checker(only(seated, near, far), mpl, zoom_below=1.0).body_bounds(q1)[0])
               if bp.capsule == "forearm"]
    assert min(forearm) > 0.0105 and forearm[-1] > forearm[0]         # (neither the last tick's nor its last pair's)


def test_a_findings_tau_is_the_ticks_end_unless_it_lies_between_ticks_and_a_monitor_finding_has_no_size(seated, mpl):
    """Findings of the tick's end (the outputs, a joint's speed and position, the monitor's record)
    are at τ = 1; a monitor finding has no amount: 0."""
    from types import SimpleNamespace

    q = np.array(seated.start_q)
    q1 = q.copy()
    q1[3] = mpl.q_max[3] + 1e-3
    qd = np.zeros(7)
    qd[2] = 2.0 * float(np.broadcast_to(seated.controller.max_joint_velocity, 7)[2])
    t = dataclasses.replace(tick(q, q1, qd), record=SimpleNamespace(path="qp", v_cmd=np.array([np.nan, 0.0, 0.0]),
                                                                    fault=None))
    found = {v.kind: v for v in Checker(only(seated), mpl).check(t)}
    assert set(found) == {"non-finite", "joint-velocity", "joint-position", "monitor"}
    assert all(v.tau == 1.0 for v in found.values())
    assert found["monitor"].amount == 0.0 and found["monitor"].what == "path 'qp' in paper mode"
    assert found["joint-position"].amount == pytest.approx(1e-3 - 1e-9, rel=1e-9)


def test_a_tick_that_starts_where_the_last_ended_reuses_that_poses_clearances(seated, mpl, through_check_many):
    """The checker keeps the clearances of the last true pose: a tick that starts where the last one
    ended gives the findings (and bisections) of a fresh checker, and that pose's clearances are not
    computed again: one set per tick, at its end (the first tick: at both ends). Through check_many
    the ends' come from its screen (no call), the first start's from these two methods."""
    axis, sign = 0, 1.0
    qa, qb, pa, s, ends, mid = _wrist_arc(mpl, "endpoint", [0, 0, 20, 120, 90, 30, 0], axis, sign)
    cfg = only(seated, _face_box(pa, axis, sign, ends + 0.6 * s), exempt=[(c, "wall") for c in CAPSULES])
    ck = Checker(cfg, mpl)
    calls = []
    for name in ("pair_clearances", "body_bounds"):
        real = getattr(ck, name)

        def counted(q, *rest, _real=real, _name=name):
            if not rest:
                calls.append((_name, tuple(q)))
            return _real(q, *rest)

        setattr(ck, name, counted)
    key = lambda found: [(v.key, v.what, v.point, v.amount, v.tau) for v in found]   # noqa: E731
    for k, (a, b) in enumerate(((qa, qa), (qa, qb), (qb, qa), (qa, qa))):
        fresh = Checker(cfg, mpl)
        before = ck.bisections
        del calls[:]
        got, want = ck.check(tick(a, b)), fresh.check(tick(a, b))
        assert key(got) == key(want) and ck.bisections - before == fresh.bisections, k
        one = [("pair_clearances", tuple(b)), ("body_bounds", tuple(b))]
        assert sorted(calls) == sorted(one * (1 + (k == 0)) if through_check_many == "check" else one * (k == 0)), k
        assert bool(want) == (k in (1, 2))                              # (the arc dips into the wall both ways)


# -- the bisection rule's two thresholds, at their values ---------------------------------------------

def _turn(R, rho):
    """The joint-1 turn a (from q_1 = 0) whose bound R·a rounds to exactly rho."""
    a = rho / R
    for _ in range(100):
        if R * a == rho:
            return a
        a = np.nextafter(a, np.inf if R * a < rho else -np.inf)
    raise AssertionError(rho)


def _inside(seated, mpl, body):
    """q (q_1 = 0) and a checker whose one box holds the endpoint 1 µm inside its top face (body
    False), or the forearm 1 mm into its bottom face (body True); the index of that pair."""
    q = np.array(seated.start_q, float)
    q[0] = 0.0
    if not body:
        p = mpl.endpoint(q)
        box = Box("probe", p - 0.05, p + np.array([0.05, 0.05, 1e-6]))
        ck = Checker(dataclasses.replace(only(seated, box, exempt=[(c, "probe") for c in CAPSULES]),
                                         control_points=()), mpl)
        return q, ck, [k for k, (i, j) in enumerate(ck._pairs) if ck.points[i].fixtures[j].name == "probe"][0]
    ends = mpl.capsule_ends(q)
    k = next(i for i, c in enumerate(mpl.capsules) if c.name == "forearm")
    mid, r = (ends.a[k] + ends.b[k]) / 2, mpl.capsules[k].radius
    box = Box("probe", mid + np.array([-0.05, -0.01, r - 1e-3]), mid + np.array([0.05, 0.01, r + 0.02]))
    ck = Checker(only(seated, box, exempt=[("upper_arm", "probe"), ("hand", "probe")]), mpl)
    return q, ck, next(i for i, bp in enumerate(ck.body) if bp.fixture.name == "probe")


@pytest.mark.parametrize("body", [False, True])
def test_a_piece_whose_reach_bound_is_the_tolerance_is_not_bisected(seated, mpl, body):
    """"down to ρ ≤ TOLERANCE": a tick that moves the point (or the capsule) inside a box by a
    bound ρ of exactly 1e-9 m is not searched between its ends (they are the tick's own findings);
    one ulp more and it is bisected, its middle sample (inside) reported."""
    q, ck, i = _inside(seated, mpl, body)
    reach = ck.body[i].reach[0] if body else ck.points[0].reach[0]
    for rho, bisected in ((TOLERANCE, False), (np.nextafter(TOLERANCE, 1.0), True)):
        qb = q.copy()
        qb[0] = _turn(float(reach), rho)
        ck.bisections = 0
        if body:
            ca, cb = (float(ck.body_bounds(x)[0][i]) for x in (q, qb))
            found = ck.body_path_minimum(i, q, qb, ca, cb)
            depth = float(ck.body_bounds(q + 0.5 * (qb - q))[1][i])
        else:
            ca, cb = (float(ck.pair_clearances(x)[i]) for x in (q, qb))
            found = ck.path_minimum(0, 1, q, qb, ca, cb)
            depth = float(ck.pair_clearances(q + 0.5 * (qb - q))[i])
        assert max(ca, cb) < -0.9e-6
        if bisected:
            assert found == (0.5, depth, True) and ck.bisections == 1
        else:
            assert found is None and ck.bisections == 0


@pytest.mark.parametrize("body", [False, True])
def test_a_piece_whose_lipschitz_bound_is_exactly_minus_the_tolerance_is_settled(seated, mpl, body):
    """The bisection rule on the end clearances it is given: (c_a + c_b − ρ)/2 ≥ −TOLERANCE settles
    the piece, at exactly −1e-9 too; one ulp below it the piece is bisected (here the point, or the
    capsule, lies inside the box, so its middle sample is reported)."""
    q, ck, i = _inside(seated, mpl, body)
    reach = ck.body[i].reach[0] if body else ck.points[0].reach[0]
    qb = q.copy()
    qb[0] = 3e-9 / reach
    rho = float(reach) * qb[0]                                         # ρ = R_1·|Δq_1|, the one joint moved
    assert 2e-9 < rho < 4e-9
    cb = rho - 2 * TOLERANCE
    assert 0.5 * (0.0 + cb - rho) == -TOLERANCE                       # (exact: the operands are within 2x)
    for c1, settled in ((cb, True), (np.nextafter(cb, -1.0), False)):
        ck.bisections = 0
        found = ck.body_path_minimum(i, q, qb, 0.0, c1) if body else ck.path_minimum(0, 1, q, qb, 0.0, c1)
        if settled:
            assert found is None and ck.bisections == 0
        else:
            assert found[0] == 0.5 and found[1] < -0.9e-6 and found[2] and ck.bisections == 1


@pytest.mark.parametrize("body", [False, True])
def test_a_tick_is_searched_exactly_when_its_lipschitz_bound_is_below_minus_the_tolerance(seated, mpl, body):
    """A large motion of every joint (1 rad each: the second-order bound, M/8 > the clearances, can
    settle nothing) high above a floor: with the floor placed so that (c(0) + c(1) − ρ)/2 = −0.75e-9
    the tick is settled at once, with no bisection; at −1.25e-9 it is bisected once (its halves are
    then settled: the path is clear far above the floor). The endpoint's path, or the hand's
    (zoomed: its clearance exact)."""
    qa = np.array([0.5, -1.0, 0.0, 0.5, -0.5, -0.5, -0.5])
    qb = qa + 1.0

    def setup(top):
        ws = Box(seated.workspace.name, np.full(3, -100.0), np.full(3, 100.0))
        floor = Box("floor", np.array([-50.0, -50.0, -60.0]), np.array([50.0, 50.0, top]))
        watched = ("hand",) if body else ()
        return dataclasses.replace(seated, keepouts=(floor,), workspace=ws, control_points=(), body=BodySetup(
            exemptions=tuple(Exemption(c, "floor", "test") for c in CAPSULES if c not in watched)))

    def clearances(ck):
        if body:
            i = next(i for i, bp in enumerate(ck.body) if bp.fixture.name == "floor")
            return [float(ck.body_bounds(q)[0][i]) for q in (qa, qb)], float(ck.body[i].reach @ np.abs(qb - qa))
        i = next(k for k, (p, f) in enumerate(ck._pairs) if ck.points[p].fixtures[f].name == "floor")
        return [float(ck.pair_clearances(q)[i]) for q in (qa, qb)], float(ck._reach[i] @ np.abs(qb - qa))

    (c0, c1), rho = clearances(Checker(setup(-10.0), mpl, zoom_below=100.0))
    assert min(c0, c1) > 1.0 and rho > 2.9
    for bound, bisections in ((-0.75e-9, 0), (-1.25e-9, 1)):
        top = (c0 + c1 - rho - 2 * bound) / 2 - 10.0                 # each clearance is its height above the floor
        ck = Checker(setup(top), mpl, zoom_below=100.0)
        (d0, d1), _ = clearances(ck)
        assert 0.5 * (d0 + d1 - rho) == pytest.approx(bound, rel=0.0, abs=1e-14)
        assert [v for v in ck.check(tick(qa, qb)) if v.what == "floor"] == []
        assert ck.bisections == bisections, bound


@pytest.mark.parametrize("body", [False, True])
def test_a_dip_on_a_tick_whose_ends_mirror_each_other_is_found(seated, mpl, body):
    """Joint 1 turns the outstretched arm (q = 0, along −y) from −0.3 to +0.3 rad, every other joint at
    0 (the tick's ends mirror each other, q' = −q): the endpoint (or the hand's fingertip ball) swings
    on a horizontal circle whose middle bulges s toward a face 0.6·s beyond its nearer end: it dips
    0.4·s in at the arc's middle (τ = ½), found there at that depth."""
    frame = "hand.b" if body else "endpoint"
    qa, qb = np.zeros(7), np.zeros(7)
    qa[0], qb[0] = -0.3, 0.3
    ya = min(mpl.position(qa, frame)[1], mpl.position(qb, frame)[1])   # the end nearer the face
    s = ya - mpl.position(np.zeros(7), frame)[1]                       # the bulge toward −y past it
    r = next(c.radius for c in mpl.capsules if c.name == "hand") if body else 0.0
    face = ya - r - 0.6 * s
    box = Box("wall", np.array([-0.5, face - 0.3, -0.4]), np.array([0.5, face, 0.4]))
    exempt = [(c, "wall") for c in CAPSULES if not (body and c == "hand")]
    ck = Checker(dataclasses.replace(only(seated, box, exempt=exempt), control_points=()), mpl)
    found = [v for v in ck.check(tick(qa, qb)) if v.what == "wall"]
    assert [(v.point, v.tau, bool(v.detail.get("body"))) for v in found] == [("hand" if body else "endpoint", 0.5, body)]
    assert found[0].amount == pytest.approx(0.4 * s, rel=1e-9)


def test_a_capsule_touching_a_box_is_no_breach_of_a_start_whatever_its_lower_bound(seated, mpl):
    """A breach is a sample inside (module docstring: a false alarm cannot come from the bounds): the
    outstretched forearm's top exactly at a box's bottom face, its sampled clearance ≥ 0 (to
    rounding) and its proven lower bound 16^-10 of the axis below 0, is not a breached start:
    body_breaches lists nothing, start_violations accepts it, allow_start's floor stays 0."""
    q = np.zeros(7)
    ends = mpl.capsule_ends(q)
    k = next(i for i, c in enumerate(mpl.capsules) if c.name == "forearm")
    top = max(ends.a[k][2], ends.b[k][2]) + mpl.capsules[k].radius
    lid = Box("lid", np.array([-0.1, -0.6, top]), np.array([0.1, -0.25, top + 0.25]))   # over the whole axis
    ck = Checker(only(seated, lid, exempt=[("upper_arm", "lid"), ("hand", "lid")]), mpl)
    i = next(i for i, bp in enumerate(ck.body) if bp.fixture.name == "lid")
    lower, upper = ck.body_bounds(q)
    assert 0.0 <= upper[i] < 1e-15 and -1e-12 < lower[i] < 0.0
    assert ck.body_breaches(q) == [] and ck.start_violations(q) == []
    assert ck.allow_start(q) == [] and (ck.body_floor == 0.0).all()


@pytest.mark.parametrize("path", ["qp", "fallback"])
def test_a_monitored_branch_may_leave_a_row_short_by_the_tolerance_and_no_more(path):
    """"on 'qp' and 'fallback' every linear row must hold (min_slack ≥ −TOLERANCE)": exactly −1e-9
    accepted, one ulp below refused (as a bypass)."""
    from types import SimpleNamespace

    from qpsafe.fuzz.invariants import monitor_bypassed

    why = None if path == "qp" else "linear check"
    rec = lambda slack: SimpleNamespace(path=path, why=why, min_slack=slack)   # noqa: E731
    assert monitor_bypassed(rec(-TOLERANCE), "qp") is None
    assert "broken row" in monitor_bypassed(rec(np.nextafter(-TOLERANCE, -1.0)), "qp")


def test_a_branch_that_is_not_monitored_is_a_bypass_whatever_reason_it_gives():
    from types import SimpleNamespace

    from qpsafe.fuzz.invariants import monitor_bypassed

    for path in ("raw-solver", "qp2", "paper"):
        rec = SimpleNamespace(path=path, why="the solver said so", min_slack=0.0)
        assert monitor_bypassed(rec, "qp") == f"path {path!r} is not a monitored branch"


@pytest.mark.parametrize("between", [False, True])
def test_a_body_findings_detail_is_the_ticks_dt_rate_and_asked_speed(seated, mpl, between):
    """A capsule's finding (class body, or body/between-ticks) says the tick's dt, its rate 1/dt and
    the asked speed |v_des|."""
    if between:
        axis, sign = 2, -1.0
        qa, qb, pa, s, ends, mid = _wrist_arc(mpl, "hand.b", [0, 0, 60, 90, 90, -30, 0], axis, sign)
        r = next(c.radius for c in mpl.capsules if c.name == "hand")
        cfg = only(seated, _face_box(pa, axis, sign, ends + r + 0.6 * s), exempt=[("upper_arm", "wall"), ("forearm", "wall")])
    else:
        qa = qb = np.zeros(7)
        ends = mpl.capsule_ends(qa)
        k = next(i for i, c in enumerate(mpl.capsules) if c.name == "forearm")
        mid, r = (ends.a[k] + ends.b[k]) / 2, mpl.capsules[k].radius
        cfg = only(seated, Box("wall", mid + np.array([-0.02, -0.01, r - 1e-3]), mid + np.array([0.02, 0.01, r + 0.02])))
    t = dataclasses.replace(tick(qa, qb), dt=0.008, v_des=np.array([0.03, 0.0, -0.04]))
    (v,) = [v for v in Checker(cfg, mpl).check(t) if v.detail.get("body")]
    assert v.key == ("keepout/body/between-ticks" if between else "keepout/body")
    assert v.detail["dt"] == 0.008 and v.detail["rate"] == pytest.approx(125.0, rel=1e-12)
    assert v.detail["speed_des"] == pytest.approx(0.05, rel=1e-12)


@pytest.mark.parametrize("who", ["endpoint", "hand", "hand, ends swapped"])
def test_a_dip_past_the_nearer_end_of_an_uneven_arc_is_found_either_way(seated, mpl, who):
    """Joint 7 turns −0.2 → +0.3 rad: the arc's ends lie at unequal distances from the face (the far
    one 2.7 mm farther for the endpoint, 4.6 mm for the fingertips), which is 1 mm (the fingertips:
    3 mm) beyond the nearer end: the arc's bulge dips in past it. Found either way along the arc, by the first bisection
    (τ = ½), as deep as the pose there — the second-order bound uses the nearer end's faces,
    whichever end of the tick (and of the capsule) that is."""
    body = who != "endpoint"
    frame, q_deg, axis, sign = ("hand.b", [0, 0, 60, 90, 90, -30, 0], 2, -1.0) if body else \
        ("endpoint", [0, 0, 20, 120, 90, 30, 0], 0, 1.0)
    q = np.deg2rad(q_deg)
    qa, qb = q.copy(), q.copy()
    qa[6], qb[6] = -0.2, 0.3
    x = lambda qq: sign * mpl.position(qq, frame)[axis]                # noqa: E731  (toward the face)
    near = max(x(qa), x(qb))
    assert near - min(x(qa), x(qb)) > 2.5e-3 and x(q) - near > 1.5e-3
    r = next(c.radius for c in mpl.capsules if c.name == "hand") if body else 0.0
    exempt = [(c, "wall") for c in CAPSULES if not (body and c == "hand")]
    gap = 3e-3 if body else 1e-3
    cfg = only(seated, _face_box(mpl.position(q, frame), axis, sign, near + r + gap), exempt=exempt)
    arm = _swapped(mpl) if who.endswith("swapped") else mpl
    for a, b in ((qa, qb), (qb, qa)):
        found = [v for v in Checker(cfg, arm).check(tick(a, b)) if v.what == "wall"]
        assert [(v.point, v.tau) for v in found] == [("hand" if body else "endpoint", 0.5)], found
        assert found[0].amount == pytest.approx(x(0.5 * (qa + qb)) - near - gap, rel=0.0, abs=1e-12)


@pytest.mark.parametrize("radius, reported", [(TOLERANCE, False), (1.5 * TOLERANCE, True)])
def test_a_tick_ending_exactly_one_nanometre_inside_the_points_bulk_is_allowed(seated, mpl, radius, reported):
    """The endpoint arrives (joint 1 turning it toward the box) exactly on a keep-out's face
    (dyadic offsets: its distance there is exactly 0), its radius 1e-9: c = −1e-9 at the tick's end,
    allowed (c ≥ −TOLERANCE), and nothing found on the way in; radius 1.5e-9: reported at τ = 1,
    1.5e-9 deep."""
    from qpsafe.config import ControlPointConfig

    q = np.array(seated.start_q)
    q1 = q.copy()
    q1[0] += 0.01
    p, p1 = mpl.endpoint(q), mpl.endpoint(q1)
    axis = int(np.argmax(np.abs(p1 - p)))
    side = np.sign((p1 - p)[axis])
    lo, hi = p1 - 0.0625, p1 + 0.0625
    w = 2.0 ** -10                                                    # (p1 ± w, their middle and half: exact)
    if side > 0:
        lo[axis], hi[axis] = p1[axis], p1[axis] + w                   # the box ahead of the endpoint, its face at p1
    else:
        lo[axis], hi[axis] = p1[axis] - w, p1[axis]
    cfg = dataclasses.replace(only(seated, Box("probe", lo, hi), exempt=[(c, "probe") for c in CAPSULES]),
                              control_points=(ControlPointConfig(frame="endpoint", radius=radius),))
    ck = Checker(cfg, mpl)
    i = next(k for k, (a, f) in enumerate(ck._pairs) if ck.points[a].fixtures[f].name == "probe")
    assert ck.pair_clearances(q1)[i] == -radius and ck.pair_clearances(q)[i] > 1e-3
    found = [v for v in ck.check(tick(q, q1)) if v.what == "probe"]
    assert [(v.tau, v.amount) for v in found] == ([(1.0, radius)] if reported else [])


@pytest.mark.parametrize("deeper, reported", [(TOLERANCE, False), (np.nextafter(TOLERANCE, 1.0), True)])
def test_a_start_left_breached_may_end_a_tick_one_nanometre_deeper_and_no_more(seated, mpl, deeper, reported):
    """The fingertip ball 2 nm into a box at both ends of its arc (0.9·s deeper mid-tick), the pair
    held to a floor (as allow_start sets one) exactly 1e-9 above its depth at the tick's end: allowed,
    and its path not searched; one ulp more: reported at the tick's end, at its depth."""
    axis, sign = 2, -1.0
    qa, qb, pa, s, ends, mid = _wrist_arc(mpl, "hand.b", [0, 0, 60, 90, 90, -30, 0], axis, sign)
    r = next(c.radius for c in mpl.capsules if c.name == "hand")
    ck = Checker(only(seated, _face_box(pa, axis, sign, ends + r - 2e-9),
                      exempt=[("upper_arm", "wall"), ("forearm", "wall")]), mpl)
    i = next(i for i, bp in enumerate(ck.body) if bp.capsule == "hand" and bp.fixture.name == "wall")
    end = float(ck.body_bounds(qb)[1][i])
    assert -2.1e-9 < end < -1.9e-9
    ck.body_floor[i] = end + deeper
    assert end - ck.body_floor[i] == -deeper                          # (exact: the operands are within 2x)
    found = [v for v in ck.check(tick(qa, qb)) if v.detail.get("body")]
    assert [(v.point, v.tau, v.amount) for v in found] == ([("hand", 1.0, -end)] if reported else [])
    assert ck.bisections == 0


@pytest.mark.parametrize("turn", [0.003, 0.004])
@pytest.mark.parametrize("who", ["endpoint", "hand", "hand, ends swapped"])
def test_a_path_sliding_half_a_nanometre_inside_a_face_costs_the_second_order_bounds_bisections(seated, mpl, who, turn):
    """Joint 1 turns the point (or the hand, its capsule level) by a few mrad, keeping its height, 0.5 nm
    inside a box's face: no sample is a breach, the Lipschitz bound settles no piece (its ρ·h ≫ 1e-9),
    and the second-order bound settles a piece of width h once M/8·h² ≤ 0.5e-9, M = R_1·Δq_1² (R_1: the
    point's reach, or the larger of the capsule's ends'): a full binary tree, 2^K − 1 bisections, K the
    least with M/8·4^−K ≤ 0.5e-9 (two turns: M/8 4^−K sits a quarter and three quarters of a factor 4
    below the threshold)."""
    body = who != "endpoint"
    if body:
        q = np.zeros(7)
        hand = next(i for i, c in enumerate(mpl.capsules) if c.name == "hand")
        z = mpl.capsule_ends(q).a[hand][2] + mpl.capsules[hand].radius
        lid = Box("lid", np.array([-1.4, -1.4, z - 0.5e-9]), np.full(3, 1.4))       # its bottom face
        cfg = only(seated, lid, exempt=[("upper_arm", "lid"), ("forearm", "lid")])
    else:
        q = np.deg2rad([40.0, 0, 20, 30, 0, 0, 0])
        lid = Box("lid", np.full(3, -1.4), np.array([1.4, 1.4, mpl.endpoint(q)[2] + 0.5e-9]))   # its top face
        cfg = only(seated, lid, exempt=[(c, "lid") for c in CAPSULES])
    ck = Checker(cfg, _swapped(mpl) if who.endswith("swapped") else mpl)
    R = next(bp.reach[0] for bp in ck.body if bp.fixture.name == "lid") if body else ck.points[0].reach[0]
    qb = q.copy()
    qb[0] += turn
    curv = R * turn ** 2 / 8                                           # M/8
    K = next(k for k in range(40) if curv * 4.0 ** -k <= 0.5e-9)
    assert curv * 4.0 ** -K < 0.4e-9 and curv * 4.0 ** (1 - K) > 0.7e-9   # (not at the threshold)
    assert [v for v in ck.check(tick(q, qb)) if v.what == "lid"] == []
    assert ck.bisections == 2 ** K - 1 and ck.unproven == 0


@pytest.mark.parametrize("body", [False, True])
def test_a_budget_exhausted_after_one_bisection_reports_the_bound_of_a_half(seated, mpl, monkeypatch, body):
    """A budget of one bisection on a path no bound settles (a point, or the hanging hand, sliding
    0.5 nm inside a face for 0.5 rad of joint 1): the tick is bisected once, then the first half
    searched exhausts it: the finding is that half's bound, at its middle (τ = ¼ or ¾), as deep as
    ρ_half/2 − min(c at its ends) with ρ_half = ρ/2, marked unproven."""
    import qpsafe.fuzz.invariants as inv

    monkeypatch.setattr(inv, "BODY_BISECTIONS" if body else "MAX_BISECTIONS", 1)
    if body:
        q = np.zeros(7)
        hand = next(i for i, c in enumerate(mpl.capsules) if c.name == "hand")
        z = mpl.capsule_ends(q).a[hand][2] + mpl.capsules[hand].radius
        lid = Box("lid", np.array([-1.4, -1.4, z - 0.5e-9]), np.full(3, 1.4))
        ck = Checker(only(seated, lid, exempt=[("upper_arm", "lid"), ("forearm", "lid")]), mpl)
        i = next(i for i, bp in enumerate(ck.body) if bp.fixture.name == "lid")
        clearance = lambda x: float(ck.body_bounds(x)[0][i])          # noqa: E731
        reach = ck.body[i].reach
    else:
        q, _ = _sliding()
        lid = Box("lid", np.full(3, -1.4), np.array([1.4, 1.4, mpl.endpoint(q)[2] + 0.5e-9]))
        ck = Checker(only(seated, lid, exempt=[(c, "lid") for c in CAPSULES]), mpl)
        i = next(k for k, (p, f) in enumerate(ck._pairs) if ck.points[p].fixtures[f].name == "lid")
        clearance = lambda x: float(ck.pair_clearances(x)[i])         # noqa: E731
        reach = ck._reach[i]
    qb = q.copy()
    qb[0] += 0.5
    rho = float(reach @ np.abs(qb - q))
    c = {t: clearance(q + t * (qb - q)) for t in (0.0, 0.5, 1.0)}
    found = [v for v in ck.check(tick(q, qb)) if v.what == "lid"]
    assert len(found) == 1 and found[0].detail.get("unproven") and found[0].tau in (0.25, 0.75)
    assert ck.bisections == 2 and ck.unproven == 1                    # one allowed, the next refused
    ends = (0.0, 0.5) if found[0].tau == 0.25 else (0.5, 1.0)
    assert found[0].amount == pytest.approx(rho / 4 - min(c[t] for t in ends), rel=1e-12)


def test_a_pair_held_to_a_start_floor_is_zoomed_only_below_that_floor(seated, mpl):
    """body_bounds zooms a pair where its samples cannot prove it above its floor: the forearm held to
    a start's floor 10 mm deep, now 8 mm clear of the box (its sampled lower bound L/64-ish below
    that, still above the floor), keeps the samples' bound; the pair 12 mm into the box (below its
    floor) is zoomed to 1e-12 of its axis."""
    q = np.zeros(7)
    ends = mpl.capsule_ends(q)
    k = next(i for i, c in enumerate(mpl.capsules) if c.name == "forearm")
    a, b, r = ends.a[k], ends.b[k], mpl.capsules[k].radius
    mid = (a + b) / 2
    for gap, zoomed in ((8e-3, False), (-12e-3, True)):
        box = Box("probe", mid + np.array([-0.02, -0.01, r + gap]), mid + np.array([0.02, 0.01, r + 0.05]))
        ck = Checker(only(seated, box, exempt=[("upper_arm", "probe"), ("hand", "probe")]), mpl)
        i = next(i for i, bp in enumerate(ck.body) if bp.fixture.name == "probe")
        ck.body_floor[i] = -10e-3                                     # (as allow_start sets it for a start 10 mm in)
        lower, upper = ck.body_bounds(q)
        sampled = segment_minimum(a[None], b[None], box.lo[None], box.hi[None], np.array([-np.inf]))
        assert upper[i] == pytest.approx(gap, abs=1e-12)
        if zoomed:
            assert upper[i] - lower[i] < 1e-12
        else:
            assert lower[i] == sampled[0][0] - r and -10e-3 < lower[i] < 8e-3 - 1e-3


def test_a_capsule_whose_clearance_is_exactly_zero_is_no_breach(seated, mpl):
    """The set-up's radius for the forearm set to exactly its axis' (zoomed) distance to a box above
    it: its clearance is exactly 0 (touching), not a breach (a breach is c < 0); a radius one ulp
    larger is."""
    q = np.zeros(7)
    ends = mpl.capsule_ends(q)
    k = next(i for i, c in enumerate(mpl.capsules) if c.name == "forearm")
    a, b = ends.a[k], ends.b[k]
    mid = (a + b) / 2
    box = Box("probe", mid + np.array([-0.02, -0.01, 0.03]), mid + np.array([0.02, 0.01, 0.08]))
    d = float(segment_minimum(a[None], b[None], box.lo[None], box.hi[None], np.array([np.inf]))[1][0])
    for radius, breached in ((d, False), (np.nextafter(d, 1.0), True)):
        cfg = only(seated, box, exempt=[("upper_arm", "probe"), ("hand", "probe")])
        cfg = dataclasses.replace(cfg, body=dataclasses.replace(cfg.body, radius=(("forearm", radius),)))
        ck = Checker(cfg, mpl)
        i = next(i for i, bp in enumerate(ck.body) if bp.fixture.name == "probe")
        assert ck.body[i].radius == radius
        assert ck.body_bounds(q)[1][i] == (0.0 if not breached else d - radius)
        assert [(c, f) for c, f, _ in ck.body_breaches(q)] == ([("forearm", "probe")] if breached else [])


@pytest.mark.parametrize("radius, reported", [(TOLERANCE, False), (1.5 * TOLERANCE, True)])
def test_a_mid_tick_sample_exactly_one_nanometre_inside_the_points_bulk_is_allowed(seated, mpl, radius, reported):
    """Joint 1 swings the outstretched endpoint from −0.3 to +0.3 rad; at the tick's middle (q = 0,
    the first bisection's sample) it touches a box's face exactly (dyadic box: its distance exactly
    0), elsewhere it is outside. Its radius 1e-9: that sample is at c = −1e-9 exactly, allowed, and
    nothing is found; radius 1.5e-9: found there, at τ = ½, 1.5e-9 deep."""
    from qpsafe.config import ControlPointConfig

    qa, qb = np.zeros(7), np.zeros(7)
    qa[0], qb[0] = -0.3, 0.3
    pm = mpl.endpoint(qa + 0.5 * (qb - qa))
    lo, hi = pm - 0.0625, pm + 0.0625
    lo[1], hi[1] = pm[1] - 2.0 ** -10, pm[1]                          # the box beyond it in −y, its face at pm
    cfg = dataclasses.replace(only(seated, Box("probe", lo, hi), exempt=[(c, "probe") for c in CAPSULES]),
                              control_points=(ControlPointConfig(frame="endpoint", radius=radius),))
    ck = Checker(cfg, mpl)
    i = next(k for k, (a, f) in enumerate(ck._pairs) if ck.points[a].fixtures[f].name == "probe")
    assert ck.pair_clearances(np.zeros(7))[i] == -radius and min(ck.pair_clearances(qa)[i], ck.pair_clearances(qb)[i]) > 0.1
    found = [(v.tau, v.amount) for v in ck.check(tick(qa, qb)) if v.what == "probe"]
    assert found == ([(0.5, radius)] if reported else [])


def test_a_capsules_mid_tick_sample_exactly_one_nanometre_below_its_floor_is_allowed(seated, mpl):
    """body_path_minimum (a pair's clearance less its floor): the hand swung by joint 1 through q = 0
    with its fingertip ball 2 nm into a box there, the pair's floor exactly 1e-9 above that depth:
    the first bisection's sample (τ = ½) is exactly −1e-9 below the floor, allowed; the search goes
    on and reports the deeper sample past it (the ball's deepest pose is not q = 0: the hand is
    1 cm off the joint's axis); one ulp more floor: that sample itself."""
    qa, qb = np.zeros(7), np.zeros(7)
    qa[0], qb[0] = -0.3, 0.3
    qm = qa + 0.5 * (qb - qa)
    k = next(i for i, c in enumerate(mpl.capsules) if c.name == "hand")
    face = mpl.capsule_ends(qm).b[k][1] - mpl.capsules[k].radius + 2e-9
    box = Box("wall", np.array([-0.5, face - 0.3, -0.4]), np.array([0.5, face, 0.4]))
    ck = Checker(dataclasses.replace(only(seated, box, exempt=[("upper_arm", "wall"), ("forearm", "wall")]),
                                     control_points=()), mpl)
    i = next(i for i, bp in enumerate(ck.body) if bp.fixture.name == "wall")
    ck.body_floor[i] = -1e-9
    middle = float(ck.body_bounds(qm)[1][i])
    assert -2.1e-9 < middle < -1.9e-9
    for deeper in (TOLERANCE, np.nextafter(TOLERANCE, 1.0)):
        ck.body_floor[i] = middle + deeper
        assert middle - ck.body_floor[i] == -deeper                     # (exact: the operands are within 2x)
        ca, cb = (float(ck.body_bounds(x)[0][i] - ck.body_floor[i]) for x in (qa, qb))
        assert min(ca, cb) > 0.01
        found = ck.body_path_minimum(i, qa, qb, ca, cb)
        if deeper == TOLERANCE:
            assert found[0] != 0.5 and found[1] < -deeper and found[2]
        else:
            assert found == (0.5, -deeper, True)


@pytest.mark.parametrize("radius, reported", [(TOLERANCE, False), (1.5 * TOLERANCE, True)])
def test_a_tick_ending_with_a_capsule_exactly_one_nanometre_in_is_allowed(seated, mpl, radius, reported):
    """Joint 1 brings the outstretched hand's fingertips (its capsule's end a here: the sample t = 0
    is that point exactly) onto a dyadic box's face (distance exactly 0), its radius 1e-9 (the
    set-up's radius table): c = −1e-9 exactly at the tick's end, allowed, and nothing found on the
    way in; radius 1.5e-9: reported at τ = 1, 1.5e-9 deep."""
    arm = _swapped(mpl)
    q0, qa = np.zeros(7), np.zeros(7)
    qa[0] = -0.01
    k = next(i for i, c in enumerate(arm.capsules) if c.name == "hand")
    tip = arm.capsule_ends(q0).a[k]
    lo, hi = tip - 0.0625, tip + 0.0625
    lo[1], hi[1] = tip[1] - 2.0 ** -10, tip[1]                        # the box beyond the fingertips in −y
    cfg = only(seated, Box("probe", lo, hi), exempt=[("upper_arm", "probe"), ("forearm", "probe")])
    cfg = dataclasses.replace(cfg, body=dataclasses.replace(cfg.body, radius=(("hand", radius),)))
    ck = Checker(cfg, arm)
    i = next(i for i, bp in enumerate(ck.body) if bp.fixture.name == "probe")
    assert ck.body_bounds(q0)[1][i] == -radius and ck.body_bounds(qa)[1][i] > 1e-4
    found = [(v.point, v.tau, v.amount) for v in ck.check(tick(qa, q0)) if v.what == "probe"]
    assert found == ([("hand", 1.0, radius)] if reported else [])


@pytest.mark.parametrize("joint", range(7))
def test_a_joint_speed_exactly_at_its_tolerated_limit_and_a_joint_exactly_at_its_tolerated_stop_are_allowed(
        seated, mpl, joint):
    """|q̇_i| = q̇max_i·(1 + VELOCITY_RTOL) exactly is allowed, one ulp more reported; q'_i = q_min,i −
    JOINT_TOLERANCE exactly is allowed, one ulp below reported."""
    from qpsafe.fuzz.invariants import JOINT_TOLERANCE, VELOCITY_RTOL

    checker = Checker(only(seated), mpl)
    q0 = np.array(seated.start_q)
    at = float(checker.vmax[joint] * (1.0 + VELOCITY_RTOL))
    for speed, reported in ((at, False), (np.nextafter(at, np.inf), True)):
        qd = np.zeros(7)
        qd[joint] = -speed
        assert ("joint-velocity" in [v.kind for v in checker.check(tick(q0, q0, qd))]) == reported, speed
    stop = mpl.q_min[joint] - JOINT_TOLERANCE
    for qj, reported in ((stop, False), (np.nextafter(stop, -np.inf), True)):
        q1 = q0.copy()
        q1[joint] = qj
        assert ("joint-position" in [v.kind for v in checker.check(tick(q1, q1))]) == reported, qj


def test_a_point_crossing_a_plate_between_ticks_is_found_with_no_capsule_watching_it(seated, mpl):
    """Every capsule exempted from a 2 mm plate: only the endpoint's own Lipschitz path bound sees the
    tunnel (both ends 5 cm clear), so a screen that weakened it (check_many) would miss it."""
    from .test_fuzz_checker_known_breaches import _arc

    qa, qm, qb = _arc(mpl, 0.25)
    pm = mpl.endpoint(qm)
    plate = Box("plate", pm - np.array([0.02, 0.001, 0.05]), pm + np.array([0.02, 0.001, 0.05]))
    ck = Checker(only(seated, plate, exempt=[(c, "plate") for c in CAPSULES]), mpl)
    assert not [bp for bp in ck.body if bp.fixture.name == "plate"]
    found = [v for v in ck.check(tick(qa, qb)) if v.what == "plate"]
    assert found and found[0].point == "endpoint" and found[0].key == "keepout/between-ticks/tunnel"
    assert ck.pair_clearances(qa).min() > 0.0 and ck.pair_clearances(qb).min() > 0.0


def test_a_run_that_does_not_chain_reports_each_breach_or_the_first(seated, mpl):
    """check_many on ticks that are not one chain goes tick by tick: every violating tick, or with
    ``first`` the first only (the campaigns' call)."""
    qa, qb = np.array(seated.start_q, float), np.array(seated.start_q, float)
    qb[0] = mpl.q_max[0] + 1e-3                        # past joint 1's range: a joint-position breach
    ticks = [tick(qa, qb), tick(qa, qa), tick(qa, qb)]
    every = Checker(only(seated), mpl).check_many(ticks)
    assert [i for i, _ in every] == [0, 2] and all(f[0].kind == "joint-position" for _, f in every)
    assert [i for i, _ in Checker(only(seated), mpl).check_many(ticks, first=True)] == [0]
