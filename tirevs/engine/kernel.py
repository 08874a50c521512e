"""The compiled per-frame path of :class:`tirevs.engine.engine.Engine`: admission checks,
decoding of the input PGNs straight from the payload, routing to the wheels and the
estimator steps, for a run of frames in one call.

The whole per-frame state lives in the record arrays of :class:`KernelState`, laid out by
the dtypes below (the one layout spec: the engine reads and writes the same fields by
name), so that the daemon (one frame per call) and a replay (thousands per call) run the
same code. The rare cases the kernel does not handle return to the engine's Python at the
frame concerned, with the state as it was (see :class:`Stop`).
docs/architecture.md has the design notes.
"""

from __future__ import annotations

import enum
import math
from collections import namedtuple

import numpy as np
from numba import njit

from tirevs.engine import gates
from tirevs.estimators.base import in_physical_region
from tirevs.estimators.ekf import ekf_step
from tirevs.estimators.ekf_mass import ekf_mass_step
from tirevs.estimators.freeroll import freeroll_step
from tirevs.estimators.smo import smo_step
from tirevs.model import FASTMATH


class Kind(enum.IntEnum):
    """The estimator's compiled step (a number: numba cannot cache a function argument)."""

    EKF = 0
    SMO = 1
    FREEROLL = 2
    EKF_MASS = 3


KIND_OF_STEP = {ekf_step: Kind.EKF, smo_step: Kind.SMO, freeroll_step: Kind.FREEROLL,
                ekf_mass_step: Kind.EKF_MASS}


class Role(enum.IntEnum):
    """What an input PGN's frames feed."""

    OTHER = 0    #: nothing (admitted and counted only)
    WHEELS = 1   #: wheel speeds (HRW): omega of the wheels routed to it
    SPEED = 2    #: the vehicle speed reference (CCVS1, VDS)
    TORQUE = 3   #: engine percent torque (EEC1)
    GEAR = 4     #: gear ratio (ETC2)
    PYTHON = 5   #: decoded by the codec in the engine's Python (EBC2's relative speeds)
    GATE = 6     #: context for the gates only (EBC1, ETC1, ERC1: tirevs.engine.gates)
    FRICTION = 7  #: the engine's friction percent torque (EEC3), off EEC1's torque


class Stop(enum.IntEnum):
    """Why :func:`ingest` returned (``k`` is the frame index it returned)."""

    DONE = 0       #: every frame processed
    PYTHON = 1     #: frame k is for the engine's Python (not processed)
    TIME_JUMP = 2  #: frame k confirms a clock step (not processed)
    DIVERGED = 3   #: frame k-1 made an estimator leave the physical region
    POLL = 4       #: frame k-1 made a poll due
    IDLE = 5       #: before frame k the inputs paused longer than the idle tick


DONE, PYTHON, TIME_JUMP, DIVERGED, POLL, IDLE = Stop


class Verdict(enum.IntEnum):
    """The admission checks' verdict on one frame (:func:`admit`)."""

    ADMIT = 0   #: used
    REJECT = 1  #: dropped (counted)
    JUMP = 2    #: it confirms a clock step (nothing changed yet)


