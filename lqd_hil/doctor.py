"""``lqd-hil doctor``: check a rover's set-up before the first run, and say what to fix.

Each check prints one line ``OK``, ``WARN`` or ``FAIL`` with what it found, and a ``fix:`` line
for anything but OK. The checks, in order:

* ``python``, ``packages``: the interpreter and the runtime's dependencies (matplotlib, only for
  plots, is reported but not required);
* ``config``: the ``--config`` file loads (a bad one is a usage error, exit 2, as for ``run``);
* ``calibration``: ``vision.camera_file`` loads (or the default camera model is named);
* ``camera``: the camera source opens and gives one frame of the calibration's size (for an
  index on Linux, ``/dev/videoN`` must exist and be readable first);
* ``serial``: for a serial link, the device exists, is a terminal, may be opened by this user
  (else: its group, usually ``dialout``, and how to join it), is not the Pi's serial console,
  and whether it is a pseudo-terminal (an emulator or a bridge) rather than a UART;
* ``sched_fifo``: the loop's thread may run under SCHED_FIFO at ``runtime.realtime_priority``;
* ``heartbeat``, ``wp_speed``, ``gcs_failsafe``, ``steering_gains``, ``serial_ports`` (only
  with ``--connect``): the autopilot's heartbeat and the parameters that matter, read over
  MAVLink: WP_SPEED, FS_GCS_ENABLE and the GCS system id, ATC_STR_RAT_FF/P/I, and which
  SERIALn_PROTOCOL/SERIALn_BAUD carry MAVLink at the companion's baud.

Exit status: 0 when no check failed (warnings allowed), 1 when at least one failed, 2 for a usage
or configuration error (nothing is checked).
"""

from __future__ import annotations

import contextlib
import grp
import importlib.util
import os
import stat
import sys
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING

from lqd_hil import __version__
from lqd_hil.config import Config

if TYPE_CHECKING:
    from lqd_hil.link.ardupilot import ArduPilotRover
    from lqd_hil.vision.camera_model import CameraModel

#: The runtime's imports (module name, distribution) that ``pip install lqd-hil`` provides.
RUNTIME_MODULES: tuple[tuple[str, str], ...] = (
    ("numpy", "numpy"), ("scipy", "scipy"), ("pymavlink", "pymavlink"),
    ("cv2", "opencv-python-headless"), ("serial", "pyserial"), ("mcap", "mcap"),
    ("threadpoolctl", "threadpoolctl"),
)

#: ArduPilot's SERIALn_BAUD codes below 2000 are kbaud, rounded (ArduPilot's AP_SerialManager).
BAUD_CODES: dict[int, int] = {
    1: 1200, 2: 2400, 4: 4800, 9: 9600, 19: 19200, 38: 38400, 57: 57600, 100: 100000,
    111: 111100, 115: 115200, 230: 230400, 256: 256000, 460: 460800, 500: 500000, 921: 921600,
    1500: 1500000,
}

#: ArduPilot Rover's default steering-rate feed-forward; below this the rover delivers only a
#: fraction of a commanded turn rate at docking speed (docs/ardupilot.md).
MIN_STEER_FF = 1.0

#: Linux pseudo-terminal slaves (/dev/pts/N): character-device majors 136-143.
PTY_MAJORS = range(136, 144)

SERIAL_PORTS_CHECKED = range(8)  # SERIAL0 (USB) ... SERIAL7


class Status(StrEnum):
    OK = "OK"
    WARN = "WARN"
    FAIL = "FAIL"


@dataclass(frozen=True, slots=True)
class Check:
    """One check's outcome: ``name``, ``status``, what was found, and what to do (not for OK)."""

    name: str
    status: Status
    detail: str
    fix: str = ""

    def lines(self) -> list[str]:
        out = [f"{self.status.value:<4}  {self.name:<15} {self.detail}"]
        if self.fix:
            out.append(f"{'':<4}  {'':<15} fix: {self.fix}")
        return out


def _ok(name: str, detail: str) -> Check:
    return Check(name, Status.OK, detail)


def check_python() -> list[Check]:
    v = sys.version_info
    found = f"Python {v.major}.{v.minor}.{v.micro} at {sys.executable}, lqd-hil {__version__}"
    if v < (3, 11):
        return [Check("python", Status.FAIL, found, "lqd-hil needs Python 3.11 or newer")]
    return [_ok("python", found)]


def check_packages() -> list[Check]:
    missing = [dist for mod, dist in RUNTIME_MODULES if importlib.util.find_spec(mod) is None]
    if missing:
        return [Check("packages", Status.FAIL, f"missing: {', '.join(missing)}",
                      "reinstall: pip install . (in the repository) or pip install lqd-hil")]
    plots = ("matplotlib installed (plot, reproduce, demo's plots)" if importlib.util.find_spec("matplotlib")
             else "matplotlib not installed: plot, reproduce and demo's plots need the 'research' extra")
    return [_ok("packages", f"runtime dependencies present; {plots}")]


