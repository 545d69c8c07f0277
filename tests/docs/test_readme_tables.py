"""The README's configuration table against the code: exactly the keys ``Config`` has, each with
its default as the TOML file would spell it. (The exit-code table is checked against
``lqd_hil.docking.EXIT_CODES`` in tests/runtime/test_exit_codes.py, the value ranges against
``RANGES`` in tests/core/test_config.py, and doctor's exit codes below.)"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

from lqd_hil.config import Config, to_dict

REPO = Path(__file__).resolve().parents[2]
README = (REPO / "README.md").read_text()


def _config_rows() -> dict[str, str]:
    """key -> default cell of the table under ``| key | default | meaning |``."""
    start = README.index("| key | default | meaning |")
    rows: dict[str, str] = {}
    for line in README[start:].splitlines()[2:]:
        if not line.startswith("| `"):
            break
        keys_cell, default_cell = (c.strip() for c in line.strip("|").split("|")[:2])
        keys = re.findall(r"`([a-z_]+\.[a-z_0-9]+)`", keys_cell)
        defaults = [default_cell] if len(keys) == 1 else [d.strip() for d in default_cell.split(",")]
        assert len(defaults) == len(keys), line
        rows.update(zip(keys, defaults, strict=True))
    return rows


def _spell(value: Any) -> str:
    """A default as the table writes it: none, true/false, "text", numbers, [lists]."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_spell(v) for v in value) + "]"
    return repr(value)


def _same(cell: str, value: Any) -> bool:
    if cell == _spell(value):
        return True
    try:  # numbers written shorter than repr: 9 for 9.0, 1e-5 for 1e-05
        if isinstance(value, list | tuple):
            parts = [float(x) for x in cell.strip("[]").split(",")]
            return len(parts) == len(value) and all(math.isclose(a, float(b)) for a, b in
                                                    zip(parts, value, strict=True))
        return isinstance(value, int | float) and math.isclose(float(cell), float(value))
    except ValueError:
        return False


def test_the_config_table_has_exactly_the_keys_and_defaults_of_the_code() -> None:
    rows = _config_rows()
    code = {f"{s}.{k}": v for s, values in to_dict(Config()).items() for k, v in values.items()}
    assert sorted(rows) == sorted(code), (set(rows) ^ set(code))
    wrong = {k: (rows[k], code[k]) for k in code if not _same(rows[k], code[k])}
    assert not wrong, f"README defaults that are not the code's (README, code): {wrong}"


def test_doctors_exit_codes_are_documented_as_the_cli_returns_them(monkeypatch, tmp_path) -> None:
    """The README's doctor paragraph says 0 / 1 / 2; the command returns exactly those."""
    from lqd_hil import doctor
    from lqd_hil.cli import main

    para = README[README.index("### `lqd-hil doctor"):]
    para = " ".join(para[:para.index("\n### ")].split())
    assert ("Exit 0 when no check failed (warnings allowed), 1 when at least one check failed, 2 "
            "for a usage or configuration error") in para

    def only(*statuses: doctor.Status):
        return lambda *a: iter(doctor.Check(f"c{i}", st, "x", "y") for i, st in enumerate(statuses))

    monkeypatch.setattr(doctor, "run_checks", only(doctor.Status.OK, doctor.Status.WARN))
    assert main(["doctor"]) == 0
    monkeypatch.setattr(doctor, "run_checks", only(doctor.Status.WARN, doctor.Status.FAIL))
    assert main(["doctor"]) == 1
    assert main(["doctor", "--connect", "bogus:x"]) == 2
    (tmp_path / "bad.toml").write_text("[controller]\nrate_hz = 1e9\n")
    assert main(["doctor", "--config", str(tmp_path / "bad.toml")]) == 2
