#!/usr/bin/env python3
"""Plant known bugs one at a time and check that the named tests catch each of them.

Every entry of :data:`MUTANTS` is one wrong implementation: a file, an exact piece of its text and
what to put instead, and the pytest node ids that must fail with it. For each, the tool copies the
working tree (with uncommitted changes; without .git, caches and virtual environments) to a
temporary folder, applies the one edit there (refusing unless the old text occurs exactly once),
runs the named tests with ``PYTHONPATH`` set to the copy, and reports:

* ``CAUGHT``: every named test failed;
* ``PARTIAL``: some of them passed with the bug in place (they are listed);
* ``MISSED``: all of them passed;
* ``ERROR``: anything else (the edit could not be applied, collection failed, pytest crashed or
  timed out).

Anything but CAUGHT counts as missed.

Before that, the named tests are run once on an unmodified copy (the baseline): a test that fails
anyway proves nothing. The working tree itself is never changed.

Usage (from the repository root)::

    python tools/mutants.py             # baseline, then every mutant
    python tools/mutants.py --list      # the table
    python tools/mutants.py --only NAME [--only NAME ...] [--no-baseline]

Exit status: 0 when every mutant selected was caught, 1 when one was missed (or errored), 2 when
the baseline fails or the arguments are wrong.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: What is not copied: version control, caches, virtual environments, build output.
IGNORED = (".git", ".venv", "__pycache__", ".pytest_cache", ".mypy_cache", ".ruff_cache",
           "*.egg-info", "build", "dist")
#: One mutant's test run may take this long before it counts as an error (s).
TIMEOUT_S = 900.0


@dataclass(frozen=True, slots=True)
class Mutant:
    """One planted bug: replace ``old`` (exactly once in ``path``) with ``new``."""

    name: str
    path: str
    old: str
    new: str
    tests: tuple[str, ...]
    what: str


RT = "tests/runtime/test_runtime_delivered.py::"
MUTANTS: tuple[Mutant, ...] = (
    Mutant(
        "stopping_zone_plus_stop_range", "lqd_hil/docking.py",
        "if state.phase == Phase.APPROACH and rho_hat_m < cfg.stopping_zone_m:",
        "if state.phase == Phase.APPROACH and rho_hat_m < cfg.stopping_zone_m + cfg.stop_range_m:",
        ("tests/core/test_docking.py::test_stopping_zone_is_entered_at_its_range_and_not_before",
         "tests/core/test_docking.py::"
         "test_just_outside_the_stopping_zone_the_passed_abeam_stop_does_not_apply"),
        "the stopping zone entered at stopping_zone_m + stop_range_m",
    ),
    Mutant(
        "creep_floor_zone", "lqd_hil/terminal.py",
        "x_hat[0] >= dc.stopping_zone_m:",
        "x_hat[0] >= dc.stopping_zone_m + dc.stop_range_m:",
        ("tests/core/test_terminal.py::test_speed_floor_applies_inside_the_stopping_zone_only",),
        "the terminal speed floor applied from stopping_zone_m + stop_range_m",
    ),
    Mutant(
        "wp_speed_constant", "lqd_hil/link/ardupilot.py",
        "thrust = frames.thrust_from_speed(speed_cmd, wp)",
        "thrust = frames.thrust_from_speed(speed_cmd, 2.0)",
        (RT + "test_delivered_speed_is_the_commanded_speed_whatever_wp_speed[1.0]",
         RT + "test_delivered_speed_is_the_commanded_speed_whatever_wp_speed[3.0]"),
        "thrust = speed / 2.0 instead of speed / the autopilot's WP_SPEED",
    ),
    Mutant(
        "emulator_wp_speed_constant", "sitl/emulator.py",
        'speed = self.params["WP_SPEED"] * thrust',
        "speed = 2.0 * thrust",
        ("tests/sitl/test_sitl_mavlink.py::"
         "test_turn_rate_and_thrust_give_wp_speed_and_clockwise_yaw",),
        "the emulator's GUIDED speed = thrust x 2.0 whatever its WP_SPEED",
    ),
    Mutant(
        "tick_log_time_unit", "lqd_hil/flightlog/writer.py",
        "self._mcap.add_message(self._channel[TOPIC_TICK], t_ns, record_message(item), t_ns,",
        "self._mcap.add_message(self._channel[TOPIC_TICK], t_ns // 1000, record_message(item), "
        "t_ns // 1000,",
        (RT + "test_flight_log_ticks_are_numbered_and_timed_in_nanoseconds",),
        "the MCAP tick log_time in microseconds instead of nanoseconds",
    ),
    Mutant(
        "tick_seq_always_zero", "lqd_hil/runtime/runner.py",
        "self.seq += 1",
        "self.seq += 0",
        (RT + "test_flight_log_ticks_are_numbered_and_timed_in_nanoseconds",),
        "the runtime's tick sequence number always 0",
    ),
    Mutant(
        "pn_sign", "lqd_hil/control/controllers.py",
        "math.atan(-self._l_a * self._pn_gain",
        "math.atan(self._l_a * self._pn_gain",
        ("tests/control/test_pn_behaviour.py::test_pn_reduces_the_line_of_sight_rate[0.2-0.0]",
         "tests/control/test_pn_behaviour.py::test_pn_reduces_the_line_of_sight_rate[0.4-0.0]"),
        "the PN feedforward with the wrong sign",
    ),
    Mutant(
        "measurement_density_without_dt", "lqd_hil/control/augmented.py",
        "r_c = np.asarray(cfg.estimator.measurement_noise) * dt",
        "r_c = np.asarray(cfg.estimator.measurement_noise)",
        ("tests/control/test_measurement_information.py::"
         "test_measurement_term_reduces_the_covariance_as_a_discrete_filter_does",),
        "R_c = R_e instead of R_e * dt in the augmented system's measurement term",
    ),
    Mutant(
        "speed_estimate_not_clamped", "lqd_hil/link/ardupilot.py",
        "speed_est = max(-v_max, min(v_max, float(speed_est_m_s)))",
        "speed_est = float(speed_est_m_s)",
        ("tests/link/test_ardupilot.py::test_send_steering_clamps_the_speeds_to_the_vehicle_limit",),
        "the turn rate computed from an unclamped speed (a wild reading, a wild turn rate)",
    ),
    Mutant(
        "speed_command_not_clamped", "lqd_hil/link/ardupilot.py",
        "speed_cmd = max(-v_max, min(v_max, float(speed_cmd_m_s)))",
        "speed_cmd = float(speed_cmd_m_s)",
        ("tests/link/test_ardupilot.py::test_send_steering_clamps_the_speeds_to_the_vehicle_limit",),
        "the thrust computed from a speed command beyond the vehicle's limit",
    ),
    Mutant(
        "steering_not_clamped", "lqd_hil/link/ardupilot.py",
        "delta = max(-self.max_steer_rad, min(self.max_steer_rad, delta))",
        "delta = delta",
        ("tests/link/test_ardupilot.py::test_send_steering_clamps_thrust_and_steering",),
        "the steering angle sent beyond the vehicle's limit",
    ),
    Mutant(
        "target_lost_late", "lqd_hil/tick.py",
        "and t_s - self.last_seen_s > cfg.docking.target_lost_timeout_s):",
        "and t_s - self.last_seen_s > cfg.docking.target_lost_timeout_s + 1.0):",
        ("tests/runtime/test_runtime_failsafes.py::"
         "test_occluded_pylon_stops_within_one_tick_of_the_target_lost_timeout",),
        "target_lost one second after docking.target_lost_timeout_s",
    ),
    Mutant(
        "dock_evidence_ignored", "lqd_hil/tick.py",
        "if self.state.phase == Phase.DOCKED and dock_contradicted(",
        "if False and dock_contradicted(",
        ("tests/runtime/test_runtime_telemetry.py::test_a_dock_the_camera_contradicts_is_not_docked",),
        "DOCKED accepted although the camera still sees the pylon far away",
    ),
    Mutant(
        "dock_evidence_travel_sign", "lqd_hil/plausibility.py",
        "return r - limits.max_speed_m_s * age >",
        "return r + limits.max_speed_m_s * age >",
        ("tests/core/test_plausibility.py::test_dock_contradicted_by_a_recent_far_size_range",),
        "the DOCKED evidence check not allowing for the travel since the pylon was sized",
    ),
    Mutant(
        "edge_margin_ignored", "lqd_hil/tick.py",
        "self._edge = cfg.camera.half_view_rad - cfg.camera.edge_margin_rad",
        "self._edge = cfg.camera.half_view_rad",
        ("tests/core/test_observation.py::"
         "test_camera_row_adds_the_mounting_offset_and_drops_the_edge_of_the_view_and_old_frames",),
        "bearings at the edge of the view (a cut pylon) used by the filter",
    ),
)


def apply(text: str, mutant: Mutant) -> str:
    """``text`` with the mutant's edit; ValueError unless its old text occurs exactly once."""
    n = text.count(mutant.old)
    if n != 1:
        raise ValueError(f"{mutant.name}: the old text occurs {n} times in {mutant.path} "
                         f"(expected exactly once): {mutant.old!r}")
    return text.replace(mutant.old, mutant.new)


