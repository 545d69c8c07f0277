"""An MJPEG stream over HTTP read without FFmpeg: the newest image only, decoded only when new.

Network cameras (and the emulator's ``/stream.mjpg``) send ``multipart/x-mixed-replace``: a
boundary line, part headers (``Content-Type: image/jpeg``, usually ``Content-Length``), the JPEG,
again and again. Through ``cv2.VideoCapture`` (FFmpeg) every part is decoded, in order: a reader
that cannot keep up (a slow computer, a core shared with the tick) falls behind by the parts that
wait in the socket, its frames grow old, and the decoding of parts nobody segments, or of a
stream that re-sends its last image, takes the time it lacks. :class:`MjpegSource` instead:

- on each :meth:`~MjpegSource.read` takes every part already received and keeps the newest
  (the others are counted in :attr:`MjpegSource.parts_skipped`, never decoded), waiting only
  when no complete part is there;
- decodes it with ``cv2.imdecode`` unless its bytes equal the last decoded part's: a re-sent
  image comes back as the same array object, which the grabber counts as a repeat
  (:func:`~lqd_hil.vision.images.same_image` is an identity test first);
- dates the frame at the arrival of the part's last byte.

:func:`~lqd_hil.vision.sources.open_source` uses it for ``http://`` URLs. A server that answers
with anything but a multipart stream (a video file over HTTP, a chunked transfer), and every
``https://`` or other URL, goes to FFmpeg as before (:class:`~lqd_hil.vision.sources.CaptureSource`).
Errors are those of the other sources: SourceOpenError (no connection, not HTTP 200),
SourceLostError (the connection closed, or no byte for ``timeout_s``), InvalidFrameError (a part
that is no decodable image, or of the wrong size).
"""

from __future__ import annotations

import base64
import itertools
import select
import socket
import time
from typing import TYPE_CHECKING
from urllib.parse import SplitResult, unquote, urlsplit

import cv2
import numpy as np

from lqd_hil.vision.config import DEFAULT_FRAME_LATENCY_S
from lqd_hil.vision.errors import InvalidFrameError, SourceLostError, SourceOpenError
from lqd_hil.vision.images import Frame, estimate_exposure, validate_frame

if TYPE_CHECKING:
    from lqd_hil.vision.sources import FrameSource

__all__ = ["MjpegParser", "MjpegSource"]

#: Largest response header and part header accepted (bytes).
MAX_HEADER_BYTES = 64 * 1024
#: Largest part (one JPEG) accepted (bytes); a stream that exceeds it is lost.
MAX_PART_BYTES = 16 * 1024 * 1024
_RECV_BYTES = 256 * 1024


