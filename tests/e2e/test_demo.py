"""The README's first command: ``lqd-hil demo`` docks the emulated rover and writes its outputs."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from lqd_hil.flightlog.reader import FlightLog

pytestmark = pytest.mark.sitl

REPO = Path(__file__).resolve().parents[2]


def test_demo_docks_and_writes_the_log_and_plots(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run([sys.executable, "-m", "lqd_hil.cli", "demo", "--out", str(out)],
                          capture_output=True, timeout=120, env=env, cwd=tmp_path)
    stdout, stderr = proc.stdout.decode(), proc.stderr.decode()
    assert proc.returncode == 0, stdout[-2000:] + stderr[-2000:]
    last = stdout.strip().splitlines()[-1]
    assert last.startswith("RESULT DOCKED reason=none"), last
    assert "WARNING" not in stderr, stderr[-2000:]  # the emulated autopilot is set up as recommended
    for name in ("flight.mcap", "flight.tlog", "trajectory.png", "overview.png"):
        f = out / name
        assert f.exists() and f.stat().st_size > 1000, name
    log = FlightLog.open(out / "flight.mcap")
    phases = [t.phase for t in log.ticks]
    assert "APPROACH" in phases and phases[-1] == "DOCKED"
    assert log.result is not None and (log.result.code, log.result.reason) == ("DOCKED", "none")
