"""The load-learning EKF (``ekf-mass``): the quarter car's mass learnt where the drive shows it,
left alone where it does not, and Table III's case 2 with it."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from framegen import frames_from_sim

from tirevs.config import load_service_config
from tirevs.engine.engine import Engine
from tirevs.estimators import make_estimator
from tirevs.estimators.ekf_mass import GAIN, EkfMassGains, torque_q
from tirevs.model import ModelParams
from tirevs.paper.metrics import paper_errors
from tirevs.paper.reproduce import case_scenario, load_cases, run_one
from tirevs.sim import simulate
from tirevs.sim.scenario import SpeedProfile

CONFIG = Path(__file__).resolve().parent.parent / "configs" / "paper-truck-virtual.yaml"
#: accelerations of 0.2-0.3 m/s^2 between 11 and 18 m/s (the paper's drive holds 14 m/s)
EXCITED = ((0, 14), (20, 14), (35, 18), (60, 18), (80, 12), (105, 12), (120, 16), (150, 16),
           (165, 11), (200, 11))
#: Table III case 2: the plant's quarter car 80 % of the configured 5200 kg
PLANT_RATIO = 0.8


def _case(n):
    return next(c for c in load_cases() if c.case == n)


def _run(sim, params, torque=None, **gains):
    """The estimator over a recording: its result and the load ratio m with its sd."""
    est = make_estimator("ekf-mass", params, gains, t_ambient_degc=25.0)
    u = sim.torque_meas if torque is None else torque
    m, sd = est.run_mass(sim.t, sim.v_meas, sim.omega_meas, u)
    est.reset()
    return est.run(sim.t, sim.v_meas, sim.omega_meas, u), m, sd, est


def _errors(sim, res):
    truth = {"temperature": sim.temperature, "pressure": sim.pressure, "crr": sim.crr,
             "radius": sim.radius}
    e = {"temperature": res.temperature, "pressure": res.pressure, "crr": res.crr,
         "radius": res.radius}
    return paper_errors(sim.t, truth, e, float(sim.t[-1]))


@pytest.fixture(scope="module")
def excited(paper_scenario):
    """Case 2's plant on a drive that accelerates (1 ms plant step: stable above 2 m/s)."""
    sc = dataclasses.replace(
        paper_scenario, speed=SpeedProfile("table", points=EXCITED), pressure_events=(),
        plant={"quarter_car_mass_kg": PLANT_RATIO * 5200.0}, step_s=1e-3,
        measurement=dataclasses.replace(paper_scenario.measurement, period_s=0.02))
    return sc, simulate(sc)


def test_mass_converges_on_an_excited_drive(excited):
    sc, sim = excited
    res, m, sd, est = _run(sim, sc.truck_params())
    late = sim.t > 50.0
    # within its own uncertainty at every sample once the first speed change is past, and
    # that uncertainty is learnt: from the prior's 25 % to below 0.3 % (measured 0.09 %)
    assert np.all(np.abs(m[late] - PLANT_RATIO) <= 2.0 * sd[late])
    assert sd[-1] < 0.003
    assert est.mass_kg == pytest.approx(m[-1] * 5200.0)
    # with the mass known the temperature comes from the force balance again: measured
    # e_T 0.6 % (the nominal-mass EKF: 315 %); the bound is 2.5 times that
    err = _errors(sim, res)
    assert err.e_T < 1.5 and err.e_P < 0.2
    assert abs(res.temperature[-1] - sim.temperature[-1]) < 2.0 * est.temperature_sd_degc()


def test_whole_percent_torque_stays_within_the_uncertainty(excited):
    """EEC1 in whole percent (2 N m a step on configs/paper-truck-virtual.yaml's chain),
    rounded: the filter's torque noise (the default, one step uniform) keeps the mass inside
    its reported uncertainty; the temperature loses some (measured e_T 2.5 %)."""
    sc, sim = excited
    u = np.round(sim.torque_meas / 2.0) * 2.0
    res, m, sd, _ = _run(sim, sc.truck_params(), torque=u)
    late = sim.t > 50.0
    assert np.all(np.abs(m[late] - PLANT_RATIO) <= 2.0 * sd[late])
    assert _errors(sim, res).e_T < 4.0


