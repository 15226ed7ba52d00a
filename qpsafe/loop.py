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

import numpy as np

from .controller import SafetyController
from .data import resolve_commands
from .errors import ConfigError
from .laws.resolved_rate import velocity_toward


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
    try:
        lines = [ln for ln in path.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text: {exc}") from exc
    rows = list(csv.reader(lines))
    if not rows:
        raise ConfigError(f"{path}: empty command script")
    header = [h.strip() for h in rows[0]]
    kinds = {("t", "vx", "vy", "vz"): "velocity", ("t", "x", "y", "z"): "target"}
    if tuple(header) not in kinds:
        raise ConfigError(f"{path}: header must be 't,vx,vy,vz' or 't,x,y,z', got {','.join(header)!r}")
    data = []
    for n, r in enumerate(rows[1:], start=2):
        try:
            vals = [float(x) for x in r]
        except ValueError:
            raise ConfigError(f"{path}: data row {n - 1}: not numbers: {r}") from None
        if len(vals) != 4 or not all(np.isfinite(vals)):
            raise ConfigError(f"{path}: data row {n - 1}: need 4 finite numbers, got {r}")
        data.append(vals)
    if not data:
        raise ConfigError(f"{path}: no command rows")
    arr = np.array(data)
    if arr[0, 0] != 0.0 or np.any(np.diff(arr[:, 0]) <= 0):
        raise ConfigError(f"{path}: times must start at 0 and increase")
    return Commands(arr[:, 0], arr[:, 1:], kinds[tuple(header)], str(path))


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
    faults: list[str]
    dt: float

    @property
    def speed(self) -> np.ndarray:
        """Endpoint speed over each tick, |p[k+1] − p[k]| / dt (the last repeats)."""
        v = np.linalg.norm(np.diff(self.p, axis=0), axis=1) / self.dt
        return np.append(v, v[-1] if len(v) else 0.0)


def run_closed_loop(ctl: SafetyController, q0: np.ndarray, commands: Commands, dt: float,
                    duration: float | None = None) -> Trace:
    """Drive ``ctl`` from q0 through the script with ideal tracking, q ← q + q̇·dt."""
    steps = int(round((commands.duration if duration is None else duration) / dt)) + 1
    n = ctl.arm.nq
    q = np.array(q0, dtype=float)
    T = dict(q=np.empty((steps, n)), p=np.empty((steps, 3)), v_des=np.empty((steps, 3)),
             v_cmd=np.empty((steps, 3)), v_law=np.empty((steps, 3)), qdot=np.empty((steps, n)), slowing=np.empty(steps, int),
             pushing=np.empty(steps, int), scale=np.empty(steps), stopped=np.zeros(steps, bool))
    faults: list[str] = []
    endpoint = ctl.arm.named["endpoint"]
    for k in range(steps):
        t = k * dt
        cmd = commands.at(t)
        if commands.kind == "target":
            p = ctl.arm.kinematics(q, [endpoint])[0][0]
            v_des = velocity_toward(cmd, p, ctl.cfg.controller.position_gain)
        else:
            v_des = cmd
        qdot = ctl.step(q, v_des, dt)
        rec = ctl.last
        assert rec is not None
        # a stop's record has no p (the controller may not trust q); the loop's own q is the truth
        p = rec.p if np.isfinite(rec.p).all() else ctl.arm.kinematics(q, [endpoint])[0][0]
        T["q"][k], T["p"][k], T["v_des"][k], T["v_cmd"][k], T["qdot"][k] = q, p, v_des, rec.v_cmd, qdot
        T["v_law"][k] = rec.v_law
        T["slowing"][k], T["pushing"][k], T["scale"][k] = rec.slowing.sum(), rec.pushing.sum(), rec.velocity_scale
        T["stopped"][k] = rec.path == "stop"
        if rec.fault:
            faults.append(f"t={t:.3f}: {rec.fault}")
        q = q + qdot * dt
    return Trace(np.arange(steps) * dt, faults=faults, dt=dt, **T)
