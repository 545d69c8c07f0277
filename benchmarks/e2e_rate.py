"""End-to-end docking rate: the runtime against the emulator on loopback, next to the offline
simulator's rate on the same starts.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/e2e_rate.py [--seeds 5] [--first-seed 1001]

Cases: LQD, the filter at 5 m (estimator.initial_range_m), the emulated rover 5 or 6 m from the
pylon on the centreline, the emulator's ``tuned`` and ``default`` (ArduPilot's) steering gains;
``--seeds`` seeds per case (default 5: 2 x 2 x 5 = 20 runs), run one after the other (~25 s each)
in real time. A run is docked when the emulator's truth says: final range <= 0.5 m, |heading| <=
10 deg, never past the dock plane (the pylon's north line), stopped (< 0.05 m/s). The runtime's
own verdict is printed beside it. Also pooled over all runs: tick compute, control-tick compute,
loop jitter (lateness against the 20 Hz schedule) and frame capture -> setpoint written latency.

The offline simulator's rate (``lqd_hil.sim``, the same config, same true ranges, heading drawn
from the prior, no autopilot model) is computed over ``--sim-runs`` runs per range. BLAS is on one
thread. The load average is printed at the start and the end: the machine is shared.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np

from lqd_hil.config import Config
from lqd_hil.runtime.runner import RunOutcome
from lqd_hil.runtime.session import Emulator, emulator, run_docking
from lqd_hil.sim.closed_loop import Scenario
from lqd_hil.sim.montecarlo import pin_blas_threads, run_many

PYLON_NORTH_M = 5.0


def sitl_args(true_range_m: float, seed: int, tuning: str) -> list[str]:
    return ["--prearm-delay", "1", "--ekf-delay", "0.5", "--seed", str(seed),
            f"--start-north={PYLON_NORTH_M - true_range_m}", "--tuning", tuning]


def _truth(emu: Emulator) -> dict[str, Any]:
    with urllib.request.urlopen(f"http://127.0.0.1:{emu.camera_port}/truth", timeout=2) as r:
        return dict(json.loads(r.read()))


def one_run(cfg: Config, true_range_m: float, seed: int, tuning: str) -> dict[str, Any]:
    """One docking; the verdict from the emulator's truth and record."""
    with tempfile.TemporaryDirectory(prefix="lqd-e2e-rate-") as tmp, emulator(
            Path(tmp), sitl_args(true_range_m, seed, tuning)) as emu:
        c = cfg.replace(link={"url": emu.url}, runtime={"camera": emu.camera_url})
        t_start = time.monotonic()
        out: RunOutcome = run_docking(c, None)
        wall_s = time.monotonic() - t_start
        t = _truth(emu)
        emu.proc.send_signal(signal.SIGTERM)
        emu.proc.wait(timeout=10)
        rec = json.loads(emu.record.read_text())
    max_north = max(p["north_m"] for p in rec["track"])
    heading_deg = math.degrees(t["yaw_ned_rad"])
    docked = (t["range_m"] <= 0.5 and abs(heading_deg) <= 10.0 and max_north < PYLON_NORTH_M
              and t["speed_m_s"] < 0.05)
    return {"true_range_m": true_range_m, "seed": seed, "tuning": tuning, "docked": docked,
            "final_range_m": t["range_m"], "final_heading_deg": heading_deg,
            "max_north_m": max_north, "phase": str(out.phase), "reason": str(out.reason),
            "wall_s": wall_s, "late_ticks": out.late_ticks, "ticks": out.ticks,
            "scheduling": out.scheduling,
            "samples": out.samples}


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


