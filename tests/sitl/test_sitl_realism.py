"""The realism profile: each effect measured on a real ArduPilot Rover SITL comes out of the
emulator (docs/sitl.md, "Realism profile"). In-process, on the emulator's own 0.01 s ticks:
the CLI's profile resolution, then the same EmulatorBase + Autopilot loop the emulator runs."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from sitl.autopilot import Autopilot, Mode
from sitl.base import TICK_S, EmulatorBase
from sitl.cli import build, build_parser, parse_args
from sitl.profiles import PROFILES, UNSET

DATA = Path(__file__).resolve().parents[3] / "shared" / "data" / "ardupilot-rover-sitl"
#: ATTITUDE/VFR_HUD were recorded at 25 Hz on the real SITL: the fits sample the emulator alike
SAMPLE_EVERY = 4
SETPOINT_EVERY = 5  # the runtime's 20 Hz

Command = Callable[[float], tuple[float, float]]

# what ArduPilot Rover 4.7 SITL said (recorded), spelled out here rather than taken from sitl/
ARM_GYROS_TEXT = "Arm: Gyros inconsistent"
ARM_AHRS_TEXT = "Arm: AHRS: not using configured AHRS type"
AHRS_ACTIVE_TEXT = "AHRS: EKF3 active"
PREARM_TEXT = "PreArm: AHRS: waiting for home"


def vehicle(*argv: str) -> tuple[EmulatorBase, Autopilot]:
    """The emulator's vehicle and autopilot as ``lqd-sitl ARGV`` configures them, armed, GUIDED."""
    cfg, params = build(parse_args(["--no-camera", "--ekf-delay", "0", *argv]))
    world = EmulatorBase(cfg.vehicle, cfg.scene, cfg.seed, cfg.record_dt_s, None, None)
    ap = Autopilot(params, cfg.boot)
    assert ap.arm(0.0, force=True) and ap.set_mode(Mode.GUIDED, 0.0)
    return world, ap


def drive(world: EmulatorBase, ap: Autopilot, cmd: Command, duration_s: float) -> np.ndarray:
    """Rows per tick: t, commanded rate, ATTITUDE yaw, yawspeed, VFR_HUD speed, true north,
    east, yaw, yaw rate, speed."""
    rows = []
    n = 0
    while world.t_s < duration_s - 1e-9:
        if n % SETPOINT_EVERY == 0:
            rate, speed = cmd(world.t_s)
            ap.set_turn_rate_and_speed(rate, speed, world.t_s)
        n += 1
        s, t = ap.update(world.t_s, TICK_S, world.sensor, world.state.north_m, world.state.east_m)
        world.step_physics(s, t)
        st, se = world.state, world.sensor
        rows.append((world.t_s, rate, se.yaw_ned_rad, se.yaw_rate_ned_rad_s, se.speed_m_s,
                     st.north_m, st.east_m, st.yaw_ned_rad, st.yaw_rate_ned_rad_s, st.speed_m_s))
    return np.array(rows)


def fit_gain_lag(t: np.ndarray, y: np.ndarray, t_cmd: np.ndarray,
                 cmd: np.ndarray) -> tuple[float, float]:
    """Least squares y(t) ~ g cmd(t - tau), the command held between setpoints (10 ms grid)."""
    best = (math.inf, 0.0, 0.0)
    for k in range(40):
        lag = k * 0.01
        idx = np.clip(np.searchsorted(t_cmd, t - lag + 1e-9, side="right") - 1, 0, None)
        c = cmd[idx]
        g = float(c @ y / (c @ c))
        res = float(np.sum((y - g * c) ** 2))
        if res < best[0]:
            best = (res, g, lag)
    return best[1], best[2]


def turn_fits(a: np.ndarray, t_from: float = 0.0) -> tuple[tuple[float, float], tuple[float, float]]:
    """(gain, lag) of the yaw derivative and of yawspeed against the command, sampled at 25 Hz."""
    s = a[SAMPLE_EVERY - 1::SAMPLE_EVERY]
    s = s[s[:, 0] >= t_from]
    yaw_rate = np.gradient(np.unwrap(s[:, 2]), s[:, 0])
    t_cmd, cmd = a[::SETPOINT_EVERY, 0] - TICK_S, a[::SETPOINT_EVERY, 1]
    return (fit_gain_lag(s[:, 0], yaw_rate, t_cmd, cmd),
            fit_gain_lag(s[:, 0], s[:, 3], t_cmd, cmd))


