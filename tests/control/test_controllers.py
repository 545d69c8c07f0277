"""LQD (eqs. 31-33) and CE controllers: law, desired state, symmetry, lambda_ss, fallbacks, PN
feedforward, saturation, validation and bit-exact replay."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from control_paths import swerve_states
from hypothesis import given, settings
from hypothesis import strategies as st

from lqd_hil.config import Config
from lqd_hil.control import controllers
from lqd_hil.control.augmented import AugmentedSystem, augmented_weight
from lqd_hil.control.care import CareError
from lqd_hil.control.controllers import (
    CeController,
    ControlInputError,
    LqdController,
    make_controller,
)
from lqd_hil.estimation.estimate import Estimate, lam_from_sqrt
from lqd_hil.model import H

# lambda_ss from the filter ARE (the paper's eq. 33; the default is "zero") so that its tests
# exercise it; the tests that do not look at lambda_ss are indifferent to it.
CFG = Config().replace(controller={"lambda_ss": "filter_are"})
S0 = np.linalg.cholesky(CFG.estimator.P0)
S_CORR = np.linalg.cholesky(CFG.estimator.P0 + 1e-3 * np.ones((4, 4)))  # with correlations
MIRROR = np.diag([1.0, -1.0, -1.0, 1.0])  # beta -> -beta, psi -> -psi


def _est(x, s=S0, cam=True, t=0.0):
    return Estimate(np.asarray(x, dtype=float), s, t, cam)


def _no_pn(kind="lqd", **kw):
    return make_controller(CFG.replace(controller={"kind": kind, "pn_feedforward": False, **kw}))


def test_make_controller_kinds_and_shapes():
    lqd, ce = make_controller(CFG), make_controller(CFG.replace(controller={"kind": "ce"}))
    assert isinstance(lqd, LqdController) and isinstance(ce, CeController)
    o, oc = lqd.step(_est([5.0, 0.05, 0.02, 0.2])), ce.step(_est([5.0, 0.05, 0.02, 0.2]))
    assert o.u.shape == (2,) and o.K.shape == (2, 14) and o.lam_ss is not None and o.lam_ss.shape == (10,)
    assert oc.u.shape == (2,) and oc.K.shape == (2, 4) and oc.lam_ss is None
    assert not o.u.flags.writeable and not o.K.flags.writeable


def test_lqd_law_eq33_with_desired_state():
    """u = -K_x (x_hat - x_des) - K_lambda (lambda - lambda_ss), x_des = [0, psi_f, psi_f, 0]."""
    psi_f = math.radians(20.0)
    c = _no_pn(final_heading_deg=20.0)
    x = np.array([3.0, psi_f + 0.04, psi_f - 0.03, 0.25])
    s = np.linalg.cholesky(CFG.estimator.P0 * 0.3)
    o = c.step(_est(x, s))
    dev = x - np.array([0.0, psi_f, psi_f, 0.0])
    expected = -o.K[:, :4] @ dev - o.K[:, 4:] @ (lam_from_sqrt(s) - o.lam_ss)
    assert np.allclose(o.u_unsat, expected, rtol=1e-12, atol=1e-15)
    assert o.lam_ss_source == "filter_are" and o.status == "scipy"


def test_angles_are_wrapped_against_the_final_heading():
    x = np.array([3.0, 0.04, -0.03, 0.25])
    a = _no_pn().step(_est(x))
    b = _no_pn().step(_est(x + np.array([0.0, 2 * math.pi, -2 * math.pi, 0.0])))
    assert np.allclose(a.u_unsat, b.u_unsat, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("kind", ["lqd", "ce"])
def test_mirror_symmetry_of_the_command(kind):
    """Mirroring the scene about the dock axis mirrors the steering and keeps the speed: a sign
    error anywhere in the chain (SDC, Jacobians, x_des, PN) breaks this."""
    x = np.array([1.2, 0.07, 0.03, 0.22])
    s = np.linalg.cholesky(CFG.estimator.P0 * 0.2 + 1e-4)
    a = make_controller(CFG.replace(controller={"kind": kind})).step(_est(x, s))
    b = make_controller(CFG.replace(controller={"kind": kind})).step(_est(MIRROR @ x, MIRROR @ s @ MIRROR))
    assert a.feedforward_rad != 0.0  # below pn_range_m: the PN term is part of what is mirrored
    assert b.u[0] == pytest.approx(-a.u[0], rel=1e-9, abs=1e-14)
    assert b.u[1] == pytest.approx(a.u[1], rel=1e-9, abs=1e-14)


def test_steering_turns_towards_the_centreline():
    # below the centreline (beta > 0) heading along the axis: beta grows unless psi turns CCW,
    # and psi_dot = -(V/l_a) tan(delta): the command must be delta < 0
    for kind in ("lqd", "ce"):
        assert _no_pn(kind).step(_est([4.0, 0.1, 0.0, 0.3])).u[0] < 0.0


def test_no_probing_exactly_on_the_centreline():
    """docs/paper.md pitfall 4: by symmetry K_lambda's steering row vanishes on the centreline; probing
    appears as soon as the symmetry is broken."""
    on = _no_pn().step(_est([5.0, 0.0, 0.0, 0.0]))
    off = _no_pn().step(_est([5.0, 0.05, 0.0, 0.3], np.linalg.cholesky(CFG.estimator.P0 * 0.5)))
    # steering gain on s11 (the range spread): zero by symmetry on the centreline
    assert abs(on.K[0, 4]) < 1e-10 and np.abs(on.K[0, 4:]).max() < 1e-5
    assert on.u[0] == pytest.approx(0.0, abs=1e-9)
    assert abs(off.K[0, 4]) > 1e-6 and abs(off.K[0, 4]) > 1e4 * abs(on.K[0, 4])


def test_lambda_ss_is_the_filter_are_and_falls_back_where_it_does_not_exist():
    c = _no_pn()
    first = c.step(_est([5.0, 0.0, 0.0, 0.3]))  # centreline: range undetectable
    assert first.lam_ss_source == "zero" and not first.lam_ss.any() and first.lam_ss_fallbacks == 1
    x = np.array([3.0, 0.1, 0.02, 0.3])
    off = c.step(_est(x))
    assert off.lam_ss_source == "filter_are"
    # lambda_ss is the Cholesky factor of the steady state of eq. 23 at the linearisation point
    aug = AugmentedSystem.from_config(CFG)
    s_ss = np.zeros((4, 4))
    s_ss[np.tril_indices(4)] = off.lam_ss
    p = s_ss @ s_ss.T
    f_jac = aug.model.jac_x(x, np.zeros(2))
    res = f_jac @ p + p @ f_jac.T + aug.process_noise - p @ aug.information(True) @ p
    assert np.abs(res).max() <= 1e-9 * np.abs(p @ aug.information(True) @ p).max()
    back = c.step(_est([3.0, 0.0, 0.0, 0.3]))
    assert back.lam_ss_source == "held" and np.array_equal(back.lam_ss, off.lam_ss)
    blind = c.step(_est(x, cam=False))  # without the camera beta is undetectable
    assert blind.lam_ss_source == "held" and blind.lam_ss_fallbacks == 3
    zero = _no_pn(lambda_ss="zero").step(_est(x))
    assert zero.lam_ss_source == "zero" and not zero.lam_ss.any()


def test_care_failure_holds_the_last_gain_then_stops(monkeypatch):
    c = _no_pn()
    good = c.step(_est([4.0, 0.05, 0.0, 0.3]))

    def fail(*_a, **_k):
        raise CareError("residual", "injected")

    monkeypatch.setattr(controllers, "solve_care", fail)
    held = c.step(_est([4.0, 0.06, 0.0, 0.3]))
    assert held.status == "held" and held.solver_failures == 1
    assert np.array_equal(held.K, good.K)
    c.reset()
    stop = c.step(_est([4.0, 0.06, 0.0, 0.3]))
    assert stop.status == "stop" and stop.solver_failures == 1
    assert np.array_equal(stop.u, [0.0, 0.0]) and not stop.K.any() and math.isnan(stop.residual)


def test_frozen_holds_the_gain_and_drops_k_lambda():
    c = make_controller(CFG)
    solved = c.step(_est([0.6, 0.05, 0.01, 0.3], S0 * 0.3))
    x = np.array([0.4, 0.08, 0.02, 0.2])
    frozen = c.step(_est(x, S0 * 0.2), frozen=True)
    assert frozen.status == "frozen" and np.array_equal(frozen.K, solved.K)
    dev = x  # psi_f = 0
    assert np.allclose(frozen.u_unsat, -solved.K[:, :4] @ dev + [frozen.feedforward_rad, 0.0],
                       rtol=1e-12, atol=1e-15)
    fresh = make_controller(CFG).step(_est(x), frozen=True)  # no gain yet: solved once
    assert fresh.status in ("newton", "scipy")


def test_pn_feedforward():
    l_a, n = CFG.vehicle.wheelbase_m, CFG.controller.pn_gain
    c = make_controller(CFG)
    near = c.step(_est([1.0, 0.1, -0.05, 0.3]))
    assert near.feedforward_rad == pytest.approx(math.atan(-l_a * n * math.sin(0.15) / 1.0), rel=1e-12)
    very_near = c.step(_est([0.1, 0.1, -0.05, 0.3]))  # rho floored at 0.3 m
    assert very_near.feedforward_rad == pytest.approx(math.atan(-l_a * n * math.sin(0.15) / 0.3), rel=1e-12)
    assert c.step(_est([2.0, 0.1, -0.05, 0.3])).feedforward_rad == 0.0  # above pn_range_m
    assert _no_pn().step(_est([1.0, 0.1, -0.05, 0.3])).feedforward_rad == 0.0


@settings(max_examples=40, deadline=None)
@given(st.floats(0.05, 8.0), st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(0.0, 0.4),
       st.floats(0.05, 2.0), st.sampled_from(["lqd", "ce"]))
def test_commands_are_saturated(rho, beta, psi, v, scale, kind):
    o = make_controller(CFG.replace(controller={"kind": kind})).step(
        _est([rho, beta, psi, v], np.linalg.cholesky(CFG.estimator.P0 * scale)))
    assert abs(o.u[0]) <= CFG.vehicle.max_steer_rad and 0.0 <= o.u[1] <= CFG.vehicle.design_speed_m_s
    assert o.saturated == bool(not np.array_equal(o.u, o.u_unsat))
    assert o.status in ("newton", "scipy") and o.max_real_eig < 0.0


def test_ce_gain_is_the_lqr_of_the_sdc_model():
    x = np.array([3.0, 0.1, 0.02, 0.25])
    o = _no_pn("ce").step(_est(x))
    a, b = AugmentedSystem.from_config(CFG).model.sdc(np.array([3.0, 0.1, 0.02, 0.3]), 0.5, 0.3)
    a = a - CFG.controller.care_shift * np.eye(4)
    q, r = np.diag(CFG.controller.state_weight), np.diag(CFG.controller.control_weight)
    k = np.linalg.solve(r, b.T @ scipy.linalg.solve_continuous_are(a, b, q, r))
    assert np.allclose(o.K, k, rtol=1e-8, atol=1e-12)
    assert np.allclose(o.u_unsat, -k @ x, rtol=1e-8, atol=1e-12)


def test_lqd_gain_solves_eq31_for_the_augmented_model():
    x = np.array([3.0, 0.1, 0.02, 0.25])
    s = np.linalg.cholesky(CFG.estimator.P0 * 0.4)
    o = _no_pn().step(_est(x, s))
    a, b = AugmentedSystem.from_config(CFG).linear_model(np.array([3.0, 0.1, 0.02, 0.3]), s, np.zeros(2),
                                                         True, 0.5, 0.3)
    a -= CFG.controller.care_shift * np.eye(14)
    q, r = augmented_weight(np.diag(CFG.controller.state_weight)), np.diag(CFG.controller.control_weight)
    k = np.linalg.solve(r, b.T @ scipy.linalg.solve_continuous_are(a, b, q, r))
    assert np.abs(o.K - k).max() <= 1e-6 * np.abs(k).max()


@pytest.mark.parametrize(
    ("x", "s", "match"),
    [
        ([np.nan, 0.0, 0.0, 0.0], S0, "not finite"),
        ([5.0, 0.0, np.inf, 0.0], S0, "not finite"),
        ([5.0, 0.0, 0.0], S0, "x \\(4,\\)"),
        ([5.0, 0.0, 0.0, 0.0], S_CORR.T, "lower-triangular"),
        ([5.0, 0.0, 0.0, 0.0], -S0, "positive diagonal"),
    ],
)
def test_bad_estimates_are_rejected(x, s, match):
    with pytest.raises(ControlInputError, match=match):
        make_controller(CFG).step(Estimate(np.asarray(x), s, 0.0))


def _run(ctrl, estimates):
    return [ctrl.step(e, frozen=(i % 50 == 49)) for i, e in enumerate(estimates)]


@pytest.mark.parametrize("kind", ["lqd", "ce"])
def test_replay_is_bit_exact(kind):
    estimates = [_est(x, s, cam=abs(x[1] - x[2]) < 0.5, t=0.05 * i)
                 for i, (x, s) in enumerate(swerve_states(CFG, 200))]
    cfg = CFG.replace(controller={"kind": kind})
    a = _run(make_controller(cfg), estimates)
    ctrl = make_controller(cfg)
    _run(ctrl, estimates[:37])
    ctrl.reset()
    b = _run(ctrl, estimates)
    for oa, ob in zip(a, b, strict=True):
        assert oa.u.tobytes() == ob.u.tobytes() and oa.K.tobytes() == ob.K.tobytes()
        assert oa.status == ob.status and oa.solver_failures == ob.solver_failures
    assert {o.status for o in a} >= {"newton", "frozen"}


def test_measurement_matrix_used_for_lambda_ss_is_eq36():
    assert np.array_equal(H, [[0, 1, -1, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
