"""The whole-truck simulator (configs/trucks/, tirevs.sim.vehicle*): free-rolling and dual
wheel ends, per-tire events, CCVS1 computed from wheel speeds, VDS rate, truth per tire.

Reference values come from the equations, not from the simulator: eq. (12) for the radius,
eq. (2) at the rolling-resistance force for a free wheel's slip, the DBC step for the frames.
"""

from __future__ import annotations

import csv
import dataclasses
import math

import numpy as np
import pytest

from tirevs import model
from tirevs.config import CONFIG_DIR, load_service_config
from tirevs.errors import ConfigError
from tirevs.j1939.codec import Ccvs1Frame, Codec, Ebc2Frame, VdsFrame
from tirevs.j1939.ids import PGN_CCVS1, PGN_EBC2, PGN_VDS, pgn_of, source_address_of
from tirevs.logs.candump import DEFAULT_EPOCH_S
from tirevs.sim import BusSimulator, PressureEvent, load_scenario, run_simulation
from tirevs.sim.scenario import (
    Controller,
    InitialState,
    Measurement,
    Noise,
    Scenario,
    SpeedProfile,
    TireEvent,
)
from tirevs.sim.truth import TIRE_TRUTH_COLUMNS
from tirevs.sim.vehicle import load_vehicle
from tirevs.sim.vehicle_plant import slip_for
from tirevs.sim.vehicle_traffic import VehicleSimulator

pytestmark = pytest.mark.timeout(120)

TRUCKS = CONFIG_DIR / "trucks"
TRACTOR = TRUCKS / "tractor-4x2.yaml"
COMBINATION = TRUCKS / "tractor-trailer-5axle.yaml"
DBC = CONFIG_DIR.parent / "dbc"
HRW_STEP = 1 / 256 / 3.6  # [m/s] one step of 1/256 km/h
V = 20.0  # [m/s] the tests' cruising speed


@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec.from_files(DBC / "tirevs-inputs.dbc", DBC / "tirevs-outputs.dbc")


def _scenario(truck, duration_s: float, *, events=(), plant=None, noise=0.0, **kw) -> Scenario:
    return Scenario(name="test", duration_s=duration_s, step_s=1e-3, vehicle=str(truck),
                    plant=dict(plant or {}), initial=InitialState(v_mps=V, temperature_degc=20.0),
                    ambient_temperature_degc=20.0, speed=SpeedProfile("constant", V),
                    controller=Controller(10000.0, 2000.0, 0.0, "true", 12000.0),
                    tire_events=tuple(events), noise=Noise(level=noise, seed=3),
                    measurement=Measurement(period_s=1e-3), **kw)


def _truth(truck, scenario, codec, **kw):
    sim = VehicleSimulator(load_vehicle(truck), scenario, codec, background=False, **kw)
    rows: dict[int, list] = {}
    for r in sim.truth_rows():
        rows.setdefault(r.location, []).append(r)
    return sim, rows


def _mean(rows, attr: str, t0: float, t1: float) -> float:
    return float(np.mean([getattr(r, attr) for r in rows if t0 <= r.t_s < t1]))


def test_free_rolling_wheel_turns_at_v_over_its_radius_with_the_rolling_resistance_slip(codec):
    sim, rows = _truth(TRACTOR, _scenario(TRACTOR, 12.0), codec)
    prm = sim.layout.params.to_array()  # mu0, lam0 and C_f: every tire's
    for r in rows[0x00][50:]:  # the left steer tire: free rolling, single
        roll = r.omega_radps * r.wheel_radius_m
        # eq. (2) at the braking force that balances rolling resistance and shaft friction
        fx = -(r.load_n * r.crr + prm[model.I_CF] * r.omega_radps / r.wheel_radius_m)
        lam = slip_for(fx / r.load_n, prm)
        assert lam < -5e-4  # a real, small braking slip (C_rr lam0 / (2 mu0) ~ 8e-4)
        np.testing.assert_allclose(roll, r.v_mps / (1.0 - lam), rtol=2e-6)  # eq. (1)
        assert abs(roll / r.v_mps - 1.0) <= 1.05 * abs(lam)
        assert r.torque_nm == 0.0


