"""Shared fixtures."""

from __future__ import annotations

import pytest

from tirevs.sim import PAPER_SCENARIO, load_scenario


@pytest.fixture(scope="session")
def paper_scenario():
    return load_scenario(PAPER_SCENARIO)


@pytest.fixture(autouse=True)
def _no_python_can_environment(monkeypatch):
    """python-can's environment variables select the bus of a config without one
    (tirevs.daemon.bus): a developer's CAN_INTERFACE must not move the tests' buses."""
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
