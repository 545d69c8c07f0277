"""Typed telemetry from the autopilot, each value stamped with its monotonic receive time.

:class:`TelemetryStore` is filled by the connection's single reader thread and read by anyone
through :meth:`TelemetryStore.snapshot`, an immutable copy: the runtime tick takes one
snapshot and judges staleness from the ``t_rx_s`` of each value against the same clock
(``time.monotonic`` by default).

Units are converted at this edge to SI and radians: GLOBAL_POSITION_INT's degE7, mm and cm/s become
degrees, metres and m/s. A message with a non-finite value, or an ATTITUDE angle outside
[-pi, pi] (MAVLink's range for roll, pitch and yaw; ``ANGLE_TOLERANCE_RAD`` allowed for float32
rounding), is dropped and counted (``rejected``): a yaw of 124 rad is garbage, not a heading.

:class:`TelemetryHistory` keeps the last ~2 s of ATTITUDE (yaw, yaw rate) and LOCAL_POSITION_NED
(velocity north/east) by receive time, so that a camera bearing can be paired with the heading at
the frame's exposure time rather than the newest one (:meth:`TelemetryHistory.yaw_at`).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

from lqd_hil.model import wrap_angle
from lqd_hil.numeric import all_finite

T = TypeVar("T")

#: ArduPilot Rover's heartbeat identity (docs/ardupilot.md).
MAV_TYPE_GROUND_ROVER = 10
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
_NOT_A_VEHICLE_TYPES = frozenset({6, 18, 26, 27})  # GCS, onboard controller, gimbal, ADSB
_MAV_AUTOPILOT_INVALID = 8
_SAFETY_ARMED = 128  # MAV_MODE_FLAG_SAFETY_ARMED


@dataclass(frozen=True, slots=True)
class Stamped(Generic[T]):
    """A value and the monotonic time (s) its message was received."""

    value: T
    t_rx_s: float

    def age_s(self, now_s: float) -> float:
        """Seconds since reception, measured on the clock that stamped it."""
        return now_s - self.t_rx_s

    def is_fresh(self, max_age_s: float, now_s: float) -> bool:
        """True when received at most ``max_age_s`` ago."""
        return self.age_s(now_s) <= max_age_s


@dataclass(frozen=True, slots=True)
class Attitude:
    """ATTITUDE: NED yaw (clockwise from north) and body rates, rad and rad/s."""

    roll_rad: float
    pitch_rad: float
    yaw_ned_rad: float
    roll_rate_rad_s: float
    pitch_rate_rad_s: float
    yaw_rate_ned_rad_s: float
    time_boot_ms: int


@dataclass(frozen=True, slots=True)
class VfrHud:
    """VFR_HUD: groundspeed (m/s), throttle (percent, -100..100 on Rover), heading (deg)."""

    groundspeed_m_s: float
    throttle_pct: int
    heading_deg: int


@dataclass(frozen=True, slots=True)
class LocalPositionNed:
    """LOCAL_POSITION_NED: position (m) and velocity (m/s) in the EKF's local NED frame."""

    north_m: float
    east_m: float
    down_m: float
    v_north_m_s: float
    v_east_m_s: float
    v_down_m_s: float
    time_boot_ms: int


@dataclass(frozen=True, slots=True)
class GlobalPosition:
    """GLOBAL_POSITION_INT in SI: degrees, metres, m/s; heading in rad (None when unknown)."""

    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    alt_rel_m: float
    v_north_m_s: float
    v_east_m_s: float
    v_down_m_s: float
    heading_rad: float | None
    time_boot_ms: int


@dataclass(frozen=True, slots=True)
class SystemTime:
    """SYSTEM_TIME: the autopilot's Unix time (us, 0 when unknown) and its boot time (ms)."""

    time_unix_us: int
    time_boot_ms: int


@dataclass(frozen=True, slots=True)
class WheelDistance:
    """WHEEL_DISTANCE: accumulated distance per wheel (m), ``count`` entries valid."""

    time_us: int
    distances_m: tuple[float, ...]


