"""The files replay writes for a log: their names (:func:`output_paths`) and the rows of the
estimates CSV (:data:`CSV_COLUMNS`, :func:`csv_row`)."""

from __future__ import annotations

import functools
import math
import os
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from tirevs.engine.engine import WheelReport
from tirevs.engine.report import ALL_OK, NAMES, Quantities, Reason
from tirevs.engine.warning import level_name

__all__ = ["CSV_COLUMNS", "csv_header", "csv_row", "output_paths"]

#: columns of ``<stem>.estimates.csv``: ``timestamp`` on the log's clock, ``tire_location``
#: (SPN 929), the quantities under the names of the simulator's truth CSV
#: (:data:`tirevs.sim.truth.TRUTH_COLUMNS`, which joins on ``tire_location, timestamp``),
#: ``warning`` the level's name (:func:`~tirevs.engine.warning.level_name`) and
#: ``warning_code`` its TIRE1 code (SPN 2587); at the end, each quantity's availability (1:
#: its column holds the published number) and reason (tirevs.engine.plausibility)
CSV_COLUMNS = ("timestamp", "wheel", "tire_location", "valid", "reason", "pressure_kpa",
               "temperature_degc", "radius_m", "crr", "warning", "warning_code",
               "loss_fraction", "quality", "v_mps", "omega_radps",
               *(f"{q}_available" for q in NAMES), *(f"{q}_reason" for q in NAMES))
#: what ``<stem>`` leaves out of a log's name
_FORMAT_SUFFIXES = (".log", ".asc", ".blf", ".trc", ".csv", ".mf4", ".txt", ".candump")


def csv_header() -> str:
    """The first line of the estimates CSV."""
    return ",".join(CSV_COLUMNS) + "\n"


def _stem(path: Path) -> str:
    name = path.name
    if name.lower().endswith(".gz"):
        name = name[:-3]
    for suffix in _FORMAT_SUFFIXES:
        if name.lower().endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)]
    return Path(name).stem or name


def output_paths(log_paths: Sequence[str | os.PathLike], out_dir: str | os.PathLike
                 ) -> list[tuple[Path, Path]]:
    """``(<stem>.estimates.csv, <stem>.tirevs.log)`` in ``out_dir`` for each log; stems
    that repeat get ``-2``, ``-3``, ..."""
    out = Path(out_dir)
    seen: Counter = Counter()
    result = []
    for p in log_paths:
        stem = _stem(Path(p))
        seen[stem] += 1
        if seen[stem] > 1:
            stem = f"{stem}-{seen[stem]}"
        result.append((out / f"{stem}.estimates.csv", out / f"{stem}.tirevs.log"))
    return result


def csv_row(r: WheelReport, stamp: str | None = None) -> str:
    """One row of the estimates CSV (once per wheel and published estimate: the columns
    formatted inline; ``x - x == 0.0`` is ``math.isfinite(x)`` for a float); ``stamp``:
    ``r.t_s`` formatted already (the reports of a poll share it)."""
    if stamp is None:
        stamp = f"{r.t_s:.6f}"
    e = r.estimate
    name = _cell(r.name)
    reason = _cell(r.reason)
    level = _level_text(r.warning)
    if not r.valid:
        return (f"{stamp},{name},{r.location},0,{reason},,,,,{level},"
                f"{r.warning},,{r.quality},,,{_not_valid_text(r.reason)}\n")
    q = r.quantities
    if math.isfinite(e.pressure_pa + e.temperature_degc + e.radius_m + e.crr
                     + r.loss_fraction + e.v_mps + e.omega_radps):
        # the common case in one format (a sum is finite only if every term is)
        return (f"{stamp},{name},{r.location},1,{reason},"
                f"{e.pressure_pa / 1000.0:.3f},{e.temperature_degc:.3f},{e.radius_m:.6f},"
                f"{e.crr:.7f},{level},{r.warning},{r.loss_fraction:.5f},"
                f"{r.quality},{e.v_mps:.4f},{e.omega_radps:.4f},"
                f"{_ALL_OK_TEXT if q is ALL_OK else _quantities(q)}\n")
    p, t, rad, c = e.pressure_pa / 1000.0, e.temperature_degc, e.radius_m, e.crr
    loss, v, w = r.loss_fraction, e.v_mps, e.omega_radps
    return (f"{stamp},{name},{r.location},1,{reason},"
            f"{f'{p:.3f}' if p - p == 0.0 else ''},{f'{t:.3f}' if t - t == 0.0 else ''},"
            f"{f'{rad:.6f}' if rad - rad == 0.0 else ''},"
            f"{f'{c:.7f}' if c - c == 0.0 else ''},{level},{r.warning},"
            f"{f'{loss:.5f}' if loss - loss == 0.0 else ''},{r.quality},"
            f"{f'{v:.4f}' if v - v == 0.0 else ''},{f'{w:.4f}' if w - w == 0.0 else ''},"
            f"{_quantities(q)}\n")


#: the availability columns of the common case, every quantity published
_ALL_OK_TEXT = "1,1,1,1,ok,ok,ok,ok"


# The texts below are cached per value seen (few: the wheels' names, the reasons, the levels,
# the reasons' combinations): a row takes them once each.

@functools.cache
def _quantities(q: Quantities) -> str:
    """The availability and reason columns of a row."""
    return ",".join("1" if r == "ok" else "0" for r in q) + "," + ",".join(
        _cell(r) for r in q)


@functools.cache
def _level_text(level: int) -> str:
    """The warning column of a level."""
    return level_name(level)


@functools.cache
def _not_valid_text(reason: Reason) -> str:
    """The availability and reason columns of a row not valid for ``reason``."""
    return _quantities(Quantities.all(reason))


def _csv_text(s: str) -> str:
    if "," in s or '"' in s or "\n" in s:
        return '"' + s.replace('"', '""') + '"'
    return s


#: a text column (a wheel's name, a reason) as the CSV has it
_cell = functools.cache(_csv_text)
