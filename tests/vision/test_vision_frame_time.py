"""Frame exposure times, repeated frames, and the latency estimator (mock frames, no camera)."""

from __future__ import annotations

import functools
import math
import statistics
import threading
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest
from waiting import wait_for

from lqd_hil.runtime.vision_worker import DetectionWorker
from lqd_hil.vision import (
    CameraModel,
    EndOfSourceError,
    Frame,
    VisionConfig,
    VisionConfigError,
)
from lqd_hil.vision.images import BACKEND_MAX_AGE_S, estimate_exposure, same_image
from lqd_hil.vision.latency import estimate_latency
from lqd_hil.vision.sources import CaptureSource, FrameGrabber, ImageFolderSource, open_source
from sitl.camera import Renderer, SceneConfig
from sitl.http import CameraServer

SIZE = (640, 480)


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    return Renderer(scene=SceneConfig(clutter_count=3), seed=4)


# ---------------------------------------------------------------------------------- exposure
def test_exposure_uses_a_plausible_backend_timestamp_else_the_latency() -> None:
    assert estimate_exposure(100.0, 0.12, 99.95) == (99.95, "backend")
    assert estimate_exposure(100.0, 0.12, None) == pytest.approx((99.88, "latency"))
    for bad in (0.0, math.nan, 1.7e9, 100.0 - BACKEND_MAX_AGE_S - 0.01, 100.01):
        # no timestamp yet (0), another clock (wall time), a stale or a future one
        t, basis = estimate_exposure(100.0, 0.12, bad)
        assert basis == "latency" and t == pytest.approx(99.88), bad


def test_frame_latency_config_key() -> None:
    assert VisionConfig().frame_latency_s == 0.1
    assert VisionConfig.from_mapping({"frame_latency_s": 0}).frame_latency_s == 0
    for bad in (-0.01, 1.5, math.nan, "0.1", True):
        with pytest.raises(VisionConfigError, match="frame_latency_s"):
            VisionConfig.from_mapping({"frame_latency_s": bad})


class _FakeCapture:
    """cv2.VideoCapture stand-in: a backend name and a CAP_PROP_POS_MSEC per frame."""

    backend = "V4L2"
    pos_msec: Callable[[], float] = staticmethod(lambda: 0.0)

    def __init__(self, *args: object) -> None:
        self.image = np.full((480, 640, 3), 7, np.uint8)

    def isOpened(self) -> bool:
        return True

    def getBackendName(self) -> str:
        return self.backend

    def read(self) -> tuple[bool, np.ndarray]:
        self.image = self.image.copy()
        self.image[0, 0, 0] += 1
        return True, self.image

    def set(self, prop: int, value: float) -> bool:  # the frame size asked for at open
        return prop in (cv2.CAP_PROP_FRAME_WIDTH, cv2.CAP_PROP_FRAME_HEIGHT)

    def get(self, prop: int) -> float:
        if prop == cv2.CAP_PROP_FRAME_WIDTH:
            return 640.0
        if prop == cv2.CAP_PROP_FRAME_HEIGHT:
            return 480.0
        assert prop == cv2.CAP_PROP_POS_MSEC
        return self.pos_msec()

    def release(self) -> None:
        pass


@pytest.mark.parametrize("backend", ["V4L2", "FFMPEG"])
def test_camera_frames_carry_the_v4l2_buffer_timestamp(monkeypatch: pytest.MonkeyPatch,
                                                       backend: str) -> None:
    # A V4L2 buffer timestamp (CLOCK_MONOTONIC, in ms) 80 ms before the read is the exposure;
    # the same property of another backend is not a capture time and is ignored.
    fake = type("Fake", (_FakeCapture,), {"backend": backend,
                                           "pos_msec": staticmethod(
                                               lambda: (time.monotonic() - 0.08) * 1e3)})
    monkeypatch.setattr(cv2, "VideoCapture", fake)
    src = CaptureSource(0, SIZE, frame_latency_s=0.03)
    src.open()
    frames = [src.read() for _ in range(3)]
    src.close()
    for f in frames:
        if backend == "V4L2":
            assert f.exposure_basis == "backend"
            assert f.t_capture_s - f.t_exposure_s == pytest.approx(0.08, abs=0.02)
        else:
            assert f.exposure_basis == "latency"
            assert f.t_capture_s - f.t_exposure_s == pytest.approx(0.03)


