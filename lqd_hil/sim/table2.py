"""The paper's Table 2 measured side by side: LQD, CE, look-ahead and exhaustive search.

Every controller flies the same scenario with the same seeds (run i of seed S draws its truth and
noise from ``default_rng([S, i])``), through the same :func:`~lqd_hil.sim.closed_loop.run_once`
(truth, sensors, square-root EKF, supervisor) - only the controller differs. Per run the controller's
compute is measured as the CPU time of its ``step`` calls on the calling thread
(``time.thread_time``), so LQD's time, against which the table normalises, comes from the same
campaign and is not inflated by other processes on a shared machine.

Runs go to local worker processes (default) or to an existing Dask distributed scheduler
(``cluster=ADDRESS``); each run's result is cached on disk by (controller, parameters, config,
scenario, seed, run index, horizon, code version), where the code version hashes the source of the
modules that run depends on (a change to a search controller recomputes that controller only).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lqd_hil.config import Config, from_dict, to_dict
from lqd_hil.control.controllers import Controller, ControlOutput, make_controller
from lqd_hil.estimation.estimate import Estimate
from lqd_hil.search.exhaustive import ExhaustiveParams, ExhaustiveSearchController
from lqd_hil.search.lookahead import LookAheadController, LookAheadParams
from lqd_hil.sim.closed_loop import Scenario, run_once
from lqd_hil.sim.montecarlo import Progress, pin_blas_threads

_PKG = Path(__file__).resolve().parents[1]

#: Source files every run depends on (relative to the lqd_hil package).
_COMMON_SOURCES = ("config.py", "model.py", "docking.py", "tick.py", "estimation", "sim/closed_loop.py",
                   "sim/world.py", "sim/table2.py", "control/controllers.py")
_KIND_SOURCES = {
    "lqd": ("control",),
    "ce": ("control",),
    "lookahead": ("search/predict.py", "search/optimize.py", "search/output.py", "search/lookahead.py"),
    "exhaustive": ("search/predict.py", "search/optimize.py", "search/output.py", "search/exhaustive.py"),
}

#: Paper's Table 2 (cost J, run time relative to LQD), for the side-by-side column.
PAPER = {
    "LQD": (3837.9, 1.00),
    "Look-ahead p=1": (5205.2, 0.77),
    "Look-ahead p=5": (4851.0, 1.78),
    "Look-ahead p=20": (3958.5, 9.41),
    "Exhaustive (0.5, 4)": (3822.8, 394.58),
    "Exhaustive (0.7, 5)": (3797.1, 4136.39),
}


@dataclass(frozen=True, slots=True)
class ControllerSpec:
    """One row of the table: a label, a kind (lqd, ce, lookahead, exhaustive) and its parameters
    (the fields of :class:`LookAheadParams` / :class:`ExhaustiveParams`)."""

    label: str
    kind: str
    params: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.kind not in _KIND_SOURCES:
            raise ValueError(f"unknown controller kind {self.kind!r} (known: {', '.join(_KIND_SOURCES)})")

    def build(self, cfg: Config) -> Controller:
        if self.kind in ("lqd", "ce"):
            return make_controller(cfg.replace(controller={"kind": self.kind}))
        if self.kind == "lookahead":
            return LookAheadController(cfg, LookAheadParams(**self.params))
        return ExhaustiveSearchController(cfg, self._exhaustive())

    def _exhaustive(self) -> ExhaustiveParams:
        p: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in self.params.items()}
        return ExhaustiveParams(**p)

    def describe(self) -> str:
        if self.kind == "lookahead":
            p = LookAheadParams(**self.params)
            return f"p = {p.steps} intervals of {p.interval_s:g} s (horizon {p.steps * p.interval_s:g} s)"
        if self.kind == "exhaustive":
            e = self._exhaustive()
            return (f"t_sec = {e.section_s:g} s, n_sec = {e.sections}; grid delta {list(e.delta_grid)} x "
                    f"delta_max, V_c {list(e.speed_grid)} x V_s; {e.levels} refinement levels; then PN")
        return "eqs. 31-33, CARE each tick" if self.kind == "lqd" else "LQR on x_hat (certainty equivalence)"


def default_specs(interval_s: float = 0.5) -> list[ControllerSpec]:
    """The table's rows: LQD, CE, look-ahead p = 1, 5, 20, exhaustive (0.5, 4) and (0.7, 5)."""
    return [
        ControllerSpec("LQD", "lqd"),
        ControllerSpec("CE (LQG)", "ce"),
        *(ControllerSpec(f"Look-ahead p={p}", "lookahead", {"steps": p, "interval_s": interval_s})
          for p in (1, 5, 20)),
        ControllerSpec("Exhaustive (0.5, 4)", "exhaustive", {"section_s": 0.5, "sections": 4}),
        ControllerSpec("Exhaustive (0.7, 5)", "exhaustive", {"section_s": 0.7, "sections": 5}),
    ]


