"""The rank test (15)-(17) of tirevs.paper.observability: the sympy model against the compiled one,
the Lie-derivative Jacobian against finite differences, the paper's rank claim and the
degenerate parameter sets where a state drops out."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tirevs import model
from tirevs.model import ModelParams
from tirevs.paper.observability import (
    build_observability_model,
    compare_with_model,
    finite_difference_lie_rows,
    observability_along,
    observability_at,
    regular_points,
)
from tirevs.sim import PAPER_SCENARIO, load_scenario, simulate

pytestmark = pytest.mark.timeout(60)

T_INDEX, P_INDEX = 2, 3

# the options of ModelParams that change the formulas the symbolic model restates
OPTION_SETS = [
    {},
    {"empirical_speed_unit": "mps", "tau_sign": -1.0},
    {"slip_radius": "loaded"},
    {"torque_arm_radius": "loaded", "normal_force_n": 45000.0},
]


def random_regular_points(params: ModelParams, n: int, seed: int, max_slip: float = 0.3):
    """States with slips up to +-max_slip, speeds 2-35 m/s, and torques and ambient
    temperatures spanning a truck's range; all inside the region the symbolic model covers."""
    rng = np.random.default_rng(seed)
    prm = params.to_array()
    v = rng.uniform(2.0, 35.0, n)
    p = rng.uniform(6.0, 10.0, n)
    lam = rng.uniform(-max_slip, max_slip, n)
    radius = np.array([model.effective_radius(pi, vi, prm) for pi, vi in zip(p, v)])
    r_slip = radius if params.slip_radius == "effective" else params.loaded_radius_m
    omega = v / (r_slip * (1.0 - lam))
    x = np.column_stack([v, omega, rng.uniform(0.0, 90.0, n), p])
    u = rng.uniform(-8000.0, 8000.0, n)
    t_amb = rng.uniform(-10.0, 40.0, n)
    assert regular_points(params, x).all()
    return x, u, t_amb


@pytest.fixture(scope="module")
def paper_short():
    """The paper's scenario cut to 20 s and sampled at 0.1 s (201 samples)."""
    sc = load_scenario(PAPER_SCENARIO)
    sc = dataclasses.replace(sc, duration_s=20.0,
                             measurement=dataclasses.replace(sc.measurement, period_s=0.1))
    return sc, simulate(sc)


