"""A scripted hostile autopilot and camera for the Runtime, and the oracle every run must pass.

:func:`make_script` draws a :class:`Script` from a seed (``random.Random(seed)``): where the pylon
stands and a handful of hostile :class:`Event` s at random moments of the run (start-up,
acquisition, approach, stopping zone): garbage, NaN, +-inf, huge and impossible values in ATTITUDE,
VFR_HUD, LOCAL_POSITION_NED and HEARTBEAT, silences of each stream and of everything, COMMAND_ACK
refusals, commands acknowledged and never executed, PARAM_VALUE garbage, camera detections
missing or with junk bearings and sizes, stale frames, slow ticks, a failing write, a mode change
or disarm by the autopilot itself, a stop signal. :func:`run_script` plays it on the simulated
rig of :mod:`runtime_fakes` (the real Runtime, ArduPilotRover and docking core) and
:func:`violations` checks the oracle (see :func:`violations`; docs/runtime_tests.md).

Replay one script: ``LQD_FUZZ_SEED=1234 pytest tests/runtime/test_runtime_fuzz.py -k replay -s``,
or ``python benchmarks/fuzz_runtime.py --seed 1234 --scripts 1 --verbose``.
"""

from __future__ import annotations

import math
import random
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from runtime_fakes import (
    INF,
    MODE_GUIDED,
    MODE_HOLD,
    MODE_MANUAL,
    T0_S,
    Rig,
    SimulationOverrun,
    Tamper,
    World,
    make_rig,
)

from lqd_hil.config import Config
from lqd_hil.docking import EXIT_CODES, Phase
from lqd_hil.link.ardupilot import (
    DEFAULT_MESSAGE_RATES_HZ,
    DEFAULT_RATE_WINDOW_S,
    MIN_MESSAGE_RATES_HZ,
)
from lqd_hil.runtime.runner import RunOutcome
from lqd_hil.vision.segmentation import Detection

#: The configuration of the fuzzed runs: the defaults, with start-up and run timeouts short enough
#: that a thousand runs take minutes (the pylon stands 0.8-1.3 m away, so a docking is ~4 s). Each
#: script's run starts the filter at the pylon's true range (:func:`config_of`), as a user sets
#: ``estimator.initial_range_m`` to where they put the rover: a straight-on approach hardly
#: observes the range from bearings, so a wrong prior is a docking short or long, not a fault.
FUZZ_CONFIG = Config().replace(
    link={"connect_timeout_s": 3.0, "mode_timeout_s": 2.0, "arm_timeout_s": 2.0},
    runtime={"wait_target_timeout_s": 3.0},
    docking={"max_duration_s": 7.0},
)

# ---- the oracle's limits, from the config and the documented design (not from the code) ----------
#: docs/runtime.md: the link clamps the speed it computes a turn rate with to 3 x the design speed.
SPEED_LIMIT_FACTOR = 3.0
#: A DOCKED is real when the rover's front axle is within this of the pylon (the stop range plus
#: 0.3 m, the spread of the estimated range at the stop over the end-to-end dockings) ...
DOCK_SLACK_M = 0.3
#: ... and the pylon is in front of it (within this of the heading; the e2e dockings' check) or
#: the front axle is over the pylon's base (closer than its radius, where a bearing means nothing:
#: an overshoot of a few millimetres, not a dock beside the pylon).
DOCK_IN_FRONT_RAD = math.radians(45.0)
PYLON_RADIUS_M = 0.1
#: ArduPilotRover's heartbeat confirmation after GUIDED / arming (its ``confirm_timeout_s``), and
#: its PARAM_VALUE reads at start-up: WP_SPEED and 4 optional parameters 3 x 1 s, 2 GCS ids 1 x 1 s.
CONFIRM_S = 3.0
PARAM_READS_S = (5 * 3 + 2) * 1.0
ACK_S, REASON_GRACE_S = 1.0, 0.3

