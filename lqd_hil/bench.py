"""``lqd-hil bench``: time per control step (estimator + supervisor + controller), one BLAS thread.

Steps are timed inside :meth:`lqd_hil.tick.DockingCore.tick` along closed-loop runs of the fig8
scenario, LQD and CE measured in the same process one after the other; medians, 90th and 99th
percentiles of the wall time are reported with the LQD/CE ratio, and the median and 90th
percentile of the tick thread's CPU time beside them (on a machine that other work loads, the wall
time also counts the waits for a core; the CPU time does not).

Back to back, each step finds the processor's caches and predictors as the previous step left
them. The live loop sleeps between ticks, and a step that follows a sleep costs more (on the
development machine about twice the CPU time: docs/runtime.md). ``paced`` runs the timed runs in
real time at ``controller.dt_s``, the thread sleeping between ticks as the live loop does (each run
then takes its simulated duration); the results of the runs are the same.
"""

from __future__ import annotations

import os
import platform
import sys
from typing import Any

import numpy as np

from lqd_hil.config import Config
from lqd_hil.sim.closed_loop import Scenario, run_once
from lqd_hil.sim.montecarlo import pin_blas_threads


def bench_steps(cfg: Config, runs: int = 5, seed: int = 1, paced: bool = False) -> dict[str, Any]:
    pin_blas_threads()
    period = cfg.controller.dt_s if paced else None
    cadence = f"paced at {1.0 / cfg.controller.dt_s:g} Hz" if paced else "back to back"
    scenario = Scenario.named("fig8")
    figures: dict[str, dict[str, float]] = {}
    for kind in ("lqd", "ce"):
        c = cfg.replace(controller={"kind": kind})
        run_once(c, scenario, seed, 10_000)  # warm-up: imports, caches
        times: list[float] = []
        cpu: list[float] = []
        for i in range(runs):
            if paced:
                print(f"bench: {kind.upper()} run {i + 1} of {runs}, {cadence}", file=sys.stderr, flush=True)
            _, tr = run_once(c, scenario, seed, i, keep_trace=True, tick_period_s=period)
            assert tr is not None
            moving = [ph in ("APPROACH", "STOPPING_ZONE") for ph in tr.phase]
            times.extend(m for m, mv in zip(tr.compute_ms, moving, strict=True) if mv)
            cpu.extend(m for m, mv in zip(tr.compute_cpu_ms, moving, strict=True) if mv)
        a = np.asarray(times)
        figures[kind] = {
            "median_ms": float(np.median(a)),
            "p90_ms": float(np.percentile(a, 90)),
            "p99_ms": float(np.percentile(a, 99)),
            "cpu_median_ms": float(np.median(cpu)),
            "cpu_p90_ms": float(np.percentile(cpu, 90)),
            "steps": int(a.size),
        }
    ratio = figures["lqd"]["median_ms"] / figures["ce"]["median_ms"]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    table = "\n".join(
        [
            f"control step (estimator {cfg.estimator.kind} + supervisor + controller), BLAS 1 thread, "
            f"fig8 runs, {cadence}, load average {load:.1f}",
            f"{'controller':<10} {'median ms':>10} {'p90 ms':>8} {'p99 ms':>8} {'CPU median':>11} "
            f"{'CPU p90':>8} {'steps':>7}",
            *(
                f"{k.upper():<10} {v['median_ms']:>10.3f} {v['p90_ms']:>8.3f} {v['p99_ms']:>8.3f} "
                f"{v['cpu_median_ms']:>11.3f} {v['cpu_p90_ms']:>8.3f} {v['steps']:>7d}"
                for k, v in figures.items()
            ),
            f"LQD/CE median ratio: {ratio:.2f} (wall), "
            f"{figures['lqd']['cpu_median_ms'] / figures['ce']['cpu_median_ms']:.2f} (CPU)",
        ]
    )
    return {
        "figures": figures,
        "lqd_over_ce": ratio,
        "estimator": cfg.estimator.kind,
        "paced": paced,
        "load_average": load,
        "machine": f"{platform.machine()} {platform.python_implementation()} {platform.python_version()}",
        "table": table,
    }
