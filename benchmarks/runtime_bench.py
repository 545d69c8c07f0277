"""Runtime timing: tick compute, frame capture -> command on the wire, loop jitter at 20 Hz.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/runtime_bench.py [--runs 3] [--seed 2001]
        [--realtime-priority 0] [--small-computer [CORES]] [--emulator-apart] [--live]

1. Offline: the docking core's tick (estimator + supervisor + LQD) timed inside
   ``DockingCore.tick`` along closed-loop fig8 runs of the offline simulator (``lqd_hil.bench``),
   LQD and CE in the same process.
2. Live: ``--runs`` dockings of the runtime against the emulator (``python -m sitl``, real time,
   6 m true range, filter at 5 m, tuned gains, ideal profile) on loopback. Per tick, pooled over
   the runs: the whole tick's compute (snapshot, failsafes, core, MAVLink write), the same for the
   ticks that ran the core, the lateness of each tick against its 20 Hz monotonic schedule
   (jitter), and the time from a frame's capture stamp (when OpenCV handed the decoded frame
   over) to the setpoint computed from it being written to the socket.
3. With ``--live``: every docking of 2. runs twice on the same seed, first without and then with
   the live view (``lqd_hil.runtime.live``) and a WebSocket client connected and subscribed to all
   its channels, as the Foxglove app is (``tests/live_client.py`` in a process of its own, as the
   app on another machine); both write the flight log, as ``demo`` does. The two arms
   are pooled apart and their p99 compared; the client's message counts and the view's drops are
   printed.

``--small-computer [CORES]``: both parts with the runtime on one core (or CORES) at 1/5 of its
time under normal scheduling, a Raspberry Pi 4 approximated (``benchmarks/small_computer.py``:
how, and how the factor was chosen); the emulator runs outside.

``--emulator-apart``: the emulator in a session of its own. Where the kernel groups processes by
session for fair scheduling (``sched_autogroup``), the emulator otherwise shares the runtime's
group, and its rendering and JPEG encoding count against the tick's share of the cores; on a
rover the camera and the autopilot are other hardware. Changes the conditions: the default
figures do not use it.

Where the slow ticks' time goes: the slowest 1 % of ticks split into the loop thread's CPU time,
its wait for a core and the rest (the interpreter lock), and the latest 1 % of wake-ups into the
wait for a core and the rest (:class:`lqd_hil.runtime.realtime.ThreadSchedStat`).

BLAS on one thread (threadpoolctl). The load average is printed: the machine is shared, and the
live figures (jitter above all) depend on it.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from e2e_rate import one_run, print_timing
from small_computer import confined

from lqd_hil.bench import bench_steps
from lqd_hil.config import Config
from lqd_hil.sim.montecarlo import pin_blas_threads

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from live_client import client_process

START = {"profile": "ideal", "pylon_north_m": 6.0, "pylon_east_m": 0.0, "tuning": "tuned"}
MAX_HEADING_DEG = 5.0


def _docking(cfg: Config, seed: int, log_dir: Path | None, live: bool,
             small_computer: int = 0, emulator_apart: bool = False) -> dict[str, Any]:
    """One docking of 2.; with ``live`` streamed to a live view that a client in its own process
    (as the Foxglove app on another machine) watches."""
    if not live:
        return one_run(cfg, START, seed, MAX_HEADING_DEG, log_dir, small_computer,
                       emulator_apart=emulator_apart)
    from lqd_hil.runtime.live import LIVE_TOPICS, LiveOptions, LiveView

    with LiveView(LiveOptions(port=0)) as view:
        with client_process(view.url, lambda: view.subscribed() == set(LIVE_TOPICS)) as counts:
            r = one_run(cfg, START, seed, MAX_HEADING_DEG, log_dir, small_computer, live=view,
                        emulator_apart=emulator_apart)
        r["live_received"] = counts
        r["live_stats"] = view.close()
    return r


def _line(r: dict[str, Any]) -> str:
    compute, jitter = r["samples"]["compute_ms"], np.abs(r["samples"]["jitter_ms"])
    p99 = (f", p99 compute {np.percentile(compute, 99):.2f} ms, jitter "
           f"{np.percentile(jitter, 99):.2f} ms" if len(compute) and len(jitter) else "")
    return (f"runtime {r['phase']}/{r['reason']}, truth range {r['final_range_m']:.2f} m, "
            f"{r['ticks']} ticks, {r['late_ticks']} late, tick thread {r['scheduling']}{p99}")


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
    p.add_argument("--emulator-apart", action="store_true",
                   help="start the emulator in a session of its own: where the kernel groups "
                   "processes by session for scheduling, its rendering then no longer counts "
                   "against the runtime's share (a real rover's camera and autopilot are other "
                   "hardware); not the default, whose figures stay comparable")
    p.add_argument("--live", action="store_true",
                   help="run each docking without and with the live view and a client connected")
    args = p.parse_args(argv)
    pin_blas_threads()
    load0 = os.getloadavg()
    print(f"runtime_bench: load average {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f} "
          f"({os.cpu_count()} cores), BLAS 1 thread", flush=True)
    with (confined(cores=args.small_computer) if args.small_computer
          else contextlib.nullcontext("as it is")) as where:
        report = bench_steps(Config(), runs=args.offline_runs, seed=1)
    print(f"\n1. offline (confined: {where}) " + report["table"], flush=True)

    print(f"\n2. live: {args.runs} dockings against the emulator (6 m, tuned gains, 20 Hz)"
          + (", each without and with the live view" if args.live else "")
          + (", the emulator in a session of its own" if args.emulator_apart else ""), flush=True)
    cfg = Config().replace(runtime={"realtime_priority": args.realtime_priority})
    arms: dict[bool, list[dict[str, Any]]] = {False: [], True: []}
    with tempfile.TemporaryDirectory(prefix="lqd-runtime-bench-") as tmp:
        for i in range(args.runs):
            for live in (False, True) if args.live else (False,):
                r = _docking(cfg, args.seed + i, Path(tmp) if args.live else None, live,
                             args.small_computer, args.emulator_apart)
                arms[live].append(r)
                extra = ""
                if live:
                    st = r["live_stats"]
                    extra = (f"; live: received {r['live_received']}, dropped "
                             f"{sum(st.dropped.values())}, offer p50/p99/max "
                             + "/".join(f"{v:.0f}" for v in st.offer_us) + " us")
                print(f"  seed {args.seed + i}{' live' if live else ''}: {_line(r)}{extra}",
                      flush=True)
    fig = {}
    for live in (False, True) if args.live else (False,):
        if args.live:
            print(f"\n{'with' if live else 'without'} the live view:")
        fig[live] = print_timing(arms[live])
    load1 = os.getloadavg()
    print(f"\nload average at the end {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}")
    f = fig[False]
    if args.small_computer:
        print(f"targets (small computer): tick compute p99 <= 20 ms: "
              f"{f['compute_ms_p99']:.2f} ms; no missed deadline")
    else:
        print(f"targets: tick compute p99 <= 4 ms: {f['compute_ms_p99']:.2f} ms; "
              f"loop jitter p99 <= 2 ms: {f['jitter_ms_p99']:.2f} ms; no tick more than 10 ms "
              f"late: {f['jitter_ms_max']:.1f} ms")
    if args.live:
        g = fig[True]
        for key, label in (("compute_ms", "tick compute"),
                           ("control_compute_ms", "tick compute, ticks running the core"),
                           ("jitter_ms", "loop jitter")):
            a, b = f[f"{key}_p99"], g[f"{key}_p99"]
            print(f"live view: {label} p99 {a:.2f} -> {b:.2f} ms ({b - a:+.2f} ms)")
        print(f"target: tick compute p99 grows <= 0.5 ms with a client connected: "
              f"{g['compute_ms_p99'] - f['compute_ms_p99']:+.2f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
