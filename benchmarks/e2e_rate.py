"""End-to-end docking rate: the runtime against the emulator on loopback, next to the offline
simulator's rate on the same starts.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/e2e_rate.py [--runs 40] [--controller lqd]
        [--profile realism] [--first-seed 1001]

``--profile realism`` (the default): the emulator behaves as a real ArduPilot Rover SITL did
(docs/sitl.md), and every run draws its own start from ``default_rng([first_seed, i])``: the
pylon 5-7 m ahead and up to 0.6 m to the side, a crab of -2..+2 deg, a gyro bias of
-0.3..+0.3 deg/s (arming refusals scaled down to 1 s). ``--profile ideal`` runs the old cases:
the rover 5 or 6 m from the pylon on the centreline, the emulator's ``tuned`` and ``default``
steering gains. Runs go one after the other in real time (~30 s each). The filter starts at
5 m (estimator.initial_range_m). A run is docked when the emulator's truth says: final range
<= 0.5 m, |heading| <= ``--max-heading-deg`` (5) from the dock axis (the line of sight at the
start), the pylon within 30 deg of the heading (in front of the rover, not beside it), never
past the dock plane (through the pylon, normal to that axis), stopped (< 0.05 m/s), judged once
it has come to rest. The runtime's own verdict is printed beside it.
Also pooled over all runs: tick compute, control-tick compute, loop jitter (lateness against the
20 Hz schedule) and frame capture -> setpoint written latency.

The offline simulator's rate (``lqd_hil.sim``, the same config, same true ranges, heading drawn
from the prior, no autopilot model) is computed over ``--sim-runs`` runs per range. BLAS is on one
thread. The load average is printed at the start and the end: the machine is shared.
"""

from __future__ import annotations

import argparse
import contextlib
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
from small_computer import confined

from lqd_hil.config import Config
from lqd_hil.model import wrap_angle
from lqd_hil.runtime.live import LiveView
from lqd_hil.runtime.runner import RunOutcome
from lqd_hil.runtime.session import EmulatorProcess, emulator, run_docking
from lqd_hil.sim.closed_loop import Scenario
from lqd_hil.sim.montecarlo import pin_blas_threads, run_many

PYLON_NORTH_M = 5.0


def sitl_args(start: dict[str, Any], seed: int) -> list[str]:
    """The emulator's options for one start (rover at the origin facing north); a start's
    ``extra`` (a list) is appended."""
    args = ["--profile", start["profile"], "--prearm-delay", "1", "--ekf-delay", "0.5",
            "--seed", str(seed), "--start-north=0", "--start-east=0",
            f"--pylon-north={start['pylon_north_m']}", f"--pylon-east={start['pylon_east_m']}"]
    if start["profile"] == "realism":
        args += ["--prearm-gyro-delay", "0.5", f"--crab-deg={start['crab_deg']}",
                 f"--gyro-bias-deg-s={start['gyro_bias_deg_s']}"]
    else:
        args += ["--tuning", start["tuning"]]
    return [*args, *start.get("extra", [])]


def realism_start(first_seed: int, i: int) -> dict[str, Any]:
    """Run i's randomised start on the realism profile."""
    rng = np.random.default_rng([first_seed, i])
    return {"profile": "realism", "pylon_north_m": float(rng.uniform(5.0, 7.0)),
            "pylon_east_m": float(rng.uniform(-0.6, 0.6)), "crab_deg": float(rng.uniform(-2.0, 2.0)),
            "gyro_bias_deg_s": float(rng.uniform(-0.3, 0.3)), "tuning": "default"}


def _truth(emu: EmulatorProcess) -> dict[str, Any]:
    with urllib.request.urlopen(f"http://127.0.0.1:{emu.camera_port}/truth", timeout=2) as r:
        return dict(json.loads(r.read()))


