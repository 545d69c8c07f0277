"""Frame sources (USB camera, MJPEG/RTSP URL, video file, image folder) and a background grabber.

Every source has ``open()``, ``read() -> Frame`` and ``close()``. ``read`` raises
InvalidFrameError for one bad frame (the source stays usable), SourceLostError when a live source
stops delivering, EndOfSourceError at the end of a file or folder. Frames carry
``time.monotonic()`` taken right after the read (the receive time), an estimate of the exposure
time on the same clock and an increasing id.

Exposure time: OpenCV's ``CAP_PROP_POS_MSEC`` is a real capture time only for the V4L2 backend
(a USB camera on Linux): there it is the driver's buffer timestamp, on CLOCK_MONOTONIC (the clock
of ``time.monotonic()``), which the UVC driver takes at the start of the exposure. For FFmpeg
(stream URLs, video files) it is the frame's presentation time from the start of the stream, not
a time on our clock; the others have none. So V4L2 frames use their timestamp (when plausible,
:func:`~lqd_hil.vision.images.estimate_exposure`), every other frame ``receive time -
frame_latency_s``.

:class:`FrameGrabber` reads a source in a thread and keeps only the newest frame; ``latest()``
never blocks on I/O. A frame whose image is identical to the previous one (a stream re-sending
its last image) is a repeat: counted, not published. A lost source is reported (``events``) and
reopened with back-off.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2

from lqd_hil.vision.config import DEFAULT_FRAME_LATENCY_S
from lqd_hil.vision.errors import (
    EndOfSourceError,
    FrameSourceError,
    InvalidFrameError,
    SourceLostError,
    SourceOpenError,
)
from lqd_hil.vision.images import Frame, estimate_exposure, same_image, validate_frame
from lqd_hil.vision.mjpeg import MjpegSource

__all__ = [
    "CameraControls",
    "CaptureSource",
    "ControlResult",
    "FrameGrabber",
    "FrameSource",
    "GrabberStats",
    "ImageFolderSource",
    "SourceEvent",
    "open_source",
]

_log = logging.getLogger(__name__)
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".tif", ".tiff")
_URL_SCHEMES = ("http://", "https://", "rtsp://", "rtsps://", "rtmp://", "udp://", "tcp://")


class FrameSource(Protocol):
    """What the grabber and the runtime need of a source."""

    description: str
    live: bool
    """True for cameras and streams (reconnect on loss), False for files and folders."""

    def open(self) -> None: ...
    def read(self) -> Frame: ...
    def close(self) -> None: ...


@dataclass(frozen=True, slots=True)
class CameraControls:
    """What to ask of a USB camera when it opens: frame size, and where given a manual exposure
    (``vision.exposure``, the driver's units) and a fixed white balance (``vision.white_balance_k``,
    kelvin); None leaves the camera's own setting (automatic)."""

    size: tuple[int, int] | None = None
    exposure: float | None = None
    white_balance_k: int | None = None


@dataclass(frozen=True, slots=True)
class ControlResult:
    """One capture property asked of the camera: what was requested, whether OpenCV's ``set``
    returned True, what ``get`` reads back afterwards, and ``accepted`` (set and read back
    within 1 %; a driver that ignores a property returns False or keeps its value)."""

    name: str
    requested: float
    set_ok: bool
    read_back: float
    accepted: bool

    def __str__(self) -> str:
        verdict = "accepted" if self.accepted else "REFUSED"
        return f"{self.name} {self.requested:g}: {verdict} (reads {self.read_back:g})"


class _Capture(Protocol):
    def set(self, prop: int, value: float) -> bool: ...
    def get(self, prop: int) -> float: ...


# V4L2 (Linux) reads CAP_PROP_AUTO_EXPOSURE as the UVC menu: 1 manual, 3 aperture priority
# (automatic); DirectShow and MSMF as 0.25 manual / 0.75 automatic.
_MANUAL_EXPOSURE = {"V4L2": 1.0}


