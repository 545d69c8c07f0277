"""ArduPilot Rover adapter: vehicle check, message rates, parameters, GUIDED, arming, the command.

What ArduPilot Rover does (checked in its source, ``Rover/GCS_Mavlink.cpp`` and
``GCS_MAVLink/GCS_Common.cpp``, and on a real Rover SITL, docs/ardupilot.md):

* MAV_CMD_DO_SET_MODE with param1 = 1 (CUSTOM_MODE_ENABLED) and param2 = the mode number
  answers MAV_RESULT_ACCEPTED or MAV_RESULT_FAILED (e.g. GUIDED before the EKF has a position).
* MAV_CMD_COMPONENT_ARM_DISARM answers MAV_RESULT_FAILED while pre-arm checks fail, and says why in
  STATUSTEXT lines ("PreArm: ..."), which may arrive just after the COMMAND_ACK.
* PARAM_REQUEST_READ of an existing name is answered with PARAM_VALUE (param_id, param_value as a
  float even for integer parameters, param_type, param_count, param_index); an unknown name gets no
  answer at all, hence retries and a timeout.
* SET_ATTITUDE_TARGET is used only in GUIDED, only when the thrust bit is not masked:
  ``target_speed = WP_SPEED * clamp(thrust, -1, 1)``; with the yaw-rate bit clear the turn rate is
  ``body_yaw_rate`` (rad/s, clockwise positive). GUIDED stops 3 s after the last setpoint.
* DOCK (8) is fed LANDING_TARGET (``Rover/mode_dock.cpp``, ``AC_PrecLand``, docs/dock_mode.md):
  the target estimator exists only with PLND_ENABLED = 1 and PLND_TYPE = 1 (MAVLink) at boot,
  PLND_ORIENT = 0 for a forward camera; the frame must be MAV_FRAME_BODY_FRD or LOCAL_FRD; with
  ``position_valid = 0``, ``angle_x > 0`` is to the right and ``angle_y > 0`` below; without a
  rangefinder a message without ``distance > 0`` is not used. DOCK refuses to start until the
  estimator has the target (2 s of measurements) and stops at DOCK_STOP_DIST.
"""

from __future__ import annotations

import logging
import math
import re
import threading
import time
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

from lqd_hil.link import frames
from lqd_hil.link._mav import mavlink
from lqd_hil.link.connection import MavlinkConnection
from lqd_hil.link.errors import (
    CommandRejected,
    InvalidSetpoint,
    LinkCancelled,
    LinkConfigError,
    LinkDown,
    LinkTimeout,
    NotConfirmed,
    ParamUnavailable,
    ParamUnusable,
    StreamRefused,
    WrongVehicle,
)
from lqd_hil.link.telemetry import (
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_TYPE_GROUND_ROVER,
    StatusTextJoiner,
    TelemetrySnapshot,
    VehicleHeartbeat,
)
from lqd_hil.numeric import all_finite

log = logging.getLogger(__name__)


class RoverMode(IntEnum):
    """ArduPilot Rover mode numbers (HEARTBEAT.custom_mode)."""

    MANUAL = 0
    ACRO = 1
    STEERING = 3
    HOLD = 4
    LOITER = 5
    DOCK = 8
    AUTO = 10
    RTL = 11
    GUIDED = 15
    INITIALISING = 16


#: SET_ATTITUDE_TARGET type_mask: ignore body roll rate (1), pitch rate (2) and attitude (128);
#: body yaw rate (4) and thrust (64) are used.
SET_ATTITUDE_TARGET_TYPE_MASK = 131
#: Message rates requested with MAV_CMD_SET_MESSAGE_INTERVAL (Hz). ArduPilot refuses a rate
#: faster than about 0.8 of its main loop (Rover: 50 Hz, so ATTITUDE at 50 Hz is DENIED and the
#: adapter falls back to 25 Hz); see :meth:`ArduPilotRover.request_message_intervals`.
DEFAULT_MESSAGE_RATES_HZ: Mapping[str, float] = {
    "ATTITUDE": 50.0,
    "VFR_HUD": 20.0,
    "LOCAL_POSITION_NED": 20.0,
    "GLOBAL_POSITION_INT": 5.0,
    "SYSTEM_TIME": 1.0,
    "WHEEL_DISTANCE": 20.0,
}
#: The slowest rate (Hz) a refused request falls back to (halving from the requested rate). For a
#: required message it is also the slowest usable rate. A message not listed: min(rate, 1 Hz).
MIN_MESSAGE_RATES_HZ: Mapping[str, float] = {
    "ATTITUDE": 10.0,
    "VFR_HUD": 5.0,
    "LOCAL_POSITION_NED": 10.0,
    "GLOBAL_POSITION_INT": 1.0,
    "SYSTEM_TIME": 1.0,
    "WHEEL_DISTANCE": 5.0,
}
#: Without these the runtime cannot estimate heading and speed: start-up fails when one is not
#: streamed at a usable rate. Every other message is optional (a refusal is noted).
REQUIRED_MESSAGES = frozenset({"ATTITUDE", "VFR_HUD"})
#: A measured rate counts as reaching a rate when it is at least this fraction of it (a short
#: window counts whole messages, and the link delivers them in bursts).
RATE_TOLERANCE = 0.8
#: How long the received messages are counted after the requests (s).
DEFAULT_RATE_WINDOW_S = 1.0
#: What DOCK mode needs of ArduPilot's target estimator (AC_PrecLand), and why; all three take
#: effect only at boot, so the runtime checks them and says what to set rather than set them.
PLND_REQUIRED: Mapping[str, tuple[float, str]] = {
    "PLND_ENABLED": (1.0, "the target estimator DOCK mode steers by"),
    "PLND_TYPE": (1.0, "MAVLink: LANDING_TARGET from the companion computer"),
    "PLND_ORIENT": (0.0, "the camera looks forward"),
}

