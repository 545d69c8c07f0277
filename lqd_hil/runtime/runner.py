"""The live docking run: link start-up, the fixed-rate tick, failsafes, shutdown.

Phases (the supervisor of :mod:`lqd_hil.docking`, extended):

``WAIT_LINK``    open the link, wait for the rover's heartbeat, request telemetry rates, read
                 WP_SPEED and the failsafe parameters, switch to GUIDED and arm (each retried with
                 the autopilot's reasons shown). With ``runtime.output = "landing-target"`` the
                 PLND parameters are checked and DOCK's set, HOLD instead of GUIDED, and the
                 commands go to ArduPilot's DOCK mode as LANDING_TARGET
                 (:mod:`lqd_hil.runtime.command_output`).
``WAIT_TARGET``  tick at the control rate sending stop setpoints until the pylon has been seen in
                 ``runtime.acquire_frames`` consecutive fresh frames; then the dock axis is fixed
                 (the line of sight at acquisition, heading - bearing, unless
                 ``runtime.dock_axis_deg`` gives it) and the filter starts at
                 ``estimator.initial_range_m`` (or the pylon's apparent size, ``runtime.initial_range``).
``APPROACH`` / ``STOPPING_ZONE`` / ``DOCKED``: the docking core's tick; the heading is predicted from
                 the autopilot's measured yaw rate; with ``estimator.size_range`` the fresh
                 detection's size-based range goes to the filter too (not when the pylon touches
                 the image border, :func:`size_range_m`); in the stopping zone a pylon out of view is
                 expected (dead reckoning), elsewhere it is a failsafe. A detection whose left or
                 right edge is cut by the image border (a close pylon wider than the view) keeps
                 the target "seen" but gives no bearing: its centre is biased.

Failsafes, each a stop command first, then HOLD, then the reason in the result:
target lost longer than ``docking.target_lost_timeout_s``; telemetry (ATTITUDE, VFR_HUD) older than
``docking.telemetry_timeout_s`` (stop at once; the reason is ``telemetry_stale`` once a later
heartbeat shows the link alive, ``link_lost`` if none comes); more than
``runtime.max_consecutive_late`` late ticks in a row; SIGINT/SIGTERM (the ``stop_event``).
An exception inside the loop sends a stop (and HOLD) before it propagates.

Link lost (the autopilot's heartbeat older than ``link.link_timeout_s``, or the transport failing a
write): the loop stops sending; the autopilot's own GUIDED timeout (3 s after the last setpoint)
stops the rover. The runtime then waits up to ``link.connect_timeout_s`` for the link to come back
(transport open and a new heartbeat) and only then aborts: stop command, HOLD, ``link_lost``. If
the link stays down it gives up after that time with the same reason (the rover is stopped by the
autopilot, in GUIDED); a stop request (``stop_event``) ends that wait early, with the same reason.
A stop request during start-up ends it with ``interrupted``: the blocking steps (heartbeat wait,
GUIDED and arming retries) end within 0.1 s or one retry interval (the rover's ``cancel``), and it
is checked between them, so the rover is never switched to GUIDED or armed after it.

Each tick reads the newest frame's detection and the newest telemetry and never blocks on I/O; the
loop sleeps on a monotonic schedule and counts late ticks.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lqd_hil.config import Config, to_dict
from lqd_hil.docking import Phase, Reason, exit_code
from lqd_hil.flightlog.convert import tick_record
from lqd_hil.flightlog.record import Event
from lqd_hil.flightlog.writer import FlightLogWriter
from lqd_hil.link import frames
from lqd_hil.link.ardupilot import ArduPilotRover, RoverMode, SteeringSetpoint
from lqd_hil.link.connection import MavlinkConnection
from lqd_hil.link.errors import (
    AutopilotRefused,
    InvalidSetpoint,
    LinkCancelled,
    LinkDown,
    LinkError,
    LinkTimeout,
    StreamRefused,
)
from lqd_hil.link.telemetry import TelemetrySnapshot
from lqd_hil.observation import Observation, TravelOffsetTracker
from lqd_hil.plausibility import TelemetryLimits
from lqd_hil.runtime.command_output import make_output
from lqd_hil.runtime.live import LiveView
from lqd_hil.runtime.realtime import ThreadSchedStat, tick_thread_priority
from lqd_hil.runtime.vision_worker import DetectionWorker, Sighting
from lqd_hil.tick import DockingCore
from lqd_hil.vision.camera_model import CameraModel
from lqd_hil.vision.segmentation import Detection

log = logging.getLogger(__name__)

#: A frame's exposure time may lie this far outside the heading history (s) and still be paired
#: with the nearest heading sample; farther out it is paired with the newest heading.
MAX_HEADING_HOLD_S = 0.1


def size_range_m(det: Detection) -> float | None:
    """The detection's range from the pylon's apparent height when the filter may use it
    (``estimator.size_range``): a finite positive range of a blob that touches no image border
    (a cut-off pylon looks short, so its range reads long) and whose edges are not clipped."""
    r = det.range_m
    if not det.detected or det.touches_border or det.edges_clipped:
        return None
    if not (math.isfinite(r) and r > 0.0):
        return None
    return float(r)


#: The message of a run that ended in the docking core (default: the reason).
_END_MESSAGES: dict[tuple[Phase, Reason], str] = {
    (Phase.DOCKED, Reason.NONE): "stopped at the dock",
    (Phase.STOPPED, Reason.TIMEOUT): "time limit",
    (Phase.STOPPED, Reason.PASSED_ABEAM): "the pylon passed beside the rover: stopped, not docked",
    (Phase.ABORTED, Reason.TELEMETRY_IMPLAUSIBLE): "telemetry beyond what the vehicle can do "
    "for longer than docking.telemetry_timeout_s: stop sent",
    (Phase.ABORTED, Reason.ESTIMATE_INCONSISTENT): "the stop rule fired but the camera still sees "
    "the pylon far away: stop sent, not docked",
}


@dataclass(slots=True)
class RunOutcome:
    """How a run ended, with its timing figures. ``exit_code`` per :data:`lqd_hil.docking.EXIT_CODES`."""

    phase: Phase
    reason: Reason
    message: str
    ticks: int = 0
    late_ticks: int = 0
    compute_ms_p50: float = math.nan
    compute_ms_p99: float = math.nan
    control_compute_ms_p50: float = math.nan
    control_compute_ms_p99: float = math.nan
    jitter_ms_p99: float = math.nan
    capture_to_send_ms_p50: float = math.nan
    capture_to_send_ms_p99: float = math.nan
    final_estimate: tuple[float, ...] = ()
    dock_axis_ned_rad: float | None = None
    scheduling: str = ""
    """The loop thread's scheduling policy (``runtime.realtime_priority``)."""
    warnings: list[str] = field(default_factory=list)
    telemetry_rejected: dict[str, int] = field(default_factory=dict)
    """Implausible telemetry samples not used, per entry (:mod:`lqd_hil.plausibility`)."""
    samples: dict[str, list[float]] = field(default_factory=dict, repr=False)
    """Raw per-tick timing (ms), see :attr:`Runtime.timing_samples`."""

    @property
    def exit_code(self) -> int:
        return exit_code(self.phase, self.reason)

    def summary(self) -> str:
        est = ""
        if self.final_estimate:
            est = f" rho_hat={self.final_estimate[0]:.2f}m"
        return (f"RESULT {self.phase} reason={self.reason} ticks={self.ticks} late={self.late_ticks} "
                f"compute p50/p99={self.compute_ms_p50:.2f}/{self.compute_ms_p99:.2f}ms "
                f"jitter p99={self.jitter_ms_p99:.2f}ms{est}"
                + (f": {self.message}" if self.message else ""))


