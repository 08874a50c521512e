"""Calibration resets from outside: TPRS frames (PGN 44544) answered with TPRI (PGN 64953),
and ``tirevs calibrate`` against a running daemon.

The TPRS frames are written here by an independent encoder: cantools with the DBC's layout
and identifiers made by hand with J1939-21's rules (priority << 26 | PF << 16 | destination
<< 8 | source address, PDU1). The daemon runs in this process on python-can's virtual bus;
``tirevs calibrate`` reaches it through its status file's folder.
"""

from __future__ import annotations

import dataclasses
import math
import time
import uuid
from pathlib import Path

import can
import cantools
import pytest
import yaml

from tirevs.cli import main
from tirevs.config import CalibrationConfig, load_service_config
from tirevs.daemon.health import read_status
from tirevs.daemon.service import Service
from tirevs.engine.checkpoint import WheelCheckpoint, write_checkpoint
from tirevs.engine.engine import Engine
from tirevs.engine.resets import BATCH_S, Origin
from tirevs.engine.warning import NO_WARNING, UNDER
from tirevs.j1939.codec import Codec, ReferenceSetting, Rejected
from tirevs.replay.session import LogReplay

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "paper-truck-virtual.yaml"
IN_DB = cantools.database.load_file(str(ROOT / "dbc" / "tirevs-inputs.dbc"))
OUT_DB = cantools.database.load_file(str(ROOT / "dbc" / "tirevs-outputs.dbc"))
TPRS = IN_DB.get_message_by_name("TPRS")
TPRI = OUT_DB.get_message_by_name("TPRI")
US = 0x33          # output.source_address of the shipped config
CLUSTER = 0x17     # the instrument cluster: the configured reset source here
STRANGER = 0x28    # a node nobody configured
REFERENCE_KPA = 820.0  # the paper truck's reference (configs/paper-truck.yaml)

pytestmark = pytest.mark.timeout(90)


def tprs(location: int, kpa: float | None, *, sa: int = CLUSTER, da: int = US,
         priority: int = 6) -> tuple[int, bytes]:
    """A TPRS frame as a tool sends it: cantools' payload, J1939-21's identifier."""
    raw = {"TireLocation": 0 if location == 0xFF else location,
           "ReferenceTirePressureSetting": 0 if kpa is None else kpa}
    data = bytearray(TPRS.encode(raw, strict=False))
    if location == 0xFF:
        data[0] = 0xFF  # every tire (SPN 929's not available)
    if kpa is None:
        data[1] = 0xFF  # not available
    return priority << 26 | 0xAE << 16 | da << 8 | sa, bytes(data)


def calibrating(cfg, **changes):
    cal = {"enabled": True, "reset_sources": (CLUSTER,)}
    cal.update(changes)
    return dataclasses.replace(cfg, calibration=CalibrationConfig(**cal))


# ------------------------------------------------------------------ the codec
@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec.from_files([ROOT / "dbc" / "tirevs-inputs.dbc"],
                            [ROOT / "dbc" / "tirevs-outputs.dbc"])


def test_tprs_to_us_or_global_is_decoded_and_to_others_ignored(codec):
    arb, data = tprs(0x10, 800.0)
    assert arb == 0x18AE3317
    rec = codec.decode_tprs(arb, data, 5.0, US)
    assert rec == ReferenceSetting(5.0, CLUSTER, US, 0x10, 800_000.0)
    arb, data = tprs(0x11, 1000.0, sa=0xF9, da=0xFF, priority=3)  # a workshop tool, global
    assert codec.decode_tprs(arb, data, 6.0, US) == ReferenceSetting(6.0, 0xF9, 0xFF, 0x11,
                                                                      1_000_000.0)
    arb, data = tprs(0x10, 800.0, da=0x34)  # to another tire controller
    assert codec.decode_tprs(arb, data, 5.0, US) is None
    # 8 kPa a bit: 804 kPa is sent as raw 100 or 101 and comes back on the 8 kPa grid
    arb, data = tprs(0xFF, 804.0)
    rec = codec.decode_tprs(arb, data, 5.0, US)
    assert rec.location == 0xFF and rec.reference_pa in (800_000.0, 808_000.0)
    arb, data = tprs(0x10, None)
    assert math.isnan(codec.decode_tprs(arb, data, 5.0, US).reference_pa)
    short = codec.decode_tprs(arb, data[:1], 5.0, US)
    assert isinstance(short, Rejected) and short.reason.name == "SHORT_DLC"
    # not TPRS: TIRE1's PGN, and a PDU1 group next to TPRS's
    assert codec.decode_tprs(0x18FEF433, data, 5.0, US) is None
    assert codec.decode_tprs(0x18AD3317, data, 5.0, US) is None


