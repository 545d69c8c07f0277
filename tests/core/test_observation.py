"""The observation seam: its record, the travel-offset tracker, and how the core turns an
observation into the filter's measurement (latency, mounting offset, edge of view, target lost)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lqd_hil.config import Config
from lqd_hil.docking import Phase, Reason
from lqd_hil.observation import Observation, TravelOffsetTracker
from lqd_hil.tick import DockingCore

X0 = np.array([4.0, 0.0, 0.0, 0.3])


def test_observation_round_trips_through_its_dict_and_rejects_unknown_keys():
    obs = Observation(t_s=1.5, bearing_rad=0.01, bearing_t_s=1.35, heading_rad=-0.2,
                      heading_at_bearing_rad=-0.19, yaw_rate_rad_s=0.05, speed_m_s=0.3,
                      track_offset_rad=0.02, range_m=None, target_seen=True)
    assert Observation.from_dict(obs.to_dict()) == obs
    assert Observation(t_s=0.0, speed_m_s=math.nan).to_dict()["speed_m_s"] is None
    with pytest.raises(ValueError, match="unknown keys"):
        Observation.from_dict({**obs.to_dict(), "yaw": 1.0})
    with pytest.raises(ValueError, match="t_s"):
        Observation.from_dict({"bearing_rad": 0.0})


def _straight(tracker: TravelOffsetTracker, course_ned: float, yaw_ned: float, n: int = 40,
              speed: float = 0.3, dt: float = 0.05) -> None:
    for k in range(n):
        d = speed * dt * k
        tracker.add(k * dt, d * math.cos(course_ned), d * math.sin(course_ned), yaw_ned)


@pytest.mark.parametrize("course_deg", [30.0, 179.5, -179.5, -90.0])
def test_tracker_measures_yaw_minus_course(course_deg):
    """Dock frame: o = psi_travel - psi_body = (alpha - course) - (alpha - yaw) = yaw - course."""
    t = TravelOffsetTracker(chord_m=0.3)
    course = math.radians(course_deg)
    yaw = course + math.radians(-1.5)  # travel 1.5 deg clockwise of the body: o = -1.5 deg
    _straight(t, course, math.remainder(yaw, 2 * math.pi))
    off = t.offset(39 * 0.05)
    assert off is not None and math.degrees(off) == pytest.approx(-1.5, abs=1e-9)


def test_tracker_needs_a_chord_and_fresh_samples():
    t = TravelOffsetTracker(chord_m=0.3)
    _straight(t, 0.0, 0.0, n=10)  # 0.135 m: shorter than the chord
    assert t.offset(0.45) is None
    _straight(t := TravelOffsetTracker(chord_m=0.3), 0.0, 0.0, n=40)
    assert t.offset(1.95) is not None
    assert t.offset(1.95 + 0.6) is None  # newest sample 0.6 s old
    t.add(5.0, math.nan, 0.0, 0.0)  # ignored
    t.add(1.0, 0.0, 0.0, 0.0)  # out of order: ignored
    assert t.offset(1.95) is not None


def test_tracker_forgets_samples_older_than_its_window():
    t = TravelOffsetTracker(chord_m=0.3, max_age_s=3.0)
    _straight(t, 0.0, 0.0, n=20)  # 0.285 m in 1 s
    t.add(10.0, 0.30, 0.0, 0.0)  # much later: the early samples are gone
    assert t.offset(10.0) is None


def test_tracker_restarts_at_a_position_the_vehicle_cannot_have_reached():
    """A garbage LOCAL_POSITION_NED (north -10000 m for a while, the fuzzer's case) spans no chord:
    while it lasts there is no offset, and after it the track starts over from the true positions
    (the chord from the last true sample before it would be a fair offset; one from the garbage
    pointed ~180 deg away and once gave a false DOCKED)."""
    t = TravelOffsetTracker(chord_m=0.3, max_speed_m_s=0.9)
    _straight(t, 0.0, 0.0, n=40)  # 0.585 m north in 1.95 s
    assert t.offset(1.95) == pytest.approx(0.0, abs=1e-9)
    for k in range(40, 60):  # 1 s of garbage north, true east
        t.add(k * 0.05, -10000.0, 0.0, 0.0)
        assert t.offset(k * 0.05) is None
    assert t.restarts == 1
    for k in range(60, 64):  # the true track again: too short a chord since the restart
        t.add(k * 0.05, 0.3 * 0.05 * k, 0.0, 0.0)
        assert t.offset(k * 0.05) is None
    assert t.restarts == 2
    many = TravelOffsetTracker(chord_m=0.3, max_speed_m_s=0.9)
    for k in range(40):  # garbage every sample: no offset ever
        many.add(k * 0.05, (-1) ** k * 1e4, 0.0, 0.0)
        assert many.offset(k * 0.05) is None
    unbounded = TravelOffsetTracker(chord_m=0.3)  # the default speed limit: none
    _straight(unbounded, 0.0, 0.0, n=40)
    unbounded.add(2.0, -10000.0, 0.0, 0.0)
    assert unbounded.offset(2.0) is not None and unbounded.restarts == 0


def test_tracker_restarts_at_a_yaw_the_vehicle_cannot_have_turned_to():
    """A garbage yaw (the fuzzer's 124 rad for 0.5 s) in the chord's mean yaw gave a wrong offset
    for the next 3 s; a turn faster than the yaw-rate limit now restarts the track."""
    t = TravelOffsetTracker(chord_m=0.3, max_speed_m_s=0.9, max_yaw_rate_rad_s=1.0)
    _straight(t, 0.0, 0.0, n=40)
    assert t.offset(1.95) == pytest.approx(0.0, abs=1e-9)
    t.add(2.0, 0.3 * 2.0, 0.0, 124.0)  # 124 rad = -1.66 rad after wrapping: a 95 deg jump
    assert t.restarts == 1 and t.offset(2.0) is None
    slow = TravelOffsetTracker(chord_m=0.3, max_speed_m_s=0.9, max_yaw_rate_rad_s=1.0)
    _straight(slow, 0.0, 0.0, n=40)
    slow.add(2.0, 0.3 * 2.0, 0.0, 0.04)  # 0.04 rad in 0.05 s: within 1 rad/s + 5 deg
    assert slow.restarts == 0 and slow.offset(2.0) is not None


def _core(**kw: object) -> DockingCore:
    return DockingCore(Config().replace(**kw), X0, 0.0)  # type: ignore[arg-type]


def test_camera_row_moves_the_bearing_to_the_tick_by_the_body_turn_and_the_line_of_sight():
    core = _core()
    est = core.estimate
    b = math.radians(5.0)
    turned = math.radians(4.0)  # the body turned 4 deg left since the frame was exposed
    obs = Observation(t_s=1.0, bearing_rad=b, bearing_t_s=0.85, heading_rad=turned,
                      heading_at_bearing_rad=0.0, speed_m_s=0.3)
    z1 = core.z(obs, est)[0]
    x = est.x
    beta_dot = 0.3 / x[0] * math.sin(x[1] - x[2])
    assert z1 == pytest.approx(b - turned + beta_dot * 0.15, abs=1e-12)
    # a left turn moves the pylon right in the image: the corrected bearing is smaller
    assert z1 < b
    # no exposure information: the bearing as it came
    assert core.z(Observation(t_s=1.0, bearing_rad=b, heading_rad=turned), est)[0] == b


def test_camera_row_adds_the_mounting_offset_and_drops_the_edge_of_the_view_and_old_frames():
    est = _core().estimate
    mounted = _core(camera={"mount_yaw_deg": 1.5})
    b = math.radians(10.0)
    assert mounted.z(Observation(t_s=0.0, bearing_rad=b), est)[0] == pytest.approx(
        b + math.radians(1.5), abs=1e-12)
    core = _core()  # half view 30 deg, edge margin 3 deg
    assert core.z(Observation(t_s=0.0, bearing_rad=math.radians(26.9)), est)[0] is not None
    assert core.z(Observation(t_s=0.0, bearing_rad=math.radians(27.1)), est)[0] is None
    assert core.z(Observation(t_s=0.0, bearing_rad=math.radians(-27.1)), est)[0] is None
    old = Observation(t_s=1.0, bearing_rad=0.0, bearing_t_s=0.4)  # 0.6 s old
    assert core.z(old, est)[0] is None
    future = Observation(t_s=1.0, bearing_rad=0.0, bearing_t_s=1.2)
    assert core.z(future, est)[0] is None


def test_target_lost_is_the_cores_rule_in_approach_only():
    cfg = Config()
    timeout = cfg.docking.target_lost_timeout_s
    core = DockingCore(cfg, X0, 0.0)
    t = 0.0
    while t < timeout - 0.05:
        t += 0.05
        core.tick(Observation(t_s=t, heading_rad=0.0, speed_m_s=0.3))
    assert core.phase == Phase.APPROACH
    core.tick(Observation(t_s=t + 0.1, heading_rad=0.0, speed_m_s=0.3))
    assert core.phase == Phase.ABORTED and core.state.reason == Reason.TARGET_LOST
    # seen again in time: no abort
    core = DockingCore(cfg, X0, 0.0)
    for k in range(1, 60):
        seen = k % 10 == 0
        core.tick(Observation(t_s=0.05 * k, bearing_rad=0.0 if seen else None,
                              heading_rad=0.0, speed_m_s=0.3, target_seen=seen))
    assert core.phase == Phase.APPROACH
    # in the stopping zone the pylon may leave the view
    core = DockingCore(cfg, np.array([0.45, 0.0, 0.0, 0.1]), 0.0)
    for k in range(1, 40):
        core.tick(Observation(t_s=0.05 * k, heading_rad=0.0, speed_m_s=0.1))
    assert core.state.reason != Reason.TARGET_LOST


def test_the_config_decides_how_measured_rates_are_used():
    """The same observation with another runtime.use_measured_* is a different prediction."""
    obs = [Observation(t_s=0.05 * k, bearing_rad=0.0, heading_rad=0.0, yaw_rate_rad_s=0.2,
                       speed_m_s=0.6, target_seen=True) for k in range(1, 21)]
    runs = {}
    for rate in (True, False):
        for speed in (True, False):
            core = _core(runtime={"use_measured_yaw_rate": rate, "use_measured_speed": speed})
            for o in obs:
                res = core.tick(o)
            runs[rate, speed] = res.estimate.x.copy()
    assert len({tuple(v) for v in runs.values()}) == 4


@pytest.mark.parametrize(("scale", "offset_deg_s", "agrees"), [
    (1.0, 0.0, True), (1.0, 0.8, True),  # a bias the gyro-bias state takes up
    (-1.0, 0.0, False), (3.0, 0.0, False), (0.0, 0.0, False),  # wrong sign, scale, stuck
])
def test_a_yaw_rate_that_disagrees_with_the_heading_is_not_used(scale, offset_deg_s, agrees):
    from lqd_hil.tick import YawRateCheck

    check = YawRateCheck()
    ok = True
    for k in range(100):
        t = 0.05 * k
        rate = 0.3 * math.cos(0.8 * t)  # a swerve of about +-20 deg
        heading = 0.3 / 0.8 * math.sin(0.8 * t)
        ok = check.update(t, heading, scale * rate + math.radians(offset_deg_s))
    assert ok is agrees and (check.disagreements > 0) is not agrees


def test_the_speed_state_follows_an_overshooting_autopilot():
    """ArduPilot delivers 0.62 m/s for a 0.3 m/s command at start: the estimate (and so the
    controller's linearisation) uses what the rover does, not the model's first-order response."""
    core = _core()
    for k in range(1, 40):
        res = core.tick(Observation(t_s=0.05 * k, bearing_rad=0.0, heading_rad=0.0,
                                    speed_m_s=0.62, target_seen=True))
    assert res.estimate.x[3] == pytest.approx(0.62, abs=0.02)
    assert res.u[1] <= Config().vehicle.design_speed_m_s
