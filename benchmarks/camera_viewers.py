"""Camera stream under many viewers: what a well-behaved client still gets.

Starts ``python -m sitl`` (real time, free ports), opens ``--idle`` viewers that request the MJPEG
stream and never read it, ``--viewers`` ordinary viewers that read every frame, and one measured
client (connected first, with the ordinary viewers) that reads for ``--duration`` seconds. Prints
the measured client's frames, frame rate, longest gap between frames, the share of byte-identical
repeats, how many viewers were refused (HTTP 503), and the emulator's CPU use over the window
(from /proc). Usage:

    PYTHONPATH=. python benchmarks/camera_viewers.py [--idle 200] [--viewers 0] [--duration 10]
        [-- EMULATOR OPTIONS...]
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from sitl.mjpeg_client import MjpegReader, open_idle_viewer

REPO = Path(__file__).resolve().parents[1]


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def start_emulator(tmp: Path, extra: list[str]) -> tuple[subprocess.Popen[bytes], dict]:
    ready = tmp / "ready.json"
    cmd = [sys.executable, "-m", "sitl", "--tcp-port", "0", "--camera-port", "0",
           "--ready-file", str(ready), "--log-level", "WARNING", *extra]
    proc = subprocess.Popen(cmd, cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)))
    deadline = time.monotonic() + 30
    while not ready.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise SystemExit("emulator did not start")
        time.sleep(0.05)
    return proc, json.loads(ready.read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--idle", type=int, default=200, help="viewers that never read")
    ap.add_argument("--viewers", type=int, default=0, help="ordinary viewers that read")
    ap.add_argument("--duration", type=float, default=10.0, help="s of measurement")
    ap.add_argument("emulator_args", nargs="*", help="options passed to lqd-sitl (after --)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp_dir:
        proc, info = start_emulator(Path(tmp_dir), a.emulator_args)
        url = f"http://127.0.0.1:{info['camera_port']}/stream.mjpg"
        idle: list[socket.socket] = []
        stop = threading.Event()
        refused = 0
        readers: list[MjpegReader] = []
        try:
            for _ in range(a.viewers + 1):  # connected first, as the runtime's camera is
                r = MjpegReader(url, timeout_s=a.duration + 5.0)
                refused += r.status == 503
                readers.append(r)
            for _ in range(a.idle):
                idle.append(open_idle_viewer(url))

            def drain(r: MjpegReader) -> None:
                with contextlib.suppress(OSError, ValueError):  # ValueError: closed at the end
                    for _ in r.parts():
                        if stop.is_set():
                            return

            threads = [threading.Thread(target=drain, args=(r,), daemon=True)
                       for r in readers[1:]]
            for t in threads:
                t.start()
            time.sleep(1.0)  # the idle viewers' buffers fill
            for s in idle:  # how many of them the server refused (it answered and closed)
                s.setblocking(False)
                with contextlib.suppress(BlockingIOError, OSError):
                    if s.recv(64, socket.MSG_PEEK).startswith(b"HTTP/1.0 503"):
                        refused += 1
            measured = readers[0]
            if measured.status != 200:
                raise SystemExit(f"the measured client was refused: {measured.status}")
            cpu0, t0 = cpu_seconds(proc.pid), time.monotonic()
            times: list[float] = []
            repeats = 0
            last = b""
            for part in measured.parts():
                times.append(part.t_rx)
                repeats += part.jpeg == last
                last = part.jpeg
                if part.t_rx - t0 >= a.duration:
                    break
            cpu = (cpu_seconds(proc.pid) - cpu0) / (time.monotonic() - t0)
            gaps = [b - a_ for a_, b in itertools.pairwise(times)]
            n = len(times)
            print(f"camera_viewers: {a.idle} idle viewers, {a.viewers} reading viewers, "
                  f"{a.duration:.0f} s, emulator options {a.emulator_args or 'defaults'}")
            print(f"  measured client: {n} frames ({n / a.duration:.1f} fps), longest gap "
                  f"{max(gaps, default=float('nan')) * 1000:.0f} ms, byte-identical repeats "
                  f"{repeats}/{n}")
            print(f"  viewers refused with 503: {refused}; emulator CPU {cpu * 100:.0f} % of one "
                  f"core")
        finally:
            stop.set()
            for s in idle:
                s.close()
            for r in readers:
                r.close()
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()


if __name__ == "__main__":
    main()
