"""What every emulator mode shares: the true vehicle state, its physics clock, the synthetic camera
hooks (/frame.jpg, /truth, /occlude) and the true-pose track of the run record.

:class:`EmulatorBase` holds it. Two vehicles build on it: :class:`sitl.emulator.Emulator` (the
emulator's own ArduPilot-like autopilot behind MAVLink) and :class:`sitl.firmware.FirmwareLoop`
(the host build of the C firmware as the autopilot, the emulator only its physics and camera).
Subclasses say who drives the actuators and add their status to /truth and to each track sample.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import threading
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .physics import RoverModel, SensorReading, VehicleState, sense, step, wrap_pi

#: simulation tick, s: physics step (and the emulator's autopilot loop)
TICK_S = 0.01
#: renders whose poses /truth lists (``camera.frames``), newest last
TRUTH_FRAMES = 32


@dataclass(frozen=True, slots=True)
class CameraTiming:
    """When the camera's frames are taken and which pose they show (simulation time).

    ``render_hz``: renders per second; a frame is taken at every multiple of 1/render_hz and
    served until the next one (so the stream repeats it byte for byte); None renders a new frame
    whenever one is served and the pose has moved (a new one every tick at most).
    ``latency_s``: a frame taken at time t shows the vehicle pose at t - latency_s (to the
    nearest 0.01 s tick; before the start, the start pose).
    """

    latency_s: float = 0.0
    render_hz: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.latency_s) and 0.0 <= self.latency_s <= 5.0):
            raise ValueError(f"camera latency must be 0..5 s, got {self.latency_s}")
        if self.render_hz is not None and not (
                math.isfinite(self.render_hz) and 0.1 <= self.render_hz <= 1.0 / TICK_S):
            raise ValueError(f"camera render rate must be 0.1..{1.0 / TICK_S:.0f} Hz, "
                             f"got {self.render_hz}")

    @property
    def history_ticks(self) -> int:
        """Poses to keep: the latency plus one render period, in ticks, with a margin."""
        span = self.latency_s + (1.0 / self.render_hz if self.render_hz else 0.0)
        return math.ceil(span / TICK_S) + 3

    def frame_times(self, now_s: float) -> tuple[float, float]:
        """(time the newest frame was taken, time of the pose it shows) at ``now_s``."""
        taken = now_s
        if self.render_hz is not None:
            taken = math.floor(now_s * self.render_hz + 1e-9) / self.render_hz
        return taken, taken - self.latency_s


class EmulatorBase:
    """True state, seeded noise, camera hooks and the pose track. Not thread-safe except the
    camera hooks, which only read a state snapshot."""

    def __init__(self, vehicle: RoverModel, scene: Any, seed: int, record_dt_s: float,
                 ready_file: str | None, renderer: Any | None) -> None:
        self.vehicle = vehicle
        self.scene = scene
        self.rng = np.random.default_rng(seed)
        self.state = VehicleState(north_m=scene.start_north_m, east_m=scene.start_east_m,
                                  yaw_ned_rad=wrap_pi(scene.start_yaw_ned_rad))
        #: true yaw rates of the last ticks, oldest first: the gyro reads the first (its delay)
        self._rate_history: deque[float] = deque(
            [0.0], maxlen=round(vehicle.gyro_delay_s / TICK_S) + 1)
        self.sensor: SensorReading = sense(self.state, vehicle, self.rng, 0.0)
        self.ticks = 0
        self.renderer = renderer
        self.occluded = False
        self.record_dt_s = record_dt_s
        self.ready_file = ready_file
        self.record_track: list[dict[str, Any]] = []
        self.record_events: list[dict[str, Any]] = []
        self.camera_server: Any | None = None
        self._next_record_t = 0.0
        self._render_lock = threading.Lock()
        self._frame_cache: tuple[tuple[float, int, bool], bytes, dict[str, str]] | None = None
        self.camera_timing = CameraTiming()
        self._pose_lock = threading.Lock()
        self._poses: deque[VehicleState] = deque([self.state], maxlen=self.camera_timing
                                                 .history_ticks)
        self._frames: deque[dict[str, Any]] = deque(maxlen=TRUTH_FRAMES)
        self._stop = threading.Event()

    # --- clock and physics --------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        return self.ticks * TICK_S

    def stop(self) -> None:
        """Ask ``run()`` to return (safe from a signal handler or another thread)."""
        self._stop.set()

    def step_physics(self, steering: float, throttle: float) -> None:
        """One tick of the true vehicle under normalised actuator outputs, then its sensors."""
        self.state = step(self.state, self.vehicle, steering, throttle, TICK_S, self.rng)
        self.ticks += 1
        self._rate_history.append(self.state.yaw_rate_ned_rad_s)
        self.sensor = sense(self.state, self.vehicle, self.rng, self._rate_history[0])
        with self._pose_lock:
            self._poses.append(self.state)

    def record_pose_if_due(self) -> None:
        if self.t_s + 1e-9 >= self._next_record_t:
            st = self.state
            self.record_track.append({
                "t_s": round(st.t_s, 6), "north_m": st.north_m, "east_m": st.east_m,
                "yaw_ned_rad": st.yaw_ned_rad, "speed_m_s": st.speed_m_s,
                "yaw_rate_ned_rad_s": st.yaw_rate_ned_rad_s, "steer_rad": st.steer_rad,
                **self.track_status(),
            })
            self._next_record_t += self.record_dt_s

    # --- hooks for subclasses -----------------------------------------------------------------
    def track_status(self) -> dict[str, Any]:
        """Extra fields of each track sample (the autopilot's mode, outputs...)."""
        return {}

    def truth_status(self) -> dict[str, Any]:
        """Extra fields of /truth."""
        return {}

    def ready_info(self) -> dict[str, Any]:
        """Contents of the ready file."""
        return {"pid": os.getpid(), "camera_port": getattr(self.camera_server, "port", None)}

    # --- camera -------------------------------------------------------------------------------
    def set_camera_timing(self, timing: CameraTiming) -> None:
        """Latency and render rate of the camera (before ``run()``: the pose history starts)."""
        with self._pose_lock:
            self.camera_timing = timing
            self._poses = deque(self._poses, maxlen=timing.history_ticks)

    def start_camera(self, host: str, port: int, timing: CameraTiming | None = None,
                     **server_options: Any) -> None:
        """Serve the camera; ``server_options`` go to :class:`sitl.http.CameraServer` (``fps``,
        ``max_streams``, ``client_timeout_s``)."""
        if self.renderer is None:
            return
        from .http import CameraServer  # the camera package is optional at import time

        if timing is not None:
            self.set_camera_timing(timing)
        self.camera_server = CameraServer(host, port, self.frame, self.truth,
                                          self.set_occluded, **server_options)
        self.camera_server.start()

    def stop_camera(self) -> None:
        if self.camera_server is not None:
            with contextlib.suppress(Exception):
                self.camera_server.stop()
            self.camera_server = None

    def truth(self) -> dict[str, Any]:
        """Ground truth for tests (called from the HTTP thread)."""
        st = self.state
        with self._pose_lock:
            frames = list(self._frames)
        sc = self.scene
        dn, de = sc.pylon_north_m - st.north_m, sc.pylon_east_m - st.east_m
        azimuth = math.atan2(de, dn)
        return {
            "t_s": st.t_s,
            "north_m": st.north_m,
            "east_m": st.east_m,
            "yaw_ned_rad": st.yaw_ned_rad,
            "speed_m_s": st.speed_m_s,
            "yaw_rate_ned_rad_s": st.yaw_rate_ned_rad_s,
            "steer_rad": st.steer_rad,
            "pylon_north_m": sc.pylon_north_m,
            "pylon_east_m": sc.pylon_east_m,
            "range_m": math.hypot(dn, de),
            "bearing_left_rad": wrap_pi(st.yaw_ned_rad - azimuth),
            "occluded": self.occluded,
            "camera": {"latency_s": self.camera_timing.latency_s,
                       "render_hz": self.camera_timing.render_hz,
                       "frames": frames},
            **self.truth_status(),
        }

    def _frame_pose(self) -> tuple[float, VehicleState]:
        """(time the newest frame was taken, the pose it shows), from the pose history."""
        with self._pose_lock:
            poses, timing = self._poses, self.camera_timing
            taken, pose_t = timing.frame_times(round(poses[-1].t_s / TICK_S) * TICK_S)
            first = round(poses[0].t_s / TICK_S)
            i = min(max(round(pose_t / TICK_S) - first, 0), len(poses) - 1)
            return taken, poses[i]

    def frame(self) -> tuple[bytes, dict[str, str]]:
        """The newest camera frame (JPEG) and its headers: ``X-Render-Seq`` (the render's
        number, as in /truth's ``camera.frames``), ``X-Render-Time-S`` (simulation time it was
        taken), ``X-Pose-Time-S`` (simulation time of the pose it shows). Rendered once per
        frame time and pose; asked again, the same bytes."""
        if self.renderer is None:
            raise RuntimeError("camera disabled")
        with self._render_lock:
            taken, pose = self._frame_pose()
            key = (taken, round(pose.t_s / TICK_S), self.occluded)
            cache = self._frame_cache
            if cache is not None and cache[0] == key:
                return cache[1], cache[2]
            sc = self.scene
            jpeg: bytes = self.renderer.render_jpeg(pose.north_m, pose.east_m, pose.yaw_ned_rad,
                                                    sc.pylon_north_m, sc.pylon_east_m,
                                                    key[2], pose.t_s)
            with self._pose_lock:
                seq = self._frames[-1]["seq"] + 1 if self._frames else 1
                self._frames.append({"seq": seq, "render_t_s": round(taken, 6),
                                     "pose_t_s": round(pose.t_s, 6), "north_m": pose.north_m,
                                     "east_m": pose.east_m, "yaw_ned_rad": pose.yaw_ned_rad,
                                     "occluded": key[2]})
            headers = {"X-Render-Seq": str(seq), "X-Render-Time-S": f"{taken:.6f}",
                       "X-Pose-Time-S": f"{pose.t_s:.6f}"}
            self._frame_cache = (key, jpeg, headers)
            return jpeg, headers

    def set_occluded(self, on: bool) -> None:
        self.occluded = bool(on)

    # --- files --------------------------------------------------------------------------------
    def write_ready_file(self) -> None:
        if not self.ready_file:
            return
        write_json_atomic(Path(self.ready_file), self.ready_info())


def write_json_atomic(path: Path, doc: Any) -> None:
    """Write ``doc`` as JSON so that a reader never sees a partial file."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc), encoding="utf-8")
    os.replace(tmp, path)
