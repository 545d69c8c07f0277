"""Monte Carlo over seeds (local worker processes or a Dask cluster), and the aggregate figures of
a campaign.

Run ``i`` of a campaign with seed ``S`` uses the generator ``default_rng([S, i])`` whatever the number
of workers, so results do not depend on how runs are spread. Each worker pins BLAS to one thread
(the matrices are 14 x 14: threads only cost).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from lqd_hil.config import Config
from lqd_hil.estimation.consistency import mean_band
from lqd_hil.sim.closed_loop import NEES_TIMES_S, TRACE_TIMES_S, RunResult, Scenario

_BLAS_PINNED = [False]


def pin_blas_threads() -> None:
    """Limit BLAS/OpenMP to one thread in this process (call before heavy numpy work); only the
    first call in a process does the work (threadpoolctl scans the loaded libraries each time)."""
    if _BLAS_PINNED[0]:
        return
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1)
    _BLAS_PINNED[0] = True


class Progress:
    """A one-line progress bar on stderr (silent when stderr is not a terminal): runs done, the
    rate of the runs computed since the start (runs already done, e.g. read back from a results
    file, are not counted in it) and the time left at that rate."""

    def __init__(self, total: int, label: str, enabled: bool | None = None) -> None:
        self.total = total
        self.label = label
        self.done = 0
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self._t0 = time.perf_counter()
        self._found = 0

    def update(self, n: int = 1, computed: bool = True) -> None:
        """``n`` more runs done; ``computed=False``: found done (not counted in the rate)."""
        if not computed:
            self._found += n
        self.done += n
        if self.enabled:
            width = 30
            filled = int(width * self.done / max(self.total, 1))
            bar = "#" * filled + "." * (width - filled)
            fresh = self.done - self._found
            elapsed = time.perf_counter() - self._t0
            rate = ""
            if fresh > 0 and elapsed > 0.0:
                per_s = fresh / elapsed
                rate = f"  {per_s:.2f} runs/s, {(self.total - self.done) / per_s:.0f} s left"
            end = "\n" if self.done >= self.total else ""
            print(f"\r{self.label} [{bar}] {self.done}/{self.total}{rate}", end=end, file=sys.stderr,
                  flush=True)


def run_many(
    cfg: Config,
    scenario: Scenario,
    runs: int,
    seed: int,
    workers: int | None = None,
    horizon_s: float | None = None,
    progress: bool | None = None,
    cluster: str | None = None,
    results: Path | None = None,
) -> list[RunResult]:
    """``runs`` seeded runs of ``cfg.controller.kind``, in run order, on ``workers`` local processes
    (default: all cores) or on the Dask scheduler at ``cluster``, through the campaign executor of
    :mod:`lqd_hil.sim.campaign`. With ``results`` every run is appended to that JSON-lines file as
    it finishes, and the runs already in it are read back instead of computed
    (:class:`~lqd_hil.sim.campaign.ResultLog`); a file that cannot be opened or holds runs of
    another campaign raises :class:`~lqd_hil.sim.campaign.ResultsFileError`."""
    from lqd_hil.sim import campaign

    kind = cfg.controller.kind
    jobs = campaign.make_jobs([campaign.ControllerSpec(kind, kind)], cfg, scenario, runs, seed, horizon_s)
    log = None
    if results is not None:
        try:
            log = campaign.ResultLog(results)
        except OSError as exc:
            raise campaign.ResultsFileError(f"{results}: {exc.strerror or exc}") from None
        version = campaign.code_version(kind)
        foreign = log.keys() - {campaign.job_key(j, version) for j in jobs}
        if foreign:
            log.close()
            raise campaign.ResultsFileError(
                f"{results} holds {len(foreign)} runs of another campaign (other options, config, "
                "seed or code version): give a new file")
        if log.keys():
            print(f"resuming {results}: {len(log.keys())} of {runs} runs already done", file=sys.stderr)
    try:
        records = campaign.execute(jobs, workers, cluster, log, progress, label=f"{kind}/{scenario.name}")
    finally:
        if log is not None:
            log.close()
    return [RunResult.from_record(r) for r in records]


def _mean_sd(values: list[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    return {"mean": float(a.mean()), "sd": float(a.std(ddof=1)) if a.size > 1 else 0.0,
            "median": float(np.median(a))}


def _band_entry(mean: float | None, dof: int, count: int) -> dict[str, Any]:
    if count == 0 or mean is None:
        return {"mean": None, "band": None, "inside": None}
    lo, hi = mean_band(dof, count)
    return {"mean": mean, "band": [lo, hi], "inside": lo <= mean <= hi}


def consistency(results: list[RunResult]) -> dict[str, Any]:
    """NEES and NIS of a campaign with their 95 % chi-square bands (docs/estimation.md,
    "Consistency"): at each of ``NEES_TIMES_S`` the mean NEES over the runs that had a value, the
    band of that mean, and the fraction of those runs inside the per-run band; the camera row's
    NIS pooled over every camera update of the runs whose filter did not fail."""
    failed = sum(r.filter_failed for r in results)
    per_run_lo, per_run_hi = mean_band(4, 1)
    at: dict[str, Any] = {}
    for j, t in enumerate(NEES_TIMES_S):
        values = [r.nees_at[j] for r in results if not r.filter_failed and r.nees_at[j] is not None]
        a = np.asarray(values, dtype=float)
        entry = _band_entry(float(a.mean()) if a.size else None, 4, int(a.size))
        entry["runs"] = int(a.size)
        entry["ended_before"] = len(results) - failed - int(a.size)
        entry["runs_in_band"] = (float(np.mean((a >= per_run_lo) & (a <= per_run_hi)))
                                 if a.size else None)
        at[f"{t:g}"] = entry
    updates = sum(r.camera_updates for r in results)
    nis_mean = sum(r.camera_nis_sum for r in results) / updates if updates else None
    return {
        "nees": {"dof": 4, "level": 0.95, "per_run_band": [per_run_lo, per_run_hi],
                 "filter_failed": failed, "at_s": at},
        "nis_camera": {**_band_entry(nis_mean, 1, updates), "updates": updates, "level": 0.95},
    }


def aggregate(results: list[RunResult], cfg: Config, horizon_s: float | None = None) -> dict[str, Any]:
    """Campaign figures; every cost is given with its formula, dt and horizon."""
    horizon = cfg.docking.max_duration_s if horizon_s is None else horizon_s
    n = len(results)
    tp = np.array([r.trace_p_at for r in results])
    return {
        "controller": results[0].controller,
        "scenario": results[0].scenario,
        "runs": n,
        "seed": results[0].seed,
        "docked_rate": sum(r.docked for r in results) / n,
        "collision_rate": sum(r.collision for r in results) / n,
        "cost_true": {
            **_mean_sd([r.cost_true for r in results]),
            "formula": "sum_k (x_k^T Q_c x_k + u_k^T R_c u_k) dt, true state, rest of horizon at final state",
        },
        "cost_eq14": {
            **_mean_sd([r.cost_eq14 for r in results]),
            "formula": "sum_k (x_hat_k^T Q_c x_hat_k + u_k^T R_c u_k + tr(Q_c P_k)) dt (eq. 14)",
        },
        "dt_s": cfg.controller.dt_s,
        "horizon_s": horizon,
        "final_position_error_m": {"median": float(np.median([r.final_position_error_m for r in results]))},
        "in_front_rate": float(np.mean([r.docked and abs(r.final_pylon_bearing_deg) <= 30.0
                                        for r in results])),
        "final_heading_error_deg": {
            "median": float(np.median([r.final_heading_error_deg for r in results])),
            "mean": float(np.mean([r.final_heading_error_deg for r in results])),
        },
        "trace_p_mean_at_s": {
            f"{t:g}": float(v) for t, v in zip(TRACE_TIMES_S, tp.mean(axis=0), strict=True)
        },
        "range_estimate_error_m_at_s": {
            f"{t:g}": math.sqrt(float(v)) for t, v in zip(
                TRACE_TIMES_S, (np.array([r.range_error_at for r in results]) ** 2).mean(axis=0),
                strict=True)
        },
        "size_range_used": sum(r.size_range_used for r in results),
        "size_range_gated": sum(r.size_range_gated for r in results),
        "camera_gated": sum(r.camera_gated for r in results),
        "max_lateral_offset_m": {"median": float(np.median([r.max_lateral_offset_m for r in results]))},
        "final_range_estimate_error_m": {
            "rms": math.sqrt(float(np.mean([r.final_range_estimate_error_m**2 for r in results])))
        },
        "solver_fallbacks": sum(r.solver_fallbacks for r in results),
        "runs_aborted": sum(r.phase == "ABORTED" for r in results),
        "rejected_measurements": sum(r.rejected_measurements for r in results),
        "median_step_ms": float(np.median([r.median_step_ms for r in results])),
        **consistency(results),
        "per_run": [dataclasses.asdict(r) for r in results],
    }
