"""The runtime against a scripted hostile autopilot and camera: 1000 random scripts in simulated
time (:mod:`runtime_fuzz`), each checked against the oracle of :func:`runtime_fuzz.violations`:
never a false DOCKED, never a command beyond the vehicle's limits, always stop then HOLD at the
end, never a hang past the configured timeouts, never a traceback.

The scripts run in batches (``batch`` x ``BATCH`` seeds from ``LQD_FUZZ_BASE``, default 0), on
``LQD_FUZZ_WORKERS`` processes (default: 2, or 1 on a one-core machine; the scripts are
independent and each is deterministic); a failing batch names each failing seed and its events.
Replay one:
``LQD_FUZZ_SEED=1234 pytest tests/runtime/test_runtime_fuzz.py -k replay -s``.
"""

from __future__ import annotations

import concurrent.futures
import math
import multiprocessing
import os
from collections.abc import Iterator
from dataclasses import replace
from typing import Any

import pytest
from runtime_fakes import (
    MODE_GUIDED,
    MODE_HOLD,
    T0_S,
    T_FAULT_S,
    Sent,
    Tamper,
    assert_ends_with_stop_and_hold,
    make_rig,
    mavlink,
    over_the_wire,
)
from runtime_fuzz import (
    FUZZ_CONFIG,
    Event,
    Script,
    check_seed,
    command_limits,
    make_script,
    run_script,
    run_time_bound_s,
    violations,
)

from lqd_hil.docking import Phase, Reason

BATCHES = 20
BATCH = 50
BASE = int(os.environ.get("LQD_FUZZ_BASE", "0"))


WORKERS = int(os.environ.get("LQD_FUZZ_WORKERS", str(min(2, os.cpu_count() or 1))))


@pytest.fixture(scope="module")
def pool() -> Iterator[concurrent.futures.Executor | None]:
    """Worker processes for the batches (spawned: nothing of this process is inherited), shut
    down after the module."""
    if WORKERS < 2:
        yield None
        return
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(WORKERS, mp_context=ctx) as ex:
        yield ex


def _failures(seeds: range, pool: concurrent.futures.Executor | None) -> list[str]:
    results = pool.map(check_seed, seeds, chunksize=5) if pool is not None else map(check_seed, seeds)
    return [f"{text}\n  -> " + "\n  -> ".join(bad) for text, bad in results if bad]


@pytest.mark.parametrize("batch", range(BATCHES))
def test_hostile_scripts_hold_the_oracle(batch: int, pool: concurrent.futures.Executor | None) -> None:
    start = BASE + batch * BATCH
    failures = _failures(range(start, start + BATCH), pool)
    assert not failures, (f"{len(failures)} of seeds {start}..{start + BATCH - 1} broke the "
                          "oracle (replay: LQD_FUZZ_SEED=<seed> pytest "
                          "tests/runtime/test_runtime_fuzz.py -k replay -s):\n\n"
                          + "\n\n".join(failures))


@pytest.mark.skipif("LQD_FUZZ_SEED" not in os.environ, reason="set LQD_FUZZ_SEED to replay a seed")
def test_replay() -> None:
    seed = int(os.environ["LQD_FUZZ_SEED"])
    played = run_script(make_script(seed))
    print(played.script.describe())
    print(played.outcome.summary() if played.outcome is not None else played.error)
    for s in played.rig.conn.sent[-6:]:
        print("  sent", s)
    assert not violations(played)


#: Seeds outside the default range that broke the oracle until a fix, and the fix.
FIXED = {
    1050: "garbage LOCAL_POSITION_NED y and eight 0.25 s slow ticks: DOCKED 0.28 m past (drove_past)",
    1182: "five 0.5 s slow ticks through acquisition: DOCKED 0.38 m past the pylon (drove_past)",
    1248: "LOCAL_POSITION_NED y stuck at 65.7 m for 2.3 s: DOCKED 0.50 m past (estimator.track_gate_sd)",
    1464: "LOCAL_POSITION_NED y stuck at 0 for 3 s: DOCKED 0.15 m past (estimator.track_gate_sd)",
}


@pytest.mark.parametrize("seed", sorted(FIXED))
def test_fixed_seeds_hold_the_oracle(seed: int) -> None:
    assert violations(run_script(make_script(seed))) == [], FIXED[seed]


# ---- the oracle itself: each part fails on the run it is meant to catch ------------------------


