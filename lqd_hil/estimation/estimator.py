"""The estimator interface that :class:`~lqd_hil.tick.DockingCore` uses, and what its filters share.

Two filters sit behind it, chosen by ``estimator.kind`` (:func:`make_estimator`):

* ``"srekf"``: :class:`~lqd_hil.estimation.srekf.SquareRootEKF`, the paper's filter (eqs. 22-23)
  in square-root form;
* ``"srukf"``: :class:`~lqd_hil.estimation.srukf.SquareRootUKF`, a square-root unscented filter.

Both run on the same state ``[rho, beta, psi, V]`` plus the enabled auxiliary states (travel
offset o, gyro bias b; docs/estimation.md), in range or inverse-range coordinates, with the same
process-noise densities and the same measurement rows; they differ only in how the mean and
the square root are propagated. The interface (:class:`Estimator`):

* ``initial(x0, p0_diag, t_s)``: the prior as an :class:`Estimate`;
* ``predict(est, u, dt_s, yaw_rate_dock_rad_s, speed_m_s)``: propagate over ``dt_s`` with the
  command ``u = [delta, V_c]`` held and, when given, the measured turn rate (rad/s, dock frame,
  counter-clockwise) and ground speed (m/s) driving the heading and the range/bearing;
* ``update(est, z, range_m, track_offset_rad)``: the measurement rows ``z = [beta - psi, psi, V]``
  (None: not measured), the size-based range (m) and the measured travel offset (rad), returning
  the new estimate and an :class:`UpdateInfo`;
* ``in_view(x, aux)``: whether the estimated line of sight is inside the camera's half-view;
  ``offset(est)``: the estimated travel offset; ``aux``: the auxiliary state names.

Every estimate they return has a lower-triangular S with positive diagonal, so the controller's
lambda (eq. 17) is the leading 4 x 4 block whichever filter runs.

:class:`FilterModel` holds what both filters share: the parameters from the config, the
auxiliary-state bookkeeping, the process model with the measured inputs (:meth:`FilterModel.field`,
:meth:`FilterModel.noise_density`) and the square-root measurement update
(:meth:`FilterModel.sqrt_update`), which is exact for both because every measurement row is
linear in the coordinate the filter runs on.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Protocol

import numpy as np

from lqd_hil.config import Config
from lqd_hil.estimation import inverse_range as inv
from lqd_hil.estimation.estimate import Estimate
from lqd_hil.model import DockingModel, H, wrap_angle
from lqd_hil.numeric import arrays_finite

_ANGLE_ROWS = (True, True, False)  # z1 = beta - psi and z2 = psi are angles

#: Random-walk density of the speed state ((m/s)^2/s) when the measured speed drives the
#: prediction: large against the speed measurement's variance, so the estimate is the measurement.
MEASURED_SPEED_WALK = 0.1

#: Names of the auxiliary states, in the order they follow [rho, beta, psi, V] when enabled.
TRAVEL_OFFSET = "travel_offset"
GYRO_BIAS = "gyro_bias"

Field = Callable[[np.ndarray, np.ndarray], np.ndarray]
Measurement = tuple[float | None, float | None, float | None]


class EstimatorError(RuntimeError):
    """The filter cannot continue (a non-finite state or a singular square root)."""


@lru_cache(maxsize=16)
def _upper_strict(n: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(n, 1)


def _qr_r_numpy(b: np.ndarray) -> None:
    b[:] = np.linalg.qr(b, mode="r")


try:  # numpy's own QR kernel without the wrapper of ``numpy.linalg.qr``: the same LAPACK call
    from numpy.linalg import _umath_linalg

    def _qr_r_inplace(b: np.ndarray) -> None:
        _umath_linalg.qr_r_raw(b, signature="d->d")
except (ImportError, AttributeError):  # pragma: no cover - another numpy
    _qr_r_inplace = _qr_r_numpy


def tria(a: np.ndarray) -> np.ndarray:
    """Lower-triangular L with positive diagonal and L L^T = a a^T (a is n x k, k >= n): the
    transposed R of the QR factorisation of a^T, columns flipped so the diagonal is positive.
    The QR is numpy's kernel called directly (the same arithmetic as ``numpy.linalg.qr(a.T,
    mode="r")``, bit for bit: the filters' matrices are at most 9 x 18, where that wrapper spends
    most of its time around the call)."""
    return tria_rows(np.array(a.T, dtype=float, order="C"), a.shape[0])


def tria_rows(b: np.ndarray, n: int) -> np.ndarray:
    """:func:`tria` of ``b.T``, for a caller that builds the pre-array already transposed: ``b``
    (k, n), C-contiguous and float, is overwritten by the QR kernel (no copy is made)."""
    _qr_r_inplace(b)
    l_mat = b[:n, :n].T
    l_mat[_upper_strict(n)] = 0.0  # below R's diagonal the kernel leaves its Householder vectors
    # Flip the columns whose diagonal is negative (multiplying by +-1 is exact, so flipping every
    # column by its sign costs less than testing whether any needs it).
    return l_mat * np.where(l_mat.diagonal() < 0.0, -1.0, 1.0)


def forward_substitution(l_mat: np.ndarray, b: list[float]) -> np.ndarray:
    """The solution v (m,) of ``L v = b`` for L (m, m) lower-triangular with non-zero diagonal,
    by forward substitution in plain floats (for the filters' m <= 5 rows a general solver
    costs ten times more around the same arithmetic)."""
    lo: list[list[float]] = l_mat.tolist()
    v: list[float] = []
    for i, row in enumerate(lo):
        acc = float(b[i])
        for j in range(i):
            acc -= row[j] * v[j]
        v.append(acc / row[i])
    return np.array(v)


@lru_cache(maxsize=64)
def _measurement_row(i: int, n: int, i_offset: int | None) -> np.ndarray:
    """Row ``i`` of eq. 36's H on the full state (n,), read-only: the travel offset o (state
    ``i_offset``, when the filter runs it) enters the camera row as +o and the compass row as -o."""
    row = np.zeros(n)
    row[:4] = H[i]
    if i_offset is not None:
        row[i_offset] = (1.0, -1.0, 0.0)[i]
    row.setflags(write=False)
    return row


def chol_update(l_mat: np.ndarray, v: np.ndarray, sign: float = 1.0) -> np.ndarray:
    """Rank-one update (``sign`` > 0) or downdate (``sign`` < 0) of a Cholesky factor: the
    lower-triangular L' with positive diagonal and ``L' L'^T = L L^T + sign v v^T``, for L (n, n)
    lower-triangular with positive diagonal and v (n,). O(n^2) rotations, no refactorisation.
    Raises :class:`EstimatorError` when a downdate would leave the matrix not positive definite."""
    # Plain floats: for the filter's n <= 6 the O(n^2) loop is cheaper than array slices.
    lo: list[list[float]] = np.asarray(l_mat, dtype=float).tolist()
    w: list[float] = np.asarray(v, dtype=float).tolist()
    sgn = 1.0 if sign >= 0.0 else -1.0
    n = len(w)
    for k in range(n):
        lkk = lo[k][k]
        if not lkk > 0.0:
            raise EstimatorError("Cholesky factor with a non-positive diagonal")
        wk = w[k]
        r2 = lkk * lkk + sgn * wk * wk
        if not r2 > 0.0:
            raise EstimatorError("Cholesky downdate lost positive definiteness")
        r = math.sqrt(r2)
        c = r / lkk
        sk = wk / lkk
        lo[k][k] = r
        for i in range(k + 1, n):
            lik = (lo[i][k] + sgn * sk * w[i]) / c
            lo[i][k] = lik
            w[i] = c * w[i] - sk * lik
    return np.array(lo)


def range_moments_sqrt(x: np.ndarray, s: np.ndarray, rho_mean: float, rho_sd: float, k: float,
                       w_shift: float = 0.0, w_var_ratio: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """The reported mean (n,) and lower-triangular square root (n, n) in [rho, beta, psi, V, aux]
    from a Gaussian N(x, S S^T) in w = 1/rho (x (n,), S (n, n) lower-triangular, positive
    diagonal) and the moments of its image in rho: ``rho_mean`` (m), ``rho_sd`` (m),
    ``k = cov(rho, w) / (sigma_w rho_sd)`` (sigma_w = S[0, 0]), and, where w's own distribution was
    conditioned (truncated), its mean's shift ``w_shift`` (1/m) and variance ratio
    ``w_var_ratio = var(w)' / sigma_w^2``.

    Row 0 of S is ``[sigma_w, 0, ...]``, so the other states are ``x_j + (S[j, 0] / sigma_w)
    (w - w_hat)`` plus a part independent of w: their means shift by ``S[j, 0] w_shift /
    sigma_w``, ``cov(rho, x_j) = k rho_sd S[j, 0]``, and their covariance is ``S[1:, 1:]
    S[1:, 1:]^T + w_var_ratio S[1:, 0] S[1:, 0]^T``. The square root: ``rho_sd`` and
    ``k S[1:, 0]`` in column 0 and, below, the factor of ``S[1:, 1:] S[1:, 1:]^T + (w_var_ratio -
    k^2) S[1:, 0] S[1:, 0]^T``, one rank-one Cholesky update of ``S[1:, 1:]`` (a downdate when
    the coefficient is negative, possible only for the sigma-point transform with a negative
    zeroth weight; for an exact distribution it is >= 0 by Cauchy-Schwarz)."""
    y = x.copy()
    y[0] = rho_mean
    if w_shift != 0.0:
        y[1:] += s[1:, 0] * (w_shift / float(s[0, 0]))
    s_y = np.zeros_like(s)
    s_y[0, 0] = rho_sd
    s_y[1:, 0] = k * s[1:, 0]
    coef = w_var_ratio - k * k
    s_y[1:, 1:] = chol_update(s[1:, 1:], math.sqrt(abs(coef)) * s[1:, 0], 1.0 if coef >= 0.0 else -1.0)
    return y, s_y


@dataclass(frozen=True, slots=True)
class UpdateInfo:
    """What one measurement update used: the rows applied, those rejected, the innovation.

    The size-based range row: ``range_used`` (applied), ``range_gated`` (finite but its innovation
    was beyond the gate), ``range_innovation_m`` (measured minus estimated range, m; None when no
    valid range was given). ``track_used``: the track-offset row was applied; ``track_gated``: a
    finite track offset was dropped, its innovation beyond ``track_gate_sd``.
    ``camera_sd_rad``: the predicted standard deviation ``sqrt(h P h^T + r)`` of the camera row's
    innovation (rad; None when no camera bearing inside the view was given), for
    :attr:`camera_nis`.
    ``camera_gated``: the camera row was not applied because its innovation lay beyond
    ``camera_gate_sd`` predicted standard deviations (``estimator.camera_gate_sd``); its
    innovation and predicted sd are still reported."""

    used: tuple[bool, bool, bool]
    rejected: int
    innovation: tuple[float | None, float | None, float | None]
    range_used: bool = False
    range_gated: bool = False
    range_innovation_m: float | None = None
    track_used: bool = False
    camera_sd_rad: float | None = None
    camera_gated: bool = False
    track_gated: bool = False

    @property
    def camera_nis(self) -> float | None:
        """The camera row's normalised innovation squared ``nu^2 / (h P h^T + r)`` (None when
        no camera bearing inside the view was given; also given for a gated row); chi-square with
        one degree of freedom for a consistent filter."""
        nu = self.innovation[0]
        if nu is None or self.camera_sd_rad is None:
            return None
        return (nu / self.camera_sd_rad) ** 2


NO_UPDATE = UpdateInfo((False, False, False), 0, (None, None, None))


class Estimator(Protocol):
    """What :class:`~lqd_hil.tick.DockingCore` calls (see the module documentation)."""

    @property
    def aux(self) -> tuple[str, ...]: ...

    def initial(self, x0: np.ndarray, p0_diag: np.ndarray, t_s: float = 0.0,
                aux0: np.ndarray | None = None) -> Estimate: ...

    def predict(self, est: Estimate, u: np.ndarray, dt_s: float,
                yaw_rate_dock_rad_s: float | None = None,
                speed_m_s: float | None = None) -> Estimate: ...

    def update(self, est: Estimate, z: Measurement, range_m: float | None = None,
               track_offset_rad: float | None = None) -> tuple[Estimate, UpdateInfo]: ...

    def in_view(self, x: np.ndarray, aux: np.ndarray | None = None) -> bool: ...

    def offset(self, est: Estimate) -> float: ...


def make_estimator(cfg: Config) -> Estimator:
    """The filter ``estimator.kind`` names, built from the config."""
    from lqd_hil.estimation.srekf import SquareRootEKF
    from lqd_hil.estimation.srukf import SquareRootUKF

    if cfg.estimator.kind == "srukf":
        return SquareRootUKF.from_config(cfg)
    return SquareRootEKF.from_config(cfg)


@dataclass(frozen=True, slots=True)
class FilterModel:
    """The filters' fixed parameters: model, process noise density Q_e (4,) per second, per-sample
    measurement standard deviations (3,), the camera half-view angle (rad); ``inverse_range``: run
    on w = 1/rho instead of rho while the estimated range is below ``inverse_below_m`` (inf:
    always, 0: never) and its standard deviation below ``inverse_max_relative_sd`` times the range
    (the estimate is reported in rho either way). ``range_relative_sd``: relative standard
    deviation of a size-based range measurement; ``range_gate_sd``: its innovation gate in
    standard deviations (inf: no gate). ``aux``: names of the auxiliary states (``TRAVEL_OFFSET``,
    ``GYRO_BIAS``), ``aux_prior_sd`` and ``aux_prior_mean`` their prior standard deviations and
    means (rad, rad/s), ``aux_noise`` their random-walk densities (rad^2/s, rad^2/s^3);
    ``track_offset_sd_rad`` the per-sample standard deviation of a measured travel offset (the
    autopilot's track), ``track_gate_sd`` its innovation gate in standard deviations (inf: no
    gate). ``max_range_m``: the bound on the range estimate (:meth:`bound_range`); the default,
    100 m, is the safety floor ``MIN_INVERSE_RANGE`` of the inverse-range conversion."""

    model: DockingModel
    process_noise: np.ndarray
    measurement_sd: np.ndarray
    half_view_rad: float
    inverse_below_m: float = 0.0
    inverse_max_relative_sd: float = math.inf
    range_relative_sd: float = 0.15
    range_gate_sd: float = math.inf
    camera_gate_sd: float = math.inf
    aux: tuple[str, ...] = ()
    aux_prior_sd: np.ndarray = field(default_factory=lambda: np.zeros(0))
    aux_prior_mean: np.ndarray = field(default_factory=lambda: np.zeros(0))
    aux_noise: np.ndarray = field(default_factory=lambda: np.zeros(0))
    track_offset_sd_rad: float = math.radians(2.0)
    track_gate_sd: float = math.inf
    max_range_m: float = 1.0 / inv.MIN_INVERSE_RANGE

    @staticmethod
    def config_kwargs(cfg: Config) -> dict[str, Any]:
        """The constructor's arguments from the config (the fields above)."""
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
        return {
            "model": DockingModel.from_config(cfg),
            "process_noise": np.asarray(ec.process_noise, dtype=float),
            "measurement_sd": np.sqrt(np.asarray(ec.measurement_noise, dtype=float)),
            "half_view_rad": cfg.camera.half_view_rad,
            "inverse_below_m": {"range": 0.0, "inverse_range": math.inf,
                                "hybrid": ec.hybrid_switch_range_m}[ec.parameterisation],
            "inverse_max_relative_sd": (ec.hybrid_max_relative_sd
                                        if ec.parameterisation == "hybrid" else math.inf),
            "range_relative_sd": ec.size_range_relative_sd,
            "range_gate_sd": ec.size_range_gate_sd or math.inf,
            "camera_gate_sd": ec.camera_gate_sd or math.inf,
            "aux": tuple(aux),
            "aux_prior_sd": np.asarray(prior, dtype=float),
            "aux_prior_mean": np.asarray(mean, dtype=float),
            "aux_noise": np.asarray(noise, dtype=float),
            "track_offset_sd_rad": math.radians(ec.track_offset_sd_deg),
            "track_gate_sd": ec.track_gate_sd or math.inf,
            "max_range_m": ec.max_range_m,
        }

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

    def _from_full(self, y: np.ndarray, s: np.ndarray, t_s: float,
                   native: tuple[np.ndarray, np.ndarray] | None = None) -> Estimate:
        if y.shape[0] == 4:
            return Estimate(x=y, S=s, t_s=t_s, camera_in_view=self.in_view(y), native=native)
        return Estimate.from_full(y, s, t_s, self.in_view(y[:4], y[4:]), native)

    def _use_inverse(self, est: Estimate) -> bool:
        """Whether this step runs on 1/rho (S[0, 0] is sigma_rho: row 0 of S has one entry). On an
        estimate that carries the filter's own mean in w (:attr:`Estimate.native`), decided on its
        ``1 / w_hat`` and ``sigma_w / w_hat^2`` (the first-order image, which is what it entered
        w with): the reported range (a sigma-point or a conditioned mean) differs from it, and
        deciding on that would switch back to rho at once and ratchet the range at every switch."""
        if est.native is None:
            rho = float(est.x[0])
            return rho < self.inverse_below_m and float(est.S[0, 0]) < self.inverse_max_relative_sd * rho
        w = float(est.native[0][0])
        rho = 1.0 / w
        return rho < self.inverse_below_m and float(est.native[1][0, 0]) / (w * w) < (
            self.inverse_max_relative_sd * rho)

    def native(self, est: Estimate) -> tuple[np.ndarray, np.ndarray, bool]:
        """The mean, square root and coordinate (True: w = 1/rho) this step runs on: the filter's
        own pair in w where the estimate carries it, else the reported one (mapped to w by the
        first-order map, :func:`~lqd_hil.estimation.inverse_range.to_inverse`, exact for the
        EKF's reports)."""
        use_inv = self._use_inverse(est)
        if not use_inv:
            y, s = est.full()
            return y, s, False
        if est.native is not None:
            return est.native[0], est.native[1], True
        y, s = est.full()
        w, s_w = inv.to_inverse(y, s)
        return w, s_w, True

    # ---- process model --------------------------------------------------------------------------
    def _base_model(self, use_inv: bool) -> tuple[Field, Field]:
        """Eq. 34's f and F on the 4 paper states, in rho or in w = 1/rho."""
        m = self.model
        if not use_inv:
            return m.f, m.jac_x
        w_max = 1.0 / m.rho_floor_m

        def f(yy: np.ndarray, u: np.ndarray) -> np.ndarray:
            return inv.f_inverse(yy, u, m.wheelbase_m, m.speed_time_constant_s)

        def jac(yy: np.ndarray, u: np.ndarray) -> np.ndarray:
            return inv.jac_inverse(yy, u, m.wheelbase_m, m.speed_time_constant_s, w_max)

        return f, jac

    def field(self, n: int, use_inv: bool, yaw_rate_dock_rad_s: float | None,
              speed_m_s: float | None) -> tuple[Field, Field]:
        """The process model on the full state (n,) with the measured inputs: ``f(y, u)`` (n,)
        and its Jacobian ``F(y, u)`` (n, n), in the step's coordinate.

        With a measured turn rate r (rad/s) the heading follows it, ``psi_dot = r - b`` (b the
        gyro-bias state when the filter runs one), instead of the steering model; with a measured
        ground speed the range and bearing move with it instead of with the speed state, and the
        speed state holds (a random walk, :meth:`noise_density`). The auxiliary states are random
        walks (zero drift)."""
        fx_base, jac = self._base_model(use_inv)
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

        fx: Field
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

        def fjac(y: np.ndarray, u: np.ndarray) -> np.ndarray:
            f4 = jac(kinematic(y), u)
            if v_in is not None:
                f4[:3, 3] = 0.0
                f4[3, :] = 0.0
            if r is not None:
                f4[2, :] = 0.0
            if n == 4:
                return f4
            f_jac = np.zeros((n, n))
            f_jac[:4, :4] = f4
            if i_b is not None:
                f_jac[2, i_b] = -1.0
            return f_jac

        return fx, fjac

    def field_columns(self, n: int, use_inv: bool, yaw_rate_dock_rad_s: float | None,
                      speed_m_s: float | None) -> Field:
        """:meth:`field`'s ``f`` for many states at once: ``f(Y, u)`` with Y (n, m) holding one
        state per column (the unscented filter's sigma points), the same arithmetic with array
        functions (tests check it against :meth:`field` column by column), except that 1/rho is
        bounded at the range floor (``estimator.range_floor_m``), as the EKF's Jacobian bounds it
        (docs/paper.md, pitfall 6): a sigma point inside the floor is no place the rover can be,
        and there ``w_dot = V cos(e) w^2`` grows without bound within one step."""
        m = self.model
        w_max = 1.0 / m.rho_floor_m
        r = None if yaw_rate_dock_rad_s is None else float(yaw_rate_dock_rad_s)
        v_in = None if speed_m_s is None else float(speed_m_s)
        i_b = self._index(GYRO_BIAS) if r is not None else None
        inv_l, inv_tv = 1.0 / m.wheelbase_m, 1.0 / m.speed_time_constant_s

        def f(y: np.ndarray, u: np.ndarray) -> np.ndarray:
            d = np.zeros_like(y)
            e = y[1] - y[2]
            v = y[3] if v_in is None else v_in
            if use_inv:
                w = np.minimum(y[0], w_max)
                d[0] = v * np.cos(e) * w * w
                d[1] = v * w * np.sin(e)
            else:
                d[0] = -v * np.cos(e)
                d[1] = v / np.maximum(y[0], m.rho_floor_m) * np.sin(e)
            if r is None:
                d[2] = -v * inv_l * math.tan(float(u[0]))
            else:
                d[2] = r if i_b is None else r - y[i_b]
            if v_in is None:
                d[3] = -(y[3] - float(u[1])) * inv_tv
            return d

        return f

    def noise_density(self, x: np.ndarray, use_inv: bool, speed_m_s: float | None) -> np.ndarray:
        """The diagonal process noise density Q (n,) per second at the prior mean ``x`` (step
        coordinate): ``process_noise`` (mapped to w by (dw/drho)^2 = w^4 in inverse range), the
        speed entry at least ``MEASURED_SPEED_WALK`` when the measured speed drives the
        prediction, then the auxiliary random walks."""
        if use_inv:
            q4 = inv.process_noise_inverse(self.process_noise, float(x[0]), 1.0 / self.model.rho_floor_m)
        else:
            q4 = self.process_noise
        if speed_m_s is not None:
            q4 = q4.copy()
            q4[3] = max(q4[3], MEASURED_SPEED_WALK)
        if x.shape[0] == 4:
            return q4
        return np.concatenate((q4, self.aux_noise))

    def bound_range(self, x: np.ndarray, s: np.ndarray, use_inv: bool) -> tuple[np.ndarray, np.ndarray]:
        """Mean (n,) and square root (n, n) in the step's coordinate conditioned on
        ``rho <= max_range_m`` when the mean lies beyond it: ``w >= 1 / max_range_m`` in inverse
        range, ``rho <= max_range_m`` in range (:func:`~lqd_hil.estimation.inverse_range.truncate_below`,
        the truncated Gaussian's exact mean and covariance); unchanged otherwise."""
        if use_inv:
            return inv.truncate_below(x, s, 1.0 / self.max_range_m)
        return inv.truncate_below(x, s, self.max_range_m, sign=-1.0)

    def bounded_report(self, x: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The range conditioned on the bound, from the filter's Gaussian N(x, S S^T) in w = 1/rho
        (x (n,), S (n, n) lower-triangular): what the unscented filter reports where a sigma point
        lies beyond the bound (its transform would move that point onto the bound). The
        filter's own mean and square root are not changed (they are kept as
        :attr:`Estimate.native`), so the bound is not counted again at every step.

        The reported moments are those of the joint Gaussian truncated to ``w >= b = 1 /
        max_range_m``, mapped by ``rho = 1 / w`` exactly: ``rho_hat = E[1/w | w >= b]``,
        ``var(rho) = E[1/w^2 | w >= b] - rho_hat^2``
        (:func:`~lqd_hil.estimation.inverse_range.truncated_inverse_moments`),
        ``cov(rho, w) = 1 - rho_hat E[w | w >= b]`` (since ``E[w / w] = 1``), and w's truncated
        mean and variance (:func:`~lqd_hil.estimation.inverse_range.truncated_moments`) carried to
        the other states by their regression on w (:func:`range_moments_sqrt`)."""
        b = 1.0 / self.max_range_m
        mu, sd = float(x[0]), float(s[0, 0])
        rho_mean, rho_var = inv.truncated_inverse_moments(mu, sd, b)
        w_mean, w_sd = inv.truncated_moments(mu, sd, b)
        rho_sd = math.sqrt(max(rho_var, 1e-12 * rho_mean * rho_mean))
        k = (1.0 - rho_mean * w_mean) / (sd * rho_sd)
        return range_moments_sqrt(x, s, rho_mean, rho_sd, k, w_mean - mu, (w_sd / sd) ** 2)

    def range_sd_cap(self, rho_m: float) -> float:
        """The largest standard deviation (m) of any distribution of ranges within ``[0,
        max_range_m]`` whose mean is ``rho_m``: ``sqrt(rho (max_range_m - rho))`` (the
        Bhatia-Davis inequality ``var <= (M - mean)(mean - m)`` with m = 0, M = max_range_m). With
        the default 15 m: 7.07 m at 5 m and 10 m (a first-order 1.5 m at 5 m is far inside it),
        2.1 m at 14.7 m, where the EKF's first-order map once reported 818 m."""
        return math.sqrt(max(rho_m * (self.max_range_m - rho_m), 0.0))

    # ---- measurement update ---------------------------------------------------------------------
    def _row(self, i: int) -> np.ndarray:
        """Measurement row ``i`` (camera, compass, speed) of eq. 36 on the full state, with the
        travel offset o entering the camera row as +o and the compass row as -o."""
        return _measurement_row(i, self.n, self._index(TRAVEL_OFFSET))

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

    def sqrt_update(
        self,
        x: np.ndarray,
        s_in: np.ndarray,
        use_inv: bool,
        rho_hat: float,
        z: Measurement,
        range_m: float | None = None,
        track_offset_rad: float | None = None,
    ) -> tuple[tuple[np.ndarray, np.ndarray] | None, UpdateInfo]:
        """Square-root measurement update of the mean ``x`` (n,) and lower-triangular square root
        ``s_in`` (n, n) in the step's coordinate (w = 1/rho in row 0 when ``use_inv``), with
        z = [beta - psi, psi, V] (eq. 36); None = not measured. ``rho_hat`` (m) is the reported
        range estimate, for the range innovation in :class:`UpdateInfo`. Returns the new mean and
        square root (None when no row applies) and what was used.

        With the travel-offset state the rows are ``beta - psi + o`` (camera) and ``psi - o``
        (compass); ``track_offset_rad`` (optional) measures o itself (the autopilot's track
        against its body heading, :class:`~lqd_hil.observation.TravelOffsetTracker`), with
        standard deviation ``track_offset_sd_rad``; it is ignored without the offset state.

        The camera row is used only while the measured bearing is inside the half-view angle.
        ``range_m`` (optional) is a range measured from the pylon's apparent size; its row is
        ``rho`` with standard deviation ``range_relative_sd * rho_hat`` when the step runs on rho,
        and ``w`` with ``w_meas = 1 / range_m`` and standard deviation ``range_relative_sd * w_hat``
        when it runs on w = 1/rho. Both rows are linear in their coordinate, so the one QR update
        below serves all rows with no linearisation error (for the unscented filter too: the
        unscented transform of a linear map is exact); the inverse form is also the natural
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
        n = x.shape[0]
        hs_rows: list[np.ndarray] = []  # each applied row's H S (n,)
        sds: list[float] = []
        nus: list[float] = []
        camera_sd: float | None = None
        camera_gated = False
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
            row = self._row(i)
            nu = zf - float(row @ x)
            if _ANGLE_ROWS[i]:
                nu = wrap_angle(nu)
            nu_all.append(nu)
            hs = row @ s_in
            if i == 0:
                camera_sd = math.sqrt(float(hs @ hs) + float(self.measurement_sd[0]) ** 2)
                if abs(nu) > self.camera_gate_sd * camera_sd:
                    camera_gated = True
                    used.append(False)
                    continue
            hs_rows.append(hs)
            sds.append(float(self.measurement_sd[i]))
            nus.append(nu)
            used.append(True)
        track_used = track_gated = False
        i_off = self._index(TRAVEL_OFFSET)
        if track_offset_rad is not None and i_off is not None:
            c = float(track_offset_rad)
            if not math.isfinite(c):
                rejected += 1
            else:
                # gate: nu^2 > g^2 (P_oo + sd^2), P_oo = |row i_off of S|^2
                nu_o = wrap_angle(c - float(x[i_off]))
                var_nu = float(s_in[i_off] @ s_in[i_off]) + self.track_offset_sd_rad ** 2
                if nu_o * nu_o > self.track_gate_sd ** 2 * var_nu:
                    track_gated = True
                else:
                    hs_rows.append(s_in[i_off])  # the row is the unit vector on o
                    sds.append(self.track_offset_sd_rad)
                    nus.append(nu_o)
                    track_used = True
        range_used = range_gated = False
        range_nu: float | None = None
        if range_m is not None:
            r = float(range_m)
            if not (math.isfinite(r) and r > 0.0):
                rejected += 1
            else:
                range_nu = r - rho_hat
                if use_inv:
                    meas, mean = 1.0 / r, float(x[0])
                else:
                    meas, mean = r, max(float(x[0]), self.model.rho_floor_m)
                sd = self.range_relative_sd * mean
                nu = meas - float(x[0])
                if self._gated(r, x, s_in, use_inv):
                    range_gated = True
                else:
                    hs_rows.append(s_in[0])  # the row is the unit vector on the range state
                    sds.append(sd)
                    nus.append(nu)
                    range_used = True
        info = UpdateInfo((used[0], used[1], used[2]), rejected, tuple(nu_all),  # type: ignore[arg-type]
                          range_used, range_gated, range_nu, track_used, camera_sd, camera_gated,
                          track_gated)
        if not hs_rows:
            return None, info
        m_rows = len(hs_rows)
        size = m_rows + n
        pre_t = np.zeros((size, size))  # the pre-array transposed, as the QR takes it
        for j, (hs, sd) in enumerate(zip(hs_rows, sds, strict=True)):
            pre_t[j, j] = sd
            pre_t[m_rows:, j] = hs
        pre_t[m_rows:, m_rows:] = s_in.T
        post = tria_rows(pre_t, size)
        re_sqrt = post[:m_rows, :m_rows]
        k_bar = post[m_rows:, :m_rows]
        s_new = post[m_rows:, m_rows:]
        # x+ = x + K_bar Re^-1/2 nu, with Re^1/2 lower-triangular: forward substitution.
        x_new = x + k_bar @ forward_substitution(re_sqrt, nus)
        if not arrays_finite(x_new, s_new):
            raise EstimatorError("measurement update produced a non-finite state")
        return (x_new, s_new), info
