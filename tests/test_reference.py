"""The wheel-based speed reference corrected for its own wheels' slip (tirevs.engine.reference)
and the calibration's learning that skips what the bus does not explain, on short simulated
drives of the 4x2 tractor (configs/trucks/tractor-4x2.yaml) at the paper's a_R = 0.3."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tirevs.config import CONFIG_DIR, load_service_config
from tirevs.engine.engine import Engine
from tirevs.engine.kernel import Stop
from tirevs.j1939.codec import Codec
from tirevs.sim import load_scenario
from tirevs.sim.scenario import BrakeApplications, GradeProfile
from tirevs.sim.vehicle import load_vehicle
from tirevs.sim.vehicle_traffic import VehicleSimulator

pytestmark = pytest.mark.timeout(120)

CONFIGS = CONFIG_DIR.parent / "configs"
DBC = CONFIG_DIR.parent / "dbc"
A_R = 0.3
#: the grade begins here [m] (20 m/s: after 180 s, the wheels calibrated) and is 4 % from
#: GRADE_AT_M + 400 m
GRADE_AT_M = 3600.0


def _scenario(duration_s: float, **changes):
    sc = load_scenario(CONFIGS / "scenarios" / "tractor-4x2-realdrive-nominal.yaml")
    return sc.with_changes(duration_s=duration_s, speed=dataclasses.replace(
        sc.speed, points=((0.0, 20.0), (duration_s, 20.0))), initial=dataclasses.replace(
        sc.initial, v_mps=20.0), plant={**sc.plant, "radius_pressure_pct_per_pct": A_R},
        gnss_outages=(), payload_factor=1.0, **changes)


def _config(**calibration):
    cfg = load_service_config(CONFIGS / "tractor-4x2-sim.yaml")
    wheels = tuple(dataclasses.replace(w, truck_overrides={
        **w.truck_overrides, "radius_pressure_pct_per_pct": A_R}) for w in cfg.wheels)
    return dataclasses.replace(
        cfg, wheels=wheels, gating=dataclasses.replace(cfg.gating, enabled=False),
        calibration=dataclasses.replace(cfg.calibration, learn_time_s=60.0, **calibration))


def _drive(scenario):
    codec = Codec.from_files(DBC / "tirevs-inputs.dbc", DBC / "tirevs-outputs.dbc")
    sim = VehicleSimulator(load_vehicle(scenario.vehicle), scenario, codec, background=False)
    truth: dict[int, dict[float, float]] = {}

    def on_truth(r):
        truth.setdefault(r.location, {})[round(r.t_s, 1)] = r.pressure_kpa
    frames = list(sim.frames(on_truth))
    t = np.array([f[0] for f in frames])
    arb = np.array([f[1] for f in frames], dtype=np.uint32)
    length = np.array([len(f[2]) for f in frames], dtype=np.uint8)
    payload = np.array([int.from_bytes(f[2], "little") for f in frames], dtype=np.uint64)
    return (t, arb, length, payload), truth


def _errors(engine: Engine, frames, truth) -> dict[float, float]:
    """Bus time (whole seconds) -> the mean relative pressure error of the valid estimates (all wheels)."""
    t, arb, length, payload = frames
    k, out, next_s = 0, {}, -math.inf
    while k < len(t):
        k, why = engine.ingest(t, arb, length, payload, k, polls=True)
        if why == Stop.POLL:
            now = float(t[k - 1])
            engine.poll(now)
            if now >= next_s:
                next_s = now + 1.0
                tt = round(now, 1)
                e = [r.estimate.pressure_pa / 1000.0 / truth[r.location][tt] - 1.0
                     for r in engine.report(now) if r.valid and tt in truth[r.location]]
                if e:
                    out[round(now)] = float(np.mean(e))
    return out


def _drive_on(grade: GradeProfile):
    return _drive(_scenario(280.0, brakes=BrakeApplications(), shifting=False,
                            retarder=False, grade=grade))


@pytest.fixture(scope="module")
def drives():
    """The same drive flat and with a 4 % grade from GRADE_AT_M."""
    return (_drive_on(GradeProfile()),
            _drive_on(GradeProfile(((0.0, 0.0), (GRADE_AT_M, 0.0),
                                    (GRADE_AT_M + 400.0, 4.0)))))


def _grade_effect(drives, **calibration) -> float:
    """The common pressure error on the 4 % grade minus the flat drive's at the same time
    [%] (the tires warm alike on both)."""
    t_grade = GRADE_AT_M / 20.0
    flat, up = (_errors(Engine(_config(**calibration)), *d) for d in drives)
    both = [t for t in up if t_grade + 40.0 <= t < t_grade + 80.0 and t in flat]
    assert len(both) > 30
    return 100.0 * float(np.mean([up[t] - flat[t] for t in both]))


def _real_tire(cfg):
    """The configuration at a real truck tire's a_R 0.015."""
    return dataclasses.replace(cfg, wheels=tuple(dataclasses.replace(w, truck_overrides={
        **w.truck_overrides, "radius_pressure_pct_per_pct": 0.015}) for w in cfg.wheels))


