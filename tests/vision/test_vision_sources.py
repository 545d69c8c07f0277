"""Frame sources and the grabber: video file, image folder, MJPEG stream with reconnect."""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from lqd_hil.vision import EndOfSourceError, Frame, InvalidFrameError, SourceOpenError
from lqd_hil.vision.sources import (
    CaptureSource,
    FrameGrabber,
    ImageFolderSource,
    SourceEvent,
    open_source,
)
from sitl.camera import Renderer, SceneConfig
from sitl.http import CameraServer

SIZE = (640, 480)


def _wait(cond: Callable[[], bool], timeout_s: float = 10.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    return Renderer(scene=SceneConfig(clutter_count=3), seed=9)


def _frames(renderer: Renderer, n: int) -> list[np.ndarray]:
    return [renderer.render(0.2 * i, 0.0, 0.0, 5.0, 0.0, t_s=0.1 * i) for i in range(n)]


def test_video_file_source(tmp_path: Path, renderer: Renderer) -> None:
    path = tmp_path / "run.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 20.0, SIZE)
    assert writer.isOpened()
    for img in _frames(renderer, 12):
        writer.write(img)
    writer.release()
    src = open_source(str(path), expected_size=SIZE)
    assert isinstance(src, CaptureSource) and src.kind == "file" and not src.live
    src.open()
    frames: list[Frame] = []
    with pytest.raises(EndOfSourceError):
        while True:
            frames.append(src.read())
    src.close()
    assert [f.frame_id for f in frames] == list(range(12))
    assert all(b.t_capture_s >= a.t_capture_s for a, b in itertools.pairwise(frames))
    assert all(f.image.shape == (480, 640, 3) and f.image.dtype == np.uint8 for f in frames)
    # Frames are the recorded ones (MJPG in AVI: lossy, but close).
    first = _frames(renderer, 1)[0]
    assert np.abs(frames[0].image.astype(int) - first).mean() < 6

    # The grabber reads it to the end, paced, and reports the end.
    grabber = FrameGrabber(CaptureSource(str(path), SIZE, fps=200.0))
    with grabber:
        _wait(lambda: grabber.stats().ended, what="end of video")
    st = grabber.stats()
    assert st.frames_read == 12 and st.invalid_frames == 0 and st.losses == 0
    assert [e.kind for e in grabber.events] == ["opened", "ended"]
    latest = grabber.latest()
    assert latest is not None and latest.frame_id == 11


def test_image_folder_with_bad_files(tmp_path: Path, renderer: Renderer) -> None:
    imgs = _frames(renderer, 3)
    cv2.imwrite(str(tmp_path / "000.png"), imgs[0])
    cv2.imwrite(str(tmp_path / "001.jpg"), imgs[1])
    (tmp_path / "002.jpg").write_bytes(b"\xff\xd8\xff\xe0 garbage, not a jpeg")
    cv2.imwrite(str(tmp_path / "003.png"), cv2.resize(imgs[2], (320, 240)))
    cv2.imwrite(str(tmp_path / "004.png"), imgs[2])
    (tmp_path / "notes.txt").write_text("ignored")
    src = open_source(str(tmp_path), expected_size=SIZE)
    assert isinstance(src, ImageFolderSource)
    src.open()
    assert [p.name for p in src.files] == ["000.png", "001.jpg", "002.jpg", "003.png", "004.png"]
    assert src.read().frame_id == 0
    assert src.read().frame_id == 1
    with pytest.raises(InvalidFrameError, match=r"002\.jpg.*undecodable"):
        src.read()
    with pytest.raises(InvalidFrameError, match=r"003\.png.*320x240"):
        src.read()
    last = src.read()
    assert last.frame_id == 2 and last.source.endswith("004.png")
    assert np.array_equal(last.image, imgs[2])
    with pytest.raises(EndOfSourceError):
        src.read()

    events: list[SourceEvent] = []
    grabber = FrameGrabber(ImageFolderSource(tmp_path, SIZE), on_event=events.append)
    with grabber:
        _wait(lambda: grabber.stats().ended, what="end of folder")
    st = grabber.stats()
    assert st.frames_read == 3 and st.invalid_frames == 2
    assert [e.kind for e in events] == ["opened", "invalid_frame", "invalid_frame", "ended"]


def test_open_errors(tmp_path: Path) -> None:
    with pytest.raises(SourceOpenError, match="neither"):
        open_source(str(tmp_path / "nothing-here"))
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(SourceOpenError, match="no"):
        ImageFolderSource(empty).open()
    grabber = FrameGrabber(ImageFolderSource(empty))
    with grabber:
        _wait(lambda: grabber.stats().ended, what="grabber to give up on a finite source")
    assert grabber.events[0].kind == "open_failed" and grabber.latest() is None


class _BlockingSource:
    """A live source whose read blocks until released: latest() must not wait for it."""

    description = "blocking"
    live = True

    def __init__(self) -> None:
        self.release = threading.Event()
        self.reading = threading.Event()
        self.closed = threading.Event()
        self.n = 0

    def open(self) -> None:
        pass

    def read(self) -> Frame:
        self.reading.set()
        if not self.closed.is_set():
            self.release.wait(10.0)
            self.release.clear()
        self.n += 1
        t = time.monotonic()
        img = np.full((480, 640, 3), self.n % 256, np.uint8)  # distinct frames, no repeats
        return Frame(img, t, self.n, self.description, t)

    def close(self) -> None:
        self.closed.set()
        self.release.set()


def test_latest_never_waits_for_the_source() -> None:
    src = _BlockingSource()
    grabber = FrameGrabber(src)
    grabber.start()
    try:
        assert src.reading.wait(5.0)
        assert grabber.latest() is None  # the grabber thread is blocked inside read()
        src.release.set()
        frame = grabber.wait_for_frame(-1, 5.0)
        assert frame is not None and frame.frame_id == 0
        # Two frames published without being taken: the older one counts as dropped.
        src.release.set()
        _wait(lambda: grabber.stats().frames_read >= 2)
        src.release.set()
        _wait(lambda: grabber.stats().frames_read >= 3)
        assert grabber.stats().frames_dropped >= 1
        latest = grabber.latest()
        assert latest is not None and latest.frame_id >= 2
    finally:
        src.close()  # unblock the fake read so that the thread sees the stop at once
        grabber.stop()
    assert not grabber.stats().connected


def _server(frame_fn: Callable[[], bytes], port: int = 0, fps: float = 40.0) -> CameraServer:
    server = CameraServer("127.0.0.1", port, frame_fn, lambda: {}, lambda on: None, fps=fps)
    server.start()
    return server


def test_mjpeg_stream_grabber_reconnects_after_loss(renderer: Renderer) -> None:
    jpeg = renderer.render_jpeg(0.0, 0.0, 0.0, 5.0, 0.0)
    server = _server(lambda: jpeg)
    port = server.port
    events: list[SourceEvent] = []
    grabber = FrameGrabber(open_source(server.url + "/stream.mjpg", SIZE), retry_s=0.1,
                           max_retry_s=0.3, on_event=events.append)
    second: CameraServer | None = None
    try:
        grabber.start()
        first = grabber.wait_for_frame(-1, 10.0)
        assert first is not None and first.image.shape == (480, 640, 3)
        assert first.source == f"stream:{server.url}/stream.mjpg"
        server.stop()
        _wait(lambda: any(e.kind == "lost" for e in events), what="loss report")
        assert not grabber.stats().connected
        last_id = grabber.latest().frame_id  # type: ignore[union-attr]
        second = _server(lambda: jpeg, port=port)
        frame = grabber.wait_for_frame(last_id, 15.0)
        assert frame is not None and frame.frame_id > last_id
        st = grabber.stats()
        assert st.reconnects >= 1 and st.losses >= 1 and st.connected
        kinds = [e.kind for e in events]
        assert kinds[0] == "opened" and "lost" in kinds and kinds.count("opened") >= 2
    finally:
        grabber.stop()
        server.stop()
        if second is not None:
            second.stop()


def test_corrupted_and_wrong_size_frames_in_stream_are_reported(renderer: Renderer) -> None:
    good = renderer.render_jpeg(0.0, 0.0, 0.0, 5.0, 0.0)
    seq = itertools.cycle([good, b"this is not a jpeg", good])
    server = _server(lambda: next(seq))
    grabber = FrameGrabber(open_source(server.url + "/stream.mjpg", SIZE))
    try:
        grabber.start()
        # The good frames are all the same image: one is published, the rest count as repeats.
        _wait(lambda: grabber.stats().invalid_frames >= 2
              and grabber.stats().frames_read + grabber.stats().frames_repeated >= 4,
              what="bad frames reported and good ones delivered")
        assert grabber.stats().losses == 0
        latest = grabber.latest()
        assert latest is not None and latest.image.shape == (480, 640, 3)
    finally:
        grabber.stop()
        server.stop()

    # A stream at another resolution than the camera model: every frame reported, none used.
    small = cv2.imencode(".jpg", cv2.resize(renderer.render(0, 0, 0, 5, 0), (320, 240)))[1]
    server = _server(lambda: small.tobytes())
    grabber = FrameGrabber(open_source(server.url + "/stream.mjpg", SIZE))
    try:
        grabber.start()
        _wait(lambda: grabber.stats().invalid_frames >= 3, what="wrong-size frames reported")
        assert grabber.latest() is None
        assert any("320x240" in e.message for e in grabber.events if e.kind == "invalid_frame")
    finally:
        grabber.stop()
        server.stop()


def test_source_kinds_and_read_only_frames(tmp_path: Path, renderer: Renderer) -> None:
    cam = open_source("0")
    assert isinstance(cam, CaptureSource) and cam.kind == "camera" and cam.live
    url = open_source("rtsp://192.0.2.1/stream")
    assert isinstance(url, CaptureSource) and url.kind == "stream" and url.live
    cv2.imwrite(str(tmp_path / "a.png"), _frames(renderer, 1)[0])
    grabber = FrameGrabber(ImageFolderSource(tmp_path, SIZE))
    with grabber:
        frame = grabber.wait_for_frame(-1, 5.0)
    assert frame is not None
    with pytest.raises(ValueError):
        frame.image[0, 0, 0] = 1  # published frames are shared: read-only


def test_vision_does_not_import_sitl() -> None:
    import subprocess
    import sys

    code = ("import sys, lqd_hil.vision, lqd_hil.vision.detect_cli, lqd_hil.vision.calibrate_cli; "
            "bad = [m for m in sys.modules if m.split('.')[0] == 'sitl']; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


class _FakeClock:
    """A monotonic clock that moves only when slept on (or stepped): pacing without waiting."""

    def __init__(self, t_s: float = 100.0) -> None:
        self.t_s = t_s
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.t_s

    def sleep(self, delay_s: float) -> None:
        self.sleeps.append(delay_s)
        self.t_s += delay_s


def _folder(tmp_path: Path, renderer: Renderer, n: int) -> Path:
    for i, img in enumerate(_frames(renderer, n)):
        cv2.imwrite(str(tmp_path / f"{i:03d}.png"), img)
    return tmp_path


def test_image_folder_is_handed_out_at_the_frame_rate(tmp_path: Path, renderer: Renderer) -> None:
    folder = _folder(tmp_path, renderer, 5)
    clock = _FakeClock()
    src = ImageFolderSource(folder, SIZE, fps=20.0, frame_latency_s=0.03, clock=clock,
                            sleep=clock.sleep)
    src.open()
    frames = [src.read() for _ in range(5)]
    with pytest.raises(EndOfSourceError):
        src.read()  # the last image, then the end: the camera stops
    assert [f.t_capture_s for f in frames] == pytest.approx([100.0 + 0.05 * i for i in range(5)])
    assert [f.t_capture_s - f.t_exposure_s for f in frames] == pytest.approx([0.03] * 5)
    assert [f.frame_id for f in frames] == list(range(5))
    assert [Path(f.source).name for f in frames] == [f"{i:03d}.png" for i in range(5)]
    # 0 (or None): as fast as the images decode, no waiting at all (offline use).
    fast = _FakeClock()
    src = ImageFolderSource(folder, SIZE, fps=0, clock=fast, sleep=fast.sleep)
    src.open()
    assert {src.read().t_capture_s for _ in range(5)} == {100.0} and fast.sleeps == []


def test_paced_folder_after_a_stall_does_not_burst(tmp_path: Path, renderer: Renderer) -> None:
    clock = _FakeClock()
    src = ImageFolderSource(_folder(tmp_path, renderer, 4), SIZE, fps=10.0, clock=clock,
                            sleep=clock.sleep)
    src.open()
    assert src.read().t_capture_s == pytest.approx(100.0)
    clock.t_s += 0.35  # the process stalled for 3.5 periods
    times = [src.read().t_capture_s for _ in range(3)]
    # read at once, then one period apart again (not three frames back to back to catch up)
    assert times == pytest.approx([100.35, 100.45, 100.55])


def test_looped_folder_starts_again_in_its_slot(tmp_path: Path, renderer: Renderer) -> None:
    clock = _FakeClock()
    src = ImageFolderSource(_folder(tmp_path, renderer, 2), SIZE, loop=True, fps=25.0,
                            clock=clock, sleep=clock.sleep)
    src.open()
    frames = [src.read() for _ in range(5)]
    assert [Path(f.source).name for f in frames] == ["000.png", "001.png"] * 2 + ["000.png"]
    assert [f.t_capture_s for f in frames] == pytest.approx([100.0 + 0.04 * i for i in range(5)])
    assert [f.frame_id for f in frames] == list(range(5))


class _FakeCapture:
    """A camera driver that takes the frame size, ignores manual exposure (set returns True,
    the value stays) and has no white-balance control (set returns False)."""

    def __init__(self) -> None:
        self.props = {cv2.CAP_PROP_FRAME_WIDTH: 1280.0, cv2.CAP_PROP_FRAME_HEIGHT: 720.0,
                      cv2.CAP_PROP_EXPOSURE: 156.0, cv2.CAP_PROP_AUTO_EXPOSURE: 3.0}

    def set(self, prop: int, value: float) -> bool:
        if prop in (cv2.CAP_PROP_FRAME_WIDTH, cv2.CAP_PROP_FRAME_HEIGHT, cv2.CAP_PROP_AUTO_EXPOSURE):
            self.props[prop] = value
            return True
        return prop == cv2.CAP_PROP_EXPOSURE

    def get(self, prop: int) -> float:
        return self.props.get(prop, 0.0)


def test_camera_controls_report_what_the_camera_accepted() -> None:
    from lqd_hil.vision.sources import CameraControls, apply_controls

    got = apply_controls(_FakeCapture(), CameraControls((640, 480), exposure=80.0,
                                                        white_balance_k=4500))
    by_name = {r.name: r for r in got}
    assert [r.name for r in got] == ["frame_width", "frame_height", "auto_exposure", "exposure",
                                     "auto_wb", "wb_temperature"]
    assert by_name["frame_width"].accepted and by_name["frame_height"].read_back == 480.0
    assert by_name["auto_exposure"].accepted and by_name["auto_exposure"].requested == 1.0
    # set() said yes but the driver kept its own value: not accepted
    assert by_name["exposure"].set_ok and not by_name["exposure"].accepted
    assert by_name["exposure"].read_back == 156.0
    assert not by_name["wb_temperature"].set_ok and not by_name["wb_temperature"].accepted
    assert "exposure 80: REFUSED (reads 156)" in [str(r) for r in got]
    # nothing asked, nothing touched
    assert apply_controls(_FakeCapture(), CameraControls()) == ()