@dataclass(frozen=True, slots=True)
class VehicleHeartbeat:
    """The vehicle's HEARTBEAT: identity, ``custom_mode`` (Rover mode number), armed state."""

    sysid: int
    compid: int
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & _SAFETY_ARMED)

    @property
    def is_ardupilot_rover(self) -> bool:
        return (
            self.mav_type == MAV_TYPE_GROUND_ROVER and self.autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA
        )


@dataclass(frozen=True, slots=True)
class StatusText:
    """One STATUSTEXT line (chunks joined), numbered by ``seq`` in order of arrival."""

    seq: int
    t_rx_s: float
    severity: int
    text: str
    sysid: int
    compid: int


@dataclass(frozen=True, slots=True)
class TelemetrySnapshot:
    """An immutable copy of the newest telemetry; a field is None until its message arrives."""

    attitude: Stamped[Attitude] | None = None
    vfr_hud: Stamped[VfrHud] | None = None
    local_position: Stamped[LocalPositionNed] | None = None
    global_position: Stamped[GlobalPosition] | None = None
    system_time: Stamped[SystemTime] | None = None
    wheel_distance: Stamped[WheelDistance] | None = None
    heartbeat: Stamped[VehicleHeartbeat] | None = None

    def stale_fields(
        self, max_age_s: float, now_s: float, names: tuple[str, ...]
    ) -> tuple[str, ...]:
        """Names (of ``names``) that are missing or older than ``max_age_s``."""
        out = []
        for name in names:
            item = getattr(self, name)
            if item is None or not item.is_fresh(max_age_s, now_s):
                out.append(name)
        return tuple(out)


@dataclass(frozen=True, slots=True)
class YawAt:
    """The vehicle's yaw at ``t_s`` (receive-time clock), interpolated between ATTITUDE samples.

    ``outside_s`` is 0 when ``t_s`` lies within the history; otherwise how far outside it lies
    (negative: before the oldest sample, positive: after the newest) and the values are those of
    the nearest sample (held, not extrapolated).
    """

    t_s: float
    yaw_ned_rad: float
    yaw_rate_ned_rad_s: float
    time_boot_ms: float  # the autopilot's boot time at t_s, interpolated
    outside_s: float

    @property
    def inside(self) -> bool:
        return self.outside_s == 0.0


@dataclass(frozen=True, slots=True)
class VelocityAt:
    """Velocity over ground (NED, m/s) at ``t_s`` from LOCAL_POSITION_NED; ``outside_s`` as in
    :class:`YawAt`. ``course_ned_rad`` is the direction of travel (clockwise from north)."""

    t_s: float
    v_north_m_s: float
    v_east_m_s: float
    outside_s: float

    @property
    def inside(self) -> bool:
        return self.outside_s == 0.0

    @property
    def speed_m_s(self) -> float:
        return math.hypot(self.v_north_m_s, self.v_east_m_s)

    @property
    def course_ned_rad(self) -> float:
        """atan2(v_east, v_north); meaningless near standstill (check :attr:`speed_m_s`)."""
        return math.atan2(self.v_east_m_s, self.v_north_m_s)


#: How long the history keeps samples (s) and at most how many per series (a bound on memory
#: whatever the rate: 2 s at 256 Hz).
HISTORY_SPAN_S = 2.0
HISTORY_MAX_SAMPLES = 512


class _Series:
    """Samples ``(t, *values)`` in receive order, the oldest dropped after ``span_s``; not locked
    (the owning :class:`TelemetryHistory` locks)."""

    __slots__ = ("_d", "_span")

    def __init__(self, span_s: float, maxlen: int) -> None:
        self._d: deque[tuple[float, ...]] = deque(maxlen=maxlen)
        self._span = span_s

    def add(self, sample: tuple[float, ...]) -> None:
        d = self._d
        t = sample[0]
        if d and t < d[-1][0]:
            d.clear()  # the clock went back (an injected clock reset): start over
        d.append(sample)
        while t - d[0][0] > self._span:
            d.popleft()

    def bracket(self, t: float) -> tuple[tuple[float, ...], tuple[float, ...], float] | None:
        """The samples before and after ``t`` and the fraction between them; when ``t`` is outside,
        the nearest sample twice and the (signed) distance instead of a fraction."""
        d = self._d
        if not d:
            return None
        newest, oldest = d[-1], d[0]
        if t >= newest[0]:
            return newest, newest, t - newest[0]
        if t < oldest[0]:
            return oldest, oldest, t - oldest[0]
        # Queries are near the newest end (a frame ~150 ms old): scan back from there.
        i = len(d) - 2
        while d[i][0] > t:
            i -= 1
        a, b = d[i], d[i + 1]
        span = b[0] - a[0]
        return a, b, (t - a[0]) / span if span > 0 else 0.0

    def __len__(self) -> int:
        return len(self._d)

    def span(self) -> tuple[float, float] | None:
        return None if not self._d else (self._d[0][0], self._d[-1][0])


