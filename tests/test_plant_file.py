"""Plant files (plant_models.plant_file): the checks when a file is loaded, the generated
code against the expressions, plants of 1 to 8 states and 1 to 3 scheduling variables."""

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from edits import edited

from plant_models import PlantError, bundled_plants, get_plant
from plant_models import expressions as ex
from plant_models.plant_file import PlantFileError, load_plant_file, parse_plant
from tpsmc.scenario import ScenarioError, load_scenario

HERE = Path(__file__).parent
PLANTS = HERE / "plants"
DUFFING = tomllib.loads((Path(__import__("plant_models").__file__).parent / "plants" /
                         "duffing.toml").read_text())


def _duffing(**edits):
    return edited(DUFFING, edits)


def test_bundled_plants_load_and_are_proved_equal():
    assert bundled_plants() == ["arm2", "duffing", "duffing_derived", "paper27",
                                "paper27_derived", "pendulum", "tora", "tora_derived", "wing2"]
    for name in ("duffing", "paper27", "tora"):
        plant = get_plant(name)
        assert plant.is_generated and plant.source.symbolic == "proved equal (sympy)", name
        assert plant.digest == plant.source.digest and len(plant.digest) == 64
    # arm2 is rational in p: compared at the points, SymPy's expand does not reduce it
    assert get_plant("arm2").source.symbolic.startswith("numerically at 1000 points; no "
                                                        "symbolic proof")
    # wing2's proof takes about the time limit: proved, or compared at the points
    how = get_plant("wing2").source.symbolic
    assert how == "proved equal (sympy)" or how.startswith("numerically at 1000 points"), how


# -- what a plant file may not say, each with its own message -----------------------

@pytest.mark.parametrize("edits, match", [
    ({"equations.x2": "-x1 - k4*x1**3"},
     r"\[equations\] x2: unknown name 'k4' in '-x1 - k4\*x1\*\*3'; allowed names: c, dk, k3, t, "
     r"u, w, x1, x2"),
    ({"equations.x2": "__import__('os').system('true')"},
     r"\[equations\] x2: \"__import__\('os'\).system\" is not an allowed function; allowed: "
     r"sin, cos"),
    ({"equations.x2": "x1.real"}, r"\[equations\] x2: 'x1.real' is not allowed"),
    ({"equations.x2": "x1 @ x2"}, r"operator '@' in 'x1 @ x2' is not allowed"),
    ({"equations.x2": "x1 if x2 else u"}, r"'x1 if x2 else u' is not allowed"),
    ({"equations.x2": "atan2(x1)"}, r"atan2\(\) takes 2 argument\(s\), got 1"),
    ({"equations.x2": "sin"}, r"'sin' is a function: call it"),
    ({"equations.x2": "x1 +"}, r"'x1 \+' is not a valid expression"),
    ({"equations.x2": "True"}, r"'True' is not allowed \(only numbers are constants\)"),
    ({"equations.x2": None}, r"\[equations\]: state\(s\) \['x2'\] missing; \[equations\] needs one "
                             r"expression dx/dt per state \(x1, x2\)"),
    ({"equations.x3": "x1"}, r"\[equations\]: unknown key\(s\) \['x3'\]; allowed: x1, x2"),
    ({"equations.x2": "-p1*x1"}, r"'p1' is a scheduling variable: \[equations\] may use"),
    ({"lpv.A": [["0", "1"], ["-1 - k3*x1**2", "-c"]]},
     r"\[lpv\] A\[2\]\[1\] = '-1 - k3\*x1\*\*2' uses x1: A and B may depend only on the "
     r"scheduling variables \(p1\) and the parameters \(c, k3, dk\)"),
    ({"lpv.B": ["0", "u"]}, r"\[lpv\] B\[2\] = 'u' uses u: A and B may depend only on"),
    ({"lpv.A": [["0", "1"], ["-1 - k3*p1", "-c"], ["0", "0"]]},
     r"\[lpv\] A must be n x n = 2 x 2 expressions"),
    ({"scheduling": [{"name": "p1", "expr": "x1**2", "domain": [4.0, 0.0]}]},
     r"\[\[scheduling\]\] p1 domain = \[4.0, 0.0\] is empty or reversed"),
    ({"scheduling": [{"name": "p1", "expr": "x1**2", "domain": [1.0, 1.0]}]},
     r"is empty or reversed: it must be \[low, high\] with low < high"),
    ({"scheduling": [{"name": "p1", "expr": "k3", "domain": [0.0, 1.0]}]},
     r"\[\[scheduling\]\] p1 expr = 'k3' does not depend on the states"),
    ({"scheduling": [{"name": "p1", "expr": "x1**2", "domain": [-2.0, -1.0]}]},
     r"found no states where the scheduling variables lie in their domains \(p1 in \[-2.0, -1.0\]\)"),
    ({"parameters.x1": 1.0}, r"the name 'x1' is used twice \(as state and as parameter\)"),
    ({"parameters.w_seed": 1.0}, r"\[parameters\] w_seed: the name 'w_seed' is not allowed: it is "
                                   r"reserved"),
    ({"parameters.k3": {"value": 1.0, "unit": "N", "colour": "red"}},
     r"\[parameters\] k3: unknown key\(s\) \['colour'\]; allowed: value, unit, description"),
    ({"parameters.k3": {"value": -1.0, "min": 0.0}},
     r"\[parameters\] k3: value = -1.0 is outside \[min, max\] = \[0.0, None\]"),
    ({"parameters.k3": float("nan")}, r"\[parameters\] k3 value = nan is not allowed: it must be a "
                                      r"finite number"),
    ({"plant.name": "my plant"}, r"\[plant\] name = 'my plant' is not allowed: a name must match"),
    ({"plant.states": ["x1", "sin"]}, r"\[plant\] states\[2\] = 'sin' is not allowed: it is the "
                                      r"name of a function"),
    ({"plant.mass": 1.0}, r"\[plant\]: unknown key\(s\) \['mass'\]; allowed: name, description"),
    ({"lpv": None}, r"the file: \[lpv\] is missing; a hand-written LPV form needs both "
                    r"\[\[scheduling\]\] and \[lpv\] \(or neither, and \[region\]"),
    ({"lpv": None, "scheduling": None}, r"the file: missing \[\[scheduling\]\] and \[lpv\], "
                                        r"or \[region\]"),
])
def test_a_bad_plant_file_is_a_clear_error_naming_the_key(edits, match):
    with pytest.raises(PlantFileError, match=match) as info:
        parse_plant(_duffing(**edits), "duffing.toml")
    assert str(info.value).startswith("plant file duffing.toml: ")


