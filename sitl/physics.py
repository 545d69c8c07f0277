"""Vehicle physics of the emulated rover: pure, steppable, seeded.

World frame: local NED at home; ``north_m``, ``east_m``; ``yaw_ned_rad`` clockwise from north.
The reference point is the FRONT AXLE centre (where the camera sits); the rear wheels steer.

    d(north)/dt = V cos(yaw + crab),  d(east)/dt = V sin(yaw + crab)
    d(yaw)/dt   = (V / l_a) tan(delta)            (delta > 0 turns clockwise = right)
    dV/dt       = (V_drive - V) / T_v,            V_drive = drive_full_speed * throttle
    delta       : servo, first-order lag tau_s towards clip(full_scale * steering, +-delta_max),
                  slew-rate limited

(in the dock frame's counter-clockwise convention: psi_dot = -V tan(delta) / l_a.)

``crab`` is the angle from the body heading (what the compass, ATTITUDE and the camera axis
follow) to the direction of travel, clockwise positive like yaw (0 by default; a real rover's
wheel alignment, camera mounting and the autopilot's yaw error all look like this).

Process noise: a yaw random walk proportional to distance travelled and a speed random walk
while driving. Sensors: compass (noise + bias), gyro (bias, delay and noise; the delay is applied by
the caller, which keeps the history, see ``sense``), ground speed (first-order lag of
the estimate, noise, scale factor).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np


class PhysicsConfigError(ValueError):
    """A vehicle or sensor setting is out of its physical range."""


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi).

    The emulator's one angle wrap; every module of :mod:`sitl` calls this one. The runtime has its
    own (``lqd_hil.model.wrap_angle``) and the two stay apart on purpose: the emulator stands in for
    the autopilot's firmware, written independently of the runtime, so it never imports it.
    """
    w = (angle_rad + math.pi) % (2.0 * math.pi) - math.pi
    return w - 2.0 * math.pi if w >= math.pi else w  # (tiny negative) % 2pi can round up to 2pi


def all_finite(*values: float) -> bool:
    """True when every value is a finite number: the emulator's one finiteness check (its own,
    like :func:`wrap_pi`, not the runtime's)."""
    return all(math.isfinite(v) for v in values)


@dataclass(frozen=True, slots=True)
class RoverModel:
    """Vehicle, drive and sensor model. Defaults: the project's rover (docs/frames.md)."""

    wheelbase_m: float = 0.335
    max_steer_rad: float = math.radians(16.0)
    #: wheel angle the steering servo would reach at full output (+-1) if the linkage did not
    #: stop it at max_steer_rad: the servo throw is larger than the wheels' travel, so small
    #: outputs turn harder than "output * max_steer" (see docs/sitl.md, calibration)
    steer_full_scale_rad: float = math.radians(60.0)
    steer_tau_s: float = 0.10
    steer_slew_rad_s: float = math.radians(180.0)
    speed_tau_s: float = 0.2
    #: speed the drive delivers at full throttle (the FF mismatch of ArduPilot's defaults
    #: against this drive is what makes a 0.3 m/s command overshoot to ~0.6 m/s)
    drive_full_speed_m_s: float = 12.0
    #: throttle magnitude the drive needs before the wheels turn (static friction)
    drive_deadband: float = 0.03
    #: yaw random walk, rad per sqrt(metre travelled)
    yaw_noise_rad_sqrt_m: float = 0.002
    #: speed random walk while driving, m/s per sqrt(s)
    speed_noise_m_s_sqrt_s: float = 0.002
    compass_noise_rad: float = math.radians(0.3)
    compass_bias_rad: float = 0.0
    gyro_noise_rad_s: float = 0.002
    speed_sensor_noise_m_s: float = 0.005
    speed_sensor_scale: float = 1.0
    #: lag of the autopilot's ground-speed estimate (GPS/EKF velocity), first order
    speed_est_lag_s: float = 0.2
    #: direction of travel minus body heading, rad, clockwise positive (see the module doc)
    crab_rad: float = 0.0
    #: constant error of the gyro's yaw rate (reported = true + bias), rad/s
    gyro_bias_rad_s: float = 0.0
    #: the gyro reports the yaw rate of this long ago, s (kept by the caller, see ``sense``)
    gyro_delay_s: float = 0.0
    #: a throttle against the motion brakes to a standstill and holds there: driving the other
    #: way needs the throttle back through neutral first (a car ESC's brake; without it the
    #: drive reverses through zero, which a real ArduPilot Rover SITL does not do on a stop)
    esc_brake: bool = False

    def __post_init__(self) -> None:
        positive = ("wheelbase_m", "max_steer_rad", "steer_full_scale_rad", "speed_tau_s",
                    "drive_full_speed_m_s", "steer_slew_rad_s", "speed_sensor_scale")
        for name in positive:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise PhysicsConfigError(f"{name} must be a positive finite number, got {v}")
        nonneg = ("steer_tau_s", "yaw_noise_rad_sqrt_m", "speed_noise_m_s_sqrt_s",
                  "compass_noise_rad", "gyro_noise_rad_s", "speed_sensor_noise_m_s",
                  "speed_est_lag_s", "gyro_delay_s")
        for name in nonneg:
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise PhysicsConfigError(f"{name} must be >= 0 and finite, got {v}")
        if not (math.isfinite(self.drive_deadband) and 0.0 <= self.drive_deadband < 0.5):
            raise PhysicsConfigError(
                f"drive_deadband must be in [0, 0.5), got {self.drive_deadband}")
        if self.max_steer_rad >= math.radians(60):
            raise PhysicsConfigError("max_steer_rad must be below 60 deg")
        if not math.isfinite(self.compass_bias_rad):
            raise PhysicsConfigError("compass_bias_rad must be finite")
        if not (math.isfinite(self.crab_rad) and abs(self.crab_rad) <= math.radians(30)):
            raise PhysicsConfigError(f"crab_rad must be within +-30 deg, got {self.crab_rad}")
        if not (math.isfinite(self.gyro_bias_rad_s)
                and abs(self.gyro_bias_rad_s) <= math.radians(10)):
            raise PhysicsConfigError(
                f"gyro_bias_rad_s must be within +-10 deg/s, got {self.gyro_bias_rad_s}")


