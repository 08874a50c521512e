"""Issue 11's done-when table: every wheel end of a real truck on simulated drives.

Drives (configs/scenarios/itpms-<truck>-<case>.yaml, 30 minutes each) of the 4x2 tractor
and the 5-axle tractor-trailer (configs/trucks/), with CCVS1 as the only speed reference
(+2.5 % scale error, computed from the drive axle) and a +-1 % tire radius spread, simulated
by ``tirevs simulate``'s code and replayed by ``tirevs replay``'s (the Engine as the daemon
runs it), for a_R = 0.3 (the paper) and a_R = 0.015 (a real truck tire). Per wheel end:

* learning: when the estimate first turned valid after the learning phase;
* cruise accuracy after learning (steady speed: the scenario's flat speed-table segments,
  30 s after they begin): pressure error by metric (19), radius and temperature errors;
* 20 % losses on single wheel ends (steer, drive, trailer; a step at 900 s and a slow leak
  from 600 s to 1500 s): the first warning against the instant the true loss passed 20 %,
  pass when before it or within 60 s after;
* false warnings: raised on wheel ends without an event (or on the event's before it began);
* with VDS as the absolute reference, every tire losing 20 % together (diffusion).

The service configuration is configs/<truck>-sim.yaml when the tree has it (every wheel end),
else one written here for the driven wheel ends alone (what a tree without free-rolling wheels
can monitor); the tables say which. Run with ``--help`` for the options.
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
import pandas as pd
import yaml

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tirevs.config import ServiceConfig, WheelConfig, load_service_config  # noqa: E402
from tirevs.logs.candump import DEFAULT_EPOCH_S  # noqa: E402
from tirevs.paper.metrics import relative_error  # noqa: E402
from tirevs.replay.session import ReplayJob, ReplayOptions, replay_log  # noqa: E402
from tirevs.sim import load_scenario  # noqa: E402
from tirevs.sim.run import run_simulation  # noqa: E402
from tirevs.sim.vehicle import VehicleLayout, load_vehicle  # noqa: E402

CONFIGS = ROOT / "configs"
SCENARIOS = CONFIGS / "scenarios"
DBC = ROOT / "dbc"
TRUCKS = {"tractor-4x2": "tractor-4x2.yaml", "tractor-trailer": "tractor-trailer-5axle.yaml"}
#: r-freeroll's service configurations of the simulated trucks (every wheel end)
SIM_CONFIGS = {"tractor-4x2": "tractor-4x2-sim.yaml", "tractor-trailer": "tractor-trailer-sim.yaml"}
A_R = (0.3, 0.015)
CCVS1 = "CCVS1.vehicle_speed_mps"
VDS = "VDS.gnss_speed_mps"
LOSS = 0.20        #: the loss that must be warned (UN R141: 20 % below the reference)
LATE_S = 60.0      #: a warning up to this long after the true loss passed LOSS passes
#: the true loss counts as at LOSS from LOSS - this (a 20 % step is 20 % to the truth CSV's
#: 9 digits, either side)
LOSS_TOLERANCE = 1e-3
CRUISE_SETTLE_S = 30.0  #: a flat speed segment counts as cruise from this long after it began
WARN_CODES = (3, 4)     #: SPN 2587 under and extreme under pressure
#: the wheel-speed slots of HRW and EBC2 by (axle, side) of the tractor (vehicle_encoders)
_HRW_REAR = {"left": "HRW.rear_left_mps", "right": "HRW.rear_right_mps"}
_EBC2 = {1: "EBC2.rear", 2: "EBC2.rear2"}


# ------------------------------------------------------------------ configurations
def _has_field(cls: type, name: str) -> bool:
    return name in {f.name for f in dataclasses.fields(cls)}


def features() -> dict[str, bool]:
    """What this tree supports: free-rolling wheels, calibration."""
    return {"freeroll": _has_field(WheelConfig, "truck_overrides"),
            "calibration": _has_field(ServiceConfig, "calibration")}


def _end_params(layout: VehicleLayout, end: int, a_r: float) -> dict:
    """Model parameters of a driven wheel end for the quarter-car estimator: its axle's
    radius and pressure, the inertia of its tires; the vehicle's mass, drag and weight shared
    by the driven ends (``normal_force_n`` null: M g, so that the rolling resistance of the
    free-rolling axles, which the driven ends' model must carry, is in it)."""
    e = layout.ends[end]
    tires = [layout.tires[i] for i in e.tires]
    n_driven = sum(x.driven for x in layout.ends)
    spec = layout.spec
    axle = spec.axles[e.axle]
    return {"loaded_radius_m": axle.loaded_radius_m or layout.params.loaded_radius_m,
            "nominal_pressure_bar": axle.nominal_pressure_kpa / 100.0,
            "normal_force_n": None, "wheel_inertia_kgm2": sum(t.inertia_kgm2 for t in tires),
            "quarter_car_mass_kg": layout.mass_kg / n_driven,
            "frontal_area_m2": spec.frontal_area_m2 / n_driven,
            "drag_coefficient": spec.drag_coefficient,
            "radius_pressure_pct_per_pct": a_r}


def _drive_wheels(layout: VehicleLayout) -> list[tuple[int, str]]:
    """(wheel end, speed signal) of the driven wheel ends the tractor's messages carry."""
    out = []
    first = layout.first_driven_axle()
    for k, e in enumerate(layout.ends):
        if not e.driven:
            continue
        if e.axle == first:
            out.append((k, _HRW_REAR[e.side]))
        elif e.axle in _EBC2:
            out.append((k, f"{_EBC2[e.axle]}_{e.side}_mps"))
    return out


def _own_config(truck: str, layout: VehicleLayout, a_r: float, ambient_degc: float,
                folder: Path) -> dict:
    """A service configuration of the driven wheel ends alone (no free-rolling wheels in
    this tree): one model file for them, the first driven end's parameters."""
    wheels = _drive_wheels(layout)
    model = {**layout.params.to_dict(), **_end_params(layout, wheels[0][0], a_r)}
    (folder / f"{truck}-model.yaml").write_text(yaml.safe_dump(model))
    t = layout.spec.torque
    return {
        "truck": f"{truck}-model.yaml",
        "torque": {"engine_reference_torque_nm": t.engine_reference_torque_nm,
                   "axle_ratio": t.axle_ratio, "driveline_efficiency": t.driveline_efficiency,
                   "driven_wheels": sum(e.driven for e in layout.ends)},
        "wheels": [{"name": f"axle{layout.ends[k].axle}-{layout.ends[k].side}",
                    "location": layout.tires[layout.ends[k].tires[0]].location,
                    "speed_signal": signal, "brake_radius_m": layout.ends[k].brake_radius_m,
                    "driven": True,
                    "reference_pressure_kpa": 100.0 * layout.tires[layout.ends[k].tires[0]].nominal_bar}
                   for k, signal in wheels],
        "estimator": {"name": "ekf", "ambient_temperature_degc": ambient_degc},
        "output": {"source_address": 0x33, "estimate_rate_hz": 10.0, "tire_period_s": 10.0},
        "warning": {"min_duration_s": 5.0},
        # the trailer gateway sends EBC2 too, from its own address
        "input_sources": {"EBC2": 0x0B},
    }


def _sim_config(truck: str, a_r: float) -> dict | None:
    """The tree's configs/<truck>-sim.yaml with its paths made absolute and a_R set on every
    wheel, or None if the tree has none."""
    path = CONFIGS / SIM_CONFIGS[truck]
    if not path.is_file():
        return None
    data = yaml.safe_load(path.read_text())
    base = path.parent
    data["dbc"] = {k: [str((base / p).resolve()) for p in v] for k, v in
                   {"context": ["../dbc/tirevs-context.dbc"], **data["dbc"]}.items()}
    data["truck"] = str((base / data.get("truck", "paper-truck.yaml")).resolve())
    for w in data["wheels"]:
        w.setdefault("truck_overrides", {})["radius_pressure_pct_per_pct"] = a_r
    return data


def service_config(truck: str, layout: VehicleLayout, a_r: float, reference: str,
                   folder: Path, absolute: str = "", ambient_degc: float = 20.0,
                   changes: dict | None = None) -> tuple[ServiceConfig, str]:
    """The configuration a drive is replayed with, and which kind it is (``every wheel end``
    from configs/, ``driven ends`` written here). ``reference`` is the speed reference,
    ``absolute`` the calibration's absolute reference (needs calibration in the tree);
    ``changes`` are merged into its sections (``calibration`` only if the tree has it)."""
    data = _sim_config(truck, a_r)
    kind = "every wheel end (configs/%s)" % SIM_CONFIGS[truck]
    if data is None:
        data = _own_config(truck, layout, a_r, ambient_degc, folder)
        kind = "driven wheel ends"
    data["dbc"] = {"inputs": [str(DBC / "tirevs-inputs.dbc")],
                   "outputs": [str(DBC / "tirevs-outputs.dbc")],
                   "context": [str(DBC / "tirevs-context.dbc")]}
    data["speed_reference"] = reference
    # the estimators' ambient is the drive's (a truck measures it: AMB, SPN 171)
    data.setdefault("estimator", {})["ambient_temperature_degc"] = ambient_degc
    data.pop("bus", None)
    if features()["calibration"]:
        cal = data.setdefault("calibration", {})
        cal["enabled"] = True
        if absolute:
            cal["absolute_reference"] = absolute
        elif cal.get("absolute_reference") == reference:
            cal.pop("absolute_reference")
    elif absolute:
        kind += f", no calibration in this tree: {absolute} used as the speed reference"
        data["speed_reference"] = absolute
    for section, values in (changes or {}).items():
        if section != "calibration" or features()["calibration"]:
            data.setdefault(section, {}).update(values)
    path = folder / f"{truck}.yaml"
    path.write_text(yaml.safe_dump(data))
    return load_service_config(path), kind


# ------------------------------------------------------------------ one drive
@dataclasses.dataclass
class WheelResult:
    """One monitored wheel end of one drive."""

    name: str
    location: int
    kind: str               #: steer, drive, trailer (+ dual)
    event: str              #: "" or the event on it ("step", "leak")
    learned_s: float        #: first valid estimate after the learning phase (nan: never)
    e_p: float              #: metric (19), pressure, cruise after learning [%]
    e_r: float              #: radius [%]
    e_t: float              #: temperature [%]
    available: float        #: share of the estimates with a pressure after learning [%]
    true_loss_s: float      #: when the true loss of the wheel end passed LOSS (nan: never)
    warned_s: float         #: first warning at or after the event began (nan: none)
    false_warnings: int     #: warnings raised without an event on this wheel (before it)


@dataclasses.dataclass
class DriveResult:
    truck: str
    case: str
    a_r: float
    config_kind: str
    wheels: list[WheelResult]
    sim_s: float
    replay_s: float
    frames: int
    #: what run_drive's ``inspect`` returned (None: no inspect)
    extra: object = None


#: per-quantity availability columns of the estimates CSV (a tree without them: ``valid``)
AVAILABLE = {"pressure_kpa": "pressure_available", "temperature_degc": "temperature_available",
             "radius_m": "radius_available"}


def _read(csv: Path, truth: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    header = pd.read_csv(csv, nrows=0).columns
    est = pd.read_csv(csv, usecols=["timestamp", "tire_location", "valid", "reason",
                                    "pressure_kpa", "temperature_degc", "radius_m",
                                    "warning_code",
                                    *(c for c in AVAILABLE.values() if c in header)])
    tr = pd.read_csv(truth, usecols=["timestamp", "tire_location", "temperature_degc",
                                     "pressure_kpa", "wheel_radius_m"])
    est["t"] = est["timestamp"] - DEFAULT_EPOCH_S
    tr["t"] = tr["timestamp"] - DEFAULT_EPOCH_S
    return est, tr


def _end_truth(tr: pd.DataFrame, layout: VehicleLayout, end: int, t0_degc: float) -> dict:
    """The wheel end's truth on the truth CSV's times: mean pressure and temperature of its
    tires, its rolling radius, and its air loss against the cold pressures (ideal gas, (6))."""
    tires = [layout.tires[i] for i in layout.ends[end].tires]
    rows = [tr[tr["tire_location"] == t.location].sort_values("t") for t in tires]
    t = rows[0]["t"].to_numpy()
    p = np.mean([r["pressure_kpa"].to_numpy() for r in rows], axis=0)
    temp = np.mean([r["temperature_degc"].to_numpy() for r in rows], axis=0)
    cold = np.mean([100.0 * x.cold_bar * (r["temperature_degc"].to_numpy() + 273.15)
                    / (t0_degc + 273.15) for x, r in zip(tires, rows)], axis=0)
    return {"t": t, "pressure": p, "temperature": temp,
            "radius": rows[0]["wheel_radius_m"].to_numpy(), "loss": 1.0 - p / cold}


def cruise_mask(t: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Samples on a flat segment of the speed table, CRUISE_SETTLE_S after it began."""
    m = np.zeros(t.shape, dtype=bool)
    for (t0, v0), (t1, v1) in zip(points[:-1], points[1:]):
        if v0 == v1:
            m |= (t >= t0 + CRUISE_SETTLE_S) & (t <= t1)
    return m


def learned_at(w: pd.DataFrame) -> float:
    """The first valid estimate after the last one that was not valid while learning
    (``calibrating``) or waiting for its first inputs; nan if never valid."""
    learning = w["reason"].isin(["calibrating", "waiting for inputs"]).to_numpy()
    valid = w["valid"].to_numpy() == 1
    start = int(np.flatnonzero(learning)[-1]) + 1 if learning.any() else 0
    after = np.flatnonzero(valid[start:])
    return float(w["t"].to_numpy()[start + after[0]]) if after.size else math.nan


def _rises(codes: np.ndarray) -> np.ndarray:
    """Indices where the warning turns on (SPN 2587 under or extreme)."""
    on = np.isin(codes, WARN_CODES)
    return np.flatnonzero(on & ~np.concatenate(([False], on[:-1])))


def _event_of(scenario, layout: VehicleLayout, end: int) -> tuple[str, float]:
    """The event on a wheel end (kind, start) or ("", inf)."""
    locs = {layout.tires[i].location for i in layout.ends[end].tires}
    for te in scenario.tire_events:
        if not te.tires or locs & set(te.tires):
            return te.kind, te.start_s
    return "", math.inf


def _end_kind(layout: VehicleLayout, end: int) -> str:
    e = layout.ends[end]
    kind = layout.spec.axles[e.axle].kind
    return f"{kind}{' dual' if e.dual else ''}"


def evaluate(est: pd.DataFrame, tr: pd.DataFrame, config: ServiceConfig, layout: VehicleLayout,
             scenario) -> list[WheelResult]:
    """Per monitored wheel end: learning, cruise errors, detection, false warnings."""
    points = np.asarray(scenario.speed.points, dtype=float)
    by_loc = {layout.tires[i].location: k for k, e in enumerate(layout.ends) for i in e.tires}
    out = []
    for wc in config.wheels:
        end = by_loc[wc.location]
        w = est[est["tire_location"] == wc.location].sort_values("t")
        truth = _end_truth(tr, layout, end, scenario.initial.temperature_degc)
        t = w["t"].to_numpy()
        # as-of join: each estimate with the last truth row at or before it
        k = np.clip(np.searchsorted(truth["t"], t, side="right") - 1, 0, len(truth["t"]) - 1)
        learned = learned_at(w)
        after = t >= learned if math.isfinite(learned) else np.zeros(t.shape, dtype=bool)
        valid = w["valid"].to_numpy() == 1
        published = w[AVAILABLE["pressure_kpa"]].to_numpy() == 1 \
            if AVAILABLE["pressure_kpa"] in w else valid
        kind, start = _event_of(scenario, layout, end)
        # cruise errors before any loss on this wheel (a loss changes what is measured)
        m = after & valid & cruise_mask(t, points) & (t < start)

        def err(col: str, key: str) -> float:
            # over the rows where the quantity is published (a quantity the plausibility
            # checks withhold is not an error of the estimate: its share is reported apart)
            mq = m & (w[AVAILABLE[col]].to_numpy() == 1) if AVAILABLE[col] in w else m
            if not mq.any():
                return math.nan
            return float(100.0 * relative_error(truth[key][k[mq]],
                                                w[col].to_numpy()[mq]).mean())

        codes = w["warning_code"].to_numpy()
        rises = t[_rises(codes)]
        passed = np.flatnonzero(truth["loss"] >= LOSS - LOSS_TOLERANCE)
        out.append(WheelResult(
            wc.name, wc.location, _end_kind(layout, end), kind, learned,
            err("pressure_kpa", "pressure"), err("radius_m", "radius"),
            err("temperature_degc", "temperature"),
            float(100.0 * published[after].mean()) if after.any() else 0.0,
            float(truth["t"][passed[0]]) if passed.size else math.nan,
            float(rises[rises >= start][0]) if (rises >= start).any() else math.nan,
            int((rises < start).sum())))
    return out


def run_drive(truck: str, case: str, a_r: float, workdir: Path, reference: str = CCVS1,
              absolute: str = "", scenario_path: Path | None = None,
              changes: dict | None = None, config_changes: dict | None = None,
              keep: bool = False, scenario=None, inspect=None) -> DriveResult:
    """Simulate one drive and replay it: ``scenario`` (a Scenario), else the file
    ``scenario_path``, else configs/scenarios/itpms-<truck>-<case>.yaml; ``changes`` go to
    the scenario (e.g. a shorter ``duration_s``), ``config_changes`` to the service
    configuration's sections. ``inspect(estimates_csv, truth_csv, config, layout,
    scenario)``, if given, looks at the files before they are removed; what it returns is
    the result's ``extra``."""
    sc = scenario or load_scenario(scenario_path or SCENARIOS / f"itpms-{truck}-{case}.yaml")
    sc = sc.with_changes(plant={**sc.plant, "radius_pressure_pct_per_pct": a_r},
                         **(changes or {}))
    layout = load_vehicle(sc.vehicle).layout(sc.plant)
    folder = Path(tempfile.mkdtemp(prefix=f"{truck}-{case}-", dir=workdir))
    try:
        sim_cfg = load_service_config(CONFIGS / "paper-truck-virtual.yaml")
        t0 = time.perf_counter()
        sim = run_simulation(sim_cfg, sc, log_path=folder / "drive.log",
                             truth_path=folder / "truth.csv", background=True)
        t1 = time.perf_counter()
        config, kind = service_config(truck, layout, a_r, reference, folder, absolute,
                                      sc.ambient_temperature_degc, config_changes)
        job = ReplayJob(folder / "drive.log", folder / "drive.estimates.csv",
                        folder / "drive.tirevs.log")
        replay_log(config, job, ReplayOptions())
        t2 = time.perf_counter()
        est, tr = _read(job.csv_path, folder / "truth.csv")
        wheels = evaluate(est, tr, config, layout, sc)
        extra = inspect(job.csv_path, folder / "truth.csv", config, layout, sc) \
            if inspect is not None else None
    finally:
        if not keep:
            shutil.rmtree(folder, ignore_errors=True)
    return DriveResult(truck, case, a_r, kind, wheels, t1 - t0, t2 - t1, sim.frames, extra)


# ------------------------------------------------------------------ tables
def _f(x: float, spec: str = ".2f") -> str:
    return format(x, spec) if isinstance(x, (int, float)) and math.isfinite(x) else "-"


def _table(head: list[str], rows: list[list[str]]) -> str:
    width = [max(len(str(r[i])) for r in [head] + rows) for i in range(len(head))]
    line = lambda r: "  ".join(str(c).rjust(w) if k else str(c).ljust(w)  # noqa: E731
                               for k, (c, w) in enumerate(zip(r, width)))
    return "\n".join([line(head), "  ".join("-" * w for w in width)] + [line(r) for r in rows])


def accuracy_table(drives: list[DriveResult]) -> str:
    """Learning and cruise accuracy per wheel end (the nominal drives)."""
    rows = []
    for d in drives:
        for w in d.wheels:
            rows.append([d.truck, _f(d.a_r, "g"), w.name, f"0x{w.location:02X}", w.kind,
                         _f(w.learned_s, ".0f"), _f(w.e_p), _f(w.e_r, ".3f"), _f(w.e_t),
                         _f(w.available, ".1f"), str(w.false_warnings),
                         "ok" if w.e_p <= 1.0 else "FAIL"])
    return _table(["truck", "a_R", "wheel", "loc", "kind", "learned [s]", "e_P [%]",
                   "e_R [%]", "e_T [%]", "P published [%]", "false warn", "e_P <= 1 %"], rows)


def detection_table(drives: list[DriveResult]) -> str:
    """Per loss: when the true loss passed 20 % and when the warning came."""
    rows = []
    for d in drives:
        hit = [w for w in d.wheels if w.event]
        others = sum(w.false_warnings for w in d.wheels)
        for w in hit:
            delay = w.warned_s - w.true_loss_s
            ok = math.isfinite(w.warned_s) and (not math.isfinite(w.true_loss_s)
                                                or delay <= LATE_S)
            rows.append([d.truck, _f(d.a_r, "g"), d.case, w.name, w.kind,
                         _f(w.true_loss_s, ".0f"), _f(w.warned_s, ".0f"), _f(delay, "+.0f"),
                         "pass" if ok else "FAIL", str(others)])
        if not hit:
            rows.append([d.truck, _f(d.a_r, "g"), d.case, "(no wheel monitored has it)", "",
                         "", "", "", "-", str(others)])
    return _table(["truck", "a_R", "case", "wheel", "kind", "loss 20 % at [s]",
                   "warned at [s]", "delay [s]", "<= 60 s", "false warn"], rows)


def diffusion_table(drives: list[DriveResult]) -> str:
    """Every tire losing together: each wheel end's warning against its true 20 %."""
    rows = []
    for d in drives:
        warned = [w for w in d.wheels if math.isfinite(w.warned_s)]
        late = [w.warned_s - w.true_loss_s for w in warned]
        ok = len(warned) == len(d.wheels) and all(x <= LATE_S for x in late)
        rows.append([d.truck, _f(d.a_r, "g"), d.case, f"{len(warned)}/{len(d.wheels)}",
                     _f(min((w.true_loss_s for w in d.wheels), default=math.nan), ".0f"),
                     _f(min((w.warned_s for w in warned), default=math.nan), ".0f"),
                     _f(max(late, default=math.nan), "+.0f"), "pass" if ok else "FAIL",
                     str(sum(w.false_warnings for w in d.wheels))])
    return _table(["truck", "a_R", "case", "warned", "loss 20 % at [s]", "first warning [s]",
                   "latest delay [s]", "<= 60 s", "early warn"], rows)


# ------------------------------------------------------------------ the run
def _cases(truck: str, only: list[str] | None) -> list[str]:
    names = sorted(p.stem[len(f"itpms-{truck}-"):]
                   for p in SCENARIOS.glob(f"itpms-{truck}-*.yaml"))
    return [c for c in names if only is None or c in only]


def _task(args: tuple) -> DriveResult:
    truck, case, a_r, workdir, duration, keep = args
    diffusion = case == "diffusion"
    return run_drive(truck, case, a_r, Path(workdir), absolute=VDS if diffusion else "",
                     changes={"duration_s": duration} if duration else None, keep=keep)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="Prints one line per drive as it finishes, then "
                                        "three tables: accuracy (nominal drives), detection "
                                        "of single-wheel losses, diffusion with VDS.")
    ap.add_argument("--trucks", nargs="+", choices=sorted(TRUCKS), default=sorted(TRUCKS))
    ap.add_argument("--ar", nargs="+", type=float, default=list(A_R),
                    help="radius sensitivities a_R (default 0.3 0.015)")
    ap.add_argument("--cases", nargs="+", help="only these cases (nominal, step-steer, ...)")
    ap.add_argument("--duration", type=float, help="shorten every drive to this [s]")
    ap.add_argument("-j", "--jobs", type=int, default=min(2, os.cpu_count() or 1),
                    help="drives simulated at once (processes; default 2)")
    ap.add_argument("--keep", metavar="DIR", help="keep logs, truth and estimates in DIR")
    a = ap.parse_args(argv)
    feats = features()
    print(f"tree: free-rolling wheels {'yes' if feats['freeroll'] else 'no'}, calibration "
          f"{'yes' if feats['calibration'] else 'no'}", flush=True)
    workdir = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="bench-itpms-"))
    workdir.mkdir(parents=True, exist_ok=True)
    tasks = [(t, c, ar, str(workdir), a.duration, bool(a.keep))
             for ar in a.ar for t in a.trucks for c in _cases(t, a.cases)]
    results: list[DriveResult] = []
    start = time.perf_counter()
    try:
        with multiprocessing.get_context("spawn").Pool(max(1, a.jobs)) as pool:
            for r in pool.imap_unordered(_task, tasks):
                results.append(r)
                print(f"[{len(results)}/{len(tasks)}] {r.truck} {r.case} a_R={r.a_r:g}: "
                      f"{r.frames:,} frames, simulated in {r.sim_s:.0f} s, replayed in "
                      f"{r.replay_s:.0f} s ({time.perf_counter() - start:.0f} s so far)",
                      flush=True)
    finally:
        if not a.keep:
            shutil.rmtree(workdir, ignore_errors=True)
    order = {(t[0], t[1], t[2]): k for k, t in enumerate(tasks)}
    results.sort(key=lambda r: order[(r.truck, r.case, r.a_r)])
    for kind in sorted({r.config_kind for r in results}):
        trucks = sorted({r.truck for r in results if r.config_kind == kind})
        print(f"monitored ({', '.join(trucks)}): {kind}")
    nominal = [r for r in results if r.case == "nominal"]
    single = [r for r in results if r.case not in ("nominal", "diffusion")]
    diffusion = [r for r in results if r.case == "diffusion"]
    if nominal:
        print("\nLearning and cruise accuracy per wheel end, CCVS1 the speed reference (metric "
              "(19): mean relative error at steady speed after learning)\n")
        print(accuracy_table(nominal))
    if single:
        print("\n20 % losses on single wheel ends (step at 900 s, leak 600-1500 s): warning "
              f"against the true loss passing 20 %, pass if at most {LATE_S:.0f} s after\n")
        print(detection_table(single))
    if diffusion:
        print("\nEvery tire losing 20 % together (300-1500 s), VDS the absolute reference\n")
        print(diffusion_table(diffusion))
    print(f"\n{len(results)} drives in {time.perf_counter() - start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
