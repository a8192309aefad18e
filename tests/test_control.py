"""The controller law of tpsmc.runtime.control against hand computation and analytic results."""

import json
import math

import numpy as np
import pytest
import scipy.linalg

from plant_models.disturbance import Disturbance
from tpsmc.runtime.control import AdaptiveSMC, ControllerState, SMCParams, sat
from tpsmc.runtime.errors import ControllerError, DimensionError, DomainError, SlidingSurfaceError
from tpsmc.runtime.integrate import step_plant
from tpsmc.scenario import load_scenario
from tpsmc.simulate import simulate

# A hand-made two-vertex model (independent of tpsmc.design.tp): A(p) has A[2, 0] = -p on
# [-3, 3], B(p) varies too, so that C B(p) depends on p.
A1 = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [3.0, -1.5, -1.0]])
A2 = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-3.0, -1.5, -1.0]])
B1 = np.array([[0.0], [0.0], [2.0]])
B2 = np.array([[0.0], [0.0], [4.0]])
K1 = np.array([[2.0, 1.0, 0.5]])
K2 = np.array([[1.0, 1.5, 0.25]])
BOUNDS = [(-3.0, 3.0, 0.0)]


def P(x):
    """The scheduling variable p1 = x1."""
    return (float(x[0]),)


def weights(p):
    p = float(np.asarray(p).reshape(-1)[0])
    if not -3.0 <= p <= 3.0:
        raise ValueError(f"p = {p} outside [-3, 3]")
    return np.array([(3.0 - p) / 6.0, (3.0 + p) / 6.0])


def make(params, A=(A1, A2), B=(B1, B2), K=(K1, K2), w=weights):
    return AdaptiveSMC(np.stack(A), np.stack(B), np.stack(K), w, P, params, bounds=BOUNDS)


def hand_law(x, xd, k, C, psi):
    """u_eq, u_as, sigma of (10), (12), (29) for the conventional surface, by hand."""
    p = x[0]
    w1, w2 = (3 - p) / 6, (3 + p) / 6
    b3 = w1 * 2.0 + w2 * 4.0
    CB = C[2] * b3
    Kp = [w1 * a + w2 * b for a, b in zip(K1[0], K2[0])]
    u_eq = -sum(kk * xx for kk, xx in zip(Kp, x))
    sigma = sum(c * (a - b) for c, a, b in zip(C, x, xd))
    s = sigma / psi if psi > 0 else math.copysign(math.inf, sigma)
    sat_s = s if abs(s) <= 1 else math.copysign(1.0, s)
    return u_eq, -k * sat_s / CB, sigma


# -- sat ----------------------------------------------------------------------

@pytest.mark.parametrize("s, expected", [(0.0, 0.0), (0.3, 0.3), (-0.7, -0.7), (1.0, 1.0),
                                         (-1.0, -1.0), (1.5, 1.0), (-12.0, -1.0),
                                         (1e300, 1.0)])
def test_sat_is_the_boundary_layer_29(s, expected):
    assert sat(s) == expected


# -- the law ------------------------------------------------------------------

@pytest.mark.parametrize("x, xd", [
    ([0.2, -0.1, 0.3], [0.1, 0.2, -0.3]),            # |sigma| > psi: saturated
    ([0.101, 0.199, -0.298], [0.1, 0.2, -0.3]),      # |sigma| < psi: linear part of sat
    ([-2.5, 0.4, 0.1], [0.0, 0.0, 0.0]),
])
@pytest.mark.parametrize("psi", [0.05, 0.0])
def test_conventional_law_against_hand_computation(x, xd, psi):
    C, k = (12.0, 7.0, 1.0), 5.0
    ctrl = make(SMCParams(C=C, k0=k, kbar=1.0, psi=psi, surface="conventional"))
    out = ctrl.output(ctrl.initial_state(), x, xd)
    u_eq, u_as, sigma = hand_law(x, xd, k, C, psi)
    assert out.sigma == pytest.approx(sigma, abs=1e-14)
    assert out.u_eq == pytest.approx(u_eq, abs=1e-14)
    assert out.u_as == pytest.approx(u_as, abs=1e-13)
    assert out.u == pytest.approx(u_eq + u_as, abs=1e-13)
    assert out.k == k


