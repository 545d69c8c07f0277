"""``lqd-hil demo --live``: a WebSocket client, connected as the Foxglove app is, sees the docking
as it happens: every tick the flight log holds, the phases up to DOCKED, the events, camera
frames with the detection drawn."""

from __future__ import annotations

import os
import queue
import re
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from live_client import LiveClient

from lqd_hil.flightlog.channels import TOPIC_EVENTS, TOPIC_IMAGE, TOPIC_TICK
from lqd_hil.flightlog.reader import FlightLog

pytestmark = pytest.mark.sitl

REPO = Path(__file__).resolve().parents[2]


def test_demo_live_streams_the_docking_while_it_happens(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    err_path = tmp_path / "stderr.txt"
    with err_path.open("w") as err:  # a file: a full stderr pipe would block the demo
        proc = subprocess.Popen([sys.executable, "-m", "lqd_hil.cli", "demo", "--out", str(out),
                                 "--live", "0"], stdout=subprocess.PIPE, stderr=err,
                                env=env, cwd=tmp_path, text=True)
    lines: queue.Queue[str] = queue.Queue()
    reader = threading.Thread(target=lambda: [lines.put(ln) for ln in proc.stdout or ()],
                              daemon=True)
    reader.start()
    stdout: list[str] = []
    try:
        url = None
        while url is None:  # the URL is printed before the emulator starts
            line = lines.get(timeout=60)
            stdout.append(line)
            m = re.match(r"live view: (ws://127\.0\.0\.1:\d+) ", line)
            url = m.group(1) if m else None
        with LiveClient(url, timeout_s=10.0) as client:
            client.subscribe()
            client.collect()
            proc.wait(timeout=120)
        reader.join(timeout=10)  # the rest of the output
        while not lines.empty():
            stdout.append(lines.get())
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        reader.join(timeout=10)
        if proc.stdout is not None:
            proc.stdout.close()
    stderr = err_path.read_text()
    assert proc.returncode == 0, "".join(stdout)[-2000:] + stderr[-2000:]
    assert stdout[-1].startswith("RESULT DOCKED reason=none"), stdout[-1]
    summary = [ln for ln in stdout if ln.startswith("live view: published")]
    assert len(summary) == 1 and re.match(
        r"live view: published \d+ ticks, \d+ events, \d+ frames; dropped none$",
        summary[0].strip()), stdout
    log = FlightLog.open(out / "flight.mcap")
    ticks = [r.json() for r in client.received[TOPIC_TICK]]
    assert [t["seq"] for t in ticks] == [t.seq for t in log.ticks]  # every tick, as logged
    assert [t["phase"] for t in ticks] == [t.phase for t in log.ticks]
    assert ticks[-1]["phase"] == "DOCKED" and "APPROACH" in {t["phase"] for t in ticks}
    reasons = [e.json()["reason"] for e in client.received[TOPIC_EVENTS]]
    assert "target_acquired" in reasons and "message_rates" in reasons
    # 5 frames/s at most over a docking of tens of seconds
    n_frames = len(client.received[TOPIC_IMAGE])
    assert 20 <= n_frames <= 5 * (log.ticks[-1].t_s + 1.0), n_frames