def check_calibration(cfg: Config) -> tuple[list[Check], CameraModel | None]:
    """The camera model ``run`` would use, and its check (the model is None when it fails)."""
    from lqd_hil.vision.camera_model import CameraModel, load_camera_yaml

    path = cfg.vision.camera_file
    if not path:
        cam = CameraModel.default()
        return [Check("calibration", Status.WARN,
                      f"no vision.camera_file: the default model ({cam.width}x{cam.height}, "
                      "60 deg HFOV, no distortion)",
                      "calibrate the camera and set vision.camera_file (docs/rover.md, "
                      "\"Camera calibration\")")], cam
    try:
        cam = load_camera_yaml(path)
    except Exception as exc:  # the loader's own errors name the file and the key
        return [Check("calibration", Status.FAIL, f"{path}: {exc}",
                      "write the YAML with OpenCV's cv2.FileStorage (docs/rover.md)")], None
    return [_ok("calibration", f"{path}: {cam.width}x{cam.height}, fx {cam.fx:.1f} px")], cam


def check_camera(cfg: Config, camera: CameraModel | None) -> list[Check]:
    from lqd_hil.runtime.session import camera_source

    spec = cfg.runtime.camera
    if spec.isdigit() and sys.platform.startswith("linux"):
        dev = Path(f"/dev/video{spec}")
        if not dev.exists():
            others = sorted(str(p) for p in Path("/dev").glob("video*"))
            return [Check("camera", Status.FAIL,
                          f"no camera: {dev} does not exist"
                          + (f" (there is {', '.join(others)})" if others else
                             " (no /dev/video* at all: no camera is connected)"),
                          "plug in the USB webcam and check `ls /dev/video*`, or pass --camera "
                          "SRC (an index, an MJPEG URL, a video file or an image folder)")]
        if not os.access(dev, os.R_OK | os.W_OK):
            return [_device_permission("camera", dev)]
    if camera is None:
        return [Check("camera", Status.FAIL, f"{spec}: not opened (the calibration failed)",
                      "fix the calibration first")]
    try:
        source = camera_source(cfg, camera)
        source.open()
        try:
            frame = source.read()
        finally:
            source.close()
    except Exception as exc:
        return [Check("camera", Status.FAIL, f"{spec}: {type(exc).__name__}: {exc}",
                      "check the source with `lqd-hil detect` on a saved frame, the URL in a "
                      "browser, or `v4l2-ctl --list-devices`")]
    h, w = frame.image.shape[:2]
    return [_ok("camera", f"{source.description}: one {w}x{h} frame read")]


def _device_permission(name: str, dev: Path) -> Check:
    st = dev.stat()
    try:
        group = grp.getgrgid(st.st_gid).gr_name
    except KeyError:
        group = str(st.st_gid)
    member = st.st_gid in os.getgroups() or st.st_gid == os.getgid()
    why = (f"{dev} is not readable and writable by this user (owner group {group}, mode "
           f"{stat.filemode(st.st_mode)})")
    if member:
        return Check(name, Status.FAIL, why + f"; you are in group {group}",
                     f"log out and in again if you were just added to {group}, or check the "
                     "device's udev rule")
    return Check(name, Status.FAIL, why + f"; you are not in group {group}",
                 f"sudo usermod -aG {group} $USER, then log out and in again")


def check_serial(url: str | None) -> list[Check]:
    from lqd_hil.link.connection import parse_url

    if url is None:
        return [Check("serial", Status.WARN, "not checked: no --connect given",
                      "pass the link, e.g. --connect serial:/dev/serial0:921600")]
    ep = parse_url(url)
    if ep.kind != "serial":
        return [_ok("serial", f"link {ep} is not serial: no device to check")]
    dev = Path(ep.address)
    if not dev.exists():
        return [Check("serial", Status.FAIL, f"{dev} does not exist",
                      "on a Raspberry Pi enable the UART (raspi-config: Interface Options, "
                      "Serial Port: login shell no, hardware yes) and reboot; a USB-serial "
                      "adapter or the autopilot's USB is /dev/ttyUSB0 or /dev/ttyACM0")]
    st = dev.stat()
    if not stat.S_ISCHR(st.st_mode):
        return [Check("serial", Status.FAIL, f"{dev} is not a character device (a terminal)",
                      "give the serial port's device, e.g. /dev/serial0")]
    if not os.access(dev, os.R_OK | os.W_OK):
        return [_device_permission("serial", dev)]
    out = []
    console = _serial_console(dev)
    if console:
        out.append(Check("serial", Status.FAIL, f"{dev} is the kernel's serial console ({console})",
                         "raspi-config: Interface Options, Serial Port: login shell no, hardware "
                         "yes; reboot"))
    if os.major(st.st_rdev) in PTY_MAJORS:
        out.append(Check("serial", Status.WARN,
                         f"{dev} is a pseudo-terminal (an emulator or a bridge), not a hardware "
                         f"UART; readable and writable, {ep.baud} baud requested",
                         "on the rover use the UART wired to the autopilot's TELEM port"))
    elif not console:
        out.append(_ok("serial", f"{dev}: a terminal, readable and writable, {ep.baud} baud"))
    return out


