"""The MuJoCo model generated from the arm file: kinematics, limits, lash, actuators, scenes."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from qpsafe.arm import mpl_arm
from qpsafe.sim.mjcf import MPL_JOINTS, arm_mjcf, link_capsules, mpl_model_text, scene_mjcf
from qpsafe.sim.params import SimParams

ROOT = Path(__file__).resolve().parent.parent
# Table I, independently of the arm file: [min, max] in degrees per joint
TABLE_I = [(-40, 175), (-160, 20), (-45, 90), (0, 150), (-90, 90), (-45, 45), (-60, 60)]


@pytest.fixture(scope="module")
def arm():
    return mpl_arm()


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_path(str(ROOT / "sim" / "mpl_right.xml"))


def test_checked_in_model_is_the_generators_output():
    assert (ROOT / "sim" / "mpl_right.xml").read_text() == mpl_model_text(), \
        "sim/mpl_right.xml is out of date: run python sim/generate.py"


def test_sites_equal_pinocchio_fk_with_lash_at_zero(arm, model):
    d = mujoco.MjData(model)
    adr = [model.joint(n).qposadr[0] for n in MPL_JOINTS]
    lash = [model.joint(n + "_lash").qposadr[0] for n in MPL_JOINTS]
    rng = np.random.default_rng(7)
    sites = [model.site(i).name for i in range(model.nsite)]
    assert {"endpoint", "elbow", "wrist"} <= set(sites)
    worst = 0.0
    for _ in range(200):
        q = rng.uniform(arm.q_min, arm.q_max)
        d.qpos[:] = rng.normal(size=model.nq)      # garbage first: every entry must be overwritten
        d.qpos[adr] = q
        d.qpos[lash] = 0.0
        mujoco.mj_kinematics(model, d)
        for s in sites:
            worst = max(worst, float(np.abs(d.site(s).xpos - arm.position(q, s)).max()))
    assert worst < 1e-9


def test_lash_moves_the_output_like_the_joint(arm, model):
    """A lash angle adds to its joint: the model at (q, lash) is Pinocchio's at q + lash."""
    d = mujoco.MjData(model)
    rng = np.random.default_rng(3)
    q = rng.uniform(arm.q_min + 0.1, arm.q_max - 0.1)
    lash = rng.uniform(-0.008, 0.008, 7)
    for i, n in enumerate(MPL_JOINTS):
        d.qpos[model.joint(n).qposadr[0]] = q[i]
        d.qpos[model.joint(n + "_lash").qposadr[0]] = lash[i]
    mujoco.mj_kinematics(model, d)
    assert np.abs(d.site("endpoint").xpos - arm.endpoint(q + lash)).max() < 1e-9


def test_joints_carry_table_i_limits_and_the_lash_range(model):
    b = SimParams().backlash
    for i, n in enumerate(MPL_JOINTS):
        j = model.joint(n)
        assert j.type[0] == mujoco.mjtJoint.mjJNT_HINGE
        assert np.allclose(np.rad2deg(j.range), TABLE_I[i], atol=1e-12)
        lj = model.joint(n + "_lash")
        assert np.allclose(lj.range, [-b[i] / 2, b[i] / 2])
        assert lj.bodyid[0] == j.bodyid[0] and np.allclose(lj.axis, j.axis)   # coincident hinges
        assert model.dof_armature[j.dofadr[0]] > 0                            # regular mass matrix


def test_actuators_are_velocity_commanded_at_120_deg_s_with_torque_limits(model):
    assert model.nu == 7
    for i, n in enumerate(MPL_JOINTS):
        a = model.actuator(n + "_motor")
        assert model.joint(a.trnid[0]).name == n
        assert model.actuator_dyntype[a.id] == mujoco.mjtDyn.mjDYN_INTEGRATOR
        assert np.allclose(a.ctrlrange, np.deg2rad([-120, 120]))
        assert np.allclose(np.rad2deg(a.actrange), TABLE_I[i])
    for n in MPL_JOINTS[:4]:
        assert np.allclose(model.actuator(n + "_motor").forcerange, [-60, 60])   # Sec. V


