"""``lqd-hil doctor`` against the emulator over its serial pseudo-terminal: what it reports for an
autopilot at ArduPilot's defaults (GCS failsafe off, low steering gains, TELEM2 at 57600) and for
one set up as firmware/ardupilot/ asks; and that a run with no camera says so."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from lqd_hil.config import Config
from lqd_hil.doctor import Status, run_checks
from lqd_hil.runtime.session import emulator

pytestmark = pytest.mark.sitl


def _checks(url: str, camera: str) -> dict[str, list[tuple[Status, str]]]:
    cfg = Config().replace(link={"url": url}, runtime={"camera": camera})
    out: dict[str, list[tuple[Status, str]]] = {}
    for c in run_checks(cfg, url, timeout_s=10.0):
        out.setdefault(c.name, []).append((c.status, c.detail))
    return out


def test_doctor_on_an_autopilot_at_ardupilots_defaults(tmp_path: Path) -> None:
    with emulator(tmp_path, ["--serial-pty"]) as emu:
        checks = _checks(f"serial:{emu.serial_pty}:921600", "7")
    assert checks["heartbeat"][0][0] == Status.OK
    assert checks["wp_speed"] == [(Status.OK, "WP_SPEED 2 m/s: thrust 1 means this speed")]
    (fs,) = checks["gcs_failsafe"]
    assert fs[0] == Status.WARN and fs[1].startswith("FS_GCS_ENABLE=0")
    (gains,) = checks["steering_gains"]
    assert gains[0] == Status.WARN and "FF 0.2, P 0.2, I 0.2" in gains[1]
    (ports,) = checks["serial_ports"]
    assert ports[0] == Status.WARN and "SERIAL2 protocol 2 baud 57600" in ports[1]
    assert "none is MAVLink 2 (protocol 2) at the companion's 921600 baud" in ports[1]
    (serial,) = checks["serial"]
    assert serial[0] == Status.WARN and f"{emu.serial_pty} is a pseudo-terminal" in serial[1]
    (camera,) = checks["camera"]
    assert camera[0] == Status.FAIL and re.match(r"no camera: /dev/video7 does not exist", camera[1])


def test_doctor_on_an_autopilot_set_up_for_the_companion(tmp_path: Path) -> None:
    args = ["--serial-pty", "--tuning", "tuned", "--param", "FS_GCS_ENABLE=1",
            "--param", "SERIAL2_BAUD=921"]
    with emulator(tmp_path, args) as emu:
        checks = _checks(f"serial:{emu.serial_pty}:921600", emu.camera_url)
    for name in ("heartbeat", "wp_speed", "gcs_failsafe", "steering_gains", "serial_ports", "camera"):
        assert [s for s, _ in checks[name]] == [Status.OK], (name, checks[name])
    assert "counts the companion's system 255" in checks["gcs_failsafe"][0][1]
    assert "SERIAL2 protocol 2 baud 921600" in checks["serial_ports"][0][1]
    assert "one 640x480 frame read" in checks["camera"][0][1]