#: The runtime's turn-rate command on the real SITL (run lqd-1, every 0.25 s, deg/s clockwise)
#: at 0.3 m/s: a hard turn that decays, then a slow drift and a late correction.
RECORDED_RATE_DEG_S = np.array([
    0.0, -0.1, 3.4, 13.7, 3.0, -11.7, -13.1, -9.5, -6.8, -5.0, -3.8, -2.9, -2.3, -1.8, -1.3, -0.9,
    -0.6, -0.5, -0.3, -0.3, -0.3, -0.5, -0.6, -0.7, -0.8, -0.9, -1.0, -1.0, -1.0, -1.0, -1.0,
    -1.0, -1.0, -1.0, -1.0, -1.1, -1.1, -1.1, -1.2, -1.2, -1.2, -1.3, -1.3, -1.3, -1.4, -1.4,
    -1.5, -1.5, -1.6, -1.7, -1.7, -1.8, -1.9, -2.0, -2.1, -2.2, -2.3, -2.4, -2.5, -2.7, -2.9,
    -3.1, -3.4, -3.8, -8.2, -9.1, -10.1, 9.9, 10.4, 8.7, 6.2, 4.7, 3.0, 2.4])


def lqd_like(t: float) -> tuple[float, float]:
    """The recorded command (held between its 0.25 s samples) at 0.3 m/s, rad/s NED."""
    k = min(int(t / 0.25), len(RECORDED_RATE_DEG_S) - 1)
    return math.radians(float(RECORDED_RATE_DEG_S[k])), 0.3


# --- the profile table ---------------------------------------------------------------------

def test_every_profile_sets_the_same_options_and_each_is_an_option() -> None:
    dests = {a.dest for a in build_parser()._actions}
    keys = [set(t) for t in PROFILES.values()]
    assert all(k == keys[0] for k in keys)
    assert keys[0] <= dests
    for dest in keys[0]:  # every profiled option is left unset by the parser itself
        assert build_parser().get_default(dest) is UNSET


def test_profile_supplies_defaults_and_explicit_options_win() -> None:
    ideal = parse_args([])
    real = parse_args(["--profile", "realism"])
    assert ideal.profile == "ideal" and ideal.crab_deg == 0.0 and ideal.gyro_bias_deg_s == 0.0
    assert real.crab_deg == -1.6 and real.gyro_bias_deg_s == 0.18 and real.gyro_delay_s == 0.06
    assert real.prearm_delay == 30.0 and real.prearm_texts == "ekf3"
    mixed = parse_args(["--profile", "realism", "--crab-deg", "0.5", "--prearm-delay", "2"])
    assert mixed.crab_deg == 0.5 and mixed.prearm_delay == 2.0 and mixed.gyro_delay_s == 0.06
    cfg, _ = build(parse_args(["--profile", "realism", "--no-camera"]))
    assert cfg.vehicle.crab_rad == pytest.approx(math.radians(-1.6))
    assert cfg.vehicle.gyro_bias_rad_s == pytest.approx(math.radians(0.18))
    assert cfg.boot.prearm_delay_s == 30.0 and cfg.boot.gyro_cal_delay_s == 10.0


# --- 2. crab -------------------------------------------------------------------------------

@pytest.mark.parametrize(("profile", "crab_deg"), [("ideal", 0.0), ("realism", -1.6)])
def test_travel_is_offset_from_the_reported_heading_by_the_crab(profile: str,
                                                                crab_deg: float) -> None:
    world, ap = vehicle("--profile", profile, "--seed", "3")
    a = drive(world, ap, lambda t: (0.0, 0.3), 12.0)
    m = a[:, 0] > 2.0
    dn, de = np.diff(a[m, 5]), np.diff(a[m, 6])
    course = np.arctan2(de, dn)
    yaw = a[m, 2][1:]
    off = np.degrees(np.angle(np.exp(1j * (course - yaw))))
    assert float(np.mean(off)) == pytest.approx(crab_deg, abs=0.15)
    # the camera renders along the true body heading: travel is crab off it as well
    body = np.degrees(np.angle(np.exp(1j * (course - a[m, 7][1:]))))
    assert float(np.mean(body)) == pytest.approx(crab_deg, abs=0.05)


# --- 3. gyro -------------------------------------------------------------------------------

