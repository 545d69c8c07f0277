"""Emulator profiles: named tables of defaults for individual ``lqd-sitl`` options.

``ideal`` is the emulator as it always was: the vehicle does what it is told, its sensors are
unbiased. ``realism`` reproduces what a real ArduPilot Rover SITL (4.7, default parameters)
did in recorded runs of the runtime (figures and how they were measured: docs/sitl.md,
"Realism profile"). Every entry is also an option of its own; an option given on the command
line wins over the profile.

To add an option to the profiles: give it ``default=UNSET`` (via :func:`add_profiled`) and add
one line per profile below, keyed by the option's ``dest``.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from typing import Any


class _Unset:
    """Marks an option the user did not give: the profile supplies it."""

    def __repr__(self) -> str:
        return "per --profile"


UNSET: Any = _Unset()

#: option dest -> value, one table per profile. ``None`` keeps the option's own meaning of
#: "not given" (e.g. --drive-full-speed picks by --firmware).
PROFILES: dict[str, Mapping[str, Any]] = {
    "ideal": {
        "tuning": "default",
        "prearm_delay": 10.0,
        "ekf_delay": 5.0,
        "prearm_gyro_delay": 0.0,
        "prearm_texts": "home",
        "crab_deg": 0.0,
        "gyro_bias_deg_s": 0.0,
        "gyro_delay_s": 0.0,
        "compass_noise_deg": 0.3,
        "speed_sensor_scale": 1.0,
        "steer_full_scale_deg": None,
        "steer_tau_s": 0.10,
        "drive_full_speed": None,
        "drive_deadband": 0.03,
        "speed_tau_s": 0.2,
        "speed_est_lag_s": 0.2,
        "esc_brake": "off",
        "camera_fps": 25.0,
        "camera_render_hz": None,
        "camera_latency_s": 0.0,
    },
    "realism": {
        "tuning": "default",
        "prearm_delay": 30.0,
        "ekf_delay": 0.0,
        "prearm_gyro_delay": 10.0,
        "prearm_texts": "ekf3",
        "crab_deg": -1.6,
        "gyro_bias_deg_s": 0.18,
        "gyro_delay_s": 0.06,
        "compass_noise_deg": 0.06,
        "speed_sensor_scale": 0.946,
        "steer_full_scale_deg": 48.0,
        "steer_tau_s": 0.05,
        "drive_full_speed": 40.0,
        "drive_deadband": 0.01,
        "speed_tau_s": 3.0,
        "speed_est_lag_s": 0.2,
        "esc_brake": "off",
        "camera_fps": 30.0,
        "camera_render_hz": 12.0,
        "camera_latency_s": 0.15,
    },
}
DEFAULT_PROFILE = "ideal"


def profile_help(dest: str) -> str:
    """"ideal X, realism Y" for an option's help text."""
    return ", ".join(f"{name} {table[dest]}" for name, table in PROFILES.items())


def add_profiled(group: Any, *flags: str, help: str, **kw: Any) -> argparse.Action:
    """``group.add_argument`` for an option whose default comes from the profile table."""
    action: argparse.Action = group.add_argument(*flags, default=UNSET, help=help, **kw)
    missing = [name for name, table in PROFILES.items() if action.dest not in table]
    if missing:
        raise KeyError(f"option {action.dest} has no value in profile(s) {missing}")
    action.help = f"{help} (default %(default)s: {profile_help(action.dest)})"
    return action


def apply_profile(args: argparse.Namespace) -> argparse.Namespace:
    """Fill every option the user did not give from ``args.profile``'s table (in place)."""
    try:
        table = PROFILES[args.profile]
    except KeyError:
        raise ValueError(f"unknown profile {args.profile!r}; choose one of "
                         f"{sorted(PROFILES)}") from None
    for dest, value in table.items():
        if getattr(args, dest, UNSET) is UNSET:
            setattr(args, dest, value)
    return args