@pytest.mark.parametrize("a_r", [0.3, 0.015])
def test_a_20_percent_loss_on_a_steer_tire_changes_its_wheel_speed_by_eq_12(codec, a_r):
    event = TireEvent(tires=(0x00,), kind="step", start_s=4.0, fraction=0.2)
    sc = _scenario(TRACTOR, 8.0, events=[event], plant={"radius_pressure_pct_per_pct": a_r})
    sim, rows = _truth(TRACTOR, sc, codec)
    left, right = rows[0x00], rows[0x01]
    # the left wheel's speed relative to its axle partner's: v, load and temperature cancel
    ratio = [_mean(left, "omega_radps", *w) / _mean(right, "omega_radps", *w)
             for w in ((2.0, 4.0), (6.0, 8.0))]
    change = ratio[1] / ratio[0] - 1.0
    p_before, p_after = (_mean(left, "pressure_kpa", *w) / 100.0 for w in ((2.0, 4.0), (6.0, 8.0)))
    p_nom = sim.layout.tires[0].nominal_bar
    speed_pct = model.ModelParams().radius_speed_pct_per_speed * V * 3.6
    radius = [1.0 + 0.01 * (a_r * 100.0 * (p - p_nom) / p_nom + speed_pct)
              for p in (p_before, p_after)]
    expected = radius[0] / radius[1] - 1.0  # omega ~ v / R, eq. (12)
    assert expected == pytest.approx(a_r * 0.2, rel=0.1)  # 6 % and 0.3 % for -20 %
    # the rest: the rolling-resistance slip, which grows with (P/P_nom)^alpha (5)
    assert change == pytest.approx(expected, abs=2e-4)


def test_a_dual_with_one_tire_down_moves_its_wheel_speed_much_less_than_a_single(codec):
    events = [TireEvent(tires=(0x00,), kind="step", start_s=4.0, fraction=0.2),  # single
              TireEvent(tires=(0x13,), kind="step", start_s=4.0, fraction=0.2)]  # dual, outer
    sc = _scenario(TRACTOR, 8.0, events=events, plant={"radius_pressure_pct_per_pct": 0.3})
    _, rows = _truth(TRACTOR, sc, codec)

    def change(lo: int, ref: int) -> float:
        before = _mean(rows[lo], "omega_radps", 2.0, 4.0) / _mean(rows[ref], "omega_radps", 2, 4)
        after = _mean(rows[lo], "omega_radps", 6.0, 8.0) / _mean(rows[ref], "omega_radps", 6, 8)
        return after / before - 1.0

    single = change(0x00, 0x01)
    dual = change(0x13, 0x10)  # right drive wheel end against the left one
    assert single > 0.05
    assert 0.0 < dual < 0.6 * single  # the partner carries the load: half the change
    # the assembly rolls at the pair's mean pressure: a_R x 10 % for one tire at -20 %
    assert dual == pytest.approx(0.3 * 0.1, rel=0.15)
    load = [_mean(rows[k], "load_n", 6.0, 8.0) for k in (0x12, 0x13)]
    assert load[0] > 1.1 * load[1]  # the inner tire took the load the soft one shed


def _frames(truck, scenario, codec, **kw):
    sim = VehicleSimulator(load_vehicle(truck), scenario, codec, background=False,
                           truth_period_s=1e-3, **kw)
    truth: list = []
    frames = list(sim.frames(on_truth=truth.append))
    return sim, frames, truth


