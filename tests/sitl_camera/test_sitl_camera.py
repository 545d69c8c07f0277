"""The synthetic camera draws the pylon where the pinhole projection of the true pose puts it."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from sitl.camera import PylonConfig, Renderer, SceneConfig, SceneObject, SyntheticCameraConfig

FX = 320 / math.tan(math.radians(30))
CX, CY = 319.5, 239.5
H_CAM = 0.20


def _geometry(cam_n, cam_e, yaw, pn, pe, pylon: PylonConfig):
    """Independent expectation: axis column, tip row and base row of the pylon in the image."""
    dn, de = pn - cam_n, pe - cam_e
    z0 = dn * math.cos(yaw) + de * math.sin(yaw)  # depth of the axis
    x0 = -dn * math.sin(yaw) + de * math.cos(yaw)
    d = math.hypot(dn, de)
    az = math.atan2(x0, z0)
    half = math.asin(pylon.base_diameter_m / 2 / d)
    u_left = CX + FX * math.tan(az - half)
    u_right = CX + FX * math.tan(az + half)
    v_tip = CY - FX * (pylon.height_m - H_CAM) / (z0 - pylon.top_diameter_m / 2)
    v_base = CY + FX * H_CAM / (z0 - pylon.base_diameter_m / 2)
    return CX + FX * x0 / z0, u_left, u_right, v_tip, v_base, az


def _poses(rng: np.random.Generator, n: int):
    """Random camera poses 0.9..8 m from the pylon, the whole cone inside the image."""
    pylon = PylonConfig()
    out = []
    while len(out) < n:
        pn, pe = rng.uniform(-3, 8), rng.uniform(-3, 3)
        d = rng.uniform(0.9, 8.0)
        los = rng.uniform(-np.pi, np.pi)  # azimuth camera -> pylon
        off = rng.uniform(-0.45, 0.45)  # pylon bearing off the optical axis
        cam_n, cam_e = pn - d * math.cos(los), pe - d * math.sin(los)
        yaw = math.remainder(los + off, 2 * math.pi)
        _, ul, ur, vt, vb, _ = _geometry(cam_n, cam_e, yaw, pn, pe, pylon)
        if ul > 3 and ur < 636 and vt > 3 and vb < 476:
            out.append((cam_n, cam_e, yaw, pn, pe))
    return out


def test_pylon_pixel_matches_projection_of_true_pose(measure_pylon) -> None:
    """Over many poses (off-centre, rotated, near and far) the pylon seen in the decoded JPEG sits
    within 1 px of the truth: axis column from the angular centre of its horizontal extent,
    vertical centre from the cone's geometry (tip and nearest base point)."""
    scene = SceneConfig(clutter_count=12, clutter_radius_m=(9.5, 15.0))
    renderer = Renderer(scene=scene, seed=3)
    rng = np.random.default_rng(11)
    errs = []
    for i, pose in enumerate(_poses(rng, 40)):
        jpeg = renderer.render_jpeg(*pose, t_s=0.37 * i)
        img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        blob = measure_pylon(img)
        assert blob is not None, pose
        u_axis, _ul, _ur, vt, vb, _az = _geometry(*pose, renderer.pylon)
        u_proj, v_proj = renderer.project_pylon(*pose)
        # The renderer's own projection of the axis at mid-height agrees with ours exactly.
        dn, de = pose[3] - pose[0], pose[4] - pose[1]
        z0 = dn * math.cos(pose[2]) + de * math.sin(pose[2])
        assert u_proj == pytest.approx(u_axis, abs=1e-9)
        assert v_proj == pytest.approx(CY + FX * (H_CAM - 0.23) / z0, abs=1e-9)
        # Measured: angular centre of the outer pixel edges -> axis column.
        a_left = math.atan((blob.u_min - 0.5 - CX) / FX)
        a_right = math.atan((blob.u_max + 0.5 - CX) / FX)
        u_meas = CX + FX * math.tan(0.5 * (a_left + a_right))
        # Vertical: centre of the silhouette's extent (tip of the top disc to the nearest point of
        # the base circle). The single edges carry the threshold's coverage bias with opposite
        # signs (and the 4 cm tip loses colour to JPEG chroma subsampling), the centre does not.
        v_meas = 0.5 * (blob.v_min + blob.v_max)
        errs.append((u_meas - u_proj, v_meas - 0.5 * (vt + vb), (blob.v_max - blob.v_min + 1)
                     - (vb - vt)))
    e = np.abs(np.array(errs))
    assert e[:, 0].max() <= 1.0, e[:, 0].max()
    assert e[:, 1].max() <= 1.0, e[:, 1].max()
    assert e[:, 2].max() <= 2.5, e[:, 2].max()  # apparent height (px), both edges
    # Not trivially zero: the measurement really resolves sub-pixel quantisation.
    assert e[:, 0].mean() > 0.0


