"""The pylon's apparent height in the image and the range it implies (no OpenCV; shared by the
detector and the offline simulator's size-range sensor).

A horizontal pinhole camera (focal length ``fy`` in pixels) at ``camera_height_m`` above the
ground sees an upright cone of height H and base radius R whose axis is at horizontal range rho
and bearing b, i.e. at depth Z = rho cos b along the optical axis. The silhouette's top is the tip,
imaged at ``v_top = cy - fy (H - h) / Z``; its bottom is the base circle's point nearest the
camera, at depth Z - R and ground level, imaged at ``v_bot = cy + fy h / (Z - R)``. So the
apparent height is

    height_px / fy = (H - h) / Z + h / (Z - R)

and, solved for Z (the larger root of ``a Z^2 - (a R + H) Z + (H - h) R = 0`` with
``a = height_px / fy``), the range is rho = Z / cos b. With R = 0 or h = 0 this is the plain
``rho = fy H / height_px / cos b``, which reads short when the base is seen from above: by 1 % at
5 m and 7 % at 1 m for the default 0.46 m cone (R = 0.14 m) and a camera at 0.20 m.
"""

from __future__ import annotations

import math


def apparent_height_px(range_m: float, bearing_rad: float, fy_px: float, pylon_height_m: float,
                       base_radius_m: float, camera_height_m: float) -> float:
    """Height (px) of the cone's silhouette, tip to nearest base point (module doc); NaN when the
    base reaches the camera's plane (depth <= R)."""
    depth = range_m * math.cos(bearing_rad)
    if not depth > base_radius_m:
        return math.nan
    return fy_px * ((pylon_height_m - camera_height_m) / depth
                    + camera_height_m / (depth - base_radius_m))


def range_from_height_px(height_px: float, bearing_rad: float, fy_px: float, pylon_height_m: float,
                         base_radius_m: float, camera_height_m: float) -> float:
    """Horizontal range (m) to the cone's axis from its apparent height (the inverse of
    :func:`apparent_height_px`); NaN for a non-positive height."""
    if not (height_px > 0.0 and math.isfinite(height_px)):
        return math.nan
    a = height_px / fy_px
    b = a * base_radius_m + pylon_height_m
    disc = b * b - 4.0 * a * (pylon_height_m - camera_height_m) * base_radius_m
    depth = (b + math.sqrt(max(disc, 0.0))) / (2.0 * a)
    return depth / max(math.cos(bearing_rad), 1e-6)


def side_slope(pylon_height_m: float, base_diameter_m: float, top_diameter_m: float) -> float:
    """Outward slope of a truncated cone's side in the image: half-width gained per unit of
    height, ``(R - r) / H`` for base radius R, top radius r and height H (dimensionless; times
    fx / fy it is px of half-width per image row) for a level camera far from the cone; near
    it, perspective (the camera below the tip, the base seen from above) changes the slope of the
    silhouette's sides by some per cent (the detector accepts 0.7-1.4 times it)."""
    return 0.5 * (base_diameter_m - top_diameter_m) / pylon_height_m
