"""``qpsafe fuzz``, ``qpsafe replay`` and ``qpsafe fuzz-bench`` (registered by qpsafe.cli)."""

from __future__ import annotations

import argparse
import json
import threading
import time
from pathlib import Path

from ..cli import at_most, output_file, positive_float, positive_int, seed_int
from ..config import MODES
from ..errors import ConfigError
from .case import Bounds

MAX_CASE_BYTES = 64 << 20     # a case or report file read by qpsafe replay


def add_parsers(sub) -> None:
    f = sub.add_parser("fuzz", help="adversarial campaign: search for command sequences that breach a fixture")
    f.add_argument("--config", required=True, help="set-up file, e.g. configs/seated.toml")
    f.add_argument("--mode", choices=MODES, required=True, help="the mode under test")
    f.add_argument("--time", type=at_most(positive_float, 7 * 86400), required=True,
                   help="seconds of search, at most a week (rounds in flight then finish)")
    f.add_argument("--seed", type=seed_int, default=0, help="seed of the first round (default 0)")
    f.add_argument("--db", help="Hypothesis example database directory, replayed first and grown")
    f.add_argument("--report", help="write the JSON report here")
    f.add_argument("--workers", type=at_most(positive_int, 1024), default=1,
                   help="processes on this machine (or Dask tasks in flight), 1 to 1024")
    f.add_argument("--scheduler", help="Dask distributed scheduler, tcp://host:port")
    f.add_argument("--shrink-seconds", type=at_most(positive_float, 3600), default=20.0,
                   help="bound on shrinking per round, at most 3600 s")
    f.add_argument("--no-variations", action="store_true", help="only the set-up as given (no extra boxes)")
    f.add_argument("--quiet", action="store_true", help="no progress display")
    d = Bounds()
    f.add_argument("--rate-min", type=float, default=d.rate_min, help=f"lowest tick rate, Hz (default {d.rate_min:g})")
    f.add_argument("--rate-max", type=float, default=d.rate_max, help=f"highest tick rate, Hz (default {d.rate_max:g})")
    f.add_argument("--jitter", type=float, default=d.jitter, help=f"relative dt jitter, known to the controller (default {d.jitter:g})")
    f.add_argument("--tracking", type=float, default=d.tracking, help=f"relative tracking lag per joint (default {d.tracking:g})")
    f.add_argument("--noise", type=float, default=d.noise, help=f"percept noise per joint, rad (default {d.noise:g})")
    f.add_argument("--hold-error", type=float, default=d.hold_error,
                   help=f"relative error of the true hold time, unknown to the controller (default {d.hold_error:g})")
    f.set_defaults(fn=_fuzz)

    r = sub.add_parser("replay", help="re-run a fuzz case (or every case of a fuzz report) and draw it")
    r.add_argument("case", help="CASE.json, a report written by qpsafe fuzz --report, or a run's log.csv "
                   "(re-run tick by tick and compared bit for bit)")
    r.add_argument("--out", help="PNG path for one case, folder for a report (default out/replay-NAME)")
    r.set_defaults(fn=_replay)

    b = sub.add_parser("fuzz-bench", help="closed-loop ticks per second per core, and time to first breach")
    b.add_argument("--configs", nargs="+", default=["configs/seated.toml", "configs/lying.toml"])
    b.add_argument("--ticks", type=at_most(positive_int, 1_000_000), default=3000,
                   help="ticks per throughput measurement, 1 to 1 000 000")
    b.add_argument("--budget", type=at_most(positive_float, 86400), default=60.0,
                   help="seconds allowed to find a first paper-mode breach, at most a day")
    b.add_argument("--seeds", type=at_most(positive_int, 100), default=3,
                   help="fresh campaigns per config for the time to first breach, 1 to 100")
    b.set_defaults(fn=_bench)


def _need_fuzz_extra() -> None:
    from ..errors import ConfigError

    try:
        import hypothesis  # noqa: F401
    except ImportError:
        raise ConfigError("qpsafe fuzz and fuzz-bench need Hypothesis: install the fuzz extra, "
                          "pip install -e '.[fuzz]'") from None


