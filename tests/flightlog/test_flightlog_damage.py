"""Damaged logs: killed writer, corrupted bytes, truncation, unknown schema version."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from flightlog_helpers import WrittenLog, write_run
from mcap.reader import make_reader
from mcap.writer import Writer
from pymavlink import mavutil

import lqd_hil.flightlog.writer as writer_module
from lqd_hil.flightlog import (
    FlightLog,
    FlightLogDamageWarning,
    FlightLogReadError,
    NotAFlightLogError,
    UnsupportedSchemaVersionError,
    WriterOptions,
)
from lqd_hil.flightlog.info import info_main

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]


def _chunk_spans(path: Path) -> list[tuple[int, int]]:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return sorted((c.chunk_start_offset, c.chunk_length) for c in summary.chunk_indexes)


def _many_chunks(tmp_path: Path, name: str = "run.mcap") -> WrittenLog:
    # small chunks: one or two ticks per chunk, so a damaged chunk loses little
    return write_run(tmp_path / name, 80, seed=3, frames=False,
                     options=WriterOptions(chunk_size_bytes=4096))


def _flip(data: bytes, offsets: list[int]) -> bytes:
    b = bytearray(data)
    for off in offsets:
        b[off] ^= 0xA5
    return bytes(b)


def test_sigkill_mid_run_leaves_log_readable_to_its_last_second(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(HERE)])}
    proc = subprocess.Popen([sys.executable, str(HERE / "crash_child.py"), str(path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + 60
        last = -1
        while last < 60:  # about 3 s of run at 20 Hz
            line = proc.stdout.readline()
            assert line, f"child exited early: {proc.stderr.read() if proc.stderr else ''}"
            assert time.monotonic() < deadline, "child too slow to start"
            last = int(line.split()[1])
        t_kill = time.monotonic()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
        for stream in (proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()
    assert proc.returncode == -signal.SIGKILL
    with pytest.warns(FlightLogDamageWarning, match="byte offset"):
        log = FlightLog.open(path)
    assert not log.finalised and log.result is None
    assert log.damage and log.damage[-1].kind in ("unfinalised", "truncated")
    assert log.config is not None and log.meta["source"] == "crash-test"
    seqs = [t.seq for t in log.ticks]
    assert seqs == list(range(len(seqs))) and len(seqs) >= 40
    assert t_kill - log.ticks[-1].t_s < 1.0
    assert len(log.mavlink) >= 2 * len(seqs) - 4 and log.frame_count >= 10
    # the tlog beside it is cut at the kill too; pymavlink reads it to the end
    conn = mavutil.mavlink_connection(str(path.with_suffix(".tlog")))
    n = 0
    while conn.recv_match() is not None:
        n += 1
    conn.close()
    assert n >= 2 * (len(seqs) - 2)


def test_corrupted_chunk_in_finalised_log_is_reported_and_skipped(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    w = _many_chunks(tmp_path)
    spans = _chunk_spans(w.path)
    assert len(spans) >= 10
    start, length = spans[len(spans) // 2]
    hit = start + length // 2
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(_flip(w.path.read_bytes(), [hit, hit + 1, hit + 7]))
    with pytest.warns(FlightLogDamageWarning, match=f"corrupt chunk at byte offset {start} "):
        log = FlightLog.open(bad)
    assert log.finalised
    (d,) = log.damage
    assert d.offset <= hit < d.offset + d.length
    seqs = [t.seq for t in log.ticks]
    lost = sorted(set(range(80)) - set(seqs))
    assert 1 <= len(lost) <= 3 and seqs == sorted(seqs)
    assert max(seqs) == 79  # everything after the damage was recovered
    assert log.missing_seqs == [(lost[0], lost[-1])]
    assert info_main([str(bad), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["missing_ticks"] == [[lost[0], lost[-1]]]
    assert info["damage"][0]["offset"] == start and info["damage"][0]["kind"] == "corrupt"
    by_seq = {t.seq: t for t in w.ticks}
    assert all(t.identical(by_seq[t.seq]) for t in log.ticks)
    assert log.result is not None and log.result.code == "docked"


def test_corruption_in_unfinalised_log_resyncs_past_the_damage(tmp_path: Path) -> None:
    w = _many_chunks(tmp_path)
    spans = _chunk_spans(w.path)
    data = w.path.read_bytes()
    end_of_data = spans[-1][0] + spans[-1][1] + 200  # cut inside the summary: no footer
    start, _length = spans[len(spans) // 3]
    # hit the chunk's record header (opcode and length), so the scanner must search forward
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(_flip(data[:end_of_data], [start, start + 3]))
    with pytest.warns(FlightLogDamageWarning) as rec:
        log = FlightLog.open(bad)
    messages = [str(r.message) for r in rec]
    assert any(f"corrupt at byte offset {start}:" in m and "resumed at offset" in m
               for m in messages), messages
    assert not log.finalised
    corrupt = [d for d in log.damage if d.kind == "corrupt"]
    assert corrupt[0].offset == start
    seqs = [t.seq for t in log.ticks]
    lost = set(range(80)) - set(seqs)
    assert 1 <= len(lost) <= 3 and max(seqs) == 79


def test_garbage_inserted_mid_file_is_skipped(tmp_path: Path) -> None:
    w = _many_chunks(tmp_path)
    spans = _chunk_spans(w.path)
    data = w.path.read_bytes()
    at = spans[5][0]  # a record boundary
    garbage = bytes(range(256)) * 3
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(data[:at] + garbage + data[at:spans[-1][0] + spans[-1][1]])
    with pytest.warns(FlightLogDamageWarning) as rec:
        log = FlightLog.open(bad)
    messages = [str(r.message) for r in rec]
    assert any(f"corrupt at byte offset {at}: unknown record opcode 0x00; skipped "
               f"{len(garbage)} bytes" in m for m in messages), messages
    assert any("not finalised" in m for m in messages)
    assert [t.seq for t in log.ticks] == list(range(80))


def test_truncated_log_is_read_up_to_the_cut(tmp_path: Path) -> None:
    w = _many_chunks(tmp_path)
    data = w.path.read_bytes()
    spans = _chunk_spans(w.path)
    cut = spans[len(spans) // 2][0] + 50  # inside a chunk
    short = tmp_path / "short.mcap"
    short.write_bytes(data[:cut])
    with pytest.warns(FlightLogDamageWarning,
                      match=f"truncated at byte offset {spans[len(spans) // 2][0]}"):
        log = FlightLog.open(short)
    assert not log.finalised and log.result is None
    seqs = [t.seq for t in log.ticks]
    assert seqs == list(range(len(seqs))) and 20 <= len(seqs) < 80
    assert all(a.identical(b) for a, b in zip(log.ticks, w.ticks, strict=False))
    assert log.config is not None


def test_unknown_schema_version_is_refused_clearly(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(writer_module, "SCHEMA_VERSION", 99)
    w = write_run(tmp_path / "future.mcap", 10, seed=1, frames=False)
    monkeypatch.undo()
    with pytest.raises(UnsupportedSchemaVersionError,
                       match=r"schema version 99 is not supported: this lqd-hil reads schema "
                             r"versions 1 to \d+.*upgrade lqd-hil"):
        FlightLog.open(w.path)
    # the same for an unfinalised copy (scanning path)
    data = w.path.read_bytes()
    part = tmp_path / "future_part.mcap"
    part.write_bytes(data[: len(data) // 2])
    with pytest.raises(UnsupportedSchemaVersionError, match="99"):
        FlightLog.open(part, warn=False)


def test_files_that_are_not_flight_logs(tmp_path: Path) -> None:
    with pytest.raises(FlightLogReadError, match="cannot open flight log"):
        FlightLog.open(tmp_path / "missing.mcap")
    with pytest.raises(FlightLogReadError, match="cannot open flight log"):
        FlightLog.open(tmp_path)  # a directory
    text = tmp_path / "notes.mcap"
    text.write_text("hello, this is not a log\n")
    with pytest.raises(NotAFlightLogError, match="bad magic"):
        FlightLog.open(text)
    other = tmp_path / "other.mcap"
    with open(other, "wb") as f:
        mw = Writer(f)
        mw.start(library="someone-else")
        sid = mw.register_schema("x", "jsonschema", b"{}")
        cid = mw.register_channel("/other", "json", sid)
        mw.add_message(cid, 1, b"{}", 1)
        mw.finish()
    with pytest.raises(NotAFlightLogError, match="not an lqd-hil flight log"):
        FlightLog.open(other)


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_random_damage_never_yields_wrong_records(tmp_path: Path, compression: str,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """Seeded fuzz: flipped bytes, cuts and inserted noise anywhere. The reader either reads
    (ticks it returns are exactly the written ones) or raises a FlightLogError; nothing else."""
    import warnings

    import numpy as np

    from lqd_hil.flightlog import FlightLogError

    # the writer stamps start and close wall times into metadata: fix them, so that the file,
    # and with it every seeded damage offset, is the same on every run
    monkeypatch.setattr(writer_module.time, "time", lambda: 1.7e9)
    w = write_run(tmp_path / "src.mcap", 60, seed=5, frames=False,
                  options=WriterOptions(chunk_size_bytes=4096, compression=compression))
    data = w.path.read_bytes()
    by_seq = {t.seq: t for t in w.ticks}
    rng = np.random.default_rng(2024)
    recovered = []
    monkeypatch.undo()
    assert len(set(_chunk_spans(w.path))) >= 10
    for case in range(60):
        b = bytearray(data)
        mode = case % 3
        if mode == 0:
            for off in rng.integers(8, len(b), size=int(rng.integers(1, 6))):
                b[int(off)] ^= int(rng.integers(1, 256))
        elif mode == 1:
            b = b[: int(rng.integers(8, len(b)))]
        else:
            at = int(rng.integers(8, len(b)))
            noise = rng.integers(0, 256, size=int(rng.integers(1, 3000))).astype(np.uint8)
            b[at:at] = noise.tobytes()
        path = tmp_path / f"case{case}.mcap"
        path.write_bytes(bytes(b))
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", FlightLogDamageWarning)
                log = FlightLog.open(path)
        except FlightLogError:
            continue
        assert all(t.identical(by_seq[t.seq]) for t in log.ticks)
        recovered.append(len(log.ticks))
    assert len(recovered) >= 45 and sum(recovered) >= 45 * 30


def test_lost_first_chunk_still_assigns_channels(tmp_path: Path) -> None:
    # the first chunk holds the schema and channel records and the config; without a summary
    # the reader falls back to the writer's fixed channel order
    w = _many_chunks(tmp_path)
    spans = _chunk_spans(w.path)
    data = w.path.read_bytes()
    start, length = spans[0]
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(_flip(data[: spans[-1][0] + spans[-1][1]], [start + length // 2]))
    with pytest.warns(FlightLogDamageWarning) as rec:
        log = FlightLog.open(bad)
    assert any(f"byte offset {start}" in str(r.message) for r in rec)
    assert log.config is None and log.meta["source"] == "test"
    assert [t.seq for t in log.ticks] == list(range(80))  # the first chunk held no ticks
    assert {c.topic for c in log.channels} >= {"/lqd/tick", "/lqd/events", "/mavlink/raw"}
    assert all(c.metadata.get("recovered") for c in log.channels)
    assert {c.schema_name for c in log.channels} >= {"lqd_hil.TickRecord", "lqd_hil.Event"}
    by_seq = {t.seq: t for t in w.ticks}
    assert all(t.identical(by_seq[t.seq]) for t in log.ticks)
