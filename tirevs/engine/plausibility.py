"""Which of a wheel's four quantities may be published: physical bounds, rates, and the
estimator's own uncertainty, each quantity on its own (docs/architecture.md "Honest
outputs: per-quantity availability").

Runs once per published report (the estimate rate), never per frame: one compiled call
(:func:`_check`) over the wheel's record (:data:`REC`) and its estimator's state row.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from numba import njit

from tirevs import model
from tirevs.datatypes import Estimate
from tirevs.engine.kernel import compiled_entry
from tirevs.engine.report import ALL_OK, Quantities, Reason
from tirevs.estimators import ekf, ekf_mass, freeroll
from tirevs.estimators.base import Estimator, layout
from tirevs.model.params import I_ALPHA, I_AR, I_BT, I_PNOM, I_RL

#: the published temperature's range [degC]: not colder than the ambient less 10 degC (a
#: tire in the sun or the wind is never further below the air it sits in; the issue's
#: figure), not above 150 degC (beyond any road tire's operating range: compounds revert
#: above 120-130 degC)
T_BELOW_AMBIENT_DEGC = 10.0
T_MAX_DEGC = 150.0
#: the published pressure's range [kPa]: below 50 kPa a tire is flat and eq. (12)-(13) is
#: void; 1,200 kPa is above the hot pressure of any truck tire (ETRTO and TRA load tables
#: end at 900-950 kPa cold, a hot tire is 10-15 % above)
P_BOUNDS_KPA = (50.0, 1200.0)
#: the published effective radius's range [m]: every truck tire from 17.5" to 24.5" rolls
#: with 0.36-0.58 m; the TIREVS_EST field covers 0.3-0.7015 m
R_BOUNDS_M = (0.3, 0.7)
#: and relative to the configured loaded radius R_l: eq. (12) with the largest a_R of our
#: trucks (the paper's 0.3) moves it -15 % for a tire at half its pressure and +10 % for
#: one a third over it; beyond, the configuration does not describe this tire
R_REL_BOUNDS = (0.85, 1.10)
#: the published C_rr's range: truck tires measure 4-8 kg/t under ISO 28580 (the EU tyre
#: label's classes for C3 tires, regulation (EU) 2020/740), halved and doubled for wear,
#: road surface and load
CRR_BOUNDS = (0.002, 0.02)

#: uncertainty limits (one standard deviation). Pressure: 25 kPa, the warning's detection
#: margin (3 % of an 850 kPa reference): a pressure less certain than that cannot tell a
#: warning from none
P_SD_MAX_KPA = 25.0
#: radius: the pressure's limit through eq. (12), ``dR/dP = R_l a_R / P_nom`` (the radius
#: carries no uncertainty of its own in the estimators: it is their pressure's)
#: temperature: 2.5 % of the temperature in degC (floored at 10 degC): two standard
#: deviations inside the 5 % issue 12 and the paper's Table III ask of an estimate
T_SD_MAX_REL = 0.025
T_SD_FLOOR_DEGC = 10.0
#: the floor of the temperature's agreement with the thermal model's twin: the twin is
#: integrated at the estimate rate, the estimator at every frame
T_TWIN_FLOOR_DEGC = 0.5
#: C_rr: 5 % relative, two standard deviations inside the 10 % asked of it
CRR_SD_MAX_REL = 0.05
#: the thermal model's (9)-(11) own uncertainty on a truck whose tire was not measured:
#: the rise above ambient known to 20 % (its coefficients a, b1, b2, tau0, tau_inf come
#: from one tire of the paper; issue 12's "parameters all off by 20 %")
THERMAL_REL_SD = 0.2

#: temperature rate: the thermal model moves T towards T_sc(v) at |T_sc - T| / tau(v)
#: (eqs. (9)-(11)); the published T may move at RATE_MARGIN times that, with
#: T_RATE_SPAN_DEGC added to |T_sc - T| for the configured coefficients' error, measured
#: over T_RATE_WINDOW_S (shorter windows measure the estimator's noise, not the tire)
T_RATE_MARGIN = 2.0
T_RATE_SPAN_DEGC = 5.0
T_RATE_WINDOW_S = 10.0
#: pressure rate: a leak (SPN 2586) loses at most 0.3 kPa/s (20 % of 900 kPa in 10 min, the
#: fastest slow leak of the ITPMS tests), the ideal-gas law (6) of a warming tire moves it
#: 0.15 kPa/s; faster than LEAK_RATE_MAX_KPA_S is a step (a puncture, an estimator's jump
#: detector converging), which is over within STEP_FALL_S falling (the paper's 20 % drop
#: takes 10 s) or STEP_RISE_S rising (a tire gains no air on the road: a rise is the
#: estimator converging). Sustained longer it is neither: not available until it stops.
LEAK_RATE_MAX_KPA_S = 2.0
#: a tire gains no air on the road: its pressure stays below the start's (the reference or
#: the checkpoint's) brought by the ideal-gas law (6) to the thermal twin's temperature plus
#: three of its standard deviations, with P_OVER_START for a tire inflated above the
#: configured reference
P_OVER_START = 0.10
P_RATE_WINDOW_S = 2.0
STEP_FALL_S = 15.0
STEP_RISE_S = 5.0
#: the history's first capacity (entries); it doubles when the window holds more
HISTORY_CAPACITY = 256

#: a wheel's record: the twin, its time and the start's uncertainty, the start's temperature
#: and pressure, the pressure's fast run (its start, its sign), the last verdict (a code,
#: :func:`_code`), the configuration (ambient, the radius's limits, the estimator's kind),
#: where the estimator's state row keeps its variances (-1: nowhere), the standard deviations
#: of the last check, ``two`` (2.0: see :func:`_sq`), the history's first entry and length,
#: the entries :func:`_back` found last (where it looks first); then the history, (time,
#: T [degC], P [kPa]) per entry
REC = layout("PlausibilityRecord", [
    ("twin", 1), ("t_twin", 1), ("start_sd", 1), ("t_start", 1), ("p_start", 1),
    ("fast_since", 1), ("fast_sign", 1), ("last", 1), ("t_amb", 1), ("r_sd_max", 1),
    ("r_lo", 1), ("r_hi", 1), ("open_loop", 1), ("observes_crr", 1), ("i_p_var", 1),
    ("i_t_var", 1), ("i_tp_cov", 1), ("sd", 4), ("two", 1), ("h0", 1), ("n", 1),
    ("back", 2), ("scratch", 8)])
#: the reasons a check gives, by their code in :func:`_check`'s verdict (3 bits each)
REASONS = (Reason.OK, Reason.OUT_OF_BOUNDS, Reason.UNCERTAIN, Reason.TOO_FAST,
           Reason.INCONSISTENT, Reason.NOT_OBSERVABLE)
OK, OUT_OF_BOUNDS, UNCERTAIN, TOO_FAST, INCONSISTENT, NOT_OBSERVABLE = range(6)
#: the Quantities of each verdict code (pressure, temperature << 3, radius << 6, crr << 9);
#: code 0 is ALL_OK itself
_QUANTITIES = tuple(
    ALL_OK if not any(c) else Quantities(*(REASONS[k] for k in c)) if max(c) < 6 else None
    for c in ((p, t, r, k) for k, r, t, p in itertools.product(range(8), repeat=4)))
#: no state row: the standard deviations are the record's ``sd``
_NO_ROW = np.empty(0)
_SD_P = REC.sd


def _variance_layout(est: Estimator) -> tuple[int, int, int] | None:
    """Where ``est``'s state row keeps the variances of P and T and their covariance (-1:
    not kept), as its ``pressure_sd_bar``, ``temperature_sd_degc`` and ``covariance`` read
    them; None for a kind not listed (its methods are asked)."""
    kind = type(est)
    if kind is ekf.ExtendedKalmanFilter or kind is ekf_mass.MassLearningEkf:
        n, cov = (4, ekf.STATE.cov) if kind is ekf.ExtendedKalmanFilter else \
            (ekf_mass.N, ekf_mass.STATE.cov)
        return cov + 3 * n + 3, cov + 2 * n + 2, cov + 2 * n + 3
    if kind is freeroll.FreeRollingEstimator:
        return freeroll.STATE.p_var, -1, -1
    return None


class Plausibility:
    """One wheel's checks: the thermal model's twin of its temperature, the recent
    published values for the rates, the pressure's fast run, kept in one record
    (:data:`REC`) for :func:`_check`.

    Parameters
    ----------
    prm : numpy.ndarray
        The wheel's model parameters (``ModelParams.to_array``).
    t_ambient_degc : float
        The configured ambient temperature.
    open_loop_temperature : bool
        True where the estimator's temperature is the thermal model alone (``freeroll``):
        its uncertainty is the model's.
    observes_crr : bool
        False where C_rr is not observable (no torque reaches the estimate).
    """

    def __init__(self, prm: np.ndarray, t_ambient_degc: float, *,
                 open_loop_temperature: bool, observes_crr: bool) -> None:
        self.prm = prm
        self.t_amb = float(t_ambient_degc)
        r_l = float(prm[I_RL])
        rec = np.full(REC.size + 3 * HISTORY_CAPACITY, math.nan)
        rec[REC.t_amb] = self.t_amb
        rec[REC.r_sd_max] = abs(r_l * prm[I_AR] / prm[I_PNOM]) * P_SD_MAX_KPA / 100.0  # [m]
        rec[REC.r_lo] = max(R_BOUNDS_M[0], R_REL_BOUNDS[0] * r_l)
        rec[REC.r_hi] = min(R_BOUNDS_M[1], R_REL_BOUNDS[1] * r_l)
        rec[REC.open_loop] = 1.0 if open_loop_temperature else 0.0
        rec[REC.observes_crr] = 1.0 if observes_crr else 0.0
        rec[REC.start_sd] = rec[REC.fast_sign] = rec[REC.last] = 0.0
        rec[REC.h0] = rec[REC.n] = rec[REC.back] = rec[REC.back + 1] = 0.0
        rec[REC.two] = 2.0
        rec[REC.i_p_var:REC.i_tp_cov + 1] = -1.0
        self.rec = rec
        self._est: Estimator | None = None  # the estimator whose row rec's indices read
        #: _check compiled for the types of (rec, prm, _check_row), called without the
        #: dispatcher (once per report: a microsecond less); a grown rec has rec's type
        self._check = _check
        self._check_row: np.ndarray | None = None

    @property
    def last(self) -> Quantities:
        """The last verdict of the publishing path."""
        return _QUANTITIES[int(self.rec[REC.last])]

    @property
    def sd(self) -> tuple[float, float, float, float]:
        """The standard deviations the last check took (pressure [kPa], temperature
        [degC], radius [m], C_rr; nan: unknown)."""
        return tuple(self.rec[REC.sd:REC.sd + 4].tolist())

    def start(self, t_s: float, temperature_degc: float, v_mps: float, known: bool,
              pressure_kpa: float = math.nan) -> None:
        """The estimator (re)starts at ``temperature_degc``: the twin starts there. Not
        ``known`` (the ambient assumed, no checkpoint), a tire rolling at ``v_mps`` may be
        anywhere between the ambient and its stationary temperature (11): half that span
        is the start's standard deviation, which the thermal model forgets with its time
        constant (10). A truck starting from rest has its tires at the ambient."""
        rec = self.rec
        rec[REC.twin] = rec[REC.t_start] = float(temperature_degc)
        rec[REC.p_start] = float(pressure_kpa)
        rec[REC.t_twin] = t_s
        span = model.stationary_temperature(v_mps, self.t_amb, self.prm) - self.t_amb \
            if not known and not math.isnan(v_mps) else 0.0
        rec[REC.start_sd] = 0.5 * abs(span)
        rec[REC.h0] = rec[REC.n] = 0.0  # the history cleared
        rec[REC.fast_since] = math.nan
        rec[REC.fast_sign] = 0.0

    def check(self, now: float, e: Estimate, sd: tuple[float, float, float, float],
              update: bool = True) -> Quantities:
        """Each quantity's reason at bus time ``now`` for an estimate the wheel's lifecycle
        calls valid; ``sd`` the standard deviations of pressure [kPa], temperature
        [degC], radius [m] and C_rr (nan: unknown). ``update`` advances the twin and the
        rates (the publishing path); without it the rates' last verdict stands."""
        self.rec[REC.sd:REC.sd + 4] = sd
        return _QUANTITIES[self._run(now, e, _NO_ROW, update)]

    def check_estimator(self, now: float, e: Estimate, est: Estimator, update: bool = True
                        ) -> tuple[Quantities, float]:
        """:meth:`check` with the standard deviations of ``est``'s own uncertainty
        (:func:`standard_deviations`, read from its state row in the same compiled call);
        returns the reasons and the pressure's standard deviation [kPa]."""
        row = est.kernel()[1] if est is self._est else self._row(est, e)
        if row is not self._check_row:  # (a new estimator, or its state replaced)
            self._check_row = row
            self._check = compiled_entry(_check, (self.rec, self.prm, row, 0.0, 0.0, 0.0,
                                                  0.0, 0.0, 0.0, True))
        code = self._check(self.rec, self.prm, row, now, e.v_mps, e.temperature_degc,
                           e.pressure_pa, e.radius_m, e.crr, update)
        if code < 0:
            code = self._grown(now, e, row, update)
        return _QUANTITIES[code], self.rec.item(_SD_P)

    def _row(self, est: Estimator, e: Estimate) -> np.ndarray:
        """The state row of an estimator seen for the first time, whose variances the
        record's indices then read; for a kind not known, its standard deviations asked
        (every time) and no row."""
        where = _variance_layout(est)
        self.rec[REC.i_p_var:REC.i_tp_cov + 1] = where if where is not None else -1.0
        if where is None:
            self._est = None
            self.rec[REC.sd:REC.sd + 4] = standard_deviations(est, e, self.prm)
            return _NO_ROW
        self._est = est
        return est.kernel()[1]

    def _run(self, now: float, e: Estimate, row: np.ndarray, update: bool) -> int:
        code = _check(self.rec, self.prm, row, now, e.v_mps, e.temperature_degc,
                      e.pressure_pa, e.radius_m, e.crr, update)
        return code if code >= 0 else self._grown(now, e, row, update)

    def _grown(self, now: float, e: Estimate, row: np.ndarray, update: bool) -> int:
        """The history is full: twice the room, then the check again."""
        rec = self.rec
        n = int(rec[REC.n])
        grown = np.full(REC.size + 6 * n, math.nan)
        grown[:REC.size + 3 * n] = rec[:REC.size + 3 * n]
        self.rec = grown
        return _check(grown, self.prm, row, now, e.v_mps, e.temperature_degc, e.pressure_pa,
                      e.radius_m, e.crr, update)