def test_velocity_command_is_tracked(arm):
    """A held 30°/s command on the elbow moves it by about 30°/s (the servo tracks its set-point)."""
    m = mujoco.MjModel.from_xml_string(arm_mjcf(arm, backlash=np.zeros(7)))
    d = mujoco.MjData(m)
    q0 = arm.home.copy()
    d.qpos[:] = q0
    d.act[:] = q0
    mujoco.mj_forward(m, d)
    mujoco.mj_step(m, d, nstep=300)
    start = d.qpos[3]
    d.ctrl[3] = np.deg2rad(30)
    mujoco.mj_step(m, d, nstep=1000)
    assert np.rad2deg(d.qpos[3] - start) == pytest.approx(30, abs=1.5)
    d.ctrl[3] = np.deg2rad(500)                 # beyond the MPL's rate: clipped to 120°/s
    before = d.qpos[3]
    mujoco.mj_step(m, d, nstep=100)
    assert np.rad2deg(d.qpos[3] - before) / 0.1 < 125


def test_capsules_span_the_issue_10_frames(arm, model):
    d = mujoco.MjData(model)
    rng = np.random.default_rng(1)
    q = rng.uniform(arm.q_min, arm.q_max)
    for i, n in enumerate(MPL_JOINTS):
        d.qpos[model.joint(n).qposadr[0]] = q[i]
    mujoco.mj_kinematics(model, d)
    H = arm.frames(q)
    caps = {c.name: c for c in link_capsules(arm)}
    assert {k: c.radius for k, c in caps.items()} == {c.name: c.radius for c in arm.capsules}   # the arm file's
    assert caps["upper_arm"].radius >= 0.045 and caps["forearm"].radius >= 0.04 and caps["hand"].radius >= 0.045

    def ends(name):
        g = model.geom(name)
        c, R, half = d.geom_xpos[g.id], d.geom_xmat[g.id].reshape(3, 3), g.size[1]
        return c - half * R[:, 2], c + half * R[:, 2]

    for name, (fa, fb) in {"upper_arm": (2, 3), "forearm": (4, 5)}.items():
        a, b = ends(name)
        pa, pb = H[fa][:3, 3], H[fb][:3, 3]
        assert min(np.linalg.norm(a - pa) + np.linalg.norm(b - pb), np.linalg.norm(a - pb) + np.linalg.norm(b - pa)) < 1e-9
    a, b = ends("hand")
    p6, p7 = H[6][:3, 3], H[7][:3, 3]
    tip = p7 + 0.10 * (p7 - p6) / np.linalg.norm(p7 - p6)
    assert min(np.linalg.norm(a - p6) + np.linalg.norm(b - tip), np.linalg.norm(a - tip) + np.linalg.norm(b - p6)) < 1e-9


def test_scene_draws_every_keepout_and_the_workspace(arm):
    from qpsafe.config import load_config

    for name in ("seated", "lying"):
        cfg = load_config(ROOT / "configs" / f"{name}.toml")
        m = mujoco.MjModel.from_xml_string(scene_mjcf(arm, cfg))
        for box in cfg.keepouts:
            g = m.geom("keepout_" + box.name)
            assert np.allclose(g.pos, (box.lo + box.hi) / 2) and np.allclose(g.size, (box.hi - box.lo) / 2)
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        ids = [i for i in range(m.ngeom) if m.geom(i).name.startswith("workspace_edge")]
        ends = set()
        for i in ids:
            c, axis, half = d.geom_xpos[i], d.geom_xmat[i].reshape(3, 3)[:, 2], m.geom_size[i][1]
            ends |= {tuple(np.round(c + s * half * axis, 9)) for s in (-1, 1)}
        lo, hi = cfg.workspace.lo, cfg.workspace.hi
        corners = {tuple(np.round([(lo, hi)[bx][0], (lo, hi)[by][1], (lo, hi)[bz][2]], 9))
                   for bx in (0, 1) for by in (0, 1) for bz in (0, 1)}
        assert len(ids) == 12 and ends == corners


def test_capsules_from_the_arm_file_and_from_the_frames_agree():
    """Without [[capsule]] tables the generator derives issue 10's list from the DH frames: the same
    segments in the same bodies as the arm file's tables."""
    arm = mpl_arm()
    bare = mpl_arm()
    bare.capsules = ()
    a = {c.name: c for c in link_capsules(arm)}
    b = {c.name: c for c in link_capsules(bare)}
    assert set(a) == set(b) == {"upper_arm", "forearm", "hand"}
    for k in a:
        assert a[k].joint == b[k].joint
        assert np.abs(a[k].a - b[k].a).max() < 1e-9 and np.abs(a[k].b - b[k].b).max() < 1e-9
    mujoco.MjModel.from_xml_string(arm_mjcf(bare))          # and the model compiles either way
