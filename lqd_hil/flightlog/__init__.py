"""Flight log: the per-tick record, the MCAP + .tlog writer, the damage-tolerant reader.

    from lqd_hil.flightlog import FlightLogWriter, FlightLog, TickRecord, Event
"""

from .errors import (
    FlightLogDamageWarning,
    FlightLogError,
    FlightLogReadError,
    FlightLogWriteError,
    NotAFlightLogError,
    UnsupportedSchemaVersionError,
)
from .reader import ChannelInfo, Damage, FlightLog, LoggedFrame, LoggedResult, MavlinkPacket
from .record import SCHEMA_VERSION, Event, RecordError, TickRecord
from .writer import FlightLogWriter, WriterOptions, WriterSummary

__all__ = [
    "SCHEMA_VERSION",
    "ChannelInfo",
    "Damage",
    "Event",
    "FlightLog",
    "FlightLogDamageWarning",
    "FlightLogError",
    "FlightLogReadError",
    "FlightLogWriteError",
    "FlightLogWriter",
    "LoggedFrame",
    "LoggedResult",
    "MavlinkPacket",
    "NotAFlightLogError",
    "RecordError",
    "TickRecord",
    "UnsupportedSchemaVersionError",
    "WriterOptions",
    "WriterSummary",
]