def _copy_tree(dest: Path) -> Path:
    tree = dest / "tree"
    shutil.copytree(ROOT, tree, ignore=shutil.ignore_patterns(*IGNORED), symlinks=True)
    return tree


@dataclass(frozen=True, slots=True)
class PytestRun:
    """Exit status (-1: timed out), the node ids reported FAILED or ERROR, the output's tail."""

    status: int
    failed: frozenset[str]
    tail: str


def _pytest(tree: Path, tests: Sequence[str], python: str) -> PytestRun:
    """Run the tests in ``tree`` with ``PYTHONPATH`` pointing at it."""
    env = dict(os.environ, PYTHONPATH=str(tree), PYTHONDONTWRITEBYTECODE="1")
    cmd = [python, "-m", "pytest", "-q", "-rfE", "-p", "no:cacheprovider", *tests]
    try:
        proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True,
                              timeout=TIMEOUT_S, check=False)
    except subprocess.TimeoutExpired:
        return PytestRun(-1, frozenset(), f"timed out after {TIMEOUT_S:.0f} s")
    lines = (proc.stdout + proc.stderr).strip().splitlines()
    failed = frozenset(line.split()[1] for line in lines
                       if line.startswith(("FAILED ", "ERROR ")) and len(line.split()) > 1)
    return PytestRun(proc.returncode, failed, " | ".join(lines[-3:]))


