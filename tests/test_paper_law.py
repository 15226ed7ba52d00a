"""Eq. 10-12 against hand-worked numbers, and the per-face distance rules of qpsafe.fixtures."""

import numpy as np
import pytest

from qpsafe.fixtures import Box, box_signed_distance, compile_planes
from qpsafe.laws.paper import PaperParams, paper_velocity, pushback_gain, slowdown_gain

K = PaperParams(slowdown_distance=0.10, pushback_distance=0.025, pushback_speed=1.0)
WS = Box("workspace", np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0]))
CUBE = Box("cube", np.array([3.0, 0.0, 0.0]), np.array([4.0, 1.0, 1.0]))  # far outside the workspace
ONLY_WS = compile_planes(WS, [])


def cmd(p, v, planes=ONLY_WS, k=K):
    return paper_velocity(np.array(p, float), np.array(v, float), planes, k)


def test_eq10_and_eq11_gains():
    assert slowdown_gain(np.array(0.2), np.array(0.025), 0.1) == pytest.approx(-0.1)  # √0.25 = 0.5
    assert slowdown_gain(np.array(0.2), np.array(0.1), 0.1) == pytest.approx(0.0)
    assert pushback_gain(np.array(0.01), 0.025, 1.0) == pytest.approx(-0.36)          # (0.6)²
    assert pushback_gain(np.array(0.0), 0.025, 2.0) == pytest.approx(-2.0)


def test_eq12_case3_slowdown_only():
    r = cmd([0.975, 0, 0], [0.2, 0, 0])  # d = 0.025 = d_c*: slow-down, no push-back
    np.testing.assert_allclose(r.v_cmd, [0.1, 0, 0], atol=1e-12)


def test_eq12_case1_slowdown_plus_pushback():
    r = cmd([0.99, 0, 0], [0.2, 0, 0])  # d = 0.01, α = 0.2
    expected = 0.2 - 0.2 * (1 - np.sqrt(0.1)) - 0.36
    np.testing.assert_allclose(r.v_cmd, [expected, 0, 0], atol=1e-12)
    assert expected == pytest.approx(-0.296754, abs=1e-6)


def test_eq12_case2_moving_away_gets_pushback_only():
    r = cmd([0.99, 0, 0], [-0.1, 0, 0])
    np.testing.assert_allclose(r.v_cmd, [-0.46, 0, 0], atol=1e-12)


def test_eq12_case4_otherwise_unchanged():
    np.testing.assert_allclose(cmd([0.95, 0, 0], [-0.1, 0.05, 0]).v_cmd, [-0.1, 0.05, 0])  # α < 0, d ≥ d_c*
    np.testing.assert_allclose(cmd([0.85, 0, 0], [0.3, 0.2, -0.1]).v_cmd, [0.3, 0.2, -0.1])  # d ≥ d*
    np.testing.assert_allclose(cmd([1.05, 0, 0], [0.3, 0, 0]).v_cmd, [0.3, 0, 0])  # d < 0: literal law adds nothing


def test_tangential_motion_is_untouched():
    r = cmd([0.95, 0, 0], [0.0, 0.3, 0.0])  # along the face, α = 0
    np.testing.assert_allclose(r.v_cmd, [0, 0.3, 0], atol=1e-12)


def test_reductions_sum_over_elements_at_a_corner():
    r = cmd([0.975, 0.975, 0], [0.2, 0.2, 0])  # two faces, each d = 0.025
    np.testing.assert_allclose(r.v_cmd, [0.1, 0.1, 0], atol=1e-12)
    assert r.slowing.sum() == 2


def test_workspace_face_distances_and_directions():
    p = np.array([0.2, -0.3, 0.5])
    d = ONLY_WS.distance(p)
    labels = ONLY_WS.labels
    assert d[labels.index("workspace:+x")] == pytest.approx(0.8)
    assert d[labels.index("workspace:-x")] == pytest.approx(1.2)
    assert d[labels.index("workspace:-y")] == pytest.approx(0.7)
    np.testing.assert_allclose(ONLY_WS.vhat[labels.index("workspace:-y")], [0, -1, 0])  # outward


def test_keepout_face_slows_approach_from_outside():
    planes = compile_planes(WS, [CUBE])
    r = cmd([4.05, 0.5, 0.5], [-0.2, 0, 0], planes)  # 5 cm outside the cube's +x face
    e = planes.labels.index("cube:+x")
    assert r.distance[e] == pytest.approx(0.05)
    np.testing.assert_allclose(planes.vhat[e], [-1, 0, 0])  # toward the box
    np.testing.assert_allclose(r.v_cmd, [-0.2 * np.sqrt(0.5), 0, 0], atol=1e-12)


def test_keepout_plane_does_not_act_beside_the_box():
    planes = compile_planes(WS, [CUBE])
    # 5 cm from the +x face's plane but a metre beside the box: nothing.
    r = cmd([4.05, 2.0, 0.5], [-0.2, 0, 0], planes)
    np.testing.assert_allclose(r.v_cmd, [-0.2, 0, 0])
    assert not r.slowing.any() and not r.pushing.any()


def test_keepout_edge_wedge_is_open_in_the_literal_law():
    """Documented weakness (docs/fixtures.md): beside an edge no face's footprint holds the point."""
    planes = compile_planes(WS, [CUBE])
    r = cmd([4.03, 1.03, 0.5], [-0.2, -0.2, 0], planes)  # 3 cm out of both the +x and +y faces
    np.testing.assert_allclose(r.v_cmd, [-0.2, -0.2, 0])


def test_keepout_face_footprint_is_closed():
    planes = compile_planes(WS, [CUBE])
    r = cmd([4.05, 1.0, 1.0], [-0.2, 0, 0], planes)  # on the footprint's corner
    assert r.slowing[planes.labels.index("cube:+x")]


def test_box_signed_distance():
    lo, hi = np.zeros(3), np.ones(3)
    assert box_signed_distance([1.5, 0.5, 0.5], lo, hi) == pytest.approx(0.5)
    assert box_signed_distance([1.3, 1.4, 0.5], lo, hi) == pytest.approx(0.5)
    assert box_signed_distance([0.5, 0.9, 0.5], lo, hi) == pytest.approx(-0.1)
