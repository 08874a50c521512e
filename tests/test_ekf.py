"""The EKF against plants whose parameters differ from its own (Table III cases 4 and 5)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scenarios import DROP, short

from tirevs.datatypes import Sample
from tirevs.estimators import InitialGuess, make_estimator
from tirevs.sim import simulate

MISMATCH = {
    "case4": {"tau0_s": 2000.0, "tau_inf_s": 1000.0},
    "case5": {"optimal_slip": 0.2, "max_adhesion": 0.8},
}


def _run(sc):
    r = simulate(sc)
    est = make_estimator("ekf", sc.truck_params())
    return r, est, est.run(r.t, r.v_meas, r.omega_meas, r.torque_meas)


@pytest.mark.parametrize("period_s", [2e-4, 0.02])
@pytest.mark.parametrize("case", sorted(MISMATCH))
def test_converges_against_mismatched_plant(paper_scenario, case, period_s):
    sc = short(paper_scenario, duration_s=40.0, period_s=period_s, events=(DROP,),
               plant=MISMATCH[case])
    r, est, res = _run(sc)
    # away from the edges of the 20 % drop (the estimator needs a few samples to see it)
    edges = (np.abs(r.t - 20.0) < 1.0) | (np.abs(r.t - 25.0) < 1.0)
    settled = (r.t > 10.0) & ~edges
    p_err = np.abs(res.pressure - r.pressure) / r.pressure
    r_err = np.abs(res.radius - r.radius) / r.radius
    # the bus issue's tolerances: pressure within 1 %, radius within 0.1 %
    assert p_err[settled].max() < 0.01
    assert r_err[settled].max() < 0.001
    # the drop itself is tracked: 20 % lower pressure seen within 1 s
    during = (r.t > 21.0) & (r.t < 25.0)
    assert np.all(res.pressure[during] < 0.9 * 8.3)
    # Temperature is seen only through C_rr (0.68 N of rolling resistance per degC, against
    # the 5.2 t quarter car's inertia): the information grows like (samples * window^2), so
    # 40 s at 0.2 ms pins it well, while at 20 ms (100 times fewer samples) the 2 degC
    # initial error has only started to shrink.
    t_err = abs(res.temperature[-1] - r.temperature[-1])
    assert t_err < (0.5 if period_s < 1e-3 else 2.0)
    # the filter is consistent: final errors inside 4 sigma of its own covariance
    sd = np.sqrt(np.diag(est.covariance))
    assert abs(res.pressure[-1] - r.pressure[-1]) < 4 * sd[3]
    assert t_err < 4 * sd[2]


def test_update_equals_run(paper_scenario):
    sc = short(paper_scenario, duration_s=3.0, period_s=0.01)
    r = simulate(sc)
    batch = make_estimator("ekf", sc.truck_params()).run(r.t, r.v_meas, r.omega_meas,
                                                        r.torque_meas)
    est = make_estimator("ekf", sc.truck_params())
    for k, sample in enumerate(r.samples()):
        e = est.update(sample)
        assert e.t_s == r.t[k]
    assert e.pressure_pa == batch.pressure[-1] * 1e5
    assert e.temperature_degc == batch.temperature[-1]
    assert e.radius_m == batch.radius[-1]
    assert e.valid


def test_missing_values_and_old_samples(paper_scenario):
    est = make_estimator("ekf", paper_scenario.truck_params(),
                         initial=InitialGuess(14.0, 28.6, 25.0, 8.2))
    e = est.update(Sample(0.0, v_mps=14.0))
    assert not e.valid  # no torque yet
    est.update(Sample(0.01, omega_radps=28.6))
    e = est.update(Sample(0.02, torque_nm=152.0))
    assert e.valid and math.isfinite(e.pressure_pa)
    before = est.state
    e2 = est.update(Sample(0.015, 99.0, 99.0, 99.0))  # older than the last: ignored
    np.testing.assert_array_equal(est.state, before)
    assert e2.t_s == 0.02


def test_unknown_estimator_and_gain():
    with pytest.raises(ValueError, match="unknown estimator"):
        make_estimator("kalman")
    with pytest.raises(ValueError, match="unknown gain"):
        make_estimator("ekf", gains={"q_psi": 1.0})


def test_low_speed_keeps_the_substep_stable(paper_scenario):
    # the slip mode stiffens as 1/omega: at 2 m/s it is ~3000 1/s, where a fixed 1 ms Euler
    # substep would blow up; the substep follows it
    from tirevs.sim.scenario import SpeedProfile
    sc = short(paper_scenario, duration_s=60.0, period_s=0.02,
               speed=SpeedProfile("table", points=((0.0, 14.0), (20.0, 2.0), (40.0, 2.0),
                                                   (60.0, 8.0))))
    sc = dataclasses.replace(sc, initial=dataclasses.replace(sc.initial, omega_radps=28.6))
    r = simulate(sc)
    res = make_estimator("ekf", sc.truck_params()).run(r.t, r.v_meas, r.omega_meas,
                                                       r.torque_meas)
    assert np.all(np.isfinite(res.pressure)) and np.all(np.isfinite(res.temperature))
    slow = (r.t > 25.0) & (r.t < 40.0)
    assert np.max(np.abs(res.pressure[slow] - r.pressure[slow]) / r.pressure[slow]) < 0.01
