"""Simulated time, a scripted rover world, and fakes of the link and the camera for the Runtime tests.

Everything runs on one simulated clock (:class:`SimClock`); nothing sleeps. Time moves only when
the code under test waits:

* the runtime's loop waits with ``stop_event.wait(delay)``: :class:`SimStopEvent` advances the world
  by ``delay`` instead of sleeping (and sets itself at a scripted time);
* the link's blocking waits (``wait_until``, a :class:`FakeWaiter`'s ``get``) advance the world
  until the awaited message arrives or the timeout passes;
* a scripted stall in :meth:`FakeConnection.snapshot` advances it by the stall (a slow tick).

The seam is the connection: :class:`FakeConnection` implements what ``Runtime`` and the real
:class:`~lqd_hil.link.ardupilot.ArduPilotRover` use of
:class:`~lqd_hil.link.connection.MavlinkConnection` (open, send, expect, wait_until, snapshot,
link_alive, status, describe_state, time_boot_ms, identities, now_s, arrivals, history). The real
ArduPilotRover builds the
real MAVLink messages; :class:`World` plays the ArduPilot Rover behind the link (it answers
COMMAND_LONG with COMMAND_ACK and a STATUSTEXT reason on refusals, PARAM_REQUEST_READ with
PARAM_VALUE, obeys SET_ATTITUDE_TARGET only in GUIDED while armed, stops 3 s after the last
setpoint, brakes in HOLD) and the camera (a pinhole bearing of the pylon computed from the truth,
here, independently of :mod:`lqd_hil.link.frames`).

Every message the runtime tries to send is recorded (:attr:`FakeConnection.sent`) with the
simulated time and what became of it: ``delivered``, ``lost`` (link blacked out: the transport is
open but nothing passes) or ``raised`` (transport closed: :class:`LinkDown`).

Faults are windows ``(t_start_s, t_end_s)`` on the simulated clock, set on the world before the run.
"""

from __future__ import annotations

import math
import os
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, cast

# the parameters the link tests' fake rover answers, and STATUSTEXT split as ArduPilot does
from link.fake_autopilot import ROVER_PARAMS, statustext_chunks

from lqd_hil.config import Config
from lqd_hil.flightlog.record import TickRecord
from lqd_hil.flightlog.writer import FlightLogWriter
from lqd_hil.link.connection import LinkStatus, MavlinkConnection
from lqd_hil.link.errors import LinkDown, LinkTimeout
from lqd_hil.link.telemetry import (
    Attitude,
    LocalPositionNed,
    Stamped,
    TelemetryHistory,
    TelemetrySnapshot,
    TelemetryStore,
    VehicleHeartbeat,
    VfrHud,
)
from lqd_hil.runtime.runner import RunOutcome, Runtime
from lqd_hil.runtime.vision_worker import DetectionWorker, Sighting
from lqd_hil.vision.segmentation import Detection

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import all as mavlink

INF = math.inf
#: Start of the simulated clock (the world's t0; not 0, so that run time and clock time differ).
T0_S = 100.0
#: When the tests inject their fault: start-up takes ~3.3 s (1 s of it counts the streamed
#: messages), acquisition ~0.1 s, so this is about 3.5 s into the approach (the rover ~1 m on its
#: way, 4 m from the pylon).
T_FAULT_S = T0_S + 7.0
Window = tuple[float, float]

# ArduPilot Rover identities and numbers (docs/ardupilot.md), spelled out here rather than imported from
# lqd_hil so that the fake autopilot checks what the runtime puts on the wire.
VEHICLE_SYSID = 1
VEHICLE_COMPID = 1
MODE_MANUAL = 0
MODE_HOLD = 4
MODE_GUIDED = 15
GUIDED_SETPOINT_TIMEOUT_S = 3.0
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
SAFETY_ARMED = 128
CUSTOM_MODE_ENABLED = 1
# Camera: the default 640x480, 60 deg horizontal field of view (CONVENTIONS.md).
CAM_CX_PX = 319.5
CAM_FX_PX = 320.0 / math.tan(math.radians(30.0))
CAM_HALF_VIEW_RAD = math.radians(30.0)
#: What the companion receives, and how often (until a request changes a rate): the rates the
#: runtime asks for, the 1 Hz heartbeat, a 30 fps camera.
STREAM_PERIODS_S = {"attitude": 1 / 50, "vfr_hud": 1 / 20, "local_position": 1 / 20,
                    "heartbeat": 1.0, "frame": 1 / 30}
#: The world's streams by MAVLink message name (what MAV_CMD_SET_MESSAGE_INTERVAL can change).
STREAM_OF_MESSAGE = {"ATTITUDE": "attitude", "VFR_HUD": "vfr_hud",
                     "LOCAL_POSITION_NED": "local_position", "HEARTBEAT": "heartbeat"}
MESSAGE_OF_STREAM = {v: k for k, v in STREAM_OF_MESSAGE.items()}
#: ArduPilot's refusal of a rate faster than its loop allows (Rover: 50 Hz loop, so about 40 Hz).
TOO_FAST = "Requested rate for message ID {id} too fast. Increase SCHED_LOOP_RATE"


class SimulationOverrun(AssertionError):
    """The code under test kept waiting past the world's time limit (it would hang for real)."""


def _in(windows: list[Window], t: float) -> bool:
    return any(a <= t < b for a, b in windows)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True, slots=True)