#: the inputs and the bus clock (one record)
CLOCK = np.dtype([
    ("last_t", np.float64),        # newest bus time accepted
    ("outlier_t", np.float64),     # time stamp of the outlier held (see admit)
    ("outlier_last", np.float64),  # the bus time when it came
    ("has_outlier", np.bool_),
    ("v", np.float64),             # vehicle speed [m/s] and its time
    ("t_v", np.float64),
    ("torque_pct", np.float64),    # engine percent torque and its time
    ("t_torque", np.float64),
    ("gear", np.float64),          # gear ratio and its time (+inf: fixed by the config)
    ("t_gear", np.float64),
    ("k_torque", np.float64),      # wheel torque per percent and unit of gear ratio [N m]
    ("waiting", np.int64),         # wheels waiting to start (their frames go to Python)
    ("tolerance_back_s", np.float64),  # the engine's constants, see engine.py
    ("gap_reseed_s", np.float64),
    ("jump_agree_s", np.float64),
    ("jump_forget_s", np.float64),
    ("poll_clock_back_s", np.float64),
    ("friction_pct", np.float64),  # EEC3's friction percent torque, its time, its stale time
    ("t_friction", np.float64),
    ("friction_stale_s", np.float64),
    ("held_until", np.float64),    # a gate holds some wheel before this (gates.on_frame)
    ("gates_armed", np.bool_),     # a context message was seen: the derived gates act
])
#: one input PGN ("slot"): how it is recognised, the sender followed, its last frame and
#: its presence record
SLOT = np.dtype([
    ("key", np.int64),          # PGN << 8
    ("sa", np.int64),           # the source address of a wheels' own slot (-1: any sender)
    ("by_sa", np.int64),        # the first of this PGN's own slots (-1: none; see find_slot)
    ("role", np.int64),         # Role
    ("min_length", np.int64),   # minimum data length
    ("sender", np.int64),       # identifier of the sender followed (-1: none yet)
    ("pinned", np.int64),       # source address pinned by the config (-1: none)
    ("n_fields", np.int64),     # raw fields in the field table
    ("fraction_field", np.int64),  # EEC1: SPN 4154's fraction field (-1: none)
    ("used_fields", np.int64),  # bit f: the estimators use field f (its n/a values count)
    ("last_length", np.int64),  # data length of the last frame used
    ("last_payload", np.uint64),
    ("last_t", np.float64),     # time of the last frame used (-inf: none)
    ("stale_s", np.float64),
    ("min_interval_s", np.float64),  # sooner than this after the last is a burst
    ("frames", np.float64),     # presence: frames used, first, last, longest gap and
    ("first", np.float64),      # where it began, total time stale
    ("last", np.float64),
    ("longest_gap", np.float64),
    ("longest_gap_at", np.float64),
    ("stale_sum", np.float64),
    ("checks", np.int64),       # gates' checks read on this slot's frames (0: none)
])
#: one raw field of a slot's payload: ``value = (payload >> shift & mask) * scale + offset``,
#: valid up to ``valid_max`` (above: not available or error)
FIELD = np.dtype([("shift", np.int64), ("mask", np.int64), ("valid_max", np.int64),
                  ("scale", np.float64), ("offset", np.float64)])
#: one wheel's route (the slot and field of its wheel speed, the brake controller's radius),
#: its last omega and the scale of the speed reference it is fed (``v * v_scale``)
WHEEL = np.dtype([("slot", np.int64), ("field", np.int64), ("radius_m", np.float64),
                  ("omega", np.float64), ("t_omega", np.float64), ("v_scale", np.float64),
                  ("gates", np.int64)])  # the bits of the gates.Gate that hold this wheel
#: the per-frame counters (one record); the rejections are named as Engine.stats counts them
REJECTED = {"bad_timestamp": "BAD_TIMESTAMP", "foreign": "FOREIGN_SOURCE",
            "outlier": "TIME_OUTLIER", "duplicate": "DUPLICATE", "burst": "BURST"}
COUNTS = np.dtype([(name, np.int64) for name in (
    "frames", "decoded", "na_values", "samples", "out_of_order", "sender_changes",
    *REJECTED)])

# The compiled functions take these named structures; numba's dispatcher types a
# namedtuple of record arrays slowly (tens of microseconds a call), so the entry points
# Python calls (at the end of this module) take their fields flat, ``f(*state, ...)``, and
# rebuild the structures inside.

