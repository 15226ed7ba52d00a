"""`qpsafe replay`: its input is checked key by key, and it describes a finding exactly as the fuzz
table does, from one function (issue 9, items 5 and 8)."""

import io
import json
import types

import pytest

from qpsafe.cli import main
from qpsafe.errors import ConfigError
from qpsafe.fuzz.case import Case
from qpsafe.fuzz.invariants import Violation
from qpsafe.fuzz.replay import describe, finding, run_case, violation_from_json

from .conftest import ROOT

CASE = ROOT / "tests" / "corpus" / "paper-seated-50hz-keepout-pushed.json"


def v(kind, amount, tick, point="wrist", what="torso"):
    return Violation(kind, what, point, amount, tick, 0.02 * tick, 1.0, "paper", "pushed")


def test_finding_is_the_deepest_fixture_breach_of_the_first_violating_tick():
    found = [v("joint-velocity", 5.0, 3, "", "joint1"), v("keepout", 0.004, 3, what="head"),
             v("keepout", 0.039, 3), v("keepout", 0.5, 4)]
    assert finding(found) is found[2]                     # not the first listed, not a later tick
    assert finding([found[0]]) is found[0]                # no fixture breach there: the other kind
    assert finding([]) is None
    assert describe(found[2]) == "keepout/pushed: wrist in torso by 39.00 mm at tick 3 (paper mode)"


def test_the_campaign_names_its_breach_with_the_same_function():
    import qpsafe.fuzz.machine as machine
    import qpsafe.fuzz.replay as replay

    assert machine.finding is replay.finding


def test_the_fuzz_table_and_replay_print_the_same_description(tmp_path, capsys):
    from rich.console import Console

    from qpsafe.fuzz.cli import print_result

    case = Case.load(CASE)
    first = finding(run_case(case).counting(case.mode))
    entry = {"class": first.key, "violation": first.to_json(), "case": case.to_json(), "found_at_seconds": 1.0,
             "replays": True}
    res = types.SimpleNamespace(config="seated", mode="paper", examples=1, ticks=36, rounds=1, workers=1,
                                wall_seconds=1.0, worker_seconds=1.0, errors=[], breaches=[entry], least_body={})
    console = Console(width=200, record=True, file=io.StringIO())
    print_result(console, res)
    table = console.export_text()
    text = describe(violation_from_json(entry["violation"]))
    assert text in table
    report = tmp_path / "report.json"
    report.write_text(json.dumps({"breaches": [entry]}))
    assert main(["replay", str(report), "--out", str(tmp_path / "pngs")]) == 1
    assert text in capsys.readouterr().out.splitlines()[0]


@pytest.mark.parametrize("change, match", [
    (lambda d: d.pop("segments"), "segments: missing"),
    (lambda d: d.update(segments=[]), "non-empty list"),
    (lambda d: d["segments"][0].update(ticks=0), "ticks: must be a whole number"),
    (lambda d: d["segments"][0].update(ticks=True), "ticks: must be a whole number"),
    (lambda d: d["segments"][0].update(rate="fast"), "rate: must be a number"),
    (lambda d: d["segments"][0].update(rate=1e9), "outside the case's bounds"),
    (lambda d: d["segments"][0].update(v=[1, 2]), "list of 3 numbers"),
    (lambda d: d["segments"][0].update(colour="red"), "colour: unknown key"),
    (lambda d: d.update(bounds={"rate_min": "x"}), "bounds.rate_min: must be a number"),
    (lambda d: d.update(bounds=[1]), "bounds: must be an object"),
    (lambda d: d.update(extra_keepouts=[["b", [0, 0], [1, 1, 1]]]), "list of 3 numbers"),
    (lambda d: d.update(config_toml=5), "config_toml: must be a string"),
    (lambda d: d.update(format="other/1"), "not a fuzz case"),
])
def test_case_json_is_checked_key_by_key(change, match):
    d = json.loads(CASE.read_text())
    change(d)
    with pytest.raises(ConfigError, match=match):
        Case.from_json(d)


def test_the_corpus_still_loads():
    for path in sorted((ROOT / "tests" / "corpus").rglob("*.json")):
        assert Case.load(path).segments
