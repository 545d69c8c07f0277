"""The LQD dual controller (eqs. 31-33) and the certainty-equivalence (CE/LQG) baseline.

Both take the estimator's :class:`~lqd_hil.estimation.estimate.Estimate` once per control tick and
return a frozen :class:`ControlOutput`::

    controller = make_controller(cfg)           # cfg.controller.kind: "lqd" | "ce"
    out = controller.step(estimate)             # out.u = [delta_rad, v_cmd_m_s]
    out = controller.step(estimate, frozen=True)  # stopping zone: gain held, K_lambda dropped

LQD, per tick (eqs. 31-33):

1. Linearisation point x_lin = x_hat with rho >= ``min_linearisation_range_m`` and V >= V_s (paper.md
   pitfall 2: no CARE solution at V = 0), angles relative to psi_f with beta - psi wrapped, steering
   delta = 0 (the SDC's straight-ahead input).
2. A (14, 14), B (14, 2) from :meth:`AugmentedSystem.linear_model` (x rows SDC, lambda rows exact
   Jacobians of g), shifted ``A - care_shift * I`` (paper.md pitfall 3: the near-uncontrollable s11 mode on
   the centreline makes P_c ill-conditioned; the shift bounds it; the closed loop is then guaranteed
   to have eigenvalues below ``+care_shift``, not below 0).
3. CARE (eq. 31) on (A, B, Q_a, R_c) by :func:`solve_care`, warm-started from the last good gain.
   K = R_c^-1 B^T P_c = [K_x K_lambda] (eq. 32), (2, 14).
4. u = -K_x (x_hat - x_des) - K_lambda (lambda - lambda_ss) (eq. 33), x_des = [0, psi_f, psi_f, 0]:
   at the dock (rho = 0) heading psi_f, and the line of sight along the dock axis (beta = psi_f: the
   vehicle on the centreline behind the dock looks along it). Angle deviations wrapped to [-pi, pi).
5. lambda_ss: ``"filter_are"`` solves the steady state of eq. 23 at x_lin, i.e. the CARE of the dual
   problem (F^T, H_m^T, Q_e, R_c), and takes lambda of its Cholesky factor; it is accepted where it
   exists: camera in view (without the camera row beta is undetectable), |dF(beta)/d rho| above
   :data:`DETECTABILITY_FLOOR` (exactly on the centreline the range is undetectable) and a checked
   solve. Elsewhere the last accepted value is held, or zero before the first (paper.md pitfall 5), and
   the tick is counted in ``lam_ss_fallbacks``. ``"zero"`` always uses lambda_ss = 0.
6. Proportional-navigation feedforward (paper Fig. 6; docs/paper.md): below ``pn_range_m``, when enabled,
   ``delta_ff = atan(-l_a N sin(beta_hat - psi_hat) / max(rho_hat, range_floor_m))``: turn rate N
   times the estimated line-of-sight rate. Added before saturation.
7. Saturation |delta| <= delta_max, 0 <= V_c <= V_s.

CE/LQG: the same steps on x alone: SDC (A_x, B_x) at x_lin (shifted alike), 4x4 CARE on
(A_x, B_x, Q_c, R_c), u = -K_x (x_hat - x_des) + PN feedforward, saturated.

Fallbacks (every one counted in the output):

- CARE failure (:class:`~lqd_hil.control.care.CareError`: neither warm-started Newton-Kleinman nor
  scipy gave a solution with relative residual <= 1e-8 and a stable closed loop): hold the last good
  gain (``status="held"``); with no good gain yet command a stop, u = [0, 0] (``status="stop"``).
  ``solver_failures`` counts these ticks since the last :meth:`reset`.
- ``frozen=True`` (the supervisor's stopping zone, paper.md pitfall 7): no solve, the last good gain is
  held and the K_lambda term dropped (``status="frozen"``); if there is no gain yet one is solved.

Internal state, cleared by ``reset()``: the last good CARE solution (warm start and hold), the filter
ARE gain (warm start), the last accepted lambda_ss and the counters. The output is a deterministic
function of the sequence of estimates and ``frozen`` flags since the last reset (replay is bit-exact).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from lqd_hil.config import Config
from lqd_hil.control.augmented import N_LAM, N_XI, AugmentedSystem, augmented_weight
from lqd_hil.control.care import CareError, CareResult, solve_care
from lqd_hil.estimation.estimate import TRIL_COLS, TRIL_ROWS, Estimate
from lqd_hil.model import N_X, H, wrap_angle

ControlStatus = Literal["newton", "scipy", "held", "stop", "frozen", "search"]  # search: lqd_hil.search
LamSsSource = Literal["filter_are", "held", "zero", "none"]

#: Smallest |dF(beta)/d rho| = V |sin(beta - psi)| / rho^2 (1/(m s)) at which the filter ARE is
#: attempted: below it the range is (numerically) undetectable and lambda_ss falls back.
DETECTABILITY_FLOOR = 1e-9

_U_LIN = np.zeros(2)  # linearisation input: straight ahead (delta = 0); g does not depend on V_c


class ControlInputError(ValueError):
    """The estimate handed to the controller is unusable (non-finite, wrong shape, S not a valid
    lower-triangular square root with positive diagonal). The message says which."""


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """One control tick.

    u: (2,) the command [delta (rad), V_c (m/s)], saturated. u_unsat: (2,) before saturation, with
    the feedforward. K: the gain used, (2, 14) = [K_x K_lambda] for LQD (K_lambda not applied when
    frozen), (2, 4) for CE; zeros when ``status == "stop"``. lam_ss: (10,) lambda_ss used (LQD), None
    for CE. status: how the gain was obtained (``newton``/``scipy`` solved this tick, ``held`` solver
    failed and last good gain held, ``frozen`` held on request, ``stop`` failed without any gain).
    iterations, residual (relative CARE residual), max_real_eig (1/s, of the shifted closed loop):
    of the solve that produced K (nan for stop). feedforward_rad: the PN steering term added.
    solver_failures, lam_ss_fallbacks: ticks with a CARE failure / without a fresh lambda_ss since
    reset.
    """

    u: np.ndarray
    u_unsat: np.ndarray
    K: np.ndarray
    lam_ss: np.ndarray | None
    lam_ss_source: LamSsSource
    status: ControlStatus
    iterations: int
    residual: float
    max_real_eig: float
    feedforward_rad: float
    saturated: bool
    solver_failures: int
    lam_ss_fallbacks: int


class Controller(Protocol):
    """What the supervisor and the simulator use: ``step`` once per tick, ``reset`` per run."""

    def step(self, estimate: Estimate, frozen: bool = False) -> ControlOutput: ...

    def reset(self) -> None: ...


def make_controller(cfg: Config) -> LqdController | CeController:
    """The controller selected by ``cfg.controller.kind`` ("lqd" or "ce"), freshly reset."""
    if cfg.controller.kind == "lqd":
        return LqdController(cfg)
    if cfg.controller.kind == "ce":
        return CeController(cfg)
    raise ValueError(f"controller.kind must be 'lqd' or 'ce', got {cfg.controller.kind!r}")


def _readonly(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def _validated(estimate: Estimate) -> tuple[list[float], np.ndarray]:
    """x_hat as 4 Python floats (the per-tick arithmetic on them is scalar) and S (4, 4), checked."""
    x = np.asarray(estimate.x, dtype=float)
    s = np.asarray(estimate.S, dtype=float)
    if x.shape != (N_X,) or s.shape != (N_X, N_X):
        raise ControlInputError(f"estimate needs x (4,) and S (4, 4), got {x.shape} and {s.shape}")
    # on Python floats: a handful of numpy reductions on a 4x4 cost more than the checks
    (s0, s1, s2, s3) = rows = s.tolist()
    xs = x.tolist()
    if not math.isfinite(sum(xs) + sum(map(sum, rows))):  # a nan or inf anywhere propagates
        raise ControlInputError(f"estimate is not finite: x = {x}, S diagonal = {s.diagonal()}")
    if (s0[1] or s0[2] or s0[3] or s1[2] or s1[3] or s2[3]
            or not (s0[0] > 0.0 and s1[1] > 0.0 and s2[2] > 0.0 and s3[3] > 0.0)):
        raise ControlInputError("estimate.S must be lower-triangular with a positive diagonal")
    return xs, s


class _GainController:
    """Shared part of LQD and CE: deviation from x_des, gain bookkeeping, PN feedforward, saturation."""

    def __init__(self, cfg: Config) -> None:
        cc = cfg.controller
        self._cfg = cfg
        self._aug = AugmentedSystem.from_config(cfg)
        self._model = self._aug.model
        self._r_c = np.diag(cc.control_weight)
        self._psi_f = cc.final_heading_rad
        self._shift = cc.care_shift
        self._rho_lin = cc.min_linearisation_range_m
        self._v_lin = cfg.vehicle.design_speed_m_s
        self._delta_max = cfg.vehicle.max_steer_rad
        self._v_max = cfg.vehicle.design_speed_m_s
        self._pn = cc.pn_feedforward
        self._pn_gain = cc.pn_gain
        self._pn_range = cc.pn_range_m
        self._pn_floor = cfg.estimator.range_floor_m
        self._l_a = cfg.vehicle.wheelbase_m
        self._gain: CareResult | None = None
        self._failures = 0

    def reset(self) -> None:
        """Forget the warm start, the held gain and the counters (start of a run)."""
        self._gain = None
        self._failures = 0

    def _x_lin(self, x: list[float]) -> np.ndarray:
        """Linearisation point: rho >= rho_lin, V >= V_s, angles relative to psi_f with the
        bearing error beta - psi wrapped to [-pi, pi) (the model depends on angles only through it)."""
        d_beta = wrap_angle(x[1] - self._psi_f)
        e = wrap_angle(x[1] - x[2])
        return np.array([max(x[0], self._rho_lin), d_beta, d_beta - e, max(x[3], self._v_lin)])

    def _deviation(self, x: list[float]) -> np.ndarray:
        """x_hat - x_des, x_des = [0, psi_f, psi_f, 0], angles wrapped to [-pi, pi)."""
        return np.array([x[0], wrap_angle(x[1] - self._psi_f), wrap_angle(x[2] - self._psi_f), x[3]])

    def _feedforward(self, x: list[float]) -> float:
        """PN steering delta_ff (rad): atan(-l_a N sin(beta - psi) / max(rho, floor)) below pn_range_m."""
        if not self._pn or x[0] >= self._pn_range:
            return 0.0
        return math.atan(-self._l_a * self._pn_gain * math.sin(x[1] - x[2]) / max(x[0], self._pn_floor))

    def _gain_for(self, solve: bool, build: _Build) -> tuple[CareResult | None, ControlStatus]:
        if not solve and self._gain is not None:
            return self._gain, "frozen"
        try:
            a, b, q = build()
            k0 = self._gain.K if self._gain is not None else None
            result = solve_care(a, b, q, self._r_c, k0)
        except (CareError, np.linalg.LinAlgError):
            self._failures += 1
            return self._gain, ("held" if self._gain is not None else "stop")
        self._gain = result
        return result, result.status

    def _finish(
        self,
        result: CareResult | None,
        status: ControlStatus,
        u_fb: np.ndarray,
        x: list[float],
        lam_ss: np.ndarray | None,
        lam_src: LamSsSource,
        lam_fallbacks: int,
        n_gain: int,
    ) -> ControlOutput:
        ff = 0.0 if result is None else self._feedforward(x)
        u_unsat = u_fb
        u_unsat[0] += ff
        d_unsat, v_unsat = u_unsat.tolist()
        d = min(max(d_unsat, -self._delta_max), self._delta_max)
        v = min(max(v_unsat, 0.0), self._v_max)
        u = np.array([d, v])
        if result is None:
            k, iters, res, eig = np.zeros((2, n_gain)), 0, math.nan, math.nan
        else:
            k, iters, res, eig = result.K, result.iterations, result.residual, result.max_real_eig
            k.flags.writeable = False
        return ControlOutput(
            u=_readonly(u),
            u_unsat=_readonly(u_unsat),
            K=k,
            lam_ss=lam_ss,
            lam_ss_source=lam_src,
            status=status,
            iterations=iters,
            residual=res,
            max_real_eig=eig,
            feedforward_rad=ff,
            saturated=d != d_unsat or v != v_unsat,
            solver_failures=self._failures,
            lam_ss_fallbacks=lam_fallbacks,
        )


class _Build(Protocol):
    def __call__(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


class LqdController(_GainController):
    """LQD dual controller, eqs. 31-33 (see the module docstring for the per-tick steps)."""

    def __init__(self, cfg: Config) -> None:
        super().__init__(cfg)
        self._q_a = augmented_weight(np.diag(cfg.controller.state_weight))
        self._shift_eye = cfg.controller.care_shift * np.eye(N_XI)
        self._lam_mode = cfg.controller.lambda_ss
        self._q_e = cfg.estimator.Q
        self._h_t = np.ascontiguousarray(H.T)
        self._r_filter = np.diag(self._aug.measurement_density)
        self._filter_gain: np.ndarray | None = None
        self._lam_ss: np.ndarray | None = None
        self._lam_fallbacks = 0

    def reset(self) -> None:
        super().reset()
        self._filter_gain = None
        self._lam_ss = None
        self._lam_fallbacks = 0

    def lambda_steady_state(self, x_lin: np.ndarray, camera_in_view: bool) -> tuple[np.ndarray, LamSsSource]:
        """lambda_ss (10,) from the filter ARE (steady state of eq. 23) at x_lin, with its fallback."""
        if self._lam_mode == "zero":
            return np.zeros(N_LAM), "zero"
        f_jac = self._model.jac_x(x_lin, _U_LIN)
        if camera_in_view and abs(f_jac[1, 0]) > DETECTABILITY_FLOOR:
            try:
                res = solve_care(f_jac.T, self._h_t, self._q_e, self._r_filter, self._filter_gain)
                s_ss = np.linalg.cholesky(res.P)
            except (CareError, np.linalg.LinAlgError):
                pass
            else:
                self._filter_gain = res.K
                self._lam_ss = _readonly(s_ss[TRIL_ROWS, TRIL_COLS])
                return self._lam_ss, "filter_are"
        self._lam_fallbacks += 1
        if self._lam_ss is None:
            return _readonly(np.zeros(N_LAM)), "zero"
        return self._lam_ss, "held"

    def step(self, estimate: Estimate, frozen: bool = False) -> ControlOutput:
        """One LQD tick (eqs. 31-33) at ``estimate``; ``frozen``: stopping zone (gain held, no K_lambda)."""
        x, s = _validated(estimate)
        x_lin = self._x_lin(x)
        cam = bool(estimate.camera_in_view)

        def build() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            a, b = self._aug.linear_model(x_lin, s, _U_LIN, cam, self._rho_lin, self._v_lin)
            a -= self._shift_eye
            return a, b, self._q_a

        result, status = self._gain_for(not frozen, build)
        lam_ss: np.ndarray | None
        lam_src: LamSsSource
        if frozen:
            lam_ss, lam_src = self._lam_ss, "none"
        else:
            lam_ss, lam_src = self.lambda_steady_state(x_lin, cam)
        if result is None:
            u_fb = np.zeros(2)
        else:
            k = result.K
            u_fb = -(k[:, :N_X] @ self._deviation(x))
            if not frozen and lam_ss is not None:
                u_fb -= k[:, N_X:] @ (s[TRIL_ROWS, TRIL_COLS] - lam_ss)
        return self._finish(result, status, u_fb, x, lam_ss, lam_src, self._lam_fallbacks, N_XI)


class CeController(_GainController):
    """Certainty-equivalence (LQG) baseline: LQR on x alone (SDC A_x, B_x; 4x4 CARE with Q_c, R_c)."""

    def __init__(self, cfg: Config) -> None:
        super().__init__(cfg)
        self._q_c = np.diag(cfg.controller.state_weight)
        self._shift_eye = cfg.controller.care_shift * np.eye(N_X)

    def step(self, estimate: Estimate, frozen: bool = False) -> ControlOutput:
        """One CE tick: u = -K_x (x_hat - x_des) + PN feedforward, saturated."""
        x, _ = _validated(estimate)
        x_lin = self._x_lin(x)

        def build() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            a, b = self._model.sdc(x_lin, self._rho_lin, self._v_lin)
            return a - self._shift_eye, b, self._q_c

        result, status = self._gain_for(not frozen, build)
        u_fb = np.zeros(2) if result is None else -(result.K @ self._deviation(x))
        return self._finish(result, status, u_fb, x, None, "none", 0, N_X)
