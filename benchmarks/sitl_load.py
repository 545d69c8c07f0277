"""Load benchmark of the rover emulator: N clients, R setpoints/s in all, for D seconds.

Starts ``python -m sitl`` (real time) on free ports, connects N TCP clients (pymavlink), each asks
for ATTITUDE at 20 Hz and sends SET_ATTITUDE_TARGET at R/N per second. Telemetry delay of an
ATTITUDE message = receive time (unix clock) - the vehicle's time of that state
(SYSTEM_TIME's boot epoch + time_boot_ms). Prints median / p95 / max delay per 10 s window for
every client, and the emulator's overrun count. Usage:

    PYTHONPATH=. python benchmarks/sitl_load.py [--clients 5] [--rate 200] [--duration 60]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil

ML = mavutil.mavlink
REPO = Path(__file__).resolve().parents[1]


def client(url: str, idx: int, rate_hz: float, duration_s: float,
           out: dict[int, list[tuple[float, float]]], t0: float) -> None:
    m = mavutil.mavlink_connection(url, source_system=200 + idx, source_component=190)
    m.wait_heartbeat(timeout=10)
    m.mav.command_long_send(1, 1, ML.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 30, 50_000, 0, 0, 0, 0, 0)
    m.mav.command_long_send(1, 1, ML.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 2, 1_000_000, 0, 0, 0, 0,
                            0)
    boot_unix = None
    samples: list[tuple[float, float]] = []
    period = 1.0 / rate_hz
    next_sp = time.monotonic()
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        now = time.monotonic()
        if now >= next_sp:
            m.mav.set_attitude_target_send(0, 1, 1, 131, [1, 0, 0, 0], 0, 0, 0.05, 0.1)
            next_sp += period
        msg = m.recv_match(blocking=True, timeout=max(0.0, min(0.005, next_sp - now)))
        while msg is not None:
            rx = time.time()
            if msg.get_type() == "SYSTEM_TIME":
                boot_unix = msg.time_unix_usec / 1e6 - msg.time_boot_ms / 1000
            elif msg.get_type() == "ATTITUDE" and boot_unix is not None:
                samples.append((rx - t0, rx - (boot_unix + msg.time_boot_ms / 1000)))
            msg = m.recv_match(blocking=False)
    out[idx] = samples
    m.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--clients", type=int, default=5)
    ap.add_argument("--rate", type=float, default=200.0, help="setpoints/s over all clients")
    ap.add_argument("--duration", type=float, default=60.0, help="s")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    ready, record = tmp / "ready.json", tmp / "record.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl", "--tcp-port", "0", "--no-camera", "--prearm-delay", "0",
         "--ekf-delay", "0", "--ready-file", str(ready), "--record", str(record),
         "--log-level", "WARNING"], cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)))
    try:
        deadline = time.monotonic() + 20
        while not ready.exists():
            if time.monotonic() > deadline or proc.poll() is not None:
                raise SystemExit("emulator did not start")
            time.sleep(0.05)
        info = json.loads(ready.read_text())
        url = f"tcp:127.0.0.1:{info['tcp_port']}"
        # arm and enter GUIDED so that setpoints drive the controllers
        m = mavutil.mavlink_connection(url, source_system=250)
        m.wait_heartbeat(timeout=10)
        m.mav.command_long_send(1, 1, ML.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        m.mav.command_long_send(1, 1, ML.MAV_CMD_DO_SET_MODE, 0, 1, 15, 0, 0, 0, 0, 0)
        m.close()
        out: dict[int, list[tuple[float, float]]] = {}
        t0 = time.time()
        threads = [threading.Thread(target=client, args=(url, i, args.rate / args.clients,
                                                         args.duration, out, t0))
                   for i in range(args.clients)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        proc.terminate()
        proc.wait(10)
    rec = json.loads(record.read_text())
    print(f"sitl_load: {args.clients} clients, {args.rate:.0f} setpoints/s in all, "
          f"{args.duration:.0f} s; setpoints received {rec['stats']['setpoints']}, "
          f"overruns {rec['stats']['overruns']}")
    print("ATTITUDE telemetry delay (ms) per 10 s window, all clients pooled: "
          "median / p95 / max")
    allv = np.array([s for v in out.values() for s in v])
    for w0 in np.arange(0, args.duration, 10.0):
        sel = allv[(allv[:, 0] >= w0) & (allv[:, 0] < w0 + 10)][:, 1] * 1000
        if len(sel):
            print(f"  {w0:4.0f}-{w0 + 10:3.0f} s  n={len(sel):5d}  {np.median(sel):6.2f} / "
                  f"{np.percentile(sel, 95):6.2f} / {sel.max():6.2f}")
    first = allv[allv[:, 0] < 10][:, 1]
    last = allv[allv[:, 0] >= args.duration - 10][:, 1]
    growth_ms = 1000 * (np.median(last) - np.median(first))
    print(f"median delay first 10 s {np.median(first) * 1000:.2f} ms, last 10 s "
          f"{np.median(last) * 1000:.2f} ms (growth {growth_ms:+.2f} ms)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
