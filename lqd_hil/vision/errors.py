"""Exceptions of the vision package: one per failure, all subclasses of VisionError."""

from __future__ import annotations

__all__ = [
    "CameraModelError",
    "EndOfSourceError",
    "FrameSourceError",
    "InvalidFrameError",
    "SourceLostError",
    "SourceOpenError",
    "VisionConfigError",
    "VisionError",
]


class VisionError(Exception):
    """Base class of every error raised by lqd_hil.vision."""


class VisionConfigError(VisionError, ValueError):
    """A vision setting is missing, of the wrong type or out of range."""


class CameraModelError(VisionError, ValueError):
    """The camera calibration file cannot be read or holds implausible values."""


class InvalidFrameError(VisionError, ValueError):
    """A frame is corrupted (undecodable), of the wrong size, dtype or number of channels."""


class FrameSourceError(VisionError):
    """Base class of frame source failures."""


class SourceOpenError(FrameSourceError):
    """The camera, stream, file or folder could not be opened."""


class SourceLostError(FrameSourceError):
    """An open source stopped delivering frames (camera unplugged, stream dropped)."""


class EndOfSourceError(FrameSourceError):
    """A finite source (video file, image folder) has no more frames."""
