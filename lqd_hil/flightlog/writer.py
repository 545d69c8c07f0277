"""Flight-log writer: MCAP file plus a MAVLink ``.tlog``, written off the tick thread.

The tick thread only puts immutable objects on a bounded queue (``put_nowait``); a background
thread serialises them to JSON, writes the MCAP records and the ``.tlog``. When the queue is full
the item is dropped and counted, never blocking the tick.

Crash safety: the writer thread closes the current MCAP chunk and flushes both files to the
operating system every ``flush_interval_s`` (default 0.25 s), and fsyncs them every
``fsync_interval_s`` (default 1 s). A process killed with SIGKILL therefore loses at most the last
``flush_interval_s`` of records (data handed to the OS survives the process); a power cut loses at
most ``fsync_interval_s``. The reader recovers such unfinalised files by scanning.
"""

from __future__ import annotations

import base64
import json
import math
import os
import platform
import queue
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import metadata as importlib_metadata
from typing import IO, Any

from mcap.writer import CompressionType, IndexType, Writer

from .channels import (
    CHANNEL_VERSION_KEY,
    DIRECTIONS,
    LIBRARY_PREFIX,
    MCAP_PROFILE,
    META_NAME,
    RESULT_NAME,
    TOPIC_CONFIG,
    TOPIC_EVENTS,
    TOPIC_IMAGE,
    TOPIC_MAVLINK,
    TOPIC_TICK,
    channel_defs,
    image_message,
    record_message,
    seconds_to_ns,
    tlog_path_for,
)
from .errors import FlightLogError, FlightLogWriteError
from .record import SCHEMA_VERSION, Event, RecordError, TickRecord, json_plain

_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


@dataclass(frozen=True, slots=True)
class WriterOptions:
    """Tuning of :class:`FlightLogWriter`; the defaults suit 20 Hz on a Raspberry Pi 4."""

    frame_decimation: int = 4
    """Keep one camera frame in this many offered (4: 5 frames/s at 20 Hz); 0 disables frames."""
    queue_size: int = 2048
    """Items buffered between the tick thread and the writer thread before dropping."""
    flush_interval_s: float = 0.25
    """Close the MCAP chunk and hand both files to the OS at least this often, s."""
    fsync_interval_s: float = 1.0
    """fsync both files at least this often, s (0: only at close)."""
    compression: str = "zstd"
    """MCAP chunk compression: zstd, lz4 or none."""
    jpeg_quality: int = 80
    """JPEG quality when frames are given as arrays (encoded on the writer thread)."""
    tlog: bool = True
    """Write the ``.tlog`` of the MAVLink traffic beside the MCAP file."""
    chunk_size_bytes: int = 1 << 20
    """Also close a chunk when it grows beyond this size."""
    block_when_full: bool = False
    """Offline (simulator, replay): wait for room in the queue instead of dropping. Never in a
    real-time loop: it lets a slow disk stall the tick."""

    def __post_init__(self) -> None:
        if not isinstance(self.frame_decimation, int) or self.frame_decimation < 0:
            raise ValueError(f"frame_decimation must be an int >= 0, got {self.frame_decimation!r}")
        if not isinstance(self.queue_size, int) or self.queue_size < 1:
            raise ValueError(f"queue_size must be an int >= 1, got {self.queue_size!r}")
        if not self.flush_interval_s > 0 or self.flush_interval_s > 0.5:
            raise ValueError(
                f"flush_interval_s must be in (0, 0.5] s for crash safety, got "
                f"{self.flush_interval_s!r}"
            )
        if not self.fsync_interval_s >= 0:
            raise ValueError(f"fsync_interval_s must be >= 0, got {self.fsync_interval_s!r}")
        if self.compression not in _COMPRESSION:
            raise ValueError(
                f"compression must be one of {', '.join(_COMPRESSION)}, got {self.compression!r}"
            )
        if not isinstance(self.jpeg_quality, int) or not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be an int in 1..100, got {self.jpeg_quality!r}")
        if not isinstance(self.chunk_size_bytes, int) or self.chunk_size_bytes < 1024:
            raise ValueError(f"chunk_size_bytes must be >= 1024, got {self.chunk_size_bytes!r}")


