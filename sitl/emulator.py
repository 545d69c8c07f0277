"""The emulator process: clock, physics, autopilot, MAVLink protocol, camera, run record.

Time
----
Simulation time advances in fixed ticks of ``TICK_S`` = 0.01 s (autopilot loop and physics step).

- real time (``speedup`` = 1) and accelerated (``speedup`` = N): simulation time follows the wall
  clock times N. Telemetry intervals, the prearm/EKF boot delays, the GUIDED 3 s timeout and the
  GCS failsafe timeouts are all in simulation seconds (so at N = 10 a GCS must send heartbeats at
  10 Hz of wall time to look like 1 Hz).
- lockstep: simulation time stands still until the controlling client sends a setpoint
  (SET_ATTITUDE_TARGET or SET_POSITION_TARGET_LOCAL_NED). Each such message is first handled
  exactly as ArduPilot would (applied, or ignored), then the simulation advances by
  ``lockstep_dt_s`` (a whole number of ticks), then every telemetry stream whose next due time
  (in simulation time) has been reached is sent, and the camera snapshot is the new state: a
  /frame.jpg fetched after that telemetry shows the pose that telemetry reports. The controlling
  client is the system id given as ``lockstep_sysid``, else the (sysid, compid) that sent the
  first setpoint. Setpoints from other sources are still applied but do not advance time.
  The vehicle heartbeat is then sent at 1 Hz of wall time so that clients can connect while the
  simulation is frozen.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from .autopilot import (
    ARM_FORCE_MAGIC,
    RESULT_ACCEPTED,
    RESULT_DENIED,
    RESULT_FAILED,
    RESULT_UNSUPPORTED,
    SEVERITY_INFO,
    Autopilot,
    AutopilotEvent,
    BootConfig,
    GuidedSub,
    Mode,
)
from .base import TICK_S, EmulatorBase, write_json_atomic
from .dock import LandingTarget
from .mavlink_server import MAX_UDP_PEERS, UDP_PEER_TIMEOUT_S, Link, MavlinkServer, mavlink2
from .params import ParamError, ParamStore
from .physics import RoverModel, all_finite, course_rad, wrap_pi

log = logging.getLogger("sitl")

EARTH_RADIUS_M = 6378137.0
M = mavlink2

# message ids the emulator can stream or send on request
MSG_HEARTBEAT = M.MAVLINK_MSG_ID_HEARTBEAT
MSG_SYS_STATUS = M.MAVLINK_MSG_ID_SYS_STATUS
MSG_SYSTEM_TIME = M.MAVLINK_MSG_ID_SYSTEM_TIME
MSG_ATTITUDE = M.MAVLINK_MSG_ID_ATTITUDE
MSG_LOCAL_POSITION_NED = M.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_GLOBAL_POSITION_INT = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
MSG_VFR_HUD = M.MAVLINK_MSG_ID_VFR_HUD
MSG_AUTOPILOT_VERSION = M.MAVLINK_MSG_ID_AUTOPILOT_VERSION
MSG_HOME_POSITION = M.MAVLINK_MSG_ID_HOME_POSITION

#: messages with an ArduPilot "ap_message" that the emulator sends; SET_MESSAGE_INTERVAL for any
#: other id is DENIED with "No ap_message for mavlink id (N)", as Rover does for ids it cannot
#: schedule (WHEEL_DISTANCE among them: Rover does not stream it)
STREAMABLE = (MSG_HEARTBEAT, MSG_SYS_STATUS, MSG_SYSTEM_TIME, MSG_ATTITUDE,
              MSG_LOCAL_POSITION_NED, MSG_GLOBAL_POSITION_INT, MSG_VFR_HUD, MSG_HOME_POSITION)
REQUESTABLE = (*STREAMABLE, MSG_AUTOPILOT_VERSION)

#: default per-link stream intervals, seconds of simulation time
DEFAULT_INTERVALS_S: dict[int, float] = {
    MSG_HEARTBEAT: 1.0,
    MSG_SYS_STATUS: 1.0,
    MSG_SYSTEM_TIME: 1.0,
    MSG_ATTITUDE: 0.1,
    MSG_VFR_HUD: 0.25,
    MSG_LOCAL_POSITION_NED: 0.25,
    MSG_GLOBAL_POSITION_INT: 0.25,
}

#: REQUEST_DATA_STREAM (legacy, used by MAVProxy) stream id -> messages
DATA_STREAMS: dict[int, tuple[int, ...]] = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (MSG_SYS_STATUS,),
    M.MAV_DATA_STREAM_POSITION: (MSG_GLOBAL_POSITION_INT, MSG_LOCAL_POSITION_NED),
    M.MAV_DATA_STREAM_EXTRA1: (MSG_ATTITUDE,),
    M.MAV_DATA_STREAM_EXTRA2: (MSG_VFR_HUD,),
    M.MAV_DATA_STREAM_EXTRA3: (MSG_SYSTEM_TIME,),
}

SET_ATT_YAW_RATE_IGNORE = 1 << 2
SET_ATT_THROTTLE_IGNORE = 1 << 6
POS_IGNORE = (1 << 0) | (1 << 1)
VEL_IGNORE = (1 << 3) | (1 << 4)
ACC_IGNORE = (1 << 6) | (1 << 7)
YAW_IGNORE = 1 << 10
YAW_RATE_IGNORE = 1 << 11

TOO_FAST_TEXT = "Requested rate for message ID {} too fast. Increase SCHED_LOOP_RATE"
NO_AP_MESSAGE_TEXT = "No ap_message for mavlink id ({})"


class EmulatorConfigError(ValueError):
    """An emulator option is invalid (the CLI turns this into a usage error)."""


@dataclass(frozen=True, slots=True)
class Scene:
    """Start pose, pylon and home (NED origin) location."""

    start_north_m: float = 0.0
    start_east_m: float = 0.0
    start_yaw_ned_rad: float = 0.0
    pylon_north_m: float = 5.0
    pylon_east_m: float = 0.0
    home_lat_deg: float = -35.363262
    home_lon_deg: float = 149.165237
    home_alt_m: float = 584.0

    def __post_init__(self) -> None:
        for k, v in asdict(self).items():
            if not math.isfinite(v):
                raise EmulatorConfigError(f"{k} must be finite, got {v}")
        if not -90 < self.home_lat_deg < 90 or not -180 <= self.home_lon_deg <= 180:
            raise EmulatorConfigError("home latitude/longitude out of range")


@dataclass(frozen=True, slots=True)
class EmulatorConfig:
    """Everything the emulator process needs (built by the CLI)."""

    host: str = "127.0.0.1"
    tcp_port: int | None = 5760
    udp_port: int | None = None
    udp_peer_timeout_s: float = UDP_PEER_TIMEOUT_S
    udp_max_peers: int = MAX_UDP_PEERS
    serial_pty: bool = False
    sysid: int = 1
    speedup: float = 1.0
    lockstep: bool = False
    lockstep_dt_s: float = 0.05
    lockstep_sysid: int | None = None
    seed: int = 0
    signing_key: bytes | None = None
    boot: BootConfig = field(default_factory=BootConfig)
    vehicle: RoverModel = field(default_factory=RoverModel)
    scene: Scene = field(default_factory=Scene)
    duration_s: float | None = None
    record_path: str | None = None
    record_dt_s: float = 0.05
    ready_file: str | None = None

    def __post_init__(self) -> None:
        if not 1 <= self.sysid <= 255:
            raise EmulatorConfigError(f"sysid must be 1..255, got {self.sysid}")
        if not (math.isfinite(self.speedup) and 0 < self.speedup <= 1000):
            raise EmulatorConfigError(f"speedup must be in (0, 1000], got {self.speedup}")
        n = self.lockstep_dt_s / TICK_S
        if not (math.isfinite(n) and n >= 0.999 and abs(n - round(n)) < 1e-6):
            raise EmulatorConfigError(
                f"lockstep dt must be a positive multiple of {TICK_S} s, got {self.lockstep_dt_s}")
        for port in (self.tcp_port, self.udp_port):
            if port is not None and not 0 <= port <= 65535:
                raise EmulatorConfigError(f"port must be 0..65535, got {port}")
        if not (math.isfinite(self.udp_peer_timeout_s) and self.udp_peer_timeout_s > 0):
            raise EmulatorConfigError(
                f"UDP peer timeout must be positive, got {self.udp_peer_timeout_s}")
        if self.udp_max_peers < 1:
            raise EmulatorConfigError(f"UDP max peers must be >= 1, got {self.udp_max_peers}")
        if self.tcp_port is None and self.udp_port is None and not self.serial_pty:
            raise EmulatorConfigError("no MAVLink transport: enable TCP, UDP or the serial pty")
        if self.duration_s is not None and not (self.duration_s > 0):
            raise EmulatorConfigError("duration must be positive")
        if not self.record_dt_s >= TICK_S:
            raise EmulatorConfigError(f"record dt must be >= {TICK_S}")


def quaternion_yaw(q: Any) -> float:
    w, x, y, z = (float(v) for v in q)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class Emulator(EmulatorBase):
    """One emulated rover. ``run()`` blocks until ``stop()`` (or the duration) ends it."""

    def __init__(self, cfg: EmulatorConfig, params: ParamStore,
                 renderer: Any | None = None) -> None:
        super().__init__(cfg.vehicle, cfg.scene, cfg.seed, cfg.record_dt_s, cfg.ready_file,
                         renderer)
        self.cfg = cfg
        self.params = params
        self.ap = Autopilot(params, cfg.boot)
        self._lockstep_source: tuple[int, int] | None = None
        self._wall_hb_next = 0.0
        self.unix_at_boot_s = time.time()
        self.record_setpoints: list[dict[str, Any]] = []
        self.stats = {"setpoints": 0, "setpoints_ignored": 0, "commands": 0, "bad_frames": 0,
                      "foreign_target": 0, "overruns": 0, "lockstep_steps": 0,
                      "landing_targets": 0, "landing_targets_ignored": 0}
        self.server = MavlinkServer(cfg.sysid, cfg.host, cfg.tcp_port, cfg.udp_port,
                                    cfg.serial_pty, cfg.signing_key, DEFAULT_INTERVALS_S,
                                    udp_peer_timeout_s=cfg.udp_peer_timeout_s,
                                    max_udp_peers=cfg.udp_max_peers)
        if cfg.lockstep:
            # heartbeats are wall-clock driven while time is frozen
            for link in self.server.links:
                link.intervals_s.pop(MSG_HEARTBEAT, None)
            self.server.default_intervals_s = {k: v for k, v in DEFAULT_INTERVALS_S.items()
                                               if k != MSG_HEARTBEAT}

    # --- clock --------------------------------------------------------------------------------
    def _tick(self) -> None:
        t = self.t_s
        steering, throttle = self.ap.update(t, TICK_S, self.sensor, self.state.north_m,
                                            self.state.east_m, self._velocity_ne())
        self.step_physics(steering, throttle)
        self._flush_events()
        self.record_pose_if_due()

    def advance(self, n_ticks: int) -> None:
        """Advance simulation time by ``n_ticks``, sending telemetry as it falls due."""
        for _ in range(n_ticks):
            self._tick()
            self._send_due_telemetry()

    # --- run ----------------------------------------------------------------------------------
    def ready_info(self) -> dict[str, Any]:
        ep = self.server.endpoints
        return {
            **super().ready_info(),
            "host": ep.host,
            "tcp_port": ep.tcp_port,
            "udp_port": ep.udp_port,
            "serial_pty": ep.pty_path,
            "sysid": self.cfg.sysid,
            "lockstep": self.cfg.lockstep,
            "lockstep_dt_s": self.cfg.lockstep_dt_s,
            "speedup": self.cfg.speedup,
            "signing": self.cfg.signing_key is not None,
        }

    def run(self) -> None:
        """Serve until stopped. Real time / speedup, or lockstep."""
        cfg = self.cfg
        wall0 = time.monotonic()
        sim0 = self.t_s
        n_lock = round(cfg.lockstep_dt_s / TICK_S)
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if cfg.lockstep:
                    timeout = max(0.0, min(0.2, self._wall_hb_next - now))
                else:
                    next_wall = wall0 + (self.t_s + TICK_S - sim0) / cfg.speedup
                    timeout = max(0.0, min(0.2, next_wall - now))
                for link, msg in self.server.poll(timeout):
                    self._handle(link, msg, n_lock)
                now = time.monotonic()
                if cfg.lockstep:
                    if now >= self._wall_hb_next:
                        self._wall_hb_next = now + 1.0
                        for link in list(self.server.links):
                            self._send(link, MSG_HEARTBEAT)
                else:
                    target_ticks = int((now - wall0) * cfg.speedup / TICK_S + 1e-9) + round(
                        sim0 / TICK_S)
                    behind = target_ticks - self.ticks
                    if behind * TICK_S / cfg.speedup > 0.5:
                        # cannot keep up: count it and re-anchor instead of bursting
                        self.stats["overruns"] += 1
                        wall0 = now
                        sim0 = self.t_s
                        behind = 1
                    # bounded burst so that incoming traffic is still read in between
                    self.advance(min(behind, 50))
                if cfg.duration_s is not None and self.t_s >= cfg.duration_s - 1e-9:
                    break
        finally:
            self.close()

    def close(self) -> None:
        self.stop_camera()
        self.server.close()
        if self.cfg.record_path:
            self.write_record(self.cfg.record_path)

    # --- status for /truth and the track ------------------------------------------------------
    def truth_status(self) -> dict[str, Any]:
        return {"mode": int(self.ap.mode), "mode_name": self.ap.mode.name,
                "armed": self.ap.armed, "failsafe": self.ap.in_failsafe}

    def track_status(self) -> dict[str, Any]:
        return {"mode": int(self.ap.mode), "armed": self.ap.armed}

    # --- record -------------------------------------------------------------------------------
    def write_record(self, path: str) -> None:
        doc = {
            "format": "lqd-sitl-record/1",
            "config": {
                "sysid": self.cfg.sysid, "seed": self.cfg.seed, "speedup": self.cfg.speedup,
                "lockstep": self.cfg.lockstep, "lockstep_dt_s": self.cfg.lockstep_dt_s,
                "tick_s": TICK_S, "scene": asdict(self.cfg.scene),
                "vehicle": asdict(self.cfg.vehicle),
                "boot": asdict(self.cfg.boot),
            },
            "params": self.params.as_dict(),
            "track": self.record_track,
            "setpoints": self.record_setpoints,
            "events": self.record_events,
            "stats": self.stats,
            "end_t_s": self.t_s,
        }
        write_json_atomic(Path(path), doc)

    # --- outgoing -----------------------------------------------------------------------------
    def _flush_events(self) -> None:
        for ev in self.ap.drain_events():
            self.record_events.append({"t_s": round(ev.t_s, 6), "kind": ev.kind,
                                       "text": ev.text, **ev.data})
            if ev.kind == "statustext":
                self._broadcast_statustext(ev)

    def _broadcast_statustext(self, ev: AutopilotEvent) -> None:
        text = ev.text.encode("ascii", "replace")[:50]
        for link in list(self.server.links):
            link.mav.statustext_send(ev.severity, text)

    def _send_due_telemetry(self) -> None:
        t = self.t_s + 1e-9
        for link in list(self.server.links):
            for msgid, interval in link.intervals_s.items():
                due = link.next_due_s.get(msgid)
                if due is None:
                    link.next_due_s[msgid] = due = self.t_s
                if t >= due:
                    self._send(link, msgid)
                    nxt = due + interval
                    link.next_due_s[msgid] = nxt if nxt > self.t_s else self.t_s + interval

    def _base_mode(self) -> int:
        bm = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        mode = self.ap.mode
        if mode in (Mode.MANUAL, Mode.ACRO, Mode.STEERING):
            bm |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if mode not in (Mode.MANUAL,):
            bm |= M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if mode in (Mode.GUIDED, Mode.AUTO, Mode.RTL, Mode.SMART_RTL, Mode.LOITER, Mode.DOCK,
                    Mode.FOLLOW, Mode.CIRCLE):
            bm |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.ap.armed:
            bm |= M.MAV_MODE_FLAG_SAFETY_ARMED
        return bm

    def _system_status(self) -> int:
        if self.ap.in_failsafe:
            return M.MAV_STATE_CRITICAL
        return M.MAV_STATE_ACTIVE if self.ap.armed else M.MAV_STATE_STANDBY

    def _send(self, link: Link, msgid: int) -> bool:
        """Send one message of type ``msgid`` with the current state; False if not supported."""
        if link.closed:
            return False
        mav = link.mav
        st, s = self.state, self.sensor
        boot_ms = int(self.t_s * 1000) & 0xFFFFFFFF
        if msgid == MSG_HEARTBEAT:
            mav.heartbeat_send(M.MAV_TYPE_GROUND_ROVER, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                               self._base_mode(), int(self.ap.mode), self._system_status())
        elif msgid == MSG_ATTITUDE:
            mav.attitude_send(boot_ms, 0.0, 0.0, s.yaw_ned_rad, 0.0, 0.0, s.yaw_rate_ned_rad_s)
        elif msgid == MSG_VFR_HUD:
            hdg = round(math.degrees(s.yaw_ned_rad)) % 360
            thr = round(abs(self.ap.last_throttle) * 100)
            mav.vfr_hud_send(s.speed_m_s, s.speed_m_s, hdg, thr,
                             self.cfg.scene.home_alt_m, 0.0)
        elif msgid == MSG_LOCAL_POSITION_NED:
            if not self.ap.ekf_ready(self.t_s):
                return True  # no EKF origin yet: ArduPilot sends nothing
            vn, ve = self._velocity_ne()
            mav.local_position_ned_send(boot_ms, st.north_m, st.east_m, 0.0, vn, ve, 0.0)
        elif msgid == MSG_GLOBAL_POSITION_INT:
            if not self.ap.ekf_ready(self.t_s):
                return True
            lat, lon = self.lat_lon(st.north_m, st.east_m)
            vn, ve = self._velocity_ne()
            mav.global_position_int_send(
                boot_ms, round(lat * 1e7), round(lon * 1e7),
                round(self.cfg.scene.home_alt_m * 1000), 0, round(vn * 100), round(ve * 100), 0,
                round(math.degrees(s.yaw_ned_rad) * 100) % 36000)
        elif msgid == MSG_SYSTEM_TIME:
            mav.system_time_send(int((self.unix_at_boot_s + self.t_s) * 1e6), boot_ms)
        elif msgid == MSG_SYS_STATUS:
            sensors = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_MAG
                       | M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
            fence = M.MAV_SYS_STATUS_GEOFENCE  # present and healthy, not enabled (no fence)
            mav.sys_status_send(sensors | fence, sensors, sensors | fence, 100, 12600, -1, -1,
                                0, 0, 0, 0, 0, 0)
        elif msgid == MSG_HOME_POSITION:
            if not self.ap.ekf_ready(self.t_s):
                return True
            sc = self.cfg.scene
            mav.home_position_send(round(sc.home_lat_deg * 1e7),
                                   round(sc.home_lon_deg * 1e7),
                                   round(sc.home_alt_m * 1000), 0.0, 0.0, 0.0,
                                   [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                   int((self.unix_at_boot_s + self.t_s) * 1e6))
        elif msgid == MSG_AUTOPILOT_VERSION:
            caps = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                    | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)
            mav.autopilot_version_send(caps, 0x04060000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                       0, 0, self.cfg.sysid, [0] * 18)
        else:
            return False
        return True

    def _velocity_ne(self) -> tuple[float, float]:
        """The EKF's velocity: along the direction of travel (body heading + crab), its size
        scaled like the reported ground speed (on ArduPilot both come from the same estimate)."""
        v = self.state.speed_m_s * self.cfg.vehicle.speed_sensor_scale
        c = course_rad(self.state, self.cfg.vehicle)
        return v * math.cos(c), v * math.sin(c)

    def lat_lon(self, north_m: float, east_m: float) -> tuple[float, float]:
        sc = self.cfg.scene
        lat = sc.home_lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
        lon = sc.home_lon_deg + math.degrees(
            east_m / (EARTH_RADIUS_M * math.cos(math.radians(sc.home_lat_deg))))
        return lat, lon

    def _send_param(self, link: Link | None, name: str) -> None:
        spec = self.params.spec(name)
        idx = self.params.index_of(name)
        targets = [link] if link is not None else list(self.server.links)
        for lk in targets:
            lk.mav.param_value_send(name.encode("ascii"), self.params[name], spec.mav_type,
                                    len(self.params), idx)

    # --- incoming -----------------------------------------------------------------------------
    def _for_us(self, msg: Any) -> bool:
        tgt = getattr(msg, "target_system", 0)
        if tgt not in (0, self.cfg.sysid):
            self.stats["foreign_target"] += 1
            return False
        return True

    def _handle(self, link: Link, msg: Any, n_lock: int) -> None:
        try:
            self._dispatch(link, msg, n_lock)
        except Exception:  # a malformed message must never stop the vehicle
            log.exception("error handling %s from %s", msg.get_type(), link.name)
            self.stats["bad_frames"] += 1

    def _dispatch(self, link: Link, msg: Any, n_lock: int) -> None:
        mtype = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if mtype == "HEARTBEAT":
            self.ap.gcs_heartbeat(src[0], self.t_s)
            return
        if not self._for_us(msg):
            return
        if mtype == "COMMAND_LONG":
            self._command(link, msg, src, msg.command,
                          (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5,
                           msg.param6, msg.param7))
        elif mtype == "COMMAND_INT":
            self._command(link, msg, src, msg.command,
                          (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x),
                           float(msg.y), msg.z))
        elif mtype == "SET_MODE":
            ok = False
            if msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                ok = self.ap.set_mode(msg.custom_mode, self.t_s)
            link.mav.command_ack_send(M.MAVLINK_MSG_ID_SET_MODE,
                                      RESULT_ACCEPTED if ok else RESULT_FAILED, 0, 0, src[0],
                                      src[1])
            self._flush_events()  # STATUSTEXT is queued: it follows the ACK
        elif mtype in ("SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED"):
            if mtype == "SET_ATTITUDE_TARGET":
                accepted = self._set_attitude_target(msg)
            else:
                accepted = self._set_position_target(msg)
            self.stats["setpoints"] += 1
            if not accepted:
                self.stats["setpoints_ignored"] += 1
            self.record_setpoints.append(self._setpoint_record(msg, src, accepted))
            self._flush_events()
            if self.cfg.lockstep:
                if self._lockstep_source is None:
                    if self.cfg.lockstep_sysid is None or self.cfg.lockstep_sysid == src[0]:
                        self._lockstep_source = src
                if self._lockstep_source == src:
                    self.stats["lockstep_steps"] += 1
                    self.advance(n_lock)
        elif mtype == "PARAM_REQUEST_READ":
            name = msg.param_id if isinstance(msg.param_id, str) else ""
            if msg.param_index >= 0:
                names = self.params.names()
                if msg.param_index < len(names):
                    self._send_param(link, names[msg.param_index])
            elif name in self.params:
                self._send_param(link, name)
        elif mtype == "PARAM_REQUEST_LIST":
            for name in self.params.names():
                self._send_param(link, name)
        elif mtype == "PARAM_SET":
            name = msg.param_id if isinstance(msg.param_id, str) else ""
            if name in self.params and name != "SYSID_THISMAV":
                try:
                    self.params.set(name, msg.param_value)
                except ParamError as exc:
                    log.info("PARAM_SET refused: %s", exc)
                    self.ap.events.append(AutopilotEvent(self.t_s, "statustext",
                                                f"Param {name} out of range", 4))
                    self._flush_events()
                    self._send_param(link, name)  # report the unchanged value
                    return
                self.record_events.append({"t_s": self.t_s, "kind": "param", "text": name,
                                           "value": self.params[name]})
                self._send_param(None, name)
        elif mtype == "LANDING_TARGET":
            self._landing_target(msg)
        elif mtype == "TIMESYNC":
            if msg.tc1 == 0:
                link.mav.timesync_send(time.monotonic_ns(), msg.ts1)
        elif mtype == "REQUEST_DATA_STREAM":
            self._request_data_stream(link, msg)

    def _landing_target(self, msg: Any) -> None:
        """LANDING_TARGET to the target estimator (DOCK mode's; sitl/dock.py), counted."""
        lt = LandingTarget(frame=int(msg.frame), angle_x_rad=float(msg.angle_x),
                           angle_y_rad=float(msg.angle_y), distance_m=float(msg.distance),
                           position_valid=int(getattr(msg, "position_valid", 0) or 0),
                           x_m=float(getattr(msg, "x", 0.0)), y_m=float(getattr(msg, "y", 0.0)),
                           z_m=float(getattr(msg, "z", 0.0)))
        accepted = self.ap.landing_target(lt, self.t_s)
        self.stats["landing_targets"] += 1
        if not accepted:
            self.stats["landing_targets_ignored"] += 1
        self._flush_events()

    def _setpoint_record(self, msg: Any, src: tuple[int, int], accepted: bool) -> dict[str, Any]:
        rec: dict[str, Any] = {"t_s": round(self.t_s, 6), "sysid": src[0], "compid": src[1],
                               "type": msg.get_type(), "type_mask": int(msg.type_mask),
                               "accepted": accepted}
        if msg.get_type() == "SET_ATTITUDE_TARGET":
            rec.update(body_yaw_rate=_json_float(msg.body_yaw_rate),
                       thrust=_json_float(msg.thrust))
        else:
            rec.update(vx=_json_float(msg.vx), vy=_json_float(msg.vy),
                       yaw_rate=_json_float(msg.yaw_rate), frame=int(msg.coordinate_frame))
        if accepted:
            rec.update(speed_m_s=self.ap.desired_speed_m_s,
                       turn_rate_rad_s=self.ap.desired_turn_rate_rad_s,
                       submode=self.ap.guided_sub.name)
        return rec

    def _set_attitude_target(self, msg: Any) -> bool:
        """Rover's handle_set_attitude_target. Returns whether a target was taken."""
        if not self.ap.in_guided():
            return False
        if msg.type_mask & SET_ATT_THROTTLE_IGNORE:
            return False
        if not all_finite(msg.thrust):
            return False
        thrust = min(1.0, max(-1.0, float(msg.thrust)))
        speed = self.params["WP_SPEED"] * thrust
        if msg.type_mask & SET_ATT_YAW_RATE_IGNORE:
            if not all_finite(*msg.q):
                return False
            self.ap.set_heading_and_speed(quaternion_yaw(msg.q), speed, self.t_s)
        else:
            if not all_finite(msg.body_yaw_rate):
                return False
            self.ap.set_turn_rate_and_speed(float(msg.body_yaw_rate), speed, self.t_s)
        return True

    def _set_position_target(self, msg: Any) -> bool:
        """Rover's handle_set_position_target_local_ned."""
        if not self.ap.in_guided() or not self.ap.ekf_ready(self.t_s):
            return False
        frame = msg.coordinate_frame
        body = frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)
        if frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED,
                         M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):
            return False
        mask = int(msg.type_mask)
        pos_ignore = bool(mask & POS_IGNORE)
        vel_ignore = bool(mask & VEL_IGNORE)
        acc_ignore = bool(mask & ACC_IGNORE)
        yaw_ignore = bool(mask & YAW_IGNORE)
        yaw_rate_ignore = bool(mask & YAW_RATE_IGNORE)
        used = []
        if not pos_ignore:
            used += [msg.x, msg.y]
        if not vel_ignore:
            used += [msg.vx, msg.vy]
        if not yaw_ignore:
            used.append(msg.yaw)
        if not yaw_rate_ignore:
            used.append(msg.yaw_rate)
        if not all_finite(*used):
            return False
        yaw_meas = self.sensor.yaw_ned_rad
        st = self.state
        tn, te = st.north_m, st.east_m
        if not pos_ignore:
            if body:
                c, s = math.cos(yaw_meas), math.sin(yaw_meas)
                tn, te = st.north_m + msg.x * c - msg.y * s, st.east_m + msg.x * s + msg.y * c
            elif frame == M.MAV_FRAME_LOCAL_OFFSET_NED:
                tn, te = st.north_m + msg.x, st.east_m + msg.y
            else:
                tn, te = float(msg.x), float(msg.y)
        speed = 0.0
        yaw = 0.0
        if not vel_ignore:
            smax = self.params["WP_SPEED"]
            speed = min(smax, math.hypot(msg.vx, msg.vy))
            yaw = math.atan2(msg.vy, msg.vx)
            if body:
                yaw = wrap_pi(yaw + yaw_meas)
        if not yaw_ignore:
            yaw = float(msg.yaw) + (yaw_meas if body else 0.0)
        rate = 0.0 if yaw_rate_ignore else float(msg.yaw_rate)
        direction = 1.0
        if not vel_ignore and (not yaw_ignore or not yaw_rate_ignore) and msg.vx < 0:
            direction = -1.0
        if not acc_ignore:
            self.ap.events.append(AutopilotEvent(self.t_s, "statustext",
                                        "Ignoring SET_POSITION_TARGET_LOCAL_NED; "
                                        "set ACC_IGNORE in mask", 6))
            return False
        if not pos_ignore:
            self.ap.set_location(tn, te)
            return True
        t = self.t_s
        if not vel_ignore and yaw_ignore and yaw_rate_ignore:
            self.ap.set_heading_and_speed(yaw, direction * speed, t)
        elif not vel_ignore and yaw_ignore and not yaw_rate_ignore:
            self.ap.set_turn_rate_and_speed(rate, direction * speed, t)
        elif not vel_ignore and not yaw_ignore and yaw_rate_ignore:
            self.ap.set_heading_and_speed(yaw, direction * speed, t)
        elif vel_ignore and not yaw_ignore and yaw_rate_ignore:
            self.ap.set_heading_and_speed(yaw, 0.0, t)
        elif vel_ignore and yaw_ignore and not yaw_rate_ignore:
            self.ap.set_turn_rate_and_speed(rate, 0.0, t)
        else:
            return False
        return True

    def _request_data_stream(self, link: Link, msg: Any) -> None:
        ids: tuple[int, ...]
        if msg.req_stream_id == M.MAV_DATA_STREAM_ALL:
            ids = tuple(i for group in DATA_STREAMS.values() for i in group)
        else:
            ids = DATA_STREAMS.get(msg.req_stream_id, ())
        for msgid in ids:
            if msg.start_stop == 0 or msg.req_message_rate <= 0:
                link.set_interval(msgid, 0.0, self.t_s)
            else:
                # stream rates are capped (not refused) at 0.8 x SCHED_LOOP_RATE
                link.set_interval(msgid, max(1.0 / msg.req_message_rate, self._min_interval_s(),
                                             TICK_S), self.t_s)

    def _command(self, link: Link, msg: Any, src: tuple[int, int], command: int,
                 p: tuple[float, ...]) -> None:
        self.stats["commands"] += 1
        result = self._command_result(link, command, p)
        link.mav.command_ack_send(command, result, 0, 0, src[0], src[1])
        # ArduPilot queues STATUSTEXT and sends it from its telemetry loop: after the ACK
        self._flush_events()

    def _min_interval_s(self) -> float:
        """GCS_MAVLINK::cap_message_interval: no message faster than 0.8 x SCHED_LOOP_RATE."""
        return 1.0 / (0.8 * self.params["SCHED_LOOP_RATE"])

    def _set_message_interval(self, link: Link, p: tuple[float, ...]) -> int:
        """GCS_MAVLINK::set_message_interval of ArduPilot 4.7 (refusals explained by STATUSTEXT
        after the ACK)."""
        if not all_finite(p[0], p[1], p[2]):
            return RESULT_FAILED
        if p[2] != 0:
            return RESULT_DENIED  # param3: response target, only 0 (the requester) supported
        msgid = int(p[0])
        if msgid not in STREAMABLE:
            self.ap.events.append(AutopilotEvent(self.t_s, "statustext", NO_AP_MESSAGE_TEXT.format(msgid),
                                        SEVERITY_INFO))
            return RESULT_DENIED
        interval_us = int(p[1])
        if interval_us == 0:
            interval_ms = round(DEFAULT_INTERVALS_S.get(msgid, 0.0) * 1000)
        elif interval_us == -1:
            interval_ms = 0
        elif interval_us < 0:
            return RESULT_DENIED
        elif interval_us < 1000:
            interval_ms = 1
        else:
            interval_ms = min(interval_us // 1000, 60_000)
        loop_period_us = 1_000_000 // int(self.params["SCHED_LOOP_RATE"])
        if interval_ms != 0 and interval_ms * 800 < loop_period_us:
            self.ap.events.append(AutopilotEvent(self.t_s, "statustext", TOO_FAST_TEXT.format(msgid),
                                        SEVERITY_INFO))
            return RESULT_DENIED
        link.set_interval(msgid, max(interval_ms / 1000, TICK_S) if interval_ms else 0.0,
                          self.t_s)
        return RESULT_ACCEPTED

    def _command_result(self, link: Link, command: int, p: tuple[float, ...]) -> int:
        t = self.t_s
        if command == M.MAV_CMD_DO_SET_MODE:
            if not all_finite(p[0], p[1]) or not int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return RESULT_FAILED
            return RESULT_ACCEPTED if self.ap.set_mode(int(p[1]), t) else RESULT_FAILED
        if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = all_finite(p[1]) and p[1] == ARM_FORCE_MAGIC
            if p[0] == 1.0:
                return RESULT_ACCEPTED if self.ap.arm(t, force) else RESULT_FAILED
            if p[0] == 0.0:
                return RESULT_ACCEPTED if self.ap.disarm(t) else RESULT_FAILED
            return RESULT_UNSUPPORTED
        if command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_message_interval(link, p)
        if command == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            if not all_finite(p[0]):
                return RESULT_FAILED
            if int(p[0]) not in STREAMABLE:
                link.mav.message_interval_send(int(p[0]) & 0xFFFF, 0)  # 0: not available
                return RESULT_FAILED
            iv = link.intervals_s.get(int(p[0]))
            link.mav.message_interval_send(int(p[0]), round(iv * 1e6) if iv else -1)
            return RESULT_ACCEPTED
        if command == M.MAV_CMD_REQUEST_MESSAGE:
            if not all_finite(p[0]) or int(p[0]) not in REQUESTABLE:
                return RESULT_FAILED
            self._send(link, int(p[0]))
            return RESULT_ACCEPTED
        if command == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._send(link, MSG_AUTOPILOT_VERSION)
            return RESULT_ACCEPTED
        if command == M.MAV_CMD_DO_CHANGE_SPEED:
            if not all_finite(p[1]) or int(p[0]) in (2, 3):
                return RESULT_DENIED
            return RESULT_ACCEPTED if self.ap.set_desired_speed(p[1]) else RESULT_FAILED
        if command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return RESULT_ACCEPTED if self.ap.set_mode(Mode.RTL, t) else RESULT_FAILED
        return RESULT_UNSUPPORTED


def _json_float(v: float) -> float | str:
    v = float(v)
    return v if math.isfinite(v) else repr(v)


__all__ = ["TICK_S", "Emulator", "EmulatorConfig", "EmulatorConfigError", "GuidedSub", "Scene"]
