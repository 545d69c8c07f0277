"""``lqd-sitl``: run the rover emulator (MAVLink vehicle + optional synthetic camera).

With no arguments: MAVLink on tcp 127.0.0.1:5760, camera on http://127.0.0.1:8080, the paper's
start (vehicle at the origin facing north, pylon 5 m ahead). See docs/sitl.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import logging
import math
import signal
import sys
from pathlib import Path
from typing import Any

from .autopilot import BootConfig
from .base import CameraTiming
from .emulator import Emulator, EmulatorConfig, EmulatorConfigError, Scene
from .firmware import FirmwareConfig, FirmwareError, FirmwareLoop
from .http import DEFAULT_MAX_STREAMS
from .mavlink_server import MAX_UDP_PEERS, UDP_PEER_TIMEOUT_S, TransportError
from .params import ParamError, ParamStore, load_param_file, profile_overrides
from .physics import PhysicsConfigError, RoverModel, noiseless
from .profiles import DEFAULT_PROFILE, PROFILES, add_profiled, apply_profile

log = logging.getLogger("sitl")

#: the firmware's rover (firmware/README.md): about 2 m/s at full throttle
FIRMWARE_DRIVE_FULL_SPEED_M_S = 2.0


def _port(text: str) -> int:
    v = int(text)
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError("port must be 0..65535 (0 = pick a free port)")
    return v


def _param_assignment(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    try:
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name}: {value!r} is not a number") from None


def signing_key_from(text: str) -> bytes:
    """A 32-byte key: 64 hex digits, or a file holding them (or 32 raw bytes)."""
    s = text.strip()
    if len(s) == 64:
        try:
            return bytes.fromhex(s)
        except ValueError:
            pass
    p = Path(text)
    if p.is_file():
        raw = p.read_bytes()
        if len(raw) == 32:
            return raw
        try:
            key = bytes.fromhex(raw.decode("ascii").strip())
        except (UnicodeDecodeError, ValueError):
            key = b""
        if len(key) == 32:
            return key
        raise argparse.ArgumentTypeError(f"{p}: expected 64 hex digits or 32 raw bytes")
    raise argparse.ArgumentTypeError("signing key: give 64 hex digits or a file holding them")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="lqd-sitl",
        description="Rover emulator: an ArduPilot-Rover-compatible MAVLink vehicle with physics "
                    "and a synthetic camera. Units: metres, seconds, degrees on the command line.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--profile", default=DEFAULT_PROFILE, choices=sorted(PROFILES),
                    help="table of defaults for the options marked 'per --profile': ideal (the "
                         "vehicle does what it is told) or realism (as a real ArduPilot Rover "
                         "SITL: crab, gyro bias and delay, slow turn-rate response, speed "
                         "overshoot, 30 s start-up); options given explicitly win")
    g = ap.add_argument_group("MAVLink transports")
    g.add_argument("--host", default="127.0.0.1", help="address the TCP/UDP servers bind to")
    g.add_argument("--tcp-port", type=_port, default=5760, help="TCP server port (0: free port)")
    g.add_argument("--no-tcp", action="store_true", help="no TCP server")
    g.add_argument("--udp-port", type=_port, default=None,
                   help="UDP server port (0: free port); each peer address is a link")
    g.add_argument("--udp-peer-timeout", type=float, default=UDP_PEER_TIMEOUT_S, metavar="S",
                   help="a UDP peer that sends nothing for this long (wall clock) is dropped")
    g.add_argument("--udp-max-peers", type=int, default=MAX_UDP_PEERS,
                   help="UDP peers served at once; new ones beyond are ignored")
    g.add_argument("--serial-pty", action="store_true",
                   help="also serve MAVLink on a pseudo-terminal (its path is printed and in "
                        "the ready file)")
    g.add_argument("--sysid", type=int, default=1, help="MAVLink system id of the vehicle")
    g.add_argument("--signing-key", type=signing_key_from, default=None,
                   help="MAVLink 2 signing key: 64 hex digits or a file; unsigned or wrongly "
                        "signed messages are then rejected (RADIO_STATUS excepted)")
    g = ap.add_argument_group("firmware in the loop")
    g.add_argument("--firmware", default=None, metavar="PATH",
                   help="run this host build of the rover-base firmware (firmware/build/lqd-fw) "
                        "as the autopilot: the emulator serves it physics and sensors over a "
                        "loopback socket and the camera; MAVLink is the firmware's own, on the "
                        "pty in the ready file (serial_pty). The MAVLink transport, lockstep, "
                        "speedup and autopilot options do not apply; --param, --param-file and "
                        "--sysid go to the firmware")
    g.add_argument("--firmware-no-gyro", action="store_true",
                   help="send no gyro rate to the firmware (it differentiates the compass)")
    g = ap.add_argument_group("time")
    g.add_argument("--speedup", type=float, default=1.0,
                   help="simulation seconds per wall second")
    g.add_argument("--lockstep", action="store_true",
                   help="deterministic mode: time advances only by --lockstep-dt per setpoint "
                        "from the controlling client")
    g.add_argument("--lockstep-dt", type=float, default=0.05,
                   help="s of simulation per setpoint in lockstep (multiple of 0.01)")
    g.add_argument("--lockstep-sysid", type=int, default=None,
                   help="system id of the controlling client (default: first setpoint sender)")
    g.add_argument("--duration", type=float, default=None,
                   help="stop after this many simulation seconds")
    g = ap.add_argument_group("autopilot")
    add_profiled(g, "--tuning", choices=("default", "tuned"),
                 help="parameter profile: ArduPilot defaults, or gains tuned for docking speed")
    g.add_argument("--param-file", default=None,
                   help="ArduPilot-style parameter file (NAME VALUE lines), applied after "
                        "--tuning")
    g.add_argument("--param", type=_param_assignment, action="append", default=[],
                   metavar="NAME=VALUE", help="set one parameter (repeatable), applied last")
    add_profiled(g, "--prearm-delay", type=float,
                 help="s after boot during which arming is refused")
    add_profiled(g, "--ekf-delay", type=float,
                 help="s after boot until the position estimate (EKF origin) is ready; "
                      "GUIDED is refused before")
    add_profiled(g, "--prearm-texts", choices=("home", "ekf3"),
                 help="what a refused arming says: 'PreArm: AHRS: waiting for home' (home), or "
                      "ArduPilot SITL's EKF3 start-up: 'Arm: Gyros inconsistent', 'Arm: AHRS: "
                      "not using configured AHRS type', then 'AHRS: EKF3 active' (ekf3)")
    add_profiled(g, "--prearm-gyro-delay", type=float,
                 help="with --prearm-texts ekf3: s after boot during which a refusal also "
                      "says 'Arm: Gyros inconsistent'")
    g = ap.add_argument_group("scene and vehicle")
    g.add_argument("--start-north", type=float, default=0.0, help="m")
    g.add_argument("--start-east", type=float, default=0.0, help="m")
    g.add_argument("--start-yaw-deg", type=float, default=0.0, help="deg clockwise from north")
    g.add_argument("--pylon-north", type=float, default=5.0, help="m")
    g.add_argument("--pylon-east", type=float, default=0.0, help="m")
    g.add_argument("--home-lat", type=float, default=-35.363262, help="deg")
    g.add_argument("--home-lon", type=float, default=149.165237, help="deg")
    g.add_argument("--home-alt", type=float, default=584.0, help="m AMSL")
    g.add_argument("--seed", type=int, default=0, help="seed of all noise")
    g.add_argument("--no-noise", action="store_true", help="no process or sensor noise")
    g.add_argument("--compass-bias-deg", type=float, default=0.0,
                   help="compass reads this much clockwise of the true heading")
    add_profiled(g, "--compass-noise-deg", type=float,
                 help="standard deviation of the compass (ATTITUDE yaw) noise")
    add_profiled(g, "--crab-deg", type=float,
                 help="direction of travel minus body heading, deg clockwise: positions and "
                      "LOCAL_POSITION_NED velocity move this far clockwise of the ATTITUDE yaw "
                      "and of the camera axis")
    add_profiled(g, "--gyro-bias-deg-s", type=float,
                 help="gyro (ATTITUDE yawspeed, and the autopilot's rate loop) = true yaw rate "
                      "+ this, deg/s clockwise")
    add_profiled(g, "--gyro-delay-s", type=float,
                 help="the gyro reports the yaw rate of this long ago (whole 0.01 s ticks)")
    add_profiled(g, "--speed-sensor-scale", type=float,
                 help="reported ground speed, VFR_HUD and LOCAL_POSITION_NED velocity (with "
                      "--firmware: encoder distance) = scale x true")
    add_profiled(g, "--drive-full-speed", type=float, metavar="M_S",
                 help="speed the drive delivers at full throttle (None: 12 m/s for the "
                      "emulator's autopilot, 2 m/s with --firmware)")
    add_profiled(g, "--drive-deadband", type=float,
                 help="throttle magnitude (0..0.5) the drive needs before the wheels turn")
    add_profiled(g, "--speed-tau-s", type=float,
                 help="time constant of the vehicle's speed response to the drive, s")
    add_profiled(g, "--speed-est-lag-s", type=float,
                 help="lag of the autopilot's ground-speed estimate (VFR_HUD), first order, s")
    add_profiled(g, "--esc-brake", choices=("on", "off"),
                 help="on: a throttle against the motion brakes to a standstill and holds "
                      "there (no reversing through zero on a stop)")
    add_profiled(g, "--steer-full-scale-deg", type=float,
                 help="wheel angle the servo would reach at full output before the 16 deg "
                      "stop (None: 60 for the emulator's autopilot, 16 with --firmware: "
                      "delta = steer_norm x 16 deg)")
    add_profiled(g, "--steer-tau-s", type=float,
                 help="time constant of the steering servo, s")
    g = ap.add_argument_group("camera (needs sitl.camera and sitl.http)")
    g.add_argument("--no-camera", action="store_true", help="do not serve the camera")
    g.add_argument("--camera-host", default="127.0.0.1")
    g.add_argument("--camera-port", type=_port, default=8080, help="HTTP port (0: free port)")
    g.add_argument("--camera-width", type=int, default=640, help="px")
    g.add_argument("--camera-height", type=int, default=480, help="px")
    g.add_argument("--camera-hfov-deg", type=float, default=60.0, help="horizontal field of view")
    g.add_argument("--camera-height-m", type=float, default=0.20, help="camera height above ground")
    g.add_argument("--pylon-height-m", type=float, default=0.46)
    g.add_argument("--pylon-diameter-m", type=float, default=0.28, help="base diameter")
    g.add_argument("--pylon-color", default="orange", help="pylon colour name or R,G,B")
    add_profiled(g, "--camera-fps", type=float,
                   help="MJPEG frames per second (wall clock), the same frames to every viewer")
    add_profiled(g, "--camera-render-hz", type=float,
                   help="renders per second of simulation time; the frames served in between "
                        "repeat the last render byte for byte (unset: a new render for every "
                        "served frame)")
    add_profiled(g, "--camera-latency-s", type=float,
                   help="a frame shows the vehicle pose from this long ago (simulation s)")
    g.add_argument("--camera-max-streams", type=int, default=DEFAULT_MAX_STREAMS,
                   help="MJPEG streams served at once; one more is answered with HTTP 503")
    g = ap.add_argument_group(
        "follow an external autopilot (sitl/follow.py, docs/sitl_camera.md): the camera renders "
        "from a MAVLink vehicle's own pose; no vehicle of its own, so the MAVLink, time, "
        "autopilot and scene options above do not apply; --record writes the truth track")
    g.add_argument("--follow", default=None, metavar="URL",
                   help="the vehicle's MAVLink connection, e.g. tcp:127.0.0.1:5762 (ArduPilot "
                        "SITL's second serial port) or udpin:0.0.0.0:14551")
    g.add_argument("--pylon-ahead", type=float, default=6.0,
                   help="m: the pylon this far ahead of the vehicle's first pose")
    g.add_argument("--pylon-left", type=float, default=0.0,
                   help="m: ...and this far to its left (negative: right)")
    g.add_argument("--camera-forward", type=float, default=0.0,
                   help="m: the camera this far ahead of the point LOCAL_POSITION_NED reports")
    g.add_argument("--follow-rate-hz", type=float, default=20.0,
                   help="rate requested for LOCAL_POSITION_NED and ATTITUDE")
    g.add_argument("--follow-fps", type=float, default=30.0,
                   help="MJPEG parts per second per client (renders only on a new pose)")
    g = ap.add_argument_group("output")
    g.add_argument("--record", default=None, metavar="PATH",
                   help="write the run record (JSON) here at exit")
    g.add_argument("--ready-file", default=None, metavar="PATH",
                   help="write a JSON file with the bound ports and pty path once serving")
    g.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    return ap


def _config_kwargs(cls: Any, wanted: dict[str, Any]) -> dict[str, Any]:
    """Keep the options the camera's config dataclass knows (its field names are its own)."""
    if not dataclasses.is_dataclass(cls):
        return {}
    names = {f.name for f in dataclasses.fields(cls)}
    return {k: v for k, v in wanted.items() if k in names}


