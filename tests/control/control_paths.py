"""Helpers shared by the control tests: a swerving docking path with plausible covariances.

Imported by module name (pytest puts this directory on sys.path)."""

from __future__ import annotations

import numpy as np

from lqd_hil.config import Config
from lqd_hil.model import DockingModel, H


def swerve_steering(t_s: float) -> np.ndarray:
    """The open-loop input of the test path: steering 0.08 sin(0.8 t) rad, speed command V_s."""
    return np.array([0.08 * np.sin(0.8 * t_s), 0.3])


def swerve_states(cfg: Config, n_steps: int, stride: int = 1) -> list[tuple[np.ndarray, np.ndarray]]:
    """(x, S) every ``stride`` ticks of a 20 Hz swerving approach from rho = 5 m.

    x follows eq. 34 (Euler, 10 sub-steps) with the input :func:`swerve_steering`; S is the Cholesky
    factor of a plain discrete Kalman covariance (predict I + F dt, update with all of H), which is
    all these tests need: realistic magnitudes and correlations, not filter accuracy.
    """
    model = DockingModel.from_config(cfg)
    dt = cfg.controller.dt_s
    q, r = cfg.estimator.Q, cfg.estimator.R
    x = np.array([5.0, 0.0, 0.0, 0.3])
    p = cfg.estimator.P0.copy()
    out = []
    for k in range(n_steps):
        u = swerve_steering(k * dt)
        if k % stride == 0:
            out.append((x.copy(), np.linalg.cholesky(p)))
        phi = np.eye(4) + model.jac_x(x, u) * dt
        for _ in range(10):
            x = x + model.f(x, u) * dt / 10
        p = phi @ p @ phi.T + q * dt
        s_in = H @ p @ H.T + r
        gain = np.linalg.solve(s_in, H @ p).T
        p = (np.eye(4) - gain @ H) @ p
        p = 0.5 * (p + p.T)
    return out
