"""HTTP server of the emulator's camera: MJPEG stream, single frames, ground truth, occlusion.

Endpoints (GET):

- ``/stream.mjpg``: ``multipart/x-mixed-replace; boundary=frame``; each part is
  ``--frame CRLF Content-Type: image/jpeg CRLF Content-Length: N CRLF [frame headers] CRLF
  <jpeg> CRLF``. This is the layout FFmpeg's ``mpjpeg`` demuxer (used by
  ``cv2.VideoCapture(url)``) parses: it picks the demuxer from the ``multipart/x-mixed-replace``
  content type, reads the boundary from it, uses ``Content-Length`` to cut the JPEG out without
  scanning for the boundary, and skips the other part headers.
- ``/frame.jpg``: the current frame as one JPEG (with the same frame headers).
- ``/truth``: ``truth_fn()`` as JSON.
- ``/occlude?on=1|0``: calls ``occlude_fn(True|False)``; answers ``{"occluded": true|false}``.

Fan-out: one producer thread calls ``frame_fn`` ``fps`` times a second while at least one stream
is open, builds the MJPEG part once and hands the same bytes to every stream client. Each client
has its own thread that sends the newest part when it is ready for one: a slow client skips
parts, one that takes no part for ``client_timeout_s`` is dropped, and no client's socket can slow
the producer or another client. At most ``max_streams`` streams at once; beyond, ``503``.

``frame_fn`` returns the JPEG bytes, or ``(jpeg, headers)`` where ``headers`` (a mapping) are
added to the frame's part and to ``/frame.jpg`` (the emulator sends the simulation times of the
frame this way). The server runs in its own thread (stdlib ThreadingHTTPServer, one thread per
client); :meth:`CameraServer.stop` ends the streams, closes the socket and joins the threads.

This module must not import lqd_hil.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import socket
import threading
import time
from collections.abc import Callable, Mapping
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any
from urllib.parse import parse_qs, urlsplit

from .netguard import LISTEN_BACKLOG, AcceptBackoff, transient_accept_error

__all__ = ["DEFAULT_CLIENT_TIMEOUT_S", "DEFAULT_FPS", "DEFAULT_MAX_STREAMS", "CameraServer", "FrameResult"]

_log = logging.getLogger(__name__)
_BOUNDARY = "frame"

#: MJPEG frames per second by default
DEFAULT_FPS = 25.0
#: streams served at once by default; one more is answered with 503
DEFAULT_MAX_STREAMS = 16
#: a stream client that cannot take one frame for this long (s) is dropped
DEFAULT_CLIENT_TIMEOUT_S = 2.0

#: what ``frame_fn`` returns: JPEG bytes, or JPEG bytes and headers for that frame
FrameResult = bytes | tuple[bytes, Mapping[str, str]]


def _json_safe(obj: object) -> object:
    """NaN and infinities (e.g. the pixel of a pylon behind the camera) as null: strict JSON."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


def _split_frame(result: FrameResult) -> tuple[bytes, Mapping[str, str]]:
    if isinstance(result, tuple):
        return result[0], result[1]
    return result, {}


class _Server(ThreadingHTTPServer):
    daemon_threads = False
    block_on_close = True
    allow_reuse_address = True
    request_queue_size = LISTEN_BACKLOG
    owner: CameraServer
    backoff: AcceptBackoff

    def get_request(self) -> tuple[socket.socket, Any]:
        # serve_forever() retries as soon as the listening socket is readable: after a failed
        # accept (out of file descriptors) wait first, or the loop spins
        try:
            conn = super().get_request()
        except OSError as exc:
            if not transient_accept_error(exc):
                self.owner.stopping.wait(self.backoff.failed(exc))
            raise
        self.backoff.succeeded()
        return conn


