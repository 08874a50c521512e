"""Calibration of the wheels against a speed reference that is not the truth.

After a reset (the tires just set to their cold reference pressure) each wheel learns the
scale ``v_scale`` of the speed reference its estimator gets (the kernel's WHEEL record), so
that its estimate sits at the reference pressure: this absorbs the reference's scale error
(CCVS1 from a configured circumference), the tire's wear radius and the average model
mismatch. Until it has learnt (``calibration.learn_time_s`` of accepted samples) its estimate
is "calibrating": not valid, and no warning. Then a slow correction common to all wheels
follows the reference's drift: from an absolute reference (GNSS speed) where configured,
else from the median of the wheels' deviations (3 wheels or more). A reset is also an attack
surface: :class:`ResetGate` says who may ask for one, and when.
docs/architecture.md has the design and its numbers.
"""

from __future__ import annotations

import enum
import logging
import math
from collections import Counter
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from tirevs.config import CalibrationConfig, ServiceConfig
from tirevs.engine.admission import Admission
from tirevs.engine.checkpoint import WheelCheckpoint
from tirevs.engine.gates import Gate
from tirevs.engine.reference import SLIP_MAX, AbsoluteRatio, WheelReference, wheel_slip
from tirevs.engine.report import Reason
from tirevs.engine.warning import NO_WARNING, UNDER
from tirevs.engine.wheels import Wheel, WheelSet
from tirevs.estimators.base import PRESSURE, TEMPERATURE
from tirevs.model import (
    I_FZ,
    I_SPEEDK,
    I_TB1,
    effective_radius,
    stationary_temperature,
    time_constant,
)
from tirevs.ratelimit import RateLimitedLog

log = logging.getLogger("tirevs.engine.engine")

#: the learning and tracking run at most this often [s] (the publisher's estimate period)
UPDATE_PERIOD_S = 0.1
#: the acceleration of the steady-driving test is the speed's slope low-passed over this [s]
ACCEL_TAU_S = 2.0
#: a learning wheel's first this many seconds of accepted samples seed its scale directly
#: (model radius at the reference pressure over the measured one), then the loop refines it
SEED_S = 10.0
#: the outer loop takes nothing from an estimator's first this many seconds after its
#: (re)start: the estimate converges from its initial state
SETTLE_S = 60.0
#: the relative pressure error the learning loop acts on is clipped to this (an estimator
#: pinned at its pressure bound says only "too high" or "too low")
ERROR_CLIP = 0.5
#: a reference over the absolute speed outside these is a glitch, not a scale (a wheel-based
#: reference is 1-3 % off, a GNSS fix that jumps is far more)
ABS_RATIO_BOUNDS = (0.8, 1.25)
#: the gates whose hold spoils a learning sample: a torque the bus does not report (brakes,
#: retarder, ABS), or the wrong gear's (a shift, ETC2 late) slips the wheels and the
#: reference's; a grade does not (its torque is EEC1's, the reference's slip follows it:
#: tirevs.engine.reference), nor the torque balance (the temperature channel's)
LEARN_SPOILERS = frozenset(int(g) for g in Gate if g not in (Gate.GRADE, Gate.TORQUE_BALANCE))
#: the common tracking acts above this speed [m/s], not only in the learning's window: it
#: compares the calibrated wheels with their references at one instant, which needs neither
#: a steady speed nor 40 km/h (a 4 % climb at 30-40 km/h, accelerating, left the reference's
#: drift untracked for minutes: the tractor-trailer's drive 15 at a_R 0.015, cruise error
#: 1.34 -> 1.12 %); below 18 km/h EBC2's 1/16 km/h is 0.35 % of the speed
TRACK_MIN_SPEED_MPS = 5.0
#: at most one log line per this much bus time for refused resets
REFUSAL_LOG_PERIOD_S = 10.0
#: a wheel restarted after a divergence whose estimator's temperature is further than this
#: from the thermal model's [K] restarts again from the thermal model's (see
#: Calibration._resume_diverged)
RESUME_TOLERANCE_K = 2.0


class Origin(enum.Enum):
    """Where a reset request comes from."""

    BUS = "bus"          #: a J1939 frame (TPRS) from a dashboard or workshop tool
    COMMAND = "command"  #: ``tirevs calibrate`` on the host


