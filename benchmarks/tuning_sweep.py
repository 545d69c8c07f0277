"""Monte Carlo sweep over config variants: the tool behind the tables of docs/tuning.md.

Each variant is a JSON object of config overrides, section by section, applied on top of the
defaults (``Config().replace(...)``, validated like a config file). For every variant, controller
and scenario it runs ``--runs`` seeded runs (run i uses ``default_rng([seed, i])``, as
``lqd-hil simulate``) and prints one Markdown table row: docked %, collisions, short stops, heading
failures, mean true-state cost, median final heading error, mean Tr P at 10 s, median max lateral
offset, solver fallbacks.

Failure kinds (per run that did not dock): ``coll`` passed the dock plane; ``short`` stopped with a
true range > 0.5 m; ``head`` stopped within 0.5 m but with a heading error > 10 deg.

``--consistency T`` prints instead, per variant, controller and scenario, how honest the filter is
at T seconds: the RMS true range-estimate error, the RMS of sigma_rho the filter reported, the mean
Tr P, and the RMS of the normalised error (rho_hat - rho) / sigma_rho (1 for a consistent filter).
These runs keep traces and run in this process (no workers).

Example (the final defaults against the paper-literal set-up)::

    PYTHONPATH=$PWD python benchmarks/tuning_sweep.py --runs 100 --controllers lqd,ce \\
        '{}' '{"estimator": {"parameterisation": "range"}, "controller": {"lambda_ss": "filter_are"},
               "docking": {"stop_range_m": 0.2, "terminal_steering": "controller"}}'
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

from lqd_hil.config import Config, ConfigError
from lqd_hil.sim.closed_loop import (
    DOCKED_HEADING_DEG,
    DOCKED_RANGE_M,
    SCENARIOS,
    RunResult,
    Scenario,
    run_once,
)
from lqd_hil.sim.montecarlo import aggregate, pin_blas_threads, run_many


def failure_counts(results: list[RunResult]) -> dict[str, int]:
    """Collisions, short stops and heading failures among the runs that did not dock."""
    coll = short = head = 0
    for r in results:
        if r.docked:
            continue
        if r.collision:
            coll += 1
        elif r.final_position_error_m > DOCKED_RANGE_M:
            short += 1
        elif r.final_heading_error_deg > DOCKED_HEADING_DEG:
            head += 1
    return {"coll": coll, "short": short, "head": head}


def consistency_at(cfg: Config, scenario: Scenario, runs: int, seed: int, t_s: float) -> dict[str, float]:
    """RMS range error, RMS sigma_rho, mean Tr P and RMS normalised error at ``t_s`` over ``runs``."""
    err, sig, trp = [], [], []
    for i in range(runs):
        _, tr = run_once(cfg, scenario, seed, i, keep_trace=True)
        assert tr is not None
        k = min(round(t_s / cfg.controller.dt_s), len(tr.t) - 1)  # a run that ended keeps its last estimate
        x_m, y_m = tr.truth[k][0], tr.truth[k][1]
        err.append(float(tr.x_hat[k][0]) - math.hypot(x_m, y_m))
        sig.append(tr.sigma_rho[k])
        trp.append(tr.trace_p[k])
    e, s_ = np.asarray(err), np.asarray(sig)
    return {
        "rms_error_m": float(np.sqrt(np.mean(e**2))),
        "mean_error_m": float(np.mean(e)),
        "rms_sigma_m": float(np.sqrt(np.mean(s_**2))),
        "mean_trace_p": float(np.mean(trp)),
        "rms_z": float(np.sqrt(np.mean((e / s_) ** 2))),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("variants", nargs="+", help="JSON objects of config overrides ('{}' = defaults)")
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--controllers", default="lqd", help="comma-separated: lqd,ce")
    ap.add_argument("--consistency", type=float, default=None, metavar="T",
                    help="print filter consistency at T seconds instead of the docking table")
    args = ap.parse_args(argv)
    bases: list[tuple[str, Config]] = []
    for text in args.variants:
        try:
            bases.append((text, Config().replace(**json.loads(text))))
        except (json.JSONDecodeError, ConfigError, TypeError) as exc:
            print(f"bad variant {text!r}: {exc}", file=sys.stderr)
            return 2
    if args.consistency is not None:
        pin_blas_threads()
        print(f"| variant | ctrl | scenario | rms error @{args.consistency:g} s (m) | mean error (m) "
              "| rms sigma_rho (m) | mean Tr P | rms z |")
        print("|---|---|---|---|---|---|---|---|")
        for text, base in bases:
            for kind in args.controllers.split(","):
                cfg = base.replace(controller={"kind": kind})
                for name in SCENARIOS:
                    c = consistency_at(cfg, Scenario.named(name), args.runs, args.seed, args.consistency)
                    print(f"| `{text}` | {kind} | {name} | {c['rms_error_m']:.3f} | {c['mean_error_m']:+.3f} "
                          f"| {c['rms_sigma_m']:.3f} | {c['mean_trace_p']:.3f} | {c['rms_z']:.2f} |",
                          flush=True)
        return 0
    print("| variant | ctrl | scenario | docked % | coll | short | head | J_true mean | heading med (deg) "
          "| Tr P @10 s | max lat med (m) | fallbacks |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for text, base in bases:
        for kind in args.controllers.split(","):
            cfg = base.replace(controller={"kind": kind})
            for name in SCENARIOS:
                res = run_many(cfg, Scenario.named(name), args.runs, args.seed, args.workers, progress=False)
                d = aggregate(res, cfg)
                f = failure_counts(res)
                cells = [
                    f"`{text}`", kind, name, f"{100 * d['docked_rate']:.0f}",
                    str(f["coll"]), str(f["short"]), str(f["head"]),
                    f"{d['cost_true']['mean']:.0f}", f"{d['final_heading_error_deg']['median']:.2f}",
                    f"{d['trace_p_mean_at_s']['10']:.3f}", f"{d['max_lateral_offset_m']['median']:.2f}",
                    str(d["solver_fallbacks"]),
                ]
                print("| " + " | ".join(cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
