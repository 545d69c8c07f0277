"""The size-based range (estimator.size_range): the simulator's measurement model against the
project's renderer and detector, its border cut-off and height-error convention, the runtime's
choice of readings, and what the option does to the simulated range estimate."""

import dataclasses
import math

import numpy as np
import pytest

from lqd_hil.config import Config
from lqd_hil.runtime.runner import size_range_m
from lqd_hil.sim.closed_loop import Scenario, run_once
from lqd_hil.sim.world import SizeRangeSensor, TruePose
from lqd_hil.vision.segmentation import Detection, PylonDetector
from sitl.camera import Renderer, SceneConfig

H_M, R_M = 0.46, 0.14


def _ideal(height_error: float = 0.0) -> SizeRangeSensor:
    s = SizeRangeSensor.default_camera(H_M, R_M, height_error)
    return dataclasses.replace(s, relative_sd=0.0, pixel_sd_px=0.0)


def _reading(sensor: SizeRangeSensor, rho: float, bearing: float) -> float | None:
    # A pose at range rho whose line of sight is ``bearing`` left of the heading.
    pose = TruePose(-rho, 0.0, -bearing, 0.3)
    return sensor.measure(pose, np.random.default_rng(0))


@pytest.mark.parametrize("rho", [0.8, 1.5, 3.0, 6.0])
@pytest.mark.parametrize("bearing_deg", [0.0, 12.0, -20.0])
def test_simulated_reading_matches_the_detector_on_rendered_frames(rho, bearing_deg):
    b = math.radians(bearing_deg)
    frame = Renderer(scene=SceneConfig(clutter_count=0), seed=2).render(
        0.0, 0.0, 0.0, rho * math.cos(b), -rho * math.sin(b))  # positive bearing = pylon left (west)
    det = PylonDetector().detect(frame)
    sim = _reading(_ideal(), rho, b)
    assert det.detected
    assert (sim is None) == det.touches_border  # both see the pylon reach the image border
    if sim is None:
        return
    assert sim == pytest.approx(det.range_m, rel=0.03)
    assert sim == pytest.approx(rho, rel=1e-9)  # noise-free: the base seen from above is modelled
    assert det.range_m == pytest.approx(rho, rel=0.03)


def test_border_cut_off_follows_the_camera_geometry():
    s = _ideal()
    # tip above the top row / base below the bottom row below about 0.60 m
    assert s.silhouette_rows(0.59, 0.0) is None and s.silhouette_rows(0.62, 0.0) is not None
    # the base reaches the side of the 60 deg view
    assert s.silhouette_rows(2.0, math.radians(27.0)) is None
    assert s.silhouette_rows(2.0, math.radians(25.0)) is not None
    frame = Renderer(scene=SceneConfig(clutter_count=0), seed=2)
    assert PylonDetector().detect(frame.render(0.0, 0.0, 0.0, 0.57, 0.0)).touches_border
    assert not PylonDetector().detect(frame.render(0.0, 0.0, 0.0, 0.66, 0.0)).touches_border


@pytest.mark.parametrize("err", [0.2, -0.2])
def test_pylon_height_error_scales_the_reading(err):
    # configured = true * (1 + err): a 20 % too tall setting reads 20 % long
    assert _reading(_ideal(err), 4.0, 0.1) == pytest.approx((1 + err) * _reading(_ideal(), 4.0, 0.1),
                                                            rel=0.01)


def test_reading_noise_grows_with_range():
    s = SizeRangeSensor.default_camera(H_M, R_M)
    rng = np.random.default_rng(4)
    sd = {}
    for rho in (1.5, 6.0):
        vals = [s.measure(TruePose(-rho, 0.0, 0.0, 0.3), rng) for _ in range(400)]
        sd[rho] = float(np.std(vals))
    assert sd[6.0] > 4.0 * sd[1.5]  # relative part: x4; pixel part grows faster still


def test_runtime_uses_only_readings_off_the_border():
    good = Detection(True, 0.1, 300.0, 250.0, 50.0, 5.1, 0.9, False, False)
    assert size_range_m(good) == 5.1
    assert size_range_m(dataclasses.replace(good, touches_border=True)) is None
    assert size_range_m(dataclasses.replace(good, edges_clipped=True)) is None
    assert size_range_m(dataclasses.replace(good, range_m=math.nan)) is None
    assert size_range_m(Detection(False)) is None


def _rel_range_error_at_5s(cfg: Config, height_error: float, runs: int = 4) -> np.ndarray:
    sc = dataclasses.replace(Scenario.named("fig8"), pylon_height_error=height_error)
    out = []
    for i in range(runs):
        _, tr = run_once(cfg, sc, 3, i, horizon_s=5.5, keep_trace=True)
        k = round(5.0 / cfg.controller.dt_s)
        rho = math.hypot(tr.truth[k][0], tr.truth[k][1])
        out.append((tr.x_hat[k][0] - rho) / rho)
    return np.asarray(out)


def test_size_range_sharpens_the_simulated_range_estimate():
    off = _rel_range_error_at_5s(Config(), 0.0)
    on_cfg = Config().replace(estimator={"size_range": True})
    on = _rel_range_error_at_5s(on_cfg, 0.0)
    # bearing-only at 5 s: tens of percent off (fig8 draws the true range, the prior is 5 m)
    assert np.mean(np.abs(off)) > 0.15
    assert np.max(np.abs(on)) < 0.08 and np.mean(np.abs(on)) < 0.2 * np.mean(np.abs(off))
    # a 20 % wrong pylon height biases the estimate by about as much, in its direction
    for err in (0.2, -0.2):
        biased = _rel_range_error_at_5s(on_cfg, err)
        assert np.all(np.sign(biased) == np.sign(err))
        assert np.all(np.abs(biased) > 0.12) and np.all(np.abs(biased) < 0.35)


def test_simulate_cli_height_error_needs_the_option(tmp_path, capsys):
    from lqd_hil.cli import main

    assert main(["simulate", "--runs", "1", "--workers", "1", "--pylon-height-error", "0.2"]) == 2
    assert "estimator.size_range" in capsys.readouterr().err
    cfg = tmp_path / "on.toml"
    cfg.write_text("[estimator]\nsize_range = true\n")
    assert main(["simulate", "--runs", "1", "--workers", "1", "--horizon", "3", "--config", str(cfg),
                 "--pylon-height-error", "-0.95"]) == 2
    assert main(["simulate", "--runs", "1", "--workers", "1", "--horizon", "3", "--config", str(cfg),
                 "--pylon-height-error", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "size-based ranges" in out and "range-est. error rms" in out
