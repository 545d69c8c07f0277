"""Search-based dual controllers of the paper's Sec. VI.B (Table 2): look-ahead (eq. 38) and
exhaustive (eq. 39) search, on a vectorised prediction of the estimator's own mean and covariance."""
