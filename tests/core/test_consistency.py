"""Consistency figures: NEES and NIS on a linear Gaussian system where a consistent filter is
known to give chi-square statistics, the chi-square bands against hand values, the camera row's
predicted innovation variance against a dense computation, and the figures ``lqd-hil simulate``
reports (exclusions, JSON fields, README)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from lqd_hil.cli import main
from lqd_hil.config import Config, ConfigError
from lqd_hil.estimation.consistency import mean_band, nees, state_error
from lqd_hil.estimation.estimator import make_estimator, tria
from lqd_hil.estimation.srekf import SquareRootEKF
from lqd_hil.model import H, wrap_angle
from lqd_hil.sim.closed_loop import NEES_TIMES_S, Scenario, run_once
from lqd_hil.sim.montecarlo import consistency

Z95 = 1.959963984540054


def _wilson_hilferty(k: int, z: float) -> float:
    """Chi-square quantile by the Wilson-Hilferty cube (within 0.1 % for k >= 100)."""
    c = 2.0 / (9.0 * k)
    return k * (1.0 - c + z * math.sqrt(c)) ** 3


def test_mean_band_matches_hand_values():
    # Tabulated chi-square quantiles: 4 dof 0.4844 / 11.1433, 1 dof 0.000982 / 5.0239.
    assert mean_band(4, 1) == pytest.approx((0.4844, 11.1433), abs=1e-4)
    assert mean_band(1, 1) == pytest.approx((0.000982, 5.0239), abs=1e-4)
    lo, hi = mean_band(4, 100)  # the band of the mean over 100 runs: chi2(400) / 100
    assert lo == pytest.approx(_wilson_hilferty(400, -Z95) / 100, rel=1e-3)
    assert hi == pytest.approx(_wilson_hilferty(400, Z95) / 100, rel=1e-3)
    assert 3.45 < lo < 3.48 and 4.56 < hi < 4.59
    with pytest.raises(ValueError):
        mean_band(4, 0)


def test_state_error_wraps_the_angles_only():
    e = state_error(np.array([5.0, math.pi - 0.01, -math.pi + 0.02, 1.0]),
                    np.array([4.0, -math.pi + 0.01, math.pi - 0.02, 0.5]))
    assert e == pytest.approx([1.0, -0.02, 0.04, 0.5])


def _four_state() -> Config:
    return Config().replace(estimator={"travel_offset": False, "gyro_bias": False})


def _linear_campaign(runs: int, steps: int,
                     seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[float]]:
    """A linear Gaussian system run by the filters' own square-root measurement update (the three
    rows are linear) with an exact linear prediction: rho_dot = -V, the angles and V random walks.
    Bearing and heading sit at pi, so the (wrapped) truth crosses +-pi in about half the runs while
    the filter's mean stays continuous. Returns the final errors e (runs, 4) unwrapped, the final
    square roots, the final NEES and the camera NIS of every update."""
    cfg = _four_state()
    ekf = SquareRootEKF.from_config(cfg)
    rng = np.random.default_rng(seed)
    dt = 0.1
    f = np.eye(4)
    f[0, 3] = -dt
    q_sqrt = np.diag(np.sqrt(np.array([0.02, 1e-4, 2e-4, 0.01]) * dt))
    meas_sd = np.sqrt(np.asarray(cfg.estimator.measurement_noise, dtype=float))
    x0 = np.array([5.0, math.pi - 0.01, math.pi - 0.01, 0.5])
    s0 = np.diag([1.0, 0.05, 0.05, 0.1])
    raw = np.zeros((runs, 4))
    roots = np.zeros((runs, 4, 4))
    values = np.zeros(runs)
    nis: list[float] = []
    for r in range(runs):
        truth = x0 + s0 @ rng.standard_normal(4)
        x, s = x0.copy(), s0.copy()
        for _ in range(steps):
            truth = f @ truth + q_sqrt @ rng.standard_normal(4)
            truth[1:3] = [wrap_angle(truth[1]), wrap_angle(truth[2])]
            x = f @ x
            s = tria(np.hstack((f @ s, q_sqrt)))
            zt = H @ truth + meas_sd * rng.standard_normal(3)
            z = (wrap_angle(zt[0]), wrap_angle(zt[1]), float(zt[2]))
            post, info = ekf.sqrt_update(x, s, False, float(x[0]), z)
            assert post is not None and info.used[0]
            x, s = post
            nis.append(float(info.camera_nis))  # type: ignore[arg-type]
        raw[r] = x - truth
        roots[r] = s
        values[r] = nees(x, s, truth)
    return raw, roots, values, nis


def test_nees_and_nis_of_a_consistent_linear_filter_have_their_chi_square_means():
    runs = 400
    raw, roots, values, nis = _linear_campaign(runs, 30, seed=11)
    # Mean of 400 chi2(4) samples: 4 with sd sqrt(8 / 400) = 0.14.
    assert abs(values.mean() - 4.0) < 0.5
    lo, hi = mean_band(4, 1)
    assert 0.9 < np.mean((values >= lo) & (values <= hi)) < 0.99
    # 12000 chi2(1) samples: 1 with sd 0.013.
    assert abs(np.mean(nis) - 1.0) < 0.06
    # The tolerance separates the wrong normalisations: S instead of S S^T, and unwrapped angles.
    wrapped = np.array([state_error(e, np.zeros(4)) for e in raw])
    with_s = np.array([float(e @ np.linalg.solve(s, e)) for e, s in zip(wrapped, roots, strict=True)])
    assert abs(with_s.mean() - 4.0) > 2.0
    unwrapped = np.array([float(e @ np.linalg.solve(s @ s.T, e)) for e, s in zip(raw, roots, strict=True)])
    assert np.any(np.abs(raw[:, 1:3]) > math.pi)  # the truth did cross the wrap
    assert abs(unwrapped.mean() - 4.0) > 100.0


def test_camera_predicted_sd_is_the_dense_innovation_variance():
    cfg = _four_state()
    ekf = SquareRootEKF.from_config(cfg)
    rng = np.random.default_rng(4)
    a = rng.standard_normal((4, 4)) * 0.1
    s = np.linalg.cholesky(a @ a.T + 1e-3 * np.eye(4))
    x = np.array([4.0, 0.1, 0.05, 0.4])
    post, info = ekf.sqrt_update(x, s, False, 4.0, (0.12, None, None))
    assert post is not None
    r = float(cfg.estimator.measurement_noise[0])
    var = float(H[0] @ (s @ s.T) @ H[0]) + r
    assert info.camera_sd_rad == pytest.approx(math.sqrt(var), rel=1e-12)
    assert info.camera_nis == pytest.approx((0.12 - 0.05) ** 2 / var, rel=1e-9)
    _, no_camera = ekf.sqrt_update(x, s, False, 4.0, (None, 0.05, None))
    assert no_camera.camera_sd_rad is None and no_camera.camera_nis is None


def test_consistency_excludes_failed_and_ended_runs():
    cfg = Config()
    base, _ = run_once(cfg, Scenario.named("fig8"), seed=2, run_index=0, horizon_s=11.0)
    assert base.nees_at[0] is not None and base.nees_at[1] is not None
    assert base.nees_at[2] is None  # the horizon ended before 15 s
    assert base.camera_updates > 50 and base.camera_nis_sum > 0.0
    failed = dataclasses.replace(base, filter_failed=True, nees_at=(None, None, None),
                                 camera_nis_sum=0.0, camera_updates=0)
    wild = dataclasses.replace(base, nees_at=(1e6, base.nees_at[1], None))
    c = consistency([base, failed, wild])
    at = c["nees"]["at_s"]
    assert c["nees"]["filter_failed"] == 1
    assert at["5"]["runs"] == 2 and at["5"]["ended_before"] == 0
    assert at["5"]["mean"] == pytest.approx((base.nees_at[0] + 1e6) / 2)
    assert at["5"]["band"] == pytest.approx(list(mean_band(4, 2)))
    assert at["5"]["runs_in_band"] == pytest.approx(0.5 if mean_band(4, 1)[0] <= base.nees_at[0] <= 11.1433
                                                    else 0.0)
    assert at["5"]["inside"] is False
    assert at["15"] == {"mean": None, "band": None, "inside": None, "runs": 0, "ended_before": 2,
                        "runs_in_band": None}
    assert c["nis_camera"]["updates"] == 2 * base.camera_updates
    assert c["nis_camera"]["mean"] == pytest.approx(base.camera_nis_sum / base.camera_updates)


def test_simulate_json_reports_nees_and_nis(capsys):
    assert main(["simulate", "--runs", "2", "--workers", "1", "--json", "--per-run", "--seed", "3",
                 "--horizon", "12"]) == 0
    out = json.loads(capsys.readouterr().out)
    nees_at = out["nees"]["at_s"]
    assert set(nees_at) == {f"{t:g}" for t in NEES_TIMES_S}
    for t in ("5", "10"):
        e = nees_at[t]
        assert e["runs"] + e["ended_before"] == 2 and e["runs"] >= 1
        assert e["band"] == pytest.approx(list(mean_band(4, e["runs"])))
        assert math.isfinite(e["mean"]) and 0.0 <= e["runs_in_band"] <= 1.0
    assert nees_at["15"]["runs"] == 0 and nees_at["15"]["ended_before"] == 2
    assert out["nees"]["per_run_band"] == pytest.approx(list(mean_band(4, 1)))
    nis = out["nis_camera"]
    assert nis["updates"] == sum(r["camera_updates"] for r in out["per_run"]) > 0
    assert nis["band"] == pytest.approx(list(mean_band(1, nis["updates"])))
    assert all(len(r["nees_at"]) == 3 for r in out["per_run"])
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    for key in ("nees", "nis_camera"):
        assert f"`{key}`" in readme, f"README does not document simulate's JSON key {key}"


# ---- the camera row's innovation gate (estimator.camera_gate_sd) ----------------------------
@pytest.mark.parametrize("kind", ["srekf", "srukf"])
def test_camera_gate_rejects_a_wild_bearing_only_when_on(kind):
    off = Config().replace(estimator={"kind": kind})
    on = off.replace(estimator={"camera_gate_sd": 4.0})
    wild, mild = 0.5, 0.01  # rad from the predicted bearing; inside the 30 deg half view
    results = {}
    for name, cfg in (("off", off), ("on", on)):
        est_f = make_estimator(cfg)
        prior = est_f.initial(np.array([5.0, 0.0, 0.0, 0.3]), np.asarray(cfg.estimator.initial_covariance))
        results[name] = (prior, *est_f.update(prior, (wild, 0.0, 0.3)),
                         *est_f.update(prior, (mild, 0.0, 0.3)))
    prior, post_off, info_off, _, mild_off = results["off"]
    _, post_on, info_on, _, mild_on = results["on"]
    # The same innovation and predicted sd either way, beyond 4 sd of it.
    assert info_on.innovation[0] == info_off.innovation[0] == pytest.approx(wild)
    assert info_on.camera_sd_rad == pytest.approx(info_off.camera_sd_rad)
    assert wild > 4.0 * info_on.camera_sd_rad
    assert not info_off.camera_gated and info_off.used[0]
    assert info_on.camera_gated and not info_on.used[0] and info_on.used[1]
    # Gate off: the bearing moves the estimate; gate on: only the compass and speed rows applied.
    moved_off = abs(wrap_angle(float(post_off.x[1] - post_off.x[2]) - float(prior.x[1] - prior.x[2])))
    moved_on = abs(wrap_angle(float(post_on.x[1] - post_on.x[2]) - float(prior.x[1] - prior.x[2])))
    assert moved_off > 0.1 and moved_on < 1e-3
    # A bearing inside the gate is applied the same with the gate on.
    assert mild_on.used[0] and not mild_on.camera_gated and mild_on == mild_off


@pytest.mark.parametrize("value", [0.5, -1.0, math.inf, math.nan])
def test_camera_gate_sd_out_of_range_is_a_config_error(value):
    with pytest.raises(ConfigError) as e:
        Config().replace(estimator={"camera_gate_sd": value})
    assert e.value.key == "estimator.camera_gate_sd"
    assert Config().estimator.camera_gate_sd == 0.0  # off by default


def test_simulate_counts_gated_camera_bearings(tmp_path, capsys):
    base = ["simulate", "--runs", "1", "--workers", "1", "--json", "--seed", "3", "--horizon", "6"]
    assert main(base) == 0
    off = json.loads(capsys.readouterr().out)
    gate = tmp_path / "gate.toml"
    gate.write_text("[estimator]\ncamera_gate_sd = 1.0\n")  # about a third of the bearings
    assert main([*base, "--config", str(gate)]) == 0
    on = json.loads(capsys.readouterr().out)
    assert off["camera_gated"] == 0
    assert 0.1 * off["nis_camera"]["updates"] < on["camera_gated"] < 0.6 * off["nis_camera"]["updates"]


def test_a_run_whose_filter_fails_is_marked_and_carries_no_figures(monkeypatch):
    """From the 60th prediction (3 s) the EKF's factorisation gives NaN: the core aborts with an
    estimator failure, and the run reports no NEES and no NIS."""
    from lqd_hil.estimation import srekf

    real = srekf.tria_rows
    calls = {"n": 0}

    def nan_late(b: np.ndarray, n: int) -> np.ndarray:
        calls["n"] += 1
        out = real(b, n)
        return np.full_like(out, math.nan) if calls["n"] > 60 else out

    monkeypatch.setattr(srekf, "tria_rows", nan_late)
    res, _ = run_once(Config(), Scenario.named("fig8"), seed=2, run_index=0, horizon_s=8.0)
    assert res.reason == "estimator_failure" and res.filter_failed
    assert res.nees_at == (None, None, None) and res.camera_updates == 0
    monkeypatch.undo()
    ok, _ = run_once(Config(), Scenario.named("fig8"), seed=2, run_index=0, horizon_s=8.0)
    assert not ok.filter_failed and ok.nees_at[0] is not None and ok.camera_updates > 0


# ---- a consistency campaign: the truth drawn from the filter's prior --------------------------
def test_truth_from_prior_has_the_prior_moments():
    """4000 seeded draws: the truth's [rho, beta, psi, V], crab and gyro bias have the prior's
    means and standard deviations (within 4 standard errors; rho's redraw outside [1, 15] m moves
    its moments by less than that)."""
    cfg = Config()
    ec = cfg.estimator
    sc = dataclasses.replace(Scenario.named("range-offset"), truth_from_prior=True)
    rng = np.random.default_rng(11)
    rows = []
    for _ in range(4000):
        pose, imp = sc.draw_from_prior(cfg, rng)
        rows.append([pose.range_m, pose.bearing_rad, pose.theta_rad, pose.speed_m_s, imp.crab_rad,
                     imp.gyro_bias_rad_s])
    a = np.array(rows)
    mean = np.array([sc.filter_range_m, 0.0, 0.0, 0.0, math.radians(ec.travel_offset_deg), 0.0])
    sd = np.array([*np.sqrt(ec.initial_covariance), math.radians(ec.travel_offset_sd_deg),
                   math.radians(ec.gyro_bias_sd_deg_s)])
    se = sd / math.sqrt(a.shape[0])
    assert np.all(np.abs(a.mean(axis=0) - mean) < 4.0 * se)
    assert np.all(np.abs(a.std(axis=0) / sd - 1.0) < 4.0 / math.sqrt(2.0 * a.shape[0]))
    assert a[:, 0].min() >= 1.0
    # without the auxiliary states the scenario's sensors stay as they are
    plain = cfg.replace(estimator={"travel_offset": False, "gyro_bias": False})
    _pose, imp = sc.draw_from_prior(plain, rng)
    assert imp == sc.imperfections


def test_truth_from_prior_changes_only_the_truth(capsys):
    """The same seed with and without --truth-from-prior: another true start (not range-offset's
    fixed 6 m), the default campaign as before."""
    sc = Scenario.named("range-offset")
    base, _ = run_once(Config(), sc, 1, 0, horizon_s=1.0)
    again, _ = run_once(Config(), sc, 1, 0, horizon_s=1.0)
    drawn, _ = run_once(Config(), dataclasses.replace(sc, truth_from_prior=True), 1, 0, horizon_s=1.0)
    untimed = lambda r: dataclasses.replace(r, median_step_ms=0.0)  # noqa: E731
    assert untimed(base) == untimed(again) and base.true_initial_range_m == 6.0
    assert drawn.true_initial_range_m != 6.0
    assert main(["simulate", "--scenario", "range-offset", "--runs", "1", "--workers", "1", "--json",
                 "--per-run", "--horizon", "1", "--truth-from-prior"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["per_run"][0]["true_initial_range_m"] == pytest.approx(drawn.true_initial_range_m)
