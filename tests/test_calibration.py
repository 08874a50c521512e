"""Calibration (tirevs.engine.calibration): learning each wheel's speed-reference scale after
a reset, tracking the reference's drift, the reset requests and their refusals, the status
and the checkpoint.

The learning is checked on a simulated 4x2 tractor whose CCVS1 is computed from the drive
axle 2.5 % high (tests/fixtures/calibration/), against the simulator's truth; the
tracking on synthetic steady drives of the paper's truck (its tires not heating, so that
radii and pressures hold) where a wheel's radius and the reference change at chosen times:
a radius change of x is a pressure change of x / a_R by eq. (12), a_R = 0.3.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import cantools
import numpy as np
import pytest

from tirevs.config import (
    CONFIG_DIR,
    CalibrationConfig,
    WheelConfig,
    load_service_config,
)
from tirevs.engine.calibration import Origin, Refusal
from tirevs.engine.checkpoint import (
    WheelCheckpoint,
    read_checkpoint,
    write_checkpoint,
)
from tirevs.engine.engine import Engine, Reason, Status
from tirevs.engine.kernel import Stop
from tirevs.engine.warning import NO_WARNING, UNDER
from tirevs.estimators.base import HEAD, PRESSURE
from tirevs.j1939.codec import Codec
from tirevs.sim import load_scenario
from tirevs.sim.vehicle import load_vehicle
from tirevs.sim.vehicle_traffic import VehicleSimulator

pytestmark = pytest.mark.timeout(300)

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "calibration"
DBC = CONFIG_DIR.parent / "dbc"
#: the drive axle's wheel ends and their tires (a dual each) on the simulated tractor
DRIVE_ENDS = {0x10: (0x10, 0x11), 0x13: (0x12, 0x13)}
BUS_TOOL = 0x17  # the workshop tool allowed to reset
_DB = cantools.database.load_file(str(DBC / "tirevs-inputs.dbc"))


# ------------------------------------------------------------------ the simulated tractor
def _frames(frames: list[tuple[float, int, bytes]]):
    t = np.array([f[0] for f in frames])
    arb = np.array([f[1] for f in frames], dtype=np.uint32)
    length = np.array([len(f[2]) for f in frames], dtype=np.uint8)
    payload = np.array([int.from_bytes(f[2], "little") for f in frames], dtype=np.uint64)
    return t, arb, length, payload


@pytest.fixture(scope="module")
def tractor_drive():
    """The 20-minute drive's input frames (arrays) and truth ``{location: {t: (p, v)}}``."""
    codec = Codec.from_files(DBC / "tirevs-inputs.dbc", DBC / "tirevs-outputs.dbc")
    scenario = load_scenario(FIXTURES / "calib-drive-20min.yaml")
    sim = VehicleSimulator(load_vehicle(scenario.vehicle), scenario, codec, background=False)
    truth: dict[int, dict[float, tuple[float, float]]] = {}

    def on_truth(r):
        truth.setdefault(r.location, {})[round(r.t_s, 1)] = (r.pressure_kpa, r.v_mps)
    frames = list(sim.frames(on_truth))
    return _frames(frames), truth


def _replay(engine: Engine, frames, every_s: float = 1.0):
    """Run the frames through ``engine`` as replay does; the reports every ``every_s``."""
    t, arb, length, payload = frames
    k, out, next_s = 0, [], -math.inf
    while k < len(t):
        k, why = engine.ingest(t, arb, length, payload, k, polls=True)
        if why == Stop.POLL:
            now = float(t[k - 1])
            engine.poll(now)
            if now >= next_s:
                next_s = now + every_s
                out.append((now, engine.report(now)))
    return out


def _tractor_config(**calibration):
    cfg = load_service_config(FIXTURES / "calib-4x2-drive.yaml")
    return dataclasses.replace(cfg, calibration=dataclasses.replace(cfg.calibration,
                                                                    **calibration))


def _cruise_errors(reports, truth) -> dict[int, list[float]]:
    """Per wheel, |relative pressure error| of its valid estimates at cruise (truth speed
    steady to 0.02 m/s^2, above 40 km/h) against its pair's mean pressure: metric (19)."""
    ts = sorted(truth[0x10])
    v = np.array([truth[0x10][t][1] for t in ts])
    accel = dict(zip(ts, np.gradient(v, 0.1)))
    out: dict[int, list[float]] = {loc: [] for loc in DRIVE_ENDS}
    for now, rs in reports:
        t = round(now, 1)
        if t not in accel or abs(accel[t]) > 0.02 or truth[0x10][t][1] < 11.1:
            continue
        for r in rs:
            if r.valid:
                p = np.mean([truth[loc][t][0] for loc in DRIVE_ENDS[r.location]])
                out[r.location].append(abs(r.estimate.pressure_pa / 1000.0 / p - 1.0))
    return out


