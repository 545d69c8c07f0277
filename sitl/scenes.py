"""Seeded hard scenes for the pylon detector: the emulator's camera in conditions that break a
plain colour mask, each rendered with its truth.

Conditions (``CONDITIONS``; ``make_scenes(condition, count, seed)``):

- ``clean``: the emulator's default kind of scene (clutter of other colours).
- ``wall_dh{2,5,9}``: a wall of the pylon's hue family standing 0.3-2 m behind it, its hue
  ``dh`` steps (OpenCV's 0..179 scale) from the pylon's, its saturation and value those of a
  salmon, brick or terracotta wall; the colour mask joins pylon and wall into one region.
- ``floor_dh{2,5,9}``: the ground itself of such a colour (a wooden or brick-red floor).
- ``touching``: an orange box or drum of another shade beside the pylon, touching it in the image.
- ``cut``: a box of exactly the pylon's colour in front of one side of the pylon, hiding up to
  half of it, often rising above its tip: no edge separates them; the detector must rebuild the
  pylon from its free side or say it is unreliable, never give a biased bearing.
- ``shadow``: a strong cast shadow (40-65 % darker, bluish) whose edge crosses the pylon.
- ``highlight``: a specular streak on the pylon (blended towards white), as on glossy plastic.
- ``white_balance``: the whole frame's colour balance off by up to +-25 % per channel (sunset
  light, a camera's automatic white balance drifting).
- ``motion_blur``: a linear blur of 5-15 px at up to 20 deg from the horizontal (the rover
  turning).
- ``negative``: no pylon; same-hue walls, floors or orange clutter of the wrong shape.

Every scene is a pure function of (condition, seed, index). This module must not import lqd_hil.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from .camera import PylonConfig, Renderer, SceneConfig, SceneObject, SyntheticCameraConfig

__all__ = ["CONDITIONS", "HardScene", "make_scenes"]

CONDITIONS: tuple[str, ...] = (
    "clean", "wall_dh2", "wall_dh5", "wall_dh9", "floor_dh2", "floor_dh5", "floor_dh9",
    "touching", "cut", "shadow", "highlight", "white_balance", "motion_blur", "negative",
)
_PYLON_NE = (5.0, 0.0)
_POSES_PER_RENDERER = 4


@dataclass(frozen=True, slots=True)
class HardScene:
    """One rendered frame (BGR uint8, 640x480) and its truth.

    ``bearing_rad`` is positive left (NaN without a pylon); ``visible_fraction`` is the share of
    the pylon's silhouette not hidden by another object (1 except in ``cut``)."""

    image: NDArray[np.uint8]
    condition: str
    label: str
    has_pylon: bool
    bearing_rad: float
    range_m: float
    visible_fraction: float


def _hsv_to_bgr(h: float, s: float, v: float) -> tuple[int, int, int]:
    px = np.array([[[round(h) % 180, round(s), round(v)]]], np.uint8)
    b, g, r = (int(c) for c in cv2.cvtColor(px, cv2.COLOR_HSV2BGR)[0, 0])
    return (b, g, r)


def _pylon_hue(pylon: PylonConfig) -> float:
    px = np.array([[pylon.colour_bgr]], np.uint8)
    return float(cv2.cvtColor(px, cv2.COLOR_BGR2HSV)[0, 0, 0])


def _similar_colour(rng: np.random.Generator, hue: float, dh: float) -> tuple[int, int, int]:
    """A colour ``dh`` hue steps from ``hue`` (either side), saturated enough for the pylon's
    default colour bounds: salmon, brick or terracotta."""
    sign = 1.0 if rng.random() < 0.5 else -1.0
    return _hsv_to_bgr(hue + sign * dh, float(rng.uniform(150, 215)), float(rng.uniform(150, 235)))


def _pose(rng: np.random.Generator, near: float, far: float,
          off_deg: float = 22.0) -> tuple[float, float, float]:
    d = float(rng.uniform(near, far))
    los = float(rng.uniform(-0.5, 0.5))
    cn, ce = _PYLON_NE[0] - d * math.cos(los), _PYLON_NE[1] - d * math.sin(los)
    return cn, ce, los + float(rng.uniform(-1.0, 1.0)) * math.radians(off_deg)


def _base_scene(rng: np.random.Generator, **kw: object) -> SceneConfig:
    fields = {
        "ambient": float(rng.uniform(0.5, 0.8)),
        "sun_intensity": float(rng.uniform(0.15, 0.5)),
        "sun_azimuth_rad": float(rng.uniform(0, 2 * math.pi)),
        "sun_elevation_rad": float(rng.uniform(0.3, 1.2)),
        "clutter_count": int(rng.integers(3, 10)),
        "clutter_radius_m": (2.5, 14.0),
        "keep_clear_m": 2.5,
        **kw,
    }
    return SceneConfig(**fields)  # type: ignore[arg-type]


