"""Docking supervisor: phases, stop rule, failure reasons and the result codes they map to.

Shared by the offline simulator, the live runtime and replay. The supervisor is a pure state
machine: :func:`supervise` takes the previous :class:`SupervisorState` and what this tick knows,
and returns the next state, whose :class:`Phase` tells the tick what to do:

``APPROACH``       estimator and controller as designed (LQD or CE).
``STOPPING_ZONE``  entered when the estimated range falls below ``docking.stopping_zone_m``: the
                   gain frozen and the probing term K_lambda dropped (docs/paper.md pitfall 7); the camera is
                   used only if ``docking.camera_in_zone`` (otherwise dead reckoning on compass and
                   speed, as in the paper).
``DOCKED``         the estimated range fell below ``docking.stop_range_m``: the command is stop.
``STOPPED``        the run ended without docking and without a failure: the time limit, or the
                   pylon passed abeam in the stopping zone (the estimated line of sight more than
                   ``PASSED_ABEAM_RAD`` off the heading: the rover is beside the pylon, and driving
                   on only takes it away; the estimated range then grows again, and the stop rule
                   would never fire).
``ABORTED``        a failure (:class:`Reason`): the command is stop, the reason is reported.

The live runtime adds ``WAIT_LINK`` and ``WAIT_TARGET`` before ``APPROACH``.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace

from lqd_hil.config import DockingConfig


class Phase(enum.StrEnum):
    WAIT_LINK = "WAIT_LINK"
    WAIT_TARGET = "WAIT_TARGET"
    APPROACH = "APPROACH"
    STOPPING_ZONE = "STOPPING_ZONE"
    DOCKED = "DOCKED"
    STOPPED = "STOPPED"
    ABORTED = "ABORTED"

    @property
    def terminal(self) -> bool:
        return self in (Phase.DOCKED, Phase.STOPPED, Phase.ABORTED)

    @property
    def moving(self) -> bool:
        """Whether the controller commands motion in this phase."""
        return self in (Phase.APPROACH, Phase.STOPPING_ZONE)


class Reason(enum.StrEnum):
    """Why a run stopped or aborted. Each maps to one process exit code (:data:`EXIT_CODES`)."""

    NONE = "none"
    TIMEOUT = "timeout"
    TARGET_LOST = "target_lost"
    TELEMETRY_STALE = "telemetry_stale"
    LINK_LOST = "link_lost"
    SOLVER_FAILURE = "solver_failure"
    ESTIMATOR_FAILURE = "estimator_failure"
    INTERRUPTED = "interrupted"
    DEADLINE_MISSED = "deadline_missed"
    AUTOPILOT_REFUSED = "autopilot_refused"
    PASSED_ABEAM = "passed_abeam"
    TELEMETRY_IMPLAUSIBLE = "telemetry_implausible"
    ESTIMATE_INCONSISTENT = "estimate_inconsistent"
    VISION_FAILED = "vision_failed"


#: Process exit code per outcome; 0 only for DOCKED. 2 is reserved for usage and config errors.
EXIT_CODES: dict[tuple[Phase, Reason], int] = {
    (Phase.DOCKED, Reason.NONE): 0,
    (Phase.STOPPED, Reason.TIMEOUT): 3,
    (Phase.ABORTED, Reason.TARGET_LOST): 4,
    (Phase.ABORTED, Reason.TELEMETRY_STALE): 5,
    (Phase.ABORTED, Reason.LINK_LOST): 6,
    (Phase.ABORTED, Reason.SOLVER_FAILURE): 7,
    (Phase.ABORTED, Reason.ESTIMATOR_FAILURE): 8,
    (Phase.ABORTED, Reason.INTERRUPTED): 9,
    (Phase.ABORTED, Reason.DEADLINE_MISSED): 10,
    (Phase.ABORTED, Reason.AUTOPILOT_REFUSED): 11,
    (Phase.STOPPED, Reason.PASSED_ABEAM): 12,
    (Phase.ABORTED, Reason.TELEMETRY_IMPLAUSIBLE): 13,
    (Phase.ABORTED, Reason.ESTIMATE_INCONSISTENT): 14,
    (Phase.ABORTED, Reason.VISION_FAILED): 15,
    (Phase.ABORTED, Reason.TIMEOUT): 3,
}


def exit_code(phase: Phase, reason: Reason) -> int:
    """The process exit code of a finished run (1 for a combination without its own code)."""
    return EXIT_CODES.get((phase, reason), 1)


@dataclass(frozen=True, slots=True)
class SupervisorState:
    """Phase, why it was entered, and when (seconds on the run's clock)."""

    phase: Phase
    reason: Reason = Reason.NONE
    t_phase_s: float = 0.0
    t_start_s: float = 0.0

    def to(self, phase: Phase, t_s: float, reason: Reason = Reason.NONE) -> SupervisorState:
        if phase == self.phase and reason == self.reason:
            return self
        return replace(self, phase=phase, reason=reason, t_phase_s=t_s)


def start(t_s: float, phase: Phase = Phase.APPROACH) -> SupervisorState:
    """The supervisor at the start of a run (the simulator starts in APPROACH)."""
    return SupervisorState(phase=phase, t_phase_s=t_s, t_start_s=t_s)


#: In the stopping zone: the estimated line of sight this far off the heading means the pylon is
#: beside the rover (rad).
PASSED_ABEAM_RAD = math.radians(60.0)


def supervise(cfg: DockingConfig, state: SupervisorState, t_s: float, rho_hat_m: float,
              los_off_heading_rad: float = 0.0) -> SupervisorState:
    """The range-driven transitions: APPROACH -> STOPPING_ZONE -> DOCKED, the time limit, and the
    passed-abeam stop in the stopping zone (``los_off_heading_rad``: the estimated beta - psi,
    wrapped).

    Failures are entered with :func:`abort` by whoever detects them; terminal phases never change.
    """
    if state.phase.terminal or not state.phase.moving:
        return state
    if t_s - state.t_start_s > cfg.max_duration_s:
        return state.to(Phase.STOPPED, t_s, Reason.TIMEOUT)
    if rho_hat_m < cfg.stop_range_m:
        return state.to(Phase.DOCKED, t_s)
    if state.phase == Phase.APPROACH and rho_hat_m < cfg.stopping_zone_m:
        return state.to(Phase.STOPPING_ZONE, t_s)
    if state.phase == Phase.STOPPING_ZONE:
        if abs(los_off_heading_rad) > PASSED_ABEAM_RAD:
            return state.to(Phase.STOPPED, t_s, Reason.PASSED_ABEAM)
    return state


def abort(state: SupervisorState, t_s: float, reason: Reason) -> SupervisorState:
    """Enter ABORTED with ``reason`` (a terminal phase is kept as it is)."""
    if state.phase.terminal:
        return state
    return state.to(Phase.ABORTED, t_s, reason)
