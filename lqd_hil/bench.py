"""``lqd-hil bench``: time per control step (estimator + supervisor + controller), one BLAS thread.

Steps are timed inside :meth:`lqd_hil.tick.DockingCore.tick` along closed-loop runs of the fig8
scenario, LQD and CE measured in the same process one after the other; medians and 90th
percentiles are reported with the LQD/CE ratio.
"""

from __future__ import annotations

import platform
from typing import Any

import numpy as np

from lqd_hil.config import Config
from lqd_hil.sim.closed_loop import Scenario, run_once
from lqd_hil.sim.montecarlo import pin_blas_threads


def bench_steps(cfg: Config, runs: int = 5, seed: int = 1) -> dict[str, Any]:
    pin_blas_threads()
    scenario = Scenario.named("fig8")
    figures: dict[str, dict[str, float]] = {}
    for kind in ("lqd", "ce"):
        c = cfg.replace(controller={"kind": kind})
        run_once(c, scenario, seed, 10_000)  # warm-up: imports, caches
        times: list[float] = []
        for i in range(runs):
            _, tr = run_once(c, scenario, seed, i, keep_trace=True)
            assert tr is not None
            moving = ("APPROACH", "STOPPING_ZONE")
            times.extend(m for m, ph in zip(tr.compute_ms, tr.phase, strict=True) if ph in moving)
        a = np.asarray(times)
        figures[kind] = {
            "median_ms": float(np.median(a)),
            "p90_ms": float(np.percentile(a, 90)),
            "p99_ms": float(np.percentile(a, 99)),
            "steps": int(a.size),
        }
    ratio = figures["lqd"]["median_ms"] / figures["ce"]["median_ms"]
    table = "\n".join(
        [
            f"control step (estimator {cfg.estimator.kind} + supervisor + controller), BLAS 1 thread, "
            "fig8 runs",
            f"{'controller':<10} {'median ms':>10} {'p90 ms':>8} {'p99 ms':>8} {'steps':>7}",
            *(
                f"{k.upper():<10} {v['median_ms']:>10.3f} {v['p90_ms']:>8.3f} {v['p99_ms']:>8.3f} "
                f"{v['steps']:>7d}"
                for k, v in figures.items()
            ),
            f"LQD/CE median ratio: {ratio:.2f}",
        ]
    )
    return {
        "figures": figures,
        "lqd_over_ce": ratio,
        "estimator": cfg.estimator.kind,
        "machine": f"{platform.machine()} {platform.python_implementation()} {platform.python_version()}",
        "table": table,
    }
