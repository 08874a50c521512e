"""Reloading the configuration file while the daemon runs (SIGHUP): what may change, and how.

:data:`RELOADABLE` lists what a reload applies; a change anywhere else (bus, DBC, truck,
wheels, estimator, address, queue, files) would need new threads, a new engine or a new
address claim, and is logged as not reloaded.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Any

from tirevs.config import ServiceConfig, load_service_config
from tirevs.daemon.tuning import DAEMON_LOGGER
from tirevs.engine.engine import Engine
from tirevs.errors import TirevsError

__all__ = ["RELOADABLE", "changed_keys", "reload_config"]

log = logging.getLogger(DAEMON_LOGGER)

#: what a reload (SIGHUP) applies, by section of the configuration (None: all of it)
RELOADABLE: dict[str, tuple[str, ...] | None] = {
    "output": ("estimate_rate_hz", "tire_period_s", "max_frames_per_s"),
    "warning": None,
    "service": ("health_period_s", "checkpoint_period_s"),
}


def changed_keys(a: Any, b: Any, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two configuration dataclasses."""
    if not (dataclasses.is_dataclass(a) and type(a) is type(b)):
        return [prefix] if a != b else []
    out: list[str] = []
    for f in dataclasses.fields(a):
        key = f"{prefix}.{f.name}" if prefix else f.name
        out.extend(changed_keys(getattr(a, f.name), getattr(b, f.name), key))
    return out


def reload_config(path: Path | None, running: ServiceConfig,
                  engine: Engine) -> ServiceConfig | None:
    """Read the configuration file again and apply its reloadable parts to ``engine``.

    Every outcome is logged in one or two lines (what was applied, what was not).

    Returns
    -------
    ServiceConfig or None
        The configuration to run with from now on (``running`` itself when nothing
        reloadable changed); None if nothing was reloaded (no file, an invalid file, or the
        engine refused it), and the running configuration stays.
    """
    if path is None:
        log.warning("reload requested, but the configuration was not read from a file: "
                    "nothing reloaded")
        return None
    try:
        new = load_service_config(path)
    except TirevsError as exc:
        log.error("reload: %s; the running configuration is kept", exc)
        return None
    parts = {}
    for section, keys in RELOADABLE.items():
        cur, fresh = getattr(running, section), getattr(new, section)
        parts[section] = fresh if keys is None else dataclasses.replace(
            cur, **{k: getattr(fresh, k) for k in keys})
    reloaded = dataclasses.replace(running, **parts)
    applied = changed_keys(running, reloaded)
    ignored = [k for k in changed_keys(reloaded, new) if k != "source"]
    result = running
    if applied:
        try:
            engine.reconfigure(reloaded)
        except Exception:  # a reload must not stop the daemon
            log.exception("reload of %s failed; the running configuration is kept", path)
            return None
        result = reloaded
    log.info("reloaded %s: %s", path,
             "applied " + ", ".join(applied) if applied else "no reloadable change")
    if ignored:
        log.warning("reload: %s changed in %s but not reloaded (restart tirevs to apply "
                    "them; only %s are reloaded)", ", ".join(ignored), path,
                    ", ".join(s if k is None else f"{s}.{{{','.join(k)}}}"
                              for s, k in RELOADABLE.items()))
    return result
