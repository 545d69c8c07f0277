"""Unit tests of the physics and of the ArduPilot-style controllers (no sockets)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest

from sitl.autopilot import Autopilot, BootConfig, Mode
from sitl.params import ParamError, ParamStore, parse_param_lines, profile_overrides
from sitl.physics import (
    PhysicsConfigError,
    RoverModel,
    VehicleState,
    all_finite,
    noiseless,
    sense,
    step,
    wrap_pi,
)

DT = 0.01


def closed_loop(profile: str, cmd: Callable[[float], tuple[float, float]], duration_s: float,
                cfg: RoverModel | None = None, seed: int = 0) -> np.ndarray:
    """GUIDED turn-rate-and-speed loop; rows: t, commanded rate, true rate, true speed."""
    params = ParamStore(profile_overrides(profile))
    ap = Autopilot(params, BootConfig(prearm_delay_s=0.0, ekf_delay_s=0.0))
    cfg = cfg or noiseless(RoverModel())
    rng = np.random.default_rng(seed)
    assert ap.arm(0.0) and ap.set_mode(Mode.GUIDED, 0.0)
    st = VehicleState()
    rows = []
    for _ in range(round(duration_s / DT)):
        rate, speed = cmd(st.t_s)
        ap.set_turn_rate_and_speed(rate, speed, st.t_s)
        steering, throttle = ap.update(st.t_s, DT, sense(st, cfg, rng), st.north_m, st.east_m)
        st = step(st, cfg, steering, throttle, DT, rng)
        rows.append((st.t_s, rate, st.yaw_rate_ned_rad_s, st.speed_m_s))
    return np.array(rows)


def gain_and_lag(a: np.ndarray, t_from: float) -> tuple[float, float]:
    """Least-squares gain g and delay tau of y(t) ~ g r(t - tau) (tau searched on 10 ms grid)."""
    m = a[:, 0] > t_from
    y = a[m, 2]
    best = (math.inf, 0.0, 0.0)
    for k in range(0, 60):
        r = np.interp(a[m, 0] - k * DT, a[:, 0], a[:, 1])
        g = float(r @ y / (r @ r))
        res = float(np.sum((y - g * r) ** 2))
        if res < best[0]:
            best = (res, g, k * DT)
    return best[1], best[2]


def weave(period_s: float, amp: float = 0.15, speed: float = 0.3, start_s: float = 4.0):
    def cmd(t: float) -> tuple[float, float]:
        r = amp * math.sin(2 * math.pi * (t - start_s) / period_s) if t > start_s else 0.0
        return r, speed
    return cmd


def test_default_profile_delivers_a_third_of_the_turn_rate_late() -> None:
    # docs/ardupilot.md: default ArduPilot gave 0.3-0.4 of the commanded turn rate, 100-150 ms late
    a = closed_loop("default", weave(2.0), 12.0)
    g, lag = gain_and_lag(a, 6.0)
    assert 0.3 <= g <= 0.4
    assert 0.10 <= lag <= 0.15


def test_tuned_profile_tracks_turn_rate_at_docking_speed() -> None:
    for period in (2.0, 4.0):
        a = closed_loop("tuned", weave(period), 4.0 + 3 * period)
        g, lag = gain_and_lag(a, 4.0 + period)
        assert 0.9 <= g <= 1.1, period
        assert lag <= 0.08


def test_default_speed_overshoots_a_small_command() -> None:
    a = closed_loop("default", lambda t: (0.0, 0.30), 8.0)
    assert 0.55 <= a[:, 3].max() <= 0.70  # measured on ArduPilot: ~0.62
    assert a[-1, 3] == pytest.approx(0.30, abs=0.01)  # the integrator settles it


def test_tuned_speed_overshoots_less_than_default() -> None:
    d = closed_loop("default", lambda t: (0.0, 0.30), 8.0)
    t = closed_loop("tuned", lambda t: (0.0, 0.30), 8.0)
    assert t[:, 3].max() < d[:, 3].max()
    assert t[-1, 3] == pytest.approx(0.30, abs=0.01)


def test_positive_steering_turns_clockwise_about_the_front_axle() -> None:
    cfg = noiseless(RoverModel())
    rng = np.random.default_rng(0)
    st = VehicleState(speed_m_s=0.5)
    for _ in range(100):
        st = step(st, cfg, 0.2, 0.0, DT, rng)
    # coasting to a stop with the wheels turned right: yaw grew clockwise, path bent east
    assert st.yaw_ned_rad > 0 and st.east_m > 0 and st.north_m > 0


def test_yaw_rate_is_v_over_wheelbase_times_tan_delta() -> None:
    cfg = noiseless(replace(RoverModel(), speed_tau_s=0.01))
    rng = np.random.default_rng(0)
    steer_out = 0.1
    thr = 0.03 + 0.3 / cfg.drive_full_speed_m_s * (1 - cfg.drive_deadband)
    st = VehicleState()
    for _ in range(300):
        st = step(st, cfg, steer_out, thr, DT, rng)
    delta = steer_out * cfg.steer_full_scale_rad
    assert st.steer_rad == pytest.approx(delta, rel=1e-6)
    assert st.speed_m_s == pytest.approx(0.3, rel=1e-3)
    assert st.yaw_rate_ned_rad_s == pytest.approx(0.3 / 0.335 * math.tan(delta), rel=1e-3)


def test_steering_is_limited_to_16_degrees_and_slew_limited() -> None:
    cfg = noiseless(replace(RoverModel(), steer_tau_s=0.0))
    rng = np.random.default_rng(0)
    st = step(VehicleState(), cfg, 1.0, 0.0, DT, rng)
    assert st.steer_rad == pytest.approx(cfg.steer_slew_rad_s * DT)
    for _ in range(100):
        st = step(st, cfg, 1.0, 0.0, DT, rng)
    assert st.steer_rad == pytest.approx(math.radians(16.0))


def test_non_finite_inputs_are_ignored() -> None:
    cfg = RoverModel()
    rng = np.random.default_rng(0)
    st = step(VehicleState(), cfg, math.nan, math.inf, DT, rng)
    assert st.speed_m_s == 0.0 and st.steer_rad == 0.0
    with pytest.raises(PhysicsConfigError):
        step(st, cfg, 0.0, 0.0, 0.0, rng)


def test_same_seed_same_trajectory_different_seed_different() -> None:
    cfg = RoverModel()
    a = closed_loop("default", weave(2.0), 5.0, cfg=cfg, seed=3)
    b = closed_loop("default", weave(2.0), 5.0, cfg=cfg, seed=3)
    c = closed_loop("default", weave(2.0), 5.0, cfg=cfg, seed=4)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_bad_vehicle_config_is_refused() -> None:
    with pytest.raises(PhysicsConfigError, match="wheelbase_m"):
        RoverModel(wheelbase_m=-1.0)
    with pytest.raises(PhysicsConfigError, match="drive_deadband"):
        RoverModel(drive_deadband=0.7)


def test_param_store_validates_and_rounds() -> None:
    p = ParamStore()
    assert p["WP_SPEED"] == 2.0 and p["FS_GCS_TIMEOUT"] == 5.0 and p["MAV_GCS_SYSID"] == 255
    assert p.set("FS_ACTION", 1.6) == 2.0
    with pytest.raises(ParamError, match="outside"):
        p.set("FS_ACTION", 9)
    with pytest.raises(ParamError, match="finite"):
        p.set("WP_SPEED", math.nan)
    with pytest.raises(ParamError, match="unknown"):
        p.set("GUID_TIMEOUT", 3)


def test_param_file_lines() -> None:
    assert parse_param_lines(["# c", "WP_SPEED 1.5", "ATC_STR_RAT_FF,0.9 # x", ""]) == {
        "WP_SPEED": 1.5, "ATC_STR_RAT_FF": 0.9}
    with pytest.raises(ParamError, match="<params>:1"):
        parse_param_lines(["WP_SPEED"])
    with pytest.raises(ParamError, match="not a number"):
        parse_param_lines(["WP_SPEED fast"])


def test_guided_stops_three_seconds_after_last_setpoint() -> None:
    params = ParamStore()
    ap = Autopilot(params, BootConfig(0.0, 0.0))
    cfg = noiseless(RoverModel())
    rng = np.random.default_rng(0)
    ap.arm(0.0)
    ap.set_mode(Mode.GUIDED, 0.0)
    ap.set_turn_rate_and_speed(0.0, 0.3, 0.0)
    st = VehicleState()
    texts = []
    while st.t_s < 6.0:
        s, t = ap.update(st.t_s, DT, sense(st, cfg, rng), 0, 0)
        st = step(st, cfg, s, t, DT, rng)
        texts += [(e.t_s, e.text) for e in ap.drain_events() if e.kind == "statustext"]
    stop = [t for t, txt in texts if txt == "target not received last 3secs, stopping"]
    assert len(stop) == 1 and 3.0 < stop[0] <= 3.02
    assert st.speed_m_s < 0.02


def test_gcs_failsafe_counts_only_mav_gcs_sysid() -> None:
    params = ParamStore({"FS_GCS_ENABLE": 1})
    ap = Autopilot(params, BootConfig(0.0, 0.0))
    s = sense(VehicleState(), noiseless(RoverModel()), np.random.default_rng(0))
    ap.arm(0.0)
    ap.set_mode(Mode.GUIDED, 0.0)
    ap.gcs_heartbeat(255, 0.0)
    t = 0.0
    while t < 10.0 and ap.mode == Mode.GUIDED:
        ap.gcs_heartbeat(200, t)  # another system's heartbeats do not count
        ap.update(t, DT, s, 0, 0)
        t += DT
    assert ap.mode == Mode.HOLD
    assert 6.5 < t < 6.6  # FS_GCS_TIMEOUT 5 s, then FS_TIMEOUT 1.5 s


def test_wrap_pi_lands_in_minus_pi_to_pi() -> None:
    rng = np.random.default_rng(7)
    edge = math.nextafter(-math.pi, -math.inf)  # (a + pi) % 2pi rounds up to 2pi here
    for a in [edge, math.pi, -math.pi, 3 * math.pi, 0.0, *rng.uniform(-1e4, 1e4, 500)]:
        w = wrap_pi(float(a))
        assert -math.pi <= w < math.pi
        assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)
        assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)


def test_all_finite() -> None:
    assert all_finite() and all_finite(0, 1.5, -1e308)
    for bad in (math.nan, math.inf, -math.inf):
        assert not all_finite(bad) and not all_finite(1.0, bad)
