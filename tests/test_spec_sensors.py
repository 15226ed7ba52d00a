"""The simulated MPL sensors (qpsafe/sim/sensors.py, Sec. II-B of the paper), clause by clause.

Each test states one behaviour of the sensor model and checks it against an independent account of
it (numpy's own interpolation, a fixed-point solve, counting Hall steps by hand), at the values where
it changes: the centre of every raw code of the 12-bit encoder and every interval of the 64-entry
table, a Hall count edge, the fusion's step limit, a reversal exactly at the slip speed and exactly
at the dead band, on every joint. Driven without MuJoCo: the sensors alone, fed motor and output
angles and motor velocities (issue 16, the sim-sensors mutation target).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from qpsafe.sim.params import SensorParams
from qpsafe.sim.sensors import Encoder, Sensors

N = 7
Q_MIN = np.deg2rad([-40.0, -90.0, -30.0, 0.0, -90.0, -60.0, -45.0])
Q_MAX = np.deg2rad([175.0, 20.0, 120.0, 135.0, 90.0, 15.0, 45.0])
IDEAL = SensorParams().ideal()
CODE = lambda bits: 2 * np.pi / 2 ** bits                  # noqa: E731 - one raw code, electrical rad


def solve_u(phi: np.ndarray, amp: float, psi: np.ndarray) -> np.ndarray:
    """u with u + A·sin(u + ψ) = φ (the encoder's nonlinearity inverted), by Newton's method."""
    u = np.array(phi, float)
    for _ in range(50):
        u = u - (u + amp * np.sin(u + psi) - phi) / (1 + amp * np.cos(u + psi))
    return u


def at_code_centres(e: Encoder) -> tuple[np.ndarray, np.ndarray]:
    """(codes, q): for every raw code m and joint, the output angle whose electrical angle is the
    middle of code m (codes 0 … 2^bits − 1 around the whole turn)."""
    m = np.arange(2 ** e.bits, dtype=float)
    phi = ((m + 0.5) * CODE(e.bits))[:, None].repeat(len(e.zero), 1)
    return m, solve_u(phi, e.amp, e.psi) - e.zero


# -- the encoder ------------------------------------------------------------------------------

@pytest.mark.parametrize("params", [IDEAL, SensorParams()], ids=["ideal", "default"])
def test_the_middle_of_each_joints_range_sits_at_half_a_turn(params):
    e = Sensors(Q_MIN, Q_MAX, params).encoder
    assert np.allclose((Q_MIN + Q_MAX) / 2 + e.zero, np.pi, rtol=0, atol=1e-15)


def test_the_nonlinearitys_phases_are_seeded_uniform_over_the_whole_turn():
    lo, hi = np.zeros(256), np.ones(256)
    p = replace(SensorParams(), calibration=np.zeros(256))
    psi = Sensors(lo, hi, p).encoder.psi
    assert psi.min() >= -np.pi and psi.max() <= np.pi
    assert psi.min() < -0.9 * np.pi and psi.max() > 0.9 * np.pi
    assert abs(np.mean(psi < 0) - 0.5) < 0.1
    assert np.array_equal(psi, Sensors(lo, hi, p).encoder.psi)            # the seed
    assert not np.array_equal(psi, Sensors(lo, hi, replace(p, seed=1)).encoder.psi)


@pytest.mark.parametrize("entries", [64, 8])
def test_each_table_entry_is_the_joint_angle_at_its_raw_code(entries):
    """Entry k (k = 0 … L) holds the joint angle, less the calibration error, whose electrical angle
    is k·2π/L: u + A·sin(u + ψ) = 2πk/L with u = entry + z + c, on every joint."""
    cal = np.deg2rad([5.0, -3.5, 3.5, -4.5, 2.0, -2.0, 2.0])
    p = replace(SensorParams(), lut_entries=entries, calibration=cal)
    e = Sensors(Q_MIN, Q_MAX, p).encoder
    assert e.table.shape == (N, entries + 1)
    u = e.table + e.zero[:, None] + cal[:, None]
    phi = u + e.amp * np.sin(u + e.psi[:, None])
    assert np.abs(phi - np.linspace(0, 2 * np.pi, entries + 1)[None, :]).max() < 1e-13
    assert e.amp == pytest.approx(np.deg2rad(3.0)) and e.bits == 12


@pytest.mark.parametrize("amp_deg", [0.0, 3.0, 10.0])
def test_a_reading_at_a_codes_centre_is_the_tables_linear_interpolation_there(amp_deg):
    """Noise-free: the 12-bit ADC reads both channels, atan2 gives code m for an electrical angle
    in the middle of m (the ADC's rounding is a quarter of a code at most), and the reading is the
    table interpolated linearly at m + ½ (in table steps: (m + ½)·L/2^12) — numpy's np.interp here,
    for all 4096 codes around the turn and every joint."""
    p = replace(IDEAL, nonlinearity=float(np.deg2rad(amp_deg)))
    s = Sensors(Q_MIN, Q_MAX, p)
    e = s.encoder
    m, q = at_code_centres(e)
    got = e.read(q, s.rng)
    L = e.table.shape[1] - 1
    x = (m + 0.5) * L / 2 ** e.bits
    for j in range(N):
        want = np.interp(x, np.arange(L + 1), e.table[j])
        assert np.abs(got[:, j] - want).max() < 1e-12, j


def test_an_ideal_encoder_reads_the_middle_of_the_code_an_angle_falls_in():
    """No nonlinearity: the reading is the centre of the raw code the true angle lies in (less
    nothing: no calibration error), for angles anywhere in a code but near its edges."""
    s = Sensors(Q_MIN, Q_MAX, IDEAL)
    e = s.encoder
    w = CODE(e.bits)
    m = np.arange(0, 2 ** e.bits, 7, dtype=float)
    for frac in (0.3, 0.5, 0.7):
        q = ((m + frac) * w)[:, None] - e.zero[None, :]
        got = e.read(q, s.rng)
        assert np.abs(got - (((m + 0.5) * w)[:, None] - e.zero[None, :])).max() < 1e-12, frac


def test_one_code_in_joint_angle_is_the_code_at_the_steepest_point_of_the_nonlinearity():
    e = Sensors(Q_MIN, Q_MAX, replace(IDEAL, nonlinearity=float(np.deg2rad(10.0)))).encoder
    u = np.linspace(0, 2 * np.pi, 200001)
    dphi = np.diff(u + e.amp * np.sin(u)) / np.diff(u)           # dφ/du, least 1 − A
    assert e.quantum == pytest.approx(CODE(e.bits) / dphi.min(), rel=1e-8)


def test_adc_noise_is_seeded_bounded_and_varies_from_sample_to_sample():
    p = replace(IDEAL, encoder_noise=8.0)
    s = Sensors(Q_MIN, Q_MAX, p)
    q = np.full((400, N), 0.0) + (Q_MIN + Q_MAX) / 2
    a = s.encoder.read(q, np.random.default_rng(5))
    b = s.encoder.read(q, np.random.default_rng(5))
    assert np.array_equal(a, b)
    assert all(len(np.unique(a[:, j])) >= 3 for j in range(N))     # ±8 counts move the code
    quiet = Sensors(Q_MIN, Q_MAX, IDEAL).encoder.read(q, np.random.default_rng(5))
    assert len(np.unique(quiet, axis=0)) == 1
    assert np.abs(a - q).max() <= s.error_bound()
    # the noise is centred: over the samples the codes fall on both sides of the noise-free one
    for j in range(N):
        assert (a[:, j] > quiet[0, j]).any() and (a[:, j] < quiet[0, j]).any(), j


def test_a_reading_is_within_the_error_bound_everywhere_and_the_bound_is_tight():
    """error_bound() ≥ |reading − (true − calibration)| over each joint's range (the default sensor),
    and not loose: the worst error seen is more than half of it."""
    p = SensorParams()
    s = Sensors(Q_MIN, Q_MAX, p)
    q = np.linspace(Q_MIN, Q_MAX, 20001)
    err = np.abs(s.encoder.read(q, s.rng) - (q - p.calibration))
    bound = s.error_bound()
    assert err.max() <= bound
    assert err.max() > 0.5 * bound


@pytest.mark.parametrize("amp_deg", [3.0, 10.0])
def test_the_table_residual_is_the_interpolation_error_of_the_table(amp_deg):
    """lut_residual() is max |table interpolation − true angle| over the turn away from its wrap
    (electrical angle in [0.3, 2π − 0.3]), measured here on another grid by np.interp."""
    s = Sensors(Q_MIN, Q_MAX, replace(IDEAL, nonlinearity=float(np.deg2rad(amp_deg))))
    e = s.encoder
    L = e.table.shape[1] - 1
    worst = 0.0
    for j in range(N):
        phi = np.linspace(0.3, 2 * np.pi - 0.3, 200011)
        u = solve_u(phi, e.amp, e.psi[j])
        est = np.interp(phi * L / (2 * np.pi), np.arange(L + 1), e.table[j] + e.zero[j])
        worst = max(worst, float(np.abs(est - u).max()))
    assert s.lut_residual() == pytest.approx(worst, rel=2e-5, abs=0.0)     # (its grid: 20001 points of θ)
    coarse = Sensors(Q_MIN, Q_MAX, replace(IDEAL, nonlinearity=float(np.deg2rad(amp_deg)), lut_entries=16))
    assert coarse.lut_residual() > 10 * s.lut_residual()


def test_the_error_bound_adds_half_a_code_the_adcs_rounding_and_noise_and_the_table():
    for noise in (0.0, 0.5, 2.0):
        for bits in (10, 12, 14):
            p = replace(SensorParams(), encoder_noise=noise, encoder_bits=bits)
            s = Sensors(Q_MIN, Q_MAX, p)
            e = s.encoder
            half = (2 ** bits - 1) / 2                               # a channel's amplitude in counts
            adc = np.hypot(0.5 + noise, 0.5 + noise) / half          # both channels' worst, as an angle
            want = (CODE(bits) / 2 + adc) / (1 - e.amp) + s.lut_residual()
            assert s.error_bound() == pytest.approx(want, rel=1e-12), (noise, bits)


# -- Hall sensors and the fusion ------------------------------------------------------------------

def _sensors(**kw) -> Sensors:
    return Sensors(Q_MIN, Q_MAX, replace(IDEAL, **kw))


def test_one_hall_count_is_a_turn_over_counts_pole_pairs_and_gears():
    for counts, pairs, gear in ((96, 4, 160.0), (24, 2, 50.0), (96, 7, 101.0)):
        s = _sensors(hall_counts=counts, pole_pairs=pairs, gear_ratio=gear)
        assert s.hall_quantum == pytest.approx(2 * np.pi / (counts * pairs * gear), rel=1e-15)


def test_without_correction_the_percept_follows_whole_hall_counts_of_the_motor():
    """correction_rate 0: the percept is the power-up encoder reading plus the Hall counts the motor
    angle has crossed since, counted here one by one (floor), forward and back, on every joint."""
    s = _sensors(correction_rate=0.0)
    hq = s.hall_quantum
    qm0 = (Q_MIN + Q_MAX) / 2 + np.arange(N) * 0.1 * hq
    s.reset(qm0, qm0)
    p0 = s.state.fused.copy()
    steps = np.array([0.0, 0.49, 0.999, 1.0, 1.001, 2.5, 7.2, 3.0, -0.5, -1.0, -3.7, 0.2])[:, None] * hq
    qm = qm0 + steps * (1 + np.arange(N))[None, :] / N
    out = s.update(qm, qm, np.zeros_like(qm))
    crossed = np.floor(qm / hq) - np.floor(qm0 / hq)
    assert np.abs(out - (p0 + crossed * hq)).max() < 1e-12
    assert np.array_equal(s.state.fused, out[-1]) and np.array_equal(s.state.counts, np.floor(qm[-1] / hq))


def test_at_power_up_the_percept_is_the_encoders_reading():
    p = replace(SensorParams(), encoder_noise=0.0)
    s = Sensors(Q_MIN, Q_MAX, p)
    q = (Q_MIN + Q_MAX) / 2 + 0.1
    s.reset(q + 0.01, q)                                   # the motor 0.01 rad off the output (lash)
    assert np.array_equal(s.state.fused, s.encoder.read(q, s.rng))
    assert np.array_equal(s.state.counts, np.floor((q + 0.01) / s.hall_quantum))
    assert np.abs(s.state.counts * s.hall_quantum + s.state.corr - s.state.fused).max() < 1e-12
    assert not s.state.slip.any() and not s.state.direction.any() and not s.state.peak.any()


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_the_fusion_moves_toward_the_encoder_by_at_most_its_rate_per_sample(sign):
    """The motor still, the output moved by δ (the lash): the percept walks from the Hall angle to
    the encoder's by exactly correction_rate/fusion_rate per sample, then stays on it."""
    s = _sensors()
    lim = s.step_limit
    assert lim == pytest.approx(np.deg2rad(1.0) / 500.0, rel=1e-15)
    q = (Q_MIN + Q_MAX) / 2
    s.reset(q, q)
    p0 = s.state.fused.copy()
    delta = sign * (2.3 + 0.5 * np.arange(N)) * s.encoder.quantum  # 2.3 … 5.3 codes away
    K = 300
    qo = np.repeat((q + delta)[None, :], K, axis=0)
    enc = s.encoder.read(qo[:1], s.rng)[0]
    out = s.update(np.repeat(q[None, :], K, axis=0), qo, np.zeros((K, N)))
    k = np.arange(1, K + 1)[:, None]
    walked = p0 + np.sign(enc - p0) * np.minimum(k * lim, np.abs(enc - p0))
    assert np.abs(out - walked).max() < 1e-12
    assert np.abs(out[-1] - enc).max() < 1e-12                     # arrived: on the encoder's angle
    assert (np.abs(np.diff(out, axis=0)) <= lim * (1 + 1e-9)).all()


def test_the_fusion_is_the_same_whatever_the_samples_grouping():
    """One update of 2K samples or two of K: the same percepts (the state carries every memory:
    the correction, the Hall slip, each joint's direction and peak speed)."""
    p = replace(SensorParams(), encoder_noise=0.0, slip=float(np.deg2rad(0.5)), gear_ratio=1e6)
    rng = np.random.default_rng(4)
    K = 30
    v = np.repeat(rng.choice([-1.5, 1.5, 0.3, -0.3, 0.0], (2 * K // 5, N)), 5, axis=0)
    v[:K:5, 0], v[K::5, 0] = 1.5, -1.5        # (a fast reversal in each half: the slips' draws line up)
    qm = (Q_MIN + Q_MAX) / 2 + np.cumsum(v, axis=0) * 0.002
    qo = qm + rng.uniform(-0.01, 0.01, qm.shape)

    def run(groups):
        s = Sensors(Q_MIN, Q_MAX, p)
        s.reset(qm[0], qo[0])
        outs = [s.update(qm[g], qo[g], v[g]) for g in groups]
        return np.concatenate(outs), s.state

    one, st1 = run([slice(0, 2 * K)])
    two, st2 = run([slice(0, K), slice(K, 2 * K)])
    assert np.array_equal(one, two)
    for f in ("corr", "counts", "slip", "direction", "peak", "fused"):
        assert np.allclose(getattr(st1, f), getattr(st2, f), rtol=0, atol=1e-15), f   # (slip: sums regrouped)
    assert np.array_equal(st1.fused, one[-1]) and np.array_equal(st1.counts, np.floor((qm[-1] + st1.slip) / s_hq(p)))
    assert np.abs(st1.slip).max() > 0.1 * np.deg2rad(0.5)          # it did slip


def s_hq(p: SensorParams) -> float:
    return 2 * np.pi / (p.hall_counts * p.pole_pairs * p.gear_ratio)


# -- slip on fast reversals ---------------------------------------------------------------------

SLIP = float(np.deg2rad(0.5))


def _slip_sensors(**kw) -> Sensors:
    """Fine Hall counts (the slip visible to 1e-8 rad), no correction, no encoder noise."""
    return _sensors(slip=SLIP, gear_ratio=1e7, correction_rate=0.0, **kw)


def _shift(s: Sensors, v: np.ndarray) -> np.ndarray:
    """Per sample, how far the percept moved with the motor angle held still: the Hall slip alone."""
    q = (Q_MIN + Q_MAX) / 2
    s.reset(q, q)
    p0 = s.state.fused.copy()
    K = len(v)
    out = s.update(np.repeat(q[None, :], K, axis=0), np.repeat(q[None, :], K, axis=0), v)
    return out - p0


@pytest.mark.parametrize("joint", range(N))
@pytest.mark.parametrize("first", [1.0, -1.0])
def test_a_reversal_from_speed_slips_the_hall_path_in_the_old_direction(joint, first):
    s = _slip_sensors()
    v = np.zeros((12, N))
    v[:5, joint], v[5:, joint] = first * 1.5, -first * 1.5
    sh = _shift(s, v)
    hq = s.hall_quantum
    assert np.abs(sh[:5]).max() <= hq                               # before the reversal: nothing
    others = np.delete(np.arange(N), joint)
    assert np.abs(sh[:, others]).max() <= hq                        # the other joints: nothing
    jump = sh[5, joint]
    assert np.sign(jump) == first                                   # in the old direction
    assert SLIP / 2 - hq <= abs(jump) <= SLIP + hq
    assert np.abs(sh[5:, joint] - jump).max() <= hq                 # once, then it stays


def test_the_slip_is_uniform_between_half_and_the_whole_slip():
    s = _slip_sensors()
    v = np.repeat(np.array([1.5, -1.5] * 20), 3)[:, None].repeat(N, axis=1)   # 39 reversals a joint
    sh = _shift(s, v)
    jumps = np.abs(np.diff(np.vstack([np.zeros(N), sh]), axis=0))
    jumps = jumps[jumps > 10 * s.hall_quantum]
    assert len(jumps) == 39 * N
    hq = s.hall_quantum
    assert jumps.min() >= SLIP / 2 - hq and jumps.max() <= SLIP + hq
    assert jumps.min() < 0.6 * SLIP and jumps.max() > 0.9 * SLIP    # the whole range is drawn


@pytest.mark.parametrize("where", ["below", "at"])
def test_a_reversal_slips_from_exactly_the_slip_speed_and_not_below(where):
    p = _slip_sensors().p
    speed = p.slip_speed if where == "at" else float(np.nextafter(p.slip_speed, 0.0))
    for lead in (0.0, 1.5):                     # alone, and beside a faster joint that does not reverse
        s = _slip_sensors()
        v = np.zeros((6, N))
        v[:3], v[3:] = speed, -speed
        v[:, 0] = lead
        jump = _shift(s, v)[3, 1:]
        if where == "at":
            assert (np.abs(jump) >= SLIP / 2 - s.hall_quantum).all(), lead
        else:
            assert np.abs(jump).max() <= s.hall_quantum, lead


def test_a_reversal_from_below_the_slip_speed_does_not_slip_even_after_a_fast_one():
    """The peak speed is the highest since the last reversal: after a fast reversal (it slips), a
    slow one does not."""
    s = _slip_sensors()
    v = np.zeros((9, N))
    v[:3], v[3:6], v[6:] = 1.5, -0.3, 0.3
    sh = _shift(s, v)
    hq = s.hall_quantum
    assert (np.abs(sh[3]) >= SLIP / 2 - hq).all()
    assert np.abs(sh[6:] - sh[5]).max() <= hq


def test_motion_within_the_dead_band_neither_reverses_nor_sets_the_direction():
    band = Sensors.DEAD_BAND
    assert band == 1e-3
    s = _slip_sensors()
    v = np.zeros((8, N))
    v[:3] = 1.5
    v[3:5] = -band                                  # exactly on the band: not motion
    v[5:] = 1.5                                     # the same direction again: no reversal at all
    assert np.abs(_shift(s, v)).max() <= s.hall_quantum
    s = _slip_sensors()
    v[3:5] = -float(np.nextafter(band, 1.0))        # just above it: a reversal, from 1.5 rad/s
    sh = _shift(s, v)
    assert (np.abs(sh[3]) >= SLIP / 2 - s.hall_quantum).all() and (np.sign(sh[3]) == 1).all()


def test_the_direction_is_the_sign_of_the_last_motion_above_the_dead_band():
    for fast in (False, True):                      # the no-slip shortcut and the general path
        s = _slip_sensors()
        v = np.zeros((5, N))
        speed = 1.5 if fast else 0.3
        v[:, 0] = speed                             # forward throughout
        v[:2, 1], v[2:, 1] = speed, -speed          # reversed
        v[:, 2] = Sensors.DEAD_BAND                 # never above the band: no direction yet
        v[0, 3], v[1:, 3] = -speed, 0.0             # backward, then still: still backward
        v[:4, 4], v[4, 4] = speed, -2e-3            # last sample just past the band, backward
        v[:, 5], v[:, 6] = -speed, speed
        _shift(s, v)
        assert s.state.direction.tolist() == [1.0, -1.0, 0.0, -1.0, -1.0, -1.0, 1.0], fast
        assert s.state.peak[0] == pytest.approx(speed)


def test_without_slip_the_hall_path_never_slips():
    s = _sensors(correction_rate=0.0, gear_ratio=1e7)
    v = np.repeat(np.array([3.0, -3.0] * 5)[:, None], N, axis=1)
    assert np.abs(_shift(s, v)).max() <= s.hall_quantum


def test_the_peak_speed_and_the_direction_carry_over_from_one_update_to_the_next():
    """Fast forward in one update, a slow reversal at the start of the next: it slips (the peak
    since the last reversal is the earlier update's); a reversal on the last sample of an update
    slips in that update."""
    s = _slip_sensors()
    q = (Q_MIN + Q_MAX) / 2
    s.reset(q, q)
    p0 = s.state.fused.copy()
    hold = np.repeat(q[None, :], 5, axis=0)
    s.update(hold, hold, np.full((5, N), 1.5))
    out = s.update(hold, hold, np.full((5, N), -0.3))
    hq = s.hall_quantum
    assert (np.abs(out[0] - p0) >= SLIP / 2 - hq).all() and (np.sign(out[0] - p0) == 1).all()
    v = np.full((5, N), 0.3)
    v[-1] = 1.5                                                        # (the peak since: 0.3 … 1.5 at the end)
    v[-1, :3] = -1.5                                                   # joints 1-3 reverse on the last sample
    before = out[-1]
    out = s.update(hold, hold, v)
    assert (np.abs(out[:-1] - before) <= hq).all()                     # 0.3 after −0.3: a reversal from 0.3 rad/s
    assert (np.abs(out[-1, :3] - before[:3]) <= hq).all()              # −1.5 after 0.3: from 0.3 rad/s, no slip
    v = np.full((3, N), 1.5)
    v[-1] = -1.5                                                       # joints 4-7: from 1.5 rad/s, on the last sample
    out2 = s.update(hold[:3], hold[:3], v)
    assert (np.abs(out2[:-1, 3:] - out[-1, 3:]) <= hq).all()
    assert (np.abs(out2[-1, 3:] - out[-1, 3:]) >= SLIP / 2 - hq).all()


@pytest.mark.parametrize("slip_speed", [0.5, 2.0])
def test_the_peak_starts_again_from_zero_at_each_reversal(slip_speed):
    """Whatever the slip speed: after a reversal from above it (which slips), one from below it does not."""
    s = _slip_sensors(slip_speed=slip_speed)
    fast, slow = 1.5 * slip_speed, 0.6 * slip_speed
    v = np.zeros((9, N))
    v[:3], v[3:6], v[6:] = fast, -slow, slow
    sh = _shift(s, v)
    hq = s.hall_quantum
    assert (np.abs(sh[3]) >= SLIP / 2 - hq).all()
    assert np.abs(sh[6:] - sh[5]).max() <= hq


@pytest.mark.parametrize("entries", [64, 8])
@pytest.mark.parametrize("seed", range(5))
def test_the_table_residual_of_one_joint_is_its_own_interpolation_error(seed, entries):
    """The same on single joints with other phases (seeds) and tables: wherever on the turn the worst
    error falls (up to the window's edges), and of either sign."""
    p = replace(IDEAL, nonlinearity=float(np.deg2rad(10.0)), seed=seed, calibration=np.zeros(1), lut_entries=entries)
    s = Sensors(np.array([-1.0]), np.array([1.0]), p)
    e = s.encoder
    L = e.table.shape[1] - 1
    phi = np.linspace(0.3, 2 * np.pi - 0.3, 200011)
    u = solve_u(phi, e.amp, e.psi[0])
    err = np.interp(phi * L / (2 * np.pi), np.arange(L + 1), e.table[0] + e.zero[0]) - u
    assert s.lut_residual() == pytest.approx(float(np.abs(err).max()), rel=2e-5, abs=0.0)
