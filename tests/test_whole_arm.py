"""Whole-arm protection in QP mode (issue 10): every capsule of the arm file is guarded by default,
and closed-loop drives of the hand into every fixture keep every capsule clear.

Clearances are re-computed here from the capsule ends' positions at every tick's q + q̇·dt with
qpsafe.barriers (the segment-to-box distance, itself tested against dense sampling and coal), not
read from QP mode's rows. The least clearance each capsule saw is printed at the end of the session
with the QP tests' other figures (tests/qp_record.py)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import qpsafe
from qpsafe.barriers import BarrierRows, body_barriers, evaluate

from . import qp_record
from .conftest import BASE_TOML, CONFIGS, unhurried


def _note_least(capsule: str, clearance: float) -> None:
    key = f"least body clearance, {capsule} (m)"
    qp_record.WORST[key] = min(qp_record.WORST.get(key, np.inf), float(clearance))


def _checker(cfg, arm):
    """The capsules' barriers of this set-up (the default: every capsule, every keep-out, the hand
    in the workspace), used here only for their clearances."""
    bars = body_barriers(arm, cfg.body, (cfg.workspace.name, cfg.workspace.lo, cfg.workspace.hi),
                         [(b.name, b.lo, b.hi) for b in cfg.keepouts], cfg.qp.margin)
    return BarrierRows(bars, arm.nq)


def _drive(cfg, goal, speed, rate, seconds):
    ctl = qpsafe.SafetyController(cfg, mode="qp")
    arm = ctl.arm
    check = _checker(cfg, arm)
    pairs = [p for b in check.barriers for p in b.pairs]
    q, dt = cfg.start_q.copy(), 1.0 / rate
    least: dict[str, float] = {}
    paths: dict[str, int] = {}
    for _ in range(int(seconds * rate)):
        v = goal - arm.endpoint(q)
        v *= speed / np.linalg.norm(v)
        qdot = ctl.step(q, v, dt)
        paths[ctl.last.path] = paths.get(ctl.last.path, 0) + 1
        q = q + qdot * dt
        for name, c in zip(pairs, check.clearances(evaluate(arm, check.frame_ids, q))):
            cap = name.split("@")[0].split(".")[0]
            least[cap] = min(least.get(cap, np.inf), float(c))
    return least, paths


CASES = [("lying", b) for b in ("torso", "head", "bed")] + [("seated", b) for b in ("torso", "head", "wheelchair")]


@pytest.mark.parametrize("setup, box", CASES)
def test_driving_the_hand_into_a_fixture_keeps_every_capsule_clear(setup, box):
    """0.3 m/s toward the box's centre for 4 s at 50 Hz (the issue's lying/torso drive let the
    forearm 65 mm deep into the torso with the three-ball layout): no capsule breaches any fixture."""
    cfg = unhurried(qpsafe.load_config(CONFIGS / f"{setup}.toml"))
    target = next(b for b in cfg.keepouts if b.name == box)
    least, paths = _drive(cfg, (target.lo + target.hi) / 2, 0.3, 50.0, 4.0)
    for cap, c in least.items():
        _note_least(cap, c)
    assert set(least) == {"upper_arm", "forearm", "hand"}
    assert min(least.values()) >= 0.0, least
    assert paths.get("qp", 0) > 0.5 * sum(paths.values()), paths     # not frozen by fallbacks


@pytest.mark.parametrize("speed, rate", [(1.0, 10.0), (0.3, 500.0), (2.0, 100.0)])
def test_whole_arm_clear_at_other_rates_and_speeds(speed, rate):
    cfg = unhurried(qpsafe.load_config(CONFIGS / "lying.toml"))
    cfg = dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, rate=rate))
    torso = next(b for b in cfg.keepouts if b.name == "torso")
    least, _ = _drive(cfg, (torso.lo + torso.hi) / 2, speed, rate, 2.0 if rate < 200 else 0.6)
    for cap, c in least.items():
        _note_least(cap, c)
    assert min(least.values()) >= 0.0, least


def test_a_setup_that_names_no_capsules_guards_the_whole_arm(write_config):
    cfg = qpsafe.load_config(write_config(BASE_TOML.replace('mode = "paper"', 'mode = "qp"')))
    ctl = qpsafe.SafetyController(cfg)
    labels = ctl.qp.rows.labels
    for cap in ("upper_arm", "forearm", "hand"):
        assert f"{cap}.a@head" in labels and f"{cap}.b@head" in labels      # both ends, on the witness plane
        assert f"{cap}@head" in ctl.qp.pair_labels
    assert "hand.b@workspace:+x" in labels and not any(lab.startswith("forearm.a@workspace") for lab in labels)


def test_an_exemption_removes_exactly_its_pair(write_config):
    cfg = qpsafe.load_config(write_config(BASE_TOML.replace('mode = "paper"', 'mode = "qp"') + """
[[exemption]]
capsule = "upper_arm"
fixture = "head"
reason = "test: the pair is not guarded"

[[capsule]]
name = "forearm"
radius = 0.07
"""))
    ctl = qpsafe.SafetyController(cfg)
    labels = list(ctl.qp.rows.labels)
    pairs = list(ctl.qp.pair_labels)
    assert "upper_arm@head" not in pairs and "forearm@head" in pairs and "hand@head" in pairs
    assert not any(lab.startswith("upper_arm.") and lab.endswith("@head") for lab in labels)
    assert "forearm.a@head" in labels and "forearm.b@head" in labels
    assert ctl.qp.rows.m[labels.index("forearm.a@head")] == pytest.approx(cfg.qp.margin + 0.07)