PHASE_WINDOWS_S = {  # when an event may start, seconds after the world's t0 (docs/runtime_tests.md)
    "startup": (0.0, 3.3),
    "acquisition": (3.2, 3.7),
    "approach": (3.7, 5.0),
    "zone": (4.5, 7.5),
}

HOSTILE_FLOATS = (math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e9, -1e9, 1e4, -1e4, 100.0,
                  -100.0, 0.0, -0.0)


@dataclass(frozen=True, slots=True)
class Event:
    """One hostile act: ``kind`` from ``t0_s`` to ``t1_s`` (seconds after the world's t0; inf:
    to the end) with ``value`` (a number, a mode, a result ... as the kind needs)."""

    kind: str
    t0_s: float
    t1_s: float
    value: Any = None

    def __str__(self) -> str:
        v = "" if self.value is None else f" = {self.value!r}"
        return f"{self.kind}{v} @ [{self.t0_s:.3f}, {self.t1_s:.3f})"


@dataclass(frozen=True, slots=True)
class Script:
    seed: int
    pylon_range_m: float
    pylon_bearing_rad: float  # from the rover's initial heading, positive clockwise (east)
    events: tuple[Event, ...]

    def describe(self) -> str:
        head = (f"seed {self.seed}: pylon {self.pylon_range_m:.2f} m at "
                f"{math.degrees(self.pylon_bearing_rad):+.1f} deg")
        return "\n  ".join([head, *map(str, self.events)])


def _float(rng: random.Random, plausible: float) -> float:
    """A hostile float: from the pool, or a random number up to 50x ``plausible`` either side."""
    if rng.random() < 0.6:
        return rng.choice(HOSTILE_FLOATS)
    return rng.uniform(-50.0, 50.0) * plausible


def _window(rng: random.Random) -> tuple[float, float]:
    a, b = PHASE_WINDOWS_S[rng.choice(tuple(PHASE_WINDOWS_S))]
    t0 = rng.uniform(a, b)
    r = rng.random()
    length = rng.uniform(0.02, 0.6) if r < 0.5 else rng.uniform(0.6, 5.0) if r < 0.8 else INF
    return t0, t0 + length


_TELEMETRY_FIELDS = {  # field -> plausible magnitude
    "ATTITUDE.yaw": math.pi, "ATTITUDE.yawspeed": 1.0,
    "VFR_HUD.groundspeed": 0.3, "VFR_HUD.heading": 180.0,
    "LOCAL_POSITION_NED.x": 2.0, "LOCAL_POSITION_NED.y": 2.0,
    "LOCAL_POSITION_NED.vx": 0.3, "LOCAL_POSITION_NED.vy": 0.3,
}
_STREAMS = ("ATTITUDE", "VFR_HUD", "LOCAL_POSITION_NED", "HEARTBEAT", "FRAME")
_ACK_RESULTS = ("FAILED", "DENIED", "TEMPORARILY_REJECTED", "UNSUPPORTED", "IN_PROGRESS", "drop")


