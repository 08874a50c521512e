"""The fleet's Parquet dataset: one folder per table, Hive-partitioned by truck and day
(``<out>/<table>/truck=<id>/day=<YYYY-MM-DD>/<key>.parquet``, one file per log), readable as
one table by pandas, Polars, DuckDB, Spark, pyarrow and ``dask.dataframe.read_parquet``.

Tables (:data:`TABLES`): ``estimates`` (the rows of ``<stem>.estimates.csv``, typed, with the
log's key), ``warnings`` (each warning level change, with its time), ``inputs`` (each input's
presence in each log: frames, longest gap, stale time), ``tires`` (per log and tire: rows,
valid rows, pressure statistics and its least-squares slope) and ``summaries`` (one row per
log: the :class:`~tirevs.replay.summary.ReplaySummary` counts).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from tirevs.engine.report import NAMES
from tirevs.engine.warning import NO_WARNING, NOT_AVAILABLE, level_name
from tirevs.replay.outputs import CSV_COLUMNS
from tirevs.replay.summary import ReplaySummary

__all__ = ["ESTIMATES", "TABLES", "estimates_from_csv", "partition_file", "read_table",
           "summary_tables"]

#: the estimates CSV's columns as Parquet types (``valid`` 0/1 as a boolean)
ESTIMATES = pa.schema([
    ("log_key", pa.string()), ("timestamp", pa.float64()), ("wheel", pa.string()),
    ("tire_location", pa.int32()), ("valid", pa.bool_()), ("reason", pa.string()),
    ("pressure_kpa", pa.float64()), ("temperature_degc", pa.float64()),
    ("radius_m", pa.float64()), ("crr", pa.float64()), ("warning", pa.string()),
    ("warning_code", pa.int8()), ("loss_fraction", pa.float64()), ("quality", pa.int8()),
    ("v_mps", pa.float64()), ("omega_radps", pa.float64()),
    # each quantity's availability (0/1) and reason (tirevs.engine.plausibility)
    *((f"{q}_available", pa.int8()) for q in NAMES),
    *((f"{q}_reason", pa.string()) for q in NAMES)])
assert tuple(ESTIMATES.names[1:]) == CSV_COLUMNS

WARNINGS = pa.schema([("log_key", pa.string()), ("log", pa.string()),
                      ("timestamp", pa.float64()), ("wheel", pa.string()),
                      ("level", pa.int8()), ("level_name", pa.string())])
INPUTS = pa.schema([("log_key", pa.string()), ("log", pa.string()), ("input", pa.string()),
                    ("pgn", pa.int32()), ("used", pa.bool_()), ("frames", pa.int64()),
                    ("first_s", pa.float64()), ("last_s", pa.float64()),
                    ("span_s", pa.float64()), ("longest_gap_s", pa.float64()),
                    ("longest_gap_at_s", pa.float64()), ("stale_s", pa.float64()),
                    ("stale_limit_s", pa.float64())])
TIRES = pa.schema([("log_key", pa.string()), ("log", pa.string()), ("wheel", pa.string()),
                   ("tire_location", pa.int32()), ("rows", pa.int64()),
                   ("valid_rows", pa.int64()), ("first_s", pa.float64()),
                   ("last_s", pa.float64()), ("t_mean_s", pa.float64()),
                   ("pressure_mean_kpa", pa.float64()), ("pressure_min_kpa", pa.float64()),
                   ("pressure_max_kpa", pa.float64()), ("pressure_last_kpa", pa.float64()),
                   ("pressure_slope_kpa_per_h", pa.float64()),
                   ("temperature_mean_degc", pa.float64()), ("warnings_raised", pa.int64())])
SUMMARIES = pa.schema([
    ("log_key", pa.string()), ("log", pa.string()), ("log_sha256", pa.string()),
    ("config", pa.string()), ("format", pa.string()), ("size_bytes", pa.int64()),
    ("frames", pa.int64()), ("to_engine", pa.int64()), ("decoded", pa.int64()),
    ("ignored", pa.int64()), ("rejected", pa.int64()), ("na_values", pa.int64()),
    ("malformed", pa.int64()), ("first_s", pa.float64()), ("last_s", pa.float64()),
    ("estimates_written", pa.int64()), ("warnings_raised", pa.int64()),
    ("warnings_cleared", pa.int64()), ("resets", pa.int64()), ("out_of_order", pa.int64()),
    ("has_inputs", pa.bool_()), ("warnings", pa.string()), ("elapsed_s", pa.float64())])
#: table name -> schema (without the partition columns ``truck`` and ``day``)
TABLES = {"estimates": ESTIMATES, "warnings": WARNINGS, "inputs": INPUTS, "tires": TIRES,
          "summaries": SUMMARIES}


def estimates_from_csv(csv_path: str | os.PathLike, log_key: str) -> pa.Table:
    """``<stem>.estimates.csv`` as a table of :data:`ESTIMATES` (empty cells are nulls)."""
    types = {f.name: (pa.int8() if f.name == "valid" else f.type) for f in ESTIMATES
             if f.name != "log_key"}
    table = pacsv.read_csv(
        csv_path, read_options=pacsv.ReadOptions(column_names=list(CSV_COLUMNS),
                                                 skip_rows=1),
        convert_options=pacsv.ConvertOptions(column_types=types,
                                             strings_can_be_null=False))
    table = table.set_column(table.schema.get_field_index("valid"), "valid",
                             pc.equal(table["valid"], 1))
    keys = pa.array([log_key] * table.num_rows, pa.string()).dictionary_encode().cast(
        pa.string())
    return table.add_column(0, "log_key", keys).cast(ESTIMATES)


def _tires(est: pa.Table, key: str, log: str, s: ReplaySummary) -> pa.Table:
    """Per tire of one log: counts and pressure statistics of its valid rows."""
    raised: dict[str, int] = {}
    for _t, wheel, level in s.warning_events:
        if level not in (NO_WARNING, NOT_AVAILABLE):
            raised[wheel] = raised.get(wheel, 0) + 1
    rows: dict[str, list[Any]] = {f.name: [] for f in TIRES}
    wheels = est["wheel"].to_numpy(zero_copy_only=False)
    t = est["timestamp"].to_numpy()
    valid = est["valid"].to_numpy(zero_copy_only=False).astype(bool)
    p = est["pressure_kpa"].to_numpy(zero_copy_only=False)
    temp = est["temperature_degc"].to_numpy(zero_copy_only=False)
    loc = est["tire_location"].to_numpy()
    for wheel in dict.fromkeys(wheels):
        sel = wheels == wheel
        ok = sel & valid & np.isfinite(p)
        tv, pv = t[ok], p[ok]
        slope = np.nan
        if len(tv) >= 2 and tv[-1] > tv[0]:
            slope = float(np.polyfit(tv - tv[0], pv, 1)[0]) * 3600.0
        nan = len(tv) == 0
        for name, value in (
                ("log_key", key), ("log", log), ("wheel", str(wheel)),
                ("tire_location", int(loc[sel][0])), ("rows", int(sel.sum())),
                ("valid_rows", int(ok.sum())), ("first_s", float(t[sel][0])),
                ("last_s", float(t[sel][-1])),
                ("t_mean_s", np.nan if nan else float(tv.mean())),
                ("pressure_mean_kpa", np.nan if nan else float(pv.mean())),
                ("pressure_min_kpa", np.nan if nan else float(pv.min())),
                ("pressure_max_kpa", np.nan if nan else float(pv.max())),
                ("pressure_last_kpa", np.nan if nan else float(pv[-1])),
                ("pressure_slope_kpa_per_h", slope),
                ("temperature_mean_degc",
                 np.nan if nan else float(np.nanmean(temp[ok]))),
                ("warnings_raised", raised.get(str(wheel), 0))):
            rows[name].append(value)
    return pa.table(rows, schema=TIRES)


def summary_tables(s: ReplaySummary, est: pa.Table, key: str, log_sha256: str,
                   config: str) -> dict[str, pa.Table]:
    """The ``warnings``, ``inputs``, ``tires`` and ``summaries`` rows of one replayed log."""
    log = s.log
    warnings = pa.table({"log_key": [key] * len(s.warning_events),
                         "log": [log] * len(s.warning_events),
                         "timestamp": [e[0] for e in s.warning_events],
                         "wheel": [e[1] for e in s.warning_events],
                         "level": [e[2] for e in s.warning_events],
                         "level_name": [level_name(e[2]) for e in s.warning_events]},
                        schema=WARNINGS)
    span = s.span_s
    inputs = pa.table({"log_key": [key] * len(s.inputs), "log": [log] * len(s.inputs),
                       "input": [p.name for p in s.inputs], "pgn": [p.pgn for p in s.inputs],
                       "used": [p.used for p in s.inputs],
                       "frames": [p.frames for p in s.inputs],
                       "first_s": [p.first_s for p in s.inputs],
                       "last_s": [p.last_s for p in s.inputs],
                       "span_s": [span] * len(s.inputs),
                       "longest_gap_s": [p.longest_gap_s for p in s.inputs],
                       "longest_gap_at_s": [p.longest_gap_at_s for p in s.inputs],
                       "stale_s": [p.stale_s for p in s.inputs],
                       "stale_limit_s": [p.stale_limit_s for p in s.inputs]}, schema=INPUTS)
    summary = pa.table({
        "log_key": [key], "log": [log], "log_sha256": [log_sha256], "config": [config],
        "format": [s.format], "size_bytes": [s.size_bytes], "frames": [s.frames],
        "to_engine": [s.to_engine], "decoded": [s.decoded], "ignored": [s.ignored],
        "rejected": [s.rejected], "na_values": [s.na_values], "malformed": [s.malformed],
        "first_s": [s.first_s], "last_s": [s.last_s],
        "estimates_written": [s.estimates_written], "warnings_raised": [s.warnings_raised],
        "warnings_cleared": [s.warnings_cleared], "resets": [s.resets],
        "out_of_order": [s.out_of_order], "has_inputs": [s.has_inputs],
        "warnings": ["\n".join(s.warnings)], "elapsed_s": [s.elapsed_s]}, schema=SUMMARIES)
    return {"warnings": warnings, "inputs": inputs, "tires": _tires(est, key, log, s),
            "summaries": summary}


def partition_file(out_dir: str | os.PathLike, table: str, truck: str, day: str,
                   key: str) -> Path:
    """Where one log's rows of ``table`` go (Hive partitioning: ``truck=``, ``day=``)."""
    return Path(out_dir) / table / f"truck={truck}" / f"day={day}" / f"{key}.parquet"


def write_partition(table: pa.Table, path: Path) -> None:
    """Write one Parquet file, atomically (a reader never sees half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    pq.write_table(table, tmp, compression="zstd")
    os.replace(tmp, path)


def read_table(out_dir: str | os.PathLike, table: str,
               columns: list[str] | None = None) -> pa.Table:
    """One table of the dataset with its ``truck`` and ``day`` columns (empty if none)."""
    import pyarrow.dataset as ds

    folder = Path(out_dir) / table
    schema = TABLES[table]
    part = pa.schema([("truck", pa.string()), ("day", pa.string())])
    full = pa.schema(list(schema) + list(part))
    if not folder.is_dir():
        return full.empty_table() if columns is None else full.empty_table().select(columns)
    data = ds.dataset(folder, format="parquet", schema=full,
                      partitioning=ds.partitioning(part, flavor="hive"),
                      ignore_prefixes=[".", "_"])
    return data.to_table(columns=columns)
