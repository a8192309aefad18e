"""The adaptive integral sliding mode of m inputs (tpsmc.runtime.control) against hand
computation with numpy, the choice and the checks of the surface (tpsmc.design.surface),
scenarios of several inputs and the online metrics per channel."""

import json
from pathlib import Path

import numpy as np
import pytest

from tpsmc.design.surface import (check_surface, default_surface, surface_report,
                                  vertex_lmi)
from tpsmc.runtime.control import AdaptiveSMC, ControllerState, SMCParams, lu_factor, lu_solve
from tpsmc.runtime.errors import ControllerError, DimensionError, SlidingSurfaceError
from tpsmc.runtime.metrics import MetricAccumulator, online_metrics, run_metrics
from tpsmc.scenario import ScenarioError, load_scenario

HERE = Path(__file__).resolve().parent
THREE = str(HERE / "plants" / "three_inputs_scenario.toml")

# A hand-made two-vertex model of n = 3 states and m = 2 inputs, p = x1 on [-2, 2]:
# A(p) = w1 A1 + w2 A2, B(p) = w1 B1 + w2 B2 with w1 = (2 - p) / 4, w2 = (2 + p) / 4.
A1 = np.array([[0.0, 1.0, 0.0], [-1.0, -0.5, 1.0], [0.5, 0.0, -2.0]])
A2 = np.array([[0.0, 1.0, 0.0], [-3.0, -0.5, 1.0], [0.5, 0.3, -2.0]])
B1 = np.array([[0.0, 0.0], [1.0, 0.2], [0.0, 1.5]])
B2 = np.array([[0.0, 0.0], [2.0, -0.2], [0.4, 1.0]])
K1 = np.array([[1.0, 2.0, 0.1], [0.0, -0.3, 1.2]])
K2 = np.array([[1.5, 1.0, 0.2], [0.1, 0.4, 0.8]])
C = ((0.5, 1.0, 0.0), (0.0, 0.2, 1.0))


def weights(p):
    p = float(np.asarray(p).reshape(-1)[0])
    if not -2.0 <= p <= 2.0:
        raise ValueError(f"p = {p} outside [-2, 2]")
    return np.array([(2.0 - p) / 4.0, (2.0 + p) / 4.0])


def make(**kw):
    prm = SMCParams(**{"C": C, "k0": (0.3, 0.7), "kbar": (1.0, 2.0), "psi": (0.05, 0.02),
                       "surface": "conventional", **kw})
    return AdaptiveSMC(np.stack([A1, A2]), np.stack([B1, B2]), np.stack([K1, K2]), weights,
                       lambda x: (float(x[0]),), prm, bounds=[(-2.0, 2.0, 0.0)])


def hand(x, xd, k, psi, unit_vector=False):
    """u_eq, u_as, sigma of the law of m inputs, with numpy."""
    w = weights(x[0])
    B = w[0] * B1 + w[1] * B2
    K = w[0] * K1 + w[1] * K2
    Cm = np.array(C)
    sigma = Cm @ (np.asarray(x) - np.asarray(xd))
    if unit_vector:
        s = sigma / (np.linalg.norm(sigma) + np.asarray(psi))
    else:
        s = np.clip(sigma / np.asarray(psi), -1.0, 1.0)
    return -K @ x, -np.linalg.solve(Cm @ B, np.asarray(k) * s), sigma


# -- LU with partial pivoting ------------------------------------------------------------

def test_lu_solves_as_numpy_and_refuses_a_singular_matrix():
    rng = np.random.default_rng(7)
    for m in (1, 2, 3, 5):
        for _ in range(20):
            M = rng.normal(size=(m, m))
            r = rng.normal(size=m)
            lu, perm, pivot = lu_factor(M.tolist(), 1e-12)
            assert pivot is None
            np.testing.assert_allclose(lu_solve(lu, perm, r.tolist()), np.linalg.solve(M, r),
                                       rtol=1e-10, atol=1e-12)
    # the pivots: a row swap when the diagonal is 0
    lu, perm, _ = lu_factor([[0.0, 1.0], [2.0, 3.0]], 0.0)
    assert perm == [1, 0] and lu == [[2.0, 3.0], [0.0, 1.0]]
    assert lu_factor([[1.0, 2.0], [2.0, 4.0]], 1e-12) == (None, 1, 0.0)
    # one input: the division of the scalar law, bit for bit
    for a, r in ((3.0, -0.7), (-0.1, 1e-3), (7e-5, 2.5)):
        lu, perm, _ = lu_factor([[a]], 0.0)
        assert lu_solve(lu, perm, [r]) == [r / a]


