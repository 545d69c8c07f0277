"""pymavlink client suite, written from ArduPilot Rover's documented behaviour (docs/ardupilot.md).

Each test starts ``python -m sitl`` on free ports. Times are checked against the vehicle's
``time_boot_ms`` (simulation time) so that ``--speedup`` keeps the suite short.
"""

from __future__ import annotations

import math
import os
import signal
import statistics
import time

import numpy as np
import pytest
import serial

os.environ["MAVLINK20"] = "1"
import itertools

from pymavlink import mavutil
from waiting import WaitTimeout, wait_for

ML = mavutil.mavlink
GUIDED, HOLD, MANUAL = 15, 4, 0

pytestmark = pytest.mark.sitl


def ready_vehicle(sitl_factory, client_factory, *args: str):
    s = sitl_factory("--prearm-delay", "0", "--ekf-delay", "0", *args)
    c = client_factory(s.tcp)
    c.wait_heartbeat()
    return s, c


def test_heartbeat_fields(sitl_factory, client_factory) -> None:
    s = sitl_factory()
    c = client_factory(s.tcp)
    hb = c.wait_heartbeat()
    assert hb.type == ML.MAV_TYPE_GROUND_ROVER == 10
    assert hb.autopilot == ML.MAV_AUTOPILOT_ARDUPILOTMEGA == 3
    assert hb.custom_mode == MANUAL
    assert hb.base_mode & ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & ML.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == ML.MAV_STATE_STANDBY
    assert hb.mavlink_version == 3
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1


