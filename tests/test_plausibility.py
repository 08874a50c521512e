"""Honest outputs (issue 12, item 4): each quantity published or not on its own, never a
number outside the physical bounds marked available, and an estimate of a truck whose
parameters are off published within its tolerance or not at all.

The physical references come from outside the checks: the thermal model's own equations
(tirevs.model) for the rates, the simulator's truth CSV for the accuracy.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path

import cantools
import numpy as np
import pytest
import yaml

from tirevs import model
from tirevs.config import CONFIG_DIR, load_service_config
from tirevs.datatypes import Estimate, Sample
from tirevs.engine.plausibility import (
    CRR_BOUNDS,
    P_BOUNDS_KPA,
    P_RATE_WINDOW_S,
    R_BOUNDS_M,
    R_REL_BOUNDS,
    STEP_FALL_S,
    STEP_RISE_S,
    T_BELOW_AMBIENT_DEGC,
    T_MAX_DEGC,
    Plausibility,
    standard_deviations,
)
from tirevs.engine.report import NAMES, Reason, Status
from tirevs.estimators import ALL_ESTIMATORS, InitialGuess, make_estimator
from tirevs.logs import read_frames
from tirevs.model import ModelParams
from tirevs.model.params import I_RL
from tirevs.replay import replay
from tirevs.sim import load_scenario, run_simulation

pytestmark = pytest.mark.timeout(300)

ROOT = Path(__file__).resolve().parents[1]
FIX = Path(__file__).parent / "fixtures"
UNREALISTIC = FIX / "unrealistic-4x2-ebc2.yaml"
PRM = ModelParams().to_array()
AMB = 15.0
#: the quantities' columns in the estimates CSV, in tirevs.engine.report.NAMES order
COLUMNS = ("pressure_kpa", "temperature_degc", "radius_m", "crr")


def _est(t, temp=20.0, p_kpa=820.0, v=14.0, radius=0.48, crr=0.0057):
    return Estimate(t, v, v / radius, temp, p_kpa * 1000.0, radius, crr)


def _checks(open_loop=False, observes_crr=True, t0=0.0, temp0=20.0):
    c = Plausibility(PRM, AMB, open_loop_temperature=open_loop, observes_crr=observes_crr)
    c.start(t0, temp0, 0.0, known=True)
    return c


SD_OK = (1.0, 0.1, 1e-5, 1e-6)


def test_reasons_have_their_wire_status():
    assert Reason.OUT_OF_BOUNDS.status is Status.DIVERGED  # "diverged or error"
    assert Reason.TOO_FAST.status is Status.DIVERGED
    assert Reason.INCONSISTENT.status is Status.DIVERGED
    assert Reason.UNCERTAIN.status is Status.NOT_AVAILABLE
    assert Reason.NOT_OBSERVABLE.status is Status.NOT_AVAILABLE


def test_temperature_out_of_bounds_leaves_pressure_and_radius_available():
    c = _checks()
    for temp in (AMB - T_BELOW_AMBIENT_DEGC - 0.5, -60.0, T_MAX_DEGC + 1.0, math.nan):
        q = _checks().check(1.0, _est(1.0, temp=temp), SD_OK)
        assert q.temperature is Reason.OUT_OF_BOUNDS
        assert q.pressure is Reason.OK and q.radius is Reason.OK
        assert q.crr is not Reason.OK  # eq. (5) of that temperature
    assert c.check(1.0, _est(1.0, temp=20.0), SD_OK).temperature is Reason.OK


def test_other_bounds_and_uncertainty():
    assert _checks().check(1, _est(1, p_kpa=1300.0), SD_OK).pressure is Reason.OUT_OF_BOUNDS
    assert _checks().check(1, _est(1, radius=0.75), SD_OK).radius is Reason.OUT_OF_BOUNDS
    r_l = PRM[I_RL]  # and against the configured loaded radius, eq. (12)
    assert _checks().check(1, _est(1, radius=1.12 * r_l), SD_OK).radius is Reason.OUT_OF_BOUNDS
    assert _checks().check(1, _est(1, radius=1.05 * r_l), SD_OK).radius is Reason.OK
    assert _checks().check(1, _est(1, crr=0.03), SD_OK).crr is Reason.OUT_OF_BOUNDS
    q = _checks().check(1, _est(1), (60.0, 0.1, 1e-5, 1e-6))
    assert q.pressure is Reason.UNCERTAIN and q.temperature is Reason.OK
    q = _checks().check(1, _est(1), (1.0, 3.0, 1e-5, 1e-6))  # 3 degC: > 2.5 % of 20 degC
    assert q.temperature is Reason.UNCERTAIN and q.crr is Reason.UNCERTAIN
    assert q.pressure is Reason.OK and q.radius is Reason.OK
    q = _checks(observes_crr=False).check(1, _est(1, crr=math.nan), SD_OK)
    assert q.crr is Reason.NOT_OBSERVABLE and q.pressure is Reason.OK


def _thermal(temp, v, dt):
    t_sc = model.stationary_temperature(v, AMB, PRM)
    return t_sc + (temp - t_sc) * math.exp(-dt / model.time_constant(v, PRM))


def test_temperature_at_the_thermal_models_pace_is_available_faster_is_not():
    # the thermal model's own trajectory from a cold tire at 25 m/s, and a warm tire
    # falling 0.3 degC/s (the recording fell 5 degC/s)
    model_run, fast = _checks(temp0=AMB), _checks(temp0=AMB + 9.0)
    temp = AMB
    verdicts = []
    for k in range(1, 600):
        t = 0.1 * k
        temp = _thermal(temp, 25.0, 0.1)
        assert model_run.check(t, _est(t, temp=temp, v=25.0), SD_OK).temperature is Reason.OK
        verdicts.append(fast.check(t, _est(t, temp=AMB + 9.0 - 0.3 * t, v=25.0),
                                   SD_OK).temperature)
    assert verdicts[-1] is Reason.TOO_FAST
    assert verdicts.count(Reason.TOO_FAST) > 400


def test_temperature_that_leaves_the_thermal_model_is_inconsistent():
    # an EKF temperature cooling slowly (0.03 degC/s, a pace the thermal model allows)
    # while the thermal model warms the tire, with a certain covariance: the torque
    # balance does not close with the configured truck
    c = _checks(temp0=20.0)
    q = [c.check(0.1 * k, _est(0.1 * k, temp=20.0 - min(0.003 * k, 8.0)), SD_OK)
         for k in range(1, 3000)]
    assert Reason.TOO_FAST not in {x.temperature for x in q}
    assert q[100].temperature is Reason.OK
    assert q[-1].temperature is Reason.INCONSISTENT and q[-1].crr is Reason.INCONSISTENT
    assert q[-1].pressure is Reason.OK


def _pressures(c, profile, t_end=60.0):
    out = []
    for k in range(1, int(t_end * 10)):
        t = 0.1 * k
        out.append((t, c.check(t, _est(t, p_kpa=profile(t)), SD_OK).pressure))
    return out


def test_a_tire_gains_no_air_on_the_road():
    # started at 820 kPa and 20 degC, the twin near 20 degC: the gas law and 10 % explain
    # up to some 905 kPa, not 1,000 (the recording: 915 -> 1,024 kPa)
    c = Plausibility(PRM, AMB, open_loop_temperature=False, observes_crr=True)
    c.start(0.0, 20.0, 0.0, known=True, pressure_kpa=820.0)
    assert c.check(0.1, _est(0.1, p_kpa=890.0), SD_OK).pressure is Reason.OK
    c.start(0.0, 20.0, 0.0, known=True, pressure_kpa=820.0)
    assert c.check(0.1, _est(0.1, p_kpa=1000.0), SD_OK).pressure is Reason.OUT_OF_BOUNDS


def test_a_step_is_available_a_sustained_drift_is_not():
    # the paper's 20 % drop over 10 s, then a plateau: a step, available throughout
    step = _pressures(_checks(), lambda t: 820.0 - 164.0 * min(max(t - 20.0, 0.0) / 10.0, 1.0))
    assert all(r is Reason.OK for _, r in step)
    # 5 kPa/s down for 40 s: neither a leak nor a step, from 15 s into it until it stops
    drift = _pressures(_checks(), lambda t: 820.0 - 5.0 * min(max(t - 10.0, 0.0), 40.0))
    bad = [t for t, r in drift if r is Reason.TOO_FAST]
    # (the run's start is known to within the rate's window, P_RATE_WINDOW_S)
    assert bad and 10.0 + STEP_FALL_S - P_RATE_WINDOW_S <= min(bad) <= 10.0 + STEP_FALL_S + 0.2
    assert max(bad) < 50.0 + P_RATE_WINDOW_S and drift[-1][1] is Reason.OK
    # 5 kPa/s up: a tire gains no air on the road, 5 s allowed for an estimator converging
    rise = _pressures(_checks(), lambda t: 700.0 + 5.0 * min(max(t - 10.0, 0.0), 40.0))
    bad = [t for t, r in rise if r is Reason.TOO_FAST]
    assert bad and 10.0 + STEP_RISE_S - P_RATE_WINDOW_S <= min(bad) <= 10.0 + STEP_RISE_S + 0.2


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _assert_no_number_out_of_bounds(rows, t_amb=AMB, r_l=None):
    r_bounds = R_BOUNDS_M if r_l is None else (max(R_BOUNDS_M[0], R_REL_BOUNDS[0] * r_l),
                                                min(R_BOUNDS_M[1], R_REL_BOUNDS[1] * r_l))
    bounds = (P_BOUNDS_KPA, (t_amb - T_BELOW_AMBIENT_DEGC, T_MAX_DEGC), r_bounds, CRR_BOUNDS)
    for r in rows:
        for q, col, (lo, hi) in zip(NAMES, COLUMNS, bounds, strict=True):
            if r[f"{q}_available"] == "1":
                assert r["valid"] == "1" and r[f"{q}_reason"] == "ok"
                assert lo <= float(r[col]) <= hi, (q, r)
            else:
                assert r[col] == "", (q, r)


@pytest.fixture(scope="module")
def realdrive(tmp_path_factory):
    """40 s of the 4x2 tractor's real drive (brakes, shifts, the 30 % payload), simulated."""
    tmp = tmp_path_factory.mktemp("realdrive")
    sc = load_scenario(CONFIG_DIR / "scenarios" / "tractor-4x2-realdrive-30min.yaml")
    sc = dataclasses.replace(sc, duration_s=40.0)
    log = tmp / "drive.log"
    run_simulation(load_service_config(CONFIG_DIR / "paper-truck-virtual.yaml"), sc,
                   log_path=log, background=False)
    return tmp, log


