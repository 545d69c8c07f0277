"""The live runtime's failsafes, in simulated time against a fake link and a scripted world.

Each test lets the real Runtime (with the real ArduPilotRover and docking core) start up and
approach the pylon, injects one fault at ``T_FAULT`` (about 3.5 s into the approach), and asserts
the contract from what was put on the wire: when the stop went out, that nothing drove the rover
after it, that the run ended with a stop and HOLD, and the phase, reason and exit code.
"""

from __future__ import annotations

from typing import Any

import pytest
from runtime_fakes import (
    INF,
    MODE_GUIDED,
    MODE_HOLD,
    T0_S,
    T_FAULT_S,
    Rig,
    assert_ends_with_stop_and_hold,
    assert_only_stops_from,
    first_stop_after_driving,
    last_driving,
    make_rig,
)

from lqd_hil.config import Config
from lqd_hil.docking import EXIT_CODES, Phase, Reason

CFG = Config()
DT = CFG.controller.dt_s
EPS = 1e-6


def _assert_driving_at_fault(rig: Rig) -> None:
    """The fault hit a rover that was being driven (a moving setpoint in the tick before it)."""
    assert last_driving(rig.conn).t_s >= T_FAULT_S - DT - EPS
    assert rig.world.speed_at(T_FAULT_S) > 0.15


def test_the_fake_world_docks():
    """Sanity of the rig: without a fault the runtime docks at the pylon of the world."""
    rig = make_rig()
    out = rig.run()
    assert (out.phase, out.reason, out.exit_code) == (Phase.DOCKED, Reason.NONE, 0), out.summary()
    assert rig.world.range_m() < 0.5
    assert_ends_with_stop_and_hold(rig.conn)
    assert rig.world.mode == MODE_HOLD
    assert out.late_ticks == 0


def test_occluded_pylon_stops_within_one_tick_of_the_target_lost_timeout():
    rig = make_rig(occluded=[(T_FAULT_S, INF)])
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.TARGET_LOST), out.summary()
    assert out.exit_code == EXIT_CODES[(Phase.ABORTED, Reason.TARGET_LOST)]
    _assert_driving_at_fault(rig)
    last_seen = rig.vision.last_fresh_detection_s(CFG.runtime.frame_max_age_s)
    stop = first_stop_after_driving(rig.conn)
    timeout = CFG.docking.target_lost_timeout_s
    assert timeout - EPS < stop.t_s - last_seen <= timeout + DT + EPS, (last_seen, stop)
    assert_only_stops_from(rig.conn, stop.t_s)
    assert_ends_with_stop_and_hold(rig.conn)
    assert rig.world.mode == MODE_HOLD
    assert rig.world.speed_m_s < 0.05


def test_stale_telemetry_stops_at_once_and_aborts_at_the_next_heartbeat():
    rig = make_rig(telemetry_gap=[(T_FAULT_S, INF)])
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.TELEMETRY_STALE), out.summary()
    assert out.exit_code == EXIT_CODES[(Phase.ABORTED, Reason.TELEMETRY_STALE)]
    _assert_driving_at_fault(rig)
    w = rig.world
    assert w.attitude is not None and w.vfr_hud is not None
    oldest_rx = min(w.attitude.t_rx_s, w.vfr_hud.t_rx_s)  # the last values before the gap
    stop = first_stop_after_driving(rig.conn)
    timeout = CFG.docking.telemetry_timeout_s
    assert timeout < stop.t_s - oldest_rx <= timeout + DT + EPS, (oldest_rx, stop)
    assert rig.event_time("telemetry_stale_stop") == pytest.approx(stop.t_s)
    assert_only_stops_from(rig.conn, stop.t_s)
    # The decision waits for the next heartbeat (the link is alive), then stop and HOLD.
    hb_next = min(t for t in w.heartbeat_times if t > stop.t_s)
    hold = assert_ends_with_stop_and_hold(rig.conn)
    assert hb_next <= hold.t_s <= hb_next + DT + EPS
    # Every tick in between sent a stop.
    between = [s for s in rig.conn.setpoints() if stop.t_s <= s.t_s < hold.t_s]
    assert len(between) >= round((hb_next - stop.t_s) / DT)
    assert w.mode == MODE_HOLD