_RESULT_BY_VALUE = {k: v.name for k, v in mavlink.enums["MAV_RESULT"].items()}
_ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
_IN_PROGRESS = mavlink.MAV_RESULT_IN_PROGRESS
_RETRYABLE = frozenset({mavlink.MAV_RESULT_FAILED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED})
_PARAM_NAME = re.compile(r"^[A-Z0-9_]{1,16}$")
_REASON_MAX_SEVERITY = mavlink.MAV_SEVERITY_WARNING  # EMERGENCY..WARNING lines explain refusals


def _command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD {command}"


@dataclass(frozen=True, slots=True)
class CommandOutcome:
    """A command the autopilot accepted: which, after how many attempts, what it said meanwhile."""

    command: str
    attempts: int
    reasons: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class RateAttempt:
    """One MAV_CMD_SET_MESSAGE_INTERVAL: the rate asked for and the MAV_RESULT name (or NO_ACK)."""

    hz: float
    result: str


@dataclass(frozen=True, slots=True)
class MessageRate:
    """What became of one message's rate: asked, granted (the fastest rate the autopilot
    accepted; None if it accepted none), measured (messages counted over the window), and the
    autopilot's STATUSTEXT lines about it."""

    name: str
    msg_id: int
    required: bool
    requested_hz: float
    min_hz: float
    granted_hz: float | None
    measured_hz: float
    attempts: tuple[RateAttempt, ...]
    texts: tuple[str, ...]

    @property
    def usable(self) -> bool:
        """Streamed at least at ``min_hz`` (within :data:`RATE_TOLERANCE`)."""
        return self.measured_hz >= RATE_TOLERANCE * self.min_hz

    def describe(self) -> str:
        asked = "/".join(f"{a.hz:g}" for a in self.attempts) or f"{self.requested_hz:g}"
        results = ", ".join(sorted({_short_result(a.result) for a in self.attempts}))
        granted = "none" if self.granted_hz is None else f"{self.granted_hz:g} Hz"
        text = (f"asked {asked} Hz ({results}), granted {granted}, "
                f"measured {self.measured_hz:.1f} Hz")
        if self.required:
            text += f" (needs >= {self.min_hz:g} Hz)"
        return text

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "msg_id": self.msg_id,
            "required": self.required,
            "requested_hz": self.requested_hz,
            "min_hz": self.min_hz,
            "granted_hz": self.granted_hz,
            "measured_hz": self.measured_hz,
            "usable": self.usable,
            "attempts": [{"hz": a.hz, "result": a.result} for a in self.attempts],
            "texts": list(self.texts),
        }


@dataclass(frozen=True, slots=True)
class RateReport:
    """The outcome of :meth:`ArduPilotRover.request_message_intervals`, one entry per message."""

    window_s: float
    messages: tuple[MessageRate, ...]

    def __getitem__(self, name: str) -> MessageRate:
        for m in self.messages:
            if m.name == name:
                return m
        raise KeyError(name)

    @property
    def unusable_required(self) -> tuple[MessageRate, ...]:
        return tuple(m for m in self.messages if m.required and not m.usable)

    @property
    def notes(self) -> tuple[str, ...]:
        """One line per message that was refused or is not streamed as asked."""
        out = []
        for m in self.messages:
            if m.granted_hz != m.requested_hz or m.measured_hz < RATE_TOLERANCE * (
                m.granted_hz or m.min_hz
            ):
                why = f": {'; '.join(m.texts)}" if m.texts else ""
                out.append(f"{m.name}: {m.describe()}{why}")
        return tuple(out)

    def to_dict(self) -> dict[str, Any]:
        return {"window_s": self.window_s, "messages": [m.to_dict() for m in self.messages]}


def _short_result(result: str) -> str:
    return result.removeprefix("MAV_RESULT_")


def _fallback_rates(hz: float, floor_hz: float) -> list[float]:
    """``hz``, then halved while above ``floor_hz``, then ``floor_hz``."""
    out = [hz]
    while out[-1] / 2.0 > floor_hz:
        out.append(out[-1] / 2.0)
    if out[-1] > floor_hz:
        out.append(floor_hz)
    return out


@dataclass(frozen=True, slots=True)
class VehicleParams:
    """The parameters the runtime depends on, in SI units. None: the autopilot did not answer."""

    wp_speed_m_s: float
    cruise_speed_m_s: float | None
    fs_gcs_enable: int | None
    fs_gcs_timeout_s: float | None
    fs_timeout_s: float | None
    gcs_sysid: int | None

    def warnings(self, companion_sysid: int) -> tuple[str, ...]:
        """Human-readable notes on failsafe coverage, for the start-up report."""
        out = []
        if self.fs_gcs_enable is None:
            out.append("FS_GCS_ENABLE could not be read: GCS failsafe state unknown")
        elif self.fs_gcs_enable == 0:
            out.append(
                "FS_GCS_ENABLE=0: if the companion stops, only GUIDED's fixed 3 s setpoint timeout "
                "stops the rover; set FS_GCS_ENABLE=1 to also hold on a lost heartbeat"
            )
        if self.gcs_sysid is None:
            out.append("MAV_GCS_SYSID/SYSID_MYGCS could not be read: GCS failsafe coverage unknown")
        elif self.gcs_sysid != companion_sysid:
            out.append(
                f"MAV_GCS_SYSID={self.gcs_sysid} but the companion is system {companion_sysid}: "
                "the autopilot's GCS failsafe does not count the companion's heartbeat "
                f"(set MAV_GCS_SYSID={companion_sysid} or source_system={self.gcs_sysid})"
            )
        return tuple(out)


