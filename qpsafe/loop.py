"""The kinematic closed loop of the run command: ideal tracking, q ← q + q̇·dt.

A command script is a CSV file with a header and one row per change of command, held until the
next row (zero-order hold). Columns ``t,vx,vy,vz`` give the desired endpoint velocity (m/s,
frame 0); columns ``t,x,y,z`` give a position target turned into a velocity by eq. 7 with the
config's ``position_gain``. Lines starting with ``#`` are comments.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from .config import read_capped
from .controller import SafetyController, TickRecord
from .data import resolve_commands
from .errors import ConfigError
from .laws.resolved_rate import velocity_toward


MAX_SCRIPT_BYTES = 16 << 20      # a command script of at most 16 MiB
JOINT_HEADER = ("t",) + tuple(f"q{i + 1}" for i in range(7))   # a joint-angle script (degrees; issue 13 §3)
MAX_TICKS = 1_000_000             # ticks of one run: 250 s at 4 kHz, 5.5 h at 50 Hz (the trace is kept for the plot)


def tick_count(duration: float, dt: float) -> int:
    """Ticks of a run of ``duration`` seconds at ``dt`` (the last at t = duration); ConfigError above
    MAX_TICKS, before any work."""
    ticks = duration / dt
    if not ticks <= MAX_TICKS - 1:                      # (also NaN and inf)
        raise ConfigError(f"a run of {duration:g} s at {1 / dt:g} Hz is {ticks:.3g} ticks; at most "
                          f"{MAX_TICKS} ticks per run (shorten --duration or the script, or lower --rate)")
    return int(round(ticks)) + 1


@dataclass(frozen=True)
class Commands:
    t: np.ndarray       # (K,) start time of each row, s, increasing
    value: np.ndarray   # (K, 3) velocity (m/s) or target (m)
    kind: str           # "velocity" | "target"
    source: str

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def at(self, t: float) -> np.ndarray:
        """The row in force at time t (zero-order hold)."""
        i = int(np.searchsorted(self.t, t, side="right")) - 1
        return self.value[max(i, 0)]


def load_commands(path: str | Path) -> Commands:
    """Read a command script; raise ConfigError naming the file, line and problem."""
    path = resolve_commands(path)   # a file, else a shipped script by name (docs/config.md)
    text = read_capped(path, MAX_SCRIPT_BYTES)
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    rows = list(csv.reader(lines))
    if not rows:
        raise ConfigError(f"{path}: empty command script")
    header = [h.strip() for h in rows[0]]
    kinds = {("t", "vx", "vy", "vz"): "velocity", ("t", "x", "y", "z"): "target", JOINT_HEADER: "joint"}
    if tuple(header) not in kinds:
        raise ConfigError(f"{path}: header must be 't,vx,vy,vz', 't,x,y,z' or 't,q1..q7' (degrees), "
                          f"got {','.join(header)!r}")
    data = []
    for n, r in enumerate(rows[1:], start=2):
        try:
            vals = [float(x) for x in r]
        except ValueError:
            raise ConfigError(f"{path}: data row {n - 1}: not numbers: {r}") from None
        if len(vals) != len(header) or not all(np.isfinite(vals)):
            raise ConfigError(f"{path}: data row {n - 1}: need {len(header)} finite numbers, got {r}")
        data.append(vals)
    if not data:
        raise ConfigError(f"{path}: no command rows")
    arr = np.array(data)
    if arr[0, 0] != 0.0 or np.any(np.diff(arr[:, 0]) <= 0):
        raise ConfigError(f"{path}: times must start at 0 and increase")
    kind = kinds[tuple(header)]
    value = np.deg2rad(arr[:, 1:]) if kind == "joint" else arr[:, 1:]   # joint scripts: degrees → rad
    return Commands(arr[:, 0], value, kind, str(path))


@dataclass(frozen=True)
class Trace:
    """The closed loop, tick by tick; row k is the state at t[k] and the command applied then."""

    t: np.ndarray          # (T,)
    q: np.ndarray          # (T, n)
    p: np.ndarray          # (T, 3) endpoint
    v_des: np.ndarray      # (T, 3)
    v_cmd: np.ndarray      # (T, 3) J·q̇ of the command returned (TickRecord.v_cmd)
    v_law: np.ndarray      # (T, 3) eq. 12's V_cmd in paper mode, NaN in QP mode (TickRecord.v_law)
    qdot: np.ndarray       # (T, n)
    slowing: np.ndarray    # (T,) number of elements slowing
    pushing: np.ndarray    # (T,) number of elements pushing back
    scale: np.ndarray      # (T,) joint-velocity scale
    stopped: np.ndarray    # (T,) bool: the tick answered the zero command (record path "stop")
    held: np.ndarray       # (T,) bool: asked to move (``moving``) and answered q̇ = 0 on every joint, by
                           # whatever path (qpsafe.report.liveness)
    moving: np.ndarray     # (T,) bool: |v_des| > 0 and the input was not bad (record bad_input false)
    bad_input: np.ndarray  # (T,) bool: the zero command answered bad input (record bad_input)
    faults: list[str]
    dt: float
    causes: dict[str, int]  # the stopped or held ticks by cause_key
    solve_seconds: np.ndarray | None = None   # (T,) QP mode: TickRecord.solve_seconds, a measurement
                                              # (qp.time_budget_ms counts the late ones); None from a log

    @property
    def speed(self) -> np.ndarray:
        """Endpoint speed over each tick, |p[k+1] − p[k]| / dt (the last repeats)."""
        v = np.linalg.norm(np.diff(self.p, axis=0), axis=1) / self.dt
        return np.append(v, v[-1] if len(v) else 0.0)


TickSink = Callable[[int, float, np.ndarray, np.ndarray, np.ndarray, TickRecord], None]


def run_closed_loop(ctl: SafetyController, q0: np.ndarray, commands: Commands, dt: float,
                    duration: float | None = None, on_tick: TickSink | None = None,
                    stop: Callable[[], bool] | None = None) -> Trace:
    """Drive ``ctl`` from q0 through the script with ideal tracking, q ← q + q̇·dt.

    ``on_tick(k, t, q, v_des, qdot, record)`` sees every tick as it ends (the streamed log);
    ``stop()``, asked after each tick, ends the run early (a signal): the trace then holds the
    ticks run so far.
    """
    steps = tick_count(commands.duration if duration is None else duration, dt)
    n = ctl.arm.nq
    if commands.kind == "joint" and commands.value.shape[1] != n:
        raise ConfigError(f"{commands.source}: a joint script of {commands.value.shape[1]} joints, the arm has {n}")
    q = np.array(q0, dtype=float)
    T = dict(q=np.empty((steps, n)), p=np.empty((steps, 3)), v_des=np.empty((steps, 3)),
             v_cmd=np.empty((steps, 3)), v_law=np.empty((steps, 3)), qdot=np.empty((steps, n)),
             slowing=np.empty(steps, int), pushing=np.empty(steps, int), scale=np.empty(steps),
             stopped=np.zeros(steps, bool), held=np.zeros(steps, bool), moving=np.zeros(steps, bool),
             bad_input=np.zeros(steps, bool), solve_seconds=np.zeros(steps))
    faults: list[str] = []
    causes: dict[str, int] = {}
    endpoint = ctl.arm.named["endpoint"]
    ran = steps
    for k in range(steps):
        t = k * dt
        cmd = commands.at(t)
        if commands.kind == "joint":             # eq. 7 in joint space toward the row's q* (issue 13 §3)
            qdot = ctl.step_joint(q, velocity_toward(cmd, q, ctl.cfg.controller.position_gain), dt)
        else:
            if commands.kind == "target":
                p = ctl.arm.kinematics(q, [endpoint])[0][0]
                v_des = velocity_toward(cmd, p, ctl.cfg.controller.position_gain)
            else:
                v_des = cmd
            qdot = ctl.step(q, v_des, dt)
        rec = ctl.last
        assert rec is not None
        if commands.kind == "joint":
            v_des = rec.v_des                    # J(q) q̇*: the hand velocity the joint intent asks for
        # a stop's record has no p (the controller may not trust q); the loop's own q is the truth
        p = rec.p if np.isfinite(rec.p).all() else ctl.arm.kinematics(q, [endpoint])[0][0]
        T["q"][k], T["p"][k], T["v_des"][k], T["v_cmd"][k], T["qdot"][k] = q, p, v_des, rec.v_cmd, qdot
        T["v_law"][k] = rec.v_law
        T["slowing"][k], T["pushing"][k], T["scale"][k] = rec.slowing.sum(), rec.pushing.sum(), rec.velocity_scale
        T["stopped"][k] = rec.path == "stop"
        T["bad_input"][k] = rec.bad_input
        T["solve_seconds"][k] = rec.solve_seconds
        T["moving"][k] = bool(np.abs(v_des).max() > 0) and not rec.bad_input
        T["held"][k] = T["moving"][k] and not qdot.any()
        if T["stopped"][k] or T["held"][k]:
            key = cause_key(rec)
            causes[key] = causes.get(key, 0) + 1
        if rec.fault:
            faults.append(f"t={t:.3f}: {rec.fault}")
        if on_tick is not None:
            on_tick(k, t, q, v_des, qdot, rec)
        q = q + qdot * dt
        if stop is not None and stop():
            ran = k + 1
            break
    T = {key: v[:ran] for key, v in T.items()}
    return Trace(np.arange(ran) * dt, faults=faults, dt=dt, causes=causes, **T)


def cause_key(rec: TickRecord) -> str:
    """A short key for why a tick answered the zero command, to count stops by cause: the path, and
    the record's why (or fault) with its numbers replaced by '#', cut to 70 characters."""
    return cause_text(rec.path, rec.why or rec.fault or "")