class Tamper:
    """A hostile autopilot or camera: while ``t_start_s <= t < t_end_s``, every ``message`` the
    companion would receive goes through ``fn`` first.

    ``message`` is a MAVLink type the world sends (``ATTITUDE``, ``VFR_HUD``,
    ``LOCAL_POSITION_NED``, ``HEARTBEAT``, ``COMMAND_ACK``, ``PARAM_VALUE``, ``STATUSTEXT``) or
    ``FRAME`` (the camera's :class:`~lqd_hil.vision.segmentation.Detection`). ``fn`` returns the
    changed message (a MAVLink message may be changed in place: its fields are plain attributes)
    or None: the message never arrives. A changed MAVLink message crosses the wire (packed and
    decoded: float32 fields, integer ranges) and the companion's telemetry parsing
    (:class:`~lqd_hil.link.telemetry.TelemetryStore`, which drops non-finite values), so the
    runtime sees what a real link would hand it.
    """

    message: str
    t_start_s: float
    t_end_s: float
    fn: Callable[[Any], Any | None]


_WIRE = mavlink.MAVLink(None, srcSystem=VEHICLE_SYSID, srcComponent=VEHICLE_COMPID)


def over_the_wire(msg: Any) -> Any:
    """``msg`` as the companion decodes it after sending it over MAVLink 2 (raises when a field
    does not fit its wire type: a test script asking for what no autopilot can send)."""
    return _WIRE.decode(bytearray(msg.pack(_WIRE)))


class SimClock:
    """The simulated monotonic clock (seconds); only :class:`World` moves it."""

    def __init__(self, t0_s: float) -> None:
        self.t = t0_s

    def __call__(self) -> float:
        return self.t


@dataclass(frozen=True, slots=True)
class Sent:
    """One message the runtime tried to send, at ``t_s`` on the simulated clock."""

    t_s: float
    msg_type: str
    outcome: str  # "delivered", "lost" (blackout) or "raised" (LinkDown: transport closed)
    yaw_rate_ned_rad_s: float | None = None  # SET_ATTITUDE_TARGET body_yaw_rate
    thrust: float | None = None  # SET_ATTITUDE_TARGET thrust
    command: int | None = None  # COMMAND_LONG command
    params: tuple[float, ...] = ()

    @property
    def is_setpoint(self) -> bool:
        return self.msg_type == "SET_ATTITUDE_TARGET"

    @property
    def is_stop(self) -> bool:
        """A stop setpoint: zero turn rate and zero thrust."""
        return self.is_setpoint and self.thrust == 0.0 and self.yaw_rate_ned_rad_s == 0.0

    @property
    def is_driving(self) -> bool:
        return self.is_setpoint and not self.is_stop

    @property
    def mode_requested(self) -> int | None:
        """The mode of a MAV_CMD_DO_SET_MODE, else None."""
        if self.command == MAV_CMD_DO_SET_MODE:
            return round(self.params[1])
        return None


@dataclass(slots=True)
class _Frame:
    sighting: Sighting
    t_available_s: float