def test_link_blackout_stops_sending_and_aborts_with_hold_once_the_link_is_back():
    t_back = T_FAULT_S + 5.0
    rig = make_rig(blackout=[(T_FAULT_S, t_back)])
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.LINK_LOST), out.summary()
    assert out.exit_code == EXIT_CODES[(Phase.ABORTED, Reason.LINK_LOST)]
    assert "link back" in out.message
    _assert_driving_at_fault(rig)
    w, conn = rig.world, rig.conn
    # Telemetry goes stale first: stops from then on (they are lost in the blackout) ...
    t_stale = rig.event_time("telemetry_stale_stop")
    assert_only_stops_from(conn, t_stale)
    # ... the heartbeat timeout declares the link lost, and from then on nothing is sent ...
    hb_last = max(t for t in w.heartbeat_times if t < T_FAULT_S)
    t_lost = rig.event_time("link_lost")
    assert CFG.link.link_timeout_s < t_lost - hb_last <= CFG.link.link_timeout_s + DT + EPS
    hb_back = min(t for t in w.heartbeat_times if t >= t_back)
    assert [s for s in conn.sent if t_lost < s.t_s < hb_back] == []
    # ... until the link is back: then one stop and HOLD, which arrive.
    hold = assert_ends_with_stop_and_hold(conn, "delivered")
    assert hb_back <= hold.t_s <= hb_back + 0.05 + EPS
    assert w.mode == MODE_HOLD
    # Meanwhile only the autopilot's GUIDED timeout (3 s after the last setpoint) stopped it.
    assert all(s.outcome == "lost" for s in conn.sent if T_FAULT_S <= s.t_s < t_back)
    assert w.speed_at(T_FAULT_S + 2.5) > 0.15
    assert w.speed_at(T_FAULT_S + 4.0) < 0.02


@pytest.mark.parametrize("fault", ["blackout", "cable_out"])
def test_link_never_back_gives_up_after_connect_timeout(fault):
    cfg = Config().replace(link={"connect_timeout_s": 6.0})
    windows: dict[str, Any] = {fault: [(T_FAULT_S, INF)]}
    rig = make_rig(cfg, **windows)
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.LINK_LOST), out.summary()
    assert out.exit_code == EXIT_CODES[(Phase.ABORTED, Reason.LINK_LOST)]
    assert "not back within 6 s" in out.message
    _assert_driving_at_fault(rig)
    conn = rig.conn
    t_lost = rig.event_time("link_lost")
    if fault == "cable_out":  # the first write after the cut fails
        assert "link write failed" in out.message
        assert T_FAULT_S <= t_lost <= T_FAULT_S + DT + EPS
    t_end = rig.runtime.clock()
    assert 6.0 <= t_end - t_lost <= 6.0 + 0.05 + EPS
    # Nothing is sent while waiting; at the end stop and HOLD are tried, but nothing arrives.
    assert [s for s in conn.sent if t_lost < s.t_s < t_end] == []
    assert_ends_with_stop_and_hold(conn, "lost" if fault == "blackout" else "raised")
    assert [s for s in conn.sent if s.t_s >= T_FAULT_S and s.outcome == "delivered"] == []
    # The rover was stopped by its GUIDED setpoint timeout, and is still in GUIDED.
    assert rig.world.mode == MODE_GUIDED
    assert rig.world.speed_at(T_FAULT_S + 4.0) < 0.02


def test_stop_event_while_waiting_for_the_link_ends_the_wait_with_link_lost():
    t_sig = T_FAULT_S + 5.0  # the link is lost at ~T_FAULT_S + 3 s, the wait would last 30 s
    rig = make_rig(blackout=[(T_FAULT_S, INF)], stop_at_s=t_sig)
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.LINK_LOST), out.summary()
    assert rig.event_time("link_lost") < t_sig
    assert rig.runtime.clock() == pytest.approx(t_sig)
    assert "stopped by signal" in out.message and "not back within" not in out.message
    assert_ends_with_stop_and_hold(rig.conn, "lost")


