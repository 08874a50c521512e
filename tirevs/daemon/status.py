"""The health of a running service as a dict and as one log line, and its warning line."""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from typing import Any

from tirevs.daemon.tuning import DAEMON_LOGGER
from tirevs.engine.engine import WheelReport
from tirevs.engine.report import NAMES
from tirevs.engine.warning import EXTREME_UNDER, UNDER, level_name

__all__ = ["health_line", "log_wheel_warning", "wheel_health"]

log = logging.getLogger(DAEMON_LOGGER)


def wheel_health(report: WheelReport) -> dict[str, Any]:
    """One wheel of :meth:`Service.health`: its validity, warning and estimate (pressure
    [kPa], temperature [degC], effective rolling radius [m], rolling resistance coefficient
    and pressure loss below the reference [-]; None while not valid or while that quantity
    is not available, with its reason in ``reasons``: tirevs.engine.plausibility)."""
    e = report.estimate
    valid = report.valid
    return {"name": report.name, "location": report.location, "valid": valid,
            "reason": report.reason, "warning": report.warning,
            "warning_name": level_name(report.warning),
            "pressure_kpa": _known(e.pressure_pa / 1000.0, valid),
            "temperature_degc": _known(e.temperature_degc, valid),
            "radius_m": _known(e.radius_m, valid),
            "rolling_resistance": _known(e.crr, valid),  # nan: not available
            "loss_fraction": report.loss_fraction if valid else None,
            "quality": report.quality,
            "reasons": dict(zip(NAMES, (str(q) for q in report.quantities), strict=True))
            if valid else {q: str(report.reason) for q in NAMES}}


def _known(x: float, valid: bool) -> float | None:
    """``x`` while the report is valid and ``x`` is a number (available), else None."""
    return x if valid and not math.isnan(x) else None


def health_line(h: Mapping[str, Any]) -> str:
    """One line for the log: the counters of a :meth:`Service.health` dict and every
    wheel's status."""
    wheels = "; ".join(
        f"{w['name']} {'valid' if w['valid'] else 'not valid (' + w['reason'] + ')'}, "
        f"{w['warning_name']}" for w in h["wheels"]) or "no estimate yet"
    return (f"frames read {h['frames_read']}, decoded {h['decoded']}, rejected "
            f"{h['rejected']}, ignored {h['ignored']}, queue drops {h['queue_drops']}, "
            f"bus errors {h['bus_errors']}; estimates sent {h['estimates_sent']}, "
            f"frames sent {h['frames_sent']}, send errors {h['send_errors']}, "
            f"send drops {h['send_drops']}; {wheels}")


def log_wheel_warning(report: WheelReport) -> None:
    """The engine's ``on_warning``: one line when a wheel's warning level changes, at
    WARNING for an under-pressure level and at INFO otherwise (a warning cleared, or the
    level not available)."""
    level = logging.WARNING if report.warning in (UNDER, EXTREME_UNDER) else logging.INFO
    log.log(level, "wheel %s (location 0x%02X): %s, %.0f kPa (%.1f %% below reference)",
            report.name, report.location,
            level_name(report.warning),
            report.estimate.pressure_pa / 1000.0, 100.0 * report.loss_fraction)