def test_boundary_layer_linear_region_value():
    """sigma = 0.007 inside psi = 0.05: u_as = -k (sigma / psi) / (C B(p))."""
    C = (12.0, 7.0, 1.0)
    ctrl = make(SMCParams(C=C, k0=5.0, psi=0.05, surface="conventional"))
    x = np.array([0.001, -0.001, 0.002])
    out = ctrl.output(ctrl.initial_state(), x)         # xd None means 0
    assert out.sigma == pytest.approx(0.007, abs=1e-15)
    CB = 1.0 * ((3 - 0.001) / 6 * 2.0 + (3 + 0.001) / 6 * 4.0)
    assert out.u_as == pytest.approx(-5.0 * 0.14 / CB, rel=1e-12)


def test_integral_surface_starts_at_zero_and_follows_11():
    """sigma(t0) = 0; after a step sigma = C (x - x(t0) - integral)."""
    C = (5.0, 8.0, 3.0)
    ctrl = make(SMCParams(C=C, k0=2.0, kbar=1.0, psi=0.005, surface="integral"))
    s0 = ctrl.initial_state()
    x0 = np.array([0.0, 0.0, -0.35])
    out0, s1 = ctrl.step(s0, x0, None, 1e-3)
    assert out0.sigma == 0.0 and out0.u_as == 0.0
    np.testing.assert_array_equal(s1.x_init, x0)
    x1 = np.array([0.01, -0.02, -0.3])
    out1 = ctrl.output(s1, x1)
    assert out1.sigma == pytest.approx(float(np.dot(C, x1 - x0 - s1.integral)), abs=1e-15)
    # the reference never enters the integral surface
    assert ctrl.output(s1, x1, [5.0, 5.0, 5.0]).sigma == out1.sigma


# -- adaptation laws (13) and (22) --------------------------------------------

def _sigma_ctrl(adaptation, kbar=0.05, eps=0.002, mu=0.6):
    return make(SMCParams(C=(1.0, 0.0, 1.0), k0=0.5, kbar=kbar, psi=0.005, eps=eps, mu=mu,
                          surface="conventional", adaptation=adaptation))


@pytest.mark.parametrize("k, sigma, rate", [
    (0.7, 0.01, 0.05 * 0.01),      # k > mu, |sigma| > eps: k grows
    (0.7, -0.01, 0.05 * 0.01),
    (0.7, 0.001, -0.05 * 0.001),   # k > mu, |sigma| < eps: k decreases
    (0.7, -0.001, -0.05 * 0.001),
    (0.7, 0.002, 0.0),             # |sigma| = eps: sgn(0) = 0
    (0.6, 0.01, 0.6),              # k = mu: k' = mu
    (0.6, 0.001, 0.6),
    (0.5, 0.0, 0.6),               # k < mu: k' = mu whatever sigma
])
def test_sigma_adaptation_22_branches(k, sigma, rate):
    ctrl = _sigma_ctrl("sigma")
    assert ctrl.k_rate(sigma, k) == pytest.approx(rate, abs=1e-18)
    # through step(): one explicit Euler step with sigma(t_k); sigma = x1 + x3 here
    h = 1e-3
    state = ControllerState(0.0, k, np.zeros(3))
    out, new = ctrl.step(state, [sigma, 0.0, 0.0], None, h)
    assert out.sigma == sigma and out.k == k
    assert new.k == pytest.approx(k + h * rate, abs=1e-16)
    assert new.t == h and new.n_steps == 1


@pytest.mark.parametrize("sigma", [0.0, 0.3, -2.0])
def test_linear_adaptation_13_and_fixed_gain(sigma):
    lin = _sigma_ctrl("linear", kbar=4.0)
    fixed = _sigma_ctrl("fixed", kbar=4.0)
    assert lin.k_rate(sigma, 2.0) == 4.0 * abs(sigma)
    assert fixed.k_rate(sigma, 2.0) == 0.0
    _, new = lin.step(ControllerState(0.0, 2.0, np.zeros(3)), [sigma, 0.0, 0.0], None, 0.01)
    assert new.k == pytest.approx(2.0 + 0.01 * 4.0 * abs(sigma), abs=1e-15)
    _, new = fixed.step(ControllerState(0.0, 2.0, np.zeros(3)), [sigma, 0.0, 0.0], None, 0.01)
    assert new.k == 2.0


