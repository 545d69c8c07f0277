"""Square-root extended Kalman filter for the docking model (paper Sec. IV.C-D, eqs. 22-23).

The covariance is carried as its lower-triangular square root S (P = S S^T, positive diagonal), the
form whose entries are the LQD uncertainty state lambda (eq. 17). Between samples the filter
predicts with the discretised eq. 23 without its measurement term, ``P' = Phi P Phi^T + Q_e dt``,
in square-root form by one QR factorisation of ``[Phi S, sqrt(Q_e dt)]``; each sample then updates
with a square-root (QR) measurement update. docs/paper.md explains why: turning the per-sample R_e into
a continuous density makes eqs. 23/27 stiff (explicit integration at dt = 0.05 s loses positive
definiteness), while the discrete update at each camera sample is exact for the linear measurement
z = H x of eq. 36 and stays positive definite by construction.

With ``estimator.parameterisation = "inverse_range"`` (or ``"hybrid"`` below its switch range) the
same square-root steps run on
y = [1/rho, beta, psi, V] (:mod:`lqd_hil.estimation.inverse_range`): each call converts the
incoming :class:`Estimate` to y exactly (a diagonal Jacobian keeps S lower-triangular), predicts or
updates there, and converts back, so every caller still sees [rho, beta, psi, V] and its S.

Optionally (``estimator.size_range``, docs/size_range.md) a fourth row measures the range itself
from the pylon's apparent size: ``rho_meas = rho (1 + e)`` with ``sd(e) = size_range_relative_sd``.
It is applied in the coordinate the step runs on, and is linear there: ``h = rho`` (sd
``rel * rho_hat``) on rho, ``h = w`` with ``w_meas = 1 / rho_meas`` (sd ``rel * w_hat``, the same
relative error to first order) on w = 1/rho; see
:meth:`~lqd_hil.estimation.estimator.FilterModel.sqrt_update` for why. A reading
whose log-range innovation is beyond ``size_range_gate_sd`` standard deviations (a wrong blob) is
gated out.

Auxiliary states (docs/estimation.md), after the paper's four, each enabled by a config key:

* ``travel_offset`` o (rad): the direction of travel minus the direction the camera looks (crab
  of the wheels, a camera mounted a degree off, the autopilot's yaw error). The model's psi is the
  direction of travel (what eq. 34's kinematics need); the camera then measures
  ``beta - psi + o`` and the compass (the autopilot's body yaw) ``psi - o``. o is a random walk,
  observable from the swerve (the bearing rate depends on the travel direction) and, when the
  autopilot has a position estimate, from the track row ``z = o`` (its positions' track
  against its body heading).
* ``gyro_bias`` b (rad/s, dock frame): with a measured yaw rate r the heading is predicted by
  ``psi_dot = r - b``; b is a random walk, observable against the compass.

A prediction or update whose range mean ends beyond ``estimator.max_range_m`` is conditioned on
the bound (:meth:`~lqd_hil.estimation.estimator.FilterModel.bound_range`: the truncated
Gaussian's mean and square root, in the step's coordinate), so mean and S stay consistent where
a clip of the mean alone did not.

Angle innovations are wrapped to [-pi, pi). A measurement that is NaN or infinite (or a range
that is not > 0) is rejected (its row is dropped and counted), never propagated. The functions
are pure: an :class:`Estimate` in, a new one out. What the filters share (parameters, process
model, measurement update) is :class:`~lqd_hil.estimation.estimator.FilterModel`.
"""

from __future__ import annotations

import numpy as np

from lqd_hil.config import Config
from lqd_hil.estimation import inverse_range as inv
from lqd_hil.estimation.estimate import Estimate
from lqd_hil.estimation.estimator import (
    GYRO_BIAS,
    MEASURED_SPEED_WALK,
    NO_UPDATE,
    TRAVEL_OFFSET,
    EstimatorError,
    FilterModel,
    Measurement,
    UpdateInfo,
    tria_rows,
)
from lqd_hil.numeric import arrays_finite

__all__ = ["GYRO_BIAS", "MEASURED_SPEED_WALK", "NO_UPDATE", "TRAVEL_OFFSET", "EstimatorError",
           "SquareRootEKF", "UpdateInfo"]


