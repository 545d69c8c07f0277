"""Autopilot logic of the emulated ArduPilot Rover: modes, arming, GUIDED, failsafe, controllers.

Written from ArduPilot Rover's documented behaviour and the structure of its code:

- ``Pid`` follows AC_PID.update_all: target filter (FLTT), error filter (FLTE), derivative filter
  (FLTD), integrator that only unwinds while the output is limited, feed-forward on the target.
- ``AttitudeControl`` follows AR_AttitudeControl: ``steering_out_rate`` (turn-acceleration limit
  ATC_STR_ACC_MAX, rate limit ATC_STR_RAT_MAX, PID on the measured earth-frame yaw rate + FF),
  ``steering_out_heading`` (ATC_STR_ANG_P), ``throttle_out_speed`` (acceleration limit, base
  throttle ``desired_speed * CRUISE_THROTTLE / CRUISE_SPEED`` + speed PID, no reverse output
  unless ATC_BRAKE) and ``throttle_out_stop``.
- ``Motors`` follows AP_MotorsUGV.output_regular for a steering vehicle: throttle slew limit
  (MOT_SLEWRATE), throttle limit (MOT_THR_MAX), steering scaled down above MOT_SPD_SCA_BASE.
- ``Autopilot`` holds the vehicle-level behaviour: mode numbers, mode entry that needs a position
  estimate, arming refused during the boot delay (``BootConfig``: either the short
  "PreArm: AHRS: waiting for home", or the sequence a real Rover SITL shows while its EKF3
  starts), GUIDED submodes and their
  3 s timeout ("target not received last 3secs, stopping"), and the GCS failsafe (FS_GCS_ENABLE,
  FS_GCS_TIMEOUT, then FS_TIMEOUT, FS_ACTION; only heartbeats from MAV_GCS_SYSID count), and
  DOCK fed by LANDING_TARGET (:mod:`sitl.dock`).

Everything here is pure: time enters as arguments; no clocks, no I/O. Messages to the GCS are
queued in ``Autopilot.events``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

from .dock import DockMode, LandingTarget, PrecLand
from .params import ParamStore
from .physics import SensorReading, wrap_pi

# MAV_RESULT
RESULT_ACCEPTED = 0
RESULT_TEMPORARILY_REJECTED = 1
RESULT_DENIED = 2
RESULT_UNSUPPORTED = 3
RESULT_FAILED = 4

# MAV_SEVERITY
SEVERITY_CRITICAL = 2
SEVERITY_WARNING = 4
SEVERITY_NOTICE = 5
SEVERITY_INFO = 6

ARM_FORCE_MAGIC = 21196.0
GUIDED_TIMEOUT_S = 3.0  # fixed on Rover 4.6/4.7 (no GUID_TIMEOUT parameter)
PREARM_TEXT = "PreArm: AHRS: waiting for home"
#: what ArduPilot Rover 4.7 SITL says to an arming request while its EKF3 starts
ARM_GYROS_TEXT = "Arm: Gyros inconsistent"
ARM_AHRS_TEXT = "Arm: AHRS: not using configured AHRS type"
EKF_ORIGIN_TEXT = "EKF3 IMU0 origin set"
AHRS_ACTIVE_TEXT = "AHRS: EKF3 active"
PREARM_STYLES = ("home", "ekf3")


class Mode(IntEnum):
    """ArduPilot Rover mode numbers (heartbeat custom_mode)."""

    MANUAL = 0
    ACRO = 1
    STEERING = 3
    HOLD = 4
    LOITER = 5
    FOLLOW = 6
    SIMPLE = 7
    DOCK = 8
    CIRCLE = 9
    AUTO = 10
    RTL = 11
    SMART_RTL = 12
    GUIDED = 15
    INITIALISING = 16


REQUIRES_POSITION = frozenset({Mode.LOITER, Mode.FOLLOW, Mode.SIMPLE, Mode.DOCK, Mode.CIRCLE,
                               Mode.AUTO, Mode.RTL, Mode.SMART_RTL, Mode.GUIDED})
#: modes that would steer from an RC pilot; with no RC input they output nothing
PILOT_MODES = frozenset({Mode.MANUAL, Mode.ACRO, Mode.STEERING})


class GuidedSub(IntEnum):
    STOP = 0
    WP = 1
    HEADING_AND_SPEED = 2
    TURN_RATE_AND_SPEED = 3


@dataclass(frozen=True, slots=True)
class AutopilotEvent:
    """Something the autopilot tells the GCS or the run record."""

    t_s: float
    kind: str  # "statustext" | "mode" | "arm" | "failsafe"
    text: str
    severity: int = SEVERITY_INFO
    data: dict[str, float | int | str | bool] = field(default_factory=dict)


def _lowpass_alpha(dt: float, cutoff_hz: float) -> float:
    if cutoff_hz <= 0 or dt <= 0:
        return 1.0
    rc = 1.0 / (2.0 * math.pi * cutoff_hz)
    return dt / (dt + rc)


class Pid:
    """AC_PID with gains read from the parameter store under ``prefix`` (e.g. ATC_STR_RAT_)."""

    __slots__ = ("_params", "_prefix", "_reset", "derivative", "error", "integrator", "target")

    def __init__(self, params: ParamStore, prefix: str) -> None:
        self._params = params
        self._prefix = prefix
        self.target = 0.0
        self.error = 0.0
        self.derivative = 0.0
        self.integrator = 0.0
        self._reset = True

    def _p(self, name: str) -> float:
        return self._params[self._prefix + name]

    def reset_filter(self) -> None:
        self._reset = True

    def reset_i(self) -> None:
        self.integrator = 0.0

    def update_all(self, target: float, measurement: float, dt: float, limit: bool) -> float:
        """P + I + D output (FF not included, see ``ff``)."""
        if not (math.isfinite(target) and math.isfinite(measurement)):
            return 0.0
        if self._reset:
            self._reset = False
            self.target = target
            self.error = target - measurement
            self.derivative = 0.0
        else:
            error_last = self.error
            self.target += _lowpass_alpha(dt, self._p("FLTT")) * (target - self.target)
            self.error += _lowpass_alpha(dt, self._p("FLTE")) * (
                (self.target - measurement) - self.error)
            if dt > 0:
                d = (self.error - error_last) / dt
                self.derivative += _lowpass_alpha(dt, self._p("FLTD")) * (d - self.derivative)
        ki = self._p("I")
        if ki != 0.0 and dt > 0:
            unwinding = (self.integrator > 0 > self.error) or (self.integrator < 0 < self.error)
            if not limit or unwinding:
                imax = self._p("IMAX")
                self.integrator = min(imax, max(-imax, self.integrator + self.error * ki * dt))
        else:
            self.integrator = 0.0
        return self.error * self._p("P") + self.integrator + self.derivative * self._p("D")

    def ff(self) -> float:
        return self.target * self._p("FF")


class AttitudeControl:
    """AR_AttitudeControl: steering-rate, heading and speed controllers."""

    ACTIVE_TIMEOUT_S = 0.1

    __slots__ = ("_desired_speed", "_desired_turn_rate", "_p", "_speed_last_t", "_steer_last_t",
                 "_stop_last_t", "_thr_limit_high", "_thr_limit_low", "speed_pid", "steer_pid")

    def __init__(self, params: ParamStore) -> None:
        self._p = params
        self.steer_pid = Pid(params, "ATC_STR_RAT_")
        self.speed_pid = Pid(params, "ATC_SPEED_")
        self._desired_turn_rate = 0.0
        self._desired_speed = 0.0
        self._steer_last_t = -math.inf
        self._speed_last_t = -math.inf
        self._stop_last_t = -math.inf
        self._thr_limit_low = False
        self._thr_limit_high = False

    @property
    def desired_speed_m_s(self) -> float:
        return self._desired_speed

    @property
    def desired_turn_rate_rad_s(self) -> float:
        return self._desired_turn_rate

    def steering_out_rate(self, desired_rate: float, limit_left: bool, limit_right: bool,
                          dt: float, t_s: float, yaw_rate_meas: float) -> float:
        dt = min(1.0, max(0.0, dt))
        if t_s - self._steer_last_t > self.ACTIVE_TIMEOUT_S:
            self.steer_pid.reset_filter()
            self.steer_pid.reset_i()
            self._desired_turn_rate = yaw_rate_meas
        self._steer_last_t = t_s
        acc_max = self._p["ATC_STR_ACC_MAX"]
        if acc_max > 0:
            change = math.radians(acc_max) * dt
            desired_rate = min(self._desired_turn_rate + change,
                               max(self._desired_turn_rate - change, desired_rate))
        self._desired_turn_rate = desired_rate
        rate_max = self._p["ATC_STR_RAT_MAX"]
        if rate_max > 0:
            r = math.radians(rate_max)
            self._desired_turn_rate = min(r, max(-r, self._desired_turn_rate))
        out = self.steer_pid.update_all(self._desired_turn_rate, yaw_rate_meas, dt,
                                        limit_left or limit_right)
        out += self.steer_pid.ff()
        return min(1.0, max(-1.0, out))

    def steering_out_heading(self, heading_rad: float, limit_left: bool, limit_right: bool,
                             dt: float, t_s: float, yaw_meas: float, yaw_rate_meas: float) -> float:
        err = wrap_pi(heading_rad - yaw_meas)
        rate = err * self._p["ATC_STR_ANG_P"]
        rate_max = self._p["ATC_STR_RAT_MAX"]
        if rate_max > 0:
            r = math.radians(rate_max)
            rate = min(r, max(-r, rate))
        return self.steering_out_rate(rate, limit_left, limit_right, dt, t_s, yaw_rate_meas)

    def speed_control_active(self, t_s: float) -> bool:
        return t_s - self._speed_last_t <= self.ACTIVE_TIMEOUT_S

    def desired_speed_accel_limited(self, desired: float, dt: float, t_s: float,
                                    speed_meas: float) -> float:
        dt = min(1.0, max(0.0, dt))
        prev = self._desired_speed if self.speed_control_active(t_s) else speed_meas
        decel = self._p["ATC_DECEL_MAX"]
        accel = self._p["ATC_ACCEL_MAX"]
        if abs(desired) < abs(prev) and decel > 0:
            change = decel * dt
        else:
            change = accel * dt
        if accel <= 0 and not (abs(desired) < abs(prev) and decel > 0):
            return desired
        return min(prev + change, max(prev - change, desired))

    def throttle_out_speed(self, desired_speed: float, limit_low: bool, limit_high: bool,
                           dt: float, t_s: float, speed_meas: float) -> float:
        dt = min(1.0, max(0.0, dt))
        if not self.speed_control_active(t_s):
            self.speed_pid.reset_filter()
            self.speed_pid.reset_i()
            self._desired_speed = speed_meas
        self._desired_speed = self.desired_speed_accel_limited(desired_speed, dt, t_s, speed_meas)
        self._speed_last_t = t_s
        cruise_speed = self._p["CRUISE_SPEED"]
        cruise_thr = self._p["CRUISE_THROTTLE"] * 0.01
        base = 0.0
        if cruise_speed > 0 and cruise_thr > 0:
            base = self._desired_speed * (cruise_thr / cruise_speed)
        out = self.speed_pid.update_all(self._desired_speed, speed_meas, dt,
                                        limit_low or limit_high or self._thr_limit_low
                                        or self._thr_limit_high)
        out += self.speed_pid.ff() + base
        self._thr_limit_low = self._thr_limit_high = False
        if self._p["ATC_BRAKE"] < 0.5:
            if self._desired_speed >= 0 and out <= 0:
                out = 0.0
                self._thr_limit_low = True
            elif self._desired_speed <= 0 and out >= 0:
                out = 0.0
                self._thr_limit_high = True
        return out

    def throttle_out_stop(self, limit_low: bool, limit_high: bool, dt: float, t_s: float,
                          speed_meas: float) -> tuple[float, bool]:
        """get_throttle_out_stop: throttle that brings the vehicle to rest; (throttle, stopped)."""
        stopped = t_s - self._stop_last_t < 0.3
        if self._desired_speed == 0.0 and abs(speed_meas) <= abs(self._p["ATC_STOP_SPEED"]):
            stopped = True
        if stopped:
            self._stop_last_t = t_s
            self._speed_last_t = t_s
            self.speed_pid.reset_i()
            return 0.0, True
        self._stop_last_t = -math.inf
        return self.throttle_out_speed(0.0, limit_low, limit_high, dt, t_s, speed_meas), False


class Motors:
    """AP_MotorsUGV for a regular (servo-steered) rover."""

    __slots__ = ("_p", "limit_steer_left", "limit_steer_right", "limit_thr_high",
                 "limit_thr_low", "steering", "throttle")

    def __init__(self, params: ParamStore) -> None:
        self._p = params
        self.throttle = 0.0  # -1..1 after slew and limits
        self.steering = 0.0  # -1..1 (4500 centidegrees = 1)
        self.limit_steer_left = self.limit_steer_right = False
        self.limit_thr_low = self.limit_thr_high = False

    def output(self, armed: bool, steering: float, throttle: float, speed_meas: float,
               dt: float) -> tuple[float, float]:
        if not armed:
            self.throttle = 0.0
            self.steering = 0.0
            return 0.0, 0.0
        thr_max = self._p["MOT_THR_MAX"] * 0.01
        thr = min(thr_max, max(-thr_max, throttle))
        slew = self._p["MOT_SLEWRATE"] * 0.01
        if slew > 0:
            step = slew * dt
            thr = min(self.throttle + step, max(self.throttle - step, thr))
        self.limit_thr_high = thr >= thr_max
        self.limit_thr_low = thr <= -thr_max
        base = self._p["MOT_SPD_SCA_BASE"]
        if base > 0 and abs(speed_meas) > base:
            steering *= base / abs(speed_meas)
        if speed_meas < 0:
            steering = -steering
        self.limit_steer_left = steering <= -1.0
        self.limit_steer_right = steering >= 1.0
        self.throttle = thr
        self.steering = min(1.0, max(-1.0, steering))
        return self.steering, self.throttle


@dataclass(frozen=True, slots=True)
class BootConfig:
    """Boot timing (seconds of simulation time): arming refused before ``prearm_delay_s``,
    position estimate (EKF origin) from ``ekf_delay_s`` on.

    ``prearm_texts`` says how a refusal reads: ``home`` one "PreArm: AHRS: waiting for home";
    ``ekf3`` as ArduPilot Rover SITL while EKF3 starts: "Arm: Gyros inconsistent" (before
    ``gyro_cal_delay_s``) and "Arm: AHRS: not using configured AHRS type", with
    "EKF3 IMU0 origin set" announced at ``ekf_delay_s`` and "AHRS: EKF3 active" at
    ``prearm_delay_s``."""

    prearm_delay_s: float = 10.0
    ekf_delay_s: float = 5.0
    gyro_cal_delay_s: float = 0.0
    prearm_texts: str = "home"

    def __post_init__(self) -> None:
        for name in ("prearm_delay_s", "ekf_delay_s", "gyro_cal_delay_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be >= 0, got {v}")
        if self.prearm_texts not in PREARM_STYLES:
            raise ValueError(f"prearm_texts must be one of {PREARM_STYLES}, "
                             f"got {self.prearm_texts!r}")

    def refusal_texts(self, t_s: float) -> tuple[str, ...]:
        """What an arming request at ``t_s`` (before ``prearm_delay_s``) is told."""
        if self.prearm_texts == "home":
            return (PREARM_TEXT,)
        if t_s < self.gyro_cal_delay_s:
            return (ARM_GYROS_TEXT, ARM_AHRS_TEXT)
        return (ARM_AHRS_TEXT,)

    def announcements(self) -> tuple[tuple[float, str], ...]:
        """(time, text) the autopilot announces once while it boots."""
        if self.prearm_texts == "home":
            return ()
        return ((self.ekf_delay_s, EKF_ORIGIN_TEXT), (self.prearm_delay_s, AHRS_ACTIVE_TEXT))


class Autopilot:
    """Vehicle-level behaviour of ArduPilot Rover. Call ``update`` once per loop tick."""

    def __init__(self, params: ParamStore, boot: BootConfig) -> None:
        self.params = params
        self.boot = boot
        self.att = AttitudeControl(params)
        self.motors = Motors(params)
        self.mode = Mode.MANUAL
        self.armed = False
        self.events: list[AutopilotEvent] = []
        self.guided_sub = GuidedSub.STOP
        self.have_attitude_target = False
        self._des_att_t = -math.inf
        self.desired_turn_rate_rad_s = 0.0
        self.desired_speed_m_s = 0.0
        self.desired_yaw_rad = 0.0
        self.wp_north_m = 0.0
        self.wp_east_m = 0.0
        self.gcs_last_seen_t: float | None = None
        self.failsafe_bits = 0
        self.failsafe_triggered = 0
        self._failsafe_start_t = 0.0
        self.t_s = 0.0
        self.last_steering = 0.0
        self.last_throttle = 0.0
        self._announcements = sorted(boot.announcements())
        self._pos: tuple[float, float] = (0.0, 0.0)
        self._vel: tuple[float, float] = (0.0, 0.0)
        self.precland = PrecLand(params, self._text)  # PLND_* read now: at boot
        self.dock = DockMode(params, self.precland, self._text,
                             self.att.desired_speed_accel_limited)

    # --- status -----------------------------------------------------------------------------
    def ekf_ready(self, t_s: float) -> bool:
        return t_s >= self.boot.ekf_delay_s

    def _text(self, t_s: float, text: str, severity: int) -> None:
        self.events.append(AutopilotEvent(t_s, "statustext", text, severity))

    def drain_events(self) -> list[AutopilotEvent]:
        ev, self.events = self.events, []
        return ev

    # --- modes and arming ---------------------------------------------------------------------
    def set_mode(self, number: int, t_s: float, reason: str = "GCS_COMMAND") -> bool:
        """Rover::set_mode. Returns False (with "Flight mode change failed") if refused."""
        try:
            mode = Mode(int(number))
        except ValueError:
            return False
        if mode == Mode.INITIALISING:
            return False
        if mode == self.mode:
            return True
        if mode in REQUIRES_POSITION and not self.ekf_ready(t_s):
            self._text(t_s, "Flight mode change failed", SEVERITY_WARNING)
            return False
        if mode == Mode.DOCK and not self.dock.enter(t_s, self._pos, self._vel):
            self._text(t_s, "Flight mode change failed", SEVERITY_WARNING)
            return False
        old = self.mode
        self.mode = mode
        if mode == Mode.GUIDED:
            self.guided_sub = GuidedSub.STOP
            self.have_attitude_target = False
        self.events.append(AutopilotEvent(t_s, "mode", mode.name, SEVERITY_INFO,
                                 {"from": int(old), "to": int(mode), "reason": reason}))
        return True

    def arm(self, t_s: float, force: bool = False) -> bool:
        if self.armed:
            return True
        if not force and self.params["ARMING_CHECK"] >= 0.5 and t_s < self.boot.prearm_delay_s:
            for text in self.boot.refusal_texts(t_s):
                self._text(t_s, text, SEVERITY_CRITICAL)
            return False
        self.armed = True
        self._text(t_s, "Throttle armed", SEVERITY_INFO)
        self.events.append(AutopilotEvent(t_s, "arm", "armed", SEVERITY_INFO, {"armed": True}))
        return True

    def disarm(self, t_s: float, reason: str = "GCS_COMMAND") -> bool:
        if not self.armed:
            return True
        self.armed = False
        self._text(t_s, "Throttle disarmed", SEVERITY_INFO)
        self.events.append(AutopilotEvent(t_s, "arm", "disarmed", SEVERITY_INFO,
                                 {"armed": False, "reason": reason}))
        return True

    # --- GUIDED targets -----------------------------------------------------------------------
    def in_guided(self) -> bool:
        return self.mode == Mode.GUIDED

    def set_turn_rate_and_speed(self, rate_rad_s: float, speed_m_s: float, t_s: float) -> None:
        self.guided_sub = GuidedSub.TURN_RATE_AND_SPEED
        self._des_att_t = t_s
        self.desired_turn_rate_rad_s = rate_rad_s
        self.desired_speed_m_s = speed_m_s
        self.have_attitude_target = True

    def set_heading_and_speed(self, yaw_rad: float, speed_m_s: float, t_s: float) -> None:
        self.guided_sub = GuidedSub.HEADING_AND_SPEED
        self._des_att_t = t_s
        self.desired_yaw_rad = wrap_pi(yaw_rad)
        self.desired_speed_m_s = speed_m_s
        self.have_attitude_target = True

    def set_location(self, north_m: float, east_m: float) -> None:
        self.guided_sub = GuidedSub.WP
        self.wp_north_m = north_m
        self.wp_east_m = east_m

    def set_desired_speed(self, speed_m_s: float) -> bool:
        """MAV_CMD_DO_CHANGE_SPEED: only the WP submode takes it (ModeGuided.set_desired_speed)."""
        if self.in_guided() and self.guided_sub == GuidedSub.WP and speed_m_s >= 0:
            self.desired_speed_m_s = speed_m_s
            return True
        return False

    def landing_target(self, msg: LandingTarget, t_s: float) -> bool:
        """A LANDING_TARGET for the target estimator; False when it was dropped."""
        return self.precland.handle(msg, t_s)

    # --- failsafe -----------------------------------------------------------------------------
    def gcs_heartbeat(self, sysid: int, t_s: float) -> None:
        if sysid == int(self.params["MAV_GCS_SYSID"]):
            self.gcs_last_seen_t = t_s

    def _failsafe_check(self, t_s: float) -> None:
        gcs_bit = 1 << 2
        on = False
        if self.params["FS_GCS_ENABLE"] >= 0.5 and self.gcs_last_seen_t is not None:
            on = t_s - self.gcs_last_seen_t >= self.params["FS_GCS_TIMEOUT"]
        old = self.failsafe_bits
        self.failsafe_bits = (old | gcs_bit) if on else (old & ~gcs_bit)
        if old == 0 and self.failsafe_bits != 0:
            self._failsafe_start_t = t_s
        if self.failsafe_triggered != 0 and self.failsafe_bits == 0:
            self._text(t_s, "GCS Failsafe Cleared", SEVERITY_INFO)
            self.events.append(AutopilotEvent(t_s, "failsafe", "GCS cleared", SEVERITY_INFO,
                                     {"active": False}))
        self.failsafe_triggered &= self.failsafe_bits
        if (self.failsafe_triggered == 0 and self.failsafe_bits != 0
                and t_s - self._failsafe_start_t > self.params["FS_TIMEOUT"]
                and self.mode not in (Mode.RTL, Mode.HOLD)):
            self.failsafe_triggered = self.failsafe_bits
            self._text(t_s, "GCS Failsafe", SEVERITY_WARNING)
            action = int(self.params["FS_ACTION"])
            self.events.append(AutopilotEvent(t_s, "failsafe", "GCS", SEVERITY_WARNING,
                                     {"active": True, "action": action}))
            if action == 1 or action == 3:
                if not self.set_mode(Mode.RTL, t_s, "FAILSAFE"):
                    self.set_mode(Mode.HOLD, t_s, "FAILSAFE")
            elif action == 2:
                self.set_mode(Mode.HOLD, t_s, "FAILSAFE")
            elif action == 4:
                if not self.set_mode(Mode.SMART_RTL, t_s, "FAILSAFE"):
                    self.set_mode(Mode.HOLD, t_s, "FAILSAFE")
            elif action == 5:
                self.disarm(t_s, "FAILSAFE")

    @property
    def in_failsafe(self) -> bool:
        return self.failsafe_triggered != 0

    # --- the loop -----------------------------------------------------------------------------
    def update(self, t_s: float, dt: float, sensor: SensorReading, north_m: float,
               east_m: float, velocity_ne: tuple[float, float] = (0.0, 0.0)) -> tuple[float, float]:
        """One loop tick: mode logic and controllers. Returns (steering, throttle), each -1..1.
        ``velocity_ne``: the velocity estimate (m/s north, east) DOCK's position control uses."""
        self.t_s = t_s
        self._pos, self._vel = (north_m, east_m), velocity_ne
        self.precland.update(t_s, dt, self._pos, sensor.yaw_ned_rad)
        while self._announcements and t_s >= self._announcements[0][0]:
            self._text(t_s, self._announcements.pop(0)[1], SEVERITY_INFO)
        self._failsafe_check(t_s)
        m = self.motors
        steering, throttle = 0.0, 0.0
        yaw, rate, speed = sensor.yaw_ned_rad, sensor.yaw_rate_ned_rad_s, sensor.speed_m_s
        if self.mode == Mode.GUIDED:
            sub = self.guided_sub
            if (sub in (GuidedSub.TURN_RATE_AND_SPEED, GuidedSub.HEADING_AND_SPEED)
                    and self.have_attitude_target and t_s - self._des_att_t > GUIDED_TIMEOUT_S):
                self._text(t_s, "target not received last 3secs, stopping", SEVERITY_WARNING)
                self.have_attitude_target = False
            if sub == GuidedSub.TURN_RATE_AND_SPEED and self.have_attitude_target:
                steering = self.att.steering_out_rate(self.desired_turn_rate_rad_s,
                                                      m.limit_steer_left, m.limit_steer_right,
                                                      dt, t_s, rate)
                throttle = self._calc_throttle(self.desired_speed_m_s, dt, t_s, speed)
            elif sub == GuidedSub.HEADING_AND_SPEED and self.have_attitude_target:
                steering = self.att.steering_out_heading(self.desired_yaw_rad, m.limit_steer_left,
                                                         m.limit_steer_right, dt, t_s, yaw, rate)
                throttle = self._calc_throttle(self.desired_speed_m_s, dt, t_s, speed)
            elif sub == GuidedSub.WP:
                dn, de = self.wp_north_m - north_m, self.wp_east_m - east_m
                if math.hypot(dn, de) > max(self.params["WP_RADIUS"], 0.05):
                    spd = self.desired_speed_m_s if self.desired_speed_m_s > 0 else \
                        self.params["WP_SPEED"]
                    steering = self.att.steering_out_heading(math.atan2(de, dn),
                                                             m.limit_steer_left,
                                                             m.limit_steer_right, dt, t_s, yaw,
                                                             rate)
                    throttle = self._calc_throttle(spd, dt, t_s, speed)
                else:
                    throttle = self._stop(dt, t_s, speed)
            else:
                throttle = self._stop(dt, t_s, speed)
        elif self.mode == Mode.DOCK:
            out = self.dock.update(t_s, dt, self._pos, self._vel, yaw, speed) if self.armed else None
            if out is None:
                throttle = self._stop(dt, t_s, speed)
            else:
                steering = self.att.steering_out_rate(out[1], m.limit_steer_left,
                                                      m.limit_steer_right, dt, t_s, rate)
                throttle = self._calc_throttle(out[0], dt, t_s, speed)
        elif self.mode in PILOT_MODES:
            steering, throttle = 0.0, 0.0  # no RC pilot attached
        else:
            # HOLD, and the navigation modes this emulator does not drive: stop and stay
            throttle = self._stop(dt, t_s, speed)
        self.last_steering, self.last_throttle = m.output(self.armed, steering, throttle, speed, dt)
        return self.last_steering, self.last_throttle

    def _calc_throttle(self, target_speed: float, dt: float, t_s: float, speed: float) -> float:
        """Mode::calc_throttle: the speed controller, or the stop controller once the
        acceleration-limited target is zero."""
        m = self.motors
        target = self.att.desired_speed_accel_limited(target_speed, dt, t_s, speed)
        if target == 0.0:
            return self._stop(dt, t_s, speed)
        return self.att.throttle_out_speed(target, m.limit_thr_low, m.limit_thr_high, dt, t_s,
                                           speed)

    def _stop(self, dt: float, t_s: float, speed: float) -> float:
        thr, _stopped = self.att.throttle_out_stop(self.motors.limit_thr_low,
                                                  self.motors.limit_thr_high, dt, t_s, speed)
        return thr