# -- the integral term for a linear system ------------------------------------

AL = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-2.0, -3.0, -1.5]])
BL = np.array([[0.0], [0.0], [1.0]])
KL = np.array([[1.0, 0.5, 0.2]])


def _linear_ctrl(internal_step, psi=0.01, k0=0.8):
    # two identical vertices: A(p) = AL, B(p) = BL for every p (an LTI system)
    return AdaptiveSMC(np.stack([AL, AL]), np.stack([BL, BL]), np.stack([KL, KL]),
                       lambda p: np.array([0.5, 0.5]), P,
                       SMCParams(C=(1.0, 2.0, 1.0), k0=k0, kbar=0.0, psi=psi,
                                 surface="integral", adaptation="fixed",
                                 internal_step=internal_step))


def _exact_step(x, u, h):
    """x(h) of x' = AL x + BL u with u held: expm of the augmented matrix."""
    M = np.zeros((4, 4))
    M[:3, :3] = AL
    M[:3, 3] = BL[:, 0] * u
    return (scipy.linalg.expm(M * h) @ np.append(x, 1.0))[:3]


def test_integral_term_one_step_against_analytic_integral():
    """int_0^h (A x + B u_eq) = x(h) - x(0) - B u_as h along x' = A x + B (u_eq + u_as)."""
    h = 0.05
    x0 = np.array([0.3, -0.2, 0.1])
    ctrl = _linear_ctrl(internal_step=0.005)     # 10 RK4 substeps
    state = ControllerState(0.0, 0.8, np.zeros(3), np.array([0.0, 0.1, 0.0]))  # sigma != 0
    out, new = ctrl.step(state, x0, None, h)
    assert out.u_as != 0.0
    expected = _exact_step(x0, out.u, h) - x0 - BL[:, 0] * out.u_as * h
    np.testing.assert_allclose(new.integral, expected, rtol=0, atol=1e-11)
    # one RK4 substep over h instead of 10 is visibly less accurate: internal_step is honoured
    _, coarse = _linear_ctrl(internal_step=h).step(state, x0, None, h)
    err_fine = np.abs(new.integral - expected).max()
    err_coarse = np.abs(coarse.integral - expected).max()
    assert err_coarse > 100 * err_fine


def test_integral_surface_of_sampled_linear_loop_is_the_matched_input_integral():
    """Exact nominal plant: sigma_N = C (x_0 - x(t0)) + C B h sum_k u_as,k, by (11)."""
    h = 0.02
    ctrl = _linear_ctrl(internal_step=0.005)
    x_t0 = np.array([0.05, 0.0, 0.0])          # a memory with sigma(x_0) != 0
    state = ControllerState(0.0, 0.8, np.zeros(3), x_t0.copy())
    x = x_start = np.array([0.3, -0.2, 0.1])
    sum_uas = 0.0
    for _ in range(50):
        out, state = ctrl.step(state, x, None, h)
        sum_uas += out.u_as
        x = _exact_step(x, out.u, h)
    C = np.array([1.0, 2.0, 1.0])
    matched = float(C @ BL[:, 0]) * h * sum_uas
    assert abs(matched) > 1e-3   # the identity is not 0 = 0
    sigma = ctrl.output(state, x).sigma
    assert sigma == pytest.approx(float(C @ (x_start - x_t0)) + matched, abs=1e-10)


# -- ControllerState ----------------------------------------------------------

def _continue(ctrl, plant, params, dist, state, x, t_start, n, h):
    """Manual loop with the exact sequence of operations of tpsmc.simulate."""
    rows = []
    for i in range(n):
        t = t_start + i * h
        out, state = ctrl.step(state, x, None, h)
        rows.append((t, *x, *out))
        x = step_plant(plant.rhs, params, dist, t, x, out.u, h, params.internal_step)
    return np.array(rows), state, x


