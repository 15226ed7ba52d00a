"""``qpsafe serve``, ``qpsafe sim-arm`` and ``qpsafe replay-can`` (registered by qpsafe.cli; docs/deploy.md)."""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..cli import positive_float
from ..config import MODES, RATE_MAX, RATE_MIN, load_config
from ..errors import ConfigError
from .simarm import PLANTS
from .mud_cli import add_parsers as add_mud_parsers, add_serve_args as add_mud_serve_args, serve_bridge, virtual_bus_default


INPUT_RATE = 50.0   # Hz, the simulated input device (--sim-input)


def _bus_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--interface", help="python-can interface (socketcan, virtual, pcan, ...; default: python-can's "
                                       "configuration file or environment)")
    p.add_argument("--channel", help="bus channel (can0, vcan0, a name for the virtual interface)")
    p.add_argument("--bitrate", type=int, help="nominal bit rate, bit/s (interfaces that set it)")
    p.add_argument("--data-bitrate", type=int, help="CAN FD data-phase bit rate, bit/s (interfaces that set it)")


def add_parsers(sub) -> None:
    s = sub.add_parser("serve", help="the CAN node: percepts and intent in, the filtered command out (docs/deploy.md)")
    s.add_argument("--config", required=True, help="set-up file or shipped name, e.g. configs/seated.toml or seated")
    s.add_argument("--mode", choices=MODES, help="law (default: the config's controller.mode)")
    _bus_args(s)
    s.add_argument("--log-dir", help="folder of frames.blf, ticks.csv and node.log (default out/serve-TIME)")
    s.add_argument("--duration", type=positive_float, help="seconds to run (default: until SIGINT/SIGTERM)")
    s.add_argument("--rate", type=positive_float, help=f"tick rate, Hz, {RATE_MIN:g} to {RATE_MAX:g} "
                                                        "(default: the config's controller.rate)")
    s.add_argument("--sim-arm", action="store_true", help="also run the simulated arm on the same channel "
                                                          "(hardware in the loop without hardware)")
    s.add_argument("--sim-plant", choices=PLANTS, default="kinematic", help="the sim arm's plant (default kinematic)")
    s.add_argument("--sim-input", metavar="SCRIPT", help="also play a velocity command script as Intent frames")
    add_mud_serve_args(s)   # --mud, --udp-port, --percept-port, ... (issue 13, qpsafe/deploy/mud_cli.py)
    s.set_defaults(fn=_serve)

    a = sub.add_parser("sim-arm", help="a simulated arm on the bus: integrates ArmCommand, answers ArmPercepts")
    a.add_argument("--config", required=True, help="set-up file (arm file, start pose, rate)")
    _bus_args(a)
    a.add_argument("--rate", type=positive_float, help="arm cycle, Hz (default: the config's controller.rate)")
    a.add_argument("--duration", type=positive_float, help="seconds to run (default: until SIGINT/SIGTERM)")
    a.add_argument("--plant", choices=PLANTS, default="kinematic",
                   help="kinematic (q += q̇·dt) or mujoco (qpsafe.sim: backlash, sensors); default kinematic")
    a.set_defaults(fn=_sim_arm)

    r = sub.add_parser("replay-can", help="re-run the node on a CAN log, check the commands bit for bit, draw it")
    r.add_argument("log", help="the node's frames.blf (or any log can.LogReader reads)")
    r.add_argument("--config", required=True, help="the set-up the node ran")
    r.add_argument("--mode", choices=MODES, help="law (default: the mode the log's Status frames name)")
    r.add_argument("--rate", type=positive_float, help="the rate the node ran at, if serve had --rate")
    r.add_argument("--out", help="folder for replay.png and path.png (default: beside the log, replay/)")
    r.add_argument("--no-plot", action="store_true", help="only check, draw nothing")
    r.set_defaults(fn=_replay)
    add_mud_parsers(sub)    # mud-send, mud-bench (issue 13)


def _open_bus(args: argparse.Namespace) -> Any:
    import can

    kw: dict[str, Any] = {"fd": True}
    for key, name in (("interface", "interface"), ("channel", "channel"), ("bitrate", "bitrate"),
                      ("data_bitrate", "data_bitrate")):
        if getattr(args, key) is not None:
            kw[name] = getattr(args, key)
    return can.Bus(**kw)


def _stop_on_signals(stop: threading.Event) -> None:
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            signal.signal(sig, lambda *_: stop.set())
        except ValueError:   # not the main thread (tests)
            pass


def _bus_error(exc: BaseException) -> int:
    print(f"qpsafe: cannot open the CAN bus: {type(exc).__name__}: {exc}", file=sys.stderr)
    return 2


def _with_rate(cfg, rate: float | None):
    """The set-up with controller.rate replaced by --rate (checked like the file's key)."""
    if rate is None:
        return cfg
    if not RATE_MIN <= rate <= RATE_MAX:
        raise ConfigError(f"--rate must be from {RATE_MIN:g} to {RATE_MAX:g} Hz, got {rate:g}")
    return dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, rate=rate))