def test_tpri_reads_back_with_cantools(codec):
    arb, data = codec.encode_tpri(0x11, 816_000.0, source_address=US)
    assert arb == 0x18FDB933 and data[2:] == b"\xff" * 6
    values = TPRI.decode(data, decode_choices=False)
    assert values == {"TireLocation": 0x11, "ReferenceTirePressure": 816}
    assert codec.encode_tpri(0x11, math.nan)[1][1] == 0xFF


# ------------------------------------------------------------------ the engine
class Truck:
    """The paper truck's inputs at a steady speed, frame by frame into an engine."""

    def __init__(self, engine: Engine, t0: float = 1000.0) -> None:
        self.engine = engine
        self.t = t0
        self.out: list = []

    def frame(self, arb: int, data: bytes) -> None:
        self.engine.on_frame(arb, data, self.t)
        self.out.extend(self.engine.poll(self.t))

    def drive(self, seconds: float, kmh: float = 0.0) -> None:
        end = self.t + seconds
        while self.t < end:
            for name, sig in (("HRW", {"RearLeftWheelSpeed": kmh, "RearRightWheelSpeed": kmh}),
                              ("EEC1", {"EngineSpeed": 600}),
                              ("CCVS1", {"WheelBasedVehicleSpeed": kmh}),
                              ("ETC2", {"TransActualGearRatio": 1.0})):
                m = IN_DB.get_message_by_name(name)
                data = m.encode({s.name: sig.get(s.name, 0) for s in m.signals})
                self.frame(m.frame_id & 0x1FFFFFFF, data)
            self.t = round(self.t + 0.02, 6)

    def tpri(self) -> list[tuple[float, dict]]:
        return [(f.t_s, TPRI.decode(f.data)) for f in self.out if f.kind == "tpri"]


@pytest.fixture
def config():
    return calibrating(load_service_config(CONFIG))


def refused(engine: Engine) -> dict:
    return engine.calibration.status()["resets"]["refused"]


def calibrated(warning_left: int = NO_WARNING) -> list[WheelCheckpoint]:
    """A checkpoint of both wheels calibrated (the rear-left one warning, if asked)."""
    return [WheelCheckpoint(0x10, 30.0, 6.2 if warning_left == UNDER else 8.2, 0.5, 0.05,
                            warning_left, calibrated=True, reference_kpa=REFERENCE_KPA,
                            calibrated_at_s=900.0),
            WheelCheckpoint(0x11, 30.0, 8.2, 0.5, 0.05, NO_WARNING, calibrated=True,
                            reference_kpa=REFERENCE_KPA, calibrated_at_s=900.0)]


def test_an_accepted_tprs_starts_learning_and_is_answered_with_tpri(config):
    engine = Engine(config)
    engine.resume(calibrated())
    assert [w["state"] for w in engine.calibration.status()["wheels"]] == ["calibrated"] * 2
    truck = Truck(engine)
    truck.drive(2.0)  # standstill
    t_req = truck.t
    for loc in (0x10, 0x11):  # one frame per tire, back to back
        truck.frame(*tprs(loc, 800.0))
    assert truck.tpri() == []  # gathered first
    truck.drive(1.0)
    status = engine.calibration.status()
    assert status["resets"] == {"accepted": {"bus": 1}, "refused": {}}  # one request
    assert [w["state"] for w in status["wheels"]] == ["learning", "learning"]
    assert [w["reference_kpa"] for w in status["wheels"]] == [800.0, 800.0]
    answers = truck.tpri()
    assert [a for _, a in answers] == [
        {"TireLocation": 0x10, "ReferenceTirePressure": 800.0},
        {"TireLocation": 0x11, "ReferenceTirePressure": 800.0}]
    assert all(t_req + BATCH_S <= t < t_req + BATCH_S + 0.03 for t, _ in answers)
    assert engine.resets.status() == {"tprs_frames": 2, "tprs_ignored": 0, "tpri_sent": 2}