class _Handler(BaseHTTPRequestHandler):
    server: _Server
    timeout = 5.0  # socket timeout while reading the request and answering it
    protocol_version = "HTTP/1.0"

    def log_message(self, format: str, *args: Any) -> None:
        _log.debug("%s - %s", self.address_string(), format % args)

    def _send(self, code: int, body: bytes, ctype: str,
              headers: Mapping[str, str] | None = None) -> None:
        self.send_response(code)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-cache")
        for name, value in (headers or {}).items():
            self.send_header(name, value)
        self.end_headers()
        self.wfile.write(body)

    def _json(self, code: int, obj: object, headers: Mapping[str, str] | None = None) -> None:
        self._send(code, json.dumps(obj, allow_nan=False).encode(), "application/json", headers)

    def do_GET(self) -> None:
        owner = self.server.owner
        url = urlsplit(self.path)
        try:
            if url.path == "/stream.mjpg":
                self._stream(owner)
            elif url.path == "/frame.jpg":
                jpeg, headers = _split_frame(owner.frame_fn())
                self._send(200, jpeg, "image/jpeg", headers)
            elif url.path == "/truth":
                self._json(200, _json_safe(owner.truth_fn()))
            elif url.path == "/occlude":
                values = parse_qs(url.query).get("on", [])
                if len(values) != 1 or values[0] not in ("0", "1"):
                    self._json(400, {"error": "use /occlude?on=1 or /occlude?on=0"})
                    return
                on = values[0] == "1"
                owner.occlude_fn(on)
                self._json(200, {"occluded": on})
            else:
                self._json(404, {"error": f"no such endpoint {url.path!r}",
                                 "endpoints": ["/stream.mjpg", "/frame.jpg", "/truth",
                                               "/occlude?on=1|0"]})
        except (BrokenPipeError, ConnectionResetError, TimeoutError):
            pass  # the client went away
        except Exception as exc:  # a failing callback must not kill the server
            _log.warning("camera server: %s failed: %r", url.path, exc)
            try:
                self._json(500, {"error": repr(exc)})
            except OSError:
                pass

    do_POST = do_GET

    def _stream(self, owner: CameraServer) -> None:
        if not owner._join(self.connection):
            self._json(503, {"error": f"too many camera streams: at most {owner.max_streams} "
                                      "at once (lqd-sitl --camera-max-streams)"},
                       {"Retry-After": "1"})
            return
        try:
            self.connection.settimeout(owner.client_timeout_s)
            self.send_response(200)
            self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={_BOUNDARY}")
            self.send_header("Cache-Control", "no-cache, no-store")
            self.send_header("Pragma", "no-cache")
            self.send_header("Connection", "close")
            self.end_headers()
            seq = owner._seq
            while True:
                part, seq = owner._next_part(seq)
                if part is None:
                    break
                self.wfile.write(part)
        except TimeoutError:
            owner._count("dropped")
            _log.info("camera server: dropped %s: took no frame for %.1f s",
                      self.address_string(), owner.client_timeout_s)
        finally:
            owner._leave(self.connection)


