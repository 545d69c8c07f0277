"""Vectorised prediction of the estimator's mean and covariance, and the eq. 14 cost along it.

The search controllers (eqs. 38, 39) judge a candidate control sequence by the cost the estimator
*expects*: from the current estimate (x_hat, P), each control tick of ``dt`` is predicted exactly as
:class:`~lqd_hil.estimation.srekf.SquareRootEKF` predicts and updates, with the expected innovation
(zero), so the mean follows eq. 34 and only the covariance feels the measurements:

1. mean: one RK4 step of eq. 34 with the input held;
2. covariance: ``P' = Phi P Phi^T + Q_e dt``, ``Phi = I + F dt + (F dt)^2 / 2``, F = df/dx at the prior
   mean with rho floored at ``estimator.range_floor_m`` (the filter's square-root form of the same
   update, written on P here because it vectorises);
3. update with z = [beta - psi, psi, V]: ``P+ = P - P H^T (H P H^T + R_e)^-1 H P``, the camera row only
   while the predicted line of sight is inside the half-view angle.

Stage cost at tick k (eq. 14 integrand, times dt)::

    L_k = d_k^T Q_c d_k + u_k^T R_c u_k + w tr(Q_c P_k),   d_k = x_hat_k - x_des,

x_des = [0, psi_f, psi_f, 0], angle deviations wrapped; ``w`` = 1 (dual) or 0 (certainty equivalence,
used in the stopping zone as LQD drops K_lambda there). A rollout of N ticks costs
``sum_{k<N} L_k dt + (d_N^T Q_c d_N + w tr(Q_c P_N)) dt`` (the k = m + p term of eq. 38).

Everything works on a batch of B candidates at once, and is complex-step safe: real-valued branches
(rho floor, camera in view, the stop rule) are decided on real parts, no ``abs``/``conj`` touches the
numbers, so ``imag(J(u + i h e_j)) / h`` is the exact derivative dJ/du_j.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from lqd_hil.config import Config
from lqd_hil.model import H, wrap_angles

# step() writes P H^T and H P H^T out by columns for eq. 36's H; fail loudly if the model changes.
if not np.array_equal(H, [[0, 1, -1, 0], [0, 0, 1, 0], [0, 0, 0, 1]]):  # pragma: no cover
    raise ImportError("lqd_hil.search.predict assumes H = [[0, 1, -1, 0], [0, 0, 1, 0], [0, 0, 0, 1]]")

#: A feedback law on a batch of predicted means: x_hat (B, 4) -> u (B, 2).
BatchPolicy = Callable[[np.ndarray], np.ndarray]

@dataclass(frozen=True, slots=True)
class BatchPredictor:
    """The estimator's prediction and the eq. 14 cost, vectorised over candidates.

    Units: m, rad, s. ``process_noise`` Q_e (4,) per second, ``measurement_var`` R_e (3,) per sample,
    ``state_weight``/``control_weight`` the diagonals of Q_c and R_c, ``dt_s`` the control period.
    """

    wheelbase_m: float
    speed_time_constant_s: float
    rho_floor_m: float
    process_noise: np.ndarray
    measurement_var: np.ndarray
    half_view_rad: float
    dt_s: float
    state_weight: np.ndarray
    control_weight: np.ndarray
    final_heading_rad: float

    @classmethod
    def from_config(cls, cfg: Config) -> BatchPredictor:
        return cls(
            wheelbase_m=cfg.vehicle.wheelbase_m,
            speed_time_constant_s=cfg.vehicle.speed_time_constant_s,
            rho_floor_m=cfg.estimator.range_floor_m,
            process_noise=np.asarray(cfg.estimator.process_noise, dtype=float),
            measurement_var=np.asarray(cfg.estimator.measurement_noise, dtype=float),
            half_view_rad=cfg.camera.half_view_rad,
            dt_s=cfg.controller.dt_s,
            state_weight=np.asarray(cfg.controller.state_weight, dtype=float),
            control_weight=np.asarray(cfg.controller.control_weight, dtype=float),
            final_heading_rad=cfg.controller.final_heading_rad,
        )

    # -- dynamics --------------------------------------------------------------------------------
    def f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Eq. 34 on a batch: x (B, 4), u (B, 2) -> x_dot (B, 4) (rho kept >= 1e-6 as the model does)."""
        rho, beta, psi, v = x[:, 0], x[:, 1], x[:, 2], x[:, 3]
        e = beta - psi
        rho_c = np.where(rho.real < 1e-6, 1e-6, rho)
        out = np.empty_like(x)
        out[:, 0] = -v * np.cos(e)
        out[:, 1] = v / rho_c * np.sin(e)
        out[:, 2] = -v / self.wheelbase_m * np.tan(u[:, 0])
        out[:, 3] = -(v - u[:, 1]) / self.speed_time_constant_s
        return out

    def step(self, x: np.ndarray, p: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One tick: predict (mean RK4, covariance with Phi) and the expected measurement update."""
        dt = self.dt_s
        k1 = self.f(x, u)
        k2 = self.f(x + 0.5 * dt * k1, u)
        k3 = self.f(x + 0.5 * dt * k2, u)
        k4 = self.f(x + dt * k3, u)
        x_new = x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        # F at the prior mean, rho floored (as DockingModel.jac_x); flat (B, 16) row-major
        rho, e, v = x[:, 0], x[:, 1] - x[:, 2], x[:, 3]
        r = np.where(rho.real < self.rho_floor_m, self.rho_floor_m, rho)
        s, c = np.sin(e), np.cos(e)
        b = x.shape[0]
        vs_dt, vc_r_dt = v * s * dt, v * c / r * dt
        fm = np.zeros((b, 16), dtype=x.dtype)
        fm[:, 1] = vs_dt
        fm[:, 2] = -vs_dt
        fm[:, 3] = -c * dt
        fm[:, 4] = -vs_dt / (r * r)
        fm[:, 5] = vc_r_dt
        fm[:, 6] = -vc_r_dt
        fm[:, 7] = s / r * dt
        fm[:, 11] = -np.tan(u[:, 0]) * (dt / self.wheelbase_m)
        fm[:, 15] = -dt / self.speed_time_constant_s
        fdt = fm.reshape(b, 4, 4)
        phi = fdt + 0.5 * (fdt @ fdt)
        phi.reshape(b, 16)[:, ::5] += 1.0
        p_new = phi @ p @ phi.transpose(0, 2, 1)
        p_new.reshape(b, 16)[:, ::5] += self.process_noise * dt
        # expected measurement update (H = [[0,1,-1,0],[0,0,1,0],[0,0,0,1]]): P H^T and H P H^T by
        # columns; the camera row dropped (zeroed) where the target is out of view
        in_view = np.abs(wrap_angles(x_new[:, 1] - x_new[:, 2]).real) < self.half_view_rad
        ph = np.empty((b, 4, 3), dtype=p_new.dtype)
        ph[:, :, 0] = (p_new[:, :, 1] - p_new[:, :, 2]) * in_view[:, None]
        ph[:, :, 1] = p_new[:, :, 2]
        ph[:, :, 2] = p_new[:, :, 3]
        s_mat = np.empty((b, 3, 3), dtype=p_new.dtype)
        s_mat[:, 0, :] = ph[:, 1, :] - ph[:, 2, :]
        s_mat[:, 0, :] *= in_view[:, None]
        s_mat[:, 1, :] = ph[:, 2, :]
        s_mat[:, 2, :] = ph[:, 3, :]
        s_mat.reshape(b, 9)[:, ::4] += self.measurement_var
        pht = ph.transpose(0, 2, 1)
        gain_t = np.linalg.solve(s_mat, pht)  # (P H^T S^-1)^T = S^-1 H P (S symmetric)
        p_upd = p_new - ph @ gain_t
        p_upd = 0.5 * (p_upd + p_upd.transpose(0, 2, 1))
        return x_new, p_upd

    # -- cost ------------------------------------------------------------------------------------
    def state_cost(self, x: np.ndarray, p: np.ndarray, cov_weight: float) -> np.ndarray:
        """d^T Q_c d + w tr(Q_c P) per candidate (B,), before the factor dt."""
        d0 = x[:, 0]
        d1 = wrap_angles(x[:, 1] - self.final_heading_rad)
        d2 = wrap_angles(x[:, 2] - self.final_heading_rad)
        d3 = x[:, 3]
        q = self.state_weight
        c = q[0] * d0 * d0 + q[1] * d1 * d1 + q[2] * d2 * d2 + q[3] * d3 * d3
        if cov_weight:
            c = c + cov_weight * (p.reshape(p.shape[0], 16)[:, ::5] @ q)
        return c

    def control_cost(self, u: np.ndarray) -> np.ndarray:
        """u^T R_c u per candidate (B,)."""
        r = self.control_weight
        return r[0] * u[:, 0] * u[:, 0] + r[1] * u[:, 1] * u[:, 1]

    def rollout(
        self,
        x0: np.ndarray,
        p0: np.ndarray,
        plan: np.ndarray,
        cov_weight: float = 1.0,
        tail_steps: int = 0,
        tail_policy: BatchPolicy | None = None,
        stop_range_m: float | None = None,
    ) -> np.ndarray:
        """Predicted eq. 14 cost (B,) of each candidate.

        ``plan`` (B, N, 2): the inputs of the first N ticks (constant per interval is the caller's
        business); then ``tail_steps`` ticks of ``tail_policy`` on the predicted mean. With
        ``stop_range_m`` the supervisor's stop rule is predicted too: once rho_hat falls below it the
        estimate freezes and u = 0 (the remaining ticks are charged at the frozen state). A terminal
        state term closes the sum. ``x0`` (4,), ``p0`` (4, 4): the current estimate; complex plans
        give complex costs (complex step).
        """
        b, n, _ = plan.shape
        dtype = np.result_type(plan.dtype, x0.dtype, float)
        x = np.broadcast_to(np.asarray(x0, dtype=dtype), (b, 4)).copy()
        p = np.broadcast_to(np.asarray(p0, dtype=dtype), (b, 4, 4)).copy()
        total = n + tail_steps
        cost = np.zeros(b, dtype=dtype)
        done = np.zeros(b, dtype=bool)
        zero_u = np.zeros((b, 2), dtype=dtype)
        for k in range(total):
            if k < n:
                u = plan[:, k, :]
            else:
                assert tail_policy is not None, "tail_steps needs a tail_policy"
                u = tail_policy(x)
            if stop_range_m is not None:
                done = done | (x[:, 0].real < stop_range_m)
                if done.all():
                    cost = cost + self.state_cost(x, p, cov_weight) * (total - k)
                    break
                u = np.where(done[:, None], zero_u, u)
            cost = cost + self.state_cost(x, p, cov_weight) + self.control_cost(u)
            x_new, p_new = self.step(x, p, u)
            if stop_range_m is not None and done.any():
                x_new = np.where(done[:, None], x, x_new)
                p_new = np.where(done[:, None, None], p, p_new)
            x, p = x_new, p_new
        cost = cost + self.state_cost(x, p, cov_weight)
        return cost * self.dt_s
