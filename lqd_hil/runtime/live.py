"""Live view: a docking streamed to the Foxglove app over its WebSocket protocol, off the tick thread.

``lqd-hil run --live [PORT]`` and ``lqd-hil demo --live [PORT]`` start a :class:`LiveView`. It
serves the flight log's own channels (:func:`lqd_hil.flightlog.channels.channel_defs`: the same
topics, schema names and JSON schemas, and the same message bytes, :func:`record_message` and
:func:`image_message`), so a Foxglove layout made for the live view opens the ``.mcap`` of the same
run afterwards (``docs/foxglove-layout.json``, ``docs/live.md``):

``/lqd/tick``     every tick record (phase, estimate ``x_hat`` with its covariance square root
                  ``lam``, command, timing), timestamped with the run clock as in the log;
``/lqd/events``   phase changes, failsafes, errors, information;
``/camera/image`` camera frames with the pylon's detection drawn, JPEG, at most
                  :attr:`LiveOptions.image_fps` per second.

``/lqd/config`` and ``/mavlink/raw`` stay in the flight log only: the configuration is one message
at start (a client that connects later would never see it), the raw link is ~100 packets/s that no
panel shows.

The tick thread never waits for the network: :meth:`LiveView.offer` appends the immutable record
to a bounded queue under a lock (a few microseconds) and returns. When the queue is full the
oldest item makes room (newest wins) and is counted as dropped. A publisher thread encodes the
JSON, draws the detection into the frame, JPEG-encodes it and hands the bytes to the Foxglove
SDK. It works when a tick record arrives, that is right after a tick, while the tick thread
sleeps until the next one (a waiting frame goes out with it, or after :data:`FRAME_HOLD_S`
without ticks), so that its work and the tick seldom compete for the interpreter. The SDK's
server (native threads, outside the interpreter) sends the bytes to every subscribed client; with
no client subscribed nothing is encoded. Frames are rate-limited where they are offered (the
vision receiver thread: JPEG bytes from the vision process, decoded on the publisher thread, or
an image array), before any copy. Drops are reported on ``/lqd/events`` as an ``error`` event
``live_queue_overflow`` and in :meth:`LiveView.close`'s :class:`LiveStats`.

The ``foxglove-sdk`` package is an optional extra (``pip install 'lqd-hil[live]'``); without it
:class:`LiveView` raises :class:`StartupError` naming the extra.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, cast

import cv2
import numpy as np
from numpy.typing import NDArray

from lqd_hil.config import StartupError
from lqd_hil.flightlog.channels import (
    CHANNEL_VERSION_KEY,
    TOPIC_EVENTS,
    TOPIC_IMAGE,
    TOPIC_TICK,
    channel_defs,
    image_message,
    record_message,
    seconds_to_ns,
)
from lqd_hil.flightlog.record import SCHEMA_VERSION, Event, TickRecord
from lqd_hil.vision.segmentation import Detection

log = logging.getLogger(__name__)

LIVE_TOPICS = (TOPIC_TICK, TOPIC_EVENTS, TOPIC_IMAGE)
"""The flight-log channels the live view serves."""
DEFAULT_PORT = 8765
"""The Foxglove app's default WebSocket port."""
EXTRA = "live"
"""The optional dependency set that installs the Foxglove SDK."""

KINDS = ("tick", "event", "frame")
CLOSE_GRACE_S = 0.25
"""At close, time left to the server to send the last messages to its clients before it stops."""
FRAME_HOLD_S = 0.1
"""A frame waits at most this long for the next tick record: the publisher works right after a
tick, while the tick thread sleeps (module doc); without ticks (before the pylon is acquired)
frames go out after this."""


