"""The files replay writes for a log: their names (:func:`output_paths`) and the rows of the
estimates CSV (:data:`CSV_COLUMNS`, :func:`csv_row`)."""

from __future__ import annotations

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


def _fmt(x: float, spec: str) -> str:
    return format(x, spec) if math.isfinite(x) else ""


def csv_row(r: WheelReport) -> str:
    e = r.estimate
    name = _csv_text(r.name)
    reason = _REASON_TEXT.get(r.reason) or _csv_text(r.reason)
    if r.valid and math.isfinite(e.pressure_pa + e.temperature_degc + e.radius_m + e.crr
                                 + r.loss_fraction + e.v_mps + e.omega_radps):
        # the common case in one format (a sum is finite only if every term is)
        q = r.quantities
        return (f"{r.t_s:.6f},{name},{r.location},1,{reason},"
                f"{e.pressure_pa / 1000.0:.3f},{e.temperature_degc:.3f},{e.radius_m:.6f},"
                f"{e.crr:.7f},{level_name(r.warning)},{r.warning},{r.loss_fraction:.5f},"
                f"{r.quality},{e.v_mps:.4f},{e.omega_radps:.4f},"
                f"{_ALL_OK_TEXT if q is ALL_OK else _quantities(q)}\n")
    if r.valid:
        vals = (_fmt(e.pressure_pa / 1000.0, ".3f"), _fmt(e.temperature_degc, ".3f"),
                _fmt(e.radius_m, ".6f"), _fmt(e.crr, ".7f"), _fmt(r.loss_fraction, ".5f"),
                _fmt(e.v_mps, ".4f"), _fmt(e.omega_radps, ".4f"))
    else:
        vals = ("",) * 7
    return (f"{r.t_s:.6f},{name},{r.location},{1 if r.valid else 0},{reason},"
            f"{vals[0]},{vals[1]},{vals[2]},{vals[3]},{level_name(r.warning)},{r.warning},"
            f"{vals[4]},{r.quality},{vals[5]},{vals[6]},"
            f"{_quantities(r.quantities if r.valid else Quantities.all(r.reason))}\n")


#: the availability columns of the common case, every quantity published
_ALL_OK_TEXT = "1,1,1,1,ok,ok,ok,ok"
#: the availability and reason columns of each combination seen (at most the reasons'
#: combinations: bounded)
_QUANTITIES_TEXT: dict[Quantities, str] = {}


def _quantities(q: Quantities) -> str:
    """The availability and reason columns of a row."""
    if q is ALL_OK:
        return _ALL_OK_TEXT
    text = _QUANTITIES_TEXT.get(q)
    if text is None:
        flags = ",".join("1" if r == "ok" else "0" for r in q)
        text = _QUANTITIES_TEXT[q] = flags + "," + ",".join(_csv_text(r) for r in q)
    return text


def _csv_text(s: str) -> str:
    if "," in s or '"' in s or "\n" in s:
        return '"' + s.replace('"', '""') + '"'
    return s



#: the text of each reason in the CSV
_REASON_TEXT: dict[str, str] = {reason: _csv_text(reason) for reason in Reason}
