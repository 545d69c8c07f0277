"""Controllers: the augmented system of eq. 24, LQD (eqs. 31-33) and the CE/LQR baseline.

Entry point: ``make_controller(cfg).step(estimate, frozen=False) -> ControlOutput`` (see
lqd_hil.control.controllers and docs/control.md).
"""

from lqd_hil.control.care import CareError, CareResult, solve_care
from lqd_hil.control.controllers import (
    CeController,
    ControlInputError,
    ControlOutput,
    LqdController,
    make_controller,
)

__all__ = [
    "CareError",
    "CareResult",
    "CeController",
    "ControlInputError",
    "ControlOutput",
    "LqdController",
    "make_controller",
    "solve_care",
]
