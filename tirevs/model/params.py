"""The model's parameters (Tables I and II and the paper's open points) and their packed layout.

Parameters travel as a float64 vector (``ModelParams.to_array()``) indexed by the ``I_*``
constants below, so that numba-compiled code can read them without Python objects.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import numpy as np

__all__ = [
    "BAR_TO_PA",
    "FASTMATH",
    "KMH_PER_MPS",
    "N_PARAMS",
    "N_STATES",
    "STATE_NAMES",
    "STATE_UNITS",
    "ModelParams",
    # the layout of the packed vector
    "I_J",
    "I_RL",
    "I_M",
    "I_MU0",
    "I_LAM0",
    "I_DRAG",
    "I_CF",
    "I_FZ",
    "I_AR",
    "I_BR",
    "I_TAU0",
    "I_TAUINF",
    "I_SIGMA",
    "I_CRRS",
    "I_BT",
    "I_CV",
    "I_TA",
    "I_TB1",
    "I_TB2",
    "I_SPEEDK",
    "I_ALPHA",
    "I_PNOM",
    "I_TREF",
    "I_TAUSIGN",
    "I_SLIPEFF",
    "I_ARMEFF",
    "I_VFLOOR",
]

#: LLVM fast-math flags for the compiled code: everything but "no NaNs" and "no infinities",
#: since a missing measurement is NaN and must stay testable with ``math.isnan``.
FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}

#: the state x = [v, omega, T, P] of eq. (14), in the paper's units
STATE_NAMES: tuple[str, ...] = ("v", "omega", "T", "P")
STATE_UNITS: tuple[str, ...] = ("m/s", "rad/s", "degC", "bar")
N_STATES = 4

BAR_TO_PA = 1.0e5
KMH_PER_MPS = 3.6


@dataclass(frozen=True, slots=True)
class ModelParams:
    """Parameters of the model; Table I, Table II and the paper's open points.

    The YAML keys of ``configs/paper-truck.yaml`` are these field names. See
    docs/reproduction.md for the reasoning behind every open point.
    """

    # Table I
    wheel_inertia_kgm2: float = 15.0
    loaded_radius_m: float = 0.48
    quarter_car_mass_kg: float = 5200.0
    max_adhesion: float = 0.9
    optimal_slip: float = 0.25
    frontal_area_m2: float = 0.425
    drag_coefficient: float = 0.25
    air_density_kgpm3: float = 1.205
    shaft_viscosity_nms: float = 0.085
    gravity_mps2: float = 9.81
    # Table II
    radius_pressure_pct_per_pct: float = 0.3
    radius_speed_pct_per_speed: float = 0.04
    tau0_s: float = 3818.0
    tau_inf_s: float = 864.0
    tau_speed_scale: float = 2.45
    crr_static_permille: float = 5.66
    crr_temp_permille_per_degc: float = -0.01327
    crr_speed_permille_per_speed2: float = 3.519e-5
    tsc_a_degc_per_speed2: float = -0.0045
    tsc_b1_degc_per_n_speed: float = 1.025e-5
    tsc_b2_degc_per_speed: float = 0.6013
    # open points
    empirical_speed_unit: str = "kmh"
    crr_pressure_exponent: float = -0.4
    nominal_pressure_bar: float = 8.2
    crr_reference_temp_degc: float = 25.0
    normal_force_n: float | None = None
    tau_sign: float = 1.0
    slip_radius: str = "effective"
    torque_arm_radius: str = "effective"
    slip_speed_floor_mps: float = 0.5

    def __post_init__(self) -> None:
        if self.empirical_speed_unit not in ("kmh", "mps"):
            raise ValueError("empirical_speed_unit must be 'kmh' or 'mps'")
        for key in ("slip_radius", "torque_arm_radius"):
            if getattr(self, key) not in ("effective", "loaded"):
                raise ValueError(f"{key} must be 'effective' or 'loaded'")
        if self.tau_sign not in (1.0, -1.0):
            raise ValueError("tau_sign must be 1 or -1")
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"{f.name} must be finite")
        for key in ("wheel_inertia_kgm2", "loaded_radius_m", "quarter_car_mass_kg",
                    "optimal_slip", "nominal_pressure_bar", "tau_speed_scale", "gravity_mps2"):
            if getattr(self, key) <= 0.0:
                raise ValueError(f"{key} must be > 0")

    @property
    def fz_n(self) -> float:
        """Normal force F_z [N] on the quarter car's wheel."""
        if self.normal_force_n is not None:
            return float(self.normal_force_n)
        return self.quarter_car_mass_kg * self.gravity_mps2

    def replace(self, **changes: Any) -> "ModelParams":
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def to_array(self) -> np.ndarray:
        """Pack into the float64 vector the compiled functions read (``I_*`` layout)."""
        a = np.zeros(N_PARAMS)
        a[I_J] = self.wheel_inertia_kgm2
        a[I_RL] = self.loaded_radius_m
        a[I_M] = self.quarter_car_mass_kg
        a[I_MU0] = self.max_adhesion
        a[I_LAM0] = self.optimal_slip
        a[I_DRAG] = 0.5 * self.air_density_kgpm3 * self.frontal_area_m2 * self.drag_coefficient
        a[I_CF] = self.shaft_viscosity_nms
        a[I_FZ] = self.fz_n
        a[I_AR] = self.radius_pressure_pct_per_pct
        a[I_BR] = self.radius_speed_pct_per_speed
        a[I_TAU0] = self.tau0_s
        a[I_TAUINF] = self.tau_inf_s
        a[I_SIGMA] = self.tau_speed_scale
        a[I_CRRS] = self.crr_static_permille * 1e-3
        a[I_BT] = self.crr_temp_permille_per_degc * 1e-3
        a[I_CV] = self.crr_speed_permille_per_speed2 * 1e-3
        a[I_TA] = self.tsc_a_degc_per_speed2
        a[I_TB1] = self.tsc_b1_degc_per_n_speed
        a[I_TB2] = self.tsc_b2_degc_per_speed
        a[I_SPEEDK] = KMH_PER_MPS if self.empirical_speed_unit == "kmh" else 1.0
        a[I_ALPHA] = self.crr_pressure_exponent
        a[I_PNOM] = self.nominal_pressure_bar
        a[I_TREF] = self.crr_reference_temp_degc
        a[I_TAUSIGN] = self.tau_sign
        a[I_SLIPEFF] = 1.0 if self.slip_radius == "effective" else 0.0
        a[I_ARMEFF] = 1.0 if self.torque_arm_radius == "effective" else 0.0
        a[I_VFLOOR] = self.slip_speed_floor_mps
        return a


# Layout of the packed parameter vector.
(I_J, I_RL, I_M, I_MU0, I_LAM0, I_DRAG, I_CF, I_FZ, I_AR, I_BR, I_TAU0, I_TAUINF, I_SIGMA,
 I_CRRS, I_BT, I_CV, I_TA, I_TB1, I_TB2, I_SPEEDK, I_ALPHA, I_PNOM, I_TREF, I_TAUSIGN,
 I_SLIPEFF, I_ARMEFF, I_VFLOOR) = range(27)
N_PARAMS = 27
