"""The EKF with the quarter car's load learnt online (``ekf-mass``).

The state is the EKF's ``[v, omega, T, P]`` and a fifth, ``m``: the ratio of the quarter
car's mass (and, with it, of the tire's normal force F_z = M g) to the configured truck's,
a random walk with a broad prior. The torque input's quantisation (EEC1's whole percent) is
part of the process noise. docs/architecture.md ("Learning the load") says what is separable
from what, and when.
"""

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
from tirevs.estimators.ekf import EkfGains, initial_variances, noise_variance
from tirevs.model import FASTMATH, I_FZ, I_J, I_M, N_PARAMS

#: the gains vector (:meth:`EkfMassGains.as_array`), by :class:`EkfMassGains` field name
GAIN = gain_layout("EkfMassGainIndex", (
    "q_v", "q_omega", "q_temperature", "q_pressure", "q_mass", "meas_rel_std_v",
    "meas_rel_std_omega", "h_max_s", "t_ambient_degc", "jump_tau_s", "jump_threshold",
    "jump_var_bar2", "jump_hold_s", "pressure_min_bar", "pressure_max_bar",
    "adaptive_noise_tau_s", "mass_min", "mass_max", "torque_quantum_nm", "torque_period_s",
    "learn_hold_s"))
#: the state vector: the head, the augmented state xa = [v, omega, T, P, m] (the filter's
#: own copy: HEAD.x is read in before and written back after every step), its covariance
#: (5 x 5, row-major), the EKF's jump detector and adaptive noise, and a scratch copy of the
#: truck's parameters with M and F_z scaled by m; ``learn_at``: the time from which T and m
#: learn from the force balance (after a start or a pressure jump, ``learn_hold_s`` later)
STATE = layout("EkfMassState", [("xa", 5), ("cov", 25), ("jump_stat", 1), ("jump_last", 1),
                                ("rel_var_v", 1), ("rel_var_omega", 1), ("t_omega", 1),
                                ("learn_at", 1), ("prm", N_PARAMS)], base=HEAD)
N = 5
TEMPERATURE = 2
MASS = 4
_M_VAR = STATE.cov + 24
_T_VAR = STATE.cov + 12
_P_VAR = STATE.cov + 18


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", _nrt=False)
def _load(prm, scratch, m):
    """``scratch = prm`` with the quarter car's mass and normal force times ``m``."""
    for i in range(prm.shape[0]):
        scratch[i] = prm[i]
    scratch[I_M] = prm[I_M] * m
    scratch[I_FZ] = prm[I_FZ] * m


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", _nrt=False)
def _jacobian(x, u, tamb, prm, scratch, out):
    """Forward-difference Jacobian of (14) (eta = 0, dm/dt = 0) in ``x`` = [v, omega, T,
    P, m] into ``out`` (5 x 5); ``scratch`` is left loaded with ``x[4]``."""
    _load(prm, scratch, x[MASS])
    f0 = model_derivatives(x[0], x[1], x[2], x[3], u, tamb, scratch)
    for j in range(N):
        step = 1e-6 * (abs(x[j]) + 1.0)
        x[j] += step
        if j == MASS:
            _load(prm, scratch, x[MASS])
        f1 = model_derivatives(x[0], x[1], x[2], x[3], u, tamb, scratch)
        x[j] -= step
        out[0, j] = (f1[0] - f0[0]) / step
        out[1, j] = (f1[1] - f0[1]) / step
        out[2, j] = (f1[2] - f0[2]) / step
        out[3, j] = 0.0
        out[4, j] = 0.0
    _load(prm, scratch, x[MASS])
    return f0


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", _nrt=False)
def _matmul(a, b, out):
    """``out = a @ b`` for 5 x 5 matrices."""
    for i in range(N):
        for j in range(N):
            acc = 0.0
            for k in range(N):
                acc += a[i, k] * b[k, j]
            out[i, j] = acc


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", _nrt=False)
def _matmul_t(a, b, out):
    """``out = a @ b.T`` for 5 x 5 matrices."""
    for i in range(N):
        for j in range(N):
            acc = 0.0
            for k in range(N):
                acc += a[i, k] * b[j, k]
            out[i, j] = acc


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", _nrt=False)
def _copy(src, dst):
    """``dst[:, :] = src`` for 5 x 5 matrices."""
    for i in range(N):
        for j in range(N):
            dst[i, j] = src[i, j]


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", _nrt=False)
def _scalar_update(x, cov, idx, y, r, learn):
    """Kalman update with ``y = x[idx] + noise(var r)``: ``K = P H' / S``, ``x += K nu``,
    ``P -= K H P`` (kept symmetric); returns the normalised innovation. Without ``learn``
    T and m are considered, not estimated (their gains zero, Schmidt's consider filter):
    they keep their values and variances, their cross-covariances follow the others'."""
    innov = y - x[idx]
    s_var = cov[idx, idx] + r
    # the row H P, read before P changes
    r0 = cov[idx, 0]
    r1 = cov[idx, 1]
    r2 = cov[idx, 2]
    r3 = cov[idx, 3]
    r4 = cov[idx, 4]
    for i in range(N):
        if not learn and (i == TEMPERATURE or i == MASS):
            continue
        ki = cov[i, idx] / s_var
        x[i] += ki * innov
        cov[i, 0] -= ki * r0
        cov[i, 1] -= ki * r1
        cov[i, 2] -= ki * r2
        cov[i, 3] -= ki * r3
        cov[i, 4] -= ki * r4
    if not learn:  # the rows left alone take the updated columns
        for j in range(N):
            if j != TEMPERATURE and j != MASS:
                cov[TEMPERATURE, j] = cov[j, TEMPERATURE]
                cov[MASS, j] = cov[j, MASS]
    for i in range(N):
        for j in range(i + 1, N):
            m = 0.5 * (cov[i, j] + cov[j, i])
            cov[i, j] = m
            cov[j, i] = m
    return innov / math.sqrt(s_var)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", _nrt=False)
