"""The simulated truth: a rear-steered rover in Cartesian dock-frame coordinates.

Written independently of :mod:`lqd_hil.model` (which is polar) so that a sign or frame error in the
model cannot cancel against the simulator. Dock at the origin, +x the docking direction, angles
counter-clockwise; the reference point is the front axle (where the camera is)::

    X_dot = V cos(theta),  Y_dot = V sin(theta),  theta_dot = -(V / l_a) tan(delta),
    V_dot = (V_c - V) / T_v

integrated with RK4 on sub-steps, the input held over the control period, plus process noise of
spectral density ``q`` on [X, Y, theta, V] (Q_e of Table 1: its range and bearing entries become
position noise here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lqd_hil.model import wrap_angle
from lqd_hil.observation import Observation
from lqd_hil.vision.pylon_geometry import apparent_height_px, range_from_height_px


@dataclass(frozen=True, slots=True)
class TruePose:
    """X, Y (m), heading theta (rad, CCW from the dock axis), speed (m/s), time (s)."""

    x_m: float
    y_m: float
    theta_rad: float
    speed_m_s: float
    t_s: float = 0.0

    @property
    def range_m(self) -> float:
        return math.hypot(self.x_m, self.y_m)

    @property
    def bearing_rad(self) -> float:
        """Line-of-sight angle beta from the vehicle to the dock (the paper's beta)."""
        return math.atan2(-self.y_m, -self.x_m)

    def polar(self) -> np.ndarray:
        """The paper's state [rho, beta, psi, V] of this pose (psi unwrapped as integrated)."""
        return np.array([self.range_m, self.bearing_rad, self.theta_rad, self.speed_m_s])


@dataclass(frozen=True, slots=True)
class Rover:
    """Rover kinematics: wheelbase (m), speed time constant (s), max steering (rad)."""

    wheelbase_m: float
    speed_time_constant_s: float
    max_steer_rad: float

    def step(
        self,
        pose: TruePose,
        delta_rad: float,
        speed_cmd_m_s: float,
        dt_s: float,
        q: np.ndarray,
        rng: np.random.Generator,
        substeps: int = 5,
    ) -> TruePose:
        """Advance by ``dt_s`` with the input held; the steering is clipped to the rover's limit.

        Classical RK4 on ``substeps`` sub-steps of the module's equations, in scalars (the
        derivative depends on theta and V only, so X and Y need no intermediate values), then
        process noise ``N(0, q dt)`` on [X, Y, theta, V]: ``q`` (4,) the spectral densities.
        """
        delta = min(max(delta_rad, -self.max_steer_rad), self.max_steer_rad)
        tan_d = math.tan(delta)
        l_a, t_v, v_c = self.wheelbase_m, self.speed_time_constant_s, speed_cmd_m_s
        x, y, th, v = pose.x_m, pose.y_m, pose.theta_rad, pose.speed_m_s
        h = dt_s / substeps
        hh = 0.5 * h
        h6 = h / 6.0
        for _ in range(substeps):
            k1x, k1y, k1t, k1v = v * math.cos(th), v * math.sin(th), -v / l_a * tan_d, (v_c - v) / t_v
            t2, v2 = th + hh * k1t, v + hh * k1v
            k2x, k2y, k2t, k2v = v2 * math.cos(t2), v2 * math.sin(t2), -v2 / l_a * tan_d, (v_c - v2) / t_v
            t3, v3 = th + hh * k2t, v + hh * k2v
            k3x, k3y, k3t, k3v = v3 * math.cos(t3), v3 * math.sin(t3), -v3 / l_a * tan_d, (v_c - v3) / t_v
            t4, v4 = th + h * k3t, v + h * k3v
            k4x, k4y, k4t, k4v = v4 * math.cos(t4), v4 * math.sin(t4), -v4 / l_a * tan_d, (v_c - v4) / t_v
            x = x + h6 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
            y = y + h6 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
            th = th + h6 * (k1t + 2.0 * k2t + 2.0 * k3t + k4t)
            v = v + h6 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
        nx, ny, nt, nv = (rng.standard_normal(4) * np.sqrt(q * dt_s)).tolist()
        return TruePose(x + nx, y + ny, th + nt, v + nv, pose.t_s + dt_s)


@dataclass(frozen=True, slots=True)
class Sensors:
    """Camera (bearing of the dock relative to the heading, only inside the half-view angle),
    compass and speed sensor with Gaussian noise of the given standard deviations."""

    half_view_rad: float
    camera_sd_rad: float
    compass_sd_rad: float
    speed_sd_m_s: float

    def measure(self, pose: TruePose, rng: np.random.Generator) -> tuple[float | None, float, float]:
        rel = wrap_angle(pose.bearing_rad - pose.theta_rad)
        noise = rng.standard_normal(3)
        cam = rel + self.camera_sd_rad * noise[0] if abs(rel) < self.half_view_rad else None
        compass = wrap_angle(pose.theta_rad + self.compass_sd_rad * noise[1])
        return cam, compass, pose.speed_m_s + self.speed_sd_m_s * noise[2]


@dataclass(frozen=True, slots=True)
class SizeRangeSensor:
    """The pylon detector's range from apparent height (``estimator.size_range``), simulated.

    A pinhole camera (``fx``, ``fy``, ``cx``, ``cy``, ``width_px`` x ``height_px``, horizontal,
    ``camera_height_m`` above the ground) sees an upright cone of ``true_height_m`` with a base
    of ``base_radius_m``. For the axis at range rho and bearing b (depth ``Z = rho cos b``), the tip
    is imaged at ``v_top = cy - fy (H - h_cam) / Z`` and the base's nearest point (depth
    ``Z - R``) at ``v_bot = cy + fy h_cam / (Z - R)``; the apparent height ``v_bot - v_top``
    gets a relative error (segmentation: shading, the tip's few pixels) of sd ``relative_sd``
    and a pixel error (edge threshold, row quantisation) of sd ``pixel_sd_px``, so the range
    error grows with range. The range is then inverted from that height with the detector's own
    :func:`~lqd_hil.vision.pylon_geometry.range_from_height_px` (base seen from above included;
    a wrong ``assumed_height_m`` is the pylon-height error).

    No reading (None) when the silhouette touches the image border: with the default camera
    (640x480, 60 deg) at 0.20 m and the 0.46 m cone the tip leaves the top row and the base the
    bottom row below about 0.60 m, and the base touches a side when the bearing plus its angular
    half-width reaches the half-view angle.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width_px: int
    height_px: int
    camera_height_m: float
    true_height_m: float
    base_radius_m: float
    assumed_height_m: float
    relative_sd: float = 0.03
    pixel_sd_px: float = 1.0

    @classmethod
    def default_camera(
        cls, assumed_height_m: float, base_radius_m: float, height_error: float = 0.0,
        camera_height_m: float = 0.20,
    ) -> SizeRangeSensor:
        """The default 640x480, 60 deg camera; ``height_error`` is the relative error of the
        assumed (configured) pylon height: assumed = true * (1 + height_error)."""
        if not (math.isfinite(height_error) and -0.9 < height_error < 9.0):
            raise ValueError(f"pylon height error must be in (-0.9, 9), got {height_error!r}")
        f = 320.0 / math.tan(math.radians(30.0))
        return cls(f, f, 319.5, 239.5, 640, 480, camera_height_m,
                   assumed_height_m / (1.0 + height_error), base_radius_m, assumed_height_m)

    def silhouette_rows(self, range_m: float, bearing_rad: float) -> tuple[float, float] | None:
        """(v_top, v_bot) of the cone, or None when it touches the image border."""
        if abs(bearing_rad) >= math.pi / 2 or range_m <= self.base_radius_m:
            return None
        half = math.asin(self.base_radius_m / range_m)
        if abs(bearing_rad) + half >= math.pi / 2:
            return None
        u_left = self.cx - self.fx * math.tan(bearing_rad + half)
        u_right = self.cx - self.fx * math.tan(bearing_rad - half)
        if u_left <= 0.5 or u_right >= self.width_px - 1.5:
            return None
        depth = range_m * math.cos(bearing_rad)
        if depth - self.base_radius_m <= 0.0:
            return None
        v_top = self.cy - self.fy * (self.true_height_m - self.camera_height_m) / depth
        v_bot = v_top + apparent_height_px(range_m, bearing_rad, self.fy, self.true_height_m,
                                           self.base_radius_m, self.camera_height_m)
        if v_top <= 0.5 or v_bot >= self.height_px - 1.5:
            return None
        return v_top, v_bot

    def measure(self, pose: TruePose, rng: np.random.Generator) -> float | None:
        """The size-based range of ``pose``'s view of the pylon (m), None at the border."""
        rel = wrap_angle(pose.bearing_rad - pose.theta_rad)
        noise = rng.standard_normal(2)
        rows = self.silhouette_rows(pose.range_m, rel)
        if rows is None:
            return None
        height = (rows[1] - rows[0]) * (1.0 + self.relative_sd * noise[0]) + self.pixel_sd_px * noise[1]
        if height < 1.0:
            return None
        return range_from_height_px(height, rel, self.fy, self.assumed_height_m, self.base_radius_m,
                                    self.camera_height_m)


@dataclass(frozen=True, slots=True)
class Imperfections:
    """How a real rover's sensors differ from the ideal ones of :class:`Sensors` (docs/estimation.md
    gives the figures measured on ArduPilot Rover).

    ``crab_rad``: direction of travel minus body heading (wheel crab, camera mounted off the
    direction of travel; the camera and the compass look along the body); ``gyro_bias_rad_s``:
    measured minus true yaw rate (counter-clockwise); ``latency_s``: exposure-to-tick age of the
    newest frame; ``frame_hz``: new frames per second (0: one every tick); ``speed_scale``:
    measured over true ground speed. ``gyro_sd_rad_s`` and ``track_offset_sd_rad`` are the white noise of
    the yaw rate and of the travel offset measured from the autopilot's positions (given above
    ``course_min_speed_m_s``; ``track_offset_sd_rad = 0`` gives none at all).
    """

    crab_rad: float = 0.0
    gyro_bias_rad_s: float = 0.0
    latency_s: float = 0.0
    frame_hz: float = 0.0
    speed_scale: float = 1.0
    gyro_sd_rad_s: float = math.radians(0.2)
    track_offset_sd_rad: float = math.radians(1.5)
    course_min_speed_m_s: float = 0.1

    @classmethod
    def realism(cls) -> Imperfections:
        """The figures measured on a real ArduPilot Rover SITL (crab 1.6 deg, gyro bias
        -0.19 deg/s, 150 ms frame latency at 12 frames/s, ground speed 5.4 % low)."""
        return cls(crab_rad=math.radians(1.6), gyro_bias_rad_s=math.radians(-0.19), latency_s=0.15,
                   frame_hz=12.0, speed_scale=0.946)


class Observer:
    """The simulated sensors of one run as the runtime sees them: the paper's camera, compass and
    speed (:class:`Sensors`, same noise stream as before), plus a gyro, a course and the
    :class:`Imperfections`. Keeps the pose history the frame latency needs. ``aux_rng`` draws
    the gyro and course noise (its own stream, so the paper's noise is the same with and without
    them)."""

    def __init__(self, sensors: Sensors, imperfect: Imperfections, dt_s: float,
                 aux_rng: np.random.Generator) -> None:
        self.sensors = sensors
        self.imp = imperfect
        self.dt_s = dt_s
        self.rng = aux_rng
        self._history: list[tuple[TruePose, float]] = []  # (pose, measured body heading)
        self._next_frame_s = 0.0
        self._prev: TruePose | None = None

    def body_heading(self, pose: TruePose) -> float:
        return pose.theta_rad - self.imp.crab_rad

    def observe(self, pose: TruePose, rng: np.random.Generator) -> tuple[Observation, float | None, bool]:
        """The observation at ``pose.t_s`` (the camera from the pose ``latency_s`` earlier), the
        true relative bearing of the frame's pose (for a size-range sensor; None: no new frame),
        and whether the frame's bearing is in view."""
        imp = self.imp
        body = TruePose(pose.x_m, pose.y_m, self.body_heading(pose), pose.speed_m_s, pose.t_s)
        cam, compass, speed = self.sensors.measure(body, rng)
        self._history.append((pose, compass))
        keep = round(max(imp.latency_s, 0.0) / self.dt_s) + 2
        if len(self._history) > keep:
            del self._history[: len(self._history) - keep]
        aux = self.rng.standard_normal(2)
        # camera: a new frame this tick?
        new_frame = imp.frame_hz <= 0.0 or pose.t_s + 1e-9 >= self._next_frame_s
        bearing = bearing_t = heading_at = None
        frame_pose: TruePose | None = None
        if new_frame:
            if imp.frame_hz > 0.0:
                self._next_frame_s = max(self._next_frame_s + 1.0 / imp.frame_hz, pose.t_s)
            lag_ticks = min(round(imp.latency_s / self.dt_s), len(self._history) - 1)
            old_pose, old_compass = self._history[-1 - lag_ticks]
            if lag_ticks == 0:
                bearing = cam
            else:
                old_body = TruePose(old_pose.x_m, old_pose.y_m, self.body_heading(old_pose),
                                    old_pose.speed_m_s, old_pose.t_s)
                rel = wrap_angle(old_body.bearing_rad - old_body.theta_rad)
                # the camera noise of this tick's draw, applied to the old geometry
                noise = 0.0 if cam is None else cam - wrap_angle(body.bearing_rad - body.theta_rad)
                bearing = rel + noise if abs(rel) < self.sensors.half_view_rad else None
            bearing_t = old_pose.t_s
            heading_at = old_compass
            frame_pose = old_pose
        yaw_rate = None
        if self._prev is not None:
            true_rate = (pose.theta_rad - self._prev.theta_rad) / self.dt_s
            yaw_rate = true_rate + imp.gyro_bias_rad_s + imp.gyro_sd_rad_s * aux[0]
        self._prev = pose
        course = None
        if imp.track_offset_sd_rad > 0.0 and pose.speed_m_s >= imp.course_min_speed_m_s:
            course = imp.crab_rad + imp.track_offset_sd_rad * aux[1]
        obs = Observation(
            t_s=pose.t_s, bearing_rad=bearing, bearing_t_s=bearing_t if bearing is not None else None,
            heading_rad=compass, heading_at_bearing_rad=heading_at if bearing is not None else None,
            yaw_rate_rad_s=yaw_rate, speed_m_s=speed * imp.speed_scale, track_offset_rad=course,
            target_seen=bearing is not None,
        )
        rel_frame = None
        if frame_pose is not None:
            rel_frame = wrap_angle(frame_pose.bearing_rad - self.body_heading(frame_pose))
        return obs, rel_frame, bearing is not None
