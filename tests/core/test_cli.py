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
    (tmp_path / "plain").write_text("x")
    capsys.readouterr()
    assert main(["replay", str(log), "--plot", str(tmp_path / "plain" / "replay.png")]) == 2
    assert capsys.readouterr().err.startswith("lqd-hil replay: --plot ")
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


@pytest.fixture
def camera_folder(tmp_path: Path) -> Path:
    """An image folder: a camera source that opens without hardware."""
    import cv2
    import numpy as np

    d = tmp_path / "frames"
    d.mkdir()
    cv2.imwrite(str(d / "000.png"), np.zeros((480, 640, 3), np.uint8))
    return d


@pytest.mark.parametrize(
    ("case", "key"),
    [
        ("url_scheme", "link.url"),
        ("url_port", "link.url"),
        ("url_host_with_a_space", "link.url"),
        ("url_host_with_a_nul", "link.url"),
        ("signing_key_path_with_a_nul", "link.signing_key_file"),
        ("camera_missing", "runtime.camera"),
        ("log_under_a_file", "--log"),
        ("log_is_a_folder", "--log"),
        ("signing_key_missing", "link.signing_key_file"),
        ("calibration_missing", "vision.camera_file"),
    ],
)
def test_run_start_up_errors_are_one_line_exit_2_and_write_nothing(
    tmp_path: Path, camera_folder: Path, capsys: pytest.CaptureFixture[str], case: str, key: str
) -> None:
    log = tmp_path / "out" / "run.mcap"
    cfg = tmp_path / "cfg.toml"
    cfg.write_text("[link]\nconnect_timeout_s = 1\n")  # bounds the test if a check were missing
    args = ["run", "--config", str(cfg), "--connect", "tcp:127.0.0.1:9", "--camera", str(camera_folder)]
    if case == "url_scheme":
        args[4] = "bogus:foo"
    elif case == "url_port":
        args[4] = "tcp:127.0.0.1:99999"
    elif case == "url_host_with_a_space":
        args[4] = "tcp:bad host:5760"
    elif case == "url_host_with_a_nul":
        cfg.write_text('[link]\nconnect_timeout_s = 1\nurl = "tcp:a\\u0000b:5760"\n')
        del args[3:5]
    elif case == "signing_key_path_with_a_nul":
        cfg.write_text('[link]\nconnect_timeout_s = 1\nsigning_key_file = "a\\u0000b"\n')
    elif case == "camera_missing":
        args[6] = str(tmp_path / "no-such-camera.mp4")
    elif case == "log_under_a_file":
        (tmp_path / "plain").write_text("x")
        log = tmp_path / "plain" / "run.mcap"
    elif case == "log_is_a_folder":
        log = tmp_path / "out"
        log.mkdir()
    elif case == "signing_key_missing":
        cfg.write_text(f'[link]\nconnect_timeout_s = 1\nsigning_key_file = "{tmp_path / "no.key"}"\n')
    elif case == "calibration_missing":
        cfg.write_text(f'[link]\nconnect_timeout_s = 1\n[vision]\ncamera_file = "{tmp_path / "no.yaml"}"\n')
    before = {p for p in tmp_path.rglob("*")}
    assert main([*args, "--log", str(log)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"lqd-hil: cannot start: {key}: "), err
    assert "Traceback" not in err[0]
    assert {p for p in tmp_path.rglob("*")} == before  # no half-written log, no folders made


def test_an_unwritable_log_beside_a_blocked_tlog_leaves_no_flight_log(
    tmp_path: Path, camera_folder: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "run.tlog").mkdir()  # the .tlog beside the log cannot be created
    rc = main(["run", "--connect", "tcp:127.0.0.1:9", "--camera", str(camera_folder),
               "--log", str(tmp_path / "run.mcap")])
    assert rc == 2 and "--log" in capsys.readouterr().err
    assert not (tmp_path / "run.mcap").exists()


def test_demo_with_an_unusable_out_folder_is_exit_2(tmp_path: Path, capsys) -> None:
    (tmp_path / "plain").write_text("x")
    assert main(["demo", "--out", str(tmp_path / "plain" / "demo")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lqd-hil: cannot start: --out: ")


def test_help_of_the_pass_through_commands(capsys) -> None:
    for cmd in ("detect", "replay", "log"):
        assert main([cmd, "-h"]) == 0, cmd
        assert "usage" in capsys.readouterr().out, cmd
    assert main(["log"]) == 2 and "usage" in capsys.readouterr().err


@pytest.mark.parametrize("content", [b"garbage, not a flight log", b""])
def test_plot_of_a_bad_log_is_a_clean_error(tmp_path: Path, capsys, content: bytes) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    assert main(["plot", str(bad), "--out", str(tmp_path / "plots")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lqd-hil plot: ") and "bad.mcap" in err[0]
    assert main(["plot", str(tmp_path / "missing.mcap"), "--out", str(tmp_path / "plots")]) == 2
    capsys.readouterr()


def test_a_windows_config_with_a_byte_order_mark_runs(tmp_path: Path, capsys) -> None:
    cfg = tmp_path / "bom.toml"
    cfg.write_bytes(b"\xef\xbb\xbf[controller]\r\nkind = \"ce\"\r\n")
    assert main(["bench", "--runs", "1", "--config", str(cfg), "--json"]) == 0
    assert "CE" in capsys.readouterr().out


def test_bench_reports_the_tick_threads_cpu_time_beside_the_wall_time(capsys) -> None:
    assert main(["bench", "--runs", "1", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    for kind in ("lqd", "ce"):
        fig = report["figures"][kind]
        # every step's CPU time is at most its wall time, so their order statistics are too
        assert 0.0 < fig["cpu_median_ms"] <= fig["median_ms"] + 0.01
        assert fig["cpu_median_ms"] <= fig["cpu_p90_ms"]
    assert report["load_average"] >= 0.0


REPO = Path(__file__).resolve().parents[2]
DOC_PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]


def test_docs_and_comments_point_only_into_the_repository() -> None:
    """A user's clone has no reading notes or design file beside it: no pointer to one."""
    import re

    outside = re.compile(r"\bNOTES\b|\bDESIGN\.md|\.\./" + "shared")
    found = []
    for top in ("lqd_hil", "sitl", "tests", "benchmarks", "docs", "firmware"):
        for f in (REPO / top).rglob("*"):
            if f.suffix in {".py", ".md", ".toml", ".parm", ".c", ".h", ".txt"} and f.is_file():
                text = f.read_text(errors="replace")
                found += [f"{f.relative_to(REPO)}:{i}" for i, line in enumerate(text.splitlines(), 1)
                          if outside.search(line)]
    found += [f"README.md:{i}" for i, line in enumerate((REPO / "README.md").read_text().splitlines(), 1)
              if outside.search(line)]
    assert not found, f"pointers outside the repository: {found}"


@pytest.mark.parametrize("page", DOC_PAGES, ids=lambda p: p.name)
def test_relative_links_of_the_docs_resolve(page: Path) -> None:
    import re

    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text()):
        if "://" in target or target.startswith("mailto:"):
            continue
        assert (page.parent / target).exists(), f"{page.name} links to missing {target}"


@pytest.mark.parametrize(
    "argv",
    [
        ["simulate", "--runs", "0"],
        ["simulate", "--runs", "-3"],
        ["simulate", "--workers", "0"],
        ["simulate", "--seed", "-1"],
        ["simulate", "--seed", "x"],
        ["simulate", "--horizon", "nan"],
        ["simulate", "--horizon", "-1"],
        ["bench", "--runs", "0"],
        ["bench", "--seed", "-1"],
        ["reproduce", "fig7", "--seed", "-1"],
        ["reproduce", "table2", "--workers", "-2"],
        ["reproduce", "table2", "--interval", "0"],
        ["reproduce", "table2", "--horizon", "1e300"],
        ["demo", "--true-range", "nan"],
        ["demo", "--true-range", "-5"],
        ["demo", "--seed", "-4"],
    ],
)
def test_numeric_options_out_of_range_are_usage_errors(argv: list[str], capsys) -> None:
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {argv[-2]}:" in err and "Traceback" not in err


def test_a_look_ahead_interval_off_the_control_period_is_exit_2(tmp_path: Path, capsys) -> None:
    assert main(["reproduce", "table2", "--interval", "0.33", "--out", str(tmp_path / "t")]) == 2
    assert "--interval 0.33 is not a multiple" in capsys.readouterr().err
    assert not (tmp_path / "t").exists()


@pytest.mark.parametrize("option", ["--out", "--log"])
def test_reproduce_with_an_unusable_folder_is_exit_2(tmp_path: Path, capsys, option: str) -> None:
    (tmp_path / "plain").write_text("x")
    argv = ["reproduce", "fig8", "--out", str(tmp_path / "figs"), option, str(tmp_path / "plain" / "x")]
    assert main(argv) == 2
    assert capsys.readouterr().err.startswith(f"lqd-hil: cannot start: {option}: ")


def test_an_emulator_that_does_not_start_is_one_clear_error(tmp_path: Path) -> None:
    from lqd_hil.runtime.session import EmulatorError, emulator

    with pytest.raises(EmulatorError) as err, emulator(tmp_path / "emu", ["--no-such-option"]):
        pass
    msg = str(err.value)
    assert "\n" not in msg and "exited with 2" in msg and "--no-such-option" in msg


@pytest.mark.parametrize("record", ["[]", "{}", '{"config": {"scene": {"pylon_north_m": "x"}}, "track": 5}',
                                    "not json", None])
def test_plot_with_a_bad_emulator_record_is_a_clean_error(tmp_path: Path, capsys, record: str | None) -> None:
    from lqd_hil.flightlog.record import Event
    from lqd_hil.flightlog.writer import FlightLogWriter

    log = tmp_path / "run.mcap"
    w = FlightLogWriter(log, {}, {"mode": "test"}, t0_s=0.0)
    w.write_event(Event(t_s=0.1, kind="info", phase="APPROACH", reason="acquired",
                        detail={"dock_axis_ned_rad": 0.0}))
    w.close("DOCKED", "none")
    rec = tmp_path / "record.json"
    if record is not None:
        rec.write_text(record)
    assert main(["plot", str(log), "--out", str(tmp_path / "p"), "--sitl-record", str(rec)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"lqd-hil plot: --sitl-record {rec}: ")
