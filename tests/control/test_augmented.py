"""Augmented system xi = [x; lambda] (eqs. 17-28): weights, eq. 27 with the corrected operator,
exact Jacobians, and S S^T against the Riccati equation 23 along a swerving path."""

from __future__ import annotations

import numpy as np
import pytest
from control_paths import swerve_steering
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from lqd_hil.config import Config
from lqd_hil.control.augmented import (
    AugmentedSystem,
    augmented_weight,
    phi_lower,
    uncertainty_weight,
)
from lqd_hil.estimation.estimate import lam_from_sqrt, sqrt_from_lam

CFG = Config()
AUG = AugmentedSystem.from_config(CFG)

states = st.tuples(
    st.floats(0.6, 8.0), st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(0.05, 0.4)
).map(np.array)
inputs = st.tuples(st.floats(-0.28, 0.28), st.floats(0.0, 0.3)).map(np.array)


@st.composite
def square_roots(draw: st.DrawFn) -> np.ndarray:
    """Lower-triangular S with positive diagonal: sd from P0-like to converged, random correlation."""
    sd = np.array([draw(st.floats(0.02, 1.5)), draw(st.floats(3e-3, 0.1)),
                   draw(st.floats(3e-3, 0.03)), draw(st.floats(3e-3, 0.1))])
    seed = draw(st.integers(0, 2**32 - 1))
    g = np.random.default_rng(seed).normal(size=(4, 4))
    corr = np.linalg.cholesky(g @ g.T + 4.0 * np.eye(4))
    corr /= np.linalg.norm(corr, axis=1)[:, None]  # unit rows: a correlation factor
    return sd[:, None] * corr


def _central(fun, z: np.ndarray, rel_step: float, floor: float) -> np.ndarray:
    """Central differences with one Richardson step (truncation O(h^4)), h_i = rel_step max(|z_i|, floor)."""
    cols = []
    for i in range(z.size):
        h = rel_step * max(abs(z[i]), floor)
        e = np.zeros_like(z)
        e[i] = h
        d1 = (fun(z + e) - fun(z - e)) / (2.0 * h)
        d2 = (fun(z + e / 2) - fun(z - e / 2)) / h
        cols.append((4.0 * d2 - d1) / 3.0)
    return np.stack(cols, axis=-1)


def _rel_err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def test_uncertainty_weight_is_eq19_for_table1():
    w_c = uncertainty_weight(np.diag(CFG.controller.state_weight))
    assert np.array_equal(w_c, np.diag([9.0, 1, 1, 1, 1, 1, 1, 1, 1, 1]))
    q_a = augmented_weight(np.diag(CFG.controller.state_weight))
    assert q_a.shape == (14, 14)
    assert np.array_equal(q_a[:4, :4], np.diag(CFG.controller.state_weight))
    assert np.array_equal(q_a[4:, 4:], w_c) and not q_a[:4, 4:].any()


@settings(max_examples=50, deadline=None)
@given(square_roots(), st.integers(0, 2**32 - 1))
def test_uncertainty_weight_reproduces_trace_eq12(s, seed):
    g = np.random.default_rng(seed).normal(size=(4, 4))
    q_c = g @ g.T  # also non-diagonal Q_c
    lam = lam_from_sqrt(s)
    assert lam @ uncertainty_weight(q_c) @ lam == pytest.approx(np.trace(q_c @ s @ s.T), rel=1e-12)


def test_uncertainty_weight_rejects_bad_shape():
    with pytest.raises(ValueError, match="symmetric"):
        uncertainty_weight(np.ones((3, 3)))


@settings(max_examples=100, deadline=None)
@given(states, square_roots(), inputs, st.booleans())
def test_s_dot_is_lower_triangular_and_solves_riccati(x, s, u, cam):
    s_dot = AUG.s_dot(x, s, u, cam)
    m = AUG.m_matrix(x, s, u, cam)
    p = s @ s.T
    f_jac = AUG.model.jac_x(x, u)
    riccati = f_jac @ p + p @ f_jac.T + AUG.process_noise - p @ AUG.information(cam) @ p
    assert np.allclose(m, m.T, rtol=0, atol=1e-9 * np.abs(m).max())
    assert not np.triu(s_dot, 1).any()
    scale = np.abs(riccati).max() + np.abs(p @ AUG.information(cam) @ p).max()
    assert np.abs(s_dot @ s.T + s @ s_dot.T - riccati).max() <= 1e-12 * scale


def test_printed_upper_operator_breaks_triangularity():
    """docs/paper.md: eq. 27 as printed (strict UPPER part + half diagonal) keeps S S^T on the Riccati
    solution but S_dot gets upper entries, so S stops being triangular and lambda (eq. 17, lower
    entries only) no longer represents P. The corrected lower operator keeps S triangular."""
    x = np.array([4.0, 0.15, 0.05, 0.3])
    s = np.linalg.cholesky(CFG.estimator.P0 + 1e-3 * np.ones((4, 4)))
    u = np.array([0.1, 0.3])
    m = AUG.m_matrix(x, s, u)
    printed = s @ (np.triu(m, 1) + 0.5 * np.diag(np.diag(m)))
    corrected = s @ phi_lower(m)
    # both satisfy the covariance equation ...
    assert np.allclose(printed @ s.T + s @ printed.T, corrected @ s.T + s @ corrected.T, rtol=1e-12,
                       atol=1e-12 * np.abs(m).max())
    # ... but only the corrected one is lower-triangular
    assert not np.triu(corrected, 1).any()
    assert np.abs(np.triu(printed, 1)).max() > 1e-3 * np.abs(printed).max()

    # integrated for 1 s, the printed operator's S grows large upper entries
    def rhs(_t, y):
        sm = y.reshape(4, 4)
        mm = AUG.m_matrix(x, sm, u)
        return (sm @ (np.triu(mm, 1) + 0.5 * np.diag(np.diag(mm)))).ravel()

    sol = solve_ivp(rhs, (0.0, 1.0), s.ravel(), method="Radau", rtol=1e-8, atol=1e-12)
    s_end = sol.y[:, -1].reshape(4, 4)
    assert np.abs(np.triu(s_end, 1)).max() > 0.05 * np.abs(np.diag(s_end)).max()


