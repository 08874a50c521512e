"""Issue 12's done-when benchmark: every wheel end's estimates on simulated real drives.

Real drives (configs/scenarios/<truck>-realdrive-*.yaml) of the 4x2 tractor and the 5-axle
tractor-trailer of configs/trucks/: 200 service brake applications an hour, the 12-speed
gearbox shifting (clutch open, ETC2 late), grades of +-4 % with the retarder on the
downhills, a payload 30 % over what the configuration says, EEC1 in whole percent, CCVS1 the
speed reference (+2.5 %, from the drive axle), +-1 % radius spread. Each drive is simulated
and replayed with configs/<truck>-sim.yaml as benchmarks/bench_itpms.py does (its harness,
imported). Per drive and wheel end:

* the pressure's cruise error, metric (19) (bench_itpms: steady speed, after learning,
  before any loss on the wheel);
* estimates marked valid outside physical bounds (PHYSICAL_BOUNDS): tire temperature outside
  [ambient - 10, 150] degC, pressure, radius or C_rr beyond what a tire can have;
* false warnings (raised on a wheel end without a tire event, or before its event);
* the share of the estimates, after learning, in which each quantity (pressure, radius,
  temperature, C_rr) is available: from the estimates CSV's per-quantity validity columns
  where it has them (:func:`availability_columns`), else from the row's ``valid`` (and the
  value being a number: a free-rolling wheel's C_rr is nan).

``--hours N`` adds N simulated hours per truck of nominal real drives (30 minutes each, an
ignition cycle each: the nominal scenario with its own speed table, weather, brake and
noise seeds, and start on the grade profile) and prints their sums per wheel end. Run with
``--help`` for the options.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import multiprocessing
import os
import shutil
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import bench_false_alarms as fa  # noqa: E402
import bench_itpms as bench  # noqa: E402

from tirevs.sim import load_scenario  # noqa: E402
from tirevs.sim.scenario import GradeProfile  # noqa: E402

#: the scenario files per truck: tire events, and the same drive without them
SCENARIOS = {"events": "{truck}-realdrive-30min.yaml",
             "nominal": "{truck}-realdrive-nominal.yaml"}
#: the quantities, by their value column in the estimates CSV
QUANTITIES = {"pressure": "pressure_kpa", "radius": "radius_m",
              "temperature": "temperature_degc", "crr": "crr"}
#: the names a per-quantity validity column may have in the estimates CSV ({q}: a key of
#: QUANTITIES, {col}: its value column), first match wins
AVAILABILITY_NAMES = ("{q}_valid", "valid_{q}", "{col}_valid", "{q}_available")
#: physical bounds (issue 12): a tire is not colder than the ambient air by more than the
#: road and the wind can take (10 K), nor above 150 degC (tread compounds revert above
#: 120-150 degC; a tire that hot is destroyed, not measured)
T_BELOW_AMBIENT_K = 10.0
T_MAX_DEGC = 150.0
#: a tire's gauge pressure is above 0, and at most its cold reference brought to T_MAX_DEGC
#: by the ideal-gas law (6) (no air comes in while driving)
#: the radius: a loaded tire is at most ~5 % below its unloaded radius and grows < 1 % at
#: 90 km/h; a flat one sits on its sidewalls, ~20 % below: [0.8, 1.1] x its loaded radius,
#: widened to what the model's radius sensitivity a_R (12) gives at the pressure bounds
#: (0 and the hot maximum), 2 % more for its speed term (a_R 0.3, the paper's, moves the
#: radius 13 % at +44 % of pressure)
RADIUS_BOUNDS = (0.8, 1.1)
RADIUS_SPEED_MARGIN = 0.02
#: C_rr: truck tires (UN R117 C3) are 4-8e-3 (EU label classes A-E), twice that deflated;
#: negative or above 0.05 is no tire
CRR_BOUNDS = (0.0, 0.05)
PHYSICAL_BOUNDS = {"temperature": f"[ambient - {T_BELOW_AMBIENT_K:g}, {T_MAX_DEGC:g}] degC",
                   "pressure": f"(0, reference x (273.15 + {T_MAX_DEGC:g}) / (273.15 + "
                               "ambient)] kPa",
                   "radius": f"[min({RADIUS_BOUNDS[0]:g}, 1 - a_R), max({RADIUS_BOUNDS[1]:g}, "
                             f"1 + a_R x (p_max / reference - 1) + {RADIUS_SPEED_MARGIN:g})] x "
                             "loaded radius",
                   "crr": f"[{CRR_BOUNDS[0]:g}, {CRR_BOUNDS[1]:g}]"}
#: the grade profile's start is moved by up to this much for the --hours drives [m]
GRADE_SHIFT_M = (0.0, 12000.0)


# ------------------------------------------------------------------ what a drive shows
def availability_columns(columns) -> dict[str, str | None]:
    """Per quantity, the estimates CSV's column saying whether it is available (None: the
    CSV has none; the row's ``valid`` applies)."""
    cols = set(columns)
    out: dict[str, str | None] = {}
    for q, col in QUANTITIES.items():
        names = [n.format(q=q, col=col) for n in AVAILABILITY_NAMES]
        out[q] = next((n for n in names if n in cols), None)
    return out


