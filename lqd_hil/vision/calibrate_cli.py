"""``lqd-hil calibrate``: the pylon's colour bounds and shape limits from a few frames.

The pylon is found without prior colour bounds (docs/vision.md, "Calibration"):

1. hue histogram of the saturated pixels (S >= 90, V >= 40) of all frames, circular, smoothed;
   its peaks (at least 8 hue steps apart, the six highest) are the candidate colours;
2. for each candidate hue h: the detector with the bounds h +- 10, S >= 90, V >= 40 and loose
   shape limits runs on every frame; the candidate is confirmed when it finds one blob in every
   frame, none touching the image border, every one at least 24 px tall;
3. of the confirmed candidates the most saturated wins (median saturation of its blobs); two
   confirmed candidates at different places of a frame are two pylon-like objects: refused;
4. proposed bounds from the pixels of the blobs, with margins: hue from the 1st to the 99th
   percentile +- 4 steps (wrapping through 0 for red), saturation from the 2nd percentile - 30,
   value from the lower of the 2nd percentile - 30 and 0.6 x it (shade and dusk), upper bounds
   255; shape limits from the blobs' figures: aspect 0.75 x min .. 1.35 x max, fill min - 0.12 ..
   max + 0.08, taper 0.75 x min (0, off, when the pylon does not taper);
5. the proposal must find the pylon again in every frame, and nothing else once the pylon is
   painted over; otherwise it is refused.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from lqd_hil.config import ConfigError, ensure_folder
from lqd_hil.vision.camera_model import CameraModel, load_camera_yaml
from lqd_hil.vision.config import VisionConfig
from lqd_hil.vision.detect_cli import add_camera_option, draw_overlay, read_vision_config
from lqd_hil.vision.errors import FrameSourceError, InvalidFrameError, VisionError
from lqd_hil.vision.images import validate_frame
from lqd_hil.vision.segmentation import Detection, PylonDetector, blob_shape
from lqd_hil.vision.sources import IMAGE_SUFFIXES, CameraControls, CaptureSource

__all__ = ["Calibration", "CalibrationRefused", "calibrate", "calibrate_main", "to_toml"]

EXIT_OK, EXIT_REFUSED, EXIT_USAGE = 0, 1, 2
_SAT_FLOOR, _VAL_FLOOR = 90, 40
_SEARCH_HALF_HUE = 10
_MIN_HEIGHT_PX = 24
#: the keys calibration proposes, in the order written
KEYS = ("hue_min", "hue_max", "sat_min", "sat_max", "val_min", "val_max", "aspect_min",
        "aspect_max", "fill_min", "fill_max", "taper_min")


class CalibrationRefused(VisionError):
    """The frames do not show one pylon clearly; the message says why."""


@dataclass(frozen=True)
class Calibration:
    """The proposal (``config``: the base settings with the keys of ``KEYS`` replaced), the
    detections it gives on the frames and the figures measured on the pylon's pixels
    (``measured``: name -> (low, high))."""

    config: VisionConfig
    detections: tuple[Detection, ...]
    masks: tuple[NDArray[np.bool_], ...]
    measured: dict[str, tuple[float, float]]


def _hue_peaks(hsv_frames: list[NDArray[np.uint8]]) -> list[int]:
    hist = np.zeros(180)
    for hsv in hsv_frames:
        sel = (hsv[:, :, 1] >= _SAT_FLOOR) & (hsv[:, :, 2] >= _VAL_FLOOR)
        hist += np.bincount(hsv[:, :, 0][sel].ravel(), minlength=180)[:180]
    kernel = np.array([1.0, 2.0, 3.0, 2.0, 1.0]) / 9.0
    smooth = np.convolve(np.concatenate([hist[-2:], hist, hist[:2]]), kernel, "valid")
    peaks: list[int] = []
    for h in np.argsort(-smooth):
        if smooth[h] <= 0 or len(peaks) >= 6:
            break
        if all(min(abs(int(h) - p), 180 - abs(int(h) - p)) >= 8 for p in peaks):
            peaks.append(int(h))
    return peaks


def _wrap(h: float) -> int:
    return round(h) % 180


def _search_config(base: VisionConfig, hue: int) -> VisionConfig:
    return dataclasses.replace(
        base, hue_min=_wrap(hue - _SEARCH_HALF_HUE), hue_max=_wrap(hue + _SEARCH_HALF_HUE),
        sat_min=_SAT_FLOOR, sat_max=255, val_min=_VAL_FLOOR, val_max=255, aspect_min=0.5,
        aspect_max=6.0, fill_min=0.25, fill_max=0.95, taper_min=1.1)


def _circular_dh(h: NDArray[np.float64], centre: float) -> NDArray[np.float64]:
    return np.asarray((h - centre + 90.0) % 180.0 - 90.0, np.float64)


def calibrate(frames: list[NDArray[np.uint8]], camera: CameraModel,
              base: VisionConfig | None = None, names: list[str] | None = None) -> Calibration:
    """Colour bounds and shape limits of the one pylon the ``frames`` (BGR, the camera's size)
    show (module doc). Raises :class:`CalibrationRefused` with the reason when they do not
    show one pylon clearly."""
    base = base if base is not None else VisionConfig()
    names = names if names is not None else [f"frame {i}" for i in range(len(frames))]
    if not frames:
        raise CalibrationRefused("no frames")
    imgs = [validate_frame(f, (camera.width, camera.height)) for f in frames]
    hsvs = [np.asarray(cv2.cvtColor(f, cv2.COLOR_BGR2HSV), np.uint8) for f in imgs]
    peaks = _hue_peaks(hsvs)
    if not peaks:
        raise CalibrationRefused("no saturated colour in the frames")
    confirmed: list[tuple[float, int, list[Detection], list[NDArray[np.bool_]]]] = []
    best_partial = (0, -1, "")
    for hue in peaks:
        detector = PylonDetector(_search_config(base, hue), camera)
        dets, masks, missing = [], [], []
        for img, name in zip(imgs, names, strict=True):
            det, mask = detector.detect_with_mask(img)
            if (not det.detected or mask is None or det.touches_border
                    or det.height_px < _MIN_HEIGHT_PX):
                missing.append(name)
                continue
            dets.append(det)
            masks.append(mask)
        if missing:
            if len(dets) > best_partial[0]:
                best_partial = (len(dets), hue, ", ".join(missing))
            continue
        sat = float(np.median(np.concatenate([h[:, :, 1][m] for h, m in zip(hsvs, masks,
                                                                             strict=True)])))
        confirmed.append((sat, hue, dets, masks))
    if not confirmed:
        if best_partial[1] >= 0:
            raise CalibrationRefused(
                f"no compact cone-shaped region of one colour in every frame: the best, hue "
                f"{best_partial[1]}, is missing, too small (< {_MIN_HEIGHT_PX} px) or at the "
                f"image border in {best_partial[2]}")
        raise CalibrationRefused("no compact cone-shaped region of one colour in any frame")
    confirmed.sort(key=lambda c: -c[0])
    _, hue, dets, masks = confirmed[0]
    for _, other_hue, other_dets, _ in confirmed[1:]:
        for d0, d1, name in zip(dets, other_dets, names, strict=True):
            if math.hypot(d0.u_px - d1.u_px, d0.v_px - d1.v_px) > 0.5 * d0.height_px:
                raise CalibrationRefused(
                    f"two pylon-like objects (hues {hue} and {other_hue}) in {name}: show one")
    proposal, measured = _propose(base, hsvs, masks, hue)
    final = PylonDetector(proposal, camera)
    final_dets = []
    for img, mask, name in zip(imgs, masks, names, strict=True):
        det, found = final.detect_with_mask(img)
        if not det.detected or found is None or np.count_nonzero(found & mask) < 0.8 * np.count_nonzero(mask):
            raise CalibrationRefused(f"the proposed bounds do not find the pylon again in {name}")
        painted = img.copy()
        painted[cv2.dilate(found.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0] = (128, 128, 128)
        if final.detect(painted).detected:
            raise CalibrationRefused(f"a second pylon-like region of the same colour in {name}")
        final_dets.append(det)
    return Calibration(proposal, tuple(final_dets), tuple(masks), measured)


def _propose(base: VisionConfig, hsvs: list[NDArray[np.uint8]], masks: list[NDArray[np.bool_]],
             hue: int) -> tuple[VisionConfig, dict[str, tuple[float, float]]]:
    px = np.concatenate([h[m] for h, m in zip(hsvs, masks, strict=True)]).astype(np.float64)
    dh = _circular_dh(px[:, 0], hue)
    h_lo, h_hi = np.percentile(dh, [1, 99])
    s_lo = float(np.percentile(px[:, 1], 2))
    v_lo = float(np.percentile(px[:, 2], 2))
    shapes = [blob_shape(m) for m in masks]
    aspect = [s.aspect for s in shapes]
    fill = [s.fill for s in shapes]
    taper = [s.taper for s in shapes]
    measured = {
        "hue": (_wrap(hue + h_lo), _wrap(hue + h_hi)),
        "saturation": (s_lo, float(np.max(px[:, 1]))),
        "value": (v_lo, float(np.max(px[:, 2]))),
        "aspect": (min(aspect), max(aspect)),
        "fill": (min(fill), max(fill)),
        "taper": (min(taper), max(taper)),
    }
    cfg = dataclasses.replace(
        base,
        hue_min=_wrap(hue + math.floor(h_lo) - 4), hue_max=_wrap(hue + math.ceil(h_hi) + 4),
        sat_min=int(max(40, s_lo - 30)), sat_max=255,
        val_min=int(max(25, min(v_lo - 30, 0.6 * v_lo))), val_max=255,
        aspect_min=round(0.75 * min(aspect), 2), aspect_max=round(1.35 * max(aspect), 2),
        fill_min=round(max(0.05, min(fill) - 0.12), 2),
        fill_max=round(min(1.0, max(fill) + 0.08), 2),
        taper_min=round(0.75 * min(taper), 2) if min(taper) >= 1.3 else 0.0,
    )
    return cfg, measured


def to_toml(cal: Calibration, sources: list[str], camera_file: str | None) -> str:
    """The ``[vision]`` section of the proposal, with the measured figures as comments."""
    m = cal.measured
    lines = [
        f"# lqd-hil calibrate, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
        f"{len(sources)} frames: {', '.join(sources)}",
        f"# measured on the pylon: hue {m['hue'][0]:.0f}..{m['hue'][1]:.0f}, saturation "
        f"{m['saturation'][0]:.0f}..{m['saturation'][1]:.0f}, value {m['value'][0]:.0f}.."
        f"{m['value'][1]:.0f}, aspect {m['aspect'][0]:.2f}..{m['aspect'][1]:.2f}, fill "
        f"{m['fill'][0]:.2f}..{m['fill'][1]:.2f}, taper {m['taper'][0]:.2f}..{m['taper'][1]:.2f}",
        "[vision]",
    ]
    for key in KEYS:
        lines.append(f"{key} = {getattr(cal.config, key)!r}")
    if camera_file is not None:
        lines.append(f"camera_file = {camera_file!r}".replace("'", '"'))
    return "\n".join(lines) + "\n"


def build_parser(prog: str = "lqd-hil calibrate") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description="Find the one pylon shown in a few frames (the pylon 1-3 m away, in the "
        "light it will be used in), propose its colour bounds and shape limits and write them "
        "as a [vision] TOML section.")
    p.add_argument("images", nargs="*", metavar="IMAGE", help="image files or folders")
    p.add_argument("--source", metavar="SRC", help="take the frames from a camera index or "
                   "stream URL instead")
    p.add_argument("--frames", type=int, default=5, help="frames taken from --source (3..50)")
    p.add_argument("--interval", type=float, default=1.0,
                   help="seconds between the frames taken from --source (0..60)")
    p.add_argument("--out", metavar="FILE", type=Path,
                   help="write the section to FILE (default: print it)")
    p.add_argument("--overlay", metavar="DIR", type=Path,
                   help="write <name>.calibrate.png per frame: the pylon found and its outline")
    p.add_argument("--config", metavar="FILE", type=Path,
                   help="lqd-hil TOML config whose [vision] settings the proposal starts from "
                   "(pylon size, camera_file, exposure, white balance)")
    add_camera_option(p)
    return p


def _image_paths(items: list[str]) -> list[Path]:
    out: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            out += sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES)
        else:
            out.append(p)
    return out


def _grab(spec: str, n: int, interval_s: float, cfg: VisionConfig,
          size: tuple[int, int] | None) -> tuple[list[NDArray[np.uint8]], list[str], str]:
    """``n`` frames ``interval_s`` apart from a camera or stream, and what the camera accepted of
    the exposure and white balance asked for."""
    src = CaptureSource(int(spec) if spec.isdigit() else spec, size,
                        frame_latency_s=cfg.frame_latency_s,
                        controls=CameraControls(exposure=cfg.exposure,
                                                white_balance_k=cfg.white_balance_k))
    src.open()
    try:
        frames: list[NDArray[np.uint8]] = []
        deadline = time.monotonic()
        while len(frames) < n:
            try:
                frame = src.read()  # reading all the time keeps the newest frame fresh
            except InvalidFrameError:
                continue
            if time.monotonic() >= deadline:
                frames.append(np.array(frame.image))
                deadline = time.monotonic() + interval_s
        return frames, [f"{spec}#{i}" for i in range(n)], src.controls_summary
    finally:
        src.close()


def calibrate_main(argv: list[str]) -> int:
    """Entry point of ``lqd-hil calibrate``: 0 section written, 1 refused (the reason is
    printed), 2 usage, config or input error."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return EXIT_OK if exc.code == 0 else EXIT_USAGE
    err = sys.stderr
    if bool(args.images) == bool(args.source):
        print("lqd-hil calibrate: give image files or folders, or --source SRC (not both)",
              file=err)
        return EXIT_USAGE
    if not (3 <= args.frames <= 50 and 0 <= args.interval <= 60):
        print("lqd-hil calibrate: --frames must be 3..50 and --interval 0..60 s", file=err)
        return EXIT_USAGE
    try:
        base = read_vision_config(args.config) if args.config else VisionConfig()
        cam_file = str(args.camera) if args.camera else base.camera_file
        fixed = load_camera_yaml(cam_file) if cam_file else None
        if args.overlay:
            ensure_folder("--overlay", args.overlay)
        if args.source:
            size = (fixed.width, fixed.height) if fixed else None
            frames, names, accepted = _grab(args.source, args.frames, args.interval, base, size)
            if accepted:
                print(f"camera controls: {accepted}", file=err)
        else:
            paths = _image_paths(args.images)
            frames, names = [], []
            for path in paths:
                img = cv2.imread(str(path), cv2.IMREAD_COLOR)
                if img is None:
                    raise InvalidFrameError(f"{path}: cannot be read as an image")
                frames.append(np.asarray(img, np.uint8))
                names.append(path.name)
        if len(frames) < 3:
            print(f"lqd-hil calibrate: {len(frames)} frame(s); give at least 3", file=err)
            return EXIT_USAGE
        sizes = {(f.shape[1], f.shape[0]) for f in frames}
        if len(sizes) > 1:
            raise InvalidFrameError(f"the frames differ in size: {sorted(sizes)}")
        camera = fixed if fixed is not None else CameraModel.default(*sizes.pop())
        cal = calibrate(frames, camera, base, names)
    except CalibrationRefused as exc:
        print(f"lqd-hil calibrate: refused: {exc}", file=err)
        return EXIT_REFUSED
    except (VisionError, FrameSourceError, ConfigError, OSError, cv2.error) as exc:
        print(f"lqd-hil calibrate: {' '.join(str(exc).split())}", file=err)
        return EXIT_USAGE
    for name, det in zip(names, cal.detections, strict=True):
        far = "" if 0.7 <= det.range_m <= 4.0 else (
            f"  (outside 1-3 m for vision.pylon_height_m = {base.pylon_height_m} m)")
        print(f"{name}: pylon at bearing {math.degrees(det.bearing_rad):+.2f} deg, "
              f"{det.height_px:.0f} px tall, range ~{det.range_m:.2f} m{far}", file=err)
    text = to_toml(cal, names, cam_file)
    if args.overlay:
        detector = PylonDetector(cal.config, camera)
        for name, frame, det, mask in zip(names, frames, cal.detections, cal.masks, strict=True):
            out = draw_overlay(frame, det, detector)
            contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL,
                                           cv2.CHAIN_APPROX_NONE)
            cv2.drawContours(out, contours, -1, (255, 0, 255), 1)
            cv2.imwrite(str(args.overlay / f"{Path(name).stem}.calibrate.png"), out)
    if args.out:
        args.out.write_text(text)
        print(f"wrote {args.out}", file=err)
    else:
        print(text, end="")
    return EXIT_OK


if __name__ == "__main__":
    raise SystemExit(calibrate_main(sys.argv[1:]))
