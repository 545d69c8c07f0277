"""Frames as the runtime sees them, and their validation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lqd_hil.vision.errors import InvalidFrameError

__all__ = ["Frame", "validate_frame"]


@dataclass(frozen=True, slots=True)
class Frame:
    """One camera frame.

    Attributes:
        image: BGR uint8 array (height, width, 3). Treat as read-only.
        t_capture_s: ``time.monotonic()`` right after the frame was read from the source.
        frame_id: increasing counter per source or grabber (across reconnects), from 0.
        source: the source's description (index, URL, path).
    """

    image: NDArray[np.uint8]
    t_capture_s: float
    frame_id: int
    source: str


def validate_frame(
    image: object, expected_size: tuple[int, int] | None = None
) -> NDArray[np.uint8]:
    """Check a decoded frame; return it as a BGR uint8 (H, W, 3) array.

    ``expected_size`` is (width, height). Raises InvalidFrameError on None (undecodable),
    a non-array, the wrong dtype, channels or size. A grey (H, W) or (H, W, 1) uint8 frame is
    expanded to three channels; BGRA drops alpha.
    """
    if image is None:
        raise InvalidFrameError("no image data (undecodable or empty frame)")
    if not isinstance(image, np.ndarray):
        raise InvalidFrameError(f"frame is a {type(image).__name__}, not a numpy array")
    if image.dtype != np.uint8:
        raise InvalidFrameError(f"frame dtype is {image.dtype}, expected uint8")
    if image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 1):
        image = np.repeat(image.reshape(image.shape[0], image.shape[1], 1), 3, axis=2)
    elif image.ndim == 3 and image.shape[2] == 4:
        image = np.ascontiguousarray(image[:, :, :3])
    if image.ndim != 3 or image.shape[2] != 3:
        raise InvalidFrameError(f"frame shape {image.shape} is not (height, width, 3)")
    h, w = image.shape[:2]
    if h < 8 or w < 8:
        raise InvalidFrameError(f"frame of {w}x{h} pixels is too small")
    if expected_size is not None and (w, h) != tuple(expected_size):
        raise InvalidFrameError(
            f"frame is {w}x{h}, the camera model expects {expected_size[0]}x{expected_size[1]}"
        )
    return image