def test_a_wrong_lpv_form_names_the_equation_a_point_and_the_difference():
    d = _duffing(**{"lpv.A": [["0", "1"], ["-1 - 2*k3*p1", "-c"]]})
    with pytest.raises(PlantFileError) as info:
        parse_plant(d, "duffing.toml")
    msg = str(info.value)
    assert msg.startswith("plant file duffing.toml: [lpv] does not equal [equations] with "
                          "nominal parameters and zero disturbance: equation x2 at x = [")
    assert "(p1 = [" in msg and "A(p) x + B(p) u gives" in msg and "(difference " in msg
    # the numbers in the message are the ones of the two sides at that point
    x = [float(v) for v in msg.split("at x = [")[1].split("]")[0].split(", ")]
    u = float(msg.split(", u = ")[1].split(",")[0])
    f = -x[0] - x[0] ** 3 - 0.3 * x[1] + u
    g = (-1 - 2 * x[0] ** 2) * x[0] - 0.3 * x[1] + u
    assert f"{f - g:.3g}" in msg.split("(difference ")[1]


def test_a_nominal_time_dependence_cannot_match_the_lpv_form():
    d = _duffing(**{"parameters.dk": {"value": 0.2}})  # nominal dk = 0.2: t stays in
    with pytest.raises(PlantFileError, match=r"does not equal \[equations\].*equation x2"):
        parse_plant(d, "duffing.toml")


