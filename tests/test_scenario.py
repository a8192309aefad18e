"""Scenarios fig12/fig34/fig56: the paper's parameters, the design step, the figure
ranges of docs/method.md, section 5, the override names, file validation, report and plots."""

import json
import math

import numpy as np
import pytest

from tpsmc.runtime.control import Adaptation, Surface
from tpsmc.runtime.metrics import figure_metrics
from tpsmc.report import report_markdown, update_report
from tpsmc.scenario import (PAPER_SCENARIOS, Design, Scenario, ScenarioError, load_scenario,
                            scenario_names, scenario_path)

# The paper's parameters (docs/method.md, section 4 table; paper eqs. (30), (31) and section 4 text).
PAPER = {
    "fig12": dict(C=(12.0, 7.0, 1.0), k0=5.0, psi=0.05, gamma=0.5, phi=0.1, alpha=0.1,
                  surface=Surface.CONVENTIONAL, adaptation=Adaptation.LINEAR),
    "fig34": dict(C=(5.0, 8.0, 3.0), k0=2.0, psi=0.005, gamma=5.0, phi=0.5, alpha=1.0,
                  surface=Surface.INTEGRAL, adaptation=Adaptation.LINEAR),
    "fig56": dict(C=(5.0, 8.0, 3.0), k0=0.5, kbar=0.05, psi=0.005, eps=0.002, mu=0.6,
                  gamma=5.0, phi=0.5, alpha=1.0, surface=Surface.INTEGRAL,
                  adaptation=Adaptation.SIGMA),
}


def test_bundled_names():
    assert scenario_names() == ["arm2", "duffing", "fig12", "fig34", "fig56", "pendulum", "tora",
                                "wing2"]
    assert PAPER_SCENARIOS == ("fig12", "fig34", "fig56")


@pytest.mark.parametrize("name", sorted(PAPER))
def test_scenarios_carry_the_papers_parameters(name):
    sc = load_scenario(name)
    want = PAPER[name]
    for key in ("C", "k0", "kbar", "psi", "eps", "mu", "surface", "adaptation"):
        if key in want:
            assert getattr(sc.smc, key) == want[key], key
    pdc = {"alpha": want["alpha"], "gamma": want["gamma"], "phi": want["phi"]}
    if name != "fig12":
        # our choice, not the paper's (which prints no gains): a damping-ratio floor of
        # 0.7 reproduces Fig 3's state range [-0.35, 0.1] (docs/reproduction.md)
        pdc["damping"] = 0.7
    assert sc.pdc == pdc
    p = sc.plant_params
    assert p.x0 == (0.0, 0.0, -0.35)
    assert (p.d1, p.d2, p.d3, p.db) == (0.3, 0.2, 0.4, 1.0)
    assert (p.w_offset, p.w_amplitude) == (0.05, 0.05)       # w = 0.1 xi (docs/method.md, section 1)
    assert sc.plant.name == "paper27"
    assert sc.stop_time == 10.0 and sc.step == 1e-3
    assert sc.tp == {"grid": [101], "hull": "cno", "sv_tol": 1e-10}
    if name == "fig12":
        xd = sc.reference
        t = 0.83
        np.testing.assert_allclose(xd(t), [math.sin(t), math.cos(t), -math.sin(t)], atol=1e-15)
    else:
        assert sc.reference is None
    assert sc.smc.kbar > 0.0


# -- the design step ------------------------------------------------------------

