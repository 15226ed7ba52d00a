"""Run-time mode switch: the command after a switch is the new law's own; QP is safe from that tick."""

import numpy as np
import pytest

import qpsafe

from .conftest import CONFIGS
from .conftest import law_config
from .test_qp_controller import face_distance_max, independent_check


@pytest.fixture
def seated_cfg():
    return law_config("seated.toml")


def test_switch_gives_exactly_the_new_laws_command(seated_cfg, rng):
    ctl = qpsafe.SafetyController(seated_cfg, mode="paper")
    ref = {m: qpsafe.SafetyController(seated_cfg, mode=m) for m in ("paper", "qp")}
    q, dt = seated_cfg.start_q.copy(), 0.02
    prev = None
    for k in range(400):
        if k % 25 == 0:
            v = rng.uniform(-0.4, 0.4, 3)
            ctl.mode = "qp" if ctl.mode == "paper" else "paper"
        qd = ctl.step(q, v, dt)
        want = ref[ctl.mode].step(q, v, dt)
        # no jump beyond what the new law commands: the output is the new law's output
        np.testing.assert_allclose(qd, want, atol=1e-6)
        assert ctl.last.mode == ctl.mode and (ctl.last.path == "paper") == (ctl.mode == "paper")
        if prev is not None:
            assert np.all(np.isfinite(qd))
        prev = qd
        q = q + qd * dt


def test_mode_from_config_and_cli_choices(write_config, seated_cfg):
    from qpsafe.cli import main

    assert "qp" in qpsafe.config.MODES
    ctl = qpsafe.SafetyController(seated_cfg, mode="qp")
    assert ctl.mode == "qp"
    ctl.mode = "paper"
    assert ctl.mode == "paper"
    with pytest.raises(SystemExit):
        main(["run", "--config", str(CONFIGS / "seated.toml"), "--mode", "magic", "--commands", "x.csv"])


def test_cli_runs_qp_mode(tmp_path, capsys):
    from qpsafe.cli import main

    rc = main(["run", "--config", str(CONFIGS / "lying.toml"), "--mode", "qp", "--commands",
               str(CONFIGS / "commands" / "series1_boundary.csv"), "--out", str(tmp_path), "--duration", "6"])
    out = capsys.readouterr().out
    assert rc == 0 and "qp mode" in out
    assert (tmp_path / "log.csv").exists()


def test_switch_to_qp_inside_a_slowdown_zone_is_safe_from_that_tick(seated_cfg, arm):
    """Paper mode brings the hand into the head's slow-down zone; QP takes over there."""
    head = next(b for b in seated_cfg.keepouts if b.name == "head")
    ctl = qpsafe.SafetyController(seated_cfg, mode="paper")
    q, dt = seated_cfg.start_q.copy(), 0.02
    centre = (head.lo + head.hi) / 2
    for _ in range(400):
        toward = centre - arm.endpoint(q)
        toward *= 0.3 / np.linalg.norm(toward)             # 0.3 m/s at the face
        q = q + ctl.step(q, toward, dt) * dt
        if face_distance_max(arm.endpoint(q), head) < 0.5 * seated_cfg.fixtures.slowdown_distance:
            break
    d0 = face_distance_max(arm.endpoint(q), head)
    assert 0 < d0 < seated_cfg.fixtures.slowdown_distance      # within d* of the head
    ctl.mode = "qp"
    for _ in range(300):
        push = centre - arm.endpoint(q)
        qd = ctl.step(q, push * (1.0 / np.linalg.norm(push)), dt)   # and now push hard into the head
        independent_check(ctl, q, qd, dt)
        q = q + qd * dt
        assert face_distance_max(arm.endpoint(q), head) >= seated_cfg.qp.margin - 1e-3
