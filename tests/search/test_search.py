"""Search controllers: known optima on a linear-quadratic problem, exact gradient, prediction = EKF."""

from __future__ import annotations

import numpy as np
import pytest

from lqd_hil.config import Config
from lqd_hil.estimation.estimate import Estimate
from lqd_hil.estimation.srekf import SquareRootEKF
from lqd_hil.model import H
from lqd_hil.search.exhaustive import ExhaustiveParams, ExhaustiveSearchController
from lqd_hil.search.lookahead import LookAheadController, LookAheadParams
from lqd_hil.search.optimize import complex_step_gradient, gradient_descent, grid_refine
from lqd_hil.search.predict import BatchPredictor

# A discrete linear-quadratic problem: x+ = A x + B u, J = sum_{k<N} (x'Qx + u'Ru) + x_N'Q x_N.
A = np.array([[1.0, 0.2], [-0.1, 0.95]])
B = np.array([[0.3, 0.0], [0.1, 0.4]])
Q = np.diag([2.0, 1.0])
R = np.diag([1.0, 0.5])
X0 = np.array([1.5, -1.0])


def lq_cost(plans: np.ndarray) -> np.ndarray:
    """Batched LQ cost of plans (B, N, 2) from X0 (complex-step safe: no abs/conj)."""
    x = np.broadcast_to(X0.astype(plans.dtype), (plans.shape[0], 2)).copy()
    j = np.zeros(plans.shape[0], dtype=plans.dtype)
    for k in range(plans.shape[1]):
        u = plans[:, k]
        j = j + np.einsum("bi,ij,bj->b", x, Q, x) + np.einsum("bi,ij,bj->b", u, R, u)
        x = x @ A.T + u @ B.T
    return j + np.einsum("bi,ij,bj->b", x, Q, x)


def lqr_sequence(n: int) -> tuple[np.ndarray, float]:
    """The optimum by the finite-horizon Riccati recursion (the LQR solution): controls and cost."""
    p = Q.copy()
    gains = []
    for _ in range(n):
        k = np.linalg.solve(R + B.T @ p @ B, B.T @ p @ A)
        p = Q + A.T @ p @ (A - B @ k)
        gains.append(k)
    gains.reverse()
    x = X0.copy()
    us = []
    for k in gains:
        u = -k @ x
        us.append(u)
        x = A @ x + B @ u
    return np.array(us), float(X0 @ p @ X0)


def test_lqr_sequence_is_the_quadratic_minimum() -> None:
    u_star, j_star = lqr_sequence(4)
    assert lq_cost(u_star[None])[0] == pytest.approx(j_star, rel=1e-12)
    _, g = complex_step_gradient(lq_cost, u_star)
    assert np.abs(g).max() < 1e-10


def test_gradient_descent_finds_the_lqr_optimum() -> None:
    u_star, j_star = lqr_sequence(4)
    res = gradient_descent(lq_cost, np.zeros((4, 2)), np.full(2, -5.0), np.full(2, 5.0),
                           max_iter=500, rtol=1e-15)
    np.testing.assert_allclose(res.plan, u_star, atol=1e-5)
    assert res.cost == pytest.approx(j_star, rel=1e-9)


def test_gradient_descent_respects_an_active_box() -> None:
    # With u <= 0.1 on every input the optimum is the box-constrained one: a projected-gradient fixed point.
    res = gradient_descent(lq_cost, np.zeros((3, 2)), np.full(2, -0.1), np.full(2, 0.1),
                           max_iter=500, rtol=1e-15)
    assert np.all(np.abs(res.plan) <= 0.1 + 1e-15)
    assert res.grad_norm < 1e-6
    assert res.cost > lqr_sequence(3)[1]


def test_grid_refine_finds_the_lqr_optimum() -> None:
    u_star, j_star = lqr_sequence(3)
    grids = [np.array([-2.0, 0.0, 2.0]), np.array([-2.0, 0.0, 2.0])]
    res = grid_refine(lq_cost, 3, grids, np.full(2, -2.0), np.full(2, 2.0), levels=16, max_rounds=50)
    assert res.evaluations >= 9**3  # the full product grid was searched
    np.testing.assert_allclose(res.plan, u_star, atol=2e-3)
    assert res.cost == pytest.approx(j_star, rel=1e-5)