class SquareRootEKF(FilterModel):
    """The square-root EKF on the parameters of :class:`FilterModel`."""

    __slots__ = ()

    @classmethod
    def from_config(cls, cfg: Config) -> SquareRootEKF:
        return cls(**FilterModel.config_kwargs(cfg))

    def predict(
        self,
        est: Estimate,
        u: np.ndarray,
        dt_s: float,
        yaw_rate_dock_rad_s: float | None = None,
        speed_m_s: float | None = None,
    ) -> Estimate:
        """Propagate mean and square root over ``dt_s`` with the input held.

        Mean: one RK4 step of eq. 34. When ``yaw_rate_dock_rad_s`` is given (a measured turn rate,
        counter-clockwise positive, from the autopilot) the heading follows it instead of the
        steering model (``psi_dot = r - b`` with the gyro-bias state b when the filter runs one),
        and F's heading row is replaced accordingly (the heading is then driven by a
        measured input, not by delta). When ``speed_m_s`` is given (the autopilot's measured ground
        speed) the range and bearing move with it instead of with the speed state, like odometry,
        and F's speed column is dropped from those rows; the speed state then holds, as a random
        walk of density ``MEASURED_SPEED_WALK``, and the speed measurement sets it: a real
        autopilot tracks V_c only partly at docking speed (ArduPilot Rover overshoots a 0.3 m/s
        command to 0.62 m/s, then creeps), so eq. 34's first-order response to V_c would move the
        estimate too far and give the controller's linearisation a speed the rover does not have.
        The auxiliary states are random walks. Square root: ``S' = tria([Phi S, sqrt(Q dt)])``
        with ``Phi = I + F dt + (F dt)^2 / 2`` at the prior mean.
        """
        x, s_in, use_inv = self.native(est)
        n = x.shape[0]
        fx, jac = self.field(n, use_inv, yaw_rate_dock_rad_s, speed_m_s)
        q = self.noise_density(x, use_inv, speed_m_s)
        k1 = fx(x, u)
        k2 = fx(x + 0.5 * dt_s * k1, u)
        k3 = fx(x + 0.5 * dt_s * k2, u)
        k4 = fx(x + dt_s * k3, u)
        x_new = x + dt_s / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        fdt = jac(x, u) * dt_s
        phi = fdt + np.eye(n)  # I + F dt + (F dt)^2 / 2
        phi += 0.5 * (fdt @ fdt)
        pre_t = np.zeros((2 * n, n))  # [Phi S, sqrt(Q dt)] transposed, as the QR takes it
        pre_t[:n] = (phi @ s_in).T
        np.fill_diagonal(pre_t[n:], np.sqrt(q * dt_s))
        s_new = tria_rows(pre_t, n)
        if not arrays_finite(x_new, s_new):
            raise EstimatorError("prediction produced a non-finite state")
        return self._report(x_new, s_new, use_inv, est.t_s + dt_s)

    def update(
        self,
        est: Estimate,
        z: Measurement,
        range_m: float | None = None,
        track_offset_rad: float | None = None,
    ) -> tuple[Estimate, UpdateInfo]:
        """Square-root measurement update with z = [beta - psi, psi, V] (eq. 36), the size-based
        range and the measured travel offset (:meth:`FilterModel.sqrt_update`), in the step's
        coordinate; the estimate comes back in [rho, beta, psi, V] (unchanged when no row
        applies)."""
        x, s_in, use_inv = self.native(est)
        post, info = self.sqrt_update(x, s_in, use_inv, float(est.x[0]), z, range_m, track_offset_rad)
        if post is None:
            return est, info
        return self._report(post[0], post[1], use_inv, est.t_s), info

    def _report(self, x: np.ndarray, s: np.ndarray, use_inv: bool, t_s: float) -> Estimate:
        """The estimate in [rho, beta, psi, V, aux] from the step's mean and square root, bounded
        (:meth:`FilterModel.bound_range`): in w, the first-order map to rho
        (:func:`~lqd_hil.estimation.inverse_range.from_inverse`), with sigma_rho at most
        :meth:`FilterModel.range_sd_cap` (the largest spread of any range distribution within the
        bound that has the mean rho_hat). Where the cap acts, only ``S[0, 0]`` changes (sigma_rho
        and its covariances with the other states scale together; the correlations and rho_hat
        stay). In w the filter's own pair is kept as :attr:`Estimate.native`: its state is never
        changed by the report, and the next step starts from it without mapping the report
        back."""
        x, s = self.bound_range(x, s, use_inv)
        if not use_inv:
            return self._from_full(x, s, t_s)
        y, s_y = inv.from_inverse(x, s)
        cap = self.range_sd_cap(float(y[0]))
        if float(s_y[0, 0]) > cap:
            s_y[0, 0] = cap  # row 0 is [sigma_rho, 0, ...]: cov(rho, .) scales with it, correlations stay
        return self._from_full(y, s_y, t_s, native=(x, s))
