"""Service configuration errors: every error of a file in one line, each under its own
dotted key, unknown keys with the closest known one."""

from __future__ import annotations

from pathlib import Path

import pytest

from tirevs.config import load_service_config
from tirevs.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "paper-truck-virtual.yaml"
pytestmark = pytest.mark.timeout(60)


def config_error(tmp_path: Path, text: str) -> str:
    path = tmp_path / "bad.yaml"
    # the shipped config with the bad section after it (a later YAML key wins)
    path.write_text(CONFIG.read_text() + "\n" + text)
    with pytest.raises(ConfigError) as exc:
        load_service_config(path)
    msg = str(exc.value)
    assert msg.startswith(f"{path}: ") and "\n" not in msg
    return msg[len(f"{path}: "):]


def test_a_negative_absolute_threshold_is_reported_under_its_own_key(tmp_path):
    msg = config_error(tmp_path, "warning: {under_absolute_kpa: -1}\n")
    assert msg == "warning.under_absolute_kpa: must be >= 0"


def test_every_error_of_a_file_is_reported_at_once(tmp_path):
    msg = config_error(tmp_path, "warning: {under_absolute_kpa: -1, min_duration_s: 1}\n"
                       "service: {queue_size: 0}\n"
                       "output: {estimate_rate_hz: fast}\n"
                       "wheels: [{name: a, location: 300}, {name: b, speed_signal: x}]\n")
    parts = msg.split("; ")
    assert [p.split(": ", 1)[0] for p in parts] == [
        "wheels[0].location", "wheels[1].speed_signal", "output.estimate_rate_hz",
        "warning.under_absolute_kpa", "service.queue_size"]
    assert parts[2] == "output.estimate_rate_hz: expected a number, got 'fast'"


def test_an_unknown_key_suggests_the_closest_known_one(tmp_path):
    msg = config_error(tmp_path, "service: {queue_sise: 10}\nwarnings: {}\n")
    assert msg.startswith("service.queue_sise: unknown key (did you mean queue_size? known: ")
    assert "; warnings: unknown key (did you mean warning? known: bus, calibration, dbc, " in msg
    nothing_close = config_error(tmp_path, "colour: pink\n")
    assert nothing_close.startswith("colour: unknown key (known: ")


def test_source_is_set_by_the_loader_and_neither_offered_nor_accepted(tmp_path):
    msg = config_error(tmp_path, "source: /elsewhere.yaml\n")
    assert msg.startswith("source: unknown key (")
    known = msg.split("known: ", 1)[1].rstrip(")").split(", ")
    assert "source" not in known and "wheels" in known and "input_sources" in known
    cfg = load_service_config(CONFIG)
    assert cfg.source == str(CONFIG) and cfg.resolve("x").parent == CONFIG.parent.resolve()


def test_missing_files_and_an_unknown_estimator_are_reported_together(tmp_path):
    msg = config_error(tmp_path, "estimator: {name: kalman}\ntruck: none.yaml\n"
                       "dbc: {inputs: [none.dbc], outputs: [none-out.dbc]}\n")
    keys = [p.split(": ", 1)[0] for p in msg.split("; ")]
    # (the default dbc.context falls back to the package's copy where ../dbc is not beside
    # the config: it is no error here; a named context file that is missing is)
    assert keys == ["estimator.name", "dbc.inputs[0]", "dbc.outputs[0]", "truck"]
    ctx = config_error(tmp_path, "dbc: {context: [none-context.dbc]}\n")
    assert f"dbc.context[0]: no such file {tmp_path / 'none-context.dbc'}" in ctx.split("; ")
    assert f"truck: no such file {tmp_path / 'none.yaml'}" in msg