def test_default_intrinsics_follow_conventions() -> None:
    cam = SyntheticCameraConfig()
    assert cam.fx_px == pytest.approx(554.2563, abs=1e-4)
    assert cam.fy_px == cam.fx_px
    assert (cam.cx_px, cam.cy_px) == (319.5, 239.5)
    r = Renderer(seed=0)
    u, v = r.project_pylon(0.0, 0.0, 0.0, 5.0, 0.0)
    assert u == pytest.approx(319.5)
    assert v == pytest.approx(239.5 + cam.fy_px * (0.20 - 0.23) / 5.0)
    # Pylon to the east while facing north: right of centre (u larger), bearing negative (right).
    u_right, _ = r.project_pylon(0.0, 0.0, 0.0, 5.0, 1.0)
    assert u_right > 319.5
    truth = r.pylon_truth(0.0, 0.0, 0.0, 5.0, 1.0)
    assert truth["bearing_rad"] == pytest.approx(-math.atan2(1.0, 5.0))
    assert truth["range_m"] == pytest.approx(math.hypot(5.0, 1.0))
    assert math.isnan(r.project_pylon(0.0, 0.0, math.pi, 5.0, 0.0)[0])


def test_close_pylon_is_clipped_by_the_border_not_crashing(measure_pylon) -> None:
    r = Renderer(scene=SceneConfig(clutter_count=0), seed=1)
    for d, off in ((0.35, 0.0), (0.25, 0.5), (0.6, 0.6), (0.16, 0.0)):
        img = r.render(-d, 0.0, off, 0.0, 0.0)
        blob = measure_pylon(img)
        assert blob is not None
        assert blob.area > 0.05 * 640 * 480
        touches = blob.u_min == 0 or blob.u_max == 639 or blob.v_min == 0 or blob.v_max == 479
        assert touches
        u, v = r.project_pylon(-d, 0.0, off, 0.0, 0.0)
        if 0 <= u < 640 and 0 <= v < 480:
            assert blob.u_min <= u <= blob.u_max and blob.v_min <= v <= blob.v_max


def test_pylon_behind_camera_or_occluded_is_not_drawn(measure_pylon) -> None:
    for mode in ("remove", "screen"):
        r = Renderer(scene=SceneConfig(clutter_count=0, occlusion=mode), seed=2)
        assert measure_pylon(r.render(0, 0, 0, 3.0, 0.2)) is not None
        assert measure_pylon(r.render(0, 0, 0, 3.0, 0.2, occluded=True)) is None
        assert measure_pylon(r.render(0, 0, math.pi, 3.0, 0.2)) is None
    # The screen really is drawn in front: the centre of the pylon shows grey board, not ground.
    r = Renderer(scene=SceneConfig(clutter_count=0, occlusion="screen"), seed=2)
    u, v = r.project_pylon(0, 0, 0, 3.0, 0.2)
    px = r.render(0, 0, 0, 3.0, 0.2, occluded=True)[round(v), round(u)].astype(int)
    assert abs(px[0] - px[1]) < 20 and abs(px[1] - px[2]) < 20