def _camera(rng: np.random.Generator) -> SyntheticCameraConfig:
    return SyntheticCameraConfig(
        gain=float(rng.uniform(0.85, 1.15)), exposure_amplitude=0.1,
        noise_sigma_dn=float(rng.uniform(1.0, 3.5)),
        blur_sigma_px=float(rng.choice([0.0, 0.0, 0.6])),
        jpeg_quality=int(rng.integers(70, 96)),
        jpeg_subsampling=str(rng.choice(["444", "420"])),
    )


def _wall(rng: np.random.Generator, cn: float, ce: float, colour: tuple[int, int, int]) -> SceneObject:
    """A wall perpendicular to the line of sight, 0.3-2 m behind the pylon."""
    los = math.atan2(_PYLON_NE[1] - ce, _PYLON_NE[0] - cn)
    behind = float(rng.uniform(0.3, 2.0))
    n = _PYLON_NE[0] + behind * math.cos(los)
    e = _PYLON_NE[1] + behind * math.sin(los)
    size = (float(rng.uniform(3.0, 8.0)), 0.1, float(rng.uniform(0.8, 2.5)))
    return SceneObject("box", n, e, size, colour, los + float(rng.uniform(-0.4, 0.4)))


def _beside(rng: np.random.Generator, cn: float, ce: float, colour: tuple[int, int, int],
            depth_frac: float, lateral_m: float, size: tuple[float, float, float],
            kind: str) -> SceneObject:
    """An object on the line of sight at ``depth_frac`` of the way from the pylon back to the
    camera (0: beside the pylon, negative: behind it), shifted ``lateral_m`` to one side."""
    d = math.hypot(_PYLON_NE[0] - cn, _PYLON_NE[1] - ce)
    los = math.atan2(_PYLON_NE[1] - ce, _PYLON_NE[0] - cn)
    back = depth_frac * d
    n = _PYLON_NE[0] - back * math.cos(los) - lateral_m * math.sin(los)
    e = _PYLON_NE[1] - back * math.sin(los) + lateral_m * math.cos(los)
    return SceneObject(kind, n, e, size, colour, los + float(rng.uniform(-0.3, 0.3)))


def _touching(rng: np.random.Generator, pose: tuple[float, float, float], pylon: PylonConfig,
              hue: float) -> SceneObject:
    """An orange box or drum of another shade just behind the pylon and to one side, so that in
    the image it touches or overlaps the pylon's side without hiding any of it."""
    colour = _similar_colour(rng, hue, float(rng.uniform(0, 5)))
    w, dep = float(rng.uniform(0.25, 0.5)), float(rng.uniform(0.25, 0.5))
    kind = "box" if rng.random() < 0.6 else "cylinder"
    size = (w, dep, float(rng.uniform(0.15, 0.6))) if kind == "box" else (w, w, float(rng.uniform(0.15, 0.6)))
    d = math.hypot(_PYLON_NE[0] - pose[0], _PYLON_NE[1] - pose[1])
    behind = 0.5 * math.hypot(w, dep) + 0.5 * pylon.base_diameter_m + 0.02
    side = 1.0 if rng.random() < 0.5 else -1.0
    # lateral offset at the pylon's distance that makes the object's inner edge meet the
    # pylon's side (up to 5 cm of overlap behind it), scaled to the object's depth
    lateral = side * (0.5 * pylon.base_diameter_m + 0.5 * w + float(rng.uniform(-0.05, 0.0)))
    return _beside(rng, pose[0], pose[1], colour, -behind / d, lateral * (1 + behind / d),
                   size, kind)


def _shadow(rng: np.random.Generator, img: NDArray[np.uint8], u: float, v: float) -> NDArray[np.uint8]:
    """Darken a half-plane whose soft edge runs through (u, v), bluish (lit by the sky only)."""
    h, w = img.shape[:2]
    ang = float(rng.uniform(0, math.pi))
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    dist = (xx - u) * math.cos(ang) + (yy - v) * math.sin(ang)
    edge = float(rng.uniform(0.7, 2.0))
    inside = 0.5 + 0.5 * np.tanh(dist / (2.0 * edge))
    dark = float(rng.uniform(0.35, 0.6))
    tint = np.array([dark * 1.15, dark * 1.0, dark * 0.9], np.float32)
    gain = 1.0 - inside[:, :, None] * (1.0 - tint[None, None, :])
    return np.clip(img * gain, 0, 255).astype(np.uint8)


