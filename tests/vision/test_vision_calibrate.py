"""``lqd-hil calibrate``: a pylon of a colour unlike the default found without bounds, its
section then used by ``detect`` on held-out frames; refusals when the frames do not show one
pylon clearly."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from lqd_hil.vision import CameraModel, PylonDetector, VisionConfig, load_vision_config
from lqd_hil.vision.calibrate_cli import CalibrationRefused, calibrate, calibrate_main
from lqd_hil.vision.detect_cli import detect_main
from sitl.camera import PylonConfig
from sitl.scenes import make_scenes

YELLOW = PylonConfig(colour_bgr=(0, 215, 245))  # hue ~28: outside the default 3..22
RED = PylonConfig(colour_bgr=(35, 20, 210))  # hue ~176: the bounds wrap through 0


def _write(folder: Path, scenes) -> list[str]:
    folder.mkdir()
    paths = []
    for i, s in enumerate(scenes):
        paths.append(str(folder / f"{i:02d}.png"))
        cv2.imwrite(paths[-1], s.image)
    return paths


def test_yellow_pylon_calibrated_then_found_on_held_out_frames() -> None:
    frames = [s.image for s in make_scenes("clean", 4, seed=1, pylon=YELLOW, range_m=(1.0, 3.0))]
    held = make_scenes("clean", 8, seed=2, pylon=YELLOW, range_m=(1.0, 6.0))
    cam = CameraModel.default()
    cal = calibrate(frames, cam)
    c = cal.config
    assert not c.hue_wraps and c.hue_min <= 28 <= c.hue_max and c.hue_max >= 30
    assert 0 < c.sat_min < 215 and c.taper_min > 1.25
    default, tuned = PylonDetector(VisionConfig(), cam), PylonDetector(c, cam)
    assert not any(default.detect(s.image).detected for s in held)  # not vacuous
    errs = []
    for s in held:
        det = tuned.detect(s.image)
        assert det.detected, s.label
        errs.append(abs(math.degrees(det.bearing_rad - s.bearing_rad)))
    assert np.median(errs) <= 0.1, errs


def test_red_pylon_through_the_commands(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _write(tmp_path / "cal", make_scenes("clean", 4, seed=3, pylon=RED, range_m=(1.0, 3.0)))
    held_scenes = make_scenes("clean", 6, seed=4, pylon=RED, range_m=(1.5, 6.0))
    held = _write(tmp_path / "held", held_scenes)
    toml = tmp_path / "red.toml"
    assert calibrate_main([str(tmp_path / "cal"), "--out", str(toml),
                           "--overlay", str(tmp_path / "ov")]) == 0
    assert len(list((tmp_path / "ov").glob("*.calibrate.png"))) == 4
    cfg = load_vision_config(toml)
    assert cfg.hue_wraps, (cfg.hue_min, cfg.hue_max)
    capsys.readouterr()
    assert detect_main(["--config", str(toml), "--json", *held]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert all(r["detected"] for r in rows), rows
    errs = [abs(math.degrees(r["bearing_rad"] - s.bearing_rad)) for r, s in zip(rows, held_scenes,
                                                                               strict=True)]
    assert np.median(errs) <= 0.1, errs


def test_refuses_frames_without_a_pylon(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    paths = _write(tmp_path / "neg", make_scenes("negative", 3, seed=5))
    assert calibrate_main(paths) == 1
    assert "refused: no compact cone-shaped region" in capsys.readouterr().err


def test_refuses_when_a_frame_lacks_the_pylon() -> None:
    frames = [s.image for s in make_scenes("clean", 3, seed=1, pylon=YELLOW, range_m=(1.0, 3.0))]
    frames.append(make_scenes("negative", 1, seed=6)[0].image)
    with pytest.raises(CalibrationRefused, match=r"missing, too small .* in frame 3"):
        calibrate(frames, CameraModel.default())


def test_refuses_two_pylons() -> None:
    scenes = make_scenes("clean", 3, seed=1, pylon=YELLOW, range_m=(2.0, 3.0))
    cam = CameraModel.default()
    frames = []
    for s in scenes:  # the pylon copied 150 px to the side: two pylons of the same colour
        _, mask = PylonDetector(calibrate([x.image for x in scenes], cam).config,
                                cam).detect_with_mask(s.image)
        assert mask is not None
        ys, xs = np.nonzero(mask)
        y0, y1, x0, x1 = ys.min() - 2, ys.max() + 3, xs.min() - 2, xs.max() + 3
        dx = 150 if x1 + 150 < cam.width else -150
        img = s.image.copy()
        img[y0:y1, x0 + dx:x1 + dx] = s.image[y0:y1, x0:x1]
        frames.append(img)
    with pytest.raises(CalibrationRefused, match=r"second pylon-like region|two pylon-like"):
        calibrate(frames, cam)


def test_usage_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert calibrate_main([]) == 2
    assert calibrate_main(["a.png", "--source", "0"]) == 2
    assert calibrate_main([str(tmp_path / "missing.png")] * 3) == 2
    assert "cannot be read" in capsys.readouterr().err


def test_frames_from_a_source(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # A video file stands in for a camera: --source reads frames as it would from one.
    video = tmp_path / "pylon.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (640, 480))
    for s in make_scenes("clean", 4, seed=1, pylon=YELLOW, range_m=(1.0, 3.0)):
        writer.write(s.image)
    writer.release()
    assert calibrate_main(["--source", str(video), "--frames", "4", "--interval", "0"]) == 0
    out = capsys.readouterr()
    cfg = VisionConfig.from_mapping(tomllib.loads(out.out)["vision"])
    assert cfg.hue_min <= 28 <= cfg.hue_max
    assert calibrate_main(["--source", str(video), "--frames", "9", "--interval", "0"]) == 2
    assert "end of" in capsys.readouterr().err
