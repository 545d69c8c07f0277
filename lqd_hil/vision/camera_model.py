"""Camera model: pinhole intrinsics and lens distortion; pixel -> bearing.

Conventions (docs/frames.md): image u to the right, v down, pixel centres at integer coordinates.
Camera coordinates X right, Y down, Z forward. The bearing of a target is positive when it is LEFT
of the optical axis: ``bearing = atan2(-X, Z) = atan((cx - u_undistorted) / fx)``.

Calibration files are OpenCV's, as written by ``cv2.FileStorage`` (e.g. by the
``calibration.cpp`` sample): ``camera_matrix`` (3x3), ``distortion_coefficients`` (4, 5, 8, 12 or
14 values), ``image_width``, ``image_height``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from lqd_hil.numeric import all_finite
from lqd_hil.vision.errors import CameraModelError

__all__ = ["CameraModel", "load_camera_yaml"]

_DIST_LENGTHS = (0, 4, 5, 8, 12, 14)


@dataclass(frozen=True, slots=True)
class CameraModel:
    """Intrinsics (pixels) and distortion coefficients (OpenCV order k1 k2 p1 p2 [k3 ...])."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if not (8 <= self.width <= 16384 and 8 <= self.height <= 16384):
            raise CameraModelError(f"image size {self.width}x{self.height} is implausible")
        for name in ("fx", "fy", "cx", "cy"):
            if not math.isfinite(getattr(self, name)):
                raise CameraModelError(f"{name} must be finite")
        if self.fx <= 0 or self.fy <= 0:
            raise CameraModelError(f"focal lengths must be > 0, got fx={self.fx}, fy={self.fy}")
        if not (-self.width <= self.cx <= 2 * self.width and -self.height <= self.cy
                <= 2 * self.height):
            raise CameraModelError(f"principal point ({self.cx}, {self.cy}) is far outside "
                                   f"the {self.width}x{self.height} image")
        if len(self.dist) not in _DIST_LENGTHS:
            raise CameraModelError(f"distortion needs one of {_DIST_LENGTHS} coefficients, "
                                   f"got {len(self.dist)}")
        if not all_finite(*self.dist):
            raise CameraModelError("distortion coefficients must be finite")

    @classmethod
    def default(
        cls, width: int = 640, height: int = 480, hfov_rad: float = math.radians(60.0)
    ) -> CameraModel:
        """Distortion-free camera with the given horizontal field of view (square pixels,
        principal point at the image centre): 640x480, 60 deg gives fx = fy = 554.2563."""
        if not 0.0 < hfov_rad < math.pi:
            raise CameraModelError(f"hfov_rad must be in (0, pi), got {hfov_rad}")
        f = (width / 2.0) / math.tan(hfov_rad / 2.0)
        return cls(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def has_distortion(self) -> bool:
        return any(d != 0.0 for d in self.dist)

    @property
    def matrix(self) -> NDArray[np.float64]:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def normalized(self, uv: ArrayLike) -> NDArray[np.float64]:
        """Undistorted normalised coordinates (X/Z, Y/Z) of pixels ``uv`` (shape (N, 2))."""
        pts = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        if not self.has_distortion:
            return np.column_stack([(pts[:, 0] - self.cx) / self.fx,
                                    (pts[:, 1] - self.cy) / self.fy])
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
        src, dist = pts.reshape(-1, 1, 2), np.asarray(self.dist, np.float64)
        iterative = getattr(cv2, "undistortPointsIter", None)  # OpenCV 4; 5 folds it into
        if iterative is not None:  # undistortPoints(criteria=...)
            out = iterative(src, self.matrix, dist, None, None, criteria)
        else:
            out = cv2.undistortPoints(src, self.matrix, dist, criteria=criteria)
        return np.asarray(out, np.float64).reshape(-1, 2)

    def bearings(self, uv: ArrayLike) -> NDArray[np.float64]:
        """Bearings (rad, positive left) of pixels ``uv`` (shape (N, 2)), with undistortion."""
        xy = self.normalized(uv)
        return np.arctan2(-xy[:, 0], 1.0)

    def bearing(self, u_px: float, v_px: float) -> float:
        """Bearing (rad, positive when the pixel is left of the optical axis) of one pixel."""
        return float(self.bearings([[u_px, v_px]])[0])

    def project(self, xyz: ArrayLike) -> NDArray[np.float64]:
        """Pixels (N, 2) of camera-frame points (N, 3), with distortion (for tests and overlays)."""
        pts = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        dist = np.asarray(self.dist if self.dist else (0.0, 0.0, 0.0, 0.0), np.float64)
        out, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), self.matrix, dist)
        return np.asarray(out, np.float64).reshape(-1, 2)


def _read_number(fs: cv2.FileStorage, key: str, path: Path) -> float:
    node = fs.getNode(key)
    if node.empty() or (not node.isReal() and not node.isInt()):
        raise CameraModelError(f"{path}: missing or non-numeric '{key}'")
    return float(node.real())


def load_camera_yaml(path: str | Path) -> CameraModel:
    """Read an OpenCV calibration file (YAML/XML/JSON written by cv2.FileStorage).

    Required: ``camera_matrix``, ``image_width``, ``image_height``; ``distortion_coefficients``
    is optional (zero distortion if absent). Raises CameraModelError with the reason.
    """
    p = Path(path)
    if not p.is_file():
        raise CameraModelError(f"camera calibration file {p} does not exist")
    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # the binding wraps a parse cv2.error in SystemError
        cause = exc.__cause__ if exc.__cause__ is not None else exc
        first = str(cause).strip().splitlines()[0] if str(cause).strip() else type(cause).__name__
        raise CameraModelError(f"{p}: not a readable OpenCV FileStorage file ({first})") from exc
    try:
        if not fs.isOpened():
            raise CameraModelError(f"{p}: cannot be opened as an OpenCV FileStorage file")
        k_node = fs.getNode("camera_matrix")
        k = None if k_node.empty() or not k_node.isMap() else k_node.mat()
        if k is None or np.shape(k) != (3, 3):
            raise CameraModelError(f"{p}: 'camera_matrix' must be a 3x3 matrix "
                                   f"(top-level keys: {list(fs.root().keys())})")
        d_node = fs.getNode("distortion_coefficients")
        d_mat = None if d_node.empty() or not d_node.isMap() else d_node.mat()
        if not d_node.empty() and d_mat is None:
            raise CameraModelError(f"{p}: 'distortion_coefficients' must be a matrix")
        d = () if d_mat is None else tuple(float(x) for x in np.asarray(d_mat).ravel())
        width = int(_read_number(fs, "image_width", p))
        height = int(_read_number(fs, "image_height", p))
    finally:
        fs.release()
    k = np.asarray(k, np.float64)
    if abs(k[0, 1]) > 1e-9 or abs(k[1, 0]) > 1e-9 or any(abs(k[2, :2]) > 1e-12) or k[2, 2] != 1.0:
        raise CameraModelError(f"{p}: camera_matrix must be [[fx,0,cx],[0,fy,cy],[0,0,1]]")
    try:
        return CameraModel(width, height, float(k[0, 0]), float(k[1, 1]), float(k[0, 2]),
                           float(k[1, 2]), d)
    except CameraModelError as exc:
        raise CameraModelError(f"{p}: {exc}") from exc
