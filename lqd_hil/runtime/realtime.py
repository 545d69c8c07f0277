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
"""

from __future__ import annotations

import contextlib
import gc
import logging
import os
import sys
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


@contextlib.contextmanager
def tick_thread_priority(priority: int) -> Iterator[Scheduling]:
    """Run the calling thread under SCHED_FIFO at ``priority`` (1-99) for the block; 0: unchanged.

    Yields what the thread runs under, e.g. ``"SCHED_FIFO 10"`` or ``"SCHED_OTHER (SCHED_FIFO 10
    refused: [Errno 1] Operation not permitted)"`` (``fell_back``), and restores the previous
    policy at exit.
    """
    if priority == 0:
        yield Scheduling("SCHED_OTHER")
        return
    if not hasattr(os, "sched_setscheduler"):
        yield Scheduling("SCHED_OTHER (SCHED_FIFO not available on this platform)", fell_back=True)
        return
    old_policy = os.sched_getscheduler(0)
    old_param = os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        yield Scheduling(f"SCHED_OTHER (SCHED_FIFO {priority} refused: {exc})", fell_back=True)
        return
    try:
        yield Scheduling(f"SCHED_FIFO {priority}")
    finally:
        try:
            os.sched_setscheduler(0, old_policy, old_param)
        except OSError as exc:  # lowering a priority is always allowed; report if it is not
            log.warning("tick thread scheduling not restored: %s", exc)
