"""Evidence from a closed-loop run: per-fixture summary, per-tick log, and the Fig. 8 style plot.

Distances here are geometric truth, independent of any law: for a keep-out box the Euclidean
distance from the endpoint to the box (negative inside, the depth), for the workspace the distance
to its nearest face (negative outside). Zones use the config's d* and d_c*:
slow-down d_c* ≤ c < d*, push-back 0 ≤ c < d_c*, breach c < 0; open space is c ≥ d* for all.
"""

from __future__ import annotations

import hashlib
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import Config
from .fixtures import box_signed_distance
from .loop import Trace


@dataclass(frozen=True)
class FixtureSummary:
    name: str
    closest: float          # min clearance, m (negative: breach depth)
    t_slowdown: float       # s in the slow-down zone
    t_pushback: float       # s in the push-back zone
    speed_slowdown: float   # mean endpoint speed there, m/s (nan if never)
    speed_pushback: float
    speed_open: float       # mean speed in open space (all fixtures ≥ d*)
    breach_ticks: int


def clearances(cfg: Config, p: np.ndarray) -> dict[str, np.ndarray]:
    """Per fixture, the signed clearance of each point in p (T, 3)."""
    out = {cfg.workspace.name: -box_signed_distance(p, cfg.workspace.lo, cfg.workspace.hi)}
    for box in cfg.keepouts:
        out[box.name] = box_signed_distance(p, box.lo, box.hi)
    return out


def _mean(x: np.ndarray, m: np.ndarray) -> float:
    return float(np.mean(x[m])) if np.any(m) else float("nan")


def summarize(cfg: Config, trace: Trace) -> list[FixtureSummary]:
    ds, dc = cfg.fixtures.slowdown_distance, cfg.fixtures.pushback_distance
    c = clearances(cfg, trace.p)
    speed = trace.speed
    open_space = np.all(np.stack([v >= ds for v in c.values()]), axis=0)
    rows = []
    for name, cl in c.items():
        slow = (cl >= dc) & (cl < ds)
        push = (cl >= 0) & (cl < dc)
        rows.append(FixtureSummary(
            name, float(cl.min()), float(slow.sum() * trace.dt), float(push.sum() * trace.dt),
            _mean(speed, slow), _mean(speed, push), _mean(speed, open_space), int((cl < 0).sum()),
        ))
    return rows


def print_summary(rows: list[FixtureSummary], title: str) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    for col in ("fixture", "closest (cm)", "slow-down (s)", "push-back (s)", "speed slow (cm/s)",
                "speed push (cm/s)", "speed open (cm/s)", "breach"):
        table.add_column(col, justify="right")
    for r in rows:
        f = lambda v: "—" if np.isnan(v) else f"{100 * v:.1f}"  # noqa: E731
        table.add_row(r.name, f"{100 * r.closest:.2f}", f"{r.t_slowdown:.2f}", f"{r.t_pushback:.2f}",
                      f(r.speed_slowdown), f(r.speed_pushback), f(r.speed_open),
                      "[red]YES[/red] ({} ticks)".format(r.breach_ticks) if r.breach_ticks else "no")
    Console(width=140).print(table)


# -- the body: every capsule's closest approach (issue 10) ------------------------------------------
class BodyClearances:
    """The true clearance of every capsule of the arm to every fixture at a pose, per capsule and
    fixture: each capsule against each keep-out (the exact segment-to-box distance less its radius,
    ``qpsafe.barriers.CapsuleKeepOut``), the ``workspace = true`` capsule (the hand) against the
    workspace (the lesser of its two end balls', ``WorkspaceBox``), with the set-up's radii, less
    its exempted pairs. The same in both modes: paper mode's law guards the hand point only, and
    this shows what it leaves unguarded. Its own Pinocchio data (the controller's is untouched)."""

    def __init__(self, cfg: Config, arm):
        import pinocchio as pin

        from .barriers import WorkspaceBox, body_barriers

        ws = cfg.workspace
        self.barriers = body_barriers(arm, cfg.body, (ws.name, ws.lo, ws.hi),
                                      [(b.name, b.lo, b.hi) for b in cfg.keepouts], cfg.qp.margin)
        names: list[tuple[str, str]] = []
        group = []
        for b in self.barriers:
            for pair in b.pairs:
                who, fixture = pair.split("@", 1)
                key = (who.split(".")[0], ws.name if isinstance(b, WorkspaceBox) else fixture)
                if key not in names:
                    names.append(key)
                group.append(names.index(key))
        self.names = names                      # (capsule, fixture), in barrier order
        self._group = np.array(group, dtype=np.intp)
        self._frames = sorted({f for b in self.barriers for f in b.frame_ids})
        self._pin, self._model, self._data = pin, arm.model, pin.Data(arm.model)

    def at(self, q: np.ndarray) -> np.ndarray:
        """(len(names),) clearances at q, metres (negative: the depth of the deepest point)."""
        from .barriers import Kinematics

        pin, m, d = self._pin, self._model, self._data
        q = np.asarray(q, float)
        pin.forwardKinematics(m, d, q)
        P = np.array([pin.updateFramePlacement(m, d, f).translation for f in self._frames]).reshape(-1, 3)
        kin = Kinematics(q=q, P=P, J=np.empty((0, 3, m.nv)), index={f: i for i, f in enumerate(self._frames)})
        c = np.concatenate([b.clearance(kin) for b in self.barriers]) if self.barriers else np.zeros(0)
        out = np.full(len(self.names), np.inf)
        np.minimum.at(out, self._group, c)
        return out

    def along(self, Q: np.ndarray) -> np.ndarray:
        """(T, len(names)) clearances along a run's poses Q (T, n)."""
        return np.array([self.at(q) for q in Q]).reshape(len(Q), len(self.names))


