"""The lqd-hil command: exit codes, JSON keys, the simulator's log through replay and plot."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from lqd_hil.cli import main

SIM_KEYS = {
    "controller", "scenario", "runs", "seed", "docked_rate", "collision_rate", "cost_true",
    "cost_eq14", "dt_s", "horizon_s", "final_position_error_m", "final_heading_error_deg",
    "trace_p_mean_at_s", "max_lateral_offset_m", "final_range_estimate_error_m", "solver_fallbacks",
    "runs_aborted", "rejected_measurements", "median_step_ms",
}


def test_bad_config_is_exit_code_2_with_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[estimator]\ninitial_covariance = [2.25, -1, 0.0003, 0.01]\n")
    assert main(["simulate", "--runs", "1", "--workers", "1", "--config", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "estimator.initial_covariance" in err[0]


def test_usage_error_is_exit_code_2():
    with pytest.raises(SystemExit) as e:
        main(["simulate", "--scenario", "moon"])
    assert e.value.code == 2


def test_simulate_json_has_the_documented_keys(capsys):
    assert main(["simulate", "--runs", "2", "--workers", "1", "--json", "--per-run", "--seed", "3"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert SIM_KEYS <= set(out)
    assert out["runs"] == 2 and len(out["per_run"]) == 2
    assert "dt" in out["cost_true"]["formula"] and out["horizon_s"] == 60.0
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    for key in SIM_KEYS:
        assert f"`{key}`" in readme, f"README does not document simulate's JSON key {key}"


def test_results_do_not_depend_on_worker_count(capsys):
    main(["simulate", "--runs", "3", "--workers", "1", "--json", "--per-run", "--seed", "5"])
    one = json.loads(capsys.readouterr().out)["per_run"]
    main(["simulate", "--runs", "3", "--workers", "2", "--json", "--per-run", "--seed", "5"])
    two = json.loads(capsys.readouterr().out)["per_run"]
    for a, b in zip(one, two, strict=True):
        a.pop("median_step_ms"), b.pop("median_step_ms")
        assert a == b


def test_simulator_log_replays_bit_exactly_and_plots(tmp_path, capsys):
    assert main(["reproduce", "fig8", "--out", str(tmp_path), "--log", str(tmp_path)]) == 0
    assert (tmp_path / "fig8.png").stat().st_size > 10_000
    log = tmp_path / "fig8-lqd.mcap"
    capsys.readouterr()
    assert main(["replay", str(log), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["bit_exact"] and rep["max_abs_diff_u"] == 0.0 and rep["phases_identical"]
    # Another config: a counterfactual, reported side by side, not an error.
    other = tmp_path / "ce.toml"
    other.write_text('[controller]\nkind = "ce"\n')
    assert main(["replay", str(log), "--config", str(other), "--json"]) == 0
    rep2 = json.loads(capsys.readouterr().out)
    assert rep2["same_config"] is False and rep2["max_abs_diff_u"] > 0.0
    assert main(["plot", str(log), "--out", str(tmp_path / "plots")]) == 0
    assert (tmp_path / "plots" / "trajectory.png").exists()
    assert main(["log", "info", str(log)]) == 0
    assert "ticks" in capsys.readouterr().out


def test_console_entry_point_runs():
    r = subprocess.run([sys.executable, "-m", "lqd_hil.cli", "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and "lqd-hil" in r.stdout


def test_readme_documents_every_config_key():
    from lqd_hil.config import Config, to_dict

    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    for section, values in to_dict(Config()).items():
        for key in values:
            assert f"`{section}.{key}`" in readme, f"README lacks config key {section}.{key}"
