"""The loop's scheduling and interpreter settings are applied for the block and restored after."""

from __future__ import annotations

import ctypes
import gc
import os
import platform
import sys
import threading
import time

import pytest

from lqd_hil.config import Config, ConfigError
from lqd_hil.runtime import realtime
from lqd_hil.runtime.realtime import ThreadSchedStat, realtime_python, tick_thread_priority

linux_only = pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="Linux scheduling API")


def test_realtime_python_sets_and_restores() -> None:
    interval = sys.getswitchinterval()
    enabled = gc.isenabled()
    with realtime_python():
        assert not gc.isenabled()
        assert sys.getswitchinterval() == pytest.approx(0.001)
    assert gc.isenabled() == enabled
    assert sys.getswitchinterval() == interval


def test_priority_zero_keeps_the_policy(monkeypatch: pytest.MonkeyPatch) -> None:
    def fail(*_: object) -> None:
        raise AssertionError("sched_setscheduler must not be called with priority 0")

    monkeypatch.setattr(os, "sched_setscheduler", fail, raising=False)
    with tick_thread_priority(0) as what:
        assert what.description.startswith("SCHED_OTHER") and not what.fell_back


def _slice_ns() -> int:
    attr = realtime._SchedAttr()
    calls = realtime._SCHED_ATTR_SYSCALLS[platform.machine()]
    assert ctypes.CDLL(None).syscall(calls[1], 0, ctypes.byref(attr), ctypes.sizeof(attr), 0) == 0
    return int(attr.sched_runtime)


@pytest.mark.skipif(sys.platform != "linux"
                    or platform.machine() not in realtime._SCHED_ATTR_SYSCALLS,
                    reason="sched_setattr")
def test_normal_scheduling_asks_for_a_short_slice_and_gives_it_back() -> None:
    """Under the normal policy the thread runs with TICK_SLICE_NS, and its niceness and the
    kernel's default slice come back after (in a thread of its own, as the loop's)."""
    seen: dict[str, object] = {}

    def body() -> None:
        os.nice(1)  # a niceness the request must keep
        seen["before"] = (_slice_ns(), os.getpriority(os.PRIO_PROCESS, 0))
        with tick_thread_priority(0) as sched:
            seen["what"] = sched.description
            seen["inside"] = (_slice_ns(), os.getpriority(os.PRIO_PROCESS, 0))
        seen["after"] = (_slice_ns(), os.getpriority(os.PRIO_PROCESS, 0))

    t = threading.Thread(target=body)
    t.start()
    t.join(10)
    before = seen["before"]
    assert isinstance(before, tuple)
    if seen["what"] == "SCHED_OTHER":  # a kernel without custom slices (before 6.12)
        assert seen["inside"] == before
    else:
        assert seen["what"] == f"SCHED_OTHER, slice {realtime.TICK_SLICE_NS / 1e6:g} ms"
        assert seen["inside"] == (realtime.TICK_SLICE_NS, before[1])
    assert seen["after"] == before


def test_schedstat_splits_cpu_from_waiting() -> None:
    """A busy thread's CPU time grows with its work; a sleeping one's neither grows nor waits."""
    stat = ThreadSchedStat()
    try:
        cpu0, wait0 = stat.read()
        t_end = time.thread_time() + 0.02
        while time.thread_time() < t_end:
            pass
        cpu1, wait1 = stat.read()
        time.sleep(0.05)
        cpu2, wait2 = stat.read()
    finally:
        stat.close()
    assert cpu1 - cpu0 >= 0.02
    assert cpu2 - cpu1 < 0.01  # asleep: no CPU
    if sys.platform == "linux":
        assert 0.0 <= wait1 - wait0 and 0.0 <= wait2 - wait1 < 0.05


@linux_only
def test_refused_fifo_falls_back_and_says_why(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*_: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    before = os.sched_getscheduler(0)
    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    with tick_thread_priority(10) as sched:
        what = sched.description
        assert sched.fell_back
        assert what.startswith("SCHED_OTHER") and "(SCHED_FIFO 10 refused" in what
        assert "not permitted" in what
        assert os.sched_getscheduler(0) == before


@linux_only
def test_fifo_applies_to_this_thread_only_and_is_restored() -> None:
    """Run in a fresh thread so that a failure cannot leave the test process under FIFO."""
    seen: dict[str, object] = {}

    def body() -> None:
        before = os.sched_getscheduler(0)
        with tick_thread_priority(7) as sched:
            seen["what"] = sched.description
            seen["fell_back"] = sched.fell_back
            seen["inside"] = os.sched_getscheduler(0)
            seen["param"] = os.sched_getparam(0).sched_priority
            seen["main"] = os.sched_getscheduler(main_tid)
        seen["after"] = os.sched_getscheduler(0)
        seen["before"] = before

    main_tid = threading.get_native_id()
    t = threading.Thread(target=body)
    t.start()
    t.join(10)
    if str(seen["what"]).startswith("SCHED_OTHER"):  # not root and no CAP_SYS_NICE here
        assert "refused" in str(seen["what"]) and seen["fell_back"]
        assert seen["inside"] == seen["before"]
    else:
        assert seen["what"] == "SCHED_FIFO 7" and not seen["fell_back"]
        assert seen["inside"] == os.SCHED_FIFO and seen["param"] == 7
        assert seen["main"] != os.SCHED_FIFO  # the other threads keep their policy
    assert seen["after"] == seen["before"]


@pytest.mark.parametrize("bad", [-1, 100])
def test_priority_is_validated(bad: int) -> None:
    with pytest.raises(ConfigError, match=r"runtime\.realtime_priority"):
        Config().replace(runtime={"realtime_priority": bad})
