"""The ``[sim]`` and ``[sensors]`` sections of a set-up file: the simulated MPL and its sensors.

Every key is optional; the defaults (docs/sim.md says which come from the paper and which are
estimates) are chosen so that the uncalibrated endpoint error has the paper's magnitude
(Fig. 9: 3.3 ± 1.0 cm, one-sample maximum 6.3 cm). Angles are degrees in the file, radians here.
A per-joint key takes one number (every joint) or a list with one number per joint.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ConfigError

N_JOINTS = 7


class Section:
    """Typed access to one optional TOML table of a set-up file, with errors naming file and key."""

    def __init__(self, path: Path, where: str, table: object):
        self.path, self.where = path, where
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: {where}: must be a table")
        self.table: dict = table

    def fail(self, key: str, what: str) -> None:
        raise ConfigError(f"{self.path}: {self.where}.{key}: {what}")

    def only(self, allowed: set[str]) -> None:
        extra = sorted(set(self.table) - allowed)
        if extra:
            self.fail(extra[0], f"unknown key; allowed here: {', '.join(sorted(allowed))}")

    def has(self, key: str) -> bool:
        return key in self.table

    def number(self, key: str, default: float | None = None) -> float:
        v = self.table.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            self.fail(key, f"must be a finite number, got {v!r}")
        return float(v)

    def positive(self, key: str, default: float, allow_zero: bool = False) -> float:
        v = self.number(key, default)
        if v < 0 or (v == 0 and not allow_zero):
            self.fail(key, f"must be {'≥ 0' if allow_zero else '> 0'}, got {v!r}")
        return v

    def boolean(self, key: str, default: bool) -> bool:
        v = self.table.get(key, default)
        if not isinstance(v, bool):
            self.fail(key, f"must be true or false, got {v!r}")
        return v

    def integer(self, key: str, default: int, lo: int = 1, hi: int = 10**9) -> int:
        v = self.table.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            self.fail(key, f"must be a whole number from {lo} to {hi}, got {v!r}")
        return v

    def vector(self, key: str) -> np.ndarray:
        v = self.table[key]
        if (not isinstance(v, list) or not v
                or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not np.isfinite(x) for x in v)):
            self.fail(key, f"must be a list of finite numbers, got {v!r}")
        return np.asarray(v, float)

    def sub(self, key: str) -> "Section":
        return Section(self.path, key, self.table.get(key, {}))


def _deg(*xs: float) -> np.ndarray:
    return np.deg2rad(np.array(xs, float))


@dataclass(frozen=True)
class SimParams:
    """``[sim]``: the plant."""

    timestep: float = 0.001                 # s, MuJoCo step (1 kHz; the fusion samples every 2nd step)
    #: per-joint gear-train backlash b (rad): the output may sit anywhere in ±b/2 about the motor
    #: (an estimate: the paper gives no figure; docs/sim.md)
    backlash: np.ndarray = field(default_factory=lambda: _deg(0.25, 0.25, 0.25, 0.25, 0.25, 0.25, 0.25))
    torque_limit: np.ndarray = field(default_factory=lambda: np.array([60.0, 60, 60, 60, 4, 8, 8]))  # N·m
    max_velocity: float = float(np.deg2rad(120.0))   # rad/s, the motor controllers' command limit
    gravity: bool = True
    settle: float = 0.3                    # s the plant rests after reset before the sensors start
    lash_friction: float = 0.01            # N·m, Coulomb friction of the output in its lash gap
    lash_damping: float = 0.02             # N·m·s/rad, viscous drag of the output in its gap


@dataclass(frozen=True)
class SensorParams:
    """``[sensors]``: Sec. II-B of the paper."""

    encoder_bits: int = 12                  # the ADC digitising the sine/cosine encoder (paper)
    lut_entries: int = 64                   # lookup table raw → angle, linear interpolation (paper)
    #: the encoder's nonlinearity: electrical angle φ = θ + A·sin(θ + ψ_i), A (rad), the reason for the LUT
    nonlinearity: float = float(np.deg2rad(3.0))
    encoder_noise: float = 0.5              # ADC counts, uniform in ±noise on each channel (seeded)
    hall_counts: int = 96                   # counts per electrical revolution (paper)
    pole_pairs: int = 4                     # estimate
    gear_ratio: float = 160.0               # motor turns per joint turn, estimate
    fusion_rate: float = 500.0              # Hz, the motor angle compared with the encoder (paper)
    correction_rate: float = float(np.deg2rad(1.0))   # rad/s, the most the fusion moves toward the encoder (paper)
    slip: float = float(np.deg2rad(0.02))   # rad lost by the Hall path on a fast reversal (the paper's "very slight")
    slip_speed: float = float(np.deg2rad(60.0))   # rad/s: a reversal from at least this speed slips
    #: joint calibration offsets, true minus percept (rad), unknown to the controller: the
    #: uncalibrated MPL (chosen for the paper's 3.3 ± 1.0 cm; the backlash adds little)
    calibration: np.ndarray = field(default_factory=lambda: _deg(5.0, -3.5, 3.5, -4.5, 2.0, -2.0, 2.0))
    seed: int = 0

    def ideal(self) -> "SensorParams":
        """The same sensors without nonlinearity, noise, slip or calibration error (tests, baselines)."""
        from dataclasses import replace

        return replace(self, nonlinearity=0.0, encoder_noise=0.0, slip=0.0, calibration=np.zeros(N_JOINTS))


def _per_joint(r: Section, key: str, default: np.ndarray, n: int, scale: float, nonneg: bool = True) -> np.ndarray:
    if not r.has(key):
        return default
    v = r.table[key]
    arr = r.vector(key) if isinstance(v, list) else np.array([r.number(key)])
    if arr.size not in (1, n):
        r.fail(key, f"must be one number or {n} numbers (one per joint), got {arr.size}")
    if nonneg and np.any(arr < 0):
        r.fail(key, f"must be ≥ 0, got {arr.tolist()}")
    return np.broadcast_to(arr * scale, (n,)).copy()


def parse_sim(r: Section, n: int = N_JOINTS) -> SimParams:
    r.only({"timestep", "backlash_deg", "torque_limit", "max_velocity_deg", "gravity", "settle",
            "lash_friction", "lash_damping"})
    d = SimParams()
    ts = r.positive("timestep", d.timestep)
    if not 1e-5 <= ts <= 0.002:
        r.fail("timestep", f"must be in [1e-5, 0.002] s (the fusion runs at 500 Hz), got {ts!r}")
    backlash = _per_joint(r, "backlash_deg", d.backlash, n, np.pi / 180)
    if np.any(backlash > np.deg2rad(10)):
        r.fail("backlash_deg", "must be ≤ 10° per joint")
    tl = _per_joint(r, "torque_limit", d.torque_limit, n, 1.0)
    if np.any(tl <= 0):
        r.fail("torque_limit", "must be > 0 N·m")
    return SimParams(timestep=ts, backlash=backlash, torque_limit=tl,
                     max_velocity=np.deg2rad(r.positive("max_velocity_deg", np.rad2deg(d.max_velocity))),
                     gravity=r.boolean("gravity", d.gravity), settle=r.positive("settle", d.settle, allow_zero=True),
                     lash_friction=r.positive("lash_friction", d.lash_friction, allow_zero=True),
                     lash_damping=r.positive("lash_damping", d.lash_damping, allow_zero=True))


def parse_sensors(r: Section, n: int = N_JOINTS) -> SensorParams:
    r.only({"encoder_bits", "lut_entries", "nonlinearity_deg", "encoder_noise_counts", "hall_counts",
            "pole_pairs", "gear_ratio", "fusion_rate", "correction_rate_deg_s", "slip_deg", "slip_speed_deg_s",
            "calibration_offsets_deg", "seed"})
    d = SensorParams()
    bits = r.integer("encoder_bits", d.encoder_bits, 4, 24)
    lut = r.integer("lut_entries", d.lut_entries, 4, 4096)
    nl = np.deg2rad(r.positive("nonlinearity_deg", np.rad2deg(d.nonlinearity), allow_zero=True))
    if nl >= np.deg2rad(20):
        r.fail("nonlinearity_deg", "must be < 20° (the encoder must stay monotone)")
    seed = r.integer("seed", d.seed, 0)
    cal = _per_joint(r, "calibration_offsets_deg", d.calibration, n, np.pi / 180, nonneg=False)
    if np.any(np.abs(cal) > np.deg2rad(30)):
        r.fail("calibration_offsets_deg", "must be within ±30°")
    return SensorParams(
        encoder_bits=bits, lut_entries=lut, nonlinearity=float(nl),
        encoder_noise=r.positive("encoder_noise_counts", d.encoder_noise, allow_zero=True),
        hall_counts=r.integer("hall_counts", d.hall_counts), pole_pairs=r.integer("pole_pairs", d.pole_pairs, 1, 64),
        gear_ratio=r.positive("gear_ratio", d.gear_ratio), fusion_rate=r.positive("fusion_rate", d.fusion_rate),
        correction_rate=np.deg2rad(r.positive("correction_rate_deg_s", np.rad2deg(d.correction_rate), allow_zero=True)),
        slip=np.deg2rad(r.positive("slip_deg", np.rad2deg(d.slip), allow_zero=True)),
        slip_speed=np.deg2rad(r.positive("slip_speed_deg_s", np.rad2deg(d.slip_speed))),
        calibration=cal, seed=seed)


def load_sim_sections(path: str | Path, n: int = N_JOINTS) -> tuple[SimParams, SensorParams]:
    """``[sim]`` and ``[sensors]`` of a set-up file (both optional: the defaults)."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from exc
    top = Section(path, "", raw)
    return parse_sim(top.sub("sim"), n), parse_sensors(top.sub("sensors"), n)
