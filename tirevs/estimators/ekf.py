"""An extended Kalman filter on the model (14), designed for CAN sampling periods."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from tirevs import model
from tirevs.estimators.base import (
    S_HEAD,
    S_T,
    S_U,
    S_X,
    Estimator,
    InitialGuess,
    _hold,
    _make_batch,
)
from tirevs.model import FASTMATH

# EKF gains vector layout
(E_QV, E_QW, E_QT, E_QP, E_RV, E_RW, E_H, E_TAMB, E_JTAU, E_JTHR, E_JVAR, E_JHOLD,
 E_PMIN, E_PMAX, E_NTAU) = range(15)
N_EKF_GAINS = 15
# EKF extra state: covariance (16), jump detector statistic, time of last jump
S_COV = S_HEAD
S_JSTAT = S_HEAD + 16
S_JLAST = S_HEAD + 17
S_RV = S_HEAD + 18   # estimated relative noise variance of v (adaptive R)
S_RW = S_HEAD + 19   # estimated relative noise variance of omega
S_TW = S_HEAD + 20   # time of the last omega measurement (the jump detector's clock)
N_EKF_STATE = S_HEAD + 21


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _jacobian(x, u, tamb, prm, out):
    """Forward-difference Jacobian of (14) (eta = 0) into ``out`` (4 x 4)."""
    f0 = model.derivatives(x[0], x[1], x[2], x[3], u, tamb, prm)
    for j in range(4):
        step = 1e-6 * (abs(x[j]) + 1.0)
        x[j] += step
        f1 = model.derivatives(x[0], x[1], x[2], x[3], u, tamb, prm)
        x[j] -= step
        out[0, j] = (f1[0] - f0[0]) / step
        out[1, j] = (f1[1] - f0[1]) / step
        out[2, j] = (f1[2] - f0[2]) / step
        out[3, j] = 0.0
    return f0


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _matmul(a, b, out):
    """``out = a @ b`` for 4 x 4 matrices (a loop beats a BLAS call at this size)."""
    for i in range(4):
        for j in range(4):
            acc = 0.0
            for k in range(4):
                acc += a[i, k] * b[k, j]
            out[i, j] = acc


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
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


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _noise_variance(s, slot, rel_std_min, tau, dt, innov, prior_var, y):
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
    dt_total = _hold(s, t_new, v_m, w_m, u_m)
    if dt_total < 0.0:
        return
    x = s[S_X:S_X + 4]
    cov = s[S_COV:S_COV + 16].reshape((4, 4))
    u = s[S_U]
    a = np.empty((4, 4))
    tmp = np.empty((4, 4))
    if dt_total > 0.0 and not math.isnan(u):
        # the Jacobian at the start of the interval serves all its substeps: the state is
        # integrated with the full model at every substep, the covariance with
        # F = (I + A h)^n (by repeated squaring) and the process noise Q dt
        f0 = _jacobian(x, u, g[E_TAMB], prm, a)
        # explicit Euler is stable for h |lambda| < 2; the wheel's slip mode (lambda about
        # d omega_dot / d omega, -420 1/s at 50 km/h, growing as 1/omega towards
        # standstill) sets the substep, never longer than h_max
        h_lim = g[E_H]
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
            f = np.eye(4)
            m = n
            while True:
                if m & 1:
                    _matmul(f, a, tmp)
                    f[:, :] = tmp
                m >>= 1
                if m == 0:
                    break
                _matmul(a, a, tmp)
                a[:, :] = tmp
            a[:, :] = f
        for k in range(n):
            if k > 0:
                f0 = model.derivatives(x[0], x[1], x[2], x[3], u, g[E_TAMB], prm)
            x[0] += h * f0[0]
            x[1] += h * f0[1]
            x[2] += h * f0[2]
        # cov = F cov F^T + Q dt
        _matmul(a, cov, tmp)
        for i in range(4):
            for j in range(4):
                acc = 0.0
                for k in range(4):
                    acc += tmp[i, k] * a[j, k]
                cov[i, j] = acc
        cov[0, 0] += g[E_QV] * dt_total
        cov[1, 1] += g[E_QW] * dt_total
        cov[2, 2] += g[E_QT] * dt_total
        cov[3, 3] += g[E_QP] * dt_total
    s[S_T] = t_new
    if not math.isnan(v_m):
        rv = _noise_variance(s, S_RV, g[E_RV], g[E_NTAU], dt_total, v_m - x[0], cov[0, 0], v_m)
        _scalar_update(x, cov, 0, v_m, rv)
    if not math.isnan(w_m):
        rw = _noise_variance(s, S_RW, g[E_RW], g[E_NTAU], dt_total, w_m - x[1], cov[1, 1], w_m)
        nu = _scalar_update(x, cov, 1, w_m, rw)
        # jump detector: a persistent bias of the omega innovation means the radius moved;
        # its filter runs on the omega samples' own spacing (another input's sample just
        # before would otherwise shrink the threshold to nothing)
        dt_w = t_new - s[S_TW]
        s[S_TW] = t_new
        if dt_w > 0.0 and dt_w < 10.0 * g[E_JTAU]:
            alpha = dt_w / (g[E_JTAU] + dt_w)
            s[S_JSTAT] += alpha * (nu - s[S_JSTAT])
            # normalise by the std of the filtered statistic under white innovations
            thr = g[E_JTHR] * math.sqrt(alpha / (2.0 - alpha))
            if abs(s[S_JSTAT]) > thr and t_new - s[S_JLAST] > g[E_JHOLD]:
                cov[3, 3] += g[E_JVAR]
                s[S_JLAST] = t_new
                s[S_JSTAT] = 0.0
    if x[3] < g[E_PMIN]:
        x[3] = g[E_PMIN]
    elif x[3] > g[E_PMAX]:
        x[3] = g[E_PMAX]


_ekf_batch = _make_batch(ekf_step)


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
        return np.array([self.q_v, self.q_omega, self.q_temperature, self.q_pressure,
                         self.meas_rel_std_v, self.meas_rel_std_omega, self.h_max_s,
                         t_ambient_degc, self.jump_tau_s, self.jump_threshold,
                         self.jump_var_bar2, self.jump_hold_s, self.pressure_min_bar,
                         self.pressure_max_bar, self.adaptive_noise_tau_s])


class ExtendedKalmanFilter(Estimator):
    """Extended Kalman filter on the model (14) (``ekf``)."""

    name = "ekf"
    gains_type = EkfGains
    _n_state = N_EKF_STATE

    def reset(self, initial: InitialGuess | None = None, *,
              sd_temperature_degc: float | None = None,
              sd_pressure_bar: float | None = None) -> None:
        super().reset(initial)
        g = self.gains
        sd_t = sd_temperature_degc if sd_temperature_degc else g.sd0_temperature_degc
        sd_p = sd_pressure_bar if sd_pressure_bar else g.sd0_pressure_bar
        cov = np.diag([g.sd0_v_mps ** 2, g.sd0_omega_radps ** 2, sd_t ** 2, sd_p ** 2])
        self._s[S_COV:S_COV + 16] = cov.ravel()
        self._s[S_JLAST] = -1e9
        self._s[S_TW] = -1e9
        self._s[S_RV] = g.meas_rel_std_v ** 2
        self._s[S_RW] = g.meas_rel_std_omega ** 2

    @property
    def covariance(self) -> np.ndarray:
        return self._s[S_COV:S_COV + 16].reshape(4, 4).copy()

    def pressure_sd_bar(self) -> float:
        return float(math.sqrt(max(self._s[S_COV + 15], 0.0)))

    def temperature_sd_degc(self) -> float:
        return float(math.sqrt(max(self._s[S_COV + 10], 0.0)))

    _kernel = staticmethod(ekf_step)
    _batch_kernel = staticmethod(_ekf_batch)

