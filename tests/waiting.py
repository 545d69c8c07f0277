"""The one wait-for-condition helper of the test suite (no sleeps where a condition will do)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any


class WaitTimeout(AssertionError):
    """A condition was not reached in time."""


def wait_for(
    cond: Callable[[], Any], timeout_s: float = 5.0, what: str = "condition", poll_s: float = 0.02
) -> Any:
    """Poll ``cond`` every ``poll_s`` until it returns something truthy (returned); raise
    :class:`WaitTimeout` naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = cond()
        if v:
            return v
        time.sleep(poll_s)
    raise WaitTimeout(f"timed out after {timeout_s} s waiting for {what}")
