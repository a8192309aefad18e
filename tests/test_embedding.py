"""Quasi-LPV forms derived from a plant's equations (plant_models.nominal, plant_models.ftc,
plant_models.embedding, tpsmc.design.embedding, tpsmc embed): the pieces against
analytic results and finite differences, the derived forms against the hand-written ones
of the bundled plants, the closed loops of the derived plants, and every error a user can
meet with its text."""

import copy
import json
import math
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from edits import edited

import plant_models
from plant_models import expressions as ex
from plant_models import get_plant
from plant_models.embedding import derive_candidates, plant_file_text, region_only
from plant_models.ftc import QUAD_RTOL, ftc_form, segment_mean
from plant_models.plant_file import (
    PlantFileError,
    load_plant_file,
    parse_plant,
    parse_plant_text,
)
from tpsmc.runtime.errors import ModelError
from tpsmc.scenario import Scenario, ScenarioError, load_scenario

BUNDLED = Path(plant_models.__file__).parent / "plants"
PLANTS = Path(__file__).parent / "plants"


def _data(name):
    return tomllib.loads((BUNDLED / f"{name}.toml").read_text())


def _grid_points(domain, g):
    axes = [np.linspace(lo, hi, g) for lo, hi in domain]
    return np.stack([a.reshape(-1) for a in np.meshgrid(*axes, indexing="ij")], axis=1)


# -- expression trees: text, derivatives, SymPy ---------------------------------------

def _random_tree(rng, depth):
    if depth == 0 or rng.uniform() < 0.2:
        return ex.Name(rng.choice(["x1", "x2", "k"])) if rng.uniform() < 0.7 else \
            ex.Num(float(rng.choice([0.5, 2.0, 3.0, 1e-3])))
    kind = rng.integers(0, 4)
    if kind == 0:
        return ex.Neg(_random_tree(rng, depth - 1))
    if kind == 1:
        fn = str(rng.choice(["sin", "cos", "exp", "atan", "sinc", "tanh"]))
        return ex.Call(fn, (_random_tree(rng, depth - 1),))
    op = str(rng.choice(["+", "-", "*", "/", "**"]))
    right = ex.Num(float(rng.choice([2.0, 3.0]))) if op == "**" else _random_tree(rng, depth - 1)
    return ex.Bin(op, _random_tree(rng, depth - 1), right)


def test_a_tree_printed_as_text_parses_back_to_itself():
    rng = np.random.default_rng(1)
    for _ in range(400):
        t = _random_tree(rng, 5)
        text = ex.to_text(t)
        assert ex.parse(text, "t", {"x1", "x2", "k"}) == t, text
    assert ex.to_text(ex.parse("-(a*b)/c - (d - e)**2", "t", set("abcde"))) == \
        "-(a*b)/c - (d - e)**2"


@pytest.mark.parametrize("text", [
    "x1**3*sin(x2) + exp(x1*x2) - atan2(x1, x2)", "min(x1, x2)*max(x1, 2*x2)",
    "tan(x1)/sqrt(1 + x2**2) + log(2 + cos(x1))", "abs(x1 - x2)*tanh(x1)", "sinh(x1)*cosh(x2)",
    "x1**x2", "sinc(x1 + 0.3)*x2", "atan(x1*x2)**2"])
def test_derivatives_equal_central_differences(text):
    t = ex.parse(text, "t", {"x1", "x2"})
    rng = np.random.default_rng(2)
    for _ in range(20):
        e = {"x1": rng.uniform(0.2, 1.5), "x2": rng.uniform(0.2, 1.5)}
        if abs(e["x1"] - e["x2"]) < 0.05 or abs(e["x1"] - 2 * e["x2"]) < 0.05:
            continue  # a kink of min, max or abs
        for v in ("x1", "x2"):
            d = float(ex.evaluate(ex.derivative(t, v), e))
            h = 1e-5
            fd = (float(ex.evaluate(t, {**e, v: e[v] + h}))
                  - float(ex.evaluate(t, {**e, v: e[v] - h}))) / (2 * h)
            assert d == pytest.approx(fd, rel=1e-6, abs=1e-8), (text, v, e)


def test_simplified_drops_zeros_and_keeps_the_value():
    t = ex.parse("-(1 + 0*sin(t))*x1*x1 - (1.5 + 0*cos(t))*x2 + 1*x3/1", "t",
                 {"t", "x1", "x2", "x3"})
    s = ex.simplified(t)
    assert "t" not in ex.names(s)
    assert ex.to_text(s) == "-x1*x1 - 1.5*x2 + x3"
    e = {"t": 0.7, "x1": 1.3, "x2": -0.4, "x3": 2.0}
    assert float(ex.evaluate(s, e)) == pytest.approx(float(ex.evaluate(t, e)), rel=1e-15)


