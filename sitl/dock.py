"""ArduPilot Rover's DOCK mode (mode 8) and the target estimator that feeds it, emulated.

An emulation, not ArduPilot's code: the rules below were read in ArduPilot's source (the 4.7
line: ``Rover/mode_dock.cpp``, ``libraries/AC_PrecLand/AC_PrecLand.cpp`` with its MAVLink
backend ``AC_PrecLand_MAVLink.cpp``, ``libraries/APM_Control/AR_PosControl.cpp`` and
``AR_AttitudeControl::get_turn_rate_from_lat_accel``) and written again here, simplified where
a docstring says so. docs/dock_mode.md lists what is emulated and what is not.

The target estimator (:class:`PrecLand`, AC_PrecLand with PLND_TYPE = 1):

* PLND_ENABLED, PLND_TYPE and PLND_ORIENT are read once, at boot (ArduPilot builds the backend
  and the approach vector in ``init``); changing them later has no effect until a restart.
* LANDING_TARGET: a frame other than MAV_FRAME_BODY_FRD (12) or MAV_FRAME_LOCAL_FRD (20) is
  dropped ("Plnd: Frame not supported", once). With ``position_valid = 0`` the line of sight is
  ``(-tan angle_y, tan angle_x, 1)`` in the sensor's down-looking frame, turned to the camera's
  orientation (PLND_ORIENT 0: forward, so angle_x > 0 is to the right and angle_y > 0 below).
  Without a rangefinder a measurement needs ``distance > 0``; one without is not used. A line of
  sight is used once, and not after 1 s.
* Estimator PLND_EST_TYPE 1 (default): a position-velocity Kalman filter per axis; the first
  measurement starts it ("PrecLand: Target Found"), the target counts as acquired only after 2 s
  with no gap over 0.5 s ("PrecLand: Init Complete"; else "PrecLand: Init Failed"); later
  measurements with a normalised innovation squared >= 3 are rejected, except after three
  rejections in a row. PLND_EST_TYPE 0 takes each measurement as it is. No measurement fused
  for 2 s: "PrecLand: Target Lost", not acquired.

DOCK (:class:`DockMode`):

* Entry is refused ("Dock: target not acquired") unless the estimator is enabled and has the
  target; with DOCK_HDG_CORR_EN and DOCK_DIR unset it is refused too.
* Each loop: the dock's position (the estimator's, or the last one it had) and the distance to
  it; docking is complete ("Dock: Docking complete", then the vehicle stops) once the distance
  is <= DOCK_STOP_DIST, or, within 3 m, as soon as the estimator has lost the target.
* Heading correction (DOCK_HDG_CORR_EN = 1, DOCK_DIR read at entry): beyond 3 m the position
  target is not the dock but the dock moved back along DOCK_DIR by DOCK_HDG_CORR_WT x the
  vehicle's distance to the dock projected on DOCK_DIR (its absolute value), a virtual target
  that runs towards the dock and draws the vehicle onto the approach line.
* The approach law is AR_PosControl's: a position target shaped towards the dock at
  DOCK_SPEED (WP_SPEED when 0) with the acceleration limit, the desired velocity = the shaped
  velocity + PSC_POS_P x position error, a lateral acceleration PSC_VEL_P x (desired - measured
  velocity) turned into a turn rate by dividing by the speed, but by no less than 1 m/s
  (AR_ATTCONTROL_STEER_SPEED_MIN). The shaping is simplified: speed towards the target
  ``min(speed_max, sqrt(2 a d))`` with the acceleration limited to ``a``, no jerk limit.
* The slow-down (``apply_slowdown``) is skipped below 0.5 m/s: a DOCK_SPEED under 0.5 m/s gets
  neither the lateral-error slow-down nor the braking curve towards DOCK_STOP_DIST, so the
  vehicle starts to stop only at DOCK_STOP_DIST and slides on.

Pure, like :mod:`sitl.autopilot`: time enters as arguments, messages go out through ``text``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from .params import ParamStore
from .physics import all_finite

FRAME_BODY_FRD = 12
FRAME_LOCAL_FRD = 20
#: the MAVLink backend forgets a line of sight older than this (s)
LOS_VALID_S = 1.0
#: no fused measurement for this long: the target is lost (LANDING_TARGET_TIMEOUT_MS)
TARGET_TIMEOUT_S = 2.0
#: the Kalman filter's start: acquired after this long (EKF_INIT_TIME_MS) ...
EKF_INIT_S = 2.0
#: ... if no gap between measurements exceeded this (EKF_INIT_SENSOR_MIN_UPDATE_MS)
EKF_INIT_MAX_GAP_S = 0.5
NIS_GATE = 3.0
NIS_MAX_REJECTS = 3
#: DOCK uses the real target (and stops when it is lost) within this distance (m)
FORCE_REAL_TARGET_M = 3.0
#: lateral error at which the slow-down is full (m)
ACCEPTABLE_POS_ERROR_M = 0.20
#: below this speed DOCK applies no slow-down (m/s)
SLOWDOWN_MIN_SPEED_M_S = 0.5
#: AR_ATTCONTROL_STEER_SPEED_MIN: the speed a lateral acceleration is divided by, at least (m/s)
STEER_SPEED_MIN_M_S = 1.0
#: the acceleration DOCK uses when the ATC limits are 0 (AR_DOCK_ACCEL_MAX, m/s/s)
DOCK_ACCEL_DEFAULT = 20.0
GRAVITY_M_S2 = 9.80665

SEVERITY_CRITICAL = 2
SEVERITY_NOTICE = 5
SEVERITY_INFO = 6

TextFn = Callable[[float, str, int], None]
Vec2 = tuple[float, float]


@dataclass(frozen=True, slots=True)
class LandingTarget:
    """The fields of one LANDING_TARGET the estimator uses (angles in rad, distance in m)."""

    frame: int
    angle_x_rad: float
    angle_y_rad: float
    distance_m: float
    position_valid: int = 0
    x_m: float = 0.0
    y_m: float = 0.0
    z_m: float = 0.0


def line_of_sight_body(msg: LandingTarget, orient: int) -> tuple[float, float, float] | None:
    """Unit line of sight to the target in the body frame (forward, right, down), or None when
    the message cannot give one. With ``position_valid`` the vector (x, y, z) / distance is taken
    as it is; otherwise ``(-tan angle_y, tan angle_x, 1)`` (down-looking sensor frame) is turned
    forward (pitch +90 deg) and then to PLND_ORIENT (0 forward, 4 back, 25 down)."""
    if msg.position_valid == 1:
        if not (all_finite(msg.x_m, msg.y_m, msg.z_m, msg.distance_m) and msg.distance_m > 0):
            return None
        return msg.x_m / msg.distance_m, msg.y_m / msg.distance_m, msg.z_m / msg.distance_m
    if not all_finite(msg.angle_x_rad, msg.angle_y_rad):
        return None
    x, y, z = -math.tan(msg.angle_y_rad), math.tan(msg.angle_x_rad), 1.0
    n = math.sqrt(x * x + y * y + z * z)
    x, y, z = x / n, y / n, z / n
    if orient == 25:  # the sensor looks down: no rotation
        return x, y, z
    x, z = z, -x  # pitch +90: the sensor's down becomes forward
    if orient == 4:  # yaw 180: the camera looks back
        x, y = -x, -y
    return x, y, z


def _approach_vector(orient: int) -> tuple[float, float, float]:
    return {4: (-1.0, 0.0, 0.0), 25: (0.0, 0.0, 1.0)}.get(orient, (1.0, 0.0, 0.0))


class _AxisFilter:
    """Position-velocity Kalman filter of one horizontal axis of the target's position (world
    frame: the vehicle's own motion is known exactly here, so the relative filter of ArduPilot's
    PosVelEKF becomes a filter of a nearly still point)."""

    __slots__ = ("p", "pos", "vel")

    def __init__(self, pos: float, pos_var: float) -> None:
        self.pos, self.vel = pos, 0.0
        self.p = [[pos_var, 0.0], [0.0, 2.0 ** 2]]

    def predict(self, dt: float, accel_noise: float) -> None:
        """x = [pos, vel]: pos += vel dt; P = F P F^T + diag(0, (accel_noise dt)^2)."""
        (a, b), (_, d) = self.p
        self.pos += self.vel * dt
        a, b = a + 2 * b * dt + d * dt * dt, b + d * dt
        d += (accel_noise * dt) ** 2
        self.p = [[a, b], [b, d]]

    def nis(self, z: float, var: float) -> float:
        return (z - self.pos) ** 2 / (self.p[0][0] + var)

    def fuse(self, z: float, var: float) -> None:
        (a, b), (_, d) = self.p
        s = a + var
        k0, k1 = a / s, b / s
        innov = z - self.pos
        self.pos += k0 * innov
        self.vel += k1 * innov
        self.p = [[(1 - k0) * a, (1 - k0) * b], [(1 - k0) * b, d - k1 * b]]


class PrecLand:
    """AC_PrecLand with the MAVLink (companion computer) backend, as described in the module doc.
    ``params`` are read at construction for PLND_ENABLED, PLND_TYPE and PLND_ORIENT (boot)."""

    def __init__(self, params: ParamStore, text: TextFn) -> None:
        self._p = params
        self._text = text
        self.enabled = params["PLND_ENABLED"] >= 1 and round(params["PLND_TYPE"]) == 1
        self.orient = round(params["PLND_ORIENT"])
        self._wrong_frame_said = False
        self._los: tuple[float, float, float] | None = None
        self._los_t = -math.inf
        self._los_used = True
        self._distance_m = 0.0
        self._filters: tuple[_AxisFilter, _AxisFilter] | None = None
        self._initialised = False
        self._init_t = 0.0
        self._acquired = False
        self._last_update_t = -math.inf
        self._rejects = 0
        self.accepted = 0
        self.ignored = 0

    def handle(self, msg: LandingTarget, t_s: float) -> bool:
        """One LANDING_TARGET (AC_PrecLand_MAVLink::handle_msg). False: dropped."""
        if not self.enabled:
            self.ignored += 1
            return False
        if msg.frame not in (FRAME_BODY_FRD, FRAME_LOCAL_FRD):
            if not self._wrong_frame_said:
                self._wrong_frame_said = True
                self._text(t_s, "Plnd: Frame not supported", SEVERITY_INFO)
            self.ignored += 1
            return False
        los = line_of_sight_body(msg, self.orient)
        if los is None:
            self.ignored += 1
            return False
        self._los, self._los_t, self._los_used = los, t_s, False
        self._distance_m = max(0.0, msg.distance_m) if math.isfinite(msg.distance_m) else 0.0
        self.accepted += 1
        return True

    def acquired(self, t_s: float) -> bool:
        """target_acquired(): lost once nothing was fused for 2 s."""
        if self._acquired and t_s - self._last_update_t > TARGET_TIMEOUT_S:
            self._text(t_s, "PrecLand: Target Lost", SEVERITY_CRITICAL)
            self._acquired = False
            self._initialised = False
        return self._acquired

    def _measurement(self, t_s: float, pos: Vec2, yaw_rad: float) -> tuple[Vec2, float] | None:
        """The target's world position (north, east) from an unused line of sight and the
        distance, and the measurement variance; None when there is none to use."""
        if self._los is None or self._los_used or t_s - self._los_t > LOS_VALID_S:
            return None
        self._los_used = True
        fx, ry, dz = self._los
        ax, ay, az = _approach_vector(self.orient)
        if fx * ax + ry * ay + dz * az <= 0.0:  # not in front of the sensor
            return None
        if not self._distance_m > 0.0:  # no rangefinder: the distance is required
            return None
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)  # a level vehicle: Tbn is the yaw
        north = c * fx - s * ry
        east = s * fx + c * ry
        d = self._distance_m
        var = (d * dz * 0.01 + 0.02) ** 2  # the filter's xy variance at the target's depth
        return (pos[0] + north * d, pos[1] + east * d), var

    def update(self, t_s: float, dt: float, pos: Vec2, yaw_rad: float) -> None:
        """One loop of the estimator (predict, fuse a new measurement, the filter's start)."""
        if not self.enabled:
            return
        meas = self._measurement(t_s, pos, yaw_rad)
        if round(self._p["PLND_EST_TYPE"]) == 0:
            if meas is not None:
                if not self._initialised:
                    self._text(t_s, "PrecLand: Target Found", SEVERITY_INFO)
                    self._initialised = True
                self._filters = (_AxisFilter(meas[0][0], meas[1]), _AxisFilter(meas[0][1], meas[1]))
                self._last_update_t = t_s
                self._acquired = True
            return
        acquired = self.acquired(t_s)
        if self._filters is not None and (acquired or self._initialised):
            for f in self._filters:
                f.predict(dt, self._p["PLND_ACC_P_NSE"])
        if meas is not None:
            (mn, me), var = meas
            if not self._initialised:
                self._text(t_s, "PrecLand: Target Found", SEVERITY_INFO)
                self._filters = (_AxisFilter(mn, var), _AxisFilter(me, var))
                self._initialised = True
                self._init_t = self._last_update_t = t_s
                self._rejects = 0
            else:
                assert self._filters is not None
                fn, fe = self._filters
                if max(fn.nis(mn, var), fe.nis(me, var)) < NIS_GATE or self._rejects >= NIS_MAX_REJECTS:
                    self._rejects = 0
                    fn.fuse(mn, var)
                    fe.fuse(me, var)
                    self._last_update_t = t_s
                else:
                    self._rejects += 1
        if not self._acquired and self._initialised:
            if t_s - self._last_update_t > EKF_INIT_MAX_GAP_S:
                self._initialised = False
                self._text(t_s, "PrecLand: Init Failed", SEVERITY_CRITICAL)
            elif t_s - self._init_t > EKF_INIT_S:
                self._acquired = True
                self._text(t_s, "PrecLand: Init Complete", SEVERITY_INFO)

    def target_ne(self, t_s: float) -> Vec2 | None:
        """The target's position (north, east, m) while acquired (get_target_position_cm)."""
        if not self.acquired(t_s) or self._filters is None:
            return None
        return self._filters[0].pos, self._filters[1].pos


class DockMode:
    """ModeDock with AR_PosControl, as described in the module doc. ``update`` returns the
    desired (speed m/s, turn rate rad/s clockwise) or None once docking is complete (stop)."""

    def __init__(self, params: ParamStore, precland: PrecLand, text: TextFn,
                 speed_accel_limited: Callable[[float, float, float, float], float]) -> None:
        self._p = params
        self.precland = precland
        self._text = text
        self._accel_limited = speed_accel_limited
        self.complete = False
        self.distance_m = math.nan
        self._dock: Vec2 = (0.0, 0.0)
        self._dir: Vec2 = (1.0, 0.0)
        self._speed_max = 0.0
        self._accel_max = 0.0
        self._reversed = False
        self._pos_target: Vec2 = (0.0, 0.0)
        self._vel_target: Vec2 = (0.0, 0.0)

    def enter(self, t_s: float, pos: Vec2, vel: Vec2) -> bool:
        """ModeDock::_enter: refused without the target, or heading correction without DOCK_DIR."""
        p = self._p
        target = self.precland.target_ne(t_s) if self.precland.enabled else None
        if target is None:
            self._text(t_s, "Dock: target not acquired", SEVERITY_NOTICE)
            return False
        if p["DOCK_HDG_CORR_EN"] >= 1 and p["DOCK_DIR"] < 0:
            self._text(t_s, "Dock: Set DOCK_DIR or disable heading correction", SEVERITY_NOTICE)
            return False
        self._speed_max = p["DOCK_SPEED"] if p["DOCK_SPEED"] > 0 else p["WP_SPEED"]
        accel = p["ATC_ACCEL_MAX"]
        decel = p["ATC_DECEL_MAX"] if p["ATC_DECEL_MAX"] > 0 else accel
        atc = min(accel, decel)
        if not atc > 0:
            atc = DOCK_ACCEL_DEFAULT
        self._accel_max = min(p["WP_ACCEL"], atc) if p["WP_ACCEL"] > 0 else atc
        self._reversed = self.precland.orient == 4
        self._pos_target, self._vel_target = pos, vel
        d = math.radians(p["DOCK_DIR"])
        self._dir = (math.cos(d), math.sin(d))
        self._dock = target
        self.complete = False
        return True

    def _shape(self, target: Vec2, dt: float) -> Vec2:
        """The position target moved towards ``target`` (simplified input shaping); returns the
        shaping acceleration (north, east, m/s/s)."""
        a = min(self._accel_max, self._lat_accel_max())
        pt, vt = self._pos_target, self._vel_target
        dn, de = target[0] - pt[0], target[1] - pt[1]
        d = math.hypot(dn, de)
        want = min(self._speed_max, math.sqrt(2.0 * a * d)) / d if d > 1e-9 else 0.0
        wn, we = dn * want, de * want
        cn, ce = wn - vt[0], we - vt[1]
        c = math.hypot(cn, ce)
        if c > a * dt:
            cn, ce = cn * a * dt / c, ce * a * dt / c
        vt = (vt[0] + cn, vt[1] + ce)
        self._vel_target = vt
        self._pos_target = (pt[0] + vt[0] * dt, pt[1] + vt[1] * dt)
        return (cn / dt, ce / dt) if dt > 0 else (0.0, 0.0)

    def _lat_accel_max(self) -> float:
        return max(self._p["ATC_TURN_MAX_G"], 0.1) * GRAVITY_M_S2

    def update(self, t_s: float, dt: float, pos: Vec2, vel: Vec2, yaw_rad: float,
               speed_m_s: float) -> tuple[float, float] | None:
        p = self._p
        if self.complete:
            return None
        seen = self.precland.target_ne(t_s)
        if seen is not None:
            self._dock = seen
        rn, re = self._dock[0] - pos[0], self._dock[1] - pos[1]
        self.distance_m = math.hypot(rn, re)
        force_real = self.distance_m < FORCE_REAL_TARGET_M
        if self.distance_m <= p["DOCK_STOP_DIST"] or (force_real and seen is None):
            self.complete = True
            self._text(t_s, "Dock: Docking complete", SEVERITY_INFO)
            return None
        target = self._dock
        if not force_real and p["DOCK_HDG_CORR_EN"] >= 1:
            proj = abs(rn * self._dir[0] + re * self._dir[1])
            mag = p["DOCK_HDG_CORR_WT"] * proj
            target = (target[0] - self._dir[0] * mag, target[1] - self._dir[1] * mag)
        acc_n, acc_e = self._shape(target, dt)
        # AR_PosControl::update: velocity from the position error, limited to the speed
        kp = p["PSC_POS_P"]
        vn = self._vel_target[0] + kp * (self._pos_target[0] - pos[0])
        ve = self._vel_target[1] + kp * (self._pos_target[1] - pos[1])
        v = math.hypot(vn, ve)
        if v > self._speed_max > 0:
            vn, ve, v = vn * self._speed_max / v, ve * self._speed_max / v, self._speed_max
        kv = p["PSC_VEL_P"]
        an, ae = kv * (vn - vel[0]) + acc_n, kv * (ve - vel[1]) + acc_e
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        v_fwd = c * vn + s * ve
        lat = -s * an + c * ae  # to the right
        turn_speed_min = math.sqrt(self._lat_accel_max() * 0.5 * p["TURN_RADIUS"])
        v_min = min(v, turn_speed_min)
        des = min(-v_min, v_fwd) if self._reversed else max(v_min, v_fwd)
        des = self._accel_limited(des, dt, t_s, speed_m_s)
        # AR_PosControl::update passes the lateral acceleration on unclamped; the turn rate is
        # limited downstream (the steering controller's rate limit)
        steer_speed = des if abs(des) >= STEER_SPEED_MIN_M_S else math.copysign(
            STEER_SPEED_MIN_M_S, des if des != 0 else 1.0)
        turn_rate = lat / steer_speed
        return self._slowdown(des, pos, yaw_rad), turn_rate

    def _slowdown(self, speed: float, pos: Vec2, yaw_rad: float) -> float:
        """ModeDock::apply_slowdown: none below 0.5 m/s; else slower with the lateral error
        within DOCK_SLOW_DMAX..DMIN, and never faster than the braking curve to DOCK_STOP_DIST."""
        p = self._p
        if abs(speed) < SLOWDOWN_MIN_SPEED_M_S:
            return speed
        rn, re = self._dock[0] - pos[0], self._dock[1] - pos[1]
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        x_body, y_body = c * rn + s * re, -s * rn + c * re
        ratio = min(1.0, abs(y_body) / ACCEPTABLE_POS_ERROR_M)
        span = p["DOCK_SLOW_DMAX"] - p["DOCK_SLOW_DMIN"]
        weight = 1.0 if span <= 0 else 1.0 - (x_body - p["DOCK_SLOW_DMIN"]) / span
        weight = min(1.0, max(0.0, weight))
        out = max(SLOWDOWN_MIN_SPEED_M_S, abs(speed) * (1.0 - ratio * weight))
        out = min(out, math.sqrt(2.0 * abs(self.distance_m - p["DOCK_STOP_DIST"]) * self._accel_max))
        return -out if self._reversed else out
