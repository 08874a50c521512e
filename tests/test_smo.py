"""The sliding-mode observers of eq. (18).

The literal observer (Table III gains, pure ``sign``) must fail the way docs/smo-analysis.md
says it does; the corrected one must converge against plants whose parameters differ from
its own (Table III cases 4 and 5) at the paper's 0.2 ms and at a 20 ms CAN period; and
``update`` must be the very same computation as ``run``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scenarios import DROP, short

from tirevs import model
from tirevs.datatypes import Sample
from tirevs.estimators import InitialGuess, make_estimator
from tirevs.estimators.smo import (
    CorrectedSlidingModeObserver,
    SlidingModeObserver,
    SmoGains,
    design_gains,
    sensitivities,
)
from tirevs.model import BAR_TO_PA, ModelParams
from tirevs.sim import simulate

pytestmark = pytest.mark.timeout(120)

MISMATCH = {
    "case4": {"tau0_s": 2000.0, "tau_inf_s": 1000.0},
    "case5": {"optimal_slip": 0.2, "max_adhesion": 0.8},
}
NOISE_REL = 0.005  # the scenario's relative standard deviation of v and omega
SENS = sensitivities()  # at section IV's operating point: 14 m/s, 25 degC, 8.2 bar


def _run(name, sc, gains=None):
    r = simulate(sc)
    est = make_estimator(name, sc.truck_params(), gains)
    return r, est, est.run(r.t, r.v_meas, r.omega_meas, r.torque_meas)


def _static_error_gains(l1, l2):
    """Quasi-static output errors (e1 [m/s], e2 [rad/s]) per bar of P~ = P - P^.

    The (v, omega) part of the error dynamics, x~' = (A - diag(L1, L2)) x~ + b_P P~, at
    section IV's steady state; its equilibrium is what the switching terms see.
    """
    prm = ModelParams().to_array()
    v, temp, p = 14.0, 25.0, 8.2
    w, u, _ = model.steady_state(v, temp, p, prm)
    x = np.array([v, w, temp, p])
    f0 = np.array(model.derivatives(*x, u, 25.0, prm)[:2])
    jac = np.zeros((2, 4))
    for j in range(4):
        dx = np.zeros(4)
        dx[j] = 1e-6 * (abs(x[j]) + 1.0)
        jac[:, j] = (np.array(model.derivatives(*(x + dx), u, 25.0, prm)[:2]) - f0) / dx[j]
    return -np.linalg.solve(jac[:, :2] - np.diag([l1, l2]), jac[:, 3])


# --- (i) the literal observer: eq. (18) as printed ------------------------------------------

def test_literal_gains_are_table_iii():
    g = SlidingModeObserver.default_gains()
    assert (g.l1_per_s, g.l2_per_s, g.l3_degc_per_s, g.l4_bar_per_s) == (0.1, 200.0, 1e4, 100.0)
    assert g.phi1_mps == g.phi2_radps == 0.0  # pure sign()
    assert make_estimator("literal").gains == g


def test_literal_pressure_runs_away_at_l4(paper_scenario):
    """A harder tire rolls on a larger radius: d(omega)/dP < 0. From the paper's guess
    (P^ = 7.4 < P = 8.2) omega^ is above omega, e2 < 0 and ``+L4 sign(e2)`` lowers P^ further,
    at exactly L4 as long as sign(e2) stays -1."""
    assert SENS.domega_dP < 0.0
    sc = short(paper_scenario, duration_s=2.0)
    r, est, res = _run("literal", sc)
    l4, h = est.gains.l4_bar_per_s, est.gains.h_max_s
    window = (r.t > 0.002) & (r.t < 0.05)
    slope = np.polyfit(r.t[window], res.pressure[window], 1)[0]
    # one substep of the other sign in the 48 ms window would move the slope by 2 L4 h / 48 ms
    np.testing.assert_allclose(slope, -l4, atol=2.0 * l4 * h / 0.048)
    # and it never comes back: P^ passes 0 bar after 7.4 / L4 = 74 ms and stays far below P
    assert np.all(np.abs(res.pressure[r.t > 0.1] - r.pressure[r.t > 0.1]) > 5.0)


def test_literal_e2_carries_little_pressure_information():
    """With L2 = 200 omega^ follows omega_m; a bar of P~ leaves only a few hundredths of a
    rad/s in e2 (the 0.5 % noise is 0.14 rad/s per sample) and shows up in e1 instead. With
    L2 = 0 the model's slip dynamics tie omega^ to v^ / R^ and e2 = d(omega)/dP P~."""
    e1, e2 = _static_error_gains(0.1, 200.0)
    assert abs(e2) < 0.05 and e1 > 0.4
    e1, e2 = _static_error_gains(0.1, 0.0)
    np.testing.assert_allclose(e2, SENS.domega_dP, rtol=0.03)