def test_from_sympy_writes_what_the_printers_compute_and_refuses_the_rest():
    sp = pytest.importorskip("sympy")
    x, y = sp.symbols("x y", real=True)
    exprs = [sp.sin(x) / x, -x ** 2 * sp.cos(y) / (3 * (1 + x ** 2)), sp.sqrt(x) + sp.pi,
             sp.sinc(x) * sp.sec(y), x ** sp.Rational(3, 2), sp.exp(x) - 1, sp.cot(x) * sp.csc(y),
             sp.Min(x, y, 2) + sp.atan2(y, x), sp.Abs(x - y) * sp.sign(y)]
    for e in exprs:
        t = ex.from_sympy(e)
        assert ex.parse(ex.to_text(t), "t", {"x", "y"}) is not None
        for xv, yv in ((0.3, 1.7), (2.2, 0.4)):
            assert float(ex.evaluate(t, {"x": xv, "y": yv})) == pytest.approx(
                float(e.subs({x: xv, y: yv})), rel=1e-14), e
    for bad in (sp.Piecewise((x, x > 0), (0, True)), sp.Integral(x, (y, 0, 1)), sp.asin(x),
                sp.I * x, sp.oo):
        with pytest.raises(ex.ExpressionError, match="cannot be written|not a real|not a finite"):
            ex.from_sympy(bad)


# -- the quadrature and the numeric core ----------------------------------------------

def test_segment_mean_equals_the_closed_forms():
    X = np.linspace(-4.0, 4.0, 81)[:, None]
    got = segment_mean(lambda Y: np.cos(Y[:, 0]), X)
    np.testing.assert_allclose(got, np.sinc(X[:, 0] / np.pi), rtol=0, atol=1e-14)
    got = segment_mean(lambda Y: np.exp(Y[:, 0]), X)
    want = np.where(X[:, 0] != 0, np.expm1(X[:, 0]) / np.where(X[:, 0] != 0, X[:, 0], 1), 1.0)
    np.testing.assert_allclose(got, want, rtol=10 * QUAD_RTOL)
    # the mean of a matrix per point, in blocks (the points beyond one block)
    X2 = np.random.default_rng(0).uniform(-1, 1, size=(3000, 2))
    got = segment_mean(lambda Y: np.stack([Y, Y ** 2], axis=1), X2)
    np.testing.assert_allclose(got, np.stack([X2 / 2, X2 ** 2 / 3], axis=1), atol=1e-15)


def test_segment_mean_refuses_an_integrand_with_a_kink():
    with pytest.raises(ModelError, match=r"does not converge to 1e-12 with 512 Gauss-Legendre "
                                         r"nodes \(plant_models.ftc.QUAD_MAX_NODES\)"):
        segment_mean(lambda Y: np.abs(Y[:, 0] - 1.0), np.array([[3.0]]))


def _pendulum_callables():
    def f0(X):
        return np.column_stack([X[:, 1], -9.81 * np.sin(X[:, 0]) - 0.2 * X[:, 1] + 2 * X[:, 2],
                                -4 * X[:, 2] - X[:, 1] + 0 * X[:, 3], -X[:, 3]])

    def g(X):
        return np.column_stack([0 * X[:, 0], 0 * X[:, 0], 2.0 / (1 + X[:, 3] ** 2), 0 * X[:, 0]])

    def jac(X):
        J = np.zeros((len(X), 4, 4))
        J[:, 0, 1] = 1
        J[:, 1, 0] = -9.81 * np.cos(X[:, 0])
        J[:, 1, 1], J[:, 1, 2] = -0.2, 2.0
        J[:, 2, 1], J[:, 2, 2], J[:, 3, 3] = -1.0, -4.0, -1.0
        return J
    return f0, g, jac


@pytest.mark.parametrize("exact", [True, False])
def test_ftc_form_of_callables_is_exact_on_the_states_it_depends_on(exact):
    f0, g, jac = _pendulum_callables()
    region = [(-3, 3), (-5, 5), (-5, 5), (-1, 1)]
    form = ftc_form(f0, g, region, jacobian=jac if exact else None)
    assert form.scheduled == (0, 3)  # A on x1, B on x4: the others stay out
    assert form.dep[1, 0].tolist() == [True, False] and form.dep[2, 4].tolist() == [False, True]
    rng = np.random.default_rng(5)
    X = rng.uniform([-3, -5, -5, -1], [3, 5, 5, 1], size=(200, 4))
    u = rng.uniform(-3, 3, size=200)
    S = form.lpv(X[:, [0, 3]])
    lhs = np.einsum("kij,kj->ki", S[:, :, :4], X) + S[:, :, 4] * u[:, None]
    rhs = f0(X) + g(X) * u[:, None]
    np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-12 if exact else 1e-9)
    # the gravity entry is the sinc of the closed form
    np.testing.assert_allclose(S[:, 1, 0], -9.81 * np.sinc(X[:, 0] / np.pi),
                               atol=1e-13 if exact else 1e-9)


def test_ftc_form_needs_the_origin_as_equilibrium():
    f0, g, jac = _pendulum_callables()
    from tpsmc.runtime.errors import DomainError
    with pytest.raises(DomainError, match=r"f0\(0\) = \[1.0, 0.0\] is not 0"):
        ftc_form(lambda X: np.column_stack([1 + 0 * X[:, 0], X[:, 0]]), g, [(-1, 1), (-1, 1)])
    with pytest.raises(DomainError, match=r"low <= 0 <= high"):
        ftc_form(f0, g, [(1, 3), (-5, 5), (-5, 5), (-1, 1)])


# -- what a derived plant file may not say, each with its text -------------------------

def _region_plant(**edits):
    return edited(_data("duffing_derived"), edits)


