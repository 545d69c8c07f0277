"""``kill -9`` of ``lqd-hil demo``: its emulator child ends too, frees its ports, and nothing is left
in the temporary folder."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from waiting import wait_for

pytestmark = pytest.mark.sitl

REPO = Path(__file__).resolve().parents[2]


def _ready_info(*folders: Path) -> dict[str, Any] | None:
    """The emulator's ready file, wherever the demo put it (its out folder, or a temporary
    folder below ``TMPDIR`` as it once did)."""
    for folder in folders:
        for f in folder.glob("**/sitl-ready.json"):
            with contextlib.suppress(OSError, ValueError):
                return dict(json.loads(f.read_text()))
    return None


def _running(pid: int) -> bool:
    """The process exists and is not a zombie (an exited child nobody has reaped yet)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rpartition(")")[2].split()[0] != "Z"


def _refused(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(1.0)
        try:
            s.connect(("127.0.0.1", port))
        except OSError:
            return True
    return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_killed_demo_takes_its_emulator_and_leaves_no_temporary_folder(tmp_path: Path) -> None:
    out, tmp = tmp_path / "demo", tmp_path / "tmp"
    tmp.mkdir()
    env = {**os.environ, "PYTHONPATH": str(REPO), "TMPDIR": str(tmp)}
    with (tmp_path / "demo.log").open("wb") as log:
        demo = subprocess.Popen([sys.executable, "-m", "lqd_hil.cli", "demo", "--out", str(out)],
                                stdout=log, stderr=log, env=env, cwd=tmp_path)
    emulator_pid = None
    try:
        info = wait_for(lambda: _ready_info(out, tmp), 60, "the demo's emulator to be ready")
        emulator_pid = int(info["pid"])
        ports = [int(info["tcp_port"]), int(info["camera_port"])]
        assert _running(emulator_pid) and not any(_refused(p) for p in ports)
        demo.send_signal(signal.SIGKILL)
        demo.wait(timeout=10)
        wait_for(lambda: not _running(emulator_pid), 15, "the emulator to exit after its parent")
        wait_for(lambda: all(_refused(p) for p in ports), 10, "the emulator's ports to be free")
        assert sorted(p.name for p in tmp.iterdir()) == []
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait()
        if emulator_pid is not None and _running(emulator_pid):
            os.kill(emulator_pid, signal.SIGKILL)