def test_arming_refused_early_with_prearm_then_accepted(sitl_factory, client_factory) -> None:
    s = sitl_factory("--prearm-delay", "3", "--speedup", "4")
    c = client_factory(s.tcp)
    c.wait_heartbeat()
    assert c.arm() == ML.MAV_RESULT_FAILED
    txt = c.wait_text(lambda t: t.startswith("PreArm:"), 2.0)
    assert txt.severity <= ML.MAV_SEVERITY_CRITICAL

    def armed_now() -> bool:
        return c.arm() == ML.MAV_RESULT_ACCEPTED

    wait_for(armed_now, 10.0, "arming to be accepted after the prearm delay", poll_s=0.1)
    att = c.wait_msg("ATTITUDE")
    assert att.time_boot_ms >= 3000
    hb = c.wait_msg("HEARTBEAT", 3.0, lambda m: m.base_mode & ML.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb.system_status == ML.MAV_STATE_ACTIVE


def test_mode_changes_with_acks_and_guided_needs_position(sitl_factory, client_factory) -> None:
    s = sitl_factory("--prearm-delay", "0", "--ekf-delay", "2", "--speedup", "4")
    c = client_factory(s.tcp)
    c.wait_heartbeat()
    assert c.set_mode(HOLD) == ML.MAV_RESULT_ACCEPTED
    c.wait_mode(HOLD)
    assert c.set_mode(GUIDED) == ML.MAV_RESULT_FAILED  # no position estimate yet
    c.wait_text(lambda t: t == "Flight mode change failed", 2.0)
    wait_for(lambda: c.set_mode(GUIDED) == ML.MAV_RESULT_ACCEPTED, 10.0, "GUIDED accepted",
             poll_s=0.1)
    c.wait_mode(GUIDED)
    # SET_MODE (message 11) is acknowledged with command = 11
    c.m.mav.set_mode_send(1, ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MANUAL)
    ack = c.wait_msg("COMMAND_ACK", 3.0, lambda a: a.command == ML.MAVLINK_MSG_ID_SET_MODE)
    assert ack.result == ML.MAV_RESULT_ACCEPTED
    c.wait_mode(MANUAL)
    assert c.set_mode(77) == ML.MAV_RESULT_FAILED
    # every COMMAND_LONG gets an ACK; unknown ones say UNSUPPORTED
    assert c.command(ML.MAV_CMD_DO_DIGICAM_CONTROL) == ML.MAV_RESULT_UNSUPPORTED
    assert c.command(ML.MAV_CMD_COMPONENT_ARM_DISARM, 5) == ML.MAV_RESULT_UNSUPPORTED


def drive(c, rate: float, thrust: float, duration_s: float):
    """Send turn-rate setpoints while collecting telemetry; returns ATTITUDE and VFR_HUD."""
    att, hud = [], []
    t_end = time.monotonic() + duration_s
    next_sp = 0.0
    while time.monotonic() < t_end:
        now = time.monotonic()
        if now >= next_sp:
            c.turn_rate_thrust(rate, thrust)
            c.heartbeat()
            next_sp = now + 0.02
        m = c.recv(0.01)
        if m is None:
            continue
        if m.get_type() == "ATTITUDE":
            att.append(m)
        elif m.get_type() == "VFR_HUD":
            hud.append(m)
    return att, hud


def set_param(c, name: str, value: float) -> float:
    c.m.mav.param_set_send(1, 1, name.encode(), value, ML.MAV_PARAM_TYPE_REAL32)
    pv = c.wait_msg("PARAM_VALUE", 3.0, lambda p: p.param_id == name)
    return float(pv.param_value)


def test_turn_rate_and_thrust_give_wp_speed_and_clockwise_yaw(sitl_factory,
                                                              client_factory) -> None:
    _s, c = ready_vehicle(sitl_factory, client_factory, "--tuning", "tuned", "--speedup", "2",
                         "--no-noise")
    # WP_SPEED and CRUISE_SPEED set apart: speed = thrust x WP_SPEED
    assert set_param(c, "WP_SPEED", 1.0) == pytest.approx(1.0)
    assert set_param(c, "CRUISE_SPEED", 3.0) == pytest.approx(3.0)
    assert c.arm() == ML.MAV_RESULT_ACCEPTED
    assert c.set_mode(GUIDED) == ML.MAV_RESULT_ACCEPTED
    att, hud = drive(c, 0.15, 0.4, 4.0)
    t0 = att[-1].time_boot_ms
    late_att = [a for a in att if a.time_boot_ms > t0 - 2000]
    late_hud = [h for h in hud if h.groundspeed > 0 and h is not None][-4:]
    assert statistics.median(h.groundspeed for h in late_hud) == pytest.approx(0.4, abs=0.03)
    assert statistics.median(a.yawspeed for a in late_att) == pytest.approx(0.15, abs=0.03)
    # clockwise positive: yaw grows
    assert late_att[-1].yaw > late_att[0].yaw
    # and negative rate turns left
    att2, _ = drive(c, -0.15, 0.4, 2.5)
    assert statistics.median(a.yawspeed for a in att2[-10:]) < -0.1


def test_stops_three_seconds_after_last_setpoint(sitl_factory, client_factory) -> None:
    _s, c = ready_vehicle(sitl_factory, client_factory, "--speedup", "3", "--no-noise")
    assert c.arm() == ML.MAV_RESULT_ACCEPTED
    assert c.set_mode(GUIDED) == ML.MAV_RESULT_ACCEPTED
    att, _ = drive(c, 0.0, 0.2, 2.0)
    last_sp_ms = att[-1].time_boot_ms
    txt = c.wait_text(lambda t: t == "target not received last 3secs, stopping", 5.0)
    after = c.wait_msg("ATTITUDE", 2.0)
    assert 2.9 <= (after.time_boot_ms - last_sp_ms) / 1000 <= 3.6
    assert txt.severity == ML.MAV_SEVERITY_WARNING
    hud = c.wait_msg("VFR_HUD", 6.0, lambda h: h.groundspeed < 0.01)
    assert hud.groundspeed < 0.01
    hb = c.wait_heartbeat()
    assert hb.custom_mode == GUIDED  # stays in GUIDED, stopped


def test_gcs_failsafe_switches_to_hold(sitl_factory, client_factory) -> None:
    s, c = ready_vehicle(sitl_factory, client_factory, "--speedup", "5",
                         "--param", "FS_GCS_ENABLE=1")
    other = client_factory(s.tcp, source_system=200)
    assert c.arm() == ML.MAV_RESULT_ACCEPTED
    assert c.set_mode(GUIDED) == ML.MAV_RESULT_ACCEPTED
    # GCS (sysid 255 = MAV_GCS_SYSID) heartbeats, then silence; sysid 200 keeps beating
    t_end = time.monotonic() + 1.0
    while time.monotonic() < t_end:
        c.heartbeat()
        other.heartbeat()
        c.recv(0.05)
    last = c.wait_msg("ATTITUDE").time_boot_ms
    hb = None
    t_end = time.monotonic() + 5.0
    while time.monotonic() < t_end:
        other.heartbeat()
        m = c.recv(0.05)
        if m is not None and m.get_type() == "HEARTBEAT" and m.custom_mode == HOLD:
            hb = m
            break
    assert hb is not None, "no switch to HOLD"
    assert hb.system_status == ML.MAV_STATE_CRITICAL
    fs = [m for m in c.msgs if m.get_type() == "STATUSTEXT" and m.text == "GCS Failsafe"]
    assert fs
    rec = s.record()
    ev = [e for e in rec["events"] if e["kind"] == "failsafe" and e.get("active")]
    # FS_GCS_TIMEOUT 5 s + FS_TIMEOUT 1.5 s after the last heartbeat (sent a little before
    # the ATTITUDE whose time we took)
    assert ev and 6.0 <= ev[0]["t_s"] - last / 1000 <= 7.0


def test_message_intervals_within_ten_percent(sitl_factory, client_factory) -> None:
    _s, c = ready_vehicle(sitl_factory, client_factory, "--speedup", "4")
    req = {ML.MAVLINK_MSG_ID_ATTITUDE: 50_000, ML.MAVLINK_MSG_ID_VFR_HUD: 200_000,
           ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 100_000}
    for msgid, us in req.items():
        assert c.command(ML.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, us) == ML.MAV_RESULT_ACCEPTED
    assert c.command(ML.MAV_CMD_SET_MESSAGE_INTERVAL, 999, 1000) == ML.MAV_RESULT_DENIED
    msgs = c.drain(2.5)
    for mtype, msgid in (("ATTITUDE", 30), ("VFR_HUD", 74), ("LOCAL_POSITION_NED", 32)):
        times = [m.time_boot_ms for m in msgs if m.get_type() == mtype] if mtype != "VFR_HUD" \
            else None
        if times is None:
            # VFR_HUD has no timestamp: count against ATTITUDE's sim-time span
            att = [m.time_boot_ms for m in msgs if m.get_type() == "ATTITUDE"]
            n = sum(1 for m in msgs if m.get_type() == "VFR_HUD")
            span_s = (att[-1] - att[0]) / 1000
            assert n / span_s == pytest.approx(5.0, rel=0.1)
            continue
        d = [b - a for a, b in itertools.pairwise(times)]
        assert statistics.median(d) == pytest.approx(req[msgid] / 1000, rel=0.1)
        assert max(d) <= req[msgid] / 1000 * 1.1 + 10
    # REQUEST_MESSAGE sends it once; GET_MESSAGE_INTERVAL reports the rate
    assert c.command(ML.MAV_CMD_REQUEST_MESSAGE, ML.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    c.wait_msg("AUTOPILOT_VERSION", 2.0, include_seen=True)
    assert c.command(ML.MAV_CMD_GET_MESSAGE_INTERVAL, 30) == ML.MAV_RESULT_ACCEPTED
    mi = c.wait_msg("MESSAGE_INTERVAL", 2.0, include_seen=True)
    assert mi.message_id == 30 and mi.interval_us == 50_000


def _ack_then_text(c, msgid: int, interval_us: int, text: str | None) -> int:
    """SET_MESSAGE_INTERVAL; with ``text``, that STATUSTEXT must come after the ACK (cut to the
    field's 50 characters, as ArduPilot's send_text does)."""
    c.msgs.clear()
    result = c.command(ML.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, interval_us)
    if text is not None:
        text = text[:50]
        c.wait_text(lambda t: t == text, 2.0)
        kinds = [(m.get_type(), getattr(m, "text", None)) for m in c.msgs
                 if m.get_type() in ("COMMAND_ACK", "STATUSTEXT")]
        assert kinds.index(("STATUSTEXT", text)) > kinds.index(("COMMAND_ACK", None))
    return result


def test_message_rates_follow_ardupilots_scheduler_rule(sitl_factory, client_factory) -> None:
    """GCS_MAVLINK::set_message_interval: faster than 0.8 x SCHED_LOOP_RATE (50 Hz) is DENIED,
    ids Rover has no ap_message for too; each with its STATUSTEXT after the ACK."""
    _s, c = ready_vehicle(sitl_factory, client_factory, "--speedup", "4")
    too_fast = "Requested rate for message ID 30 too fast. Increase SCHED_LOOP_RATE"
    assert _ack_then_text(c, 30, 20_000, too_fast) == ML.MAV_RESULT_DENIED  # 50 Hz
    assert _ack_then_text(c, 30, 24_999, too_fast) == ML.MAV_RESULT_DENIED  # 24 ms < 25 ms
    assert _ack_then_text(c, 30, 25_000, None) == ML.MAV_RESULT_ACCEPTED  # 40 Hz: the limit
    assert _ack_then_text(c, 30, 40_000, None) == ML.MAV_RESULT_ACCEPTED  # 25 Hz
    assert _ack_then_text(c, 9000, 50_000, "No ap_message for mavlink id (9000)") \
        == ML.MAV_RESULT_DENIED  # WHEEL_DISTANCE: Rover does not stream it
    assert _ack_then_text(c, 74, 20_000,
                          "Requested rate for message ID 74 too fast. Increase SCHED_LOOP_RATE") \
        == ML.MAV_RESULT_DENIED
    assert _ack_then_text(c, 30, -5, None) == ML.MAV_RESULT_DENIED
    # ATTITUDE really runs at the accepted 25 Hz
    att = [m.time_boot_ms for m in c.drain(1.0) if m.get_type() == "ATTITUDE"]
    assert statistics.median(b - a for a, b in itertools.pairwise(att)) == 40
    # a faster loop allows faster messages
    c.m.mav.param_set_send(1, 1, b"SCHED_LOOP_RATE", 100, ML.MAV_PARAM_TYPE_INT16)
    c.wait_msg("PARAM_VALUE", 2.0, lambda m: m.param_id == "SCHED_LOOP_RATE"
               and m.param_value == 100)
    assert _ack_then_text(c, 30, 20_000, None) == ML.MAV_RESULT_ACCEPTED


def test_realism_telemetry_shows_crab_and_low_speed_report(sitl_factory, client_factory) -> None:
    """In lockstep over MAVLink: LOCAL_POSITION_NED moves (and its velocity points) 1.6 deg
    anticlockwise of ATTITUDE's yaw; VFR_HUD and the velocity read 5.4 % below the positions."""
    s = sitl_factory("--profile", "realism", "--lockstep", "--prearm-delay", "0", "--seed", "4")
    c = client_factory(s.tcp)
    c.wait_heartbeat()
    assert c.arm() == 0 and c.set_mode(GUIDED) == 0
    for msgid in (30, 32, 74):
        assert c.command(ML.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, 50_000) == 0
    rows = []
    for k in range(240):
        c.msgs.clear()
        c.turn_rate_thrust(0.0, 0.15)  # 0.3 m/s
        want = 50 * (k + 1)
        att = c.wait_msg("ATTITUDE", 3.0, lambda m, w=want: m.time_boot_ms == w,
                         include_seen=True)
        lpn = c.wait_msg("LOCAL_POSITION_NED", 3.0, lambda m, w=want: m.time_boot_ms == w,
                         include_seen=True)
        hud = c.wait_msg("VFR_HUD", 3.0, include_seen=True)
        rows.append((att.yaw, lpn.x, lpn.y, lpn.vx, lpn.vy, hud.groundspeed))
    a = np.array(rows[80:])  # after the speed has settled (4 s)
    course = np.arctan2(np.diff(a[:, 2]), np.diff(a[:, 1]))
    off_pos = np.degrees(np.angle(np.exp(1j * (course - a[1:, 0]))))
    off_vel = np.degrees(np.angle(np.exp(1j * (np.arctan2(a[:, 4], a[:, 3]) - a[:, 0]))))
    assert float(np.mean(off_pos)) == pytest.approx(-1.6, abs=0.2)
    assert float(np.mean(off_vel)) == pytest.approx(-1.6, abs=0.2)
    pos_speed = np.hypot(np.diff(a[:, 1]), np.diff(a[:, 2])) / 0.05
    assert float(np.mean(a[1:, 5]) / np.mean(pos_speed)) == pytest.approx(0.946, abs=0.01)
    assert float(np.mean(np.hypot(a[:, 3], a[:, 4])) / np.mean(pos_speed)) \
        == pytest.approx(0.946, abs=0.01)


def test_param_read_set_round_trip(sitl_factory, client_factory) -> None:
    _s, c = ready_vehicle(sitl_factory, client_factory)
    for name, default in (("WP_SPEED", 2.0), ("CRUISE_SPEED", 2.0), ("FS_GCS_TIMEOUT", 5.0),
                          ("FS_TIMEOUT", 1.5), ("ATC_STR_RAT_FF", 0.2)):
        c.m.mav.param_request_read_send(1, 1, name.encode(), -1)
        pv = c.wait_msg("PARAM_VALUE", 3.0, lambda p, n=name: p.param_id == n)
        assert pv.param_value == pytest.approx(default)
    assert set_param(c, "ATC_STR_RAT_FF", 0.9) == pytest.approx(0.9)
    c.m.mav.param_request_read_send(1, 1, b"ATC_STR_RAT_FF", -1)
    pv = c.wait_msg("PARAM_VALUE", 3.0, lambda p: p.param_id == "ATC_STR_RAT_FF")
    assert pv.param_value == pytest.approx(0.9)
    # Rover has no GUID_TIMEOUT: no PARAM_VALUE at all
    c.m.mav.param_request_read_send(1, 1, b"GUID_TIMEOUT", -1)
    with pytest.raises(WaitTimeout):
        c.wait_msg("PARAM_VALUE", 1.0, lambda p: p.param_id == "GUID_TIMEOUT")
    c.m.mav.param_request_list_send(1, 1)
    first = c.wait_msg("PARAM_VALUE", 3.0)
    seen = {first.param_id}
    deadline = time.monotonic() + 5.0
    while len(seen) < first.param_count and time.monotonic() < deadline:
        m = c.recv(0.05)
        if m is not None and m.get_type() == "PARAM_VALUE":
            seen.add(m.param_id)
    assert len(seen) == first.param_count


def test_signing_rejects_unsigned_commands(sitl_factory, client_factory) -> None:
    key = bytes(range(32))
    s = sitl_factory("--prearm-delay", "0", "--ekf-delay", "0", "--signing-key", key.hex())
    unsigned = client_factory(s.tcp)
    unsigned.wait_heartbeat()
    with pytest.raises(WaitTimeout):
        unsigned.command(ML.MAV_CMD_DO_SET_MODE, 1, HOLD, timeout_s=1.5)
    wrong = client_factory(s.tcp, key=bytes(32))
    with pytest.raises(WaitTimeout):
        wrong.command(ML.MAV_CMD_DO_SET_MODE, 1, HOLD, timeout_s=1.5)
    signed = client_factory(s.tcp, key=key)
    assert signed.set_mode(HOLD) == ML.MAV_RESULT_ACCEPTED
    assert signed.wait_mode(HOLD).get_signed()  # the vehicle signs what it sends


def test_serial_over_pty_with_pyserial(sitl_factory) -> None:
    s = sitl_factory("--serial-pty", "--prearm-delay", "0", "--ekf-delay", "0")
    path = s.info["serial_pty"]
    assert path and os.path.exists(path)
    port = serial.Serial(path, 115200, timeout=0.05)
    try:
        mav = ML.MAVLink(port, srcSystem=255, srcComponent=190)
        mav.robust_parsing = True

        def read(mtype: str, cond=lambda m: True):
            buf = port.read(4096)
            for m in mav.parse_buffer(buf) or []:
                if m.get_type() == mtype and cond(m):
                    return m
            return None

        wait_for(lambda: read("HEARTBEAT"), 5.0, "heartbeat on the pty")
        mav.command_long_send(1, 1, ML.MAV_CMD_DO_SET_MODE, 0, 1, HOLD, 0, 0, 0, 0, 0)
        ack = wait_for(lambda: read("COMMAND_ACK"), 5.0, "ACK on the pty")
        assert ack.result == ML.MAV_RESULT_ACCEPTED
    finally:
        port.close()


def test_udp_and_several_tcp_clients_at_once(sitl_factory, client_factory) -> None:
    s = sitl_factory("--udp-port", "0", "--prearm-delay", "0", "--ekf-delay", "0")
    a = client_factory(s.tcp)
    b = client_factory(s.tcp, source_system=254)
    u = client_factory(f"udpout:127.0.0.1:{s.info['udp_port']}", source_system=253)
    u.heartbeat()
    for c in (a, b, u):
        c.wait_heartbeat()
    assert b.set_mode(HOLD) == ML.MAV_RESULT_ACCEPTED
    a.wait_mode(HOLD)
    u.wait_mode(HOLD)
    assert u.set_mode(MANUAL) == ML.MAV_RESULT_ACCEPTED
    a.wait_mode(MANUAL)


def test_position_target_masks_as_rover(sitl_factory, client_factory) -> None:
    _s, c = ready_vehicle(sitl_factory, client_factory, "--speedup", "2", "--tuning", "tuned")
    assert c.arm() == 0 and c.set_mode(GUIDED) == 0
    t_end = time.monotonic() + 2.0
    while time.monotonic() < t_end:  # 1511, BODY_NED: vx + yaw rate
        c.m.mav.set_position_target_local_ned_send(0, 1, 1, ML.MAV_FRAME_BODY_NED, 1511,
                                                   0, 0, 0, 0.4, 0, 0, 0, 0, 0, 0, 0.1)
        c.recv(0.02)
    hud = c.wait_msg("VFR_HUD", 2.0)
    assert hud.groundspeed == pytest.approx(0.4, abs=0.06)
    # acceleration bits not masked: ignored with ArduPilot's message
    c.m.mav.set_position_target_local_ned_send(0, 1, 1, ML.MAV_FRAME_BODY_NED, 1511 & ~0xC0,
                                               0, 0, 0, 0.4, 0, 0, 0, 0, 0, 0, 0.1)
    # (ArduPilot's text is longer than STATUSTEXT's 50 characters: it arrives cut)
    txt = c.wait_text(lambda t: t.startswith("Ignoring SET_POSITION_TARGET_LOCAL_NED;"), 2.0)
    assert txt.text == "Ignoring SET_POSITION_TARGET_LOCAL_NED; set ACC_IG"
    # DO_CHANGE_SPEED fails in the turn-rate submode
    assert c.command(ML.MAV_CMD_DO_CHANGE_SPEED, 1, 0.5) == ML.MAV_RESULT_FAILED


def test_timesync_answered(sitl_factory, client_factory) -> None:
    _s, c = ready_vehicle(sitl_factory, client_factory)
    c.m.mav.timesync_send(0, 123456789)
    ts = c.wait_msg("TIMESYNC", 2.0, lambda m: m.ts1 == 123456789)
    assert ts.tc1 > 0


def test_lockstep_is_deterministic(sitl_factory, client_factory) -> None:
    tracks = []
    for _ in range(2):
        s = sitl_factory("--lockstep", "--prearm-delay", "0", "--ekf-delay", "0", "--seed", "7")
        c = client_factory(s.tcp)
        c.wait_heartbeat()
        assert c.arm() == 0 and c.set_mode(GUIDED) == 0
        assert c.command(ML.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 50_000) == 0
        for k in range(60):
            c.turn_rate_thrust(0.3 * math.sin(k / 10), 0.2)
            att = c.wait_msg("ATTITUDE", 3.0, lambda m, k=k: m.time_boot_ms == 50 * (k + 1))
            assert att.time_boot_ms == 50 * (k + 1)
        rec = s.record()
        assert rec["end_t_s"] == pytest.approx(3.0)
        assert rec["stats"]["lockstep_steps"] == 60
        tracks.append(rec["track"])
    assert tracks[0] == tracks[1]
    assert tracks[0][-1]["speed_m_s"] > 0.1


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_clean_stop_writes_record(sitl_factory, client_factory, sig) -> None:
    s, c = ready_vehicle(sitl_factory, client_factory, "--speedup", "4")
    assert c.arm() == 0 and c.set_mode(GUIDED) == 0
    drive(c, 0.1, 0.1, 0.5)
    s.proc.send_signal(sig)
    assert s.proc.wait(10) == 0
    rec = s.record()
    assert rec["format"] == "lqd-sitl-record/1"
    assert rec["setpoints"] and rec["setpoints"][0]["type"] == "SET_ATTITUDE_TARGET"
    assert [e["to"] for e in rec["events"] if e["kind"] == "mode"] == [GUIDED]
    assert len(rec["track"]) > 10