# The compiled checks. No fast-math (tirevs.model.FASTMATH): the verdicts compare floats at
# their boundaries, which must be those of the same operations in the same order as Python's
# ``float`` would do them: Python's ``x ** 2`` is libm's pow (see _sq), its math.hypot is
# correctly rounded (see _hypot).

@njit(cache=True)
def _max(a: float, b: float) -> float:
    """Python's ``max(a, b)`` (``a`` unless ``b > a``: a nan ``a`` stays)."""
    return b if b > a else a  # noqa: FURB136 (spelled out: the verdicts rest on it)


@njit(cache=True)
def _sq(x: float, two: float) -> float:
    """Python's ``x ** 2``: libm's ``pow(x, 2.0)``, which does not always round as ``x *
    x`` does; ``two`` is 2.0 at run time, since LLVM turns a constant 2.0 into ``x * x``."""
    return x ** two


@njit(cache=True)
def _two_sum(a: float, b: float) -> tuple[float, float]:
    """``a + b`` and its rounding error (Knuth's TwoSum: exact)."""
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


@njit(cache=True)
def _two_product(a: float, b: float) -> tuple[float, float]:
    """``a * b`` and its rounding error (Dekker's product by Veltkamp's split: exact while
    nothing over- or underflows)."""
    p = a * b
    t = 134217729.0 * a  # 2^27 + 1
    ah = t - (t - a)
    al = a - ah
    t = 134217729.0 * b
    bh = t - (t - b)
    bl = b - bh
    return p, ((ah * bh - p) + ah * bl + al * bh) + al * bl


