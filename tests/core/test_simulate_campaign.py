"""``simulate --results FILE`` (runs streamed as JSON lines, an interrupted campaign resumed) and
``simulate --cluster ADDRESS`` (the same figures from a Dask scheduler as from local workers)."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import pytest

from lqd_hil.cli import main
from lqd_hil.config import Config
from lqd_hil.sim import campaign
from lqd_hil.sim.closed_loop import Scenario, run_once

#: Wall-clock figures: they differ from one execution to the next.
TIMING = {"median_step_ms", "controller_cpu_s", "wall_s", "cpu_s"}
# Short runs (3 s of a 60 s approach) keep the tests cheap; the figures are still closed-loop ones.
ARGS = ["simulate", "--runs", "4", "--seed", "9", "--horizon", "3", "--json", "--per-run"]


def _figures(out: str) -> dict[str, Any]:
    agg = json.loads(out)
    for key in TIMING:
        agg.pop(key, None)
    for run in agg["per_run"]:
        for key in TIMING:
            run.pop(key, None)
    return agg


def _counting_runs(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    computed: list[int] = []
    real = campaign.run_job

    def run_job(job: campaign.Job) -> dict[str, Any]:
        computed.append(job.index)
        return real(job)

    monkeypatch.setattr(campaign, "run_job", run_job)
    return computed


def test_results_file_resumes_an_interrupted_campaign(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    computed = _counting_runs(monkeypatch)
    full = tmp_path / "full.jsonl"
    assert main([*ARGS, "--workers", "1", "--results", str(full)]) == 0
    whole = _figures(capsys.readouterr().out)
    lines = full.read_text().splitlines()
    assert computed == [0, 1, 2, 3] and len(lines) == 4
    assert [json.loads(line)["run_index"] for line in lines] == [0, 1, 2, 3]

    # interrupted after two runs, in the middle of writing the third
    cut = tmp_path / "cut.jsonl"
    cut.write_text("\n".join(lines[:2]) + "\n" + lines[2][: len(lines[2]) // 2])
    computed.clear()
    assert main([*ARGS, "--workers", "1", "--results", str(cut)]) == 0
    captured = capsys.readouterr()
    assert computed == [2, 3]
    assert "2 of 4 runs already done" in captured.err
    assert _figures(captured.out) == whole
    log = campaign.ResultLog(cut)
    log.close()
    assert log.damaged == 1 and len(log.keys()) == 4

    # the same command once more computes nothing
    computed.clear()
    assert main([*ARGS, "--workers", "1", "--results", str(cut)]) == 0
    assert computed == [] and _figures(capsys.readouterr().out) == whole


def test_results_file_of_another_campaign_is_a_usage_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "runs.jsonl"
    assert main([*ARGS, "--workers", "1", "--results", str(path)]) == 0
    capsys.readouterr()
    before = path.read_text()
    other = [a if a != "9" else "10" for a in ARGS]  # another seed
    assert main([*other, "--workers", "1", "--results", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--results" in err[0] and "another campaign" in err[0]
    assert path.read_text() == before


def test_dask_cluster_gives_the_same_figures_as_local_workers(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    distributed = pytest.importorskip("distributed")
    assert main([*ARGS, "--workers", "2"]) == 0
    local = _figures(capsys.readouterr().out)
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                       dashboard_address=None)
    try:
        path = tmp_path / "dask.jsonl"
        assert main([*ARGS, "--cluster", cluster.scheduler_address, "--results", str(path)]) == 0
    finally:
        cluster.close()
    remote = _figures(capsys.readouterr().out)
    assert remote == local
    assert len({r["cost_true"] for r in remote["per_run"]}) == 4  # four different runs
    assert sorted(json.loads(line)["run_index"] for line in path.read_text().splitlines()) == [0, 1, 2, 3]


def test_a_paced_run_sleeps_between_ticks_and_gives_the_same_results() -> None:
    """``tick_period_s`` changes when the ticks run, not what they compute: every figure but the
    step time is the one of the run back to back, and the run took at least its ticks' periods."""
    cfg = Config()
    scenario = Scenario.named("fig8")
    plain, _ = run_once(cfg, scenario, 3, 0, horizon_s=1.0)
    start = time.monotonic()
    paced, _ = run_once(cfg, scenario, 3, 0, horizon_s=1.0, tick_period_s=0.01)
    elapsed = time.monotonic() - start
    assert paced.ticks == plain.ticks == 20
    assert elapsed >= (paced.ticks - 1) * 0.01

    def figures(r: Any) -> str:  # JSON: NaN figures (beyond the horizon) compare equal
        return json.dumps(dataclasses.asdict(dataclasses.replace(r, median_step_ms=0.0)))

    assert figures(paced) == figures(plain)
