"""Running the daemon as ``tirevs run`` does: signal handlers, start, wait, exit code."""

from __future__ import annotations

import logging
import signal
import threading
from pathlib import Path
from typing import Any

from tirevs.config import ServiceConfig, load_service_config
from tirevs.daemon.service import Service
from tirevs.daemon.systemd import SystemdNotifier
from tirevs.daemon.tuning import DAEMON_LOGGER

__all__ = ["install_signal_handlers", "run_service"]

log = logging.getLogger(DAEMON_LOGGER)


def install_signal_handlers(service: Service) -> dict[int, Any]:
    """Make SIGINT and SIGTERM ask ``service`` to stop, and SIGHUP ask it to reload its
    configuration (:meth:`Service.request_reload`); the handlers do nothing else.

    Must be called from the main thread (a Python rule for ``signal.signal``). Returns the
    previous handlers by signal number, to restore them with ``signal.signal``.
    """
    if threading.current_thread() is not threading.main_thread():
        raise RuntimeError("install_signal_handlers must be called from the main thread")

    def handler(signum: int, frame: object) -> None:
        service.request_stop()

    def reload_handler(signum: int, frame: object) -> None:
        service.request_reload()

    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, handler)
    if hasattr(signal, "SIGHUP"):  # not on Windows
        previous[signal.SIGHUP] = signal.signal(signal.SIGHUP, reload_handler)
    return previous


def run_service(config: ServiceConfig | str | Path, *, interface: str | None = None,
                channel: str | None = None, bitrate: int | None = None,
                duration_s: float | None = None) -> int:
    """Run the daemon until SIGINT/SIGTERM (or for ``duration_s`` [s]); the exit code.

    ``interface``, ``channel`` and ``bitrate`` override the config's bus (``-i/-c/-b``).
    Signal handlers are installed (and restored afterwards) when called from the main
    thread (SIGHUP reloads the configuration file, :meth:`Service.request_reload`). Returns
    0 after a requested stop, 1 if the service stopped itself on an internal error, which
    is then logged as one line ``stopped on an internal error: ...``. Under systemd with
    ``Type=notify`` it speaks ``sd_notify`` (:class:`~tirevs.daemon.systemd.SystemdNotifier`).

    Raises
    ------
    TirevsError
        If the configuration is invalid or the bus cannot be opened.
    """
    if not isinstance(config, ServiceConfig):
        config = load_service_config(config)
    notifier = SystemdNotifier.from_environment()
    service = Service(config.with_bus(interface, channel, bitrate),
                      config_path=config.source or None, notifier=notifier)
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = install_signal_handlers(service)
    try:
        service.start()
        service.run_forever(duration_s)
    finally:
        if previous is not None:
            for sig, old in previous.items():
                signal.signal(sig, old)
        if notifier is not None:
            notifier.close()
    if service.failure is not None:
        log.critical("stopped on an internal error: %s", service.failure)
        return 1
    return 0
