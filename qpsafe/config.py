"""The clinician-editable set-up file: one TOML per patient set-up, read with tomllib.

``load_config(path)`` returns a typed, validated :class:`Config` or raises :class:`ConfigError`
whose message names the file, the key and what is wrong. See docs/config.md for every key.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import data
from .errors import ConfigError
from .sensing import SensingConfig, setup_sections   # [sim], [sensors], [sensing] (issue 11)
from .fixtures import Box
from .laws.qp import QPParams
from .barriers.setup import BodySetup, load_body   # [[capsule]] radii and [[exemption]]s (issue 10)

MODES = ("paper", "qp")
# Documented caps (docs/config.md): a set-up is a small hand-written file.
MAX_FILE_BYTES = 1 << 20          # a set-up file (or command script, qpsafe.loop) of at most 1 MiB
MAX_KEEPOUTS = 100                # [[keepout]] tables
MAX_CONTROL_POINTS = 32           # [[control_point]] tables
MAX_ITERATIONS = 10_000           # qp.max_iterations
RATE_MIN, RATE_MAX = 8.0, 4000.0  # Hz, every mode: a tick of at most the monitor's dt_max (0.125 s) and
                                  # at least 0.25 ms (inside its proven dt range, proofs/constants.toml)
DEFAULT_ARM = data.arm_file("mpl_right")  # package data (qpsafe/data/configs/arms/)


@dataclass(frozen=True)
class ControllerConfig:
    mode: str = "paper"
    damping: float = 0.005                 # λ of eq. 9, metres; 0 selects eq. 5
    max_joint_velocity: np.ndarray = field(  # rad/s, one per joint or a single value (file: deg/s)
        default_factory=lambda: np.array([np.deg2rad(120.0)])
    )
    position_gain: float = 2.0             # k_v of eq. 7, 1/s
    rate: float = 50.0                     # control loop rate, Hz
    max_input_speed: float = 5.0           # m/s; a desired speed above it is a fault (zero command)


@dataclass(frozen=True)
class FixtureConfig:
    slowdown_distance: float = 0.10   # d*, eq. 10, metres
    pushback_distance: float = 0.025  # d_c*, eq. 11, metres
    pushback_speed: float = 1.0       # m/s multiplying eq. 11


@dataclass(frozen=True)
class Config:
    path: Path
    controller: ControllerConfig
    fixtures: FixtureConfig
    workspace: Box
    keepouts: tuple[Box, ...]
    arm_file: Path
    start_q: np.ndarray | None  # radians, or None for the arm's home pose
    qp: QPParams = field(default_factory=QPParams)
    control_points: tuple["ControlPointConfig", ...] = field(
        default_factory=lambda: (ControlPointConfig("endpoint"),)
    )
    node: "NodeConfig" = field(default_factory=lambda: NodeConfig())   # [node]: qpsafe serve (docs/deploy.md)
    body: BodySetup = field(default_factory=BodySetup)   # [[capsule]] radii, [[exemption]]s (qpsafe.barriers.setup)
    sensing: "SensingConfig | None" = None   # [sensing]: the percept's error bound, growing each element QP mode guards (qpsafe.sensing)
    qp_engine: str = "auto"   # [qp] engine: "auto" | "python" | "native", the QP tick's implementation (docs/native.md)


@dataclass(frozen=True)
class ControlPointConfig:
    """A [[control_point]] table: a frame the QP keeps clear of the fixtures (docs/config.md)."""

    frame: str                # "endpoint", "wrist", "elbow" or any frame of the arm model
    radius: float = 0.0       # metres, folded into the QP margin for this point
    workspace: bool = True    # also kept inside the workspace box


class _Reader:
    """Typed access to one TOML table that remembers where it is, for error messages."""

    def __init__(self, path: Path, where: str, table: Any):
        self.path, self.where = path, where
        if not isinstance(table, dict):
            self.fail("", f"must be a table, got {type(table).__name__}")
        self.table = table

    def fail(self, key: str, what: str) -> None:
        name = f"{self.where}.{key}" if key and self.where else (key or self.where or "(top level)")
        raise ConfigError(f"{self.path}: {name}: {what}")

    def only(self, allowed: set[str]) -> None:
        extra = sorted(set(self.table) - allowed)
        if extra:
            self.fail(extra[0], f"unknown key; allowed here: {', '.join(sorted(allowed))}")

    def has(self, key: str) -> bool:
        return key in self.table

    def number(self, key: str, default: float | None = None) -> float:
        if key not in self.table:
            if default is None:
                self.fail(key, "missing")
            return float(default)  # type: ignore[arg-type]
        v = self.table[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(key, f"must be a number, got {v!r}")
        if not _finite(v):
            self.fail(key, f"must be finite, got {_short(v)}")
        return float(v)

    def positive(self, key: str, default: float | None = None, allow_zero: bool = False) -> float:
        v = self.number(key, default)
        if v < 0 or (v == 0 and not allow_zero):
            self.fail(key, f"must be {'≥ 0' if allow_zero else '> 0'}, got {v!r}")
        return v

    def boolean(self, key: str, default: bool) -> bool:
        v = self.table.get(key, default)
        if not isinstance(v, bool):
            self.fail(key, f"must be true or false, got {v!r}")
        return v

    def integer(self, key: str, default: int, most: int) -> int:
        v = self.table.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= most:
            self.fail(key, f"must be a whole number from 1 to {most}, got {_short(v)}")
        return v

    def string(self, key: str, default: str | None = None) -> str:
        if key not in self.table:
            if default is None:
                self.fail(key, "missing")
            return default  # type: ignore[return-value]
        v = self.table[key]
        if not isinstance(v, str) or not v:
            self.fail(key, f"must be a non-empty string, got {v!r}")
        return v

    def vector(self, key: str, n: int | None, default: Any = None) -> np.ndarray:
        """A list of finite numbers; of length n, or of any non-zero length when n is None."""
        if key not in self.table:
            if default is None:
                self.fail(key, "missing")
            return np.asarray(default, dtype=float)
        v = self.table[key]
        if not isinstance(v, list) or not v or (n is not None and len(v) != n):
            self.fail(key, f"must be a list of {n or 'one or more'} numbers, got {_short(v)}")
        for x in v:
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                self.fail(key, f"must hold numbers only, got {_short(x)}")
            if not _finite(x):
                self.fail(key, f"must hold finite numbers, got {_short(x)}")
        return np.asarray(v, dtype=float)

    def sub(self, key: str, required: bool = True) -> "_Reader":
        if key not in self.table:
            if required:
                self.fail(key, "missing table")
            return _Reader(self.path, key, {})
        return _Reader(self.path, key if not self.where else f"{self.where}.{key}", self.table[key])


def _finite(x: int | float) -> bool:
    """Whether a TOML number is finite as a float (a 400-digit integer is not: no OverflowError)."""
    try:
        return math.isfinite(x)
    except OverflowError:
        return False


def _short(v: Any) -> str:
    """repr(v) cut to 60 characters, for one-line error messages."""
    text = repr(v)
    return text if len(text) <= 60 else f"{text[:40]}… ({len(text)} characters)"


def _box(r: _Reader, name: str) -> Box:
    lo, hi = r.vector("min", 3), r.vector("max", 3)
    bad = [i for i in range(3) if not lo[i] < hi[i]]
    if bad:
        i = bad[0]
        r.fail("min", f"min must be < max on every axis; on {'xyz'[i]}: {lo[i]} ≥ {hi[i]}")
    return Box(name, lo, hi)


def load_config(path: str | Path) -> Config:
    """Read and validate a set-up file; raise ConfigError naming file, key and problem."""
    path = data.resolve_setup(path)   # a file, else a shipped set-up by name (docs/config.md)
    return parse_config(read_capped(path, MAX_FILE_BYTES), path)


def read_capped(path: Path, cap: int) -> str:
    """The UTF-8 text of a file of at most ``cap`` bytes (``/dev/zero`` is refused, not read forever)."""
    try:
        with open(path, "rb") as fh:
            blob = fh.read(cap + 1)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    if len(blob) > cap:
        raise ConfigError(f"{path}: larger than {cap} bytes (the documented cap on this kind of file)")
    try:
        return blob.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text: {exc}") from exc


def parse_config(text: str, path: Path) -> Config:
    """Validate a set-up file's text as if it lay at ``path`` (an ``[arm] file`` is relative to it)."""
    path = Path(path)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
    except RecursionError:
        raise ConfigError(f"{path}: not valid TOML: nested too deeply") from None
    except ValueError as exc:         # e.g. an integer beyond Python's digit limit
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    top = _Reader(path, "", raw)
    top.only({"controller", "fixtures", "workspace", "keepout", "arm", "start", "qp", "control_point", "capsule", "exemption", "node",
              "sim", "sensors", "sensing"})   # the last three: qpsafe.sensing.setup_sections (issue 11)

    c = top.sub("controller")
    c.only({"mode", "damping", "max_joint_velocity", "position_gain", "rate", "max_input_speed"})
    mode = c.string("mode", "paper")
    if mode not in MODES:
        c.fail("mode", f"must be one of {', '.join(MODES)}, got {mode!r}")
    if c.has("max_joint_velocity") and isinstance(c.table["max_joint_velocity"], list):
        vmax_deg = c.vector("max_joint_velocity", None)
    else:
        vmax_deg = np.array([c.positive("max_joint_velocity", 120.0)])
    if np.any(vmax_deg <= 0):
        c.fail("max_joint_velocity", f"must be > 0 deg/s, got {vmax_deg.tolist()}")
    from .monitor import CONSTANTS      # the monitor's proven ranges (proofs/constants.toml)

    if np.any(np.deg2rad(vmax_deg) > CONSTANTS.qdot_abs_max):
        c.fail("max_joint_velocity", f"must be ≤ {np.rad2deg(CONSTANTS.qdot_abs_max):.2f} deg/s (the monitor's "
               f"proven |q̇_i| ≤ {CONSTANTS.qdot_abs_max:g} rad/s), got {vmax_deg.max():g} deg/s")
    if c.has("max_input_speed") and not c.positive("max_input_speed") <= 100.0:
        c.fail("max_input_speed", f"must be ≤ 100 m/s, got {c.table['max_input_speed']!r}")
    if c.has("damping") and not c.positive("damping", allow_zero=True) <= 1.0:
        c.fail("damping", f"must be ≤ 1 m (λ of eq. 9), got {c.table['damping']!r}")
    controller = ControllerConfig(
        mode=mode,
        damping=c.positive("damping", allow_zero=True),
        max_joint_velocity=np.deg2rad(vmax_deg),
        position_gain=c.positive("position_gain", 2.0),
        rate=c.positive("rate", 50.0),
        max_input_speed=c.positive("max_input_speed", 5.0),
    )

    f = top.sub("fixtures")
    f.only({"slowdown_distance", "pushback_distance", "pushback_speed"})
    fixtures = FixtureConfig(
        slowdown_distance=f.positive("slowdown_distance"),
        pushback_distance=f.positive("pushback_distance"),
        pushback_speed=f.positive("pushback_speed", allow_zero=True),
    )
    rate = controller.rate
    if not RATE_MIN <= rate <= RATE_MAX:
        c.fail("rate", f"must be from {RATE_MIN:g} Hz to {RATE_MAX:g} Hz in every mode (a tick within the "
               f"monitor's proven dt range; the paper law breaches at low rates), got {rate:g} Hz")
    if fixtures.pushback_distance >= fixtures.slowdown_distance:
        f.fail("pushback_distance", f"d_c* = {fixtures.pushback_distance} must be < d* = "
               f"{fixtures.slowdown_distance} (slowdown_distance)")

    w = top.sub("workspace")
    w.only({"name", "min", "max"})
    workspace = _box(w, w.string("name", "workspace"))

    keepouts: list[Box] = []
    raw_k = raw.get("keepout", [])
    if not isinstance(raw_k, list):
        top.fail("keepout", "must be an array of tables ([[keepout]])")
    if len(raw_k) > MAX_KEEPOUTS:
        top.fail("keepout", f"at most {MAX_KEEPOUTS} [[keepout]] tables, got {len(raw_k)}")
    names = {workspace.name}
    for i, t in enumerate(raw_k):
        k = _Reader(path, f"keepout[{i}]", t)
        k.only({"name", "min", "max"})
        name = k.string("name")
        if name in names:
            k.fail("name", f"{name!r} is used twice")
        names.add(name)
        box = _box(k, name)
        if np.all(box.lo <= workspace.lo) and np.all(box.hi >= workspace.hi):
            k.fail("min", f"keep-out {name!r} swallows the whole workspace")
        keepouts.append(box)

    a = top.sub("arm", required=False)
    a.only({"file"})
    arm_file = (path.parent / a.string("file")).resolve() if a.has("file") else DEFAULT_ARM

    s = top.sub("start", required=False)
    s.only({"q_deg"})
    start_q = np.deg2rad(s.vector("q_deg", None)) if s.has("q_deg") else None

    qp = _qp_section(top.sub("qp", required=False))
    points = _control_points(top, path, raw.get("control_point"), qp)
    _check_room(top, workspace, keepouts, qp, points)
    _check_arm(path, arm_file, start_q, controller.max_joint_velocity)
    return Config(path, controller, fixtures, workspace, tuple(keepouts), arm_file, start_q, qp, points,
                  node=_node_section(top.sub("node", required=False)),
                  body=load_body(path, raw, workspace.name, [b.name for b in keepouts], qp.margin, arm_file),
                  sensing=setup_sections(path, raw), qp_engine=_qp_engine(top.sub("qp", required=False)))


