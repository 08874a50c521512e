"""Operating-condition gating, compiled: the checks that hold the torque-driven part of the
estimators while the driveline does not carry the torque the bus reports (a brake applied,
the clutch open, a shift, a retarder, ABS/ASR, low speed, a gear change, a grade, a torque
balance that does not close).

Each check is a row of :data:`CHECK`: a field of a slot's payload (a switch, a percent, the
pitch) with its band, or a derived condition (:class:`Source`). A check that is on holds its
:class:`Gate` until ``until``: its input's stale time after its last frame while on, its
hold time after it releases. ``clock.held_until`` is the latest ``until`` of all checks, so
that a frame with nothing held costs one comparison. docs/architecture.md ("Gating") has the
signals and the numbers; :mod:`tirevs.engine.gating` builds the table.
"""

from __future__ import annotations

import enum
import math

import numpy as np
from numba import njit

from tirevs import model
from tirevs.estimators.base import HEAD, hold_measurements
from tirevs.estimators.freeroll import free_slip, freeroll_hold
from tirevs.model import FASTMATH, I_RL, I_SLIPEFF


class Gate(enum.IntEnum):
    """What holds an estimator (the bit of a wheel's ``gates`` mask; the order is the
    reasons' priority)."""

    BRAKE = 0
    CLUTCH = 1
    SHIFT = 2
    RETARDER = 3
    ABS = 4
    LOW_SPEED = 5
    GEAR_CHANGE = 6
    GRADE = 7
    TORQUE_BALANCE = 8
    TORQUE_CHANGE = 9


class Source(enum.IntEnum):
    """How a check is evaluated."""

    FIELD = 0        #: a field of its slot's frames: on outside [lo, hi]
    LOW_SPEED = 1    #: the speed reference below ``lo``
    GEAR_CHANGE = 2  #: ETC2's ratio moved by more than ``hi`` (relative): a pulse
    ALTITUDE = 3     #: the altitude's rise over ``lo`` metres driven, as a grade, beyond hi
    BALANCE = 4      #: the torque balance's residual over ``lo`` seconds beyond ``hi``
    TORQUE_RATE = 5  #: the bus's wheel torque moving faster than ``hi`` [N m/s] (over ``lo`` s)


#: one check: where it is read (slot, -1 for the speed reference's frames; the raw field as
#: FIELD's), its band, its hold, its state, and how often it was seen and valid
CHECK = np.dtype([
    ("source", np.int64), ("slot", np.int64), ("gate", np.int64), ("arms", np.bool_),
    ("other", np.int64),  # ALTITUDE: the pitch's check, which replaces it once valid (-1)
    ("context", np.bool_),  # read from the context DBC (not an input's field, not derived)
    ("shift", np.int64), ("mask", np.int64), ("valid_max", np.int64),
    ("scale", np.float64), ("offset", np.float64),
    ("lo", np.float64), ("hi", np.float64), ("hold_s", np.float64), ("stale_s", np.float64),
    ("on", np.bool_), ("until", np.float64), ("seen", np.float64), ("valid", np.float64),
    ("held", np.float64),                       # times it turned on
    ("t0", np.float64), ("x0", np.float64), ("acc", np.float64), ("t_prev", np.float64),
    ("n", np.float64), ("st", np.float64), ("sv", np.float64), ("stv", np.float64),
    ("stt", np.float64),                        # BALANCE: the least-squares slope's sums
    # BALANCE: its truck: 1/M, 1/R, drag, F_z C_rr's static and speed terms
    ("inv_m", np.float64), ("inv_r", np.float64), ("drag", np.float64),
    ("frr_s", np.float64), ("frr_v", np.float64),
])
#: the time constant [s] of the speed a held quarter car follows: the EKF's own estimate
#: averages the reference's noise over about a second at the paper's gains
HOLD_SPEED_TAU_S = 1.0



def new_checks(n: int) -> np.ndarray:
    """``n`` checks, none seen."""
    checks = np.zeros(n, dtype=CHECK)
    checks["slot"] = checks["other"] = -1
    checks["until"] = -np.inf
    for name in ("t0", "x0", "t_prev"):
        checks[name] = np.nan
    return checks


