"""The augmented system's measurement term against a discrete Kalman filter.

R_e holds per-sample variances, one sample per control tick of dt; the continuous equations
(eqs. 23, 27-28) need a density, R_c = R_e * dt (docs/paper.md, "Integrating eqs. 23 and 27 is
stiff"). The check does not re-derive that formula: it runs the textbook discrete Kalman filter
(predict P = Phi P Phi^T, update with K = P H^T (H P H^T + R_e)^-1 once per tick) for half a
second at a fixed state, and asks the augmented system built from the configuration
(:meth:`AugmentedSystem.from_config`), integrated over the same time with a stiff solver, for the
same covariance reduction. Without process noise and with a slow speed lag (dt / T_v small) the
two agree to about 1 %; an R_c off by any factor k changes the measured variances by about k.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from lqd_hil.config import Config
from lqd_hil.control.augmented import AugmentedSystem
from lqd_hil.estimation.estimate import TRIL_COLS, TRIL_ROWS

CFG = Config().replace(vehicle={"speed_time_constant_s": 5.0})
X = np.array([4.0, 0.1, 0.0, 0.3])  # rho, beta, psi, V
U = np.array([0.05, 0.3])  # delta, V_c
TICKS = 10
#: z = [beta - psi, psi, V] (eq. 36), written out here.
H_Z = np.array([[0.0, 1.0, -1.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def _numerical_jacobian(aug: AugmentedSystem, step: float = 1e-6) -> np.ndarray:
    return np.column_stack([
        (aug.model.f(X + step * e, U) - aug.model.f(X - step * e, U)) / (2 * step)
        for e in np.eye(4)
    ])


def _discrete_kalman(phi: np.ndarray, p0: np.ndarray, r_e: np.ndarray) -> np.ndarray:
    p = p0
    for _ in range(TICKS):
        p = phi @ p @ phi.T
        k = p @ H_Z.T @ np.linalg.inv(H_Z @ p @ H_Z.T + r_e)
        p = (np.eye(4) - k @ H_Z) @ p
    return p


def test_measurement_term_reduces_the_covariance_as_a_discrete_filter_does() -> None:
    dt = CFG.controller.dt_s
    from_cfg = AugmentedSystem.from_config(CFG)
    # the same system without process noise, so that only the measurements reduce P
    aug = AugmentedSystem(from_cfg.model, np.zeros((4, 4)), from_cfg.measurement_density)
    p0 = np.diag(CFG.estimator.initial_covariance)
    phi = scipy.linalg.expm(_numerical_jacobian(aug) * dt)
    p_discrete = _discrete_kalman(phi, p0, np.diag(CFG.estimator.measurement_noise))

    lam0 = np.linalg.cholesky(p0)[TRIL_ROWS, TRIL_COLS]
    sol = scipy.integrate.solve_ivp(lambda _t, lam: aug.g(X, lam, U), (0.0, TICKS * dt), lam0,
                                    method="Radau", rtol=1e-8, atol=1e-12)
    assert sol.success, sol.message
    s = np.zeros((4, 4))
    s[TRIL_ROWS, TRIL_COLS] = sol.y[:, -1]
    p_continuous = s @ s.T

    measured = [1, 2, 3]  # beta (through beta - psi), psi, V: what the samples pin down
    reduction = np.diag(p0)[measured] / np.diag(p_discrete)[measured]
    assert np.all(reduction > 5.0)  # the measurements did reduce them
    assert np.diag(p_continuous)[measured] == pytest.approx(np.diag(p_discrete)[measured], rel=0.05)
    assert p_continuous[0, 0] == pytest.approx(p_discrete[0, 0], rel=0.01)
