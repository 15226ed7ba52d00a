"""The Coq proofs of proofs/ build, contain no Admitted/admit/Axiom, and every main theorem's
``Print Assumptions`` lists only the standard axioms of Coq's real numbers."""

import re

import pytest

from qpsafe import prove
from qpsafe.prove import PROOFS, STANDARD_AXIOMS, THEOREMS


def test_every_v_file_is_in_the_build():
    listed = {p.name for p in prove.sources()}
    on_disk = {p.name for p in PROOFS.glob("*.v")}
    assert on_disk == listed


@pytest.mark.parametrize("path", sorted(PROOFS.glob("*.v")), ids=lambda p: p.name)
def test_no_admitted_admit_or_axiom(path):
    assert prove.forbidden_uses(path.read_text()) == []


def test_the_scan_finds_what_it_forbids():
    assert prove.forbidden_uses("Lemma a : True. Admitted.") == ["Admitted"]
    assert prove.forbidden_uses("Lemma a : 1 = 1. Proof. admit. Qed.") == ["admit"]
    assert prove.forbidden_uses("Axiom x : False.") == ["Axiom"]
    assert prove.forbidden_uses("Parameter p : nat.") == ["Parameter"]
    # comments (nested too) do not count, code after them does
    assert prove.forbidden_uses("(* Admitted (* Axiom *) admit *) Lemma a : True. Proof. exact I. Qed.") == []
    assert prove.forbidden_uses("(* a (* b *) c *) Admitted.") == ["Admitted"]


def test_theorem_list_names_theorems_of_the_sources():
    for t in THEOREMS:
        text = (PROOFS / f"{t.module}.v").read_text()
        assert re.search(rf"^(Theorem|Lemma|Corollary) {t.name}\b", text, re.M), t


def test_parse_assumptions_reads_both_answers_and_flags_foreign_axioms():
    out = ("Closed under the global context\n"
           "Axioms:\nClassical_Prop.classic : forall P : Prop, P \\/ ~ P\n"
           "ClassicalDedekindReals.sig_forall_dec\n  : forall P : nat -> Prop,\n    P 0\n"
           "Axioms:\nMy.cheat : False\n")
    blocks = prove.parse_assumptions(out)
    assert blocks == [set(), {"Classical_Prop.classic", "ClassicalDedekindReals.sig_forall_dec"}, {"My.cheat"}]
    assert prove.status_of(blocks[1])[0] and not prove.status_of(blocks[2])[0]


@pytest.fixture(scope="module")
def assumptions():
    prove.build()
    return prove.assumptions()


def test_whitelist_is_the_standard_real_number_axioms():
    assert STANDARD_AXIOMS == {
        "ClassicalDedekindReals.sig_not_dec",
        "ClassicalDedekindReals.sig_forall_dec",
        "FunctionalExtensionality.functional_extensionality_dep",
        "Classical_Prop.classic",
    }


@pytest.mark.parametrize("t", THEOREMS, ids=lambda t: f"{t.module}.{t.name}")
def test_print_assumptions_only_standard_axioms(assumptions, t):
    axioms = assumptions[f"{t.module}.{t.name}"]
    assert axioms <= STANDARD_AXIOMS, axioms - STANDARD_AXIOMS


def test_qpsafe_prove_command(capsys, monkeypatch, tmp_path):
    """`qpsafe prove --clean -v` on a copy of proofs/ (a clean build must not disturb the tree)."""
    import shutil

    from qpsafe.cli import main

    copy = tmp_path / "proofs"
    copy.mkdir()
    for f in [PROOFS / "_CoqProject", *PROOFS.glob("*.v")]:
        shutil.copy(f, copy / f.name)
    monkeypatch.setattr(prove, "PROOFS", copy)
    monkeypatch.setenv("COLUMNS", "300")   # rich: a table wide enough for whole names
    rc = main(["prove", "--clean", "-v"])
    out = capsys.readouterr().out
    assert rc == 0
    assert f"{len(THEOREMS)} theorems, all proved" in out and "clean build" in out
    assert sorted(p.stem for p in copy.glob("*.vo")) == sorted(p.stem for p in copy.glob("*.v"))
    for t in THEOREMS:
        assert t.name in out and t.statement[:40] in out


def test_qpsafe_prove_without_coq_says_how_to_get_it(capsys, monkeypatch):
    from qpsafe.cli import main

    monkeypatch.setattr(prove.shutil, "which", lambda tool: None)
    assert main(["prove"]) == 1
    assert "make proofs" in capsys.readouterr().out


# The end-to-end theorem's hypotheses (proofs/Loop.v, Section DecisionTree), each named in
# docs/safety-case.md with what discharges it or how it is measured.
LOOP_HYPOTHESES = ["gamma_pos", "linearisation", "gradient_error", "tracking", "percept", "budget",
                   "dt_rule", "recovery_dt", "clamp", "tick"]


def test_the_end_to_end_theorem_has_exactly_the_named_hypotheses():
    text = (PROOFS / "Loop.v").read_text()
    section = text[text.index("Section DecisionTree."):text.index("End DecisionTree.")]
    assert re.findall(r"^Hypothesis (\w+)", section, re.M) == LOOP_HYPOTHESES
    case = (PROOFS.parent / "docs" / "safety-case.md").read_text()
    for name in LOOP_HYPOTHESES:
        assert f"`{name}`" in case, name
    names = {t.name for t in THEOREMS if t.module == "Loop"}
    assert {"decision_tree_closed_loop", "decision_tree_never_crosses", "proven_branch_row"} <= names


def test_recoverys_weak_tick_ask_is_in_the_theorem_list():
    """Progress.v's theorems for recovery's weak-tick ask (QPMode._recovery step 3, ask_scale) are
    built and their assumptions checked with the others."""
    names = {t.name for t in THEOREMS if t.module == "Progress"}
    assert {"weak_ask_progress", "weak_ask_met", "decision_tree_ask_progress", "ask_loss_met",
            "ask_scale_meets_ask", "ask_climb_mono", "ask_scale_best", "decision_tree_progress",
            "switching_ask_decision_tree", "switching_ask_met"} <= names
    body = {t.name for t in THEOREMS if t.module == "Body"}
    assert {"body_closed_loop", "body_never_crosses", "body_ask_closed_loop", "body_ask_met"} <= body
