"""Metric (19) and convergence times."""

from __future__ import annotations

import numpy as np
import pytest

from tirevs.paper.metrics import convergence_time, paper_errors, relative_error


def test_relative_error_counts_nonfinite_as_total_loss():
    err = relative_error(np.array([2.0, 2.0, 2.0]), np.array([1.0, np.nan, np.inf]))
    np.testing.assert_array_equal(err, [0.5, 1.0, 1.0])


def test_convergence_time_needs_the_hold():
    t = np.arange(0.0, 20.0, 0.5)
    err = np.where(t < 3.0, 0.5, 0.0)
    err[t == 6.0] = 0.5  # a glitch: 3.0 does not hold for 5 s, 6.5 does
    assert convergence_time(t, err, band=0.05, hold_s=5.0) == 6.5
    assert convergence_time(t, np.ones_like(t), band=0.05) is None


def test_paper_errors_window_starts_at_convergence():
    t = np.linspace(0.0, 200.0, 2001)
    truth = {k: np.full_like(t, 10.0) for k in ("temperature", "pressure", "crr", "radius")}
    est = {k: v.copy() for k, v in truth.items()}
    est["temperature"][t < 20.0] = 5.0       # converges at 20 s
    est["temperature"][t >= 20.0] = 10.1     # then 1 % off
    est["crr"][t >= 20.0] = 10.2             # 2 % off after T converged
    est["pressure"][:] = 10.01               # 0.1 % everywhere
    e = paper_errors(t, truth, est, 200.0)
    assert e.tc_T == pytest.approx(20.0)
    assert e.e_T == pytest.approx(1.0)
    assert e.e_rr == pytest.approx(2.0)
    assert e.e_P == pytest.approx(0.1)
    assert e.tc_P == 0.0 and e.e_R == 0.0