def test_the_reference_tires_grow_at_the_vehicles_speed_not_their_own():
    """The reference wheels' radius grows with speed (b_R, 0.04 % per km/h): at the speed
    the wheels' estimators get, the vehicle's. At CCVS1's own, which carries the drive
    slip, +1 % of slip on a 4 % grade made 0.04 %/(km/h) x 72 km/h x 1 % = 3e-4 of radius,
    -2 % of pressure on every wheel at a_R 0.015 (4x2 drive 0: 1.87 % -> 1.05 % cruise
    error when fixed). Same drive flat and on the grade, tracking off."""
    drives = []
    for grade in (GradeProfile(), GradeProfile(((0.0, 0.0), (GRADE_AT_M, 0.0),
                                                (GRADE_AT_M + 400.0, 4.0)))):
        sc = _scenario(280.0, brakes=BrakeApplications(), shifting=False, retarder=False,
                       grade=grade)
        drives.append(_drive(sc.with_changes(plant={**sc.plant,
                                                    "radius_pressure_pct_per_pct": 0.015})))
    t_grade = GRADE_AT_M / 20.0
    flat, up = (_errors(Engine(_real_tire(_config(tracking_tau_s=1e6))), *d) for d in drives)
    both = [t for t in up if t_grade + 40.0 <= t < t_grade + 80.0 and t in flat]
    assert len(both) > 30
    effect = 100.0 * float(np.mean([up[t] - flat[t] for t in both]))
    assert abs(effect) < 0.6, f"{effect:+.2f} % of pressure on the grade"


def test_the_drive_slip_a_grade_puts_in_ccvs1_is_not_a_pressure_change(drives):
    """CCVS1 is the drive axle's wheel speed: on +4 % its tires slip ~1 % more, which
    without the correction reads as ~3 % more pressure on every wheel at a_R 0.3 (the
    tracking held off and the gates off, so that nothing else hides it; the payload the
    config's, as the correction's slip model takes it)."""
    on = _grade_effect(drives, tracking_tau_s=1e6)
    off = _grade_effect(drives, tracking_tau_s=1e6, wheel_reference=False)
    assert off > 2.0, f"without the correction: {off:+.2f} %"
    assert abs(on) < 0.5, f"with the correction: {on:+.2f} %"


def _learnt_scales(frames, truth) -> list[float]:
    """Per wheel, its learnt scale (nan: still learning) at the drive's end."""
    cfg = _config()
    engine = Engine(dataclasses.replace(cfg, gating=dataclasses.replace(cfg.gating,
                                                                        enabled=True)))
    _errors(engine, frames, truth)
    cal = engine.calibration.status()
    return [w["v_scale"] * cal["common_scale"] if w["state"] == "calibrated" else math.nan
            for w in cal["wheels"]]


def test_learning_skips_what_the_retarder_does_to_the_wheels(drives, monkeypatch):
    """A -4 % downhill held by the retarder (its torque is not EEC1's; ERC1 says it acts)
    and braked now and then: the wheels do not learn from it (they still learn after
    280 s); learning through those holds (LEARN_SPOILERS empty: as before) ends with
    scales 0.1-0.25 % (0.3-0.8 % of pressure) from the flat drive's."""
    from tirevs.engine import calibration
    flat = _learnt_scales(*drives[0])
    assert all(math.isfinite(x) for x in flat)
    down = _drive(_scenario(280.0, brakes=BrakeApplications(
        applications_per_hour=360.0, seed=5, duration_s=(2.0, 4.0), decel_mps2=(0.5, 1.0),
        min_speed_mps=8.0), shifting=False, retarder=True,
        grade=GradeProfile(((0.0, -4.0),))))
    assert all(math.isnan(x) for x in _learnt_scales(*down))
    monkeypatch.setattr(calibration, "LEARN_SPOILERS", frozenset())
    through = _learnt_scales(*down)
    dev = [abs(a / b - 1.0) for a, b in zip(through, flat)]
    assert max(dev) > 0.0015, dev  # 0.5 % of pressure at a_R 0.3


