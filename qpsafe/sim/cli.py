"""``qpsafe validate``, ``qpsafe calibrate`` and ``qpsafe sim-bench`` (registered by qpsafe.cli)."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

from ..config import MODES


def _positive(text: str) -> float:
    from ..cli import positive_float

    return positive_float(text)


def add_parsers(sub) -> None:
    v = sub.add_parser("validate", help="the paper's three series and a teleoperation series on the simulated MPL: percepts against truth")
    v.add_argument("--config", required=True, help="set-up file, e.g. configs/seated.toml")
    v.add_argument("--mode", choices=MODES, required=True)
    v.add_argument("--series", nargs="+", help="command scripts (default: the paper's three series and series4_teleop)")
    v.add_argument("--out", help="output folder (default out/validate-CONFIG-MODE)")
    v.add_argument("--duration", type=_positive, help="seconds of each series (default: the whole script)")
    who = v.add_mutually_exclusive_group()
    who.add_argument("--arm", help="the arm file the controller believes, e.g. one written by qpsafe calibrate "
                                   "(the simulated MPL keeps the set-up's, the true arm); default: calibrate first")
    who.add_argument("--uncalibrated", action="store_true",
                     help="skip the calibration: the controller believes the set-up's arm file, as the paper's MPL did")
    v.add_argument("--quiet", action="store_true", help="no progress display")
    v.set_defaults(fn=_validate)

    c = sub.add_parser("calibrate", help="joint offsets from tracked frames (least squares), or --sim: measure, fit, update")
    src = c.add_mutually_exclusive_group(required=True)
    src.add_argument("--data", help="CSV: t, q1..qn (percepts, rad), endpoint_x/y/z [, elbow_*, wrist_*] (m, frame 0)")
    src.add_argument("--sim", action="store_true", help="automated loop on the simulated MPL with its calibration offsets")
    c.add_argument("--arm", help="arm file the percepts belong to (default: the set-up's, else the MPL's)")
    c.add_argument("--config", default="seated", help="set-up for --sim (its [sim]/[sensors]; default seated)")
    c.add_argument("--out", help="write the calibrated arm file here")
    c.add_argument("--lengths", action="store_true", help="also fit the arm file's named lengths")
    c.add_argument("--threshold", type=_positive, default=0.002, help="--sim: stop when the endpoint RMS is below (m)")
    c.add_argument("--poses", type=int, default=60, help="--sim: poses measured per round")
    c.add_argument("--seed", type=int, default=0, help="--sim: pose and marker-noise seed")
    c.set_defaults(fn=_calibrate)

    b = sub.add_parser("sim-bench", help="the simulated MPL's speed against real time: plant alone and closed loop")
    b.add_argument("--config", default="seated")
    b.add_argument("--mode", choices=MODES, default="paper")
    b.add_argument("--seconds", type=_positive, default=10.0, help="simulated seconds per measurement")
    b.set_defaults(fn=_bench)


def _validate(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
    from rich.table import Table

    from ..arm import load_arm
    from ..cli import refuse_breached_start
    from ..config import load_config
    from ..errors import ConfigError
    from ..loop import load_commands
    from .plant import Plant
    from .report import render
    from .validate import SERIES, calibration_summary, run_details, run_series, summary_document

    cfg = load_config(args.config)
    scripts = [load_commands(s) for s in (args.series or SERIES)]   # every script read before any work
    true_arm = load_arm(cfg.arm_file)
    refuse_breached_start(cfg, true_arm, true_arm.home if cfg.start_q is None else cfg.start_q)
    if args.arm:
        if load_arm(args.arm).nq != true_arm.nq:
            raise ConfigError(f"{args.arm}: not the set-up's arm (joint count)")
    out = Path(args.out or Path("out") / f"validate-{cfg.path.stem}-{args.mode}")
    logging.getLogger("qpsafe").setLevel(logging.CRITICAL)          # faults are counted in the summary
    console = Console(width=140, stderr=True)
    calibration = None
    if not (args.arm or args.uncalibrated):     # the protocol's first step: qpsafe calibrate --sim's loop
        from . import calibrate as cal

        res = cal.calibrate_sim(cfg)
        out.mkdir(parents=True, exist_ok=True)
        args.arm = str(out / "calibrated_arm.toml")
        cal.write_calibrated_arm(cfg.arm_file, Path(args.arm), res)
        calibration = calibration_summary(cfg, res)
    runs = []
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total} ticks"),
                  TimeElapsedColumn(), console=console, disable=args.quiet) as prog:
        for cmds in scripts:
            name = Path(cmds.source).stem
            task = prog.add_task(name, total=None)
            plant = Plant(cfg)
            runs.append(run_series(cfg, args.mode, cmds, plant=plant, duration=args.duration, series=name,
                                   controller_arm=args.arm,
                                   progress=lambda k, n, task=task: prog.update(task, completed=k, total=n)))
    out.mkdir(parents=True, exist_ok=True)
    doc = summary_document(cfg, args.mode, runs, calibration)
    (out / "summary.json").write_text(json.dumps(doc, indent=2) + "\n")
    note = (f"Plant: MuJoCo at {1 / plant.sim.timestep:g} Hz, fusion at {plant.sensor_params.fusion_rate:g} Hz, "
            f"controller at {cfg.controller.rate:g} Hz; backlash {', '.join(f'{x:.2g}' for x in plant.sim.backlash * 57.29577951308232)}°; "
            f"calibration offsets {', '.join(f'{x:.2g}' for x in plant.sensor_params.calibration * 57.29577951308232)}° "
            f"(true − percept, unknown to the controller); the controller's arm file: "
            f"{Path(args.arm).name if args.arm else 'the set-up' + chr(39) + 's'}"
            f"{' (calibrated first by the automated loop of qpsafe calibrate --sim)' if calibration else ''}; "
            f"[sensing] grows QP mode's guarded elements: {'no' if cfg.sensing is None else 'yes'}.")
    (out / "report.html").write_text(render(cfg, args.mode, runs, note))
    t = Table(title=f"{cfg.path.name} · {args.mode} mode · simulated MPL")
    for col in ("series", "ticks", "truth breaches", "percept breaches", "closest by truth (cm)",
                "closest by percepts (cm)", "endpoint error (cm)", "max (cm)", "× real time (wall / CPU)"):
        t.add_column(col, justify="right")
    for r in runs:
        s = r.summary
        ct = min(s["truth_min_clearance_m"].items(), key=lambda kv: kv[1])
        cp = min(s["percept_min_clearance_m"].items(), key=lambda kv: kv[1])
        e = s["endpoint_error_m"]
        t.add_row(r.series, str(s["ticks"]), ("[red]" if s["truth_breaches"] else "") + str(s["truth_breaches"]),
                  str(s["percept_breaches"]), f"{100 * ct[1]:.2f} ({ct[0]})", f"{100 * cp[1]:.2f} ({cp[0]})",
                  f"{100 * e['mean']:.2f} ± {100 * e['std']:.2f}", f"{100 * e['max']:.2f}",
                  f"{run_details(r)['real_time_factor']:.1f} / {run_details(r)['real_time_factor_cpu']:.1f}")
    Console(width=160).print(t)
    if calibration:
        c, ok = calibration, calibration["within_sensing"]
        print(f"calibrated first: endpoint RMS {1000 * c['rms_before_m']:.1f} → {1000 * c['rms_after_m']:.2f} mm, "
              f"worst offset error {c['worst_offset_error_deg']:.3f}°"
              + ("" if ok is None else f" ({'within' if ok else 'NOT within'} [sensing] calibration_deg)"))
    budgets = [r.summary["budget"] for r in runs if "budget" in r.summary]
    if budgets:                      # QP mode: the end-to-end theorem's physical hypotheses, as met
        worst = max(b["worst_m"] for b in budgets)
        near = [b["near_ticks_within_budget"] for b in budgets if b["near_ticks_within_budget"] is not None]
        print(f"error budget γ·margin = {1000 * budgets[0]['gamma_margin_m']:.2f} mm per tick: met on "
              f"{100 * min(b['ticks_within_budget'] for b in budgets):.0f}–{100 * max(b['ticks_within_budget'] for b in budgets):.0f} % "
              f"of ticks" + (f" ({100 * min(near):.0f}–{100 * max(near):.0f} % of those near a fixture)" if near else "")
              + f"; worst tick {1000 * worst:.1f} mm (summary.json budget, docs/validation.md)")
    print(f"wrote {out / 'summary.json'} and {out / 'report.html'}")
    breached = [r.series for r in runs if r.summary["truth_breaches"]]
    if breached:
        print(f"TRUTH BREACH in: {', '.join(breached)}")
        return 1
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    from ..arm import load_arm
    from ..config import load_config
    from ..errors import ConfigError
    from . import calibrate as cal

    if args.sim:
        cfg = load_config(args.config)
        if args.poses < 8:
            raise ConfigError("--poses must be ≥ 8")
        res = cal.calibrate_sim(cfg, threshold=args.threshold, poses=args.poses, seed=args.seed)
        arm_file = Path(args.arm) if args.arm else cfg.arm_file
    else:
        arm_file = Path(args.arm) if args.arm else load_config(args.config).arm_file
        arm = load_arm(arm_file)
        data = cal.read_tracking_csv(Path(args.data), arm.nq)
        res = cal.fit(arm_file, data, lengths=args.lengths)
    if args.out:
        cal.write_calibrated_arm(arm_file, Path(args.out), res)
    json.dump(res.report(), sys.stdout, indent=2)
    print()
    return 0


def _bench(args: argparse.Namespace) -> int:
    import numpy as np

    from ..config import load_config
    from ..loop import load_commands
    from .plant import Plant
    from .validate import run_series

    cfg = load_config(args.config)
    logging.getLogger("qpsafe").setLevel(logging.CRITICAL)
    plant = Plant(cfg)
    q0 = plant.arm.home if cfg.start_q is None else cfg.start_q
    plant.reset(q0)
    dt = 1.0 / cfg.controller.rate
    steps = int(round(args.seconds / dt))
    rng = np.random.default_rng(0)
    cmds = rng.uniform(-0.3, 0.3, (steps, plant.arm.nq))
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(steps):
        plant.step(cmds[k] * (1 if (k // 25) % 2 else -1), dt)
    plant_wall, plant_cpu = time.perf_counter() - t0, time.process_time() - c0
    r = run_series(cfg, args.mode, load_commands("series3_circumvent"), plant=Plant(cfg), duration=args.seconds)
    print(f"plant alone ({1 / plant.sim.timestep:g} Hz MuJoCo, {plant.sensor_params.fusion_rate:g} Hz sensors, "
          f"{cfg.controller.rate:g} Hz commands): {args.seconds / plant_wall:.1f}× real time by the wall clock, "
          f"{args.seconds / plant_cpu:.1f}× by this process's CPU time")
    print(f"closed loop, {args.mode} mode, series3_circumvent: {r.t[-1] / r.wall:.1f}× real time by the wall clock, "
          f"{r.t[-1] / r.cpu:.1f}× by CPU time (target ≥ 20×; the wall clock counts other load on the machine)")
    return 0