@njit(cache=True)
def _sign_of_sum(terms: np.ndarray) -> float:
    """The exact sign of the sum of ``terms`` (overwritten): Shewchuk's expansion grown one
    term at a time, whose largest non-zero component carries the sign."""
    n = terms.shape[0]
    for m in range(1, n):
        q = terms[m]
        for i in range(m):
            q, terms[i] = _two_sum(q, terms[i])
        terms[m] = q
    for i in range(n - 1, -1, -1):
        if terms[i] != 0.0:
            return 1.0 if terms[i] > 0.0 else -1.0
    return 0.0


@njit(cache=True)
def _hypot(x: float, y: float, scratch: np.ndarray) -> float:
    """``sqrt(x^2 + y^2)`` correctly rounded (as Python's math.hypot; libm's may be one
    unit of the last place off): the square root of the rounded sum, moved one unit up
    or down where the exact sum lies beyond the midpoint to the neighbour."""
    a, b = abs(x), abs(y)
    if a == math.inf or b == math.inf:
        return math.inf
    if math.isnan(a) or math.isnan(b):
        return math.nan
    if a < b:
        a, b = b, a
    if b == 0.0:
        return a
    _, e = math.frexp(a)  # scaled by a power of two (exact) to a in [0.5, 1)
    a, b = math.ldexp(a, -e), math.ldexp(b, -e)
    if b < 2.0 ** -300:  # b^2 far below a's last place
        return math.ldexp(a, e)
    a2, a2e = _two_product(a, a)
    b2, b2e = _two_product(b, b)
    h = math.sqrt(a2 + b2)  # in [0.5, 1.5), within a unit of its last place
    m, eh = math.frexp(h)
    up = math.ldexp(1.0, eh - 53)  # the unit of h's last place above, below
    down = 0.5 * up if m == 0.5 else up
    h2, h2e = _two_product(h, h)
    # r = a^2 + b^2 - h^2 to within 2^-99 (the large terms' sums exact by TwoSum), against
    # (h + d)^2 - h^2 at the midpoints d = up / 2 and -down / 2 (exact: powers of two)
    s1, e1 = _two_sum(a2, -h2)
    s2, e2 = _two_sum(s1, b2)
    r = s2 + ((((e1 + e2) + a2e) + b2e) - h2e)
    r_up = r - (h * up + 0.25 * up * up)
    r_down = r - (0.25 * down * down - h * down)
    if r_up > _HYPOT_TOL:
        return math.ldexp(h + up, e)
    if r_down < -_HYPOT_TOL:
        return math.ldexp(h - down, e)
    if r_up < -_HYPOT_TOL and r_down > _HYPOT_TOL:
        return math.ldexp(h, e)
    return math.ldexp(_nearest_root(a2, a2e, b2, b2e, h, up, down, scratch), e)