def test_literal_with_pressure_sign_flipped_converges(paper_scenario):
    """The same observer with only -L4 sign(e2), from the paper's guess for T and P but the
    true speeds: P^ closes the 0.8 bar gap at L4 (8 ms) and then chatters. The relay, dithered
    by the noise, acts as a linear gain b = L4 sqrt(2/pi) |de2/dP| / sigma_w while each step
    moves P^ by L4 h, so the chatter's standard deviation is about L4 sqrt(h / (2 b))."""
    sc = short(paper_scenario, duration_s=2.0)
    r = simulate(sc)
    guess = InitialGuess(r.v[0], r.omega[0], 27.0, 7.4)
    est = make_estimator("literal", sc.truck_params(), {"l4_bar_per_s": -100.0}, guess)
    res = est.run(r.t, r.v_meas, r.omega_meas, r.torque_meas)
    l4, h = 100.0, est.gains.h_max_s
    _, de2_dp = _static_error_gains(0.1, 200.0)
    b = l4 * math.sqrt(2.0 / math.pi) * abs(de2_dp) / (NOISE_REL * r.omega[0])
    chatter = l4 * math.sqrt(h / (2.0 * b))
    reached = r.t[np.argmax(np.abs(res.pressure - r.pressure) < chatter)]
    assert 0.0 < reached < 1.2 * (r.pressure[0] - 7.4) / l4
    settled = r.t > 0.5
    err = res.pressure[settled] - r.pressure[settled]
    assert np.sqrt(np.mean(err ** 2)) < chatter
    assert abs(err.mean()) < chatter / 3.0


def test_literal_with_pressure_sign_flipped_follows_the_speed_error(paper_scenario):
    """From the paper's guess (v^ 1 m/s too high) the sign-corrected pressure channel makes
    R^ = v^ / omega: P^ - P = (v^ - v) / (R |d omega / dP|), 2 bar per m/s, and the speed
    error decays only at about L1 = 0.1 1/s. (The temperature channel is switched off to
    keep its own failure out of this.)"""
    sc = short(paper_scenario, duration_s=10.0)
    r, est, res = _run("literal", sc, {"l4_bar_per_s": -100.0, "l3_degc_per_s": 0.0})
    for a, b in ((2.0, 5.0), (5.0, 10.0)):
        k = (r.t >= a) & (r.t < b)
        dv = np.mean(res.v[k] - r.v[k])
        dp = np.mean(res.pressure[k] - r.pressure[k])
        assert dv > 0.3  # still far from converged after seconds
        np.testing.assert_allclose(dp, dv / (SENS.radius_m * abs(SENS.domega_dP)), rtol=0.05)


# --- the corrected observer's design --------------------------------------------------------

def test_corrected_gains_follow_the_sensitivities():
    g = CorrectedSlidingModeObserver.default_gains()
    assert g == design_gains(ModelParams())
    # signs: d(v')/dT > 0 (b_T < 0: warmer tire, less rolling resistance), d(omega)/dP < 0
    assert SENS.dvdot_dT > 0.0 and g.l3_degc_per_s > 0.0
    assert SENS.domega_dP < 0.0 and g.l4_bar_per_s < 0.0
    assert g.l2_per_s == 0.0
    # temperature loop: omega_n^2 = c L3 / phi1 at the design layer (twice the floor), and
    # L1 = 2 zeta omega_n with zeta = 1
    omega_n = math.sqrt(SENS.dvdot_dT * g.l3_degc_per_s / (2.0 * g.phi1_mps))
    np.testing.assert_allclose(omega_n, 0.05, rtol=1e-9)
    np.testing.assert_allclose(g.l1_per_s, 2.0 * omega_n, rtol=1e-9)
    # pressure loop: bandwidth inside the layer |L4 domega_dP| / phi2
    np.testing.assert_allclose(abs(g.l4_bar_per_s * SENS.domega_dP) / g.phi2_radps, 0.75)
    # the sizes are physical: L3 is a few times the fastest heating of the tire (0.05 degC/s),
    # L4 follows a 20 % pressure loss in about half a second
    tau = model.time_constant(14.0, ModelParams().to_array())
    heating = (model.stationary_temperature(14.0, 25.0, ModelParams().to_array()) - 25.0) / tau
    assert heating < g.l3_degc_per_s < 10.0 * heating
    assert 0.2 * 8.2 / 1.0 < abs(g.l4_bar_per_s) < 0.2 * 8.2 / 0.25


