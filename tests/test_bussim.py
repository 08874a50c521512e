"""The truck on the bus: plant physics, the traffic it sends, logs, truth and the bus sender.

Reference values: :func:`tirevs.sim.simulate` for the physics (the same RK4 of the same
equations, so agreement to float rounding), the DBC scaling for the frames (a noise-free
frame decodes to the truth within half a step), can.LogReader for the candump format.
"""

from __future__ import annotations

import csv
import dataclasses
import logging
import math
import re

import can
import numpy as np
import pytest

from tirevs import model
from tirevs.config import CONFIG_DIR, load_service_config
from tirevs.errors import ConfigError
from tirevs.j1939.codec import Codec, Ebc2Frame, Eec1Frame, Etc2Frame, HrwFrame
from tirevs.j1939.ids import (
    PGN_CCVS1,
    PGN_EBC2,
    PGN_EEC1,
    PGN_ETC2,
    PGN_HRW,
    PGN_TIRE1,
    PGN_TIRE2,
    PGN_TIREVS_EST,
    PGN_VDS,
    pgn_of,
)
from tirevs.logs.candump import DEFAULT_EPOCH_S, write_candump_log
from tirevs.sim import (
    BACKGROUND,
    TRUTH_COLUMNS,
    BusSimulator,
    PressureEvent,
    bus_scenario,
    max_stable_step_s,
    run_simulation,
    send_to_bus,
    simulate,
)
from tirevs.sim.scenario import Measurement, SpeedProfile
from tirevs.sim.truth import TruthRow

pytestmark = pytest.mark.timeout(60)

KMH = 1 / 3.6
HRW_HALF_STEP = 0.5 / 256 * KMH  # [m/s] half a step of 1/256 km/h
EBC2_HALF_STEP = 0.5 * 0.0625 * KMH  # [m/s] half a step of the relative speeds
RPM = 2 * math.pi / 60
INPUT_PGNS = {PGN_HRW: 0.02, PGN_EEC1: 0.02, PGN_EBC2: 0.1, PGN_CCVS1: 0.1, PGN_ETC2: 0.1,
              PGN_VDS: 1.0}


@pytest.fixture(scope="module")
def config():
    return load_service_config(CONFIG_DIR / "paper-truck-virtual.yaml")


@pytest.fixture(scope="module")
def codec(config):
    return Codec.from_files([config.resolve(p) for p in config.dbc.inputs],
                            [config.resolve(p) for p in config.dbc.outputs])


def one_wheel(config):
    return dataclasses.replace(config, wheels=config.wheels[:1])


def drive(paper_scenario, duration_s, *, step_s=1e-3, events=(), noise_level=None, **changes):
    sc = bus_scenario(paper_scenario, step_s=step_s, duration_s=duration_s)
    sc = dataclasses.replace(sc, pressure_events=tuple(events),
                             measurement=Measurement(period_s=0.1), **changes)
    if noise_level is not None:
        sc = dataclasses.replace(sc, noise=dataclasses.replace(sc.noise, level=noise_level))
    return sc


def truth_arrays(rows, location):
    mine = [r for r in rows if r.location == location]
    return {f.name: np.array([getattr(r, f.name) for r in mine])
            for f in dataclasses.fields(TruthRow)}


# --------------------------------------------------------------------------------------------
# Physics
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("step_s", [2e-4, 1e-3])
def test_one_wheel_is_the_papers_quarter_car(config, paper_scenario, step_s):
    # Same equations, same RK4, same controller and events as simulate(): only float rounding
    # differs (a few ulp per step; ~1e-16 observed), so 1e-9 leaves a wide margin.
    sc = drive(paper_scenario, 30.0 if step_s == 1e-3 else 12.0, step_s=step_s,
               events=[PressureEvent("drop", 5.0, 8.0, 0.2)])
    ref = simulate(sc)
    got = truth_arrays(BusSimulator(one_wheel(config), sc).truth_rows(), 0x10)
    n = len(got["t_s"])
    assert n == round(sc.duration_s / 0.1)
    np.testing.assert_allclose(got["t_s"], ref.t[:n], rtol=0, atol=1e-12)
    for name, expected in [("v_mps", ref.v), ("omega_radps", ref.omega),
                           ("temperature_degc", ref.temperature),
                           ("pressure_kpa", ref.pressure * 100.0), ("radius_m", ref.radius),
                           ("crr", ref.crr), ("torque_nm", ref.torque)]:
        np.testing.assert_allclose(got[name], expected[:n], rtol=1e-9, err_msg=name)


