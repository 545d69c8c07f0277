"""End to end: ``runtime.output = "landing-target"`` against the emulator's DOCK mode on loopback
(docs/dock_mode.md). The runtime keeps its vision, filter and supervision; ArduPilot's DOCK
mode (emulated, sitl/dock.py) steers. Judged from the emulator's truth and record."""

from __future__ import annotations

import math

import pytest
from e2e_helpers import record, sitl_args, truth, wait_for

from lqd_hil.config import Config
from lqd_hil.docking import Phase, Reason

pytestmark = pytest.mark.sitl
PYLON_NORTH = 5.0
PLND = ["--param", "PLND_ENABLED=1", "--param", "PLND_TYPE=1"]
DOCK_OUT = Config().replace(runtime={"output": "landing-target"}, estimator={"size_range": True})


def test_dock_mode_docks_on_landing_target_with_the_filters_range(start_docking):
    emu, run = start_docking(sitl_args(6.0, 21, "realism", "--esc-brake", "on",
                                       "--pylon-east=0.3", *PLND), DOCK_OUT)
    out = run.join(120)
    t = wait_for(lambda: (lambda tr: tr if abs(tr["speed_m_s"]) < 0.02 else None)(truth(emu)),
                 timeout_s=5.0, what="the rover at rest")
    rec = record(emu)
    assert (out.phase, out.reason) == (Phase.DOCKED, Reason.NONE), out.summary()
    assert "DOCK" in out.message
    assert t["range_m"] <= 0.5, f"stopped {t['range_m']:.2f} m from the pylon"
    assert max(p["north_m"] for p in rec["track"]) < PYLON_NORTH, "passed the dock plane"
    # GUIDED turned it onto the dock axis (runtime.dock_align_deg), then DOCK drove it: no
    # setpoint was taken after DOCK came, LANDING_TARGETs were, GUIDED, mode 8, then HOLD
    axis = math.atan2(0.3, 6.0)
    modes = [p["mode"] for p in rec["track"]]
    assert 15 in modes and 8 in modes and modes.index(15) < modes.index(8) and modes[-1] == 4
    handover = rec["track"][modes.index(8)]
    assert abs(math.degrees(math.remainder(handover["yaw_ned_rad"] - axis, 2 * math.pi))) <= 2.0
    taken = [s["t_s"] for s in rec["setpoints"] if s.get("accepted")]
    assert taken and max(taken) <= handover["t_s"]
    assert rec["stats"]["landing_targets"] > 50
    assert rec["stats"]["landing_targets_ignored"] == 0
    texts = [e["text"] for e in rec["events"] if e.get("kind") == "statustext"]
    assert "Dock: Docking complete" in texts
    # the runtime set DOCK's parameters: DOCK_STOP_DIST = 0.3 + the 0.2 m slide below 0.5 m/s
    assert rec["params"]["DOCK_SPEED"] == pytest.approx(0.3)
    assert rec["params"]["DOCK_STOP_DIST"] == pytest.approx(0.5)
    # ... and the heading correction along the dock axis, the line of sight at acquisition
    assert rec["params"]["DOCK_HDG_CORR_EN"] == 1
    assert rec["params"]["DOCK_DIR"] == pytest.approx(math.degrees(math.atan2(0.3, 6.0)), abs=2.0)
    heading = math.degrees(math.remainder(t["yaw_ned_rad"] - axis, 2 * math.pi))
    assert abs(heading) <= 10.0


def test_without_plnd_set_up_the_runtime_says_what_to_set(start_docking):
    emu, run = start_docking(sitl_args(6.0, 22, "tuned"), DOCK_OUT)
    out = run.join(60)
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.AUTOPILOT_REFUSED), out.summary()
    assert "PLND_ENABLED=1" in out.message and "PLND_TYPE=1" in out.message
    assert "restart" in out.message
    assert out.exit_code == 11
    rec = record(emu)
    assert not any(p["armed"] for p in rec["track"])  # nothing moved, nothing armed
