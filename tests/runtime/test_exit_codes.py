"""Every exit code of ``lqd-hil run`` (the README's table) produced by a run that ends that way.

Codes 0 and 3-15: the real Runtime in simulated time against the scripted world
(runtime_fakes.py), one fault each; asserted are the phase and reason of the outcome and its
``exit_code`` (``RunOutcome.exit_code``, which ``cmd_run`` returns: :func:`lqd_hil.docking.exit_code`),
and that the run ended with a stop and HOLD. The solver and estimator failures are injected at
their seams (the CARE solver, the filter's square-root factorisation) with monkeypatch. Code 1 (an
unexpected failure) and 2 (a usage or start-up error) go through the CLI. Last, the README's table
is compared with the codes the package defines, so the two cannot drift apart.

The fuller contract of each failsafe (when the stop went out, what was sent meanwhile) is in
test_runtime_failsafes.py, test_runtime_startup.py and test_runtime_telemetry.py.
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from runtime_fakes import (
    INF,
    MODE_GUIDED,
    T_FAULT_S,
    Rig,
    assert_ends_with_stop_and_hold,
    make_rig,
)

from lqd_hil.cli import main
from lqd_hil.config import Config
from lqd_hil.control import controllers
from lqd_hil.control.care import CareError
from lqd_hil.docking import EXIT_CODES, Phase, Reason, exit_code
from lqd_hil.estimation import srekf

REPO = Path(__file__).resolve().parents[2]
CFG = Config()
MonkeyPatch = pytest.MonkeyPatch


@dataclass(frozen=True)
class Case:
    name: str
    code: int
    phase: Phase
    reason: Reason
    rig: Callable[[MonkeyPatch], Rig]
    check: Callable[[Rig], None] = lambda rig: None


def _docked(rig: Rig) -> None:
    assert rig.world.range_m() < 0.5


def _not_docked(rig: Rig) -> None:
    assert rig.world.range_m() > 1.0


def _never_driven(rig: Rig) -> None:
    assert all(s.is_stop for s in rig.conn.setpoints())


def _care_fails(mp: MonkeyPatch) -> Rig:
    """The CARE has no solution from the first tick on: no gain to hold, so the controller
    commands a stop (status "stop")."""
    def failing(*_a: Any, **_k: Any) -> Any:
        raise CareError("scipy_failed", "scripted: no stabilising solution")

    mp.setattr(controllers, "solve_care", failing)
    return make_rig()


def _gain_turns_nan(mp: MonkeyPatch) -> Rig:
    """From T on, the solver returns a gain that is not finite: the command is NaN, which the
    link refuses to send (InvalidSetpoint)."""
    rig = make_rig()
    real = controllers.solve_care

    def nan_from_t(*a: Any, **k: Any) -> Any:
        res = real(*a, **k)
        return replace(res, K=np.full_like(res.K, math.nan)) if rig.world.clock.t >= T_FAULT_S else res

    mp.setattr(controllers, "solve_care", nan_from_t)
    return rig


def _filter_diverges(mp: MonkeyPatch) -> Rig:
    """From T on, the filter's square-root factorisation gives NaN: the filter's own check of
    its prediction raises EstimatorError."""
    rig = make_rig()
    real = srekf.tria_rows

    def nan_from_t(b: np.ndarray, n: int) -> np.ndarray:
        out = real(b, n)
        return np.full_like(out, math.nan) if rig.world.clock.t >= T_FAULT_S else out

    mp.setattr(srekf, "tria_rows", nan_from_t)
    return rig


def _refused_nan_command(rig: Rig) -> None:
    _driving_until_fault(rig)
    assert rig.log.first("invalid_setpoint").t_s + rig.t_run0_s >= T_FAULT_S


def _late_ticks(_mp: MonkeyPatch) -> Rig:
    rig = make_rig()
    rig.conn.stall(T_FAULT_S, CFG.runtime.max_consecutive_late + 1, 0.08)
    return rig


def _driving_until_fault(rig: Rig) -> None:
    driving = [s.t_s for s in rig.conn.setpoints() if s.is_driving]
    assert driving and driving[-1] >= T_FAULT_S - CFG.controller.dt_s, "not driving at the fault"


CASES = [
    Case("docks", 0, Phase.DOCKED, Reason.NONE, lambda mp: make_rig(), _docked),
    Case("time-limit", 3, Phase.STOPPED, Reason.TIMEOUT,
         lambda mp: make_rig(CFG.replace(docking={"max_duration_s": 2.0})), _not_docked),
    Case("occluded", 4, Phase.ABORTED, Reason.TARGET_LOST,
         lambda mp: make_rig(occluded=[(T_FAULT_S, INF)]), _driving_until_fault),
    Case("telemetry-gap", 5, Phase.ABORTED, Reason.TELEMETRY_STALE,
         lambda mp: make_rig(telemetry_gap=[(T_FAULT_S, INF)]), _driving_until_fault),
    Case("blackout", 6, Phase.ABORTED, Reason.LINK_LOST,
         lambda mp: make_rig(blackout=[(T_FAULT_S, T_FAULT_S + 5.0)]), _driving_until_fault),
    Case("care-fails", 7, Phase.ABORTED, Reason.SOLVER_FAILURE, _care_fails, _never_driven),
    Case("gain-nan", 7, Phase.ABORTED, Reason.SOLVER_FAILURE, _gain_turns_nan, _refused_nan_command),
    Case("filter-diverges", 8, Phase.ABORTED, Reason.ESTIMATOR_FAILURE, _filter_diverges,
         _driving_until_fault),
    Case("signal", 9, Phase.ABORTED, Reason.INTERRUPTED, lambda mp: make_rig(stop_at_s=T_FAULT_S),
         _driving_until_fault),
    Case("late-ticks", 10, Phase.ABORTED, Reason.DEADLINE_MISSED, _late_ticks, _driving_until_fault),
    Case("guided-refused", 11, Phase.ABORTED, Reason.AUTOPILOT_REFUSED,
         lambda mp: make_rig(CFG.replace(link={"mode_timeout_s": 0.5}),
                             refuse_modes={MODE_GUIDED: "Mode change to GUIDED failed"}),
         _never_driven),
    # A final heading square to the approach: inside the (large) stopping zone the heading hold
    # turns the rover away until the pylon is beside it.
    Case("passed-abeam", 12, Phase.STOPPED, Reason.PASSED_ABEAM,
         lambda mp: make_rig(CFG.replace(docking={"stopping_zone_m": 3.0},
                                         controller={"final_heading_deg": 90.0})), _not_docked),
    Case("impossible-speed", 13, Phase.ABORTED, Reason.TELEMETRY_IMPLAUSIBLE,
         lambda mp: make_rig(bad_speed=[(T_FAULT_S, INF, -100.0)]), _not_docked),
    Case("dock-contradicted", 14, Phase.ABORTED, Reason.ESTIMATE_INCONSISTENT,
         lambda mp: make_rig(CFG.replace(estimator={"initial_range_m": 0.6})), _not_docked),
    Case("vision-process-died", 15, Phase.ABORTED, Reason.VISION_FAILED,
         lambda mp: make_rig(vision_fail_at_s=T_FAULT_S), _driving_until_fault),
]


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c.code}-{c.name}")
def test_run_ends_with_the_exit_code_of_its_reason(case: Case, monkeypatch: MonkeyPatch) -> None:
    rig = case.rig(monkeypatch)
    out = rig.run()
    assert (out.phase, out.reason) == (case.phase, case.reason), out.summary()
    assert out.exit_code == exit_code(out.phase, out.reason) == case.code
    assert f"RESULT {case.phase} reason={case.reason} " in out.summary()
    assert_ends_with_stop_and_hold(rig.conn)
    if case.phase != Phase.DOCKED:  # the first stop at the failure's event is the last word
        t_end = rig.event_time(str(case.reason))
        sps = rig.conn.setpoints()
        first = next(i for i, sp in enumerate(sps) if sp.t_s >= t_end and sp.is_stop)
        assert all(sp.is_stop for sp in sps[first:]), sps[first:][:3]
    case.check(rig)


def test_every_runtime_code_has_its_case() -> None:
    assert {c.code for c in CASES} == set(EXIT_CODES.values())
    produced = {(c.phase, c.reason) for c in CASES}
    # (ABORTED, timeout) shares 3 with STOPPED timeout; nothing in the runtime aborts with it
    assert set(EXIT_CODES) - produced == {(Phase.ABORTED, Reason.TIMEOUT)}


def test_an_unexpected_failure_stops_the_rover_and_is_exit_code_1() -> None:
    """A bug inside the loop (here the vision raising): stop and HOLD first, then the run ends
    ABORTED with no reason of its own, which is exit code 1; the exception is not swallowed."""
    rig = make_rig(vision_raise_at_s=T_FAULT_S)
    with pytest.raises(RuntimeError, match="scripted vision failure"):
        rig.run()
    assert_ends_with_stop_and_hold(rig.conn)
    last = rig.log.events[-1]
    assert last.detail is not None and last.detail["phase"] == str(Phase.ABORTED)
    assert last.reason == str(Reason.NONE)
    assert exit_code(Phase.ABORTED, Reason.NONE) == 1


def test_cli_run_that_fails_unexpectedly_exits_1(tmp_path: Path) -> None:
    """Through the command line: an exception out of the run is a traceback and exit status 1,
    never 0 or one of the failsafe codes."""
    code = ("import sys\n"
            "import lqd_hil.runtime.session as s\n"
            "def boom(*a, **k):\n"
            "    raise RuntimeError('scripted failure inside the run')\n"
            "s.run_docking = boom\n"
            "from lqd_hil.cli import main\n"
            f"sys.exit(main(['run', '-q', '--camera', {str(tmp_path)!r}]))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, cwd=REPO, env=_env())
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert "RuntimeError: scripted failure inside the run" in proc.stderr


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(REPO)}


@pytest.mark.parametrize(
    ("args", "names"),
    [
        (["--camera", "{tmp}/no-such-camera"], "runtime.camera"),
        (["--connect", "bogus:foo"], "link.url"),
        (["--config", "{tmp}/bad.toml"], "controller.rate_hz"),
        (["--controller", "pid"], "--controller"),
    ],
    ids=["missing-camera", "bad-url", "bad-config", "bad-option"],
)
def test_usage_and_start_up_errors_are_exit_code_2(
        args: list[str], names: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "bad.toml").write_text("[controller]\nrate_hz = 1e9\n")
    argv = ["run", "-q", "--log", str(tmp_path / "run.mcap")]
    argv += [a.format(tmp=tmp_path) for a in args]
    if "--camera" not in args:
        argv += ["--camera", str(tmp_path)]  # an existing folder: the camera is not the error
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse's usage error
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2, err
    assert names in err
    assert not (tmp_path / "run.mcap").exists()  # nothing written


def _readme_exit_table() -> dict[int, str]:
    text = (REPO / "README.md").read_text()
    start = text.index("| exit | meaning |")
    rows: dict[int, str] = {}
    for line in text[start:].splitlines()[2:]:
        m = re.match(r"\|\s*(\d+)\s*\|(.*)\|\s*$", line)
        if m is None:
            break
        rows[int(m.group(1))] = m.group(2)
    return rows


def test_readme_exit_table_lists_exactly_the_codes_the_package_defines() -> None:
    rows = _readme_exit_table()
    # 1: a run that ends without a code of its own; 2: usage and start-up errors (cli.main)
    assert sorted(rows) == sorted({1, 2, *EXIT_CODES.values()})
    assert exit_code(Phase.ABORTED, Reason.NONE) == 1 and 2 not in EXIT_CODES.values()
    for code in EXIT_CODES.values():
        # the row names the outcome as the RESULT line prints it: "ABORTED target_lost"
        names = [f"{p} {r}".replace(" none", "") for (p, r), c in EXIT_CODES.items() if c == code]
        assert any(n in rows[code] for n in names), (code, names, rows[code])
    # and no row names an outcome that has another code
    for (p, r), c in EXIT_CODES.items():
        if r != Reason.NONE:
            assert [k for k, row in rows.items() if f"{p} {r}" in row] in ([], [c]), (p, r)