def test_controller_state_save_continue_restore_continue_is_identical(scenario_design):
    sc = load_scenario("fig34")
    ctrl = sc.controller(scenario_design("fig34"))
    plant, params, h = sc.plant, sc.plant_params, sc.step
    x = np.array(params.x0)
    first, state, x = _continue(ctrl, plant, params, params.disturbance(),
                                ctrl.initial_state(), x, 0.0, 5000, h)
    # the manual loop is simulate() itself
    ref = sc.simulate(stop_time=5.0, design=scenario_design("fig34"))
    np.testing.assert_array_equal(first[:, 4], ref["u"][:-1])
    np.testing.assert_array_equal(first[:, 1:4], ref.states()[:-1])

    saved = state.copy()
    saved_json = json.dumps(state.to_dict())
    x_saved = x.copy()
    run1, end1, _ = _continue(ctrl, plant, params, params.disturbance(), state, x, 5.0, 1000, h)
    # the continuation did not modify the saved copy (step returns new states)
    assert saved == state
    run2, end2, _ = _continue(ctrl, plant, params, params.disturbance(), saved, x_saved, 5.0,
                              1000, h)
    restored = ControllerState.from_dict(json.loads(saved_json))
    run3, end3, _ = _continue(ctrl, plant, params, Disturbance(
        params.w_offset, params.w_amplitude, params.w_hold, params.w_seed), restored,
        x_saved, 5.0, 1000, h)
    np.testing.assert_array_equal(run1, run2)
    np.testing.assert_array_equal(run1, run3)
    assert end1 == end2 == end3
    assert end1.n_steps == 6000 and end1.k > saved.k
    # simulate() restarted from the saved memory and plant state gives the same rows
    params5 = plant.with_params(params, x0=tuple(x_saved))
    rest = simulate(plant, params5, ctrl, t0=5.0, stop_time=6.0, h=h, controller_state=saved)
    np.testing.assert_array_equal(rest["u"][:-1], run1[:, 4])
    np.testing.assert_array_equal(rest["sigma"][:-1], run1[:, 7])


def test_controller_state_copy_is_deep():
    s = ControllerState(1.0, 2.0, np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.0, 1.0]), 7)
    c = s.copy()
    s.integral[0] = 99.0
    s.x_init[2] = 99.0
    assert c.integral[0] == 1.0 and c.x_init[2] == 1.0
    assert c != s
    assert ControllerState.from_dict(json.loads(json.dumps(c.to_dict()))) == c


# -- bad input ----------------------------------------------------------------

def _params(**kw):
    base = dict(C=(12.0, 7.0, 1.0), k0=5.0, kbar=1.0, psi=0.05, surface="conventional")
    base.update(kw)
    return SMCParams(**base)


@pytest.mark.parametrize("name, value", [("psi", -0.01), ("k0", -1.0), ("kbar", -2.0),
                                         ("eps", -1e-3), ("mu", -0.5), ("psi", math.nan),
                                         ("kbar", math.inf)])
def test_negative_or_nonfinite_constants_are_rejected(name, value):
    with pytest.raises(ControllerError, match=rf"{name} must be finite and >= 0, got"):
        _params(**{name: value})


def test_bad_enum_and_internal_step():
    with pytest.raises(ControllerError, match=r"surface = 'sliding' is not allowed; allowed: "
                                              r"0 \(conventional\), 1 \(integral\)"):
        _params(surface="sliding")
    with pytest.raises(ControllerError, match=r"adaptation = 7 is not allowed"):
        _params(adaptation=7)
    with pytest.raises(ControllerError, match=r"internal_step must be finite and > 0 s"):
        _params(internal_step=0.0)


def test_zero_surface_vector_is_rejected():
    with pytest.raises(SlidingSurfaceError, match=r"C = 0 gives C B\(p\) = 0"):
        _params(C=(0.0, 0.0, 0.0))


def test_C_B_zero_is_an_error_naming_p():
    """C = [1, 0, 0] with B = [0, 0, b]: C B(p) = 0 everywhere (Assumption 2 violated)."""
    ctrl = make(_params(C=(1.0, 0.0, 0.0)))
    with pytest.raises(SlidingSurfaceError, match=r"C B\(p\) = 0.0 at p = \[0.5\] is not "
                                                  r"invertible \(Assumption 2\)"):
        ctrl.output(ctrl.initial_state(), [0.5, 0.0, 0.0])