def cause_text(path: str, why: str) -> str:
    """:func:`cause_key` from a path and a why (also as a run log holds them: commas as ';')."""
    import re

    why = re.sub(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?", "#", why.replace(",", ";") or "zero answer")
    why = why if len(why) <= 70 else why[:69] + "…"
    return f"{path}: {why}"


@dataclass(frozen=True)
class LogReplay:
    ticks: int                       # ticks replayed
    first_difference: int | None     # the first tick whose command (or next pose) differs; None: identical
    detail: str


def _joint_script(header, path) -> Commands | None:
    """The joint-angle script a run log's header names (unchanged since the run), or None for other scripts."""
    from .report import sha256_of

    src = header.get("commands")
    if not src or not Path(src).is_file():
        return None
    text = read_capped(Path(src), MAX_SCRIPT_BYTES)
    first = next((ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")), "")
    if tuple(h.strip() for h in first.split(",")) != JOINT_HEADER:
        return None
    if sha256_of(Path(src)) != header.get("commands_sha256"):
        raise ConfigError(f"{path}: the joint script {src} changed since the run (sha256 differs)")
    return load_commands(src)


def use_engine(ctl: SafetyController, engine: str | None, where: object, paper_engine: str | None = None,
               mode: str = "qp") -> None:
    """Put ``ctl`` on the tick a logged run of ``mode`` used, so that a replay compares the same
    tick's bits: ``engine`` the QP tick (``"native"`` | ``"python"``; None: as configured),
    ``paper_engine`` the paper tick (None: a log from before paper mode was compiled, i.e. the Python
    one); only the log's own mode's is held to. ConfigError when the run's native tick cannot run
    here (the Python tick's commands differ from it in the last bits)."""
    want, law = (engine, "QP") if mode == "qp" else (paper_engine or "python", "paper")
    if want not in (None, "native", "python"):
        key = "qp_engine" if mode == "qp" else "paper_engine"
        raise ConfigError(f"{where}: {key} {want!r}: expected native or python")
    if want == "python":
        ctl.attach_engine(None if mode == "qp" else ctl.native, paper=False)
    elif want == "native":
        nat, why = ctl.native, ""
        if nat is None:
            from .native import engine_for
            try:
                nat, why = engine_for("native", ctl.qp, ctl.planes), "QPSAFE_NATIVE=0 is set"
            except RuntimeError as exc:
                nat, why = None, str(exc)
        if nat is not None:
            ctl.attach_engine(nat)
        if nat is None or (mode != "qp" and ctl.paper_engine != "native"):
            why = why or "the set-up's paper mode is not compiled (λ = 0)"
            raise ConfigError(f"{where}: the run used the native {law} tick, which cannot run here ({why}); "
                              "the Python tick's commands differ from it in the last bits")


def replay_log(log, path: str | Path) -> LogReplay:
    """Re-run a run log (qpsafe.report.read_log) tick by tick: the set-up its header names (refused
    when its sha256 changed), its mode and dt, each row's q and v_des; the joint command must equal
    the logged q̇ bit for bit, and each row's q the previous row's q + q̇·dt (the loop's own step)."""
    from .config import load_config
    from .report import sha256_of

    h = log.header
    for key in ("setup", "setup_sha256", "mode", "dt"):
        if key not in h:
            raise ConfigError(f"{path}: the run log's header has no {key!r} line")
    setup = Path(h["setup"])
    if not setup.is_file() or sha256_of(setup) != h["setup_sha256"]:
        raise ConfigError(f"{path}: the set-up {setup} is missing or changed since the run (sha256 differs)")
    try:
        dt = float(h["dt"])
    except ValueError:
        raise ConfigError(f"{path}: dt: not a number: {h['dt']!r}") from None
    ctl = SafetyController(load_config(setup), mode=h["mode"])
    use_engine(ctl, h.get("qp_engine"), path, h.get("paper_engine"), ctl.mode)   # the tick the run used (docs/native.md)
    n = ctl.arm.nq
    try:
        Q, QD = log.matrix("q", n), log.matrix("qdot", n)
        V = np.stack([log.column(f"vdes_{a}") for a in "xyz"], axis=1) if log.rows else np.empty((0, 3))
    except ValueError as exc:
        raise ConfigError(f"{path}: a row that is not numbers: {exc}") from None
    joint = _joint_script(h, path)           # a joint-script run: each tick's q̇* again from its q (issue 13 §3)
    for k in range(len(Q)):
        if k and not np.array_equal(Q[k], Q[k - 1] + QD[k - 1] * dt):
            return LogReplay(k + 1, k, "its q is not the previous row's q + q̇·dt")
        if joint is not None:
            qd = ctl.step_joint(Q[k], velocity_toward(joint.at(k * dt), Q[k], ctl.cfg.controller.position_gain), dt)
        else:
            qd = ctl.step(Q[k], V[k], dt)
        if not np.array_equal(qd, QD[k]):
            return LogReplay(k + 1, k, f"largest |Δq̇| = {np.abs(qd - QD[k]).max():.3g} rad/s "
                             f"(path now {ctl.last.path if ctl.last else '-'})")
    return LogReplay(len(Q), None, "")