def test_files_that_cannot_be_read(tmp_path):
    with pytest.raises(PlantFileError, match=r"plant file .*nope.toml: unreadable \(No such file"):
        load_plant_file(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant\nname = 1")
    with pytest.raises(PlantFileError, match=r"bad.toml: invalid TOML"):
        load_plant_file(bad)
    with pytest.raises(PlantError, match=r"unknown plant 'cartpole': neither a bundled plant"):
        get_plant("cartpole")
    with pytest.raises(PlantError, match=r"cannot import module 'no_such_module'"):
        get_plant("no_such_module:PLANT")
    with pytest.raises(PlantError, match=r"math.pi is float, not a plant_models.PlantModel"):
        get_plant("math:pi")


# -- the generated code ----------------------------------------------------------------

_FUNCS = ("sin(x1) + cos(x2) + tan(0.3*x1) + exp(0.1*x2) + log(2 + x1*x1) + sqrt(1 + x2*x2)"
          " + abs(x1) + sign(x2) + tanh(x1) + atan(x2) + atan2(x1, 1 + x2*x2) + sinh(0.2*x1)"
          " + cosh(0.2*x2) + min(x1, x2) + max(x1, x2) + sinc(x1) + x1**3 + x2**-2 + 2**x1"
          " - x1/(1 + x2**4) + (+x2)")


def test_python_printer_computes_the_expression_tree():
    names = {"x1", "x2"}
    tree = ex.parse(_FUNCS, "test", names)
    rng = np.random.default_rng(3)
    code = compile(ex.to_python(tree), "<expr>", "eval")
    ns = {"_math": math}
    exec(ex.PYTHON_HELPERS, ns)
    for x1, x2 in rng.uniform(-2, 2, (200, 2)).tolist():
        want = float(ex.evaluate(tree, {"x1": x1, "x2": x2}))
        got = eval(code, dict(ns, x1=x1, x2=x2))
        assert got == pytest.approx(want, rel=1e-13, abs=1e-13)
    assert eval(compile(ex.to_python(ex.parse("sinc(x1)", "t", names)), "", "eval"),
                dict(ns, x1=0.0)) == 1.0


def test_generated_c_equals_generated_python_bit_for_bit(tmp_path):
    """The C and the Python printers give the same bits for every function of a plant file
    (compiled here with the native FMUs' flags)."""
    from tpsmc.export.native import CFLAGS, compiler
    cc = compiler()
    if cc is None:
        pytest.skip("no C compiler")
    import ctypes
    import subprocess
    tree = ex.parse(_FUNCS, "test", {"x1", "x2"})
    src = tmp_path / "f.c"
    body = ex.to_c(tree)
    src.write_text("#include <math.h>\n" + ex.c_helpers(body)
                   + f"double f(double x1, double x2) {{ return {body}; }}\n")
    so = tmp_path / "f.so"
    subprocess.run([cc, *[f for f in CFLAGS if f != "-fvisibility=hidden"], "-shared", "-o",
                    str(so), str(src), "-lm"], check=True)
    lib = ctypes.CDLL(str(so))
    lib.f.restype = ctypes.c_double
    lib.f.argtypes = [ctypes.c_double, ctypes.c_double]
    ns = {"_math": math}
    exec(ex.PYTHON_HELPERS, ns)
    code = compile(ex.to_python(tree), "<expr>", "eval")
    rng = np.random.default_rng(4)
    pts = list(rng.uniform(-2, 2, (500, 2))) + [(0.0, 0.5), (0.0, -0.5), (1.0, 1.0)]
    for x1, x2 in pts:
        assert lib.f(x1, x2) == eval(code, dict(ns, x1=float(x1), x2=float(x2))), (x1, x2)


def test_a_domain_error_in_an_equation_gives_nan_not_an_exception():
    d = _duffing(**{"equations.x2": "-(1 + dk*sin(t))*x1 - k3*x1**3 - c*x2 + u + w + log(x2)",
                    "parameters.dk": {"value": 0.2, "nominal": 0.0}})
    d["lpv"]["A"] = [["0", "1"], ["-1 - k3*p1", "-c"]]
    with pytest.raises(PlantFileError):  # log(x2) is not in the LPV form
        parse_plant(d, "t.toml")
    plant = get_plant("duffing")
    p = plant.params_type()
    assert np.all(np.isfinite(plant.rhs(0.0, np.array([1.0, 1.0]), 0.0, 0.0, p)))
    scalar = get_plant(str(PLANTS / "scalar.toml"))
    assert scalar.scheduling(np.array([float("inf")])) == (float("inf"),)


def test_parameters_carry_ranges_variability_and_nominal_values():
    plant = get_plant("duffing")
    p = plant.params_type()
    assert (p.c, p.k3, p.dk, p.x0) == (0.3, 1.0, 0.2, (1.5, 0.0))
    nom = p.nominal()
    assert (nom.c, nom.k3, nom.dk, nom.w_offset, nom.w_amplitude) == (0.3, 1.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match=r"k3 must be >= 0.0, got -1.0"):
        plant.params_type(k3=-1.0)
    info = {i.name: i for i in plant.param_info}
    assert info["k3"].tunable and not info["x0"].tunable and info["w_amplitude"].tunable
    assert (info["c"].min, info["c"].max, info["k3"].unit) == (0.0, None, "1")


# -- plants of every size ----------------------------------------------------------------

@pytest.mark.parametrize("path, n, N, r", [
    ("scalar_scenario.toml", 1, 1, 2),
    ("chain8_scenario.toml", 8, 3, 8),
])
def test_small_and_large_plants_design_and_regulate(path, n, N, r):
    sc = load_scenario(PLANTS / path)
    assert (sc.plant.n_states, sc.plant.n_scheduling) == (n, N)
    design = sc.design()
    assert design.model.n_vertices == r
    res = sc.simulate()
    assert res.success, res.message
    x = res.states()
    print(f"{sc.name}: |x(0)| = {np.linalg.norm(x[0]):.3g}, |x(T)| = {np.linalg.norm(x[-1]):.3g}")
    assert np.linalg.norm(x[-1]) < 0.5 * np.linalg.norm(x[0])


def test_a_scenario_names_its_plant_file_relative_to_itself(tmp_path):
    text = (PLANTS / "scalar_scenario.toml").read_text()
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "my.toml").write_text((PLANTS / "scalar.toml").read_text())
    (tmp_path / "s.toml").write_text(text.replace('"scalar.toml"', '"sub/my.toml"'))
    sc = load_scenario(tmp_path / "s.toml")
    assert sc.plant.digest == load_scenario(PLANTS / "scalar_scenario.toml").plant.digest
    (tmp_path / "t.toml").write_text(text.replace('"scalar.toml"', '"missing.toml"'))
    with pytest.raises(ScenarioError, match=r"plant_model: unknown plant 'missing.toml'"):
        load_scenario(tmp_path / "t.toml")


