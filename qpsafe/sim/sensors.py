"""The MPL's joint position sensing (Wester et al., Sec. II-B), one model per joint, vectorised.

Absolute encoder at the joint output. The sine/cosine encoder's electrical angle is
φ = θ + z + A·sin(θ + z + ψ) (z places the joint's range in the middle of one turn; A the
nonlinearity, ψ its phase per joint, seeded). Both channels are digitised by a ``bits``-bit ADC
(uniform noise of ±``noise`` counts each, seeded), the angle atan2(sin, cos) becomes a raw
``bits``-bit code, and a ``lut_entries``-entry lookup table built for the true nonlinearity maps the
raw code to the joint angle with linear interpolation — offset by the joint's calibration error
c (true minus percept), which the controller does not know.

Hall sensors before the gear train: ``hall_counts`` counts per electrical revolution, ``pole_pairs``
electrical revolutions per motor turn, ``gear_ratio`` motor turns per joint turn, so one count is
2π / (hall_counts · pole_pairs · gear_ratio) of joint angle. They see the motor, not the output:
the backlash after them is invisible to them. On a reversal from a speed ≥ ``slip_speed`` the
Hall path slips by up to ``slip`` in the old direction (the paper's friction elements at the rotor).

Fusion at ``fusion_rate``: the percept follows the Hall increments and is moved toward the encoder's
angle by at most ``correction_rate``/``fusion_rate`` per sample (the paper's ≤ 1°/s).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .params import SensorParams


@dataclass(frozen=True)
class Encoder:
    """The encoder chain of every joint: phase offset, nonlinearity, ADC and the lookup table."""

    zero: np.ndarray        # (n,) rad
    psi: np.ndarray         # (n,) rad
    amp: float
    bits: int
    noise: float            # ADC counts
    table: np.ndarray       # (n, L + 1) joint angle at raw code k·2^bits/L (calibration error included)

    @classmethod
    def build(cls, q_min: np.ndarray, q_max: np.ndarray, p: SensorParams, rng: np.random.Generator) -> "Encoder":
        n = len(q_min)
        zero = np.pi - (np.asarray(q_min) + np.asarray(q_max)) / 2
        psi = rng.uniform(-np.pi, np.pi, n)
        L = p.lut_entries
        phi = np.linspace(0.0, 2 * np.pi, L + 1)[None, :].repeat(n, 0)
        theta = phi.copy()                    # invert φ = u + A sin(u + ψ), u = θ + z (a contraction, A < 1)
        for _ in range(60):
            theta = phi - p.nonlinearity * np.sin(theta + psi[:, None])
        table = theta - zero[:, None] - np.asarray(p.calibration, float)[:, None]
        return cls(zero, psi, p.nonlinearity, p.encoder_bits, p.encoder_noise, table)

    @property
    def quantum(self) -> float:
        """One raw code, in joint angle at the steepest point of the nonlinearity (rad)."""
        return 2 * np.pi / 2 ** self.bits / (1 - self.amp)

    def read(self, q_out: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Joint angles (…, n) the encoder reports for true output angles q_out (…, n)."""
        u = q_out + self.zero
        phi = u + self.amp * np.sin(u + self.psi)
        full = 2 ** self.bits - 1
        mid = full / 2
        # both channels at once: sin φ and cos φ = sin(φ + π/2), digitised with ±noise counts
        ch = np.add(phi[None], _quarter(phi.ndim))
        np.sin(ch, out=ch)
        ch *= mid
        ch += mid
        if self.noise:
            ch += rng.uniform(-self.noise, self.noise, ch.shape)
        np.rint(ch, out=ch)                                                  # np.round's values (decimals 0)
        np.minimum(np.maximum(ch, 0, out=ch), full, out=ch)                 # np.clip's values, without its wrapper
        ch -= mid
        code = np.arctan2(ch[0], ch[1])
        code *= 2 ** self.bits / (2 * np.pi)
        np.floor(code, out=code)
        np.remainder(code, 2 ** self.bits, out=code)
        n, L = self.segments.shape[:2]
        x = (code + 0.5) * (L / 2 ** self.bits)       # the middle of the code's interval, in table steps
        k = np.minimum(x.astype(np.intp), L - 1)
        seg = self.segments.reshape(n * L, 2)[k + _row_offsets(n, L)]   # (…, n, 2): table[k], table[k+1] − table[k]
        return seg[..., 0] + (x - k) * seg[..., 1]

    @functools.cached_property
    def segments(self) -> np.ndarray:
        """(n, L, 2): per joint and table interval its start value and its rise, ``table[k]`` and
        ``table[k+1] − table[k]`` (the interpolation's two operands, computed once; read-only)."""
        out = np.stack([self.table[:, :-1], self.table[:, 1:] - self.table[:, :-1]], axis=-1)
        out.setflags(write=False)
        return out


