"""Living under systemd (tirevs.daemon.systemd) and the command line's log levels: the
journal's stderr protocol, sd_notify over a real unix datagram socket, -v/-q anywhere."""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import socket
import subprocess
import sys
import threading
import uuid
from pathlib import Path

import pytest

from tirevs import cli
from tirevs.config import load_service_config
from tirevs.daemon.run import run_service
from tirevs.daemon.status import log_wheel_warning
from tirevs.daemon.systemd import JournalFormatter, SystemdNotifier, stderr_is_journal
from tirevs.datatypes import Estimate
from tirevs.engine.report import Reason, WheelReport
from tirevs.engine.warning import EXTREME_UNDER, NO_WARNING, NOT_AVAILABLE, UNDER

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "paper-truck-virtual.yaml"

pytestmark = pytest.mark.timeout(60)


# ------------------------------------------------------------------ -v / -q
@pytest.mark.parametrize("argv,level", [
    (["run", "C"], logging.INFO),
    (["run", "C", "-v"], logging.DEBUG),
    (["-v", "run", "C"], logging.DEBUG),
    (["run", "C", "-q"], logging.WARNING),
    (["-q", "run", "C", "-q"], logging.ERROR),
    (["health", "C"], logging.WARNING),
    (["health", "C", "-v"], logging.INFO),
    (["-v", "health", "C", "-v"], logging.DEBUG),
    (["health", "C", "-q"], logging.ERROR),
    (["replay", "x.log", "--quiet"], logging.ERROR),
    (["-vvv", "reproduce"], logging.DEBUG),
])
def test_verbosity_counts_before_and_after_the_command(argv, level):
    assert cli._log_level(cli.build_parser().parse_args(argv)) == level


def test_every_command_takes_v_and_q():
    parser = cli.build_parser()
    for name in ("reproduce", "observability", "simulate", "run", "demo", "replay", "health"):
        sub = parser._subparsers._group_actions[0].choices[name]  # type: ignore[union-attr]
        flags = {s for a in sub._actions for s in a.option_strings}
        assert {"-v", "--verbose", "-q", "--quiet"} <= flags, name


# ------------------------------------------------------------------ the journal
def record(level: int, msg: str, exc: bool = False) -> logging.LogRecord:
    exc_info = None
    if exc:
        try:
            raise ValueError("boom")
        except ValueError:
            exc_info = sys.exc_info()
    return logging.LogRecord("tirevs.daemon.service", level, __file__, 1, msg, (), exc_info)


def test_journal_lines_carry_their_priority_on_every_line_and_no_time_stamp():
    f = JournalFormatter()
    assert f.format(record(logging.INFO, "listening")) == \
        "<6>INFO tirevs.daemon.service: listening"
    assert f.format(record(logging.WARNING, "x")).startswith("<4>WARNING ")
    assert f.format(record(logging.ERROR, "x")).startswith("<3>")
    assert f.format(record(logging.CRITICAL, "x")).startswith("<2>")
    assert f.format(record(logging.DEBUG, "x")).startswith("<7>")
    lines = f.format(record(logging.ERROR, "failed\nsecond", exc=True)).splitlines()
    assert len(lines) > 3 and all(line.startswith("<3>") for line in lines)
    assert any("ValueError: boom" in line for line in lines)


def test_journal_stream_is_recognised_by_its_device_and_inode(tmp_path):
    with open(tmp_path / "a", "w") as a, open(tmp_path / "b", "w") as b:
        st = os.fstat(a.fileno())
        env = {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}
        assert stderr_is_journal(a, env)
        assert not stderr_is_journal(b, env)  # stderr redirected elsewhere
        assert not stderr_is_journal(a, {})
        assert not stderr_is_journal(a, {"JOURNAL_STREAM": "garbage"})


def test_tirevs_run_writes_journal_lines_when_stderr_is_the_journal(tmp_path):
    """The command itself, as systemd runs it: stderr a stream named by JOURNAL_STREAM."""
    err_path = tmp_path / "stderr"
    cmd = [sys.executable, "-m", "tirevs", "run", str(CONFIG), "-c",
           f"tirevs-journal-{uuid.uuid4()}", "--duration", "0.3"]
    with open(err_path, "w") as err:
        st = os.fstat(err.fileno())
        env = {**os.environ, "JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}",
               "PYTHONPATH": str(ROOT)}
        env.pop("NOTIFY_SOCKET", None)
        proc = subprocess.run(cmd, stderr=err, stdout=subprocess.PIPE, env=env, timeout=120)
    assert proc.returncode == 0
    lines = err_path.read_text().splitlines()
    assert any(line.startswith("<6>INFO tirevs.daemon.service: listening on") for line in lines)
    assert lines and all(line[:1] == "<" and line[2:3] == ">" for line in lines), lines
    # with -q after the command, the INFO lines are gone
    with open(err_path, "w") as err:
        proc = subprocess.run(cmd + ["-q"], stderr=err, env={**env}, timeout=120)
    assert proc.returncode == 0 and err_path.read_text() == ""