class Refusal(enum.StrEnum):
    """Why a reset request was refused (the text is the status file's key)."""

    DISABLED = "calibration disabled"
    SOURCE = "source not configured"
    SPEED_UNKNOWN = "vehicle speed unknown"
    MOVING = "vehicle moving"
    RATE_LIMIT = "rate limit"
    WARNING_ACTIVE = "warning active"
    BAD_REFERENCE = "bad reference pressure"


class ResetGate:
    """The policy of reset requests: who, when, how often; counts and logs the verdicts."""

    def __init__(self, config: CalibrationConfig, inputs: Admission, wheels: WheelSet) -> None:
        self.config = config
        self.inputs = inputs
        self.wheels = wheels
        self.accepted: Counter = Counter()  #: by Origin value
        self.refused: Counter = Counter()   #: by Refusal value
        self.last_bus_reset_s = -math.inf
        self._log_refusal = RateLimitedLog(log, logging.WARNING, REFUSAL_LOG_PERIOD_S)

    def warning_active(self) -> bool:
        return any(wh.monitor.level >= UNDER for wh in self.wheels.wheels)

    def check(self, t_s: float, origin: Origin, source_address: int | None, force: bool,
              reference_kpa: Mapping[int, float] | None) -> Refusal | None:
        """The verdict on one request (None: accepted), counted and logged."""
        why = self._verdict(t_s, origin, source_address, force, reference_kpa)
        who = origin.value if source_address is None else \
            f"{origin.value} from 0x{source_address:02X}"
        if why is None:
            self.accepted[origin.value] += 1
            if origin is Origin.BUS:
                self.last_bus_reset_s = t_s
            log.warning("calibration reset (%s) accepted at %.3f s%s: every wheel learns "
                        "again", who, t_s, " (forced during a warning)"
                        if force and self.warning_active() else "")
        else:
            self.refused[why.value] += 1
            self._log_refusal(t_s, "calibration reset (%s) refused at %.3f s: %s (%d "
                              "refused so far)", who, t_s, why.value,
                              sum(self.refused.values()))
        return why

    def _verdict(self, t_s: float, origin: Origin, source_address: int | None, force: bool,
                 reference_kpa: Mapping[int, float] | None) -> Refusal | None:
        cfg = self.config
        if not cfg.enabled:
            return Refusal.DISABLED
        if origin is Origin.BUS:
            if source_address is None or source_address not in cfg.reset_sources:
                return Refusal.SOURCE
            v = self.inputs.fresh_speed(t_s)
            if not v == v:
                return Refusal.SPEED_UNKNOWN
            if abs(v) >= cfg.standstill_mps:
                return Refusal.MOVING
            if self.last_bus_reset_s <= t_s < self.last_bus_reset_s + cfg.min_reset_interval_s:
                return Refusal.RATE_LIMIT
            if self.warning_active():
                return Refusal.WARNING_ACTIVE
        elif self.warning_active() and not force:
            return Refusal.WARNING_ACTIVE
        if reference_kpa:
            known = {wh.cfg.location for wh in self.wheels.wheels}
            for loc, kpa in reference_kpa.items():
                if loc not in known or not (isinstance(kpa, (int, float))
                                            and 0.0 < kpa < math.inf):
                    return Refusal.BAD_REFERENCE
        return None


