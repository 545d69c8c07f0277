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
relative error to first order) on w = 1/rho; see :meth:`SquareRootEKF.update` for why. A reading
whose log-range innovation is beyond ``size_range_gate_sd`` standard deviations (a wrong blob) is
gated out.

Angle innovations are wrapped to [-pi, pi). A measurement that is NaN or infinite (or a range
that is not > 0) is rejected (its row is dropped and counted), never propagated. The functions
are pure: an :class:`Estimate` in, a new one out.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from lqd_hil.config import Config
from lqd_hil.estimation import inverse_range as inv
from lqd_hil.estimation.estimate import Estimate
from lqd_hil.model import DockingModel, H, wrap_angle

_ANGLE_ROWS = (True, True, False)  # z1 = beta - psi and z2 = psi are angles
_RANGE_ROW = np.array([1.0, 0.0, 0.0, 0.0])  # the size-based range row: rho (or w = 1/rho)
_RANGE_ROW.setflags(write=False)


_Field = Callable[[np.ndarray, np.ndarray], np.ndarray]


class EstimatorError(RuntimeError):
    """The filter cannot continue (a non-finite state or a singular square root)."""


def _tria(a: np.ndarray) -> np.ndarray:
    """Lower-triangular L with positive diagonal and L L^T = a a^T (a is n x k, k >= n)."""
    r: np.ndarray = np.linalg.qr(a.T, mode="r")  # type: ignore[assignment]
    n = a.shape[0]
    l_mat = r[:n, :n].T
    signs = np.sign(np.diag(l_mat))
    signs[signs == 0.0] = 1.0
    return l_mat * signs  # flip columns so the diagonal is positive


@dataclass(frozen=True, slots=True)
class UpdateInfo:
    """What one measurement update used: the rows applied, those rejected, the innovation.

    The size-based range row: ``range_used`` (applied), ``range_gated`` (finite but its innovation
    was beyond the gate), ``range_innovation_m`` (measured minus estimated range, m; None when no
    valid range was given)."""

    used: tuple[bool, bool, bool]
    rejected: int
    innovation: tuple[float | None, float | None, float | None]
    range_used: bool = False
    range_gated: bool = False
    range_innovation_m: float | None = None