def test_clutter_and_similar_hue_objects_are_drawn(measure_pylon) -> None:
    # An orange pole and flat box exist in the scene but are not the cone's shape.
    scene = SceneConfig(clutter_count=0, similar_hue_clutter=True,
                        clutter_centre_ne=(0.0, 0.0), clutter_radius_m=(2.0, 3.0))
    r = Renderer(scene=scene, seed=5)
    found = 0
    for k in range(16):
        img = r.render(0, 0, k * math.pi / 8, 40.0, 40.0)
        found += measure_pylon(img) is not None
    assert found > 0  # orange objects visible somewhere around
    obj = SceneObject("box", 3.0, 0.0, (0.5, 0.5, 0.5), (190, 90, 30))
    r2 = Renderer(scene=SceneConfig(clutter_count=0, objects=(obj,)), seed=0)
    px = r2.render(0, 0, 0, 40.0, 40.0)[240 + 5, 320].astype(int)
    assert px[0] > px[2] + 60  # blue box straight ahead


def test_partial_occluder_in_front_hides_part_of_the_pylon(measure_pylon) -> None:
    base = SceneConfig(clutter_count=0)
    full = measure_pylon(Renderer(scene=base, seed=0).render(0, 0, 0, 4.0, 0.0))
    board = SceneObject("box", 2.0, 0.06, (0.08, 0.02, 0.6), (190, 90, 30))
    part = measure_pylon(
        Renderer(scene=SceneConfig(clutter_count=0, objects=(board,)), seed=0).render(0, 0, 0, 4, 0)
    )
    assert full is not None and part is not None
    assert part.area < 0.8 * full.area


def test_rendering_is_deterministic_and_varies_with_time() -> None:
    a = Renderer(seed=7).render(0.5, 0.1, 0.05, 5.0, 0.0, t_s=1.0)
    b = Renderer(seed=7).render(0.5, 0.1, 0.05, 5.0, 0.0, t_s=1.0)
    assert np.array_equal(a, b)
    assert a.shape == (480, 640, 3) and a.dtype == np.uint8
    c = Renderer(seed=7).render(0.5, 0.1, 0.05, 5.0, 0.0, t_s=3.0)
    assert abs(float(a.mean()) - float(c.mean())) > 1.0  # exposure drift


def test_configs_reject_bad_values() -> None:
    with pytest.raises(ValueError, match="hfov"):
        SyntheticCameraConfig(hfov_rad=4.0)
    with pytest.raises(ValueError, match="top_diameter"):
        PylonConfig(top_diameter_m=0.5)
    with pytest.raises(ValueError, match="occlusion"):
        SceneConfig(occlusion="hide")
    with pytest.raises(ValueError, match="finite"):
        Renderer(seed=0).render(math.nan, 0, 0, 5, 0)


def test_custom_intrinsics_and_stripes() -> None:
    cam = SyntheticCameraConfig(width=320, height=240, fx=300.0, fy=310.0, cx=150.0, cy=125.0,
                       noise_sigma_dn=0.0, blur_sigma_px=1.0)
    r = Renderer(camera=cam, pylon=PylonConfig(stripe_bands=((0.5, 0.7),)), seed=0)
    img = r.render(0, 0, 0, 3.0, 0.3)
    assert img.shape == (240, 320, 3)
    u, v = r.project_pylon(0, 0, 0, 3.0, 0.3)
    assert u == pytest.approx(150.0 + 300.0 * 0.3 / 3.0)
    assert v == pytest.approx(125.0 + 310.0 * (0.20 - 0.23) / 3.0)
    # the stripe (60 % of the height) is white, just above mid-height
    vs = 125.0 + 310.0 * (0.20 - 0.6 * 0.46) / 3.0
    px = img[round(vs), round(u)].astype(int)
    assert px.min() > 150


def test_camera_modules_do_not_import_lqd_hil() -> None:
    import subprocess
    import sys

    code = ("import sys, sitl.camera, sitl.http; "
            "bad = [m for m in sys.modules if m.split('.')[0] == 'lqd_hil']; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
