"""The estimator's state: mean, lower-triangular square root of the covariance, time.

``x = [rho, beta, psi, V]`` and its square root ``S`` (4, 4) are what the controller sees (the
paper's state; ``lam`` is the uncertainty state of eq. 17: the non-zero entries of S row by row,
``[s11, s21, s22, s31, s32, s33, s41, s42, s43, s44]``).

Beyond the paper, the filter may carry auxiliary states after these four (the offset between the
direction of travel and the camera axis, the gyro's yaw-rate bias: docs/estimation.md). The whole
square root is lower-triangular, ``S_full = [[S, 0], [S_aux]]`` with ``S_aux`` of shape
(k, 4 + k); because it is lower-triangular, its leading 4 x 4 block ``S`` is exactly the square root
of the marginal covariance of ``[rho, beta, psi, V]``, so the controller's lambda stays what eq. 17
says whatever auxiliary states the filter runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Row and column indices of the lower triangle of a 4x4 matrix in eq. 17's order.
TRIL_ROWS, TRIL_COLS = np.tril_indices(4)

_NO_AUX = np.zeros(0)
_NO_AUX.setflags(write=False)
_NO_AUX_S = np.zeros((0, 4))
_NO_AUX_S.setflags(write=False)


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
    information it will get). ``aux`` (k,) and ``S_aux`` (k, 4 + k): the auxiliary states and the
    last k rows of the full lower-triangular square root (empty when the filter runs none).
    ``native``: the filter's own mean (n,) and lower-triangular square root (n, n) when its last
    step ran on w = 1/rho, the pair the next step starts from (the unscented filter reports rho
    through a sigma-point transform, which has no exact inverse; the EKF's report is its
    first-order map, and the range bound and the cap on sigma_rho may change it); None when the
    step ran on rho."""

    x: np.ndarray
    S: np.ndarray
    t_s: float
    camera_in_view: bool = True
    aux: np.ndarray = field(default_factory=lambda: _NO_AUX)
    S_aux: np.ndarray = field(default_factory=lambda: _NO_AUX_S)
    native: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def P(self) -> np.ndarray:
        return self.S @ self.S.T

    @property
    def lam(self) -> np.ndarray:
        return lam_from_sqrt(self.S)

    @property
    def trace_p(self) -> float:
        """Tr P of [rho, beta, psi, V] (the paper's figure; auxiliary states not included)."""
        return float(np.sum(self.S * self.S))

    @property
    def n(self) -> int:
        """Number of filter states (4 + auxiliary)."""
        return 4 + int(self.aux.shape[0])

    def full(self) -> tuple[np.ndarray, np.ndarray]:
        """The whole mean (n,) and lower-triangular square root (n, n)."""
        k = int(self.aux.shape[0])
        if k == 0:
            return self.x.copy(), self.S.copy()
        y = np.concatenate((self.x, self.aux))
        s = np.zeros((4 + k, 4 + k))
        s[:4, :4] = self.S
        s[4:, :] = self.S_aux
        return y, s

    @classmethod
    def from_full(cls, y: np.ndarray, s: np.ndarray, t_s: float, camera_in_view: bool,
                  native: tuple[np.ndarray, np.ndarray] | None = None) -> Estimate:
        """The inverse of :meth:`full` (copies; S's upper triangle must be zero)."""
        return cls(x=y[:4].copy(), S=s[:4, :4].copy(), t_s=t_s, camera_in_view=camera_in_view,
                   aux=y[4:].copy(), S_aux=s[4:, :].copy(), native=native)

    def aux_sd(self) -> np.ndarray:
        """Standard deviations (k,) of the auxiliary states."""
        return np.sqrt(np.sum(self.S_aux * self.S_aux, axis=1))
