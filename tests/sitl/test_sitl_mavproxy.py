"""Interop: MAVProxy, installed into its own temporary virtual environment, connects headless,
sees the rover and switches it to GUIDED. Marked ``interop`` (slow: it downloads MAVProxy and its
non-headless OpenCV); skipped, with the reason, only when the install fails because the package
index cannot be reached."""

from __future__ import annotations

import os
import subprocess
import sys
import time
import venv
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil

from sitl.firmware import stop_process

pytestmark = [pytest.mark.interop, pytest.mark.sitl]

OFFLINE_HINTS = ("Temporary failure in name resolution", "Network is unreachable",
                 "No matching distribution", "Could not fetch URL", "Connection refused",
                 "Max retries exceeded", "NewConnectionError")


@pytest.fixture(scope="module")
def mavproxy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    env_dir = tmp_path_factory.mktemp("mavproxy-venv")
    venv.EnvBuilder(with_pip=True, clear=True).create(env_dir)
    py = env_dir / "bin" / "python"
    r = subprocess.run([str(py), "-m", "pip", "install", "--quiet", "MAVProxy"],
                       capture_output=True, text=True, timeout=900)
    if r.returncode != 0:
        if any(h in r.stderr for h in OFFLINE_HINTS):
            pytest.skip(f"cannot install MAVProxy (offline?): {r.stderr.strip()[-300:]}")
        raise AssertionError(f"pip install MAVProxy failed:\n{r.stderr[-3000:]}")
    exe = env_dir / "bin" / "mavproxy.py"
    assert exe.exists(), "MAVProxy installed no mavproxy.py"
    return exe


def test_mavproxy_sees_rover_and_switches_to_guided(mavproxy: Path, sitl_factory,
                                                   client_factory) -> None:
    s = sitl_factory("--prearm-delay", "0", "--ekf-delay", "0")
    watcher = client_factory(s.tcp, source_system=240)
    watcher.wait_heartbeat()
    log_dir = Path(s.record_path).parent / "mavproxy"
    log_dir.mkdir()
    # headless: --daemon (no console); the mode change is MAVProxy's start-up command, run
    # once it has the vehicle's heartbeat (so it knows the Rover mode names)
    out_path = log_dir / "console.txt"
    with open(out_path, "wb") as out:
        proc = subprocess.Popen(
            [str(mavproxy), "--master", s.tcp, "--source-system", "250", "--daemon",
             "--state-basedir", str(log_dir), "--cmd", "mode GUIDED"],
            stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT, cwd=log_dir,
            env=dict(os.environ, MAVLINK20="1", DISPLAY=""))
    try:
        def console() -> str:
            return out_path.read_text(errors="replace")

        deadline = time.monotonic() + 60
        while "Detected vehicle 1:1" not in console():
            assert proc.poll() is None, f"MAVProxy exited: {console()[-2000:]}"
            assert time.monotonic() < deadline, f"MAVProxy saw no vehicle: {console()[-2000:]}"
            time.sleep(0.1)
        try:
            hb = watcher.wait_msg("HEARTBEAT", 20.0,
                                  lambda m: m.get_srcSystem() == 1 and m.custom_mode == 15)
        except AssertionError:
            msg = f"MAVProxy did not switch to GUIDED: {console()[-2000:]}"
            raise AssertionError(msg) from None
        assert hb.type == mavutil.mavlink.MAV_TYPE_GROUND_ROVER
        print(console()[-1500:], file=sys.stderr)
    finally:
        stop_process(proc, 10.0)
