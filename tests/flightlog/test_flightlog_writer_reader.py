"""Writer -> file -> reader, and the file as other tools see it (mcap reader, pymavlink)."""

from __future__ import annotations

import base64
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import cv2
import jsonschema
import numpy as np
import pytest
from flightlog_helpers import CONFIG, WrittenLog, write_run
from mcap.reader import NonSeekingReader, make_reader
from pymavlink import mavutil

from lqd_hil.flightlog import (
    FlightLog,
    FlightLogDamageWarning,
    FlightLogError,
    FlightLogWriteError,
    FlightLogWriter,
    TickRecord,
    WriterOptions,
)
from lqd_hil.flightlog.channels import FOXGLOVE_COMPRESSED_IMAGE_SCHEMA
from lqd_hil.flightlog.synthetic import synthetic_tick

TOPICS = ["/lqd/config", "/lqd/tick", "/lqd/events", "/camera/image", "/mavlink/raw"]


def test_reader_returns_exactly_what_was_written(written_log: WrittenLog) -> None:
    log = FlightLog.open(written_log.path)
    assert log.finalised and log.damage == []
    assert len(log.ticks) == len(written_log.ticks) == 120
    assert all(a.identical(b) for a, b in zip(log.ticks, written_log.ticks, strict=True))
    assert all(a.identical(b) for a, b in zip(log.events, written_log.events, strict=True))
    assert [(p.t_s, p.t_wall_s, p.direction, p.data) for p in log.mavlink] == written_log.packets
    assert log.config == json.loads(json.dumps(CONFIG))  # tuples would become lists
    assert log.config is not None
    assert str(log.config["q_diag"][3]) == "-0.0" and log.config["q_diag"][2] == 5e-324
    assert log.result is not None and log.result.code == "docked"
    assert log.result.reason == "inside the stopping zone"
    assert log.result.counters["written_tick"] == "120"
    assert log.result.counters["dropped_tick"] == "0"
    for key in ("lqd_hil", "python", "numpy", "scipy", "schema_version"):
        assert log.meta[key]
    assert log.meta["source"] == "test" and log.meta["seed"] == "7"
    assert log.duration_s == pytest.approx(0.05 * 119)
    frames = list(log.frames())
    assert [(f.t_s, f.frame_id, f.data) for f in frames] == [
        (pytest.approx(t, abs=1e-9), i, d) for t, i, d in written_log.jpegs
    ]
    assert len(frames) == 30 == log.frame_count  # 120 offered, decimation 4