class _Timed:
    """A controller whose ``step`` calls are timed in thread CPU seconds."""

    def __init__(self, inner: Controller) -> None:
        self.inner = inner
        self.cpu_s = 0.0
        self.steps = 0

    def reset(self) -> None:
        self.inner.reset()
        self.cpu_s = 0.0
        self.steps = 0

    def step(self, estimate: Estimate, frozen: bool = False) -> ControlOutput:
        t0 = time.thread_time()
        out = self.inner.step(estimate, frozen)
        self.cpu_s += time.thread_time() - t0
        self.steps += 1
        return out


@dataclass(frozen=True, slots=True)
class Job:
    """One run: controller, config (as a dict), scenario, seed, run index, cost horizon (s)."""

    spec: ControllerSpec
    config: dict[str, dict[str, Any]]
    scenario: str
    seed: int
    index: int
    horizon_s: float | None


def code_version(kind: str) -> str:
    """Hash of the source files a run of this controller kind depends on."""
    h = hashlib.sha256()
    for rel in (*_COMMON_SOURCES, *_KIND_SOURCES[kind]):
        path = _PKG / rel
        files = sorted(path.rglob("*.py")) if path.is_dir() else [path]
        for f in files:
            h.update(str(f.relative_to(_PKG)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def job_key(job: Job, version: str | None = None) -> str:
    """Cache key of a run: its spec, config, scenario, seed, index, horizon and code version."""
    payload = {
        "spec": dataclasses.asdict(job.spec), "config": job.config, "scenario": job.scenario,
        "seed": job.seed, "index": job.index, "horizon_s": job.horizon_s,
        "code": version if version is not None else code_version(job.spec.kind),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def run_job(job: Job) -> dict[str, Any]:
    """Run one job (in a worker process or on a Dask worker); a JSON-ready record."""
    pin_blas_threads()
    cfg = from_dict(job.config)
    timed = _Timed(job.spec.build(cfg))
    t0 = time.perf_counter()
    res, _ = run_once(cfg, Scenario.named(job.scenario), job.seed, job.index, job.horizon_s,
                      controller=timed, label=job.spec.label)
    rec = dataclasses.asdict(res)
    rec["controller_cpu_s"] = timed.cpu_s
    rec["controller_steps"] = timed.steps
    rec["wall_s"] = time.perf_counter() - t0
    out: dict[str, Any] = json.loads(json.dumps(rec))  # JSON-shaped (lists, not tuples): as cached
    return out


class ResultCache:
    """One JSON file per run under ``root``, named by :func:`job_key`."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.hits = 0
        self.misses = 0

    def _path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.json"

    def get(self, key: str) -> dict[str, Any] | None:
        p = self._path(key)
        try:
            rec: dict[str, Any] = json.loads(p.read_text())
        except (OSError, ValueError):
            self.misses += 1
            return None
        self.hits += 1
        return rec

    def put(self, key: str, record: dict[str, Any]) -> None:
        p = self._path(key)
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(json.dumps(record))
        tmp.replace(p)


def _expected_cost(job: Job) -> float:
    """Rough relative cost of a run, to start the expensive ones first."""
    if job.spec.kind == "exhaustive":
        return 100.0 * 6.0 ** job.spec.params.get("sections", 5)
    if job.spec.kind == "lookahead":
        return 50.0 * job.spec.params.get("steps", 5)
    return 1.0


def _run_local(jobs: list[Job], workers: int, done: Callable[[int, dict[str, Any]], None]) -> None:
    order = sorted(range(len(jobs)), key=lambda i: -_expected_cost(jobs[i]))
    if workers == 1:
        for i in order:
            done(i, run_job(jobs[i]))
        return
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futs: dict[Future[dict[str, Any]], int] = {pool.submit(run_job, jobs[i]): i for i in order}
        pending = set(futs)
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                done(futs[f], f.result())


def _run_cluster(jobs: list[Job], address: str, done: Callable[[int, dict[str, Any]], None]) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise RuntimeError("--cluster needs Dask distributed: pip install 'lqd-hil[cluster]'") from exc
    order = sorted(range(len(jobs)), key=lambda i: -_expected_cost(jobs[i]))
    with Client(address, timeout="30s") as client:
        futs = client.map(run_job, [jobs[i] for i in order], pure=False)
        index = {f.key: i for f, i in zip(futs, order, strict=True)}
        for f in as_completed(futs):
            done(index[f.key], f.result())


def execute(
    jobs: Sequence[Job],
    workers: int | None = None,
    cluster: str | None = None,
    cache: ResultCache | None = None,
    progress: bool | None = None,
) -> list[dict[str, Any]]:
    """Run the jobs (cached ones are read back), results in job order; a record's ``cached`` says
    whether it came from the cache."""
    jobs = list(jobs)
    versions = {k: code_version(k) for k in {j.spec.kind for j in jobs}}
    keys = [job_key(j, versions[j.spec.kind]) for j in jobs]
    out: list[dict[str, Any] | None] = [None] * len(jobs)
    todo: list[int] = []
    for i, key in enumerate(keys):
        rec = cache.get(key) if cache is not None else None
        if rec is not None:
            out[i] = {**rec, "cached": True}
        else:
            todo.append(i)
    bar = Progress(len(jobs), "table2", progress)
    bar.update(len(jobs) - len(todo))

    def done(k: int, rec: dict[str, Any]) -> None:
        i = todo[k]
        if cache is not None:
            cache.put(keys[i], rec)
        out[i] = {**rec, "cached": False}
        bar.update()

    sub = [jobs[i] for i in todo]
    if sub:
        if cluster:
            _run_cluster(sub, cluster, done)
        else:
            _run_local(sub, workers or os.cpu_count() or 1, done)
    return [r for r in out if r is not None]


def make_jobs(specs: Iterable[ControllerSpec], cfg: Config, scenario: str, runs: int, seed: int,
              horizon_s: float | None = None) -> list[Job]:
    """Every spec on runs 0..runs-1 of ``seed`` (the same seeds for every controller)."""
    if runs < 1:
        raise ValueError("runs must be >= 1")
    Scenario.named(scenario)
    c = to_dict(cfg)
    return [Job(s, c, scenario, seed, i, horizon_s) for s in specs for i in range(runs)]


def _stats(a: Sequence[float]) -> dict[str, float]:
    v = np.asarray(a, dtype=float)
    sd = float(v.std(ddof=1)) if v.size > 1 else 0.0
    return {"mean": float(v.mean()), "sd": sd, "sem": sd / math.sqrt(v.size)}


def summarise(specs: Sequence[ControllerSpec], records: Sequence[dict[str, Any]], cfg: Config,
              scenario: str, runs: int, seed: int, horizon_s: float | None) -> dict[str, Any]:
    """The table as a dict: one row per spec, costs with formula, dt and horizon, ratios to LQD."""
    horizon = cfg.docking.max_duration_s if horizon_s is None else horizon_s
    by = {s.label: [r for r in records if r["controller"] == s.label] for s in specs}
    rows = []
    ref = by.get("LQD") or by[specs[0].label]
    ref_cost = float(np.mean([r["cost_eq14"] for r in ref]))
    ref_true = float(np.mean([r["cost_true"] for r in ref]))
    ref_cpu = float(np.mean([r["controller_cpu_s"] for r in ref]))
    for s in specs:
        rs = by[s.label]
        true = _stats([r["cost_true"] for r in rs])
        e14 = _stats([r["cost_eq14"] for r in rs])
        cpu = _stats([r["controller_cpu_s"] for r in rs])
        paper = PAPER.get(s.label)
        rows.append({
            "controller": s.label, "kind": s.kind, "params": s.params, "setting": s.describe(),
            "runs": len(rs),
            "cost_true": true, "cost_eq14": e14,
            "cost_true_over_lqd": true["mean"] / ref_true, "cost_eq14_over_lqd": e14["mean"] / ref_cost,
            "docked_rate": sum(r["docked"] for r in rs) / len(rs),
            "collision_rate": sum(r["collision"] for r in rs) / len(rs),
            "median_final_heading_error_deg": float(np.median([r["final_heading_error_deg"] for r in rs])),
            "controller_cpu_s_per_run": cpu,
            "run_time_over_lqd": cpu["mean"] / ref_cpu,
            "cached_runs": sum(bool(r.get("cached")) for r in rs),
            "paper_cost": paper[0] if paper else None,
            "paper_cost_over_lqd": paper[0] / PAPER["LQD"][0] if paper else None,
            "paper_run_time": paper[1] if paper else None,
        })
    return {
        "scenario": scenario, "runs": runs, "seed": seed, "dt_s": cfg.controller.dt_s, "horizon_s": horizon,
        "cost_true_formula": "sum_k (x_k^T Q_c x_k + u_k^T R_c u_k) dt, true state x = [rho, "
                             "beta - psi_f, psi - psi_f, V]; after the stop the rest of the horizon at the "
                             "final state, u = 0",
        "cost_eq14_formula": "sum_k (x_hat_k^T Q_c x_hat_k + u_k^T R_c u_k + tr(Q_c P_k)) dt (eq. 14, "
                             "x_hat - x_des), same horizon rule",
        "run_time": "mean CPU time of the controller's step calls per run (thread CPU time), over LQD's "
                    "measured in the same campaign",
        "paper_note": "The paper's absolute costs rest on a horizon/scaling it does not state (NOTES.md: a "
                      "straight 0.3 m/s approach from 5 m already costs ~1250 from the range term), so "
                      "compare the ratios to LQD, not the absolute numbers.",
        "rows": rows,
    }


def to_markdown(table: dict[str, Any]) -> str:
    """The table as Markdown (costs mean ± sem; ratios to LQD; the paper's column beside)."""
    lines = [
        f"Table 2 reproduction: scenario `{table['scenario']}`, {table['runs']} runs per controller, "
        f"seed {table['seed']}, dt = {table['dt_s']:g} s, horizon = {table['horizon_s']:g} s.",
        "",
        "| controller | setting | true-state J (± sem) | J/J_LQD | eq. 14 J (± sem) | J14/J14_LQD | docked "
        "| run time / LQD (CPU s per run) | paper J | paper J/J_LQD | paper run time |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in table["rows"]:
        pc = "" if r["paper_cost"] is None else f"{r['paper_cost']:.1f}"
        pr = "" if r["paper_cost_over_lqd"] is None else f"{r['paper_cost_over_lqd']:.3f}"
        pt = "" if r["paper_run_time"] is None else f"{r['paper_run_time']:.2f}"
        lines.append(
            f"| {r['controller']} | {r['setting']} "
            f"| {r['cost_true']['mean']:.1f} ± {r['cost_true']['sem']:.1f} "
            f"| {r['cost_true_over_lqd']:.3f} | {r['cost_eq14']['mean']:.1f} ± {r['cost_eq14']['sem']:.1f} "
            f"| {r['cost_eq14_over_lqd']:.3f} | {r['docked_rate'] * 100:.0f} % "
            f"| {r['run_time_over_lqd']:.2f} ({r['controller_cpu_s_per_run']['mean']:.3g} s) "
            f"| {pc} | {pr} | {pt} |"
        )
    lines += [
        "",
        f"- True-state J: {table['cost_true_formula']}.",
        f"- Eq. 14 J: {table['cost_eq14_formula']}.",
        f"- Run time: {table['run_time']}.",
        f"- Paper: {table['paper_note']}",
    ]
    return "\n".join(lines) + "\n"
