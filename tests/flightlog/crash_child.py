"""Child process of the SIGKILL test: writes a flight log at 20 Hz until it is killed.

Usage: python crash_child.py LOG.mcap. Prints "tick N" (flushed) after each queued tick; ticks
use the monotonic clock, which is shared by all processes on Linux, so the parent can compare
the last logged tick with the time of the kill.
"""

from __future__ import annotations

import os
import sys
import time

os.environ["MAVLINK20"] = "1"

import numpy as np
from flightlog_helpers import CONFIG, mavlink_packets

from lqd_hil.flightlog import FlightLogWriter
from lqd_hil.flightlog.synthetic import synthetic_jpeg, synthetic_tick


def main(path: str) -> None:
    rng = np.random.default_rng(11)
    jpeg = synthetic_jpeg(rng, 320, 240)
    packets = mavlink_packets(2)
    writer = FlightLogWriter(path, CONFIG, {"source": "crash-test"})
    period = 0.05
    t_next = time.monotonic()
    seq = 0
    while True:
        now = time.monotonic()
        writer.write_tick(synthetic_tick(seq, now, rng))
        writer.write_frame(now, seq, jpeg)
        for direction, data in packets:
            writer.write_mavlink(now, direction, data)
        print(f"tick {seq}", flush=True)
        seq += 1
        t_next += period
        time.sleep(max(0.0, t_next - time.monotonic()))


if __name__ == "__main__":
    main(sys.argv[1])