class WheelCalibration:
    """One wheel's calibration: its state, the scale learnt, its reference."""

    __slots__ = ("calibrated", "learned_s", "v_scale", "reference_kpa", "calibrated_at_s",
                 "seed_sum", "seed_n", "seeded", "deviation", "t_base", "heat", "prm",
                 "settle_until_s", "diverged_seen_s", "seed_scale")

    def __init__(self, reference_kpa: float, prm: np.ndarray) -> None:
        self.prm = prm  # the wheel's model parameters (eqs. (10)-(12))
        #: no learning before this bus time (nan: the wheel's estimator has not started)
        self.settle_until_s = math.nan
        #: the last divergence of the wheel's estimator seen (bus time)
        self.diverged_seen_s = -math.inf
        #: the tire temperature by the thermal model (9)-(11), open loop (nan: not started)
        #: eq. (11) is linear in the load F_z and (10) does not depend on it: the
        #: temperature is ``t_base + F_z heat``, each low-passed by (10), so that a load
        #: learnt later applies to the whole drive (tirevs.engine.reference)
        self.t_base = math.nan
        self.heat = 0.0
        self.calibrated = False
        self.learned_s = 0.0
        self.v_scale = 1.0
        self.reference_kpa = reference_kpa
        self.calibrated_at_s = math.nan
        self.seed_sum = 0.0
        self.seed_n = 0
        self.seeded = False
        self.seed_scale = math.nan  # the scale when seeded or restored (nan: neither)
        self.deviation: dict[str, float | None] = {}

    @property
    def temperature_degc(self) -> float:
        """The tire temperature by (9)-(11) at the load in ``prm`` (nan: not started)."""
        return self.t_base + self.prm[I_FZ] * self.heat

    @temperature_degc.setter
    def temperature_degc(self, value: float) -> None:
        self.t_base = value - self.prm[I_FZ] * self.heat

    def radius_mismatch(self, error: float, a_r: float, t_s: float) -> float:
        """The relative radius its relative pressure ``error`` stands for (a_R times it) at
        its seed's scale (nan: not seeded, or settling at bus time ``t_s``): the part its
        learning loop has taken put back."""
        if not t_s >= self.settle_until_s:
            return math.nan
        return a_r * error - math.log(self.v_scale / self.seed_scale)

    def restart(self) -> None:
        """Learn again (a reset), from the scale learnt so far."""
        self.seed_scale = math.nan
        self.calibrated = False
        self.learned_s = 0.0
        self.calibrated_at_s = math.nan
        self.seed_sum = 0.0
        self.seed_n = 0
        self.seeded = False


