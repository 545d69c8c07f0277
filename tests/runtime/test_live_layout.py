"""docs/foxglove-layout.json against the channels it reads: the file is the generator's output,
every topic and field a panel reads exists in the flight log's (and the live view's) schemas, and
the user script's 1-sd arithmetic is sqrt(diag(S S^T)) of the logged covariance square root."""

from __future__ import annotations

import json
import math
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from lqd_hil.flightlog.channels import TOPIC_TICK, channel_defs
from lqd_hil.runtime.live import LIVE_TOPICS

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tools"))

import foxglove_layout as fl  # noqa: E402

SCHEMAS = {c.topic: c.schema for c in channel_defs() if c.topic in LIVE_TOPICS}


def _paths(layout: dict[str, Any]) -> list[str]:
    """Every topic or message path a panel of the layout reads."""
    out = []
    for panel_id, cfg in layout["configById"].items():
        kind = panel_id.split("!")[0]
        if kind in ("Plot", "StateTransitions"):
            out += [p["value"] for p in cfg["paths"]]
        elif kind == "Indicator":
            out.append(cfg["path"])
        elif kind == "RawMessages":
            out.append(cfg["topicPath"])
        elif kind == "Image":
            out.append(cfg["imageMode"]["imageTopic"])
        else:
            raise AssertionError(f"panel {panel_id}: add its paths to this test")
    return out


def _resolve(schema: dict[str, Any], fields: str, path: str) -> dict[str, Any]:
    """The schema of ``fields`` (``.a.b[2]``) inside ``schema``; fails naming ``path``."""
    for name, index in re.findall(r"\.(\w+)|\[(\d+)\]", fields):
        objects = [s for s in schema.get("oneOf", [schema]) if s.get("type") in ("object", "array")]
        assert objects, f"{path}: nothing to look into before {name or index}"
        node = objects[0]
        if name:
            assert name in node.get("properties", {}), f"{path}: no field {name!r}"
            schema = node["properties"][name]
        else:
            assert node["type"] == "array" and int(index) < node["maxItems"], f"{path}: [{index}]"
            schema = node["items"]
    return schema


def test_the_layout_file_is_the_generators_output():
    assert (ROOT / "docs" / "foxglove-layout.json").read_text() == fl.render(), (
        "run: .venv/bin/python tools/foxglove_layout.py")


def test_every_path_the_layout_reads_exists_in_its_channel():
    layout = fl.layout()
    paths = _paths(layout)
    assert len(paths) >= 15
    read = set()
    for path in paths:
        if path.startswith(fl.ESTIMATE_TOPIC + "."):
            field = path[len(fl.ESTIMATE_TOPIC) + 1:]
            assert field in fl.ESTIMATE_FIELDS, path
            continue
        topic = max((t for t in SCHEMAS if path == t or path.startswith(t + ".")), key=len,
                    default=None)
        assert topic is not None, f"{path}: not a channel of the live view or the log"
        read.add(topic)
        _resolve(SCHEMAS[topic], path[len(topic):], path)
    assert read == set(LIVE_TOPICS)  # every channel the live view serves is shown


def test_the_script_reads_the_tick_channel_and_writes_what_the_plots_read():
    src = fl.ESTIMATE_SCRIPT
    assert f'export const inputs = ["{TOPIC_TICK}"];' in src
    assert f'export const output = "{fl.ESTIMATE_TOPIC}";' in src
    output_type = re.search(r"type Output = \{(.*?)\};", src, re.S)
    assert output_type is not None
    assert tuple(re.findall(r"(\w+): number", output_type.group(1))) == fl.ESTIMATE_FIELDS
    for field in re.findall(r"event\.message\.(\w+)", src):
        _resolve(SCHEMAS[TOPIC_TICK], f".{field}", field)
    assert json.loads(fl.render())["userNodes"]


def _script_figures(x_hat: list[float], lam: list[float]) -> dict[str, float]:
    """The script's return values, its expressions evaluated as written (they are Python too)."""
    src = fl.ESTIMATE_SCRIPT
    sd_expr = re.search(r"const sd = (\[.*?\]);", src, re.S)
    body = re.search(r"return \{(.*?)\};", src, re.S)
    assert sd_expr is not None and body is not None
    js_math = type("Math", (), {"abs": staticmethod(abs), "hypot": staticmethod(math.hypot),
                                "PI": math.pi})
    env: dict[str, Any] = {"Math": js_math, "x": x_hat, "s": lam}
    env["DEG"] = eval("180 / Math.PI", env)
    env["sd"] = eval(sd_expr.group(1), env)
    pairs = [p.split(":", 1) for p in body.group(1).replace("\n", " ").split(",") if p.strip()]
    return {k.strip(): eval(v, env) for k, v in pairs}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_scripts_one_sd_range_is_the_square_root_of_the_covariance_diagonal(seed):
    rng = np.random.default_rng(seed)
    s = np.tril(rng.standard_normal((4, 4))) * np.array([0.5, 0.05, 0.05, 0.02])[:, None]
    lam = [float(s[i, j]) for i in range(4) for j in range(i + 1)]  # the record's row-wise order
    x = [float(v) for v in rng.normal([5.0, 0.1, -0.2, 0.3], 0.1)]
    sd = np.sqrt(np.diag(s @ s.T))
    got = _script_figures(x, lam)
    assert tuple(got) == fl.ESTIMATE_FIELDS
    deg = 180.0 / math.pi
    want = {}
    for i, (name, unit, scale) in enumerate((("rho", "m", 1.0), ("beta", "deg", deg),
                                             ("psi", "deg", deg), ("speed", "m_s", 1.0))):
        want[f"{name}_{unit}"] = x[i] * scale
        want[f"{name}_lo_{unit}"] = (x[i] - sd[i]) * scale
        want[f"{name}_hi_{unit}"] = (x[i] + sd[i]) * scale
    assert got == pytest.approx(want, rel=1e-12, abs=1e-12)