def _fuzz(args: argparse.Namespace) -> int:
    _need_fuzz_extra()
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from .campaign import run_campaign, write_report
    from .machine import STATS

    from ..config import RATE_MAX, RATE_MIN, load_config

    bounds = Bounds(args.rate_min, args.rate_max, args.jitter, args.hold_error, args.tracking, args.noise)
    if not (RATE_MIN <= bounds.rate_min <= bounds.rate_max <= RATE_MAX and 0 <= bounds.jitter < 1
            and 0 <= bounds.hold_error < 1 and 0 <= bounds.tracking <= 1 and 0 <= bounds.noise <= 0.1):
        raise ConfigError(f"bounds out of range (rates {RATE_MIN:g} to {RATE_MAX:g} Hz, jitter and hold error "
                          f"in [0, 1), tracking in [0, 1], noise in [0, 0.1] rad): {bounds}")
    load_config(args.config)                         # the set-up, before any work
    if args.report:
        output_file(args.report, "--report")
    if args.db and Path(args.db).exists() and not Path(args.db).is_dir():
        raise ConfigError(f"--db {args.db}: exists and is not a folder")
    if args.scheduler:
        check_scheduler(args.scheduler)
    console = Console(width=140)
    prog = Progress(TextColumn("[bold]{task.description}"), BarColumn(), TimeElapsedColumn(),
                    TextColumn("{task.fields[info]}"), console=console, disable=args.quiet)
    with prog:
        task = prog.add_task(f"fuzz {Path(args.config).name} · {args.mode}", total=args.time, info="starting")

        state = {"classes": 0, "examples": 0, "ticks": 0, "done": False}
        t0 = time.perf_counter()

        def show():
            ex, tk = state["examples"], state["ticks"]
            if args.workers == 1 and not args.scheduler:   # rounds run here: live counters
                ex, tk = max(ex, STATS.examples - e0), max(tk, STATS.ticks - k0)
            prog.update(task, completed=min(time.perf_counter() - t0, args.time),
                        info=f"{ex} examples · {tk} ticks · {state['classes']} breach classes")

        def progress(res, elapsed):
            state.update(classes=len(res.breaches), examples=res.examples, ticks=res.ticks)
            show()

        def ticker():
            while not state["done"]:
                show()
                time.sleep(0.5)

        e0, k0 = STATS.examples, STATS.ticks
        threading.Thread(target=ticker, daemon=True).start()
        try:
            res = run_campaign(args.config, args.mode, args.time, seed=args.seed, db_dir=args.db,
                               workers=args.workers, scheduler=args.scheduler, shrink_seconds=args.shrink_seconds,
                               bounds=bounds,
                               variations=not args.no_variations, on_progress=progress)
        finally:
            state["done"] = True
    print_result(console, res)
    if args.report:
        write_report(args.report, res)
        console.print(f"wrote {args.report}")
    return 1 if res.breached else 0


def print_result(console, res) -> None:
    from rich.table import Table

    rate = f"{res.ticks / res.worker_seconds:.0f}" if res.worker_seconds else "—"
    console.print(f"{res.config} · {res.mode} mode: {res.examples} examples, {res.ticks} ticks in {res.rounds} "
                  f"rounds on {res.workers} worker(s), {res.wall_seconds:.1f} s ({rate} ticks/s per worker)")
    if res.least_body:
        console.print("least body clearance at a tick's end (a proven lower bound): " + ", ".join(
            f"{cap} {1000 * c:.1f} mm" for cap, c in sorted(res.least_body.items(), key=lambda kv: kv[1])))
    for e in res.errors:
        console.print(f"[red]error:[/red] {e}")
    if not res.breaches:
        console.print("[green]no breach found[/green]")
        return
    from .replay import describe, violation_from_json

    t = Table(title=f"breaches ({res.mode} mode), one minimal case per class")
    for col in ("finding", "segments", "found at (s)", "replays"):
        t.add_column(col)
    for b in res.breaches:
        t.add_row(describe(violation_from_json(b["violation"])), str(len(b["case"]["segments"])),
                  f"{b['found_at_seconds']:.1f}", "yes" if b.get("replays") else "[red]NO[/red]")
    console.print(t)


