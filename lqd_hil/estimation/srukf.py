"""Square-root unscented Kalman filter for the docking model (``estimator.kind = "srukf"``).

The paper's filter is a first-order (extended) one; it names a square-root unscented filter as
its next step. This one follows the square-root UKF of van der Merwe and Wan (2001) on the same
state, coordinates, process noise and measurement rows as the square-root EKF
(:class:`~lqd_hil.estimation.estimator.FilterModel`), and hands the controller the same
lower-triangular S.

**Sigma points** (scaled unscented transform, n states): with ``lam = alpha^2 (n + kappa) - n``
and ``gamma = sqrt(n + lam)``, the 2n + 1 points of a mean x (n,) and square root S (n, n) are
``X_0 = x``, ``X_i = x + gamma S[:, i-1]``, ``X_{n+i} = x - gamma S[:, i-1]``, with weights
``Wm_0 = lam / (n + lam)``, ``Wc_0 = Wm_0 + 1 - alpha^2 + beta``,
``Wm_i = Wc_i = 1 / (2 (n + lam))`` (:class:`SigmaWeights`).

**Unscented transform in square-root form** (:func:`unscented_sqrt`) of sigma points
Y_i = g(X_i) with additive noise N (N N^T the noise covariance)::

    y_bar = sum_i Wm_i Y_i
    S_y   = tria([sqrt(Wc_1) (Y_1 - y_bar), ..., sqrt(Wc_2n) (Y_2n - y_bar), N])   (QR)
    S_y   = cholupdate(S_y, sqrt(-Wc_0) (Y_0 - y_bar), -1)        (when Wc_0 < 0)

so ``S_y S_y^T = sum_i Wc_i (Y_i - y_bar)(Y_i - y_bar)^T + N N^T``. The zeroth weight is negative
when ``alpha^2 (n + kappa) (2 - alpha^2 + beta) < n`` (the defaults alpha = 0.5, beta = 2,
kappa = 0 with n = 6: Wc_0 = -0.25), hence the rank-one downdate (:func:`chol_update`); a
positive one is simply one more column of the QR.

**Prediction** (:meth:`SquareRootUKF.predict`): g is one RK4 step over dt of the process model
with the measured inputs (:meth:`~lqd_hil.estimation.estimator.FilterModel.field_columns`, the
model the EKF integrates, on all sigma points at once, with 1/rho bounded at the range floor as
in the EKF's Jacobian), and ``N = diag(sqrt(Q dt))`` with the EKF's density Q at the prior mean
(units of the state squared per second).

**Measurement update**: every row (camera ``beta - psi + o``, compass ``psi - o``, speed, track
offset, size range) is linear in the coordinate the filter runs on, and the unscented transform
of a linear map is exact (its sigma-point mean and covariance are ``H x`` and ``H P H^T``), so
the update is the EKF's square-root QR update
(:meth:`~lqd_hil.estimation.estimator.FilterModel.sqrt_update`): identical to a textbook UKF
update, without drawing sigma points.

**Inverse range** (``estimator.parameterisation = "inverse_range"``, or ``"hybrid"`` below its
switch range): the filter runs on y = [w = 1/rho, beta, psi, V, aux] and keeps that mean and square
root in :attr:`Estimate.native`. The controller's [rho, beta, psi, V] and S are the unscented
transform of y through ``rho = 1 / w`` (no additive noise), which replaces the first-order map
``sigma_rho = sigma_w / w^2`` of the EKF: its mean is ``E[1/w]`` over the sigma points, not ``1 /
w_hat``. A mean beyond the range bound (``estimator.max_range_m``) is first conditioned on it as in
the EKF (the truncated Gaussian, :meth:`~lqd_hil.estimation.estimator.FilterModel.bound_range`),
and where a sigma point still lies beyond it (``w_hat - gamma sigma_w < 1 / max_range_m``) the
filter reports the exact moments of 1/w under its Gaussian truncated at the bound instead of the
sigma-point transform (:meth:`~lqd_hil.estimation.estimator.FilterModel.bounded_report`; its own
mean and square root stay as they are), so the reported rho-hat stays within it. An estimate that
arrives without the native pair (the prior, a switch from range to inverse range) is mapped to w
as the EKF maps it (:func:`~lqd_hil.estimation.inverse_range.to_inverse`,
``sigma_w = sigma_rho / rho^2``): the
configured prior in rho is read as the EKF reads it, so both filters start from the same belief in
w. (Its sigma-point image in rho then has a mean above ``1 / w_hat``: a Gaussian in w is skewed
towards long ranges in rho.) With ``"hybrid"`` the switch is decided on ``1 / w_hat`` while the
filter runs on w (:meth:`~lqd_hil.estimation.estimator.FilterModel._use_inverse`); a switch back
to rho starts from the sigma-point estimate.

Angles are not wrapped inside the sigma-point set: the spread in beta and psi is a few degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from lqd_hil.config import Config, ConfigError
from lqd_hil.estimation.estimate import Estimate
from lqd_hil.estimation.estimator import (
    EstimatorError,
    Field,
    FilterModel,
    Measurement,
    UpdateInfo,
    chol_update,
    range_moments_sqrt,
    tria,
)
from lqd_hil.numeric import arrays_finite

__all__ = ["SigmaWeights", "SquareRootUKF", "chol_update", "sigma_points", "unscented_sqrt"]


@dataclass(frozen=True, slots=True)
class SigmaWeights:
    """Weights of the scaled unscented transform for ``n`` states: ``gamma`` (the spread,
    sqrt(n + lam)), ``wm`` and ``wc`` (2n + 1,), the mean and covariance weights."""

    n: int
    gamma: float
    wm: np.ndarray
    wc: np.ndarray

    @staticmethod
    @lru_cache(maxsize=32)
    def make(n: int, alpha: float, beta: float, kappa: float) -> SigmaWeights:
        """``lam = alpha^2 (n + kappa) - n``; needs ``n + lam = alpha^2 (n + kappa) > 0``."""
        c = alpha * alpha * (n + kappa)
        if not (math.isfinite(c) and c > 0.0):
            raise ValueError(f"alpha^2 (n + kappa) must be > 0 (n = {n}, alpha = {alpha}, kappa = {kappa})")
        lam = c - n
        wm = np.full(2 * n + 1, 0.5 / c)
        wc = wm.copy()
        wm[0] = lam / c
        wc[0] = lam / c + 1.0 - alpha * alpha + beta
        wm.setflags(write=False)
        wc.setflags(write=False)
        return SigmaWeights(n, math.sqrt(c), wm, wc)


def sigma_points(x: np.ndarray, s: np.ndarray, gamma: float) -> np.ndarray:
    """The 2n + 1 sigma points (n, 2n + 1) as columns: ``[x, x + gamma S, x - gamma S]``."""
    gs = gamma * s
    return np.hstack((x[:, None], x[:, None] + gs, x[:, None] - gs))


def unscented_sqrt(y_sigma: np.ndarray, weights: SigmaWeights,
                   noise_sqrt: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Mean (m,) and lower-triangular square root (m, m) of transformed sigma points
    ``y_sigma`` (m, 2n + 1), plus additive noise ``noise_sqrt`` (m, k) (its N N^T; None: none):
    QR of the weighted deviations, then the zeroth deviation by :func:`chol_update` with the sign
    of ``Wc_0`` (module documentation)."""
    mean = y_sigma @ weights.wm
    dev = y_sigma - mean[:, None]
    wc0 = float(weights.wc[0])
    cols = [dev[:, 1:] * math.sqrt(float(weights.wc[1]))]
    if wc0 > 0.0:  # a positive zeroth weight is one more column of the QR
        cols.append(math.sqrt(wc0) * dev[:, :1])
    if noise_sqrt is not None:
        cols.append(noise_sqrt)
    s = tria(np.hstack(cols))
    if wc0 < 0.0:
        s = chol_update(s, math.sqrt(-wc0) * dev[:, 0], -1.0)
    return mean, s