def make_renderer(args: argparse.Namespace, scene: Any | None = None) -> Any | None:
    """The camera renderer, or None (with a warning) when sitl.camera is not available.
    ``scene``: a ``sitl.camera.SceneConfig`` (default: its defaults)."""
    if args.no_camera:
        return None
    try:
        camera = importlib.import_module("sitl.camera")
        importlib.import_module("sitl.http")  # fail early if the server half is missing
    except ImportError as exc:
        log.warning("camera disabled: %s", exc)
        return None
    hfov = math.radians(args.camera_hfov_deg)
    cam = camera.SyntheticCameraConfig(**_config_kwargs(camera.SyntheticCameraConfig, {
        "width": args.camera_width, "height": args.camera_height,
        "width_px": args.camera_width, "height_px": args.camera_height,
        "hfov_rad": hfov, "hfov_deg": args.camera_hfov_deg,
        "height_m": args.camera_height_m, "h_cam_m": args.camera_height_m}))
    pylon = camera.PylonConfig(**_config_kwargs(camera.PylonConfig, {
        "height_m": args.pylon_height_m, "base_diameter_m": args.pylon_diameter_m,
        "diameter_m": args.pylon_diameter_m, "color": args.pylon_color,
        "colour": args.pylon_color}))
    scene = scene if scene is not None else camera.SceneConfig()
    return camera.Renderer(camera=cam, pylon=pylon, scene=scene, seed=args.seed)


