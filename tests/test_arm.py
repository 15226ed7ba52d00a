"""The arm as data: Pinocchio's model of Table I held to an independent plain-numpy DH evaluation."""

import tomllib

import numpy as np
import pytest

import qpsafe
from qpsafe.arm import DHRow

from .conftest import CONFIGS, random_q

ARMS = CONFIGS / "arms"

# Table I, written out again here on purpose (independent of the arm file): a, alpha, d, theta.
L = dict(z1=-13.89, z2=-3.12, x=-10.00, up=-288.70, lo=-268.70, wr=7.00, di=84.60, me=46.12, si=10.00)
TABLE_I = [
    (0, -90, 0, -90), (L["z1"], -90, 0, 90), (L["x"], 90, L["up"], -90), (0, -90, L["z2"], 0),
    (0, -90, L["lo"], 0), (L["wr"], 90, 0, 90), (L["di"], -90, 0, 0), (L["si"], 180, L["me"], -90),
    (0, 0, 0, -90),
]
RANGES_DEG = [(-40, 175), (-160, 20), (-45, 90), (0, 150), (-90, 90), (-45, 45), (-60, 60)]


def dh_frames_numpy(q):
    """Eq. 1-2 by hand: H = Π Z_{d,θ} X_{a,α}, Z = R_z T_z, X = T_x R_x; lengths mm → m."""

    def Z(d, t):
        c, s = np.cos(t), np.sin(t)
        return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, d], [0, 0, 0, 1.0]])

    def X(a, al):
        c, s = np.cos(al), np.sin(al)
        return np.array([[1, 0, 0, a], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])

    H = np.eye(4)
    out = [H]
    for i, (a, al, d, th) in enumerate(TABLE_I):
        theta = np.deg2rad(th) + (q[i] if i < 7 else 0.0)
        H = H @ Z(d / 1000, theta) @ X(a / 1000, np.deg2rad(al))
        out.append(H)
    return np.array(out)


def test_limits_are_table_i(arm):
    np.testing.assert_allclose(np.rad2deg(arm.q_min), [r[0] for r in RANGES_DEG])
    np.testing.assert_allclose(np.rad2deg(arm.q_max), [r[1] for r in RANGES_DEG])
    assert arm.nq == 7


def test_endpoint_and_frames_match_plain_dh(arm, rng):
    worst = 0.0
    for q in random_q(arm, rng, 500):
        ref = dh_frames_numpy(q)
        got = arm.frames(q)
        assert got.shape == (10, 4, 4)
        worst = max(worst, np.abs(got - ref).max(), np.abs(arm.endpoint(q) - ref[9][:3, 3]).max())
    assert worst <= 1e-9, worst


def test_jacobian_matches_finite_differences(arm, rng):
    eps = 1e-6
    for q in random_q(arm, rng, 50):
        J = arm.jacobian(q)
        assert J.shape == (3, 7)
        fd = np.empty((3, 7))
        for j in range(7):
            dq = np.zeros(7)
            dq[j] = eps
            fd[:, j] = (arm.endpoint(q + dq) - arm.endpoint(q - dq)) / (2 * eps)
        np.testing.assert_allclose(J, fd, atol=1e-8)


def test_kinematics_fast_path_agrees(arm, rng):
    ids = [arm.frame_id(n) for n in ("endpoint", "elbow", "wrist")]
    for q in random_q(arm, rng, 20):
        pos, jac = arm.kinematics(q, ids)
        ref = dh_frames_numpy(q)
        np.testing.assert_allclose(pos, [ref[9][:3, 3], ref[3][:3, 3], ref[5][:3, 3]], atol=1e-12)
        np.testing.assert_allclose(jac[0], arm.jacobian(q), atol=1e-12)
        np.testing.assert_allclose(jac[1], arm.jacobian(q, "elbow"), atol=1e-12)


def test_frame_zero_orientation_as_documented(arm):
    """The arm file's comment: at q = 0 the arm hangs along −y; flexion → +x; abduction → +z."""
    hang = arm.endpoint(np.zeros(7))
    assert hang[1] < -0.6
    assert arm.endpoint(np.deg2rad([90, 0, 0, 0, 0, 0, 0]))[0] > 0.6
    assert arm.endpoint(np.deg2rad([0, -90, 0, 0, 0, 0, 0]))[2] > 0.6


def test_arm_file_cites_the_paper():
    text = (CONFIGS / "arms" / "mpl_right.toml").read_text()
    assert "Table I" in text and "Wester" in text
    raw = tomllib.loads(text)
    assert len(raw["dh"]) == 9


def test_second_arm_from_dh_runs_the_controller(base_config):
    """A different arm (3 joints, planar-ish) works with no change to the controller."""
    rows = [DHRow(0.3, 0.0, 0.0, 0.0, 1, -3, 3), DHRow(0.3, np.pi / 2, 0.0, 0.0, 2, -3, 3),
            DHRow(0.0, 0.0, 0.2, 0.0, 3, -3, 3)]
    arm3 = qpsafe.Arm.from_dh(rows, name="three", named={"endpoint": 3})
    cfg = qpsafe.load_config(base_config)
    ctl = qpsafe.SafetyController(cfg, arm=arm3)
    q = np.array([0.3, 0.4, 0.2])
    qd = ctl.step(q, np.array([0.05, 0.0, 0.0]), 0.02)
    assert qd.shape == (3,) and np.all(np.isfinite(qd))
    np.testing.assert_allclose(arm3.jacobian(q) @ qd, ctl.last.v_cmd, atol=5e-3)  # damped (eq. 9)


