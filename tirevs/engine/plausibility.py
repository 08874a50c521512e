"""Which of a wheel's four quantities may be published: physical bounds, rates, and the
estimator's own uncertainty, each quantity on its own (docs/architecture.md "Honest
outputs: per-quantity availability").

Runs in Python once per published report (the estimate rate), never per frame.
"""

from __future__ import annotations

import math
from bisect import bisect_right

import numpy as np

from tirevs import model
from tirevs.datatypes import Estimate
from tirevs.engine.report import ALL_OK, Quantities, Reason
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
#: history entries out of the window dropped at once (a list's front is not a deque's)
HISTORY_SLACK = 256


class Plausibility:
    """One wheel's checks: the thermal model's twin of its temperature, the recent
    published values for the rates, the pressure's fast run.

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
        self.open_loop = open_loop_temperature
        self.observes_crr = observes_crr
        r_l = float(prm[I_RL])
        self.r_sd_max = abs(r_l * prm[I_AR] / prm[I_PNOM]) * P_SD_MAX_KPA / 100.0  # [m]
        self.r_bounds = (max(R_BOUNDS_M[0], R_REL_BOUNDS[0] * r_l),
                         min(R_BOUNDS_M[1], R_REL_BOUNDS[1] * r_l))
        self.twin = math.nan  # the thermal model's temperature since the start [degC]
        self.t_twin = math.nan
        self.start_sd = 0.0  # what the twin's start did not know [degC]
        self.t_start = self.p_start = math.nan  # the start's temperature and pressure
        # the recent published values: time, T, P [kPa] from index ``h0`` on (the
        # entries before are dropped in bulk, see _advance)
        self.h_t: list[float] = []
        self.h_temp: list[float] = []
        self.h_p: list[float] = []
        self.h0 = 0
        self.fast_since = math.nan  # the pressure's fast run: its start, its sign
        self.fast_sign = 0.0
        self.last = ALL_OK

    def start(self, t_s: float, temperature_degc: float, v_mps: float, known: bool,
              pressure_kpa: float = math.nan) -> None:
        """The estimator (re)starts at ``temperature_degc``: the twin starts there. Not
        ``known`` (the ambient assumed, no checkpoint), a tire rolling at ``v_mps`` may be
        anywhere between the ambient and its stationary temperature (11): half that span
        is the start's standard deviation, which the thermal model forgets with its time
        constant (10). A truck starting from rest has its tires at the ambient."""
        self.twin = self.t_start = float(temperature_degc)
        self.p_start = float(pressure_kpa)
        self.t_twin = t_s
        span = model.stationary_temperature(v_mps, self.t_amb, self.prm) - self.t_amb \
            if not known and not math.isnan(v_mps) else 0.0
        self.start_sd = 0.5 * abs(span)
        self._clear_history()
        self.fast_since = math.nan
        self.fast_sign = 0.0

    def check(self, now: float, e: Estimate, sd: tuple[float, float, float, float],
              update: bool = True) -> Quantities:
        """Each quantity's reason at bus time ``now`` for an estimate the wheel's lifecycle
        calls valid; ``sd`` the standard deviations of pressure [kPa], temperature
        [degC], radius [m] and C_rr (nan: unknown). ``update`` advances the twin and the
        rates (the publishing path); without it the rates' last verdict stands."""
        if update:
            self._advance(now, e)
        p_kpa = e.pressure_pa / 1000.0
        pressure = _bounded(p_kpa, P_BOUNDS_KPA, sd[0], P_SD_MAX_KPA)
        if pressure is Reason.OK and p_kpa > self._p_max():
            pressure = Reason.OUT_OF_BOUNDS
        if pressure is Reason.OK and update:
            pressure = self._pressure_rate(now, p_kpa)
        elif pressure is Reason.OK and self.last.pressure is Reason.TOO_FAST:
            pressure = Reason.TOO_FAST
        radius = _bounded(e.radius_m, self.r_bounds, sd[2], self.r_sd_max)
        temperature = self._temperature(now, e, sd[1], update)
        if not self.observes_crr or math.isnan(e.crr):
            crr = Reason.NOT_OBSERVABLE
        elif temperature is not Reason.OK:
            # C_rr is eq. (5) of the temperature: until the temperature has settled (and
            # agrees with the thermal model) the torque balance has not tested the truck
            crr = temperature if temperature is not Reason.OUT_OF_BOUNDS else Reason.UNCERTAIN
        else:
            crr = _bounded(e.crr, CRR_BOUNDS, sd[3], CRR_SD_MAX_REL * abs(e.crr))
        out = Quantities(pressure, temperature, radius, crr)
        if out == ALL_OK:
            out = ALL_OK  # the common case, known by identity
        if update:
            self.last = out
        return out

    def _p_max(self) -> float:
        """The highest pressure the start's air explains (inf without a start pressure)."""
        if math.isnan(self.p_start) or math.isnan(self.twin):
            return math.inf
        hot = self.twin + 3.0 * math.hypot(THERMAL_REL_SD * (self.twin - self.t_amb),
                                           self.start_sd)
        return self.p_start * (1.0 + P_OVER_START) * (max(hot, self.t_start) + 273.0) / (
            self.t_start + 273.0)

    def _advance(self, now: float, e: Estimate) -> None:
        """The twin to ``now`` at the estimate's speed (eqs. (9)-(11), exact over the
        interval), and the history of the last ``T_RATE_WINDOW_S``."""
        dt = now - self.t_twin
        v = e.v_mps
        if dt > 0.0 and not math.isnan(v) and not math.isnan(self.twin):
            t_sc = model.stationary_temperature(v, self.t_amb, self.prm)
            decay = math.exp(-dt / model.time_constant(v, self.prm))
            self.twin = t_sc + (self.twin - t_sc) * decay
            self.start_sd *= decay
            self.t_twin = now
        elif not dt >= 0.0:
            self.t_twin = now  # the clock went back: start the interval again
        h_t = self.h_t
        if h_t and now < h_t[-1]:
            self._clear_history()
        h_t.append(now)
        self.h_temp.append(e.temperature_degc)
        self.h_p.append(e.pressure_pa / 1000.0)
        k = self.h0
        while len(h_t) - k > 2 and now - h_t[k + 1] >= T_RATE_WINDOW_S:
            k += 1
        if k > HISTORY_SLACK:
            del h_t[:k], self.h_temp[:k], self.h_p[:k]
            k = 0
        self.h0 = k

    def _clear_history(self) -> None:
        self.h_t.clear()
        self.h_temp.clear()
        self.h_p.clear()
        self.h0 = 0

    def _back(self, now: float, window_s: float) -> tuple[float, float, float] | None:
        """The newest history entry at least ``window_s`` old (None if none)."""
        h_t = self.h_t
        n = len(h_t)
        # the candidate by bisection, then the exact test ``now - t >= window_s`` (the
        # bisection's ``t <= now - window_s`` may round the other way)
        i = bisect_right(h_t, now - window_s, self.h0, n) - 1
        while i + 1 < n and now - h_t[i + 1] >= window_s:
            i += 1
        while i >= self.h0 and not now - h_t[i] >= window_s:
            i -= 1
        if i < self.h0:
            return None
        return h_t[i], self.h_temp[i], self.h_p[i]

    def _pressure_rate(self, now: float, p_kpa: float) -> Reason:
        old = self._back(now, P_RATE_WINDOW_S)
        if old is None or math.isnan(old[2]):
            return Reason.OK
        rate = (p_kpa - old[2]) / (now - old[0])
        if abs(rate) <= LEAK_RATE_MAX_KPA_S:
            self.fast_since = math.nan
            self.fast_sign = 0.0
            return Reason.OK
        sign = 1.0 if rate > 0.0 else -1.0
        if sign != self.fast_sign:
            self.fast_since = old[0]  # the run started at the window's start
            self.fast_sign = sign
        limit = STEP_RISE_S if sign > 0.0 else STEP_FALL_S
        return Reason.TOO_FAST if now - self.fast_since > limit else Reason.OK

    def _temperature(self, now: float, e: Estimate, sd_t: float, update: bool) -> Reason:
        temp = e.temperature_degc
        if not (self.t_amb - T_BELOW_AMBIENT_DEGC <= temp <= T_MAX_DEGC):
            return Reason.OUT_OF_BOUNDS
        twin_sd = math.hypot(THERMAL_REL_SD * (self.twin - self.t_amb), self.start_sd) \
            if not math.isnan(self.twin) else math.inf
        if self.open_loop:
            sd_t = math.hypot(THERMAL_REL_SD * (temp - self.t_amb), self.start_sd)
        limit = T_SD_MAX_REL * max(abs(temp), T_SD_FLOOR_DEGC)
        if sd_t > limit:  # (an unknown, nan, standard deviation is not held against it)
            return Reason.UNCERTAIN
        if update:
            old = self._back(now, T_RATE_WINDOW_S)
            if old is not None and not math.isnan(old[1]) and self._too_fast(now, e, old):
                return Reason.TOO_FAST
        elif self.last.temperature is Reason.TOO_FAST:
            return Reason.TOO_FAST
        # the torque channel's temperature against the thermal model's: apart by more than
        # three of their joint standard deviations, the torque balance does not close with
        # the configured truck
        joint = math.sqrt((0.0 if math.isnan(sd_t) else sd_t) ** 2 + twin_sd ** 2
                          + T_TWIN_FLOOR_DEGC ** 2)
        if not self.open_loop and abs(temp - self.twin) > 3.0 * joint:
            return Reason.INCONSISTENT
        return Reason.OK

    def _too_fast(self, now: float, e: Estimate, old: tuple[float, float, float]) -> bool:
        """Whether the temperature moved faster over the window than eqs. (9)-(11) allow."""
        v = e.v_mps
        t_sc = model.stationary_temperature(v, self.t_amb, self.prm)
        tau = model.time_constant(v, self.prm)
        allowed = T_RATE_MARGIN * (abs(t_sc - e.temperature_degc) + T_RATE_SPAN_DEGC) / tau
        return abs(e.temperature_degc - old[1]) > allowed * (now - old[0])


def _bounded(x: float, bounds: tuple[float, float], sd: float, sd_max: float) -> Reason:
    """OUT_OF_BOUNDS outside ``bounds`` (nan included), UNCERTAIN above ``sd_max`` (an
    unknown, nan, standard deviation is not held against it), else OK."""
    if not bounds[0] <= x <= bounds[1]:
        return Reason.OUT_OF_BOUNDS
    if sd > sd_max:
        return Reason.UNCERTAIN
    return Reason.OK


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