def camera_options(args: argparse.Namespace) -> dict[str, Any]:
    """Keyword arguments of ``start_camera`` (raises ValueError for a bad value)."""
    return {"timing": CameraTiming(latency_s=args.camera_latency_s,
                                   render_hz=args.camera_render_hz),
            "fps": args.camera_fps, "max_streams": args.camera_max_streams}


def _vehicle(args: argparse.Namespace, firmware: bool) -> RoverModel:
    base = RoverModel()
    full_speed = args.drive_full_speed
    if full_speed is None:
        full_speed = FIRMWARE_DRIVE_FULL_SPEED_M_S if firmware else base.drive_full_speed_m_s
    steer_full = (math.radians(args.steer_full_scale_deg) if args.steer_full_scale_deg is not None
                  else base.max_steer_rad if firmware else base.steer_full_scale_rad)
    vehicle = dataclasses.replace(base, compass_bias_rad=math.radians(args.compass_bias_deg),
                                  compass_noise_rad=math.radians(args.compass_noise_deg),
                                  crab_rad=math.radians(args.crab_deg),
                                  gyro_bias_rad_s=math.radians(args.gyro_bias_deg_s),
                                  gyro_delay_s=args.gyro_delay_s,
                                  speed_sensor_scale=args.speed_sensor_scale,
                                  drive_full_speed_m_s=full_speed,
                                  steer_full_scale_rad=steer_full,
                                  steer_tau_s=args.steer_tau_s,
                                  drive_deadband=args.drive_deadband,
                                  speed_tau_s=args.speed_tau_s,
                                  speed_est_lag_s=args.speed_est_lag_s,
                                  esc_brake=args.esc_brake == "on")
    return noiseless(vehicle) if args.no_noise else vehicle


