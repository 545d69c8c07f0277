"""Exceptions and warnings of the flight-log package."""

from __future__ import annotations


class FlightLogError(Exception):
    """Base class of flight-log errors."""


class FlightLogWriteError(FlightLogError):
    """Writing the log failed (disk full, permission, ...); the cause is chained."""


class FlightLogReadError(FlightLogError):
    """A log cannot be read at all."""


class NotAFlightLogError(FlightLogReadError):
    """The file is not an MCAP file, or an MCAP file that lqd-hil did not write."""


class UnsupportedSchemaVersionError(FlightLogReadError):
    """The log was written with a newer (or unknown) flight-log schema version."""

    def __init__(self, path: str, found: str, supported: int) -> None:
        self.path = path
        self.found = found
        self.supported = supported
        super().__init__(
            f"{path}: flight-log schema version {found} is not supported: this lqd-hil reads "
            f"schema versions 1 to {supported}. The log was written by a newer lqd-hil; upgrade "
            f"lqd-hil to read it (the raw MCAP still opens in any MCAP viewer)."
        )


class FlightLogDamageWarning(UserWarning):
    """A log was damaged (truncated, corrupted or not finalised) and was read up to the damage."""
