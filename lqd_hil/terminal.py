"""Terminal steering: heading hold over the last metre(s) of the approach.

Below ``docking.terminal_range_m`` of estimated range, with ``docking.terminal_steering =
"heading_hold"``, the controller's steering (its line-of-sight term and the PN feedforward) is
replaced by a first-order heading hold on the final heading psi_f; its speed command is kept::

    psi_dot = -(psi_hat - psi_f) / tau    =>    delta = atan(l_a (psi_hat - psi_f) / (max(V_hat, V_min) tau))

(eq. 34: psi_dot = -(V / l_a) tan delta), saturated at the steering limit. Why (docs/tuning.md has
the measurements): chasing the line of sight near the dock turns a 0.1 m lateral offset into a
5-8 deg final heading error, and nulling the line-of-sight rate (what PN does) removes the last
range information; driving parallel to the dock axis keeps the heading on psi_f and makes the
bearing rate V y / rho^2 grow as the dock comes close, which is what pins the range down for the
stop rule.

Two refinements for real autopilots (docs/estimation.md, "the last half metre"):

* ``docking.terminal_lookahead_m`` L > 0 adds a lateral term: the held heading becomes
  ``psi_d = psi_f - atan(y_hat / L)`` with the estimated lateral offset from the approach line
  ``y_hat = -rho_hat sin(beta_hat - psi_f)``, so an offset left at the start of the terminal phase
  decays over about L of travel instead of carrying the pylon out of the view;
* ``docking.terminal_min_speed_m_s`` floors the speed command below ``docking.stopping_zone_m``
  (until the stop): an autopilot creeps on small speed commands (ArduPilot Rover was measured at
  0.04-0.07 m/s for 6-7 s), which stretches the dead-reckoned last metre.
"""

from __future__ import annotations

import math

import numpy as np

from lqd_hil.config import Config
from lqd_hil.model import wrap_angle

#: Speed below which the heading hold does not scale its steering up further (m/s).
MIN_HOLD_SPEED_M_S = 0.05


def terminal_steering_rad(cfg: Config, x_hat: np.ndarray) -> float | None:
    """The terminal steering angle (rad) at the estimate ``x_hat``, or None when not active."""
    dc = cfg.docking
    if dc.terminal_steering != "heading_hold" or x_hat[0] >= dc.terminal_range_m:
        return None
    psi_f = cfg.controller.final_heading_rad
    psi_d = psi_f
    if dc.terminal_lookahead_m > 0.0:
        y_hat = -float(x_hat[0]) * math.sin(float(x_hat[1]) - psi_f)
        psi_d = psi_f - math.atan(y_hat / dc.terminal_lookahead_m)
    err = wrap_angle(float(x_hat[2]) - psi_d)
    v = max(float(x_hat[3]), MIN_HOLD_SPEED_M_S)
    delta = math.atan(cfg.vehicle.wheelbase_m * err / (v * dc.heading_time_constant_s))
    lim = cfg.vehicle.max_steer_rad
    return min(max(delta, -lim), lim)


def terminal_speed_m_s(cfg: Config, x_hat: np.ndarray, v_cmd_m_s: float) -> float:
    """The speed command with ``docking.terminal_min_speed_m_s`` applied below the stopping zone."""
    dc = cfg.docking
    if dc.terminal_min_speed_m_s <= 0.0 or x_hat[0] >= dc.stopping_zone_m:
        return v_cmd_m_s
    return max(v_cmd_m_s, dc.terminal_min_speed_m_s)
