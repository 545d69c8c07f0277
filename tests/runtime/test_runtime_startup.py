"""The live runtime's start-up (WAIT_LINK, WAIT_TARGET) in simulated time against the fake link."""

from __future__ import annotations

import math

import pytest
from runtime_fakes import (
    INF,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MODE_GUIDED,
    MODE_HOLD,
    ROVER_PARAMS,
    T0_S,
    TOO_FAST,
    assert_ends_with_stop_and_hold,
    make_rig,
)

from lqd_hil.config import Config
from lqd_hil.docking import EXIT_CODES, Phase, Reason

EPS = 1e-6
GUIDED_REFUSAL = "Mode change to GUIDED failed: requires position"
ARM_REFUSAL = "PreArm: AHRS: waiting for home"


def test_guided_refused_aborts_with_autopilot_refused_and_its_reason():
    # mode_timeout_s below the 1 s retry interval: one attempt (ArduPilotRover retries on the
    # wall clock, which simulated time does not move)
    cfg = Config().replace(link={"mode_timeout_s": 0.5})
    rig = make_rig(cfg, refuse_modes={MODE_GUIDED: GUIDED_REFUSAL})
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.AUTOPILOT_REFUSED), out.summary()
    assert out.exit_code == EXIT_CODES[(Phase.ABORTED, Reason.AUTOPILOT_REFUSED)] == 11
    assert GUIDED_REFUSAL in out.message and "MAV_RESULT_FAILED" in out.message
    conn = rig.conn
    assert [s.mode_requested for s in conn.mode_requests()] == [MODE_GUIDED, MODE_HOLD]
    assert not any(s.command == MAV_CMD_COMPONENT_ARM_DISARM for s in conn.sent)
    assert all(s.is_stop for s in conn.setpoints())
    assert_ends_with_stop_and_hold(conn)
    assert not rig.world.armed


def test_arming_refused_aborts_with_autopilot_refused():
    cfg = Config().replace(link={"arm_timeout_s": 0.5})
    rig = make_rig(cfg, refuse_arm=ARM_REFUSAL)
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.AUTOPILOT_REFUSED), out.summary()
    assert ARM_REFUSAL in out.message
    assert [s.params[0] for s in rig.conn.sent if s.command == MAV_CMD_COMPONENT_ARM_DISARM] == [1.0]
    assert all(s.is_stop for s in rig.conn.setpoints())
    assert_ends_with_stop_and_hold(rig.conn)
    assert rig.world.mode == MODE_HOLD and not rig.world.armed


def test_no_heartbeat_aborts_with_link_lost_after_connect_timeout():
    cfg = Config().replace(link={"connect_timeout_s": 4.0})
    rig = make_rig(cfg, heartbeat_gap=[(-INF, INF)])
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.LINK_LOST), out.summary()
    assert out.exit_code == EXIT_CODES[(Phase.ABORTED, Reason.LINK_LOST)] == 6
    assert "HEARTBEAT" in out.message
    assert rig.runtime.clock() == pytest.approx(T0_S + 4.0)
    assert rig.conn.sent == []  # without a heartbeat there is no target to send to


@pytest.mark.parametrize("failures", [2, 1000])
def test_a_link_that_does_not_open_is_retried_until_connect_timeout(failures):
    cfg = Config().replace(link={"connect_timeout_s": 4.0})
    rig = make_rig(cfg, open_failures=failures, stop_at_s=T0_S + 5.0)
    out = rig.run()
    if failures == 2:  # opens at the third attempt, 1 s later (retries every 0.5 s)
        assert rig.conn.open_calls == 3
        assert rig.event_time("wait_target") > T0_S + 1.0
        assert (out.phase, out.reason) == (Phase.ABORTED, Reason.INTERRUPTED), out.summary()
        return
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.LINK_LOST), out.summary()
    assert "link did not open" in out.message
    assert T0_S + 4.0 < rig.runtime.clock() <= T0_S + 4.5 + EPS
    assert rig.conn.open_calls == 10  # at 0, 0.5, ..., 4.5 s
    assert rig.conn.sent == []


