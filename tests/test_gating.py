"""Operating-condition gating (tirevs.engine.gates, gating.py): each gate holds the
estimators on its signal with its reason, the EEC3 friction comes off EEC1's torque, a bus
without context changes nothing, blind gates are reported, and a brake the engine does not
report ruins the EKF's temperature without gating and not with it."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from framegen import CCVS1, frames_from_sim
from gatekit import (
    EBC1,
    EEC3,
    ERC1,
    ETC1,
    ETC2,
    VDS,
    VDS_CTX,
    config,
    ebc1,
    eec1_offset,
    fid,
    merged,
    periodic,
    replay,
    with_ccvs1_switches,
)
from scenarios import short

from tirevs.config import load_service_config
from tirevs.engine.gating import gate_text
from tirevs.engine.report import Reason
from tirevs.errors import ConfigError
from tirevs.j1939.context import ContextTables
from tirevs.sim import PAPER_SCENARIO, simulate
from tirevs.sim.scenario import load_scenario
from tirevs.sim.vehicle_context import ContextCodec

pytestmark = pytest.mark.timeout(120)
DURATION_S = 40.0
WINDOW = (15.0, 20.0)


def inside(t):
    return WINDOW[0] <= t < WINDOW[1]


@pytest.fixture(scope="module")
def drive():
    """A 40 s paper drive (CCVS1 with its switches released, as cantools writes them)."""
    r = simulate(short(load_scenario(PAPER_SCENARIO), duration_s=DURATION_S, period_s=0.02))
    return r, frames_from_sim(r)


@pytest.fixture(scope="module")
def plain(drive):
    return replay(config(), drive[1])[0]


def _arming():
    """EBC1 with nothing on: the bus of a real truck (the derived gates act)."""
    return periodic(EBC1, 0.1, DURATION_S, ebc1())


def _held_in_window(result, reason: Reason, hold_s: float):
    t, reasons, valid, temp, p = result
    during = (t > WINDOW[0] + 0.2) & (t < WINDOW[1])
    after = t > WINDOW[1] + hold_s + 0.3
    assert (reasons[during] == str(reason)).all(), set(reasons[during])
    assert valid[during].all()  # a held estimate is still valid
    # the held state: temperature and pressure stay as they were
    assert np.ptp(temp[during]) == 0.0 and np.ptp(p[during]) == 0.0
    assert str(reason) not in set(reasons[after])
    assert (reasons[after] == str(Reason.OK)).all()
    before = t < WINDOW[0]
    assert str(reason) not in set(reasons[before])


@pytest.mark.parametrize("name, stream, reason, hold", [
    ("ccvs1 brake switch", "switch_brake", Reason.HELD_BRAKE, 1.0),
    ("ccvs1 clutch switch", "switch_clutch", Reason.HELD_CLUTCH, 0.5),
    ("ebc1 brake pedal", "pedal", Reason.HELD_BRAKE, 1.0),
    ("ebc1 abs", "ABSActive", Reason.HELD_ABS, 1.0),
    ("ebc1 asr", "ASRBrakeControlActive", Reason.HELD_ABS, 1.0),
    ("etc1 shift", "shift", Reason.HELD_SHIFT, 0.5),
    ("etc1 driveline", "driveline", Reason.HELD_CLUTCH, 0.5),
    ("erc1 retarder", "retarder", Reason.HELD_RETARDER, 1.0),
    ("vds pitch", "pitch", Reason.HELD_GRADE, 2.0),
])
def test_each_gate_holds_on_its_signal(drive, name, stream, reason, hold):
    frames = drive[1]
    if stream == "switch_brake":
        frames = with_ccvs1_switches(frames, brake=inside)
    elif stream == "switch_clutch":
        frames = with_ccvs1_switches(frames, clutch=inside)
    elif stream == "pedal":
        frames = merged(frames, periodic(EBC1, 0.1, DURATION_S,
                                         ebc1(pedal=lambda t: 20.0 if inside(t) else 0.0)))
    elif stream in ("ABSActive", "ASRBrakeControlActive"):
        frames = merged(frames, periodic(EBC1, 0.1, DURATION_S, ebc1(inside, stream)))
    elif stream in ("shift", "driveline"):
        def etc1(t):
            on = inside(t)
            return {"TransDrivelineEngaged": 0 if on and stream == "driveline" else 1,
                    "TransShiftInProcess": 1 if on and stream == "shift" else 0,
                    "TransOutputShaftSpeed": 1000.0, "TransInputShaftSpeed": 1000.0}
        frames = merged(frames, periodic(ETC1, 0.01, DURATION_S, etc1, phase=0.0023))
    elif stream == "retarder":
        frames = merged(frames, periodic(ERC1, 0.1, DURATION_S, lambda t: {
            "ActualRetarderPercentTorque": -30.0 if inside(t) else 0.0}))
    elif stream == "pitch":  # 3 degrees nose up: a 5 % grade
        frames = merged(frames, periodic(VDS, 1.0, DURATION_S, lambda t: {
            "NavigationBasedVehicleSpeed": 50.0, "Pitch": 3.0 if inside(t) else 0.0},
            phase=0.05))
    result, eng = replay(config(), frames)
    _held_in_window(result, reason, hold)
    assert eng.stats.resets == 0


@pytest.mark.parametrize("estimator", ["corrected", "ekf-mass"])
def test_the_brake_holds_every_quarter_car_estimator(drive, estimator):
    """Not only the EKF: the corrected SMO and the EKF with the load learnt online keep their
    temperature and pressure (and the load) while the brake switch is on."""
    frames = with_ccvs1_switches(drive[1], brake=inside)
    result, eng = replay(config(estimator={"name": estimator}), frames)
    _held_in_window(result, Reason.HELD_BRAKE, 1.0)
    assert eng.stats.resets == 0


def test_grade_from_altitude_without_pitch(drive):
    """A 5 % climb in VDS altitude (pitch not available) holds; the flat does not."""
    r = drive[0]

    def vds(t):
        k = min(np.searchsorted(r.t, t), len(r.t) - 1)
        x = float(np.trapezoid(r.v[:k + 1], r.t[:k + 1]))  # distance [m]
        x0 = float(np.trapezoid(r.v[:np.searchsorted(r.t, WINDOW[0]) + 1],
                                r.t[:np.searchsorted(r.t, WINDOW[0]) + 1]))
        alt = 100.0 + 0.05 * max(0.0, x - x0) if t < WINDOW[1] else \
            100.0 + 0.05 * (float(np.trapezoid(
                r.v[:np.searchsorted(r.t, WINDOW[1]) + 1],
                r.t[:np.searchsorted(r.t, WINDOW[1]) + 1])) - x0)
        return alt

    raw = periodic(VDS, 0.1, DURATION_S, lambda t: {"NavigationBasedVehicleSpeed": 50.0,
                                                    "Pitch": 0.0}, phase=0.05)
    # the inputs' speed and pitch (pitch not available), the context's altitude
    ctx = [(t, arb, data[:4] + b"\xff\xff" + VDS_CTX.encode({"Altitude": vds(t)})[6:8])
           for t, arb, data in raw]
    result, _ = replay(config(), merged(drive[1], _arming(), ctx))
    t, reasons = result[0], result[1]
    held = t[reasons == str(Reason.HELD_GRADE)]
    # a verdict per 100 m of distance (7 s at 14 m/s): the climb's comes after it, and the
    # next (flat) one up to 7 s later, then the 2 s hold
    assert held.size > 0 and held.min() > WINDOW[0] and held.max() < WINDOW[1] + 8.0 + 3.0
    assert str(Reason.HELD_GRADE) not in set(reasons[t < WINDOW[0]])


def test_low_speed_and_gear_change_act_once_armed(drive):
    frames = [(t, arb, CCVS1.encode({"WheelBasedVehicleSpeed": 3.0 if inside(t) else
                                     CCVS1.decode(data)["WheelBasedVehicleSpeed"]}))
              if arb == fid(CCVS1) else (t, arb, data) for t, arb, data in drive[1]]
    # (the step to 3 km/h and back is a deceleration no torque explains: the torque balance
    # would hold after it; left out here)
    isolated = config(gating={"balance_mps2": 100.0})
    result, _ = replay(isolated, merged(frames, _arming()))
    _held_in_window(result, Reason.HELD_LOW_SPEED, 1.0)
    # without a context message the same frames hold nothing (the paper's bus)
    t, reasons = replay(config(), frames)[0][:2]
    assert not any(x.startswith("held") for x in set(reasons))
    # one ETC2 frame with another ratio: a gear change held for 0.5 s after it
    frames = [(t, arb, ETC2.encode({"TransActualGearRatio": 1.5, "TransCurrentGear": 11}))
              if arb == fid(ETC2) and abs(t - 15.003) < 0.05 else (t, arb, data)
              for t, arb, data in drive[1]]
    t, reasons = replay(config(), merged(frames, _arming()))[0][:2]
    held = t[reasons == str(Reason.HELD_GEAR_CHANGE)]
    assert held.size and 15.0 <= held.min() and held.max() < 15.2 + 0.6


def test_torque_balance_holds_without_a_grade_source(drive):
    """The torque chain five times the truth (an unreported brake, a grade): the torque
    balance does not close; held once a context message arms it, never before."""
    cfg = config(torque={"engine_reference_torque_nm": 2000.0})
    late = periodic(EBC1, 0.1, DURATION_S, ebc1(), t0=WINDOW[0])
    t, reasons = replay(cfg, merged(drive[1], late))[0][:2]
    assert str(Reason.HELD_TORQUE_BALANCE) not in set(reasons[t < WINDOW[0]])
    late_held = reasons[t > WINDOW[0] + 3.0]
    assert (late_held == str(Reason.HELD_TORQUE_BALANCE)).mean() > 0.8
    # the true torque chain closes the balance: nothing held
    t, reasons = replay(config(), merged(drive[1], _arming()))[0][:2]
    assert str(Reason.HELD_TORQUE_BALANCE) not in set(reasons)


def test_friction_comes_off_the_torque(drive):
    frames = merged(drive[1], periodic(EEC3, 0.25, DURATION_S, lambda t: {
        "NominalFrictionPercentTorque": 10.0}))
    _, eng = replay(config(), frames[:2000])
    last_eec1 = [data for t, arb, data in frames[:2000] if arb == 0x0CF00400][-1]
    from framegen import EEC1
    d = EEC1.decode(last_eec1)
    gross = d["ActualEnginePercentTorque"] + d["ActualEnginePercentTorqueHighRes"]
    assert eng.inputs.input("torque_pct") == pytest.approx(gross - 10.0, abs=1e-9)


def test_no_context_leaves_outputs_identical(drive, plain):
    """No context DBC, gating off, or the context DBC with no context frame on the bus:
    the same estimates bit for bit."""
    cfg = load_service_config(config().source)
    for other in (dataclasses.replace(cfg, dbc=dataclasses.replace(cfg.dbc, context=())),
                  config(gating={"enabled": False})):
        result = replay(other, drive[1])[0]
        for a, b in zip(plain, result):
            assert np.array_equal(a, b)


def test_blind_gates_are_reported(drive):
    frames = merged(drive[1], periodic(EBC1, 0.1, DURATION_S, ebc1()))
    _, eng = replay(config(), frames)
    gates = eng.gate_summary()
    assert not gates["brake"]["blind"] and not gates["abs"]["blind"]
    assert not gates["clutch"]["blind"]  # CCVS1's switch
    assert gates["shift"]["blind"] and gates["retarder"]["blind"]
    text = gate_text(gates)
    assert "blind" in text and "shift" in text.split("blind")[1]
    # tirevs health prints the same line from the status file's health document
    from tirevs.daemon.health import gate_lines
    assert gate_lines({"health": {"gates": gates}}) == [text]
    assert gate_lines({"health": {}}) == []
    _, eng = replay(config(gating={"enabled": False}), frames)
    assert eng.gate_summary() == {}


def test_an_unreported_brake_ruins_the_temperature_without_gating():
    """EEC1 reports 50 % more torque than the wheels get for 30 s (a brake the engine does
    not know of), with the CCVS1 brake switch on: without gating the EKF's temperature
    leaves the physical region (the estimator is reset); with it, it stays within 12 degC
    of the truth and the pressure within 1 %."""
    r = simulate(short(load_scenario(PAPER_SCENARIO), duration_s=80.0, period_s=0.02))
    window = (20.0, 50.0)
    frames = with_ccvs1_switches(eec1_offset(frames_from_sim(r), window, 50),
                                 brake=lambda t: window[0] <= t < window[1])
    out = {}
    for gating in (False, True):
        (t, _, valid, temp, p), eng = replay(config(gating={"enabled": gating}),
                                                   frames)
        truth_t = np.interp(t, r.t, r.temperature)
        truth_p = np.interp(t, r.t, r.pressure) * 100.0
        out[gating] = (np.abs(temp[valid] - truth_t[valid]).max(),
                       np.abs(p[valid] / truth_p[valid] - 1.0).max(), eng.stats.resets,
                       temp[valid].min())
    _, p_off, resets_off, t_min_off = out[False]
    err_on, p_on, resets_on, _ = out[True]
    assert resets_off > 0 and t_min_off < -50.0  # left [-60, 200] degC: reset
    assert resets_on == 0 and err_on < 12.0 and p_on < 0.01
    assert p_off > p_on


def test_gating_config_errors_name_the_key(tmp_path):
    cfg = config()
    data = yaml.safe_load(Path(cfg.source).read_text())
    data["truck"] = str(cfg.resolve(cfg.truck))
    data["dbc"] = {"inputs": [str(cfg.resolve(p)) for p in cfg.dbc.inputs],
                   "outputs": [str(cfg.resolve(p)) for p in cfg.dbc.outputs],
                   "context": [str(cfg.resolve(p)) for p in cfg.dbc.context]}
    data["gating"] = {"brake_hold_s": -1.0}
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=r"gating\.brake_hold_s: must be >= 0"):
        load_service_config(path)
    data["gating"] = {"brake_hold": 1.0}
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=r"gating\.brake_hold"):
        load_service_config(path)
    data["gating"] = {}
    data["dbc"]["context"] = [str(tmp_path / "none.dbc")]
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=r"dbc\.context\[0\]: no such file"):
        load_service_config(path)


def test_context_tables_decode_what_the_simulator_encodes():
    tables = ContextTables.from_files()
    codec = ContextCodec.from_files()
    _, (shift, mask, vmax, _, scale, offset) = tables.field("ETC1", "TransOutputShaftSpeed")
    _, data = codec.encode("ETC1", [1, 0, 150.0, 100.0])
    raw = int.from_bytes(data, "little") >> shift & mask
    assert raw <= vmax and raw * scale + offset == pytest.approx(150.0, abs=scale)
    assert ContextTables.from_files([]).tables == {}
    assert math.isfinite(scale)


def test_replay_summary_lists_seen_and_blind_gates(drive, tmp_path):
    import subprocess
    import sys

    frames = merged(drive[1][:4000], periodic(EBC1, 0.1, 8.0, ebc1()))
    log = tmp_path / "ctx.log"
    log.write_text("".join(f"({1.7e9 + t:.6f}) vcan0 {arb:08X}#{data.hex().upper()}\n"
                           for t, arb, data in frames))
    out = subprocess.run([sys.executable, "-m", "tirevs", "replay", str(log), "--config",
                          str(config().source), "-o", str(tmp_path)], capture_output=True,
                         text=True, timeout=120, check=True).stdout
    line = [x for x in out.splitlines() if x.strip().startswith("gates:")]
    seen, blind = line[0].split("blind")
    assert "brake" in seen and "abs" in seen  # EBC1's ABS: the context frames reach it
    assert "shift" in blind and "retarder" in blind
