"""`qpsafe bench` runs end to end (a smoke test of the command; its figures are never asserted)."""

import numpy as np

from qpsafe.bench import captured_problems, print_bench, run_bench, solver_study, trajectory
from qpsafe.cli import main

from .conftest import CONFIGS


def test_bench_command_prints_every_table(capsys):
    assert main(["bench", "--config", str(CONFIGS / "seated.toml"), "--ticks", "120"]) == 0
    out = capsys.readouterr().out
    for text in ("per-tick latency", "paper mode", "qp mode, ProxSuite", "where the QP tick's time goes",
                 "QP mode paths on this trajectory"):
        assert text in out, text


def test_solver_study_sees_the_ticks_that_called_the_solver(seated):
    qs, vs = trajectory(seated, 300, seed=3)
    probs = captured_problems(seated, qs, vs)
    assert probs, "the bench trajectory pushes into the fixtures: some ticks need the solver"
    H, g, C, u, lb, ub = probs[0]
    assert H.shape == (7, 7) and C.shape[1] == 7 and len(u) == len(C) and len(lb) == len(ub) == 7
    study = solver_study(seated, qs, vs)
    assert study["problems"] == len(probs)
    wall = study["ProxSuite, as QP mode calls it (wall)"]
    assert wall.shape == (len(probs),) and (wall > 0).all()
    err = study["__error__"]                       # ProxSuite vs daqp, the exact active-set answer
    assert err.size and np.isfinite(err).all() and err.max() < 1e-2
    print_bench({"x": np.ones(3), "__solvers__": study})
