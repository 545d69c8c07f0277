"""End-to-end test of the host build of the rover-base firmware (firmware/).

Builds the firmware with make, starts it with its built-in physics, and drives it over its
pseudo-terminal with pymavlink + pyserial exactly as the companion runtime drives an ArduPilot
Rover: heartbeat, GUIDED, arming, SET_ATTITUDE_TARGET (type_mask 131), then silence.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

import selectors
import socket
import subprocess
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from sitl.firmware import stop_process

COMPANION_SYSID = 255
COMPANION_COMPID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
MODE_HOLD = 4
MODE_GUIDED = 15
TYPE_MASK_RATE_THRUST = 131
PWM_NEUTRAL_US = 1500
GUIDED_TIMEOUT_MS = 3000


class FirmwareTimeout(AssertionError):
    """A condition on the firmware's telemetry was not met in time."""


@dataclass(frozen=True)
class RunningFirmware:
    """A started firmware process and the pseudo-terminal it serves MAVLink on."""

    proc: subprocess.Popen[str]
    pty_path: str


def _read_pty_line(proc: subprocess.Popen[str], timeout_s: float) -> str:
    assert proc.stdout is not None
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            if sel.select(timeout=0.1):
                line = proc.stdout.readline()
                if line.startswith("PTY "):
                    return line.split(" ", 1)[1].strip()
                if line == "":
                    break
    finally:
        sel.close()
    raise FirmwareTimeout(f"firmware printed no 'PTY <path>' line within {timeout_s} s")


def _stop(proc: subprocess.Popen[str]) -> None:
    stop_process(proc, 5.0)
    if proc.stdout is not None:
        proc.stdout.close()