def test_learning_on_a_truck_with_a_biased_ccvs1_brings_each_wheel_within_1_percent(
        tractor_drive):
    frames, truth = tractor_drive
    engine = Engine(_tractor_config())
    reports = _replay(engine, frames)
    cal = engine.calibration.status()
    # calibrating (not valid, status CALIBRATING, no warning level) until learnt, then OK
    for loc in DRIVE_ENDS:
        reasons = [r.reason for _, rs in reports for r in rs if r.location == loc]
        first_ok = reasons.index(Reason.OK)
        assert set(reasons[:first_ok]) <= {Reason.WAITING, Reason.CALIBRATING}
        assert reasons.count(Reason.CALIBRATING) >= engine.config.calibration.learn_time_s
        assert set(reasons[first_ok:]) == {Reason.OK}
    early = [r for now, rs in reports for r in rs if r.reason is Reason.CALIBRATING]
    assert early and all(not r.valid and r.status is Status.CALIBRATING
                         and r.warning == 7 for r in early)
    assert [w["state"] for w in cal["wheels"]] == ["calibrated", "calibrated"]
    assert all(w["progress"] == 1.0 for w in cal["wheels"])
    # two wheels: no common-mode tracking (a median of two is their mean)
    assert cal["common_scale"] == 1.0 and cal["common_source"] == "none"
    assert engine.stats.warnings_raised == 0
    errors = _cruise_errors(reports, truth)
    for loc, e in errors.items():
        assert len(e) > 300
        assert np.mean(e) <= 0.01, f"{loc:#x}: metric (19) {100 * np.mean(e):.2f} %"
    # without calibration the biased reference is a pressure error several times larger
    off = _cruise_errors(_replay(Engine(_tractor_config(enabled=False)), frames), truth)
    assert min(np.mean(e) for e in off.values()) > 0.05


def test_the_calibration_survives_a_checkpoint_round_trip(tractor_drive, tmp_path):
    frames, _ = tractor_drive
    engine = Engine(_tractor_config())
    _replay(engine, frames, every_s=60.0)
    learnt = engine.calibration.status()
    path = tmp_path / "checkpoint.json"
    write_checkpoint(path, engine.checkpoint(), wall_time_s=1000.0, fp=engine.fingerprint)
    back = read_checkpoint(path, fp=engine.fingerprint, now_wall_s=1000.0, max_age_s=3600.0)
    fresh = Engine(_tractor_config())
    assert [w["state"] for w in fresh.calibration.status()["wheels"]] == ["learning"] * 2
    assert fresh.resume(back) == 2
    status = fresh.calibration.status()
    assert status["wheels"] == [dict(w, deviation={}) for w in learnt["wheels"]]
    np.testing.assert_array_equal(fresh.inputs.state.wheels["v_scale"],
                                  engine.inputs.state.wheels["v_scale"])
    # resumed calibrated: valid from the first complete inputs, no new learning
    reports = _replay(fresh, tuple(a[:20000] for a in frames), every_s=5.0)
    assert reports[-1][1][0].reason is Reason.OK
    # a checkpoint written before calibration existed still loads, and then the wheel learns
    doc = json.loads(path.read_text())
    for w in doc["wheels"]:
        for key in ("calibrated", "v_scale", "common_scale", "reference_kpa",
                    "calibrated_at_s", "abs_ratio"):
            del w[key]
    path.write_text(json.dumps(doc))
    old = read_checkpoint(path, fp=engine.fingerprint, now_wall_s=1000.0, max_age_s=3600.0)
    older = Engine(_tractor_config())
    assert older.resume(old) == 2
    assert [w["state"] for w in older.calibration.status()["wheels"]] == ["learning"] * 2


# ------------------------------------------------------------------ synthetic drives
KMH = 50.4  # the paper's truck holds it with 76 % torque (tests/framegen.py)
HRW_FIELDS = ("FrontLeftWheelSpeed", "FrontRightWheelSpeed", "RearLeftWheelSpeed",
              "RearRightWheelSpeed")


