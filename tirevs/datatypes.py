"""Small immutable records that travel between the stages of tirevs.

All values are SI (or the J1939 unit where the name says so, such as ``degc``) and carry the
time on the bus clock in seconds. A missing measurement is ``nan``, never a made-up number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

NAN = math.nan


@dataclass(frozen=True, slots=True)
class Trajectory:
    """The model's states and derived outputs at a run of instants (arrays of equal length):
    time [s], ``v`` [m/s], ``omega`` [rad/s], ``temperature`` [degC], ``pressure`` [bar],
    effective ``radius`` [m] and rolling resistance coefficient ``crr``."""

    t: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    temperature: np.ndarray
    pressure: np.ndarray
    radius: np.ndarray
    crr: np.ndarray


@dataclass(frozen=True, slots=True)
class Sample:
    """Measurements available at one instant for one wheel.

    Attributes
    ----------
    t_s : float
        Time stamp [s] on the bus (or simulation) clock.
    v_mps : float
        Longitudinal vehicle speed [m/s]; ``nan`` if not measured in this sample.
    omega_radps : float
        Wheel rotation speed [rad/s]; ``nan`` if not measured in this sample.
    torque_nm : float
        Wheel torque [N m] (the model's input u); ``nan`` if not known in this sample.
    """

    t_s: float
    v_mps: float = NAN
    omega_radps: float = NAN
    torque_nm: float = NAN


@dataclass(frozen=True, slots=True)
class Estimate:
    """One estimator's output for one wheel at one instant.

    Attributes
    ----------
    t_s : float
        Time [s] the estimate refers to.
    v_mps, omega_radps : float
        Estimated vehicle speed [m/s] and wheel speed [rad/s] (states x1, x2).
    temperature_degc : float
        Estimated tire temperature [degC] (state x3).
    pressure_pa : float
        Estimated inflation pressure [Pa] (state x4).
    radius_m : float
        Effective rolling radius [m], eq. (12)-(13), from the estimated state.
    crr : float
        Rolling resistance coefficient [-], eq. (5), from the estimated state.
    valid : bool
        False while the estimator has not received the inputs it needs, or has diverged.
    """

    t_s: float
    v_mps: float
    omega_radps: float
    temperature_degc: float
    pressure_pa: float
    radius_m: float
    crr: float
    valid: bool = True
