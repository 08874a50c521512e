"""A log line for an event that bad input can repeat at any rate, rate-limited.

Used by the engine (on bus time, so replay logs the same lines as the daemon) and by the
daemon's threads and the simulator's sender (on a monotonic clock).
"""

from __future__ import annotations

import logging
import math


class RateLimitedLog:
    """Log the first occurrence at once, then at most one line per ``period_s``, each saying
    how many occurrences were not logged since the last line.

    The time is passed in, so that the limit follows whichever clock the caller runs on; a
    time before the last line's (a clock step back) logs at once. Each instance is used by
    one thread only.

    Parameters
    ----------
    logger : logging.Logger
        Where the lines go.
    level : int
        Their level.
    period_s : float
        At most one line per this much time [s].
    """

    __slots__ = ("_last_s", "_level", "_logger", "_period_s", "_skipped")

    def __init__(self, logger: logging.Logger, level: int = logging.WARNING,
                 period_s: float = 10.0) -> None:
        self._logger = logger
        self._level = level
        self._period_s = period_s
        self._last_s = -math.inf
        self._skipped = 0

    @property
    def skipped(self) -> int:
        """Occurrences not logged since the last line."""
        return self._skipped

    def __call__(self, t_s: float, msg: str, *args: object) -> bool:
        """Log ``msg % args`` at time ``t_s`` [s] unless the limit holds it back; returns
        whether a line was written."""
        if self._last_s <= t_s < self._last_s + self._period_s:
            self._skipped += 1
            return False
        if self._skipped:
            msg += f" ({self._skipped} more since the last such line, not logged)"
        self._last_s, self._skipped = t_s, 0
        self._logger.log(self._level, msg, *args)
        return True
