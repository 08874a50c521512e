"""``tirevs reproduce``: section IV and Table III of the paper, for every estimator.

For each sampling period (the paper's 0.2 ms and CAN's 10, 20 and 100 ms) and each case of
Table III, the plant is simulated once (the case's mismatch applied to the plant only) and
every estimator runs on the same measurements with the nominal truck. Metric (19) and the
convergence times go to ``results.json`` (one record per estimator, period and case, plus the
paper's own rows as ``estimator: "paper"``), a CSV of the same, and figures like the paper's
Figs. 1-3.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from tirevs.config import CONFIG_DIR, read_yaml
from tirevs.errors import ConfigError
from tirevs.estimators import ESTIMATORS, make_estimator
from tirevs.paper.metrics import paper_errors
from tirevs.sim import PAPER_SCENARIO, PressureEvent, Scenario, load_scenario, simulate

log = logging.getLogger(__name__)

PERIODS_S = (2e-4, 0.01, 0.02, 0.1)
QUICK_PERIODS_S = (2e-4, 0.02)
TABLE3 = CONFIG_DIR / "table3.yaml"
ERROR_KEYS = ("e_T", "e_P", "e_rr", "e_R")
#: samples kept per curve for the figures
FIGURE_POINTS = 4000


@dataclass(frozen=True, slots=True)
class Case:
    """One row of Table III: what changes in the plant, and the paper's errors [%]."""

    case: int
    label: str
    plant: dict
    noise: dict
    paper: dict


def load_cases(path: str | Path = TABLE3) -> list[Case]:
    """The cases of ``configs/table3.yaml``."""
    data = read_yaml(path)
    if not isinstance(data, dict) or not isinstance(data.get("cases"), list):
        raise ConfigError(f"{path}: cases: expected a list")
    out = []
    for i, row in enumerate(data["cases"]):
        where = f"{path}: cases[{i}]"
        if not isinstance(row, dict):
            raise ConfigError(f"{where}: expected a mapping")
        unknown = set(row) - {"case", "label", "plant", "noise", "paper"}
        if unknown:
            raise ConfigError(f"{where}.{sorted(unknown)[0]}: unknown key")
        paper = row.get("paper") or {}
        if set(paper) - set(ERROR_KEYS):
            raise ConfigError(f"{where}.paper: keys must be {', '.join(ERROR_KEYS)}")
        out.append(Case(int(row["case"]), str(row.get("label", "")), dict(row.get("plant") or {}),
                        dict(row.get("noise") or {}), {k: float(v) for k, v in paper.items()}))
    return out


def case_scenario(base: Scenario, case: Case, period_s: float) -> Scenario:
    """The base scenario with the case's plant mismatch, noise and the sampling period."""
    noise = dataclasses.replace(base.noise, **case.noise) if case.noise else base.noise
    meas = dataclasses.replace(base.measurement, period_s=period_s)
    return dataclasses.replace(base, name=f"{base.name}-case{case.case}",
                               plant={**base.plant, **case.plant}, noise=noise,
                               measurement=meas)


def quick_scenario(base: Scenario) -> Scenario:
    """A short version of section IV for tests: 30 s, the 20 % drop from 20 s to 25 s."""
    return dataclasses.replace(base, name=f"{base.name}-quick", duration_s=30.0,
                               pressure_events=(PressureEvent("drop", 20.0, 25.0, 0.2),))


