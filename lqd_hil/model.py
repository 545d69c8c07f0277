"""The docking model of Kim & Rock (2009), eqs. 34 and 36, in the dock frame.

State ``x = [rho, beta, psi, V]`` (m, rad, rad, m/s): range to the dock, line-of-sight bearing,
heading (both counter-clockwise from the dock's +x axis) and speed. Input ``u = [delta, V_c]``
(rad, m/s): rear-wheel steering angle and speed command. Measurement ``z = [beta - psi, psi, V]``.

Eq. 34::

    rho_dot  = -V cos(beta - psi)
    beta_dot = (V / rho) sin(beta - psi)
    psi_dot  = -(V / l_a) tan(delta)
    V_dot    = -(V - V_c) / T_v

Eq. 36: ``z = h(x) = H x`` with ``H = [[0, 1, -1, 0], [0, 0, 1, 0], [0, 0, 0, 1]]`` (linear).

Everything here is pure and allocation-light: it runs on every control tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lqd_hil.config import Config

#: Measurement matrix of eq. 36 (constant: z is linear in x).
H = np.array([[0.0, 1.0, -1.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])

_TWO_PI = 2.0 * math.pi
N_X = 4
N_U = 2
N_Z = 3
#: The entries (row, column) of F = df/dx that depend on x or u (:meth:`DockingModel.jac_x`).
JAC_X_VARYING = ((0, 1), (0, 2), (0, 3), (1, 0), (1, 1), (1, 2), (1, 3), (2, 3))
#: The same entries as two index arrays, rows and columns (8,).
JAC_X_VARYING_ROWS, JAC_X_VARYING_COLS = (np.array(ix) for ix in zip(*JAC_X_VARYING, strict=True))


def wrap_angle(a: float) -> float:
    """Wrap an angle to [-pi, pi).

    The runtime's one angle wrap: this scalar form and its array twin :func:`wrap_angles` are the
    only ones in :mod:`lqd_hil` (:func:`lqd_hil.link.frames.wrap_angle` validates, then calls it).
    The emulator keeps its own, ``sitl.physics.wrap_pi``, on purpose: it stands in for the
    autopilot's firmware, which is written independently of this runtime and never imports it.
    """
    w = (a + math.pi) % _TWO_PI - math.pi
    if w >= math.pi:  # (tiny negative) % 2pi can round up to 2pi
        w -= _TWO_PI
    return w


def wrap_angles(a: np.ndarray) -> np.ndarray:
    """:func:`wrap_angle` element-wise on an array, the same result to the bit.

    A complex array is wrapped by its real part and its imaginary part is kept, so a complex-step
    derivative passes through (the wrap only subtracts whole turns).
    """
    a = np.asarray(a)
    if np.iscomplexobj(a):
        return wrap_angles(a.real) + 1j * a.imag
    w = np.mod(a + math.pi, _TWO_PI) - math.pi
    return np.where(w >= math.pi, w - _TWO_PI, w)


def sinc(e: float) -> float:
    """sin(e)/e, with its limit 1 at 0 (smooth to machine precision)."""
    if abs(e) < 1e-4:
        return 1.0 - e * e / 6.0
    return math.sin(e) / e


@dataclass(frozen=True, slots=True)
class DockingModel:
    """Eq. 34 with its parameters: wheelbase ``l_a`` (m), speed time constant ``T_v`` (s).

    ``rho_floor`` (m) bounds 1/rho in the Jacobians (docs/paper.md pitfall 6: 1/rho^2 near the dock blows
    up the covariance prediction otherwise); f itself uses the true rho.
    """

    wheelbase_m: float
    speed_time_constant_s: float
    rho_floor_m: float = 0.3

    @classmethod
    def from_config(cls, cfg: Config) -> DockingModel:
        return cls(
            cfg.vehicle.wheelbase_m, cfg.vehicle.speed_time_constant_s, cfg.estimator.range_floor_m
        )

    def f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Eq. 34: x_dot = f(x, u); shapes (4,), (2,) -> (4,)."""
        rho, beta, psi, v = x
        e = beta - psi
        rho_c = max(rho, 1e-6)
        return np.array(
            [
                -v * math.cos(e),
                v / rho_c * math.sin(e),
                -v / self.wheelbase_m * math.tan(u[0]),
                -(v - u[1]) / self.speed_time_constant_s,
            ]
        )

    def jac_x(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """F = df/dx at (x, u), (4, 4), with rho floored at ``rho_floor_m``."""
        rho, beta, psi, v = x
        e = beta - psi
        r = max(rho, self.rho_floor_m)
        s, c = math.sin(e), math.cos(e)
        return np.array(
            [
                [0.0, v * s, -v * s, -c],
                [-v * s / (r * r), v * c / r, -v * c / r, s / r],
                [0.0, 0.0, 0.0, -math.tan(u[0]) / self.wheelbase_m],
                [0.0, 0.0, 0.0, -1.0 / self.speed_time_constant_s],
            ]
        )

    def jac_u(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """G = df/du at (x, u), (4, 2)."""
        v = x[3]
        sec2 = 1.0 / math.cos(u[0]) ** 2
        return np.array(
            [
                [0.0, 0.0],
                [0.0, 0.0],
                [-v / self.wheelbase_m * sec2, 0.0],
                [0.0, 1.0 / self.speed_time_constant_s],
            ]
        )

    def jac_x_derivative_entries(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Derivatives of the entries of F (as returned by :meth:`jac_x`) that vary, (8, 6).

        Row e is the derivative of ``F[JAC_X_VARYING[e]]``, column k with respect to
        ``[rho, beta, psi, V, delta, V_c][k]``; every other entry of F is constant. Below the
        rho floor F does not depend on rho, so its rho-derivative is zero there.
        """
        rho, beta, psi, v = x
        e = beta - psi
        r = max(rho, self.rho_floor_m)
        s, c = math.sin(e), math.cos(e)
        r2 = r * r
        dr = rho >= self.rho_floor_m  # d/d rho: only row beta of F depends on rho
        d_ddelta = -1.0 / (self.wheelbase_m * math.cos(u[0]) ** 2)
        # columns d/d rho, d/d e (= d/d beta = -d/d psi), d/d V, d/d delta
        rows = (
            (0.0, v * c, s, 0.0),  # F[0, 1] = V sin e
            (0.0, -v * c, -s, 0.0),  # F[0, 2] = -V sin e
            (0.0, s, 0.0, 0.0),  # F[0, 3] = -cos e
            (2.0 * v * s / (r2 * r) if dr else 0.0, -v * c / r2, -s / r2, 0.0),  # F[1, 0] = -V sin e / rho^2
            (-v * c / r2 if dr else 0.0, -v * s / r, c / r, 0.0),  # F[1, 1] = V cos e / rho
            (v * c / r2 if dr else 0.0, v * s / r, -c / r, 0.0),  # F[1, 2] = -V cos e / rho
            (-s / r2 if dr else 0.0, c / r, 0.0, 0.0),  # F[1, 3] = sin e / rho
            (0.0, 0.0, 0.0, d_ddelta),  # F[2, 3] = -tan(delta) / l_a
        )
        return np.array([(d_rho, d_e, -d_e, d_v, d_d, 0.0) for d_rho, d_e, d_v, d_d in rows])

    def jac_x_derivatives(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Derivatives of F (as returned by :meth:`jac_x`) with respect to x and u.

        Returns ``(dF_dx, dF_du)`` of shapes (4, 4, 4) and (2, 4, 4): ``dF_dx[k] = dF/dx_k``,
        the entries of :meth:`jac_x_derivative_entries` in place.
        These feed the analytic Jacobian of the uncertainty dynamics (eq. 24).
        """
        d = np.zeros((N_X + N_U, N_X, N_X))
        d[:, JAC_X_VARYING_ROWS, JAC_X_VARYING_COLS] = self.jac_x_derivative_entries(x, u).T
        return d[:N_X], d[N_X:]

    def sdc(self, x: np.ndarray, rho_min_m: float, v_min_m_s: float) -> tuple[np.ndarray, np.ndarray]:
        """State-dependent-coefficient factorisation f(x, u) = A(x) x + B(x) u.

        Used for the x rows of the controller's linear model (docs/paper.md pitfall 1, "raw Jacobians make
        the gain chatter"): ``sin(e) = sinc(e) e`` removes the range-to-steering coupling that flips sign with
        the bearing; ``tan(delta) ~ delta`` about the straight-ahead input. Linearised at
        ``rho >= rho_min_m`` and ``V >= v_min_m_s`` (CARE has no solution at V = 0). The heading is
        taken relative to the desired final heading by the caller. Shapes (4, 4), (4, 2).
        """
        rho, beta, psi, v = x
        e = beta - psi
        r = max(rho, rho_min_m)
        vl = max(v, v_min_m_s)
        k = vl / r * sinc(e)
        a = np.array(
            [
                [0.0, 0.0, 0.0, -math.cos(e)],
                [0.0, k, -k, 0.0],
                [0.0, 0.0, 0.0, 0.0],
                [0.0, 0.0, 0.0, -1.0 / self.speed_time_constant_s],
            ]
        )
        b = np.array(
            [
                [0.0, 0.0],
                [0.0, 0.0],
                [-vl / self.wheelbase_m, 0.0],
                [0.0, 1.0 / self.speed_time_constant_s],
            ]
        )
        return a, b


def h(x: np.ndarray) -> np.ndarray:
    """Eq. 36: z = [beta - psi, psi, V] (angles not wrapped; compare innovations wrapped)."""
    return H @ x