@dataclass(slots=True)
class World:
    """The rover, its autopilot and its camera, in simulated time (NED, CONVENTIONS.md).

    Vehicle: front-axle point moving along its heading; the turn rate is the commanded
    body_yaw_rate, the speed follows ``thrust * WP_SPEED`` with time constant ``speed_tau_s``.
    Streams (received by the companion unless a fault window says otherwise): ATTITUDE at 50 Hz,
    VFR_HUD and LOCAL_POSITION_NED at 20 Hz (``stream_hz`` overrides these defaults; 0: not
    streamed), HEARTBEAT at 1 Hz (first at ``t0_s + heartbeat_offset_s``); camera frames at 30 Hz,
    each available ``vision_latency_s`` after its capture.

    MAV_CMD_SET_MESSAGE_INTERVAL: accepted, and the stream follows the new rate, unless
    ``interval_limits[name] = (fastest_hz, reason)`` refuses a faster rate (DENIED, then the
    reason as a STATUSTEXT ``refusal_text_delay_s`` after the ACK, as ArduPilot does; fastest 0:
    every rate refused); a name in ``ignore_intervals`` is accepted without changing its stream.
    """

    t0_s: float = T0_S
    pylon_north_m: float = 5.0
    pylon_east_m: float = 0.0
    north_m: float = 0.0
    east_m: float = 0.0
    yaw_ned_rad: float = 0.0
    speed_m_s: float = 0.0
    speed_tau_s: float = 0.2
    heartbeat_offset_s: float = 0.3
    vision_latency_s: float = 0.05
    max_duration_s: float = 300.0  # a run still going after this much simulated time is a hang
    # --- faults (windows on the simulated clock) ---
    blackout: list[Window] = field(default_factory=list)  # nothing passes; transport stays open
    cable_out: list[Window] = field(default_factory=list)  # transport closed: sends raise LinkDown
    telemetry_gap: list[Window] = field(default_factory=list)  # no ATTITUDE, no VFR_HUD
    heartbeat_gap: list[Window] = field(default_factory=list)  # no vehicle HEARTBEAT
    occluded: list[Window] = field(default_factory=list)  # camera frames without the pylon
    clipped: list[Window] = field(default_factory=list)  # detections with edges_clipped
    slow_frames: list[tuple[float, float, float]] = field(default_factory=list)  # (t0, t1, latency)
    # wrong telemetry: (t0, t1, value) sent instead of the truth; speed_scale: (t0, t1, factor)
    bad_speed: list[tuple[float, float, float]] = field(default_factory=list)  # VFR_HUD groundspeed
    bad_yaw_rate: list[tuple[float, float, float]] = field(default_factory=list)  # ATTITUDE yawspeed
    speed_scale: list[tuple[float, float, float]] = field(default_factory=list)
    write_failure_at_s: float | None = None  # the first send at or after this raises LinkDown ...
    reconnect_after_s: float = 1.0  # ... and the transport is closed this long
    open_failures: int = 0  # the first open() calls that fail
    refuse_modes: dict[int, str] = field(default_factory=dict)  # mode -> STATUSTEXT reason
    refuse_arm: str | None = None  # STATUSTEXT reason of an arming refusal
    ignore_modes: set[int] = field(default_factory=set)  # modes accepted but never entered
    ignore_arm: bool = False  # arming accepted but never done
    stream_hz: dict[str, float] = field(default_factory=dict)  # stream name -> default rate
    interval_limits: dict[str, tuple[float, str]] = field(default_factory=dict)
    ignore_intervals: set[str] = field(default_factory=set)
    refusal_text_delay_s: float = 0.05
    params: dict[str, float] = field(default_factory=lambda: dict(ROVER_PARAMS))
    # --- a hostile autopilot and camera: generic hooks ---
    tamper: list[Tamper] = field(default_factory=list)  # messages / detections changed or dropped
    actions: list[tuple[float, Callable[[World], None]]] = field(default_factory=list)  # (t, do)
    # --- link and autopilot state ---
    link_opened: bool = False  # the companion has opened its end (nothing is received before)
    mode: int = MODE_MANUAL
    armed: bool = False
    setpoint: tuple[float, float] = (0.0, 0.0)  # (body_yaw_rate, thrust) in force
    t_setpoint_s: float = -INF
    # --- what the companion has received ---
    attitude: Stamped[Attitude] | None = None
    vfr_hud: Stamped[VfrHud] | None = None
    local_position: Stamped[LocalPositionNed] | None = None
    heartbeat: Stamped[VehicleHeartbeat] | None = None
    received: dict[str, tuple[int, float]] = field(default_factory=dict)  # name -> (count, last t)
    history: TelemetryHistory = field(default_factory=TelemetryHistory)
    interval_requests: list[tuple[float, str, float]] = field(default_factory=list)  # (t, name, Hz)
    deliver: Callable[[Any], None] | None = None  # hands a late message to the companion
    pending: list[tuple[float, Any]] = field(default_factory=list)  # (t, message) not yet sent
    heartbeat_times: list[float] = field(default_factory=list)
    track: list[tuple[float, float, int]] = field(default_factory=list)  # (t, speed, mode), 20 Hz
    clock: SimClock = field(init=False)
    frames: deque[_Frame] = field(init=False)
    _next_n: dict[str, int] = field(init=False)
    _next_t: dict[str, float] = field(init=False)  # when each stream's next message is due
    _period: dict[str, float] = field(init=False)
    _anchor: dict[str, float] = field(init=False)
    _wire: TelemetryStore = field(init=False)  # the companion's parsing of tampered telemetry
    _frame_id: int = 0

    def __post_init__(self) -> None:
        self.clock = SimClock(self.t0_s)
        self.frames = deque(maxlen=16)
        self._next_n = dict.fromkeys(STREAM_PERIODS_S, 0)
        self._period = dict(STREAM_PERIODS_S)
        for name, hz in self.stream_hz.items():
            self._period[name] = 1.0 / hz if hz > 0 else INF
        self._anchor = {k: self.t0_s + (self.heartbeat_offset_s if k == "heartbeat" else 0.0)
                        for k in STREAM_PERIODS_S}
        self._wire = TelemetryStore()
        self._next_t = {k: self._stream_time(k, 0) for k in STREAM_PERIODS_S}
        self.actions = sorted(self.actions, key=lambda a: a[0])

    # ---- time ----------------------------------------------------------------------------------
    def _stream_time(self, name: str, n: int) -> float:
        period = self._period[name]
        return INF if period == INF else self._anchor[name] + n * period

    def set_stream_rate(self, name: str, hz: float, t_s: float) -> None:
        """The stream ``name`` from ``t_s`` on at ``hz`` (its next message one period later)."""
        period = 1.0 / hz
        if period != self._period[name]:
            self._period[name], self._anchor[name], self._next_n[name] = period, t_s, 1
            self._next_t[name] = self._stream_time(name, 1)

    def next_event_s(self) -> float:
        t_pending = min((t for t, _ in self.pending), default=INF)
        t_action = self.actions[0][0] if self.actions else INF
        return min(t_pending, t_action, *self._next_t.values())

    def _deliver_pending(self, t_s: float) -> None:
        due = [p for p in self.pending if p[0] <= t_s]
        if not due:
            return
        self.pending = [p for p in self.pending if p[0] > t_s]
        for t, msg in sorted(due, key=lambda p: p[0]):
            if self.passes(t) and self.deliver is not None:
                msg = self.tampered(msg, t)
                if msg is None:
                    continue
                self._count(msg.get_type())
                self.deliver(msg)

    def _active(self, message: str, t_s: float) -> list[Tamper]:
        return [x for x in self.tamper if x.message == message and x.t_start_s <= t_s < x.t_end_s]

    def tampered(self, msg: Any, t_s: float) -> Any | None:
        """``msg`` as the companion receives it at ``t_s`` through the active :attr:`tamper`
        entries for its type (None: dropped); unchanged when none applies."""
        active = self._active(msg.get_type(), t_s)
        for x in active:
            msg = x.fn(msg)
            if msg is None:
                return None
        return over_the_wire(msg) if active else msg

    def _count(self, mavlink_name: str) -> None:
        n = self.received.get(mavlink_name, (0, 0.0))[0]
        self.received[mavlink_name] = (n + 1, self.clock.t)

    def advance_to(self, t_end_s: float) -> None:
        """Run the world up to ``t_end_s`` (emitting every stream message due on the way)."""
        if t_end_s > self.t0_s + self.max_duration_s:
            raise SimulationOverrun(
                f"still running after {self.max_duration_s:.0f} s of simulated time (a hang?)")
        while (t_next := self.next_event_s()) <= t_end_s:
            self._integrate(t_next)
            while self.actions and self.actions[0][0] <= t_next:
                self.actions.pop(0)[1](self)
            self._deliver_pending(t_next)
            for name, n in self._next_n.items():
                if self._next_t[name] <= t_next:
                    self._next_n[name] = n + 1
                    self._next_t[name] = self._stream_time(name, n + 1)
                    self._emit(name, t_next)
        self._integrate(max(t_end_s, self.clock.t))

    def advance(self, dt_s: float) -> None:
        self.advance_to(self.clock.t + max(0.0, dt_s))

    def _integrate(self, t_s: float) -> None:
        h = t_s - self.clock.t
        if h > 0:
            rate, thrust = self._drive(self.clock.t)
            v_target = thrust * self.wp_speed_m_s()
            self.speed_m_s += (v_target - self.speed_m_s) * (1.0 - math.exp(-h / self.speed_tau_s))
            if abs(self.speed_m_s) < 1e-9:
                rate = 0.0  # a car-like vehicle at rest does not turn
            self.north_m += self.speed_m_s * math.cos(self.yaw_ned_rad) * h
            self.east_m += self.speed_m_s * math.sin(self.yaw_ned_rad) * h
            self.yaw_ned_rad = _wrap(self.yaw_ned_rad + rate * h)
        self.clock.t = max(self.clock.t, t_s)

    def wp_speed_m_s(self) -> float:
        """The WP_SPEED the autopilot drives with: its parameter, or Rover's default while the
        parameter is missing or unusable (the runtime refuses such a value before it drives)."""
        wp = self.params.get("WP_SPEED", math.nan)
        return wp if math.isfinite(wp) and wp > 0 else ROVER_PARAMS["WP_SPEED"]

    def _drive(self, t_s: float) -> tuple[float, float]:
        """What the autopilot drives with: the setpoint in GUIDED (zero 3 s after the last one)."""
        if self.mode != MODE_GUIDED or not self.armed:
            return 0.0, 0.0
        if t_s - self.t_setpoint_s > GUIDED_SETPOINT_TIMEOUT_S:
            return 0.0, 0.0  # "target not received last 3secs, stopping"
        return self.setpoint

    # ---- link state ----------------------------------------------------------------------------
    def transport_open(self, t_s: float) -> bool:
        return not _in(self.cable_out, t_s)

    def passes(self, t_s: float) -> bool:
        """Whether a message sent at ``t_s`` gets through (either way)."""
        return self.link_opened and self.transport_open(t_s) and not _in(self.blackout, t_s)

    # ---- streams -------------------------------------------------------------------------------
    def _emit(self, name: str, t: float) -> None:
        if name == "frame":
            self._capture(t)
            return
        if name == "vfr_hud":
            self.track.append((t, self.speed_m_s, self.mode))
        if not self.passes(t):
            return
        gap = self.heartbeat_gap if name == "heartbeat" else self.telemetry_gap
        if _in(gap, t):
            return
        boot_ms = round((t - self.t0_s) * 1000.0)
        value = self._truth(name, t, boot_ms)
        mtype = MESSAGE_OF_STREAM[name]
        if self.tamper and self._active(mtype, t):
            msg = self.tampered(_as_mavlink(value), t)
            if msg is None:
                return  # dropped: never received
            self._count(mtype)
            if not self._wire.update(msg, t):
                return  # received, rejected by the companion's parsing (a non-finite value)
            stamped = getattr(self._wire.snapshot(), name)
            assert stamped is not None
            value = stamped.value
        else:
            self._count(mtype)
        if name == "attitude":
            self.attitude = Stamped(value, t)
            self.history.add_attitude(t, value.yaw_ned_rad, value.yaw_rate_ned_rad_s,
                                      value.time_boot_ms)
        elif name == "vfr_hud":
            self.vfr_hud = Stamped(value, t)
        elif name == "local_position":
            self.local_position = Stamped(value, t)
            self.history.add_velocity(t, value.v_north_m_s, value.v_east_m_s)
        else:
            self.heartbeat = Stamped(value, t)
            self.heartbeat_times.append(t)

    def _truth(self, name: str, t: float, boot_ms: int) -> Any:
        """The stream message ``name`` at ``t`` as an honest autopilot reports it (less the
        scripted wrong values of ``bad_speed``, ``bad_yaw_rate``, ``speed_scale``)."""
        if name == "attitude":
            rate, _ = self._drive(t)
            rate = rate if abs(self.speed_m_s) >= 1e-9 else 0.0
            rate = next((v for a, b, v in self.bad_yaw_rate if a <= t < b), rate)
            return Attitude(0.0, 0.0, self.yaw_ned_rad, 0.0, 0.0, rate, boot_ms)
        if name == "vfr_hud":
            heading = round(math.degrees(self.yaw_ned_rad)) % 360
            speed = abs(self.speed_m_s) * next((f for a, b, f in self.speed_scale if a <= t < b), 1.0)
            speed = next((v for a, b, v in self.bad_speed if a <= t < b), speed)
            return VfrHud(speed, 0, heading)
        if name == "local_position":
            vn = self.speed_m_s * math.cos(self.yaw_ned_rad)
            ve = self.speed_m_s * math.sin(self.yaw_ned_rad)
            return LocalPositionNed(self.north_m, self.east_m, 0.0, vn, ve, 0.0, boot_ms)
        base = CUSTOM_MODE_ENABLED | (SAFETY_ARMED if self.armed else 0)
        return VehicleHeartbeat(VEHICLE_SYSID, VEHICLE_COMPID, 10, 3, base, self.mode, 4)

    def bearing_left_rad(self) -> float:
        """Camera bearing of the pylon, positive left: wrap(yaw - azimuth of the pylon)."""
        az = math.atan2(self.pylon_east_m - self.east_m, self.pylon_north_m - self.north_m)
        return _wrap(self.yaw_ned_rad - az)

    def range_m(self) -> float:
        return math.hypot(self.pylon_north_m - self.north_m, self.pylon_east_m - self.east_m)

    def _capture(self, t: float) -> None:
        bearing = self.bearing_left_rad()
        if _in(self.occluded, t) or abs(bearing) > CAM_HALF_VIEW_RAD:
            det = Detection(detected=False)
        else:
            clip = _in(self.clipped, t)
            det = Detection(detected=True, bearing_rad=bearing,
                            u_px=CAM_CX_PX - CAM_FX_PX * math.tan(bearing), range_m=self.range_m(),
                            confidence=0.9, touches_border=clip, edges_clipped=clip)
        for x in self._active("FRAME", t) if self.tamper else ():
            det = x.fn(det)
            if det is None:
                self._frame_id += 1  # the camera lost the frame
                return
        latency = next((lat for a, b, lat in self.slow_frames if a <= t < b), self.vision_latency_s)
        self.frames.append(_Frame(Sighting(self._frame_id, t, t, det), t + latency))
        self._frame_id += 1

    def latest_sighting(self) -> Sighting | None:
        ready = [f.sighting for f in self.frames if f.t_available_s <= self.clock.t]
        return max(ready, key=lambda s: s.frame_id) if ready else None

    # ---- the autopilot's side of the link ------------------------------------------------------
    def receive(self, msg: Any, t: float, reply_to: int) -> list[Any]:
        """Act on a message from the companion; the answers it sends back."""
        mtype = msg.get_type()
        if mtype == "SET_ATTITUDE_TARGET":
            if self.mode == MODE_GUIDED and self.armed:
                self.setpoint = (float(msg.body_yaw_rate), float(msg.thrust))
                self.t_setpoint_s = t
            return []
        if mtype == "PARAM_REQUEST_READ":
            name = _text(msg.param_id)
            if name not in self.params:
                return []  # ArduPilot ignores an unknown name
            index = list(self.params).index(name)
            return [mavlink.MAVLink_param_value_message(name.encode(), self.params[name], 9,
                                                        len(self.params), index)]
        if mtype != "COMMAND_LONG":
            return []
        cmd = int(msg.command)
        refusal: str | None = None
        if cmd == MAV_CMD_DO_SET_MODE:
            mode = round(msg.param2)
            refusal = self.refuse_modes.get(mode)
            if refusal is None and mode not in self.ignore_modes:
                self.mode = mode
        elif cmd == MAV_CMD_COMPONENT_ARM_DISARM:
            refusal = self.refuse_arm if msg.param1 == 1.0 else None
            if refusal is None and not (self.ignore_arm and msg.param1 == 1.0):
                self.armed = msg.param1 == 1.0
        elif cmd == MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._message_interval(msg, t, reply_to)
        else:
            return [mavlink.MAVLink_command_ack_message(cmd, mavlink.MAV_RESULT_UNSUPPORTED, 0, 0,
                                                        reply_to, 0)]
        if refusal is not None:  # ArduPilot: FAILED, then the reason as a STATUSTEXT
            return [mavlink.MAVLink_command_ack_message(cmd, mavlink.MAV_RESULT_FAILED, 0, 0,
                                                        reply_to, 0),
                    mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_WARNING,
                                                       refusal.encode())]
        return [mavlink.MAVLink_command_ack_message(cmd, mavlink.MAV_RESULT_ACCEPTED, 0, 0,
                                                    reply_to, 0)]

    def _message_interval(self, msg: Any, t: float, reply_to: int) -> list[Any]:
        msg_id, interval_us = round(msg.param1), float(msg.param2)
        name = mavlink.mavlink_map[msg_id].msgname if msg_id in mavlink.mavlink_map else str(msg_id)
        hz = 1e6 / interval_us
        self.interval_requests.append((t, name, hz))
        fastest, reason = self.interval_limits.get(name, (INF, ""))
        if hz > fastest * (1 + 1e-9):
            t_text = t + self.refusal_text_delay_s
            self.pending.extend(
                (t_text, m) for m in statustext_chunks(reason.format(id=msg_id),
                                                       mavlink.MAV_SEVERITY_INFO, len(self.pending) + 1))
            return [mavlink.MAVLink_command_ack_message(MAV_CMD_SET_MESSAGE_INTERVAL,
                                                        mavlink.MAV_RESULT_DENIED, 0, 0,
                                                        reply_to, 0)]
        stream = STREAM_OF_MESSAGE.get(name)
        if stream is not None and name not in self.ignore_intervals:
            self.set_stream_rate(stream, hz, t)
        return [mavlink.MAVLink_command_ack_message(MAV_CMD_SET_MESSAGE_INTERVAL,
                                                    mavlink.MAV_RESULT_ACCEPTED, 0, 0, reply_to, 0)]

    def speed_at(self, t_s: float) -> float:
        """The rover's speed at the last 20 Hz track sample at or before ``t_s``."""
        before = [v for t, v, _ in self.track if t <= t_s]
        assert before, f"no track sample before {t_s}"
        return before[-1]


