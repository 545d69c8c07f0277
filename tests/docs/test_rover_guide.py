"""Every command of the real-rover guide (docs/rover.md), run in order against the emulator over
a serial pseudo-terminal, from a fresh virtual environment with ``pip install .``.

The guide's plain ``sh`` blocks are joined into one bash script, with two substitutions: the
virtual environment ``~/lqd-venv`` becomes a temporary folder, and ``/dev/serial0`` a
pseudo-terminal with nothing behind it (a fake serial device: the install section's ``doctor``
must say that, and that there is no camera). The script runs in a copy of the repository, where
the test has put what the guide asks the user to make by hand: ``calib/`` with chessboard photos
of the emulator's camera (synthetic, of its intrinsics) and ``rover.toml`` from the guide's TOML
block. An ERR trap records every command that fails; only the install section's ``doctor`` may
(it reports the missing camera and autopilot with exit 1). The blocks marked ``rover-only``
change the Pi's system or drive the vehicle; they are listed here exactly, so a new one cannot
slip into the guide untested.

Cost: the ``pip install .`` into a fresh venv takes its dependencies from pip's cache or the
configured wheel folders (about 25 s of CPU), the ``[research]`` extra about 10 s more; the
docking itself about 25 s of real time. Marked ``slow`` and ``sitl`` (``./run test`` runs both).
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
import sys
import tomllib
from importlib.metadata import version
from pathlib import Path

import cv2
import numpy as np
import pytest
from chessboard import write_views

from lqd_hil.config import load_config

REPO = Path(__file__).resolve().parents[2]
GUIDE = REPO / "docs" / "rover.md"
BLOCK = re.compile(r"^```(\w+)([^\n]*)\n(.*?)^```", re.S | re.M)

#: The emulator's default camera (640x480, 60 deg HFOV): fx = fy = 320 / tan(30 deg).
EMULATOR_K = np.array([[554.2563, 0.0, 319.5], [0.0, 554.2563, 239.5], [0.0, 0.0, 1.0]])

#: The guide's commands that only make sense on the rover, and why they are not run here.
ROVER_ONLY = {
    "sudo apt-get install -y python3-venv git": "installs system packages",
    "cd lqd-hil": "the test already runs in a copy of the repository",
    "sudo raspi-config nonint do_serial_cons 1": "Raspberry Pi OS only",
    "sudo raspi-config nonint do_serial_hw 0": "Raspberry Pi OS only",
    "sudo usermod -aG dialout,video $USER": "changes the system's users",
    "sudo reboot": "reboots",
    "python firmware/tools/rate_step.py /dev/serial0 --baud 921600 --speed 0.3 --rates 0.05,0.1,0.2":
        "drives the rover (rehearsed against the emulator's pty)",
    "python -c \"import cv2; ok, img = cv2.VideoCapture(0).read(); cv2.imwrite('pylon.png', img)\"":
        "needs a webcam (rehearsed with the emulator's camera)",
    "lqd-hil detect pylon.png --camera camera.yaml --overlay overlay":
        "(rehearsed, the same command, on the emulator's frame)",
    "lqd-hil run --connect serial:/dev/serial0:921600 --camera 0 --config rover.toml --log runs/first.mcap":
        "drives the rover (rehearsed against the emulator's pty)",
    "sudo cp docs/lqd-hil.service /etc/systemd/system/lqd-hil.service": "installs a system service",
    "sudo systemctl daemon-reload": "systemd",
    "sudo systemctl start lqd-hil": "systemd",
    "journalctl -u lqd-hil -f": "systemd",
}


def _blocks() -> list[tuple[str, str, str]]:
    return [(lang, info.strip(), body) for lang, info, body in BLOCK.findall(GUIDE.read_text())]


def _commands(body: str) -> list[str]:
    """The block's commands, continuation lines joined."""
    return [c.strip() for c in body.replace("\\\n", " ").splitlines() if c.strip()]


def test_rover_only_commands_are_exactly_the_listed_ones() -> None:
    found = [c for lang, info, body in _blocks() if lang == "sh" and info == "rover-only"
             for c in _commands(body)]
    assert sorted(found) == sorted(ROVER_ONLY)
    infos = {info for lang, info, _ in _blocks() if lang == "sh"}
    assert infos == {"", "rover-only"}, infos


