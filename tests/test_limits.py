"""qpsafe.limits on every joint index and both sides: the velocity scaling and the position stops.

The module docstring's contract: the whole vector is scaled by one factor so that no |q̇_i| exceeds
its limit (the direction kept), and after scaling each joint is clipped so that q_i + q̇_i·dt stays in
[q_min, q_max]; a joint already outside may only move back toward its range, never be driven
further out, and is never thrown back faster than the scaled command.
"""

import numpy as np
import pytest

from qpsafe.limits import scale_to_velocity_limits, stop_at_position_limits

N = 7
VMAX = np.full(N, 2.0)
Q_MIN, Q_MAX = np.full(N, -1.0), np.full(N, 1.0)


@pytest.mark.parametrize("i", range(N))
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_the_fastest_joint_is_limited_whichever_it_is(i, sign):
    qd = np.full(N, 0.1)
    qd[i] = sign * 10.0
    out, s = scale_to_velocity_limits(qd, VMAX)
    assert np.abs(out).max() == pytest.approx(2.0, rel=1e-15)
    assert out[i] == pytest.approx(sign * 2.0, rel=1e-15)
    assert s == pytest.approx(0.2, rel=1e-15)
    np.testing.assert_allclose(out, qd * s, rtol=1e-15)          # one factor: the direction is kept


@pytest.mark.parametrize("i", range(N))
def test_each_joint_has_its_own_limit(i):
    vmax = np.full(N, 10.0)
    vmax[i] = 1.0                                  # only joint i is slow
    qd = np.full(N, 3.0)
    out, s = scale_to_velocity_limits(qd, vmax)
    assert out[i] == pytest.approx(1.0, rel=1e-15) and s == pytest.approx(1 / 3, rel=1e-15)
    assert np.all(np.abs(out) <= vmax * (1 + 1e-15))


def test_within_the_limits_nothing_changes():
    qd = np.array([2.0, -2.0, 1.0, 0.0, -0.5, 1.999, 2.0])   # at the limit exactly is within it
    out, s = scale_to_velocity_limits(qd, VMAX)
    np.testing.assert_array_equal(out, qd)
    assert s == 1.0


def test_zero_command_is_unchanged():
    out, s = scale_to_velocity_limits(np.zeros(N), VMAX)
    np.testing.assert_array_equal(out, np.zeros(N))
    assert s == 1.0


@pytest.mark.parametrize("i", range(N))
def test_a_joint_below_its_range_is_not_thrown_back(i):
    """Below q_min with a zero or slow command: the joint is left as commanded (never pushed up)."""
    q = np.zeros(N)
    q[i] = -1.5                                    # 0.5 rad below q_min
    for cmd in (0.0, 0.1, -0.3):
        qd = np.zeros(N)
        qd[i] = cmd
        out, clamped = stop_at_position_limits(qd, q, Q_MIN, Q_MAX, 0.02)
        assert out[i] == (max(cmd, 0.0)), (cmd, out[i])   # moving further out is stopped, back is kept
        assert clamped[i] == (cmd < 0.0)
        assert not np.delete(clamped, i).any()


@pytest.mark.parametrize("i", range(N))
def test_a_joint_above_its_range_is_not_thrown_back(i):
    q = np.zeros(N)
    q[i] = 1.5
    for cmd in (0.0, -0.1, 0.3):
        qd = np.zeros(N)
        qd[i] = cmd
        out, clamped = stop_at_position_limits(qd, q, Q_MIN, Q_MAX, 0.02)
        assert out[i] == min(cmd, 0.0), (cmd, out[i])
        assert clamped[i] == (cmd > 0.0)


@pytest.mark.parametrize("i", range(N))
def test_a_joint_stops_exactly_at_either_end_of_its_range(i):
    dt = 0.5
    q = np.zeros(N)
    q[i] = 0.75                                    # 0.25 rad to q_max, 1.75 rad to q_min
    up = np.zeros(N)
    up[i] = 2.0
    out, clamped = stop_at_position_limits(up, q, Q_MIN, Q_MAX, dt)
    assert out[i] == pytest.approx(0.5, rel=1e-15) and clamped[i]      # (1 − 0.75)/0.5
    down = -up
    out, clamped = stop_at_position_limits(down, q, Q_MIN, Q_MAX, dt)
    assert out[i] == -2.0 and not clamped[i]                           # 1.75 rad of room: untouched
    q[i] = -0.75
    out, clamped = stop_at_position_limits(down, q, Q_MIN, Q_MAX, dt)
    assert out[i] == pytest.approx(-0.5, rel=1e-15) and clamped[i]
    assert q[i] + out[i] * dt == pytest.approx(-1.0, abs=1e-15)


def test_inside_the_range_a_slow_command_is_untouched():
    q = np.linspace(-0.5, 0.5, N)
    qd = np.linspace(-0.3, 0.3, N)
    out, clamped = stop_at_position_limits(qd, q, Q_MIN, Q_MAX, 0.02)
    np.testing.assert_array_equal(out, qd)
    assert not clamped.any()


@pytest.mark.parametrize("fraction", [0.999, 0.75, 0.51, 0.25])
def test_a_command_below_the_limits_is_never_scaled_up(fraction):
    """Scaling only ever slows: a command at a fraction of the limits comes back unchanged, s = 1."""
    qd = np.linspace(-1.0, 1.0, N) * 2.0 * fraction
    out, s = scale_to_velocity_limits(qd, VMAX)
    np.testing.assert_array_equal(out, qd)
    assert s == 1.0
