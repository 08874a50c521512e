"""Where the bus comes from (tirevs.daemon.bus): python-can's configuration (environment,
``~/.canrc``), then the service config's ``bus`` section, then the command line.

python-can reads its files with :func:`can.util.load_config`; the tests give it a temporary
HOME and only ``~/.canrc`` to read, so that neither the machine's ``/etc/can.conf`` nor the
developer's own files count.
"""

from __future__ import annotations

import logging
import uuid
from pathlib import Path

import can
import can.util
import pytest
import yaml

from tirevs import cli
from tirevs.config import BusConfig, load_service_config
from tirevs.daemon.bus import VIRTUAL_CHANNEL, open_bus, resolve_bus
from tirevs.daemon.service import Service
from tirevs.errors import TirevsError

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "paper-truck-virtual.yaml"

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def home(tmp_path, monkeypatch) -> Path:
    """An empty HOME whose ``~/.canrc`` is python-can's only config file."""
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setattr(can.util, "CONFIG_FILES", ["~/.canrc"])
    monkeypatch.setattr(can, "rc", {})
    return tmp_path


def canrc(home: Path, **keys) -> None:
    lines = ["[default]"] + [f"{k} = {v}" for k, v in keys.items()]
    (home / ".canrc").write_text("\n".join(lines) + "\n", encoding="utf-8")


def config_file(tmp_path: Path, bus: dict | None) -> Path:
    """The paper truck's configuration with ``bus`` as its bus section (None: none)."""
    data = yaml.safe_load(CONFIG.read_text(encoding="utf-8"))
    del data["bus"]
    if bus is not None:
        data["bus"] = bus
    base = CONFIG.parent
    data["dbc"] = {k: [str((base / p).resolve()) for p in v] for k, v in
                   {"context": ["../dbc/tirevs-context.dbc"], **data["dbc"]}.items()}
    data["truck"] = str(base / data["truck"])
    path = tmp_path / "tirevs.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def cli_bus(config: Path, *argv: str) -> BusConfig:
    """The bus the command line makes of ``tirevs run CONFIG ARGV``."""
    args = cli.build_parser().parse_args(["run", str(config), *argv])
    return cli._load_config(args.config, args).bus


def test_no_configuration_anywhere_is_the_virtual_bus(home, tmp_path):
    choice = resolve_bus(load_service_config(config_file(tmp_path, None)).bus)
    assert choice.defaulted
    assert (choice.interface, choice.channel) == ("virtual", VIRTUAL_CHANNEL)