def test_ccvs1_is_the_scaled_mean_of_the_chosen_wheels_not_the_vehicle_speed(codec):
    sim, frames, truth = _frames(TRACTOR, _scenario(TRACTOR, 3.0), codec)
    spec = sim.layout.spec
    assert sim.encoders.ccvs1_ends == (2, 3)  # the drive axle's wheel ends
    omega = {}  # (step, location) -> wheel end speed
    wheel_radius = {}
    for r in truth:
        omega[round(r.t_s * 1000), r.location] = r.omega_radps
        wheel_radius[round(r.t_s * 1000), r.location] = r.wheel_radius_m
    scale = 1.0 + spec.ccvs1.scale_error
    n = 0
    for t, can_id, data in frames:
        if pgn_of(can_id) != PGN_CCVS1:
            continue
        rec = codec.decode(can_id, data, t)
        assert isinstance(rec, Ccvs1Frame)
        step = math.floor(t * 1000 + 1e-9)
        mean_omega = 0.5 * (omega[step, 0x10] + omega[step, 0x13])
        expected = scale * spec.ccvs1.circumference_m / (2 * math.pi) * mean_omega
        assert abs(rec.vehicle_speed_mps - expected) <= 0.5 * HRW_STEP + 1e-9
        # against the truth: the scale error times configured / true radius, and the drive
        # slip (eq. (2) at the traction of cruising, about 0.4 % with the paper's mu)
        v = next(r.v_mps for r in truth if round(r.t_s * 1000) == step)
        ratio = scale * spec.ccvs1.circumference_m / (2 * math.pi) * 0.5 * (
            1 / wheel_radius[step, 0x10] + 1 / wheel_radius[step, 0x13])
        assert 0.0 < rec.vehicle_speed_mps / v - ratio < 6e-3
        assert rec.vehicle_speed_mps / v - 1.0 > 0.004  # biased: not the vehicle speed
        n += 1
    assert n == 30


def test_vds_at_10_hz_and_without_speed_in_a_tunnel(codec):
    sc = _scenario(COMBINATION, 3.0, gnss_outages=((2.0, 2.5),))
    _, frames, _ = _frames(COMBINATION, sc, codec)
    vds = [(t, codec.decode(i, d, t)) for t, i, d in frames if pgn_of(i) == PGN_VDS]
    times = np.array([t for t, _ in vds])
    assert len(vds) == 30
    np.testing.assert_allclose(np.diff(times), 0.1, atol=1e-9)
    for t, rec in vds:
        assert isinstance(rec, VdsFrame)
        assert math.isnan(rec.gnss_speed_mps) == (2.0 <= t < 2.5)
        if not 2.0 <= t < 2.5:
            assert rec.gnss_speed_mps == pytest.approx(V, abs=0.3)  # 0.05 m/s noise, 6 sigma
    # the trailer's wheel speeds: a second EBC2, from the gateway's address
    trailer = [codec.decode(i, d, t) for t, i, d in frames
               if pgn_of(i) == PGN_EBC2 and source_address_of(i) == 0xC8]
    assert len(trailer) == 30 and all(isinstance(r, Ebc2Frame) for r in trailer)
    assert all(math.isnan(r.rear2_left_mps) and r.rear_left_mps > 0 for r in trailer)