@pytest.mark.parametrize("changes", OPTION_SETS)
def test_symbolic_model_equals_compiled_model(changes):
    params = ModelParams().replace(**changes)
    x, u, t_amb = random_regular_points(params, 25, seed=7)
    sym, ref = compare_with_model(params, x, u, t_amb)
    # both evaluate the same formulas in float64: they differ by rounding only. The atol
    # (1e-12 in m/s^2, rad/s^2, degC/s) covers a v_dot that is a small difference of forces
    # of up to 5e4 N / 5200 kg.
    np.testing.assert_allclose(sym, ref, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("changes", [OPTION_SETS[0], OPTION_SETS[2]])
def test_lie_rows_match_finite_differences(changes):
    params = ModelParams().replace(**changes)
    # slips below 15 %: away from the adhesion peak (lambda_0 = 25 %), where d F_x / d lambda
    # vanishes and a row-relative tolerance would measure the truncation error against ~0
    x, u, t_amb = random_regular_points(params, 10, seed=11, max_slip=0.15)
    obs = build_observability_model(params)
    jac = obs.jacobian(x, u, t_amb)
    # the f the Lie derivatives were built from is the model too (eta = 0)
    rhs = obs.rhs(x, u, t_amb)
    np.testing.assert_allclose(rhs[:, :3], compare_with_model(params, x, u, t_amb)[1],
                               rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(rhs[:, 3], 0.0)
    # v_dot is linear in T, so its step can be large (no truncation error) while it keeps
    # the rounding small; the other steps are ~1e-6 of the state.
    steps = (1e-5, 1e-5, 1e-2, 1e-5)
    fd = finite_difference_lie_rows(params, x, u, t_amb, steps=steps)
    # the h rows are the identity on (v, omega)
    np.testing.assert_array_equal(jac[:, :2, :], np.broadcast_to(np.eye(2, 4), (10, 2, 4)))
    # Central differences. Truncation: ~(slip step / lambda_0)^2 times the curvature-to-slope
    # ratio of eq. (2), within ~3x of its zero-slip value below 15 % slip, so
    # (5e-6 / 0.25)^2 * 3 ~ 1e-9 relative. Rounding: ~eps |F_x / M| / step <= 2e-16 * 9 / 2e-5
    # ~ 1e-10 against rows of size >= 1e-3, and 2e-16 * 9 / 2e-2 ~ 1e-13 against the T column's
    # ~1e-4. rtol 1e-6 leaves a margin of 100. Entries are compared against their row's
    # largest entry, the T column (1e4-1e6 times smaller than the rest) on its own.
    rows = jac[:, 2:4, :]
    scale = np.abs(rows).max(axis=2, keepdims=True)
    np.testing.assert_array_less(np.abs(fd - rows), np.broadcast_to(1e-6 * scale, rows.shape))
    np.testing.assert_allclose(fd[:, :, T_INDEX], rows[:, :, T_INDEX], rtol=1e-6, atol=0.0)


def test_temperature_enters_only_through_rolling_resistance():
    """d v_dot / dT = -F_z (P / P_nom)^alpha b_T / M from eq. (5); d omega_dot / dT = 0."""
    params = ModelParams()
    x, u, t_amb = random_regular_points(params, 10, seed=3)
    jac = build_observability_model(params).jacobian(x, u, t_amb)
    expected = (-params.fz_n * (x[:, P_INDEX] / params.nominal_pressure_bar)
                ** params.crr_pressure_exponent
                * params.crr_temp_permille_per_degc * 1e-3 / params.quarter_car_mass_kg)
    np.testing.assert_allclose(jac[:, 2, T_INDEX], expected, rtol=1e-12)
    np.testing.assert_array_equal(jac[:, 3, T_INDEX], 0.0)


def test_paper_scenario_has_full_rank(paper_short):
    """The paper's claim (section IV-B): rank 4 all along the trajectory.

    It holds, in floating point and after scaling, but the temperature direction is weak:
    T reaches the outputs only through d v_dot / dT (about 1.3e-4 m/s^2 per degC), so the
    smallest scaled singular value is bounded by the norm of the scaled T column.
    """
    sc, res = paper_short
    params = sc.plant_params()
    rep = observability_along(res, params, n_points=20,
                              t_ambient_degc=sc.ambient_temperature_degc)
    assert rep.regular.all()
    assert len(rep.t) == 20 and rep.t[0] == 0.0 and rep.t[-1] == pytest.approx(20.0)
    np.testing.assert_array_equal(rep.rank, 4)
    np.testing.assert_array_equal(rep.rank_scaled, 4)
    s = rep.summary()
    assert s["rank_min"] == s["rank_max"] == 4 and s["full_rank_fraction"] == 1.0
    assert s["weakest_state"] == "T" and s["weakest_state_fraction"] == 1.0

    # s_min <= |J e_T| for the unit vector e_T (Courant-Fischer): a bound, not a fit
    js = rep.jacobian * rep.state_scale
    js = js / np.linalg.norm(js, axis=2, keepdims=True)
    t_column = np.linalg.norm(js[:, :, T_INDEX], axis=1)
    assert np.all(rep.singular_values_scaled[:, -1] <= t_column * (1 + 1e-12))
    assert np.all(t_column < 1e-3)
    np.testing.assert_allclose(rep.cond_scaled, rep.singular_values_scaled[:, 0]
                               / rep.singular_values_scaled[:, -1])
    assert "rank min/median/max 4/4/4" in rep.format_table()


@pytest.mark.parametrize("changes, lost", [
    # b_T = 0: T leaves v_dot and omega_dot, and no Lie derivative of h depends on it
    ({"crr_temp_permille_per_degc": 0.0}, T_INDEX),
    # no pressure in the radius (a_R = 0) nor in C_rr (alpha = 0): P drops out likewise
    ({"radius_pressure_pct_per_pct": 0.0, "crr_pressure_exponent": 0.0}, P_INDEX),
])
def test_degenerate_parameters_lose_a_state(paper_short, changes, lost):
    sc, res = paper_short
    params = sc.plant_params().replace(**changes)
    rep = observability_along(res, params, n_points=10)
    np.testing.assert_array_equal(rep.jacobian[:, :, lost], 0.0)
    np.testing.assert_array_equal(rep.rank, 3)
    np.testing.assert_array_equal(rep.rank_scaled, 3)
    # the lost column is exactly zero; the SVD may still return s_min ~ eps * s_max
    eps = np.finfo(float).eps
    assert np.all(rep.singular_values[:, -1] <= 8 * eps * rep.singular_values[:, 0])
    expected = np.zeros(4)
    expected[lost] = 1.0
    np.testing.assert_allclose(rep.weakest_scaled, np.broadcast_to(expected, (10, 4)),
                               atol=1e-12)
    assert rep.summary()["full_rank_fraction"] == 0.0


def test_points_outside_the_regular_region_are_flagged():
    params = ModelParams()
    x = np.array([[14.0, 28.5, 30.0, 8.2],     # regular
                  [-1.0, -2.0, 30.0, 8.2],     # reversing
                  [0.1, 0.2, 30.0, 8.2]])      # R omega below the slip floor
    rep = observability_at(params, x, 150.0)
    np.testing.assert_array_equal(rep.regular, [True, False, False])
    np.testing.assert_array_equal(rep.rank, [4, -1, -1])
    assert np.isnan(rep.cond[1:]).all()
    assert rep.summary()["n_regular"] == 1 and rep.summary()["rank_min"] == 4
    assert "outside the regular region" in rep.format_table()


def test_too_many_points_is_an_error(paper_short):
    _, res = paper_short
    with pytest.raises(ValueError, match="exceeds"):
        observability_along(res, ModelParams(), n_points=len(res.t) + 1)
