"""Time stamps that are not finite, out of order, or jump back or far forward."""

from __future__ import annotations

import pytest

from .conftest import assert_sound
from .scenarios import clock_step, stray_time_stamps

pytestmark = pytest.mark.timeout(60)

def test_stray_time_stamps_are_counted_and_survived():
    out = stray_time_stamps()
    h = out.health
    assert not out.crashed and out.bad_published == 0 and out.nonfinite_state == 0
    assert h["rejected_by_reason"].get("BAD_TIMESTAMP") == 60  # nan, +inf, -inf: 20 each
    assert h["out_of_order"] > 0
    # the +1e6 s frame and the -1000 s frame: each a stray no other frame agrees with,
    # dropped, and the estimators run on (no restart)
    assert h["rejected_by_reason"].get("TIME_OUTLIER") == 2
    assert h["time_jumps"] == 0 and h["resets"] == 0


def test_stray_time_stamps_lose_no_estimate():
    assert_sound(stray_time_stamps())


def test_clock_step_forward_restarts_from_the_slow_states():
    out = clock_step(+100.0)
    assert_sound(out)
    assert out.health["time_jumps"] == 1
    assert out.windows[0].recovery_s < 1.0


def test_clock_step_back_restarts_from_the_slow_states():
    out = clock_step(-30.0)
    assert not out.crashed and out.bad_published == 0 and out.nonfinite_state == 0
    assert out.health["time_jumps"] == 1


def test_clock_step_back_loses_no_estimate():
    out = clock_step(-30.0)
    assert_sound(out)
    assert out.health["rate_limited"] == 0
