"""Vision of the companion runtime: camera model, frame sources, pylon segmentation."""

from lqd_hil.vision.camera_model import CameraModel, load_camera_yaml
from lqd_hil.vision.config import VisionConfig, load_vision_config
from lqd_hil.vision.errors import (
    CameraModelError,
    EndOfSourceError,
    FrameSourceError,
    InvalidFrameError,
    SourceLostError,
    SourceOpenError,
    VisionConfigError,
    VisionError,
)
from lqd_hil.vision.images import Frame, estimate_exposure, same_image, validate_frame
from lqd_hil.vision.latency import LatencyEstimate, estimate_latency
from lqd_hil.vision.mjpeg import MjpegSource
from lqd_hil.vision.segmentation import Detection, PylonDetector
from lqd_hil.vision.sources import (
    CaptureSource,
    FrameGrabber,
    FrameSource,
    GrabberStats,
    ImageFolderSource,
    SourceEvent,
    open_source,
)

__all__ = [
    "CameraModel",
    "CameraModelError",
    "CaptureSource",
    "Detection",
    "EndOfSourceError",
    "Frame",
    "FrameGrabber",
    "FrameSource",
    "FrameSourceError",
    "GrabberStats",
    "ImageFolderSource",
    "InvalidFrameError",
    "LatencyEstimate",
    "MjpegSource",
    "PylonDetector",
    "SourceEvent",
    "SourceLostError",
    "SourceOpenError",
    "VisionConfig",
    "VisionConfigError",
    "VisionError",
    "estimate_exposure",
    "estimate_latency",
    "load_camera_yaml",
    "load_vision_config",
    "open_source",
    "same_image",
    "validate_frame",
]