def _flag(column: pd.Series) -> np.ndarray:
    """A validity column as booleans (1/0, true/false, True/False; anything else: False)."""
    if column.dtype == bool:
        return column.to_numpy()
    text = column.astype(str).str.strip().str.lower()
    return text.isin(("1", "1.0", "true", "yes")).to_numpy()


def _bounds(q: str, values: np.ndarray, ambient_degc: float, reference_kpa: float,
            loaded_radius_m: float, a_r: float) -> np.ndarray:
    """Which ``values`` of quantity ``q`` are inside its physical bounds (nan: outside)."""
    p_max = reference_kpa * (273.15 + T_MAX_DEGC) / (273.15 + ambient_degc)
    with np.errstate(invalid="ignore"):
        if q == "temperature":
            return (values >= ambient_degc - T_BELOW_AMBIENT_K) & (values <= T_MAX_DEGC)
        if q == "pressure":
            return (values > 0.0) & (values <= p_max)
        if q == "radius":
            lo = min(RADIUS_BOUNDS[0], 1.0 - a_r)
            hi = max(RADIUS_BOUNDS[1], 1.0 + a_r * (p_max / reference_kpa - 1.0)
                     + RADIUS_SPEED_MARGIN)
            return (values >= lo * loaded_radius_m) & (values <= hi * loaded_radius_m)
        return (values >= CRR_BOUNDS[0]) & (values <= CRR_BOUNDS[1])


@dataclasses.dataclass
class WheelQuality:
    """What one wheel end's estimates of one drive say beyond bench_itpms's figures."""

    location: int
    source: str                     #: "per-quantity columns" or "valid"
    available: dict[str, float]     #: per quantity, share of rows after learning [%]
    out_of_bounds: dict[str, int]   #: per quantity, rows marked available and outside
    #: per quantity with rows outside, the lowest and highest value marked available
    extremes: dict[str, tuple[float, float]]
    reason: str                     #: the commonest reason of rows not valid after learning


