"""The range bound (``estimator.max_range_m``): the truncated-Gaussian moments against independent
computations (scipy's truncated normal, numerical integration, rejection sampling of a correlated
Gaussian), and both filters keeping mean and square root consistent at the bound."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate
from scipy.stats import truncnorm

from lqd_hil.config import Config, ConfigError
from lqd_hil.estimation import inverse_range as inv
from lqd_hil.estimation.estimate import Estimate
from lqd_hil.estimation.estimator import make_estimator
from lqd_hil.estimation.inverse_range import truncate_below, truncated_inverse_moments, truncated_moments


@pytest.mark.parametrize("a", [-5.0, -1.0, 0.0, 0.5, 2.0, 5.0, 10.0, 20.0, 40.0])
def test_truncated_moments_match_scipy(a):
    mu, sd = 0.3, 0.02
    mean, sd_t = truncated_moments(mu, sd, mu + a * sd)
    m_ref, v_ref = truncnorm.stats(a, math.inf, loc=mu, scale=sd, moments="mv")
    assert mean == pytest.approx(float(m_ref), rel=1e-12, abs=1e-15)
    assert sd_t == pytest.approx(math.sqrt(float(v_ref)), rel=1e-6)


@pytest.mark.parametrize("mu, sd, bound", [(0.0, 1.0, 0.7), (0.05, 0.04, 0.0667), (-0.02, 0.01, 0.05)])
def test_truncated_moments_match_integration(mu, sd, bound):
    pdf = lambda x: math.exp(-0.5 * ((x - mu) / sd) ** 2)  # noqa: E731
    hi = max(bound, mu) + 60.0 * sd
    z = integrate.quad(pdf, bound, hi, epsabs=0, epsrel=1e-12, limit=200)[0]
    m1 = integrate.quad(lambda x: x * pdf(x), bound, hi, epsabs=0, epsrel=1e-12, limit=200)[0] / z
    m2 = integrate.quad(lambda x: (x - m1) ** 2 * pdf(x), bound, hi, epsabs=0, epsrel=1e-12,
                        limit=200)[0] / z
    mean, sd_t = truncated_moments(mu, sd, bound)
    assert mean == pytest.approx(m1, rel=1e-8)
    assert sd_t == pytest.approx(math.sqrt(m2), rel=1e-6)
    assert mean > bound


@pytest.mark.parametrize("mu, sd", [(0.068, 3.8), (0.2, 0.06), (0.1, 0.1), (0.07, 100.0),
                                    (0.5, 0.0015), (0.0667, 0.001), (0.3, 0.02)])
def test_truncated_inverse_moments_match_integration(mu, sd):
    """E[1/w] and var(1/w) for w ~ N(mu, sd^2) truncated at 1/15, against adaptive integration
    (sd / mu from 0.003 to 1500: a range known to 0.3 % to one known not at all)."""
    bound = 1.0 / 15.0
    pdf = lambda w: math.exp(-0.5 * ((w - mu) / sd) ** 2)  # noqa: E731
    lo, hi = max(bound, mu - 40.0 * sd), max(mu, bound) + 40.0 * sd
    kw = {"epsabs": 0, "epsrel": 1e-12, "limit": 500, "points": [max(mu, lo)]}
    z = integrate.quad(pdf, lo, hi, **kw)[0]
    m1 = integrate.quad(lambda w: pdf(w) / w, lo, hi, **kw)[0] / z
    m2 = integrate.quad(lambda w: pdf(w) / (w * w), lo, hi, **kw)[0] / z
    mean, var = truncated_inverse_moments(mu, sd, bound)
    assert mean == pytest.approx(m1, rel=1e-8)
    assert var == pytest.approx(m2 - m1 * m1, rel=1e-8)
    assert mean <= 15.0


def _random_sqrt(rng, n):
    a = rng.normal(size=(n, n))
    p = a @ a.T + n * np.eye(n)
    return np.linalg.cholesky(p * 0.01)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_truncate_below_matches_rejection_sampling(sign):
    """Mean and covariance of a correlated 4-D Gaussian conditioned on its first state beyond a
    bound, from 400 000 samples, against the square-root update (within 5 Monte Carlo sd)."""
    rng = np.random.default_rng(13)
    s = _random_sqrt(rng, 4)
    x = np.array([0.05, 0.1, -0.2, 0.3])
    bound = float(x[0] + sign * 0.5 * s[0, 0])  # the mean violates it by half a sd
    x_t, s_t = truncate_below(x, s, bound, sign=sign)
    samples = x + rng.standard_normal((400_000, 4)) @ s.T
    kept = samples[sign * samples[:, 0] >= sign * bound]
    mean_mc = kept.mean(axis=0)
    cov_mc = np.cov(kept.T)
    se = np.sqrt(np.diag(cov_mc) / kept.shape[0])
    assert np.all(np.abs(x_t - mean_mc) < 5.0 * se)
    p_t = s_t @ s_t.T
    d = np.diag(cov_mc)
    se_cov = np.sqrt((np.outer(d, d) + cov_mc**2) / kept.shape[0])  # sd of a sample covariance
    assert np.all(np.abs(p_t - cov_mc) < 5.0 * se_cov)
    # the truncation matters: the untruncated covariance is far outside those tolerances
    assert np.abs(s @ s.T - cov_mc)[0, 0] > 50.0 * se_cov[0, 0]
    # and the update itself: S stays lower-triangular with a positive diagonal
    assert np.allclose(np.triu(s_t, 1), 0.0) and np.all(np.diag(s_t) > 0.0)
    assert sign * x_t[0] > sign * bound


def test_truncate_below_leaves_a_mean_inside_the_bound_alone():
    s = np.diag([0.1, 0.2])
    x = np.array([0.5, 1.0])
    assert truncate_below(x, s, 0.4) == (x, s)
    assert truncate_below(x, s, 0.6, sign=-1.0) == (x, s)


def _estimate_beyond(kind: str, parameterisation: str, max_range_m: float):
    """A filter whose next update pulls the range beyond the bound: a prior at 0.9 of the bound
    with a large sd and a bearing that says 'much farther'."""
    cfg = Config().replace(estimator={"kind": kind, "parameterisation": parameterisation,
                                      "max_range_m": max_range_m, "travel_offset": False,
                                      "gyro_bias": False})
    f = make_estimator(cfg)
    rho = 0.9 * max_range_m
    s = np.diag([0.5 * rho, 0.05, 0.01, 0.05])
    s[1, 0] = 0.04  # range and bearing correlated: the bearing moves the range
    est = Estimate(x=np.array([rho, 0.2, 0.0, 0.3]), S=s, t_s=0.0)
    return f, est


@pytest.mark.parametrize("kind", ["srekf", "srukf"])
@pytest.mark.parametrize("parameterisation", ["inverse_range", "range"])
def test_filters_keep_the_range_inside_the_bound(kind, parameterisation):
    f, est = _estimate_beyond(kind, parameterisation, 10.0)
    for _ in range(20):
        est, _info = f.update(est, (0.5, 0.0, 0.3))
        est = f.predict(est, np.array([0.0, 0.3]), 0.05)
        assert float(est.x[0]) <= 10.0
        assert np.all(np.isfinite(est.S)) and np.all(np.diag(est.S) > 0.0)
    # the bound acted: without it the same bearings push the range beyond 10 m
    f_free, est_free = _estimate_beyond(kind, parameterisation, 100.0)
    for _ in range(20):
        est_free, _info = f_free.update(est_free, (0.5, 0.0, 0.3))
        est_free = f_free.predict(est_free, np.array([0.0, 0.3]), 0.05)
    assert float(est_free.x[0]) > 10.0


def test_ekf_update_at_the_bound_is_the_truncated_gaussian():
    """The EKF in inverse range: the update that ends beyond the bound gives what the plain
    update followed by :func:`truncate_below` at w = 1 / max_range gives."""
    f, est = _estimate_beyond("srekf", "inverse_range", 10.0)
    y, s_y = inv.to_inverse(est.x, est.S)
    post, _info = f.sqrt_update(y, s_y, True, float(est.x[0]), (0.5, 0.0, 0.3))
    assert post is not None and post[0][0] < 0.1  # the plain update went beyond 10 m
    want = inv.from_inverse(*truncate_below(post[0], post[1], 0.1))
    got, _info = f.update(est, (0.5, 0.0, 0.3))
    assert np.allclose(got.x, want[0], rtol=1e-12) and np.allclose(got.S, want[1], rtol=1e-12)
    # its first-order image is a possible range distribution: the report is that image, and the
    # filter's own pair in w (where the next step starts) is the truncated Gaussian itself
    assert got.native is not None
    want_w = truncate_below(post[0], post[1], 0.1)
    assert np.allclose(got.native[0], want_w[0], rtol=1e-12)
    assert np.allclose(got.native[1], want_w[1], rtol=1e-12)


@pytest.mark.parametrize("value", [0.5, 101.0, math.nan])
def test_max_range_out_of_range_is_a_config_error(value):
    with pytest.raises(ConfigError, match=r"estimator\.max_range_m"):
        Config().replace(estimator={"max_range_m": value})


def test_max_range_must_exceed_the_initial_range():
    with pytest.raises(ConfigError, match=r"estimator\.max_range_m"):
        Config().replace(estimator={"max_range_m": 5.0, "initial_range_m": 5.0})


def test_bounded_report_is_the_truncated_joint_through_one_over_w():
    """The reported [rho, beta, psi, V] and S where w's Gaussian reaches the bound (the EKF's
    fig8 run that reported rho_hat 14.7 m, sigma_rho 818 m, in a correlated 4-state form):
    the moments of rho = 1/w and the other states under the Gaussian truncated to w >= 1/15,
    against 400 000 samples (within 5 Monte Carlo sd)."""
    f = make_estimator(Config().replace(estimator={"travel_offset": False, "gyro_bias": False}))
    rng = np.random.default_rng(5)
    s = _random_sqrt(rng, 4)
    s[0, 0] = 0.3
    x = np.array([0.12, 0.1, -0.2, 0.3])
    y, s_y = f.bounded_report(x, s)
    samples = x + rng.standard_normal((400_000, 4)) @ s.T
    kept = samples[samples[:, 0] >= 1.0 / 15.0]
    kept[:, 0] = 1.0 / kept[:, 0]
    mean_mc, cov_mc = kept.mean(axis=0), np.cov(kept.T)
    se = np.sqrt(np.diag(cov_mc) / kept.shape[0])
    assert np.all(np.abs(y - mean_mc) < 5.0 * se)
    d = np.diag(cov_mc)
    se_cov = np.sqrt((np.outer(d, d) + cov_mc**2) / kept.shape[0])
    # rho's variance has a heavy-tailed sample (1/w^2 near the bound): compare it to 2 %
    assert s_y[0] @ s_y[0] == pytest.approx(cov_mc[0, 0], rel=0.02)
    off = ~np.eye(4, dtype=bool)
    assert np.all(np.abs((s_y @ s_y.T - cov_mc)[off]) < 5.0 * se_cov[off])
    assert np.all(np.abs(np.diag(s_y @ s_y.T - cov_mc)[1:]) < 5.0 * np.diag(se_cov)[1:])
    assert np.allclose(np.triu(s_y, 1), 0.0) and np.all(np.diag(s_y) > 0.0)
    # the first-order map reports more than five times the spread (20.8 m against 3.0 m)
    assert s[0, 0] / x[0] ** 2 > 5.0 * s_y[0, 0]


def test_range_sd_cap_is_the_largest_spread_of_a_range_distribution_within_the_bound():
    """Bhatia-Davis: a distribution on [0, 15] m with mean rho has variance <= rho (15 - rho),
    with equality for the two-point distribution on 0 and 15 m."""
    f = make_estimator(Config())
    for rho in (0.5, 5.0, 10.0, 14.7):
        p15 = rho / 15.0  # two points, 0 and 15 m, with mean rho
        assert f.range_sd_cap(rho) == pytest.approx(math.sqrt(p15 * (1 - p15)) * 15.0, rel=1e-12)
    assert f.range_sd_cap(5.0) > 1.5  # the default prior is far inside it
    assert f.range_sd_cap(14.7) == pytest.approx(2.1, abs=0.01)  # the EKF once reported 818 m


def test_ekf_caps_sigma_rho_and_keeps_its_own_state():
    """The EKF in inverse range where its first-order sigma_rho = sigma_w / w^2 exceeds the cap
    (fig8 run 11 with CE: w 0.068, sigma_w 3.8, i.e. 14.7 +- 818 m): rho_hat is 1/w as before,
    sigma_rho is the cap, the correlations of rho with the other states are kept, and the
    filter's own pair stays in w; two predictions without information start from that pair
    (the report is not fed back)."""
    f = make_estimator(Config().replace(estimator={"travel_offset": False, "gyro_bias": False}))
    s = np.diag([3.8, 0.05, 0.01, 0.05])
    s[1, 0] = 1.0
    w = np.array([0.068, 0.1, 0.0, 0.3])
    x_in, s_in = inv.from_inverse(w, s)
    u = np.array([0.0, 0.3])
    one = f.predict(Estimate(x=x_in, S=s_in, t_s=0.0, native=(w, s)), u, 0.05)
    assert one.native is not None
    x_fo, s_fo = inv.from_inverse(*one.native)
    assert one.x[0] == x_fo[0] and np.array_equal(one.S[1:], s_fo[1:])
    assert one.S[0, 0] == pytest.approx(f.range_sd_cap(float(one.x[0])), rel=1e-12)
    assert one.S[0, 0] < 0.01 * s_fo[0, 0]
    corr = lambda m: (m @ m.T)[0, 1] / math.sqrt((m @ m.T)[0, 0] * (m @ m.T)[1, 1])  # noqa: E731
    assert corr(one.S) == pytest.approx(corr(s_fo), rel=1e-12)
    two = f.predict(one, u, 0.05)
    assert two.native is not None
    plain = f.predict(Estimate(x=x_fo, S=s_fo, t_s=0.05), u, 0.05)  # from the filter's own pair
    assert np.allclose(two.native[0], inv.to_inverse(plain.x, plain.S)[0], rtol=1e-12)


def test_the_ukf_report_leaves_the_filter_state_alone():
    """A wide w-Gaussian near the bound: the filter reports the conditioned moments but keeps
    its own mean and square root (Estimate.native), and the next step starts from those, so
    the bound is not counted again at every step: two predictions without information give
    the filter's own w-Gaussian, not one conditioned twice."""
    cfg = Config().replace(estimator={"kind": "srukf", "travel_offset": False, "gyro_bias": False})
    f = make_estimator(cfg)
    s = np.diag([0.08, 0.05, 0.01, 0.05])  # w - gamma sigma_w = 0.002 < 1/15: a sigma point beyond
    s[1, 0] = 0.02
    w = np.array([0.1, 0.1, 0.0, 0.3])
    est = Estimate(x=np.array([1.0 / w[0], *w[1:]]), S=np.diag([0.08 / w[0] ** 2, 0.05, 0.01, 0.05]),
                   t_s=0.0, native=(w, s))
    u = np.array([0.0, 0.3])
    one = f.predict(est, u, 0.05)
    assert one.native is not None
    rep = f.bounded_report(*one.native)
    assert np.allclose(one.x, rep[0]) and np.allclose(one.S, rep[1])
    assert float(one.x[0]) < 15.0
    # the native pair moved by the model only: its w-mean is where the prediction put it,
    # not pulled up to the conditioned mean (which is > 0.1 + 0.08 * 0.5)
    assert abs(float(one.native[0][0]) - 0.1) < 1e-3
    two = f.predict(one, u, 0.05)
    assert abs(float(two.native[0][0]) - 0.1) < 2e-3
