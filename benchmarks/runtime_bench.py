"""Runtime timing: tick compute, frame capture -> command on the wire, loop jitter at 20 Hz.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/runtime_bench.py [--runs 3] [--seed 2001]
        [--realtime-priority 0] [--small-computer [CORES]]

1. Offline: the docking core's tick (estimator + supervisor + LQD) timed inside
   ``DockingCore.tick`` along closed-loop fig8 runs of the offline simulator (``lqd_hil.bench``),
   LQD and CE in the same process.
2. Live: ``--runs`` dockings of the runtime against the emulator (``python -m sitl``, real time,
   6 m true range, filter at 5 m, tuned gains) on loopback. Per tick, pooled over the runs:
   the whole tick's compute (snapshot, failsafes, core, MAVLink write), the same for the ticks
   that ran the core, the lateness of each tick against its 20 Hz monotonic schedule (jitter),
   and the time from a frame's capture stamp (when OpenCV handed the decoded frame over) to the
   setpoint computed from it being written to the socket.

``--small-computer [CORES]``: both parts with the runtime on one core (or CORES) at 1/5 of its
time under normal scheduling, a Raspberry Pi 4 approximated (``benchmarks/small_computer.py``:
how, and how the factor was chosen); the emulator runs outside.

BLAS on one thread (threadpoolctl). The load average is printed: the machine is shared, and the
live figures (jitter above all) depend on it.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys

from e2e_rate import one_run, print_timing
from small_computer import confined

from lqd_hil.bench import bench_steps
from lqd_hil.config import Config
from lqd_hil.sim.montecarlo import pin_blas_threads


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=3, help="live dockings against the emulator")
    p.add_argument("--seed", type=int, default=2001)
    p.add_argument("--offline-runs", type=int, default=5)
    p.add_argument("--realtime-priority", type=int, default=Config().runtime.realtime_priority,
                   help="runtime.realtime_priority for the live runs (0: normal scheduling)")
    p.add_argument("--small-computer", type=int, nargs="?", const=1, default=0, metavar="CORES",
                   help="the runtime on CORES (default 1) cores at 1/5 of their time, normal "
                   "scheduling, offline and live (a Raspberry Pi 4 approximated: "
                   "benchmarks/small_computer.py)")
    args = p.parse_args(argv)
    pin_blas_threads()
    load0 = os.getloadavg()
    print(f"runtime_bench: load average {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f} "
          f"({os.cpu_count()} cores), BLAS 1 thread", flush=True)
    with (confined(cores=args.small_computer) if args.small_computer
          else contextlib.nullcontext("as it is")) as where:
        report = bench_steps(Config(), runs=args.offline_runs, seed=1)
    print(f"\n1. offline (confined: {where}) " + report["table"], flush=True)

    print(f"\n2. live: {args.runs} dockings against the emulator (6 m, tuned gains, 20 Hz)",
          flush=True)
    runs = []
    for i in range(args.runs):
        cfg = Config().replace(runtime={"realtime_priority": args.realtime_priority})
        start = {"profile": "ideal", "pylon_north_m": 6.0, "pylon_east_m": 0.0, "tuning": "tuned"}
        r = one_run(cfg, start, args.seed + i, max_heading_deg=5.0,
                    small_computer=args.small_computer)
        runs.append(r)
        print(f"  seed {args.seed + i}: runtime {r['phase']}/{r['reason']}, truth range "
              f"{r['final_range_m']:.2f} m, {r['ticks']} ticks, {r['late_ticks']} late, tick thread "
              f"{r['scheduling']}", flush=True)
    fig = print_timing(runs)
    load1 = os.getloadavg()
    print(f"\nload average at the end {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}")
    if args.small_computer:
        print(f"targets (small computer): tick compute p99 <= 20 ms: "
              f"{fig['compute_ms_p99']:.2f} ms; no missed deadline")
    else:
        print(f"targets: tick compute p99 <= 4 ms: {fig['compute_ms_p99']:.2f} ms; "
              f"loop jitter p99 <= 2 ms: {fig['jitter_ms_p99']:.2f} ms; no tick more than 10 ms "
              f"late: {fig['jitter_ms_max']:.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