def _at_rest(emu: EmulatorProcess, timeout_s: float = 5.0) -> dict[str, Any]:
    """The emulator's truth once the rover has come to rest (|speed| < 0.02 m/s), or after
    ``timeout_s``: the run is judged where the rover ends up, not where it was when the runtime
    returned."""
    deadline = time.monotonic() + timeout_s
    t = _truth(emu)
    while abs(t["speed_m_s"]) >= 0.02 and time.monotonic() < deadline:
        time.sleep(0.1)
        t = _truth(emu)
    return t


def judge(start: dict[str, Any], final: dict[str, Any], track: list[dict[str, Any]],
          max_heading_deg: float) -> dict[str, Any]:
    """Docked: at rest within 0.5 m of the pylon, with the pylon ahead (within 30 deg of the
    heading: in front of the rover, not beside it), |heading| <= ``max_heading_deg`` from the dock
    axis, and never past the dock plane."""
    pn, pe = start["pylon_north_m"], start["pylon_east_m"]
    axis = math.atan2(pe, pn)  # dock axis: the line of sight from the start, NED azimuth
    along = [(p["north_m"] - pn) * math.cos(axis) + (p["east_m"] - pe) * math.sin(axis)
             for p in track]
    heading_deg = math.degrees(wrap_angle(final["yaw_ned_rad"] - axis))
    to_pylon = math.atan2(pe - final["east_m"], pn - final["north_m"])
    pylon_off_deg = math.degrees(wrap_angle(to_pylon - final["yaw_ned_rad"]))
    passed = max(along) >= 0.0
    docked = (final["range_m"] <= 0.5 and abs(heading_deg) <= max_heading_deg and not passed
              and abs(pylon_off_deg) <= 30.0 and abs(final["speed_m_s"]) < 0.05)
    return {"docked": docked, "final_range_m": final["range_m"], "final_heading_deg": heading_deg,
            "final_pylon_bearing_deg": pylon_off_deg, "final_speed_m_s": final["speed_m_s"],
            "passed_dock_plane": passed}


def one_run(cfg: Config, start: dict[str, Any], seed: int, max_heading_deg: float,
            log_dir: Path | None = None, small_computer: int = 0,
            live: LiveView | None = None, emulator_apart: bool = False) -> dict[str, Any]:
    """One docking; the verdict from the emulator's truth and record. With ``log_dir`` the
    flight log and the emulator's record are kept there (``run-SEED.mcap``, ``run-SEED.sitl.json``).
    ``small_computer`` > 0: the runtime (not the emulator) confined to that many cores of a
    Raspberry Pi 4 approximated (:func:`small_computer.confined`), under normal scheduling. With
    ``live`` the run is streamed to that live view. ``emulator_apart``: the emulator in a session
    of its own (:func:`lqd_hil.runtime.session.emulator`), not in the runtime's scheduling group."""
    with tempfile.TemporaryDirectory(prefix="lqd-e2e-rate-") as tmp, emulator(
            Path(tmp), sitl_args(start, seed), own_session=emulator_apart) as emu:
        c = cfg.replace(link={"url": emu.url}, runtime={"camera": emu.camera_url})
        if small_computer:
            c = c.replace(runtime={"realtime_priority": 0})
        t_start = time.monotonic()
        log_path = None if log_dir is None else log_dir / f"run-{seed}.mcap"
        with (confined(cores=small_computer) if small_computer
              else contextlib.nullcontext("as it is")) as where:
            out: RunOutcome = run_docking(c, log_path, live=live)
        wall_s = time.monotonic() - t_start
        t = _at_rest(emu)
        emu.proc.send_signal(signal.SIGTERM)
        emu.proc.wait(timeout=10)
        rec = json.loads(emu.record.read_text())
        if log_dir is not None:
            (log_dir / f"run-{seed}.sitl.json").write_text(emu.record.read_text())
    verdict = judge(start, t, rec["track"], max_heading_deg)
    moving = [p["t_s"] for p in rec["track"] if abs(p["speed_m_s"]) > 0.02]
    return {**start, "drive_s": (moving[-1] - moving[0]) if moving else 0.0,
            "true_range_m": math.hypot(start["pylon_north_m"], start["pylon_east_m"]),
            "seed": seed, **verdict, "phase": str(out.phase), "reason": str(out.reason),
            "wall_s": wall_s, "late_ticks": out.late_ticks, "ticks": out.ticks,
            "scheduling": out.scheduling, "confined": where,
            "samples": out.samples}


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


