"""The ``lqd-hil`` command.

Exit codes: 0 success (docked, for a docking run), 2 usage or configuration error, others per
:data:`lqd_hil.docking.EXIT_CODES`.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from lqd_hil import __version__
from lqd_hil.config import Config, ConfigError, load_config


def _load(args: argparse.Namespace, **overrides: dict[str, Any]) -> Config:
    cfg = load_config(getattr(args, "config", None))
    return cfg.replace(**overrides) if overrides else cfg


def _print_campaign(agg: dict[str, Any]) -> None:
    c, e = agg["cost_true"], agg["cost_eq14"]
    tp = agg["trace_p_mean_at_s"]
    print(f"{agg['controller'].upper()} on {agg['scenario']}: {agg['runs']} runs, seed {agg['seed']}")
    print(f"  docked                 {agg['docked_rate'] * 100:5.1f} %   "
          f"collisions {agg['collision_rate'] * 100:.1f} %")
    print(f"  true-state cost        {c['mean']:8.1f} ± {c['sd']:.1f}   ({c['formula']})")
    print(f"  eq. 14 cost            {e['mean']:8.1f} ± {e['sd']:.1f}   ({e['formula']})")
    print(f"                         dt = {agg['dt_s']} s, horizon = {agg['horizon_s']} s")
    print(f"  final heading error    median {agg['final_heading_error_deg']['median']:.2f} deg")
    print(f"  final position error   median {agg['final_position_error_m']['median']:.3f} m")
    print("  Tr P at 0/5/10/15 s    " + " / ".join(f"{tp[k]:.3g}" for k in ("0", "5", "10", "15")))
    print(f"  max lateral offset     median {agg['max_lateral_offset_m']['median']:.3f} m")
    print(f"  final range-est. error rms {agg['final_range_estimate_error_m']['rms']:.3f} m")
    print(f"  solver fallbacks       {agg['solver_fallbacks']}   aborted runs {agg['runs_aborted']}")
    print(f"  median step            {agg['median_step_ms']:.3f} ms")


def cmd_simulate(args: argparse.Namespace) -> int:
    from lqd_hil.sim.closed_loop import Scenario
    from lqd_hil.sim.montecarlo import aggregate, run_many

    cfg = _load(args, controller={"kind": args.controller})
    if args.pn is not None:
        cfg = cfg.replace(controller={"pn_feedforward": args.pn == "on"})
    scenario = Scenario.named(args.scenario)
    results = run_many(cfg, scenario, args.runs, args.seed, args.workers, args.horizon)
    agg = aggregate(results, cfg, args.horizon)
    if not args.per_run:
        agg.pop("per_run")
    if args.json:
        json.dump(agg, sys.stdout, indent=2)
        print()
    else:
        _print_campaign(agg)
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from lqd_hil.sim.closed_loop import Scenario, run_once
    from lqd_hil.sim.figures import plot_comparison

    cfg = _load(args)
    scenario = Scenario("fig8", 5.0, 5.0, 0.0)
    runs = []
    for kind in ("ce", "lqd"):
        res, tr = run_once(cfg.replace(controller={"kind": kind}), scenario, args.seed, 0, keep_trace=True)
        assert tr is not None
        label = "CE (LQG)" if kind == "ce" else "LQD"
        runs.append((label, res, tr))
        print(f"{label}: docked={res.docked} final range {res.final_position_error_m:.2f} m, heading error "
              f"{res.final_heading_error_deg:.1f} deg, Tr P at 0/5/10/15 s "
              + " / ".join(f"{v:.3g}" for v in res.trace_p_at))
    which = args.figure
    title = {
        "fig7": "Fig. 7 (CE) beside Fig. 8 (LQD): rho0 = 5 m, beta0 = psi0 = 0, psi_final = 0",
        "fig8": "Fig. 8 (LQD) beside Fig. 7 (CE): rho0 = 5 m, beta0 = psi0 = 0, psi_final = 0",
    }[which]
    ordered = runs if which == "fig7" else runs[::-1]
    out = plot_comparison(ordered, f"{title}, seed {args.seed}", Path(args.out) / f"{which}.png")
    print(f"wrote {out}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from lqd_hil.bench import bench_steps

    report = bench_steps(_load(args), runs=args.runs, seed=args.seed)
    if args.json:
        json.dump(report, sys.stdout, indent=2)
        print()
    else:
        print(report["table"])
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from lqd_hil.sim.closed_loop import Scenario, run_once
    from lqd_hil.sim.figures import plot_comparison

    cfg = _load(args, controller={"kind": args.controller})
    out = Path(args.out)
    res, tr = run_once(cfg, Scenario.named("range-offset"), args.seed, 0, keep_trace=True)
    assert tr is not None
    png = plot_comparison([(args.controller.upper(), res, tr)], "offline docking, filter at 5 m, truth 6 m",
                          out / "demo.png")
    print(f"{'DOCKED' if res.docked else 'NOT DOCKED'}: final range {res.final_position_error_m:.2f} m, "
          f"heading error {res.final_heading_error_deg:.1f} deg; plot {png}")
    return 0 if res.docked else 1


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="lqd-hil", description="Vision-based LQD dual-control docking.")
    p.add_argument("--version", action="version", version=f"lqd-hil {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name: str, fn: Callable[[argparse.Namespace], int], help_: str) -> argparse.ArgumentParser:
        sp = sub.add_parser(name, help=help_, description=help_)
        sp.set_defaults(func=fn)
        sp.add_argument("--config", metavar="FILE", help="TOML config file (defaults: Table 1)")
        return sp

    s = add("simulate", cmd_simulate, "Offline Monte Carlo docking runs with LQD or CE.")
    s.add_argument("--controller", choices=("lqd", "ce"), default="lqd")
    s.add_argument("--scenario", choices=("fig8", "range-offset"), default="fig8")
    s.add_argument("--runs", type=int, default=20)
    s.add_argument("--seed", type=int, default=1)
    s.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    s.add_argument("--horizon", type=float, default=None,
                   help="cost horizon in s (default docking.max_duration_s)")
    s.add_argument("--pn", choices=("on", "off"), default=None, help="override controller.pn_feedforward")
    s.add_argument("--json", action="store_true", help="print the figures as JSON")
    s.add_argument("--per-run", action="store_true", help="include every run's figures in the JSON")

    r = add("reproduce", cmd_reproduce, "Write the paper's figure panels, CE and LQD side by side.")
    r.add_argument("figure", choices=("fig7", "fig8"))
    r.add_argument("--out", default="out", help="output directory")
    r.add_argument("--seed", type=int, default=1)

    b = add("bench", cmd_bench, "Median time per control step of LQD and CE, BLAS on one thread.")
    b.add_argument("--runs", type=int, default=5)
    b.add_argument("--seed", type=int, default=1)
    b.add_argument("--json", action="store_true")

    d = add("demo", cmd_demo, "Dock once and write a plot.")
    d.add_argument("--controller", choices=("lqd", "ce"), default="lqd")
    d.add_argument("--out", default="out/demo", help="output directory")
    d.add_argument("--seed", type=int, default=1)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except ConfigError as exc:
        print(f"lqd-hil: config error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("lqd-hil: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
