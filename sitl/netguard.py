"""What the emulator's listening sockets share: the listen backlog and the accept back-off.

When the process runs out of file descriptors, ``accept()`` fails with EMFILE while the pending
connection stays in the queue, so the listening socket stays readable: a server that simply
retries spins at 100 % CPU (and one that logs each failure writes millions of lines).
:class:`AcceptBackoff` says how long to stop accepting after a failure (doubling from 10 ms up to
1 s, reset by the next success) and logs the first failure, then at most one line per
``log_interval_s`` with the count of failures since, and one line when accepting works again.
Used by the camera's HTTP server (``sitl.http``) and the MAVLink TCP server
(``sitl.mavlink_server``). Standard library only; this module must not import lqd_hil.
"""

from __future__ import annotations

import errno
import logging
import time

__all__ = ["LISTEN_BACKLOG", "AcceptBackoff", "transient_accept_error"]

#: listen() backlog of every server socket: a burst of this many connections is queued by the
#: kernel (beyond it a SYN is dropped and the client retries only after 1 s)
LISTEN_BACKLOG = 128


def transient_accept_error(exc: OSError) -> bool:
    """An accept() error that concerns one connection only (retry at once, no back-off)."""
    return isinstance(exc, BlockingIOError | InterruptedError) or exc.errno in (
        errno.ECONNABORTED, errno.EPROTO, errno.EPERM)


class AcceptBackoff:
    """Back-off and rate-limited logging for a listening socket whose ``accept()`` fails."""

    def __init__(self, name: str, logger: logging.Logger, min_delay_s: float = 0.01,
                 max_delay_s: float = 1.0, log_interval_s: float = 10.0) -> None:
        self.name = name
        self.log = logger
        self.min_delay_s = min_delay_s
        self.max_delay_s = max_delay_s
        self.log_interval_s = log_interval_s
        self.failures = 0  # since the last success
        self.total_failures = 0
        self._delay_s = 0.0
        self._unlogged = 0
        self._next_log = 0.0

    def failed(self, exc: OSError) -> float:
        """Count a failure; returns how long (s) not to accept."""
        self.failures += 1
        self.total_failures += 1
        self._delay_s = min(self.max_delay_s, max(self.min_delay_s, 2.0 * self._delay_s))
        now = time.monotonic()
        if now >= self._next_log:
            more = f" ({self._unlogged} more failures since the last message)" \
                if self._unlogged else ""
            self.log.warning("%s: accept failed: %s; retrying after a back-off of up to %g s%s",
                             self.name, exc, self.max_delay_s, more)
            self._unlogged = 0
            self._next_log = now + self.log_interval_s
        else:
            self._unlogged += 1
        return self._delay_s

    def succeeded(self) -> None:
        """Accepting works (again)."""
        if self.failures:
            self.log.warning("%s: accepting connections again after %d failures", self.name,
                             self.failures)
            self.failures = 0
            self._delay_s = 0.0
            self._unlogged = 0
            self._next_log = 0.0
