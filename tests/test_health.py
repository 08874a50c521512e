"""The status file (tirevs.daemon.health) and ``tirevs health``: the verdict rules on documents
made here, the atomic write, and the daemon's own status thread on the virtual bus.

Synchronisation with the daemon is by its report callbacks (after every poll that sends
frames, so at least at 10 Hz) and Events, never by sleeping: the status thread writes every
20 ms, so the file a callback reads is at most one period behind.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import signal
import stat
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import can
import cantools
import pytest
import yaml

from tirevs.cli import main
from tirevs.config import load_service_config
from tirevs.daemon.health import (
    DEFAULT_MAX_AGE_S,
    STATUS_FORMAT,
    StatusWriter,
    check_status_file,
    evaluate,
    read_status,
    status_document,
    status_file_of,
    write_status,
)
from tirevs.daemon.service import Service
from tirevs.errors import ConfigError, TirevsError

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "paper-truck-virtual.yaml"
IN_DB = cantools.database.load_file(str(ROOT / "dbc" / "tirevs-inputs.dbc"))
PERIOD_S = 0.02  # the status period in the daemon tests

pytestmark = pytest.mark.timeout(60)


# ------------------------------------------------------------------ the rules, on documents
def wheel(name: str, valid: bool = True, reason: str = "ok") -> dict:
    return {"name": name, "location": 0x10, "valid": valid, "reason": reason, "warning": 0}


def document(*, monotonic_s: float = 100.0, boot: str | None = "boot-a", pid: int = 4242,
             period_s: float = 1.0, **health) -> dict:
    """A status document of a daemon that is running, reading, estimating and sending."""
    h = {"state": "running", "uptime_s": 60.0, "failure": None, "frames_read": 3000,
         "frames_sent": 600, "send_errors": 0, "last_send_error": None,
         "last_sent_age_s": 0.05, "wheels": [wheel("rear-left"), wheel("rear-right")]}
    h.update(health)
    return status_document(h, period_s=period_s, pid=pid, monotonic_s=monotonic_s,
                           time_s=1.7e9, boot=boot)


def judge(doc: dict, *, now: float = 100.5, boot: str | None = "boot-a", alive=True,
          max_age_s: float | None = None):
    return evaluate(doc, now_monotonic_s=now, boot=boot, max_age_s=max_age_s,
                    alive=lambda pid: alive)


def test_a_running_daemon_with_valid_wheels_that_sends_is_healthy():
    v = judge(document())
    assert v.healthy, v.reason
    assert v.line().startswith("healthy: running 60 s, 2/2 wheels valid")
    # one wheel of two is enough, and the other is named
    v = judge(document(wheels=[wheel("rear-left"), wheel("rear-right", False,
                                                          "wheel speed stale")]))
    assert v.healthy and "1/2 wheels valid" in v.reason
    assert "rear-right: wheel speed stale" in v.reason


@pytest.mark.parametrize("health, expected", [
    ({"wheels": [wheel("rear-left", False, "wheel speed stale"),
                 wheel("rear-right", False, "vehicle speed stale")]},
     ("inputs stale or missing, no valid estimate: rear-left: wheel speed stale; "
      "rear-right: vehicle speed stale")),
    ({"wheels": []}, "no valid estimate: no estimate yet"),
    ({"frames_read": 0, "wheels": [], "last_sent_age_s": None}, "no input frames received"),
    ({"last_sent_age_s": 9.0, "send_errors": 90,
      "last_send_error": "CanOperationError: Failed to transmit: [Errno 105] No buffer "
                         "space available"},
     "no frame sent on the bus for 9.5 s (90 send errors, last: CanOperationError"),
    ({"last_sent_age_s": None}, "no frame sent on the bus yet (0 send errors)"),
    ({"state": "stopped", "failure": "observer: ZeroDivisionError: engine bug"},
     "has stopped on an error: observer: ZeroDivisionError"),
    ({"state": "stopping"}, "is stopping"),
    ({"state": "not started"}, "the daemon is not started"),
])
def test_what_makes_a_daemon_unhealthy(health, expected):
    v = judge(document(**health))
    assert not v.healthy
    assert expected in v.reason, v.reason
    assert v.line().startswith("unhealthy: ") and "\n" not in v.line()


def test_a_gone_process_a_stale_file_and_an_earlier_boot_are_unhealthy():
    v = judge(document(), alive=False)
    assert not v.healthy and "(pid 4242) is not running" in v.reason
    # written 6 s ago: older than the default of 5 s (three periods of 1 s are less)
    v = judge(document(), now=106.0)
    assert not v.healthy and "not been updated for 6.0 s (max 5 s)" in v.reason
    assert judge(document(), now=106.0, max_age_s=10.0).healthy
    # a slow writer gets three periods
    assert judge(document(period_s=10.0), now=125.0).healthy
    assert not judge(document(period_s=10.0), now=131.0).healthy
    v = judge(document(), boot="boot-b")
    assert not v.healthy and "earlier boot" in v.reason
    assert judge(document(boot=None), boot="boot-b").healthy  # no boot id: not compared


def test_the_time_since_the_last_frame_sent_counts_from_the_status_write():
    # sent 1 s before a write that is 4.5 s old: 5.5 s without a frame
    v = judge(document(last_sent_age_s=1.0), now=104.5)
    assert not v.healthy and "for 5.5 s" in v.reason
    assert DEFAULT_MAX_AGE_S == 5.0


# ------------------------------------------------------------------ the file
def test_the_status_file_is_written_atomically_and_readable_by_others(tmp_path):
    path = tmp_path / "status.json"
    write_status(path, document())
    doc = read_status(path)
    assert doc["format"] == STATUS_FORMAT and doc["pid"] == 4242
    assert doc["health"]["wheels"][0]["name"] == "rear-left"
    assert stat.S_IMODE(path.stat().st_mode) & 0o044 == 0o044
    assert [p.name for p in tmp_path.iterdir()] == ["status.json"]  # no temporary left

    # a reader never sees a torn document while the writer rewrites it
    big = document(wheels=[wheel(f"wheel-{i}") for i in range(400)])
    write_status(path, big)
    done = threading.Event()

    def rewrite() -> None:
        for i in range(300):
            big["health"]["uptime_s"] = float(i)
            write_status(path, big)
        done.set()
    writer = threading.Thread(target=rewrite)
    writer.start()
    reads = 0
    while not done.is_set():
        assert len(read_status(path)["health"]["wheels"]) == 400
        reads += 1
    writer.join()
    assert reads > 0 and read_status(path)["health"]["uptime_s"] == 299.0


def test_missing_corrupt_and_foreign_files_are_unhealthy(tmp_path):
    v = check_status_file(tmp_path / "none.json")
    assert not v.healthy and v.reason.startswith("no status file ")
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "tirevs-status/1", "he')  # what a power cut may leave
    v = check_status_file(bad)
    assert not v.healthy and "is not JSON" in v.reason
    bad.write_text(json.dumps({"format": "other", "health": {}}))
    v = check_status_file(bad)
    assert not v.healthy and "is not a tirevs status file" in v.reason


def test_a_write_failure_is_reported_at_start_and_logged_once_later(tmp_path, caplog):
    caplog.set_level(logging.INFO, logger="tirevs.daemon.health")
    done = threading.Event()
    writer = StatusWriter(tmp_path / "no-such-dir" / "status.json", dict, 0.01, done)
    with pytest.raises(TirevsError, match=r"cannot write the status file .*no-such-dir"):
        writer.check()
    # once running, failures are logged once per distinct error and retried
    path = tmp_path / "run" / "status.json"
    path.parent.mkdir()
    calls = []
    again = threading.Event()

    def snapshot() -> dict:
        calls.append(1)
        if len(calls) == 3:
            path.parent.rename(tmp_path / "gone")
        if len(calls) == 8:
            (tmp_path / "gone").rename(path.parent)
        if len(calls) == 10:
            again.set()
        return {"state": "running"}
    writer = StatusWriter(path, snapshot, 0.001, done)
    writer.start()
    try:
        assert again.wait(10.0)
    finally:
        done.set()
        assert writer.join(5.0)
    errors = [r for r in caplog.records if "cannot write the status file" in r.getMessage()]
    assert len(errors) == 1 and errors[0].levelno == logging.ERROR
    assert any("written again" in r.getMessage() for r in caplog.records)
    assert read_status(path)["health"] == {"state": "running"}


def gateway_config(folder: Path) -> Path:
    """docker/tirevs.yaml, the image's configuration, with the image's folders replaced by
    the repository (for configs/ and dbc/) and ``folder`` (for the status and checkpoint
    files)."""
    text = (ROOT / "docker" / "tirevs.yaml").read_text()
    assert "/usr/local/share/tirevs/" in text and "/run/tirevs/status.json" in text
    text = text.replace("/usr/local/share/tirevs/", f"{ROOT}/").replace(
        "/run/tirevs/status.json", str(folder / "status.json")).replace(
        "/run/tirevs/tirevs.prom", str(folder / "tirevs.prom")).replace(
        "/var/lib/tirevs/", f"{folder}/")
    path = folder / "tirevs.yaml"
    path.write_text(text)
    return path


def test_status_file_settings_are_checked(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("service: {status_file: /run/tirevs/status.json}\n")
    assert status_file_of(cfg) == Path("/run/tirevs/status.json")
    cfg.write_text("service: {queue_size: 10}\n")
    with pytest.raises(ConfigError, match=r"service.status_file: not set"):
        status_file_of(cfg)
    cfg.write_text("service: {status_file: run/status.json}\n")
    with pytest.raises(ConfigError, match=r"c.yaml: service.status_file: must be an absolute"):
        status_file_of(cfg)
    cfg.write_text("service: {status_file: /s.json, status_period_s: 0}\n")
    with pytest.raises(ConfigError, match=r"service.status_period_s: must be > 0"):
        status_file_of(cfg)
    shipped = load_service_config(gateway_config(tmp_path)).service
    assert shipped.status_file == str(tmp_path / "status.json")
    assert shipped.status_period_s == 1.0
    assert load_service_config(CONFIG).service.status_file == ""  # none unless asked for


def test_the_command_line(tmp_path, capsys):
    path = tmp_path / "status.json"
    write_status(path, status_document(document()["health"], period_s=1.0, pid=os.getpid(),
                                       monotonic_s=time.monotonic(), time_s=time.time(),
                                       boot=None))
    assert main(["health", "--status-file", str(path)]) == 0
    assert capsys.readouterr().out.startswith("healthy: running 60 s")
    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"service: {{status_file: {tmp_path / 'other.json'}}}\n")
    assert main(["health", str(cfg)]) == 1
    assert capsys.readouterr().out.startswith("unhealthy: no status file ")
    cfg.write_text("service: {}\n")
    assert main(["health", str(cfg)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("tirevs: error: ") and "service.status_file: not set" in err
    assert main(["health", "--status-file", str(path), "--max-age", "0"]) == 1
    with pytest.raises(SystemExit) as exc:
        main(["health"])  # one of CONFIG and --status-file
    assert exc.value.code == 2


# ------------------------------------------------------------------ the daemon's own file
def input_message(name: str, **signals: float) -> can.Message:
    msg = IN_DB.get_message_by_name(name)
    data = msg.encode({s.name: signals.get(s.name, 0) for s in msg.signals})
    return can.Message(arbitration_id=msg.frame_id & 0x1FFFFFFF, is_extended_id=True,
                       data=data)


def steady_drive() -> list[tuple[can.Message, float]]:
    """(frame, period [s]): 50.4 km/h with 76 % torque, which holds the paper's truck."""
    kmh = 50.4
    return [(input_message("HRW", FrontLeftWheelSpeed=kmh, FrontRightWheelSpeed=kmh,
                           RearLeftWheelSpeed=kmh, RearRightWheelSpeed=kmh), 0.02),
            (input_message("EEC1", ActualEnginePercentTorque=76.0, EngineSpeed=1200), 0.02),
            (input_message("CCVS1", WheelBasedVehicleSpeed=kmh), 0.1),
            (input_message("ETC2", TransActualGearRatio=1.0, TransCurrentGear=12), 0.1),
            (input_message("EBC2", FrontAxleSpeed=kmh), 0.1),
            (input_message("VDS", NavigationBasedVehicleSpeed=kmh), 1.0)]


