"""The emulator's camera timing: a frame shows the pose from ``latency_s`` ago, frames are taken
``render_hz`` times a second and repeated byte for byte in between (sitl.base.CameraTiming)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from sitl.base import TICK_S, CameraTiming, EmulatorBase
from sitl.camera import Renderer, SceneConfig
from sitl.emulator import Scene
from sitl.physics import RoverModel, VehicleState, noiseless


def _world(timing: CameraTiming) -> EmulatorBase:
    renderer = Renderer(scene=SceneConfig(clutter_radius_m=(9.0, 14.0)), seed=2)
    world = EmulatorBase(noiseless(RoverModel()), Scene(), seed=0, record_dt_s=0.05, ready_file=None,
                  renderer=renderer)
    world.set_camera_timing(timing)
    return world


def _drive(world: EmulatorBase, ticks: int, poses: list[VehicleState]) -> None:
    """Full steering at about 0.9 m/s: the heading turns at ~0.7 rad/s, so the pylon moves across
    the image by ~7 px per tick."""
    for _ in range(ticks):
        world.step_physics(1.0, 0.1)
        poses.append(world.state)


def _axis_column(world: EmulatorBase, jpeg: bytes, measure_pylon) -> float:
    """The pylon's axis column measured in the decoded frame (angular centre of its extent)."""
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    blob = measure_pylon(img)
    assert blob is not None
    cam = world.renderer.camera
    cx, fx = (cam.width - 1) / 2, cam.fx_px
    a0 = math.atan((blob.u_min - 0.5 - cx) / fx)
    a1 = math.atan((blob.u_max + 0.5 - cx) / fx)
    return cx + fx * math.tan(0.5 * (a0 + a1))


def _projected_column(world: EmulatorBase, pose: VehicleState) -> float:
    sc = world.scene
    u, _ = world.renderer.project_pylon(pose.north_m, pose.east_m, pose.yaw_ned_rad,
                                        sc.pylon_north_m, sc.pylon_east_m)
    return float(u)


def test_frame_shows_the_pose_latency_earlier(measure_pylon) -> None:
    latency = 0.15
    world = _world(CameraTiming(latency_s=latency))
    poses = [world.state]  # poses[k]: the true pose at tick k
    _drive(world, 30, poses)
    for _ in range(3):
        _drive(world, 4, poses)
        now = len(poses) - 1
        jpeg, headers = world.frame()
        then = poses[now - round(latency / TICK_S)]
        assert float(headers["X-Pose-Time-S"]) == pytest.approx(then.t_s, abs=1e-6)
        assert float(headers["X-Render-Time-S"]) == pytest.approx(now * TICK_S, abs=1e-6)
        u = _axis_column(world, jpeg, measure_pylon)
        assert abs(u - _projected_column(world, then)) <= 1.0
        assert abs(u - _projected_column(world, poses[now])) > 20.0  # not the current pose
        # /truth names the pose of that frame
        shown = world.truth()["camera"]["frames"][-1]
        assert shown["seq"] == int(headers["X-Render-Seq"])
        assert (shown["north_m"], shown["east_m"], shown["yaw_ned_rad"]) == (
            then.north_m, then.east_m, then.yaw_ned_rad)


def test_before_the_latency_has_passed_the_frame_shows_the_start_pose() -> None:
    world = _world(CameraTiming(latency_s=0.15))
    _drive(world, 5, [])
    _, headers = world.frame()
    assert float(headers["X-Pose-Time-S"]) == 0.0


def test_renders_at_render_hz_and_repeats_the_same_bytes_in_between() -> None:
    hz, latency = 12.0, 0.05
    world = _world(CameraTiming(latency_s=latency, render_hz=hz))
    poses = [world.state]
    frames = []
    for _ in range(50):  # 0.5 s: frames taken at 0, 1/12, ..., 6/12 s
        _drive(world, 1, poses)
        frames.append(world.frame())
    renders: dict[int, tuple[bytes, dict[str, str]]] = {}
    for tick, (jpeg, headers) in enumerate(frames, start=1):
        k = math.floor(tick * TICK_S * hz + 1e-9)
        assert float(headers["X-Render-Time-S"]) == pytest.approx(k / hz, abs=1e-6)
        pose_tick = max(0, round((k / hz - latency) / TICK_S))
        assert float(headers["X-Pose-Time-S"]) == pytest.approx(poses[pose_tick].t_s, abs=1e-6)
        if k in renders:
            assert jpeg is renders[k][0] and headers == renders[k][1]  # the very same frame
        renders.setdefault(k, (jpeg, headers))
    assert sorted(renders) == list(range(7))
    jpegs = [r[0] for r in renders.values()]
    assert len(set(jpegs)) == 7  # a new picture at every render
    assert [int(r[1]["X-Render-Seq"]) for r in renders.values()] == list(range(1, 8))


def test_default_timing_renders_the_current_pose_every_tick(measure_pylon) -> None:
    world = _world(CameraTiming())
    poses = [world.state]
    seen = set()
    for _ in range(3):
        _drive(world, 4, poses)
        jpeg, headers = world.frame()
        assert world.frame()[0] is jpeg  # asked again at the same time: cached
        assert float(headers["X-Pose-Time-S"]) == pytest.approx(poses[-1].t_s, abs=1e-6)
        assert abs(_axis_column(world, jpeg, measure_pylon)
                   - _projected_column(world, poses[-1])) <= 1.0
        seen.add(jpeg)
    assert len(seen) == 3


@pytest.mark.parametrize("kw", [{"latency_s": -0.1}, {"latency_s": 6.0},
                                {"latency_s": math.nan}, {"render_hz": 0.0},
                                {"render_hz": 500.0}])
def test_bad_timing_rejected(kw) -> None:
    with pytest.raises(ValueError, match="camera"):
        CameraTiming(**kw)
