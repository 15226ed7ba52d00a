"""Exact boundaries of the paper law and the fixtures: a point exactly on a plane, exactly on a
footprint's edges and corners, on a box's faces; and the controller's input checks on every axis.

The rules (qpsafe.laws.paper, qpsafe.fixtures, docs/fixtures.md): eq. 12's slow-down applies when
0 ≤ d < d* and α ≥ 0, its push-back when 0 ≤ d < d_c* — so d = 0 (on the plane) gets both, d < 0
(past it) neither; the footprint is the CLOSED face rectangle; a box contains its faces.
"""

import itertools
import logging
import warnings

import numpy as np
import pytest

import qpsafe
from qpsafe.fixtures import Box, compile_planes
from qpsafe.laws.paper import PaperParams, paper_velocity

K = PaperParams(slowdown_distance=0.125, pushback_distance=0.03125, pushback_speed=1.0)   # binary fractions
WS = Box("ws", np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0]))
CUBE = Box("cube", np.array([3.0, 0.0, 0.0]), np.array([4.0, 1.0, 1.0]))
AXES = range(3)


def face(planes, label):
    return planes.labels.index(label)


@pytest.mark.parametrize("axis", AXES)
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_a_point_exactly_on_a_workspace_plane_is_slowed_and_pushed_back(axis, sign):
    planes = compile_planes(WS, [])
    e = face(planes, f"ws:{'+' if sign > 0 else '-'}{'xyz'[axis]}")
    p = np.zeros(3)
    p[axis] = sign * 1.0                      # d = 1 − 1 = 0 exactly
    v = np.zeros(3)
    v[axis] = sign * 0.25                     # straight at the plane: α = 0.25
    r = paper_velocity(p, v, planes, K)
    assert r.distance[e] == 0.0
    assert r.slowing[e] and r.pushing[e]
    # slow-down cancels the approach (1 − √0) and push-back adds the full speed s away from the plane
    assert r.v_cmd[axis] == pytest.approx(-sign * 1.0, abs=1e-15)
    # standing still on the plane: push-back alone, at full speed
    r0 = paper_velocity(p, np.zeros(3), planes, K)
    assert r0.pushing[e] and r0.slowing[e]             # α = 0 ≥ 0: the slow-down case applies, adds 0
    assert r0.v_cmd[axis] == pytest.approx(-sign * 1.0, abs=1e-15)


@pytest.mark.parametrize("axis", AXES)
def test_just_past_a_plane_the_law_adds_nothing(axis):
    planes = compile_planes(WS, [])
    p = np.zeros(3)
    p[axis] = np.nextafter(1.0, 2.0)          # the smallest step past the +axis plane: d < 0
    v = np.zeros(3)
    v[axis] = 0.25
    with warnings.catch_warnings():
        warnings.simplefilter("error")          # no invalid-value warning from a √ of d < 0 either
        r = paper_velocity(p, v, planes, K)
    e = face(planes, f"ws:+{'xyz'[axis]}")
    assert r.distance[e] < 0 and not r.slowing[e] and not r.pushing[e]
    assert r.v_cmd[axis] == 0.25


@pytest.mark.parametrize("axis", AXES)
def test_slowdown_and_pushback_distances_are_open_at_their_far_ends(axis):
    """d = d* exactly: no slow-down; d = d_c* exactly: no push-back (both zones are [0, d))."""
    planes = compile_planes(WS, [])
    e = face(planes, f"ws:+{'xyz'[axis]}")
    v = np.zeros(3)
    v[axis] = 0.25
    for dist, slow, push in ((K.slowdown_distance, False, False), (K.pushback_distance, True, False)):
        p = np.zeros(3)
        p[axis] = 1.0 - dist                  # exact in binary: d == dist
        r = paper_velocity(p, v, planes, K)
        assert r.distance[e] == dist
        assert (bool(r.slowing[e]), bool(r.pushing[e])) == (slow, push), dist


def _face_rectangle_corners(box, axis):
    """The four corners of the face rectangle(s) normal to axis, in the two tangent axes."""
    t = [a for a in AXES if a != axis]
    for u, w in itertools.product((box.lo[t[0]], box.hi[t[0]]), (box.lo[t[1]], box.hi[t[1]])):
        yield t, u, w