@functools.lru_cache(maxsize=8)
def _row_offsets(n: int, stride: int) -> np.ndarray:
    """Where each joint's row starts in the flattened lookup table (read-only, cached)."""
    out = np.arange(n) * stride
    out.setflags(write=False)
    return out


_QUARTER = np.array([0.0, np.pi / 2])


@functools.lru_cache(maxsize=4)
def _arange(n: int) -> np.ndarray:
    """0 … n−1 (read-only, cached)."""
    out = np.arange(n)
    out.setflags(write=False)
    return out


@functools.lru_cache(maxsize=4)
def _quarter(ndim: int) -> np.ndarray:
    """[0, π/2] shaped to broadcast over an (…) array of ``ndim`` dimensions (read-only, cached)."""
    out = _QUARTER.reshape((2,) + (1,) * ndim)
    out.setflags(write=False)
    return out


def _last_directions(rows: list[list[float]], direction: list[float], dead_band: float) -> list[float]:
    """Per joint, the sign (±1.0) of its last velocity sample whose |v| is above the dead band, else
    its old direction: np.sign's values (such a sample is nonzero, and NaN is never above the band)."""
    out = list(direction)
    for j in range(len(out)):
        for row in reversed(rows):
            x = row[j]
            if abs(x) > dead_band:
                out[j] = 1.0 if x > 0.0 else -1.0
                break
    return out


@dataclass
class FusionState:
    """The fusion's memory, per joint: percept = Hall count · quantum + correction."""

    counts: np.ndarray       # last Hall count (absolute count of the motor angle, slip included)
    corr: np.ndarray         # the correction accumulated toward the encoder, rad
    slip: np.ndarray         # accumulated Hall slip, rad
    direction: np.ndarray    # sign of the last motor velocity above the dead band (0: none yet)
    peak: np.ndarray         # highest |velocity| since the last reversal
    fused: np.ndarray        # the latest percept


