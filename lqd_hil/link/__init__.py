"""The companion computer's MAVLink side: connection, ArduPilot Rover adapter, frame conversions.

Typical start-up (blocking), then the fixed-rate tick (non-blocking)::

    from lqd_hil.link import ArduPilotRover, MavlinkConnection

    with MavlinkConnection("serial:/dev/ttyUSB0:921600") as conn:
        rover = ArduPilotRover(conn)
        rover.wait_heartbeat(timeout_s=30)
        rover.request_message_intervals()
        rover.read_vehicle_params()
        rover.set_guided()
        rover.arm()
        ...  # each tick: snap = conn.snapshot(); rover.send_steering(delta, v_cmd, v_est)
        rover.stop()
        rover.hold()
"""

from lqd_hil.link.ardupilot import (
    DEFAULT_MESSAGE_RATES_HZ,
    SET_ATTITUDE_TARGET_TYPE_MASK,
    ArduPilotRover,
    CommandOutcome,
    RoverMode,
    SteeringSetpoint,
    VehicleParams,
)
from lqd_hil.link.connection import (
    DEFAULT_SOURCE_COMPONENT,
    DEFAULT_SOURCE_SYSTEM,
    Endpoint,
    LinkStatus,
    MavlinkConnection,
    MessageWaiter,
    load_signing_key,
    parse_url,
)
from lqd_hil.link.errors import (
    CommandRejected,
    InvalidSetpoint,
    LinkConfigError,
    LinkDown,
    LinkError,
    LinkTimeout,
    LinkUrlError,
    ParamUnavailable,
    SigningKeyError,
    WrongVehicle,
)
from lqd_hil.link.telemetry import Stamped, StatusText, TelemetrySnapshot, VehicleHeartbeat

__all__ = [
    "DEFAULT_MESSAGE_RATES_HZ",
    "DEFAULT_SOURCE_COMPONENT",
    "DEFAULT_SOURCE_SYSTEM",
    "SET_ATTITUDE_TARGET_TYPE_MASK",
    "ArduPilotRover",
    "CommandOutcome",
    "CommandRejected",
    "Endpoint",
    "InvalidSetpoint",
    "LinkConfigError",
    "LinkDown",
    "LinkError",
    "LinkStatus",
    "LinkTimeout",
    "LinkUrlError",
    "MavlinkConnection",
    "MessageWaiter",
    "ParamUnavailable",
    "RoverMode",
    "SigningKeyError",
    "Stamped",
    "StatusText",
    "SteeringSetpoint",
    "TelemetrySnapshot",
    "VehicleHeartbeat",
    "VehicleParams",
    "WrongVehicle",
    "load_signing_key",
    "parse_url",
]