@pytest.mark.parametrize("edits, match", [
    ({"equations.x2": "-x1 - k3*x1**3 - c*x2 + u**2 + w"},
     r"\[equations\] x2 = '-x1 - k3\*x1\*\*3 - c\*x2 \+ u\*\*2 \+ w' is not affine in the input u: "
     r"a derived LPV form needs dx/dt = f0\(x\) \+ g\(x\) u, but at x = \["),
    ({"equations.x2": "-x1 - c*x2 + sin(u)"}, r"is not affine in the input u"),
    ({"equations.x1": "x2 + 0.5"},
     r"f0\(0\) = \[0.5, 0\] is not 0: \[equations\] x1 is 0.5 at x = 0 with u = 0 \(nominal "
     r"parameters, zero disturbance\); a derived LPV form dx/dt = A\(x\) x \+ B\(x\) u needs the "
     r"origin to be the nominal equilibrium, f0\(0\) = 0"),
    ({"equations.x2": "-x1 - c*x2*cos(t) + u"},
     r"\[equations\] x2 = '-x1 - c\*x2\*cos\(t\) \+ u': the nominal plant \(parameters at their "
     r"nominal values, zero disturbance\) depends on the time t"),
    ({"equations.x2": "-x1 + log(x1) + u"}, r"its f0\(x\) .* is -inf at x = \[0, 0\], t = .*, a point of "
                                             r"\[region\]: it must be finite all over the region"),
    ({"region.x2": None}, r"\[region\]: state\(s\) \['x2'\] missing; \[region\] bounds every "
                          r"state: x1 = \[low, high\], x2 = \[low, high\]"),
    ({"region.x1": [0.5, 2.0]}, r"\[region\] x1 = \[0.5, 2.0\] does not hold 0: the region must "
                                r"hold the origin"),
    ({"region.x1": [1.0, -1.0]}, r"\[region\] x1 = \[1.0, -1.0\] is empty or reversed"),
    ({"region.x3": [0.0, 1.0]}, r"\[region\]: unknown key\(s\) \['x3'\]"),
    ({"region": None}, r"missing \[\[scheduling\]\] and \[lpv\], or \[region\]"),
    ({"lpv": {"A": [["0", "1"], ["-1", "-c"]], "B": ["0", "1"]}},
     r"\[\[scheduling\]\] is missing; a hand-written LPV form needs both"),
])
def test_a_bad_derived_plant_is_a_clear_error(edits, match):
    with pytest.raises(PlantFileError, match=match):
        parse_plant(_region_plant(**edits), "d.toml")


def test_the_nominal_split_drops_the_uncertainties_and_keeps_the_constants():
    pf = parse_plant(_data("duffing_derived"), "d.toml")
    assert pf.derived and pf.region == ((-2.0, 2.0), (-5.0, 5.0))
    assert [ex.to_text(t) for t in pf.f0] == ["x2", "-x1 - k3*x1**3 - c*x2"]
    assert [ex.to_text(t) for t in pf.g] == ["0", "1"]
    plant = get_plant("duffing_derived")
    assert plant.lpv is None and plant.n_scheduling == 0 and plant.region == pf.region
    with pytest.raises(ValueError, match="has no LPV form: it is derived"):
        pf.lpv([0.0])


# -- [lpv] entries computed by quadrature ---------------------------------------------

def test_an_integral_entry_is_the_mean_along_the_segment():
    d = _data("duffing")
    d["lpv"]["A"][1][0] = {"expr": "-1", "integral": "-3*k3*p1**2"}  # hand-written FTC entry
    d["scheduling"][0].update(expr="x1", domain=[-2.0, 2.0])
    pf = parse_plant(d, "d.toml")
    assert pf.symbolic.endswith("no symbolic proof: [lpv] A[2][1] is an integral (computed by "
                                "Gauss-Legendre quadrature)")
    P = np.linspace(-2, 2, 9)[:, None]
    np.testing.assert_allclose(pf.lpv(P)[:, 1, 0], -1 - P[:, 0] ** 2, rtol=1e-14)
    d["scheduling"][0].update(expr="x1**2", domain=[0.0, 4.0])
    with pytest.raises(PlantFileError, match=r"\[lpv\] A\[2\]\[1\] integral = '-3\*k3\*p1\*\*2' "
                                             r"uses p1, which is no state"):
        parse_plant(d, "d.toml")
    d["scheduling"][0].update(expr="x1", domain=[-2.0, 2.0])
    d["lpv"]["A"][1][0] = {"expr": "-1", "integral": "-3*k3*p1**2", "sum": "1"}
    with pytest.raises(PlantFileError, match=r"\[lpv\] A\[2\]\[1\]: unknown key\(s\) \['sum'\]"):
        parse_plant(d, "d.toml")
    d["lpv"]["A"][1][0] = {"expr": "-1", "integral": "-2*k3*p1**2"}  # a wrong form is found
    with pytest.raises(PlantFileError, match=r"\[lpv\] does not equal \[equations\]"):
        parse_plant(d, "d.toml")


# -- the candidates against the hand-written forms ------------------------------------

def test_paper27_derived_is_the_hand_written_form():
    hand = get_plant("paper27").source
    derivation = derive_candidates(get_plant("paper27_derived").source)
    assert [c.label for c in derivation.candidates] == ["ftc/state"]
    pf = derivation.candidates[0].plant_file
    assert [(ex.to_text(s.expr), s.domain) for s in pf.scheduling] == [("x1", (-3.0, 3.0))]
    assert pf.symbolic == "proved equal (sympy)"
    P = _grid_points(pf.lpv_domain if hasattr(pf, "lpv_domain") else
                     [s.domain for s in pf.scheduling], 101)
    np.testing.assert_array_equal(pf.lpv(P), hand.lpv(P))


