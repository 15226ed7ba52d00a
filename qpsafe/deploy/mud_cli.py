"""``qpsafe serve``'s MUD options, ``qpsafe mud-send`` and ``qpsafe mud-bench`` (docs/deploy.md, MUD)."""

from __future__ import annotations

import argparse
import csv
import ipaddress
import socket
import sys
import threading
import time
from pathlib import Path

import numpy as np

from ..config import read_capped
from ..errors import ConfigError
from . import mud
from .mud import COMMAND_PORT, HOST_RATE, PERCEPT_PORT

MAX_SCRIPT_BYTES = 16 << 20
JOINT_HEADER = ("t",) + tuple(f"q{i + 1}" for i in range(mud.N_ARM))


# -- argparse types ----------------------------------------------------------------------------

def ipv4(text: str) -> str:
    """argparse type: an IPv4 address literal (no names are resolved)."""
    try:
        return str(ipaddress.IPv4Address(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an IPv4 address: {text!r}") from None


def _port(low: int):
    def port(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
        if not low <= v <= 65535:
            raise argparse.ArgumentTypeError(f"a port is {low}-65535, got {v}")
        return v
    return port


def rate_hz(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (np.isfinite(v) and 0 < v <= 1000):
        raise argparse.ArgumentTypeError(f"a rate is in (0, 1000] Hz, got {text!r}")
    return v


# -- serve --mud -------------------------------------------------------------------------------

def add_serve_args(s: argparse.ArgumentParser) -> None:
    """The MUD front end's options of ``qpsafe serve`` (any of them turns it on)."""
    s.add_argument("--mud", action="store_true", help="also run the MUD (VulcanX UDP) front end with the default "
                                                      f"ports {COMMAND_PORT}/{PERCEPT_PORT}")
    s.add_argument("--udp-port", type=_port(0), help=f"MUD command port to listen on (default {COMMAND_PORT}; 0: "
                                                     "the OS picks, serve prints it); implies --mud")
    s.add_argument("--udp-host", type=ipv4, help="address to listen on (default 127.0.0.1); implies --mud")
    s.add_argument("--percept-port", type=_port(1), help=f"port MUD percepts go to (default {PERCEPT_PORT}); "
                                                         "implies --mud")
    s.add_argument("--percept-host", type=ipv4, help="address MUD percepts go to (default 127.0.0.1)")
    s.add_argument("--percept-rate", type=rate_hz, help=f"MUD percepts per second (default {HOST_RATE:g}, the host rate)")
    s.add_argument("--percept-byte-order", choices=mud.BYTE_ORDERS, help="float32 byte order of the percepts and "
                                                                         "heartbeat (default big)")


def virtual_bus_default(args: argparse.Namespace) -> None:
    """serve --sim-arm with no CAN interface named anywhere (neither --interface nor python-can's
    configuration): an in-process virtual CAN FD bus on a private channel — the whole loop in one process."""
    import os

    import can

    if not getattr(args, "sim_arm", False) or args.interface is not None:
        return
    try:
        can.util.load_config(config={"channel": args.channel} if args.channel else None)
        return                                  # python-can's configuration names an interface: use it
    except can.CanInterfaceNotImplementedError:
        pass
    args.interface = "virtual"
    args.channel = args.channel or f"qpsafe-serve-{os.getpid()}"


def settings_from(args: argparse.Namespace):
    """The front end's MudSettings from serve's options; None when none of them was given."""
    from .mudbridge import MudSettings

    keys = ("udp_port", "udp_host", "percept_port", "percept_host", "percept_rate", "percept_byte_order")
    if not getattr(args, "mud", False) and all(getattr(args, k, None) is None for k in keys):
        return None
    d = MudSettings()
    pick = lambda k, default: default if getattr(args, k) is None else getattr(args, k)  # noqa: E731
    return MudSettings(host=pick("udp_host", d.host), port=pick("udp_port", d.port),
                       percept_host=pick("percept_host", d.percept_host),
                       percept_port=pick("percept_port", d.percept_port),
                       percept_rate=pick("percept_rate", d.percept_rate),
                       byte_order=pick("percept_byte_order", d.byte_order))


def serve_bridge(args: argparse.Namespace, cfg, open_bus, stop: threading.Event):
    """For serve: the front end's thread and its bus, or None without MUD options. ConfigError when
    the port cannot be bound. Prints where it listens (a port the OS picked included)."""
    from .mudbridge import MudBridge

    settings = settings_from(args)
    if settings is None:
        return None
    bus = open_bus(args)
    try:
        bridge = MudBridge(cfg, bus, settings)
    except OSError as exc:
        bus.shutdown()
        raise ConfigError(f"cannot listen for MUD commands on udp {settings.host}:{settings.port}: {exc}") from None
    host, port = bridge.address
    print(f"MUD commands on udp {host}:{port}; percepts to {settings.percept_host}:{settings.percept_port} at "
          f"{settings.percept_rate:g} Hz, {settings.byte_order}-endian", flush=True)

    def run() -> None:
        stats = bridge.run(stop)
        print(stats.line(), flush=True)

    return threading.Thread(target=run, name="qpsafe-mud", daemon=True), bus


# -- scripts -----------------------------------------------------------------------------------

def load_mud_script(path: str | Path):
    """A velocity script (``t,vx,vy,vz``, qpsafe.loop) or a joint-angle script (``t,q1..q7``, degrees).

    Returns ``qpsafe.loop.Commands`` (kind "velocity", or "joint" with radians); ConfigError otherwise.
    """
    from ..data import resolve_commands
    from ..loop import Commands, load_commands

    p = resolve_commands(path)
    text = read_capped(p, MAX_SCRIPT_BYTES)
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    rows = list(csv.reader(lines))
    header = tuple(h.strip() for h in rows[0]) if rows else ()
    if header != JOINT_HEADER:
        cmds = load_commands(p)
        if cmds.kind != "velocity":
            raise ConfigError(f"{p}: mud-send plays velocity (t,vx,vy,vz) and joint-angle (t,q1..q7, degrees) "
                              "scripts, not position targets")
        return cmds
    data = []
    for n, r in enumerate(rows[1:], start=1):
        try:
            vals = [float(x) for x in r]
        except ValueError:
            raise ConfigError(f"{p}: data row {n}: not numbers: {r}") from None
        if len(vals) != len(JOINT_HEADER) or not all(np.isfinite(vals)):
            raise ConfigError(f"{p}: data row {n}: need {len(JOINT_HEADER)} finite numbers, got {r}")
        data.append(vals)
    if not data:
        raise ConfigError(f"{p}: no command rows")
    arr = np.array(data)
    if arr[0, 0] != 0.0 or np.any(np.diff(arr[:, 0]) <= 0):
        raise ConfigError(f"{p}: times must start at 0 and increase")
    return Commands(t=arr[:, 0], value=np.deg2rad(arr[:, 1:]), kind="joint", source=str(p))


def script_frame(cmds, t: float, sub_id: int) -> bytes:
    """The MUD frame of the script's row in force at t: endpoint velocity (sub-id 0, 3 or 5) or sub-id 1 PV."""
    row = cmds.at(t)
    if cmds.kind == "joint":
        return mud.all_joints_pv(row)
    return mud.endpoint_velocity(row, sub_id=sub_id)


def play(cmds, address: tuple[str, int], rate: float = HOST_RATE, sub_id: int = mud.SubId.ENDPOINT_VEL_FINGER_V,
         stop: threading.Event | None = None, sock: socket.socket | None = None) -> int:
    """Send the script's row in force at each 1/rate step until its last row's time; frames sent."""
    own = sock is None
    sock = sock or socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    dt, t0, k = 1.0 / rate, time.monotonic(), 0
    try:
        while (stop is None or not stop.is_set()) and k * dt <= cmds.duration + 1e-9:
            wait = t0 + k * dt - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            sock.sendto(script_frame(cmds, k * dt, sub_id), address)
            k += 1
    finally:
        if own:
            sock.close()
    return k


def _mud_send(args: argparse.Namespace) -> int:
    cmds = load_mud_script(args.script)
    listen = None
    if args.listen_port is not None:
        listen = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            listen.bind((args.host, args.listen_port))
        except OSError as exc:
            raise ConfigError(f"cannot listen for percepts on udp {args.host}:{args.listen_port}: {exc}") from None
        listen.settimeout(0.05)
    got: list[mud.Percepts] = []
    bad = [0]
    stop = threading.Event()

    def receive() -> None:
        while not stop.is_set():
            try:
                data = listen.recv(1 << 16)
            except socket.timeout:
                continue
            except OSError:
                break
            if len(data) == mud.PERCEPT_BYTES:
                try:
                    got.append(mud.decode_percepts(data, args.byte_order))
                except ValueError:
                    bad[0] += 1

    rx = threading.Thread(target=receive, daemon=True) if listen is not None else None
    if rx is not None:
        rx.start()
    try:
        n = play(cmds, (args.host, args.port), args.rate, args.sub_id)
    except OSError as exc:
        print(f"qpsafe: cannot send to udp {args.host}:{args.port}: {exc}", file=sys.stderr)
        return 2
    finally:
        stop.set()
        if rx is not None:
            rx.join(timeout=1.0)
            listen.close()
    kind = "sub-id 1 PV" if cmds.kind == "joint" else f"sub-id {args.sub_id} endpoint velocity"
    print(f"sent {n} MUD frames ({kind}) to {args.host}:{args.port} at {args.rate:g} Hz over {cmds.duration:g} s")
    if listen is not None:
        last = (f"; last arm q (deg) {np.round(np.rad2deg(got[-1].positions[:mud.N_ARM]), 2).tolist()}"
                if got else "")
        print(f"received {len(got)} percept frames ({bad[0]} unreadable){last}")
    return 0


def add_parsers(sub) -> None:
    m = sub.add_parser("mud-send", help="play a command script as MUD (VulcanX UDP) frames (docs/deploy.md, MUD)")
    m.add_argument("script", help="velocity script (t,vx,vy,vz) or joint-angle script (t,q1..q7, degrees)")
    m.add_argument("--host", type=ipv4, default="127.0.0.1", help="where to send (default 127.0.0.1)")
    m.add_argument("--port", type=_port(1), default=COMMAND_PORT, help=f"port (default {COMMAND_PORT})")
    m.add_argument("--rate", type=rate_hz, default=HOST_RATE, help=f"frames per second (default {HOST_RATE:g})")
    m.add_argument("--sub-id", type=int, choices=(0, 3, 5), default=5,
                   help="ACTUATE_MPL sub-id of velocity scripts (default 5; joint scripts are sub-id 1)")
    m.add_argument("--listen-port", type=_port(0), help="also receive percepts on this port and print a summary")
    m.add_argument("--byte-order", choices=mud.BYTE_ORDERS, default="big", help="percepts' byte order (default big)")
    m.set_defaults(fn=_mud_send)

    b = sub.add_parser("mud-bench", help="print the latency from a MUD frame to the ArmCommand it causes and the "
                                         "node's tick lateness under a MUD flood (docs/deploy.md, MUD)")
    b.add_argument("--config", default="seated", help="set-up (default seated)")
    b.add_argument("--rate", type=rate_hz, help="node rate, Hz (default: the set-up's)")
    b.add_argument("--samples", type=_port(1), default=50, help="latency samples (default 50)")
    b.add_argument("--flood", type=_port(1), default=10000, help="flood datagrams per second (default 10000)")
    b.add_argument("--flood-seconds", type=rate_hz, default=2.0, help="flood length, s (default 2)")
    b.set_defaults(fn=_mud_bench)


def _mud_bench(args: argparse.Namespace) -> int:
    from .mudbench import print_bench, run_bench

    print_bench(run_bench(args.config, rate=args.rate, samples=args.samples, flood=args.flood,
                          flood_seconds=args.flood_seconds))
    return 0
