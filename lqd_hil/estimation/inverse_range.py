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
from scipy.special import erfcx

#: Smallest inverse range any conversion accepts (1/m), i.e. 100 m: a safety floor so that 1/w stays
#: finite. The filters themselves keep w above the tighter bound 1 / ``estimator.max_range_m`` by a
#: truncated-Gaussian update of mean and square root (:func:`truncate_below`); this floor acts only
#: on an estimate that never went through a filter step.
MIN_INVERSE_RANGE = 0.01

# Gauss-Legendre nodes and weights on [-1, 1] for the truncated inverse moments.
_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(64)


def truncated_moments(mu: float, sd: float, bound: float) -> tuple[float, float]:
    """Mean and standard deviation of N(mu, sd^2) truncated to ``x >= bound`` (units of x).

    With ``a = (bound - mu) / sd`` and the inverse Mills ratio ``l = phi(a) / (1 - Phi(a))``::

        mean = mu + sd l,    sd' = sd sqrt(1 - l (l - a))

    (the moments of a normal truncated below, as in Johnson, Kotz and Balakrishnan,
    *Continuous Univariate Distributions*, vol. 1, ch. 13).
    ``l`` is computed as ``sqrt(2 / pi) / erfcx(a / sqrt(2))``, finite however far the mean lies
    beyond the bound. For ``a >> 1`` the truncated density tends to an exponential of scale
    ``sd / a`` and ``1 - l (l - a)`` to ``1 / a^2``; it is floored at ``1 / (a^2 + 2)^2`` against
    rounding (tests: against scipy's truncated normal for a in [-5, 40] to 1e-6 relative)."""
    a = (bound - mu) / sd
    lam = math.sqrt(2.0 / math.pi) / float(erfcx(a / math.sqrt(2.0)))
    var_ratio = 1.0 - lam * (lam - a)
    var_ratio = max(var_ratio, 1.0 / (a * a + 2.0) ** 2 if a > 0.0 else 0.0, 1e-12)
    return mu + sd * lam, sd * math.sqrt(var_ratio)


def truncated_inverse_moments(mu: float, sd: float, bound: float) -> tuple[float, float]:
    """Mean and variance of ``rho = 1 / w`` for w ~ N(mu, sd^2) truncated to ``w >= bound > 0``
    (units: 1/w's, i.e. m and m^2 for w in 1/m)::

        E[w^-k] = int_b^inf w^-k phi((w - mu) / sd) dw / int_b^inf phi((w - mu) / sd) dw,  k = 1, 2

    with no closed form; computed by 64-point Gauss-Legendre quadrature in ``u = ln w`` over
    ``[ln max(b, mu - 12 sd), ln(max(mu, b) + 12 sd)]`` (the integrands ``phi(e^u) e^{(1 - k) u}``
    are smooth in u however far the density reaches towards the bound), the normaliser by the
    same nodes. Tests: against adaptive integration to 1e-8 relative for sd / mu from 0.003 to
    1500."""
    lo = math.log(max(bound, mu - 12.0 * sd))
    hi = math.log(max(mu, bound) + 12.0 * sd)
    half = 0.5 * (hi - lo)
    u = lo + half * (_GL_NODES + 1.0)
    w = np.exp(u)
    dens = np.exp(-0.5 * ((w - mu) / sd) ** 2) * _GL_WEIGHTS  # the constant half cancels
    z = float(dens @ w)
    m1 = float(np.sum(dens)) / z
    m2 = float(dens @ (1.0 / w)) / z
    return m1, max(m2 - m1 * m1, 0.0)


def truncate_below(x: np.ndarray, s: np.ndarray, bound: float,
                   sign: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Condition the Gaussian N(x, S S^T) (x (n,), S (n, n) lower-triangular, positive diagonal)
    on ``sign * x[0] >= sign * bound`` (``sign`` -1: an upper bound) when its mean violates it,
    by the truncated moments of x[0]'s marginal (:func:`truncated_moments`) carried to the other
    states through their correlation; a mean inside the bound is returned as it is (the same
    objects).

    The truncated joint density keeps the conditional of the other states given x[0], so its
    mean and covariance are exactly the Gaussian update
    ``x' = x + P e_0 (mu' - mu) / sigma^2``,
    ``P' = P - P e_0 e_0^T P (1 - sigma'^2 / sigma^2) / sigma^2`` with ``sigma = S[0, 0]``
    and (mu', sigma') the truncated moments. Row 0 of a lower-triangular S is
    ``[sigma, 0, ...]``, so ``P e_0 = sigma S[:, 0]``: the update is
    ``x' = x + S[:, 0] (mu' - mu) / sigma`` and column 0 of S scaled by ``sigma' / sigma``,
    which keeps S lower-triangular with a positive diagonal (no refactorisation)."""
    mu = float(x[0])
    if sign * (mu - bound) >= 0.0:
        return x, s
    sd = float(s[0, 0])
    if not (sd > 0.0 and math.isfinite(sd) and math.isfinite(mu)):
        return x, s
    m_t, sd_t = truncated_moments(sign * mu, sd, sign * bound)
    mean = sign * m_t
    col = s[:, 0]
    x_new = x + col * ((mean - mu) / sd)
    x_new[0] = max(mean, bound) if sign > 0 else min(mean, bound)  # rounding stays inside
    s_new = s.copy()
    s_new[:, 0] = col * (sd_t / sd)
    return x_new, s_new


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
    w, beta, psi, v = np.asarray(y, dtype=float).tolist()  # Python floats: cheaper than numpy scalars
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
    w0, beta, psi, v = np.asarray(y, dtype=float).tolist()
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
