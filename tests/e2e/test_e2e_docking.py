"""End-to-end docking against the emulator on loopback (the paper's experiment, Figs. 11-12).

The filter always starts at 5 m (estimator.initial_range_m); the emulated rover starts 5 or 6 m
from the pylon on the centreline. Judged from the emulator's truth: final range <= 0.5 m,
|heading| <= 10 deg, never past the dock plane (the pylon's north line).
"""

from __future__ import annotations

import math

import pytest
from e2e_helpers import record, sitl_args, truth, wait_for

from lqd_hil.config import Config
from lqd_hil.docking import Phase, Reason
from lqd_hil.flightlog.reader import FlightLog
from lqd_hil.flightlog.replay import replay

pytestmark = pytest.mark.sitl
PYLON_NORTH = 5.0


def _judge(emu):
    # where the rover comes to rest (an autopilot's brake can overshoot after the stop)
    t = wait_for(lambda: (lambda tr: tr if abs(tr["speed_m_s"]) < 0.02 else None)(truth(emu)),
                 timeout_s=5.0, what="the rover at rest")
    rec = record(emu)
    max_north = max(p["north_m"] for p in rec["track"])
    return t, rec, max_north


@pytest.mark.parametrize(
    ("true_range", "seed", "tuning", "serial", "extra"),
    [
        (5.0, 11, "tuned", False, ()),
        (6.0, 12, "tuned", True, ()),  # over the pseudo-terminal serial port, with pyserial
        (6.0, 13, "default", False, ()),  # ArduPilot's default steering gains: poor turn-rate tracking
        # what a real ArduPilot Rover SITL does: travel 1.6 deg off the camera axis, a gyro bias,
        # frames 150 ms late and repeated, 0.39 of a turn rate, overshoot and creep
        (6.0, 15, "realism", False, ()),
        (5.5, 16, "realism", False, ("--crab-deg=2.0", "--gyro-bias-deg-s=-0.3", "--pylon-east=0.4")),
    ],
    ids=["5m-tcp", "6m-serial", "6m-default-gains", "6m-realism", "5.5m-realism-crab-offset"],
)
def test_lqd_docks(start_docking, true_range, seed, tuning, serial, extra):
    emu, run = start_docking(sitl_args(true_range, seed, tuning, *extra), Config(), serial=serial)
    out = run.join(120)
    t, rec, max_north = _judge(emu)
    assert out.phase == Phase.DOCKED, out.summary()
    assert t["range_m"] <= 0.5, f"stopped {t['range_m']:.2f} m from the pylon"
    assert abs(math.degrees(t["yaw_ned_rad"])) <= 10.0
    assert max_north < PYLON_NORTH, "passed the dock plane"
    to_pylon = math.atan2(t["pylon_east_m"] - t["east_m"], t["pylon_north_m"] - t["north_m"])
    # in front of the rover, not beside it (a pylon at 60-90 deg: the approach missed sideways)
    assert abs(math.degrees(math.remainder(to_pylon - t["yaw_ned_rad"], 2 * math.pi))) <= 45.0, (
        "stopped beside the pylon, not in front of it")
    assert t["speed_m_s"] < 0.05
    # The rover was driven by SET_ATTITUDE_TARGET turn rate + thrust in GUIDED.
    assert any(s.get("accepted") for s in rec["setpoints"])
    assert rec["track"][-1]["mode"] == 4  # HOLD after the run
    # The flight log replays bit for bit with the recorded config.
    result = replay(FlightLog.open(run.log_path))
    assert result.t_s.size > 100
    assert result.bit_exact and result.max_abs_diff == 0.0
    assert result.phases_identical and result.phase_replayed[-1] == "DOCKED"


def test_ce_stops_short_when_the_range_is_wrong(start_docking):
    # Paper Fig. 11: a straight approach never learns that the rover is 6 m, not 5 m, away. The
    # paper's CE: the range filter and the controller's own steering to the end (with the default
    # heading hold of the last metre the bearing rate near the dock lets CE learn the range late,
    # and it docks in about 19 % of the offline range-offset runs).
    paper_ce = Config().replace(controller={"kind": "ce"}, estimator={"parameterisation": "range"},
                                docking={"terminal_steering": "controller", "stop_range_m": 0.2})
    emu, run = start_docking(sitl_args(6.0, 14, "tuned"), paper_ce)
    out = run.join(120)
    t, _, max_north = _judge(emu)
    # Its filter believes it docked; the pylon's apparent size says it is still far away, so the
    # runtime does not report DOCKED.
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.ESTIMATE_INCONSISTENT), out.summary()
    assert out.final_estimate[0] < paper_ce.docking.stop_range_m
    assert t["range_m"] > 0.6, f"CE unexpectedly reached {t['range_m']:.2f} m"
    assert max_north < PYLON_NORTH


def test_size_range_lets_ce_dock_from_the_wrong_range(start_docking):
    # The same set-up as the Fig. 11 test above, with estimator.size_range: the detector's range
    # from the rendered cone's apparent height reaches the filter every frame until the cone
    # touches the image border, so even the straight CE approach learns the 6 m.
    cfg = Config().replace(controller={"kind": "ce"}, estimator={"size_range": True})
    emu, run = start_docking(sitl_args(6.0, 14, "tuned"), cfg)
    out = run.join(120)
    t, _, max_north = _judge(emu)
    assert out.phase == Phase.DOCKED, out.summary()
    assert t["range_m"] <= 0.5, f"stopped {t['range_m']:.2f} m from the pylon"
    assert max_north < PYLON_NORTH
    log = FlightLog.open(run.log_path)
    ranges = [tk.z[3] for tk in log.ticks if len(tk.z) == 4 and tk.z[3] is not None]
    assert len(ranges) > 50  # the option really fed the filter
    result = replay(log)
    assert result.bit_exact and result.max_abs_diff == 0.0 and result.phases_identical