def test_tprs_from_an_unconfigured_sender_or_while_moving_is_refused_and_counted(config):
    engine = Engine(config)
    truck = Truck(engine)
    truck.drive(2.0)
    truck.frame(*tprs(0xFF, 700.0, sa=STRANGER, da=0xFF))
    truck.drive(1.0)
    assert refused(engine) == {"source not configured": 1}
    assert truck.tpri() == []  # a stranger gets no answer
    truck.drive(3.0, kmh=50.0)
    truck.frame(*tprs(0x10, 700.0))
    truck.drive(1.0, kmh=50.0)
    assert refused(engine) == {"source not configured": 1, "vehicle moving": 1}
    # a configured tool does: the reference did not change (820 kPa on the 8 kPa grid)
    assert [a for _, a in truck.tpri()] == [{"TireLocation": 0x10, "ReferenceTirePressure":
                                             pytest.approx(REFERENCE_KPA, abs=4.0)}]
    assert engine.calibration.status()["resets"]["accepted"] == {}
    assert [w["reference_kpa"] for w in engine.calibration.status()["wheels"]] == \
        [pytest.approx(REFERENCE_KPA)] * 2
    # a TPRS for a tire nobody monitors asks nothing of us
    truck.drive(1.0)
    truck.frame(*tprs(0x20, 700.0))
    truck.drive(1.0)
    assert engine.resets.tprs_ignored == 1 and sum(refused(engine).values()) == 2


def test_tprs_during_a_warning_is_refused_and_the_warning_stays(config):
    engine = Engine(config)
    # restarted with an under-pressure warning on the rear-left tire (a leak found before)
    engine.resume(calibrated(warning_left=UNDER))
    truck = Truck(engine)
    truck.drive(2.0)
    truck.frame(*tprs(0xFF, 620.0))  # the low pressure as the new reference: the attack
    truck.drive(1.0)
    assert refused(engine) == {"warning active": 1}
    left, right = engine.wheels.wheels
    assert left.monitor.level == UNDER and right.monitor.level == NO_WARNING
    truck.out.clear()
    truck.drive(10.5)  # a TIRE1 period: the bus still hears the warning
    tire1 = OUT_DB.get_message_by_name("TIRE1")
    levels = {tire1.decode(f.data, decode_choices=False)["TireLocation"]:
              tire1.decode(f.data, decode_choices=False)["TirePressureThresholdDetection"]
              for f in truck.out if f.kind == "tire1"}
    assert levels == {0x10: UNDER, 0x11: NO_WARNING}
    assert [w["state"] for w in engine.calibration.status()["wheels"]] == ["calibrated"] * 2
    assert [w["reference_kpa"] for w in engine.calibration.status()["wheels"]] == \
        [REFERENCE_KPA] * 2
    # the command line may force it
    assert engine.request_reset(truck.t, Origin.COMMAND) is not None
    assert left.monitor.level == UNDER
    assert engine.request_reset(truck.t, Origin.COMMAND, force=True) is None
    assert left.monitor.level == NO_WARNING


def test_a_replayed_log_with_tprs_gives_the_daemons_answers(tmp_path, config):
    """Replay's receive filter lets TPRS through and its answers land in the output log, at
    the same instants frame by frame and through the compiled runs."""
    lines = []
    t = 1_700_000_000.0
    for k in range(250):  # 5 s at standstill, TPRS from the cluster at 2 s
        for name in ("HRW", "EEC1", "CCVS1", "ETC2"):
            m = IN_DB.get_message_by_name(name)
            data = m.encode({s.name: (1.0 if s.name == "TransActualGearRatio" else 0)
                             for s in m.signals})
            lines.append(f"({t + k * 0.02:.6f}) can0 {m.frame_id & 0x1FFFFFFF:08X}#"
                         f"{data.hex().upper()}")
        if k == 100:
            for loc in (0x10, 0x11):
                arb, data = tprs(loc, 800.0)
                lines.append(f"({t + k * 0.02 + 0.005:.6f}) can0 {arb:08X}#{data.hex().upper()}")
    log = tmp_path / "tprs.log"
    log.write_text("\n".join(lines) + "\n")
    cfg_path = tmp_path / "tirevs.yaml"
    data = yaml.safe_load(CONFIG.read_text())
    data["dbc"] = {k: [str((CONFIG.parent / p).resolve()) for p in v]
                   for k, v in {"context": ["../dbc/tirevs-context.dbc"], **data["dbc"]}.items()}
    data["truck"] = str(CONFIG.parent / data["truck"])
    data["calibration"] = {"enabled": True, "reset_sources": [CLUSTER]}
    cfg_path.write_text(yaml.safe_dump(data))
    outs = []
    for i, by_frame in enumerate((False, True, False)):
        out = tmp_path / f"out{i}"
        LogReplay.frame_by_frame = by_frame
        try:
            assert main(["replay", str(log), "--config", str(cfg_path), "-o", str(out)]) == 0
        finally:
            LogReplay.frame_by_frame = False
        outs.append((out / "tprs.tirevs.log").read_text())
    assert outs[0] == outs[1] == outs[2]
    tpri = [line for line in outs[0].splitlines() if " 18FDB933#" in line]
    assert [line.split("#")[1] for line in tpri] == ["1064FFFFFFFFFFFF", "1164FFFFFFFFFFFF"]
    t_answer = float(tpri[0].split(")")[0][1:])
    assert t + 2.005 + BATCH_S <= t_answer < t + 2.005 + BATCH_S + 0.03


