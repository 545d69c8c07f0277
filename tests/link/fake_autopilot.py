"""A minimal ArduPilot-Rover-like MAVLink peer for the link tests (test-only; the real emulator in
sitl/ replaces it in end-to-end tests).

It speaks raw MAVLink 2 through pymavlink's generated dialect (not mavutil, so it checks
independently what the link puts on the wire) over a TCP server socket, a pseudo-terminal or a UDP
socket, records every message it receives with its arrival time, and answers the way ArduPilot
Rover does:
COMMAND_ACK for DO_SET_MODE / ARM_DISARM / SET_MESSAGE_INTERVAL (refusals followed by a STATUSTEXT
reason, as ArduPilot sends them), PARAM_VALUE for known parameters and silence for unknown ones.
"""

from __future__ import annotations

import os
import select
import socket
import threading
import time
import tty
from dataclasses import dataclass
from typing import Any, Literal

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import all as mavlink

ROVER_PARAMS = {
    "WP_SPEED": 2.0,
    "CRUISE_SPEED": 1.5,
    "FS_GCS_ENABLE": 1.0,
    "FS_GCS_TIMEOUT": 5.0,
    "FS_TIMEOUT": 1.5,
    "MAV_GCS_SYSID": 255.0,
}


@dataclass(frozen=True)
class Received:
    t_s: float  # time.monotonic() at arrival
    msg: Any


