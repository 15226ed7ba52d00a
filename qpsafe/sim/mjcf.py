"""The MuJoCo model of the arm, generated from the arm file (never hand-written).

The kinematic tree is read off the Pinocchio model that :mod:`qpsafe.arm` builds from Table I, so
the MJCF and the controller's kinematics cannot disagree: each Pinocchio joint becomes a body whose
``pos``/``quat`` is the joint's placement in its parent, and the body carries

* the actuated hinge (``shoulder_fe`` … ``wrist_fe``, Table I's range), and, when the joint has
  backlash, a second coincident hinge ``<name>_lash`` with range ±b/2: MuJoCo's documented way of
  modelling backlash (two coincident hinges, the first actuated with ``armature`` so the mass
  matrix stays regular, the second passive with a small range and stiff ``solref``);
* one motor-housing sphere (mass only, no contact) so every moving body has inertia;
* the link capsules of :func:`link_capsules` — the arm file's ``[[capsule]]`` tables (visual and
  distance queries; no contact), with the link's estimated mass.

World frame = Table I frame 0 (gravity along −y: +y is up in frame 0). Sites: every named frame of
the arm (``endpoint`` = H₉⁰, ``elbow`` = frame 3's origin, ``wrist`` = frame 5's origin, and any
``[[point]]``). Actuators: MuJoCo ``intvelocity`` (the velocity command is integrated into a
position set-point inside the joint range, then a PD servo with a torque limit), commands clipped
to the MPL's 120°/s.

Masses, inertias, servo gains and the wrist torque limits are documented estimates (docs/sim.md);
60 N·m for the upper-arm joints and 120°/s are the paper's (Sec. V).
"""

from __future__ import annotations

from dataclasses import dataclass
from xml.sax.saxutils import quoteattr

import numpy as np
import pinocchio as pin

from ..arm import Arm

#: The MPL's joint names, in Table I order (frame 0 to the wrist).
MPL_JOINTS = ("shoulder_fe", "shoulder_ab_ad", "humeral_rot", "elbow", "wrist_rot", "wrist_ab_ad", "wrist_fe")

#: Documented estimates for the MPL (docs/sim.md): per joint, the body's motor-housing mass (kg),
#: reflected rotor inertia (armature, kg·m²), servo stiffness (N·m/rad) and damping (N·m·s/rad),
#: the torque limit (N·m; 60 for the upper arm: Sec. V), and the output's viscous damping.
MOTOR_MASS = (0.35, 0.35, 0.30, 0.25, 0.10, 0.10, 0.10)
ARMATURE = (0.25, 0.25, 0.12, 0.12, 0.02, 0.02, 0.02)
SERVO_KP = (6000.0, 6000.0, 3000.0, 3000.0, 300.0, 300.0, 300.0)
SERVO_KV = (150.0, 150.0, 70.0, 70.0, 6.0, 6.0, 6.0)
TORQUE_LIMIT = (60.0, 60.0, 60.0, 60.0, 4.0, 8.0, 8.0)
MAX_VELOCITY_DEG = 120.0


@dataclass(frozen=True)
class Capsule:
    """A link's capsule: a segment a–b (metres, in the body of ``joint``) and a radius."""

    name: str
    joint: int          # Pinocchio joint id whose body carries it
    a: np.ndarray
    b: np.ndarray
    radius: float
    mass: float         # kg, the link's estimated mass (docs/sim.md)


def _point_in_joint(arm: Arm, frame: int, joint: int, extend: np.ndarray | None = None) -> np.ndarray:
    """Frame ``frame``'s origin (plus ``extend`` in its axes) in joint ``joint``'s frame, checked fixed."""
    m, d = arm.model, arm.model.createData()
    rng = np.random.default_rng(0)
    pts = []
    for q in (np.zeros(m.nq), rng.uniform(arm.q_min, arm.q_max), rng.uniform(arm.q_min, arm.q_max)):
        pin.forwardKinematics(m, d, q)
        pin.updateFramePlacements(m, d)
        o = d.oMf[frame].act(np.zeros(3) if extend is None else extend)
        pts.append(d.oMi[joint].actInv(o))
    if max(np.linalg.norm(p - pts[0]) for p in pts) > 1e-12:
        raise ValueError(f"frame {m.frames[frame].name} does not move with joint {m.names[joint]}")
    return pts[0]


#: Estimated link masses (kg) by capsule name (docs/sim.md); a capsule not named here: 0.5 kg.
LINK_MASS = {"upper_arm": 1.2, "forearm": 1.0, "hand": 1.1}


