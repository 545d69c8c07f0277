"""The live view (lqd_hil/runtime/live.py) seen from a real WebSocket client, as the Foxglove app
connects: the flight log's channels and schemas, ticks, events and annotated frames arriving,
drops counted and reported, the missing extra and a busy port as one-line start-up errors."""

from __future__ import annotations

import base64
import json
import sys
import threading

import cv2
import numpy as np
import pytest
from live_client import LiveClient, Received
from runtime_fakes import T0_S, make_rig
from waiting import wait_for

from lqd_hil import cli
from lqd_hil.config import StartupError
from lqd_hil.docking import Phase
from lqd_hil.flightlog.channels import (
    CHANNEL_VERSION_KEY,
    IMAGE_FRAME_ID,
    TOPIC_EVENTS,
    TOPIC_IMAGE,
    TOPIC_TICK,
    channel_defs,
    record_message,
    seconds_to_ns,
)
from lqd_hil.flightlog.record import SCHEMA_VERSION, Event, TickRecord
from lqd_hil.flightlog.synthetic import synthetic_tick
from lqd_hil.runtime.live import DEFAULT_PORT, LIVE_TOPICS, LiveOptions, LiveView, annotate
from lqd_hil.vision.segmentation import Detection

TIMEOUT_S = 10.0
DET = Detection(detected=True, bearing_rad=0.1, u_px=200.0, v_px=150.0, height_px=80.0,
                range_m=3.2, confidence=0.9)


@pytest.fixture
def view():
    v = LiveView(LiveOptions(port=0))  # a free port, picked by the OS
    yield v
    v.close()


def _receive(client: LiveClient, want: dict[str, int]) -> dict[str, list[Received]]:
    """Messages until ``want[topic]`` have arrived on each topic (a failure after TIMEOUT_S)."""
    got: dict[str, list[Received]] = {t: [] for t in want}

    def more() -> bool:
        r = client.receive(0.2)
        if r is not None:
            got.setdefault(r.topic, []).append(r)
        return all(len(got[t]) >= n for t, n in want.items())

    wait_for(more, TIMEOUT_S, f"{want} messages", poll_s=0.0)
    return got


def _frame(rng: np.random.Generator) -> np.ndarray:
    return rng.integers(0, 40, (240, 320, 3), dtype=np.uint8)  # dark noise, no colour like the marks


def test_advertises_the_flight_logs_channels_with_their_schemas(view):
    with LiveClient(view.url, TIMEOUT_S) as client:
        assert client.server_info["name"] == "lqd-hil"
        assert sorted(client.channels) == sorted(LIVE_TOPICS)
        for cdef in channel_defs():
            if cdef.topic not in LIVE_TOPICS:
                continue
            ch = client.channels[cdef.topic]
            assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
            assert ch["schemaName"] == cdef.schema_name
            assert json.loads(ch["schema"]) == cdef.schema  # the log's schema, not a copy of it
            assert ch["metadata"] == {CHANNEL_VERSION_KEY: str(SCHEMA_VERSION)}


