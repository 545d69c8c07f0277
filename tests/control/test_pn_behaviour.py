"""The PN feedforward judged by what it does, not by its formula.

Proportional navigation exists to null the line-of-sight rate (docs/paper.md, "What the paper does
not give"). Closed loop on the true rover (the offline simulator's kinematics, no noise, the
controller fed the true state) from a few starts inside ``pn_range_m`` with the pylon off to one
side: the line of sight, measured from the positions as atan2 of the offset to the pylon, turns
less with PN than without (measured: 0.44-0.58 times as fast). A feedforward of the wrong sign
turns it 4-6 times faster than none.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from lqd_hil.config import Config
from lqd_hil.control.controllers import make_controller
from lqd_hil.estimation.estimate import Estimate
from lqd_hil.sim.world import Rover, TruePose

#: Starts: (lateral offset m, heading rad) at 1.4 m behind the pylon (inside pn_range_m = 1.5 m).
STARTS = [(0.2, 0.0), (0.2, -0.2), (0.4, 0.0)]
#: A small, fixed uncertainty (the test is about the feedforward, not the dual term).
S = np.linalg.cholesky(np.diag([0.01, 1e-4, 1e-4, 1e-4]))


def _line_of_sight_rad(pose: TruePose) -> float:
    """Direction from the rover to the pylon at the origin (counter-clockwise from +x)."""
    return math.atan2(-pose.y_m, -pose.x_m)


def _mean_line_of_sight_rate(pn: bool, y0_m: float, theta0_rad: float) -> float:
    """Mean |d(line of sight)/dt| (rad/s) from the start until 0.5 m from the pylon."""
    cfg = Config().replace(controller={"pn_feedforward": pn})
    assert cfg.controller.pn_range_m > 1.4
    controller = make_controller(cfg)
    v = cfg.vehicle
    rover = Rover(v.wheelbase_m, v.speed_time_constant_s, v.max_steer_rad)
    pose = TruePose(-1.4, y0_m, theta0_rad, v.design_speed_m_s)
    dt = cfg.controller.dt_s
    rng = np.random.default_rng(0)  # unused: no process noise
    rates = []
    for k in range(400):
        if math.hypot(pose.x_m, pose.y_m) < 0.5:
            break
        out = controller.step(Estimate(pose.polar(), S, k * dt, True))
        los = _line_of_sight_rad(pose)
        pose = rover.step(pose, float(out.u[0]), float(out.u[1]), dt, np.zeros(4), rng)
        turned = (_line_of_sight_rad(pose) - los + math.pi) % (2 * math.pi) - math.pi
        rates.append(abs(turned) / dt)
    assert len(rates) > 10 and math.hypot(pose.x_m, pose.y_m) < 0.5, "did not close in"
    return float(np.mean(rates))


@pytest.mark.parametrize(("y0_m", "theta0_rad"), STARTS)
def test_pn_reduces_the_line_of_sight_rate(y0_m: float, theta0_rad: float) -> None:
    with_pn = _mean_line_of_sight_rate(True, y0_m, theta0_rad)
    without = _mean_line_of_sight_rate(False, y0_m, theta0_rad)
    assert with_pn < 0.85 * without, (with_pn, without)
