"""An image folder as ``run``'s camera replays like a camera (``vision.folder_fps``).

Real threads and real time: the frame source ``run`` builds (:func:`camera_source`), the grabber
and the segmentation worker process, sampled at the control rate as the tick does. Before the pacing the
folder went by at the speed of the decoder, its frames' times as close together, and a recorded
approach was over before the rover had moved: "pylon not seen". (``folder_fps = 0``, the offline
setting, is covered with a fake clock in tests/vision/test_vision_sources.py.)
"""

from __future__ import annotations

import functools
import itertools
import time
from pathlib import Path

import cv2
import pytest

from lqd_hil.config import Config
from lqd_hil.runtime.session import camera_source
from lqd_hil.runtime.vision_worker import DetectionWorker, Sighting
from lqd_hil.vision.camera_model import CameraModel
from lqd_hil.vision.sources import ImageFolderSource
from sitl.camera import Renderer, SceneConfig

N_IMAGES = 12
TICK_S = 0.05  # the default control rate, 20 Hz


@pytest.fixture(scope="module")
def pylon_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The emulator's camera driving towards the pylon 5 m ahead: the pylon in every image."""
    folder = tmp_path_factory.mktemp("pylon-folder")
    renderer = Renderer(scene=SceneConfig(clutter_count=3), seed=4)
    for i in range(N_IMAGES):
        img = renderer.render(0.1 * i, 0.0, 0.0, 5.0, 0.0, t_s=0.05 * i)
        cv2.imwrite(str(folder / f"{i:03d}.png"), img)
    return folder


def _ticks_until_ended(cfg: Config) -> tuple[list[tuple[float, Sighting]], DetectionWorker]:
    """Sample the worker's newest sighting once a tick until the folder has ended (and one
    more tick); the new sightings with the time a tick first saw each."""
    camera = CameraModel.default()
    assert isinstance(camera_source(cfg, camera), ImageFolderSource)
    worker = DetectionWorker(functools.partial(camera_source, cfg, camera), cfg.vision,
                             camera).start()
    seen: list[tuple[float, Sighting]] = []
    try:
        deadline = time.monotonic() + 30.0  # the worker process starts within it
        while time.monotonic() < deadline:
            ended = worker.stats().ended
            s = worker.latest()
            if s is not None and (not seen or s.frame_id != seen[-1][1].frame_id):
                seen.append((time.monotonic(), s))
            if ended:
                break
            time.sleep(TICK_S)
        else:
            raise AssertionError("the folder never ended")
    finally:
        worker.stop()
    return seen, worker


def test_folder_is_seen_over_many_ticks_at_the_frame_rate(pylon_folder: Path) -> None:
    cfg = Config().replace(runtime={"camera": str(pylon_folder)}, vision={"folder_fps": 10.0})
    seen, worker = _ticks_until_ended(cfg)
    # 12 images at 10 fps: 1.1 s of frames, a new one every other tick; a loaded machine may
    # merge a few, but most reach a tick, each with the pylon, in file order.
    assert len(seen) >= N_IMAGES // 2, [s.frame_id for _, s in seen]
    assert all(s.detection.detected for _, s in seen)
    ids = [s.frame_id for _, s in seen]
    assert ids == sorted(ids)
    assert seen[-1][0] - seen[0][0] >= 0.6
    # the frames' receive times are 1/fps apart (the clock the tick compares them with)
    t = [s.t_capture_s for _, s in seen]
    steps = [(b - a) / (j - i) for (a, i), (b, j) in itertools.pairwise(zip(t, ids, strict=True))]
    assert sorted(steps)[len(steps) // 2] == pytest.approx(0.1, abs=0.03)
    assert worker.bad_frames == 0