def test_file_validates_with_the_mcap_reader(written_log: WrittenLog) -> None:
    with open(written_log.path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        by_topic = {c.topic: c for c in summary.channels.values()}
        assert sorted(by_topic) == sorted(TOPICS)
        counts = summary.statistics.channel_message_counts
        assert counts[by_topic["/lqd/tick"].id] == 120
        assert counts[by_topic["/lqd/config"].id] == 1
        assert counts[by_topic["/camera/image"].id] == 30
        assert counts[by_topic["/mavlink/raw"].id] == 240
        assert len(summary.chunk_indexes) >= 1
        for ch in summary.channels.values():
            schema = summary.schemas[ch.schema_id]
            assert ch.message_encoding == "json" and schema.encoding == "jsonschema"
            jsonschema.Draft202012Validator.check_schema(json.loads(schema.data))
        validators = {
            ch.id: jsonschema.Draft202012Validator(json.loads(summary.schemas[ch.schema_id].data))
            for ch in summary.channels.values()
        }
        n = 0
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            validators[channel.id].validate(json.loads(message.data))
            n += 1
        assert n == summary.statistics.message_count
        assert {m.name for m in reader.iter_metadata()} == {"lqd_hil.meta", "lqd_hil.result"}
    # the non-seeking reader walks every record and checks the chunk CRCs
    with open(written_log.path, "rb") as f:
        assert sum(1 for _ in NonSeekingReader(f, validate_crcs=True).iter_messages()) == n


def test_image_channel_uses_foxglove_compressed_image(written_log: WrittenLog) -> None:
    with open(written_log.path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        (image,) = [c for c in summary.channels.values() if c.topic == "/camera/image"]
        schema = summary.schemas[image.schema_id]
        assert schema.name == "foxglove.CompressedImage"
        props = json.loads(schema.data)["properties"]
        assert set(props) == {"timestamp", "frame_id", "data", "format"}
        assert props["data"]["contentEncoding"] == "base64"
        assert json.loads(schema.data) == FOXGLOVE_COMPRESSED_IMAGE_SCHEMA
        msgs = list(reader.iter_messages(topics=["/camera/image"]))
    assert len(msgs) == 30
    _s, _c, first = msgs[1]
    obj = json.loads(first.data)
    assert obj["format"] == "jpeg" and obj["frame_id"] == "camera"
    assert obj["timestamp"] == {"sec": 0, "nsec": 200_000_000}  # frame 4 at t = 0.2 s
    assert first.sequence == 4
    img = cv2.imdecode(np.frombuffer(base64.b64decode(obj["data"]), np.uint8), cv2.IMREAD_COLOR)
    assert img is not None
    assert img.shape == (120, 160, 3)


def test_array_frames_are_jpeg_encoded(tmp_path: Path) -> None:
    path = tmp_path / "arr.mcap"
    img = np.zeros((48, 64, 3), np.uint8)
    img[10:30, 20:40] = (0, 128, 255)
    with FlightLogWriter(path, {}, t0_s=0.0, options=WriterOptions(frame_decimation=1)) as w:
        assert w.write_frame(0.1, 0, img)
        img[:] = 0  # the writer copied the frame: changing it now does not change the log
        assert w.write_frame(0.2, 1, np.zeros((48, 64), np.uint8))
    frames = list(FlightLog.open(path).frames())
    assert [f.frame_id for f in frames] == [0, 1]
    dec = cv2.imdecode(np.frombuffer(frames[0].data, np.uint8), cv2.IMREAD_COLOR)
    assert dec is not None
    assert abs(int(dec[20, 30, 2]) - 255) < 20 and int(dec[0, 0, 2]) < 20


def test_tlog_reads_with_pymavlink(written_log: WrittenLog) -> None:
    tlog = written_log.path.with_suffix(".tlog")
    conn = mavutil.mavlink_connection(str(tlog))
    got = []
    while (msg := conn.recv_match()) is not None:
        got.append((msg._timestamp, bytes(msg.get_msgbuf())))
    conn.close()
    assert [d for _, d in got] == [p[3] for p in written_log.packets]
    assert [t for t, _ in got] == pytest.approx([p[1] for p in written_log.packets], abs=1e-6)


def test_tlog_reads_with_mavlogdump(written_log: WrittenLog) -> None:
    tool = shutil.which("mavlogdump.py", path=os.path.dirname(sys.executable))
    assert tool is not None, "pymavlink's mavlogdump.py is not installed beside the interpreter"
    env = {**os.environ, "MAVLINK20": "1"}
    out = subprocess.run([sys.executable, tool, str(written_log.path.with_suffix(".tlog"))],
                         capture_output=True, text=True, timeout=120, env=env, check=True)
    lines = [ln for ln in out.stdout.splitlines() if ln.strip()]
    assert sum("ATTITUDE {" in ln for ln in lines) == 120
    assert sum("SET_ATTITUDE_TARGET {" in ln for ln in lines) == 120
    assert "body_yaw_rate : 0.05" in out.stdout


def test_queue_overflow_drops_and_counts_without_blocking(tmp_path: Path) -> None:
    path = tmp_path / "overflow.mcap"
    w = FlightLogWriter(path, {}, t0_s=0.0, options=WriterOptions(queue_size=4))
    entered, release = threading.Event(), threading.Event()
    original = w._write_item

    def stalled(kind: str, item: object) -> None:
        entered.set()
        assert release.wait(30)
        original(kind, item)

    w._write_item = stalled  # type: ignore[method-assign]
    rng = np.random.default_rng(8)
    assert w.write_tick(synthetic_tick(0, 0.0, rng))
    assert entered.wait(30)  # the writer thread holds tick 0 and is stalled
    accepted = [w.write_tick(synthetic_tick(i, 0.05 * i, rng)) for i in range(1, 11)]
    assert accepted == [True] * 4 + [False] * 6
    release.set()
    summary = w.close("aborted", "test")
    assert summary.dropped["tick"] == 6 and summary.written["tick"] == 5
    log = FlightLog.open(path)
    assert [t.seq for t in log.ticks] == [0, 1, 2, 3, 4] and log.missing_seqs == []
    (ev,) = [e for e in log.events if e.reason == "log_queue_overflow"]
    assert ev.kind == "error" and ev.detail is not None and ev.detail["dropped"]["tick"] == 6
    assert log.result is not None and log.result.counters["dropped_tick"] == "6"


def test_writer_cannot_create_file(tmp_path: Path) -> None:
    with pytest.raises(FlightLogWriteError, match=r"cannot create flight log .*No such file"):
        FlightLogWriter(tmp_path / "no" / "such" / "dir.mcap", {})


def test_writer_rejects_bad_input(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="flush_interval_s must be in"):
        WriterOptions(flush_interval_s=2.0)
    with pytest.raises(ValueError, match="compression must be one of"):
        WriterOptions(compression="gzip")
    with pytest.raises(ValueError, match=r"config cannot be logged: config.gain: non-finite"):
        FlightLogWriter(tmp_path / "a.mcap", {"gain": float("nan")})
    with FlightLogWriter(tmp_path / "b.mcap", {}, t0_s=0.0,
                         options=WriterOptions(frame_decimation=1)) as w:
        with pytest.raises(TypeError, match="write_tick needs a TickRecord"):
            w.write_tick({"seq": 0})  # type: ignore[arg-type]
        with pytest.raises(ValueError, match="not JPEG"):
            w.write_frame(0.0, 0, b"PNG....")
        with pytest.raises(ValueError, match="direction must be"):
            w.write_mavlink(0.0, "up", b"\xfd")
    # a late write (e.g. from the link thread during shutdown) is refused quietly
    assert w.write_tick(synthetic_tick(0, 0.0, np.random.default_rng(0))) is False
    assert w.write_mavlink(0.0, "rx", b"\xfd") is False
    with pytest.raises(ValueError, match="t0_s must be a finite time"):
        FlightLogWriter(tmp_path / "c.mcap", {}, t0_s=-1.0)
    with pytest.raises(FlightLogError, match="already closed"):
        w.close("docked")


def test_context_manager_records_an_exception_as_the_result(tmp_path: Path) -> None:
    path = tmp_path / "exc.mcap"
    with pytest.raises(RuntimeError), FlightLogWriter(path, {}, t0_s=0.0) as w:
        w.write_tick(synthetic_tick(0, 0.0, np.random.default_rng(0)))
        raise RuntimeError("camera unplugged")
    log = FlightLog.open(path)
    assert log.result is not None and log.result.code == "error"
    assert "camera unplugged" in log.result.reason and len(log.ticks) == 1


def test_uncompressed_and_lz4_logs_read_back(tmp_path: Path) -> None:
    for comp in ("none", "lz4"):
        w = write_run(tmp_path / f"{comp}.mcap", 30, seed=9,
                      options=WriterOptions(compression=comp), frames=False)
        log = FlightLog.open(w.path)
        assert all(a.identical(b) for a, b in zip(log.ticks, w.ticks, strict=True))
        assert len(log.ticks) == 30


def test_ticks_keep_record_type(written_log: WrittenLog) -> None:
    log = FlightLog.open(written_log.path)
    assert all(type(t) is TickRecord for t in log.ticks)
    assert [c.topic for c in log.channels] == TOPICS
    assert {c.schema_name for c in log.channels} >= {"lqd_hil.TickRecord",
                                                     "foxglove.CompressedImage"}


def test_writer_failure_is_reported_not_raised_on_the_tick(tmp_path: Path) -> None:
    path = tmp_path / "fail.mcap"
    w = FlightLogWriter(path, {}, t0_s=0.0)
    rng = np.random.default_rng(10)
    original = w._write_item
    calls = {"n": 0}

    def failing(kind: str, item: object) -> None:
        calls["n"] += 1
        if calls["n"] > 3:
            raise OSError(28, "No space left on device")
        original(kind, item)

    w._write_item = failing  # type: ignore[method-assign]
    for i in range(4):
        w.write_tick(synthetic_tick(i, 0.05 * i, rng))
    deadline = threading.Event()
    for _ in range(300):  # wait for the writer thread to meet the error (bounded)
        if w.error is not None:
            break
        deadline.wait(0.01)
    assert isinstance(w.error, OSError)
    assert w.write_tick(synthetic_tick(4, 0.2, rng)) is False  # dropped, not raised
    with pytest.raises(FlightLogWriteError, match="No space left on device"):
        w.close("docked")
    with pytest.warns(FlightLogDamageWarning, match="not finalised"):
        log = FlightLog.open(path)
    assert [t.seq for t in log.ticks] == [0, 1, 2]


def test_offline_mode_blocks_instead_of_dropping(tmp_path: Path) -> None:
    # a simulator produces ticks far faster than real time: nothing may be lost
    path = tmp_path / "sim.mcap"
    rng = np.random.default_rng(12)
    recs = [synthetic_tick(i, 0.05 * i, rng) for i in range(8)]
    opts = WriterOptions(queue_size=2, block_when_full=True, tlog=False)
    with FlightLogWriter(path, {}, {"source": "sim"}, t0_s=0.0, options=opts) as w:
        for i in range(1500):
            assert w.write_tick(dataclasses.replace(recs[i % 8], seq=i, t_s=0.05 * i))
        summary = w.close("docked")
    assert summary.dropped["tick"] == 0 and summary.written["tick"] == 1500
    assert summary.tlog_path is None and not path.with_suffix(".tlog").exists()
    assert [t.seq for t in FlightLog.open(path).ticks] == list(range(1500))
