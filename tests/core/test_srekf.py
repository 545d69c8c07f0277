"""Square-root EKF: differential test against a plain EKF, invariants of S, bad measurements."""

import math

import numpy as np
import pytest

from lqd_hil.config import Config
from lqd_hil.estimation import inverse_range as inv
from lqd_hil.estimation.srekf import SquareRootEKF
from lqd_hil.model import H, wrap_angle

CFG = Config().replace(estimator={"parameterisation": "range"})
EKF = SquareRootEKF.from_config(CFG)
DT = 0.05


def _textbook_ekf_step(x, p, f, f_jac, q_diag, sd, z_rows, z_vals):
    """Textbook EKF with the filter's discretisation (RK4 mean, Phi to 2nd order, Q dt) and a
    Joseph-form update; ``f``/``f_jac`` are the dynamics and Jacobian of the parameterisation."""
    fdt = f_jac * DT
    phi = np.eye(4) + fdt + 0.5 * fdt @ fdt
    k1 = f(x)
    k2 = f(x + 0.5 * DT * k1)
    k3 = f(x + 0.5 * DT * k2)
    k4 = f(x + DT * k3)
    x = x + DT / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    p = phi @ p @ phi.T + np.diag(q_diag) * DT
    hm = H[z_rows]
    r = np.diag(sd[z_rows] ** 2)
    k = p @ hm.T @ np.linalg.inv(hm @ p @ hm.T + r)
    nu = np.asarray(z_vals) - hm @ x
    for j, i in enumerate(z_rows):
        if i < 2:
            nu[j] = wrap_angle(nu[j])
    x = x + k @ nu
    a = np.eye(4) - k @ hm
    p = a @ p @ a.T + k @ r @ k.T
    return x, p


def _plain_ekf_step(x, p, u, z_rows, z_vals):
    """The range parameterisation of eq. 34."""
    m = EKF.model
    return _textbook_ekf_step(x, p, lambda y: m.f(y, u), m.jac_x(x, u), EKF.process_noise,
                              EKF.measurement_sd, z_rows, z_vals)


def _swerving_inputs(n):
    t = np.arange(n) * DT
    return np.stack([0.2 * np.sin(0.8 * t), np.full(n, 0.3)], axis=1)


def test_square_root_filter_equals_plain_ekf_over_swerving_path():
    rng = np.random.default_rng(7)
    n = int(12.0 / DT)
    est = EKF.initial(np.array([5.0, 0.0, 0.0, 0.0]), np.array(CFG.estimator.initial_covariance))
    x_ref, p_ref = est.x.copy(), est.P.copy()
    truth = np.array([6.0, 0.0, 0.0, 0.0])
    worst = 0.0
    in_view_count = 0
    for k, u in enumerate(_swerving_inputs(n)):
        truth = truth + DT * EKF.model.f(truth, u)
        z_true = H @ truth
        in_view = abs(z_true[0]) < CFG.camera.half_view_rad - 0.02
        rows = [0, 1, 2] if (k % 3 and in_view) else [1, 2]  # camera every third sample missing
        in_view_count += 0 in rows
        zv = z_true[rows] + rng.normal(0, 0.01, len(rows))
        z = [None, None, None]
        for i, v in zip(rows, zv, strict=True):
            z[i] = float(v)
        est = EKF.predict(est, u, DT)
        est, info = EKF.update(est, tuple(z))
        assert info.used == tuple(i in rows for i in range(3))
        x_ref, p_ref = _plain_ekf_step(x_ref, p_ref, u, rows, zv)
        worst = max(worst, float(np.max(np.abs(est.P - p_ref)) / np.max(np.abs(p_ref))))
        assert np.allclose(est.x, x_ref, rtol=1e-8, atol=1e-10)
        s = est.S
        assert np.all(np.triu(s, 1) == 0.0), "S must stay lower-triangular"
        assert np.all(np.diag(s) > 0.0), "S must keep a positive diagonal"
    assert worst < 1e-8
    assert in_view_count > n // 2
    # The path swerved: range became observable and its variance fell far below P0's 2.25 m^2.
    assert est.P[0, 0] < 0.2


def test_camera_row_only_inside_half_view():
    est = EKF.initial(np.array([5.0, 0.0, 0.0, 0.3]), np.array(CFG.estimator.initial_covariance))
    outside = CFG.camera.half_view_rad + 0.01
    _, info = EKF.update(est, (outside, 0.0, 0.3))
    assert info.used == (False, True, True) and info.rejected == 0
    _, info = EKF.update(est, (0.01, 0.0, 0.3))
    assert info.used == (True, True, True)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_measurements_are_rejected_and_counted(bad):
    est = EKF.initial(np.array([5.0, 0.0, 0.0, 0.3]), np.array(CFG.estimator.initial_covariance))
    new, info = EKF.update(est, (bad, bad, 0.3))
    assert info.rejected == 2 and info.used == (False, False, True)
    assert np.all(np.isfinite(new.x)) and np.all(np.isfinite(new.S))


def test_heading_innovation_is_wrapped():
    x0 = np.array([5.0, math.pi - 0.01, math.pi - 0.01, 0.3])
    est = EKF.initial(x0, np.array(CFG.estimator.initial_covariance))
    new, info = EKF.update(est, (None, -math.pi + 0.01, None))
    assert info.innovation[1] == pytest.approx(0.02, abs=1e-12)
    assert abs(new.x[2] - x0[2]) < 0.03


def test_measured_yaw_rate_drives_heading():
    est = EKF.initial(np.array([5.0, 0.0, 0.0, 0.3]), np.array(CFG.estimator.initial_covariance))
    # Commanded steering says turn hard right; the measured rate says turn left at 0.1 rad/s.
    new = EKF.predict(est, np.array([0.28, 0.3]), DT, yaw_rate_dock_rad_s=0.1)
    assert new.x[2] == pytest.approx(0.1 * DT, rel=1e-12)


