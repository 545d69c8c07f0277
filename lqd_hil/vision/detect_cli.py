"""``lqd-hil detect IMAGE... [--json] [--overlay DIR]``: run the pylon detector on image files."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from lqd_hil.config import ConfigError, ensure_folder, load_config
from lqd_hil.vision.camera_model import CameraModel, load_camera_yaml
from lqd_hil.vision.config import VisionConfig, load_vision_config
from lqd_hil.vision.errors import InvalidFrameError, VisionError
from lqd_hil.vision.images import validate_frame
from lqd_hil.vision.segmentation import Detection, PylonDetector

__all__ = ["add_camera_option", "build_parser", "detect_main", "draw_overlay", "read_vision_config"]

EXIT_OK = 0
EXIT_BAD_IMAGE = 1
EXIT_USAGE = 2


def build_parser(prog: str = "lqd-hil detect") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description="Find the pylon in images; print per image: detected, bearing (rad, positive "
        "when the pylon is left of the image centre), pixel centroid, height in pixels, rough "
        "range and confidence.",
    )
    p.add_argument("images", nargs="+", metavar="IMAGE", help="image files (png, jpg, ...)")
    p.add_argument("--json", action="store_true",
                   help="one JSON object per image and line instead of text")
    p.add_argument("--overlay", metavar="DIR", type=Path,
                   help="write <name>.overlay.png per image: colour mask outline, centroid, axis")
    p.add_argument("--config", metavar="FILE", type=Path,
                   help="lqd-hil TOML config: its [vision] table is used (keys in docs/vision.md)")
    add_camera_option(p)
    return p


def add_camera_option(p: argparse.ArgumentParser) -> None:
    """``--camera FILE`` as ``detect`` and ``calibrate`` take it."""
    p.add_argument("--camera", metavar="FILE", type=Path,
                   help="OpenCV calibration YAML (overrides vision.camera_file); without one, "
                   "a distortion-free camera with 60 deg horizontal field of view at each "
                   "image's size")


def draw_overlay(
    img: NDArray[np.uint8], det: Detection, detector: PylonDetector
) -> NDArray[np.uint8]:
    """Copy of ``img`` with the colour mask outline (yellow: every candidate), and for a detection
    the centroid (green cross), the axis column of the bearing (green line) and a caption."""
    out = img.copy()
    mask = detector.colour_mask(img)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(out, contours, -1, (0, 255, 255), 1)
    h = out.shape[0]
    if det.detected:
        cam = detector.camera
        u_axis = cam.cx - cam.fx * math.tan(det.bearing_rad)  # undistorted column of the bearing
        cv2.line(out, (round(u_axis), 0), (round(u_axis), h - 1), (0, 200, 0), 1)
        centre = (round(det.u_px), round(det.v_px))
        cv2.drawMarker(out, centre, (0, 255, 0), cv2.MARKER_CROSS, 15, 2)
        text = (f"bearing {math.degrees(det.bearing_rad):+.2f} deg  range~{det.range_m:.2f} m  "
                f"conf {det.confidence:.2f}{'  border' if det.touches_border else ''}")
    else:
        text = "unreliable outline: no bearing" if det.unreliable else "no pylon"
    cv2.putText(out, text, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(out, text, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1,
                cv2.LINE_AA)
    return out


def side_of(bearing_rad: float) -> str:
    """"left", "right", or "centre" for a bearing that prints as 0.00 deg."""
    deg = round(math.degrees(bearing_rad), 2)
    return "centre" if deg == 0.0 else "left" if deg > 0 else "right"


def _format(path: str, det: Detection) -> str:
    if not det.detected:
        if det.unreliable:
            return (f"{path}: no pylon (unreliable: a region of the pylon's colour whose outline "
                    "is not a cone's, e.g. a same-colour object joined to it; no bearing)")
        return f"{path}: no pylon"
    side = side_of(det.bearing_rad)
    border = "  [touches border]" if det.touches_border else ""
    deg = math.degrees(det.bearing_rad)
    if side == "centre":
        deg = 0.0  # not "-0.00"
    return (f"{path}: detected  bearing={det.bearing_rad:+.5f} rad ({deg:+.2f} deg, {side})"
            f"  centroid=({det.u_px:.1f}, {det.v_px:.1f}) px  "
            f"height={det.height_px:.0f} px  range~{det.range_m:.2f} m  "
            f"confidence={det.confidence:.2f}{border}")


def _describe(exc: BaseException) -> str:
    """One line for the user: OpenCV's own errors span several lines and name its source files."""
    if isinstance(exc, cv2.error):
        return f"cannot be decoded by OpenCV ({getattr(exc, 'err', '') or 'error'})"
    if isinstance(exc, MemoryError):
        return "too large to decode in memory"
    return " ".join(str(exc).split())