@dataclass(frozen=True, slots=True)
class LiveOptions:
    """Where the live view listens and how much it sends."""

    host: str = "127.0.0.1"
    """Address to listen on; ``0.0.0.0`` to let a laptop on the rover's network connect."""
    port: int = DEFAULT_PORT
    """TCP port; 0 picks a free one (:attr:`LiveView.port` tells which)."""
    queue_size: int = 256
    """Ticks and events waiting for the publisher thread; beyond it the oldest is dropped."""
    image_fps: float = 5.0
    """Camera frames published per second at most (0: no frames)."""
    jpeg_quality: int = 70
    """JPEG quality of the published frames (1-100)."""

    def __post_init__(self) -> None:
        if not isinstance(self.port, int) or not 0 <= self.port <= 65535:
            raise ValueError(f"port must be an int in 0..65535, got {self.port!r}")
        if not isinstance(self.queue_size, int) or self.queue_size < 1:
            raise ValueError(f"queue_size must be an int >= 1, got {self.queue_size!r}")
        if not (math.isfinite(self.image_fps) and self.image_fps >= 0.0):
            raise ValueError(f"image_fps must be finite and >= 0, got {self.image_fps!r}")
        if not isinstance(self.jpeg_quality, int) or not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be an int in 1..100, got {self.jpeg_quality!r}")


@dataclass(frozen=True, slots=True)
class LiveStats:
    """What a :class:`LiveView` did, per kind (``tick``, ``event``, ``frame``)."""

    published: dict[str, int]
    """Messages handed to the server with at least one client subscribed."""
    unwatched: dict[str, int]
    """Items not encoded because no client was subscribed to their channel."""
    dropped: dict[str, int]
    """Items pushed out of the full queue (ticks, events) or replaced in the frame slot by a
    newer frame before the publisher took them."""
    frames_rate_limited: int
    """Frames not taken because of :attr:`LiveOptions.image_fps` (by design, not a drop)."""
    offer_us: tuple[float, float, float]
    """Wall time of :meth:`LiveView.offer` on the caller's thread (the tick's cost of the live
    view), p50 / p99 / max, microseconds (NaN before the first offer)."""

    def to_dict(self) -> dict[str, Any]:
        return {"published": dict(self.published), "unwatched": dict(self.unwatched),
                "dropped": dict(self.dropped), "frames_rate_limited": self.frames_rate_limited,
                "offer_us_p50_p99_max": list(self.offer_us)}


def _sdk() -> Any:
    try:
        import foxglove
    except ImportError:
        raise StartupError("--live", "the live view needs the foxglove-sdk package, which is not "
                           f"installed: pip install 'lqd-hil[{EXTRA}]'") from None
    return foxglove


