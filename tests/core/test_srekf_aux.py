"""The filter's auxiliary states (travel offset o, gyro bias b): cross-checked against a dense
textbook EKF on the augmented model, their invariants, and what they buy in closed loop."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from lqd_hil.config import Config
from lqd_hil.estimation.srekf import GYRO_BIAS, MEASURED_SPEED_WALK, TRAVEL_OFFSET, SquareRootEKF
from lqd_hil.model import wrap_angle
from lqd_hil.sim.closed_loop import Scenario, run_once
from lqd_hil.sim.world import Imperfections

DT = 0.05
CFG = Config().replace(estimator={"parameterisation": "range"})
EKF = SquareRootEKF.from_config(CFG)


def test_default_filter_runs_both_auxiliary_states():
    assert EKF.aux == (TRAVEL_OFFSET, GYRO_BIAS)
    est = EKF.initial(np.array([5.0, 0.0, 0.0, 0.0]), np.asarray(CFG.estimator.initial_covariance))
    assert est.n == 6 and np.allclose(est.aux_sd(), [math.radians(3.0), math.radians(0.5)])
    off = SquareRootEKF.from_config(Config().replace(estimator={"travel_offset": False,
                                                                "gyro_bias": False}))
    assert off.aux == ()


def _dense_step(y, p, u, r_meas, v_meas, rows, z, sd):
    """Textbook EKF on [rho, beta, psi, V, o, b] with the filter's discretisation and the
    measured yaw rate r and speed v as inputs; ``rows`` (list of 6-vectors) and ``z`` the
    measurements (angle innovations wrapped)."""
    m = EKF.model
    q = np.concatenate((EKF.process_noise, EKF.aux_noise))
    q[3] = max(q[3], MEASURED_SPEED_WALK)  # with a measured speed the speed state is a random walk

    def f(yy):
        rho, beta, psi, _, _, b = yy
        e = beta - psi
        return np.array([-v_meas * math.cos(e), v_meas / rho * math.sin(e), r_meas - b,
                         0.0, 0.0, 0.0])

    rho, beta, psi = y[0], y[1], y[2]
    e = beta - psi
    rf = max(rho, m.rho_floor_m)
    s, c = math.sin(e), math.cos(e)
    fj = np.zeros((6, 6))
    fj[0, 1], fj[0, 2] = v_meas * s, -v_meas * s
    fj[1, 0], fj[1, 1], fj[1, 2] = -v_meas * s / rf**2, v_meas * c / rf, -v_meas * c / rf
    fj[2, 5] = -1.0
    fdt = fj * DT
    phi = np.eye(6) + fdt + 0.5 * fdt @ fdt
    k1 = f(y)
    k2 = f(y + 0.5 * DT * k1)
    k3 = f(y + 0.5 * DT * k2)
    k4 = f(y + DT * k3)
    y = y + DT / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    p = phi @ p @ phi.T + np.diag(q) * DT
    hm = np.vstack(rows)
    r = np.diag(np.asarray(sd) ** 2)
    k = p @ hm.T @ np.linalg.inv(hm @ p @ hm.T + r)
    nu = np.array([wrap_angle(zi - float(row @ y)) for zi, row in zip(z, rows, strict=True)])
    y = y + k @ nu
    a = np.eye(6) - k @ hm
    return y, a @ p @ a.T + k @ r @ k.T


def test_square_root_filter_with_offset_and_bias_equals_a_dense_ekf():
    rng = np.random.default_rng(11)
    est = EKF.initial(np.array([5.0, 0.0, 0.0, 0.3]), np.asarray(CFG.estimator.initial_covariance))
    y_ref, p_ref = est.full()
    p_ref = p_ref @ p_ref.T
    sd = EKF.measurement_sd
    cam = np.array([0, 1, -1, 0, 1, 0.0])
    compass = np.array([0, 0, 1, 0, -1, 0.0])
    speed = np.array([0, 0, 0, 1, 0, 0.0])
    track = np.array([0, 0, 0, 0, 1, 0.0])
    worst = 0.0
    for k in range(240):
        t = k * DT
        u = np.array([0.2 * math.sin(0.8 * t), 0.3])
        r_meas = 0.15 * math.sin(0.8 * t) + 0.003
        v_meas = 0.3 + 0.01 * rng.standard_normal()
        z = (0.01 * rng.standard_normal() + 0.05 * math.sin(0.5 * t),
             0.02 * math.sin(0.8 * t), v_meas)
        use_track = k % 4 == 0
        trk = 0.03 + 0.01 * rng.standard_normal() if use_track else None
        est = EKF.predict(est, u, DT, r_meas, v_meas)
        est, info = EKF.update(est, z, None, trk)
        assert info.track_used is use_track
        rows, zs, sds = [cam, compass, speed], list(z), [sd[0], sd[1], sd[2]]
        if use_track:
            rows.append(track)
            zs.append(trk)
            sds.append(EKF.track_offset_sd_rad)
        y_ref, p_ref = _dense_step(y_ref, p_ref, u, r_meas, v_meas, rows, zs, sds)
        y, s = est.full()
        assert np.allclose(y, y_ref, rtol=1e-8, atol=1e-10)
        worst = max(worst, float(np.max(np.abs(s @ s.T - p_ref)) / np.max(np.abs(p_ref))))
        assert np.all(np.triu(s, 1) == 0.0) and np.all(np.diag(s) > 0.0)
        # the controller's block is the square root of the marginal covariance of [rho, beta, psi, V]
        assert np.allclose(est.P, (s @ s.T)[:4, :4], rtol=1e-12, atol=1e-15)
    assert worst < 1e-8


def test_gyro_bias_is_learned_against_the_compass_and_the_heading_does_not_drift():
    bias = math.radians(0.3)
    rng = np.random.default_rng(5)
    sd_compass = math.radians(0.1)
    for gyro_state in (True, False):
        cfg = CFG.replace(estimator={"gyro_bias": gyro_state, "travel_offset": False})
        ekf = SquareRootEKF.from_config(cfg)
        est = ekf.initial(np.array([5.0, 0.0, 0.0, 0.0]), np.asarray(cfg.estimator.initial_covariance))
        errs = []
        for _ in range(int(20.0 / DT)):
            est = ekf.predict(est, np.zeros(2), DT, bias, 0.0)  # standing still, gyro reads its bias
            est, _ = ekf.update(est, (None, sd_compass * rng.standard_normal(), 0.0))
            errs.append(est.x[2])
        lag = math.degrees(float(np.mean(errs[-200:])))  # the heading's mean error over the last 10 s
        if gyro_state:
            assert math.degrees(est.aux[0]) == pytest.approx(0.3, abs=0.03)
            assert abs(lag) < 0.01
        else:
            assert lag > 0.03  # the heading runs ahead of the compass by bias x filter time constant


def _crab_runs(estimator: dict[str, object], n: int = 8) -> tuple[int, float]:
    imp = Imperfections(crab_rad=math.radians(2.0), gyro_bias_rad_s=math.radians(0.5))
    sc = dataclasses.replace(Scenario.named("range-offset"), imperfections=imp)
    cfg = Config().replace(estimator=estimator)
    res = [run_once(cfg, sc, 5, i)[0] for i in range(n)]
    return sum(r.docked for r in res), float(np.mean([r.range_error_at[2] for r in res]))


def test_offset_and_bias_states_make_a_crabbing_rover_dock():
    """Travel 2 deg off the camera axis and a 0.5 deg/s gyro bias, LQD from 5 m for a true 6 m
    (seeded, 8 runs each). Measured: 8/8 docked with the states (range error at 10 s 0.46 m
    mean), 0/8 without (1.28 m)."""
    docked_on, err_on = _crab_runs({})
    docked_off, err_off = _crab_runs({"travel_offset": False, "gyro_bias": False})
    assert docked_on >= 7 and docked_off <= 2
    assert err_on < 0.6 < 1.0 < err_off


@pytest.mark.parametrize("kind", ["srekf", "srukf"])
def test_track_offset_beyond_its_gate_is_dropped_and_counted(kind):
    """The track row's gate: nu^2 > g^2 (P_oo + sd^2). With o's prior of 3 deg and the row's
    2 deg, the predicted innovation's sd is sqrt(13) = 3.61 deg, so at 4 sd the gate is at 14.4
    deg: 14 deg is applied, 15 deg is dropped (estimate unchanged, ``track_gated``); with the
    gate off (0) 15 deg is applied."""
    from lqd_hil.estimation.estimator import make_estimator

    def update(offset_deg, gate):
        cfg = CFG.replace(estimator={"kind": kind, "track_gate_sd": gate})
        f = make_estimator(cfg)
        est = f.initial(np.array([5.0, 0.0, 0.0, 0.3]), np.asarray(cfg.estimator.initial_covariance))
        return est, f.update(est, (None, None, None), None, math.radians(offset_deg))

    i = 4 + EKF.aux.index(TRAVEL_OFFSET)
    est, (new, info) = update(14.0, 4.0)
    assert info.track_used and not info.track_gated
    assert math.degrees(new.full()[0][i]) == pytest.approx(14.0 * 9 / 13, abs=0.05)
    est, (new, info) = update(15.0, 4.0)
    assert info.track_gated and not info.track_used
    assert np.array_equal(new.full()[0], est.full()[0])
    _, (new, info) = update(15.0, 0.0)
    assert info.track_used and not info.track_gated
    assert math.degrees(new.full()[0][i]) == pytest.approx(15.0 * 9 / 13, abs=0.05)
