"""One control tick: estimator update, supervisor, controller; the same code in every use.

:class:`DockingCore` composes the square-root EKF, the docking supervisor and the controller (LQD or
CE) into the step that the offline simulator, the live runtime and log replay all call. It owns no
clock and no I/O: the caller passes the tick's time and measurements, so the same inputs give the
same commands bit for bit.

Order within a tick at time t:

1. predict the estimate from the previous tick to t with the command that was in force
   (and the measured turn rate, when the caller has one);
2. measurement update with z = [beta - psi, psi, V] (the camera row dropped in the stopping zone
   unless ``docking.camera_in_zone``) and, with ``estimator.size_range``, the size-based range
   the caller passes (dropped with the camera row; ignored when the option is off, so a replay
   with the option off is the bearing-only counterfactual);
3. supervisor transition on the estimated range;
4. the controller's command in APPROACH and STOPPING_ZONE (gain frozen and K_lambda dropped in the
   zone), stop otherwise; below ``docking.terminal_range_m`` with ``docking.terminal_steering =
   "heading_hold"`` the steering is the heading hold of :mod:`lqd_hil.terminal` (speed command kept).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from lqd_hil.config import Config
from lqd_hil.control.controllers import Controller, ControlOutput, make_controller
from lqd_hil.docking import Phase, Reason, SupervisorState, abort, start, supervise
from lqd_hil.estimation.estimate import Estimate
from lqd_hil.estimation.srekf import EstimatorError, SquareRootEKF, UpdateInfo
from lqd_hil.terminal import terminal_steering_rad

STOP = np.zeros(2)
STOP.setflags(write=False)


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True, slots=True)
class TickResult:
    """Everything one tick decided; the flight recorder and the simulator read it."""

    t_s: float
    estimate: Estimate
    update: UpdateInfo
    phase: Phase
    reason: Reason
    u: np.ndarray
    control: ControlOutput | None
    compute_s: float


class DockingCore:
    """Estimator + supervisor + controller for one docking run.

    ``x0`` is the filter's prior mean [rho, beta, psi, V] (the initial covariance is the config's);
    ``t0_s`` the time of the first tick. State between ticks: the estimate, the supervisor state,
    the command in force, and the controller's warm start (see its documentation).
    """

    def __init__(self, cfg: Config, x0: np.ndarray, t0_s: float = 0.0, phase: Phase = Phase.APPROACH) -> None:
        self.cfg = cfg
        self.ekf = SquareRootEKF.from_config(cfg)
        self.controller: Controller = make_controller(cfg)
        self.estimate = self.ekf.initial(np.asarray(x0, dtype=float),
                                         np.asarray(cfg.estimator.initial_covariance), t0_s)
        self.state: SupervisorState = start(t0_s, phase)
        self.u: np.ndarray = STOP
        self.rejected_measurements = 0
        self.range_used = 0
        self.range_gated = 0

    @property
    def phase(self) -> Phase:
        return self.state.phase

    def begin(self, t_s: float, x0: np.ndarray | None = None) -> None:
        """Enter APPROACH at ``t_s`` (the live runtime's target acquisition), optionally re-seeding
        the filter's prior mean."""
        if x0 is not None:
            self.estimate = self.ekf.initial(np.asarray(x0, dtype=float),
                                             np.asarray(self.cfg.estimator.initial_covariance), t_s)
        self.estimate = Estimate(self.estimate.x, self.estimate.S, t_s, self.estimate.camera_in_view)
        self.state = start(t_s, Phase.APPROACH)

    def abort(self, t_s: float, reason: Reason) -> None:
        """Enter ABORTED (the command becomes stop)."""
        self.state = abort(self.state, t_s, reason)
        self.u = STOP

    def tick(
        self,
        t_s: float,
        z: tuple[float | None, float | None, float | None],
        yaw_rate_dock_rad_s: float | None = None,
        *,
        range_m: float | None = None,
        speed_m_s: float | None = None,
    ) -> TickResult:
        """Run one tick at time ``t_s`` with measurement ``z`` (None where not measured) and,
        optionally, a range measured from the pylon's apparent size (used only with
        ``estimator.size_range``) and the measured ground speed that moves the prediction
        (``runtime.use_measured_speed``; see :meth:`SquareRootEKF.predict`)."""
        t_start = time.perf_counter()
        cfg = self.cfg
        est = self.estimate
        control: ControlOutput | None = None
        if self.state.phase.terminal:
            # The run is over: the estimate is frozen (near the dock the camera geometry is
            # degenerate) and the command is stop.
            self.u = STOP
            return TickResult(t_s, est, UpdateInfo((False, False, False), 0, (None, None, None)),
                              self.state.phase, self.state.reason, self.u, None,
                              time.perf_counter() - t_start)
        try:
            dt = t_s - est.t_s
            if dt > 0.0:
                est = self.ekf.predict(est, self.u, dt, yaw_rate_dock_rad_s, speed_m_s)
            if not cfg.estimator.size_range:
                range_m = None
            if self.state.phase == Phase.STOPPING_ZONE and not cfg.docking.camera_in_zone:
                z = (None, z[1], z[2])
                range_m = None
            est, info = self.ekf.update(est, z, range_m)
        except EstimatorError:
            self.abort(t_s, Reason.ESTIMATOR_FAILURE)
            info = UpdateInfo((False, False, False), 0, (None, None, None))
        self.rejected_measurements += info.rejected
        self.range_used += info.range_used
        self.range_gated += info.range_gated
        self.estimate = est
        self.state = supervise(cfg.docking, self.state, t_s, float(est.x[0]))
        if self.state.phase.moving:
            control = self.controller.step(est, frozen=self.state.phase == Phase.STOPPING_ZONE)
            if control.status == "stop":
                self.abort(t_s, Reason.SOLVER_FAILURE)
            else:
                delta_t = terminal_steering_rad(cfg, est.x)
                self.u = control.u if delta_t is None else _readonly(np.array([delta_t, control.u[1]]))
        else:
            self.u = STOP
        return TickResult(
            t_s=t_s,
            estimate=est,
            update=info,
            phase=self.state.phase,
            reason=self.state.reason,
            u=self.u,
            control=control,
            compute_s=time.perf_counter() - t_start,
        )
