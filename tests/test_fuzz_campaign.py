"""Bounded campaigns in CI (issue 4 §5, §6): both modes on the shipped set-ups, the command line,
a process pool, and a Dask LocalCluster on 127.0.0.1 sharing the example database."""

import json
from pathlib import Path

import pytest

from qpsafe.cli import main
from qpsafe.fuzz.campaign import run_campaign
from qpsafe.fuzz.case import Case
from qpsafe.fuzz.replay import run_case

from .conftest import CONFIGS

SETUPS = ["seated", "lying"]


def open_qp_classes() -> frozenset[str]:
    """Breach classes of QP bugs the campaigns found that are not fixed yet: each is pinned by a
    strict-xfail case in tests/corpus (its "xfail" field says why); the CI campaign does not report
    them again, and fails on any other class. The set empties itself as the fixes land."""
    out = set()
    for p in (Path(__file__).parent / "corpus").glob("qp-*.json"):
        d = json.loads(p.read_text())
        if d.get("xfail"):
            out.add(d["breach"]["class"])
    return frozenset(out)


@pytest.mark.parametrize("setup", SETUPS)
def test_qp_campaign_finds_no_breach(setup):
    """QP mode: no breach, ever — a bounded campaign with every variation and disturbance."""
    res = run_campaign(CONFIGS / f"{setup}.toml", "qp", 25.0, seed=1, shrink_seconds=10.0, known=open_qp_classes())
    assert res.errors == []
    assert res.examples > 5 and res.ticks > 500      # the campaign ran (not a speed figure: see qpsafe fuzz-bench)
    assert res.breaches == [], json.dumps(res.breaches[:1], indent=1)[:4000]


def test_paper_campaign_cli_reports_and_replays(tmp_path, capsys):
    """Paper mode lets breaches through: exit 1, the JSON holds each shrunk case and its amount."""
    report = tmp_path / "report.json"
    rc = main(["fuzz", "--config", str(CONFIGS / "seated.toml"), "--mode", "paper", "--time", "6",
               "--shrink-seconds", "3", "--report", str(report), "--quiet"])
    assert rc == 1
    data = json.loads(report.read_text())
    assert data["breaches"] and data["ticks"] > 0
    for b in data["breaches"]:
        assert b["violation"]["amount"] > 0 and b["replays"]
        case = Case.from_json(b["case"])
        assert b["class"] in {v.key for v in run_case(case).counting("paper")}
    case_file = tmp_path / "case.json"
    case_file.write_text(json.dumps(data["breaches"][0]["case"]))
    png = tmp_path / "case.png"
    assert main(["replay", str(case_file), "--out", str(png)]) == 1
    assert png.stat().st_size > 10_000
    assert "wrote" in capsys.readouterr().out


def test_paper_campaign_lying_finds_breach():
    res = run_campaign(CONFIGS / "lying.toml", "paper", 6.0, seed=2, shrink_seconds=3.0)
    assert res.breached and all(b["replays"] for b in res.breaches)
    assert res.first_breach_seconds is not None


def test_qp_campaign_exit_status_zero(tmp_path):
    rc = main(["fuzz", "--config", str(CONFIGS / "seated.toml"), "--mode", "qp", "--time", "3",
               "--no-variations", "--quiet", "--report", str(tmp_path / "r.json")])
    assert rc == 0
    assert json.loads((tmp_path / "r.json").read_text())["breaches"] == []


def test_process_pool_campaign(tmp_path):
    res = run_campaign(CONFIGS / "lying.toml", "paper", 6.0, seed=4, workers=2, shrink_seconds=2.0,
                       db_dir=tmp_path / "db")
    assert res.workers == 2 and res.breached
    assert len(res.replayed_everywhere) >= 1
    for worker, classes in res.replayed_everywhere.items():
        assert {b["class"] for b in res.breaches} <= set(classes), worker


def test_dask_cluster_shares_the_database(tmp_path):
    """Rounds on two Dask workers; every class found replays on both, and in the next campaign."""
    from distributed import LocalCluster

    db = tmp_path / "db"
    with LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", processes=True,
                      dashboard_address=None) as cluster:
        res = run_campaign(CONFIGS / "lying.toml", "paper", 8.0, seed=5, scheduler=cluster.scheduler_address,
                           db_dir=db, shrink_seconds=2.0)
        assert res.breached and res.errors == []
        found = {b["class"] for b in res.breaches}
        assert len(res.replayed_everywhere) == 2
        for worker, classes in res.replayed_everywhere.items():
            assert worker.startswith("tcp://127.0.0.1:")
            assert found <= set(classes), worker
    # a fresh campaign on the same database replays them first, here
    again = run_campaign(CONFIGS / "lying.toml", "paper", 0.1, seed=6, db_dir=db, shrink_seconds=1.0)
    from_db = {b["class"] for b in again.breaches if b["source"] == "database"}
    assert from_db and from_db <= found | {b["class"] for b in again.breaches}


def test_bad_arguments_exit_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:          # a typed argument: refused while parsing
        main(["fuzz", "--config", str(CONFIGS / "seated.toml"), "--mode", "qp", "--time", "1",
              "--workers", "0", "--quiet"])
    assert exc.value.code == 2 and "--workers" in capsys.readouterr().err
    assert main(["fuzz", "--config", str(tmp_path / "missing.toml"), "--mode", "qp", "--time", "1", "--quiet"]) == 2
    for t in ("0", "-1", "nan"):      # a campaign that searches nothing must not pass as "no breach"
        with pytest.raises(SystemExit) as exc:
            main(["fuzz", "--config", str(CONFIGS / "seated.toml"), "--mode", "qp", "--time", t, "--quiet"])
        assert exc.value.code == 2 and "> 0" in capsys.readouterr().err
    (tmp_path / "bad.json").write_text('{"format": "something else"}')
    assert main(["replay", str(tmp_path / "bad.json")]) == 2
    assert "not a fuzz case" in capsys.readouterr().err