@pytest.fixture
def channel() -> str:
    return f"tirevs-health-{uuid.uuid4()}"


@pytest.fixture
def truck(channel):
    bus = can.Bus(interface="virtual", channel=channel)
    tasks: list = []
    yield bus, tasks
    for t in tasks:
        t.stop()
    bus.shutdown()


def with_status(channel: str, path: Path):
    cfg = load_service_config(CONFIG).with_bus(channel=channel)
    return dataclasses.replace(cfg, service=dataclasses.replace(
        cfg.service, status_file=str(path), status_period_s=PERIOD_S))


def wait_verdict(svc: Service, path: Path, healthy: bool, timeout_s: float = 15.0):
    """Wait until the status file gives the verdict, re-checked at each report callback."""
    cond = threading.Condition()

    def wake(_reports) -> None:
        with cond:
            cond.notify_all()
    unsubscribe = svc.subscribe_reports(wake)
    deadline = time.monotonic() + timeout_s
    try:
        with cond:
            while (v := check_status_file(path)).healthy != healthy:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    pytest.fail(f"still {v.line()!r} after {timeout_s} s")
                cond.wait(remaining)
        return v
    finally:
        unsubscribe()


def test_the_daemon_is_healthy_while_it_publishes_and_not_when_inputs_stop(
        tmp_path, channel, truck, capsys):
    path = tmp_path / "status.json"
    svc = Service(with_status(channel, path))
    svc.start()
    try:
        # the first status is written before start() returns
        v = check_status_file(path)
        assert not v.healthy and "no input frames received" in v.reason
        bus, tasks = truck
        tasks.extend(bus.send_periodic(m, p) for m, p in steady_drive())
        v = wait_verdict(svc, path, healthy=True)
        assert "2/2 wheels valid" in v.reason
        assert main(["health", "--status-file", str(path)]) == 0
        out = capsys.readouterr().out
        assert out.startswith("healthy: ")
        # where the wheel torque's scale is from: the config's 400 N m (no EC1 on this bus)
        assert ("  reference torque: 400 N m from the config; EC1 received 0, bad 0"
                in out.splitlines())
        doc = read_status(path)
        assert doc["pid"] == os.getpid() and doc["period_s"] == PERIOD_S
        assert doc["health"]["frames_sent"] > 0 and doc["health"]["last_sent_age_s"] < 1.0

        for t in tasks:
            t.stop()  # the truck's ECUs go quiet: the wheels turn stale within ~1 s
        v = wait_verdict(svc, path, healthy=False)
        assert "inputs stale or missing" in v.reason and "stale" in v.reason
        assert main(["health", "--status-file", str(path)]) == 1
        assert capsys.readouterr().out.startswith("unhealthy: inputs stale")
    finally:
        assert svc.stop()
    # the status thread is joined with the others and leaves the final state behind
    assert not [t for t in threading.enumerate() if t.name.startswith("tirevs-status")
                and channel in t.name]
    assert read_status(path)["health"]["state"] == "stopped"
    v = check_status_file(path)
    assert not v.healthy and "has stopped" in v.reason