def test_pylon_never_seen_aborts_with_target_lost_after_wait_target_timeout():
    cfg = Config().replace(runtime={"wait_target_timeout_s": 5.0})
    rig = make_rig(cfg, pylon_north_m=-5.0)  # behind the rover
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.TARGET_LOST), out.summary()
    assert out.exit_code == EXIT_CODES[(Phase.ABORTED, Reason.TARGET_LOST)] == 4
    assert "pylon not seen within 5 s" in out.message
    t_wait = rig.event_time("wait_target")
    hold = assert_ends_with_stop_and_hold(rig.conn)
    assert 5.0 < hold.t_s - t_wait <= 5.0 + cfg.controller.dt_s + EPS
    # WAIT_TARGET holds the rover with a stop every tick and never drives it.
    waiting = [s for s in rig.conn.setpoints() if s.t_s >= t_wait]
    assert all(s.is_stop for s in waiting)
    assert len(waiting) >= 5.0 / cfg.controller.dt_s
    assert "acquired" not in [e.reason for e in rig.log.events]


def test_acquisition_needs_acquire_frames_consecutive_sightings():
    rig = make_rig(stop_at_s=T0_S + 4.0)
    rig.run()
    t_wait = rig.event_time("wait_target")
    t_acq = rig.event_time("acquired")
    n = Config().runtime.acquire_frames
    seen = sorted(t for t, s in rig.vision.handed_out.values()
                  if s.detection.detected and t_wait <= t <= t_acq)
    assert len(seen) == n and seen[-1] == pytest.approx(t_acq)


def test_stop_event_during_start_up_ends_interrupted_before_arming():
    rig = make_rig(stop_at_s=T0_S + 2.0)  # while waiting for GUIDED to show in the heartbeat
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.INTERRUPTED), out.summary()
    assert out.exit_code == 9
    # GUIDED was already asked for; the start-up goes no further: no arming after the stop.
    assert [s.mode_requested for s in rig.conn.mode_requests()] == [MODE_GUIDED, MODE_HOLD]
    assert not any(s.command == MAV_CMD_COMPONENT_ARM_DISARM for s in rig.conn.sent)
    assert not rig.world.armed
    assert rig.runtime.clock() < T0_S + 2.3  # the GUIDED confirmation (next heartbeat) ended
    assert all(s.is_stop for s in rig.conn.setpoints())
    assert_ends_with_stop_and_hold(rig.conn)
    assert rig.world.mode == MODE_HOLD


def test_stop_event_while_the_link_does_not_open_ends_interrupted_at_once():
    rig = make_rig(open_failures=1000, stop_at_s=T0_S + 2.0)
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.INTERRUPTED), out.summary()
    assert rig.runtime.clock() == pytest.approx(T0_S + 2.0)
    assert rig.conn.open_calls == 5  # at 0, 0.5, ..., 2.0 s


def test_stop_event_during_arming_retries_ends_them():
    """ArduPilot refuses arming until its EKF is ready and the runtime retries for up to
    link.arm_timeout_s (90 s); a stop request during the retries ends them at the next one."""
    rig = make_rig(refuse_arm=ARM_REFUSAL, stop_at_s=T0_S + 3.0)
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.INTERRUPTED), out.summary()
    arms = [s for s in rig.conn.sent if s.command == MAV_CMD_COMPONENT_ARM_DISARM and s.params[0] == 1.0]
    assert 1 <= len(arms) <= 3 and all(s.t_s <= T0_S + 3.0 + EPS for s in arms)
    assert rig.runtime.clock() < T0_S + 4.5
    assert not rig.world.armed
    assert_ends_with_stop_and_hold(rig.conn)


# ---- message rates and start-up verdicts -------------------------------------------------------

NO_AP_MESSAGE = "No ap_message for mavlink id ({id})"