def _event(rng: random.Random) -> Event:
    t0, t1 = _window(rng)
    kind = rng.choice(("telemetry", "telemetry", "telemetry", "heartbeat", "silence", "silence",
                       "link", "ack", "ignore", "param", "frame", "frame", "stall", "autopilot",
                       "telemetry", "heartbeat", "silence", "frame", "autopilot") + ("signal",)
                      * (rng.random() < 0.2))
    if kind == "telemetry":
        name = rng.choice(tuple(_TELEMETRY_FIELDS))
        value: Any = _float(rng, _TELEMETRY_FIELDS[name])
        if name == "VFR_HUD.heading":  # int16 on the wire
            value = rng.choice((-32768, 32767, 360, 720, -1, -720, rng.randint(-32768, 32767)))
        return Event(name, t0, t1, value)
    if kind == "heartbeat":
        what = rng.choice(("HOLD", "MANUAL", "disarmed", "mode 99"))
        return Event(f"HEARTBEAT.{what}", t0, t1)
    if kind == "silence":
        return Event(f"silence.{rng.choice(_STREAMS)}", t0, t1)
    if kind == "link":
        return Event(rng.choice(("blackout", "cable_out", "write_failure")), t0,
                     min(t1, t0 + rng.uniform(0.1, 8.0)))
    if kind == "ack":
        return Event("COMMAND_ACK", t0, t1, rng.choice(_ACK_RESULTS))
    if kind == "ignore":
        return Event(f"ignore.{rng.choice(('GUIDED', 'arm', 'HOLD'))}", t0, t1)
    if kind == "param":
        return Event("PARAM_VALUE", t0, t1, rng.choice((math.nan, math.inf, -math.inf, -1.0, 0.0,
                                                         1e-6, 0.05, 1e30, 3.4e38)))
    if kind == "frame":
        what = rng.choice(("missing", "bearing", "size", "u_px", "confidence", "stale"))
        value = {"missing": None, "bearing": _float(rng, 0.5), "size": _float(rng, 1.5),
                 "u_px": _float(rng, 320.0), "confidence": _float(rng, 1.0),
                 "stale": rng.uniform(0.1, 2.0)}[what]
        return Event(f"FRAME.{what}", t0, t1, value)
    if kind == "stall":
        return Event("stall", t0, t0, (rng.randint(1, 15), rng.uniform(0.06, 0.6)))
    if kind == "autopilot":
        return Event(rng.choice(("mode HOLD", "mode MANUAL", "disarm")), t0, t0)
    return Event("signal", t0, t0)


def make_script(seed: int) -> Script:
    """The hostile script of ``seed`` (1-4 events)."""
    rng = random.Random(seed)
    pylon = rng.uniform(0.8, 1.3)
    bearing = math.radians(rng.uniform(-15.0, 15.0))
    events = tuple(sorted((_event(rng) for _ in range(rng.randint(1, 4))), key=lambda e: e.t0_s))
    return Script(seed, pylon, bearing, events)


# ---- the script on the rig -----------------------------------------------------------------------

_MAV_RESULT = {"FAILED": 4, "DENIED": 2, "TEMPORARILY_REJECTED": 1, "UNSUPPORTED": 3,
               "IN_PROGRESS": 5}
_MODES = {"GUIDED": MODE_GUIDED, "HOLD": MODE_HOLD, "MANUAL": MODE_MANUAL}


def _set_field(name: str, value: Any) -> Callable[[Any], Any]:
    def fn(msg: Any) -> Any:
        setattr(msg, name, value)
        return msg
    return fn


def _heartbeat_lie(what: str) -> Callable[[Any], Any]:
    def fn(msg: Any) -> Any:
        if what == "disarmed":
            msg.base_mode &= ~128
        else:
            msg.custom_mode = _MODES.get(what, 99)
        return msg
    return fn


def _frame(what: str, value: Any) -> Callable[[Detection], Detection]:
    def fn(det: Detection) -> Detection:
        if what == "missing":
            return Detection(detected=False)
        if not det.detected:
            return det
        key = {"bearing": "bearing_rad", "size": "range_m", "u_px": "u_px",
               "confidence": "confidence"}[what]
        return replace(det, **{key: value})
    return fn


def _toggle(t0: float, t1: float, on: Callable[[World], None],
            off: Callable[[World], None]) -> list[tuple[float, Callable[[World], None]]]:
    out = [(t0, on)]
    if t1 < INF:
        out.append((t1, off))
    return out


@dataclass(slots=True)
class Played:
    """A script played: the rig, its outcome or the exception, and what the autopilot reported
    of WP_SPEED (the thrust scale the commands are checked against)."""

    script: Script
    rig: Rig
    outcome: RunOutcome | None
    error: str | None
    wp_speeds: list[float] = field(default_factory=list)
    stall_s: float = 0.0


