"""The sim's fast paths (issue 11's real-time factor) give the results of the plain ones, bit for bit."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from qpsafe.arm import load_arm
from qpsafe.config import load_config
from qpsafe.sim.plant import Plant
from qpsafe.sim.sensors import Sensors
from qpsafe.sim.validate import frame_positions

ROOT = Path(__file__).resolve().parent.parent
CFG = load_config(ROOT / "configs" / "seated.toml")


def test_frame_positions_are_the_kinematics_positions_bit_for_bit():
    arm = load_arm(CFG.arm_file)
    ids = [c.frame_a for c in arm.capsules] + [c.frame_b for c in arm.capsules] + sorted(arm.named.values())
    fast = frame_positions(arm, ids)
    rng = np.random.default_rng(7)
    out = np.empty((len(ids), 3))
    for _ in range(2000):
        q = rng.uniform(arm.q_min - 0.5, arm.q_max + 0.5)     # inside the limits and past them
        want = arm.kinematics(q, ids)[0]
        assert np.array_equal(fast(q), want)
        assert fast(q, out) is out and np.array_equal(out, want)


def test_a_command_past_the_motor_limit_is_the_limit_and_nan_holds():
    vmax = Plant(CFG).sim.max_velocity
    a, b = Plant(CFG), Plant(CFG)
    a.reset(CFG.start_q)
    b.reset(CFG.start_q)
    wild = np.array([10.0, -10.0, np.nan, np.inf, -np.inf, 0.5 * vmax, -vmax])
    tame = np.array([vmax, -vmax, 0.0, 0.0, 0.0, 0.5 * vmax, -vmax])
    for _ in range(5):
        sa, sb = a.step(wild, 0.02), b.step(tame, 0.02)
        for f in ("t", "q", "q_motor", "sites", "percepts"):
            assert np.array_equal(getattr(sa, f), getattr(sb, f)), f
    assert np.array_equal(a.data.ctrl, tame)


def _drive(monkeypatch_general: bool, monkeypatch) -> np.ndarray:
    p = Plant(CFG)
    if monkeypatch_general:        # the general path: zero increments through the cumulative sum
        general = Sensors._slips

        def zeros_not_none(self, v):
            inc = general(self, v)
            return np.zeros(v.shape) if inc is None else inc

        monkeypatch.setattr(Sensors, "_slips", zeros_not_none)
    p.reset(CFG.start_q)
    out = []
    for k in range(150):           # slow waves, then fast reversals (the slip path) and slow again
        speed = 1.5 if 40 <= k < 100 else 0.02       # rad/s; slip_speed is 60°/s
        cmd = np.full(7, speed * (1 if (k // 10) % 2 else -1))
        out.append(p.step(cmd, 0.02).percepts)
    monkeypatch.undo()
    return np.concatenate(out)


def test_the_no_slip_shortcut_gives_the_general_paths_percepts(monkeypatch):
    general, calls = Sensors._slips, {"shortcut": 0, "slips": 0}

    def counted(self, v):
        inc = general(self, v)
        calls["shortcut" if inc is None else "slips"] += 1
        return inc

    monkeypatch.setattr(Sensors, "_slips", counted)
    fast = _drive(False, monkeypatch)
    assert calls["shortcut"] > 20 and calls["slips"] > 10     # both paths ran (increments: ticks with a reversal)
    assert np.array_equal(fast, _drive(True, monkeypatch))


# -- the plant's and the loop's further fast paths (issue 11: paper mode at ≥ 20× real time) ------------

def _samples(plant: Plant, ticks: int = 120) -> list[np.ndarray]:
    plant.reset(CFG.start_q)
    out = []
    for k in range(ticks):
        speed = 1.5 if 40 <= k < 80 else 0.05
        s = plant.step(np.full(7, speed * (1 if (k // 10) % 2 else -1)), 0.02 if k % 9 else 0.004)
        out += [s.t, s.q, s.q_motor, s.sites, s.percepts]
    return out


def _plain_selections(plant: Plant) -> Plant:
    """The plant with its motor/lash/velocity selections as index arrays (the general path)."""
    plant._qm_s, plant._ql_s, plant._vm_s, plant._all_lashed = plant._qm, plant._ql, plant._vm, False
    return plant


def test_as_slice_selects_the_same_elements():
    from qpsafe.sim.plant import _as_slice

    x = np.arange(40) * 1.5
    for idx in ([0, 2, 4, 6], [1, 3, 5], [7], [0, 1, 2], [0, 1, 3], [5, 4], [2, 2], []):
        a = np.array(idx, int)
        s = _as_slice(a)
        assert np.array_equal(x[s], x[a])
        assert isinstance(s, slice) == (idx in ([0, 2, 4, 6], [1, 3, 5], [7], [0, 1, 2]))


@pytest.mark.parametrize("lash", ["all", "some"])
def test_the_plants_slices_are_its_index_arrays_bit_for_bit(lash):
    from qpsafe.sim.params import load_sim_sections

    sim, sens = load_sim_sections(CFG.path, 7)
    if lash == "some":                                 # joints without a lash hinge: the masked path
        sim = replace(sim, backlash=np.where(np.arange(7) % 3 == 0, 0.0, sim.backlash))
    fast = Plant(CFG, sim=sim, sensors=sens)
    assert fast._all_lashed == (lash == "all") and (lash == "some" or isinstance(fast._qm_s, slice))
    a, b = _samples(fast), _samples(_plain_selections(Plant(CFG, sim=sim, sensors=sens)))
    assert all(x.shape == y.shape and np.array_equal(x.view(np.uint64), y.view(np.uint64)) for x, y in zip(a, b))


def test_the_encoders_segment_table_is_the_plain_interpolation_bit_for_bit():
    e = Plant(CFG).sensors.encoder
    rng = np.random.default_rng(3)
    q = rng.uniform(-3, 3, (500, 7))
    got = e.read(q, np.random.default_rng(1))
    # the plain lookup: table[k] + (x − k)(table[k+1] − table[k]), from the same raw codes
    L = e.table.shape[1] - 1

    def plain_read(q_out, rng_):
        u = q_out + e.zero
        phi = u + e.amp * np.sin(u + e.psi)
        full = 2 ** e.bits - 1
        mid = full / 2
        ch = np.sin(phi[None] + np.array([0.0, np.pi / 2]).reshape(2, 1, 1)) * mid + mid
        ch += rng_.uniform(-e.noise, e.noise, ch.shape)
        ch = np.clip(np.round(ch), 0, full) - mid
        code = np.floor(np.arctan2(ch[0], ch[1]) * (2 ** e.bits / (2 * np.pi))) % 2 ** e.bits
        x = (code + 0.5) * (L / 2 ** e.bits)
        k = np.minimum(x.astype(np.intp), L - 1)
        rows = np.arange(q_out.shape[-1])
        return e.table[rows, k] + (x - k) * (e.table[rows, k + 1] - e.table[rows, k])

    want = plain_read(q, np.random.default_rng(1))
    assert np.array_equal(got.view(np.uint64), want.view(np.uint64))
    assert not e.segments.flags.writeable


def test_paper_mode_validate_takes_the_percept_endpoint_from_the_tick_bit_for_bit(monkeypatch):
    """Paper mode on a velocity script: the loop's only kinematics are the tick's, and the recorded
    endpoint by percepts is the FK of the percepts, bit for bit."""
    from qpsafe.loop import load_commands
    from qpsafe.sim import validate

    seen, calls = [], {"fk": 0}
    percepts = Plant.percepts
    monkeypatch.setattr(Plant, "percepts", lambda self: seen.append(percepts(self)) or seen[-1].copy())
    real_fp = validate.frame_positions

    def counted(arm, ids, data=None):
        f = real_fp(arm, ids, data)

        def g(q, out=None):
            calls["fk"] += 1
            return f(q, out)
        return g

    monkeypatch.setattr(validate, "frame_positions", counted)
    monkeypatch.setattr(validate, "body_clearances", lambda *a, **k: {})
    r = validate.run_series(CFG, "paper", load_commands("series3_circumvent"), duration=1.0)
    assert calls["fk"] == 0 and len(seen) == len(r.t)
    arm = load_arm(CFG.arm_file)
    fk = frame_positions(arm, [arm.named["endpoint"]])
    want = np.array([fk(q)[0] for q in seen])
    assert np.array_equal(r.p_percept[:, 0].view(np.uint64), want.view(np.uint64))


def test_last_directions_are_the_vectorised_sign_of_the_last_motion():
    from qpsafe.sim.sensors import _last_directions

    rng = np.random.default_rng(9)
    band = Sensors.DEAD_BAND
    for _ in range(300):
        v = rng.choice([0.0, -0.0, 5e-4, -5e-4, band, -band, 2e-3, -2e-3, 0.3, -1.5, np.nan, np.inf, -np.inf], (10, 7))
        old = rng.choice([0.0, 1.0, -1.0], 7)
        moving = np.abs(v) > band                                    # the formula the fast path had
        last = len(v) - 1 - np.argmax(moving[::-1], axis=0)
        want = np.where(moving.any(axis=0), np.sign(v[last, np.arange(7)]), old)
        got = np.array(_last_directions(v.tolist(), old.tolist(), band))
        assert np.array_equal(got.view(np.uint64), want.view(np.uint64))


@pytest.mark.parametrize("rate", [500.0, 1000.0, 250.0])
def test_each_samples_sites_are_mj_kinematics_of_its_state(rate):
    """The plant takes a sample's sites from the next step's position stage (kinematics of the same
    qpos) instead of a separate mj_kinematics: the same sites and states, bit for bit, at any fusion
    period and for steps that end between fusion instants."""
    import mujoco

    from qpsafe.sim.params import load_sim_sections

    sim, sens = load_sim_sections(CFG.path, 7)
    sens = replace(sens, fusion_rate=rate)
    fast, ref = Plant(CFG, sim=sim, sensors=sens), Plant(CFG, sim=sim, sensors=sens)
    fast.reset(CFG.start_q)
    ref.reset(CFG.start_q)
    m, d = ref.model, ref.data
    steps = 0
    for k in range(60):
        cmd = np.full(7, 0.8 * (1 if (k // 7) % 2 else -1))
        dt = [0.02, 0.003, 0.001, 0.004][k % 4]
        s = fast.step(cmd, dt)
        n = int(round(dt / sim.timestep))
        d.ctrl[:] = np.clip(cmd, -sim.max_velocity, sim.max_velocity)
        qpos, sites, done = [], [], 0
        for mark in range(1, n + 1):
            mujoco.mj_step(m, d)
            if (steps + mark) % fast.fuse_every == 0:
                mujoco.mj_kinematics(m, d)
                qpos.append(d.qpos.copy())
                sites.append(d.site_xpos.copy())
        steps += n
        assert len(s.t) == len(sites)
        if sites:
            assert np.array_equal(s.sites.view(np.uint64), np.array(sites).view(np.uint64))
            assert np.array_equal(s.q_motor.view(np.uint64), np.array(qpos)[:, fast._qm].view(np.uint64))
    assert np.array_equal(fast.data.qpos, ref.data.qpos) and np.array_equal(fast.data.qvel, ref.data.qvel)