def test_duffing_derived_has_the_hand_written_factor_form():
    hand = get_plant("duffing").source
    derivation = derive_candidates(get_plant("duffing_derived").source)
    by = {c.label: c.plant_file for c in derivation.candidates}
    assert list(by) == ["ftc/state", "ftc/factor"]
    factor = by["ftc/factor"]
    assert [(ex.to_text(s.expr), s.domain) for s in factor.scheduling] == [("x1**2", (0.0, 4.0))]
    P = np.linspace(0, 4, 41)[:, None]
    np.testing.assert_allclose(factor.lpv(P), hand.lpv(P), rtol=0, atol=1e-15)
    state = by["ftc/state"]
    X = np.linspace(-2, 2, 41)[:, None]
    np.testing.assert_allclose(state.lpv(X), hand.lpv(X ** 2), rtol=0, atol=1e-15)


def test_tora_candidates_hold_the_hand_written_form_and_the_plain_ftc_one():
    hand = get_plant("tora").source
    derivation = derive_candidates(get_plant("tora_derived").source)
    by = {c.label: c for c in derivation.candidates}
    ftc = by["ftc/state"].plant_file
    assert [ex.to_text(s.expr) for s in ftc.scheduling] == ["x1", "x3", "x4"]
    assert sum(isinstance(e, type(ftc.A[1][0])) for row in ftc.A for e in row) > 0
    same = by["terms(x2: x1, x4; x4: x1, x4)/state"].plant_file  # x4 pulled out, as by hand
    assert [ex.to_text(s.expr) for s in same.scheduling] == ["x3", "x4"]
    P = _grid_points([s.domain for s in hand.scheduling], 9)
    np.testing.assert_allclose(same.lpv(P), hand.lpv(P), rtol=1e-14, atol=1e-15)
    sinc = by["terms(x2: x1, sin x3; x4: x1, sin x3)/state"].plant_file
    assert "sinc(p1)" in sinc.definition["lpv"]["A"][1][2]
    # every candidate: A(x) x + B(x) u equals the equations (an independent evaluation)
    rng = np.random.default_rng(3)
    X = rng.uniform([-1, -1, -0.78, -0.5], [1, 1, 0.78, 0.5], size=(50, 4))
    u = rng.uniform(-2, 2, size=50)
    nominal = get_plant("tora").default_params().nominal()
    f = np.array([get_plant("tora").rhs(0.0, x, uu, 0.0, nominal) for x, uu in zip(X, u)])
    for c in derivation.candidates:
        plant = c.plant_file.plant_model()
        P = np.array([plant.scheduling(x) for x in X])
        S = c.plant_file.lpv(P)
        got = np.einsum("kij,kj->ki", S[:, :, :4], X) + S[:, :, 4] * u[:, None]
        np.testing.assert_allclose(got, f, rtol=1e-10, atol=1e-12, err_msg=c.label)


def test_a_state_that_cancels_stays_out_of_the_scheduling():
    d = _region_plant(**{"equations.x2": "-x1*x1*(cos(x2)**2 + sin(x2)**2) - c*x2 + u"})
    derivation = derive_candidates(parse_plant(d, "d.toml"))
    first = derivation.candidates[0]  # the ftc form (or one equal to it, with fewer integrals)
    assert first.label in ("ftc/state", "terms(x2: x1, x1)/state")
    # its entry names x2, but does not vary with it: x2 stays out
    assert [ex.to_text(s.expr) for s in first.plant_file.scheduling] == ["x1"]
    assert first.plant_file.lpv([1.5])[1, 0] == pytest.approx(-1.5, rel=1e-14)


def test_without_sympy_the_ftc_form_is_computed_by_quadrature(monkeypatch):
    symbolic = derive_candidates(get_plant("pendulum").source).candidates[0].plant_file
    monkeypatch.setitem(sys.modules, "sympy", None)
    derivation = derive_candidates(get_plant("pendulum").source)
    assert [c.label for c in derivation.candidates] == ["ftc/state"]
    assert "SymPy is not installed" in derivation.notes[0]
    numeric = derivation.candidates[0].plant_file
    assert numeric.definition["lpv"]["A"][1][0] == {"integral": "-a*cos(p1)"}
    assert symbolic.definition["lpv"]["A"][1][0] == "-a*sinc(p1)"
    P = np.linspace(-3, 3, 61)[:, None]
    np.testing.assert_allclose(numeric.lpv(P), symbolic.lpv(P), rtol=0, atol=1e-13)


def test_the_candidates_are_bounded():
    derivation = derive_candidates(get_plant("tora_derived").source, max_candidates=3)
    assert len(derivation.candidates) == 3
    assert any("stopped at 3 candidates (plant_models.embedding.MAX_CANDIDATES)" in n
               for n in derivation.notes)


def test_a_derived_form_written_as_text_reads_back_the_same():
    c = derive_candidates(get_plant("tora_derived").source).candidates[0]  # with integrals
    text = plant_file_text(c.plant_file.definition, ["a header", "two\nlines"])
    assert text.startswith("# a header\n# two\\nlines\n")
    assert parse_plant_text(text, "x.toml").digest == c.plant_file.digest


