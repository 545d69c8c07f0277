"""The square-root UKF: its Cholesky update/downdate, its unscented transform and its predict and
update against a dense textbook UKF (Wan & van der Merwe: sigma points from chol(P), covariance
sums, gain from P_xz P_zz^-1) on random seeded systems, against the EKF where f is linear, the
choice of filter by config and ``lqd-hil simulate --estimator``."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from lqd_hil.cli import main
from lqd_hil.config import Config, ConfigError, load_config
from lqd_hil.estimation import inverse_range as inv
from lqd_hil.estimation.estimate import Estimate
from lqd_hil.estimation.estimator import EstimatorError, Field, make_estimator
from lqd_hil.estimation.srekf import SquareRootEKF
from lqd_hil.estimation.srukf import SigmaWeights, SquareRootUKF, chol_update, sigma_points, unscented_sqrt
from lqd_hil.model import H, wrap_angle
from lqd_hil.observation import Observation
from lqd_hil.tick import DockingCore

TOL = 1e-9


def _spd_sqrt(rng: np.random.Generator, n: int, scale: float = 1.0) -> np.ndarray:
    a = rng.standard_normal((n, n)) * scale
    return np.linalg.cholesky(a @ a.T + 0.1 * scale * scale * np.eye(n))


# ---- Cholesky rank-one update / downdate --------------------------------------------------------
@pytest.mark.parametrize("n", [1, 2, 4, 6, 9])
def test_chol_update_and_downdate_match_a_refactorisation(n):
    rng = np.random.default_rng(100 + n)
    for _ in range(20):
        lo = _spd_sqrt(rng, n, float(rng.uniform(0.01, 10.0)))
        a = lo @ lo.T
        v = rng.standard_normal(n) * float(rng.uniform(0.1, 3.0))
        up = chol_update(lo, v, +1.0)
        assert np.allclose(up, np.linalg.cholesky(a + np.outer(v, v)), rtol=1e-10, atol=1e-12)
        # A downdate that keeps it positive definite: v = L c with |c| < 1.
        c = rng.standard_normal(n)
        c *= float(rng.uniform(0.1, 0.95)) / np.linalg.norm(c)
        vd = lo @ c
        down = chol_update(lo, vd, -1.0)
        assert np.allclose(down, np.linalg.cholesky(a - np.outer(vd, vd)), rtol=1e-8, atol=1e-12)
        assert np.allclose(np.triu(down, 1), 0.0) and np.all(np.diag(down) > 0.0)
        assert np.allclose(chol_update(up, v, -1.0), lo, rtol=1e-8, atol=1e-10)


def test_chol_downdate_that_loses_definiteness_raises():
    lo = np.diag([1.0, 2.0, 3.0])
    with pytest.raises(EstimatorError):
        chol_update(lo, np.array([0.0, 2.5, 0.0]), -1.0)
    assert np.allclose(chol_update(lo, np.array([0.0, 1.5, 0.0]), -1.0),
                       np.diag([1.0, math.sqrt(4.0 - 2.25), 3.0]))


# ---- the dense textbook UKF ----------------------------------------------------------------------
def dense_sigma(x: np.ndarray, p: np.ndarray, alpha: float, beta: float, kappa: float):
    """Sigma points (columns) and weights of the scaled unscented transform, from chol(P)."""
    n = x.shape[0]
    lam = alpha**2 * (n + kappa) - n
    root = np.linalg.cholesky((n + lam) * p)
    pts = np.column_stack([x] + [x + root[:, i] for i in range(n)] + [x - root[:, i] for i in range(n)])
    wm = np.full(2 * n + 1, 1.0 / (2.0 * (n + lam)))
    wc = wm.copy()
    wm[0] = lam / (n + lam)
    wc[0] = lam / (n + lam) + (1.0 - alpha**2 + beta)
    return pts, wm, wc


def dense_ut(pts: np.ndarray, wm: np.ndarray, wc: np.ndarray, noise: np.ndarray | None = None):
    mean = pts @ wm
    d = pts - mean[:, None]
    cov = sum(wc[i] * np.outer(d[:, i], d[:, i]) for i in range(pts.shape[1]))
    return mean, cov if noise is None else cov + noise


def dense_predict(x, p, step, q_dt, alpha, beta, kappa):
    pts, wm, wc = dense_sigma(x, p, alpha, beta, kappa)
    y = np.column_stack([step(pts[:, j]) for j in range(pts.shape[1])])
    return dense_ut(y, wm, wc, q_dt)


def dense_update(x, p, h_mat, r_mat, z, angle_rows, alpha, beta, kappa):
    """Wan & van der Merwe's measurement update with redrawn sigma points and h(x) = H x."""
    pts, wm, wc = dense_sigma(x, p, alpha, beta, kappa)
    zs = h_mat @ pts
    z_bar = zs @ wm
    dz = zs - z_bar[:, None]
    dx = pts - (pts @ wm)[:, None]
    pzz = sum(wc[i] * np.outer(dz[:, i], dz[:, i]) for i in range(pts.shape[1])) + r_mat
    pxz = sum(wc[i] * np.outer(dx[:, i], dz[:, i]) for i in range(pts.shape[1]))
    k = pxz @ np.linalg.inv(pzz)
    nu = z - z_bar
    for i, ang in enumerate(angle_rows):
        if ang:
            nu[i] = wrap_angle(float(nu[i]))
    return x + k @ nu, p - k @ pzz @ k.T