def _encode(name: str, **signals: float) -> tuple[int, bytes]:
    msg = _DB.get_message_by_name(name)
    return msg.frame_id & 0x1FFFFFFF, msg.encode({s.name: signals.get(s.name, 0)
                                                  for s in msg.signals})


def _synthetic(segments, *, t0: float = 0.0, vds: bool = True):
    """Frames of a steady drive at KMH in segments ``(duration_s, wheel factors (4), CCVS1
    factor)``: a wheel turning faster by a factor x has a radius smaller by x (a CCVS1
    factor 0: standing, no torque)."""
    frames = []
    t = t0
    for duration, wheels, ref in segments:
        hrw = _encode("HRW", **{f: KMH * w for f, w in zip(HRW_FIELDS, wheels)})
        eec1 = _encode("EEC1", ActualEnginePercentTorque=76.0 if ref else 0.0,
                       EngineSpeed=1200)
        ccvs1 = _encode("CCVS1", WheelBasedVehicleSpeed=KMH * ref)
        etc2 = _encode("ETC2", TransActualGearRatio=1.0, TransCurrentGear=12)
        vds_frame = _encode("VDS", NavigationBasedVehicleSpeed=KMH)
        for k in range(round(duration / 0.02)):
            tk = t + 0.02 * k
            frames += [(tk, *hrw), (tk + 0.001, *eec1)]
            if k % 5 == 0:
                frames += [(tk + 0.002, *ccvs1), (tk + 0.003, *etc2)]
            if vds and k % 50 == 0:
                frames.append((tk + 0.004, *vds_frame))
        t += duration
    return _frames(frames)


def _four_wheels(**calibration) -> Engine:
    cfg = load_service_config(CONFIG_DIR / "paper-truck-virtual.yaml")
    wheels = tuple(WheelConfig(name=n, location=loc, speed_signal=f"HRW.{s}_mps")
                   for n, loc, s in (("fl", 0x00, "front_left"), ("fr", 0x01, "front_right"),
                                     ("rl", 0x10, "rear_left"), ("rr", 0x11, "rear_right")))
    cal = CalibrationConfig(enabled=True, learn_time_s=60.0, tracking_tau_s=60.0,
                            reset_sources=(BUS_TOOL,), **calibration)
    return Engine(dataclasses.replace(cfg, wheels=wheels, calibration=cal,
                                      truck=str(FIXTURES / "paper-truck-no-heating.yaml")))


def _errors(engine: Engine) -> list[float]:
    """Per wheel, its pressure estimate against its reference at its temperature (the
    warning's loss, sign reversed)."""
    out = []
    for r in engine.report(engine.bus_time_s):
        assert r.valid, r.reason
        out.append(-r.loss_fraction)
    return out


LEARN = (400.0, (1.0,) * 4, 1.0)


def test_tracking_follows_a_reference_drift_and_keeps_a_single_wheel_loss_visible():
    engine = _four_wheels()
    _replay(engine, _synthetic([LEARN], vds=False))
    assert all(w["state"] == "calibrated" for w in engine.calibration.status()["wheels"])
    assert np.max(np.abs(_errors(engine))) < 0.01
    # the reference reads 1.5 % low: untracked, -5 % on every wheel; the median follows it
    _replay(engine, _synthetic([(600.0, (1.0,) * 4, 0.985)], t0=400.0, vds=False))
    status = engine.calibration.status()
    assert status["common_source"] == "median of the wheels"
    assert status["common_scale"] == pytest.approx(1 / 0.985, abs=0.002)
    assert np.max(np.abs(_errors(engine))) < 0.01
    # one wheel 6 % smaller (-20 % pressure): it stands out, the median does not follow it
    _replay(engine, _synthetic([(300.0, (1.0, 1.0, 1.06, 1.0), 0.985)], t0=1000.0,
                               vds=False))
    errors = _errors(engine)
    assert errors[2] < -0.15
    assert np.max(np.abs(np.delete(errors, 2))) < 0.015
    assert engine.calibration.status()["common_scale"] == pytest.approx(1 / 0.985, abs=0.003)
    dev = engine.calibration.status()["wheels"][2]["deviation"]
    assert dev["others"] < -0.15 and dev["axle"] < -0.15 and dev["diagonal"] < -0.15
    assert engine.report(engine.bus_time_s)[2].warning >= UNDER