def _serve(args: argparse.Namespace) -> int:
    import can

    from ..loop import load_commands
    from ..report import clearances
    from .node import Node
    from .simarm import SimArm
    from .siminput import ScriptedInput, Sender

    cfg = _with_rate(load_config(args.config), args.rate)
    virtual_bus_default(args)   # --sim-arm and no interface configured: one process on a virtual bus (issue 13)
    commands = load_commands(args.sim_input) if args.sim_input else None
    log_dir = Path(args.log_dir or Path("out") / f"serve-{time.strftime('%Y%m%d-%H%M%S')}")
    try:
        bus = _open_bus(args)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        return _bus_error(exc)
    node = Node(cfg, bus, mode=args.mode, log_dir=log_dir, bus_factory=lambda: _open_bus(args))
    stop = threading.Event()
    _stop_on_signals(stop)
    extra: list[tuple[threading.Thread, Any]] = []
    arm = None
    try:
        if args.sim_arm:
            arm = SimArm(cfg, _open_bus(args), plant_kind=args.sim_plant)
            extra.append((threading.Thread(target=arm.run, args=(stop,), daemon=True), arm.bus))
        if commands is not None:
            src = ScriptedInput(Sender(_open_bus(args)), commands, rate=INPUT_RATE)
            extra.append((threading.Thread(target=src.run, args=(stop,), daemon=True), src.sender.bus))
        if (mud_front := serve_bridge(args, cfg, _open_bus, stop)) is not None:   # the MUD front end (issue 13)
            extra.append(mud_front)
    except ConfigError:          # a set-up the sim arm cannot run (e.g. its plant's timestep)
        bus.shutdown()
        raise
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        bus.shutdown()
        return _bus_error(exc)
    for t, _ in extra:
        t.start()
    try:
        stats = node.run(stop, duration=args.duration)
    finally:
        stop.set()
        for t, b in extra:
            t.join(timeout=1.0)
            b.shutdown()
        bus.shutdown()
    p50, p99, mx = stats.lateness_us()
    print(f"{stats.ticks} ticks at {cfg.controller.rate:g} Hz ({node.mode} mode): lateness p50 {p50} us, "
          f"p99 {p99} us, max {mx} us; late ticks {stats.late_ticks}, deadlines skipped {stats.missed}; dropped {sum(stats.dropped.values())} "
          f"{dict(sorted(stats.dropped.items()))}; bus errors {stats.bus_errors}; final state "
          f"{node.state.node_state.name.lower()}")
    b50, b99, bmx = stats.busy_us()
    c50, c99, cmx = stats.cpu_us()
    print(f"work per tick (wake-up to frames sent and logged): p50 {b50} us, p99 {b99} us, max {bmx} us; "
          f"its CPU time p50 {c50} us, p99 {c99} us")
    print(f"wrote {log_dir / 'frames.blf'}, {log_dir / 'ticks.csv'} and {log_dir / 'node.log'}")
    if arm is not None and arm.history:
        p = np.array([arm.arm.endpoint(q) for q in arm.history])
        worst = {name: float(c.min()) for name, c in clearances(cfg, p).items()}
        print("sim arm: closest approach per fixture (m): "
              + ", ".join(f"{n} {d:+.4f}" for n, d in worst.items()))
        if min(worst.values()) < 0:
            print("BREACH in the simulated run")
            return 1
    return 0


def _sim_arm(args: argparse.Namespace) -> int:
    import can

    from .simarm import SimArm

    cfg = load_config(args.config)
    try:
        bus = _open_bus(args)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        return _bus_error(exc)
    try:
        arm = SimArm(cfg, bus, rate=args.rate, plant_kind=args.plant, keep_history=False)
    except ConfigError:
        bus.shutdown()
        raise
    stop = threading.Event()
    _stop_on_signals(stop)
    if args.duration:
        timer = threading.Timer(args.duration, stop.set)
        timer.daemon = True
        timer.start()
    try:
        arm.run(stop)
    finally:
        bus.shutdown()
    print(f"sim arm: {arm.commands} commands taken, {arm.dropped} dropped; final q (deg) "
          f"{np.round(np.rad2deg(arm.q), 2).tolist()}")
    return 0


def _replay(args: argparse.Namespace) -> int:
    from .replay import plot_replay, replay

    cfg = _with_rate(load_config(args.config), args.rate)
    if not Path(args.log).is_file():
        raise ConfigError(f"{args.log}: no such CAN log")
    r = replay(args.log, cfg, args.mode)
    out = Path(args.out or Path(args.log).parent / "replay")
    if not args.no_plot:
        plot_replay(out, cfg, r, f"{Path(args.log).name} · {Path(args.config).name} · {r.mode} mode")
    if r.ticks == 0:
        print(f"{args.log}: no node ticks in the log")
        return 1
    if r.mismatches:
        print(f"{len(r.mismatches)} of {r.ticks} ticks differ from the log:")
        for line in r.mismatches[:5]:
            print("  " + line)
        return 1
    print(f"{r.ticks} ticks reproduced bit for bit ({r.mode} mode" + (f", {r.engine} tick)" if r.engine else ")")
          + ("" if args.no_plot else f"; wrote {out / 'replay.png'} and {out / 'path.png'}"))
    return 0