def test_best_hull_scenario_records_the_choice(scenario_design):
    """[tp] hull = "best" on the paper's model: two weighting functions, every normal
    hull is the same exact one, so the choice is the default's and so are the gains;
    the design carries the choice and every candidate's figure (design.json is written
    from Design.to_dict())."""
    sc = load_scenario("fig34").with_overrides({"tp.hull": "best"})
    assert sc.tp["hull"] == "best"
    d = sc.design()
    ref = scenario_design("fig34")
    assert d.model.hull == "cno"
    np.testing.assert_array_equal(d.model.core, ref.model.core)
    np.testing.assert_array_equal(d.pdc.K, ref.pdc.K)
    sel = d.selection
    assert sel["hull"] == "cno" and sel["keep"] is None and sel["n_vertices"] == 2
    fig = sel["figure"]
    assert fig["rate"] >= sc.pdc["alpha"] and fig["limit"] in ("input", "damping")
    assert (fig["gamma"], fig["phi"], fig["damping"]) == (
        sc.pdc["gamma"], sc.pdc["phi"], sc.pdc.get("damping"))
    assert [c["hull"] for c in sel["candidates"]] == ["cno", "snnn", "ino", "irno", "close",
                                                      "box"]
    assert all(c["rate"] == fig["rate"] for c in sel["candidates"])
    data = json.loads(json.dumps(d.to_dict(), allow_nan=False))
    assert data["selection"] == sel
    back = Design.from_dict(data)
    assert back.selection == sel and back.model.hull == "cno"
    assert "selection" not in ref.to_dict()          # the default hull: nothing chosen
    # the design figure of a chosen hull is the one recorded, not bisected again
    again = sc.design_figure(d)
    assert again.to_dict() == fig and again.describe().startswith("largest feasible decay rate")


def test_design_figure_of_the_papers_settings(scenario_design):
    """fig12 (alpha = 0.1, gamma = 0.5, phi = 0.1): the design is feasible well above
    the paper's rate, and the input constraint is what limits it; design_pdc refuses
    the upper end of the bracket."""
    from tpsmc.runtime.errors import InfeasibleDesignError
    from tpsmc.design.pdc import design_pdc

    sc = load_scenario("fig12")
    d = scenario_design("fig12")
    fig = sc.design_figure(d, tol=1e-2)
    assert fig.rate >= sc.pdc["alpha"] and fig.limit == "input"
    assert (fig.gamma, fig.phi, fig.n_vertices, fig.n_pairs) == (0.5, 0.1, 2, 1)
    with pytest.raises(InfeasibleDesignError) as exc:
        design_pdc(d.model, **{**sc.pdc, "alpha": fig.bracket[1]})
    assert exc.value.family == "input"
    assert "limited by the input constraint (Theorem 3)" in fig.describe()



