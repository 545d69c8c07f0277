"""``lqd-sitl --follow``: our camera on an external autopilot's pose.

Our own emulator plays the external vehicle (it serves LOCAL_POSITION_NED and ATTITUDE over TCP
to several clients); the follow camera connects to it as one client while the test drives the
vehicle through GUIDED turns as another. Every checked frame is measured with lqd_hil's pylon
detector (code the renderer does not share) and compared with the bearing that the emulator's own
record of its true pose, at the times of the messages the frame was rendered from, gives.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from sitl_harness import REPO, Client, Sitl
from waiting import wait_for

from lqd_hil.vision import CameraModel, PylonDetector, VisionConfig
from sitl.firmware import stop_process

pytestmark = pytest.mark.sitl

START = (1.0, -2.0, math.radians(30.0))  # north, east, yaw of the emulated vehicle
AHEAD_M, LEFT_M = 5.0, 0.8
GUIDED = 15


def _get(url: str) -> bytes:
    with urllib.request.urlopen(url, timeout=5.0) as r:
        return bytes(r.read())


@pytest.fixture
def follow_camera(tmp_path: Path) -> Iterator[Callable[[str], tuple[str, Path, Callable[[], int]]]]:
    procs: list[subprocess.Popen[bytes]] = []

    def start(vehicle_url: str) -> tuple[str, Path, Callable[[], int]]:
        ready, truth, err = (tmp_path / n for n in ("follow-ready.json", "follow-truth.json",
                                                   "follow-stderr.txt"))
        cmd = [sys.executable, "-m", "sitl", "--follow", vehicle_url, "--camera-port", "0",
               "--pylon-ahead", str(AHEAD_M), "--pylon-left", str(LEFT_M),
               "--ready-file", str(ready), "--record", str(truth), "--log-level", "WARNING"]
        with open(err, "wb") as errf:
            proc = subprocess.Popen(cmd, cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)),
                                    stdout=subprocess.DEVNULL, stderr=errf)
        procs.append(proc)

        def _ready() -> bool:
            if proc.poll() is not None:
                raise AssertionError(f"follow camera exited: {err.read_text()}")
            return ready.exists()

        wait_for(_ready, 20.0, "the follow camera's ready file")
        port = json.loads(ready.read_text())["camera_port"]
        return f"http://127.0.0.1:{port}", truth, lambda: stop_process(proc, 10.0)

    yield start
    for p in procs:
        stop_process(p, 5.0)


def _pose_at(track: list[dict[str, Any]], t_s: float, key: str) -> float:
    ts = np.array([s["t_s"] for s in track])
    vals = np.array([s[key] for s in track])
    if key == "yaw_ned_rad":
        vals = np.unwrap(vals)
    return float(np.interp(t_s, ts, vals))


def test_follow_camera_renders_the_external_vehicles_pose(
        sitl_factory: Callable[..., Sitl], client_factory: Callable[..., Client],
        follow_camera: Callable[[str], tuple[str, Path, Callable[[], int]]]) -> None:
    vehicle = sitl_factory("--prearm-delay", "0", "--ekf-delay", "0", "--no-noise",
                           "--tuning", "tuned", "--start-north", str(START[0]),
                           "--start-east", str(START[1]),
                           "--start-yaw-deg", str(math.degrees(START[2])))
    base, truth_path, stop_follow = follow_camera(vehicle.tcp)
    wait_for(lambda: json.loads(_get(base + "/truth")).get("pose_received"), 20.0,
             "the follow camera's first pose")

    driver = client_factory(vehicle.tcp)
    driver.heartbeat()
    driver.wait_heartbeat()
    assert driver.set_mode(GUIDED) == 0
    assert driver.arm() == 0
    detector = PylonDetector(VisionConfig(), CameraModel.default())
    checks: list[tuple[dict[str, Any], float]] = []
    # Turn left, right, left at 0.25 m/s: the pylon sweeps across the image.
    plan = [(-0.2, 1.5), (0.2, 3.0), (-0.2, 1.5)]
    t_plan = time.monotonic()
    next_check = t_plan
    for yaw_rate, seconds in plan:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            driver.turn_rate_thrust(yaw_rate, 0.125)
            driver.heartbeat()
            driver.drain(0.1)
            if time.monotonic() >= next_check:
                next_check += 0.4
                before = json.loads(_get(base + "/truth"))
                jpeg = _get(base + "/frame.jpg")
                after = json.loads(_get(base + "/truth"))
                if before["render_id"] != after["render_id"]:
                    continue  # a new render between the requests: pair unknown
                img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
                det = detector.detect(img)
                assert det.detected, before
                checks.append((before, det.bearing_rad))
    driver.turn_rate_thrust(0.0, 0.0)
    assert stop_follow() == 0
    record = vehicle.record()["track"]
    assert len(checks) >= 8

    # The pylon stands where the options put it relative to the vehicle's first pose.
    doc = json.loads(truth_path.read_text())
    assert doc["format"] == "lqd-sitl-follow/1" and doc["target_system"] == 1
    first = doc["first_pose"]
    assert (first["north_m"], first["east_m"]) == pytest.approx(START[:2], abs=1e-4)
    assert first["yaw_ned_rad"] == pytest.approx(START[2], abs=1e-5)
    c, s = math.cos(START[2]), math.sin(START[2])
    pylon = (START[0] + AHEAD_M * c + LEFT_M * s, START[1] + AHEAD_M * s - LEFT_M * c)
    assert (doc["pylon_north_m"], doc["pylon_east_m"]) == pytest.approx(pylon, abs=1e-4)

    # Each checked frame shows the pylon where the vehicle's true pose at the messages' times
    # projects it, and /truth says the same.
    bearings = []
    for tr, measured in checks:
        n = _pose_at(record, tr["pos_time_boot_ms"] / 1e3, "north_m")
        e = _pose_at(record, tr["pos_time_boot_ms"] / 1e3, "east_m")
        yaw = _pose_at(record, tr["att_time_boot_ms"] / 1e3, "yaw_ned_rad")
        assert (tr["north_m"], tr["east_m"]) == pytest.approx((n, e), abs=0.01)
        expected = math.remainder(yaw - math.atan2(pylon[1] - e, pylon[0] - n), 2 * math.pi)
        assert tr["bearing_rad"] == pytest.approx(expected, abs=math.radians(0.05))
        assert math.degrees(abs(measured - expected)) < 0.3, (tr, measured, expected)
        bearings.append(expected)
    assert math.degrees(max(bearings) - min(bearings)) > 8.0  # the vehicle did turn

    # LOCAL_POSITION_NED and ATTITUDE came at the requested 20 Hz, not the default 4 / 10 Hz.
    assert doc["interval_requests"] >= 1 and doc["interval_denied"] == 0
    track = doc["track"]
    span_s = (track[-1]["t_mono_s"] - track[0]["t_mono_s"])
    assert doc["positions"] >= 15 * span_s and doc["attitudes"] >= 15 * span_s
    assert [t["render_id"] for t in track] == list(range(1, len(track) + 1))
    assert all(t["render_ms"] > 0 for t in track)


@pytest.mark.parametrize("argv", [["--no-camera"], ["--pylon-ahead", "0.1", "--pylon-left", "0"],
                                  ["--follow-rate-hz", "100"]])
def test_follow_usage_errors(argv: list[str]) -> None:
    from sitl import cli

    with pytest.raises(SystemExit) as exc:
        cli.main(["--follow", "tcp:127.0.0.1:9", *argv])
    assert exc.value.code == 2


def test_follow_mode_does_not_import_lqd_hil() -> None:
    code = ("import sys, sitl.follow, sitl.cli; "
            "bad = [m for m in sys.modules if m.split('.')[0] == 'lqd_hil']; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60,
                   env=dict(os.environ, PYTHONPATH=str(REPO)))
