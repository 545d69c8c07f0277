"""Exhaustive search controller (paper eq. 39) and its proportional-navigation terminal guidance.

At the first tick the controller searches the input of each of ``sections`` sections of
``section_s`` seconds from the start (piecewise constant) for the least cost the estimator expects
over the whole run: the sections, then the terminal guidance until the run's horizon
(``docking.max_duration_s``), predicted by :class:`~lqd_hil.search.predict.BatchPredictor` with the
supervisor's stop rule. The search is :func:`~lqd_hil.search.optimize.grid_refine`: every
combination of a coarse (delta, V_c) grid over the sections, all candidates rolled out together as
numpy arrays, then refined. The plan is then flown open loop; after the last section the guidance
law takes over in closed loop on the estimate.

Terminal guidance (the paper names proportional navigation and gives no formula; this is our
reading): steering by PN with gain N = ``controller.pn_gain``, turn rate N times the estimated
line-of-sight rate, ``delta = atan(-l_a N sin(beta_hat - psi_hat) / max(rho_hat, range_floor_m))``; speed
by the LQR of the range/speed subsystem (rho_dot = -V, V_dot = (V_c - V)/T_v) with the range and
speed weights of Q_c and the speed weight of R_c, ``V_c = -k_rho rho_hat - k_v V_hat``; both
saturated like every controller here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from lqd_hil.config import Config
from lqd_hil.control.controllers import ControlOutput
from lqd_hil.estimation.estimate import Estimate
from lqd_hil.search.optimize import SearchResult, grid_refine
from lqd_hil.search.output import control_box, search_output, ticks_per_section
from lqd_hil.search.predict import BatchPredictor


@dataclass(frozen=True, slots=True)
class ExhaustiveParams:
    """``sections`` (n_sec) of ``section_s`` (t_sec, a whole number of control periods);
    ``delta_grid`` steering values as fractions of delta_max, ``speed_grid`` speed commands as
    fractions of V_s (the coarse grid of every section); ``levels``/``max_rounds`` of refinement."""

    section_s: float = 0.7
    sections: int = 5
    delta_grid: tuple[float, ...] = (-1.0, 0.0, 1.0)
    speed_grid: tuple[float, ...] = (0.5, 1.0)
    levels: int = 4
    max_rounds: int = 3

    def __post_init__(self) -> None:
        if self.sections < 1:
            raise ValueError(f"exhaustive sections must be >= 1, got {self.sections}")
        if not (math.isfinite(self.section_s) and self.section_s > 0.0):
            raise ValueError(f"exhaustive section_s must be > 0, got {self.section_s}")
        if not self.delta_grid or any(abs(d) > 1.0 for d in self.delta_grid):
            raise ValueError("exhaustive delta_grid: fractions of delta_max in [-1, 1]")
        if not self.speed_grid or any(not 0.0 <= s <= 1.0 for s in self.speed_grid):
            raise ValueError("exhaustive speed_grid: fractions of V_s in [0, 1]")
        if self.levels < 0 or self.max_rounds < 1:
            raise ValueError("exhaustive levels must be >= 0 and max_rounds >= 1")


@dataclass(frozen=True, slots=True)
class PnGuidance:
    """The terminal guidance law on a batch of estimates x_hat (B, 4) -> u (B, 2), saturated."""

    wheelbase_m: float
    pn_gain: float
    range_floor_m: float
    k_rho: float
    k_v: float
    delta_max_rad: float
    v_max_m_s: float

    @classmethod
    def from_config(cls, cfg: Config) -> PnGuidance:
        t_v = cfg.vehicle.speed_time_constant_s
        a = np.array([[0.0, -1.0], [0.0, -1.0 / t_v]])
        b = np.array([[0.0], [1.0 / t_v]])
        qc = cfg.controller.state_weight
        q = np.diag([qc[0], qc[3]])
        r = np.array([[cfg.controller.control_weight[1]]])
        p = scipy.linalg.solve_continuous_are(a, b, q, r)
        k = np.linalg.solve(r, b.T @ p)[0]
        return cls(cfg.vehicle.wheelbase_m, cfg.controller.pn_gain, cfg.estimator.range_floor_m,
                   float(k[0]), float(k[1]), cfg.vehicle.max_steer_rad, cfg.vehicle.design_speed_m_s)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        rho = np.maximum(x[:, 0], self.range_floor_m)
        delta = np.arctan(-self.wheelbase_m * self.pn_gain * np.sin(x[:, 1] - x[:, 2]) / rho)
        v_c = -self.k_rho * x[:, 0] - self.k_v * x[:, 3]
        return np.stack((np.clip(delta, -self.delta_max_rad, self.delta_max_rad),
                         np.clip(v_c, 0.0, self.v_max_m_s)), axis=1)


class ExhaustiveSearchController:
    """Eq. 39 as a :class:`~lqd_hil.control.controllers.Controller`: plan once, fly, then PN."""

    def __init__(self, cfg: Config, params: ExhaustiveParams) -> None:
        self.params = params
        self._pred = BatchPredictor.from_config(cfg)
        self.guidance = PnGuidance.from_config(cfg)
        dt = cfg.controller.dt_s
        self._ticks = ticks_per_section(params.section_s, dt, "exhaustive section_s")
        self._delta_max = cfg.vehicle.max_steer_rad
        self._v_max = cfg.vehicle.design_speed_m_s
        self._lower, self._upper = control_box(self._delta_max, self._v_max)
        self._grids = (np.asarray(params.delta_grid) * self._delta_max,
                       np.asarray(params.speed_grid) * self._v_max)
        self._total_ticks = round(cfg.docking.max_duration_s / dt)
        self._stop = cfg.docking.stop_range_m
        self._dt = dt
        self.reset()

    def reset(self) -> None:
        """Forget the plan (start of a run)."""
        self.result: SearchResult | None = None
        self._t0 = 0.0

    def cost(self, x0: np.ndarray, p0: np.ndarray, plans: np.ndarray) -> np.ndarray:
        """Predicted eq. 14 cost (B,) over the run of plans (B, sections, 2) from (x0, p0)."""
        per_tick = np.repeat(plans, self._ticks, axis=1)
        tail = max(self._total_ticks - per_tick.shape[1], 0)
        return self._pred.rollout(x0, p0, per_tick, 1.0, tail, self.guidance, self._stop)

    def plan(self, x0: np.ndarray, p0: np.ndarray) -> SearchResult:
        """The exhaustive search from the estimate (x0, p0)."""
        return grid_refine(lambda u: self.cost(x0, p0, u), self.params.sections, self._grids,
                           self._lower, self._upper, levels=self.params.levels,
                           max_rounds=self.params.max_rounds)

    def step(self, estimate: Estimate, frozen: bool = False) -> ControlOutput:
        """The planned section input, or the guidance once the sections are over.

        ``frozen`` (the stopping zone) changes nothing: the plan is open loop and PN has no gain to
        hold; the supervisor's stop rule was part of the predicted cost."""
        iterations = 0
        if self.result is None:
            self.result = self.plan(np.asarray(estimate.x, dtype=float), estimate.P)
            self._t0 = estimate.t_s
            iterations = self.result.iterations
        k = math.floor((estimate.t_s - self._t0) / self._dt + 1e-6) // self._ticks
        if k < self.params.sections:
            u = self.result.plan[k]
        else:
            u = self.guidance(np.asarray(estimate.x, dtype=float)[None, :])[0]
        return search_output(u, self._delta_max, self._v_max, iterations)
