"""The committed corpus of counterexamples (tests/corpus/*.json), run as plain tests.

* A paper-mode case is a documented breach of the literal law (docs/fuzzing.md): it must still
  happen, with the same class, on the same tick, by the same amount.
* The same case with every segment run in QP mode, on today's set-up file, must breach nothing
  (QP mode closes it).
* A QP-mode case is a regression test of a QP bug the campaigns found: on today's set-up file
  (a fix may be a shipped setting) it must breach nothing. A case whose fix has not landed
  carries ``"xfail"`` (the reason) and is a strict xfail: the day it passes, drop the field.

The checker watches the whole arm (qpsafe.fuzz.invariants: every capsule against every keep-out,
the hand inside the workspace). A case found before it did may start with a capsule already in a
box: its file names those pairs (``"body_at_start"``, checked here to be exactly the pairs the
start leaves breached), and each such pair is held to its start clearance (never deeper).
Each case runs once per mode: the tick paths come with the run (Outcome.paths).
"""

import dataclasses
import json
from pathlib import Path

import pytest

from qpsafe.fuzz.case import Case
from qpsafe.fuzz.replay import run_case

CORPUS = sorted((Path(__file__).parent / "corpus").glob("*.json"))
PAPER = [p for p in CORPUS if json.loads(p.read_text())["mode"] == "paper"]
QP = [p for p in CORPUS if json.loads(p.read_text())["mode"] == "qp"]


def _param(path: Path):
    reason = json.loads(path.read_text()).get("xfail")
    marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
    return pytest.param(path, id=path.stem, marks=marks)


def in_qp_mode(case: Case) -> Case:
    segs = tuple(dataclasses.replace(s, mode="qp") for s in case.segments)
    return dataclasses.replace(case, mode="qp", segments=segs, breach=None)


def test_corpus_is_not_empty():
    assert len(PAPER) >= 5


def _body_at_start(path: Path, out) -> None:
    named = sorted(tuple(p) for p in json.loads(path.read_text()).get("body_at_start", []))
    assert sorted((c, f) for c, f, _ in out.body_at_start) == named, out.body_at_start


@pytest.mark.parametrize("path", PAPER, ids=[p.stem for p in PAPER])
def test_paper_breach_still_happens(path):
    case = Case.load(path)
    expected = case.breach
    assert expected is not None
    out = run_case(case)
    _body_at_start(path, out)
    found = [v for v in out.counting("paper") if v.key == expected["class"]
             and v.point == expected["point"] and v.what == expected["what"]]
    assert found, f"{path.name}: the documented {expected['class']} breach no longer happens"
    v = found[0]
    assert v.tick == expected["tick"]
    assert v.amount == pytest.approx(expected["amount"], rel=1e-6, abs=1e-9)


@pytest.mark.parametrize("path", PAPER, ids=[p.stem for p in PAPER])
def test_paper_breach_is_closed_in_qp_mode(path):
    case = in_qp_mode(Case.load(path)).with_current_config()
    out = run_case(case)
    _body_at_start(path, out)
    assert out.counting("qp") == [], [v.to_json() for v in out.violations[:3]]
    # and closed by a live filter, not by one that refuses to move: most ticks are commands —
    # unless the case names the known liveness gap it shows (then it must still be that gap, so
    # that a fix is noticed and the note removed)
    paths = out.paths
    assert len(paths) == out.ticks
    stuck = json.loads(path.read_text()).get("expect_stop_in_qp")
    if stuck:
        assert set(paths) == {"stop"}, (paths[:5], stuck)
    else:
        assert paths.count("stop") < 0.5 * len(paths), (paths.count("stop"), len(paths))


if QP:  # (no QP-mode counterexample has been found so far: then there is nothing to run)
    @pytest.mark.parametrize("path", [_param(p) for p in QP])
    def test_qp_regression_case_is_safe(path):
        case = Case.load(path)
        assert case.breach is not None   # what it once breached, and by how much
        out = run_case(case.with_current_config())
        _body_at_start(path, out)
        assert out.counting("qp") == [], [v.to_json() for v in out.violations[:3]]
        # safe by moving, unless the case says why holding still is the answer there
        paths = out.paths
        expect_stop = json.loads(path.read_text()).get("expect_stop")
        assert (set(paths) == {"stop"}) == bool(expect_stop), (paths[:5], expect_stop)


def test_a_case_finds_its_shipped_set_up_without_a_checkout(tmp_path, monkeypatch):
    """A corpus case names its set-up relative to the checkout (configs/seated.toml); where there is no
    checkout (an installed wheel), the shipped set-up of that name is the one used."""
    from qpsafe.data import CONFIGS
    from qpsafe.fuzz import case as case_mod
    monkeypatch.setattr(case_mod, "ROOT", tmp_path)          # no configs/ under this "checkout"
    where = case_mod.located("configs/seated.toml")
    assert where.is_file() and where.resolve() == (CONFIGS / "seated.toml").resolve()
    assert case_mod.located("configs/none.toml") == tmp_path / "configs" / "none.toml"   # unknown: as named
