"""The paper's Table 2 measured side by side: LQD, CE, look-ahead and exhaustive search.

Every controller flies the same scenario with the same seeds through :mod:`lqd_hil.sim.campaign`
(cache, local processes or Dask); this module holds the rows, the paper's column, and the table
(costs with formula, dt and horizon; ratios to LQD measured in the same campaign; paired
differences to LQD over the shared seeds).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from lqd_hil.config import Config
from lqd_hil.sim.campaign import ControllerSpec

#: Paper's Table 2 (cost J, run time relative to LQD), for the side-by-side column.
PAPER = {
    "LQD": (3837.9, 1.00),
    "Look-ahead p=1": (5205.2, 0.77),
    "Look-ahead p=5": (4851.0, 1.78),
    "Look-ahead p=20": (3958.5, 9.41),
    "Exhaustive (0.5, 4)": (3822.8, 394.58),
    "Exhaustive (0.7, 5)": (3797.1, 4136.39),
}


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


def _stats(a: Sequence[float]) -> dict[str, float]:
    v = np.asarray(a, dtype=float)
    sd = float(v.std(ddof=1)) if v.size > 1 else 0.0
    return {"mean": float(v.mean()), "sd": sd, "sem": sd / math.sqrt(v.size),
            "median": float(np.median(v))}


def summarise(specs: Sequence[ControllerSpec], records: Sequence[dict[str, Any]], cfg: Config,
              scenario: str, runs: int, seed: int, horizon_s: float | None) -> dict[str, Any]:
    """The table as a dict: one row per spec, costs with formula, dt and horizon, ratios to LQD."""
    horizon = cfg.docking.max_duration_s if horizon_s is None else horizon_s
    by = {s.label: [r for r in records if r["controller"] == s.label] for s in specs}
    rows = []
    ref = by.get("LQD") or by[specs[0].label]
    ref_cost = float(np.mean([r["cost_eq14"] for r in ref]))
    ref_cost_median = float(np.median([r["cost_eq14"] for r in ref]))
    ref_true = float(np.mean([r["cost_true"] for r in ref]))
    ref_cpu = float(np.mean([r["controller_cpu_s"] for r in ref]))
    ref_step = float(np.mean([r["controller_cpu_s"] / max(r["controller_steps"], 1) for r in ref]))
    for s in specs:
        rs = by[s.label]
        true = _stats([r["cost_true"] for r in rs])
        e14 = _stats([r["cost_eq14"] for r in rs])
        cpu = _stats([r["controller_cpu_s"] for r in rs])
        step = _stats([1e3 * r["controller_cpu_s"] / max(r["controller_steps"], 1) for r in rs])
        paper = PAPER.get(s.label)
        ref_by_run = {r["run_index"]: r for r in ref}
        pairs = [(r, ref_by_run[r["run_index"]]) for r in rs if r["run_index"] in ref_by_run]
        paired = {
            key: {**_stats([a[key] - b[key] for a, b in pairs]),
                  "lower_in": sum(a[key] < b[key] for a, b in pairs), "of": len(pairs)}
            for key in ("cost_true", "cost_eq14")
        }
        rows.append({
            "controller": s.label, "kind": s.kind, "params": s.params, "setting": s.describe(),
            "runs": len(rs),
            "cost_true": true, "cost_eq14": e14,
            "cost_true_over_lqd": true["mean"] / ref_true, "cost_eq14_over_lqd": e14["mean"] / ref_cost,
            "cost_eq14_median_over_lqd": e14["median"] / ref_cost_median,
            "paired_minus_lqd": paired,
            "docked_rate": sum(r["docked"] for r in rs) / len(rs),
            "collision_rate": sum(r["collision"] for r in rs) / len(rs),
            "median_final_heading_error_deg": float(np.median([r["final_heading_error_deg"] for r in rs])),
            "controller_cpu_s_per_run": cpu,
            "run_time_over_lqd": cpu["mean"] / ref_cpu,
            "controller_cpu_ms_per_step": step,
            "step_time_over_lqd": step["mean"] / (1e3 * ref_step),
            "steps_per_run": float(np.mean([r["controller_steps"] for r in rs])),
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
                    "measured in the same campaign; per step: the same divided by the steps the run took "
                    "(a run that never stops takes all horizon / dt steps)",
        "paper_note": "The paper's absolute costs rest on a horizon/scaling it does not state (a "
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
        "| controller | setting | true-state J (± sem) | J/J_LQD | eq. 14 J (± sem) | J14/J14_LQD "
        "| median J14 / LQD's | docked "
        "| run time / LQD (CPU s per run) | per step / LQD (CPU ms) | paper J | paper J/J_LQD "
        "| paper run time |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in table["rows"]:
        pc = "" if r["paper_cost"] is None else f"{r['paper_cost']:.1f}"
        pr = "" if r["paper_cost_over_lqd"] is None else f"{r['paper_cost_over_lqd']:.3f}"
        pt = "" if r["paper_run_time"] is None else f"{r['paper_run_time']:.2f}"
        lines.append(
            f"| {r['controller']} | {r['setting']} "
            f"| {r['cost_true']['mean']:.1f} ± {r['cost_true']['sem']:.1f} "
            f"| {r['cost_true_over_lqd']:.3f} | {r['cost_eq14']['mean']:.1f} ± {r['cost_eq14']['sem']:.1f} "
            f"| {r['cost_eq14_over_lqd']:.3f} | {r['cost_eq14_median_over_lqd']:.3f} "
            f"| {r['docked_rate'] * 100:.0f} % "
            f"| {r['run_time_over_lqd']:.2f} ({r['controller_cpu_s_per_run']['mean']:.3g} s) "
            f"| {r['step_time_over_lqd']:.2f} ({r['controller_cpu_ms_per_step']['mean']:.3g} ms) "
            f"| {pc} | {pr} | {pt} |"
        )
    lines += [
        "",
        "Paired with LQD over the same seeds (J - J_LQD, mean ± sem; runs where lower than LQD):",
        "",
        "| controller | true-state J - J_LQD | lower | eq. 14 J - J_LQD | lower "
        "| median final heading error |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in table["rows"]:
        pt_, pe = r["paired_minus_lqd"]["cost_true"], r["paired_minus_lqd"]["cost_eq14"]
        lines.append(
            f"| {r['controller']} | {pt_['mean']:+.1f} ± {pt_['sem']:.1f} | {pt_['lower_in']}/{pt_['of']} "
            f"| {pe['mean']:+.1f} ± {pe['sem']:.1f} | {pe['lower_in']}/{pe['of']} "
            f"| {r['median_final_heading_error_deg']:.1f} deg |"
        )
    lines += [
        "",
        f"- True-state J: {table['cost_true_formula']}.",
        f"- Eq. 14 J: {table['cost_eq14_formula']}. The median ratio is beside the mean's: a run whose "
        "inverse-range estimate runs off towards its floor (w -> 0, so sigma_rho = sigma_w / w^2 explodes) "
        "adds a tr(Q_c P) of up to 1e9 and decides the mean alone.",
        f"- Run time: {table['run_time']}.",
        f"- Paper: {table['paper_note']}",
    ]
    return "\n".join(lines) + "\n"
