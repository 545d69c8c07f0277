"""The link's exception family: one type per failure a user can act on.

Everything raised by :mod:`lqd_hil.link` derives from :class:`LinkError`, so the runtime can catch
the family in one place and map it to a phase/result code. Errors that are really bad *inputs*
(a bad URL, a bad key file, a NaN setpoint) also derive from :class:`ValueError`.
"""

from __future__ import annotations


class LinkError(Exception):
    """Base of every error raised by the MAVLink link."""


class LinkConfigError(LinkError, ValueError):
    """A link setting is invalid (system id out of range, non-positive period, ...)."""


class LinkUrlError(LinkConfigError):
    """A connection URL cannot be parsed; the message lists the accepted forms."""


class SigningKeyError(LinkConfigError):
    """A MAVLink 2 signing key file is missing or is not 32 bytes (raw) or 64 hex digits."""


class LinkDown(LinkError):
    """The transport is not open (never opened, lost, or reconnecting): nothing was sent."""


class LinkTimeout(LinkError, TimeoutError):
    """A wait ran out of time: ``reason`` is what was awaited, ``detail`` what was seen."""

    def __init__(self, reason: str, timeout_s: float, detail: str = "") -> None:
        self.reason = reason
        self.timeout_s = timeout_s
        self.detail = detail
        text = f"timed out after {timeout_s:.1f} s waiting for {reason}"
        if detail:
            text += f" ({detail})"
        super().__init__(text)


class LinkCancelled(LinkError):
    """A blocking start-up or shutdown step was cancelled by the caller's stop request
    (``ArduPilotRover(cancel=...)``): the run's SIGINT/SIGTERM."""


class WrongVehicle(LinkError):
    """The peer's heartbeat is not an ArduPilot ground rover (type 10, autopilot 3)."""


class CommandRejected(LinkError):
    """The autopilot answered a COMMAND_LONG with a refusal.

    ``result`` is the MAV_RESULT name (e.g. ``"MAV_RESULT_FAILED"``) and ``reasons`` the autopilot's
    own STATUSTEXT lines received during the attempts (e.g. ``"PreArm: AHRS: waiting for home"``).
    """

    def __init__(self, command: str, result: str, reasons: tuple[str, ...], attempts: int) -> None:
        self.command = command
        self.result = result
        self.reasons = reasons
        self.attempts = attempts
        why = "; ".join(reasons) if reasons else "the autopilot sent no reason (no STATUSTEXT)"
        super().__init__(f"{command} refused after {attempts} attempt(s): {result}: {why}")


class ParamUnavailable(LinkError):
    """A parameter could not be read (no PARAM_VALUE after the retries) or has an unusable value."""

    def __init__(self, name: str, detail: str) -> None:
        self.name = name
        self.detail = detail
        super().__init__(f"parameter {name}: {detail}")


class InvalidSetpoint(LinkError, ValueError):
    """A steering/speed command was not finite; a stop was sent in its place."""
