"""Small immutable records that travel between the stages of tirevs.

All values are SI (or the J1939 unit where the name says so, such as ``degc``) and carry the
time on the bus clock in seconds. A missing measurement is ``nan``, never a made-up number.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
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


def frozen_builder(cls: type) -> Callable[..., object]:
    """A constructor of the frozen slots dataclass ``cls`` taking every field
    positionally: the slots set through their descriptors, not by the generated
    ``__init__``'s ``object.__setattr__`` per field (half its cost; the same instance).
    For the records built at the estimate rate (estimates, the engine's reports and frames)."""
    setters = tuple(getattr(cls, f.name).__set__ for f in dataclasses.fields(cls))
    new = object.__new__
    if len(setters) == 4:
        s0, s1, s2, s3 = setters

        def build4(a0, a1, a2, a3):
            r = new(cls)
            s0(r, a0)
            s1(r, a1)
            s2(r, a2)
            s3(r, a3)
            return r
        return build4
    if len(setters) == 8:
        s0, s1, s2, s3, s4, s5, s6, s7 = setters

        def build8(a0, a1, a2, a3, a4, a5, a6, a7):
            r = new(cls)
            s0(r, a0)
            s1(r, a1)
            s2(r, a2)
            s3(r, a3)
            s4(r, a4)
            s5(r, a5)
            s6(r, a6)
            s7(r, a7)
            return r
        return build8
    if len(setters) == 11:
        s0, s1, s2, s3, s4, s5, s6, s7, s8, s9, s10 = setters

        def build11(a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10):
            r = new(cls)
            s0(r, a0)
            s1(r, a1)
            s2(r, a2)
            s3(r, a3)
            s4(r, a4)
            s5(r, a5)
            s6(r, a6)
            s7(r, a7)
            s8(r, a8)
            s9(r, a9)
            s10(r, a10)
            return r
        return build11
    raise ValueError(f"{cls.__name__}: {len(setters)} fields, no builder")


#: :class:`Estimate` (every field, in order), as the estimators build it
new_estimate = frozen_builder(Estimate)