def test_the_scripts_are_reproducible_and_varied() -> None:
    assert make_script(7) == make_script(7)
    kinds = {e.kind.split(".")[0] for seed in range(200) for e in make_script(seed).events}
    assert {"ATTITUDE", "VFR_HUD", "LOCAL_POSITION_NED", "HEARTBEAT", "silence", "blackout",
            "COMMAND_ACK", "ignore", "PARAM_VALUE", "FRAME", "stall"} <= kinds


def test_the_oracle_catches_a_false_dock_a_wild_command_and_a_missing_hold() -> None:
    """The oracle is no rubber stamp: a clean run passes it; the same run told it docked 1 m
    short, given a command beyond the limits, or ending without HOLD fails it."""
    ok = run_script(replace(make_script(0), events=()))
    rig, out = ok.rig, ok.outcome
    assert out is not None and out.phase == Phase.DOCKED and violations(ok) == []
    rig.world.north_m -= 1.0  # the rover 1 m short of where it docked
    assert any(v.startswith("(a)") for v in violations(ok))
    rig.world.north_m += 1.0
    max_rate, _ = command_limits(FUZZ_CONFIG, rig.world.params["WP_SPEED"])
    rig.conn.sent.insert(0, Sent(T0_S + 4.0, "SET_ATTITUDE_TARGET", "delivered",
                                 yaw_rate_ned_rad_s=1.01 * max_rate, thrust=0.1))
    assert any(v.startswith("(b)") for v in violations(ok))
    del rig.conn.sent[0]
    rig.conn.sent.pop()  # the HOLD request
    assert any(v.startswith("(c)") for v in violations(ok))


def test_command_limits_from_the_config() -> None:
    """3 V_s tan(delta_max) / l and V_s / WP_SPEED: 0.3 m/s, 16 deg, 0.335 m, WP_SPEED 2 m/s."""
    rate, thrust = command_limits(FUZZ_CONFIG, 2.0)
    assert rate == pytest.approx(3 * 0.3 * math.tan(math.radians(16.0)) / 0.335)
    assert thrust == pytest.approx(0.15)
    assert command_limits(FUZZ_CONFIG, 0.01)[1] == 1.0


# ---- bugs the fuzzer found ---------------------------------------------------------------------


def test_start_up_retries_end_at_the_mode_timeout_in_simulated_time() -> None:
    """GUIDED refused (FAILED, retried) until ``link.mode_timeout_s``: the retry deadline is on the
    connection's clock. It was on the wall clock, which simulated time does not move: the retries
    went on for ever (the world's SimulationOverrun), and a real run could mix two clocks."""
    cfg = FUZZ_CONFIG
    rig = make_rig(cfg, refuse_modes={MODE_GUIDED: "Mode change to GUIDED failed: requires position"},
                   max_duration_s=run_time_bound_s(cfg) + 60.0)
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.AUTOPILOT_REFUSED), out.summary()
    guided = [s for s in rig.conn.mode_requests() if s.mode_requested == MODE_GUIDED]
    # one attempt a second (the retry interval) while the next one starts within the timeout
    assert 2 <= len(guided) <= math.floor(cfg.link.mode_timeout_s) + 1, guided
    assert guided[-1].t_s - guided[0].t_s <= cfg.link.mode_timeout_s + 1e-9
    assert rig.world.clock.t - guided[0].t_s <= cfg.link.mode_timeout_s + 1.5
    assert_ends_with_stop_and_hold(rig.conn)


def test_garbage_positions_do_not_give_a_false_dock() -> None:
    """Seed 33: LOCAL_POSITION_NED north = -10000 m through the approach, then the camera gone in
    the stopping zone. The travel offset measured from the garbage chord turned the estimate, and
    the run reported DOCKED 0.64 m from the pylon; the track now restarts at a position the
    rover cannot have reached (:class:`lqd_hil.observation.TravelOffsetTracker`)."""
    script = Script(33, 1.24, math.radians(4.0), (
        Event("LOCAL_POSITION_NED.x", 5.439, 7.998, -10000.0),
        Event("silence.FRAME", 6.956, math.inf),
    ))
    played = run_script(script)
    assert violations(played) == []
    assert played.rig.runtime._track.restarts >= 1