#: the margin of :func:`_hypot`'s residual test, far above its rounding errors (< 2^-99)
_HYPOT_TOL = 2.0 ** -95


@njit(cache=True)
def _nearest_root(a2: float, a2e: float, b2: float, b2e: float, h: float, up: float,
                  down: float, scratch: np.ndarray) -> float:
    """Of ``h`` and its neighbours ``h + up``, ``h - down``, the nearest to the square root
    of ``a2 + a2e + b2 + b2e``, by the exact sign of the sum less each midpoint squared."""
    h2, h2e = _two_product(h, h)
    for d in (0.5 * up, -0.5 * down):
        # the sign of a^2 + b^2 - (h + d)^2, every term exact
        scratch[0], scratch[1], scratch[2], scratch[3] = a2, a2e, b2, b2e
        scratch[4], scratch[5], scratch[6], scratch[7] = -h2, -h2e, -2.0 * h * d, -d * d
        sign = _sign_of_sum(scratch)
        if d > 0.0 and sign > 0.0:
            return h + up
        if d < 0.0 and sign < 0.0:
            return h - down
    return h


@njit(cache=True)
def _bounded(x: float, lo: float, hi: float, sd: float, sd_max: float) -> int:
    """OUT_OF_BOUNDS outside ``[lo, hi]`` (nan included), UNCERTAIN above ``sd_max`` (an
    unknown, nan, standard deviation is not held against it), else OK."""
    if not lo <= x <= hi:
        return OUT_OF_BOUNDS
    if sd > sd_max:
        return UNCERTAIN
    return OK


