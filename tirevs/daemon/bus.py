"""Opening the CAN bus a configuration names: one place, one order of precedence, one error.

Where the bus comes from, lowest first (each level overrides the keys it sets):

1. python-can's own configuration, read by :func:`can.util.load_config`: ``can.rc``, the
   environment (``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_BITRATE``, ``CAN_CONFIG``) and the
   ``[default]`` section of its configuration files (``~/can.conf``, ``/etc/can.conf``,
   ``~/.can``, ``~/.canrc``), the conventions of ``python -m can.logger`` and ``can.player``;
2. the service configuration's ``bus`` section (``interface``, ``channel``, ``bitrate``,
   ``kwargs``);
3. the command line: ``-i/-c/-b`` and python-can's other bus arguments (``--fd``,
   ``--data-bitrate``, ``--timing``, ``--bus-kwargs``), which
   :meth:`~tirevs.config.ServiceConfig.with_bus` puts over the section.

If no level names an interface, the bus is python-can's ``virtual`` one, on channel
:data:`VIRTUAL_CHANNEL` unless a level names a channel; :attr:`BusChoice.defaulted` says so,
and the daemon logs it at start.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import can
import can.util

from tirevs.config import BusConfig
from tirevs.daemon.tuning import DAEMON_LOGGER
from tirevs.errors import TirevsError

__all__ = ["VIRTUAL_CHANNEL", "BusChoice", "log_virtual_bus", "open_bus", "resolve_bus"]

log = logging.getLogger(DAEMON_LOGGER)

#: the channel of the virtual bus when nothing names one
VIRTUAL_CHANNEL = "tirevs"


@dataclass(frozen=True, slots=True)
class BusChoice:
    """The keyword arguments of ``can.Bus`` after every level of configuration.

    ``kwargs`` hold ``interface`` and ``channel`` and whatever else a level set (python-can's
    config files may add keys of their own); ``defaulted`` is True when no level named an
    interface, so that the bus is the virtual one by default.
    """

    kwargs: Mapping[str, Any]
    defaulted: bool

    @property
    def interface(self) -> str:
        return str(self.kwargs.get("interface"))

    @property
    def channel(self) -> Any:
        return self.kwargs.get("channel")


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _python_can_sources() -> tuple[Mapping[str, Any], ...]:
    """python-can's own configuration, highest first (``can.rc``, the environment, its
    config files), unvalidated: :func:`can.util.load_config` validates and merges it."""
    try:
        return (can.rc, can.util.load_environment_config(), can.util.load_file_config())
    except json.JSONDecodeError as exc:
        raise TirevsError(f"cannot configure the CAN bus: CAN_CONFIG is not JSON: {exc}"
                          ) from None


def _named(key: str, given: Mapping[str, Any], sources: Sequence[Mapping[str, Any]]) -> Any:
    """The value of ``key`` the highest level names (None: none does)."""
    for source in (given, *sources):
        value = source.get(key) or (source.get("bustype") if key == "interface" else None)
        if value:
            return value
    return None


def resolve_bus(bus: BusConfig) -> BusChoice:
    """The bus arguments of ``bus`` over python-can's configuration (see the module notes).

    Raises
    ------
    TirevsError
        One line naming the interface and channel if python-can's configuration cannot be
        read (``CAN_CONFIG`` not JSON) or the interface is unknown.
    """
    given: dict[str, Any] = dict(bus.kwargs)
    for key in ("interface", "channel", "bitrate"):
        value = getattr(bus, key)
        if value is not None:
            given[key] = value
    sources = _python_can_sources()
    defaulted = _named("interface", given, sources) is None
    if defaulted:
        given["interface"] = "virtual"
    try:
        resolved = dict(can.util.load_config(config=given))
    except (can.CanError, ValueError, TypeError) as exc:
        raise TirevsError(f"cannot open CAN interface {_named('interface', given, sources)!r} "
                          f"channel {_named('channel', given, sources)!r}: {_first_line(exc)} "
                          "(from the bus section, -i/-c/-b, CAN_INTERFACE/CAN_CHANNEL/"
                          "CAN_CONFIG or python-can's config files such as ~/.canrc)"
                          ) from None
    if resolved.get("interface") == "virtual" and resolved.get("channel") is None:
        resolved["channel"] = VIRTUAL_CHANNEL
    return BusChoice(resolved, defaulted)


def open_bus(bus: BusConfig,
             can_filters: Sequence[Mapping[str, int | bool]] | None = None) -> can.BusABC:
    """Open the python-can bus of ``bus`` over python-can's configuration
    (:func:`resolve_bus`), with kernel receive filters where given.

    Raises
    ------
    TirevsError
        One line naming the interface and channel and python-can's reason, for every way
        opening can fail (an unknown interface, a missing driver, a channel that is down).
    """
    choice = resolve_bus(bus)
    kwargs = dict(choice.kwargs)
    if can_filters is not None:
        kwargs["can_filters"] = list(can_filters)
    try:
        # every level is in kwargs already: python-can must not merge its files in again
        return can.Bus(ignore_config=True, **kwargs)
    except (can.CanError, OSError, ImportError, ValueError, TypeError) as exc:
        raise TirevsError(f"cannot open CAN interface {choice.interface!r} channel "
                          f"{choice.channel!r}: {_first_line(exc)}") from None


def log_virtual_bus(bus: BusConfig, opened: can.BusABC) -> None:
    """The daemon's one line at start when it runs on python-can's virtual bus ``opened``:
    a warning if that is only because nothing named a bus, else a note."""
    if _named("interface", {"interface": bus.interface}, _python_can_sources()) is None:
        log.warning("no CAN bus configured (bus.interface, -i, CAN_INTERFACE or a python-can "
                    "config file such as ~/.canrc): running on python-can's virtual bus "
                    "(%s), which only buses of this process share", opened.channel_info)
    else:
        log.info("on python-can's virtual bus (%s), as configured: only buses of this "
                 "process see its frames", opened.channel_info)
