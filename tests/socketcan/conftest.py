"""SocketCAN tests: the daemon on a real kernel CAN interface, can-utils on the other side.

Tests marked ``socketcan`` (every test in this folder) need a vcan interface that is up, and
can-utils. They run when ``TIREVS_TEST_CHANNEL`` names one, or when ``vcan0`` is usable; they
are skipped otherwise, with the reason. A channel named in ``TIREVS_TEST_CHANNEL`` that cannot
be used is an error rather than a skip: whoever set it wants these tests to run. Tests that
change the interface (link down, queue length) also need CAP_NET_ADMIN (root, or ``sudo -n``)
and are skipped without it.

On a Linux machine::

    sudo modprobe vcan; sudo ip link add dev vcan0 type vcan; sudo ip link set vcan0 up
    TIREVS_TEST_CHANNEL=vcan0 python3 -m pytest -m socketcan tests/socketcan

Where the kernel has no SocketCAN, ``.ci/run`` runs this folder in a QEMU VM that has
(../shared/tools/vcan-vm), with the drive made beforehand on the host (``prepare.py``,
``TIREVS_TEST_DRIVE_DIR``). ``TIREVS_TEST_KEEP_DIR=DIR`` keeps the recordings and the
daemon's log there. The figures the tests measure are printed at the end of the session.
"""

from __future__ import annotations

import logging
import subprocess
from pathlib import Path

import pytest
import vcanlib

_FOUND: tuple[str | None, str, bool] | None = None


def _found() -> tuple[str | None, str, bool]:
    global _FOUND
    if _FOUND is None:
        _FOUND = vcanlib.find_channel()
    return _FOUND


def pytest_collection_modifyitems(config, items):
    marked = [item for item in items if item.get_closest_marker("socketcan")]
    if not marked:
        return
    channel, why, asked = _found()
    if channel is None and not asked:
        skip = pytest.mark.skip(reason=why)
        for item in marked:
            item.add_marker(skip)


def pytest_report_header(config):
    channel, why, _ = _found()
    return f"socketcan: {channel} ({why})" if channel else f"socketcan: tests skipped: {why}"


def pytest_terminal_summary(terminalreporter):
    if vcanlib.REPORT:
        terminalreporter.section("SocketCAN figures")
        for line in vcanlib.REPORT:
            terminalreporter.write_line(line)


@pytest.fixture(scope="session")
def channel() -> str:
    """The vcan interface the tests use (the test fails if TIREVS_TEST_CHANNEL names one
    that is not usable)."""
    ch, why, _ = _found()
    if ch is None:
        pytest.fail(f"{vcanlib.CHANNEL_ENV} is set but {why}", pytrace=False)
    return ch


@pytest.fixture
def net(channel):
    """``ip``/``tc`` on the channel with the rights to change it; everything it changed is
    undone afterwards (link up, queue length, root qdisc)."""
    prefix, why = vcanlib.Net.find_prefix(channel)
    if prefix is None:
        pytest.skip(why)
    n = vcanlib.Net(channel, prefix)
    try:
        yield n
    finally:
        n.restore()


@pytest.fixture(scope="session")
def drive(tmp_path_factory) -> dict:
    """The drive every test plays: a candump -L log made by ``tirevs simulate`` and its
    ground truth; from ``TIREVS_TEST_DRIVE_DIR`` when prepared beforehand (prepare.py)."""
    import os
    prepared = os.environ.get(vcanlib.DRIVE_ENV)
    if prepared:
        out = Path(prepared)
    else:
        out = tmp_path_factory.mktemp("drive")
        res = subprocess.run(vcanlib.tirevs_command(*vcanlib.simulate_args(out)),
                             capture_output=True, text=True, timeout=900, check=False)
        assert res.returncode == 0, res.stderr
    log, truth = out / "drive.log", out / "truth.csv"
    assert log.is_file() and truth.is_file(), f"no drive.log and truth.csv in {out}"
    frames = vcanlib.read_log(log)
    return {"log": log, "truth": truth, "frames": frames,
            "duration_s": frames[-1].t - frames[0].t, "truth_by_loc": vcanlib.truth(truth)}


@pytest.fixture(scope="session")
def config(channel):
    """The paper truck's service configuration on ``socketcan`` / the test channel."""
    from tirevs.config import load_service_config
    return load_service_config(vcanlib.CONFIG).with_bus("socketcan", channel, None)


@pytest.fixture(scope="session")
def jit(drive, config, tmp_path_factory):
    """This process's numba functions loaded (an offline replay of the drive's first second):
    the in-process daemons are then up to speed from their first frame."""
    part = tmp_path_factory.mktemp("jit")
    log, _ = vcanlib.cut_log(drive["frames"], part / "first-second.log",
                             t_to=drive["frames"][0].t + 1.0)
    vcanlib.offline_replay(config, log, part)


@pytest.fixture(scope="session")
def decoder():
    return vcanlib.Decoder()


@pytest.fixture
def daemon(config, jit, monkeypatch, caplog):
    """Start the daemon in this process: ``daemon()`` returns a started
    :class:`tirevs.daemon.service.Service` on the test channel, which opens its own bus with the
    kernel filters as ``tirevs run`` does, and its engine, which records every poll (see
    :func:`vcanlib.recording_engine_class`). Services still running at the end are stopped.
    The service's log (INFO and up) is in ``caplog``."""
    import tirevs.daemon.service
    cls = vcanlib.recording_engine_class()
    monkeypatch.setattr(tirevs.daemon.service, "Engine", cls)
    caplog.set_level(logging.INFO, logger="tirevs")
    started = []

    def start(cfg=config):
        service = tirevs.daemon.service.Service(cfg)
        engine = cls.instances[-1]
        service.start()
        started.append(service)
        return service, engine

    yield start
    for service in started:
        assert service.stop(60), "the service did not stop"