@settings(max_examples=100, deadline=None)
@given(states, square_roots(), inputs, st.booleans())
def test_g_jacobians_match_central_differences(x, s, u, cam):
    lam = lam_from_sqrt(s)
    dg_dx, dg_dlam, dg_du = AUG.g_jacobians(x, s, u, cam)
    assert dg_dx.shape == (10, 4) and dg_dlam.shape == (10, 10) and dg_du.shape == (10, 2)
    num_lam = _central(lambda v: AUG.g(x, v, u, cam), lam, 1e-3, 1e-3)
    num_x = _central(lambda y: AUG.g(y, lam, u, cam), x, 1e-3, 0.1)
    num_u = _central(lambda w: AUG.g(x, lam, w, cam), u, 1e-3, 0.1)
    assert _rel_err(dg_dlam, num_lam) <= 1e-6
    assert _rel_err(dg_dx, num_x) <= 1e-6
    assert _rel_err(dg_du, num_u) <= 1e-6


def test_linear_model_structure_and_clamping():
    x = np.array([0.2, 0.1, 0.05, 0.0])  # inside the clamp: rho < 0.5 m, V = 0
    s = np.linalg.cholesky(CFG.estimator.P0)
    a, b = AUG.linear_model(x, s, np.zeros(2), True, 0.5, 0.3)
    x_lin = np.array([0.5, 0.1, 0.05, 0.3])
    a_x, b_x = AUG.model.sdc(x_lin, 0.5, 0.3)
    dg_dx, dg_dlam, dg_du = AUG.g_jacobians(x_lin, s, np.zeros(2), True)
    assert a.shape == (14, 14) and b.shape == (14, 2)
    assert np.array_equal(a[:4, :4], a_x) and np.array_equal(b[:4], b_x)
    assert not a[:4, 4:].any()  # f does not depend on lambda
    assert np.array_equal(a[4:, :4], dg_dx) and np.array_equal(a[4:, 4:], dg_dlam)
    assert np.array_equal(b[4:], dg_du)


def test_eta_stacks_f_and_g():
    x = np.array([3.0, 0.1, -0.05, 0.25])
    s = np.linalg.cholesky(CFG.estimator.P0)
    u = np.array([0.05, 0.3])
    xi = np.concatenate([x, lam_from_sqrt(s)])
    eta = AUG.eta(xi, u)
    assert eta.shape == (14,)
    assert np.array_equal(eta[:4], AUG.model.f(x, u))
    assert np.array_equal(sqrt_from_lam(eta[4:]), AUG.s_dot(x, s, u))


def test_square_root_propagation_reproduces_riccati_eq23_over_a_swerve():
    """Integrating S_dot = g (eq. 27, corrected) reproduces P of eq. 23 over a 12 s swerving path,
    R_c = R_e dt (stiff), to a relative 1e-8; S stays lower-triangular with a positive diagonal."""
    model = AUG.model
    path = solve_ivp(lambda t, x: model.f(x, swerve_steering(t)), (0.0, 12.0),
                     np.array([5.0, 0.0, 0.0, 0.3]), method="DOP853", rtol=1e-12, atol=1e-12,
                     dense_output=True)
    t_eval = np.linspace(0.0, 12.0, 25)
    xs = path.sol(t_eval)
    assert np.all(np.abs(xs[1] - xs[2]) < CFG.camera.half_view_rad)  # camera in view throughout
    assert xs[0].min() > 1.0 and np.ptp(xs[2]) > 0.15  # a real swerve, away from the dock

    def lam_rhs(t, lam):
        return AUG.g(path.sol(t), lam, swerve_steering(t))

    def lam_jac(t, lam):
        return AUG.g_jacobians(path.sol(t), sqrt_from_lam(lam), swerve_steering(t))[1]

    def p_rhs(t, pv):
        x, u = path.sol(t), swerve_steering(t)
        p = pv.reshape(4, 4)
        f_jac = model.jac_x(x, u)
        return (f_jac @ p + p @ f_jac.T + AUG.process_noise - p @ AUG.information(True) @ p).ravel()

    p0 = CFG.estimator.P0
    tol = {"rtol": 1e-12, "atol": 1e-15}
    sol_s = solve_ivp(lam_rhs, (0.0, 12.0), lam_from_sqrt(np.linalg.cholesky(p0)), method="Radau",
                      jac=lam_jac, t_eval=t_eval, **tol)
    sol_p = solve_ivp(p_rhs, (0.0, 12.0), p0.ravel(), method="Radau", t_eval=t_eval, **tol)
    assert sol_s.success and sol_p.success
    worst = 0.0
    for k in range(t_eval.size):
        s = sqrt_from_lam(sol_s.y[:, k])
        p = sol_p.y[:, k].reshape(4, 4)
        assert np.all(np.diag(s) > 0.0)
        sd = np.sqrt(np.diag(p))
        worst = max(worst, float(np.max(np.abs(s @ s.T - p) / np.outer(sd, sd))))
    print(f"worst relative |S S^T - P| {worst:.2e}")
    assert worst <= 1e-8
    # the covariance actually moved: range variance fell by the swerve
    assert sol_p.y[0, -1] < 0.5 * p0[0, 0]