def _rates_event(rig):
    return rig.log.first("message_rates")


def test_rates_adapt_like_a_rover_and_the_report_goes_to_the_log():
    """ArduPilot Rover DENIES ATTITUDE above 40 Hz and WHEEL_DISTANCE at any rate, the reason
    after the ACK: the runtime asks again slower, notes the refusal and runs on."""
    rig = make_rig(stop_at_s=T0_S + 5.0,
                   interval_limits={"ATTITUDE": (40.0, TOO_FAST),
                                    "WHEEL_DISTANCE": (0.0, NO_AP_MESSAGE)})
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.INTERRUPTED), out.summary()
    assert "acquired" in [e.reason for e in rig.log.events]  # started and drove
    asked = [(name, hz) for _, name, hz in rig.world.interval_requests]
    assert [hz for name, hz in asked if name == "ATTITUDE"] == [50.0, 25.0]
    assert [hz for name, hz in asked if name == "WHEEL_DISTANCE"] == [20.0, 10.0, 5.0]
    ev = _rates_event(rig)
    assert ev.kind == "info" and ev.phase == "WAIT_LINK"
    rates = {m["name"]: m for m in ev.detail["messages"]}
    att = rates["ATTITUDE"]
    assert (att["requested_hz"], att["granted_hz"], att["usable"]) == (50.0, 25.0, True)
    assert att["measured_hz"] == pytest.approx(25.0)  # the world now streams it at 25 Hz
    assert att["texts"] == ["Requested rate for message ID 30 too fast. Increase SCHED_LOOP_RATE"]
    wheel = rates["WHEEL_DISTANCE"]
    assert wheel["granted_hz"] is None and wheel["measured_hz"] == 0.0
    assert wheel["texts"] == ["No ap_message for mavlink id (9000)"]
    assert rates["VFR_HUD"]["measured_hz"] == pytest.approx(20.0)
    assert rates["LOCAL_POSITION_NED"]["measured_hz"] == pytest.approx(20.0)
    # the ATTITUDE stream really went to 25 Hz and the history holds it
    span = rig.conn.history.attitude_span()
    assert span is not None and span[1] - span[0] == pytest.approx(2.0, abs=0.05)
    assert rig.conn.history.counts()[0] in (50, 51)


def test_a_required_message_not_streamed_at_any_usable_rate_aborts_autopilot_refused():
    rig = make_rig(interval_limits={"VFR_HUD": (0.0, "Message ID {id} refused for the test")},
                   stream_hz={"vfr_hud": 0.0})
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.AUTOPILOT_REFUSED), out.summary()
    assert out.exit_code == 11
    assert "MAV_CMD_SET_MESSAGE_INTERVAL for VFR_HUD refused after 3 attempt(s)" in out.message
    assert "Message ID 74 refused for the test" in out.message
    assert "measured 0.0 Hz (needs >= 5 Hz)" in out.message
    assert rig.conn.mode_requests()[0].mode_requested == MODE_HOLD  # never asked for GUIDED
    ev = _rates_event(rig)
    assert ev.kind == "error"
    assert {m["name"]: m["usable"] for m in ev.detail["messages"]}["VFR_HUD"] is False


def test_a_required_message_at_the_autopilots_own_rate_is_enough():
    """VFR_HUD refused at every rate but streamed at 10 Hz anyway (the autopilot's default)."""
    rig = make_rig(stop_at_s=T0_S + 4.0, interval_limits={"VFR_HUD": (0.0, "no")},
                   stream_hz={"vfr_hud": 10.0})
    out = rig.run()
    assert out.reason == Reason.INTERRUPTED, out.summary()
    vfr = {m["name"]: m for m in _rates_event(rig).detail["messages"]}["VFR_HUD"]
    assert vfr["granted_hz"] is None and vfr["measured_hz"] == pytest.approx(10.0)
    assert vfr["usable"]