#: the per-frame state
KernelState = namedtuple("KernelState", "clock slots fields wheels counts checks")
#: the wheels' estimators, a row per wheel: its estimator (the int of a :class:`Kind`), its
#: state, its truck's parameters and its gains (rows padded to the longest), and the
#: measurements of the current frame (rows v, omega, u; column = wheel; nan = none)
Bank = namedtuple("Bank", "kinds states params gains meas active")
#: a run of frames: time stamps, identifiers, data lengths, little-endian payloads
Frames = namedtuple("Frames", "t arbitration_id length payload")


def new_state(n_slots: int, n_fields: int, n_wheels: int, n_checks: int = 0) -> KernelState:
    """A fresh state: no input heard, no frame used, ``n_checks`` gate checks."""
    clock = np.zeros(1, dtype=CLOCK)
    c = clock[0]
    for name in ("outlier_t", "outlier_last", "v", "torque_pct", "gear"):
        c[name] = np.nan
    for name in ("last_t", "t_v", "t_torque", "t_gear", "t_friction", "held_until"):
        c[name] = -np.inf
    slots = np.zeros(n_slots, dtype=SLOT)
    for name in ("sender", "pinned", "fraction_field", "last_length", "sa", "by_sa"):
        slots[name] = -1
    slots["last_t"] = -np.inf
    for name in ("first", "last", "longest_gap_at"):
        slots[name] = np.nan
    wheels = np.zeros(n_wheels, dtype=WHEEL)
    wheels["slot"] = wheels["field"] = -1
    wheels["omega"] = np.nan
    wheels["t_omega"] = -np.inf
    wheels["v_scale"] = 1.0
    return KernelState(clock, slots, np.zeros((n_slots, n_fields), dtype=FIELD), wheels,
                       np.zeros(1, dtype=COUNTS), gates.new_checks(n_checks))


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _step_rows(bank, t):
    """Step the wheels with ``bank.active[i]`` that have a measurement in column ``i`` of
    ``bank.meas``, each with its own estimator, truck and gains; clear ``active[i]`` where
    the state left the physical region. Returns ``(stepped, diverged)``."""
    bad = 0
    n = 0
    m = bank.meas
    for i in range(bank.states.shape[0]):
        v = m[0, i]
        w = m[1, i]
        u = m[2, i]
        if not bank.active[i] or (math.isnan(v) and math.isnan(w) and math.isnan(u)):
            continue
        n += 1
        s = bank.states[i]
        kind = bank.kinds[i]
        if kind == Kind.EKF:
            ekf_step(s, bank.params[i], bank.gains[i], t, v, w, u)
        elif kind == Kind.SMO:
            smo_step(s, bank.params[i], bank.gains[i], t, v, w, u)
        elif kind == Kind.EKF_MASS:
            ekf_mass_step(s, bank.params[i], bank.gains[i], t, v, w, u)
        else:
            freeroll_step(s, bank.params[i], bank.gains[i], t, v, w, u)
        if not in_physical_region(s):
            bank.active[i] = False
            bad += 1
    return n, bad


class Sender(enum.IntEnum):
    """Who sent a frame, for the sender check of :func:`admit`."""

    FOREIGN = 0   #: not the sender followed (dropped)
    FOLLOWED = 1  #: the sender followed, the first heard, or it with another priority
    TAKEOVER = 2  #: another sender, taking over from a silent one


@njit(cache=True)
def _sender_of(clock, slot, counts, arb, t):
    """Whether ``arb`` is the slot's sender (a :class:`Sender`); a foreign one is counted."""
    sender = slot.sender
    if sender == arb:
        return Sender.FOLLOWED
    sa = arb & 0xFF
    if slot.pinned >= 0 and slot.pinned != sa:
        counts.foreign += 1
        return Sender.FOREIGN
    if sender >= 0 and sender & 0xFF != sa:
        if slot.last_t - clock.tolerance_back_s <= t < slot.last_t + slot.stale_s:
            counts.foreign += 1  # the usual sender is live
            return Sender.FOREIGN
        return Sender.TAKEOVER
    return Sender.FOLLOWED


