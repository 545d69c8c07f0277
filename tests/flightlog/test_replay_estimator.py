"""Replay as a diagnosis tool: observations recorded verbatim, the config deciding how they are
used, schema-1 logs read and rebuilt, and the recorded real ArduPilot Rover runs re-estimated."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from lqd_hil.config import Config
from lqd_hil.flightlog.reader import FlightLog
from lqd_hil.flightlog.record import TickRecord
from lqd_hil.flightlog.replay import replay, replay_main
from lqd_hil.flightlog.truth import Track, TruthError, range_errors
from lqd_hil.sim.closed_loop import Scenario, run_once

REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "ardupilot-rover-sitl"
REAL_RUNS = ("lqd-1", "ce-1", "lqd-2-frames")


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("replay") / "sim.mcap"
    cfg = Config().replace(docking={"max_duration_s": 20.0})
    run_once(cfg, Scenario.named("range-offset"), 3, 0, log_path=path)
    return path


def test_ticks_record_the_observation_and_the_auxiliary_states(sim_log: Path):
    log = FlightLog.open(sim_log)
    ticks = [t for t in log.ticks if t.obs is not None]
    assert len(ticks) == len(log.ticks) > 100
    assert all(t.aux is not None and t.aux["gyro_bias_sd_rad_s"] is not None for t in ticks)
    assert any(t.obs is not None and t.obs["yaw_rate_rad_s"] is not None for t in ticks)


def test_replay_with_the_recorded_config_is_bit_exact_and_other_runtime_flags_are_counterfactuals(
        sim_log: Path):
    log = FlightLog.open(sim_log)
    same = replay(log)
    assert same.bit_exact and same.phases_identical
    for runtime in ({"use_measured_speed": False}, {"use_measured_yaw_rate": False}):
        other = replay(log, Config().replace(docking={"max_duration_s": 20.0}, runtime=runtime))
        assert not other.same_config and other.max_abs_diff > 1e-6, runtime


def test_a_schema_1_tick_reads_with_no_observation():
    tick = TickRecord.from_dict({
        "seq": 0, "t_s": 1.0, "t_wall_s": 2.0, "phase": "APPROACH", "frame_id": None,
        "frame_t_s": None, "detection": None, "z": [None, 0.0, 0.3], "telemetry": None,
        "x_hat": [5.0, 0.0, 0.0, 0.3], "lam": [1.0] * 10, "trace_p": 1.0, "gain": None,
        "u": [0.0, 0.3], "sent": None, "compute_ms": 1.0, "late": False, "solver": None,
        "truth": None})
    assert tick.obs is None and tick.aux is None
    with pytest.raises(ValueError, match="missing fields"):
        TickRecord.from_dict({"seq": 0})


def test_truth_track_errors(tmp_path: Path):
    path = tmp_path / "truth.json"
    path.write_text(json.dumps({"track": [{"t": 100.0, "range_m": 6.0}, {"t": 110.0, "range_m": 1.0}]}))
    track = Track.load(path)
    t_run = np.array([0.0, 5.0, 10.0])
    e = range_errors(t_run, t_run + 100.0, np.array([6.5, 3.5, 1.0]), track, 0.0)
    assert e["error_at_s"] == {"5": pytest.approx(0.0), "10": pytest.approx(0.0), "15": None}
    assert e["error_m"][0] == pytest.approx(0.5)
    path.write_text("{}")
    with pytest.raises(TruthError):
        Track.load(path)


needs_real = pytest.mark.skipif(not REAL.is_dir(), reason="recorded real runs not present")


@needs_real
@pytest.mark.parametrize("run", REAL_RUNS)
def test_recorded_real_runs_reestimated_within_0_3_m_at_10_s(run: str, capsys):
    """The three runs recorded on a real ArduPilot Rover SITL by an older runtime (range error
    +1.4..+1.6 m at 10 s): replayed open loop on the same measurements with today's defaults
    (travel offset, gyro bias, track row), the range error at 10 s is within 0.3 m; without the
    travel-offset state it is not."""
    log = str(REAL / f"{run}.mcap")
    truth = str(REAL / f"{run}.truth.json")
    assert replay_main([log, "--truth", truth, "--json"]) == 1  # not bit-exact: a new estimator
    report = json.loads(capsys.readouterr().out)
    assert abs(report["range_error_recorded_at_10s_m"]) > 1.2
    assert abs(report["range_error_replayed_at_10s_m"]) <= 0.3
    assert report["travel_offset_final_deg"] == pytest.approx(1.5, abs=0.3)
    assert report["gyro_bias_final_deg_s"] == pytest.approx(-0.18, abs=0.05)
    flog = FlightLog.open(log)
    cfg = Config().replace(estimator={"travel_offset": False, "gyro_bias": False,
                                      "measurement_noise": [0.0012, 3.0462e-4, 1e-4]})
    res = replay(flog, cfg)
    e = range_errors(res.t_s, res.t_wall_s, res.x_replayed[:, 0], Track.load(truth), res.t_start_s)
    assert math.isfinite(e["error_at_s"]["10"]) and abs(e["error_at_s"]["10"]) > 1.0
