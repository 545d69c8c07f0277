"""ArduPilotRover against the fake autopilot: what arrives on the wire and how refusals surface."""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import pytest

from lqd_hil.link import (
    SET_ATTITUDE_TARGET_TYPE_MASK,
    ArduPilotRover,
    CommandRejected,
    InvalidSetpoint,
    LinkConfigError,
    LinkDown,
    LinkTimeout,
    MavlinkConnection,
    ParamUnavailable,
    RoverMode,
    WrongVehicle,
)
from lqd_hil.link._mav import mavlink
from lqd_hil.link.ardupilot import DEFAULT_MESSAGE_RATES_HZ, _fallback_rates
from lqd_hil.link.errors import StreamRefused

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


RATE_TOO_FAST = "Requested rate for message ID {id} too fast. Increase SCHED_LOOP_RATE"
NO_AP_MESSAGE = "No ap_message for mavlink id ({id})"
ATTITUDE_ID = mavlink.MAVLINK_MSG_ID_ATTITUDE
VFR_HUD_ID = mavlink.MAVLINK_MSG_ID_VFR_HUD
WHEEL_ID = mavlink.MAVLINK_MSG_ID_WHEEL_DISTANCE
LOCAL_ID = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED


def like_a_rover(fake: FakeAutopilot) -> None:
    """What ArduPilot Rover does: ATTITUDE faster than 40 Hz DENIED (50 Hz loop), WHEEL_DISTANCE
    DENIED (no wheel encoders), each reason sent after the ACK."""
    fake.interval_limits = {ATTITUDE_ID: (40.0, RATE_TOO_FAST), WHEEL_ID: (0.0, NO_AP_MESSAGE)}


def intervals_asked(fake: FakeAutopilot, msg_id: int) -> list[float]:
    return [c.param2 for c in fake.messages("COMMAND_LONG")
            if c.command == 511 and int(c.param1) == msg_id]


def test_fallback_rates_halve_down_to_the_floor() -> None:
    assert _fallback_rates(50.0, 10.0) == [50.0, 25.0, 12.5, 10.0]
    assert _fallback_rates(20.0, 5.0) == [20.0, 10.0, 5.0]
    assert _fallback_rates(1.0, 1.0) == [1.0]


def test_rates_adapt_to_what_a_rover_grants(fake: FakeAutopilot, rover: ArduPilotRover) -> None:
    like_a_rover(fake)
    report = rover.request_message_intervals(window_s=1.0)
    assert [m.name for m in report.messages] == list(DEFAULT_MESSAGE_RATES_HZ)
    cmds = fake.messages("COMMAND_LONG")
    assert all(c.command == 511 and (c.target_system, c.target_component) == (1, 1) for c in cmds)
    # ATTITUDE: 50 Hz DENIED with the reason that came after the ACK, then 25 Hz granted
    att = report["ATTITUDE"]
    assert intervals_asked(fake, ATTITUDE_ID) == [pytest.approx(1e6 / 50), pytest.approx(1e6 / 25)]
    assert [(a.hz, a.result) for a in att.attempts] == [
        (50.0, "MAV_RESULT_DENIED"), (25.0, "MAV_RESULT_ACCEPTED")]
    assert att.granted_hz == 25.0 and att.required
    assert att.texts == ("Requested rate for message ID 30 too fast. Increase SCHED_LOOP_RATE",)
    assert 15.0 <= att.measured_hz <= 30.0 and att.usable
    # WHEEL_DISTANCE: refused at every rate down to its floor, noted, not an error
    wheel = report["WHEEL_DISTANCE"]
    assert [a.hz for a in wheel.attempts] == [20.0, 10.0, 5.0]
    assert {a.result for a in wheel.attempts} == {"MAV_RESULT_DENIED"}
    assert wheel.granted_hz is None and wheel.measured_hz == 0.0 and not wheel.required
    assert wheel.texts == ("No ap_message for mavlink id (9000)",)
    assert any(n.startswith("WHEEL_DISTANCE: asked 20/10/5 Hz (DENIED)") for n in report.notes)
    # the rest granted as asked, each at once, and streamed
    for name in ("VFR_HUD", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "SYSTEM_TIME"):
        m = report[name]
        assert m.granted_hz == DEFAULT_MESSAGE_RATES_HZ[name] and len(m.attempts) == 1, m
    assert 10.0 <= report["VFR_HUD"].measured_hz <= 24.0
    assert report["LOCAL_POSITION_NED"].measured_hz >= 10.0
    # whole periods: a 1 Hz stream reads about 1 Hz in a 1 s window, not 1 or 2
    assert report["SYSTEM_TIME"].measured_hz == pytest.approx(1.0, abs=0.25)
    assert not any(n.startswith(("VFR_HUD", "LOCAL_POSITION_NED")) for n in report.notes)
    d = report.to_dict()
    assert d["window_s"] == 1.0 and d["messages"][0]["attempts"][0] == {
        "hz": 50.0, "result": "MAV_RESULT_DENIED"}


