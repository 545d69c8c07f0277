"""Camera model: default intrinsics, bearing sign, undistortion, OpenCV calibration files."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lqd_hil.vision import CameraModel, CameraModelError, load_camera_yaml

DIST = (-0.28, 0.09, 0.001, -0.0005, -0.012)


def test_default_is_640x480_60deg() -> None:
    cam = CameraModel.default()
    assert (cam.width, cam.height) == (640, 480)
    assert cam.fx == pytest.approx(554.2563, abs=1e-4) and cam.fy == cam.fx
    assert (cam.cx, cam.cy) == (319.5, 239.5)
    assert not cam.has_distortion
    assert cam.bearing(319.5, 100.0) == 0.0
    # Left edge of the image (outer boundary of pixel 0) is +30 deg: positive LEFT.
    assert cam.bearing(-0.5, 239.5) == pytest.approx(math.radians(30.0))
    assert cam.bearing(639.5, 239.5) == pytest.approx(math.radians(-30.0))


@settings(max_examples=60, deadline=None)
@given(x=st.floats(-0.55, 0.55), y=st.floats(-0.4, 0.4), z=st.floats(0.5, 20.0))
def test_bearing_inverts_distorted_projection(x: float, y: float, z: float) -> None:
    """A camera-frame point projected with distortion by OpenCV comes back with bearing
    atan2(-X, Z) (docs/frames.md) after undistortion."""
    cam = CameraModel(640, 480, 530.0, 528.0, 322.0, 241.0, DIST)
    X, Y = x * z, y * z
    uv = cam.project([[X, Y, z]])[0]
    assert cam.bearing(*uv) == pytest.approx(math.atan2(-X, z), abs=1e-6)


def _write_calibration(path: Path, k: np.ndarray, d: np.ndarray | None, w: int = 640,
                       h: int = 480) -> None:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", w)
    fs.write("image_height", h)
    fs.write("camera_matrix", k)
    if d is not None:
        fs.write("distortion_coefficients", d)
    fs.write("avg_reprojection_error", 0.31)
    fs.release()


def test_load_opencv_calibration_yaml(tmp_path: Path) -> None:
    k = np.array([[530.0, 0, 322.0], [0, 528.0, 241.0], [0, 0, 1]])
    path = tmp_path / "cam.yaml"
    _write_calibration(path, k, np.array(DIST).reshape(5, 1))
    cam = load_camera_yaml(path)
    assert (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy) == (640, 480, 530, 528, 322,
                                                                        241)
    assert cam.dist == pytest.approx(DIST)
    assert cam.has_distortion
    no_dist = tmp_path / "nodist.yml"
    _write_calibration(no_dist, k, None)
    assert load_camera_yaml(no_dist).dist == ()


def test_bad_calibration_files(tmp_path: Path) -> None:
    with pytest.raises(CameraModelError, match="does not exist"):
        load_camera_yaml(tmp_path / "missing.yaml")
    junk = tmp_path / "junk.yaml"
    junk.write_bytes(b"\x00\x01 this is not yaml {{{")
    with pytest.raises(CameraModelError):
        load_camera_yaml(junk)
    no_k = tmp_path / "nok.yaml"
    fs = cv2.FileStorage(str(no_k), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.release()
    with pytest.raises(CameraModelError, match="camera_matrix"):
        load_camera_yaml(no_k)
    neg = tmp_path / "neg.yaml"
    _write_calibration(neg, np.array([[-5.0, 0, 320], [0, 500, 240], [0, 0, 1]]), None)
    with pytest.raises(CameraModelError, match="focal"):
        load_camera_yaml(neg)
    bad_d = tmp_path / "badd.yaml"
    _write_calibration(bad_d, np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]),
                       np.zeros((3, 1)))
    with pytest.raises(CameraModelError, match="coefficients"):
        load_camera_yaml(bad_d)
    no_w = tmp_path / "now.yaml"
    fs = cv2.FileStorage(str(no_w), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", np.eye(3))
    fs.release()
    with pytest.raises(CameraModelError, match="image_width"):
        load_camera_yaml(no_w)


def test_model_validation() -> None:
    with pytest.raises(CameraModelError):
        CameraModel(640, 480, math.nan, 500, 320, 240)
    with pytest.raises(CameraModelError):
        CameraModel(640, 480, 500, 500, 5000, 240)
    with pytest.raises(CameraModelError):
        CameraModel.default(hfov_rad=0.0)
