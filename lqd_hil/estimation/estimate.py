"""The estimator's state: mean, lower-triangular square root of the covariance, time.

``lam`` is the uncertainty state of eq. 17: the non-zero entries of S row by row,
``[s11, s21, s22, s31, s32, s33, s41, s42, s43, s44]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Row and column indices of the lower triangle of a 4x4 matrix in eq. 17's order.
TRIL_ROWS, TRIL_COLS = np.tril_indices(4)


def lam_from_sqrt(s: np.ndarray) -> np.ndarray:
    """Eq. 17: the uncertainty state lambda (10,) of a lower-triangular S (4, 4)."""
    return s[TRIL_ROWS, TRIL_COLS].copy()


def sqrt_from_lam(lam: np.ndarray) -> np.ndarray:
    """Inverse of :func:`lam_from_sqrt`: S (4, 4) lower-triangular from lambda (10,)."""
    s = np.zeros((4, 4))
    s[TRIL_ROWS, TRIL_COLS] = lam
    return s


@dataclass(frozen=True, slots=True)
class Estimate:
    """x_hat = [rho, beta, psi, V] (m, rad, rad, m/s); S with S S^T = P, lower-triangular with
    positive diagonal; ``t_s`` the time it refers to; ``camera_in_view`` whether the estimated line
    of sight is inside the camera's half-view angle (the controller's model of the
    information it will get)."""

    x: np.ndarray
    S: np.ndarray
    t_s: float
    camera_in_view: bool = True

    @property
    def P(self) -> np.ndarray:
        return self.S @ self.S.T

    @property
    def lam(self) -> np.ndarray:
        return lam_from_sqrt(self.S)

    @property
    def trace_p(self) -> float:
        return float(np.sum(self.S * self.S))
