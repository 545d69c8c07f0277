"""The runtime's shared finite-number checks (lqd_hil.numeric)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lqd_hil.numeric import all_finite, require_finite


def test_all_finite_accepts_finite_numbers_of_any_type() -> None:
    assert all_finite()
    assert all_finite(0, -1.5, 1e308, np.float32(2.0), np.int64(3), True)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, np.float64("nan"), None, "x",
                                 object(), 10**400])
def test_all_finite_refuses_non_finite_and_non_numbers(bad: object) -> None:
    assert not all_finite(bad)  # type: ignore[arg-type]
    assert not all_finite(1.0, bad, 2.0)  # type: ignore[arg-type]


def test_require_finite_returns_a_float_and_names_a_bad_value() -> None:
    v = require_finite("x", np.float32(0.5))
    assert v == 0.5 and type(v) is float
    with pytest.raises(ValueError, match=r"speed_m_s must be finite, got nan"):
        require_finite("speed_m_s", math.nan)
    with pytest.raises(ValueError, match="yaw must be finite"):
        require_finite("yaw", -math.inf)