def test_truth_csv_has_every_tire_keyed_by_its_location(tmp_path):
    cfg = load_service_config(CONFIG_DIR / "paper-truck-virtual.yaml")
    sc = _scenario(COMBINATION, 1.0, events=[TireEvent(kind="leak", start_s=0.0, end_s=1.0,
                                                       loss_fraction=0.1)])
    summary = run_simulation(cfg, sc, log_path=tmp_path / "d.log", truth_path=tmp_path / "t.csv",
                             background=False)
    with open(tmp_path / "t.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == TIRE_TRUTH_COLUMNS
    expected = {0x00, 0x01, *range(0x10, 0x14), *range(0x20, 0x24), 0x30, 0x31, 0x40, 0x41}
    assert {int(r["tire_location"]) for r in rows
            if r["timestamp"] == f"{DEFAULT_EPOCH_S:.6f}"} == expected
    assert summary.truth_rows == 14 * 10
    # every tire lost 10 % of its air in the second: diffusion of all tires together
    last = [r for r in rows if r["timestamp"] == f"{DEFAULT_EPOCH_S + 0.9:.6f}"]
    assert len(last) == 14
    for r in last:
        cold = 900.0 if int(r["tire_location"]) in (0x00, 0x01, 0x30, 0x31, 0x40, 0x41) else 850.0
        assert float(r["pressure_kpa"]) == pytest.approx(cold * (1 - 0.09), rel=2e-3)


def test_radius_spread_is_seeded_and_within_its_bound():
    spec = load_vehicle(COMBINATION)
    a, b = spec.layout(), spec.layout()
    other = dataclasses.replace(spec, radius_seed=spec.radius_seed + 1).layout()
    radii = np.array([t.loaded_radius_m for t in a.tires])
    assert radii.tolist() == [t.loaded_radius_m for t in b.tires]
    assert radii.tolist() != [t.loaded_radius_m for t in other.tires]
    axle = np.array([spec.axles[t.location >> 4].loaded_radius_m for t in a.tires])
    dev = radii / axle - 1.0
    assert np.all(np.abs(dev) <= 0.01 * spec.radius_spread_pct)
    assert np.std(dev) > 0.002  # a spread, not all alike


def test_driven_wheels_are_the_papers_quarter_cars(codec, tmp_path):
    """Two driven single wheel ends of the paper's load and drag are BusSimulator's two
    quarter cars (the same equations, summed in another order)."""
    truck = tmp_path / "paper-axle.yaml"
    truck.write_text(
        f"name: paper-axle\ntire_model: {CONFIG_DIR / 'paper-truck.yaml'}\n"
        "radius_pressure_pct_per_pct: 0.3\nradius_spread_pct: 0.0\nfrontal_area_m2: 0.85\n"
        "drag_coefficient: 0.25\naxles:\n  - {kind: drive, load_kg: 10400.0, "
        "loaded_radius_m: 0.48, wheel_inertia_kgm2: 15.0, nominal_pressure_kpa: 820.0}\n")
    prm = model.ModelParams().to_array()
    omega0, _, _ = model.steady_state(14.0, 25.0, 8.2, prm)
    drop = PressureEvent("drop", 2.0, 3.0, 0.2)
    paper = Scenario(name="paper-axle", duration_s=5.0, step_s=1e-3,
                     initial=InitialState(14.0, omega0, 25.0, 8.2),
                     speed=SpeedProfile("constant", 14.0),
                     controller=Controller(5000.0, 2000.0, 0.0, "true", 240.0),
                     pressure_events=(drop,), noise=Noise(level=0.0),
                     measurement=Measurement(period_s=1e-3))
    cfg = load_service_config(CONFIG_DIR / "paper-truck-virtual.yaml")
    ref = [r for r in BusSimulator(cfg, paper, background=False).truth_rows()
           if r.location == 0x10]
    # the controller's torque is the axle's: twice the gains and the limit
    whole = dataclasses.replace(paper, vehicle=str(truck),
                                controller=Controller(10000.0, 4000.0, 0.0, "true", 480.0))
    _, rows = _truth(truck, whole, codec)
    got = rows[0x00]
    assert len(got) == len(ref) == 50
    for r, g in zip(ref, got):
        assert g.t_s == r.t_s
        np.testing.assert_allclose([g.v_mps, g.omega_radps, g.temperature_degc,
                                    g.pressure_kpa, g.radius_m],
                                   [r.v_mps, r.omega_radps, r.temperature_degc,
                                    r.pressure_kpa, r.radius_m], rtol=1e-9)
        # the PID reads v - ref ~ 0: its torque carries kp times v's last bits
        assert g.torque_nm == pytest.approx(r.torque_nm, abs=5000.0 * 1e-8 * 14.0)


@pytest.mark.parametrize("name", ["tractor-4x2-30min", "tractor-4x2-30min-paper-ar",
                                  "tractor-trailer-30min", "tractor-trailer-diffusion-30min"])
def test_the_truck_scenarios_load_and_name_real_tires(codec, name):
    sc = load_scenario(CONFIG_DIR / "scenarios" / f"{name}.yaml")
    sim = VehicleSimulator(load_vehicle(sc.vehicle), sc, codec)
    a_r = 0.3 if name.endswith("paper-ar") else 0.015
    assert sim.layout.params.radius_pressure_pct_per_pct == a_r
    assert sim.duration_s == 1800.0
    assert any(sim.tire_events)


def test_an_event_on_a_tire_the_truck_lacks_is_one_clear_error(codec):
    sc = _scenario(TRACTOR, 1.0, events=[TireEvent(tires=(0x22,), kind="step")])
    with pytest.raises(ConfigError, match="no tire at location 0x22"):
        VehicleSimulator(load_vehicle(TRACTOR), sc, codec)
