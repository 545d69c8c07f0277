"""A vehicle's true track beside a flight log: the estimate's error over time (``replay --truth``).

The truth file is JSON with ``track``: a list of samples, each with ``t`` (Unix time, s, the clock
of the ticks' ``t_wall_s``), ``range_m`` (true range to the pylon, m) and optionally
``bearing_rad`` (pylon bearing from the vehicle's axis, counter-clockwise), ``dock_x``/``dock_y``
(vehicle in the dock frame, m) and ``heading_rad`` (dock frame). The emulator's camera, following
an external autopilot (docs/sitl_camera.md), writes this format.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

#: Times after the start of the approach at which errors are reported (s).
REPORT_TIMES_S = (5.0, 10.0, 15.0)


class TruthError(ValueError):
    """The truth file is missing, unreadable or not in the expected format."""


@dataclass(frozen=True, slots=True)
class Track:
    """Truth samples sorted by time: Unix time (s) and true range (m)."""

    t_unix_s: np.ndarray
    range_m: np.ndarray

    @classmethod
    def load(cls, path: str | Path) -> Track:
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
            track = data["track"]
            t = np.array([float(s["t"]) for s in track])
            r = np.array([float(s["range_m"]) for s in track])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise TruthError(f"{path}: not a truth track ({exc})") from None
        if t.size < 2 or not (np.all(np.isfinite(t)) and np.all(np.isfinite(r))):
            raise TruthError(f"{path}: a truth track needs at least two finite samples")
        order = np.argsort(t)
        return cls(t[order], r[order])

    def range_at(self, t_unix_s: np.ndarray) -> np.ndarray:
        """True range at the given Unix times (NaN outside the track)."""
        out = np.interp(t_unix_s, self.t_unix_s, self.range_m)
        out[(t_unix_s < self.t_unix_s[0]) | (t_unix_s > self.t_unix_s[-1])] = np.nan
        return out


def range_errors(t_run_s: np.ndarray, t_wall_s: np.ndarray, rho_hat: np.ndarray, track: Track,
                 t_start_s: float) -> dict[str, Any]:
    """Estimated minus true range per tick and at :data:`REPORT_TIMES_S` after ``t_start_s``."""
    truth = track.range_at(t_wall_s)
    err = rho_hat - truth
    at: dict[str, float | None] = {}
    for tt in REPORT_TIMES_S:
        i = int(np.searchsorted(t_run_s, t_start_s + tt))
        at[f"{tt:g}"] = float(err[i]) if i < err.size and math.isfinite(err[i]) else None
    finite = err[np.isfinite(err)]
    return {
        "error_m": err,
        "truth_m": truth,
        "error_at_s": at,
        "rms_m": float(np.sqrt(np.mean(finite**2))) if finite.size else None,
        "final_m": float(finite[-1]) if finite.size else None,
        "final_true_range_m": float(truth[np.isfinite(truth)][-1]) if np.isfinite(truth).any() else None,
    }
