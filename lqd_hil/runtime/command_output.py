"""Where the runtime's decisions go (``runtime.output``): steering in GUIDED, or ArduPilot's
DOCK mode fed LANDING_TARGET (docs/dock_mode.md).

``guided`` (default): the controller's steering and speed as SET_ATTITUDE_TARGET every tick.

``landing-target``: the same vision, filter and supervision, but ArduPilot steers. At start-up
the runtime checks PLND_ENABLED = 1, PLND_TYPE = 1, PLND_ORIENT = 0 (read at boot: it says what
to set rather than set them), sets DOCK_SPEED = ``vehicle.design_speed_m_s`` and DOCK_STOP_DIST
(``docking.stop_range_m``, plus ``runtime.dock_slide_m`` when DOCK_SPEED is below 0.5 m/s, where
DOCK skips its slow-down and slides on), holds the rover in HOLD and arms. At acquisition it
sets DOCK's heading correction along the dock axis (DOCK_DIR, DOCK_HDG_CORR_EN = 1). Then it
sends one LANDING_TARGET per fresh frame in which the pylon is seen and touches no image border
(a cut-off pylon's size range saturates), with ``angle_x = -bearing``, ``angle_y`` from the
blob's centre row and ``distance`` = the filter's range (a fused estimate, not one frame's).
With ``runtime.dock_align_deg`` > 0 (default 1 deg) it first turns the rover onto the dock axis
in GUIDED (a heading hold at ``vehicle.design_speed_m_s``) and hands over only once the heading
is within that of the axis: DOCK's position control steers the velocity towards a target that
runs along the axis, and a heading error it inherits becomes a lateral excursion that it takes
back with an overshoot of about the same angle at the dock (docs/dock_mode.md). It asks for
DOCK every 0.5 s until the heartbeat shows it (DOCK refuses until its estimator has had the
target for 2 s; the heading hold goes on meanwhile). The run ends DOCKED when the autopilot
says "Dock: Docking complete" and the rover has stopped; a stop of the runtime's own (a
failsafe, its stop rule) asks for HOLD.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

from lqd_hil.config import Config
from lqd_hil.docking import Phase, Reason
from lqd_hil.link import frames
from lqd_hil.link.ardupilot import ArduPilotRover, LandingTargetSent, RoverMode, SteeringSetpoint
from lqd_hil.link.connection import MavlinkConnection
from lqd_hil.link.errors import ParamUnavailable
from lqd_hil.runtime.vision_worker import Sighting
from lqd_hil.vision.camera_model import CameraModel

#: DOCK skips its slow-down (and braking curve) below this DOCK_SPEED (m/s, mode_dock.cpp)
DOCK_SLOWDOWN_MIN_SPEED_M_S = 0.5
#: how often the runtime asks for a mode it is waiting for (s)
MODE_REQUEST_PERIOD_S = 0.5
#: the autopilot's lines that explain DOCK's refusals and its end
DOCK_TEXT_PREFIXES = ("Dock:", "PrecLand:", "Plnd:", "Flight mode")
DOCKING_COMPLETE_TEXT = "Dock: Docking complete"
#: time constant of the heading hold that turns the rover onto the dock axis before DOCK (s)
ALIGN_TIME_CONSTANT_S = 0.25
#: the speed the heading hold's steering angle is computed with, at least (m/s; at rest a car
#: turns at no steering angle, so any angle does)
ALIGN_MIN_SPEED_M_S = 0.05

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class Verdict:
    """The autopilot ended the docking (DOCK output): the phase, reason and message to report."""

    phase: Phase
    reason: Reason
    message: str


class GuidedOutput:
    """Steering and speed in GUIDED (SET_ATTITUDE_TARGET), the runtime's default."""

    name = "guided"

    def __init__(self, rover: ArduPilotRover) -> None:
        self.rover = rover

    def prepare(self, cfg: Config) -> None:
        """Start-up, after the parameters are read: GUIDED (arming follows)."""
        outcome = self.rover.set_guided(timeout_s=cfg.link.mode_timeout_s)
        if outcome.reasons:
            log.info("GUIDED after %d attempts: %s", outcome.attempts, "; ".join(outcome.reasons))

    def acquired(self, dock_axis_ned_rad: float) -> None:
        """The dock axis is known; the controller steers along it itself."""

    def idle(self) -> SteeringSetpoint | None:
        """A tick before acquisition: the stop setpoint keeps GUIDED's target fresh."""
        return self.rover.stop()

    def command(self, t_s: float, u: tuple[float, float], speed_m_s: float, range_m: float,
                sighting: Sighting | None) -> SteeringSetpoint | None:
        """A moving tick: the controller's ``u`` = (steering rad, speed m/s)."""
        return self.rover.send_steering(u[0], u[1], speed_m_s)

    def halt(self) -> SteeringSetpoint | None:
        """Stop now (a failsafe, the stop rule, the end)."""
        return self.rover.stop()

    def verdict(self, speed_m_s: float) -> Verdict | None:
        """The autopilot never ends a GUIDED docking."""
        return None


