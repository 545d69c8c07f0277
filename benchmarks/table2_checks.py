"""Evidence behind docs/table2.md: are the searches right in the model they optimise?

Prints, from the Fig. 8 start estimate (x_hat = [5, 0, 0, 0], P0 of Table 1), every cost being the
*predicted* eq. 14 cost over the run's horizon (the estimator's own mean/covariance propagation with
zero innovation, the supervisor's stop rule, the rest of the horizon at the frozen state):

1. the exhaustive searches' plans (+ PN tail), their evaluations and CPU time;
2. the best of N random plans in the same box (+ PN tail): must not beat the search;
3. a finer coarse grid (5 steering x 3 speed values per section) for (0.5, 4);
4. LQD and CE flown in the same predicted closed loop (each tick the controller sees the predicted
   estimate): the cost the search has to beat in its own model; LQD also from tiny heading offsets
   (on the centreline its probing starts when rounding breaks the symmetry);
5. look-ahead: the plan cost after the default 8 gradient iterations vs 100, at a few estimates.

Run: PYTHONPATH=$PWD .venv/bin/python benchmarks/table2_checks.py
BLAS pinned to one thread.
"""

from __future__ import annotations

import time

import numpy as np
from threadpoolctl import threadpool_limits

from lqd_hil.config import Config
from lqd_hil.control.controllers import make_controller
from lqd_hil.docking import Phase, start, supervise
from lqd_hil.estimation.estimate import Estimate
from lqd_hil.search.exhaustive import ExhaustiveParams, ExhaustiveSearchController
from lqd_hil.search.lookahead import LookAheadController, LookAheadParams
from lqd_hil.search.optimize import gradient_descent
from lqd_hil.search.predict import BatchPredictor


def predicted_closed_loop(cfg: Config, kind: str, x0: np.ndarray, p0: np.ndarray) -> float:
    """Predicted eq. 14 cost of LQD/CE fed with the predicted estimate, with the supervisor."""
    pred = BatchPredictor.from_config(cfg)
    ctl = make_controller(cfg.replace(controller={"kind": kind}))
    x, p = x0[None].copy(), p0[None].copy()
    n = round(cfg.docking.max_duration_s / cfg.controller.dt_s)
    state = start(0.0)
    cost = 0.0
    for k in range(n):
        t = k * cfg.controller.dt_s
        state = supervise(cfg.docking, state, t, float(x[0, 0]))
        if state.phase.terminal:
            cost += float(pred.state_cost(x, p, 1.0)[0]) * (n - k)
            break
        est = Estimate(x[0].copy(), np.linalg.cholesky(p[0]), t,
                       abs(x[0, 1] - x[0, 2]) < cfg.camera.half_view_rad)
        u = ctl.step(est, frozen=state.phase == Phase.STOPPING_ZONE).u[None]
        cost += float(pred.state_cost(x, p, 1.0)[0] + pred.control_cost(u)[0])
        x, p = pred.step(x, p, u)
    else:
        cost += float(pred.state_cost(x, p, 1.0)[0])
    return cost * cfg.controller.dt_s


def main() -> None:
    threadpool_limits(1)
    cfg = Config()
    x0 = np.array([cfg.estimator.initial_range_m, 0.0, 0.0, 0.0])
    p0 = np.diag(cfg.estimator.initial_covariance)
    rng = np.random.default_rng(0)
    print("predicted eq. 14 cost from the Fig. 8 start estimate, horizon "
          f"{cfg.docking.max_duration_s:g} s, dt {cfg.controller.dt_s:g} s")
    for kind in ("lqd", "ce"):
        j = predicted_closed_loop(cfg, kind, x0, p0)
        print(f"  {kind.upper():4s} predicted closed loop: J = {j:.1f}")
    # On the centreline LQD probes once rounding breaks the symmetry (docs/paper.md, pitfall 4), so its
    # noiseless predicted cost depends on tiny heading offsets: show the spread.
    offsets = (1e-9, -1e-9, 1e-6, -1e-6, 1e-3, -1e-3)
    js = [predicted_closed_loop(cfg, "lqd", x0 + np.array([0.0, 0.0, d, 0.0]), p0) for d in offsets]
    print("  LQD with psi_hat offsets " + ", ".join(f"{d:g}" for d in offsets) + " rad: J = "
          + ", ".join(f"{j:.1f}" for j in js) + f" (min {min(js):.1f})")
    for t_sec, n_sec in ((0.5, 4), (0.7, 5)):
        ex = ExhaustiveSearchController(cfg, ExhaustiveParams(t_sec, n_sec))
        t = time.thread_time()
        res = ex.plan(x0, p0)
        cpu = time.thread_time() - t
        print(f"  exhaustive ({t_sec}, {n_sec}): J = {res.cost:.1f}, {res.evaluations} plans, "
              f"{cpu:.1f} s CPU; "
              f"plan delta = {np.round(np.degrees(res.plan[:, 0]), 2).tolist()} deg, "
              f"V_c = {np.round(res.plan[:, 1], 3).tolist()} m/s")
        lo = np.array([-cfg.vehicle.max_steer_rad, 0.0])
        hi = np.array([cfg.vehicle.max_steer_rad, cfg.vehicle.design_speed_m_s])
        rand = lo + (hi - lo) * rng.random((2000, n_sec, 2))
        jr = ex.cost(x0, p0, rand)
        print(f"    best of 2000 random plans: J = {jr.min():.1f} (median {np.median(jr):.1f})")
        straight = np.tile([0.0, cfg.vehicle.design_speed_m_s], (1, n_sec, 1))
        print(f"    straight at V_s then PN: J = {ex.cost(x0, p0, straight)[0]:.1f}")
        if n_sec == 4:
            fine = ExhaustiveSearchController(cfg, ExhaustiveParams(t_sec, n_sec, (-1.0, -0.5, 0.0, 0.5, 1.0),
                                                                    (0.33, 0.67, 1.0)))
            t = time.thread_time()
            rf = fine.plan(x0, p0)
            print(f"    finer grid 5 x 3 per section: J = {rf.cost:.1f}, {rf.evaluations} plans, "
                  f"{time.thread_time() - t:.1f} s CPU")
    print("look-ahead: plan cost after 8 iterations vs 100 (same warm start)")
    for p in (1, 5, 20):
        la = LookAheadController(cfg, LookAheadParams(p, 0.5))
        for xs in ([5.0, 0.0, 0.02, 0.25], [3.0, -0.1, -0.2, 0.3], [1.0, 0.05, 0.0, 0.2]):
            xe = np.array(xs)
            warm = np.tile([0.0, cfg.vehicle.design_speed_m_s], (p, 1))
            lo = np.array([-cfg.vehicle.max_steer_rad, 0.0])
            hi = np.array([cfg.vehicle.max_steer_rad, cfg.vehicle.design_speed_m_s])
            j8 = gradient_descent(lambda u, xe=xe, la=la: la.cost(xe, p0 * 0.3, u), warm, lo, hi,
                                  max_iter=8, rtol=1e-5).cost
            j100 = gradient_descent(lambda u, xe=xe, la=la: la.cost(xe, p0 * 0.3, u), warm, lo, hi,
                                    max_iter=100, rtol=1e-12).cost
            gap = 100 * (j8 - j100) / j100
            print(f"  p={p:2d} x_hat={xs}: J8 = {j8:.3f}, J100 = {j100:.3f}, gap {gap:.3f} %")


if __name__ == "__main__":
    main()
