"""End-to-end docking with the rover-base firmware in the loop (``lqd-sitl --firmware``).

The host build of firmware/ is the autopilot: the runtime talks MAVLink to it over its
pseudo-terminal with pyserial, exactly as to an ArduPilot Rover; the emulator only steps the
physics with the firmware's steering and throttle outputs, feeds it compass, gyro and encoder, and
renders the camera. Judged from the emulator's truth as tests/e2e/test_e2e_docking.py: final range
<= 0.5 m, |heading| <= 10 deg, never past the dock plane (the pylon's north line).
"""

from __future__ import annotations

import math

import pytest
from e2e_helpers import record, truth

from lqd_hil.config import Config
from lqd_hil.docking import Phase

pytestmark = pytest.mark.sitl
PYLON_NORTH = 5.0


def test_lqd_docks_with_firmware_in_the_loop(start_docking):
    true_range = 6.0  # the filter starts at 5 m: LQD must learn the range by weaving
    emu, run = start_docking(["--seed", "12", f"--start-north={PYLON_NORTH - true_range}"],
                             Config(), firmware=True)
    out = run.join(120)
    t = truth(emu)
    rec = record(emu)
    max_north = max(p["north_m"] for p in rec["track"])
    assert out.phase == Phase.DOCKED, out.summary()
    assert t["range_m"] <= 0.5, f"stopped {t['range_m']:.2f} m from the pylon"
    assert abs(math.degrees(t["yaw_ned_rad"])) <= 10.0
    assert max_north < PYLON_NORTH, "passed the dock plane"
    assert t["speed_m_s"] < 0.05
    # The firmware drove the rover (its ACT outputs, as the emulator applied them) and stopped it.
    assert rec["config"]["autopilot"] == "firmware"
    assert rec["failure"] is None
    assert max(p["throttle_norm"] for p in rec["track"]) > 0.05
    assert max(abs(p["steer_norm"]) for p in rec["track"]) > 0.05  # it weaved
    assert rec["track"][-1]["throttle_norm"] == 0.0
    assert rec["stats"]["act_timeouts"] == 0