@njit(cache=True)
def _row_sd(rec: np.ndarray, prm: np.ndarray, row: np.ndarray, p_pa: float,
            crr: float) -> None:
    """:func:`standard_deviations` from the estimator's state row into ``rec``'s ``sd``."""
    i_p, i_t, i_tp = int(rec[REC.i_p_var]), int(rec[REC.i_t_var]), int(rec[REC.i_tp_cov])
    sd_p_bar = math.sqrt(_max(row[i_p], 0.0)) if i_p >= 0 else math.nan
    rec[REC.sd + 1] = math.sqrt(_max(row[i_t], 0.0)) if i_t >= 0 else math.nan
    dr_dp = prm[I_RL] * prm[I_AR] / prm[I_PNOM]  # [m/bar]
    rec[REC.sd + 2] = abs(dr_dp) * sd_p_bar
    sd_c = math.nan
    p_bar = p_pa / 1e5
    if i_tp >= 0 and not math.isnan(crr) and p_bar > 0.0:
        ratio = p_bar / prm[I_PNOM]
        d_t = ratio ** prm[I_ALPHA] * prm[I_BT]
        d_p = prm[I_ALPHA] / p_bar * crr
        var = d_t * d_t * row[i_t] + 2.0 * d_t * d_p * row[i_tp] + d_p * d_p * row[i_p]
        sd_c = math.sqrt(_max(var, 0.0))
    rec[REC.sd] = sd_p_bar * 100.0
    rec[REC.sd + 3] = sd_c