class TelemetryHistory:
    """A short ring buffer (``span_s``, default 2 s) of ATTITUDE and LOCAL_POSITION_NED samples by
    receive time on the connection's clock; thread-safe (one writer, the reader thread; any
    number of readers), O(1) to add, O(samples back) to query."""

    def __init__(self, span_s: float = HISTORY_SPAN_S, max_samples: int = HISTORY_MAX_SAMPLES):
        if not (math.isfinite(span_s) and span_s > 0):
            raise ValueError(f"span_s must be a positive number, got {span_s!r}")
        if max_samples < 2:
            raise ValueError("max_samples must be >= 2")
        self.span_s = float(span_s)
        self._lock = threading.Lock()
        self._att = _Series(self.span_s, max_samples)
        self._vel = _Series(self.span_s, max_samples)

    def add_attitude(
        self, t_rx_s: float, yaw_ned_rad: float, yaw_rate_ned_rad_s: float, time_boot_ms: int
    ) -> None:
        with self._lock:
            self._att.add((t_rx_s, yaw_ned_rad, yaw_rate_ned_rad_s, float(time_boot_ms)))

    def add_velocity(self, t_rx_s: float, v_north_m_s: float, v_east_m_s: float) -> None:
        with self._lock:
            self._vel.add((t_rx_s, v_north_m_s, v_east_m_s))

    def yaw_at(self, t_s: float) -> YawAt | None:
        """Yaw (and yaw rate, boot time) at ``t_s``: linear between the two samples around it, the
        yaw along the shorter way round (correct across +-pi); None with no ATTITUDE yet."""
        with self._lock:
            br = self._att.bracket(t_s)
        if br is None:
            return None
        a, b, f = br
        if a is b:  # outside: hold the nearest sample
            return YawAt(t_s, a[1], a[2], a[3], f)
        yaw = wrap_angle(a[1] + f * wrap_angle(b[1] - a[1]))
        return YawAt(t_s, yaw, a[2] + f * (b[2] - a[2]), a[3] + f * (b[3] - a[3]), 0.0)

    def velocity_at(self, t_s: float) -> VelocityAt | None:
        """Velocity north/east at ``t_s`` (linear between samples); None with no samples yet."""
        with self._lock:
            br = self._vel.bracket(t_s)
        if br is None:
            return None
        a, b, f = br
        if a is b:
            return VelocityAt(t_s, a[1], a[2], f)
        return VelocityAt(t_s, a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2]), 0.0)

    def attitude_span(self) -> tuple[float, float] | None:
        """Receive times of the oldest and newest ATTITUDE kept, or None."""
        with self._lock:
            return self._att.span()

    def velocity_span(self) -> tuple[float, float] | None:
        with self._lock:
            return self._vel.span()

    def counts(self) -> tuple[int, int]:
        """Numbers of ATTITUDE and velocity samples kept."""
        with self._lock:
            return len(self._att), len(self._vel)


def is_vehicle_heartbeat(msg: Any) -> bool:
    """A heartbeat from an autopilot (not from a GCS, companion, gimbal or ADSB receiver)."""
    return (
        msg.get_type() == "HEARTBEAT"
        and msg.autopilot != _MAV_AUTOPILOT_INVALID
        and msg.type not in _NOT_A_VEHICLE_TYPES
    )


#: How far beyond pi an ATTITUDE angle may lie and still be taken (float32 rounding of pi).
ANGLE_TOLERANCE_RAD = 1e-3


