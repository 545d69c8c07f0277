"""TelemetryHistory: yaw and velocity at a past time (a frame's exposure), by receive time."""

from __future__ import annotations

import math
import threading
from collections.abc import Callable

import pytest

from lqd_hil.link import MavlinkConnection
from lqd_hil.link._mav import mavlink
from lqd_hil.link.telemetry import TelemetryHistory

from .conftest import wait_for
from .fake_autopilot import FakeAutopilot

MakeConn = Callable[..., MavlinkConnection]


def filled(yaws: list[float], dt: float = 0.04, t0: float = 10.0) -> TelemetryHistory:
    h = TelemetryHistory()
    for i, yaw in enumerate(yaws):
        h.add_attitude(t0 + i * dt, yaw, 0.1 * i, 1000 + 40 * i)
    return h


def test_empty_history_has_no_answer() -> None:
    h = TelemetryHistory()
    assert h.yaw_at(1.0) is None and h.velocity_at(1.0) is None
    assert h.attitude_span() is None and h.counts() == (0, 0)


def test_yaw_is_interpolated_between_the_samples_around_the_time() -> None:
    h = filled([0.0, 0.2, 0.4])
    y = h.yaw_at(10.06)  # half-way between the 2nd and 3rd sample
    assert y is not None and y.inside and y.outside_s == 0.0
    assert y.yaw_ned_rad == pytest.approx(0.3)
    assert y.yaw_rate_ned_rad_s == pytest.approx(0.15)
    assert y.time_boot_ms == pytest.approx(1060.0)
    exact = h.yaw_at(10.04)
    assert exact is not None and exact.yaw_ned_rad == pytest.approx(0.2)


@pytest.mark.parametrize("a, b, mid", [(3.1, -3.1, -math.pi), (-3.1, 3.1, -math.pi),
                                        (3.0, -3.0, -math.pi), (math.pi - 0.1, -math.pi + 0.3,
                                                                -math.pi + 0.1)])
def test_yaw_wraps_the_short_way_across_pi(a: float, b: float, mid: float) -> None:
    h = filled([a, b])
    y = h.yaw_at(10.02)
    assert y is not None and y.inside
    # the same angle as ``mid`` (pi and -pi are one heading), never ~0 (the long way round)
    assert math.cos(y.yaw_ned_rad - mid) == pytest.approx(1.0, abs=1e-12)
    assert -math.pi <= y.yaw_ned_rad < math.pi
    q = h.yaw_at(10.01)  # a quarter of the way from a
    assert q is not None
    step = (b - a + math.pi) % (2 * math.pi) - math.pi
    assert math.cos(q.yaw_ned_rad - (a + 0.25 * step)) == pytest.approx(1.0, abs=1e-12)


def test_times_outside_the_history_hold_the_nearest_sample_and_say_by_how_much() -> None:
    h = filled([0.0, 0.2, 0.4])
    before = h.yaw_at(9.9)
    after = h.yaw_at(10.2)
    assert before is not None and not before.inside
    assert before.outside_s == pytest.approx(-0.1) and before.yaw_ned_rad == 0.0
    assert after is not None and not after.inside
    assert after.outside_s == pytest.approx(0.12) and after.yaw_ned_rad == 0.4
    newest = h.yaw_at(10.08)  # exactly the newest sample: inside
    assert newest is not None and newest.inside and newest.yaw_ned_rad == 0.4


def test_samples_older_than_the_span_are_dropped() -> None:
    h = TelemetryHistory(span_s=2.0)
    for i in range(101):  # 4 s at 25 Hz
        h.add_attitude(i * 0.04, 0.0, 0.0, i * 40)
    span = h.attitude_span()
    assert span is not None and span[1] == pytest.approx(4.0)
    assert span[1] - span[0] <= 2.0 + 1e-9 and span[1] - span[0] >= 2.0 - 0.04
    assert h.counts()[0] == 51
    old = h.yaw_at(1.0)
    assert old is not None and old.outside_s == pytest.approx(1.0 - span[0])