@dataclass(frozen=True, slots=True)
class WriterSummary:
    """What :meth:`FlightLogWriter.close` wrote."""

    path: str
    tlog_path: str | None
    result_code: str
    reason: str
    written: Mapping[str, int]
    """Messages written per kind: tick, event, frame, mavlink."""
    dropped: Mapping[str, int]
    """Items dropped on queue overflow per kind."""
    frames_decimated: int
    """Frames skipped by decimation (by design, not an overflow)."""
    bytes_mcap: int
    bytes_tlog: int
    writer_cpu_s: float
    """CPU time used by the writer thread, s."""
    error: str | None = None


def software_versions() -> dict[str, str]:
    """Versions recorded in every log: lqd-hil, python, numpy, scipy, mcap, schema version."""
    out = {"python": platform.python_version(), "schema_version": str(SCHEMA_VERSION)}
    for dist, key in (("lqd-hil", "lqd_hil"), ("numpy", "numpy"), ("scipy", "scipy"),
                      ("mcap", "mcap")):
        try:
            out[key] = importlib_metadata.version(dist)
        except importlib_metadata.PackageNotFoundError:
            out[key] = "not installed"
    if out["lqd_hil"] == "not installed":
        from lqd_hil import __version__

        out["lqd_hil"] = __version__
    return out


_TICK, _EVENT, _FRAME, _MAVLINK, _STOP = "tick", "event", "frame", "mavlink", "stop"
_KINDS = (_TICK, _EVENT, _FRAME, _MAVLINK)


@dataclass(slots=True)
class _Counters:
    written: dict[str, int] = field(default_factory=lambda: dict.fromkeys(_KINDS, 0))
    dropped: dict[str, int] = field(default_factory=lambda: dict.fromkeys(_KINDS, 0))


