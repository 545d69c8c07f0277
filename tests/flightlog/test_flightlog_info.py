"""``lqd-hil log info``: the summary of a log, as text and JSON."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from flightlog_helpers import WrittenLog

from lqd_hil.flightlog.info import info_main
from lqd_hil.flightlog.record import SCHEMA_VERSION


def test_info_text(written_log: WrittenLog, capsys: pytest.CaptureFixture[str]) -> None:
    assert info_main([str(written_log.path)]) == 0
    out = capsys.readouterr().out
    late = sum(t.late for t in written_log.ticks)
    assert "result    docked: inside the stopping zone" in out
    assert f"ticks     120, late {late}" in out
    assert "duration  5.95 s" in out
    assert "phases    search -> approach" in out
    assert "failsafe  t=6.00 s  phase hold: target_lost" in out
    assert "/lqd/tick" in out and "foxglove.CompressedImage" in out
    assert "lqd_hil 0.1.0" in out


def test_info_json(written_log: WrittenLog, capsys: pytest.CaptureFixture[str]) -> None:
    assert info_main([str(written_log.path), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["ticks"] == 120 and s["finalised"] is True
    assert s["late_ticks"] == sum(t.late for t in written_log.ticks)
    assert s["result"] == {"code": "docked", "reason": "inside the stopping zone"}
    assert s["events"] == {"phase_change": 1, "failsafe": 1}
    assert s["failsafes"] == [{"t_s": 6.0, "phase": "hold", "reason": "target_lost"}]
    assert s["frames"] == 30 and s["mavlink_packets"] == 240
    assert s["versions"]["schema_version"] == str(SCHEMA_VERSION)
    assert {c["topic"]: c["messages"] for c in s["channels"]}["/lqd/tick"] == 120
    assert s["damage"] == [] and s["missing_ticks"] == []


def test_info_reports_damage_and_missing_result(written_log: WrittenLog, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    data = written_log.path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    assert info_main([str(cut)]) == 0
    out = capsys.readouterr().out
    assert "(not finalised)" in out and "result    none" in out
    assert "DAMAGE    truncated at byte offset" in out


def test_info_unreadable_file_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not a log at all")
    assert info_main([str(bad)]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
