"""Filter consistency against a known truth: NEES, NIS and their chi-square bands.

A filter is consistent when its errors are as large as its covariance says. Two figures test it
(Bar-Shalom, Li & Kirubarajan, *Estimation with Applications to Tracking and Navigation*, ch. 5.4):

* NEES, the normalised estimation error squared ``e^T P^-1 e`` with ``e = x_hat - x_true`` over
  the controller's four states ``[rho, beta, psi, V]`` (the bearing and heading errors wrapped to
  (-pi, pi]) and ``P = S S^T`` their marginal covariance. For a consistent filter it is
  chi-square with 4 degrees of freedom: mean 4.
* NIS, the normalised innovation squared ``nu^2 / s^2`` of one measurement row, ``s^2 = h P h^T + r``
  its predicted variance; chi-square with 1 degree of freedom: mean 1.

The mean of ``N`` independent chi-square(n) samples times ``N`` is chi-square(N n), so its
two-sided 95 % band is ``[chi2.ppf(0.025, N n) / N, chi2.ppf(0.975, N n) / N]``
(:func:`mean_band`); a mean above the band says the filter is over-confident, below it
under-confident.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import solve_triangular

from lqd_hil.model import wrap_angle

#: Rows of [rho, beta, psi, V] that are angles (their errors are wrapped).
ANGLE_STATES = (1, 2)


def state_error(x_hat: np.ndarray, x_true: np.ndarray) -> np.ndarray:
    """``x_hat - x_true`` (4,) with the bearing and heading errors wrapped to (-pi, pi]."""
    e = np.asarray(x_hat, dtype=float)[:4] - np.asarray(x_true, dtype=float)[:4]
    for i in ANGLE_STATES:
        e[i] = wrap_angle(float(e[i]))
    return e


def nees(x_hat: np.ndarray, s: np.ndarray, x_true: np.ndarray) -> float:
    """``e^T (S S^T)^-1 e`` for the lower-triangular square root ``S`` (4, 4) of the estimate's
    covariance (:func:`state_error` for e); ``inf`` when S is singular or not finite."""
    e = state_error(x_hat, x_true)
    s4 = np.asarray(s, dtype=float)[:4, :4]
    if not np.all(np.isfinite(s4)) or np.any(np.abs(np.diag(s4)) <= 0.0):
        return math.inf
    y = solve_triangular(s4, e, lower=True, check_finite=False)
    value = float(y @ y)
    return value if math.isfinite(value) else math.inf


def mean_band(dof: int, count: int, level: float = 0.95) -> tuple[float, float]:
    """Two-sided ``level`` band of the mean of ``count`` independent chi-square(``dof``)
    samples: ``chi2.ppf((1 -+ level) / 2, count dof) / count``."""
    if dof < 1 or count < 1:
        raise ValueError("dof and count must be >= 1")
    from scipy.stats import chi2  # imported here: scipy.stats takes about a second to import

    alpha = 1.0 - level
    total = dof * count
    return (float(chi2.ppf(alpha / 2.0, total)) / count, float(chi2.ppf(1.0 - alpha / 2.0, total)) / count)
