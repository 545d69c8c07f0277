"""Autopilot parameters of the emulated ArduPilot Rover: names, types, defaults, profiles.

The names, units and defaults follow ArduPilot Rover 4.6/4.7 (AR_AttitudeControl, AR_WPNav,
Rover/Parameters.cpp, AP_MotorsUGV). Two profiles exist:

- ``default``: ArduPilot's shipped defaults. With the emulator's drive (see ``physics``) this gives
  the behaviour measured on a real ArduPilot Rover SITL: only 0.3-0.4 of a commanded turn rate at
  0.3 m/s, about 0.1 s late, and a 0.30 m/s speed command overshooting to about 0.6 m/s.
- ``tuned``: steering-rate and speed gains tuned for docking speed (0.2-0.5 m/s) on the default
  vehicle (l_a = 0.335 m, 16 deg steering, drive 12 m/s at full throttle, 3 % deadband).

Parameters are read and written over MAVLink (PARAM_REQUEST_READ/LIST, PARAM_SET) and can be
loaded from an ArduPilot-style parameter file (``NAME VALUE`` per line, ``#`` comments, commas
allowed as separator).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

# MAV_PARAM_TYPE values
PARAM_INT8 = 2
PARAM_INT16 = 4
PARAM_INT32 = 6
PARAM_REAL32 = 9


class ParamError(ValueError):
    """A parameter name, value or parameter file is invalid."""


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter: MAVLink type, default, allowed range, unit and meaning."""

    name: str
    default: float
    mav_type: int
    low: float
    high: float
    doc: str


def _f(name: str, default: float, low: float, high: float, doc: str) -> ParamSpec:
    return ParamSpec(name, default, PARAM_REAL32, low, high, doc)


def _i8(name: str, default: int, low: int, high: int, doc: str) -> ParamSpec:
    return ParamSpec(name, float(default), PARAM_INT8, low, high, doc)


def _i16(name: str, default: int, low: int, high: int, doc: str) -> ParamSpec:
    return ParamSpec(name, float(default), PARAM_INT16, low, high, doc)