# -- the choice -----------------------------------------------------------------------

def test_the_choice_is_the_largest_decay_rate_and_records_every_candidate():
    from tpsmc.design.decay import max_decay_rate
    from tpsmc.design.embedding import best_embedding
    from tpsmc.design.tp import tp_transform
    derivation = derive_candidates(load_plant_file(PLANTS / "vanderpol.toml"))
    sel = best_embedding(derivation.candidates, 11, gamma=10.0, phi=1.6, max_judged=4,
                         max_vertices=4)
    recs = sel.to_dict()["candidates"]
    assert [r["label"] for r in recs] == [c.label for c in derivation.candidates]
    judged = [r for r in recs if r["skipped"] is None]
    assert len(judged) == 4
    assert any(r["skipped"] and r["skipped"].startswith("not judged: the 4 candidates with the "
                                                        "fewest scheduling variables")
               or r["skipped"] and "vertices > max_vertices = 4" in r["skipped"] for r in recs)
    # each judged figure is that of its own TP model, and the chosen one is the largest
    for r, c in zip(recs, derivation.candidates):
        if r["skipped"] is None:
            m = tp_transform(c.lpv, c.domain, [11] * len(c.domain), dep=c.dep)
            assert max_decay_rate(m, gamma=10.0, phi=1.6).rate == r["rate"]
    assert sel.figure.rate == max(r["rate"] for r in judged)
    assert recs[sel.index]["label"] == sel.label == "terms(x2: x2)/state"


def test_a_grid_too_large_skips_the_candidate_before_sampling():
    from tpsmc.design.embedding import best_embedding
    derivation = derive_candidates(get_plant("tora_derived").source, max_candidates=3)
    sel = best_embedding(derivation.candidates, 23, max_judged=1)
    recs = sel.to_dict()["candidates"]
    assert recs[2]["skipped"].startswith("grid [23, 23, 23, 23] has 279841 points, more than "
                                         "the limit max_grid_points = 100000")
    assert recs[0]["skipped"].startswith("54 vertices > max_vertices = 64") or \
        recs[0]["n_vertices"] == 54


# -- scenarios of derived plants ------------------------------------------------------

def _derived_scenario(name, plant, **edits):
    d = load_scenario(name).to_dict()
    d.update(plant_model=plant, name=f"{name}_derived")
    d["tp"]["grid"] = d["tp"]["grid"][0] if isinstance(d["tp"]["grid"], list) else d["tp"]["grid"]
    for k, v in edits.items():
        d[k] = v
    return Scenario.from_dict(d)


def test_the_papers_scenario_on_the_derived_plant_gives_the_same_bits(scenario_run):
    sc = _derived_scenario("fig34", "paper27_derived")
    assert sc.embedding["label"] == "ftc/state" and sc.plant.scheduling_names == ("p1",)
    hand = scenario_run("fig34")
    run = sc.simulate()
    for col in hand.table.dtype.names:
        np.testing.assert_array_equal(run.table[col], hand.table[col])
    assert sc.design_figure().rate == load_scenario("fig34").design_figure().rate


def test_duffing_derived_allows_the_hand_written_decay_rate():
    sc = _derived_scenario("duffing", "duffing_derived")
    hand = load_scenario("duffing")
    assert sc.design_figure().rate == hand.design_figure().rate
    labels = [r["label"] for r in sc.embedding["candidates"]]
    assert labels == ["ftc/state", "ftc/factor"]
    x = sc.simulate().states()
    assert np.linalg.norm(x[-1]) <= 0.05 * np.linalg.norm(x[0])


def test_a_derived_scenario_round_trips_and_embeds_its_chosen_form():
    sc = load_scenario("pendulum")
    d = sc.to_dict()
    assert d["plant_model"] == "pendulum" and d["tp"]["grid"] == 21
    assert Scenario.from_dict(d) == sc
    e = sc.to_dict(embed_plant=True)
    assert e["tp"]["grid"] == [21] and e["plant_model"]["lpv"] == \
        sc.plant.source.definition["lpv"]
    worker = Scenario.from_dict(e)  # a study's worker: an ordinary plant file, nothing derived
    assert worker.embedding is None and worker.plant.digest == sc.plant.digest
    other = sc.with_overrides({"pdc.alpha": 0.5, "tp.grid": 11})
    assert other.plant.source.region == sc.plant.source.region
    assert other.embedding["candidates"][0]["grid"] == [11]
    with pytest.raises(ScenarioError, match=r"\[tp\] grid = \[21, 21\] is not allowed: plant "
                                            r"pendulum derives its LPV form \(\[region\], no "
                                            r"\[lpv\]\), whose number of scheduling variables "
                                            r"comes with the form chosen, so grid must be one "
                                            r"integer >= 2"):
        Scenario.from_dict({**d, "tp": {**d["tp"], "grid": [21, 21]}})


def test_the_design_json_records_the_choice(tmp_path):
    from tpsmc.export.common import write_design_json
    sc = load_scenario("pendulum")
    design = sc.design()
    path = write_design_json(tmp_path, sc, design, runtime="test", guids={})
    doc = json.loads(path.read_text())
    emb = doc["design"]["embedding"]
    assert emb["label"] == sc.embedding["label"] and emb["rule"].startswith("largest feasible")
    assert [r["label"] for r in emb["candidates"]] == ["ftc/state", "ftc/factor"]
    assert all(r["rate"] > 1.0 for r in emb["candidates"])
    assert emb["figure"]["rate"] == sc.design_figure(design).rate


