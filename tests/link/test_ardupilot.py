"""ArduPilotRover against the fake autopilot: what arrives on the wire and how refusals surface."""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest

from lqd_hil.link import (
    SET_ATTITUDE_TARGET_TYPE_MASK,
    ArduPilotRover,
    CommandRejected,
    InvalidSetpoint,
    LinkDown,
    LinkTimeout,
    MavlinkConnection,
    ParamUnavailable,
    RoverMode,
    WrongVehicle,
)
from lqd_hil.link._mav import mavlink
from lqd_hil.link.ardupilot import DEFAULT_MESSAGE_RATES_HZ

from .conftest import wait_for
from .fake_autopilot import ROVER_PARAMS, FakeAutopilot

MakeConn = Callable[..., MavlinkConnection]
L_A = 0.335


@pytest.fixture
def rover(conn: MavlinkConnection) -> ArduPilotRover:
    return ArduPilotRover(conn, ack_timeout_s=0.5)


def attitude_targets(fake: FakeAutopilot) -> list[object]:
    return fake.messages("SET_ATTITUDE_TARGET")


# --- vehicle identity ----------------------------------------------------------------------------


def test_wait_heartbeat_accepts_an_ardupilot_rover(rover: ArduPilotRover) -> None:
    hb = rover.wait_heartbeat(timeout_s=2.0)
    assert (hb.mav_type, hb.autopilot, hb.sysid, hb.compid) == (10, 3, 1, 1)


def test_wait_heartbeat_rejects_another_vehicle(make_conn: MakeConn) -> None:
    with FakeAutopilot("tcp", mav_type=2) as copter:  # MAV_TYPE_QUADROTOR
        r = ArduPilotRover(make_conn(f"tcp:127.0.0.1:{copter.port}"))
        with pytest.raises(WrongVehicle, match=r"type 2.*ArduPilot Rover"):
            r.wait_heartbeat(timeout_s=5.0)


def test_wait_heartbeat_times_out_with_the_link_state(make_conn: MakeConn) -> None:
    with FakeAutopilot("tcp") as silent:
        silent.send_heartbeats = False
        r = ArduPilotRover(make_conn(f"tcp:127.0.0.1:{silent.port}"))
        with pytest.raises(LinkTimeout, match=r"HEARTBEAT.*no vehicle heartbeat yet"):
            r.wait_heartbeat(timeout_s=0.3)
        with pytest.raises(LinkDown, match="no vehicle heartbeat"):
            r.stop()  # nothing may be sent to an unknown vehicle


# --- message rates -------------------------------------------------------------------------------


def test_request_message_intervals(fake: FakeAutopilot, rover: ArduPilotRover) -> None:
    fake.refuse_intervals = {mavlink.MAVLINK_MSG_ID_WHEEL_DISTANCE}  # no wheel encoders
    out = rover.request_message_intervals(timeout_s=1.0)
    assert out == {name: name != "WHEEL_DISTANCE" for name in DEFAULT_MESSAGE_RATES_HZ}
    cmds = fake.messages("COMMAND_LONG")
    assert all(c.command == 511 and (c.target_system, c.target_component) == (1, 1) for c in cmds)
    asked = {int(c.param1): c.param2 for c in cmds}
    assert asked[mavlink.MAVLINK_MSG_ID_ATTITUDE] == pytest.approx(1e6 / 50.0)
    assert asked[mavlink.MAVLINK_MSG_ID_VFR_HUD] == pytest.approx(1e6 / 20.0)
    assert asked[mavlink.MAVLINK_MSG_ID_SYSTEM_TIME] == pytest.approx(1e6)
    assert set(asked) == {getattr(mavlink, f"MAVLINK_MSG_ID_{n}") for n in DEFAULT_MESSAGE_RATES_HZ}


def test_a_refused_required_rate_is_an_error(fake: FakeAutopilot, rover: ArduPilotRover) -> None:
    fake.refuse_intervals = {mavlink.MAVLINK_MSG_ID_ATTITUDE}
    with pytest.raises(CommandRejected, match=r"SET_MESSAGE_INTERVAL.*MAV_RESULT_FAILED"):
        rover.request_message_intervals({"ATTITUDE": 50.0}, timeout_s=0.3)