class FakeAutopilot:
    """Test double of an ArduPilot Rover's MAVLink endpoint. Use as a context manager."""

    def __init__(
        self,
        transport: Literal["tcp", "pty", "udp"] = "tcp",
        *,
        port: int = 0,
        sysid: int = 1,
        compid: int = 1,
        mav_type: int = 10,
        autopilot: int = 3,
        heartbeat_period_s: float = 0.1,
        params: dict[str, float] | None = None,
        signing_key: bytes | None = None,
    ) -> None:
        self.transport = transport
        self.mav_type = mav_type
        self.autopilot = autopilot
        self.heartbeat_period_s = heartbeat_period_s
        self.params = dict(ROVER_PARAMS if params is None else params)
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        # behaviour knobs (set by tests)
        self.send_heartbeats = True
        self.custom_mode = 0
        self.armed = False
        self.arm_refusals = 0  # refuse this many ARM commands (-1: always)
        self.arm_reason = "PreArm: AHRS: waiting for home"
        self.mode_refusals = 0
        self.mode_reason = "Mode change to GUIDED failed: requires position"
        self.param_drops = 0  # ignore this many PARAM_REQUEST_READs
        self.refuse_intervals: set[int] = set()
        # records
        self.received: list[Received] = []
        self.bad: list[Any] = []
        self._cond = threading.Condition()
        self._wlock = threading.Lock()
        self._stop = threading.Event()
        self._client: socket.socket | None = None
        self._peer: tuple[str, int] | None = None
        self._listen: socket.socket | None = None
        self._udp: socket.socket | None = None
        self._master: int | None = None
        self._slave: int | None = None
        self.port = 0
        self.device = ""
        if transport == "tcp":
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind(("127.0.0.1", port))
            s.listen(1)
            self._listen = s
            self.port = s.getsockname()[1]
        elif transport == "udp":
            u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            u.bind(("127.0.0.1", port))
            self._udp = u
            self.port = u.getsockname()[1]
        else:
            self._master, self._slave = os.openpty()
            tty.setraw(self._slave)  # no echo of our own bytes before the client opens the port
            self.device = os.ttyname(self._slave)
        self._thread = threading.Thread(target=self._loop, name="fake-autopilot", daemon=True)
        self._thread.start()

    # --- lifecycle ---

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        for s in (self._client, self._listen, self._udp):
            if s is not None:
                s.close()
        for fd in (self._master, self._slave):
            if fd is not None:
                os.close(fd)
        self._client = self._listen = self._udp = None
        self._master = self._slave = None

    def __enter__(self) -> FakeAutopilot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- sending ---

    def send_raw(self, data: bytes) -> None:
        with self._wlock:
            try:
                if self._client is not None:
                    self._client.sendall(data)
                elif self._udp is not None and self._peer is not None:
                    self._udp.sendto(data, self._peer)
                elif self._master is not None:
                    os.write(self._master, data)
            except OSError:
                pass  # the client went away; tests look at what arrived

    def send(self, msg: Any) -> None:
        with self._wlock:
            data = msg.pack(self.mav)
            self.mav.seq = (self.mav.seq + 1) % 256
        self.send_raw(data)

    def heartbeat(self) -> None:
        base = 1 | (128 if self.armed else 0)
        self.send(
            mavlink.MAVLink_heartbeat_message(
                self.mav_type, self.autopilot, base, self.custom_mode, 4, 3
            )
        )

    def statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_CRITICAL) -> None:
        self.send(mavlink.MAVLink_statustext_message(severity, text.encode(), 0, 0))

    # --- records ---

    def messages(self, mtype: str) -> list[Any]:
        with self._cond:
            return [r.msg for r in self.received if r.msg.get_type() == mtype]

    def records(self, mtype: str) -> list[Received]:
        with self._cond:
            return [r for r in self.received if r.msg.get_type() == mtype]

    def wait_for(
        self, mtype: str, predicate: Any = None, count: int = 1, timeout_s: float = 5.0
    ) -> list[Any]:
        """Wait until ``count`` messages of ``mtype`` (matching ``predicate``) have arrived."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                got = [
                    r.msg
                    for r in self.received
                    if r.msg.get_type() == mtype and (predicate is None or predicate(r.msg))
                ]
                if len(got) >= count:
                    return got
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(
                        f"fake autopilot: {len(got)}/{count} {mtype} within {timeout_s} s; "
                        f"types seen: {sorted({r.msg.get_type() for r in self.received})}"
                    )
                self._cond.wait(left)

    # --- the loop ---

    def _fds(self) -> list[Any]:
        out: list[Any] = []
        for s in (self._listen, self._client, self._udp):
            if s is not None:
                out.append(s)
        if self._master is not None:
            out.append(self._master)
        return out

    def _loop(self) -> None:
        next_hb = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + self.heartbeat_period_s
                if self.send_heartbeats:
                    self.heartbeat()
            try:
                ready, _, _ = select.select(self._fds(), [], [], min(0.02, next_hb - now))
            except (OSError, ValueError):
                return
            for r in ready:
                self._read(r)

    def _read(self, r: Any) -> None:
        data = b""
        if r is self._listen:
            client, _ = r.accept()
            old, self._client = self._client, client
            if old is not None:
                old.close()
            return
        try:
            if r is self._client:
                data = r.recv(4096)
                if not data:
                    self._client = None
                    r.close()
                    return
            elif r is self._udp:
                data, self._peer = r.recvfrom(65535)
            elif r is self._master:
                data = os.read(r, 4096)
            else:
                return  # a client replaced while select() was waiting
        except OSError:
            return
        for msg in self.mav.parse_buffer(data) or []:
            self._handle(msg)

    def _handle(self, msg: Any) -> None:
        t = time.monotonic()
        if msg.get_type() == "BAD_DATA":
            with self._cond:
                self.bad.append(msg)
            return
        with self._cond:
            self.received.append(Received(t, msg))
            self._cond.notify_all()
        mtype = msg.get_type()
        if mtype == "COMMAND_LONG":
            self._command(msg)
        elif mtype == "PARAM_REQUEST_READ":
            name = msg.param_id
            if self.param_drops > 0:
                self.param_drops -= 1
            elif name in self.params:
                names = sorted(self.params)
                self.send(
                    mavlink.MAVLink_param_value_message(
                        name.encode(), self.params[name], 9, len(names), names.index(name)
                    )
                )

    def _ack(self, msg: Any, result: int) -> None:
        self.send(
            mavlink.MAVLink_command_ack_message(
                msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def _command(self, msg: Any) -> None:
        cmd = msg.command
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            refused = int(msg.param1) in self.refuse_intervals
            self._ack(msg, mavlink.MAV_RESULT_FAILED if refused else mavlink.MAV_RESULT_ACCEPTED)
        elif cmd == mavlink.MAV_CMD_DO_SET_MODE:
            if self.mode_refusals != 0:
                self.mode_refusals -= 1
                self._ack(msg, mavlink.MAV_RESULT_FAILED)
                self.statustext(self.mode_reason, mavlink.MAV_SEVERITY_WARNING)
            else:
                self.custom_mode = int(msg.param2)
                self._ack(msg, mavlink.MAV_RESULT_ACCEPTED)
                self.heartbeat()
        elif cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 == 1.0 and self.arm_refusals != 0:
                self.arm_refusals -= 1
                self._ack(msg, mavlink.MAV_RESULT_FAILED)  # ArduPilot: ACK, then the reason
                self.statustext(self.arm_reason)
            else:
                self.armed = msg.param1 == 1.0
                self._ack(msg, mavlink.MAV_RESULT_ACCEPTED)
                self.heartbeat()
        else:
            self._ack(msg, mavlink.MAV_RESULT_UNSUPPORTED)
