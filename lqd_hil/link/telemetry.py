"""Typed telemetry from the autopilot, each value stamped with its monotonic receive time.

:class:`TelemetryStore` is filled by the connection's single reader thread and read by anyone
through :meth:`TelemetryStore.snapshot`, an immutable copy: the runtime tick takes one
snapshot and judges staleness from the ``t_rx_s`` of each value against the same clock
(``time.monotonic`` by default).

Units are converted at this edge to SI and radians: GLOBAL_POSITION_INT's degE7, mm and cm/s become
degrees, metres and m/s. A message with a non-finite value is dropped and counted (``rejected``).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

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


def is_vehicle_heartbeat(msg: Any) -> bool:
    """A heartbeat from an autopilot (not from a GCS, companion, gimbal or ADSB receiver)."""
    return (
        msg.get_type() == "HEARTBEAT"
        and msg.autopilot != _MAV_AUTOPILOT_INVALID
        and msg.type not in _NOT_A_VEHICLE_TYPES
    )


def _all_finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _attitude(m: Any) -> Attitude | None:
    vals = (m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed)
    if not _all_finite(*vals):
        return None
    r, p, y, rr, pr, yr = (float(v) for v in vals)
    return Attitude(r, p, y, rr, pr, yr, int(m.time_boot_ms))


def _vfr_hud(m: Any) -> VfrHud | None:
    if not _all_finite(m.groundspeed):
        return None
    return VfrHud(float(m.groundspeed), int(m.throttle), int(m.heading))


def _local(m: Any) -> LocalPositionNed | None:
    vals = (m.x, m.y, m.z, m.vx, m.vy, m.vz)
    if not _all_finite(*vals):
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
    if not _all_finite(*d):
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


class TelemetryStore:
    """Latest value per telemetry message plus a bounded STATUSTEXT queue; thread-safe."""

    def __init__(self, statustext_maxlen: int = 256) -> None:
        if statustext_maxlen < 1:
            raise ValueError("statustext_maxlen must be >= 1")
        self._lock = threading.Lock()
        self._values: dict[str, Stamped[Any]] = {}
        self._texts: deque[StatusText] = deque(maxlen=statustext_maxlen)
        self._text_seq = 0
        self._pending: dict[tuple[int, int, int], _Pending] = {}
        self.rejected = 0

    def update(self, msg: Any, t_rx_s: float) -> bool:
        """Store a message received at ``t_rx_s``; False if it is not telemetry or was rejected."""
        mtype = msg.get_type()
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
        return True

    def _statustext(self, msg: Any, t_rx_s: float) -> None:
        text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
        text = text.split("\x00", 1)[0]
        msg_id = int(getattr(msg, "id", 0) or 0)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        with self._lock:
            if msg_id != 0:  # MAVLink 2 chunked text: join until a short (terminating) chunk
                key = (src[0], src[1], msg_id)
                pend = self._pending.setdefault(key, _Pending(severity=int(msg.severity)))
                pend.parts[int(msg.chunk_seq)] = text
                if len(text) >= _STATUSTEXT_LEN and len(pend.parts) < 16:
                    return
                text = "".join(pend.parts[k] for k in sorted(pend.parts))
                del self._pending[key]
            self._text_seq += 1
            self._texts.append(
                StatusText(self._text_seq, t_rx_s, int(msg.severity), text, src[0], src[1])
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
    "SystemTime",
    "TelemetrySnapshot",
    "TelemetryStore",
    "VehicleHeartbeat",
    "VfrHud",
    "WheelDistance",
    "is_vehicle_heartbeat",
]
