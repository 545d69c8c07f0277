"""Firmware in the loop: the host build of the C rover-base firmware (``firmware/``) is the
autopilot, the emulator is only its physics, sensors and camera.

``lqd-sitl --firmware PATH`` listens on a loopback TCP port, starts
``PATH --physics 127.0.0.1:PORT --sysid N [--param NAME=VALUE]...``, reads the pseudo-terminal
path the firmware prints (``PTY /dev/pts/N``; the firmware's MAVLink UART, which the runtime
opens with pyserial) and accepts the firmware's connection. Then, every 0.01 s tick of
simulation time (= wall time, the firmware runs on the wall clock):

- the newest ``ACT <t_ms> <steer_norm> <throttle_norm>`` from the firmware drives
  :func:`sitl.physics.step` (steering servo towards ``steer_norm * steer_full_scale``, clipped to
  the wheels' 16 deg, with its lag and slew; throttle through the drive model), neutral when no
  ACT arrived for ``act_timeout_s`` (the PWM signal is lost);
- ``SEN <t_ms> <encoder_ticks> <heading_cdeg> <yaw_rate_mrad_s>`` goes back: compass and gyro
  from :func:`sitl.physics.sense` (the emulator's noise and bias), the encoder count from the true
  signed distance x ``speed_sensor_scale`` at ``WENC_CPR / (2 pi WENC_RADIUS)`` counts per metre.

The line protocol is firmware/README.md, "Physics link". The emulator serves no MAVLink in this
mode: the firmware does, on its pty, and the emulator cannot see its modes or setpoints.
"""

from __future__ import annotations

import ctypes
import logging
import math
import os
import selectors
import signal
import socket
import subprocess
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from .base import TICK_S, EmulatorBase, write_json_atomic
from .physics import RoverModel

log = logging.getLogger("sitl")

PROTOCOL_VERSION = 1
#: the firmware's defaults of the encoder parameters (firmware/README.md, Parameters)
DEFAULT_WENC_CPR = 1024.0
DEFAULT_WENC_RADIUS_M = 0.05
MAX_LINE_BYTES = 127
MAX_YAW_RATE_MRAD_S = 100_000
MAX_DELAY_SAMPLES = 200_000
_PR_SET_PDEATHSIG = 1


class FirmwareError(RuntimeError):
    """The firmware could not be started, or broke the physics protocol at start-up."""


@dataclass(frozen=True, slots=True)
class FirmwareConfig:
    """Firmware in the loop: what to start and how the emulator's world is set up."""

    binary: str
    #: parameters given to the firmware at boot (``--param NAME=VALUE``), in order
    params: tuple[tuple[str, float], ...] = ()
    sysid: int = 1
    vehicle: RoverModel = field(default_factory=RoverModel)
    scene: Any = None
    seed: int = 0
    duration_s: float | None = None
    record_path: str | None = None
    record_dt_s: float = 0.05
    ready_file: str | None = None
    physics_host: str = "127.0.0.1"
    #: wait this long for the PTY line, the physics connection and HELLO
    start_timeout_s: float = 10.0
    #: no ACT for this long: neutral outputs (as a servo and ESC without PWM pulses)
    act_timeout_s: float = 0.5
    #: send SEN every this many ticks (1: 100 Hz)
    sen_every_ticks: int = 1
    gyro: bool = True

    def __post_init__(self) -> None:
        p = Path(self.binary)
        if not p.is_file() or not os.access(p, os.X_OK):
            raise FirmwareError(f"--firmware {self.binary}: not an executable file "
                                "(build it with `make -C firmware`)")
        if not 1 <= self.sysid <= 254:
            raise FirmwareError(f"--sysid must be 1..254 for the firmware, got {self.sysid}")
        if self.scene is None:
            raise FirmwareError("a scene is required")
        if self.duration_s is not None and not self.duration_s > 0:
            raise FirmwareError("duration must be positive")
        if not self.record_dt_s >= TICK_S:
            raise FirmwareError(f"record dt must be >= {TICK_S}")
        if not (self.start_timeout_s > 0 and self.act_timeout_s > 0 and self.sen_every_ticks >= 1):
            raise FirmwareError("timeouts must be positive and sen_every_ticks >= 1")
        for name, value in self.params:
            if not math.isfinite(value):
                raise FirmwareError(f"firmware parameter {name} must be finite, got {value}")
        _ = self.ticks_per_m  # validates WENC_*

    @property
    def ticks_per_m(self) -> float:
        """Encoder counts per metre the firmware expects (its WENC_CPR and WENC_RADIUS)."""
        given = dict(self.params)
        cpr = given.get("WENC_CPR", DEFAULT_WENC_CPR)
        radius = given.get("WENC_RADIUS", DEFAULT_WENC_RADIUS_M)
        if not (cpr > 0 and radius > 0):
            raise FirmwareError(f"WENC_CPR and WENC_RADIUS must be positive, got {cpr}, {radius}")
        return round(cpr) / (2.0 * math.pi * radius)

    def command(self, physics_port: int) -> list[str]:
        cmd = [str(Path(self.binary).resolve()), "--physics", f"{self.physics_host}:{physics_port}",
               "--sysid", str(self.sysid)]
        for name, value in self.params:
            cmd += ["--param", f"{name}={value:.9g}"]
        return cmd


