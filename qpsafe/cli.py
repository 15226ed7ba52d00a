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


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (np.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return v


def _run(args: argparse.Namespace) -> int:
    from .loop import load_commands, run_closed_loop
    from .report import plot_path, print_summary, summarize, write_log

    cfg = load_config(args.config)
    commands = load_commands(args.commands)
    ctl = SafetyController(cfg, mode=args.mode)
    rate = cfg.controller.rate if args.rate is None else args.rate
    q0 = ctl.arm.home if cfg.start_q is None else cfg.start_q
    if q0.shape != (ctl.arm.nq,):
        raise ConfigError(f"{cfg.path}: start.q_deg has {q0.size} values, the arm {ctl.arm.nq} joints")
    if not ctl.arm.within_limits(q0):
        raise ConfigError(f"{cfg.path}: start.q_deg is outside the arm's joint limits")
    trace = run_closed_loop(ctl, q0, commands, 1.0 / rate, args.duration)
    out = Path(args.out or Path("out") / f"{Path(args.config).stem}-{ctl.mode}-{Path(args.commands).stem}")
    out.mkdir(parents=True, exist_ok=True)
    write_log(out / "log.csv", cfg, trace)
    title = f"{Path(args.config).name} · {ctl.mode} mode · {Path(args.commands).name} · {rate:g} Hz"
    plot_path(out / "path.png", cfg, trace.p, trace.speed, title)
    rows = summarize(cfg, trace)
    print_summary(rows, title)
    print(f"{len(trace.t)} ticks, {trace.t[-1]:.2f} s; faults: {len(trace.faults)}; "
          f"zero command on {int(trace.stopped.sum())} ticks; "
          f"joint-velocity scaling on {int(np.sum((trace.scale < 1) & ~trace.stopped))} ticks")
    print(f"wrote {out / 'log.csv'} and {out / 'path.png'}")
    if trace.stopped.all():
        print(f"every tick ended in the zero command (first: {trace.faults[0]})")
        return 1
    breached = [r.name for r in rows if r.breach_ticks]
    if breached:
        print(f"BREACH of: {', '.join(breached)}")
        return 1
    return 0


def _bench(args: argparse.Namespace) -> int:
    from .bench import print_bench, run_bench

    print_bench(run_bench(load_config(args.config), ticks=args.ticks, seed=args.seed))
    return 0


def _prove(args: argparse.Namespace) -> int:
    from .prove import main as prove_main

    return prove_main(args)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="qpsafe", description=__doc__)
    sub = parser.add_subparsers(dest="cmd", required=True)

    r = sub.add_parser("run", help="closed-loop kinematic run of a command script, with summary, log and plot")
    r.add_argument("--config", required=True, help="set-up file, e.g. configs/seated.toml")
    r.add_argument("--mode", choices=MODES, help="law (default: the config's controller.mode)")
    r.add_argument("--commands", required=True, help="CSV command script (t,vx,vy,vz or t,x,y,z)")
    r.add_argument("--out", help="output folder (default out/CONFIG-MODE-COMMANDS)")
    r.add_argument("--rate", type=positive_float, help="loop rate in Hz (default: the config's controller.rate)")
    r.add_argument("--duration", type=positive_float, help="seconds to run (default: the script's last time)")
    r.set_defaults(fn=_run)

    b = sub.add_parser("bench", help="per-tick latency of each law, median and p99")
    b.add_argument("--config", default="configs/seated.toml")
    b.add_argument("--ticks", type=int, default=5000, help="ticks of the trajectory (≥ 2000 for a p99)")
    b.add_argument("--seed", type=int, default=0)
    b.set_defaults(fn=_bench)

    pr = sub.add_parser("prove", help="build the Coq proofs of proofs/ and print each theorem's status")
    pr.add_argument("--clean", action="store_true", help="remove the build outputs first (clean-tree build time)")
    pr.add_argument("-v", "--verbose", action="store_true", help="also print each theorem's statement")
    pr.set_defaults(fn=_prove)

    from .fuzz.cli import add_parsers as add_fuzz_parsers  # fuzz, replay, fuzz-bench (issue 4)

    add_fuzz_parsers(sub)
    from .deploy.cli import add_parsers as add_deploy_parsers  # serve, sim-arm, replay-can (issue 12)

    add_deploy_parsers(sub)

    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.ERROR, format="%(message)s")
    try:
        return args.fn(args)
    except ConfigError as exc:
        print(f"qpsafe: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
