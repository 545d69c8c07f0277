"""Fault injectors for the end-to-end failsafe tests: a MAVLink TCP proxy and an MJPEG relay.

Both sit between the runtime and the emulator on free loopback ports and are driven by the test:

- :class:`MavlinkProxy` forwards TCP both ways, cut into MAVLink frames (so that whole messages
  are dropped or delayed, never halves). Faults: ``blackhole`` (nothing passes either way, the
  sockets stay open: a radio out of range), ``close_all()`` (connections closed and new ones
  refused: a cable pulled), ``drop_vehicle_msgids`` (messages of these ids from the vehicle are
  dropped: stale telemetry with live heartbeats), ``inject()`` (garbage bytes between frames).
- :class:`MjpegRelay` serves ``/stream.mjpg`` re-emitting the emulator's stream part by part.
  Faults: ``corrupt(n)`` (the next n parts carry undecodable bytes), ``wrong_size(n)`` (the next
  n frames re-encoded at another size), ``disappear()`` (stream closed, new connections refused).

Neither imports lqd_hil: what they do to the bytes is independent of the code under test.
"""

from __future__ import annotations

import contextlib
import http.server
import select
import socket
import threading
import urllib.request
from collections import Counter, deque
from collections.abc import Iterator
from typing import Any

import cv2
import numpy as np

MAV2_STX = 0xFD
MAV1_STX = 0xFE


def split_frames(buf: bytearray) -> Iterator[tuple[int | None, bytes]]:
    """Cut complete items off the front of ``buf``: (msgid, frame) for a MAVLink frame, (None,
    bytes) for bytes before a start marker. Incomplete frames stay in ``buf``."""
    while buf:
        i = 0
        while i < len(buf) and buf[i] not in (MAV2_STX, MAV1_STX):
            i += 1
        if i:
            yield None, bytes(buf[:i])
            del buf[:i]
            continue
        if buf[0] == MAV2_STX:
            if len(buf) < 10:
                return
            n = 12 + buf[1] + (13 if buf[2] & 0x01 else 0)
            msgid = buf[7] | (buf[8] << 8) | (buf[9] << 16)
        else:
            if len(buf) < 6:
                return
            n = 8 + buf[1]
            msgid = buf[5]
        if len(buf) < n:
            return
        frame = bytes(buf[:n])
        del buf[:n]
        yield msgid, frame


class MavlinkProxy:
    """TCP proxy ``127.0.0.1:port`` -> ``upstream`` with switchable faults (see the module doc)."""

    def __init__(self, upstream_port: int, upstream_host: str = "127.0.0.1") -> None:
        self.upstream = (upstream_host, upstream_port)
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.port: int = self._listener.getsockname()[1]
        self.blackhole = False
        self.drop_vehicle_msgids: frozenset[int] = frozenset()
        self.dropped: Counter[int] = Counter()
        self.forwarded: Counter[int] = Counter()
        self.injected_bytes = 0
        self._inject: dict[str, deque[bytes]] = {"down": deque(), "up": deque()}
        self._lock = threading.Lock()
        self._socks: list[socket.socket] = []
        self._stop = threading.Event()
        self._refuse = False
        self._threads = [threading.Thread(target=self._accept, name="proxy-accept", daemon=True)]
        self._threads[0].start()

    @property
    def url(self) -> str:
        return f"tcp:127.0.0.1:{self.port}"

    def inject(self, data: bytes, direction: str = "down") -> None:
        """Queue ``data`` to be written between two frames; ``down`` = vehicle -> runtime."""
        self._inject[direction].append(bytes(data))

    def close_all(self) -> None:
        """Close every connection and refuse new ones (the listener is closed)."""
        self._refuse = True
        with contextlib.suppress(OSError):
            self._listener.shutdown(socket.SHUT_RDWR)  # wakes the blocked accept()
        with contextlib.suppress(OSError):
            self._listener.close()
        with self._lock:
            socks, self._socks = self._socks, []
        for s in socks:
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            s.close()

    def stop(self) -> None:
        self._stop.set()
        self.close_all()
        for t in self._threads:
            t.join(2.0)

    def _accept(self) -> None:
        while not self._stop.is_set() and not self._refuse:
            try:
                client, _ = self._listener.accept()
            except OSError:
                return
            try:
                upstream = socket.create_connection(self.upstream, timeout=2.0)
            except OSError:
                client.close()
                continue
            with self._lock:
                self._socks += [client, upstream]
            for src, dst, direction in ((upstream, client, "down"), (client, upstream, "up")):
                t = threading.Thread(target=self._pump, args=(src, dst, direction),
                                     name=f"proxy-{direction}", daemon=True)
                t.start()
                self._threads.append(t)

    def _pump(self, src: socket.socket, dst: socket.socket, direction: str) -> None:
        buf = bytearray()
        pending = self._inject[direction]
        try:
            while not self._stop.is_set():
                r, _, _ = select.select([src], [], [], 0.05)
                if r:
                    data = src.recv(65536)
                    if not data:
                        break
                    buf += data
                for msgid, chunk in split_frames(buf):
                    while pending:
                        garbage = pending.popleft()
                        dst.sendall(garbage)
                        self.injected_bytes += len(garbage)
                    if self.blackhole:
                        continue
                    if (direction == "down" and msgid is not None
                            and msgid in self.drop_vehicle_msgids):
                        self.dropped[msgid] += 1
                        continue
                    dst.sendall(chunk)
                    if msgid is not None:
                        self.forwarded[msgid] += 1
        except (OSError, ValueError):  # closed under us (ValueError: select on a closed fd)
            pass
        finally:
            for s in (src, dst):
                with contextlib.suppress(OSError):
                    s.shutdown(socket.SHUT_RDWR)