def _check_arm(path: Path, arm_file: Path, start_q: np.ndarray | None, vmax: np.ndarray) -> None:
    """The checks that need the arm file: start.q_deg's length and joint limits, and the number of
    max_joint_velocity values (one, or one per joint)."""
    from .arm import load_arm

    arm = load_arm(arm_file)
    if vmax.size not in (1, arm.nq):
        raise ConfigError(f"{path}: controller.max_joint_velocity has {vmax.size} values, the arm {arm.nq} joints")
    if start_q is None:
        return
    if start_q.shape != (arm.nq,):
        raise ConfigError(f"{path}: start.q_deg has {start_q.size} values, the arm {arm.nq} joints")
    if not arm.within_limits(start_q):
        bad = [i + 1 for i in range(arm.nq) if not arm.q_min[i] - 1e-9 <= start_q[i] <= arm.q_max[i] + 1e-9]
        raise ConfigError(f"{path}: start.q_deg is outside the arm's joint limits (joint {bad[0]}: "
                          f"{np.rad2deg(start_q[bad[0] - 1]):g} deg, range {np.rad2deg(arm.q_min[bad[0] - 1]):g} "
                          f"to {np.rad2deg(arm.q_max[bad[0] - 1]):g})")


def _check_room(top: _Reader, workspace: Box, keepouts: list[Box], qp: QPParams,
                points: tuple["ControlPointConfig", ...]) -> None:
    """Refuse a set-up that leaves QP mode nowhere to be (docs/config.md, "Room to move").

    * Per control point kept in the workspace: 2·(qp.margin + radius) < the workspace's extent on every
      axis, or the point can never be inside by its margin.
    * The free workspace of the endpoint taken as a point: the workspace shrunk by qp.margin, less
      every keep-out grown by qp.margin (the QP's face rows keep each face distance ≥ m) must hold a
      set of positive volume. Exact for the boxes (a sweep over their faces); conservative as a whole:
      the other control points and their radii are not counted, so a set-up it passes may still leave
      QP mode less room than it seems.
    """
    extent = workspace.hi - workspace.lo
    for i, cp in enumerate(points):
        need = 2.0 * (qp.margin + cp.radius)
        if cp.workspace and np.any(need >= extent):
            a = int(np.argmax(need - extent))
            key = "qp.margin" if cp.radius == 0 else f"control_point[{i}].radius"
            top.fail(key, f"2·(margin + radius) = {need:g} m for {cp.frame!r} is not less than the workspace's "
                     f"extent on {'xyz'[a]} ({extent[a]:g} m): the point can never be inside by its margin")
    m = qp.margin
    lo, hi = workspace.lo + m, workspace.hi - m
    boxes = np.array([(k.lo - m, k.hi + m) for k in keepouts]).reshape(-1, 2, 3)
    if _covered(lo, hi, boxes):
        top.fail("keepout", f"the keep-outs (grown by qp.margin = {m:g} m) cover the whole workspace "
                 f"(shrunk by it): no free room for the endpoint")


