"""The companion computer's MAVLink connection: transport, identity, heartbeat, one reader thread.

Threads (docs/link.md, docs/ardupilot.md):

* **reader** (one): reads every message, stamps it with the monotonic clock, writes it to the .tlog,
  updates the :class:`~lqd_hil.link.telemetry.TelemetryStore`, hands it to any registered
  :class:`MessageWaiter`, and reconnects a stream transport (TCP, serial) that was lost.
* **heartbeat**: sends the companion HEARTBEAT at 1 Hz and nothing else. Setpoints are only ever
  sent by the caller (the runtime tick), never re-sent from a thread, so that the autopilot's own
  timeouts (GUIDED stops 3 s after the last setpoint) stay meaningful.

Writes (:meth:`MavlinkConnection.send`) never wait on the network: sockets are non-blocking and the
serial port has a zero write timeout; a packet that does not fit into the OS buffer is dropped and
counted. A lock serialises the encoder (sequence numbers and signing timestamps) between threads.
"""

from __future__ import annotations

import logging
import math
import queue
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

from lqd_hil.link._mav import mavlink, mavutil
from lqd_hil.link.errors import (
    LinkConfigError,
    LinkDown,
    LinkError,
    LinkTimeout,
    LinkUrlError,
    SigningKeyError,
)
from lqd_hil.link.telemetry import (
    StatusText,
    TelemetryHistory,
    TelemetrySnapshot,
    TelemetryStore,
    is_vehicle_heartbeat,
)

log = logging.getLogger(__name__)

#: Default system id of the companion: ArduPilot's default MAV_GCS_SYSID (SYSID_MYGCS before 4.7).
#: The autopilot's GCS failsafe (FS_GCS_ENABLE) counts only heartbeats from that system id, so with
#: this default the companion's heartbeat keeps the failsafe quiet, and if the companion dies
#: the autopilot holds after FS_GCS_TIMEOUT. See docs/link.md.
DEFAULT_SOURCE_SYSTEM = 255
#: MAV_COMP_ID_ONBOARD_COMPUTER.
DEFAULT_SOURCE_COMPONENT = 191
#: Companion heartbeat: MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, MAV_STATE_ACTIVE.
HEARTBEAT_TYPE = 18
HEARTBEAT_AUTOPILOT = 8
HEARTBEAT_SYSTEM_STATUS = 4
DEFAULT_SERIAL_BAUD = 921600

URL_FORMS = (
    "serial:/dev/ttyUSB0:921600, /dev/ttyUSB0[:BAUD], tcp:HOST:PORT, udpin:HOST:PORT "
    "(listen; udp: is the same) or udpout:HOST:PORT"
)


# --- URLs ---------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Endpoint:
    """A parsed connection URL."""

    kind: Literal["serial", "tcp", "udpin", "udpout"]
    address: str  # serial device path or host name
    port: int | None = None  # TCP/UDP port
    baud: int | None = None  # serial baud rate

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial:{self.address}:{self.baud}"
        return f"{self.kind}:{self.address}:{self.port}"


def _check_printable(url: str, what: str, value: str) -> None:
    if not value.isprintable() or any(c.isspace() for c in value):
        raise LinkUrlError(f"{url!r}: {what} {value!r} contains a space or a control character")


def _host_port(url: str, rest: str) -> tuple[str, int]:
    host, sep, port_s = rest.rpartition(":")
    if not sep or not host:
        raise LinkUrlError(f"{url!r}: missing HOST:PORT; accepted forms: {URL_FORMS}")
    _check_printable(url, "host", host)
    try:
        port = int(port_s)
    except ValueError:
        raise LinkUrlError(f"{url!r}: port {port_s!r} is not a number") from None
    if not 1 <= port <= 65535:
        raise LinkUrlError(f"{url!r}: port {port} is outside 1..65535")
    return host, port


def _device_baud(url: str, rest: str) -> tuple[str, int]:
    device, baud = rest, DEFAULT_SERIAL_BAUD
    for sep in (",", ":"):
        head, found, tail = rest.rpartition(sep)
        if found and tail.isdigit() and head:
            device, baud = head, int(tail)
            break
    if not device:
        raise LinkUrlError(f"{url!r}: missing serial device; accepted forms: {URL_FORMS}")
    _check_printable(url, "serial device", device)
    if baud <= 0:
        raise LinkUrlError(f"{url!r}: baud rate must be positive")
    return device, baud