def read_vision_config(path: Path) -> VisionConfig:
    """The ``[vision]`` section of a full ``lqd-hil`` config (its other sections are checked and
    ignored), or of a file with only that section, or a file of vision keys at the top level. A
    relative ``camera_file`` is resolved against the file's folder."""
    try:
        cfg = load_config(path).vision
    except ConfigError as exc:
        if "." in exc.key or not exc.message.startswith("unknown key"):
            raise
        return load_vision_config(path)  # vision keys at the top level (docs/vision.md)
    if cfg.camera_file is not None and not Path(cfg.camera_file).is_absolute():
        cfg = dataclasses.replace(cfg, camera_file=str(path.parent / cfg.camera_file))
    return cfg


def detect_main(argv: list[str]) -> int:
    """Entry point of ``lqd-hil detect``. Returns 0 when every image was processed, 1 when some
    image could not be read or had the wrong size for the calibration, 2 on a usage or config
    error."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return EXIT_OK if exc.code == 0 else EXIT_USAGE
    try:
        config = read_vision_config(args.config) if args.config else VisionConfig()
        cam_file = args.camera if args.camera else config.camera_file
        fixed_camera = load_camera_yaml(cam_file) if cam_file else None
        if args.overlay:
            ensure_folder("--overlay", args.overlay)
    except (VisionError, ConfigError, OSError) as exc:
        print(f"lqd-hil detect: {exc}", file=sys.stderr)
        return EXIT_USAGE

    detectors: dict[tuple[int, int], PylonDetector] = {}
    rc = EXIT_OK
    for path in args.images:
        try:
            raw = cv2.imread(path, cv2.IMREAD_COLOR)
            if raw is None:
                raise InvalidFrameError("cannot be read as an image (missing or corrupted file)")
            img = validate_frame(raw)
            size = (img.shape[1], img.shape[0])
            if fixed_camera is not None:
                validate_frame(img, (fixed_camera.width, fixed_camera.height))
            if size not in detectors:
                cam = fixed_camera if fixed_camera is not None else CameraModel.default(*size)
                detectors[size] = PylonDetector(config, cam)
            det = detectors[size].detect(img)
        except (VisionError, cv2.error, OSError, MemoryError) as exc:
            # One bad image (unreadable, too small or too large to decode, wrong size for the
            # calibration) is reported on its line; the batch goes on and the exit code is 1.
            rc = EXIT_BAD_IMAGE
            error = _describe(exc)
            if args.json:
                print(json.dumps({"image": path, "ok": False, "error": error}))
            else:
                print(f"{path}: error: {error}")
            continue
        if args.json:
            print(json.dumps({"image": path, "ok": True, **det.to_dict()}))
        else:
            print(_format(path, det))
        if args.overlay:
            out = args.overlay / f"{Path(path).stem}.overlay.png"
            if not cv2.imwrite(str(out), draw_overlay(img, det, detectors[size])):
                print(f"lqd-hil detect: cannot write {out}", file=sys.stderr)
                rc = EXIT_BAD_IMAGE
    return rc


if __name__ == "__main__":
    raise SystemExit(detect_main(sys.argv[1:]))