# --- parameters ----------------------------------------------------------------------------------


def test_read_vehicle_params_with_a_lost_request(
    fake: FakeAutopilot, rover: ArduPilotRover
) -> None:
    fake.param_drops = 1  # the first PARAM_REQUEST_READ goes unanswered
    p = rover.read_vehicle_params(timeout_s=0.3)
    assert p.wp_speed_m_s == 2.0 and p.cruise_speed_m_s == 1.5
    assert (p.fs_gcs_enable, p.fs_gcs_timeout_s, p.fs_timeout_s, p.gcs_sysid) == (1, 5.0, 1.5, 255)
    assert p.warnings(companion_sysid=255) == ()
    assert rover.wp_speed_m_s == 2.0
    reqs = [m.param_id for m in fake.messages("PARAM_REQUEST_READ")]
    assert reqs[:2] == ["WP_SPEED", "WP_SPEED"]  # retried
    assert all(m.param_index == -1 for m in fake.messages("PARAM_REQUEST_READ"))


def test_failsafe_warnings_name_the_fix(make_conn: MakeConn) -> None:
    params = dict(ROVER_PARAMS, FS_GCS_ENABLE=0.0)
    del params["MAV_GCS_SYSID"]
    params["SYSID_MYGCS"] = 1.0  # a Rover before 4.7 whose GCS id is not the companion's
    with FakeAutopilot("tcp", params=params) as fake:
        r = ArduPilotRover(make_conn(f"tcp:127.0.0.1:{fake.port}"))
        r.wait_heartbeat(5.0)
        p = r.read_vehicle_params(timeout_s=0.2, attempts=1)
        assert p.gcs_sysid == 1
        text = " | ".join(p.warnings(companion_sysid=255))
        assert "FS_GCS_ENABLE=0" in text
        assert "MAV_GCS_SYSID=1 but the companion is system 255" in text


def test_missing_wp_speed_is_unavailable(make_conn: MakeConn) -> None:
    with FakeAutopilot("tcp", params={"CRUISE_SPEED": 1.0}) as fake:
        r = ArduPilotRover(make_conn(f"tcp:127.0.0.1:{fake.port}"))
        r.wait_heartbeat(5.0)
        with pytest.raises(ParamUnavailable, match=r"WP_SPEED.*no PARAM_VALUE after 2"):
            r.read_vehicle_params(timeout_s=0.1, attempts=2)
        assert len(fake.messages("PARAM_REQUEST_READ")) == 2
        with pytest.raises(ParamUnavailable, match="read_vehicle_params"):
            r.send_steering(0.0, 0.3, 0.3)


def test_zero_wp_speed_is_refused(make_conn: MakeConn) -> None:
    with FakeAutopilot("tcp", params=dict(ROVER_PARAMS, WP_SPEED=0.0)) as fake:
        r = ArduPilotRover(make_conn(f"tcp:127.0.0.1:{fake.port}"))
        r.wait_heartbeat(5.0)
        with pytest.raises(ParamUnavailable, match="WP_SPEED > 0"):
            r.read_vehicle_params(timeout_s=0.3)


def test_bad_param_name(rover: ArduPilotRover) -> None:
    with pytest.raises(ValueError, match="bad parameter name"):
        rover.read_param("wp_speed")


# --- modes and arming ----------------------------------------------------------------------------


def test_set_guided_retries_until_the_vehicle_has_a_position(
    fake: FakeAutopilot, rover: ArduPilotRover
) -> None:
    fake.mode_refusals = 2
    out = rover.set_guided(timeout_s=5.0, retry_interval_s=0.05)
    assert out.attempts == 3
    assert "Mode change to GUIDED failed: requires position" in out.reasons
    cmds = [c for c in fake.messages("COMMAND_LONG") if c.command == 176]
    assert [(c.param1, c.param2) for c in cmds] == [(1.0, 15.0)] * 3
    assert [c.confirmation for c in cmds] == [0, 1, 2]
    assert rover.conn.snapshot().heartbeat.value.custom_mode == RoverMode.GUIDED  # type: ignore[union-attr]