@dataclass(frozen=True, slots=True)
class SteeringSetpoint:
    """What :meth:`ArduPilotRover.send_steering` put on the wire, for the flight log."""

    delta_rad: float  # steering angle used (after the steering-limit clamp)
    speed_cmd_m_s: float
    speed_est_m_s: float
    yaw_rate_ned_rad_s: float  # body_yaw_rate sent
    thrust: float  # thrust sent
    steer_clamped: bool
    thrust_clamped: bool
    time_boot_ms: int


@dataclass(frozen=True, slots=True)
class LandingTargetSent:
    """What :meth:`ArduPilotRover.send_landing_target` put on the wire, for the flight log."""

    angle_x_rad: float  # + right of the camera axis
    angle_y_rad: float  # + below it
    distance_m: float
    time_usec: int


class ArduPilotRover:
    """Drive an ArduPilot Rover in GUIDED through a :class:`MavlinkConnection`.

    Blocking calls (``wait_*``, ``set_mode``, ``arm``, ``read_*``, ``request_message_intervals``)
    are for start-up and shutdown; the fixed-rate tick uses only the non-blocking ``send_steering``,
    ``stop`` and ``request_hold``. When ``cancel`` (an event) is set, the heartbeat waits and the
    command retries end within their next wake-up (0.1 s, or the retry interval) with
    :class:`LinkCancelled`: the runtime's stop request ends a start-up that is waiting for the
    autopilot.
    """

    def __init__(
        self,
        conn: MavlinkConnection,
        *,
        wheelbase_m: float = frames.DEFAULT_WHEELBASE_M,
        max_steer_rad: float = frames.DEFAULT_MAX_STEER_RAD,
        max_speed_m_s: float = math.inf,
        ack_timeout_s: float = 1.0,
        reason_grace_s: float = 0.3,
        cancel: threading.Event | None = None,
    ) -> None:
        for name, v in (
            ("wheelbase_m", wheelbase_m),
            ("max_steer_rad", max_steer_rad),
            ("ack_timeout_s", ack_timeout_s),
        ):
            if not all_finite(v) or v <= 0:
                raise LinkConfigError(f"{name} must be a positive number, got {v!r}")
        if max_steer_rad >= math.pi / 2:
            raise LinkConfigError(f"max_steer_rad must be below pi/2, got {max_steer_rad!r}")
        if not (max_speed_m_s > 0):
            raise LinkConfigError(f"max_speed_m_s must be positive, got {max_speed_m_s!r}")
        if not all_finite(reason_grace_s) or reason_grace_s < 0:
            raise LinkConfigError(f"reason_grace_s must be >= 0, got {reason_grace_s!r}")
        self.conn = conn
        self.wheelbase_m = float(wheelbase_m)
        self.max_steer_rad = float(max_steer_rad)
        self.max_speed_m_s = float(max_speed_m_s)
        self.ack_timeout_s = float(ack_timeout_s)
        self.reason_grace_s = float(reason_grace_s)
        self.cancel = cancel
        self._wp_speed_m_s: float | None = None
        self.vehicle_params: VehicleParams | None = None

    # --- identity and waiting ---

    def _target(self) -> tuple[int, int]:
        ts, tc = self.conn.target_system, self.conn.target_component
        if ts is None or tc is None:
            raise LinkDown(f"no vehicle heartbeat yet ({self.conn.describe_state()})")
        return ts, tc

    def _cancelled(self) -> bool:
        return self.cancel is not None and self.cancel.is_set()

    def _check_cancel(self, what: str) -> None:
        if self._cancelled():
            raise LinkCancelled(f"stop requested while {what}")

    def wait_heartbeat(self, timeout_s: float = 10.0) -> VehicleHeartbeat:
        """Wait for a live vehicle heartbeat and check it is an ArduPilot ground rover."""
        snap = self.conn.wait_until(
            lambda s: (s.heartbeat is not None and self.conn.link_alive()) or self._cancelled(),
            timeout_s,
            "a vehicle HEARTBEAT",
        )
        self._check_cancel("waiting for a vehicle HEARTBEAT")
        assert snap.heartbeat is not None
        hb = snap.heartbeat.value
        if not hb.is_ardupilot_rover:
            raise WrongVehicle(
                f"system {hb.sysid} sends heartbeat type {hb.mav_type}, autopilot {hb.autopilot}; "
                f"lqd-hil drives an ArduPilot Rover (type {MAV_TYPE_GROUND_ROVER}, autopilot "
                f"{MAV_AUTOPILOT_ARDUPILOTMEGA}): check the URL and the autopilot firmware"
            )
        return hb

    def _wait_heartbeat_where(self, cond: Any, timeout_s: float, reason: str) -> VehicleHeartbeat:
        def ok(s: TelemetrySnapshot) -> bool:
            return s.heartbeat is not None and bool(cond(s.heartbeat.value))

        snap = self.conn.wait_until(lambda s: ok(s) or self._cancelled(), timeout_s, reason)
        self._check_cancel(f"waiting for {reason}")
        assert snap.heartbeat is not None
        return snap.heartbeat.value

    def wait_mode(self, mode: RoverMode | int, timeout_s: float = 5.0) -> VehicleHeartbeat:
        """Wait until the vehicle heartbeat reports ``mode``."""
        m = int(mode)
        return self._wait_heartbeat_where(
            lambda hb: hb.custom_mode == m, timeout_s, f"mode {_mode_name(m)} in the HEARTBEAT"
        )

    def wait_armed(self, timeout_s: float = 5.0) -> VehicleHeartbeat:
        return self._wait_heartbeat_where(
            lambda hb: hb.armed, timeout_s, "the vehicle to report armed"
        )

    def wait_disarmed(self, timeout_s: float = 5.0) -> VehicleHeartbeat:
        return self._wait_heartbeat_where(
            lambda hb: not hb.armed, timeout_s, "the vehicle to report disarmed"
        )

    # --- commands ---

    def _command_message(self, command: int, params: tuple[float, ...], confirmation: int) -> Any:
        ts, tc = self._target()
        p = (*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)[:7]
        return mavlink.MAVLink_command_long_message(ts, tc, command, min(confirmation, 255), *p)

    def send_command_nowait(self, command: int, *params: float) -> None:
        """Send a COMMAND_LONG once without waiting for its COMMAND_ACK (non-blocking)."""
        self.conn.send(self._command_message(command, params, 0))

    def command_long(
        self,
        command: int,
        *params: float,
        timeout_s: float | None = None,
        retry_interval_s: float = 1.0,
        reason_filter: Callable[[int, str], bool] | None = None,
        reason_grace_s: float | None = None,
    ) -> CommandOutcome:
        """Send a COMMAND_LONG and wait for its COMMAND_ACK, retrying refusals until ``timeout_s``.

        One attempt when ``timeout_s`` is None. FAILED and TEMPORARILY_REJECTED are retried
        (ArduPilot refuses GUIDED and arming until its EKF is ready); DENIED and UNSUPPORTED end at
        once. Raises
        :class:`CommandRejected` (with the autopilot's STATUSTEXT reasons) or :class:`LinkTimeout`
        (no COMMAND_ACK at all). ``reason_filter(severity, line)`` picks the STATUSTEXT lines that
        count as reasons (default: severity WARNING or worse); ``reason_grace_s`` (default: the
        adapter's) is how long a refusal waits for its reason.
        """
        name = _command_name(command)
        my_sys = self.conn.source_system
        now = self.conn.now_s  # the connection's clock, as every other wait of the adapter
        deadline = None if timeout_s is None else now() + max(0.0, timeout_s)
        attempts = 0
        last_result: int | None = None

        def ack_for_us(m: Any) -> bool:
            return int(m.command) == command and int(getattr(m, "target_system", 0)) in (0, my_sys)

        with (
            self.conn.expect("COMMAND_ACK", ack_for_us) as acks,
            self.conn.expect("STATUSTEXT") as texts,
        ):
            reasons = _Reasons(texts, reason_filter or _is_warning, now)
            while True:
                self._check_cancel(f"sending {name}")
                attempts += 1
                self.conn.send(self._command_message(command, params, attempts - 1))
                result = self._await_final_ack(acks, name)
                last_result = result
                if result == _ACCEPTED:
                    reasons.collect()
                    return CommandOutcome(name, attempts, tuple(reasons.lines))
                if result is not None:  # the reason may come just after the ACK
                    before = len(reasons.lines)
                    reasons.collect()
                    if len(reasons.lines) == before:
                        reasons.wait(
                            self.reason_grace_s if reason_grace_s is None else reason_grace_s
                        )
                final = result is not None and result not in _RETRYABLE
                if final or deadline is None or now() + retry_interval_s > deadline:
                    break
                if self.cancel is not None:
                    self.cancel.wait(retry_interval_s)  # checked at the top of the loop
                else:
                    time.sleep(retry_interval_s)
                reasons.collect()
        if last_result is None:
            raise LinkTimeout(
                f"COMMAND_ACK for {name}",
                self.ack_timeout_s,
                f"{attempts} attempt(s); {self.conn.describe_state()}",
            )
        raise CommandRejected(
            name, _RESULT_BY_VALUE.get(last_result, str(last_result)), tuple(reasons.lines), attempts
        )

    def _await_final_ack(self, acks: Any, name: str) -> int | None:
        """Result of the next final COMMAND_ACK (IN_PROGRESS extends the wait), None on timeout."""
        now = self.conn.now_s
        end = now() + self.ack_timeout_s
        while True:
            try:
                ack = acks.get(end - now(), f"COMMAND_ACK for {name}")
            except LinkTimeout:
                return None
            if int(ack.result) == _IN_PROGRESS:
                end = now() + self.ack_timeout_s
                continue
            return int(ack.result)

    # --- message rates and parameters ---

    def request_message_intervals(
        self,
        rates_hz: Mapping[str, float] | None = None,
        *,
        required: Collection[str] = REQUIRED_MESSAGES,
        min_rates_hz: Mapping[str, float] = MIN_MESSAGE_RATES_HZ,
        window_s: float = DEFAULT_RATE_WINDOW_S,
    ) -> RateReport:
        """Ask for each message at its rate (MAV_CMD_SET_MESSAGE_INTERVAL, 511), adapting to what
        the autopilot grants, then measure what it actually streams.

        A refusal (DENIED, FAILED, UNSUPPORTED) is retried at half the rate, down to the
        message's floor (``min_rates_hz``, default :data:`MIN_MESSAGE_RATES_HZ`); the
        autopilot's STATUSTEXT about it (which ArduPilot may send just after the ACK) is kept. A
        request without COMMAND_ACK is not retried. Then the messages received are counted for
        ``window_s`` (ArduPilot may stream a refused message at its own default rate).

        Returns a :class:`RateReport`. Raises :class:`StreamRefused` (a :class:`CommandRejected`,
        with the autopilot's texts) when a ``required`` message is not measured at its floor
        (within :data:`RATE_TOLERANCE`); optional messages are only reported.
        """
        rates = DEFAULT_MESSAGE_RATES_HZ if rates_hz is None else rates_hz
        if not all_finite(window_s) or window_s <= 0:
            raise LinkConfigError(f"window_s must be > 0 s, got {window_s!r}")
        plan: list[tuple[str, int, float, float]] = []
        for name, hz in rates.items():
            msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{name}", None)
            if msg_id is None:
                raise LinkConfigError(f"unknown MAVLink message {name!r}")
            if not all_finite(hz) or hz <= 0:
                raise LinkConfigError(f"rate for {name} must be > 0 Hz, got {hz!r}")
            floor = float(min_rates_hz.get(name, min(float(hz), 1.0)))
            if not all_finite(floor) or floor <= 0:
                raise LinkConfigError(f"minimum rate for {name} must be > 0 Hz, got {floor!r}")
            plan.append((name, int(msg_id), float(hz), min(floor, float(hz))))
        negotiated = [self._negotiate_rate(name, msg_id, hz, floor)
                      for name, msg_id, hz, floor in plan]
        t_window = self.conn.now_s()
        measured = self._measure_rates(window_s)
        report = RateReport(
            window_s=float(window_s),
            messages=tuple(
                MessageRate(
                    name=name,
                    msg_id=msg_id,
                    required=name in required,
                    requested_hz=hz,
                    min_hz=floor,
                    granted_hz=granted,
                    measured_hz=measured.get(name, 0.0),
                    attempts=attempts,
                    texts=texts,
                )
                for (name, msg_id, hz, floor), (granted, attempts, texts) in zip(
                    plan, negotiated, strict=True
                )
            ),
        )
        bad = report.unusable_required
        if bad:
            m = bad[0]
            if not self._heard_since(t_window):
                raise LinkTimeout(
                    f"{m.name} at a usable rate",
                    window_s,
                    f"{m.describe()}; and no vehicle heartbeat since: "
                    f"{self.conn.describe_state()}",
                )
            if m.granted_hz is not None:
                last = "NOT_STREAMED"  # accepted, but not (or too slowly) streamed
            else:
                last = m.attempts[-1].result if m.attempts else "NO_ACK"
            raise StreamRefused(
                m.name, last, m.texts, len(m.attempts), m.describe(), report=report
            )
        return report

    def _negotiate_rate(
        self, name: str, msg_id: int, hz: float, floor_hz: float
    ) -> tuple[float | None, tuple[RateAttempt, ...], tuple[str, ...]]:
        """Ask for ``hz``, halving on refusal down to ``floor_hz``: (granted, attempts, texts)."""
        id_text = re.compile(rf"\b{msg_id}\b")

        def about_it(severity: int, line: str) -> bool:  # some refusals name the id at INFO
            return _is_warning(severity, line) or bool(id_text.search(line))

        attempts: list[RateAttempt] = []
        texts: list[str] = []
        grace = self.reason_grace_s  # an autopilot that gave no reason once will not the next time
        for rate in _fallback_rates(hz, floor_hz):
            self._check_cancel(f"requesting the {name} rate")
            try:
                out = self.command_long(
                    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                    float(msg_id),
                    float(round(1e6 / rate)),
                    reason_filter=about_it,
                    reason_grace_s=grace,
                )
            except CommandRejected as e:
                attempts.append(RateAttempt(rate, e.result))
                texts.extend(t for t in e.reasons if t not in texts)
                if not e.reasons:
                    grace = 0.0
                continue
            except LinkTimeout:
                attempts.append(RateAttempt(rate, "NO_ACK"))
                break
            attempts.append(RateAttempt(rate, _RESULT_BY_VALUE[_ACCEPTED]))
            texts.extend(t for t in out.reasons if t not in texts)
            if rate != hz:
                log.info("%s: %g Hz refused, %g Hz granted", name, hz, rate)
            return rate, tuple(attempts), tuple(texts)
        log.info("%s: no rate granted (%s)", name, "; ".join(texts) or "no reason given")
        return None, tuple(attempts), tuple(texts)

    def _heard_since(self, t_s: float) -> bool:
        """Whether a vehicle heartbeat received after ``t_s`` (the connection's clock) is there or
        comes within the link timeout: the autopilot is talking, so what it does not do is its
        refusal, not a lost link."""

        def heard(s: TelemetrySnapshot) -> bool:
            return s.heartbeat is not None and s.heartbeat.t_rx_s > t_s

        try:
            self.conn.wait_until(
                lambda s: heard(s) or self._cancelled(),
                self.conn.link_timeout_s,
                "a vehicle HEARTBEAT",
            )
        except LinkTimeout:
            return False
        self._check_cancel("waiting for a vehicle HEARTBEAT")
        return True

    def _measure_rates(self, window_s: float) -> dict[str, float]:
        """Messages per second of each type received over the next ``window_s``.

        n messages in the window over the time from the last one before it to the last one in it
        (whole periods, so a 1 Hz stream reads 1 Hz, not 1 or 2), but over at least the window (a
        stream that stops early reads slow, not fast).
        """
        t0 = self.conn.now_s()
        before = self.conn.arrivals()
        try:
            self.conn.wait_until(lambda _s: self._cancelled(), window_s, "the rate measurement")
        except LinkTimeout:
            pass  # the window ran out: the normal end
        self._check_cancel("measuring the message rates")
        elapsed = self.conn.now_s() - t0
        if elapsed <= 0:  # a clock that does not move (an injected test clock)
            elapsed = window_s
        out = {}
        for name, (n, t_last) in self.conn.arrivals().items():
            n0, t0_last = before.get(name, (0, t0))
            span = t_last - t0_last if n0 > 0 else 0.0
            out[name] = (n - n0) / max(span, elapsed)
        return out

    def read_param(self, name: str, *, timeout_s: float = 1.0, attempts: int = 3) -> float:
        """Read one parameter with PARAM_REQUEST_READ; :class:`ParamUnavailable` if unanswered."""
        if not isinstance(name, str) or not _PARAM_NAME.match(name):
            raise LinkConfigError(f"bad parameter name {name!r}: 1-16 of A-Z, 0-9, _")
        if attempts < 1:
            raise LinkConfigError("attempts must be >= 1")
        ts, tc = self._target()
        req = mavlink.MAVLink_param_request_read_message(ts, tc, name.encode("ascii"), -1)
        with self.conn.expect("PARAM_VALUE", lambda m: _param_id(m) == name) as w:
            for _ in range(attempts):
                self.conn.send(req)
                try:
                    m = w.get(timeout_s, f"PARAM_VALUE {name}")
                except LinkTimeout:
                    continue
                value = float(m.param_value)
                if not math.isfinite(value):
                    raise ParamUnusable(name, f"the autopilot reports a non-finite value {value}")
                return value
        raise ParamUnavailable(
            name,
            f"no PARAM_VALUE after {attempts} request(s) of {timeout_s:.1f} s "
            f"(does this firmware have it?); {self.conn.describe_state()}",
        )

    def _read_optional(self, name: str, timeout_s: float, attempts: int) -> float | None:
        try:
            return self.read_param(name, timeout_s=timeout_s, attempts=attempts)
        except ParamUnavailable:
            return None

    def read_vehicle_params(self, *, timeout_s: float = 1.0, attempts: int = 3) -> VehicleParams:
        """Read WP_SPEED (required: it scales thrust), CRUISE_SPEED, the failsafe parameters and the
        GCS system id (MAV_GCS_SYSID from 4.7, SYSID_MYGCS before)."""
        wp = self.read_param("WP_SPEED", timeout_s=timeout_s, attempts=attempts)
        if wp <= 0:
            raise ParamUnusable(
                "WP_SPEED",
                f"is {wp}: thrust = speed / WP_SPEED needs WP_SPEED > 0; set it on the "
                "autopilot (e.g. 2.0 m/s)",
            )
        cruise = self._read_optional("CRUISE_SPEED", timeout_s, attempts)
        fs_en = self._read_optional("FS_GCS_ENABLE", timeout_s, attempts)
        fs_gcs_to = self._read_optional("FS_GCS_TIMEOUT", timeout_s, attempts)
        fs_to = self._read_optional("FS_TIMEOUT", timeout_s, attempts)
        gcs = self._read_optional("MAV_GCS_SYSID", timeout_s, 1)
        if gcs is None:
            gcs = self._read_optional("SYSID_MYGCS", timeout_s, 1)
        params = VehicleParams(
            wp_speed_m_s=wp,
            cruise_speed_m_s=cruise,
            fs_gcs_enable=None if fs_en is None else round(fs_en),
            fs_gcs_timeout_s=fs_gcs_to,
            fs_timeout_s=fs_to,
            gcs_sysid=None if gcs is None else round(gcs),
        )
        self.vehicle_params = params
        self._wp_speed_m_s = wp
        return params

    @property
    def wp_speed_m_s(self) -> float | None:
        """WP_SPEED (m/s) used to scale thrust; None until read or set."""
        return self._wp_speed_m_s

    def set_wp_speed(self, wp_speed_m_s: float) -> None:
        """Use a known WP_SPEED without reading it (e.g. from a config that was checked)."""
        if not all_finite(wp_speed_m_s) or wp_speed_m_s <= 0:
            raise LinkConfigError(f"wp_speed_m_s must be > 0, got {wp_speed_m_s!r}")
        self._wp_speed_m_s = float(wp_speed_m_s)

    def set_param(self, name: str, value: float, *, timeout_s: float = 1.0,
                  attempts: int = 3) -> float:
        """PARAM_SET (as REAL32, which ArduPilot converts to the parameter's type) and wait for
        the PARAM_VALUE it answers with; :class:`ParamUnusable` when the value it reports is not
        ``value`` (ArduPilot keeps an out-of-range value out), :class:`ParamUnavailable` when it
        never answers (no such parameter)."""
        if not isinstance(name, str) or not _PARAM_NAME.match(name):
            raise LinkConfigError(f"bad parameter name {name!r}: 1-16 of A-Z, 0-9, _")
        if not all_finite(value):
            raise LinkConfigError(f"parameter {name}: value must be finite, got {value!r}")
        ts, tc = self._target()
        msg = mavlink.MAVLink_param_set_message(ts, tc, name.encode("ascii"), float(value),
                                                mavlink.MAV_PARAM_TYPE_REAL32)
        with self.conn.expect("PARAM_VALUE", lambda m: _param_id(m) == name) as w:
            for _ in range(attempts):
                self.conn.send(msg)
                try:
                    got = float(w.get(timeout_s, f"PARAM_VALUE {name}").param_value)
                except LinkTimeout:
                    continue
                if not math.isclose(got, float(value), rel_tol=1e-5, abs_tol=1e-6):
                    raise ParamUnusable(name, f"set to {value:g}, the autopilot reports {got:g}")
                return got
        raise ParamUnavailable(name, f"no PARAM_VALUE after {attempts} PARAM_SET(s) of "
                                     f"{timeout_s:.1f} s (does this firmware have it?)")

    def check_precland(self, *, timeout_s: float = 1.0, attempts: int = 3) -> dict[str, float]:
        """Read PLND_ENABLED, PLND_TYPE and PLND_ORIENT; :class:`ParamUnusable` naming every one
        that is not what DOCK mode needs (:data:`PLND_REQUIRED`). They take effect at boot, so
        they are not written here: the message says to set them and restart the autopilot."""
        values: dict[str, float] = {}
        wrong: list[str] = []
        for name, (want, why) in PLND_REQUIRED.items():
            try:
                values[name] = self.read_param(name, timeout_s=timeout_s, attempts=attempts)
            except ParamUnavailable:
                raise ParamUnusable(name, "not answered: DOCK mode needs a firmware built with "
                                          "precision landing (AC_PrecLand)") from None
            if round(values[name]) != round(want):
                wrong.append(f"{name}={want:g} ({why}; it is {values[name]:g})")
        if wrong:
            first = next(n for n in PLND_REQUIRED if round(values[n]) != round(PLND_REQUIRED[n][0]))
            raise ParamUnusable(first, "DOCK mode output needs " + ", ".join(wrong)
                                + "; they take effect at boot: set them, then restart the autopilot")
        return values

    def set_dock(self, speed_m_s: float, stop_dist_m: float) -> None:
        """DOCK_SPEED and DOCK_STOP_DIST (both read by DOCK when it is entered or each loop)."""
        self.set_param("DOCK_SPEED", speed_m_s)
        self.set_param("DOCK_STOP_DIST", stop_dist_m)

    def set_dock_direction(self, azimuth_ned_rad: float) -> None:
        """DOCK's heading correction along an approach direction: DOCK_HDG_CORR_EN = 1 and
        DOCK_DIR = the azimuth in compass degrees [0, 360) (DOCK reads both when it is entered).
        Beyond 3 m DOCK then steers at a point on the approach line short of the dock by
        DOCK_HDG_CORR_WT x the along-line distance, which brings the rover onto that line."""
        self.set_param("DOCK_DIR", math.degrees(azimuth_ned_rad) % 360.0)
        self.set_param("DOCK_HDG_CORR_EN", 1)

    def send_landing_target(self, bearing_left_rad: float, below_rad: float,
                            distance_m: float) -> LandingTargetSent:
        """One LANDING_TARGET in MAV_FRAME_BODY_FRD with ``position_valid = 0`` (one write):
        ``angle_x = -bearing_left_rad`` (ArduPilot: + to the right, our bearing: + to the left),
        ``angle_y = below_rad`` (+ below the camera axis), ``distance`` in m (mandatory without a
        rangefinder). :class:`InvalidSetpoint` for a non-finite value or a distance <= 0."""
        if not all_finite(bearing_left_rad, below_rad, distance_m) or distance_m <= 0:
            raise InvalidSetpoint(f"LANDING_TARGET needs finite angles and a distance > 0, got "
                                  f"{bearing_left_rad!r}, {below_rad!r}, {distance_m!r}")
        t_us = int(time.time() * 1e6)
        msg = mavlink.MAVLink_landing_target_message(
            t_us, 0, mavlink.MAV_FRAME_BODY_FRD, -float(bearing_left_rad), float(below_rad),
            float(distance_m), 0.0, 0.0, type=mavlink.LANDING_TARGET_TYPE_VISION_OTHER,
            position_valid=0)
        self.conn.send(msg)
        return LandingTargetSent(-float(bearing_left_rad), float(below_rad), float(distance_m), t_us)

    # --- modes and arming ---

    def set_mode(
        self,
        mode: RoverMode | int,
        *,
        timeout_s: float = 30.0,
        retry_interval_s: float = 1.0,
        confirm_timeout_s: float = 3.0,
    ) -> CommandOutcome:
        """Change mode (MAV_CMD_DO_SET_MODE, param1 = 1, param2 = mode), retrying refusals until
        ``timeout_s``, then wait for the heartbeat to show it."""
        m = int(mode)
        with self.conn.expect("STATUSTEXT") as texts:
            out = self.command_long(
                mavlink.MAV_CMD_DO_SET_MODE,
                1.0,
                float(m),
                timeout_s=timeout_s,
                retry_interval_s=retry_interval_s,
            )
            self._confirm(
                lambda: self.wait_mode(m, confirm_timeout_s),
                f"mode {_mode_name(m)}",
                confirm_timeout_s,
                texts,
            )
        return out

    def set_guided(self, **kw: float) -> CommandOutcome:
        """Enter GUIDED (15); a freshly booted vehicle refuses until it has a position estimate."""
        return self.set_mode(RoverMode.GUIDED, **kw)

    def hold(self, **kw: float) -> CommandOutcome:
        """Enter HOLD (4) and wait for it (blocking; the tick uses :meth:`request_hold`)."""
        return self.set_mode(RoverMode.HOLD, **kw)

    def request_mode(self, mode: RoverMode | int) -> None:
        """Ask for a mode once without waiting (non-blocking)."""
        self.send_command_nowait(mavlink.MAV_CMD_DO_SET_MODE, 1.0, float(int(mode)))

    def request_hold(self) -> None:
        """Ask for HOLD once without waiting (non-blocking)."""
        self.request_mode(RoverMode.HOLD)

    def arm(
        self,
        *,
        timeout_s: float = 60.0,
        retry_interval_s: float = 2.0,
        confirm_timeout_s: float = 3.0,
    ) -> CommandOutcome:
        """Arm (MAV_CMD_COMPONENT_ARM_DISARM, param1 = 1), retrying while pre-arm checks fail (the
        EKF needs tens of seconds after boot); :class:`CommandRejected` lists "PreArm:" reasons."""
        with self.conn.expect("STATUSTEXT") as texts:
            out = self.command_long(
                mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                1.0,
                timeout_s=timeout_s,
                retry_interval_s=retry_interval_s,
            )
            self._confirm(
                lambda: self.wait_armed(confirm_timeout_s), "armed", confirm_timeout_s, texts
            )
        return out

    def _confirm(
        self, wait: Callable[[], VehicleHeartbeat], what: str, timeout_s: float, texts: Any
    ) -> None:
        """Run ``wait`` (a heartbeat confirmation); a timeout while heartbeats keep coming is the
        autopilot's refusal (:class:`NotConfirmed`), not a lost link."""
        t_start = self.conn.now_s()
        try:
            wait()
        except LinkTimeout:
            hb = self.conn.snapshot().heartbeat
            if hb is None or hb.t_rx_s <= t_start:  # not one heartbeat during the wait
                raise
            seen = (f"it reports mode {_mode_name(hb.value.custom_mode)}, "
                    f"{'armed' if hb.value.armed else 'disarmed'}")
            reasons = _Reasons(texts, _is_warning, self.conn.now_s)
            reasons.collect()
            raise NotConfirmed(what, timeout_s, seen, tuple(reasons.lines)) from None

    def disarm(self, *, timeout_s: float = 5.0, confirm_timeout_s: float = 3.0) -> CommandOutcome:
        """Disarm (param1 = 0)."""
        out = self.command_long(
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, timeout_s=timeout_s, retry_interval_s=0.5
        )
        self.wait_disarmed(confirm_timeout_s)
        return out

    # --- the command (non-blocking) ---

    def _attitude_target(self, yaw_rate_ned_rad_s: float, thrust: float) -> Any:
        ts, tc = self._target()
        return mavlink.MAVLink_set_attitude_target_message(
            self.conn.time_boot_ms(),
            ts,
            tc,
            SET_ATTITUDE_TARGET_TYPE_MASK,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            float(yaw_rate_ned_rad_s),
            float(thrust),
        )

    def send_steering(
        self, delta_rad: float, speed_cmd_m_s: float, speed_est_m_s: float
    ) -> SteeringSetpoint:
        """Send steering angle and speed as SET_ATTITUDE_TARGET (turn rate + thrust); one write.

        ``body_yaw_rate = +(V / l_a) tan(delta)`` with V = ``speed_est_m_s`` (the turn rate a
        car-like vehicle gets at its actual speed), ``delta`` clamped to ``max_steer_rad``;
        ``thrust = speed_cmd_m_s / WP_SPEED`` clamped to [-1, 1]. Both speeds are clamped to
        +-``max_speed_m_s`` first, so the turn rate sent never exceeds
        ``max_speed_m_s / l_a * tan(max_steer_rad)`` whatever the inputs (a wrong speed reading
        must not become a wild turn rate). A non-finite input sends :meth:`stop` instead and
        raises :class:`InvalidSetpoint`.
        """
        if not all_finite(delta_rad, speed_cmd_m_s, speed_est_m_s):
            what = (
                f"non-finite setpoint (delta={delta_rad!r} rad, speed_cmd={speed_cmd_m_s!r} m/s, "
                f"speed_est={speed_est_m_s!r} m/s)"
            )
            try:
                self.stop()
            except LinkDown as e:
                raise InvalidSetpoint(f"{what}; the stop could not be sent either: {e}") from e
            raise InvalidSetpoint(f"{what}: sent a stop instead")
        wp = self._wp_speed_m_s
        if wp is None:
            raise ParamUnavailable("WP_SPEED", "not read yet: call read_vehicle_params() first")
        delta = float(delta_rad)
        steer_clamped = abs(delta) > self.max_steer_rad
        delta = max(-self.max_steer_rad, min(self.max_steer_rad, delta))
        v_max = self.max_speed_m_s
        speed_est = max(-v_max, min(v_max, float(speed_est_m_s)))
        speed_cmd = max(-v_max, min(v_max, float(speed_cmd_m_s)))
        rate = frames.yaw_rate_from_steering(delta, speed_est, self.wheelbase_m)
        thrust = frames.thrust_from_speed(speed_cmd, wp)
        msg = self._attitude_target(rate, thrust)
        self.conn.send(msg)
        return SteeringSetpoint(
            delta_rad=delta,
            speed_cmd_m_s=speed_cmd,
            speed_est_m_s=speed_est,
            yaw_rate_ned_rad_s=rate,
            thrust=thrust,
            steer_clamped=steer_clamped,
            thrust_clamped=abs(float(speed_cmd_m_s)) > min(wp, v_max),
            time_boot_ms=int(msg.time_boot_ms),
        )

    def stop(self) -> SteeringSetpoint:
        """Zero turn rate, zero thrust (GUIDED brings the rover to a stop); one write."""
        msg = self._attitude_target(0.0, 0.0)
        self.conn.send(msg)
        return SteeringSetpoint(0.0, 0.0, 0.0, 0.0, 0.0, False, False, int(msg.time_boot_ms))