def test_gyro_bias_and_delay_and_a_precise_heading() -> None:
    world, ap = vehicle("--profile", "realism", "--seed", "5")
    a = drive(world, ap, lqd_like, 18.0)
    # real SITL: yawspeed integrates to 8.9 deg while yaw turns 12.2 deg (both clockwise
    # negative there): gyro - true = +0.18..0.19 deg/s; integrated here over the gyro's own
    # (60 ms later) window so that its delay does not count as bias
    k = 6
    yaw = np.unwrap(a[:, 2])
    turned = float(yaw[-1 - k] - yaw[0])
    integrated = float(np.trapezoid(a[k:, 3], a[k:, 0]))
    span = float(a[-1, 0] - a[k, 0])
    assert math.degrees(integrated - turned) / span == pytest.approx(0.18, abs=0.02)
    # the gyro is 60 ms behind the true yaw rate (bias removed)
    true_rate = a[:, 8]
    errs = [float(np.mean((a[k:, 3] - math.radians(0.18) - true_rate[:len(a) - k]) ** 2))
            for k in range(15)]
    assert int(np.argmin(errs)) * TICK_S == pytest.approx(0.06, abs=0.005)
    # heading good to ~0.06 deg
    yaw_err = np.degrees(np.angle(np.exp(1j * (a[:, 2] - a[:, 7]))))
    assert float(np.std(yaw_err)) == pytest.approx(0.06, abs=0.01)


def test_ideal_gyro_has_no_bias_and_no_delay() -> None:
    world, ap = vehicle("--seed", "5")
    a = drive(world, ap, lqd_like, 18.0)
    s = a[SAMPLE_EVERY - 1::SAMPLE_EVERY]
    turned = float(np.unwrap(s[:, 2])[-1] - np.unwrap(s[:, 2])[0])
    integrated = float(np.trapezoid(s[:, 3], s[:, 0]))
    assert abs(math.degrees(integrated - turned) / (s[-1, 0] - s[0, 0])) < 0.03


# --- 4. speed ------------------------------------------------------------------------------

def test_speed_overshoots_dips_and_settles_as_on_the_real_sitl() -> None:
    world, ap = vehicle("--profile", "realism")
    a = drive(world, ap, lambda t: (0.0, 0.3), 10.0)
    t, vfr, true = a[:, 0], a[:, 4], a[:, 9]
    i = int(np.argmax(vfr))
    # real: 0.61-0.62 m/s (VFR_HUD) at 1.3 s
    assert 0.58 <= vfr[i] <= 0.65 and 1.0 <= t[i] <= 1.5
    # real: dips to 0.25 at 4 s
    late = (t > 2.5) & (t < 6.0)
    j = int(np.argmin(np.where(late, vfr, np.inf)))
    assert 0.22 <= vfr[j] <= 0.28 and 3.5 <= t[j] <= 4.6
    # real: settled after about 5 s
    assert np.all(np.abs(vfr[t > 6.0] - 0.3) < 0.02)
    # real: VFR_HUD ground speed 5.4 % below the speed of the positions
    moving = true > 0.1
    assert float(np.median(vfr[moving] / true[moving])) == pytest.approx(0.946, abs=0.01)


def test_ideal_speed_responds_faster_than_realism() -> None:
    world, ap = vehicle()
    a = drive(world, ap, lambda t: (0.0, 0.3), 4.0)
    assert a[int(np.argmax(a[:, 4])), 0] < 0.8  # peaks within 0.8 s; realism at 1.0-1.5 s


def test_small_speed_commands_creep() -> None:
    """Real SITL: 0.04-0.07 m/s through the last half metre for 6-7 s on small commands."""
    world, ap = vehicle("--profile", "realism")
    a = drive(world, ap, lambda t: (0.0, 0.3 if t < 6.0 else 0.05), 16.0)
    t, true = a[:, 0], a[:, 9]
    creeping = (t > 9.0) & (true > 0.0)
    assert np.all(true[t > 9.0] > 0.02)  # it keeps moving
    assert 0.035 <= float(np.mean(true[creeping])) <= 0.07


# --- 5. turn rate --------------------------------------------------------------------------

def test_turn_rate_is_0_39_of_the_command_and_late() -> None:
    world, ap = vehicle("--profile", "realism", "--seed", "2")
    a = drive(world, ap, lqd_like, 18.0)
    (g_yaw, lag_yaw), (g_gyro, lag_gyro) = turn_fits(a)
    # real SITL, the same fits on the recorded runs: yawspeed 0.38-0.39 of the command,
    # 0.13-0.14 s late; yaw itself 0.05-0.06 s late
    assert g_gyro == pytest.approx(0.39, abs=0.04)
    assert 0.11 <= lag_gyro <= 0.17
    assert g_yaw == pytest.approx(0.40, abs=0.05)
    assert 0.03 <= lag_yaw <= 0.10
    s = a[SAMPLE_EVERY - 1::SAMPLE_EVERY]
    yaw_rate = np.convolve(np.gradient(np.unwrap(s[:, 2]), s[:, 0]), np.ones(5) / 5, "same")
    peak = math.degrees(float(np.max(np.abs(yaw_rate))))
    assert 6.5 <= peak <= 10.0  # real, measured alike: 8.3-8.5 deg/s for this 14 deg/s command