class MjpegRelay:
    """``http://127.0.0.1:port/stream.mjpg`` re-serving ``upstream_url`` with switchable faults."""

    def __init__(self, upstream_url: str, seed: int) -> None:
        self.upstream_url = upstream_url
        self.rng = np.random.default_rng(seed)
        self._lock = threading.Lock()
        self._corrupt = 0
        self._wrong_size = 0
        self.gone = threading.Event()
        self.parts_sent = 0
        self.corrupted_sent = 0
        self.wrong_size_sent = 0
        relay = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def log_message(self, format: str, *args: Any) -> None:
                pass

            def do_GET(self) -> None:
                if relay.gone.is_set() or self.path != "/stream.mjpg":
                    self.send_error(404)
                    return
                relay._serve(self)

        self._server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._server.daemon_threads = True
        self.port: int = self._server.server_address[1]
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.05},
                                        name="mjpeg-relay", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/stream.mjpg"

    def corrupt(self, n: int) -> None:
        with self._lock:
            self._corrupt += n

    def wrong_size(self, n: int) -> None:
        with self._lock:
            self._wrong_size += n

    def disappear(self) -> None:
        """The camera goes away: open streams end, new connections are refused."""
        self.gone.set()
        self._server.shutdown()
        self._server.server_close()

    def stop(self) -> None:
        if not self.gone.is_set():
            self.disappear()
        self._thread.join(2.0)

    def _next_part(self, jpeg: bytes) -> bytes:
        with self._lock:
            if self._corrupt:
                self._corrupt -= 1
                self.corrupted_sent += 1
                # A JPEG start marker followed by noise: no decoder can make a frame of it.
                return b"\xff\xd8" + self.rng.integers(0, 256, len(jpeg) - 2, dtype=np.uint8).tobytes()
            if self._wrong_size:
                self._wrong_size -= 1
                self.wrong_size_sent += 1
                img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
                small = cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2))
                return bytes(cv2.imencode(".jpg", small)[1].tobytes())
        return jpeg

    def _serve(self, h: http.server.BaseHTTPRequestHandler) -> None:
        try:
            up = urllib.request.urlopen(self.upstream_url, timeout=3)
        except OSError:
            h.send_error(502)
            return
        with up:
            h.send_response(200)
            h.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
            h.send_header("Connection", "close")
            h.end_headers()
            try:
                while not self.gone.is_set():
                    length = None
                    while True:
                        line = up.readline()
                        if not line:
                            return
                        line = line.strip()
                        if line.lower().startswith(b"content-length:"):
                            length = int(line.split(b":", 1)[1])
                        elif not line and length is not None:
                            break
                    jpeg = up.read(length)
                    part = self._next_part(jpeg)
                    h.wfile.write(b"--frame\r\nContent-Type: image/jpeg\r\n"
                                  + f"Content-Length: {len(part)}\r\n\r\n".encode() + part + b"\r\n")
                    h.wfile.flush()
                    self.parts_sent += 1
            except OSError:
                return
