"""The emulator's camera stream end to end: timing options and many viewers (``python -m sitl``)."""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sitl.mjpeg_client import MjpegPart, MjpegReader, http_get, open_idle_viewer

pytestmark = pytest.mark.sitl
REPO = Path(__file__).resolve().parents[2]


def _read(reader: MjpegReader, duration_s: float) -> list[MjpegPart]:
    parts: list[MjpegPart] = []
    t_end = time.monotonic() + duration_s
    for part in reader.parts():
        parts.append(part)
        if part.t_rx >= t_end:
            break
    return parts


def test_stream_repeats_renders_and_shows_the_pose_latency_earlier(sitl_factory) -> None:
    hz, latency = 12.0, 0.15
    s = sitl_factory("--camera-port", "0", "--camera-fps", "30", "--camera-render-hz", str(hz),
                     "--camera-latency-s", str(latency))
    base = f"http://127.0.0.1:{s.info['camera_port']}"
    with MjpegReader(base + "/stream.mjpg") as reader:
        _read(reader, 0.5)  # past the start
        parts = _read(reader, 3.0)
    _, _, body = http_get(base + "/truth")
    truth = json.loads(body)
    renders = {int(parts[0].headers["x-render-seq"]): parts[0]}
    for prev, part in itertools.pairwise(parts):
        seq = int(part.headers["x-render-seq"])
        if seq == int(prev.headers["x-render-seq"]):
            assert part.jpeg == prev.jpeg and part.headers == prev.headers  # a repeat
        renders.setdefault(seq, part)
    taken = sorted(float(p.headers["x-render-time-s"]) for p in renders.values())
    for part in renders.values():
        t = float(part.headers["x-render-time-s"])
        assert t * hz == pytest.approx(round(t * hz), abs=1e-4)  # on the 1/12 s grid
        assert float(part.headers["x-pose-time-s"]) == pytest.approx(t - latency, abs=0.0051)
    assert all(b - a >= 1 / hz - 1e-4 for a, b in itertools.pairwise(taken))
    # pictures follow simulation time (here the wall clock), the stream runs at its own rate:
    # never more pictures than render_hz allows, and a picture served about fps / render_hz
    # times (a loaded machine serves fewer frames than asked, so use the rate it served)
    span = parts[-1].t_rx - parts[0].t_rx
    served_fps = (len(parts) - 1) / span
    assert len(renders) <= hz * span + 2
    assert len(renders) >= 0.5 * min(hz, served_fps) * span
    assert len(renders) / len(parts) <= min(1.0, hz / served_fps) + 0.1
    # /truth: the timing, and the pose of each recent render by its number
    assert truth["camera"]["latency_s"] == latency and truth["camera"]["render_hz"] == hz
    listed = {f["seq"]: f for f in truth["camera"]["frames"]}
    recent = [seq for seq in renders if seq in listed]
    assert recent
    for seq in recent:
        assert listed[seq]["pose_t_s"] == pytest.approx(
            float(renders[seq].headers["x-pose-time-s"]), abs=1e-6)
    assert truth["t_s"] - max(f["pose_t_s"] for f in listed.values()) >= latency - 1e-6


def test_viewers_that_never_read_do_not_starve_a_reading_client(sitl_factory) -> None:
    """The hostile case: 200 viewers request the stream and never read it. Beyond the bound they
    get 503; the rest are dropped; the client that reads keeps its frame rate (before: one frame,
    then its read timed out)."""
    s = sitl_factory("--camera-port", "0", "--camera-fps", "25")
    url = f"http://127.0.0.1:{s.info['camera_port']}/stream.mjpg"
    idle = []
    try:
        with MjpegReader(url) as reader:
            assert reader.status == 200
            alone = _read(reader, 2.0)  # the rate this machine serves one client now
            idle = [open_idle_viewer(url) for _ in range(200)]
            parts = _read(reader, 4.0)
        gaps = [b.t_rx - a.t_rx for a, b in itertools.pairwise(parts)]
        assert len(parts) / 4.0 >= 0.6 * len(alone) / 2.0 and max(gaps) < 1.0
        refused = 0
        for sock in idle:
            sock.settimeout(0.0)
            with contextlib.suppress(OSError):
                refused += sock.recv(64, 0).startswith(b"HTTP/1.0 503")
        assert refused >= 200 - 16  # the default bound: 16 streams at once
    finally:
        for sock in idle:
            sock.close()


@pytest.mark.parametrize("bad", [["--camera-latency-s", "-1"], ["--camera-max-streams", "0"]])
def test_bad_camera_options_are_usage_errors(bad: list[str]) -> None:
    proc = subprocess.run([sys.executable, "-m", "sitl", "--tcp-port", "0", "--camera-port", "0",
                           *bad], capture_output=True, timeout=60, check=False, cwd=REPO,
                          env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert proc.returncode == 2
    assert b"usage" in proc.stderr and b"camera" in proc.stderr
