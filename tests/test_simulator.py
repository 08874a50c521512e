"""The plant simulator: controller, ideal-gas pressure, events, noise, sampling."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scenarios import short

from tirevs import model
from tirevs.errors import ConfigError
from tirevs.sim import load_scenario, simulate
from tirevs.sim.scenario import Measurement, Noise, PressureEvent, SpeedProfile


def test_speed_held_and_pressure_follows_temperature(paper_scenario):
    sc = short(paper_scenario, duration_s=60.0, period_s=0.01)
    r = simulate(sc)
    late = r.t > 5.0
    assert np.max(np.abs(r.v[late] - 14.0)) < 0.01
    # ideal-gas law (6) without events
    expected = 8.2 * (r.temperature + 273.0) / (25.0 + 273.0)
    np.testing.assert_allclose(r.pressure, expected, rtol=1e-12)
    assert r.temperature[-1] > r.temperature[0]


def test_temperature_is_first_order(paper_scenario):
    # at constant speed, (9) has the closed form T_sc + (T0 - T_sc) exp(-t / tau)
    sc = short(paper_scenario, duration_s=100.0, period_s=0.1)
    r = simulate(sc)
    prm = sc.plant_params().to_array()
    t_sc = model.stationary_temperature(14.0, 25.0, prm)
    tau = model.time_constant(14.0, prm)
    expected = t_sc + (25.0 - t_sc) * np.exp(-r.t / tau)
    # the speed deviates by < 0.01 m/s in the first seconds: T_sc by < 0.01 degC
    np.testing.assert_allclose(r.temperature, expected, atol=0.01)


def test_pressure_events(paper_scenario):
    events = (PressureEvent("drop", 5.0, 10.0, 0.2), PressureEvent("step", 15.0, fraction=0.1),
              PressureEvent("leak", 20.0, rate_kpa_per_min=30.0))
    sc = short(paper_scenario, duration_s=30.0, period_s=0.01, events=events)
    r = simulate(sc)
    gas = 8.2 * (r.temperature + 273.0) / 298.0
    ratio = r.pressure / gas

    def at(t):
        return ratio[np.searchsorted(r.t, t)]

    assert at(4.99) == pytest.approx(1.0)
    assert at(5.0) == pytest.approx(0.8)
    assert at(9.99) == pytest.approx(0.8)
    assert at(10.0) == pytest.approx(1.0)
    assert at(16.0) == pytest.approx(0.9)
    # 30 kPa/min = 0.005 bar/s of the initial 8.2 bar, over 10 s
    assert at(30.0) == pytest.approx(0.9 - 0.05 / 8.2)


def test_noise_is_seeded_relative_std(paper_scenario):
    sc = short(paper_scenario, duration_s=20.0)
    a, b = simulate(sc), simulate(sc)
    np.testing.assert_array_equal(a.v_meas, b.v_meas)
    rel = (a.v_meas - a.v) / a.v
    # 100001 samples: the sample std is within 1 % of 0.005 with overwhelming probability
    assert np.std(rel) == pytest.approx(0.005, rel=0.01)
    other = simulate(dataclasses.replace(sc, noise=dataclasses.replace(sc.noise, seed=2)))
    assert not np.array_equal(other.v_meas, a.v_meas)
    var = simulate(dataclasses.replace(sc, noise=Noise("relative_variance", 0.005, 1)))
    assert np.std(var.v_meas - var.v) == pytest.approx(math.sqrt(0.005 * 14.0), rel=0.02)


def test_sampling_and_quantisation(paper_scenario):
    sc = short(paper_scenario, duration_s=10.0)
    sc = dataclasses.replace(sc, measurement=Measurement(0.02, 1 / 256 / 3.6, 0.01, 1.0))
    r = simulate(sc)
    assert len(r.t) == 501
    np.testing.assert_allclose(np.diff(r.t), 0.02)
    steps = r.v_meas / (1 / 256 / 3.6)
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)
    np.testing.assert_allclose(r.torque_meas, np.round(r.torque_meas))


def test_drive_cycle_table(paper_scenario, tmp_path):
    cycle = tmp_path / "cycle.csv"
    cycle.write_text("# t_s,v_mps\n0,14\n20,20\n40,20\n")
    sc = dataclasses.replace(short(paper_scenario, duration_s=40.0, period_s=0.1),
                             speed=SpeedProfile("table", file=str(cycle)))
    r = simulate(sc)
    assert r.v[-1] == pytest.approx(20.0, abs=0.05)
    steps = dataclasses.replace(sc, speed=SpeedProfile("steps", points=((0, 14.0), (10, 10.0))))
    r = simulate(steps)
    assert r.v[-1] == pytest.approx(10.0, abs=0.05)


def test_scenario_errors_name_the_key(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text("duration_s: 10\nnoise: {level: 0.1, colour: pink}\n")
    with pytest.raises(ConfigError, match=r"noise\.colour: unknown key"):
        load_scenario(p)
    p.write_text("plant: {quarter_car_mass_kg: -3}\n")
    with pytest.raises(ConfigError, match=r"plant\.quarter_car_mass_kg: must be > 0"):
        load_scenario(p)
    p.write_text("measurement: {period_s: 0.00025}\n")
    with pytest.raises(ConfigError, match="step_s: must divide"):
        load_scenario(p)
    p.write_text("speed: {kind: warp}\n")
    with pytest.raises(ConfigError, match="speed"):
        load_scenario(p)