def check_scheduler(address: str, timeout: float = 2.0) -> None:
    """Fail fast (ConfigError) when nothing listens at a tcp://host:port scheduler address."""
    import socket

    host, _, port = address.removeprefix("tcp://").rpartition(":")
    if not address.startswith("tcp://") or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"--scheduler must be tcp://HOST:PORT, got {address!r}")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as exc:
        raise ConfigError(f"--scheduler {address}: cannot connect within {timeout:g} s: "
                          f"{exc.strerror or exc}") from None


def _read_json(path: Path):
    from ..config import read_capped

    text = read_capped(path, MAX_CASE_BYTES)
    try:
        return json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        raise ConfigError(f"{path}: not JSON: {exc}") from None


def _replay(args: argparse.Namespace) -> int:
    from rich.console import Console

    from ..report import is_run_log
    from .case import Case
    from .replay import check_case, describe, draw_case, finding, run_case

    console = Console(width=140)
    path = Path(args.case)
    if is_run_log(path):
        return _replay_log(args, path, console)
    raw = _read_json(path)
    if isinstance(raw, dict) and "breaches" in raw:   # a campaign report: every case in it
        found = raw["breaches"]
        if not isinstance(found, list) or not all(isinstance(b, dict) and isinstance(b.get("case"), dict) for b in found):
            raise ConfigError(f"{path}: breaches: must be a list of objects each with a \"case\" (a fuzz report)")
        cases = []
        for i, b in enumerate(found):
            try:
                cases.append((f"{path.stem}-{i}-{str(b.get('class', 'case')).replace('/', '-')}", Case.from_json(b["case"])))
            except ConfigError as exc:
                raise ConfigError(f"{path}: breaches[{i}]: {exc}") from None
        folder = Path(args.out or Path("out") / f"replay-{path.stem}")
        if folder.exists() and not folder.is_dir():
            raise ConfigError(f"--out {folder}: exists and is not a folder")
        pngs = [output_file(folder / f"{name}.png", "--out") for name, _ in cases]
    else:
        try:
            cases = [(path.stem, Case.from_json(raw))]
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from None
        pngs = [output_file(Path(args.out) if args.out else Path("out") / f"replay-{path.stem}.png", "--out")]
    for name, case in cases:                          # every case's set-up and start, before any run
        try:
            check_case(case)
        except ConfigError as exc:
            raise ConfigError(f"{path}: {name}: {exc}") from None
    status = 0
    for (name, case), png in zip(cases, pngs):
        out = run_case(case)
        mine = out.counting(case.mode)
        first = finding(mine)
        title = f"{name} · {case.mode} mode · {out.ticks} ticks · " + (describe(first) if first else "no breach")
        draw_case(case, out, png, title)
        console.print(title)
        for v in mine[:10]:
            console.print(f"  tick {v.tick} (t = {v.t:.3f} s, τ = {v.tau:.3f}): {v.key}: {v.point or '-'} / {v.what} "
                          f"by {v.amount:.4g}")
        if len(mine) > 10:
            console.print(f"  … {len(mine) - 10} more violations")
        console.print(f"wrote {png}")
        status = max(status, 1 if mine else 0)
    return status


def _replay_log(args: argparse.Namespace, path: Path, console) -> int:
    """A run's log: re-run every logged tick (its q and v_des, the header's set-up, mode and dt) and
    compare the joint command with the logged one bit for bit. Exit 0 identical, 1 on a difference."""
    from ..loop import replay_log
    from ..report import read_log

    if args.out:
        raise ConfigError("--out: a run log's replay draws nothing (it compares commands)")
    log = read_log(path)
    res = replay_log(log, path)
    cut = " (its last line was cut by a kill: dropped)" if log.cut else ""
    if res.first_difference is None:
        console.print(f"{path}: {res.ticks} ticks replayed{cut}: every joint command identical to the log, bit for bit")
        return 0
    console.print(f"{path}: tick {res.first_difference} of {res.ticks} differs{cut}: {res.detail}")
    return 1


def _bench(args: argparse.Namespace) -> int:
    _need_fuzz_extra()
    from .bench import print_bench, run_bench

    print_bench(run_bench(args.configs, ticks=args.ticks, budget=args.budget, seeds=args.seeds))
    return 0