@njit(cache=True)
def _record_presence(slot, t):
    """A used frame's place in its slot's presence record."""
    n = slot.frames
    if n > 0.0:
        gap = t - slot.last
        if gap > slot.longest_gap:
            slot.longest_gap = gap
            slot.longest_gap_at = slot.last
        if gap > slot.stale_s:
            slot.stale_sum += gap - slot.stale_s
    else:
        slot.first = t
    slot.frames = n + 1.0
    slot.last = t


@njit(cache=True)
def _admit(state, k_slot, arb, t, payload, length):
    """The admission checks of one decoded input frame (see ``Engine._admit``): ADMIT (its
    slot's last frame and presence updated, ``decoded`` counted), REJECT (counted) or JUMP
    (it confirms a clock step: nothing changed; the engine restarts the estimators and
    admits it again)."""
    clock = state.clock[0]
    counts = state.counts[0]
    slot = state.slots[k_slot]
    if not t - t == 0.0:  # nan or infinite
        counts.bad_timestamp += 1
        return Verdict.REJECT
    sender = _sender_of(clock, slot, counts, arb, t)
    if sender == Sender.FOREIGN:
        return Verdict.REJECT
    last = clock.last_t
    if (t > last + clock.gap_reseed_s and last > -np.inf) or t < last - clock.tolerance_back_s:
        if clock.has_outlier and abs(t - clock.outlier_t) <= clock.jump_agree_s:
            return Verdict.JUMP
        clock.outlier_t = t
        clock.outlier_last = last
        clock.has_outlier = True
        counts.outlier += 1
        return Verdict.REJECT
    d = t - slot.last_t
    if 0.0 <= d < slot.min_interval_s:
        if d < 1e-3 and payload == slot.last_payload and length == slot.last_length:
            counts.duplicate += 1
        else:
            counts.burst += 1
        return Verdict.REJECT
    # used: the clock, the sender, the last frame and the presence move on
    if t < last:
        counts.out_of_order += 1
    else:
        clock.last_t = t
        if clock.has_outlier and t > clock.outlier_last + clock.jump_forget_s:
            clock.has_outlier = False
    if sender == Sender.TAKEOVER:
        counts.sender_changes += 1
    slot.sender = arb
    slot.last_t = t
    slot.last_payload = payload
    slot.last_length = length
    counts.decoded += 1
    _record_presence(slot, t)
    return Verdict.ADMIT


@njit(cache=True)
def raw_field(payload, field):
    """Raw value of a field of a little-endian payload, and whether it is valid (False
    above the valid range: not available or error)."""
    raw = np.int64(payload >> np.uint64(field.shift)) & field.mask
    return raw, raw <= field.valid_max


