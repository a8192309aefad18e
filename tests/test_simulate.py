"""The reference closed-loop simulation: convergence, determinism, the disturbance,
the integral surface without perturbation, long horizons, failures and bad input."""

import math
import re

import numpy as np
import pytest

from plant_models.disturbance import Disturbance
from tpsmc.scenario import load_scenario
from tpsmc.result import read_csv, result_columns
from tpsmc.simulate import simulate

NOMINAL = {"plant.d1": 0.0, "plant.d2": 0.0, "plant.d3": 0.0, "plant.db": 0.0,
           "plant.w_offset": 0.0, "plant.w_amplitude": 0.0}

# Convergence in the communication step.  The loop is a sampled-data loop with a
# zero-order hold, so its results converge to the continuous-time loop at first
# order in h.  With the boundary layer (29) the control law is Lipschitz, so not only
# the states but also sigma, k and u converge; u is compared in RMS because its error
# concentrates in the few samples of the reaching phase and of the switch of sat.
# Tolerances: about twice the differences between h = 1e-3 and h = 2.5e-4 measured
# over 10 s with the scenarios' designs (the damped gains of fig34/fig56; the table of
# docs/reproduction.md, `python benchmarks/convergence.py`; benchmarks are not tests:
# these are fixed numbers, stated here).  They are below 1 % of the ranges the figures
# show (states 0.35 or 1, k increment, u range).
TOL = {  # name: (max |dx|, max |dsigma|, max |dk|, rms du)
    "fig12": (2e-2, 1e-2, 3e-2, 2e-2),       # measured 9.0e-3, 5.3e-3, 1.6e-2, 1.1e-2
    "fig34": (1.5e-4, 4e-4, 1e-4, 2e-3),     # measured 8.8e-5, 2.4e-4, 2.9e-5, 8.0e-4
    "fig56": (3e-4, 8e-4, 3e-4, 3e-4),       # measured 1.4e-4, 3.8e-4, 1.6e-4, 1.3e-4
}


def _differences(fine, coarse):
    m = round(coarse.meta["h"] / fine.meta["h"])
    f, c = fine.table[::m], coarse.table
    np.testing.assert_allclose(f["time"], c["time"], rtol=0, atol=1e-12)
    dx = np.abs(fine.states()[::m] - coarse.states()).max()
    ds = np.abs(f["sigma"] - c["sigma"]).max()
    dk = np.abs(f["k"] - c["k"]).max()
    du = math.sqrt(np.mean((f["u"] - c["u"]) ** 2))
    return dx, ds, dk, du


def _check_convergence(name, stop_time, scenario_design):
    sc = load_scenario(name)
    design = scenario_design(name)
    fine = sc.simulate(h=2.5e-4, stop_time=stop_time, design=design)
    mid = sc.simulate(h=1e-3, stop_time=stop_time, design=design)
    coarse = sc.simulate(h=2e-3, stop_time=stop_time, design=design)
    assert fine.success and mid.success and coarse.success
    d_mid = _differences(fine, mid)
    for label, d, tol in zip(("x", "sigma", "k", "u rms"), d_mid, TOL[name]):
        assert d <= tol, f"{name}: h = 1e-3 vs 2.5e-4 differ in {label} by {d:.3g} > {tol:g}"
    # first order: doubling h roughly doubles the state error (1.75 / 0.75 = 2.3 for an
    # exact O(h) error, measured 2.3 to 3.7)
    d_coarse = _differences(fine, coarse)
    assert d_coarse[0] > 1.5 * d_mid[0]


@pytest.mark.parametrize("name", ["fig12", "fig34", "fig56"])
def test_step_convergence_3s(name, scenario_design):
    """The reaching phase (fig12), the transient and most of the settling lie in 3 s."""
    _check_convergence(name, 3.0, scenario_design)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["fig12", "fig34", "fig56"])
def test_step_convergence_full_horizon(name, scenario_design):
    _check_convergence(name, 10.0, scenario_design)