URDF = """<?xml version="1.0"?>
<robot name="two_link">
  <link name="base"/>
  <link name="l1"/>
  <link name="l2"/>
  <link name="tip"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="l1"/><origin xyz="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" effort="1" velocity="2"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="l1"/><child link="l2"/><origin xyz="0.3 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="1" velocity="2"/>
  </joint>
  <joint name="j3" type="revolute">
    <parent link="l2"/><child link="tip"/><origin xyz="0.25 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="1" velocity="2"/>
  </joint>
</robot>
"""


def test_urdf_arm_runs_the_controller(tmp_path, base_config):
    (tmp_path / "two.urdf").write_text(URDF)
    arm_file = tmp_path / "two.toml"
    arm_file.write_text('urdf = "two.urdf"\nendpoint = "tip"\n')
    arm_u = qpsafe.load_arm(arm_file)
    assert arm_u.nq == 3
    np.testing.assert_allclose(arm_u.endpoint(np.zeros(3)), [0.55, 0, 0], atol=1e-12)
    ctl = qpsafe.SafetyController(qpsafe.load_config(base_config), arm=arm_u)
    qd = ctl.step(np.array([0.0, -0.3, 0.4]), np.array([0.0, 0.05, 0.0]), 0.02)
    assert np.all(np.isfinite(qd))


def test_bad_dh_joint_numbering():
    with pytest.raises(qpsafe.ConfigError, match="joint indices"):
        qpsafe.Arm.from_dh([DHRow(0.1, 0, 0, 0, 2)])


@pytest.mark.parametrize("text, match", [
    ('[[dh]]\na = 0\nalpha = 90\ntheta = 0\njoint = 1\n', "missing key 'd'"),
    ('[[dh]]\na = 0\nalpha = "ninety"\nd = 0\ntheta = 0\njoint = 1\n', "bad arm file"),
    ('urdf = "two.urdf"\n', "missing key 'endpoint'"),
    ('urdf = "nowhere.urdf"\nendpoint = "tip"\n', "bad arm file"),
])
def test_malformed_arm_file_is_a_config_error(tmp_path, text, match):
    (tmp_path / "two.urdf").write_text(URDF)
    path = tmp_path / "arm.toml"
    path.write_text(text)
    with pytest.raises(qpsafe.ConfigError, match=match) as exc:
        qpsafe.load_arm(path)
    assert str(path) in str(exc.value)


def test_arm_file_not_utf8(tmp_path):
    path = tmp_path / "arm.toml"
    path.write_bytes(b'name = "caf\xe9"\n')
    with pytest.raises(qpsafe.ConfigError, match="cannot read arm file"):
        qpsafe.load_arm(path)


def test_link_points_of_the_mpl_arm_file(rng):
    """[[point]] frames: forearm_mid is exactly halfway between frame 4 and the wrist; upper_arm_mid
    lies on the humerus axis, within 5 mm (the 10 mm L_x offset) of the shoulder–elbow segment."""
    arm = qpsafe.mpl_arm()
    for _ in range(300):
        q = rng.uniform(arm.q_min, arm.q_max)
        mid = (arm.position(q, "frame4") + arm.position(q, "wrist")) / 2
        np.testing.assert_allclose(arm.position(q, "forearm_mid"), mid, atol=1e-12)
        s, e, u = arm.position(q, "frame2"), arm.position(q, "elbow"), arm.position(q, "upper_arm_mid")
        t = np.clip((u - s) @ (e - s) / ((e - s) @ (e - s)), 0, 1)
        assert np.linalg.norm(s + t * (e - s) - u) <= 0.0051
        assert 0.4 < t < 0.6
    J = arm.jacobian(arm.home, "forearm_mid")     # Pinocchio's frame Jacobian, like every control point
    assert J.shape == (3, 7) and np.abs(J).max() > 0.05


@pytest.mark.parametrize("table, match", [
    ('name = "p"\nframe = 12\noffset = [0, 0, 0]', "not a DH frame"),
    ('name = "p"\nframe = "nowhere"\noffset = [0, 0, 0]', "no frame 'nowhere'"),
    ('name = "p"\nframe = 4\noffset = [0, 0]', "3 finite numbers"),
    ('name = "wrist"\nframe = 4\noffset = [0, 0, 1]', "already has a frame"),
    ('name = "p"\nframe = true\noffset = [0, 0, 1]', "DH frame index or a frame name"),
])
def test_bad_link_point(tmp_path, table, match):
    text = (ARMS / "mpl_right.toml").read_text().replace("[home]", f"[[point]]\n{table}\n\n[home]", 1)
    path = tmp_path / "arm.toml"
    path.write_text(text)
    with pytest.raises(qpsafe.ConfigError, match=match):
        qpsafe.load_arm(path)


def test_link_point_on_a_urdf_arm_by_frame_name(tmp_path):
    (tmp_path / "two.urdf").write_text(URDF)
    (tmp_path / "two.toml").write_text('urdf = "two.urdf"\nendpoint = "tip"\n'
                                       '[[point]]\nname = "mid"\nframe = "l2"\noffset = [0.125, 0, 0]\n')
    arm_u = qpsafe.load_arm(tmp_path / "two.toml")
    q = np.array([0.3, -0.4, 0.5])
    mid = (arm_u.position(q, "l2") + arm_u.position(q, "tip")) / 2
    np.testing.assert_allclose(arm_u.position(q, "mid"), mid, atol=1e-12)
