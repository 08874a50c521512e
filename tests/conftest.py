"""Shared fixtures."""

from __future__ import annotations

import pytest

from tirevs.sim import PAPER_SCENARIO, load_scenario


@pytest.fixture(scope="session")
def paper_scenario():
    return load_scenario(PAPER_SCENARIO)
