"""Render speed of the emulator's synthetic camera (sitl.camera) at 640x480 on one core.

Prints the median time per frame of render() and render_jpeg() for a far (5 m), a near (1 m) and
a very near (0.3 m, clipped) pylon, with the default scene (10 clutter objects).

    PYTHONPATH=. python benchmarks/camera_bench.py [--frames 60]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from sitl.camera import Renderer


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    renderer = Renderer(seed=1)
    print(f"camera_bench: {args.frames} frames per case, 640x480, one thread, "
          f"OpenCV {cv2.__version__}")
    with threadpool_limits(limits=1):
        for label, dist in (("far 5 m", 5.0), ("near 1 m", 1.0), ("clipped 0.3 m", 0.3)):
            for name in ("render", "render_jpeg"):
                fn = getattr(renderer, name)
                ms = []
                for i in range(args.frames):
                    t0 = time.perf_counter()
                    fn(5.0 - dist, 0.02 * np.sin(i), 0.05 * np.sin(0.3 * i), 5.0, 0.0, t_s=0.05 * i)
                    ms.append((time.perf_counter() - t0) * 1e3)
                med = float(np.median(ms))
                print(f"  {label:14s} {name:12s} median {med:6.2f} ms  -> {1e3 / med:5.0f} fps")


if __name__ == "__main__":
    main()
