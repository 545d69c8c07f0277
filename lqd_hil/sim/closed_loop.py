"""One offline docking run: truth, sensors, the docking core, and the run's figures.

Costs are reported two ways over a fixed horizon ``T`` (default ``docking.max_duration_s``) with the
control period ``dt``; after the vehicle stops, the remaining time is charged at the final state
with u = 0, so stopping short keeps costing:

* true-state cost  ``J_true = sum_k (x_k^T Q_c x_k + u_k^T R_c u_k) dt`` with the true state
  x = [rho, beta - psi_f, psi - psi_f, V] (what happened);
* eq. 14 cost      ``J_14 = sum_k (x_hat_k^T Q_c x_hat_k + u_k^T R_c u_k + tr(Q_c P_k)) dt``
  (what the controller believed).

With ``estimator.size_range`` the filter also gets the range from the pylon's apparent height,
simulated by :class:`~lqd_hil.sim.world.SizeRangeSensor` (own generator
``default_rng([seed, run_index, 1])``, so the other noise is the same with and without it) with the
scenario's ``pylon_height_error``.

Consistency (:mod:`lqd_hil.estimation.consistency`): the NEES of the estimate of
[rho, beta, psi, V] against the truth at the ticks nearest ``NEES_TIMES_S`` (None where the run had
already ended, i.e. reached a terminal phase, or its filter failed), and the camera row's NIS summed
over the run's applied camera updates (``camera_nis_sum`` / ``camera_updates`` is the run's mean
NIS); ``camera_gated`` counts the camera bearings the gate (``estimator.camera_gate_sd``) left out.

"Docked": the supervisor reached DOCKED, the vehicle stopped with true range <= 0.5 m, it never
passed the dock plane (X >= 0), and its final heading error is within 10 deg.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from lqd_hil.config import Config
from lqd_hil.control.controllers import Controller
from lqd_hil.docking import Phase, Reason
from lqd_hil.estimation.consistency import nees
from lqd_hil.model import wrap_angle
from lqd_hil.sim.world import Imperfections, Observer, Rover, Sensors, SizeRangeSensor, TruePose
from lqd_hil.tick import DockingCore

ScenarioName = Literal["fig8", "range-offset"]
SCENARIOS: tuple[ScenarioName, ...] = ("fig8", "range-offset")
DOCKED_RANGE_M = 0.5
DOCKED_HEADING_DEG = 10.0
TRACE_TIMES_S = (0.0, 5.0, 10.0, 15.0)
NEES_TIMES_S = (5.0, 10.0, 15.0)


@dataclass(frozen=True, slots=True)
class Scenario:
    """Start of a run. The filter always starts at ``filter_range_m`` on the centreline; the true
    range is fixed or drawn from N(mean, sd^2) (clipped to ``[1.5, 10]`` m); the true heading is
    drawn from the prior N(0, P0_psi). ``pylon_height_error``: relative error of the configured
    pylon height (``vision.pylon_height_m`` = true height * (1 + error)), seen only by the
    size-based range (``estimator.size_range``). ``truth_from_prior``: instead, the truth is
    drawn from the filter's prior (:meth:`draw_from_prior`), for consistency campaigns."""

    name: ScenarioName
    filter_range_m: float = 5.0
    true_range_mean_m: float = 5.0
    true_range_sd_m: float = 0.0
    pylon_height_error: float = 0.0
    imperfections: Imperfections = field(default_factory=Imperfections)
    truth_from_prior: bool = False

    @classmethod
    def named(cls, name: str) -> Scenario:
        if name == "fig8":
            return cls("fig8", 5.0, 5.0, 1.5)
        if name == "range-offset":
            return cls("range-offset", 5.0, 6.0, 0.0)
        raise ValueError(f"unknown scenario {name!r} (known: {', '.join(SCENARIOS)})")

    def draw_truth(self, cfg: Config, rng: np.random.Generator) -> TruePose:
        rho = self.true_range_mean_m + self.true_range_sd_m * rng.standard_normal()
        rho = min(max(rho, 1.5), 10.0)
        psi = math.sqrt(cfg.estimator.initial_covariance[2]) * rng.standard_normal()
        return TruePose(-rho, 0.0, psi, 0.0, 0.0)

    def draw_from_prior(self, cfg: Config, rng: np.random.Generator) -> tuple[TruePose, Imperfections]:
        """A truth drawn from the filter's prior: ``[rho, beta, psi, V] ~ N([filter_range_m, 0, 0,
        0], diag(estimator.initial_covariance))`` (m, rad, rad, m/s; rho redrawn until it lies in
        [1, max_range_m] m, which keeps all but 0.4 % of the default prior) and, for each auxiliary
        state the filter runs, the truth's crab (travel direction minus body heading, rad) ~
        N(travel_offset_deg, travel_offset_sd_deg^2) and gyro bias (rad/s) ~ N(0,
        gyro_bias_sd_deg_s^2); the scenario's own values where the filter runs no such state."""
        ec = cfg.estimator
        sd = np.sqrt(np.asarray(ec.initial_covariance, dtype=float))
        rho = -1.0
        while not 1.0 <= rho <= ec.max_range_m:
            rho = self.filter_range_m + float(sd[0]) * rng.standard_normal()
        beta, psi, speed = (sd[1:] * rng.standard_normal(3)).tolist()
        imp = self.imperfections
        crab, bias = rng.standard_normal(2).tolist()
        if ec.travel_offset:
            crab_deg = ec.travel_offset_deg + ec.travel_offset_sd_deg * crab
            imp = dataclasses.replace(imp, crab_rad=math.radians(crab_deg))
        if ec.gyro_bias:
            imp = dataclasses.replace(imp, gyro_bias_rad_s=math.radians(ec.gyro_bias_sd_deg_s * bias))
        return TruePose(-rho * math.cos(beta), -rho * math.sin(beta), psi, speed, 0.0), imp