@dataclass(frozen=True, slots=True)
class VehicleState:
    """True state at time ``t_s``."""

    t_s: float = 0.0
    north_m: float = 0.0
    east_m: float = 0.0
    yaw_ned_rad: float = 0.0
    speed_m_s: float = 0.0
    steer_rad: float = 0.0
    yaw_rate_ned_rad_s: float = 0.0
    odometer_m: float = 0.0
    #: signed distance travelled (negative when reversing)
    distance_m: float = 0.0
    #: the autopilot's (lagged) ground-speed estimate, before sensor noise
    speed_est_m_s: float = 0.0
    #: with ``RoverModel.esc_brake``: the sign of the throttle that is braking, 0 when none
    brake_sign: int = 0


@dataclass(frozen=True, slots=True)
class SensorReading:
    """What the autopilot's sensors report."""

    yaw_ned_rad: float
    yaw_rate_ned_rad_s: float
    speed_m_s: float


def step(state: VehicleState, cfg: RoverModel, steering: float, throttle: float, dt_s: float,
         rng: np.random.Generator) -> VehicleState:
    """Advance the true state by ``dt_s`` under normalised ``steering`` and ``throttle`` (-1..1).

    Non-finite inputs count as zero (a motor driver ignores garbage, it does not explode).
    """
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise PhysicsConfigError(f"dt_s must be positive, got {dt_s}")
    steering = min(1.0, max(-1.0, steering)) if math.isfinite(steering) else 0.0
    throttle = min(1.0, max(-1.0, throttle)) if math.isfinite(throttle) else 0.0

    # steering servo: first-order lag, then slew-rate limit
    target = min(cfg.max_steer_rad, max(-cfg.max_steer_rad, steering * cfg.steer_full_scale_rad))
    alpha = 1.0 - math.exp(-dt_s / cfg.steer_tau_s) if cfg.steer_tau_s > 0 else 1.0
    d_steer = alpha * (target - state.steer_rad)
    max_d = cfg.steer_slew_rad_s * dt_s
    steer = state.steer_rad + min(max_d, max(-max_d, d_steer))

    # drive: first-order towards the speed the drive delivers
    mag = max(0.0, abs(throttle) - cfg.drive_deadband) / (1.0 - cfg.drive_deadband)
    v_drive = math.copysign(mag, throttle) * cfg.drive_full_speed_m_s if mag > 0 else 0.0
    beta = 1.0 - math.exp(-dt_s / cfg.speed_tau_s)
    v = state.speed_m_s + beta * (v_drive - state.speed_m_s)
    if v_drive != 0.0 and cfg.speed_noise_m_s_sqrt_s > 0:
        v += cfg.speed_noise_m_s_sqrt_s * math.sqrt(dt_s) * float(rng.standard_normal())
    brake = _brake_sign(state, cfg, v_drive)
    if brake != 0 and (state.speed_m_s == 0.0 or (v > 0.0) != (state.speed_m_s > 0.0)):
        v = 0.0  # braked to a standstill: held there while the brake is on
    if v_drive == 0.0 and abs(v) < 1e-4:
        v = 0.0

    v_mid = 0.5 * (v + state.speed_m_s)
    yaw_rate = v_mid / cfg.wheelbase_m * math.tan(steer)
    d_yaw = yaw_rate * dt_s
    ds = v_mid * dt_s
    if cfg.yaw_noise_rad_sqrt_m > 0 and ds != 0.0:
        d_yaw += cfg.yaw_noise_rad_sqrt_m * math.sqrt(abs(ds)) * float(rng.standard_normal())
    course_mid = state.yaw_ned_rad + 0.5 * d_yaw + cfg.crab_rad
    if cfg.speed_est_lag_s > 0:
        v_est = state.speed_est_m_s + (1.0 - math.exp(-dt_s / cfg.speed_est_lag_s)) * (
            v - state.speed_est_m_s)
    else:
        v_est = v
    return VehicleState(
        t_s=state.t_s + dt_s,
        north_m=state.north_m + ds * math.cos(course_mid),
        east_m=state.east_m + ds * math.sin(course_mid),
        yaw_ned_rad=wrap_pi(state.yaw_ned_rad + d_yaw),
        speed_m_s=v,
        steer_rad=steer,
        yaw_rate_ned_rad_s=d_yaw / dt_s,
        odometer_m=state.odometer_m + abs(ds),
        distance_m=state.distance_m + ds,
        speed_est_m_s=v_est,
        brake_sign=brake,
    )


