"""The live runtime's start-up (WAIT_LINK, WAIT_TARGET) in simulated time against the fake link."""

from __future__ import annotations

import pytest
from runtime_fakes import (
    INF,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MODE_GUIDED,
    MODE_HOLD,
    T0_S,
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
