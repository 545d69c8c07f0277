"""Cost of the link's per-tick calls on this machine: send_steering(), snapshot() and the heading
history's yaw_at() (2 s of 25 Hz ATTITUDE, a time 150 ms back: a frame's exposure).

Run: PYTHONPATH=. python benchmarks/bench_link.py [--n 5000]
A loopback TCP peer (raw pymavlink dialect) sends one rover heartbeat and drains everything sent.
Prints median and p99 in microseconds.
"""

from __future__ import annotations

import argparse
import os
import socket
import threading
import time

import numpy as np

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import all as mavlink

from lqd_hil.link import ArduPilotRover, MavlinkConnection


def peer(server: socket.socket, stop: threading.Event) -> None:
    client, _ = server.accept()
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    client.sendall(mavlink.MAVLink_heartbeat_message(10, 3, 1, 15, 4, 3).pack(mav))
    client.settimeout(0.1)
    while not stop.is_set():
        try:
            if not client.recv(65536):
                break
        except TimeoutError:
            continue
    client.close()


def timed(fn, n: int) -> np.ndarray:  # type: ignore[no-untyped-def]
    out = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter_ns()
        fn()
        out[i] = (time.perf_counter_ns() - t0) / 1e3
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=5000)
    args = ap.parse_args()
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    stop = threading.Event()
    th = threading.Thread(target=peer, args=(server, stop), daemon=True)
    th.start()
    with MavlinkConnection(f"tcp:127.0.0.1:{server.getsockname()[1]}") as conn:
        rover = ArduPilotRover(conn)
        rover.wait_heartbeat(5.0)
        rover.set_wp_speed(2.0)
        history = conn.history
        t_now = conn.now_s()
        for i in range(50):  # what the reader thread keeps of a 25 Hz stream
            history.add_attitude(t_now - 2.0 + 0.04 * i, 0.01 * i, 0.1, 40 * i)
        for name, fn in [
            ("send_steering", lambda: rover.send_steering(0.1, 0.3, 0.3)),
            ("snapshot", conn.snapshot),
            ("yaw_at", lambda: history.yaw_at(t_now - 0.15)),
        ]:
            us = timed(fn, args.n)
            print(f"{name:14s} n={args.n}  median {np.median(us):7.1f} us  "
                  f"p99 {np.percentile(us, 99):7.1f} us")
        print(f"dropped sends: {conn.status().dropped_sends}")
    stop.set()
    th.join(2.0)
    server.close()


if __name__ == "__main__":
    main()