def inspect(csv: Path, truth: Path, config, layout, scenario) -> dict[int, WheelQuality]:
    """bench_itpms.run_drive's ``inspect``: per monitored wheel end (tire location), the
    availability of each quantity and the rows outside physical bounds."""
    est = pd.read_csv(csv)
    est["t"] = est["timestamp"] - bench.DEFAULT_EPOCH_S
    avail_cols = availability_columns(est.columns)
    ambient = scenario.ambient_temperature_degc
    by_loc = {layout.tires[i].location: k for k, e in enumerate(layout.ends) for i in e.tires}
    out = {}
    for wc in config.wheels:
        end = layout.ends[by_loc[wc.location]]
        tire = layout.tires[end.tires[0]]
        loaded = layout.spec.axles[end.axle].loaded_radius_m or layout.params.loaded_radius_m
        reference = wc.reference_pressure_kpa or 100.0 * tire.nominal_bar
        w = est[est["tire_location"] == wc.location].sort_values("t")
        learned = bench.learned_at(w)
        after = w["t"].to_numpy() >= learned if math.isfinite(learned) else \
            np.zeros(len(w), dtype=bool)
        valid = w["valid"].to_numpy() == 1
        a_r = float(wc.truck_overrides.get("radius_pressure_pct_per_pct",
                                           layout.params.radius_pressure_pct_per_pct))
        available, outside, extremes = {}, {}, {}
        for q, col in QUANTITIES.items():
            values = pd.to_numeric(w[col], errors="coerce").to_numpy(dtype=float)
            if avail_cols[q] is not None:
                marked = _flag(w[avail_cols[q]])
            else:  # the row's valid, and a number (C_rr of a free wheel is nan, not invalid)
                marked = valid & np.isfinite(values)
            # a quantity marked available that is nan, or outside its bounds, is not physical
            inside = _bounds(q, values, ambient, reference, loaded, a_r)
            outside[q] = int((marked & ~inside).sum())
            if outside[q]:
                shown = values[marked]
                extremes[q] = (float(np.nanmin(shown)), float(np.nanmax(shown))) \
                    if np.isfinite(shown).any() else (math.nan, math.nan)
            available[q] = float(100.0 * marked[after].mean()) if after.any() else 0.0
        reasons = Counter(w["reason"].to_numpy()[after & ~valid])
        out[wc.location] = WheelQuality(
            wc.location, "per-quantity columns" if any(avail_cols.values()) else "valid",
            available, outside, extremes, reasons.most_common(1)[0][0] if reasons else "")
    return out


# ------------------------------------------------------------------ the drives
def scenario_of(truck: str, label: str, k: int):
    """The drive: ``label`` ``events`` or ``nominal`` (drive 0: the file as it is; k > 0:
    the nominal drive with its own speed table, weather, seeds and grade start)."""
    sc = load_scenario(bench.SCENARIOS / SCENARIOS[label].format(truck=truck))
    if k == 0:
        return sc
    sc = fa.seeded_drive(sc, truck, k)
    rng = np.random.default_rng([k, len(truck), 12])
    shift = float(rng.uniform(*GRADE_SHIFT_M))
    pts = sc.grade.points
    if pts:
        xs = [p[0] for p in pts]
        g0 = float(np.interp(shift, xs, [p[1] for p in pts]))
        pts = ((0.0, round(g0, 4)),) + tuple((round(x - shift, 3), g) for x, g in pts
                                             if x > shift)
    return sc.with_changes(
        name=f"realdrive-{truck}-{k}", grade=GradeProfile(points=pts),
        brakes=dataclasses.replace(sc.brakes, seed=sc.brakes.seed + 1000 * k))


def _task(args: tuple):
    truck, label, k, a_r, workdir, duration = args
    sc = scenario_of(truck, label, k)
    if duration:
        sc = sc.with_changes(duration_s=duration)
    r = bench.run_drive(truck, label, a_r, Path(workdir), scenario=sc, inspect=inspect)
    return truck, label, k, sc.ambient_temperature_degc, r


# ------------------------------------------------------------------ tables
_Q_SHORT = {"pressure": "P", "radius": "R", "temperature": "T", "crr": "Crr"}


def _avail(q: WheelQuality) -> str:
    return "/".join(bench._f(q.available[k], ".0f") for k in QUANTITIES)


def _oob(q: WheelQuality) -> str:
    return "/".join(str(q.out_of_bounds[k]) for k in QUANTITIES)


