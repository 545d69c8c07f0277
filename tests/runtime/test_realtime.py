"""The loop's scheduling and interpreter settings are applied for the block and restored after."""

from __future__ import annotations

import gc
import os
import sys
import threading

import pytest

from lqd_hil.config import Config, ConfigError
from lqd_hil.runtime.realtime import realtime_python, tick_thread_priority

linux_only = pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="Linux scheduling API")


def test_realtime_python_sets_and_restores() -> None:
    interval = sys.getswitchinterval()
    enabled = gc.isenabled()
    with realtime_python():
        assert not gc.isenabled()
        assert sys.getswitchinterval() == pytest.approx(0.001)
    assert gc.isenabled() == enabled
    assert sys.getswitchinterval() == interval


def test_priority_zero_leaves_the_thread_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    def fail(*_: object) -> None:
        raise AssertionError("sched_setscheduler must not be called with priority 0")

    monkeypatch.setattr(os, "sched_setscheduler", fail, raising=False)
    with tick_thread_priority(0) as what:
        assert what.description == "SCHED_OTHER" and not what.fell_back


@linux_only
def test_refused_fifo_falls_back_and_says_why(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*_: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    before = os.sched_getscheduler(0)
    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    with tick_thread_priority(10) as sched:
        what = sched.description
        assert sched.fell_back
        assert what.startswith("SCHED_OTHER (SCHED_FIFO 10 refused")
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
