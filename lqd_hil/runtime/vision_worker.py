"""Capture, decoding and segmentation in a worker process: the tick's process only reads results.

In a thread of the tick's process, decoding and segmentation shared the interpreter lock with the
tick: a few ticks a run started 3-100 ms late when the vision thread held it and was itself
pre-empted (docs/runtime.md#timing). :class:`DetectionWorker` runs the frame source, the
:class:`~lqd_hil.vision.sources.FrameGrabber` and the :class:`PylonDetector` in a child process
started with the ``spawn`` context (no state of the parent is inherited: its threads, locks and
sockets stay where they are). Per segmented frame the child sends one small message through a pipe:
the frame's id and times, the detection, the grabber's counters, and, for the frames the flight log
keeps (one in ``frame_decimation``), the frame as JPEG, encoded in the child. The camera's events
go the same way.

In the tick's process one receiver thread reads the pipe (blocked in ``recv`` without the
interpreter lock; a message costs tens of microseconds to unpickle) and keeps only the newest
sighting: :meth:`DetectionWorker.latest` is a lock and a read, the tick never waits on the camera.

Failure: the child's death (a crash in OpenCV, the out-of-memory killer, ``kill -9``) closes the
pipe; the receiver sees the end of it and :attr:`DetectionWorker.failure` says so, with the exit
code; the runtime's next tick aborts with ``vision_failed`` (stop first, then HOLD). A child that
lives but sends nothing is a camera without frames: the target-lost failsafe. The child ends with
its parent however the parent ends (``PR_SET_PDEATHSIG`` and a watch on ``os.getppid()``, as the
emulator does, :mod:`lqd_hil.runtime.parent_watch`), and when it can no longer write to the pipe.
:meth:`DetectionWorker.stop` asks the child to end, then terminates and finally kills it, within
``STOP_TIMEOUT_S`` each.

Scheduling: the child starts a session of its own (``setsid``) and raises its niceness by
``WORKER_NICE``, neither of which needs a privilege. Where the kernel groups processes by session
for fair scheduling (``sched_autogroup``, on by default in most distributions' kernels, and here),
its decoding and segmentation are then charged to a group of its own instead of the tick's: the
tick's group, which uses a few per cent of a core, is never behind its fair share when its thread
wakes up. Where both share a group (one systemd service's cgroup, autogroups off, the
``--small-computer`` benchmark's cgroup), the niceness makes the tick's process win the core
whenever both want it; the worker gets what the tick leaves, which on a multi-core board is a core
of its own. Measured: docs/runtime.md#timing.

A frame that cannot be segmented (corrupted, wrong size) is counted and reported, never raised.
Repeated frames (a stream re-sending its last image) never get here: the grabber counts them
(``GrabberStats.frames_repeated``) and does not publish them, so a repeat makes no new Sighting.
Timestamps are ``time.monotonic()``, one clock for all processes of the machine.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import signal
import threading
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

from lqd_hil.vision.camera_model import CameraModel
from lqd_hil.vision.config import VisionConfig
from lqd_hil.vision.errors import VisionError
from lqd_hil.vision.segmentation import Detection
from lqd_hil.vision.sources import FrameSource, GrabberStats, SourceEvent

log = logging.getLogger(__name__)

#: Seconds allowed to each step of the shutdown (ask, terminate, kill).
STOP_TIMEOUT_S = 5.0
#: Niceness the worker adds to its own (module doc, "Scheduling").
WORKER_NICE = 19
#: How often the child checks for a stop request or a dead parent while no frame comes (s).
POLL_S = 0.2

_NO_STATS = GrabberStats(frames_read=0, frames_dropped=0, frames_repeated=0, invalid_frames=0,
                         losses=0, reconnects=0, connected=False, ended=False)


@dataclass(frozen=True, slots=True)
class Sighting:
    """One segmented frame: its id, its receive time ``t_capture_s`` and estimated exposure time
    ``t_exposure_s`` (both ``time.monotonic()`` s; :attr:`Frame.t_exposure_s`), and the
    detection. The bearing is the pylon's at ``t_exposure_s``."""

    frame_id: int
    t_capture_s: float
    t_exposure_s: float
    detection: Detection