@njit(cache=True)
def _advance(rec: np.ndarray, prm: np.ndarray, now: float, v: float, temp: float,
             p_kpa: float) -> None:
    """The twin to ``now`` at the estimate's speed (eqs. (9)-(11), exact over the
    interval), and the history of the last ``T_RATE_WINDOW_S``."""
    dt = now - rec[REC.t_twin]
    twin = rec[REC.twin]
    if dt > 0.0 and not math.isnan(v) and not math.isnan(twin):
        t_sc = model.stationary_temperature(v, rec[REC.t_amb], prm)
        decay = math.exp(-dt / model.time_constant(v, prm))
        rec[REC.twin] = t_sc + (twin - t_sc) * decay
        rec[REC.start_sd] *= decay
        rec[REC.t_twin] = now
    elif not dt >= 0.0:
        rec[REC.t_twin] = now  # the clock went back: start the interval again
    n, k = int(rec[REC.n]), int(rec[REC.h0])
    h = REC.size
    if n > 0 and now < rec[h + 3 * (n - 1)]:
        n = k = 0  # the history cleared
    rec[h + 3 * n], rec[h + 3 * n + 1], rec[h + 3 * n + 2] = now, temp, p_kpa
    n += 1
    while n - k > 2 and now - rec[h + 3 * (k + 1)] >= T_RATE_WINDOW_S:
        k += 1
    rec[REC.n], rec[REC.h0] = n, k


@njit(cache=True)
def _back(rec: np.ndarray, now: float, window_s: float, slot: int) -> int:
    """The record offset of the newest history entry at least ``window_s`` old (-1 if
    none). The times only grow, so ``now - t >= window_s`` holds up to it, not after: the
    search walks from the entry found last for this window (``back[slot]``), which the
    reports' steady pace keeps next to it."""
    h = REC.size
    first, n = int(rec[REC.h0]), int(rec[REC.n])
    i = min(max(int(rec[REC.back + slot]), first - 1), n - 1)
    if i >= first and now - rec[h + 3 * i] >= window_s:
        while i + 1 < n and now - rec[h + 3 * (i + 1)] >= window_s:
            i += 1
    else:
        while i >= first and not now - rec[h + 3 * i] >= window_s:
            i -= 1
        if i < first:  # (and below first: none, looking up from first - 1)
            i = first - 1
            while i + 1 < n and now - rec[h + 3 * (i + 1)] >= window_s:
                i += 1
    rec[REC.back + slot] = i
    return h + 3 * i if i >= first else -1


