"""The paper's physics: the tire and quarter-car model, eqs. (1)-(14), and its parameters.

Pure functions of ``(x, u, params)``, no I/O: :mod:`tirevs.model.equations` holds the
equations, :mod:`tirevs.model.params` the parameters and their packed layout. The names of
both are re-exported here (``from tirevs import model; model.effective_radius(...)``).
"""

from tirevs.model.equations import (
    adhesion,
    crr,
    derivatives,
    drag,
    effective_radius,
    f,
    forces,
    ideal_gas_pressure,
    slip,
    stationary_temperature,
    steady_state,
    time_constant,
)
from tirevs.model.params import (
    BAR_TO_PA,
    FASTMATH,
    I_ALPHA,
    I_AR,
    I_ARMEFF,
    I_BR,
    I_BT,
    I_CF,
    I_CRRS,
    I_CV,
    I_DRAG,
    I_FZ,
    I_J,
    I_LAM0,
    I_M,
    I_MU0,
    I_PNOM,
    I_RL,
    I_SIGMA,
    I_SLIPEFF,
    I_SPEEDK,
    I_TA,
    I_TAU0,
    I_TAUINF,
    I_TAUSIGN,
    I_TB1,
    I_TB2,
    I_TREF,
    I_VFLOOR,
    KMH_PER_MPS,
    N_PARAMS,
    N_STATES,
    STATE_NAMES,
    STATE_UNITS,
    ModelParams,
)

__all__ = [
    "BAR_TO_PA", "FASTMATH", "I_ALPHA", "I_AR", "I_ARMEFF", "I_BR", "I_BT", "I_CF", "I_CRRS",
    "I_CV", "I_DRAG", "I_FZ", "I_J", "I_LAM0", "I_M", "I_MU0", "I_PNOM", "I_RL", "I_SIGMA",
    "I_SLIPEFF", "I_SPEEDK", "I_TA", "I_TAU0", "I_TAUINF", "I_TAUSIGN", "I_TB1", "I_TB2",
    "I_TREF", "I_VFLOOR", "KMH_PER_MPS", "N_PARAMS", "N_STATES", "STATE_NAMES", "STATE_UNITS",
    "ModelParams", "adhesion", "crr", "derivatives", "drag", "effective_radius", "f", "forces",
    "ideal_gas_pressure", "slip", "stationary_temperature", "steady_state", "time_constant",
]
