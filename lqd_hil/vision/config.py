"""Typed, validated settings of the pylon detector (documented in docs/vision.md)."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lqd_hil.vision.errors import VisionConfigError

__all__ = ["DEFAULT_FRAME_LATENCY_S", "VisionConfig", "load_vision_config"]

#: default of ``vision.frame_latency_s`` (mid-range of USB webcams' 50-200 ms)
DEFAULT_FRAME_LATENCY_S = 0.1


@dataclass(frozen=True, slots=True)
class VisionConfig:
    """Pylon segmentation settings. Hue is on OpenCV's 0..179 scale (degrees / 2); saturation
    and value 0..255. ``hue_min > hue_max`` means the hue range wraps through 0 (red cones)."""

    hue_min: int = 3
    hue_max: int = 22
    sat_min: int = 120
    sat_max: int = 255
    val_min: int = 40
    val_max: int = 255
    min_area_px: int = 40
    """Smallest blob area in full-resolution pixels."""
    aspect_min: float = 0.7
    """Smallest bounding-box height / width (a cone is about 1.6; a flat box is below 0.5)."""
    aspect_max: float = 4.0
    fill_min: float = 0.35
    """Smallest blob area / bounding-box area (a cone's silhouette fills about 0.6)."""
    fill_max: float = 0.88
    taper_min: float = 1.25
    """Smallest width ratio of the lower to the upper third of the blob (a cone is about 2);
    not checked when the blob touches the image border; 0 disables the check."""
    pylon_height_m: float = 0.46
    pylon_base_diameter_m: float = 0.28
    pylon_top_diameter_m: float = 0.04
    """Diameter of the cone's flat top (a traffic cone is truncated): the apex of a cone rebuilt
    from one side of its outline is this far inside the side line's top (0: a pointed cone)."""
    camera_height_m: float = 0.20
    """Camera above the ground (m): the size-based range counts the base seen from above
    (:mod:`lqd_hil.vision.pylon_geometry`); 0 gives the plain fy H / height."""
    camera_file: str | None = None
    """OpenCV calibration YAML; None = the default 640x480 60 deg camera without distortion."""
    downscale: int = 2
    """Colour mask computed at 1/downscale resolution (1, 2 or 4); refined at full resolution."""
    morph_open_px: int = 3
    """Opening kernel (mask pixels) that removes specks; 0 or 1 disables."""
    morph_close_px: int = 5
    """Vertical closing kernel (mask pixels) that bridges thin gaps such as a reflective band."""
    max_candidates: int = 4
    """How many of the largest blobs are refined and checked."""
    edge_split: int = 50
    """Upper Canny threshold (gradient magnitude of the BGR frame, low threshold half of it) of
    the edges along which a colour region that fails the shape checks is split into parts (a
    pylon touching a wall, floor or object of a similar colour); 0 disables the split."""
    outline_check: bool = True
    """Fit a straight line to each side of the blob's outline and take the bearing from the rows
    on both lines only; a blob whose sides are not a cone's mirror-image pair of lines (a
    same-colour object joined to one side) is reported unreliable, not given a bearing."""
    frame_latency_s: float = DEFAULT_FRAME_LATENCY_S
    """Exposure-to-receive delay (s) assumed for frames whose source gives no usable capture
    timestamp (streams, files, cameras outside V4L2): t_exposure = receive time - this. USB
    webcams are 50-200 ms late; measure yours with :func:`lqd_hil.vision.latency.estimate_latency`.
    0..1 s."""
    folder_fps: float = 30.0
    """Frames per second at which an image folder given as the camera is replayed (a camera's
    rate, so a recorded folder lasts as long as the run that recorded it); 0 = as fast as the
    images decode (offline use); otherwise 1..1000."""
    exposure: float | None = None
    """Manual exposure of a USB camera, in the driver's ``CAP_PROP_EXPOSURE`` units (V4L2 UVC:
    units of 100 us; DirectShow: log2 seconds); None (absent) = the camera's automatic
    exposure. What the camera accepted is reported when it opens."""
    white_balance_k: int | None = None
    """Fixed white balance of a USB camera, colour temperature in kelvin (2000..10000); None
    (absent) = automatic."""
    folder_loop: bool = False
    """Start an image folder again at its first image after the last (a bench test that never
    runs out of frames); false: the folder ends like a camera that stops."""

    def __post_init__(self) -> None:
        def need(cond: bool, key: str, what: str) -> None:
            if not cond:
                raise VisionConfigError(f"vision.{key} {what}, got {getattr(self, key)!r}")

        for key in ("hue_min", "hue_max"):
            need(_is_int(getattr(self, key)) and 0 <= getattr(self, key) <= 179, key,
                 "must be an integer 0..179 (OpenCV hue)")
        for key in ("sat_min", "sat_max", "val_min", "val_max"):
            need(_is_int(getattr(self, key)) and 0 <= getattr(self, key) <= 255, key,
                 "must be an integer 0..255")
        need(self.sat_min <= self.sat_max, "sat_min", "must be <= sat_max")
        need(self.val_min <= self.val_max, "val_min", "must be <= val_max")
        need(_is_int(self.min_area_px) and self.min_area_px >= 1, "min_area_px",
             "must be an integer >= 1")
        for key in ("aspect_min", "aspect_max", "fill_min", "fill_max", "taper_min",
                    "pylon_height_m", "pylon_base_diameter_m", "pylon_top_diameter_m"):
            val = getattr(self, key)
            need(_is_real(val) and math.isfinite(val) and val >= 0, key,
                 "must be a finite number >= 0")
        need(0 < self.aspect_min <= self.aspect_max, "aspect_min", "must be > 0 and <= aspect_max")
        need(0 < self.fill_min <= self.fill_max <= 1.0, "fill_min",
             "must satisfy 0 < fill_min <= fill_max <= 1")
        need(0.01 <= self.pylon_height_m <= 20.0, "pylon_height_m", "must be 0.01..20 m")
        need(0.005 <= self.pylon_base_diameter_m <= 20.0, "pylon_base_diameter_m",
             "must be 0.005..20 m")
        need(self.pylon_top_diameter_m < self.pylon_base_diameter_m, "pylon_top_diameter_m",
             "must be smaller than pylon_base_diameter_m")
        need(_is_real(self.camera_height_m) and 0.0 <= self.camera_height_m <= 10.0,
             "camera_height_m", "must be 0..10 m")
        need(self.camera_file is None or isinstance(self.camera_file, str), "camera_file",
             "must be a path string or absent")
        need(self.downscale in (1, 2, 4), "downscale", "must be 1, 2 or 4")
        for key in ("morph_open_px", "morph_close_px"):
            need(_is_int(getattr(self, key)) and 0 <= getattr(self, key) <= 31, key,
                 "must be an integer 0..31")
        need(_is_int(self.max_candidates) and 1 <= self.max_candidates <= 50, "max_candidates",
             "must be an integer 1..50")
        need(_is_int(self.edge_split) and 0 <= self.edge_split <= 1000, "edge_split",
             "must be an integer 0..1000 (0: no split)")
        need(isinstance(self.outline_check, bool), "outline_check", "must be true or false")
        need(_is_real(self.frame_latency_s) and math.isfinite(self.frame_latency_s)
             and 0.0 <= self.frame_latency_s <= 1.0, "frame_latency_s", "must be 0..1 s")
        need(_is_real(self.folder_fps) and (self.folder_fps == 0 or 1.0 <= self.folder_fps <= 1000.0),
             "folder_fps", "must be 0 (as fast as read) or 1..1000 frames per second")
        need(isinstance(self.folder_loop, bool), "folder_loop", "must be true or false")
        need(self.exposure is None or (_is_real(self.exposure) and math.isfinite(self.exposure)
                                       and -20.0 <= self.exposure <= 100000.0),
             "exposure", "must be a number -20..100000 (the driver's units) or absent")
        need(self.white_balance_k is None or (_is_int(self.white_balance_k)
                                              and 2000 <= self.white_balance_k <= 10000),
             "white_balance_k", "must be an integer 2000..10000 K or absent")

    @property
    def hue_wraps(self) -> bool:
        return self.hue_min > self.hue_max

    @property
    def expected_aspect(self) -> float:
        """Height / width of the pylon's silhouette seen from afar."""
        return self.pylon_height_m / self.pylon_base_diameter_m

    @classmethod
    def from_mapping(
        cls, data: Mapping[str, Any], base: VisionConfig | None = None
    ) -> VisionConfig:
        """Settings from a mapping (e.g. the [vision] table of a TOML file) over ``base``.

        Unknown keys are an error (a typo must not silently fall back to a default).
        """
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise VisionConfigError(f"unknown vision key(s) {unknown}; valid keys: {sorted(names)}")
        return dataclasses.replace(base if base is not None else cls(), **dict(data))


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_real(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def load_vision_config(path: str | Path) -> VisionConfig:
    """Read a TOML file: the ``[vision]`` table if there is one, else the top level.

    A relative ``camera_file`` is resolved against the TOML file's folder.
    """
    p = Path(path)
    try:
        with p.open("rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError as exc:
        raise VisionConfigError(f"config file {p} does not exist") from exc
    except tomllib.TOMLDecodeError as exc:
        raise VisionConfigError(f"{p}: invalid TOML: {exc}") from exc
    table = doc.get("vision", doc)
    if not isinstance(table, dict):
        raise VisionConfigError(f"{p}: [vision] must be a table")
    try:
        cfg = VisionConfig.from_mapping(table)
    except VisionConfigError as exc:
        raise VisionConfigError(f"{p}: {exc}") from exc
    except TypeError as exc:
        raise VisionConfigError(f"{p}: {exc}") from exc
    if cfg.camera_file is not None and not Path(cfg.camera_file).is_absolute():
        cfg = dataclasses.replace(cfg, camera_file=str(p.parent / cfg.camera_file))
    return cfg