def test_an_absolute_reference_sees_all_tires_losing_together():
    """CCVS1 from the wheels themselves: all radii 6 % smaller make it read 6 % high, so
    the wheels look unchanged against it; VDS (the truth here) shows the loss."""
    together = (600.0, (1.06,) * 4, 1.06)
    relative = _four_wheels()
    _replay(relative, _synthetic([LEARN, together]))
    # hidden from the relative method: the estimators see the speed 6 % high (its drag and
    # b_R move them a little), nothing near the -20 % the tires lost, and no warning
    assert np.min(_errors(relative)) > -0.05
    assert all(r.warning == NO_WARNING for r in relative.report(relative.bus_time_s))
    absolute = _four_wheels(absolute_reference="VDS.gnss_speed_mps")
    _replay(absolute, _synthetic([LEARN, together]))
    status = absolute.calibration.status()
    assert status["common_source"] == "VDS.gnss_speed_mps"
    assert status["common_scale"] == pytest.approx(1 / 1.06, abs=0.003)
    assert np.max(_errors(absolute)) < -0.15
    assert all(r.warning >= UNDER for r in absolute.report(absolute.bus_time_s))
    # in a tunnel (no VDS) the common scale holds
    _replay(absolute, _synthetic([(300.0, (1.06,) * 4, 1.0)], t0=1000.0, vds=False))
    assert absolute.calibration.status()["common_scale"] == pytest.approx(
        status["common_scale"], abs=1e-12)


# ------------------------------------------------------------------ reset requests
def _at(engine: Engine, kmh: float, t0: float, duration: float = 1.0) -> float:
    """Drive ``engine`` at ``kmh`` (all wheels, CCVS1) for ``duration``; returns the bus time
    after it."""
    f = kmh / KMH
    _replay(engine, _synthetic([(duration, (f,) * 4, f)], t0=t0, vds=False))
    return t0 + duration


def test_each_bus_reset_refusal_is_refused_counted_and_keeps_the_warning():
    engine = _four_wheels(min_reset_interval_s=60.0)
    cal = engine.calibration
    assert cal.request_reset(0.0, Origin.BUS, BUS_TOOL) is Refusal.SPEED_UNKNOWN
    t = _at(engine, 0.0, 1.0)
    assert cal.request_reset(t, Origin.BUS, 0x42) is Refusal.SOURCE
    assert cal.request_reset(t, Origin.BUS, None) is Refusal.SOURCE
    t = _at(engine, 20.0, t)
    assert cal.request_reset(t, Origin.BUS, BUS_TOOL) is Refusal.MOVING
    t = _at(engine, 0.0, t)
    assert cal.request_reset(t, Origin.BUS, BUS_TOOL) is None
    t = _at(engine, 0.0, t, 30.0)
    assert cal.request_reset(t, Origin.BUS, BUS_TOOL) is Refusal.RATE_LIMIT
    # a warning (here restored from a checkpoint, as after a restart) blocks every reset
    # but a forced command, and a refusal leaves it on
    engine.resume([WheelCheckpoint(0x10, 20.0, 6.0, 0.5, 0.05, UNDER)])
    t = _at(engine, 0.0, t, 31.0)
    assert cal.request_reset(t, Origin.BUS, BUS_TOOL) is Refusal.WARNING_ACTIVE
    assert cal.request_reset(t, Origin.COMMAND) is Refusal.WARNING_ACTIVE
    assert engine.wheels.wheels[2].monitor.level == UNDER
    status = cal.status()["resets"]
    assert status["refused"] == {"vehicle speed unknown": 1, "source not configured": 2,
                                 "vehicle moving": 1, "rate limit": 1, "warning active": 2}
    assert status["accepted"] == {"bus": 1}
    assert cal.request_reset(t, Origin.COMMAND, force=True,
                             reference_kpa={0x10: 800.0}) is None
    assert engine.wheels.wheels[2].monitor.level == NO_WARNING
    assert engine.wheels.wheels[2].monitor.reference_kpa == 800.0
    assert cal.status()["wheels"][2]["reference_kpa"] == 800.0
    assert cal.status()["resets"]["accepted"] == {"bus": 1, "command": 1}
    # a reference for a tire tirevs does not monitor is refused as a whole
    assert cal.request_reset(t, Origin.COMMAND,
                             reference_kpa={0x42: 800.0}) is Refusal.BAD_REFERENCE


