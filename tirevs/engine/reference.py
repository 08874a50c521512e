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
:class:`AbsoluteRatio` relates the reference to an absolute speed (GNSS) where there is one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from tirevs.config import DRIVEN_RADIUS, ServiceConfig
from tirevs.estimators.base import PRESSURE, TEMPERATURE
from tirevs.estimators.freeroll import free_slip
from tirevs.model import effective_radius

if TYPE_CHECKING:  # tirevs.engine.gating imports this module, and wheels imports gating
    from tirevs.engine.wheels import Wheel, WheelSet

#: the reference signals computed from wheel speeds, and from which axle: "driven" the first
#: driven axle's wheels (CCVS1, SPN 84, as the engine or tachograph ECU computes it), 0 the
#: front axle's (EBC2 SPN 904)
WHEEL_BASED = {"CCVS1.vehicle_speed_mps": "driven", "EBC2.front_axle_mps": 0}
#: the factor's slip is bounded by this: beyond it the wheels spin or lock, a moment the
#: gates hold (a model at its adhesion limit says nothing about the speed)
SLIP_MAX = 0.05
#: the load ratio's regression forgets over this [s] of accepted samples
LOAD_TAU_S = 1200.0
#: it is used once the model's slip has varied this much (standard deviation: a grade of
#: 2-4 % moves the drive slip by 0.5-1 %; a flat cruise by under 0.1 %) over this long [s]
LOAD_MIN_SLIP_SD = 1.5e-3
LOAD_MIN_S = 60.0
#: the absolute reference's samples (in the window) its learnt ratio needs
ABS_MIN_SAMPLES = 30
#: the factor applies to the reference's samples until the next update (the calibration's
#: 0.1 s), on average half an update later: it is taken ahead by its rate over that much of
#: an update. The drive slip follows the torque, which swings by 0.5-3 kN m/s for seconds
#: after a brake release or a shift; lagged, the factor read every wheel's pressure 1-2 %
#: low on each torque decay at a_R 0.015 (4x2 drive 1: cruise error 0.97 -> 0.80 %)
FACTOR_LEAD = 0.5
#: a factor moving more than this between updates jumped (a reference wheel started or
#: stopped): not a rate
FACTOR_JUMP = 0.01
#: the load ratio is held within these (a truck's mass varies up to 4x between empty and
#: loaded, ../shared/ITPMS.md; the config's loads are taken to be within this of the truth)
LOAD_BOUNDS = (0.6, 1.8)


def corrected(config: ServiceConfig) -> bool:
    """Whether the calibration corrects the wheel-based reference: it is one, calibration
    and its ``wheel_reference`` are on, and no driven wheel runs the quarter-car EKF (its
    slip is its own state, not :func:`free_slip`'s; the EKF drive of
    tests/test_calibration.py read 1.08 % with the factor, under 1 % without: not studied
    further). Then a grade need not hold the wheels (tirevs.engine.gating)."""
    return config.speed_reference in WHEEL_BASED and config.calibration.enabled and \
        config.calibration.wheel_reference and not (
            config.estimator.name != DRIVEN_RADIUS and any(w.driven for w in config.wheels))


def reference_wheels(config: ServiceConfig, wheels: WheelSet) -> list[Wheel]:
    """The monitored wheels the speed reference is computed from (empty: not
    :func:`corrected`, or its wheels are not monitored)."""
    if not corrected(config):
        return []
    axle = WHEEL_BASED[config.speed_reference]
    if axle == "driven":
        driven = [wh.cfg.location >> 4 for wh in wheels.wheels if wh.cfg.driven]
        if not driven:
            return []
        axle = min(driven)
    return [wh for wh in wheels.wheels if wh.cfg.location >> 4 == axle]


def wheel_slip(wh: Wheel, temp: float, p_bar: float, v_mps: float, omega: float,
               prm: np.ndarray, torque: float) -> float:
    """A wheel's model slip (:func:`free_slip`): its rolling resistance's on a free wheel,
    its wheel torque ``torque`` [N m]'s over its tires on a driven one (nan: not known)."""
    if wh.cfg.driven and not math.isfinite(torque):
        return math.nan
    return float(free_slip(temp, p_bar, v_mps, omega, prm,
                           torque if wh.cfg.driven else math.nan,
                           2.0 if wh.cfg.dual else 1.0))


