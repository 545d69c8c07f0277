"""Failsafes end to end: the runtime against the emulator, with faults injected on the way.

Each test starts a docking from 6 m, waits until the rover is driving towards the pylon, injects
one fault and judges from the emulator (its /truth endpoint, sampled by the test, and its record):
the rover stops in time, is left in HOLD where the link allows it, and the run ends with the
right reason. Faults come from tests/e2e/faults.py (a MAVLink TCP proxy, an MJPEG relay) and the
emulator's own /occlude switch; nothing here asks the runtime what it believes.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from e2e_helpers import occlude, record, sitl_args, truth, wait_for
from faults import MavlinkProxy, MjpegRelay

from lqd_hil.config import Config
from lqd_hil.docking import Phase, Reason
from lqd_hil.flightlog.reader import FlightLog
from lqd_hil.runtime.session import EmulatorProcess, emulator

pytestmark = pytest.mark.sitl

REPO = Path(__file__).resolve().parents[2]
STOPPED_M_S = 0.05
DRIVING_M_S = 0.15
HOLD = 4
ATTITUDE, VFR_HUD, HEARTBEAT = 30, 74, 0


class TruthMonitor:
    """Samples the emulator's /truth every 50 ms in a thread: (monotonic time, truth)."""

    def __init__(self, emu: EmulatorProcess) -> None:
        self.emu = emu
        self.samples: list[tuple[float, dict[str, Any]]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="truth-monitor", daemon=True)

    def __enter__(self) -> TruthMonitor:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)

    def _run(self) -> None:
        while not self._stop.wait(0.05):
            if self.emu.proc.poll() is not None:
                return
            try:
                t = truth(self.emu)
            except OSError:
                continue
            self.samples.append((time.monotonic(), t))

    def latest(self) -> dict[str, Any] | None:
        return self.samples[-1][1] if self.samples else None

    def driving(self) -> bool:
        t = self.latest()
        return t is not None and t["speed_m_s"] > DRIVING_M_S and t["range_m"] > 2.0

    def after(self, t_mono: float) -> list[dict[str, Any]]:
        return [s for tm, s in self.samples if tm >= t_mono]

    def sim_time_at(self, t_mono: float) -> float:
        """The emulator's simulation time at a monotonic instant (nearest sample)."""
        tm, s = min(self.samples, key=lambda p: abs(p[0] - t_mono))
        return float(s["t_s"]) + (t_mono - tm)

    def stopped_by(self, t_mono: float) -> bool:
        """Sampled at least 0.5 s beyond ``t_mono`` and below the stop speed everywhere after it."""
        after = self.after(t_mono)
        return (bool(after) and self.samples[-1][0] >= t_mono + 0.5
                and all(s["speed_m_s"] < STOPPED_M_S for s in after))


@pytest.fixture
def cleanup() -> Iterator[list[Any]]:
    """Objects with ``stop()`` (proxies, relays) stopped at the end of the test."""
    items: list[Any] = []
    try:
        yield items
    finally:
        for it in reversed(items):
            it.stop()


def _track_speeds_after(rec: dict[str, Any], t_sim: float) -> list[float]:
    return [p["speed_m_s"] for p in rec["track"] if p["t_s"] >= t_sim]


def _events(log_path: Path) -> list[Any]:
    return list(FlightLog.open(log_path, warn=False).events)


def test_occluded_pylon_stops_the_rover_after_the_timeout(start_docking):
    cfg = Config()
    emu, run = start_docking(sitl_args(6.0, 21), cfg)
    with TruthMonitor(emu) as mon:
        wait_for(mon.driving, 30, "the rover driving towards the pylon")
        occlude(emu, True)
        t_occ = time.monotonic()
        out = run.join(30)
        deadline = t_occ + cfg.docking.target_lost_timeout_s + 1.0
        wait_for(lambda: mon.samples[-1][0] > deadline + 0.5, 10, "truth samples after the stop")
        assert mon.stopped_by(deadline), [s["speed_m_s"] for s in mon.after(t_occ)]
        t_deadline_sim = mon.sim_time_at(deadline)
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.TARGET_LOST), out.summary()
    rec = record(emu)
    speeds = _track_speeds_after(rec, t_deadline_sim)
    assert speeds and max(speeds) < STOPPED_M_S
    assert rec["track"][-1]["mode"] == HOLD


def _via_proxy(cleanup: list[Any], holder: dict[str, Any]) -> Any:
    def via(emu: EmulatorProcess) -> tuple[str, str]:
        proxy = MavlinkProxy(emu.tcp_port)
        cleanup.append(proxy)
        holder["proxy"] = proxy
        return proxy.url, emu.camera_url

    return via


