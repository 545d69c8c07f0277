"""docs/troubleshooting.md is keyed by messages: every ``### `...` `` heading must occur in the
runtime's code (``lqd_hil``) or in what the emulator says as the autopilot (``sitl``, which
prints ArduPilot Rover's own texts), so an entry cannot outlive its message."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PAGE = REPO / "docs" / "troubleshooting.md"


def _sources() -> str:
    return "\n".join(p.read_text() for top in ("lqd_hil", "sitl") for p in (REPO / top).rglob("*.py"))


def test_every_heading_is_a_message_of_the_code() -> None:
    keys = re.findall(r"^### `([^`]+)`\s*$", PAGE.read_text(), re.M)
    assert len(keys) >= 30, keys
    code = _sources()
    missing = [k for k in keys if k not in code]
    assert not missing, f"troubleshooting headings the code never prints: {missing}"


def test_every_heading_is_a_message() -> None:
    """No heading of another form (a message in backticks is the key)."""
    headings = re.findall(r"^### (.*)$", PAGE.read_text(), re.M)
    assert all(re.fullmatch(r"`[^`]+`", h.strip()) for h in headings), headings