@dataclass(slots=True)
class Trace:
    """Per-tick arrays of one run, for plots (times in s, SI units)."""

    t: list[float] = field(default_factory=list)
    truth: list[tuple[float, float, float, float]] = field(default_factory=list)  # X, Y, theta, V
    x_hat: list[np.ndarray] = field(default_factory=list)
    trace_p: list[float] = field(default_factory=list)
    sigma_rho: list[float] = field(default_factory=list)
    u: list[np.ndarray] = field(default_factory=list)
    phase: list[str] = field(default_factory=list)
    compute_ms: list[float] = field(default_factory=list)
    compute_cpu_ms: list[float] = field(default_factory=list)


@dataclass(frozen=True, slots=True)
class RunResult:
    """The figures of one run (see the module docstring for the definitions)."""

    seed: int
    run_index: int
    controller: str
    scenario: str
    true_initial_range_m: float
    phase: str
    reason: str
    docked: bool
    collision: bool
    cost_true: float
    cost_eq14: float
    final_position_error_m: float
    final_heading_error_deg: float
    final_pylon_bearing_deg: float
    """The pylon's bearing from the rover's body axis at the end (within the half view: in front)."""
    max_lateral_offset_m: float
    final_range_estimate_error_m: float
    trace_p_at: tuple[float, ...]
    range_error_at: tuple[float, ...]
    size_range_used: int
    size_range_gated: int
    solver_fallbacks: int
    rejected_measurements: int
    duration_s: float
    median_step_ms: float
    ticks: int
    nees_at: tuple[float | None, ...] = ()
    """NEES of [rho, beta, psi, V] at ``NEES_TIMES_S`` (None: the run had ended or its filter failed)."""
    camera_nis_sum: float = 0.0
    camera_updates: int = 0
    filter_failed: bool = False
    camera_gated: int = 0
    """Camera bearings not applied by the gate (``estimator.camera_gate_sd``)."""

    @classmethod
    def from_record(cls, record: dict[str, Any]) -> RunResult:
        """The run from its JSON record (``dataclasses.asdict`` through JSON: lists for the
        tuples; keys that are not fields, such as a campaign's timing, are ignored)."""
        values = {f.name: record[f.name] for f in dataclasses.fields(cls) if f.name in record}
        for name, value in values.items():
            if isinstance(value, list):
                values[name] = tuple(value)
        return cls(**values)


