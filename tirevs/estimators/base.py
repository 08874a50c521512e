"""The estimator interface shared by every estimator: state layout, ``update``, ``run``."""

from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import dataclass
from typing import Any, ClassVar, Sequence

import numpy as np
from numba import njit

from tirevs import model
from tirevs.datatypes import Estimate, Sample, Trajectory, new_estimate
from tirevs.model import BAR_TO_PA, FASTMATH, ModelParams

NAN = math.nan



def layout(name: str, fields: Sequence[tuple[str, int]], base: Any = None) -> Any:
    """The offsets of a flat float64 vector made of named fields of given sizes.

    Returns an instance of a namedtuple class called ``name``: each field's first index,
    after those of ``base`` (a layout this one extends), and ``size``, the length of the
    vector. numba reads a global namedtuple as constants, so compiled code indexes the
    vector by name (``s[HEAD.x + PRESSURE]``) at the cost of a literal.
    """
    names = list(base._fields[:-1]) if base is not None else []
    offsets = list(base[:-1]) if base is not None else []
    at = base.size if base is not None else 0
    for field, size in fields:
        names.append(field)
        offsets.append(at)
        at += size
    return namedtuple(name, names + ["size"])(*offsets, at)


def gain_layout(name: str, names: Sequence[str]) -> Any:
    """The index of each gain in a gains vector (:func:`pack_gains`), in ``names`` order."""
    return layout(name, [(n, 1) for n in names])


def pack_gains(gains: Any, index: Any, t_ambient_degc: float) -> np.ndarray:
    """The gains vector of a gains dataclass in the order of ``index`` (a
    :func:`gain_layout`); the field ``t_ambient_degc`` is the ambient temperature."""
    return np.array([t_ambient_degc if n == "t_ambient_degc" else float(getattr(gains, n))
                     for n in index._fields[:-1]])


#: the head every estimator's state vector starts with: its time [s], the state x =
#: [v, omega, T, P], the measurements held (v, omega, wheel torque u, nan = none yet) and
#: 1.0 once the first sample came
HEAD = layout("StateHead", [("t", 1), ("x", 4), ("v_meas", 1), ("omega_meas", 1),
                            ("u", 1), ("init", 1)])
#: positions in x (``s[HEAD.x + PRESSURE]``)
V, OMEGA, TEMPERATURE, PRESSURE = 0, 1, 2, 3
# Estimator.estimate unpacks the head in this order
assert tuple(HEAD) == (0, 1, 5, 6, 7, 8, 9), HEAD


# The step functions run without numba's reference counting (``_nrt=False``): it costs an
# atomic increment and decrement of every array argument of every compiled call, more than
# the arithmetic of a step. numba compiles a callee with its caller's ``_nrt`` unless the
# callee sets it, and the model's equations compiled without it are a different program to
# LLVM (other inlining, other rounding under fastmath): the steps call them only through
# these two, whose ``_nrt=True`` makes the equations the same machine code whoever compiles
# them first (the plant, the engine's kernel or an estimator).
@njit(cache=True, fastmath=FASTMATH, error_model="numpy", _nrt=True)
def model_derivatives(v, w, temp, p, u, t_ambient_degc, prm):
    """:func:`tirevs.model.derivatives` (eq. (14)) for the steps (see above)."""
    return model.derivatives(v, w, temp, p, u, t_ambient_degc, prm)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", _nrt=True)
def model_radius(p, v, prm):
    """:func:`tirevs.model.effective_radius` (eq. (12)) for the steps (see above)."""
    return model.effective_radius(p, v, prm)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", _nrt=False)
def hold_measurements(s, t_new, v_m, w_m, u_m):
    """Store the newest measurements; return the time since the last update [s].

    The first sample starts the clock (0 is returned); a sample older than the last one
    returns a negative time and the caller ignores it (its values are not held either).
    """
    if s[HEAD.init] == 0.0:
        s[HEAD.t] = t_new
        s[HEAD.init] = 1.0
    dt = t_new - s[HEAD.t]
    if dt < 0.0 or math.isnan(dt):
        return -1.0
    if not math.isnan(u_m):
        s[HEAD.u] = u_m
    if not math.isnan(v_m):
        s[HEAD.v_meas] = v_m
    if not math.isnan(w_m):
        s[HEAD.omega_meas] = w_m
    return dt


