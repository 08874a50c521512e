"""False warnings over long simulated driving: no tire events, only the reference errors.

Hours of driving (``--hours`` per truck, default 10) of the 4x2 tractor and the 5-axle
tractor-trailer of configs/trucks/ (CCVS1 +2.5 % from the drive axle, +-1 % radius spread,
the same tires throughout), cut into 30-minute drives, each an ignition cycle (a fresh
engine: it learns again) with its own seeded speed table (cruise at 30-90 km/h, ramps at what
the truck can do), ambient temperature (-10 to 35 degC, tires starting at ambient), GNSS
tunnels and noise. Each drive is simulated and replayed as in benchmarks/bench_itpms.py.
Prints per wheel end: the warnings raised (must be 0), the availability (share of estimates
valid, after learning), the learning time and the cruise pressure error, metric (19).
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
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import bench_itpms as bench  # noqa: E402

from tirevs.sim import load_scenario  # noqa: E402
from tirevs.sim.scenario import InitialState, SpeedProfile  # noqa: E402

DRIVE_S = 1800.0
#: accelerations [m/s^2] each truck reaches on its one gear (its scenarios' ramps)
ACCEL = {"tractor-4x2": 0.1, "tractor-trailer": 0.07}
V_RANGE_MPS = (8.33, 25.0)     #: 30-90 km/h
CRUISE_S = (60.0, 300.0)       #: how long each cruise lasts
AMBIENT_DEGC = (-10.0, 35.0)


def speed_table(rng: np.random.Generator, accel_mps2: float) -> tuple[tuple[float, float], ...]:
    """Cruise at random speeds joined by ramps at ``accel_mps2``, from t = 0 to DRIVE_S."""
    v = float(rng.uniform(*V_RANGE_MPS))
    t = 0.0
    pts = [(0.0, v)]
    while t < DRIVE_S:
        t = min(t + float(rng.uniform(*CRUISE_S)), DRIVE_S)
        pts.append((t, v))
        if t >= DRIVE_S:
            break
        v_next = float(rng.uniform(*V_RANGE_MPS))
        ramp_s = abs(v_next - v) / accel_mps2
        if t + ramp_s > DRIVE_S:  # the drive ends on the ramp
            v_next = v + (v_next - v) * (DRIVE_S - t) / ramp_s
            ramp_s = DRIVE_S - t
        t += ramp_s
        v = v_next
        pts.append((t, v))
    return tuple((round(a, 3), round(b, 3)) for a, b in pts)


def drive_scenario(truck: str, k: int):
    """Drive ``k`` of ``truck``: the nominal itpms scenario with its own table and weather."""
    return seeded_drive(load_scenario(bench.SCENARIOS / f"itpms-{truck}-nominal.yaml"),
                        truck, k)


def seeded_drive(base, truck: str, k: int):
    """``base`` (a Scenario) as drive ``k`` of ``truck``: its own speed table, ambient
    temperature, GNSS tunnel and noise seed, all from ``k``."""
    rng = np.random.default_rng([k, len(truck)])
    pts = speed_table(rng, ACCEL[truck])
    ambient = round(float(rng.uniform(*AMBIENT_DEGC)), 1)
    t_tunnel = float(rng.uniform(100.0, DRIVE_S - 200.0))
    return base.with_changes(
        name=f"false-alarms-{truck}-{k}", duration_s=DRIVE_S,
        speed=SpeedProfile(kind="table", points=pts),
        initial=InitialState(v_mps=pts[0][1], temperature_degc=ambient),
        ambient_temperature_degc=ambient,
        noise=dataclasses.replace(base.noise, seed=1000 + k),
        gnss_outages=((round(t_tunnel, 1), round(t_tunnel + float(rng.uniform(20, 90)), 1)),))


def _task(args: tuple) -> tuple[str, int, float, float, bench.DriveResult]:
    truck, k, a_r, workdir = args
    sc = drive_scenario(truck, k)
    r = bench.run_drive(truck, "nominal", a_r, Path(workdir), scenario=sc)
    return truck, k, a_r, sc.ambient_temperature_degc, r


def summary_table(results: list) -> str:
    """Per truck, a_R and wheel end, over all its drives."""
    rows = []
    keys = sorted({(t, a) for t, _, a, _, _ in results}, key=lambda x: (x[0], -x[1]))
    for truck, a_r in keys:
        drives = [r for t, _, a, _, r in results if t == truck and a == a_r]
        hours = len(drives) * DRIVE_S / 3600.0
        for i, w0 in enumerate(drives[0].wheels):
            ws = [d.wheels[i] for d in drives]
            warnings = sum(w.false_warnings for w in ws)
            learned = [w.learned_s for w in ws if math.isfinite(w.learned_s)]
            e_p = [w.e_p for w in ws if math.isfinite(w.e_p)]
            rows.append([truck, bench._f(a_r, "g"), bench._f(hours, ".1f"), w0.name, w0.kind,
                         str(warnings), bench._f(float(np.mean([w.available for w in ws])), ".1f"),
                         bench._f(float(np.median(learned)) if learned else math.nan, ".0f"),
                         f"{len(learned)}/{len(ws)}",
                         bench._f(float(np.mean(e_p)) if e_p else math.nan),
                         bench._f(max(e_p) if e_p else math.nan),
                         "ok" if warnings == 0 else "FAIL"])
    return bench._table(["truck", "a_R", "hours", "wheel", "kind", "warnings", "valid [%]",
                         "learned [s] (median)", "learned", "e_P mean [%]", "e_P max [%]",
                         "0 warnings"], rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="Prints a line per drive as it finishes, then the table "
                                        "per wheel end.")
    ap.add_argument("--hours", type=float, default=10.0,
                    help="simulated hours per truck (30-minute drives; default 10)")
    ap.add_argument("--trucks", nargs="+", choices=sorted(bench.TRUCKS),
                    default=sorted(bench.TRUCKS))
    ap.add_argument("--ar", nargs="+", type=float, default=[0.015],
                    help="radius sensitivities a_R (default 0.015, a real truck tire)")
    ap.add_argument("-j", "--jobs", type=int, default=min(2, os.cpu_count() or 1),
                    help="drives simulated at once (processes; default 2)")
    a = ap.parse_args(argv)
    n = max(1, math.ceil(a.hours * 3600.0 / DRIVE_S))
    feats = bench.features()
    print(f"tree: free-rolling wheels {'yes' if feats['freeroll'] else 'no'}, calibration "
          f"{'yes' if feats['calibration'] else 'no'}; {n} drives of {DRIVE_S / 60:.0f} min "
          f"per truck and a_R", flush=True)
    workdir = Path(tempfile.mkdtemp(prefix="bench-false-alarms-"))
    tasks = [(t, k, ar, str(workdir)) for ar in a.ar for t in a.trucks for k in range(n)]
    results = []
    start = time.perf_counter()
    try:
        with multiprocessing.get_context("spawn").Pool(max(1, a.jobs)) as pool:
            for truck, k, a_r, ambient, r in pool.imap_unordered(_task, tasks):
                results.append((truck, k, a_r, ambient, r))
                raised = sum(w.false_warnings for w in r.wheels)
                print(f"[{len(results)}/{len(tasks)}] {truck} drive {k} a_R={a_r:g} "
                      f"ambient {ambient:.0f} degC: {raised} warnings raised "
                      f"({time.perf_counter() - start:.0f} s so far)", flush=True)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    kinds = sorted({r.config_kind for *_, r in results})
    print("monitored: " + "; ".join(kinds))
    print("\nWarnings raised without any tire event, CCVS1 the speed reference (+2.5 %), "
          "+-1 % radius spread\n")
    print(summary_table(results))
    total = sum(w.false_warnings for *_, r in results for w in r.wheels)
    print(f"\n{total} warnings raised in {len(results)} drives; {time.perf_counter() - start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
