"""The detector on the seeded hard scenes of ``sitl/scenes.py`` (a few per condition; the
benchmark ``benchmarks/vision_scenes.py`` scores 50 per condition): a pylon against a wall or a
floor of its own hue family, or touching orange clutter, is found with an unbiased bearing; one
cut by an object of its very colour is rebuilt from its free side, never given a biased bearing;
nothing is found without a pylon."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from lqd_hil.vision import PylonDetector, VisionConfig
from sitl.scenes import CONDITIONS, make_scenes

COLOUR_ONLY = VisionConfig(edge_split=0, outline_check=False, val_min=60)  # the earlier detector


def _err_deg(bearing: float, truth: float) -> float:
    return abs(math.degrees(math.remainder(bearing - truth, 2 * math.pi)))


@pytest.mark.parametrize("condition", ["wall_dh2", "wall_dh9", "floor_dh5", "touching"])
def test_pylon_against_its_own_colour_is_found(condition: str) -> None:
    scenes = make_scenes(condition, 8, seed=11)
    new, old = PylonDetector(), PylonDetector(COLOUR_ONLY)
    found = [(d, s) for s in scenes if (d := new.detect(s.image)).detected]
    assert len(found) >= 7, condition
    errs = [_err_deg(d.bearing_rad, s.bearing_rad) for d, s in found]
    assert np.median(errs) <= 0.1 and max(errs) <= 0.5, errs
    old_ok = sum(1 for s in scenes if (d := old.detect(s.image)).detected
                 and _err_deg(d.bearing_rad, s.bearing_rad) <= 0.5)
    assert old_ok <= 5, (condition, old_ok)  # not vacuous: the colour mask alone fails here


def test_cut_pylon_is_found_from_its_free_side_never_biased() -> None:
    det, old = PylonDetector(), PylonDetector(COLOUR_ONLY)
    found = old_ok = 0
    for s in make_scenes("cut", 8, seed=12):
        assert s.visible_fraction >= 0.4, s.label
        d = det.detect(s.image)
        if d.detected:
            assert _err_deg(d.bearing_rad, s.bearing_rad) <= 0.2, s.label
            found += 1
        o = old.detect(s.image)
        old_ok += int(o.detected and _err_deg(o.bearing_rad, s.bearing_rad) <= 0.2)
    assert found >= 7
    assert old_ok <= 4, old_ok  # not vacuous: the box joined to the pylon defeats the mask alone


def _drawn_cone(occluder_bgr: tuple[int, int, int]) -> tuple[np.ndarray, float]:
    """A truncated orange cone with its axis at column 300.0 (rows 150..330, base 110 px, top
    16 px) and a box of ``occluder_bgr`` in front of its right side, taller than the cone, drawn
    8x larger and averaged down (exact edge coverage); and the true bearing."""
    k = 8
    img = np.full((480 * k, 640 * k, 3), (90, 140, 90), np.uint8)
    u, top, base = 300.0, 150, 330
    poly = np.array([[u - 8, top], [u + 8, top], [u + 55, base], [u - 55, base]])
    # pixel centres at integers: the continuous coordinate x covers big pixels k x + k / 2
    cv2.fillPoly(img, [np.round((poly + 0.5) * k).astype(np.int32)], (0, 95, 255))
    cv2.rectangle(img, (304 * k, 120 * k), (380 * k, 360 * k), occluder_bgr, -1)
    img = cv2.resize(img, (640, 480), interpolation=cv2.INTER_AREA)
    cam = PylonDetector().camera
    return img, math.atan((cam.cx - u) / cam.fx)


def test_cone_rebuilt_from_one_side_only_behind_its_own_colour() -> None:
    # The default pylon's shape: 0.46 m high, base 0.28 m, top 0.04 m (base 110 px -> 16 px).
    det = PylonDetector()
    img, truth = _drawn_cone((0, 95, 255))
    d = det.detect(img)
    # 1 px = 0.1 deg; without the flat top's radius the apex would be 8 px (0.8 deg) off.
    assert d.detected and _err_deg(d.bearing_rad, truth) <= 0.04, d
    assert abs(d.height_px - 181) <= 2
    # The same box in grey hides that side instead of adding to it: no bearing from what is left.
    img, _ = _drawn_cone((128, 128, 128))
    assert not det.detect(img).detected


def test_nothing_found_without_a_pylon() -> None:
    det = PylonDetector()
    assert not any(det.detect(s.image).detected for s in make_scenes("negative", 12, seed=13))


def test_scenes_are_reproducible_and_independent_of_count() -> None:
    a = make_scenes("shadow", 5, seed=3)
    b = make_scenes("shadow", 2, seed=3)
    assert all(np.array_equal(x.image, y.image) for x, y in zip(a, b, strict=False))
    assert not np.array_equal(a[0].image, make_scenes("shadow", 1, seed=4)[0].image)
    with pytest.raises(ValueError, match="unknown condition"):
        make_scenes("fog", 1)
    assert "negative" in CONDITIONS