class Calibration:
    """Learning and tracking of every wheel's speed-reference scale, and reset requests.

    Parameters
    ----------
    config : ServiceConfig
        The ``calibration`` section, the ambient temperature.
    inputs : Admission
        The speed reference and the kernel's WHEEL records (``v_scale``).
    wheels : WheelSet
        The wheels: their estimators' pressure and temperature, their warning monitors.
    """

    def __init__(self, config: ServiceConfig, inputs: Admission, wheels: WheelSet) -> None:
        self.config = config.calibration
        self.enabled = self.config.enabled
        self.inputs = inputs
        self.wheels = wheels
        #: each wheel's radius sensitivity a_R (its truck_overrides may set it), and theirs
        #: in common for the common scale
        self.a_r = [wh.est.params.radius_pressure_pct_per_pct for wh in wheels.wheels]
        self._a_r_common = float(np.median(self.a_r))
        self._t_amb = config.estimator.ambient_temperature_degc
        self.gate = ResetGate(self.config, inputs, wheels)
        # each wheel's model parameters are its row of the estimators' bank: the load
        # learnt into them (WheelSet.set_load) is the thermal model's and the slip's too
        self.cal = [WheelCalibration(wh.monitor.reference_kpa, wheels.bank.params[wh.index])
                    for wh in wheels.wheels]
        self.common_scale = 1.0
        #: a wheel-based reference's own slip and speed growth (1.0: not wheel-based)
        self.reference = WheelReference(config, wheels, [c.prm for c in self.cal])
        self._ref = 1.0
        self._abs = AbsoluteRatio()
        self._next_s = -math.inf
        self._last_t = math.nan
        self._last_v = math.nan
        self._accel = 0.0
        self._axle, self._side = _axles_and_sides([wh.cfg.location for wh in wheels.wheels])
        self._apply()

    # ------------------------------------------------------------------ reset requests
    def request_reset(self, t_s: float, origin: Origin, source_address: int | None = None,
                      force: bool = False, reference_kpa: Mapping[int, float] | None = None
                      ) -> Refusal | None:
        """Ask for a reset at bus time ``t_s``: the tires have just been set to their cold
        reference pressure (``reference_kpa``: new references by tire location). Returns
        None if accepted (every wheel restarts at its reference and learns), else why not
        (counted, logged; the warnings stay)."""
        why = self.gate.check(t_s, origin, source_address, force, reference_kpa)
        if why is not None:
            return why
        refs = dict(reference_kpa or {})
        for c in self.cal:
            c.v_scale *= self.common_scale
        self.common_scale = 1.0
        self._abs = AbsoluteRatio()
        for wh, c in zip(self.wheels.wheels, self.cal):
            if wh.cfg.location in refs:
                c.reference_kpa = wh.monitor.reference_kpa = float(refs[wh.cfg.location])
            c.restart()
            wh.monitor.restore_level(NO_WARNING)
            self._restart_wheel(wh, c)
        self._apply()
        return None

    def _restart_wheel(self, wh: Wheel, c: WheelCalibration) -> None:
        """Restart a wheel's estimator at its reference pressure (brought to its current
        temperature), keeping that temperature."""
        temp = c.temperature_degc
        if not math.isfinite(temp):
            temp = float(wh.est.state[TEMPERATURE]) if wh.started else self._t_amb
        if not math.isfinite(temp):
            temp = self._t_amb
        c.temperature_degc = temp
        p_bar = self._warm_reference_kpa(wh, c, temp) / 100.0
        wh.resume = WheelCheckpoint(wh.cfg.location, temp, p_bar, 0.0, 0.0, NO_WARNING)
        self.wheels.stop(wh)
        c.settle_until_s = math.nan  # from its restart

    def _warm_reference_kpa(self, wh: Wheel, c: WheelCalibration, temp_degc: float) -> float:
        """The reference at ``temp_degc`` by the ideal-gas law (6), as the warning has it."""
        t_ref = wh.monitor.reference_temp_degc
        return c.reference_kpa * (temp_degc + 273.0) / (t_ref + 273.0)

    # ------------------------------------------------------------------ learning, tracking
    def update(self, t_s: float) -> None:
        """Learn and track at bus time ``t_s`` (at most every UPDATE_PERIOD_S; the engine
        calls it from its poll)."""
        if not self.enabled or self._next_s - 1.0 <= t_s < self._next_s:
            return
        self._next_s = t_s + UPDATE_PERIOD_S
        dt = t_s - self._last_t
        self._last_t = t_s
        if not 0.0 < dt <= 1.0:
            self._last_v = math.nan
            return
        inputs = self.inputs
        v = inputs.fresh_speed(t_s)
        if not v == v:
            self._last_v = math.nan
            return
        if self._last_v == self._last_v:
            self._accel += dt / (ACCEL_TAU_S + dt) * ((v - self._last_v) / dt - self._accel)
        self._last_v = v
        self._ref = self.reference.update(v, [
            (self._warm_reference_kpa(wh, c, c.temperature_degc) / 100.0,
             c.reference_kpa / 100.0, c.temperature_degc)
            for wh, c in ((w, self.cal[w.index]) for w in self.reference.wheels)],
            inputs.wheel_torque(), [self._scale(self.cal[w.index]) for w in self.reference.wheels])
        cfg = self.config
        in_window = cfg.speed_min_mps <= v <= cfg.speed_max_mps \
            and abs(self._accel) <= cfg.steady_accel_mps2
        self._warm_up(v, dt)
        self._resume_diverged()
        errors = self._errors(t_s)
        if in_window:
            for wh, c in zip(self.wheels.wheels, self.cal):
                e = errors[wh.index]
                if c.calibrated:
                    continue
                if not c.seeded:
                    if t_s - wh.t_omega <= inputs.stale_s[wh.speed_pgn] and \
                            inputs.gate_holding(wh.index, t_s) not in LEARN_SPOILERS:
                        self._seed(wh, c, v, dt)
                elif e == e and t_s >= c.settle_until_s:
                    self._learn(wh, c, e, dt, t_s)
        common = [e for e, c in zip(errors, self.cal) if c.calibrated and e == e]
        if v >= TRACK_MIN_SPEED_MPS:  # the tracking needs no steady speed (see _track)
            self._track(common, dt)
        if in_window:  # the load from the slip into the thermal models and the slip
            if self.reference.learn([c.radius_mismatch(e, a, t_s) for e, a, c in
                                     zip(errors, self.a_r, self.cal)], dt):
                self.wheels.set_load(self.reference.load)
        self._warning_offsets(common)
        self._deviations(errors)
        self._apply()

    def _warm_up(self, v: float, dt: float) -> None:
        """Step each wheel's open-loop tire temperature, eqs. (9)-(11): the estimators'
        temperature is not used, because it also absorbs what the force balance does not
        explain, and a wrong scale would move it (a loop through it runs away)."""
        for wh, c in zip(self.wheels.wheels, self.cal):
            if wh.started and c.settle_until_s != c.settle_until_s:
                c.settle_until_s = self._last_t + SETTLE_S
            if c.temperature_degc != c.temperature_degc:
                temp = float(wh.est.state[TEMPERATURE]) if wh.started else self._t_amb
                c.temperature_degc = temp if math.isfinite(temp) else self._t_amb
            v_w = v * self._scale(c)
            k = dt / (time_constant(v_w, c.prm) + dt)
            heat = c.prm[I_TB1] * abs(v_w) * c.prm[I_SPEEDK]  # (11)'s load term per N
            c.t_base += k * (stationary_temperature(v_w, self._t_amb, c.prm)
                             - c.prm[I_FZ] * heat - c.t_base)
            c.heat += k * (heat - c.heat)

    def _resume_diverged(self) -> None:
        """A wheel whose estimator restarted after a divergence from a temperature far from
        the thermal model's (a driven wheel restarts from the ambient) restarts again from
        the thermal model's: its temperature is (9)-(11) open loop in the radius estimators
        and the warning brings the reference to it (a dual end at 42 degC restarted at 15
        degC reads 8.6 % over-inflated for the tire's 15-60 min time constant: the 4x2's
        drive leak at a_R 0.015 was unseen)."""
        for wh, c in zip(self.wheels.wheels, self.cal):
            if wh.diverged_at <= c.diverged_seen_s or not wh.started:
                continue
            c.diverged_seen_s = wh.diverged_at
            temp = float(wh.est.state[TEMPERATURE])
            if c.temperature_degc == c.temperature_degc and \
                    not abs(temp - c.temperature_degc) <= RESUME_TOLERANCE_K:
                settle = c.settle_until_s
                self._restart_wheel(wh, c)
                c.settle_until_s = settle  # a continuation: its learning need not settle again

    def _errors(self, t_s: float) -> list[float]:
        """Per wheel, the relative error of its pressure estimate against its reference at
        the thermal model's temperature (nan: no usable estimate now)."""
        out = []
        for wh, c in zip(self.wheels.wheels, self.cal):
            e = math.nan
            # a learning wheel held for LEARN_SPOILERS stands still on a slip the bus
            # does not explain: the loop would integrate that error (docs/architecture.md)
            if wh.started and c.temperature_degc == c.temperature_degc and \
                    self.wheels.reason(wh, t_s) in (Reason.OK, Reason.CALIBRATING) and \
                    self.inputs.gate_holding(wh.index, t_s) not in LEARN_SPOILERS:
                p_kpa = float(wh.est.state[PRESSURE]) * 100.0
                e = p_kpa / self._warm_reference_kpa(wh, c, c.temperature_degc) - 1.0
            out.append(e)
        return out

    def _seed(self, wh: Wheel, c: WheelCalibration, v: float, dt: float) -> None:
        """One sample of a wheel's first SEED_S: the scale that puts the model's radius (12)
        at the reference pressure on the measured ``v / (omega (1 - lambda))``, lambda its
        model slip at the bus's torque, from the wheel speed only, not the estimator
        (docs/architecture.md "Calibration": why both)."""
        v_w = v * self._scale(c)
        p_bar = self._warm_reference_kpa(wh, c, c.temperature_degc) / 100.0
        lam = wheel_slip(wh, c.temperature_degc, p_bar, v_w, wh.omega, c.prm,
                         self.inputs.wheel_torque())
        if not abs(lam) <= SLIP_MAX:
            return  # the torque not known now, or a wheel spinning: not a sample
        radius = effective_radius(p_bar, v_w, c.prm)
        c.seed_sum += radius * wh.omega * (1.0 - lam) / (v * self.common_scale * self._ref)
        c.seed_n += 1
        c.learned_s += dt
        if c.learned_s >= SEED_S:
            c.v_scale = c.seed_scale = c.seed_sum / c.seed_n
            c.seeded = True
            self._restart_wheel(wh, c)  # from the reference, with the seeded scale

    def _learn(self, wh: Wheel, c: WheelCalibration, e: float, dt: float, t_s: float) -> None:
        """One accepted learning sample of a seeded wheel: the outer loop."""
        e = min(max(e, -ERROR_CLIP), ERROR_CLIP)
        c.v_scale *= 1.0 - self.config.learn_gain * self.a_r[wh.index] * e * dt
        c.learned_s += dt
        if c.learned_s >= self.config.learn_time_s:
            c.calibrated = True
            c.calibrated_at_s = t_s
            log.info("wheel %s calibrated at %.3f s: speed reference scale %.5f",
                     wh.cfg.name, t_s, c.v_scale)

    def _track(self, common: Sequence[float], dt: float) -> None:
        """The common correction: against the absolute reference where configured, else
        from the median of the calibrated wheels' errors ``common`` (3 or more), the common
        mode the warning sees too; at any speed above TRACK_MIN_SPEED_MPS."""
        if self.config.absolute_reference:
            if all(c.calibrated for c in self.cal):
                scale = self._abs.scale()
                if scale == scale:
                    self.common_scale = scale
            return
        if len(common) < 3:
            return
        m = min(max(float(np.median(common)), -ERROR_CLIP), ERROR_CLIP)
        self.common_scale *= 1.0 - self._a_r_common * m * dt / self.config.tracking_tau_s

    def _warning_offsets(self, common: Sequence[float]) -> None:
        """The warning compares each wheel with the others at once, in and out of the
        window: what the calibrated wheels show together (their median error) is the
        reference's, a relative method cannot see all tires losing together. Not with an
        absolute reference (it can), nor with fewer than 3 wheels."""
        offsets = self.wheels.warning_offset_kpa
        if self.config.absolute_reference or len(common) < 3:
            offsets[:] = [0.0] * len(offsets)
            return
        m = float(np.median(common))
        for wh, c in zip(self.wheels.wheels, self.cal):
            offsets[wh.index] = m * self._warm_reference_kpa(wh, c, c.temperature_degc) \
                if c.calibrated else 0.0

    def on_absolute(self, t_s: float, v_abs: float) -> None:
        """A value of the absolute reference (GNSS speed): its ratio to the reference."""
        if not self.enabled or not v_abs == v_abs:
            return
        v = self.inputs.fresh_speed(t_s)
        cfg = self.config
        if not (cfg.speed_min_mps <= v <= cfg.speed_max_mps
                and cfg.speed_min_mps <= v_abs <= cfg.speed_max_mps
                and abs(self._accel) <= cfg.steady_accel_mps2
                and ABS_RATIO_BOUNDS[0] < v / v_abs < ABS_RATIO_BOUNDS[1]):
            return  # outside the window, or a GNSS glitch: hold
        self._abs.add(t_s, v * self._ref / v_abs, all(c.calibrated for c in self.cal),
                      cfg.absolute_tau_s)

    def _deviations(self, errors: Sequence[float]) -> None:
        """Per wheel, the relative deviation of its pressure estimate from the others', its
        axle partner's and the diagonal's (the opposite side of the other axles)."""
        ok = [i for i, (e, c) in enumerate(zip(errors, self.cal)) if e == e and c.calibrated]
        axle, side = self._axle, self._side
        for i, c in enumerate(self.cal):
            e = errors[i]
            if i not in ok:
                c.deviation = {}
                continue
            others = [errors[j] for j in ok if j != i]
            partner = [errors[j] for j in ok if j != i and axle[j] == axle[i]]
            diag = [errors[j] for j in ok if axle[j] != axle[i] and side[j] != side[i]]
            c.deviation = {"others": e - float(np.median(others)) if others else None,
                           "axle": e - float(np.mean(partner)) if partner else None,
                           "diagonal": e - float(np.mean(diag)) if diag else None}

    def _scale(self, c: WheelCalibration) -> float:
        """The scale of a wheel's speed reference."""
        return c.v_scale * self.common_scale * self._ref

    def _apply(self) -> None:
        """The scales into the kernel's WHEEL records, and who is calibrating."""
        v_scale = self.inputs.state.wheels["v_scale"]
        for wh, c in zip(self.wheels.wheels, self.cal):
            v_scale[wh.index] = self._scale(c) if self.enabled else 1.0
            self.wheels.calibrating[wh.index] = self.enabled and not c.calibrated
            self.wheels.seeding[wh.index] = self.enabled and not (c.seeded or c.calibrated)

    # ------------------------------------------------------------------ status, persistence
    def status(self) -> dict[str, Any]:
        """The calibration as JSON-able data (the daemon's status file, ``tirevs health``)."""
        lt = self.config.learn_time_s
        source = "none"
        if self.config.absolute_reference:
            source = self.config.absolute_reference if self._abs.learned == self._abs.learned \
                else "none (absolute reference not learnt yet)"
        elif len(self.cal) >= 3:
            source = "median of the wheels"
        wheels = []
        for wh, c in zip(self.wheels.wheels, self.cal):
            wheels.append({
                "name": wh.cfg.name, "location": wh.cfg.location,
                "state": "calibrated" if c.calibrated else "learning",
                "progress": 1.0 if c.calibrated else round(min(c.learned_s / lt, 1.0), 4),
                "v_scale": round(c.v_scale, 6), "reference_kpa": c.reference_kpa,
                "calibrated_at_s": _finite(c.calibrated_at_s),
                "deviation": {k: _finite(v) for k, v in c.deviation.items()}})
        return {"enabled": self.enabled, "wheels": wheels,
                "common_scale": round(self.common_scale, 6), "common_source": source,
                "resets": {"accepted": dict(self.gate.accepted),
                           "refused": dict(self.gate.refused)}}

    def references_kpa(self) -> dict[int, float]:
        """Each wheel's cold reference pressure [kPa] in use, by tire location."""
        return {wh.cfg.location: c.reference_kpa for wh, c in zip(self.wheels.wheels, self.cal)}

    def checkpoint_fields(self, location: int) -> dict[str, Any]:
        """What a wheel's checkpoint keeps of its calibration."""
        for wh, c in zip(self.wheels.wheels, self.cal):
            if wh.cfg.location == location:
                return {"calibrated": c.calibrated and self.enabled, "v_scale": c.v_scale,
                        "common_scale": self.common_scale, "reference_kpa": c.reference_kpa,
                        "calibrated_at_s": c.calibrated_at_s if c.calibrated else 0.0,
                        "abs_ratio": self._abs.learned if self._abs.learned == self._abs.learned
                        else 0.0}
        return {}

    def restore(self, checkpoints: Sequence[WheelCheckpoint]) -> int:
        """Take the calibrations a checkpoint kept (a wheel without one learns); returns how
        many wheels are calibrated from it."""
        by_loc = {ck.location: ck for ck in checkpoints}
        n = 0
        for wh, c in zip(self.wheels.wheels, self.cal):
            ck = by_loc.get(wh.cfg.location)
            if ck is None or not ck.calibrated or not 0.5 < ck.v_scale < 2.0:
                continue
            c.calibrated = True
            c.v_scale = c.seed_scale = ck.v_scale
            c.learned_s = self.config.learn_time_s
            c.calibrated_at_s = ck.calibrated_at_s
            if ck.reference_kpa > 0:
                c.reference_kpa = wh.monitor.reference_kpa = ck.reference_kpa
            if 0.5 < ck.common_scale < 2.0:
                self.common_scale = ck.common_scale
            if ck.abs_ratio > 0:
                self._abs.restore(ck.abs_ratio, ck.common_scale)
            n += 1
        self._apply()
        return n


def _axles_and_sides(locations: Sequence[int]) -> tuple[list[int], list[int]]:
    """Per tire location (SPN 929: axle in the high nibble, tire from the left in the low),
    its axle and side (0 left, 1 right, by its place among its axle's monitored tires)."""
    axles = [loc >> 4 for loc in locations]
    sides = []
    for loc, axle in zip(locations, axles):
        same = sorted(x & 0xF for x, a in zip(locations, axles) if a == axle)
        sides.append(0 if same.index(loc & 0xF) < len(same) / 2 else 1)
    return axles, sides


def _finite(x: float | None) -> float | None:
    return round(x, 6) if x is not None and math.isfinite(x) else None
