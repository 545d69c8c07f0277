"""What the live runtime makes of camera detections: stale frames, clipped edges, no detection."""

from __future__ import annotations

import pytest
from runtime_fakes import (
    INF,
    T0_S,
    T_FAULT_S,
    Rig,
    assert_ends_with_stop_and_hold,
    first_stop_after_driving,
    make_rig,
)

from lqd_hil.config import Config
from lqd_hil.docking import Phase, Reason
from lqd_hil.flightlog.record import TickRecord

CFG = Config()
DT = CFG.controller.dt_s
EPS = 1e-6


def _ticks_between(rig: Rig, t0_s: float, t1_s: float) -> list[TickRecord]:
    a, b = t0_s - rig.t_run0_s, t1_s - rig.t_run0_s
    return [r for r in rig.log.ticks if a <= r.t_s < b]


@pytest.mark.parametrize(("latency_s", "acquired"), [(0.20, True), (0.30, False)])
def test_frames_older_than_frame_max_age_are_not_used(latency_s, acquired):
    """runtime.frame_max_age_s = 0.25 s: frames delivered 0.2 s after capture are used, frames
    0.3 s old never are (so the pylon is never acquired)."""
    cfg = Config().replace(runtime={"wait_target_timeout_s": 3.0})
    rig = make_rig(cfg, vision_latency_s=latency_s, stop_at_s=T0_S + 8.0)
    out = rig.run()
    reasons = [e.reason for e in rig.log.events]
    assert len(rig.vision.handed_out) > 50  # new frames kept coming either way
    if acquired:
        assert "acquired" in reasons
        assert (out.phase, out.reason) == (Phase.ABORTED, Reason.INTERRUPTED), out.summary()
    else:
        assert "acquired" not in reasons
        assert (out.phase, out.reason) == (Phase.ABORTED, Reason.TARGET_LOST), out.summary()
        assert all(s.is_stop for s in rig.conn.setpoints())


def test_frames_going_stale_mid_approach_count_as_target_lost():
    rig = make_rig(slow_frames=[(T_FAULT_S, INF, 0.4)])
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.TARGET_LOST), out.summary()
    max_age = CFG.runtime.frame_max_age_s
    last_fresh = rig.vision.last_fresh_detection_s(max_age)
    assert last_fresh < T_FAULT_S + 0.1
    # the stale frames were handed out, and seen as detections, but not used
    assert any(t - s.t_capture_s > max_age and s.detection.detected
               for t, s in rig.vision.handed_out.values())
    stop = first_stop_after_driving(rig.conn)
    timeout = CFG.docking.target_lost_timeout_s
    assert timeout - EPS < stop.t_s - last_fresh <= timeout + DT + EPS
    # in the ticks after the frames went stale no bearing reached the filter
    assert all(r.z[0] is None for r in _ticks_between(rig, T_FAULT_S + 0.1, stop.t_s))
    assert_ends_with_stop_and_hold(rig.conn)


def test_edges_clipped_detection_counts_as_seen_but_gives_no_bearing():
    window = (T_FAULT_S, T_FAULT_S + 2.0)  # twice the target-lost timeout
    rig = make_rig(clipped=[window], stop_at_s=T_FAULT_S + 3.0)
    out = rig.run()
    # seen: no target-lost abort though no bearing was used for 2 s
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.INTERRUPTED), out.summary()
    latency = rig.world.vision_latency_s
    during = _ticks_between(rig, window[0] + latency + DT, window[1])
    with_frame = [r.detection for r in during if r.detection is not None]
    assert len(with_frame) > 20 and all(d["detected"] for d in with_frame)
    assert all(r.z[0] is None for r in during)
    # before and after the window a fresh detection gives a bearing
    for a, b in ((T_FAULT_S - 1.0, window[0]), (window[1] + latency + DT, T_FAULT_S + 3.0)):
        fresh = [r for r in _ticks_between(rig, a, b) if r.detection is not None]
        assert fresh and all(r.z[0] is not None for r in fresh)


def test_no_detection_for_as_long_aborts_with_target_lost():
    """The counterpart of the clipped-edges test: the same window without a pylon aborts."""
    rig = make_rig(occluded=[(T_FAULT_S, T_FAULT_S + 2.0)], stop_at_s=T_FAULT_S + 3.0)
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.TARGET_LOST), out.summary()
    assert first_stop_after_driving(rig.conn).t_s < T_FAULT_S + 2.0
