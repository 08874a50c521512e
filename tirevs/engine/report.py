"""What the engine publishes about a wheel: the reasons an estimate is (not) valid with
their TIREVS_EST status codes, the wheel report, the frames to send."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from tirevs.datatypes import Estimate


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

    @property
    def held(self) -> bool:
        """A gate holds the estimate (valid, from the held state)."""
        return self in HELD_REASONS

    @property
    def status(self) -> Status:
        """The status an estimate not valid for this reason goes out with (an estimate the
        estimator itself marks invalid while its inputs are fresh is stale)."""
        if self is Reason.DIVERGED:
            return Status.DIVERGED
        if self is Reason.WAITING:
            return Status.NOT_AVAILABLE
        if self is Reason.CALIBRATING:
            return Status.CALIBRATING
        return Status.STALE


#: the reason of each gate, by the int of its tirevs.engine.gates.Gate
HELD_REASONS = (Reason.HELD_BRAKE, Reason.HELD_CLUTCH, Reason.HELD_SHIFT, Reason.HELD_RETARDER,
                Reason.HELD_ABS, Reason.HELD_LOW_SPEED, Reason.HELD_GEAR_CHANGE,
                Reason.HELD_GRADE, Reason.HELD_TORQUE_BALANCE)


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

    @property
    def status(self) -> Status:
        """The TIREVS_EST status of this view."""
        return Status.OK if self.valid else self.reason.status


def quality_from_sd(sd_bar: float) -> int:
    """TIREVS_EST quality 0-5 from the pressure standard deviation (7 if unknown)."""
    if not math.isfinite(sd_bar):
        return 7
    for q, limit in ((5, 0.005), (4, 0.01), (3, 0.02), (2, 0.05), (1, 0.1)):
        if sd_bar <= limit:
            return q
    return 0