def apply_controls(cap: _Capture, controls: CameraControls,
                   backend: str = "V4L2") -> tuple[ControlResult, ...]:
    """Ask ``cap`` for the frame size, manual exposure and fixed white balance of ``controls``
    (in that order: a driver may reset exposure on a size change) and report what it accepted.
    Automatic modes are switched off first (CAP_PROP_AUTO_EXPOSURE, CAP_PROP_AUTO_WB)."""
    asks: list[tuple[str, int, float]] = []
    if controls.size is not None:
        asks += [("frame_width", cv2.CAP_PROP_FRAME_WIDTH, float(controls.size[0])),
                 ("frame_height", cv2.CAP_PROP_FRAME_HEIGHT, float(controls.size[1]))]
    if controls.exposure is not None:
        asks += [("auto_exposure", cv2.CAP_PROP_AUTO_EXPOSURE, _MANUAL_EXPOSURE.get(backend, 0.25)),
                 ("exposure", cv2.CAP_PROP_EXPOSURE, float(controls.exposure))]
    if controls.white_balance_k is not None:
        asks += [("auto_wb", cv2.CAP_PROP_AUTO_WB, 0.0),
                 ("wb_temperature", cv2.CAP_PROP_WB_TEMPERATURE, float(controls.white_balance_k))]
    out = []
    for name, prop, value in asks:
        try:
            ok = bool(cap.set(prop, value))
            back = float(cap.get(prop))
        except cv2.error:
            ok, back = False, math.nan
        accepted = ok and math.isfinite(back) and abs(back - value) <= 0.01 * max(abs(value), 1.0)
        out.append(ControlResult(name, value, ok, back, accepted))
    return tuple(out)


class _Pacer:
    """Hands out read slots ``1/fps`` apart on ``clock`` (a replayed file or folder behaves like a
    camera): :meth:`start` at open, :meth:`wait` before each read sleeps until the next slot.

    The first slot is at :meth:`start`. A read that fell more than one period behind (a slow
    disk, a stalled process) re-anchors the schedule at now instead of bursting to catch up.
    ``fps`` None or 0: no pacing, reads go as fast as they are made.
    """

    def __init__(self, fps: float | None, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.period_s = 1.0 / fps if fps else 0.0
        self._clock = clock
        self._sleep = sleep
        self._next_t = 0.0

    def start(self) -> None:
        self._next_t = self._clock()

    def wait(self) -> None:
        if self.period_s <= 0.0:
            return
        now = self._clock()
        if self._next_t < now - self.period_s:
            self._next_t = now
        delay = self._next_t - now
        if delay > 0.0:
            self._sleep(delay)
        self._next_t += self.period_s


class _Counter:
    def __init__(self) -> None:
        self._next = 0

    def take(self) -> int:
        n = self._next
        self._next += 1
        return n


class CaptureSource:
    """cv2.VideoCapture of a USB camera index, a stream URL (FFmpeg backend) or a video file.

    Args:
        spec: camera index (int or digit string), URL, or video file path.
        expected_size: (width, height) every frame must have, or None.
        timeout_s: open and read timeout for streams (FFmpeg backend).
        fps: for video files, pace reads to this rate (None = as fast as read).
        max_failed_reads: a live source whose read fails this many times in a row is lost;
            a single failed read is an undecodable frame (FFmpeg skips a corrupted JPEG of an
            MJPEG stream and the next read succeeds).
        frame_latency_s: exposure-to-receive delay assumed where the backend gives no capture
            time (``vision.frame_latency_s``).
        controls: for a camera index, the exposure and white balance to ask for (the frame
            size asked for is ``expected_size``); :attr:`controls_applied` says what the
            camera accepted, and the grabber's "opened" event repeats it.
    """

    def __init__(self, spec: int | str, expected_size: tuple[int, int] | None = None,
                 timeout_s: float = 3.0, fps: float | None = None,
                 max_failed_reads: int = 5,
                 frame_latency_s: float = DEFAULT_FRAME_LATENCY_S,
                 controls: CameraControls | None = None) -> None:
        if max_failed_reads < 1:
            raise ValueError("max_failed_reads must be >= 1")
        self.frame_latency_s = float(frame_latency_s)
        self.backend_timestamps = False
        """True while the open capture is V4L2, whose CAP_PROP_POS_MSEC is the capture time."""
        self.max_failed_reads = max_failed_reads
        self._failed = 0
        self._spec = spec
        self.expected_size = expected_size
        self.timeout_s = float(timeout_s)
        if isinstance(spec, int) or (isinstance(spec, str) and spec.isdigit()):
            self.kind = "camera"
            self._target: int | str = int(spec)
        elif isinstance(spec, str) and spec.lower().startswith(_URL_SCHEMES):
            self.kind = "stream"
            self._target = spec
        else:
            self.kind = "file"
            self._target = str(spec)
        self.description = f"{self.kind}:{spec}"
        self.live = self.kind != "file"
        self._pacer = _Pacer(fps)
        self._cap: cv2.VideoCapture | None = None
        self._ids = _Counter()
        self.controls = controls if controls is not None else CameraControls()
        self.controls_applied: tuple[ControlResult, ...] = ()

    @property
    def controls_summary(self) -> str:
        """What the camera accepted of the controls asked for, one line ("" for none)."""
        return ", ".join(str(r) for r in self.controls_applied)

    def open(self) -> None:
        self.close()
        ms = int(self.timeout_s * 1000)
        params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, ms, cv2.CAP_PROP_READ_TIMEOUT_MSEC, ms]
        if self.kind == "file" and not Path(str(self._target)).is_file():
            raise SourceOpenError(f"video file {self._target} does not exist")
        if self.kind == "camera":
            cap = cv2.VideoCapture(int(self._target))
        else:
            cap = cv2.VideoCapture(str(self._target), cv2.CAP_FFMPEG, params)
        if not cap.isOpened():
            cap.release()
            raise SourceOpenError(f"cannot open {self.description}")
        self._cap = cap
        self._failed = 0
        self._pacer.start()
        backend = _backend_name(cap)
        self.backend_timestamps = self.kind == "camera" and backend == "V4L2"
        if self.kind == "camera":
            wanted = dataclasses.replace(self.controls, size=self.expected_size)
            self.controls_applied = apply_controls(cap, wanted, backend)
            for r in self.controls_applied:
                _log.log(logging.INFO if r.accepted else logging.WARNING, "%s: %s",
                         self.description, r)

    def read(self) -> Frame:
        if self._cap is None:
            raise SourceLostError(f"{self.description} is not open")
        self._pacer.wait()
        ok, img = self._cap.read()
        t = time.monotonic()
        if not ok:
            if self.kind == "file":
                raise EndOfSourceError(f"end of {self.description}")
            self._failed += 1
            if self._failed >= self.max_failed_reads:
                raise SourceLostError(f"{self.description} stopped delivering frames "
                                      f"({self._failed} failed reads in a row)")
            raise InvalidFrameError(f"{self.description}: frame could not be read or decoded")
        self._failed = 0
        image = validate_frame(img, self.expected_size)
        t_backend = (self._cap.get(cv2.CAP_PROP_POS_MSEC) * 1e-3 if self.backend_timestamps
                     else None)
        t_exp, basis = estimate_exposure(t, self.frame_latency_s, t_backend)
        return Frame(image, t, self._ids.take(), self.description, t_exp, basis)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None
        self.backend_timestamps = False


