"""Inverse-range (modified polar) coordinates for the docking filter: y = [w, beta, psi, V], w = 1/rho.

Bearing-only range is far closer to Gaussian in inverse range than in range (a bearing sequence
bounds 1/rho linearly; a far-away target and a very far-away one look alike), so an EKF run on w
stays consistent where one run on rho becomes overconfident and biased short (docs/tuning.md
gives the measurements). Eq. 34 in these coordinates::

    w_dot    = V cos(beta - psi) w^2
    beta_dot = V w sin(beta - psi)
    psi_dot  = -(V / l_a) tan(delta)
    V_dot    = -(V - V_c) / T_v

The measurement z = [beta - psi, psi, V] does not involve the range, so H is the same.

Conversion of a lower-triangular square root: with ``J = d x / d y = diag(-1/w^2, 1, 1, 1)``,
``S_x = J S_y E`` with ``E = diag(-1, 1, 1, 1)`` (the sign flip of column 0 keeps the diagonal
positive; ``E E^T = I`` so ``S_x S_x^T = J P_y J^T`` exactly). J is diagonal, so S_x is
lower-triangular whenever S_y is: the controller keeps seeing the paper's [rho, beta, psi, V] and its
lambda (eq. 17), while the filter's arithmetic runs on w.
"""

from __future__ import annotations

import math

import numpy as np

#: Smallest inverse range the filter keeps (1/m): a measurement update that would push w to or below
#: zero (range at or beyond infinity) is clipped here, i.e. at 100 m.
MIN_INVERSE_RANGE = 0.01


def to_inverse(x: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[rho, beta, psi, V] and its square root S_x (4, 4) -> [w, beta, psi, V] and S_y."""
    w = 1.0 / x[0]
    y = x.copy()
    y[0] = w
    s_y = s.copy()
    s_y[0, 0] = s[0, 0] * w * w
    s_y[1:, 0] = -s[1:, 0]
    return y, s_y


def from_inverse(y: np.ndarray, s_y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`to_inverse` (w clipped at :data:`MIN_INVERSE_RANGE`)."""
    w = max(float(y[0]), MIN_INVERSE_RANGE)
    x = y.copy()
    x[0] = 1.0 / w
    s = s_y.copy()
    s[0, 0] = s_y[0, 0] / (w * w)
    s[1:, 0] = -s_y[1:, 0]
    return x, s


def f_inverse(y: np.ndarray, u: np.ndarray, wheelbase_m: float, speed_time_constant_s: float) -> np.ndarray:
    """y_dot for y = [w, beta, psi, V] (eq. 34 in inverse range)."""
    w, beta, psi, v = y
    e = beta - psi
    return np.array(
        [
            v * math.cos(e) * w * w,
            v * w * math.sin(e),
            -v / wheelbase_m * math.tan(u[0]),
            -(v - u[1]) / speed_time_constant_s,
        ]
    )


def jac_inverse(
    y: np.ndarray, u: np.ndarray, wheelbase_m: float, speed_time_constant_s: float, max_inverse_range: float
) -> np.ndarray:
    """F_y = d y_dot / d y (4, 4), with w capped at ``max_inverse_range`` (1 / the range floor)."""
    w0, beta, psi, v = y
    w = min(w0, max_inverse_range)
    e = beta - psi
    s, c = math.sin(e), math.cos(e)
    return np.array(
        [
            [2.0 * v * c * w, -v * s * w * w, v * s * w * w, c * w * w],
            [v * s, v * w * c, -v * w * c, w * s],
            [0.0, 0.0, 0.0, -math.tan(u[0]) / wheelbase_m],
            [0.0, 0.0, 0.0, -1.0 / speed_time_constant_s],
        ]
    )


def process_noise_inverse(q_x: np.ndarray, w: float, max_inverse_range: float) -> np.ndarray:
    """Diagonal process noise density (4,) on y from the density q_x on [rho, beta, psi, V]:
    the rho entry maps by (dw/drho)^2 = w^4 (w capped as in the Jacobian)."""
    wc = min(w, max_inverse_range)
    q = q_x.copy()
    q[0] = q_x[0] * wc**4
    return q
