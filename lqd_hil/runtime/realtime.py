"""Settings that keep the fixed-rate loop on time: the interpreter's and the tick thread's scheduling.

Two context managers, both restoring what they changed:

:func:`realtime_python` (the whole process, around ``Runtime.run``): the cyclic garbage collector is
frozen and off during the run: its full collections paused the tick for up to 10-15 ms of CPU (p99
of the tick's CPU time 14.6 ms with it, 5.1 ms without, in ``benchmarks/runtime_bench.py``); a run
is bounded by ``docking.max_duration_s`` and the loop's objects are freed by reference counting. The
GIL switch interval is 1 ms instead of 5 ms so that the tick thread gets the interpreter back
quickly from the link, recorder and vision-receiver threads (decoding and segmentation run in
their own process, :mod:`lqd_hil.runtime.vision_worker`).

:func:`tick_thread_priority` (the calling thread only, around the loop): on Linux the thread runs
under ``SCHED_FIFO`` at ``runtime.realtime_priority`` (1-99; 0 leaves it alone), so that the
flight recorder, the link threads or another process (the vision worker; on this machine the
emulator and its renderer) cannot delay its wake-up (loop jitter and tick wall time p99 against
the emulator on two loaded cores, with and without: docs/runtime.md#timing). The threads and
processes that exist before the loop (vision worker and its receiver, link reader, heartbeat,
recorder) keep the normal policy; threads started from the loop's
thread would inherit it, and the runtime starts none. FIFO needs root or ``CAP_SYS_NICE``
(systemd: ``CPUSchedulingPolicy=fifo`` or ``AmbientCapabilities=CAP_SYS_NICE``; or ``LimitRTPRIO``
with ``ulimit -r``); without it the loop runs under the normal policy and the reason is returned,
which the runtime writes into its result and flight log. The kernel's real-time throttling
(``/proc/sys/kernel/sched_rt_runtime_us``, 95 % by default) keeps a runaway loop from locking a core.

Under the normal policy (``runtime.realtime_priority = 0``, or FIFO refused) the thread asks for a
0.5 ms run-time slice (``TICK_SLICE_NS``; ``sched_setattr``, no privilege needed) instead of the
kernel's default (1.4 ms on this 2-core machine). Linux's EEVDF scheduler (6.6 and later; the
requested slice from 6.12) serves a task with a shorter slice earlier among those due a core, and
lets a woken task with a shorter slice pre-empt the running one, so the tick's wake-up waits less
for whatever holds the core; its share of the CPU does not change. Older kernels ignore it. The
description then reads ``"SCHED_OTHER, slice 0.5 ms"``.

:class:`ThreadSchedStat` splits a tick's wall time into its thread's CPU time, its wait for a core
and the rest (the interpreter lock): the runtime's timing samples, docs/runtime.md#timing.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import logging
import math
import os
import platform
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass

log = logging.getLogger(__name__)


@contextlib.contextmanager
def realtime_python() -> Iterator[None]:
    """The garbage collector frozen and off and a 1 ms GIL switch interval (module doc)."""
    gc.collect()
    gc.freeze()
    was_enabled = gc.isenabled()
    gc.disable()
    interval = sys.getswitchinterval()
    sys.setswitchinterval(0.001)
    try:
        yield
    finally:
        sys.setswitchinterval(interval)
        gc.unfreeze()
        if was_enabled:
            gc.enable()


@dataclass(frozen=True, slots=True)
class Scheduling:
    """What the loop's thread runs under: ``description`` (e.g. ``"SCHED_FIFO 10"``) and whether
    a requested SCHED_FIFO was not granted (``fell_back``: refused or not on this platform)."""

    description: str
    fell_back: bool = False


#: The run-time slice (ns) the loop's thread asks for under normal scheduling (module doc).
TICK_SLICE_NS = 500_000

#: ``sched_setattr`` / ``sched_getattr`` system call numbers by machine (Python has no wrapper).
_SCHED_ATTR_SYSCALLS = {"x86_64": (314, 315), "aarch64": (274, 275), "arm64": (274, 275),
                        "armv7l": (380, 381), "armv6l": (380, 381)}


class _SchedAttr(ctypes.Structure):
    """``struct sched_attr`` up to ``sched_period`` (SCHED_ATTR_SIZE_VER0, 48 bytes)."""

    _fields_ = [("size", ctypes.c_uint32), ("sched_policy", ctypes.c_uint32),
                ("sched_flags", ctypes.c_uint64), ("sched_nice", ctypes.c_int32),
                ("sched_priority", ctypes.c_uint32), ("sched_runtime", ctypes.c_uint64),
                ("sched_deadline", ctypes.c_uint64), ("sched_period", ctypes.c_uint64)]


def _set_slice(slice_ns: int) -> str | None:
    """Ask the kernel for a run-time slice of ``slice_ns`` for the calling thread under its fair
    policy, its niceness kept (0: the kernel's default slice). Returns None when done, else why
    not (not Linux, an unknown machine, a refusal)."""
    calls = _SCHED_ATTR_SYSCALLS.get(platform.machine()) if sys.platform == "linux" else None
    if calls is None:
        return f"no sched_setattr on {sys.platform}/{platform.machine()}"
    libc = ctypes.CDLL(None, use_errno=True)
    attr = _SchedAttr()
    if libc.syscall(calls[1], 0, ctypes.byref(attr), ctypes.sizeof(attr), 0) != 0:
        return f"sched_getattr: {os.strerror(ctypes.get_errno())}"
    if attr.sched_policy not in (os.SCHED_OTHER, os.SCHED_BATCH):
        return "not under a fair policy"
    attr.size = ctypes.sizeof(attr)
    attr.sched_flags = 0
    attr.sched_runtime = slice_ns
    if libc.syscall(calls[0], 0, ctypes.byref(attr), 0) != 0:
        return f"sched_setattr: {os.strerror(ctypes.get_errno())}"
    return None


@contextlib.contextmanager
def tick_thread_priority(priority: int) -> Iterator[Scheduling]:
    """Run the calling thread under SCHED_FIFO at ``priority`` (1-99) for the block; 0: unchanged.

    Yields what the thread runs under, e.g. ``"SCHED_FIFO 10"`` or ``"SCHED_OTHER (SCHED_FIFO 10
    refused: [Errno 1] Operation not permitted)"`` (``fell_back``), and restores the previous
    policy at exit.
    """
    if priority == 0:
        with _short_slice() as what:
            yield Scheduling(what)
        return
    if not hasattr(os, "sched_setscheduler"):
        yield Scheduling("SCHED_OTHER (SCHED_FIFO not available on this platform)", fell_back=True)
        return
    old_policy = os.sched_getscheduler(0)
    old_param = os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        with _short_slice() as what:
            yield Scheduling(f"{what} (SCHED_FIFO {priority} refused: {exc})", fell_back=True)
        return
    try:
        yield Scheduling(f"SCHED_FIFO {priority}")
    finally:
        try:
            os.sched_setscheduler(0, old_policy, old_param)
        except OSError as exc:  # lowering a priority is always allowed; report if it is not
            log.warning("tick thread scheduling not restored: %s", exc)


class ThreadSchedStat:
    """The calling thread's CPU time and run-queue wait, the latter from Linux's
    ``/proc/thread-self/schedstat`` (``cpu_ns runqueue_ns timeslices``; about 5 us a read).

    A tick's wall time splits into its thread's CPU time, its wait in the run queue (runnable,
    but another thread or process had the core) and the rest: blocked, which for a tick that does
    no blocking I/O is waiting for the interpreter lock (or a lock another thread holds). Open it
    in the thread it measures. Where the file does not exist (not Linux) :meth:`read` gives the
    thread's CPU time from ``time.thread_time()`` and a NaN wait.
    """

    def __init__(self) -> None:
        try:
            self._fd: int | None = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
        except OSError:
            self._fd = None

    def read(self) -> tuple[float, float]:
        """(CPU time, run-queue wait) of the thread since it started, in seconds. The CPU time is
        ``time.thread_time()``: the file's own figure for a running thread lags by up to a
        scheduler tick; its wait is exact while the thread runs (updated each time it gets a
        core)."""
        if self._fd is None:
            return time.thread_time(), math.nan
        wait_ns = os.pread(self._fd, 64, 0).split()[1]
        return time.thread_time(), int(wait_ns) * 1e-9

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


@contextlib.contextmanager
def _short_slice() -> Iterator[str]:
    """The calling thread under its fair policy with :data:`TICK_SLICE_NS` for the block (the
    kernel's default slice after it); yields the description, e.g. ``"SCHED_OTHER, slice 0.5
    ms"`` or ``"SCHED_OTHER"`` when the slice could not be set."""
    why = _set_slice(TICK_SLICE_NS) if TICK_SLICE_NS else "off"
    if why is not None:
        log.debug("tick thread slice not set: %s", why)
        yield "SCHED_OTHER"
        return
    try:
        yield f"SCHED_OTHER, slice {TICK_SLICE_NS / 1e6:g} ms"
    finally:
        _set_slice(0)
