"""Living under systemd: the journal's stderr protocol and ``sd_notify``.

**Journal.** A unit's stderr goes to journald, which stamps each line itself and reads a
syslog priority prefix ``<N>`` at the start of a line (``sd-daemon(3)``); systemd sets
``JOURNAL_STREAM=DEV:INODE`` to the stream it connected, so that a program can tell its stderr
is still that stream (:func:`stderr_is_journal`). :class:`JournalFormatter` writes one prefix
per line, a traceback's lines included, and no time stamp.

**Notify.** With ``Type=notify`` systemd passes ``NOTIFY_SOCKET``, a unix datagram socket
(abstract when it starts with ``@``), and waits for ``READY=1``; with ``WatchdogSec=`` it
passes ``WATCHDOG_USEC`` and restarts the service when no ``WATCHDOG=1`` came for that long;
``STOPPING=1`` says the shutdown has begun, ``STATUS=...`` is shown by ``systemctl status``
(``sd_notify(3)``). The protocol is one datagram of ``KEY=VALUE`` lines per message, which
:class:`SystemdNotifier` sends; a failed send is logged once and never stops the daemon.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping
from typing import IO

__all__ = ["JournalFormatter", "SystemdNotifier", "stderr_is_journal", "syslog_priority"]

log = logging.getLogger(__name__)


def syslog_priority(levelno: int) -> int:
    """The syslog priority (``sd-daemon(3)``: 2 crit ... 7 debug) of a logging level."""
    if levelno >= logging.CRITICAL:
        return 2
    if levelno >= logging.ERROR:
        return 3
    if levelno >= logging.WARNING:
        return 4
    if levelno >= logging.INFO:
        return 6
    return 7


class JournalFormatter(logging.Formatter):
    """``<N>LEVEL logger: message``, the prefix on every line, no time stamp (journald
    stamps each line)."""

    def __init__(self) -> None:
        super().__init__("%(levelname)s %(name)s: %(message)s")

    def format(self, record: logging.LogRecord) -> str:
        prefix = f"<{syslog_priority(record.levelno)}>"
        return "\n".join(prefix + line for line in super().format(record).splitlines())


def stderr_is_journal(stream: IO[str], environ: Mapping[str, str] = os.environ) -> bool:
    """True if ``stream`` is the journal stream systemd named in ``JOURNAL_STREAM``
    (its ``st_dev:st_ino``); False without the variable or for another stream (redirected)."""
    value = environ.get("JOURNAL_STREAM", "")
    dev, sep, ino = value.partition(":")
    if not sep:
        return False
    try:
        st = os.fstat(stream.fileno())
        return (st.st_dev, st.st_ino) == (int(dev), int(ino))
    except (OSError, ValueError, AttributeError):  # no file descriptor, or not numbers
        return False


class SystemdNotifier:
    """Sends ``sd_notify`` messages to ``NOTIFY_SOCKET``.

    Parameters
    ----------
    address : str
        The socket's path, or ``@name`` for an abstract socket.
    watchdog_s : float, optional
        systemd's watchdog timeout [s] (``WATCHDOG_USEC``); ``WATCHDOG=1`` is due every
        half of it (:attr:`watchdog_period_s`).
    """

    def __init__(self, address: str, watchdog_s: float | None = None) -> None:
        self.address = address
        self._target = "\0" + address[1:] if address.startswith("@") else address
        self.watchdog_s = watchdog_s
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        # never block the estimation loop on a busy service manager: a full socket queue
        # drops that message (the next WATCHDOG=1 comes half a timeout later)
        self._sock.setblocking(False)
        self._failed = False
        self.sent = 0  #: messages sent

    @classmethod
    def from_environment(cls, environ: Mapping[str, str] = os.environ,
                         ) -> SystemdNotifier | None:
        """A notifier for the socket systemd passed, or None when not under systemd with
        ``Type=notify`` (no ``NOTIFY_SOCKET``). ``WATCHDOG_USEC`` counts only if
        ``WATCHDOG_PID`` is unset or this process (systemd's rule)."""
        address = environ.get("NOTIFY_SOCKET", "")
        if not address or not (address.startswith("/") or address.startswith("@")):
            return None
        watchdog_s = None
        pid = environ.get("WATCHDOG_PID", "")
        try:
            usec = int(environ.get("WATCHDOG_USEC", "0"))
            if usec > 0 and (not pid or int(pid) == os.getpid()):
                watchdog_s = usec / 1e6
        except ValueError:
            log.warning("ignoring WATCHDOG_USEC=%r, WATCHDOG_PID=%r: not numbers",
                        environ.get("WATCHDOG_USEC"), pid)
        return cls(address, watchdog_s)

    @property
    def watchdog_period_s(self) -> float | None:
        """How often [s] ``WATCHDOG=1`` is due: half the timeout (None: no watchdog)."""
        return None if self.watchdog_s is None else self.watchdog_s / 2.0

    def notify(self, *lines: str) -> bool:
        """Send ``lines`` (``KEY=VALUE``) as one datagram without waiting; False (logged
        once) if it fails, the socket's queue full included."""
        try:
            self._sock.sendto("\n".join(lines).encode("utf-8"), self._target)
        except OSError as exc:
            if not self._failed:
                log.warning("cannot notify systemd at %s: %s", self.address,
                            exc.strerror or exc)
                self._failed = True
            return False
        self.sent += 1
        return True

    def ready(self, status: str | None = None) -> bool:
        return self.notify("READY=1", *((f"STATUS={status}",) if status else ()))

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def stopping(self) -> bool:
        return self.notify("STOPPING=1")

    def close(self) -> None:
        self._sock.close()