class Sensors:
    """Encoder + Hall + fusion for every joint. :meth:`reset` at a true state, then :meth:`update`
    with the fusion-rate samples of the plant; :attr:`state.fused` is the percept."""

    DEAD_BAND = 1e-3         # rad/s: slower motor motion neither reverses nor sets the direction

    def __init__(self, q_min: np.ndarray, q_max: np.ndarray, p: SensorParams):
        self.p = p
        self.rng = np.random.default_rng(p.seed)
        self.encoder = Encoder.build(q_min, q_max, p, self.rng)
        self.hall_quantum = 2 * np.pi / (p.hall_counts * p.pole_pairs * p.gear_ratio)
        self.step_limit = p.correction_rate / p.fusion_rate
        self.state: FusionState | None = None

    def reset(self, q_motor: np.ndarray, q_out: np.ndarray) -> None:
        """Power-up: the fused angle starts at the encoder's absolute reading."""
        self.rng = np.random.default_rng(self.p.seed + 1)
        n = len(q_motor)
        enc = self.encoder.read(np.asarray(q_out, float), self.rng)
        counts = np.floor(np.asarray(q_motor, float) / self.hall_quantum)
        self.state = FusionState(counts, enc - counts * self.hall_quantum, np.zeros(n), np.zeros(n),
                                 np.zeros(n), enc)

    def _slips(self, v: np.ndarray) -> np.ndarray | None:
        """(K, n) slip increments: on a reversal from a peak speed ≥ slip_speed, up to ``slip`` (seeded
        uniform in [slip/2, slip]) in the old direction of motion. None: every increment is zero (no
        reversal can slip, or none happened in these samples)."""
        st, p = self.state, self.p
        K, n = v.shape
        absv = np.abs(v)
        peak = np.maximum(st.peak, np.maximum.reduce(absv, axis=0))    # (ufunc reductions: no method wrappers)
        if np.maximum.reduce(peak) < p.slip_speed:                      # max |v| and the old peaks, NaN: not
            # no reversal can slip: only the direction of the last motion above the dead band is kept
            st.direction = np.array(_last_directions(v.tolist(), st.direction.tolist(), self.DEAD_BAND))
            st.peak = peak
            return None
        moving = absv > self.DEAD_BAND
        s = np.where(moving, np.sign(v), 0.0)
        idx = np.where(moving, _arange(K)[:, None], -1)                 # (moving: s != 0)
        np.maximum.accumulate(idx, axis=0, out=idx)
        filled = np.where(idx >= 0, s[np.maximum(idx, 0), _arange(n)], st.direction)
        prev = np.empty_like(filled)
        prev[0], prev[1:] = st.direction, filled[:-1]
        rev = (filled != prev) & (prev != 0)
        st.direction = filled[-1]
        if not np.logical_or.reduce(rev, axis=None):
            st.peak = peak
            return None                              # no reversal in this step: no increment
        inc = np.zeros((K, n))
        u = self.rng.uniform(0.5, 1.0, (K, n))
        peak = st.peak
        for k in range(K):
            if np.logical_or.reduce(rev[k]):
                inc[k] = np.where(rev[k] & (peak >= p.slip_speed), p.slip * prev[k] * u[k], 0.0)
                peak = np.where(rev[k], 0.0, peak)
            peak = np.maximum(peak, absv[k])
        st.peak = peak
        return inc

    def update(self, q_motor: np.ndarray, q_out: np.ndarray, v_motor: np.ndarray) -> np.ndarray:
        """Fusion samples (K, n) of motor angle, output angle and motor velocity → percepts (K, n)."""
        st = self.state
        assert st is not None, "Sensors.reset first"
        enc = self.encoder.read(q_out, self.rng)
        hq = self.hall_quantum
        if self.p.slip:
            inc = self._slips(v_motor)
            if inc is None:        # st.slip + 0 is st.slip exactly (the accumulated slip is never −0.0)
                counts = np.floor((q_motor + st.slip) / hq)
            else:
                slip = st.slip + np.cumsum(inc, axis=0)
                st.slip = slip[-1]
                counts = np.floor((q_motor + slip) / hq)
        else:
            counts = np.floor(q_motor / hq)
        hall = counts * hq
        target = enc - hall                      # where the correction would have to be
        lim = self.step_limit
        nlim = -lim
        corr = st.corr.tolist()
        rows = []
        for row in target.tolist():              # move toward the encoder by at most lim per sample
            corr = [c + (lim if (e := t - c) > lim else nlim if e < nlim else e) for c, t in zip(corr, row)]
            rows.append(corr)
        out = np.array(rows)
        st.corr, st.counts = out[-1].copy(), counts[-1]
        out += hall
        st.fused = out[-1].copy()
        return out

    def error_bound(self) -> float:
        """A bound (rad) on |encoder angle − (true − calibration)|: half a raw code, the ADC's rounding
        and noise through atan2, and the table's interpolation error (measured on a dense grid)."""
        e = self.encoder
        adc = np.sqrt(2) * (0.5 + e.noise) / ((2 ** e.bits - 1) / 2) / (1 - e.amp)
        return float(e.quantum / 2 + adc + self.lut_residual())

    def lut_residual(self) -> float:
        e = self.encoder
        L = e.table.shape[1] - 1
        u = np.linspace(0, 2 * np.pi, 20001)[:, None]
        theta = u.repeat(len(e.zero), 1)
        phi = theta + e.amp * np.sin(theta + e.psi)
        x = np.mod(phi, 2 * np.pi) * L / (2 * np.pi)
        k = np.minimum(x.astype(int), L - 1)
        f = x - k
        rows = np.arange(len(e.zero))
        tab = e.table + np.asarray(self.p.calibration, float)[:, None] + e.zero[:, None]
        est = tab[rows, k] * (1 - f) + tab[rows, k + 1] * f
        err = est - theta
        return float(np.max(np.abs(err[(phi > 0.3) & (phi < 2 * np.pi - 0.3)])))