def test_v4l2_without_a_timestamp_yet_falls_back(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(cv2, "VideoCapture", _FakeCapture)  # POS_MSEC 0: no frame grabbed yet
    src = CaptureSource("0", SIZE, frame_latency_s=0.05)
    src.open()
    f = src.read()
    assert (f.exposure_basis, f.t_capture_s - f.t_exposure_s) == ("latency", pytest.approx(0.05))


def test_file_and_folder_frames_use_the_configured_latency(tmp_path: Path,
                                                           renderer: Renderer) -> None:
    img = renderer.render(0.0, 0.0, 0.0, 5.0, 0.0)
    cv2.imwrite(str(tmp_path / "a.png"), img)
    src = open_source(str(tmp_path), SIZE, frame_latency_s=0.07)
    assert isinstance(src, ImageFolderSource)
    src.open()
    f = src.read()
    assert f.exposure_basis == "latency" and f.t_capture_s - f.t_exposure_s == pytest.approx(0.07)
    video = tmp_path / "v.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"MJPG"), 20.0, SIZE)
    writer.write(img)
    writer.release()
    vsrc = open_source(str(video), SIZE, frame_latency_s=0.2)
    vsrc.open()
    g = vsrc.read()
    vsrc.close()
    assert g.exposure_basis == "latency" and g.t_capture_s - g.t_exposure_s == pytest.approx(0.2)


# ---------------------------------------------------------------------------------- repeats
def test_same_image_is_exact_and_cheap() -> None:
    rng = np.random.default_rng(3)
    a = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    b = a.copy()
    assert same_image(a, b)
    for idx in [(0, 0, 0), (479, 639, 2), (17, 301, 1)]:  # one byte anywhere, not only sampled
        c = a.copy()
        c[idx] ^= 1
        assert not same_image(a, c), idx
    assert not same_image(a, a[:, :320])
    odd = rng.integers(0, 256, (9, 11, 3), dtype=np.uint8)  # not a whole number of 8-byte words
    assert same_image(odd, odd.copy()) and not same_image(odd, odd[::-1].copy())
    # Cost for the worst case (a real repeat: every byte compared), 640x480.
    times = []
    for _ in range(60):
        t0 = time.perf_counter()
        same_image(a, b)
        times.append(time.perf_counter() - t0)
    assert statistics.median(times) < 1e-3


class _ScriptedSource:
    """A live source playing a list of images, one per ``gate`` release; ends when closed."""

    description = "scripted"
    live = True

    def __init__(self, images: list[np.ndarray]) -> None:
        self.images = images
        self.pos = 0
        self.gate = threading.Semaphore(0)
        self.closed = threading.Event()

    def open(self) -> None:
        pass

    def read(self) -> Frame:
        while not self.gate.acquire(timeout=0.02):
            if self.closed.is_set():
                raise EndOfSourceError("closed")
        img = self.images[self.pos].copy()  # a decoder hands out a fresh array every time
        self.pos += 1
        t = 100.0 + self.pos
        return Frame(img, t, self.pos, self.description, t - 0.1)

    def close(self) -> None:
        self.closed.set()


def test_repeated_frames_are_counted_not_published() -> None:
    a, b, c = (np.full((480, 640, 3), v, np.uint8) for v in (10, 20, 30))
    src = _ScriptedSource([a, a, b, b, b, c])
    g = FrameGrabber(src)
    g.start()
    try:
        seen: list[tuple[int, float, float]] = []
        for n_release, (n_read, n_rep) in zip((2, 3, 1), ((1, 1), (2, 3), (3, 3)), strict=True):
            for _ in range(n_release):
                src.gate.release()
            wait_for(lambda n_read=n_read, n_rep=n_rep: (g.stats().frames_read,
                                                          g.stats().frames_repeated)
                     == (n_read, n_rep), 5.0, f"{n_read} frames and {n_rep} repeats")
            f = g.latest()
            assert f is not None
            seen.append((int(f.image[0, 0, 0]), f.t_capture_s, f.t_exposure_s))
        # A, B, C, each with its first copy's receive and exposure times.
        assert seen == [(10, 101.0, 100.9), (20, 103.0, 102.9), (30, 106.0, 105.9)]
        assert g.stats().frames_dropped == 0
    finally:
        src.close()
        g.stop()


def test_repeats_in_an_mjpeg_stream(renderer: Renderer) -> None:
    # A stream at 40 parts/s whose image changes every 4th part (as a 30 frame/s stream of a
    # 12 render/s camera does): each render is published once.
    jpegs = [renderer.render_jpeg(0.0, 0.0, 0.02 * i, 5.0, 0.0, t_s=0.1 * i) for i in range(3)]
    parts = iter(range(10**6))

    def frame_fn() -> bytes:
        return jpegs[(next(parts) // 4) % len(jpegs)]

    server = CameraServer("127.0.0.1", 0, frame_fn, lambda: {}, lambda on: None, fps=40.0)
    server.start()
    grabber = FrameGrabber(open_source(server.url + "/stream.mjpg", SIZE))
    try:
        grabber.start()
        wait_for(lambda: grabber.stats().frames_read >= 6, 20.0, "six renders from the stream")
        st = grabber.stats()
        assert st.frames_repeated >= 2 * st.frames_read
        assert st.frames_repeated <= 4 * st.frames_read
    finally:
        grabber.stop()
        server.stop()


def test_worker_sightings_carry_the_exposure_time(tmp_path: Path, renderer: Renderer) -> None:
    img = renderer.render(0.0, 0.0, 0.05, 5.0, 0.0)
    other = renderer.render(0.0, 0.0, -0.05, 5.0, 0.0)
    for i, im in enumerate([img, img, other]):  # a repeat in the middle
        cv2.imwrite(str(tmp_path / f"{i}.png"), im)
    worker = DetectionWorker(functools.partial(ImageFolderSource, tmp_path, SIZE,
                                               frame_latency_s=0.09),
                             VisionConfig(), CameraModel.default())
    worker.start()
    try:
        wait_for(lambda: worker.stats().ended and worker.frames == 2, 30.0, "two segmented frames")
        s = worker.latest()
        assert s is not None and s.detection.detected
        assert s.t_capture_s - s.t_exposure_s == pytest.approx(0.09)
        assert worker.stats().frames_repeated == 1
    finally:
        worker.stop()


# ---------------------------------------------------------------------------------- latency
def _drive(latency_s: float, seed: int, speed_m_s: float = 0.3,
           yaw_rate: Callable[[np.ndarray], np.ndarray] | None = None,
           duration_s: float = 20.0) -> dict[str, np.ndarray]:
    """A rover swerving towards a pylon: frames exposed ~12/s, received ``latency_s`` later;
    the heading at 25 Hz. Counter-clockwise angles, bearing positive left."""
    rng = np.random.default_rng(seed)
    dt = 0.002
    t = np.arange(0.0, duration_s, dt)
    w = (yaw_rate(t) if yaw_rate is not None
         else 0.12 * np.sin(2 * np.pi * 0.23 * t) + 0.07 * np.sin(2 * np.pi * 0.61 * t + 1.0))
    psi = np.cumsum(w) * dt
    x, y = np.cumsum(speed_m_s * np.cos(psi)) * dt, np.cumsum(speed_m_s * np.sin(psi)) * dt
    pylon = (6.5, 0.4)
    los = np.arctan2(pylon[1] - y, pylon[0] - x)
    rho = np.hypot(pylon[0] - x, pylon[1] - y)
    t_exp = np.cumsum(rng.uniform(0.06, 0.105, 400))
    t_exp = t_exp[t_exp < duration_s - 0.5]
    t_yaw = np.arange(0.0, duration_s, 0.04)
    return {
        "t_frame": t_exp + latency_s + rng.uniform(0.0, 0.005, t_exp.size),
        "bearing": np.interp(t_exp, t, los - psi) + rng.normal(0.0, 0.002, t_exp.size),
        "t_yaw": t_yaw,
        "yaw": np.interp(t_yaw, t, psi) + rng.normal(0.0, 0.001, t_yaw.size),
        "k": speed_m_s / np.interp(t_exp, t, rho),
    }


@pytest.mark.parametrize(("latency_s", "seed"), [(0.15, 1), (0.15, 2), (0.05, 3), (0.3, 4)])
def test_latency_recovered_from_a_swerving_approach(latency_s: float, seed: int) -> None:
    d = _drive(latency_s, seed)
    est = estimate_latency(d["t_frame"], d["bearing"], d["t_yaw"], d["yaw"],
                           speed_over_range_per_s=d["k"])
    assert est.ok and est.reason == "ok", est
    assert est.latency_s == pytest.approx(latency_s, abs=0.02)
    assert 0 < est.sd_s < 0.01 and est.turning_rad_s > math.radians(1.0)
    assert abs(est.latency_s - latency_s) < 4 * est.sd_s + 0.005  # the sd is honest


def test_latency_with_ned_yaw_and_turning_in_place() -> None:
    d = _drive(0.15, 5, speed_m_s=0.0)
    est = estimate_latency(d["t_frame"], d["bearing"], d["t_yaw"], -d["yaw"], yaw_clockwise=True)
    assert est.ok and est.latency_s == pytest.approx(0.15, abs=0.02)
    wrong_sense = estimate_latency(d["t_frame"], d["bearing"], d["t_yaw"], -d["yaw"])
    assert not (wrong_sense.ok and abs(wrong_sense.latency_s - 0.15) < 0.02)


def test_the_rovers_own_motion_biases_an_uncorrected_estimate() -> None:
    d = _drive(0.15, 6)
    raw = estimate_latency(d["t_frame"], d["bearing"], d["t_yaw"], d["yaw"])
    fixed = estimate_latency(d["t_frame"], d["bearing"], d["t_yaw"], d["yaw"],
                             speed_over_range_per_s=d["k"])
    assert abs(fixed.latency_s - 0.15) < 0.01 < abs(raw.latency_s - 0.15)


@pytest.mark.parametrize("rate", [0.0, 0.1], ids=["straight", "steady_turn"])
def test_latency_refused_without_changes_of_turn_rate(rate: float) -> None:
    d = _drive(0.15, 7, yaw_rate=lambda t: np.full_like(t, rate))
    est = estimate_latency(d["t_frame"], d["bearing"], d["t_yaw"], d["yaw"],
                           speed_over_range_per_s=d["k"])
    assert not est.ok and est.reason == "not_enough_turning" and math.isnan(est.latency_s)


def test_latency_refused_with_too_few_frames_or_out_of_range() -> None:
    d = _drive(0.15, 8, duration_s=3.0)
    est = estimate_latency(d["t_frame"], d["bearing"], d["t_yaw"], d["yaw"])
    assert not est.ok and est.reason == "not_enough_frames"
    d = _drive(0.45, 9)
    est = estimate_latency(d["t_frame"], d["bearing"], d["t_yaw"], d["yaw"],
                           speed_over_range_per_s=d["k"], max_latency_s=0.3)
    assert not est.ok and est.reason == "at_search_bound" and est.latency_s == pytest.approx(0.3)
    with pytest.raises(ValueError):
        estimate_latency([0.0], [0.0, 1.0], [0.0], [0.0])


SITL_LOGS = Path(__file__).resolve().parents[3] / "shared" / "data" / "ardupilot-rover-sitl"


@pytest.mark.skipif(not (SITL_LOGS / "lqd-2-frames.mcap").exists(),
                    reason="recorded ArduPilot SITL logs not present (development machine only)")
def test_latency_of_recorded_runs_on_ardupilot_sitl() -> None:
    """Runs of lqd-hil on ArduPilot's Rover SITL with an MJPEG bridge camera whose bearings were
    measured (by a fit) 150-160 ms older than the ticks, the frames' receive times 21-22 ms."""
    from lqd_hil.flightlog.reader import FlightLog

    for name in ("lqd-1", "lqd-2-frames"):
        log = FlightLog.open(SITL_LOGS / f"{name}.mcap", warn=False)
        t_yaw, yaw, t_frame, bearing, k = [], [], [], [], []
        for tick in log.ticks:
            tel, det = tick.telemetry, tick.detection
            if tel is None:
                continue
            t_yaw.append(tick.t_s - tel["age_s"])
            yaw.append(tel["yaw_ned_rad"])
            if (det is None or not det.get("detected") or tick.frame_t_s is None
                    or (bearing and bearing[-1] == det["bearing_rad"])):
                continue  # no pylon, or the same frame (or a repeat of it) again
            t_frame.append(tick.frame_t_s)
            bearing.append(det["bearing_rad"])
            k.append(tel["speed_m_s"] / max(tick.x_hat[0], 0.5) if tick.x_hat else 0.0)
        ty, first = np.unique(t_yaw, return_index=True)
        est = estimate_latency(t_frame, bearing, ty, np.asarray(yaw)[first], yaw_clockwise=True,
                               speed_over_range_per_s=k)
        assert est.ok, (name, est)
        assert 0.09 < est.latency_s < 0.16, (name, est)