def test_a_region_where_c_b_changes_sign_is_refused(tmp_path):
    d = _region_plant(**{"equations.x2": "-x1 - k3*x1**3 - c*x2 + cos(x1)*u + w"})
    (tmp_path / "p.toml").write_text(plant_file_text(parse_plant(d, "p").definition))
    sc = load_scenario("duffing").to_dict()
    sc.update(plant_model=str(tmp_path / "p.toml"))
    sc["tp"]["grid"] = 21
    with pytest.raises(ScenarioError, match=r"plant_model: plant duffing_derived: no derived form "
                                            r"is admissible: ftc/state: left out: C = \[1.0, 1.0\] is "
                                                r"not allowed: C B\(p\) ranges "
                                            r"over \[-0.41.*Assumption 2 needs C B\(p\) != 0"):
        Scenario.from_dict(sc)


@pytest.mark.parametrize("plant, C, x0, pdc, share", [
    ("vanderpol.toml", [1.0, 1.0], [1.5, 0.0], {"alpha": 0.5, "gamma": 10.0, "phi": 1.6}, 0.02),
    ("softspring.toml", [1.0, 1.0, 0.0], [1.0, 0.0, 0.5],
     {"alpha": 0.5, "gamma": 10.0, "phi": 1.2}, 0.02),
])
def test_plants_of_my_own_are_derived_and_regulate(plant, C, x0, pdc, share):
    d = load_scenario("duffing").to_dict()
    d.update(name=plant[:-5], plant_model=str(PLANTS / plant), description="", title="")
    d["plant"] = {"x0": x0, "w_amplitude": 0.05, "w_hold": 0.01, "w_seed": 1}
    d["controller"]["C"] = C
    d["tp"] = {"grid": 21, "hull": "cno"}
    d["pdc"] = pdc
    sc = Scenario.from_dict(d)
    assert sc.embedding is not None and sc.design_figure().rate >= pdc["alpha"]
    x = sc.simulate().states()
    assert np.linalg.norm(x[-1]) <= share * np.linalg.norm(x[0])


@pytest.mark.slow
def test_tora_derived_allows_at_least_the_hand_written_rate_and_regulates():
    sc = _derived_scenario("tora", "tora_derived")
    hand = load_scenario("tora").design_figure().rate
    assert sc.design_figure().rate >= 0.8 * hand
    recs = {r["label"]: r for r in sc.embedding["candidates"]}
    assert recs["terms(x2: x1, x4; x4: x1, x4)/state"]["rate"] == hand
    x = sc.simulate().states()
    # the disturbance on the cart leaves |x| near 0.02 at 20 s (the hand-written form 0.018)
    assert np.linalg.norm(x[-1]) <= 0.15 * np.linalg.norm(x[0])


# -- the command line and the figures --------------------------------------------------