def test_the_reference_wheels_are_the_first_driven_axles_and_only_for_a_wheel_reference():
    from tirevs.engine.reference import reference_wheels
    cfg = _config()
    names = lambda c: [wh.cfg.name for wh in reference_wheels(c, Engine(c).wheels)]
    assert names(cfg) == ["drive-left", "drive-right"]
    assert names(dataclasses.replace(cfg, speed_reference="EBC2.front_axle_mps")) == \
        ["steer-left", "steer-right"]
    assert names(dataclasses.replace(cfg, speed_reference="VDS.gnss_speed_mps")) == []
    assert names(_config(wheel_reference=False)) == []
    ekf = dataclasses.replace(cfg, estimator=dataclasses.replace(cfg.estimator, name="ekf"))
    assert names(ekf) == []


def test_the_grade_holds_the_wheels_only_while_the_reference_is_not_corrected():
    from tirevs.engine.gates import Gate
    from tirevs.engine.gating import wheel_gates
    grade = 1 << Gate.GRADE

    def gates(**calibration):
        cfg = _config(**calibration)
        return wheel_gates(dataclasses.replace(cfg, gating=dataclasses.replace(
            cfg.gating, enabled=True)))
    assert not any(g & grade for g in gates())
    assert all(g & grade for g in gates(wheel_reference=False))


def _mean_error(engine: Engine, drive, since_s: float) -> float:
    errors = _errors(engine, *drive)
    return 100.0 * float(np.mean([e for t, e in errors.items() if t >= since_s]))


def test_the_reference_tires_warming_is_fed_forward(drives, monkeypatch):
    """From cold tires at 20 m/s the drive tires warm ~1 K/min and CCVS1 (their speed) reads
    lower and lower: the common tracking alone lags it (its 30 s time constant on a ramp);
    fed forward by the thermal model the common error is smaller."""
    from tirevs.engine.reference import WheelReference
    fed = _mean_error(Engine(_config()), drives[0], 200.0)
    plain = WheelReference.update
    monkeypatch.setattr(WheelReference, "update", lambda self, v, warm, torque, scales: plain(
        self, v, [(cold, cold, temp) for _, cold, temp in warm], torque, scales))
    lagged = _mean_error(Engine(_config()), drives[0], 200.0)
    assert abs(fed) < 0.5 * abs(lagged), (fed, lagged)


@pytest.fixture(scope="module")
def hilly_heavy():
    """The 4x2 with its payload 30 % over the config's on +-4 % grades."""
    pts = ((0.0, 0.0), (1000.0, 0.0), (1400.0, 4.0), (2400.0, 4.0), (2800.0, 0.0),
           (3800.0, 0.0), (4200.0, -4.0), (5200.0, -4.0), (5600.0, 0.0), (6600.0, 0.0),
           (7000.0, 4.0), (8000.0, 4.0), (8400.0, 0.0))
    sc = _scenario(440.0, brakes=BrakeApplications(), shifting=False, retarder=False,
                   grade=GradeProfile(pts))
    return _drive(sc.with_changes(payload_factor=1.3))


def test_the_drive_axles_load_is_learnt_from_its_slip(hilly_heavy, monkeypatch):
    """The drive ends' radius against the free steer wheels' on the grades: the load 1.3x
    the config's within 0.15, and the pressure error smaller than without learning it (its
    thermal model (11) at the config's load is colder than the tires)."""
    from tirevs.engine import reference
    engine = Engine(_config())
    learnt = _mean_error(engine, hilly_heavy, 300.0)
    assert abs(engine.calibration.reference.load - 1.3) < 0.15
    monkeypatch.setattr(reference, "LOAD_MIN_S", math.inf)
    engine = Engine(_config())
    config_load = _mean_error(engine, hilly_heavy, 300.0)
    assert engine.calibration.reference.load == 1.0
    assert abs(learnt) < abs(config_load), (learnt, config_load)


