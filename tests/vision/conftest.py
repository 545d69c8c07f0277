"""Images rendered by the emulator's camera, with the truth, for the vision tests.

Variation: range 0.9..8 m, pylon up to 25 deg off-centre, lighting (ambient, sun, exposure gain),
clutter of other colours and orange objects of the wrong shape, partial occlusion, blur, JPEG
quality and chroma subsampling. Everything is seeded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import pytest

from sitl.camera import Renderer, SceneConfig, SceneObject, SyntheticCameraConfig

PYLON_NE = (5.0, 0.0)


@dataclass(frozen=True)
class Sample:
    image: np.ndarray
    bearing_rad: float
    range_m: float
    occluded_part: bool
    label: str


def _decode(jpeg: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)


def _pose(rng: np.random.Generator) -> tuple[float, float, float]:
    """Camera on the approach side of the pylon, pylon within +-25 deg of the optical axis."""
    d = rng.uniform(0.9, 8.0)
    los = rng.uniform(-0.6, 0.6)  # azimuth camera -> pylon
    cn, ce = PYLON_NE[0] - d * math.cos(los), PYLON_NE[1] - d * math.sin(los)
    yaw = los + rng.uniform(-0.44, 0.44)
    return cn, ce, yaw


def _scene(rng: np.random.Generator, **kw: object) -> SceneConfig:
    return SceneConfig(
        ambient=float(rng.uniform(0.45, 0.8)),
        sun_intensity=float(rng.uniform(0.15, 0.6)),
        sun_azimuth_rad=float(rng.uniform(0, 2 * math.pi)),
        sun_elevation_rad=float(rng.uniform(0.2, 1.2)),
        clutter_count=int(rng.integers(4, 14)),
        clutter_radius_m=(2.5, 14.0),
        keep_clear_m=3.0,
        similar_hue_clutter=bool(rng.random() < 0.5),
        **kw,  # type: ignore[arg-type]
    )


def _camera(rng: np.random.Generator) -> SyntheticCameraConfig:
    return SyntheticCameraConfig(
        gain=float(rng.uniform(0.75, 1.3)),
        exposure_amplitude=0.15,
        noise_sigma_dn=float(rng.uniform(1.0, 4.0)),
        blur_sigma_px=float(rng.choice([0.0, 0.0, 0.7, 1.5])),
        jpeg_quality=int(rng.integers(50, 96)),
        jpeg_subsampling=str(rng.choice(["444", "420", "422"])),
    )


@pytest.fixture(scope="session")
def rendered() -> list[Sample]:
    rng = np.random.default_rng(2024)
    out: list[Sample] = []
    for k in range(10):  # scene variants, 6 poses each
        renderer = Renderer(camera=_camera(rng), scene=_scene(rng), seed=100 + k)
        for j in range(6):
            cn, ce, yaw = _pose(rng)
            truth = renderer.pylon_truth(cn, ce, yaw, *PYLON_NE)
            img = _decode(renderer.render_jpeg(cn, ce, yaw, *PYLON_NE, t_s=1.3 * j))
            out.append(Sample(img, float(truth["bearing_rad"]), float(truth["range_m"]), False,
                              f"scene{k}-pose{j}"))
    for k in range(8):  # partial occlusion: a post or a low box in front of one side
        cn, ce, yaw = _pose(rng)
        d = math.hypot(PYLON_NE[0] - cn, PYLON_NE[1] - ce)
        frac = 0.6
        on, oe = cn + frac * (PYLON_NE[0] - cn), ce + frac * (PYLON_NE[1] - ce)
        los = math.atan2(PYLON_NE[1] - ce, PYLON_NE[0] - cn)
        side = (0.05 + 0.04 * rng.random()) * frac * (1 if k % 2 else -1)  # lateral offset
        on, oe = on - side * math.sin(los), oe + side * math.cos(los)
        if k % 4 < 2:
            obj = SceneObject("cylinder", on, oe, (0.04 * frac, 0.04 * frac, 1.0), (60, 60, 60))
        else:
            obj = SceneObject("box", on, oe, (0.12 * frac, 0.05, 0.25 * frac), (190, 90, 30), los)
        renderer = Renderer(camera=_camera(rng), scene=_scene(rng, objects=(obj,)), seed=200 + k)
        truth = renderer.pylon_truth(cn, ce, yaw, *PYLON_NE)
        img = _decode(renderer.render_jpeg(cn, ce, yaw, *PYLON_NE, t_s=0.7 * k))
        out.append(Sample(img, float(truth["bearing_rad"]), d, True, f"occluded{k}"))
    return out


@pytest.fixture(scope="session")
def no_pylon() -> list[np.ndarray]:
    """Scenes without the pylon (removed), orange objects of the wrong shape in most."""
    rng = np.random.default_rng(77)
    imgs = []
    for k in range(6):
        scene = _scene(rng, occlusion="remove")
        scene = SceneConfig(**{**{f: getattr(scene, f) for f in scene.__slots__},
                               "similar_hue_clutter": k != 5,
                               "clutter_radius_m": (2.0, 6.0)})
        renderer = Renderer(camera=_camera(rng), scene=scene, seed=300 + k)
        for j in range(8):
            cn, ce = PYLON_NE[0] - 4.0 * math.cos(j), PYLON_NE[1] - 4.0 * math.sin(j)
            yaw = j * math.pi / 4 + rng.uniform(-0.3, 0.3)
            imgs.append(_decode(renderer.render_jpeg(cn, ce, yaw, *PYLON_NE, occluded=True,
                                                     t_s=0.5 * j)))
    return imgs