# --- line protocol ------------------------------------------------------------------------------
def parse_hello(line: str) -> int | None:
    """Protocol version of ``HELLO lqd-fw <version>``, or None."""
    parts = line.rstrip("\r").split(" ")
    if len(parts) != 3 or parts[0] != "HELLO" or parts[1] != "lqd-fw" or not parts[2].isdigit():
        return None
    return int(parts[2])


def parse_act(line: str) -> tuple[int, float, float] | None:
    """``(t_ms, steer_norm, throttle_norm)`` of an ``ACT`` line, or None if malformed."""
    parts = line.rstrip("\r").split(" ")
    if len(parts) != 4 or parts[0] != "ACT" or not parts[1].isdigit():
        return None
    try:
        steer, throttle = float(parts[2]), float(parts[3])
    except ValueError:
        return None
    if not (math.isfinite(steer) and math.isfinite(throttle)):
        return None
    if abs(steer) > 1.0 or abs(throttle) > 1.0:
        return None
    return int(parts[1]), steer, throttle


def format_sen(t_ms: int, encoder_ticks: int, heading_rad: float,
               yaw_rate_rad_s: float | None) -> bytes:
    """The ``SEN`` line for the firmware (heading clockwise from north, rate clockwise positive;
    None: no gyro)."""
    ticks = ((int(encoder_ticks) + 2**31) % 2**32) - 2**31  # cumulative int32 counter wraps
    cdeg = round(math.degrees(heading_rad) * 100.0) % 36000
    if yaw_rate_rad_s is None or not math.isfinite(yaw_rate_rad_s):
        rate = "x"
    else:
        rate = str(max(-MAX_YAW_RATE_MRAD_S, min(MAX_YAW_RATE_MRAD_S,
                                                 round(yaw_rate_rad_s * 1000.0))))
    return f"SEN {int(t_ms) & 0xFFFFFFFF} {ticks} {cdeg} {rate}\n".encode("ascii")


class LineReader:
    """Splits a byte stream into ASCII lines; over-long lines are dropped whole."""

    def __init__(self) -> None:
        self._buf = b""
        self._skipping = False

    def feed(self, data: bytes) -> list[str]:
        self._buf += data
        lines: list[str] = []
        while True:
            i = self._buf.find(b"\n")
            if i < 0:
                if len(self._buf) > MAX_LINE_BYTES:
                    self._buf = b""
                    self._skipping = True
                return lines
            raw, self._buf = self._buf[:i], self._buf[i + 1:]
            if self._skipping or len(raw) > MAX_LINE_BYTES:
                self._skipping = False
                continue
            lines.append(raw.decode("ascii", "replace"))


