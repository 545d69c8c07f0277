"""End-to-end docking with and without the size-based range (estimator.size_range), against the
emulator on loopback, with the runtime's pylon height correct and 20 % off.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/size_range_e2e.py [--seeds 3] [--first-seed 2001]

Cases: LQD and CE; the filter at 5 m (estimator.initial_range_m), the emulated rover 6 m from the
pylon on the centreline (the paper's Fig. 11/12 start), the emulator's ``tuned`` gains; size range
off (the paper), on with ``vision.pylon_height_m`` = 0.46 m (the emulator's cone), on with it 20 %
too high (0.552 m) and 20 % too low (0.368 m). ``--seeds`` seeds per case, one run after the other
(~25 s each) in real time. Verdict from the emulator's truth as in benchmarks/e2e_rate.py (final
range <= 0.5 m, |heading| <= 10 deg, never past the dock plane, stopped).
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
from e2e_rate import one_run  # benchmarks/ is the script's directory

from lqd_hil.config import Config
from lqd_hil.sim.montecarlo import pin_blas_threads

#: the paper's Fig. 11/12 start on the emulator's ideal profile with its tuned gains
START = {"profile": "ideal", "pylon_north_m": 6.0, "pylon_east_m": 0.0, "tuning": "tuned"}
MAX_HEADING_DEG = 10.0
CASES = (("off", None), ("on, correct height", 0.46), ("on, height 20 % too high", 0.46 * 1.2),
         ("on, height 20 % too low", 0.46 * 0.8))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=3, help="seeds per case (8 cases)")
    p.add_argument("--first-seed", type=int, default=2001)
    args = p.parse_args(argv)
    pin_blas_threads()
    load0 = os.getloadavg()
    print(f"size_range_e2e: load average at start {load0[0]:.2f} ({os.cpu_count()} cores)", flush=True)
    rows = []
    for kind in ("lqd", "ce"):
        for label, height in CASES:
            cfg = Config().replace(controller={"kind": kind})
            if height is not None:
                cfg = cfg.replace(estimator={"size_range": True}, vision={"pylon_height_m": height})
            runs = []
            for k in range(args.seeds):
                r = one_run(cfg, START, args.first_seed + k, MAX_HEADING_DEG)
                runs.append(r)
                print(f"  {kind} {label:<26} seed {args.first_seed + k}: "
                      f"{'DOCKED' if r['docked'] else 'missed'} range {r['final_range_m']:.2f} m "
                      f"heading {r['final_heading_deg']:+.1f} deg runtime {r['phase']}/{r['reason']}",
                      flush=True)
            rows.append((kind, label, sum(r["docked"] for r in runs), len(runs),
                         float(np.median([r["final_range_m"] for r in runs]))))
    load1 = os.getloadavg()
    print(f"\nend-to-end, true range 6 m, filter at 5 m, tuned gains; load {load0[0]:.2f} -> {load1[0]:.2f}")
    print("| controller | size range | docked (emulator truth) | final range, median |")
    print("|---|---|---|---|")
    for kind, label, ok, n, med in rows:
        print(f"| {kind.upper()} | {label} | {ok}/{n} | {med:.2f} m |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
