"""The plant: the paper's truck, eq. (14), integrated by a fixed-step fourth-order Runge-Kutta
with the speed controller of section IV, compiled with numba: :func:`quarter_car_kernel` for the
paper's quarter car (:func:`tirevs.sim.simulator.simulate`), :func:`truck_kernel` for ``n``
wheels sharing one vehicle speed (:class:`tirevs.sim.traffic.BusSimulator`).

The two kernels are kept apart for now: with numba's fastmath, one loop over ``n`` wheels
does not give the quarter car's last bits (see docs/architecture.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Final, NamedTuple

import numpy as np
from numba import njit

from tirevs import model
from tirevs.model import FASTMATH, ModelParams
from tirevs.sim.scenario import Controller, NoiseModel, PressureEvent

_RK4_LIMIT: Final = 2.785  # RK4's stability interval on the negative real axis


class Gains(NamedTuple):
    """The speed controller of section IV: PID gains and the torque limit of its anti-windup."""

    kp_nm_per_mps: float
    ki_nm_per_m: float
    kd_nms2_per_m: float
    torque_limit_nm: float

    @classmethod
    def of(cls, c: Controller) -> Gains:
        return cls(c.kp_nm_per_mps, c.ki_nm_per_m, c.kd_nms2_per_m, c.torque_limit_nm)


class Start(NamedTuple):
    """The quarter car at t = 0 (the reference of the ideal-gas law (6) too)."""

    v_mps: float
    omega_radps: float
    temperature_degc: float
    pressure_bar: float


class Sampling(NamedTuple):
    """How :func:`quarter_car_kernel` samples: every how many steps, the noise (a NoiseModel
    code, its level, the torque's relative level), the quantisation steps (0: none), and
    whether the controller reads the sampled speed instead of the true one."""

    every: int
    noise_model: int
    noise_level: float
    torque_level: float
    quantise_v_mps: float
    quantise_omega_radps: float
    quantise_torque_nm: float
    measured_feedback: bool


class Truck(NamedTuple):
    """What :func:`truck_kernel` holds constant over a drive."""

    step_s: float
    ambient_degc: float
    t0_degc: float  # temperature and pressure at t = 0: the reference of the ideal-gas law (6)
    p0_bar: float
    noise_model: int  # a NoiseModel code
    noise_level: float
    measured_feedback: bool  # the controller reads CCVS1's noisy speed, else the true one
    driven: np.ndarray  # per wheel: gets the controller's torque, else none


class PlantRecord(NamedTuple):
    """The plant at a chunk's steps: one row per step, one column per wheel."""

    v_mps: np.ndarray
    torque_nm: np.ndarray  # the controller's (a driven wheel's) torque
    omega_radps: np.ndarray
    temperature_degc: np.ndarray
    pressure_bar: np.ndarray

    @classmethod
    def empty(cls, rows: int, wheels: int) -> PlantRecord:
        return cls(np.empty(rows), np.empty(rows), np.empty((rows, wheels)),
                   np.empty((rows, wheels)), np.empty((rows, wheels)))


class ControllerState(NamedTuple):
    """The vehicle and its speed controller between two chunks of :func:`truck_kernel`."""

    v_mps: float
    integral_nm: float
    error_mps: float  # the previous speed error (the derivative term's)
    v_feedback_mps: float  # the speed the controller reads
    torque_nm: float


def event_rows(events: Sequence[PressureEvent]) -> np.ndarray:
    """Events as kernel rows ``[kind code, start_s, end_s, fraction, rate_kpa_per_min]``."""
    return np.array([[e.code(), e.start_s, e.end_s, e.fraction, e.rate_kpa_per_min]
                     for e in events], dtype=float).reshape(-1, 5)


def event_array(per_wheel: Sequence[Sequence[PressureEvent]]) -> np.ndarray:
    """Events as a (wheels, events, 5) array, padded with events that never start."""
    width = max([len(ev) for ev in per_wheel] + [1])
    out = np.empty((len(per_wheel), width, 5))
    out[:] = (1.0, math.inf, math.inf, 0.0, 0.0)
    for k, ev in enumerate(per_wheel):
        for j, e in enumerate(ev):
            out[k, j] = (e.code(), e.start_s, e.end_s, e.fraction, e.rate_kpa_per_min)
    return out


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
def air_fraction(t: float, events: np.ndarray, p0: float) -> float:
    """Fraction of the initial air mass in the tire at time ``t`` [s]: ``events`` rows
    ``[kind code, start_s, end_s, fraction, rate_kpa_per_min]`` (:func:`event_array`)."""
    m = 1.0
    for k in range(events.shape[0]):
        kind = events[k, 0]
        start = events[k, 1]
        end = events[k, 2]
        if t < start:
            continue
        if kind == 0.0:
            if t < end:
                m *= 1.0 - events[k, 3]
        elif kind == 1.0:
            m *= 1.0 - events[k, 3]
        else:
            rate_bar_s = events[k, 4] / 100.0 / 60.0
            dur = (t if t < end else end) - start
            m -= rate_bar_s * dur / p0
    return m if m > 0.0 else 0.0


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def speed_ref(t: float, pts: np.ndarray, interp: bool) -> float:
    """The reference speed [m/s] at ``t`` [s]: rows ``[t_s, v_mps]``, held or interpolated."""
    n = pts.shape[0]
    if t <= pts[0, 0] or n == 1:
        return pts[0, 1]
    if t >= pts[n - 1, 0]:
        return pts[n - 1, 1]
    # binary search for the segment
    lo = 0
    hi = n - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if pts[mid, 0] <= t:
            lo = mid
        else:
            hi = mid
    if not interp:
        return pts[lo, 1]
    t0 = pts[lo, 0]
    t1 = pts[hi, 0]
    return pts[lo, 1] + (pts[hi, 1] - pts[lo, 1]) * (t - t0) / (t1 - t0)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def noise_sigma(x: float, noise_model: int, level: float) -> float:
    """Standard deviation of the noise on a measured ``x`` (a NoiseModel code)."""
    if noise_model == NoiseModel.RELATIVE_STD:
        return level * abs(x)
    return math.sqrt(level * abs(x))


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def quantised(x: float, step: float) -> float:
    """``x`` rounded to a multiple of ``step`` (none if ``step`` is 0)."""
    if step > 0.0:
        return step * math.floor(x / step + 0.5)
    return x


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def speed_control(error: float, prev_error: float, integral: float, g: Gains, h: float):
    """The PID of section IV at step ``h`` [s]: returns ``(torque, integral)``; the integral
    holds while the torque is at its limit (anti-windup)."""
    u = g.kp_nm_per_mps * error + integral + g.kd_nms2_per_m * (error - prev_error) / h
    if u > g.torque_limit_nm:
        u = g.torque_limit_nm
    elif u < -g.torque_limit_nm:
        u = -g.torque_limit_nm
    else:
        integral += g.ki_nm_per_m * error * h
    return u, integral


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def quarter_car_kernel(prm, x0, t_amb, h, n_steps, pts, interp, events, gains, sampling, noise,
                       out):
    """Integrate the plant from ``x0`` (a :class:`Start`) for ``n_steps`` steps ``h`` [s];
    write truth and measurements every ``sampling.every`` steps into ``out``'s arrays (the
    columns of :class:`~tirevs.sim.simulator.SimResult`), the noise of sample ``j`` the
    standard normal draws ``noise[:, j]`` (v, omega, torque)."""
    every = sampling.every
    noise_kind = sampling.noise_model
    noise_level = sampling.noise_level
    torque_level = sampling.torque_level
    fb_measured = sampling.measured_feedback
    noise_v = noise[0]
    noise_w = noise[1]
    noise_u = noise[2]
    v = x0.v_mps
    w = x0.omega_radps
    temp = x0.temperature_degc
    p0 = x0.pressure_bar
    t0_temp = x0.temperature_degc
    # bumpless start: the integrator holds the torque of the initial steady state
    _, u_ss, _ = model.steady_state(v, temp, p0, prm)
    integ = u_ss
    v_fb = v
    prev_err = speed_ref(0.0, pts, interp) - v
    k_out = 0
    u = u_ss
    for i in range(n_steps + 1):
        t = i * h
        m = air_fraction(t, events, p0)
        p = model.ideal_gas_pressure(temp, t0_temp, p0) * m
        # controller at the plant rate
        err = speed_ref(t, pts, interp) - v_fb
        u, integ = speed_control(err, prev_err, integ, gains, h)
        prev_err = err
        if i % every == 0:
            j = k_out
            radius = model.effective_radius(p, v, prm)
            out.t[j] = t
            out.v[j] = v
            out.omega[j] = w
            out.temperature[j] = temp
            out.pressure[j] = p
            out.radius[j] = radius
            out.crr[j] = model.crr(temp, p, v, prm)
            out.torque[j] = u
            vm = quantised(v + noise_sigma(v, noise_kind, noise_level) * noise_v[j],
                           sampling.quantise_v_mps)
            wm = quantised(w + noise_sigma(w, noise_kind, noise_level) * noise_w[j],
                           sampling.quantise_omega_radps)
            um = quantised(u + torque_level * abs(u) * noise_u[j], sampling.quantise_torque_nm)
            out.v_meas[j] = vm
            out.omega_meas[j] = wm
            out.torque_meas[j] = um
            k_out += 1
            if fb_measured:
                v_fb = vm
        if not fb_measured:
            v_fb = v
        if i == n_steps:
            break
        # RK4 on (v, omega, T); pressure follows T through (6) at the event's air fraction
        tm = t + 0.5 * h
        m_mid = air_fraction(tm, events, p0)
        m_end = air_fraction(t + h, events, p0)
        a1, b1, c1 = model.derivatives(v, w, temp, p, u, t_amb, prm)
        p2 = model.ideal_gas_pressure(temp + 0.5 * h * c1, t0_temp, p0) * m_mid
        a2, b2, c2 = model.derivatives(v + 0.5 * h * a1, w + 0.5 * h * b1, temp + 0.5 * h * c1,
                                       p2, u, t_amb, prm)
        p3 = model.ideal_gas_pressure(temp + 0.5 * h * c2, t0_temp, p0) * m_mid
        a3, b3, c3 = model.derivatives(v + 0.5 * h * a2, w + 0.5 * h * b2, temp + 0.5 * h * c2,
                                       p3, u, t_amb, prm)
        p4 = model.ideal_gas_pressure(temp + h * c3, t0_temp, p0) * m_end
        a4, b4, c4 = model.derivatives(v + h * a3, w + h * b3, temp + h * c3, p4, u, t_amb, prm)
        v += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        w += h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        temp += h / 6.0 * (c1 + 2.0 * c2 + 2.0 * c3 + c4)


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
def truck_kernel(prm, truck, state, omega, temp, events, pts, interp, gains, j0, n, fb_steps,
                 fb_z, rec):
    """Integrate ``n`` steps from step ``j0``; ``rec[i]`` gets the state at step ``j0 + i``.

    ``truck`` is a :class:`Truck`, ``state`` the :class:`ControllerState` at step ``j0``
    (the state after the steps is returned); the wheels' ``omega`` and ``temp`` are updated
    in place; row ``i`` of ``rec`` (a :class:`PlantRecord`) gets step ``j0 + i``. The
    controller and the RK4 stages are those of :func:`quarter_car_kernel` with the vehicle
    acceleration averaged over the wheels, ``n M dv/dt = sum_i (...)``. With measured
    feedback, the controller reads ``v + sigma(v) * fb_z[m]`` from chunk step ``fb_steps[m]``
    on (CCVS1's frames).
    """
    nw = omega.shape[0]
    h = truck.step_s
    t_amb = truck.ambient_degc
    t0_temp = truck.t0_degc
    p0 = truck.p0_bar
    v = state.v_mps
    integ = state.integral_nm
    prev_err = state.error_mps
    v_fb = state.v_feedback_mps
    u = state.torque_nm
    p = np.empty(nw)
    uk = np.empty(nw)
    m_mid = np.empty(nw)
    m_end = np.empty(nw)
    # the four RK4 stages' slopes of each wheel's omega (b) and temperature (c)
    b = np.empty((4, nw))
    c = np.empty((4, nw))
    b1, b2, b3, b4 = b[0], b[1], b[2], b[3]
    c1, c2, c3, c4 = c[0], c[1], c[2], c[3]
    k_fb = 0
    for i in range(n):
        t = (j0 + i) * h
        for k in range(nw):
            p[k] = model.ideal_gas_pressure(temp[k], t0_temp, p0) * air_fraction(t, events[k],
                                                                                  p0)
        err = speed_ref(t, pts, interp) - v_fb
        u, integ = speed_control(err, prev_err, integ, gains, h)
        prev_err = err
        rec.v_mps[i] = v
        rec.torque_nm[i] = u
        for k in range(nw):
            rec.omega_radps[i, k] = omega[k]
            rec.temperature_degc[i, k] = temp[k]
            rec.pressure_bar[i, k] = p[k]
            uk[k] = u if truck.driven[k] else 0.0
        if truck.measured_feedback:
            # the controller reads CCVS1: a new noisy speed at each of its frames
            if k_fb < fb_steps.shape[0] and fb_steps[k_fb] == i:
                v_fb = v + noise_sigma(v, truck.noise_model, truck.noise_level) * fb_z[k_fb]
                k_fb += 1
        else:
            v_fb = v
        tm = t + 0.5 * h
        for k in range(nw):
            m_mid[k] = air_fraction(tm, events[k], p0)
            m_end[k] = air_fraction(t + h, events[k], p0)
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
    return ControllerState(v, integ, prev_err, v_fb, u)