@pytest.mark.parametrize("name", ["fig12", "fig34"])
def test_design_is_the_papers_tp_model_and_a_verified_pdc(name, scenario_design):
    sc = load_scenario(name)
    d = scenario_design(name)
    A, B = d.model.vertex_matrices()
    assert A.shape == (2, 3, 3) and B.shape == (2, 3, 1)
    # (28): third rows [3, -1.5, -1 | 3] and [-3, -1.5, -1 | 3]
    np.testing.assert_allclose(sorted(A[:, 2, 0]), [-3.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(A[:, 2, 1:], [[-1.5, -1.0]] * 2, atol=1e-12)
    np.testing.assert_allclose(B[:, :, 0], [[0, 0, 3]] * 2, atol=1e-12)
    for p in (-3.0, -1.1, 0.0, 2.4, 3.0):
        w = d.model.vertex_weights([p])
        # A(p)[2, 0] = -p from the convex blend
        assert float(w @ A[:, 2, 0]) == pytest.approx(-p, abs=1e-12)
        assert w.min() >= 0.0 and w.sum() == pytest.approx(1.0, abs=1e-14)
    pdc = d.pdc
    assert all(m >= 0.0 for m in pdc.margins.values()), pdc.margins
    assert pdc.certified_rate >= sc.pdc["alpha"]
    assert pdc.input_gain_bound <= sc.pdc["gamma"] / sc.pdc["phi"] * (1 + 1e-6)
    # the closed-loop vertex matrices decay at least at alpha
    for i in range(2):
        eigs = np.linalg.eigvals(A[i] - B[i] @ pdc.K[i])
        assert eigs.real.max() <= -sc.pdc["alpha"] + 1e-6
        if "damping" in sc.pdc:  # and have damping ratio >= the floor
            assert np.min(-eigs.real / np.abs(eigs)) >= sc.pdc["damping"]
    assert pdc.damping == sc.pdc.get("damping")


def test_design_is_deterministic_and_cached(scenario_design):
    a, b = load_scenario("fig34"), load_scenario("fig34")
    da, db = a.design(), b.design()
    np.testing.assert_array_equal(da.pdc.K, db.pdc.K)
    np.testing.assert_array_equal(da.model.vertex_matrices()[0], db.model.vertex_matrices()[0])
    np.testing.assert_array_equal(da.pdc.K, scenario_design("fig56").pdc.K)  # same inputs
    assert a.design() is da
    assert a.design_key() == load_scenario("fig56").design_key()
    # a controller/plant override keeps the design; a design override recomputes it
    assert a.with_overrides({"controller.kbar": 1.0, "plant.d1": 0.0}).design() is da
    g51 = a.with_overrides({"tp.grid": 51})
    assert g51.design_key() != a.design_key()
    d51 = g51.design()
    assert d51 is not da
    # affine model: the same vertices for any grid ...
    np.testing.assert_allclose(d51.model.vertex_matrices()[0], da.model.vertex_matrices()[0],
                               rtol=0, atol=1e-12)
    # ... so the same gains, up to the solver's precision: with the damping sector Clarabel
    # stops at a relative gap of about 1e-7 ("optimal_inaccurate"), which leaves the gains
    # reproducible to about 1e-5 under round-off changes of the vertices (tpsmc.design.pdc notes)
    np.testing.assert_allclose(d51.pdc.K, da.pdc.K, atol=1e-4)
    assert a.with_overrides({"pdc.alpha": 0.5}).design().pdc.alpha == 0.5


def test_design_round_trips_through_json(scenario_design):
    sc = load_scenario("fig56")
    d = scenario_design("fig56")
    back = Design.from_dict(json.loads(json.dumps(d.to_dict())))
    a = sc.simulate(stop_time=0.5, design=d)
    b = sc.simulate(stop_time=0.5, design=back)
    np.testing.assert_array_equal(a.table, b.table)


# -- the figures (docs/method.md, section 5) -------------------------------------------------
# The paper's ranges are axis limits read from its plots: "about" values are checked
# with a reading tolerance of 10 % of the plotted axis span; exact statements exactly.

def test_sigma0():
    assert load_scenario("fig12").simulate(stop_time=0.01)["sigma"][0] == pytest.approx(
        -7.35, abs=1e-13)
    for name in ("fig34", "fig56"):
        assert load_scenario(name).simulate(stop_time=0.01)["sigma"][0] == 0.0


def test_fig12_ranges(scenario_run):
    r = scenario_run("fig12")
    m = figure_metrics(r)
    t = r["time"]
    assert m["sigma0"] == pytest.approx(12 * 0 + 7 * (0 - 1) + 1 * (-0.35 - 0), abs=1e-13)
    # sigma returns to about 0 within a few seconds: inside the boundary layer from 3 s on
    assert np.abs(r["sigma"][t >= 3.0]).max() <= 0.05
    # then the states track xd = [sin t, cos t, -sin t] (2 % of the initial error)
    err = np.abs(r.states() - np.column_stack([r["xd1"], r["xd2"], r["xd3"]])).max(axis=1)
    assert err[t >= 4.0].max() <= 0.02
    assert m["settling_time"] <= 4.0
    # u roughly within [-6, 3] (axis span 9: tolerance 0.9), and it uses that range
    assert -6.9 <= m["u_min"] <= -3.0 and 1.5 <= m["u_max"] <= 3.9
    # k rises from 5 to about 15 (axis 5..15: tolerance 1)
    assert m["k0"] == 5.0
    assert 14.0 <= m["k_end"] <= 16.0
    assert np.all(np.diff(r["k"]) >= 0.0)


@pytest.mark.parametrize("name", ["fig34", "fig56"])
def test_integral_scenarios_state_ranges(name, scenario_run):
    """x3 from -0.35 to 0 within about 4 s, states within [-0.35, 0.1], |u| <= about 0.5."""
    r = scenario_run(name)
    m = figure_metrics(r)
    assert r["x3"][0] == -0.35
    assert m["settling_time"] <= 4.4            # 2 % band: |x| <= 0.007
    assert m["final_error"] < 1e-3
    # the paper's state axis is [-0.35, 0.1]: with the damping floor of [pdc] x3 stays below
    # 0.1 (0.088 fig34, 0.086 fig56); the undamped design overshot to 0.1185
    assert m["x_min"] == -0.35 and m["x_max"] <= 0.1
    assert max(-m["u_min"], m["u_max"]) <= 0.5 + 0.1
    assert m["sigma0"] == 0.0


def test_fig34_ranges(scenario_run):
    r = scenario_run("fig34")
    m = figure_metrics(r)
    assert m["max_abs_sigma"] < 0.1
    # k rises slowly from 2 to about 2.016 (axis 2..2.016: tolerance 0.0016) and keeps growing
    assert m["k0"] == 2.0
    assert 2.016 - 0.0016 <= m["k_end"] <= 2.016 + 0.0016
    k, t = r["k"], r["time"]
    assert np.all(np.diff(k) >= 0.0)
    last_second = k[-1] - k[np.searchsorted(t, 9.0)]
    assert last_second > 0.2 * (k[-1] - k[0]) / 10.0


def test_fig56_ranges(scenario_run):
    r = scenario_run("fig56")
    m = figure_metrics(r)
    assert m["max_abs_sigma"] <= 0.2
    # k bounded between 0.5 and about 0.64 (axis span 0.14: tolerance 0.014)
    assert m["k0"] == 0.5
    assert r["k"].min() >= 0.5 and m["k_max"] <= 0.64 + 0.014
    # k' = mu = 0.6 while k <= mu: k reaches mu after (0.6 - 0.5) / 0.6 s
    t_mu = r["time"][np.argmax(r["k"] > 0.6)]
    assert t_mu == pytest.approx(0.1 / 0.6, abs=2e-3)


# -- metrics ------------------------------------------------------------------

def test_figure_metrics_by_hand():
    from tpsmc.result import SimulationResult, result_columns
    t = np.arange(6) * 0.5
    cols = result_columns(2)
    data = {c: np.zeros(6) for c in cols}
    data["time"] = t
    data["x1"] = np.array([1.0, 0.5, 0.03, -0.01, 0.015, 0.004])
    data["x2"] = np.array([-0.5, 0.2, 0.01, 0.0, 0.0, -0.003])
    data["sigma"] = np.array([-2.0, 1.0, 0.1, -0.05, 0.0, 0.01])
    data["u"] = np.array([3.0, -1.0, 0.5, 0.0, 0.2, 0.1])
    data["k"] = np.array([1.0, 1.5, 1.6, 1.6, 1.7, 1.8])
    table = np.array(list(zip(*(data[c] for c in cols))), dtype=[(c, float) for c in cols])
    m = figure_metrics(SimulationResult(table))
    # band 0.02 * 1.0: the last sample outside is t = 1.0 (|x1| = 0.03)
    assert m["settling_time"] == 1.5
    assert m["sigma0"] == -2.0 and m["max_abs_sigma"] == 2.0
    assert m["max_abs_sigma_after"] == 0.05
    assert (m["u_min"], m["u_max"], m["k0"], m["k_end"], m["k_max"]) == (-1.0, 3.0, 1.0, 1.8, 1.8)
    assert m["final_error"] == pytest.approx(math.hypot(0.004, 0.003), abs=1e-17)
    assert (m["x_min"], m["x_max"], m["t_end"]) == (-0.5, 1.0, 2.5)
    data["x1"][-1] = 0.5
    table = np.array(list(zip(*(data[c] for c in cols))), dtype=[(c, float) for c in cols])
    assert math.isnan(figure_metrics(SimulationResult(table))["settling_time"])


# -- round trips and overrides --------------------------------------------------

@pytest.mark.parametrize("name", ["fig12", "fig34", "fig56"])
def test_round_trips(name, tmp_path):
    sc = load_scenario(name)
    d = sc.to_dict()
    json.dumps(d)   # plain data
    assert Scenario.from_dict(d) == sc
    assert Scenario.from_toml(sc.to_toml()) == sc
    path = tmp_path / "mine.toml"
    path.write_text(sc.to_toml())
    assert load_scenario(str(path)) == sc and load_scenario(path) == sc
    assert load_scenario(path).source == str(path)
    assert sc.to_dict() == Scenario.from_toml(scenario_path(name).read_text()).to_dict()


def test_overrides_of_every_kind():
    sc = load_scenario("fig12")
    new = sc.with_overrides({"plant.d1": 0.1, "controller.kbar": 2.0, "pdc.alpha": 0.5,
                             "tp.grid": 51, "step": 5e-4, "stop_time": 5,
                             "plant.x0[3]": -0.2, "controller.C[1]": 10,
                             "reference.omega": 2.0, "reference.sin[3]": -2.0,
                             "plant.w_seed": 7, "controller.surface": "integral"})
    assert new.plant_params.d1 == 0.1 and new.smc.kbar == 2.0 and new.pdc["alpha"] == 0.5
    assert new.tp["grid"] == [51] and new.step == 5e-4 and new.stop_time == 5.0
    assert new.plant_params.x0 == (0.0, 0.0, -0.2) and new.smc.C == (10.0, 7.0, 1.0)
    assert new.reference.omega == 2.0 and new.reference.sin == (1.0, 0.0, -2.0)
    assert new.plant_params.w_seed == 7 and new.smc.surface is Surface.INTEGRAL
    # the original is untouched
    assert sc == load_scenario("fig12")
    assert sc.with_overrides({"plant.x0": (0.1, 0.2, 0.3)}).plant_params.x0 == (0.1, 0.2, 0.3)
    assert sc.with_overrides({"plant.x0": np.array([0.1, 0.2, 0.3])}).plant_params.x0[2] == 0.3
    assert sc.with_overrides({}) == sc


def test_override_names_cover_the_fields():
    sc = load_scenario("fig34")
    names = sc.override_names()
    for f in ("C", "C[1]", "C[3]", "k0", "kbar", "psi", "eps", "mu", "surface", "adaptation",
              "internal_step"):
        assert f"controller.{f}" in names
    for f in ("x0", "x0[1]", "x0[3]", "d1", "d2", "d3", "db", "w_offset", "w_amplitude",
              "w_hold", "w_seed", "internal_step"):
        assert f"plant.{f}" in names
    assert "reference.omega" not in names          # fig34 has no reference
    assert "reference.omega" in load_scenario("fig12").override_names()


@pytest.mark.parametrize("overrides, match", [
    ({"plant.foo": 1.0}, r"unknown override 'plant.foo' for scenario 'fig34'; allowed: step, "
                         r"stop_time, plant.x0, plant.x0\[1\]"),
    ({"kbar": 1.0}, r"unknown override 'kbar'.*controller.kbar"),
    ({"plant.x0[4]": 1.0}, r"index 4 out of range; plant.x0 has elements 1..3"),
    ({"plant.x0[0]": 1.0}, r"index 0 out of range"),
    ({"plant.d1[1]": 1.0}, r"override 'plant.d1\[1\]': plant.d1 is not an array"),
    ({"plant.d1": "big"}, r"\[plant\] d1 must be a real number, got 'big'"),
    ({"plant.d1": True}, r"\[plant\] d1 must be a number or string, not a boolean"),
    ({"plant.w_seed": 1.5}, r"\[plant\] w_seed must be an integer, got 1.5"),
    ({"plant.x0": [1.0, 2.0]}, r"\[plant\] x0 must have 3 entries, got 2"),
    ({"plant.x0[2]": "a"}, r"x0 must contain real numbers only"),
    ({"controller.psi": -1.0}, r"\[controller\]: psi must be finite and >= 0, got -1.0"),
    ({"controller.C": [1.0, 2.0]}, r"C must have n = 3 entries for plant 'paper27', got 2"),
    ({"controller.adaptation": "fast"}, r"adaptation = 'fast' is not allowed"),
    ({"step": 0.0}, r"step must be a finite real number > 0, got 0.0"),
    ({"stop_time": 1.0005}, r"stop_time = 1.0005 s is not a whole number of steps"),
    ({"tp.grid": 1}, r"\[tp\] grid must be an integer >= 2"),
    ({"tp.hull": 3}, r"\[tp\] hull = 3 is unknown; allowed: snnn, cno, ino, irno, close, box, "
                     r"best"),
    ({"tp.hull": "tight"}, r"\[tp\] hull = 'tight' is unknown"),
    ({"pdc.alpha": -1.0}, r"\[pdc\] alpha must be a finite real number >= 0, got -1.0"),
    ({"pdc.gamma": math.inf}, r"\[pdc\] gamma must be a finite real number > 0, got inf"),
    ({"pdc.damping": 1.0}, r"\[pdc\] damping must be a real number in the open interval "
                           r"\(0, 1\) \(a damping-ratio floor\), got 1.0"),
    ({"pdc.damping": 0}, r"\[pdc\] damping must be a real number in the open interval"),
    ({"pdc.damping": "high"}, r"\[pdc\] damping must be a real number.*got 'high'"),
    ({3: 1.0}, r"override name must be a string, got 3"),
])
def test_bad_overrides_are_clear_errors(overrides, match):
    with pytest.raises(ScenarioError, match=match):
        load_scenario("fig34").with_overrides(overrides)


def _base():
    return load_scenario("fig34").to_dict()


@pytest.mark.parametrize("edit, match", [
    (lambda d: d.update(horizon=3), r"unknown key\(s\) \['horizon'\]; allowed: name, "),
    (lambda d: d["controller"].update(gain=3), r"\[controller\]: unknown key\(s\) \['gain'\]; "
                                               r"allowed: C, adaptation"),
    (lambda d: d["plant"].update(mass=1), r"\[plant\]: unknown key\(s\) \['mass'\]"),
    (lambda d: d.pop("pdc"), r"missing required key\(s\) \['pdc'\]"),
    (lambda d: d["controller"].pop("k0"), r"\[controller\]: missing required key\(s\) \['k0'\]"),
    (lambda d: d["pdc"].pop("phi"), r"needs both gamma and phi, or neither"),
    (lambda d: d["tp"].update(keep=0), r"\[tp\] keep must be an integer >= 1"),
    (lambda d: d["tp"].update(grid=[11, 11]), r"list of 1 such integers"),
    (lambda d: d.update(plant_model="cartpole"), r"plant_model: unknown plant 'cartpole'"),
    (lambda d: d.update(reference={"type": "square"}), r"type must be 'harmonic' or 'zero'"),
    (lambda d: d.update(reference={"type": "harmonic", "sin": [1.0]}),
     r"\[reference\] sin must be a list of 3 real numbers"),
    (lambda d: d.update(title=5), r"title must be a string, got 5"),
])
def test_bad_scenario_data_are_clear_errors(edit, match):
    d = _base()
    edit(d)
    with pytest.raises(ScenarioError, match=match):
        Scenario.from_dict(d)


def test_pdc_damping_key():
    sc = load_scenario("fig34")
    assert sc.pdc["damping"] == 0.7 and sc.design().pdc.damping == 0.7
    assert "pdc.damping" in sc.override_names()
    other = sc.with_overrides({"pdc.damping": 0.6})
    assert other.pdc["damping"] == 0.6 and other.design_key() != sc.design_key()
    assert Scenario.from_toml(sc.to_toml()) == sc
    d = _base()
    del d["pdc"]["damping"]
    assert "damping" not in Scenario.from_dict(d).pdc


def test_zero_reference_means_none_and_pdc_without_input_constraint():
    d = _base()
    d["reference"] = {"type": "zero"}
    d["pdc"] = {"alpha": 1.0, "solver": "CLARABEL"}
    sc = Scenario.from_dict(d)
    assert sc.reference is None and sc.pdc == {"alpha": 1.0, "solver": "CLARABEL"}
    assert Scenario.from_toml(sc.to_toml()) == sc


def test_load_errors(tmp_path):
    with pytest.raises(ScenarioError, match=r"'fig99' is neither a bundled name \['arm2', "
                                            r"'duffing', 'fig12', 'fig34', 'fig56', 'pendulum', "
                                            r"'tora', 'wing2'\] nor an existing TOML file"):
        load_scenario("fig99")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(ScenarioError, match=r"invalid TOML"):
        load_scenario(bad)
    with pytest.raises(ScenarioError, match=r"unknown scenario 'x'"):
        scenario_path("x")


# -- report, CLI and plots ------------------------------------------------------

def test_report_and_update(scenario_run, tmp_path):
    results = {n: scenario_run(n) for n in PAPER_SCENARIOS}
    text = report_markdown(results=results)
    m = figure_metrics(results["fig12"])
    assert "### fig12" in text and "### fig56" in text
    assert f"| sigma(0) | -7.35 exactly | {m['sigma0']:.6g} |" in text
    assert f"{m['k_end']:.6g}" in text
    doc = tmp_path / "r.md"
    begin = ("<!-- BEGIN measured (python -m tpsmc.report --update "
             "docs/reproduction.md) -->")
    doc.write_text(f"head\n{begin}\nold\n<!-- END measured -->\ntail\n")
    update_report(doc, text)
    new = doc.read_text()
    assert new.startswith("head\n") and new.endswith("<!-- END measured -->\ntail\n")
    assert "old" not in new and text.strip() in new
    update_report(doc, text)
    assert doc.read_text() == new                      # idempotent
    (tmp_path / "plain.md").write_text("no markers")
    with pytest.raises(ScenarioError, match=r"has no block between"):
        update_report(tmp_path / "plain.md", text)


def test_cli_prints_a_scenario_and_the_list(capsys):
    from plant_models import bundled_plants
    from tpsmc.cli import main

    assert main(["info", "fig56", "--toml"]) == 0
    assert Scenario.from_toml(capsys.readouterr().out) == load_scenario("fig56")
    assert main(["info"]) == 0
    lines = capsys.readouterr().out.splitlines()
    k = lines.index("bundled plants:")
    assert lines[0] == "bundled scenarios:"
    assert [line.split(":")[0].strip() for line in lines[1:k]] == scenario_names()
    assert [line.split(":")[0].strip() for line in lines[k + 1:]] == bundled_plants()


@pytest.mark.parametrize("name", ["fig12", "fig56"])
def test_plot_layout(name, scenario_run, tmp_path):
    from tpsmc.plotting import PANELS, plot_result, save_scenario_figure
    r = scenario_run(name)
    fig = plot_result(r, name=name)
    axes = fig.axes
    assert [a.get_title() for a in axes] == [cap for _, cap in PANELS[name]]
    states = axes[0]
    lines = {ln.get_label(): ln for ln in states.get_lines()}
    np.testing.assert_array_equal(lines["x3(t)"].get_ydata(), r["x3"])
    assert ("xd1(t)" in lines) == (name == "fig12")     # the reference only when tracking
    kinds = [k for k, _ in PANELS[name]]
    for ax, kind in zip(axes[1:], kinds[1:]):
        np.testing.assert_array_equal(ax.get_lines()[0].get_ydata(), r[kind])
    import matplotlib.pyplot as plt
    plt.close(fig)
    path = save_scenario_figure(load_scenario(name), tmp_path / f"{name}.png", result=r)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
