"""Every frame and unit conversion between MAVLink (NED) and the controller (dock frame).

Conventions (docs/frames.md):

* **NED** (MAVLink, emulator world): ``north_m``, ``east_m``; ``yaw_ned`` clockwise from north
  (rad); ``yaw_rate_ned`` clockwise positive (rad/s). The vehicle reference point is the front
  axle centre.
* **Dock frame** (controller): the pylon at the origin; +x is the direction the rover must face at
  the end, which has NED azimuth ``alpha`` (clockwise from north); angles counter-clockwise from +x.
  The vehicle sits at ``p = -rho [cos beta, sin beta]`` and heads ``psi``. Measurement
  ``z = [beta - psi, psi, V]`` with ``beta - psi`` = the camera bearing, positive when the target is
  left of the image centre.

  NED -> dock::

      psi     = wrap(alpha - yaw_ned)
      psi_dot = -yaw_rate_ned
      x = dn cos(alpha) + de sin(alpha),   y = dn sin(alpha) - de cos(alpha)

  for an NED offset ``(dn, de)`` of the vehicle from the pylon. The position map is a reflection
  (its own inverse), because dock angles turn the other way round from NED angles.
* **Steering** (rear-wheel steering, front-axle reference, wheelbase ``l_a``):
  ``yaw_rate_ned = +(V / l_a) tan(delta)``; positive ``delta`` turns clockwise (right), so in the
  dock frame ``psi_dot = -(V / l_a) tan(delta)`` (eq. 34).
* **Speed -> thrust** (ArduPilot Rover GUIDED, SET_ATTITUDE_TARGET): ``thrust = speed / WP_SPEED``
  clamped to [-1, 1]; the autopilot multiplies it back by WP_SPEED.

All functions are pure, take and return SI units and radians, and raise :class:`ValueError` on
non-finite input (a NaN must never travel silently into a command).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from lqd_hil.model import wrap_angle as _wrap
from lqd_hil.numeric import require_finite

#: Wheelbase l_a of the reference rover (m), docs/frames.md.
DEFAULT_WHEELBASE_M = 0.335
#: Steering limit |delta| of the reference rover (rad): 16 degrees.
DEFAULT_MAX_STEER_RAD = math.radians(16.0)
#: Below this |speed| (m/s) a turn rate cannot be converted back to a steering angle.
MIN_SPEED_FOR_STEERING_M_S = 1e-6


def wrap_angle(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi) (:func:`lqd_hil.model.wrap_angle`), ValueError if not finite."""
    return _wrap(require_finite("angle_rad", angle_rad))


# --- headings and rates -------------------------------------------------------------------------


def yaw_ned_to_dock_heading(yaw_ned_rad: float, dock_azimuth_ned_rad: float) -> float:
    """Dock-frame heading ``psi = wrap(alpha - yaw_ned)`` (rad, counter-clockwise from +x)."""
    return wrap_angle(
        require_finite("dock_azimuth_ned_rad", dock_azimuth_ned_rad)
        - require_finite("yaw_ned_rad", yaw_ned_rad)
    )


def dock_heading_to_yaw_ned(psi_rad: float, dock_azimuth_ned_rad: float) -> float:
    """NED yaw ``wrap(alpha - psi)`` (rad, clockwise from north); inverse of the above."""
    return wrap_angle(
        require_finite("dock_azimuth_ned_rad", dock_azimuth_ned_rad) - require_finite("psi_rad", psi_rad)
    )


def yaw_rate_ned_to_dock(yaw_rate_ned_rad_s: float) -> float:
    """Dock-frame turn rate ``psi_dot = -yaw_rate_ned`` (rad/s)."""
    return -require_finite("yaw_rate_ned_rad_s", yaw_rate_ned_rad_s)


def dock_yaw_rate_to_ned(psi_dot_rad_s: float) -> float:
    """NED turn rate ``yaw_rate_ned = -psi_dot`` (rad/s, clockwise positive)."""
    return -require_finite("psi_dot_rad_s", psi_dot_rad_s)