class LandingTargetOutput:
    """ArduPilot's DOCK mode fed LANDING_TARGET (module doc)."""

    name = "landing-target"

    def __init__(self, rover: ArduPilotRover, conn: MavlinkConnection, camera: CameraModel) -> None:
        self.rover = rover
        self.conn = conn
        self.camera = camera
        self.sent = 0
        self.last: LandingTargetSent | None = None
        self._texts_seq = 0
        self._mode_asked_s = -math.inf
        self._dock_wait_start_s: float | None = None
        self._dock_timeout_s = 10.0
        self._in_dock = False
        self._complete_s: float | None = None
        self._halted = False
        self._lines: list[str] = []
        self._align_tol_rad: float | None = None
        self._align_speed_m_s = 0.0
        self._axis_ned_rad: float | None = None
        self._aligned = False
        self.heading_error_rad = math.nan

    def prepare(self, cfg: Config) -> None:
        """PLND checked, DOCK_SPEED and DOCK_STOP_DIST set, HOLD (arming follows)."""
        self.rover.check_precland()
        speed = cfg.vehicle.design_speed_m_s
        stop = cfg.docking.stop_range_m
        if speed < DOCK_SLOWDOWN_MIN_SPEED_M_S:
            stop += cfg.runtime.dock_slide_m
        self.rover.set_dock(speed, min(stop, 2.0))
        self._dock_timeout_s = cfg.link.mode_timeout_s
        align = cfg.runtime.dock_align_deg
        self._align_tol_rad = math.radians(align) if align > 0 else None
        self._align_speed_m_s = speed
        self.rover.hold(timeout_s=cfg.link.mode_timeout_s)
        self._texts_seq = max((t.seq for t in self.conn.statustext_since(0)), default=0)

    def acquired(self, dock_axis_ned_rad: float) -> None:
        """The dock axis is known (before DOCK is first asked for): DOCK's heading correction
        along it, DOCK_DIR = the axis's azimuth and DOCK_HDG_CORR_EN = 1, so that DOCK, like the
        controller, approaches along the axis instead of pursuing the pylon from wherever it
        starts. An autopilot without them (or refusing them) docks without the correction."""
        self._axis_ned_rad = dock_axis_ned_rad
        try:
            self.rover.set_dock_direction(dock_axis_ned_rad)
        except ParamUnavailable as exc:
            log.warning("DOCK heading correction not set (DOCK pursues the pylon): %s", exc)

    def idle(self) -> SteeringSetpoint | None:
        """Before acquisition nothing is sent: HOLD keeps the rover still."""
        return None

    def _read_texts(self) -> None:
        for t in self.conn.statustext_since(self._texts_seq):
            self._texts_seq = t.seq
            if t.text.startswith(DOCK_TEXT_PREFIXES):
                self._lines.append(t.text)
                if t.text.startswith(DOCKING_COMPLETE_TEXT) and self._complete_s is None:
                    self._complete_s = self.conn.now_s()

    def command(self, t_s: float, u: tuple[float, float], speed_m_s: float, range_m: float,
                sighting: Sighting | None) -> SteeringSetpoint | None:
        """A moving tick: LANDING_TARGET for a fresh, whole sighting; until the heartbeat shows
        DOCK, the heading hold onto the dock axis in GUIDED (``runtime.dock_align_deg`` > 0) and
        DOCK asked for once aligned."""
        det = None if sighting is None else sighting.detection
        if (det is not None and det.detected and not det.touches_border and not det.edges_clipped
                and math.isfinite(det.bearing_rad) and math.isfinite(range_m) and range_m > 0):
            below = math.atan2(det.v_px - self.camera.cy, self.camera.fy) if math.isfinite(
                det.v_px) else 0.0
            self.last = self.rover.send_landing_target(det.bearing_rad, below, range_m)
            self.sent += 1
        snap = self.conn.snapshot()
        mode = None if snap.heartbeat is None else snap.heartbeat.value.custom_mode
        now = self.conn.now_s()
        if mode == RoverMode.DOCK:
            self._in_dock = True
        if self._in_dock or self._halted:
            return None
        if self._dock_wait_start_s is None:
            self._dock_wait_start_s = now
        sp = None
        if self._align_tol_rad is not None and self._axis_ned_rad is not None:
            if snap.attitude is not None:
                self.heading_error_rad = frames.wrap_angle(
                    snap.attitude.value.yaw_ned_rad - self._axis_ned_rad)
                self._aligned = self._aligned or abs(self.heading_error_rad) <= self._align_tol_rad
            want = RoverMode.DOCK if self._aligned else RoverMode.GUIDED
            if mode == RoverMode.GUIDED and math.isfinite(self.heading_error_rad):
                sp = self._hold_axis(speed_m_s)
        else:
            self._aligned, want = True, RoverMode.DOCK
        if mode != want and now - self._mode_asked_s >= MODE_REQUEST_PERIOD_S:
            self._mode_asked_s = now
            self.rover.request_mode(want)
        return sp

    def _hold_axis(self, speed_m_s: float) -> SteeringSetpoint:
        """The heading hold onto the dock axis: yaw rate r = -e / tau (e = heading - axis, NED,
        rad; tau = ALIGN_TIME_CONSTANT_S) as a steering angle delta = atan(r l_a / V) of a car
        of wheelbase l_a at speed V (m/s, at least ALIGN_MIN_SPEED_M_S), at DOCK_SPEED."""
        rate = -self.heading_error_rad / ALIGN_TIME_CONSTANT_S
        v = max(abs(speed_m_s), ALIGN_MIN_SPEED_M_S)
        delta = math.atan(rate * self.rover.wheelbase_m / v)
        return self.rover.send_steering(delta, self._align_speed_m_s, speed_m_s)

    def halt(self) -> SteeringSetpoint | None:
        """HOLD at once, then every 0.5 s until the heartbeat shows it (DOCK ignores setpoints)."""
        first, self._halted = not self._halted, True
        hb = self.conn.snapshot().heartbeat
        now = self.conn.now_s()
        if (hb is None or hb.value.custom_mode != RoverMode.HOLD) and (
                first or now - self._mode_asked_s >= MODE_REQUEST_PERIOD_S):
            self._mode_asked_s = now
            self.rover.request_hold()
        return None

    def verdict(self, speed_m_s: float) -> Verdict | None:
        """DOCKED once DOCK said it is complete and the rover stands (or 3 s after); refused when
        DOCK never came, or when the autopilot left it before docking."""
        self._read_texts()
        now_s = self.conn.now_s()
        why = "; ".join(self._lines[-4:]) or "the autopilot sent no reason (no STATUSTEXT)"
        if self._complete_s is not None:
            if abs(speed_m_s) < 0.02 or now_s - self._complete_s > 3.0:
                return Verdict(Phase.DOCKED, Reason.NONE,
                               "ArduPilot's DOCK mode: docking complete")
            return None
        hb = self.conn.snapshot().heartbeat
        mode = None if hb is None else hb.value.custom_mode
        if self._in_dock and mode is not None and mode != RoverMode.DOCK:
            return Verdict(Phase.ABORTED, Reason.AUTOPILOT_REFUSED,
                           f"the autopilot left DOCK (mode {mode}) before docking: {why}")
        if (not self._in_dock and self._dock_wait_start_s is not None
                and now_s - self._dock_wait_start_s > self._dock_timeout_s):
            if not self._aligned:
                return Verdict(Phase.ABORTED, Reason.AUTOPILOT_REFUSED,
                               f"not on the dock axis within {self._dock_timeout_s:.0f} s in GUIDED "
                               f"(heading {math.degrees(self.heading_error_rad):+.1f} deg off): {why}")
            return Verdict(Phase.ABORTED, Reason.AUTOPILOT_REFUSED,
                           f"DOCK refused for {self._dock_timeout_s:.0f} s: {why}")
        return None


Output = GuidedOutput | LandingTargetOutput


def make_output(cfg: Config, rover: ArduPilotRover, conn: MavlinkConnection,
                camera: CameraModel) -> Output:
    """The output ``runtime.output`` names."""
    if cfg.runtime.output == "landing-target":
        return LandingTargetOutput(rover, conn, camera)
    return GuidedOutput(rover)