def parse_url(url: str) -> Endpoint:
    """Parse ``serial:DEV[:BAUD]``, a device path, ``tcp:H:P``, ``udpin:H:P`` or ``udpout:H:P``."""
    if not isinstance(url, str) or not url.strip():
        raise LinkUrlError(f"empty connection URL; accepted forms: {URL_FORMS}")
    u = url.strip()
    if u.startswith("/"):
        device, baud = _device_baud(u, u)
        return Endpoint("serial", device, baud=baud)
    scheme, sep, rest = u.partition(":")
    scheme = scheme.lower()
    if not sep:
        raise LinkUrlError(f"{url!r}: no scheme; accepted forms: {URL_FORMS}")
    if scheme == "serial":
        device, baud = _device_baud(u, rest)
        return Endpoint("serial", device, baud=baud)
    if scheme == "tcp":
        return Endpoint("tcp", *_host_port(u, rest))
    if scheme in ("udpin", "udp"):
        return Endpoint("udpin", *_host_port(u, rest))
    if scheme == "udpout":
        return Endpoint("udpout", *_host_port(u, rest))
    raise LinkUrlError(f"{url!r}: unknown scheme {scheme!r}; accepted forms: {URL_FORMS}")


# --- signing key ---------------------------------------------------------------------------------


def load_signing_key(path: str | Path) -> bytes:
    """Read a MAVLink 2 signing key: 32 raw bytes, or 64 hexadecimal digits (whitespace ignored).

    MAVProxy's ``signing setup PASSPHRASE`` uses SHA-256 of the passphrase; the same key in hex is
    ``printf %s PASSPHRASE | sha256sum``.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise SigningKeyError(f"cannot read signing key file {p}: {e.strerror or e}") from e
    key: bytes | None = None
    if len(data) == 32:
        key = data
    else:
        try:
            text = "".join(data.decode("ascii").split())
        except UnicodeDecodeError:
            text = ""
        if len(text) == 64:
            try:
                key = bytes.fromhex(text)
            except ValueError:
                key = None
    if key is None:
        raise SigningKeyError(
            f"signing key file {p} holds {len(data)} bytes: expected 32 raw bytes or 64 hex digits"
        )
    if key == bytes(32):
        raise SigningKeyError(
            f"signing key file {p} is all zeros, which means 'signing off' in MAVLink"
        )
    return key


# --- transports ----------------------------------------------------------------------------------


class _PeerClosed(OSError):
    """The peer closed or reset a stream transport."""


class _TcpPort(mavutil.mavtcp):
    """pymavlink TCP client that reports EOF/reset as an exception instead of printing and hiding
    it, and connects once with a timeout (the reader thread owns reconnection)."""

    def __init__(self, device: str, connect_timeout_s: float, **kw: Any) -> None:
        self._connect_timeout_s = connect_timeout_s
        super().__init__(device, autoreconnect=False, retries=0, **kw)

    def do_connect(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            sock.settimeout(self._connect_timeout_s)
            sock.connect(self.destination_addr)
        except OSError:
            sock.close()
            raise
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        mavutil.set_close_on_exec(sock.fileno())
        self.port = sock

    def handle_disconnect(self) -> None:
        raise _PeerClosed("connection reset by the peer")

    def write(self, buf: bytes) -> int:
        # pymavlink's write hides a full buffer and other errors; here a full buffer raises
        # BlockingIOError (counted as a dropped send) and any other error is a transport loss
        return int(self.port.send(buf))

    def handle_eof(self) -> None:
        raise _PeerClosed("connection closed by the peer")


class _SerialPort(mavutil.mavserial):
    """pymavlink serial port whose writes never block and whose failures raise."""

    def __init__(self, device: str, baud: int, **kw: Any) -> None:
        super().__init__(device, baud=baud, autoreconnect=False, **kw)
        self.port.write_timeout = (
            0  # non-blocking writes: a full buffer raises SerialTimeoutException
        )

    def write(self, buf: bytes) -> int:
        return int(self.port.write(bytes(buf)))


def _open_port(ep: Endpoint, source_system: int, source_component: int, timeout_s: float) -> Any:
    kw = {"source_system": source_system, "source_component": source_component}
    if ep.kind == "serial":
        assert ep.baud is not None
        port: Any = _SerialPort(ep.address, ep.baud, **kw)
    elif ep.kind == "tcp":
        port = _TcpPort(f"{ep.address}:{ep.port}", timeout_s, **kw)
    else:
        port = mavutil.mavudp(f"{ep.address}:{ep.port}", input=(ep.kind == "udpin"), **kw)
    port.first_byte = False  # never let pymavlink swap the encoder (and drop signing) mid-stream
    return port


def _is_write_overflow(e: BaseException) -> bool:
    name = type(e).__name__
    return name == "SerialTimeoutException" or isinstance(e, BlockingIOError)


# --- waiting for messages ------------------------------------------------------------------------


class MessageWaiter:
    """Collects messages of given types (and matching a predicate) from the reader thread.

    Register *before* sending the request so the answer cannot slip past::

        with conn.expect("COMMAND_ACK", lambda m: m.command == 511) as w:
            conn.send(request)
            ack = w.get(1.0, "COMMAND_ACK for SET_MESSAGE_INTERVAL")
    """

    def __init__(
        self,
        conn: MavlinkConnection,
        types: frozenset[str],
        predicate: Callable[[Any], bool] | None,
    ) -> None:
        self._conn = conn
        self.types = types
        self._predicate = predicate
        self._q: queue.SimpleQueue[Any] = queue.SimpleQueue()

    def offer(self, msg: Any) -> None:
        """Called by the reader thread for each message of one of ``types``."""
        if self._predicate is None or self._predicate(msg):
            self._q.put(msg)

    def get(self, timeout_s: float, reason: str) -> Any:
        """The next matching message; :class:`LinkTimeout` (with ``reason``) when none comes."""
        try:
            return self._q.get(timeout=max(0.0, timeout_s))
        except queue.Empty:
            raise LinkTimeout(reason, timeout_s, self._conn.describe_state()) from None

    def poll(self) -> Any | None:
        """The next matching message already received, or None."""
        try:
            return self._q.get_nowait()
        except queue.Empty:
            return None

    def drain(self) -> list[Any]:
        """Every matching message received so far."""
        out = []
        while (m := self.poll()) is not None:
            out.append(m)
        return out

    def close(self) -> None:
        self._conn._unregister(self)

    def __enter__(self) -> MessageWaiter:
        return self

    def __exit__(
        self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


# --- the connection ------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class LinkStatus:
    """Counters and state of a connection, for the runtime's phase logic and the flight log."""

    endpoint: str
    transport_open: bool
    link_alive: bool
    heartbeat_age_s: float | None
    target_system: int | None
    target_component: int | None
    reconnects: int
    transport_losses: int
    received: int
    bad_data: int
    rejected_telemetry: int
    sent: int
    dropped_sends: int
    last_error: str


