"""One place per concept, checked on the source: no two classes of one name, no two modules of
one name unless they play the same role in their package, the angle wrap and the finite-number
check written once per package (``lqd_hil`` and the emulator ``sitl``, which never imports it and
keeps its own on purpose: docs/frames.md)."""

from __future__ import annotations

import ast
import re
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("lqd_hil", "sitl")
#: module names that mean the same in every package that has one
SAME_ROLE = {
    "__init__.py": "the package",
    "__main__.py": "python -m",
    "cli.py": "the package's command line",
    "errors.py": "the subpackage's exceptions",
    "config.py": "configuration (lqd_hil.config the whole file, lqd_hil.vision.config its [vision] section)",
}
#: where the angle wrap and the finite check live, per package
WRAP_HOMES = {"lqd_hil/model.py", "sitl/physics.py"}
FINITE_HOMES = {"lqd_hil/numeric.py", "sitl/physics.py"}
#: a wrap to [-pi, pi) written out: (a + pi) % 2pi, remainder(a, 2pi), atan2(sin a, cos a)
INLINE_WRAP = re.compile(r"\+\s*(math|np)\.pi\)\s*%|remainder\([^)]*pi\)|(arc)?tan2\((np|math)\.sin\(")


def _sources(*dirs: str) -> list[Path]:
    return sorted(p for d in dirs for p in (ROOT / d).rglob("*.py"))


def _rel(p: Path) -> str:
    return p.relative_to(ROOT).as_posix()


def test_no_two_classes_share_a_name():
    where: dict[str, list[str]] = defaultdict(list)
    for p in _sources(*PACKAGES):
        for node in ast.parse(p.read_text(encoding="utf-8")).body:
            if isinstance(node, ast.ClassDef):
                where[node.name].append(_rel(p))
    assert {k: v for k, v in where.items() if len(v) > 1} == {}


def test_no_two_modules_share_a_name_unless_they_play_one_role():
    where: dict[str, list[str]] = defaultdict(list)
    for p in _sources(*PACKAGES):
        where[p.name].append(_rel(p))
    assert {k: v for k, v in where.items() if len(v) > 1 and k not in SAME_ROLE} == {}


def test_the_angle_wrap_is_written_once_per_package():
    found = [f"{_rel(p)}:{i}: {line.strip()}"
             for p in _sources(*PACKAGES, "benchmarks", "tools") if _rel(p) not in WRAP_HOMES
             for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
             if INLINE_WRAP.search(line)]
    assert found == []


def test_the_finite_check_is_written_once_per_package():
    defs = [(_rel(p), node.name) for p in _sources(*PACKAGES, "benchmarks")
            for node in ast.walk(ast.parse(p.read_text(encoding="utf-8")))
            if isinstance(node, ast.FunctionDef) and "finite" in node.name]
    assert {path for path, _ in defs} <= FINITE_HOMES, defs


def test_the_pattern_sees_an_inline_wrap():
    """The checks above must be able to fail: the patterns match the wraps they are for."""
    for line in ("w = (a + math.pi) % (2.0 * math.pi) - math.pi",
                 "x = np.mod(a + np.pi) % tau",
                 "d = math.remainder(a - b, 2.0 * math.pi)",
                 "e = np.arctan2(np.sin(a), np.cos(a))"):
        assert INLINE_WRAP.search(line), line
    assert not INLINE_WRAP.search("az = (yaw + self._u_az) % (2 * np.pi)")  # a [0, 2pi) index
