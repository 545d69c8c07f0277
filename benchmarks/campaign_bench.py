"""A simulate campaign on a Dask LocalCluster and on local worker processes: throughput and identity.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/campaign_bench.py [--runs 2000] [--workers 2]
        [--out DIR] [--local-runs N]

Starts a ``distributed.LocalCluster`` of ``--workers`` single-threaded worker processes, runs
``lqd-hil simulate --controller lqd --scenario fig8 --seed 1 --runs N --cluster ADDRESS --results
DIR/dask.jsonl``, then the first ``--local-runs`` (default all) of the same runs on ``--workers``
local processes (``--results DIR/local.jsonl``), and compares every per-run figure except the
timings (``median_step_ms``, ``controller_cpu_s``, ``wall_s``, ``cpu_s``). Prints the wall time and
runs/s of each, runs/s per worker, the mean CPU seconds per run (thread CPU time inside the
workers: what a run costs whatever else loads the machine), the load average before and after,
and one JSON line. Both results files resume: an interrupted benchmark started again with the
same ``--out`` computes only the missing runs (the wall times then cover only those).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import time
from pathlib import Path
from typing import Any

from lqd_hil.cli import main as lqd_hil

TIMING = ("median_step_ms", "controller_cpu_s", "wall_s", "cpu_s")


def _records(path: Path) -> dict[int, dict[str, Any]]:
    out = {}
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        out[int(rec["run_index"])] = rec
    return out


def _campaign(runs: int, extra: list[str], results: Path) -> float:
    args = ["simulate", "--controller", "lqd", "--scenario", "fig8", "--seed", "1", "--runs", str(runs),
            "--results", str(results), "--json", *extra]
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):  # the campaign's JSON: not needed here
        code = lqd_hil(args)
    if code != 0:
        raise SystemExit(f"simulate exited {code}")
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=2000)
    ap.add_argument("--local-runs", type=int, default=None, help="runs on local workers (default --runs)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="out/campaign_bench")
    args = ap.parse_args()
    import distributed

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    local_runs = args.runs if args.local_runs is None else args.local_runs
    load0 = os.getloadavg()
    cluster = distributed.LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                                       dashboard_address=None)
    try:
        dask_s = _campaign(args.runs, ["--cluster", cluster.scheduler_address], out / "dask.jsonl")
    finally:
        cluster.close()
    local_s = _campaign(local_runs, ["--workers", str(args.workers)], out / "local.jsonl")
    load1 = os.getloadavg()
    dask, local = _records(out / "dask.jsonl"), _records(out / "local.jsonl")
    compared = differing = 0
    for i, rec in local.items():
        other = dask[i]
        for key, value in rec.items():
            if key in TIMING or key == "key":
                continue
            compared += 1
            differing += other[key] != value
    cpu = [r["cpu_s"] for r in dask.values()]
    report = {
        "benchmark": "campaign", "runs": args.runs, "local_runs": local_runs, "workers": args.workers,
        "dask_wall_s": dask_s, "dask_runs_per_s": args.runs / dask_s,
        "dask_runs_per_s_per_worker": args.runs / dask_s / args.workers,
        "local_wall_s": local_s, "local_runs_per_s": local_runs / local_s,
        "cpu_s_per_run": sum(cpu) / len(cpu), "runs_per_cpu_s": len(cpu) / sum(cpu),
        "docked_rate": sum(r["docked"] for r in dask.values()) / len(dask),
        "figures_compared": compared, "figures_differing": differing,
        "load_before": load0, "load_after": load1,
    }
    print(f"Dask LocalCluster, {args.workers} worker processes: {args.runs} runs in {dask_s:.0f} s, "
          f"{report['dask_runs_per_s']:.2f} runs/s ({report['dask_runs_per_s_per_worker']:.2f} per worker)")
    print(f"local workers ({args.workers}): {local_runs} runs in {local_s:.0f} s, "
          f"{report['local_runs_per_s']:.2f} runs/s")
    print(f"CPU per run (inside the workers) {report['cpu_s_per_run']:.3f} s = "
          f"{report['runs_per_cpu_s']:.2f} runs per CPU second; docked {report['docked_rate'] * 100:.1f} %")
    print(f"identity: {differing} of {compared} per-run figures differ between Dask and local workers")
    print(f"load average {load0[0]:.1f} -> {load1[0]:.1f}")
    print(json.dumps(report))


if __name__ == "__main__":
    main()