@pytest.mark.parametrize("axis", AXES)
@pytest.mark.parametrize("side", ["+", "-"])
def test_a_keepout_footprint_is_closed_on_all_four_edges_and_corners(axis, side):
    planes = compile_planes(WS, [CUBE])
    e = face(planes, f"cube:{side}{'xyz'[axis]}")
    off = 0.0625                               # in front of the face, inside d*
    normal = CUBE.hi[axis] + off if side == "+" else CUBE.lo[axis] - off
    mid = (CUBE.lo + CUBE.hi) / 2
    for t, u, w in _face_rectangle_corners(CUBE, axis):
        # the corner itself, then the midpoint of each of its two edges
        for pu, pw in ((u, w), (u, mid[t[1]]), (mid[t[0]], w)):
            p = np.zeros(3)
            p[axis], p[t[0]], p[t[1]] = normal, pu, pw
            assert planes.in_footprint(p)[e], (p, planes.labels[e])
            r = paper_velocity(p, np.zeros(3), planes, K)
            assert r.distance[e] == pytest.approx(off, abs=1e-15)
            # one ulp outside that edge: out of the footprint
            for a, val in ((t[0], pu), (t[1], pw)):
                if val in (CUBE.lo[a], CUBE.hi[a]):
                    q = p.copy()
                    q[a] = np.nextafter(val, -np.inf if val == CUBE.lo[a] else np.inf)
                    assert not planes.in_footprint(q)[e], (q, planes.labels[e])


@pytest.mark.parametrize("axis", AXES)
def test_a_keepout_face_acts_on_a_point_on_its_lower_edge(axis):
    """The behaviour the closed footprint gives: approach toward the face is slowed at its edges."""
    planes = compile_planes(WS, [CUBE])
    e = face(planes, f"cube:+{'xyz'[axis]}")
    p = CUBE.lo.copy()                         # the lower corner in the tangent axes
    p[axis] = CUBE.hi[axis] + 0.0625
    v = np.zeros(3)
    v[axis] = -0.25                            # toward the +axis face
    r = paper_velocity(p, v, planes, K)
    assert r.slowing[e]
    assert -r.v_cmd[axis] < 0.25


def test_a_box_contains_its_faces_edges_and_corners():
    for corner in itertools.product(*zip(CUBE.lo, CUBE.hi)):
        c = np.array(corner)
        assert CUBE.contains(c)
        for a in AXES:
            out = c.copy()
            out[a] = np.nextafter(c[a], -np.inf if c[a] == CUBE.lo[a] else np.inf)
            assert not CUBE.contains(out)
    assert CUBE.contains((CUBE.lo + CUBE.hi) / 2)


@pytest.mark.parametrize("axis", AXES)
def test_box_signed_distance_on_each_axis(axis):
    lo, hi = CUBE.lo, CUBE.hi
    mid = (lo + hi) / 2
    for beyond, expect in ((hi[axis] + 0.5, 0.5), (lo[axis] - 0.25, 0.25), (hi[axis], 0.0)):
        p = mid.copy()
        p[axis] = beyond
        assert CUBE.signed_distance(p) == pytest.approx(expect, abs=1e-15)
    depth = mid.copy()
    depth[axis] = hi[axis] - 0.125
    assert CUBE.signed_distance(depth) == pytest.approx(-0.125, abs=1e-15)
    # outside along two axes at once: the Euclidean distance to the edge
    p = mid.copy()
    b = (axis + 1) % 3
    p[axis], p[b] = hi[axis] + 0.3, hi[b] + 0.4
    assert CUBE.signed_distance(p) == pytest.approx(0.5, abs=1e-15)


# -- the controller's input checks, on every axis ------------------------------------------------

HOME = np.deg2rad([40, 0, 20, 100, 0, 0, 0])


@pytest.mark.parametrize("mode", ["paper", "qp"])
@pytest.mark.parametrize("axis", AXES)
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_an_implausible_speed_along_any_one_axis_is_refused(base_config, mode, axis, sign, caplog):
    ctl = qpsafe.SafetyController(qpsafe.load_config(base_config), mode=mode)
    limit = ctl.cfg.controller.max_input_speed
    v = np.zeros(3)
    v[axis] = sign * 10 * limit
    with caplog.at_level(logging.WARNING, logger="qpsafe"):
        qd = ctl.step(HOME, v, 0.02)
    np.testing.assert_array_equal(qd, np.zeros(7))
    assert ctl.last.path == "stop" and "max_input_speed" in ctl.last.fault
    v[axis] = sign * 0.999 * limit                     # just below: a command, no fault
    ctl.step(HOME, v, 0.02)
    assert ctl.last.fault is None or "max_input_speed" not in ctl.last.fault


@pytest.mark.parametrize("mode", ["paper", "qp"])
def test_the_speed_bound_is_on_the_vector_not_on_each_component(base_config, mode):
    ctl = qpsafe.SafetyController(qpsafe.load_config(base_config), mode=mode)
    limit = ctl.cfg.controller.max_input_speed
    each = 0.6 * limit                                  # every component below the bound ...
    qd = ctl.step(HOME, np.array([each, each, each]), 0.02)     # ... the norm 1.04 × above it
    np.testing.assert_array_equal(qd, np.zeros(7))
    assert "max_input_speed" in ctl.last.fault