def _serial_console(dev: Path) -> str:
    """The ``console=`` entry of the kernel command line that names ``dev``, or ''."""
    try:
        cmdline = Path("/proc/cmdline").read_text().split()
    except OSError:
        return ""
    real = os.path.realpath(dev)
    for arg in cmdline:
        if arg.startswith("console="):
            name = arg.removeprefix("console=").split(",")[0]
            if os.path.realpath(f"/dev/{name}") == real:
                return arg
    return ""


def check_sched_fifo(priority: int) -> list[Check]:
    from lqd_hil.runtime.realtime import tick_thread_priority

    if priority == 0:
        return [Check("sched_fifo", Status.WARN, "runtime.realtime_priority is 0: normal "
                      "scheduling", "set runtime.realtime_priority (default 10) for less jitter")]
    result: list[str] = []
    fell_back: list[bool] = []

    def probe() -> None:  # in a thread of its own, as the loop's: this thread is left alone
        with tick_thread_priority(priority) as sched:
            result.append(sched.description)
            fell_back.append(sched.fell_back)

    t = threading.Thread(target=probe, name="doctor-sched-probe")
    t.start()
    t.join()
    if fell_back[0]:
        return [Check("sched_fifo", Status.WARN, result[0],
                      "run as the systemd service of docs/lqd-hil.service "
                      "(AmbientCapabilities=CAP_SYS_NICE), or as root")]
    return [_ok("sched_fifo", f"the loop's thread may run under {result[0]}")]


def check_autopilot(cfg: Config, timeout_s: float) -> list[Check]:
    """Heartbeat and parameters over ``cfg.link.url`` (the companion's system id and key)."""
    from lqd_hil.link.ardupilot import ArduPilotRover, RoverMode
    from lqd_hil.link.connection import MavlinkConnection, load_signing_key, parse_url
    from lqd_hil.link.errors import LinkError

    ep = parse_url(cfg.link.url)
    key = load_signing_key(cfg.link.signing_key_file) if cfg.link.signing_key_file else None
    try:
        conn = MavlinkConnection(ep, source_system=cfg.link.system_id, signing_key=key,
                                 link_timeout_s=cfg.link.link_timeout_s).open()
    except LinkError as exc:
        return [Check("heartbeat", Status.FAIL, str(exc), "check the URL and the device")]
    with contextlib.closing(conn):
        rover = ArduPilotRover(conn)
        try:
            hb = rover.wait_heartbeat(timeout_s)
        except LinkError as exc:
            fix = ("serial: TX and RX crossed (autopilot TX to companion RX), GND shared, the "
                   f"autopilot's SERIALn_PROTOCOL 2 and SERIALn_BAUD matching {ep.baud}"
                   if ep.kind == "serial" else "check that the autopilot serves this address")
            return [Check("heartbeat", Status.FAIL, f"{ep}: {exc}", fix)]
        mode = RoverMode(hb.custom_mode).name if hb.custom_mode in set(RoverMode) else hb.custom_mode
        out = [_ok("heartbeat", f"{ep}: ArduPilot Rover, system {hb.sysid}, mode {mode}, "
                   f"{'armed' if hb.armed else 'disarmed'}")]

        out += _param_checks(cfg, ep.baud if ep.kind == "serial" else None, ep.address, rover)
    return out