# -- the law -----------------------------------------------------------------------------

@pytest.mark.parametrize("x, xd", [([0.3, -0.2, 0.5], [0.0, 0.0, 0.0]),
                                   ([-1.5, 0.01, 0.02], [-1.5, 0.0, 0.0]),
                                   ([1.9, 0.4, -0.8], [0.1, 0.2, 0.3])])
@pytest.mark.parametrize("unit_vector", [False, True])
def test_law_of_two_inputs_against_numpy(x, xd, unit_vector):
    ctrl = make(switching="unit_vector" if unit_vector else "componentwise")
    out = ctrl.output(ctrl.initial_state(), x, xd)
    u_eq, u_as, sigma = hand(x, xd, (0.3, 0.7), (0.05, 0.02), unit_vector)
    np.testing.assert_allclose(out.u_eq, u_eq, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(out.sigma, sigma, rtol=1e-14, atol=1e-16)
    np.testing.assert_allclose(out.u_as, u_as, rtol=1e-13, atol=1e-16)
    np.testing.assert_allclose(out.u, u_eq + u_as, rtol=1e-13, atol=1e-15)
    assert out.k == (0.3, 0.7)


def test_unit_vector_law_with_equal_constants_is_the_textbook_law():
    rho, psi = 0.8, 0.03
    ctrl = make(switching="unit_vector", k0=rho, psi=psi, kbar=2.0)
    x = np.array([0.4, 0.1, -0.2])
    out = ctrl.output(ctrl.initial_state(), x)
    w = weights(x[0])
    CB = np.array(C) @ (w[0] * B1 + w[1] * B2)
    sigma = np.array(C) @ x
    np.testing.assert_allclose(out.u_as, -rho * np.linalg.solve(CB, sigma) /
                               (np.linalg.norm(sigma) + psi), rtol=1e-13)
    # k_j' = kbar ||sigma|| (13) on the norm for every channel
    state = ctrl.step(ctrl.initial_state(), x, None, 1e-3)[1]
    np.testing.assert_allclose(state.k, rho + 1e-3 * 2.0 * np.linalg.norm(sigma), rtol=1e-15)


def test_each_channel_adapts_its_own_gain():
    ctrl = make(adaptation="sigma", eps=(0.01, 0.5), mu=(0.2, 0.1))
    x = np.array([0.4, 0.1, -0.2])
    sigma = np.array(C) @ x
    state = ctrl.step(ctrl.initial_state(), x, None, 1e-3)[1]
    # (22): k > mu, |sigma_1| > eps_1 grows, |sigma_2| < eps_2 shrinks
    assert abs(sigma[0]) > 0.01 and abs(sigma[1]) < 0.5
    np.testing.assert_allclose(state.k, [0.3 + 1e-3 * 1.0 * abs(sigma[0]),
                                         0.7 - 1e-3 * 2.0 * abs(sigma[1])], rtol=1e-15)


def test_integral_surface_is_zero_along_the_nominal_tp_model():
    """No uncertainty: the plant is the TP model itself, so sigma of (11) stays 0 up to
    round-off (the nominal prediction is exact for the held input)."""
    ctrl = make(surface="integral", k0=(0.0, 0.0), kbar=(0.0, 0.0), internal_step=1e-3)
    from tpsmc.runtime.integrate import step_plant

    def rhs(t, x, u, w, p):
        wt = weights(x[0])
        return (wt[0] * A1 + wt[1] * A2) @ x + (wt[0] * B1 + wt[1] * B2) @ np.asarray(u)

    x, state = np.array([0.8, -0.3, 0.4]), ctrl.initial_state()
    worst = 0.0
    for k in range(300):
        out, state = ctrl.step(state, x, None, 1e-2)
        worst = max(worst, max(abs(s) for s in out.sigma))
        x = step_plant(rhs, None, None, k * 1e-2, x, list(out.u), 1e-2, 1e-3)
    assert worst < 1e-12


def test_a_singular_c_b_is_refused_at_run_time():
    ctrl = make(C=((1.0, 0.0, 0.0), (2.0, 0.0, 0.0)))  # both rows see x1 only: C B = 0
    with pytest.raises(SlidingSurfaceError, match=r"C B\(p\) at p = \[0.3\] is not invertible "
                                                  r"\(Assumption 2\): its LU factorization "
                                                  r"meets the pivot 0.0 in column 1"):
        ctrl.output(ctrl.initial_state(), [0.3, 0.0, 0.0])


@pytest.mark.parametrize("kw, error, message", [
    ({"C": ((1.0, 0.0, 0.0), (0.0, 0.0, 0.0))}, SlidingSurfaceError,
     r"row 2 of C is 0: C B\(p\) is singular"),
    ({"k0": (0.1, 0.2, 0.3)}, DimensionError, r"k0 must have m = 2 entries \(one per input "
                                              r"channel\), got 3"),
    ({"kbar": (1.0, -1.0)}, ControllerError, r"kbar\[2\] must be finite and >= 0, got -1.0"),
    ({"switching": "both"}, ControllerError, r"switching = 'both' is not allowed; allowed: "
                                             r"0 \(componentwise\), 1 \(unit_vector\)"),
])
def test_bad_constants_of_several_inputs_are_clear_errors(kw, error, message):
    with pytest.raises(error, match=message):
        make(**kw)


def test_one_input_has_no_unit_vector_law_and_wrong_shapes_are_refused():
    with pytest.raises(ControllerError, match=r"switching = unit_vector needs m > 1 inputs"):
        SMCParams(C=(1.0, 2.0), k0=0.1, switching="unit_vector")
    prm = SMCParams(C=C, k0=0.1)
    with pytest.raises(DimensionError, match=r"B must have shape \(r, n, m\) = \(2, 3, 2\) "
                                             r"for the m = 2 input\(s\) of C"):
        AdaptiveSMC(np.stack([A1, A2]), np.stack([B1, B2])[:, :, :1], np.stack([K1, K2]),
                    weights, lambda x: (x[0],), prm)


def test_the_state_of_several_inputs_round_trips_through_json():
    ctrl = make(surface="integral", computation_delay=1)
    x = np.array([0.4, 0.1, -0.2])
    state = ctrl.initial_state()
    for _ in range(3):
        state = ctrl.step(state, x, None, 1e-3)[1]
    back = ControllerState.from_dict(json.loads(json.dumps(state.to_dict())))
    assert back == state and isinstance(back.k, tuple) and isinstance(back.held.u, tuple)
    assert ctrl.output(back, x) == ctrl.output(state, x)


# -- the surface ------------------------------------------------------------------------

def test_default_surface_is_the_pseudo_inverse_at_the_domain_centre(mimo_scenario):
    for name in ("three_inputs", "arm2", "wing2"):
        sc, design = mimo_scenario(name)
        plant = sc.plant
        n, m = plant.n_states, plant.n_inputs
        pc = [0.5 * (a + b) for a, b in plant.lpv_domain]
        B = plant.lpv(pc)[:, n:]
        C = default_surface(plant)
        np.testing.assert_allclose(C @ B, np.eye(m), atol=1e-12)
        np.testing.assert_allclose(C, np.linalg.pinv(B), atol=1e-12)
        np.testing.assert_allclose(np.asarray(sc.smc.C), C, rtol=0, atol=0)  # the default
        rep = surface_report(design.model, plant, C, sc.tp["grid"])
        assert rep.vertex_lmi is True and rep.vertex_margin > 0.0
        assert rep.min_singular_value > 0.1 and rep.max_condition < 10.0


def test_the_vertex_lmi_is_sufficient_not_necessary(mimo_scenario):
    sc, design = mimo_scenario("arm2")
    C = np.asarray(sc.smc.C)
    # a rotation of the rows keeps C B(p) nonsingular but may break the vertex test
    R = np.array([[0.0, -1.0], [1.0, 0.0]])
    holds, margin = vertex_lmi(design.model, R @ C)
    assert not holds and margin <= 0.0
    check_surface("C", sc.plant, R @ C, sc.tp["grid"])  # still invertible on the grid
    A, B = design.model.vertex_matrices()
    for Br in B:
        assert abs(np.linalg.det(R @ C @ Br)) > 1e-3


def test_a_surface_singular_on_the_grid_is_refused_naming_the_point():
    base = load_scenario(THREE)
    C = np.array(base.smc.C)
    C[2] = C[0]  # two equal rows
    with pytest.raises(ScenarioError, match=r"\[controller\] C = \[\[.*\]\] is not allowed: "
                                            r"C B\(p\) is singular at \(p\) = \[-1.5\]"):
        base.with_overrides({"controller.C": C.tolist()})


def test_a_sign_change_of_det_c_b_between_grid_points_is_refused():
    """B(p) = [[0, 0], [1, 0], [0, p]]: det C B(p) = p changes sign at p = 0, which an even
    grid does not hold."""
    text = """
[plant]
name = "flip"
states = ["x1", "x2", "x3"]
inputs = ["u1", "u2"]
x0 = [0.1, 0.2, 0.3]
[equations]
x1 = "x2"
x2 = "x3 + u1 + w1"
x3 = "-x1 + x3*(u2 + w2)"
[[scheduling]]
name = "p"
expr = "x3"
domain = [-1.0, 1.0]
[lpv]
A = [["0", "1", "0"], ["0", "0", "1"], ["-1", "0", "0"]]
B = [["0", "0"], ["1", "0"], ["0", "p"]]
"""
    from plant_models.plant_file import parse_plant_text
    from tpsmc.scenario import Scenario
    plant = parse_plant_text(text, "flip.toml").plant_model()
    data = {"name": "flip", "plant_model": "flip", "stop_time": 0.1,
            "controller": {"C": [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], "k0": 0.1},
            "tp": {"grid": 10}, "pdc": {"alpha": 0.1}}
    with pytest.raises(ScenarioError, match=r"det C B\(p\) changes sign on the domain of \(p\)"):
        Scenario(data, plant=plant)
    # the default surface: B(p_c) = B(0) has rank 1 < m = 2
    data["controller"] = {"k0": 0.1}
    with pytest.raises(ScenarioError, match=r"B\(p\) at the centre p = \[0.0\] of the domain "
                                            r"has rank 1 < m = 2 .*give \[controller\] C"):
        Scenario(data, plant=plant)


# -- scenarios ---------------------------------------------------------------------------

def test_scenario_of_three_inputs_round_trips_and_overrides_channels():
    sc = load_scenario(THREE)
    assert sc.smc.n_inputs == 3 and sc.smc.kbar == (2.0, 1.0, 1.5) and sc.smc.psi == (0.01,) * 3
    again = type(sc).from_toml(sc.to_toml(), source=THREE)
    assert again == sc
    names = sc.override_names()
    assert "controller.kbar[2]" in names and "controller.C[2,3]" in names
    new = sc.with_overrides({"controller.kbar[2]": 5.0, "controller.C[3,1]": 0.25,
                             "plant.w_seed[2]": 9})
    assert new.smc.kbar == (2.0, 5.0, 1.5) and new.smc.C[2][0] == 0.25
    assert new.plant_params.w_seed == (1, 9, 3)
    with pytest.raises(ScenarioError, match=r"override 'controller.C\[2\]': controller.C takes "
                                            r"two indices \[i,j\]"):
        sc.with_overrides({"controller.C[2]": 1.0})
    with pytest.raises(ScenarioError, match=r"index 4 out of range; controller.kbar has "
                                            r"elements 1..3"):
        sc.with_overrides({"controller.kbar[4]": 1.0})


@pytest.mark.parametrize("change, message", [
    ({"C": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]},
     r"\[controller\] C must be m x n = 3 x 3 numbers \(a list of m rows of n, one row per "
     r"input\) for plant 'three_inputs'"),
    ({"kbar": [1.0, 2.0]}, r"\[controller\] kbar must be a real number or a list of m = 3 real "
                           r"numbers \(one per input channel\), got \[1.0, 2.0\]"),
    ({"psi": "wide"}, r"\[controller\] psi must be a real number or a list of m = 3"),
])
def test_bad_controller_tables_of_several_inputs_are_clear_errors(change, message):
    sc = load_scenario(THREE)
    d = sc.to_dict()
    d["controller"].update(change)
    with pytest.raises(ScenarioError, match=message):
        type(sc)(d, source=THREE)