def _rk4_columns(fx: Field, x_sigma: np.ndarray, u: np.ndarray, dt_s: float) -> np.ndarray:
    """One RK4 step of ``x_dot = fx(x, u)`` for all columns of ``x_sigma`` at once."""
    k1 = fx(x_sigma, u)
    k2 = fx(x_sigma + 0.5 * dt_s * k1, u)
    k3 = fx(x_sigma + 0.5 * dt_s * k2, u)
    k4 = fx(x_sigma + dt_s * k3, u)
    return x_sigma + dt_s / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@dataclass(frozen=True, slots=True)
class SquareRootUKF(FilterModel):
    """The square-root UKF on the parameters of :class:`FilterModel`, with the scaled unscented
    transform's ``alpha`` (spread of the sigma points), ``beta`` (2: optimal for a Gaussian
    prior) and ``kappa`` (``estimator.ukf_alpha``, ``ukf_beta``, ``ukf_kappa``)."""

    alpha: float = 0.5
    beta: float = 2.0
    kappa: float = 0.0

    def __post_init__(self) -> None:
        try:
            self.weights()
        except ValueError as exc:
            raise ConfigError("estimator.ukf_kappa", str(exc)) from None

    @classmethod
    def from_config(cls, cfg: Config) -> SquareRootUKF:
        ec = cfg.estimator
        return cls(**FilterModel.config_kwargs(cfg), alpha=ec.ukf_alpha, beta=ec.ukf_beta,
                   kappa=ec.ukf_kappa)

    def weights(self) -> SigmaWeights:
        """The sigma-point weights for this filter's n states."""
        return SigmaWeights.make(self.n, self.alpha, self.beta, self.kappa)

    def _report(self, x: np.ndarray, s: np.ndarray, use_inv: bool, t_s: float) -> Estimate:
        """The estimate in [rho, beta, psi, V, aux] from the step's mean and square root."""
        if not arrays_finite(x, s):
            raise EstimatorError("the unscented filter produced a non-finite state")
        x, s = self.bound_range(x, s, use_inv)
        if not use_inv:
            return self._from_full(x, s, t_s)
        if float(x[0]) - self.weights().gamma * float(s[0, 0]) < 1.0 / self.max_range_m:
            y, s_y = self.bounded_report(x, s)  # a sigma point beyond the bound
        else:
            y, s_y = self.range_transform(x, s)
        return self._from_full(y, s_y, t_s, native=(x, s))

    def range_transform(self, x: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The unscented transform of N(x, S S^T) in w = 1/rho (x (n,), S (n, n) lower-triangular)
        through ``rho = 1 / max(w, 1 / max_range_m)``, the other states unchanged: the mean (n,)
        and lower-triangular square root (n, n) the controller sees, in O(n^2). (Where the minus
        point ``w - gamma sigma_w`` lies beyond the bound the filter reports the exact moments
        conditioned on it instead, :meth:`FilterModel.bounded_report`; the cap below then only
        serves direct calls.)

        Row 0 of S is ``[sigma_w, 0, ...]``, so of the 2n + 1 sigma points only ``X_1`` and
        ``X_{n+1}`` differ from the mean in w: ``rho_0 = g(w)`` at the other 2n - 1 and
        ``rho_pm = g(w +- gamma sigma_w)``. With ``W = 1 / (2 (n + lam))`` and deviations
        ``d = rho - rho_bar``::

            rho_bar = (Wm_0 + (2n - 2) W) rho_0 + W (rho_+ + rho_-)
            var     = (Wc_0 + (2n - 2) W) d_0^2 + W (d_+^2 + d_-^2)
            cov(rho, x_j) = W gamma (rho_+ - rho_-) S[j, 0]   (j >= 1)

        and the other states' covariance is unchanged (their sigma points are linear). The new
        square root has ``sqrt(var)`` and ``k S[1:, 0]`` (``k = W gamma (rho_+ - rho_-) / sqrt(var)``)
        in column 0 and, below, the factor of ``S[1:, 1:] S[1:, 1:]^T + (1 - k^2) S[1:, 0] S[1:, 0]^T``:
        one rank-one Cholesky update (or downdate when ``k^2 > 1``, possible only when
        ``Wc_0 + (2n - 2) W < 0``) of ``S[1:, 1:]``. When ``alpha^2 (n + kappa) >= 1`` (the
        defaults: 1.5) the mean weights of the three values are non-negative, so rho_bar lies
        within ``max_range_m``; a smaller spread extrapolates beyond it. In the
        linear limit ``k = -1`` and this is the first-order map of the EKF. Identical, to rounding,
        to the square-root transform of all sigma points (:func:`unscented_sqrt`; the tests compare
        it with the dense transform)."""
        wts = self.weights()
        n = x.shape[0]
        w_min = 1.0 / self.max_range_m
        w, sd = float(x[0]), float(s[0, 0])
        g = wts.gamma * sd
        r0 = 1.0 / max(w, w_min)
        rp = 1.0 / max(w + g, w_min)
        rm = 1.0 / max(w - g, w_min)
        wi = float(wts.wm[1])
        rest = (2 * n - 2) * wi
        mean = (float(wts.wm[0]) + rest) * r0 + wi * (rp + rm)
        d0, dp, dm = r0 - mean, rp - mean, rm - mean
        var = (float(wts.wc[0]) + rest) * d0 * d0 + wi * (dp * dp + dm * dm)
        if not var > 0.0:
            raise EstimatorError("the unscented transform to range lost positive definiteness")
        sd_rho = math.sqrt(var)
        return range_moments_sqrt(x, s, mean, sd_rho, wi * wts.gamma * (rp - rm) / sd_rho)

    # ---- the interface --------------------------------------------------------------------------
    def predict(
        self,
        est: Estimate,
        u: np.ndarray,
        dt_s: float,
        yaw_rate_dock_rad_s: float | None = None,
        speed_m_s: float | None = None,
    ) -> Estimate:
        """Propagate over ``dt_s`` (s) with ``u = [delta (rad), V_c (m/s)]`` held: every sigma
        point by one RK4 step of the process model with the measured turn rate (rad/s) and
        ground speed (m/s) when given (as the EKF, :meth:`FilterModel.field`), then the
        square-root unscented transform with ``N = diag(sqrt(Q dt))``."""
        x, s, use_inv = self.native(est)
        n = x.shape[0]
        wts = self.weights()
        fx = self.field_columns(n, use_inv, yaw_rate_dock_rad_s, speed_m_s)
        q = self.noise_density(x, use_inv, speed_m_s)
        pts = _rk4_columns(fx, sigma_points(x, s, wts.gamma), u, dt_s)
        x_new, s_new = unscented_sqrt(pts, wts, np.diag(np.sqrt(q * dt_s)))
        return self._report(x_new, s_new, use_inv, est.t_s + dt_s)

    def update(
        self,
        est: Estimate,
        z: Measurement,
        range_m: float | None = None,
        track_offset_rad: float | None = None,
    ) -> tuple[Estimate, UpdateInfo]:
        """The linear rows' square-root update (:meth:`FilterModel.sqrt_update`, exact for the
        unscented filter) in the step's coordinate; the estimate unchanged when no row applies."""
        x, s, use_inv = self.native(est)
        post, info = self.sqrt_update(x, s, use_inv, float(est.x[0]), z, range_m, track_offset_rad)
        if post is None:
            return est, info
        return self._report(post[0], post[1], use_inv, est.t_s), info
