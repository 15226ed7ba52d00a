"""The sim's fast paths (issue 11's real-time factor) give the results of the plain ones, bit for bit."""

from __future__ import annotations

from pathlib import Path

import numpy as np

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
    assert calls["shortcut"] > 20 and calls["slips"] > 20     # both paths ran
    assert np.array_equal(fast, _drive(True, monkeypatch))
