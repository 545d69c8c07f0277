"""Plausibility of telemetry and of a DOCKED (lqd_hil.plausibility), alone and inside the core."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lqd_hil.config import Config
from lqd_hil.docking import EXIT_CODES, Phase, Reason
from lqd_hil.observation import Observation
from lqd_hil.plausibility import (
    DOCK_EVIDENCE_FACTOR,
    PASS_FACTOR,
    PASS_MARGIN_M,
    SPEED_MARGIN,
    YAW_RATE_MARGIN,
    TelemetryCheck,
    TelemetryLimits,
    dock_contradicted,
    drove_past,
)
from lqd_hil.tick import DockingCore

CFG = Config()
V = CFG.vehicle
LIM = TelemetryLimits.from_config(CFG)
TIMEOUT = CFG.docking.telemetry_timeout_s
DT = 0.05


def test_limits_follow_the_vehicle_config():
    assert LIM.max_speed_m_s == pytest.approx(SPEED_MARGIN * V.design_speed_m_s)
    turn = math.tan(V.max_steer_rad) / V.wheelbase_m
    assert LIM.max_yaw_rate(0.3) == pytest.approx(YAW_RATE_MARGIN * 0.3 * turn)
    assert LIM.max_yaw_rate(0.6) == pytest.approx(YAW_RATE_MARGIN * 0.6 * turn)
    assert LIM.max_yaw_rate(0.0) == LIM.max_yaw_rate(V.design_speed_m_s)  # floor at V_s
    assert LIM.max_yaw_rate(None) == LIM.max_yaw_rate(LIM.max_speed_m_s)
    faster = TelemetryLimits.from_config(CFG.replace(vehicle={"design_speed_m_s": 1.0}))
    assert faster.max_speed_m_s == pytest.approx(3.0)


@pytest.mark.parametrize("speed", [-100.0, 5.0, LIM.max_speed_m_s * 1.01, math.nan, math.inf])
def test_impossible_speed_is_not_used_and_counted(speed: float):
    check = TelemetryCheck(LIM, TIMEOUT)
    used = check.check(Observation(t_s=0.1, speed_m_s=speed, heading_rad=0.0, yaw_rate_rad_s=0.0))
    assert used.speed_m_s is None and used.heading_rad == 0.0 and used.yaw_rate_rad_s == 0.0
    assert check.rejected["speed_m_s"] == 1 and check.implausible == ("speed_m_s",)


def test_plausible_telemetry_passes_unchanged():
    check = TelemetryCheck(LIM, TIMEOUT)
    obs = Observation(t_s=0.1, speed_m_s=-0.5, yaw_rate_rad_s=0.9 * LIM.max_yaw_rate(0.5),
                      heading_rad=1.0)
    assert check.check(obs) is obs
    assert sum(check.rejected.values()) == 0 and check.implausible == ()


def test_yaw_rate_limit_is_the_steering_limit_at_the_measured_speed():
    check = TelemetryCheck(LIM, TIMEOUT)
    r = 1.1 * LIM.max_yaw_rate(0.3)
    assert check.check(Observation(t_s=0.1, speed_m_s=0.3, yaw_rate_rad_s=r)).yaw_rate_rad_s is None
    assert check.check(Observation(t_s=0.2, speed_m_s=0.6, yaw_rate_rad_s=r)).yaw_rate_rad_s == r
    assert check.check(Observation(t_s=0.3, speed_m_s=0.3, yaw_rate_rad_s=-50.0)).yaw_rate_rad_s is None
    assert check.rejected["yaw_rate_rad_s"] == 2


def test_heading_jump_beyond_the_yaw_rate_is_rejected_until_time_allows_it():
    check = TelemetryCheck(LIM, TIMEOUT)
    step = LIM.max_yaw_rate(0.3) * DT  # the most the heading can turn in a tick (plus noise)
    h = 3.1
    for k in range(1, 5):  # a plausible turn across +-pi
        h = math.remainder(h + step, 2.0 * math.pi)
        assert check.check(Observation(t_s=k * DT, speed_m_s=0.3, heading_rad=h)).heading_rad == h
    jumped = h + math.radians(90.0)
    assert check.check(Observation(t_s=5 * DT, speed_m_s=0.3, heading_rad=jumped)).heading_rad is None
    assert check.rejected["heading_rad"] == 1
    # a heading that stays there is accepted once the yaw rate could have turned that far
    t_ok = 4 * DT + (math.radians(90.0) - LIM.heading_tolerance_rad) / LIM.max_yaw_rate(0.3)
    assert check.check(Observation(t_s=t_ok + 0.01, speed_m_s=0.3, heading_rad=jumped)).heading_rad == jumped


def test_only_an_implausibility_longer_than_the_timeout_is_persistent():
    check = TelemetryCheck(LIM, TIMEOUT, t0_s=0.0)
    t = 0.0
    for _ in range(3):
        t += DT
        check.check(Observation(t_s=t, speed_m_s=0.3))
    t_good = t
    while t - t_good < TIMEOUT - 1e-9:
        t += DT
        check.check(Observation(t_s=t, speed_m_s=-100.0))
        assert check.persistent(t) == ()
    t += DT
    check.check(Observation(t_s=t, speed_m_s=-100.0))
    assert check.persistent(t) == ("speed_m_s",)
    # a plausible sample (or none at all: staleness is another failsafe) ends it
    check.check(Observation(t_s=t + DT, speed_m_s=None))
    assert check.persistent(t + DT) == ()
    check.restart(10.0)
    check.check(Observation(t_s=10.0 + TIMEOUT, speed_m_s=5.0))
    assert check.persistent(10.0 + TIMEOUT) == ()


def test_dock_contradicted_by_a_recent_far_size_range():
    stop = CFG.docking.stop_range_m
    far = DOCK_EVIDENCE_FACTOR * stop + 0.1
    assert dock_contradicted(CFG, LIM, 5.0, (5.0, 5.0))
    assert dock_contradicted(CFG, LIM, 5.0, (5.0, far))
    assert not dock_contradicted(CFG, LIM, 5.0, (5.0, DOCK_EVIDENCE_FACTOR * stop - 0.01))
    assert not dock_contradicted(CFG, LIM, 5.0, None)
    # the rover may have covered the distance since: the travel at the speed limit is allowed
    near = DOCK_EVIDENCE_FACTOR * stop + 0.5 * LIM.max_speed_m_s - 0.01
    assert not dock_contradicted(CFG, LIM, 5.0, (4.5, near))
    assert dock_contradicted(CFG, LIM, 5.0, (4.5, far + 0.5 * LIM.max_speed_m_s))
    assert not dock_contradicted(CFG, LIM, 5.0, (2.0, 5.0))  # too old to be evidence


def _core(x0: tuple[float, ...]) -> DockingCore:
    return DockingCore(CFG, np.array(x0), 0.0)


def test_core_refuses_a_dock_the_camera_contradicts():
    """The estimate crosses the stop range while the camera's size range says 4 m: ABORTED
    estimate_inconsistent (exit 14); the same ticks with a near size range dock."""
    results = {}
    for r_cam in (4.0, 0.35):
        core = _core((0.36, 0.0, 0.0, 0.3))
        t = 0.0
        while not core.phase.terminal and t < 2.0:
            t += DT
            core.tick(Observation(t_s=t, bearing_rad=0.0, bearing_t_s=t, heading_rad=0.0,
                                  speed_m_s=0.3, range_m=r_cam, target_seen=True))
        results[r_cam] = (core.phase, core.state.reason)
    assert results[4.0] == (Phase.ABORTED, Reason.ESTIMATE_INCONSISTENT)
    assert results[0.35] == (Phase.DOCKED, Reason.NONE)
    assert EXIT_CODES[(Phase.ABORTED, Reason.ESTIMATE_INCONSISTENT)] == 14


def test_drove_past_when_the_distance_since_the_last_size_range_exceeds_it():
    limit = PASS_FACTOR * 0.4 + PASS_MARGIN_M
    assert not drove_past((1.0, 0.4), 2.0, 2.0 + limit - 0.01)
    assert drove_past((1.0, 0.4), 2.0, 2.0 + limit + 0.01)
    assert not drove_past(None, 0.0, 100.0)
    assert not drove_past((1.0, math.nan), 0.0, 100.0)


def test_core_stops_when_it_drives_past_the_pylon_blind():
    """The camera's last size range says 0.1 m, then the pylon is gone (below the image) while
    the estimate still believes 1.2 m: the core keeps approaching until the distance driven since
    that frame (0.6 m/s measured, integrated) exceeds 1.5 x 0.1 + 0.3 = 0.45 m, then STOPS with
    passed_abeam (exit 12) instead of driving on and later reporting DOCKED behind the pylon.
    An estimate that agrees with the camera (0.45 m both) docks on the same ticks."""
    outcomes = {}
    for rho0, r_cam in ((1.2, 0.1), (0.45, 0.45)):
        core = _core((rho0, 0.0, 0.0, 0.6))
        t, seen_at = 0.0, None
        while not core.phase.terminal and t < 6.0:
            t += DT
            first = seen_at is None
            core.tick(Observation(t_s=t, bearing_rad=0.0 if first else None,
                                  bearing_t_s=t if first else None, heading_rad=0.0,
                                  speed_m_s=0.6, range_m=r_cam if first else None,
                                  target_seen=first))
            seen_at = seen_at if seen_at is not None else t
        outcomes[rho0] = (core.phase, core.state.reason, core.state.t_phase_s - seen_at)
    phase, reason, after_s = outcomes[1.2]
    assert (phase, reason) == (Phase.STOPPED, Reason.PASSED_ABEAM)
    assert 0.45 / 0.6 <= after_s <= 0.45 / 0.6 + 2 * DT  # stopped as soon as the rule allows
    assert outcomes[0.45][:2] == (Phase.DOCKED, Reason.NONE)
    assert EXIT_CODES[(Phase.STOPPED, Reason.PASSED_ABEAM)] == 12


def test_core_does_not_use_impossible_telemetry_and_aborts_when_it_persists():
    core = _core((4.0, 0.0, 0.0, 0.3))
    t = 0.0
    first_bad = None
    while not core.phase.terminal and t < 3.0:
        t += DT
        bad = t > 1.0
        if bad and first_bad is None:
            first_bad = t
        res = core.tick(Observation(t_s=t, bearing_rad=0.0, bearing_t_s=t, heading_rad=0.0,
                                    speed_m_s=-100.0 if bad else 0.3,
                                    yaw_rate_rad_s=-50.0 if bad else 0.0, target_seen=True))
        assert res.used is not None
        if bad:
            assert res.used.speed_m_s is None and res.used.yaw_rate_rad_s is None
            assert res.z[2] is None  # not in the filter's measurement either
        assert abs(res.u[0]) <= V.max_steer_rad and 0.0 <= res.u[1] <= V.design_speed_m_s
    assert first_bad is not None
    assert (core.phase, core.state.reason) == (Phase.ABORTED, Reason.TELEMETRY_IMPLAUSIBLE)
    assert TIMEOUT < core.state.t_phase_s - first_bad + DT <= TIMEOUT + DT + 1e-9
    assert core.estimate.x[0] > 2.0  # the range estimate did not collapse
    assert EXIT_CODES[(Phase.ABORTED, Reason.TELEMETRY_IMPLAUSIBLE)] == 13


def test_core_command_is_clamped_to_the_vehicle_limits():
    core = _core((4.0, 0.0, 0.0, 0.3))
    u = core._limited(np.array([1.0, 5.0]))
    assert u.tolist() == [V.max_steer_rad, V.design_speed_m_s]
    assert core._limited(np.array([-1.0, -0.2])).tolist() == [-V.max_steer_rad, 0.0]
    ok = np.array([0.1, 0.2])
    assert core._limited(ok) is ok
