"""Fixtures for the camera tests: an independent colour-threshold measurement of the pylon.

The measurement deliberately shares no code with the renderer or with lqd_hil.vision: a plain
BGR ratio threshold and the largest connected component.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
import pytest


@dataclass(frozen=True)
class Blob:
    u_min: int
    u_max: int
    v_min: int
    v_max: int
    area: int


def _measure(img: np.ndarray) -> Blob | None:
    """Largest orange blob: 0.25 < G/R < 0.55, B < 0.3 R, R > 90 (the pylon's G/R is 0.37)."""
    b, g, r = (img[:, :, i].astype(np.float32) for i in range(3))
    mask = ((r > 90) & (g > 0.25 * r) & (g < 0.55 * r) & (b < 0.3 * r)).astype(np.uint8)
    n, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return None
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    x, y, w, h, area = (int(s) for s in stats[k])
    return Blob(x, x + w - 1, y, y + h - 1, area)


@pytest.fixture
def measure_pylon() -> Callable[[np.ndarray], Blob | None]:
    return _measure
