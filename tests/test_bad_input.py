"""Every bad input of issue 9 item 5: one line on stderr, exit 2, no traceback, before any work."""

import json

import pytest

from qpsafe.cli import main

from .conftest import CONFIGS, ROOT

SEATED = CONFIGS / "seated.toml"
SERIES1 = CONFIGS / "commands" / "series1_boundary.csv"
CASE = ROOT / "tests" / "corpus" / "paper-seated-50hz-keepout-pushed.json"


def _case(tmp, change):
    d = json.loads(CASE.read_text())
    change(d)
    p = tmp / "case.json"
    p.write_text(json.dumps(d))
    return str(p)


def _file(tmp, name, data):
    p = tmp / name
    if isinstance(data, bytes):
        p.write_bytes(data)
    else:
        p.write_text(data)
    return str(p)


def _setup(tmp, old, new):
    text = SEATED.read_text()
    assert old in text
    return _file(tmp, "setup.toml", text.replace(old, new, 1))


def _blocked(tmp):
    """A path whose folder cannot be created (its parent is a file): unwritable, also for root."""
    (tmp / "afile").write_text("x")
    return str(tmp / "afile" / "sub" / "out")


def run(*extra, config=str(SEATED), commands=str(SERIES1)):
    return ["run", "--config", config, "--commands", commands, *extra]


CASES = {
    "run --duration 1e9": lambda t: run("--duration", "1e9", "--out", str(t / "o")),
    "run --duration 1e300": lambda t: run("--duration", "1e300", "--out", str(t / "o")),
    "run --rate 1e12": lambda t: run("--rate", "1e12", "--out", str(t / "o")),
    "script t = 1e308": lambda t: run("--out", str(t / "o"),
                                      commands=_file(t, "c.csv", "t,vx,vy,vz\n0,0,0,0\n1e308,0,0,0\n")),
    "run --out a file": lambda t: run("--out", _file(t, "ofile", "x")),
    "run --out unwritable": lambda t: run("--out", _blocked(t)),
    "fuzz --report unwritable": lambda t: ["fuzz", "--config", str(SEATED), "--mode", "paper", "--time", "1",
                                           "--report", _blocked(t), "--quiet"],
    "fuzz --scheduler closed port": lambda t: ["fuzz", "--config", str(SEATED), "--mode", "paper", "--time", "1",
                                               "--scheduler", "tcp://127.0.0.1:1", "--quiet"],
    "replay --out unwritable": lambda t: ["replay", str(CASE), "--out", _blocked(t)],
    "bench --ticks 0": lambda t: ["bench", "--ticks", "0"],
    "bench --ticks -5": lambda t: ["bench", "--ticks", "-5"],
    "bench --seed -1": lambda t: ["bench", "--seed", "-1"],
    "replay []": lambda t: ["replay", _file(t, "a.json", "[]")],
    "replay breaches 5": lambda t: ["replay", _file(t, "b.json", '{"breaches": 5}')],
    "replay binary": lambda t: ["replay", _file(t, "c.json", bytes(range(256)))],
    "replay no q0": lambda t: ["replay", _case(t, lambda d: d.pop("q0"))],
    "replay unknown key": lambda t: ["replay", _case(t, lambda d: d.update(surprise=1))],
    "replay q0 of 2": lambda t: ["replay", _case(t, lambda d: d.update(q0=[0.1, 0.2]))],
    "replay mode foo": lambda t: ["replay", _case(t, lambda d: d.update(mode="foo"))],
    "replay segment mode foo": lambda t: ["replay", _case(t, lambda d: d["segments"][0].update(mode="foo"))],
    "replay q0 huge": lambda t: ["replay", _case(t, lambda d: d.update(q0=[10**400] * 7))],
    "setup 400-digit integer": lambda t: run("--out", str(t / "o"),
                                             config=_setup(t, "damping = 0.005", "damping = 1" + "0" * 400)),
    "setup 5000-deep tables": lambda t: run("--out", str(t / "o"), config=_file(
        t, "deep.toml", SEATED.read_text() + "\nx = " + "{a = " * 5000 + "1" + "}" * 5000 + "\n")),
    "setup /dev/zero": lambda t: run("--out", str(t / "o"), config="/dev/zero"),
    "setup max_iterations 10**400": lambda t: run("--out", str(t / "o"), config=_setup(
        t, "max_iterations = 50", "max_iterations = 1" + "0" * 400)),
    "setup 600000 keep-outs": lambda t: run("--out", str(t / "o"), config=_file(
        t, "many.toml", SEATED.read_text() + "".join(
            f'[[keepout]]\nname = "k{i}"\nmin = [0.5, 0.2, 0.2]\nmax = [0.55, 0.25, 0.24]\n' for i in range(600_000)))),
    "setup max_joint_velocity 1e308": lambda t: run("--out", str(t / "o"), config=_setup(
        t, "max_joint_velocity = 120.0", "max_joint_velocity = 1e308")),
    "setup paper mode 1 Hz": lambda t: run("--out", str(t / "o"), config=_setup(t, "rate = 50.0", "rate = 1.0")),
    "replay deep JSON": lambda t: ["replay", _file(t, "d.json", "[" * 100_000 + "]" * 100_000)],
    "replay huge file": lambda t: ["replay", "/dev/zero"],
    "run --commands /dev/zero": lambda t: run("--out", str(t / "o"), commands="/dev/zero"),
    "run --duration inf": lambda t: run("--duration", "inf", "--out", str(t / "o")),
    "bench --ticks 10**9": lambda t: ["bench", "--ticks", "1000000000"],
    "fuzz --workers 10**6": lambda t: ["fuzz", "--config", str(SEATED), "--mode", "paper", "--time", "1",
                                       "--workers", "1000000", "--quiet"],
    "fuzz --time 1e308": lambda t: ["fuzz", "--config", str(SEATED), "--mode", "paper", "--time", "1e308", "--quiet"],
    "fuzz --rate-min 1": lambda t: ["fuzz", "--config", str(SEATED), "--mode", "paper", "--time", "1",
                                    "--rate-min", "1", "--quiet"],
    "fuzz-bench --ticks 0": lambda t: ["fuzz-bench", "--ticks", "0"],
    "fuzz-bench --budget -1": lambda t: ["fuzz-bench", "--budget", "-1"],
}


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_is_one_line_on_stderr_and_exit_2(tmp_path, capsys, name):
    argv = CASES[name](tmp_path)
    capsys.readouterr()
    try:
        rc = main(argv)
    except SystemExit as exc:          # argparse
        rc = exc.code
    out, err = capsys.readouterr()
    assert rc == 2, (name, out[-500:], err)
    assert "Traceback" not in err and err.count("\n") == 1 and err.strip(), err
    assert not (tmp_path / "o" / "log.csv").exists()          # before any work
    assert "ticks" not in out                                  # no run summary, no campaign line


@pytest.mark.parametrize("kw", [dict(ticks=0), dict(ticks=-5), dict(ticks=2.5), dict(seed=-1)])
def test_run_bench_refuses_bad_counts_in_the_api(seated, kw):
    from qpsafe.bench import run_bench

    with pytest.raises(ValueError, match="ticks|seed"):
        run_bench(seated, **kw)
