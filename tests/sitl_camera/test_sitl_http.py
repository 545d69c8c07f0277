"""The camera's HTTP server: OpenCV opens the MJPEG stream; truth, frame and occlusion endpoints."""

from __future__ import annotations

import json
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Iterator

import cv2
import numpy as np
import pytest
from waiting import wait_for

from sitl.camera import Renderer, SceneConfig
from sitl.http import CameraServer
from sitl.mjpeg_client import MjpegPart, MjpegReader, http_get, open_idle_viewer

POSE = (0.3, -0.2, 0.12, 5.0, 0.0)  # cam north, east, yaw; pylon north, east


class _Scene:
    """Frame source as the emulator would use it: one renderer, latest JPEG cached."""

    def __init__(self) -> None:
        self.renderer = Renderer(scene=SceneConfig(clutter_radius_m=(9.0, 14.0)), seed=4)
        self.occluded = False
        self.lock = threading.Lock()
        self.calls = 0

    def frame(self) -> tuple[bytes, dict[str, str]]:
        """The JPEG and a frame header, as the emulator sends them (FFmpeg must skip it)."""
        with self.lock:
            self.calls += 1
            jpeg = self.renderer.render_jpeg(*POSE, occluded=self.occluded, t_s=0.1 * self.calls)
            return jpeg, {"X-Render-Seq": str(self.calls)}

    def truth(self) -> dict:
        return {"pose": list(POSE), **self.renderer.pylon_truth(*POSE)}

    def occlude(self, on: bool) -> None:
        self.occluded = on


@pytest.fixture
def served() -> Iterator[tuple[CameraServer, _Scene]]:
    scene = _Scene()
    server = CameraServer("127.0.0.1", 0, scene.frame, scene.truth, scene.occlude, fps=30.0)
    server.start()
    try:
        yield server, scene
    finally:
        server.stop()


def _open(url: str) -> cv2.VideoCapture:
    return cv2.VideoCapture(url, cv2.CAP_FFMPEG, [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, 5000,
                                                  cv2.CAP_PROP_READ_TIMEOUT_MSEC, 5000])


def test_opencv_opens_the_mjpeg_stream_and_the_pylon_is_where_the_truth_says(
    served, measure_pylon
) -> None:
    server, scene = served
    assert server.port != 0
    # Several clients at once; one opened exactly as a user would, without naming a backend.
    caps = [_open(server.url + "/stream.mjpg"), cv2.VideoCapture(server.url + "/stream.mjpg")]
    try:
        for cap in caps:
            assert cap.isOpened()
        assert caps[1].getBackendName() == "FFMPEG"
        u_true, v_true = scene.renderer.project_pylon(*POSE)
        for _ in range(3):
            for cap in caps:
                ok, img = cap.read()
                assert ok and img.shape == (480, 640, 3) and img.dtype == np.uint8
                blob = measure_pylon(img)
                assert blob is not None
                cx, fx = 319.5, scene.renderer.camera.fx_px
                a0 = np.arctan((blob.u_min - 0.5 - cx) / fx)
                a1 = np.arctan((blob.u_max + 0.5 - cx) / fx)
                assert abs(cx + fx * np.tan(0.5 * (a0 + a1)) - u_true) <= 1.0
                assert blob.v_min < v_true < blob.v_max
    finally:
        for cap in caps:
            cap.release()


def _get(url: str) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=5) as resp:
            return resp.status, resp.read()
    except urllib.error.HTTPError as err:
        return err.code, err.read()


def test_truth_frame_and_occlusion_endpoints(served, measure_pylon) -> None:
    server, scene = served
    status, body = _get(server.url + "/truth")
    truth = json.loads(body)
    assert status == 200 and truth["pose"] == list(POSE)
    assert truth["range_m"] == pytest.approx(np.hypot(4.7, 0.2))
    status, headers, body = http_get(server.url + "/frame.jpg")
    img = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR)
    assert status == 200 and img.shape == (480, 640, 3)
    assert int(headers["x-render-seq"]) == scene.calls  # the frame's own headers
    assert measure_pylon(img) is not None

    status, body = _get(server.url + "/occlude?on=1")
    assert status == 200 and json.loads(body) == {"occluded": True} and scene.occluded
    _, body = _get(server.url + "/frame.jpg")
    assert measure_pylon(cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR)) is None
    status, _ = _get(server.url + "/occlude?on=0")
    assert status == 200 and not scene.occluded

    assert _get(server.url + "/occlude?on=yes")[0] == 400
    assert _get(server.url + "/occlude")[0] == 400
    assert _get(server.url + "/nothing")[0] == 404


def test_truth_with_nan_is_strict_json() -> None:
    """The truth of a pylon behind the camera has no pixel: served as null, not NaN."""
    r = Renderer(seed=0)
    truth = r.pylon_truth(0.0, 0.0, 3.14159, 5.0, 0.0)
    server = CameraServer("127.0.0.1", 0, lambda: b"", lambda: truth, lambda on: None)
    server.start()
    try:
        status, body = _get(server.url + "/truth")
    finally:
        server.stop()
    assert status == 200 and b"NaN" not in body
    got = json.loads(body)
    assert got["u_px"] is None and got["in_view"] is False and got["range_m"] == 5.0