def test_failed_write_mid_approach_takes_the_link_lost_path():
    rig = make_rig(write_failure_at_s=T_FAULT_S, reconnect_after_s=1.0)
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.LINK_LOST), out.summary()
    assert "link write failed" in out.message and "link back" in out.message
    _assert_driving_at_fault(rig)
    conn = rig.conn
    failed = next(s for s in conn.sent if s.outcome == "raised")
    assert failed.is_driving and T_FAULT_S <= failed.t_s <= T_FAULT_S + DT + EPS
    t_lost = rig.event_time("link_lost")
    assert t_lost == pytest.approx(failed.t_s)
    hb_back = min(t for t in rig.world.heartbeat_times if t >= failed.t_s + 1.0)
    assert [s for s in conn.sent if failed.t_s < s.t_s < hb_back] == []
    hold = assert_ends_with_stop_and_hold(conn, "delivered")
    assert hb_back <= hold.t_s <= hb_back + 0.05 + EPS
    assert rig.world.mode == MODE_HOLD


@pytest.mark.parametrize("stalled_ticks", [CFG.runtime.max_consecutive_late,
                                           CFG.runtime.max_consecutive_late + 1])
def test_more_late_ticks_in_a_row_than_the_bound_abort_with_deadline_missed(stalled_ticks):
    """Each stalled tick takes 0.08 s (> dt + the late budget), so the tick after it is late:
    ``max_consecutive_late`` late ticks in a row are ridden out, one more aborts."""
    n_max = CFG.runtime.max_consecutive_late
    t_stop = T_FAULT_S + 3.0
    rig = make_rig(stop_at_s=t_stop)
    rig.conn.stall(T_FAULT_S, stalled_ticks, 0.08)
    out = rig.run()
    conn = rig.conn
    first = next(i for i, t in enumerate(conn.snapshot_times) if t >= T_FAULT_S)
    assert out.late_ticks == stalled_ticks
    if stalled_ticks <= n_max:
        assert (out.phase, out.reason) == (Phase.ABORTED, Reason.INTERRUPTED), out.summary()
        assert last_driving(conn).t_s > conn.snapshot_times[first + stalled_ticks + 1]
        return
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.DEADLINE_MISSED), out.summary()
    assert out.exit_code == EXIT_CODES[(Phase.ABORTED, Reason.DEADLINE_MISSED)]
    assert f"{n_max + 1} late ticks in a row" in out.message
    # Aborted in the (n_max + 1)-th late tick, the one after the last stalled tick.
    t_abort = conn.snapshot_times[first + stalled_ticks]
    stop = first_stop_after_driving(conn)
    assert stop.t_s == pytest.approx(t_abort)
    assert_ends_with_stop_and_hold(conn)
    assert stop.t_s < t_stop


def test_stop_event_sends_a_stop_first_and_ends_interrupted():
    t_sig = T_FAULT_S + 0.012  # between two ticks
    rig = make_rig(stop_at_s=t_sig)
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.INTERRUPTED), out.summary()
    assert out.exit_code == EXIT_CODES[(Phase.ABORTED, Reason.INTERRUPTED)] == 9
    assert last_driving(rig.conn).t_s < t_sig
    stop = first_stop_after_driving(rig.conn)
    assert stop.t_s == pytest.approx(t_sig)  # at once, not at the next tick
    hold = assert_ends_with_stop_and_hold(rig.conn)
    assert hold.t_s == pytest.approx(t_sig)
    assert rig.world.mode == MODE_HOLD


def test_exception_in_the_loop_sends_stop_and_hold_before_it_propagates():
    rig = make_rig(vision_raise_at_s=T_FAULT_S)
    with pytest.raises(RuntimeError, match="scripted vision failure"):
        rig.run()
    _assert_driving_at_fault(rig)
    conn = rig.conn
    assert [s for s in conn.setpoints() if s.t_s >= T_FAULT_S and s.is_driving] == []
    hold = assert_ends_with_stop_and_hold(conn)
    assert T_FAULT_S <= hold.t_s <= T_FAULT_S + DT + EPS
    assert rig.runtime.phase == Phase.ABORTED
    assert rig.log.first("exception").kind == "error"
    assert rig.world.mode == MODE_HOLD


def test_rig_times_are_on_the_simulated_clock():
    """The world starts at T0_S and the approach is under way well before T_FAULT_S."""
    rig = make_rig(stop_at_s=T_FAULT_S)
    rig.run()
    assert rig.t_run0_s == T0_S
    assert T0_S < rig.event_time("acquired") < T_FAULT_S - 3.0
