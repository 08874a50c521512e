"""Per-wheel under-inflation warning with hysteresis and a minimum duration.

The pressure estimate is compared with the wheel's reference pressure brought to the
estimated tire temperature by the ideal-gas law (6): a hot tire is at a higher pressure than
its cold reference, and a loss of air is a loss against what the tire would have at that
temperature. The level follows J1939 SPN 2587 (2 no warning, 3 under pressure, 4 extreme
under pressure).

A level is entered when the loss has exceeded its threshold continuously for
``min_duration_s``, and left when the loss has been ``hysteresis_fraction`` of the reference
below the threshold for ``min_duration_s``; noise around a threshold therefore never
toggles the output. The "under" threshold is the lower (in pressure) of
``(1 - under_fraction) * reference`` and ``under_absolute_kpa`` - whichever is reached first
by a deflating tire raises the warning - less a detection margin, so that the warning is on
by the time the loss reaches it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from tirevs.config import WarningConfig

NO_WARNING = 2
UNDER = 3
EXTREME_UNDER = 4
NOT_AVAILABLE = 7
#: the levels' names in logs, summaries and the status file
LEVEL_NAMES = {NO_WARNING: "no warning", UNDER: "under pressure",
               EXTREME_UNDER: "extreme under pressure", NOT_AVAILABLE: "not available"}


def level_name(level: int) -> str:
    """The name of an SPN 2587 level (its number for a code with no name)."""
    return LEVEL_NAMES.get(level, str(level))


@dataclass(frozen=True, slots=True)
class WarningState:
    """What the monitor says now: SPN 2587 level and the loss it is based on."""

    level: int
    loss_fraction: float
    reference_kpa: float


class UnderInflationMonitor:
    """Warning state machine of one wheel; time is passed in (bus clock)."""

    def __init__(self, config: WarningConfig, reference_kpa: float,
                 reference_temp_degc: float) -> None:
        self.config = config
        self.reference_kpa = float(reference_kpa)
        self.reference_temp_degc = float(reference_temp_degc)
        self.level = NO_WARNING
        self._candidate = NO_WARNING
        self._since = math.nan
        self.loss_fraction = math.nan
        #: (config, reference, thresholds) of the last thresholds computed
        self._cached: tuple | None = None

    def _thresholds(self) -> tuple[float, float]:
        """Loss fractions at which UNDER and EXTREME_UNDER start (once per configuration
        and reference: this runs for every published estimate)."""
        c = self.config
        cached = self._cached
        if cached is not None and cached[0] is c and cached[1] == self.reference_kpa:
            return cached[2]
        thresholds = self._computed(c)
        self._cached = (c, self.reference_kpa, thresholds)
        return thresholds

    def _computed(self, c: WarningConfig) -> tuple[float, float]:
        under = c.under_fraction
        if c.under_absolute_kpa > 0:
            under = min(under, 1.0 - c.under_absolute_kpa / self.reference_kpa) \
                if c.under_absolute_kpa < self.reference_kpa else 0.0
        margin = c.detection_margin_fraction
        return max(under - margin, 0.0), max(c.extreme_fraction - margin, under)

    def _target(self, loss: float) -> int:
        """The level that ``loss`` calls for, applying the hysteresis towards lower levels."""
        under, extreme = self._thresholds()
        hyst = self.config.hysteresis_fraction
        if self.level >= EXTREME_UNDER:
            if loss >= extreme - hyst:
                return EXTREME_UNDER
            return UNDER if loss >= under - hyst else NO_WARNING
        if self.level == UNDER:
            if loss >= extreme:
                return EXTREME_UNDER
            return UNDER if loss >= under - hyst else NO_WARNING
        if loss >= extreme:
            return EXTREME_UNDER
        return UNDER if loss >= under else NO_WARNING

    def update(self, t_s: float, pressure_kpa: float, temperature_degc: float) -> bool:
        """Feed one estimate; return True if the published level changed.

        A non-finite pressure leaves the state as it is (the caller publishes "not
        available" while its estimate is invalid). A non-finite temperature falls back to
        the cold reference.
        """
        if not math.isfinite(pressure_kpa):
            return False
        ref = self.reference_kpa
        if math.isfinite(temperature_degc):
            ref *= (temperature_degc + 273.0) / (self.reference_temp_degc + 273.0)
        loss = 1.0 - pressure_kpa / ref
        self.loss_fraction = loss
        target = self._target(loss)
        if target == self.level:
            self._candidate = self.level
            self._since = math.nan
            return False
        if target != self._candidate:
            self._candidate = target
            self._since = t_s
        if t_s - self._since >= self.config.min_duration_s:
            self.level = target
            self._since = math.nan
            return True
        return False

    def restore_level(self, level: int) -> None:
        """Resume a level from a checkpoint (a warning must survive a restart)."""
        if level in (NO_WARNING, UNDER, EXTREME_UNDER):
            self.level = level
            self._candidate = level
            self._since = math.nan

    def state(self) -> WarningState:
        return WarningState(self.level, self.loss_fraction, self.reference_kpa)
