"""CARE solver (eq. 31): textbook closed form, scipy cross-checks, residual and stability, fallbacks."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from control_paths import swerve_states
from hypothesis import given, settings
from hypothesis import strategies as st

from lqd_hil.config import Config
from lqd_hil.control.augmented import AugmentedSystem, augmented_weight
from lqd_hil.control.care import CareError, lyapunov_schur, solve_care

CFG = Config()


def _scipy_gain(a, b, q, r):
    p = scipy.linalg.solve_continuous_are(a, b, q, r)
    return p, np.linalg.solve(r, b.T @ p)


def _explicit_residual(a, b, q, r, p):
    res = a.T @ p + p @ a + q - p @ b @ np.linalg.solve(r, b.T @ p)
    return np.abs(res).max() / max(np.abs(q).max(), np.abs(a.T @ p).max())


def test_double_integrator_closed_form():
    """Textbook LQR of the double integrator (x1' = x2, x2' = u, Q = I, R = 1):
    P = [[sqrt 3, 1], [1, sqrt 3]], K = [1, sqrt 3]."""
    a = np.array([[0.0, 1.0], [0.0, 0.0]])
    b = np.array([[0.0], [1.0]])
    q, r = np.eye(2), np.eye(1)
    p_exact = np.array([[math.sqrt(3.0), 1.0], [1.0, math.sqrt(3.0)]])
    cold = solve_care(a, b, q, r)
    assert cold.status == "scipy" and cold.iterations == 0
    warm = solve_care(a, b, q, r, np.array([[2.0, 3.0]]))  # any stabilising gain
    assert warm.status == "newton" and warm.iterations >= 2
    for res in (cold, warm):
        assert np.allclose(res.P, p_exact, rtol=1e-12, atol=0)
        assert np.allclose(res.K, [[1.0, math.sqrt(3.0)]], rtol=1e-12, atol=0)
        assert res.residual < 1e-14
        # closed-loop poles of s^2 + sqrt3 s + 1: real part -sqrt(3)/2 (Newton reports the Schur
        # form of the previous iterate, converged to ~1e-5)
        assert res.max_real_eig == pytest.approx(-math.sqrt(3.0) / 2.0, rel=1e-5)


@st.composite
def stabilisable_systems(draw: st.DrawFn):
    n = draw(st.integers(2, 8))
    m = draw(st.integers(1, 3))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    a = rng.normal(size=(n, n))
    b = rng.normal(size=(n, m))  # generic B: controllable with probability 1
    c = rng.normal(size=(n, n))
    q = c @ c.T + 1e-2 * np.eye(n)
    g = rng.normal(size=(m, m))
    r = g @ g.T + 0.1 * np.eye(m)
    return a, b, q, r


@settings(max_examples=60, deadline=None)
@given(stabilisable_systems(), st.floats(0.5, 2.0))  # K0 from Q scaled: stabilising, not optimal
def test_newton_matches_scipy_on_random_systems(system, q_scale):
    a, b, q, r = system
    _, k0 = _scipy_gain(a, b, q_scale * q, r)  # stabilising gain of a neighbouring problem
    res = solve_care(a, b, q, r, k0)
    p_ref, k_ref = _scipy_gain(a, b, q, r)
    assert res.status == "newton"
    assert np.abs(res.K - k_ref).max() <= 1e-6 * np.abs(k_ref).max()
    assert np.abs(res.P - p_ref).max() <= 1e-6 * np.abs(p_ref).max()
    assert res.residual <= 1e-8 and _explicit_residual(a, b, q, r, res.P) <= 1e-8
    assert np.linalg.eigvals(a - b @ res.K).real.max() < 0.0
    assert res.max_real_eig < 0.0


def test_newton_is_used_and_matches_scipy_along_the_docking_trajectory():
    """The 14x14 LQD problem (SDC x rows, exact lambda rows, shift 1e-3) along a swerving approach,
    warm-started from the previous tick like the controller: scipy's gain to a relative 1e-6."""
    aug = AugmentedSystem.from_config(CFG)
    q_a = augmented_weight(np.diag(CFG.controller.state_weight))
    r_c = np.diag(CFG.controller.control_weight)
    k_prev = None
    statuses = []
    for x, s in swerve_states(CFG, 240, stride=4):
        a, b = aug.linear_model(x, s, np.zeros(2), True, 0.5, 0.3)
        a -= CFG.controller.care_shift * np.eye(14)
        res = solve_care(a, b, q_a, r_c, k_prev)
        _, k_ref = _scipy_gain(a, b, q_a, r_c)
        assert np.abs(res.K - k_ref).max() <= 1e-6 * np.abs(k_ref).max()
        assert res.residual <= 1e-8
        assert np.linalg.eigvals(a - b @ res.K).real.max() < 0.0
        statuses.append(res.status)
        k_prev = res.K
    assert statuses[0] == "scipy" and statuses[1:].count("newton") == len(statuses) - 1


def test_lyapunov_schur_solves_the_lyapunov_equation():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(6, 6)) - 4.0 * np.eye(6)
    w = rng.normal(size=(6, 6))
    w = w @ w.T
    t, u = scipy.linalg.schur(a, output="real")
    p = lyapunov_schur(t, u, w)
    assert np.allclose(a.T @ p + p @ a, -w, atol=1e-12 * np.abs(w).max())
    assert np.allclose(p, scipy.linalg.solve_continuous_lyapunov(a.T, -w), rtol=1e-10)


def test_non_stabilising_warm_start_falls_back_to_scipy():
    a = np.array([[1.0, 1.0], [0.0, 2.0]])  # unstable open loop
    b = np.array([[0.0], [1.0]])
    res = solve_care(a, b, np.eye(2), np.eye(1), np.zeros((1, 2)))
    assert res.status == "scipy"
    assert res.max_real_eig < 0.0


def test_unstabilisable_system_raises_care_error():
    a = np.diag([1.0, -1.0])  # the unstable mode is not reachable from u
    b = np.array([[0.0], [1.0]])
    with pytest.raises(CareError) as err:
        solve_care(a, b, np.eye(2), np.eye(1))
    assert err.value.reason in ("scipy_failed", "residual", "unstable", "non_finite")


def test_shapes_are_checked():
    a, b = np.zeros((3, 3)), np.zeros((3, 1))
    with pytest.raises(ValueError, match="Q must be"):
        solve_care(a, b, np.eye(2), np.eye(1))
    with pytest.raises(ValueError, match="R must be"):
        solve_care(a, b, np.eye(3), np.eye(2))
    with pytest.raises(ValueError, match="A must be"):
        solve_care(np.zeros((3, 2)), b, np.eye(3), np.eye(1))
    with pytest.raises(ValueError, match="K0 must be"):
        solve_care(a, b, np.eye(3), np.eye(1), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="positive definite"):
        solve_care(a, b, np.eye(3), -np.eye(1))
