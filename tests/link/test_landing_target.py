"""The adapter's DOCK-mode side (docs/dock_mode.md): LANDING_TARGET on the wire and the PLND
check, against the fake autopilot on loopback."""

from __future__ import annotations

import math

import pytest

from lqd_hil.link import ArduPilotRover, MavlinkConnection
from lqd_hil.link._mav import mavlink
from lqd_hil.link.errors import InvalidSetpoint, ParamUnusable

from .fake_autopilot import FakeAutopilot


@pytest.fixture
def rover(conn: MavlinkConnection) -> ArduPilotRover:
    r = ArduPilotRover(conn)
    r.wait_heartbeat(5.0)
    return r


def test_landing_target_is_body_frd_with_ardupilots_sign(fake: FakeAutopilot,
                                                         rover: ArduPilotRover) -> None:
    # our bearing is + to the LEFT; ArduPilot's angle_x is + to the RIGHT (measured on 4.7)
    sent = rover.send_landing_target(math.radians(10.0), math.radians(-2.0), 4.2)
    (m,) = fake.wait_for("LANDING_TARGET")
    assert m.frame == mavlink.MAV_FRAME_BODY_FRD and m.position_valid == 0
    assert m.angle_x == pytest.approx(math.radians(-10.0), abs=1e-6)
    assert m.angle_y == pytest.approx(math.radians(-2.0), abs=1e-6)
    assert m.distance == pytest.approx(4.2, abs=1e-6)
    assert sent.angle_x_rad == pytest.approx(m.angle_x, abs=1e-6)


@pytest.mark.parametrize("args", [(0.1, 0.0, 0.0), (0.1, 0.0, -1.0), (math.nan, 0.0, 3.0),
                                  (0.1, 0.0, math.inf)])
def test_no_landing_target_without_a_usable_distance(fake: FakeAutopilot, rover: ArduPilotRover,
                                                    args: tuple[float, float, float]) -> None:
    with pytest.raises(InvalidSetpoint):
        rover.send_landing_target(*args)
    rover.send_landing_target(0.0, 0.0, 1.0)  # a good one after it: the only one on the wire
    fake.wait_for("LANDING_TARGET")
    assert [m.distance for m in fake.messages("LANDING_TARGET")] == [pytest.approx(1.0)]


def test_plnd_check_names_what_to_set_and_says_restart(fake: FakeAutopilot,
                                                       rover: ArduPilotRover) -> None:
    fake.params.update({"PLND_ENABLED": 0.0, "PLND_TYPE": 2.0, "PLND_ORIENT": 0.0})
    with pytest.raises(ParamUnusable) as err:
        rover.check_precland(timeout_s=0.3, attempts=1)
    text = str(err.value)
    assert "PLND_ENABLED=1" in text and "PLND_TYPE=1" in text and "PLND_ORIENT" not in text
    assert "restart" in text
    fake.params.update({"PLND_ENABLED": 1.0, "PLND_TYPE": 1.0})
    assert rover.check_precland(timeout_s=0.3, attempts=1) == {
        "PLND_ENABLED": 1.0, "PLND_TYPE": 1.0, "PLND_ORIENT": 0.0}


def test_plnd_missing_means_a_firmware_without_precision_landing(rover: ArduPilotRover) -> None:
    with pytest.raises(ParamUnusable, match="precision landing"):
        rover.check_precland(timeout_s=0.2, attempts=1)