def _attitude(m: Any) -> Attitude | None:
    vals = (m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed)
    if not all_finite(*vals):
        return None
    if any(abs(a) > math.pi + ANGLE_TOLERANCE_RAD for a in (m.roll, m.pitch, m.yaw)):
        return None
    r, p, y, rr, pr, yr = (float(v) for v in vals)
    return Attitude(r, p, y, rr, pr, yr, int(m.time_boot_ms))


def _vfr_hud(m: Any) -> VfrHud | None:
    if not all_finite(m.groundspeed):
        return None
    return VfrHud(float(m.groundspeed), int(m.throttle), int(m.heading))


def _local(m: Any) -> LocalPositionNed | None:
    vals = (m.x, m.y, m.z, m.vx, m.vy, m.vz)
    if not all_finite(*vals):
        return None
    n, e, d, vn, ve, vd = (float(v) for v in vals)
    return LocalPositionNed(n, e, d, vn, ve, vd, int(m.time_boot_ms))


def _global(m: Any) -> GlobalPosition | None:
    hdg = None if m.hdg == 65535 else math.radians(m.hdg / 100.0)
    return GlobalPosition(
        lat_deg=m.lat * 1e-7,
        lon_deg=m.lon * 1e-7,
        alt_msl_m=m.alt * 1e-3,
        alt_rel_m=m.relative_alt * 1e-3,
        v_north_m_s=m.vx * 1e-2,
        v_east_m_s=m.vy * 1e-2,
        v_down_m_s=m.vz * 1e-2,
        heading_rad=hdg,
        time_boot_ms=int(m.time_boot_ms),
    )


def _system_time(m: Any) -> SystemTime:
    return SystemTime(int(m.time_unix_usec), int(m.time_boot_ms))


def _wheel(m: Any) -> WheelDistance | None:
    n = max(0, min(int(m.count), len(m.distance)))
    d = tuple(float(v) for v in m.distance[:n])
    if not all_finite(*d):
        return None
    return WheelDistance(int(m.time_usec), d)


def _heartbeat(m: Any) -> VehicleHeartbeat:
    return VehicleHeartbeat(
        sysid=m.get_srcSystem(),
        compid=m.get_srcComponent(),
        mav_type=int(m.type),
        autopilot=int(m.autopilot),
        base_mode=int(m.base_mode),
        custom_mode=int(m.custom_mode),
        system_status=int(m.system_status),
    )


_CONVERTERS: dict[str, tuple[str, Callable[[Any], Any]]] = {
    "ATTITUDE": ("attitude", _attitude),
    "VFR_HUD": ("vfr_hud", _vfr_hud),
    "LOCAL_POSITION_NED": ("local_position", _local),
    "GLOBAL_POSITION_INT": ("global_position", _global),
    "SYSTEM_TIME": ("system_time", _system_time),
    "WHEEL_DISTANCE": ("wheel_distance", _wheel),
    "HEARTBEAT": ("heartbeat", _heartbeat),
}

#: The MAVLink message names the store keeps (plus STATUSTEXT).
TELEMETRY_MESSAGES = frozenset(_CONVERTERS)

_STATUSTEXT_LEN = 50  # characters per STATUSTEXT chunk


@dataclass(slots=True)
class _Pending:
    parts: dict[int, str] = field(default_factory=dict)
    severity: int = 0


class StatusTextJoiner:
    """Joins MAVLink 2 STATUSTEXT chunks into lines: ArduPilot sends a line longer than 50
    characters as several messages with the same ``id`` (``chunk_seq`` 0, 1, ...), the last one
    shorter than 50. Not thread-safe (one per reader)."""

    def __init__(self) -> None:
        self._pending: dict[tuple[int, int, int], _Pending] = {}

    def add(self, msg: Any) -> tuple[int, str] | None:
        """(severity, whole line) once ``msg`` completes a line, else None."""
        raw = msg.text
        text = raw if isinstance(raw, str) else bytes(raw).decode("utf-8", "replace")
        text = text.split("\x00", 1)[0]
        msg_id = int(getattr(msg, "id", 0) or 0)
        if msg_id == 0:  # a single message
            return int(msg.severity), text
        key = (msg.get_srcSystem(), msg.get_srcComponent(), msg_id)
        pend = self._pending.setdefault(key, _Pending(severity=int(msg.severity)))
        pend.parts[int(msg.chunk_seq)] = text
        if len(text) >= _STATUSTEXT_LEN and len(pend.parts) < 16:
            return None
        del self._pending[key]
        return pend.severity, "".join(pend.parts[k] for k in sorted(pend.parts))


