"""Where a simulated run spends its time: CPU time per tick of each part of ``run_once``.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/sim_profile.py [--runs 10] [--controller lqd]
        [--scenario fig8] [--seed 1]

Times (thread CPU time, ``time.thread_time``) the parts of the offline closed loop by wrapping them
in this process only: the estimator's predict and update, the controller's step and inside it the
CARE (:func:`lqd_hil.control.care.solve_care`) and the linear model (A, B of eq. 31), the rest of
:meth:`lqd_hil.tick.DockingCore.tick` (supervisor, plausibility, terminal guidance), the simulated
truth (``Rover.step``) and sensors (``Observer.observe``), and what is left of ``run_once``
(costs, figures, bookkeeping). Also the start-up: the CPU time of importing what ``simulate``
imports, measured in a fresh interpreter. One warm-up run first; BLAS on one thread. The wrappers
add about a microsecond per call, so the parts sum to a little more than an unwrapped run costs.
Prints a table and one JSON line.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from lqd_hil.config import Config
from lqd_hil.control import controllers
from lqd_hil.control.augmented import AugmentedSystem
from lqd_hil.sim import closed_loop, world
from lqd_hil.sim.montecarlo import pin_blas_threads
from lqd_hil.tick import DockingCore

STARTUP = ("import time; c = time.process_time(); import lqd_hil.cli, lqd_hil.sim.campaign, "
           "lqd_hil.sim.montecarlo; print(time.process_time() - c)")


class _Clock:
    def __init__(self) -> None:
        self.cpu_s: dict[str, float] = {}

    def wrap(self, owner: Any, name: str, label: str) -> None:
        inner: Callable[..., Any] = getattr(owner, name)

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.thread_time()
            try:
                return inner(*args, **kwargs)
            finally:
                self.cpu_s[label] = self.cpu_s.get(label, 0.0) + time.thread_time() - t0

        setattr(owner, name, timed)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--controller", choices=("lqd", "ce"), default="lqd")
    ap.add_argument("--scenario", choices=("fig8", "range-offset"), default="fig8")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    startup = float(subprocess.run([sys.executable, "-c", STARTUP], check=True, capture_output=True,
                                   text=True).stdout)
    pin_blas_threads()
    cfg = Config().replace(controller={"kind": args.controller})
    scenario = closed_loop.Scenario.named(args.scenario)
    closed_loop.run_once(cfg, scenario, args.seed, 10_000)  # warm-up
    clock = _Clock()
    estimator = type(DockingCore(cfg, np.zeros(4)).estimator)
    clock.wrap(DockingCore, "tick", "tick")
    clock.wrap(estimator, "predict", "estimator predict")
    clock.wrap(estimator, "update", "estimator update")
    clock.wrap(controllers.LqdController if args.controller == "lqd" else controllers.CeController,
               "step", "controller step")
    clock.wrap(controllers, "solve_care", "  CARE")
    clock.wrap(AugmentedSystem, "linear_model", "  linear model (A, B)")
    clock.wrap(world.Rover, "step", "truth (Rover.step)")
    clock.wrap(world.Observer, "observe", "sensors (Observer.observe)")
    ticks = 0
    t0 = time.thread_time()
    for i in range(args.runs):
        res, _ = closed_loop.run_once(cfg, scenario, args.seed, i)
        ticks += res.ticks
    total = time.thread_time() - t0
    c = clock.cpu_s
    parts = {
        "estimator predict": c.get("estimator predict", 0.0),
        "estimator update": c.get("estimator update", 0.0),
        "controller step": c.get("controller step", 0.0),
        "  CARE": c.get("  CARE", 0.0),
        "  linear model (A, B)": c.get("  linear model (A, B)", 0.0),
        "rest of the tick": c["tick"] - c.get("estimator predict", 0.0) - c.get("estimator update", 0.0)
        - c.get("controller step", 0.0),
        "truth (Rover.step)": c.get("truth (Rover.step)", 0.0),
        "sensors (Observer.observe)": c.get("sensors (Observer.observe)", 0.0),
        "rest of run_once": total - c["tick"] - c.get("truth (Rover.step)", 0.0)
        - c.get("sensors (Observer.observe)", 0.0),
    }
    print(f"{args.controller} on {args.scenario}: {args.runs} runs, {ticks} ticks, {total:.2f} s CPU "
          f"({total / args.runs * 1e3:.0f} ms per run, {args.runs / total:.2f} runs per CPU second); "
          f"start-up {startup:.2f} s CPU")
    print(f"{'part':<30} {'ms per tick':>12} {'share':>7}")
    for name, cpu in parts.items():
        print(f"{name:<30} {cpu / ticks * 1e3:>12.4f} {cpu / total * 100:>6.1f}%")
    print(json.dumps({"benchmark": "sim_profile", "controller": args.controller, "scenario": args.scenario,
                      "runs": args.runs, "ticks": ticks, "cpu_s": total, "startup_cpu_s": startup,
                      "ms_per_tick": {k.strip(): v / ticks * 1e3 for k, v in parts.items()}}))


if __name__ == "__main__":
    main()
