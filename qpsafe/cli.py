"""The ``qpsafe`` command: run (the main job), bench and prove."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np

from .config import MODES, load_config
from .controller import SafetyController
from .errors import ConfigError


class Parser(argparse.ArgumentParser):
    """argparse, with a bad argument reported on one line of stderr (exit 2, no usage block)."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (np.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return v


def positive_int(text: str) -> int:
    """argparse type: a whole number ≥ 1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number ≥ 1, got {text!r}")
    return v


def at_most(kind, cap: float):
    """argparse type: ``kind`` (positive_int or positive_float), and at most ``cap`` (a documented cap)."""

    def parse(text: str):
        v = kind(text)
        if v > cap:
            raise argparse.ArgumentTypeError(f"must be at most {cap:g}, got {text!r}")
        return v

    parse.__name__ = kind.__name__
    return parse


def seed_int(text: str) -> int:
    """argparse type: a seed, a whole number from 0 to 2**32 − 1 (numpy's default_rng accepts them)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if not 0 <= v < 2**32:
        raise argparse.ArgumentTypeError(f"must be a whole number from 0 to {2**32 - 1}, got {text!r}")
    return v


def output_file(path: str | Path, what: str) -> Path:
    """An output file path checked before any work: not a folder, its folder creatable and writable."""
    import os

    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{what} {p}: is a folder, not a file")
    folder = p.parent if str(p.parent) else Path(".")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{what} {p}: cannot create its folder: {exc.strerror or exc}") from None
    if not os.access(folder, os.W_OK | os.X_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise ConfigError(f"{what} {p}: not writable")
    return p


def output_folder(path: str | Path, what: str, owned: frozenset[str] = frozenset()) -> Path:
    """An output folder checked before any work: created if missing; refused when it is a file, not
    writable, or holds anything but the files ``owned`` (a previous run's, which the caller replaces)."""
    import os

    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{what} {p}: exists and is not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{what} {p}: cannot create: {exc.strerror or exc}") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise ConfigError(f"{what} {p}: not writable")
    others = sorted(e.name for e in p.iterdir() if e.name not in owned)
    if others:
        raise ConfigError(f"{what} {p}: not empty and not a qpsafe run folder (holds {others[0]!r}); "
                          f"give a new or empty folder")
    return p


def refuse_breached_start(cfg, arm, q0) -> None:
    """ConfigError (one line, exit 2) when the start pose leaves a guarded point or capsule in breach
    or a joint out of range (``Checker.start_violations``, the fuzz campaigns' own test): the arm
    would begin where no law can be judged. ``qpsafe run`` and ``qpsafe validate`` ask it first."""
    from .fuzz.invariants import Checker

    bad = Checker(cfg, arm).start_violations(np.asarray(q0, float))
    if bad:
        raise ConfigError(f"{cfg.path}: start: the start pose leaves {', '.join(bad)}")


def _run(args: argparse.Namespace) -> int:
    """qpsafe run: every input and output checked first, then the loop with the log streamed.

    Exit 0; 1 on a breach, when every tick answered the zero command, or when the arm held still on
    more than 1 % of the ticks the user asked to move (qpsafe.report.liveness); 2 on bad input;
    130/143 when ended by SIGINT/SIGTERM (the summary so far, the log complete).
    """
    import signal
    import threading

    from .config import RATE_MAX, RATE_MIN
    from .loop import load_commands, run_closed_loop, tick_count
    from .report import RUN_FILES, RunLog, TickLogger, is_run_log, plot_path, sha256_of

    cfg = load_config(args.config)
    commands = load_commands(args.commands)
    rate = cfg.controller.rate if args.rate is None else args.rate
    if not RATE_MIN <= rate <= RATE_MAX:
        raise ConfigError(f"--rate must be from {RATE_MIN:g} Hz to {RATE_MAX:g} Hz, got {rate:g}")
    duration = commands.duration if args.duration is None else args.duration
    tick_count(duration, 1.0 / rate)                       # the tick cap, before any work
    ctl = SafetyController(cfg, mode=args.mode)
    q0 = ctl.arm.home if cfg.start_q is None else cfg.start_q
    refuse_breached_start(cfg, ctl.arm, q0)
    out = Path(args.out or Path("out") / f"{Path(args.config).stem}-{ctl.mode}-{Path(args.commands).stem}")
    log_path = out / "log.csv"
    previous = out.is_dir() and is_run_log(log_path)
    output_folder(out, "--out", RUN_FILES if previous else frozenset())
    for name in RUN_FILES:                                 # a previous run's files: never mixed with this one's
        (out / name).unlink(missing_ok=True)

    logger = TickLogger(cfg, ctl.arm, ctl.mode)
    header = [("setup", Path(cfg.path).resolve()), ("setup_sha256", sha256_of(cfg.path)),
              ("commands", Path(commands.source).resolve()),
              ("commands_sha256", sha256_of(commands.source)), ("mode", ctl.mode), ("rate_hz", repr(float(rate))),
              ("dt", repr(1.0 / rate)), ("duration_s", repr(float(duration))),
              ("start_q", " ".join(map(repr, np.asarray(q0, float).tolist()))), ("qpsafe", _version()),
              ("qp_engine", ctl.qp_engine), ("paper_engine", ctl.paper_engine)]   # replay re-runs the same ticks
    try:
        log = RunLog(log_path, header, logger.columns)
    except OSError as exc:
        raise ConfigError(f"--out {out}: cannot write {log_path.name}: {exc.strerror or exc}") from None

    caught: list[int] = []

    def on_signal(signum, frame):
        caught.append(signum)

    old = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, on_signal)
    try:
        trace = run_closed_loop(ctl, q0, commands, 1.0 / rate, args.duration,
                                on_tick=lambda k, t, q, v, qd, rec: log.add(logger.fields(t, q, v, qd, rec)),
                                stop=lambda: bool(caught))
    finally:
        log.close()
        for sig, handler in old.items():
            signal.signal(sig, handler)

    title = f"{Path(args.config).name} · {ctl.mode} mode · {Path(args.commands).name} · {rate:g} Hz"
    from .report import summarize_body

    body, pose = summarize_body(cfg, ctl.arm, trace)       # the whole arm's closest approach (issue 10)
    plot_path(out / "path.png", cfg, trace.p, trace.speed, title, body=pose)
    status = print_run_summary(cfg, trace, title, mode=ctl.mode, body=body)
    print(f"wrote {log_path} and {out / 'path.png'}")
    if caught:
        name = signal.Signals(caught[0]).name
        print(f"ended by {name} after {len(trace.t)} ticks: the summary of the ticks run, the log complete")
        return 128 + caught[0]
    return status


def print_run_summary(cfg, trace, title: str, mode: str | None = None, body=None) -> int:
    """The run's summary (per fixture, the body's closest approach per capsule and fixture, zero
    commands by cause, liveness); its exit status 0 or 1 (a capsule's breach counts in QP mode,
    which guards the whole arm; paper mode's law guards the hand point only)."""
    from .report import liveness, print_body_summary, print_summary, summarize, summarize_body

    rows = summarize(cfg, trace)
    print_summary(rows, title)
    if body is None:
        from .arm import load_arm

        body = summarize_body(cfg, load_arm(cfg.arm_file), trace)[0]
    print_body_summary(body, mode)
    live = liveness(trace)
    print(f"{len(trace.t)} ticks, {trace.t[-1] if len(trace.t) else 0.0:.2f} s; faults: {len(trace.faults)}; "
          f"zero command on {live.stopped} ticks; "
          f"joint-velocity scaling on {int(np.sum((trace.scale < 1) & ~trace.stopped))} ticks")
    print(f"held still on {live.held} of {live.moving} ticks asked to move "
          f"({100 * live.held / max(live.moving, 1):.2f} %, limit 1 %); zero command answering bad input "
          f"on {live.bad_input} ticks")
    for key, count in live.causes.items():
        print(f"  zero command ×{count}: {key}")
    if mode == "qp" and trace.solve_seconds is not None:
        late = int(np.sum(trace.solve_seconds > cfg.qp.time_budget))
        print(f"QP answers over qp.time_budget_ms ({cfg.qp.time_budget * 1e3:g} ms): {late} of {len(trace.t)} ticks "
              f"(wall time, a measurement: it never changes the answer)")
    status = 0
    if len(trace.t) and trace.stopped.all():
        first = trace.faults[0] if trace.faults else next(iter(live.causes), "")
        print(f"every tick ended in the zero command (first: {first})")
        status = 1
    if not live.ok:
        print(f"NOT LIVE: the arm held still on {live.held} of {live.moving} ticks the user asked to move "
              f"(more than 1 %)")
        status = 1
    breached = [r.name for r in rows if r.breach_ticks]
    if mode == "qp":
        breached += [f"{b.capsule} in {b.fixture}" for b in body if b.breach_ticks]
    if breached:
        print(f"BREACH of: {', '.join(breached)}")
        status = 1
    return status


def _report(args: argparse.Namespace) -> int:
    """qpsafe report LOG: the run's summary again, from its log (one cut by a kill included)."""
    from .report import read_log, sha256_of, trace_from_log

    log = read_log(Path(args.log))
    setup = Path(log.header.get("setup", ""))
    if not setup.is_file():
        raise ConfigError(f"{args.log}: the set-up {setup} named by the log is missing")
    changed = sha256_of(setup) != log.header.get("setup_sha256")
    cfg = load_config(setup)
    trace = trace_from_log(log, cfg)
    title = (f"{setup.name} · {log.header.get('mode', '?')} mode · {Path(log.header.get('commands', '?')).name} · "
             f"{float(log.header.get('rate_hz', 'nan')):g} Hz (from {args.log})")
    status = print_run_summary(cfg, trace, title, mode=log.header.get("mode"))
    if log.cut:
        print("the log ends inside a line (a kill): that partial line was dropped")
    if changed:
        print(f"WARNING: {setup} changed since the run (sha256 differs): fixtures as they are now")
    return status


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("qpsafe")
    except PackageNotFoundError:
        return "unknown"


def _bench(args: argparse.Namespace) -> int:
    from .bench import print_bench, run_bench

    print_bench(run_bench(load_config(args.config), ticks=args.ticks, seed=args.seed))
    return 0


def _prove(args: argparse.Namespace) -> int:
    from .prove import main as prove_main, proofs_folder

    try:
        args.root = proofs_folder(args.proofs)
    except ConfigError as exc:          # before any work: one line, exit 2
        print(f"qpsafe prove: {exc}", file=sys.stderr)
        return 2
    return prove_main(args)


def main(argv: list[str] | None = None) -> int:
    parser = Parser(prog="qpsafe", description=__doc__)
    sub = parser.add_subparsers(dest="cmd", required=True)

    r = sub.add_parser("run", help="closed-loop kinematic run of a command script, with summary, log and plot")
    r.add_argument("--config", required=True, help="set-up file, e.g. configs/seated.toml")
    r.add_argument("--mode", choices=MODES, help="law (default: the config's controller.mode)")
    r.add_argument("--commands", required=True, help="CSV command script (t,vx,vy,vz or t,x,y,z)")
    r.add_argument("--out", help="output folder (default out/CONFIG-MODE-COMMANDS): new, empty, or a previous "
                   "run's (its log.csv and path.png are replaced); anything else is refused")
    r.add_argument("--rate", type=positive_float, help="loop rate in Hz, 8 to 4000 (default: the config's controller.rate)")
    r.add_argument("--duration", type=positive_float, help="seconds to run (default: the script's last time)")
    r.set_defaults(fn=_run)

    b = sub.add_parser("bench", help="per-tick latency of each law, median and p99")
    b.add_argument("--config", default="configs/seated.toml")
    b.add_argument("--ticks", type=at_most(positive_int, 1_000_000), default=5000,
                   help="ticks of the trajectory, 1 to 1 000 000 (≥ 2000 for a p99)")
    b.add_argument("--seed", type=seed_int, default=0, help="seed of the trajectory, 0 to 2**32 − 1")
    b.set_defaults(fn=_bench)

    rp = sub.add_parser("report", help="the summary of a run again, from its log.csv (also one cut by a kill)")
    rp.add_argument("log", help="a run's log.csv")
    rp.set_defaults(fn=_report)

    pr = sub.add_parser("prove", help="build the Coq proofs of proofs/ and print each theorem's status")
    pr.add_argument("--clean", action="store_true", help="remove the build outputs first (clean-tree build time)")
    pr.add_argument("-v", "--verbose", action="store_true", help="also print each theorem's statement")
    pr.add_argument("--proofs", help="the proofs/ folder of a qpsafe checkout (default: this package's own "
                    "checkout's, else ./proofs); an installed wheel carries no Coq sources")
    pr.set_defaults(fn=_prove)

    from .fuzz.cli import add_parsers as add_fuzz_parsers  # fuzz, replay, fuzz-bench (issue 4)

    add_fuzz_parsers(sub)
    from .deploy.cli import add_parsers as add_deploy_parsers  # serve, sim-arm, replay-can (issue 12)

    add_deploy_parsers(sub)
    from .sim.cli import add_parsers as add_sim_parsers  # validate, calibrate, sim-bench (issue 11)

    add_sim_parsers(sub)

    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.ERROR, format="%(message)s")
    try:
        return args.fn(args)
    except ConfigError as exc:
        print(f"qpsafe: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
