"""The planted-bug table of tools/mutants.py cannot rot: every edit still applies exactly once,
every test it names exists, and the tool refuses an edit whose old text is not unique."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _tool() -> ModuleType:
    spec = importlib.util.spec_from_file_location("mutants_tool", ROOT / "tools" / "mutants.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


TOOL = _tool()
MUTANTS = TOOL.MUTANTS


def test_names_are_unique_and_every_mutant_names_tests() -> None:
    names = [m.name for m in MUTANTS]
    assert len(set(names)) == len(names)
    assert all(m.tests and m.old != m.new for m in MUTANTS)


@pytest.mark.parametrize("mutant", MUTANTS, ids=lambda m: m.name)
def test_old_text_occurs_exactly_once(mutant) -> None:
    text = (ROOT / mutant.path).read_text(encoding="utf-8")
    assert text.count(mutant.old) == 1, (mutant.path, mutant.old)
    mutated = TOOL.apply(text, mutant)
    assert mutated != text and mutant.new in mutated


@pytest.mark.parametrize("mutant", MUTANTS, ids=lambda m: m.name)
def test_named_tests_exist(mutant) -> None:
    for node in mutant.tests:
        path, _, name = node.partition("::")
        func = name.split("[")[0]
        source = (ROOT / path).read_text(encoding="utf-8")
        assert f"def {func}(" in source, node


def test_apply_refuses_text_that_is_missing_or_repeated() -> None:
    m = TOOL.Mutant("x", "f.py", "a < b", "a <= b", ("t",), "what")
    assert TOOL.apply("if a < b:\n", m) == "if a <= b:\n"
    with pytest.raises(ValueError, match="0 times"):
        TOOL.apply("if a > b:\n", m)
    with pytest.raises(ValueError, match="2 times"):
        TOOL.apply("a < b and a < b\n", m)


def test_verdicts() -> None:
    run, tests = TOOL.PytestRun, ("t1", "t2")
    assert TOOL.verdict_of(run(1, frozenset(tests), ""), tests)[0] == "CAUGHT"
    assert TOOL.verdict_of(run(1, frozenset({"t1"}), ""), tests) == (
        "PARTIAL", "passed with the bug: t2")
    assert TOOL.verdict_of(run(0, frozenset(), ""), tests)[0] == "MISSED"
    assert TOOL.verdict_of(run(2, frozenset(), "collection error"), tests)[0] == "ERROR"
    assert TOOL.verdict_of(run(-1, frozenset(), "timed out"), tests)[0] == "ERROR"
