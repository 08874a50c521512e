"""Local observability of the model (14) along a trajectory: the rank test of eqs. (15)-(17).

System (15) is the model (14) with the pressure held, ``y = [v, omega]``; eq. (16) stacks the
outputs and their Lie derivatives, and eq. (17) asks for ``rank dQ/dx = 4``. The model is
restated in sympy for its regular region; docs/architecture.md ("paper/") says how, and what
the numbers mean.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import sympy as sp

from tirevs import model
from tirevs.model import N_STATES, STATE_NAMES, STATE_UNITS, ModelParams
from tirevs.sim import SimResult

#: number of outputs p and of stacked blocks n in eq. (16)
N_OUTPUTS = 2
N_ROWS = N_OUTPUTS * N_STATES
#: names of the rows of Q, eq. (16)
ROW_NAMES: tuple[str, ...] = tuple(
    f"{'' if k == 0 else 'L_f' + ('^' + str(k) if k > 1 else '') + ' '}{name}"
    for k in range(N_STATES) for name in STATE_NAMES[:N_OUTPUTS])


@dataclass(frozen=True, eq=False)
class ObservabilityModel:
    """The symbolic system (15) for one parameter set, and its compiled evaluators.

    Attributes
    ----------
    params : ModelParams
        The parameters whose numbers are substituted.
    symbols : tuple of sympy.Symbol
        ``(v, omega, T, P, u, t_ambient)``: states [m/s, rad/s, degC, bar], torque [N m],
        ambient temperature [degC].
    f : sympy.ImmutableMatrix
        ``x_dot = f(x, u)`` (4 x 1), eq. (14) with ``eta = 0``, regular region.
    h : sympy.ImmutableMatrix
        ``y = h(x) = [v, omega]`` (2 x 1).
    q : sympy.ImmutableMatrix
        ``Q = [h; L_f h; L_f^2 h; L_f^3 h]`` (8 x 1), eq. (16).
    dq_dx : sympy.ImmutableMatrix
        Its Jacobian (8 x 4), the matrix of eq. (17).
    """

    params: ModelParams
    symbols: tuple[sp.Symbol, ...]
    f: sp.ImmutableMatrix
    h: sp.ImmutableMatrix
    q: sp.ImmutableMatrix
    dq_dx: sp.ImmutableMatrix
    _f_num: Callable[..., Any]
    _dq_num: Callable[..., Any]

    def rhs(self, x: np.ndarray, u: np.ndarray | float,
            t_ambient_degc: np.ndarray | float = 25.0) -> np.ndarray:
        """Evaluate the symbolic ``f`` at points ``x`` (shape (N, 4) or (4,)).

        Returns an array of shape (N, 4) (or (4,)) [m/s^2, rad/s^2, degC/s, bar/s].
        """
        return self._evaluate(self._f_num, x, u, t_ambient_degc, (N_STATES,))

    def jacobian(self, x: np.ndarray, u: np.ndarray | float,
                 t_ambient_degc: np.ndarray | float = 25.0) -> np.ndarray:
        """Evaluate ``dQ/dx`` of eq. (17) at points ``x`` (shape (N, 4) or (4,)).

        Returns an array of shape (N, 8, 4) (or (8, 4)); row ``2k + i`` is the gradient of
        ``L_f^k h_i``, in the units of ``d(L_f^k h_i) / dx_j`` (SI, degC, bar).
        """
        return self._evaluate(self._dq_num, x, u, t_ambient_degc, (N_ROWS, N_STATES))

    def _evaluate(self, fn: Callable[..., Any], x: np.ndarray, u: np.ndarray | float,
                  t_amb: np.ndarray | float, shape: tuple[int, ...]) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        single = x.ndim == 1
        xs = np.atleast_2d(x)
        n = xs.shape[0]
        args = [xs[:, j] for j in range(N_STATES)]
        args += [np.broadcast_to(np.asarray(u, dtype=float), (n,)),
                 np.broadcast_to(np.asarray(t_amb, dtype=float), (n,))]
        # constant entries (0, 1) come back as scalars: broadcast before stacking
        flat = [np.broadcast_to(np.asarray(e, dtype=float), (n,)) for e in fn(*args)]
        out = np.stack(flat, axis=-1).reshape((n,) + shape)
        return out[0] if single else out


def symbolic_system(params: ModelParams) -> tuple[tuple[sp.Symbol, ...], sp.ImmutableMatrix,
                                                   sp.ImmutableMatrix]:
    """Restate eqs. (1)-(14) in sympy for the regular region, with ``params`` substituted.

    Returns ``(symbols, f, h)``: ``symbols = (v, omega, T, P, u, t_ambient)``, ``f`` the
    4 x 1 right-hand side (``eta = 0``) and ``h = [v, omega]``. Mirrors
    :func:`tirevs.model.derivatives` term by term; :func:`compare_with_model` checks it.
    """
    a = params.to_array()
    v, w, temp, p, u, t_amb = sp.symbols("v omega T P u T_amb", real=True)

    def c(index: int) -> sp.Float:
        return sp.Float(float(a[index]))

    k = c(model.I_SPEEDK)
    vs = v * k  # speed in the empirical unit of (5), (10)-(12)
    # eqs. (12)-(13)
    dp_pct = 100 * (p - c(model.I_PNOM)) / c(model.I_PNOM)
    radius = c(model.I_RL) * (1 + sp.Rational(1, 100) * (c(model.I_AR) * dp_pct
                                                          + c(model.I_BR) * vs))
    r_slip = radius if params.slip_radius == "effective" else c(model.I_RL)
    arm = radius if params.torque_arm_radius == "effective" else c(model.I_RL)
    # eqs. (1)-(3); R omega above the floor, so no max() in the denominator
    lam = (r_slip * w - v) / (r_slip * w)
    lam0 = c(model.I_LAM0)
    fx = c(model.I_FZ) * 2 * c(model.I_MU0) * lam0 * lam / (lam0 ** 2 + lam ** 2)
    # eq. (7) with v > 0
    fd = c(model.I_DRAG) * v ** 2
    # eqs. (4)-(5)
    crr = (p / c(model.I_PNOM)) ** c(model.I_ALPHA) * (
        c(model.I_CRRS) + c(model.I_BT) * (temp - c(model.I_TREF)) + c(model.I_CV) * vs ** 2)
    frr = c(model.I_FZ) * crr
    # eqs. (10)-(11) with v > 0
    tau = c(model.I_TAUINF) + c(model.I_TAUSIGN) * (c(model.I_TAU0) - c(model.I_TAUINF)) * sp.exp(
        -vs / c(model.I_SIGMA))
    t_sc = c(model.I_TA) * vs ** 2 + (c(model.I_TB1) * c(model.I_FZ) + c(model.I_TB2)) * vs + t_amb
    # eq. (14), eta = 0
    f = sp.ImmutableMatrix([
        (fx - fd - frr) / c(model.I_M),
        (u - fx * arm - c(model.I_CF) * w) / c(model.I_J),
        (t_sc - temp) / tau,
        sp.Integer(0),
    ])
    h = sp.ImmutableMatrix([v, w])
    return (v, w, temp, p, u, t_amb), f, h


def lie_stack(f: sp.ImmutableMatrix, h: sp.ImmutableMatrix,
              states: Sequence[sp.Symbol]) -> sp.ImmutableMatrix:
    """``Q = [h; L_f h; ...; L_f^{n-1} h]`` of eq. (16), ``L_f phi = (d phi / dx) f``."""
    rows = list(h)
    current = list(h)
    terms = [(xj, fj) for xj, fj in zip(states, f) if fj != 0]
    for _ in range(len(states) - 1):
        current = [sp.Add(*[sp.diff(phi, xj) * fj for xj, fj in terms]) for phi in current]
        rows.extend(current)
    return sp.ImmutableMatrix(rows)


@functools.lru_cache(maxsize=8)
def build_observability_model(params: ModelParams) -> ObservabilityModel:
    """Build ``f``, ``Q`` and ``dQ/dx`` symbolically and lambdify them (about 3 s; cached)."""
    symbols, f, h = symbolic_system(params)
    states = symbols[:N_STATES]
    q = lie_stack(f, h, states)
    dq_dx = sp.ImmutableMatrix(N_ROWS, N_STATES,
                               [sp.diff(qi, xj) for qi in q for xj in states])
    f_num = sp.lambdify(symbols, list(f), modules="numpy", cse=True)
    dq_num = sp.lambdify(symbols, list(dq_dx), modules="numpy", cse=True)
    return ObservabilityModel(params, symbols, f, h, q, dq_dx, f_num, dq_num)


def regular_points(params: ModelParams, x: np.ndarray) -> np.ndarray:
    """Which points (rows of ``x``, shape (N, 4)) lie in the region the symbolic model covers.

    ``v > 0``, ``R_slip omega`` above ``slip_speed_floor_mps`` and ``P / P_nom >= 1e-3``
    (the floors of :func:`tirevs.model.slip` and :func:`tirevs.model.crr`).
    """
    prm = params.to_array()
    x = np.atleast_2d(np.asarray(x, dtype=float))
    v, w, p = x[:, 0], x[:, 1], x[:, 3]
    radius = prm[model.I_RL] * (1.0 + 0.01 * (prm[model.I_AR] * 100.0 * (p - prm[model.I_PNOM])
                                              / prm[model.I_PNOM]
                                              + prm[model.I_BR] * v * prm[model.I_SPEEDK]))
    r_slip = radius if params.slip_radius == "effective" else prm[model.I_RL]
    return (v > 0.0) & (r_slip * w > prm[model.I_VFLOOR]) & (p / prm[model.I_PNOM] >= 1e-3)


def _model_rhs(prm: np.ndarray, x: np.ndarray, u: np.ndarray, t_amb: np.ndarray) -> np.ndarray:
    out = np.empty((x.shape[0], 3))
    for i in range(x.shape[0]):
        out[i] = model.derivatives(float(x[i, 0]), float(x[i, 1]), float(x[i, 2]),
                                   float(x[i, 3]), float(u[i]), float(t_amb[i]), prm)
    return out


def _points(x: np.ndarray, u: np.ndarray | float,
            t_amb: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    xs = np.atleast_2d(np.asarray(x, dtype=float))
    n = xs.shape[0]
    return (xs, np.broadcast_to(np.asarray(u, dtype=float), (n,)),
            np.broadcast_to(np.asarray(t_amb, dtype=float), (n,)))


def compare_with_model(params: ModelParams, x: np.ndarray, u: np.ndarray | float,
                       t_ambient_degc: np.ndarray | float = 25.0
                       ) -> tuple[np.ndarray, np.ndarray]:
    """The symbolic ``f`` next to :func:`tirevs.model.derivatives` at the same points.

    Parameters
    ----------
    params : ModelParams
    x : array_like, shape (N, 4)
        States ``[v, omega, T, P]`` [m/s, rad/s, degC, bar]; should be regular points
        (:func:`regular_points`), where the two must agree.
    u : float or array_like, shape (N,)
        Wheel torque [N m].
    t_ambient_degc : float or array_like, shape (N,)
        Ambient temperature [degC].

    Returns
    -------
    symbolic, compiled : ndarray, shape (N, 3)
        ``(v_dot, omega_dot, T_dot)`` [m/s^2, rad/s^2, degC/s] from both.
    """
    xs, us, ts = _points(x, u, t_ambient_degc)
    # only f is needed: lambdify it alone rather than build (and cache) the whole Q
    symbols, f, _ = symbolic_system(params)
    f_num = sp.lambdify(symbols, list(f), modules="numpy")
    sym = np.column_stack([np.broadcast_to(np.asarray(e, dtype=float), (len(xs),))
                           for e in f_num(*xs.T, us, ts)])[:, :3]
    return sym, _model_rhs(params.to_array(), xs, us, ts)


def finite_difference_lie_rows(params: ModelParams, x: np.ndarray, u: np.ndarray | float,
                               t_ambient_degc: np.ndarray | float = 25.0,
                               rel_step: float = 1e-6,
                               steps: Sequence[float] | None = None) -> np.ndarray:
    """Rows 3-4 of ``dQ/dx`` (the gradients of ``L_f h = [v_dot, omega_dot]``) by central
    differences of :func:`tirevs.model.derivatives`.

    The step for state ``j`` is ``steps[j]`` [m/s, rad/s, degC, bar] if given, else
    ``rel_step * max(|x_j|, 1)``. Returns shape (N, 2, 4), to be compared with
    ``build_observability_model(params).jacobian(x, u)[:, 2:4, :]``.
    """
    xs, us, ts = _points(x, u, t_ambient_degc)
    prm = params.to_array()
    out = np.empty((xs.shape[0], N_OUTPUTS, N_STATES))
    for j in range(N_STATES):
        step = (rel_step * np.maximum(np.abs(xs[:, j]), 1.0) if steps is None
                else np.full(xs.shape[0], float(steps[j])))
        xp = xs.copy()
        xm = xs.copy()
        xp[:, j] += step
        xm[:, j] -= step
        diff = _model_rhs(prm, xp, us, ts) - _model_rhs(prm, xm, us, ts)
        out[:, :, j] = diff[:, :N_OUTPUTS] / (2.0 * step[:, None])
    return out


@dataclass(frozen=True, eq=False)
class ObservabilityReport:
    """The rank test (17) at points of a trajectory.

    Scaling (the ``*_scaled`` fields): with ``D = diag(state_scale)`` the columns are scaled,
    ``J D``, so that a column is the change of ``Q`` per *relative* change of one state; then
    every row of ``J D`` is divided by its Euclidean norm (row equilibration), which makes
    the result independent of the units and of the time scale of each output derivative.
    The *value* of ``L_f^k h`` cannot serve as the row scale because it is about zero on a
    steady drive; the row norm is the magnitude of that output derivative's response to a
    unit relative change of the state. Row equilibration is the usual choice (for a square
    matrix van der Sluis' theorem puts it within ``sqrt(n)`` of the best row scaling). A zero
    row (none occurs in the regular region) is left unscaled.

    Rank (both raw and scaled): ``numpy.linalg.matrix_rank`` with tolerance
    ``rank_rtol * s_max`` on that matrix's largest singular value; the default ``rank_rtol``
    is numpy's own, ``max(8, 4) * eps`` (about 1.8e-15), i.e. rank in floating point.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Time of each point [s] (the sample nearest to an even grid over the record).
    x : ndarray, shape (N, 4)
        Plant state ``[v, omega, T, P]`` there [m/s, rad/s, degC, bar].
    u : ndarray, shape (N,)
        Plant torque there [N m].
    t_ambient_degc : float
        Ambient temperature [degC] used in eq. (11).
    regular : ndarray of bool, shape (N,)
        Whether the point lies in the region the symbolic model covers (:func:`regular_points`);
        the other fields are NaN (rank -1) where it does not, and the summary ignores them.
    jacobian : ndarray, shape (N, 8, 4)
        ``dQ/dx`` of eq. (17), raw units.
    state_scale : ndarray, shape (4,)
        Column scale ``[v, omega, T, P]`` [m/s, rad/s, degC, bar].
    rank_rtol : float
        Relative rank tolerance used.
    rank, rank_scaled : ndarray of int, shape (N,)
    singular_values, singular_values_scaled : ndarray, shape (N, 4)
        Descending.
    cond, cond_scaled : ndarray, shape (N,)
        ``s_max / s_min`` (inf where ``s_min = 0``).
    weakest, weakest_scaled : ndarray, shape (N, 4)
        Right singular vector of the smallest singular value (unit norm, signed so that its
        largest component is positive): the state direction the outputs see least; the scaled
        one is in relative state changes ``dx_j / state_scale_j``.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    t_ambient_degc: float
    regular: np.ndarray
    jacobian: np.ndarray
    state_scale: np.ndarray
    rank_rtol: float
    rank: np.ndarray
    rank_scaled: np.ndarray
    singular_values: np.ndarray
    singular_values_scaled: np.ndarray
    cond: np.ndarray
    cond_scaled: np.ndarray
    weakest: np.ndarray
    weakest_scaled: np.ndarray

    @property
    def weakest_state(self) -> np.ndarray:
        """Index of the state that dominates ``weakest_scaled`` at each point (-1 if irregular)."""
        idx = np.argmax(np.abs(np.nan_to_num(self.weakest_scaled)), axis=1)
        return np.where(self.regular, idx, -1)

    def summary(self) -> dict[str, Any]:
        """Min/median/max of the ranks and condition numbers over the regular points."""
        ok = self.regular
        out: dict[str, Any] = {"n_points": len(self.t), "n_regular": int(ok.sum()),
                               "t_ambient_degc": self.t_ambient_degc,
                               "state_scale": [float(s) for s in self.state_scale],
                               "rank_rtol": self.rank_rtol}
        if not ok.any():
            return out
        for name in ("rank", "rank_scaled"):
            r = getattr(self, name)[ok]
            out[f"{name}_min"] = int(r.min())
            out[f"{name}_median"] = float(np.median(r))
            out[f"{name}_max"] = int(r.max())
            out[f"full_{name}_fraction"] = float(np.mean(r == N_STATES))
        for name in ("cond", "cond_scaled"):
            c = getattr(self, name)[ok]
            out[f"{name}_min"] = float(c.min())
            out[f"{name}_median"] = float(np.median(c))
            out[f"{name}_max"] = float(c.max())
        counts = np.bincount(self.weakest_state[ok], minlength=N_STATES)
        out["weakest_state"] = STATE_NAMES[int(np.argmax(counts))]
        out["weakest_state_fraction"] = float(counts.max() / ok.sum())
        out["weakest_scaled_median"] = [float(c) for c in np.median(self.weakest_scaled[ok],
                                                                      axis=0)]
        return out

    def format_table(self, max_rows: int | None = 20) -> str:
        """A plain-text table (evenly thinned to ``max_rows`` rows; None = all) and summary."""
        n = len(self.t)
        rows = np.arange(n) if max_rows is None or max_rows >= n else np.unique(
            np.linspace(0, n - 1, max(max_rows, 1)).round().astype(int))
        scale = ", ".join(f"{n_}={s:.4g} {un}" for n_, s, un in
                          zip(STATE_NAMES, self.state_scale, STATE_UNITS))
        weak_head = " ".join(f"{n_:>7}" for n_ in STATE_NAMES)
        lines = [
            ("Local observability rank test, eqs. (15)-(17): y = [v, omega], Q = [h; L_f h; "
            "L_f^2 h; L_f^3 h]"),
            (f"scaled: columns by ({scale}), rows to unit norm; rank tolerance "
            f"{self.rank_rtol:.3g} * s_max"),
            "",
            (f"{'t_s':>8} {'v':>7} {'omega':>7} {'T':>7} {'P':>6} {'u_Nm':>8} {'rank':>4} "
            f"{'cond':>9} {'cond_sc':>9} {'s_min_sc':>9}  weakest (scaled): {weak_head}"),
        ]
        for i in rows:
            if not self.regular[i]:
                lines.append(f"{self.t[i]:8.2f}  (outside the regular region)")
                continue
            weak = " ".join(f"{c:+7.4f}" for c in self.weakest_scaled[i])
            lines.append(
                f"{self.t[i]:8.2f} {self.x[i, 0]:7.3f} {self.x[i, 1]:7.3f} {self.x[i, 2]:7.3f} "
                f"{self.x[i, 3]:6.3f} {self.u[i]:8.1f} {self.rank[i]:4d} {self.cond[i]:9.3e} "
                f"{self.cond_scaled[i]:9.3e} {self.singular_values_scaled[i, -1]:9.3e}"
                f"{'':20}{weak}")
        s = self.summary()
        lines.append("")
        if "rank_min" not in s:
            lines.append(f"no regular point among {s['n_points']}")
            return "\n".join(lines)
        lines += [
            (f"points: {s['n_points']} ({s['n_regular']} regular); rank min/median/max "
            f"{s['rank_min']}/{s['rank_median']:g}/{s['rank_max']}, full rank at "
            f"{100 * s['full_rank_fraction']:.1f} % (scaled: "
            f"{100 * s['full_rank_scaled_fraction']:.1f} %)"),
            (f"condition number raw min/median/max {s['cond_min']:.3e}/{s['cond_median']:.3e}/"
            f"{s['cond_max']:.3e}"),
            (f"condition number scaled min/median/max {s['cond_scaled_min']:.3e}/"
            f"{s['cond_scaled_median']:.3e}/{s['cond_scaled_max']:.3e}"),
            (f"weakest direction: {s['weakest_state']} at "
            f"{100 * s['weakest_state_fraction']:.1f} % of the points"),
        ]
        return "\n".join(lines)


def _sign_fix(vec: np.ndarray) -> np.ndarray:
    k = np.argmax(np.abs(vec), axis=1)
    sign = np.sign(vec[np.arange(len(vec)), k])
    return vec * np.where(sign == 0, 1.0, sign)[:, None]


def _svd_stats(mats: np.ndarray, tol_rel: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    _, s, vt = np.linalg.svd(mats)
    with np.errstate(divide="ignore", invalid="ignore"):
        cond = np.where(s[:, -1] > 0.0, s[:, 0] / s[:, -1], math.inf)
    rank = np.array([np.linalg.matrix_rank(m, tol=tol_rel * si[0]) for m, si in zip(mats, s)],
                    dtype=int)
    return rank, s, cond, _sign_fix(vt[:, -1, :])


def observability_at(params: ModelParams, x: np.ndarray, u: np.ndarray | float,
                     t_ambient_degc: float = 25.0, *, t: np.ndarray | None = None,
                     state_scale: Sequence[float] | None = None,
                     rank_rtol: float | None = None) -> ObservabilityReport:
    """The rank test (17) at given points.

    Parameters
    ----------
    params : ModelParams
        Parameters of the model (14) whose observability is tested.
    x : array_like, shape (N, 4)
        States ``[v, omega, T, P]`` [m/s, rad/s, degC, bar].
    u : float or array_like, shape (N,)
        Wheel torque ``u*`` [N m] at each point.
    t_ambient_degc : float
        Ambient temperature [degC] of eq. (11).
    t : array_like, shape (N,), optional
        Time stamps [s] to carry in the report (default: the point index).
    state_scale : sequence of 4 floats, optional
        Column scale ``[v, omega, T, P]`` [m/s, rad/s, degC, bar]; default the median of
        ``|x_j|`` over the regular points (1 where that is 0). T is in degC, so its default
        scale depends on the temperature's origin; pass e.g. the accuracy you need instead.
    rank_rtol : float, optional
        Relative rank tolerance (default numpy's ``8 * eps``).
    """
    xs, us, _ = _points(x, u, t_ambient_degc)
    n = xs.shape[0]
    tt = np.arange(n, dtype=float) if t is None else np.asarray(t, dtype=float)
    regular = regular_points(params, xs)
    rtol = float(max(N_ROWS, N_STATES) * np.finfo(float).eps) if rank_rtol is None \
        else float(rank_rtol)
    if state_scale is None:
        med = np.median(np.abs(xs[regular]), axis=0) if regular.any() else np.ones(N_STATES)
        scale = np.where(med > 0.0, med, 1.0)
    else:
        scale = np.array(state_scale, dtype=float)
        if scale.shape != (N_STATES,) or not np.all(scale > 0.0):
            raise ValueError("state_scale must be 4 positive numbers")

    jac = np.full((n, N_ROWS, N_STATES), np.nan)
    rank = np.full(n, -1, dtype=int)
    rank_sc = np.full(n, -1, dtype=int)
    sv = np.full((n, N_STATES), np.nan)
    sv_sc = np.full((n, N_STATES), np.nan)
    cond = np.full(n, np.nan)
    cond_sc = np.full(n, np.nan)
    weak = np.full((n, N_STATES), np.nan)
    weak_sc = np.full((n, N_STATES), np.nan)
    if regular.any():
        obs = build_observability_model(params)
        j = obs.jacobian(xs[regular], us[regular], t_ambient_degc)
        jac[regular] = j
        js = j * scale[None, None, :]
        norms = np.linalg.norm(js, axis=2, keepdims=True)
        js = js / np.where(norms > 0.0, norms, 1.0)
        rank[regular], sv[regular], cond[regular], weak[regular] = _svd_stats(j, rtol)
        rank_sc[regular], sv_sc[regular], cond_sc[regular], weak_sc[regular] = _svd_stats(
            js, rtol)
    arrays = [tt.copy(), xs.copy(), np.array(us, dtype=float), regular, jac, scale, rank,
              rank_sc, sv, sv_sc, cond, cond_sc, weak, weak_sc]
    for a in arrays:
        a.flags.writeable = False
    (tt, xs, us, regular, jac, scale, rank, rank_sc, sv, sv_sc, cond, cond_sc, weak,
     weak_sc) = arrays
    return ObservabilityReport(tt, xs, us, float(t_ambient_degc), regular, jac, scale, rtol,
                               rank, rank_sc, sv, sv_sc, cond, cond_sc, weak, weak_sc)


def observability_along(result: SimResult, params: ModelParams, n_points: int = 200,
                        t_ambient_degc: float = 25.0, *,
                        state_scale: Sequence[float] | None = None,
                        rank_rtol: float | None = None) -> ObservabilityReport:
    """The rank test (17) along a simulated trajectory, as the paper's section IV-B does.

    Parameters
    ----------
    result : SimResult
        A plant run (:func:`tirevs.sim.simulator.simulate`); its true states and torque are used.
    params : ModelParams
        Parameters of the model under test (usually the plant's, ``scenario.plant_params()``).
    n_points : int
        Number of points, evenly spaced in time over the record; each is the sample nearest
        to its grid time. Must not exceed the number of samples.
    t_ambient_degc : float
        Ambient temperature [degC] of eq. (11) (the paper scenario's is 25).
    state_scale, rank_rtol
        See :func:`observability_at`.
    """
    t = np.asarray(result.t, dtype=float)
    if n_points < 1:
        raise ValueError("n_points must be >= 1")
    if n_points > len(t):
        raise ValueError(f"n_points ({n_points}) exceeds the {len(t)} samples of the record")
    grid = np.linspace(t[0], t[-1], n_points)
    right = np.clip(np.searchsorted(t, grid), 1, len(t) - 1)
    idx = np.where(np.abs(t[right - 1] - grid) <= np.abs(t[right] - grid), right - 1, right)
    if len(t) == 1:
        idx = np.zeros(n_points, dtype=int)
    x = np.column_stack([result.v[idx], result.omega[idx], result.temperature[idx],
                         result.pressure[idx]])
    return observability_at(params, x, np.asarray(result.torque)[idx], t_ambient_degc, t=t[idx],
                            state_scale=state_scale, rank_rtol=rank_rtol)