def _covered(lo: np.ndarray, hi: np.ndarray, boxes: np.ndarray, axis: int = 0) -> bool:
    """Whether closed boxes (K, 2, 3) cover the box [lo, hi] up to a set of zero volume.

    Sweep: along ``axis``, cut [lo, hi] at every box face; a slab is covered when the boxes spanning
    all of it cover its cross-section on the remaining axes (recursively; on the last axis a union
    of intervals)."""
    if len(boxes) == 0:
        return False
    bl, bh = boxes[:, 0, axis], boxes[:, 1, axis]
    if axis == 2:                                   # 1-D: do the intervals cover [lo, hi]?
        order = np.argsort(bl, kind="stable")
        reach = lo[2]
        for a, b in zip(bl[order], bh[order]):
            if a > reach:
                return False
            reach = max(reach, b)
            if reach >= hi[2]:
                return True
        return False
    cuts = np.unique(np.concatenate(([lo[axis], hi[axis]], bl, bh)))
    cuts = cuts[(cuts >= lo[axis]) & (cuts <= hi[axis])]
    for a, b in zip(cuts[:-1], cuts[1:]):
        span = boxes[(bl <= a) & (bh >= b)]
        if not _covered(lo, hi, span, axis + 1):
            return False
    return True


def _qp_section(r: _Reader) -> QPParams:
    """[qp]: every key optional, defaults in QPParams (docs/config.md, docs/qp.md)."""
    r.only({"gamma", "margin", "joint_margin", "solver", "max_iterations", "time_budget_ms", "tolerance", "polish",
            "orientation_weight", "engine"})
    d = QPParams()
    gamma = r.positive("gamma", d.gamma)
    if gamma > 1.0:
        r.fail("gamma", f"must be in (0, 1], got {gamma!r}")
    margin = r.positive("margin", d.margin)   # > 0: it also bounds the path between two ticks
    if margin > 1.0:
        r.fail("margin", f"must be ≤ 1 m (the monitor's proven range), got {margin!r}")
    joint_margin = r.positive("joint_margin", np.rad2deg(d.joint_margin), allow_zero=True)
    if joint_margin > 10.0:
        r.fail("joint_margin", f"must be ≤ 10 deg, got {joint_margin!r}")
    solver = r.string("solver", d.solver)
    if solver != "proxsuite":
        import qpsolvers

        if solver not in qpsolvers.available_solvers:
            r.fail("solver", f"must be 'proxsuite' or an installed qpsolvers backend "
                   f"({', '.join(qpsolvers.available_solvers)}), got {solver!r}")
    budget = r.positive("time_budget_ms", d.time_budget * 1e3)
    tol = r.positive("tolerance", d.eps_abs)
    if tol > 1e-6:
        r.fail("tolerance", f"must be ≤ 1e-6, got {tol!r}")
    ow = r.positive("orientation_weight", d.orientation_weight, allow_zero=True)   # issue 13, 6-DoF intents
    if ow > 10.0:
        r.fail("orientation_weight", f"must be ≤ 10 m/rad, got {ow!r}")
    return QPParams(gamma=gamma, margin=margin, joint_margin=float(np.deg2rad(joint_margin)), solver=solver,
                    max_iterations=r.integer("max_iterations", d.max_iterations, MAX_ITERATIONS),
                    time_budget=budget * 1e-3, eps_abs=tol, polish=r.boolean("polish", d.polish),
                    orientation_weight=ow)


