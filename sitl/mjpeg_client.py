"""A minimal MJPEG client for checking the emulator's camera stream (tests, load benchmark).

:class:`MjpegReader` reads the parts of ``/stream.mjpg`` as the server writes them (boundary line,
headers, ``Content-Length`` bytes of JPEG) and stamps each with its receive time;
:func:`open_idle_viewer` opens a stream and never reads it (the viewer a hostile or hung client
makes). Standard library only; this module must not import lqd_hil.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import BinaryIO
from urllib.parse import urlsplit

__all__ = ["MjpegPart", "MjpegReader", "http_get", "open_idle_viewer"]


@dataclass(frozen=True, slots=True)
class MjpegPart:
    """One streamed frame: receive time (``time.monotonic``), its part headers, the JPEG."""

    t_rx: float
    headers: dict[str, str]
    jpeg: bytes


def _connect(url: str, timeout_s: float, rcvbuf: int | None = None) -> socket.socket:
    u = urlsplit(url)
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    if rcvbuf is not None:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    sock.settimeout(timeout_s)
    try:
        sock.connect((u.hostname or "127.0.0.1", u.port or 80))
        path = u.path + (f"?{u.query}" if u.query else "")
        sock.sendall(f"GET {path or '/'} HTTP/1.0\r\nHost: {u.hostname}\r\n\r\n".encode())
    except OSError:
        sock.close()
        raise
    return sock


def _read_status(f: BinaryIO) -> int:
    parts = f.readline().decode("latin-1").split()
    return int(parts[1]) if len(parts) >= 2 and parts[1].isdigit() else 0


def _read_headers(f: BinaryIO) -> dict[str, str]:
    """Header lines up to the blank line, names in lower case."""
    headers: dict[str, str] = {}
    while (line := f.readline()) not in (b"\r\n", b"\n", b""):
        name, _, value = line.decode("latin-1").partition(":")
        headers[name.strip().lower()] = value.strip()
    return headers


class MjpegReader:
    """Reads an MJPEG stream part by part. ``status`` is the HTTP status of the answer; for a
    status other than 200 ``body`` holds the answer's body and there are no parts."""

    def __init__(self, url: str, timeout_s: float = 5.0) -> None:
        self._sock = _connect(url, timeout_s)
        self._f = self._sock.makefile("rb")
        self.status = _read_status(self._f)
        self.headers = _read_headers(self._f)
        self.body = b"" if self.status == 200 else self._f.read()

    def parts(self) -> Iterator[MjpegPart]:
        """The stream's parts until it ends (or the socket times out: ``TimeoutError``)."""
        if self.status != 200:
            return
        while True:
            line = self._f.readline()
            if not line:
                return
            if not line.startswith(b"--"):
                continue  # the CRLF after the previous part
            headers = _read_headers(self._f)
            n = int(headers.get("content-length", "-1"))
            if n < 0:
                return
            jpeg = self._f.read(n)
            if len(jpeg) < n:
                return
            yield MjpegPart(time.monotonic(), headers, jpeg)

    def close(self) -> None:
        self._f.close()
        self._sock.close()

    def __enter__(self) -> MjpegReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_idle_viewer(url: str, timeout_s: float = 5.0) -> socket.socket:
    """Request the stream and never read it (a small receive buffer, so it fills at once)."""
    return _connect(url, timeout_s, rcvbuf=4096)


def http_get(url: str, timeout_s: float = 5.0) -> tuple[int, dict[str, str], bytes]:
    """One GET: (status, headers with lower-case names, body)."""
    sock = _connect(url, timeout_s)
    try:
        with sock.makefile("rb") as f:
            status = _read_status(f)
            return status, _read_headers(f), f.read()
    finally:
        sock.close()