def _as_mavlink(value: Any) -> Any:
    """The MAVLink message that carries a stream value (the fields the companion parses)."""
    if isinstance(value, Attitude):
        return mavlink.MAVLink_attitude_message(value.time_boot_ms, value.roll_rad, value.pitch_rad,
                                                value.yaw_ned_rad, value.roll_rate_rad_s,
                                                value.pitch_rate_rad_s, value.yaw_rate_ned_rad_s)
    if isinstance(value, VfrHud):
        return mavlink.MAVLink_vfr_hud_message(value.groundspeed_m_s, value.groundspeed_m_s,
                                               value.heading_deg, value.throttle_pct, 0.0, 0.0)
    if isinstance(value, LocalPositionNed):
        return mavlink.MAVLink_local_position_ned_message(
            value.time_boot_ms, value.north_m, value.east_m, value.down_m, value.v_north_m_s,
            value.v_east_m_s, value.v_down_m_s)
    assert isinstance(value, VehicleHeartbeat)
    return mavlink.MAVLink_heartbeat_message(value.mav_type, value.autopilot, value.base_mode,
                                             value.custom_mode, value.system_status, 3)


def _text(v: Any) -> str:
    if isinstance(v, bytes | bytearray):
        v = v.decode("ascii", "replace")
    return str(v).split("\x00", 1)[0]