class Runtime:
    """One docking run against an autopilot over ``conn`` with camera detections from ``vision``.

    ``log_writer`` (optional) receives every tick and event; so does ``live`` (the live view,
    :mod:`lqd_hil.runtime.live`). ``t0_s`` is the origin of the run clock that the ticks, events,
    frames and MAVLink packets of the log share. ``stop_event``
    ends the run cleanly (the signal handlers set it). ``clock`` is the monotonic clock
    (injectable for tests). ``camera`` (default: the default camera) gives LANDING_TARGET its
    vertical angle with ``runtime.output = "landing-target"`` (:mod:`lqd_hil.runtime.command_output`).
    """

    def __init__(
        self,
        cfg: Config,
        conn: MavlinkConnection,
        vision: DetectionWorker,
        log_writer: FlightLogWriter | None = None,
        stop_event: threading.Event | None = None,
        clock: Callable[[], float] = time.monotonic,
        t0_s: float | None = None,
        live: LiveView | None = None,
        camera: CameraModel | None = None,
    ) -> None:
        self.cfg = cfg
        self.conn = conn
        self.stop_event = stop_event or threading.Event()
        self.limits = TelemetryLimits.from_config(cfg)
        self.rover = ArduPilotRover(conn, wheelbase_m=cfg.vehicle.wheelbase_m,
                                    max_steer_rad=cfg.vehicle.max_steer_rad,
                                    max_speed_m_s=self.limits.max_speed_m_s, cancel=self.stop_event)
        self.output = make_output(cfg, self.rover, conn, camera or CameraModel.default())
        self.vision = vision
        self.log = log_writer
        self.live = live
        self.clock = clock
        self.t0_s = t0_s  # origin of the run clock (monotonic s); default: when run() starts
        self.phase = Phase.WAIT_LINK
        self.core: DockingCore | None = None
        self.alpha: float | None = None
        self.seq = 0
        self.t0: float | None = None
        self._compute_ms: list[float] = []
        self._control_compute_ms: list[float] = []
        self._control_cpu_ms: list[float] = []
        self._cpu_ms: list[float] = []
        self._runqueue_ms: list[float] = []
        self._wake_runqueue_ms: list[float] = []
        self._jitter_ms: list[float] = []
        self._sched: ThreadSchedStat | None = None
        self._runqueue_end_s = math.nan
        self._latency_ms: list[float] = []
        self._track = TravelOffsetTracker(max_speed_m_s=self.limits.max_speed_m_s,
                                          max_yaw_rate_rad_s=self.limits.max_yaw_rate(None))
        self._yaw_agrees = True
        self._implausible: tuple[str, ...] = ()
        self._track_t: float | None = None

    # ---- events --------------------------------------------------------------------------------
    def _event(self, t_s: float, kind: str, reason: str, detail: dict[str, Any] | None = None) -> None:
        log.info("%s %s %s %s", kind, self.phase, reason, detail or "")
        if self.log is not None:
            self.log.event(t_s, kind, str(self.phase), reason, detail)
        if self.live is not None:
            self.live.offer(Event(t_s=t_s, kind=kind, phase=str(self.phase), reason=reason,
                                  detail=detail))

    def report(self, kind: str, reason: str, detail: dict[str, Any] | None = None) -> None:
        """An event from another component (camera, link) into the flight log, on the run clock
        (0 before the run starts). Safe to call from any thread."""
        t = 0.0 if self.t0 is None else max(self.clock() - self.t0, 0.0)
        self._event(t, kind, reason, detail)

    def _set_phase(self, t_s: float, phase: Phase, reason: str = "") -> None:
        if phase != self.phase:
            self.phase = phase
            self._event(t_s, "phase_change", reason or str(phase).lower())

    # ---- start-up ------------------------------------------------------------------------------
    def _start_link(self, t0: float, warnings: list[str]) -> None:
        lc = self.cfg.link
        deadline = t0 + lc.connect_timeout_s
        while True:
            try:
                self.conn.open()
                break
            except LinkError as exc:
                if self.stop_event.is_set():
                    raise LinkCancelled("stop requested while opening the link") from exc
                if self.clock() > deadline:
                    raise LinkTimeout("link did not open", lc.connect_timeout_s, str(exc)) from exc
                self.stop_event.wait(0.5)
        # The blocking steps below end with LinkCancelled when the stop_event is set (the rover's
        # ``cancel``, checked before each command it sends), so a stop requested meanwhile never
        # leads to GUIDED and arming.
        self.rover.wait_heartbeat(timeout_s=lc.connect_timeout_s)
        try:
            rates = self.rover.request_message_intervals()
        except StreamRefused as exc:
            if exc.report is not None:
                self.report("error", "message_rates", exc.report.to_dict())
            raise
        self.report("info", "message_rates", rates.to_dict())
        for note in rates.notes:
            log.info("message rate: %s", note)
        params = self.rover.read_vehicle_params()
        for w in params.warnings(lc.system_id):
            warnings.append(w)
            log.warning("%s", w)
        self.output.prepare(self.cfg)
        outcome = self.rover.arm(timeout_s=lc.arm_timeout_s)
        if outcome.reasons:
            log.info("armed after %d attempts: %s", outcome.attempts, "; ".join(outcome.reasons))

    # ---- the run -------------------------------------------------------------------------------
    def run(self) -> RunOutcome:
        t0 = self.t0 = self.clock() if self.t0_s is None else self.t0_s
        warnings: list[str] = []
        outcome = RunOutcome(Phase.WAIT_LINK, Reason.NONE, "", warnings=warnings)
        self._event(0.0, "info", "start", {"config": to_dict(self.cfg)})
        try:
            self._start_link(t0, warnings)
        except LinkCancelled:
            return self._finish(outcome, Phase.ABORTED, Reason.INTERRUPTED, "interrupted during start-up",
                                t0)
        except AutopilotRefused as exc:  # the heartbeat is fresh: not a lost link
            return self._finish(outcome, Phase.ABORTED, Reason.AUTOPILOT_REFUSED, str(exc), t0)
        except LinkError as exc:
            return self._finish(outcome, Phase.ABORTED, Reason.LINK_LOST, str(exc), t0)
        if self.stop_event.is_set():
            return self._finish(outcome, Phase.ABORTED, Reason.INTERRUPTED, "interrupted", t0)
        self._set_phase(self.clock() - t0, Phase.WAIT_TARGET)
        try:
            with tick_thread_priority(self.cfg.runtime.realtime_priority) as scheduling:
                outcome.scheduling = scheduling.description
                if scheduling.fell_back:
                    warnings.append(f"tick thread: {scheduling.description}; grant CAP_SYS_NICE "
                                    "(docs/runtime.md) or set runtime.realtime_priority = 0")
                    log.warning("%s", warnings[-1])
                self._event(self.clock() - t0, "info", "scheduling",
                            {"tick_thread": scheduling.description})
                self._sched = ThreadSchedStat()
                try:
                    return self._loop(outcome, t0)
                finally:
                    self._sched.close()
        except LinkDown as exc:  # a write failed: the transport is gone
            return self._link_lost(outcome, t0, f"link write failed: {exc}")
        except BaseException as exc:
            # Never leave the rover driving on the last setpoint: stop (and HOLD) first.
            self._event(self.clock() - t0, "error", "exception", {"detail": repr(exc)})
            self._finish(outcome, Phase.ABORTED, Reason.NONE, f"exception: {exc!r}", t0)
            raise

    def _loop(self, outcome: RunOutcome, t0: float) -> RunOutcome:
        cfg = self.cfg
        dt = cfg.controller.dt_s
        rc = cfg.runtime
        late_budget = (rc.late_factor - 1.0) * dt
        t_wait_start = self.clock()
        jitter = self._jitter_ms
        consecutive_late = 0
        streak = 0
        last_frame_id = -1
        terminal_ticks = 0
        stale_since: float | None = None
        stale_names: tuple[str, ...] = ()
        k = 0
        t_sched0 = self.clock()
        while True:
            t_sched = t_sched0 + k * dt
            delay = t_sched - self.clock()
            if delay > 0 and self.stop_event.wait(delay):
                pass
            now = self.clock()
            if self.stop_event.is_set():
                self._safe_stop()
                return self._finish(outcome, Phase.ABORTED, Reason.INTERRUPTED,
                                    "stopped by signal: stop command sent", t0)
            lateness = now - t_sched
            jitter.append(lateness * 1e3)
            late = lateness > late_budget
            if lateness > dt:
                # Far behind (a stall): re-anchor the schedule instead of bursting.
                t_sched0 = now - k * dt
            if late:
                outcome.late_ticks += 1
                consecutive_late += 1
            else:
                consecutive_late = 0
            t_run = now - t0
            tick_start = time.perf_counter()
            cpu_start, runqueue_start = self._tick_start()
            snap = self.conn.snapshot()
            # --- link and telemetry failsafes ---
            if not self.conn.link_alive(now):
                return self._link_lost(outcome, t0, "autopilot heartbeat lost")
            stale = snap.stale_fields(cfg.docking.telemetry_timeout_s, now, ("attitude", "vfr_hud"))
            if stale and stale_since is None:
                # Stop at once. Whether the telemetry alone stopped or the whole link went
                # silent shows only at the autopilot's next (1 Hz) heartbeat: decide then.
                self._safe_stop()
                stale_since = now
                stale_names = stale
                if self.core is not None:
                    self.core.abort(t_run, Reason.TELEMETRY_STALE)
                self._event(t_run, "failsafe", "telemetry_stale_stop", {"stale": list(stale)})
            if stale_since is not None:
                hb = snap.heartbeat
                if hb is not None and hb.t_rx_s > stale_since:  # link alive, telemetry missing
                    return self._finish(outcome, Phase.ABORTED, Reason.TELEMETRY_STALE,
                                        f"telemetry stale: {', '.join(stale_names)}: stop sent", t0)
                self._safe_stop()
                k += 1
                continue
            if self.vision.failure is not None:  # the vision process is gone: no camera
                self._safe_stop()
                return self._finish(outcome, Phase.ABORTED, Reason.VISION_FAILED,
                                    f"{self.vision.failure}: stop sent", t0)
            if consecutive_late > rc.max_consecutive_late:
                self._safe_stop()
                return self._finish(outcome, Phase.ABORTED, Reason.DEADLINE_MISSED,
                                    f"{consecutive_late} late ticks in a row", t0)
            assert snap.attitude is not None and snap.vfr_hud is not None
            att = snap.attitude.value
            yaw = att.yaw_ned_rad
            speed = snap.vfr_hud.value.groundspeed_m_s
            sighting = self.vision.latest()
            fresh: Sighting | None = None
            if sighting is not None and sighting.frame_id != last_frame_id:
                last_frame_id = sighting.frame_id
                if now - sighting.t_capture_s <= rc.frame_max_age_s:
                    fresh = sighting
            # A bearing outside the camera's view is no sighting (a garbage detection once fixed
            # the dock axis at acquisition 24 rad off and ended in a DOCKED 0.7 m short).
            seen = (fresh is not None and fresh.detection.detected
                    and fresh.detection.confidence >= rc.min_confidence
                    and abs(fresh.detection.bearing_rad) <= cfg.camera.half_view_rad)
            telemetry = {"yaw_ned_rad": yaw, "yaw_rate_ned_rad_s": att.yaw_rate_ned_rad_s,
                         "speed_m_s": speed, "age_s": now - snap.attitude.t_rx_s}
            sp: SteeringSetpoint | None = None
            if self.phase == Phase.WAIT_TARGET:
                streak = streak + 1 if seen else (streak if fresh is None else 0)
                sp = self.output.idle()
                if streak >= rc.acquire_frames and fresh is not None:
                    self._acquire(t_run, yaw, speed, fresh)
                elif now - t_wait_start > rc.wait_target_timeout_s:
                    return self._finish(outcome, Phase.ABORTED, Reason.TARGET_LOST,
                                        f"pylon not seen within {rc.wait_target_timeout_s:.0f} s", t0)
                else:
                    self._tick_end(tick_start, cpu_start, runqueue_start)
                    k += 1
                    continue
            core = self.core
            assert core is not None and self.alpha is not None
            obs = self._observe(t_run, t0, snap, fresh, seen)
            before = core.phase
            res = core.tick(obs)
            if core.yaw_check.agrees != self._yaw_agrees:
                self._yaw_agrees = core.yaw_check.agrees
                self._event(t_run, "failsafe" if not self._yaw_agrees else "info",
                            "yaw_rate_disagrees" if not self._yaw_agrees else "yaw_rate_agrees",
                            {"detail": "the autopilot's yaw rate and its heading disagree: the "
                             "heading is predicted from the steering instead" if not self._yaw_agrees
                             else "the yaw rate agrees with the heading again"})
                if not self._yaw_agrees:
                    log.warning("yaw rate disagrees with the heading: predicting from the steering")
            implausible = core.telemetry.implausible
            if implausible != self._implausible:
                self._implausible = implausible
                self._event(t_run, "failsafe" if implausible else "info",
                            "telemetry_rejected" if implausible else "telemetry_plausible",
                            {"entries": list(implausible), "rejected": dict(core.telemetry.rejected),
                             "raw": {"speed_m_s": speed, "yaw_rate_ned_rad_s": att.yaw_rate_ned_rad_s}})
                if implausible:
                    log.warning("implausible telemetry not used: %s", ", ".join(implausible))
            # The speed the turn rate is computed with: the measured one when plausible, else
            # the filter's (the link clamps both to the vehicle's limits in any case).
            used = res.used
            v_used = (used.speed_m_s if used is not None and used.speed_m_s is not None
                      else float(res.estimate.x[3]))
            if res.phase != before:
                self._set_phase(t_run, res.phase, str(res.reason))
            else:
                self.phase = res.phase
            if res.phase.moving:
                try:
                    sp = self.output.command(t_run, (float(res.u[0]), float(res.u[1])), v_used,
                                             float(res.estimate.x[0]), fresh if seen else None)
                    if fresh is not None:
                        self._latency_ms.append((self.clock() - fresh.t_capture_s) * 1e3)
                except InvalidSetpoint as exc:
                    core.abort(t_run, Reason.SOLVER_FAILURE)
                    self._event(t_run, "error", "invalid_setpoint", {"detail": str(exc)})
                    sp = None
            else:
                sp = self.output.halt()
            self._control_compute_ms.append(self._tick_end(tick_start, cpu_start, runqueue_start))
            self._control_cpu_ms.append(self._cpu_ms[-1])
            if self.log is not None or self.live is not None:
                det = fresh.detection.to_dict() if fresh is not None else None
                rec = tick_record(
                    self.seq, res, time.time(), obs=obs, aux_names=core.estimator.aux,
                    frame_id=fresh.frame_id if fresh is not None else None,
                    frame_t_s=(fresh.t_capture_s - t0) if fresh is not None else None,
                    detection=det, telemetry=telemetry,
                    sent=None if sp is None else {"yaw_rate_ned_rad_s": sp.yaw_rate_ned_rad_s,
                                                  "thrust": sp.thrust},
                    late=late,
                )
                if self.log is not None:
                    self.log.write_tick(rec)
                if self.live is not None:
                    self.live.offer(rec)
            self.seq += 1
            k += 1
            ended = self.output.verdict(speed)
            if ended is not None:
                outcome.final_estimate = tuple(float(v) for v in res.estimate.x)
                outcome.ticks = k
                return self._finish(outcome, ended.phase, ended.reason, ended.message, t0)
            if res.phase.terminal:
                terminal_ticks += 1
                stopped = used is not None and used.speed_m_s is not None and abs(v_used) < 0.02
                if terminal_ticks >= round(1.0 / dt) or stopped:
                    outcome.final_estimate = tuple(float(v) for v in res.estimate.x)
                    outcome.ticks = k
                    msg = _END_MESSAGES.get((res.phase, res.reason), str(res.reason))
                    if res.reason == Reason.TELEMETRY_IMPLAUSIBLE:
                        msg += f" ({', '.join(core.telemetry.implausible)})"
                    return self._finish(outcome, res.phase, res.reason, msg, t0)

    def _tick_start(self) -> tuple[float, float]:
        """The loop thread's (CPU time, run-queue wait) at a tick's start (s); records the
        run-queue wait since the previous tick's end: the core withheld after the wake-up."""
        assert self._sched is not None
        cpu, runqueue = self._sched.read()
        self._wake_runqueue_ms.append((runqueue - self._runqueue_end_s) * 1e3)
        return cpu, runqueue

    def _tick_end(self, tick_start: float, cpu_start: float, runqueue_start: float) -> float:
        """Record a finished tick's wall time, CPU time and run-queue wait (ms); returns the
        wall time."""
        assert self._sched is not None
        wall_ms = (time.perf_counter() - tick_start) * 1e3
        cpu, runqueue = self._sched.read()
        self._runqueue_end_s = runqueue
        self._compute_ms.append(wall_ms)
        self._cpu_ms.append((cpu - cpu_start) * 1e3)
        self._runqueue_ms.append((runqueue - runqueue_start) * 1e3)
        return wall_ms

    def _observe(self, t_run: float, t0: float, snap: TelemetrySnapshot, fresh: Sighting | None,
                 seen: bool) -> Observation:
        """The tick's :class:`Observation` from the newest telemetry and the fresh sighting (the
        one place the live inputs are assembled; the core decides how each is used)."""
        alpha = self.alpha
        assert alpha is not None and snap.attitude is not None and snap.vfr_hud is not None
        att = snap.attitude.value
        speed = snap.vfr_hud.value.groundspeed_m_s
        heading = frames.yaw_ned_to_dock_heading(att.yaw_ned_rad, alpha)
        bearing = bearing_t = heading_at = None
        # A pylon wider than the view (its edges cut by the image border) still counts as
        # seen, but its bearing is biased: the filter dead-reckons instead.
        if seen and fresh is not None and not fresh.detection.edges_clipped:
            bearing = fresh.detection.bearing_rad
            bearing_t = fresh.t_exposure_s - t0
            at = self.conn.history.yaw_at(fresh.t_exposure_s)
            if at is not None and abs(at.outside_s) <= MAX_HEADING_HOLD_S:
                heading_at = frames.yaw_ned_to_dock_heading(at.yaw_ned_rad, alpha)
        lp = snap.local_position
        if lp is not None and lp.t_rx_s != self._track_t:
            self._track_t = lp.t_rx_s
            at = self.conn.history.yaw_at(lp.t_rx_s)
            yaw = att.yaw_ned_rad if at is None else at.yaw_ned_rad
            self._track.add(lp.t_rx_s, lp.value.north_m, lp.value.east_m, yaw)
        track = self._track.offset(t_run + t0)
        # Always measured (the core uses it in the filter only with estimator.size_range, but
        # always as the camera's evidence against a DOCKED).
        range_m = size_range_m(fresh.detection) if (seen and fresh is not None) else None
        return Observation(
            t_s=t_run, bearing_rad=bearing, bearing_t_s=bearing_t, heading_rad=heading,
            heading_at_bearing_rad=heading_at,
            yaw_rate_rad_s=frames.yaw_rate_ned_to_dock(att.yaw_rate_ned_rad_s),
            speed_m_s=speed, track_offset_rad=track, range_m=range_m, target_seen=seen)

    def _acquire(self, t_run: float, yaw: float, speed: float, s: Sighting) -> None:
        cfg = self.cfg
        bearing = s.detection.bearing_rad
        if cfg.runtime.dock_axis_deg is not None:
            alpha = math.radians(cfg.runtime.dock_axis_deg)
        else:
            alpha = frames.line_of_sight_azimuth_ned(yaw, bearing)
        psi = frames.yaw_ned_to_dock_heading(yaw, alpha)
        if not self.limits.speed_ok(speed):
            speed = 0.0  # an implausible reading is no prior (the rover was held stopped)
        rho0 = cfg.estimator.initial_range_m
        if cfg.runtime.initial_range == "size" and math.isfinite(s.detection.range_m):
            rho0 = float(s.detection.range_m)
        x0 = np.array([rho0, frames.wrap_angle(psi + bearing), psi, speed])
        self.alpha = alpha
        self.output.acquired(alpha)
        self.core = DockingCore(cfg, x0, t_run)
        self._set_phase(t_run, Phase.APPROACH, "target_acquired")
        self._event(t_run, "info", "acquired", {
            "dock_axis_ned_rad": alpha, "x0": [float(v) for v in x0], "frame_id": s.frame_id,
        })

    def _link_lost(self, outcome: RunOutcome, t0: float, what: str) -> RunOutcome:
        """Stop sending (the autopilot's GUIDED timeout stops the rover), wait for the link to
        come back, then abort with the stop command and HOLD (see the module doc)."""
        t_lost = self.clock()
        if self.core is not None:
            self.core.abort(t_lost - t0, Reason.LINK_LOST)
        self._event(t_lost - t0, "failsafe", "link_lost", {
            "detail": what, "link": self.conn.describe_state(),
            "wait_s": self.cfg.link.connect_timeout_s})
        deadline = t_lost + self.cfg.link.connect_timeout_s
        back = False
        while not self.stop_event.is_set() and self.clock() < deadline:
            hb = self.conn.snapshot().heartbeat
            if (self.conn.status().transport_open and hb is not None and hb.t_rx_s > t_lost
                    and self.conn.link_alive()):
                back = True
                break
            self.stop_event.wait(0.05)
        if back:
            msg = f"{what}; link back after {self.clock() - t_lost:.1f} s: stop and HOLD sent"
        elif self.stop_event.is_set():
            msg = (f"{what}; stopped by signal after {self.clock() - t_lost:.1f} s waiting for the "
                   "link: the autopilot's GUIDED timeout stops the rover")
        else:
            msg = (f"{what}; link not back within {self.cfg.link.connect_timeout_s:.0f} s: "
                   "the autopilot's GUIDED timeout stops the rover")
        return self._finish(outcome, Phase.ABORTED, Reason.LINK_LOST, msg, t0)

    def _safe_stop(self) -> None:
        try:
            self.output.halt()
        except LinkError as exc:  # the link may be the thing that failed
            log.warning("stop command not sent: %s", exc)

    def _fill_timing(self, outcome: RunOutcome) -> None:
        if self._compute_ms:
            outcome.compute_ms_p50, outcome.compute_ms_p99 = _p50_p99(self._compute_ms)
        if self._control_compute_ms:
            outcome.control_compute_ms_p50, outcome.control_compute_ms_p99 = _p50_p99(
                self._control_compute_ms)
        if self._latency_ms:
            outcome.capture_to_send_ms_p50, outcome.capture_to_send_ms_p99 = _p50_p99(
                self._latency_ms)
        if self._jitter_ms:
            outcome.jitter_ms_p99 = float(np.percentile(np.abs(self._jitter_ms), 99))

    @property
    def timing_samples(self) -> dict[str, list[float]]:
        """The raw per-tick figures (ms): whole-tick compute, compute of the ticks that ran the
        docking core, the CPU time of those ticks (this thread's; wall minus preemption and
        waiting), schedule lateness (jitter), frame capture -> setpoint written. Where the
        ticks' wall time goes (:class:`ThreadSchedStat`), per tick of ``compute_ms``: the loop
        thread's CPU time (``cpu_ms``) and its wait for a core (``runqueue_ms``), the rest being
        blocked (the interpreter lock); per tick of ``jitter_ms``: its wait for a core between
        the previous tick's end and its start (``wake_runqueue_ms``; NaN for the first, and
        everywhere without ``/proc/thread-self/schedstat``)."""
        return {"compute_ms": list(self._compute_ms),
                "control_compute_ms": list(self._control_compute_ms),
                "control_cpu_ms": list(self._control_cpu_ms),
                "cpu_ms": list(self._cpu_ms),
                "runqueue_ms": list(self._runqueue_ms),
                "wake_runqueue_ms": list(self._wake_runqueue_ms),
                "jitter_ms": list(self._jitter_ms),
                "capture_to_send_ms": list(self._latency_ms)}

    def _finish(self, outcome: RunOutcome, phase: Phase, reason: Reason, message: str,
                t0: float) -> RunOutcome:
        t_run = self.clock() - t0
        outcome.phase, outcome.reason, outcome.message = phase, reason, message
        outcome.dock_axis_ned_rad = self.alpha
        if self.core is not None and not outcome.final_estimate:
            outcome.final_estimate = tuple(float(v) for v in self.core.estimate.x)
        if self.core is not None:
            outcome.telemetry_rejected = dict(self.core.telemetry.rejected)
        if outcome.ticks == 0:
            outcome.ticks = len(self._compute_ms)
        self._fill_timing(outcome)
        outcome.samples = self.timing_samples
        self._safe_stop()
        if self.cfg.runtime.hold_on_exit:
            try:
                self.rover.request_mode(RoverMode.HOLD)
            except LinkError as exc:
                log.warning("HOLD not requested: %s", exc)
        kind = "info" if phase == Phase.DOCKED else "failsafe"
        self.phase = phase
        self._event(t_run, kind, str(reason), {"message": message, "phase": str(phase)})
        return outcome


def _p50_p99(values: list[float]) -> tuple[float, float]:
    p50, p99 = np.percentile(values, [50, 99])
    return float(p50), float(p99)
