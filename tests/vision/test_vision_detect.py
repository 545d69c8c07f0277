"""Pylon detection on rendered images: bearing accuracy, no false detections, bad frames."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from lqd_hil.vision import (
    CameraModel,
    Detection,
    InvalidFrameError,
    PylonDetector,
    VisionConfig,
)
from sitl.camera import PylonConfig, Renderer, SceneConfig, SyntheticCameraConfig


def _errors_deg(detector: PylonDetector, samples, max_unreliable: int = 0) -> np.ndarray:
    """Bearing errors of the detections; a pylon not found must have been reported unreliable
    (a same-colour object or a post joined to its outline), at most ``max_unreliable`` times."""
    errs = []
    unreliable = []
    for s in samples:
        det = detector.detect(s.image)
        if not det.detected:
            assert det.unreliable, s.label
            unreliable.append(s.label)
            continue
        errs.append(math.degrees(math.remainder(det.bearing_rad - s.bearing_rad, 2 * math.pi)))
    assert len(unreliable) <= max_unreliable, unreliable
    return np.array(errs)


def test_median_bearing_error_within_0p3_deg(rendered) -> None:
    detector = PylonDetector()
    clear = [s for s in rendered if not s.occluded_part]
    # One view has the orange wrong-shape box, of the pylon's very colour, joined to its side:
    # the cone is rebuilt from its other side.
    errs = np.abs(_errors_deg(detector, clear))
    assert len(clear) >= 60
    assert np.median(errs) <= 0.3, np.median(errs)
    assert np.percentile(errs, 90) <= 0.6, np.percentile(errs, 90)
    # The test set really is varied: off-centre pylons both sides, near and far.
    bearings = np.degrees([s.bearing_rad for s in clear])
    ranges = [s.range_m for s in clear]
    assert bearings.min() < -15 and bearings.max() > 15
    assert min(ranges) < 1.5 and max(ranges) > 6.5


def test_partially_occluded_pylon_bearing(rendered) -> None:
    occluded = [s for s in rendered if s.occluded_part]
    # A post hiding most of one edge makes the outline check give up (no bearing rather than a
    # biased one); the others keep the rows off the post.
    errs = np.abs(_errors_deg(PylonDetector(), occluded, max_unreliable=4))
    assert len(occluded) == 8
    assert len(errs) >= 4
    assert np.median(errs) <= 0.1, errs
    assert errs.max() <= 0.3, errs


def test_no_detection_without_pylon(no_pylon) -> None:
    detector = PylonDetector()
    lo, hi = np.array([3, 120, 60], np.uint8), np.array([22, 255, 255], np.uint8)
    with_orange = 0
    for img in no_pylon:
        assert not detector.detect(img).detected
        with_orange += int(np.count_nonzero(cv2.inRange(cv2.cvtColor(img, cv2.COLOR_BGR2HSV),
                                                        lo, hi)) > 50)
    # Not vacuous: many of these frames contain orange objects of the wrong shape.
    assert with_orange >= 8


def test_rough_range_and_confidence(rendered) -> None:
    detector = PylonDetector()
    rel_errors = []
    for s in rendered:
        det = detector.detect(s.image)
        assert 0.0 <= det.confidence <= 1.0
        if det.detected and not s.occluded_part and not det.touches_border:
            assert det.range_m == pytest.approx(s.range_m, rel=0.12), s.label
            assert det.confidence > 0.3, s.label
            rel_errors.append(det.range_m / s.range_m - 1.0)
    # With the base seen from above modelled (vision.camera_height_m) the median error is 1.8 %;
    # the plain fy H / height reads 3.8 % short.
    assert len(rel_errors) >= 50
    assert np.median(np.abs(rel_errors)) <= 0.025, np.median(np.abs(rel_errors))


def test_close_pylon_touches_border() -> None:
    r = Renderer(scene=SceneConfig(clutter_count=0), seed=0)
    det = PylonDetector().detect(r.render(4.7, 0.0, 0.0, 5.0, 0.0))
    assert det.detected and det.touches_border
    assert abs(det.bearing_rad) < math.radians(1.0)
    far = PylonDetector().detect(r.render(0.0, 0.0, 0.0, 5.0, 0.0))
    assert far.detected and not far.touches_border and far.confidence > det.confidence


def test_bearing_sign_positive_left() -> None:
    r = Renderer(scene=SceneConfig(clutter_count=0), seed=0)
    left = PylonDetector().detect(r.render(0.0, 0.0, 0.0, 5.0, -1.0))  # pylon to the west
    right = PylonDetector().detect(r.render(0.0, 0.0, 0.0, 5.0, 1.0))
    assert left.bearing_rad == pytest.approx(math.atan2(1.0, 5.0), abs=math.radians(0.3))
    assert right.bearing_rad == pytest.approx(-math.atan2(1.0, 5.0), abs=math.radians(0.3))
    assert left.u_px < 319.5 < right.u_px


def test_striped_cone_and_red_hue_wrap() -> None:
    striped = Renderer(pylon=PylonConfig(stripe_bands=((0.45, 0.62),)),
                       scene=SceneConfig(clutter_count=0), seed=1)
    for d in (6.0, 3.0, 1.5):
        det = PylonDetector().detect(striped.render(5.0 - d, 0.2, 0.05, 5.0, 0.0))
        assert det.detected, d
        assert det.bearing_rad == pytest.approx(striped.pylon_truth(5.0 - d, 0.2, 0.05, 5.0, 0.0)[
            "bearing_rad"], abs=math.radians(0.3))
        assert det.height_px > 0.9 * 554.26 * 0.46 / d  # the whole cone, not one band
    red = Renderer(pylon=PylonConfig(colour_bgr=(40, 20, 230)), scene=SceneConfig(clutter_count=0),
                   seed=1)
    img = red.render(2.0, 0.0, 0.0, 5.0, 0.0)
    assert not PylonDetector().detect(img).detected  # hue ~178: outside the default range
    wrap = VisionConfig(hue_min=170, hue_max=8)
    assert PylonDetector(wrap).detect(img).detected


def test_other_image_size_and_distorted_camera() -> None:
    cam_cfg = SyntheticCameraConfig(width=320, height=240, noise_sigma_dn=1.0)
    r = Renderer(camera=cam_cfg, scene=SceneConfig(clutter_count=3), seed=2)
    img = r.render(1.0, 0.3, 0.3, 5.0, 0.0)
    model = CameraModel.default(320, 240)
    det = PylonDetector(VisionConfig(min_area_px=10), model).detect(img)
    truth = r.pylon_truth(1.0, 0.3, 0.3, 5.0, 0.0)["bearing_rad"]
    assert truth > 0.3
    assert det.bearing_rad == pytest.approx(truth, abs=math.radians(0.3))
    # A camera model with distortion moves the bearing of an off-centre pixel.
    dist = CameraModel(320, 240, model.fx, model.fy, model.cx, model.cy, (-0.3, 0.1, 0, 0, 0))
    det_d = PylonDetector(VisionConfig(min_area_px=10), dist).detect(img)
    assert det_d.detected and abs(det_d.bearing_rad - det.bearing_rad) > 5e-3


def test_bad_frames_raise_typed_errors() -> None:
    detector = PylonDetector()
    with pytest.raises(InvalidFrameError, match="undecodable"):
        detector.detect(None)
    with pytest.raises(InvalidFrameError, match="expects 640x480"):
        detector.detect(np.zeros((240, 320, 3), np.uint8))
    with pytest.raises(InvalidFrameError, match="dtype"):
        detector.detect(np.zeros((480, 640, 3), np.float32))
    with pytest.raises(InvalidFrameError, match="shape"):
        detector.detect(np.zeros((480, 640, 2), np.uint8))
    with pytest.raises(InvalidFrameError, match="numpy"):
        detector.detect(b"\xff\xd8 not an image")
    # A corrupted JPEG that still decodes (truncated) is a valid frame: no crash, no pylon.
    r = Renderer(scene=SceneConfig(clutter_count=0), seed=0)
    jpeg = r.render_jpeg(0.0, 0.0, 0.0, 5.0, 0.0)
    truncated = cv2.imdecode(np.frombuffer(jpeg[: len(jpeg) // 3], np.uint8), cv2.IMREAD_COLOR)
    if truncated is not None:
        assert isinstance(detector.detect(truncated), Detection)
    noise = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    assert not detector.detect(noise).detected
    grey = detector.detect(np.full((480, 640), 128, np.uint8))  # grey frames are expanded
    assert not grey.detected


def test_detection_to_dict_is_json_ready() -> None:
    import json

    none = Detection(detected=False).to_dict()
    assert none["detected"] is False and none["bearing_rad"] is None
    r = Renderer(scene=SceneConfig(clutter_count=0), seed=0)
    det = PylonDetector().detect(r.render(0.0, 0.0, 0.0, 5.0, 0.0))
    d = json.loads(json.dumps(det.to_dict()))
    assert set(d) == {"detected", "bearing_rad", "u_px", "v_px", "height_px", "range_m",
                      "confidence", "touches_border", "edges_clipped", "unreliable"}
    assert d["detected"] is True and abs(d["bearing_rad"]) < 0.005
    with pytest.raises(AttributeError):
        det.bearing_rad = 1.0  # type: ignore[misc]


def test_a_pylon_wider_than_the_view_is_flagged_edges_clipped():
    """Close and off-centre the cone's edge leaves the image: its bearing would be biased."""
    r = Renderer(scene=SceneConfig(clutter_count=0), seed=0)
    far = PylonDetector().detect(r.render(0.0, 0.0, 0.0, 3.0, 0.2))
    assert far.detected and not far.edges_clipped
    # 0.25 m ahead and 0.1 m to the right: the true bearing is about -22 deg, the cone spans
    # tens of degrees and its right edge is outside the 30 deg half-view.
    near = PylonDetector().detect(r.render(0.0, 0.0, 0.0, 0.25, 0.1))
    assert near.detected and near.edges_clipped