class SimStopEvent(threading.Event):
    """The runtime's ``stop_event`` in simulated time: ``wait(delay)`` advances the world instead
    of sleeping; the event sets itself at ``set_at_s`` (a SIGTERM at a scripted instant)."""

    def __init__(self, world: World, set_at_s: float | None = None) -> None:
        super().__init__()
        self.world = world
        self.set_at_s = set_at_s
        self.waits = 0
        self._waits_while_set = 0

    def is_set(self) -> bool:
        if self.set_at_s is not None and self.world.clock.t >= self.set_at_s and not super().is_set():
            self.set()
        return super().is_set()

    def wait(self, timeout: float | None = None) -> bool:
        self.waits += 1
        if self.is_set():
            # A set event returns at once, as threading.Event does; a caller that keeps waiting
            # on it would spin forever at one instant of simulated time.
            self._waits_while_set += 1
            if self._waits_while_set > 10_000:
                raise SimulationOverrun("still waiting on the set stop event (the stop is ignored)")
            return True
        if timeout is None:
            raise AssertionError("an unbounded wait never ends in simulated time")
        t_end = self.world.clock.t + max(0.0, timeout)
        if self.set_at_s is not None and self.set_at_s <= t_end:
            self.world.advance_to(self.set_at_s)
            return self.is_set()
        self.world.advance_to(t_end)
        return False


