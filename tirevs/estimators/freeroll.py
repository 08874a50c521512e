"""The estimator of a free-rolling wheel (``freeroll``: steer, non-driven and trailer axles).

No torque reaches the wheel, so the quarter car's wheel dynamics (8) carry nothing to invert;
what the wheel shows is its rolling radius. Per interval between two speed reference
samples:

* the radius is ``R = v / (omega (1 - lambda))``, eq. (1), taken as the distance the
  reference gives (the trapezoid of its two samples) over the angle the wheel turned (the
  trapezoid of its own samples), so that the two signals' different sample times do not
  matter, with the free wheel's small braking slip ``lambda`` (``mu(lambda) F_z = -F_rr -
  C_f omega / R``, eqs. (2), (5): about -0.08 % for the paper's tire, which is 5 % of
  pressure at a_R = 0.015, so it is not left out);
* the pressure is ``P`` of eq. (12)-(13) inverted at that radius, filtered by a scalar Kalman
  filter (a random walk sized by the leak rates, a measurement noise learnt above the speed
  signals' quantisation, and a jump detector for sudden losses);
* the temperature is the thermal model (9)-(11) driven by the reference speed and the
  wheel's load, integrated exactly over each interval (there is nothing to correct it with).

The pressure is the hot pressure the radius shows, as the EKF's: the ideal-gas law (6) is
not applied in the filter; the warning monitor brings the cold reference to the estimated
temperature (tirevs.engine.warning). C_rr is not observable without the torque: it is nan.
docs/architecture.md has the design notes and the numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from tirevs import model
from tirevs.datatypes import Estimate, new_estimate
from tirevs.estimators.base import (
    HEAD,
    NAN,
    Estimator,
    EstimatorResult,
    InitialGuess,
    gain_layout,
    hold_measurements,
    layout,
    make_batch,
    pack_gains,
)
from tirevs.model import BAR_TO_PA, FASTMATH, I_AR, I_BR, I_CF, I_FZ, I_LAM0, I_MU0, I_PNOM, \
    I_RL, I_SLIPEFF, I_SPEEDK

#: the gains vector (:meth:`FreeRollGains.as_array`), by :class:`FreeRollGains` field name
GAIN = gain_layout("FreeRollGainIndex", (
    "q_pressure", "speed_step_mps", "omega_step_mps", "noise_tau_s", "v_min_mps",
    "accel_max_mps2", "v_hold_max_s", "t_ambient_degc", "jump_tau_s", "jump_threshold",
    "jump_var_bar2", "jump_hold_s", "pressure_min_bar", "pressure_max_bar", "driven", "tires"))
#: the state: the head, the pressure variance, the learnt relative variance of the radius
#: measurement, the jump detector's statistic and last jump, the last speed reference and
#: its time, the wheel's angle since then [rad] (nan: not known), the last wheel speed and
#: its time
STATE = layout("FreeRollState", [("p_var", 1), ("rel_var", 1), ("jump_stat", 1),
                                 ("jump_last", 1), ("v_last", 1), ("t_v", 1), ("angle", 1),
                                 ("w_last", 1), ("t_w", 1)], base=HEAD)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def free_slip(temp, p, v, omega, prm, u=math.nan, tires=1.0):
    """The wheel's slip, eq. (1)-(2): the rising branch of (2) at the adhesion the wheel
    needs. A free wheel (``u`` nan): ``mu = -(C_rr + C_f omega / (R F_z))``, eq. (5)
    (negative: braked by its rolling resistance and bearing friction); a driven one with
    wheel torque ``u`` [N m] over its ``tires`` (2 on a dual end, F_z being one tire's
    load): ``mu = (u / tires - C_f omega) / (R F_z)``, eq. (8) in steady state."""
    radius = model.effective_radius(p, v, prm)
    if math.isnan(u):
        need = -(model.crr(temp, p, v, prm) + prm[I_CF] * omega / (radius * prm[I_FZ]))
    else:
        need = (u / tires - prm[I_CF] * omega) / (radius * prm[I_FZ])
    if need == 0.0:
        return 0.0
    lam0 = prm[I_LAM0]
    mu0 = prm[I_MU0]
    disc = (mu0 * lam0) ** 2 - (need * lam0) ** 2
    if disc < 0.0:
        disc = 0.0
    return (mu0 * lam0 - math.sqrt(disc)) / need


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def pressure_of_radius(radius, v, prm):
    """Eq. (12)-(13) solved for the pressure [bar] at an effective radius [m]."""
    dr_pct = 100.0 * (radius / prm[I_RL] - 1.0)
    dp_pct = (dr_pct - prm[I_BR] * v * prm[I_SPEEDK]) / prm[I_AR]
    return prm[I_PNOM] * (1.0 + 0.01 * dp_pct)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _update_radius(s, x, t_new, dt, dist, angle, prm, g):
    """The radius over the last reference interval (``dist`` [m] rolled, ``angle`` [rad]
    turned), turned into a pressure by (12)-(13) and applied by a scalar Kalman update
    (with the jump detector)."""
    v = dist / dt
    temp = x[2]
    p = x[3]
    u = s[HEAD.u] if g[GAIN.driven] > 0.5 else NAN
    lam = free_slip(temp, p, v, angle / dt, prm, u, g[GAIN.tires])
    radius = dist / (angle * (1.0 - lam))
    r_pred = model.effective_radius(p, v, prm)
    e_rel = radius / r_pred - 1.0
    dp_drel = prm[I_PNOM] * r_pred / (prm[I_AR] * prm[I_RL])  # d P / d(R / R), by (12)
    p_var = s[STATE.p_var]
    # the noise floor, relative: the distance's two end speeds' quantisation (uniform,
    # step^2 / 12 each, halved by the trapezoid) and the wheel speed's (one step)
    sv = g[GAIN.speed_step_mps]
    sw = g[GAIN.omega_step_mps]
    floor = (sv * sv / 24.0 + sw * sw / 12.0) / (v * v)
    cur = s[STATE.rel_var] if s[STATE.rel_var] > floor else floor
    if dt < 10.0 * g[GAIN.noise_tau_s]:
        obs = e_rel * e_rel - p_var / (dp_drel * dp_drel)
        if obs > 9.0 * cur:
            obs = 9.0 * cur
        alpha = dt / (g[GAIN.noise_tau_s] + dt)
        s[STATE.rel_var] += alpha * (obs - s[STATE.rel_var])
        cur = s[STATE.rel_var] if s[STATE.rel_var] > floor else floor
    r_p = cur * dp_drel * dp_drel
    innov = pressure_of_radius(radius, v, prm) - p
    s_var = p_var + r_p
    x[3] = p + p_var / s_var * innov
    s[STATE.p_var] = p_var * r_p / s_var
    # jump detector: a persistent bias of the normalised innovation (as the EKF's)
    alpha = dt / (g[GAIN.jump_tau_s] + dt)
    s[STATE.jump_stat] += alpha * (innov / math.sqrt(s_var) - s[STATE.jump_stat])
    thr = g[GAIN.jump_threshold] * math.sqrt(alpha / (2.0 - alpha))
    if abs(s[STATE.jump_stat]) > thr and t_new - s[STATE.jump_last] > g[GAIN.jump_hold_s]:
        s[STATE.p_var] += g[GAIN.jump_var_bar2]
        s[STATE.jump_last] = t_new
        s[STATE.jump_stat] = 0.0


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _on_speed(s, x, t_new, v_m, prm, g):
    """A speed reference sample: close the interval since the last (its distance by the
    trapezoid, the wheel's angle to now), use it if it qualifies, open the next."""
    dt = t_new - s[STATE.t_v]
    w = s[STATE.w_last]
    since_w = t_new - s[STATE.t_w]
    angle = s[STATE.angle] + w * since_w
    dist = 0.5 * (s[STATE.v_last] + v_m) * dt
    if (0.0 < dt <= g[GAIN.v_hold_max_s] and since_w <= g[GAIN.v_hold_max_s]
            and angle > 0.0 and dist > g[GAIN.v_min_mps] * dt
            and abs(v_m - s[STATE.v_last]) < g[GAIN.accel_max_mps2] * dt
            and prm[I_SLIPEFF] > 0.5 and abs(prm[I_AR]) > 1e-9):
        _update_radius(s, x, t_new, dt, dist, angle, prm, g)
    # the next interval starts now: the part of the coming wheel-speed trapezoid before
    # now belongs to this one (nan until a wheel speed came)
    s[STATE.angle] = -w * since_w
    s[STATE.v_last] = v_m
    s[STATE.t_v] = t_new
    x[0] = v_m


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def freeroll_step(s, prm, g, t_new, v_m, w_m, u_m):
    """Advance to ``t_new`` and apply the sample's speed reference ``v_m`` and wheel speed
    ``w_m`` (nan = not in this sample); the torque ``u_m`` is ignored (none reaches a free
    wheel).

    The wheel's angle is the trapezoid of its speed samples; each interval between two
    speed reference samples gives one radius, distance over angle (so that the reference's
    and the wheel speed's different sample times do not matter).
    """
    dt = hold_measurements(s, t_new, v_m, w_m, u_m if g[GAIN.driven] > 0.5 else NAN)
    if dt < 0.0:
        return
    x = s[HEAD.x:HEAD.x + 4]
    if dt > 0.0:  # the thermal model (9)-(11), exact at the interval's speed
        v = x[0]
        t_sc = model.stationary_temperature(v, g[GAIN.t_ambient_degc], prm)
        x[2] = t_sc + (x[2] - t_sc) * math.exp(-dt / model.time_constant(v, prm))
        # the random walk runs on measured time only: a gate's hold (or a hole in the wheel
        # speed) is no evidence of a change, and its variance would hand the first noisy
        # interval after it the estimate (a_R 0.015: 1-3 % jumps after each brake or
        # retarder hold, then held); a change during it shows at the filter's own rate
        if not math.isnan(s[STATE.angle]):
            s[STATE.p_var] += g[GAIN.q_pressure] * dt
    s[HEAD.t] = t_new
    if not math.isnan(w_m):
        gap = t_new - s[STATE.t_w]
        if gap <= g[GAIN.v_hold_max_s]:
            s[STATE.angle] += 0.5 * (s[STATE.w_last] + w_m) * gap
        else:
            s[STATE.angle] = NAN  # a hole in the wheel's speed: this interval is lost
        s[STATE.w_last] = w_m
        s[STATE.t_w] = t_new
        x[1] = w_m
    if not math.isnan(v_m):
        _on_speed(s, x, t_new, v_m, prm, g)
    if x[3] < g[GAIN.pressure_min_bar]:
        x[3] = g[GAIN.pressure_min_bar]
    elif x[3] > g[GAIN.pressure_max_bar]:
        x[3] = g[GAIN.pressure_max_bar]


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def freeroll_hold(s):
    """A gate holds the radius (tirevs.engine.gates: a brake or ABS on the wheel, a driven
    wheel's torque not the bus's): the current interval is lost, the next starts at the
    next speed reference sample; the thermal model goes on (it needs no torque)."""
    s[STATE.angle] = NAN


_freeroll_batch = make_batch(freeroll_step)

#: J1939's speed resolution (SPN 84, 1592-1595, 904, 517: 1/256 km/h per bit) [m/s]
SPEED_STEP_MPS = 1.0 / 256.0 / 3.6
#: EBC2's relative wheel speeds (SPN 905-910: 1/16 km/h per bit) [m/s]
EBC2_STEP_MPS = 0.0625 / 3.6


@dataclass(frozen=True, slots=True)
class FreeRollGains:
    """Tuning of the free-rolling estimator (docs/architecture.md derives the defaults).

    ``q_pressure`` [bar^2/s]: the random walk of the pressure, ``r^2 T`` for a leak of rate
    r = 3e-3 bar/s (20 % of 9 bar in 10 min) seen over T = 60 s; it also covers the
    gas-law drift of a warming tire (about 1.5e-3 bar/s). ``speed_step_mps``,
    ``omega_step_mps``: the quantisation of the speed reference and of the wheel speed (the
    floor of the radius noise); ``noise_tau_s`` the time constant over which the radius
    noise above that floor is learnt, from ``meas_rel_std0``. An interval counts only above
    ``v_min_mps``, with ``|a| < accel_max_mps2`` (braking or driving torque on the wheel
    would add slip) and at most ``v_hold_max_s`` long.
    """

    q_pressure: float = 5.4e-4
    speed_step_mps: float = SPEED_STEP_MPS
    omega_step_mps: float = SPEED_STEP_MPS
    noise_tau_s: float = 30.0
    v_min_mps: float = 5.0
    accel_max_mps2: float = 1.0
    v_hold_max_s: float = 2.5
    sd0_pressure_bar: float = 1.0
    meas_rel_std0: float = 1e-3
    jump_tau_s: float = 2.0
    jump_threshold: float = 5.0
    jump_var_bar2: float = 1.0
    jump_hold_s: float = 2.0
    pressure_min_bar: float = 0.5
    pressure_max_bar: float = 20.0
    #: 1.0 on a driven wheel: its drive slip from the wheel torque, eq. (8) (the ``radius``
    #: estimator of driven wheels); 0.0 on a free one
    driven: float = 0.0
    #: tires on the wheel end (2: a dual, the truck's ``normal_force_n`` one tire's load,
    #: as the thermal model (11) takes it)
    tires: float = 1.0

    def as_array(self, t_ambient_degc: float) -> np.ndarray:
        return pack_gains(self, GAIN, t_ambient_degc)


class FreeRollingEstimator(Estimator):
    """Free-rolling wheel: radius against the speed reference, pressure by (12)-(13),
    temperature by (9)-(11); no C_rr (``freeroll``)."""

    name = "freeroll"
    gains_type = FreeRollGains
    _n_state = STATE.size

    def reset(self, initial: InitialGuess | None = None, *,
              sd_temperature_degc: float | None = None,
              sd_pressure_bar: float | None = None) -> None:
        super().reset(initial)
        g = self.gains
        sd_p = sd_pressure_bar if sd_pressure_bar else g.sd0_pressure_bar
        s = self._s
        s[STATE.p_var] = sd_p ** 2
        s[STATE.rel_var] = g.meas_rel_std0 ** 2
        s[STATE.jump_stat] = 0.0
        s[STATE.jump_last] = s[STATE.t_v] = s[STATE.t_w] = -1e9
        s[STATE.v_last] = s[STATE.w_last] = s[STATE.angle] = NAN

    def pressure_sd_bar(self) -> float:
        return float(math.sqrt(max(self._s[STATE.p_var], 0.0)))

    def estimate(self) -> Estimate:
        """The current estimate: radius (12) from the state; C_rr not available (nan)."""
        head = self._s[:HEAD.size].tolist()
        t, init = head[HEAD.t], head[HEAD.init]
        v, w, temp, p = head[HEAD.x:HEAD.x + 4]
        finite = abs(v) < math.inf and abs(w) < math.inf and abs(temp) < math.inf and \
            abs(p) < math.inf
        radius = float(model.effective_radius(p, v, self._prm)) if finite else NAN
        return new_estimate(t, v, w, temp, p * BAR_TO_PA, radius, NAN, finite and init == 1.0)

    def run(self, t: np.ndarray, v_meas: np.ndarray, omega_meas: np.ndarray,
            torque: np.ndarray) -> EstimatorResult:
        """As :meth:`Estimator.run`, with C_rr nan (not observable)."""
        r = super().run(t, v_meas, omega_meas, torque)
        return EstimatorResult(r.t, r.v, r.omega, r.temperature, r.pressure, r.radius,
                               np.full(r.t.shape[0], NAN))

    _kernel = staticmethod(freeroll_step)
    _batch_kernel = staticmethod(_freeroll_batch)
