"""Bursts far above what the bus can carry."""

from __future__ import annotations

import pytest

from .conftest import assert_sound
from .scenarios import burst

pytestmark = pytest.mark.timeout(60)


def test_bursts_are_counted_and_nothing_valid_is_lost():
    out = burst()
    assert_sound(out)
    h = out.health
    # what the daemon did not keep is counted: receive-queue drops, or the engine's
    # frames from a second sender of an input PGN (the babbling node), bursts and
    # duplicates
    assert h["frames_read"] > 15000
    dropped = h["rejected_by_reason"]
    assert dropped.get("FOREIGN_SOURCE", 0) + dropped.get("BURST", 0) + dropped.get(
        "DUPLICATE", 0) + h["queue_drops"] > 10000
    assert h["frames"] + h["queue_drops"] == h["frames_read"]
