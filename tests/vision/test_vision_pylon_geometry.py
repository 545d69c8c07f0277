"""Range from the pylon's apparent height: the inverse of the forward projection, and its limits."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from lqd_hil.vision.pylon_geometry import apparent_height_px, range_from_height_px

FY = 320.0 / math.tan(math.radians(30.0))


@given(rho=st.floats(0.5, 30.0), bearing=st.floats(-0.5, 0.5), height=st.floats(0.1, 2.0),
       radius=st.floats(0.0, 0.3), cam_h=st.floats(0.0, 1.5))
def test_inverse_of_the_projection(rho: float, bearing: float, height: float, radius: float,
                                   cam_h: float) -> None:
    if rho * math.cos(bearing) <= radius * 1.5:
        return
    px = apparent_height_px(rho, bearing, FY, height, radius, cam_h)
    assert px > 0
    assert range_from_height_px(px, bearing, FY, height, radius, cam_h) == pytest.approx(rho, rel=1e-9)


def test_no_base_or_camera_on_the_ground_is_the_plain_formula() -> None:
    px = 51.6
    plain = FY * 0.46 / px
    assert range_from_height_px(px, 0.0, FY, 0.46, 0.0, 0.2) == pytest.approx(plain, rel=1e-12)
    assert range_from_height_px(px, 0.0, FY, 0.46, 0.14, 0.0) == pytest.approx(plain, rel=1e-12)


def test_the_plain_formula_reads_short_near_the_pylon() -> None:
    """What the base correction is for: the default 0.46 m cone (R = 0.14 m), camera at 0.20 m."""
    for rho, short in ((5.0, 0.01), (1.0, 0.07)):
        px = apparent_height_px(rho, 0.0, FY, 0.46, 0.14, 0.20)
        plain = FY * 0.46 / px
        assert 1.0 - plain / rho == pytest.approx(short, abs=0.006)


@pytest.mark.parametrize("px", [0.0, -3.0, math.nan, math.inf])
def test_bad_heights_give_nan(px: float) -> None:
    assert math.isnan(range_from_height_px(px, 0.0, FY, 0.46, 0.14, 0.2))


def test_base_at_the_camera_plane_has_no_height() -> None:
    assert math.isnan(apparent_height_px(0.1, 0.0, FY, 0.46, 0.14, 0.2))
