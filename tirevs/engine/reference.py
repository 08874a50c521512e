"""The wheel-based speed reference as what it is: wheels turning, with their slip.

CCVS1's wheel-based speed (SPN 84) is the ECU's wheel (or tailshaft) speed times a configured
circumference, from the first driven axle (tirevs.sim.vehicle.Ccvs1Spec; ../shared/ITPMS.md);
EBC2's front axle speed (SPN 904) is the front axle's. Such a reference is
``v_ref = omega_ref C / (2 pi)`` while the vehicle runs at ``v = omega_ref R(v) (1 - lambda)``
(eqs. (1), (12)): it carries its own wheels' drive slip (the torque on a 4 % grade slips the
drive tires ~1 %, 3 % of pressure on every wheel at a_R 0.3) and their radius growth with
speed (b_R: 0.04 % per km/h). :class:`WheelReference` gives the factor ``(R(v) / R(0)) (1 -
lambda)`` of the reference's wheels, from their own estimators (pressure, temperature,
wheel torque) and model parameters, by which the calibration multiplies the reference so
that every wheel sees the vehicle's speed; the scale the calibration learns absorbs its
constant part. docs/architecture.md "The wheel-based reference" has the numbers.
"""

from __future__ import annotations

import math

from tirevs.config import DRIVEN_RADIUS, ServiceConfig
from tirevs.engine.wheels import Wheel, WheelSet
from tirevs.estimators.base import PRESSURE, TEMPERATURE
from tirevs.estimators.freeroll import free_slip
from tirevs.model import effective_radius

#: the reference signals computed from wheel speeds, and from which axle: "driven" the first
#: driven axle's wheels (CCVS1, SPN 84, as the engine or tachograph ECU computes it), 0 the
#: front axle's (EBC2 SPN 904)
WHEEL_BASED = {"CCVS1.vehicle_speed_mps": "driven", "EBC2.front_axle_mps": 0}
#: the factor's slip is bounded by this: beyond it the wheels spin or lock, a moment the
#: gates hold (a model at its adhesion limit says nothing about the speed)
SLIP_MAX = 0.05


def reference_wheels(config: ServiceConfig, wheels: WheelSet) -> list[Wheel]:
    """The monitored wheels the speed reference is computed from (empty: not wheel-based,
    or its wheels are not monitored, or the calibration's ``wheel_reference`` is off, or
    driven wheels run the quarter-car EKF: its slip is its own state, not
    :func:`free_slip`'s, and the EKF drive of tests/test_calibration.py read 1.08 % with
    the factor, under 1 % without: not studied further)."""
    axle = WHEEL_BASED.get(config.speed_reference)
    if axle is None or not config.calibration.wheel_reference:
        return []
    if config.estimator.name != DRIVEN_RADIUS and any(w.driven for w in config.wheels):
        return []
    if axle == "driven":
        driven = [wh.cfg.location >> 4 for wh in wheels.wheels if wh.cfg.driven]
        if not driven:
            return []
        axle = min(driven)
    return [wh for wh in wheels.wheels if wh.cfg.location >> 4 == axle]


class WheelReference:
    """The factor from a wheel-based reference to the vehicle's speed (1.0 where the
    reference is not wheel-based)."""

    def __init__(self, config: ServiceConfig, wheels: WheelSet) -> None:
        self.wheels = reference_wheels(config, wheels)
        self.factor = 1.0

    def update(self, v_mps: float) -> float:
        """The factor at vehicle speed ``v_mps`` (the reference already scaled), from the
        reference wheels' current estimator states; the last one where none is usable."""
        if not self.wheels:
            return 1.0
        total, n = 0.0, 0
        for wh in self.wheels:
            if not wh.started:
                continue
            x = wh.est.state
            temp, p, omega = float(x[TEMPERATURE]), float(x[PRESSURE]), float(x[1])
            if not (math.isfinite(temp) and math.isfinite(p) and omega > 0.0):
                continue
            u = wh.est.input_torque() if wh.cfg.driven else math.nan
            lam = 0.0
            if wh.cfg.driven and not math.isfinite(u):
                lam = math.nan  # the torque not known now: no factor from this wheel
            else:
                lam = float(free_slip(temp, p, v_mps, omega, wh.prm, u,
                                      2.0 if wh.cfg.dual else 1.0))
            if not abs(lam) <= SLIP_MAX:
                continue
            grow = effective_radius(p, v_mps, wh.prm) / effective_radius(p, 0.0, wh.prm)
            total += grow * (1.0 - lam)
            n += 1
        if n:
            self.factor = total / n
        return self.factor