@dataclass(frozen=True)
class BodyApproach:
    capsule: str
    fixture: str
    closest: float          # least clearance over the run, m (negative: depth of the capsule's deepest point)
    t: float                # when, s
    tick: int
    breach_ticks: int       # ticks with the capsule inside the keep-out (or out of the workspace)


@dataclass(frozen=True)
class BodyPose:
    """The arm's capsules at one tick (the plot's closest moment): (name, a, b, radius) each."""

    t: float
    label: str
    capsules: tuple[tuple[str, np.ndarray, np.ndarray, float], ...]


def summarize_body(cfg: Config, arm, trace: Trace) -> tuple[list[BodyApproach], BodyPose | None]:
    """Per capsule and fixture, the closest approach over the run (:class:`BodyClearances` at each
    tick's q); and the arm's capsules at the run's closest moment overall, for the plot."""
    bc = BodyClearances(cfg, arm)
    if not len(trace.q) or not bc.names:
        return [], None
    C = bc.along(trace.q)
    rows = []
    for j, (cap, fx) in enumerate(bc.names):
        k = int(np.argmin(C[:, j]))
        rows.append(BodyApproach(cap, fx, float(C[k, j]), float(trace.t[k]), k, int((C[:, j] < 0).sum())))
    kk, jj = np.unravel_index(int(np.argmin(C)), C.shape)
    ends = arm.capsule_ends(trace.q[kk])
    radii = {c: r for c, r in ((c.name, cfg.body.radius_of(c)) for c in arm.capsules)}
    pose = BodyPose(float(trace.t[kk]), f"{bc.names[jj][0]} → {bc.names[jj][1]} {1000 * C[kk, jj]:.1f} mm",
                    tuple((c.name, ends.a[i], ends.b[i], radii[c.name]) for i, c in enumerate(arm.capsules)))
    return rows, pose


def print_body_summary(rows: list[BodyApproach], mode: str | None = None) -> None:
    from rich.console import Console
    from rich.table import Table

    guard = {"paper": "paper mode guards the hand point only: the body's breaches are shown, not failed",
             "qp": "QP mode guards every capsule: a capsule's breach fails the run"}
    table = Table(title="the body: closest approach per capsule and fixture")
    for col in ("capsule", "fixture", "closest (cm)", "at t (s)", "breach"):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(r.capsule, r.fixture, f"{100 * r.closest:.2f}", f"{r.t:.2f}",
                      "[red]YES[/red] ({} ticks)".format(r.breach_ticks) if r.breach_ticks else "no")
    console = Console(width=140)
    console.print(table)
    if mode in guard:
        console.print(f"({guard[mode]})")


# -- liveness (issue 9) ---------------------------------------------------------------------------
HELD_LIMIT = 0.01   # a run fails when the arm held still on more than 1 % of the ticks it was asked to move


@dataclass(frozen=True)
class Liveness:
    """The run's liveness: of the ticks where the user asked to move (|v_des| > 0, the input not
    bad), how many answered the zero command (q̇ = 0 on every joint)."""

    moving: int                 # ticks with |v_des| > 0 whose input was not bad (record bad_input false)
    held: int                   # of those, ticks answered with q̇ = 0 on every joint (any path)
    stopped: int                # ticks answered with the zero command (path "stop"), bad input included
    bad_input: int              # of those, the ones answering bad input
    causes: dict[str, int]      # the stopped or held ticks by cause (qpsafe.loop.cause_key)

    @property
    def ok(self) -> bool:
        return self.held <= HELD_LIMIT * self.moving