SPECS: tuple[ParamSpec, ...] = (
    _i16("SYSID_THISMAV", 1, 1, 255, "MAVLink system id of the vehicle (read at start only)"),
    _i16("MAV_GCS_SYSID", 255, 1, 255, "system id whose heartbeats feed the GCS failsafe"),
    _i8("FS_GCS_ENABLE", 0, 0, 2, "GCS failsafe: 0 off, 1 on, 2 on but continue in AUTO"),
    _f("FS_GCS_TIMEOUT", 5.0, 2.0, 120.0, "s without GCS heartbeat before the failsafe condition"),
    _f("FS_TIMEOUT", 1.5, 1.0, 100.0, "s the failsafe condition must persist before FS_ACTION"),
    _i8("FS_ACTION", 2, 0, 5, "failsafe action: 0 none, 1 RTL, 2 Hold, 3/4 SmartRTL, 5 disarm"),
    _i8("ARMING_CHECK", 1, 0, 1, "1: run pre-arm checks (the boot delay), 0: skip them"),
    _f("WP_SPEED", 2.0, 0.0, 100.0, "m/s, GUIDED default speed: thrust 1 = WP_SPEED"),
    _f("WP_RADIUS", 2.0, 0.0, 100.0, "m, distance at which a GUIDED position target is reached"),
    _f("CRUISE_SPEED", 2.0, 0.0, 100.0, "m/s, speed reached at CRUISE_THROTTLE (feed-forward)"),
    _i8("CRUISE_THROTTLE", 50, 0, 100, "%, throttle expected to give CRUISE_SPEED (feed-forward)"),
    _f("ATC_STR_ANG_P", 2.5, 0.0, 10.0, "heading error (rad) to desired turn rate (rad/s) gain"),
    _f("ATC_STR_RAT_FF", 0.2, 0.0, 10.0, "steering-rate feed-forward (output per rad/s)"),
    _f("ATC_STR_RAT_P", 0.2, 0.0, 10.0, "steering-rate P (output per rad/s of error)"),
    _f("ATC_STR_RAT_I", 0.2, 0.0, 10.0, "steering-rate I (output per rad of integrated error)"),
    _f("ATC_STR_RAT_D", 0.0, 0.0, 1.0, "steering-rate D"),
    _f("ATC_STR_RAT_IMAX", 1.0, 0.0, 1.0, "steering-rate integrator limit"),
    _f("ATC_STR_RAT_FLTT", 0.0, 0.0, 100.0, "Hz, steering-rate target filter (0: off)"),
    _f("ATC_STR_RAT_FLTE", 10.0, 0.0, 100.0, "Hz, steering-rate error filter (0: off)"),
    _f("ATC_STR_RAT_FLTD", 0.0, 0.0, 100.0, "Hz, steering-rate derivative filter (0: off)"),
    _f("ATC_STR_RAT_MAX", 360.0, 0.0, 1000.0, "deg/s, turn-rate limit (0: none)"),
    _f("ATC_STR_ACC_MAX", 180.0, 0.0, 1000.0, "deg/s/s, turn-acceleration limit (0: none)"),
    _f("ATC_SPEED_P", 0.2, 0.0, 2.0, "speed P (throttle per m/s of error)"),
    _f("ATC_SPEED_I", 0.2, 0.0, 2.0, "speed I"),
    _f("ATC_SPEED_D", 0.0, 0.0, 1.0, "speed D"),
    _f("ATC_SPEED_FF", 0.0, 0.0, 2.0, "speed feed-forward (throttle per m/s, on top of cruise)"),
    _f("ATC_SPEED_IMAX", 1.0, 0.0, 1.0, "speed integrator limit"),
    _f("ATC_SPEED_FLTT", 0.0, 0.0, 100.0, "Hz, speed target filter (0: off)"),
    _f("ATC_SPEED_FLTE", 10.0, 0.0, 100.0, "Hz, speed error filter (0: off)"),
    _f("ATC_SPEED_FLTD", 0.0, 0.0, 100.0, "Hz, speed derivative filter (0: off)"),
    _f("ATC_ACCEL_MAX", 1.0, 0.0, 10.0, "m/s/s, limit on the change of the desired speed"),
    _f("ATC_DECEL_MAX", 0.0, 0.0, 10.0, "m/s/s, deceleration limit (0: ATC_ACCEL_MAX)"),
    _f("ATC_STOP_SPEED", 0.1, 0.0, 0.5, "m/s below which the vehicle counts as stopped"),
    _i8("ATC_BRAKE", 1, 0, 1, "1: allow reverse throttle to brake"),
    _f("MOT_SPD_SCA_BASE", 1.0, 0.0, 10.0, "m/s above which steering is scaled down by speed"),
    _f("MOT_SLEWRATE", 100.0, 0.0, 1000.0, "%/s, throttle slew-rate limit (0: none)"),
    _i8("MOT_THR_MAX", 100, 5, 100, "%, throttle limit"),
    _i16("SCHED_LOOP_RATE", 50, 50, 400, "Hz, main-loop rate: a message interval faster than "
         "0.8 x this is DENIED (the emulator's own loop stays at 100 Hz)"),
    # The serial ports as ArduPilot Rover's defaults set them (only reported: the emulator's
    # links are TCP, UDP and the pty, whatever these say); ``lqd-hil doctor`` reads them.
    _i8("SERIAL0_PROTOCOL", 2, -1, 50, "USB port protocol: 1 MAVLink 1, 2 MAVLink 2"),
    _i16("SERIAL0_BAUD", 115, 1, 2000, "USB port baud, kbaud code (115: 115200)"),
    _i8("SERIAL1_PROTOCOL", 2, -1, 50, "TELEM1 protocol: 1 MAVLink 1, 2 MAVLink 2"),
    _i16("SERIAL1_BAUD", 57, 1, 2000, "TELEM1 baud, kbaud code (57: 57600, 921: 921600)"),
    _i8("SERIAL2_PROTOCOL", 2, -1, 50, "TELEM2 protocol: 1 MAVLink 1, 2 MAVLink 2"),
    _i16("SERIAL2_BAUD", 57, 1, 2000, "TELEM2 baud, kbaud code (57: 57600, 921: 921600)"),
    _f("WP_ACCEL", 1.0, 0.0, 100.0, "m/s/s, the navigator's acceleration (0: ATC limits)"),
    _f("ATC_TURN_MAX_G", 0.6, 0.1, 10.0, "g, lateral acceleration limit"),
    _f("TURN_RADIUS", 0.9, 0.0, 100.0, "m, the vehicle's turn radius"),
    _f("PSC_POS_P", 0.2, 0.0, 10.0, "position controller: position error (m) to speed (m/s)"),
    _f("PSC_VEL_P", 1.0, 0.0, 10.0, "position controller: speed error (m/s) to accel (m/s/s)"),
    _i8("PLND_ENABLED", 0, 0, 1, "precision landing (DOCK's target estimator) on; read at boot"),
    _i8("PLND_TYPE", 0, 0, 4, "0 none, 1 companion computer (MAVLink LANDING_TARGET); read at "
        "boot (the emulator has no other backend)"),
    _i8("PLND_EST_TYPE", 1, 0, 1, "target estimator: 0 raw sensor, 1 Kalman filter"),
    _f("PLND_ACC_P_NSE", 2.5, 0.5, 5.0, "m/s/s, the Kalman filter's acceleration noise"),
    _i8("PLND_ORIENT", 0, 0, 25, "camera orientation: 0 forward, 4 back, 25 down; read at boot"),
    _f("DOCK_SPEED", 0.0, 0.0, 100.0, "m/s, DOCK mode's speed limit (0: WP_SPEED)"),
    _f("DOCK_DIR", -1.0, -1.0, 360.0, "deg, direction of approach (-1: unset)"),
    _i8("DOCK_HDG_CORR_EN", 0, 0, 1, "DOCK heading correction along DOCK_DIR"),
    _f("DOCK_HDG_CORR_WT", 0.75, 0.0, 0.9, "DOCK heading-correction weight"),
    _f("DOCK_STOP_DIST", 0.3, 0.0, 2.0, "m, DOCK stops once the target is this close"),
    _f("DOCK_SLOW_DMAX", 15.0, 5.0, 15.0, "m, DOCK's slow-down starts at this distance"),
    _f("DOCK_SLOW_DMIN", 5.0, 5.0, 15.0, "m, DOCK's slow-down weight is 1 from here in"),
)

