"""The square-root EKF's closed loop pinned to figures recorded before the estimator interface
existed (the filter moved behind :class:`~lqd_hil.estimation.estimator.FilterModel` and
``estimator.kind``): a short seeded run of the offline simulator, three estimator
configurations, must reproduce them. Tolerance 1e-10 relative, for another machine's LAPACK: on
the machine they were recorded on the figures are bit-identical (``lqd-hil simulate --runs 20
--seed 1 --json`` too, apart from the step time); on the 2-core AMD EPYC machine of 2026-12-22 the
same code gives up to 1.2e-11 relative off (before and after the range bound, which never acts
in these runs: bit-identical to each other)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lqd_hil.config import Config
from lqd_hil.sim.closed_loop import Scenario, run_once
from lqd_hil.sim.world import Imperfections

#: run_once(cfg, fig8, seed 7, run 3, horizon 3 s), recorded before the refactor.
PINNED = {
    "inverse": {
        "x_end": [
            3.7693435186084137,
            0.03218242425185979,
            -0.06957083921310225,
            0.29788767786990067
        ],
        "x_sum": 288.07141613620377,
        "trace_p": [
            2.2514080820271225,
            2.2582653100243695,
            2.1692008480274234,
            2.250085205808064,
            2.0820960320447734,
            2.1073758984363935
        ],
        "u_sum": 19.666525791124876,
        "cost_eq14": 664.0283792056281,
        "cost_true": 154.32838824388327
    },
    "range_realism": {
        "x_end": [
            4.372516420910045,
            0.029050848880170173,
            -0.0941831339227702,
            0.281801743264926
        ],
        "x_sum": 292.41689376698713,
        "trace_p": [
            2.2514080820271225,
            2.250330770620119,
            2.249062720238301,
            2.230348439467006,
            2.160685410890024,
            2.040995602790406
        ],
        "u_sum": 20.232586609399,
        "cost_eq14": 688.8781171187952,
        "cost_true": 154.80605300934332
    },
    "hybrid_size": {
        "x_end": [
            1.6678688766224017,
            -0.003615660424854706,
            0.0033501185592163148,
            0.29788767786990067
        ],
        "x_sum": 144.30462887877226,
        "trace_p": [
            0.4514080820271227,
            0.014240451032636768,
            0.006721589219758417,
            0.0042224731460455,
            0.002994600811413258,
            0.0022296986907731245
        ],
        "u_sum": 18.088860633630134,
        "cost_eq14": 151.68700818504013,
        "cost_true": 149.34942923746928
    }
}

CONFIGS = {
    "inverse": ({}, False),
    "range_realism": ({"parameterisation": "range"}, True),
    "hybrid_size": ({"parameterisation": "hybrid", "size_range": True}, False),
}


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_srekf_closed_loop_is_unchanged(name):
    est_over, realism = CONFIGS[name]
    cfg = Config().replace(estimator={"kind": "srekf", **est_over})
    sc = Scenario.named("fig8")
    if realism:
        sc = dataclasses.replace(sc, imperfections=Imperfections.realism())
    r, tr = run_once(cfg, sc, 7, 3, horizon_s=3.0, keep_trace=True)
    assert tr is not None
    xs = np.asarray(tr.x_hat)
    got = {"x_end": [float(v) for v in xs[-1]], "x_sum": float(xs.sum()),
           "trace_p": [float(v) for v in tr.trace_p[::10]],
           "u_sum": float(np.asarray(tr.u).sum()), "cost_eq14": r.cost_eq14, "cost_true": r.cost_true}
    want = PINNED[name]
    for key, value in want.items():
        assert got[key] == pytest.approx(value, rel=1e-10, abs=1e-15), key
