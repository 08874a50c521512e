"""What the engine publishes about a wheel: the reasons an estimate is (not) valid with
their TIREVS_EST status codes, the wheel report, the frames to send."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import NamedTuple

from tirevs.datatypes import Estimate, frozen_builder


class Status(enum.IntEnum):
    """TIREVS_EST ``EstimatorStatus``, the estimate's status on the wire."""

    OK = 0
    STALE = 1
    DIVERGED = 2  #: diverged (reset) or error
    NOT_AVAILABLE = 3
    #: learning after a reset (tirevs.engine.calibration). TIREVS_EST's 2-bit field has no
    #: room for it: its encoder sends a code out of range as 3, "not available"
    CALIBRATING = 4


class Reason(enum.StrEnum):
    """Why an estimate is (not) published as valid; the text is the replay CSV's ``reason``."""

    OK = "ok"
    WAITING = "waiting for inputs"
    WHEEL_SPEED_STALE = "wheel speed stale"
    VEHICLE_SPEED_STALE = "vehicle speed stale"
    TORQUE_STALE = "torque stale"
    GEAR_STALE = "gear ratio stale"
    DIVERGED = "diverged (reset)"
    CALIBRATING = "calibrating"
    #: a driven wheel waits for the engine reference torque (EC1; none configured)
    NO_REFERENCE_TORQUE = "waiting for the reference torque (EC1)"
    # per quantity (tirevs.engine.plausibility): one of a wheel's four quantities is not
    # published while the others may be
    OUT_OF_BOUNDS = "out of physical bounds"
    TOO_FAST = "changing faster than physics allows"
    INCONSISTENT = "inconsistent with the thermal model"
    UNCERTAIN = "uncertain"
    NOT_OBSERVABLE = "not observable"
    # held by a gate (tirevs.engine.gates): still valid, published from the held state
    HELD_BRAKE = "held: brake applied"
    HELD_CLUTCH = "held: clutch open"
    HELD_SHIFT = "held: shift in process"
    HELD_RETARDER = "held: retarder acting"
    HELD_ABS = "held: ABS/ASR active"
    HELD_LOW_SPEED = "held: low speed"
    HELD_GEAR_CHANGE = "held: gear ratio changing"
    HELD_GRADE = "held: grade"
    HELD_TORQUE_BALANCE = "held: torque balance does not close"
    HELD_TORQUE_CHANGE = "held: torque changing"

    @property
    def held(self) -> bool:
        """A gate holds the estimate (valid, from the held state)."""
        return self in HELD_REASONS

    @property
    def status(self) -> Status:
        """The status an estimate not valid for this reason goes out with (an estimate the
        estimator itself marks invalid while its inputs are fresh is stale)."""
        if self in _ERRORS:
            return Status.DIVERGED
        if self in _NOT_AVAILABLE:
            return Status.NOT_AVAILABLE
        if self is Reason.CALIBRATING:
            return Status.CALIBRATING
        return Status.STALE


#: reasons whose estimate is an error on the wire (TIREVS_EST status 2): diverged, or a
#: number no tire can have
_ERRORS = frozenset({Reason.DIVERGED, Reason.OUT_OF_BOUNDS, Reason.TOO_FAST,
                     Reason.INCONSISTENT})
#: reasons whose estimate is "not available" on the wire (status 3)
_NOT_AVAILABLE = frozenset({Reason.WAITING, Reason.NO_REFERENCE_TORQUE, Reason.UNCERTAIN,
                            Reason.NOT_OBSERVABLE})


class Quantities(NamedTuple):
    """The reason of each quantity: ``Reason.OK`` where it is available."""

    pressure: Reason
    temperature: Reason
    radius: Reason
    crr: Reason

    @classmethod
    def all(cls, reason: Reason) -> Quantities:
        return cls(reason, reason, reason, reason)


ALL_OK = Quantities.all(Reason.OK)
#: the quantities' names, in :class:`Quantities` order (CSV columns, summaries)
NAMES = Quantities._fields
#: the reason of each gate, by the int of its tirevs.engine.gates.Gate
HELD_REASONS = (Reason.HELD_BRAKE, Reason.HELD_CLUTCH, Reason.HELD_SHIFT, Reason.HELD_RETARDER,
                Reason.HELD_ABS, Reason.HELD_LOW_SPEED, Reason.HELD_GEAR_CHANGE,
                Reason.HELD_GRADE, Reason.HELD_TORQUE_BALANCE, Reason.HELD_TORQUE_CHANGE)


@dataclass(frozen=True, slots=True)
class OutFrame:
    """A frame to send: bus time, 29-bit identifier, payload, and what it is."""

    t_s: float
    arbitration_id: int
    data: bytes
    kind: str


@dataclass(frozen=True, slots=True)
class WheelReport:
    """The published view of one wheel (for the demo table, replay CSV and health)."""

    t_s: float
    name: str
    location: int
    estimate: Estimate
    valid: bool
    reason: Reason
    warning: int
    loss_fraction: float
    quality: int
    #: each quantity's reason (tirevs.engine.plausibility); ``estimate`` holds nan for a
    #: quantity not available
    quantities: Quantities = ALL_OK
    #: the estimator's own estimate, every quantity (diagnostics, never published); None:
    #: the same as ``estimate``
    unchecked: Estimate | None = None

    @property
    def raw(self) -> Estimate:
        """The estimator's own estimate, every quantity (never published)."""
        return self.estimate if self.unchecked is None else self.unchecked

    @property
    def status(self) -> Status:
        """The TIREVS_EST status of this view: the wheel's, and while it is valid its
        pressure's (the frame's primary quantity)."""
        if not self.valid:
            return self.reason.status
        p = self.quantities.pressure
        return Status.OK if p is Reason.OK else p.status


def quality_from_sd(sd_bar: float) -> int:
    """TIREVS_EST quality 0-5 from the pressure standard deviation (7 if unknown)."""
    if not math.isfinite(sd_bar):
        return 7
    # (once per published report: the limits spelled out)
    if sd_bar <= 0.005:
        return 5
    if sd_bar <= 0.01:
        return 4
    if sd_bar <= 0.02:
        return 3
    if sd_bar <= 0.05:
        return 2
    if sd_bar <= 0.1:
        return 1
    return 0


#: :class:`WheelReport` and :class:`OutFrame` (every field, in order), as the publisher
#: builds them
new_report = frozen_builder(WheelReport)
new_frame = frozen_builder(OutFrame)
