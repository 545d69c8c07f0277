"""Campaigns of closed-loop runs: one job per (controller, seed, run index), a result store keyed by
(controller, parameters, config, scenario, seed, run index, horizon, code version), and execution on
local worker processes or an existing Dask distributed scheduler.

Two stores with one interface (``get(key)``, ``put(key, record)``): :class:`ResultCache`, one JSON
file per run (``reproduce table2``), and :class:`ResultLog`, one JSON line per run appended as it
finishes (``simulate --results``), which an interrupted campaign resumes from.

Every controller flies through the same :func:`~lqd_hil.sim.closed_loop.run_once` (truth, sensors,
square-root EKF, supervisor); run i of seed S draws from ``default_rng([S, i])`` wherever it runs, so
the results do not depend on the executor. Per run the controller's compute is the CPU time of its
``step`` calls on the calling thread (``time.thread_time``): other processes on a shared machine do
not inflate it. The code version hashes the source of the modules a run depends on, so a change to
a search controller recomputes that controller only.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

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
                   "sim/world.py", "sim/campaign.py", "control/controllers.py")
_KIND_SOURCES = {
    "lqd": ("control",),
    "ce": ("control",),
    "lookahead": ("search/predict.py", "search/optimize.py", "search/output.py", "search/lookahead.py"),
    "exhaustive": ("search/predict.py", "search/optimize.py", "search/output.py", "search/exhaustive.py"),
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
    scenario: Scenario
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
        "spec": dataclasses.asdict(job.spec), "config": job.config,
        "scenario": dataclasses.asdict(job.scenario),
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
    c0 = time.thread_time()
    res, _ = run_once(cfg, job.scenario, job.seed, job.index, job.horizon_s,
                      controller=timed, label=job.spec.label)
    rec = dataclasses.asdict(res)
    rec["controller_cpu_s"] = timed.cpu_s
    rec["controller_steps"] = timed.steps
    rec["wall_s"] = time.perf_counter() - t0
    rec["cpu_s"] = time.thread_time() - c0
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


class ResultsFileError(Exception):
    """A results file that cannot be used: not openable, or holding runs of another campaign."""


class ResultLog:
    """A campaign's runs as JSON lines in one file, each ``{"key": job_key, **record}``, appended and
    flushed as the run finishes. Opening an existing file reads the runs already there (a last
    line cut short by an interruption is skipped and counted in ``damaged``), so the same campaign
    started again computes only the missing runs."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.hits = 0
        self.misses = 0
        self.damaged = 0
        self._records: dict[str, dict[str, Any]] = {}
        text = self.path.read_text() if self.path.exists() else ""
        for line in text.splitlines():
            try:
                rec = json.loads(line)
                key = rec.pop("key")
            except (ValueError, KeyError, AttributeError, TypeError):
                self.damaged += 1
                continue
            self._records[str(key)] = rec
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("a")
        if text and not text.endswith("\n"):
            self._file.write("\n")  # after a line cut short: start the next one on its own

    def keys(self) -> set[str]:
        """Keys of the runs in the file."""
        return set(self._records)

    def get(self, key: str) -> dict[str, Any] | None:
        rec = self._records.get(key)
        if rec is None:
            self.misses += 1
            return None
        self.hits += 1
        return rec

    def put(self, key: str, record: dict[str, Any]) -> None:
        self._records[key] = record
        self._file.write(json.dumps({"key": key, **record}) + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> ResultLog:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


class ResultStore(Protocol):
    """Where :func:`execute` looks runs up and puts them as they finish."""

    def get(self, key: str) -> dict[str, Any] | None: ...

    def put(self, key: str, record: dict[str, Any]) -> None: ...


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
    cache: ResultStore | None = None,
    progress: bool | None = None,
    label: str = "table2",
) -> list[dict[str, Any]]:
    """Run the jobs (those in ``cache`` are read back), results in job order; a record's ``cached``
    says whether it came from the store. Each finished run is put in the store at once."""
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
    bar = Progress(len(jobs), label, progress)
    bar.update(len(jobs) - len(todo), computed=False)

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


def make_jobs(specs: Iterable[ControllerSpec], cfg: Config, scenario: str | Scenario, runs: int, seed: int,
              horizon_s: float | None = None) -> list[Job]:
    """Every spec on runs 0..runs-1 of ``seed`` (the same seeds for every controller); ``scenario``
    a :class:`Scenario` or its name."""
    if runs < 1:
        raise ValueError("runs must be >= 1")
    sc = scenario if isinstance(scenario, Scenario) else Scenario.named(scenario)
    c = to_dict(cfg)
    return [Job(s, c, sc, seed, i, horizon_s) for s in specs for i in range(runs)]