def test_two_identical_wheels_move_as_one_quarter_car(config, paper_scenario):
    # n M dv/dt = sum_i (...) with identical wheels is the quarter car for each of them.
    sc = drive(paper_scenario, 20.0, events=[PressureEvent("drop", 5.0, 8.0, 0.2)])
    one = truth_arrays(BusSimulator(one_wheel(config), sc).truth_rows(), 0x10)
    rows = list(BusSimulator(config, sc).truth_rows())
    for location in (0x10, 0x11):
        two = truth_arrays(rows, location)
        for name in ("v_mps", "omega_radps", "temperature_degc", "pressure_kpa", "torque_nm"):
            np.testing.assert_allclose(two[name], one[name], rtol=1e-12, err_msg=name)


def test_pressure_event_of_one_wheel_deflates_that_tire_only(config, paper_scenario):
    sc = drive(paper_scenario, 12.0)
    drop = PressureEvent("drop", 5.0, 10.0, 0.2)
    rows = list(BusSimulator(config, sc, wheel_events={"rear-left": [drop]}).truth_rows())
    base = list(BusSimulator(config, sc).truth_rows())
    left, right = truth_arrays(rows, 0x10), truth_arrays(rows, 0x11)
    right0 = truth_arrays(base, 0x11)
    during = (left["t_s"] > 5.05) & (left["t_s"] < 9.95)
    ratio = left["pressure_kpa"][during] / right["pressure_kpa"][during]
    # the same gas law on both; 20 % less air in the left tire (temperatures differ < 0.1 K)
    np.testing.assert_allclose(ratio, 0.8, rtol=1e-3)
    assert np.all(left["radius_m"][during] < right["radius_m"][during])
    # The right tire only feels the common vehicle speed: its pressure moves by far less
    # than the 1e-3 that would show an event.
    np.testing.assert_allclose(right["pressure_kpa"], right0["pressure_kpa"], rtol=1e-4)
    assert np.all(left["pressure_kpa"][~during & (left["t_s"] < 4.95)]
                  == truth_arrays(base, 0x10)["pressure_kpa"][~during & (left["t_s"] < 4.95)])


def test_stability_bound_refuses_a_step_too_large_for_the_drive(config, paper_scenario):
    prm = paper_scenario.plant_params()
    assert max_stable_step_s(prm, 14.0) == pytest.approx(6.6e-3, rel=0.05)
    assert 1e-3 < max_stable_step_s(prm, 2.2) < max_stable_step_s(prm, 14.0)
    assert max_stable_step_s(prm, 0.0) > 2e-4  # the paper's step holds down to standstill
    slow = dataclasses.replace(
        drive(paper_scenario, 2.0, step_s=1e-3),  # 1 m/s needs 0.5 ms
        speed=SpeedProfile("constant", 1.0),
        initial=dataclasses.replace(paper_scenario.initial, v_mps=1.0, omega_radps=2.1),
    )
    with pytest.raises(ConfigError, match=r"step_s: 0.001 s is above the RK4 stability bound"):
        BusSimulator(config, slow)
    fine = bus_scenario(slow, step_s=4e-4)
    v = truth_arrays(BusSimulator(config, fine).truth_rows(), 0x10)["v_mps"]
    assert abs(v[-1] - 1.0) < 1e-3


def test_bad_wheel_arguments(config, paper_scenario):
    sc = drive(paper_scenario, 1.0)
    with pytest.raises(ValueError, match="wheel_events: no wheel 18"):
        BusSimulator(config, sc, wheel_events={0x12: []})
    twice = dataclasses.replace(config.wheels[1], speed_signal="HRW.rear_left_mps")
    with pytest.raises(ValueError, match="both are the rear_left wheel"):
        BusSimulator(dataclasses.replace(config, wheels=(config.wheels[0], twice)), sc)


# --------------------------------------------------------------------------------------------
# The traffic
# --------------------------------------------------------------------------------------------