def _where_the_time_goes(runs: list[dict[str, Any]]) -> None:
    """Split the slowest 1 % of ticks (wall time) into the loop thread's CPU time, its wait for a
    core (run queue) and the rest (blocked: the interpreter lock held by another thread of the
    runtime's process), and the latest 1 % of wake-ups into the wait for a core and the rest
    (timer, interpreter lock); the means over those ticks, ms."""
    def pooled(key: str) -> np.ndarray:
        return np.concatenate([np.asarray(r["samples"].get(key, []), dtype=float) for r in runs])

    wall, cpu, rq = pooled("compute_ms"), pooled("cpu_ms"), pooled("runqueue_ms")
    if len(wall) == 0 or len(cpu) != len(wall) or len(rq) != len(wall):
        return
    slow = wall >= np.percentile(wall, 99)
    print(f"  slowest 1 % of ticks ({slow.sum()}, wall >= {np.percentile(wall, 99):.2f} ms), mean: "
          f"wall {wall[slow].mean():.2f} = CPU {cpu[slow].mean():.2f} + waiting for a core "
          f"{rq[slow].mean():.2f} + blocked (GIL) {(wall - cpu - rq)[slow].mean():.2f}")
    late = np.abs(np.concatenate([np.asarray(r["samples"]["jitter_ms"][:len(r["samples"].get(
        "wake_runqueue_ms", []))], dtype=float) for r in runs]))
    wake = pooled("wake_runqueue_ms")
    ok = np.isfinite(wake)
    if len(late) == len(wake) and ok.any():
        lat, wk = late[ok], wake[ok]
        worst = lat >= np.percentile(lat, 99)
        print(f"  latest 1 % of wake-ups ({worst.sum()}, >= {np.percentile(lat, 99):.2f} ms), "
              f"mean: late {lat[worst].mean():.2f} ms, of it waiting for a core "
              f"{wk[worst].mean():.2f} ms")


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
        figures[f"{key}_max"] = max(v, default=math.nan)
        print(f"  {label:<38} {_pct(v, 50):7.2f} / {_pct(v, 99):7.2f} / "
              f"{max(v, default=math.nan):7.2f}   n={len(v)}")
    _where_the_time_goes(runs)
    late = sum(r["late_ticks"] for r in runs)
    missed = sum(r["reason"] == "deadline_missed" for r in runs)
    print(f"  late ticks {late} of {sum(r['ticks'] for r in runs)}; runs ended by missed "
          f"deadlines (ABORTED deadline_missed): {missed} of {len(runs)}")
    confinement = {r.get("confined", "as it is") for r in runs}
    print(f"  runtime confined: {'; '.join(sorted(confinement))}")
    return figures


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--profile", choices=("realism", "ideal"), default="realism")
    p.add_argument("--runs", type=int, default=40, help="runs per controller (realism profile)")
    p.add_argument("--seeds", type=int, default=5, help="seeds per case (ideal profile, 4 cases)")
    p.add_argument("--controller", choices=("lqd", "ce", "both"), default="lqd")
    p.add_argument("--max-heading-deg", type=float, default=5.0)
    p.add_argument("--first-seed", type=int, default=1001)
    p.add_argument("--sim-runs", type=int, default=50, help="offline runs per true range (ideal)")
    p.add_argument("--json", metavar="FILE", help="also write every run's figures here")
    p.add_argument("--log-dir", type=Path, default=None,
                   help="keep every run's flight log and emulator record here")
    p.add_argument("--small-computer", type=int, nargs="?", const=1, default=0, metavar="CORES",
                   help="the runtime on CORES (default 1) cores at 1/5 of their time, normal "
                   "scheduling (a Raspberry Pi 4 approximated: benchmarks/small_computer.py)")
    args = p.parse_args(argv)
    pin_blas_threads()
    if args.log_dir is not None:
        args.log_dir.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()
    print(f"e2e_rate: load average at start {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f} "
          f"({os.cpu_count()} cores), profile {args.profile}", flush=True)
    if args.profile == "realism":
        starts = [realism_start(args.first_seed, i) for i in range(args.runs)]
    else:
        starts = [{"profile": "ideal", "pylon_north_m": r, "pylon_east_m": 0.0, "tuning": tun}
                  for r in (5.0, 6.0) for tun in ("tuned", "default") for _ in range(args.seeds)]
    kinds = ["lqd", "ce"] if args.controller == "both" else [args.controller]
    runs: list[dict[str, Any]] = []
    t_bench = time.monotonic()
    for kind in kinds:
        cfg = Config().replace(controller={"kind": kind})
        for i, start in enumerate(starts):
            seed = args.first_seed + i
            r = one_run(cfg, start, seed, args.max_heading_deg, args.log_dir, args.small_computer)
            r["controller"] = kind
            runs.append(r)
            extra = (f" crab {start['crab_deg']:+.1f} bias {start['gyro_bias_deg_s']:+.2f}"
                     if args.profile == "realism" else f" {start['tuning']}")
            print(f"  {kind} {i:2d} pylon {start['pylon_north_m']:.2f}/{start['pylon_east_m']:+.2f} m"
                  f"{extra}: {'DOCKED' if r['docked'] else 'missed'} range {r['final_range_m']:.2f} m "
                  f"heading {r['final_heading_deg']:+.1f} deg, pylon at "
                  f"{r['final_pylon_bearing_deg']:+.0f} deg"
                  f"{' PAST' if r['passed_dock_plane'] else ''} "
                  f"runtime {r['phase']}/{r['reason']} ({r['wall_s']:.1f} s)", flush=True)
    load1 = os.getloadavg()
    e2e_s = time.monotonic() - t_bench
    print(f"\nend-to-end docking rate (emulator truth, profile {args.profile}), {len(runs)} runs in "
          f"{e2e_s:.0f} s, load average {load0[0]:.2f} -> {load1[0]:.2f}")
    for kind in kinds:
        sel = [r for r in runs if r["controller"] == kind]
        ok = [r for r in sel if r["docked"]]
        said = sum(r["phase"] == "DOCKED" for r in sel)
        fr = [r["final_range_m"] for r in ok]
        fh = [abs(r["final_heading_deg"]) for r in ok]
        print(f"  {kind}: docked {len(ok)}/{len(sel)} ({100 * len(ok) / max(len(sel), 1):.0f} %), "
              f"runtime said DOCKED {said}, passed the dock plane "
              f"{sum(r['passed_dock_plane'] for r in sel)}; docked runs: final range "
              f"{min(fr, default=math.nan):.2f}-{max(fr, default=math.nan):.2f} m, |heading| <= "
              f"{max(fh, default=math.nan):.1f} deg")
    if args.profile == "ideal":
        cfg = Config()
        print("\nsimulator (offline, lqd_hil.sim), same config:", flush=True)
        for rng_m in (5.0, 6.0):
            res = run_many(cfg, Scenario("fig8", 5.0, rng_m, 0.0), args.sim_runs, args.first_seed,
                           workers=1, progress=False)
            print(f"  {rng_m:.0f} m: {100 * float(np.mean([r.docked for r in res])):.0f} % of "
                  f"{args.sim_runs}")
    print()
    print_timing(runs)
    if args.json:
        slim = [{k: v for k, v in r.items() if k != "samples"} for r in runs]
        Path(args.json).write_text(json.dumps({"runs": slim, "load": [load0, load1]}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
