"""MavlinkConnection against the fake autopilot: identity, telemetry, staleness, loss, reconnect,
garbage, signing, .tlog, and the serial (pseudo-terminal) and UDP transports."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from lqd_hil.link import (
    ArduPilotRover,
    LinkDown,
    LinkTimeout,
    LinkUrlError,
    MavlinkConnection,
    SigningKeyError,
    load_signing_key,
    parse_url,
)
from lqd_hil.link._mav import mavlink, mavutil
from lqd_hil.link.connection import Endpoint
from lqd_hil.link.errors import LinkConfigError

from .conftest import FakeClock, wait_for
from .fake_autopilot import FakeAutopilot

MakeConn = Callable[..., MavlinkConnection]
KEY = bytes(range(1, 33))


# --- URLs and keys -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("url", "expected"),
    [
        ("serial:/dev/ttyUSB0:921600", Endpoint("serial", "/dev/ttyUSB0", baud=921600)),
        ("serial:/dev/ttyAMA0", Endpoint("serial", "/dev/ttyAMA0", baud=921600)),
        ("/dev/ttyACM0", Endpoint("serial", "/dev/ttyACM0", baud=921600)),
        ("/dev/ttyACM0:57600", Endpoint("serial", "/dev/ttyACM0", baud=57600)),
        ("/dev/ttyACM0,115200", Endpoint("serial", "/dev/ttyACM0", baud=115200)),
        (
            "/dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0-port0",
            Endpoint(
                "serial", "/dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0-port0", baud=921600
            ),
        ),
        ("tcp:127.0.0.1:5760", Endpoint("tcp", "127.0.0.1", 5760)),
        ("TCP:rover.local:5762", Endpoint("tcp", "rover.local", 5762)),
        ("udpin:0.0.0.0:14550", Endpoint("udpin", "0.0.0.0", 14550)),
        ("udp:127.0.0.1:14550", Endpoint("udpin", "127.0.0.1", 14550)),
        ("udpout:192.168.1.5:14550", Endpoint("udpout", "192.168.1.5", 14550)),
    ],
)
def test_parse_url_accepts(url: str, expected: Endpoint) -> None:
    assert parse_url(url) == expected


@pytest.mark.parametrize(
    ("url", "match"),
    [
        ("", "empty"),
        ("tcp:127.0.0.1", "HOST:PORT|not a number"),
        ("tcp::5760", "HOST:PORT"),
        ("tcp:host:99999", "outside"),
        ("tcp:host:abc", "not a number"),
        ("http://x:80", "unknown scheme"),
        ("ttyUSB0", "no scheme"),
        ("serial:", "missing serial device"),
    ],
)
def test_parse_url_rejects_with_the_accepted_forms(url: str, match: str) -> None:
    with pytest.raises(LinkUrlError, match=match):
        parse_url(url)
    with pytest.raises(ValueError):  # a URL error is also a ValueError for config loaders
        parse_url(url)


def test_signing_key_file_forms(tmp_path: Path) -> None:
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    hexf = tmp_path / "hex.key"
    hexf.write_text(KEY.hex().upper() + "\n")
    assert load_signing_key(raw) == KEY
    assert load_signing_key(hexf) == KEY
    for name, content in [("short", b"abc"), ("badhex", b"zz" * 32), ("zero", bytes(32))]:
        p = tmp_path / name
        p.write_bytes(content)
        with pytest.raises(SigningKeyError):
            load_signing_key(p)
    with pytest.raises(SigningKeyError, match="cannot read"):
        load_signing_key(tmp_path / "missing.key")


@pytest.mark.parametrize(
    "kw",
    [
        {"source_system": 0},
        {"source_system": 256},
        {"source_component": True},
        {"heartbeat_period_s": 0.0},
        {"link_timeout_s": math.nan},
        {"signing_key": b"short"},
    ],
)
def test_bad_settings_raise_config_errors(kw: dict[str, object]) -> None:
    with pytest.raises(LinkConfigError):
        MavlinkConnection("tcp:127.0.0.1:1", **kw)  # type: ignore[arg-type]


def test_open_fails_clearly_when_nothing_listens(fake: FakeAutopilot) -> None:
    port = fake.port
    fake.close()
    c = MavlinkConnection(f"tcp:127.0.0.1:{port}")
    with pytest.raises(LinkDown, match=r"cannot open.*refused"):
        c.open()
    c.close()


def test_open_fails_clearly_for_a_missing_serial_device(tmp_path: Path) -> None:
    c = MavlinkConnection(f"serial:{tmp_path}/ttyNONE:921600")
    with pytest.raises(LinkDown, match="cannot open"):
        c.open()


# --- identity and heartbeat ----------------------------------------------------------------------


def test_heartbeat_identity_at_one_hertz_and_nothing_else(
    fake: FakeAutopilot, conn: MavlinkConnection
) -> None:
    hbs = fake.wait_for("HEARTBEAT", count=3, timeout_s=5.0)
    for hb in hbs:
        assert hb.get_srcSystem() == 255
        assert hb.get_srcComponent() == 191
        assert hb.type == 18  # MAV_TYPE_ONBOARD_CONTROLLER
        assert hb.autopilot == 8  # MAV_AUTOPILOT_INVALID
        assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2 on the wire
    t = [r.t_s for r in fake.records("HEARTBEAT")]
    gaps = np.diff(t)
    assert np.all((gaps > 0.5) & (gaps < 1.5)), gaps
    # the background threads send heartbeats only: no setpoint is ever repeated by a thread
    assert {r.msg.get_type() for r in fake.received} == {"HEARTBEAT"}


def test_configurable_identity(fake: FakeAutopilot, make_conn: MakeConn) -> None:
    make_conn(f"tcp:127.0.0.1:{fake.port}", source_system=1, source_component=191)
    hb = fake.wait_for("HEARTBEAT")[0]
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 191)


def test_target_is_the_vehicle(conn: MavlinkConnection) -> None:
    assert (conn.target_system, conn.target_component) == (1, 1)
    snap = conn.snapshot()
    assert snap.heartbeat is not None
    assert snap.heartbeat.value.is_ardupilot_rover


# --- telemetry -----------------------------------------------------------------------------------


def send_all_telemetry(fake: FakeAutopilot, yaw: float = 0.5) -> None:
    fake.send(mavlink.MAVLink_attitude_message(1000, 0.01, -0.02, yaw, 0.0, 0.0, -0.25))
    fake.send(mavlink.MAVLink_vfr_hud_message(0.0, 0.31, 29, 12, 0.0, 0.0))
    fake.send(mavlink.MAVLink_local_position_ned_message(1000, 1.5, -2.0, 0.1, 0.3, 0.0, 0.0))
    fake.send(
        mavlink.MAVLink_global_position_int_message(
            1000, -353632610, 1491652300, 584000, 100, 30, -5, 0, 4500
        )
    )
    fake.send(mavlink.MAVLink_system_time_message(1_700_000_000_000_000, 1000))
    fake.send(mavlink.MAVLink_wheel_distance_message(123456, 2, [1.25, 1.5] + [0.0] * 14))
    fake.statustext("EKF3 IMU0 is using GPS", mavlink.MAV_SEVERITY_INFO)


def test_telemetry_snapshot_values_units_and_receive_times(
    fake: FakeAutopilot, conn: MavlinkConnection
) -> None:
    t0 = time.monotonic()
    send_all_telemetry(fake)
    snap = conn.wait_until(
        lambda s: s.wheel_distance is not None and s.attitude is not None, 5.0, "telemetry"
    )
    t1 = time.monotonic()
    assert snap.attitude is not None and snap.vfr_hud is not None
    assert snap.local_position is not None and snap.global_position is not None
    assert snap.system_time is not None and snap.wheel_distance is not None
    a = snap.attitude.value
    assert (a.yaw_ned_rad, a.yaw_rate_ned_rad_s) == pytest.approx((0.5, -0.25))
    assert snap.vfr_hud.value.groundspeed_m_s == pytest.approx(0.31)
    assert snap.vfr_hud.value.throttle_pct == 12
    lp = snap.local_position.value
    assert (lp.north_m, lp.east_m, lp.v_north_m_s) == pytest.approx((1.5, -2.0, 0.3))
    gp = snap.global_position.value
    assert gp.lat_deg == pytest.approx(-35.363261)
    assert gp.alt_rel_m == pytest.approx(0.1)
    assert gp.v_north_m_s == pytest.approx(0.3)
    assert gp.heading_rad == pytest.approx(math.radians(45.0))
    assert snap.system_time.value.time_unix_us == 1_700_000_000_000_000
    assert snap.wheel_distance.value.distances_m == (1.25, 1.5)
    for item in (snap.attitude, snap.vfr_hud, snap.wheel_distance):
        assert t0 <= item.t_rx_s <= t1
    wait_for(lambda: len(conn.statustext_since(0)) == 1, 5.0, "STATUSTEXT")
    line = conn.statustext_since(0)[0]
    assert line.text == "EKF3 IMU0 is using GPS"
    assert line.severity == mavlink.MAV_SEVERITY_INFO
    assert conn.statustext_since(line.seq) == ()


def test_statustext_queue_is_bounded(fake: FakeAutopilot, make_conn: MakeConn) -> None:
    c = make_conn(f"tcp:127.0.0.1:{fake.port}", statustext_maxlen=5)
    wait_for(c.link_alive)
    for i in range(12):
        fake.statustext(f"line {i}")
    wait_for(lambda: c.telemetry.last_statustext_seq == 12, 5.0, "12 lines")
    lines = c.statustext_since(0)
    assert [x.text for x in lines] == [f"line {i}" for i in range(7, 12)]


def test_stale_telemetry_is_detected_on_the_injected_clock(
    fake: FakeAutopilot, make_conn: MakeConn
) -> None:
    clock = FakeClock(1000.0)
    c = make_conn(f"tcp:127.0.0.1:{fake.port}", clock=clock, link_timeout_s=3.0)
    wait_for(c.link_alive, 5.0, "vehicle heartbeat")  # telemetry counts once the vehicle is known
    fake.send(mavlink.MAVLink_attitude_message(1, 0, 0, 0.1, 0, 0, 0.0))
    snap = c.wait_until(lambda s: s.attitude is not None, 5.0, "ATTITUDE")
    assert snap.attitude is not None
    assert snap.attitude.t_rx_s == 1000.0
    assert snap.stale_fields(0.2, clock(), ("attitude",)) == ()
    clock.advance(0.5)
    assert snap.attitude.age_s(clock()) == pytest.approx(0.5)
    assert snap.stale_fields(0.2, clock(), ("attitude", "vfr_hud")) == ("attitude", "vfr_hud")
    fake.send(mavlink.MAVLink_attitude_message(2, 0, 0, 0.2, 0, 0, 0.0))
    snap = c.wait_until(
        lambda s: s.attitude is not None and s.attitude.t_rx_s == 1000.5, 5.0, "new ATTITUDE"
    )
    assert snap.stale_fields(0.2, clock(), ("attitude",)) == ()
    # link-alive on the same clock: heartbeats stop, time moves past the timeout
    fake.send_heartbeats = False
    time.sleep(0.2)  # let heartbeats already in flight arrive
    clock.advance(3.5)
    assert not c.link_alive()
    age = c.status().heartbeat_age_s
    assert age is not None and 3.5 <= age <= 4.0


def test_link_lost_and_back_in_real_time(fake: FakeAutopilot, make_conn: MakeConn) -> None:
    c = make_conn(f"tcp:127.0.0.1:{fake.port}", link_timeout_s=0.5)
    wait_for(c.link_alive, 5.0, "link alive")
    fake.send_heartbeats = False
    wait_for(lambda: not c.link_alive(), 5.0, "link loss")
    assert c.status().transport_open  # the socket is fine: only the vehicle fell silent
    fake.send_heartbeats = True
    wait_for(c.link_alive, 5.0, "link back")


def test_reconnects_after_the_peer_restarts(fake: FakeAutopilot, make_conn: MakeConn) -> None:
    port = fake.port
    c = make_conn(f"tcp:127.0.0.1:{port}", link_timeout_s=0.5)
    wait_for(c.link_alive, 5.0, "link alive")
    fake.close()
    wait_for(lambda: not c.status().transport_open, 5.0, "transport loss")
    with pytest.raises(LinkDown, match="not connected"):
        c.send(c.heartbeat_message())
    with FakeAutopilot("tcp", port=port) as fake2:
        wait_for(lambda: c.status().transport_open, 5.0, "reconnect")
        fake2.wait_for("HEARTBEAT", timeout_s=5.0)  # we announced ourselves to the new peer
        wait_for(c.link_alive, 5.0, "link alive again")
        st = c.status()
        assert st.reconnects >= 1 and st.transport_losses >= 1
        assert "closed by the peer" in st.last_error or "reset" in st.last_error


def test_garbage_and_bad_values_from_the_peer_are_ignored(
    fake: FakeAutopilot, conn: MavlinkConnection
) -> None:
    rng = np.random.default_rng(20240607)
    fake.send_raw(rng.integers(0, 256, 2000, dtype=np.uint8).tobytes())
    fake.send_raw(bytes([0xFD, 9, 0, 0, 7, 1, 1, 0, 0, 0]) + b"\x00" * 11)  # bad-CRC heartbeat
    fake.send(mavlink.MAVLink_attitude_message(5, 0, 0, 1.25, 0, 0, 0.5))
    snap = conn.wait_until(
        lambda s: s.attitude is not None and s.attitude.value.yaw_ned_rad == pytest.approx(1.25),
        5.0,
        "ATTITUDE after garbage",
    )
    assert snap.attitude is not None
    assert conn.status().bad_data > 0
    # a NaN in telemetry is rejected, the previous good value stays
    fake.send(mavlink.MAVLink_attitude_message(6, 0, 0, math.nan, 0, 0, 0.0))
    wait_for(lambda: conn.telemetry.rejected == 1, 5.0, "rejected NaN")
    att = conn.snapshot().attitude
    assert att is not None and att.value.yaw_ned_rad == pytest.approx(1.25)
    wait_for(conn.link_alive)
    assert conn.status().transport_open


def test_messages_from_other_systems_are_ignored(
    fake: FakeAutopilot, conn: MavlinkConnection
) -> None:
    other = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    fake.send_raw(mavlink.MAVLink_attitude_message(1, 0, 0, 2.0, 0, 0, 0).pack(other))
    fake.send(mavlink.MAVLink_attitude_message(1, 0, 0, 0.7, 0, 0, 0))
    snap = conn.wait_until(lambda s: s.attitude is not None, 5.0, "ATTITUDE")
    assert snap.attitude is not None and snap.attitude.value.yaw_ned_rad == pytest.approx(0.7)


def test_wait_until_times_out_with_a_reason(conn: MavlinkConnection) -> None:
    with pytest.raises(LinkTimeout, match=r"WHEEL_DISTANCE.*last vehicle heartbeat"):
        conn.wait_until(lambda s: s.wheel_distance is not None, 0.2, "WHEEL_DISTANCE")


# --- signing -------------------------------------------------------------------------------------


def test_signed_link_both_ways() -> None:
    with FakeAutopilot("tcp", signing_key=KEY) as fake:
        c = MavlinkConnection(f"tcp:127.0.0.1:{fake.port}", signing_key=KEY)
        with c:
            hb = fake.wait_for("HEARTBEAT", timeout_s=5.0)[0]
            raw = hb.get_msgbuf()
            assert raw[2] & 0x01  # MAVLINK_IFLAG_SIGNED
            assert len(raw) == 10 + 9 + 2 + 13  # header, heartbeat payload, CRC, signature
            assert hb.get_signed()
            assert fake.bad == []  # the fake verified our signatures
            wait_for(c.link_alive, 5.0, "signed vehicle heartbeat accepted")


def test_wrong_key_is_rejected_both_ways() -> None:
    with FakeAutopilot("tcp", signing_key=KEY) as fake:
        with MavlinkConnection(f"tcp:127.0.0.1:{fake.port}", signing_key=bytes(31) + b"\x01") as c:
            wait_for(lambda: len(fake.bad) >= 1, 5.0, "fake rejects our packet")
            assert "signature" in fake.bad[0].reason.lower()
            assert fake.messages("HEARTBEAT") == []
            wait_for(lambda: c.status().bad_data >= 2, 5.0, "we reject the fake's packets")
            assert not c.link_alive()


def test_no_heartbeat_on_a_signed_link_says_signing_may_be_the_cause() -> None:
    with FakeAutopilot("tcp", signing_key=KEY) as fake:
        with MavlinkConnection(f"tcp:127.0.0.1:{fake.port}", signing_key=bytes(31) + b"\x01") as c:
            wait_for(lambda: c.status().bad_data >= 1, 5.0, "we reject the fake's packets")
            with pytest.raises(LinkTimeout) as info:
                ArduPilotRover(c).wait_heartbeat(timeout_s=0.3)
            text = str(info.value)
            assert "no vehicle heartbeat yet" in text
            assert "this link signs and checks signatures" in text
            assert "a wrong signing key, or an autopilot without signing set up" in text


def test_a_signing_autopilot_and_no_key_here_is_named() -> None:
    with FakeAutopilot("tcp", signing_key=KEY) as fake:
        with MavlinkConnection(f"tcp:127.0.0.1:{fake.port}") as c:
            wait_for(c.link_alive, 5.0, "the signed heartbeat (not checked without a key)")
            assert "the autopilot signs its packets but this link has no signing key" in (
                c.describe_state())


def test_no_signing_hint_on_an_unsigned_link(conn: MavlinkConnection) -> None:
    assert "sign" not in conn.describe_state()
    with FakeAutopilot("tcp") as silent:
        silent.send_heartbeats = False
        with MavlinkConnection(f"tcp:127.0.0.1:{silent.port}") as c:
            assert "sign" not in c.describe_state()


def test_unsigned_peer_rejected_unless_allowed() -> None:
    with FakeAutopilot("tcp") as fake:
        with MavlinkConnection(f"tcp:127.0.0.1:{fake.port}", signing_key=KEY) as c:
            wait_for(lambda: c.status().bad_data >= 2, 5.0, "unsigned packets rejected")
            assert not c.link_alive()
        with MavlinkConnection(
            f"tcp:127.0.0.1:{fake.port}", signing_key=KEY, accept_unsigned=True
        ) as c2:
            wait_for(c2.link_alive, 5.0, "unsigned accepted when allowed")


# --- tlog ----------------------------------------------------------------------------------------


def test_tlog_holds_everything_sent_and_received(fake: FakeAutopilot, tmp_path: Path) -> None:
    from lqd_hil.flightlog.writer import FlightLogWriter

    writer = FlightLogWriter(tmp_path / "link.mcap", {"test": True})
    path = tmp_path / "link.tlog"
    t_start_us = time.time_ns() // 1000
    t0 = time.monotonic()

    def hook(direction: str, packet: bytes) -> None:
        writer.write_mavlink(time.monotonic() - t0, direction, packet)

    with MavlinkConnection(f"tcp:127.0.0.1:{fake.port}", raw_hook=hook) as c:
        wait_for(c.link_alive)
        fake.wait_for("HEARTBEAT")
        fake.send(mavlink.MAVLink_attitude_message(9, 0, 0, 0.3, 0, 0, 0))
        c.wait_until(lambda s: s.attitude is not None, 5.0, "ATTITUDE")
    writer.close("test", "")
    t_end_us = time.time_ns() // 1000
    data = path.read_bytes()
    stamp = int.from_bytes(data[:8], "big")
    assert t_start_us <= stamp <= t_end_us
    assert data[8] == 0xFD
    log = mavutil.mavlink_connection(str(path))
    seen: set[tuple[str, int]] = set()
    try:
        while (m := log.recv_match()) is not None:
            seen.add((m.get_type(), m.get_srcSystem()))
            assert t_start_us / 1e6 - 1 <= m._timestamp <= t_end_us / 1e6 + 1
    finally:
        log.close()
    assert ("HEARTBEAT", 255) in seen  # sent
    assert ("HEARTBEAT", 1) in seen  # received
    assert ("ATTITUDE", 1) in seen


# --- other transports ----------------------------------------------------------------------------


@pytest.mark.parametrize("form", ["serial:{dev}:921600", "{dev}"])
def test_serial_over_a_pseudo_terminal(form: str, make_conn: MakeConn) -> None:
    with FakeAutopilot("pty") as fake:
        c = make_conn(form.format(dev=fake.device))
        wait_for(c.link_alive, 5.0, "vehicle heartbeat over the pty")
        hb = fake.wait_for("HEARTBEAT", timeout_s=5.0)[0]
        assert (hb.get_srcSystem(), hb.type) == (255, 18)
        fake.send(mavlink.MAVLink_attitude_message(1, 0, 0, -0.4, 0, 0, 0.1))
        snap = c.wait_until(lambda s: s.attitude is not None, 5.0, "ATTITUDE over the pty")
        assert snap.attitude is not None and snap.attitude.value.yaw_ned_rad == pytest.approx(-0.4)


def test_serial_device_vanishing_is_a_transport_loss(make_conn: MakeConn) -> None:
    fake = FakeAutopilot("pty")
    try:
        c = make_conn(f"serial:{fake.device}")
        wait_for(c.link_alive, 5.0, "link alive")
    finally:
        fake.close()  # the pty disappears, like an unplugged USB adapter
    wait_for(lambda: not c.status().transport_open, 5.0, "serial loss detected")
    assert c.status().transport_losses == 1


def test_udpout(make_conn: MakeConn) -> None:
    with FakeAutopilot("udp") as fake:
        c = make_conn(f"udpout:127.0.0.1:{fake.port}")
        fake.wait_for("HEARTBEAT", timeout_s=5.0)
        wait_for(c.link_alive, 5.0, "vehicle heartbeat over UDP")