def drive_table(results: list) -> str:
    """Per drive and wheel end."""
    rows = []
    for truck, label, k, ambient, r in results:
        for w in r.wheels:
            q = r.extra[w.location]
            event = ""
            if w.event:
                delay = w.warned_s - w.true_loss_s
                event = f"{w.event}: 20 % at {bench._f(w.true_loss_s, '.0f')}, warned " \
                        f"{bench._f(w.warned_s, '.0f')} ({bench._f(delay, '+.0f')})"
            rows.append([truck, bench._f(r.a_r, "g"), f"{label} {k}", bench._f(ambient, ".0f"),
                         w.name, w.kind, bench._f(w.learned_s, ".0f"), bench._f(w.e_p),
                         _avail(q), _oob(q), str(w.false_warnings), event, q.reason])
    return bench._table(["truck", "a_R", "drive", "amb [C]", "wheel", "kind", "learned [s]",
                         "e_P [%]", "available P/R/T/Crr [%]", "outside bounds P/R/T/Crr",
                         "false warn", "event", "commonest reason not valid"], rows)


def bounds_table(results: list) -> str:
    """Per drive and wheel end with estimates outside the bounds: how far out."""
    rows = []
    for truck, label, k, ambient, r in results:
        for w in r.wheels:
            q = r.extra[w.location]
            for name, (lo, hi) in q.extremes.items():
                rows.append([truck, bench._f(r.a_r, "g"), f"{label} {k}", w.name, name,
                             str(q.out_of_bounds[name]), bench._f(lo, ".4g"),
                             bench._f(hi, ".4g")])
    return bench._table(["truck", "a_R", "drive", "wheel", "quantity", "rows outside",
                         "lowest marked", "highest marked"], rows)


