#!/usr/bin/env python3
"""Draw the data path of one control tick as ``docs/data-path.png`` (the README's diagram).

Usage (from the repository root)::

    .venv/bin/python tools/diagram.py [--out docs/data-path.png]

Boxes are the parts of the runtime, arrows what flows between them per tick; the dashed boxes are
what the rover emulator (``lqd-sitl``) stands in for in tests and demos. Needs matplotlib (the
``research`` extra, or ``./run``'s ``dev`` install).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

# name: (x centre, y centre, label, dashed = a part of the vehicle the emulator replaces)
BOXES: dict[str, tuple[float, float, str, bool]] = {
    "camera": (0.9, 3.4, "camera\nUSB webcam / MJPEG", True),
    "vision": (3.3, 3.4, "vision\npylon segmentation\n(own thread)", False),
    "estimator": (6.1, 1.9, "estimator\nsquare-root EKF/UKF", False),
    "controller": (8.9, 1.9, "controller\nLQD (CARE each tick) | CE", False),
    "link": (11.7, 1.9, "link\nSET_ATTITUDE_TARGET", False),
    "autopilot": (11.7, 0.2, "autopilot\nArduPilot Rover, GUIDED", True),
    "supervisor": (8.9, 3.6, "docking supervisor\nphases, stop zone, failsafes", False),
    "log": (6.1, 0.2, "flight log (MCAP + .tlog)\n→ replay, plot, log info", False),
}
ARROWS: list[tuple[str, str, str]] = [
    ("camera", "vision", "newest frame"),
    ("vision", "estimator", "bearing, size"),
    ("autopilot", "estimator", "heading, yaw rate,\nspeed, track"),
    ("estimator", "controller", "x̂, S"),
    ("controller", "link", "δ, V_c"),
    ("link", "autopilot", "turn rate, thrust"),
    ("supervisor", "controller", "phase"),
    ("estimator", "log", "every tick"),
]
W, H = 2.1, 0.9


def _edge(name: str, toward: str) -> tuple[float, float]:
    """The point on box ``name``'s border on the way to box ``toward``."""
    x, y = BOXES[name][:2]
    tx, ty = BOXES[toward][:2]
    dx, dy = tx - x, ty - y
    sx = (W / 2) / abs(dx) if dx else float("inf")
    sy = (H / 2) / abs(dy) if dy else float("inf")
    s = min(sx, sy)
    return x + dx * s, y + dy * s


def draw(out: Path) -> None:
    """Write the diagram to ``out`` (PNG, 1250 × 480 px)."""
    fig, ax = plt.subplots(figsize=(12.5, 4.8), dpi=100)
    ax.set_xlim(-0.3, 13.0)
    ax.set_ylim(-0.4, 4.3)
    ax.axis("off")
    for x, y, label, vehicle in BOXES.values():
        ax.add_patch(FancyBboxPatch((x - W / 2, y - H / 2), W, H, boxstyle="round,pad=0.03",
                                    facecolor="#f3f3f3" if vehicle else "#dceaf7",
                                    edgecolor="#555555", linestyle="--" if vehicle else "-"))
        ax.text(x, y, label, ha="center", va="center", fontsize=8.5)
    for a, b, label in ARROWS:
        p, q = _edge(a, b), _edge(b, a)
        ax.add_patch(FancyArrowPatch(p, q, arrowstyle="-|>", mutation_scale=12, color="#333333"))
        ax.text((p[0] + q[0]) / 2, (p[1] + q[1]) / 2, label, ha="center", va="center",
                fontsize=7.5, color="#1f4e79",
                bbox={"facecolor": "white", "edgecolor": "none", "pad": 1.0})
    ax.text(-0.1, 4.15, "One tick at controller.rate_hz (default 20 Hz).  Dashed: the vehicle "
            "(the emulator lqd-sitl in tests and demos).", fontsize=8.5, va="top")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100, metadata={"Software": None})
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("docs/data-path.png"))
    args = p.parse_args(argv)
    draw(args.out)
    print(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
