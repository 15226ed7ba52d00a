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


@pytest.mark.parametrize("mode", ["paper", "qp"])
@pytest.mark.parametrize("rate", ["1.0", "7.99", "4000.5", "1e12"])
def test_rate_outside_8_hz_to_4_khz_is_refused_in_every_mode(write_config, mode, rate):
    """The monitor is proven for 2^-12 s ≤ dt ≤ 0.125 s; paper mode at 1 Hz breaches the head (issue 9):
    both modes accept 8 Hz to 4 kHz only."""
    bad(write_config, 'mode = "paper"', f'mode = "{mode}"\nrate = {rate}', "controller.rate", "8 Hz", "4000 Hz")


@pytest.mark.parametrize("mode", ["paper", "qp"])
@pytest.mark.parametrize("rate", ["8.0", "4000.0"])
def test_rate_range_ends_are_accepted(write_config, mode, rate):
    cfg = qpsafe.load_config(write_config(BASE_TOML.replace('mode = "paper"', f'mode = "{mode}"\nrate = {rate}')))
    assert cfg.controller.rate == float(rate)


def test_not_utf8_is_a_config_error(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(BASE_TOML.replace("head", "t\xeate").encode("latin-1"))
    with pytest.raises(qpsafe.ConfigError, match="not UTF-8"):
        qpsafe.load_config(path)


def test_max_joint_velocity_per_joint_count_is_checked(write_config):
    bad(write_config, "damping = 0.005", "damping = 0.005\nmax_joint_velocity = [90, 90, 90, 90, 90, 90]",
        "controller.max_joint_velocity has 6 values, the arm 7 joints")


# -- set-up validation gaps (issue 9, item 7) and caps (item 5) ------------------------------------------
def keepout(name, lo, hi):
    return f"\n[[keepout]]\nname = \"{name}\"\nmin = {list(lo)}\nmax = {list(hi)}\n"


def test_keepouts_that_together_cover_the_workspace_are_refused(write_config):
    """Two boxes, each leaving room alone, together cover the workspace: no free room (a box that
    swallows the workspace alone is test_keepout_swallows_workspace)."""
    halves = keepout("front", [-1, -1, -1], [0.3, 1, 1]) + keepout("back", [0.3, -1, -1], [1, 1, 1])
    bad(write_config, None, halves, "keepout", "cover the whole workspace")
    qpsafe.load_config(write_config(BASE_TOML + keepout("front", [-1, -1, -1], [0.3, 1, 1])))


@pytest.mark.parametrize("gap, ok", [(0.039, False), (0.041 + 0.04, True)])
def test_a_gap_narrower_than_twice_the_margin_is_no_room(write_config, gap, ok):
    """Keep-outs grown by qp.margin (0.02 m) close a gap narrower than 2·margin; a wider gap is room."""
    text = BASE_TOML + keepout("a", [-1, -1, -1], [0.25, 1, 1]) + keepout("b", [0.25 + gap, -1, -1], [1, 1, 1])
    if ok:
        qpsafe.load_config(write_config(text))
    else:
        bad(write_config, None, text[len(BASE_TOML):], "keepout", "no free room")


def test_a_margin_too_large_for_the_workspace_is_refused(write_config):
    """2·margin ≥ the workspace's extent on some axis (x: 0.60 m): the endpoint could never be inside."""
    bad(write_config, None, "\n[qp]\nmargin = 0.3\n", "qp.margin", "extent on x")
    qpsafe.load_config(write_config(BASE_TOML + "\n[qp]\nmargin = 0.2\n"))


def test_a_point_radius_too_large_for_the_workspace_is_refused(write_config):
    cp = '\n[[control_point]]\nframe = "endpoint"\nradius = 0.30\n'
    bad(write_config, None, cp, "control_point[0].radius", "never be inside")


@pytest.mark.parametrize("value", ["1e308", "230", "[90, 90, 90, 300, 90, 90, 90]"])
def test_max_joint_velocity_above_the_proven_cap_is_refused(write_config, value):
    """The monitor is proven for |q̇_i| ≤ 4 rad/s (229.18 deg/s): a higher limit is refused, not
    silently capped."""
    bad(write_config, "damping = 0.005", f"damping = 0.005\nmax_joint_velocity = {value}",
        "controller.max_joint_velocity", "229.18 deg/s", "4 rad/s")


def test_max_joint_velocity_just_below_the_cap_is_accepted(write_config):
    cfg = qpsafe.load_config(write_config(BASE_TOML.replace("damping = 0.005", "damping = 0.005\nmax_joint_velocity = 229.1")))
    assert cfg.controller.max_joint_velocity[0] == pytest.approx(np.deg2rad(229.1))


def test_start_pose_of_the_wrong_length_is_refused_at_load(write_config):
    bad(write_config, None, "\n[start]\nq_deg = [0.0, 10.0]\n", "start.q_deg has 2 values, the arm 7 joints")


def test_start_pose_outside_the_joint_limits_is_refused_at_load(write_config):
    bad(write_config, None, "\n[start]\nq_deg = [40, 0, 20, 170, 0, 0, 0]\n", "start.q_deg", "joint limits", "joint 4")


@pytest.mark.parametrize("extra, match", [
    ("damping = 1" + "0" * 400, ("controller.damping", "must be finite")),
    ("damping = 1" + "0" * 5000, ("not valid TOML",)),
    ("damping = 0.005\nx = " + "[" * 5000 + "]" * 5000, ("nested too deeply",)),
])
def test_huge_or_deep_values_are_config_errors(write_config, extra, match):
    bad(write_config, "damping = 0.005", extra, *match)


def test_max_iterations_is_capped(write_config):
    bad(write_config, None, "\n[qp]\nmax_iterations = " + "1" + "0" * 400 + "\n", "qp.max_iterations", "10000")
    bad(write_config, None, "\n[qp]\nmax_iterations = 10001\n", "qp.max_iterations", "from 1 to 10000")


def test_keepout_count_is_capped_and_names_checked_in_linear_time(write_config):
    from qpsafe.config import MAX_KEEPOUTS

    many = "".join(keepout(f"k{i}", [0.5, 0.2, 0.2], [0.55, 0.25, 0.24]) for i in range(MAX_KEEPOUTS + 1))
    bad(write_config, None, many, "keepout", f"at most {MAX_KEEPOUTS}")
    dup = keepout("k", [0.5, 0.2, 0.2], [0.55, 0.25, 0.24]) * 2
    bad(write_config, None, dup, "keepout[2].name", "used twice")


def test_file_size_is_capped(tmp_path):
    from qpsafe.config import MAX_FILE_BYTES

    big = tmp_path / "big.toml"
    big.write_text(BASE_TOML + "#" * MAX_FILE_BYTES)
    with pytest.raises(qpsafe.ConfigError, match="larger than"):
        qpsafe.load_config(big)
    with pytest.raises(qpsafe.ConfigError, match="larger than"):
        qpsafe.load_config("/dev/zero")
