"""Property tests for lqd_hil.link.frames: round trips and the signs of docs/frames.md."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lqd_hil.link import frames as fr

angles = st.floats(-20.0, 20.0, allow_nan=False)
coords = st.floats(-100.0, 100.0, allow_nan=False)
speeds = st.floats(0.01, 3.0)
deltas = st.floats(-fr.DEFAULT_MAX_STEER_RAD, fr.DEFAULT_MAX_STEER_RAD)
settings.register_profile("link", max_examples=200, deadline=None, derandomize=True)
settings.load_profile("link")


def angle_diff(a: float, b: float) -> float:
    return abs(fr.wrap_angle(a - b))


@given(st.floats(-1e6, 1e6, allow_nan=False))
def test_wrap_angle_range_and_equivalence(a: float) -> None:
    w = fr.wrap_angle(a)
    assert -math.pi <= w < math.pi
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-6)
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-6)


def test_wrap_angle_edges() -> None:
    assert fr.wrap_angle(math.pi) == -math.pi
    assert fr.wrap_angle(-math.pi) == -math.pi
    assert fr.wrap_angle(math.nextafter(-math.pi, -math.inf)) == -math.pi  # +pi without the guard
    assert fr.wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)


@given(angles, angles)
def test_heading_round_trip(yaw: float, alpha: float) -> None:
    psi = fr.yaw_ned_to_dock_heading(yaw, alpha)
    assert angle_diff(fr.dock_heading_to_yaw_ned(psi, alpha), yaw) < 1e-9


@given(st.floats(-10, 10))
def test_yaw_rate_round_trip_and_sign(r: float) -> None:
    assert fr.dock_yaw_rate_to_ned(fr.yaw_rate_ned_to_dock(r)) == r
    # clockwise in NED is clockwise in the dock frame too, i.e. a negative CCW rate
    if r > 0:
        assert fr.yaw_rate_ned_to_dock(r) < 0


def test_yaw_rate_matches_heading_derivative() -> None:
    alpha, yaw, r, dt = 0.7, -2.0, 0.3, 1e-6
    psi0 = fr.yaw_ned_to_dock_heading(yaw, alpha)
    psi1 = fr.yaw_ned_to_dock_heading(yaw + r * dt, alpha)
    assert fr.wrap_angle(psi1 - psi0) / dt == pytest.approx(fr.yaw_rate_ned_to_dock(r), rel=1e-6)


@given(coords, coords, angles)
def test_position_round_trip_and_isometry(dn: float, de: float, alpha: float) -> None:
    x, y = fr.ned_offset_to_dock_xy(dn, de, alpha)
    assert math.hypot(x, y) == pytest.approx(math.hypot(dn, de), abs=1e-9)
    dn2, de2 = fr.dock_xy_to_ned_offset(x, y, alpha)
    assert dn2 == pytest.approx(dn, abs=1e-9)
    assert de2 == pytest.approx(de, abs=1e-9)


@given(coords, coords, angles, coords, coords, angles)
def test_pose_round_trip(
    n: float, e: float, yaw: float, pn: float, pe: float, alpha: float
) -> None:
    if math.hypot(n - pn, e - pe) < 1e-3:
        return  # beta undefined at the pylon
    pose = fr.ned_to_dock_pose(n, e, yaw, pn, pe, alpha)
    n2, e2, yaw2 = fr.dock_pose_to_ned(pose, pn, pe, alpha)
    assert n2 == pytest.approx(n, abs=1e-8)
    assert e2 == pytest.approx(e, abs=1e-8)
    assert angle_diff(yaw2, yaw) < 1e-9


@given(coords, coords, angles, coords, coords, angles)
def test_camera_bearing_equals_beta_minus_psi(
    n: float, e: float, yaw: float, pn: float, pe: float, alpha: float
) -> None:
    """z1 = beta - psi (dock frame) is the same number as the camera's bearing from NED truth."""
    if math.hypot(n - pn, e - pe) < 1e-3:
        return
    pose = fr.ned_to_dock_pose(n, e, yaw, pn, pe, alpha)
    truth = fr.bearing_left_from_ned(n, e, yaw, pn, pe)
    assert angle_diff(pose.bearing_left_rad, truth) < 1e-9


def test_default_scene_signs() -> None:
    """The paper's start: vehicle 5 m south of a north-facing dock, facing it."""
    pose = fr.ned_to_dock_pose(0.0, 0.0, 0.0, 5.0, 0.0, 0.0)
    assert pose.rho_m == pytest.approx(5.0)
    assert pose.beta_rad == pytest.approx(0.0)
    assert pose.psi_rad == pytest.approx(0.0)
    x, y = fr.ned_offset_to_dock_xy(-5.0, 0.0, 0.0)
    assert (x, y) == pytest.approx((-5.0, 0.0))  # south of the dock = behind it, x < 0


