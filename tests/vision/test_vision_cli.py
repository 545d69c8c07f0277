"""`lqd-hil detect`: text and JSON output, overlays, exit codes."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from lqd_hil.vision.detect_cli import detect_main
from sitl.camera import Renderer, SceneConfig, SyntheticCameraConfig


@pytest.fixture(scope="module")
def images(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("imgs")
    r = Renderer(scene=SceneConfig(clutter_count=4), seed=5)
    paths = {
        "left": d / "left.png",
        "empty": d / "empty.jpg",
        "broken": d / "broken.jpg",
        "big": d / "big.png",
    }
    cv2.imwrite(str(paths["left"]), r.render(0.0, 0.0, 0.2, 5.0, 0.0))  # pylon 0.2 rad left
    cv2.imwrite(str(paths["empty"]), r.render(0.0, 0.0, 0.0, 5.0, 0.0, occluded=True))
    paths["broken"].write_bytes(b"not an image at all")
    big = Renderer(camera=SyntheticCameraConfig(width=1280, height=720), scene=SceneConfig(clutter_count=0),
                   seed=1)
    cv2.imwrite(str(paths["big"]), big.render(1.0, 0.0, 0.1, 5.0, 0.0))
    return paths


def test_json_output_and_overlay(images, tmp_path: Path, capsys) -> None:
    out_dir = tmp_path / "ov"
    rc = detect_main([str(images["left"]), str(images["empty"]), str(images["big"]), "--json",
                      "--overlay", str(out_dir)])
    assert rc == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert [x["image"] for x in lines] == [str(images[k]) for k in ("left", "empty", "big")]
    left, empty, big = lines
    assert left["ok"] and left["detected"]
    assert left["bearing_rad"] == pytest.approx(0.2, abs=math.radians(0.3))  # positive = left
    assert left["u_px"] < 319.5 and left["range_m"] == pytest.approx(5.0, rel=0.2)
    assert empty["ok"] and not empty["detected"] and empty["bearing_rad"] is None
    # Another image size gets the default 60 deg camera at that size.
    assert big["detected"] and big["bearing_rad"] == pytest.approx(0.1, abs=math.radians(0.3))
    for k in ("left", "empty", "big"):
        ov = cv2.imread(str(out_dir / f"{images[k].stem}.overlay.png"))
        assert ov is not None and ov.shape == cv2.imread(str(images[k])).shape
        assert not np.array_equal(ov, cv2.imread(str(images[k])))  # something was drawn


def test_text_output_and_bad_image(images, capsys) -> None:
    rc = detect_main([str(images["left"]), str(images["broken"]), str(images["empty"])])
    out = capsys.readouterr().out.splitlines()
    assert rc == 1
    assert "detected" in out[0] and "bearing=+0.2" in out[0] and "left" in out[0]
    assert "error" in out[1] and "broken.jpg" in out[1]
    assert out[2].endswith("no pylon")


def test_config_and_camera_errors(images, tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[vision]\nhue_max = 999\n")
    assert detect_main([str(images["left"]), "--config", str(bad)]) == 2
    assert "hue_max" in capsys.readouterr().err
    assert detect_main([str(images["left"]), "--camera", str(tmp_path / "none.yaml")]) == 2
    assert detect_main(["--json"]) == 2  # no image given
    (tmp_path / "plain").write_text("x")
    capsys.readouterr()
    assert detect_main([str(images["left"]), "--overlay", str(tmp_path / "plain")]) == 2
    assert capsys.readouterr().err.startswith("lqd-hil detect: --overlay: cannot create the folder")
    # A calibration for 640x480 rejects the 1280x720 image, still processes the others.
    cam = tmp_path / "cam.yaml"
    fs = cv2.FileStorage(str(cam), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", np.array([[554.2563, 0, 319.5], [0, 554.2563, 239.5], [0, 0, 1]]))
    fs.release()
    capsys.readouterr()
    rc = detect_main([str(images["left"]), str(images["big"]), "--camera", str(cam), "--json"])
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert rc == 1 and lines[0]["detected"] and not lines[1]["ok"]
    assert "1280x720" in lines[1]["error"]


def _png_claiming(width: int, height: int) -> bytes:
    """A PNG header claiming a size OpenCV refuses to decode (more pixels than it allows)."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b""))


def test_help_and_options_before_the_images_through_lqd_hil(images, capsys) -> None:
    from lqd_hil.cli import main

    assert main(["detect", "-h"]) == 0
    assert "IMAGE" in capsys.readouterr().out
    assert main(["detect", "--json", str(images["left"])]) == 0
    assert json.loads(capsys.readouterr().out)["detected"] is True
    assert main(["detect", "--overlay", str(images["left"].parent / "ov"), str(images["left"])]) == 0
    assert "left" in capsys.readouterr().out


def test_a_batch_goes_on_past_an_image_opencv_cannot_decode(images, tmp_path: Path, capsys) -> None:
    bomb = tmp_path / "huge.png"
    bomb.write_bytes(_png_claiming(100_000, 100_000))
    rc = detect_main([str(images["left"]), str(bomb), str(images["empty"]), "--json"])
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert rc == 1 and len(lines) == 3
    assert lines[0]["detected"] and not lines[1]["ok"] and lines[2]["ok"]
    assert "\n" not in lines[1]["error"] and "decode" in lines[1]["error"]


def test_config_reads_the_vision_section_of_a_full_config(images, tmp_path: Path, capsys) -> None:
    full = tmp_path / "full.toml"
    full.write_text('[controller]\nkind = "ce"\n[estimator]\ninitial_range_m = 6.0\n')
    assert detect_main([str(images["left"]), "--config", str(full), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["detected"] is True
    # Its [vision] section is what counts: a hue range that excludes the orange pylon.
    full.write_text('[controller]\nkind = "ce"\n[vision]\nhue_min = 100\nhue_max = 120\n')
    assert detect_main([str(images["left"]), "--config", str(full), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["detected"] is False
    # Vision keys at the top level still work (docs/vision.md), a typo there is still an error.
    full.write_text("hue_min = 100\nhue_max = 120\n")
    assert detect_main([str(images["left"]), "--config", str(full), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["detected"] is False
    full.write_text("hue_minn = 100\n")
    assert detect_main([str(images["left"]), "--config", str(full)]) == 2
    assert "hue_minn" in capsys.readouterr().err
    # The other sections are checked like everywhere else.
    full.write_text("[controller]\nrate_hz = 1e9\n")
    assert detect_main([str(images["left"]), "--config", str(full)]) == 2
    assert "controller.rate_hz" in capsys.readouterr().err


def test_a_bearing_of_zero_is_centre() -> None:
    from lqd_hil.vision.detect_cli import _format, side_of
    from lqd_hil.vision.segmentation import Detection

    assert side_of(0.0) == "centre" and side_of(-0.0) == "centre"
    assert side_of(0.01) == "left" and side_of(-0.01) == "right"
    line = _format("x.png", Detection(True, 0.0, 319.5, 300.0, 80.0, 4.0, 0.9))
    assert "(+0.00 deg, centre)" in line
    assert "centre" in _format("x.png", Detection(True, -1e-7, 319.5, 300.0, 80.0, 4.0, 0.9))