def _backend_name(cap: cv2.VideoCapture) -> str:
    try:
        return str(cap.getBackendName())
    except cv2.error:
        return ""


class ImageFolderSource:
    """Images of a folder in name order (png, jpg, bmp, ppm, tif), replayed like a camera.

    ``fps`` (``vision.folder_fps``) hands the images out at that rate on ``clock`` (the runtime's
    monotonic clock; ``sleep`` waits on it), so a folder given as ``--camera`` lasts as long as
    the camera that recorded it; None or 0 reads them as fast as they decode (offline use).
    Each frame's receive time is ``clock()`` right after the read. After the last image the
    source ends (:class:`EndOfSourceError`, the grabber's "ended" event), or with ``loop`` starts
    again at the first. An unreadable or wrong-size file raises InvalidFrameError naming the
    file; the next read continues with the next file, in its own slot.
    """

    live = False

    def __init__(self, folder: str | Path, expected_size: tuple[int, int] | None = None,
                 loop: bool = False, fps: float | None = None,
                 frame_latency_s: float = DEFAULT_FRAME_LATENCY_S,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.folder = Path(folder)
        self.frame_latency_s = float(frame_latency_s)
        self.expected_size = expected_size
        self.loop = loop
        self.description = f"folder:{self.folder}"
        self._clock = clock
        self._pacer = _Pacer(fps, clock, sleep)
        self._files: list[Path] = []
        self._pos = 0
        self._ids = _Counter()

    def open(self) -> None:
        if not self.folder.is_dir():
            raise SourceOpenError(f"image folder {self.folder} does not exist")
        self._files = sorted(p for p in self.folder.iterdir()
                             if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
        if not self._files:
            raise SourceOpenError(f"image folder {self.folder} holds no {IMAGE_SUFFIXES} images")
        self._pos = 0
        self._pacer.start()

    @property
    def files(self) -> tuple[Path, ...]:
        return tuple(self._files)

    def read(self) -> Frame:
        if not self._files:
            raise SourceLostError(f"{self.description} is not open")
        if self._pos >= len(self._files):
            if not self.loop:
                raise EndOfSourceError(f"end of {self.description}")
            self._pos = 0
        path = self._files[self._pos]
        self._pos += 1
        self._pacer.wait()
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        t = self._clock()
        try:
            image = validate_frame(img, self.expected_size)
        except InvalidFrameError as exc:
            raise InvalidFrameError(f"{path.name}: {exc}") from exc
        t_exp, basis = estimate_exposure(t, self.frame_latency_s)
        return Frame(image, t, self._ids.take(), str(path), t_exp, basis)

    def close(self) -> None:
        self._files = []


def open_source(spec: int | str, expected_size: tuple[int, int] | None = None,
                fps: float | None = None, loop: bool = False,
                frame_latency_s: float = DEFAULT_FRAME_LATENCY_S,
                controls: CameraControls | None = None) -> FrameSource:
    """The source for a ``--camera`` argument: an index ("0"), a URL, a video file or a folder.

    The source is returned unopened. An ``http://`` URL is read by
    :class:`~lqd_hil.vision.mjpeg.MjpegSource` (newest part only, FFmpeg for anything that is no
    multipart stream), every other URL, a camera index and a video file by :class:`CaptureSource`.
    ``fps`` paces files and folders (None: as fast as read);
    ``loop`` repeats a folder;
    ``frame_latency_s`` (``vision.frame_latency_s``) dates frames without a backend timestamp;
    ``controls`` (exposure, white balance) are asked of a camera index.
    """
    if isinstance(spec, str) and not spec.isdigit() and not spec.lower().startswith(_URL_SCHEMES):
        p = Path(spec)
        if p.is_dir():
            return ImageFolderSource(p, expected_size, loop=loop, fps=fps,
                                     frame_latency_s=frame_latency_s)
        if not p.exists():
            raise SourceOpenError(f"camera source {spec!r} is neither a camera index, a URL, "
                                  "an existing video file nor an image folder")
    if isinstance(spec, str) and spec.lower().startswith("http://"):
        return MjpegSource(spec, expected_size, frame_latency_s=frame_latency_s)
    return CaptureSource(spec, expected_size, fps=fps, frame_latency_s=frame_latency_s,
                         controls=controls)


@dataclass(frozen=True, slots=True)
class SourceEvent:
    """Something the grabber reports: kind is "opened", "open_failed", "lost", "invalid_frame"
    or "ended"; t_s is time.monotonic()."""

    kind: str
    t_s: float
    message: str


@dataclass(frozen=True, slots=True)
class GrabberStats:
    frames_read: int
    frames_dropped: int
    """Frames replaced by a newer one before anybody took them."""
    frames_repeated: int
    """Frames identical to the one before (a stream re-sending its last image): not published."""
    invalid_frames: int
    losses: int
    reconnects: int
    connected: bool
    ended: bool
    frames_skipped: int = 0
    """Stream parts the source replaced by a newer one before decoding them (the reader was
    behind: :attr:`~lqd_hil.vision.mjpeg.MjpegSource.parts_skipped`); 0 for other sources."""


class FrameGrabber:
    """Reads ``source`` in a background thread, keeping only the newest frame.

    ``latest()`` returns the newest valid frame (or None) at once. Bad frames are counted and
    reported, not published; so are repeats (an image identical to the previous one read, checked
    with :func:`~lqd_hil.vision.images.same_image`: the first copy stays, with its times). A live
    source that is lost (or cannot be opened) is retried with back-off from ``retry_s`` up to
    ``max_retry_s``; a finite source ends with an "ended" event.
    ``on_event`` (optional) is called from the grabber thread for every event; the last 100
    events are kept in :attr:`events`.
    """

    def __init__(self, source: FrameSource, retry_s: float = 0.2, max_retry_s: float = 2.0,
                 on_event: Callable[[SourceEvent], None] | None = None) -> None:
        if not 0 < retry_s <= max_retry_s:
            raise ValueError("need 0 < retry_s <= max_retry_s")
        self.source = source
        self.retry_s = retry_s
        self.max_retry_s = max_retry_s
        self.on_event = on_event
        self.events: deque[SourceEvent] = deque(maxlen=100)
        self._lock = threading.Lock()
        self._new_frame = threading.Condition(self._lock)
        self._stop = threading.Event()
        self._latest: Frame | None = None
        self._taken_id = -1
        self._ids = _Counter()
        self._n_read = self._n_dropped = self._n_invalid = self._n_lost = self._n_reconnect = 0
        self._n_repeated = 0
        self._previous: Frame | None = None  # last frame read (grabber thread only)
        self._connected = False
        self._ended = False
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ consumer side
    def latest(self) -> Frame | None:
        """The newest frame, or None if none has arrived yet. Never blocks on I/O."""
        with self._lock:
            frame = self._latest
            if frame is not None:
                self._taken_id = frame.frame_id
            return frame

    def wait_for_frame(self, after_id: int = -1, timeout_s: float = 5.0) -> Frame | None:
        """Block until a frame newer than ``after_id`` arrives (for tests and start-up)."""
        deadline = time.monotonic() + timeout_s
        with self._new_frame:
            while self._latest is None or self._latest.frame_id <= after_id:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._ended:
                    return None
                self._new_frame.wait(remaining)
            self._taken_id = self._latest.frame_id
            return self._latest

    def stats(self) -> GrabberStats:
        with self._lock:
            return GrabberStats(
                frames_read=self._n_read, frames_dropped=self._n_dropped,
                frames_repeated=self._n_repeated, invalid_frames=self._n_invalid,
                losses=self._n_lost, reconnects=self._n_reconnect, connected=self._connected,
                ended=self._ended, frames_skipped=int(getattr(self.source, "parts_skipped", 0)))

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("FrameGrabber already started")
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="frame-grabber", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the thread and close the source. A read blocked inside OpenCV ends by its own
        timeout (CaptureSource.timeout_s)."""
        self._stop.set()
        with self._new_frame:
            self._new_frame.notify_all()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def __enter__(self) -> FrameGrabber:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ grabber thread
    def _event(self, kind: str, message: str) -> None:
        ev = SourceEvent(kind, time.monotonic(), message)
        self.events.append(ev)
        level = logging.INFO if kind == "opened" else logging.WARNING
        _log.log(level, "frame source %s: %s", kind, message)
        if self.on_event is not None:
            try:
                self.on_event(ev)
            except Exception:  # a faulty callback must not stop the camera
                _log.exception("frame source event callback failed")

    def _publish(self, frame: Frame) -> None:
        # Renumber across reconnects so ids keep increasing for the consumer.
        frame.image.setflags(write=False)  # shared with every consumer: read-only
        frame = dataclasses.replace(frame, frame_id=self._ids.take())
        with self._new_frame:
            if self._latest is not None and self._latest.frame_id != self._taken_id:
                self._n_dropped += 1
            self._latest = frame
            self._n_read += 1
            self._new_frame.notify_all()

    def _run(self) -> None:
        src = self.source
        delay = self.retry_s
        opened_once = False
        try:
            while not self._stop.is_set():
                try:
                    src.open()
                except FrameSourceError as exc:
                    self._event("open_failed", str(exc))
                    if not src.live:
                        break
                    self._stop.wait(delay)
                    delay = min(delay * 2, self.max_retry_s)
                    continue
                with self._lock:
                    self._connected = True
                    if opened_once:
                        self._n_reconnect += 1
                extra = getattr(src, "controls_summary", "")
                self._event("opened", f"{src.description}; {extra}" if extra else src.description)
                opened_once = True
                delay = self.retry_s
                if self._read_until_lost():
                    break
                with self._lock:
                    self._connected = False
                src.close()
        finally:
            src.close()
            with self._new_frame:
                self._connected = False
                self._ended = True
                self._new_frame.notify_all()

    def _read_until_lost(self) -> bool:
        """Read frames; True when finished (stop or end of a finite source), False when lost."""
        src = self.source
        self._previous = None  # a new connection: its first frame is new
        while not self._stop.is_set():
            try:
                frame = src.read()
            except InvalidFrameError as exc:
                with self._lock:
                    self._n_invalid += 1
                self._event("invalid_frame", str(exc))
                continue
            except EndOfSourceError as exc:
                self._event("ended", str(exc))
                return True
            except SourceLostError as exc:
                with self._lock:
                    self._n_lost += 1
                self._event("lost", str(exc))
                return False
            except Exception as exc:  # an unexpected decoder error counts as a loss, not a crash
                with self._lock:
                    self._n_lost += 1
                self._event("lost", f"{src.description}: {exc!r}")
                return False
            if self._previous is not None and same_image(self._previous.image, frame.image):
                with self._lock:  # a repeat: the first copy, with its times, stays published
                    self._n_repeated += 1
                continue
            self._previous = frame
            self._publish(frame)
        return True