def summary_table(results: list) -> str:
    """Per truck, a_R and wheel end over the nominal drives (the --hours run)."""
    rows = []
    keys = sorted({(t, r.a_r) for t, lab, _, _, r in results if lab == "nominal"},
                  key=lambda x: (x[0], -x[1]))
    for truck, a_r in keys:
        drives = [r for t, lab, _, _, r in results
                  if t == truck and lab == "nominal" and r.a_r == a_r]
        hours = len(drives) * fa.DRIVE_S / 3600.0
        for i, w0 in enumerate(drives[0].wheels):
            ws = [d.wheels[i] for d in drives]
            qs = [d.extra[w0.location] for d in drives]
            e_p = [w.e_p for w in ws if math.isfinite(w.e_p)]
            oob = sum(sum(q.out_of_bounds.values()) for q in qs)
            warnings = sum(w.false_warnings for w in ws)
            avail = "/".join(bench._f(float(np.mean([q.available[k] for q in qs])), ".0f")
                             for k in QUANTITIES)
            rows.append([truck, bench._f(a_r, "g"), bench._f(hours, ".1f"), w0.name, w0.kind,
                         str(warnings), str(oob), avail,
                         bench._f(float(np.mean(e_p)) if e_p else math.nan),
                         bench._f(max(e_p) if e_p else math.nan),
                         "ok" if warnings == 0 and oob == 0 else "FAIL"])
    return bench._table(["truck", "a_R", "hours", "wheel", "kind", "false warn",
                         "outside bounds", "available P/R/T/Crr [%] (mean)", "e_P mean [%]",
                         "e_P max [%]", "0 and 0"], rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="Prints a line per drive as it finishes, then a table "
                                        "per drive and wheel end (and with --hours one per "
                                        "wheel end over the nominal drives), then the "
                                        "totals.")
    ap.add_argument("--trucks", nargs="+", choices=sorted(bench.TRUCKS),
                    default=sorted(bench.TRUCKS))
    ap.add_argument("--ar", nargs="+", type=float, default=[0.015],
                    help="radius sensitivities a_R (default 0.015, a real truck tire; the "
                         "paper's is 0.3)")
    ap.add_argument("--scenarios", nargs="+", choices=sorted(SCENARIOS),
                    default=sorted(SCENARIOS),
                    help="which scenario files per truck (default both)")
    ap.add_argument("--hours", type=float, default=0.0,
                    help="simulated hours of nominal real drives per truck (30 minutes "
                         "each, the nominal file first; default 0: the files alone)")
    ap.add_argument("--duration", type=float, help="shorten every drive to this [s]")
    ap.add_argument("-j", "--jobs", type=int, default=min(2, os.cpu_count() or 1),
                    help="drives simulated at once (processes; default 2)")
    a = ap.parse_args(argv)
    n_nominal = max(1, math.ceil(a.hours * 3600.0 / fa.DRIVE_S)) if a.hours > 0 else 1
    feats = bench.features()
    print(f"tree: free-rolling wheels {'yes' if feats['freeroll'] else 'no'}, calibration "
          f"{'yes' if feats['calibration'] else 'no'}; {n_nominal} nominal drive(s) per truck "
          f"and a_R", flush=True)
    workdir = Path(tempfile.mkdtemp(prefix="bench-realdrive-"))
    tasks = []
    for ar in a.ar:
        for t in a.trucks:
            if "events" in a.scenarios:
                tasks.append((t, "events", 0, ar, str(workdir), a.duration))
            if "nominal" in a.scenarios or a.hours > 0:
                tasks += [(t, "nominal", k, ar, str(workdir), a.duration)
                          for k in range(n_nominal)]
    results = []
    start = time.perf_counter()
    try:
        with multiprocessing.get_context("spawn").Pool(max(1, a.jobs)) as pool:
            for truck, label, k, ambient, r in pool.imap_unordered(_task, tasks):
                results.append((truck, label, k, ambient, r))
                oob = sum(sum(q.out_of_bounds.values()) for q in r.extra.values())
                e_p = [w.e_p for w in r.wheels if math.isfinite(w.e_p)]
                accuracy = f"e_P mean {np.mean(e_p):.2f} %, worst {max(e_p):.2f} %" if e_p \
                    else "no cruise after learning"
                print(f"[{len(results)}/{len(tasks)}] {truck} {label} {k} a_R={r.a_r:g} "
                      f"ambient {ambient:.0f} degC: {r.frames:,} frames, "
                      f"{sum(w.false_warnings for w in r.wheels)} false warnings, {oob} valid "
                      f"rows outside bounds, {accuracy} "
                      f"({time.perf_counter() - start:.0f} s so far)", flush=True)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    order = {(t[0], t[1], t[2], t[3]): i for i, t in enumerate(tasks)}
    results.sort(key=lambda x: order[(x[0], x[1], x[2], x[4].a_r)])
    print("monitored: " + "; ".join(sorted({r.config_kind for *_, r in results})))
    sources = sorted({q.source for *_, r in results for q in r.extra.values()})
    print("availability from: " + ", ".join(sources))
    print("physical bounds: " + "; ".join(f"{k} {v}" for k, v in PHYSICAL_BOUNDS.items()))
    print("\nPer drive and wheel end (e_P: metric (19) at cruise after learning; available: "
          "share of the estimates after learning)\n")
    shown = [x for x in results if x[2] == 0]
    print(drive_table(shown))
    if any(q.extremes for *_, r in shown for q in r.extra.values()):
        print("\nEstimates marked available outside the physical bounds\n")
        print(bounds_table(shown))
    if a.hours > 0:
        print("\nNominal real drives, per wheel end over all of them\n")
        print(summary_table(results))
    oob = sum(sum(q.out_of_bounds.values()) for *_, r in results for q in r.extra.values())
    warnings = sum(w.false_warnings for *_, r in results for w in r.wheels)
    over = [(t, lab, k, w.name) for t, lab, k, _, r in results for w in r.wheels
            if w.e_p > 1.0]
    unmeasured = Counter((t, lab, k) for t, lab, k, _, r in results for w in r.wheels
                         if not math.isfinite(w.e_p))
    print(f"\n{len(results)} drives in {time.perf_counter() - start:.0f} s: {oob} valid rows "
          f"outside physical bounds, {warnings} false warnings, {len(over)} wheel ends with "
          f"e_P above 1 %, {sum(unmeasured.values())} with no cruise after learning")
    if unmeasured:
        print("no cruise after learning (learning took the whole drive, or no steady speed "
              "after it): " + ", ".join(f"{t} {lab} {k} ({n} ends)"
                                        for (t, lab, k), n in sorted(unmeasured.items())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