@njit(cache=True)
def _count_na(state, k_slot, payload):
    """How many of the fields the estimators use are not available (or error) in a slot's
    payload (``na_values``)."""
    slot = state.slots[k_slot]
    n = 0
    for f in range(slot.n_fields):
        if slot.used_fields >> f & 1 and not raw_field(payload, state.fields[k_slot, f])[1]:
            n += 1
    return n


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _route(state, meas, k_slot, t, payload):
    """Decode an admitted frame of a slot whose role the kernel knows (not Role.PYTHON) into
    the inputs and the measurements ``meas`` (rows v, omega, u; nan = none). Returns
    whether the wheels have a measurement to step with."""
    clock = state.clock[0]
    role = state.slots[k_slot].role
    fields = state.fields[k_slot]
    step = False
    gear_before = clock.gear if role == Role.GEAR else np.nan
    torque = np.nan
    if role == Role.WHEELS:
        meas[:, :] = np.nan
        for i in range(state.wheels.shape[0]):
            wheel = state.wheels[i]
            if wheel.slot != k_slot:
                continue
            f = fields[wheel.field]
            raw, ok = raw_field(payload, f)
            if ok:
                w = (raw * f.scale + f.offset) / wheel.radius_m
                wheel.omega = w
                wheel.t_omega = t
                meas[1, i] = w
                step = True
    elif role > Role.WHEELS and role != Role.GATE:  # one value: speed, torque, gear, friction
        f = fields[0]
        raw, ok = raw_field(payload, f)
        if ok:
            x = raw * f.scale + f.offset
            if role == Role.SPEED:
                clock.v = x
                clock.t_v = t
                meas[:, :] = np.nan
                for i in range(state.wheels.shape[0]):
                    meas[0, i] = x * state.wheels[i].v_scale
                step = True
            elif role == Role.TORQUE:
                k_fraction = state.slots[k_slot].fraction_field
                if k_fraction >= 0:
                    fraction = fields[k_fraction]
                    fr, fr_ok = raw_field(payload, fraction)
                    if fr_ok:
                        x += fr * fraction.scale + fraction.offset
                if clock.t_friction >= t - clock.friction_stale_s:
                    x -= clock.friction_pct  # net torque: EEC1 minus EEC3's friction
                clock.torque_pct = x
                clock.t_torque = t
                u = x * clock.k_torque * clock.gear
                torque = u
                if u == u:
                    meas[:, :] = np.nan
                    meas[2, :] = u
                    step = True
            elif role == Role.FRICTION:
                clock.friction_pct = x
                clock.t_friction = t
            elif x > 0:  # Role.GEAR
                clock.gear = x
                clock.t_gear = t
    if state.slots[k_slot].checks > 0:
        gates.on_frame(state, k_slot, t, payload, role == Role.SPEED,
                       gear_before, torque)
    return step


@njit(cache=True)
def find_slot(slots, arb):
    """The slot of an identifier: the slot of its PGN and source address if wheels name
    that sender (a PGN's such slots are contiguous from its usual slot's ``by_sa``), else
    the PGN's usual slot, or -1."""
    key = arb & 0x03FFFF00
    for j in range(slots.shape[0]):
        if slots[j].key == key:
            k = slots[j].by_sa
            if k >= 0:
                sa = arb & 0xFF
                while k < slots.shape[0] and slots[k].key == key:
                    if slots[k].sa == sa:
                        return k
                    k += 1
            return j
    return -1


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _ingest(bank, state, frames, k0, poll_at, idle_s):
    """Process the ordinary 29-bit data frames ``k0, k0+1, ...`` until one needs the
    engine's Python or the caller's attention. Returns ``(k, Stop)``.

    After a frame at ``t`` with ``t >= poll_at`` or ``t < poll_at - poll_clock_back_s`` the
    call returns POLL (the engine's poll has frames due); before a frame that comes more
    than ``idle_s`` after the newest time stamp used, IDLE (the daemon would have polled in
    between)."""
    clock = state.clock[0]
    counts = state.counts[0]
    k = k0
    n = frames.t.shape[0]
    while k < n:
        t = frames.t[k]
        if k > k0 and t > clock.last_t + idle_s:
            return k, Stop.IDLE
        if clock.waiting != 0:
            return k, Stop.PYTHON
        arb = np.int64(frames.arbitration_id[k])
        k_slot = find_slot(state.slots, arb)
        length = np.int64(frames.length[k])
        if k_slot < 0 or state.slots[k_slot].role == Role.PYTHON \
                or length < state.slots[k_slot].min_length:
            return k, Stop.PYTHON
        payload = frames.payload[k]
        counts.frames += 1
        verdict = _admit(state, k_slot, arb, t, payload, length)
        if verdict == Verdict.JUMP:
            counts.frames -= 1  # the engine takes it from here
            return k, Stop.TIME_JUMP
        k += 1
        if verdict == Verdict.ADMIT:
            counts.na_values += _count_na(state, k_slot, payload)
            if _route(state, bank.meas, k_slot, t, payload):
                if t < clock.held_until:
                    counts.samples += gates.hold_rows(bank, state, t, Kind.FREEROLL, Kind.EKF,
                                                      Kind.SMO, Kind.EKF_MASS)
                stepped, bad = _step_rows(bank, t)
                counts.samples += stepped
                if bad:
                    return k, Stop.DIVERGED
        if t >= poll_at or t < poll_at - clock.poll_clock_back_s:
            return k, Stop.POLL
    return k, Stop.DONE


