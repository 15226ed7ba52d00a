"""A replayable fuzz case: everything one closed-loop run needs, as plain data and JSON.

A case holds the set-up file's text (so a corpus case keeps its meaning when a shipped config
changes), the configuration variation added to it (extra keep-out boxes), the start pose, the
disturbance bounds it was drawn under, and a list of command segments. A segment is a run of
ticks with one command law, one mode, one tick rate and one disturbance level:

    v_des = v + gain · (target − p̂)      (eq. 7 toward ``target`` when given, p̂ = measured endpoint)
    then |v_des| is capped at ``cap`` when cap > 0.

The per-tick random draws (jitter, tracking error, percept noise) come from
``numpy.random.default_rng(seed)`` in a fixed order (see :mod:`.plant`), so a case is
deterministic.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..config import Config, parse_config
from ..errors import ConfigError
from ..fixtures import Box

FORMAT = "qpsafe-fuzz-case/1"
ROOT = Path(__file__).resolve().parent.parent.parent


@dataclass(frozen=True)
class Bounds:
    """The disturbances a campaign draws within — the stated bounds of the closed loop.

    * ``rate_min``/``rate_max``: tick rate, Hz (10–500, issue 4).
    * ``jitter``: relative tick-to-tick variation of dt, |dt_k − 1/rate| ≤ jitter/rate; the
      controller is told dt_k (a scheduler that knows its next deadline).
    * ``hold_error``: relative error of the true hold time against the dt the controller was
      told, |dt_true − dt_k| ≤ hold_error·dt_k (0 by default: the filters assume dt is known).
    * ``tracking``: per joint, the arm realises s_i·q̇_i with s_i ∈ [1 − tracking, 1] (a servo that
      lags, never overshoots the command).
    * ``noise``: percept noise, |q̂_i − q_i| ≤ noise rad on what the controller is given.

    The defaults fit QP mode's per-tick error budget E ≤ γ·m (docs/safety-case.md; γ·m = 2 mm on
    the shipped set-ups): 1 % tracking lag is ≤ 1.3 mm of a 10 Hz tick at the MPL's ~1.3 m/s;
    2e-4 rad is about one count of a 15-bit joint encoder (2π/2¹⁵ = 1.9e-4), ≤ 0.3 mm at the hand;
    a known dt (jitter) costs nothing; an unknown hold-time error would be tracking error and is 0.
    Campaigns beyond them (``qpsafe fuzz --tracking 0.1`` ...) test robustness, not the claim.
    """

    rate_min: float = 10.0
    rate_max: float = 500.0
    jitter: float = 0.2
    hold_error: float = 0.0
    tracking: float = 0.01
    noise: float = 2e-4

    def check(self, seg: "Segment") -> None:
        bad = []
        if not self.rate_min <= seg.rate <= self.rate_max:
            bad.append(f"rate {seg.rate} outside [{self.rate_min}, {self.rate_max}]")
        for name in ("jitter", "hold_error", "tracking", "noise"):
            if getattr(seg, name) > getattr(self, name) + 1e-15 or getattr(seg, name) < 0:
                bad.append(f"{name} {getattr(seg, name)} outside [0, {getattr(self, name)}]")
        if bad:
            raise ConfigError(f"segment outside the case's bounds: {'; '.join(bad)}")


@dataclass(frozen=True)
class Segment:
    """``ticks`` ticks of one command (see the module docstring)."""

    ticks: int
    mode: str
    rate: float
    v: tuple[float, float, float] = (0.0, 0.0, 0.0)
    target: tuple[float, float, float] | None = None
    gain: float = 0.0
    cap: float = 0.0
    jitter: float = 0.0
    hold_error: float = 0.0
    tracking: float = 0.0
    noise: float = 0.0
    seed: int = 0
    note: str = ""

    def command(self, p_measured: np.ndarray) -> np.ndarray:
        v = np.array(self.v, dtype=float)
        if self.target is not None:
            v = v + self.gain * (np.array(self.target, dtype=float) - p_measured)
        if self.cap > 0.0:
            n = float(np.linalg.norm(v))
            if n > self.cap:
                v = v * (self.cap / n)
        return v


@dataclass(frozen=True)
class Case:
    config_path: str                       # as given, relative to the repository when possible
    config_toml: str                       # the set-up file's text
    mode: str                              # the mode under test (breaches in other modes' ticks don't count)
    q0: tuple[float, ...]                  # true start pose, rad
    segments: tuple[Segment, ...]
    bounds: Bounds = field(default_factory=Bounds)
    extra_keepouts: tuple[tuple[str, tuple[float, ...], tuple[float, ...]], ...] = ()
    variation: str = "none"               # a word on the extra boxes (thin, gap, touching, edge)
    start: str = "config"                 # how q0 was chosen
    breach: dict[str, Any] | None = None   # what it breached, when it is a counterexample

    # -- config ----------------------------------------------------------------------------------
    def build_config(self) -> Config:
        return config_with(base_config(self.config_path, self.config_toml), self.extra_keepouts)

    def with_current_config(self) -> "Case":
        """The same case on today's text of its set-up file (when the file is still there).

        A case keeps the set-up text it was found with (a documented paper-mode breach keeps its
        meaning); a regression test of a fix asks about today's set-up, shipped fix included.
        """
        path = Path(self.config_path) if Path(self.config_path).is_absolute() else ROOT / self.config_path
        if not path.is_file():
            return self
        return dataclasses.replace(self, config_toml=path.read_text())

    def digest(self) -> str:
        return hashlib.sha256(json.dumps(self.to_json(with_breach=False), sort_keys=True).encode()).hexdigest()[:12]

    # -- JSON ------------------------------------------------------------------------------------
    def to_json(self, with_breach: bool = True) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["format"] = FORMAT
        d["segments"] = [{k: v for k, v in s.items() if v != _SEG_DEFAULTS.get(k, object())}
                         for s in d["segments"]]
        if not with_breach:
            d.pop("breach")
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "Case":
        if d.get("format") != FORMAT:
            raise ConfigError(f"not a fuzz case (format {d.get('format')!r}, expected {FORMAT!r})")
        bounds = Bounds(**d.get("bounds", {}))
        segs = []
        for i, s in enumerate(d["segments"]):
            s = dict(s)
            for k in ("v", "target"):
                if s.get(k) is not None:
                    s[k] = tuple(float(x) for x in s[k])
            seg = Segment(**s)
            bounds.check(seg)
            if seg.ticks < 1:
                raise ConfigError(f"segment {i}: ticks must be ≥ 1")
            segs.append(seg)
        return cls(
            config_path=d["config_path"], config_toml=d["config_toml"], mode=d["mode"],
            q0=tuple(float(x) for x in d["q0"]), segments=tuple(segs), bounds=bounds,
            extra_keepouts=tuple((n, tuple(lo), tuple(hi)) for n, lo, hi in d.get("extra_keepouts", [])),
            variation=d.get("variation", "none"), start=d.get("start", "config"), breach=d.get("breach"),
        )

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json(), indent=1) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> "Case":
        try:
            return cls.from_json(json.loads(Path(path).read_text()))
        except (OSError, json.JSONDecodeError, KeyError, TypeError) as exc:
            raise ConfigError(f"{path}: not a readable fuzz case: {exc}") from exc

    @property
    def ticks(self) -> int:
        return sum(s.ticks for s in self.segments)


_SEG_DEFAULTS = {f.name: f.default for f in dataclasses.fields(Segment)
                 if f.default is not dataclasses.MISSING and f.name not in ("ticks", "mode", "rate")}


_BASE_CACHE: dict[str, Config] = {}


def relative_config_path(path: str | Path) -> str:
    p = Path(path).resolve()
    try:
        return str(p.relative_to(ROOT))
    except ValueError:
        return str(path)


def base_config(config_path: str, text: str) -> Config:
    """The Config a set-up file's text gives, read as if it lay at ``config_path`` (cached)."""
    key = hashlib.sha256((config_path + "\0" + text).encode()).hexdigest()
    if key in _BASE_CACHE:
        return _BASE_CACHE[key]
    where = Path(config_path) if Path(config_path).is_absolute() else ROOT / config_path
    cfg = parse_config(text, where)            # an [arm] file is relative to where the set-up lay
    cfg = dataclasses.replace(cfg, path=Path(config_path))
    _BASE_CACHE[key] = cfg
    return cfg


def config_with(cfg: Config, extra: tuple[tuple[str, tuple[float, ...], tuple[float, ...]], ...]) -> Config:
    """``cfg`` with extra keep-out boxes appended (the configuration variation of a case)."""
    if not extra:
        return cfg
    boxes = tuple(Box(n, np.array(lo, float), np.array(hi, float)) for n, lo, hi in extra)
    return dataclasses.replace(cfg, keepouts=tuple(cfg.keepouts) + boxes)