@njit(cache=True)
def _pressure_rate(rec: np.ndarray, now: float, p_kpa: float) -> int:
    i = _back(rec, now, P_RATE_WINDOW_S, 0)
    if i < 0 or math.isnan(rec[i + 2]):
        return OK
    rate = (p_kpa - rec[i + 2]) / (now - rec[i])
    if abs(rate) <= LEAK_RATE_MAX_KPA_S:
        rec[REC.fast_since] = math.nan
        rec[REC.fast_sign] = 0.0
        return OK
    sign = 1.0 if rate > 0.0 else -1.0
    if sign != rec[REC.fast_sign]:
        rec[REC.fast_since] = rec[i]  # the run started at the window's start
        rec[REC.fast_sign] = sign
    limit = STEP_RISE_S if sign > 0.0 else STEP_FALL_S
    return TOO_FAST if now - rec[REC.fast_since] > limit else OK


@njit(cache=True)
def _pressure(rec: np.ndarray, now: float, p_kpa: float, twin_sd: float,
              update: bool) -> int:
    """The pressure's reason: its bounds, the start's air (eq. (6) with the twin and its
    standard deviation ``twin_sd``), its rate."""
    out = _bounded(p_kpa, P_BOUNDS_KPA[0], P_BOUNDS_KPA[1], rec[REC.sd], P_SD_MAX_KPA)
    twin, p_start, t_start = rec[REC.twin], rec[REC.p_start], rec[REC.t_start]
    if out == OK and not (math.isnan(p_start) or math.isnan(twin)):
        # the highest pressure the start's air explains
        hot = twin + 3.0 * twin_sd
        p_max = p_start * (1.0 + P_OVER_START) * (_max(hot, t_start) + 273.0) / (
            t_start + 273.0)
        if p_kpa > p_max:
            out = OUT_OF_BOUNDS
    if out == OK and update:
        out = _pressure_rate(rec, now, p_kpa)
    elif out == OK and int(rec[REC.last]) & 7 == TOO_FAST:
        out = TOO_FAST
    return out


@njit(cache=True)
def _temperature(rec: np.ndarray, prm: np.ndarray, now: float, v: float, temp: float,
                 twin_sd: float, update: bool) -> int:
    """The temperature's reason: its bounds, its uncertainty, its rate, its agreement with
    the twin (of standard deviation ``twin_sd``, inf without a twin)."""
    t_amb, twin, start_sd = rec[REC.t_amb], rec[REC.twin], rec[REC.start_sd]
    if not (t_amb - T_BELOW_AMBIENT_DEGC <= temp <= T_MAX_DEGC):
        return OUT_OF_BOUNDS
    open_loop = rec[REC.open_loop] != 0.0
    sd_t = rec[REC.sd + 1]
    if open_loop:
        sd_t = _hypot(THERMAL_REL_SD * (temp - t_amb), start_sd,
                      rec[REC.scratch:REC.scratch + 8])
    limit = T_SD_MAX_REL * _max(abs(temp), T_SD_FLOOR_DEGC)
    if sd_t > limit:  # (an unknown, nan, standard deviation is not held against it)
        return UNCERTAIN
    if update:
        i = _back(rec, now, T_RATE_WINDOW_S, 1)
        if i >= 0 and not math.isnan(rec[i + 1]):
            # faster over the window than eqs. (9)-(11) allow
            t_sc = model.stationary_temperature(v, t_amb, prm)
            tau = model.time_constant(v, prm)
            allowed = T_RATE_MARGIN * (abs(t_sc - temp) + T_RATE_SPAN_DEGC) / tau
            if abs(temp - rec[i + 1]) > allowed * (now - rec[i]):
                return TOO_FAST
    elif (int(rec[REC.last]) >> 3) & 7 == TOO_FAST:
        return TOO_FAST
    # the torque channel's temperature against the thermal model's: apart by more than
    # three of their joint standard deviations, the torque balance does not close with
    # the configured truck
    two = rec[REC.two]
    joint = math.sqrt(_sq(0.0 if math.isnan(sd_t) else sd_t, two) + _sq(twin_sd, two)
                      + T_TWIN_FLOOR_DEGC * T_TWIN_FLOOR_DEGC)  # (= its pow: exact)
    if not open_loop and abs(temp - twin) > 3.0 * joint:
        return INCONSISTENT
    return OK


