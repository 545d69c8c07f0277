"""Whether the autopilot's telemetry, and a DOCKED, agree with what the vehicle can do and see.

Pure checks, applied by :class:`lqd_hil.tick.DockingCore` to every observation, so the live
runtime, log replay and the offline simulator treat the same inputs the same way.

:class:`TelemetryCheck` bounds each telemetry entry by the vehicle's limits from the config
(``vehicle.design_speed_m_s`` V_s, ``vehicle.max_steer_deg`` delta_max, ``vehicle.wheelbase_m``
l), see :class:`TelemetryLimits`:

* ground speed within [-``SPEED_MARGIN`` V_s, ``SPEED_MARGIN`` V_s];
* yaw rate within ``YAW_RATE_MARGIN`` times the turn rate the steering limit allows at the
  measured speed, |v| tan(delta_max) / l (at least at V_s; at the speed limit when the speed
  itself is not plausible);
* heading change since the last plausible heading within that yaw rate times the time between
  them, plus ``HEADING_TOLERANCE_RAD`` (compass noise).

An implausible entry is not used (its entry of the observation becomes None, as if not
measured) and counted. One that stays implausible longer than ``docking.telemetry_timeout_s``
(the time since that entry was last plausible) makes :meth:`TelemetryCheck.persistent` name it;
the core then aborts with ``telemetry_implausible``.

:func:`dock_contradicted`: the stop rule fires on the *estimated* range, which wrong telemetry can
drive to zero while the camera still sees the pylon far away. A DOCKED is refused
(``estimate_inconsistent``) when the latest size-based range of a detection that touches no image
border (``Observation.range_m``), less the distance the rover can have covered since at the speed
limit, is still more than ``DOCK_EVIDENCE_FACTOR`` times ``docking.stop_range_m``.

:func:`drove_past`: the other way round. When the rover drives blind (slow ticks while the
autopilot keeps the last setpoint, a pylon gone below the image), the estimated range can lag
the truth, and the polar model cannot represent passing the pylon (its range stops at the
floor). The distance driven since the latest size-based range (the measured ground speed
integrated, :attr:`lqd_hil.tick.DockingCore.odometer_m`) exceeding ``PASS_FACTOR`` times that
range plus ``PASS_MARGIN_M`` means the rover is past the pylon: the core stops with
``passed_abeam`` instead of driving on or reporting DOCKED.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from lqd_hil.config import Config
from lqd_hil.model import wrap_angle
from lqd_hil.observation import Observation

#: The speed limit is this many times the design speed (the controller commands at most V_s; the
#: margin leaves room for ArduPilot's overshoot and a push, and still rejects a wrong unit,
#: scale or sign).
SPEED_MARGIN = 3.0
#: The yaw-rate limit is this many times the kinematic turn rate at full steering (a skid, a
#: bump, the gyro's noise).
YAW_RATE_MARGIN = 2.0
#: Compass noise allowed on top of the yaw-rate bound between two heading samples (rad).
HEADING_TOLERANCE_RAD = math.radians(5.0)
#: A DOCKED is refused when the camera's latest size-based range is more than this many stop
#: ranges (after the travel since that frame).
DOCK_EVIDENCE_FACTOR = 3.0
#: A size-based range older than this (s) is no evidence against a DOCKED.
DOCK_EVIDENCE_MAX_AGE_S = 1.0

#: The rover has driven past the pylon when it drove more than this many times the latest
#: size-based range since that frame, plus ``PASS_MARGIN_M`` (m): generous, so that a pylon
#: height wrong by a factor of two does not stop a good approach.
PASS_FACTOR = 1.5
PASS_MARGIN_M = 0.3

FIELDS = ("speed_m_s", "yaw_rate_rad_s", "heading_rad")


@dataclass(frozen=True, slots=True)
class TelemetryLimits:
    """The plausible telemetry of a vehicle (see the module doc)."""

    max_speed_m_s: float
    """|ground speed| limit (m/s)."""
    turn_per_speed: float
    """The yaw-rate limit per m/s of speed (1/m): ``YAW_RATE_MARGIN * tan(delta_max) / l``."""
    min_speed_m_s: float
    """The speed below which the yaw-rate limit stays at its value at this speed (V_s)."""
    heading_tolerance_rad: float = HEADING_TOLERANCE_RAD

    @classmethod
    def from_config(cls, cfg: Config) -> TelemetryLimits:
        v = cfg.vehicle
        return cls(max_speed_m_s=SPEED_MARGIN * v.design_speed_m_s,
                   turn_per_speed=YAW_RATE_MARGIN * math.tan(v.max_steer_rad) / v.wheelbase_m,
                   min_speed_m_s=v.design_speed_m_s)

    def max_yaw_rate(self, speed_m_s: float | None) -> float:
        """The yaw-rate limit (rad/s) at a plausible measured speed (None: at the speed limit)."""
        v = self.max_speed_m_s if speed_m_s is None else abs(speed_m_s)
        return self.turn_per_speed * max(v, self.min_speed_m_s)

    def speed_ok(self, speed_m_s: float) -> bool:
        return math.isfinite(speed_m_s) and abs(speed_m_s) <= self.max_speed_m_s


class TelemetryCheck:
    """Rejects implausible speed, yaw rate and heading (see the module doc); ``rejected`` counts
    the rejections per entry, ``timeout_s`` is how long one may stay implausible."""

    def __init__(self, limits: TelemetryLimits, timeout_s: float, t0_s: float = 0.0) -> None:
        self.limits = limits
        self.timeout_s = timeout_s
        self.rejected: dict[str, int] = dict.fromkeys(FIELDS, 0)
        self._last_ok_s: dict[str, float] = dict.fromkeys(FIELDS, t0_s)
        self._bad: set[str] = set()
        self._heading: tuple[float, float] | None = None  # (t, the last plausible heading)

    @classmethod
    def from_config(cls, cfg: Config, t0_s: float = 0.0) -> TelemetryCheck:
        return cls(TelemetryLimits.from_config(cfg), cfg.docking.telemetry_timeout_s, t0_s)

    def restart(self, t_s: float) -> None:
        """Count the implausible time from ``t_s`` on (the runtime's target acquisition)."""
        self._last_ok_s = dict.fromkeys(FIELDS, t_s)
        self._bad.clear()

    def check(self, obs: Observation) -> Observation:
        """``obs`` with its implausible entries set to None."""
        lim = self.limits
        t = obs.t_s
        speed = obs.speed_m_s
        bad: set[str] = set()
        if speed is not None and not lim.speed_ok(speed):
            bad.add("speed_m_s")
            speed = None
        rate_limit = lim.max_yaw_rate(speed)
        rate = obs.yaw_rate_rad_s
        if rate is not None and not (math.isfinite(rate) and abs(rate) <= rate_limit):
            bad.add("yaw_rate_rad_s")
        heading = obs.heading_rad
        if heading is not None:
            if not math.isfinite(heading):
                bad.add("heading_rad")
            elif self._heading is not None and t > self._heading[0]:
                t_prev, h_prev = self._heading
                jump = abs(wrap_angle(heading - h_prev))
                if jump > rate_limit * (t - t_prev) + lim.heading_tolerance_rad:
                    bad.add("heading_rad")
            if "heading_rad" not in bad and (self._heading is None or t >= self._heading[0]):
                self._heading = (t, heading)
        for name in FIELDS:
            if name in bad:
                self.rejected[name] += 1
            else:
                self._last_ok_s[name] = t
        self._bad = bad
        if not bad:
            return obs
        return dataclasses.replace(obs, **dict.fromkeys(bad))  # type: ignore[arg-type]

    @property
    def implausible(self) -> tuple[str, ...]:
        """The entries rejected at the last check."""
        return tuple(n for n in FIELDS if n in self._bad)

    def persistent(self, t_s: float) -> tuple[str, ...]:
        """The entries implausible at the last check and for longer than ``timeout_s``."""
        return tuple(n for n in FIELDS if n in self._bad and t_s - self._last_ok_s[n] > self.timeout_s)


def dock_contradicted(cfg: Config, limits: TelemetryLimits, t_s: float,
                      seen_range: tuple[float, float] | None) -> bool:
    """Whether the camera contradicts a DOCKED at ``t_s``: ``seen_range`` is (time, size-based
    range) of the latest fresh detection that touched no image border (see the module doc)."""
    if seen_range is None:
        return False
    t_r, r = seen_range
    age = t_s - t_r
    if not (0.0 <= age <= DOCK_EVIDENCE_MAX_AGE_S and math.isfinite(r)):
        return False
    return r - limits.max_speed_m_s * age > DOCK_EVIDENCE_FACTOR * cfg.docking.stop_range_m


def drove_past(seen_range: tuple[float, float] | None, odometer_at_seen_m: float,
               odometer_m: float) -> bool:
    """Whether the rover has driven past the pylon: the distance driven since the latest
    size-based range ``seen_range`` = (time, range m), ``odometer_m - odometer_at_seen_m``,
    exceeds ``PASS_FACTOR * range + PASS_MARGIN_M`` (see the module doc)."""
    if seen_range is None or not math.isfinite(seen_range[1]):
        return False
    return odometer_m - odometer_at_seen_m > PASS_FACTOR * seen_range[1] + PASS_MARGIN_M