def test_arm_refused_surfaces_the_prearm_reason(fake: FakeAutopilot, rover: ArduPilotRover) -> None:
    fake.arm_refusals = -1  # never ready
    with pytest.raises(CommandRejected) as info:
        rover.arm(timeout_s=0.5, retry_interval_s=0.1)
    err = info.value
    assert err.result == "MAV_RESULT_FAILED"
    assert err.reasons == ("PreArm: AHRS: waiting for home",)
    assert err.attempts >= 2
    assert "PreArm: AHRS: waiting for home" in str(err)
    arms = [c for c in fake.messages("COMMAND_LONG") if c.command == 400]
    assert len(arms) == err.attempts and all(c.param1 == 1.0 for c in arms)


def test_arm_succeeds_after_refusals(fake: FakeAutopilot, rover: ArduPilotRover) -> None:
    fake.arm_refusals = 2
    out = rover.arm(timeout_s=5.0, retry_interval_s=0.05)
    assert out.attempts == 3 and out.reasons == ("PreArm: AHRS: waiting for home",)
    assert rover.conn.snapshot().heartbeat.value.armed  # type: ignore[union-attr]
    rover.disarm()
    assert not rover.conn.snapshot().heartbeat.value.armed  # type: ignore[union-attr]


def test_unsupported_command_is_not_retried(fake: FakeAutopilot, rover: ArduPilotRover) -> None:
    with pytest.raises(CommandRejected, match="UNSUPPORTED"):
        rover.command_long(mavlink.MAV_CMD_DO_SET_SERVO, 1.0, 1500.0, timeout_s=5.0)
    assert len([c for c in fake.messages("COMMAND_LONG") if c.command == 183]) == 1


def test_hold_and_request_hold(fake: FakeAutopilot, rover: ArduPilotRover) -> None:
    rover.set_guided(timeout_s=2.0)
    rover.hold(timeout_s=2.0)
    assert fake.custom_mode == RoverMode.HOLD
    fake.custom_mode = RoverMode.GUIDED
    rover.request_hold()  # non-blocking
    rover.wait_mode(RoverMode.HOLD, timeout_s=2.0)


# --- the command ---------------------------------------------------------------------------------


@pytest.fixture
def ready(rover: ArduPilotRover) -> ArduPilotRover:
    rover.read_vehicle_params(timeout_s=0.5)
    return rover


def test_send_steering_fields_and_signs(fake: FakeAutopilot, ready: ArduPilotRover) -> None:
    sp = ready.send_steering(0.2, 0.3, 0.25)
    neg = ready.send_steering(-0.1, 0.3, 0.25)
    msgs = fake.wait_for("SET_ATTITUDE_TARGET", count=2)
    m = msgs[0]
    assert m.type_mask == SET_ATTITUDE_TARGET_TYPE_MASK == 131
    assert (m.target_system, m.target_component) == (1, 1)
    assert list(m.q) == [1.0, 0.0, 0.0, 0.0]
    assert m.body_yaw_rate == pytest.approx(0.25 / L_A * math.tan(0.2), rel=1e-6)
    assert m.body_yaw_rate > 0  # positive delta turns right = clockwise = positive NED yaw rate
    assert m.thrust == pytest.approx(0.3 / 2.0)  # speed / WP_SPEED
    assert (m.body_roll_rate, m.body_pitch_rate) == (0.0, 0.0)
    assert msgs[1].body_yaw_rate == pytest.approx(0.25 / L_A * math.tan(-0.1), rel=1e-6)
    assert msgs[1].body_yaw_rate < 0
    assert sp.yaw_rate_ned_rad_s == pytest.approx(m.body_yaw_rate, rel=1e-6)
    assert sp.thrust == pytest.approx(m.thrust) and not sp.thrust_clamped
    assert neg.delta_rad == -0.1 and not neg.steer_clamped