def test_noise_free_frames_decode_to_the_truth_within_half_a_step(config, codec, paper_scenario):
    sc = drive(paper_scenario, 4.0, noise_level=0.0, events=[PressureEvent("drop", 1.0, 3.0, 0.2)])
    sim = BusSimulator(config, sc, truth_period_s=sc.step_s)  # truth at every step
    truth: dict[tuple[int, int], object] = {}
    frames = list(sim.frames(on_truth=lambda r: truth.__setitem__((round(r.t_s / sc.step_s),
                                                                    r.location), r)))
    prm = sim.params.to_array()
    k_torque = config.torque.pct_to_wheel_nm_per_ratio
    seen = set()
    gear = None
    for t, arbitration_id, data in frames:
        rec = codec.decode(arbitration_id, data, t)
        if rec is None:
            continue
        seen.add(rec.pgn)
        step = math.floor(t / sc.step_s + 1e-9)  # the ECU samples the last step before t
        left, right = truth[step, 0x10], truth[step, 0x11]
        v = left.v_mps
        free = v / model.effective_radius(prm[model.I_PNOM], v, prm) * prm[model.I_RL]
        if isinstance(rec, HrwFrame):
            for got, expected in [(rec.rear_left_mps, left.omega_radps * 0.48),
                                  (rec.rear_right_mps, right.omega_radps * 0.48),
                                  (rec.front_left_mps, free), (rec.front_right_mps, free)]:
                assert abs(got - expected) <= HRW_HALF_STEP * (1 + 1e-9)
                assert got * 3.6 * 256 == pytest.approx(round(got * 3.6 * 256), abs=1e-6)
        elif isinstance(rec, Ebc2Frame):
            assert abs(rec.rear_left_mps - left.omega_radps * 0.48) <= EBC2_HALF_STEP * 1.000001
            assert abs(rec.rear_right_mps - right.omega_radps * 0.48) <= EBC2_HALF_STEP * 1.000001
            assert abs(rec.front_axle_mps - free) <= HRW_HALF_STEP * (1 + 1e-9)
            assert math.isnan(rec.rear2_left_mps) and rec.na_mask == 0b1100000  # a 4x2 truck
        elif rec.pgn in (PGN_CCVS1, PGN_VDS):
            speed = rec.vehicle_speed_mps if rec.pgn == PGN_CCVS1 else rec.gnss_speed_mps
            assert abs(speed - v) <= HRW_HALF_STEP * (1 + 1e-9)
            if rec.pgn == PGN_VDS:
                assert rec.pitch_rad == 0.0
        elif isinstance(rec, Etc2Frame):
            gear = rec.gear_ratio
            assert (rec.gear_ratio, rec.current_gear) == (1.0, 12.0)
        elif isinstance(rec, Eec1Frame):
            # the torque chain inverted: wheel torque = pct * k * gear ratio, 0.125 % steps
            assert rec.engine_torque_pct * 8 == round(rec.engine_torque_pct * 8)
            assert gear is not None or t < 0.1
            u = rec.engine_torque_pct * k_torque * sim.gear_ratio
            assert abs(u - left.torque_nm) <= 0.0625 * k_torque * sim.gear_ratio * (1 + 1e-9)
            omega = 0.5 * (left.omega_radps + right.omega_radps) * config.torque.axle_ratio
            assert abs(rec.engine_speed_radps - omega) <= 0.0625 * RPM * (1 + 1e-9)
        assert (rec.na_mask & ~0b1100000 if rec.pgn == PGN_EBC2 else rec.na_mask) == 0
        assert rec.error_mask == 0
    assert seen == set(INPUT_PGNS)


def test_noise_is_relative_seeded_and_per_frame(config, codec, paper_scenario):
    sc = drive(paper_scenario, 6.0)  # the paper's 0.5 % relative std
    rows: list = []
    frames = list(BusSimulator(config, sc).frames(on_truth=rows.append))
    assert frames == list(BusSimulator(config, sc).frames())
    assert frames != list(BusSimulator(config, sc, seed=sc.noise.seed + 1).frames())
    omega = {r.location: r.omega_radps for r in rows}  # nearly constant: 14 m/s held
    rel = []
    for t, arbitration_id, data in frames:
        rec = codec.decode(arbitration_id, data, t)
        if isinstance(rec, HrwFrame) and t > 1.0:
            rel.append(rec.rear_left_mps / (omega[0x10] * 0.48) - 1.0)
            rel.append(rec.rear_right_mps / (omega[0x11] * 0.48) - 1.0)
    rel = np.array(rel)
    # 500 draws: the sample std is within ~3 % of 0.005 (one sigma); allow 15 %
    assert abs(np.mean(rel)) < 4 * 0.005 / math.sqrt(len(rel))
    assert np.std(rel) == pytest.approx(0.005, rel=0.15)


