"""The tire and quarter-car model of Nguyen, Nguyen & Bouteldja (2022), eqs. (1)-(14).

Every function is pure: it takes the state, the input and a packed parameter vector
(:meth:`~tirevs.model.params.ModelParams.to_array`) and returns numbers; numba-compiled, and
callable from plain Python. State ``x = [v, omega, T, P]`` [m/s, rad/s, degC, bar] (eq. (14)),
input ``u`` the wheel torque Gamma [N m].
"""
# ruff: noqa: F405

from __future__ import annotations

import math

import numpy as np
from numba import njit

# the packed parameter layout (the I_* indices): used by every equation below
from tirevs.model.params import *  # noqa: F403
from tirevs.model.params import FASTMATH, ModelParams

__all__ = [
    "effective_radius",
    "slip",
    "adhesion",
    "crr",
    "ideal_gas_pressure",
    "drag",
    "time_constant",
    "stationary_temperature",
    "forces",
    "derivatives",
    "f",
    "steady_state",
]


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def effective_radius(p_bar: float, v: float, prm: np.ndarray) -> float:
    """Effective rolling radius R [m], eqs. (12)-(13).

    ``Delta R [%] = a_R * Delta P [%] + b_R * v`` with ``Delta P`` relative to P_nom and v in
    the empirical speed unit.
    """
    dp_pct = 100.0 * (p_bar - prm[I_PNOM]) / prm[I_PNOM]
    dr_pct = prm[I_AR] * dp_pct + prm[I_BR] * v * prm[I_SPEEDK]
    return prm[I_RL] * (1.0 + 0.01 * dr_pct)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def slip(v: float, omega: float, radius: float, prm: np.ndarray) -> float:
    """Longitudinal slip ratio, eq. (1): ``lambda = 1 - v / (R omega)``.

    The denominator is floored at ``slip_speed_floor_mps`` so that the slip stays finite at
    standstill; above that speed this is exactly eq. (1).
    """
    w = radius * omega
    den = w if w > prm[I_VFLOOR] else prm[I_VFLOOR]
    return (w - v) / den


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def adhesion(lam: float, prm: np.ndarray) -> float:
    """Adhesion coefficient, eq. (2): ``mu = 2 mu0 lam0 lam / (lam0^2 + lam^2)``."""
    lam0 = prm[I_LAM0]
    return 2.0 * prm[I_MU0] * lam0 * lam / (lam0 * lam0 + lam * lam)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def crr(t_degc: float, p_bar: float, v: float, prm: np.ndarray) -> float:
    """Rolling resistance coefficient [-], eq. (5).

    ``C_rr = (P/P_nom)^alpha * (C_rr_static + b_T (T - 25) + c_v v^2)``.
    """
    vs = v * prm[I_SPEEDK]
    ratio = p_bar / prm[I_PNOM]
    if ratio < 1e-3:
        ratio = 1e-3
    return ratio ** prm[I_ALPHA] * (prm[I_CRRS] + prm[I_BT] * (t_degc - prm[I_TREF])
                                     + prm[I_CV] * vs * vs)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def ideal_gas_pressure(t_degc: float, t_initial_degc: float, p_initial_bar: float) -> float:
    """Inflation pressure [bar] driven by temperature at constant air mass, eq. (6)."""
    return p_initial_bar * (t_degc + 273.0) / (t_initial_degc + 273.0)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def drag(v: float, prm: np.ndarray) -> float:
    """Aerodynamic drag force [N], eq. (7): ``0.5 rho A_d C_d v^2`` (signed with v)."""
    return prm[I_DRAG] * v * abs(v)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def time_constant(v: float, prm: np.ndarray) -> float:
    """Tire temperature time constant tau [s], eq. (10).

    ``tau = tau_inf + s (tau_0 - tau_inf) exp(-v / sigma)``; the paper prints s = -1, which
    makes tau negative at low speed, so s (``tau_sign``) is a parameter (default +1).
    """
    return prm[I_TAUINF] + prm[I_TAUSIGN] * (prm[I_TAU0] - prm[I_TAUINF]) * math.exp(
        -abs(v) * prm[I_SPEEDK] / prm[I_SIGMA])


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def stationary_temperature(v: float, t_ambient_degc: float, prm: np.ndarray) -> float:
    """Tire temperature at stationary conditions T_sc [degC], eq. (11)."""
    vs = abs(v) * prm[I_SPEEDK]
    return prm[I_TA] * vs * vs + (prm[I_TB1] * prm[I_FZ] + prm[I_TB2]) * vs + t_ambient_degc


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def forces(v: float, omega: float, t_degc: float, p_bar: float, prm: np.ndarray):
    """Traction F_x, drag F_d and rolling resistance F_rr [N] and radius R [m].

    Eqs. (1)-(5), (7), (12). Returns ``(fx, fd, frr, radius)``.
    """
    radius = effective_radius(p_bar, v, prm)
    r_slip = radius if prm[I_SLIPEFF] > 0.5 else prm[I_RL]
    lam = slip(v, omega, r_slip, prm)
    fx = prm[I_FZ] * adhesion(lam, prm)
    fd = drag(v, prm)
    frr = prm[I_FZ] * crr(t_degc, p_bar, v, prm)
    if v < 0.0:
        frr = -frr
    return fx, fd, frr, radius


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def derivatives(v: float, omega: float, t_degc: float, p_bar: float, u: float,
                t_ambient_degc: float, prm: np.ndarray):
    """Right-hand side of the full model, eq. (14), with eta = 0.

    Returns ``(dv, domega, dT)`` in [m/s^2, rad/s^2, degC/s]; the pressure derivative is the
    unknown input eta and is left to the caller.
    """
    fx, fd, frr, radius = forces(v, omega, t_degc, p_bar, prm)
    arm = radius if prm[I_ARMEFF] > 0.5 else prm[I_RL]
    dv = (fx - fd - frr) / prm[I_M]
    dw = (u - fx * arm - prm[I_CF] * omega) / prm[I_J]
    dt = (stationary_temperature(v, t_ambient_degc, prm) - t_degc) / time_constant(v, prm)
    return dv, dw, dt


