"""``qpsafe replay-can LOG --config X``: re-run the node on a logged run and check it bit for bit.

The node writes, per tick, the frames it consumed (received, ``is_rx``) and then the frames it sent
(ArmCommand, Heartbeat on its ticks, Status last). Replay reads the log with ``can.LogReader``,
feeds each tick's received frames to :func:`~qpsafe.deploy.node.node_tick` with a fresh controller
of the same set-up and mode, the lateness figures taken from the logged Status (they are measured,
not decided), and compares every frame sent with the logged one, byte for byte.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from ..config import Config
from ..errors import ConfigError
from ..loop import use_engine
from .node import RUN_FILE, Frame, NodeContext, State, TickInputs, Timing, node_tick
from .protocol import MODES, N_JOINTS, Decoded, Protocol, joint_vector


@dataclass
class LoggedTick:
    received: list[Frame] = field(default_factory=list)
    sent: list[tuple[str, bytes]] = field(default_factory=list)


@dataclass
class ReplayResult:
    ticks: int
    mismatches: list[str]                  # one line per differing tick (first frame that differs)
    mode: str
    q: np.ndarray                          # (T, 7) percept positions the node used (NaN before the first)
    v_des: np.ndarray                      # (T, 3)
    qdot: np.ndarray                       # (T, 7) the command
    state: np.ndarray                      # (T,) NodeState values
    path: list[str]
    engine: str = ""                       # the tick re-run for the log's mode, "native" | "python"

    @property
    def ok(self) -> bool:
        return not self.mismatches and self.ticks > 0


def read_log(path: str | Path, protocol: Protocol | None = None) -> list[LoggedTick]:
    """The ticks of a node's CAN log: received frames, then the sent frames closed by Status."""
    protocol = protocol or Protocol()
    names = {protocol.id[n]: n for n in Protocol.OUTPUTS}
    ticks: list[LoggedTick] = []
    cur = LoggedTick()
    try:
        reader = can.LogReader(str(path))
        for m in reader:
            if m.is_rx:
                if cur.sent:          # a tick without Status (cut short): ends here
                    ticks.append(cur)
                    cur = LoggedTick()
                cur.received.append(Frame(m.arbitration_id, bytes(m.data), m.is_error_frame))
                continue
            name = names.get(m.arbitration_id)
            if name is None:
                raise ConfigError(f"{path}: a sent frame with ID 0x{m.arbitration_id:03X} that the node does not send")
            cur.sent.append((name, bytes(m.data)))
            if name == "Status":
                ticks.append(cur)
                cur = LoggedTick()
    except (OSError, ValueError, EOFError) as exc:
        raise ConfigError(f"{path}: cannot read the CAN log: {exc}") from exc
    return ticks


def replay(path: str | Path, cfg: Config, mode: str | None = None) -> ReplayResult:
    protocol = Protocol()
    ticks = read_log(path, protocol)
    status = protocol.msg["Status"]
    if mode is None:
        first = next((d for t in ticks for n, d in t.sent if n == "Status"), None)
        mode = MODES[int(status.decode(first, decode_choices=False)["Mode"])] if first else cfg.controller.mode
    ctx = NodeContext.build(cfg, mode)
    run = Path(path).parent / RUN_FILE     # the node's run.json beside its CAN log: the same QP tick again
    if run.is_file():
        try:
            doc = json.loads(run.read_text())
        except (OSError, ValueError) as exc:
            raise ConfigError(f"{run}: not the node's run record: {exc}") from None
        d = doc if isinstance(doc, dict) else {}
        use_engine(ctx.controller, d.get("qp_engine"), run, d.get("paper_engine"), mode)
    s = State()
    mismatches: list[str] = []
    T = len(ticks)
    q, v, qd = np.full((T, N_JOINTS), np.nan), np.zeros((T, 3)), np.zeros((T, N_JOINTS))
    st, paths = np.zeros(T, int), []
    for k, t in enumerate(ticks):
        logged_status = next((d for n, d in t.sent if n == "Status"), None)
        timing = Timing()
        if logged_status is not None:
            sig = status.decode(logged_status, decode_choices=False)
            timing = Timing(int(sig["LatenessP50"]), int(sig["LatenessP99"]), int(sig["LatenessMax"]),
                            int(sig["LateTicks"]), int(sig["BusErrors"]), int(sig["MissedDeadlines"]))
        s, out = node_tick(ctx, s, TickInputs(tuple(t.received), timing))
        if list(out.frames) != t.sent:
            mismatches.append(_diff(k, protocol, out.frames, t.sent))
        if s.q is not None:
            q[k] = s.q
        v[k], qd[k], st[k] = out.v_des, out.qdot, int(s.node_state)
        paths.append(out.path)
    return ReplayResult(T, mismatches, mode, q, v, qd, st, paths, ctx.controller.engine)


def _diff(k: int, protocol: Protocol, got, logged) -> str:
    for i in range(max(len(got), len(logged))):
        a = got[i] if i < len(got) else None
        b = logged[i] if i < len(logged) else None
        if a != b:
            def show(x):
                if x is None:
                    return "nothing"
                res = protocol.check(protocol.id[x[0]], x[1])
                sig = {n: round(val, 9) for n, val in res.signals.items()} if isinstance(res, Decoded) else x[1].hex()
                return f"{x[0]} {sig}"
            return f"tick {k}: replay sent {show(a)}, the log has {show(b)}"
    return f"tick {k}: differs"


def plot_replay(out: Path, cfg: Config, r: ReplayResult, title: str) -> None:
    """The run: intent, command, node state over ticks (replay.png) and the hand's path (path.png)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..arm import load_arm
    from ..report import plot_path
    from .protocol import NodeState

    out.mkdir(parents=True, exist_ok=True)
    t = np.arange(r.ticks) / cfg.controller.rate
    fig, ax = plt.subplots(3, 1, figsize=(12, 8), sharex=True, constrained_layout=True)
    for j, name in enumerate("xyz"):
        ax[0].plot(t, r.v_des[:, j], label=f"v{name}")
    ax[0].set_ylabel("intent used, m/s")
    ax[0].legend(loc="upper right")
    for j in range(N_JOINTS):
        ax[1].plot(t, r.qdot[:, j], lw=0.8, label=f"q̇{j + 1}")
    ax[1].set_ylabel("ArmCommand, rad/s")
    ax[1].legend(loc="upper right", ncol=4, fontsize=7)
    ax[2].step(t, r.state, where="post")
    ax[2].set_yticks([int(s) for s in NodeState], [s.name.lower() for s in NodeState])
    ax[2].set_xlabel("s")
    fig.suptitle(title)
    fig.savefig(out / "replay.png", dpi=110)
    plt.close(fig)
    arm = load_arm(cfg.arm_file)
    ok = np.isfinite(r.q).all(axis=1)
    if ok.sum() >= 2:
        p = np.array([arm.endpoint(qk) for qk in r.q[ok]])
        speed = np.r_[0.0, np.linalg.norm(np.diff(p, axis=0), axis=1) * cfg.controller.rate]
        plot_path(out / "path.png", cfg, p, speed, title)
