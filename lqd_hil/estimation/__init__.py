"""State estimation of the docking model: one interface (:mod:`lqd_hil.estimation.estimator`),
the square-root EKF (:mod:`lqd_hil.estimation.srekf`) and UKF (:mod:`lqd_hil.estimation.srukf`)."""

from lqd_hil.estimation.estimate import Estimate, lam_from_sqrt, sqrt_from_lam

__all__ = ["Estimate", "lam_from_sqrt", "sqrt_from_lam"]
