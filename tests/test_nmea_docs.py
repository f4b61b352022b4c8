"""docs/nmea.md's character budget table is what the code computes (one place for the figures)."""
from __future__ import annotations

import re
from pathlib import Path

from firmware_py import nmea0183 as N

DOC = Path(__file__).resolve().parents[1] / "docs" / "nmea.md"
LABELS = {"HDT+THS+ROT+PASHR (default)": N.DEFAULT_SENTENCES, "all six": tuple(N.SENTENCES)}


def test_budget_table_matches_the_code():
    text = DOC.read_text()
    table = text.split("<!-- budget-table -->")[1].split("<!-- /budget-table -->")[0]
    rows = [r for r in table.strip().splitlines()[2:]]
    assert len(rows) >= len(N.SENTENCES) + 3
    bauds = [int(b) for b in re.findall(r"(\d+) baud", table.strip().splitlines()[0])]
    assert bauds == [4800, 9600, 38400]
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        names = LABELS.get(cells[0]) or tuple(cells[0].split("+"))
        rates = dict.fromkeys(names, 10.0)
        assert int(cells[1]) == sum(N.SENTENCES[n].max_length for n in names), row
        for cell, baud in zip(cells[2:], bauds):
            refused = N.budget_error(rates, baud) is not None
            assert cell == f"{100 * N.line_load(rates, baud):.0f} %" + (" (refused)" if refused else ""), row
