"""The camera and segmentation worker process (``lqd_hil.runtime.vision_worker``).

A real child process over an image folder replayed like a camera: its death is reported (never a
hang), a stop ends it, it ends with its parent (``kill -9`` included), and the flight log's
frames arrive encoded, exactly those the writer keeps.
"""

from __future__ import annotations

import functools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from waiting import wait_for

from lqd_hil.flightlog.writer import FlightLogWriter, WriterOptions
from lqd_hil.runtime.vision_worker import WORKER_NICE, DetectionWorker
from lqd_hil.vision.camera_model import CameraModel
from lqd_hil.vision.config import VisionConfig
from lqd_hil.vision.sources import ImageFolderSource
from sitl.camera import Renderer, SceneConfig

REPO = Path(__file__).resolve().parents[2]
CAMERA = CameraModel.default()
START_S = 30.0  # a spawned interpreter importing OpenCV on a loaded machine


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("vision-process")
    renderer = Renderer(scene=SceneConfig(clutter_count=2), seed=7)
    for i in range(4):
        cv2.imwrite(str(out / f"{i}.png"), renderer.render(0.1 * i, 0.0, 0.02 * i, 5.0, 0.0))
    return out


def _worker(folder: Path, **kw: object) -> DetectionWorker:
    source = functools.partial(ImageFolderSource, folder, (CAMERA.width, CAMERA.height),
                               loop=True, fps=20.0)
    return DetectionWorker(source, VisionConfig(), CAMERA, **kw)  # type: ignore[arg-type]


def _gone(pid: int) -> bool:
    """No such process, or only its zombie (a container's init may not reap it)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


def test_sightings_arrive_and_stop_ends_the_process(folder: Path) -> None:
    worker = _worker(folder).start()
    pid = worker.pid
    assert pid is not None and pid != os.getpid()
    try:
        wait_for(lambda: worker.frames >= 3, START_S, "three segmented frames")
        s = worker.latest()
        assert s is not None and s.detection.detected
        assert worker.stats().frames_read >= 3
        # It yields the core to the tick's process: its own session (scheduling group), and
        # niceness raised by WORKER_NICE for it and its grabber thread.
        assert os.getsid(pid) == pid != os.getsid(0)
        nice = min(os.getpriority(os.PRIO_PROCESS, 0) + WORKER_NICE, 19)
        assert {os.getpriority(os.PRIO_PROCESS, int(t)) for t in os.listdir(f"/proc/{pid}/task")
                } == {nice}
    finally:
        t = time.monotonic()
        worker.stop()
        stop_s = time.monotonic() - t
    assert _gone(pid)
    assert worker.failure is None  # a requested stop is no failure
    assert stop_s < 5.0  # asked, not terminated (STOP_TIMEOUT_S)


def test_a_killed_worker_is_reported_and_the_reader_never_waits(folder: Path) -> None:
    worker = _worker(folder).start()
    try:
        wait_for(lambda: worker.frames >= 1, START_S, "a segmented frame")
        assert worker.pid is not None
        os.kill(worker.pid, signal.SIGKILL)
        failure = wait_for(lambda: worker.failure, 10.0, "the death reported")
        assert "exit code -9" in failure
        n = worker.frames
        t = time.monotonic()
        assert worker.latest() is not None  # the last sighting, at once
        assert time.monotonic() - t < 0.1
        assert worker.frames == n
    finally:
        worker.stop()


def test_log_frames_are_encoded_in_the_worker_exactly_those_the_writer_keeps(
        folder: Path, tmp_path: Path) -> None:
    kept: list[bool] = []
    sizes: list[tuple[int, int]] = []
    with FlightLogWriter(tmp_path / "f.mcap", {}, t0_s=0.0,
                         options=WriterOptions(frame_decimation=3, tlog=False)) as w:

        def on_frame(t_s: float, frame_id: int, jpeg: bytes) -> None:
            kept.append(w.write_frame(t_s, frame_id, jpeg))
            if jpeg:
                img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
                sizes.append((img.shape[1], img.shape[0]))

        worker = _worker(folder, on_frame=on_frame, frame_decimation=3).start()
        try:
            wait_for(lambda: len(kept) >= 7, START_S, "seven frames offered to the log")
        finally:
            worker.stop()
    n = len(kept)
    assert kept == [i % 3 == 0 for i in range(n)]
    assert sizes == [(CAMERA.width, CAMERA.height)] * len(sizes) and len(sizes) == (n + 2) // 3


def test_the_worker_ends_with_its_parent_even_killed(folder: Path) -> None:
    code = (
        "import sys, time\n"
        "sys.path.insert(0, sys.argv[2])\n"
        "from test_vision_process import _worker\n"
        "from pathlib import Path\n"
        "w = _worker(Path(sys.argv[1])).start()\n"
        "print(w.pid, flush=True)\n"
        "time.sleep(120)\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(REPO / "tests")])}
    parent = subprocess.Popen([sys.executable, "-c", code, str(folder), str(Path(__file__).parent)],
                              stdout=subprocess.PIPE, text=True, env=env)
    child: int | None = None
    try:
        assert parent.stdout is not None
        child = int(parent.stdout.readline())
        assert not _gone(child)
        parent.kill()
        parent.wait(10)
        wait_for(lambda: _gone(child), 10.0, "the worker gone after its parent's kill -9")
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
        if parent.stdout is not None:
            parent.stdout.close()
        if child is not None and not _gone(child):
            os.kill(child, signal.SIGKILL)
