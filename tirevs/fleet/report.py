"""The fleet report: per truck and tire the pressure trend, the warnings with their times,
how much of the drive an estimate was available; per truck the input gaps and each input's
availability; the logs that failed, with their errors. Built from the dataset's small tables
(``tires``, ``warnings``, ``inputs``, ``summaries``), so it covers every run into the folder,
not only the last."""

from __future__ import annotations

import math
import os
from collections import defaultdict
from collections.abc import Sequence
from datetime import datetime, timezone

import numpy as np

from tirevs.fleet.runner import FleetRun, TaskFailure
from tirevs.fleet.tables import read_table

__all__ = ["MIN_TREND_DRIVE_S", "fleet_report", "when"]

_EPOCH_MIN_S = 946684800.0
#: the shortest drive whose pressure slope is reported as a trend [s]
MIN_TREND_DRIVE_S = 600.0


def when(t_s: float) -> str:
    """A time stamp as a person reads it: UTC calendar time, or seconds if not calendar."""
    if t_s >= _EPOCH_MIN_S:
        return datetime.fromtimestamp(t_s, timezone.utc).strftime("%Y-%m-%d %H:%M:%S")
    return f"{t_s:.3f} s"


def _rows(table: object) -> list[dict]:
    return table.to_pylist()  # type: ignore[attr-defined]


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}{'' if n == 1 else 's'}"


def _trend(logs: list[dict]) -> str:
    """The pressure trend of one tire over its logs: least squares of the logs' mean
    pressures against their mean times (kPa/day) when they span more than a day, else the
    slope within the drive (kPa/h)."""
    pts = [(r["t_mean_s"], r["pressure_mean_kpa"]) for r in logs
           if r["valid_rows"] and math.isfinite(r["pressure_mean_kpa"])]
    if not pts:
        return "no valid estimate"
    t = np.array([p[0] for p in pts])
    p = np.array([p[1] for p in pts])
    head = f"{p[np.argmin(t)]:.1f} -> {p[np.argmax(t)]:.1f} kPa (log means)"
    if len(pts) >= 2 and t.max() - t.min() > 86400.0:
        slope = np.polyfit((t - t.min()) / 86400.0, p, 1)[0]
        return f"{head}, trend {slope:+.2f} kPa/day over {len(pts)} logs"
    # a shorter drive's slope is the estimator's start-up transient, not the tire
    slopes = [r["pressure_slope_kpa_per_h"] for r in logs
              if math.isfinite(r["pressure_slope_kpa_per_h"])
              and r["last_s"] - r["first_s"] >= MIN_TREND_DRIVE_S]
    if slopes:
        return f"{head}, within the drive {float(np.mean(slopes)):+.2f} kPa/h"
    return head


def fleet_report(out_dir: str | os.PathLike, run: FleetRun | None = None,
                 failures: Sequence[TaskFailure] = ()) -> str:
    """The report of the dataset in ``out_dir`` (text), with the run's counts if given."""
    tires = _rows(read_table(out_dir, "tires"))
    warnings = _rows(read_table(out_dir, "warnings"))
    inputs = _rows(read_table(out_dir, "inputs"))
    summaries = _rows(read_table(out_dir, "summaries"))
    failures = list(run.failures if run is not None else failures)
    lines = []
    days = sorted({s["day"] for s in summaries})
    lines.append(f"fleet: {_count(len({s['truck'] for s in summaries}), 'truck')}, "
                 f"{_count(len(summaries), 'log')}"
                 + (f" from {days[0]} to {days[-1]}" if days else "")
                 + f", {sum(s['frames'] for s in summaries):,} frames, "
                 f"{sum(s['last_s'] - s['first_s'] for s in summaries) / 3600.0:.2f} h of "
                 "driving")
    if run is not None:
        lines.append(f"this run: {len(run.replayed)} replayed, {len(run.skipped)} skipped "
                     f"(done before), {len(run.failures)} failed, in {run.elapsed_s:.1f} s on "
                     f"{run.workers} workers")
    by_truck: dict[str, list[dict]] = defaultdict(list)
    for r in tires:
        by_truck[r["truck"]].append(r)
    warn_by: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for w in warnings:
        warn_by[(w["truck"], w["wheel"])].append(w)
    inputs_by: dict[str, list[dict]] = defaultdict(list)
    for r in inputs:
        inputs_by[r["truck"]].append(r)
    starts = {s["log_key"]: float(s["first_s"]) for s in summaries}
    for truck in sorted(set(by_truck) | set(inputs_by)):
        rows = by_truck[truck]
        n_logs = len({r["log_key"] for r in rows})
        lines.append(f"truck {truck}: {_count(n_logs, 'log')}")
        wheels: dict[tuple[str, int], list[dict]] = defaultdict(list)
        for r in rows:
            wheels[(r["wheel"], r["tire_location"])].append(r)
        for (wheel, loc), logs in sorted(wheels.items()):
            n, valid = sum(r["rows"] for r in logs), sum(r["valid_rows"] for r in logs)
            lines.append(f"  tire {wheel} (location {loc:#04x}): {_trend(logs)}; estimate "
                         f"available {100.0 * valid / n if n else 0.0:.1f} % of {n} rows")
            for w in sorted(warn_by[(truck, wheel)], key=lambda w: w["timestamp"]):
                lines.append(f"    {when(w['timestamp'])} {w['level_name']}")
        per_input: dict[str, list[dict]] = defaultdict(list)
        for r in inputs_by[truck]:
            if r["used"]:
                per_input[r["input"]].append(r)
        for name, rs in sorted(per_input.items()):
            span = sum(r["span_s"] for r in rs)
            stale = sum(min(r["stale_s"], r["span_s"]) for r in rs)
            gap = max(rs, key=lambda r: r["longest_gap_s"])
            at = gap["longest_gap_at_s"] + starts.get(gap["log_key"], 0.0)
            share = 100.0 * (1.0 - stale / span) if span else 0.0
            lines.append(f"  input {name}: available {share:.1f} % of the drive; longest gap "
                         f"{gap['longest_gap_s']:.3f} s at {when(at)} "
                         f"({os.path.basename(gap['log'])})")
    if failures:
        lines.append(f"failed: {_count(len(failures), 'log')}")
        for f in failures:
            lines.append(f"  {f.log} (truck {f.truck}): {f.error}")
    return "\n".join(lines) + "\n"

