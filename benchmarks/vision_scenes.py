"""The pylon detector scored per condition on the seeded hard scenes of ``sitl/scenes.py``:
today's detector (the colour mask and shape checks alone) beside the new one (edge split and
outline check), on the same frames.

Per condition and detector: scenes, missed (no detection, among the scenes with at least half of
the pylon visible), unreliable (of those misses, the ones reported ``unreliable``), wrong (a
detection more than 1 deg off the pylon, or any detection in a scene without one), median / p90 /
max bearing error of the detections, and the new detector's median time per frame (one thread).

    PYTHONPATH=$PWD .venv/bin/python benchmarks/vision_scenes.py [--count 50] [--seed 0]
        [--conditions wall_dh2,floor_dh5] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from dataclasses import dataclass

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from lqd_hil.model import wrap_angle
from lqd_hil.vision import PylonDetector, VisionConfig
from sitl.scenes import CONDITIONS, HardScene, make_scenes

#: today's detector: colour mask and shape checks only, with its value bound
OLD = VisionConfig(edge_split=0, outline_check=False, val_min=60)
WRONG_DEG = 1.0


@dataclass(frozen=True)
class Score:
    scenes: int
    judged: int
    missed: int
    unreliable: int
    wrong: int
    errors_deg: tuple[float, ...]
    ms_median: float

    def row(self) -> dict[str, float | int]:
        e = np.asarray(self.errors_deg)
        stat = (lambda f: round(float(f(e)), 4)) if len(e) else (lambda f: math.nan)
        return {"scenes": self.scenes, "judged": self.judged, "missed": self.missed,
                "missed_pct": round(100.0 * self.missed / self.judged, 1) if self.judged else 0.0,
                "unreliable": self.unreliable, "wrong": self.wrong,
                "wrong_pct": round(100.0 * self.wrong / self.scenes, 1) if self.scenes else 0.0,
                "median_deg": stat(np.median), "p90_deg": stat(lambda a: np.percentile(a, 90)),
                "max_deg": stat(np.max), "ms_median": round(self.ms_median, 3)}


def score(detector: PylonDetector, scenes: list[HardScene]) -> Score:
    judged = missed = unreliable = wrong = 0
    errors: list[float] = []
    times: list[float] = []
    for s in scenes:
        t0 = time.perf_counter()
        det = detector.detect(s.image)
        times.append((time.perf_counter() - t0) * 1e3)
        if not s.has_pylon:
            wrong += int(det.detected)
            continue
        half = s.visible_fraction >= 0.5
        judged += int(half)
        if not det.detected:
            missed += int(half)
            unreliable += int(half and det.unreliable)
            continue
        err = abs(math.degrees(wrap_angle(det.bearing_rad - s.bearing_rad)))
        if err > WRONG_DEG:
            wrong += 1
        errors.append(err)
    return Score(len(scenes), judged, missed, unreliable, wrong, tuple(errors),
                 float(np.median(times)) if times else math.nan)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=50, help="scenes per condition")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--conditions", default=",".join(CONDITIONS))
    ap.add_argument("--json", action="store_true", help="one JSON object instead of the table")
    args = ap.parse_args()
    conditions = [c for c in args.conditions.split(",") if c]
    cv2.setNumThreads(1)
    detectors = {"old": PylonDetector(OLD), "new": PylonDetector()}
    out: dict[str, dict[str, dict[str, float | int]]] = {}
    if not args.json:
        print(f"vision_scenes: {args.count} scenes per condition, seed {args.seed}, 640x480, "
              f"one thread, OpenCV {cv2.__version__}; missed of the scenes with >= half the "
              f"pylon visible; wrong: > {WRONG_DEG} deg off or a detection without a pylon")
        print(f"{'condition':14s} {'det':4s} {'n':>4s} {'missed':>11s} {'unrel':>5s} "
              f"{'wrong':>9s} {'median':>7s} {'p90':>7s} {'max':>7s} {'ms':>6s}")
    with threadpool_limits(limits=1):
        for cond in conditions:
            scenes = make_scenes(cond, args.count, args.seed)
            out[cond] = {}
            for name, det in detectors.items():
                r = score(det, scenes).row()
                out[cond][name] = r
                if not args.json:
                    print(f"{cond:14s} {name:4s} {r['scenes']:4d} "
                          f"{r['missed']:3d} ({r['missed_pct']:5.1f}%) {r['unreliable']:5d} "
                          f"{r['wrong']:2d} ({r['wrong_pct']:4.1f}%) {r['median_deg']:7.3f} "
                          f"{r['p90_deg']:7.3f} {r['max_deg']:7.3f} {r['ms_median']:6.2f}",
                          flush=True)
    if args.json:
        print(json.dumps({"count": args.count, "seed": args.seed, "results": out}))


if __name__ == "__main__":
    main()