def test_C_B_zero_at_one_point_only():
    """B1 = +1, B2 = -1: C B(p) = p / 3 vanishes at p = 0 only."""
    ctrl = make(_params(C=(0.0, 0.0, 1.0)), B=(np.array([[0.0], [0.0], [-1.0]]),
                                                np.array([[0.0], [0.0], [1.0]])))
    out = ctrl.output(ctrl.initial_state(), [1.5, 0.0, 0.1])
    assert out.u_as == pytest.approx(-5.0 * 1.0 / 0.5, rel=1e-14)   # C B(1.5) = 0.5
    with pytest.raises(SlidingSurfaceError, match=r"at p = \[0.0\]"):
        ctrl.output(ctrl.initial_state(), [0.0, 0.0, 0.1])


@pytest.mark.parametrize("x", [[math.nan, 0.0, 0.0], [0.0, math.inf, 0.0]])
def test_nonfinite_state_is_rejected(x):
    ctrl = make(_params())
    with pytest.raises(ControllerError, match=r"x must be finite, got"):
        ctrl.step(ctrl.initial_state(), x, None, 1e-3)
    with pytest.raises(ControllerError, match=r"xd must be finite"):
        ctrl.output(ctrl.initial_state(), [0.0, 0.0, 0.0], x)


@pytest.mark.parametrize("which", ["A", "B", "K"])
def test_nonfinite_model_or_gains_are_rejected(which):
    mats = {"A": [A1.copy(), A2], "B": [B1.copy(), B2], "K": [K1.copy(), K2]}
    mats[which][0][0, 0] = math.nan
    with pytest.raises(ControllerError, match=rf"{which} must be finite"):
        make(_params(), A=mats["A"], B=mats["B"], K=mats["K"])
    ctrl = make(_params())
    with pytest.raises(ControllerError, match=r"K must be finite"):
        ctrl.with_gains(np.full((2, 1, 3), math.inf))


def test_mismatched_sizes_are_rejected():
    with pytest.raises(DimensionError, match=r"C must have n = 3 entries, got 2"):
        make(_params(C=(1.0, 1.0)))
    with pytest.raises(DimensionError, match=r"B must have shape \(r, n, m\) = \(2, 3, 1\)"):
        make(_params(), B=(np.zeros((3, 2)), np.zeros((3, 2))))
    with pytest.raises(DimensionError, match=r"K must have shape \(r, m, n\) = \(2, 1, 3\)"):
        make(_params(), K=(np.zeros((1, 2)), np.zeros((1, 2))))
    with pytest.raises(DimensionError, match=r"A must have shape \(r, n, n\)"):
        make(_params(), A=(np.zeros((3, 2)), np.zeros((3, 2))))
    with pytest.raises(TypeError, match=r"scheduling must be a function x -> p, got ndarray"):
        AdaptiveSMC(np.stack([A1, A2]), np.stack([B1, B2]), np.stack([K1, K2]), weights,
                    np.ones((1, 2)), _params())
    ctrl = make(_params())
    with pytest.raises(DimensionError, match=r"x must have n = 3 entries, got 2"):
        ctrl.output(ctrl.initial_state(), [0.0, 0.0])
    with pytest.raises(DimensionError, match=r"xd must have n = 3 entries, got 4"):
        ctrl.step(ctrl.initial_state(), [0.0, 0.0, 0.0], [0.0] * 4, 1e-3)


@pytest.mark.parametrize("h", [0.0, -1e-3, math.nan, math.inf])
def test_bad_communication_step(h):
    ctrl = make(_params())
    with pytest.raises(ControllerError, match=r"communication step h must be finite and > 0 s"):
        ctrl.step(ctrl.initial_state(), [0.0, 0.0, 0.0], None, h)


def test_scheduling_parameter_outside_the_domain_is_a_domain_error():
    ctrl = make(_params())
    with pytest.raises(DomainError, match=r"scheduling variable p1 = 3.5 is outside the domain "
                                          r"\[-3.0, 3.0\] at x = \[3.5, 0.0, 0.0\]"):
        ctrl.output(ctrl.initial_state(), [3.5, 0.0, 0.0])