def test_link_blackout_stops_the_rover_and_aborts_once_the_link_is_back(start_docking, cleanup):
    held: dict[str, Any] = {}
    emu, run = start_docking(sitl_args(6.0, 22), Config(), via=_via_proxy(cleanup, held))
    proxy: MavlinkProxy = held["proxy"]
    with TruthMonitor(emu) as mon:
        wait_for(mon.driving, 30, "the rover driving towards the pylon")
        proxy.blackhole = True  # radio out of range: nothing passes, sockets stay open
        t_cut = time.monotonic()
        # Only the autopilot can stop it now: GUIDED's 3 s setpoint timeout, then the brake.
        wait_for(lambda: mon.stopped_by(t_cut + 4.0), 15, "the rover stopped by the GUIDED timeout")
        assert run.thread is not None and run.thread.is_alive(), "runtime ended while the link was down"
        t_cut_sim = mon.sim_time_at(t_cut)
        proxy.blackhole = False
        t_back = time.monotonic()
        out = run.join(20)
        t_back_sim = mon.sim_time_at(t_back)
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.LINK_LOST), out.summary()
    assert "link back" in out.message
    rec = record(emu)
    texts = [e.get("text", "") for e in rec["events"] if e["t_s"] >= t_cut_sim]
    assert any("target not received last 3secs" in t for t in texts), texts
    # Nothing drove the rover after the cut: every setpoint that arrived since is a stop.
    later = [s for s in rec["setpoints"] if s["t_s"] >= t_cut_sim + 0.2]
    assert later and all(s["thrust"] == 0.0 for s in later)
    holds = [e for e in rec["events"] if e.get("to") == HOLD and e["t_s"] >= t_back_sim - 0.2]
    assert holds, "HOLD not requested once the link was back"
    assert rec["track"][-1]["mode"] == HOLD


def test_pulled_cable_stops_the_rover_and_aborts_with_link_lost(start_docking, cleanup):
    held: dict[str, Any] = {}
    cfg = Config().replace(link={"connect_timeout_s": 6.0})
    emu, run = start_docking(sitl_args(6.0, 23), cfg, via=_via_proxy(cleanup, held))
    proxy: MavlinkProxy = held["proxy"]
    with TruthMonitor(emu) as mon:
        wait_for(mon.driving, 30, "the rover driving towards the pylon")
        proxy.close_all()  # TCP connection closed, reconnects refused
        t_cut = time.monotonic()
        wait_for(lambda: mon.stopped_by(t_cut + 4.0), 15, "the rover stopped by the GUIDED timeout")
        out = run.join(20)
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.LINK_LOST), out.summary()
    assert "not back" in out.message
    assert (mon.latest() or {})["speed_m_s"] < STOPPED_M_S


def test_stale_telemetry_stops_the_rover(start_docking, cleanup):
    held: dict[str, Any] = {}
    cfg = Config()
    emu, run = start_docking(sitl_args(6.0, 24), cfg, via=_via_proxy(cleanup, held))
    proxy: MavlinkProxy = held["proxy"]
    with TruthMonitor(emu) as mon:
        wait_for(mon.driving, 30, "the rover driving towards the pylon")
        hb_before = proxy.forwarded[HEARTBEAT]
        proxy.drop_vehicle_msgids = frozenset({ATTITUDE, VFR_HUD})
        t_drop = time.monotonic()
        out = run.join(20)
        deadline = t_drop + cfg.docking.telemetry_timeout_s + 1.0
        wait_for(lambda: mon.samples[-1][0] > deadline + 0.5, 10, "truth samples after the stop")
        assert mon.stopped_by(deadline), [s["speed_m_s"] for s in mon.after(t_drop)]
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.TELEMETRY_STALE), out.summary()
    assert proxy.dropped[ATTITUDE] > 0 and proxy.dropped[VFR_HUD] > 0
    assert proxy.forwarded[HEARTBEAT] >= hb_before, "heartbeats must keep flowing"
    assert record(emu)["track"][-1]["mode"] == HOLD