def verdict_of(run: PytestRun, tests: Sequence[str]) -> tuple[str, str]:
    """(verdict, detail) of a mutant's test run (see the module doc)."""
    passed = [t for t in tests if t not in run.failed]
    if run.status == 1 and not passed:
        return "CAUGHT", ""
    if run.status == 1:
        return "PARTIAL", "passed with the bug: " + ", ".join(passed)
    if run.status == 0:
        return "MISSED", "all named tests passed with the bug"
    return "ERROR", f"pytest exit status {run.status}: {run.tail}"


def run_mutant(mutant: Mutant, python: str) -> tuple[str, float, str]:
    """Plant ``mutant`` in a copy of the tree and run its tests: (verdict, seconds, detail)."""
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix=f"mutant-{mutant.name}-") as tmp:
        tree = _copy_tree(Path(tmp))
        target = tree / mutant.path
        try:
            target.write_text(apply(target.read_text(encoding="utf-8"), mutant), encoding="utf-8")
        except (OSError, ValueError) as exc:
            return "ERROR", time.monotonic() - t0, str(exc)
        run = _pytest(tree, mutant.tests, python)
    verdict, detail = verdict_of(run, mutant.tests)
    return verdict, time.monotonic() - t0, detail


def baseline(mutants: Sequence[Mutant], python: str) -> tuple[bool, float, str]:
    """The named tests on an unmodified copy: (all passed, seconds, detail)."""
    t0 = time.monotonic()
    tests = list(dict.fromkeys(t for m in mutants for t in m.tests))
    with tempfile.TemporaryDirectory(prefix="mutant-baseline-") as tmp:
        run = _pytest(_copy_tree(Path(tmp)), tests, python)
    return run.status == 0, time.monotonic() - t0, run.tail


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--list", action="store_true", help="print the table of mutants and exit")
    p.add_argument("--only", action="append", metavar="NAME", default=[],
                   help="run only this mutant (repeatable)")
    p.add_argument("--no-baseline", action="store_true",
                   help="skip the run of the named tests on the unmodified tree")
    p.add_argument("--python", default=sys.executable,
                   help="the interpreter that runs pytest (default: this one)")
    args = p.parse_args(argv)
    by_name = {m.name: m for m in MUTANTS}
    unknown = [n for n in args.only if n not in by_name]
    if unknown:
        p.error(f"unknown mutant(s) {', '.join(unknown)} (known: {', '.join(by_name)})")
    selected = [by_name[n] for n in args.only] if args.only else list(MUTANTS)
    if args.list:
        for m in selected:
            print(f"{m.name}  {m.path}: {m.what}")
            print(f"    - {m.old}\n    + {m.new}")
            for t in m.tests:
                print(f"    test {t}")
        return 0
    t_start = time.monotonic()
    if not args.no_baseline:
        ok, secs, detail = baseline(selected, args.python)
        print(f"{'baseline':32s} {'PASSED' if ok else 'FAILED':7s} {secs:7.1f} s", flush=True)
        if not ok:
            print(f"the named tests fail without any mutant: {detail}", file=sys.stderr)
            return 2
    missed = []
    for m in selected:
        verdict, secs, detail = run_mutant(m, args.python)
        print(f"{m.name:32s} {verdict:7s} {secs:7.1f} s  {m.path}", flush=True)
        if verdict != "CAUGHT":
            missed.append(m.name)
            print(f"    {detail}", flush=True)
    caught = len(selected) - len(missed)
    print(f"{caught}/{len(selected)} caught in {time.monotonic() - t_start:.0f} s"
          + (f"; missed: {', '.join(missed)}" if missed else ""))
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
