"""What one control tick knows of the world: the one seam where measurements enter the core.

An :class:`Observation` is built in one place per source (the live runtime from telemetry and
vision, the offline simulator from its sensors, log replay from a tick record) and handed whole to
:meth:`lqd_hil.tick.DockingCore.tick`, which turns it into the filter's inputs. The flight log
records it verbatim, so replay feeds the core exactly what the live run fed it, and the config in
force (not the source) decides how each entry is used (``runtime.use_measured_yaw_rate``,
``runtime.use_measured_speed``, ``estimator.use_track_offset``, ``estimator.size_range``).

All angles are in the dock frame (counter-clockwise, from the dock's +x axis) or relative to the
camera axis; times are on the run clock (s); None means "not measured this tick".
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

from lqd_hil.model import wrap_angle
from lqd_hil.numeric import all_finite


@dataclass(frozen=True, slots=True)
class Observation:
    """One tick's inputs.

    ``bearing_rad``: the pylon's bearing from the camera axis (positive: pylon left of the image
    centre) in a fresh, usable frame (None: no new frame, no pylon, or a bearing the vision
    flagged as biased); ``bearing_t_s``: that frame's estimated exposure time;
    ``heading_rad``: the autopilot's body heading (compass) at ``t_s``;
    ``heading_at_bearing_rad``: the body heading at ``bearing_t_s`` from the telemetry history
    (None: unknown, taken as ``heading_rad``); ``yaw_rate_rad_s``: the measured yaw rate
    (counter-clockwise positive); ``speed_m_s``: the measured ground speed; ``track_offset_rad``: the
    direction of travel minus the body heading from the autopilot's positions
    (:class:`TravelOffsetTracker`; None: no position estimate, or not moved far enough);
    ``range_m``: the range from the pylon's apparent size (None: not usable this frame; the
    filter uses it only with ``estimator.size_range``, the DOCKED check always);
    ``target_seen``: the pylon was seen in a fresh frame this tick (also when its bearing is not
    usable), for the target-lost rule.
    """

    t_s: float
    bearing_rad: float | None = None
    bearing_t_s: float | None = None
    heading_rad: float | None = None
    heading_at_bearing_rad: float | None = None
    yaw_rate_rad_s: float | None = None
    speed_m_s: float | None = None
    track_offset_rad: float | None = None
    range_m: float | None = None
    target_seen: bool = False

    @classmethod
    def from_z(
        cls,
        t_s: float,
        z: tuple[float | None, float | None, float | None],
        yaw_rate_rad_s: float | None = None,
        *,
        range_m: float | None = None,
        track_offset_rad: float | None = None,
    ) -> Observation:
        """The paper's measurement z = [beta - psi, psi, V] taken at ``t_s`` (no latency), with
        the speed also as the measured ground speed; the target counts as seen when z has a
        bearing."""
        return cls(t_s=t_s, bearing_rad=z[0], bearing_t_s=t_s if z[0] is not None else None,
                   heading_rad=z[1], yaw_rate_rad_s=yaw_rate_rad_s, speed_m_s=z[2],
                   track_offset_rad=track_offset_rad, range_m=range_m, target_seen=z[0] is not None)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (the flight log's ``obs``); non-finite floats become None."""
        out = asdict(self)
        for k, v in out.items():
            if isinstance(v, float) and not math.isfinite(v):
                out[k] = None
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Observation:
        """Inverse of :meth:`to_dict` (unknown keys are an error, missing ones take None)."""
        known = set(cls.__dataclass_fields__)
        extra = set(data) - known
        if extra:
            raise ValueError(f"observation: unknown keys {sorted(extra)}")
        if "t_s" not in data:
            raise ValueError("observation: missing t_s")
        return cls(**{k: data[k] for k in data})


#: Position noise and jitter allowed on top of the travel at the speed limit between two
#: positions before :class:`TravelOffsetTracker` takes a jump for garbage (m).
POSITION_JUMP_TOLERANCE_M = 0.1
#: Compass noise allowed on top of the turn at the yaw-rate limit between two samples (rad).
YAW_JUMP_TOLERANCE_RAD = math.radians(5.0)


