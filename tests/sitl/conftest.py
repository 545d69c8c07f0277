"""Fixtures for the emulator tests: start ``python -m sitl`` on free ports, connect pymavlink.

Waiting is done with named helpers that take a timeout; processes are always killed. The classes
live in ``sitl_harness.py`` so that tests import them from there, not from ``conftest`` (a name
every test folder has).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from sitl_harness import Client, Sitl, start_sitl


@pytest.fixture
def sitl_factory(tmp_path: Path) -> Iterator[Callable[..., Sitl]]:
    started: list[Sitl] = []

    def _start(*args: str) -> Sitl:
        s = start_sitl(tmp_path, *args)
        started.append(s)
        return s

    try:
        yield _start
    finally:
        for s in started:
            with contextlib.suppress(Exception):
                s.stop()


@pytest.fixture
def client_factory() -> Iterator[Callable[..., Client]]:
    made: list[Client] = []

    def _make(url: str, **kw: Any) -> Client:
        c = Client(url, **kw)
        made.append(c)
        return c

    try:
        yield _make
    finally:
        for c in made:
            with contextlib.suppress(Exception):
                c.close()
