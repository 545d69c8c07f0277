"""A minimal ArduPilot-Rover-like MAVLink peer for the link tests (test-only; the real emulator in
sitl/ replaces it in end-to-end tests).

It speaks raw MAVLink 2 through pymavlink's generated dialect (not mavutil, so it checks
independently what the link puts on the wire) over a TCP server socket, a pseudo-terminal or a UDP
socket, records every message it receives with its arrival time, and answers the way ArduPilot
Rover does:
COMMAND_ACK for DO_SET_MODE / ARM_DISARM / SET_MESSAGE_INTERVAL (refusals followed by a STATUSTEXT
reason, as ArduPilot sends them), PARAM_VALUE for known parameters and silence for unknown ones.

It streams telemetry (ATTITUDE, VFR_HUD, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, SYSTEM_TIME) at
the rates in ``streams`` (message id -> Hz; ``default_streams`` at start); an accepted
SET_MESSAGE_INTERVAL sets the rate, as ArduPilot does, unless the id is in ``never_stream``.
``interval_limits[id] = (fastest_hz, reason)`` DENIES a faster rate and sends ``reason`` (its
``{id}`` filled in) at INFO severity ``text_delay_s`` after the ACK, as ArduPilot Rover does
("Requested rate for message ID 30 too fast", "No ap_message for mavlink id (9000)").
"""

from __future__ import annotations

import math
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


def statustext_chunks(text: str, severity: int, text_id: int) -> list[Any]:
    """STATUSTEXT messages as ArduPilot sends a line: up to 50 characters each; a longer line in
    chunks sharing ``text_id`` (chunk_seq 0, 1, ...), the last one shorter than 50."""
    data = text.encode()
    if len(data) <= 50:
        return [mavlink.MAVLink_statustext_message(severity, data, 0, 0)]
    chunks = [data[i : i + 50] for i in range(0, len(data), 50)]
    if len(chunks[-1]) == 50:
        chunks.append(b"")
    return [mavlink.MAVLink_statustext_message(severity, c, text_id, i)
            for i, c in enumerate(chunks)]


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
        default_streams: dict[int, float] | None = None,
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
        self.refuse_intervals: set[int] = set()  # FAILED, without a reason
        self.interval_limits: dict[int, tuple[float, str]] = {}
        self.never_stream: set[int] = set()  # accepted, but never streamed
        self.drop_intervals: set[int] = set()  # no COMMAND_ACK at all
        self.text_delay_s = 0.05
        self.streams: dict[int, float] = dict(default_streams or {})
        self.yaw0_rad = 0.0  # ATTITUDE yaw = wrap(yaw0 + yaw_rate * (t - start))
        self.yaw_rate_rad_s = 0.0
        self.velocity_ne_m_s = (0.0, 0.0)
        self._t_start = time.monotonic()
        self._next_stream: dict[int, float] = {}
        self._later: list[tuple[float, Any]] = []  # (time.monotonic() to send, message)
        self._text_id = 0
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
        for m in self._statustext_msgs(text, severity):
            self.send(m)

    def _statustext_msgs(self, text: str, severity: int) -> list[Any]:
        self._text_id = self._text_id % 65535 + 1
        return statustext_chunks(text, severity, self._text_id)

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

    def yaw_at(self, t: float) -> float:
        a = self.yaw0_rad + self.yaw_rate_rad_s * (t - self._t_start)
        return (a + math.pi) % (2.0 * math.pi) - math.pi

    def _telemetry(self, msg_id: int, t: float) -> Any | None:
        boot_ms = int((t - self._t_start) * 1000.0)
        vn, ve = self.velocity_ne_m_s
        if msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            return mavlink.MAVLink_attitude_message(
                boot_ms, 0.0, 0.0, self.yaw_at(t), 0.0, 0.0, self.yaw_rate_rad_s
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_VFR_HUD:
            hdg = round(math.degrees(self.yaw_at(t))) % 360
            return mavlink.MAVLink_vfr_hud_message(0.0, math.hypot(vn, ve), hdg, 0, 0.0, 0.0)
        if msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return mavlink.MAVLink_local_position_ned_message(boot_ms, 0.0, 0.0, 0.0, vn, ve, 0.0)
        if msg_id == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return mavlink.MAVLink_global_position_int_message(
                boot_ms, 0, 0, 0, 0, int(vn * 100), int(ve * 100), 0, 65535
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_SYSTEM_TIME:
            return mavlink.MAVLink_system_time_message(int(time.time() * 1e6), boot_ms)
        return None  # e.g. WHEEL_DISTANCE: no wheel encoders

    def _send_due(self, now: float) -> float:
        """Send the stream messages and late texts that are due; the next time one is."""
        wake = now + 0.02
        for msg_id, hz in list(self.streams.items()):
            if hz <= 0 or msg_id in self.never_stream:
                continue
            due = self._next_stream.setdefault(msg_id, now)
            if now >= due:
                msg = self._telemetry(msg_id, now)
                if msg is not None:
                    self.send(msg)
                due = max(due + 1.0 / hz, now)
                self._next_stream[msg_id] = due
            wake = min(wake, due)
        with self._cond:
            later, self._later = self._later, [x for x in self._later if x[0] > now]
        for t, msg in later:
            if t <= now:
                self.send(msg)
            else:
                wake = min(wake, t)
        return wake

    def _loop(self) -> None:
        next_hb = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + self.heartbeat_period_s
                if self.send_heartbeats:
                    self.heartbeat()
            wake = min(self._send_due(now), next_hb)
            try:
                ready, _, _ = select.select(self._fds(), [], [], max(0.0, wake - now))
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
            msg_id, hz = int(msg.param1), 1e6 / msg.param2
            fastest, reason = self.interval_limits.get(msg_id, (math.inf, ""))
            if msg_id in self.drop_intervals:
                pass
            elif msg_id in self.refuse_intervals:
                self._ack(msg, mavlink.MAV_RESULT_FAILED)
            elif hz > fastest * (1 + 1e-9):
                self._ack(msg, mavlink.MAV_RESULT_DENIED)  # ArduPilot: the ACK, then the reason
                t_text = time.monotonic() + self.text_delay_s
                texts = self._statustext_msgs(reason.format(id=msg_id), mavlink.MAV_SEVERITY_INFO)
                with self._cond:
                    self._later.extend((t_text, m) for m in texts)
            else:
                self.streams[msg_id] = hz
                self._next_stream.pop(msg_id, None)
                self._ack(msg, mavlink.MAV_RESULT_ACCEPTED)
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