@pytest.fixture
def start_firmware(firmware_binary: Path) -> Iterator[Callable[..., RunningFirmware]]:
    """Factory: start the firmware with extra arguments; every process is killed at teardown."""
    procs: list[subprocess.Popen[str]] = []

    def start(*args: str) -> RunningFirmware:
        proc = subprocess.Popen(
            [str(firmware_binary), "--physics", "internal", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        procs.append(proc)
        return RunningFirmware(proc=proc, pty_path=_read_pty_line(proc, timeout_s=10.0))

    try:
        yield start
    finally:
        for proc in procs:
            _stop(proc)
        for proc in procs:
            assert proc.poll() is not None


class Companion:
    """The companion's side of the link: pymavlink over pyserial, heartbeats at 1 Hz."""

    def __init__(self, pty_path: str) -> None:
        self.conn = mavutil.mavlink_connection(
            pty_path,
            baud=115200,
            source_system=COMPANION_SYSID,
            source_component=COMPANION_COMPID,
        )
        self.heartbeats = True
        self._last_hb = 0.0
        self.statustexts: list[str] = []  # every STATUSTEXT seen, whatever was waited for

    def close(self) -> None:
        self.conn.close()

    def tick(self) -> None:
        now = time.monotonic()
        if self.heartbeats and now - self._last_hb >= 1.0:
            self.conn.mav.heartbeat_send(
                mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavutil.mavlink.MAV_STATE_ACTIVE,
            )
            self._last_hb = now

    def wait(
        self,
        msg_type: str,
        cond: Callable[[Any], bool] = lambda m: True,
        timeout_s: float = 5.0,
        every: Callable[[], None] | None = None,
        why: str = "",
    ) -> Any:
        """Return the first message of msg_type meeting cond; raise FirmwareTimeout otherwise."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.tick()
            if every is not None:
                every()
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is None:
                continue
            if msg.get_type() == "STATUSTEXT":
                self.statustexts.append(msg.text)
            if msg.get_type() == msg_type and cond(msg):
                return msg
        raise FirmwareTimeout(f"no {msg_type} {why} within {timeout_s} s")

    def command(self, command: int, *params: float) -> int:
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        self.conn.mav.command_long_send(1, 1, command, 0, *p)
        ack = self.wait("COMMAND_ACK", lambda m: m.command == command, why=f"for command {command}")
        return int(ack.result)

    def setpoint(self, yaw_rate_rad_s: float, thrust: float) -> None:
        self.conn.mav.set_attitude_target_send(
            0, 1, 1, TYPE_MASK_RATE_THRUST, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, yaw_rate_rad_s, thrust
        )

    def param(self, name: str) -> float:
        self.conn.mav.param_request_read_send(1, 1, name.encode(), -1)
        msg = self.wait("PARAM_VALUE", lambda m: m.param_id == name, why=f"for {name}")
        return float(msg.param_value)


@pytest.fixture
def companion_factory() -> Iterator[Callable[[str], Companion]]:
    made: list[Companion] = []

    def make(pty_path: str) -> Companion:
        c = Companion(pty_path)
        made.append(c)
        return c

    try:
        yield make
    finally:
        for c in made:
            c.close()


def _guided_and_armed(c: Companion) -> None:
    hb = c.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1, why="from the vehicle")
    assert hb.type == mavutil.mavlink.MAV_TYPE_GROUND_ROVER
    assert hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.custom_mode == 0  # MANUAL at boot, as Rover's INITIAL_MODE default
    ok = mavutil.mavlink.MAV_RESULT_ACCEPTED
    assert c.command(mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, MODE_GUIDED) == ok
    assert c.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ok
    hb = c.wait(
        "HEARTBEAT",
        lambda m: m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
        why="armed",
    )
    assert hb.custom_mode == MODE_GUIDED


def test_guided_speed_then_timeout_neutralises(
    start_firmware: Callable[..., RunningFirmware], companion_factory: Callable[[str], Companion]
) -> None:
    fw = start_firmware()
    c = companion_factory(fw.pty_path)
    _guided_and_armed(c)
    wp_speed = c.param("WP_SPEED")
    assert wp_speed > 0.0
    # an unknown parameter gets no reply at all, as on ArduPilot Rover
    c.conn.mav.param_request_read_send(1, 1, b"GUID_TIMEOUT", -1)
    with pytest.raises(FirmwareTimeout):
        c.wait("PARAM_VALUE", lambda m: m.param_id == "GUID_TIMEOUT", timeout_s=1.0)

    thrust = 0.3
    expected = thrust * wp_speed
    last_send = [0.0]

    def send_setpoints() -> None:
        now = time.monotonic()
        if now - last_send[0] >= 0.05:
            c.setpoint(0.1, thrust)
            last_send[0] = now

    # the speed loop settles on thrust * WP_SPEED; hold it for 10 consecutive VFR_HUDs (1 s)
    settled = [0]

    def on_speed(m: Any) -> bool:
        settled[0] = settled[0] + 1 if abs(m.groundspeed - expected) < 0.05 * expected else 0
        return settled[0] >= 10

    hud = c.wait(
        "VFR_HUD",
        on_speed,
        timeout_s=10.0,
        every=send_setpoints,
        why=f"with groundspeed {expected:.3f} m/s held for 1 s",
    )
    assert hud.throttle > 0
    att = c.wait("ATTITUDE", every=send_setpoints)
    assert att.yawspeed == pytest.approx(0.1, abs=0.02)  # turning right at the commanded rate
    servo = c.wait("SERVO_OUTPUT_RAW", every=send_setpoints)
    assert servo.servo3_raw > PWM_NEUTRAL_US and servo.servo1_raw > PWM_NEUTRAL_US

    # go silent on setpoints (heartbeats continue: this is the GUIDED timeout, not the link loss)
    att_before = c.wait("ATTITUDE", every=send_setpoints)
    c.setpoint(0.1, thrust)
    t_last_fw_ms = att_before.time_boot_ms  # firmware time no later than the last setpoint
    last_moving_ms = None

    def neutral(m: Any) -> bool:
        nonlocal last_moving_ms
        if m.servo1_raw == PWM_NEUTRAL_US and m.servo3_raw == PWM_NEUTRAL_US:
            return True
        last_moving_ms = m.time_usec // 1000
        return False

    stopped = c.wait("SERVO_OUTPUT_RAW", neutral, timeout_s=6.0, why="with neutral outputs")
    stop_after_ms = stopped.time_usec // 1000 - t_last_fw_ms
    # ArduPilot Rover: GUIDED stops 3 s after the last turn-rate setpoint; allow the 100 ms
    # SERVO_OUTPUT_RAW period and the 50 ms ATTITUDE period used to date the last setpoint, plus
    # 250 ms for the firmware process being scheduled late on a loaded machine. The exact 3001 ms
    # is asserted by the C unit test on simulated time.
    assert stop_after_ms <= GUIDED_TIMEOUT_MS + 100 + 50 + 250
    # ... and it kept driving until then (the stop is the timeout, nothing earlier)
    assert last_moving_ms is not None and last_moving_ms - t_last_fw_ms >= GUIDED_TIMEOUT_MS - 500
    c.wait("HEARTBEAT", timeout_s=2.0)  # the warning is sent before the next heartbeat
    assert "target not received last 3.0 secs, stopping" in c.statustexts
    hud = c.wait("VFR_HUD")
    assert hud.throttle == 0
    c.wait("VFR_HUD", lambda m: m.groundspeed < 0.02, timeout_s=3.0, why="stopped")
    hb = c.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1)
    assert hb.custom_mode == MODE_GUIDED  # Rover stays in GUIDED, stopped


def test_link_loss_failsafe_holds(
    start_firmware: Callable[..., RunningFirmware], companion_factory: Callable[[str], Companion]
) -> None:
    fw = start_firmware("--param", "FS_GCS_TIMEOUT=2", "--param", "FS_TIMEOUT=0.5")
    c = companion_factory(fw.pty_path)
    _guided_and_armed(c)
    assert c.param("FS_GCS_TIMEOUT") == 2.0
    c.heartbeats = False
    # setpoints continue (a stuck companion thread): only the heartbeat loss can stop it
    hb = c.wait(
        "HEARTBEAT",
        lambda m: m.get_srcSystem() == 1 and m.custom_mode == MODE_HOLD,
        timeout_s=8.0,
        every=lambda: c.setpoint(0.0, 0.3),
        why="in HOLD",
    )
    assert hb.system_status == mavutil.mavlink.MAV_STATE_CRITICAL
    servo = c.wait("SERVO_OUTPUT_RAW", every=lambda: c.setpoint(0.0, 0.3))
    assert servo.servo1_raw == PWM_NEUTRAL_US and servo.servo3_raw == PWM_NEUTRAL_US


def test_pty_link_symlink_created_and_removed(
    start_firmware: Callable[..., RunningFirmware], tmp_path: Path
) -> None:
    link = tmp_path / "autopilot.pty"
    fw = start_firmware("--pty-link", str(link))
    assert link.is_symlink() and os.path.realpath(link) == os.path.realpath(fw.pty_path)
    _stop(fw.proc)
    assert fw.proc.returncode == 0
    assert not link.exists() and not link.is_symlink()


def test_bad_arguments_are_refused(firmware_binary: Path) -> None:
    for args, needle in [
        (["--physics", "nowhere"], "HOST:PORT"),
        (["--param", "WP_SPEED=-1"], "WP_SPEED must be"),
        (["--param", "NOPE=1"], "unknown parameter"),
        (["--sysid", "0"], "--sysid"),
    ]:
        result = subprocess.run(
            [str(firmware_binary), *args], capture_output=True, text=True, timeout=10, check=False
        )
        assert result.returncode == 2 or result.returncode == 1, args
        assert needle in result.stderr, (args, result.stderr)


class FakePhysics:
    """A scripted physics peer for the socket protocol (firmware/README.md "Physics link")."""

    def __init__(self, listener: socket.socket) -> None:
        listener.settimeout(10.0)
        self.sock, _ = listener.accept()
        self.sock.setblocking(False)
        self.lines: list[str] = []
        self._buf = b""
        self.ticks = 0

    def pump(self, heading_cdeg: int, ticks_per_call: int, gyro_mrad_s: int | None) -> None:
        try:
            while True:
                chunk = self.sock.recv(4096)
                if not chunk:
                    break
                self._buf += chunk
        except BlockingIOError:
            pass
        *done, self._buf = self._buf.split(b"\n")
        self.lines.extend(x.decode() for x in done)
        self.ticks += ticks_per_call
        rate = "x" if gyro_mrad_s is None else str(gyro_mrad_s)
        self.sock.sendall(
            f"SEN {int(time.monotonic() * 1000)} {self.ticks} {heading_cdeg} {rate}\n".encode()
        )

    def close(self) -> None:
        self.sock.close()


@pytest.mark.parametrize("family", ["tcp", "unix"])
def test_physics_socket_protocol(
    firmware_binary: Path,
    start_firmware: Callable[..., RunningFirmware],
    companion_factory: Callable[[str], Companion],
    tmp_path: Path,
    family: str,
) -> None:
    if family == "tcp":
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.bind(("127.0.0.1", 0))
        spec = f"127.0.0.1:{listener.getsockname()[1]}"
    else:
        listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        path = tmp_path / "phys.sock"
        listener.bind(str(path))
        spec = f"unix:{path}"
    listener.listen(1)
    physics: FakePhysics | None = None
    try:
        proc = subprocess.Popen(
            [str(firmware_binary), "--physics", spec],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        try:
            pty_path = _read_pty_line(proc, timeout_s=10.0)
            physics = FakePhysics(listener)
            c = companion_factory(pty_path)
            phys = physics
            # heading 90 deg (east), no gyro: the firmware reports the compass heading
            att = c.wait(
                "ATTITUDE",
                lambda m: abs(m.yaw - 1.5708) < 0.01,
                every=lambda: phys.pump(9000, 0, None),
                why="with yaw = SEN heading",
            )
            assert abs(att.yawspeed) < 0.01
            assert phys.lines[0] == "HELLO lqd-fw 1"
            # one ACT per 50 Hz control step
            c.wait(
                "ATTITUDE",
                lambda m: sum(ln.startswith("ACT ") for ln in phys.lines) > 10,
                every=lambda: phys.pump(9000, 0, None),
                why="after 10 ACT lines",
            )
            acts = [ln.split(" ") for ln in phys.lines[1:] if ln.startswith("ACT ")]
            assert all(len(a) == 4 for a in acts)
            times = [int(a[1]) for a in acts]
            assert times == sorted(times)
            assert all(float(a[2]) == 0.0 and float(a[3]) == 0.0 for a in acts)  # disarmed
            ok = mavutil.mavlink.MAV_RESULT_ACCEPTED
            c.wait("HEARTBEAT", every=lambda: phys.pump(9000, 0, None))
            assert c.command(mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, MODE_GUIDED) == ok
            assert c.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ok

            def drive() -> None:
                c.setpoint(0.0, 0.5)
                phys.pump(9000, 0, 0)

            c.wait("SERVO_OUTPUT_RAW", lambda m: m.servo3_raw > PWM_NEUTRAL_US, every=drive)
            last = [ln.split(" ") for ln in phys.lines if ln.startswith("ACT ")][-1]
            assert float(last[3]) > 0.0  # throttle forward reaches the physics
            # physics goes silent: the firmware stops within the sensor timeout
            c.wait(
                "SERVO_OUTPUT_RAW",
                lambda m: m.servo3_raw == PWM_NEUTRAL_US,
                timeout_s=3.0,
                every=lambda: c.setpoint(0.0, 0.5),
                why="neutral after the physics went silent",
            )
            assert "Sensors stale: stopping" in c.statustexts
        finally:
            _stop(proc)
    finally:
        if physics is not None:
            physics.close()
        listener.close()


def test_physics_server_started_after_firmware(
    start_firmware: Callable[..., RunningFirmware],
) -> None:
    """The emulator may come up after the firmware: it keeps retrying and then talks."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    fw = start_firmware("--physics", f"localhost:{port}")
    with pytest.raises(ConnectionRefusedError):  # nobody listens yet, the firmware runs anyway
        socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
    assert fw.proc.poll() is None
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        listener.bind(("127.0.0.1", port))
        listener.listen(1)
        physics = FakePhysics(listener)
        try:
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline and len(physics.lines) < 3:
                physics.pump(0, 0, 0)
                time.sleep(0.02)
            assert physics.lines[:1] == ["HELLO lqd-fw 1"]
            assert physics.lines[1].startswith("ACT ")
        finally:
            physics.close()
    finally:
        listener.close()