def link_capsules(arm: Arm) -> list[Capsule]:
    """The arm's capsules in the bodies that carry them: the arm file's ``[[capsule]]`` tables
    (:attr:`qpsafe.arm.Arm.capsules`, issue 10), each end a frame on one link. An arm file without
    them gets the MPL list of issue 10 from the DH frames (7-joint DH arms only): upper arm frame
    2 → 3, r 4.5 cm; forearm 4 → 5, r 4 cm; hand 6 → 10 cm past 7 along 6→7, r 4.5 cm."""
    m = arm.model
    if arm.capsules:
        out = []
        for c in arm.capsules:
            fa, fb = m.frames[c.frame_a], m.frames[c.frame_b]
            if fa.parentJoint != fb.parentJoint:
                raise ValueError(f"capsule {c.name}: its ends are on different links")
            out.append(Capsule(c.name, fb.parentJoint, fa.placement.translation.copy(),
                               fb.placement.translation.copy(), c.radius, LINK_MASS.get(c.name, 0.5)))
        return out
    if len(arm.chain) < 8:
        return []
    ch = arm.chain

    def seg(name: str, fa: int, fb: int, r: float, past: float = 0.0) -> Capsule:
        j = m.frames[ch[fb]].parentJoint
        a = _point_in_joint(arm, ch[fa], j)
        b = _point_in_joint(arm, ch[fb], j)
        if past:
            b = b + past * (b - a) / np.linalg.norm(b - a)
        return Capsule(name, j, a, b, r, LINK_MASS[name])

    return [seg("upper_arm", 2, 3, 0.045), seg("forearm", 4, 5, 0.04), seg("hand", 6, 7, 0.045, past=0.10)]


def _f(x: float) -> str:
    return repr(float(x)) if x != 0 else "0"


def _v(xs) -> str:
    return " ".join(_f(x) for x in xs)


def _axis(jm) -> np.ndarray:
    short = jm.shortname()
    for key, ax in (("RX", (1, 0, 0)), ("RY", (0, 1, 0)), ("RZ", (0, 0, 1))):
        if short.endswith(key):
            return np.array(ax, float)
    if "RevoluteUnaligned" in short:
        return np.asarray(jm.axis, float)
    raise ValueError(f"joint model {short}: only revolute joints are supported by the MJCF generator")


def arm_mjcf(arm: Arm, *, backlash: np.ndarray | None = None, timestep: float = 0.001,
             gravity: bool = True, names: tuple[str, ...] | None = None,
             lash_damping: float = 0.02, lash_friction: float = 0.01,
             torque_limit: tuple[float, ...] | np.ndarray = TORQUE_LIMIT,
             max_velocity_deg: float = MAX_VELOCITY_DEG, extra_worldbody: str = "") -> str:
    """The MJCF text of ``arm``: bodies from the Pinocchio joint placements, hinges, lash hinges, sites,
    capsules and velocity-commanded actuators. ``backlash`` (rad, per joint; 0 = no lash hinge)."""
    m = arm.model
    n = m.njoints - 1
    names = names or (MPL_JOINTS if n == len(MPL_JOINTS) else tuple(f"joint{i}" for i in range(1, n + 1)))
    lash = np.zeros(n) if backlash is None else np.broadcast_to(np.asarray(backlash, float), (n,))
    caps = link_capsules(arm)
    est = lambda seq, i: seq[min(i, len(seq) - 1)]  # noqa: E731
    children: dict[int, list[int]] = {}
    for j in range(1, m.njoints):
        children.setdefault(m.parents[j], []).append(j)
    sites: dict[int, list[tuple[str, pin.SE3]]] = {}
    for key, fid in sorted(arm.named.items(), key=lambda kv: kv[1]):
        f = m.frames[fid]
        sites.setdefault(f.parentJoint, []).append((key, f.placement))
    g = "0 -9.81 0" if gravity else "0 0 0"
    out = [f'<mujoco model={quoteattr(arm.name)}>',
           "  <!-- generated by sim/generate.py from the arm file (qpsafe.sim.mjcf.arm_mjcf); do not edit -->",
           '  <compiler angle="radian" autolimits="true"/>',
           f'  <option timestep="{_f(timestep)}" gravity="{g}" integrator="implicitfast"/>',
           "  <default>",
           '    <geom contype="0" conaffinity="0" rgba="0.7 0.7 0.75 1"/>',
           '    <site size="0.008" rgba="1 0.2 0.2 1"/>',
           "  </default>",
           "  <worldbody>"]

    def site_lines(j: int, ind: str) -> list[str]:
        lines = []
        for key, pl in sites.get(j, []):
            qx = pin.Quaternion(pl.rotation).coeffs()   # x y z w
            lines.append(f'{ind}<site name={quoteattr(key)} pos="{_v(pl.translation)}" '
                         f'quat="{_v([qx[3], qx[0], qx[1], qx[2]])}"/>')
        return lines

    def body(j: int, ind: str) -> list[str]:
        i = j - 1
        pl = m.jointPlacements[j]
        qx = pin.Quaternion(pl.rotation).coeffs()
        ax = _v(_axis(m.joints[j]))
        lines = [f'{ind}<body name="{names[i]}_link" pos="{_v(pl.translation)}" '
                 f'quat="{_v([qx[3], qx[0], qx[1], qx[2]])}">',
                 f'{ind}  <joint name="{names[i]}" type="hinge" axis="{ax}" '
                 f'range="{_f(arm.q_min[i])} {_f(arm.q_max[i])}" armature="{_f(est(ARMATURE, i))}" damping="0.5"/>']
        if lash[i] > 0:
            lines.append(f'{ind}  <joint name="{names[i]}_lash" type="hinge" axis="{ax}" '
                         f'range="{_f(-lash[i] / 2)} {_f(lash[i] / 2)}" armature="0.001" '
                         f'damping="{_f(lash_damping)}" frictionloss="{_f(lash_friction)}" '
                         f'solreflimit="0.002 1" solimplimit="0.95 0.99 0.0001"/>')
        lines.append(f'{ind}  <geom name="{names[i]}_motor" type="sphere" size="0.03" '
                     f'mass="{_f(est(MOTOR_MASS, i))}" rgba="0.3 0.3 0.35 1"/>')
        for c in caps:
            if c.joint == j:
                lines.append(f'{ind}  <geom name="{c.name}" type="capsule" fromto="{_v(c.a)} {_v(c.b)}" '
                             f'size="{_f(c.radius)}" mass="{_f(c.mass)}"/>')
        lines += site_lines(j, ind + "  ")
        for ch in children.get(j, []):
            lines += body(ch, ind + "  ")
        lines.append(f"{ind}</body>")
        return lines

    out += site_lines(0, "    ")
    if extra_worldbody:
        out.append(extra_worldbody)
    for ch in children.get(0, []):
        out += body(ch, "    ")
    out.append("  </worldbody>")
    out.append("  <actuator>")
    vmax = np.deg2rad(max_velocity_deg)
    tl = np.broadcast_to(np.asarray(torque_limit, float), (n,)) if np.ndim(torque_limit) == 0 else torque_limit
    for i in range(n):
        out.append(f'    <intvelocity name="{names[i]}_motor" joint="{names[i]}" kp="{_f(est(SERVO_KP, i))}" '
                   f'kv="{_f(est(SERVO_KV, i))}" ctrlrange="{_f(-vmax)} {_f(vmax)}" '
                   f'actrange="{_f(arm.q_min[i])} {_f(arm.q_max[i])}" '
                   f'forcerange="{_f(-est(tl, i))} {_f(est(tl, i))}"/>')
    out.append("  </actuator>")
    out.append("</mujoco>")
    return "\n".join(out) + "\n"