def test_a_required_message_refused_at_every_rate_is_an_error_with_the_texts(
    fake: FakeAutopilot, rover: ArduPilotRover
) -> None:
    fake.interval_limits = {ATTITUDE_ID: (0.0, RATE_TOO_FAST)}
    with pytest.raises(StreamRefused) as info:
        rover.request_message_intervals({"ATTITUDE": 50.0, "VFR_HUD": 20.0}, window_s=0.3)
    e = info.value
    assert isinstance(e, CommandRejected) and e.result == "MAV_RESULT_DENIED"
    assert e.reasons == ("Requested rate for message ID 30 too fast. Increase SCHED_LOOP_RATE",)
    assert e.attempts == 4  # 50, 25, 12.5, 10 Hz
    assert str(e).startswith("MAV_CMD_SET_MESSAGE_INTERVAL for ATTITUDE refused after 4")
    assert "measured 0.0 Hz (needs >= 10 Hz)" in str(e)
    assert e.report is not None and e.report["VFR_HUD"].usable  # the whole negotiation is kept


def test_a_refused_required_message_streamed_at_the_autopilots_default_is_usable(
    make_conn: MakeConn,
) -> None:
    with FakeAutopilot("tcp", default_streams={ATTITUDE_ID: 20.0}) as fake:
        fake.interval_limits = {ATTITUDE_ID: (0.0, RATE_TOO_FAST)}
        r = ArduPilotRover(make_conn(f"tcp:127.0.0.1:{fake.port}"), ack_timeout_s=0.5)
        r.wait_heartbeat(5.0)
        report = r.request_message_intervals({"ATTITUDE": 50.0}, window_s=1.0)
        att = report["ATTITUDE"]
        assert att.granted_hz is None and att.usable and 12.0 <= att.measured_hz <= 24.0


def test_a_required_message_accepted_but_never_streamed_is_an_error(
    fake: FakeAutopilot, rover: ArduPilotRover
) -> None:
    fake.never_stream = {VFR_HUD_ID}
    with pytest.raises(StreamRefused, match=r"VFR_HUD refused after 1 attempt\(s\): NOT_STREAMED"):
        rover.request_message_intervals({"VFR_HUD": 20.0}, window_s=0.3)


def test_an_optional_message_never_streamed_is_only_noted(
    fake: FakeAutopilot, rover: ArduPilotRover
) -> None:
    fake.never_stream = {LOCAL_ID}
    report = rover.request_message_intervals(
        {"ATTITUDE": 20.0, "LOCAL_POSITION_NED": 20.0}, window_s=0.5)
    local = report["LOCAL_POSITION_NED"]
    assert local.granted_hz == 20.0 and local.measured_hz == 0.0 and not local.usable
    assert [n.split(":")[0] for n in report.notes] == ["LOCAL_POSITION_NED"]


def test_a_rate_request_without_ack_is_not_retried_and_the_stream_decides(
    make_conn: MakeConn,
) -> None:
    with FakeAutopilot("tcp", default_streams={ATTITUDE_ID: 20.0}) as fake:
        fake.drop_intervals = {ATTITUDE_ID, WHEEL_ID}
        r = ArduPilotRover(make_conn(f"tcp:127.0.0.1:{fake.port}"), ack_timeout_s=0.2)
        r.wait_heartbeat(5.0)
        report = r.request_message_intervals({"ATTITUDE": 50.0, "WHEEL_DISTANCE": 20.0},
                                             window_s=1.0)
        for name in ("ATTITUDE", "WHEEL_DISTANCE"):
            assert [(a.hz, a.result) for a in report[name].attempts] == [
                (DEFAULT_MESSAGE_RATES_HZ[name], "NO_ACK")]
            assert report[name].granted_hz is None
        assert report["ATTITUDE"].usable  # streamed at the autopilot's own rate