def test_a_status_file_that_cannot_be_written_stops_the_start(tmp_path, channel):
    svc = Service(with_status(channel, tmp_path / "missing" / "status.json"))
    with pytest.raises(TirevsError, match="service.status_file"):
        svc.start()
    assert svc.bus is None  # failed before the bus was opened
    assert not [t for t in threading.enumerate() if channel in t.name]


KILL_SCRIPT = """
import sys
from tirevs.cli import main
sys.exit(main(["run", sys.argv[1], "-c", sys.argv[2]]))
"""


def test_a_killed_daemon_is_unhealthy(tmp_path, channel):
    """SIGKILL leaves a status file that says "running": the pid check catches it."""
    path = tmp_path / "status.json"
    data = yaml.safe_load(CONFIG.read_text())
    data["dbc"] = {k: [str((CONFIG.parent / p).resolve()) for p in v]
                   for k, v in {"context": ["../dbc/tirevs-context.dbc"], **data["dbc"]}.items()}
    data["truck"] = str(CONFIG.parent / data["truck"])
    data["service"].update(status_file=str(path), status_period_s=0.1)
    cfg = tmp_path / "tirevs.yaml"
    cfg.write_text(yaml.safe_dump(data))
    proc = subprocess.Popen([sys.executable, "-c", KILL_SCRIPT, str(cfg), channel],
                            stderr=subprocess.PIPE, text=True)
    try:
        for line in proc.stderr:
            if "listening on" in line:
                break
        v = check_status_file(path)
        assert not v.healthy and "no input frames received" in v.reason
        assert read_status(path)["pid"] == proc.pid
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(10)
        proc.stderr.close()
    assert read_status(path)["health"]["state"] == "running"
    v = check_status_file(path)
    assert not v.healthy and f"(pid {proc.pid}) is not running" in v.reason
