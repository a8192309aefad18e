"""Plant (27) compiled from its bundled plant file, against a hand-written reference; its
nominal LPV form, the disturbance generator and the RK4 stepper."""

import math

import numpy as np
import pytest

import plant_models
from plant_models.disturbance import Disturbance, eta, splitmix64, uniform01
from reference_plants import PAPER27_DEFAULTS, paper27_lpv, paper27_rhs
from tpsmc.runtime.errors import PlantDivergedError
from tpsmc.runtime.integrate import n_substeps, rk4_step, step_plant

PLANT = plant_models.get_plant("paper27")
Paper27Params = PLANT.params_type
rhs, lpv = PLANT.rhs, PLANT.lpv


def test_bundled_paper27_defaults_are_the_papers():
    p = Paper27Params()
    assert {k: getattr(p, k) for k in PAPER27_DEFAULTS} == PAPER27_DEFAULTS
    assert type(p).__name__ == "Paper27Params"


def test_generated_rhs_equals_the_hand_written_27_bit_for_bit():
    """The plant file writes (27) in the reference's operation order: the same bits."""
    rng = np.random.default_rng(27)
    p = Paper27Params(d1=0.25, d2=-0.1, d3=0.5, db=0.7)
    for _ in range(2000):
        t, x = rng.uniform(0, 20), rng.uniform(-3, 3, 3)
        u, w = rng.uniform(-8, 8), rng.uniform(-0.1, 0.1)
        np.testing.assert_array_equal(rhs(t, x, u, w, p), paper27_rhs(t, x, u, w, p))
    P = rng.uniform(-3, 3, (50, 1))
    np.testing.assert_array_equal(lpv(P), paper27_lpv(P))


def test_rhs_matches_equation_27_by_hand():
    p = Paper27Params()
    t, x, u, w = 0.7, np.array([0.4, -0.2, 0.9]), 0.3, 0.02
    expected_x3 = (-(1 + 0.3 * math.sin(t)) * 0.4 ** 2 - (1.5 + 0.2 * math.cos(t)) * -0.2
                   - (1 + 0.4 * math.sin(t)) * 0.9 + (3 + math.cos(0.4)) * 0.3 + 0.02)
    np.testing.assert_allclose(rhs(t, x, u, w, p), [-0.2, 0.9, expected_x3], rtol=0, atol=1e-15)


@pytest.mark.parametrize("x1", [-3.0, -1.2, 0.0, 0.5, 3.0])
def test_nominal_rhs_equals_lpv_form(x1):
    """f0(x) + b0 u = A(x1) x + B u exactly (the LPV form is exact, docs/method.md, section 1)."""
    nominal = Paper27Params().nominal()
    x = np.array([x1, 0.3, -0.7])
    u = -0.4
    S = lpv([x1])
    np.testing.assert_allclose(rhs(1.3, x, u, 0.0, nominal), S[:, :3] @ x + S[:, 3] * u,
                               rtol=0, atol=1e-15)


def test_lpv_vectorized_and_shape_errors():
    P = np.linspace(-3, 3, 7)[:, None]
    S = lpv(P)
    assert S.shape == (7, 3, 4)
    np.testing.assert_array_equal(S[:, 2, 0], -P[:, 0])
    with pytest.raises(ValueError, match=r"p must have N = 1 entries per point"):
        lpv([1.0, 2.0])


def test_nominal_removes_uncertainty_and_disturbance():
    nom = Paper27Params(d1=0.1, w_seed=3).nominal()
    assert (nom.d1, nom.d2, nom.d3, nom.db, nom.w_offset, nom.w_amplitude) == (0, 0, 0, 0, 0, 0)
    assert nom.w_seed == 3 and nom.x0 == (0.0, 0.0, -0.35)


@pytest.mark.parametrize("field, value, match", [
    ("x0", (0.0, 1.0), "x0 must have 3 entries"),
    ("internal_step", 0.0, "internal_step must be > 0"),
    ("w_hold", -1e-3, "w_hold must be > 0"),
    ("d1", float("nan"), "d1 must be finite"),
    ("w_amplitude", -0.1, "w_amplitude must be >= 0"),
    ("w_seed", 1.5, "w_seed must be an integer"),
])
def test_params_validation(field, value, match):
    with pytest.raises(ValueError, match=match):
        Paper27Params(**{field: value})


def test_with_params_rejects_unknown_names():
    with pytest.raises(TypeError, match=r"unknown parameter\(s\) \['dx'\]"):
        PLANT.with_params(PLANT.default_params(), dx=1.0)


def test_splitmix64_reference_vectors():
    """Vigna's SplitMix64: state 0 and the widely used state 1234567 test vectors."""
    assert [splitmix64(0, j) for j in range(3)] == [
        0xE220A8397B1DCDAF, 0x6E789E6AA1B965F4, 0x06C45D188009454F]
    assert [splitmix64(1234567, j) for j in range(2)] == [
        6457827717110365317, 3203168211198807973]


