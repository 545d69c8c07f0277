"""Measure turn-rate tracking of a MAVLink rover in GUIDED (ArduPilot Rover or lqd-fw).

Drives at a constant speed with SET_ATTITUDE_TARGET (type_mask 131), steps the turn rate from 0 to
each requested value, and prints per step: the mean delivered turn rate (ATTITUDE.yawspeed) over the
second half of the step as a fraction of the command, the time to reach 63 % of it, and the mean
groundspeed. This is the measurement the MEASURE values of firmware/ardupilot/*.parm call for.

The rover moves: use the emulator, or an open area. Between steps it sends nothing for 4 s, so
GUIDED stops the vehicle by itself; the script disarms at the end.

Usage:
  python firmware/tools/rate_step.py DEVICE [--baud 921600] [--speed 0.3] [--rates 0.05,0.1,0.2]
      [--step-s 6]
DEVICE is anything pymavlink opens: /dev/ttyUSB0, a pty path, udpin:0.0.0.0:14550, tcp:HOST:PORT.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

import argparse
import statistics
import sys
import time
from dataclasses import dataclass
from typing import Any

from pymavlink import mavutil

MODE_GUIDED = 15
TYPE_MASK_RATE_THRUST = 131


class StepError(RuntimeError):
    """The vehicle did not do what the measurement needs (no heartbeat, refused a command)."""


@dataclass(frozen=True)
class StepResult:
    """Turn-rate tracking over one step."""

    rate_cmd_rad_s: float
    rate_ratio: float
    rise_63_s: float | None
    speed_m_s: float


def _wait(conn: Any, msg_type: str, timeout_s: float, cond: Any = None) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = conn.recv_match(type=msg_type, blocking=True, timeout=0.1)
        if msg is not None and (cond is None or cond(msg)):
            return msg
    raise StepError(f"no {msg_type} within {timeout_s} s")


def _command(conn: Any, command: int, p1: float, p2: float = 0.0) -> None:
    conn.mav.command_long_send(
        conn.target_system, conn.target_component, command, 0, p1, p2, 0, 0, 0, 0, 0
    )
    ack = _wait(conn, "COMMAND_ACK", 3.0, lambda m: m.command == command)
    if ack.result != mavutil.mavlink.MAV_RESULT_ACCEPTED:
        raise StepError(f"command {command} refused with result {ack.result}")


def run_step(conn: Any, wp_speed: float, speed: float, rate: float, step_s: float) -> StepResult:
    """Drive straight 3 s, then at `rate` for step_s; return the tracking figures."""
    thrust = max(-1.0, min(1.0, speed / wp_speed))
    samples: list[tuple[float, float]] = []
    speeds: list[float] = []
    t0 = time.monotonic()
    next_send = t0
    next_hb = t0
    while (now := time.monotonic()) < t0 + 3.0 + step_s:
        turning = now >= t0 + 3.0
        if now >= next_send:
            conn.mav.set_attitude_target_send(
                0,
                conn.target_system,
                conn.target_component,
                TYPE_MASK_RATE_THRUST,
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                0.0,
                rate if turning else 0.0,
                thrust,
            )
            next_send += 0.05
        if now >= next_hb:
            conn.mav.heartbeat_send(
                mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavutil.mavlink.MAV_STATE_ACTIVE,
            )
            next_hb += 1.0
        msg = conn.recv_match(type=["ATTITUDE", "VFR_HUD"], blocking=True, timeout=0.01)
        if msg is None or not turning:
            continue
        if msg.get_type() == "ATTITUDE":
            samples.append((now - t0 - 3.0, float(msg.yawspeed)))
        else:
            speeds.append(float(msg.groundspeed))
    if not samples:
        raise StepError("no ATTITUDE during the step")
    late = [r for t, r in samples if t >= step_s / 2]
    rise = next((t for t, r in samples if r >= 0.63 * rate), None)
    return StepResult(
        rate_cmd_rad_s=rate,
        rate_ratio=statistics.fmean(late) / rate,
        rise_63_s=rise,
        speed_m_s=statistics.fmean(speeds) if speeds else float("nan"),
    )


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("device")
    ap.add_argument("--baud", type=int, default=921600)
    ap.add_argument("--speed", type=float, default=0.3, help="m/s (default 0.3)")
    ap.add_argument("--rates", default="0.05,0.1,0.2", help="rad/s, comma separated")
    ap.add_argument("--step-s", type=float, default=6.0)
    args = ap.parse_args(argv)
    try:
        rates = [float(r) for r in args.rates.split(",")]
    except ValueError:
        ap.error("--rates must be comma-separated numbers")
    if args.speed <= 0.0 or args.step_s <= 1.0 or any(r == 0.0 for r in rates):
        ap.error("--speed must be > 0, --step-s > 1 and every rate non-zero")
    conn = mavutil.mavlink_connection(
        args.device, baud=args.baud, source_system=255, source_component=191
    )
    try:
        conn.wait_heartbeat(timeout=10)
        if conn.target_system == 0:
            raise StepError("no heartbeat from the vehicle")
        conn.mav.param_request_read_send(conn.target_system, conn.target_component, b"WP_SPEED", -1)
        wp_speed = float(
            _wait(conn, "PARAM_VALUE", 3.0, lambda m: m.param_id == "WP_SPEED").param_value
        )
        _command(conn, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, MODE_GUIDED)
        _command(conn, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        print(f"WP_SPEED {wp_speed:.2f} m/s, speed command {args.speed:.2f} m/s")
        for rate in rates:
            res = run_step(conn, wp_speed, args.speed, rate, args.step_s)
            rise = f"{res.rise_63_s:.2f} s" if res.rise_63_s is not None else "never"
            print(
                f"turn rate {rate:+.3f} rad/s: delivered {res.rate_ratio:.2f} of it, "
                f"63 % after {rise}, groundspeed {res.speed_m_s:.3f} m/s"
            )
            time.sleep(4.0)  # silence: GUIDED stops the rover by itself
        _command(conn, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    except StepError as exc:
        print(f"rate_step: {exc}", file=sys.stderr)
        return 1
    finally:
        conn.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