def test_tpsmc_embed_writes_an_ordinary_plant_file(tmp_path, capsys):
    from tpsmc.cli import main
    src = tmp_path / "duffing.toml"
    d = _data("duffing")
    d["region"] = {"x1": [-2.0, 2.0], "x2": [-5.0, 5.0]}  # and the hand-written form kept
    src.write_text(plant_file_text(parse_plant(d, "d").definition))
    out = tmp_path / "derived.toml"
    assert main(["embed", str(src), "--grid", "41", "--gamma", "10", "--phi", "1.6",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "ftc/state: 1 scheduling variable(s) x1; 2 vertices, decay rate 1.283  <- chosen" in text
    assert "the hand-written [lpv] of the file: 2 vertices, decay rate 1.283" in text
    derived = load_plant_file(out)
    assert not derived.derived and [ex.to_text(s.expr) for s in derived.scheduling] == ["x1"]
    assert out.read_text().startswith("# Derived by tpsmc embed from ")
    # printed, not written, without --out
    assert main(["embed", str(src), "--grid", "41"]) == 0
    assert parse_plant_text(capsys.readouterr().out, "x").definition["lpv"] == \
        derived.definition["lpv"]


@pytest.mark.parametrize("argv, match", [
    (["embed", str(BUNDLED / "duffing.toml")], r"no \[region\]: the LPV form is derived for a "
                                               r"region of the states"),
    (["embed"], r"give a plant file \(tpsmc embed PLANT.toml\) or --scenario FILE.toml"),
    (["embed", str(BUNDLED / "pendulum.toml"), "--gamma", "2"], r"--gamma and --phi go together"),
    (["embed", "--scenario", "fig34"], r"scenario fig34: its plant paper27 has a hand-written"),
    (["embed", "--scenario", "pendulum", "--grid", "5"], r"--scenario judges with the "
                                                         r"scenario's \[tp\] and \[pdc\]"),
    (["embed", str(BUNDLED / "pendulum.toml"), "--out", str(BUNDLED)], r"is a folder: give the "
                                                                       r"path of the plant file"),
    (["embed", str(BUNDLED / "pendulum.toml"), "--out", "/no/such/folder/p.toml"],
     r"the folder '/no/such/folder' does not exist"),
])
def test_tpsmc_embed_refuses_bad_input(argv, match, capsys):
    from tpsmc.cli import main
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert re_search(match, err), err
    assert len(err.strip().splitlines()) == 1


def re_search(pattern, text):
    import re
    return re.search(pattern, text)


def test_tpsmc_info_shows_the_candidates_and_the_choice(capsys):
    from tpsmc.cli import main
    assert main(["info", "--plant", "pendulum"]) == 0
    out = capsys.readouterr().out
    assert "states (3, FMU x[1]..x[3]): angle [rad], rate [rad/s], current [A]" in out
    assert "    ftc/factor: p1 = sinc(angle) on [0.0470400026866224, 1.0]" in out
    assert main(["info", "pendulum"]) == 0
    out = capsys.readouterr().out
    assert "LPV form derived from [equations] on [region]: ftc/state chosen among 2 candidates" \
        in out
    assert "      ftc/factor (p1 = sinc(angle)): 2 vertices, largest feasible decay rate 1.54" in out


def test_figures_speak_the_plants_language():
    import matplotlib.pyplot as plt

    from tpsmc.plotting import plot_result, scenario_png
    sc = load_scenario("pendulum")
    run = sc.simulate(stop_time=0.2)
    fig = plot_result(run, states=sc.plant.state_names, units=sc.plant.state_units)
    labels = [ln.get_label() for ln in fig.axes[0].get_lines()]
    assert labels == ["angle(t) [rad]", "rate(t) [rad/s]", "current(t) [A]"]
    plt.close(fig)
    d = sc.to_dict()
    d["title"] = ""
    untitled = Scenario.from_dict(d)
    import matplotlib
    seen = []
    orig = matplotlib.figure.Figure.suptitle

    def spy(self, t, **kw):
        seen.append(t)
        return orig(self, t, **kw)
    matplotlib.figure.Figure.suptitle = spy
    try:
        scenario_png(untitled, run)
    finally:
        matplotlib.figure.Figure.suptitle = orig
    assert seen == ["pendulum: pendulum swung by a DC motor (armature voltage u)"]


def test_a_study_takes_a_derived_plant(tmp_path):
    from tpsmc.sweep import Study, run_study
    study = Study.from_dict({
        "study": {"name": "pendulum_db", "scenario": "pendulum", "stop_time": 0.3,
                  "step": 1e-3},
        "parameters": {"plant.db": [0.0, 1.0]},
    }, base_dir=tmp_path)
    res = run_study(study, tmp_path / "out", workers=0, progress=False, plots=False)
    rows = sorted(res.rows, key=lambda r: r["index"])
    assert [r["status"] for r in rows] == ["ok", "ok"]
    from tpsmc.runtime.metrics import run_metrics
    sc = load_scenario("pendulum")
    for r in rows:
        lib = sc.with_overrides({"plant.db": r["plant.db"], "stop_time": 0.3}).simulate()
        assert r["ise_x"] == pytest.approx(run_metrics(lib.table)["ise_x"], rel=1e-9)


def test_region_only_drops_a_hand_written_form():
    d = _data("duffing")
    d["region"] = {"x1": [-2.0, 2.0], "x2": [-5.0, 5.0]}
    pf = parse_plant(d, "d")
    assert not pf.derived and region_only(pf).derived
    with pytest.raises(PlantFileError, match="no \\[region\\]"):
        region_only(get_plant("duffing").source)
    assert math.isfinite(pf.region[0][0]) and copy.deepcopy(pf.definition)["region"]


def test_the_fmus_carry_a_derived_nonlinear_scheduling(tmp_path):
    """The factor form of the derived Duffing plant (p1 = x1**2, written by the derivation)
    in the controller FMUs of every kind: their closed loops equal the library's."""
    from fmpy.validation import validate_fmu

    from tpsmc.cosim.closed_loop import closed_loop
    from tpsmc.export import build_fmus
    from tpsmc.export.model_description import read_fmu
    from tpsmc.export.native import native_available
    cands = derive_candidates(get_plant("duffing_derived").source).candidates
    factor = next(c for c in cands if c.label == "ftc/factor").plant_file
    path = tmp_path / "duffing_factor.toml"
    path.write_text(plant_file_text(factor.definition))
    d = load_scenario("duffing").to_dict()
    d.update(plant_model=str(path), name="duffing_factor", stop_time=1.0)
    sc = Scenario.from_dict(d)
    assert sc.embedding is None and sc.plant.scheduling(np.array([1.5, 0.0])) == (2.25,)
    design = sc.design()
    lib = sc.simulate(design=design)
    kinds = [("pythonfmu", 2)] + ([("native", 2), ("native", 3)] if native_available() else [])
    for kind, version in kinds:
        build = build_fmus(sc, tmp_path / f"{kind}{version}", kind=kind, design=design,
                           fmi_version=version)
        assert validate_fmu(str(build.controller_fmu)) == []
        if kind == "native":
            src = read_fmu(build.controller_fmu)["sources/model_data.c"].decode()
            assert "p[0] = (x_x1 * x_x1);" in src
        with closed_loop(build, sc, design=design) as cl:
            run = cl.run()
        got = np.array(run.table.tolist())
        np.testing.assert_allclose(got, np.array(lib.table.tolist()), rtol=0, atol=1e-9,
                                   err_msg=f"{kind} FMI {version}")


def test_the_choice_with_the_best_hull_records_each_hull():
    from tpsmc.design.embedding import best_embedding
    from tpsmc.design.hull_choice import best_hull
    cands = derive_candidates(get_plant("duffing_derived").source).candidates
    sel = best_embedding(cands, 11, hull="best", gamma=10.0, phi=1.6)
    for rec, c in zip(sel.to_dict()["candidates"], cands):
        alone = best_hull(c.lpv, c.domain, [11], dep=c.dep, gamma=10.0, phi=1.6)
        assert (rec["hull"], rec["rate"]) == (alone.hull, alone.figure.rate)


def test_a_choice_is_made_once_and_then_read_from_the_cache(monkeypatch):
    import plant_models.embedding as pe
    from tpsmc.design import embedding as de
    plant = get_plant("duffing_derived")
    first, sel = de.derived_plant(plant, 15, gamma=10.0, phi=1.6)
    de._CHOSEN.clear()  # a new process: only the per-user cache remains

    def no_derivation(*a, **k):
        raise AssertionError("derived again")
    monkeypatch.setattr(pe, "derive_candidates", no_derivation)
    again, sel2 = de.derived_plant(plant, 15, gamma=10.0, phi=1.6)
    assert again.digest == first.digest and sel2 == sel
    assert again.source.symbolic == "proved equal (sympy)"  # parsed and checked again
    with pytest.raises(AssertionError, match="derived again"):  # other settings: a new choice
        de.derived_plant(plant, 17, gamma=10.0, phi=1.6)


def test_every_engine_takes_a_derived_plant(tmp_path, capsys):
    """``tpsmc simulate`` of the pendulum (derived form) through the library, the master,
    the container and the SSP engine: the FMU engines agree with the library (the SSP
    master, a Jacobi loop, to its own order), and the PNG is written."""
    import csv

    from tpsmc.cli import main
    rows = {}
    for engine in ("library", "master", "container", "ssp"):
        out = tmp_path / engine
        assert main(["simulate", "--scenario", "pendulum", "--engine", engine, "--stop-time",
                     "0.2", "--out", str(out)] + (["--no-plot"] if engine != "master" else [])) == 0
        with open(out / "pendulum.csv") as f:
            rows[engine] = np.array([[float(v) for v in r] for r in list(csv.reader(f))[1:]])
    capsys.readouterr()
    assert (tmp_path / "master" / "pendulum.png").read_bytes()[:4] == b"\x89PNG"
    for engine in ("master", "container"):
        np.testing.assert_allclose(rows[engine], rows["library"], rtol=0, atol=1e-12)
    assert rows["ssp"].shape[1] == rows["library"].shape[1]
    assert np.abs(rows["ssp"][-1, 1] - rows["library"][-1, 1]) < 5e-2  # Jacobi, u(0) = 0


def test_the_core_samples_a_callable_plant_on_the_tp_grid():
    """``ftc_form`` of callables (a plant FMU's derivatives, say) sampled on the TP grid by
    the design's own sampler; its TP model is the one of the plant file's derived form."""
    from tpsmc.design.tp import sample_lpv, tp_transform
    plant = get_plant("pendulum")
    nominal = plant.default_params().nominal()

    def f(X, u):
        return np.array([plant.rhs(0.0, x, u, 0.0, nominal) for x in X])

    form = ftc_form(lambda X: f(X, 0.0), lambda X: f(X, 1.0) - f(X, 0.0), plant.region)
    assert form.scheduled == (0,) and form.domain == ((-3.0, 3.0),)
    S = sample_lpv(form.lpv, form.domain, [21], form.dep)
    derived = derive_candidates(plant.source).candidates[0].plant_file
    np.testing.assert_allclose(S, sample_lpv(derived.lpv, form.domain, [21], derived.lpv_dep()),
                               rtol=0, atol=1e-9)
    a = tp_transform(form.lpv, form.domain, 21, dep=form.dep)
    b = tp_transform(derived.lpv, form.domain, 21, dep=derived.lpv_dep())
    np.testing.assert_allclose(a.core, b.core, atol=1e-8)


def test_a_failing_sympy_leaves_the_ftc_form_by_quadrature(monkeypatch):
    sp = pytest.importorskip("sympy")

    def broken(*a, **k):
        raise RuntimeError("no")
    monkeypatch.setattr(sp, "expand", broken)
    monkeypatch.setattr(sp, "diff", broken)
    derivation = derive_candidates(get_plant("pendulum").source)
    assert [c.label for c in derivation.candidates] == ["ftc/state"]
    assert "SymPy failed (RuntimeError): only the ftc form" in derivation.notes[-1]
    P = np.linspace(-3, 3, 13)[:, None]
    np.testing.assert_allclose(derivation.candidates[0].lpv(P)[:, 1, 0],
                               -9.81 * np.sinc(P[:, 0] / np.pi), atol=1e-12)


def test_a_derived_plant_needs_its_surface_given():
    """The candidates are judged with C, so a scenario of a derived plant gives C (the
    default B(p_c)^+ needs the form first)."""
    sc = load_scenario("duffing").to_dict()
    sc.update(plant_model="duffing_derived")
    del sc["controller"]["C"]
    with pytest.raises(ScenarioError, match=r"\[controller\]: missing required key\(s\) \['C'\]: "
                                            r"plant 'duffing_derived' derives its LPV form"):
        Scenario.from_dict(sc)
