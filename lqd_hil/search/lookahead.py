"""Look-ahead search controller (paper eq. 38).

At a planning instant m the controller minimises the cost the estimator expects over the next p
intervals of ``interval_s`` each, the input held constant over each interval::

    u*_m.. = argmin_{u_1..u_p}  sum_{k=m}^{m+N-1} L_k dt + (terminal state term),   N = p * interval / dt

with L_k the eq. 14 integrand predicted by :class:`~lqd_hil.search.predict.BatchPredictor` (the
estimator's own mean and covariance propagation, including the supervisor's stop rule), by projected
gradient descent with a variable step size (:func:`~lqd_hil.search.optimize.gradient_descent`,
complex-step gradient). It applies u_1 for one interval and plans again (receding horizon), warm
started from the previous plan shifted by one interval. The box is |delta| <= delta_max,
0 <= V_c <= V_s. In the stopping zone (``frozen=True``) the tr(Q_c P) term is dropped, as LQD drops
K_lambda there, and a plan is made afresh on entry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lqd_hil.config import Config
from lqd_hil.control.controllers import ControlOutput
from lqd_hil.estimation.estimate import Estimate
from lqd_hil.search.optimize import gradient_descent
from lqd_hil.search.output import control_box, search_output, ticks_per_section
from lqd_hil.search.predict import BatchPredictor


@dataclass(frozen=True, slots=True)
class LookAheadParams:
    """p = ``steps`` intervals of ``interval_s`` (a whole number of control periods);
    ``max_iter``/``rtol``: gradient-descent stopping rule per plan."""

    steps: int = 5
    interval_s: float = 0.5
    max_iter: int = 8
    rtol: float = 1e-5

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError(f"look-ahead steps p must be >= 1, got {self.steps}")
        if not (math.isfinite(self.interval_s) and self.interval_s > 0.0):
            raise ValueError(f"look-ahead interval_s must be > 0, got {self.interval_s}")
        if self.max_iter < 1:
            raise ValueError("look-ahead max_iter must be >= 1")


class LookAheadController:
    """Eq. 38 as a :class:`~lqd_hil.control.controllers.Controller` (``step``/``reset``)."""

    def __init__(self, cfg: Config, params: LookAheadParams) -> None:
        self.params = params
        self._pred = BatchPredictor.from_config(cfg)
        dt = cfg.controller.dt_s
        self._ticks = ticks_per_section(params.interval_s, dt, "look-ahead interval_s")
        self._delta_max = cfg.vehicle.max_steer_rad
        self._v_max = cfg.vehicle.design_speed_m_s
        self._lower, self._upper = control_box(self._delta_max, self._v_max)
        self._stop = cfg.docking.stop_range_m
        self.reset()

    def reset(self) -> None:
        """Forget the plan (start of a run)."""
        self._plan: np.ndarray | None = None
        self._t_plan = -math.inf
        self._frozen = False
        self._step_size = 0.05
        self.plans_made = 0
        self.iterations_total = 0

    def cost(self, x0: np.ndarray, p0: np.ndarray, plans: np.ndarray, cov_weight: float = 1.0) -> np.ndarray:
        """Predicted eq. 38 cost (B,) of plans (B, p, 2) from the estimate (x0, p0)."""
        per_tick = np.repeat(plans, self._ticks, axis=1)
        return self._pred.rollout(x0, p0, per_tick, cov_weight, stop_range_m=self._stop)

    def step(self, estimate: Estimate, frozen: bool = False) -> ControlOutput:
        """The command at ``estimate`` (a new plan every ``interval_s``, or on entering the zone)."""
        t = estimate.t_s
        elapsed = t - self._t_plan
        due = self._plan is None or elapsed >= self.params.interval_s - 1e-9 or frozen != self._frozen
        if not due:
            assert self._plan is not None
            return search_output(self._plan[0], self._delta_max, self._v_max)
        p = self.params.steps
        if self._plan is None:
            warm = np.tile([0.0, self._v_max], (p, 1))
        elif frozen != self._frozen:
            warm = self._plan.copy()
        else:
            warm = np.vstack((self._plan[1:], self._plan[-1:]))
        x0 = np.asarray(estimate.x, dtype=float)
        p0 = estimate.P
        w = 0.0 if frozen else 1.0
        res = gradient_descent(lambda u: self.cost(x0, p0, u, w), warm, self._lower, self._upper,
                               step0=self._step_size, max_iter=self.params.max_iter, rtol=self.params.rtol)
        self._plan, self._t_plan, self._frozen = res.plan, t, frozen
        self._step_size = min(max(res.step, 1e-4), 0.5) if math.isfinite(res.step) else 0.05
        self.plans_made += 1
        self.iterations_total += res.iterations
        return search_output(res.plan[0], self._delta_max, self._v_max, res.iterations, res.grad_norm)
