"""The link's exception family: one type per failure a user can act on.

Everything raised by :mod:`lqd_hil.link` derives from :class:`LinkError`, so the runtime can catch
the family in one place and map it to a phase/result code. Errors that are really bad *inputs*
(a bad URL, a bad key file, a NaN setpoint) also derive from :class:`ValueError`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # only for the annotation: ardupilot imports this module
    from lqd_hil.link.ardupilot import RateReport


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


class AutopilotRefused(LinkError):
    """The autopilot is there (its heartbeat arrives) but will not do what start-up needs: a
    refused command, a mode or arming it acknowledged but never reported, a required telemetry
    message it does not stream, a parameter with an unusable value. The runtime ends such a
    start-up with ``autopilot_refused`` (not ``link_lost``); the message says why."""


class CommandRejected(AutopilotRefused):
    """The autopilot answered a COMMAND_LONG with a refusal.

    ``result`` is the MAV_RESULT name (e.g. ``"MAV_RESULT_FAILED"``) and ``reasons`` the autopilot's
    own STATUSTEXT lines received during the attempts (e.g. ``"PreArm: AHRS: waiting for home"``).
    """

    def __init__(
        self, command: str, result: str, reasons: tuple[str, ...], attempts: int, detail: str = ""
    ) -> None:
        self.command = command
        self.result = result
        self.reasons = reasons
        self.attempts = attempts
        why = "; ".join(reasons) if reasons else "the autopilot sent no reason (no STATUSTEXT)"
        text = f"{command} refused after {attempts} attempt(s): {result}: {why}"
        super().__init__(f"{text}; {detail}" if detail else text)


class StreamRefused(CommandRejected):
    """A required telemetry message is not streamed at a usable rate, after every rate asked for
    with MAV_CMD_SET_MESSAGE_INTERVAL was refused (or accepted but not kept). ``reasons`` are the
    autopilot's STATUSTEXT lines; ``report`` is the whole rate negotiation (a ``RateReport``)."""

    def __init__(
        self,
        message: str,
        result: str,
        reasons: tuple[str, ...],
        attempts: int,
        detail: str,
        report: RateReport | None = None,
    ) -> None:
        self.msg_name = message
        self.report = report
        super().__init__(
            f"MAV_CMD_SET_MESSAGE_INTERVAL for {message}", result, reasons, attempts, detail
        )


class NotConfirmed(AutopilotRefused):
    """The autopilot accepted a command (GUIDED, arming) but its fresh heartbeat never showed the
    result within the confirmation time. ``reasons``: its STATUSTEXT lines meanwhile."""

    def __init__(self, what: str, timeout_s: float, seen: str, reasons: tuple[str, ...]) -> None:
        self.what = what
        self.timeout_s = timeout_s
        self.reasons = reasons
        why = "; ".join(reasons) if reasons else "the autopilot sent no reason (no STATUSTEXT)"
        super().__init__(
            f"the autopilot accepted the command but its heartbeat did not show {what} within "
            f"{timeout_s:.1f} s ({seen}; the heartbeat is fresh): {why}"
        )


class ParamUnavailable(LinkError):
    """A parameter could not be read (no PARAM_VALUE after the retries) or has an unusable value."""

    def __init__(self, name: str, detail: str) -> None:
        self.name = name
        self.detail = detail
        super().__init__(f"parameter {name}: {detail}")


class ParamUnusable(ParamUnavailable, AutopilotRefused):
    """The autopilot answered with a value the runtime cannot use (NaN, WP_SPEED <= 0)."""


class InvalidSetpoint(LinkError, ValueError):
    """A steering/speed command was not finite; a stop was sent in its place."""