def test_the_load_is_learnt_while_the_wheels_learn_and_drives_their_slip(hilly_heavy):
    """The load needs no calibrated wheel (a real drive takes 1000-1700 s to calibrate, the
    thermal model at the config's load all that time): with learning longer than the drive
    it is learnt all the same, from the radius mismatch the learning loop has not yet
    taken; and it goes into the driven wheels' slip (their estimators' F_z), the regression
    still finding the true load (not the part left over after it)."""
    from tirevs.model import I_FZ
    cfg = _config()
    engine = Engine(dataclasses.replace(cfg, calibration=dataclasses.replace(
        cfg.calibration, learn_time_s=1000.0)))
    _errors(engine, *hilly_heavy)
    cal = engine.calibration
    assert not any(c.calibrated for c in cal.cal)
    assert abs(cal.reference.load - 1.3) < 0.1, cal.reference.load
    for wh in engine.wheels.wheels:
        assert engine.wheels.bank.params[wh.index, I_FZ] == pytest.approx(
            wh.prm[I_FZ] * cal.reference.load)


@pytest.mark.parametrize("grade_pct", [0.0, 4.0])
def test_a_first_start_waits_for_the_seed_instead_of_diverging(grade_pct):
    """No checkpoint, CCVS1 2.5 % off and a_R 0.015 (a real tire): started on the reference
    as it comes, every estimator would read 2.5 % / 0.015 = 170 % of pressure, pin at its
    bound and restart over and over (100-600 times per wheel before its seed). A wheel now
    waits, "calibrating", for its seed (10 s of steady driving) and starts on the seeded
    scale, the reference factor from its reference wheels' model at their warm reference.
    Seeded on a 4 % grade, the drive wheels' slip (~1.5 %, 100 % of pressure) is in the
    seed: left to the learning loop, they diverged over and over and never learnt."""
    from tirevs.engine.report import Reason
    sc = _scenario(60.0, brakes=BrakeApplications(), shifting=False, retarder=False,
                   grade=GradeProfile(((0.0, grade_pct), (2000.0, grade_pct))))
    sc = sc.with_changes(plant={**sc.plant, "radius_pressure_pct_per_pct": 0.015})
    (t, arb, length, payload), _ = _drive(sc)
    cfg = _config()
    cfg = dataclasses.replace(cfg, wheels=tuple(dataclasses.replace(w, truck_overrides={
        **w.truck_overrides, "radius_pressure_pct_per_pct": 0.015}) for w in cfg.wheels))
    engine = Engine(cfg)
    k, first = 0, None
    while k < len(t):
        k, why = engine.ingest(t, arb, length, payload, k, polls=True)
        if why == Stop.POLL:
            now = float(t[k - 1])
            engine.poll(now)
            if first is None and now >= float(t[0]) + 2.0:
                first = {r.reason for r in engine.report(now)}
                _friction_is_off_the_torque(engine, t, arb, payload, k)
    assert first == {Reason.CALIBRATING}, first
    assert all(c.seeded for c in engine.calibration.cal)
    assert all(wh.started for wh in engine.wheels.wheels)
    assert engine.stats.resets == 0, engine.stats.resets


def _friction_is_off_the_torque(engine: Engine, t, arb, payload, k: int) -> None:
    """While a wheel waits, its frames take the Python path: EEC3's friction (a context-only
    PGN) must come off EEC1's torque there too (it was dropped: the torque 8-10 % of the
    engine's high, and the gates blind, until every wheel had started)."""
    from framegen import EEC1
    from gatekit import EEC3

    assert engine.wheels.waiting
    pgn = (arb[:k] >> 8) & 0x3FFFF
    last = {p: int(payload[np.flatnonzero(pgn == p)[-1]]).to_bytes(8, "little")
            for p in (0xF004, 0xFEDF)}
    d = EEC1.decode(last[0xF004])
    friction = EEC3.decode(last[0xFEDF])["NominalFrictionPercentTorque"]
    gross = d["ActualEnginePercentTorque"]  # whole percent, SPN 4154 not available
    assert friction > 0.0
    assert engine.inputs.input("torque_pct") == pytest.approx(gross - friction, abs=1e-9)