def test_failing_callback_gives_500_and_server_keeps_serving() -> None:
    def bad_truth() -> dict:
        raise RuntimeError("no pose yet")

    server = CameraServer("127.0.0.1", 0, lambda: b"\xff\xd8\xff\xd9", bad_truth, lambda on: None)
    server.start()
    try:
        assert _get(server.url + "/truth")[0] == 500
        assert _get(server.url + "/frame.jpg") == (200, b"\xff\xd8\xff\xd9")
    finally:
        server.stop()


def test_stop_ends_streams_and_releases_the_port(served) -> None:
    server, _ = served
    cap = _open(server.url + "/stream.mjpg")
    try:
        assert cap.read()[0]
        port = server.port
        t0 = time.monotonic()
        server.stop()
        assert time.monotonic() - t0 < 3.0  # streaming threads joined, not waited out
        deadline = time.monotonic() + 5.0
        while cap.read()[0]:  # buffered frames drain, then the stream ends
            assert time.monotonic() < deadline
    finally:
        cap.release()
    again = CameraServer("127.0.0.1", port, lambda: b"", lambda: {}, lambda on: None)
    again.start()  # the port can be bound again at once
    try:
        assert again.port == port
    finally:
        again.stop()
    server.stop()  # idempotent


def test_bad_arguments_rejected() -> None:
    with pytest.raises(ValueError, match="port"):
        CameraServer("127.0.0.1", 70000, lambda: b"", lambda: {}, lambda on: None)
    with pytest.raises(ValueError, match="fps"):
        CameraServer("127.0.0.1", 0, lambda: b"", lambda: {}, lambda on: None, fps=0.0)


def _read_parts(reader: MjpegReader, duration_s: float) -> list[MjpegPart]:
    parts: list[MjpegPart] = []
    t_end = time.monotonic() + duration_s
    for part in reader.parts():
        parts.append(part)
        if part.t_rx >= t_end:
            break
    return parts


def test_one_render_per_frame_fanned_out_to_every_viewer(served) -> None:
    """Five viewers: frame_fn runs once per served frame, not once per viewer and frame, and
    every viewer gets the same bytes."""
    server, scene = served
    readers = [MjpegReader(server.url + "/stream.mjpg") for _ in range(5)]
    got: list[list[MjpegPart]] = [[] for _ in readers]
    try:
        calls0 = scene.calls
        threads = [threading.Thread(target=lambda i=i: got[i].extend(_read_parts(readers[i], 1.5)))
                   for i in range(len(readers))]
        for t in threads:
            t.start()
        for t in threads:
            t.join(10.0)
        calls = scene.calls - calls0
    finally:
        for r in readers:
            r.close()
    most = max(len(g) for g in got)
    assert min(len(g) for g in got) >= 15
    assert calls <= most + 10  # one call per frame (without fan-out: about 5 x most)
    common = set.intersection(*({p.jpeg for p in g} for g in got))
    assert len(common) >= min(len(g) for g in got) // 2


def test_streams_are_bounded_with_a_clear_503() -> None:
    server = CameraServer("127.0.0.1", 0, lambda: b"\xff\xd8\xff\xd9", lambda: {},
                          lambda on: None, fps=20.0, max_streams=2)
    server.start()
    readers: list[MjpegReader] = []
    try:
        for _ in range(2):
            readers.append(MjpegReader(server.url + "/stream.mjpg"))
            assert readers[-1].status == 200 and next(readers[-1].parts()).jpeg
        with MjpegReader(server.url + "/stream.mjpg") as third:
            assert third.status == 503 and third.headers["retry-after"] == "1"
            assert "at most 2" in json.loads(third.body)["error"]
        readers.pop(0).close()
        wait_for(lambda: server.streams == 1, 5.0, "the closed stream to end")
        readers.append(MjpegReader(server.url + "/stream.mjpg"))
        assert readers[-1].status == 200
        assert server.stats["refused"] == 1
        assert _get(server.url + "/truth")[0] == 200  # other endpoints are not bounded
    finally:
        for r in readers:
            r.close()
        server.stop()


def test_viewers_that_never_read_are_dropped_and_do_not_slow_the_others(served) -> None:
    server = CameraServer("127.0.0.1", 0, served[1].frame, lambda: {}, lambda on: None,
                          fps=30.0, client_timeout_s=0.5)
    server.start()
    idle = []
    try:
        with MjpegReader(server.url + "/stream.mjpg") as reader:
            idle = [open_idle_viewer(server.url + "/stream.mjpg") for _ in range(10)]
            parts = _read_parts(reader, 2.0)
            wait_for(lambda: server.stats["dropped"] == 10, 5.0, "the idle viewers dropped")
            assert server.streams == 1
        gaps = np.diff([p.t_rx for p in parts])
        assert len(parts) >= 20 and gaps.max() < 1.0
    finally:
        for s in idle:
            s.close()
        server.stop()


def test_stop_returns_quickly_with_a_viewer_that_never_reads() -> None:
    big = bytes(200_000)  # fills the socket buffers at once
    server = CameraServer("127.0.0.1", 0, lambda: big, lambda: {}, lambda on: None, fps=30.0)
    server.start()
    idle = open_idle_viewer(server.url + "/stream.mjpg")
    try:
        wait_for(lambda: server.stats["frames"] >= 3, 5.0, "frames produced")
        t0 = time.monotonic()
        server.stop()
        assert time.monotonic() - t0 < 1.5  # the blocked send is cut, not waited out
    finally:
        idle.close()
        server.stop()