def torque_q(g, prm):
    """Process noise density on omega [(rad/s)^2/s] from the torque's quantisation: a
    uniform error of one step (``torque_quantum_nm``, variance q^2 / 12) held for one
    torque sample (``torque_period_s``), through ``domega/dt = u / J``."""
    q = g[GAIN.torque_quantum_nm]
    return q * q / 12.0 * g[GAIN.torque_period_s] / (prm[I_J] * prm[I_J])


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", _nrt=False)
def _substeps(a, g, dt_total):
    """Explicit Euler substeps for ``dt_total`` (stable for h |lambda| < 2; the slip mode
    sets it, as in the EKF): ``(n, h)``."""
    h_lim = g[GAIN.h_max_s]
    stiff = abs(a[1, 1]) + abs(a[0, 0])
    if stiff * h_lim > 1.0:
        h_lim = 1.0 / stiff
    n = int(math.ceil(dt_total / h_lim - 1e-9))
    if n < 1:
        n = 1
    return n, dt_total / n


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", _nrt=False)
def _predict(x, cov, u, dt_total, prm, scratch, g, work):
    """Prediction over ``dt_total``: x by (14) in Euler substeps (m held), P by ``F P F' +
    Q dt`` with ``F = (I + A h)^n`` (``work``: 3 x 5 x 5 scratch)."""
    a = work[0]
    tmp = work[1]
    tamb = g[GAIN.t_ambient_degc]
    f0 = _jacobian(x, u, tamb, prm, scratch, a)
    n, h = _substeps(a, g, dt_total)
    for i in range(N):
        for j in range(N):
            a[i, j] *= h
        a[i, i] += 1.0
    if n > 1:
        f = work[2]
        f[:, :] = 0.0
        for i in range(N):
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
            f0 = model_derivatives(x[0], x[1], x[2], x[3], u, tamb, scratch)
        x[0] += h * f0[0]
        x[1] += h * f0[1]
        x[2] += h * f0[2]
    _matmul(a, cov, tmp)
    _matmul_t(tmp, a, cov)
    cov[0, 0] += g[GAIN.q_v] * dt_total
    cov[1, 1] += (g[GAIN.q_omega] + torque_q(g, prm)) * dt_total
    cov[2, 2] += g[GAIN.q_temperature] * dt_total
    cov[3, 3] += g[GAIN.q_pressure] * dt_total
    cov[4, 4] += g[GAIN.q_mass] * dt_total


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", _nrt=False)
def _detect_jump(s, cov, g, t_new, nu):
    """The EKF's pressure-jump detector on the normalised omega innovation ``nu``."""
    dt_w = t_new - s[STATE.t_omega]
    s[STATE.t_omega] = t_new
    if dt_w > 0.0 and dt_w < 10.0 * g[GAIN.jump_tau_s]:
        alpha = dt_w / (g[GAIN.jump_tau_s] + dt_w)
        s[STATE.jump_stat] += alpha * (nu - s[STATE.jump_stat])
        thr = g[GAIN.jump_threshold] * math.sqrt(alpha / (2.0 - alpha))
        if abs(s[STATE.jump_stat]) > thr and t_new - s[STATE.jump_last] > g[GAIN.jump_hold_s]:
            cov[3, 3] += g[GAIN.jump_var_bar2]
            s[STATE.jump_last] = t_new
            s[STATE.jump_stat] = 0.0
            s[STATE.learn_at] = t_new + g[GAIN.learn_hold_s]


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", _nrt=False)
def _correct(s, g, t_new, v_m, w_m, dt_total):
    """The measurement update (v, then omega; nan = none) and the state's bounds."""
    x = s[STATE.xa:STATE.xa + N]
    cov = s[STATE.cov:STATE.cov + N * N].reshape((N, N))
    s[HEAD.t] = t_new
    if dt_total == 0.0 and s[STATE.learn_at] == -math.inf:  # the first sample
        s[STATE.learn_at] = t_new + g[GAIN.learn_hold_s]
    learn = t_new >= s[STATE.learn_at]
    if not math.isnan(v_m):
        rv = noise_variance(s, STATE.rel_var_v, g[GAIN.meas_rel_std_v],
                             g[GAIN.adaptive_noise_tau_s], dt_total, v_m - x[0], cov[0, 0], v_m)
        _scalar_update(x, cov, 0, v_m, rv, learn)
    if not math.isnan(w_m):
        rw = noise_variance(s, STATE.rel_var_omega, g[GAIN.meas_rel_std_omega],
                             g[GAIN.adaptive_noise_tau_s], dt_total, w_m - x[1], cov[1, 1], w_m)
        nu = _scalar_update(x, cov, 1, w_m, rw, learn)
        _detect_jump(s, cov, g, t_new, nu)
    if x[3] < g[GAIN.pressure_min_bar]:
        x[3] = g[GAIN.pressure_min_bar]
    elif x[3] > g[GAIN.pressure_max_bar]:
        x[3] = g[GAIN.pressure_max_bar]
    if x[MASS] < g[GAIN.mass_min]:
        x[MASS] = g[GAIN.mass_min]
    elif x[MASS] > g[GAIN.mass_max]:
        x[MASS] = g[GAIN.mass_max]


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def ekf_mass_step(s, prm, g, t_new, v_m, w_m, u_m):
    """Advance the filter to ``t_new`` and apply the sample's measurements (as ``ekf_step``,
    with the load ratio m a fifth state)."""
    dt_total = hold_measurements(s, t_new, v_m, w_m, u_m)
    if dt_total < 0.0:
        return
    for i in range(4):  # the engine may have set HEAD.x (a start, a checkpoint)
        s[STATE.xa + i] = s[HEAD.x + i]
    u = s[HEAD.u]
    if dt_total > 0.0 and not math.isnan(u):
        _predict(s[STATE.xa:STATE.xa + N], s[STATE.cov:STATE.cov + N * N].reshape((N, N)), u,
                 dt_total, prm, s[STATE.prm:STATE.prm + N_PARAMS], g, np.empty((3, N, N)))
    _correct(s, g, t_new, v_m, w_m, dt_total)
    for i in range(4):
        s[HEAD.x + i] = s[STATE.xa + i]