def config_of(script: Script) -> Config:
    """:data:`FUZZ_CONFIG` with the filter's prior range at the script's pylon."""
    return FUZZ_CONFIG.replace(estimator={"initial_range_m": round(script.pylon_range_m, 3)})


def build(script: Script, cfg: Config | None = None) -> tuple[Rig, list[float], float]:
    """The rig of ``script``: the world's hooks and windows from its events; the list the
    reported WP_SPEED values will be appended to; the scripted stall time."""
    cfg = config_of(script) if cfg is None else cfg
    world: dict[str, Any] = {"pylon_north_m": script.pylon_range_m * math.cos(script.pylon_bearing_rad),
                             "pylon_east_m": script.pylon_range_m * math.sin(script.pylon_bearing_rad)}
    tamper: list[Tamper] = []
    actions: list[tuple[float, Callable[[World], None]]] = []
    windows: dict[str, list[Any]] = {"blackout": [], "cable_out": [], "slow_frames": []}
    stalls: list[tuple[float, int, float]] = []
    wp_speeds: list[float] = []
    stop_at: float | None = None
    for e in script.events:
        a, b = T0_S + e.t0_s, T0_S + e.t1_s
        kind = e.kind
        if kind in _TELEMETRY_FIELDS:
            message, fname = kind.split(".")
            tamper.append(Tamper(message, a, b, _set_field(fname, e.value)))
        elif kind.startswith("HEARTBEAT."):
            tamper.append(Tamper("HEARTBEAT", a, b, _heartbeat_lie(kind.split(".", 1)[1])))
        elif kind.startswith("silence."):
            tamper.append(Tamper(kind.split(".", 1)[1], a, b, lambda _m: None))
        elif kind in ("blackout", "cable_out"):
            windows[kind].append((a, b))
        elif kind == "write_failure":
            world["write_failure_at_s"] = a
            world["reconnect_after_s"] = e.t1_s - e.t0_s
        elif kind == "COMMAND_ACK":
            fn = (lambda _m: None) if e.value == "drop" else _set_field("result", _MAV_RESULT[e.value])
            tamper.append(Tamper("COMMAND_ACK", a, b, fn))
        elif kind.startswith("ignore."):
            what = kind.split(".", 1)[1]
            if what == "arm":
                actions += _toggle(a, b, lambda w: setattr(w, "ignore_arm", True),
                                   lambda w: setattr(w, "ignore_arm", False))
            else:
                m = _MODES[what]
                actions += _toggle(a, b, lambda w, m=m: w.ignore_modes.add(m),
                                   lambda w, m=m: w.ignore_modes.discard(m))
        elif kind == "PARAM_VALUE":
            def lie(msg: Any, v: float = e.value) -> Any:
                msg.param_value = v
                pid = msg.param_id
                if (pid.decode() if isinstance(pid, bytes) else pid).rstrip("\x00") == "WP_SPEED":
                    wp_speeds.append(v)
                return msg
            tamper.append(Tamper("PARAM_VALUE", a, b, lie))
        elif kind == "FRAME.stale":
            windows["slow_frames"].append((a, b, e.value))
        elif kind.startswith("FRAME."):
            tamper.append(Tamper("FRAME", a, b, _frame(kind.split(".", 1)[1], e.value)))
        elif kind == "stall":
            stalls.append((a, *e.value))
        elif kind.startswith("mode "):
            m = _MODES[kind.split()[1]]
            actions.append((a, lambda w, m=m: setattr(w, "mode", m)))
        elif kind == "disarm":
            actions.append((a, lambda w: setattr(w, "armed", False)))
        elif kind == "signal":
            stop_at = a
        else:
            raise ValueError(f"unknown event kind {kind!r}")
    bound = run_time_bound_s(cfg, sum(n * s for _, n, s in stalls))
    rig = make_rig(cfg, stop_at_s=stop_at, tamper=tamper, actions=actions,
                   max_duration_s=bound + 60.0, **windows, **world)
    for t, n, s in stalls:
        rig.conn.stall(t, n, s)
    return rig, wp_speeds, sum(n * s for _, n, s in stalls)


