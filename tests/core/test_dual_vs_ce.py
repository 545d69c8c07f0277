"""The reason the project exists, as a regression test in simulated time: on the paper's
experiment (``range-offset``: the filter believes 5 m, the pylon stands at 6 m) the dual
controller learns the range by probing and docks, the certainty-equivalence controller does not
learn it and stops short, on 20 seeded runs of the offline simulator (run i draws from
``default_rng([1, i])`` for both controllers).

Measured with the default config (square-root EKF in inverse range), 2026-12-22: LQD docked 19 of
20 (run 17 stopped 0.53 m from the pylon, just beyond the 0.5 m criterion), final true range
median 0.27 m, final range-estimate error at most 0.24 m; CE docked 2 of 20 (runs 18 and 19),
final true range median 1.07 m, range-estimate error 0.16-1.02 m (it believes it has arrived).
The thresholds below leave a margin for another machine's rounding, not for a change of
behaviour."""

from __future__ import annotations

import numpy as np
import pytest

from lqd_hil.config import Config
from lqd_hil.sim.closed_loop import Scenario, run_once

RUNS = 20
SEED = 1


@pytest.mark.slow
def test_lqd_docks_and_ce_does_not():
    sc = Scenario.named("range-offset")
    lqd_cfg = Config()
    ce_cfg = lqd_cfg.replace(controller={"kind": "ce"})
    lqd = [run_once(lqd_cfg, sc, SEED, i, horizon_s=30.0)[0] for i in range(RUNS)]
    ce = [run_once(ce_cfg, sc, SEED, i, horizon_s=30.0)[0] for i in range(RUNS)]
    lqd_docked = sum(r.docked for r in lqd)
    ce_docked = sum(r.docked for r in ce)
    assert lqd_docked >= 18, f"LQD docked {lqd_docked} of {RUNS}"
    assert ce_docked <= 4, f"CE docked {ce_docked} of {RUNS}"
    # LQD ends at the pylon knowing where it is; CE stops short, believing it has arrived
    assert float(np.median([r.final_position_error_m for r in lqd])) < 0.4
    assert float(np.median([r.final_position_error_m for r in ce])) > 0.8
    assert float(np.median([r.final_range_estimate_error_m for r in lqd])) < 0.1
    assert float(np.median([r.final_range_estimate_error_m for r in ce])) > 0.5
