"""load_config: the shipped set-ups load; every class of error names file, key and problem."""

import numpy as np
import pytest

import qpsafe

from .conftest import BASE_TOML, CONFIGS


@pytest.mark.parametrize("name", ["seated.toml", "lying.toml"])
def test_shipped_configs_load_and_start_in_open_space(name, arm):
    cfg = qpsafe.load_config(CONFIGS / name)
    assert cfg.controller.mode == "paper"
    assert cfg.fixtures.slowdown_distance == 0.10 and cfg.fixtures.pushback_distance == 0.025
    names = {k.name for k in cfg.keepouts}
    assert "head" in names and "torso" in names and "mount" in names
    assert arm.within_limits(cfg.start_q)
    p = arm.endpoint(cfg.start_q)
    assert -cfg.workspace.signed_distance(p) >= 0.10
    assert all(k.signed_distance(p) >= 0.10 for k in cfg.keepouts)


def test_base_values(base_config):
    cfg = qpsafe.load_config(base_config)
    assert cfg.controller.damping == 0.005
    np.testing.assert_allclose(cfg.controller.max_joint_velocity, np.deg2rad(120))
    assert cfg.keepouts[0].name == "head"


def bad(write_config, old, new, *match):
    text = BASE_TOML.replace(old, new) if old else BASE_TOML + new
    assert text != BASE_TOML
    path = write_config(text)
    with pytest.raises(qpsafe.ConfigError) as exc:
        qpsafe.load_config(path)
    msg = str(exc.value)
    assert str(path) in msg
    for m in match:
        assert m in msg, msg
    return msg


def test_unknown_key(write_config):
    bad(write_config, "damping = 0.005", "damping = 0.005\ndampng = 1", "controller.dampng", "unknown key")


def test_unknown_table(write_config):
    bad(write_config, None, "\n[extra]\nx = 1\n", "extra", "unknown key")


def test_missing_key(write_config):
    bad(write_config, "pushback_distance = 0.025\n", "", "fixtures.pushback_distance", "missing")


def test_missing_table(write_config):
    bad(write_config, "[workspace]\nmin = [0.0, -0.40, -0.50]\nmax = [0.60, 0.30, 0.25]\n", "", "workspace", "missing")


def test_wrong_type(write_config):
    bad(write_config, "damping = 0.005", 'damping = "small"', "controller.damping", "number")
    bad(write_config, "damping = 0.005", "damping = true", "controller.damping", "number")


def test_non_finite(write_config):
    bad(write_config, "pushback_speed = 1.0", "pushback_speed = nan", "fixtures.pushback_speed", "finite")
    bad(write_config, "max = [0.60, 0.30, 0.25]", "max = [0.60, inf, 0.25]", "workspace.max", "finite")


def test_min_not_below_max(write_config):
    bad(write_config, "max = [0.12, 0.28, -0.26]", "max = [0.12, -0.02, -0.26]", "keepout[0].min", "on y")


def test_pushback_not_below_slowdown(write_config):
    bad(write_config, "pushback_distance = 0.025", "pushback_distance = 0.10", "pushback_distance", "must be <")


def test_non_positive_distance(write_config):
    bad(write_config, "slowdown_distance = 0.10", "slowdown_distance = 0.0", "slowdown_distance", "> 0")
    bad(write_config, "damping = 0.005", "damping = -0.1", "controller.damping", "≥ 0")


def test_keepout_swallows_workspace(write_config):
    bad(write_config, None, '\n[[keepout]]\nname = "room"\nmin = [-1, -1, -1]\nmax = [1, 1, 1]\n', "swallows")


def test_duplicate_keepout_name(write_config):
    bad(write_config, None, '\n[[keepout]]\nname = "head"\nmin = [0, 0, 0]\nmax = [0.1, 0.1, 0.1]\n', "used twice")


def test_wrong_vector_length(write_config):
    bad(write_config, "max = [0.60, 0.30, 0.25]", "max = [0.60, 0.30]", "workspace.max", "3 numbers")


def test_unknown_mode(write_config):
    bad(write_config, 'mode = "paper"', 'mode = "magic"', "controller.mode", "paper")


def test_invalid_toml(write_config):
    bad(write_config, "[controller]", "[controller", "not valid TOML")


def test_missing_file(tmp_path):
    with pytest.raises(qpsafe.ConfigError, match="cannot read"):
        qpsafe.load_config(tmp_path / "nope.toml")


@pytest.mark.parametrize("value, problem", [("0", "> 0"), ("-1", "> 0"), ("1000", "≤ 100")])
def test_max_input_speed_range(write_config, value, problem):
    bad(write_config, "[controller]", f"[controller]\nmax_input_speed = {value}", "controller.max_input_speed", problem)


def test_damping_range(write_config):
    bad(write_config, "damping = 0.005", "damping = 1e200", "controller.damping", "≤ 1")


def test_qp_mode_below_the_proven_rate_is_refused(write_config):
    """QP mode's monitor is proven for dt ≤ 0.125 s: a QP set-up at 5 Hz would stop every tick."""
    bad(write_config, 'mode = "paper"', 'mode = "qp"\nrate = 5.0', "controller.rate", "8 Hz")
    qpsafe.load_config(write_config(BASE_TOML.replace('mode = "paper"', 'mode = "qp"\nrate = 8.0')))
    qpsafe.load_config(write_config(BASE_TOML.replace('mode = "paper"', 'mode = "paper"\nrate = 5.0')))


def test_not_utf8_is_a_config_error(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(BASE_TOML.replace("head", "t\xeate").encode("latin-1"))
    with pytest.raises(qpsafe.ConfigError, match="not UTF-8"):
        qpsafe.load_config(path)


def test_max_joint_velocity_per_joint_count_is_checked(write_config):
    path = write_config(BASE_TOML.replace("damping = 0.005", "damping = 0.005\nmax_joint_velocity = [90, 90, 90, 90, 90, 90]"))
    cfg = qpsafe.load_config(path)
    with pytest.raises(qpsafe.ConfigError, match="6 values, the arm 7 joints"):
        qpsafe.SafetyController(cfg)