def rk4(fx: Field, x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    k1 = fx(x, u)
    k2 = fx(x + 0.5 * dt * k1, u)
    k3 = fx(x + 0.5 * dt * k2, u)
    k4 = fx(x + dt * k3, u)
    return x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


UT_PARAMS = [(1.0, 2.0, 0.0), (0.5, 2.0, 0.0), (1.0, 2.0, -1.0), (0.3, 2.0, 1.0)]


@pytest.mark.parametrize("alpha,beta,kappa", UT_PARAMS)
def test_unscented_sqrt_matches_the_dense_transform(alpha, beta, kappa):
    rng = np.random.default_rng(7)
    for n in (2, 4, 6):
        wts = SigmaWeights.make(n, alpha, beta, kappa)
        for _ in range(10):
            x = rng.standard_normal(n)
            s = _spd_sqrt(rng, n, 0.3)
            a = rng.standard_normal((n, n))

            def g(v, a=a):
                return np.sin(v) + 0.3 * (a @ v) ** 2

            pts, wm, wc = dense_sigma(x, s @ s.T, alpha, beta, kappa)
            gpts = np.column_stack([g(pts[:, j]) for j in range(pts.shape[1])])
            noise = np.diag(rng.uniform(0.01, 0.1, n))
            m_ref, p_ref = dense_ut(gpts, wm, wc, noise @ noise.T)
            m, s_out = unscented_sqrt(gpts, wts, noise)
            assert np.allclose(m, m_ref, rtol=0, atol=TOL)
            assert np.allclose(s_out @ s_out.T, p_ref, rtol=0, atol=TOL)
            assert np.allclose(np.triu(s_out, 1), 0.0) and np.all(np.diag(s_out) > 0.0)
    # Both signs of the zeroth weight are covered: the downdate and the update.
    assert SigmaWeights.make(6, 0.5, 2.0, 0.0).wc[0] < 0.0 < SigmaWeights.make(6, 1.0, 2.0, 0.0).wc[0]


# ---- the filter against the dense UKF on random docking systems ----------------------------------
def _random_filter(rng: np.random.Generator, param: str, aux: bool, alpha: float, beta: float,
                   kappa: float) -> SquareRootUKF:
    cfg = Config().replace(
        vehicle={"wheelbase_m": float(rng.uniform(0.2, 0.6)),
                 "speed_time_constant_s": float(rng.uniform(0.1, 0.5))},
        estimator={"kind": "srukf", "parameterisation": param, "travel_offset": aux, "gyro_bias": aux,
                   "process_noise": tuple(float(v) for v in rng.uniform(1e-6, 1e-3, 4)),
                   "measurement_noise": tuple(float(v) for v in rng.uniform([1e-4, 1e-6, 1e-5],
                                                                             [1e-2, 1e-4, 1e-3])),
                   "ukf_alpha": alpha, "ukf_beta": beta, "ukf_kappa": kappa})
    ukf = make_estimator(cfg)
    assert isinstance(ukf, SquareRootUKF)
    return ukf


def _random_estimate(rng: np.random.Generator, ukf: SquareRootUKF) -> Estimate:
    n = ukf.n
    x = np.concatenate(([rng.uniform(2.0, 8.0), rng.uniform(-0.15, 0.15), rng.uniform(-0.15, 0.15),
                         rng.uniform(0.05, 0.4)], rng.uniform(-0.03, 0.03, n - 4)))
    s = _spd_sqrt(rng, n, 0.02)
    s[0, 0] = float(rng.uniform(0.1, 0.4)) * x[0] / 2.45  # keep 1/rho's sigma points positive
    s[1:, 0] *= 0.2
    return Estimate.from_full(x, s, 0.0, True) if n > 4 else Estimate(x=x, S=s, t_s=0.0)


@pytest.mark.parametrize("param", ["range", "inverse_range"])
@pytest.mark.parametrize("aux", [False, True])
@pytest.mark.parametrize("alpha,beta,kappa", UT_PARAMS[:3])
def test_predict_and_update_match_the_dense_ukf(param, aux, alpha, beta, kappa):
    rng = np.random.default_rng([11, int(aux), int(param == "range"), int(alpha * 10), int(kappa) + 5])
    for trial in range(6):
        ukf = _random_filter(rng, param, aux, alpha, beta, kappa)
        est = _random_estimate(rng, ukf)
        x, s, use_inv = ukf.native(est)
        assert use_inv is (param == "inverse_range")
        p = s @ s.T
        u = np.array([rng.uniform(-0.25, 0.25), rng.uniform(0.0, 0.3)])
        dt = 0.05
        yaw = float(rng.uniform(-0.2, 0.2)) if trial % 2 else None
        speed = float(rng.uniform(0.1, 0.4)) if trial % 3 == 0 else None
        fx, _ = ukf.field(ukf.n, use_inv, yaw, speed)
        q = ukf.noise_density(x, use_inv, speed)
        m_ref, p_ref = dense_predict(x, p, lambda v, fx=fx, u=u: rk4(fx, v, u, 0.05), np.diag(q * dt),
                                     alpha, beta, kappa)
        pred = ukf.predict(est, u, dt, yaw, speed)
        xn, sn, _ = ukf.native(pred)
        assert np.allclose(xn, m_ref, rtol=0, atol=TOL)
        assert np.allclose(sn @ sn.T, p_ref, rtol=0, atol=TOL)
        assert pred.t_s == pytest.approx(dt)
        # The controller's S: lower-triangular with positive diagonal.
        _, s_rep = pred.full()
        assert np.allclose(np.triu(s_rep, 1), 0.0) and np.all(np.diag(s_rep) > 0.0)
        if use_inv:  # the reported rho is the sigma-point image of 1/w
            pts, wm, wc = dense_sigma(xn, sn @ sn.T, alpha, beta, kappa)
            pts[0] = 1.0 / np.maximum(pts[0], 1.0 / ukf.max_range_m)
            rep_m, rep_p = dense_ut(pts, wm, wc)
            y_rep, _ = pred.full()
            assert np.allclose(y_rep, rep_m, rtol=0, atol=TOL)
            assert np.allclose(s_rep @ s_rep.T, rep_p, rtol=0, atol=1e-8)
            assert y_rep[0] > 1.0 / xn[0]  # E[1/w] > 1/E[w]: not the first-order map
        # Update with the camera, compass and speed rows (and o's track row with aux states).
        z_true = H @ xn[:4]
        if aux:
            z_true[0] += xn[4]
            z_true[1] -= xn[4]
        sd = ukf.measurement_sd
        z = z_true + sd * rng.standard_normal(3)
        track = float(xn[4] + 0.01 * rng.standard_normal()) if aux else None
        upd, info = ukf.update(pred, (float(z[0]), float(z[1]), float(z[2])), None, track)
        assert info.used == (True, True, True) and info.track_used is aux
        rows = [np.zeros(ukf.n) for _ in range(3)]
        for i in range(3):
            rows[i][:4] = H[i]
            if aux:
                rows[i][4] = (1.0, -1.0, 0.0)[i]  # o enters the camera row as +o, the compass as -o
        r_diag = list(sd**2)
        z_all = list(z)
        angles = [True, True, False]
        if aux:
            rows.append(np.eye(ukf.n)[4])
            r_diag.append(ukf.track_offset_sd_rad**2)
            z_all.append(track)
            angles.append(True)
        mu_ref, pu_ref = dense_update(xn, sn @ sn.T, np.vstack(rows), np.diag(r_diag),
                                      np.array(z_all), angles, alpha, beta, kappa)
        xu, su, _ = ukf.native(upd)
        assert np.allclose(xu, mu_ref, rtol=0, atol=TOL)
        assert np.allclose(su @ su.T, pu_ref, rtol=0, atol=TOL)


# ---- against the EKF where f is linear ------------------------------------------------------------
_A = np.array([[0.0, 0.0, 0.0, -1.0], [0.0, 0.0, 0.3, 0.0], [0.0, 0.0, 0.0, 0.0],
               [0.0, 0.0, 0.0, 0.0]])  # A^2 = 0: the EKF's Phi = I + F dt + (F dt)^2/2 is exact


def _linear_field(self, n, use_inv, yaw, speed):
    c = np.zeros(n)
    c[:2] = [0.01, -0.02]

    def f(y, u):
        d = np.zeros(n)
        d[:4] = _A @ y[:4]
        return d + c + (0.1 * u[0] if n > 0 else 0.0)

    def jac(y, u):
        j = np.zeros((n, n))
        j[:4, :4] = _A
        return j

    return f, jac


def _linear_columns(self, n, use_inv, yaw, speed):
    f, _ = _linear_field(self, n, use_inv, yaw, speed)
    return lambda y, u: np.column_stack([f(y[:, j], u) for j in range(y.shape[1])])


class _LinearEKF(SquareRootEKF):
    __slots__ = ()
    field = _linear_field


class _LinearUKF(SquareRootUKF):
    __slots__ = ()
    field_columns = _linear_columns


@pytest.mark.parametrize("aux", [False, True])
def test_with_a_linear_model_the_ukf_is_the_ekf(aux):
    cfg = Config().replace(estimator={"parameterisation": "range", "travel_offset": aux,
                                      "gyro_bias": aux, "ukf_alpha": 0.5})
    base = SquareRootEKF.config_kwargs(cfg)
    ekf, ukf = _LinearEKF(**base), _LinearUKF(**base, alpha=0.5)
    assert ukf.weights().wc[0] < 0.0  # the downdate path
    rng = np.random.default_rng(5)
    e_ekf = e_ukf = ekf.initial(np.array([5.0, 0.05, -0.02, 0.2]),
                                np.asarray(cfg.estimator.initial_covariance))
    for k in range(40):
        u = np.array([0.1 * math.sin(k / 5.0), 0.3])
        e_ekf = ekf.predict(e_ekf, u, 0.05)
        e_ukf = ukf.predict(e_ukf, u, 0.05)
        z = (float(0.05 + 0.03 * rng.standard_normal()), float(0.01 * rng.standard_normal()), 0.2)
        e_ekf, _ = ekf.update(e_ekf, z if k % 3 else (None, z[1], z[2]))
        e_ukf, _ = ukf.update(e_ukf, z if k % 3 else (None, z[1], z[2]))
        y1, s1 = e_ekf.full()
        y2, s2 = e_ukf.full()
        assert np.allclose(y1, y2, rtol=0, atol=1e-10)
        assert np.allclose(s1, s2, rtol=0, atol=1e-10)


def test_on_the_docking_model_the_ukf_is_not_the_ekf():
    cfg = Config().replace(estimator={"parameterisation": "range"})
    ekf, ukf = SquareRootEKF.from_config(cfg), SquareRootUKF.from_config(cfg)
    e0 = ekf.initial(np.array([5.0, 0.2, -0.1, 0.3]), np.asarray(cfg.estimator.initial_covariance))
    u = np.array([0.1, 0.3])
    a, b = ekf.predict(e0, u, 0.5), ukf.predict(e0, u, 0.5)
    assert not np.allclose(a.S, b.S, rtol=0, atol=1e-9)


# ---- the choice by config and the command line ----------------------------------------------------
def test_estimator_kind_chooses_the_filter(tmp_path):
    assert Config().estimator.kind == "srekf"
    assert type(make_estimator(Config())) is SquareRootEKF
    toml = tmp_path / "ukf.toml"
    toml.write_text('[estimator]\nkind = "srukf"\nukf_alpha = 0.5\n')
    cfg = load_config(toml)
    ukf = make_estimator(cfg)
    assert type(ukf) is SquareRootUKF and ukf.alpha == 0.5
    with pytest.raises(ConfigError):
        Config().replace(estimator={"kind": "particle"})
    with pytest.raises(ConfigError):
        make_estimator(Config().replace(estimator={"kind": "srukf", "ukf_kappa": -6.0}))
    # The core runs the filter chosen, and it changes the estimate.
    x0 = np.array([5.0, 0.0, 0.0, 0.0])
    obs = [Observation(t_s=0.05 * k, bearing_rad=0.05, bearing_t_s=0.05 * k, heading_rad=0.0,
                       speed_m_s=0.2) for k in range(1, 6)]
    ests = []
    for kind in ("srekf", "srukf"):
        core = DockingCore(Config().replace(estimator={"kind": kind}), x0)
        assert type(core.estimator) is (SquareRootEKF if kind == "srekf" else SquareRootUKF)
        for o in obs:
            res = core.tick(o)
        # Both run on w = 1/rho by default and keep their own pair; the EKF's report is exactly
        # that pair's first-order image (the cap on sigma_rho does not act here), the UKF's is not.
        assert res.estimate.native is not None
        x_fo, s_fo = inv.from_inverse(*res.estimate.native)
        y_rep, s_rep = res.estimate.full()
        first_order = np.allclose(y_rep, x_fo, rtol=1e-12) and np.allclose(s_rep, s_fo, rtol=1e-12)
        assert first_order is (kind == "srekf")
        ests.append(res.estimate)
    assert abs(float(ests[0].x[0]) - float(ests[1].x[0])) > 1e-6


def test_hybrid_ukf_switches_coordinate_and_stays_triangular():
    cfg = Config().replace(estimator={"kind": "srukf", "parameterisation": "hybrid",
                                      "hybrid_switch_range_m": 4.0, "hybrid_max_relative_sd": 0.25,
                                      "initial_covariance": (0.36, 0.0076, 0.0003, 0.01)})
    ukf = make_estimator(cfg)
    assert isinstance(ukf, SquareRootUKF)
    est = ukf.initial(np.array([5.0, 0.0, 0.0, 0.3]), np.asarray(cfg.estimator.initial_covariance))
    seen = set()
    for _ in range(100):
        est = ukf.predict(est, np.array([0.0, 0.3]), 0.05, None, 0.3)
        est, _ = ukf.update(est, (0.0, 0.0, 0.3))
        seen.add(est.native is not None)
        _, s = est.full()
        assert np.allclose(np.triu(s, 1), 0.0) and np.all(np.diag(s) > 0.0)
    # It stays on w once there: the switch is decided on 1 / w_hat, not on the larger E[1/w].
    assert seen == {False, True} and est.native is not None and float(est.x[0]) < 4.0


def test_simulate_estimator_flag_runs_the_ukf_and_docks(capsys):
    argv = ["simulate", "--runs", "2", "--seed", "3", "--workers", "1", "--json"]
    assert main([*argv, "--estimator", "srukf"]) == 0
    ukf = json.loads(capsys.readouterr().out)
    assert main([*argv, "--estimator", "srekf"]) == 0
    ekf = json.loads(capsys.readouterr().out)
    assert ukf["docked_rate"] == 1.0 and ukf["runs_aborted"] == 0
    assert ukf["range_estimate_error_m_at_s"] != ekf["range_estimate_error_m_at_s"]


@pytest.mark.parametrize("use_inv", [False, True])
@pytest.mark.parametrize("aux", [False, True])
def test_column_field_is_the_scalar_field(use_inv, aux):
    ukf = make_estimator(Config().replace(estimator={"kind": "srukf", "travel_offset": aux,
                                                     "gyro_bias": aux}))
    assert isinstance(ukf, SquareRootUKF)
    rng = np.random.default_rng(3)
    n = ukf.n
    floor = ukf.model.rho_floor_m
    y = rng.uniform(-0.5, 0.5, (n, 9))
    y[0] = rng.uniform(floor, 8.0, 9) if not use_inv else rng.uniform(0.0, 1.0 / floor, 9)
    u = np.array([0.2, 0.25])
    for yaw in (None, 0.1):
        for speed in (None, 0.3):
            fx, _ = ukf.field(n, use_inv, yaw, speed)
            cols = ukf.field_columns(n, use_inv, yaw, speed)
            ref = np.column_stack([fx(y[:, j], u) for j in range(y.shape[1])])
            assert np.allclose(cols(y, u), ref, rtol=1e-13, atol=1e-13)
            # Inside the range floor the sigma points move as at the floor.
            inside = y.copy()
            inside[0] = 0.5 * floor if not use_inv else 10.0 / floor
            at_floor = y.copy()
            at_floor[0] = floor if not use_inv else 1.0 / floor
            a, b = cols(inside, u), cols(at_floor, u)
            assert np.allclose(a[1:], b[1:], rtol=1e-13, atol=1e-13)
            assert np.allclose(a[0], b[0], rtol=1e-13, atol=1e-13) or not use_inv


def test_bench_takes_the_estimator(capsys):
    assert main(["bench", "--runs", "1", "--estimator", "srukf", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["estimator"] == "srukf" and report["figures"]["lqd"]["steps"] > 0


def test_a_ukf_run_replays_bit_exactly(tmp_path, capsys):
    from lqd_hil.sim.closed_loop import Scenario, run_once

    log = tmp_path / "ukf.mcap"
    cfg = Config().replace(estimator={"kind": "srukf"})
    run_once(cfg, Scenario.named("fig8"), 2, 0, horizon_s=4.0, log_path=log)
    capsys.readouterr()
    assert main(["replay", str(log), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["bit_exact"] and rep["max_abs_diff_u"] == 0.0 and rep["phases_identical"]
    ekf = tmp_path / "ekf.toml"
    ekf.write_text('[estimator]\nkind = "srekf"\n')
    assert main(["replay", str(log), "--config", str(ekf), "--json"]) == 0
    rep2 = json.loads(capsys.readouterr().out)
    assert rep2["same_config"] is False and rep2["max_abs_diff_u"] > 0.0


@pytest.mark.parametrize("aux", [False, True])
@pytest.mark.parametrize("alpha", [0.5, 0.1])
def test_range_transform_is_the_sigma_point_transform(aux, alpha):
    """The O(n^2) transform to rho (three distinct sigma points in w) against the square-root
    transform of all 2n + 1 sigma points, near the range bound too (sigma points beyond it map to
    it). With the default alpha the factor below rho always takes a rank-one update (k^2 <= 1
    when Wc_0 + (2n - 2) W >= 0); alpha = 0.1 makes that weight and the mean weight of the
    centre negative."""
    rng = np.random.default_rng([17, int(aux)])
    ukf = make_estimator(Config().replace(estimator={"kind": "srukf", "travel_offset": aux,
                                                     "gyro_bias": aux, "ukf_alpha": alpha}))
    assert isinstance(ukf, SquareRootUKF)
    wts = ukf.weights()
    w_min = 1.0 / ukf.max_range_m
    kinds = set()
    for rho in (0.5, 2.0, 5.0, 10.0, 14.0, 15.0):  # a bounded mean: at most max_range_m
        for rel in (0.05, 0.3, 0.8, 1.5):
            n = ukf.n
            s = _spd_sqrt(rng, n, 0.05)
            s[0, 1:] = 0.0
            x = np.concatenate(([1.0 / rho], rng.uniform(-0.1, 0.1, n - 1)))
            s[0, 0] = rel * x[0]
            y, s_y = ukf.range_transform(x, s)
            pts = sigma_points(x, s, wts.gamma)
            pts[0] = 1.0 / np.maximum(pts[0], w_min)
            y_ref, s_ref = unscented_sqrt(pts, wts)
            assert np.allclose(y, y_ref, rtol=1e-12, atol=1e-12)
            assert np.allclose(s_y @ s_y.T, s_ref @ s_ref.T, rtol=1e-9, atol=1e-12)
            assert np.allclose(np.triu(s_y, 1), 0.0) and np.all(np.diag(s_y) > 0.0)
            k = s_y[1, 0] / s[1, 0]
            kinds.add(k * k > 1.0)
            if alpha == 0.5:  # alpha^2 (n + kappa) >= 1: the mean is a convex combination
                assert y[0] <= ukf.max_range_m + 1e-9
    if alpha == 0.5:
        assert kinds == {False}