#: ``on_frame(t_capture_s, frame_id, jpeg)``: every segmented frame in order, ``jpeg`` the
#: encoded image for the frames the log keeps (one in ``frame_decimation``), ``b""`` for the others.
FrameHook = Callable[[float, int, bytes], None]


class DetectionWorker:
    """Segments every new frame of ``source_factory()`` with a :class:`PylonDetector` of
    (``vision``, ``camera``) in a child process (module doc).

    ``source_factory`` builds the unopened frame source in the child; it must be picklable (a
    module-level function or a :func:`functools.partial` of one). ``on_frame`` and ``on_event``
    are called from the receiver thread: the flight recorder and the camera's events.
    """

    def __init__(self, source_factory: Callable[[], FrameSource], vision: VisionConfig,
                 camera: CameraModel, on_frame: FrameHook | None = None,
                 on_event: Callable[[SourceEvent], None] | None = None,
                 frame_decimation: int = 0, jpeg_quality: int = 80) -> None:
        ctx = mp.get_context("spawn")
        self._rx, tx = ctx.Pipe(duplex=False)
        stop_rx, self._stop_tx = ctx.Pipe(duplex=False)  # a message or its end: stop
        self._proc = ctx.Process(
            target=_child_main, name="lqd-vision",
            args=(tx, stop_rx, source_factory, vision, camera,
                  frame_decimation if on_frame is not None else 0, jpeg_quality, os.getpid()),
            daemon=True)
        self._child_ends: list[Connection] = [tx, stop_rx]
        self.on_frame = on_frame
        self.on_event = on_event
        self._lock = threading.Lock()
        self._latest: Sighting | None = None
        self._stats = _NO_STATS
        self._stopping = False
        self._receiver = threading.Thread(target=self._receive, name="lqd-vision-rx", daemon=True)
        self.frames = 0
        self.bad_frames = 0
        self.last_error: str | None = None
        self.failure: str | None = None
        """Why the worker process is gone while it should run (None while it works)."""

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    def start(self) -> DetectionWorker:
        self._proc.start()
        self._close_child_ends()  # only then does the child's death end the pipe here
        self._receiver.start()
        return self

    def stop(self) -> None:
        """End the child (ask, then SIGTERM, then SIGKILL) and the receiver; idempotent."""
        self._stopping = True
        if self._proc.pid is not None:
            try:
                self._stop_tx.send("stop")
            except OSError:  # the child is gone already
                pass
            self._proc.join(STOP_TIMEOUT_S)
            if self._proc.is_alive():
                log.warning("vision process %d did not stop: terminating it", self._proc.pid)
                self._proc.terminate()
                self._proc.join(STOP_TIMEOUT_S)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(STOP_TIMEOUT_S)
        if self._receiver.is_alive():
            self._receiver.join(STOP_TIMEOUT_S)
        self._rx.close()
        self._stop_tx.close()
        self._close_child_ends()

    def _close_child_ends(self) -> None:
        for end in self._child_ends:
            end.close()
        self._child_ends.clear()

    def latest(self) -> Sighting | None:
        """The newest segmented frame (a lock and a read: never waits on the camera)."""
        with self._lock:
            return self._latest

    def stats(self) -> GrabberStats:
        """The child's grabber counters as of its latest message."""
        with self._lock:
            return self._stats

    # ---- the receiver thread ----------------------------------------------------------------
    def _receive(self) -> None:
        try:
            while True:
                msg = self._rx.recv()
                self._handle(msg)
        except (EOFError, OSError):
            pass
        except Exception as exc:  # a bug here must not pass for a healthy camera
            log.exception("vision receiver failed")
            self.failure = f"vision receiver failed: {exc!r}"
            return
        if not self._stopping:
            self._proc.join(1.0)
            code = self._proc.exitcode
            self.failure = ("vision process ended unexpectedly"
                            + (f" (exit code {code})" if code is not None else ""))
            log.error("%s", self.failure)

    def _handle(self, msg: tuple[Any, ...]) -> None:
        kind = msg[0]
        if kind == "frame":
            _, frame_id, t_capture, t_exposure, det, jpeg, stats = msg
            with self._lock:
                self._latest = Sighting(frame_id, t_capture, t_exposure, det)
                self._stats = stats
            self.frames += 1
            if self.on_frame is not None:
                try:
                    self.on_frame(t_capture, frame_id, jpeg)
                except Exception:  # the recorder's trouble is not the camera's
                    log.exception("frame hook failed")
        elif kind == "bad_frame":
            _, message, stats = msg
            self.bad_frames += 1
            self.last_error = message
            with self._lock:
                self._stats = stats
        elif kind == "event":
            _, event, stats = msg
            with self._lock:
                self._stats = stats
            if self.on_event is not None:
                self.on_event(event)
        elif kind == "stats":
            with self._lock:
                self._stats = msg[1]