def test_max_samples_bounds_the_memory_whatever_the_rate() -> None:
    h = TelemetryHistory(span_s=2.0, max_samples=8)
    for i in range(100):
        h.add_attitude(i * 1e-3, 0.0, 0.0, i)
    assert h.counts()[0] == 8


def test_a_clock_going_back_starts_the_history_over() -> None:
    h = filled([0.0, 0.1, 0.2])
    h.add_attitude(5.0, 1.0, 0.0, 0)
    assert h.attitude_span() == (5.0, 5.0)


def test_velocity_and_course() -> None:
    h = TelemetryHistory()
    h.add_velocity(1.0, 1.0, 0.0)
    h.add_velocity(1.1, 0.0, 1.0)
    v = h.velocity_at(1.05)
    assert v is not None and v.inside
    assert (v.v_north_m_s, v.v_east_m_s) == pytest.approx((0.5, 0.5))
    assert v.course_ned_rad == pytest.approx(math.pi / 4)
    assert v.speed_m_s == pytest.approx(math.sqrt(0.5))
    late = h.velocity_at(1.3)
    assert late is not None and late.outside_s == pytest.approx(0.2) and late.v_east_m_s == 1.0


def test_bad_settings() -> None:
    with pytest.raises(ValueError):
        TelemetryHistory(span_s=0.0)
    with pytest.raises(ValueError):
        TelemetryHistory(max_samples=1)


def test_readers_and_a_writer_at_once() -> None:
    """The reader thread writes while the tick reads: every answer is one of the samples' values
    or between two neighbours, never a torn or failed read."""
    h = TelemetryHistory(span_s=0.5)
    stop = threading.Event()
    errors: list[BaseException] = []
    n_written = 20_000

    def write() -> None:
        for i in range(n_written):
            h.add_attitude(i * 1e-3, (i % 1000) * 1e-3, 0.0, i)
        stop.set()

    def read() -> None:
        try:
            while not stop.is_set():
                span = h.attitude_span()
                if span is None:
                    continue
                t = 0.5 * (span[0] + span[1])
                y = h.yaw_at(t)
                assert y is not None and 0.0 <= y.yaw_ned_rad < 1.0
        except BaseException as e:  # reported below
            errors.append(e)

    readers = [threading.Thread(target=read) for _ in range(2)]
    for r in readers:
        r.start()
    write()
    for r in readers:
        r.join(timeout=10.0)
    assert errors == []
    assert h.counts()[0] <= 501


def test_the_connection_fills_the_history_from_the_stream(make_conn: MakeConn) -> None:
    streams = {mavlink.MAVLINK_MSG_ID_ATTITUDE: 25.0,
               mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0}
    with FakeAutopilot("tcp", default_streams=streams) as fake:
        fake.yaw_rate_rad_s = 1.0
        fake.velocity_ne_m_s = (0.3, -0.1)
        c = make_conn(f"tcp:127.0.0.1:{fake.port}")
        wait_for(lambda: c.history.counts()[0] >= 10 and c.history.counts()[1] >= 3, 5.0,
                 "ATTITUDE and LOCAL_POSITION_NED samples")
        att = c.snapshot().attitude
        assert att is not None
        # the newest sample is in the history at its receive time, on the connection's clock
        newest = c.history.yaw_at(att.t_rx_s)
        assert newest is not None and newest.inside
        assert newest.yaw_ned_rad == pytest.approx(att.value.yaw_ned_rad)
        assert newest.time_boot_ms == att.value.time_boot_ms
        earlier = c.history.yaw_at(att.t_rx_s - 0.15)  # a frame's exposure, ~150 ms back
        assert earlier is not None and earlier.inside
        turned = (att.value.yaw_ned_rad - earlier.yaw_ned_rad + math.pi) % (2 * math.pi) - math.pi
        assert 0.05 < turned < 0.3  # 1 rad/s for ~0.15 s (receive times jitter on a busy host)
        v = c.history.velocity_at(c.now_s())
        assert v is not None and (v.v_north_m_s, v.v_east_m_s) == pytest.approx((0.3, -0.1))
