"""State estimation: the square-root EKF of the docking model."""

from lqd_hil.estimation.estimate import Estimate, lam_from_sqrt, sqrt_from_lam

__all__ = ["Estimate", "lam_from_sqrt", "sqrt_from_lam"]
