"""Short, seeded scenarios built from the paper's, for the tests (import from here, not
from conftest: several test folders have a conftest.py)."""

from __future__ import annotations

import dataclasses

from tirevs.sim import PressureEvent


def short(sc, duration_s=40.0, period_s=None, events=(), **changes):
    """The paper's scenario, shortened, with its own events and sampling period."""
    meas = sc.measurement if period_s is None else dataclasses.replace(sc.measurement,
                                                                      period_s=period_s)
    return dataclasses.replace(sc, duration_s=duration_s, measurement=meas,
                               pressure_events=tuple(events), **changes)


DROP = PressureEvent("drop", 20.0, 25.0, 0.2)