def print_timing(runs: list[dict[str, Any]]) -> dict[str, float]:
    """Pool the runs' per-tick samples; print and return p50/p99 of each figure (ms)."""
    pooled: dict[str, list[float]] = {}
    for r in runs:
        for key, vals in r["samples"].items():
            pooled.setdefault(key, []).extend(vals)
    pooled["jitter_ms"] = [abs(v) for v in pooled.get("jitter_ms", [])]
    figures: dict[str, float] = {}
    print("timing pooled over all runs (ms): p50 / p99 / max")
    for key, label in (("compute_ms", "tick compute, every tick"),
                       ("control_compute_ms", "tick compute, ticks running the core"),
                       ("control_cpu_ms", "  the same, CPU time of the thread"),
                       ("capture_to_send_ms", "frame capture -> setpoint written"),
                       ("jitter_ms", "loop jitter |lateness| at 20 Hz")):
        v = pooled.get(key, [])
        figures[f"{key}_p50"], figures[f"{key}_p99"] = _pct(v, 50), _pct(v, 99)
        print(f"  {label:<38} {_pct(v, 50):7.2f} / {_pct(v, 99):7.2f} / "
              f"{max(v, default=math.nan):7.2f}   n={len(v)}")
    late = sum(r["late_ticks"] for r in runs)
    print(f"  late ticks {late} of {sum(r['ticks'] for r in runs)}")
    return figures


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=5, help="seeds per case (4 cases)")
    p.add_argument("--first-seed", type=int, default=1001)
    p.add_argument("--sim-runs", type=int, default=50, help="offline runs per true range")
    p.add_argument("--json", metavar="FILE", help="also write every run's figures here")
    args = p.parse_args(argv)
    pin_blas_threads()
    cfg = Config()
    load0 = os.getloadavg()
    print(f"e2e_rate: load average at start {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f} "
          f"({os.cpu_count()} cores)", flush=True)
    cases = [(r, tun) for r in (5.0, 6.0) for tun in ("tuned", "default")]
    runs: list[dict[str, Any]] = []
    t_bench = time.monotonic()
    for ci, (rng_m, tuning) in enumerate(cases):
        for k in range(args.seeds):
            seed = args.first_seed + 100 * ci + k
            r = one_run(cfg, rng_m, seed, tuning)
            runs.append(r)
            print(f"  {rng_m:.0f} m {tuning:<7} seed {seed}: {'DOCKED' if r['docked'] else 'missed'} "
                  f"range {r['final_range_m']:.2f} m heading {r['final_heading_deg']:+.1f} deg "
                  f"runtime {r['phase']}/{r['reason']} ({r['wall_s']:.1f} s)", flush=True)
    load1 = os.getloadavg()
    e2e_s = time.monotonic() - t_bench

    print("\nsimulator (offline, lqd_hil.sim), same config:", flush=True)
    sim_rates: dict[float, float] = {}
    for rng_m in (5.0, 6.0):
        res = run_many(cfg, Scenario("fig8", 5.0, rng_m, 0.0), args.sim_runs, args.first_seed,
                       workers=1, progress=False)
        sim_rates[rng_m] = float(np.mean([r.docked for r in res]))

    print(f"\nLQD end-to-end docking rate (emulator truth), {len(runs)} runs in {e2e_s:.0f} s, "
          f"load average {load0[0]:.2f} -> {load1[0]:.2f}")
    print(f"{'true range':>10} {'gains':<8} {'e2e docked':>11} {'runtime says DOCKED':>20} "
          f"{'simulator docked':>17}")
    for rng_m, tuning in cases:
        sel = [r for r in runs if r["true_range_m"] == rng_m and r["tuning"] == tuning]
        ok = sum(r["docked"] for r in sel)
        said = sum(r["phase"] == "DOCKED" for r in sel)
        print(f"{rng_m:>9.0f}m {tuning:<8} {ok:>5}/{len(sel):<5} {said:>14}/{len(sel):<5} "
              f"{sim_rates[rng_m] * 100:>11.0f} % of {args.sim_runs}")
    total_ok = sum(r["docked"] for r in runs)
    print(f"{'all':>10} {'':<8} {total_ok:>5}/{len(runs):<5} "
          f"({100 * total_ok / len(runs):.0f} %)")

    print()
    print_timing(runs)
    if args.json:
        slim = [{k: v for k, v in r.items() if k != "samples"} for r in runs]
        Path(args.json).write_text(json.dumps({"runs": slim, "sim_rates": sim_rates,
                                               "load": [load0, load1]}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
