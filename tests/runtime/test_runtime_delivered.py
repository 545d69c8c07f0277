"""What the runtime's commands and log amount to, checked from outside the code that makes them.

- The speed the rover actually drives (the fake world's physics: ``thrust x`` the autopilot's own
  WP_SPEED) equals the speed the controller commanded, whatever WP_SPEED the autopilot has: the
  thrust must be scaled by the WP_SPEED read from the autopilot, not by an assumed one.
- A flight log written by the real writer during a docking, read back with the ``mcap`` library
  itself (not the project's reader): the ticks are numbered 0, 1, 2, ... and their MCAP
  ``log_time`` is the tick's time on the run clock in nanoseconds, one control period apart.
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import pytest
from mcap.reader import make_reader
from runtime_fakes import ROVER_PARAMS, make_rig

from lqd_hil.config import Config, to_dict
from lqd_hil.docking import Phase, Reason
from lqd_hil.flightlog.writer import FlightLogWriter, WriterOptions

CFG = Config()
DT = CFG.controller.dt_s
V_S = CFG.vehicle.design_speed_m_s
#: Ticks with the same speed command before a tick counted as steady (2 s: ten time constants of
#: the world's 0.2 s speed lag).
STEADY_TICKS = round(2.0 / DT)


@pytest.mark.parametrize("wp_speed", [1.0, 3.0])
def test_delivered_speed_is_the_commanded_speed_whatever_wp_speed(wp_speed: float) -> None:
    rig = make_rig(params=dict(ROVER_PARAMS, WP_SPEED=wp_speed))
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.DOCKED, Reason.NONE), out.summary()
    ticks = rig.log.ticks
    steady = [
        tick for i, tick in enumerate(ticks)
        if i >= STEADY_TICKS and tick.phase == "APPROACH"
        and all(abs(t.u[1] - tick.u[1]) < 1e-3 for t in ticks[i - STEADY_TICKS:i + 1])
    ]
    assert len(steady) >= 10, "no stretch of steady speed command in the approach"
    for tick in steady:
        delivered = rig.world.speed_at(rig.t_run0_s + tick.t_s)
        assert delivered == pytest.approx(tick.u[1], rel=0.03, abs=0.005), (tick.seq, wp_speed)
    # the approach cruises at the design speed (the controller's ceiling)
    assert max(t.u[1] for t in steady) == pytest.approx(V_S, rel=1e-6)
    assert max(v for _, v, _ in rig.world.track) == pytest.approx(V_S, rel=0.03)


def test_flight_log_ticks_are_numbered_and_timed_in_nanoseconds(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    writer = FlightLogWriter(path, to_dict(CFG), {"mode": "test"}, t0_s=0.0,
                             options=WriterOptions(tlog=False, block_when_full=True))
    rig = make_rig(log_writer=writer)
    out = rig.run()
    writer.close(str(out.phase), str(out.reason))
    assert out.phase == Phase.DOCKED, out.summary()
    ticks = []
    with path.open("rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if channel.topic.endswith("tick"):
                ticks.append((message, json.loads(message.data)))
    assert len(ticks) > 100
    seqs = [rec["seq"] for _, rec in ticks]
    assert seqs == list(range(len(ticks)))
    assert [m.sequence for m, _ in ticks] == seqs
    times = [m.log_time for m, _ in ticks]
    for (m, rec) in ticks:
        assert m.log_time == round(rec["t_s"] * 1e9) == m.publish_time
    steps = [b - a for a, b in itertools.pairwise(times)]
    assert min(steps) > 0  # strictly increasing
    # one control period apart (the simulated loop never runs late), in ns
    assert sorted(steps)[len(steps) // 2] == pytest.approx(DT * 1e9, rel=1e-6)
    # the last tick's time is where the run clock was: the world's clock minus the run's origin
    assert times[-1] / 1e9 == pytest.approx(rig.world.clock.t - rig.t_run0_s, abs=0.1)


def test_timing_samples_split_each_tick_into_cpu_waiting_and_blocked() -> None:
    """Per tick, the loop thread's CPU time and its wait for a core (``ThreadSchedStat``) fit in
    the tick's wall time; per wake-up, one wait for a core beside its lateness, none before the
    first tick."""
    out = make_rig().run()
    s = out.samples
    wall, cpu, queue = s["compute_ms"], s["cpu_ms"], s["runqueue_ms"]
    assert len(wall) == len(cpu) == len(queue) == out.ticks > 100
    # the two clocks are read a few microseconds apart at each end of the tick
    assert all(c >= 0.0 and q >= 0.0 and c + q <= w + 0.1
               for w, c, q in zip(wall, cpu, queue, strict=True))
    assert sum(cpu) > 0.5 * sum(wall)  # simulated time never sleeps: the ticks are CPU-bound
    wake = s["wake_runqueue_ms"]
    assert len(wake) == len(s["jitter_ms"])
    assert math.isnan(wake[0]) and all(w >= 0.0 for w in wake[1:])
