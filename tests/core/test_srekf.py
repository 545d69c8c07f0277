"""Square-root EKF: differential test against a plain EKF, invariants of S, bad measurements."""

import math

import numpy as np
import pytest

from lqd_hil.config import Config
from lqd_hil.estimation import inverse_range as inv
from lqd_hil.estimation.srekf import SquareRootEKF
from lqd_hil.model import H, wrap_angle
from lqd_hil.observation import Observation

# The paper's four-state filter (no auxiliary states; those are tested in test_srekf_aux.py).
PAPER = {"travel_offset": False, "gyro_bias": False}
CFG = Config().replace(estimator={"parameterisation": "range", **PAPER})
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

INV_CFG = Config().replace(estimator={"parameterisation": "inverse_range", **PAPER})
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
    cfg = Config().replace(estimator={"parameterisation": "hybrid", **PAPER, "hybrid_switch_range_m": 2.0,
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


# --- the size-based range row (estimator.size_range, docs/size_range.md) --------------------

REL_SD = 0.15


def _correlated_estimate(ekf, seed, p0=CFG.estimator.initial_covariance):
    """An estimate with a full (correlated) square root, as after some swerving."""
    rng = np.random.default_rng(seed)
    est = ekf.initial(np.array([4.0, 0.1, 0.05, 0.3]), np.array(p0))
    for u in _swerving_inputs(40):
        est = ekf.predict(est, u, DT)
        z = H @ est.x + rng.normal(0, 0.01, 3)
        est, _ = ekf.update(est, (float(z[0]), float(z[1]), float(z[2])))
    assert abs(est.P[0, 1]) > 1e-6  # really correlated, so the cross terms are exercised
    return est


def _dense_update(y, p, rows, z_vals, sd, range_meas, range_sd):
    """Textbook (Joseph-form) EKF update with the camera/compass/speed rows plus the range row
    e0 on the first coordinate (rho, or w = 1/rho)."""
    hm = np.vstack([H[rows], [1.0, 0.0, 0.0, 0.0]])
    r = np.diag(np.concatenate([sd[rows] ** 2, [range_sd**2]]))
    k = p @ hm.T @ np.linalg.inv(hm @ p @ hm.T + r)
    nu = np.concatenate([np.asarray(z_vals) - H[rows] @ y, [range_meas - y[0]]])
    a = np.eye(4) - k @ hm
    return y + k @ nu, a @ p @ a.T + k @ r @ k.T


@pytest.mark.parametrize("inverse", [False, True], ids=["range", "inverse_range"])
def test_range_row_equals_dense_ekf_update(inverse):
    ekf = INV if inverse else EKF
    assert ekf.range_relative_sd == REL_SD
    est = _correlated_estimate(ekf, 5)
    z = (0.02, 0.01, 0.31)
    rho_meas = est.x[0] * 1.2
    new, info = ekf.update(est, z, range_m=rho_meas)
    assert info.range_used and not info.range_gated and info.used == (True, True, True)
    assert info.range_innovation_m == pytest.approx(rho_meas - est.x[0], rel=1e-14)
    if inverse:
        y, s_y = inv.to_inverse(est.x, est.S)
        y_ref, p_ref = _dense_update(y, s_y @ s_y.T, [0, 1, 2], z, ekf.measurement_sd,
                                     1.0 / rho_meas, REL_SD * y[0])
        jac = np.diag([-1.0 / y_ref[0] ** 2, 1.0, 1.0, 1.0])
        x_ref, p_ref = np.concatenate([[1.0 / y_ref[0]], y_ref[1:]]), jac @ p_ref @ jac.T
    else:
        x_ref, p_ref = _dense_update(est.x, est.P, [0, 1, 2], z, ekf.measurement_sd,
                                     rho_meas, REL_SD * est.x[0])
    assert np.allclose(new.x, x_ref, rtol=1e-10, atol=1e-12)
    assert np.max(np.abs(new.P - p_ref)) < 1e-10 * np.max(np.abs(p_ref))
    s = new.S
    assert np.all(np.triu(s, 1) == 0.0) and np.all(np.diag(s) > 0.0)
    # The range row adds information: sigma_rho falls below the camera-only update's.
    cam_only, _ = ekf.update(est, z)
    assert new.P[0, 0] < 0.9 * cam_only.P[0, 0]
    # ... and pulls the estimate from the camera-only one towards the measured range.
    assert abs(new.x[0] - rho_meas) < abs(cam_only.x[0] - rho_meas) - 0.05


@pytest.mark.parametrize("inverse", [False, True], ids=["range", "inverse_range"])
def test_range_row_with_huge_sd_changes_nothing(inverse):
    import dataclasses

    ekf = dataclasses.replace(INV if inverse else EKF, range_relative_sd=1e7)
    est = _correlated_estimate(ekf, 6)
    z = (0.02, 0.01, 0.31)
    with_r, info = ekf.update(est, z, range_m=2.0 * est.x[0])
    without, _ = ekf.update(est, z)
    assert info.range_used
    assert np.allclose(with_r.x, without.x, rtol=1e-9, atol=1e-12)
    assert np.allclose(with_r.S, without.S, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("inverse", [False, True], ids=["range", "inverse_range"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 0.0, -2.0])
def test_bad_range_measurement_is_rejected_and_counted(inverse, bad):
    ekf = INV if inverse else EKF
    est = _correlated_estimate(ekf, 7)
    new, info = ekf.update(est, (None, None, None), range_m=bad)
    assert info.rejected == 1 and not info.range_used and info.range_innovation_m is None
    assert np.array_equal(new.x, est.x) and np.array_equal(new.S, est.S)


@pytest.mark.parametrize("inverse", [False, True], ids=["range", "inverse_range"])
def test_range_innovation_gate(inverse):
    import dataclasses

    ekf = INV if inverse else EKF
    assert ekf.range_gate_sd == 4.0  # the config default
    # With the wide prior (2.25 m^2 at 5 m, before any range information) a reading 40 % short
    # passes: the gate must not lock a true short range out for the run.
    prior = ekf.initial(np.array([5.0, 0.0, 0.0, 0.3]), np.array(CFG.estimator.initial_covariance))
    assert ekf.update(prior, (None, None, None), range_m=3.0)[1].range_used
    est = _correlated_estimate(ekf, 8)
    rho = float(est.x[0])
    log_sd = math.sqrt(est.P[0, 0] / rho**2 + REL_SD**2)  # innovation sd in ln(rho)
    for k_sd, gated in ((3.5, False), (-3.5, False), (4.5, True), (-4.5, True)):
        reading = rho * math.exp(k_sd * log_sd)
        new, info = ekf.update(est, (None, None, None), range_m=reading)
        assert info.range_gated is gated and info.range_used is not gated and info.rejected == 0
        if gated:
            assert np.array_equal(new.x, est.x) and np.array_equal(new.S, est.S)
    # the same far-off reading is used with the gate off
    ungated = dataclasses.replace(ekf, range_gate_sd=math.inf)
    _, info_off = ungated.update(est, (None, None, None), range_m=rho * math.exp(4.5 * log_sd))
    assert info_off.range_used and not info_off.range_gated


def test_range_row_from_config_and_ignored_by_the_core_when_off():
    from lqd_hil.tick import DockingCore

    on = Config().replace(estimator={"size_range": True, "size_range_relative_sd": 0.1,
                                     "size_range_gate_sd": 0.0})
    ekf = SquareRootEKF.from_config(on)
    assert ekf.range_relative_sd == 0.1 and ekf.range_gate_sd == math.inf
    x0 = np.array([5.0, 0.0, 0.0, 0.0])
    z = (0.0, 0.0, 0.0)
    off_a, off_b, core_on = DockingCore(Config(), x0), DockingCore(Config(), x0), DockingCore(on, x0)
    ra = off_a.tick(Observation.from_z(0.0, z))
    rb = off_b.tick(Observation.from_z(0.0, z, range_m=3.0))
    assert np.array_equal(ra.estimate.x, rb.estimate.x) and not rb.update.range_used
    rc = core_on.tick(Observation.from_z(0.0, z, range_m=3.0))
    assert rc.update.range_used and core_on.range_used == 1
    assert rc.estimate.x[0] < 4.5  # pulled from the 5 m prior towards the measured 3 m


@pytest.mark.parametrize("camera_in_zone", [True, False])
def test_range_row_follows_the_camera_row_in_the_stopping_zone(camera_in_zone):
    from lqd_hil.docking import Phase
    from lqd_hil.tick import DockingCore

    cfg = Config().replace(estimator={"size_range": True}, docking={"camera_in_zone": camera_in_zone})
    core = DockingCore(cfg, np.array([0.45, 0.0, 0.0, 0.1]))
    core.tick(Observation.from_z(0.0, (0.0, 0.0, 0.1)))
    assert core.phase == Phase.STOPPING_ZONE
    res = core.tick(Observation.from_z(0.05, (0.0, 0.0, 0.1), range_m=0.44))
    assert res.update.range_used is camera_in_zone and res.update.used[0] is camera_in_zone


@pytest.mark.parametrize("ekf", [EKF, INV], ids=["range", "inverse_range"])
def test_measured_speed_moves_range_and_bearing_not_the_speed_model(ekf):
    """With the autopilot's measured speed the kinematics move like odometry; the speed state keeps
    eq. 34's response to V_c (the controller's model)."""
    x0 = np.array([3.0, 0.1, 0.05, 0.30])
    est = ekf.initial(x0, np.asarray(CFG.estimator.initial_covariance), 0.0)
    u = np.array([0.05, 0.30])
    slow = ekf.predict(est, u, DT, speed_m_s=0.20)
    model = ekf.predict(est, u, DT)
    same = ekf.predict(est, u, DT, speed_m_s=0.30)  # measured = state: no change
    np.testing.assert_allclose(same.x, model.x, rtol=1e-12, atol=1e-15)
    # range closes at the measured 0.2 m/s (cos of a 0.05 rad line-of-sight angle), not 0.3
    assert est.x[0] - slow.x[0] == pytest.approx(0.20 * DT * math.cos(0.05), rel=1e-3)
    assert est.x[0] - model.x[0] == pytest.approx(0.30 * DT * math.cos(0.05), rel=1e-3)
    # the heading rate -V tan(delta) / l and the speed state follow the model
    assert slow.x[3] == pytest.approx(model.x[3], rel=1e-12)
    assert slow.x[2] - est.x[2] == pytest.approx(-0.20 / CFG.vehicle.wheelbase_m * math.tan(0.05) * DT,
                                                 rel=1e-3)
    for s in (slow.S, same.S):
        assert np.allclose(s, np.tril(s)) and np.all(np.diag(s) > 0)
    # the speed state's uncertainty no longer spreads into range through the kinematics
    p_slow, p_model = slow.S @ slow.S.T, model.S @ model.S.T
    assert abs(p_slow[0, 3]) < abs(p_model[0, 3])


def test_tria_is_numpys_qr_bit_for_bit():
    """``tria`` calls numpy's QR kernel without its wrapper: the factor must be exactly the one
    from ``numpy.linalg.qr(a.T, mode="r")`` (columns flipped to a positive diagonal), for the
    shapes the filters use, C or Fortran ordered, with a column that makes R's diagonal zero."""
    from lqd_hil.estimation.estimator import tria

    rng = np.random.default_rng(5)
    for trial in range(300):
        n = int(rng.integers(1, 10))
        a = rng.normal(size=(n, int(rng.integers(n, 2 * n + 8)))) * rng.uniform(1e-4, 1e3, (n, 1))
        if trial % 7 == 0:
            a[0] = 0.0
        if trial % 2:
            a = np.asfortranarray(a)
        r = np.linalg.qr(a.T, mode="r")[:n, :n].T
        signs = np.sign(np.diag(r))
        signs[signs == 0.0] = 1.0
        got = tria(a)
        assert np.array_equal(got, r * signs)
        assert np.all(np.diag(got) >= 0.0) and np.array_equal(np.triu(got, 1), np.zeros((n, n)))


def test_tria_rows_is_tria_of_the_transpose_and_works_in_place():
    """The filters build their pre-arrays already transposed: ``tria_rows(b, n)`` is exactly
    ``tria(b.T)``, for every shape the filters use."""
    from lqd_hil.estimation.estimator import tria, tria_rows

    rng = np.random.default_rng(11)
    for _ in range(200):
        n = int(rng.integers(1, 10))
        b = rng.normal(size=(int(rng.integers(n, 2 * n + 8)), n)) * rng.uniform(1e-4, 1e3, (1, n))
        want = tria(b.T)
        got = tria_rows(b.copy(), n)  # it overwrites its argument
        assert np.array_equal(got, want)
        assert np.all(np.diag(got) >= 0.0) and np.allclose(got @ got.T, b.T @ b, rtol=1e-10, atol=0.0)


def test_forward_substitution_solves_lower_triangular_systems():
    """The update's ``Re^-1/2 nu`` by forward substitution against LAPACK's triangular solve,
    on lower-triangular factors whose diagonal spans eight decades, and its residual of rounding
    size."""
    from scipy.linalg import solve_triangular

    from lqd_hil.estimation.estimator import forward_substitution

    rng = np.random.default_rng(12)
    for _ in range(300):
        m = int(rng.integers(1, 7))
        lo = np.tril(rng.normal(size=(m, m)))
        lo[np.diag_indices(m)] = rng.uniform(0.5, 2.0, m) * 10.0 ** rng.uniform(-4, 4, m)
        b = rng.normal(size=m)
        got = forward_substitution(lo, b.tolist())
        want = solve_triangular(lo, b, lower=True)
        assert got.shape == (m,)
        assert np.allclose(got, want, rtol=1e-9, atol=1e-12 * np.abs(want).max())
        # backward stable: the residual is rounding-sized against |L| |v|
        assert np.all(np.abs(lo @ got - b) <= 1e-13 * (np.abs(lo) @ np.abs(got)) + 1e-300)
    # a wrong orientation (the upper triangle used) cannot pass
    lo = np.array([[2.0, 0.0], [1.0, 4.0]])
    assert np.array_equal(forward_substitution(lo, [2.0, 5.0]), np.array([1.0, 1.0]))