@pytest.mark.parametrize("bad", [{"h_max_s": 0.0}, {"phi1_mps": -1.0},
                                 {"reach_gain": 1.0, "reach_phi_radps": 0.0},
                                 {"pressure_min_bar": 5.0, "pressure_max_bar": 1.0},
                                 {"l3_degc_per_s": math.nan}])
def test_gains_are_checked(bad):
    with pytest.raises(ValueError):
        SmoGains(**bad)


# --- (ii) the corrected observer against mismatched plants ----------------------------------

def _temperature_bound(gains, period_s, t_end, plant):
    """|T~| the corrected observer may still have at t_end [degC], from its linear loop.

    Near the solution the temperature channel is v~' = c T~ - L1 v~, T~' = -K z1 with
    K = L3 / phi1 (phi1 widened to 3 sigma of the filtered noise at this period), so
    omega_n^2 = K c and zeta = L1 / (2 omega_n). The bound adds the decay of the 2 degC
    initial error from the moment the injection starts, the steady error of a wrong time
    constant (the heating rate error d gives 2 zeta d / omega_n) and 3 sigma of the noise the
    loop lets through (stationary covariance of the loop driven by the speed noise).
    """
    c = SENS.dvdot_dT
    sigma_v = NOISE_REL * 14.0
    z_sd = sigma_v * math.sqrt(period_s / (2.0 * gains.eoi_tau_s + period_s))
    phi1 = max(gains.phi1_mps, gains.noise_sigmas * z_sd)
    k = gains.l3_degc_per_s / phi1
    omega_n = math.sqrt(k * c)
    zeta = gains.l1_per_s / (2.0 * omega_n)
    t1 = t_end - gains.temperature_delay_s
    if zeta >= 1.0:
        decay = (1.0 + omega_n * t1) * math.exp(-omega_n * t1)
    else:
        decay = math.exp(-zeta * omega_n * t1) / math.sqrt(1.0 - zeta ** 2)
    prm = ModelParams().to_array()
    plant_prm = ModelParams().replace(**plant).to_array()
    gap = model.stationary_temperature(14.0, 25.0, prm) - 27.0
    d = gap * abs(1.0 / model.time_constant(14.0, prm) - 1.0 / model.time_constant(14.0,
                                                                                    plant_prm))
    # stationary covariance of (v~, T~) driven by e1's white noise, PSD sigma_v^2 Ts
    a = np.array([[-gains.l1_per_s, c], [-k, 0.0]])
    b = np.array([-gains.l1_per_s, -k])
    q = np.outer(b, b) * sigma_v ** 2 * period_s
    # A P + P A^T = -Q for symmetric P = [[p0, p1], [p1, p2]]
    lyap = np.array([[2 * a[0, 0], 2 * a[0, 1], 0.0],
                     [a[1, 0], a[0, 0] + a[1, 1], a[0, 1]],
                     [0.0, 2 * a[1, 0], 2 * a[1, 1]]])
    p0, p1, p2 = np.linalg.solve(lyap, -np.array([q[0, 0], q[0, 1], q[1, 1]]))
    return 2.0 * decay + 2.0 * zeta * d / omega_n + 3.0 * math.sqrt(p2)


