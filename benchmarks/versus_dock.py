"""LQD in GUIDED against ArduPilot's DOCK mode fed LANDING_TARGET (``runtime.output``), on the
emulator's realism profile, from the same starts, with the size-based range correct, 20 % wrong
and absent.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/versus_dock.py [--runs 10] [--first-seed 1001]
        [--only lqd|dock] [--case correct|"20 % wrong"|absent]

Starts: ``e2e_rate.realism_start`` (the pylon 5-7 m ahead and up to 0.6 m to the side, a crab of
-2..+2 deg, a gyro bias of -0.3..+0.3 deg/s), the same for every case; the filter starts at 5 m.
The emulator runs its realism profile with ``--esc-brake on`` for both systems (a stop brakes to
a standstill; without it the emulated drive reverses through zero after a stop from 0.3 m/s, which
the real SITL does not do: docs/dock_mode.md) and with PLND_ENABLED = 1, PLND_TYPE = 1.

Cases (``estimator.size_range`` and ``vision.pylon_height_m`` of the runtime; the emulator's cone
is 0.46 m): correct (0.46 m), 20 % wrong (0.552 m: every size range 20 % long), absent
(bearing-only). Systems: ``lqd`` (GUIDED, the default output) and ``dock`` (``landing-target``:
the same vision and filter, its range as LANDING_TARGET's distance, DOCK steers and stops, after
the runtime's turn onto the dock axis in GUIDED, ``runtime.dock_align_deg`` = 1 deg).
Verdict from the emulator's truth as in benchmarks/e2e_rate.py (at rest within 0.5 m, pylon
within 30 deg of the heading, |heading| <= 5 deg from the dock axis, never past the dock plane);
``time`` is from the first to the last motion of the emulator's track (for ``dock``
including the turn in GUIDED). One run after another in
real time (~30 s each): run it on an otherwise quiet machine (timing and verdicts depend on load).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
from e2e_rate import one_run, realism_start  # benchmarks/ is the script's directory

from lqd_hil.config import Config
from lqd_hil.sim.montecarlo import pin_blas_threads

CONE_M = 0.46
CASES = (("correct", CONE_M), ("20 % wrong", CONE_M * 1.2), ("absent", None))
SYSTEMS = ("lqd", "dock")
EMULATOR_EXTRA = ["--esc-brake", "on", "--param", "PLND_ENABLED=1", "--param", "PLND_TYPE=1"]


def case_config(system: str, height_m: float | None) -> Config:
    """The runtime's config for one system and case."""
    cfg = Config()
    if system == "dock":
        cfg = cfg.replace(runtime={"output": "landing-target"})
    if height_m is not None:
        cfg = cfg.replace(estimator={"size_range": True}, vision={"pylon_height_m": height_m})
    return cfg


def docked_within(r: dict[str, Any], heading_deg: float) -> bool:
    """e2e_rate's verdict with another heading bound (the offline simulator's is 10 deg)."""
    return (r["final_range_m"] <= 0.5 and abs(r["final_heading_deg"]) <= heading_deg
            and not r["passed_dock_plane"] and abs(r["final_pylon_bearing_deg"]) <= 30.0
            and abs(r["final_speed_m_s"]) < 0.05)


def summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [r for r in runs if r["docked"]]
    fr = [r["final_range_m"] for r in runs]
    fh = [abs(r["final_heading_deg"]) for r in runs]
    ts = [r["drive_s"] for r in ok]
    return {"docked": len(ok), "runs": len(runs),
            "docked_10deg": sum(docked_within(r, 10.0) for r in runs),
            "final_range_median_m": float(np.median(fr)), "final_range_min_m": min(fr),
            "final_range_max_m": max(fr), "heading_abs_median_deg": float(np.median(fh)),
            "heading_abs_max_deg": max(fh), "passed": sum(r["passed_dock_plane"] for r in runs),
            "time_median_s": float(np.median(ts)) if ts else math.nan,
            "outcomes": sorted({f"{r['phase']}/{r['reason']}" for r in runs})}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=10, help="starts per case and system")
    p.add_argument("--first-seed", type=int, default=1001)
    p.add_argument("--max-heading-deg", type=float, default=5.0)
    p.add_argument("--json", metavar="FILE", help="also write every run's figures here")
    p.add_argument("--only", choices=SYSTEMS, default=None, help="one system only")
    p.add_argument("--case", choices=[c[0] for c in CASES], default=None, help="one case only")
    args = p.parse_args(argv)
    pin_blas_threads()
    load0 = os.getloadavg()
    print(f"versus_dock: load average at start {load0[0]:.2f} ({os.cpu_count()} cores)", flush=True)
    starts = [{**realism_start(args.first_seed, i), "extra": EMULATOR_EXTRA} for i in range(args.runs)]
    rows: list[tuple[str, str, dict[str, Any]]] = []
    every: list[dict[str, Any]] = []
    for label, height in CASES if args.case is None else [c for c in CASES if c[0] == args.case]:
        for system in SYSTEMS if args.only is None else (args.only,):
            cfg = case_config(system, height)
            runs = []
            for i, start in enumerate(starts):
                r = one_run(cfg, start, args.first_seed + i, args.max_heading_deg)
                r.pop("samples", None)
                r.update(system=system, case=label)
                runs.append(r)
                print(f"  {system} {label:<10} {i:2d} pylon {start['pylon_north_m']:.2f}/"
                      f"{start['pylon_east_m']:+.2f} m: {'DOCKED' if r['docked'] else 'missed'} "
                      f"range {r['final_range_m']:.2f} m heading {r['final_heading_deg']:+.1f} deg"
                      f"{' PAST' if r['passed_dock_plane'] else ''} runtime {r['phase']}/"
                      f"{r['reason']} ({r['drive_s']:.1f} s driving)", flush=True)
            every += runs
            rows.append((label, system, summary(runs)))
    load1 = os.getloadavg()
    print(f"\nversus_dock: {args.runs} starts per case, realism profile with --esc-brake on; load "
          f"average {load0[0]:.2f} -> {load1[0]:.2f}")
    print("| size range | system | docked (\\|heading\\| <= 5° / 10°) | final range, median (min-max) "
          "| \\|heading\\|, median (max) | past the dock plane | time to dock, median "
          "| runtime's outcomes |")
    print("|---|---|---|---|---|---|---|---|")
    for label, system, s in rows:
        name = "LQD, GUIDED" if system == "lqd" else "DOCK, LANDING_TARGET"
        print(f"| {label} | {name} | {s['docked']}/{s['runs']} / {s['docked_10deg']}/{s['runs']} | "
              f"{s['final_range_median_m']:.2f} m "
              f"({s['final_range_min_m']:.2f}-{s['final_range_max_m']:.2f}) | "
              f"{s['heading_abs_median_deg']:.1f}° ({s['heading_abs_max_deg']:.1f}°) | {s['passed']} | "
              f"{s['time_median_s']:.1f} s | {', '.join(s['outcomes'])} |")
    if args.json:
        Path(args.json).write_text(json.dumps({"runs": every, "load": [load0, load1]}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