def _scene(args: argparse.Namespace) -> Scene:
    return Scene(start_north_m=args.start_north, start_east_m=args.start_east,
                 start_yaw_ned_rad=math.radians(args.start_yaw_deg),
                 pylon_north_m=args.pylon_north, pylon_east_m=args.pylon_east,
                 home_lat_deg=args.home_lat, home_lon_deg=args.home_lon,
                 home_alt_m=args.home_alt)


def build_firmware(args: argparse.Namespace) -> FirmwareConfig:
    """Firmware in the loop: the firmware is the autopilot; its parameters pass through."""
    if args.lockstep:
        raise EmulatorConfigError("--lockstep is not available with --firmware: the firmware "
                                  "runs on the wall clock")
    if args.speedup != 1.0:
        raise EmulatorConfigError("--speedup must be 1 with --firmware: the firmware runs on "
                                  "the wall clock")
    params: list[tuple[str, float]] = []
    if args.param_file:
        params += list(load_param_file(args.param_file, check_names=False).items())
    params += list(args.param)
    return FirmwareConfig(
        binary=args.firmware, params=tuple(params), sysid=args.sysid,
        vehicle=_vehicle(args, firmware=True), scene=_scene(args), seed=args.seed,
        duration_s=args.duration, record_path=args.record, ready_file=args.ready_file,
        gyro=not args.firmware_no_gyro)