def test_a_nan_detection_confidence_is_not_a_traceback() -> None:
    """Seed 123: a detection with a NaN confidence raised in the flight log's tick record (the
    record's confidence was a required number, the detection's dict gives None for NaN): the run
    ended in an exception. It is now logged as null and the frame does not count as seen."""
    script = Script(123, 0.93, math.radians(-12.4), (Event("FRAME.confidence", 3.894, math.inf,
                                                           math.nan),))
    played = run_script(script)
    assert played.error is None, played.error
    assert violations(played) == []
    out = played.outcome
    assert out is not None and (out.phase, out.reason) == (Phase.ABORTED, Reason.TARGET_LOST)
    t0 = played.rig.t_run0_s
    logged = [t.detection for t in played.rig.log.ticks
              if t.detection is not None and t.frame_t_s is not None
              and t0 + t.frame_t_s >= T0_S + 3.894]
    assert logged and all(d["confidence"] is None for d in logged)


# ---- the rig's hooks -----------------------------------------------------------------------------


def test_tampered_telemetry_crosses_the_wire_and_the_companions_parsing() -> None:
    """A NaN yaw is dropped by the companion's telemetry parsing (counted as received, never
    stored): the ATTITUDE goes stale and the run aborts telemetry_stale; a yaw of 1e39 does not
    fit a float32 and cannot be sent at all."""
    def nan_yaw(msg: Any) -> Any:
        msg.yaw = math.nan
        return msg

    rig = make_rig(FUZZ_CONFIG, tamper=[Tamper("ATTITUDE", T_FAULT_S, math.inf, nan_yaw)])
    out = rig.run()
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.TELEMETRY_STALE), out.summary()
    att = rig.world.attitude
    assert att is not None and att.t_rx_s < T_FAULT_S
    assert rig.world.received["ATTITUDE"][1] > T_FAULT_S  # still arriving
    assert_ends_with_stop_and_hold(rig.conn)
    msg = mavlink.MAVLink_attitude_message(0, 0.0, 0.0, 1e39, 0.0, 0.0, 0.0)
    with pytest.raises(OverflowError):
        over_the_wire(msg)
    assert over_the_wire(mavlink.MAVLink_attitude_message(0, 0, 0, 0.1, 0, 0, 0)).yaw == \
        pytest.approx(0.1)


def test_world_actions_change_the_autopilot_at_their_instant() -> None:
    """The autopilot leaves GUIDED by itself (an RC mode switch to HOLD) mid-approach: the rover
    stops although setpoints keep coming, and the run still ends with stop + HOLD."""
    t_switch = T_FAULT_S - 2.0
    rig = make_rig(FUZZ_CONFIG, actions=[(t_switch, lambda w: setattr(w, "mode", MODE_HOLD))])
    out = rig.run()
    assert out.phase != Phase.DOCKED, out.summary()
    assert rig.world.track and all(m == MODE_HOLD for t, _, m in rig.world.track if t >= t_switch)
    assert rig.world.speed_at(t_switch + 1.0) < 0.05
    assert_ends_with_stop_and_hold(rig.conn)


def test_a_garbage_yaw_is_no_heading() -> None:
    """Seed 420: ATTITUDE yaw 68 rad for 0.37 s at acquisition (with a lying heartbeat and a junk
    pixel column later) ended in a DOCKED 0.74 m from the pylon. An ATTITUDE angle outside
    [-pi, pi] is now dropped at the link's edge, and a yaw jump beyond the yaw-rate limit restarts
    the travel-offset track."""
    script = Script(420, 0.92, math.radians(8.4), (
        Event("ATTITUDE.yaw", 3.448, 3.822, 68.12625647999914),
        Event("HEARTBEAT.HOLD", 3.541, math.inf),
        Event("FRAME.u_px", 5.287, 8.775, -1e9),
    ))
    played = run_script(script)
    assert violations(played) == []


def test_a_bearing_outside_the_view_is_no_sighting() -> None:
    """Seed 778: detections with a bearing of 24.5 rad through the acquisition fixed the dock axis
    and the filter's prior on it, and the run reported DOCKED 0.73 m from the pylon. A bearing
    outside the camera's half view is now no sighting: the run acquires on the true bearings."""
    script = Script(778, 0.82, math.radians(-11.1), (
        Event("FRAME.bearing", 2.656, 4.257, 24.494208932694697),
        Event("LOCAL_POSITION_NED.x", 3.293, 3.610, 100.0),
        Event("silence.LOCAL_POSITION_NED", 3.617, 3.812),
    ))
    played = run_script(script)
    assert violations(played) == []
    acquired = played.rig.log.first("acquired")
    assert played.rig.t_run0_s + acquired.t_s >= T0_S + 4.257  # after the garbage