@njit(cache=True)
def _set(c, on, t):
    """A check's new reading at ``t``: while on it holds for its input's stale time, after
    it releases for its hold time."""
    if on:
        if not c.on:
            c.held += 1.0
        c.until = max(c.until, t + c.stale_s)
    elif c.on:
        c.until = t + c.hold_s
    c.on = on


@njit(cache=True)
def _restart(c, t, v):
    c.t0 = t
    c.acc = 0.0
    c.t_prev = t
    c.n = c.st = c.sv = c.stv = c.stt = 0.0
    _sample(c, t, v)


@njit(cache=True)
def _sample(c, t, v):
    x = t - c.t0
    c.n += 1.0
    c.st += x
    c.sv += v
    c.stv += x * v
    c.stt += x * x


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _balance(c, clock, t, v):
    """The torque balance over windows of ``c.lo`` s: the measured dv/dt (the least-squares
    slope of the speed samples: the end points alone would carry their noise) against the
    mean of the quarter car's ``(u / R - F_d - F_rr) / (M + J / R^2)`` with the bus's
    torque, eqs. (8) and (14) with the wheel turning with the vehicle."""
    u = clock.torque_pct * clock.k_torque * clock.gear
    dt = t - c.t_prev
    if math.isnan(u) or not 0.0 <= dt <= 1.0:  # no torque, a gap, the first sample
        _restart(c, t, v)
        return
    a = (u * c.inv_r - c.drag * v * abs(v) - c.frr_s - c.frr_v * v * v) * c.inv_m
    c.acc += a * dt
    c.t_prev = t
    _sample(c, t, v)
    span = t - c.t0
    if span >= c.lo:
        den = c.n * c.stt - c.st * c.st
        if den > 0.0:
            slope = (c.n * c.stv - c.st * c.sv) / den
            _set(c, abs(slope - c.acc / span) > c.hi, t)
        _restart(c, t, v)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _altitude(c, clock, t, alt):
    """The grade from the altitude over ``c.lo`` metres of the speed reference's distance."""
    if math.isnan(c.t_prev) or t - c.t_prev > 5.0 or math.isnan(clock.v):
        c.x0 = alt
        c.acc = 0.0
        c.t_prev = t
        return
    c.acc += clock.v * (t - c.t_prev)
    c.t_prev = t
    if c.acc >= c.lo:
        _set(c, abs(alt - c.x0) > c.hi * c.acc, t)
        c.x0 = alt
        c.acc = 0.0


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _torque_rate(c, t, u):
    """The wheel torque's rate from its low-pass over ``c.lo`` s (``c.x0``): a ramp of r N m/s
    leaves the torque ``r lo`` above it; a whole-percent step decays from it in ``lo``."""
    dt = t - c.t_prev
    if math.isnan(c.x0) or not 0.0 <= dt <= 1.0:  # the first torque, or a gap
        c.x0 = u
    else:
        c.x0 += dt / (c.lo + dt) * (u - c.x0)
        _set(c, abs(u - c.x0) > c.hi * c.lo, t)
    c.t_prev = t


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def on_frame(state, k_slot, t, payload, speed, gear_before, torque):
    """The checks of an admitted frame of slot ``k_slot`` (``speed``: it carried the speed
    reference; ``gear_before``: ETC2's ratio before it, nan when not ETC2; ``torque``: the
    wheel torque it gave [N m], nan when not EEC1). Updates ``clock.held_until``."""
    clock = state.clock[0]
    checks = state.checks
    changed = False
    for j in range(checks.shape[0]):
        c = checks[j]
        src = c.source
        if src == Source.FIELD or src == Source.ALTITUDE:
            if c.slot != k_slot:
                continue
            c.seen += 1.0
            raw = np.int64(payload >> np.uint64(c.shift)) & c.mask
            if raw > c.valid_max:
                continue
            c.valid += 1.0
            if c.arms:
                clock.gates_armed = True
            x = raw * c.scale + c.offset
            if src == Source.FIELD:
                _set(c, x < c.lo or x > c.hi, t)
            elif clock.gates_armed and (c.other < 0 or checks[c.other].valid == 0.0):
                _altitude(c, clock, t, x)
            changed = True
        elif not clock.gates_armed:
            continue
        elif src == Source.LOW_SPEED and speed:
            c.seen += 1.0
            c.valid += 1.0
            _set(c, clock.v < c.lo, t)
            changed = True
        elif src == Source.BALANCE and speed:
            c.seen += 1.0
            c.valid += 1.0
            _balance(c, clock, t, clock.v)
            changed = True
        elif src == Source.TORQUE_RATE and not math.isnan(torque):
            c.seen += 1.0
            c.valid += 1.0
            _torque_rate(c, t, torque)
            changed = True
        elif src == Source.GEAR_CHANGE and not math.isnan(gear_before):
            c.seen += 1.0
            c.valid += 1.0
            if abs(clock.gear - gear_before) > c.hi * gear_before:
                c.held += 1.0
                c.until = max(c.until, t + c.hold_s)
            changed = True
    if changed:
        until = -np.inf
        for j in range(checks.shape[0]):
            until = max(until, checks[j].until)
        clock.held_until = until