def _qp_engine(r: _Reader) -> str:
    """[qp] engine: which implementation runs QP mode's tick (docs/native.md); the same answers."""
    engine = r.string("engine", "auto")
    if engine not in ("auto", "python", "native"):
        r.fail("engine", f"must be 'auto', 'python' or 'native', got {engine!r}")
    return engine


def _control_points(top: _Reader, path: Path, raw: Any, qp: QPParams) -> tuple[ControlPointConfig, ...]:
    """[[control_point]] tables; none given: the endpoint alone, radius 0, kept in the workspace."""
    if raw is None:
        return (ControlPointConfig("endpoint"),)
    if not isinstance(raw, list) or not raw:
        top.fail("control_point", "must be a non-empty array of tables ([[control_point]])")
    if len(raw) > MAX_CONTROL_POINTS:
        top.fail("control_point", f"at most {MAX_CONTROL_POINTS} [[control_point]] tables, got {len(raw)}")
    out: list[ControlPointConfig] = []
    seen: set[str] = set()
    for i, t in enumerate(raw):
        r = _Reader(path, f"control_point[{i}]", t)
        r.only({"frame", "radius", "workspace"})
        frame = r.string("frame")
        if frame in seen:
            r.fail("frame", f"{frame!r} is listed twice")
        seen.add(frame)
        radius = r.positive("radius", 0.0, allow_zero=True)
        if qp.margin + radius > 1.0:
            r.fail("radius", f"margin + radius = {qp.margin + radius} m must be ≤ 1 m (the monitor's proven range)")
        out.append(ControlPointConfig(frame, radius, r.boolean("workspace", True)))
    return tuple(out)


@dataclass(frozen=True)
class NodeConfig:
    """[node]: the CAN node's watchdogs and E2E check (qpsafe serve, docs/deploy.md)."""

    percept_timeout: int = 2        # ticks without valid ArmPercepts → zero command and a fault
    intent_timeout: float = 0.1     # seconds without a valid Intent → zero intent (counted in ticks)
    max_counter_jump: int = 3       # largest accepted Counter step (E2E profile 1's MaxDeltaCounter)


def _node_section(r: _Reader) -> NodeConfig:
    """[node]: every key optional, defaults in NodeConfig."""
    r.only({"percept_timeout", "intent_timeout", "max_counter_jump"})
    d = NodeConfig()
    percept = r.integer("percept_timeout", d.percept_timeout, 1000)
    intent = r.positive("intent_timeout", d.intent_timeout)
    if intent > 10.0:
        r.fail("intent_timeout", f"must be ≤ 10 s, got {intent!r}")
    jump = r.integer("max_counter_jump", d.max_counter_jump, 127)   # at most half the 8-bit counter
    return NodeConfig(percept_timeout=percept, intent_timeout=intent, max_counter_jump=jump)
