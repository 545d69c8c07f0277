"""How the look-ahead's interval length changes its cost and docking (docs/table2.md).

Runs look-ahead p = 1 and p = 5 with several interval lengths on the Table 2 scenario and seeds
(fig8, seed 1, runs 0..N-1), beside LQD, and prints mean costs (eq. 14 and true-state, horizon
docking.max_duration_s, dt 0.05 s), docking rate, median final range and controller CPU per run.

Run: PYTHONPATH=$PWD .venv/bin/python benchmarks/lookahead_interval.py [N]
"""

from __future__ import annotations

import sys

import numpy as np

from lqd_hil.config import Config
from lqd_hil.sim.campaign import ControllerSpec, execute, make_jobs


def main() -> None:
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 6
    specs = [ControllerSpec("LQD", "lqd")]
    for p, intervals in ((1, (0.5, 1.0, 2.0, 4.0)), (5, (0.5, 1.0))):
        specs += [ControllerSpec(f"LA p={p} interval {t:g} s", "lookahead", {"steps": p, "interval_s": t})
                  for t in intervals]
    recs = execute(make_jobs(specs, Config(), "fig8", runs, 1), progress=False)
    print(f"fig8, seed 1, {runs} runs; eq. 14 / true-state cost over 60 s at dt 0.05 s")
    print("| controller | horizon | eq. 14 J | true J | docked | median final range | CPU s per run |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for s in specs:
        rs = [r for r in recs if r["controller"] == s.label]
        hor = s.params.get("steps", 0) * s.params.get("interval_s", 0.0)
        print(f"| {s.label} | {hor:g} s | {np.mean([r['cost_eq14'] for r in rs]):.0f} "
              f"| {np.mean([r['cost_true'] for r in rs]):.0f} | {sum(r['docked'] for r in rs)}/{len(rs)} "
              f"| {np.median([r['final_position_error_m'] for r in rs]):.2f} m "
              f"| {np.mean([r['controller_cpu_s'] for r in rs]):.2f} |")


if __name__ == "__main__":
    main()
