"""Cost of flight logging per 20 Hz tick, against the 50 ms tick budget.

Runs a paced 20 Hz loop that logs what the runtime logs each tick: one TickRecord, four raw
MAVLink packets (telemetry in, setpoint out) and, in the frame scenarios, the camera frame
(decimated 1 in 4). Measures on the tick thread the time to build the record and to enqueue
everything, and on the writer thread its CPU time (JSON, compression, base64, file writes).

    PYTHONPATH=. python benchmarks/flightlog_bench.py [--seconds 10] [--compression zstd]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import tempfile
import time

os.environ["MAVLINK20"] = "1"

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from threadpoolctl import threadpool_limits

from lqd_hil.flightlog import FlightLog, FlightLogWriter, TickRecord, WriterOptions
from lqd_hil.flightlog.synthetic import synthetic_jpeg, synthetic_tick

TICK_S = 0.05


def _packets() -> list[tuple[str, bytes]]:
    ap = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    cc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    return [
        ("rx", bytes(ap.attitude_encode(1000, 0.01, 0.02, 1.2, 0.0, 0.0, 0.05).pack(ap))),
        ("rx", bytes(ap.vfr_hud_encode(0.3, 0.3, 70, 30, 0.0, 0.0).pack(ap))),
        ("rx", bytes(ap.local_position_ned_encode(1000, 1.0, 2.0, 0.0, 0.3, 0.0, 0.0).pack(ap))),
        ("tx", bytes(cc.set_attitude_target_encode(1000, 1, 1, 131, [1, 0, 0, 0], 0, 0, 0.05,
                                                   0.3).pack(cc))),
    ]


class _NullWriter:
    """Baseline: same calls, nothing queued; shows what the machine itself adds (jitter)."""

    def __init__(self) -> None:
        self.items: list[object] = []

    def write_tick(self, rec: TickRecord) -> bool:
        self.items.append(rec)
        return True

    def write_mavlink(self, t_s: float, direction: str, data: bytes) -> bool:
        self.items.append(data)
        return True

    def write_frame(self, t_s: float, frame_id: int, image: object) -> bool:
        return True


def run(name: str, seconds: float, frame: object | None, compression: str,
        out_dir: str, baseline: bool = False) -> dict[str, float]:
    rng = np.random.default_rng(1)
    n = round(seconds / TICK_S)
    template = [synthetic_tick(i, 0.0, rng) for i in range(64)]
    kwargs = [{f.name: getattr(r, f.name) for f in dataclasses.fields(TickRecord)}
              for r in template]
    packets = _packets()
    path = os.path.join(out_dir, f"{name}.mcap")
    opts = WriterOptions(compression=compression, frame_decimation=4)
    writer: FlightLogWriter | _NullWriter
    if baseline:
        writer = _NullWriter()
    else:
        writer = FlightLogWriter(path, {"bench": True}, {"source": "benchmark"}, options=opts)
    build_us, enqueue_us = [], []
    t_next = time.monotonic()
    for i in range(n):
        now = time.monotonic()
        kw = kwargs[i % len(kwargs)]
        t0 = time.perf_counter_ns()
        rec = TickRecord(**{**kw, "seq": i, "t_s": now, "t_wall_s": time.time()})
        t1 = time.perf_counter_ns()
        writer.write_tick(rec)
        for direction, data in packets:
            writer.write_mavlink(now, direction, data)
        if frame is not None:
            writer.write_frame(now, i, frame)
        t2 = time.perf_counter_ns()
        build_us.append((t1 - t0) / 1e3)
        enqueue_us.append((t2 - t1) / 1e3)
        t_next += TICK_S
        time.sleep(max(0.0, t_next - time.monotonic()))
    enq = statistics.median(enqueue_us)
    build = statistics.median(build_us)
    if isinstance(writer, _NullWriter):
        return {"ticks": n, "build_med_us": build, "enqueue_med_us": enq,
                "enqueue_p99_us": float(np.percentile(enqueue_us, 99)),
                "enqueue_max_us": max(enqueue_us), "writer_cpu_per_tick_us": 0.0,
                "total_pct_budget": (build + enq) / (TICK_S * 1e6) * 100, "bytes_per_s": 0.0,
                "dropped": 0, "close_ms": 0.0}
    t_close = time.perf_counter()
    summary = writer.close("benchmark", name)
    close_ms = (time.perf_counter() - t_close) * 1e3
    log = FlightLog.open(path)
    assert len(log.ticks) == n, "benchmark lost ticks"
    writer_us = summary.writer_cpu_s / n * 1e6
    return {
        "ticks": n,
        "build_med_us": build,
        "enqueue_med_us": enq,
        "enqueue_p99_us": float(np.percentile(enqueue_us, 99)),
        "enqueue_max_us": max(enqueue_us),
        "writer_cpu_per_tick_us": writer_us,
        "total_pct_budget": (build + enq + writer_us) / (TICK_S * 1e6) * 100,
        "bytes_per_s": summary.bytes_mcap / seconds,
        "dropped": sum(summary.dropped.values()),
        "close_ms": close_ms,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="duration per scenario, s")
    ap.add_argument("--compression", default="zstd", choices=["zstd", "lz4", "none"])
    args = ap.parse_args()
    rng = np.random.default_rng(2)
    jpeg = synthetic_jpeg(rng, 640, 480)
    array = np.clip(rng.normal(110, 25, (480, 640, 3)), 0, 255).astype(np.uint8)
    print(f"flight-log cost per 20 Hz tick ({args.seconds:g} s per scenario, "
          f"compression {args.compression}, 4 MAVLink packets per tick, frames 1 in 4, "
          f"JPEG 640x480 {len(jpeg) // 1024} KiB); medians unless stated")
    header = (f"{'scenario':<14}{'build us':>9}{'enqueue us':>11}{'p99 us':>8}{'max us':>8}"
              f"{'writer CPU us':>14}{'% of 50 ms':>11}{'kB/s':>8}{'dropped':>8}")
    print(header)
    with threadpool_limits(1), tempfile.TemporaryDirectory() as tmp:
        for name, frame, baseline in (("baseline", jpeg, True), ("no frames", None, False),
                                      ("jpeg frames", jpeg, False),
                                      ("array frames", array, False)):
            r = run(name, args.seconds, frame, args.compression, tmp, baseline)
            print(f"{name:<14}{r['build_med_us']:>9.1f}{r['enqueue_med_us']:>11.1f}"
                  f"{r['enqueue_p99_us']:>8.1f}{r['enqueue_max_us']:>8.0f}"
                  f"{r['writer_cpu_per_tick_us']:>14.1f}{r['total_pct_budget']:>10.2f}%"
                  f"{r['bytes_per_s'] / 1e3:>8.1f}{r['dropped']:>8}")
    print("build: TickRecord construction with validation (tick thread); enqueue: write_tick + "
          "4 x write_mavlink + write_frame (tick thread); writer CPU: writer-thread CPU time / "
          "ticks; % of 50 ms = (build + enqueue + writer CPU) / 50 ms; baseline: the same loop "
          "appending to a list instead of logging (its max is the machine's own jitter)")


if __name__ == "__main__":
    main()
