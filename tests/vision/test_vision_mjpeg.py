"""The MJPEG-over-HTTP reader: part cutting, newest part only, no decoding of a re-sent image,
errors, and the fall-back to FFmpeg for what is no multipart stream."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable, Iterator

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lqd_hil.vision import EndOfSourceError, Frame, InvalidFrameError, SourceLostError, SourceOpenError
from lqd_hil.vision.mjpeg import MjpegParser, MjpegSource
from lqd_hil.vision.sources import CaptureSource, FrameGrabber, open_source
from sitl.camera import Renderer, SceneConfig
from sitl.http import CameraServer

SIZE = (640, 480)


def _jpeg(shade: int, size: tuple[int, int] = SIZE) -> bytes:
    img = np.full((size[1], size[0], 3), shade, dtype=np.uint8)
    img[10:30, 10 + shade % 200:40 + shade % 200] = 255 - shade  # not a flat image
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    return buf.tobytes()


def _part(body: bytes, boundary: bytes = b"frame", length: bool = True) -> bytes:
    head = b"--" + boundary + b"\r\nContent-Type: image/jpeg\r\n"
    if length:
        head += b"Content-Length: %d\r\n" % len(body)
    return head + b"X-Frame: 1\r\n\r\n" + body + b"\r\n"


# ---- the parser -----------------------------------------------------------------------------------
BODIES = [b"\xff\xd8first\xff\xd9", b"\xff\xd8second part\r\n--fram\xff\xd9", b"\xff\xd8" + bytes(300)]


@settings(max_examples=80, deadline=None)
@given(st.lists(st.integers(1, 200), min_size=1, max_size=40), st.booleans())
def test_parts_come_out_whole_however_the_bytes_are_split(cuts: list[int], length: bool) -> None:
    stream = b"".join(_part(b, length=length) for b in BODIES)
    if not length:
        stream += b"--frame\r\n"  # without a length the next boundary line ends a part
    parser = MjpegParser(b"frame")
    got: list[bytes] = []
    pos = 0
    for c in cuts:
        got += parser.feed(stream[pos:pos + c])
        pos += c
    got += parser.feed(stream[pos:])
    assert got == BODIES


@pytest.mark.parametrize("declared", [b"frame", b'"frame"', b"--frame"])
def test_boundary_forms_servers_use(declared: bytes) -> None:
    parser = MjpegParser(declared)
    assert parser.feed(b"\r\n" + _part(BODIES[0]) + _part(BODIES[1])) == BODIES[:2]
    assert parser.buffered == 2  # the CRLF that precedes the next boundary line


def test_a_part_without_headers_end_is_refused_beyond_the_limit() -> None:
    parser = MjpegParser(b"frame")
    with pytest.raises(ValueError, match="too long"):
        parser.feed(b"--frame\r\n" + b"X" * (70 * 1024))


# ---- the source against a scripted server ---------------------------------------------------------
class _Server:
    """One-connection HTTP server on a free port: sends ``head`` then runs ``script(conn)``."""

    def __init__(self, head: bytes, script: Callable[[socket.socket], None]) -> None:
        self._sock = socket.socket()
        self._sock.bind(("127.0.0.1", 0))
        self._sock.listen(1)
        self.url = f"http://127.0.0.1:{self._sock.getsockname()[1]}/stream.mjpg"
        self.request = b""
        self.go = threading.Event()
        self.done = threading.Event()

        def serve() -> None:
            conn, _ = self._sock.accept()
            with conn:
                while b"\r\n\r\n" not in self.request:
                    self.request += conn.recv(4096)
                conn.sendall(head)
                script(conn)
                self.done.wait(10.0)

        self._thread = threading.Thread(target=serve, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self.done.set()
        self._thread.join(10.0)
        self._sock.close()


MULTIPART = b"HTTP/1.0 200 OK\r\nContent-Type: multipart/x-mixed-replace; boundary=frame\r\n\r\n"


@pytest.fixture
def server() -> Iterator[Callable[..., _Server]]:
    made: list[_Server] = []

    def make(head: bytes, script: Callable[[socket.socket], None]) -> _Server:
        made.append(_Server(head, script))
        return made[-1]

    yield make
    for s in made:
        s.close()


def test_the_newest_of_the_parts_waiting_is_read_and_a_resent_image_is_not_decoded(server) -> None:
    frames = [_jpeg(40 * i) for i in range(5)]

    def script(conn: socket.socket) -> None:
        conn.sendall(b"".join(_part(f) for f in frames))  # five parts at once
        sent.set()
        srv.go.wait(10.0)
        conn.sendall(_part(frames[-1]) + _part(frames[-1]))  # the last image sent again, twice

    sent = threading.Event()
    srv = server(MULTIPART, script)
    src = MjpegSource("http://user:pa%20ss@" + srv.url.removeprefix("http://"), SIZE)
    src.open()
    try:
        assert sent.wait(10.0)  # on loopback the five parts are in our socket once sent
        first = src.read()
        expected = cv2.imdecode(np.frombuffer(frames[-1], np.uint8), cv2.IMREAD_COLOR)
        assert np.array_equal(first.image, expected)
        assert src.parts_skipped == 4 and src.backend == "MJPEG"
        srv.go.set()
        again = src.read()
        assert again.image is first.image and src.parts_reused == 1  # not decoded: the same array
        assert again.frame_id > first.frame_id and again.t_capture_s >= first.t_capture_s
    finally:
        src.close()
    assert b"GET /stream.mjpg HTTP/1.1" in srv.request
    assert b"Authorization: Basic dXNlcjpwYSBzcw==" in srv.request  # user:pa ss


def test_the_grabber_reports_the_parts_its_source_skipped() -> None:
    class Skipping:
        """A stream source that has skipped 7 parts by its first frame, then ends."""

        kind, live, description, parts_skipped = "stream", False, "stream:test", 0

        def __init__(self) -> None:
            self.reads = 0

        def open(self) -> None:
            pass

        def read(self) -> Frame:
            self.reads += 1
            if self.reads > 1:
                raise EndOfSourceError("end")
            self.parts_skipped = 7
            img = cv2.imdecode(np.frombuffer(_jpeg(5), np.uint8), cv2.IMREAD_COLOR)
            return Frame(img, time.monotonic(), 0, self.description, time.monotonic())

        def close(self) -> None:
            pass

    grabber = FrameGrabber(Skipping())
    with grabber:
        deadline = time.monotonic() + 10.0
        while not grabber.stats().ended and time.monotonic() < deadline:
            time.sleep(0.01)
    assert grabber.stats().frames_skipped == 7 and grabber.stats().frames_read == 1
    assert FrameGrabber(MjpegSource("http://192.0.2.1/x")).stats().frames_skipped == 0


def test_the_grabber_counts_a_resent_image_as_a_repeat(server) -> None:
    frame = _jpeg(90)

    def script(conn: socket.socket) -> None:
        for _ in range(4):
            conn.sendall(_part(frame))
            time.sleep(0.05)

    srv = server(MULTIPART, script)
    grabber = FrameGrabber(MjpegSource(srv.url, SIZE, timeout_s=0.5))  # stop() waits out a read
    with grabber:
        deadline = time.monotonic() + 10.0
        while grabber.stats().frames_repeated < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        st_ = grabber.stats()
    assert st_.frames_read == 1 and st_.frames_repeated == 3


def test_bad_parts_are_invalid_frames_and_a_closed_stream_is_lost(server) -> None:
    def script(conn: socket.socket) -> None:
        conn.sendall(_part(b"not a jpeg"))
        srv.go.wait(10.0)
        conn.sendall(_part(_jpeg(10, (320, 240))))
        srv.go.clear()
        srv.done.wait(0.2)
        conn.close()

    srv = server(MULTIPART, script)
    src = MjpegSource(srv.url, SIZE)
    src.open()
    try:
        with pytest.raises(InvalidFrameError, match="not a decodable image"):
            src.read()
        srv.go.set()
        with pytest.raises(InvalidFrameError, match="320x240"):
            src.read()
        with pytest.raises(SourceLostError, match="closed the stream"):
            src.read()
    finally:
        src.close()


def test_a_silent_stream_is_lost_after_the_timeout(server) -> None:
    srv = server(MULTIPART, lambda conn: None)
    src = MjpegSource(srv.url, SIZE, timeout_s=0.3)
    src.open()
    t = time.monotonic()
    with pytest.raises(SourceLostError, match=r"no data for 0\.3 s"):
        src.read()
    assert 0.25 < time.monotonic() - t < 5.0
    src.close()


def test_an_error_answer_and_no_server_fail_to_open(server) -> None:
    srv = server(b"HTTP/1.0 404 Not Found\r\nContent-Length: 0\r\n\r\n", lambda conn: None)
    with pytest.raises(SourceOpenError, match="404 Not Found"):
        MjpegSource(srv.url).open()
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(SourceOpenError, match="cannot open"):
        MjpegSource(f"http://127.0.0.1:{port}/x").open()
    with pytest.raises(ValueError, match="http://"):
        MjpegSource("https://127.0.0.1/stream")


def test_urls_choose_their_reader_and_what_is_no_stream_goes_to_ffmpeg() -> None:
    assert isinstance(open_source("http://192.0.2.1/stream.mjpg"), MjpegSource)
    assert isinstance(open_source("https://192.0.2.1/stream.mjpg"), CaptureSource)
    renderer = Renderer(scene=SceneConfig(clutter_count=1), seed=3)
    jpeg = renderer.render_jpeg(0.0, 0.0, 0.0, 5.0, 0.0)
    cam = CameraServer("127.0.0.1", 0, lambda: jpeg, lambda: {}, lambda on: None, fps=20.0)
    cam.start()
    try:
        src = MjpegSource(cam.url + "/frame.jpg", SIZE)  # one image/jpeg answer, no multipart
        src.open()
        try:
            assert src.backend == "FFmpeg"
            frame = src.read()
            assert frame.image.shape == (480, 640, 3)
        finally:
            src.close()
        stream = MjpegSource(cam.url + "/stream.mjpg", SIZE)
        stream.open()
        try:
            assert stream.backend == "MJPEG"
            frame = stream.read()
            assert np.array_equal(frame.image, cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR))
        finally:
            stream.close()
    finally:
        cam.stop()
