"""The ``lqd-hil`` command.

Exit codes: 0 success (docked, for a docking run), 2 usage or configuration error (also an input
that cannot be used at start-up: a missing camera or calibration file, a bad link URL, an
unwritable log), others per :data:`lqd_hil.docking.EXIT_CODES`.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from lqd_hil import __version__
from lqd_hil.config import RANGES, Config, ConfigError, Range, StartupError, ensure_folder, load_config

COUNT = Range(1, math.inf)
SEED = Range(0, math.inf)
HORIZON_S = RANGES["docking.max_duration_s"]
INTERVAL_S = Range(0.0, 10.0, lo_open=True)
TRUE_RANGE_M = Range(1.0, 20.0)
PORT = Range(0, 65535)


def _in(rng: Range, kind: type[int] | type[float] = float) -> Callable[[str], Any]:
    """An argparse ``type``: a number of ``kind`` inside ``rng`` (else a usage error, exit 2)."""
    def parse(text: str) -> int | float:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not {'an integer' if kind is int else 'a number'}") from None
        if not rng.contains(value):
            raise argparse.ArgumentTypeError(f"must be {rng.describe()}, got {text}")
        return value

    return parse


def _load(args: argparse.Namespace, **overrides: dict[str, Any]) -> Config:
    cfg = load_config(getattr(args, "config", None))
    return cfg.replace(**overrides) if overrides else cfg


def _with_estimator(cfg: Config, args: argparse.Namespace) -> Config:
    """``--estimator`` over ``estimator.kind``."""
    return cfg if args.estimator is None else cfg.replace(estimator={"kind": args.estimator})


def _add_estimator_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--estimator", choices=("srekf", "srukf"), default=None,
                   help="override estimator.kind: square-root EKF or UKF")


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
    re = agg["range_estimate_error_m_at_s"]
    print("  range-est. error rms   " + " / ".join(f"{re[k]:.3g}" for k in ("0", "5", "10", "15"))
          + " m at 0/5/10/15 s")
    if agg["size_range_used"] or agg["size_range_gated"]:
        print(f"  size-based ranges      {agg['size_range_used']} used, {agg['size_range_gated']} gated")
    if agg["camera_gated"]:
        print(f"  camera bearings gated  {agg['camera_gated']}")
    print(f"  max lateral offset     median {agg['max_lateral_offset_m']['median']:.3f} m")
    print(f"  final range-est. error rms {agg['final_range_estimate_error_m']['rms']:.3f} m")
    print(f"  solver fallbacks       {agg['solver_fallbacks']}   aborted runs {agg['runs_aborted']}")
    print(f"  median step            {agg['median_step_ms']:.3f} ms")
    ne = agg["nees"]
    for t, e in ne["at_s"].items():
        if e["mean"] is None:
            print(f"  NEES at {t:>2} s           no run ({e['ended_before']} ended before)")
            continue
        print(f"  NEES at {t:>2} s           mean {e['mean']:.3g} (95 % band {e['band'][0]:.3g}-"
              f"{e['band'][1]:.3g}), {e['runs_in_band'] * 100:.0f} % of {e['runs']} runs in "
              f"{ne['per_run_band'][0]:.3g}-{ne['per_run_band'][1]:.3g}; {e['ended_before']} ended before")
    ni = agg["nis_camera"]
    if ni["mean"] is not None:
        print(f"  camera NIS             mean {ni['mean']:.3g} over {ni['updates']} updates "
              f"(95 % band {ni['band'][0]:.3g}-{ni['band'][1]:.3g}); filter failures {ne['filter_failed']}")


def cmd_simulate(args: argparse.Namespace) -> int:
    from lqd_hil.sim.campaign import ResultsFileError
    from lqd_hil.sim.closed_loop import Scenario
    from lqd_hil.sim.montecarlo import aggregate, run_many

    cfg = _load(args, controller={"kind": args.controller})
    if args.pn is not None:
        cfg = cfg.replace(controller={"pn_feedforward": args.pn == "on"})
    cfg = _with_estimator(cfg, args)
    scenario = Scenario.named(args.scenario)
    if args.pylon_height_error:
        if not cfg.estimator.size_range:
            print("lqd-hil simulate: --pylon-height-error needs estimator.size_range = true "
                  "(only the size-based range sees the pylon height)", file=sys.stderr)
            return 2
        if not -0.9 < args.pylon_height_error < 9.0:
            print("lqd-hil simulate: --pylon-height-error must be in (-0.9, 9)", file=sys.stderr)
            return 2
        scenario = dataclasses.replace(scenario, pylon_height_error=args.pylon_height_error)
    from lqd_hil.sim.world import Imperfections

    imp = Imperfections.realism() if args.realism else Imperfections()
    for name, value, limit in (("crab_rad", args.crab_deg, 10.0),
                               ("gyro_bias_rad_s", args.gyro_bias_deg_s, 5.0)):
        if value is not None:
            if not (math.isfinite(value) and abs(value) <= limit):
                print(f"lqd-hil simulate: --{name.split('_rad')[0].replace('_', '-')} must be within "
                      f"+-{limit:g}", file=sys.stderr)
                return 2
            imp = dataclasses.replace(imp, **{name: math.radians(value)})
    scenario = dataclasses.replace(scenario, imperfections=imp, truth_from_prior=args.truth_from_prior)
    try:
        results = run_many(cfg, scenario, args.runs, args.seed, args.workers, args.horizon,
                           cluster=args.cluster, results=Path(args.results) if args.results else None)
    except ResultsFileError as exc:
        print(f"lqd-hil simulate: --results {exc}", file=sys.stderr)
        return 2
    agg = aggregate(results, cfg, args.horizon)
    if not args.per_run:
        agg.pop("per_run")
    if args.json:
        json.dump(agg, sys.stdout, indent=2)
        print()
    else:
        _print_campaign(agg)
    return 0


def cmd_table2(args: argparse.Namespace) -> int:
    from lqd_hil.search.output import ticks_per_section
    from lqd_hil.sim import campaign, table2

    cfg = _load(args)
    try:
        ticks_per_section(args.interval, cfg.controller.dt_s, "--interval")
    except ValueError as exc:
        print(f"lqd-hil reproduce: {exc}", file=sys.stderr)
        return 2
    out = ensure_folder("--out", Path(args.out))
    cache = None if args.no_cache else campaign.ResultCache(Path(args.cache) if args.cache else out / "cache")
    specs = table2.default_specs(args.interval)
    jobs = campaign.make_jobs(specs, cfg, args.scenario, args.runs, args.seed, args.horizon)
    records = campaign.execute(jobs, args.workers, args.cluster, cache)
    table = table2.summarise(specs, records, cfg, args.scenario, args.runs, args.seed, args.horizon)
    table["cache"] = None if cache is None else {"dir": str(cache.root), "hits": cache.hits,
                                                  "misses": cache.misses}
    table["per_run"] = records
    md = table2.to_markdown(table)
    (out / "table2.md").write_text(md)
    (out / "table2.json").write_text(json.dumps(table, indent=2))
    print(md)
    if cache is not None:
        print(f"cache {cache.root}: {cache.hits} hits, {cache.misses} runs computed")
    print(f"wrote {out / 'table2.md'} and {out / 'table2.json'}")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    if args.figure == "table2":
        return cmd_table2(args)
    from lqd_hil.sim.closed_loop import Scenario, run_once
    from lqd_hil.sim.figures import plot_comparison

    cfg = _load(args)
    scenario = Scenario("fig8", 5.0, 5.0, 0.0)
    ensure_folder("--out", Path(args.out))
    if args.log:
        ensure_folder("--log", Path(args.log))
    runs = []
    for kind in ("ce", "lqd"):
        log = Path(args.log) / f"{args.figure}-{kind}.mcap" if args.log else None
        res, tr = run_once(cfg.replace(controller={"kind": kind}), scenario, args.seed, 0, keep_trace=True,
                           log_path=log)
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

    report = bench_steps(_with_estimator(_load(args), args), runs=args.runs, seed=args.seed,
                         paced=args.paced)
    if args.json:
        json.dump(report, sys.stdout, indent=2)
        print()
    else:
        print(report["table"])
    return 0


def _setup_logging(verbose: bool) -> None:
    import logging

    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")


@contextlib.contextmanager
def _live_view(args: argparse.Namespace) -> Iterator[Any]:
    """The live view of ``--live [PORT]`` (None without it), closed with its figures printed."""
    if args.live is None:
        yield None
        return
    from lqd_hil.runtime.live import LiveOptions, LiveView

    view = LiveView(LiveOptions(host=args.live_host, port=args.live))
    print(f"live view: {view.url} (Foxglove app: Open connection, Foxglove WebSocket; "
          "layout docs/foxglove-layout.json)", flush=True)
    try:
        yield view
    finally:
        st = view.close()
        print("live view: published " + ", ".join(f"{v} {k}s" for k, v in st.published.items())
              + "; dropped " + (", ".join(f"{v} {k}s" for k, v in st.dropped.items() if v) or "none"))


def _add_live(p: argparse.ArgumentParser) -> None:
    p.add_argument("--live", nargs="?", type=_in(PORT, int), const=8765, default=None, metavar="PORT",
                   help="stream ticks, events and camera frames to the Foxglove app over WebSocket "
                   "(default port 8765; 0: a free port; needs the 'live' extra)")
    p.add_argument("--live-host", default="127.0.0.1", metavar="HOST",
                   help="address the live view listens on (0.0.0.0: reachable from the network)")
OUTPUTS = ("guided", "landing-target")
OUTPUT_HELP = ("override runtime.output: steer in GUIDED (guided), or feed ArduPilot's DOCK mode "
               "LANDING_TARGET (landing-target; needs PLND_ENABLED=1, PLND_TYPE=1, PLND_ORIENT=0)")


def cmd_demo(args: argparse.Namespace) -> int:
    from lqd_hil.runtime.session import EmulatorError, demo

    _setup_logging(args.verbose)
    over: dict[str, dict[str, Any]] = {"controller": {"kind": args.controller}}
    if args.output:
        over["runtime"] = {"output": args.output}
    cfg = _load(args, **over)
    sitl_args = ["--profile", args.profile, "--seed", str(args.seed),
                 f"--start-north={5.0 - args.true_range}"]
    if cfg.runtime.output == "landing-target":  # DOCK's target estimator, set up as at boot
        sitl_args += ["--param", "PLND_ENABLED=1", "--param", "PLND_TYPE=1"]
    if args.profile == "realism":
        sitl_args += ["--prearm-gyro-delay", "0.5"]  # the 30 s of arming refusals, scaled down
    if args.tuning:
        sitl_args += ["--tuning", args.tuning]
    print(f"demo: emulated rover ({args.profile} profile) {args.true_range:g} m from the pylon, "
          f"filter starts at {cfg.estimator.initial_range_m:g} m, controller "
          f"{args.controller.upper()}", flush=True)
    try:
        with _live_view(args) as live:
            outcome, log_path, pngs = demo(cfg, Path(args.out), sitl_args, live)
    except EmulatorError as exc:
        print(f"lqd-hil demo: {exc}", file=sys.stderr)
        return 1
    if pngs:
        print(f"flight log {log_path}; plots {', '.join(map(str, pngs))}")
    else:
        print(f"flight log {log_path}; no plots: they need matplotlib, pip install "
              f"'lqd-hil[research]' (in the repository '.[research]'), then lqd-hil plot {log_path}")
    print(outcome.summary())
    return outcome.exit_code


def cmd_run(args: argparse.Namespace) -> int:
    from lqd_hil.runtime.session import run_docking

    _setup_logging(not args.quiet)
    over: dict[str, dict[str, Any]] = {}
    if args.connect:
        over["link"] = {"url": args.connect}
    if args.camera or args.output:
        over["runtime"] = {k: v for k, v in (("camera", args.camera), ("output", args.output)) if v}
    if args.controller:
        over["controller"] = {"kind": args.controller}
    cfg = _load(args, **over)
    with _live_view(args) as live:
        outcome = run_docking(cfg, Path(args.log) if args.log else None, live=live)
    for w in outcome.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(outcome.summary())
    return outcome.exit_code


def cmd_doctor(args: argparse.Namespace) -> int:
    from lqd_hil.doctor import doctor
    from lqd_hil.link.connection import parse_url
    from lqd_hil.link.errors import LinkConfigError

    over: dict[str, dict[str, Any]] = {}
    if args.connect:
        try:
            parse_url(args.connect)
        except LinkConfigError as exc:
            raise StartupError("--connect", str(exc)) from None
        over["link"] = {"url": args.connect}
    if args.camera:
        over["runtime"] = {"camera": args.camera}
    return doctor(_load(args, **over), args.connect, args.timeout, print, args.config)


def detect(argv: list[str]) -> int:
    from lqd_hil.vision.detect_cli import detect_main

    return detect_main(argv)


def calibrate(argv: list[str]) -> int:
    from lqd_hil.vision.calibrate_cli import calibrate_main

    return calibrate_main(argv)


LOG_USAGE = "usage: lqd-hil log info LOG [--json]"


def log_tools(argv: list[str]) -> int:
    from lqd_hil.flightlog.info import info_main

    if argv[:1] in (["-h"], ["--help"]):
        print(LOG_USAGE)
        return 0
    if argv[:1] != ["info"]:
        print(LOG_USAGE, file=sys.stderr)
        return 2
    return info_main(argv[1:])


def replay(argv: list[str]) -> int:
    from lqd_hil.flightlog.replay import replay_main

    return replay_main(argv)


#: Commands with their own argument parser: ``lqd-hil NAME ARGS...`` hands ARGS over unparsed
#: (an argparse REMAINDER would refuse ``-h`` and any option before the first positional).
PASS_THROUGH: dict[str, Callable[[list[str]], int]] = {
    "calibrate": calibrate, "detect": detect, "log": log_tools, "replay": replay,
}


def cmd_plot(args: argparse.Namespace) -> int:
    from lqd_hil.flightlog.errors import FlightLogReadError
    from lqd_hil.flightlog.plots import EmulatorRecordError, plot_log

    try:
        record = json.loads(Path(args.sitl_record).read_text()) if args.sitl_record else None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        print(f"lqd-hil plot: --sitl-record {args.sitl_record}: cannot read an emulator record: "
              f"{exc}", file=sys.stderr)
        return 2
    out = ensure_folder("--out", Path(args.out))
    try:
        for p in plot_log(Path(args.log), out, record):
            print(f"wrote {p}")
    except (FlightLogReadError, OSError) as exc:
        print(f"lqd-hil plot: {exc}", file=sys.stderr)
        return 2
    except EmulatorRecordError as exc:
        print(f"lqd-hil plot: --sitl-record {args.sitl_record}: {exc}", file=sys.stderr)
        return 2
    return 0


#: Modules of the optional extras (pyproject.toml) that a command may import.
EXTRA_OF_MODULE = {"matplotlib": "research", "dask": "cluster", "distributed": "cluster"}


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
    s.add_argument("--runs", type=_in(COUNT, int), default=20)
    s.add_argument("--seed", type=_in(SEED, int), default=1)
    s.add_argument("--workers", type=_in(COUNT, int), default=None,
                   help="worker processes (default: all cores)")
    s.add_argument("--cluster", metavar="ADDRESS", default=None,
                   help="send the runs to this Dask distributed scheduler (e.g. tcp://host:8786)")
    s.add_argument("--results", metavar="FILE", default=None,
                   help="append each run to FILE as a JSON line as it finishes; the same command "
                   "again with the same FILE computes only the runs missing from it")
    s.add_argument("--horizon", type=_in(HORIZON_S), default=None,
                   help="cost horizon in s (default docking.max_duration_s)")
    s.add_argument("--pn", choices=("on", "off"), default=None, help="override controller.pn_feedforward")
    _add_estimator_flag(s)
    s.add_argument("--pylon-height-error", type=float, default=0.0, metavar="E",
                   help="with estimator.size_range: the configured pylon height is the true one "
                   "times (1 + E), e.g. 0.2 = 20 %% too high (simulation only)")
    s.add_argument("--realism", action="store_true",
                   help="the sensors of a real rover: travel 1.6 deg off the camera axis, gyro bias "
                   "-0.19 deg/s, frames 150 ms late at 12/s, ground speed 5.4 %% low (docs/estimation.md)")
    s.add_argument("--crab-deg", type=float, default=None,
                   help="direction of travel minus camera axis, deg (overrides --realism's)")
    s.add_argument("--gyro-bias-deg-s", type=float, default=None,
                   help="measured minus true yaw rate, deg/s (overrides --realism's)")
    s.add_argument("--truth-from-prior", action="store_true",
                   help="draw each run's truth (range, bearing, heading, speed, travel offset, gyro "
                   "bias) from the filter's prior instead of the scenario's start: a consistency "
                   "campaign for the NEES (docs/estimation.md)")
    s.add_argument("--json", action="store_true", help="print the figures as JSON")
    s.add_argument("--per-run", action="store_true", help="include every run's figures in the JSON")

    r = add("reproduce", cmd_reproduce, "Write the paper's figure panels (fig7, fig8: CE and LQD side by "
            "side) or its Table 2 (table2: LQD, CE, look-ahead and exhaustive search, Markdown + JSON).")
    r.add_argument("figure", choices=("fig7", "fig8", "table2"))
    r.add_argument("--out", default="out", help="output directory")
    r.add_argument("--seed", type=_in(SEED, int), default=1)
    r.add_argument("--log", metavar="DIR", help="also write each run as a flight log into DIR")
    r.add_argument("--runs", type=_in(COUNT, int), default=6,
                   help="table2: runs per controller (same seeds for all)")
    r.add_argument("--workers", type=_in(COUNT, int), default=None,
                   help="table2: worker processes (default: all cores)")
    r.add_argument("--cluster", metavar="ADDRESS", default=None,
                   help="table2: send the runs to this Dask distributed scheduler (e.g. tcp://host:8786)")
    r.add_argument("--scenario", choices=("fig8", "range-offset"), default="fig8", help="table2 scenario")
    r.add_argument("--horizon", type=_in(HORIZON_S), default=None,
                   help="table2: cost horizon in s (default docking.max_duration_s)")
    r.add_argument("--interval", type=_in(INTERVAL_S), default=0.5,
                   help="table2: look-ahead interval length in s (a whole number of control periods)")
    r.add_argument("--cache", metavar="DIR", default=None, help="table2: result cache (default OUT/cache)")
    r.add_argument("--no-cache", action="store_true", help="table2: compute every run afresh")

    b = add("bench", cmd_bench, "Median time per control step of LQD and CE, BLAS on one thread.")
    b.add_argument("--runs", type=_in(COUNT, int), default=5)
    b.add_argument("--seed", type=_in(SEED, int), default=1)
    b.add_argument("--json", action="store_true")
    b.add_argument("--paced", action="store_true",
                   help="run the timed runs in real time at controller.dt_s, sleeping between ticks "
                        "as the live loop does (each run takes its simulated duration)")
    _add_estimator_flag(b)

    d = add("demo", cmd_demo, "Dock the emulated rover on loopback; write the flight log and plots.")
    d.add_argument("--controller", choices=("lqd", "ce"), default="lqd")
    d.add_argument("--out", default="out/demo", help="output directory")
    d.add_argument("--seed", type=_in(SEED, int), default=1, help="emulator noise seed")
    d.add_argument("--true-range", type=_in(TRUE_RANGE_M), default=6.0,
                   help=f"true start range in m, {TRUE_RANGE_M} (the filter starts at "
                   "estimator.initial_range_m)")
    d.add_argument("--profile", choices=("realism", "ideal"), default="realism",
                   help="the emulated rover: 'realism' behaves as a real ArduPilot Rover SITL did "
                   "(travel off the camera axis, gyro bias, late and repeated frames, slow turn "
                   "and speed response), 'ideal' does what it is told (docs/sitl.md)")
    d.add_argument("--tuning", choices=("default", "tuned"), default=None,
                   help="emulated autopilot's steering/speed gains (default: the profile's, "
                   "ArduPilot's defaults)")
    d.add_argument("--output", choices=OUTPUTS, default=None, help=OUTPUT_HELP)
    d.add_argument("-v", "--verbose", action="store_true")
    _add_live(d)

    g = add("run", cmd_run, "Dock a rover: camera -> LQD -> MAVLink, until docked or a failsafe.")
    g.add_argument("--connect", metavar="URL", help="MAVLink URL (overrides link.url), e.g. "
                   "serial:/dev/ttyAMA0:921600, tcp:127.0.0.1:5760, udpin:0.0.0.0:14550")
    g.add_argument("--camera", metavar="SRC", help="camera index, MJPEG/RTSP URL, video file or "
                   "image folder (overrides runtime.camera)")
    g.add_argument("--controller", choices=("lqd", "ce"), default=None)
    g.add_argument("--output", choices=OUTPUTS, default=None, help=OUTPUT_HELP)
    g.add_argument("--log", metavar="FILE", help="flight log (.mcap; a .tlog is written beside it)")
    g.add_argument("-q", "--quiet", action="store_true")
    _add_live(g)

    dr = add("doctor", cmd_doctor, "Check the rover's set-up (camera, serial device, SCHED_FIFO, "
             "the autopilot's parameters) and print what to fix.")
    dr.add_argument("--connect", metavar="URL", help="MAVLink URL of the autopilot (overrides "
                    "link.url); without it the serial device and the autopilot are not checked")
    dr.add_argument("--camera", metavar="SRC", help="camera source (overrides runtime.camera)")
    dr.add_argument("--timeout", type=_in(Range(0.0, 120.0, lo_open=True)), default=10.0,
                    metavar="S", help="seconds to wait for the autopilot's heartbeat (default 10)")

    # Listed for `lqd-hil -h`; main() hands their arguments to their own parsers (PASS_THROUGH).
    for name, help_ in (
        ("calibrate", "Colour bounds and shape limits of a pylon from a few frames, as a [vision] "
         "section: lqd-hil calibrate (IMAGE... | --source SRC) [--out FILE] [--overlay DIR] "
         "[--config FILE] [--camera FILE]"),
        ("detect", "Segment the pylon in images: lqd-hil detect IMAGE... [--json] [--overlay DIR] "
         "[--config FILE] [--camera FILE]"),
        ("log", "Flight-log tools: lqd-hil log info LOG [--json]"),
        ("replay", "Replay a flight log through the estimator and controller: "
         "lqd-hil replay LOG [--config FILE] [--json] [--plot FILE] [--frames]"),
    ):
        sub.add_parser(name, help=help_, description=help_, add_help=False)

    pl = sub.add_parser("plot", help="Plot a flight log (trajectory, range, Tr P, commands, timing).")
    pl.set_defaults(func=cmd_plot)
    pl.add_argument("log")
    pl.add_argument("--out", required=True, help="output directory")
    pl.add_argument("--sitl-record", help="emulator record JSON for the true track")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv and argv[0] in PASS_THROUGH:
            try:
                return PASS_THROUGH[argv[0]](argv[1:])
            except SystemExit as exc:  # their parsers' -h (0) and usage errors (2)
                return exc.code if isinstance(exc.code, int) else 0 if exc.code is None else 2
        args = build_parser().parse_args(argv)
        return int(args.func(args))
    except StartupError as exc:
        print(f"lqd-hil: cannot start: {exc}", file=sys.stderr)
        return 2
    except ConfigError as exc:
        print(f"lqd-hil: config error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("lqd-hil: interrupted", file=sys.stderr)
        return 130
    except ModuleNotFoundError as exc:
        extra = EXTRA_OF_MODULE.get((exc.name or "").partition(".")[0])
        if extra is None:
            raise
        print(f"lqd-hil: this command needs {exc.name}, which a rover install leaves out: "
              f"pip install 'lqd-hil[{extra}]' (or, in the repository, pip install '.[{extra}]')",
              file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