class WheelReference:
    """The factor from a wheel-based reference to the vehicle's speed (1.0 where the
    reference is not wheel-based)."""

    def __init__(self, config: ServiceConfig, wheels: WheelSet,
                 prm_at_load: Sequence[np.ndarray]) -> None:
        self.wheels = reference_wheels(config, wheels)
        self.factor = 1.0
        self._last = math.nan  # the last update's factor, before its lead
        #: the reference wheels' model slip at the config's load (nan: none now)
        self.slip = math.nan
        #: the true load over the config's, learnt from the slip (1.0 until learnt)
        self.load = 1.0
        #: its wheels' model parameters at the learnt load: the calibration's (by wheel
        #: index), which puts :attr:`load` into every wheel's when it changes
        self._prm = [prm_at_load[wh.index] for wh in self.wheels]
        self._reg = np.zeros(5)  # forgetting sums: weight, x, y, xx, xy
        self._reg_s = 0.0
        ref = {wh.index for wh in self.wheels}
        self._groups = ([wh.index for wh in wheels.wheels if wh.index in ref],
                        [wh.index for wh in wheels.wheels if not wh.cfg.driven])

    def learn(self, mismatch: Sequence[float], dt: float) -> bool:
        """One sample of every wheel's relative radius mismatch (nan: none; its calibration's
        ``radius_mismatch``) for :meth:`learn_load`: the reference wheels' mean minus the
        free wheels'. Returns True when the learnt load changed."""
        ref, free = ([mismatch[i] for i in g if mismatch[i] == mismatch[i]]
                     for g in self._groups)
        if not (ref and free):
            return False
        return self.learn_load(float(np.mean(ref)) - float(np.mean(free)), dt)

    def learn_load(self, y: float, dt: float) -> bool:
        """One sample of the relative radius of the reference wheels over the free wheels'
        ``y`` (their estimates' mean relative errors times a_R): its slope on the model's
        slip at the config's load is ``1 - F_z,config / F_z,true``, whatever the load used
        so far (docs/architecture.md). Returns True when the learnt load changed."""
        x = self.slip
        if not (self.wheels and math.isfinite(x) and math.isfinite(y)):
            return False
        # the driven wheels' estimators slip at the load learnt so far (WheelSet.set_load):
        # their part of y is x / load, not x (docs/architecture.md)
        y += x * (1.0 - 1.0 / self.load)
        a = dt / LOAD_TAU_S
        self._reg = self._reg * (1.0 - a) + a * np.array([1.0, x, y, x * x, x * y])
        self._reg_s += dt
        w, sx, sy, sxx, sxy = self._reg
        var = sxx / w - (sx / w) ** 2
        if self._reg_s < LOAD_MIN_S or not var >= LOAD_MIN_SLIP_SD ** 2:
            return False
        b = (sxy / w - sx * sy / w / w) / var
        load = min(max(1.0 / (1.0 - b), LOAD_BOUNDS[0]), LOAD_BOUNDS[1]) if b < 1.0 \
            else LOAD_BOUNDS[1]
        self.load = load
        return True

    def update(self, v_mps: float, warm_bar: list[tuple[float, float, float]] | None = None,
               torque: float = math.nan, scales: Sequence[float] = ()) -> float:
        """The factor at the reference's speed ``v_mps`` times the mean of ``scales``, the
        scales of the reference wheels' speed references (the factor in them): the speed
        their estimators get, the vehicle's, on which their radius grows (b_R), not the
        reference's own, which carries their slip and scale error (at a_R 0.015 that slip
        in the growth read +1.2 % of pressure per % of slip: 4x2 drive 0 at 1.87 %); from
        the reference wheels' current estimator states; the last one where none is usable.
        ``warm_bar``: per reference wheel, (its reference pressure at the thermal model's
        temperature, its cold reference [bar], that temperature [degC]): the radius its
        warming adds, fed forward (else left to the calibration's common tracking, which lags
        a warming tire by its time constant: 0.5-0.8 % of pressure on the real drives). A
        wheel waiting for its seed (not started) counts at that pressure and temperature,
        its wheel speed and the bus's wheel torque ``torque`` [N m]."""
        if not self.wheels:
            return 1.0
        v_mps *= float(np.mean(scales)) if len(scales) else 1.0
        total, n, slips = 0.0, 0, 0.0
        for k, (wh, prm) in enumerate(zip(self.wheels, self._prm)):
            if wh.started:
                x = wh.est.state
                temp, p, omega = float(x[TEMPERATURE]), float(x[PRESSURE]), float(x[1])
                u = wh.est.input_torque() if wh.cfg.driven else math.nan
            elif warm_bar is not None:
                p, _, temp = warm_bar[k]
                omega, u = wh.omega, torque if wh.cfg.driven else math.nan
            else:
                continue
            if not (math.isfinite(temp) and math.isfinite(p) and omega > 0.0):
                continue
            lam = wheel_slip(wh, temp, p, v_mps, omega, prm, u)
            if not abs(lam) <= SLIP_MAX:
                continue  # nan: the torque not known now, no factor from this wheel
            lam_cfg = lam if self.load == 1.0 else \
                wheel_slip(wh, temp, p, v_mps, omega, wh.prm, u)
            slips += lam_cfg
            warm, cold = warm_bar[k][:2] if warm_bar is not None else (p, p)
            if not (math.isfinite(warm) and math.isfinite(cold)):
                warm = cold = p
            grow = effective_radius(warm, v_mps, wh.prm) / effective_radius(cold, 0.0, wh.prm)
            total += grow * (1.0 - lam)
            n += 1
        self.slip = slips / n if n else math.nan
        if n:
            f = total / n
            step = f - self._last
            self.factor = f + FACTOR_LEAD * step if abs(step) < FACTOR_JUMP else f
            self._last = f
        return self.factor


class AbsoluteRatio:
    """The speed reference over an absolute one (GNSS): its mean while the wheels learn,
    then low-passed; their quotient is the calibration's common scale."""

    def __init__(self) -> None:
        self.sum = 0.0
        self.n = 0
        self.learned = math.nan
        self.now = math.nan
        self.t = math.nan

    def add(self, t_s: float, ratio: float, calibrated: bool, tau_s: float) -> None:
        if self.learned != self.learned:
            self.sum += ratio
            self.n += 1
            if calibrated and self.n >= ABS_MIN_SAMPLES:
                self.learned = self.now = self.sum / self.n
        else:
            dt = min(max(t_s - self.t, 0.0), 10.0)
            self.now += dt / (tau_s + dt) * (ratio - self.now)
        self.t = t_s

    def restore(self, learned: float, common_scale: float) -> None:
        self.learned = learned
        self.now = learned / common_scale

    def scale(self) -> float:
        """The common scale (nan: not learnt yet)."""
        return self.learned / self.now
