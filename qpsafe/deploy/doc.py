"""The message table of docs/deploy.md, generated from the DBC (``python -m qpsafe.deploy.doc --write FILE``).

tests/test_deploy_docs.py checks that the table in docs/deploy.md is the one this prints.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from .protocol import Protocol

BEGIN, END = "<!-- dbc-table:begin (python -m qpsafe.deploy.doc --write docs/deploy.md) -->", "<!-- dbc-table:end -->"


def _groups(signals):
    """Consecutive signals Name1..NameN of one type and stride become one row."""
    out, i = [], 0
    while i < len(signals):
        s = signals[i]
        m = re.fullmatch(r"([A-Za-z]+)(\d+)", s.name)
        j = i + 1
        if m:
            while (j < len(signals) and (mj := re.fullmatch(r"([A-Za-z]+)(\d+)", signals[j].name))
                   and mj.group(1) == m.group(1) and int(mj.group(2)) == int(m.group(2)) + (j - i)
                   and signals[j].length == s.length and signals[j].start == s.start + (j - i) * s.length):
                j += 1
        out.append(signals[i:j])
        i = j
    return out


def message_table(protocol: Protocol | None = None) -> str:
    p = protocol or Protocol()
    rows = ["| message | ID | bytes | from → to | signal | start bit, bits | type | unit | values |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for m in sorted(p.db.messages, key=lambda m: m.frame_id):
        first = True
        for g in _groups(m.signals):
            s = g[0]
            name = s.name if len(g) == 1 else f"{s.name} … {g[-1].name}"
            bits = f"{s.start}, {s.length}" if len(g) == 1 else f"{s.start} + {s.length}·k, {s.length}"
            kind = "float32" if s.is_float else f"uint{s.length}"
            values = ", ".join(f"{int(k)} {v}" for k, v in s.choices.items()) if s.choices else ""
            head = (f"{m.name} | 0x{m.frame_id:03X} | {m.length} | {', '.join(m.senders)} → "
                    f"{', '.join(sorted(set(r for x in m.signals for r in x.receivers)))}") if first else " |  |  | "
            rows.append(f"| {head} | {name} | {bits} | {kind} | {s.unit or ''} | {values} |")
            first = False
    return "\n".join(rows) + "\n"


def section(protocol: Protocol | None = None) -> str:
    return f"{BEGIN}\n{message_table(protocol)}{END}"


def current_section(text: str) -> str | None:
    a, b = text.find(BEGIN), text.find(END)
    return None if a < 0 or b < a else text[a:b + len(END)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--write", metavar="FILE", help="replace the table between the markers in FILE")
    args = ap.parse_args(argv)
    if not args.write:
        print(message_table(), end="")
        return 0
    path = Path(args.write)
    text = path.read_text()
    old = current_section(text)
    if old is None:
        print(f"{path}: no table markers", file=sys.stderr)
        return 2
    path.write_text(text.replace(old, section()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