def test_environment_selects_the_bus_when_the_config_has_none(home, tmp_path, monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    monkeypatch.setenv("CAN_CHANNEL", "vcan0")
    monkeypatch.setenv("CAN_BITRATE", "250000")
    choice = resolve_bus(load_service_config(config_file(tmp_path, None)).bus)
    assert not choice.defaulted
    assert (choice.interface, choice.channel, choice.kwargs["bitrate"]) == \
        ("socketcan", "vcan0", 250000)


def test_the_environments_channel_is_the_one_opened(home, tmp_path, monkeypatch):
    """Not only resolved: the daemon's bus is on the environment's channel (a second
    virtual bus there hears it)."""
    channel = f"tirevs-env-{uuid.uuid4()}"
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", channel)
    bus = open_bus(load_service_config(config_file(tmp_path, None)).bus)
    other = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    try:
        bus.send(can.Message(arbitration_id=0x18FEF433, data=b"\x01"))
        assert other.recv(2.0).arbitration_id == 0x18FEF433
    finally:
        bus.shutdown()
        other.shutdown()


def test_canrc_selects_the_bus_when_the_config_has_none(home, tmp_path):
    canrc(home, interface="socketcan", channel="can1", bitrate=500000, fd="False")
    choice = resolve_bus(load_service_config(config_file(tmp_path, None)).bus)
    assert not choice.defaulted
    assert (choice.interface, choice.channel) == ("socketcan", "can1")
    assert choice.kwargs["bitrate"] == 500000 and choice.kwargs["fd"] is False


def test_run_without_bus_section_opens_the_canrc_bus(home, tmp_path, capsys):
    """End to end: ``tirevs run`` on a config without a bus section tries the bus of
    ~/.canrc (this machine has no can7, so it names it in its one-line error)."""
    canrc(home, interface="socketcan", channel="can7")
    assert cli.main(["run", str(config_file(tmp_path, None)), "--duration", "0.1"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("tirevs: error: cannot open CAN interface 'socketcan' channel "
                          "'can7'") and "\n" not in err


@pytest.mark.parametrize("key,cli_flag", [("interface", "-i"), ("channel", "-c"),
                                          ("bitrate", "-b")])
def test_each_level_overrides_the_one_before(home, tmp_path, monkeypatch, key, cli_flag):
    """~/.canrc < environment < config's bus section < command line, key by key."""
    values = {"interface": ["pcan", "kvaser", "socketcan", "virtual"],
              "channel": ["rc0", "env0", "cfg0", "cli0"],
              "bitrate": [125000, 250000, 500000, 1000000]}[key]
    env = {"interface": "CAN_INTERFACE", "channel": "CAN_CHANNEL", "bitrate": "CAN_BITRATE"}
    canrc(home, **{key: values[0]})
    assert resolve_bus(cli_bus(config_file(tmp_path, None))).kwargs[key] == values[0]
    monkeypatch.setenv(env[key], str(values[1]))
    assert resolve_bus(cli_bus(config_file(tmp_path, None))).kwargs[key] == values[1]
    cfg = config_file(tmp_path, {key: values[2]})
    assert resolve_bus(cli_bus(cfg)).kwargs[key] == values[2]
    assert resolve_bus(cli_bus(cfg, cli_flag, str(values[3]))).kwargs[key] == values[3]


def test_python_cans_other_bus_arguments_reach_the_bus(home, tmp_path):
    canrc(home, interface="socketcan", channel="can0", fd="True", receive_own_messages="True")
    cfg = config_file(tmp_path, {"kwargs": {"receive_own_messages": False}})
    choice = resolve_bus(cli_bus(cfg, "--bus-kwargs", "local_loopback=False"))
    assert choice.kwargs["fd"] is True  # from ~/.canrc
    assert choice.kwargs["receive_own_messages"] is False  # the config over ~/.canrc
    assert choice.kwargs["local_loopback"] is False  # the command line
    choice = resolve_bus(cli_bus(cfg, "--data-bitrate", "2000000"))
    assert choice.kwargs["data_bitrate"] == 2000000


def test_an_unknown_interface_in_the_environment_is_one_line(home, tmp_path, monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "no-such-interface")
    with pytest.raises(TirevsError) as info:
        resolve_bus(load_service_config(config_file(tmp_path, None)).bus)
    assert "no-such-interface" in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("configured", [False, True])
def test_the_daemon_says_it_runs_on_the_virtual_bus(home, tmp_path, caplog, configured):
    channel = f"tirevs-vlog-{uuid.uuid4()}"
    bus = {"interface": "virtual", "channel": channel} if configured else {"channel": channel}
    caplog.set_level(logging.INFO, logger="tirevs.daemon.service")
    svc = Service(load_service_config(config_file(tmp_path, bus)))
    svc.start()
    try:
        lines = [r for r in caplog.records if "virtual bus" in r.getMessage()]
    finally:
        assert svc.stop()
    assert len(lines) == 1 and channel in lines[0].getMessage()
    if configured:
        assert lines[0].levelno == logging.INFO and "as configured" in lines[0].getMessage()
    else:
        assert lines[0].levelno == logging.WARNING
        assert "no CAN bus configured" in lines[0].getMessage()


def test_the_command_line_has_python_cans_bus_flags():
    """The flags of ``python -m can.logger`` (can.cli.add_bus_arguments), declared by tirevs
    so that --help need not import python-can: the two must not drift apart."""
    import argparse

    from can.cli import add_bus_arguments

    theirs = argparse.ArgumentParser()
    add_bus_arguments(theirs)
    flags = {s for a in theirs._actions for s in a.option_strings} - {"-h", "--help"}
    parser = cli.build_parser()
    for command in ("run", "simulate"):
        sub = parser._subparsers._group_actions[0].choices[command]  # type: ignore[union-attr]
        ours = {s for a in sub._actions for s in a.option_strings}
        assert flags <= ours, (command, flags - ours)


def test_timing_and_fd_from_the_command_line(home, tmp_path):
    cfg = config_file(tmp_path, {"interface": "socketcan", "channel": "can0"})
    choice = resolve_bus(cli_bus(cfg, "--fd", "--timing", "f_clock=8000000", "brp=1",
                                 "tseg1=5", "tseg2=2", "sjw=2", "nof_samples=1"))
    assert choice.kwargs["fd"] is True
    assert isinstance(choice.kwargs["timing"], can.BitTiming)
    assert choice.kwargs["timing"].bitrate == 1_000_000  # 8 MHz / (1 + 5 + 2) / 1
    with pytest.raises(TirevsError, match="--timing: incomplete bit timing"):
        cli_bus(cfg, "--timing", "f_clock=8000000")
    with pytest.raises(TirevsError, match="--bus-kwargs: expected KEY=VALUE, got 'oops'"):
        cli_bus(cfg, "--bus-kwargs", "oops")