def make_batch(step):
    """A compiled loop of ``step`` over a recording, writing x into ``out`` (4 x N)."""
    @njit(cache=False, fastmath=FASTMATH, error_model="numpy")
    def batch(s, prm, g, t, vm, wm, um, out):
        for k in range(t.shape[0]):
            step(s, prm, g, t[k], vm[k], wm[k], um[k])
            for i in range(4):
                out[i, k] = s[HEAD.x + i]
    return batch


#: physical region of the state; outside it (or not finite) an estimator has diverged
P_BOUNDS_BAR = (0.3, 15.0)
T_BOUNDS_DEGC = (-60.0, 200.0)
V_BOUND_MPS = 1e3


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", _nrt=False)
def in_physical_region(s):
    """Whether a state row is inside the physical region (:data:`P_BOUNDS_BAR`,
    :data:`T_BOUNDS_DEGC`, ``|v| < V_BOUND_MPS``); a nan is outside."""
    p = s[HEAD.x + PRESSURE]
    temp = s[HEAD.x + TEMPERATURE]
    v = s[HEAD.x + V]
    return (P_BOUNDS_BAR[0] < p < P_BOUNDS_BAR[1] and T_BOUNDS_DEGC[0] < temp < T_BOUNDS_DEGC[1]
            and -V_BOUND_MPS < v < V_BOUND_MPS)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _radius_crr(temp, p, v, prm):
    """Effective radius (12) and C_rr (5) of one state (one compiled call for both)."""
    return model.effective_radius(p, v, prm), model.crr(temp, p, v, prm)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def derived_outputs(x4, prm, radius_out, crr_out):
    """Effective radius (12) and C_rr (5) along an estimated trajectory (4 x N)."""
    for k in range(x4.shape[1]):
        radius_out[k] = model.effective_radius(x4[3, k], x4[0, k], prm)
        crr_out[k] = model.crr(x4[2, k], x4[3, k], x4[0, k], prm)


@dataclass(frozen=True, slots=True)
class EstimatorResult(Trajectory):
    """An estimator's trajectory over a recording: states and derived outputs (arrays)."""


@dataclass(frozen=True, slots=True)
class InitialGuess:
    """Estimator state at its first sample (section IV: [15 30 27 7.4])."""

    v_mps: float = 15.0
    omega_radps: float = 30.0
    temperature_degc: float = 27.0
    pressure_bar: float = 7.4

    def as_array(self) -> np.ndarray:
        return np.array([self.v_mps, self.omega_radps, self.temperature_degc, self.pressure_bar])


