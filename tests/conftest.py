"""Fixtures shared by every test directory."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FIRMWARE_DIR = REPO / "firmware"
FIRMWARE_BINARY = FIRMWARE_DIR / "build" / "lqd-fw"


@pytest.fixture(scope="session")
def firmware_binary() -> Path:
    """``make -C firmware`` once per session (MAVLink headers from this interpreter's pymavlink);
    the host build ``firmware/build/lqd-fw``. A failing build fails the tests that need it."""
    result = subprocess.run(
        ["make", "-C", str(FIRMWARE_DIR), f"PYTHON={sys.executable}"],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert result.returncode == 0, f"firmware build failed:\n{result.stdout}\n{result.stderr}"
    assert FIRMWARE_BINARY.is_file()
    return FIRMWARE_BINARY
