"""End-to-end helpers: the rover emulator on free loopback ports and the runtime against it.

Everything the tests assert comes from the emulator (its /truth endpoint and its record), never
from the runtime's own belief, so a sign or frame error in lqd_hil fails them.
"""

from __future__ import annotations

import json
import threading
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from waiting import wait_for  # noqa: F401 (the tests here import it from this module)

from lqd_hil.config import Config
from lqd_hil.runtime.runner import RunOutcome
from lqd_hil.runtime.session import EmulatorProcess, run_docking

FAST_BOOT = ["--prearm-delay", "1", "--ekf-delay", "0.5"]


#: The realism profile (docs/sitl.md) with its 30 s of arming refusals scaled down.
REALISM = ["--profile", "realism", "--prearm-gyro-delay", "0.5"]


def sitl_args(true_range_m: float, seed: int, tuning: str = "tuned", *extra: str) -> list[str]:
    """Emulator start on the centreline, ``true_range_m`` from the pylon (which is at north = 5).
    ``tuning`` "realism" is the realism profile (ArduPilot's default gains), else the ideal
    profile with those gains."""
    profile = REALISM if tuning == "realism" else ["--profile", "ideal", "--tuning", tuning]
    return [*profile, *FAST_BOOT, "--seed", str(seed), f"--start-north={5.0 - true_range_m}", *extra]


def truth(emu: EmulatorProcess) -> dict[str, Any]:
    with urllib.request.urlopen(f"http://127.0.0.1:{emu.camera_port}/truth", timeout=2) as r:
        return json.loads(r.read())


def occlude(emu: EmulatorProcess, on: bool) -> None:
    url = f"http://127.0.0.1:{emu.camera_port}/occlude?on={int(on)}"
    with urllib.request.urlopen(url, timeout=2) as r:
        assert json.loads(r.read())["occluded"] is on


def record(emu: EmulatorProcess) -> dict[str, Any]:
    """The emulator's record (written when it exits): stop it first."""
    if emu.proc.poll() is None:
        emu.proc.terminate()
        emu.proc.wait(timeout=10)
    return json.loads(emu.record.read_text())


@dataclass
class Docking:
    """A runtime running in a thread against an emulator."""

    emu: EmulatorProcess
    cfg: Config
    log_path: Path
    stop: threading.Event = field(default_factory=threading.Event)
    outcome: RunOutcome | None = None
    error: BaseException | None = None
    thread: threading.Thread | None = None

    def start(self) -> Docking:
        def target() -> None:
            try:
                self.outcome = run_docking(self.cfg, self.log_path, self.stop)
            except BaseException as exc:  # reported by join()
                self.error = exc

        self.thread = threading.Thread(target=target, name="runtime", daemon=True)
        self.thread.start()
        return self

    def join(self, timeout_s: float = 90.0) -> RunOutcome:
        assert self.thread is not None
        self.thread.join(timeout_s)
        if self.thread.is_alive():
            self.stop.set()
            self.thread.join(10)
            raise AssertionError(f"runtime did not finish within {timeout_s} s")
        if self.error is not None:
            raise self.error
        assert self.outcome is not None
        return self.outcome