class Estimator:
    """Base of the estimators: holds the compiled state and implements the interface.

    Parameters
    ----------
    params : ModelParams
        The truck the estimator assumes (its own model, which may differ from the plant).
    gains : dataclass
        The estimator's gains (:class:`SmoGains` or :class:`EkfGains`).
    initial : InitialGuess
        State at the first sample.
    t_ambient_degc : float
        Ambient temperature [degC] used in eq. (11).
    """

    name: ClassVar[str]
    gains_type: ClassVar[type]
    #: the compiled step and its batch loop (set by each estimator, as staticmethods)
    _kernel: ClassVar[Any]
    _batch_kernel: ClassVar[Any]
    _n_state: ClassVar[int] = HEAD.size

    def __init__(self, params: ModelParams | None = None, gains: Any = None,
                 initial: InitialGuess | None = None, t_ambient_degc: float = 25.0) -> None:
        self.params = params if params is not None else ModelParams()
        self.gains = gains if gains is not None else self.default_gains()
        if not isinstance(self.gains, self.gains_type):
            raise TypeError(f"{self.name} needs {self.gains_type.__name__}")
        self.initial = initial if initial is not None else InitialGuess()
        self.t_ambient_degc = float(t_ambient_degc)
        self._prm = self.params.to_array()
        self._g = self.gains.as_array(self.t_ambient_degc)
        self.reset()

    @classmethod
    def default_gains(cls) -> Any:
        return cls.gains_type()

    def reset(self, initial: InitialGuess | None = None, *,
              sd_temperature_degc: float | None = None,
              sd_pressure_bar: float | None = None) -> None:
        """Forget everything: back to the initial guess, waiting for the first sample.

        ``sd_*`` give the uncertainty of the initial temperature and pressure to estimators
        that keep one (a resumed checkpoint); the others ignore them.
        """
        if initial is not None:
            self.initial = initial
        s = np.zeros(self._n_state)
        s[HEAD.x:HEAD.x + 4] = self.initial.as_array()
        s[HEAD.v_meas] = s[HEAD.omega_meas] = s[HEAD.u] = NAN
        if getattr(self, "_s", None) is not None:
            self._s[:] = s  # in place: the state may be a row of a caller's array (bind)
        else:
            self._s = s

    def bind(self, row: np.ndarray) -> None:
        """Keep the state in ``row`` (one row of a 2-D array shared by several estimators of
        the same kind, stepped together by the engine: tirevs.engine.kernel.step_rows)."""
        row[:] = self._s
        self._s = row

    @property
    def n_state(self) -> int:
        return self._n_state

    @property
    def state(self) -> np.ndarray:
        """Current ``[v, omega, T, P]`` (a copy)."""
        return self._s[HEAD.x:HEAD.x + 4].copy()

    @property
    def time_s(self) -> float:
        return float(self._s[HEAD.t])

    def input_torque(self) -> float:
        """The wheel torque [N m] of its last inputs, held as the step holds it (nan: none)."""
        return float(self._s[HEAD.u])

    def pressure_sd_bar(self) -> float:
        """Standard deviation of the pressure estimate [bar] if the estimator has one."""
        return NAN

    def temperature_sd_degc(self) -> float:
        """Standard deviation of the temperature estimate [degC] if the estimator has one."""
        return NAN

    def _step(self, t: float, v: float, w: float, u: float) -> None:
        self._kernel(self._s, self._prm, self._g, t, v, w, u)

    def _batch(self, t, vm, wm, um, out) -> None:
        self._batch_kernel(self._s, self._prm, self._g, t, vm, wm, um, out)

    def kernel(self) -> tuple:
        """``(step, state, params, gains)`` for hot loops: ``step(state, params, gains, t,
        v, omega, u)`` is :meth:`update` without the Python wrapper (nan = not measured).
        The state array is replaced by :meth:`reset`: fetch the tuple again after one."""
        return self._kernel, self._s, self._prm, self._g

    def update(self, sample: Sample) -> Estimate:
        """Integrate to ``sample.t_s`` and apply its measurements; return the estimate.

        A sample older than the last one is ignored (the estimate is returned unchanged).
        Missing values (``nan``) keep the last known value of that signal.
        """
        self._step(sample.t_s, sample.v_mps, sample.omega_radps, sample.torque_nm)
        return self.estimate()

    def estimate(self) -> Estimate:
        """The current estimate, with radius (12) and C_rr (5) from the estimated state."""
        # unpacked in the head's order (checked below HEAD): once per published estimate
        t, v, w, temp, p, _, _, u, init = self._s[:HEAD.size].tolist()
        finite = abs(v) < math.inf and abs(w) < math.inf and abs(temp) < math.inf and \
            abs(p) < math.inf
        if finite:
            radius, c = _radius_crr(temp, p, v, self._prm)
        else:
            radius = c = NAN
        return new_estimate(t, v, w, temp, p * BAR_TO_PA, radius, c,
                            finite and init == 1.0 and u == u)

    def run(self, t: np.ndarray, v_meas: np.ndarray, omega_meas: np.ndarray,
            torque: np.ndarray) -> EstimatorResult:
        """Feed a whole recording through :meth:`update`'s compiled step, in order."""
        t = np.ascontiguousarray(t, dtype=float)
        out = np.empty((4, t.shape[0]))
        self._batch(t, np.ascontiguousarray(v_meas, dtype=float),
                    np.ascontiguousarray(omega_meas, dtype=float),
                    np.ascontiguousarray(torque, dtype=float), out)
        radius = np.empty(t.shape[0])
        c = np.empty(t.shape[0])
        derived_outputs(out, self._prm, radius, c)
        return EstimatorResult(t, out[0], out[1], out[2], out[3], radius, c)

