"""Opening the CAN bus a configuration names: one place, one error message."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import can

from tirevs.config import BusConfig
from tirevs.errors import TirevsError


def open_bus(bus: BusConfig,
             can_filters: Sequence[Mapping[str, int | bool]] | None = None) -> can.BusABC:
    """Open the python-can bus of ``bus`` (interface, channel, bitrate, extra keyword
    arguments), with kernel receive filters where given.

    Raises
    ------
    TirevsError
        One line naming the interface and channel and python-can's reason, for every way
        opening can fail (an unknown interface, a missing driver, a channel that is down).
    """
    kwargs: dict[str, Any] = dict(bus.kwargs)
    if bus.bitrate is not None:
        kwargs["bitrate"] = bus.bitrate
    if can_filters is not None:
        kwargs["can_filters"] = list(can_filters)
    try:
        return can.Bus(interface=bus.interface, channel=bus.channel, **kwargs)
    except (can.CanError, OSError, ImportError, ValueError, TypeError) as exc:
        text = str(exc).strip()
        first = text.splitlines()[0] if text else type(exc).__name__
        raise TirevsError(f"cannot open CAN interface {bus.interface!r} channel "
                          f"{bus.channel!r}: {first}") from None
