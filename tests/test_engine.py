"""The per-frame engine: estimates from J1939 frames, staleness, not-available, warnings."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cantools
import numpy as np
import pytest
from framegen import frames_from_sim
from scenarios import short

from tirevs.config import load_service_config
from tirevs.engine.engine import Engine
from tirevs.sim import PressureEvent, simulate

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "paper-truck-virtual.yaml"
OUT_DB = cantools.database.load_file(str(ROOT / "dbc" / "tirevs-outputs.dbc"),
                                     frame_id_mask=0x03FFFF00)


def _decode(frame):
    msg = OUT_DB.get_message_by_frame_id(frame.arbitration_id)
    return msg.name, msg.decode(frame.data, decode_choices=False)


def _replay(engine, frames):
    out = []
    for t, arb, data in frames:
        engine.on_frame(arb, data, t)
        out.extend(engine.poll(t))
    return out


@pytest.fixture(scope="module")
def config():
    return load_service_config(CONFIG)


@pytest.fixture(scope="module")
def drop_run(paper_scenario, config):
    sc = short(paper_scenario, duration_s=60.0, period_s=0.02,
               events=(PressureEvent("drop", 30.0, 40.0, 0.2),))
    r = simulate(sc)
    eng = Engine(config)
    out = _replay(eng, frames_from_sim(r))
    return r, eng, out


def test_estimates_track_truth(drop_run):
    r, eng, out = drop_run
    est = [(f.t_s, _decode(f)[1]) for f in out if f.kind == "estimate"]
    assert eng.stats.rejected == {} and eng.stats.resets == 0
    # 10 Hz per wheel
    n_wheels = 2
    assert len(est) == pytest.approx(60.0 * 10 * n_wheels, rel=0.01)
    t = np.array([e[0] for e in est])
    p_kpa = np.array([e[1]["TirePressure"] for e in est])
    radius = np.array([e[1]["EffectiveRadius"] for e in est])
    truth_p = np.interp(t, r.t, r.pressure) * 100.0
    truth_r = np.interp(t, r.t, r.radius)
    steady = ((t > 10.0) & (t < 29.5)) | ((t > 42.0))
    # the bus issue's tolerances in the steady state: pressure within 1 % (every sample),
    # radius within 0.1 % (mean error). The radius is v / omega: with CCVS1 at 10 Hz and
    # 0.5 % noise its error over a 10 s memory is ~0.05 % (1 sigma), so single samples
    # reach 0.15 %; the mean is the steady-state error.
    assert np.max(np.abs(p_kpa[steady] - truth_p[steady]) / truth_p[steady]) < 0.01
    assert np.mean(np.abs(radius[steady] - truth_r[steady]) / truth_r[steady]) < 0.001


def test_warning_raised_within_2s_and_cleared(drop_run):
    r, eng, out = drop_run
    tire1 = [(f.t_s, _decode(f)[1]) for f in out if f.kind == "tire1"]
    under = [(t, d["TirePressureThresholdDetection"]) for t, d in tire1
             if d["TireLocation"] == 0x10]
    raised = [t for t, lvl in under if lvl == 3]
    assert raised, "the 20 % drop never raised the warning"
    assert 30.0 <= raised[0] <= 32.0
    cleared = [t for t, lvl in under if lvl == 2 and t > raised[0]]
    assert cleared and 40.0 <= cleared[0] <= 43.0
    assert eng.stats.warnings_raised == 2 and eng.stats.warnings_cleared == 2


def test_not_available_input_and_stale_wheel(paper_scenario, config):
    sc = short(paper_scenario, duration_s=20.0, period_s=0.02)
    r = simulate(sc)
    eng = Engine(config)
    out = _replay(eng, frames_from_sim(r, rear_left_na=(10.0, 30.0)))
    assert eng.stats.na_values > 0
    tire1 = [(f.t_s, f.data, _decode(f)[1]) for f in out if f.kind == "tire1"]
    left = [x for x in tire1 if x[2]["TireLocation"] == 0x10]
    right = [x for x in tire1 if x[2]["TireLocation"] == 0x11]
    # before the gap both wheels publish a pressure; during it, rear-left goes out as
    # "not available" (0xFF in SPN 241's byte) while rear-right keeps its estimate
    est_left = [f for f in out if f.kind == "estimate" and f.data[0] == 0x10]
    assert all(f.data[1:3] != b"\xff\xff" for f in est_left if 1.0 < f.t_s < 10.0)
    assert all(f.data[1:3] == b"\xff\xff" for f in est_left if f.t_s > 10.5)
    # the wheel's TIRE1 goes out at once when its estimate turns stale (0.2 s after the
    # last valid speed: 10 periods of HRW), not only at the next 10 s slot
    late_left = [x for x in left if x[0] > 10.1]
    assert late_left and late_left[0][0] < 10.5
    late_right = [x for x in right if x[0] > 1.0]
    assert late_left and all(x[1][1] == 0xFF for x in late_left)
    assert all(x[1][2:4] == b"\xff\xff" for x in late_left)  # temperature not available
    assert late_right and all(x[1][1] != 0xFF for x in late_right)
    reports = {w.name: w for w in eng.report(r.t[-1])}
    assert reports["rear-left"].reason == "wheel speed stale"
    assert reports["rear-right"].valid


def test_frames_from_any_source_address(paper_scenario, config):
    sc = short(paper_scenario, duration_s=5.0, period_s=0.02)
    frames = frames_from_sim(simulate(sc))
    moved = [(t, (arb & ~0x1C0000FF) | (7 << 26) | 0x42, d) for t, arb, d in frames]
    a, b = Engine(config), Engine(config)
    out_a, out_b = _replay(a, frames), _replay(b, moved)
    assert [f.data for f in out_a] == [f.data for f in out_b]


def test_bad_frames_are_counted(config):
    eng = Engine(config)
    eng.on_frame(0x18FE6E0B, b"\x00\x01", 0.0)                 # HRW, 2 bytes
    eng.on_frame(0x18FE6E0B, b"\x00" * 8, 0.1, is_fd=True)
    eng.on_frame(0x18FE6E0B, b"\x00" * 8, 0.2, is_remote=True)
    eng.on_frame(0x0CF00400, b"\x00" * 8, 0.3, is_error=True)
    eng.on_frame(0x18FEF200, b"\x00" * 8, 0.4)                 # not one of our inputs
    assert sum(eng.stats.rejected.values()) == 4
    assert eng.stats.ignored == 1
    frames = eng.poll(1.0)
    # nothing valid yet: every estimate goes out as not available
    assert frames and all(_decode(f)[1]["EstimatorStatus"] == 3 for f in frames
                          if f.kind == "estimate")


def test_config_errors_name_the_key(tmp_path):
    from tirevs.config import ConfigError
    text = CONFIG.read_text()
    bad = tmp_path / "c.yaml"
    for needle, repl, key in [
        ("speed_signal: HRW.rear_left_mps", "speed_signal: HRW.rear_middle_mps",
         "wheels[0].speed_signal"),
        ("estimate_rate_hz: 10.0", "estimate_rate_hz: 0", "output.estimate_rate_hz"),
        ("name: ekf", "name: oracle", "estimator.name"),
        ("stale_multiple: 10.0", "stale_multipel: 10.0", "service.stale_multipel"),
    ]:
        bad.write_text(text.replace(needle, repl).replace("../dbc", str(ROOT / "dbc"))
                       .replace("truck: paper-truck.yaml",
                                f"truck: {ROOT / 'configs' / 'paper-truck.yaml'}"))
        with pytest.raises(ConfigError, match=key.replace("[", r"\[").replace("]", r"\]")):
            load_service_config(bad)


def test_clock_steps_and_gaps_restart_from_the_slow_states(paper_scenario, config):
    sc = short(paper_scenario, duration_s=20.0, period_s=0.02)
    frames = frames_from_sim(simulate(sc))
    eng = Engine(config)
    half = len(frames) // 2
    out = _replay(eng, frames[:half])
    x_before = eng.wheels.wheels[0].est.state
    # the sender's clock steps back by 100 s, later jumps ahead by an hour
    back = [(t - 100.0, a, d) for t, a, d in frames[half:]]
    out += _replay(eng, back[:len(back) // 2])
    ahead = [(t + 3600.0, a, d) for t, a, d in back[len(back) // 2:]]
    t0 = __import__("time").perf_counter()
    out += _replay(eng, ahead)
    assert __import__("time").perf_counter() - t0 < 5.0  # no hour-long integration
    assert eng.stats.time_jumps == 2 and eng.stats.resets == 0
    x_after = eng.wheels.wheels[0].est.state
    assert abs(x_after[2] - x_before[2]) < 2.0  # temperature carried over, not re-learnt
    est = [f for f in out if f.kind == "estimate"]
    assert est[-1].t_s > 3500.0 and est[-1].data[1:3] != b"\xff\xff"
    assert eng.on_frame(0x08FE6E0B, frames[0][2], float("nan")) is None
    assert eng.stats.rejected["BAD_TIMESTAMP"] == 1


def test_every_shipped_config_loads():
    for path in sorted((ROOT / "configs").glob("*.yaml")):
        if path.name in ("paper-truck.yaml", "table3.yaml"):
            continue
        cfg = load_service_config(path)
        Engine(cfg)  # DBC present, signals found, estimators built


def test_duplicates_and_bursts_are_dropped_and_counted(paper_scenario, config):
    frames = frames_from_sim(simulate(short(paper_scenario, duration_s=5.0, period_s=0.02)))
    clean = Engine(config)
    out_clean = _replay(clean, frames)
    noisy = Engine(config)
    doubled = []
    for t, arb, data in frames:
        doubled.append((t, arb, data))
        doubled.append((t + 1e-4, arb, data))            # a bridged duplicate
    burst = [(2.5 + k * 1e-4, frames[0][1], frames[0][2]) for k in range(200)]  # babbling
    out_noisy = _replay(noisy, sorted(doubled + burst, key=lambda f: f[0]))
    dropped = noisy.stats.rejected["DUPLICATE"] + noisy.stats.rejected["BURST"]
    assert noisy.stats.rejected["DUPLICATE"] >= len(frames)
    # the 20 ms burst of HRW gets one frame in per fifth of HRW's period through: 5 at most
    assert len(frames) + len(burst) - 5 <= dropped < len(frames) + len(burst)
    # what is published is the same as without the faults (the burst's first frame aside)
    est_clean = [f.data for f in out_clean if f.kind == "estimate" and f.t_s < 2.5]
    est_noisy = [f.data for f in out_noisy if f.kind == "estimate" and f.t_s < 2.5]
    assert est_clean == est_noisy


def _foreign_hrw(frames, sa: int, seed: int = 1):
    """The frames with a random HRW payload from source address ``sa`` after every HRW frame
    of the usual sender (a second ECU, or a faulty node, sending the same PGN)."""
    rng = np.random.default_rng(seed)
    out = []
    for t, arb, data in frames:
        out.append((t, arb, data))
        if arb >> 8 & 0xFFFF == 0xFE6E:
            out.append((t + 0.001, arb & ~0xFF | sa, bytes(rng.integers(0, 256, 8,
                                                                         dtype=np.uint8))))
    return out


def _pressures(out):
    return np.array([_decode(f)[1]["TirePressure"] for f in out if f.kind == "estimate"])


def test_a_second_sender_of_an_input_pgn_is_not_mixed_in(paper_scenario, config):
    sc = short(paper_scenario, duration_s=30.0, period_s=0.02)
    frames = frames_from_sim(simulate(sc))
    clean = Engine(config)
    p_clean = _pressures(_replay(clean, frames))
    eng = Engine(config)
    p_mixed = _pressures(_replay(eng, _foreign_hrw(frames, 0x42)))
    n_hrw = sum(1 for _, arb, _ in frames if arb >> 8 & 0xFFFF == 0xFE6E)
    assert eng.stats.rejected["FOREIGN_SOURCE"] == n_hrw
    assert eng.stats.sender_changes == 0 and eng.stats.resets == 0
    # every frame counted once: used, ignored, or rejected for one reason
    st = eng.stats
    assert st.decoded + st.ignored + sum(st.rejected.values()) == st.frames
    np.testing.assert_array_equal(p_mixed, p_clean)


def test_a_silent_sender_is_replaced_unless_pinned(paper_scenario, config):
    sc = short(paper_scenario, duration_s=30.0, period_s=0.02)
    frames = frames_from_sim(simulate(sc))
    # the brake controller's HRW moves from 0x0B to 0x0C at 15 s (an ECU replaced, or its
    # address claimed anew): after the stale time the engine follows it
    moved = [(t, arb & ~0xFF | 0x0C if t >= 15.0 and arb >> 8 & 0xFFFF == 0xFE6E else arb,
              data) for t, arb, data in frames]
    eng = Engine(config)
    out = _replay(eng, moved)
    assert eng.stats.sender_changes == 1
    stale_s = 10 * 0.02  # stale_multiple times HRW's cycle time
    assert eng.stats.rejected["FOREIGN_SOURCE"] <= stale_s / 0.02 + 1
    late = [f for f in out if f.kind == "estimate" and f.t_s > 20.0]
    assert late and all(_decode(f)[1]["EstimatorStatus"] == 0 for f in late)
    # pinned to 0x0B, the frames of 0x0C are never used
    pinned = Engine(dataclasses.replace(config, input_sources={"HRW": 0x0B}))
    out = _replay(pinned, moved)
    assert pinned.stats.sender_changes == 0
    assert pinned.stats.rejected["FOREIGN_SOURCE"] == sum(
        1 for t, arb, _ in moved if arb & 0xFF == 0x0C)
    late = [f for f in out if f.kind == "estimate" and f.t_s > 20.0]
    assert late and all(_decode(f)[1]["EstimatorStatus"] != 0 for f in late)


def test_input_sources_are_checked(tmp_path):
    from tirevs.config import ConfigError
    for value, match in (("{HRX: 11}", "unknown message 'HRX'"),
                         ("{HRW: 300}", "HRW: expected a source address 0-253")):
        bad = tmp_path / "bad.yaml"
        bad.write_text(CONFIG.read_text().replace("truck: paper-truck.yaml",
                                                  f"truck: {ROOT / 'configs' / 'paper-truck.yaml'}")
                       + f"\ninput_sources: {value}\n")
        with pytest.raises(ConfigError, match=match):
            load_service_config(bad)


def test_repeated_events_are_logged_rate_limited(caplog):
    import logging

    from tirevs.engine.engine import EVENT_LOG_PERIOD_S
    from tirevs.ratelimit import RateLimitedLog
    event = RateLimitedLog(logging.getLogger("tirevs.test"), logging.WARNING, EVENT_LOG_PERIOD_S)
    with caplog.at_level("WARNING", logger="tirevs.test"):
        for k in range(1000):  # one a millisecond for a second, then one 20 s later
            event(k * 1e-3, "clock jumped at %.3f", k * 1e-3)
        event(1.0 + 2 * EVENT_LOG_PERIOD_S, "clock jumped at %.3f", 21.0)
    lines = [r.getMessage() for r in caplog.records]
    assert lines == ["clock jumped at 0.000",
                     "clock jumped at 21.000 (999 more since the last such line, not logged)"]


def _per_frame(engine, frames):
    """Frame by frame as the daemon calls the engine: on_frame, then poll when due."""
    out = []
    for t, arb, data in frames:
        engine.on_frame(arb, data, t)
        if not engine.next_poll_s - 1.0 <= t < engine.next_poll_s:
            out.extend(engine.poll(t))
    return out


def _batched(engine, frames):
    """The same frames through Engine.ingest in one run of arrays, polling where it stops."""
    from tirevs.engine.kernel import POLL
    t = np.array([f[0] for f in frames])
    arb = np.array([f[1] for f in frames], dtype=np.uint32)
    length = np.array([len(f[2]) for f in frames], dtype=np.uint8)
    payload = np.array([int.from_bytes(f[2], "little") for f in frames], dtype=np.uint64)
    out, k = [], 0
    while k < len(frames):
        k, why = engine.ingest(t, arb, length, payload, k, polls=True)
        if why == POLL:
            out.extend(engine.poll(float(t[k - 1])))
    return out


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_batches_equal_frame_by_frame(paper_scenario, config, seed):
    """Engine.ingest over arrays gives the frames, states and counters of on_frame one
    frame at a time, on traffic with every case the compiled path hands back to Python."""
    rng = np.random.default_rng(seed)
    sc = short(paper_scenario, duration_s=20.0, period_s=0.02)
    frames = []
    for k, (t, arb, data) in enumerate(frames_from_sim(simulate(sc))):
        r = rng.random()
        if 5.0 + seed < t < 6.0 + seed and arb >> 8 & 0xFFFF == 0xFE6E:
            data = (b"\x00\xfa", b"\x00\x00")[k % 2] * 4  # 250 km/h, 0: a divergence
        frames.append((t, arb, data))
        if r < 0.02:  # another sender
            frames.append((t + 1e-4, arb & ~0xFF | 0x4C, rng.bytes(8)))
        elif r < 0.035:
            frames.append((t + 1e-4, 0x18EAFF00, b"\x00\xee\x00"))  # a request: Python
        elif r < 0.04:
            frames.append((t, arb, data))  # a duplicate
        elif r < 0.042:
            frames.append((t + rng.choice([-100.0, 1e5]), arb, data))  # a stray stamp
        elif r < 0.045:
            frames.append((t, arb, data[:3]))  # short
    half = len(frames) // 2  # the clock steps back 40 s in the second half
    frames = frames[:half] + [(t - 40.0, a, d) for t, a, d in frames[half:]]
    one, many = Engine(config), Engine(config)
    out_one, out_many = _per_frame(one, frames), _batched(many, frames)
    assert [(f.t_s, f.arbitration_id, f.data) for f in out_many] == \
        [(f.t_s, f.arbitration_id, f.data) for f in out_one]
    assert many.stats.as_dict() == one.stats.as_dict()
    np.testing.assert_array_equal(many.wheels.bank.states, one.wheels.bank.states)
    st = one.stats
    assert st.resets > 0 and st.time_jumps > 0 and st.rejected["FOREIGN_SOURCE"] > 0


def test_reconfigure_takes_the_reloadable_parts(paper_scenario, config):
    """Engine.reconfigure gives a running engine what a reload may change: it then sends as
    an engine built on the new configuration would, and keeps its estimator states."""
    frames = frames_from_sim(simulate(short(paper_scenario, duration_s=20.0, period_s=0.02)))
    split = len(frames) // 2
    faster = dataclasses.replace(
        config, output=dataclasses.replace(config.output, estimate_rate_hz=20.0,
                                           max_frames_per_s=500.0),
        warning=dataclasses.replace(config.warning, under_fraction=0.3))
    running = Engine(config)
    _replay(running, frames[:split])
    x_before = running.wheels.wheels[0].est.state
    running.reconfigure(faster)
    assert running.config is faster and running.next_poll_s == -np.inf
    np.testing.assert_array_equal(running.wheels.wheels[0].est.state, x_before)
    fresh = Engine(faster)
    assert running.publisher.bucket.rate == fresh.publisher.bucket.rate == 500.0
    assert running.publisher.bucket.burst == fresh.publisher.bucket.burst
    assert all(wh.monitor.config is faster.warning for wh in running.wheels.wheels)
    sent = _replay(running, frames[split:])
    span = frames[-1][0] - frames[split][0]
    n_est = sum(1 for f in sent if f.kind == "estimate")
    n_wheels = len(config.wheels)
    assert n_est == pytest.approx(20.0 * span * n_wheels, rel=0.05)
