"""``python -m lqd_hil.runtime.parent_watch PARENT_PID MODULE [ARGS...]``: ``python -m MODULE
ARGS...`` that ends when the process ``PARENT_PID`` ends, however it ends (``kill -9`` included).

:func:`lqd_hil.runtime.session.emulator` starts the rover emulator this way, so an emulator never
outlives the ``lqd-hil demo`` (or test) that started it, holding its ports. Two mechanisms:

- Linux: ``prctl(PR_SET_PDEATHSIG, SIGTERM)``; the kernel sends SIGTERM when the thread that
  started this process exits. (So start it from a thread that lives as long as the child should.)
- Everywhere: a daemon thread compares ``os.getppid()`` with ``PARENT_PID`` every 0.2 s (a process
  whose parent died is re-parented) and then sends SIGTERM to this process. This also covers a
  parent that died before the prctl took effect.

SIGTERM is the module's normal stop (the emulator closes its sockets and writes its record); a
module still running 5 s after it is ended with ``os._exit(1)``. Only the standard library is used
here: nothing of lqd_hil is loaded into the emulator's process beyond this module.
"""

from __future__ import annotations

import ctypes
import os
import runpy
import signal
import sys
import threading
import time

_PR_SET_PDEATHSIG = 1
POLL_S = 0.2
GRACE_S = 5.0


def die_with_parent(parent_pid: int) -> None:
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        except (OSError, AttributeError):
            pass

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(POLL_S)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(GRACE_S)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def main(argv: list[str]) -> None:
    if len(argv) < 2 or not argv[0].isdigit():
        sys.exit("usage: python -m lqd_hil.runtime.parent_watch PARENT_PID MODULE [ARGS...]")
    parent_pid, module = int(argv[0]), argv[1]
    die_with_parent(parent_pid)
    sys.argv = [module, *argv[2:]]
    runpy.run_module(module, run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main(sys.argv[1:])