@njit(cache=True)
def holding(checks, mask, t):
    """The first gate of ``mask`` a check holds at ``t`` (-1: none)."""
    first = 64
    for j in range(checks.shape[0]):
        c = checks[j]
        if c.until > t and mask >> c.gate & 1 and c.gate < first:
            first = c.gate
    return first if first < 64 else -1


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _held_step(s, prm, t, v, w, u):
    """A quarter car's sample while held: the measurements kept, the clock on, the
    temperature and pressure (and the EKF's covariance) as they were; the speed follows the
    reference (low-passed over HOLD_SPEED_TAU_S) and the wheel speed is the steady state of (8) at the bus's torque (the slip
    of (2) that carries it, eq. (1)), so that at the release, when the torque is the
    wheel's again, the model starts in balance and nothing is pushed into T or P."""
    dt = hold_measurements(s, t, v, w, u)
    if dt < 0.0:
        return
    s[HEAD.t] = t
    x = s[HEAD.x:HEAD.x + 4]
    if not math.isnan(v):  # the reference low-passed: its noise would be an acceleration
        x[0] += dt / (HOLD_SPEED_TAU_S + dt) * (v - x[0])
    torque = s[HEAD.u]
    if not math.isnan(torque) and x[0] > 1.0:
        lam = free_slip(x[2], x[3], x[0], x[1], prm, torque, 1.0)
        radius = model.effective_radius(x[3], x[0], prm) if prm[I_SLIPEFF] > 0.5 \
            else prm[I_RL]
        x[1] = x[0] / (radius * (1.0 - lam))


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def hold_rows(bank, state, t, freeroll, ekf, smo, ekf_mass):
    """Hold the held wheels before a step at ``t``: a free-rolling row (kind ``freeroll``)
    loses its radius interval and steps on (its thermal model needs no torque); a quarter
    car (``ekf``, ``smo``, ``ekf_mass``: its load too) keeps its temperature and pressure
    (:func:`_held_step`), and its
    measurements are taken off ``bank.meas`` so that the
    common step skips it. Returns the rows stepped here."""
    m = bank.meas
    n = 0
    for i in range(bank.states.shape[0]):
        if not bank.active[i] or holding(state.checks, state.wheels[i].gates, t) < 0:
            continue
        s = bank.states[i]
        kind = bank.kinds[i]
        if kind == freeroll:
            freeroll_hold(s)
        elif (kind == ekf or kind == smo or kind == ekf_mass) and not (
                math.isnan(m[0, i]) and math.isnan(m[1, i]) and math.isnan(m[2, i])):
            _held_step(s, bank.params[i], t, m[0, i], m[1, i], m[2, i])
            m[0, i] = m[1, i] = m[2, i] = np.nan
            n += 1
    return n
