"""TelemetryStore: what it drops at the link's edge (a hostile or broken autopilot)."""

from __future__ import annotations

import math

import pytest

from lqd_hil.link._mav import mavlink
from lqd_hil.link.telemetry import TelemetryStore


def _attitude(roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.5) -> object:
    return mavlink.MAVLink_attitude_message(1000, roll, pitch, yaw, 0.0, 0.0, 0.1)


@pytest.mark.parametrize("angles", [{"yaw": 124.0}, {"yaw": -3.2}, {"roll": 7.0}, {"pitch": -100.0},
                                    {"yaw": math.nan}])
def test_an_attitude_angle_outside_pi_is_dropped_and_counted(angles: dict[str, float]) -> None:
    """MAVLink's ATTITUDE angles lie in [-pi, pi]: a yaw of 124 rad (a hostile autopilot in the
    fuzz test) is garbage, and taken as a heading it once led to a DOCKED 0.7 m short."""
    store = TelemetryStore()
    assert store.update(_attitude(), 1.0)
    assert not store.update(_attitude(**angles), 2.0)
    assert store.rejected == 1
    att = store.snapshot().attitude
    assert att is not None and att.t_rx_s == 1.0 and att.value.yaw_ned_rad == 0.5
    assert store.history.counts()[0] == 1


def test_angles_at_pi_in_float32_are_kept() -> None:
    store = TelemetryStore()
    pi32 = 3.1415927410125732  # pi rounded to float32, as it arrives on the wire
    assert store.update(_attitude(yaw=pi32), 1.0) and store.update(_attitude(yaw=-pi32), 2.0)
    assert store.rejected == 0