SPEC_BY_NAME: dict[str, ParamSpec] = {s.name: s for s in SPECS}

#: Gains of the ``tuned`` profile (everything else at ArduPilot's default). The steering
#: feed-forward is 1/(yaw rate per unit steering output at 0.3 m/s)
#: = l_a / (0.3 m/s * 60 deg servo full scale) = 1.07; CRUISE_THROTTLE 36 % at CRUISE_SPEED 2 m/s
#: gives the throttle the default drive needs at 0.3 m/s (0.054).
TUNED_OVERRIDES: dict[str, float] = {
    "ATC_STR_RAT_FF": 1.07,
    "ATC_STR_RAT_P": 0.5,
    "ATC_STR_RAT_I": 0.5,
    "ATC_STR_RAT_FLTE": 20.0,
    "CRUISE_SPEED": 2.0,
    "CRUISE_THROTTLE": 36,
    "ATC_SPEED_P": 0.1,
    "ATC_SPEED_I": 0.3,
    "ATC_ACCEL_MAX": 0.5,
    "MOT_SLEWRATE": 0.0,
}

PROFILES: dict[str, Mapping[str, float]] = {"default": {}, "tuned": TUNED_OVERRIDES}


class ParamStore:
    """The vehicle's parameter table, with ArduPilot's index order (the order of ``SPECS``)."""

    __slots__ = ("_values",)

    def __init__(self, overrides: Mapping[str, float] | None = None) -> None:
        self._values: dict[str, float] = {s.name: s.default for s in SPECS}
        for name, value in (overrides or {}).items():
            self.set(name, value)

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __contains__(self, name: object) -> bool:
        return name in self._values

    def __len__(self) -> int:
        return len(self._values)

    def names(self) -> list[str]:
        """Names in index order."""
        return [s.name for s in SPECS]

    def index_of(self, name: str) -> int:
        return self.names().index(name)

    def spec(self, name: str) -> ParamSpec:
        try:
            return SPEC_BY_NAME[name]
        except KeyError:
            raise ParamError(f"unknown parameter {name!r}") from None

    def set(self, name: str, value: float) -> float:
        """Set a parameter; integer types are rounded; out-of-range or non-finite is refused.

        Returns the value actually stored (as PARAM_VALUE reports it).
        """
        spec = self.spec(name)
        value = float(value)
        if not math.isfinite(value):
            raise ParamError(f"{name}: value must be finite, got {value}")
        if spec.mav_type != PARAM_REAL32:
            value = float(round(value))
        if not spec.low <= value <= spec.high:
            raise ParamError(f"{name}: {value} outside [{spec.low}, {spec.high}]")
        self._values[name] = value
        return value

    def as_dict(self) -> dict[str, float]:
        return dict(self._values)


def profile_overrides(name: str) -> Mapping[str, float]:
    """Overrides of a named tuning profile (``default`` or ``tuned``)."""
    try:
        return PROFILES[name]
    except KeyError:
        raise ParamError(
            f"unknown tuning profile {name!r}; choose one of {sorted(PROFILES)}") from None


def parse_param_lines(lines: Iterable[str], source: str = "<params>",
                      check_names: bool = True) -> dict[str, float]:
    """Parse ArduPilot parameter-file lines (``NAME VALUE`` or ``NAME,VALUE``, ``#`` comments).
    ``check_names=False`` accepts names the emulator does not know (for the firmware to check)."""
    out: dict[str, float] = {}
    for lineno, raw in enumerate(lines, start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").split()
        if len(parts) != 2:
            raise ParamError(f"{source}:{lineno}: expected 'NAME VALUE', got {raw.strip()!r}")
        name, text = parts
        if check_names and name not in SPEC_BY_NAME:
            raise ParamError(f"{source}:{lineno}: unknown parameter {name!r}")
        try:
            out[name] = float(text)
        except ValueError:
            raise ParamError(f"{source}:{lineno}: {name}: {text!r} is not a number") from None
    return out


def load_param_file(path: str | Path, check_names: bool = True) -> dict[str, float]:
    """Read an ArduPilot-style parameter file; raises ParamError with file:line on bad input."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ParamError(f"cannot read parameter file {p}: {exc.strerror}") from None
    return parse_param_lines(text.splitlines(), source=str(p), check_names=check_names)
