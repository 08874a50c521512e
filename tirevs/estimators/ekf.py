"""An extended Kalman filter on the model (14), designed for CAN sampling periods."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from tirevs.estimators.base import (
    HEAD,
    Estimator,
    InitialGuess,
    gain_layout,
    hold_measurements,
    layout,
    make_batch,
    model_derivatives,
    pack_gains,
)
from tirevs.model import FASTMATH

#: the EKF's gains vector (:meth:`EkfGains.as_array`), by :class:`EkfGains` field name
GAIN = gain_layout("EkfGainIndex", (
    "q_v", "q_omega", "q_temperature", "q_pressure", "meas_rel_std_v", "meas_rel_std_omega",
    "h_max_s", "t_ambient_degc", "jump_tau_s", "jump_threshold", "jump_var_bar2",
    "jump_hold_s", "pressure_min_bar", "pressure_max_bar", "adaptive_noise_tau_s"))
#: the EKF's state vector: the head, the covariance P (4 x 4, row-major), the jump
#: detector's statistic and the time of its last jump, the learnt relative noise variances
#: of v and omega (adaptive R) and the time of the last omega measurement (the jump
#: detector's clock)
STATE = layout("EkfState", [("cov", 16), ("jump_stat", 1), ("jump_last", 1),
                            ("rel_var_v", 1), ("rel_var_omega", 1), ("t_omega", 1)],
               base=HEAD)
#: where P's pressure and temperature variances are in the state (read per published estimate)
_P_VAR = STATE.cov + 15
_T_VAR = STATE.cov + 10


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", _nrt=False)
def _jacobian(x, u, tamb, prm, out):
    """Forward-difference Jacobian of (14) (eta = 0) into ``out`` (4 x 4)."""
    f0 = model_derivatives(x[0], x[1], x[2], x[3], u, tamb, prm)
    for j in range(4):
        step = 1e-6 * (abs(x[j]) + 1.0)
        x[j] += step
        f1 = model_derivatives(x[0], x[1], x[2], x[3], u, tamb, prm)
        x[j] -= step
        out[0, j] = (f1[0] - f0[0]) / step
        out[1, j] = (f1[1] - f0[1]) / step
        out[2, j] = (f1[2] - f0[2]) / step
        out[3, j] = 0.0
    return f0


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", _nrt=False)
def _matmul(a, b, out):
    """``out = a @ b`` for 4 x 4 matrices (a loop beats a BLAS call at this size)."""
    for i in range(4):
        for j in range(4):
            acc = 0.0
            for k in range(4):
                acc += a[i, k] * b[k, j]
            out[i, j] = acc


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", _nrt=False)
def _copy(src, dst):
    """``dst[:, :] = src`` for 4 x 4 matrices (a slice assignment would need NRT)."""
    for i in range(4):
        for j in range(4):
            dst[i, j] = src[i, j]


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", _nrt=False)
def _scalar_update(x, cov, idx, y, r):
    """Kalman update with the scalar measurement ``y = x[idx] + noise(var r)``."""
    innov = y - x[idx]
    s_var = cov[idx, idx] + r
    k0 = cov[0, idx] / s_var
    k1 = cov[1, idx] / s_var
    k2 = cov[2, idx] / s_var
    k3 = cov[3, idx] / s_var
    row0 = cov[idx, 0]
    row1 = cov[idx, 1]
    row2 = cov[idx, 2]
    row3 = cov[idx, 3]
    x[0] += k0 * innov
    x[1] += k1 * innov
    x[2] += k2 * innov
    x[3] += k3 * innov
    for i in range(4):
        ki = cov[i, idx] / s_var
        cov[i, 0] -= ki * row0
        cov[i, 1] -= ki * row1
        cov[i, 2] -= ki * row2
        cov[i, 3] -= ki * row3
    # keep it symmetric
    for i in range(4):
        for j in range(i + 1, 4):
            m = 0.5 * (cov[i, j] + cov[j, i])
            cov[i, j] = m
            cov[j, i] = m
    return innov / math.sqrt(s_var)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", _nrt=False)
def noise_variance(s, slot, rel_std_min, tau, dt, innov, prior_var, y):
    """Measurement noise variance for one channel [unit^2].

    With ``tau > 0`` the relative noise variance is learnt from the innovations (an
    exponentially weighted mean of ``innov^2 - prior_var``, relative to ``y^2``, each term
    capped at 9 times the current value so that a pressure jump does not inflate it), never
    below the configured ``rel_std_min^2``; with ``tau == 0`` it is ``(rel_std_min * y)^2``.
    """
    floor = rel_std_min * rel_std_min
    y2 = y * y + 1e-12
    if tau > 0.0 and dt > 0.0:
        cur = s[slot] if s[slot] > floor else floor
        obs = (innov * innov - prior_var) / y2
        if obs > 9.0 * cur:
            obs = 9.0 * cur
        a = dt / (tau + dt)
        s[slot] += a * (obs - s[slot])
    rel = s[slot] if s[slot] > floor else floor
    return rel * y2 + 1e-8


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", _nrt=False)
def _predict(x, cov, u, dt_total, prm, g, work):
    """Prediction over ``dt_total`` [s]: the state x by (14) in explicit Euler substeps,
    the covariance P by ``F P F' + Q dt`` with ``F = (I + A h)^n`` (``work``: 3 x 4 x 4
    scratch)."""
    a = work[0]
    tmp = work[1]
    # the Jacobian at the start of the interval serves all its substeps: the state is
    # integrated with the full model at every substep, the covariance with
    # F = (I + A h)^n (by repeated squaring) and the process noise Q dt
    f0 = _jacobian(x, u, g[GAIN.t_ambient_degc], prm, a)
    # explicit Euler is stable for h |lambda| < 2; the wheel's slip mode (lambda about
    # d omega_dot / d omega, -420 1/s at 50 km/h, growing as 1/omega towards
    # standstill) sets the substep, never longer than h_max
    h_lim = g[GAIN.h_max_s]
    stiff = abs(a[1, 1]) + abs(a[0, 0])
    if stiff * h_lim > 1.0:
        h_lim = 1.0 / stiff
    n = int(math.ceil(dt_total / h_lim - 1e-9))
    if n < 1:
        n = 1
    h = dt_total / n
    for i in range(4):
        for j in range(4):
            a[i, j] *= h
        a[i, i] += 1.0
    if n > 1:
        f = work[2]
        f[:, :] = 0.0
        for i in range(4):
            f[i, i] = 1.0
        m = n
        while True:
            if m & 1:
                _matmul(f, a, tmp)
                _copy(tmp, f)
            m >>= 1
            if m == 0:
                break
            _matmul(a, a, tmp)
            _copy(tmp, a)
        _copy(f, a)
    for k in range(n):
        if k > 0:
            f0 = model_derivatives(x[0], x[1], x[2], x[3], u, g[GAIN.t_ambient_degc], prm)
        x[0] += h * f0[0]
        x[1] += h * f0[1]
        x[2] += h * f0[2]
    # cov = F cov F^T + Q dt
    _matmul(a, cov, tmp)
    _matmul(tmp, a.T, cov)
    cov[0, 0] += g[GAIN.q_v] * dt_total
    cov[1, 1] += g[GAIN.q_omega] * dt_total
    cov[2, 2] += g[GAIN.q_temperature] * dt_total
    cov[3, 3] += g[GAIN.q_pressure] * dt_total


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", inline="always")
def _detect_jump(s, cov, g, t_new, nu):
    """The pressure-jump detector, on the normalised omega innovation ``nu``.

    A persistent bias of the omega innovation means the radius moved; the detector's
    filter runs on the omega samples' own spacing (another input's sample just before would
    otherwise shrink the threshold to nothing). Past the threshold it re-opens the pressure
    variance.
    """
    dt_w = t_new - s[STATE.t_omega]
    s[STATE.t_omega] = t_new
    if dt_w > 0.0 and dt_w < 10.0 * g[GAIN.jump_tau_s]:
        alpha = dt_w / (g[GAIN.jump_tau_s] + dt_w)
        s[STATE.jump_stat] += alpha * (nu - s[STATE.jump_stat])
        # normalise by the std of the filtered statistic under white innovations
        thr = g[GAIN.jump_threshold] * math.sqrt(alpha / (2.0 - alpha))
        if abs(s[STATE.jump_stat]) > thr and t_new - s[STATE.jump_last] > g[GAIN.jump_hold_s]:
            cov[3, 3] += g[GAIN.jump_var_bar2]
            s[STATE.jump_last] = t_new
            s[STATE.jump_stat] = 0.0


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def ekf_step(s, prm, g, t_new, v_m, w_m, u_m):
    """Advance the EKF to ``t_new`` and apply the sample's measurements.

    Prediction integrates (14) with explicit Euler substeps of at most ``h_max`` and
    propagates the covariance with ``(I + A h)^n``, A the Jacobian at the start of the
    interval (one substep at the paper's 0.2 ms: exactly the classic EKF); the update is
    sequential (v, then omega) with the relative measurement noise of the sensors. A jump
    detector low-pass filters the normalised omega innovation (time constant ``jump_tau_s``);
    past ``jump_threshold`` it adds ``jump_var_bar2`` to the pressure variance.
    """
    # the prediction's scratch is the only allocation: the functions called run without
    # numba's reference counting (an atomic operation per array argument, per call)
    dt_total = hold_measurements(s, t_new, v_m, w_m, u_m)
    if dt_total < 0.0:
        return
    u = s[HEAD.u]
    if dt_total > 0.0 and not math.isnan(u):
        _predict(s[HEAD.x:HEAD.x + 4], s[STATE.cov:STATE.cov + 16].reshape((4, 4)), u,
                 dt_total, prm, g, np.empty((3, 4, 4)))
    _correct(s, g, t_new, v_m, w_m, dt_total)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", _nrt=False)
def _correct(s, g, t_new, v_m, w_m, dt_total):
    """The update of :func:`ekf_step` by the sample's measurements (nan = none)."""
    x = s[HEAD.x:HEAD.x + 4]
    cov = s[STATE.cov:STATE.cov + 16].reshape((4, 4))
    s[HEAD.t] = t_new
    if not math.isnan(v_m):
        rv = noise_variance(s, STATE.rel_var_v, g[GAIN.meas_rel_std_v],
                             g[GAIN.adaptive_noise_tau_s], dt_total, v_m - x[0], cov[0, 0], v_m)
        _scalar_update(x, cov, 0, v_m, rv)
    if not math.isnan(w_m):
        rw = noise_variance(s, STATE.rel_var_omega, g[GAIN.meas_rel_std_omega],
                             g[GAIN.adaptive_noise_tau_s], dt_total, w_m - x[1], cov[1, 1], w_m)
        nu = _scalar_update(x, cov, 1, w_m, rw)
        _detect_jump(s, cov, g, t_new, nu)
    if x[3] < g[GAIN.pressure_min_bar]:
        x[3] = g[GAIN.pressure_min_bar]
    elif x[3] > g[GAIN.pressure_max_bar]:
        x[3] = g[GAIN.pressure_max_bar]


_ekf_batch = make_batch(ekf_step)


@dataclass(frozen=True, slots=True)
class EkfGains:
    """Tuning of the EKF.

    Process noise spectral densities ``q_*`` (units of the state squared per second), the
    relative standard deviation of the v and omega measurements, the prediction substep,
    the initial standard deviations, and the pressure-jump detector.
    """

    q_v: float = 1e-6
    q_omega: float = 1e-4
    q_temperature: float = 1e-5
    q_pressure: float = 1e-5
    meas_rel_std_v: float = 0.005
    meas_rel_std_omega: float = 0.005
    h_max_s: float = 5e-3
    sd0_v_mps: float = 1.0
    sd0_omega_radps: float = 2.0
    sd0_temperature_degc: float = 5.0
    sd0_pressure_bar: float = 1.0
    jump_tau_s: float = 0.05
    jump_threshold: float = 5.0
    jump_var_bar2: float = 1.0
    jump_hold_s: float = 0.2
    pressure_min_bar: float = 0.5
    pressure_max_bar: float = 20.0
    adaptive_noise_tau_s: float = 5.0

    def as_array(self, t_ambient_degc: float) -> np.ndarray:
        return pack_gains(self, GAIN, t_ambient_degc)


def initial_variances(g: EkfGains, sd_temperature_degc: float | None,
                      sd_pressure_bar: float | None) -> list[float]:
    """The initial variances of ``[v, omega, T, P]``: the gains' prior, the temperature's
    and pressure's replaced by those given (a resumed checkpoint's)."""
    sd_t = sd_temperature_degc if sd_temperature_degc else g.sd0_temperature_degc
    sd_p = sd_pressure_bar if sd_pressure_bar else g.sd0_pressure_bar
    return [g.sd0_v_mps ** 2, g.sd0_omega_radps ** 2, sd_t ** 2, sd_p ** 2]


class ExtendedKalmanFilter(Estimator):
    """Extended Kalman filter on the model (14) (``ekf``)."""

    name = "ekf"
    gains_type = EkfGains
    _n_state = STATE.size

    def reset(self, initial: InitialGuess | None = None, *,
              sd_temperature_degc: float | None = None,
              sd_pressure_bar: float | None = None) -> None:
        super().reset(initial)
        g = self.gains
        cov = np.diag(initial_variances(g, sd_temperature_degc, sd_pressure_bar))
        self._s[STATE.cov:STATE.cov + 16] = cov.ravel()
        self._s[STATE.jump_last] = -1e9
        self._s[STATE.t_omega] = -1e9
        self._s[STATE.rel_var_v] = g.meas_rel_std_v ** 2
        self._s[STATE.rel_var_omega] = g.meas_rel_std_omega ** 2

    @property
    def covariance(self) -> np.ndarray:
        return self._s[STATE.cov:STATE.cov + 16].reshape(4, 4).copy()

    def pressure_sd_bar(self) -> float:
        return math.sqrt(max(float(self._s[_P_VAR]), 0.0))

    def temperature_sd_degc(self) -> float:
        return math.sqrt(max(float(self._s[_T_VAR]), 0.0))

    _kernel = staticmethod(ekf_step)
    _batch_kernel = staticmethod(_ekf_batch)