@pytest.mark.parametrize("axis", AXES)
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_non_finite_component_on_any_axis_is_refused(base_config, axis, bad):
    ctl = qpsafe.SafetyController(qpsafe.load_config(base_config))
    v = np.zeros(3)
    v[axis] = bad
    np.testing.assert_array_equal(ctl.step(HOME, v, 0.02), np.zeros(7))
    assert ctl.last.path == "stop" and ctl.last.fault == "non-finite q or v_des"


@pytest.mark.parametrize("joint", range(7))
def test_a_non_finite_joint_on_any_index_is_refused(base_config, joint):
    ctl = qpsafe.SafetyController(qpsafe.load_config(base_config))
    q = HOME.copy()
    q[joint] = np.nan
    np.testing.assert_array_equal(ctl.step(q, np.array([0.05, 0.0, 0.0]), 0.02), np.zeros(7))
    assert ctl.last.fault == "non-finite q or v_des"


@pytest.mark.parametrize("joint", range(7))
@pytest.mark.parametrize("side", ["below", "above"])
def test_a_joint_outside_its_range_on_any_index_is_flagged(base_config, arm, joint, side):
    ctl = qpsafe.SafetyController(qpsafe.load_config(base_config))
    q = HOME.copy()
    q[joint] = arm.q_min[joint] - 0.01 if side == "below" else arm.q_max[joint] + 0.01
    qd = ctl.step(q, np.array([0.05, 0.0, 0.0]), 0.02)
    assert ctl.last.fault == "q outside the joint limits"
    assert (qd[joint] >= 0.0) if side == "below" else (qd[joint] <= 0.0)    # never further out
    ctl.step(HOME, np.array([0.05, 0.0, 0.0]), 0.02)
    assert ctl.last.fault is None


@pytest.mark.parametrize("joint", range(7))
def test_a_joint_within_the_range_tolerance_is_not_flagged(base_config, arm, joint):
    """Arm.within_limits allows 1e-9 rad: a joint exactly that far outside is in range, 1e-8 is not."""
    ctl = qpsafe.SafetyController(qpsafe.load_config(base_config))
    for edge, out in ((arm.q_min[joint] - 1e-9, arm.q_min[joint] - 1e-8), (arm.q_max[joint] + 1e-9, arm.q_max[joint] + 1e-8)):
        q = HOME.copy()
        q[joint] = edge
        ctl.step(q, np.array([0.05, 0.0, 0.0]), 0.02)
        assert ctl.last.fault is None, (joint, edge)
        q[joint] = out
        ctl.step(q, np.array([0.05, 0.0, 0.0]), 0.02)
        assert ctl.last.fault == "q outside the joint limits"


@pytest.mark.parametrize("mode", ["paper", "qp"])
def test_a_desired_speed_exactly_at_the_bound_is_accepted(base_config, mode):
    """|v_des| ≤ max_input_speed is plausible: exactly at it is a command, one ulp above it is not."""
    ctl = qpsafe.SafetyController(qpsafe.load_config(base_config), mode=mode)
    limit = ctl.cfg.controller.max_input_speed
    for axis in AXES:
        v = np.zeros(3)
        v[axis] = limit
        ctl.step(HOME, v, 0.02)
        assert ctl.last.fault is None or "max_input_speed" not in ctl.last.fault
        v[axis] = np.nextafter(limit, np.inf)
        ctl.step(HOME, v, 0.02)
        assert "max_input_speed" in ctl.last.fault


@pytest.mark.parametrize("engine", ["python", pytest.param("native", marks=pytest.mark.native)])
@pytest.mark.parametrize("joint", [0, 6])
def test_a_non_finite_joint_command_from_the_law_is_the_zero_command(base_config, monkeypatch, joint, engine):
    """Should the law ever return NaN on any joint (first or last), the tick is the zero command —
    on the Python tick, and where the compiled paper tick hands a non-finite command back to it."""
    import qpsafe.controller as controller

    real = controller.joint_velocity

    def broken(*args):
        out = np.array(real(*args), float)
        out[joint] = np.nan
        return out

    monkeypatch.setattr(controller, "joint_velocity", broken)
    ctl = qpsafe.SafetyController(qpsafe.load_config(base_config))
    if engine == "python":
        ctl._native_paper = False
    elif ctl.native is None:
        pytest.skip("the compiled tick is not in use (QPSAFE_NATIVE=0: the Python-only pass)")
    else:
        monkeypatch.setattr(ctl.native, "paper", lambda *a: None)    # the C++ tick's "not mine" (native/tick.cpp)
    qd = ctl.step(HOME, np.array([0.05, 0.0, 0.0]), 0.02)
    np.testing.assert_array_equal(qd, np.zeros(7))
    assert ctl.last.fault == "non-finite joint command" and ctl.last.path == "stop"