def test_the_guides_config_file_loads(tmp_path: Path) -> None:
    (toml,) = [body for lang, _, body in _blocks() if lang == "toml"]
    tomllib.loads(toml)
    fs = cv2.FileStorage(str(tmp_path / "camera.yaml"), cv2.FILE_STORAGE_WRITE)
    for key, value in (("image_width", 640), ("image_height", 480), ("camera_matrix", EMULATOR_K)):
        fs.write(key, value)
    fs.release()
    cfg_file = tmp_path / "rover.toml"
    cfg_file.write_text(toml.replace('"camera.yaml"', f'"{tmp_path / "camera.yaml"}"'))
    cfg = load_config(cfg_file)
    assert cfg.vision.pylon_height_m == 0.46


def _copy_repository(dst: Path) -> None:
    skip = shutil.ignore_patterns(".venv", ".git", "out", "__pycache__", "build", "*.egg-info",
                                  ".pytest_cache", ".mypy_cache", ".ruff_cache", ".hypothesis",
                                  "*.mcap", "*.tlog")
    shutil.copytree(REPO, dst, ignore=skip)


def _script(venv: Path, fake_serial: str) -> str:
    parts = ["set -o pipefail",
             "trap 'echo \"@@failed rc=$? :: $BASH_COMMAND\" >&2' ERR"]
    for lang, info, body in _blocks():
        if lang == "sh" and info == "":
            parts.append(body.replace("~/lqd-venv", str(venv)).replace("/dev/serial0", fake_serial))
    return "\n".join(parts) + "\n"


@pytest.mark.slow
@pytest.mark.sitl
def test_every_command_of_the_guide_against_the_emulator_over_a_pty(tmp_path: Path) -> None:
    work = tmp_path / "lqd-hil"
    _copy_repository(work)
    calib = work / "calib"
    calib.mkdir()
    write_views(calib, EMULATOR_K, (640, 480), 9, 6, 0.025, n=15, seed=7)
    (toml,) = [body for lang, _, body in _blocks() if lang == "toml"]
    (work / "rover.toml").write_text(toml)
    master, slave = os.openpty()  # the fake serial device: nothing answers on it
    fake_serial = os.ttyname(slave)
    script = work / "guide.sh"
    script.write_text(_script(tmp_path / "venv", fake_serial))
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    # the fresh venv must not fall back on this interpreter's packages
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep)
                                  if not p.startswith(str(Path(sys.prefix))))
    proc = subprocess.Popen(["bash", str(script)], cwd=work, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=600)
    finally:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, signal.SIGKILL)  # the emulator too, if the script left it
        proc.wait()
        os.close(master)
        os.close(slave)
    tail = out[-6000:]

    failed = re.findall(r"^@@failed rc=(\d+) :: (.*)$", out, re.M)
    assert failed == [("1", "lqd-hil doctor --connect serial:" + fake_serial + ":921600")], tail
    assert f"lqd-hil {version('lqd-hil')}" in out
    # the install section's doctor: every local check, no camera, the fake serial device as such
    for name in ("python", "packages", "config", "calibration", "camera", "serial", "sched_fifo",
                 "heartbeat"):
        assert re.search(rf"^(OK|WARN|FAIL)\s+{name}\s", out, re.M), (name, tail)
    assert re.search(r"^FAIL\s+camera\s+no camera: /dev/video0 does not exist", out, re.M), tail
    assert re.search(rf"^WARN\s+serial\s+{re.escape(fake_serial)} is a pseudo-terminal", out, re.M)
    assert re.search(r"^FAIL\s+heartbeat\s.*timed out after 10.0 s waiting for a vehicle HEARTBEAT",
                     out, re.M), tail
    assert "matplotlib not installed" in out  # pip install . brought only the runtime
    # the rehearsal: doctor against the emulator, detection, the docking, the log, the plots
    for name in ("camera", "heartbeat", "wp_speed", "gcs_failsafe", "serial_ports"):
        assert re.search(rf"^OK\s+{name}\s", out, re.M), (name, tail)
    assert re.search(r"^pylon\.png: detected", out, re.M), tail
    assert re.search(r"^RESULT DOCKED reason=none", out, re.M), tail
    assert re.search(r"^result\s+DOCKED", out, re.M), tail
    for f in ("camera.yaml", "overlay/pylon.overlay.png", "runs/first.mcap", "runs/first.tlog",
              "runs/first/trajectory.png", "runs/first/overview.png"):
        assert (work / f).is_file(), (f, tail)
    assert re.search(r"WP_SPEED \d", out), tail  # rate_step ran to its measurement

