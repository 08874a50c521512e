"""The daemon's timing and size limits, and the one logger its threads write to."""

from __future__ import annotations

from typing import Final

__all__ = [
    "BUS_REOPEN_AFTER_ERRORS",
    "DAEMON_LOGGER",
    "JOIN_TIMEOUT_S",
    "LOG_PERIOD_S",
    "NOTIFIER_TIMEOUT_S",
    "RECV_BACKOFF_S",
    "REOPEN_BACKOFF_S",
    "SEND_BACKOFF_S",
    "SEND_MAX_AGE_S",
    "SEND_QUEUE_SIZE",
    "SEND_RETRIES",
    "SEND_TIMEOUT_S",
]

#: the logger of every daemon module: one stream, which a user (or a test) selects by name
DAEMON_LOGGER: Final = "tirevs.daemon.service"
#: timeout [s] of the Notifier's ``recv``: how long stopping the Notifier can take
NOTIFIER_TIMEOUT_S: Final = 0.1
#: frames the send queue holds (several seconds of output for a few wheels)
SEND_QUEUE_SIZE: Final = 256
#: ``bus.send`` timeout [s] per frame
SEND_TIMEOUT_S: Final = 0.1
#: at most one log line per this many seconds for each kind of repeated problem
LOG_PERIOD_S: Final = 10.0
#: how long [s] the shutdown waits for each of our threads
JOIN_TIMEOUT_S: Final = 5.0
#: back-off [s] of the Notifier thread after repeated bus errors: first, longest
RECV_BACKOFF_S: Final = (0.01, 1.0)
#: retries of a frame whose send failed (so at most 1 + SEND_RETRIES attempts)
SEND_RETRIES: Final = 3
#: back-off [s] before retrying a send: first, longest; doubles with each failure in a row
SEND_BACKOFF_S: Final = (0.005, 0.5)
#: an estimate frame older than this [s] when its turn comes is dropped, not sent late
#: (TIRE1/TIRE2 keep for their period ``output.tire_period_s``, address claims always)
SEND_MAX_AGE_S: Final = 1.0
#: receive errors in a row after which a bus the service opened is closed and reopened
#: (with the Notifier's back-off, about 1.3 s of errors)
BUS_REOPEN_AFTER_ERRORS: Final = 8
#: back-off [s] between attempts to reopen the bus: first, longest; doubles per attempt
#: until a frame is received again
REOPEN_BACKOFF_S: Final = (0.1, 5.0)
