"""Fixtures of the flight-log tests."""

from __future__ import annotations

from pathlib import Path

import pytest
from flightlog_helpers import WrittenLog, write_run


@pytest.fixture
def written_log(tmp_path: Path) -> WrittenLog:
    return write_run(tmp_path / "run.mcap", 120, seed=7)