# --- 6. start-up ---------------------------------------------------------------------------

def _arm_texts(ap: Autopilot, t: float) -> tuple[bool, list[str]]:
    ok = ap.arm(t)
    texts = [e.text for e in ap.drain_events() if e.kind == "statustext"]
    return ok, texts


def test_realism_start_up_refuses_arming_with_ardupilots_texts() -> None:
    cfg, params = build(parse_args(["--profile", "realism", "--no-camera"]))
    ap = Autopilot(params, cfg.boot)
    assert _arm_texts(ap, 1.0) == (False, [ARM_GYROS_TEXT, ARM_AHRS_TEXT])
    assert _arm_texts(ap, 12.0) == (False, [ARM_AHRS_TEXT])
    assert _arm_texts(ap, 29.9) == (False, [ARM_AHRS_TEXT])
    t, announced = 0.0, []
    while t < 31.0 and not announced:
        ap.update(t, TICK_S, EmulatorBase(cfg.vehicle, cfg.scene, 0, 0.05, None, None).sensor, 0, 0)
        announced = [e for e in ap.drain_events() if e.text == AHRS_ACTIVE_TEXT]
        t += 0.5
    assert announced and announced[0].t_s == pytest.approx(30.0)
    ok, texts = _arm_texts(ap, 30.5)
    assert ok and ARM_AHRS_TEXT not in texts


def test_ideal_start_up_keeps_the_short_prearm_text() -> None:
    cfg, params = build(parse_args(["--no-camera"]))
    ap = Autopilot(params, cfg.boot)
    assert _arm_texts(ap, 1.0) == (False, [PREARM_TEXT])
    assert ap.arm(10.0)


# --- the recorded runs themselves (skipped without the data) --------------------------------

def _recorded(name: str) -> dict[str, np.ndarray]:
    from pymavlink import mavutil

    path = DATA / f"{name}.tlog"
    if not path.is_file():
        pytest.skip("the recorded ArduPilot SITL runs are not in this checkout")
    conn = mavutil.mavlink_connection(str(path))
    att, sat, vfr = [], [], []
    try:
        while (m := conn.recv_match()) is not None:
            kind = m.get_type()
            if kind == "ATTITUDE":
                att.append((m._timestamp, m.time_boot_ms / 1000, m.yaw, m.yawspeed))
            elif kind == "SET_ATTITUDE_TARGET":
                sat.append((m._timestamp, m.body_yaw_rate, m.thrust))
            elif kind == "VFR_HUD":
                vfr.append((m._timestamp, m.groundspeed))
    finally:
        conn.close()
    a, s, v = np.array(att), np.array(sat), np.array(vfr)
    t0 = s[0, 0]
    return {"att": a, "cmd_t": s[:, 0] - t0, "cmd_rate": s[:, 1], "cmd_speed": s[:, 2] * 5.0,
            "vfr_t": v[:, 0] - t0, "vfr": v[:, 1], "att_t": a[:, 0] - t0}


@pytest.mark.parametrize("run", ["lqd-1", "ce-1"])
def test_replaying_a_recorded_run_gives_its_speed_and_turn_rate(run: str) -> None:
    rec = _recorded(run)
    ct, rate, speed = rec["cmd_t"], rec["cmd_rate"], rec["cmd_speed"]

    def cmd(t: float) -> tuple[float, float]:
        k = max(0, int(np.searchsorted(ct, t + 1e-9, side="right")) - 1)
        return float(rate[k]), float(speed[k])

    errors = {}
    for profile in ("ideal", "realism"):
        world, ap = vehicle("--profile", profile)
        a = drive(world, ap, cmd, float(ct[-1]))
        m = (rec["vfr_t"] > 0) & (rec["vfr_t"] < a[-1, 0])
        sim = np.interp(rec["vfr_t"][m], a[:, 0], a[:, 4])
        errors[profile] = float(np.sqrt(np.mean((sim - rec["vfr"][m]) ** 2)))
        if profile == "realism":
            (_, _), (g_sim, lag_sim) = turn_fits(a)
            att_m = (rec["att_t"] > 0) & (rec["att_t"] < ct[-1])
            g_real, lag_real = fit_gain_lag(rec["att_t"][att_m], rec["att"][att_m, 3], ct, rate)
            assert g_sim == pytest.approx(g_real, abs=0.1)
            assert lag_sim == pytest.approx(lag_real, abs=0.06)
    assert errors["realism"] < 0.04
    assert errors["ideal"] > 1.5 * errors["realism"]