def f(t: float, x: np.ndarray, u: float, params: ModelParams | np.ndarray,
      t_ambient_degc: float = 25.0, eta: float = 0.0) -> np.ndarray:
    """The model ``dx/dt = f(t, x, u, params)`` of eq. (14), for analysis code.

    Parameters
    ----------
    t : float
        Time [s] (the model is time-invariant; kept for the state-space idiom).
    x : array_like, shape (4,)
        State ``[v, omega, T, P]`` [m/s, rad/s, degC, bar].
    u : float
        Wheel torque [N m].
    params : ModelParams or ndarray
        Parameters, or their packed vector.
    t_ambient_degc : float
        Ambient temperature [degC] in eq. (11).
    eta : float
        Pressure rate [bar/s], the unknown input of eq. (14).
    """
    prm = params.to_array() if isinstance(params, ModelParams) else params
    dv, dw, dT = derivatives(float(x[0]), float(x[1]), float(x[2]), float(x[3]), float(u),
                             float(t_ambient_degc), prm)
    return np.array([dv, dw, dT, eta])


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def steady_state(v: float, t_degc: float, p_bar: float, prm: np.ndarray):
    """Wheel speed [rad/s] and torque [N m] that hold speed v constant (dv = domega = 0).

    Solves ``F_x(lambda) = F_d + F_rr`` for the slip on the rising branch of eq. (2), then
    eq. (1) for omega and eq. (8) for the torque. Returns ``(omega, u, lam)``.
    """
    radius = effective_radius(p_bar, v, prm)
    r_slip = radius if prm[I_SLIPEFF] > 0.5 else prm[I_RL]
    arm = radius if prm[I_ARMEFF] > 0.5 else prm[I_RL]
    need = (drag(v, prm) + prm[I_FZ] * crr(t_degc, p_bar, v, prm)) / prm[I_FZ]
    # mu = 2 mu0 lam0 lam / (lam0^2 + lam^2) = need -> need lam^2 - 2 mu0 lam0 lam + need lam0^2 = 0
    lam0 = prm[I_LAM0]
    mu0 = prm[I_MU0]
    if need == 0.0:
        lam = 0.0
    else:
        disc = (mu0 * lam0) ** 2 - (need * lam0) ** 2
        if disc < 0.0:
            disc = 0.0
        lam = (mu0 * lam0 - math.sqrt(disc)) / need
    omega = v / (r_slip * (1.0 - lam))
    u = prm[I_FZ] * need * arm + prm[I_CF] * omega
    return omega, u, lam
