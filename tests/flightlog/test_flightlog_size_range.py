"""A simulator log with the size-based range on replays bit for bit (z's 4th entry is fed back)."""

from __future__ import annotations

import math
from pathlib import Path

from lqd_hil.config import Config
from lqd_hil.flightlog.reader import FlightLog
from lqd_hil.flightlog.record import TickRecord
from lqd_hil.flightlog.replay import replay
from lqd_hil.sim.closed_loop import Scenario, run_once


def test_size_range_log_replays_bit_exactly(tmp_path: Path) -> None:
    cfg = Config().replace(estimator={"size_range": True})
    path = tmp_path / "size.mcap"
    res, _ = run_once(cfg, Scenario.named("range-offset"), 2, 0, log_path=path)
    assert res.size_range_used > 100
    log = FlightLog.open(path)
    ticks = list(log.ticks)
    assert all(len(t.z) == 4 for t in ticks)
    used = [t.z[3] for t in ticks if t.z[3] is not None]
    dropped = [t for t in ticks if t.z[3] is None]
    assert len(used) >= res.size_range_used + res.size_range_gated  # none counted once DOCKED
    assert all(math.isfinite(r) and r > 0.0 for r in used)
    # near the dock the pylon leaves the image: those ticks carry no range
    assert dropped and all(t.truth is not None and t.truth["rho_m"] < 1.0 for t in dropped[-3:])
    rep = replay(log)
    assert rep.bit_exact and rep.max_abs_diff == 0.0 and rep.phases_identical
    assert rep.t_s.size == len(ticks)
    # Replayed with the option off (the core ignores the recorded ranges): the bearing-only
    # counterfactual, which commands differently.
    off = replay(log, Config())
    assert not off.same_config and off.max_abs_diff > 1e-3


def test_logs_without_the_option_keep_three_entry_z(tmp_path: Path) -> None:
    path = tmp_path / "plain.mcap"
    run_once(Config(), Scenario.named("fig8"), 2, 0, horizon_s=2.0, log_path=path)
    ticks = list(FlightLog.open(path).ticks)
    assert ticks and all(len(t.z) == 3 for t in ticks)
    assert TickRecord.json_schema()["properties"]["z"]["maxItems"] == 4
