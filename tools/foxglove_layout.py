"""Write docs/foxglove-layout.json: the Foxglove layout of a docking, live or from its log.

    .venv/bin/python tools/foxglove_layout.py            # (re)write the file
    .venv/bin/python tools/foxglove_layout.py --check    # exit 1 if the file is not up to date

The layout is the Foxglove app's layout file (Layouts, Import from file): panels by id in
``configById``, their arrangement in ``layout``, and one user script in ``userNodes``. Every panel
reads the flight log's channels (``/lqd/tick``, ``/lqd/events``, ``/camera/image``), which the live
view (``lqd-hil run --live``) serves with the same names and schemas: the layout shows the docking
as it happens and opens its ``.mcap`` afterwards. ``tests/runtime/test_live_layout.py`` checks that
the file is this script's output and that every field a panel or the script reads exists in the
channel's schema.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from lqd_hil.docking import Phase
from lqd_hil.flightlog.channels import TOPIC_EVENTS, TOPIC_IMAGE, TOPIC_TICK

LAYOUT_PATH = Path(__file__).resolve().parent.parent / "docs" / "foxglove-layout.json"

ESTIMATE_TOPIC = "/foxglove_script/lqd_estimate"
"""The user script's output: the estimate with its 1-sigma range, in degrees where angles."""

ESTIMATE_FIELDS = ("rho_m", "rho_lo_m", "rho_hi_m", "beta_deg", "beta_lo_deg", "beta_hi_deg",
                   "psi_deg", "psi_lo_deg", "psi_hi_deg", "speed_m_s", "speed_lo_m_s",
                   "speed_hi_m_s")

ESTIMATE_SCRIPT = """\
// lqd-hil: the estimate x_hat = [rho, beta, psi, V] of every tick with its 1-sigma range.
// lam is the covariance square root S (lower-triangular, row-wise: s11, s21, s22, s31, s32, s33,
// s41, s42, s43, s44), so P = S S^T and the standard deviation of state i is the norm of row i
// of S: sd_rho = |s11|, sd_beta = |(s21, s22)|, sd_psi = |(s31, s32, s33)|, sd_V = |(s41..s44)|.
// Angles in degrees. The same for the live view and for the flight log.

type Tick = { x_hat: number[]; lam: number[] };

type Output = {
  rho_m: number; rho_lo_m: number; rho_hi_m: number;
  beta_deg: number; beta_lo_deg: number; beta_hi_deg: number;
  psi_deg: number; psi_lo_deg: number; psi_hi_deg: number;
  speed_m_s: number; speed_lo_m_s: number; speed_hi_m_s: number;
};

export const inputs = ["/lqd/tick"];
export const output = "/foxglove_script/lqd_estimate";

const DEG = 180 / Math.PI;

export default function script(event: { message: Tick }): Output {
  const x = event.message.x_hat.map(Number);
  const s = event.message.lam.map(Number);
  const sd = [Math.abs(s[0]), Math.hypot(s[1], s[2]), Math.hypot(s[3], s[4], s[5]),
              Math.hypot(s[6], s[7], s[8], s[9])];
  return {
    rho_m: x[0], rho_lo_m: x[0] - sd[0], rho_hi_m: x[0] + sd[0],
    beta_deg: x[1] * DEG, beta_lo_deg: (x[1] - sd[1]) * DEG, beta_hi_deg: (x[1] + sd[1]) * DEG,
    psi_deg: x[2] * DEG, psi_lo_deg: (x[2] - sd[2]) * DEG, psi_hi_deg: (x[2] + sd[2]) * DEG,
    speed_m_s: x[3], speed_lo_m_s: x[3] - sd[3], speed_hi_m_s: x[3] + sd[3],
  };
}
"""

_BLUE, _LIGHT, _GREY, _GREEN = "#4e98e2", "#9cc4ee", "#a0a0a0", "#68e24a"
_ORANGE, _PALE, _RED = "#f5a623", "#f8cd85", "#e24a4a"


def _series(value: str, label: str, color: str, **extra: Any) -> dict[str, Any]:
    return {"value": value, "label": label, "color": color, "enabled": True,
            "timestampMethod": "receiveTime", **extra}


def _plot(title: str, paths: list[dict[str, Any]], y_label: str) -> dict[str, Any]:
    return {"title": title, "paths": paths, "showLegend": True, "legendDisplay": "floating",
            "showXAxisLabels": True, "showYAxisLabels": True, "isSynced": True,
            "xAxisVal": "timestamp", "yAxisLabel": y_label, "sidebarDimension": 240}