def _param_id(m: Any) -> str:
    pid = m.param_id
    if isinstance(pid, bytes | bytearray):
        pid = pid.decode("ascii", "replace")
    return str(pid).split("\x00", 1)[0]


def _mode_name(m: int) -> str:
    try:
        return RoverMode(m).name
    except ValueError:
        return str(m)


def _is_warning(severity: int, _line: str) -> bool:
    """A STATUSTEXT of severity WARNING or worse: the lines that explain a refusal."""
    return severity <= _REASON_MAX_SEVERITY


class _Reasons:
    """The autopilot's STATUSTEXT lines that explain a command, from a waiter on STATUSTEXT:
    chunks joined into lines, kept when ``accept(severity, line)``, each line once; ``clock`` is
    the connection's (its receive stamps')."""

    def __init__(self, waiter: Any, accept: Callable[[int, str], bool],
                 clock: Callable[[], float]) -> None:
        self._waiter = waiter
        self._accept = accept
        self._clock = clock
        self._joiner = StatusTextJoiner()
        self.lines: list[str] = []

    def _take(self, m: Any) -> bool:
        """True when ``m`` completed a new line that counts."""
        got = self._joiner.add(m)
        if got is None:
            return False
        severity, line = got[0], got[1].strip()
        if not line or line in self.lines or not self._accept(severity, line):
            return False
        self.lines.append(line)
        return True

    def collect(self) -> None:
        """Take every line already received."""
        for m in self._waiter.drain():
            self._take(m)

    def wait(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for one more line that counts, then take what came with it."""
        end = self._clock() + timeout_s
        while timeout_s > 0:
            try:
                m = self._waiter.get(max(0.0, end - self._clock()), "STATUSTEXT")
            except LinkTimeout:
                return
            if self._take(m):
                self.collect()
                return




__all__ = [
    "DEFAULT_MESSAGE_RATES_HZ",
    "DEFAULT_RATE_WINDOW_S",
    "MIN_MESSAGE_RATES_HZ",
    "RATE_TOLERANCE",
    "REQUIRED_MESSAGES",
    "SET_ATTITUDE_TARGET_TYPE_MASK",
    "ArduPilotRover",
    "CommandOutcome",
    "MessageRate",
    "RateAttempt",
    "RateReport",
    "RoverMode",
    "SteeringSetpoint",
    "VehicleParams",
]