def test_a_torque_transient_holds_the_wheels_against_the_wheel_based_reference():
    """The reference's slip is taken from the torque every 0.1 s, in steady state: after a
    brake release the torque swings by 1-2 kN m within a second and that slip lags it (on
    the 4x2's real drives at a_R 0.015 the speed the wheels got read +1.5 % of pressure at
    1000-3000 N m/s, +19 % beyond). While the bus's wheel torque moves faster than
    ``gating.torque_rate_nm_per_s`` every wheel is held ("held: torque changing"); in a
    steady cruise, EEC1's whole-percent steps hold nothing."""
    from tirevs.engine.gates import Gate
    sc = _scenario(150.0, shifting=False, retarder=False, grade=GradeProfile())
    (t, arb, length, payload), _ = _drive(sc)
    cfg = _config()
    engine = Engine(dataclasses.replace(cfg, gating=dataclasses.replace(cfg.gating,
                                                                        enabled=True)))
    k, rows = 0, []
    while k < len(t):
        k, why = engine.ingest(t, arb, length, payload, k, polls=True)
        if why == Stop.POLL:
            now = float(t[k - 1])
            engine.poll(now)
            rows.append((now - float(t[0]), engine.inputs.gate_holding(0, now)))
    times = np.array([r[0] for r in rows])
    reasons = [r[1] for r in rows]
    brake = times[[r == Gate.BRAKE for r in reasons]]
    change = times[[r == Gate.TORQUE_CHANGE for r in reasons]]
    assert brake.size and change.size
    since = np.array([x - brake[brake <= x].max() if (brake <= x).any() else np.inf
                      for x in times])
    # the transients follow the brake releases (the brake holds 1 s after it releases)
    late = change[since[np.searchsorted(times, change)] > 8.0]
    assert late.size <= 0.02 * change.size, late
    steady = (since > 8.0) & (times > 20.0)
    held = np.array([r == Gate.TORQUE_CHANGE for r in reasons])
    assert held[steady].mean() < 0.01


def test_the_factor_is_taken_ahead_of_its_lag_behind_the_torque(monkeypatch):
    """After each brake release the torque decays over seconds and the drive slip with it;
    the factor, taken every 0.1 s and applied until the next update, lags it and every
    wheel reads low (1-2 % of pressure at a_R 0.015 on the real drives). Taken ahead by
    half an update (FACTOR_LEAD) the bias in the 2-8 s after the releases is gone."""
    from tirevs.engine import reference
    from tirevs.engine.gates import Gate
    sc = _scenario(300.0, shifting=False, retarder=False, grade=GradeProfile())
    frames, truth = _drive(sc.with_changes(plant={**sc.plant,
                                                  "radius_pressure_pct_per_pct": 0.015}))

    def after_releases(lead: float) -> float:
        monkeypatch.setattr(reference, "FACTOR_LEAD", lead)
        cfg = _real_tire(_config())
        engine = Engine(dataclasses.replace(cfg, gating=dataclasses.replace(cfg.gating,
                                                                            enabled=True)))
        t, arb, length, payload = frames
        k, last_brake, errs = 0, -math.inf, []
        while k < len(t):
            k, why = engine.ingest(t, arb, length, payload, k, polls=True)
            if why != Stop.POLL:
                continue
            now = float(t[k - 1])
            engine.poll(now)
            if engine.inputs.gate_holding(0, now) == Gate.BRAKE:
                last_brake = now
            tt = round(now, 1)
            if 2.0 <= now - last_brake <= 8.0 and all(c.calibrated for c in
                                                      engine.calibration.cal):
                errs += [r.estimate.pressure_pa / 1000.0 / truth[r.location][tt] - 1.0
                         for r in engine.report(now) if tt in truth[r.location]]
        assert len(errs) > 500
        return 100.0 * float(np.mean(errs))

    # the mean over the decays: the lag's bias (-0.17 % here, a steady 20 m/s with 200
    # brake applications an hour; the real drives' shifts and grades swing more)
    ahead, lagged = after_releases(0.5), after_releases(0.0)
    assert lagged < -0.1 and abs(ahead) < 0.3 * abs(lagged), (ahead, lagged)
