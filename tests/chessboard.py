"""Synthetic chessboard photos from a known pinhole camera, for the calibration tool's tests."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

SQUARE_PX = 40  # texture pixels per square


def board_texture(cols: int, rows: int) -> np.ndarray:
    """A (rows+1) x (cols+1)-square chessboard (``cols`` x ``rows`` inner corners) with a white
    margin of one square, grayscale uint8."""
    img = np.full(((rows + 3) * SQUARE_PX, (cols + 3) * SQUARE_PX), 255, np.uint8)
    for r in range(rows + 1):
        for c in range(cols + 1):
            if (r + c) % 2 == 0:
                y, x = (r + 1) * SQUARE_PX, (c + 1) * SQUARE_PX
                img[y:y + SQUARE_PX, x:x + SQUARE_PX] = 0
    return img


def write_views(folder: Path, k: np.ndarray, size: tuple[int, int], cols: int, rows: int,
                square_m: float, n: int, seed: int) -> list[Path]:
    """``n`` photos of the board seen by camera ``k`` (3x3, px; no distortion) from random tilts
    of up to 30 deg at 0.45-0.75 m, written as PNG into ``folder``."""
    rng = np.random.default_rng(seed)
    tex = board_texture(cols, rows)
    # texture pixel -> board plane (m), the first inner corner at the origin
    s = square_m / SQUARE_PX
    to_plane = np.array([[s, 0, -2 * square_m], [0, s, -2 * square_m], [0, 0, 1]])
    centre = np.array([(cols - 1) * square_m / 2, (rows - 1) * square_m / 2, 0.0])
    paths = []
    for i in range(n):
        rvec = np.deg2rad(rng.uniform(-30, 30, 3)) * np.array([1, 1, 0.3])
        r, _ = cv2.Rodrigues(rvec)
        t = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.04, 0.04), rng.uniform(0.45, 0.75)])
        t = t - r @ centre  # the board's centre in front of the camera
        h = k @ np.column_stack([r[:, 0], r[:, 1], t]) @ to_plane
        img = cv2.warpPerspective(tex, h, size, flags=cv2.INTER_AREA, borderValue=128)
        p = folder / f"view{i:02d}.png"
        cv2.imwrite(str(p), img)
        paths.append(p)
    return paths