def _highlight(rng: np.random.Generator, img: NDArray[np.uint8], renderer: Renderer,
               pose: tuple[float, float, float], range_m: float) -> NDArray[np.uint8]:
    """A soft vertical streak blended towards white over the pylon's middle height."""
    u, v = renderer.project_pylon(*pose, *_PYLON_NE)
    height_px = renderer.camera.fy_px * renderer.pylon.height_m / range_m
    half_w = 0.5 * renderer.camera.fx_px * renderer.pylon.base_diameter_m / range_m * 0.7
    uc = u + float(rng.uniform(-0.35, 0.35)) * half_w
    sw = max(1.0, float(rng.uniform(0.08, 0.18)) * half_w)
    h, w = img.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    a = np.exp(-0.5 * ((xx - uc) / sw) ** 2) * np.exp(-0.5 * ((yy - v) / (0.22 * height_px)) ** 4)
    a *= float(rng.uniform(0.6, 0.9))
    white = np.full_like(img, 250, dtype=np.float32)
    out = img.astype(np.float32) * (1 - a[:, :, None]) + white * a[:, :, None]
    return np.clip(out, 0, 255).astype(np.uint8)


def _white_balance(rng: np.random.Generator, img: NDArray[np.uint8]) -> NDArray[np.uint8]:
    gains = np.array([rng.uniform(0.75, 1.25), rng.uniform(0.85, 1.15), rng.uniform(0.75, 1.25)],
                     np.float32)
    return np.clip(img * gains[None, None, :], 0, 255).astype(np.uint8)


def _motion_blur(rng: np.random.Generator, img: NDArray[np.uint8]) -> NDArray[np.uint8]:
    n = int(rng.integers(5, 16))
    line = np.zeros((n, n), np.float32)
    line[n // 2, :] = 1.0
    rot = cv2.getRotationMatrix2D(((n - 1) / 2, (n - 1) / 2), float(rng.uniform(-20, 20)), 1.0)
    k = np.asarray(cv2.warpAffine(line, rot, (n, n)), np.float32)
    return np.asarray(cv2.filter2D(img, -1, k / k.sum()), np.uint8)


def _jpeg(img: NDArray[np.uint8], cam: SyntheticCameraConfig) -> NDArray[np.uint8]:
    sampling = {"444": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444,
                "420": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420}[cam.jpeg_subsampling]
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, cam.jpeg_quality,
                                         cv2.IMWRITE_JPEG_SAMPLING_FACTOR, sampling])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return np.asarray(cv2.imdecode(buf, cv2.IMREAD_COLOR), np.uint8)


def _visible_fraction(clear: NDArray[np.uint8], cut: NDArray[np.uint8],
                      empty: NDArray[np.uint8]) -> float:
    """Share of the pylon's pixels (where the frame differs from one without it) that still show
    the pylon once the cutting object is drawn."""
    pylon_px = np.abs(clear.astype(np.int16) - empty.astype(np.int16)).max(axis=2) > 30
    same = np.abs(cut.astype(np.int16) - clear.astype(np.int16)).max(axis=2) <= 30
    n = int(np.count_nonzero(pylon_px))
    return float(np.count_nonzero(pylon_px & same)) / n if n else 0.0


def make_scenes(condition: str, count: int, seed: int = 0,
                pylon: PylonConfig | None = None,
                range_m: tuple[float, float] | None = None) -> list[HardScene]:
    """``count`` scenes of ``condition`` (one of ``CONDITIONS``), reproducible from ``seed``.

    ``pylon`` (default: the emulator's orange cone) sets the pylon's shape and colour; the
    similar-hue colours follow its hue. ``range_m`` (low, high) overrides the condition's
    camera-to-pylon distances (e.g. 1-3 m for calibration frames)."""
    if condition not in CONDITIONS:
        raise ValueError(f"unknown condition {condition!r}; one of {CONDITIONS}")
    if count < 0:
        raise ValueError("count must be >= 0")
    pylon = pylon if pylon is not None else PylonConfig()
    hue = _pylon_hue(pylon)
    rng = np.random.default_rng([seed, CONDITIONS.index(condition)])
    out: list[HardScene] = []
    k = 0
    while len(out) < count:  # whole batches: scene i does not depend on count
        out.extend(_renderer_batch(condition, rng, k, hue, pylon, _POSES_PER_RENDERER, range_m))
        k += 1
    return out[:count]