@pytest.mark.parametrize("name", ["fig34", "fig56"])
def test_integral_surface_stays_zero_without_perturbation(name, scenario_design):
    """No uncertainty, no disturbance: the nominal prediction of (11) is the plant itself."""
    sc = load_scenario(name).with_overrides(NOMINAL)
    res = sc.simulate(design=scenario_design(name))
    assert res.success
    assert np.abs(res["sigma"]).max() < 1e-13
    assert np.abs(res["u_as"]).max() < 1e-10
    assert np.all(res["w"] == 0.0)
    # the loop is then the nominal PDC loop: x decays (alpha = 1)
    assert np.abs(res.states()[-1]).max() < 1e-4
    # and the perturbed run is far from round-off (the check can fail)
    assert np.abs(load_scenario(name).simulate(stop_time=1.0)["sigma"]).max() > 1e-4


def test_same_seed_identical_different_seed_different(scenario_design):
    sc = load_scenario("fig56")
    d = scenario_design("fig56")
    a = sc.simulate(stop_time=2.0, design=d)
    b = sc.simulate(stop_time=2.0, design=d)
    np.testing.assert_array_equal(a.table, b.table)
    c = sc.with_overrides({"plant.w_seed": 12345}).simulate(stop_time=2.0, design=d)
    assert np.count_nonzero(a["w"] != c["w"]) > 0.99 * len(a["w"])
    assert not np.array_equal(a.states(), c.states())
    # both are draws of w = 0.05 + 0.05 eta, eta uniform on [-1, 1): |w| <= 0.1, mean 0.05
    for r in (a, c):
        assert r["w"].min() >= 0.0 and r["w"].max() < 0.1
        assert abs(r["w"].mean() - 0.05) < 3 * 0.05 / math.sqrt(3 * len(r["w"]))


def test_disturbance_does_not_depend_on_the_communication_step(scenario_design):
    """w at every substep is w(t) of the counter-based generator, whatever h."""
    sc = load_scenario("fig34")
    d = scenario_design("fig34")
    runs = {h: sc.simulate(h=h, stop_time=1.0, design=d) for h in (1e-3, 2.5e-4, 2e-3)}
    base = runs[1e-3]["w"]
    # h = 2.5e-4: four samples per hold interval (w_hold = 1e-3), all equal to h = 1e-3's
    fine = runs[2.5e-4]["w"]
    np.testing.assert_array_equal(fine[::4], base)
    np.testing.assert_array_equal(fine[:-1].reshape(-1, 4), np.repeat(base[:-1, None], 4, 1))
    np.testing.assert_array_equal(runs[2e-3]["w"], base[::2])
    # and it is the generator's own value at the sample's first substep midpoint
    p = sc.plant_params
    gen = Disturbance(p.w_offset, p.w_amplitude, p.w_hold, p.w_seed)
    t = runs[1e-3]["time"]
    np.testing.assert_array_equal(base, [gen(ti + 0.5e-3) for ti in t])


@pytest.mark.slow
def test_sigma_adaptation_bounded_while_13_keeps_growing(scenario_design):
    """30 s: k of (13) grows in every 10 s window; k of (22) stays in [0.5, 0.64]."""
    lin = load_scenario("fig34").simulate(stop_time=30.0, design=scenario_design("fig34"))
    sig = load_scenario("fig56").simulate(stop_time=30.0, design=scenario_design("fig56"))
    assert lin.success and sig.success
    t, k = lin["time"], lin["k"]
    assert np.all(np.diff(k) >= 0.0)                       # k' = kbar |sigma| >= 0
    at = [k[np.searchsorted(t, s)] for s in (0.0, 10.0, 20.0, 30.0)]
    inc = np.diff(at)
    assert np.all(inc > 5e-3)                              # no sign of stopping ...
    assert inc[-1] > 0.5 * inc[0]                          # ... it does not slow down
    ks = sig["k"]
    late = ks[sig["time"] >= 10.0]
    assert ks.min() >= 0.5 and ks.max() <= 0.64
    assert late.max() - late.min() < 1e-3                  # bounded, no drift
    assert late.max() - late.min() < 0.1 * inc[1:].sum()


