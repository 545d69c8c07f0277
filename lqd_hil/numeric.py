"""Finite-number checks the runtime shares (the one place for them in :mod:`lqd_hil`).

Three shapes: :func:`all_finite` answers (for input that is dropped or refused quietly, such as a
telemetry field or a command argument), :func:`arrays_finite` answers for whole arrays (the
filters' check of each step's mean and square root), :func:`require_finite` raises (for an
argument that is a programming error when it is not a number). The emulator has its own
(``sitl.physics.all_finite``): it is written independently of the runtime and never imports it.
"""

from __future__ import annotations

import math
from typing import SupportsFloat

import numpy as np


def all_finite(*values: SupportsFloat) -> bool:
    """True when every value converts to a finite float; False for NaN, inf, or a non-number."""
    try:
        return all(math.isfinite(float(v)) for v in values)
    except (TypeError, ValueError, OverflowError):
        return False


def arrays_finite(*arrays: np.ndarray) -> bool:
    """True when every entry of every array is finite (``np.all(np.isfinite(a))`` without the
    wrapper of ``np.all``, which costs more than the test itself on the filters' small arrays)."""
    for a in arrays:
        if not np.isfinite(a).all():
            return False
    return True


def require_finite(name: str, value: SupportsFloat) -> float:
    """``value`` as a float; ValueError naming ``name`` when it is NaN or infinite."""
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v
