"""MAVLink transports of the emulator: TCP server, UDP server and a pseudo-terminal serial port.

Like ArduPilot's SERIALn ports, every connected peer is its own link with its own MAVLink parser,
sequence numbers, signing state and message intervals. All sockets are non-blocking and served
from one ``selectors`` loop in the emulator's thread (``MavlinkServer.poll``).

- TCP: a listening socket (backlog ``LISTEN_BACKLOG``); each accepted connection is a link. A
  client that does not read is dropped once 1 MiB is queued for it. When ``accept()`` fails (out
  of file descriptors) the socket is left out of the poll for a growing back-off, and the failure
  is logged at a bounded rate (:class:`sitl.netguard.AcceptBackoff`).
- UDP: one socket; each peer address whose first datagram holds a valid MAVLink message is a
  link (replies go to it). A peer that sends nothing for ``udp_peer_timeout_s`` (wall clock) is
  dropped; at most ``max_udp_peers`` at once (new peers beyond are ignored until one expires).
- Serial: ``os.openpty``; the slave side (``pty_path``) is a real tty that pyserial opens. Bytes
  the other side does not read are dropped, as on a UART.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import selectors
import socket
import termios
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .netguard import LISTEN_BACKLOG, AcceptBackoff, transient_accept_error

log = logging.getLogger("sitl.mavlink")

MAX_TX_QUEUE_BYTES = 1 << 20
RECV_CHUNK = 65536
#: a UDP peer that sends nothing for this long (s, wall clock) is no longer a link
UDP_PEER_TIMEOUT_S = 10.0
#: UDP peers served at once
MAX_UDP_PEERS = 16
#: first byte of a MAVLink 1 / MAVLink 2 frame
_MAVLINK_MAGIC = (0xFE, 0xFD)
#: 10 us units from 2015-01-01, the MAVLink 2 signing timestamp epoch
SIGNING_EPOCH_UNIX_S = 1420070400


def signing_timestamp_now() -> int:
    return int((time.time() - SIGNING_EPOCH_UNIX_S) * 100_000)


class TransportError(OSError):
    """A port could not be opened (in use, no permission, no pty support)."""


class _LinkFile:
    """File-like adapter pymavlink writes packed messages into."""

    __slots__ = ("_link",)

    def __init__(self, link: Link) -> None:
        self._link = link

    def write(self, data: bytes) -> None:
        self._link.write(data)


class Link:
    """One peer: parser, encoder, per-link message intervals, output queue."""

    def __init__(self, server: MavlinkServer, kind: str, name: str, link_id: int) -> None:
        self.server = server
        self.kind = kind
        self.name = name
        self.link_id = link_id
        self.closed = False
        self.mav = mavlink2.MAVLink(_LinkFile(self), srcSystem=server.sysid, srcComponent=1)
        self.mav.robust_parsing = True
        if server.signing_key is not None:
            self.mav.signing.secret_key = server.signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = link_id & 0xFF
            self.mav.signing.timestamp = signing_timestamp_now()
            self.mav.signing.allow_unsigned_callback = _allow_unsigned
        #: msgid -> interval in seconds of simulation time (absent: not streamed)
        self.intervals_s: dict[int, float] = dict(server.default_intervals_s)
        #: msgid -> next due time (simulation seconds)
        self.next_due_s: dict[int, float] = {}
        self.rx_messages = 0
        self.rx_bad = 0
        self.tx_bytes = 0

    # subclasses implement
    def write(self, data: bytes) -> None:
        raise NotImplementedError

    def close(self) -> None:
        self.closed = True

    def feed(self, data: bytes) -> list[Any]:
        """Parse received bytes; returns good messages, counts bad ones."""
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception as exc:  # robust_parsing should prevent this; never let a peer crash us
            log.debug("%s: parser error %s", self.name, exc)
            self.mav.buf = bytearray()
            self.mav.buf_index = 0
            self.rx_bad += 1
            return []
        good = []
        for m in msgs:
            if m.get_type() in ("BAD_DATA", "UNKNOWN"):
                self.rx_bad += 1
                continue
            good.append(m)
        self.rx_messages += len(good)
        return good

    def set_interval(self, msgid: int, interval_s: float, now_s: float) -> None:
        if interval_s <= 0:
            self.intervals_s.pop(msgid, None)
            self.next_due_s.pop(msgid, None)
        else:
            self.intervals_s[msgid] = interval_s
            self.next_due_s[msgid] = now_s


def _allow_unsigned(_mav: Any, msgid: int) -> bool:
    # ArduPilot accepts only RADIO_STATUS unsigned once signing is on
    return bool(msgid == mavlink2.MAVLINK_MSG_ID_RADIO_STATUS)


class _StreamLink(Link):
    """A link over a non-blocking stream fd (TCP socket or pty master)."""

    def __init__(self, server: MavlinkServer, kind: str, name: str, link_id: int,
                 drop_when_full: bool) -> None:
        super().__init__(server, kind, name, link_id)
        self._tx = bytearray()
        self._drop_when_full = drop_when_full

    def _raw_write(self, data: bytes | bytearray) -> int:
        raise NotImplementedError

    def write(self, data: bytes) -> None:
        if self.closed:
            return
        if self._tx:
            self._tx += data
        else:
            try:
                n = self._raw_write(data)
            except BlockingIOError:
                n = 0
            except OSError:
                self.server.drop(self, "write failed")
                return
            self.tx_bytes += n
            if n < len(data):
                self._tx += data[n:]
        if len(self._tx) > MAX_TX_QUEUE_BYTES:
            if self._drop_when_full:
                self._tx.clear()
            else:
                self.server.drop(self, "peer does not read (tx queue full)")
                return
        self.server.want_write(self, bool(self._tx))

    def flush(self) -> None:
        if not self._tx or self.closed:
            return
        try:
            n = self._raw_write(self._tx)
        except BlockingIOError:
            return
        except OSError:
            self.server.drop(self, "write failed")
            return
        self.tx_bytes += n
        del self._tx[:n]
        self.server.want_write(self, bool(self._tx))


class TcpLink(_StreamLink):
    def __init__(self, server: MavlinkServer, sock: socket.socket, addr: Any,
                 link_id: int) -> None:
        super().__init__(server, "tcp", f"tcp:{addr[0]}:{addr[1]}", link_id, False)
        self.sock = sock

    def fileno(self) -> int:
        return self.sock.fileno()

    def _raw_write(self, data: bytes | bytearray) -> int:
        return self.sock.send(data)

    def read(self) -> bytes:
        return self.sock.recv(RECV_CHUNK)

    def close(self) -> None:
        super().close()
        with contextlib.suppress(OSError):
            self.sock.close()


class PtyLink(_StreamLink):
    """Serial port emulated by a pseudo-terminal; ``path`` is the tty a client opens."""

    def __init__(self, server: MavlinkServer, link_id: int) -> None:
        try:
            master, slave = os.openpty()
        except OSError as exc:
            raise TransportError(f"cannot open a pseudo-terminal: {exc.strerror}") from None
        tty.setraw(slave, termios.TCSANOW)
        os.set_blocking(master, False)
        self.master = master
        self.slave = slave  # kept open so the master never sees EIO while no client is attached
        self.path = os.ttyname(slave)
        super().__init__(server, "serial", f"serial:{self.path}", link_id, True)

    def fileno(self) -> int:
        return self.master

    def _raw_write(self, data: bytes | bytearray) -> int:
        return os.write(self.master, data)

    def read(self) -> bytes:
        return os.read(self.master, RECV_CHUNK)

    def close(self) -> None:
        super().close()
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)


class UdpLink(Link):
    def __init__(self, server: MavlinkServer, sock: socket.socket, addr: Any,
                 link_id: int) -> None:
        super().__init__(server, "udp", f"udp:{addr[0]}:{addr[1]}", link_id)
        self.sock = sock
        self.addr = addr
        self.last_rx = time.monotonic()

    def write(self, data: bytes) -> None:
        if self.closed:
            return
        try:
            self.tx_bytes += self.sock.sendto(data, self.addr)
        except OSError:
            pass  # datagram lost, as on a radio link


@dataclass(frozen=True, slots=True)
class Endpoints:
    """What the server listens on (ports actually bound)."""

    host: str
    tcp_port: int | None
    udp_port: int | None
    pty_path: str | None


class MavlinkServer:
    """All MAVLink links of the vehicle; ``poll`` returns received messages with their link."""

    def __init__(self, sysid: int, host: str, tcp_port: int | None, udp_port: int | None,
                 serial_pty: bool, signing_key: bytes | None,
                 default_intervals_s: dict[int, float], *,
                 udp_peer_timeout_s: float = UDP_PEER_TIMEOUT_S,
                 max_udp_peers: int = MAX_UDP_PEERS) -> None:
        if not (udp_peer_timeout_s > 0 and max_udp_peers >= 1):
            raise ValueError("udp_peer_timeout_s must be positive and max_udp_peers >= 1")
        self.sysid = sysid
        self.udp_peer_timeout_s = float(udp_peer_timeout_s)
        self.max_udp_peers = int(max_udp_peers)
        #: datagrams from unknown addresses that held no valid MAVLink message
        self.udp_rejected = 0
        #: datagrams from new peers ignored because ``max_udp_peers`` links exist
        self.udp_refused = 0
        self._next_refused_log = 0.0
        self._next_expiry = 0.0
        self.signing_key = signing_key
        self.default_intervals_s = default_intervals_s
        self.links: list[Link] = []
        self._next_link_id = 0
        self._sel = selectors.DefaultSelector()
        self._tcp: socket.socket | None = None
        self._udp: socket.socket | None = None
        self._udp_links: dict[Any, UdpLink] = {}
        self.on_close: Callable[[Link], None] | None = None
        self.pty: PtyLink | None = None
        self.accept_backoff = AcceptBackoff("MAVLink TCP server", log)
        self._tcp_paused_until: float | None = None
        try:
            if tcp_port is not None:
                self._tcp = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                self._tcp.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self._tcp.bind((host, tcp_port))
                self._tcp.listen(LISTEN_BACKLOG)
                self._tcp.setblocking(False)
                self._sel.register(self._tcp, selectors.EVENT_READ, ("tcp-listen", None))
            if udp_port is not None:
                self._udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._udp.bind((host, udp_port))
                self._udp.setblocking(False)
                self._sel.register(self._udp, selectors.EVENT_READ, ("udp", None))
            if serial_pty:
                self.pty = PtyLink(self, self._take_link_id())
                self.links.append(self.pty)
                self._sel.register(self.pty.master, selectors.EVENT_READ, ("stream", self.pty))
        except OSError as exc:
            self.close()
            if isinstance(exc, TransportError):
                raise
            raise TransportError(f"cannot open MAVLink port on {host}: {exc.strerror}") from None
        self.endpoints = Endpoints(
            host=host,
            tcp_port=self._tcp.getsockname()[1] if self._tcp else None,
            udp_port=self._udp.getsockname()[1] if self._udp else None,
            pty_path=self.pty.path if self.pty else None,
        )
        self.accept_backoff.name = f"MAVLink TCP server on {host}:{self.endpoints.tcp_port}"

    def _take_link_id(self) -> int:
        self._next_link_id += 1
        return self._next_link_id

    def want_write(self, link: Link, on: bool) -> None:
        if link.closed or not isinstance(link, TcpLink | PtyLink):
            return
        fd = link.fileno()
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if on else 0)
        with contextlib.suppress(KeyError, ValueError):
            if self._sel.get_key(fd).events != events:
                self._sel.modify(fd, events, ("stream", link))

    def drop(self, link: Link, why: str) -> None:
        if link.closed:
            return
        log.info("closing %s: %s", link.name, why)
        if isinstance(link, TcpLink | PtyLink):
            with contextlib.suppress(KeyError, ValueError, OSError):
                self._sel.unregister(link.fileno())
        link.close()
        if link in self.links:
            self.links.remove(link)
        if isinstance(link, UdpLink):
            self._udp_links.pop(link.addr, None)
        if self.on_close is not None:
            self.on_close(link)

    def poll(self, timeout_s: float) -> list[tuple[Link, Any]]:
        """Wait up to ``timeout_s`` for traffic; return (link, message) pairs in arrival order."""
        out: list[tuple[Link, Any]] = []
        now = time.monotonic()
        if self._tcp_paused_until is not None and self._tcp is not None:
            if now >= self._tcp_paused_until:
                self._tcp_paused_until = None
                self._sel.register(self._tcp, selectors.EVENT_READ, ("tcp-listen", None))
            else:
                timeout_s = min(timeout_s, self._tcp_paused_until - now)
        if self._udp_links and now >= self._next_expiry:
            self._expire_udp_peers(now)
        for key, mask in self._sel.select(max(0.0, timeout_s)):
            kind, link = key.data
            if kind == "tcp-listen":
                self._accept()
            elif kind == "udp":
                self._read_udp(out)
            elif kind == "stream":
                if mask & selectors.EVENT_WRITE:
                    link.flush()
                if mask & selectors.EVENT_READ and not link.closed:
                    self._read_stream(link, out)
        return out

    def _accept(self) -> None:
        assert self._tcp is not None
        while True:
            try:
                sock, addr = self._tcp.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                if transient_accept_error(exc):
                    continue
                # the pending connection stays queued, so the socket stays readable: leave it
                # out of the poll for a while instead of spinning on it
                delay = self.accept_backoff.failed(exc)
                self._sel.unregister(self._tcp)
                self._tcp_paused_until = time.monotonic() + delay
                return
            self.accept_backoff.succeeded()
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            link = TcpLink(self, sock, addr, self._take_link_id())
            self.links.append(link)
            self._sel.register(sock, selectors.EVENT_READ, ("stream", link))
            log.info("connected %s", link.name)

    def _read_stream(self, link: Any, out: list[tuple[Link, Any]]) -> None:
        try:
            data = link.read()
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            if isinstance(link, PtyLink) and exc.errno == errno.EIO:
                return  # no client on the tty right now
            self.drop(link, f"read failed: {exc}")
            return
        if not data:
            if isinstance(link, TcpLink):
                self.drop(link, "peer closed")
            return
        out.extend((link, m) for m in link.feed(data))

    def _read_udp(self, out: list[tuple[Link, Any]]) -> None:
        assert self._udp is not None
        for _ in range(256):
            try:
                data, addr = self._udp.recvfrom(RECV_CHUNK)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            link = self._udp_links.get(addr)
            if link is not None:
                link.last_rx = time.monotonic()
                out.extend((link, m) for m in link.feed(data))
                continue
            out.extend(self._new_udp_peer(addr, data))

    def _new_udp_peer(self, addr: Any, data: bytes) -> list[tuple[Link, Any]]:
        """A datagram from an unknown address: a new link if it holds a valid message and the
        bound allows one."""
        if len(data) < 8 or data[0] not in _MAVLINK_MAGIC:
            self.udp_rejected += 1
            return []
        if len(self._udp_links) >= self.max_udp_peers:
            self.udp_refused += 1
            now = time.monotonic()
            if now >= self._next_refused_log:
                log.warning("UDP: %d peers already (the limit), ignoring %s:%s (%d ignored so "
                            "far)", self.max_udp_peers, addr[0], addr[1], self.udp_refused)
                self._next_refused_log = now + 10.0
            return []
        assert self._udp is not None
        link = UdpLink(self, self._udp, addr, self._take_link_id())
        msgs = link.feed(data)
        if not msgs:  # garbage, or (with signing) not signed with the key
            self.udp_rejected += 1
            return []
        self._udp_links[addr] = link
        self.links.append(link)
        log.info("UDP peer %s", link.name)
        return [(link, m) for m in msgs]

    def _expire_udp_peers(self, now: float) -> None:
        self._next_expiry = now + min(1.0, self.udp_peer_timeout_s / 4)
        for link in list(self._udp_links.values()):
            if now - link.last_rx > self.udp_peer_timeout_s:
                self.drop(link, f"nothing received for {self.udp_peer_timeout_s:g} s")

    def close(self) -> None:
        for link in list(self.links):
            link.close()
        self.links.clear()
        for s in (self._tcp, self._udp):
            if s is not None:
                with contextlib.suppress(OSError):
                    s.close()
        with contextlib.suppress(Exception):
            self._sel.close()
