"""The emulated DOCK mode and its target estimator (sitl/dock.py) against what ArduPilot's source
says (docs/dock_mode.md): refusals, LANDING_TARGET's frame, signs and distance, the approach,
the stop at DOCK_STOP_DIST and the slide below 0.5 m/s. In-process on the emulator's 0.01 s
ticks; the camera is replaced by the bearing and range of the true pose, computed here."""

from __future__ import annotations

import math

import pytest

from sitl.autopilot import Autopilot, Mode
from sitl.base import TICK_S, EmulatorBase
from sitl.cli import build, parse_args
from sitl.dock import LandingTarget, line_of_sight_body

MAV_FRAME_BODY_FRD = 12
MAV_FRAME_LOCAL_NED = 1
PLND = ("--param", "PLND_ENABLED=1", "--param", "PLND_TYPE=1")
FRAME_EVERY = 8  # LANDING_TARGET at 12.5 Hz, as the runtime sends with a 12 frames/s camera


def rover(*argv: str, pylon: tuple[float, float] = (6.0, 0.4)) -> tuple[EmulatorBase, Autopilot]:
    cfg, params = build(parse_args(["--no-camera", "--ekf-delay", "0", "--no-noise",
                                    f"--pylon-north={pylon[0]}", f"--pylon-east={pylon[1]}",
                                    *argv]))
    world = EmulatorBase(cfg.vehicle, cfg.scene, cfg.seed, cfg.record_dt_s, None, None)
    ap = Autopilot(params, cfg.boot)
    assert ap.arm(0.0, force=True)
    return world, ap


def sighting(world: EmulatorBase, frame: int = MAV_FRAME_BODY_FRD,
             scale: float = 1.0) -> tuple[LandingTarget, float]:
    """LANDING_TARGET of the true pose (angle_x + to the right) and the true range."""
    st, sc = world.state, world.scene
    dn, de = sc.pylon_north_m - st.north_m, sc.pylon_east_m - st.east_m
    c, s = math.cos(st.yaw_ned_rad), math.sin(st.yaw_ned_rad)
    right, ahead = -s * dn + c * de, c * dn + s * de
    rng = math.hypot(dn, de)
    return LandingTarget(frame, math.atan2(right, ahead), 0.0, rng * scale), rng


def fly(world: EmulatorBase, ap: Autopilot, duration_s: float, *, send: bool = True,
        enter_dock: bool = True, min_range_m: float = 0.65, frame: int = MAV_FRAME_BODY_FRD,
        scale: float = 1.0, distance: float | None = None) -> list[float]:
    """Run the loop; LANDING_TARGET every FRAME_EVERY ticks while the true range exceeds
    ``min_range_m`` (closer, the pylon touches the image border and the runtime sends nothing);
    DOCK asked for every 0.5 s. Returns the true range per tick."""
    ranges = []
    n = 0
    while world.t_s < duration_s - 1e-9:
        lt, rng = sighting(world, frame, scale)
        if distance is not None:
            lt = LandingTarget(lt.frame, lt.angle_x_rad, lt.angle_y_rad, distance)
        if send and n % FRAME_EVERY == 0 and rng > min_range_m:
            ap.landing_target(lt, world.t_s)
        if enter_dock and ap.mode != Mode.DOCK and n % 50 == 0:
            ap.set_mode(Mode.DOCK, world.t_s)
        st = world.state
        vel = (st.speed_m_s * math.cos(st.yaw_ned_rad), st.speed_m_s * math.sin(st.yaw_ned_rad))
        s, t = ap.update(world.t_s, TICK_S, world.sensor, st.north_m, st.east_m, vel)
        world.step_physics(s, t)
        ranges.append(rng)
        n += 1
    return ranges


def texts(ap: Autopilot) -> list[str]:
    return [e.text for e in ap.drain_events() if e.kind == "statustext"]


