"""What every emulator mode shares: the true vehicle state, its physics clock, the synthetic camera
hooks (/frame.jpg, /truth, /occlude) and the true-pose track of the run record.

Two vehicles build on it: :class:`sitl.emulator.Emulator` (the emulator's own ArduPilot-like
autopilot behind MAVLink) and :class:`sitl.firmware.FirmwareLoop` (the host build of the C
firmware as the autopilot, the emulator only its physics and camera). Subclasses say who drives
the actuators and add their status to /truth and to each track sample.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import threading
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from .physics import SensorReading, VehicleConfig, VehicleState, sense, step, wrap_pi

#: simulation tick, s: physics step (and the emulator's autopilot loop)
TICK_S = 0.01


class World:
    """True state, seeded noise, camera hooks and the pose track. Not thread-safe except the
    camera hooks, which only read a state snapshot."""

    def __init__(self, vehicle: VehicleConfig, scene: Any, seed: int, record_dt_s: float,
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
        self._frame_cache: tuple[tuple[float, bool], bytes] | None = None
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
    def start_camera(self, host: str, port: int) -> None:
        if self.renderer is None:
            return
        from .http import CameraServer  # the camera package is optional at import time

        self.camera_server = CameraServer(host, port, self.frame_jpeg, self.truth,
                                          self.set_occluded)
        self.camera_server.start()

    def stop_camera(self) -> None:
        if self.camera_server is not None:
            with contextlib.suppress(Exception):
                self.camera_server.stop()
            self.camera_server = None

    def truth(self) -> dict[str, Any]:
        """Ground truth for tests (called from the HTTP thread)."""
        st = self.state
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
            **self.truth_status(),
        }

    def frame_jpeg(self) -> bytes:
        """The camera image of the current true pose (cached per simulation time)."""
        if self.renderer is None:
            raise RuntimeError("camera disabled")
        st = self.state
        key = (st.t_s, self.occluded)
        cache = self._frame_cache
        if cache is not None and cache[0] == key:
            return cache[1]
        with self._render_lock:
            sc = self.scene
            jpeg: bytes = self.renderer.render_jpeg(st.north_m, st.east_m, st.yaw_ned_rad,
                                                    sc.pylon_north_m, sc.pylon_east_m,
                                                    self.occluded, st.t_s)
        self._frame_cache = (key, jpeg)
        return jpeg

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
