"""End-to-end fixtures: the rover emulator on free loopback ports and the runtime against it."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from e2e_helpers import Docking

from lqd_hil.config import Config
from lqd_hil.runtime.session import EmulatorProcess, emulator


@pytest.fixture
def start_docking(
    tmp_path: Path, request: pytest.FixtureRequest
) -> Iterator[Callable[..., tuple[EmulatorProcess, Docking]]]:
    """``start_docking(sitl_args, cfg=None, serial=False, firmware=False, via=None)``: emulator up,
    runtime started. ``firmware=True``: the host firmware (built once per session) is the autopilot
    (``--firmware PATH``) and the runtime connects to its pty. ``via(emu)`` (optional) returns the
    (link URL, camera URL) the runtime uses instead of the emulator's own, e.g. those of a
    fault-injecting proxy the test owns."""
    stack: list[Any] = []

    def start(
        args: list[str], cfg: Config | None = None, serial: bool = False, firmware: bool = False,
        via: Callable[[EmulatorProcess], tuple[str, str]] | None = None,
    ) -> tuple[EmulatorProcess, Docking]:
        workdir = tmp_path / f"sitl{len(stack)}"
        extra = ["--firmware", str(request.getfixturevalue("firmware_binary"))] if firmware else []
        serial = serial or firmware
        cm = emulator(workdir, [*args, *extra, *(["--serial-pty"] if serial and not firmware else [])])
        emu = cm.__enter__()
        stack.append(cm)
        url = f"serial:{emu.serial_pty}:115200" if serial else emu.url
        camera = emu.camera_url
        if via is not None:
            url, camera = via(emu)
        c = (cfg or Config()).replace(link={"url": url}, runtime={"camera": camera})
        d = Docking(emu, c, workdir / "flight.mcap").start()
        stack.append(d)
        return emu, d

    try:
        yield start
    finally:
        for item in reversed(stack):
            if isinstance(item, Docking):
                item.stop.set()
                if item.thread is not None:
                    item.thread.join(15)
            else:
                item.__exit__(None, None, None)
