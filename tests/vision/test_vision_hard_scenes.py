"""The detector on the seeded hard scenes of ``sitl/scenes.py`` (a few per condition; the
benchmark ``benchmarks/vision_scenes.py`` scores 50 per condition): a pylon against a wall or a
floor of its own hue family, or touching orange clutter, is found with an unbiased bearing; one
cut by an object of its very colour is found or reported unreliable, never given a biased
bearing; nothing is found without a pylon."""

from __future__ import annotations

import math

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


def test_cut_pylon_is_found_or_unreliable_never_biased() -> None:
    det = PylonDetector()
    unreliable = 0
    for s in make_scenes("cut", 8, seed=12):
        assert s.visible_fraction >= 0.4, s.label
        d = det.detect(s.image)
        if d.detected:
            assert _err_deg(d.bearing_rad, s.bearing_rad) <= 0.2, s.label
        unreliable += int(d.unreliable)
    assert unreliable >= 2  # the check did fire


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