def _quadratic(weights: list[float], v: tuple[float, ...] | list[float]) -> float:
    """sum_i w_i v_i^2: x^T Q x for a diagonal Q given by its diagonal ``weights``."""
    return sum(w * e * e for w, e in zip(weights, v, strict=True))


def run_once(
    cfg: Config,
    scenario: Scenario,
    seed: int,
    run_index: int = 0,
    horizon_s: float | None = None,
    keep_trace: bool = False,
    log_path: Path | None = None,
    controller: Controller | None = None,
    label: str | None = None,
    tick_period_s: float | None = None,
) -> tuple[RunResult, Trace | None]:
    """Simulate one docking with the generator ``default_rng([seed, run_index])``.

    With ``log_path`` the run is also written as a flight log (the runtime's schema, with truth;
    the dock axis points north, the pylon at the origin), which ``lqd-hil replay`` and
    ``lqd-hil plot`` read. ``controller`` replaces the one ``cfg.controller.kind`` selects (any
    object with the :class:`~lqd_hil.control.controllers.Controller` interface, e.g. the search
    controllers of :mod:`lqd_hil.search`); it is reset first. ``label`` names it in the result
    (default the kind).
    """
    rng = np.random.default_rng([seed, run_index])
    dt = cfg.controller.dt_s
    horizon = cfg.docking.max_duration_s if horizon_s is None else horizon_s
    rover = Rover(cfg.vehicle.wheelbase_m, cfg.vehicle.speed_time_constant_s, cfg.vehicle.max_steer_rad)
    sd = np.sqrt(np.asarray(cfg.estimator.measurement_noise))
    sensors = Sensors(cfg.camera.half_view_rad, float(sd[0]), float(sd[1]), float(sd[2]))
    q = np.asarray(cfg.estimator.process_noise, dtype=float)
    pose = scenario.draw_truth(cfg, rng)
    imperfections = scenario.imperfections
    if scenario.truth_from_prior:  # its own stream: the sensor noise is that of the run without
        pose, imperfections = scenario.draw_from_prior(cfg, np.random.default_rng([seed, run_index, 3]))
    observer = Observer(sensors, imperfections, dt, np.random.default_rng([seed, run_index, 2]))
    rho0 = pose.range_m
    x0 = np.array([scenario.filter_range_m, 0.0, 0.0, 0.0])
    core = DockingCore(cfg, x0, 0.0)
    size_sensor: SizeRangeSensor | None = None
    size_rng = None
    if cfg.estimator.size_range:
        size_sensor = SizeRangeSensor.default_camera(
            cfg.vision.pylon_height_m, cfg.vision.pylon_base_diameter_m / 2.0,
            scenario.pylon_height_error, camera_height_m=cfg.vision.camera_height_m)
        size_rng = np.random.default_rng([seed, run_index, 1])
    writer = None
    if log_path is not None:
        from lqd_hil.config import to_dict
        from lqd_hil.flightlog.convert import tick_record
        from lqd_hil.flightlog.writer import FlightLogWriter, WriterOptions

        log_path.parent.mkdir(parents=True, exist_ok=True)
        writer = FlightLogWriter(
            log_path, to_dict(cfg),
            {"mode": "simulate", "scenario": scenario.name, "seed": str(seed), "run": str(run_index)},
            t0_s=0.0, options=WriterOptions(tlog=False, block_when_full=True))
        writer.event(0.0, "info", "APPROACH", "acquired",
                     {"dock_axis_ned_rad": 0.0, "x0": [float(v) for v in x0]})
    if controller is not None:
        controller.reset()
        core.controller = controller
    qc = [float(w) for w in cfg.controller.state_weight]
    rc = [float(w) for w in cfg.controller.control_weight]
    psi_f = cfg.controller.final_heading_rad
    trace = Trace() if keep_trace else None

    cost_true = cost_14 = 0.0
    collision = False
    max_lat = 0.0
    fallbacks = 0
    steps_ms: list[float] = []
    trace_p_at: dict[float, float] = {}
    range_err_at: dict[float, float] = {}
    nees_at: dict[float, float | None] = {}
    nis_sum = 0.0
    nis_count = 0
    camera_gated = 0
    t = 0.0
    k = 0
    stopped_at: float | None = None
    res = None
    last_xq = 0.0  # x_true^T Q_c x_true at the last tick
    last_tp = 0.0
    n_max = round(horizon / dt)
    next_tick = time.monotonic()
    while k < n_max:
        t = k * dt
        if tick_period_s is not None:
            time.sleep(max(next_tick - time.monotonic(), 0.0))
            next_tick += tick_period_s
        pose = TruePose(pose.x_m, pose.y_m, pose.theta_rad, pose.speed_m_s, t)
        obs, frame_rel, in_view = observer.observe(pose, rng)
        if size_sensor is not None and size_rng is not None and frame_rel is not None:
            body = TruePose(pose.x_m, pose.y_m, pose.bearing_rad - frame_rel, pose.speed_m_s, t)
            reading = size_sensor.measure(body, size_rng)
            if in_view:  # detected in this frame
                obs = dataclasses.replace(obs, range_m=reading)
        res = core.tick(obs)
        u = res.u
        est = res.estimate
        if res.control is not None:
            fallbacks += int(res.control.status in ("held", "stop"))
            steps_ms.append(res.compute_s * 1e3)
        # The costs on Python floats (a dozen numpy calls on 4-vectors cost more than the sums).
        rho_hat, beta_hat, psi_hat, v_hat = est.x.tolist()
        x_true_q = _quadratic(qc, (pose.range_m, wrap_angle(pose.bearing_rad - psi_f),
                                   wrap_angle(pose.theta_rad - psi_f), pose.speed_m_s))
        x_hat_q = _quadratic(qc, (rho_hat, wrap_angle(beta_hat - psi_f), wrap_angle(psi_hat - psi_f), v_hat))
        p_diag = [s0 * s0 + s1 * s1 + s2 * s2 + s3 * s3 for s0, s1, s2, s3 in est.S.tolist()]  # diag(S S^T)
        tr_qp = sum(w * pii for w, pii in zip(qc, p_diag, strict=True))
        u_cost = _quadratic(rc, u.tolist())
        cost_true += (x_true_q + u_cost) * dt
        cost_14 += (x_hat_q + u_cost + tr_qp) * dt
        last_xq, last_tp = x_true_q, tr_qp
        for tt in TRACE_TIMES_S:
            if tt not in trace_p_at and t >= tt - 1e-9:
                trace_p_at[tt] = est.trace_p
                range_err_at[tt] = abs(float(est.x[0]) - pose.range_m)
        for tt in NEES_TIMES_S:
            if tt not in nees_at and t >= tt - 1e-9:
                value = None if res.phase.terminal else nees(
                    est.x, est.S, np.array([pose.range_m, pose.bearing_rad, pose.theta_rad, pose.speed_m_s]))
                nees_at[tt] = value if value is not None and math.isfinite(value) else None
        nis = res.update.camera_nis
        if nis is not None and res.update.used[0]:
            nis_sum += nis
            nis_count += 1
        camera_gated += res.update.camera_gated
        max_lat = max(max_lat, abs(pose.y_m))
        if writer is not None:
            writer.write_tick(tick_record(k, res, float(t), obs=obs, aux_names=core.estimator.aux, truth={
                "rho_m": pose.range_m, "beta_rad": pose.bearing_rad, "psi_rad": pose.theta_rad,
                "speed_m_s": pose.speed_m_s, "north_m": pose.x_m, "east_m": -pose.y_m,
                "yaw_ned_rad": -pose.theta_rad}))
        if trace is not None:
            trace.t.append(t)
            trace.truth.append((pose.x_m, pose.y_m, pose.theta_rad, pose.speed_m_s))
            trace.x_hat.append(est.x.copy())
            trace.trace_p.append(est.trace_p)
            trace.sigma_rho.append(math.sqrt(max(p_diag[0], 0.0)))
            trace.u.append(u.copy())
            trace.phase.append(str(res.phase))
            trace.compute_ms.append(res.compute_s * 1e3)
            trace.compute_cpu_ms.append(res.compute_cpu_s * 1e3)
        if res.phase.terminal:
            stopped_at = t if stopped_at is None else stopped_at
            if pose.speed_m_s < 0.005 or t - stopped_at > 3.0:
                k += 1
                break
        pose = rover.step(pose, float(u[0]), float(u[1]), dt, q, rng)
        collision = collision or pose.x_m >= 0.0
        k += 1
    assert res is not None
    # Charge the rest of the horizon at the final state with u = 0 (stopping short keeps costing).
    remaining = max(n_max - k, 0) * dt
    cost_true += last_xq * remaining
    rho_end, beta_end, psi_end, v_end = res.estimate.x.tolist()
    cost_14 += (_quadratic(qc, (rho_end, wrap_angle(beta_end - psi_f), wrap_angle(psi_end - psi_f), v_end))
                + last_tp) * remaining
    for tt in TRACE_TIMES_S:
        trace_p_at.setdefault(tt, res.estimate.trace_p)
        range_err_at.setdefault(tt, abs(float(res.estimate.x[0]) - pose.range_m))
    heading_err = math.degrees(abs(wrap_angle(observer.body_heading(pose) - psi_f)))
    final_range = pose.range_m
    docked = (
        res.phase == Phase.DOCKED
        and not collision
        and final_range <= DOCKED_RANGE_M
        and heading_err <= DOCKED_HEADING_DEG
    )
    if writer is not None:
        writer.close(str(res.phase) if docked or res.phase != Phase.DOCKED else "STOPPED_SHORT",
                     str(res.reason))
    failed = res.reason == Reason.ESTIMATOR_FAILURE
    result = RunResult(
        seed=seed,
        run_index=run_index,
        controller=cfg.controller.kind if label is None else label,
        scenario=scenario.name,
        true_initial_range_m=rho0,
        phase=str(res.phase),
        reason=str(res.reason),
        docked=docked,
        collision=collision,
        cost_true=cost_true,
        cost_eq14=cost_14,
        final_position_error_m=final_range,
        final_heading_error_deg=heading_err,
        final_pylon_bearing_deg=math.degrees(wrap_angle(pose.bearing_rad - observer.body_heading(pose))),
        max_lateral_offset_m=max_lat,
        final_range_estimate_error_m=abs(float(res.estimate.x[0]) - final_range),
        trace_p_at=tuple(trace_p_at[tt] for tt in TRACE_TIMES_S),
        range_error_at=tuple(range_err_at[tt] for tt in TRACE_TIMES_S),
        size_range_used=core.range_used,
        size_range_gated=core.range_gated,
        solver_fallbacks=fallbacks,
        rejected_measurements=core.rejected_measurements,
        duration_s=t,
        median_step_ms=float(np.median(steps_ms)) if steps_ms else 0.0,
        ticks=k,
        nees_at=tuple(None if failed else nees_at.get(tt) for tt in NEES_TIMES_S),
        camera_nis_sum=0.0 if failed else nis_sum,
        camera_updates=0 if failed else nis_count,
        filter_failed=failed,
        camera_gated=camera_gated,
    )
    return result, trace
