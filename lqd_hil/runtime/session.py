"""``lqd-hil run`` and ``lqd-hil demo``: build the runtime from the config, run it, clean up.

``run`` docks a real rover (or anything that speaks ArduPilot Rover's MAVLink). ``demo`` starts the
rover emulator (``python -m sitl``) as a subprocess on free loopback ports, docks it, and writes the
flight log and a trajectory plot.
"""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from lqd_hil.config import Config, StartupError, ensure_folder, to_dict
from lqd_hil.flightlog.channels import tlog_path_for
from lqd_hil.flightlog.errors import FlightLogError
from lqd_hil.flightlog.writer import FlightLogWriter, WriterOptions, software_versions
from lqd_hil.link.connection import MavlinkConnection, load_signing_key, parse_url
from lqd_hil.link.errors import LinkConfigError
from lqd_hil.runtime.live import LiveView
from lqd_hil.runtime.realtime import realtime_python
from lqd_hil.runtime.runner import RunOutcome, Runtime
from lqd_hil.runtime.vision_worker import DetectionWorker
from lqd_hil.sim.montecarlo import pin_blas_threads
from lqd_hil.vision.camera_model import CameraModel, load_camera_yaml
from lqd_hil.vision.errors import VisionError
from lqd_hil.vision.sources import CameraControls, FrameSource, SourceEvent, open_source

log = logging.getLogger(__name__)
T = TypeVar("T")