def test_failure_keeps_every_row_before_it(scenario_design):
    """x1 leaves the TP domain [-3, 3]: the run stops with success False, rows kept."""
    sc = load_scenario("fig34").with_overrides({"plant.x0": [2.9, 3.0, 0.0]})
    res = sc.simulate(design=scenario_design("fig34"))
    assert not res.success and res.status == -1
    assert "controller failed at t =" in res.message
    assert re.search(r"scheduling variable p1 = 3\.0\d* is outside the domain \[-3\.0, 3\.0\] "
                     r"at x = \[3\.0", res.message), res.message
    rows = len(res.table)
    assert 1 < rows < 10001
    assert np.all(np.isfinite(res.table.view((float, len(res.columns)))))
    assert res["x1"][-1] <= 3.0
    # the rows are the rows of an unbounded run up to the failure
    assert res["time"][-1] == pytest.approx((rows - 1) * 1e-3, abs=1e-12)


def test_csv_round_trip_is_exact(scenario_run, tmp_path):
    res = scenario_run("fig12")
    path = tmp_path / "fig12.csv"
    res.to_csv(path)
    back = read_csv(path)
    assert list(back.dtype.names) == result_columns(3)
    for c in back.dtype.names:
        np.testing.assert_array_equal(back[c], res[c])


def test_bad_simulation_arguments(scenario_design):
    sc = load_scenario("fig34")
    ctrl = sc.controller(scenario_design("fig34"))
    with pytest.raises(ValueError, match=r"h must be finite and > 0 s, got 0.0"):
        simulate(sc.plant, sc.plant_params, ctrl, h=0.0)
    with pytest.raises(ValueError, match=r"stop_time must be finite and > t0 = 0.0, got -1"):
        simulate(sc.plant, sc.plant_params, ctrl, stop_time=-1)
    with pytest.raises(ValueError, match=r"is not a whole number of steps h = 0.003 s"):
        simulate(sc.plant, sc.plant_params, ctrl, stop_time=1.0, h=3e-3)


def test_controller_and_plant_sizes_must_match():
    from tpsmc.runtime.control import AdaptiveSMC, SMCParams
    sc = load_scenario("fig34")
    ctrl2 = AdaptiveSMC(np.zeros((1, 2, 2)), np.ones((1, 2, 1)), np.zeros((1, 1, 2)),
                        lambda p: np.ones(1), lambda x: (float(x[0]),),
                        SMCParams(C=(1.0, 1.0), k0=1.0))
    with pytest.raises(ValueError, match=r"controller has 2 states, plant 'paper27' has 3"):
        simulate(sc.plant, sc.plant_params, ctrl2, stop_time=0.01)


@pytest.mark.parametrize("name", ["fig12", "fig56"])
def test_a_run_continues_from_its_final_states(name, scenario_design):
    """0..1 s, then 1..2 s from (controller_state, final_x), equals one 0..2 s run.

    The second leg's times are 1 + k h instead of (1000 + k) h, so rows agree to a
    few ulps of t, not bit for bit."""
    from dataclasses import replace

    sc = load_scenario(name)
    design = scenario_design(name)
    ctl = sc.controller(design)
    full = simulate(sc.plant, sc.plant_params, ctl, stop_time=2.0, reference=sc.reference)
    first = simulate(sc.plant, sc.plant_params, ctl, stop_time=1.0, reference=sc.reference)
    assert first.controller_state.n_steps == 1000 and first.controller_state.t == pytest.approx(1.0)
    np.testing.assert_array_equal(first.final_x, first.states()[-1])
    second = simulate(sc.plant, replace(sc.plant_params, x0=tuple(first.final_x)), ctl,
                      t0=1.0, stop_time=2.0, reference=sc.reference,
                      controller_state=first.controller_state)
    cols = [c for c in full.columns]
    a = full.table[1000:].view((float, len(cols)))
    b = second.table.view((float, len(cols)))
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)
    # a failed run has no final state to continue from
    bad = sc.with_overrides({"plant.x0": [2.9, 3.0, 0.0]}).simulate(design=design)
    assert not bad.success and bad.controller_state is None and bad.final_x is None