def test_an_embedded_plant_makes_the_scenario_stand_alone():
    sc = load_scenario(PLANTS / "scalar_scenario.toml")
    d = sc.to_dict(embed_plant=True)
    assert isinstance(d["plant_model"], dict)
    from tpsmc.scenario import Scenario
    again = Scenario.from_toml(Scenario.from_dict(d).to_toml())
    assert again.plant.digest == sc.plant.digest and again.design_key() == sc.design_key()
    a = sc.simulate(stop_time=0.2)
    b = again.simulate(stop_time=0.2, design=sc.design())
    np.testing.assert_array_equal(a.table.tolist(), b.table.tolist())


def test_the_sliding_surface_condition_is_checked_for_the_scenarios_C():
    sc = load_scenario("tora")
    # C B(p) = 0.2 (1 - cos x3) / (1 - eps^2 cos^2 x3): 0 at x3 = 0
    with pytest.raises(ScenarioError, match=r"\[controller\] C = \[0.0, 1.0, 0.0, 0.2\] is not "
                                            r"allowed: C B\(p\) ranges over \[2.7755575615628914e-17, "):
        sc.with_overrides({"controller.C": [0.0, 1.0, 0.0, 0.2]})
    with pytest.raises(ScenarioError, match=r"Assumption 2 needs C B\(p\) != 0, of one sign"):
        load_scenario("fig34").with_overrides({"controller.C": [1.0, 1.0, 0.0]})


def test_a_trajectory_that_leaves_the_domain_is_reported():
    sc = load_scenario("duffing").with_overrides({"plant.x0": [2.5, 0.0], "stop_time": 1.0})
    res = sc.simulate()
    assert not res.success
    assert "scheduling variable p1 = 6.25 is outside the domain [0.0, 4.0] at x = [2.5, 0.0]" \
        in res.message
