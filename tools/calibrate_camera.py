#!/usr/bin/env python3
"""Calibrate a camera from chessboard photos into the YAML ``vision.camera_file`` reads.

Usage (from the repository root; docs/rover.md, "Camera calibration")::

    python tools/calibrate_camera.py IMAGE_DIR --board 9x6 --square-m 0.025 --out camera.yaml

``--board`` is the number of *inner* corners per row x per column of the printed chessboard,
``--square-m`` the side of one square in metres (measure the print). The tool runs OpenCV's
chessboard calibration (``cv2.findChessboardCorners``, ``cv2.cornerSubPix``,
``cv2.calibrateCamera``: the pinhole model with k1, k2, p1, p2 distortion and k3 held at 0,
which a webcam's moderate distortion does not need and which the views rarely constrain) over every image
of IMAGE_DIR, and writes ``camera_matrix`` (3x3: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], pixels),
``distortion_coefficients`` (1x5), ``image_width``, ``image_height`` and the RMS reprojection
error ``rms_px`` with ``cv2.FileStorage``, the format of OpenCV's own calibration sample.

Exit status: 0 written; 1 too few usable views (fewer than ``--min-views`` with the board found)
or images of different sizes; 2 usage error.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}


def _board(text: str) -> tuple[int, int]:
    cols, sep, rows = text.lower().partition("x")
    if not (sep and cols.isdigit() and rows.isdigit() and int(cols) >= 2 and int(rows) >= 2):
        raise argparse.ArgumentTypeError(f"{text!r}: give inner corners as COLSxROWS, e.g. 9x6")
    return int(cols), int(rows)


def calibrate(images: list[Path], board: tuple[int, int], square_m: float
              ) -> tuple[np.ndarray, np.ndarray, tuple[int, int], float, int]:
    """Camera matrix K (3x3, px), distortion (5,), image size (w, h), RMS reprojection error (px)
    and the number of views used. Raises ValueError when the views do not allow it."""
    cols, rows = board
    obj = np.zeros((cols * rows, 3), np.float32)
    obj[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    obj_pts, img_pts = [], []
    size: tuple[int, int] | None = None
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
    for path in images:
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            print(f"{path}: not an image, skipped", file=sys.stderr)
            continue
        this = (gray.shape[1], gray.shape[0])
        if size is not None and this != size:
            raise ValueError(f"{path}: {this[0]}x{this[1]}, the others are {size[0]}x{size[1]}")
        size = this
        found, corners = cv2.findChessboardCorners(gray, board)
        if not found:
            print(f"{path}: board not found, skipped", file=sys.stderr)
            continue
        corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), crit)
        obj_pts.append(obj)
        img_pts.append(corners)
    if size is None or len(obj_pts) < 3:
        raise ValueError(f"the board was found in {len(obj_pts)} image(s); at least 3 needed")
    rms, k, dist, _, _ = cv2.calibrateCamera(obj_pts, img_pts, size, None, None,
                                             flags=cv2.CALIB_FIX_K3)
    return k, dist.ravel()[:5], size, float(rms), len(obj_pts)


def write_yaml(out: Path, k: np.ndarray, dist: np.ndarray, size: tuple[int, int], rms: float) -> None:
    fs = cv2.FileStorage(str(out), cv2.FILE_STORAGE_WRITE)
    try:
        fs.write("image_width", size[0])
        fs.write("image_height", size[1])
        fs.write("camera_matrix", np.asarray(k, np.float64))
        fs.write("distortion_coefficients", np.asarray(dist, np.float64).reshape(1, -1))
        fs.write("rms_px", rms)
    finally:
        fs.release()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("images", type=Path, help="folder of chessboard photos from the rover's camera")
    p.add_argument("--board", type=_board, required=True, help="inner corners COLSxROWS, e.g. 9x6")
    p.add_argument("--square-m", type=float, required=True, help="side of one square, m")
    p.add_argument("--out", type=Path, required=True, help="calibration YAML to write")
    p.add_argument("--min-views", type=int, default=10, help="views with the board found (default 10)")
    args = p.parse_args(argv)
    if not args.square_m > 0 or not args.images.is_dir():
        p.error("--square-m must be > 0 and IMAGES a folder")
    images = sorted(f for f in args.images.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
    try:
        k, dist, size, rms, views = calibrate(images, args.board, args.square_m)
    except ValueError as exc:
        print(f"calibrate_camera: {exc}", file=sys.stderr)
        return 1
    if views < args.min_views:
        print(f"calibrate_camera: the board was found in {views} image(s), --min-views is "
              f"{args.min_views}: take more photos (tilted, at the image corners)", file=sys.stderr)
        return 1
    write_yaml(args.out, k, dist, size, rms)
    print(f"wrote {args.out}: {size[0]}x{size[1]}, fx {k[0, 0]:.1f} fy {k[1, 1]:.1f} cx {k[0, 2]:.1f} "
          f"cy {k[1, 2]:.1f} px, RMS reprojection error {rms:.3f} px over {views} views"
          + ("  (above 1 px: retake blurred or badly lit photos)" if rms > 1.0 else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
