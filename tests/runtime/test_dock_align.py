"""``runtime.output = "landing-target"``: the turn onto the dock axis in GUIDED before DOCK
(``runtime.dock_align_deg``, lqd_hil/runtime/command_output.py). Fakes of the rover and the
link, on a scripted clock; the end-to-end run against the emulator's DOCK is
tests/e2e/test_dock_output.py."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import pytest

from lqd_hil.config import Config, ConfigError
from lqd_hil.docking import Phase, Reason
from lqd_hil.link.ardupilot import RoverMode
from lqd_hil.runtime.command_output import LandingTargetOutput
from lqd_hil.vision.camera_model import CameraModel

AXIS = math.radians(30.0)  # the dock axis, NED azimuth


class FakeRover:
    """What LandingTargetOutput asks of ArduPilotRover, recorded."""

    wheelbase_m = 0.335

    def __init__(self) -> None:
        self.modes: list[int] = []
        self.steering: list[tuple[float, float]] = []

    def check_precland(self) -> None:
        pass

    def set_dock(self, speed_m_s: float, stop_dist_m: float) -> None:
        pass

    def hold(self, timeout_s: float) -> None:
        pass

    def set_dock_direction(self, azimuth_ned_rad: float) -> None:
        pass

    def request_mode(self, mode: int) -> None:
        self.modes.append(int(mode))

    def send_steering(self, delta_rad: float, speed_cmd_m_s: float, speed_est_m_s: float) -> Any:
        self.steering.append((delta_rad, speed_cmd_m_s))
        return SimpleNamespace(yaw_rate_ned_rad_s=0.0, thrust=0.0)


class FakeConn:
    """The heartbeat's mode, the attitude's yaw and the clock, set by the test."""

    def __init__(self) -> None:
        self.mode = int(RoverMode.HOLD)
        self.yaw = AXIS
        self.t = 0.0

    def snapshot(self) -> Any:
        return SimpleNamespace(heartbeat=SimpleNamespace(value=SimpleNamespace(custom_mode=self.mode)),
                               attitude=SimpleNamespace(value=SimpleNamespace(yaw_ned_rad=self.yaw)))

    def now_s(self) -> float:
        return self.t

    def statustext_since(self, seq: int) -> list[Any]:
        return []


def output(align_deg: float = 1.0) -> tuple[LandingTargetOutput, FakeRover, FakeConn]:
    rover, conn = FakeRover(), FakeConn()
    out = LandingTargetOutput(rover, conn, CameraModel.default())  # type: ignore[arg-type]
    cfg = Config().replace(runtime={"output": "landing-target", "dock_align_deg": align_deg},
                           link={"mode_timeout_s": 10.0})
    out.prepare(cfg)
    out.acquired(AXIS)
    return out, rover, conn


def tick(out: LandingTargetOutput, conn: FakeConn, dt: float = 0.1) -> Any:
    conn.t += dt
    return out.command(conn.t, (0.0, 0.3), 0.3, 5.0, None)


def test_guided_turns_the_rover_onto_the_axis_before_dock_is_asked_for() -> None:
    out, rover, conn = output()
    conn.yaw = AXIS + math.radians(6.0)  # 6 deg right of the axis
    tick(out, conn)
    assert rover.modes == [RoverMode.GUIDED] and not rover.steering  # HOLD: nothing to steer
    conn.mode = int(RoverMode.GUIDED)
    for _ in range(10):
        assert tick(out, conn) is not None
    assert RoverMode.DOCK not in rover.modes
    # a turn to the left (negative steering), at DOCK_SPEED = vehicle.design_speed_m_s
    assert all(d < 0 for d, _ in rover.steering)
    assert rover.steering[-1][1] == pytest.approx(Config().vehicle.design_speed_m_s)
    conn.yaw = AXIS - math.radians(0.5)  # within 1 deg: hand over
    tick(out, conn)
    assert rover.modes[-1] == RoverMode.DOCK
    assert rover.steering[-1][0] > 0  # the hold goes on, now a little to the right
    n = len(rover.steering)
    conn.mode = int(RoverMode.DOCK)
    assert tick(out, conn) is None and len(rover.steering) == n  # DOCK steers from now on
    conn.yaw = AXIS + math.radians(8.0)  # DOCK's own turns do not bring GUIDED back
    tick(out, conn)
    assert rover.modes[-1] == RoverMode.DOCK and len(rover.steering) == n


def test_without_alignment_dock_is_asked_for_at_once_and_nothing_is_steered() -> None:
    out, rover, conn = output(align_deg=0.0)
    conn.yaw = AXIS + math.radians(6.0)
    tick(out, conn)
    assert rover.modes == [RoverMode.DOCK]
    for _ in range(10):
        tick(out, conn)
    assert set(rover.modes) == {RoverMode.DOCK} and not rover.steering


def test_a_rover_that_never_gets_onto_the_axis_ends_refused_and_says_why() -> None:
    out, _rover, conn = output()
    conn.yaw = AXIS + math.radians(6.0)
    conn.mode = int(RoverMode.GUIDED)
    for _ in range(95):
        tick(out, conn)
        assert out.verdict(0.3) is None
    for _ in range(10):
        tick(out, conn)
    v = out.verdict(0.3)
    assert v is not None and (v.phase, v.reason) == (Phase.ABORTED, Reason.AUTOPILOT_REFUSED)
    assert "not on the dock axis" in v.message and "+6.0 deg" in v.message


@pytest.mark.parametrize("bad", [-1.0, 31.0, math.nan])
def test_dock_align_deg_is_bounded(bad: float) -> None:
    with pytest.raises(ConfigError, match="dock_align_deg"):
        Config().replace(runtime={"dock_align_deg": bad})