class FakeWaiter:
    """:class:`~lqd_hil.link.connection.MessageWaiter` in simulated time."""

    def __init__(self, conn: FakeConnection, types: frozenset[str],
                 predicate: Callable[[Any], bool] | None) -> None:
        self.conn = conn
        self.types = types
        self.predicate = predicate
        self.queue: deque[Any] = deque()

    def offer(self, msg: Any) -> None:
        if self.predicate is None or self.predicate(msg):
            self.queue.append(msg)

    def get(self, timeout_s: float, reason: str) -> Any:
        world = self.conn.world
        t_end = world.clock.t + max(0.0, timeout_s)
        while not self.queue:
            if world.clock.t >= t_end:
                raise LinkTimeout(reason, timeout_s, self.conn.describe_state())
            world.advance_to(min(world.next_event_s(), t_end))
        return self.queue.popleft()

    def poll(self) -> Any | None:
        return self.queue.popleft() if self.queue else None

    def drain(self) -> list[Any]:
        out = list(self.queue)
        self.queue.clear()
        return out

    def close(self) -> None:
        if self in self.conn.waiters:
            self.conn.waiters.remove(self)

    def __enter__(self) -> FakeWaiter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class FakeConnection:
    """What ``Runtime`` and ``ArduPilotRover`` use of ``MavlinkConnection``, on a :class:`World`.

    ``stall(t_from_s, count, stall_s)``: the first ``count`` snapshots taken at or after
    ``t_from_s`` each take ``stall_s`` of simulated time (slow ticks).
    """

    source_system = 255
    source_component = 191

    def __init__(self, world: World, link_timeout_s: float) -> None:
        self.world = world
        world.deliver = self._offer
        self.clock = world.clock
        self.link_timeout_s = link_timeout_s
        self.sent: list[Sent] = []
        self.waiters: list[FakeWaiter] = []
        self.opened = False
        self.open_calls = 0
        self.snapshot_times: list[float] = []
        self._stalls: list[list[float]] = []

    # ---- lifecycle and identity ----
    def open(self) -> FakeConnection:
        self.open_calls += 1
        if self.open_calls <= self.world.open_failures:
            raise LinkDown(f"fake: cannot open (attempt {self.open_calls})")
        self.opened = self.world.link_opened = True
        return self

    @property
    def target_system(self) -> int | None:
        return None if not self.world.heartbeat_times else VEHICLE_SYSID

    @property
    def target_component(self) -> int | None:
        return None if not self.world.heartbeat_times else VEHICLE_COMPID

    def time_boot_ms(self) -> int:
        return round((self.clock() - self.world.t0_s) * 1000.0) & 0xFFFFFFFF

    def _transport_open(self, t: float) -> bool:
        return self.opened and self.world.transport_open(t)

    # ---- sending ----
    def send(self, msg: Any) -> None:
        t = self.clock()
        if not self._transport_open(t):
            self._record(t, msg, "raised")
            raise LinkDown("fake: not connected")
        w = self.world
        if w.write_failure_at_s is not None and t >= w.write_failure_at_s:
            w.write_failure_at_s = None
            w.cable_out.append((t, t + w.reconnect_after_s))  # the transport drops, then reconnects
            self._record(t, msg, "raised")
            raise LinkDown("fake: write failed: [Errno 32] Broken pipe")
        if not w.passes(t):
            self._record(t, msg, "lost")
            return
        self._record(t, msg, "delivered")
        for reply in w.receive(msg, t, self.source_system):
            reply = w.tampered(reply, t)
            if reply is None:
                continue
            w._count(reply.get_type())
            self._offer(reply)

    def _offer(self, msg: Any) -> None:
        mtype = msg.get_type()
        for waiter in list(self.waiters):
            if mtype in waiter.types:
                waiter.offer(msg)

    def _record(self, t: float, msg: Any, outcome: str) -> None:
        mtype = msg.get_type()
        if mtype == "SET_ATTITUDE_TARGET":
            self.sent.append(Sent(t, mtype, outcome, yaw_rate_ned_rad_s=float(msg.body_yaw_rate),
                                  thrust=float(msg.thrust)))
        elif mtype == "COMMAND_LONG":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                      msg.param7)
            self.sent.append(Sent(t, mtype, outcome, command=int(msg.command),
                                  params=tuple(float(p) for p in params)))
        else:
            self.sent.append(Sent(t, mtype, outcome))

    # ---- state ----
    def _snap(self) -> TelemetrySnapshot:
        w = self.world
        return TelemetrySnapshot(attitude=w.attitude, vfr_hud=w.vfr_hud,
                                 local_position=w.local_position, heartbeat=w.heartbeat)

    @property
    def history(self) -> TelemetryHistory:
        return self.world.history

    def now_s(self) -> float:
        return self.clock()

    def arrivals(self) -> dict[str, tuple[int, float]]:
        return dict(self.world.received)

    def stall(self, t_from_s: float, count: int, stall_s: float) -> None:
        self._stalls.append([t_from_s, float(count), stall_s])

    def snapshot(self) -> TelemetrySnapshot:
        self.snapshot_times.append(self.clock())
        for s in self._stalls:
            if self.clock() >= s[0] and s[1] > 0:
                s[1] -= 1
                self.world.advance(s[2])
        return self._snap()

    def link_alive(self, now_s: float | None = None) -> bool:
        hb = self.world.heartbeat
        now = self.clock() if now_s is None else now_s
        return hb is not None and hb.age_s(now) <= self.link_timeout_s

    def status(self) -> LinkStatus:
        now = self.clock()
        hb = self.world.heartbeat
        return LinkStatus(
            endpoint="fake:world", transport_open=self._transport_open(now),
            link_alive=self.link_alive(now), heartbeat_age_s=None if hb is None else hb.age_s(now),
            target_system=self.target_system, target_component=self.target_component,
            reconnects=0, transport_losses=0, received=0, bad_data=0, rejected_telemetry=0,
            sent=len(self.sent), dropped_sends=0, last_error="")

    def describe_state(self) -> str:
        s = self.status()
        hb = ("no vehicle heartbeat yet" if s.heartbeat_age_s is None
              else f"last vehicle heartbeat {s.heartbeat_age_s:.1f} s ago")
        return f"{s.endpoint} {'open' if s.transport_open else 'not connected'}, {hb}"

    # ---- waiting ----
    def expect(self, types: str | tuple[str, ...],
               predicate: Callable[[Any], bool] | None = None) -> FakeWaiter:
        w = FakeWaiter(self, frozenset((types,) if isinstance(types, str) else types), predicate)
        self.waiters.append(w)
        return w

    def wait_until(self, condition: Callable[[TelemetrySnapshot], bool], timeout_s: float,
                   reason: str) -> TelemetrySnapshot:
        world = self.world
        t_end = world.clock.t + max(0.0, timeout_s)
        while True:
            snap = self._snap()
            if condition(snap):
                return snap
            if world.clock.t >= t_end:
                raise LinkTimeout(reason, timeout_s, self.describe_state())
            world.advance_to(min(world.next_event_s(), t_end))

    # ---- what was sent ----
    def setpoints(self) -> list[Sent]:
        return [s for s in self.sent if s.is_setpoint]

    def mode_requests(self) -> list[Sent]:
        return [s for s in self.sent if s.mode_requested is not None]


