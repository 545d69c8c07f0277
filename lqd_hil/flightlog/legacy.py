"""Observations rebuilt from a flight log written before ticks recorded them (schema 1).

Such a log keeps, per tick, the measurement handed to the filter (``z``: camera bearing, dock-frame
heading, speed), the newest telemetry (yaw, yaw rate, speed) and the frame's capture time, plus
every raw MAVLink packet. From these :func:`observations` rebuilds what a tick of today's runtime
would have known: the bearing with its exposure time (capture time minus ``frame_latency_s``), the
body heading at that time (interpolated from the autopilot's ATTITUDE messages), the direction of
travel relative to the body from LOCAL_POSITION_NED's positions
(:class:`~lqd_hil.observation.TravelOffsetTracker`). It is what lets the recorded runs of an older runtime be
replayed through a newer estimator (``lqd-hil replay``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from lqd_hil.config import Config
from lqd_hil.flightlog.reader import FlightLog, MavlinkPacket
from lqd_hil.flightlog.record import TickRecord
from lqd_hil.link import frames
from lqd_hil.model import wrap_angle
from lqd_hil.observation import Observation, TravelOffsetTracker
from lqd_hil.plausibility import TelemetryLimits


def _parse(
    packets: Sequence[MavlinkPacket],
) -> tuple[np.ndarray, np.ndarray, list[tuple[float, float, float]]]:
    """ATTITUDE (run-clock t, unwrapped yaw NED) and LOCAL_POSITION_NED (t, north, east) received."""
    import os

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import ardupilotmega as mav

    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    att_t: list[float] = []
    att_yaw: list[float] = []
    vel: list[tuple[float, float, float]] = []
    for p in packets:
        if p.direction != "rx":
            continue
        try:
            msgs = parser.parse_buffer(p.data) or []
        except Exception:  # a damaged packet: skip it
            continue
        for m in msgs:
            kind = m.get_type()
            if kind == "ATTITUDE":
                att_t.append(p.t_s)
                att_yaw.append(float(m.yaw))
            elif kind == "LOCAL_POSITION_NED":
                vel.append((p.t_s, float(m.x), float(m.y)))
    return np.asarray(att_t), np.unwrap(np.asarray(att_yaw)), vel


def observations(log: FlightLog, cfg: Config, ticks: Sequence[TickRecord], alpha_ned_rad: float,
                 frame_latency_s: float) -> list[Observation]:
    """One :class:`Observation` per tick of ``ticks`` (see the module doc)."""
    att_t, att_yaw, pos = _parse(log.mavlink)
    limits = TelemetryLimits.from_config(cfg)
    tracker = TravelOffsetTracker(max_speed_m_s=limits.max_speed_m_s,
                                  max_yaw_rate_rad_s=limits.max_yaw_rate(None))
    j = 0
    out: list[Observation] = []
    min_conf = cfg.runtime.min_confidence
    for rec in ticks:
        z = rec.z
        tel = rec.telemetry
        det = rec.detection
        seen = bool(det is not None and det["detected"] and det["bearing_rad"] is not None
                    and det["confidence"] is not None and float(det["confidence"]) >= min_conf)
        bearing = z[0]
        bearing_t = heading_at = None
        if bearing is not None:
            t_cap = rec.frame_t_s if rec.frame_t_s is not None else rec.t_s
            bearing_t = min(t_cap - frame_latency_s, rec.t_s)
            if att_t.size >= 2 and att_t[0] <= bearing_t <= att_t[-1]:
                yaw = float(np.interp(bearing_t, att_t, att_yaw))
                heading_at = frames.yaw_ned_to_dock_heading(wrap_angle(yaw), alpha_ned_rad)
            else:
                heading_at = z[1]
        while j < len(pos) and pos[j][0] <= rec.t_s:
            tp, north, east = pos[j]
            if att_t.size >= 2 and att_t[0] <= tp <= att_t[-1]:
                tracker.add(tp, north, east, float(np.interp(tp, att_t, att_yaw)))
            j += 1
        course = tracker.offset(rec.t_s)
        yaw_rate = None
        if tel is not None:
            yaw_rate = frames.yaw_rate_ned_to_dock(float(tel["yaw_rate_ned_rad_s"]))
        out.append(Observation(
            t_s=rec.t_s, bearing_rad=bearing, bearing_t_s=bearing_t, heading_rad=z[1],
            heading_at_bearing_rad=heading_at, yaw_rate_rad_s=yaw_rate, speed_m_s=z[2],
            track_offset_rad=course, range_m=z[3] if len(z) == 4 else None, target_seen=seen))
    return out