def test_line_of_sight_signs_follow_ardupilot() -> None:
    # position_valid = 0, forward camera: angle_x > 0 right, angle_y > 0 below
    x, y, z = line_of_sight_body(LandingTarget(12, math.radians(10), math.radians(5), 3.0), 0) or (
        0.0, 0.0, 0.0)
    assert x > 0 and y > 0 and z > 0
    assert math.degrees(math.atan2(y, x)) == pytest.approx(10.0)
    back = line_of_sight_body(LandingTarget(12, math.radians(10), 0.0, 3.0), 4)
    assert back is not None and back[0] < 0 and back[1] < 0


def test_dock_is_refused_without_plnd_even_when_set_after_boot() -> None:
    world, ap = rover()
    ap.params.set("PLND_ENABLED", 1)  # PLND_* take effect at boot: too late
    ap.params.set("PLND_TYPE", 1)
    fly(world, ap, 4.0)
    assert ap.mode != Mode.DOCK
    said = texts(ap)
    assert "Dock: target not acquired" in said and "Flight mode change failed" in said
    assert ap.precland.accepted == 0 and ap.precland.ignored > 0


def test_a_wrong_frame_is_rejected_once_with_ardupilots_text() -> None:
    world, ap = rover(*PLND)
    fly(world, ap, 4.0, frame=MAV_FRAME_LOCAL_NED)
    assert ap.mode != Mode.DOCK
    assert texts(ap).count("Plnd: Frame not supported") == 1
    assert ap.precland.accepted == 0


def test_without_a_distance_the_target_is_never_acquired() -> None:
    world, ap = rover(*PLND)
    fly(world, ap, 4.0, distance=0.0)
    assert ap.mode != Mode.DOCK and not ap.precland.acquired(world.t_s)
    assert "PrecLand: Target Found" not in texts(ap)


def test_the_target_counts_as_acquired_after_two_seconds_of_measurements() -> None:
    world, ap = rover(*PLND)
    fly(world, ap, 1.9, enter_dock=False)
    assert not ap.precland.acquired(world.t_s)
    assert not ap.set_mode(Mode.DOCK, world.t_s)
    fly(world, ap, 2.2, enter_dock=False)
    assert ap.precland.acquired(world.t_s) and ap.set_mode(Mode.DOCK, world.t_s)
    said = texts(ap)
    assert said.index("PrecLand: Target Found") < said.index("PrecLand: Init Complete")


@pytest.mark.parametrize("profile", ["ideal", "realism"])
def test_dock_approaches_and_stops_at_dock_stop_dist(profile: str) -> None:
    world, ap = rover("--profile", profile, "--esc-brake", "on", *PLND,
                      "--param", "DOCK_SPEED=0.3", "--param", "DOCK_STOP_DIST=0.5")
    ranges = fly(world, ap, 40.0)
    said = texts(ap)
    assert "Dock: Docking complete" in said
    assert ap.dock.complete and abs(world.state.speed_m_s) < 0.01
    done = ranges.index(next(r for r in ranges if r <= 0.5))  # the true range at the stop
    assert done > 0
    final = ranges[-1]
    # no slow-down below 0.5 m/s: the stop starts at DOCK_STOP_DIST and the rover slides on
    assert 0.01 < 0.5 - final < 0.3
    # it drove at DOCK_SPEED, not slower: 5.5 m in well under 30 s
    assert done * TICK_S < 30.0
    # pure pursuit: heading towards the pylon, which is 0.4 m to the right at 6 m
    st = world.state
    to_pylon = math.atan2(world.scene.pylon_east_m - st.east_m, world.scene.pylon_north_m - st.north_m)
    assert abs(math.degrees(to_pylon - st.yaw_ned_rad)) < 15.0


def test_above_half_a_metre_per_second_the_braking_curve_stops_it_earlier() -> None:
    slides = {}
    for speed in (0.3, 0.7):
        world, ap = rover("--profile", "ideal", *PLND, "--param", f"DOCK_SPEED={speed}",
                          "--param", "DOCK_STOP_DIST=0.5")
        ranges = fly(world, ap, 40.0, min_range_m=0.0)
        assert ap.dock.complete
        slides[speed] = 0.5 - ranges[-1]
    # at 0.7 m/s apply_slowdown brakes towards DOCK_STOP_DIST: it does not overrun it more
    assert slides[0.7] < slides[0.3] + 0.05