class LiveView:
    """A Foxglove WebSocket server carrying one run's ticks, events and annotated frames.

    Start it before the run, hand it to :func:`lqd_hil.runtime.session.run_docking`, close it
    after. Raises :class:`StartupError` (key ``--live``) when the SDK is missing or the port cannot
    be bound."""

    def __init__(self, options: LiveOptions | None = None) -> None:
        self.options = opts = options if options is not None else LiveOptions()
        fg = _sdk()
        self._ctx = fg.Context()
        self._channels: dict[str, Any] = {}
        for cdef in channel_defs():
            if cdef.topic in LIVE_TOPICS:
                schema = fg.Schema(name=cdef.schema_name, encoding="jsonschema",
                                   data=cdef.schema_bytes())
                self._channels[cdef.topic] = fg.Channel(
                    cdef.topic, schema=schema, message_encoding="json", context=self._ctx,
                    metadata={CHANNEL_VERSION_KEY: str(SCHEMA_VERSION)})
        try:
            self._server = fg.start_server(name="lqd-hil", host=opts.host, port=opts.port,
                                           context=self._ctx)
        except RuntimeError as exc:  # the SDK's FoxgloveError: bind failed, bad address
            raise StartupError("--live", f"cannot listen on {opts.host}:{opts.port}: {exc}") from None
        self.port: int = int(self._server.port)
        self._cond = threading.Condition()
        self._items: deque[TickRecord | Event] = deque()
        self._frame: tuple[float, int, NDArray[np.uint8] | bytes, Detection | None] | None = None
        self._frame_period_s = 1.0 / opts.image_fps if opts.image_fps > 0 else math.inf
        self._next_frame_s = -math.inf
        self._frame_since = 0.0
        self._published = dict.fromkeys(KINDS, 0)
        self._unwatched = dict.fromkeys(KINDS, 0)
        self._dropped = dict.fromkeys(KINDS, 0)
        self._rate_limited = 0
        self._offer_s: list[float] = []
        self._last_t_s = 0.0
        self._last_phase = ""
        self._stopping = False
        self._closed: LiveStats | None = None
        self._thread = threading.Thread(target=self._run, name="lqd-live", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        """The WebSocket address to open in the Foxglove app."""
        return f"ws://{self.options.host}:{self.port}"

    def subscribed(self) -> set[str]:
        """The topics at least one client subscribes to now."""
        return {topic for topic, ch in self._channels.items() if ch.has_sinks()}

    # ---- producer side: the tick thread, the vision thread, any thread for events -------------

    def offer(self, item: TickRecord | Event) -> bool:
        """Queue a tick record or an event; never blocks on the network. False when the queue was
        full (the oldest item was dropped to make room) or the view is closed."""
        t = time.perf_counter()
        with self._cond:
            if self._stopping:
                return False
            full = len(self._items) >= self.options.queue_size
            if full:
                old = self._items.popleft()
                self._dropped["tick" if type(old) is TickRecord else "event"] += 1
            self._items.append(item)
            self._cond.notify()
        self._offer_s.append(time.perf_counter() - t)  # list.append: atomic, and cheap
        return not full

    def offer_frame(self, t_s: float, frame_id: int, image: NDArray[np.uint8] | bytes,
                    detection: Detection | None) -> bool:
        """Offer a camera frame (BGR or gray uint8, read-only: not copied here; or JPEG bytes, as
        the vision process sends them, decoded on the publisher thread) with the
        detection segmented from it (None: not segmented). Taken at most
        :attr:`LiveOptions.image_fps` per second; a frame still waiting is replaced (newest
        wins). True when taken."""
        now = time.monotonic()
        if now < self._next_frame_s or self._frame_period_s == math.inf:
            self._rate_limited += 1
            return False
        self._next_frame_s = now + self._frame_period_s
        with self._cond:
            if self._stopping:
                return False
            if self._frame is not None:
                self._dropped["frame"] += 1
            else:  # the publisher starts the frame's wait (it is woken by ticks otherwise)
                self._frame_since = now
                self._cond.notify()
            self._frame = (t_s, frame_id, image, detection)
        return True

    # ---- publisher thread ---------------------------------------------------------------------

    def _run(self) -> None:
        reported = 0
        while True:
            with self._cond:
                while not self._items and not self._stopping:
                    if self._frame is None:
                        self._cond.wait()
                        continue
                    wait = self._frame_since + FRAME_HOLD_S - time.monotonic()
                    if wait <= 0.0:
                        break
                    self._cond.wait(wait)
                if not self._items and self._frame is None:
                    return  # stopping, and everything offered before is out
                items = list(self._items)
                self._items.clear()
                frame, self._frame = self._frame, None
            for item in items:
                self._guarded(self._publish, item)
            if frame is not None:
                self._guarded(self._publish_frame, *frame)
            dropped = sum(self._dropped.values())
            if dropped > reported:
                reported = dropped
                self._publish(Event(t_s=self._last_t_s, kind="error", phase=self._last_phase,
                                    reason="live_queue_overflow",
                                    detail={"dropped": dict(self._dropped)}))

    @staticmethod
    def _guarded(publish: Any, *args: Any) -> None:
        """``publish(*args)``; an exception (a frame OpenCV cannot draw on, a failing server) is
        logged and the view goes on with the next item."""
        try:
            publish(*args)
        except Exception as exc:
            log.warning("live view: not published: %r", exc)

    def _publish(self, item: TickRecord | Event) -> None:
        is_tick = type(item) is TickRecord
        kind = "tick" if is_tick else "event"
        self._last_t_s = max(self._last_t_s, item.t_s)
        self._last_phase = item.phase or self._last_phase
        channel = self._channels[TOPIC_TICK if is_tick else TOPIC_EVENTS]
        if not channel.has_sinks():
            self._unwatched[kind] += 1
            return
        channel.log(record_message(item), log_time=seconds_to_ns(item.t_s))
        self._published[kind] += 1

    def _publish_frame(self, t_s: float, frame_id: int, image: NDArray[np.uint8] | bytes,
                       detection: Detection | None) -> None:
        channel = self._channels[TOPIC_IMAGE]
        if not channel.has_sinks():
            self._unwatched["frame"] += 1
            return
        if isinstance(image, bytes):
            decoded = cv2.imdecode(np.frombuffer(image, np.uint8), cv2.IMREAD_COLOR)
            if decoded is None:
                log.warning("live view: frame %d is not a decodable JPEG", frame_id)
                return
            image = cast(NDArray[np.uint8], decoded)
        ok, buf = cv2.imencode(".jpg", annotate(image, detection),
                               [cv2.IMWRITE_JPEG_QUALITY, self.options.jpeg_quality])
        if not ok:
            log.warning("live view: JPEG encoding failed for frame %d", frame_id)
            return
        t_ns = seconds_to_ns(t_s)
        channel.log(image_message(t_ns, bytes(buf)), log_time=t_ns)
        self._published["frame"] += 1

    # ---- close --------------------------------------------------------------------------------

    def close(self) -> LiveStats:
        """Publish what is queued, stop the server; the figures of the run (idempotent)."""
        if self._closed is not None:
            return self._closed
        with self._cond:
            self._stopping = True
            self._cond.notify()
        self._thread.join(timeout=5.0)
        time.sleep(CLOSE_GRACE_S)  # the server's threads send what they still hold
        self._server.stop()
        for ch in self._channels.values():
            ch.close()
        self._closed = self.stats()
        return self._closed

    def stats(self) -> LiveStats:
        """The counters so far."""
        offers = np.asarray(self._offer_s) * 1e6
        figures = (math.nan,) * 3
        if offers.size:
            p50, p99 = np.percentile(offers, [50, 99])
            figures = (float(p50), float(p99), float(offers.max()))
        return LiveStats(dict(self._published), dict(self._unwatched), dict(self._dropped),
                         self._rate_limited, figures)

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_GREEN = (60, 220, 60)
_ORANGE = (0, 160, 255)
_RED = (60, 60, 240)


def annotate(image: NDArray[np.uint8], detection: Detection | None) -> NDArray[np.uint8]:
    """A BGR copy of ``image`` with the detection drawn: a cross on the blob's centroid
    (``u_px``, ``v_px``, px) and a bar of the pylon's apparent height (``height_px``) through it
    (from 2/3 of the height above the centroid to 1/3 below, as for a cone),
    green, or orange when the blob touches the image border (its bearing and range less
    reliable); a line of text with the bearing (deg, positive left), the size-based range (m) and
    the confidence; "no pylon" (red) when nothing was found, "not segmented" when the frame had
    no detection."""
    out = cast(NDArray[np.uint8], cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)) if image.ndim == 2 \
        else image.copy()
    if detection is None:
        colour, text = _RED, "not segmented"
    elif not detection.detected:
        colour, text = _RED, "no pylon"
    else:
        d = detection
        colour = _ORANGE if (d.touches_border or d.edges_clipped) else _GREEN
        if math.isfinite(d.u_px) and math.isfinite(d.v_px):
            u, v = round(d.u_px), round(d.v_px)
            cv2.drawMarker(out, (u, v), colour, cv2.MARKER_CROSS, 24, 2)
            if math.isfinite(d.height_px):  # a cone's centroid is a third of the way up
                h = d.height_px
                cv2.line(out, (u, round(d.v_px - 2 * h / 3)), (u, round(d.v_px + h / 3)), colour, 2)
        rng = f"{d.range_m:.2f} m" if math.isfinite(d.range_m) else "-"
        text = (f"bearing {math.degrees(d.bearing_rad):+.1f} deg  range {rng}  "
                f"conf {d.confidence:.2f}")
    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.55, 1)
    cv2.rectangle(out, (0, 0), (w + 12, h + base + 10), (0, 0, 0), cv2.FILLED)
    cv2.putText(out, text, (6, h + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.55, colour, 1, cv2.LINE_AA)
    return out