@njit(cache=False, fastmath=FASTMATH, error_model="numpy")
def _batch(s, prm, g, t, vm, wm, um, out):
    """:func:`ekf_mass_step` over a recording: x, m and m's variance into ``out`` (6 x N)."""
    for k in range(t.shape[0]):
        ekf_mass_step(s, prm, g, t[k], vm[k], wm[k], um[k])
        for i in range(4):
            out[i, k] = s[HEAD.x + i]
        out[4, k] = s[STATE.xa + MASS]
        out[5, k] = s[_M_VAR]


#: the base class's batch (x into ``out``, 4 x N)
_batch4 = make_batch(ekf_mass_step)


@dataclass(frozen=True, slots=True)
class EkfMassGains(EkfGains):
    """Tuning of the load-learning EKF: the EKF's (:class:`~tirevs.estimators.ekf.EkfGains`,
    same defaults) and the load's.

    ``sd0_mass`` is the prior standard deviation of m (the ratio of the quarter car's mass
    to the configured one), ``q_mass`` its random walk [1/s], ``mass_min``/``mass_max`` its
    bounds. ``torque_quantum_nm`` is the wheel torque of one step of the torque signal
    (EEC1's whole percent: engine_reference_torque x gear x axle ratio x efficiency / driven
    wheels / 100; 0: an exact torque) and ``torque_period_s`` the signal's period.
    ``learn_hold_s``: how long after the first sample and after a pressure jump T and m are
    held out of the update (the kinematic states converge first).
    """

    sd0_mass: float = 0.25
    q_mass: float = 1e-8
    mass_min: float = 0.3
    mass_max: float = 3.0
    torque_quantum_nm: float = 2.0
    torque_period_s: float = 0.02
    learn_hold_s: float = 5.0

    def __post_init__(self) -> None:
        if not 0.0 < self.mass_min < 1.0 < self.mass_max:
            raise ValueError("mass bounds must be 0 < mass_min < 1 < mass_max")
        if self.sd0_mass <= 0.0 or self.q_mass < 0.0:
            raise ValueError("sd0_mass must be > 0 and q_mass >= 0")
        if self.torque_quantum_nm < 0.0 or self.torque_period_s < 0.0:
            raise ValueError("torque_quantum_nm and torque_period_s must be >= 0")

    def as_array(self, t_ambient_degc: float) -> np.ndarray:
        return pack_gains(self, GAIN, t_ambient_degc)


