"""The companion computer's MAVLink side: connection, ArduPilot Rover adapter, frame conversions.

Typical start-up (blocking), then the fixed-rate tick (non-blocking)::

    from lqd_hil.link import ArduPilotRover, MavlinkConnection

    with MavlinkConnection("serial:/dev/ttyUSB0:921600") as conn:
        rover = ArduPilotRover(conn)
        rover.wait_heartbeat(timeout_s=30)
        rates = rover.request_message_intervals()  # RateReport: asked, granted, measured Hz
        rover.read_vehicle_params()
        rover.set_guided()
        rover.arm()
        ...  # each tick: snap = conn.snapshot(); rover.send_steering(delta, v_cmd, v_est)
        ...  # the heading at a frame's exposure: conn.history.yaw_at(t_capture_s)
        rover.stop()
        rover.hold()
"""

from lqd_hil.link.ardupilot import (
    DEFAULT_MESSAGE_RATES_HZ,
    MIN_MESSAGE_RATES_HZ,
    REQUIRED_MESSAGES,
    SET_ATTITUDE_TARGET_TYPE_MASK,
    ArduPilotRover,
    CommandOutcome,
    MessageRate,
    RateAttempt,
    RateReport,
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
    AutopilotRefused,
    CommandRejected,
    InvalidSetpoint,
    LinkConfigError,
    LinkDown,
    LinkError,
    LinkTimeout,
    LinkUrlError,
    NotConfirmed,
    ParamUnavailable,
    ParamUnusable,
    SigningKeyError,
    StreamRefused,
    WrongVehicle,
)
from lqd_hil.link.telemetry import (
    Stamped,
    StatusText,
    TelemetryHistory,
    TelemetrySnapshot,
    VehicleHeartbeat,
    VelocityAt,
    YawAt,
)

__all__ = [
    "DEFAULT_MESSAGE_RATES_HZ",
    "DEFAULT_SOURCE_COMPONENT",
    "DEFAULT_SOURCE_SYSTEM",
    "MIN_MESSAGE_RATES_HZ",
    "REQUIRED_MESSAGES",
    "SET_ATTITUDE_TARGET_TYPE_MASK",
    "ArduPilotRover",
    "AutopilotRefused",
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
    "MessageRate",
    "MessageWaiter",
    "NotConfirmed",
    "ParamUnavailable",
    "ParamUnusable",
    "RateAttempt",
    "RateReport",
    "RoverMode",
    "SigningKeyError",
    "Stamped",
    "StatusText",
    "SteeringSetpoint",
    "StreamRefused",
    "TelemetryHistory",
    "TelemetrySnapshot",
    "VehicleHeartbeat",
    "VehicleParams",
    "VelocityAt",
    "WrongVehicle",
    "YawAt",
    "load_signing_key",
    "parse_url",
]