def test_stop_event_during_the_rate_measurement_ends_interrupted_before_guided():
    rig = make_rig(stop_at_s=T0_S + 0.8)  # the heartbeat at 0.3 s, then 1 s of counting
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.INTERRUPTED), out.summary()
    assert rig.runtime.clock() == pytest.approx(T0_S + 0.8)
    assert [s.mode_requested for s in rig.conn.mode_requests()] == [MODE_HOLD]


def test_guided_accepted_but_never_entered_is_autopilot_refused_not_link_lost():
    rig = make_rig(ignore_modes={MODE_GUIDED})
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.AUTOPILOT_REFUSED), out.summary()
    assert out.exit_code == 11
    assert "did not show mode GUIDED within 3.0 s" in out.message
    assert "it reports mode MANUAL, disarmed; the heartbeat is fresh" in out.message
    assert not any(s.command == MAV_CMD_COMPONENT_ARM_DISARM for s in rig.conn.sent)


def test_arming_accepted_but_never_reported_is_autopilot_refused():
    rig = make_rig(ignore_arm=True)
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.AUTOPILOT_REFUSED), out.summary()
    assert "did not show armed within 3.0 s" in out.message
    assert "it reports mode GUIDED, disarmed" in out.message
    assert_ends_with_stop_and_hold(rig.conn)


@pytest.mark.parametrize("wp_speed, why", [(math.nan, "non-finite value nan"),
                                            (0.0, "WP_SPEED > 0")])
def test_an_unusable_wp_speed_is_autopilot_refused(wp_speed, why):
    rig = make_rig(params=dict(ROVER_PARAMS, WP_SPEED=wp_speed))
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.AUTOPILOT_REFUSED), out.summary()
    assert "parameter WP_SPEED" in out.message and why in out.message
    assert rig.conn.mode_requests()[0].mode_requested == MODE_HOLD  # never asked for GUIDED


def test_a_missing_wp_speed_with_a_fresh_heartbeat_is_still_a_link_problem():
    """No PARAM_VALUE at all is what a lossy link looks like too: not called a refusal."""
    params = dict(ROVER_PARAMS)
    del params["WP_SPEED"]
    out = make_rig(params=params).run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.LINK_LOST), out.summary()
    assert "no PARAM_VALUE" in out.message


def test_heartbeat_lost_while_confirming_guided_stays_link_lost():
    # GUIDED is asked for at 1.3 s; the heartbeats stop after the one at 0.3 s, so the 3 s
    # confirmation ends (4.3 s) with the last heartbeat 4 s old: the link, not a refusal.
    rig = make_rig(heartbeat_gap=[(T0_S + 1.0, INF)], ignore_modes={MODE_GUIDED})
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.LINK_LOST), out.summary()
    assert "mode GUIDED in the HEARTBEAT" in out.message


def test_telemetry_gone_with_the_heartbeats_during_the_rate_measurement_is_link_lost():
    """Nothing arrives after the rate requests: the next heartbeat (awaited up to
    link.link_timeout_s) decides whether the autopilot refuses or the link is gone."""
    rig = make_rig(heartbeat_offset_s=0.0, blackout=[(T0_S + 0.1, INF)],
                   cfg=Config().replace(link={"connect_timeout_s": 2.0}))
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.LINK_LOST), out.summary()
    assert "ATTITUDE at a usable rate" in out.message and "no vehicle heartbeat since" in out.message
    # the 1 s window, then at most link_timeout_s (3 s) for a heartbeat
    assert rig.runtime.clock() == pytest.approx(T0_S + 1.0 + 3.0)
    assert [s.mode_requested for s in rig.conn.mode_requests()] == [MODE_HOLD]


def test_telemetry_gone_but_heartbeats_still_coming_is_autopilot_refused():
    rig = make_rig(telemetry_gap=[(T0_S + 0.35, INF)])  # the window is 0.3 .. 1.3 s
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.AUTOPILOT_REFUSED), out.summary()
    assert "ATTITUDE refused after 1 attempt(s): NOT_STREAMED" in out.message
