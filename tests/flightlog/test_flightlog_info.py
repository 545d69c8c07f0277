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


def _rates_log(path: Path) -> Path:
    """A log whose start-up negotiated the rates the way a real ArduPilot Rover answers."""
    from flightlog_helpers import CONFIG

    from lqd_hil.flightlog.writer import FlightLogWriter
    from lqd_hil.link.ardupilot import MessageRate, RateAttempt, RateReport

    report = RateReport(1.0, (
        MessageRate("ATTITUDE", 30, True, 50.0, 10.0, 25.0, 24.9,
                    (RateAttempt(50.0, "MAV_RESULT_DENIED"), RateAttempt(25.0, "MAV_RESULT_ACCEPTED")),
                    ("Requested rate for message ID 30 too fast. Increase SCHED_LOOP_RATE",)),
        MessageRate("VFR_HUD", 74, True, 20.0, 5.0, 20.0, 20.0,
                    (RateAttempt(20.0, "MAV_RESULT_ACCEPTED"),), ()),
        MessageRate("WHEEL_DISTANCE", 9000, False, 20.0, 5.0, None, 0.0,
                    tuple(RateAttempt(hz, "MAV_RESULT_DENIED") for hz in (20.0, 10.0, 5.0)),
                    ("No ap_message for mavlink id (9000)",)),
    ))
    with FlightLogWriter(path, CONFIG, {"source": "test"}, t0_s=0.0) as w:
        w.event(0.4, "info", "WAIT_LINK", "message_rates", report.to_dict())
        w.close("aborted", "interrupted")
    return path


def test_info_prints_the_achieved_message_rates(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    path = _rates_log(tmp_path / "rates.mcap")
    assert info_main([str(path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    head = next(i for i, line in enumerate(lines) if line.startswith("rates "))
    assert "asked  granted  measured   (Hz; measured over 1 s)" in lines[head]
    att, vfr, wheel = (line.split() for line in lines[head + 1: head + 4])
    assert att[:5] == ["ATTITUDE", "50.0", "25.0", "24.9", "required"]
    assert "Requested rate for message ID 30 too fast." in lines[head + 1]
    assert vfr == ["VFR_HUD", "20.0", "20.0", "20.0", "required"]
    assert wheel[:6] == ["WHEEL_DISTANCE", "20.0", "-", "0.0", "not", "streamed"]
    assert lines[head + 3].endswith("No ap_message for mavlink id (9000)")

    assert info_main([str(path), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    rates = {m["name"]: m for m in s["message_rates"]["messages"]}
    assert (rates["ATTITUDE"]["requested_hz"], rates["ATTITUDE"]["granted_hz"],
            rates["ATTITUDE"]["measured_hz"]) == (50.0, 25.0, 24.9)
    assert rates["WHEEL_DISTANCE"]["granted_hz"] is None
    assert rates["WHEEL_DISTANCE"]["attempts"][-1] == {"hz": 5.0, "result": "MAV_RESULT_DENIED"}


def test_info_of_a_log_without_rates(written_log: WrittenLog,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    assert info_main([str(written_log.path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["message_rates"] is None
    assert info_main([str(written_log.path)]) == 0
    assert "rates " not in capsys.readouterr().out