def _band(name: str, unit: str, label: str, color: str, light: str) -> list[dict[str, Any]]:
    """The script's estimate ``name`` and its -1 sd / +1 sd lines."""
    e = ESTIMATE_TOPIC
    return [_series(f"{e}.{name}_{unit}", f"{label} estimate", color, lineSize=2),
            _series(f"{e}.{name}_lo_{unit}", f"{label} -1 sd", light, lineStyle="dashed"),
            _series(f"{e}.{name}_hi_{unit}", f"{label} +1 sd", light, lineStyle="dashed")]


def _split(percent: float, first: Any, second: Any, direction: str = "column") -> dict[str, Any]:
    """Two panels (or splits) side by side (``row``) or one above the other (``column``)."""
    return {"direction": direction, "splitPercentage": percent, "first": first, "second": second}


def layout() -> dict[str, Any]:
    """The layout as a JSON-ready dict."""
    t, ev = TOPIC_TICK, TOPIC_EVENTS
    colours = {str(Phase.DOCKED): _GREEN, str(Phase.STOPPED): _ORANGE, str(Phase.ABORTED): _RED,
               str(Phase.APPROACH): _BLUE, str(Phase.STOPPING_ZONE): _LIGHT}
    config_by_id: dict[str, Any] = {
        "Image!lqdcamera": {"imageMode": {"imageTopic": TOPIC_IMAGE}},
        "Indicator!lqdphase": {
            "path": f"{t}.phase", "style": "background", "fontSize": 36,
            "fallbackColor": _GREY, "fallbackLabel": "waiting for ticks",
            "rules": [{"operator": "=", "rawValue": p, "color": c, "label": p}
                      for p, c in colours.items()]},
        "StateTransitions!lqdphases": {
            "paths": [{"value": f"{t}.phase", "timestampMethod": "receiveTime", "label": "tick"},
                      {"value": f"{ev}.phase", "timestampMethod": "receiveTime",
                       "label": "events"}],
            "isSynced": True},
        "RawMessages!lqdevents": {"topicPath": ev, "diffEnabled": False, "expansion": "all"},
        "Plot!lqdrange": _plot("Range estimate and 1 sd (truth: emulator runs)", [
            *_band("rho", "m", "range", _BLUE, _LIGHT),
            _series(f"{t}.truth.rho_m", "true range", _GREEN),
            _series(f"{t}.obs.range_m", "camera size range", _ORANGE, showLine=False),
        ], "m"),
        "Plot!lqdangles": _plot("Bearing and heading estimates, 1 sd (dock frame)", [
            *_band("beta", "deg", "bearing", _BLUE, _LIGHT),
            *_band("psi", "deg", "heading", _ORANGE, _PALE),
        ], "deg"),
        "Plot!lqdcommand": _plot("Command: steering (rad), speed (m/s), turn rate sent (rad/s)", [
            _series(f"{t}.u[0]", "steering delta", _BLUE),
            _series(f"{t}.u[1]", "speed command", _GREEN),
            _series(f"{t}.sent.yaw_rate_ned_rad_s", "yaw rate sent (NED)", _ORANGE),
        ], ""),
        "Plot!lqdtiming": _plot("Tick compute (ms) and Tr P", [
            _series(f"{t}.compute_ms", "compute ms", _BLUE),
            _series(f"{t}.trace_p", "Tr P", _GREY),
        ], ""),
    }
    arrangement = _split(
        45, _split(55, "Image!lqdcamera",
                   _split(30, "Indicator!lqdphase",
                          _split(35, "StateTransitions!lqdphases", "RawMessages!lqdevents"))),
        _split(35, "Plot!lqdrange",
               _split(40, "Plot!lqdangles", _split(55, "Plot!lqdcommand", "Plot!lqdtiming"))),
        direction="row")
    return {
        "configById": config_by_id,
        "globalVariables": {},
        "userNodes": {"lqd-estimate-1sd": {"name": "lqd estimate 1 sd",
                                           "sourceCode": ESTIMATE_SCRIPT}},
        "playbackConfig": {"speed": 1},
        "layout": arrangement,
    }


def render() -> str:
    return json.dumps(layout(), indent=2) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--check", action="store_true", help="exit 1 if the file is not up to date")
    args = p.parse_args(argv)
    text = render()
    if args.check:
        current = LAYOUT_PATH.read_text() if LAYOUT_PATH.exists() else ""
        if current != text:
            print(f"{LAYOUT_PATH} is not up to date: run tools/foxglove_layout.py", file=sys.stderr)
            return 1
        return 0
    LAYOUT_PATH.write_text(text)
    print(f"wrote {LAYOUT_PATH}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