def test_look_ahead_gradient_matches_finite_differences() -> None:
    cfg = Config()
    la = LookAheadController(cfg, LookAheadParams(steps=3, interval_s=0.25))
    x0 = np.array([3.0, 0.12, 0.05, 0.25])
    s0 = np.linalg.cholesky(np.diag([0.8, 0.004, 0.0003, 0.005]) + 1e-4)
    p0 = s0 @ s0.T
    plan = np.array([[0.1, 0.25], [-0.05, 0.2], [0.15, 0.3]])

    def cost(u: np.ndarray) -> np.ndarray:
        return la.cost(x0, p0, u)

    j, g = complex_step_gradient(cost, plan)
    fd = np.zeros_like(plan)
    for idx in np.ndindex(plan.shape):
        h = 1e-6
        up, dn = plan.copy(), plan.copy()
        up[idx] += h
        dn[idx] -= h
        fd[idx] = (cost(up[None])[0].real - cost(dn[None])[0].real) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())
    assert np.abs(g).min() > 0.0  # every input matters: the check is not vacuous
    assert j == pytest.approx(float(cost(plan[None])[0].real), rel=1e-14)


def test_prediction_is_the_estimators_own_propagation() -> None:
    """With the expected measurements (zero innovation) the square-root EKF ends where the batch
    predictor does: same mean, same covariance. The predictor models the filter on the range
    (the paper's parameterisation); the default inverse-range filter differs from it only to
    second order (relative 2.4e-8 in the mean along this path). It models the paper's four
    states: the filter's auxiliary states (travel offset, gyro bias) are off here."""
    cfg = Config().replace(estimator={"parameterisation": "range", "travel_offset": False,
                                      "gyro_bias": False})
    ekf = SquareRootEKF.from_config(cfg)
    pred = BatchPredictor.from_config(cfg)
    est = ekf.initial(np.array([4.0, 0.1, -0.1, 0.2]), np.asarray(cfg.estimator.initial_covariance))
    x, p = est.x[None].copy(), est.P[None].copy()
    rng = np.random.default_rng(3)
    for k in range(60):
        u = np.array([0.2 * np.sin(0.2 * k), 0.25 + 0.05 * rng.standard_normal()])
        est = ekf.predict(est, u, cfg.controller.dt_s)
        z = H @ est.x
        est, info = ekf.update(est, (float(z[0]), float(z[1]), float(z[2])))
        x, p = pred.step(x, p, u[None])
        assert info.used[0] == bool(abs(x[0, 1] - x[0, 2]) < cfg.camera.half_view_rad)
    np.testing.assert_allclose(x[0], est.x, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(p[0], est.P, rtol=1e-8, atol=1e-12)


def test_exhaustive_flies_its_plan_then_guidance() -> None:
    cfg = Config().replace(docking={"max_duration_s": 6.0})
    ex = ExhaustiveSearchController(cfg, ExhaustiveParams(section_s=0.25, sections=2, levels=1))
    s0 = np.diag(np.sqrt(cfg.estimator.initial_covariance))
    first = ex.step(Estimate(np.array([2.0, 0.0, 0.0, 0.0]), s0, 0.0))
    assert ex.result is not None and ex.result.evaluations >= 6**2
    np.testing.assert_allclose(first.u, ex.result.plan[0])
    assert first.status == "search"
    second = ex.step(Estimate(np.array([1.9, 0.01, 0.0, 0.2]), s0, 0.30))
    np.testing.assert_allclose(second.u, ex.result.plan[1])
    late = np.array([1.5, 0.1, 0.0, 0.25])
    after = ex.step(Estimate(late, s0, 0.55))
    np.testing.assert_allclose(after.u, ex.guidance(late[None])[0])
    assert after.u[0] < 0.0  # target to the left (beta - psi > 0): PN turns left, i.e. delta < 0


def test_params_are_validated() -> None:
    with pytest.raises(ValueError, match="steps"):
        LookAheadParams(steps=0)
    with pytest.raises(ValueError, match="multiple"):
        LookAheadController(Config(), LookAheadParams(steps=1, interval_s=0.07))
    with pytest.raises(ValueError, match="delta_grid"):
        ExhaustiveParams(delta_grid=(2.0,))
