"""tools/calibrate_camera.py recovers a known camera from synthetic chessboard photos, and its
YAML is what ``vision.camera_file`` reads."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from chessboard import write_views

from lqd_hil.vision.camera_model import load_camera_yaml

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tools"))
import calibrate_camera  # noqa: E402

K = np.array([[600.0, 0.0, 315.0], [0.0, 600.0, 245.0], [0.0, 0.0, 1.0]])


def test_recovers_the_camera_and_writes_the_runtime_yaml(tmp_path: Path) -> None:
    write_views(tmp_path, K, (640, 480), 9, 6, 0.025, n=12, seed=3)
    out = tmp_path / "camera.yaml"
    assert calibrate_camera.main([str(tmp_path), "--board", "9x6", "--square-m", "0.025",
                                  "--out", str(out)]) == 0
    cam = load_camera_yaml(out)
    assert (cam.width, cam.height) == (640, 480)
    assert cam.fx == pytest.approx(600.0, rel=0.01) and cam.fy == pytest.approx(600.0, rel=0.01)
    assert cam.cx == pytest.approx(315.0, abs=3.0) and cam.cy == pytest.approx(245.0, abs=3.0)
    # no distortion in the photos: the fitted radial factor stays within 0.5 % out to the
    # image corner (normalised radius 0.68)
    k1, k2, _, _, k3 = cam.dist
    r2 = ((640 - 315) / 600) ** 2 + ((480 - 245) / 600) ** 2
    assert k3 == 0.0 and abs(k1 * r2 + k2 * r2 ** 2) < 0.005


def test_too_few_views_is_exit_1_and_writes_nothing(tmp_path: Path) -> None:
    write_views(tmp_path, K, (640, 480), 9, 6, 0.025, n=4, seed=4)
    out = tmp_path / "camera.yaml"
    assert calibrate_camera.main([str(tmp_path), "--board", "9x6", "--square-m", "0.025",
                                  "--out", str(out)]) == 1
    assert not out.exists()