class FakeVision:
    """``DetectionWorker.latest()`` over the world's camera; records when each frame was first
    handed out, and raises ``RuntimeError`` from ``raise_at_s`` on (a vision bug). From
    ``fail_at_s`` on the worker process is gone: ``failure`` says so and no new frame comes."""

    def __init__(self, world: World, raise_at_s: float | None = None,
                 fail_at_s: float | None = None) -> None:
        self.world = world
        self.raise_at_s = raise_at_s
        self.fail_at_s = fail_at_s
        self.handed_out: dict[int, tuple[float, Sighting]] = {}
        self._last: Sighting | None = None

    @property
    def failure(self) -> str | None:
        if self.fail_at_s is not None and self.world.clock.t >= self.fail_at_s:
            return "vision process ended unexpectedly (exit code -9)"
        return None

    def latest(self) -> Sighting | None:
        t = self.world.clock.t
        if self.raise_at_s is not None and t >= self.raise_at_s:
            raise RuntimeError("scripted vision failure")
        if self.failure is not None:
            return self._last  # the receiver keeps the last sighting it had
        s = self._last = self.world.latest_sighting()
        if s is not None and s.frame_id not in self.handed_out:
            self.handed_out[s.frame_id] = (t, s)
        return s

    def last_fresh_detection_s(self, max_age_s: float, before_s: float = INF) -> float:
        """When the runtime last got a new frame with the pylon that was fresh enough to use."""
        times = [t for t, s in self.handed_out.values()
                 if t < before_s and s.detection.detected and t - s.t_capture_s <= max_age_s]
        assert times, "no usable detection was ever handed out"
        return max(times)


