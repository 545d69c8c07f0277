"""Segmentation off the tick thread: the newest frame is segmented as soon as it arrives.

OpenCV releases the GIL while it works, so segmenting in this thread costs the tick nothing but a
lock to read the latest result. A frame that cannot be segmented (corrupted, wrong size) is counted
and reported, never raised into the tick. Repeated frames (a stream re-sending its last image) never
get here: the grabber counts them (``GrabberStats.frames_repeated``) and does not publish them, so a
repeat makes no new Sighting.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass

from lqd_hil.vision.errors import VisionError
from lqd_hil.vision.images import Frame
from lqd_hil.vision.segmentation import Detection, PylonDetector
from lqd_hil.vision.sources import FrameGrabber

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class Sighting:
    """One segmented frame: its id, its receive time ``t_capture_s`` and estimated exposure time
    ``t_exposure_s`` (both ``time.monotonic()`` s; :attr:`Frame.t_exposure_s`), and the
    detection. The bearing is the pylon's at ``t_exposure_s``."""

    frame_id: int
    t_capture_s: float
    t_exposure_s: float
    detection: Detection


class DetectionWorker:
    """Segments every new frame of ``grabber`` with ``detector`` in a background thread."""

    def __init__(self, grabber: FrameGrabber, detector: PylonDetector,
                 on_frame: Callable[[Frame], None] | None = None) -> None:
        self.grabber = grabber
        self.on_frame = on_frame
        self.detector = detector
        self._lock = threading.Lock()
        self._latest: Sighting | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lqd-vision", daemon=True)
        self.frames = 0
        self.bad_frames = 0
        self.last_error: str | None = None

    def start(self) -> DetectionWorker:
        self.grabber.start()
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.grabber.stop()

    def latest(self) -> Sighting | None:
        """The newest segmented frame (never blocks on I/O)."""
        with self._lock:
            return self._latest

    def _run(self) -> None:
        last_id = -1
        while not self._stop.is_set():
            frame = self.grabber.wait_for_frame(after_id=last_id, timeout_s=0.2)
            if frame is None:
                continue
            last_id = frame.frame_id
            try:
                det = self.detector.detect(frame.image)
            except VisionError as exc:
                self.bad_frames += 1
                self.last_error = str(exc)
                log.warning("frame %d rejected: %s", frame.frame_id, exc)
                continue
            self.frames += 1
            with self._lock:
                self._latest = Sighting(frame.frame_id, frame.t_capture_s, frame.t_exposure_s, det)
            if self.on_frame is not None:
                self.on_frame(frame)  # the flight recorder (decimates and encodes off this thread)
