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

Angle innovations are wrapped to [-pi, pi). A measurement that is NaN or infinite (or a range
that is not > 0) is rejected (its row is dropped and counted), never propagated. The functions
are pure: an :class:`Estimate` in, a new one out.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from lqd_hil.config import Config
from lqd_hil.estimation import inverse_range as inv
from lqd_hil.estimation.estimate import Estimate
from lqd_hil.model import DockingModel, H, wrap_angle

_ANGLE_ROWS = (True, True, False)  # z1 = beta - psi and z2 = psi are angles

#: Random-walk density of the speed state ((m/s)^2/s) when the measured speed drives the
#: prediction: large against the speed measurement's variance, so the estimate is the measurement.
MEASURED_SPEED_WALK = 0.1

#: Names of the auxiliary states, in the order they follow [rho, beta, psi, V] when enabled.
TRAVEL_OFFSET = "travel_offset"
GYRO_BIAS = "gyro_bias"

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
    valid range was given). ``track_used``: the track-offset row was applied."""

    used: tuple[bool, bool, bool]
    rejected: int
    innovation: tuple[float | None, float | None, float | None]
    range_used: bool = False
    range_gated: bool = False
    range_innovation_m: float | None = None
    track_used: bool = False


NO_UPDATE = UpdateInfo((False, False, False), 0, (None, None, None))


@dataclass(frozen=True, slots=True)
class SquareRootEKF:
    """The filter's fixed parameters: model, process noise density Q_e (4,) per second, per-sample
    measurement variances R_e (3,), the camera half-view angle (rad); ``inverse_range``: run on
    w = 1/rho instead of rho while the estimated range is below ``inverse_below_m`` (inf: always,
    0: never) and its standard deviation below ``inverse_max_relative_sd`` times the range (the
    estimate is reported in rho either way). ``range_relative_sd``: relative standard deviation
    of a size-based range measurement; ``range_gate_sd``: its innovation gate in standard
    deviations (inf: no gate). ``aux``: names of the auxiliary states (``TRAVEL_OFFSET``,
    ``GYRO_BIAS``), ``aux_prior_sd`` and ``aux_prior_mean`` their prior standard deviations
    and means (rad, rad/s),
    ``aux_noise`` their random-walk densities (rad^2/s, rad^2/s^3); ``track_offset_sd_rad`` the
    per-sample standard deviation of a measured travel offset (the autopilot's track)."""

    model: DockingModel
    process_noise: np.ndarray
    measurement_sd: np.ndarray
    half_view_rad: float
    inverse_below_m: float = 0.0
    inverse_max_relative_sd: float = math.inf
    range_relative_sd: float = 0.15
    range_gate_sd: float = math.inf
    aux: tuple[str, ...] = ()
    aux_prior_sd: np.ndarray = field(default_factory=lambda: np.zeros(0))
    aux_prior_mean: np.ndarray = field(default_factory=lambda: np.zeros(0))
    aux_noise: np.ndarray = field(default_factory=lambda: np.zeros(0))
    track_offset_sd_rad: float = math.radians(2.0)

    @classmethod
    def from_config(cls, cfg: Config) -> SquareRootEKF:
        ec = cfg.estimator
        aux: list[str] = []
        prior: list[float] = []
        mean: list[float] = []
        noise: list[float] = []
        if ec.travel_offset:
            aux.append(TRAVEL_OFFSET)
            mean.append(math.radians(ec.travel_offset_deg))
            prior.append(math.radians(ec.travel_offset_sd_deg))
            noise.append(math.radians(ec.travel_offset_drift_deg) ** 2)
        if ec.gyro_bias:
            aux.append(GYRO_BIAS)
            mean.append(0.0)
            prior.append(math.radians(ec.gyro_bias_sd_deg_s))
            noise.append(math.radians(ec.gyro_bias_drift_deg_s) ** 2)
        return cls(
            model=DockingModel.from_config(cfg),
            process_noise=np.asarray(ec.process_noise, dtype=float),
            measurement_sd=np.sqrt(np.asarray(ec.measurement_noise, dtype=float)),
            half_view_rad=cfg.camera.half_view_rad,
            inverse_below_m={"range": 0.0, "inverse_range": math.inf,
                             "hybrid": ec.hybrid_switch_range_m}[ec.parameterisation],
            inverse_max_relative_sd=(ec.hybrid_max_relative_sd
                                     if ec.parameterisation == "hybrid" else math.inf),
            range_relative_sd=ec.size_range_relative_sd,
            range_gate_sd=ec.size_range_gate_sd or math.inf,
            aux=tuple(aux),
            aux_prior_sd=np.asarray(prior, dtype=float),
            aux_prior_mean=np.asarray(mean, dtype=float),
            aux_noise=np.asarray(noise, dtype=float),
            track_offset_sd_rad=math.radians(ec.track_offset_sd_deg),
        )

    # ---- indices --------------------------------------------------------------------------------
    def _index(self, name: str) -> int | None:
        return 4 + self.aux.index(name) if name in self.aux else None

    @property
    def n(self) -> int:
        return 4 + len(self.aux)

    def initial(self, x0: np.ndarray, p0_diag: np.ndarray, t_s: float = 0.0,
                aux0: np.ndarray | None = None) -> Estimate:
        """Prior N(x0, diag(p0_diag)) as an Estimate with S = sqrt(P0); the auxiliary states
        start at ``aux0`` (default: their prior means, ``estimator.travel_offset_deg`` and 0)
        with their prior standard deviations."""
        x = np.asarray(x0, dtype=float).copy()
        s0 = np.diag(np.sqrt(np.asarray(p0_diag, dtype=float)))
        k = len(self.aux)
        if k == 0:
            return Estimate(x=x, S=s0, t_s=t_s, camera_in_view=self.in_view(x))
        if aux0 is not None:
            a0 = np.asarray(aux0, dtype=float).copy()
        elif self.aux_prior_mean.shape == (k,):
            a0 = self.aux_prior_mean.copy()
        else:
            a0 = np.zeros(k)
        s_aux = np.zeros((k, 4 + k))
        s_aux[:, 4:] = np.diag(self.aux_prior_sd)
        return Estimate(x=x, S=s0, t_s=t_s, camera_in_view=self.in_view(x, a0), aux=a0, S_aux=s_aux)

    def offset(self, est: Estimate) -> float:
        """The estimated travel offset o (rad; 0 when the filter does not estimate it)."""
        i = self._index(TRAVEL_OFFSET)
        return 0.0 if i is None else float(est.aux[i - 4])

    def in_view(self, x: np.ndarray, aux: np.ndarray | None = None) -> bool:
        """Whether the estimated line of sight lies inside the camera's half-view angle (the
        camera looks along psi - o)."""
        i = self._index(TRAVEL_OFFSET)
        o = 0.0 if (i is None or aux is None or aux.shape[0] == 0) else float(aux[i - 4])
        return abs(wrap_angle(x[1] - x[2] + o)) < self.half_view_rad

    def _from_full(self, y: np.ndarray, s: np.ndarray, t_s: float) -> Estimate:
        if y.shape[0] == 4:
            return Estimate(x=y, S=s, t_s=t_s, camera_in_view=self.in_view(y))
        return Estimate.from_full(y, s, t_s, self.in_view(y[:4], y[4:]))

    # ---- prediction -----------------------------------------------------------------------------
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
        use_inv = self._use_inverse(est)
        y_in, s_full = est.full()
        n = y_in.shape[0]
        if use_inv:
            x, s_in = inv.to_inverse(y_in, s_full)
            fx_base, jac, q4 = self._inverse_model(x)
        else:
            x, s_in = y_in, s_full
            m = self.model
            fx_base, jac, q4 = m.f, m.jac_x, self.process_noise
        r = None if yaw_rate_dock_rad_s is None else float(yaw_rate_dock_rad_s)
        v_in = None if speed_m_s is None else float(speed_m_s)
        i_b = self._index(GYRO_BIAS) if r is not None else None

        def kinematic(y: np.ndarray) -> np.ndarray:
            """The first four states with the measured speed in place of the speed state."""
            yk = y[:4]
            if v_in is None:
                return yk
            yk = yk.copy()
            yk[3] = v_in
            return yk

        if n == 4 and r is None and v_in is None:
            fx = fx_base
        else:
            def fx(y: np.ndarray, u: np.ndarray) -> np.ndarray:
                d4 = fx_base(kinematic(y), u)
                if v_in is not None:
                    d4[3] = 0.0  # the speed state holds: the measurement, not V_c, moves it
                if r is not None:
                    d4[2] = r if i_b is None else r - y[i_b]
                if n == 4:
                    return d4
                d = np.zeros(n)
                d[:4] = d4
                return d
        k1 = fx(x, u)
        k2 = fx(x + 0.5 * dt_s * k1, u)
        k3 = fx(x + 0.5 * dt_s * k2, u)
        k4 = fx(x + dt_s * k3, u)
        x_new = x + dt_s / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        f4 = jac(kinematic(x), u)
        if v_in is not None:
            f4[:3, 3] = 0.0
            f4[3, :] = 0.0
        if r is not None:
            f4[2, :] = 0.0
        if v_in is not None:
            q4 = q4.copy()
            q4[3] = max(q4[3], MEASURED_SPEED_WALK)
        if n == 4:
            f_jac = f4
            q = q4
        else:
            f_jac = np.zeros((n, n))
            f_jac[:4, :4] = f4
            if i_b is not None:
                f_jac[2, i_b] = -1.0
            q = np.concatenate((q4, self.aux_noise))
        fdt = f_jac * dt_s
        phi = np.eye(n) + fdt + 0.5 * (fdt @ fdt)
        s_new = _tria(np.hstack((phi @ s_in, np.diag(np.sqrt(q * dt_s)))))
        if not (np.all(np.isfinite(x_new)) and np.all(np.isfinite(s_new))):
            raise EstimatorError("prediction produced a non-finite state")
        if use_inv:
            x_new, s_new = inv.from_inverse(x_new, s_new)
        return self._from_full(x_new, s_new, est.t_s + dt_s)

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

    # ---- measurement update ---------------------------------------------------------------------
    def _row(self, base: np.ndarray, offset_sign: float) -> np.ndarray:
        """A measurement row on the full state: ``base`` (4,) plus ``offset_sign`` on o."""
        n = self.n
        if n == 4:
            return base
        row = np.zeros(n)
        row[:4] = base
        i = self._index(TRAVEL_OFFSET)
        if i is not None:
            row[i] = offset_sign
        return row

    def update(
        self,
        est: Estimate,
        z: tuple[float | None, float | None, float | None],
        range_m: float | None = None,
        track_offset_rad: float | None = None,
    ) -> tuple[Estimate, UpdateInfo]:
        """Square-root measurement update with z = [beta - psi, psi, V] (eq. 36); None = not measured.

        With the travel-offset state the rows are ``beta - psi + o`` (camera) and ``psi - o``
        (compass); ``track_offset_rad`` (optional) measures o itself (the autopilot's track
        against its body heading, :class:`~lqd_hil.observation.TravelOffsetTracker`), with
        standard deviation ``track_offset_sd_rad``; it is ignored without the offset state.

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
        y_in, s_full = est.full()
        n = y_in.shape[0]
        if use_inv:
            x, s_in = inv.to_inverse(y_in, s_full)
        else:
            x, s_in = y_in, s_full
        h_rows: list[np.ndarray] = []
        sds: list[float] = []
        nus: list[float] = []
        signs = (1.0, -1.0, 0.0)  # how o enters the camera, compass and speed rows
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
            row = self._row(H[i], signs[i])
            nu = zf - float(row @ x)
            if _ANGLE_ROWS[i]:
                nu = wrap_angle(nu)
            h_rows.append(row)
            sds.append(float(self.measurement_sd[i]))
            nus.append(nu)
            used.append(True)
            nu_all.append(nu)
        track_used = False
        i_off = self._index(TRAVEL_OFFSET)
        if track_offset_rad is not None and i_off is not None:
            c = float(track_offset_rad)
            if not math.isfinite(c):
                rejected += 1
            else:
                row = np.zeros(n)
                row[i_off] = 1.0
                h_rows.append(row)
                sds.append(self.track_offset_sd_rad)
                nus.append(wrap_angle(c - float(x[i_off])))
                track_used = True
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
                    row = np.zeros(n)
                    row[0] = 1.0
                    h_rows.append(row)
                    sds.append(sd)
                    nus.append(nu)
                    range_used = True
        info = UpdateInfo((used[0], used[1], used[2]), rejected, tuple(nu_all),  # type: ignore[arg-type]
                          range_used, range_gated, range_nu, track_used)
        if not h_rows:
            return est, info
        m_rows = len(h_rows)
        hm = np.vstack(h_rows)
        pre = np.zeros((m_rows + n, m_rows + n))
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
        return self._from_full(x_new, s_new, est.t_s), info