@njit(cache=True)
def _check(rec: np.ndarray, prm: np.ndarray, row: np.ndarray, now: float, v: float,
           temp: float, p_pa: float, radius: float, crr: float, update: bool) -> int:
    """:meth:`Plausibility.check` on the record: the verdict's code (pressure, temperature
    << 3, radius << 6, C_rr << 9, REASONS' codes); -1 with nothing done if the history
    has no room left (grow the record). The standard deviations come from the estimator's
    state ``row`` (:func:`_row_sd`), or from ``rec``'s ``sd`` if it is empty."""
    if update:
        n, k = int(rec[REC.n]), int(rec[REC.h0])
        if REC.size + 3 * n >= rec.shape[0]:
            if k == 0:
                return -1
            # the entries out of the window dropped at once
            rec[REC.size:REC.size + 3 * (n - k)] = rec[REC.size + 3 * k:REC.size + 3 * n]
            rec[REC.n], rec[REC.h0] = n - k, 0
            rec[REC.back] -= k
            rec[REC.back + 1] -= k
    if row.shape[0] > 0:
        _row_sd(rec, prm, row, p_pa, crr)
    p_kpa = p_pa / 1000.0
    if update:
        _advance(rec, prm, now, v, temp, p_kpa)
    twin = rec[REC.twin]
    # the twin's standard deviation: the model's own and what the start did not know
    twin_sd = _hypot(THERMAL_REL_SD * (twin - rec[REC.t_amb]), rec[REC.start_sd],
                     rec[REC.scratch:REC.scratch + 8]) if not math.isnan(twin) else math.inf
    pressure = _pressure(rec, now, p_kpa, twin_sd, update)
    radius_code = _bounded(radius, rec[REC.r_lo], rec[REC.r_hi], rec[REC.sd + 2],
                           rec[REC.r_sd_max])
    temperature = _temperature(rec, prm, now, v, temp, twin_sd, update)
    if rec[REC.observes_crr] == 0.0 or math.isnan(crr):
        crr_code = NOT_OBSERVABLE
    elif temperature != OK:
        # C_rr is eq. (5) of the temperature: until the temperature has settled (and
        # agrees with the thermal model) the torque balance has not tested the truck
        crr_code = temperature if temperature != OUT_OF_BOUNDS else UNCERTAIN
    else:
        crr_code = _bounded(crr, CRR_BOUNDS[0], CRR_BOUNDS[1], rec[REC.sd + 3],
                            CRR_SD_MAX_REL * abs(crr))
    code = pressure | temperature << 3 | radius_code << 6 | crr_code << 9
    if update:
        rec[REC.last] = code
    return code


def standard_deviations(est, e: Estimate, prm: np.ndarray) -> tuple[float, float, float,
                                                                    float]:
    """The standard deviations of pressure [kPa], temperature [degC], radius [m] and
    C_rr from the estimator's own uncertainty (nan where it keeps none): the pressure's
    and temperature's variances, the radius by eq. (12) (``dR/dP = R_l a_R / (100 P_nom)``
    per %), C_rr by eq. (5) through the covariance of (T, P) where there is one."""
    sd_p_bar = est.pressure_sd_bar()
    sd_t = est.temperature_sd_degc()
    dr_dp = prm[I_RL] * prm[I_AR] / prm[I_PNOM]  # [m/bar]
    sd_r = abs(dr_dp) * sd_p_bar
    cov = getattr(est, "covariance", None)
    sd_c = math.nan
    p_bar = e.pressure_pa / 1e5
    if cov is not None and not math.isnan(e.crr) and p_bar > 0.0:
        ratio = p_bar / prm[I_PNOM]
        d_t = ratio ** prm[I_ALPHA] * prm[I_BT]
        d_p = prm[I_ALPHA] / p_bar * e.crr
        var = d_t * d_t * cov[2, 2] + 2.0 * d_t * d_p * cov[2, 3] + d_p * d_p * cov[3, 3]
        sd_c = math.sqrt(max(var, 0.0))
    return sd_p_bar * 100.0, sd_t, sd_r, sd_c
