"""Impossible telemetry and a DOCKED the camera contradicts, in simulated time (the runtime's
side of :mod:`lqd_hil.plausibility`).

The world reports wrong telemetry from ``T_FAULT`` (about 3.5 s into the approach, the pylon ~4 m
away); the contract is read from what was put on the wire: never a DOCKED the world disagrees
with, every setpoint within the vehicle's limits, the run ending with a stop and HOLD, and the
reason and exit code.
"""

from __future__ import annotations

import math
from typing import Any

from runtime_fakes import (
    INF,
    MODE_HOLD,
    T_FAULT_S,
    Rig,
    assert_ends_with_stop_and_hold,
    assert_only_stops_from,
    make_rig,
)

from lqd_hil.config import Config
from lqd_hil.docking import EXIT_CODES, Phase, Reason
from lqd_hil.plausibility import SPEED_MARGIN
from lqd_hil.runtime.runner import RunOutcome

CFG = Config()
DT = CFG.controller.dt_s
EPS = 1e-6
V = CFG.vehicle
#: The largest turn rate the link may send: the speed limit at full steering.
MAX_RATE = SPEED_MARGIN * V.design_speed_m_s / V.wheelbase_m * math.tan(V.max_steer_rad)


def _assert_commands_within_limits(rig: Rig) -> None:
    wp = rig.world.params["WP_SPEED"]
    for s in rig.conn.setpoints():
        assert s.yaw_rate_ned_rad_s is not None and s.thrust is not None
        assert abs(s.yaw_rate_ned_rad_s) <= MAX_RATE + EPS, s
        assert 0.0 <= s.thrust <= V.design_speed_m_s / wp + EPS, s


def _assert_aborted_implausible(rig: Rig, out: RunOutcome, t_bad_s: float) -> None:
    """Stopped within the telemetry timeout (+ a sample and a tick) of the first bad sample,
    nothing driving after, stop + HOLD, telemetry_implausible with exit 13."""
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.TELEMETRY_IMPLAUSIBLE), out.summary()
    assert out.exit_code == EXIT_CODES[(Phase.ABORTED, Reason.TELEMETRY_IMPLAUSIBLE)] == 13
    t_abort = rig.event_time("telemetry_implausible")
    timeout = CFG.docking.telemetry_timeout_s
    assert timeout - DT - EPS < t_abort - t_bad_s <= timeout + 0.05 + 2 * DT + EPS, t_abort - t_bad_s
    assert_only_stops_from(rig.conn, t_abort)
    assert_ends_with_stop_and_hold(rig.conn)
    assert rig.world.mode == MODE_HOLD
    assert rig.world.range_m() > 2.0  # the pylon was still far: no dock
    _assert_commands_within_limits(rig)
    assert rig.log.first("telemetry_rejected").t_s + rig.t_run0_s <= t_bad_s + 0.05 + DT + EPS


def _run(**world: Any) -> tuple[Rig, RunOutcome]:
    rig = make_rig(**world)
    return rig, rig.run()


def test_negative_speed_and_wild_yaw_rate_abort_implausible_not_docked():
    """The reported case: VFR_HUD groundspeed -100 m/s and ATTITUDE yaw rate -50 rad/s
    mid-approach once gave turn rates of +-85 rad/s and a DOCKED 5 m from the pylon."""
    rig, out = _run(bad_speed=[(T_FAULT_S, INF, -100.0)], bad_yaw_rate=[(T_FAULT_S, INF, -50.0)])
    _assert_aborted_implausible(rig, out, T_FAULT_S)
    assert out.telemetry_rejected["speed_m_s"] > 0 and out.telemetry_rejected["yaw_rate_rad_s"] > 0
    assert out.final_estimate[0] > 2.0  # rho_hat did not collapse


def test_speed_spike_longer_than_the_timeout_aborts_implausible():
    """VFR_HUD groundspeed 5 m/s for 0.6 s: rejected, then persistent -> aborted, not docked."""
    rig, out = _run(bad_speed=[(T_FAULT_S, T_FAULT_S + 0.6, 5.0)])
    _assert_aborted_implausible(rig, out, T_FAULT_S)


def test_half_second_speed_spike_is_never_a_false_dock():
    """The reported spike: 5 m/s for 0.5 s (= the telemetry timeout) once ended in a DOCKED away
    from the pylon. Its samples are not used; whether it counts as persistent depends on where
    the samples fall against the ticks, so either outcome is right, but a DOCKED must be real."""
    rig, out = _run(bad_speed=[(T_FAULT_S, T_FAULT_S + 0.5, 5.0)])
    assert out.telemetry_rejected["speed_m_s"] >= 9
    if out.phase == Phase.DOCKED:
        assert rig.world.range_m() < 0.5, out.summary()
    else:
        assert (out.phase, out.reason) == (Phase.ABORTED, Reason.TELEMETRY_IMPLAUSIBLE), out.summary()
    _assert_commands_within_limits(rig)
    assert_ends_with_stop_and_hold(rig.conn)


def test_short_speed_spike_is_rejected_and_the_run_docks_at_the_pylon():
    """A spike shorter than the telemetry timeout is not used (counted) and the run goes on to a
    real dock."""
    rig, out = _run(bad_speed=[(T_FAULT_S, T_FAULT_S + 0.3, 5.0)])
    assert (out.phase, out.reason, out.exit_code) == (Phase.DOCKED, Reason.NONE, 0), out.summary()
    assert rig.world.range_m() < 0.5
    assert out.telemetry_rejected["speed_m_s"] >= 4
    rejected = rig.log.first("telemetry_rejected")
    assert rejected.detail is not None and rejected.detail["entries"] == ["speed_m_s"]
    rig.log.first("telemetry_plausible")
    _assert_commands_within_limits(rig)
    assert_ends_with_stop_and_hold(rig.conn)


def test_a_dock_the_camera_contradicts_is_not_docked():
    """A filter prior of 0.6 m while the pylon is 5 m away (a wrong ``estimator.initial_range_m``)
    brings rho_hat to the stop range within a few ticks; the camera's size-based range still
    says ~5 m: ABORTED estimate_inconsistent (exit 14), not DOCKED."""
    cfg = Config().replace(estimator={"initial_range_m": 0.6})
    rig = make_rig(cfg)
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.ESTIMATE_INCONSISTENT), out.summary()
    assert out.exit_code == EXIT_CODES[(Phase.ABORTED, Reason.ESTIMATE_INCONSISTENT)] == 14
    assert out.final_estimate[0] < CFG.docking.stop_range_m + 0.05  # the stop rule did fire
    assert rig.world.range_m() > 3 * CFG.docking.stop_range_m
    assert_only_stops_from(rig.conn, rig.event_time("estimate_inconsistent"))
    assert_ends_with_stop_and_hold(rig.conn)
    assert rig.world.mode == MODE_HOLD
    _assert_commands_within_limits(rig)
