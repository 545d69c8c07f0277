"""Table 2 campaign: result cache hit/miss and code versions, Dask cluster == local processes."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from lqd_hil.config import Config
from lqd_hil.sim import campaign
from lqd_hil.sim.campaign import ControllerSpec, ResultCache, execute, job_key, make_jobs
from lqd_hil.sim.table2 import summarise, to_markdown

TIMING = {"controller_cpu_s", "wall_s", "cpu_s", "median_step_ms", "cached"}

# Short runs (3 s) so the tests stay cheap: the costs are still real closed-loop figures.
CFG = Config().replace(docking={"max_duration_s": 3.0})
SPECS = [
    ControllerSpec("LQD", "lqd"),
    ControllerSpec("Look-ahead p=2", "lookahead", {"steps": 2, "interval_s": 0.25}),
    ControllerSpec("Exhaustive (0.25, 2)", "exhaustive",
                   {"section_s": 0.25, "sections": 2, "levels": 1, "speed_grid": [1.0]}),
]


def _strip(records: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING} for r in records]


def test_cache_miss_then_hit_and_a_changed_controller_recomputes(tmp_path: Path) -> None:
    cache = ResultCache(tmp_path / "cache")
    jobs = make_jobs(SPECS, CFG, "fig8", 2, 5)
    first = execute(jobs, workers=1, cache=cache, progress=False)
    assert cache.misses == len(jobs) and cache.hits == 0
    assert not any(r["cached"] for r in first)
    second = execute(jobs, workers=1, cache=cache, progress=False)
    assert cache.hits == len(jobs)
    assert all(r["cached"] for r in second)
    assert second == [{**r, "cached": True} for r in first]
    # a changed parameter is a different key: recomputed, the others are hits
    changed = [ControllerSpec("Look-ahead p=2", "lookahead", {"steps": 2, "interval_s": 0.5})]
    cache.hits = cache.misses = 0
    execute(make_jobs([SPECS[0], *changed], CFG, "fig8", 2, 5), workers=1, cache=cache, progress=False)
    assert (cache.hits, cache.misses) == (2, 2)
    # a changed code version is a different key
    assert job_key(jobs[1], "aaaa") != job_key(jobs[1], "bbbb")
    table = summarise(SPECS, first, CFG, "fig8", 2, 5, None)
    assert table["rows"][0]["cost_eq14_over_lqd"] == pytest.approx(1.0)
    assert "horizon = 3 s" in to_markdown(table)


def test_code_version_follows_the_controllers_sources(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pkg = tmp_path / "lqd_hil"
    shutil.copytree(campaign._PKG, pkg)
    monkeypatch.setattr(campaign, "_PKG", pkg)
    before = {k: campaign.code_version(k) for k in ("lqd", "lookahead", "exhaustive")}
    with (pkg / "search" / "lookahead.py").open("a") as f:
        f.write("\n# changed\n")
    after = {k: campaign.code_version(k) for k in ("lqd", "lookahead", "exhaustive")}
    assert after["lookahead"] != before["lookahead"]
    assert after["lqd"] == before["lqd"] and after["exhaustive"] == before["exhaustive"]


def test_dask_cluster_gives_the_same_results_as_local_processes() -> None:
    distributed = pytest.importorskip("distributed")
    jobs = make_jobs(SPECS, CFG, "fig8", 2, 11)
    local = execute(jobs, workers=2, progress=False)
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                       dashboard_address=None)
    try:
        remote = execute(jobs, cluster=cluster.scheduler_address, progress=False)
    finally:
        cluster.close()
    assert _strip(remote) == _strip(local)
    assert [r["controller"] for r in remote] == [j.spec.label for j in jobs]
    assert len({r["cost_true"] for r in remote}) > 1  # different controllers/seeds differ


def test_reproduce_table2_command_writes_the_table_and_reuses_its_cache(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from lqd_hil.cli import main

    cfg = tmp_path / "short.toml"
    cfg.write_text("[docking]\nmax_duration_s = 1.0\n")
    args = ["reproduce", "table2", "--config", str(cfg), "--runs", "1", "--workers", "1",
            "--out", str(tmp_path / "out")]
    assert main(args) == 0
    first = capsys.readouterr().out
    assert "0 hits, 7 runs computed" in first
    table = json.loads((tmp_path / "out" / "table2.json").read_text())
    assert [r["controller"] for r in table["rows"]] == [
        "LQD", "CE (LQG)", "Look-ahead p=1", "Look-ahead p=5", "Look-ahead p=20",
        "Exhaustive (0.5, 4)", "Exhaustive (0.7, 5)"]
    assert table["horizon_s"] == 1.0 and table["dt_s"] == 0.05
    assert table["rows"][0]["run_time_over_lqd"] == pytest.approx(1.0)
    md = (tmp_path / "out" / "table2.md").read_text()
    assert "horizon = 1 s" in md and "3837.9" in md
    assert main(args) == 0
    assert "7 hits, 0 runs computed" in capsys.readouterr().out
    with pytest.raises(SystemExit) as usage:  # --runs 0: argparse's usage error
        main([*args[:5], "0", *args[6:]])
    assert usage.value.code == 2


def test_median_eq14_ratio_is_not_decided_by_one_runaway_run() -> None:
    specs = [ControllerSpec("LQD", "lqd", {}), ControllerSpec("CE (LQG)", "ce", {})]

    def rec(label: str, i: int, eq14: float) -> dict[str, object]:
        return {"controller": label, "run_index": i, "cost_true": 100.0 + i, "cost_eq14": eq14,
                "controller_cpu_s": 0.1, "controller_steps": 100, "docked": True, "collision": False,
                "final_heading_error_deg": 1.0}

    lqd = [rec("LQD", i, 100.0 + i) for i in range(5)]
    ce = [rec("CE (LQG)", i, 110.0 + i) for i in range(4)] + [rec("CE (LQG)", 4, 1e9)]
    table = summarise(specs, lqd + ce, CFG, "fig8", 5, 1, None)
    row = table["rows"][1]
    assert row["cost_eq14_over_lqd"] > 1e6
    assert row["cost_eq14_median_over_lqd"] == pytest.approx(112.0 / 102.0)
    assert "| 1.098 |" in to_markdown(table)