class CameraServer:
    """Serves the camera endpoints on ``host:port`` (``port=0`` picks a free port).

    Args:
        host: address to bind, e.g. "127.0.0.1".
        port: TCP port; 0 = any free port, read the bound one from :attr:`port` after start().
        frame_fn: returns the current frame: JPEG bytes, or (JPEG bytes, headers).
        truth_fn: returns a JSON-serialisable dict (pose, bearing and range to the pylon...).
        occlude_fn: switches the pylon occlusion on (True) or off (False).
        fps: frame rate of the MJPEG stream (every stream gets the same frames).
        max_streams: streams served at once; one more is answered with 503.
        client_timeout_s: a stream client that takes no frame for this long is dropped.
    """

    def __init__(
        self,
        host: str,
        port: int,
        frame_fn: Callable[[], FrameResult],
        truth_fn: Callable[[], dict[str, Any]],
        occlude_fn: Callable[[bool], None],
        fps: float = DEFAULT_FPS,
        *,
        max_streams: int = DEFAULT_MAX_STREAMS,
        client_timeout_s: float = DEFAULT_CLIENT_TIMEOUT_S,
    ) -> None:
        if not 0 <= int(port) <= 65535:
            raise ValueError(f"port must be 0..65535, got {port}")
        if not (math.isfinite(fps) and 0.1 <= fps <= 200.0):
            raise ValueError(f"fps must be 0.1..200, got {fps}")
        if not 1 <= int(max_streams) <= 1000:
            raise ValueError(f"max_streams must be 1..1000, got {max_streams}")
        if not (math.isfinite(client_timeout_s) and client_timeout_s > 0):
            raise ValueError(f"client_timeout_s must be positive, got {client_timeout_s}")
        self.host = host
        self._requested_port = int(port)
        self.frame_fn = frame_fn
        self.truth_fn = truth_fn
        self.occlude_fn = occlude_fn
        self.fps = float(fps)
        self.max_streams = int(max_streams)
        self.client_timeout_s = float(client_timeout_s)
        self.stopping = threading.Event()
        #: counts: "frames" produced for the streams, streams "refused" (503) and "dropped"
        self.stats = {"frames": 0, "refused": 0, "dropped": 0}
        self._cond = threading.Condition()
        self._seq = 0
        self._part = b""
        self._streams: set[socket.socket] = set()
        self._server: _Server | None = None
        self._thread: threading.Thread | None = None
        self._producer: threading.Thread | None = None

    @property
    def port(self) -> int:
        """The bound TCP port (valid after start())."""
        if self._server is None:
            return self._requested_port
        return int(self._server.server_address[1])

    @property
    def url(self) -> str:
        """Base URL, e.g. ``http://127.0.0.1:8080``."""
        return f"http://{self.host}:{self.port}"

    @property
    def streams(self) -> int:
        """Streams being served now."""
        with self._cond:
            return len(self._streams)

    def start(self) -> None:
        """Bind and serve in a background thread. Raises OSError if the port is taken."""
        if self._server is not None:
            raise RuntimeError("CameraServer already started")
        self.stopping.clear()
        server = _Server((self.host, self._requested_port), _Handler)
        server.owner = self
        server.backoff = AcceptBackoff(f"camera server on port {server.server_address[1]}", _log)
        self._server = server
        self._thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.1},
                                        name=f"camera-http-{self.port}", daemon=True)
        self._producer = threading.Thread(target=self._produce, name=f"camera-frames-{self.port}",
                                          daemon=True)
        self._thread.start()
        self._producer.start()

    def stop(self) -> None:
        """End all streams, stop serving, close the socket and join the threads. Idempotent."""
        server, thread = self._server, self._thread
        if server is None:
            return
        self.stopping.set()
        with self._cond:
            self._cond.notify_all()
            streams = list(self._streams)
        for sock in streams:  # a client thread blocked in a send returns at once
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
        server.shutdown()
        server.server_close()  # joins the per-client threads (block_on_close)
        for t in (thread, self._producer):
            if t is not None:
                t.join(timeout=5.0)
        self._server = None
        self._thread = None
        self._producer = None

    def __enter__(self) -> CameraServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- fan-out ------------------------------------------------------------------------------
    def _count(self, what: str) -> None:
        with self._cond:
            self.stats[what] += 1

    def _join(self, sock: socket.socket) -> bool:
        with self._cond:
            if len(self._streams) >= self.max_streams:
                self.stats["refused"] += 1
                return False
            self._streams.add(sock)
            self._cond.notify_all()  # wakes the producer
            return True

    def _leave(self, sock: socket.socket) -> None:
        with self._cond:
            self._streams.discard(sock)

    def _next_part(self, seq: int) -> tuple[bytes | None, int]:
        """The newest part after ``seq`` (waits for it); (None, seq) once stopping."""
        with self._cond:
            while self._seq == seq and not self.stopping.is_set():
                self._cond.wait(1.0)
            if self.stopping.is_set():
                return None, seq
            return self._part, self._seq

    def _produce(self) -> None:
        """Calls frame_fn at ``fps`` while a stream is open and publishes the part."""
        period = 1.0 / self.fps
        failing = False
        while not self.stopping.is_set():
            with self._cond:
                while not self._streams and not self.stopping.is_set():
                    self._cond.wait()
            next_t = time.monotonic()
            while not self.stopping.is_set() and self._streams:
                try:
                    jpeg, headers = _split_frame(self.frame_fn())
                except Exception as exc:  # keep serving; say so once per failing stretch
                    if not failing:
                        _log.warning("camera server: frame_fn failed: %r", exc)
                    failing = True
                else:
                    if failing:
                        _log.warning("camera server: frame_fn works again")
                    failing = False
                    extra = "".join(f"{k}: {v}\r\n" for k, v in headers.items())
                    part = (f"--{_BOUNDARY}\r\nContent-Type: image/jpeg\r\n"
                            f"Content-Length: {len(jpeg)}\r\n{extra}\r\n").encode() + jpeg + b"\r\n"
                    with self._cond:
                        self._part = part
                        self._seq += 1
                        self.stats["frames"] += 1
                        self._cond.notify_all()
                next_t += period
                delay = next_t - time.monotonic()
                if delay < -period:  # fell behind: do not try to catch up
                    next_t = time.monotonic()
                    delay = 0.0
                if delay > 0:
                    self.stopping.wait(delay)