# ------------------------------------------------------------------ warnings
def report(level: int) -> WheelReport:
    e = Estimate(t_s=1.0, v_mps=14.0, omega_radps=29.0, temperature_degc=30.0,
                 pressure_pa=6.0e5, radius_m=0.48, crr=0.006)
    return WheelReport(t_s=1.0, name="rear-left", location=0x10, estimate=e, valid=True,
                       reason=Reason.OK, warning=level, loss_fraction=0.2, quality=3)


@pytest.mark.parametrize("level,logged", [(UNDER, logging.WARNING),
                                          (EXTREME_UNDER, logging.WARNING),
                                          (NO_WARNING, logging.INFO),
                                          (NOT_AVAILABLE, logging.INFO)])
def test_a_cleared_warning_is_logged_at_info(caplog, level, logged):
    caplog.set_level(logging.DEBUG, logger="tirevs.daemon.service")
    log_wheel_warning(report(level))
    (rec,) = [r for r in caplog.records if "wheel rear-left" in r.getMessage()]
    assert rec.levelno == logged


# ------------------------------------------------------------------ sd_notify
class Listener:
    """The service manager's end: a unix datagram socket read on a thread as it fills."""

    def __init__(self, address: str) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(address)
        self.sock.settimeout(0.2)
        self.messages: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.messages.append(self.sock.recv(4096).decode("utf-8"))
            except TimeoutError:
                pass

    def close(self) -> list[str]:
        self._stop.set()
        self._thread.join()
        self.sock.setblocking(False)
        while True:
            try:
                self.messages.append(self.sock.recv(4096).decode("utf-8"))
            except BlockingIOError:
                break
        self.sock.close()
        return self.messages


def test_the_daemon_notifies_ready_watchdog_status_and_stopping(tmp_path, monkeypatch):
    path = tmp_path / "notify.sock"
    listener = Listener(str(path))
    monkeypatch.setenv("NOTIFY_SOCKET", str(path))
    monkeypatch.setenv("WATCHDOG_USEC", "200000")  # WATCHDOG=1 every 0.1 s
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    cfg = load_service_config(CONFIG).with_bus(channel=f"tirevs-notify-{uuid.uuid4()}")
    cfg = dataclasses.replace(cfg, service=dataclasses.replace(cfg.service,
                                                               health_period_s=0.25))
    try:
        assert run_service(cfg, duration_s=1.0) == 0
    finally:
        messages = listener.close()
    assert messages[0].split("\n")[0] == "READY=1"
    assert messages[0].split("\n")[1].startswith("STATUS=listening on Virtual bus channel")
    assert messages[-1] == "STOPPING=1"
    pings = messages.count("WATCHDOG=1")
    # 1 s at one per 0.1 s; a slow machine may lose a few ticks, never gain
    assert 4 <= pings <= 11, messages
    assert any(m.startswith("STATUS=frames read ") for m in messages)


def test_notify_reaches_an_abstract_socket():
    name = f"tirevs-test-{uuid.uuid4()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(5)
    try:
        n = SystemdNotifier.from_environment({"NOTIFY_SOCKET": "@" + name})
        assert n is not None and n.watchdog_period_s is None
        assert n.ready("up")
        assert sock.recv(4096) == b"READY=1\nSTATUS=up"
        n.close()
    finally:
        sock.close()


def test_the_watchdog_follows_systemds_variables():
    env = {"NOTIFY_SOCKET": "/run/x", "WATCHDOG_USEC": "30000000"}
    assert SystemdNotifier.from_environment(env).watchdog_period_s == 15.0
    other = {**env, "WATCHDOG_PID": str(os.getpid() + 1)}  # meant for another process
    assert SystemdNotifier.from_environment(other).watchdog_period_s is None
    assert SystemdNotifier.from_environment({}) is None
    assert SystemdNotifier.from_environment({"NOTIFY_SOCKET": "relative"}) is None


def test_a_notify_socket_that_is_gone_is_logged_once_and_not_fatal(tmp_path, caplog):
    n = SystemdNotifier(str(tmp_path / "missing.sock"))
    assert not n.watchdog() and not n.watchdog()
    assert len([r for r in caplog.records if "cannot notify systemd" in r.getMessage()]) == 1
    assert math.isfinite(n.sent) and n.sent == 0
    n.close()


def test_a_full_notify_socket_drops_messages_instead_of_blocking(tmp_path):
    """systemd not reading (busy): the daemon's loop must not wait on it."""
    path = tmp_path / "busy.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    n = SystemdNotifier(str(path))
    try:
        results = [n.watchdog() for _ in range(5000)]  # far more than a socket queue holds
    finally:
        n.close()
        sock.close()
    assert results[0] and not results[-1] and n.sent < 5000
