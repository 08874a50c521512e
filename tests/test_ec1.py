"""The engine reference torque from EC1 over J1939-21 BAM (tirevs.engine.reftorque,
tirevs.j1939.ec1): EC1 written by an independent encoder (cantools' encode_message of
dbc/tirevs-context.dbc's EC1, framed into TP.CM/TP.DT here by the J1939-21 rules), fed to the
Engine; the config's value as fallback and override; bad sessions counted; real-drive replays
without a configured reference torque.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from pathlib import Path

import cantools
import numpy as np
import pytest
from framegen import EEC1, ETC2, frames_from_sim
from scenarios import short

from tirevs.config import CONFIG_DIR, ConfigError, load_service_config
from tirevs.engine.engine import Engine
from tirevs.engine.report import Reason
from tirevs.replay.outputs import CSV_COLUMNS
from tirevs.replay.session import LogReplay, ReplayJob, ReplayOptions
from tirevs.resources import DBC_DIR
from tirevs.sim import load_scenario, run_simulation, simulate

pytestmark = pytest.mark.timeout(300)

ROOT = Path(__file__).resolve().parent.parent
VIRTUAL = ROOT / "configs" / "paper-truck-virtual.yaml"
TRACTOR = ROOT / "configs" / "tractor-4x2-sim.yaml"
CONTEXT = cantools.database.load_file(str(ROOT / "dbc" / "tirevs-context.dbc"),
                                      frame_id_mask=0x03FFFF00)
EC1 = CONTEXT.get_message_by_name("EC1")
PGN_EC1 = 65251
ENGINE_SA = EEC1.frame_id & 0xFF  # framegen's EEC1 sender


def ec1_payload(torque_nm: float, *, raw: bool = False) -> bytes:
    """EC1 by cantools (``raw``: SPN 544's raw value as given, any pattern)."""
    values = {"EngineSpeedAtIdlePoint1": 600.0 * (8 if raw else 1),
              "EngineReferenceTorque": torque_nm}
    return bytes(EC1.encode(values, scaling=not raw, strict=not raw))


def bam(payload: bytes, t0: float, sa: int = ENGINE_SA, gap_s: float = 0.05,
        pgn: int = PGN_EC1) -> list[tuple[float, int, bytes]]:
    """(t, id, data) of a BAM session by J1939-21: TP.CM (PGN 0xEC00 to 0xFF, priority 7:
    control 32, size LE16, packets, 0xFF, PGN LE24), then TP.DT (PGN 0xEB00 to 0xFF) with
    sequence numbers from 1 and 7 data bytes each, the last padded with 0xFF."""
    n = (len(payload) + 6) // 7
    cm_id = 7 << 26 | 0xEC << 16 | 0xFF << 8 | sa
    dt_id = 7 << 26 | 0xEB << 16 | 0xFF << 8 | sa
    size = len(payload)
    cm = bytes([32, size & 0xFF, size >> 8 & 0xFF, n, 0xFF,
                pgn & 0xFF, pgn >> 8 & 0xFF, pgn >> 16 & 0xFF])
    out = [(t0, cm_id, cm)]
    for k in range(n):
        chunk = payload[7 * k:7 * k + 7]
        out.append((t0 + gap_s * (k + 1), dt_id, bytes([k + 1]) + chunk + b"\xff" * (7 - len(chunk))))
    return out


def eec1(t: float, pct: float = 50.0, sa: int = ENGINE_SA) -> tuple[float, int, bytes]:
    data = EEC1.encode({"ActualEnginePercentTorque": pct, "ActualEnginePercentTorqueHighRes": 0,
                        "EngineSpeed": 1200})
    return t, (EEC1.frame_id & ~0xFF & 0x1FFFFFFF) | sa, data


def etc2(t: float) -> tuple[float, int, bytes]:
    return t, ETC2.frame_id & 0x1FFFFFFF, ETC2.encode({"TransActualGearRatio": 1.0,
                                                        "TransCurrentGear": 12})


def with_torque(config, **changes):
    return dataclasses.replace(config, torque=dataclasses.replace(config.torque, **changes))


def k_of(config, reference_nm: float) -> float:
    """Wheel torque per percent and unit of gear ratio, as the README's torque chain says."""
    t = config.torque
    return reference_nm / 100.0 * t.axle_ratio * t.driveline_efficiency / t.driven_wheels


def feed(engine: Engine, frames) -> None:
    for t, arb, data in frames:
        engine.on_frame(arb, data, t)


def k_torque(engine: Engine) -> float:
    return float(engine.inputs.clock["k_torque"])


@pytest.fixture(scope="module")
def virtual():
    return load_service_config(VIRTUAL)


# ---------------------------------------------------------------------------- the bus value

def test_k_torque_becomes_the_encoded_ec1_value(virtual):
    config = with_torque(virtual, engine_reference_torque_nm=None)
    engine = Engine(config)
    assert math.isnan(k_torque(engine))
    session = bam(ec1_payload(2600.0), 0.1)
    assert len(session) == 7 and session[-1][2][1:].endswith(b"\xff\xff")  # 39 = 5 x 7 + 4
    feed(engine, [eec1(0.0)] + session)
    assert k_torque(engine) == k_of(config, 2600.0) == 13.0
    ref = engine.reference
    assert (ref.nm, ref.origin, ref.sender, ref.received) == (2600.0, "ec1", ENGINE_SA, 1)
    assert ref.first_s == pytest.approx(0.1 + 6 * 0.05)
    assert not any(ref.bad.values())
    assert engine.stats.ignored == len(session)  # not inputs: counted as before


def test_the_replay_path_arrays_reassemble_alike(virtual):
    """Engine.ingest (replay's arrays through the compiled loop, which leaves the transport
    frames to Python) and on_frame (the daemon's) give the same reference torque."""
    config = with_torque(virtual, engine_reference_torque_nm=None)
    frames = [eec1(0.0)] + bam(ec1_payload(1850.0), 0.1) + [eec1(0.5)]
    engine = Engine(config)
    t = np.array([f[0] for f in frames])
    arb = np.array([f[1] for f in frames], dtype=np.uint32)
    length = np.array([len(f[2]) for f in frames], dtype=np.uint8)
    payload = np.array([int.from_bytes(f[2], "little") for f in frames], dtype=np.uint64)
    k, _ = engine.ingest(t, arb, length, payload)
    assert k == len(frames)
    assert k_torque(engine) == k_of(config, 1850.0)
    assert engine.reference.received == 1


def test_filters_pass_the_bam_frames(virtual):
    engine = Engine(virtual)
    keys = {(f["can_id"], f["can_mask"]) for f in engine.can_filters()}
    assert {(0x00ECFF00, 0x03FFFF00), (0x00EBFF00, 0x03FFFF00)} <= keys
    none = Engine(dataclasses.replace(virtual, dbc=dataclasses.replace(virtual.dbc, context=())))
    assert not none.reference.enabled
    assert not {f["can_id"] for f in none.can_filters()} & {0x00ECFF00, 0x00EBFF00}
    feed(none, bam(ec1_payload(2600.0), 0.1))  # not decoded: the config's value stays
    assert k_torque(none) == k_of(virtual, 400.0)
    nothing = dataclasses.replace(with_torque(virtual, engine_reference_torque_nm=None),
                                  dbc=none.config.dbc)
    with pytest.raises(ConfigError, match="engine_reference_torque_nm: null needs EC1"):
        Engine(nothing)


# ---------------------------------------------------------------------------- fallback

def test_config_value_is_the_fallback_until_ec1(virtual, caplog):
    engine = Engine(virtual)  # 400 N m in the file
    assert k_torque(engine) == k_of(virtual, 400.0)
    with caplog.at_level(logging.WARNING, logger="tirevs"):
        feed(engine, [eec1(0.0)] + bam(ec1_payload(600.0), 0.1))
    assert k_torque(engine) == k_of(virtual, 600.0)
    assert any("fallback is 400 N m" in r.getMessage() for r in caplog.records)
    assert engine.reference.describe(0.0).startswith("600 N m from EC1 (from 0x00) since "
                                                     "+0.400 s, before it the config's 400")


def test_override_keeps_the_config_value_and_logs_the_disagreement_once(virtual, caplog):
    config = with_torque(virtual, reference_torque_source="config")
    engine = Engine(config)
    with caplog.at_level(logging.WARNING, logger="tirevs"):
        feed(engine, [eec1(0.0)] + bam(ec1_payload(600.0), 0.1) + bam(ec1_payload(600.0), 5.1)
             + bam(ec1_payload(600.0), 200.1))
    assert k_torque(engine) == k_of(config, 400.0)
    lines = [r for r in caplog.records if "reference_torque_source: config" in r.getMessage()]
    assert len(lines) == 1 and "600 N m" in lines[0].getMessage()
    assert engine.reference.received == 3
    assert "EC1 gave 600 N m, not used" in engine.reference.describe(0.0)
    # the same bus value agreeing with the config: nothing to log
    caplog.clear()
    agree = Engine(config)
    with caplog.at_level(logging.WARNING, logger="tirevs"):
        feed(agree, [eec1(0.0)] + bam(ec1_payload(400.0), 0.1))
    assert not caplog.records and k_torque(agree) == k_of(config, 400.0)


def test_change_mid_drive_is_logged_and_applies_from_the_next_eec1(virtual, caplog):
    engine = Engine(virtual)
    meas = engine.wheels.bank.meas
    feed(engine, [etc2(0.0), eec1(0.01, 50.0)] + bam(ec1_payload(2600.0), 0.1))
    feed(engine, [eec1(0.5, 50.0)])
    assert meas[2, 0] == 50.0 * k_of(virtual, 2600.0) * 1.0
    with caplog.at_level(logging.WARNING, logger="tirevs"):
        feed(engine, bam(ec1_payload(2400.0), 5.1))
    assert engine.reference.changes == 1
    assert any("changed from 2600 to 2400 N m" in r.getMessage() for r in caplog.records)
    assert meas[2, 0] == 50.0 * k_of(virtual, 2600.0)  # the torque held is the old one
    feed(engine, [eec1(5.5, 50.0)])
    assert meas[2, 0] == 50.0 * k_of(virtual, 2400.0)


# ---------------------------------------------------------------------------- bad EC1

def test_bad_sessions_are_counted_and_the_previous_value_kept(virtual, caplog):
    engine = Engine(virtual)
    feed(engine, [eec1(0.0)] + bam(ec1_payload(2600.0), 0.1))
    good = k_torque(engine)
    cut = bam(ec1_payload(2600.0), 20.0)
    late = bam(ec1_payload(2600.0), 30.0)
    late[4] = (late[3][0] + 0.8, late[4][1], late[4][2])  # more than T1 = 750 ms
    with caplog.at_level(logging.WARNING, logger="tirevs"):
        feed(engine, bam(ec1_payload(0xFFFF, raw=True), 5.0))      # not available
        feed(engine, bam(ec1_payload(0xFE10, raw=True), 10.0))     # error pattern
        feed(engine, bam(ec1_payload(50.0), 15.0))                 # implausible
        feed(engine, cut[:3] + cut[4:])                            # a packet missing
        feed(engine, late)                                         # timed out
        feed(engine, bam(ec1_payload(2600.0)[:20], 35.0))          # 20 bytes: short
        feed(engine, bam(ec1_payload(1200.0), 40.0, sa=0x01))      # not the engine
        feed(engine, bam(ec1_payload(1300.0), 45.0)[:3])          # left unfinished
    assert engine.reference.bad == {"aborted": 2, "short": 1, "not_available": 1, "error": 1,
                                    "implausible": 1, "foreign": 1}
    assert k_torque(engine) == good and engine.reference.nm == 2600.0
    with caplog.at_level(logging.WARNING, logger="tirevs"):
        feed(engine, bam(ec1_payload(2500.0), 50.0))  # interrupts it, and is used
    assert engine.reference.bad["aborted"] == 3
    assert k_torque(engine) == k_of(virtual, 2500.0)
    bad_lines = [r for r in caplog.records if "bad EC1" in r.getMessage()]
    assert len(bad_lines) == 1  # the first; the rest within LOG_PERIOD_S held back
    assert "not available" in bad_lines[0].getMessage()
    assert "bad EC1 (aborted 3, short 1" in engine.reference.describe(0.0)


def test_another_pgns_bam_from_the_engine_ends_its_ec1_session():
    from tirevs.j1939.transport import BamReassembler, Drop
    r = BamReassembler({PGN_EC1})
    ec1 = bam(ec1_payload(2600.0), 1.0)
    dm = bam(bytes(range(39)), 1.2, pgn=65226)  # DM1 of 39 bytes from the same sender
    got = [r.on_frame(a, d, t) for t, a, d in ec1[:1] + dm]
    assert not any(got)  # DM1's packets never complete a false EC1
    assert r.drops[Drop.INTERRUPTED] == 1 and r.drops[Drop.NO_SESSION] == len(dm) - 1


# ---------------------------------------------------------------------------- the wheels wait

def test_wheels_wait_for_ec1_and_then_estimate_as_with_the_number(paper_scenario, virtual):
    """Without a configured reference torque the driven wheels wait (their reason says for
    what) and start at the first input frame after EC1; with the torque frames before EC1
    left out (so that the configured run cannot start earlier), both runs send the same
    frames, byte for byte, as the config's value used as the override."""
    frames = frames_from_sim(simulate(short(paper_scenario, duration_s=20.0, period_s=0.02)))
    session = bam(ec1_payload(400.0), 2.0)
    done_s = session[-1][0]
    frames = sorted(frames + session, key=lambda f: f[0])
    null = with_torque(virtual, engine_reference_torque_nm=None)
    waiting = Engine(null)
    feed(waiting, [f for f in frames if f[0] < 1.9])
    assert {r.reason for r in waiting.report(1.9)} == {Reason.NO_REFERENCE_TORQUE}
    assert all(r.reason.status == 3 for r in waiting.report(1.9))
    aligned = [f for f in frames if f[0] > done_s or f[1] != EEC1.frame_id & 0x1FFFFFFF]
    out = {}
    number = with_torque(virtual, reference_torque_source="config")  # EC1 not used
    for name, config in (("null", null), ("number", number)):
        engine = Engine(config)
        sent = []
        for t, arb, data in aligned:
            engine.on_frame(arb, data, t)
            sent.extend((f.t_s, f.arbitration_id, f.data) for f in engine.poll(t))
        out[name] = sent, engine.wheels.bank.states.copy()
        assert all(r.valid for r in engine.report(20.0))
    assert out["null"][0] == out["number"][0] and len(out["null"][0]) > 300
    assert np.array_equal(out["null"][1], out["number"][1], equal_nan=True)  # to the bit


# ---------------------------------------------------------------------------- real drives

@pytest.fixture(scope="module")
def realdrive(tmp_path_factory):
    """30 s of the 4x2 tractor's real drive (EC1 every 5 s from 0.5 s over BAM)."""
    folder = tmp_path_factory.mktemp("realdrive")
    sc = load_scenario(CONFIG_DIR / "scenarios" / "tractor-4x2-realdrive-30min.yaml")
    log = folder / "drive.log"
    run_simulation(load_service_config(VIRTUAL), sc.with_changes(duration_s=30.0),
                   log_path=log, background=True)
    return log


def _replay(config, log: Path, out: Path, frame_by_frame: bool = False):
    job = ReplayJob(log, out / "drive.estimates.csv", out / "drive.tirevs.log")
    replay = LogReplay(config, job, ReplayOptions())
    replay.frame_by_frame = frame_by_frame
    return replay.run(), job, replay.engine


def test_realdrive_replay_without_a_number_is_deterministic(realdrive, tmp_path):
    config = load_service_config(TRACTOR)
    null = with_torque(config, engine_reference_torque_nm=None)
    runs = [_replay(null, realdrive, tmp_path / name, by_frame)
            for name, by_frame in (("a", False), ("b", False), ("c", True))]
    csv = [job.csv_path.read_bytes() for _, job, _ in runs]
    sent = [job.out_log_path.read_bytes() for _, job, _ in runs]
    assert csv[0] == csv[1] == csv[2] and sent[0] == sent[1] == sent[2]
    summary = runs[0][0]
    assert summary.reference_torque.startswith(
        "2600 N m from EC1 (from 0x00) since +0.799 s, before it unknown")
    assert "6 EC1 received" in summary.reference_torque
    assert "reference torque: 2600 N m from EC1" in summary.format_summary()
    rows = [line.split(",") for line in csv[0].decode().splitlines()[1:]]
    t0 = summary.first_s
    drive = [(float(r[0]) - t0, r[4]) for r in rows if r[1].startswith("drive")]
    assert {why for t, why in drive if t < 0.79} == {str(Reason.NO_REFERENCE_TORQUE)}
    assert str(Reason.NO_REFERENCE_TORQUE) not in {why for t, why in drive if t > 0.9}


def test_realdrive_estimates_with_ec1_equal_those_with_the_right_number(realdrive, tmp_path):
    """The same estimates after the first EC1 as with the truck's 2600 N m configured (as
    the override, so that EC1 is not used there): the
    log's EEC1 frames before EC1's last packet left out in both runs, so that the configured
    run's driven wheels cannot start earlier; every row then matches but the driven wheels'
    reason before EC1 (waiting for inputs / for the reference torque)."""
    lines = realdrive.read_text().splitlines()
    t_first = float(lines[0].split()[0].strip("()"))
    done = None
    for line in lines:
        stamp, _, frame = line.split()
        ident = int(frame.split("#")[0], 16)
        if ident >> 8 & 0xFFFF == 0xEBFF and frame.split("#")[1].startswith("06"):
            done = float(stamp.strip("()"))
            break
    assert done is not None and done - t_first == pytest.approx(0.8, abs=0.01)
    eec1_key = EEC1.frame_id & 0x03FFFF00
    kept = [line for line in lines if float(line.split()[0].strip("()")) > done
            or int(line.split()[2].split("#")[0], 16) & 0x03FFFF00 != eec1_key]
    log = tmp_path / "aligned.log"
    log.write_text("\n".join(kept) + "\n")
    config = load_service_config(TRACTOR)
    assert config.torque.engine_reference_torque_nm == 2600.0
    (_, a, engine_a), (_, b, engine_b) = (
        _replay(with_torque(config, reference_torque_source="config"), log,
                tmp_path / "number"),
        _replay(with_torque(config, engine_reference_torque_nm=None), log, tmp_path / "null"))
    # to the last bit: the estimators' states at the end
    assert np.array_equal(engine_a.wheels.bank.states, engine_b.wheels.bank.states,
                          equal_nan=True)
    assert engine_b.reference.origin == "ec1" and engine_a.reference.origin == "config"
    rows_a = a.csv_path.read_text().splitlines()
    rows_b = b.csv_path.read_text().splitlines()
    assert len(rows_a) == len(rows_b) > 500
    waiting = {str(Reason.WAITING): 0, str(Reason.NO_REFERENCE_TORQUE): 0}
    for ra, rb in zip(rows_a, rows_b):
        if ra != rb:
            fa, fb = ra.split(","), rb.split(",")
            assert float(fa[0]) <= done and fa[1].startswith("drive")
            assert (fa[4], fb[4]) == (str(Reason.WAITING), str(Reason.NO_REFERENCE_TORQUE))
            # the reason columns (the row's and each quantity's) say which wait it is
            reasons = [k for k, name in enumerate(CSV_COLUMNS) if name.endswith("reason")]
            for k in reasons:
                assert (fa[k], fb[k]) in {("", ""), (str(Reason.WAITING),
                                                    str(Reason.NO_REFERENCE_TORQUE))}
            assert [x for k, x in enumerate(fa) if k not in reasons] == \
                [x for k, x in enumerate(fb) if k not in reasons]
            waiting[fb[4]] += 1
    assert waiting[str(Reason.NO_REFERENCE_TORQUE)] > 0
    assert a.out_log_path.read_bytes() == b.out_log_path.read_bytes()


# ---------------------------------------------------------------------------- config

def test_config_keys(tmp_path):
    text = VIRTUAL.read_text().replace("../dbc/", f"{ROOT / 'dbc'}/").replace(
        "truck: paper-truck.yaml", f"truck: {ROOT / 'configs' / 'paper-truck.yaml'}")
    # a config outside the tree written before dbc.context: the package's context DBC
    path = tmp_path / "c.yaml"
    path.write_text(text)
    cfg = load_service_config(path)
    assert cfg.context_paths() == [DBC_DIR / "tirevs-context.dbc"]
    assert cfg.torque.reference_torque_source == "bus"
    for bad, key in (("  reference_torque_source: ecu\n", "reference_torque_source"),
                     ("  reference_torque_source: config\n  engine_reference_torque_nm: null\n",
                      "reference_torque_source: config needs")):
        path.write_text(text.replace("  engine_reference_torque_nm: 400.0\n", bad))
        with pytest.raises(ConfigError, match=key):
            load_service_config(path)
    path.write_text(text.replace("  outputs: [", "  context: [nothing.dbc]\n  outputs: ["))
    with pytest.raises(ConfigError, match=r"dbc\.context\[0\]: no such file"):
        load_service_config(path)
    path.write_text(text.replace("  engine_reference_torque_nm: 400.0\n", ""))
    assert load_service_config(path).torque.engine_reference_torque_nm is None


# ---------------------------------------------------------------------------- tirevs health

def test_health_says_where_the_reference_torque_is_from(virtual):
    from tirevs.daemon.health import reference_torque_lines

    def lines(engine: Engine) -> list[str]:
        return reference_torque_lines({"health": {"reference_torque": engine.reference.state()}})

    waiting = Engine(with_torque(virtual, engine_reference_torque_nm=None))
    assert lines(waiting) == ["  reference torque: unknown: the driven wheels wait for EC1; "
                              "EC1 received 0, bad 0"]
    engine = Engine(virtual)
    assert lines(engine) == ["  reference torque: 400 N m from the config; EC1 received 0, "
                             "bad 0"]
    feed(engine, [eec1(0.0)] + bam(ec1_payload(600.0), 0.1))
    assert engine.reference.state()["nm"] == 600.0
    assert lines(engine) == ["  reference torque: 600 N m from EC1 (from 0x00); EC1 received 1, "
                             "bad 0"]
    fixed = Engine(with_torque(virtual, reference_torque_source="config"))
    feed(fixed, [eec1(0.0)] + bam(ec1_payload(600.0), 0.1))
    assert lines(fixed) == ["  reference torque: 400 N m from the config (reference_torque_"
                            "source: config), EC1 gives 600 N m; EC1 received 1, bad 0"]
    assert reference_torque_lines({"health": {}}) == []  # a daemon of an older version
