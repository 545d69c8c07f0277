"""``demo`` on a rover install (no ``research`` extra): it docks and writes the log, and skips
the plots with a warning instead of stopping before the docking."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import pytest

from lqd_hil.runtime.session import demo_plots


def test_without_matplotlib_no_plots_and_a_warning(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    monkeypatch.delitem(sys.modules, "lqd_hil.flightlog.plots", raising=False)
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with caplog.at_level(logging.WARNING, logger="lqd_hil.runtime.session"):
        assert demo_plots(tmp_path / "flight.mcap", tmp_path, None) == []
    assert "matplotlib is not installed" in caplog.text
    assert not list(tmp_path.iterdir())


def test_another_missing_module_is_not_hidden(tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "lqd_hil.flightlog.plots", None)
    with pytest.raises(ModuleNotFoundError):
        demo_plots(tmp_path / "flight.mcap", tmp_path, None)
