"""Camera images as the runtime sees them: validation, the exposure-time estimate, repeat detection
(the coordinate frames are :mod:`lqd_hil.link.frames`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lqd_hil.vision.errors import InvalidFrameError

__all__ = ["BACKEND_MAX_AGE_S", "Frame", "estimate_exposure", "same_image", "validate_frame"]

#: a backend timestamp older than this at receive time is not believed (another clock, a stall)
BACKEND_MAX_AGE_S = 1.0
#: nor one this much after the receive time (clock granularity only)
_BACKEND_MAX_AHEAD_S = 0.002


@dataclass(frozen=True, slots=True)
class Frame:
    """One camera frame.

    Attributes:
        image: BGR uint8 array (height, width, 3). Treat as read-only.
        t_capture_s: ``time.monotonic()`` right after the frame was read from the source (its
            receive time).
        frame_id: increasing counter per source or grabber (across reconnects), from 0.
        source: the source's description (index, URL, path).
        t_exposure_s: estimate of when the image was exposed, on the same clock
            (:func:`estimate_exposure`).
        exposure_basis: ``"backend"`` (the capture backend's own timestamp) or ``"latency"``
            (receive time minus ``vision.frame_latency_s``).
    """

    image: NDArray[np.uint8]
    t_capture_s: float
    frame_id: int
    source: str
    t_exposure_s: float
    exposure_basis: str = "latency"


def estimate_exposure(t_receive_s: float, latency_s: float,
                      t_backend_s: float | None = None) -> tuple[float, str]:
    """(exposure time, basis) of a frame received at ``t_receive_s`` (``time.monotonic()``).

    ``t_backend_s`` is the capture backend's timestamp on the same clock where it has one (a
    V4L2 buffer timestamp); it is used when it is plausible: finite, positive, not after the
    receive time and at most :data:`BACKEND_MAX_AGE_S` before it (a timestamp from another clock
    or a zero "no timestamp yet" fails this). Otherwise the exposure is ``t_receive_s -
    latency_s``.
    """
    if (t_backend_s is not None and math.isfinite(t_backend_s) and t_backend_s > 0
            and t_receive_s - BACKEND_MAX_AGE_S <= t_backend_s
            <= t_receive_s + _BACKEND_MAX_AHEAD_S):
        return min(t_backend_s, t_receive_s), "backend"
    return t_receive_s - latency_s, "latency"


def same_image(a: NDArray[np.uint8], b: NDArray[np.uint8]) -> bool:
    """Exact equality of two decoded frames, cheaply: one middle row first (different frames of
    a live camera differ there, sensor noise alone sees to it), then every byte compared as
    64-bit words (about 0.1 ms for 640x480, docs/vision.md)."""
    if a is b:
        return True
    if a.shape != b.shape or a.dtype != b.dtype:
        return False
    if a.ndim >= 1 and a.shape[0] > 0:
        mid = a.shape[0] // 2
        if not np.array_equal(a[mid], b[mid]):
            return False
    return bool(np.array_equal(_words(a), _words(b)))


def _words(img: NDArray[np.uint8]) -> NDArray[np.generic]:
    if img.flags.c_contiguous and img.nbytes % 8 == 0:
        return img.reshape(-1).view(np.uint64)
    return img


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
