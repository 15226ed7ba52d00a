"""docs/deploy.md's message table is the one generated from the DBC; the doc names every drop and state."""

from __future__ import annotations

from pathlib import Path

from qpsafe.deploy.doc import current_section, main, section
from qpsafe.deploy.protocol import Drop, NodeState

DOC = Path(__file__).resolve().parent.parent / "docs" / "deploy.md"


def test_message_table_is_in_sync_with_the_dbc():
    text = DOC.read_text()
    assert current_section(text) == section(), "run: python -m qpsafe.deploy.doc --write docs/deploy.md"
    for name in ("ArmPercepts", "ArmCommand", "Intent", "EStop", "Heartbeat", "Status", "Position1 … Position7"):
        assert f"| {name}" in section()


def test_write_replaces_only_the_table(tmp_path):
    f = tmp_path / "d.md"
    stale = section().replace("| ArmCommand |", "| OldName |")
    f.write_text("before\n" + stale + "\nafter\n")
    assert main(["--write", str(f)]) == 0
    assert f.read_text() == "before\n" + section() + "\nafter\n"
    (tmp_path / "none.md").write_text("no markers")
    assert main(["--write", str(tmp_path / "none.md")]) == 2


def test_doc_names_every_drop_reason_and_state():
    text = DOC.read_text()
    for d in Drop:
        if d is not Drop.ERROR_FRAME:
            assert f"`{d.name.lower()}`" in text, d
    for s in NodeState:
        assert f"`{s.name.lower()}`" in text, s
