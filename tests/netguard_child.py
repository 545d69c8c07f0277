"""Child process for the out-of-file-descriptors tests: one of the emulator's servers with only a
few file descriptors to spare.

    python tests/netguard_child.py http|mavlink SPARE

Starts the camera's HTTP server (``http``, a constant frame) or the MAVLink TCP server
(``mavlink``, polled in a loop as the emulator does) on a free loopback port, then lowers
RLIMIT_NOFILE to the descriptors open now plus SPARE, prints ``PORT <n>`` and serves until its
stdin closes. Logs go to stderr at INFO.
"""

from __future__ import annotations

import logging
import os
import resource
import sys
import threading


def main() -> None:
    kind, spare = sys.argv[1], int(sys.argv[2])
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(name)s %(message)s")
    done = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    if kind == "http":
        from sitl.http import CameraServer

        server = CameraServer("127.0.0.1", 0, lambda: b"\xff\xd8\xff\xd9", lambda: {"ok": True},
                              lambda on: None)
        server.start()
        port = server.port
    else:
        from sitl.mavlink_server import MavlinkServer

        mav = MavlinkServer(1, "127.0.0.1", 0, None, False, None, {})
        port = mav.endpoints.tcp_port or 0
    n_open = len(os.listdir("/proc/self/fd"))
    _, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (n_open + spare, hard))
    print(f"PORT {port}", flush=True)
    if kind == "http":
        done.wait()
        server.stop()
    else:
        while not done.is_set():
            mav.poll(0.1)
        mav.close()


if __name__ == "__main__":
    main()