def _param_checks(cfg: Config, baud: int | None, device: str, rover: ArduPilotRover) -> list[Check]:
    from lqd_hil.link.errors import ParamUnavailable

    def read(name: str, attempts: int = 2) -> float | None:
        try:
            return rover.read_param(name, timeout_s=0.5, attempts=attempts)
        except ParamUnavailable:
            return None

    out: list[Check] = []
    try:
        params = rover.read_vehicle_params(timeout_s=0.5, attempts=2)
    except ParamUnavailable as exc:
        out.append(Check("wp_speed", Status.FAIL, str(exc),
                         "set WP_SPEED on the autopilot (the parameter file sets 1.0 m/s)"))
        params = None
    if params is not None:
        out.append(_ok("wp_speed", f"WP_SPEED {params.wp_speed_m_s:g} m/s: thrust 1 means this "
                       "speed"))
        notes = params.warnings(cfg.link.system_id)
        out += [Check("gcs_failsafe", Status.WARN, n,
                      "load firmware/ardupilot/lqd-rear-steer-companion.parm or set the "
                      "parameter named") for n in notes]
        if not notes:
            out.append(_ok("gcs_failsafe", f"FS_GCS_ENABLE {params.fs_gcs_enable}, counts the "
                           f"companion's system {cfg.link.system_id}, FS_GCS_TIMEOUT "
                           f"{params.fs_gcs_timeout_s} s"))
    gains = {n: read(n) for n in ("ATC_STR_RAT_FF", "ATC_STR_RAT_P", "ATC_STR_RAT_I")}
    shown = ", ".join(f"{n.removeprefix('ATC_STR_RAT_')} {v:g}" if v is not None else
                      f"{n.removeprefix('ATC_STR_RAT_')} unread" for n, v in gains.items())
    ff = gains["ATC_STR_RAT_FF"]
    if ff is None or ff < MIN_STEER_FF:
        out.append(Check("steering_gains", Status.WARN, f"ATC_STR_RAT {shown}: at docking speed "
                         "the rover delivers only part of a commanded turn rate",
                         "measure and raise them with firmware/tools/rate_step.py (docs/rover.md, "
                         "\"Steering gains\")"))
    else:
        out.append(_ok("steering_gains", f"ATC_STR_RAT {shown}"))
    out.append(_serial_ports(baud, device, read))
    return out


def _serial_ports(baud: int | None, device: str, read: Callable[..., float | None]) -> Check:
    found: list[str] = []
    match = False
    for n in SERIAL_PORTS_CHECKED:
        proto = read(f"SERIAL{n}_PROTOCOL", attempts=1)
        if proto is None:
            continue
        code = read(f"SERIAL{n}_BAUD", attempts=1)
        rate = None if code is None else BAUD_CODES.get(round(code), round(code))
        found.append(f"SERIAL{n} protocol {proto:g} baud {rate if rate is not None else '?'}")
        match = match or (proto == 2 and rate == baud)
    if not found:
        return Check("serial_ports", Status.WARN,
                     "the autopilot answered no SERIALn_PROTOCOL (n = 0-7)",
                     "check on the autopilot that the companion's port has SERIALn_PROTOCOL 2")
    listing = "; ".join(found)
    if baud is None:
        return _ok("serial_ports", f"{listing} (the link is not serial: baud not compared)")
    usb = "ACM" in device
    if match or usb:
        return _ok("serial_ports", f"{listing}; MAVLink 2 at the companion's {baud} baud"
                   + (" (USB: SERIAL0, baud unused)" if usb else ""))
    return Check("serial_ports", Status.WARN,
                 f"{listing}: none is MAVLink 2 (protocol 2) at the companion's {baud} baud",
                 "for TELEM2: SERIAL2_PROTOCOL 2 and SERIAL2_BAUD 921 (921600), reboot the "
                 "autopilot; or give the port's baud in --connect")


def run_checks(cfg: Config, connect: str | None, timeout_s: float,
               config_file: str | None = None) -> Iterator[Check]:
    """Every check in order (the autopilot's only with a ``connect`` URL); ``config_file`` is
    where ``cfg`` came from (None: the defaults)."""
    yield from check_python()
    yield from check_packages()
    yield _ok("config", f"{config_file} loaded" if config_file else "no --config: the defaults")
    cal, camera = check_calibration(cfg)
    yield from cal
    yield from check_camera(cfg, camera)
    yield from check_serial(connect)
    yield from check_sched_fifo(cfg.runtime.realtime_priority)
    if connect is None:
        yield Check("autopilot", Status.WARN, "not checked: no --connect given",
                    "pass the link to read the autopilot's parameters")
    else:
        yield from check_autopilot(cfg, timeout_s)


def doctor(cfg: Config, connect: str | None, timeout_s: float, out: Callable[[str], None],
           config_file: str | None = None) -> int:
    """Print every check through ``out`` and return the exit status (module doc)."""
    counts = dict.fromkeys(Status, 0)
    for check in run_checks(cfg, connect, timeout_s, config_file):
        counts[check.status] += 1
        for line in check.lines():
            out(line)
    out(f"doctor: {counts[Status.FAIL]} FAIL, {counts[Status.WARN]} WARN, {counts[Status.OK]} OK")
    return 1 if counts[Status.FAIL] else 0
