"""The under-inflation monitor: thresholds, temperature compensation, hysteresis, duration."""

from __future__ import annotations

import numpy as np

from tirevs.config import WarningConfig
from tirevs.engine.warning import EXTREME_UNDER, NO_WARNING, UNDER, UnderInflationMonitor


def _feed(mon, t, p_kpa, temp=25.0):
    changes = []
    for ti, pi in zip(t, p_kpa):
        if mon.update(float(ti), float(pi), temp):
            changes.append((float(ti), mon.level))
    return changes


def test_raised_after_min_duration_and_cleared_with_hysteresis():
    mon = UnderInflationMonitor(WarningConfig(min_duration_s=1.0), 820.0, 25.0)
    t = np.arange(0.0, 30.0, 0.1)
    p = np.where((t >= 10.0) & (t < 20.0), 0.8 * 820.0, 820.0)
    changes = _feed(mon, t, p)
    assert [lvl for _, lvl in changes] == [UNDER, NO_WARNING]
    assert 11.0 <= changes[0][0] <= 11.1
    assert 21.0 <= changes[1][0] <= 21.1


def test_noise_at_the_threshold_never_toggles():
    cfg = WarningConfig(min_duration_s=1.0)
    mon = UnderInflationMonitor(cfg, 820.0, 25.0)
    t = np.arange(0.0, 600.0, 0.1)
    rng = np.random.default_rng(3)
    # hovering exactly at the raise threshold (17 % loss) with 1 % noise: it may raise once,
    # but the 5 % hysteresis keeps it from clearing again
    p = 820.0 * (1 - 0.17) * (1 + 0.01 * rng.standard_normal(t.size))
    assert len(_feed(mon, t, p)) <= 1
    # nominal pressure with noise: never a warning
    mon = UnderInflationMonitor(cfg, 820.0, 25.0)
    assert _feed(mon, t, 820.0 * (1 + 0.01 * rng.standard_normal(t.size))) == []


def test_short_dips_are_ignored_and_extreme_level():
    mon = UnderInflationMonitor(WarningConfig(min_duration_s=1.0), 820.0, 25.0)
    t = np.arange(0.0, 10.0, 0.1)
    dip = np.where((t >= 2.0) & (t < 2.5), 0.5 * 820.0, 820.0)
    assert _feed(mon, t, dip) == []
    t2 = np.arange(10.0, 20.0, 0.1)
    assert _feed(mon, t2, np.full(t2.size, 0.5 * 820.0))[-1][1] == EXTREME_UNDER


def test_hot_tire_is_compared_at_its_temperature():
    # 820 kPa cold at 25 degC is 875 kPa at 45 degC: 700 kPa hot is a 20 % loss
    mon = UnderInflationMonitor(WarningConfig(min_duration_s=0.0), 820.0, 25.0)
    assert mon.update(0.0, 700.0, 45.0) and mon.level == UNDER
    assert abs(mon.loss_fraction - (1 - 700.0 / (820.0 * 318.0 / 298.0))) < 1e-12
    # without a temperature it falls back to the cold reference: only a 14.6 % loss
    cold = UnderInflationMonitor(WarningConfig(min_duration_s=0.0), 820.0, 25.0)
    assert not cold.update(0.0, 700.0, float("nan"))
    assert cold.level == NO_WARNING


def test_absolute_floor_for_low_pressure_tires():
    # a 170 kPa tire: 150 kPa absolute is reached after a 12 % loss, before the 20 %
    mon = UnderInflationMonitor(WarningConfig(min_duration_s=0.0,
                                              detection_margin_fraction=0.0), 170.0, 25.0)
    assert mon.update(0.0, 149.0, 25.0) and mon.level == UNDER