@pytest.mark.parametrize("period_s, duration_s", [(2e-4, 60.0), (0.02, 120.0)])
@pytest.mark.parametrize("case", sorted(MISMATCH))
def test_corrected_converges_against_mismatched_plant(paper_scenario, case, period_s,
                                                      duration_s):
    sc = short(paper_scenario, duration_s=duration_s, period_s=period_s, events=(DROP,),
               plant=MISMATCH[case])
    r, est, res = _run("corrected", sc)
    g = est.gains
    # Pressure, away from the start and the 2 s after each jump of the 20 % drop. After a
    # jump the reaching term overshoots by at most 16 % of it (damping 0.5), i.e. 0.26 bar,
    # and the layer's bandwidth of 0.75 1/s takes that to 0.06 bar (0.8 %) in 2 s. At 20 ms
    # add 5 sigma of the in-layer noise (sigma_w / |domega/dP| sqrt(b Ts / 2) = 0.012 bar)
    # and one reaching kick on a 5-sigma run of noise (2 sigma of the filtered residual
    # beyond its 3 sigma band, 0.12 bar): 1.5 %.
    after = ((r.t >= 20.0) & (r.t < 22.0)) | ((r.t >= 25.0) & (r.t < 27.0))
    settled = (r.t > 5.0) & ~after
    p_tol = 0.01 if period_s < 1e-3 else 0.015
    p_err = np.abs(res.pressure - r.pressure) / r.pressure
    assert p_err[settled].max() < p_tol
    # the radius follows through (12): a_R = 0.3 % of radius per % of pressure, plus b_R v~
    r_err = np.abs(res.radius - r.radius) / r.radius
    assert r_err[settled].max() < 0.3 * p_tol + 0.0004
    # the drop is seen within one second: below 90 % of the pressure before it
    during = (r.t > 21.0) & (r.t < 25.0)
    assert np.all(res.pressure[during] < 0.9 * r.pressure[np.searchsorted(r.t, 19.9)])
    # Temperature, seen only through C_rr: the error left at the end (mean of the last 5 s)
    end = r.t > duration_s - 5.0
    t_err = abs(np.mean(res.temperature[end] - r.temperature[end]))
    bound = _temperature_bound(g, period_s, duration_s, MISMATCH[case])
    assert bound < 2.0  # the bound itself says more than "not worse than the 2 degC guess"
    assert t_err < bound
    assert np.all(np.isfinite(res.temperature)) and np.all(np.isfinite(res.pressure))


def test_corrected_holds_measurements_at_100ms(paper_scenario):
    """At a 100 ms period the measurements are held for 500 substeps and the boundary layers
    widen with the noise of their arguments. In the layer the pressure noise is
    sigma_w / |domega/dP| sqrt(b Ts / 2) = 0.027 bar (0.33 %); the reaching filter (50 ms)
    no longer averages samples, so a 5-sigma sample kicks P^ by the 2 sigma beyond the band,
    0.2 bar (2.4 %)."""
    sc = short(paper_scenario, duration_s=40.0, period_s=0.1, events=(DROP,))
    r, est, res = _run("corrected", sc)
    after = ((r.t >= 20.0) & (r.t < 23.0)) | ((r.t >= 25.0) & (r.t < 28.0))
    settled = (r.t > 5.0) & ~after
    p_err = np.abs(res.pressure - r.pressure) / r.pressure
    assert p_err[settled].mean() < 0.8 * 0.0033 * 2.0  # mean |N(0, s)| = 0.8 s, 2x margin
    assert p_err[settled].max() < 5 * 0.0033 + 0.024
    assert np.all(res.pressure[(r.t > 22.0) & (r.t < 25.0)] < 0.9 * 8.3)


# --- (iii) update(sample) is run() -----------------------------------------------------------

@pytest.mark.parametrize("name", ["literal", "corrected"])
def test_update_equals_run(paper_scenario, name):
    sc = short(paper_scenario, duration_s=3.0, period_s=0.01)
    r = simulate(sc)
    v, w, u = r.v_meas.copy(), r.omega_meas.copy(), r.torque_meas.copy()
    v[50] = np.nan  # missing values are held, in both paths
    w[120] = np.nan
    u[0] = np.nan  # no torque yet: nothing is integrated until it comes
    batch = make_estimator(name, sc.truck_params()).run(r.t, v, w, u)
    one = make_estimator(name, sc.truck_params())
    states = np.array([[e.v_mps, e.omega_radps, e.temperature_degc, e.pressure_pa]
                       for e in (one.update(Sample(*x)) for x in zip(r.t, v, w, u))])
    np.testing.assert_array_equal(states[:, 0], batch.v)
    np.testing.assert_array_equal(states[:, 1], batch.omega)
    np.testing.assert_array_equal(states[:, 2], batch.temperature)
    np.testing.assert_array_equal(states[:, 3], batch.pressure * BAR_TO_PA)
    # a sample older than the last is ignored
    before = one.state
    one.update(Sample(1.0, 20.0, 40.0, 100.0))
    np.testing.assert_array_equal(one.state, before)
