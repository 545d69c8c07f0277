"""Terminal heading hold: activation, sign (eq. 34), decay rate, saturation, use in the tick."""

import math

import numpy as np
import pytest

from lqd_hil.config import Config
from lqd_hil.observation import Observation
from lqd_hil.terminal import MIN_HOLD_SPEED_M_S, terminal_speed_m_s, terminal_steering_rad
from lqd_hil.tick import DockingCore

HOLD = Config().replace(docking={"terminal_steering": "heading_hold", "terminal_range_m": 1.0,
                                 "heading_time_constant_s": 0.5, "terminal_lookahead_m": 0.0})


def test_inactive_above_range_or_when_disabled():
    x = np.array([1.2, 0.0, 0.05, 0.3])
    assert terminal_steering_rad(HOLD, x) is None
    assert terminal_steering_rad(Config().replace(docking={"terminal_steering": "controller"}),
                                 np.array([0.5, 0.0, 0.05, 0.3])) is None


def test_heading_decays_with_the_time_constant():
    cfg, l_a = HOLD, HOLD.vehicle.wheelbase_m
    x = np.array([0.8, 0.0, 0.04, 0.3])
    delta = terminal_steering_rad(cfg, x)
    assert delta is not None and delta > 0.0  # positive delta turns clockwise (psi decreases)
    psi_dot = -(x[3] / l_a) * math.tan(delta)  # eq. 34
    assert psi_dot == pytest.approx(-x[2] / cfg.docking.heading_time_constant_s, rel=1e-12)


def test_final_heading_offset_and_wrap():
    cfg = HOLD.replace(controller={"final_heading_deg": 179.0})
    x = np.array([0.5, 0.0, -math.radians(179.0), 0.3])  # 2 deg past psi_f across +-pi
    delta = terminal_steering_rad(cfg, x)
    assert delta is not None and delta > 0.0
    psi_dot = -(x[3] / cfg.vehicle.wheelbase_m) * math.tan(delta)
    assert psi_dot == pytest.approx(-math.radians(2.0) / 0.5, rel=1e-9)


def test_saturates_and_survives_zero_speed():
    x = np.array([0.5, 0.0, 0.5, 0.0])
    delta = terminal_steering_rad(HOLD, x)
    assert delta == pytest.approx(HOLD.vehicle.max_steer_rad)
    small = np.array([0.5, 0.0, 1e-3, 0.0])
    expect = math.atan(HOLD.vehicle.wheelbase_m * 1e-3 / (MIN_HOLD_SPEED_M_S * 0.5))
    assert terminal_steering_rad(HOLD, small) == pytest.approx(expect, rel=1e-12)


def test_tick_uses_heading_hold_below_terminal_range_and_keeps_speed_command():
    x0 = np.array([0.9, 0.0, 0.03, 0.3])
    obs = Observation.from_z(0.0, (-0.03, 0.03, 0.3))
    hold = DockingCore(HOLD, x0).tick(obs)
    plain = DockingCore(HOLD.replace(docking={"terminal_steering": "controller"}), x0).tick(obs)
    expect = terminal_steering_rad(HOLD, hold.estimate.x)
    assert expect is not None and hold.u[0] == pytest.approx(expect, rel=1e-12)
    assert hold.u[1] == plain.u[1]
    assert hold.u[0] != plain.u[0]


def test_lateral_term_steers_towards_the_approach_line():
    """Left of the line (y > 0, so beta < 0: the dock is to the right) the held heading turns
    right (clockwise, psi_d < psi_f) by atan(y / L); on the line it is the plain heading hold."""
    lat = HOLD.replace(docking={"terminal_lookahead_m": 2.0, "terminal_range_m": 3.0})
    rho, beta = 2.0, -math.radians(6.0)
    y = -rho * math.sin(beta)
    x = np.array([rho, beta, 0.0, 0.3])
    delta = terminal_steering_rad(lat, x)
    assert delta is not None and delta > 0.0  # turns clockwise, towards the line
    psi_dot = -(x[3] / lat.vehicle.wheelbase_m) * math.tan(delta)
    psi_d = -math.atan(y / 2.0)
    assert psi_dot == pytest.approx(-(0.0 - psi_d) / 0.5, rel=1e-9)
    on_line = np.array([rho, 0.0, 0.02, 0.3])
    assert terminal_steering_rad(lat, on_line) == pytest.approx(terminal_steering_rad(HOLD.replace(
        docking={"terminal_range_m": 3.0}), on_line), rel=1e-12)


def test_speed_floor_applies_inside_the_stopping_zone_only():
    """The creep floor begins at ``stopping_zone_m``: 1 cm outside the command is kept, 1 cm
    inside a smaller command is raised to ``terminal_min_speed_m_s``."""
    dc = HOLD.docking
    floor = dc.terminal_min_speed_m_s
    assert floor > 0.0
    slow = 0.5 * floor
    outside = np.array([dc.stopping_zone_m + 0.01, 0.0, 0.0, 0.1])
    inside = np.array([dc.stopping_zone_m - 0.01, 0.0, 0.0, 0.1])
    assert terminal_speed_m_s(HOLD, outside, slow) == slow
    assert terminal_speed_m_s(HOLD, inside, slow) == floor
    assert terminal_speed_m_s(HOLD, inside, 2.0 * floor) == 2.0 * floor
