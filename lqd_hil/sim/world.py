"""The simulated truth: a rear-steered rover in Cartesian dock-frame coordinates.

Written independently of :mod:`lqd_hil.model` (which is polar) so that a sign or frame error in the
model cannot cancel against the simulator. Dock at the origin, +x the docking direction, angles
counter-clockwise; the reference point is the front axle (where the camera is)::

    X_dot = V cos(theta),  Y_dot = V sin(theta),  theta_dot = -(V / l_a) tan(delta),
    V_dot = (V_c - V) / T_v

integrated with RK4 on sub-steps, the input held over the control period, plus process noise of
spectral density ``q`` on [X, Y, theta, V] (Q_e of Table 1: its range and bearing entries become
position noise here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class TruePose:
    """X, Y (m), heading theta (rad, CCW from the dock axis), speed (m/s), time (s)."""

    x_m: float
    y_m: float
    theta_rad: float
    speed_m_s: float
    t_s: float = 0.0

    @property
    def range_m(self) -> float:
        return math.hypot(self.x_m, self.y_m)

    @property
    def bearing_rad(self) -> float:
        """Line-of-sight angle beta from the vehicle to the dock (the paper's beta)."""
        return math.atan2(-self.y_m, -self.x_m)

    def polar(self) -> np.ndarray:
        """The paper's state [rho, beta, psi, V] of this pose (psi unwrapped as integrated)."""
        return np.array([self.range_m, self.bearing_rad, self.theta_rad, self.speed_m_s])


@dataclass(frozen=True, slots=True)
class Rover:
    """Rover kinematics: wheelbase (m), speed time constant (s), max steering (rad)."""

    wheelbase_m: float
    speed_time_constant_s: float
    max_steer_rad: float

    def _deriv(self, s: np.ndarray, delta: float, v_c: float) -> np.ndarray:
        _, _, th, v = s
        return np.array(
            [v * math.cos(th), v * math.sin(th), -v / self.wheelbase_m * math.tan(delta),
             (v_c - v) / self.speed_time_constant_s]
        )

    def step(
        self,
        pose: TruePose,
        delta_rad: float,
        speed_cmd_m_s: float,
        dt_s: float,
        q: np.ndarray,
        rng: np.random.Generator,
        substeps: int = 5,
    ) -> TruePose:
        """Advance by ``dt_s`` with the input held; the steering is clipped to the rover's limit."""
        delta = min(max(delta_rad, -self.max_steer_rad), self.max_steer_rad)
        s = np.array([pose.x_m, pose.y_m, pose.theta_rad, pose.speed_m_s])
        h = dt_s / substeps
        for _ in range(substeps):
            k1 = self._deriv(s, delta, speed_cmd_m_s)
            k2 = self._deriv(s + 0.5 * h * k1, delta, speed_cmd_m_s)
            k3 = self._deriv(s + 0.5 * h * k2, delta, speed_cmd_m_s)
            k4 = self._deriv(s + h * k3, delta, speed_cmd_m_s)
            s = s + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        s = s + rng.standard_normal(4) * np.sqrt(q * dt_s)
        return TruePose(float(s[0]), float(s[1]), float(s[2]), float(s[3]), pose.t_s + dt_s)


@dataclass(frozen=True, slots=True)
class Sensors:
    """Camera (bearing of the dock relative to the heading, only inside the half-view angle),
    compass and speed sensor with Gaussian noise of the given standard deviations."""

    half_view_rad: float
    camera_sd_rad: float
    compass_sd_rad: float
    speed_sd_m_s: float

    def measure(self, pose: TruePose, rng: np.random.Generator) -> tuple[float | None, float, float]:
        rel = pose.bearing_rad - pose.theta_rad
        rel = (rel + math.pi) % (2.0 * math.pi) - math.pi
        noise = rng.standard_normal(3)
        cam = rel + self.camera_sd_rad * noise[0] if abs(rel) < self.half_view_rad else None
        compass = pose.theta_rad + self.compass_sd_rad * noise[1]
        compass = (compass + math.pi) % (2.0 * math.pi) - math.pi
        return cam, compass, pose.speed_m_s + self.speed_sd_m_s * noise[2]
