"""Helpers of the flight-log tests: seeded records, real MAVLink packets, a written run."""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from lqd_hil.flightlog import Event, FlightLogWriter, TickRecord, WriterOptions, WriterSummary
from lqd_hil.flightlog.synthetic import synthetic_jpeg, synthetic_tick

CONFIG = {"rate_hz": 20.0, "controller": "lqd", "q_diag": [1.0, 0.1, 5e-324, -0.0],
          "camera": {"hfov_rad": 1.0471975511965976, "width_px": 640}}


def mavlink_packets(n: int) -> list[tuple[str, bytes]]:
    """``n`` real MAVLink 2 packets alternating autopilot telemetry (rx) and setpoints (tx)."""
    ap = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    cc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    out: list[tuple[str, bytes]] = []
    for i in range(n):
        if i % 2 == 0:
            msg = ap.attitude_encode(i * 50, 0.0, 0.0, 0.01 * i, 0.0, 0.0, 0.02)
            out.append(("rx", bytes(msg.pack(ap))))
        else:
            msg = cc.set_attitude_target_encode(i * 50, 1, 1, 131, [1, 0, 0, 0], 0, 0, 0.05, 0.3)
            out.append(("tx", bytes(msg.pack(cc))))
    return out


@dataclass
class WrittenLog:
    path: Path
    ticks: list[TickRecord]
    events: list[Event]
    packets: list[tuple[float, float, str, bytes]]
    jpegs: list[tuple[float, int, bytes]]
    summary: WriterSummary


def write_run(path: Path, n_ticks: int, seed: int, *, options: WriterOptions | None = None,
              frames: bool = True) -> WrittenLog:
    """Write a synthetic 20 Hz run of ``n_ticks`` ticks (simulation clock from 0)."""
    rng = np.random.default_rng(seed)
    opts = options or WriterOptions(frame_decimation=4)
    ticks, events, packets, jpegs = [], [], [], []
    raw = mavlink_packets(2 * n_ticks)
    jpeg = synthetic_jpeg(rng, 160, 120) if frames else b""
    with FlightLogWriter(path, CONFIG, {"source": "test", "seed": seed}, t0_s=0.0,
                         options=opts) as w:
        for i in range(n_ticks):
            t = 0.05 * i
            rec = synthetic_tick(i, t, rng, t_wall_s=1.7e9 + t,
                                 phase="search" if i < n_ticks // 2 else "approach")
            assert w.write_tick(rec)
            ticks.append(rec)
            for k in (2 * i, 2 * i + 1):
                direction, data = raw[k]
                assert w.write_mavlink(t, direction, data, t_wall_s=1.7e9 + t)
                packets.append((t, 1.7e9 + t, direction, data))
            if frames:
                if w.write_frame(t, i, jpeg):
                    jpegs.append((t, i, jpeg))
            if i == n_ticks // 2:
                ev = Event(t_s=t, kind="phase_change", phase="approach", reason="target_acquired",
                           detail={"bearing_rad": 0.1})
                assert w.write_event(ev)
                events.append(ev)
        ev = Event(t_s=0.05 * n_ticks, kind="failsafe", phase="hold", reason="target_lost",
                   detail=None)
        w.write_event(ev)
        events.append(ev)
        summary = w.close("docked", "inside the stopping zone")
    return WrittenLog(path, ticks, events, packets, jpegs, summary)
