"""Run the runtime fuzzer outside pytest and print its figures.

The same scripts and oracle as ``tests/runtime/test_runtime_fuzz.py`` (``tests/runtime/runtime_fuzz.py``:
the real Runtime, ArduPilotRover and docking core against a scripted hostile autopilot and
camera, in simulated time). Prints the outcome reasons, exit codes, the largest command sent,
the DOCKED runs' true ranges, the longest run against its bound, and every seed that broke the
oracle (with its events, to replay)::

    PYTHONPATH=$PWD .venv/bin/python benchmarks/fuzz_runtime.py --scripts 1000 --seed 0
    PYTHONPATH=$PWD .venv/bin/python benchmarks/fuzz_runtime.py --scripts 1 --seed 33 --verbose
"""

from __future__ import annotations

import argparse
import collections
import logging
import statistics
import sys
import time
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1] / "tests"
sys.path[:0] = [str(TESTS), str(TESTS / "runtime")]

from runtime_fuzz import (  # noqa: E402
    FUZZ_CONFIG,
    make_script,
    reason_of,
    run_script,
    run_time_bound_s,
    violations,
)

from lqd_hil.docking import Phase  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scripts", type=int, default=200, help="how many scripts (default 200)")
    ap.add_argument("--seed", type=int, default=0, help="the first seed (default 0)")
    ap.add_argument("--verbose", action="store_true", help="print every script and its outcome")
    args = ap.parse_args(argv)
    logging.disable(logging.WARNING)  # the runtime's warnings about the hostile inputs
    reasons: collections.Counter[str] = collections.Counter()
    codes: collections.Counter[int] = collections.Counter()
    docked: list[float] = []
    max_rate = max_thrust = 0.0
    longest = (0.0, -1, 0.0)  # (simulated s, seed, bound)
    wall: list[float] = []
    failed: list[str] = []
    for seed in range(args.seed, args.seed + args.scripts):
        script = make_script(seed)
        t = time.perf_counter()
        played = run_script(script)
        wall.append(time.perf_counter() - t)
        reasons[reason_of(played)] += 1
        out, w = played.outcome, played.rig.world
        if out is not None:
            codes[out.exit_code] += 1
            if out.phase == Phase.DOCKED:
                docked.append(w.range_m())
        for s in played.rig.conn.setpoints():
            assert s.yaw_rate_ned_rad_s is not None and s.thrust is not None
            max_rate = max(max_rate, abs(s.yaw_rate_ned_rad_s))
            max_thrust = max(max_thrust, abs(s.thrust))
        took = w.clock.t - played.rig.world.t0_s
        if took > longest[0]:
            longest = (took, seed, run_time_bound_s(FUZZ_CONFIG, played.stall_s))
        bad = violations(played)
        if bad:
            failed.append(f"{script.describe()}\n  -> " + "\n  -> ".join(bad))
        if args.verbose:
            print(script.describe())
            print("  ", out.summary() if out is not None else played.error)
    n = args.scripts
    print(f"{n} scripts from seed {args.seed}: {len(failed)} broke the oracle; "
          f"wall {sum(wall):.1f} s ({statistics.mean(wall) * 1e3:.0f} ms a script, "
          f"longest {max(wall) * 1e3:.0f} ms)")
    print("outcomes: " + ", ".join(f"{k} {v}" for k, v in reasons.most_common()))
    print("exit codes: " + ", ".join(f"{k}: {v}" for k, v in sorted(codes.items())))
    print(f"largest |turn rate| sent {max_rate:.3f} rad/s, largest thrust {max_thrust:.3f}")
    if docked:
        print(f"DOCKED {len(docked)}: true range min {min(docked):.3f} / median "
              f"{statistics.median(docked):.3f} / max {max(docked):.3f} m")
    print(f"longest run {longest[0]:.1f} s of simulated time (seed {longest[1]}; "
          f"bound {longest[2]:.1f} s)")
    for f in failed:
        print("\n" + f)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