def test_an_unrealistic_configuration_publishes_no_number_out_of_bounds(realdrive):
    """The issue's recording, replayed as a new user configures it: what is available is
    inside the physical bounds, in the CSV and on the wire, and pressure and radius do not
    wait for the temperature the model cannot give."""
    tmp, log = realdrive
    config = load_service_config(UNREALISTIC)
    r_l = config.truck_params().loaded_radius_m
    # without the gates the estimator leaves the bounds on this drive (braking, shifts): the
    # checks have work to do, and nothing out of bounds is published
    ungated = dataclasses.replace(config, gating=dataclasses.replace(config.gating,
                                                                     enabled=False))
    [s] = replay(ungated, [log], out_dir=tmp / "ungated", jobs=1)
    rows = _rows(s.csv_path)
    _assert_no_number_out_of_bounds(rows, r_l=r_l)
    reasons = {r["temperature_reason"] for r in rows if r["valid"] == "1"}
    assert Reason.OUT_OF_BOUNDS.value in reasons
    # with them (the default), the same
    [s] = replay(config, [log], out_dir=tmp / "out", jobs=1)
    rows = _rows(s.csv_path)
    _assert_no_number_out_of_bounds(rows, r_l=r_l)
    # pressure and radius are published without the temperature (none is available here)
    share = {q: sum(r[f"{q}_available"] == "1" for r in rows) / len(rows) for q in NAMES}
    assert share["temperature"] == 0.0
    assert share["radius"] > 0.3 and share["pressure"] > 0.3
    # the wire: TIREVS_EST carries the not-available value of every quantity not available
    db = cantools.database.load_file(str(ROOT / "dbc" / "tirevs-outputs.dbc"),
                                     frame_id_mask=0x03FFFF00)
    est = [(t, db.get_message_by_frame_id(arb).decode(data, scaling=False,
                                                           decode_choices=False))
           for t, arb, data, *_ in read_frames(s.log_path)
           if db.get_message_by_frame_id(arb).name == "TIREVS_EST"]
    assert len(est) == len(rows)
    not_available = {"pressure": 0xFFFF, "temperature": 0x7FF, "radius": 0xFFF, "crr": 0xFF}
    fields = {"pressure": "TirePressure", "temperature": "TireTemperature",
              "radius": "EffectiveRadius", "crr": "RollingResistanceCoeff"}
    for (_, d), r in zip(est, rows, strict=True):
        for q in NAMES:
            if r[f"{q}_available"] == "1":
                assert d[fields[q]] < not_available[q] - 5
            else:
                assert d[fields[q]] == not_available[q]
        # the frame's status is its pressure's (CALIBRATING, 4, goes out as 3)
        status = 0 if r["pressure_available"] == "1" else \
            min(int(Reason(r["pressure_reason"]).status), 3)
        assert d["EstimatorStatus"] == status