def build(args: argparse.Namespace) -> tuple[EmulatorConfig, ParamStore]:
    overrides: dict[str, float] = dict(profile_overrides(args.tuning))
    if args.param_file:
        overrides.update(load_param_file(args.param_file))
    overrides.update(dict(args.param))
    params = ParamStore(overrides)
    vehicle = _vehicle(args, firmware=False)
    cfg = EmulatorConfig(
        host=args.host,
        tcp_port=None if args.no_tcp else args.tcp_port,
        udp_port=args.udp_port,
        udp_peer_timeout_s=args.udp_peer_timeout,
        udp_max_peers=args.udp_max_peers,
        serial_pty=args.serial_pty,
        sysid=args.sysid,
        speedup=args.speedup,
        lockstep=args.lockstep,
        lockstep_dt_s=args.lockstep_dt,
        lockstep_sysid=args.lockstep_sysid,
        seed=args.seed,
        signing_key=args.signing_key,
        boot=BootConfig(prearm_delay_s=args.prearm_delay, ekf_delay_s=args.ekf_delay,
                        gyro_cal_delay_s=args.prearm_gyro_delay,
                        prearm_texts=args.prearm_texts),
        vehicle=vehicle,
        scene=_scene(args),
        duration_s=args.duration,
        record_path=args.record,
        ready_file=args.ready_file,
    )
    params.set("SYSID_THISMAV", args.sysid)
    return cfg, params


def parse_args(argv: list[str] | None = None,
               parser: argparse.ArgumentParser | None = None) -> argparse.Namespace:
    """Parse the command line and fill the options not given from ``--profile``'s table."""
    return apply_profile((parser or build_parser()).parse_args(argv))


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parse_args(argv, parser)
    logging.basicConfig(level=args.log_level, format="lqd-sitl %(levelname)s %(message)s",
                        stream=sys.stderr)
    if args.follow is not None:
        return _follow(parser, args)
    emu: Emulator | FirmwareLoop
    try:
        if args.firmware is not None:
            fw_cfg = build_firmware(args)
        else:
            cfg, params = build(args)
        cam_opts = camera_options(args)
    except (ParamError, PhysicsConfigError, EmulatorConfigError, FirmwareError,
            ValueError) as exc:
        parser.error(str(exc))
    try:
        renderer = make_renderer(args)
        emu = FirmwareLoop(fw_cfg, renderer) if args.firmware else Emulator(cfg, params, renderer)
    except (TransportError, FirmwareError, OSError) as exc:
        log.error("%s", exc)
        return 2
    except (TypeError, ValueError) as exc:
        log.error("camera configuration rejected: %s", exc)
        return 2

    def _stop(signum: int, _frame: Any) -> None:
        log.info("signal %d: stopping", signum)
        emu.stop()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    try:
        if renderer is not None:
            emu.start_camera(args.camera_host, args.camera_port, **cam_opts)
    except ValueError as exc:
        emu.close()
        parser.error(f"camera option rejected: {exc}")
    except OSError as exc:
        emu.close()
        log.error("cannot serve the camera on %s:%s: %s", args.camera_host, args.camera_port,
                  exc)
        return 2
    info = emu.ready_info()
    log.info("serving: %s", info)
    if info["serial_pty"]:
        print(f"serial pty: {info['serial_pty']}", flush=True)
    emu.write_ready_file()
    emu.run()
    log.info("stopped at t=%.2f s", emu.t_s)
    if isinstance(emu, FirmwareLoop) and emu.failure is not None:
        return 1
    return 0


def _follow(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    """``--follow URL``: only the camera, on an external vehicle's pose (sitl/follow.py)."""
    from . import follow

    try:
        cfg = follow.follow_config(args)
    except ValueError as exc:
        parser.error(str(exc))
    if args.no_camera:
        parser.error("--follow serves the camera: --no-camera does not go with it")
    try:
        renderer = make_renderer(args, scene=follow.scene_for(cfg))
    except (TypeError, ValueError) as exc:
        log.error("camera configuration rejected: %s", exc)
        return 2
    if renderer is None:
        log.error("--follow needs the camera (sitl.camera, sitl.http)")
        return 2
    return follow.run_follow(cfg, renderer, args.camera_host, args.camera_port)


if __name__ == "__main__":
    raise SystemExit(main())