def _renderer_batch(condition: str, rng: np.random.Generator, k: int, hue: float,
                    pylon: PylonConfig, n: int,
                    range_m: tuple[float, float] | None) -> list[HardScene]:
    cam = _camera(rng)
    seed = int(rng.integers(1 << 31))
    near, far = (1.0, 6.0)
    poses = [_pose(rng, near, far) for _ in range(n)]
    # Objects that depend on the pose are placed for the batch's first pose; the other poses of
    # the batch see them from elsewhere, still near the pylon.
    p0 = poses[0]
    objects: tuple[SceneObject, ...] = ()
    kw: dict[str, object] = {}
    if condition.startswith("wall_dh"):
        dh = float(condition.removeprefix("wall_dh"))
        objects = (_wall(rng, p0[0], p0[1], _similar_colour(rng, hue, dh)),)
        poses = [_pose(rng, 1.0, 4.0, 15.0) for _ in range(n)]
    elif condition.startswith("floor_dh"):
        dh = float(condition.removeprefix("floor_dh"))
        kw["ground_bgr"] = _similar_colour(rng, hue, dh)
    elif condition == "touching":
        poses = [_pose(rng, 1.5, 5.0, 12.0) for _ in range(n)]
    elif condition == "cut":
        poses = [_pose(rng, 2.0, 5.0, 12.0) for _ in range(n)]
    elif condition == "negative":
        choice = int(rng.integers(3))
        if choice == 0:
            objects = (_wall(rng, p0[0], p0[1], _similar_colour(rng, hue, float(rng.uniform(0, 9)))),)
        elif choice == 1:
            kw["ground_bgr"] = _similar_colour(rng, hue, float(rng.uniform(2, 9)))
        kw["similar_hue_clutter"] = True
        kw["clutter_radius_m"] = (2.0, 8.0)
    if range_m is not None:
        poses = [_pose(rng, *range_m, 15.0) for _ in range(n)]
    scene = _base_scene(rng, objects=objects, **kw)
    renderer = Renderer(camera=cam, pylon=pylon, scene=scene, seed=seed)
    out: list[HardScene] = []
    for j, pose in enumerate(poses):
        t_s = 0.9 * j
        truth = renderer.pylon_truth(*pose, *_PYLON_NE)
        dist_m = float(truth["range_m"])
        img = renderer.render(*pose, *_PYLON_NE, occluded=condition == "negative", t_s=t_s)
        visible = 1.0
        if condition == "touching":
            renderer = Renderer(camera=cam, pylon=pylon, seed=seed, scene=_base_scene(
                rng, objects=(_touching(rng, pose, pylon, hue),)))
            img = renderer.render(*pose, *_PYLON_NE, t_s=t_s)
        if condition == "cut":
            frac = float(rng.uniform(0.25, 0.45))
            w = float(rng.uniform(0.12, 0.2))
            side = 1.0 if rng.random() < 0.5 else -1.0
            # width and offset as seen at the pylon's distance, scaled to the box's depth
            lateral = side * (0.5 * w + float(rng.uniform(0.0, 0.06))) * (1 - frac)
            cut_obj = _beside(rng, pose[0], pose[1], pylon.colour_bgr, frac, lateral,
                              (w * (1 - frac), 0.03, float(rng.uniform(0.15, 0.5))), "box")
            cut_r = Renderer(camera=cam, pylon=pylon,
                             scene=_base_scene(np.random.default_rng(0), objects=(cut_obj,),
                                               clutter_count=0), seed=seed)
            plain_r = Renderer(camera=cam, pylon=pylon,
                               scene=_base_scene(np.random.default_rng(0), clutter_count=0),
                               seed=seed)
            dark = dataclasses.replace(cut_obj, colour_bgr=(0, 0, 0))
            dark_r = Renderer(camera=cam, pylon=pylon,
                              scene=_base_scene(np.random.default_rng(0), objects=(dark,),
                                                clutter_count=0), seed=seed)
            clear = plain_r.render(*pose, *_PYLON_NE, t_s=t_s)
            img = cut_r.render(*pose, *_PYLON_NE, t_s=t_s)
            empty = plain_r.render(*pose, *_PYLON_NE, occluded=True, t_s=t_s)
            visible = _visible_fraction(clear, dark_r.render(*pose, *_PYLON_NE, t_s=t_s), empty)
        elif condition == "shadow":
            u, v = renderer.project_pylon(*pose, *_PYLON_NE)
            img = _shadow(rng, img, u + float(rng.uniform(-5, 5)), v)
        elif condition == "highlight":
            img = _highlight(rng, img, renderer, pose, dist_m)
        elif condition == "white_balance":
            img = _white_balance(rng, img)
        elif condition == "motion_blur":
            img = _motion_blur(rng, img)
        has = condition != "negative"
        out.append(HardScene(_jpeg(img, cam), condition, f"{condition}-{k}-{j}", has,
                             float(truth["bearing_rad"]) if has else math.nan,
                             dist_m if has else math.nan, visible if has else 0.0))
    return out
