"""The plant: the MuJoCo MPL (:mod:`.mjcf`) with backlash, driven like the MPL's motor controllers,
and sensed like the MPL (:mod:`.sensors`).

``step(qdot_cmd, dt)`` holds the joint-velocity command for dt (the host's tick), MuJoCo runs at
``[sim] timestep`` (1 kHz) and the sensor fusion at ``[sensors] fusion_rate`` (500 Hz).
``percepts()`` is the q the controller sees; ``truth()`` the true output angles (motor + lash) and
the true site positions (MuJoCo's own kinematics, not Pinocchio's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from ..arm import Arm, load_arm
from ..config import Config
from .mjcf import arm_mjcf
from .params import SensorParams, SimParams, load_sim_sections
from .sensors import Sensors


#: The lash hinge's stop is MuJoCo's soft joint limit (time constant 2 ms at the default 1 ms step):
#: a reversal drives the output past the gap's edge by a little. Measured for reversals up to the
#: MPL's 120°/s: under 0.3° with a 2° gap (tests/test_sim_plant.py), under 0.15° at the default
#: 0.25° gap (tests/test_sim_sensing.py); a [sensing] backlash bound counts the gap plus twice the
#: overshoot (the shipped 0.6° = 0.25 + 2 × 0.15 + the Hall slip).
LASH_STOP = float(np.deg2rad(0.3))


@dataclass(frozen=True)
class Truth:
    """Ground truth at one instant (what Vicon would measure, exactly)."""

    t: float
    q: np.ndarray              # (n,) true output angles, rad
    q_motor: np.ndarray        # (n,) motor-side angles (before the lash), rad
    sites: dict[str, np.ndarray]   # site name → (3,) position in frame 0, m


@dataclass(frozen=True)
class Samples:
    """The fusion-rate samples of the last :meth:`Plant.step`: time, true q, site positions, percepts."""

    t: np.ndarray          # (K,)
    q: np.ndarray          # (K, n) true output angles
    q_motor: np.ndarray    # (K, n) motor-side angles
    sites: np.ndarray      # (K, S, 3), in the order of Plant.site_names
    percepts: np.ndarray   # (K, n)


def _as_slice(idx: np.ndarray) -> slice | np.ndarray:
    """``idx`` as the basic slice that selects the same elements in order, where it is evenly spaced
    (increasing); else ``idx`` itself."""
    if len(idx) == 0:
        return idx
    step = int(idx[1] - idx[0]) if len(idx) > 1 else 1
    if step > 0 and np.array_equal(idx, np.arange(idx[0], idx[0] + step * len(idx), step)):
        return slice(int(idx[0]), int(idx[0]) + step * len(idx), step)
    return idx


class Plant:
    """The simulated MPL. ``sim``/``sensors`` default to the set-up file's ``[sim]``/``[sensors]``."""

    def __init__(self, cfg: Config, *, sim: SimParams | None = None, sensors: SensorParams | None = None,
                 arm: Arm | None = None):
        self.arm = arm or load_arm(cfg.arm_file)
        n = self.arm.nq
        if sim is None or sensors is None:
            fsim, fsens = load_sim_sections(cfg.path, n)
            sim, sensors = sim or fsim, sensors or fsens
        self.sim, self.sensor_params = sim, sensors
        self.xml = arm_mjcf(self.arm, backlash=sim.backlash, timestep=sim.timestep, gravity=sim.gravity,
                            lash_damping=sim.lash_damping, lash_friction=sim.lash_friction,
                            torque_limit=sim.torque_limit, max_velocity_deg=float(np.rad2deg(sim.max_velocity)))
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        names = [m.actuator(i).name.removesuffix("_motor") for i in range(m.nu)]
        self.joint_names = names
        self._qm = np.array([m.joint(j).qposadr[0] for j in names])
        self._vm = np.array([m.joint(j).dofadr[0] for j in names])
        lash = [m.joint(j + "_lash").qposadr[0] if sim.backlash[i] > 0 else -1 for i, j in enumerate(names)]
        self._has_lash = np.array([a >= 0 for a in lash])
        self._lashed = np.flatnonzero(self._has_lash)          # the same selection, as indices
        self._ql = np.array([a for a in lash if a >= 0], int)
        self._act = np.array([m.actuator_actadr[i] for i in range(m.nu)])
        # the same selections as basic slices where the addresses are evenly spaced (the MJCF's motor and
        # lash hinges alternate): views, not copies, of each step's samples
        self._qm_s, self._ql_s, self._vm_s = _as_slice(self._qm), _as_slice(self._ql), _as_slice(self._vm)
        self._all_lashed = len(self._lashed) == n
        # The motor controllers keep their own (perceived) angle inside Table I: in true angles the
        # set-point's range is Table I shifted by the calibration offset, within the mechanical range.
        cal = np.asarray(sensors.calibration, float)
        m.actuator_actrange[:, 0] = np.maximum(self.arm.q_min, self.arm.q_min + cal)
        m.actuator_actrange[:, 1] = np.minimum(self.arm.q_max, self.arm.q_max + cal)
        self.site_names = [m.site(i).name for i in range(m.nsite)]
        ratio = 1.0 / (sensors.fusion_rate * sim.timestep)
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"fusion period 1/{sensors.fusion_rate:g} s must be a whole number of "
                             f"timesteps ({sim.timestep:g} s)")
        self.fuse_every = int(round(ratio))
        self.sensors = Sensors(self.arm.q_min, self.arm.q_max, sensors)
        # live views of MjData's buffers, copied into one row per fusion sample by one call
        self._views = (self.data.qpos, self.data.qvel, self.data.site_xpos.reshape(-1))
        self._ctrl = self.data.ctrl
        if not np.shares_memory(self._views[2], self.data.site_xpos):
            raise RuntimeError("MjData.site_xpos is not contiguous: no live flat view of it")
        self.t = 0.0
        self._steps = 0
        self._mark_cache: dict[tuple[int, int], np.ndarray] = {}

    # -- state ------------------------------------------------------------------------------------
    def _q_out(self) -> np.ndarray:
        q = self.data.qpos[self._qm].copy()
        q[self._has_lash] += self.data.qpos[self._ql]
        return q

    def reset(self, q: np.ndarray, *, settle: float | None = None) -> None:
        """The arm at rest at motor angles q (lash centred), resting ``settle`` s (default ``[sim] settle``)
        under gravity with the motors holding, then the sensors power up (fused = the encoder)."""
        m, d = self.model, self.data
        q = np.asarray(q, float)
        mujoco.mj_resetData(m, d)
        d.qpos[self._qm] = q
        d.act[self._act] = q
        d.ctrl[:] = 0.0
        mujoco.mj_forward(m, d)
        rest = self.sim.settle if settle is None else settle
        if rest > 0:
            mujoco.mj_step(m, d, nstep=int(round(rest / self.sim.timestep)))
        self.sensors.reset(d.qpos[self._qm], self._q_out())
        d.time = 0.0
        self.t, self._steps = 0.0, 0

    def step(self, qdot_cmd: np.ndarray, dt: float) -> Samples:
        """Hold the command (rad/s, clipped to the motors' limit; a non-finite entry holds that joint) for
        dt seconds, a whole number of timesteps. Returns the fusion-rate samples taken meanwhile."""
        m, d = self.model, self.data
        n_steps = dt / self.sim.timestep
        if not math.isfinite(n_steps) or abs(n_steps - round(n_steps)) > 1e-6 or round(n_steps) < 1:
            raise ValueError(f"dt = {dt!r} s is not a whole number of timesteps ({self.sim.timestep:g} s)")
        n_steps = int(round(n_steps))
        cmd = np.asarray(qdot_cmd, float)
        vmax = self.sim.max_velocity
        if cmd.shape == self._ctrl.shape:          # per joint, as Python floats: np.clip's values, NaN/inf → 0
            isfin = math.isfinite
            self._ctrl[:] = [min(max(c, -vmax), vmax) if isfin(c) else 0.0 for c in cmd.tolist()]
        else:                                      # (a scalar or broadcastable command)
            np.minimum(np.maximum(np.where(np.isfinite(cmd), cmd, 0.0), -vmax), vmax, out=self._ctrl)
        # fusion instants inside this step: every fuse_every-th timestep counted since reset
        first = (-self._steps) % self.fuse_every or self.fuse_every
        marks = range(first, n_steps + 1, self.fuse_every)
        K, S, n = len(marks), len(self.site_names), len(self._qm)
        nq, nv = m.nq, m.nv
        rows = np.empty((K, nq + nv + 3 * S))           # per sample: qpos | qvel | site positions
        state, site_flat = self._views[:2], self._views[2]
        W = nq + nv
        done = 0
        step, kin, cat = mujoco.mj_step, mujoco.mj_kinematics, np.concatenate
        for k, mark in enumerate(marks):
            if mark > done:
                step(m, d, mark - done)
                done = mark
            row = rows[k]
            cat(state, out=row[:W])
            if done < n_steps:
                # the next step's position stage computes the kinematics of this state (the same
                # mj_kinematics on the same qpos) before it integrates: its sites are this sample's
                step(m, d, 1)
                done += 1
            else:
                kin(m, d)
            row[W:] = site_flat
        qpos, qvel = rows[:, :nq], rows[:, nq:nq + nv]
        sites = rows[:, nq + nv:].reshape(K, S, 3)
        ts = self._marks(first, n_steps) + self._steps     # (whole numbers: exact)
        ts *= self.sim.timestep
        qm = qpos[:, self._qm_s]
        if self._all_lashed:
            qo = qm + qpos[:, self._ql_s]
        else:
            qo = qm.copy()
            qo[:, self._lashed] += qpos[:, self._ql_s]
        vm = qvel[:, self._vm_s]
        if done < n_steps:
            mujoco.mj_step(m, d, nstep=n_steps - done)
        self._steps += n_steps
        self.t = float(d.time)
        perc = self.sensors.update(qm, qo, vm) if K else np.empty((0, n))
        return Samples(ts, qo, qm, sites, perc)

    def _marks(self, first: int, n_steps: int) -> np.ndarray:
        """The fusion instants of a step, as timesteps into it (float, read-only; cached per pattern)."""
        key = (first, n_steps)
        out = self._mark_cache.get(key)
        if out is None:
            out = np.array(range(first, n_steps + 1, self.fuse_every), float)
            out.setflags(write=False)
            self._mark_cache[key] = out
        return out

    # -- what is seen, what is true --------------------------------------------------------------------
    def percepts(self) -> np.ndarray:
        """The joint angles the controller sees (rad): the latest fused sample."""
        assert self.sensors.state is not None, "Plant.reset first"
        return self.sensors.state.fused.copy()

    def truth(self) -> Truth:
        m, d = self.model, self.data
        mujoco.mj_kinematics(m, d)
        return Truth(self.t, self._q_out(), d.qpos[self._qm].copy(),
                     {name: d.site_xpos[i].copy() for i, name in enumerate(self.site_names)})
