"""Sends that fail, a receive error, an interface that disappears, a bug in the receive
thread: on a bus the daemon opens itself (faultbus.FaultyBus)."""

from __future__ import annotations

import pytest

from tirevs.daemon.tuning import BUS_REOPEN_AFTER_ERRORS

from .conftest import assert_sound
from .scenarios import bus_faults, notifier_exception

pytestmark = pytest.mark.timeout(60)


def test_send_failures_receive_errors_and_a_vanished_interface():
    out = bus_faults()
    assert_sound(out)
    h = out.health
    send, one_error, gone = out.windows
    # ENOBUFS: every failed attempt counted, retried with back-off, old frames dropped
    # rather than sent late, and the observer went on at its rate meanwhile
    assert h["send_errors"] > 0 and h["send_retries"] > 0
    assert h["send_expired"] > 0 and h["send_drops"] >= h["send_expired"]
    assert out.counts["reports_while_send_failed"] >= 12  # 10 Hz for 1.5 s
    assert h["queue_drops"] == 0
    assert send.recovery_s < 1.0
    # one receive error: counted, nothing else
    assert one_error.affected == () and h["bus_errors"] >= 1
    # the interface went away: reopened with back-off (a few attempts, not a spin),
    # estimates stale meanwhile, valid again soon after it is back
    assert h["bus_reopens"] == 1 and out.counts["opened"] == 2
    assert 1 <= out.counts["open_refused"] <= 6
    assert h["bus_errors"] >= BUS_REOPEN_AFTER_ERRORS
    assert "wheel speed stale" in gone.reasons
    assert gone.recovery_s < 2.0
    assert h["failure"] is None


def test_an_exception_in_the_receive_thread_stops_the_service_with_exit_code_1():
    rc, took_s, errors = notifier_exception()
    assert rc == 1
    assert took_s < 3.0  # it stopped itself at once, it did not hang
    assert any("stopped on an internal error: receive thread: RuntimeError: bug in the CAN "
               "driver" in line for line in errors), errors