class TelemetryStore:
    """Latest value per telemetry message, a bounded STATUSTEXT queue, the :attr:`history` of yaw
    and velocity, and how many messages of each type arrived; thread-safe."""

    def __init__(self, statustext_maxlen: int = 256, history_span_s: float = HISTORY_SPAN_S) -> None:
        if statustext_maxlen < 1:
            raise ValueError("statustext_maxlen must be >= 1")
        self.history = TelemetryHistory(history_span_s)
        self._arrivals: dict[str, tuple[int, float]] = {}  # type -> (count, last receive time)
        self._lock = threading.Lock()
        self._values: dict[str, Stamped[Any]] = {}
        self._texts: deque[StatusText] = deque(maxlen=statustext_maxlen)
        self._text_seq = 0
        self._joiner = StatusTextJoiner()
        self.rejected = 0

    def update(self, msg: Any, t_rx_s: float) -> bool:
        """Store a message received at ``t_rx_s``; False if it is not telemetry or was rejected."""
        mtype = msg.get_type()
        with self._lock:
            n = self._arrivals.get(mtype, (0, 0.0))[0]
            self._arrivals[mtype] = (n + 1, t_rx_s)
        if mtype == "STATUSTEXT":
            self._statustext(msg, t_rx_s)
            return True
        conv = _CONVERTERS.get(mtype)
        if conv is None:
            return False
        name, fn = conv
        value = fn(msg)
        with self._lock:
            if value is None:
                self.rejected += 1
                return False
            self._values[name] = Stamped(value, t_rx_s)
        if isinstance(value, Attitude):
            self.history.add_attitude(
                t_rx_s, value.yaw_ned_rad, value.yaw_rate_ned_rad_s, value.time_boot_ms
            )
        elif isinstance(value, LocalPositionNed):
            self.history.add_velocity(t_rx_s, value.v_north_m_s, value.v_east_m_s)
        return True

    def arrivals(self) -> dict[str, tuple[int, float]]:
        """By MAVLink type (every type, telemetry or not): how many messages were received so far
        and when the last one was."""
        with self._lock:
            return dict(self._arrivals)

    def _statustext(self, msg: Any, t_rx_s: float) -> None:
        with self._lock:
            line = self._joiner.add(msg)
            if line is None:
                return
            self._text_seq += 1
            self._texts.append(
                StatusText(
                    self._text_seq, t_rx_s, line[0], line[1], msg.get_srcSystem(),
                    msg.get_srcComponent(),
                )
            )

    def snapshot(self) -> TelemetrySnapshot:
        """An immutable copy of the newest values."""
        with self._lock:
            return TelemetrySnapshot(**self._values)

    def statustext_since(self, seq: int) -> tuple[StatusText, ...]:
        """STATUSTEXT lines numbered above ``seq`` still in the queue (oldest first)."""
        with self._lock:
            return tuple(t for t in self._texts if t.seq > seq)

    @property
    def last_statustext_seq(self) -> int:
        with self._lock:
            return self._text_seq


__all__ = [
    "MAV_AUTOPILOT_ARDUPILOTMEGA",
    "MAV_TYPE_GROUND_ROVER",
    "TELEMETRY_MESSAGES",
    "Attitude",
    "GlobalPosition",
    "LocalPositionNed",
    "Stamped",
    "StatusText",
    "StatusTextJoiner",
    "SystemTime",
    "TelemetryHistory",
    "TelemetrySnapshot",
    "TelemetryStore",
    "VehicleHeartbeat",
    "VelocityAt",
    "VfrHud",
    "WheelDistance",
    "YawAt",
    "is_vehicle_heartbeat",
]
