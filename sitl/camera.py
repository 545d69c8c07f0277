"""Synthetic camera of the rover emulator: what a level pinhole camera on the front axle sees.

World frame: local NED at home, but heights are given as ``up_m`` (metres above the ground) so that
a world point is ``(north_m, east_m, up_m)``. The camera sits at the vehicle reference point (front
axle centre) at height ``h_cam_m``, optical axis horizontal along the heading ``yaw_ned`` (clockwise
from north). Camera coordinates: X right, Y down, Z forward; a point projects to
``u = fx X/Z + cx``, ``v = fy Y/Z + cy`` with pixel centres at integer coordinates.

The picture is built from a static part computed once (sky panorama, ground texture, noise bank,
ray directions of the ground rows) and a per-frame part: ground remap for the pose, panorama
columns for the heading, convex solids (pylon cone, clutter boxes and cylinders) drawn far to near
with flat shading and an anti-aliased silhouette, exposure gain, optional blur, sensor noise. The
pylon's projection is exact up to the 72-facet approximation of the cone (< 0.2 % of its width).

This module must not import lqd_hil.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from .physics import all_finite, wrap_pi

__all__ = [
    "PylonConfig",
    "Renderer",
    "SceneConfig",
    "SceneObject",
    "SyntheticCameraConfig",
]

_Z_NEAR_M = 0.05
_SHIFT = 4  # fixed-point bits for cv2 polygon vertices (1/16 px)
_SCALE = float(1 << _SHIFT)

Colour = tuple[int, int, int]
_JPEG_SAMPLING = {
    "444": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444,
    "422": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_422,
    "420": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420,
}


def _check(cond: bool, message: str) -> None:
    if not cond:
        raise ValueError(message)


def _colour(name: str, value: Colour) -> None:
    _check(
        len(value) == 3 and all(0 <= int(c) <= 255 for c in value),
        f"{name} must be three integers in 0..255 (B, G, R), got {value!r}",
    )


@dataclass(frozen=True, slots=True)
class SyntheticCameraConfig:
    """Pinhole intrinsics and image effects of the synthetic camera.

    ``fx``/``fy``/``cx``/``cy`` default (``None``) to the values implied by ``hfov_rad`` and the
    image size: ``fx = fy = (width/2)/tan(hfov/2)``, ``cx = (width-1)/2``, ``cy = (height-1)/2``.
    """

    width: int = 640
    height: int = 480
    hfov_rad: float = math.radians(60.0)
    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None
    h_cam_m: float = 0.20
    noise_sigma_dn: float = 2.5
    """Standard deviation of the additive Gaussian sensor noise, in 8-bit digital numbers."""
    gain: float = 1.0
    """Base exposure gain (1 = nominal)."""
    exposure_amplitude: float = 0.12
    """Relative amplitude of the slow exposure variation over time (0 = constant)."""
    exposure_period_s: float = 9.0
    blur_sigma_px: float = 0.0
    """Gaussian blur (defocus) in pixels; 0 = sharp."""
    jpeg_quality: int = 85
    jpeg_subsampling: str = "444"
    """JPEG chroma subsampling: "444" (none; colour edges stay at pixel resolution whichever
    decoder is used), "422" or "420" (as many webcams; FFmpeg's decoder then replicates chroma
    over 2-pixel blocks, so colour edges move by up to a pixel)."""

    def __post_init__(self) -> None:
        _check(16 <= self.width <= 8192 and 16 <= self.height <= 8192,
               f"image size must be 16..8192 px, got {self.width}x{self.height}")
        _check(0.0 < self.hfov_rad < math.pi, f"hfov_rad must be in (0, pi), got {self.hfov_rad}")
        for name in ("fx", "fy", "cx", "cy"):
            val = getattr(self, name)
            _check(val is None or all_finite(val), f"{name} must be finite, got {val!r}")
        _check(self.fx is None or self.fx > 0, "fx must be > 0")
        _check(self.fy is None or self.fy > 0, "fy must be > 0")
        _check(0.01 <= self.h_cam_m <= 10.0, f"h_cam_m must be 0.01..10 m, got {self.h_cam_m}")
        _check(0.0 <= self.noise_sigma_dn <= 50.0, "noise_sigma_dn must be 0..50")
        _check(0.05 <= self.gain <= 5.0, "gain must be 0.05..5")
        _check(0.0 <= self.exposure_amplitude < 1.0, "exposure_amplitude must be in [0, 1)")
        _check(self.exposure_period_s > 0.0, "exposure_period_s must be > 0")
        _check(0.0 <= self.blur_sigma_px <= 20.0, "blur_sigma_px must be 0..20")
        _check(1 <= self.jpeg_quality <= 100, "jpeg_quality must be 1..100")
        _check(self.jpeg_subsampling in _JPEG_SAMPLING,
               f"jpeg_subsampling must be one of {sorted(_JPEG_SAMPLING)}, "
               f"got {self.jpeg_subsampling!r}")

    @property
    def fx_px(self) -> float:
        return self.fx if self.fx is not None else (self.width / 2.0) / math.tan(self.hfov_rad / 2)

    @property
    def fy_px(self) -> float:
        return self.fy if self.fy is not None else self.fx_px

    @property
    def cx_px(self) -> float:
        return self.cx if self.cx is not None else (self.width - 1) / 2.0

    @property
    def cy_px(self) -> float:
        return self.cy if self.cy is not None else (self.height - 1) / 2.0


@dataclass(frozen=True, slots=True)
class PylonConfig:
    """The pylon: a (truncated) traffic cone standing on the ground, flat-shaded.

    Default: an 18-inch orange traffic cone (0.46 m high, 0.28 m base diameter).
    ``stripe_bands`` lists white reflective bands as (low, high) fractions of the height.
    """

    height_m: float = 0.46
    base_diameter_m: float = 0.28
    top_diameter_m: float = 0.04
    colour_bgr: Colour = (0, 95, 255)
    stripe_colour_bgr: Colour = (235, 235, 235)
    stripe_bands: tuple[tuple[float, float], ...] = ()
    segments: int = 72

    def __post_init__(self) -> None:
        _check(0.02 <= self.height_m <= 10.0,
               f"pylon height_m must be 0.02..10, got {self.height_m}")
        _check(0.01 <= self.base_diameter_m <= 10.0, "pylon base_diameter_m must be 0.01..10")
        _check(0.0 <= self.top_diameter_m <= self.base_diameter_m,
               "pylon top_diameter_m must be between 0 and base_diameter_m")
        _colour("pylon colour_bgr", self.colour_bgr)
        _colour("pylon stripe_colour_bgr", self.stripe_colour_bgr)
        for lo, hi in self.stripe_bands:
            _check(0.0 <= lo < hi <= 1.0, f"stripe band must satisfy 0 <= lo < hi <= 1: {(lo, hi)}")
        _check(8 <= self.segments <= 720, "pylon segments must be 8..720")


@dataclass(frozen=True, slots=True)
class SceneObject:
    """A static clutter object: ``kind`` "box" (size_m = width, depth, height; rotated by
    ``yaw_rad``) or "cylinder" (size_m = diameter, diameter, height)."""

    kind: str
    north_m: float
    east_m: float
    size_m: tuple[float, float, float]
    colour_bgr: Colour
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        _check(self.kind in ("box", "cylinder"), f"object kind must be box|cylinder: {self.kind!r}")
        for name, val in (("object north_m", self.north_m), ("object east_m", self.east_m)):
            _check(all_finite(val), f"{name} must be finite, got {val!r}")
        _check(len(self.size_m) == 3 and all(0.005 <= s <= 50.0 for s in self.size_m),
               f"object size_m must be three sizes 0.005..50 m, got {self.size_m}")
        _colour("object colour_bgr", self.colour_bgr)


# Clutter palette: colours well away from the orange of the pylon (hue 5..22 on OpenCV's scale).
_CLUTTER_PALETTE: tuple[Colour, ...] = (
    (190, 90, 30),    # blue
    (50, 140, 40),    # green
    (128, 128, 128),  # grey
    (215, 215, 215),  # white
    (130, 40, 120),   # purple
    (20, 200, 225),   # yellow (hue ~28)
    (40, 30, 160),    # dark red (hue ~178)
    (60, 60, 60),     # black-ish
    (160, 150, 40),   # teal
)
_SIMILAR_HUE: Colour = (0, 100, 250)


@dataclass(frozen=True, slots=True)
class SceneConfig:
    """Ground, sky, light and clutter.

    Random clutter (``clutter_count`` objects, colours from a palette away from orange) is placed by
    the renderer's seed at ``clutter_radius_m`` around ``clutter_centre_ne``, but never within
    ``keep_clear_m`` of the segment from the origin to ``clutter_centre_ne`` (the approach path of
    the default scene). ``similar_hue_clutter`` adds orange objects of the wrong shape (a low wide
    box and a thin tall pole). ``objects`` are placed as given, in addition.
    ``occlusion`` says what ``occluded=True`` does: "remove" draws no pylon, "screen" puts a grey
    board between camera and pylon.
    """

    ground_bgr: Colour = (70, 125, 95)
    sky_bgr: Colour = (235, 200, 160)
    horizon_bgr: Colour = (215, 205, 195)
    ambient: float = 0.62
    sun_intensity: float = 0.45
    sun_azimuth_rad: float = math.radians(135.0)
    sun_elevation_rad: float = math.radians(40.0)
    fog_distance_m: float = 60.0
    clutter_count: int = 10
    clutter_centre_ne: tuple[float, float] = (5.0, 0.0)
    clutter_radius_m: tuple[float, float] = (2.0, 14.0)
    keep_clear_m: float = 1.2
    similar_hue_clutter: bool = False
    objects: tuple[SceneObject, ...] = ()
    occlusion: str = "remove"
    texture_m_per_px: float = 0.02
    texture_size_px: int = 1024
    panorama_width_px: int = 2048

    def __post_init__(self) -> None:
        for name in ("ground_bgr", "sky_bgr", "horizon_bgr"):
            _colour(name, getattr(self, name))
        _check(0.0 <= self.ambient <= 2.0, "ambient must be 0..2")
        _check(0.0 <= self.sun_intensity <= 2.0, "sun_intensity must be 0..2")
        _check(all_finite(self.sun_azimuth_rad),
               f"sun_azimuth_rad must be finite, got {self.sun_azimuth_rad!r}")
        _check(0.0 <= self.sun_elevation_rad <= math.pi / 2, "sun_elevation_rad must be 0..pi/2")
        _check(self.fog_distance_m > 0.0, "fog_distance_m must be > 0")
        _check(0 <= self.clutter_count <= 200, "clutter_count must be 0..200")
        lo, hi = self.clutter_radius_m
        _check(0.0 <= lo <= hi, "clutter_radius_m must be (min, max) with 0 <= min <= max")
        _check(self.keep_clear_m >= 0.0, "keep_clear_m must be >= 0")
        _check(self.occlusion in ("remove", "screen"), "occlusion must be 'remove' or 'screen'")
        _check(0.001 <= self.texture_m_per_px <= 1.0, "texture_m_per_px must be 0.001..1")
        _check(64 <= self.texture_size_px <= 8192, "texture_size_px must be 64..8192")
        _check(256 <= self.panorama_width_px <= 16384, "panorama_width_px must be 256..16384")


@dataclass(frozen=True, slots=True)
class _Solid:
    """A convex solid as flat faces (world coordinates north, east, up)."""

    faces: tuple[NDArray[np.float64], ...]  # each (k, 3)
    normals: NDArray[np.float64]  # (F, 3) outward unit normals
    centres: NDArray[np.float64]  # (F, 3)
    colours: NDArray[np.float64]  # (F, 3) BGR base colour
    anchor: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))  # for depth sort


def _frustum_faces(
    r0: float, r1: float, z0: float, z1: float, n_seg: int
) -> tuple[list[NDArray[np.float64]], list[NDArray[np.float64]]]:
    """Side facets of a (truncated) cone or cylinder around the z axis between heights z0, z1."""
    ang = np.linspace(0.0, 2 * np.pi, n_seg + 1)
    c, s = np.cos(ang), np.sin(ang)
    faces: list[NDArray[np.float64]] = []
    normals: list[NDArray[np.float64]] = []
    slope = (r0 - r1) / (z1 - z0)  # outward normal tilts up by atan(slope)
    for i in range(n_seg):
        quad = [
            (r0 * c[i], r0 * s[i], z0),
            (r0 * c[i + 1], r0 * s[i + 1], z0),
            (r1 * c[i + 1], r1 * s[i + 1], z1),
            (r1 * c[i], r1 * s[i], z1),
        ]
        if r1 <= 0.0:
            quad = quad[:3]
        mid = 0.5 * (ang[i] + ang[i + 1])
        n = np.array([math.cos(mid), math.sin(mid), slope])
        faces.append(np.array(quad, dtype=np.float64))
        normals.append(n / np.linalg.norm(n))
    return faces, normals


def _disc(r: float, z: float, n_seg: int, up: bool) -> NDArray[np.float64]:
    ang = np.linspace(0.0, 2 * np.pi, n_seg, endpoint=False)
    pts = np.stack([r * np.cos(ang), r * np.sin(ang), np.full(n_seg, z)], axis=1)
    return pts if up else pts[::-1].copy()


def _make_solid(
    faces: list[NDArray[np.float64]],
    normals: list[NDArray[np.float64]],
    colours: list[Colour],
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> _Solid:
    off = np.asarray(offset, dtype=np.float64)
    fs = tuple(f + off for f in faces)
    return _Solid(
        faces=fs,
        normals=np.asarray(normals, dtype=np.float64),
        centres=np.asarray([f.mean(axis=0) for f in fs]),
        colours=np.asarray(colours, dtype=np.float64),
        anchor=off.copy(),
    )


def _cone_solid(p: PylonConfig) -> _Solid:
    """The pylon at the origin of its own frame: side facets split into colour bands, top disc."""
    edges = sorted({0.0, 1.0, *(x for band in p.stripe_bands for x in band)})
    faces: list[NDArray[np.float64]] = []
    normals: list[NDArray[np.float64]] = []
    colours: list[Colour] = []
    rb, rt, h = p.base_diameter_m / 2, p.top_diameter_m / 2, p.height_m
    for lo, hi in itertools.pairwise(edges):
        mid = 0.5 * (lo + hi)
        white = any(a <= mid <= b for a, b in p.stripe_bands)
        f, n = _frustum_faces(rb + (rt - rb) * lo, rb + (rt - rb) * hi, h * lo, h * hi, p.segments)
        faces += f
        normals += n
        colours += [p.stripe_colour_bgr if white else p.colour_bgr] * len(f)
    if rt > 0:
        faces.append(_disc(rt, h, p.segments, up=True))
        normals.append(np.array([0.0, 0.0, 1.0]))
        colours.append(p.colour_bgr)
    return _make_solid(faces, normals, colours)


def _object_solid(o: SceneObject) -> _Solid:
    w, d, h = o.size_m
    faces: list[NDArray[np.float64]] = []
    normals: list[NDArray[np.float64]] = []
    if o.kind == "cylinder":
        f, n = _frustum_faces(w / 2, w / 2, 0.0, h, 24)
        faces += f
        normals += n
        faces.append(_disc(w / 2, h, 24, up=True))
        normals.append(np.array([0.0, 0.0, 1.0]))
    else:
        cy, sy = math.cos(o.yaw_rad), math.sin(o.yaw_rad)
        corners = [(-d / 2, -w / 2), (d / 2, -w / 2), (d / 2, w / 2), (-d / 2, w / 2)]
        ring = np.array([(a * cy - b * sy, a * sy + b * cy) for a, b in corners])
        for i in range(4):
            a, b = ring[i], ring[(i + 1) % 4]
            faces.append(np.array([[a[0], a[1], 0.0], [b[0], b[1], 0.0],
                                   [b[0], b[1], h], [a[0], a[1], h]]))
            mid = 0.5 * (a + b)
            normals.append(np.array([mid[0], mid[1], 0.0]) / float(np.hypot(*mid)))
        faces.append(np.column_stack([ring, np.full(4, h)]))
        normals.append(np.array([0.0, 0.0, 1.0]))
    return _make_solid(faces, normals, [o.colour_bgr] * len(faces), (o.north_m, o.east_m, 0.0))


def _clip_near(poly: NDArray[np.float64], z_near: float) -> NDArray[np.float64]:
    """Sutherland-Hodgman clip of a camera-frame polygon (k, 3) against Z >= z_near."""
    out: list[NDArray[np.float64]] = []
    k = len(poly)
    for i in range(k):
        a, b = poly[i], poly[(i + 1) % k]
        ina, inb = a[2] >= z_near, b[2] >= z_near
        if ina:
            out.append(a)
        if ina != inb:
            t = (z_near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.asarray(out, dtype=np.float64).reshape(-1, 3)


def _fbm(rng: np.random.Generator, size: int, octaves: tuple[int, ...]) -> NDArray[np.float32]:
    """Smooth value noise in [-1, 1]-ish from a few upsampled random grids."""
    acc = np.zeros((size, size), np.float32)
    total = 0.0
    for i, cells in enumerate(octaves):
        grid = rng.standard_normal((cells, cells)).astype(np.float32)
        weight = 0.6**i
        # Upsample with a wrapped border of two cells and crop, so the texture tiles seamlessly.
        pad = 2
        scale = size / cells
        big = cv2.resize(np.pad(grid, pad, mode="wrap"),
                         (round((cells + 2 * pad) * scale),) * 2, interpolation=cv2.INTER_CUBIC)
        off = round(pad * scale)
        acc += weight * big[off : off + size, off : off + size]
        total += weight
    return acc / total


class Renderer:
    """Renders BGR frames of the synthetic camera; see the module docstring for the frames."""

    def __init__(
        self,
        camera: SyntheticCameraConfig | None = None,
        pylon: PylonConfig | None = None,
        scene: SceneConfig | None = None,
        seed: int = 0,
    ) -> None:
        self.camera = camera if camera is not None else SyntheticCameraConfig()
        self.pylon = pylon if pylon is not None else PylonConfig()
        self.scene = scene if scene is not None else SceneConfig()
        self._rng = np.random.default_rng(seed)
        cam, sc = self.camera, self.scene
        self._fx, self._fy = cam.fx_px, cam.fy_px
        self._cx, self._cy = cam.cx_px, cam.cy_px
        w, h = cam.width, cam.height
        self._exp_phase = float(self._rng.uniform(0, 2 * np.pi, 2)[0])
        se, sa = sc.sun_elevation_rad, sc.sun_azimuth_rad
        self._sun = np.array(
            [math.cos(se) * math.cos(sa), math.cos(se) * math.sin(sa), math.sin(se)]
        )

        # Sky rows (v <= cy) come from a panorama indexed by azimuth; ground rows (v > cy) are the
        # ground plane seen along fixed camera-frame rays.
        self._n_sky = int(min(h, max(0, math.floor(self._cy) + 1)))
        self._panorama = self._make_panorama()
        self._u_az = np.arctan((np.arange(w) - self._cx) / self._fx)  # azimuth offset per column
        rows = np.arange(self._n_sky, h, dtype=np.float64)
        z = self._fy * cam.h_cam_m / np.maximum(rows - self._cy, 1e-3)  # forward distance per row
        x = (np.arange(w)[None, :] - self._cx) / self._fx * z[:, None]
        self._ground_z = np.broadcast_to(z[:, None], x.shape).astype(np.float32)
        self._ground_x = x.astype(np.float32)
        fog = 1.0 - np.exp(-np.hypot(x, z[:, None]) / sc.fog_distance_m)
        self._fog = fog.astype(np.float32)[:, :, None]
        self._fog_colour = (self._fog * np.asarray(sc.horizon_bgr, np.float32)).astype(np.float32)
        self._texture = self._make_ground_texture()

        # Noise bank: a few int16 frames larger than the image, sliced at random offsets.
        self._noise_margin = 32
        if cam.noise_sigma_dn > 0:
            shape = (4, h + self._noise_margin, w + self._noise_margin, 3)
            self._noise: NDArray[np.int16] | None = np.round(
                self._rng.standard_normal(shape, dtype=np.float32) * cam.noise_sigma_dn
            ).astype(np.int16)
        else:
            self._noise = None

        self._cone = _cone_solid(self.pylon)
        self._objects = [_object_solid(o) for o in (*self._random_clutter(), *sc.objects)]

    # ----------------------------------------------------------------- static scene construction
    def _make_panorama(self) -> NDArray[np.uint8]:
        sc, n_rows, width = self.scene, self._n_sky, self.scene.panorama_width_px
        rows = np.arange(n_rows, dtype=np.float64)
        elev = np.arctan((self._cy - rows) / self._fy)  # elevation of each sky row (rad)
        t = np.clip(elev / math.radians(30.0), 0.0, 1.0)[:, None, None]
        horizon, zenith = np.asarray(sc.horizon_bgr, np.float64), np.asarray(sc.sky_bgr, np.float64)
        sky = (1 - t) * horizon + t * zenith
        pano = np.broadcast_to(sky, (n_rows, width, 3)).copy()
        # Distant treeline and buildings: elevation profile per azimuth column.
        az = np.linspace(0, 2 * np.pi, width, endpoint=False)
        prof = np.zeros(width)
        for k in range(1, 9):
            amp, phase = self._rng.uniform(0.2, 1.0), self._rng.uniform(0, 2 * np.pi)
            prof += amp / k * np.sin(k * az + phase)
        tree_elev = np.radians(2.5 + 1.5 * prof)
        tree_mask = elev[:, None] <= tree_elev[None, :]
        tree = np.array([45.0, 85.0, 60.0]) * (0.8 + 0.4 * self._rng.random((n_rows, width, 1)))
        pano = np.where(tree_mask[:, :, None], tree, pano)
        for _ in range(6):  # buildings: light rectangles in front of the trees
            c0 = int(self._rng.integers(0, width))
            cw = int(self._rng.integers(width // 80, width // 25))
            top = math.radians(float(self._rng.uniform(2.0, 6.0)))
            colour = np.array(self._rng.choice([[170, 175, 180], [150, 160, 175], [120, 120, 125]]))
            cols = np.arange(c0, c0 + cw) % width
            mask = elev <= top
            pano[np.ix_(mask, cols)] = colour
        return np.clip(pano, 0, 255).astype(np.uint8)

    def _make_ground_texture(self) -> NDArray[np.uint8]:
        sc, n = self.scene, self.scene.texture_size_px
        base = np.asarray(sc.ground_bgr, np.float32)
        low = _fbm(self._rng, n, (4, 16))
        high = _fbm(self._rng, n, (128, 512))
        shade = 1.0 + 0.18 * low + 0.16 * high
        tint = np.stack([np.zeros_like(low), 8.0 * low, -6.0 * low], axis=2)
        tex = base[None, None, :] * shade[:, :, None] + tint
        return np.clip(tex, 0, 255).astype(np.uint8)

    def _random_clutter(self) -> list[SceneObject]:
        sc, rng = self.scene, self._rng
        objs: list[SceneObject] = []
        cn, ce = sc.clutter_centre_ne
        seg_len = math.hypot(cn, ce)
        tries = 0
        while len(objs) < sc.clutter_count and tries < 50 * max(1, sc.clutter_count):
            tries += 1
            r = float(rng.uniform(*sc.clutter_radius_m))
            a = float(rng.uniform(0, 2 * np.pi))
            n, e = cn + r * math.cos(a), ce + r * math.sin(a)
            # distance of (n, e) to the segment origin -> clutter centre
            s = 0.0 if seg_len == 0 else min(max((n * cn + e * ce) / seg_len**2, 0.0), 1.0)
            size = (float(rng.uniform(0.2, 1.2)), float(rng.uniform(0.2, 1.2)),
                    float(rng.uniform(0.2, 1.5)))
            if math.hypot(n - s * cn, e - s * ce) < sc.keep_clear_m + 0.5 * max(size[:2]):
                continue
            kind = "box" if rng.random() < 0.6 else "cylinder"
            colour = _CLUTTER_PALETTE[int(rng.integers(len(_CLUTTER_PALETTE)))]
            objs.append(SceneObject(kind, n, e, size, colour, float(rng.uniform(0, np.pi))))
        if sc.similar_hue_clutter:
            for size, kind in (((0.9, 0.9, 0.12), "box"), ((0.05, 0.05, 1.3), "cylinder")):
                for _ in range(100):
                    r = float(rng.uniform(max(sc.clutter_radius_m[0], 2.0), 8.0))
                    a = float(rng.uniform(0, 2 * np.pi))
                    n, e = cn + r * math.cos(a), ce + r * math.sin(a)
                    s = 0.0 if seg_len == 0 else min(max((n * cn + e * ce) / seg_len**2, 0.0), 1.0)
                    if math.hypot(n - s * cn, e - s * ce) >= sc.keep_clear_m + 0.5:
                        objs.append(SceneObject(kind, n, e, size, _SIMILAR_HUE, float(a)))
                        break
        return objs

    # ----------------------------------------------------------------------------- per frame
    def _basis(self, yaw: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        fwd = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        right = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
        return fwd, right

    def _background(self, cn: float, ce: float, yaw: float) -> NDArray[np.uint8]:
        cam, sc = self.camera, self.scene
        img = np.empty((cam.height, cam.width, 3), np.uint8)
        if self._n_sky > 0:
            az = (yaw + self._u_az) % (2 * np.pi)
            pw = sc.panorama_width_px
            cols = (az * (pw / (2 * np.pi))).astype(np.intp) % pw
            img[: self._n_sky] = self._panorama[:, cols]
        if self._n_sky < cam.height:
            c, s = math.cos(yaw), math.sin(yaw)
            gz, gx = self._ground_z, self._ground_x
            inv = 1.0 / sc.texture_m_per_px
            map_n = (cn * inv + (c * inv) * gz - (s * inv) * gx).astype(np.float32)
            map_e = (ce * inv + (s * inv) * gz + (c * inv) * gx).astype(np.float32)
            ground = cv2.remap(self._texture, map_e, map_n, cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_WRAP)
            img[self._n_sky:] = (ground * (1.0 - self._fog) + self._fog_colour).astype(np.uint8)
        return img

    def _draw_solid(
        self,
        img: NDArray[np.uint8],
        solid: _Solid,
        offset: NDArray[np.float64],
        cam_pos: NDArray[np.float64],
        fwd: NDArray[np.float64],
        right: NDArray[np.float64],
        exposure: float,
    ) -> None:
        h, w = img.shape[:2]
        centres = solid.centres + offset
        visible = np.einsum("ij,ij->i", solid.normals, centres - cam_pos) < 0.0
        if not visible.any():
            return
        sc = self.scene
        shade = sc.ambient + sc.sun_intensity * np.maximum(solid.normals @ self._sun, 0.0)
        polys: list[NDArray[np.float64]] = []
        colours: list[NDArray[np.float64]] = []
        for i in np.flatnonzero(visible):
            d = solid.faces[i] + offset - cam_pos
            pc = np.column_stack([d @ right, -d[:, 2], d @ fwd])  # X right, Y down, Z forward
            if pc[:, 2].min() < _Z_NEAR_M:
                pc = _clip_near(pc, _Z_NEAR_M)
                if len(pc) < 3:
                    continue
            uv = np.column_stack([self._fx * pc[:, 0] / pc[:, 2] + self._cx,
                                  self._fy * pc[:, 1] / pc[:, 2] + self._cy])
            polys.append(uv)
            colours.append(np.clip(solid.colours[i] * shade[i] * exposure, 0, 255))
        if not polys:
            return
        allpts = np.concatenate(polys)
        lo = np.floor(allpts.min(axis=0)).astype(int) - 1
        hi = np.ceil(allpts.max(axis=0)).astype(int) + 2
        x0, y0 = max(int(lo[0]), 0), max(int(lo[1]), 0)
        x1, y1 = min(int(hi[0]), w), min(int(hi[1]), h)
        if x0 >= x1 or y0 >= y1:
            return
        origin = np.array([x0, y0], np.float64)
        # Limit coordinates so that fixed-point vertices stay far inside int32.
        lim = 4.0 * max(w, h)

        def fixed(p: NDArray[np.float64]) -> NDArray[np.int32]:
            q = np.clip(p - origin, -lim, lim)
            return np.round(q * _SCALE).astype(np.int32)

        hull = cv2.convexHull(fixed(allpts).reshape(-1, 1, 2))
        roi = img[y0:y1, x0:x1]
        layer = roi.copy()
        mean_colour = tuple(float(c) for c in np.mean(colours, axis=0))
        # The hull, widened by a pixel, in the mean colour: every pixel the anti-aliased alpha
        # touches gets an object colour, not the background.
        cv2.fillConvexPoly(layer, hull, mean_colour, cv2.LINE_8, _SHIFT)
        cv2.polylines(layer, [hull], True, mean_colour, 3, cv2.LINE_8, _SHIFT)
        for uv, col in zip(polys, colours, strict=True):
            cv2.fillConvexPoly(layer, fixed(uv), tuple(float(c) for c in col), cv2.LINE_8, _SHIFT)
        # Coverage of the silhouette by supersampling (OpenCV's LINE_AA polygons come out about
        # half a pixel too large on every side, which would bias the apparent size).
        ss = 4 if roi.shape[0] * roi.shape[1] <= 120_000 else 2
        fine = np.zeros((roi.shape[0] * ss, roi.shape[1] * ss), np.uint8)
        hull_fine = np.round((hull.astype(np.float64) / _SCALE + 0.5) * ss * _SCALE - 0.5 * _SCALE)
        cv2.fillConvexPoly(fine, hull_fine.astype(np.int32), 255, cv2.LINE_8, _SHIFT)
        alpha = cv2.resize(fine, (roi.shape[1], roi.shape[0]), interpolation=cv2.INTER_AREA)
        a = alpha.astype(np.float32)[:, :, None] * (1.0 / 255.0)
        roi[...] = (roi + (layer.astype(np.float32) - roi) * a + 0.5).astype(np.uint8)

    def _exposure(self, t_s: float) -> float:
        cam = self.camera
        ph = 2 * np.pi * t_s / cam.exposure_period_s
        wobble = 0.7 * math.sin(ph + self._exp_phase) + 0.3 * math.sin(2.7 * ph + 1.3)
        return cam.gain * (1.0 + cam.exposure_amplitude * wobble)

    def render(
        self,
        cam_north_m: float,
        cam_east_m: float,
        cam_yaw_ned_rad: float,
        pylon_north_m: float,
        pylon_east_m: float,
        occluded: bool = False,
        t_s: float = 0.0,
    ) -> NDArray[np.uint8]:
        """One BGR uint8 frame (height x width x 3) seen from the given true pose at time t_s."""
        for name, val in (("cam_north_m", cam_north_m), ("cam_east_m", cam_east_m),
                          ("cam_yaw_ned_rad", cam_yaw_ned_rad), ("pylon_north_m", pylon_north_m),
                          ("pylon_east_m", pylon_east_m), ("t_s", t_s)):
            _check(all_finite(float(val)), f"{name} must be finite, got {float(val)!r}")
        cam = self.camera
        img = self._background(cam_north_m, cam_east_m, cam_yaw_ned_rad)
        fwd, right = self._basis(cam_yaw_ned_rad)
        cam_pos = np.array([cam_north_m, cam_east_m, cam.h_cam_m])
        pylon_pos = np.array([pylon_north_m, pylon_east_m, 0.0])
        items: list[tuple[float, _Solid, NDArray[np.float64]]] = [
            (float(np.hypot(*(s.anchor[:2] - cam_pos[:2]))), s, np.zeros(3)) for s in self._objects
        ]
        dist = float(np.hypot(*(pylon_pos[:2] - cam_pos[:2])))
        if not occluded:
            items.append((dist, self._cone, pylon_pos))
        elif self.scene.occlusion == "screen" and dist > 0.3:
            items.append((0.0, self._screen(cam_pos, pylon_pos, dist), np.zeros(3)))
        items.sort(key=lambda it: -it[0])
        # Exposure is applied to the background here and to object colours while drawing, so that
        # anti-aliased edges blend consistently.
        gain = self._exposure(t_s)
        if abs(gain - 1.0) > 1e-6:
            img = np.asarray(cv2.convertScaleAbs(img, alpha=gain), np.uint8)
        for _, solid, off in items:
            self._draw_solid(img, solid, off, cam_pos, fwd, right, gain)
        if cam.blur_sigma_px > 0:
            img = np.asarray(cv2.GaussianBlur(img, (0, 0), cam.blur_sigma_px), np.uint8)
        if self._noise is not None:
            k = int(self._rng.integers(self._noise.shape[0]))
            dy, dx = (int(x) for x in self._rng.integers(0, self._noise_margin, 2))
            noise = self._noise[k, dy:dy + cam.height, dx:dx + cam.width]
            img = np.asarray(cv2.add(img, noise, dtype=cv2.CV_8U), np.uint8)
        return img

    def _screen(
        self, cam_pos: NDArray[np.float64], pylon_pos: NDArray[np.float64], dist: float
    ) -> _Solid:
        """A grey board half-way between camera and pylon, wide and tall enough to hide it."""
        frac = 0.5 if dist > 1.0 else 0.3
        centre = cam_pos[:2] + frac * (pylon_pos[:2] - cam_pos[:2])
        los = math.atan2(pylon_pos[1] - cam_pos[1], pylon_pos[0] - cam_pos[0])
        width = 3.0 * self.pylon.base_diameter_m + 0.2
        obj = SceneObject("box", float(centre[0]), float(centre[1]),
                          (width, 0.03, 1.5 * self.pylon.height_m + 0.1), (110, 110, 110), los)
        return _object_solid(obj)

    def render_jpeg(
        self,
        cam_north_m: float,
        cam_east_m: float,
        cam_yaw_ned_rad: float,
        pylon_north_m: float,
        pylon_east_m: float,
        occluded: bool = False,
        t_s: float = 0.0,
    ) -> bytes:
        """The frame of :meth:`render`, JPEG-encoded at ``camera.jpeg_quality``."""
        img = self.render(cam_north_m, cam_east_m, cam_yaw_ned_rad, pylon_north_m, pylon_east_m,
                          occluded, t_s)
        cam = self.camera
        params = [cv2.IMWRITE_JPEG_QUALITY, cam.jpeg_quality,
                  cv2.IMWRITE_JPEG_SAMPLING_FACTOR, _JPEG_SAMPLING[cam.jpeg_subsampling]]
        ok, buf = cv2.imencode(".jpg", img, params)
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        return buf.tobytes()

    def project_pylon(
        self,
        cam_north_m: float,
        cam_east_m: float,
        cam_yaw_ned_rad: float,
        pylon_north_m: float,
        pylon_east_m: float,
        occluded: bool = False,
        t_s: float = 0.0,
    ) -> tuple[float, float]:
        """Pixel (u, v) of the pylon axis at mid-height, from the truth; (nan, nan) if behind.

        ``occluded`` and ``t_s`` are accepted for symmetry with :meth:`render` and ignored.
        """
        fwd, right = self._basis(cam_yaw_ned_rad)
        d = np.array([pylon_north_m - cam_north_m, pylon_east_m - cam_east_m,
                      self.pylon.height_m / 2 - self.camera.h_cam_m])
        x, y, z = float(d @ right), float(-d[2]), float(d @ fwd)
        if z <= 1e-9:
            return (math.nan, math.nan)
        return (self._fx * x / z + self._cx, self._fy * y / z + self._cy)

    def pylon_truth(
        self,
        cam_north_m: float,
        cam_east_m: float,
        cam_yaw_ned_rad: float,
        pylon_north_m: float,
        pylon_east_m: float,
    ) -> dict[str, float | bool]:
        """Bearing (positive left, rad), range (m), pixel of the axis and whether it is in view."""
        dn, de = pylon_north_m - cam_north_m, pylon_east_m - cam_east_m
        az = math.atan2(de, dn)
        bearing = wrap_pi(cam_yaw_ned_rad - az)
        u, v = self.project_pylon(cam_north_m, cam_east_m, cam_yaw_ned_rad, pylon_north_m,
                                  pylon_east_m)
        in_view = bool(math.isfinite(u) and 0 <= u <= self.camera.width - 1
                       and 0 <= v <= self.camera.height - 1)
        return {"bearing_rad": bearing, "range_m": math.hypot(dn, de), "u_px": u, "v_px": v,
                "in_view": in_view}
