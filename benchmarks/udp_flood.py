"""MAVLink UDP server under a flood: one-byte datagrams from many source ports.

Starts ``python -m sitl --udp-port 0`` (real time, no camera), sends one byte from each of
``--ports`` UDP sockets (in batches of 100), then prints the emulator's CPU use over the next
``--window`` seconds (from /proc) and how long a TCP client then waits for a HEARTBEAT. Usage:

    PYTHONPATH=. python benchmarks/udp_flood.py [--ports 5000] [--window 5] [-- EMULATOR OPTIONS]
"""

from __future__ import annotations

import argparse
import socket
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from camera_viewers import cpu_seconds, start_emulator


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ports", type=int, default=5000, help="source ports that send one byte")
    ap.add_argument("--window", type=float, default=5.0, help="s of CPU measurement")
    ap.add_argument("emulator_args", nargs="*", help="options passed to lqd-sitl (after --)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        proc, info = start_emulator(Path(tmp), ["--udp-port", "0", "--no-camera",
                                                *a.emulator_args])
        try:
            addr = ("127.0.0.1", info["udp_port"])
            t0 = time.monotonic()
            for base in range(0, a.ports, 100):
                socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                         for _ in range(min(100, a.ports - base))]
                for s in socks:
                    s.sendto(b"x", addr)
                for s in socks:
                    s.close()
                time.sleep(0.005)  # let the emulator read them (its socket buffer is small)
            flood_s = time.monotonic() - t0
            cpu0, t1 = cpu_seconds(proc.pid), time.monotonic()
            time.sleep(a.window)
            cpu = (cpu_seconds(proc.pid) - cpu0) / (time.monotonic() - t1)
            tcp = socket.create_connection(("127.0.0.1", info["tcp_port"]), timeout=10)
            t2 = time.monotonic()
            tcp.settimeout(10)
            first = tcp.recv(1)
            wait_ms = (time.monotonic() - t2) * 1000
            tcp.close()
            print(f"udp_flood: {a.ports} source ports x 1 byte in {flood_s:.1f} s; emulator "
                  f"options {a.emulator_args or 'defaults'}")
            print(f"  emulator CPU over the next {a.window:.0f} s: {cpu * 100:.0f} % of one core; "
                  f"a new TCP client's first byte after {wait_ms:.0f} ms "
                  f"({'ok' if first else 'closed'})")
        finally:
            proc.terminate()
            proc.wait(10)


if __name__ == "__main__":
    main()