class MassLearningEkf(Estimator):
    """The EKF on (14) with the quarter car's load ratio m as a fifth state (``ekf-mass``)."""

    name = "ekf-mass"
    gains_type = EkfMassGains
    _n_state = STATE.size

    def reset(self, initial: InitialGuess | None = None, *,
              sd_temperature_degc: float | None = None,
              sd_pressure_bar: float | None = None) -> None:
        super().reset(initial)
        g = self.gains
        cov = np.diag([*initial_variances(g, sd_temperature_degc, sd_pressure_bar),
                       g.sd0_mass ** 2])
        s = self._s
        s[STATE.xa:STATE.xa + 4] = s[HEAD.x:HEAD.x + 4]
        s[STATE.xa + MASS] = 1.0
        s[STATE.cov:STATE.cov + N * N] = cov.ravel()
        s[STATE.jump_last] = -1e9
        s[STATE.t_omega] = -1e9
        s[STATE.learn_at] = -math.inf
        s[STATE.rel_var_v] = g.meas_rel_std_v ** 2
        s[STATE.rel_var_omega] = g.meas_rel_std_omega ** 2
        s[STATE.prm:STATE.prm + N_PARAMS] = self._prm

    @property
    def covariance(self) -> np.ndarray:
        """The 5 x 5 covariance of ``[v, omega, T, P, m]``."""
        return self._s[STATE.cov:STATE.cov + N * N].reshape(N, N).copy()

    @property
    def mass_ratio(self) -> float:
        """m: the quarter car's mass (and F_z) over the configured truck's."""
        return float(self._s[STATE.xa + MASS])

    def mass_ratio_sd(self) -> float:
        return math.sqrt(max(float(self._s[_M_VAR]), 0.0))

    @property
    def mass_kg(self) -> float:
        """The estimated quarter-car mass [kg]."""
        return self.mass_ratio * self.params.quarter_car_mass_kg

    def pressure_sd_bar(self) -> float:
        return math.sqrt(max(float(self._s[_P_VAR]), 0.0))

    def temperature_sd_degc(self) -> float:
        return math.sqrt(max(float(self._s[_T_VAR]), 0.0))

    def run_mass(self, t: np.ndarray, v_meas: np.ndarray, omega_meas: np.ndarray,
                 torque: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Feed a recording through the step (as :meth:`run`); the load ratio m and its
        standard deviation after each sample."""
        t = np.ascontiguousarray(t, dtype=float)
        out = np.empty((6, t.shape[0]))
        _batch(self._s, self._prm, self._g, t, np.ascontiguousarray(v_meas, dtype=float),
               np.ascontiguousarray(omega_meas, dtype=float),
               np.ascontiguousarray(torque, dtype=float), out)
        return out[4].copy(), np.sqrt(np.maximum(out[5], 0.0))

    _kernel = staticmethod(ekf_mass_step)
    _batch_kernel = staticmethod(_batch4)