def test_a_refusal_without_reason_waits_for_one_only_once(conn: MavlinkConnection,
                                                          fake: FakeAutopilot) -> None:
    fake.refuse_intervals = {WHEEL_ID}  # FAILED, and no STATUSTEXT at all
    r = ArduPilotRover(conn, ack_timeout_s=0.5, reason_grace_s=0.5)
    t0 = time.monotonic()
    report = r.request_message_intervals({"WHEEL_DISTANCE": 20.0}, window_s=0.2)
    elapsed = time.monotonic() - t0
    assert len(report["WHEEL_DISTANCE"].attempts) == 3 and report["WHEEL_DISTANCE"].texts == ()
    assert elapsed < 1.3  # one 0.5 s wait for a reason, not three


class _ScriptedArrivals:
    """Just what the rate measurement reads of a connection: two arrival tables, 1 s apart."""

    def __init__(self, before: dict[str, tuple[int, float]],
                 after: dict[str, tuple[int, float]]) -> None:
        self.tables = [before, after]
        self.t = 10.0

    def now_s(self) -> float:
        return self.t

    def arrivals(self) -> dict[str, tuple[int, float]]:
        return self.tables.pop(0)

    def wait_until(self, cond: object, timeout_s: float, reason: str) -> None:
        self.t += timeout_s
        raise LinkTimeout(reason, timeout_s)


def test_measured_rates_count_whole_periods_and_never_read_fast() -> None:
    conn = _ScriptedArrivals(
        before={"SYSTEM_TIME": (3, 9.8), "ATTITUDE": (100, 9.99), "VFR_HUD": (50, 9.99)},
        after={"SYSTEM_TIME": (5, 11.0),  # 2 in the window, 1.2 s after the one before it
               "ATTITUDE": (102, 10.03),  # stopped 30 ms into the window
               "VFR_HUD": (50, 9.99),  # nothing since
               "LOCAL_POSITION_NED": (4, 10.9)})  # started during the window
    rates = ArduPilotRover(conn)._measure_rates(1.0)  # type: ignore[arg-type]
    assert rates["SYSTEM_TIME"] == pytest.approx(2 / 1.2)
    assert rates["ATTITUDE"] == pytest.approx(2.0)  # 2 messages over the 1 s window, not 50 Hz
    assert rates["VFR_HUD"] == 0.0
    assert rates["LOCAL_POSITION_NED"] == pytest.approx(4.0)


def test_bad_rate_settings_send_nothing(fake: FakeAutopilot, rover: ArduPilotRover) -> None:
    for kw in ({"rates_hz": {"NOT_A_MESSAGE": 1.0}}, {"rates_hz": {"ATTITUDE": 0.0}},
               {"window_s": 0.0}, {"min_rates_hz": {"ATTITUDE": -1.0}}):
        with pytest.raises(ValueError):
            rover.request_message_intervals(**kw)  # type: ignore[arg-type]
    assert fake.messages("COMMAND_LONG") == []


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
        report = r.request_message_intervals({"ATTITUDE": 20.0, "VFR_HUD": 10.0}, window_s=0.5)
        assert all(m.granted_hz == m.requested_hz and m.usable for m in report.messages)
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


def test_send_steering_clamps_the_speeds_to_the_vehicle_limit(make_conn: MakeConn) -> None:
    """A wrong speed reading (-100 m/s) must not become a wild turn rate: both speeds are
    clamped to +-max_speed_m_s before the turn rate and the thrust are computed."""
    with FakeAutopilot("tcp") as fake:
        r = ArduPilotRover(make_conn(f"tcp:127.0.0.1:{fake.port}"), max_speed_m_s=0.9)
        r.wait_heartbeat(5.0)
        r.read_vehicle_params(timeout_s=0.5)
        sp = r.send_steering(0.5, 5.0, -100.0)
        limit = 0.9 / L_A * math.tan(math.radians(16.0))
        assert sp.yaw_rate_ned_rad_s == pytest.approx(-limit, rel=1e-6)
        assert sp.thrust == pytest.approx(0.9 / 2.0) and sp.thrust_clamped
        assert (sp.speed_est_m_s, sp.speed_cmd_m_s) == (-0.9, 0.9)
        m = fake.wait_for("SET_ATTITUDE_TARGET", count=1)[0]
        assert m.body_yaw_rate == pytest.approx(-limit, rel=1e-6)
        with pytest.raises(LinkConfigError, match="max_speed_m_s"):
            ArduPilotRover(r.conn, max_speed_m_s=0.0)
