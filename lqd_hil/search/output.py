"""The :class:`~lqd_hil.control.controllers.ControlOutput` of a search controller.

Search controllers plug into :class:`~lqd_hil.tick.DockingCore` like LQD and CE; they have no gain and
no lambda_ss, so ``K`` is (2, 0), ``lam_ss`` None, ``status`` ``"search"``; ``iterations`` counts the
search's iterations this tick (0 when a held plan was applied) and ``residual`` is its final
projected-gradient norm (nan for the exhaustive search).
"""

from __future__ import annotations

import math

import numpy as np

from lqd_hil.control.controllers import ControlOutput

_NO_GAIN = np.zeros((2, 0))
_NO_GAIN.setflags(write=False)


def ticks_per_section(section_s: float, dt_s: float, name: str) -> int:
    """Control ticks in one piecewise-constant section; ``section_s`` must be a multiple of dt."""
    ticks = max(1, round(section_s / dt_s))
    if abs(ticks * dt_s - section_s) > 1e-9:
        raise ValueError(f"{name} {section_s} is not a multiple of the control period {dt_s} s")
    return ticks


def control_box(delta_max_rad: float, v_max_m_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds of u = [delta, V_c] (the limits of :func:`saturate`)."""
    return np.array([-delta_max_rad, 0.0]), np.array([delta_max_rad, v_max_m_s])


def saturate(u: np.ndarray, delta_max_rad: float, v_max_m_s: float) -> np.ndarray:
    """|delta| <= delta_max, 0 <= V_c <= v_max (the same limits as LQD and CE)."""
    return np.array([min(max(float(u[0]), -delta_max_rad), delta_max_rad),
                     min(max(float(u[1]), 0.0), v_max_m_s)])


def search_output(
    u_unsat: np.ndarray,
    delta_max_rad: float,
    v_max_m_s: float,
    iterations: int = 0,
    residual: float = math.nan,
) -> ControlOutput:
    """A saturated, read-only ControlOutput for the command ``u_unsat``."""
    uu = np.array(u_unsat, dtype=float)
    u = saturate(uu, delta_max_rad, v_max_m_s)
    uu.setflags(write=False)
    u.setflags(write=False)
    return ControlOutput(
        u=u, u_unsat=uu, K=_NO_GAIN, lam_ss=None, lam_ss_source="none", status="search",
        iterations=iterations, residual=residual, max_real_eig=math.nan, feedforward_rad=0.0,
        saturated=bool(np.any(u != uu)), solver_failures=0, lam_ss_fallbacks=0,
    )
