"""The two search methods, on any batched cost over box-bounded control plans.

A *plan* is an array (n_sections, n_u): one input per section (interval), held over it. Both methods
take a batched cost ``cost(plans (B, n_sections, n_u)) -> (B,)`` so that candidates are evaluated
together (numpy vectorisation), and the box ``lower <= u <= upper`` per input.

* :func:`gradient_descent`: projected gradient descent with a variable step size (paper Sec. VI.B,
  look-ahead search). The gradient is the complex-step derivative of ``cost`` (exact to rounding,
  all 2 n_sections directions in one batched call); each iteration tries a ladder of step sizes
  around the last accepted one in one batched call and keeps the best, so the step grows while it
  pays and shrinks when it overshoots.
* :func:`grid_refine`: exhaustive search over the full product grid of per-section values (the
  paper's exhaustive breadth-first search, eq. 39), then refinement by a pattern search on the same
  product structure: for each input in turn, all 3^n_sections combinations of {-h, 0, +h} offsets
  around the best plan; repeat while it improves, then halve h.

Both work in coordinates scaled to the box (each input divided by its range) so one step size fits
inputs of different units.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

BatchCost = Callable[[np.ndarray], np.ndarray]

#: Complex-step size: small enough that the real part is unaffected, exact derivative to rounding.
COMPLEX_STEP = 1e-30

#: Step-size ladder, relative to the last accepted step.
STEP_LADDER = 2.0 ** np.arange(2, -9, -1)


@dataclass(frozen=True, slots=True)
class SearchResult:
    """Best plan (n_sections, n_u), its cost, iterations (or refinement rounds), cost evaluations,
    and (gradient descent) the final step size in scaled coordinates and the projected-gradient norm
    (scaled coordinates, from the last gradient evaluated)."""

    plan: np.ndarray
    cost: float
    iterations: int
    evaluations: int
    step: float = float("nan")
    grad_norm: float = float("nan")


def complex_step_gradient(cost: BatchCost, plan: np.ndarray) -> tuple[float, np.ndarray]:
    """(J, dJ/dplan) at ``plan`` (n, n_u) from one batched call of n * n_u complex candidates."""
    n, m = plan.shape
    k = n * m
    batch = np.broadcast_to(plan.astype(complex), (k, n, m)).copy()
    batch.reshape(k, k)[np.arange(k), np.arange(k)] += 1j * COMPLEX_STEP
    j = cost(batch)
    return float(j[0].real), (j.imag / COMPLEX_STEP).reshape(n, m)


def gradient_descent(
    cost: BatchCost,
    plan0: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    *,
    step0: float = 0.05,
    max_iter: int = 30,
    rtol: float = 1e-7,
) -> SearchResult:
    """Minimise ``cost`` over plans in the box from ``plan0`` (projected onto it).

    Stops when no step of the ladder lowers the cost, when the relative decrease falls below
    ``rtol``, or after ``max_iter`` iterations. ``step0`` is the first step in scaled coordinates
    (the box of each input has width 1).
    """
    lo = np.asarray(lower, dtype=float)
    hi = np.asarray(upper, dtype=float)
    scale = hi - lo
    if not np.all(scale > 0):
        raise ValueError("gradient_descent needs upper > lower for every input")
    z = (np.clip(plan0, lo, hi) - lo) / scale

    def scaled(zb: np.ndarray) -> np.ndarray:
        return cost(lo + zb * scale)

    j, g = complex_step_gradient(scaled, z)
    evals = z.size
    step = step0
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007
        steps = step * STEP_LADDER
        cand = np.clip(z[None] - steps[:, None, None] * g[None], 0.0, 1.0)
        jc = scaled(cand).real
        evals += len(steps)
        best = int(np.argmin(jc))
        if not jc[best] < j:
            break
        decrease = j - float(jc[best])
        z, step = cand[best], float(steps[best])
        if decrease <= rtol * abs(j):
            j = float(jc[best])
            break
        j, g = complex_step_gradient(scaled, z)
        evals += z.size
    pg = np.clip(z - g, 0.0, 1.0) - z  # projected gradient (scaled)
    return SearchResult(lo + z * scale, j, it, evals, step, float(np.linalg.norm(pg)))


def _product(choices: Sequence[np.ndarray]) -> np.ndarray:
    """All combinations, one choice per section: (prod len, n_sections, n_u)."""
    return np.array(list(itertools.product(*choices)), dtype=float)


def grid_refine(
    cost: BatchCost,
    n_sections: int,
    grids: Sequence[np.ndarray],
    lower: np.ndarray,
    upper: np.ndarray,
    *,
    levels: int = 4,
    max_rounds: int = 3,
    chunk: int = 8192,
) -> SearchResult:
    """Exhaustive search over ``n_sections`` sections, then pattern-search refinement.

    ``grids[d]`` are the coarse values of input d; every section takes every combination, so the first
    stage evaluates ``(prod len(grids[d]))**n_sections`` plans (in chunks of ``chunk``). Refinement:
    ``levels`` halvings of the offset h (starting at half the coarse spacing of each input); at each
    level up to ``max_rounds`` rounds of, for each input d, all 3^n_sections offset combinations
    {-h_d, 0, +h_d} of input d over the sections around the best plan (clipped to the box).
    """
    lo = np.asarray(lower, dtype=float)
    hi = np.asarray(upper, dtype=float)
    cells = _product([np.asarray(g, dtype=float) for g in grids])  # (n_cells, n_u)
    index = np.array(list(itertools.product(range(len(cells)), repeat=n_sections)), dtype=np.intp)
    best_cost = np.inf
    best = np.zeros((n_sections, len(grids)))
    evals = 0
    for start in range(0, len(index), chunk):
        plans = cells[index[start:start + chunk]]
        c = cost(plans).real
        evals += len(plans)
        i = int(np.argmin(c))
        if c[i] < best_cost:
            best_cost, best = float(c[i]), plans[i].copy()
    h = np.array([0.5 * (np.ptp(g) / max(len(g) - 1, 1)) if len(g) > 1 else 0.25 * (hi[d] - lo[d])
                  for d, g in enumerate(grids)])
    offsets = np.array(list(itertools.product((-1.0, 0.0, 1.0), repeat=n_sections)))  # (3^n, n)
    rounds = 0
    for _ in range(levels):
        for _ in range(max_rounds):
            improved = False
            rounds += 1
            for d in range(len(grids)):
                plans = np.broadcast_to(best, (len(offsets), *best.shape)).copy()
                plans[:, :, d] = np.clip(best[None, :, d] + h[d] * offsets, lo[d], hi[d])
                c = cost(plans).real
                evals += len(plans)
                i = int(np.argmin(c))
                if c[i] < best_cost - 1e-12 * abs(best_cost):
                    best_cost, best, improved = float(c[i]), plans[i].copy(), True
            if not improved:
                break
        h = 0.5 * h
    return SearchResult(best, best_cost, rounds, evals)
