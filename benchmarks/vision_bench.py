"""Segmentation speed of the pylon detector at 640x480 on one core.

Frames are drawn here with plain OpenCV (textured ground and sky, clutter rectangles of other
colours, an orange cone of random size and position, noise, JPEG round trip) so that the benchmark
depends on lqd_hil only. Prints the median and p90 time per frame for each mask downscale, the
frames/s, and the ratio to the full-resolution mask (downscale 1) measured in the same run; then
the cost of the grabber's repeated-frame check (``same_image``) on a repeat (every byte compared)
and on a new frame.

    PYTHONPATH=. python benchmarks/vision_bench.py [--frames 120] [--repeat 5]
"""

from __future__ import annotations

import argparse
import itertools
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from lqd_hil.vision import PylonDetector, VisionConfig, same_image


def make_frames(n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(n):
        img = np.empty((480, 640, 3), np.uint8)
        img[:240] = (230, 200, 170)
        img[240:] = (70, 125, 95)
        img[240:] = np.clip(img[240:] + rng.normal(0, 12, (240, 640, 3)), 0, 255).astype(np.uint8)
        for _ in range(int(rng.integers(3, 9))):  # clutter: blue, green, grey, yellow boxes
            x, y = int(rng.integers(0, 600)), int(rng.integers(150, 260))
            w, h = int(rng.integers(10, 120)), int(rng.integers(10, 90))
            colour = [(190, 90, 30), (50, 140, 40), (128, 128, 128), (20, 200, 225)][
                int(rng.integers(4))]
            cv2.rectangle(img, (x, y), (x + w, y + h), colour, -1)
        h = float(rng.uniform(20, 300))  # cone: apparent height in px
        u, vb = float(rng.uniform(40, 600)), float(rng.uniform(250, 470))
        half_b, half_t = 0.3 * h, 0.045 * h
        left = np.array([[u - half_b, vb], [u - half_t, vb - h], [u, vb - h], [u, vb]])
        right = np.array([[u, vb], [u, vb - h], [u + half_t, vb - h], [u + half_b, vb]])
        cv2.fillConvexPoly(img, np.round(left * 16).astype(np.int32), (0, 85, 235), cv2.LINE_AA, 4)
        cv2.fillConvexPoly(img, np.round(right * 16).astype(np.int32), (0, 100, 255), cv2.LINE_AA,
                           4)
        img = np.clip(img + rng.normal(0, 2.5, img.shape), 0, 255).astype(np.uint8)
        _, jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
        frames.append(cv2.imdecode(jpg, cv2.IMREAD_COLOR))
    return frames


def time_detector(detector: PylonDetector, frames: list[np.ndarray], repeat: int) -> np.ndarray:
    for f in frames[:10]:  # warm-up
        detector.detect(f)
    per_frame = []
    for _ in range(repeat):
        for f in frames:
            t0 = time.perf_counter()
            detector.detect(f)
            per_frame.append(time.perf_counter() - t0)
    return np.array(per_frame) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    frames = make_frames(args.frames, args.seed)
    print(f"vision_bench: {len(frames)} frames 640x480 x {args.repeat} repeats, one thread "
          f"(cv2.setNumThreads(1), BLAS 1 thread), OpenCV {cv2.__version__}")
    results = {}
    with threadpool_limits(limits=1):
        for d in (1, 2, 4):
            det = PylonDetector(VisionConfig(downscale=d))
            ms = time_detector(det, frames, args.repeat)
            found = sum(det.detect(f).detected for f in frames)
            results[d] = float(np.median(ms))
            print(f"  downscale {d}: median {np.median(ms):.3f} ms/frame  p90 "
                  f"{np.percentile(ms, 90):.3f} ms  -> {1e3 / np.median(ms):.0f} frames/s  "
                  f"(detected {found}/{len(frames)})")
    for d in (2, 4):
        print(f"  speed-up of downscale {d} over the full-resolution mask: "
              f"{results[1] / results[d]:.2f}x")
    for label, pairs in (("repeat", [(f, f.copy()) for f in frames]),
                         ("new frame", list(itertools.pairwise(frames)))):
        us = []
        for _ in range(args.repeat):
            for a, b in pairs:
                t0 = time.perf_counter()
                same_image(a, b)
                us.append((time.perf_counter() - t0) * 1e6)
        print(f"  repeated-frame check, {label}: median {np.median(us):.1f} us  "
              f"p99 {np.percentile(us, 99):.1f} us")


if __name__ == "__main__":
    main()