def test_sigterm_sends_a_stop_before_the_process_exits(tmp_path):
    with emulator(tmp_path / "sitl", sitl_args(6.0, 25)) as emu:
        log_path = tmp_path / "flight.mcap"
        cmd = [sys.executable, "-m", "lqd_hil.cli", "run", "--connect", emu.url,
               "--camera", emu.camera_url, "--log", str(log_path), "-q"]
        env = {**os.environ, "PYTHONPATH": str(REPO)}
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
        try:
            with TruthMonitor(emu) as mon:
                wait_for(mon.driving, 40, "the rover driving towards the pylon")
                t_sig_sim = float(truth(emu)["t_s"])
                proc.send_signal(signal.SIGTERM)
                stdout, stderr = proc.communicate(timeout=20)
                t_exit = time.monotonic()
                t_exit_sim = float(truth(emu)["t_s"])
                wait_for(lambda: mon.stopped_by(t_exit + 1.0), 10, "the rover stopped")
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert proc.returncode == 9, stderr.decode()[-2000:]
        assert b"RESULT ABORTED reason=interrupted" in stdout
        rec = record(emu)
    # The last setpoint that drove came before the exit, and a stop followed it before the exit.
    # (A thrust of 0 can also occur mid-approach, when the speed command saturates at 0, so the
    # stop is the one after the last driving setpoint.)
    # Order by the record, not by t_s: the emulator stamps setpoints at its physics step, so the
    # last driving setpoint and the stop can carry the same time.
    sps = rec["setpoints"]
    last_drive = max((i for i, s in enumerate(sps) if s["thrust"] != 0.0), default=None)
    assert last_drive is not None and sps[last_drive]["t_s"] <= t_exit_sim, "drove after the exit"
    stops = [s for s in sps[last_drive + 1:] if s["thrust"] == 0.0 and s["accepted"]
             and t_sig_sim <= s["t_s"] <= t_exit_sim]
    assert stops, f"no stop setpoint between SIGTERM and exit: {rec['setpoints'][-3:]}"
    assert rec["track"][-1]["mode"] == HOLD


def test_bad_input_is_reported_and_never_leaves_the_rover_moving(start_docking, cleanup):
    """Garbage on the link and a few corrupted and wrong-size frames are reported and ridden
    out; then the camera disappears and the target-lost failsafe stops the rover."""
    held: dict[str, Any] = {}
    rng = np.random.default_rng(26)

    def via(emu: EmulatorProcess) -> tuple[str, str]:
        proxy = MavlinkProxy(emu.tcp_port)
        relay = MjpegRelay(emu.camera_url, seed=26)
        cleanup.extend([proxy, relay])
        held.update(proxy=proxy, relay=relay)
        return proxy.url, relay.url

    cfg = Config()
    emu, run = start_docking(sitl_args(6.0, 26), cfg, via=via)
    proxy: MavlinkProxy = held["proxy"]
    relay: MjpegRelay = held["relay"]
    with TruthMonitor(emu) as mon:
        wait_for(mon.driving, 30, "the rover driving towards the pylon")
        t_bad_sim = float(truth(emu)["t_s"])
        for _ in range(5):
            proxy.inject(rng.integers(0, 256, 300, dtype=np.uint8).tobytes(), "down")
            proxy.inject(rng.integers(0, 256, 300, dtype=np.uint8).tobytes(), "up")
        relay.corrupt(3)
        wait_for(lambda: relay.corrupted_sent == 3, 5, "corrupted frames sent")
        relay.wrong_size(3)
        wait_for(lambda: relay.wrong_size_sent == 3 and proxy.injected_bytes == 3000, 5,
                 "wrong-size frames and garbage sent")
        t_ok = time.monotonic() + 1.0
        wait_for(lambda: mon.samples[-1][0] > t_ok, 5, "a second of driving after the bad input")
        assert run.thread is not None and run.thread.is_alive(), "the run ended on recoverable input"
        assert mon.latest()["speed_m_s"] > STOPPED_M_S, "the rover should still be docking"
        relay.disappear()
        t_gone = time.monotonic()
        out = run.join(20)
        deadline = t_gone + cfg.docking.target_lost_timeout_s + 1.0
        wait_for(lambda: mon.samples[-1][0] > deadline + 0.5, 10, "truth samples after the stop")
        assert mon.stopped_by(deadline), [s["speed_m_s"] for s in mon.after(t_gone)]
    assert (out.phase, out.reason) == (Phase.ABORTED, Reason.TARGET_LOST), out.summary()
    rec = record(emu)
    # The controller kept commanding through the bad input (setpoints every tick, moving ones).
    window = [s for s in rec["setpoints"] if t_bad_sim <= s["t_s"] <= t_bad_sim + 1.0]
    assert len(window) >= 10 and any(s["thrust"] > 0 for s in window)
    assert rec["track"][-1]["mode"] == HOLD
    # Reported: in the flight log and in the outcome's warnings.
    events = _events(run.log_path)
    reasons = [e.reason for e in events]
    assert reasons.count("camera_invalid_frame") >= 4, reasons
    assert "camera_lost" in reasons or "camera_open_failed" in reasons, reasons
    stats = next(e.detail for e in events if e.reason == "input_stats")
    assert stats["link_bad_data"] > 0 and stats["frames_invalid"] >= 4, stats
    assert any(w.startswith("link:") for w in out.warnings), out.warnings
    assert any(w.startswith("camera:") for w in out.warnings), out.warnings