def test_south_east_of_dock_sees_it_left_of_the_axis() -> None:
    """South-east of a north-facing dock: y < 0 (right of +x), beta > 0, and facing north the
    pylon appears left of the image centre."""
    x, y = fr.ned_offset_to_dock_xy(-5.0, 1.0, 0.0)
    assert x < 0 and y < 0
    pose = fr.ned_to_dock_pose(0.0, 1.0, 0.0, 5.0, 0.0, 0.0)
    assert pose.beta_rad > 0
    assert pose.bearing_left_rad > 0
    assert fr.bearing_left_from_ned(0.0, 1.0, 0.0, 5.0, 0.0) > 0


def test_heading_signs() -> None:
    """Yawing right of a north dock axis (yaw_ned > 0) is a negative (clockwise) dock heading."""
    assert fr.yaw_ned_to_dock_heading(0.2, 0.0) == pytest.approx(-0.2)
    # an east-facing dock (alpha = 90 deg): a vehicle facing east has psi = 0
    assert fr.yaw_ned_to_dock_heading(math.pi / 2, math.pi / 2) == pytest.approx(0.0)
    # ... and a vehicle west of it (dn = 0, de = -4) is behind it: x = -4, y = 0
    assert fr.ned_offset_to_dock_xy(0.0, -4.0, math.pi / 2) == pytest.approx((-4.0, 0.0))


@given(angles, st.floats(-1.5, 1.5))
def test_line_of_sight_azimuth_inverts_bearing(yaw: float, bearing: float) -> None:
    az = fr.line_of_sight_azimuth_ned(yaw, bearing)
    assert angle_diff(fr.wrap_angle(yaw - az), bearing) < 1e-9


@given(coords, coords, angles)
def test_line_of_sight_at_acquisition_puts_vehicle_on_the_axis(
    n: float, e: float, yaw: float
) -> None:
    """With alpha = line of sight, the vehicle starts on the dock centreline: beta = 0."""
    pn, pe = 7.0, -3.0
    if math.hypot(n - pn, e - pe) < 1e-3:
        return
    bearing = fr.bearing_left_from_ned(n, e, yaw, pn, pe)
    alpha = fr.line_of_sight_azimuth_ned(yaw, bearing)
    pose = fr.ned_to_dock_pose(n, e, yaw, pn, pe, alpha)
    assert abs(pose.beta_rad) < 1e-7


@given(deltas, speeds)
def test_steering_round_trip_and_sign(delta: float, v: float) -> None:
    r = fr.yaw_rate_from_steering(delta, v)
    assert r == pytest.approx(v / fr.DEFAULT_WHEELBASE_M * math.tan(delta))
    if delta > 1e-9:
        assert r > 0  # positive delta turns clockwise (right) in NED
        assert fr.yaw_rate_ned_to_dock(r) < 0  # psi_dot = -(V/l_a) tan(delta), eq. 34
    assert fr.steering_from_yaw_rate(r, v) == pytest.approx(delta, abs=1e-12)


def test_steering_inverse_rejects_standstill() -> None:
    with pytest.raises(ValueError, match="too small"):
        fr.steering_from_yaw_rate(0.1, 0.0)
    with pytest.raises(ValueError, match="pi/2"):
        fr.yaw_rate_from_steering(math.pi / 2, 1.0)


@given(st.floats(-10, 10), st.floats(0.05, 10))
def test_thrust_clamp_and_round_trip(v: float, wp: float) -> None:
    t = fr.thrust_from_speed(v, wp)
    assert -1.0 <= t <= 1.0
    if abs(v) <= wp:
        assert fr.speed_from_thrust(t, wp) == pytest.approx(v, rel=1e-12, abs=1e-12)
    else:
        assert t == math.copysign(1.0, v)
        assert abs(fr.speed_from_thrust(t, wp)) == pytest.approx(wp)


@pytest.mark.parametrize(
    "call",
    [
        lambda: fr.wrap_angle(math.nan),
        lambda: fr.yaw_ned_to_dock_heading(math.inf, 0.0),
        lambda: fr.ned_offset_to_dock_xy(0.0, math.nan, 0.0),
        lambda: fr.yaw_rate_from_steering(0.1, math.nan),
        lambda: fr.thrust_from_speed(math.inf, 1.0),
        lambda: fr.thrust_from_speed(0.3, 0.0),
        lambda: fr.thrust_from_speed(0.3, -1.0),
        lambda: fr.yaw_rate_from_steering(0.1, 1.0, wheelbase_m=0.0),
    ],
)
def test_non_finite_and_non_positive_inputs_raise(call) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError):
        call()