def _decimate(t: np.ndarray, n: int) -> np.ndarray:
    step = max(1, len(t) // n)
    return np.arange(0, len(t), step)


def run_one(scenario: Scenario, case: int, estimators: Sequence[str], t_end: float,
            keep_traces: bool) -> tuple[list[dict], dict | None]:
    """Simulate one (case, period) and run every estimator on it."""
    sim = simulate(scenario)
    truth = {"temperature": sim.temperature, "pressure": sim.pressure, "crr": sim.crr,
             "radius": sim.radius}
    records = []
    traces: dict[str, Any] | None = None
    idx = _decimate(sim.t, FIGURE_POINTS) if keep_traces else None
    if keep_traces:
        traces = {"t": sim.t[idx], "truth": {k: v[idx] for k, v in truth.items()}}
    params = scenario.truck_params()
    for name in estimators:
        est = make_estimator(name, params, t_ambient_degc=scenario.ambient_temperature_degc)
        t0 = time.perf_counter()
        res = est.run(sim.t, sim.v_meas, sim.omega_meas, sim.torque_meas)
        elapsed = time.perf_counter() - t0
        e = {"temperature": res.temperature, "pressure": res.pressure, "crr": res.crr,
             "radius": res.radius}
        errs = paper_errors(sim.t, truth, e, t_end)
        rec = {"estimator": name, "period_s": scenario.measurement.period_s, "case": case,
               **errs.as_dict(), "run_s": round(elapsed, 4)}
        if hasattr(est, "mass_ratio"):  # ekf-mass: the load it learnt, at the end
            rec["mass_ratio"] = est.mass_ratio
            rec["mass_ratio_sd"] = est.mass_ratio_sd()
        records.append(rec)
        if traces is not None:
            traces[name] = {k: v[idx] for k, v in e.items()}
    return records, traces


def _task(args: tuple) -> tuple[list[dict], dict | None]:
    return run_one(*args)


def paper_records(cases: Iterable[Case]) -> list[dict]:
    """The paper's own Table III as records (estimator ``paper``, 0.2 ms)."""
    return [{"estimator": "paper", "period_s": 2e-4, "case": c.case, **c.paper,
             "tc_T": None, "tc_P": None} for c in cases if c.paper]


def format_table(records: list[dict], period_s: float, cases: Sequence[Case]) -> str:
    """The paper's Table III beside each estimator's, for one sampling period (``ekf-mass``'s
    rows end with the load ratio m it learnt, against the configured truck's mass)."""
    head = f"{'case':>4}  {'estimator':<10} {'e_T %':>9} {'e_P %':>9} {'e_rr %':>9} " \
           f"{'e_R %':>9} {'tc_T s':>8} {'tc_P s':>8}"
    lines = [f"Table III at a {period_s * 1e3:g} ms sampling period (metric (19), %)", head,
             "-" * len(head)]

    def fmt(x: Any, spec: str, width: int) -> str:
        if x is None:
            return f"{'never':>{width}}"
        if isinstance(x, float) and not np.isfinite(x):
            return f"{'nan':>{width}}"
        return f"{x:>{width}{spec}}"

    for c in cases:
        rows = [r for r in records if r["case"] == c.case and
                (r["estimator"] == "paper" or abs(r["period_s"] - period_s) < 1e-12)]
        rows.sort(key=lambda r: (r["estimator"] != "paper",))
        for r in rows:
            paper = r["estimator"] == "paper"
            tc_t = "" if paper else fmt(r["tc_T"], ".2f", 8)
            tc_p = "" if paper else fmt(r["tc_P"], ".3f", 8)
            load = f"  m {r['mass_ratio']:.4f} +- {r['mass_ratio_sd']:.4f}" \
                if "mass_ratio" in r else ""
            lines.append(f"{c.case:>4}  {r['estimator']:<10} {fmt(r['e_T'], '.3f', 9)} "
                         f"{fmt(r['e_P'], '.3f', 9)} {fmt(r['e_rr'], '.3f', 9)} "
                         f"{fmt(r['e_R'], '.4f', 9)} {tc_t:>8} {tc_p:>8}{load}")
        lines.append("")
    return "\n".join(lines)


def write_figures(out_dir: Path, traces: dict, title: str) -> list[Path]:
    """Figures like the paper's: Fig. 1 radius and pressure, Fig. 2 C_rr and temperature;
    the literal observer, which diverges, in a figure of its own."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        log.warning("matplotlib is not installed: no figures (pip install 'tirevs[plot]')")
        return []
    t = traces["t"]
    truth = traces["truth"]
    names = [k for k in traces if k not in ("t", "truth")]
    bounded = [n for n in names if n != "literal"]
    written = []
    panels = {
        "fig1_radius_pressure.png": [("radius", "effective radius R (m)", 1.0),
                                     ("pressure", "inflation pressure P (bar)", 1.0)],
        "fig2_crr_temperature.png": [("crr", "rolling resistance coefficient C_rr (-)", 1.0),
                                     ("temperature", "tire temperature T (degC)", 1.0)],
    }
    for fname, spec in panels.items():
        fig, axes = plt.subplots(len(spec), 1, figsize=(8, 6), sharex=True)
        for ax, (key, label, _) in zip(axes, spec):
            ax.plot(t, truth[key], "k-", lw=2, label="truth")
            for n in bounded:
                ax.plot(t, traces[n][key], lw=0.8, label=n)
            ax.set_ylabel(label)
            ax.grid(True, alpha=0.3)
            lo, hi = np.nanmin(truth[key]), np.nanmax(truth[key])
            pad = 0.5 * (hi - lo) + 0.05 * abs(hi)
            ax.set_ylim(lo - pad, hi + pad)
        axes[0].legend(loc="best", fontsize=8)
        axes[-1].set_xlabel("time (s)")
        fig.suptitle(title)
        fig.tight_layout()
        path = out_dir / fname
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    if "literal" in names:
        fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
        for ax, key in zip(axes.ravel(), ("radius", "pressure", "crr", "temperature")):
            ax.plot(t, truth[key], "k-", lw=2, label="truth")
            ax.plot(t, traces["literal"][key], "r-", lw=0.8, label="literal (18)")
            ax.set_title(key)
            ax.grid(True, alpha=0.3)
        axes[0, 0].legend(fontsize=8)
        fig.suptitle("Eq. (18) as printed, Table III gains: " + title)
        fig.tight_layout()
        path = out_dir / "fig3_literal_observer.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def reproduce(out_dir: str | Path, *, quick: bool = False,
              estimators: Sequence[str] | None = None, periods: Sequence[float] | None = None,
              case_ids: Sequence[int] | None = None, scenario_path: str | Path | None = None,
              jobs: int | None = None, figures: bool = True,
              progress: Callable[[str], None] | None = None) -> dict:
    """Run the reproduction and write ``results.json``, ``results.csv``, ``table.txt`` and
    figures into ``out_dir``. Returns ``{"records", "tables", "files", "elapsed_s"}``."""
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    estimators = list(estimators or ESTIMATORS)
    for name in estimators:
        if name not in ESTIMATORS:
            raise ConfigError(f"unknown estimator {name!r} (known: {', '.join(ESTIMATORS)})")
    periods = list(periods or (QUICK_PERIODS_S if quick else PERIODS_S))
    cases = load_cases()
    if case_ids is not None:
        known = {c.case for c in cases}
        bad = [c for c in case_ids if c not in known]
        if bad:
            raise ConfigError(f"unknown case {bad[0]} (known: {sorted(known)})")
        cases = [c for c in cases if c.case in case_ids]
    base = load_scenario(scenario_path or PAPER_SCENARIO)
    if quick:
        base = quick_scenario(base)
    t_end = base.duration_s
    tasks = []
    for period in periods:
        for c in cases:
            keep = figures and c.case == cases[0].case and period == periods[0]
            tasks.append((case_scenario(base, c, period), c.case, estimators, t_end, keep))
    jobs = jobs or min(len(tasks), os.cpu_count() or 1)
    records: list[dict] = []
    traces = None
    say = progress or (lambda s: None)
    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            for i, (recs, tr) in enumerate(pool.map(_task, tasks)):
                records.extend(recs)
                traces = tr or traces
                say(f"[{i + 1}/{len(tasks)}] case {tasks[i][1]} at "
                    f"{tasks[i][0].measurement.period_s * 1e3:g} ms")
    else:
        for i, task in enumerate(tasks):
            recs, tr = _task(task)
            records.extend(recs)
            traces = tr or traces
            say(f"[{i + 1}/{len(tasks)}] case {task[1]} at {task[0].measurement.period_s * 1e3:g} ms")
    records = paper_records(cases) + records
    tables = [format_table(records, p, cases) for p in periods]
    files = []
    (out / "results.json").write_text(json.dumps(records, indent=1) + "\n")
    files.append(out / "results.json")
    with open(out / "results.csv", "w", newline="") as fh:
        keys = ["estimator", "period_s", "case", *ERROR_KEYS, "tc_T", "tc_P"]
        w = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        w.writerows(records)
    files.append(out / "results.csv")
    (out / "table.txt").write_text("\n".join(tables) + "\n")
    files.append(out / "table.txt")
    if figures and traces is not None:
        title = f"{base.name}, case {cases[0].case}, {periods[0] * 1e3:g} ms sampling"
        files.extend(write_figures(out, traces, title))
    return {"records": records, "tables": tables, "files": files,
            "elapsed_s": time.perf_counter() - t_start}