class MjpegParser:
    """Cuts ``multipart/x-mixed-replace`` bytes into parts: :meth:`feed` bytes, get the complete
    parts' bodies. A part with ``Content-Length`` is cut by it, one without at the next boundary
    line. ``boundary`` is the Content-Type's parameter; servers that write it with the two leading
    dashes of the delimiter already in it are understood too."""

    def __init__(self, boundary: bytes) -> None:
        b = boundary.strip().strip(b'"')
        if not b:
            raise ValueError("empty multipart boundary")
        self._delims = (b"--" + b, b) if not b.startswith(b"--") else (b, b"--" + b)
        self._delim: bytes | None = None  # decided on the first part
        self._buf = bytearray()

    @property
    def buffered(self) -> int:
        """Bytes received and not yet part of a complete part."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[bytes]:
        """Add ``data``; return the bodies of the parts it completed, oldest first. Raises
        ValueError on a part header or body beyond :data:`MAX_HEADER_BYTES` /
        :data:`MAX_PART_BYTES`."""
        self._buf += data
        parts: list[bytes] = []
        buf = self._buf
        start = 0
        while True:
            cut = self._next_part(buf, start)
            if cut is None:
                break
            body_start, body_end, start = cut
            parts.append(bytes(buf[body_start:body_end]))
        if start:
            del buf[:start]
        if len(buf) > MAX_PART_BYTES + MAX_HEADER_BYTES:
            raise ValueError(f"no complete part in {len(buf)} bytes")
        return parts

    def _next_part(self, buf: bytearray, start: int) -> tuple[int, int, int] | None:
        delim = self._delim
        if delim is None:
            found = [(buf.find(d, start), d) for d in self._delims]
            hits = [(i, d) for i, d in found if i >= 0]
            if not hits:
                return None
            delim = self._delim = min(hits)[1]
        i = buf.find(delim, start)
        if i < 0:
            return None
        h_end = buf.find(b"\r\n\r\n", i)
        if h_end < 0:
            if len(buf) - i > MAX_HEADER_BYTES:
                raise ValueError("part header too long")
            return None
        length = _content_length(_header_fields(bytes(buf[i:h_end]).split(b"\r\n")[1:]))
        body_start = h_end + 4
        if length is not None:
            if length > MAX_PART_BYTES:
                raise ValueError(f"part of {length} bytes")
            body_end = body_start + length
            if len(buf) < body_end:
                return None
            return body_start, body_end, body_end
        j = buf.find(b"\r\n" + delim, body_start)
        if j < 0:
            return None
        return body_start, j, j + 2


def _header_fields(lines: list[bytes]) -> dict[bytes, bytes]:
    """``Name: value`` lines as a dict by lower-case name."""
    fields = {}
    for line in lines:
        name, _, value = line.partition(b":")
        fields[name.strip().lower()] = value.strip()
    return fields


def _content_length(fields: dict[bytes, bytes]) -> int | None:
    try:
        return int(fields[b"content-length"])
    except (KeyError, ValueError):
        return None


class MjpegSource:
    """A ``multipart/x-mixed-replace`` MJPEG stream at an ``http://`` URL (module doc).

    Args:
        url: the stream's URL; ``user:password@`` in it is sent as Basic authorisation.
        expected_size: (width, height) every frame must have, or None.
        timeout_s: connect and read timeout: no byte for this long and the stream is lost.
        frame_latency_s: exposure-to-receive delay (``vision.frame_latency_s``): a stream has no
            capture time of its own.
    """

    def __init__(self, url: str, expected_size: tuple[int, int] | None = None,
                 timeout_s: float = 3.0, frame_latency_s: float = DEFAULT_FRAME_LATENCY_S) -> None:
        u = urlsplit(url)
        if u.scheme.lower() != "http" or not u.hostname:
            raise ValueError(f"MjpegSource needs an http:// URL with a host, got {url!r}")
        self.url = url
        self.kind = "stream"
        self.live = True
        self.description = f"stream:{url}"
        self.expected_size = expected_size
        self.timeout_s = float(timeout_s)
        self.frame_latency_s = float(frame_latency_s)
        self.parts_skipped = 0
        """Parts received and replaced by a newer one before they were decoded."""
        self.parts_reused = 0
        """Parts whose bytes equalled the last decoded part's: not decoded again."""
        self.backend = "MJPEG"
        """What reads the stream: ``"MJPEG"`` (this reader) or ``"FFmpeg"`` (the fallback)."""
        self._host, self._port = u.hostname, u.port or 80
        self._request = self._build_request(u)
        self._sock: socket.socket | None = None
        self._parser: MjpegParser | None = None
        self._fallback: FrameSource | None = None
        self._ids = itertools.count()
        self._pending: bytes | None = None  # the newest complete part not yet handed out
        self._t_pending = 0.0
        self._last: tuple[bytes, np.ndarray] | None = None  # the last decoded part and its image

    @staticmethod
    def _build_request(u: SplitResult) -> bytes:
        path = (u.path or "/") + (f"?{u.query}" if u.query else "")
        host = u.hostname if u.port is None else f"{u.hostname}:{u.port}"
        lines = [f"GET {path} HTTP/1.1", f"Host: {host}", "User-Agent: lqd-hil",
                 "Accept: multipart/x-mixed-replace, image/jpeg, */*", "Connection: close"]
        if u.username is not None:
            cred = f"{unquote(u.username)}:{unquote(u.password or '')}".encode()
            lines.append(f"Authorization: Basic {base64.b64encode(cred).decode()}")
        return ("\r\n".join(lines) + "\r\n\r\n").encode()

    def open(self) -> None:
        self.close()
        try:
            sock = socket.create_connection((self._host, self._port), timeout=self.timeout_s)
        except OSError as exc:
            raise SourceOpenError(f"cannot open {self.description}: {exc}") from None
        try:
            sock.sendall(self._request)
            status, headers, rest = _read_response_head(sock)
        except (OSError, ValueError) as exc:
            sock.close()
            raise SourceOpenError(f"cannot open {self.description}: {exc}") from None
        if not status.startswith(b"HTTP/") or status.split()[1:2] != [b"200"]:
            sock.close()
            raise SourceOpenError(f"cannot open {self.description}: the server answered "
                                  f"{status.decode(errors='replace')!r}")
        ctype = headers.get(b"content-type", b"")
        boundary = _boundary(ctype)
        if boundary is None or b"chunked" in headers.get(b"transfer-encoding", b"").lower():
            sock.close()  # not a multipart stream this reader cuts: FFmpeg reads it
            self._open_fallback()
            return
        self._sock = sock
        self._parser = MjpegParser(boundary)
        self._pending = None
        self._take(self._parser_feed(rest), time.monotonic())

    def _open_fallback(self) -> None:
        from lqd_hil.vision.sources import CaptureSource

        fallback = CaptureSource(self.url, self.expected_size, timeout_s=self.timeout_s,
                                 frame_latency_s=self.frame_latency_s)
        fallback.open()
        self._fallback = fallback
        self.backend = "FFmpeg"

    def _parser_feed(self, data: bytes) -> list[bytes]:
        assert self._parser is not None
        try:
            return self._parser.feed(data)
        except ValueError as exc:
            raise SourceLostError(f"{self.description}: not a usable MJPEG stream ({exc})") from None

    def _take(self, parts: list[bytes], t: float) -> None:
        """The newest of ``parts`` becomes the pending one; every part it replaces is skipped."""
        if parts:
            self.parts_skipped += len(parts) - (self._pending is None)
            self._pending, self._t_pending = parts[-1], t

    def _recv(self, block: bool) -> bool:
        """Receive what is there (``block``: wait up to ``timeout_s`` for at least one byte);
        False when nothing was there without blocking."""
        sock = self._sock
        assert sock is not None
        if not block and not select.select([sock], [], [], 0.0)[0]:
            return False
        try:
            data = sock.recv(_RECV_BYTES)
        except TimeoutError:
            raise SourceLostError(f"{self.description}: no data for {self.timeout_s:g} s") from None
        except OSError as exc:
            raise SourceLostError(f"{self.description}: {exc}") from None
        if not data:
            raise SourceLostError(f"{self.description}: the server closed the stream")
        self._take(self._parser_feed(data), time.monotonic())
        return True

    def read(self) -> Frame:
        if self._fallback is not None:
            return self._fallback.read()
        if self._sock is None:
            raise SourceLostError(f"{self.description} is not open")
        while True:
            while self._recv(block=False):  # everything already received: the newest part wins
                pass
            if self._pending is not None:
                break
            self._recv(block=True)
        jpeg, t = self._pending, self._t_pending
        self._pending = None
        if self._last is not None and jpeg == self._last[0]:
            self.parts_reused += 1
            image = self._last[1]
        else:
            decoded = cv2.imdecode(np.frombuffer(jpeg, dtype=np.uint8), cv2.IMREAD_COLOR)
            if decoded is None:
                raise InvalidFrameError(f"{self.description}: a part of {len(jpeg)} bytes is not a "
                                        "decodable image")
            image = validate_frame(decoded, self.expected_size)
            self._last = (jpeg, image)
        t_exp, basis = estimate_exposure(t, self.frame_latency_s)
        return Frame(image, t, next(self._ids), self.description, t_exp, basis)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        if self._fallback is not None:
            self._fallback.close()
            self._fallback = None
        self.backend = "MJPEG"
        self._parser = None
        self._pending = None
        self._last = None


def _read_response_head(sock: socket.socket) -> tuple[bytes, dict[bytes, bytes], bytes]:
    """(status line, headers by lower-case name, the bytes after the head) of an HTTP response."""
    buf = b""
    while b"\r\n\r\n" not in buf:
        data = sock.recv(4096)
        if not data:
            raise ValueError("the server closed the connection before its answer's headers")
        buf += data
        if len(buf) > MAX_HEADER_BYTES:
            raise ValueError("response headers too long")
    head, _, rest = buf.partition(b"\r\n\r\n")
    lines = head.split(b"\r\n")
    return lines[0], _header_fields(lines[1:]), rest


def _boundary(content_type: bytes) -> bytes | None:
    """The boundary of a ``multipart/x-mixed-replace`` Content-Type, else None."""
    kind, *params = content_type.split(b";")
    if kind.strip().lower() != b"multipart/x-mixed-replace":
        return None
    for p in params:
        name, _, value = p.partition(b"=")
        if name.strip().lower() == b"boundary" and value.strip().strip(b'"'):
            return value.strip()
    return None
