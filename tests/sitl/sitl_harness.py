"""The emulator tests' harness: start ``python -m sitl`` on free ports, and a pymavlink client
with ArduPilot-autotest style waits. Imported by ``conftest.py`` (the fixtures) and by the tests."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil
from waiting import WaitTimeout, wait_for

from sitl.firmware import stop_process

REPO = Path(__file__).resolve().parents[2]


class Sitl:
    """A running emulator process and its ready-file information."""

    def __init__(self, proc: subprocess.Popen[bytes], info: dict[str, Any], record: Path,
                 stderr_path: Path) -> None:
        self.proc = proc
        self.info = info
        self.record_path = record
        self.stderr_path = stderr_path

    @property
    def tcp(self) -> str:
        return f"tcp:127.0.0.1:{self.info['tcp_port']}"

    def stop(self, timeout_s: float = 10.0) -> int:
        return stop_process(self.proc, timeout_s)

    def record(self) -> dict[str, Any]:
        self.stop()
        return json.loads(self.record_path.read_text())


def start_sitl(tmp_path: Path, *args: str) -> Sitl:
    ready = tmp_path / f"ready-{time.monotonic_ns()}.json"
    record = tmp_path / f"record-{time.monotonic_ns()}.json"
    err = tmp_path / f"stderr-{time.monotonic_ns()}.txt"
    camera = [] if "--camera-port" in args else ["--no-camera"]  # no camera unless asked for
    cmd = [sys.executable, "-m", "sitl", "--tcp-port", "0", *camera,
           "--ready-file", str(ready), "--record", str(record), "--log-level", "WARNING", *args]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    with open(err, "wb") as errf:
        proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=errf)
    try:
        def _ready() -> bool:
            if proc.poll() is not None:
                raise AssertionError(f"sitl exited early: {err.read_text()}")
            return ready.exists()

        wait_for(_ready, 20.0, "the emulator's ready file")
        info = json.loads(ready.read_text())
    except BaseException:
        proc.kill()
        proc.wait(5)
        raise
    return Sitl(proc, info, record, err)


class Client:
    """A pymavlink GCS connection with ArduPilot-autotest style waits."""

    def __init__(self, url: str, source_system: int = 255, source_component: int = 190,
                 key: bytes | None = None) -> None:
        self.m = mavutil.mavlink_connection(url, source_system=source_system,
                                            source_component=source_component,
                                            autoreconnect=False)
        if key is not None:
            self.m.setup_signing(key, sign_outgoing=True)
        self.msgs: list[Any] = []

    def close(self) -> None:
        self.m.close()

    def recv(self, timeout_s: float = 0.05) -> Any:
        msg = self.m.recv_match(blocking=True, timeout=timeout_s)
        if msg is not None and msg.get_type() != "BAD_DATA":
            self.msgs.append(msg)
            return msg
        return None

    def wait_msg(self, mtype: str, timeout_s: float = 5.0,
                 cond: Callable[[Any], bool] | None = None, include_seen: bool = False) -> Any:
        """Next ``mtype`` message (matching ``cond``); with ``include_seen`` also look at the
        messages already received (a reply can come before the ACK we waited for)."""
        if include_seen:
            for m in self.msgs:
                if m.get_type() == mtype and (cond is None or cond(m)):
                    return m
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.recv(0.05)
            if msg is not None and msg.get_type() == mtype and (cond is None or cond(msg)):
                return msg
        raise WaitTimeout(f"no {mtype} within {timeout_s} s")

    def wait_text(self, pred: Callable[[str], bool], timeout_s: float = 5.0) -> Any:
        """A STATUSTEXT matching ``pred``, including ones already received."""
        for m in self.msgs:
            if m.get_type() == "STATUSTEXT" and pred(m.text):
                return m
        return self.wait_msg("STATUSTEXT", timeout_s, lambda m: pred(m.text))

    def wait_heartbeat(self, timeout_s: float = 5.0) -> Any:
        return self.wait_msg("HEARTBEAT", timeout_s, lambda m: m.get_srcSystem() == 1)

    def heartbeat(self) -> None:
        self.m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                                  mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def command(self, command: int, *params: float, timeout_s: float = 5.0,
                target: int = 1) -> int:
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        self.m.mav.command_long_send(target, 1, command, 0, *p)
        ack = self.wait_msg("COMMAND_ACK", timeout_s, lambda a: a.command == command)
        return int(ack.result)

    def set_mode(self, mode: int) -> int:
        return self.command(mavutil.mavlink.MAV_CMD_DO_SET_MODE,
                            mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)

    def arm(self) -> int:
        return self.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def turn_rate_thrust(self, yaw_rate_rad_s: float, thrust: float) -> None:
        self.m.mav.set_attitude_target_send(0, 1, 1, 131, [1, 0, 0, 0], 0, 0,
                                            yaw_rate_rad_s, thrust)

    def wait_mode(self, mode: int, timeout_s: float = 5.0) -> Any:
        return self.wait_msg("HEARTBEAT", timeout_s,
                             lambda m: m.get_srcSystem() == 1 and m.custom_mode == mode)

    def drain(self, duration_s: float) -> list[Any]:
        out = []
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:
            m = self.recv(0.02)
            if m is not None:
                out.append(m)
        return out