@contextlib.contextmanager
def _signals_set(event: threading.Event) -> Iterator[None]:
    """SIGINT and SIGTERM set ``event`` (the loop then stops the rover before exiting)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, _frame: Any) -> None:
        log.warning("signal %d: stopping the rover", signum)
        event.set()

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _startup(key: str, what: Callable[[], T]) -> T:
    """``what()``, with a bad file, device, URL or path turned into a :class:`StartupError` that
    names ``key``: one line for the user instead of a traceback."""
    try:
        return what()
    except (VisionError, LinkConfigError, FlightLogError, OSError, ValueError) as exc:
        # ValueError: e.g. a path with a NUL character in it, which no file can have.
        raise StartupError(key, str(exc)) from None


def _open_log(cfg: Config, log_path: Path, meta: dict[str, str] | None, t0: float) -> FlightLogWriter:
    """The flight log writer; when it cannot be created, no partial file is left behind."""
    paths = [log_path, *([Path(tlog_path_for(str(log_path)))] if cfg.link.tlog else [])]
    existed = {p: p.exists() for p in paths}
    ensure_folder("--log", log_path.parent)
    try:
        return FlightLogWriter(log_path, to_dict(cfg), {"mode": "run", **(meta or {})}, t0_s=t0,
                               options=WriterOptions(tlog=cfg.link.tlog))
    except (FlightLogError, OSError) as exc:
        for p in paths:
            if not existed[p] and p.is_file():
                p.unlink()
        raise StartupError("--log", str(exc)) from None


def camera_source(cfg: Config, camera: CameraModel) -> FrameSource:
    """The unopened frame source of ``runtime.camera`` as ``run`` reads it: frames of
    ``camera``'s size, dated with ``vision.frame_latency_s``; an image folder paced at
    ``vision.folder_fps`` on the monotonic clock (the runtime's) and looped with
    ``vision.folder_loop``."""
    v = cfg.vision
    spec: int | str = int(cfg.runtime.camera) if cfg.runtime.camera.isdigit() else cfg.runtime.camera
    folder = isinstance(spec, str) and Path(spec).is_dir()
    return open_source(spec, (camera.width, camera.height),
                       fps=(v.folder_fps or None) if folder else None, loop=v.folder_loop,
                       frame_latency_s=v.frame_latency_s,
                       controls=CameraControls(exposure=v.exposure,
                                               white_balance_k=v.white_balance_k))


def run_docking(
    cfg: Config,
    log_path: Path | None,
    stop_event: threading.Event | None = None,
    meta: dict[str, str] | None = None,
    live: LiveView | None = None,
) -> RunOutcome:
    """One live docking with ``cfg.link.url`` and ``cfg.runtime.camera``; the flight log (MCAP,
    with a .tlog beside it) goes to ``log_path`` when given, and ticks, events and annotated
    frames to the live view ``live`` when given (the caller closes it).

    Raises :class:`StartupError` (nothing written or sent) when the camera calibration, the camera
    source, the signing key, the link URL or the log path cannot be used."""
    pin_blas_threads()
    stop_event = stop_event or threading.Event()
    camera_file = cfg.vision.camera_file
    camera = _startup("vision.camera_file",
                      lambda: load_camera_yaml(camera_file) if camera_file else CameraModel.default())
    _startup("runtime.camera", lambda: camera_source(cfg, camera))  # built again in the worker
    key_file = cfg.link.signing_key_file
    key = _startup("link.signing_key_file", lambda: load_signing_key(key_file) if key_file else None)
    endpoint = _startup("link.url", lambda: parse_url(cfg.link.url))
    runtime_ref: list[Runtime] = []

    def camera_event(ev: SourceEvent) -> None:
        # Camera trouble (an undecodable or wrong-size frame, the source lost or refusing to
        # open) goes into the flight log beside the ticks; the tick sees it as frames missing.
        if runtime_ref:
            kind = "info" if ev.kind == "opened" else "error"
            runtime_ref[0].report(kind, f"camera_{ev.kind}", {"message": ev.message})

    t0 = time.monotonic()
    writer = _open_log(cfg, log_path, meta, t0) if log_path is not None else None
    hook = None
    if writer is not None:
        w = writer

        def hook(direction: str, packet: bytes) -> None:
            w.write_mavlink(max(time.monotonic() - t0, 0.0), direction, packet)

    def on_frame(t_capture_s: float, frame_id: int, jpeg: bytes) -> None:
        # The vision process encodes exactly the frames this writer keeps (one in
        # frame_decimation, counted the same way); the others pass as b"" and are skipped.
        t_s = max(t_capture_s - t0, 0.0)
        if writer is not None:
            writer.write_frame(t_s, frame_id, jpeg)
        if live is not None and jpeg:
            # called on the receiver thread right after it stored this frame's sighting
            s = detector.latest()
            live.offer_frame(t_s, frame_id, jpeg,
                             s.detection if s is not None and s.frame_id == frame_id else None)

    # The frames the vision process encodes: the log's one in frame_decimation, or, for the live
    # view alone (no log, or a log without frames), the log's default decimation.
    keep = writer.options if writer is not None else WriterOptions()
    decimation = keep.frame_decimation if writer is not None else 0
    if live is not None and decimation == 0:
        decimation = WriterOptions().frame_decimation

    outcome: RunOutcome | None = None
    worker: DetectionWorker | None = None  # set once started
    conn: MavlinkConnection | None = None
    try:  # from here on the log is open: whatever happens, it is closed with a result
        detector = DetectionWorker(
            functools.partial(camera_source, cfg, camera), cfg.vision, camera,
            on_frame=on_frame if writer is not None or live is not None else None,
            on_event=camera_event, frame_decimation=decimation, jpeg_quality=keep.jpeg_quality)
        conn = MavlinkConnection(endpoint, source_system=cfg.link.system_id, signing_key=key,
                                 link_timeout_s=cfg.link.link_timeout_s, raw_hook=hook)
        runtime = Runtime(cfg, conn, detector, writer, stop_event, t0_s=t0, live=live,
                          camera=camera)
        runtime_ref.append(runtime)
        worker = detector
        detector.start()
        with _signals_set(stop_event), realtime_python():
            outcome = runtime.run()
        _report_inputs(runtime, outcome, conn, detector)
        if live is not None:
            runtime.report("info", "live_stats", live.stats().to_dict())
        return outcome
    finally:
        if worker is not None:
            worker.stop()
        if conn is not None:
            conn.close()
        if writer is not None:
            result = outcome.phase if outcome is not None else "crashed"
            reason = outcome.reason if outcome is not None else "exception"
            writer.close(str(result), str(reason))


def _report_inputs(runtime: Runtime, outcome: RunOutcome, conn: MavlinkConnection,
                   worker: DetectionWorker) -> None:
    """Bad input seen during the run (link garbage, bad frames, camera losses): one event in the
    flight log with the counts, and a warning in the outcome for each kind that occurred."""
    ls = conn.status()
    gs = worker.stats()
    detail = {"link_bad_data": ls.bad_data, "link_rejected_telemetry": ls.rejected_telemetry,
              "link_losses": ls.transport_losses, "link_reconnects": ls.reconnects,
              "frames_read": gs.frames_read, "frames_repeated": gs.frames_repeated,
              "frames_skipped": gs.frames_skipped,
              "frames_invalid": gs.invalid_frames, "camera_lost": gs.losses,
              "camera_reconnects": gs.reconnects, "frames_unsegmentable": worker.bad_frames}
    runtime.report("info", "input_stats", detail)
    if ls.bad_data:
        outcome.warnings.append(f"link: {ls.bad_data} undecodable MAVLink packets skipped")
    if ls.rejected_telemetry:
        outcome.warnings.append(f"link: {ls.rejected_telemetry} implausible telemetry messages "
                                "rejected")
    if gs.invalid_frames or worker.bad_frames:
        outcome.warnings.append(f"camera: {gs.invalid_frames + worker.bad_frames} bad frames rejected "
                                "(undecodable or wrong size)")
    if gs.losses:
        outcome.warnings.append(f"camera: source lost {gs.losses} time(s)")


@dataclass(frozen=True, slots=True)
class EmulatorProcess:
    """A running ``python -m sitl`` subprocess and where it listens (the process; the emulator
    inside it is ``sitl.emulator.Emulator``)."""

    proc: subprocess.Popen[bytes]
    tcp_port: int | None  # None with ``--firmware``: the firmware serves MAVLink on serial_pty
    camera_port: int
    serial_pty: str | None
    record: Path

    @property
    def url(self) -> str:
        if self.tcp_port is None:
            raise RuntimeError(f"the emulator serves no TCP MAVLink; use serial:{self.serial_pty}")
        return f"tcp:127.0.0.1:{self.tcp_port}"

    @property
    def camera_url(self) -> str:
        return f"http://127.0.0.1:{self.camera_port}/stream.mjpg"


class EmulatorError(RuntimeError):
    """The emulator did not start (it exited, or was not ready in time)."""


def _last_line(path: Path) -> str:
    """``": <last line of the file>"``, or "" when it has none."""
    try:
        lines = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return f": {lines[-1].strip()}" if lines else ""


@contextlib.contextmanager
def emulator(workdir: Path, args: list[str], ready_timeout_s: float = 30.0,
             own_session: bool = False) -> Iterator[EmulatorProcess]:
    """Start the emulator on free ports with ``args``; stop it (SIGTERM, then kill) at exit.
    ``own_session``: in a session of its own, so that where the kernel groups processes by session
    for scheduling (``sched_autogroup``) its CPU time is not charged to the caller's group, as
    with a real rover's autopilot and camera, which run on hardware of their own.

    ``workdir`` receives its ready file, its record (``sitl-record.json``) and its log
    (``sitl.log``). The emulator ends by itself when this process dies, even by SIGKILL
    (:mod:`lqd_hil.runtime.parent_watch`), so enter this from a thread that outlives it.
    """
    workdir.mkdir(parents=True, exist_ok=True)
    ready = workdir / "sitl-ready.json"
    record = workdir / "sitl-record.json"
    ready.unlink(missing_ok=True)
    cmd = [sys.executable, "-m", "lqd_hil.runtime.parent_watch", str(os.getpid()), "sitl",
           "--tcp-port", "0", "--camera-port", "0",
           "--ready-file", str(ready), "--record", str(record), "--log-level", "WARNING", *args]
    stderr = (workdir / "sitl.log").open("wb")
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=stderr,
                            start_new_session=own_session)
    try:
        deadline = time.monotonic() + ready_timeout_s
        while not ready.exists():
            if proc.poll() is not None:
                raise EmulatorError(f"emulator exited with {proc.returncode}"
                                    f"{_last_line(workdir / 'sitl.log')}; see {workdir / 'sitl.log'}")
            if time.monotonic() > deadline:
                raise EmulatorError(f"emulator not ready within {ready_timeout_s} s; see "
                                    f"{workdir / 'sitl.log'}")
            time.sleep(0.02)
        info = json.loads(ready.read_text())
        tcp = info["tcp_port"]
        yield EmulatorProcess(proc, None if tcp is None else int(tcp), int(info["camera_port"]),
                       info.get("serial_pty"), record)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        stderr.close()


def demo(
    cfg: Config, out: Path, sitl_args: list[str] | None = None, live: LiveView | None = None
) -> tuple[RunOutcome, Path, list[Path]]:
    """Dock the emulated rover on loopback; returns the outcome, the flight log and the plots.
    ``live``: the live view to stream the run to.

    Everything goes into ``out``: the flight log, the plots, and the emulator's files in
    ``out/emulator/`` (no temporary directory, so a killed demo leaves nothing elsewhere).
    Without matplotlib (a rover install leaves the ``research`` extra out) the rover still docks
    and the log is written; the plots list is empty."""
    ensure_folder("--out", out)
    with emulator(
        # The emulated autopilot set up as firmware/ardupilot/ recommends for a real rover: its
        # GCS failsafe (HOLD when the companion's heartbeat stops) enabled.
        out / "emulator", ["--prearm-delay", "1", "--ekf-delay", "0.5", "--param", "FS_GCS_ENABLE=1",
                           *(sitl_args or [])]
    ) as emu:
        run_cfg = cfg.replace(link={"url": emu.url}, runtime={"camera": emu.camera_url})
        log_path = out / "flight.mcap"
        outcome = run_docking(run_cfg, log_path, meta={"mode": "demo", **software_versions()},
                              live=live)
        emu.proc.send_signal(signal.SIGTERM)
        emu.proc.wait(timeout=10)
        record = json.loads(emu.record.read_text()) if emu.record.exists() else None
        pngs = demo_plots(log_path, out, record)
    return outcome, log_path, pngs


def demo_plots(log_path: Path, out: Path, record: dict[str, Any] | None) -> list[Path]:
    """The demo's plots of ``log_path`` (and the emulator's true track ``record``) into ``out``;
    none, with a warning, when matplotlib is not installed."""
    try:
        from lqd_hil.flightlog.plots import plot_log
    except ModuleNotFoundError as exc:
        if (exc.name or "").partition(".")[0] != "matplotlib":
            raise
        log.warning("no plots: matplotlib is not installed (the 'research' extra)")
        return []
    return list(plot_log(log_path, out, record))