# --- inverse-range (modified polar) parameterisation ------------------------------------------

INV_CFG = Config().replace(estimator={"parameterisation": "inverse_range"})
INV = SquareRootEKF.from_config(INV_CFG)


def _plain_inverse_ekf_step(y, p, u, z_rows, z_vals):
    """The same textbook EKF on y = [1/rho, beta, psi, V]."""
    m = INV.model
    w_max = 1.0 / m.rho_floor_m

    def f(yy):
        return inv.f_inverse(yy, u, m.wheelbase_m, m.speed_time_constant_s)

    f_jac = inv.jac_inverse(y, u, m.wheelbase_m, m.speed_time_constant_s, w_max)
    q = inv.process_noise_inverse(INV.process_noise, float(y[0]), w_max)
    return _textbook_ekf_step(y, p, f, f_jac, q, INV.measurement_sd, z_rows, z_vals)


def test_inverse_range_conversion_is_exact_and_keeps_s_triangular():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(4, 4))
    s = np.linalg.cholesky(a @ a.T + 0.1 * np.eye(4))
    x = np.array([3.0, 0.1, -0.05, 0.3])
    y, s_y = inv.to_inverse(x, s)
    assert y[0] == pytest.approx(1.0 / 3.0)
    assert np.all(np.triu(s_y, 1) == 0.0) and np.all(np.diag(s_y) > 0.0)
    jac = np.diag([-1.0 / y[0] ** 2, 1.0, 1.0, 1.0])  # d x / d y
    assert np.allclose(jac @ (s_y @ s_y.T) @ jac.T, s @ s.T, rtol=1e-12, atol=1e-14)
    x2, s2 = inv.from_inverse(y, s_y)
    assert np.allclose(x2, x, rtol=1e-14) and np.allclose(s2, s, rtol=1e-13, atol=1e-15)


def test_inverse_range_filter_equals_plain_ekf_over_swerving_path():
    rng = np.random.default_rng(11)
    n = int(12.0 / DT)
    est = INV.initial(np.array([5.0, 0.0, 0.0, 0.0]), np.array(INV_CFG.estimator.initial_covariance))
    y_ref, p_ref = inv.to_inverse(est.x, est.S)
    p_ref = p_ref @ p_ref.T
    truth = np.array([6.0, 0.0, 0.0, 0.0])
    worst = 0.0
    for k, u in enumerate(_swerving_inputs(n)):
        truth = truth + DT * EKF.model.f(truth, u)
        z_true = H @ truth
        in_view = abs(z_true[0]) < CFG.camera.half_view_rad - 0.02
        rows = [0, 1, 2] if (k % 3 and in_view) else [1, 2]
        zv = z_true[rows] + rng.normal(0, 0.01, len(rows))
        z = [None, None, None]
        for i, v in zip(rows, zv, strict=True):
            z[i] = float(v)
        est = INV.predict(est, u, DT)
        est, _ = INV.update(est, tuple(z))
        y_ref, p_ref = _plain_inverse_ekf_step(y_ref, p_ref, u, rows, zv)
        jac = np.diag([-1.0 / y_ref[0] ** 2, 1.0, 1.0, 1.0])
        p_rho = jac @ p_ref @ jac.T
        worst = max(worst, float(np.max(np.abs(est.P - p_rho)) / np.max(np.abs(p_rho))))
        assert est.x[0] == pytest.approx(1.0 / y_ref[0], rel=1e-8)
        assert np.allclose(est.x[1:], y_ref[1:], rtol=1e-8, atol=1e-10)
        s = est.S
        assert np.all(np.triu(s, 1) == 0.0), "S must stay lower-triangular"
        assert np.all(np.diag(s) > 0.0), "S must keep a positive diagonal"
    assert worst < 1e-8
    assert est.P[0, 0] < 0.2


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_inverse_range_rejects_non_finite_measurements(bad):
    est = INV.initial(np.array([5.0, 0.0, 0.0, 0.3]), np.array(CFG.estimator.initial_covariance))
    new, info = INV.update(est, (bad, 0.0, bad))
    assert info.rejected == 2 and info.used == (False, True, False)
    assert np.all(np.isfinite(new.x)) and np.all(np.isfinite(new.S))


def test_hybrid_switches_to_inverse_range_only_when_close_and_certain():
    cfg = Config().replace(estimator={"parameterisation": "hybrid", "hybrid_switch_range_m": 2.0,
                                      "hybrid_max_relative_sd": 0.25})
    ekf = SquareRootEKF.from_config(cfg)
    u = np.array([0.1, 0.3])
    far = ekf.initial(np.array([3.0, 0.05, 0.0, 0.3]), np.array([0.04, 1e-3, 1e-4, 1e-4]))
    near_unsure = ekf.initial(np.array([1.5, 0.05, 0.0, 0.3]), np.array([0.25, 1e-3, 1e-4, 1e-4]))
    near_sure = ekf.initial(np.array([1.5, 0.05, 0.0, 0.3]), np.array([0.04, 1e-3, 1e-4, 1e-4]))
    for est, expect in ((far, EKF), (near_unsure, EKF), (near_sure, INV)):
        got = ekf.predict(est, u, DT)
        ref = expect.predict(est, u, DT)
        assert np.allclose(got.x, ref.x, rtol=1e-13) and np.allclose(got.S, ref.S, rtol=1e-13)
    # and the two parameterisations really differ at that point (the test can tell them apart)
    assert not np.allclose(EKF.predict(near_sure, u, DT).S, INV.predict(near_sure, u, DT).S, rtol=1e-6)