def run_script(script: Script, cfg: Config | None = None) -> Played:
    """Play ``script``; an exception (a traceback, or the world's :class:`SimulationOverrun`)
    is kept as text, not raised."""
    rig, wp_speeds, stall_s = build(script, cfg)
    try:
        out: RunOutcome | None = rig.run()
        error = None
    except (Exception, SimulationOverrun):
        out, error = None, traceback.format_exc()
    return Played(script, rig, out, error, wp_speeds, stall_s)


# ---- the oracle ----------------------------------------------------------------------------------


def run_time_bound_s(cfg: Config, stall_s: float = 0.0) -> float:
    """The longest a run may take (s of simulated time), from the configured timeouts: start-up
    (opening the link, the first heartbeat, the rate requests and their measurement, the
    parameter reads, GUIDED and arming with their confirmation) then WAIT_TARGET, the docking
    run and its second of terminal ticks, waiting for a lost link, plus the scripted slow ticks."""
    lc, dt = cfg.link, cfg.controller.dt_s
    per_request = ACK_S + REASON_GRACE_S
    rate_requests = 0
    for name, hz in DEFAULT_MESSAGE_RATES_HZ.items():
        floor = min(MIN_MESSAGE_RATES_HZ.get(name, min(hz, 1.0)), hz)
        rate_requests += 1 + max(0, math.ceil(math.log2(hz / floor)))
    startup = ((lc.connect_timeout_s + 0.5) + lc.connect_timeout_s
               + rate_requests * per_request + DEFAULT_RATE_WINDOW_S + lc.link_timeout_s
               + PARAM_READS_S
               + lc.mode_timeout_s + per_request + CONFIRM_S
               + lc.arm_timeout_s + per_request + CONFIRM_S)
    run = (cfg.runtime.wait_target_timeout_s + cfg.docking.max_duration_s + 1.0 + 3 * dt
           + lc.link_timeout_s + lc.connect_timeout_s)
    return startup + run + stall_s


def command_limits(cfg: Config, wp_speed_m_s: float) -> tuple[float, float]:
    """(largest |turn rate| rad/s, largest thrust) a setpoint may have: full steering at the speed
    limit (``SPEED_LIMIT_FACTOR`` V_s), and the design speed over WP_SPEED (at most 1)."""
    v = cfg.vehicle
    rate = SPEED_LIMIT_FACTOR * v.design_speed_m_s * math.tan(v.max_steer_rad) / v.wheelbase_m
    return rate, min(1.0, v.design_speed_m_s / wp_speed_m_s)


def true_bearing_rad(world: World) -> float:
    """Where the pylon is seen from the rover's heading (rad, 0 = straight ahead)."""
    return world.bearing_left_rad()