def test_rates_phases_and_time_order(config, paper_scenario):
    sc = drive(paper_scenario, 10.0)
    frames = list(BusSimulator(config, sc).frames())
    times = np.array([f[0] for f in frames])
    assert np.all(np.diff(times) >= 0.0)
    by_id: dict[int, list[float]] = {}
    for t, arbitration_id, data in frames:
        by_id.setdefault(arbitration_id, []).append(t)
        assert len(data) == 8 and 0 <= arbitration_id < 1 << 29
    firsts = []
    for arbitration_id, stamps in by_id.items():
        pgn = pgn_of(arbitration_id)
        period = INPUT_PGNS.get(pgn)
        if period is None:
            period = next(m.period_s for m in BACKGROUND if m.arbitration_id == arbitration_id)
        else:
            firsts.append(stamps[0])
        np.testing.assert_allclose(np.diff(stamps), period, rtol=0, atol=1e-9, err_msg=hex(pgn))
        assert len(stamps) == pytest.approx(10.0 / period, abs=1)
    assert len(firsts) == 6 and len(set(firsts)) == 6  # each input has its own phase


def test_background_traffic_is_there_and_not_an_input(config, codec, paper_scenario):
    sc = drive(paper_scenario, 3.0)
    frames = list(BusSimulator(config, sc).frames())
    ids = {f[1] for f in frames}
    assert {m.arbitration_id for m in BACKGROUND} <= ids
    ours = {*INPUT_PGNS, PGN_TIRE1, PGN_TIRE2, PGN_TIREVS_EST}
    for t, arbitration_id, data in frames:
        if arbitration_id in {m.arbitration_id for m in BACKGROUND}:
            assert pgn_of(arbitration_id) not in ours
            assert codec.decode(arbitration_id, data, t) is None
    sources = {i & 0xFF for i in ids}
    assert {0x00, 0x03, 0x0B, 0x17, 0x1C, 0x21} <= sources
    quiet = list(BusSimulator(config, sc, background=False).frames())
    assert {pgn_of(f[1]) for f in quiet} == set(INPUT_PGNS)


def test_measured_feedback_holds_the_speed(config, paper_scenario):
    sc = drive(paper_scenario, 20.0)
    sc = dataclasses.replace(sc, controller=dataclasses.replace(sc.controller,
                                                                feedback="measured"))
    v = truth_arrays(BusSimulator(config, sc).truth_rows(), 0x10)["v_mps"]
    # the PI on CCVS1 (0.5 % noise every 100 ms) wanders by a few cm/s around 14 m/s
    assert np.max(np.abs(v[50:] - 14.0)) < 0.1
    assert np.std(np.diff(v)) > 0.0


# --------------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------------


def test_truth_csv_columns_and_rows(config, paper_scenario, tmp_path):
    sc = drive(paper_scenario, 2.0)
    sim = BusSimulator(config, sc)
    path = tmp_path / "truth.csv"
    assert sim.write_truth_csv(path) == 40
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        assert tuple(reader.fieldnames) == TRUTH_COLUMNS
        rows = list(reader)
    assert [int(r["tire_location"]) for r in rows[:2]] == [0x10, 0x11]
    table = np.genfromtxt(path, delimiter=",", names=True)
    assert table.dtype.names == TRUTH_COLUMNS
    # on the clock of the simulator's candump log
    np.testing.assert_allclose(table["timestamp"][::2], DEFAULT_EPOCH_S + np.arange(20) * 0.1,
                               rtol=0, atol=1e-6)
    via_frames: list = []
    for _ in sim.frames(on_truth=via_frames.append):
        pass
    assert via_frames == list(sim.truth_rows())
    np.testing.assert_allclose(table["pressure_kpa"], [r.pressure_kpa for r in via_frames],
                               rtol=1e-8)


def test_candump_log_round_trip(config, paper_scenario, tmp_path):
    sc = drive(paper_scenario, 2.0)
    frames = list(BusSimulator(config, sc).frames())
    path = tmp_path / "drive.log"
    assert write_candump_log(iter(frames), path) == len(frames)
    lines = path.read_text().splitlines()
    assert lines[0] == f"(1700000000.000500) can0 {frames[0][1]:08X}#{frames[0][2].hex().upper()}"
    assert all(re.fullmatch(r"\(\d{10}\.\d{6}\) can0 [0-9A-F]{8}#[0-9A-F]{16}", x) for x in lines)
    read = list(can.LogReader(path))
    assert len(read) == len(frames)
    for msg, (t, arbitration_id, data) in zip(read, frames):
        assert msg.is_extended_id and msg.arbitration_id == arbitration_id
        assert bytes(msg.data) == data
        assert msg.timestamp - DEFAULT_EPOCH_S == pytest.approx(t, abs=1e-6)
    # a file object and another epoch and channel
    with (tmp_path / "other.log").open("w") as f:
        write_candump_log(frames[:3], f, channel="vcan1", epoch_s=0.0)
    assert (tmp_path / "other.log").read_text().startswith("(0.000500) vcan1 ")