def liveness(trace: Trace) -> Liveness:
    return Liveness(int(trace.moving.sum()), int(trace.held.sum()), int(trace.stopped.sum()),
                    int(trace.bad_input.sum()), dict(sorted(trace.causes.items(), key=lambda kv: -kv[1])))


# -- the per-tick log, streamed ------------------------------------------------------------------------
LOG_MAGIC = "# qpsafe run log, format 1"
RUN_FILES = frozenset({"log.csv", "path.png"})     # what a run writes into its folder


def sha256_of(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


class RunLog:
    """The per-tick CSV log, written as the run goes: comment lines (the header), a column line,
    then one line per tick. Lines are collected and written whole with one ``os.write`` each flush,
    so a run killed at any instant leaves a file cut at a line boundary (and :func:`read_log` drops
    a partial last line should the system cut a write). Flushed when ``flush_seconds`` of wall clock
    have passed since the last flush (checked after each tick, outside it), when 1 MiB is pending,
    and on close."""

    def __init__(self, path: Path, header: list[tuple[str, str]], columns: list[str],
                 flush_seconds: float = 0.5):
        self.path = Path(path)
        self.columns = columns
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pending: list[str] = [LOG_MAGIC + "\n"] + [f"# {k}: {_clean(v)}\n" for k, v in header]
        self._pending.append(",".join(columns) + "\n")
        self._size = 0
        self._every = flush_seconds
        self.flush()

    def add(self, fields: list[str]) -> None:
        line = ",".join(fields) + "\n"
        self._pending.append(line)
        self._size += len(line)
        if self._size > (1 << 20) or time.monotonic() - self._last >= self._every:
            self.flush()

    def flush(self) -> None:
        data = "".join(self._pending).encode()
        self._pending.clear()
        self._size = 0
        view = memoryview(data)
        while view:
            view = view[os.write(self._fd, view):]
        self._last = time.monotonic()

    def close(self) -> None:
        if self._fd >= 0:
            self.flush()
            os.close(self._fd)
            self._fd = -1


def _clean(text: object) -> str:
    """One CSV field with no separator, quote or line break in it."""
    return str(text).replace(",", ";").replace("\n", " ").replace("\r", " ").replace('"', "'")


def _g(x: float) -> str:
    return f"{x:.9g}"


class TickLogger:
    """Turns each tick into a log line: t, q, q̇, v_des (exact: repr, so the log replays bit for bit),
    v_cmd = J·q̇, v_law (eq. 12, paper mode), the endpoint, path, why, fault, bad_input, the least clearance
    of every guarded point to every fixture (``clear_POINT_FIXTURE``: the barriers' true clearances,
    qpsafe.barriers.WorkspaceBox / KeepOutBox — the Euclidean clearance of the point's ball; the
    workspace: the least face distance inside), and of every capsule of the body to every fixture
    (``body_CAPSULE_FIXTURE``: :class:`BodyClearances`, in both modes)."""

    def __init__(self, cfg: Config, arm, mode: str):
        import pinocchio as pin

        from .barriers import KeepOutBox, Point, WorkspaceBox

        if mode == "qp":
            pts = [(cp.frame, cp.radius, cp.workspace) for cp in cfg.control_points]
        else:                                              # paper mode guards the endpoint only
            pts = [("endpoint", 0.0, True)]
        self._pin = pin
        self._model, self._data = arm.model, pin.Data(arm.model)   # own data: the controller's is untouched
        self._fids = [arm.named["endpoint"]] + [arm.frame_id(f) for f, _, _ in pts]   # endpoint, then guarded
        ko = list(cfg.keepouts)
        points = [Point(f, arm.frame_id(f), r) for f, r, _ in pts]
        self._ws = WorkspaceBox([p for p, (_, _, w) in zip(points, pts) if w], cfg.workspace.lo, cfg.workspace.hi, 0.0)
        self._ko = KeepOutBox(points, [(k.name, k.lo, k.hi) for k in ko], 0.0)
        self._index = {f: i for i, f in enumerate(self._fids[1:])}
        self._body = BodyClearances(cfg, arm)
        names = [f"{f}_{cfg.workspace.name}" for f, _, w in pts if w]
        names += [f"{f}_{k.name}" for f, _, _ in pts for k in ko]
        body = [f"body_{c}_{f}" for c, f in self._body.names]
        n = arm.nq
        self.columns = (["t", *[f"q{i + 1}" for i in range(n)], *[f"qdot{i + 1}" for i in range(n)],
                         "vdes_x", "vdes_y", "vdes_z", "vcmd_x", "vcmd_y", "vcmd_z", "vlaw_x", "vlaw_y", "vlaw_z",
                         "x", "y", "z", "path", "why", "fault", "bad_input", "slowing", "pushing", "vel_scale"]
                        + [f"clear_{c}" for c in names] + body)

    def fields(self, t: float, q: np.ndarray, v_des: np.ndarray, qdot: np.ndarray, rec) -> list[str]:
        pin, m, d = self._pin, self._model, self._data
        pin.forwardKinematics(m, d, q)
        P = np.array([pin.updateFramePlacement(m, d, f).translation for f in self._fids])
        from .barriers import Kinematics

        kin = Kinematics(q=q, P=P[1:], J=np.empty((0, 3, m.nv)), index=self._index)
        c = np.concatenate((self._ws.clearance(kin), self._ko.clearance(kin), self._body.at(q)))
        return [repr(float(t)), *map(repr, q.tolist()), *map(repr, qdot.tolist()), *map(repr, v_des.tolist()),
                *map(_g, rec.v_cmd.tolist()), *map(_g, rec.v_law.tolist()), *map(_g, P[0].tolist()),
                rec.path, _clean(rec.why or ""), _clean(rec.fault or ""), str(int(rec.bad_input)),
                str(int(rec.slowing.sum())), str(int(rec.pushing.sum())),
                _g(rec.velocity_scale), *map(_g, c.tolist())]


@dataclass(frozen=True)
class LogData:
    header: dict[str, str]
    columns: list[str]
    rows: list[list[str]]           # whole lines only
    cut: bool                       # the file ended inside a line (dropped)

    def column(self, name: str) -> np.ndarray:
        i = self.columns.index(name)
        return np.array([float(r[i]) for r in self.rows])

    def text(self, name: str) -> list[str]:
        i = self.columns.index(name)
        return [r[i] for r in self.rows]

    def matrix(self, prefix: str, n: int) -> np.ndarray:
        return np.stack([self.column(f"{prefix}{i + 1}") for i in range(n)], axis=1) if self.rows else np.empty((0, n))


def trace_from_log(log: LogData, cfg: Config) -> Trace:
    """The run's :class:`Trace` as its log holds it (``qpsafe report``): the same summary and
    liveness as the run printed, for the ticks the log holds."""
    from .loop import cause_text

    n = sum(1 for c in log.columns if c.startswith("qdot"))
    xyz = lambda prefix: (np.stack([log.column(f"{prefix}{a}") for a in "xyz"], axis=1)  # noqa: E731
                          if log.rows else np.empty((0, 3)))
    qdot, v_des = log.matrix("qdot", n), xyz("vdes_")
    path, why, fault = log.text("path"), log.text("why"), log.text("fault")
    bad = log.column("bad_input").astype(bool) if log.rows else np.zeros(0, bool)
    stopped = np.array([p == "stop" for p in path], bool)
    moving = (np.abs(v_des).max(axis=1, initial=0.0) > 0) & ~bad
    held = moving & ~qdot.any(axis=1)
    causes: dict[str, int] = {}
    for k in np.flatnonzero(stopped | held):
        key = cause_text(path[k], why[k] or fault[k])
        causes[key] = causes.get(key, 0) + 1
    t = log.column("t")
    dt = float(log.header.get("dt", "nan"))
    faults = [f"t={t[k]:.3f}: {fault[k]}" for k in range(len(t)) if fault[k]]
    return Trace(t=t, q=log.matrix("q", n), p=np.stack([log.column(a) for a in "xyz"], axis=1) if log.rows
                 else np.empty((0, 3)), v_des=v_des, v_cmd=xyz("vcmd_"), v_law=xyz("vlaw_"), qdot=qdot,
                 slowing=log.column("slowing").astype(int), pushing=log.column("pushing").astype(int),
                 scale=log.column("vel_scale"), stopped=stopped, held=held, moving=moving, bad_input=bad,
                 faults=faults, dt=dt, causes=causes)


def is_run_log(path: Path) -> bool:
    try:
        with open(path, "rb") as fh:
            return fh.read(len(LOG_MAGIC)).decode("utf-8", "replace") == LOG_MAGIC
    except OSError:
        return False


def read_log(path: Path) -> LogData:
    """Read a run log, also one cut short by a kill: a partial last line is dropped (``cut``)."""
    from .errors import ConfigError

    try:
        text = Path(path).read_bytes().decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read the run log: {exc}") from None
    if not text.startswith(LOG_MAGIC):
        raise ConfigError(f"{path}: not a qpsafe run log (no {LOG_MAGIC!r} line)")
    lines = text.split("\n")
    cut = lines[-1] != ""
    lines = lines[:-1]                               # the last piece has no newline: partial or empty
    header, columns, rows = {}, None, []
    for ln in lines[1:]:
        if columns is None and ln.startswith("# "):
            k, _, v = ln[2:].partition(": ")
            header[k] = v
        elif columns is None:
            columns = ln.split(",")
        else:
            r = ln.split(",")
            if len(r) != len(columns):
                raise ConfigError(f"{path}: line {len(header) + 3 + len(rows)}: {len(r)} fields, expected {len(columns)}")
            rows.append(r)
    if columns is None:
        raise ConfigError(f"{path}: the run log has no column line")
    return LogData(header, columns, rows, cut)


def plot_path(path: Path, cfg: Config, p: np.ndarray, speed: np.ndarray, title: str,
              body: BodyPose | None = None) -> None:
    """Three orthographic views of the endpoint path, coloured by speed, boxes drawn (cf. Fig. 8);
    with ``body``, the arm's capsules at that moment (the run's closest approach), each drawn as
    its projection: the 2-D capsule of its projected axis and its radius."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    views = [((0, 1), "front: x–y"), ((0, 2), "top: x–z"), ((2, 1), "side: z–y")]
    fig, axes = plt.subplots(1, 3, figsize=(16, 5.5), constrained_layout=True)
    boxes = [(cfg.workspace, "red", "--")] + [(b, "tab:blue", "-") for b in cfg.keepouts]
    for ax, ((i, j), label) in zip(axes, views):
        for box, colour, ls in boxes:
            ax.add_patch(Rectangle((box.lo[i], box.lo[j]), box.hi[i] - box.lo[i], box.hi[j] - box.lo[j],
                                   fill=box is not cfg.workspace, alpha=0.15 if box is not cfg.workspace else 1,
                                   edgecolor=colour, facecolor=colour, linestyle=ls, lw=1.5))
            if box is not cfg.workspace:
                ax.text((box.lo[i] + box.hi[i]) / 2, (box.lo[j] + box.hi[j]) / 2, box.name,
                        ha="center", va="center", fontsize=8, color=colour)
        if body is not None:
            for k, (name, a, b, r) in enumerate(body.capsules):
                _draw_capsule(ax, a[[i, j]], b[[i, j]], r, label=(f"arm at t = {body.t:.2f} s ({body.label})"
                                                                  if k == 0 else None))
            ax.legend(loc="upper right", fontsize=7)
        sc = ax.scatter(p[:, i], p[:, j], c=speed, s=3, cmap="jet", vmin=0, vmax=max(float(np.max(speed)), 1e-6))
        ax.set_xlabel("xyz"[i] + " [m]")
        ax.set_ylabel("xyz"[j] + " [m]")
        ax.set_title(label)
        ax.set_aspect("equal")
        ws = cfg.workspace
        ax.set_xlim(ws.lo[i] - 0.25, ws.hi[i] + 0.15)
        ax.set_ylim(ws.lo[j] - 0.25, ws.hi[j] + 0.15)
    fig.colorbar(sc, ax=axes, label="endpoint speed [m/s]", shrink=0.8)
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _draw_capsule(ax, a: np.ndarray, b: np.ndarray, r: float, label: str | None = None) -> None:
    """The orthographic projection of a capsule: the 2-D capsule around the projected axis a→b."""
    from matplotlib.patches import Circle, Polygon

    style = dict(facecolor="0.35", edgecolor="black", alpha=0.35, lw=0.8)
    u = b - a
    n = float(np.hypot(u[0], u[1]))
    if n > 1e-12:
        off = np.array([-u[1], u[0]]) / n * r
        ax.add_patch(Polygon([a + off, b + off, b - off, a - off], closed=True, label=label, **style))
        label = None
    ax.add_patch(Circle(tuple(a), r, label=label, **style))
    ax.add_patch(Circle(tuple(b), r, **style))
    ax.plot([a[0], b[0]], [a[1], b[1]], color="black", lw=1.0)