def test_an_accepted_reset_learns_again_from_the_new_reference():
    engine = _four_wheels()
    _replay(engine, _synthetic([LEARN], vds=False))
    before = engine.inputs.state.wheels["v_scale"].copy()
    t = _at(engine, 0.0, engine.bus_time_s + 0.1, 2.0)
    assert engine.calibration.request_reset(t, Origin.BUS, BUS_TOOL,
                                            reference_kpa={0x00: 900.0}) is None
    assert [w["state"] for w in engine.calibration.status()["wheels"]] == ["learning"] * 4
    reports = _replay(engine, _synthetic([LEARN], t0=t, vds=False), every_s=10.0)
    reasons = [rs[0].reason for _, rs in reports]
    assert reasons[-1] is Reason.OK
    assert Reason.CALIBRATING in reasons[:reasons.index(Reason.OK)]
    # the front-left tire is now at 900 kPa by its new reference: same radius, so the
    # estimator's pressure is put there by a smaller scale (eq. (12): a_R 0.3)
    after = engine.inputs.state.wheels["v_scale"]
    assert after[0] / before[0] - 1.0 == pytest.approx(0.3 * (900.0 / 820.0 - 1.0), rel=0.2)
    np.testing.assert_allclose(after[1:], before[1:], rtol=2e-3)
    assert abs(_errors(engine)[0]) < 0.01


def test_calibration_off_leaves_the_scale_at_one_and_refuses_resets():
    cfg = load_service_config(CONFIG_DIR / "paper-truck-virtual.yaml")
    engine = Engine(cfg)
    assert not cfg.calibration.enabled
    reports = _replay(engine, _synthetic([(200.0, (1.0,) * 4, 1.0)], vds=False), 10.0)
    assert Reason.CALIBRATING not in {r.reason for _, rs in reports for r in rs}
    assert np.all(engine.inputs.state.wheels["v_scale"] == 1.0)
    assert engine.calibration.request_reset(engine.bus_time_s, Origin.COMMAND) \
        is Refusal.DISABLED


def test_a_calibrating_estimate_goes_out_as_not_available():
    """TIREVS_EST's status field has 2 bits: CALIBRATING (4) is sent as 3, not available,
    never as a code that means something else (4 & 3 would be 0, "ok")."""
    codec = Codec.from_files(DBC / "tirevs-inputs.dbc", DBC / "tirevs-outputs.dbc")
    arb, data = codec.encode_estimate(0x10, math.nan, math.nan, math.nan, math.nan,
                                      int(Status.CALIBRATING), 7, 1)
    assert codec.decode_output(arb, data, 0.0).values["status"] == Status.NOT_AVAILABLE
    assert Reason.CALIBRATING.status is Status.CALIBRATING


def test_a_wheel_restarted_after_a_divergence_keeps_the_thermal_models_temperature():
    """A driven wheel's estimator restarts from the ambient after a divergence; the radius
    estimator's temperature is the thermal model's alone, and the warning brings the
    reference to it, so the calibration restarts it again from its own thermal model (a
    dual end at 42 degC restarted at 15 degC read 8.6 % over-inflated for many minutes and
    hid a 20 % leak)."""
    cfg = load_service_config(CONFIG_DIR / "paper-truck-virtual.yaml")
    wheels = tuple(WheelConfig(name=n, location=loc, speed_signal=f"HRW.{s}_mps",
                               driven=driven)
                   for n, loc, s, driven in (("fl", 0x00, "front_left", False),
                                             ("fr", 0x01, "front_right", False),
                                             ("rl", 0x10, "rear_left", True),
                                             ("rr", 0x11, "rear_right", True)))
    cal = CalibrationConfig(enabled=True, learn_time_s=60.0, tracking_tau_s=60.0)
    engine = Engine(dataclasses.replace(
        cfg, wheels=wheels, calibration=cal,
        estimator=dataclasses.replace(cfg.estimator, name="radius")))
    ambient = cfg.estimator.ambient_temperature_degc
    _replay(engine, _synthetic([LEARN], vds=False))
    warm = [r.raw.temperature_degc for r in engine.report(engine.bus_time_s)]
    assert min(warm) > ambient + 3.0  # the tires warmed: the test can tell
    engine.wheels.bank.states[2, HEAD.x + PRESSURE] = 100.0  # out of the physical region
    _replay(engine, _synthetic([(10.0, (1.0,) * 4, 1.0)], t0=400.0, vds=False))
    rear_left = engine.wheels.wheels[2]
    assert 400.0 <= rear_left.diverged_at < 401.0
    reports = engine.report(engine.bus_time_s)
    assert reports[2].valid, reports[2].reason
    assert abs(reports[2].raw.temperature_degc - warm[2]) < 1.0
    assert abs(reports[2].loss_fraction - reports[3].loss_fraction) < 0.01
