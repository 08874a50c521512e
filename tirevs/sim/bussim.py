"""The plant on the bus: a simulated truck that sends the J1939 traffic tirevs reads.

:class:`BusSimulator` runs the paper's model (eq. (14)) for every monitored wheel of a
:class:`~tirevs.config.ServiceConfig`: ``n`` wheels, each with its own tire state
``(omega_i, T_i, P_i)``, and one vehicle speed ``v`` shared by all of them,

.. math::

    n M \\dot v = \\sum_i (F_{x,i} - F_d - F_{rr,i}), \\qquad
    J \\dot\\omega_i = u_i - F_{x,i} R_i - C_f \\omega_i,

with ``M`` the quarter-car mass, so that one wheel is exactly the paper's quarter car. Every
driven wheel gets the same torque ``u`` from the scenario's speed controller (the PI(D) of
:mod:`tirevs.sim.simulator`, same law, same bumpless start, same anti-windup); a wheel with
``driven: false`` gets none. Pressure follows the ideal-gas law (6) times each wheel's air-mass
fraction, which the scenario's pressure events change, for every wheel unless
``wheel_events`` gives a wheel its own list. The integration is the classic fourth-order
Runge-Kutta of :func:`tirevs.sim.simulator.simulate`, at ``scenario.step_s``, compiled with numba,
in chunks of about 100 ms so that memory stays constant however long the drive.

What the ECUs send (encoded with :meth:`tirevs.j1939.codec.Codec.encode_input`, so quantised by the
DBC scaling, at the DBC cycle times, each message with its own phase):

========  ======  ================================================================
message   period  content
========  ======  ================================================================
HRW       20 ms   each wheel ``(omega + noise) * brake_radius_m`` (the brake ECU's own
                  conversion); wheels tirevs does not monitor roll freely
EBC2      100 ms  the same speeds, SPN 904 the mean of the front wheels
CCVS1     100 ms  ``v + noise``
VDS       1 s     GNSS speed ``v + noise``, pitch 0
EEC1      20 ms   percent torque ``u / pct_to_wheel_nm_per_ratio / gear_ratio`` (SPN 513 +
                  SPN 4154), engine speed ``mean(omega_driven) * axle_ratio * gear_ratio``
ETC2      100 ms  the constant gear ratio and current gear
========  ======  ================================================================

A monitored wheel's ECU samples the plant at the last integration step at or before the
frame's time stamp (the frame times themselves are exact: ``phase + k * period``). Noise is
the scenario's ``noise`` (relative to the value, on ``omega`` [rad/s] and ``v`` [m/s], as in
the simulator), drawn from a seeded PCG64 generator. A wheel position the config does not
monitor (the front axle of a 4x2 truck, say) rolls freely at ``v / R(P_nom, v)`` with the
truck's loaded radius as brake radius, so that EBC2's front axle speed exists; a second rear
axle nobody monitors is sent as not available.

Beside them, with ``background=True``, other ECUs talk as on a real truck: EEC2, ET1, LFE,
AMB, two DM1, TSC1 and three proprietary messages (:data:`BACKGROUND`), none of them an input
or output PGN of tirevs.

Stability: RK4 on the wheel mode is stable for ``step_s < 2.8 / lambda`` with
``lambda = R^2 F_z (2 mu0 / lam0) / (J max(v, v_floor))`` (the slip stiffness of eq. (2));
1 ms is stable above about 2 m/s for the paper's truck, the paper's 0.2 ms down to standstill.
Beyond the bound the integration does not blow up: the saturating adhesion (2) catches it on a
spurious slip (at 1 m/s and 1 ms the wheel settles 25 % too slow), so a wrong step is an error
(:class:`~tirevs.errors.ConfigError`) when the simulator is built, from
:func:`max_stable_step_s` at the drive's lowest reference speed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import os
import threading
import time
import types
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Final, TypeAlias

import can
import numpy as np
from numba import njit

from tirevs import model
from tirevs.config import ServiceConfig
from tirevs.errors import ConfigError
from tirevs.j1939.codec import Codec
from tirevs.j1939.ids import (
    PGN_CCVS1,
    PGN_EBC2,
    PGN_EEC1,
    PGN_ETC2,
    PGN_HRW,
    PGN_TIRE1,
    PGN_TIRE2,
    PGN_TIREVS_EST,
    PGN_VDS,
    j1939_id,
    pgn_of,
)
from tirevs.logs.candump import DEFAULT_EPOCH_S, CandumpWriter, TextSink
from tirevs.model import FASTMATH, ModelParams
from tirevs.sim.simulator import PressureEvent, Scenario, _air_fraction, _speed_ref

__all__ = [
    "BACKGROUND",
    "BackgroundMessage",
    "DEFAULT_STEP_S",
    "TRUTH_COLUMNS",
    "BusSimulator",
    "Frame",
    "SendStats",
    "SimulationSummary",
    "TruthCsvWriter",
    "TruthRow",
    "bus_scenario",
    "max_stable_step_s",
    "run_simulation",
    "send_to_bus",
    "write_truth_csv",
]

log = logging.getLogger(__name__)

Frame: TypeAlias = tuple[float, int, bytes]
"""One frame: ``(t_s, arbitration_id, data)``, a 29-bit identifier and its data bytes."""

DEFAULT_STEP_S: Final = 1e-3
"""Integration step [s] for drives on the bus: stable above about 2 m/s (see the module doc)."""

TRUTH_PERIOD_S: Final = 0.1
CHUNK_S: Final = 0.1  # integration chunk: bounded memory, a few numba calls per second

TRUTH_COLUMNS: Final = (
    "t_s",
    "location",
    "v_mps",
    "omega_radps",
    "temperature_degc",
    "pressure_kpa",
    "radius_m",
    "crr",
    "torque_nm",
)

#: J1939 rates [s] of the inputs, used when the DBC has no ``GenMsgCycleTime``
_DEFAULT_PERIOD_S: Final = {
    "HRW": 0.020,
    "EBC2": 0.100,
    "CCVS1": 0.100,
    "VDS": 1.000,
    "EEC1": 0.020,
    "ETC2": 0.100,
}
#: time [s] of the first frame of each input: different, so the ECUs do not all send at once
_PHASE_S: Final = {
    "HRW": 0.0010,
    "EEC1": 0.0035,
    "EBC2": 0.0060,
    "CCVS1": 0.0085,
    "ETC2": 0.0135,
    "VDS": 0.0415,
}
#: the wheel positions of HRW (the first four) and EBC2 (all six), as record fields
_POSITIONS: Final = (
    "front_left",
    "front_right",
    "rear_left",
    "rear_right",
    "rear2_left",
    "rear2_right",
)
_FREE_ROLLING: Final = frozenset(_POSITIONS[:4])  # a 4x2 truck: no second rear axle
_CURRENT_GEAR: Final = 12.0
_STEP_EPS: Final = 1e-9  # of a step: a frame at k * h samples step k despite rounding
_RK4_LIMIT: Final = 2.785  # RK4's stability interval on the negative real axis
_ERROR_BACKOFF_S: Final = 0.001
_WARN_INTERVAL_S: Final = 5.0
_NAN: Final = math.nan


# --------------------------------------------------------------------------------------------
# Records
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class TruthRow:
    """Ground truth of one wheel at one instant (what the estimators should find).

    Attributes
    ----------
    t_s : float
        Simulation time [s] of the integration step.
    location : int
        J1939 tire location (SPN 929) of the wheel.
    v_mps : float
        Vehicle speed [m/s] (common to all wheels).
    omega_radps : float
        Wheel speed [rad/s].
    temperature_degc : float
        Tire temperature [degC].
    pressure_kpa : float
        Inflation pressure [kPa] (the model's P, 100 kPa per bar).
    radius_m : float
        Effective rolling radius [m], eqs. (12)-(13).
    crr : float
        Rolling resistance coefficient [-], eq. (5).
    torque_nm : float
        Torque on the wheel [N m] (0 on a wheel that is not driven).
    """

    t_s: float
    location: int
    v_mps: float
    omega_radps: float
    temperature_degc: float
    pressure_kpa: float
    radius_m: float
    crr: float
    torque_nm: float


@dataclass(frozen=True, slots=True)
class SendStats:
    """What :func:`send_to_bus` did: frames sent, send errors counted, whether it was stopped."""

    sent: int = 0
    errors: int = 0
    stopped: bool = False


@dataclass(frozen=True, slots=True)
class SimulationSummary:
    """What :func:`run_simulation` produced.

    Attributes
    ----------
    simulated_s : float
        Simulated time covered [s] (the last frame's time stamp; less than the scenario's
        duration if stopped).
    wall_s : float
        Wall-clock time it took [s].
    frames : int
        Frames produced (each sent and/or written).
    frames_per_pgn : mapping of int to int
        Frames produced per PGN.
    sent : int
        Frames the bus accepted.
    send_errors : int
        Frames the bus refused (``can.CanError``), counted, not raised.
    written : int
        Lines written to the candump log.
    truth_rows : int
        Rows written to the truth CSV.
    stopped : bool
        True if the stop event ended the run early.
    log_path, truth_path : str or None
        The files written.
    """

    simulated_s: float
    wall_s: float
    frames: int
    frames_per_pgn: Mapping[int, int]
    sent: int
    send_errors: int
    written: int
    truth_rows: int
    stopped: bool
    log_path: str | None
    truth_path: str | None

    @property
    def frames_per_s(self) -> float:
        """Frames produced per second of wall-clock time."""
        return self.frames / self.wall_s if self.wall_s > 0 else math.inf


# --------------------------------------------------------------------------------------------
# Background traffic
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class _Ctx:
    """What a background message may depend on: time, speed, torque, ambient."""

    t_s: float
    k: int  # the message's own frame counter
    v_mps: float
    torque_pct: float
    power_kw: float
    ambient_degc: float


@dataclass(frozen=True, slots=True)
class BackgroundMessage:
    """One message of the unrelated traffic: identifier, period [s], first time [s], data."""

    name: str
    arbitration_id: int
    period_s: float
    phase_s: float
    payload: Callable[[_Ctx], bytes]

    @property
    def pgn(self) -> int:
        return pgn_of(self.arbitration_id)


def _u16(raw: float) -> list[int]:
    r = max(0, min(0xFAFF, round(raw)))
    return [r & 0xFF, r >> 8]


def _u8(raw: float) -> int:
    return max(0, min(0xFA, round(raw)))


def _pedal_pct(c: _Ctx) -> float:
    return min(max(c.torque_pct, 0.0), 100.0)


def _eec2(c: _Ctx) -> bytes:
    # SPN 558 low idle switch (bit 1) on when the pedal is released; kickdown, road speed limit
    # passive; SPN 91 pedal 0.4 %/bit; SPN 92 load 1 %/bit; SPN 3357 max torque 0.4 %/bit.
    pedal = _pedal_pct(c)
    status = 0xF0 | (0b01 if pedal < 1.0 else 0b00)
    return bytes([status, _u8(pedal / 0.4), _u8(max(c.torque_pct, 0.0)), 0xFF, 0xFF, 0xFF,
                  250, 0xFF])


def _et1(c: _Ctx) -> bytes:
    # coolant, fuel (1 degC/bit, -40), oil (0.03125 degC/bit, -273), intercooler; a warm engine
    oil = (93.0 + 2.0 * math.sin(2 * math.pi * c.t_s / 600.0) + 273.0) * 32.0
    return bytes([85 + 40, 45 + 40, *_u16(oil), 0xFF, 0xFF, 38 + 40, 0xFF])


def _lfe(c: _Ctx) -> bytes:
    # SPN 183 fuel rate 0.05 L/h, SPN 184 instantaneous economy 1/512 km/L, SPN 185 average
    # economy, SPN 51 throttle 0.4 %/bit; about 0.24 L per kWh plus idle.
    fuel_lph = 1.5 + 0.24 * max(c.power_kw, 0.0)
    economy = min(c.v_mps * 3.6 / fuel_lph, 125.0)
    return bytes([*_u16(fuel_lph / 0.05), *_u16(economy * 512), *_u16(3.1 * 512),
                  _u8(_pedal_pct(c) / 0.4), 0xFF])


def _amb(c: _Ctx) -> bytes:
    # SPN 108 barometric 0.5 kPa/bit; SPN 170 cab, SPN 171 ambient (0.03125 degC/bit, -273);
    # SPN 172 air inlet (1 degC/bit, -40); SPN 79 road surface not available.
    cab = (21.0 + 273.0) * 32
    ambient = (c.ambient_degc + 273.0) * 32
    return bytes([_u8(101.3 / 0.5), *_u16(cab), *_u16(ambient), _u8(c.ambient_degc + 10.0 + 40.0),
                  0xFF, 0xFF])


def _dm1_no_fault(c: _Ctx) -> bytes:
    # J1939-73 with no active fault: lamps off, flash not available, SPN 0 FMI 0 OC 0.
    return bytes([0x00, 0xFF, 0x00, 0x00, 0x00, 0x00, 0xFF, 0xFF])


_TSC1_ID: Final = j1939_id(0, 0x03, 3, 0x00)


def _tsc1(c: _Ctx) -> bytes:
    # No override (SPN 695 = 00), speed conditions 00, lowest override priority (SPN 897 = 11),
    # requested speed and torque not available; counter 0-7 and checksum in byte 8, the
    # checksum folding the bytes, the counter and the identifier to three bits.
    data = [0xF0, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF]
    counter = c.k & 0x07
    total = sum(data) + counter + sum(_TSC1_ID.to_bytes(4, "little"))
    checksum = ((total >> 6) + (total >> 3) + total) & 0x07
    return bytes([*data, checksum << 4 | counter])


def _prop_b_transmission(c: _Ctx) -> bytes:
    return bytes([c.k & 0xFF, 0x3C, 0x00, 0x7D, 0x12, 0xFF, 0xFF, 0xFF])


def _prop_b_cluster(c: _Ctx) -> bytes:
    return bytes([0x01, 0x00, (c.k >> 2) & 0x0F, 0xFF, 0xC0, 0x03, 0xFF, 0xFF])


def _prop_a_body(c: _Ctx) -> bytes:
    return bytes([0xA5, 0x00, 0x10, c.k & 0xFF, 0xFF, 0xFF, 0xFF, 0xFF])


BACKGROUND: Final = (
    BackgroundMessage("EEC2", j1939_id(61443, 0x00, 3), 0.050, 0.0020, _eec2),
    BackgroundMessage("ET1", j1939_id(65262, 0x00, 6), 1.000, 0.2270, _et1),
    BackgroundMessage("LFE", j1939_id(65266, 0x00, 6), 0.100, 0.0310, _lfe),
    BackgroundMessage("AMB", j1939_id(65269, 0x21, 6), 1.000, 0.5130, _amb),
    BackgroundMessage("DM1 engine", j1939_id(65226, 0x00, 6), 1.000, 0.1110, _dm1_no_fault),
    BackgroundMessage("DM1 brakes", j1939_id(65226, 0x0B, 6), 1.000, 0.6170, _dm1_no_fault),
    BackgroundMessage("TSC1 transmission to engine", _TSC1_ID, 0.010, 0.0005, _tsc1),
    BackgroundMessage("PropB transmission", j1939_id(0xFF10, 0x03, 6), 0.100, 0.0725,
                      _prop_b_transmission),
    BackgroundMessage("PropB cluster", j1939_id(0xFFC8, 0x17, 6), 0.200, 0.1515,
                      _prop_b_cluster),
    BackgroundMessage("PropA body to engine", j1939_id(0xEF00, 0x21, 6, 0x00), 0.500, 0.3330,
                      _prop_a_body),
)
"""The unrelated traffic of ``background=True``: J1939 PGNs from other ECUs at usual rates."""

_OWN_PGNS: Final = frozenset(
    {PGN_EBC2, PGN_HRW, PGN_CCVS1, PGN_VDS, PGN_EEC1, PGN_ETC2, PGN_TIRE1, PGN_TIRE2,
     PGN_TIREVS_EST}
)
assert not _OWN_PGNS & {m.pgn for m in BACKGROUND}


# --------------------------------------------------------------------------------------------
# The plant
# --------------------------------------------------------------------------------------------


def max_stable_step_s(params: ModelParams | np.ndarray, v_mps: float) -> float:
    """Largest RK4 step [s] that keeps the wheel mode stable at speed ``v_mps``.

    The wheel mode of eq. (14) has the eigenvalue ``-R^2 F_z mu'(0) / (J max(v, v_floor))``
    with ``mu'(0) = 2 mu0 / lam0`` the slope of eq. (2) at zero slip; RK4 is stable while
    ``h |lambda| < 2.785``.

    Parameters
    ----------
    params : ModelParams or ndarray
        The plant, or its packed vector.
    v_mps : float
        Vehicle speed [m/s]; the bound shrinks with it, down to the slip floor.
    """
    prm = params.to_array() if isinstance(params, ModelParams) else params
    slope = 2.0 * prm[model.I_MU0] / prm[model.I_LAM0]
    radius = prm[model.I_RL]
    speed = max(abs(v_mps), prm[model.I_VFLOOR])
    rate = radius * radius * prm[model.I_FZ] * slope / (prm[model.I_J] * speed)
    return _RK4_LIMIT / rate


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _stage(f, v, dv, omega, db, temp, dc, m, uk, t_amb, t0_temp, p0, prm, b_out, c_out):
    """One RK4 stage of every wheel at ``state + f * slope``: the wheels' omega and
    temperature slopes into ``b_out``, ``c_out``; returns the vehicle acceleration averaged
    over the wheels (the pressure follows the stage's temperature at air fraction ``m``)."""
    nw = omega.shape[0]
    acc = 0.0
    for k in range(nw):
        tk = temp[k] + f * dc[k]
        pk = model.ideal_gas_pressure(tk, t0_temp, p0) * m[k]
        a, b_out[k], c_out[k] = model.derivatives(v + f * dv, omega[k] + f * db[k], tk, pk,
                                                  uk[k], t_amb, prm)
        acc += a
    return acc / nw


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _truck_kernel(prm, state, omega, temp, driven, events, consts, pts, interp, ctrl, j0, n,
                  fb_steps, fb_z, rec):
    """Integrate ``n`` steps from step ``j0``; ``rec[i]`` gets the state at step ``j0 + i``.

    ``state`` = [v, integrator, previous error, speed fed back, torque] and the wheels'
    ``omega`` and ``temp`` are updated in place; ``rec[i]`` = [v, u, omega_k..., T_k...,
    P_k...]. The controller and the RK4 stages are those of ``simulator._plant_kernel``
    with the vehicle acceleration averaged over the wheels, ``n M dv/dt = sum_i (...)``.
    """
    nw = omega.shape[0]
    h = consts[0]
    t_amb = consts[1]
    t0_temp = consts[2]
    p0 = consts[3]
    noise_kind = consts[4]
    noise_level = consts[5]
    fb_measured = consts[6] > 0.5
    kp = ctrl[0]
    ki = ctrl[1]
    kd = ctrl[2]
    ulim = ctrl[3]
    v = state[0]
    integ = state[1]
    prev_err = state[2]
    v_fb = state[3]
    u = state[4]
    p = np.empty(nw)
    uk = np.empty(nw)
    m_mid = np.empty(nw)
    m_end = np.empty(nw)
    b1 = np.empty(nw)
    c1 = np.empty(nw)
    b2 = np.empty(nw)
    c2 = np.empty(nw)
    b3 = np.empty(nw)
    c3 = np.empty(nw)
    b4 = np.empty(nw)
    c4 = np.empty(nw)
    k_fb = 0
    for i in range(n):
        t = (j0 + i) * h
        for k in range(nw):
            p[k] = model.ideal_gas_pressure(temp[k], t0_temp, p0) * _air_fraction(t, events[k],
                                                                                  p0)
        err = _speed_ref(t, pts, interp) - v_fb
        u = kp * err + integ + kd * (err - prev_err) / h
        if u > ulim:
            u = ulim
        elif u < -ulim:
            u = -ulim
        else:
            integ += ki * err * h
        prev_err = err
        rec[i, 0] = v
        rec[i, 1] = u
        for k in range(nw):
            rec[i, 2 + k] = omega[k]
            rec[i, 2 + nw + k] = temp[k]
            rec[i, 2 + 2 * nw + k] = p[k]
            uk[k] = u if driven[k] else 0.0
        if fb_measured:
            # the controller reads CCVS1: a new noisy speed at each of its frames
            if k_fb < fb_steps.shape[0] and fb_steps[k_fb] == i:
                if noise_kind == 0:
                    sv = noise_level * abs(v)
                else:
                    sv = math.sqrt(noise_level * abs(v))
                v_fb = v + sv * fb_z[k_fb]
                k_fb += 1
        else:
            v_fb = v
        tm = t + 0.5 * h
        for k in range(nw):
            m_mid[k] = _air_fraction(tm, events[k], p0)
            m_end[k] = _air_fraction(t + h, events[k], p0)
        dv1 = 0.0
        for k in range(nw):
            a, b1[k], c1[k] = model.derivatives(v, omega[k], temp[k], p[k], uk[k], t_amb, prm)
            dv1 += a
        dv1 /= nw
        dv2 = _stage(0.5 * h, v, dv1, omega, b1, temp, c1, m_mid, uk, t_amb, t0_temp, p0,
                     prm, b2, c2)
        dv3 = _stage(0.5 * h, v, dv2, omega, b2, temp, c2, m_mid, uk, t_amb, t0_temp, p0,
                     prm, b3, c3)
        dv4 = _stage(h, v, dv3, omega, b3, temp, c3, m_end, uk, t_amb, t0_temp, p0, prm,
                     b4, c4)
        v += h / 6.0 * (dv1 + 2.0 * dv2 + 2.0 * dv3 + dv4)
        for k in range(nw):
            omega[k] += h / 6.0 * (b1[k] + 2.0 * b2[k] + 2.0 * b3[k] + b4[k])
            temp[k] += h / 6.0 * (c1[k] + 2.0 * c2[k] + 2.0 * c3[k] + c4[k])
    state[0] = v
    state[1] = integ
    state[2] = prev_err
    state[3] = v_fb
    state[4] = u


def _event_array(per_wheel: Sequence[Sequence[PressureEvent]]) -> np.ndarray:
    """Events as a (wheels, events, 5) array, padded with events that never start."""
    width = max([len(ev) for ev in per_wheel] + [1])
    out = np.empty((len(per_wheel), width, 5))
    out[:] = (1.0, math.inf, math.inf, 0.0, 0.0)
    for k, ev in enumerate(per_wheel):
        for j, e in enumerate(ev):
            out[k, j] = (e.code(), e.start_s, e.end_s, e.fraction, e.rate_kpa_per_min)
    return out


def bus_scenario(scenario: Scenario, *, step_s: float = DEFAULT_STEP_S,
                 duration_s: float | None = None) -> Scenario:
    """``scenario`` with the bus's integration step (and optionally another duration).

    The scenario's ``measurement`` block (the simulator's sampling) does not apply on the bus,
    where the DBC sets the rates; its period is made a multiple of the step so that the
    scenario stays valid.
    """
    period = scenario.measurement.period_s
    ratio = period / step_s
    if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
        period = step_s
    return dataclasses.replace(
        scenario,
        step_s=step_s,
        duration_s=scenario.duration_s if duration_s is None else duration_s,
        measurement=dataclasses.replace(scenario.measurement, period_s=period),
    )


@dataclass(slots=True)
class _Schedule:
    """The next frames of one periodic message."""

    order: int
    period_s: float
    phase_s: float
    n_noise: int
    encode: Callable[[float, list[float], np.ndarray, int, int], tuple[int, bytes]]
    pgn: int
    is_ccvs1: bool = False
    k: int = 0

    def time(self) -> float:
        return self.phase_s + self.k * self.period_s


def _time_order(item: tuple) -> tuple[float, int]:
    return item[0], item[1]


class BusSimulator:
    """A truck whose monitored wheels run the paper's model, seen through its J1939 traffic.

    Parameters
    ----------
    config : ServiceConfig
        The service's configuration: its wheels (location, speed signal, brake radius,
        driven), torque chain and DBC files.
    scenario : Scenario
        Drive, controller, events, noise, plant overrides and integration step (see
        :func:`bus_scenario` for a step suited to long drives).
    seed : int, optional
        Noise seed; default the scenario's ``noise.seed``.
    background : bool
        Send the unrelated traffic of :data:`BACKGROUND` too.
    wheel_events : mapping, optional
        Per-wheel pressure events, by location code or wheel name: a listed wheel gets these
        events *instead of* the scenario's, the others keep the scenario's. For example
        ``{0x10: [PressureEvent("drop", 20.0, 25.0, 0.2)], 0x11: []}`` deflates the rear left
        tire only.
    codec : Codec, optional
        Encoder to use; default built from the config's DBC files.
    gear_ratio : float, optional
        Transmission gear ratio sent in ETC2; default ``config.torque.gear_ratio`` or 1.
    current_gear : float
        Gear sent in ETC2.
    truth_period_s : float
        Period of the ground-truth rows [s], rounded to whole steps.
    scenario_dir : path, optional
        Folder of the scenario file, for a drive cycle given as a relative ``file``.

    Raises
    ------
    ValueError
        For a wheel speed signal two wheels share, no driven wheel, or an unknown wheel in
        ``wheel_events``.
    ConfigError
        If ``scenario.step_s`` is above :func:`max_stable_step_s` at the drive's lowest speed.
    """

    def __init__(
        self,
        config: ServiceConfig,
        scenario: Scenario,
        *,
        seed: int | None = None,
        background: bool = True,
        wheel_events: Mapping[int | str, Sequence[PressureEvent]] | None = None,
        codec: Codec | None = None,
        gear_ratio: float | None = None,
        current_gear: float = _CURRENT_GEAR,
        truth_period_s: float = TRUTH_PERIOD_S,
        scenario_dir: str | os.PathLike[str] | None = None,
    ) -> None:
        self.config = config
        self.scenario = scenario
        self.seed = scenario.noise.seed if seed is None else seed
        self.background = background
        self.codec = codec or Codec.from_files(
            [config.resolve(p) for p in config.dbc.inputs],
            [config.resolve(p) for p in config.dbc.outputs],
        )
        self.params = scenario.plant_params()
        self._prm = self.params.to_array()
        self.wheels = config.wheels
        self.locations = tuple(w.location for w in config.wheels)
        self.gear_ratio = float(gear_ratio or config.torque.gear_ratio or 1.0)
        if not self.gear_ratio > 0:
            raise ValueError("gear_ratio must be > 0")
        self.current_gear = float(current_gear)
        self._k_torque = config.torque.pct_to_wheel_nm_per_ratio
        self._axle_ratio = config.torque.axle_ratio
        self.step_s = scenario.step_s
        self._n_steps = round(scenario.duration_s / self.step_s)
        self._truth_every = max(1, round(truth_period_s / self.step_s))
        self._chunk = max(self._truth_every, round(CHUNK_S / self.step_s))
        self._chunk -= self._chunk % self._truth_every

        # wheel positions: monitored wheel (index) or free rolling (-1) or absent (None)
        self._position_wheel: dict[str, int | None] = {
            pos: (-1 if pos in _FREE_ROLLING else None) for pos in _POSITIONS
        }
        claimed: dict[str, str] = {}
        for k, w in enumerate(config.wheels):
            pos = w.speed_signal.split(".", 1)[1].removesuffix("_mps")
            if pos in claimed:
                raise ValueError(f"wheels {claimed[pos]} and {w.name} both are the {pos} wheel")
            claimed[pos] = w.name
            self._position_wheel[pos] = k
        self._driven = np.array([w.driven for w in config.wheels], dtype=np.bool_)
        if not self._driven.any():
            raise ValueError("wheels: at least one wheel must be driven")

        by_key: dict[int | str, int] = {}
        for k, w in enumerate(config.wheels):
            by_key[w.location] = k
            by_key[w.name] = k
        per_wheel: list[Sequence[PressureEvent]] = [scenario.pressure_events] * len(config.wheels)
        for key, events in (wheel_events or {}).items():
            if key not in by_key:
                known = ", ".join(f"{w.location:#04x} ({w.name})" for w in config.wheels)
                raise ValueError(f"wheel_events: no wheel {key!r} (known: {known})")
            per_wheel[by_key[key]] = tuple(events)
        self.wheel_events = tuple(tuple(ev) for ev in per_wheel)
        self._events = _event_array(self.wheel_events)

        base = Path(scenario_dir) if scenario_dir is not None else None
        self._pts = np.ascontiguousarray(scenario.speed_points(base), dtype=float)
        self._interp = scenario.speed.kind == "table"
        c = scenario.controller
        self._ctrl = np.array([c.kp_nm_per_mps, c.ki_nm_per_m, c.kd_nms2_per_m, c.torque_limit_nm])
        nz = scenario.noise
        self._noise_kind = 0 if nz.model == "relative_std" else 1
        self._noise_level = nz.level
        self._torque_level = nz.torque_level
        ini = scenario.initial
        self._consts = np.array([self.step_s, scenario.ambient_temperature_degc,
                                 ini.temperature_degc, ini.pressure_bar, self._noise_kind,
                                 nz.level, 1.0 if c.feedback == "measured" else 0.0])

        # Beyond the bound RK4 does not blow up: the saturating adhesion (2) catches it on a
        # spurious slip, so the wheel speed is silently wrong. Refuse it here.
        v_min = min(float(np.min(np.abs(self._pts[:, 1]))), abs(ini.v_mps))
        h_max = max_stable_step_s(self._prm, v_min)
        if self.step_s > h_max:
            raise ConfigError(
                f"scenario {scenario.name}: step_s: {self.step_s:.3g} s is above the RK4 "
                f"stability bound of the wheel's slip dynamics, {h_max:.3g} s at the drive's "
                f"lowest speed {v_min:.3g} m/s; use a smaller step_s"
            )

        self._periods = {}
        cycle = self.codec.input_cycle_time_s
        for name, pgn in (("HRW", PGN_HRW), ("EBC2", PGN_EBC2), ("CCVS1", PGN_CCVS1),
                          ("VDS", PGN_VDS), ("EEC1", PGN_EEC1), ("ETC2", PGN_ETC2)):
            self._periods[name] = cycle.get(pgn, _DEFAULT_PERIOD_S[name])

    # ------------------------------------------------------------------ public API
    @property
    def duration_s(self) -> float:
        return self._n_steps * self.step_s

    def periods_s(self) -> Mapping[str, float]:
        """Period [s] of each input message."""
        return types.MappingProxyType(dict(self._periods))

    def frames(self, on_truth: Callable[[TruthRow], object] | None = None) -> Iterator[Frame]:
        """The traffic of the whole drive, in time order, computed as it is consumed.

        Parameters
        ----------
        on_truth : callable, optional
            Called with each :class:`TruthRow` (every ``truth_period_s``, each wheel) before
            the frames of the same or later time are yielded.

        Yields
        ------
        tuple of (float, int, bytes)
            ``(t_s, arbitration_id, data)``: time stamp [s] from the start of the drive, the
            29-bit identifier, 8 data bytes. Each call starts the drive afresh (same seed,
            same traffic).
        """
        for item in self._run(encode=True):
            if type(item) is tuple:
                yield item
            elif on_truth is not None:
                on_truth(item)

    def truth_rows(self) -> Iterator[TruthRow]:
        """The ground truth of the whole drive, without encoding any frame (same plant)."""
        for item in self._run(encode=False):
            if type(item) is TruthRow:
                yield item

    def write_truth_csv(self, path_or_file: str | os.PathLike[str] | IO[str]) -> int:
        """Write :meth:`truth_rows` as CSV (:data:`TRUTH_COLUMNS`); returns the row count."""
        return write_truth_csv(self.truth_rows(), path_or_file)

    # ------------------------------------------------------------------ the run
    def _schedules(self) -> list[_Schedule]:
        inputs = [
            ("HRW", 4, self._encode_hrw, PGN_HRW),
            ("EEC1", 1, self._encode_eec1, PGN_EEC1),
            ("EBC2", 6, self._encode_ebc2, PGN_EBC2),
            ("CCVS1", 1, self._encode_ccvs1, PGN_CCVS1),
            ("ETC2", 0, self._encode_etc2, PGN_ETC2),
            ("VDS", 1, self._encode_vds, PGN_VDS),
        ]
        out = [
            _Schedule(order, self._periods[name], _PHASE_S[name], n_noise, enc, pgn,
                      is_ccvs1=name == "CCVS1")
            for order, (name, n_noise, enc, pgn) in enumerate(inputs)
        ]
        if self.background:
            for m in BACKGROUND:
                out.append(_Schedule(len(out), m.period_s, m.phase_s, 0,
                                     self._background_encoder(m), m.pgn))
        return out

    def _run(self, encode: bool) -> Iterator[Frame | TruthRow]:
        h = self.step_s
        nw = len(self.wheels)
        ini = self.scenario.initial
        omega = np.full(nw, ini.omega_radps)
        temp = np.full(nw, ini.temperature_degc)
        # bumpless start: the integrator holds the torque of the initial steady state, shared
        # by the driven wheels
        _, u_ss, _ = model.steady_state(ini.v_mps, ini.temperature_degc, ini.pressure_bar,
                                        self._prm)
        u_ss *= nw / int(self._driven.sum())
        ref0 = _speed_ref(0.0, self._pts, self._interp)
        state = np.array([ini.v_mps, u_ss, ref0 - ini.v_mps, ini.v_mps, u_ss])
        rng = np.random.Generator(np.random.PCG64(self.seed))
        schedules = self._schedules()
        rec = np.empty((self._chunk, 2 + 3 * nw))
        prm = self._prm
        inv_h = 1.0 / h
        for j0 in range(0, self._n_steps, self._chunk):
            n = min(self._chunk, self._n_steps - j0)
            j_end = j0 + n
            # the frames whose sampling step falls in this chunk, and their noise
            due: list[tuple[float, int, int, _Schedule, int]] = []
            for s in schedules:
                while True:
                    t = s.time()
                    j = math.floor(t * inv_h + _STEP_EPS)
                    if j >= j_end:
                        break
                    due.append((t, s.order, j - j0, s, s.k))
                    s.k += 1
            due.sort(key=_time_order)
            z = rng.standard_normal(sum(d[3].n_noise for d in due))
            fb_steps = []
            fb_z = []
            offset = 0
            for _, _, i, s, _ in due:
                if s.is_ccvs1:
                    fb_steps.append(i)
                    fb_z.append(z[offset])
                offset += s.n_noise
            _truck_kernel(prm, state, omega, temp, self._driven, self._events, self._consts,
                          self._pts, self._interp, self._ctrl, j0, n,
                          np.array(fb_steps, dtype=np.int64), np.array(fb_z, dtype=float), rec)
            if not (math.isfinite(state[0]) and np.isfinite(omega).all()
                    and np.isfinite(temp).all()):
                raise ConfigError(
                    f"scenario {self.scenario.name}: step_s: the integration diverged before "
                    f"t = {j_end * h:.3f} s; use a smaller step_s"
                )
            # truth rows first at equal times; frames in time order
            items: list[tuple[float, int, int, _Schedule | None, int, int]] = []
            for i in range((-j0) % self._truth_every, n, self._truth_every):
                items.append(((j0 + i) * h, -1, i, None, 0, 0))
            offset = 0
            for t, order, i, s, k in due:
                items.append((t, order, i, s, k, offset))
                offset += s.n_noise
            items.sort(key=_time_order)
            for t, _, i, s, k, off in items:
                row = rec[i].tolist()
                if s is None:
                    yield from self._truth(t, row)
                elif encode:
                    arbitration_id, data = s.encode(t, row, z, off, k)
                    yield (t, arbitration_id, data)

    def _truth(self, t: float, row: list[float]) -> Iterator[TruthRow]:
        nw = len(self.wheels)
        v, u = row[0], row[1]
        for k, w in enumerate(self.wheels):
            p = row[2 + 2 * nw + k]
            temp = row[2 + nw + k]
            yield TruthRow(
                t, w.location, v, row[2 + k], temp, p * 100.0,
                float(model.effective_radius(p, v, self._prm)),
                float(model.crr(temp, p, v, self._prm)),
                u if w.driven else 0.0,
            )

    # ------------------------------------------------------------------ encoders
    def _sigma(self, x: float) -> float:
        if self._noise_kind == 0:
            return self._noise_level * abs(x)
        return math.sqrt(self._noise_level * abs(x))

    def _wheel_speeds(self, row: list[float], z: np.ndarray, off: int, positions: Sequence[str]
                      ) -> dict[str, float]:
        """The brake ECU's wheel speeds [m/s]: (omega + noise) times its rolling radius."""
        v = row[0]
        out: dict[str, float] = {}
        free_omega = _NAN
        for n, pos in enumerate(positions):
            k = self._position_wheel[pos]
            if k is None:
                continue  # not on this truck: not available
            if k >= 0:
                w = row[2 + k]
                radius = self.wheels[k].brake_radius_m
            else:
                if free_omega != free_omega:
                    p_nom = self._prm[model.I_PNOM]
                    free_omega = v / float(model.effective_radius(p_nom, v, self._prm))
                w = free_omega
                radius = self._prm[model.I_RL]
            out[pos + "_mps"] = (w + self._sigma(w) * z[off + n]) * radius
        return out

    def _encode_hrw(self, t: float, row: list[float], z: np.ndarray, off: int, k: int
                    ) -> tuple[int, bytes]:
        return self.codec.encode_input("HRW", self._wheel_speeds(row, z, off, _POSITIONS[:4]))

    def _encode_ebc2(self, t: float, row: list[float], z: np.ndarray, off: int, k: int
                     ) -> tuple[int, bytes]:
        speeds = self._wheel_speeds(row, z, off, _POSITIONS)
        front = 0.5 * (speeds.get("front_left_mps", _NAN) + speeds.get("front_right_mps", _NAN))
        return self.codec.encode_input("EBC2", {"front_axle_mps": front, **speeds})

    def _encode_ccvs1(self, t: float, row: list[float], z: np.ndarray, off: int, k: int
                      ) -> tuple[int, bytes]:
        v = row[0]
        return self.codec.encode_input("CCVS1", {"vehicle_speed_mps": v + self._sigma(v) * z[off]})

    def _encode_vds(self, t: float, row: list[float], z: np.ndarray, off: int, k: int
                    ) -> tuple[int, bytes]:
        v = row[0]
        return self.codec.encode_input(
            "VDS", {"gnss_speed_mps": v + self._sigma(v) * z[off], "pitch_rad": 0.0})

    def _torque_pct(self, u: float) -> float:
        return u / (self._k_torque * self.gear_ratio)

    def _engine_speed(self, row: list[float]) -> float:
        omegas = [row[2 + k] for k in range(len(self.wheels)) if self._driven[k]]
        return sum(omegas) / len(omegas) * self._axle_ratio * self.gear_ratio

    def _encode_eec1(self, t: float, row: list[float], z: np.ndarray, off: int, k: int
                     ) -> tuple[int, bytes]:
        u = row[1]
        u_meas = u + self._torque_level * abs(u) * z[off]
        return self.codec.encode_input("EEC1", {"engine_torque_pct": self._torque_pct(u_meas),
                                                "engine_speed_radps": self._engine_speed(row)})

    def _encode_etc2(self, t: float, row: list[float], z: np.ndarray, off: int, k: int
                     ) -> tuple[int, bytes]:
        return self.codec.encode_input("ETC2", {"gear_ratio": self.gear_ratio,
                                                "current_gear": self.current_gear})

    def _background_encoder(self, m: BackgroundMessage
                            ) -> Callable[[float, list[float], np.ndarray, int, int],
                                          tuple[int, bytes]]:
        ambient = self.scenario.ambient_temperature_degc
        n_driven_truck = self.config.torque.driven_wheels

        def encode(t: float, row: list[float], z: np.ndarray, off: int, k: int
                   ) -> tuple[int, bytes]:
            u = row[1]
            power_kw = u * self._engine_speed(row) / (self._axle_ratio * self.gear_ratio) \
                * n_driven_truck / 1000.0
            ctx = _Ctx(t, k, row[0], self._torque_pct(u), power_kw, ambient)
            return m.arbitration_id, m.payload(ctx)

        return encode


# --------------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------------


class TruthCsvWriter(TextSink):
    """Writes :class:`TruthRow` records as CSV with the header :data:`TRUTH_COLUMNS`."""

    def __init__(self, path_or_file: str | os.PathLike[str] | IO[str]) -> None:
        super().__init__(path_or_file)
        self.file.write(",".join(TRUTH_COLUMNS) + "\n")
        self.count = 0

    def write(self, r: TruthRow) -> None:
        self.file.write(
            f"{r.t_s:.6f},{r.location},{r.v_mps:.9g},{r.omega_radps:.9g},"
            f"{r.temperature_degc:.9g},{r.pressure_kpa:.9g},{r.radius_m:.9g},{r.crr:.9g},"
            f"{r.torque_nm:.9g}\n"
        )
        self.count += 1

    def __enter__(self) -> TruthCsvWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_truth_csv(rows: Iterable[TruthRow], path_or_file: str | os.PathLike[str] | IO[str]
                    ) -> int:
    """Write truth rows as CSV (:data:`TRUTH_COLUMNS`); returns the row count."""
    with TruthCsvWriter(path_or_file) as out:
        for r in rows:
            out.write(r)
        return out.count


# --------------------------------------------------------------------------------------------
# The bus
# --------------------------------------------------------------------------------------------


class _Pacer:
    """Holds frames back until their time on the wall clock, sleeping on the stop event."""

    def __init__(self, stop_event: threading.Event, clock: Callable[[], float]) -> None:
        self._stop = stop_event
        self._clock = clock
        self._origin: tuple[float, float] | None = None  # (t_s, wall clock) of the first frame

    def wait_until(self, t_s: float) -> bool:
        """Return False if stopped before ``t_s`` came."""
        now = self._clock()
        if self._origin is None:
            self._origin = (t_s, now)
        delay = (t_s - self._origin[0]) - (now - self._origin[1])
        if delay > 0.0:
            return not self._stop.wait(delay)
        return not self._stop.is_set()


class _Sender:
    """Sends frames, counting ``can.CanError`` and logging it at most every few seconds."""

    def __init__(self, bus: can.BusABC, stop_event: threading.Event,
                 clock: Callable[[], float], send_timeout_s: float) -> None:
        self._bus = bus
        self._stop = stop_event
        self._clock = clock
        self._timeout = send_timeout_s
        self.sent = 0
        self.errors = 0
        self._suppressed = 0
        self._next_warning = -math.inf

    def send(self, t_s: float, arbitration_id: int, data: bytes) -> None:
        msg = can.Message(timestamp=t_s, arbitration_id=arbitration_id, is_extended_id=True,
                          data=data)
        try:
            self._bus.send(msg, timeout=self._timeout)
        except can.CanError as exc:
            self.errors += 1
            now = self._clock()
            if now >= self._next_warning:
                more = f" ({self._suppressed} more since the last warning)" \
                    if self._suppressed else ""
                log.warning("send of %08X at t = %.3f s failed: %s%s", arbitration_id, t_s,
                            exc, more)
                self._suppressed = 0
                self._next_warning = now + _WARN_INTERVAL_S
            else:
                self._suppressed += 1
            # a full queue or a bus without listeners: give it a moment rather than spin
            self._stop.wait(_ERROR_BACKOFF_S)
        else:
            self.sent += 1


def send_to_bus(frames: Iterable[Frame], bus: can.BusABC, realtime: bool = False,
                stop_event: threading.Event | None = None, *,
                clock: Callable[[], float] = time.monotonic,
                send_timeout_s: float = 0.1) -> SendStats:
    """Send frames on a python-can bus, as fast as possible or at their own pace.

    Parameters
    ----------
    frames : iterable of (t_s, arbitration_id, data)
        For example :meth:`BusSimulator.frames`.
    bus : can.BusABC
        An open bus; it is not shut down here.
    realtime : bool
        Send each frame when its ``t_s`` has come, counted from the first frame, by waiting on
        ``stop_event`` (never busy-waiting); otherwise as fast as the bus takes them.
    stop_event : threading.Event, optional
        Set it (from a signal handler, another thread) to stop early.
    clock : callable
        Monotonic clock [s] (tests pass their own).
    send_timeout_s : float
        Timeout of each ``bus.send``.

    Returns
    -------
    SendStats
        Frames sent, ``can.CanError`` counted (never raised), whether stopped.
    """
    stop = stop_event if stop_event is not None else threading.Event()
    pacer = _Pacer(stop, clock) if realtime else None
    sender = _Sender(bus, stop, clock, send_timeout_s)
    stopped = False
    for t_s, arbitration_id, data in frames:
        if pacer is not None:
            if not pacer.wait_until(t_s):
                stopped = True
                break
        elif stop.is_set():
            stopped = True
            break
        sender.send(t_s, arbitration_id, data)
    return SendStats(sender.sent, sender.errors, stopped)


def run_simulation(
    config: ServiceConfig,
    scenario: Scenario,
    *,
    bus: can.BusABC | None = None,
    log_path: str | os.PathLike[str] | None = None,
    truth_path: str | os.PathLike[str] | None = None,
    realtime: bool = False,
    stop_event: threading.Event | None = None,
    progress: Callable[[float, float], object] | None = None,
    seed: int | None = None,
    background: bool = True,
    wheel_events: Mapping[int | str, Sequence[PressureEvent]] | None = None,
    channel: str = "can0",
    epoch_s: float = DEFAULT_EPOCH_S,
    scenario_dir: str | os.PathLike[str] | None = None,
    clock: Callable[[], float] = time.monotonic,
) -> SimulationSummary:
    """Simulate the truck of ``config`` driving ``scenario``: to a bus, a log, a truth CSV.

    One pass of :meth:`BusSimulator.frames`: each frame is sent on ``bus`` (if given) and
    written to the candump log (if given); the ground truth goes to ``truth_path``.

    Parameters
    ----------
    config, scenario
        As :class:`BusSimulator`.
    bus : can.BusABC, optional
        Where to send; not shut down here.
    log_path : path, optional
        candump ``-L`` log to write (channel ``channel``, time stamps ``epoch_s + t``).
    truth_path : path, optional
        Ground-truth CSV to write (:data:`TRUTH_COLUMNS`, every 100 ms per wheel).
    realtime : bool
        Pace the frames at their own time stamps (sleeping on ``stop_event``).
    stop_event : threading.Event, optional
        Set to stop early; files written so far are closed properly.
    progress : callable, optional
        Called as ``progress(t_s, duration_s)`` about every simulated second.
    seed, background, wheel_events, scenario_dir
        As :class:`BusSimulator`.

    Returns
    -------
    SimulationSummary
    """
    stop = stop_event if stop_event is not None else threading.Event()
    sim = BusSimulator(config, scenario, seed=seed, background=background,
                       wheel_events=wheel_events, scenario_dir=scenario_dir)
    start = clock()
    per_pgn: dict[int, int] = {}
    frames = 0
    last_t = 0.0
    stopped = False
    sender = _Sender(bus, stop, clock, 0.1) if bus is not None else None
    pacer = _Pacer(stop, clock) if realtime else None
    next_progress = 0.0
    duration = sim.duration_s
    with contextlib.ExitStack() as files:
        log_out = truth_out = None
        if log_path is not None:
            log_out = files.enter_context(CandumpWriter(log_path, channel, epoch_s=epoch_s))
        if truth_path is not None:
            truth_out = files.enter_context(TruthCsvWriter(truth_path))
        for t_s, arbitration_id, data in sim.frames(
                on_truth=truth_out.write if truth_out is not None else None):
            if pacer is not None:
                if not pacer.wait_until(t_s):
                    stopped = True
                    break
            elif stop.is_set():
                stopped = True
                break
            if sender is not None:
                sender.send(t_s, arbitration_id, data)
            if log_out is not None:
                log_out.write(t_s, arbitration_id, data)
            pgn = pgn_of(arbitration_id)
            per_pgn[pgn] = per_pgn.get(pgn, 0) + 1
            frames += 1
            last_t = t_s
            if progress is not None and t_s >= next_progress:
                progress(t_s, duration)
                next_progress += 1.0
    if progress is not None and not stopped:
        progress(duration, duration)
    return SimulationSummary(
        simulated_s=last_t,
        wall_s=clock() - start,
        frames=frames,
        frames_per_pgn=types.MappingProxyType(dict(sorted(per_pgn.items()))),
        sent=sender.sent if sender is not None else 0,
        send_errors=sender.errors if sender is not None else 0,
        written=log_out.count if log_out is not None else 0,
        truth_rows=truth_out.count if truth_out is not None else 0,
        stopped=stopped,
        log_path=os.fspath(log_path) if log_path is not None else None,
        truth_path=os.fspath(truth_path) if truth_path is not None else None,
    )