def violations(p: Played) -> list[str]:
    """What the run broke of the oracle (its limits from the run's config):

    (a) never a false DOCKED: DOCKED only with the true range <= ``stop_range_m`` +
        ``DOCK_SLACK_M`` and the pylon within ``DOCK_IN_FRONT_RAD`` of the heading (or the front
        axle within ``PYLON_RADIUS_M`` of it);
    (b) every SET_ATTITUDE_TARGET finite, |turn rate| and thrust within :func:`command_limits`
        (at the smallest WP_SPEED the autopilot reported: the largest thrust allowed);
    (c) the run ends with a stop setpoint then HOLD requested, at the same instant (delivered or
        not: when the link is down at the end they are attempted, their fate recorded), and no
        driving setpoint from the first tick in a terminal phase on; a run that never heard a
        heartbeat has no vehicle to address and sends nothing at all;
    (d) no hang: the run ends within :func:`run_time_bound_s` (the world's ``SimulationOverrun``
        must never fire);
    (e) no traceback: an outcome with a known reason and its own exit code (not 1).
    """
    bad: list[str] = []
    if p.error is not None:
        return [f"(e/d) raised:\n{p.error}"]
    out, rig = p.outcome, p.rig
    assert out is not None
    w, conn, cfg = rig.world, rig.conn, rig.cfg
    # (e)
    if (out.phase, out.reason) not in EXIT_CODES or out.exit_code == 1:
        bad.append(f"(e) outcome without its exit code: {out.phase} {out.reason}")
    # (a)
    if out.phase == Phase.DOCKED:
        r, b = w.range_m(), true_bearing_rad(w)
        if r > cfg.docking.stop_range_m + DOCK_SLACK_M or (abs(b) > DOCK_IN_FRONT_RAD
                                                            and r > PYLON_RADIUS_M):
            bad.append(f"(a) false DOCKED: true range {r:.2f} m, pylon at {math.degrees(b):+.0f} deg")
    # (b)
    wp = min([v for v in [w.params["WP_SPEED"], *p.wp_speeds] if math.isfinite(v) and v > 0])
    max_rate, max_thrust = command_limits(cfg, wp)
    for s in conn.setpoints():
        assert s.yaw_rate_ned_rad_s is not None and s.thrust is not None
        if not (math.isfinite(s.yaw_rate_ned_rad_s) and math.isfinite(s.thrust)):
            bad.append(f"(b) non-finite setpoint {s}")
        elif abs(s.yaw_rate_ned_rad_s) > max_rate + 1e-6 or not (-1e-9 <= s.thrust <= max_thrust + 1e-6):
            bad.append(f"(b) setpoint beyond the limits (|rate| <= {max_rate:.3f}, thrust <= "
                       f"{max_thrust:.3f}): {s}")
    # (c)
    if not w.heartbeat_times or conn.target_system is None:
        if conn.sent:
            bad.append(f"(c) sent without a vehicle heartbeat: {conn.sent[:3]}")
    else:
        last = conn.sent[-2:]
        if len(last) < 2 or not last[0].is_stop or last[1].mode_requested != MODE_HOLD \
                or last[0].t_s != last[1].t_s:
            bad.append(f"(c) does not end with stop then HOLD: {conn.sent[-3:]}")
        ticks = rig.log.ticks
        first = next((i for i, t in enumerate(ticks) if Phase(t.phase).terminal), None)
        if first is not None:
            # A slow tick sends its setpoint after its stall, at the next tick's start: on the
            # wire, nothing driving strictly after the first terminal tick began; in the ticks,
            # only stops from it on.
            t_term = rig.t_run0_s + ticks[first].t_s
            late = [s for s in conn.setpoints() if s.t_s > t_term + 1e-9 and s.is_driving]
            late_ticks = [t for t in ticks[first:]
                          if t.sent is not None and (t.sent["thrust"] != 0.0
                                                     or t.sent["yaw_rate_ned_rad_s"] != 0.0)]
            if late or late_ticks:
                bad.append(f"(c) driving after the run ended ({t_term:.3f}): {late[:3]} "
                           f"{late_ticks[:1]}")
    # (d)
    took = w.clock.t - T0_S
    bound = run_time_bound_s(cfg, p.stall_s)
    if took > bound:
        bad.append(f"(d) took {took:.1f} s of simulated time, bound {bound:.1f} s")
    return bad


def reason_of(p: Played) -> str:
    if p.outcome is None:
        return "raised"
    return f"{p.outcome.phase}/{p.outcome.reason}"



def check_seed(seed: int) -> tuple[str, list[str]]:
    """The script of ``seed`` described and what its run broke of the oracle (for a worker
    process: plain data in and out)."""
    played = run_script(make_script(seed))
    try:
        return played.script.describe(), violations(played)
    except Exception:  # the oracle's own assertions: still name the seed
        return played.script.describe(), [f"the oracle raised:\n{traceback.format_exc()}"]
