"""Fixtures for the link tests: a fake autopilot on a free loopback port and connections to it,
always closed at the end."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest
from waiting import wait_for

from lqd_hil.link import MavlinkConnection

from .fake_autopilot import FakeAutopilot


class FakeClock:
    """A settable monotonic clock for deterministic staleness tests."""

    def __init__(self, t0: float = 1000.0) -> None:
        self.t = t0

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


@pytest.fixture
def fake() -> Iterator[FakeAutopilot]:
    f = FakeAutopilot("tcp")
    try:
        yield f
    finally:
        f.close()


@pytest.fixture
def make_conn() -> Iterator[Callable[..., MavlinkConnection]]:
    made: list[MavlinkConnection] = []

    def make(url: str, **kw: Any) -> MavlinkConnection:
        kw.setdefault("reconnect_period_s", 0.1)
        c = MavlinkConnection(url, **kw)
        made.append(c)
        return c.open()

    try:
        yield make
    finally:
        for c in made:
            c.close()


@pytest.fixture
def conn(fake: FakeAutopilot, make_conn: Callable[..., MavlinkConnection]) -> MavlinkConnection:
    c = make_conn(f"tcp:127.0.0.1:{fake.port}")
    wait_for(c.link_alive, 5.0, "the fake's heartbeat")
    return c
