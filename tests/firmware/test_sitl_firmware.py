"""``lqd-sitl --firmware``: the host firmware as the emulator's autopilot.

The emulator starts the firmware, serves its physics socket and the camera; a pymavlink client
on the firmware's pty (the ready file's ``serial_pty``) sees the firmware's heartbeat and drives
it in GUIDED, and the rover moves in the emulator's /truth. Also: the physics line protocol of
the emulator's side, start-up errors, and that the firmware never outlives the emulator.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

import json
import math
import signal
import subprocess
import sys
import time
import urllib.request
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from waiting import wait_for

from sitl.firmware import LineReader, format_sen, parse_act, parse_hello, stop_process

COMPANION_SYSID = 255
COMPANION_COMPID = 191
MODE_GUIDED = 15
TYPE_MASK_RATE_THRUST = 131
M = mavutil.mavlink


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is dead too (its parent has not reaped it yet)
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


@dataclass
class Sitl:
    proc: subprocess.Popen[bytes]
    info: dict[str, Any]
    record: Path
    log: Path

    def truth(self) -> dict[str, Any]:
        url = f"http://127.0.0.1:{self.info['camera_port']}/truth"
        with urllib.request.urlopen(url, timeout=2) as r:
            return json.loads(r.read())


@pytest.fixture
def start_sitl(firmware_binary: Path, tmp_path: Path) -> Iterator[Callable[..., Sitl]]:
    """Start ``python -m sitl --firmware`` on free ports; always stopped (then killed)."""
    procs: list[subprocess.Popen[bytes]] = []
    logs: list[Any] = []

    def start(*args: str, binary: Path | None = None, expect_ready: bool = True) -> Sitl:
        n = len(procs)
        ready, record, log = (tmp_path / f"ready{n}.json", tmp_path / f"record{n}.json",
                              tmp_path / f"sitl{n}.log")
        cmd = [sys.executable, "-m", "sitl", "--firmware", str(binary or firmware_binary),
               "--camera-port", "0", "--ready-file", str(ready), "--record", str(record), *args]
        f = log.open("wb")
        logs.append(f)
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=f)
        procs.append(proc)
        info: dict[str, Any] = {}
        if expect_ready:
            wait_for(lambda: ready.exists() or proc.poll() is not None, 30, "the ready file")
            assert proc.poll() is None, log.read_text()
            info = json.loads(ready.read_text())
        return Sitl(proc, info, record, log)

    try:
        yield start
    finally:
        for proc in procs:
            stop_process(proc, 10.0)
        for f in logs:
            f.close()


class Companion:
    """pymavlink over pyserial on the firmware's pty, heartbeats as the runtime's system 255."""

    def __init__(self, pty: str) -> None:
        self.conn = mavutil.mavlink_connection(pty, baud=115200, source_system=COMPANION_SYSID,
                                               source_component=COMPANION_COMPID)
        self._hb = 0.0

    def pump(self, timeout_s: float = 0.02) -> Any:
        now = time.monotonic()
        if now - self._hb >= 1.0:
            self.conn.mav.heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID,
                                         0, 0, M.MAV_STATE_ACTIVE)
            self._hb = now
        return self.conn.recv_match(blocking=True, timeout=timeout_s)

    def wait(self, msg_type: str, cond: Callable[[Any], bool] = lambda m: True,
             timeout_s: float = 5.0, every: Callable[[], None] | None = None) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if every is not None:
                every()
            m = self.pump()
            if m is not None and m.get_type() == msg_type and cond(m):
                return m
        raise AssertionError(f"no {msg_type} within {timeout_s} s")

    def command(self, command: int, *params: float) -> int:
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        self.conn.mav.command_long_send(1, 1, command, 0, *p)
        return int(self.wait("COMMAND_ACK", lambda m: m.command == command).result)

    def close(self) -> None:
        self.conn.close()


@pytest.mark.sitl
def test_firmware_heartbeat_guided_and_the_rover_moves(start_sitl: Callable[..., Sitl]) -> None:
    sitl = start_sitl("--seed", "3")
    info = sitl.info
    assert info["tcp_port"] is None and info["serial_pty"].startswith("/dev/pts/")
    assert pid_alive(info["firmware_pid"])
    c = Companion(info["serial_pty"])
    try:
        hb = c.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1)
        assert hb.type == M.MAV_TYPE_GROUND_ROVER and hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
        # the emulator's sensors reach the firmware: it reports a compass heading near the start
        att = c.wait("ATTITUDE")
        assert abs(att.yaw) < math.radians(3)
        c.conn.mav.param_request_read_send(1, 1, b"MAV_GCS_SYSID", -1)
        gcs = c.wait("PARAM_VALUE", lambda m: m.param_id == "MAV_GCS_SYSID")
        assert gcs.param_value == COMPANION_SYSID  # the runtime's link.system_id
        assert c.command(M.MAV_CMD_DO_SET_MODE, 1, MODE_GUIDED) == M.MAV_RESULT_ACCEPTED
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        t0 = sitl.truth()
        assert t0["speed_m_s"] == 0.0 and t0["autopilot"] == "firmware"
        rate, thrust = 0.2, 0.3
        last = [0.0]

        def setpoints() -> None:
            if time.monotonic() - last[0] >= 0.05:
                c.conn.mav.set_attitude_target_send(0, 1, 1, TYPE_MASK_RATE_THRUST,
                                                    [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, rate, thrust)
                last[0] = time.monotonic()

        def moved() -> bool:
            return sitl.truth()["north_m"] - t0["north_m"] > 0.5

        deadline = time.monotonic() + 15
        while not moved():
            assert time.monotonic() < deadline, "the rover did not move 0.5 m"
            c.wait("ATTITUDE", every=setpoints)
        # steady state: the firmware's loops deliver thrust x WP_SPEED (1 m/s) and the turn rate,
        # clockwise (NED yaw increasing), in the emulator's true physics
        for _ in range(20):
            c.wait("ATTITUDE", every=setpoints)
        t1 = sitl.truth()
        assert t1["speed_m_s"] == pytest.approx(thrust * 1.0, abs=0.06)
        assert t1["yaw_rate_ned_rad_s"] == pytest.approx(rate, abs=0.06)
        assert t1["yaw_ned_rad"] > t0["yaw_ned_rad"] + 0.1
        assert t1["east_m"] > t0["east_m"]  # turning right from north heads east
        assert t1["steer_norm"] > 0 and t1["throttle_norm"] > 0
    finally:
        c.close()
    fw_pid = info["firmware_pid"]
    sitl.proc.send_signal(signal.SIGTERM)
    assert sitl.proc.wait(timeout=10) == 0
    assert not pid_alive(fw_pid), "the firmware outlived the emulator"
    rec = json.loads(sitl.record.read_text())
    assert rec["config"]["autopilot"] == "firmware" and rec["failure"] is None
    assert rec["config"]["ticks_per_m"] == pytest.approx(1024 / (2 * math.pi * 0.05))
    kinds = [e["kind"] for e in rec["events"]]
    assert kinds[:2] == ["firmware_started", "physics_connected"]
    assert kinds[-1] == "firmware_stopped" and rec["events"][-1]["status"] == 0
    assert rec["stats"]["act"] > 0 and rec["stats"]["sen"] > rec["stats"]["act"]
    assert max(p["north_m"] for p in rec["track"]) > 0.5


@pytest.mark.sitl
def test_firmware_dies_with_a_killed_emulator(start_sitl: Callable[..., Sitl]) -> None:
    sitl = start_sitl()
    fw_pid = sitl.info["firmware_pid"]
    assert pid_alive(fw_pid)
    sitl.proc.kill()  # no chance to clean up: the kernel's parent-death signal must do it
    sitl.proc.wait(timeout=10)
    wait_for(lambda: not pid_alive(fw_pid), 5, "the firmware to exit")


@pytest.mark.sitl
def test_firmware_exit_stops_the_emulator(start_sitl: Callable[..., Sitl]) -> None:
    sitl = start_sitl()
    os.kill(sitl.info["firmware_pid"], signal.SIGKILL)
    assert sitl.proc.wait(timeout=10) == 1
    rec = json.loads(sitl.record.read_text())
    assert "firmware exited" in rec["failure"]


@pytest.mark.sitl
def test_parameters_go_to_the_firmware(start_sitl: Callable[..., Sitl], tmp_path: Path) -> None:
    pfile = tmp_path / "fw.parm"
    pfile.write_text("# encoder with twice the resolution\nWENC_CPR 2048\nWP_SPEED,0.5\n")
    sitl = start_sitl("--param-file", str(pfile), "--param", "WP_SPEED=0.8")
    c = Companion(sitl.info["serial_pty"])
    try:
        got = {}
        for name in ("WENC_CPR", "WP_SPEED"):
            c.conn.mav.param_request_read_send(1, 1, name.encode(), -1)
            got[name] = c.wait("PARAM_VALUE", lambda m, n=name: m.param_id == n).param_value
    finally:
        c.close()
    assert got == {"WENC_CPR": 2048.0, "WP_SPEED": pytest.approx(0.8)}  # --param wins
    sitl.proc.send_signal(signal.SIGTERM)
    assert sitl.proc.wait(timeout=10) == 0
    rec = json.loads(sitl.record.read_text())
    # the emulator's encoder uses the resolution the firmware was given
    assert rec["config"]["ticks_per_m"] == pytest.approx(2048 / (2 * math.pi * 0.05))


def test_bad_firmware_options_are_refused(start_sitl: Callable[..., Sitl], tmp_path: Path) -> None:
    missing = start_sitl(binary=tmp_path / "no-such-fw", expect_ready=False)
    assert missing.proc.wait(timeout=20) == 2
    assert "not an executable file" in missing.log.read_text()
    bad_param = start_sitl("--param", "NO_SUCH_PARAM=1", expect_ready=False)
    assert bad_param.proc.wait(timeout=20) == 2
    text = bad_param.log.read_text()
    assert "unknown parameter 'NO_SUCH_PARAM'" in text  # the firmware's own message
    lockstep = start_sitl("--lockstep", expect_ready=False)
    assert lockstep.proc.wait(timeout=20) == 2
    assert "--lockstep is not available with --firmware" in lockstep.log.read_text()


# --- the emulator's side of the physics line protocol (firmware/README.md) ---------------------

def test_sen_line_format() -> None:
    assert format_sen(1234, 3260, math.radians(90.0), 0.2) == b"SEN 1234 3260 9000 200\n"
    # heading wraps to 0..35999 cdeg, clockwise from north; rate clockwise positive, in mrad/s
    assert format_sen(0, -5, math.radians(-0.5), -0.0125) == b"SEN 0 -5 35950 -12\n"
    assert format_sen(0, 0, math.radians(359.996), None) == b"SEN 0 0 0 x\n"
    # the encoder is a cumulative int32 counter; the gyro field is bounded
    assert format_sen(0, 2**31, 0.0, 500.0) == b"SEN 0 -2147483648 0 100000\n"
    assert format_sen(2**32 + 7, 0, 0.0, math.nan) == b"SEN 7 0 0 x\n"


def test_act_and_hello_parsing() -> None:
    assert parse_act("ACT 20 0.2500 -1.0000") == (20, 0.25, -1.0)
    assert parse_act("ACT 20 0.2500 0.1000\r") == (20, 0.25, 0.1)
    for bad in ("ACT 20 0.25", "ACT -1 0 0", "ACT 20 nan 0", "ACT 20 1.5 0", "ACT 20 0 inf",
                "SEN 1 2 3 4", "ACT 20 0 0 0", "ACT 20 a 0", "ACT  20 0 0", ""):
        assert parse_act(bad) is None, bad
    assert parse_hello("HELLO lqd-fw 1") == 1
    assert parse_hello("HELLO lqd-fw 2\r") == 2
    assert parse_hello("HELLO other 1") is None and parse_hello("HELLO lqd-fw") is None


def test_line_reader_splits_and_drops_overlong_lines() -> None:
    r = LineReader()
    assert r.feed(b"ACT 1 0") == []
    assert r.feed(b".1 0.2\nACT 2 0 0\nAC") == ["ACT 1 0.1 0.2", "ACT 2 0 0"]
    assert r.feed(b"T 3 0 0\n") == ["ACT 3 0 0"]
    assert r.feed(b"x" * 200) == []  # over-long, no newline yet: dropped ...
    assert r.feed(b"yyy\nACT 4 0 0\n") == ["ACT 4 0 0"]  # ... whole, up to its newline
    assert r.feed(b"\xff\n") == ["\ufffd"]  # not ASCII: passed on, then rejected by the parser