def scene_mjcf(arm: Arm, cfg, **kw) -> str:
    """The arm in a set-up: keep-out boxes as red translucent geoms, the workspace drawn as a wire-frame
    of thin green capsules along its 12 edges (visual only; none of them collide)."""
    lines = []
    for box in cfg.keepouts:
        c, h = (box.lo + box.hi) / 2, (box.hi - box.lo) / 2
        lines.append(f'    <geom name={quoteattr("keepout_" + box.name)} type="box" pos="{_v(c)}" '
                     f'size="{_v(h)}" rgba="0.9 0.2 0.2 0.25"/>')
    lo, hi = cfg.workspace.lo, cfg.workspace.hi
    k = 0
    for a in range(3):
        b, c = [x for x in range(3) if x != a]
        for sb in (lo[b], hi[b]):
            for sc in (lo[c], hi[c]):
                p0, p1 = np.empty(3), np.empty(3)
                p0[a], p1[a] = lo[a], hi[a]
                p0[b] = p1[b] = sb
                p0[c] = p1[c] = sc
                lines.append(f'    <geom name="workspace_edge{k}" type="capsule" fromto="{_v(p0)} {_v(p1)}" '
                             f'size="0.003" rgba="0.1 0.8 0.2 0.6" />')
                k += 1
    return arm_mjcf(arm, extra_worldbody="\n".join(lines), **kw)


def mpl_model_text() -> str:
    """``sim/mpl_right.xml``: the MPL of Table I with the default ``[sim]`` parameters."""
    from ..arm import mpl_arm
    from .params import SimParams

    d = SimParams()
    return arm_mjcf(mpl_arm(), backlash=d.backlash, timestep=d.timestep, torque_limit=d.torque_limit,
                    lash_friction=d.lash_friction, lash_damping=d.lash_damping)


def scene_text(cfg) -> str:
    """A set-up's scene: its arm with its ``[sim]`` parameters, keep-outs and workspace drawn."""
    from ..arm import load_arm
    from .params import load_sim_sections

    arm = load_arm(cfg.arm_file)
    sim, _ = load_sim_sections(cfg.path, arm.nq)
    return scene_mjcf(arm, cfg, backlash=sim.backlash, timestep=sim.timestep, gravity=sim.gravity,
                      torque_limit=sim.torque_limit, lash_friction=sim.lash_friction, lash_damping=sim.lash_damping,
                      max_velocity_deg=float(np.rad2deg(sim.max_velocity)))
