"""docs/flightlog.md documents exactly the fields the records have."""

from __future__ import annotations

from pathlib import Path

from lqd_hil.flightlog.record import schema_markdown

DOC = Path(__file__).resolve().parents[2] / "docs" / "flightlog.md"


def test_schema_tables_in_docs_match_the_records() -> None:
    assert schema_markdown() in DOC.read_text(encoding="utf-8"), (
        "docs/flightlog.md is out of date: paste lqd_hil.flightlog.record.schema_markdown()"
    )