class FlightLogWriter:
    """Writes one run's flight log.

    ``path`` is the MCAP file (conventionally ``*.mcap``); the ``.tlog`` goes beside it with the
    same stem. ``config`` is the run's configuration as a JSON-compatible mapping (finite floats;
    tuples become lists); ``meta`` holds free-form strings such as ``{"source": "sim",
    "seed": "7"}`` (values are converted with ``str``). ``t0_s`` is the run-clock time of the
    config message (default ``time.monotonic()``; the simulator passes 0.0).

    Times: MCAP ``log_time`` and ``publish_time`` are the run clock (``t_s``) in ns; the wall
    clock is inside the records. Use as a context manager or call :meth:`close`.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        config: Mapping[str, Any],
        meta: Mapping[str, Any] | None = None,
        *,
        t0_s: float | None = None,
        options: WriterOptions | None = None,
    ) -> None:
        self.path = os.fspath(path)
        self.options = options if options is not None else WriterOptions()
        if not isinstance(config, Mapping):
            raise TypeError(f"config must be a mapping, got {type(config).__name__}")
        try:
            config_json = json.dumps(json_plain(config, "config"), allow_nan=False)
        except RecordError as exc:
            raise ValueError(f"config cannot be logged: {exc}") from None
        if not isinstance(self.options, WriterOptions):
            raise TypeError(f"options must be WriterOptions, got {type(self.options).__name__}")
        meta_str = {str(k): str(v) for k, v in (meta or {}).items()}
        t0 = time.monotonic() if t0_s is None else float(t0_s)
        if not 0.0 <= t0 < math.inf:
            raise ValueError(f"t0_s must be a finite time >= 0 on the run clock, got {t0_s!r}")

        self._queue: queue.Queue[tuple[str, Any]] = queue.Queue(self.options.queue_size)
        self._counters = _Counters()
        self._drop_lock = threading.Lock()
        self._frames_offered = 0
        self._frames_decimated = 0
        self._closed = False
        self._error: BaseException | None = None
        self._writer_cpu_s = 0.0
        self._last_t_ns = seconds_to_ns(t0)

        self._tlog_path = tlog_path_for(self.path) if self.options.tlog else None
        self._tlog: IO[bytes] | None = None
        try:
            self._file: IO[bytes] = open(self.path, "wb")
        except OSError as exc:
            raise FlightLogWriteError(
                f"cannot create flight log {self.path}: {exc.strerror}") from exc
        try:
            self._tlog = open(self._tlog_path, "wb") if self._tlog_path else None
            self._start(config_json, meta_str, t0)
        except BaseException as exc:
            self._file.close()
            if self._tlog is not None:
                self._tlog.close()
            if isinstance(exc, OSError):
                raise FlightLogWriteError(
                    f"cannot write flight log {self.path}: {exc.strerror}") from exc
            raise

        self._thread = threading.Thread(target=self._run, name="flightlog-writer", daemon=True)
        self._thread.start()

    def _start(self, config_json: str, meta_str: dict[str, str], t0: float) -> None:
        """Header, meta record, schemas, channels and the config message, flushed at once."""
        versions = software_versions()
        self._mcap = Writer(
            self._file,
            chunk_size=self.options.chunk_size_bytes,
            compression=_COMPRESSION[self.options.compression],
            index_types=IndexType.ALL,
        )
        self._mcap.start(
            profile=MCAP_PROFILE,
            library=f"{LIBRARY_PREFIX}/{versions['lqd_hil']} flightlog/v{SCHEMA_VERSION}",
        )
        self._mcap.add_metadata(
            META_NAME,
            {**meta_str, **versions, CHANNEL_VERSION_KEY: str(SCHEMA_VERSION),
             "started_wall_s": repr(time.time())},
        )
        self._channel: dict[str, int] = {}
        for cdef in channel_defs():
            sid = self._mcap.register_schema(cdef.schema_name, "jsonschema", cdef.schema_bytes())
            self._channel[cdef.topic] = self._mcap.register_channel(
                cdef.topic, "json", sid, {CHANNEL_VERSION_KEY: str(SCHEMA_VERSION)}
            )
        t0_ns = seconds_to_ns(t0)
        self._mcap.add_message(self._channel[TOPIC_CONFIG], t0_ns, config_json.encode(), t0_ns)
        self._flush(fsync=True)

    # ---- producer side (tick thread, link thread): never blocks -----------------------------

    @property
    def error(self) -> BaseException | None:
        """The exception that stopped the writer thread, if any (cheap to poll each tick)."""
        return self._error

    def _offer(self, kind: str, item: Any) -> bool:
        if self._closed:
            # e.g. the link thread still receiving while the run shuts down: not an error
            return False
        if self._error is None:
            try:
                self._queue.put_nowait((kind, item))
                return True
            except queue.Full:
                pass
            while self.options.block_when_full and self._error is None:
                try:
                    self._queue.put((kind, item), timeout=0.1)
                    return True
                except queue.Full:
                    continue
        with self._drop_lock:
            self._counters.dropped[kind] += 1
        return False

    def write_tick(self, record: TickRecord) -> bool:
        """Queue one tick record; False when it was dropped (queue full, writer failed, or the
        log already closed)."""
        if type(record) is not TickRecord:
            raise TypeError(f"write_tick needs a TickRecord, got {type(record).__name__}")
        return self._offer(_TICK, record)

    def write_event(self, event: Event) -> bool:
        """Queue one event record; False when dropped."""
        if type(event) is not Event:
            raise TypeError(f"write_event needs an Event, got {type(event).__name__}")
        return self._offer(_EVENT, event)

    def event(
        self,
        t_s: float,
        kind: str,
        phase: str,
        reason: str,
        detail: Mapping[str, Any] | None = None,
    ) -> bool:
        """Build and queue an :class:`Event` (validated here, on the caller's thread)."""
        return self.write_event(Event(t_s=t_s, kind=kind, phase=phase, reason=reason,
                                      detail=detail))

    def write_frame(self, t_s: float, frame_id: int, image: Any) -> bool:
        """Offer a camera frame; one in ``frame_decimation`` is queued, the others skipped.

        ``image`` is JPEG bytes (passed through) or a uint8 numpy array (H×W×3 BGR or H×W gray,
        copied here and JPEG-encoded on the writer thread). Returns True when queued."""
        dec = self.options.frame_decimation
        n = self._frames_offered
        self._frames_offered = n + 1
        if dec == 0 or n % dec:
            self._frames_decimated += 1
            return False
        if not (t_s >= 0.0) or not isinstance(frame_id, int) or frame_id < 0:
            raise ValueError(f"frame needs t_s >= 0 and frame_id int >= 0, got {t_s!r}, "
                             f"{frame_id!r}")
        if isinstance(image, bytes | bytearray | memoryview):
            data = bytes(image)
            if data[:2] != b"\xff\xd8":
                raise ValueError("frame bytes are not JPEG (no FF D8 start-of-image marker)")
        elif hasattr(image, "dtype") and hasattr(image, "shape"):
            if str(image.dtype) != "uint8" or image.ndim not in (2, 3):
                raise ValueError(f"frame array must be uint8 HxW or HxWx3, got {image.dtype} "
                                 f"{image.shape}")
            data = image.copy()
        else:
            raise TypeError(
                f"frame must be JPEG bytes or a numpy array, got {type(image).__name__}"
            )
        return self._offer(_FRAME, (float(t_s), frame_id, data))

    def write_mavlink(
        self, t_s: float, direction: str, data: bytes | bytearray, t_wall_s: float | None = None
    ) -> bool:
        """Queue one raw MAVLink packet (``direction`` "rx" from the autopilot, "tx" to it).

        ``t_wall_s`` (default ``time.time()`` now) stamps the ``.tlog`` entry."""
        if direction not in DIRECTIONS:
            raise ValueError(f"direction must be 'rx' or 'tx', got {direction!r}")
        if not (t_s >= 0.0):
            raise ValueError(f"t_s must be >= 0, got {t_s!r}")
        wall = time.time() if t_wall_s is None else float(t_wall_s)
        return self._offer(_MAVLINK, (float(t_s), wall, direction, bytes(data)))

    # ---- writer thread ------------------------------------------------------------------------

    def _flush(self, fsync: bool) -> None:
        self._mcap.flush()
        if self._tlog is not None:
            self._tlog.flush()
        if fsync:
            os.fsync(self._file.fileno())
            if self._tlog is not None:
                os.fsync(self._tlog.fileno())

    def _write_item(self, kind: str, item: Any) -> None:
        if kind == _TICK:
            t_ns = seconds_to_ns(item.t_s)
            self._mcap.add_message(self._channel[TOPIC_TICK], t_ns, record_message(item), t_ns,
                                   item.seq)
        elif kind == _EVENT:
            t_ns = seconds_to_ns(item.t_s)
            self._mcap.add_message(self._channel[TOPIC_EVENTS], t_ns, record_message(item), t_ns)
        elif kind == _FRAME:
            t_s, frame_id, image = item
            if not isinstance(image, bytes):
                image = _encode_jpeg(image, self.options.jpeg_quality)
            t_ns = seconds_to_ns(t_s)
            self._mcap.add_message(self._channel[TOPIC_IMAGE], t_ns, image_message(t_ns, image),
                                   t_ns, frame_id & 0xFFFFFFFF)
        elif kind == _MAVLINK:
            t_s, wall, direction, raw = item
            t_ns = seconds_to_ns(t_s)
            msg = {"t_s": t_s, "t_wall_s": wall, "direction": direction,
                   "data": base64.b64encode(raw).decode("ascii")}
            self._mcap.add_message(self._channel[TOPIC_MAVLINK], t_ns,
                                   json.dumps(msg, separators=(",", ":")).encode(), t_ns)
            if self._tlog is not None:
                self._tlog.write(max(0, round(wall * 1e6)).to_bytes(8, "big") + raw)
        else:  # pragma: no cover - internal invariant
            raise AssertionError(kind)
        self._counters.written[kind] += 1
        self._last_t_ns = max(self._last_t_ns, t_ns)

    def _report_drops(self, reported: int) -> int:
        total = sum(self._counters.dropped.values())
        if total > reported:
            ev = Event(t_s=self._last_t_ns / 1e9, kind="error", phase="",
                       reason="log_queue_overflow",
                       detail={"dropped": dict(self._counters.dropped)})
            self._write_item(_EVENT, ev)
        return total

    def _run(self) -> None:
        opts = self.options
        cpu0 = time.thread_time()
        last_flush = last_fsync = time.monotonic()
        dirty = False
        reported_drops = 0
        try:
            while True:
                timeout = max(0.0, last_flush + opts.flush_interval_s - time.monotonic())
                try:
                    kind, item = self._queue.get(timeout=timeout)
                except queue.Empty:
                    kind, item = "", None
                if kind == _STOP:
                    break
                if kind:
                    self._write_item(kind, item)
                    dirty = True
                now = time.monotonic()
                if now - last_flush >= opts.flush_interval_s:
                    reported_drops = self._report_drops(reported_drops)
                    fsync = opts.fsync_interval_s > 0 and now - last_fsync >= opts.fsync_interval_s
                    if dirty or fsync:
                        self._flush(fsync=fsync)
                    dirty = False
                    last_flush = now
                    if fsync:
                        last_fsync = now
            self._report_drops(reported_drops)
        except BaseException as exc:
            self._error = exc
        finally:
            self._writer_cpu_s = time.thread_time() - cpu0

    # ---- close --------------------------------------------------------------------------------

    def close(self, result_code: str = "unknown", reason: str = "") -> WriterSummary:
        """Drain the queue, write the result record and the MCAP summary, close both files.

        Raises :class:`FlightLogWriteError` (after closing the files) if the writer thread
        failed; the file is then still readable up to the failure."""
        if self._closed:
            raise FlightLogError("the flight log is already closed")
        if not isinstance(result_code, str) or not result_code:
            raise ValueError("result_code must be a non-empty string")
        self._closed = True
        while self._thread.is_alive():
            try:
                self._queue.put((_STOP, None), timeout=0.1)
                break
            except queue.Full:
                continue
        self._thread.join()
        error = self._error
        try:
            if error is None:
                c = self._counters
                self._mcap.flush()  # last chunk first: the result record follows all data
                self._mcap.add_metadata(
                    RESULT_NAME,
                    {"code": result_code, "reason": str(reason),
                     **{f"written_{k}": str(v) for k, v in c.written.items()},
                     **{f"dropped_{k}": str(v) for k, v in c.dropped.items()},
                     "frames_decimated": str(self._frames_decimated),
                     "closed_wall_s": repr(time.time())},
                )
                self._mcap.finish()
                self._flush(fsync=True)
            else:
                # best effort: hand what was written before the failure to the OS (the file
                # stays unfinalised; the reader scans it)
                try:
                    self._flush(fsync=True)
                except Exception:  # the original error is the one to report
                    pass
        except OSError as exc:
            error = exc
        finally:
            self._file.close()
            if self._tlog is not None:
                self._tlog.close()
        if error is not None:
            raise FlightLogWriteError(f"writing {self.path} failed: {error!r}") from error
        return WriterSummary(
            path=self.path,
            tlog_path=self._tlog_path,
            result_code=result_code,
            reason=str(reason),
            written=dict(self._counters.written),
            dropped=dict(self._counters.dropped),
            frames_decimated=self._frames_decimated,
            bytes_mcap=os.path.getsize(self.path),
            bytes_tlog=os.path.getsize(self._tlog_path) if self._tlog_path else 0,
            writer_cpu_s=self._writer_cpu_s,
        )

    def __enter__(self) -> FlightLogWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if self._closed:
            return
        if exc is not None:
            self.close("error", f"{exc_type.__name__}: {exc}")
        else:
            self.close("unknown", "closed without a result")


def _encode_jpeg(image: Any, quality: int) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise FlightLogWriteError(f"JPEG encoding failed for a {image.shape} frame")
    return bytes(buf)