# --- positions ----------------------------------------------------------------------------------


def ned_offset_to_dock_xy(
    d_north_m: float, d_east_m: float, dock_azimuth_ned_rad: float
) -> tuple[float, float]:
    """Dock-frame ``(x, y)`` of an NED offset ``(dn, de)`` from the pylon.

    ``x = dn cos(alpha) + de sin(alpha)``, ``y = dn sin(alpha) - de cos(alpha)``.
    """
    dn = require_finite("d_north_m", d_north_m)
    de = require_finite("d_east_m", d_east_m)
    a = require_finite("dock_azimuth_ned_rad", dock_azimuth_ned_rad)
    c, s = math.cos(a), math.sin(a)
    return dn * c + de * s, dn * s - de * c


def dock_xy_to_ned_offset(
    x_m: float, y_m: float, dock_azimuth_ned_rad: float
) -> tuple[float, float]:
    """NED offset ``(dn, de)`` from the pylon of a dock-frame point; the map is its own inverse."""
    x = require_finite("x_m", x_m)
    y = require_finite("y_m", y_m)
    a = require_finite("dock_azimuth_ned_rad", dock_azimuth_ned_rad)
    c, s = math.cos(a), math.sin(a)
    return x * c + y * s, x * s - y * c


def dock_xy_to_polar(x_m: float, y_m: float) -> tuple[float, float]:
    """``(rho, beta)`` of a vehicle at dock-frame ``p = (x, y) = -rho [cos beta, sin beta]``."""
    x = require_finite("x_m", x_m)
    y = require_finite("y_m", y_m)
    return math.hypot(x, y), math.atan2(-y, -x)


def polar_to_dock_xy(rho_m: float, beta_rad: float) -> tuple[float, float]:
    """Dock-frame ``(x, y) = -rho [cos beta, sin beta]``."""
    rho = require_finite("rho_m", rho_m)
    beta = require_finite("beta_rad", beta_rad)
    return -rho * math.cos(beta), -rho * math.sin(beta)


@dataclass(frozen=True, slots=True)
class DockPose:
    """Vehicle pose in the dock frame: range (m), line-of-sight angle and heading (rad, CCW)."""

    rho_m: float
    beta_rad: float
    psi_rad: float

    @property
    def bearing_left_rad(self) -> float:
        """What the camera measures: ``z1 = beta - psi`` (positive when the pylon is left)."""
        return wrap_angle(self.beta_rad - self.psi_rad)


def ned_to_dock_pose(
    vehicle_north_m: float,
    vehicle_east_m: float,
    yaw_ned_rad: float,
    pylon_north_m: float,
    pylon_east_m: float,
    dock_azimuth_ned_rad: float,
) -> DockPose:
    """The dock-frame pose of a vehicle (front-axle point) given in NED."""
    dn = require_finite("vehicle_north_m", vehicle_north_m) - require_finite("pylon_north_m", pylon_north_m)
    de = require_finite("vehicle_east_m", vehicle_east_m) - require_finite("pylon_east_m", pylon_east_m)
    x, y = ned_offset_to_dock_xy(dn, de, dock_azimuth_ned_rad)
    rho, beta = dock_xy_to_polar(x, y)
    return DockPose(rho, beta, yaw_ned_to_dock_heading(yaw_ned_rad, dock_azimuth_ned_rad))


def dock_pose_to_ned(
    pose: DockPose, pylon_north_m: float, pylon_east_m: float, dock_azimuth_ned_rad: float
) -> tuple[float, float, float]:
    """``(north_m, east_m, yaw_ned_rad)`` of a dock-frame pose; inverts :func:`ned_to_dock_pose`."""
    x, y = polar_to_dock_xy(pose.rho_m, pose.beta_rad)
    dn, de = dock_xy_to_ned_offset(x, y, dock_azimuth_ned_rad)
    return (
        require_finite("pylon_north_m", pylon_north_m) + dn,
        require_finite("pylon_east_m", pylon_east_m) + de,
        dock_heading_to_yaw_ned(pose.psi_rad, dock_azimuth_ned_rad),
    )