def test_a_target_lost_within_three_metres_ends_the_docking() -> None:
    world, ap = rover("--profile", "ideal", *PLND, "--param", "DOCK_SPEED=0.3")
    ranges = fly(world, ap, 40.0, min_range_m=2.0)  # nothing sent from 2 m in
    said = texts(ap)
    assert "PrecLand: Target Lost" in said and "Dock: Docking complete" in said
    assert 1.0 < ranges[-1] < 2.0  # stopped ~2 s of driving after the last message


def test_a_distance_20_percent_long_drives_on_past_the_stop() -> None:
    finals = {}
    for scale in (1.0, 1.2):
        world, ap = rover("--profile", "ideal", *PLND, "--param", "DOCK_SPEED=0.3",
                          "--param", "DOCK_STOP_DIST=0.5")
        finals[scale] = fly(world, ap, 40.0, scale=scale, min_range_m=0.0)[-1]
        assert ap.dock.complete
    # DOCK stops where 1.2 x the true range reaches DOCK_STOP_DIST: 0.5 / 1.2 = 0.42 m
    assert finals[1.2] == pytest.approx(0.5 / 1.2 - (0.5 - finals[1.0]), abs=0.03)


def test_heading_correction_needs_dock_dir() -> None:
    world, ap = rover("--profile", "ideal", *PLND, "--param", "DOCK_HDG_CORR_EN=1")
    fly(world, ap, 4.0)
    assert ap.mode != Mode.DOCK
    assert "Dock: Set DOCK_DIR or disable heading correction" in texts(ap)


def offset_from_line_at(range_m: float, *argv: str) -> tuple[float, float]:
    """Pylon 7 m north and 1 m east, the rover facing north: DOCK flown until the true range
    is ``range_m``; returns the east offset from the approach line north along east = 1 m, and
    the heading (deg, from north)."""
    world, ap = rover("--profile", "ideal", *PLND, "--param", "DOCK_SPEED=0.3", *argv,
                      pylon=(7.0, 1.0))
    t = 0.0
    while math.hypot(7.0 - world.state.north_m, 1.0 - world.state.east_m) > range_m:
        t += 0.5
        assert t < 40.0, "DOCK never came within range"
        fly(world, ap, t)
    assert ap.mode == Mode.DOCK
    return world.state.east_m - 1.0, math.degrees(world.state.yaw_ned_rad)


def test_heading_correction_brings_the_rover_onto_the_approach_line() -> None:
    # mode_dock.cpp: beyond 3 m DOCK steers at a point DOCK_HDG_CORR_WT x the along-line
    # distance short of the dock on the DOCK_DIR line; pure pursuit instead aims at the dock
    pursuit, _ = offset_from_line_at(3.2)
    corrected, _ = offset_from_line_at(3.2, "--param", "DOCK_HDG_CORR_EN=1", "--param", "DOCK_DIR=0")
    # straight pursuit from 7 m: still about 1 m x 3.2 / 7 to the west of the line
    assert pursuit < -0.3
    # the correction turns it onto the line (and a little over: WT 0.75 is aggressive)
    assert abs(corrected) < 0.5 * abs(pursuit)


def test_the_lateral_acceleration_reaches_the_turn_rate_unclamped() -> None:
    # AR_PosControl::update: turn rate = lateral acceleration / max(speed, 1 m/s), the
    # acceleration not clamped to ATC_TURN_MAX_G (the steering controller limits the rate later)
    world, ap = rover("--profile", "ideal", *PLND, "--param", "ATC_TURN_MAX_G=0.1")
    fly(world, ap, 3.0)
    assert ap.mode == Mode.DOCK
    st = world.state
    # facing north at 1.5 m/s but sliding east at 1.5 m/s: PSC_VEL_P x 1.5 m/s to the left
    out = ap.dock.update(world.t_s, TICK_S, (st.north_m, st.east_m), (1.5, 1.5), 0.0, 1.5)
    assert out is not None
    lat_max = 0.1 * 9.80665
    # DOCK_SPEED 0.3 m/s: divided by the 1 m/s floor; clamped it would be at most lat_max
    assert out[1] < -1.2 * lat_max