# --------------------------------------------------------------------------------------------
# The bus
# --------------------------------------------------------------------------------------------


class FakeClock:
    """A clock that only moves when the code under test waits on the stop event."""

    def __init__(self):
        self.now = 100.0
        self.waits: list[float] = []
        self.set_after: int | None = None

    def __call__(self):
        return self.now

    # the threading.Event interface the sender uses
    def wait(self, timeout):
        self.waits.append(timeout)
        self.now += timeout
        return self.is_set()

    def is_set(self):
        return self.set_after is not None and len(self.waits) >= self.set_after


class RefusingBus:
    def send(self, msg, timeout=None):
        raise can.CanError("No buffer space available")


def test_send_to_virtual_bus_as_fast_as_possible(config, paper_scenario):
    frames = list(BusSimulator(config, drive(paper_scenario, 1.0)).frames())
    with can.Bus(interface="virtual", channel="test-bussim-fast") as tx, \
            can.Bus(interface="virtual", channel="test-bussim-fast") as rx:
        stats = send_to_bus(frames, tx)
        assert (stats.sent, stats.errors, stats.stopped) == (len(frames), 0, False)
        for t, arbitration_id, data in frames:
            msg = rx.recv(timeout=1.0)
            assert msg is not None and msg.is_extended_id
            assert (msg.arbitration_id, bytes(msg.data)) == (arbitration_id, data)


def test_send_errors_are_counted_and_warnings_rate_limited(caplog):
    clock = FakeClock()
    frames = [(0.001 * i, 0x18FEF100, bytes(8)) for i in range(50)]
    with caplog.at_level(logging.WARNING, logger="tirevs.sim.sender"):
        stats = send_to_bus(frames, RefusingBus(), stop_event=clock, clock=clock)
    assert (stats.sent, stats.errors, stats.stopped) == (0, 50, False)
    # 50 errors, a 1 ms back-off each on the stop event: 50 ms, one warning per 5 s
    assert len(caplog.records) == 1 and "No buffer space" in caplog.text


def test_realtime_sends_at_the_frames_pace_sleeping_on_the_stop_event():
    clock = FakeClock()
    frames = [(5.0 + 0.01 * i, 0x18FEF100, bytes(8)) for i in range(101)]
    with can.Bus(interface="virtual", channel="test-bussim-rt") as bus:
        stats = send_to_bus(frames, bus, realtime=True, stop_event=clock, clock=clock)
    assert stats.sent == 101
    assert sum(clock.waits) == pytest.approx(1.0, abs=1e-9)  # from the first frame's time
    assert len(clock.waits) == 100  # one wait per frame, no spinning
    clock = FakeClock()
    clock.set_after = 10
    with can.Bus(interface="virtual", channel="test-bussim-rt") as bus:
        stats = send_to_bus(frames, bus, realtime=True, stop_event=clock, clock=clock)
    assert stats.stopped and stats.sent == 10


def test_run_simulation_sends_logs_and_writes_truth(config, paper_scenario, tmp_path):
    sc = drive(paper_scenario, 2.0)
    progress: list[float] = []
    with can.Bus(interface="virtual", channel="test-bussim-run") as tx, \
            can.Bus(interface="virtual", channel="test-bussim-run") as rx:
        summary = run_simulation(config, sc, bus=tx, log_path=tmp_path / "run.log",
                                 truth_path=tmp_path / "truth.csv",
                                 progress=lambda t, d: progress.append(t))
        received = 0
        while rx.recv(timeout=0) is not None:
            received += 1
    assert summary.frames == sum(summary.frames_per_pgn.values()) == summary.sent == received
    assert summary.written == summary.frames == len((tmp_path / "run.log").read_text().splitlines())
    assert summary.truth_rows == 40 and summary.send_errors == 0 and not summary.stopped
    assert summary.frames_per_pgn[PGN_HRW] == 100 and summary.frames_per_pgn[PGN_VDS] == 2
    assert progress[0] < 0.01 and progress[-1] == 2.0 and len(progress) == 3
    assert 1.99 < summary.simulated_s < 2.0