class TravelOffsetTracker:
    """The direction of travel relative to the body heading, measured from the autopilot's
    positions: the azimuth of the chord from an earlier position to the newest (at least
    ``chord_m`` long, at most ``max_age_s`` old) minus the mean body yaw over the same samples.

    Why a chord and not the velocity: on ArduPilot Rover SITL the direction of LOCAL_POSITION_NED's
    velocity disagreed with the direction its positions moved by up to 3-4 deg, while the
    positions were consistent with the vehicle's real track (docs/estimation.md). A chord of
    0.3 m with position noise of 1 cm is good to about 2 deg; the filter's row weights it so.

    Feed :meth:`add` with every new (time, north, east, yaw) sample (NED, rad); :meth:`offset`
    returns the dock-frame offset ``psi_travel - psi_body = yaw - course`` (rad) or None.

    A position farther from the previous sample than the vehicle can travel in between
    (``max_speed_m_s`` times the time, plus ``POSITION_JUMP_TOLERANCE_M``) is a position the
    vehicle did not have, or a jump of the autopilot's origin; likewise a yaw that turned faster
    than ``max_yaw_rate_rad_s`` (plus ``YAW_JUMP_TOLERANCE_RAD``): the track starts over from the
    sample (``restarts`` counts), so no chord spans it. Garbage positions or yaws thus give no
    offset at all (every sample a restart, or no chord of a constant value) instead of a wrong one.
    """

    def __init__(self, chord_m: float = 0.3, max_age_s: float = 3.0, max_samples: int = 256,
                 max_speed_m_s: float = math.inf, max_yaw_rate_rad_s: float = math.inf) -> None:
        self.chord_m = chord_m
        self.max_age_s = max_age_s
        self.max_samples = max_samples
        self.max_speed_m_s = max_speed_m_s
        self.max_yaw_rate_rad_s = max_yaw_rate_rad_s
        self.restarts = 0
        self._t: list[float] = []
        self._n: list[float] = []
        self._e: list[float] = []
        self._yaw: list[float] = []  # unwrapped

    def add(self, t_s: float, north_m: float, east_m: float, yaw_ned_rad: float) -> None:
        if not all_finite(t_s, north_m, east_m, yaw_ned_rad):
            return
        if self._t and t_s <= self._t[-1]:
            return
        if self._t:
            dt = t_s - self._t[-1]
            jump = math.hypot(north_m - self._n[-1], east_m - self._e[-1])
            turn = abs(wrap_angle(yaw_ned_rad - self._yaw[-1]))
            if (jump > self.max_speed_m_s * dt + POSITION_JUMP_TOLERANCE_M
                    or turn > self.max_yaw_rate_rad_s * dt + YAW_JUMP_TOLERANCE_RAD):
                self.restarts += 1
                del self._t[:], self._n[:], self._e[:], self._yaw[:]
        if self._yaw:
            prev = self._yaw[-1]
            yaw_ned_rad = prev + wrap_angle(yaw_ned_rad - prev)
        self._t.append(t_s)
        self._n.append(north_m)
        self._e.append(east_m)
        self._yaw.append(yaw_ned_rad)
        drop = 0
        while drop < len(self._t) - 1 and (t_s - self._t[drop] > self.max_age_s
                                           or len(self._t) - drop > self.max_samples):
            drop += 1
        if drop:
            del self._t[:drop], self._n[:drop], self._e[:drop], self._yaw[:drop]

    def offset(self, now_s: float) -> float | None:
        """The newest chord's offset (rad, dock frame), None when the vehicle has not moved a chord
        within ``max_age_s`` or the newest sample is older than 0.5 s."""
        if len(self._t) < 2 or now_s - self._t[-1] > 0.5:
            return None
        n1, e1 = self._n[-1], self._e[-1]
        for i in range(len(self._t) - 2, -1, -1):
            dn, de = n1 - self._n[i], e1 - self._e[i]
            if dn * dn + de * de >= self.chord_m * self.chord_m:
                course = math.atan2(de, dn)
                yaw = sum(self._yaw[i:]) / (len(self._yaw) - i)
                return wrap_angle(yaw - course)
        return None