def test_uniform_and_eta_ranges_and_moments():
    xi = np.array([uniform01(7, j) for j in range(20000)])
    assert xi.min() >= 0.0 and xi.max() < 1.0
    assert abs(xi.mean() - 0.5) < 0.01 and abs(xi.var() - 1 / 12) < 0.003
    assert eta(7, 5) == 2 * uniform01(7, 5) - 1


def test_paper_disturbance_is_bounded_with_mean_005():
    """Default w = 0.05 + 0.05 eta = 0.1 xi: |w| <= 0.1, mean 0.05 (docs/method.md, section 1)."""
    d = Paper27Params().disturbance()
    w = np.array([d(j * 1e-3 + 5e-4) for j in range(20000)])
    assert w.min() >= 0.0 and w.max() < 0.1
    assert abs(w.mean() - 0.05) < 1e-3


def test_disturbance_is_held_and_independent_of_query_order():
    d1 = Disturbance(0.05, 0.05, 1e-3, 42)
    d2 = Disturbance(0.05, 0.05, 1e-3, 42)
    ts = np.arange(0, 0.05, 1.25e-4) + 6.25e-5
    forward = [d1(t) for t in ts]
    backward = [d2(t) for t in ts[::-1]][::-1]
    assert forward == backward
    assert d1(0.0101) == d1(0.0109) != d1(0.0111)
    assert Disturbance(0.05, 0.05, 1e-3, 43)(0.0105) != d1(0.0105)


def test_disturbance_rejects_bad_settings():
    with pytest.raises(ValueError, match="w_hold must be > 0"):
        Disturbance(0.0, 0.1, 0.0, 1)
    with pytest.raises(ValueError, match="disturbance time must be >= 0"):
        Disturbance(0.0, 0.1, 1e-3, 1)(-1.0)


def test_n_substeps():
    assert n_substeps(1e-3, 1e-3) == 1
    assert n_substeps(1e-3, 1e-4) == 10
    assert n_substeps(2.5e-4, 1e-4) == 3
    assert n_substeps(1e-4, 1e-3) == 1
    with pytest.raises(ValueError, match="communication step h must be finite and > 0"):
        n_substeps(0.0, 1e-3)


def test_rk4_step_is_the_fourth_order_taylor_polynomial_for_linear_decay():
    """For x' = -a x one RK4 step multiplies by 1 - z + z^2/2 - z^3/6 + z^4/24, z = a dt."""
    a, dt = 2.0, 0.1
    z = a * dt
    x1 = rk4_step(lambda t, x: -a * x, 0.0, np.array([1.0]), dt)
    assert x1[0] == pytest.approx(1 - z + z ** 2 / 2 - z ** 3 / 6 + z ** 4 / 24, rel=1e-15)


def test_step_plant_converges_to_exact_solution_of_nominal_linearization():
    """Nominal plant at x1 = 0 with u = 0 is linear in (x2, x3): compare with expm."""
    from scipy.linalg import expm
    nominal = Paper27Params().nominal()
    x0 = np.array([0.0, 0.1, -0.35])
    A = np.array([[0, 1, 0], [0, 0, 1], [0, -1.5, -1.0]])
    # x1 != 0 along the solution, so use the linear part of a plant with x1 held at 0:
    lin = lambda t, x, u, w, p: A @ x
    exact = expm(A * 0.5) @ x0
    x = step_plant(lin, nominal, None, 0.0, x0, 0.0, 0.5, 1e-3)
    np.testing.assert_allclose(x, exact, rtol=0, atol=1e-12)


def test_step_plant_reports_divergence():
    blow = lambda t, x, u, w, p: x * 1e200
    with pytest.raises(PlantDivergedError, match="plant state became non-finite"):
        step_plant(blow, None, None, 0.0, np.ones(3), 0.0, 1.0, 0.1)


@pytest.mark.parametrize("name", ["fig12", "fig34", "fig56"])
def test_paper_figures_through_the_plant_file_equal_the_hand_written_plant(name, scenario_run,
                                                                           scenario_design):
    """The reproduction figures (docs/reproduction.md) of the plant-file path equal those of
    the hand-written (27) it replaced, to 1e-12 (observed: the same bits)."""
    import dataclasses

    from tpsmc.runtime.metrics import figure_metrics
    from tpsmc.scenario import load_scenario
    from tpsmc.simulate import simulate
    sc = load_scenario(name)
    hand = dataclasses.replace(sc.plant, rhs=paper27_rhs)
    ref = simulate(hand, sc.plant_params, sc.controller(scenario_design(name)),
                   stop_time=sc.stop_time, h=sc.step, reference=sc.reference)
    got, want = figure_metrics(scenario_run(name)), figure_metrics(ref)
    assert got.keys() == want.keys()
    for key in got:
        assert got[key] == pytest.approx(want[key], rel=1e-12, abs=1e-12, nan_ok=True), key
    np.testing.assert_array_equal(scenario_run(name).table.tolist(), ref.table.tolist())