def _check_id(name: str, value: int, lo: int) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not lo <= value <= 255:
        raise LinkConfigError(f"{name} must be an integer in {lo}..255, got {value!r}")
    return value


def _check_period(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v) or v <= 0:
        raise LinkConfigError(f"{name} must be a positive number of seconds, got {value!r}")
    return v


class MavlinkConnection:
    """A MAVLink 2 link from the companion computer to one autopilot.

    ``open()`` opens the transport (raising :class:`LinkDown` if it cannot) and starts the reader
    and heartbeat threads; ``close()`` stops them. Telemetry is read with :meth:`snapshot`; the
    vehicle is the first autopilot heartbeat seen (or ``target_system`` if given).
    Use as a context manager.
    """

    def __init__(
        self,
        url: str | Endpoint,
        *,
        source_system: int = DEFAULT_SOURCE_SYSTEM,
        source_component: int = DEFAULT_SOURCE_COMPONENT,
        target_system: int | None = None,
        heartbeat_period_s: float = 1.0,
        link_timeout_s: float = 3.0,
        reconnect_period_s: float = 1.0,
        connect_timeout_s: float = 2.0,
        signing_key: bytes | None = None,
        accept_unsigned: bool = False,
        signing_link_id: int = 0,
        raw_hook: Callable[[str, bytes], None] | None = None,
        statustext_maxlen: int = 256,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.endpoint = url if isinstance(url, Endpoint) else parse_url(url)
        self.source_system = _check_id("source_system", source_system, 1)
        self.source_component = _check_id("source_component", source_component, 1)
        self._fixed_target = (
            None if target_system is None else _check_id("target_system", target_system, 1)
        )
        self.heartbeat_period_s = _check_period("heartbeat_period_s", heartbeat_period_s)
        self.link_timeout_s = _check_period("link_timeout_s", link_timeout_s)
        self.reconnect_period_s = _check_period("reconnect_period_s", reconnect_period_s)
        self.connect_timeout_s = _check_period("connect_timeout_s", connect_timeout_s)
        if signing_key is not None and (len(signing_key) != 32 or signing_key == bytes(32)):
            raise SigningKeyError("signing_key must be 32 bytes and not all zeros")
        self._signing_key = None if signing_key is None else bytes(signing_key)
        self._accept_unsigned = bool(accept_unsigned)
        self._signing_link_id = _check_id("signing_link_id", signing_link_id, 0)
        self._raw_hook = raw_hook
        self.clock = clock

        self.telemetry = TelemetryStore(statustext_maxlen)
        self._io_lock = threading.Lock()
        self._port: Any = None
        self._stop = threading.Event()
        self._hb_wake = threading.Event()
        self._changed = threading.Condition()
        self._waiters_lock = threading.Lock()
        self._waiters: list[MessageWaiter] = []
        self._threads: list[threading.Thread] = []
        self._t0 = time.monotonic()
        self._target: tuple[int, int] | None = None
        self._opened = False
        # counters (written by the reader thread or under _io_lock)
        self._reconnects = 0
        self._losses = 0
        self._received = 0
        self._bad_data = 0
        self._sent = 0
        self._dropped = 0
        self._signed_rx = 0  # vehicle messages that carried a signature
        self._last_error = ""

    # --- lifecycle ---

    def open(self) -> MavlinkConnection:
        """Open the transport and start the threads. Raises :class:`LinkDown` if it cannot open."""
        if self._opened:
            raise LinkError(f"{self.endpoint}: already opened")
        try:
            port = self._new_port()
        except Exception as e:
            raise LinkDown(f"{self.endpoint}: cannot open: {_describe(e)}") from e
        self._opened = True
        with self._io_lock:
            self._port = port
        self._threads = [
            threading.Thread(target=self._reader_loop, name="mavlink-reader", daemon=True),
            threading.Thread(target=self._heartbeat_loop, name="mavlink-heartbeat", daemon=True),
        ]
        for t in self._threads:
            t.start()
        return self

    def close(self) -> None:
        """Stop the threads, close the transport and the .tlog. Safe to call twice."""
        self._stop.set()
        self._hb_wake.set()
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=5.0)
        self._threads = []
        with self._io_lock:
            port, self._port = self._port, None
        if port is not None:
            _close_quietly(port)
        with self._changed:
            self._changed.notify_all()

    def __enter__(self) -> MavlinkConnection:
        if not self._opened:
            self.open()
        return self

    def __exit__(
        self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # --- sending ---

    def send(self, msg: Any) -> None:
        """Encode and write one message now; never waits on the network.

        Raises :class:`LinkDown` when the transport is not open (the packet is not sent). A packet
        the OS buffer cannot take is dropped and counted in ``LinkStatus.dropped_sends``.
        """
        with self._io_lock:
            port = self._port
            if port is None:
                raise LinkDown(f"{self.endpoint}: not connected ({self._last_error or 'closed'})")
            try:
                port.mav.send(msg)
            except Exception as e:
                if _is_write_overflow(e):
                    self._dropped += 1
                    return
                self._lose_locked(port, e)
                raise LinkDown(f"{self.endpoint}: write failed: {_describe(e)}") from e
            self._sent += 1
            packet = bytes(msg.get_msgbuf())
        if self._raw_hook is not None:
            self._raw_hook("tx", packet)

    def heartbeat_message(self) -> Any:
        """The companion's HEARTBEAT: onboard controller (18), autopilot invalid (8), active."""
        return mavlink.MAVLink_heartbeat_message(
            HEARTBEAT_TYPE, HEARTBEAT_AUTOPILOT, 0, 0, HEARTBEAT_SYSTEM_STATUS, 3
        )

    def time_boot_ms(self) -> int:
        """Milliseconds since this connection was created (wraps at 2**32), for setpoint stamps."""
        return int((time.monotonic() - self._t0) * 1000.0) & 0xFFFFFFFF

    # --- state ---

    @property
    def target_system(self) -> int | None:
        """System id of the vehicle (from its first heartbeat), or None before it is seen."""
        t = self._target
        return None if t is None else t[0]

    @property
    def target_component(self) -> int | None:
        t = self._target
        return None if t is None else t[1]

    def now_s(self) -> float:
        """The clock the receive stamps use."""
        return self.clock()

    def snapshot(self) -> TelemetrySnapshot:
        """An immutable copy of the newest telemetry (see :class:`TelemetrySnapshot`)."""
        return self.telemetry.snapshot()

    @property
    def history(self) -> TelemetryHistory:
        """The last ~2 s of yaw and velocity by receive time (on :meth:`now_s`'s clock), e.g.
        ``conn.history.yaw_at(t_capture_s)`` for the heading at a frame's exposure."""
        return self.telemetry.history

    def arrivals(self) -> dict[str, tuple[int, float]]:
        """By message type: how many have arrived from the vehicle since the link opened, and the
        receive time (on :meth:`now_s`'s clock) of the last one."""
        return self.telemetry.arrivals()

    def link_alive(self, now_s: float | None = None) -> bool:
        """A vehicle heartbeat arrived within ``link_timeout_s``."""
        hb = self.telemetry.snapshot().heartbeat
        now = self.clock() if now_s is None else now_s
        return hb is not None and hb.age_s(now) <= self.link_timeout_s

    def statustext_since(self, seq: int) -> tuple[StatusText, ...]:
        """The autopilot's STATUSTEXT lines numbered above ``seq`` (bounded queue, oldest first)."""
        return self.telemetry.statustext_since(seq)

    def status(self) -> LinkStatus:
        now = self.clock()
        hb = self.telemetry.snapshot().heartbeat
        return LinkStatus(
            endpoint=str(self.endpoint),
            transport_open=self._port is not None,
            link_alive=hb is not None and hb.age_s(now) <= self.link_timeout_s,
            heartbeat_age_s=None if hb is None else hb.age_s(now),
            target_system=self.target_system,
            target_component=self.target_component,
            reconnects=self._reconnects,
            transport_losses=self._losses,
            received=self._received,
            bad_data=self._bad_data,
            rejected_telemetry=self.telemetry.rejected,
            sent=self._sent,
            dropped_sends=self._dropped,
            last_error=self._last_error,
        )

    def describe_state(self) -> str:
        """One line for error messages: is the transport open, was the vehicle heard, last error."""
        s = self.status()
        parts = [f"{s.endpoint} {'open' if s.transport_open else 'not connected'}"]
        if s.heartbeat_age_s is None:
            parts.append("no vehicle heartbeat yet")
        else:
            parts.append(f"last vehicle heartbeat {s.heartbeat_age_s:.1f} s ago")
        if s.last_error:
            parts.append(f"last error: {s.last_error}")
        hint = self._signing_hint(s)
        if hint:
            parts.append(hint)
        return ", ".join(parts)

    def _signing_hint(self, s: LinkStatus) -> str:
        """Why signing may be what keeps the two sides apart, or ""."""
        if self._signing_key is not None and s.heartbeat_age_s is None:
            return (
                f"this link signs and checks signatures ({s.bad_data} packet(s) rejected so far): "
                "a wrong signing key, or an autopilot without signing set up, drops every packet; "
                "check link.signing_key_file against the autopilot's key"
            )
        if self._signing_key is None and self._signed_rx > 0:
            return (
                "the autopilot signs its packets but this link has no signing key: an autopilot "
                "with signing set up ignores unsigned commands (set link.signing_key_file)"
            )
        return ""

    # --- waiting ---

    def expect(
        self, types: str | tuple[str, ...], predicate: Callable[[Any], bool] | None = None
    ) -> MessageWaiter:
        """Register a :class:`MessageWaiter` for messages of ``types`` from the vehicle."""
        names = frozenset((types,) if isinstance(types, str) else types)
        w = MessageWaiter(self, names, predicate)
        with self._waiters_lock:
            self._waiters.append(w)
        return w

    def _unregister(self, w: MessageWaiter) -> None:
        with self._waiters_lock:
            if w in self._waiters:
                self._waiters.remove(w)

    def wait_until(
        self, condition: Callable[[TelemetrySnapshot], bool], timeout_s: float, reason: str
    ) -> TelemetrySnapshot:
        """Block until ``condition(snapshot)`` holds (re-checked on every message received)."""
        deadline = time.monotonic() + max(0.0, timeout_s)
        with self._changed:
            while True:
                snap = self.telemetry.snapshot()
                if condition(snap):
                    return snap
                left = deadline - time.monotonic()
                if left <= 0 or self._stop.is_set():
                    raise LinkTimeout(reason, timeout_s, self.describe_state())
                self._changed.wait(min(left, 0.1))

    # --- threads ---

    def _new_port(self) -> Any:
        port = _open_port(
            self.endpoint, self.source_system, self.source_component, self.connect_timeout_s
        )
        if self._signing_key is not None:
            cb = (lambda _mav, _msgid: True) if self._accept_unsigned else None
            port.setup_signing(
                self._signing_key,
                sign_outgoing=True,
                allow_unsigned_callback=cb,
                link_id=self._signing_link_id,
            )
        return port

    def _lose_locked(self, port: Any, err: BaseException) -> None:
        """Drop a failed transport (caller holds _io_lock); the reader reconnects."""
        if port is not self._port:
            return
        self._port = None
        self._losses += 1
        self._last_error = _describe(err)
        log.warning("%s: link lost: %s", self.endpoint, self._last_error)
        _close_quietly(port)

    def _reader_loop(self) -> None:
        while not self._stop.is_set():
            port = self._port
            if port is None:
                self._reconnect()
                continue
            try:
                with self._io_lock:
                    if port is not self._port:
                        continue
                    msg = port.recv_msg()
            except Exception as e:
                with self._io_lock:
                    self._lose_locked(port, e)
                continue
            if msg is None:
                try:
                    port.select(0.05)
                except Exception:
                    time.sleep(0.01)
                continue
            try:
                self._dispatch(msg)
            except Exception:  # a bad message must never kill the reader
                log.exception("%s: error while dispatching %s", self.endpoint, msg.get_type())

    def _reconnect(self) -> None:
        if self._stop.wait(self.reconnect_period_s):
            return
        try:
            port = self._new_port()
        except Exception as e:
            self._last_error = f"reconnect failed: {_describe(e)}"
            return
        with self._io_lock:
            if self._stop.is_set():
                _close_quietly(port)
                return
            self._port = port
            self._reconnects += 1
        log.info("%s: reconnected", self.endpoint)
        self._hb_wake.set()  # announce ourselves at once

    def _dispatch(self, msg: Any) -> None:
        t_rx = self.clock()
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self._bad_data += 1
            return
        self._received += 1
        if self._raw_hook is not None:
            self._raw_hook("rx", bytes(msg.get_msgbuf()))
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if self._target is None:
            if not is_vehicle_heartbeat(msg):
                return
            if self._fixed_target is not None and src[0] != self._fixed_target:
                return
            self._target = src
        if src[0] != self._target[0]:
            return  # another system on a shared link
        if mtype == "HEARTBEAT" and (src != self._target or not is_vehicle_heartbeat(msg)):
            return  # a companion or GCS of the same system: not the autopilot's heartbeat
        if self._signing_key is None and _carries_signature(msg):
            self._signed_rx += 1
        self.telemetry.update(msg, t_rx)
        with self._waiters_lock:
            waiters = [w for w in self._waiters if mtype in w.types]
        for w in waiters:
            try:
                w.offer(msg)
            except Exception:
                log.exception("%s: waiter predicate failed on %s", self.endpoint, mtype)
        with self._changed:
            self._changed.notify_all()

    def _heartbeat_loop(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if self._hb_wake.is_set() or now >= next_t:
                self._hb_wake.clear()
                if self._port is not None:
                    try:
                        self.send(self.heartbeat_message())
                    except LinkDown:
                        pass
                next_t = max(next_t + self.heartbeat_period_s, now)
                continue
            self._hb_wake.wait(next_t - now)


def _carries_signature(msg: Any) -> bool:
    """A MAVLink 2 packet with the signed flag (whether or not its signature was checked)."""
    buf = msg.get_msgbuf()
    return len(buf) > 2 and buf[0] == 0xFD and bool(buf[2] & 0x01)


def _describe(e: BaseException) -> str:
    text = str(e) or type(e).__name__
    return text if type(e).__name__ in text else f"{type(e).__name__}: {text}"


def _close_quietly(port: Any) -> None:
    try:
        port.close()
    except Exception as e:  # already broken: nothing more to do
        log.debug("closing a failed port: %s", e)


__all__ = [
    "DEFAULT_SERIAL_BAUD",
    "DEFAULT_SOURCE_COMPONENT",
    "DEFAULT_SOURCE_SYSTEM",
    "URL_FORMS",
    "Endpoint",
    "LinkStatus",
    "MavlinkConnection",
    "MessageWaiter",
    "load_signing_key",
    "parse_url",
]