def test_ticks_events_and_annotated_frames_arrive_as_the_log_writes_them(view):
    rng = np.random.default_rng(17)
    ticks = [synthetic_tick(i, 1.0 + 0.05 * i, rng) for i in range(20)]
    event = Event(t_s=1.2, kind="phase_change", phase="APPROACH", reason="target_acquired",
                  detail={"bearing_rad": 0.1})
    image = _frame(rng)
    with LiveClient(view.url, TIMEOUT_S) as client:
        client.subscribe()
        wait_for(lambda: view.subscribed() == set(LIVE_TOPICS), TIMEOUT_S,
                 "the subscriptions to reach the server")
        for rec in ticks:
            view.offer(rec)
        view.offer(event)
        assert view.offer_frame(1.5, 42, image, DET)
        got = _receive(client, {TOPIC_TICK: len(ticks), TOPIC_EVENTS: 1, TOPIC_IMAGE: 1})
    assert [r.payload for r in got[TOPIC_TICK]] == [record_message(t) for t in ticks]
    assert [r.log_time_ns for r in got[TOPIC_TICK]] == [seconds_to_ns(t.t_s) for t in ticks]
    assert TickRecord.from_dict(got[TOPIC_TICK][-1].json()) == ticks[-1]
    assert Event.from_dict(got[TOPIC_EVENTS][0].json()) == event
    img = got[TOPIC_IMAGE][0]
    msg = img.json()
    assert (msg["format"], msg["frame_id"]) == ("jpeg", IMAGE_FRAME_ID)
    assert img.log_time_ns == seconds_to_ns(1.5) == msg["timestamp"]["sec"] * 10**9 + msg[
        "timestamp"]["nsec"]
    decoded = cv2.imdecode(np.frombuffer(base64.b64decode(msg["data"]), np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == image.shape
    # the detection is drawn: bright green on the centroid and along the pylon's height
    for v in (150, 100, 175):  # the bar: 2/3 of the 80 px above the centroid, 1/3 below
        assert decoded[v, 200, 1] > 150 > image[v, 200, 1], v
    assert decoded[200, 300, 1] < 100  # away from the marks the frame is the camera's
    stats = view.stats()
    assert stats.published == {"tick": len(ticks), "event": 1, "frame": 1}
    assert 0.0 < stats.offer_us[0] <= stats.offer_us[1] <= stats.offer_us[2]  # 21 offers timed


def test_nothing_is_encoded_without_a_subscriber(view):
    rng = np.random.default_rng(3)
    view.offer(synthetic_tick(0, 1.0, rng))
    view.offer_frame(1.0, 0, _frame(rng), None)
    wait_for(lambda: view.stats().unwatched == {"tick": 1, "event": 0, "frame": 1}, TIMEOUT_S,
             "the items to be discarded unwatched")
    assert view.stats().published == {"tick": 0, "event": 0, "frame": 0}


def test_a_full_queue_drops_the_oldest_counts_and_reports_it(monkeypatch):
    view = LiveView(LiveOptions(port=0, queue_size=4))
    taken = threading.Event()
    release = threading.Event()
    publish = view._publish

    def slow_publish(item):  # the publisher stalls on the first item (a slow network, say)
        taken.set()
        release.wait(TIMEOUT_S)
        publish(item)

    monkeypatch.setattr(view, "_publish", slow_publish)
    rng = np.random.default_rng(5)
    ticks = [synthetic_tick(i, 1.0 + 0.05 * i, rng) for i in range(11)]
    try:
        with LiveClient(view.url, TIMEOUT_S) as client:
            client.subscribe()
            wait_for(lambda: TOPIC_TICK in view.subscribed(), TIMEOUT_S, "the subscription")
            assert view.offer(ticks[0])
            wait_for(taken.is_set, TIMEOUT_S, "the publisher to take the first tick")
            accepted = [view.offer(t) for t in ticks[1:]]
            assert accepted == [True] * 4 + [False] * 6  # the queue holds 4: 6 pushed out
            release.set()
            got = _receive(client, {TOPIC_TICK: 5, TOPIC_EVENTS: 1})
        # the first tick, then the 4 newest: newest wins
        assert [r.json()["seq"] for r in got[TOPIC_TICK]] == [0, 7, 8, 9, 10]
        overflow = Event.from_dict(got[TOPIC_EVENTS][0].json())
        assert (overflow.kind, overflow.reason) == ("error", "live_queue_overflow")
        assert overflow.detail == {"dropped": {"tick": 6, "event": 0, "frame": 0}}
    finally:
        release.set()
        stats = view.close()
    assert stats.dropped == {"tick": 6, "event": 0, "frame": 0}


def test_frames_are_rate_limited_where_they_are_offered():
    rng = np.random.default_rng(7)
    with LiveView(LiveOptions(port=0, image_fps=0.01)) as view:  # one frame per 100 s
        assert view.offer_frame(1.0, 1, _frame(rng), None)
        assert not view.offer_frame(1.05, 2, _frame(rng), None)
        assert view.stats().frames_rate_limited == 1
    with LiveView(LiveOptions(port=0, image_fps=0.0)) as view:  # no frames at all
        assert not view.offer_frame(1.0, 1, _frame(rng), None)


def test_annotate_says_what_the_detection_was():
    gray = np.full((120, 160), 30, np.uint8)
    none, lost = annotate(gray, None), annotate(gray, Detection(detected=False))
    assert none.shape == (120, 160, 3) and lost.shape == (120, 160, 3)
    assert not np.array_equal(none, lost)  # "not segmented" and "no pylon" differ
    edge = annotate(gray, Detection(detected=True, bearing_rad=0.4, u_px=5.0, v_px=60.0,
                                    height_px=40.0, range_m=float("nan"), confidence=0.5,
                                    touches_border=True))
    b, g, r = (int(c) for c in edge[60, 5])
    assert r > 200 and g > 100 and b < 60  # orange: a blob at the border


def test_the_runtime_streams_its_ticks_and_phase_changes(view):
    """The hook in the runner: every tick record and event goes to the live view as to the log."""
    rig = make_rig(stop_at_s=T0_S + 6.0)
    rig.runtime.live = view
    with LiveClient(view.url, TIMEOUT_S) as client:
        client.subscribe()
        wait_for(lambda: view.subscribed() == set(LIVE_TOPICS), TIMEOUT_S, "the subscriptions")
        rig.run()
        n_ticks, n_events = len(rig.log.ticks), len(rig.log.events)
        assert n_ticks > 20
        got = _receive(client, {TOPIC_TICK: n_ticks, TOPIC_EVENTS: n_events})
    assert [r.payload for r in got[TOPIC_TICK]] == [record_message(t) for t in rig.log.ticks]
    streamed = [Event.from_dict(r.json()) for r in got[TOPIC_EVENTS]]
    assert [(e.t_s, e.kind, e.phase, e.reason) for e in streamed] == [
        (e.t_s, e.kind, e.phase, e.reason) for e in rig.log.events]
    assert str(Phase.APPROACH) in {e.phase for e in streamed}


def test_without_the_sdk_live_is_a_one_line_error_naming_the_extra(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "foxglove", None)  # import foxglove raises ImportError
    with pytest.raises(StartupError, match=r"pip install 'lqd-hil\[live\]'"):
        LiveView(LiveOptions(port=0))
    assert cli.main(["run", "--live", "--connect", "tcp:127.0.0.1:9"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--live" in err and "lqd-hil[live]" in err, err


def test_a_busy_port_is_a_start_up_error(view):
    with pytest.raises(StartupError, match=rf"--live: cannot listen on 127.0.0.1:{view.port}"):
        LiveView(LiveOptions(port=view.port))


def test_cli_default_port_is_the_apps():
    args = cli.build_parser().parse_args(["demo", "--live"])
    assert args.live == DEFAULT_PORT and args.live_host == "127.0.0.1"
    assert cli.build_parser().parse_args(["run"]).live is None


def test_a_frame_that_cannot_be_drawn_does_not_stop_the_view(view, caplog):
    rng = np.random.default_rng(11)
    tick = synthetic_tick(0, 2.0, rng)
    with LiveClient(view.url, TIMEOUT_S) as client:
        client.subscribe()
        wait_for(lambda: view.subscribed() == set(LIVE_TOPICS), TIMEOUT_S,
                 "the subscriptions to reach the server")
        assert view.offer_frame(2.0, 1, np.zeros((8, 8, 5), np.uint8), DET)  # 5 channels
        wait_for(lambda: "not published" in caplog.text, TIMEOUT_S, "the failure to be logged")
        view.offer(tick)
        got = _receive(client, {TOPIC_TICK: 1})
    assert got[TOPIC_TICK][0].payload == record_message(tick)
    assert view.stats().published["frame"] == 0
