"""docs/protocol.md's message table is generated from the DBC and must agree with it."""
from __future__ import annotations

from pathlib import Path

from firmware_py.codec import load_database
from tools import gen_protocol_doc as gen

REPO = Path(__file__).resolve().parents[1]


def test_protocol_doc_agrees_with_the_dbc():
    text = gen.DOC.read_text()
    assert gen.render(text, load_database()) == text, "run: python -m tools.gen_protocol_doc"
    assert gen.main(["--check"]) == 0


def test_a_dbc_change_makes_the_check_fail(tmp_path, capsys):
    dbc = (REPO / "dbc" / "shipatt_v1.dbc").read_text()
    changed = tmp_path / "changed.dbc"
    changed.write_text(dbc.replace("SG_ PITCH : 29|16@1- (0.005,0)", "SG_ PITCH : 29|16@1- (0.01,0)"))
    assert changed.read_text() != dbc
    assert gen.main(["--check", "--dbc", str(changed)]) == 1
    assert "disagrees with the DBC" in capsys.readouterr().err
    doc = tmp_path / "protocol.md"
    doc.write_text(gen.DOC.read_text())
    assert gen.main(["--dbc", str(changed), "--doc", str(doc)]) == 0      # regenerated ...
    assert "PITCH s16 0.01 deg" in doc.read_text()
    assert gen.main(["--check", "--dbc", str(changed), "--doc", str(doc)]) == 0   # ... and agrees


def test_every_message_and_signal_is_in_the_table():
    table = gen.message_table(load_database())
    for m in load_database().messages:
        row = next(line for line in table.splitlines() if f"| {m.name} |" in line)
        for s in m.signals:
            assert s.name in row or s.name in gen.E2E_SIGNALS


def test_missing_markers_are_one_clear_error(tmp_path, capsys):
    doc = tmp_path / "p.md"
    doc.write_text("# no markers\n")
    assert gen.main(["--check", "--doc", str(doc)]) == 2
    assert "markers missing" in capsys.readouterr().err
