"""Our synthetic camera on an external autopilot: ``lqd-sitl --follow URL``.

For ArduPilot's own Rover SITL (or any MAVLink vehicle): the camera renders what it would see from
the vehicle's own pose, read over MAVLink, so that ``lqd-hil run`` can dock against real firmware
with our synthetic camera. Per connection:

- waits for the vehicle's HEARTBEAT, then asks for LOCAL_POSITION_NED and ATTITUDE at ``rate_hz``
  (MAV_CMD_SET_MESSAGE_INTERVAL; asked again every 3 s while one of them comes at less than half
  that rate, e.g. after a reboot);
  identifies itself with a 1 Hz HEARTBEAT as a camera (MAV_TYPE_CAMERA, system ``source_system``,
  default 254, so that it never counts as the GCS of ArduPilot's GCS failsafe, which listens to
  MAV_GCS_SYSID, 255 by default);
- places the pylon ``ahead_m`` ahead of and ``left_m`` to the left of the vehicle's first pose
  (position from LOCAL_POSITION_NED x/y, heading from ATTITUDE yaw);
- renders with :class:`sitl.camera.Renderer` from the newest pose whenever a new one has arrived
  (the camera ``camera_forward_m`` ahead of the position's reference point), and serves it with
  :class:`sitl.http.CameraServer`: ``/stream.mjpg`` at ``fps`` (the latest render, so parts repeat
  between renders, as a real bridge's do), ``/frame.jpg``, ``/truth``, ``/occlude``. Until the
  first pose the image is plain grey;
- writes the truth track (one sample per render) as JSON on exit.

It has no MAVLink vehicle endpoint of its own. The world is the autopilot's estimate of its pose,
not a simulator's internal truth. This module must not import lqd_hil.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

from .base import write_json_atomic
from .camera import Renderer, SceneConfig
from .http import CameraServer
from .physics import wrap_pi

log = logging.getLogger("sitl.follow")

MSG_ATTITUDE = 30
MSG_LOCAL_POSITION_NED = 32
TRUTH_FORMAT = "lqd-sitl-follow/1"
#: s between checks of the received message rates (and re-requests when too slow)
REQUEST_CHECK_S = 3.0


@dataclass(frozen=True, slots=True)
class FollowConfig:
    """Options of the follow camera (the CLI's ``--follow`` group)."""

    url: str
    """pymavlink connection string of the vehicle, e.g. ``tcp:127.0.0.1:5762``."""
    ahead_m: float = 6.0
    left_m: float = 0.0
    camera_forward_m: float = 0.0
    """Camera ahead of the point LOCAL_POSITION_NED reports (m)."""
    rate_hz: float = 20.0
    """Rate requested for LOCAL_POSITION_NED and ATTITUDE."""
    fps: float = 30.0
    """MJPEG parts per second per client."""
    source_system: int = 254
    source_component: int = 100  # MAV_COMP_ID_CAMERA
    duration_s: float | None = None
    """Stop after this many wall seconds; None = until stopped."""
    truth_path: str | None = None
    ready_file: str | None = None

    def __post_init__(self) -> None:
        for name in ("ahead_m", "left_m", "camera_forward_m"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite")
        if math.hypot(self.ahead_m, self.left_m) < 0.3:
            raise ValueError("the pylon must be at least 0.3 m from the first pose")
        if not 1.0 <= self.rate_hz <= 50.0:
            raise ValueError("rate_hz must be 1..50")
        if not 1 <= self.source_system <= 255:
            raise ValueError("source_system must be 1..255")
        if self.duration_s is not None and not self.duration_s > 0:
            raise ValueError("duration_s must be > 0")


@dataclass(frozen=True, slots=True)
class Pose:
    """The vehicle's pose as its autopilot reports it (local NED, yaw clockwise from north)."""

    north_m: float
    east_m: float
    yaw_ned_rad: float
    pos_time_boot_ms: int
    att_time_boot_ms: int
    t_rx_mono_s: float
    """time.monotonic() when the newer of the two messages arrived."""


def pylon_from_first_pose(first: Pose, ahead_m: float, left_m: float) -> tuple[float, float]:
    """The pylon's local NED position ``ahead_m`` ahead and ``left_m`` left of ``first``."""
    c, s = math.cos(first.yaw_ned_rad), math.sin(first.yaw_ned_rad)
    return (first.north_m + ahead_m * c + left_m * s, first.east_m + ahead_m * s - left_m * c)


def pylon_in_camera(cam_north_m: float, cam_east_m: float, yaw_ned_rad: float,
                    pylon_north_m: float, pylon_east_m: float) -> dict[str, float]:
    """The pylon seen from the camera: forward and left distance (m), horizontal range (m) and
    bearing (rad, positive left)."""
    dn, de = pylon_north_m - cam_north_m, pylon_east_m - cam_east_m
    c, s = math.cos(yaw_ned_rad), math.sin(yaw_ned_rad)
    fwd, left = dn * c + de * s, dn * s - de * c
    return {"fwd_m": fwd, "left_m": left, "range_m": math.hypot(dn, de),
            "bearing_rad": math.atan2(left, fwd)}


class FollowCamera:
    """The follow camera. ``start_camera(host, port)``, ``write_ready_file()``, ``run()`` (until
    :meth:`stop` or the duration), ``close()`` (stops serving, writes the truth track)."""

    def __init__(self, cfg: FollowConfig, renderer: Renderer) -> None:
        self.cfg = cfg
        self.renderer = renderer
        self.camera_server: CameraServer | None = None
        self.occluded = False
        self.first: Pose | None = None
        self.pylon_ne: tuple[float, float] | None = None
        self.track: list[dict[str, Any]] = []
        self.stats = {"renders": 0, "positions": 0, "attitudes": 0, "interval_requests": 0,
                      "interval_denied": 0}
        self.target: tuple[int, int] | None = None
        self._stop = threading.Event()
        self._t0 = time.monotonic()
        grey = np.full((renderer.camera.height, renderer.camera.width, 3), 128, np.uint8)
        self._latest: tuple[bytes, dict[str, Any]] = (
            bytes(cv2.imencode(".jpg", grey)[1]), {"pose_received": False})
        self._pos: Any = None
        self._att: Any = None
        self._pose_dirty = False
        self._window = {MSG_ATTITUDE: 0, MSG_LOCAL_POSITION_NED: 0}  # messages since last check
        self._last_check = -math.inf
        self.conn: Any = mavutil.mavlink_connection(
            cfg.url, source_system=cfg.source_system, source_component=cfg.source_component,
            autoreconnect=True)

    # --- HTTP hooks (HTTP threads: read one immutable snapshot) ---------------------------------
    def frame_jpeg(self) -> bytes:
        return self._latest[0]

    def truth(self) -> dict[str, Any]:
        return {**self._latest[1], **self._static_info(), "occluded": self.occluded}

    def set_occluded(self, on: bool) -> None:
        self.occluded = bool(on)

    def _static_info(self) -> dict[str, Any]:
        first = self.first
        return {
            "mode": "follow", "url": self.cfg.url,
            "pylon_north_m": None if self.pylon_ne is None else self.pylon_ne[0],
            "pylon_east_m": None if self.pylon_ne is None else self.pylon_ne[1],
            "pylon_ahead_m": self.cfg.ahead_m, "pylon_left_m": self.cfg.left_m,
            "first_pose": None if first is None else dataclasses.asdict(first),
            "target_system": None if self.target is None else self.target[0],
            **self.stats,
        }

    # --- lifecycle ------------------------------------------------------------------------------
    def start_camera(self, host: str, port: int) -> None:
        self.camera_server = CameraServer(host, port, self.frame_jpeg, self.truth,
                                          self.set_occluded, fps=self.cfg.fps)
        self.camera_server.start()

    def ready_info(self) -> dict[str, Any]:
        return {"pid": os.getpid(), "mode": "follow", "url": self.cfg.url,
                "camera_port": None if self.camera_server is None else self.camera_server.port}

    def write_ready_file(self) -> None:
        if self.cfg.ready_file:
            write_json_atomic(Path(self.cfg.ready_file), self.ready_info())

    def stop(self) -> None:
        """Ask ``run()`` to return (safe from a signal handler)."""
        self._stop.set()

    def run(self) -> None:
        next_hb = 0.0
        end = None if self.cfg.duration_s is None else time.monotonic() + self.cfg.duration_s
        while not self._stop.is_set() and (end is None or time.monotonic() < end):
            now = time.monotonic()
            if now >= next_hb:
                self._heartbeat()
                next_hb = now + 1.0
            if self.target is not None:
                self._request_intervals_if_slow(now)
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            while msg is not None:
                self._handle(msg)
                msg = self.conn.recv_match(blocking=False)
            if self._pose_dirty:
                self._render()

    def close(self) -> None:
        if self.camera_server is not None:
            self.camera_server.stop()
            self.camera_server = None
        if self.cfg.truth_path:
            self.write_truth(self.cfg.truth_path)
        self.conn.close()

    def write_truth(self, path: str) -> None:
        cam = self.renderer.camera
        doc = {"format": TRUTH_FORMAT, **self._static_info(),
               "camera": {"width": cam.width, "height": cam.height, "fx": cam.fx_px,
                          "fy": cam.fy_px, "cx": cam.cx_px, "cy": cam.cy_px,
                          "h_cam_m": cam.h_cam_m, "forward_m": self.cfg.camera_forward_m},
               "track": self.track}
        write_json_atomic(Path(path), doc)

    # --- MAVLink --------------------------------------------------------------------------------
    def _heartbeat(self) -> None:
        try:
            self.conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_CAMERA,
                                         mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                         mavutil.mavlink.MAV_STATE_ACTIVE)
        except OSError as exc:  # the vehicle's port is not up (yet): keep trying
            log.debug("heartbeat not sent: %s", exc)

    def _request_intervals_if_slow(self, now: float) -> None:
        """Ask for both messages at rate_hz at once, then again whenever one of them came at less
        than half that rate over the last REQUEST_CHECK_S (not granted, or the vehicle rebooted
        and fell back to its default rates)."""
        if now - self._last_check < REQUEST_CHECK_S:
            return
        if self._last_check > -math.inf and all(
                n >= 0.5 * self.cfg.rate_hz * REQUEST_CHECK_S for n in self._window.values()):
            self._last_check = now
            self._window = dict.fromkeys(self._window, 0)
            return
        self._last_check = now
        self._window = dict.fromkeys(self._window, 0)
        assert self.target is not None
        interval_us = 1e6 / self.cfg.rate_hz
        for msgid in (MSG_LOCAL_POSITION_NED, MSG_ATTITUDE):
            try:
                self.conn.mav.command_long_send(
                    self.target[0], self.target[1],
                    mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msgid, interval_us,
                    0, 0, 0, 0, 0)
            except OSError as exc:
                log.debug("interval request not sent: %s", exc)
                return
        self.stats["interval_requests"] += 1

    def _handle(self, msg: Any) -> None:
        mtype = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if mtype == "HEARTBEAT":
            if (self.target is None and msg.type != mavutil.mavlink.MAV_TYPE_GCS
                    and msg.autopilot != mavutil.mavlink.MAV_AUTOPILOT_INVALID):
                self.target = src
                log.info("following MAVLink system %d component %d", *src)
            return
        if self.target is None or src != self.target:
            return
        now = time.monotonic()
        if mtype == "LOCAL_POSITION_NED":
            if not (math.isfinite(msg.x) and math.isfinite(msg.y)):
                return
            self._pos = (msg, now)
            self._window[MSG_LOCAL_POSITION_NED] += 1
            self.stats["positions"] += 1
            self._pose_dirty = self._att is not None
        elif mtype == "ATTITUDE":
            if not math.isfinite(msg.yaw):
                return
            self._att = (msg, now)
            self._window[MSG_ATTITUDE] += 1
            self.stats["attitudes"] += 1
            self._pose_dirty = self._pos is not None
        elif mtype == "COMMAND_ACK" and msg.command == mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            if msg.result != mavutil.mavlink.MAV_RESULT_ACCEPTED:
                self.stats["interval_denied"] += 1
                log.log(logging.WARNING if self.stats["interval_denied"] == 1 else logging.DEBUG,
                        "the vehicle refused a message interval (result %d)", msg.result)
        elif mtype == "STATUSTEXT" and "too fast" in str(msg.text):
            log.warning("vehicle: %s", msg.text)

    # --- rendering ------------------------------------------------------------------------------
    def _pose(self) -> Pose:
        (pos, t_pos), (att, t_att) = self._pos, self._att
        return Pose(float(pos.x), float(pos.y), wrap_pi(float(att.yaw)),
                    int(pos.time_boot_ms), int(att.time_boot_ms), max(t_pos, t_att))

    def _render(self) -> None:
        self._pose_dirty = False
        pose = self._pose()
        if self.first is None:
            self.first = pose
            self.pylon_ne = pylon_from_first_pose(pose, self.cfg.ahead_m, self.cfg.left_m)
            log.info("first pose north %.2f east %.2f yaw %.1f deg: pylon at north %.2f east %.2f",
                     pose.north_m, pose.east_m, math.degrees(pose.yaw_ned_rad), *self.pylon_ne)
        assert self.pylon_ne is not None
        c, s = math.cos(pose.yaw_ned_rad), math.sin(pose.yaw_ned_rad)
        cam_n = pose.north_m + self.cfg.camera_forward_m * c
        cam_e = pose.east_m + self.cfg.camera_forward_m * s
        # Render in the scene frame of the first pose (origin there, north along its heading),
        # where the renderer's clutter keeps the approach to the pylon clear.
        f = self.first
        assert f is not None
        c0, s0 = math.cos(f.yaw_ned_rad), math.sin(f.yaw_ned_rad)

        def scene(n: float, e: float) -> tuple[float, float]:
            dn, de = n - f.north_m, e - f.east_m
            return dn * c0 + de * s0, -dn * s0 + de * c0

        sn, se = scene(cam_n, cam_e)
        pn, pe = scene(*self.pylon_ne)
        t_render, t_unix = time.monotonic(), time.time()
        jpeg = self.renderer.render_jpeg(sn, se, pose.yaw_ned_rad - f.yaw_ned_rad, pn, pe,
                                         self.occluded, t_render - self._t0)
        self.stats["renders"] += 1
        sample = {
            "render_id": self.stats["renders"], "pose_received": True,
            "t_unix_s": t_unix, "t_mono_s": t_render,
            "render_ms": (time.monotonic() - t_render) * 1e3,
            "pose_rx_mono_s": pose.t_rx_mono_s,
            "pos_time_boot_ms": pose.pos_time_boot_ms, "att_time_boot_ms": pose.att_time_boot_ms,
            "north_m": pose.north_m, "east_m": pose.east_m, "yaw_ned_rad": pose.yaw_ned_rad,
            "cam_north_m": cam_n, "cam_east_m": cam_e,
            **pylon_in_camera(cam_n, cam_e, pose.yaw_ned_rad, *self.pylon_ne),
        }
        self._latest = (jpeg, sample)
        self.track.append(sample)


def follow_config(args: argparse.Namespace) -> FollowConfig:
    """The follow camera's options from the ``lqd-sitl`` command line."""
    return FollowConfig(url=args.follow, ahead_m=args.pylon_ahead, left_m=args.pylon_left,
                        camera_forward_m=args.camera_forward, rate_hz=args.follow_rate_hz,
                        fps=args.follow_fps, duration_s=args.duration, truth_path=args.record,
                        ready_file=args.ready_file)


def scene_for(cfg: FollowConfig) -> SceneConfig:
    """The default scene with its clutter around the pylon, clear of the approach from the first
    pose (the scene frame's origin)."""
    return SceneConfig(clutter_centre_ne=(cfg.ahead_m, -cfg.left_m))


def run_follow(cfg: FollowConfig, renderer: Renderer, host: str, port: int) -> int:
    """``lqd-sitl --follow URL``: serve the camera until SIGINT/SIGTERM or the duration."""
    import signal

    try:
        cam = FollowCamera(cfg, renderer)
    except OSError as exc:
        log.error("cannot connect to %s: %s", cfg.url, exc)
        return 2

    def _stop(signum: int, _frame: Any) -> None:
        log.info("signal %d: stopping", signum)
        cam.stop()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    try:
        cam.start_camera(host, port)
    except OSError as exc:
        cam.close()
        log.error("cannot serve the camera on %s:%s: %s", host, port, exc)
        return 2
    log.info("serving: %s", json.dumps(cam.ready_info()))
    cam.write_ready_file()
    try:
        cam.run()
    finally:
        cam.close()
    log.info("stopped after %d renders", cam.stats["renders"])
    return 0
