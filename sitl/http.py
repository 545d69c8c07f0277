"""HTTP server of the emulator's camera: MJPEG stream, single frames, ground truth, occlusion.

Endpoints (GET):

- ``/stream.mjpg``: ``multipart/x-mixed-replace; boundary=frame``; each part is
  ``--frame CRLF Content-Type: image/jpeg CRLF Content-Length: N CRLF CRLF <jpeg> CRLF``. This is
  the layout FFmpeg's ``mpjpeg`` demuxer (used by ``cv2.VideoCapture(url)``) parses: it picks the
  demuxer from the ``multipart/x-mixed-replace`` content type, reads the boundary from it, and
  uses ``Content-Length`` to cut the JPEG out without scanning for the boundary.
- ``/frame.jpg``: the current frame as one JPEG.
- ``/truth``: ``truth_fn()`` as JSON.
- ``/occlude?on=1|0``: calls ``occlude_fn(True|False)``; answers ``{"occluded": true|false}``.

``frame_fn`` is called once per part and per client, so it should return the latest encoded frame
rather than render one. The server runs in its own thread (stdlib ThreadingHTTPServer, one thread
per client); :meth:`CameraServer.stop` ends the streams, closes the socket and joins the threads.

This module must not import lqd_hil.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any
from urllib.parse import parse_qs, urlsplit

__all__ = ["CameraServer"]

_log = logging.getLogger(__name__)
_BOUNDARY = "frame"


def _json_safe(obj: object) -> object:
    """NaN and infinities (e.g. the pixel of a pylon behind the camera) as null: strict JSON."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


class _Server(ThreadingHTTPServer):
    daemon_threads = False
    block_on_close = True
    allow_reuse_address = True
    owner: CameraServer


class _Handler(BaseHTTPRequestHandler):
    server: _Server
    timeout = 5.0  # socket timeout: a client that stops reading cannot hold a thread for ever
    protocol_version = "HTTP/1.0"

    def log_message(self, format: str, *args: Any) -> None:
        _log.debug("%s - %s", self.address_string(), format % args)

    def _send(self, code: int, body: bytes, ctype: str) -> None:
        self.send_response(code)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-cache")
        self.end_headers()
        self.wfile.write(body)

    def _json(self, code: int, obj: object) -> None:
        self._send(code, json.dumps(obj, allow_nan=False).encode(), "application/json")

    def do_GET(self) -> None:
        owner = self.server.owner
        url = urlsplit(self.path)
        try:
            if url.path == "/stream.mjpg":
                self._stream(owner)
            elif url.path == "/frame.jpg":
                self._send(200, owner.frame_fn(), "image/jpeg")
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
        self.send_response(200)
        self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={_BOUNDARY}")
        self.send_header("Cache-Control", "no-cache, no-store")
        self.send_header("Pragma", "no-cache")
        self.send_header("Connection", "close")
        self.end_headers()
        period = 1.0 / owner.fps
        next_t = time.monotonic()
        while not owner.stopping.is_set():
            jpeg = owner.frame_fn()
            head = (f"--{_BOUNDARY}\r\nContent-Type: image/jpeg\r\n"
                    f"Content-Length: {len(jpeg)}\r\n\r\n").encode()
            self.wfile.write(head + jpeg + b"\r\n")
            self.wfile.flush()
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -period:  # fell behind (slow client): do not try to catch up
                next_t = time.monotonic()
                delay = 0.0
            if delay > 0 and owner.stopping.wait(delay):
                break


class CameraServer:
    """Serves the camera endpoints on ``host:port`` (``port=0`` picks a free port).

    Args:
        host: address to bind, e.g. "127.0.0.1".
        port: TCP port; 0 = any free port, read the bound one from :attr:`port` after start().
        frame_fn: returns the current frame as JPEG bytes.
        truth_fn: returns a JSON-serialisable dict (pose, bearing and range to the pylon...).
        occlude_fn: switches the pylon occlusion on (True) or off (False).
        fps: frame rate of the MJPEG stream per client.
    """

    def __init__(
        self,
        host: str,
        port: int,
        frame_fn: Callable[[], bytes],
        truth_fn: Callable[[], dict[str, Any]],
        occlude_fn: Callable[[bool], None],
        fps: float = 25.0,
    ) -> None:
        if not 0 <= int(port) <= 65535:
            raise ValueError(f"port must be 0..65535, got {port}")
        if not (math.isfinite(fps) and 0.1 <= fps <= 200.0):
            raise ValueError(f"fps must be 0.1..200, got {fps}")
        self.host = host
        self._requested_port = int(port)
        self.frame_fn = frame_fn
        self.truth_fn = truth_fn
        self.occlude_fn = occlude_fn
        self.fps = float(fps)
        self.stopping = threading.Event()
        self._server: _Server | None = None
        self._thread: threading.Thread | None = None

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

    def start(self) -> None:
        """Bind and serve in a background thread. Raises OSError if the port is taken."""
        if self._server is not None:
            raise RuntimeError("CameraServer already started")
        self.stopping.clear()
        server = _Server((self.host, self._requested_port), _Handler)
        server.owner = self
        self._server = server
        self._thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.1},
                                        name=f"camera-http-{self.port}", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """End all streams, stop serving, close the socket and join the threads. Idempotent."""
        server, thread = self._server, self._thread
        if server is None:
            return
        self.stopping.set()
        server.shutdown()
        server.server_close()  # joins the per-client threads (block_on_close)
        if thread is not None:
            thread.join(timeout=5.0)
        self._server = None
        self._thread = None

    def __enter__(self) -> CameraServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
