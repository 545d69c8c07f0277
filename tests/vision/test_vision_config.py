"""VisionConfig: defaults, validation with actionable messages, TOML loading."""

from __future__ import annotations

from pathlib import Path

import pytest

from lqd_hil.vision import VisionConfig, VisionConfigError, load_vision_config


def test_defaults_are_valid() -> None:
    cfg = VisionConfig()
    assert cfg.pylon_height_m == 0.46 and cfg.camera_file is None
    assert not cfg.hue_wraps
    assert cfg.expected_aspect == pytest.approx(0.46 / 0.28)


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("hue_max", 200, "hue_max"),
        ("sat_min", -1, "sat_min"),
        ("val_min", 10.5, "val_min"),
        ("aspect_min", 5.0, "aspect_min"),
        ("fill_max", 1.5, "fill_min"),
        ("pylon_height_m", 0.0, "pylon_height_m"),
        ("downscale", 3, "downscale"),
        ("min_area_px", True, "min_area_px"),
        ("camera_file", 5, "camera_file"),
        ("folder_fps", 0.5, "folder_fps"),  # a 2 s read slot would hold up a stop
        ("folder_fps", 1001.0, "folder_fps"),
        ("folder_fps", float("nan"), "folder_fps"),
        ("folder_loop", 1, "folder_loop"),
        ("edge_split", -1, "edge_split"),
        ("edge_split", 2.5, "edge_split"),
        ("outline_check", 1, "outline_check"),
        ("exposure", float("inf"), "exposure"),
        ("white_balance_k", 1500, "white_balance_k"),
        ("white_balance_k", 5000.0, "white_balance_k"),
    ],
)
def test_bad_values_rejected(key: str, value: object, match: str) -> None:
    with pytest.raises(VisionConfigError, match=match):
        VisionConfig.from_mapping({key: value})


def test_unknown_key_lists_valid_keys() -> None:
    with pytest.raises(VisionConfigError, match=r"unknown vision key.*'hue_mn'.*valid keys"):
        VisionConfig.from_mapping({"hue_mn": 3})


def test_toml_loading(tmp_path: Path) -> None:
    path = tmp_path / "lqd.toml"
    path.write_text('[vision]\nhue_min = 170\nhue_max = 10\ncamera_file = "cam.yaml"\n'
                    "pylon_height_m = 0.7\n")
    cfg = load_vision_config(path)
    assert cfg.hue_wraps and cfg.pylon_height_m == 0.7
    assert cfg.camera_file == str(tmp_path / "cam.yaml")  # relative to the TOML file
    flat = tmp_path / "flat.toml"
    flat.write_text("min_area_px = 100\n")
    assert load_vision_config(flat).min_area_px == 100
    bad = tmp_path / "bad.toml"
    bad.write_text("[vision\n")
    with pytest.raises(VisionConfigError, match="invalid TOML"):
        load_vision_config(bad)
    with pytest.raises(VisionConfigError, match="does not exist"):
        load_vision_config(tmp_path / "none.toml")
    typo = tmp_path / "typo.toml"
    typo.write_text("[vision]\nsat_minimum = 3\n")
    with pytest.raises(VisionConfigError, match=r"typo.toml.*sat_minimum"):
        load_vision_config(typo)