# ------------------------------------------------------------------ tirevs calibrate
PERIOD_S = 0.02


@pytest.fixture
def channel() -> str:
    return f"tirevs-tprs-{uuid.uuid4()}"


def daemon_config(channel: str, tmp_path: Path, checkpoint: Path | None = None):
    cfg = calibrating(load_service_config(CONFIG).with_bus(channel=channel))
    return dataclasses.replace(cfg, service=dataclasses.replace(
        cfg.service, status_file=str(tmp_path / "status.json"), status_period_s=PERIOD_S,
        checkpoint_file=str(checkpoint or tmp_path / "checkpoint.json")))


def calibrate(capsys, *args: str) -> tuple[int, str, str]:
    code = main(["calibrate", *args])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_tirevs_calibrate_reaches_the_running_daemon(tmp_path, channel, capsys):
    status = tmp_path / "status.json"
    svc = Service(daemon_config(channel, tmp_path))
    svc.start()
    try:
        code, out, err = calibrate(capsys, "--status-file", str(status), "--reference",
                                 "0x10=800")
        assert (code, out, err) == (0, "accepted: every wheel learns its calibration again\n",
                                    "")
        cal = read_status(status)["health"]["calibration"]
        assert cal["resets"]["accepted"] == {"command": 1}
        assert [w["reference_kpa"] for w in cal["wheels"]] == \
            [800.0, pytest.approx(REFERENCE_KPA)]
        assert not list(tmp_path.glob("status.json.reset-*"))  # taken and removed
        code, out, _ = calibrate(capsys, "--status-file", str(status))
        assert code == 0  # a command reset is not rate-limited like the bus's
    finally:
        assert svc.stop()
    code, out, err = calibrate(capsys, "--status-file", str(status), "--timeout", "1")
    assert code == 2 and out == ""
    assert err.startswith("tirevs: error: no daemon: ") and err.count("\n") == 1


def test_tirevs_calibrate_is_refused_during_a_warning_unless_forced(tmp_path, channel,
                                                                    capsys):
    """A daemon restarted with an under-pressure warning (its checkpoint): a reset would
    make the low pressure the new reference, so only --force does it."""
    status = tmp_path / "status.json"
    checkpoint = tmp_path / "checkpoint.json"
    cfg = daemon_config(channel, tmp_path, checkpoint)
    write_checkpoint(checkpoint, calibrated(warning_left=UNDER), wall_time_s=time.time(),
                     fp=Engine(cfg).fingerprint)
    svc = Service(cfg)
    svc.start()
    try:
        code, out, _ = calibrate(capsys, "--status-file", str(status))
        assert (code, out) == (1, "refused: warning active; --force resets anyway\n")
        cal = read_status(status)["health"]["calibration"]
        assert cal["resets"]["refused"] == {"warning active": 1}
        assert [w["state"] for w in cal["wheels"]] == ["calibrated", "calibrated"]
        code, out, _ = calibrate(capsys, "--status-file", str(status), "--force")
        forced = "accepted: every wheel learns its calibration again (forced during a warning)"
        assert (code, out) == (0, forced + "\n")
        cal = read_status(status)["health"]["calibration"]
        assert cal["resets"] == {"accepted": {"command": 1}, "refused": {"warning active": 1}}
        assert [w["state"] for w in cal["wheels"]] == ["learning", "learning"]
        # tirevs health shows it, wheel by wheel
        main(["health", "--status-file", str(status)])
        lines = capsys.readouterr().out.splitlines()
        assert lines[1].startswith("  rear-left (0x10): learning, 0 %")
        assert lines[-1].startswith("  resets accepted: command 1; refused: warning active 1")
    finally:
        assert svc.stop()


