"""How long one 200 s scenario at the paper's 2e-4 s step takes, and the whole Table III.

Prints, after a warm-up (numba compilation): the plant alone, the plant plus each estimator,
and as the baseline measured in the same run the same plant kernel interpreted by CPython
(numba's ``py_func``) on a 2 s slice, extrapolated to 200 s. Then the whole
``tirevs reproduce`` (all cases, all estimators, all four sampling periods).

Targets (issue 2): one scenario <= 1 s after warm-up; the whole Table III < 60 s.
"""

from __future__ import annotations

import dataclasses
import statistics
import tempfile
import time

import numpy as np

from tirevs.estimators import ESTIMATORS, make_estimator
from tirevs.paper.reproduce import reproduce
from tirevs.sim import PAPER_SCENARIO, load_scenario, simulate, simulator


def best_of(fn, n=3):
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times), statistics.median(times)


def main() -> None:
    sc = load_scenario(PAPER_SCENARIO)
    sim = simulate(sc)  # warm-up
    params = sc.truck_params()
    for name in ESTIMATORS:
        make_estimator(name, params).run(sim.t[:10], sim.v_meas[:10], sim.omega_meas[:10],
                                         sim.torque_meas[:10])
    n = len(sim.t)
    print(f"scenario: {sc.name}, {sc.duration_s:g} s at a {sc.step_s:g} s step, "
          f"{n} samples")
    plant_best, plant_med = best_of(lambda: simulate(sc))
    print(f"  plant (RK4), compiled       : {plant_best:7.3f} s (median {plant_med:.3f})")
    for name in ESTIMATORS:
        def one(name=name):
            r = simulate(sc)
            make_estimator(name, params).run(r.t, r.v_meas, r.omega_meas, r.torque_meas)
        best, med = best_of(one)
        print(f"  plant + {name:<10}          : {best:7.3f} s (median {med:.3f})"
              f"   target <= 1 s: {'met' if best <= 1.0 else 'NOT met'}")
    # baseline: the same kernel interpreted, on 2 s, extrapolated
    short = dataclasses.replace(sc, duration_s=2.0)
    orig = simulator.quarter_car_kernel
    simulator.quarter_car_kernel = orig.py_func
    try:
        t0 = time.perf_counter()
        simulate(short)
        interp = (time.perf_counter() - t0) * sc.duration_s / short.duration_s
    finally:
        simulator.quarter_car_kernel = orig
    print(f"  baseline: plant interpreted : {interp:7.1f} s (2 s slice x {sc.duration_s / 2:g})"
          f"   compiled is {interp / plant_best:.0f}x faster")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = reproduce(tmp, figures=False)
        total = time.perf_counter() - t0
    runs = len([r for r in res["records"] if r["estimator"] != "paper"])
    print(f"whole Table III: {runs} estimator runs (6 cases x {len(ESTIMATORS)} estimators x "
          f"4 periods): {total:.1f} s   target < 60 s: {'met' if total < 60 else 'NOT met'}")
    ekf = [r["run_s"] for r in res["records"] if r["estimator"] == "ekf" and
           r["period_s"] == 2e-4]
    print(f"  EKF per 200 s run at 0.2 ms: median {np.median(ekf):.3f} s "
          f"({np.median(ekf) / n * 1e9:.0f} ns per sample)")


if __name__ == "__main__":
    main()
