"""One control tick: estimator update, supervisor, controller; the same code in every use.

:class:`DockingCore` composes the estimator (``estimator.kind``: the square-root EKF or UKF behind
one interface, :mod:`lqd_hil.estimation.estimator`), the docking supervisor and the controller (LQD or
CE) into the step that the offline simulator, the live runtime and log replay all call. It owns no
clock and no I/O: the caller passes the tick's time and measurements, so the same inputs give the
same commands bit for bit.

Order within a tick at time t:

0. the observation's telemetry checked against the vehicle's limits
   (:class:`~lqd_hil.plausibility.TelemetryCheck`): an implausible speed, yaw rate or heading is
   not used (None from here on, :attr:`TickResult.used`);
1. predict the estimate from the previous tick to t with the command that was in force
   (and the measured turn rate and ground speed of the :class:`~lqd_hil.observation.Observation`,
   when ``runtime.use_measured_yaw_rate`` / ``runtime.use_measured_speed`` say so; a yaw rate
   that disagrees with the compass, :class:`YawRateCheck`, is not used);
2. measurement update with z = [beta - psi, psi, V] built from the observation (:meth:`DockingCore.z`:
   the camera bearing corrected by the camera's mounting offset and moved from its exposure time
   to t; the camera row dropped near the edge of the view and in the stopping zone unless
   ``docking.camera_in_zone``), the direction of travel (``estimator.use_track_offset``) and, with
   ``estimator.size_range``, the size-based range (dropped with the camera row; ignored when the
   option is off, so a replay with the option off is the bearing-only counterfactual);
3. telemetry implausible longer than ``docking.telemetry_timeout_s``: ABORTED
   ``telemetry_implausible``; supervisor transition on the estimated range, where a DOCKED that
   the latest size-based range contradicts (:func:`~lqd_hil.plausibility.dock_contradicted`)
   becomes ABORTED ``estimate_inconsistent``; the target-lost rule (pylon unseen longer
   than ``docking.target_lost_timeout_s`` in APPROACH);
4. the controller's command in APPROACH and STOPPING_ZONE (gain frozen and K_lambda dropped in the
   zone), stop otherwise; below ``docking.terminal_range_m`` with ``docking.terminal_steering =
   "heading_hold"`` the steering is the heading hold of :mod:`lqd_hil.terminal` (speed command kept);
   the command clamped to |steering| <= ``vehicle.max_steer_deg``, speed in
   [0, ``vehicle.design_speed_m_s``].
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from lqd_hil.config import Config
from lqd_hil.control.controllers import Controller, ControlOutput, make_controller
from lqd_hil.docking import Phase, Reason, SupervisorState, abort, start, supervise
from lqd_hil.estimation.estimate import Estimate
from lqd_hil.estimation.estimator import NO_UPDATE, Estimator, EstimatorError, UpdateInfo, make_estimator
from lqd_hil.model import wrap_angle
from lqd_hil.numeric import all_finite
from lqd_hil.observation import Observation
from lqd_hil.plausibility import TelemetryCheck, dock_contradicted, drove_past
from lqd_hil.terminal import terminal_speed_m_s, terminal_steering_rad

#: Longest exposure-to-tick delay the core corrects a bearing over (s); an older bearing is not used.
MAX_BEARING_LAG_S = 0.5

STOP = np.zeros(2)
STOP.setflags(write=False)


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


class YawRateCheck:
    """Whether the measured yaw rate agrees with the compass: over the last ``window_s`` the
    integrated rate and the change of heading must agree within ``tolerance_rad`` plus
    ``max_bias_rad_s`` per second of window (a bias that size the filter's gyro-bias state takes
    up). While they disagree (a wrong sign, a wrong scale, a stuck gyro) the heading is predicted
    from the steering model instead, and ``disagreements`` counts the ticks."""

    def __init__(self, window_s: float = 2.0, tolerance_rad: float = math.radians(3.0),
                 max_bias_rad_s: float = math.radians(1.0)) -> None:
        self.window_s = window_s
        self.limit = tolerance_rad + max_bias_rad_s * window_s
        self._samples: list[tuple[float, float, float]] = []  # (t, unwrapped heading, integral)
        self.disagreements = 0
        self.agrees = True

    def update(self, t_s: float, heading_rad: float | None, rate_rad_s: float | None) -> bool:
        if heading_rad is None or rate_rad_s is None or not all_finite(heading_rad, rate_rad_s):
            return self.agrees
        if self._samples:
            t0, h0, i0 = self._samples[-1]
            dt = t_s - t0
            if dt <= 0.0:
                return self.agrees
            heading = h0 + wrap_angle(heading_rad - h0)
            self._samples.append((t_s, heading, i0 + rate_rad_s * dt))
        else:
            self._samples.append((t_s, heading_rad, 0.0))
        while len(self._samples) > 2 and t_s - self._samples[1][0] >= self.window_s:
            del self._samples[0]
        ta, ha, ia = self._samples[0]
        tb, hb, ib = self._samples[-1]
        if tb - ta >= 0.5 * self.window_s:
            self.agrees = abs((hb - ha) - (ib - ia)) <= self.limit
        if not self.agrees:
            self.disagreements += 1
        return self.agrees


@dataclass(frozen=True, slots=True)
class TickResult:
    """Everything one tick decided; the flight recorder and the simulator read it."""

    t_s: float
    estimate: Estimate
    update: UpdateInfo
    z: tuple[float | None, ...]
    """The measurement handed to the filter: [beta - psi, psi, V] (None where not used), plus the
    size-based range as a 4th entry when ``estimator.size_range`` is on."""
    phase: Phase
    reason: Reason
    u: np.ndarray
    control: ControlOutput | None
    compute_s: float
    used: Observation | None = None
    """The observation as the core used it: implausible telemetry set to None
    (:class:`~lqd_hil.plausibility.TelemetryCheck`)."""
    compute_cpu_s: float = 0.0
    """CPU time of the tick on its thread (``compute_s`` is wall time: it includes the time the
    thread waited for a core on a loaded machine)."""


class DockingCore:
    """Estimator + supervisor + controller for one docking run.

    ``estimator`` is the filter ``estimator.kind`` chooses
    (:func:`~lqd_hil.estimation.estimator.make_estimator`); ``x0`` is the filter's prior mean
    [rho, beta, psi, V] (the initial covariance is the config's); ``t0_s`` the time of the first
    tick. State between ticks: the estimate, the supervisor state, the command in force, and the
    controller's warm start (see its documentation).
    """

    def __init__(self, cfg: Config, x0: np.ndarray, t0_s: float = 0.0, phase: Phase = Phase.APPROACH) -> None:
        self.cfg = cfg
        self.estimator: Estimator = make_estimator(cfg)
        self.controller: Controller = make_controller(cfg)
        self.estimate = self.estimator.initial(np.asarray(x0, dtype=float),
                                         np.asarray(cfg.estimator.initial_covariance), t0_s)
        self.state: SupervisorState = start(t0_s, phase)
        self.u: np.ndarray = STOP
        self.rejected_measurements = 0
        self.range_used = 0
        self.range_gated = 0
        self.last_seen_s = t0_s
        self._mount = cfg.camera.mount_yaw_rad
        self._edge = cfg.camera.half_view_rad - cfg.camera.edge_margin_rad
        self.yaw_check = YawRateCheck()
        self.telemetry = TelemetryCheck.from_config(cfg, t0_s)
        self.seen_range: tuple[float, float] | None = None  # (t, size-based range), the latest
        #: distance driven (m): |measured ground speed| (the estimate's when not measured)
        #: integrated over the ticks; and its value at ``seen_range``'s frame
        self.odometer_m = 0.0
        self.seen_odometer_m = 0.0
        self._u_max = (cfg.vehicle.max_steer_rad, cfg.vehicle.design_speed_m_s)

    @property
    def phase(self) -> Phase:
        return self.state.phase

    def begin(self, t_s: float, x0: np.ndarray | None = None) -> None:
        """Enter APPROACH at ``t_s`` (the live runtime's target acquisition), optionally re-seeding
        the filter's prior mean."""
        if x0 is not None:
            self.estimate = self.estimator.initial(np.asarray(x0, dtype=float),
                                             np.asarray(self.cfg.estimator.initial_covariance), t_s)
        self.estimate = dataclasses.replace(self.estimate, t_s=t_s)
        self.state = start(t_s, Phase.APPROACH)
        self.last_seen_s = t_s
        self.telemetry.restart(t_s)

    def abort(self, t_s: float, reason: Reason) -> None:
        """Enter ABORTED (the command becomes stop)."""
        self.state = abort(self.state, t_s, reason)
        self.u = STOP

    def z(self, obs: Observation, est: Estimate) -> tuple[float | None, float | None, float | None]:
        """The paper's z = [beta - psi, psi, V] at ``obs.t_s`` from an observation, given the
        predicted estimate.

        The camera row: the bearing plus the camera's mounting offset (``camera.mount_yaw_deg``),
        plus the body's turn since the frame's exposure (``heading - heading_at_bearing``) and the
        line of sight's own motion over that time (``beta_dot * lag`` at the estimate, eq. 34):
        what the camera would have seen at t. Not used within ``camera.edge_margin_deg`` of the
        half-view edge (a pylon at the edge of the view is cut and its centre biased) or when the
        frame is older than ``MAX_BEARING_LAG_S``."""
        z1: float | None = None
        b = obs.bearing_rad
        if b is not None and math.isfinite(b) and abs(b) < self._edge:
            z1 = b + self._mount
            lag = 0.0 if obs.bearing_t_s is None else obs.t_s - obs.bearing_t_s
            if not (0.0 <= lag <= MAX_BEARING_LAG_S):
                z1 = None
            else:
                if obs.heading_at_bearing_rad is not None and obs.heading_rad is not None:
                    z1 += wrap_angle(obs.heading_at_bearing_rad - obs.heading_rad)
                if lag > 0.0:
                    x = est.x
                    v = x[3] if obs.speed_m_s is None else obs.speed_m_s
                    beta_dot = v / max(float(x[0]), self.cfg.estimator.range_floor_m) * math.sin(x[1] - x[2])
                    z1 += beta_dot * lag
        elif b is not None and not math.isfinite(b):
            z1 = b  # the filter rejects and counts it
        return (z1, obs.heading_rad, obs.speed_m_s)

    def tick(self, obs: Observation) -> TickResult:
        """Run one tick at ``obs.t_s`` with what the observation holds (see the module doc)."""
        t_start = time.perf_counter()
        c_start = time.thread_time()
        cfg = self.cfg
        rc = cfg.runtime
        t_s = obs.t_s
        est = self.estimate
        control: ControlOutput | None = None
        obs = self.telemetry.check(obs)
        if obs.target_seen:
            self.last_seen_s = t_s
        if t_s > est.t_s:
            v = obs.speed_m_s if obs.speed_m_s is not None else float(est.x[3])
            if math.isfinite(v):
                self.odometer_m += abs(v) * (t_s - est.t_s)
        if obs.range_m is not None and math.isfinite(obs.range_m):
            self.seen_range = (t_s, obs.range_m)
            self.seen_odometer_m = self.odometer_m
        if self.state.phase.terminal:
            # The run is over: the estimate is frozen (near the dock the camera geometry is
            # degenerate) and the command is stop.
            self.u = STOP
            return TickResult(t_s, est, NO_UPDATE, self._recorded((None, None, None), None),
                              self.state.phase, self.state.reason, self.u, None,
                              time.perf_counter() - t_start, obs, time.thread_time() - c_start)
        range_m = obs.range_m if cfg.estimator.size_range else None
        z: tuple[float | None, float | None, float | None] = (None, None, None)
        try:
            dt = t_s - est.t_s
            if dt > 0.0:
                rate_ok = self.yaw_check.update(t_s, obs.heading_rad, obs.yaw_rate_rad_s)
                est = self.estimator.predict(est, self.u, dt,
                                       obs.yaw_rate_rad_s if (rc.use_measured_yaw_rate and rate_ok)
                                       else None,
                                       obs.speed_m_s if rc.use_measured_speed else None)
            z = self.z(obs, est)
            if self.state.phase == Phase.STOPPING_ZONE and not cfg.docking.camera_in_zone:
                z = (None, z[1], z[2])
                range_m = None
            if z[0] is None:
                range_m = None
            track = obs.track_offset_rad if cfg.estimator.use_track_offset else None
            est, info = self.estimator.update(est, z, range_m, track)
        except EstimatorError:
            self.abort(t_s, Reason.ESTIMATOR_FAILURE)
            info = NO_UPDATE
        self.rejected_measurements += info.rejected
        self.range_used += info.range_used
        self.range_gated += info.range_gated
        self.estimate = est
        if self.telemetry.persistent(t_s):
            self.abort(t_s, Reason.TELEMETRY_IMPLAUSIBLE)
        before = self.state
        self.state = supervise(cfg.docking, self.state, t_s, float(est.x[0]),
                               wrap_angle(float(est.x[1]) - float(est.x[2])))
        if self.state.phase == Phase.DOCKED and dock_contradicted(
                cfg, self.telemetry.limits, t_s, self.seen_range):
            self.state = abort(before, t_s, Reason.ESTIMATE_INCONSISTENT)
        if ((self.state.phase.moving or self.state.phase == Phase.DOCKED)
                and drove_past(self.seen_range, self.seen_odometer_m, self.odometer_m)):
            self.state = before.to(Phase.STOPPED, t_s, Reason.PASSED_ABEAM)
        if (self.state.phase == Phase.APPROACH
                and t_s - self.last_seen_s > cfg.docking.target_lost_timeout_s):
            self.abort(t_s, Reason.TARGET_LOST)
        if self.state.phase.moving:
            control = self.controller.step(est, frozen=self.state.phase == Phase.STOPPING_ZONE)
            if control.status == "stop":
                self.abort(t_s, Reason.SOLVER_FAILURE)
            else:
                delta_t = terminal_steering_rad(cfg, est.x)
                v_t = terminal_speed_m_s(cfg, est.x, float(control.u[1]))
                u = control.u
                if delta_t is not None or v_t != control.u[1]:
                    u = _readonly(np.array([control.u[0] if delta_t is None else delta_t, v_t]))
                self.u = self._limited(u)
        else:
            self.u = STOP
        return TickResult(
            t_s=t_s,
            estimate=est,
            update=info,
            z=self._recorded(z, range_m),
            phase=self.state.phase,
            reason=self.state.reason,
            u=self.u,
            control=control,
            compute_s=time.perf_counter() - t_start,
            used=obs,
            compute_cpu_s=time.thread_time() - c_start,
        )

    def _limited(self, u: np.ndarray) -> np.ndarray:
        """``u`` within the vehicle's limits: |steering| <= ``vehicle.max_steer_deg``, speed in
        [0, ``vehicle.design_speed_m_s``] (NaN kept: the link refuses it)."""
        d, v = u.tolist()  # two Python floats: cheaper than half a dozen numpy calls on a 2-vector
        d_max, v_max = self._u_max
        if (abs(d) <= d_max and 0.0 <= v <= v_max) or not (math.isfinite(d) and math.isfinite(v)):
            return u
        return _readonly(np.array([min(max(d, -d_max), d_max), min(max(v, 0.0), v_max)]))

    def _recorded(self, z: tuple[float | None, float | None, float | None],
                  range_m: float | None) -> tuple[float | None, ...]:
        return (*z, range_m) if self.cfg.estimator.size_range else z
