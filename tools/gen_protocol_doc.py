"""Write docs/protocol.md's message table from the DBC (between the GENERATED markers).

``python -m tools.gen_protocol_doc`` rewrites the table; ``--check`` only compares and exits 1
when the document and the DBC disagree (tests/test_protocol_doc.py runs it), so the table can
never drift from dbc/shipatt_v1.dbc.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "protocol.md"
BEGIN = "<!-- BEGIN GENERATED: message table (python -m tools.gen_protocol_doc; do not edit by hand) -->"
END = "<!-- END GENERATED: message table -->"
E2E_SIGNALS = ("E2E_CRC", "E2E_COUNTER")


def _signal(sig) -> str:
    text = f"{sig.name} {'s' if sig.is_signed else 'u'}{sig.length}"
    if sig.scale != 1:
        text += f" {sig.scale:g}"
    if sig.unit:
        text += f" {sig.unit}"
    return text


def message_table(db) -> str:
    first = min(s.start for m in db.messages for s in m.signals if s.name not in E2E_SIGNALS)
    rows = [f"| id | message | cycle ms | data set | E2E_DataID | data signals (bits {first}..63) |",
            "|---|---|---|---|---|---|"]
    for m in sorted(db.messages, key=lambda m: m.frame_id):
        attrs = m.dbc.attributes
        data = ", ".join(_signal(s) for s in m.signals if s.name not in E2E_SIGNALS)
        rows.append(f"| 0x{m.frame_id:03x} | {m.name} | {m.cycle_time} | {attrs['DataSet'].value} | "
                    f"0x{int(attrs['E2E_DataID'].value):02x} | {data} |")
    return "\n".join(rows)


def render(doc_text: str, db) -> str:
    """``doc_text`` with the generated section replaced (ValueError without the markers)."""
    try:
        head, rest = doc_text.split(BEGIN + "\n", 1)
        _, tail = rest.split(END, 1)
    except ValueError:
        raise ValueError(f"markers missing: {BEGIN!r} ... {END!r}") from None
    return f"{head}{BEGIN}\n{message_table(db)}\n{END}{tail}"


def main(argv: list[str] | None = None) -> int:
    from firmware_py.codec import load_database

    ap = argparse.ArgumentParser(prog="python -m tools.gen_protocol_doc", description=__doc__)
    ap.add_argument("--dbc", default=None, help="DBC file (default: dbc/shipatt_v1.dbc)")
    ap.add_argument("--doc", default=str(DOC), help="document to update (default docs/protocol.md)")
    ap.add_argument("--check", action="store_true", help="do not write; exit 1 when out of date")
    args = ap.parse_args(argv)
    doc = Path(args.doc)
    try:
        text = doc.read_text()
        new = render(text, load_database(args.dbc))
    except (OSError, ValueError) as exc:
        print(f"gen_protocol_doc: {doc}: {exc}", file=sys.stderr)
        return 2
    if args.check:
        if new != text:
            print(f"gen_protocol_doc: {doc} disagrees with the DBC: run python -m tools.gen_protocol_doc",
                  file=sys.stderr)
            return 1
        return 0
    if new != text:
        doc.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