def test_switching_is_refused_for_one_input():
    d = load_scenario("fig34").to_dict()
    d["controller"]["switching"] = "unit_vector"
    with pytest.raises(ScenarioError, match=r"switching is for plants with m > 1 inputs"):
        type(load_scenario("fig34"))(d)


@pytest.mark.parametrize("name, horizon", [("arm2", 5.0), ("wing2", 3.0)])
def test_the_examples_regulate_with_the_matched_disturbances_on(mimo_scenario, name, horizon):
    sc, design = mimo_scenario(name)
    sc = sc.with_overrides({"stop_time": horizon})
    assert all(np.any(np.asarray(a) > 0) for a in (sc.plant_params.w_amplitude,))
    res = sc.simulate(design=design)
    assert res.success, res.message
    x = res.states()
    x0 = np.abs(x[0]).max()
    assert np.abs(x[-1]).max() < 0.03 * x0
    w = res.channel("w")
    assert np.ptp(w, axis=0).min() > 0.0  # the disturbances of both channels act
    m = run_metrics(res.table)
    assert m["diverged"] == 0.0 and m["settling_time"] < horizon


# -- metrics ----------------------------------------------------------------------------

def test_online_metrics_per_channel_equal_the_table_metrics(mimo_scenario):
    sc, design = mimo_scenario("three_inputs")
    res = sc.simulate(design=design)
    table = res.table
    online = online_metrics(table)
    offline = run_metrics(table)
    for name in ("ise_x", "ise_e", "max_abs_u", "max_abs_sigma", "tv_u", "settling_time",
                 "sliding_fraction", "diverged"):
        assert online[name] == pytest.approx(offline[name], rel=1e-12, abs=1e-15,
                                             nan_ok=True), name
    U, S = res.channel("u"), res.channel("sigma")
    band = 0.01
    for j in range(3):
        assert online[f"max_abs_u_channel[{j + 1}]"] == np.abs(U[:, j]).max()
        assert online[f"max_abs_sigma_channel[{j + 1}]"] == np.abs(S[:, j]).max()
        assert online[f"tv_u_channel[{j + 1}]"] == pytest.approx(
            np.abs(np.diff(U[:, j])).sum(), rel=1e-12)
        assert online[f"sliding_fraction_channel[{j + 1}]"] == \
            np.count_nonzero(np.abs(S[:, j]) <= band) / len(S)
    # combined: the largest channel, the summed variation
    assert online["max_abs_u"] == np.abs(U).max()
    assert offline["k_final"] == max(table[f"k{j}"][-1] for j in (1, 2, 3))


def test_metric_accumulator_of_channels_round_trips():
    acc = MetricAccumulator(n_inputs=2)
    for k in range(5):
        acc = acc.advanced(0.1 * k, [0.1 * k, 1.0], [0.1 * k, 1.0], (k, -k), (0.01 * k, 0.0),
                           (1.0, 2.0))
    back = MetricAccumulator.from_list(acc.settings, json.loads(json.dumps(acc.to_list())), 2)
    assert back == acc and back.values() == acc.values()
    assert acc.values()["tv_u"] == 8.0 and acc.values()["tv_u_channel[2]"] == 4.0
    with pytest.raises(ValueError, match=r"state of m = 2 input\(s\) has 26 fields"):
        MetricAccumulator.from_list(acc.settings, acc.to_list()[:-1], 2)