KEEP = {"loaded_radius_m", "gravity_mps2", "air_density_kgpm3", "nominal_pressure_bar",
        "crr_reference_temp_degc", "tau_sign", "slip_speed_floor_mps"}


def _scaled(d: dict, factor: float) -> dict:
    return {k: v * factor if isinstance(v, float) and k not in KEEP else v
            for k, v in d.items()}


def _scaled_config(tmp: Path, name: str, factor: float) -> Path:
    """``configs/<name>`` on its truck with every parameter a user cannot measure scaled by
    ``factor`` (truck file and each wheel's overrides; not the loaded radius and nominal
    pressure, which the tire's sidewall gives, nor constants of physics or the model's
    switches)."""
    truck = yaml.safe_load((CONFIG_DIR / "paper-truck.yaml").read_text())
    (tmp / f"truck-{factor}.yaml").write_text(yaml.safe_dump(_scaled(truck, factor)))
    cfg = yaml.safe_load((CONFIG_DIR / name).read_text())
    cfg["truck"] = f"truck-{factor}.yaml"
    cfg["dbc"] = {k: [str(CONFIG_DIR.parent / "dbc" / Path(p).name) for p in v]
                  for k, v in cfg["dbc"].items()}
    for w in cfg["wheels"]:
        if "truck_overrides" in w:
            w["truck_overrides"] = _scaled(w["truck_overrides"], factor)
    path = tmp / f"config-{factor}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def _truth(path):
    by_loc: dict[str, tuple[np.ndarray, list[dict]]] = {}
    rows: dict[str, list[dict]] = {}
    for r in _rows(path):
        rows.setdefault(r["tire_location"], []).append(r)
    for loc, rs in rows.items():
        by_loc[loc] = (np.array([float(r["timestamp"]) for r in rs]), rs)
    return by_loc