def azimuth_ned(
    from_north_m: float, from_east_m: float, to_north_m: float, to_east_m: float
) -> float:
    """NED azimuth (rad, clockwise from north) of the line from one point to another."""
    return math.atan2(
        require_finite("to_east_m", to_east_m) - require_finite("from_east_m", from_east_m),
        require_finite("to_north_m", to_north_m) - require_finite("from_north_m", from_north_m),
    )


def bearing_left_from_ned(
    cam_north_m: float,
    cam_east_m: float,
    yaw_ned_rad: float,
    pylon_north_m: float,
    pylon_east_m: float,
) -> float:
    """Camera bearing of the pylon from NED truth: ``wrap(yaw_ned - azimuth)``, positive = left."""
    az = azimuth_ned(cam_north_m, cam_east_m, pylon_north_m, pylon_east_m)
    return wrap_angle(require_finite("yaw_ned_rad", yaw_ned_rad) - az)


def line_of_sight_azimuth_ned(yaw_ned_rad: float, bearing_left_rad: float) -> float:
    """NED azimuth of the line of sight to the pylon: ``wrap(yaw_ned - bearing_left)``.

    Taken at acquisition, this is the dock axis ``alpha`` the runtime uses when the config does not
    fix one (docs/ardupilot.md: the line of sight, not the start heading).
    """
    return wrap_angle(
        require_finite("yaw_ned_rad", yaw_ned_rad) - require_finite("bearing_left_rad", bearing_left_rad)
    )


# --- steering and speed -------------------------------------------------------------------------


def _positive(name: str, value: float) -> float:
    v = require_finite(name, value)
    if v <= 0.0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return v


def yaw_rate_from_steering(
    delta_rad: float, speed_m_s: float, wheelbase_m: float = DEFAULT_WHEELBASE_M
) -> float:
    """NED turn rate ``+(V / l_a) tan(delta)`` (rad/s, clockwise positive) of a steering angle."""
    delta = require_finite("delta_rad", delta_rad)
    if abs(delta) >= math.pi / 2:
        raise ValueError(f"delta_rad must be inside (-pi/2, pi/2), got {delta_rad!r}")
    return require_finite("speed_m_s", speed_m_s) / _positive("wheelbase_m", wheelbase_m) * math.tan(delta)


def steering_from_yaw_rate(
    yaw_rate_ned_rad_s: float, speed_m_s: float, wheelbase_m: float = DEFAULT_WHEELBASE_M
) -> float:
    """Steering angle ``atan(yaw_rate_ned l_a / V)`` (rad) that gives a NED turn rate at speed V.

    Raises ValueError when ``|V|`` is below :data:`MIN_SPEED_FOR_STEERING_M_S`: a car-like vehicle
    at rest has no turn rate to invert.
    """
    v = require_finite("speed_m_s", speed_m_s)
    if abs(v) < MIN_SPEED_FOR_STEERING_M_S:
        raise ValueError(f"speed_m_s too small to infer a steering angle: {speed_m_s!r}")
    r = require_finite("yaw_rate_ned_rad_s", yaw_rate_ned_rad_s)
    return math.atan(r * _positive("wheelbase_m", wheelbase_m) / v)


def thrust_from_speed(speed_m_s: float, wp_speed_m_s: float) -> float:
    """SET_ATTITUDE_TARGET thrust ``speed / WP_SPEED`` clamped to [-1, 1]."""
    t = require_finite("speed_m_s", speed_m_s) / _positive("wp_speed_m_s", wp_speed_m_s)
    return min(1.0, max(-1.0, t))


def speed_from_thrust(thrust: float, wp_speed_m_s: float) -> float:
    """Target speed (m/s) ArduPilot Rover makes of a thrust: ``clamp(thrust, -1, 1) * WP_SPEED``."""
    t = min(1.0, max(-1.0, require_finite("thrust", thrust)))
    return t * _positive("wp_speed_m_s", wp_speed_m_s)
