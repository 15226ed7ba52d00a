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
import math
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..config import Config, parse_config
from ..errors import ConfigError
from ..fixtures import Box

FORMAT = "qpsafe-fuzz-case/1"
ANNOTATIONS = frozenset({"note", "fixed_by", "expect_stop", "expect_stop_in_qp", "body_at_start"})   # a corpus file's notes, read by its tests only
MAX_SEGMENTS = 10_000     # segments of one case
MAX_TICKS = 1_000_000     # ticks of one case, all segments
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
            n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])   # (in this order: the compiled loop's too)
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
        path = located(self.config_path)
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
    def from_json(cls, d: Any) -> "Case":
        """A case from its JSON; every key, type and range checked (ConfigError naming the key)."""
        from ..config import MODES

        if not isinstance(d, dict):
            raise ConfigError(f"not a fuzz case: a JSON object was expected, got {type(d).__name__}")
        if d.get("format") != FORMAT:
            raise ConfigError(f"not a fuzz case (format {_short(d.get('format'))}, expected {FORMAT!r})")
        _only(d, {f.name for f in dataclasses.fields(cls)} | {"format"} | ANNOTATIONS, "case")
        for key in ("config_path", "config_toml", "mode", "q0", "segments"):
            if key not in d:
                raise ConfigError(f"case: {key}: missing")
        for key in ("config_path", "config_toml"):
            if not isinstance(d[key], str):
                raise ConfigError(f"case: {key}: must be a string, got {_short(d[key])}")
        if d["mode"] not in MODES:
            raise ConfigError(f"case: mode: must be one of {', '.join(MODES)}, got {_short(d['mode'])}")
        raw_b = d.get("bounds", {})
        if not isinstance(raw_b, dict):
            raise ConfigError(f"case: bounds: must be an object, got {_short(raw_b)}")
        _only(raw_b, {f.name for f in dataclasses.fields(Bounds)}, "case.bounds")
        bounds = Bounds(**{k: _number(v, f"case.bounds.{k}") for k, v in raw_b.items()})
        raw_s = d["segments"]
        if not isinstance(raw_s, (list, tuple)) or not raw_s:
            raise ConfigError(f"case: segments: must be a non-empty list, got {_short(raw_s)}")
        if len(raw_s) > MAX_SEGMENTS:
            raise ConfigError(f"case: segments: at most {MAX_SEGMENTS}, got {len(raw_s)}")
        segs, total = [], 0
        names = {f.name: f for f in dataclasses.fields(Segment)}
        for i, s in enumerate(raw_s):
            where = f"case.segments[{i}]"
            if not isinstance(s, dict):
                raise ConfigError(f"{where}: must be an object, got {_short(s)}")
            _only(s, set(names), where)
            for key in ("ticks", "mode", "rate"):
                if key not in s:
                    raise ConfigError(f"{where}.{key}: missing")
            s = dict(s)
            if isinstance(s["ticks"], bool) or not isinstance(s["ticks"], int) or not 1 <= s["ticks"] <= MAX_TICKS:
                raise ConfigError(f"{where}.ticks: must be a whole number from 1 to {MAX_TICKS}, got {_short(s['ticks'])}")
            if s["mode"] not in MODES:
                raise ConfigError(f"{where}.mode: must be one of {', '.join(MODES)}, got {_short(s['mode'])}")
            for k in ("v", "target"):
                if s.get(k) is not None:
                    s[k] = _triple(s[k], f"{where}.{k}")
            for k in ("rate", "gain", "cap", "jitter", "hold_error", "tracking", "noise"):
                if k in s:
                    s[k] = _number(s[k], f"{where}.{k}")
            if "seed" in s and (isinstance(s["seed"], bool) or not isinstance(s["seed"], int) or not 0 <= s["seed"] < 2**63):
                raise ConfigError(f"{where}.seed: must be a whole number ≥ 0, got {_short(s['seed'])}")
            if "note" in s and not isinstance(s["note"], str):
                raise ConfigError(f"{where}.note: must be a string")
            seg = Segment(**s)
            bounds.check(seg)
            total += seg.ticks
            segs.append(seg)
        if total > MAX_TICKS:
            raise ConfigError(f"case: segments: {total} ticks in all, at most {MAX_TICKS}")
        q0 = d["q0"]
        if not isinstance(q0, (list, tuple)) or not q0:
            raise ConfigError(f"case: q0: must be a list of joint angles (rad), got {_short(q0)}")
        q0 = tuple(_number(x, "case.q0") for x in q0)
        extra = d.get("extra_keepouts", [])
        if not isinstance(extra, (list, tuple)):
            raise ConfigError(f"case: extra_keepouts: must be a list, got {_short(extra)}")
        boxes = []
        for i, e in enumerate(extra):
            if not (isinstance(e, (list, tuple)) and len(e) == 3 and isinstance(e[0], str)):
                raise ConfigError(f"case.extra_keepouts[{i}]: must be [name, min, max], got {_short(e)}")
            boxes.append((e[0], _triple(e[1], f"case.extra_keepouts[{i}]"), _triple(e[2], f"case.extra_keepouts[{i}]")))
        for key in ("variation", "start"):
            if key in d and not isinstance(d[key], str):
                raise ConfigError(f"case: {key}: must be a string, got {_short(d[key])}")
        if d.get("breach") is not None and not isinstance(d["breach"], dict):
            raise ConfigError(f"case: breach: must be an object or null, got {_short(d['breach'])}")
        return cls(
            config_path=d["config_path"], config_toml=d["config_toml"], mode=d["mode"],
            q0=q0, segments=tuple(segs), bounds=bounds, extra_keepouts=tuple(boxes),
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


def _short(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 60 else f"{text[:40]}… ({len(text)} characters)"


def _only(d: dict, allowed: set[str], where: str) -> None:
    extra = sorted(str(k) for k in set(d) - allowed)
    if extra:
        raise ConfigError(f"{where}: {extra[0]}: unknown key; allowed: {', '.join(sorted(allowed))}")


def _number(v: Any, where: str) -> float:
    """A finite JSON number (not a bool) as a float; ConfigError otherwise (no OverflowError)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"{where}: must be a number, got {_short(v)}")
    try:
        f = float(v)
    except OverflowError:
        f = float("inf")
    if not np.isfinite(f):
        raise ConfigError(f"{where}: must be a finite number, got {_short(v)}")
    return f


def _triple(v: Any, where: str) -> tuple[float, float, float]:
    if not isinstance(v, (list, tuple)) or len(v) != 3:     # JSON gives lists, a campaign tuples
        raise ConfigError(f"{where}: must be a list of 3 numbers, got {_short(v)}")
    return tuple(_number(x, where) for x in v)  # type: ignore[return-value]


_SEG_DEFAULTS = {f.name: f.default for f in dataclasses.fields(Segment)
                 if f.default is not dataclasses.MISSING and f.name not in ("ticks", "mode", "rate")}


_BASE_CACHE: dict[str, Config] = {}


def located(config_path: str) -> Path:
    """Where a case's set-up lies: an absolute path as is; a relative one under the checkout (ROOT)
    when it is there, else the shipped set-up it names (package data: an installed wheel has no
    checkout, ``configs/seated.toml`` is then the wheel's copy)."""
    p = Path(config_path)
    if p.is_absolute():
        return p
    if (ROOT / p).is_file():
        return ROOT / p
    from ..data import resolve_setup

    shipped = resolve_setup(p)
    return shipped if shipped.is_file() else ROOT / p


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
    where = located(config_path)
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