def test_send_steering_clamps_thrust_and_steering(
    fake: FakeAutopilot, ready: ArduPilotRover
) -> None:
    fast = ready.send_steering(0.5, 5.0, 0.3)  # beyond WP_SPEED, beyond 16 degrees
    back = ready.send_steering(0.0, -0.4, 0.3)
    assert fast.thrust == 1.0 and fast.thrust_clamped
    assert fast.delta_rad == pytest.approx(math.radians(16.0)) and fast.steer_clamped
    assert back.thrust == pytest.approx(-0.2)
    msgs = fake.wait_for("SET_ATTITUDE_TARGET", count=2)
    assert msgs[0].thrust == 1.0
    assert msgs[0].body_yaw_rate == pytest.approx(
        0.3 / L_A * math.tan(math.radians(16.0)), rel=1e-6
    )
    assert msgs[1].thrust == pytest.approx(-0.2)


@pytest.mark.parametrize(
    "args", [(math.nan, 0.3, 0.3), (0.1, math.inf, 0.3), (0.1, 0.3, -math.inf)]
)
def test_non_finite_setpoint_sends_a_stop(
    fake: FakeAutopilot, ready: ArduPilotRover, args: tuple[float, float, float]
) -> None:
    with pytest.raises(InvalidSetpoint, match="sent a stop"):
        ready.send_steering(*args)
    msgs = fake.wait_for("SET_ATTITUDE_TARGET")
    assert len(msgs) == 1
    assert (msgs[0].body_yaw_rate, msgs[0].thrust, msgs[0].type_mask) == (0.0, 0.0, 131)


def test_stop(fake: FakeAutopilot, ready: ArduPilotRover) -> None:
    ready.send_steering(0.1, 0.3, 0.3)
    sp = ready.stop()
    assert (sp.yaw_rate_ned_rad_s, sp.thrust) == (0.0, 0.0)
    last = fake.wait_for("SET_ATTITUDE_TARGET", count=2)[-1]
    assert (last.body_yaw_rate, last.thrust) == (0.0, 0.0)


def test_setpoints_are_never_repeated_by_the_link(
    fake: FakeAutopilot, ready: ArduPilotRover
) -> None:
    ready.send_steering(0.1, 0.3, 0.3)
    fake.wait_for("HEARTBEAT", count=len(fake.messages("HEARTBEAT")) + 2, timeout_s=5.0)
    assert len(attitude_targets(fake)) == 1  # two heartbeats later, still the single setpoint


def test_startup_sequence_over_the_serial_pseudo_terminal(make_conn: MakeConn) -> None:
    with FakeAutopilot("pty") as fake:
        conn = make_conn(f"serial:{fake.device}:921600")
        r = ArduPilotRover(conn, ack_timeout_s=0.5)
        r.wait_heartbeat(timeout_s=5.0)
        assert all(r.request_message_intervals(timeout_s=1.0).values())
        assert r.read_vehicle_params(timeout_s=0.5).wp_speed_m_s == 2.0
        r.set_guided(timeout_s=2.0)
        r.arm(timeout_s=2.0)
        r.send_steering(0.05, 0.3, 0.0)  # at standstill: no turn rate yet, thrust 0.15
        r.stop()
        r.hold(timeout_s=2.0)
        sats = fake.wait_for("SET_ATTITUDE_TARGET", count=2)
        assert (sats[0].body_yaw_rate, sats[0].thrust) == (0.0, pytest.approx(0.15))
        assert (fake.custom_mode, fake.armed) == (RoverMode.HOLD, True)
        wait_for(conn.link_alive)


def test_bad_adapter_settings(conn: MavlinkConnection) -> None:
    with pytest.raises(ValueError):
        ArduPilotRover(conn, wheelbase_m=0.0)
    with pytest.raises(ValueError):
        ArduPilotRover(conn, max_steer_rad=2.0)
    with pytest.raises(ValueError):
        ArduPilotRover(conn).set_wp_speed(math.nan)