# ---- the child process ------------------------------------------------------------------------
def _step_aside() -> None:
    """Make the worker yield the core to the tick's process (module doc, "Scheduling"): a
    session of its own, then :data:`WORKER_NICE` more niceness for each of its threads (at most
    19). Neither needs a privilege; a refusal (a platform without them) is logged and the worker
    runs as it is."""
    if not hasattr(os, "setsid"):  # not a POSIX system: run as it is
        return
    try:
        os.setsid()
    except OSError as exc:  # already a session leader
        log.info("vision process: no session of its own: %s", exc)
    # Linux's niceness is per thread: the native threads already running (BLAS's pool, started
    # when numpy was imported to unpickle the arguments) get it too.
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    for tid in tids:
        try:
            nice = os.getpriority(os.PRIO_PROCESS, tid)
            os.setpriority(os.PRIO_PROCESS, tid, min(nice + WORKER_NICE, 19))
        except OSError as exc:  # a thread that ended meanwhile
            log.info("vision process: niceness of thread %d unchanged: %s", tid, exc)


def _child_main(tx: Connection, stop: Connection, source_factory: Callable[[], FrameSource],
                vision: VisionConfig, camera: CameraModel, frame_decimation: int,
                jpeg_quality: int, parent_pid: int) -> None:
    """The worker process: grab, segment, encode the log's frames, send (module doc)."""
    _step_aside()  # first: the threads started below (parent watch, grabber, OpenCV's) inherit it
    import cv2

    from lqd_hil.runtime.parent_watch import die_with_parent
    from lqd_hil.vision.segmentation import PylonDetector
    from lqd_hil.vision.sources import FrameGrabber

    # Ctrl-C reaches the whole process group: the parent stops the rover, then this process.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent(parent_pid)
    send_lock = threading.Lock()
    grabber: FrameGrabber | None = None

    def send(*msg: Any) -> None:
        with send_lock:
            tx.send(msg)

    def on_event(ev: SourceEvent) -> None:
        send("event", ev, grabber.stats() if grabber is not None else _NO_STATS)

    grabber = FrameGrabber(source_factory(), on_event=on_event)
    detector = PylonDetector(vision, camera)
    grabber.start()
    offered = 0
    last_id = -1
    ended_sent = False
    try:
        while not stop.poll() and os.getppid() == parent_pid:  # a stop, or the parent gone
            frame = grabber.wait_for_frame(after_id=last_id, timeout_s=POLL_S)
            if frame is None:
                st = grabber.stats()
                if st.ended and not ended_sent:
                    send("stats", st)
                    ended_sent = True
                continue
            last_id = frame.frame_id
            try:
                det = detector.detect(frame.image)
            except VisionError as exc:
                log.warning("frame %d rejected: %s", frame.frame_id, exc)
                send("bad_frame", str(exc), grabber.stats())
                continue
            jpeg = b""
            if frame_decimation and offered % frame_decimation == 0:
                ok, buf = cv2.imencode(".jpg", frame.image, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
                jpeg = buf.tobytes() if ok else b""
            offered += 1
            send("frame", frame.frame_id, frame.t_capture_s, frame.t_exposure_s, det, jpeg,
                 grabber.stats())
    except (BrokenPipeError, EOFError, OSError):
        pass  # the parent is gone or closed its end: nothing to report to
    finally:
        grabber.stop()
        with send_lock:
            tx.close()