# --- the firmware process -------------------------------------------------------------------------
def _die_with_parent() -> None:
    """In the child before exec: SIGKILL when the emulator dies, however it dies (Linux)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        pass


def _read_pty_line(stdout: IO[bytes], proc: subprocess.Popen[bytes], deadline: float) -> str:
    sel = selectors.DefaultSelector()
    sel.register(stdout, selectors.EVENT_READ)
    buf = b""
    try:
        while time.monotonic() < deadline:
            if sel.select(timeout=0.05):
                chunk = os.read(stdout.fileno(), 256)
                if not chunk:
                    break
                buf += chunk
                for line in buf.split(b"\n")[:-1]:
                    if line.startswith(b"PTY "):
                        return line[4:].decode("utf-8", "replace").strip()
            elif proc.poll() is not None:
                break
    finally:
        sel.close()
    if proc.poll() is not None:
        raise FirmwareError(f"firmware exited with status {proc.returncode} before printing its "
                            "pty (its message is above)")
    raise FirmwareError("firmware printed no 'PTY <path>' line in time")


def stop_process(proc: subprocess.Popen[Any], timeout_s: float = 3.0) -> int:
    """SIGTERM, then SIGKILL after ``timeout_s``; returns the exit status."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=timeout_s)
    return int(proc.returncode)


