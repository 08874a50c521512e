"""The PNG of a replay's estimates against time, per wheel, with warnings and ground truth."""

from __future__ import annotations

import csv
import math
import os
from array import array
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tirevs.engine.engine import WheelReport
from tirevs.errors import TirevsError

__all__ = ["EstimateSeries", "plot_estimates", "plot_series", "require_matplotlib"]


def require_matplotlib() -> Any:
    try:
        import matplotlib
    except ImportError:
        raise TirevsError("--plot needs matplotlib, which is not installed "
                          "(pip install matplotlib, or pip install tirevs[plot])") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _read_truth(path: Path) -> dict[int, dict[str, list[float]]]:
    need = ("timestamp", "tire_location", "pressure_kpa", "temperature_degc", "radius_m",
            "crr")
    out: dict[int, dict[str, list[float]]] = {}
    try:
        with open(path, encoding="utf-8", newline="") as f:
            rd = csv.DictReader(f)
            missing = [c for c in need if c not in (rd.fieldnames or ())]
            if missing:
                raise TirevsError(f"{path}: truth CSV lacks column(s) {', '.join(missing)}")
            for lineno, row in enumerate(rd, 2):
                try:
                    loc = int(row["tire_location"], 0)
                    vals = {k: float(row[k]) if row[k] not in ("", None) else math.nan
                            for k in need if k != "tire_location"}
                except ValueError as exc:
                    raise TirevsError(f"{path}:{lineno}: {exc}") from None
                d = out.setdefault(loc, {k: [] for k in need if k != "tire_location"})
                for k, v in vals.items():
                    d[k].append(v)
    except OSError as exc:
        raise TirevsError(f"{path}: cannot read: {exc.strerror or exc}") from None
    return out


_PANELS = (("pressure_kpa", "pressure [kPa]"), ("temperature_degc", "temperature [degC]"),
           ("radius_m", "effective radius [m]"), ("crr", "rolling resistance [-]"))


class EstimateSeries:
    """The estimates of each wheel for the plot, as float arrays (8 bytes a value); not
    valid estimates are NaN."""

    def __init__(self) -> None:
        self.by_wheel: dict[tuple[str, int], dict[str, array]] = {}

    def add(self, r: WheelReport) -> None:
        d = self.by_wheel.get((r.name, r.location))
        if d is None:
            d = self.by_wheel[(r.name, r.location)] = {
                k: array("d") for k in ("t", *(key for key, _ in _PANELS))}
        e = r.estimate
        nan = math.nan
        ok = r.valid
        d["t"].append(r.t_s)
        d["pressure_kpa"].append(e.pressure_pa / 1000.0 if ok else nan)
        d["temperature_degc"].append(e.temperature_degc if ok else nan)
        d["radius_m"].append(e.radius_m if ok else nan)
        d["crr"].append(e.crr if ok else nan)


def plot_estimates(rows: Sequence[WheelReport], path: str | os.PathLike, *,
                   warning_events: Sequence[tuple[float, str, int]] = (),
                   truth: str | os.PathLike | None = None, title: str = "",
                   t0: float = 0.0) -> None:
    """PNG of pressure, temperature, radius and rolling resistance against time per wheel.

    Time is in seconds from ``t0`` (the start of the log). Invalid estimates are gaps;
    warning changes are vertical lines (red: raised, green: cleared). ``truth`` rows (the
    simulator's truth CSV, :data:`tirevs.sim.truth.TRUTH_COLUMNS`, on the log's clock) are
    dashed.
    """
    series = EstimateSeries()
    for r in rows:
        series.add(r)
    plot_series(series, path, warning_events=warning_events, truth=truth, title=title, t0=t0)


def plot_series(series: EstimateSeries, path: str | os.PathLike, *,
          warning_events: Sequence[tuple[float, str, int]], truth: str | os.PathLike | None,
          title: str, t0: float) -> None:
    plt = require_matplotlib()
    panels = _PANELS
    by_wheel = series.by_wheel
    tru = _read_truth(Path(truth)) if truth is not None else {}
    fig, axes = plt.subplots(len(panels), 1, sharex=True, figsize=(10, 9))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, ((name, loc), d) in enumerate(sorted(by_wheel.items(), key=lambda kv: kv[0][1])):
        c = colours[i % len(colours)]
        for ax, (key, label) in zip(axes, panels):
            ax.plot([t - t0 for t in d["t"]], d[key], color=c, lw=1.0,
                    label=f"{name} (0x{loc:02X})")
            ax.set_ylabel(label)
        td = tru.get(loc)
        if td:
            tt = [t - t0 for t in td["timestamp"]]  # the truth is on the log's clock
            for ax, (key, _) in zip(axes, panels):
                ax.plot(tt, td[key], color=c, lw=1.0, ls="--", label=f"truth 0x{loc:02X}")
    for t, _, level in warning_events:
        for ax in axes:
            ax.axvline(t - t0, color="tab:red" if level in (3, 4) else "tab:green", lw=0.8,
                       alpha=0.7)
    if by_wheel:
        axes[0].legend(loc="best", fontsize="small")
    else:
        axes[0].text(0.5, 0.5, "no estimates", transform=axes[0].transAxes, ha="center")
    axes[-1].set_xlabel("time from the start of the log [s]")
    if title:
        axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(str(path), dpi=100)
    plt.close(fig)
