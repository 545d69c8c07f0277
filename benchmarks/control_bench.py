"""Time per controller step (LQD and CE) along a realistic swerving docking trajectory.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/control_bench.py [--steps 300] [--repeat 5]

The trajectory: the Fig. 8 scenario (rho_0 = 5 m on the centreline, true range 5.5 m) closed
around the LQD controller at 20 Hz with measurement and process noise from a fixed seed; the truth
integrated by 10 Euler sub-steps of eq. 34 per tick, the estimate by a plain discrete covariance EKF
(good enough to give the controller realistic x_hat, S; the project's square-root EKF lives in
lqd_hil.estimation). The recorded estimates are then replayed through fresh LQD and CE controllers
(the gain's warm start follows the trajectory as it would live) and each ``step`` is timed with
``time.perf_counter_ns``. scipy's ``solve_continuous_are`` on the same 14x14 problems is timed for
comparison, and the LQD gain compared with scipy's on them (largest relative difference). BLAS is
limited to one thread with threadpoolctl (docs/paper.md, pitfall 8). Prints a table and one JSON
line.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from typing import Any

import numpy as np
import scipy.linalg
from threadpoolctl import threadpool_limits

from lqd_hil.config import Config
from lqd_hil.control.augmented import N_XI, AugmentedSystem, augmented_weight
from lqd_hil.control.controllers import make_controller
from lqd_hil.estimation.estimate import Estimate
from lqd_hil.model import DockingModel, H, wrap_angle


def swerving_estimates(cfg: Config, n_steps: int, seed: int, kind: str = "lqd") -> list[Estimate]:
    """Estimates of one closed-loop docking run of the ``kind`` controller (noisy truth, covariance EKF)."""
    rng = np.random.default_rng(seed)
    model = DockingModel.from_config(cfg)
    dt = cfg.controller.dt_s
    q_e = cfg.estimator.Q
    r_e = cfg.estimator.R
    half_view = cfg.camera.half_view_rad
    truth = np.array([5.5, 0.0, 0.0, 0.0])
    x = np.array([cfg.estimator.initial_range_m, 0.0, 0.0, 0.0])
    p = cfg.estimator.P0.copy()
    ctrl = make_controller(cfg.replace(controller={"kind": kind}))
    out: list[Estimate] = []
    u = np.zeros(2)
    for k in range(n_steps):
        cam = abs(wrap_angle(truth[1] - truth[2])) < half_view
        est = Estimate(x.copy(), np.linalg.cholesky(p), k * dt, cam)
        out.append(est)
        u = ctrl.step(est).u
        # truth: 10 Euler sub-steps with process noise of density Q_e
        for _ in range(10):
            truth = truth + model.f(truth, u) * (dt / 10) + rng.normal(0.0, np.sqrt(np.diag(q_e) * dt / 10))
        if truth[0] < 0.3:
            break
        # EKF predict (first-order discretisation of eq. 23 with the transition expm(F dt))
        f_jac = model.jac_x(x, u)
        phi = scipy.linalg.expm(f_jac * dt)
        for _ in range(10):
            x = x + model.f(x, u) * (dt / 10)
        p = phi @ p @ phi.T + q_e * dt
        # update with z = [beta - psi, psi, V] + noise, camera row only when in view
        z = H @ truth + rng.normal(0.0, np.sqrt(np.diag(r_e)))
        rows = [0, 1, 2] if cam else [1, 2]
        h_m, r_m = H[rows], r_e[np.ix_(rows, rows)]
        innov = (z - H @ x)[rows]
        innov[0] = wrap_angle(innov[0])  # camera (or heading) angle innovation
        s_in = h_m @ p @ h_m.T + r_m
        gain = p @ h_m.T @ np.linalg.inv(s_in)
        x = x + gain @ innov
        ikh = np.eye(4) - gain @ h_m
        p = ikh @ p @ ikh.T + gain @ r_m @ gain.T
        p = 0.5 * (p + p.T)
    return out


def _time_steps(cfg: Config, estimates: list[Estimate], repeat: int) -> tuple[np.ndarray, dict[str, int]]:
    ctrl = make_controller(cfg)
    times = []
    status: dict[str, int] = {}
    for _ in range(repeat):
        ctrl.reset()
        for est in estimates:
            t0 = time.perf_counter_ns()
            o = ctrl.step(est)
            times.append(time.perf_counter_ns() - t0)
            status[o.status] = status.get(o.status, 0) + 1
    return np.array(times) / 1e3, status


def _time_scipy(cfg: Config, estimates: list[Estimate], n: int) -> tuple[np.ndarray, float]:
    """scipy's CARE on every (len // n)-th tick's problem: its times (us), and the largest
    relative difference max|K - K_scipy| / max|K_scipy| of the LQD controller's gain on the same
    ticks (the controller replayed along the trajectory, warm-started as it would be live)."""
    aug = AugmentedSystem.from_config(cfg)
    cc = cfg.controller
    q_a = augmented_weight(np.diag(cc.state_weight))
    r_c = np.diag(cc.control_weight)
    ctrl = make_controller(cfg.replace(controller={"kind": "lqd"}))
    gains = [ctrl.step(est).K for est in estimates]
    times = []
    worst = 0.0
    stride = max(1, len(estimates) // n)
    for est, k in zip(estimates[::stride], gains[::stride], strict=True):
        x = est.x
        x_lin = np.array([max(x[0], cc.min_linearisation_range_m), x[1], x[2], max(x[3], 0.3)])
        a, b = aug.linear_model(x_lin, est.S, np.zeros(2), est.camera_in_view, 0.5, 0.3)
        a -= cc.care_shift * np.eye(N_XI)
        t0 = time.perf_counter_ns()
        p = scipy.linalg.solve_continuous_are(a, b, q_a, r_c)
        times.append(time.perf_counter_ns() - t0)
        k_scipy = np.linalg.solve(r_c, b.T @ p)
        worst = max(worst, float(np.abs(k - k_scipy).max() / np.abs(k_scipy).max()))
    return np.array(times) / 1e3, worst


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300, help="ticks of the trajectory (20 Hz)")
    ap.add_argument("--repeat", type=int, default=5, help="replays of the trajectory per controller")
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    cfg = Config()
    with threadpool_limits(limits=1):
        estimates = swerving_estimates(cfg, args.steps, args.seed)
        rows: dict[str, dict[str, Any]] = {}
        for kind in ("lqd", "ce"):
            t_us, status = _time_steps(cfg.replace(controller={"kind": kind}), estimates, args.repeat)
            rows[kind] = {
                "median_us": float(np.median(t_us)),
                "p90_us": float(np.percentile(t_us, 90)),
                "max_us": float(t_us.max()),
                "steps": int(t_us.size),
                "status": status,
            }
        t_sc, gain_diff = _time_scipy(cfg, estimates, 100)
        rows["scipy_care_14x14"] = {
            "median_us": float(np.median(t_sc)),
            "p90_us": float(np.percentile(t_sc, 90)),
            "max_us": float(t_sc.max()),
            "steps": int(t_sc.size),
        }
    lat = [abs(e.x[0] * math.sin(e.x[1])) for e in estimates]
    print(f"trajectory: {len(estimates)} ticks, max estimated lateral offset {max(lat):.3f} m, "
          f"final rho_hat {estimates[-1].x[0]:.2f} m, Tr P {estimates[0].trace_p:.3f} -> "
          f"{estimates[-1].trace_p:.4f}")
    print(f"{'what':<18} {'median us':>10} {'p90 us':>10} {'max us':>10} {'n':>6}  status")
    for name, r in rows.items():
        print(f"{name:<18} {r['median_us']:>10.1f} {r['p90_us']:>10.1f} {r['max_us']:>10.1f} "
              f"{r['steps']:>6}  {r.get('status', '')}")
    ratio = rows["lqd"]["median_us"] / rows["ce"]["median_us"]
    print(f"LQD/CE median ratio {ratio:.2f}")
    print(f"LQD gain against scipy's CARE on the same ticks: max relative difference {gain_diff:.2e}")
    print(json.dumps({"benchmark": "control_step", "python": platform.python_version(),
                      "blas_threads": 1, "rows": rows, "lqd_over_ce": ratio,
                      "gain_vs_scipy_max_rel": gain_diff}))


if __name__ == "__main__":
    main()