# --- the loop -----------------------------------------------------------------------------------
class FirmwareLoop(EmulatorBase):
    """Physics, sensors and camera for the firmware. Construct (starts the firmware and waits for
    its physics connection), then ``start_camera``, ``write_ready_file``, ``run()``."""

    def __init__(self, cfg: FirmwareConfig, renderer: Any | None = None) -> None:
        super().__init__(cfg.vehicle, cfg.scene, cfg.seed, cfg.record_dt_s, cfg.ready_file,
                         renderer)
        self.cfg = cfg
        self.ticks_per_m = cfg.ticks_per_m
        self.steer_norm = 0.0
        self.throttle_norm = 0.0
        self.failure: str | None = None
        self.stats = {"act": 0, "act_bad": 0, "act_timeouts": 0, "sen": 0, "connects": 0,
                      "disconnects": 0, "overruns": 0}
        #: the outputs applied at the last tick (neutral after an ACT timeout)
        self.applied = (0.0, 0.0)
        self._hello_seen = False
        self._record_written = False
        self._last_act_wall = -math.inf
        #: arrival wall time - the firmware's stamp, per ACT: its spread is the delivery delay
        self._act_offsets_s: list[float] = []
        self._act_timed_out = True
        self._reader = LineReader()
        self._conn: socket.socket | None = None
        self._sel = selectors.DefaultSelector()
        self._listener = socket.create_server((cfg.physics_host, 0))
        self.physics_port = int(self._listener.getsockname()[1])
        self._listener.setblocking(False)
        self._sel.register(self._listener, selectors.EVENT_READ, "listen")
        self.proc: subprocess.Popen[bytes] | None = None
        self.pty_path = ""
        try:
            self._start_firmware()
        except BaseException:
            self.close(write_record=False)
            raise

    # --- start-up -------------------------------------------------------------------------------
    def _start_firmware(self) -> None:
        cfg = self.cfg
        cmd = cfg.command(self.physics_port)
        log.info("starting firmware: %s", " ".join(cmd))
        self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     preexec_fn=_die_with_parent)
        deadline = time.monotonic() + cfg.start_timeout_s
        assert self.proc.stdout is not None
        self.pty_path = _read_pty_line(self.proc.stdout, self.proc, deadline)
        self._event("firmware_started", pid=self.proc.pid, pty=self.pty_path)
        while self._conn is None or not self._hello_seen:
            if time.monotonic() > deadline:
                raise FirmwareError(f"the firmware did not connect to the physics port "
                                    f"{self.physics_port} and say HELLO within "
                                    f"{cfg.start_timeout_s} s")
            if self.proc.poll() is not None:
                raise FirmwareError(f"firmware exited with status {self.proc.returncode}")
            self._poll_socket(0.05, wall_now=time.monotonic())

    # --- socket ---------------------------------------------------------------------------------
    def _poll_socket(self, timeout_s: float, wall_now: float) -> None:
        for key, _ in self._sel.select(timeout_s):
            if key.data == "listen":
                self._accept()
            else:
                self._read_conn(wall_now)

    def _accept(self) -> None:
        try:
            conn, addr = self._listener.accept()
        except BlockingIOError:
            return
        if self._conn is not None:  # one firmware at a time: a newer connection wins
            self._drop_conn("replaced by a new connection")
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._conn = conn
        self._reader = LineReader()
        self._hello_seen = False
        self._sel.register(conn, selectors.EVENT_READ, "conn")
        self.stats["connects"] += 1
        self._event("physics_connected", peer=str(addr))

    def _drop_conn(self, why: str) -> None:
        if self._conn is None:
            return
        self._sel.unregister(self._conn)
        self._conn.close()
        self._conn = None
        self.stats["disconnects"] += 1
        self._event("physics_lost", reason=why)
        log.warning("firmware physics link lost: %s", why)

    def _read_conn(self, wall_now: float) -> None:
        assert self._conn is not None
        try:
            data = self._conn.recv(4096)
        except BlockingIOError:
            return
        except OSError as exc:
            self._drop_conn(str(exc))
            return
        if not data:
            self._drop_conn("closed by the firmware")
            return
        for line in self._reader.feed(data):
            self._handle_line(line, wall_now)

    def _handle_line(self, line: str, wall_now: float) -> None:
        if not self._hello_seen:
            version = parse_hello(line)
            if version is None:
                self.stats["act_bad"] += 1
                return
            if version != PROTOCOL_VERSION:
                raise FirmwareError(f"firmware speaks physics protocol {version}, "
                                    f"the emulator {PROTOCOL_VERSION}")
            self._hello_seen = True
            return
        act = parse_act(line)
        if act is None:
            self.stats["act_bad"] += 1
            if self.stats["act_bad"] <= 5:
                log.warning("ignoring malformed line from the firmware: %.60r", line)
            return
        t_ms, self.steer_norm, self.throttle_norm = act
        self.stats["act"] += 1
        if len(self._act_offsets_s) < MAX_DELAY_SAMPLES:
            self._act_offsets_s.append(time.monotonic() - t_ms * 1e-3)
        self._last_act_wall = wall_now
        if self._act_timed_out:
            self._act_timed_out = False
            self._event("act_resumed")

    def _send_sen(self) -> None:
        if self._conn is None or not self._hello_seen:
            return
        s, st = self.sensor, self.state
        ticks = round(st.distance_m * self.vehicle.speed_sensor_scale * self.ticks_per_m)
        line = format_sen(round(self.t_s * 1000.0), ticks, s.yaw_ned_rad,
                          s.yaw_rate_ned_rad_s if self.cfg.gyro else None)
        try:
            self._conn.send(line)
            self.stats["sen"] += 1
        except BlockingIOError:
            pass  # the firmware is not reading: this sample is lost, the next one is fresh
        except OSError as exc:
            self._drop_conn(str(exc))

    # --- run --------------------------------------------------------------------------------------
    def _tick(self, wall_now: float) -> None:
        if not self._act_timed_out and wall_now - self._last_act_wall > self.cfg.act_timeout_s:
            self._act_timed_out = True
            self.stats["act_timeouts"] += 1
            self._event("act_timeout", after_s=round(wall_now - self._last_act_wall, 3))
        steer, throttle = ((0.0, 0.0) if self._act_timed_out
                           else (self.steer_norm, self.throttle_norm))
        self.applied = (steer, throttle)
        self.step_physics(steer, throttle)
        self.record_pose_if_due()
        if self.ticks % self.cfg.sen_every_ticks == 0:
            self._send_sen()

    def run(self) -> None:
        """Serve in real time until stopped, the duration is reached or the firmware exits."""
        wall0 = time.monotonic()
        sim0 = self.t_s
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                next_wall = wall0 + (self.t_s + TICK_S - sim0)
                self._poll_socket(max(0.0, min(0.1, next_wall - now)), now)
                now = time.monotonic()
                behind = round(sim0 / TICK_S) + int((now - wall0) / TICK_S + 1e-9) - self.ticks
                if behind * TICK_S > 0.5:
                    self.stats["overruns"] += 1
                    wall0, sim0, behind = now, self.t_s, 1
                for _ in range(min(behind, 50)):
                    self._tick(now)
                assert self.proc is not None
                if self.proc.poll() is not None:
                    self.failure = f"firmware exited with status {self.proc.returncode}"
                    self._event("firmware_exited", status=self.proc.returncode)
                    log.error("%s", self.failure)
                    break
                if self.cfg.duration_s is not None and self.t_s >= self.cfg.duration_s - 1e-9:
                    break
        except FirmwareError as exc:
            self.failure = str(exc)
            log.error("%s", exc)
        finally:
            self.close()

    def close(self, write_record: bool = True) -> None:
        """Stop the camera and the firmware, close the sockets, write the record. Idempotent."""
        self.stop_camera()
        if self.proc is not None:
            status = stop_process(self.proc)
            if self.proc.stdout is not None:
                self.proc.stdout.close()
            self._event("firmware_stopped", status=status)
            self.proc = None
        if self._conn is not None:
            self._sel.unregister(self._conn)
            self._conn.close()
            self._conn = None
        if self._listener.fileno() >= 0:
            self._sel.unregister(self._listener)
            self._listener.close()
        self._sel.close()
        if write_record and self.cfg.record_path and not self._record_written:
            self.write_record(self.cfg.record_path)
            self._record_written = True

    # --- status, ready file, record ----------------------------------------------------------------
    def _event(self, kind: str, **data: Any) -> None:
        self.record_events.append({"t_s": round(self.t_s, 6), "kind": kind, **data})

    def truth_status(self) -> dict[str, Any]:
        steer, throttle = self.applied
        # the firmware's mode and arming state travel only over its MAVLink link
        return {"mode": None, "mode_name": None, "armed": None, "failsafe": None,
                "autopilot": "firmware", "steer_norm": steer, "throttle_norm": throttle}

    def track_status(self) -> dict[str, Any]:
        steer, throttle = self.applied
        return {"mode": None, "armed": None, "steer_norm": steer, "throttle_norm": throttle}

    def ready_info(self) -> dict[str, Any]:
        return {
            **super().ready_info(),
            "host": None, "tcp_port": None, "udp_port": None,
            "serial_pty": self.pty_path,
            "sysid": self.cfg.sysid, "lockstep": False, "lockstep_dt_s": None, "speedup": 1.0,
            "signing": False,
            "firmware": str(Path(self.cfg.binary).resolve()),
            "firmware_pid": self.proc.pid if self.proc is not None else None,
            "physics_port": self.physics_port,
        }

    def act_delay_ms(self) -> dict[str, float] | None:
        """How late ACT lines arrive relative to the earliest one (ms; the firmware's clock and
        the emulator's have an unknown offset, so this is delay above the best case): median,
        p95, max. Includes the firmware's own scheduling and the emulator's polling."""
        if len(self._act_offsets_s) < 2:
            return None
        d = (np.asarray(self._act_offsets_s) - min(self._act_offsets_s)) * 1e3
        med, p95, mx = np.percentile(d, [50, 95, 100])
        return {"median": round(float(med), 3), "p95": round(float(p95), 3),
                "max": round(float(mx), 3), "n": len(d)}

    def write_record(self, path: str) -> None:
        cfg = self.cfg
        doc = {
            "format": "lqd-sitl-record/1",
            "config": {
                "autopilot": "firmware", "firmware": str(Path(cfg.binary).resolve()),
                "sysid": cfg.sysid, "seed": cfg.seed, "speedup": 1.0, "lockstep": False,
                "tick_s": TICK_S, "scene": asdict(cfg.scene), "vehicle": asdict(cfg.vehicle),
                "ticks_per_m": self.ticks_per_m, "sen_every_ticks": cfg.sen_every_ticks,
                "gyro": cfg.gyro,
            },
            "params": dict(cfg.params),
            "track": self.record_track,
            "setpoints": [],  # sent to the firmware over MAVLink: not seen by the emulator
            "events": self.record_events,
            "stats": {**self.stats, "act_delay_ms": self.act_delay_ms()},
            "failure": self.failure,
            "end_t_s": self.t_s,
        }
        write_json_atomic(Path(path), doc)


__all__ = ["FirmwareConfig", "FirmwareError", "FirmwareLoop", "format_sen", "parse_act",
           "parse_hello"]