#: the ESC brakes only a vehicle moving faster than this (m/s): not against speed noise at rest
BRAKE_MIN_SPEED_M_S = 0.01


def _brake_sign(state: VehicleState, cfg: RoverModel, v_drive: float) -> int:
    """The ESC's brake (``RoverModel.esc_brake``): on when the throttle opposes the motion, off
    once the throttle leaves that direction (neutral or the other way). 0: no brake."""
    if not cfg.esc_brake:
        return 0
    s = (v_drive > 0.0) - (v_drive < 0.0)
    brake = state.brake_sign if s == state.brake_sign else 0
    v = state.speed_m_s
    moving = (v > BRAKE_MIN_SPEED_M_S) - (v < -BRAKE_MIN_SPEED_M_S)
    if brake == 0 and s != 0 and moving != 0 and s != moving:
        brake = s
    return brake


def course_rad(state: VehicleState, cfg: RoverModel) -> float:
    """Direction of travel (NED, clockwise from north): the body heading plus the crab angle."""
    return wrap_pi(state.yaw_ned_rad + cfg.crab_rad)


def sense(state: VehicleState, cfg: RoverModel, rng: np.random.Generator,
          true_yaw_rate_rad_s: float | None = None) -> SensorReading:
    """Noisy compass, gyro and ground-speed readings of ``state``.

    ``true_yaw_rate_rad_s``: the true yaw rate the gyro sees (the one ``cfg.gyro_delay_s`` ago,
    from the caller's history); default ``state``'s own. The gyro adds ``gyro_bias_rad_s``."""
    yaw = state.yaw_ned_rad + cfg.compass_bias_rad
    if cfg.compass_noise_rad > 0:
        yaw += cfg.compass_noise_rad * float(rng.standard_normal())
    rate = state.yaw_rate_ned_rad_s if true_yaw_rate_rad_s is None else true_yaw_rate_rad_s
    rate += cfg.gyro_bias_rad_s
    if cfg.gyro_noise_rad_s > 0:
        rate += cfg.gyro_noise_rad_s * float(rng.standard_normal())
    speed = state.speed_est_m_s * cfg.speed_sensor_scale
    if cfg.speed_sensor_noise_m_s > 0 and state.speed_est_m_s != 0.0:
        speed += cfg.speed_sensor_noise_m_s * float(rng.standard_normal())
    return SensorReading(yaw_ned_rad=wrap_pi(yaw), yaw_rate_ned_rad_s=rate, speed_m_s=speed)


def noiseless(cfg: RoverModel) -> RoverModel:
    """The same vehicle without process or sensor noise (for unit tests of the dynamics)."""
    return replace(cfg, yaw_noise_rad_sqrt_m=0.0, speed_noise_m_s_sqrt_s=0.0,
                   compass_noise_rad=0.0, gyro_noise_rad_s=0.0, speed_sensor_noise_m_s=0.0)
