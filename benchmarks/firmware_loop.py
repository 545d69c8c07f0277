"""Firmware in the loop: how the host firmware tracks turn-rate and speed commands in the
emulator's physics, and how fast the pty and the physics socket are.

Starts ``python -m sitl --firmware firmware/build/lqd-fw`` (build it first: ``make -C firmware``),
connects with pymavlink over the firmware's pty as the runtime does (system 255), GUIDED, arms,
drives 3 s straight at the speed, then weaves ``r(t) = A sin(2 pi t / T)`` for each period T,
polling the emulator's /truth at ~20 Hz. Prints per T the fitted delivered gain g and lag tau of
the true yaw rate y(t) ~ g r(t - tau), the true speed, the MAVLink round trip over the pty
(PARAM_REQUEST_READ -> PARAM_VALUE) and the physics-socket ACT delivery delay from the record.

    PYTHONPATH=. python benchmarks/firmware_loop.py [--speed 0.3] [--amplitude 0.15]
        [--periods 4,2] [--param NAME=VALUE]...
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

import argparse
import json
import math
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink import mavutil

REPO = Path(__file__).resolve().parents[1]
M = mavutil.mavlink


def _truth(port: int) -> dict[str, Any]:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/truth", timeout=2) as r:
        return json.loads(r.read())


def fit_gain_lag(t: np.ndarray, y: np.ndarray, cmd: Any) -> tuple[float, float]:
    """Least-squares g, tau of y(t) ~ g cmd(t - tau) over tau in 0..0.5 s (10 ms grid)."""
    best = (math.inf, 0.0, 0.0)
    for tau in np.arange(0.0, 0.5, 0.01):
        c = cmd(t - tau)
        g = float(c @ y / (c @ c))
        res = float(np.sum((y - g * c) ** 2))
        if res < best[0]:
            best = (res, g, float(tau))
    return best[1], best[2]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--firmware", default=str(REPO / "firmware" / "build" / "lqd-fw"))
    ap.add_argument("--speed", type=float, default=0.3, help="m/s (thrust = speed / WP_SPEED)")
    ap.add_argument("--amplitude", type=float, default=0.15, help="rad/s")
    ap.add_argument("--periods", default="4,2", help="weave periods, s")
    ap.add_argument("--cycles", type=float, default=2.0, help="weave cycles per period")
    ap.add_argument("--param", action="append", default=[], help="firmware NAME=VALUE")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    periods = [float(p) for p in a.periods.split(",")]
    with tempfile.TemporaryDirectory(prefix="fw-bench-") as tmp:
        ready, record = Path(tmp) / "ready.json", Path(tmp) / "record.json"
        cmd = [sys.executable, "-m", "sitl", "--firmware", a.firmware, "--camera-port", "0",
               "--ready-file", str(ready), "--record", str(record), "--seed", str(a.seed),
               "--log-level", "WARNING", "--start-north", "-50",
               *[x for p in a.param for x in ("--param", p)]]
        proc = subprocess.Popen(cmd, cwd=REPO)
        try:
            deadline = time.monotonic() + 30
            while not ready.exists():
                if proc.poll() is not None or time.monotonic() > deadline:
                    print("emulator did not start", file=sys.stderr)
                    return 1
                time.sleep(0.02)
            info = json.loads(ready.read_text())
            result = run(info, a, periods)
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=10)
        rec = json.loads(record.read_text())
    print_report(a, periods, result, rec)
    return 0


def run(info: dict[str, Any], a: argparse.Namespace, periods: list[float]) -> dict[str, Any]:
    c = mavutil.mavlink_connection(info["serial_pty"], baud=115200, source_system=255,
                                   source_component=191)
    last_hb = [0.0]

    def pump(timeout_s: float = 0.0) -> Any:
        if time.monotonic() - last_hb[0] >= 1.0:
            c.mav.heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                 M.MAV_STATE_ACTIVE)
            last_hb[0] = time.monotonic()
        return c.recv_match(blocking=timeout_s > 0, timeout=timeout_s or None)

    def wait(kind: str, cond: Any = lambda m: True, timeout_s: float = 5.0) -> Any:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            m = pump(0.02)
            if m is not None and m.get_type() == kind and cond(m):
                return m
        raise TimeoutError(kind)

    wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1)
    # MAVLink round trip over the pty
    rtt_ms = []
    for _ in range(50):
        pump(0.02)  # spaced out, as the runtime's requests are: the firmware is asleep in poll()
        t0 = time.monotonic()
        c.mav.param_request_read_send(1, 1, b"WP_SPEED", -1)
        m = wait("PARAM_VALUE", lambda m: m.param_id == "WP_SPEED")
        rtt_ms.append((time.monotonic() - t0) * 1e3)
    wp_speed = float(m.param_value)
    for command, p in ((M.MAV_CMD_DO_SET_MODE, (1, 15)), (M.MAV_CMD_COMPONENT_ARM_DISARM, (1,))):
        c.mav.command_long_send(1, 1, command, 0, *p, *([0] * (7 - len(p))))
        ack = wait("COMMAND_ACK", lambda m, cmd=command: m.command == cmd)
        if ack.result != M.MAV_RESULT_ACCEPTED:
            raise RuntimeError(f"command {command} refused: {ack.result}")
    thrust = a.speed / wp_speed
    t_start = time.monotonic() + 3.0
    segments = [(t_start, 0.0, 0.0)]
    t = t_start
    for T in periods:
        segments.append((t, T, t + a.cycles * T))
        t += a.cycles * T
    t_end = t

    def command_at(tw: np.ndarray) -> np.ndarray:
        out = np.zeros_like(tw)
        for t0, T, t1 in segments[1:]:
            m = (tw >= t0) & (tw < t1)
            out[m] = a.amplitude * np.sin(2 * np.pi * (tw[m] - t0) / T)
        return out

    samples = []
    next_sp = next_truth = time.monotonic()
    while True:
        now = time.monotonic()
        if now >= t_end:
            break
        if now >= next_sp:
            r = float(command_at(np.array([now]))[0])
            c.mav.set_attitude_target_send(0, 1, 1, 131, [1.0, 0, 0, 0], 0, 0, r, thrust)
            next_sp += 0.05
        if now >= next_truth:
            tr = _truth(info["camera_port"])
            samples.append((time.monotonic(), tr["yaw_rate_ned_rad_s"], tr["speed_m_s"]))
            next_truth += 0.05
        pump(0.002)
    c.close()
    return {"samples": np.array(samples), "segments": segments, "command_at": command_at,
            "rtt_ms": np.array(rtt_ms), "wp_speed": wp_speed}


def print_report(a: argparse.Namespace, periods: list[float], res: dict[str, Any],
                 rec: dict[str, Any]) -> None:
    s = res["samples"]
    print(f"firmware in the loop: speed {a.speed} m/s (WP_SPEED {res['wp_speed']:g}), weave "
          f"amplitude {a.amplitude} rad/s, params {a.param or 'defaults'}")
    for t0, T, t1 in res["segments"][1:]:
        m = (s[:, 0] >= t0 + 0.5) & (s[:, 0] < t1)
        g, tau = fit_gain_lag(s[m, 0], s[m, 1], res["command_at"])
        print(f"  weave T = {T:4.1f} s: delivered gain {g:.3f}, lag {tau * 1e3:4.0f} ms, "
              f"true speed mean {np.mean(s[m, 2]):.3f} m/s (n={int(m.sum())})")
    t0 = res["segments"][0][0]
    m = (s[:, 0] >= t0 - 1.5) & (s[:, 0] < t0)
    print(f"  straight before the weave: true speed {np.mean(s[m, 2]):.3f} m/s; "
          f"peak speed over the run {np.max(s[:, 2]):.3f} m/s")
    rtt = res["rtt_ms"]
    print(f"  MAVLink round trip over the pty (PARAM_REQUEST_READ -> PARAM_VALUE, n={len(rtt)}): "
          f"median {np.median(rtt):.2f} ms, p95 {np.percentile(rtt, 95):.2f} ms, "
          f"max {np.max(rtt):.2f} ms")
    d = rec["stats"]["act_delay_ms"]
    st = rec["stats"]
    print(f"  physics socket: ACT {st['act']} in {rec['end_t_s']:.1f} s "
          f"({st['act'] / rec['end_t_s']:.1f}/s), SEN {st['sen'] / rec['end_t_s']:.1f}/s; ACT "
          f"delay above best: median {d['median']:.2f} ms, p95 {d['p95']:.2f} ms, "
          f"max {d['max']:.2f} ms; overruns {st['overruns']}, ACT timeouts {st['act_timeouts']}")


if __name__ == "__main__":
    raise SystemExit(main())
