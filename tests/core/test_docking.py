"""Supervisor transitions and the result-code table."""

import math

import pytest

from lqd_hil.config import DockingConfig
from lqd_hil.docking import EXIT_CODES, Phase, Reason, abort, exit_code, start, supervise

CFG = DockingConfig()


def test_range_driven_phases():
    s = start(0.0)
    assert s.phase == Phase.APPROACH
    s = supervise(CFG, s, 1.0, 3.0)
    assert s.phase == Phase.APPROACH
    s = supervise(CFG, s, 2.0, CFG.stopping_zone_m - 0.01)
    assert s.phase == Phase.STOPPING_ZONE and s.t_phase_s == 2.0
    s = supervise(CFG, s, 3.0, CFG.stopping_zone_m - 0.02)
    assert s.phase == Phase.STOPPING_ZONE and s.t_phase_s == 2.0
    s = supervise(CFG, s, 4.0, CFG.stop_range_m - 0.01)
    assert s.phase == Phase.DOCKED
    assert supervise(CFG, s, 5.0, 4.0).phase == Phase.DOCKED  # terminal


def test_time_limit_stops():
    s = supervise(CFG, start(10.0), 10.0 + CFG.max_duration_s + 0.1, 3.0)
    assert (s.phase, s.reason) == (Phase.STOPPED, Reason.TIMEOUT)


def test_abort_is_terminal_and_keeps_first_reason():
    s = abort(start(0.0), 1.0, Reason.TARGET_LOST)
    assert s.phase == Phase.ABORTED and s.reason == Reason.TARGET_LOST
    assert abort(s, 2.0, Reason.LINK_LOST).reason == Reason.TARGET_LOST


def test_exit_codes_distinct_and_zero_only_for_docked():
    codes = {k: v for k, v in EXIT_CODES.items() if k[1] != Reason.TIMEOUT or k[0] == Phase.STOPPED}
    assert len(set(codes.values())) == len(codes)
    assert [k for k, v in EXIT_CODES.items() if v == 0] == [(Phase.DOCKED, Reason.NONE)]
    assert 2 not in EXIT_CODES.values()  # reserved for usage/config errors
    assert exit_code(Phase.DOCKED, Reason.NONE) == 0
    assert exit_code(Phase.ABORTED, Reason.NONE) == 1


@pytest.mark.parametrize("phase", list(Phase))
def test_terminal_and_moving_are_exclusive(phase):
    assert not (phase.terminal and phase.moving)


def test_stopping_zone_stops_when_the_pylon_passes_abeam():
    """A rover that misses the pylon sideways sees the line of sight swing past its side while the
    estimated range reaches a minimum above the stop range and grows again: it stops there
    instead of driving away (an emulator run drove 9 m past the pylon before this rule)."""
    from lqd_hil.config import DockingConfig
    from lqd_hil.docking import PASSED_ABEAM_RAD

    cfg = DockingConfig()
    s = supervise(cfg, start(0.0), 0.1, 0.45)
    assert s.phase == Phase.STOPPING_ZONE
    assert supervise(cfg, s, 0.3, 0.33, PASSED_ABEAM_RAD - 0.01).phase == Phase.STOPPING_ZONE
    beside = supervise(cfg, s, 0.3, 0.33, -(PASSED_ABEAM_RAD + 0.01))
    assert (beside.phase, beside.reason) == (Phase.STOPPED, Reason.PASSED_ABEAM)
    assert exit_code(beside.phase, beside.reason) == 12
    # in APPROACH the rule does not apply (the line of sight may swing while the rover swerves)
    assert supervise(cfg, start(0.0), 0.1, 3.0, PASSED_ABEAM_RAD + 0.5).phase == Phase.APPROACH


def test_stopping_zone_is_entered_at_its_range_and_not_before():
    """Closing in 1 cm a tick from 1 m: the stopping zone begins at the first estimate below
    ``stopping_zone_m`` (not at some larger range), DOCKED at the first below ``stop_range_m``."""
    s = start(0.0)
    entered = docked = None
    for i in range(100):
        rho = 1.0 - 0.01 * i - 0.005  # never exactly on a boundary
        s = supervise(CFG, s, 0.05 * i, rho)
        if s.phase == Phase.STOPPING_ZONE and entered is None:
            entered = rho
        if s.phase == Phase.DOCKED:
            docked = rho
            break
    assert entered is not None and docked is not None
    assert CFG.stopping_zone_m - 0.01 < entered < CFG.stopping_zone_m
    assert CFG.stop_range_m - 0.01 < docked < CFG.stop_range_m


def test_just_outside_the_stopping_zone_the_passed_abeam_stop_does_not_apply():
    """1 cm outside the zone a pylon beside the rover is still an approach (the stop for a pylon
    passed abeam applies inside the zone only); 1 cm inside it stops the run."""
    beside = math.radians(80.0)
    outside = supervise(CFG, start(0.0), 1.0, CFG.stopping_zone_m + 0.01, beside)
    assert outside.phase == Phase.APPROACH
    inside = supervise(CFG, outside, 2.0, CFG.stopping_zone_m - 0.01, beside)
    inside = supervise(CFG, inside, 3.0, CFG.stopping_zone_m - 0.02, beside)
    assert (inside.phase, inside.reason) == (Phase.STOPPED, Reason.PASSED_ABEAM)