# ---------------------------------------------------------------- entry points for Python
# Each takes the fields of its structures flat, in the structures' order:
# ``ingest(*bank, *state, *frames, k0, poll_at, idle_s)``.

def compiled_entry(dispatcher, args: tuple):
    """The compiled version of ``dispatcher`` for the types of ``args`` (loaded from the
    cache or compiled now), to be called without the dispatcher's resolution of the
    argument types (about 1 us of :func:`ingest`'s 19 arguments, a call costs 2-3 us).
    Only for calls whose arrays keep the types of those in ``args``: the entry unboxes
    them unchecked (numbers are converted: a float argument takes an int)."""
    return dispatcher.compile(tuple(_type_of(dispatcher, a) for a in args))


#: numba's types of the arrays seen by compiled_entry, by what makes them (numba types a
#: record dtype anew each time: half a millisecond)
_ARRAY_TYPES: dict[tuple, object] = {}


def _type_of(dispatcher, a):
    if not isinstance(a, np.ndarray):
        return dispatcher.typeof_pyval(a)
    f = a.flags
    key = (a.dtype, a.ndim, f.c_contiguous, f.f_contiguous, f.writeable, f.aligned)
    t = _ARRAY_TYPES.get(key)
    if t is None:
        t = _ARRAY_TYPES[key] = dispatcher.typeof_pyval(a)
    return t


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def ingest(kinds, states, params, gains, meas, active, clock, slots, fields, wheels, counts,
           checks, t, arbitration_id, length, payload, k0, poll_at, idle_s):
    """:func:`_ingest`: process ordinary 29-bit data frames from ``k0``; ``(k, why)``, why
    the int of a :class:`Stop` (boxing an enum member costs a microsecond a call)."""
    k, why = _ingest(Bank(kinds, states, params, gains, meas, active),
                     KernelState(clock, slots, fields, wheels, counts, checks),
                     Frames(t, arbitration_id, length, payload), k0, poll_at, idle_s)
    return k, why.value


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def step_rows(kinds, states, params, gains, meas, active, t):
    """:func:`_step_rows` (``(stepped, diverged)``)."""
    return _step_rows(Bank(kinds, states, params, gains, meas, active), t)


@njit(cache=True)
def admit(clock, slots, fields, wheels, counts, checks, k_slot, arb, t, payload, length):
    """:func:`_admit` (the int of a :class:`Verdict`)."""
    return _admit(KernelState(clock, slots, fields, wheels, counts, checks), k_slot, arb, t,
                  payload, length).value


@njit(cache=True)
def count_na(clock, slots, fields, wheels, counts, checks, k_slot, payload):
    """:func:`_count_na`."""
    return _count_na(KernelState(clock, slots, fields, wheels, counts, checks),
                     k_slot, payload)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def route(clock, slots, fields, wheels, counts, checks, meas, k_slot, t, payload):
    """:func:`_route` (whether the wheels have a measurement to step with)."""
    return _route(KernelState(clock, slots, fields, wheels, counts, checks), meas,
                  k_slot, t, payload)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def hold_rows(kinds, states, params, gains, meas, active, clock, slots, fields, wheels,
              counts, checks, t):
    """:func:`gates.hold_rows` (the Python path's, before :func:`step_rows`)."""
    return gates.hold_rows(Bank(kinds, states, params, gains, meas, active),
                           KernelState(clock, slots, fields, wheels, counts, checks),
                           t, Kind.FREEROLL, Kind.EKF, Kind.SMO, Kind.EKF_MASS)
