"""The simulator's Cartesian truth and the polar model of eq. 34 must agree (signs, frames)."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from lqd_hil.config import Config
from lqd_hil.model import DockingModel, h, wrap_angle
from lqd_hil.sim.world import Rover, Sensors, TruePose

CFG = Config()
MODEL = DockingModel.from_config(CFG)
ROVER = Rover(CFG.vehicle.wheelbase_m, CFG.vehicle.speed_time_constant_s, CFG.vehicle.max_steer_rad)


@settings(max_examples=100, deadline=None)
@given(
    st.floats(-7.0, -0.8), st.floats(-3.0, 3.0), st.floats(-1.0, 1.0), st.floats(0.05, 0.4),
    st.floats(-0.25, 0.25), st.floats(0.0, 0.3),
)
def test_cartesian_truth_moves_as_the_polar_model_says(x, y, th, v, delta, vc):
    pose = TruePose(x, y, th, v)
    dt = 1e-4
    nxt = ROVER.step(pose, delta, vc, dt, np.zeros(4), np.random.default_rng(0), substeps=1)
    d = (nxt.polar() - pose.polar()) / dt
    d[1] = wrap_angle(nxt.bearing_rad - pose.bearing_rad) / dt
    expect = MODEL.f(pose.polar(), np.array([delta, vc]))
    assert np.allclose(d, expect, rtol=2e-3, atol=2e-3 * max(1.0, v / pose.range_m))


def test_positive_steering_turns_clockwise_and_target_left_is_positive():
    pose = TruePose(-5.0, 0.0, 0.0, 0.3)
    nxt = ROVER.step(pose, 0.1, 0.3, 0.5, np.zeros(4), np.random.default_rng(0))
    assert nxt.theta_rad < 0.0  # clockwise
    sensors = Sensors(math.radians(30), 0.0, 0.0, 0.0)
    # Heading turned clockwise: the dock now appears to the left, z1 > 0, and equals h(x)[0].
    cam, _, _ = sensors.measure(nxt, np.random.default_rng(0))
    assert cam is not None and cam > 0.0
    assert math.isclose(cam, wrap_angle(h(nxt.polar())[0]), abs_tol=1e-12)


def test_camera_sees_nothing_outside_half_view():
    sensors = Sensors(math.radians(30), 0.0, 0.0, 0.0)
    pose = TruePose(-5.0, 0.0, math.radians(40), 0.3)
    assert sensors.measure(pose, np.random.default_rng(0))[0] is None
