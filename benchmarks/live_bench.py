"""The live view's cost on a paced 20 Hz loop, without the emulator: tick compute and wake-up
lateness with and without the live view and a client connected.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/live_bench.py [--seconds 20] [--blocks 3]

The loop runs as the runtime's does (``realtime_python``, the thread under SCHED_FIFO 10 when
permitted, BLAS on one thread). Each tick: a control-sized computation (scipy's CARE on the
14-state augmented system's size, a few milliseconds here), a tick record built (as the runtime builds
one for the flight log) and, with the live view, offered to it. A vision thread offers a 640x480
camera frame with its detection 30 times a second. Blocks of ``--seconds`` alternate: without the
live view, then with it and a WebSocket client (``tests/live_client.py``) in a process of its own
subscribed to every channel, ``--blocks`` times each. Per arm: the tick's compute time (the
computation + record + offer, wall) and the lateness of its wake-up against the schedule,
p50 / p99 / max.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy.linalg import solve_continuous_are

from lqd_hil.flightlog.synthetic import synthetic_tick
from lqd_hil.runtime.live import LIVE_TOPICS, LiveOptions, LiveView
from lqd_hil.runtime.realtime import realtime_python, tick_thread_priority
from lqd_hil.sim.montecarlo import pin_blas_threads
from lqd_hil.vision.segmentation import Detection

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from live_client import client_process

DT_S = 0.05
SCHEDULING: set[str] = set()
N_STATES = 14


def _frame() -> np.ndarray:
    """A camera-like 640x480 frame: a sky-to-grass gradient and an orange cone."""
    img = np.zeros((480, 640, 3), np.uint8)
    img[:240] = np.linspace(235, 180, 240, dtype=np.uint8)[:, None, None]
    img[240:] = (70, 150, 80)
    cv2.fillPoly(img, [np.array([[300, 190], [275, 280], [325, 280]], np.int32)], (0, 110, 250))
    return img


def _vision(view: LiveView | None, stop: threading.Event) -> None:
    img = _frame()
    det = Detection(detected=True, bearing_rad=0.02, u_px=300.0, v_px=250.0, height_px=90.0,
                    range_m=3.0, confidence=0.95)
    t0 = time.monotonic()
    k = 0
    while not stop.wait(max(0.0, t0 + k / 30.0 - time.monotonic())):
        if view is not None:
            view.offer_frame(time.monotonic() - t0, k, img, det)
        k += 1


def _block(seconds: float, view: LiveView | None, seq0: int) -> dict[str, list[float]]:
    rng = np.random.default_rng(seq0)
    a = rng.standard_normal((N_STATES, N_STATES)) * 0.1 - np.eye(N_STATES)
    b = rng.standard_normal((N_STATES, 2))
    q, r = np.eye(N_STATES), np.eye(2)
    stop = threading.Event()
    vision = threading.Thread(target=_vision, args=(view, stop), daemon=True)
    vision.start()
    compute, late = [], []
    # as in the runtime: the other threads (vision, the live view's) exist before the loop's
    # thread gets SCHED_FIFO, so they keep the normal policy
    with tick_thread_priority(10) as sched:
        SCHEDULING.add(sched.description)
        t0 = time.monotonic()
        for k in range(round(seconds / DT_S)):
            t_sched = t0 + k * DT_S
            delay = t_sched - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            late.append((time.monotonic() - t_sched) * 1e3)
            start = time.perf_counter()
            solve_continuous_are(a, b, q, r)
            rec = synthetic_tick(seq0 + k, t_sched - t0, rng)
            if view is not None:
                view.offer(rec)
            compute.append((time.perf_counter() - start) * 1e3)
    stop.set()
    vision.join()
    return {"compute_ms": compute, "late_ms": late}


def _figures(v: list[float]) -> str:
    p50, p99 = np.percentile(v, [50, 99])
    return f"{p50:6.2f} / {p99:6.2f} / {max(v):6.2f}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=20.0, help="length of one block")
    p.add_argument("--blocks", type=int, default=3, help="blocks per arm")
    args = p.parse_args(argv)
    pin_blas_threads()
    load0 = os.getloadavg()
    arms: dict[str, dict[str, list[float]]] = {
        arm: {"compute_ms": [], "late_ms": []} for arm in ("without", "with")}
    received: dict[str, int] = {}
    dropped = 0
    print(f"live_bench: load average {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f} "
          f"({os.cpu_count()} cores), {args.blocks} x {args.seconds:g} s per arm", flush=True)
    with realtime_python():
        for i in range(args.blocks):
            for arm in ("without", "with"):
                if arm == "without":
                    got = _block(args.seconds, None, 100_000 * i)
                else:
                    got = _watched_block(args.seconds, 100_000 * i + 50_000, received)
                    dropped += int(got.pop("dropped")[0])
                for key, vals in got.items():
                    arms[arm][key] += vals
    print(f"loop thread: {', '.join(sorted(SCHEDULING))}")
    print("per tick (ms)                       p50 /    p99 /    max")
    for arm, figs in arms.items():
        print(f"  {arm:<7} live view: compute {_figures(figs['compute_ms'])}   "
              f"wake-up lateness {_figures(figs['late_ms'])}")
    d_compute = (np.percentile(arms["with"]["compute_ms"], 99)
                 - np.percentile(arms["without"]["compute_ms"], 99))
    d_late = np.percentile(arms["with"]["late_ms"], 99) - np.percentile(arms["without"]["late_ms"], 99)
    print(f"p99 growth with the live view: compute {d_compute:+.2f} ms, lateness {d_late:+.2f} ms "
          f"(target: compute <= +0.5 ms)")
    print(f"client received {received}; dropped {dropped}")
    load1 = os.getloadavg()
    print(f"load average at the end {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}")
    return 0


def _watched_block(seconds: float, seq0: int, received: dict[str, int]) -> dict[str, Any]:
    """A block with the live view and a subscribed client process; adds the client's counts."""
    with LiveView(LiveOptions(port=0)) as view:
        with client_process(view.url, lambda: view.subscribed() == set(LIVE_TOPICS)) as counts:
            got: dict[str, Any] = dict(_block(seconds, view, seq0))
        for topic, n in counts.items():
            received[topic] = received.get(topic, 0) + n
        got["dropped"] = [sum(view.close().dropped.values())]
    return got


if __name__ == "__main__":
    sys.exit(main())
