"""Log replay: the recorded measurements and telemetry fed through the estimator and controller.

With the recorded config the commands reproduce bit for bit (the docking core is pure and the log
keeps every input it consumed: tick time, z (with the size-based range when that option was on),
the measured yaw rate, the filter's start). With
another config, replay shows what the controller would have commanded on the same measurements:
an open-loop counterfactual (the vehicle would have moved differently, so later measurements would
differ too); the side-by-side figures say how far the commands, the eq. 14 cost and the
uncertainty move.

``lqd-hil replay LOG [--config FILE] [--json] [--plot FILE] [--frames] [--truth FILE] [--frame-latency S]``
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lqd_hil.config import Config, ConfigError, from_dict, load_config
from lqd_hil.flightlog import legacy
from lqd_hil.flightlog.convert import aux_record
from lqd_hil.flightlog.reader import FlightLog, FlightLogReadError
from lqd_hil.flightlog.record import TickRecord
from lqd_hil.flightlog.truth import REPORT_TIMES_S, Track, TruthError, range_errors
from lqd_hil.model import wrap_angles
from lqd_hil.observation import Observation
from lqd_hil.tick import DockingCore


class ReplayError(ValueError):
    """The log lacks what replay needs (its config, the filter's start, contiguous ticks)."""


@dataclass(frozen=True, slots=True)
class ReplayResult:
    """Recorded and replayed commands per tick, and the figures that compare them."""

    t_s: np.ndarray
    u_recorded: np.ndarray  # (N, 2)
    u_replayed: np.ndarray  # (N, 2)
    phase_recorded: list[str]
    phase_replayed: list[str]
    trace_p_recorded: np.ndarray
    trace_p_replayed: np.ndarray
    cost_eq14_recorded: float
    cost_eq14_replayed: float
    same_config: bool
    t_wall_s: np.ndarray
    x_recorded: np.ndarray  # (N, 4)
    x_replayed: np.ndarray  # (N, 4)
    sigma_rho_replayed: np.ndarray
    aux_replayed: list[dict[str, float | None] | None]
    t_start_s: float

    @property
    def max_abs_diff(self) -> float:
        """Largest |recorded - replayed| over both command components (0.0 when bit-exact)."""
        if self.t_s.size == 0:
            return 0.0
        return float(np.max(np.abs(self.u_recorded - self.u_replayed)))

    @property
    def bit_exact(self) -> bool:
        return bool(np.array_equal(self.u_recorded.view(np.uint64), self.u_replayed.view(np.uint64)))

    @property
    def phases_identical(self) -> bool:
        return self.phase_recorded == self.phase_replayed

    def summary(self) -> dict[str, Any]:
        return {
            "ticks": int(self.t_s.size),
            "same_config": self.same_config,
            "max_abs_diff_u": self.max_abs_diff,
            "bit_exact": self.bit_exact,
            "phases_identical": self.phases_identical,
            "final_phase_recorded": self.phase_recorded[-1] if self.phase_recorded else None,
            "final_phase_replayed": self.phase_replayed[-1] if self.phase_replayed else None,
            "cost_eq14_recorded": self.cost_eq14_recorded,
            "cost_eq14_replayed": self.cost_eq14_replayed,
            "cost_formula": "sum_k (x_hat^T Q_c x_hat + u^T R_c u + tr(Q_c P)) dt over the logged ticks",
            "trace_p_final_recorded": float(self.trace_p_recorded[-1]) if self.t_s.size else None,
            "trace_p_final_replayed": float(self.trace_p_replayed[-1]) if self.t_s.size else None,
        }


def _start(log: FlightLog) -> tuple[float, np.ndarray]:
    for ev in log.events:
        if ev.reason == "acquired" and ev.detail and "x0" in ev.detail:
            return float(ev.t_s), np.asarray(ev.detail["x0"], dtype=float)
    raise ReplayError("the log has no 'acquired' event with the filter's start (x0)")


def _eq14(cfg: Config, x: np.ndarray, u: np.ndarray, tr_qp: np.ndarray, dt: np.ndarray) -> float:
    qc = np.asarray(cfg.controller.state_weight)
    rc = np.asarray(cfg.controller.control_weight)
    xd = x.copy()
    psi_f = cfg.controller.final_heading_rad
    xd[:, 1:3] = wrap_angles(xd[:, 1:3] - psi_f)
    return float(np.sum(((xd * xd) @ qc + (u * u) @ rc + tr_qp) * dt))


def tick_observations(log: FlightLog, cfg: Config, ticks: list[TickRecord],
                      frame_latency_s: float | None = None) -> list[Observation]:
    """The observation of every tick: recorded verbatim (schema 2), or rebuilt from an older
    log's measurements, telemetry and raw MAVLink (:mod:`lqd_hil.flightlog.legacy`, frame
    exposure = capture time minus ``frame_latency_s``, default 0)."""
    if all(r.obs is not None for r in ticks):
        return [Observation.from_dict(r.obs) for r in ticks if r.obs is not None]
    alpha = _dock_axis(log)
    return legacy.observations(log, cfg, ticks, alpha, frame_latency_s or 0.0)


def _dock_axis(log: FlightLog) -> float:
    for ev in log.events:
        if ev.reason == "acquired" and ev.detail and "dock_axis_ned_rad" in ev.detail:
            return float(ev.detail["dock_axis_ned_rad"])
    raise ReplayError("the log has no 'acquired' event with the dock axis")


def replay(log: FlightLog, cfg: Config | None = None, frame_latency_s: float | None = None) -> ReplayResult:
    """Replay ``log`` with ``cfg`` (default: the recorded config). Every tick's observation goes
    through the docking core, which applies the config's runtime and estimator options to it (so
    another ``runtime.use_measured_*`` or estimator setting is a real counterfactual). A log
    written before observations were recorded is replayed on observations rebuilt from it, with
    frame exposure ``frame_latency_s`` before capture (default 0: as that runtime used them)."""
    if log.config is None:
        raise ReplayError("the log's config record is missing (damaged log?)")
    try:
        recorded_cfg = from_dict(log.config)
    except ConfigError as exc:
        raise ReplayError(f"the recorded config does not load: {exc}") from None
    use = cfg or recorded_cfg
    ticks: list[TickRecord] = [t for t in log.ticks if t.phase not in ("WAIT_LINK", "WAIT_TARGET")]
    if getattr(log, "missing_seqs", None):
        raise ReplayError(f"ticks missing from the log (seq {list(log.missing_seqs)[:5]}...): "
                          "replay cannot be exact across a gap")
    t0, x0 = _start(log)
    core = DockingCore(use, x0, t0)
    obs_list = tick_observations(log, use, ticks, frame_latency_s)
    u_rep, ph_rep, tp_rep, x_rep, trqp_rep, sd_rep, aux_rep = [], [], [], [], [], [], []
    qc = np.asarray(use.controller.state_weight)
    for obs in obs_list:
        res = core.tick(obs)
        u_rep.append(res.u.copy())
        ph_rep.append(str(res.phase))
        tp_rep.append(res.estimate.trace_p)
        x_rep.append(res.estimate.x.copy())
        trqp_rep.append(float(qc @ np.diag(res.estimate.P)))
        sd_rep.append(float(res.estimate.S[0, 0]))
        aux_rep.append(aux_record(res.estimate, core.estimator.aux))
    t = np.array([r.t_s for r in ticks])
    dt = np.diff(t, append=t[-1] + use.controller.dt_s) if t.size else t
    u_rec = np.array([r.u for r in ticks], dtype=float).reshape(-1, 2)
    x_rec = np.array([r.x_hat for r in ticks], dtype=float).reshape(-1, 4)
    from lqd_hil.estimation.estimate import sqrt_from_lam

    trqp_rec = np.array([float(qc @ (sqrt_from_lam(np.asarray(r.lam)) ** 2).sum(axis=1)) for r in ticks])
    u_r = np.array(u_rep, dtype=float).reshape(-1, 2)
    return ReplayResult(
        t_s=t,
        u_recorded=u_rec,
        u_replayed=u_r,
        phase_recorded=[r.phase for r in ticks],
        phase_replayed=ph_rep,
        trace_p_recorded=np.array([r.trace_p for r in ticks]),
        trace_p_replayed=np.array(tp_rep),
        cost_eq14_recorded=_eq14(use, x_rec, u_rec, trqp_rec, dt) if t.size else 0.0,
        cost_eq14_replayed=_eq14(use, np.array(x_rep).reshape(-1, 4), u_r, np.array(trqp_rep), dt)
        if t.size else 0.0,
        same_config=cfg is None or cfg == recorded_cfg,
        t_wall_s=np.array([r.t_wall_s for r in ticks]),
        x_recorded=x_rec,
        x_replayed=np.array(x_rep, dtype=float).reshape(-1, 4),
        sigma_rho_replayed=np.array(sd_rep),
        aux_replayed=aux_rep,
        t_start_s=t0,
    )


def replay_frames(log: FlightLog, cfg: Config) -> dict[str, Any]:
    """Recorded camera frames through the segmentation; bearing differences to the recorded
    detections of the same frame ids (frames are JPEG-recompressed in the log: not bit-exact)."""
    from lqd_hil.vision.camera_model import CameraModel, load_camera_yaml
    from lqd_hil.vision.segmentation import PylonDetector

    camera = load_camera_yaml(cfg.vision.camera_file) if cfg.vision.camera_file else CameraModel.default()
    det = PylonDetector(cfg.vision, camera)
    recorded = {t.frame_id: t.detection for t in log.ticks if t.frame_id is not None and t.detection}
    diffs, n, agree = [], 0, 0
    import cv2

    for fr in log.frames():
        n += 1
        image = cv2.imdecode(np.frombuffer(fr.data, np.uint8), cv2.IMREAD_COLOR)
        if image is None:
            continue
        d = det.detect(image)
        rec = recorded.get(fr.frame_id)
        if rec is None:
            continue
        agree += int(bool(rec["detected"]) == d.detected)
        if d.detected and rec["detected"] and rec["bearing_rad"] is not None:
            diffs.append(abs(d.bearing_rad - rec["bearing_rad"]))
    return {
        "frames": n,
        "compared": len(diffs),
        "detected_agree": agree,
        "bearing_diff_deg_median": math.degrees(float(np.median(diffs))) if diffs else None,
        "bearing_diff_deg_max": math.degrees(float(np.max(diffs))) if diffs else None,
    }


def _truth_report(result: ReplayResult, track: Track) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, x in (("recorded", result.x_recorded), ("replayed", result.x_replayed)):
        e = range_errors(result.t_s, result.t_wall_s, x[:, 0], track, result.t_start_s)
        for tt in REPORT_TIMES_S:
            out[f"range_error_{name}_at_{tt:g}s_m"] = e["error_at_s"][f"{tt:g}"]
        out[f"range_error_{name}_rms_m"] = e["rms_m"]
        out[f"range_error_{name}_final_m"] = e["final_m"]
        if name == "replayed":
            out["true_range_final_m"] = e["final_true_range_m"]
    aux = [a for a in result.aux_replayed if a is not None]
    if aux:
        last = aux[-1]
        if last["travel_offset_rad"] is not None:
            out["travel_offset_final_deg"] = math.degrees(last["travel_offset_rad"])
        if last["gyro_bias_rad_s"] is not None:
            out["gyro_bias_final_deg_s"] = math.degrees(last["gyro_bias_rad_s"])
    return out


def plot_replay(result: ReplayResult, out: Path, track: Track | None = None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = 3 if track is None else 5
    fig, axes = plt.subplots(n, 1, figsize=(9, 8 if track is None else 12), sharex=True)
    if track is not None:
        t = result.t_s
        truth = track.range_at(result.t_wall_s)
        rho = result.x_replayed[:, 0]
        sd = result.sigma_rho_replayed
        axes[3].plot(t, truth, "k-", label="true")
        axes[3].plot(t, result.x_recorded[:, 0], "b-", label="recorded estimate")
        axes[3].plot(t, rho, "r--", label="replayed estimate")
        axes[3].fill_between(t, rho - sd, rho + sd, color="r", alpha=0.15, label="replayed 1σ")
        axes[3].set_ylabel("range (m)")
        axes[3].legend(fontsize=8)
        axes[4].plot(t, result.x_recorded[:, 0] - truth, "b-", label="recorded")
        axes[4].plot(t, rho - truth, "r--", label="replayed")
        axes[4].axhline(0.0, color="k", lw=0.5)
        axes[4].set_ylabel("range error (m)")
        axes[4].legend(fontsize=8)
    t = result.t_s
    axes[0].plot(t, np.degrees(result.u_recorded[:, 0]), "b-", label="recorded")
    axes[0].plot(t, np.degrees(result.u_replayed[:, 0]), "r--", label="replayed")
    axes[0].set_ylabel("δ (deg)")
    axes[0].legend(fontsize=8)
    axes[1].plot(t, result.u_recorded[:, 1], "b-")
    axes[1].plot(t, result.u_replayed[:, 1], "r--")
    axes[1].set_ylabel("V_c (m/s)")
    axes[2].semilogy(t, result.trace_p_recorded, "b-")
    axes[2].semilogy(t, result.trace_p_replayed, "r--")
    axes[2].set_ylabel("Tr P")
    axes[-1].set_xlabel("t (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"replay: max |Δu| = {result.max_abs_diff:.3g}"
                 + (" (recorded config)" if result.same_config else " (other config)"))
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def replay_main(argv: Sequence[str] | None = None) -> int:
    """``lqd-hil replay``: 0 when the replay ran (and, with the recorded config, was bit-exact),
    1 when a recorded-config replay differs, 2 for an unreadable log or config."""
    p = argparse.ArgumentParser(prog="lqd-hil replay", description=__doc__.split("\n\n")[0])
    p.add_argument("log")
    p.add_argument("--config", help="replay with this config instead of the recorded one")
    p.add_argument("--json", action="store_true")
    p.add_argument("--plot", metavar="FILE", help="recorded vs replayed commands and Tr P (PNG)")
    p.add_argument("--frames", action="store_true", help="also replay recorded frames through "
                   "the segmentation")
    p.add_argument("--truth", metavar="FILE", help="true track (JSON, docs/flightlog.md): print and "
                   "plot the range estimate's error over time, recorded and replayed")
    p.add_argument("--frame-latency", type=float, default=None, metavar="S",
                   help="for a log older than recorded observations: frame exposure this long "
                   "before its capture time (default 0, as that runtime assumed)")
    args = p.parse_args(argv)
    try:
        if args.frame_latency is not None and not (0.0 <= args.frame_latency <= 1.0):
            raise ReplayError(f"--frame-latency must be in 0..1 s, got {args.frame_latency}")
        log = FlightLog.open(args.log)
        cfg = load_config(args.config) if args.config else None
        track = Track.load(args.truth) if args.truth else None
        result = replay(log, cfg, args.frame_latency)
        report = result.summary()
        if track is not None:
            report.update(_truth_report(result, track))
        if args.frames:
            report["frames"] = replay_frames(log, cfg or from_dict(log.config or {}))
    except (FlightLogReadError, ReplayError, ConfigError, OSError, TruthError) as exc:
        print(f"lqd-hil replay: {exc}", file=sys.stderr)
        return 2
    if args.plot:
        try:
            report["plot"] = str(plot_replay(result, Path(args.plot), track))
        except OSError as exc:
            print(f"lqd-hil replay: --plot {args.plot}: {exc.strerror or exc}", file=sys.stderr)
            return 2
    if args.json:
        json.dump(report, sys.stdout, indent=2)
        print()
    else:
        for k, v in report.items():
            print(f"{k:26} {v}")
    if result.same_config and not result.bit_exact:
        return 1
    return 0
