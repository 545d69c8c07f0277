"""The vision worker's CPU and its frames' age with each MJPEG reader, against the emulator's stream.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/stream_readers.py [--seconds 15]
        [--profile ideal realism] [--small-computer]

For each emulator profile (``ideal``: 25 new images/s; ``realism``: 30 parts/s carrying 12 new
images/s), the emulator runs with the rover parked 6 m before the pylon, and the runtime's vision
worker (:class:`lqd_hil.runtime.vision_worker.DetectionWorker`, segmentation included) reads its
``/stream.mjpg`` for ``--seconds`` s, once through FFmpeg (``CaptureSource``, what ``http://``
URLs used before) and once through :class:`lqd_hil.vision.mjpeg.MjpegSource`, one after the other.
Printed per reader: the worker process's CPU time per second of stream (all its threads, from
/proc), segmented frames per second, repeats the grabber set aside, parts skipped or not decoded
again (MJPEG reader) and the age of the newest sighting when the tick would take it (sampled every
50 ms: now - its receive time; p50 / p99). ``--small-computer``: the worker confined as in
``runtime_bench.py --small-computer`` (one core at 1/5 of its time, ``small_computer.py``), the
emulator outside.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from camera_viewers import cpu_seconds
from small_computer import confined

from lqd_hil.config import Config
from lqd_hil.runtime.session import emulator
from lqd_hil.runtime.vision_worker import DetectionWorker
from lqd_hil.vision.camera_model import CameraModel
from lqd_hil.vision.mjpeg import MjpegSource
from lqd_hil.vision.sources import CaptureSource


def measure(reader: str, url: str, seconds: float, small: bool) -> dict[str, float]:
    cfg = Config()
    camera = CameraModel.default()
    size = (camera.width, camera.height)
    make = {"ffmpeg": functools.partial(CaptureSource, url, size),
            "mjpeg": functools.partial(MjpegSource, url, size)}[reader]
    with confined() if small else contextlib.nullcontext():
        worker = DetectionWorker(make, cfg.vision, camera).start()
        try:
            t_end = time.monotonic() + 2.0  # start-up (imports, first frame) not counted
            while worker.frames == 0 and time.monotonic() < t_end + 20.0:
                time.sleep(0.05)
            assert worker.pid is not None
            cpu0, n0, t0 = cpu_seconds(worker.pid), worker.frames, time.monotonic()
            ages = []
            while time.monotonic() < t0 + seconds:
                time.sleep(0.05)
                s = worker.latest()
                if s is not None:
                    ages.append((time.monotonic() - s.t_capture_s) * 1e3)
            cpu1, n1, t1 = cpu_seconds(worker.pid), worker.frames, time.monotonic()
            stats = worker.stats()
        finally:
            worker.stop()
    a = np.asarray(ages)
    return {"cpu_ms_per_s": (cpu1 - cpu0) / (t1 - t0) * 1e3, "frames_per_s": (n1 - n0) / (t1 - t0),
            "repeated": stats.frames_repeated, "age_p50_ms": float(np.percentile(a, 50)),
            "age_p99_ms": float(np.percentile(a, 99))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--profile", nargs="+", default=["ideal", "realism"], choices=("ideal", "realism"))
    ap.add_argument("--small-computer", action="store_true")
    args = ap.parse_args()
    print(f"stream_readers: {args.seconds:g} s per reader, load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}"
          f"{', worker on one core at 1/5' if args.small_computer else ''}", flush=True)
    print(f"{'profile':<8} {'reader':<7} {'CPU ms/s':>9} {'frames/s':>9} {'repeats':>8} "
          f"{'age p50 ms':>11} {'age p99 ms':>11}")
    for profile in args.profile:
        with tempfile.TemporaryDirectory(prefix="lqd-readers-") as tmp, emulator(
                Path(tmp), ["--profile", profile, "--seed", "1", "--start-north=0", "--start-east=0",
                            "--pylon-north=6", "--pylon-east=0"]) as emu:
            for reader in ("ffmpeg", "mjpeg"):
                r = measure(reader, emu.camera_url, args.seconds, args.small_computer)
                print(f"{profile:<8} {reader:<7} {r['cpu_ms_per_s']:>9.1f} {r['frames_per_s']:>9.1f} "
                      f"{r['repeated']:>8d} {r['age_p50_ms']:>11.1f} {r['age_p99_ms']:>11.1f}",
                      flush=True)


if __name__ == "__main__":
    sys.exit(main())