@pytest.fixture(scope="module")
def paper_drive(tmp_path_factory):
    """240 s of the paper's drive on the bus, simulated (the EKF's temperature covariance
    falls below its limit after about 120 s)."""
    tmp = tmp_path_factory.mktemp("paper")
    sc = dataclasses.replace(load_scenario(CONFIG_DIR / "scenarios" / "paper-bus.yaml"),
                             duration_s=240.0)
    log = tmp / "drive.log"
    run_simulation(load_service_config(CONFIG_DIR / "paper-truck-virtual.yaml"), sc,
                   log_path=log, truth_path=tmp / "truth.csv", background=False)
    return tmp, log


@pytest.mark.parametrize("factor", [0.8, 1.0, 1.2])
def test_a_truck_20_percent_off_publishes_within_tolerance_or_not_at_all(
        factor, paper_drive, tmp_path):
    """The paper's drive (the EKF: temperature and C_rr from the torque) replayed with the
    truck's parameters 20 % off: every available temperature within 5 % of the truth,
    every available C_rr within 10 %; pressure and radius available nearly throughout.
    With the parameters 20 % off none is published (measured: out of bounds, uncertain,
    inconsistent with the thermal model; before the checks the rows reached -60 and 150
    degC marked valid); with the right ones about half the rows are (the checks do not
    blank a temperature the estimator has right: measured 48 %, within 1.8 %)."""
    sim_dir, log = paper_drive
    cfg = load_service_config(_scaled_config(tmp_path, "paper-truck-virtual.yaml", factor))
    [s] = replay(cfg, [log], out_dir=tmp_path / "out", jobs=1)
    truth = _truth(sim_dir / "truth.csv")
    rows = _rows(s.csv_path)
    for r in rows:
        ts, trs = truth[r["tire_location"]]
        k = int(np.searchsorted(ts, float(r["timestamp"]), side="right")) - 1
        tr = trs[max(k, 0)]
        for q, col, tol in (("temperature", "temperature_degc", 0.05), ("crr", "crr", 0.10)):
            if r[f"{q}_available"] == "1":
                assert abs(float(r[col]) / float(tr[col]) - 1.0) <= tol, (q, r, tr)
    _assert_no_number_out_of_bounds(rows, cfg.estimator.ambient_temperature_degc)
    for q in ("pressure", "radius"):
        share = sum(r[f"{q}_available"] == "1" for r in rows) / len(rows)
        assert share > 0.9, (q, share)
    if factor == 1.0:
        for q in ("temperature", "crr"):
            share = sum(r[f"{q}_available"] == "1" for r in rows) / len(rows)
            assert share > 0.3, (q, share)


@pytest.mark.parametrize("name", sorted(ALL_ESTIMATORS))
def test_the_compiled_standard_deviations_are_the_estimators_own(name):
    """check_estimator reads the variances from the estimator's state row: they must be
    what its methods give (standard_deviations), to the bit, with the same verdict."""
    est = make_estimator(name, ModelParams(), t_ambient_degc=AMB)
    est.reset(InitialGuess(14.0, 14.0 / 0.48, 20.0, 8.2))
    fast, slow = _checks(), _checks()
    rng = np.random.default_rng(3)
    for k in range(1, 400):
        t = 0.02 * k
        e = est.update(Sample(t, 14.0 + 0.05 * rng.normal(), 14.0 / 0.48 + 0.1 * rng.normal(),
                              800.0 + 50.0 * rng.normal()))
        if k % 5 == 0:
            q, sd_p = fast.check_estimator(t, e, est)
            sd = standard_deviations(est, e, PRM)
            assert [x == y or (math.isnan(x) and math.isnan(y))
                    for x, y in zip((*fast.sd, sd_p), (*sd, sd[0]))] == [True] * 5
            assert q == slow.check(t, e, sd)