@dataclass(frozen=True, slots=True)
class SquareRootEKF:
    """The filter's fixed parameters: model, process noise density Q_e (4,) per second, per-sample
    measurement variances R_e (3,), the camera half-view angle (rad); ``inverse_range``: run on
    w = 1/rho instead of rho while the estimated range is below ``inverse_below_m`` (inf: always,
    0: never) and its standard deviation below ``inverse_max_relative_sd`` times the range (the
    estimate is reported in rho either way). ``range_relative_sd``: relative standard deviation
    of a size-based range measurement; ``range_gate_sd``: its innovation gate in standard
    deviations (inf: no gate)."""

    model: DockingModel
    process_noise: np.ndarray
    measurement_sd: np.ndarray
    half_view_rad: float
    inverse_below_m: float = 0.0
    inverse_max_relative_sd: float = math.inf
    range_relative_sd: float = 0.15
    range_gate_sd: float = math.inf

    @classmethod
    def from_config(cls, cfg: Config) -> SquareRootEKF:
        return cls(
            model=DockingModel.from_config(cfg),
            process_noise=np.asarray(cfg.estimator.process_noise, dtype=float),
            measurement_sd=np.sqrt(np.asarray(cfg.estimator.measurement_noise, dtype=float)),
            half_view_rad=cfg.camera.half_view_rad,
            inverse_below_m={"range": 0.0, "inverse_range": math.inf,
                             "hybrid": cfg.estimator.hybrid_switch_range_m}[cfg.estimator.parameterisation],
            inverse_max_relative_sd=(cfg.estimator.hybrid_max_relative_sd
                                     if cfg.estimator.parameterisation == "hybrid" else math.inf),
            range_relative_sd=cfg.estimator.size_range_relative_sd,
            range_gate_sd=cfg.estimator.size_range_gate_sd or math.inf,
        )

    def initial(self, x0: np.ndarray, p0_diag: np.ndarray, t_s: float = 0.0) -> Estimate:
        """Prior N(x0, diag(p0_diag)) as an Estimate with S = sqrt(P0)."""
        x = np.asarray(x0, dtype=float).copy()
        s0 = np.diag(np.sqrt(np.asarray(p0_diag, dtype=float)))
        return Estimate(x=x, S=s0, t_s=t_s, camera_in_view=self.in_view(x))

    def in_view(self, x: np.ndarray) -> bool:
        """Whether the estimated line of sight lies inside the camera's half-view angle."""
        return abs(wrap_angle(x[1] - x[2])) < self.half_view_rad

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
        steering model, and F's heading row is dropped accordingly (the heading is then driven by a
        measured input, not by delta). When ``speed_m_s`` is given (the autopilot's measured ground
        speed) the range and bearing move with it instead of with the speed state, like odometry,
        and F's speed column is dropped from those rows; the speed state keeps eq. 34's first-order
        response to V_c (the controller's model) and is corrected by the speed measurement. A real
        autopilot tracks V_c only partly at docking speed, so the model's speed would move the
        estimate too far while the rover slows down. Square root: ``S' = tria([Phi S, sqrt(Q dt)])`` with
        ``Phi = I + F dt + (F dt)^2 / 2`` at the prior mean.
        """
        use_inv = self._use_inverse(est)
        if use_inv:
            x, s_in = inv.to_inverse(est.x, est.S)
            fx_base, jac, q = self._inverse_model(x)
        else:
            x, s_in = est.x, est.S
            m = self.model
            fx_base, jac, q = m.f, m.jac_x, self.process_noise
        r = None if yaw_rate_dock_rad_s is None else float(yaw_rate_dock_rad_s)
        v_in = None if speed_m_s is None else float(speed_m_s)

        def kinematic(y: np.ndarray) -> np.ndarray:
            """y with the measured speed in place of the speed state (the kinematics' V)."""
            if v_in is None:
                return y
            yk = y.copy()
            yk[3] = v_in
            return yk

        if r is None and v_in is None:
            fx = fx_base
        else:
            t_v = self.model.speed_time_constant_s

            def fx(y: np.ndarray, u: np.ndarray) -> np.ndarray:
                d = fx_base(kinematic(y), u)
                if v_in is not None:
                    d[3] = -(y[3] - u[1]) / t_v  # the speed state keeps its own response to V_c
                if r is not None:
                    d[2] = r
                return d
        k1 = fx(x, u)
        k2 = fx(x + 0.5 * dt_s * k1, u)
        k3 = fx(x + 0.5 * dt_s * k2, u)
        k4 = fx(x + dt_s * k3, u)
        x_new = x + dt_s / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        f_jac = jac(kinematic(x), u)
        if v_in is not None:
            f_jac[:3, 3] = 0.0
        if r is not None:
            f_jac[2, :] = 0.0
        fdt = f_jac * dt_s
        phi = np.eye(4) + fdt + 0.5 * (fdt @ fdt)
        s_new = _tria(np.hstack((phi @ s_in, np.diag(np.sqrt(q * dt_s)))))
        if not (np.all(np.isfinite(x_new)) and np.all(np.isfinite(s_new))):
            raise EstimatorError("prediction produced a non-finite state")
        if use_inv:
            x_new, s_new = inv.from_inverse(x_new, s_new)
        return Estimate(x=x_new, S=s_new, t_s=est.t_s + dt_s, camera_in_view=self.in_view(x_new))

    def _use_inverse(self, est: Estimate) -> bool:
        """Whether this step runs on 1/rho (S[0, 0] is sigma_rho: row 0 of S has one entry)."""
        rho = float(est.x[0])
        return rho < self.inverse_below_m and float(est.S[0, 0]) < self.inverse_max_relative_sd * rho

    def _gated(self, range_m: float, x: np.ndarray, s: np.ndarray, use_inv: bool) -> bool:
        """Whether a size-based range lies beyond the gate. The test runs on log range,
        ``|ln(range_m / rho_hat)| > gate * sqrt((sigma_rho / rho_hat)^2 + rel^2)``, whatever the
        step's coordinate: ln rho = -ln w, so both parameterisations gate the same readings, and a
        blob three times too tall is as implausible as one three times too short. (A test on rho
        or on w alone would not be: the 30 % prior at 5 m, linearised in w, calls a true 2.4 m
        nearly impossible and would lock the size range out for the whole run.)"""
        if use_inv:
            rho_hat = 1.0 / float(x[0])
            rel_prior = float(s[0, 0]) / float(x[0])
        else:
            rho_hat = max(float(x[0]), self.model.rho_floor_m)
            rel_prior = float(s[0, 0]) / rho_hat
        nu_log = math.log(range_m / rho_hat)
        return nu_log * nu_log > self.range_gate_sd**2 * (rel_prior**2 + self.range_relative_sd**2)

    def _inverse_model(self, y: np.ndarray) -> tuple[_Field, _Field, np.ndarray]:
        """f, F and the process noise density on y = [w, beta, psi, V] at the prior mean y."""
        m = self.model
        w_max = 1.0 / m.rho_floor_m

        def f(yy: np.ndarray, u: np.ndarray) -> np.ndarray:
            return inv.f_inverse(yy, u, m.wheelbase_m, m.speed_time_constant_s)

        def jac(yy: np.ndarray, u: np.ndarray) -> np.ndarray:
            return inv.jac_inverse(yy, u, m.wheelbase_m, m.speed_time_constant_s, w_max)

        return f, jac, inv.process_noise_inverse(self.process_noise, float(y[0]), w_max)

    def update(
        self,
        est: Estimate,
        z: tuple[float | None, float | None, float | None],
        range_m: float | None = None,
    ) -> tuple[Estimate, UpdateInfo]:
        """Square-root measurement update with z = [beta - psi, psi, V] (eq. 36); None = not measured.

        The camera row is used only while the measured bearing is inside the half-view angle.
        ``range_m`` (optional) is a range measured from the pylon's apparent size; its row is
        ``rho`` with standard deviation ``range_relative_sd * rho_hat`` when the step runs on rho,
        and ``w`` with ``w_meas = 1 / range_m`` and standard deviation ``range_relative_sd * w_hat``
        when it runs on w = 1/rho. Both rows are linear in their coordinate, so the one QR update
        below serves all rows with no linearisation error; the inverse form is also the natural
        one for a size measurement, whose pixel-height error is additive in 1/rho
        (``w_meas = height_px cos(bearing) / (fy * pylon_height)``). The standard deviation is
        taken at the prior mean, not at the measurement (which would weight short readings more
        and bias the estimate short). The row is gated out when its innovation in log range exceeds
        ``range_gate_sd`` times its prior standard deviation (:meth:`_gated`).

        Pre-array ``[[R^1/2, H S], [0, S]]`` is triangularised; its lower-right block is the new S,
        the lower-left ``K_bar`` gives the mean correction ``K_bar R_e^-1/2 nu`` with the wrapped
        innovation nu (eq. 22's gain in square-root form).
        """
        used: list[bool] = []
        rejected = 0
        nu_all: list[float | None] = []
        use_inv = self._use_inverse(est)
        if use_inv:
            x, s_in = inv.to_inverse(est.x, est.S)
        else:
            x, s_in = est.x, est.S
        pred = H @ x
        h_rows: list[np.ndarray] = []
        sds: list[float] = []
        nus: list[float] = []
        for i in range(3):
            zi = z[i]
            if zi is None:
                used.append(False)
                nu_all.append(None)
                continue
            zf = float(zi)
            if not math.isfinite(zf):
                rejected += 1
            if not math.isfinite(zf) or (i == 0 and abs(zf) >= self.half_view_rad):
                used.append(False)
                nu_all.append(None)
                continue
            nu = zf - pred[i]
            if _ANGLE_ROWS[i]:
                nu = wrap_angle(nu)
            h_rows.append(H[i])
            sds.append(float(self.measurement_sd[i]))
            nus.append(nu)
            used.append(True)
            nu_all.append(nu)
        range_used = range_gated = False
        range_nu: float | None = None
        if range_m is not None:
            r = float(range_m)
            if not (math.isfinite(r) and r > 0.0):
                rejected += 1
            else:
                range_nu = r - float(est.x[0])
                if use_inv:
                    meas, mean = 1.0 / r, float(x[0])
                else:
                    meas, mean = r, max(float(x[0]), self.model.rho_floor_m)
                sd = self.range_relative_sd * mean
                nu = meas - float(x[0])
                if self._gated(r, x, s_in, use_inv):
                    range_gated = True
                else:
                    h_rows.append(_RANGE_ROW)
                    sds.append(sd)
                    nus.append(nu)
                    range_used = True
        info = UpdateInfo((used[0], used[1], used[2]), rejected, tuple(nu_all),  # type: ignore[arg-type]
                          range_used, range_gated, range_nu)
        if not h_rows:
            return Estimate(x=est.x, S=est.S, t_s=est.t_s, camera_in_view=est.camera_in_view), info
        m_rows = len(h_rows)
        hm = np.vstack(h_rows)
        pre = np.zeros((m_rows + 4, m_rows + 4))
        pre[:m_rows, :m_rows] = np.diag(sds)
        pre[:m_rows, m_rows:] = hm @ s_in
        pre[m_rows:, m_rows:] = s_in
        post = _tria(pre)
        re_sqrt = post[:m_rows, :m_rows]
        k_bar = post[m_rows:, :m_rows]
        s_new = post[m_rows:, m_rows:]
        # x+ = x + K_bar Re^-1/2 nu, with Re^1/2 lower-triangular: solve instead of inverting.
        w = np.linalg.solve(re_sqrt, np.asarray(nus))
        x_new = x + k_bar @ w
        if not (np.all(np.isfinite(x_new)) and np.all(np.isfinite(s_new))):
            raise EstimatorError("measurement update produced a non-finite state")
        if use_inv:
            x_new, s_new = inv.from_inverse(x_new, s_new)
        return Estimate(x=x_new, S=s_new, t_s=est.t_s, camera_in_view=self.in_view(x_new)), info