def test_torque_quantum_is_process_noise():
    prm = ModelParams().to_array()
    g = EkfMassGains().as_array(25.0)
    # uniform over one 2 N m step: variance 4 / 12 N^2 m^2, held 20 ms, through J = 15
    assert torque_q(g, prm) == pytest.approx(4.0 / 12.0 * 0.02 / 15.0 ** 2)
    g[GAIN.torque_quantum_nm] = 0.0
    assert torque_q(g, prm) == 0.0
    with pytest.raises(ValueError):
        EkfMassGains(mass_min=1.2)


@pytest.fixture(scope="module")
def constant_speed(paper_scenario):
    """Table III case 0 at 20 ms: the paper's constant 14 m/s, the configured mass right."""
    sc = case_scenario(paper_scenario, _case(0), 0.02)
    return sc, simulate(sc)


def test_mass_stays_put_at_constant_speed(constant_speed):
    """At constant speed the force balance gives M C_rr(T) only (docs/architecture.md,
    "Learning the load"): the mass must neither drift nor claim to be known better than the
    temperature's prior allows (5 degC, 0.23 % of C_rr per degC: 1.2 %)."""
    sc, sim = constant_speed
    _, m, sd, _ = _run(sim, sc.truck_params())
    after = sim.t > 20.0
    assert np.all(np.abs(m[after] - 1.0) <= 2.0 * sd[after])
    half = np.searchsorted(sim.t, 100.0)
    assert abs(m[-1] - m[half]) < 0.5 * sd[-1]
    assert sd[-1] > 0.005


def test_table3_case2_temperature(paper_scenario):
    """Case 2 (plant mass 80 %) at 20 ms as `tirevs reproduce` runs it: measured e_T 7.5 %
    (the paper 12 %, our EKF 260 %, the corrected SMO 57 %). The run is deterministic, so the
    figure moves only with the code; 9 % is the measured figure plus 20 %, still below the
    paper's. A regression of the load learning lands far above it: m held at 1 gives the
    EKF's 260 %, T learning during the first seconds' transient gave 12.8 %."""
    sc = case_scenario(paper_scenario, _case(2), 0.02)
    (rec,), _ = run_one(sc, 2, ["ekf-mass"], sc.duration_s, False)
    assert rec["e_T"] < 9.0
    assert rec["e_P"] < 0.2
    # the load it reports: 0.805 +- 0.008 measured
    assert abs(rec["mass_ratio"] - PLANT_RATIO) <= 2.0 * rec["mass_ratio_sd"]


def test_engine_runs_the_mass_estimator(paper_scenario):
    """The engine's compiled path (Kind.EKF_MASS) on case 2's plant: the bus's inputs."""
    cfg = load_service_config(CONFIG)
    cfg = dataclasses.replace(cfg, estimator=dataclasses.replace(cfg.estimator,
                                                                 name="ekf-mass"))
    sc = dataclasses.replace(case_scenario(paper_scenario, _case(2), 0.02), duration_s=60.0,
                             pressure_events=())
    sim = simulate(sc)
    eng = Engine(cfg)
    for t, arb, data in frames_from_sim(sim):
        eng.on_frame(arb, data, t)
        eng.poll(t)
    assert eng.stats.resets == 0
    t_end = float(sim.t[-1])
    for wheel in eng.wheels.wheels:
        est = wheel.est
        assert est.name == "ekf-mass" and est.time_s == pytest.approx(t_end, abs=0.05)
        assert abs(est.mass_ratio - PLANT_RATIO) <= 2.0 * est.mass_ratio_sd()
        temp = est.state[2]
        assert abs(temp - sim.temperature[-1]) < 1.5