def test_bad_input_and_no_status_file_exit_2(tmp_path, capsys):
    for args in (["--status-file", str(tmp_path / "none.json")],
                 ["--status-file", str(tmp_path / "none.json"), "--reference", "0x10"],
                 ["--status-file", str(tmp_path / "none.json"), "--reference", "0x10=-3"]):
        code, out, err = calibrate(capsys, *args)
        assert code == 2 and out == "" and err.startswith("tirevs: error: ")
        assert err.count("\n") == 1
    cfg = tmp_path / "c.yaml"
    cfg.write_text("service: {}\n")
    code, _, err = calibrate(capsys, str(cfg))
    assert code == 2 and "service.status_file: not set" in err


def test_the_daemon_answers_tprs_on_the_bus(tmp_path, channel):
    """TPRS through the daemon's own receive filter, TPRI back on the bus (the daemon's
    send path), and nothing for a TPRS to another node."""
    cfg = daemon_config(channel, tmp_path)
    bus = can.Bus(interface="virtual", channel=channel)
    svc = Service(cfg)
    svc.start()
    standstill = []
    try:
        for name in ("HRW", "EEC1", "CCVS1", "ETC2"):
            m = IN_DB.get_message_by_name(name)
            data = m.encode({s.name: (1.0 if s.name == "TransActualGearRatio" else 0)
                             for s in m.signals})
            standstill.append(bus.send_periodic(
                can.Message(arbitration_id=m.frame_id & 0x1FFFFFFF, data=data), 0.02))
        deadline = time.monotonic() + 10.0
        while not svc.health().get("frames_read"):
            assert time.monotonic() < deadline, "the daemon hears nothing"
            bus.recv(0.05)
        for da, loc in ((0x34, 0x10), (US, 0x10), (US, 0x11)):  # the first is not ours
            arb, data = tprs(loc, 800.0, da=da)
            bus.send(can.Message(arbitration_id=arb, data=data))
        answers = []
        deadline = time.monotonic() + 10.0
        while len(answers) < 2:
            assert time.monotonic() < deadline, f"TPRI answers so far: {answers}"
            msg = bus.recv(0.1)
            if msg is not None and msg.arbitration_id & 0x03FFFF00 == 0xFDB900:
                answers.append((msg.arbitration_id, TPRI.decode(msg.data)))
        assert answers == [(0x18FDB933, {"TireLocation": 0x10, "ReferenceTirePressure": 800}),
                           (0x18FDB933, {"TireLocation": 0x11, "ReferenceTirePressure": 800})]
        # the snapshot follows within a scan period (0.1 s)
        while not (cal := svc.health()["calibration"])["resets"]["accepted"]:
            assert time.monotonic() < deadline, cal
            bus.recv(0.05)
        assert cal["resets"]["accepted"] == {"bus": 1}
        assert cal["bus"]["tprs_frames"] == 2  # the TPRS to 0x34 was not ours
    finally:
        for task in standstill:
            task.stop()
        assert svc.stop()
        bus.shutdown()


def test_the_metrics_carry_the_calibration(config):
    from tirevs.daemon.metrics import metric_families, metrics_text

    engine = Engine(config)
    engine.resume(calibrated(warning_left=UNDER))
    truck = Truck(engine)
    truck.drive(2.0)
    truck.frame(*tprs(0xFF, 800.0))
    truck.drive(1.0)
    assert engine.request_reset(truck.t, Origin.COMMAND, force=True) is None
    health = {"calibration": {**engine.calibration.status(), "bus": engine.resets.status()}}
    families = {f.name: f for f in metric_families(health)}
    wheel = ("rear-left", "0x10")
    assert dict(families["tirevs_calibration_calibrated"].samples)[wheel] == 0.0
    assert dict(families["tirevs_calibration_progress_ratio"].samples)[wheel] == 0.0
    assert dict(families["tirevs_calibration_reference_pressure_pascals"].samples)[wheel] == \
        pytest.approx(REFERENCE_KPA * 1000.0)
    assert families["tirevs_calibration_resets_accepted_total"].samples == ((("command",), 1.0),)
    assert families["tirevs_calibration_resets_refused_total"].samples == \
        ((("warning active",), 1.0),)
    assert families["tirevs_tprs_frames_received_total"].samples == (((), 1.0),)
    text = metrics_text(list(families.values()))
    assert '# TYPE tirevs_calibration_resets_refused_total counter' in text
    assert 'tirevs_calibration_resets_refused_total{reason="warning active"} 1' in text
    assert not [f for f in metric_families({}) if f.name.startswith("tirevs_calibration")]