@dataclass(frozen=True, slots=True)
class LoggedEvent:
    t_s: float
    kind: str
    phase: str
    reason: str
    detail: dict[str, Any] | None


class RecordingLog:
    """Stands in for the flight-log writer: keeps every tick record and event in memory."""

    def __init__(self) -> None:
        self.ticks: list[TickRecord] = []
        self.events: list[LoggedEvent] = []

    def write_tick(self, record: TickRecord) -> bool:
        self.ticks.append(record)
        return True

    def event(self, t_s: float, kind: str, phase: str, reason: str,
              detail: dict[str, Any] | None = None) -> bool:
        self.events.append(LoggedEvent(t_s, kind, phase, reason, detail))
        return True

    def first(self, reason: str) -> LoggedEvent:
        found = [e for e in self.events if e.reason == reason]
        assert found, f"no {reason!r} event in {[e.reason for e in self.events]}"
        return found[0]


@dataclass(slots=True)
class Rig:
    """A Runtime wired to a world through the fakes."""

    cfg: Config
    world: World
    conn: FakeConnection
    vision: FakeVision
    stop: SimStopEvent
    log: RecordingLog
    runtime: Runtime

    def run(self) -> RunOutcome:
        return self.runtime.run()

    @property
    def t_run0_s(self) -> float:
        """The runtime's run-clock origin on the simulated clock (events carry t - this)."""
        assert self.runtime.t0 is not None
        return self.runtime.t0

    def event_time(self, reason: str) -> float:
        """Simulated time of the first logged event with ``reason``."""
        return self.t_run0_s + self.log.first(reason).t_s


def make_rig(cfg: Config | None = None, *, stop_at_s: float | None = None,
             vision_raise_at_s: float | None = None, vision_fail_at_s: float | None = None,
             log_writer: FlightLogWriter | None = None, **world: Any) -> Rig:
    """A world (keyword arguments: :class:`World` fields), the fakes around it and a Runtime.

    ``log_writer``: a real flight-log writer for the Runtime instead of the :class:`RecordingLog`
    (``rig.log`` then stays empty)."""
    cfg = Config() if cfg is None else cfg
    # Simulated time never sleeps: a real-time (SCHED_FIFO) loop thread would spin on a core.
    cfg = cfg.replace(runtime={"realtime_priority": 0})
    w = World(**world)
    conn = FakeConnection(w, cfg.link.link_timeout_s)
    vision = FakeVision(w, vision_raise_at_s, vision_fail_at_s)
    stop = SimStopEvent(w, stop_at_s)
    log = RecordingLog()
    rt = Runtime(cfg, cast(MavlinkConnection, conn), cast(DetectionWorker, vision),
                 log_writer=log_writer if log_writer is not None else cast(FlightLogWriter, log),
                 stop_event=stop, clock=w.clock)
    return Rig(cfg, w, conn, vision, stop, log, rt)


# ---- what the runtime sent: helpers for the assertions ------------------------------------------


def last_driving(conn: FakeConnection) -> Sent:
    driving = [s for s in conn.setpoints() if s.is_driving]
    assert driving, "the rover was never driven"
    return driving[-1]


def first_stop_after_driving(conn: FakeConnection) -> Sent:
    """The setpoint right after the last driving one: where the runtime stopped the rover."""
    sps = conn.setpoints()
    i = sps.index(last_driving(conn))
    assert i + 1 < len(sps), "no setpoint after the last driving one"
    assert sps[i + 1].is_stop
    return sps[i + 1]


def assert_only_stops_from(conn: FakeConnection, t_s: float) -> None:
    later = [s for s in conn.setpoints() if s.t_s >= t_s]
    assert later, f"no setpoint at or after {t_s}"
    assert all(s.is_stop for s in later), [s for s in later if not s.is_stop][:3]


def assert_ends_with_stop_and_hold(conn: FakeConnection, outcome: str = "delivered") -> Sent:
    """The last two messages: a stop setpoint, then HOLD requested (both with ``outcome``)."""
    assert len(conn.sent) >= 2, conn.sent
    stop, hold = conn.sent[-2:]
    assert stop.is_stop, conn.sent[-3:]
    assert hold.mode_requested == MODE_HOLD, conn.sent[-3:]
    assert stop.t_s == hold.t_s
    assert (stop.outcome, hold.outcome) == (outcome, outcome)
    return hold
