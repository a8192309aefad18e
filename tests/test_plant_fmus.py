"""Plant FMUs that tpsmc did not build: the scenario's [plant_fmu], the mapping checked
against the FMU, the probes, the agreement with the plant file, and the closed loops.

The plant FMUs come from other tools, built during the session (tests/conftest.py):
CasADi's FMI 3.0 Model Exchange units (a 2-state pendulum with sin and a cubic term, a
3-state arm with sin, sqrt and a cubic term: tests/casadi_plants.py) and a PythonFMU
Co-Simulation unit written as a user writes one (tests/fmus/UserCart.py).  Each has a
plant file in tests/plants/ written independently of it; the references are those
files (their right-hand sides, the library simulation of the closed loop) and
analytic derivatives.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tpsmc.cosim import CoSimulation
from tpsmc.cosim.closed_loop import closed_loop
from tpsmc.cosim.plant_fmu import (AGREEMENT_RTOL, ModelExchangeProbe, PlantFmuError,
                                   affine_form, check_agreement, open_plant_fmu, open_probe,
                                   region_points)
from tpsmc.export import build_fmus
from tpsmc.scenario import ScenarioError, load_scenario

PLANTS = Path(__file__).parent / "plants"

#: The three plants: plant file, FMU fixture key, states, input, x(0), C, region.
CASES = {
    "pendulum": dict(fmu="pendulum", states=["pend.angle", "pend.rate"], input="motor.torque",
                     x0=[0.3, 0.0], C=[1.0, 1.0],
                     region={"pend.angle": [-0.8, 0.8], "pend.rate": [-2.0, 2.0]}),
    "arm": dict(fmu="arm", states=["arm.angle", "arm.rate", "motor.torque"],
                input="drive.voltage", x0=[0.4, 0.0, 0.0], C=[1.0, 1.0, 0.2],
                region={"arm.angle": [-0.7, 0.7], "arm.rate": [-2.0, 2.0],
                        "motor.torque": [-1.0, 1.0]}),
    "cart": dict(fmu="cart", states=["cart.position", "cart.velocity"], input="drive.force",
                 x0=[0.5, 0.0], C=[1.0, 1.0],
                 region={"cart.position": [-1.0, 1.0], "cart.velocity": [-2.0, 2.0]}),
}


@pytest.fixture(scope="module")
def plant_fmu(casadi_fmus, user_cart_fmu):
    """``plant_fmu(name) -> path`` of the three plant FMUs."""
    paths = dict(casadi_fmus, cart=user_cart_fmu)
    return paths.__getitem__


@pytest.fixture(scope="module")
def cart_fmu(user_cart_fmu):
    return user_cart_fmu


def _toml(v) -> str:
    return json.dumps(v)


def write_scenario(folder: Path, name: str, fmu: Path, *, stop_time=5.0, start=None,
                   plant_extra="", fmu_extra="", **changes) -> Path:
    """A scenario file in ``folder`` with the plant FMU copied beside it (a path relative
    to the scenario file)."""
    case = {**CASES[name], **changes}
    folder.mkdir(parents=True, exist_ok=True)
    local = folder / Path(fmu).name
    if not local.exists():
        shutil.copy(fmu, local)
    region = ", ".join(f"{_toml(k)} = {_toml(v)}" for k, v in case["region"].items())
    start_lines = "".join(f"{_toml(k)} = {_toml(v)}\n" for k, v in (start or {}).items())
    text = f"""
name = "{name}_fmu"
plant_model = {_toml(str(PLANTS / f"{name}.toml"))}
stop_time = {stop_time}
step = 1e-3
[plant]
x0 = {_toml(case["x0"])}
w_offset = 0.0
w_amplitude = 0.0
{plant_extra}
[plant_fmu]
path = {_toml(local.name)}
states = {_toml(case["states"])}
input = {_toml(case["input"])}
region = {{ {region} }}
{fmu_extra}
[plant_fmu.start]
{start_lines}
[controller]
C = {_toml(case["C"])}
k0 = 0.05
kbar = 1.0
psi = 0.01
[tp]
grid = 11
[pdc]
alpha = 1.0
"""
    path = folder / f"{name}_fmu.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def scenario_of(plant_fmu, tmp_path_factory):
    """``scenario_of(name) -> Scenario`` of each plant with its FMU (one folder each)."""
    cache = {}

    def get(name):
        if name not in cache:
            folder = tmp_path_factory.mktemp(f"scenario_{name}")
            cache[name] = load_scenario(write_scenario(folder, name, plant_fmu(name)))
        return cache[name]

    return get


@pytest.fixture(scope="module")
def controller_of(scenario_of, tmp_path_factory):
    """``controller_of(name) -> BuildResult``: the controller FMU built for each plant FMU."""
    cache = {}

    def get(name):
        if name not in cache:
            sc = scenario_of(name)
            cache[name] = build_fmus(sc, tmp_path_factory.mktemp(f"ctrl_{name}"),
                                     design=sc.design())
        return cache[name]

    return get


# ---------------------------------------------------------------------------
# the [plant_fmu] table of a scenario


def test_the_table_is_read_relative_to_the_scenario_file(plant_fmu, tmp_path):
    sc = load_scenario(write_scenario(tmp_path / "a", "pendulum", plant_fmu("pendulum")))
    spec = sc.plant_fmu
    assert Path(spec.path) == (tmp_path / "a" / "Pendulum.fmu").resolve()
    assert spec.states == ("pend.angle", "pend.rate") and spec.input == "motor.torque"
    assert spec.interface == "auto" and spec.solver == "rk4"
    assert spec.region["pend.rate"] == (-2.0, 2.0)
    again = type(sc).from_dict(sc.to_dict())
    assert again == sc and again.plant_fmu == spec
    assert type(sc).from_toml(sc.to_toml()) == sc


def test_a_state_start_value_is_x0_given_once(plant_fmu, tmp_path):
    path = write_scenario(tmp_path, "pendulum", plant_fmu("pendulum"),
                          start={"pend.angle": 0.25, "pend.k3": 0.5})
    text = path.read_text().replace("x0 = [0.3, 0.0]\n", "")
    path.write_text(text)
    sc = load_scenario(path)
    assert sc.plant_params.x0 == (0.25, 0.0)
    assert sc.plant_fmu.start == {"pend.k3": 0.5}
    moved = sc.with_overrides({"plant_fmu.start.pend.rate": 0.1,
                               "plant_fmu.start.pend.k3": 0.7})
    assert moved.plant_params.x0 == (0.25, 0.1) and moved.plant_fmu.start["pend.k3"] == 0.7
    twice = path.read_text().replace("[plant]\n", "[plant]\nx0 = [0.3, 0.0]\n")
    path.write_text(twice)
    with pytest.raises(ScenarioError, match=r"start 'pend.angle' = 0.25 and \[plant\] x0\[1\] "
                                            r"= 0.3 both give x1\(0\); give it once"):
        load_scenario(path)


@pytest.mark.parametrize("edit, message", [
    (('path = "Pendulum.fmu"', 'path = "Missing.fmu"'),
     r"\[plant_fmu\] path = 'Missing.fmu': no such file .*relative to the scenario file"),
    (('states = ["pend.angle", "pend.rate"]', 'states = ["pend.angle"]'),
     r"states must list the 2 FMU variables of x\[1..2\] \(plant 'pendulum' has 2 states\)"),
    (('states = ["pend.angle", "pend.rate"]', 'states = ["pend.angle", "pend.angle"]'),
     r"states name \['pend.angle'\] more than once"),
    (('"pend.rate" = [-2.0, 2.0]', '"pend.speed" = [-2.0, 2.0]'),
     r"region: 'pend.speed' is not one of the states"),
    (('"pend.rate" = [-2.0, 2.0]', '"pend.rate" = [2.0, -2.0]'),
     r"region 'pend.rate' must be \[low, high\] with finite low < high"),
    (("[plant_fmu]\n", '[plant_fmu]\ninterface = "model exchange"\n'),
     r"interface = 'model exchange' is not allowed; allowed: auto, me, cs"),
    (("w_amplitude = 0.0", "w_amplitude = 0.1"),
     r"\[plant\] w_amplitude = 0.1 is not allowed with \[plant_fmu\]: the plant FMU has no "
     r"disturbance input"),
    (("[plant_fmu.start]\n", '[plant_fmu.start]\n"motor.torque" = 1.0\n'),
     r"start 'motor.torque': the input receives the controller's u"),
])
def test_the_form_of_the_table_is_checked_at_load(plant_fmu, tmp_path, edit, message):
    path = write_scenario(tmp_path, "pendulum", plant_fmu("pendulum"))
    text = path.read_text()
    assert edit[0] in text
    path.write_text(text.replace(edit[0], edit[1]))
    with pytest.raises(ScenarioError, match=message):
        load_scenario(path)


# ---------------------------------------------------------------------------
# the mapping, checked against the FMU


@pytest.mark.parametrize("name, interface", [("pendulum", "me"), ("arm", "me"), ("cart", "cs")])
def test_the_mapping_fits_each_fmu(scenario_of, name, interface):
    fmu = open_plant_fmu(scenario_of(name))
    assert fmu.interface == interface
    assert fmu.fmi_version == ("2.0" if name == "cart" else "3.0")
    assert fmu.states == tuple(CASES[name]["states"])
    lines = fmu.describe()
    assert f"x[1] <- {CASES[name]['states'][0]}" in lines[1]


@pytest.mark.parametrize("edit, message", [
    (('states = ["pend.angle", "pend.rate"]', 'states = ["pend.angel", "pend.rate"]'),
     r"states\[1\] = 'pend.angel' is no variable of the FMU; close matches: \['pend.angle'"),
    (('states = ["pend.angle", "pend.rate"]', 'states = ["pend.angle", "pend.b"]'),
     r"states\[2\] = 'pend.b' has causality 'parameter'; a state is an output or a local"),
    (('states = ["pend.angle", "pend.rate"]', 'states = ["pend.angle", "der(pend.rate)"]'),
     r"through Model Exchange the states must be the FMU's 2 continuous states "
     r"\['pend.angle', 'pend.rate'\]; \['der\(pend.rate\)'\] is not among them; "
     r"\['pend.rate'\] is not mapped"),
    (('input = "motor.torque"', 'input = "pend.k3"'),
     r"input = 'pend.k3' is a tunable Float64 of causality 'parameter'; it must be a "
     r"continuous Real \(Float64\) input"),
    (("[plant_fmu]\n", '[plant_fmu]\ninterface = "cs"\n'),
     r"interface = 'cs' is not possible: it has no Co-Simulation interface; use interface "
     r"= 'me'"),
    (("[plant_fmu.start]\n", '[plant_fmu.start]\n"pend.k3" = "stiff"\n'),
     r"start 'pend.k3': plant.pend.k3 = 'stiff' must be a finite real number"),
    (("[plant_fmu.start]\n", '[plant_fmu.start]\n"pend.length" = 1.0\n'),
     r"start key = 'pend.length' is no variable of the FMU"),
])
def test_a_mapping_that_does_not_fit_is_refused_naming_the_key(plant_fmu, tmp_path, edit,
                                                              message):
    path = write_scenario(tmp_path, "pendulum", plant_fmu("pendulum"), region={})
    assert edit[0] in path.read_text()
    path.write_text(path.read_text().replace(*edit))
    sc = load_scenario(path)
    with pytest.raises(PlantFmuError, match=r"scenario 'pendulum_fmu' \[plant_fmu\], FMU .*"
                                            + message):
        open_plant_fmu(sc)


def test_a_cs_state_must_take_x0(cart_fmu, tmp_path):
    """Through Co-Simulation x(0) is given as start values: a state that cannot take one
    (initial 'calculated') is refused unless its declared start is x(0) already."""
    import zipfile
    bad = tmp_path / "fmu" / "UserCart.fmu"
    bad.parent.mkdir()
    with zipfile.ZipFile(cart_fmu) as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "modelDescription.xml":
                data = data.replace(b'initial="exact">\n\t\t\t<Real start="0.5"/>',
                                    b'initial="calculated">\n\t\t\t<Real/>')
                assert b'initial="calculated"' in data
            zout.writestr(item, data)
    sc = load_scenario(write_scenario(tmp_path / "s", "cart", bad))
    with pytest.raises(PlantFmuError, match=r"states\[1\] = 'cart.position' cannot take the "
                                            r"scenario's x1\(0\) = 0.5 .*its initial is "
                                            r"'calculated'\); name the FMU parameters that "
                                            r"take it \(\[plant_fmu\] x0\)"):
        open_plant_fmu(sc)


# ---------------------------------------------------------------------------
# the probes: f(t, x, u), the affine form, the Jacobians


def _file_rhs(sc, X, U, T=None):
    T = np.zeros(len(X)) if T is None else T
    return np.array([sc.plant.rhs(float(t), np.array(x, dtype=float), float(u), 0.0,
                                  sc.plant_params) for x, u, t in zip(X, U, T)])


@pytest.mark.parametrize("name", ["pendulum", "arm", "cart"])
def test_the_probe_gives_the_plant_files_right_hand_side(scenario_of, name):
    sc = scenario_of(name)
    fmu = open_plant_fmu(sc)
    X = region_points(fmu, 24)
    U = np.linspace(-1.0, 1.0, len(X))
    with open_probe(fmu) as probe:
        got = probe.f(X, U)
    want = _file_rhs(sc, X, U)
    tol = 1e-12 if fmu.interface == "me" else 1e-7  # short Co-Simulation steps
    np.testing.assert_allclose(got, want, rtol=tol, atol=tol * np.abs(want).max())


def test_the_probe_speaks_in_the_controllers_state_order(scenario_of, plant_fmu, tmp_path):
    """The FMU's states in another order than its own: x[1] is the FMU's second state."""
    sc = scenario_of("pendulum")
    fmu = open_plant_fmu(sc)
    X = region_points(fmu, 6)
    with open_probe(fmu) as probe:
        ref = probe.f(X, 0.3)
    path = write_scenario(tmp_path, "pendulum", plant_fmu("pendulum"),
                          states=["pend.rate", "pend.angle"],
                          region={"pend.rate": [-2.0, 2.0], "pend.angle": [-0.8, 0.8]})
    swapped = open_plant_fmu(load_scenario(path))
    with open_probe(swapped) as probe:
        got = probe.f(X[:, ::-1], 0.3)
    np.testing.assert_array_equal(got, ref[:, ::-1])


@pytest.mark.parametrize("name", ["pendulum", "arm", "cart"])
def test_the_affine_form_separates_f0_and_g(scenario_of, name):
    sc = scenario_of(name)
    fmu = open_plant_fmu(sc)
    X = region_points(fmu, 16)
    with open_probe(fmu) as probe:
        form = affine_form(probe, X)
    f0 = _file_rhs(sc, X, np.zeros(len(X)))
    g = _file_rhs(sc, X, np.ones(len(X))) - f0
    tol = 1e-12 if fmu.interface == "me" else 1e-6
    np.testing.assert_allclose(form.f0, f0, rtol=tol, atol=tol)
    np.testing.assert_allclose(form.g, g, rtol=tol, atol=tol)
    assert form.deviation <= 1e-6


def test_a_right_hand_side_that_is_not_affine_in_u_is_refused(tmp_path):
    """A CasADi pendulum driven by sin(u): the message names the state, the point and
    both values."""
    import casadi_plants
    if casadi_plants.casadi_problem():
        pytest.skip(casadi_plants.casadi_problem())
    import casadi as ca

    def define(dae):
        a = dae.add("pend.angle", {"start": 0.0})
        r = dae.add("pend.rate", {"start": 0.0})
        u = dae.add("motor.torque", "input", {"start": 0.0})
        dae.eq(dae.der(a), r)
        dae.eq(dae.der(r), -8.0 * ca.sin(a) + ca.sin(u))

    fmu = casadi_plants.build("Saturated", define, tmp_path / "fmu")
    sc = load_scenario(write_scenario(tmp_path / "s", "pendulum", fmu))
    with open_probe(open_plant_fmu(sc)) as probe:
        with pytest.raises(PlantFmuError) as err:
            affine_form(probe, np.array([[0.1, 0.2]]))
    import re
    m = re.search(r"d\(pend.rate\)/dt is not affine in the input motor.torque: at x = "
                  r"\(pend.angle = 0.1, pend.rate = 0.2\), t = 0.0 s, it is (\S+) for u = 2.0, "
                  r"but f0\(x\) \+ g\(x\) u = (\S+) \(f0 from u = 0, g from u = \+-1.0\)",
                  str(err.value))
    assert m is not None, str(err.value)
    f0 = -8.0 * math.sin(0.1)
    assert float(m.group(1)) == pytest.approx(f0 + math.sin(2.0), rel=1e-12)
    assert float(m.group(2)) == pytest.approx(f0 + 2.0 * math.sin(1.0), rel=1e-12)


def test_the_jacobians_from_directional_derivatives(scenario_of):
    """CasADi provides directional derivatives: the pendulum's analytic Jacobian."""
    sc = scenario_of("pendulum")
    fmu = open_plant_fmu(sc)
    assert fmu.provides_directional_derivatives
    X = region_points(fmu, 8)
    p = sc.plant_params
    with open_probe(fmu) as probe:
        assert probe.method == "directional derivatives"
        A, B = probe.jacobian(X, 0.5)
        A_fd, B_fd = type(probe).__mro__[1].jacobian(probe, X, 0.5)  # central differences
    for k, (angle, _) in enumerate(X):
        want = [[0.0, 1.0], [-p.g_over_l * math.cos(angle) - 3 * p.k3 * angle ** 2, -p.b]]
        np.testing.assert_allclose(A[k], want, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(B[k], [0.0, p.gain], rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(A_fd[k], want, rtol=1e-8, atol=1e-8)
        np.testing.assert_allclose(B_fd[k], [0.0, p.gain], rtol=1e-8, atol=1e-8)


def test_the_jacobians_by_central_differences_through_cosimulation(scenario_of):
    sc = scenario_of("cart")
    fmu = open_plant_fmu(sc)
    X = region_points(fmu, 4)[2:]  # interior points (|v| is not differentiable at 0)
    p = sc.plant_params
    with open_probe(fmu) as probe:
        assert probe.method == "central differences"
        A, B = probe.jacobian(X, 0.2)
    for k, (x, v) in enumerate(X):
        want = [[0.0, 1.0], [(-p.k - 3 * p.k3 * x ** 2) / p.m, -2 * p.c * abs(v) / p.m]]
        np.testing.assert_allclose(A[k], want, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(B[k], [0.0, 1.0 / p.m], rtol=1e-4, atol=1e-4)


# ---------------------------------------------------------------------------
# the plant file and the FMU: the same plant


@pytest.mark.parametrize("name", ["pendulum", "arm", "cart"])
def test_plant_file_and_fmu_agree(scenario_of, name):
    result = check_agreement(scenario_of(name))
    assert result.deviation <= result.tolerance
    assert result.points == 64


def test_a_disagreement_names_the_state_the_point_and_both_values(plant_fmu, tmp_path):
    sc = load_scenario(write_scenario(tmp_path, "pendulum", plant_fmu("pendulum"),
                                      start={"pend.k3": 0.7}))
    with pytest.raises(PlantFmuError) as err:
        check_agreement(sc)
    text = str(err.value)
    assert "the plant FMU and the plant file" in text and "disagree: d(pend.rate)/dt" in text
    assert "(x2' of the plant file, rate) at x = (pend.angle = " in text
    assert "from the FMU and" in text and "from the plant file" in text
    assert f"tolerance {AGREEMENT_RTOL:g}" in text
    # the two values are the two right-hand sides at the point named
    import re
    m = re.search(r"x = \(pend.angle = (\S+), pend.rate = (\S+)\), u = motor.torque = (\S+), "
                  r"t = (\S+) s: (\S+) from the FMU and (\S+) from the plant file", text)
    x, v, u, t, fmu_value, file_value = (float(g) for g in m.groups())
    p = sc.plant_params
    rhs = -p.g_over_l * math.sin(x) - p.b * v + p.gain * u
    assert float(file_value) == pytest.approx(rhs - p.k3 * x ** 3, rel=1e-12)
    assert float(fmu_value) == pytest.approx(rhs - 0.7 * x ** 3, rel=1e-12)


# ---------------------------------------------------------------------------
# closed loops against the FMUs


@pytest.mark.parametrize("name", ["pendulum", "arm", "cart"])
def test_the_closed_loop_against_the_fmu_is_the_library_loop(scenario_of, controller_of, name):
    """Designed from the plant file, run against the FMU (CasADi: Model Exchange integrated
    by the master; PythonFMU: Co-Simulation): the library simulation of the plant file, to
    1e-6; and it regulates."""
    sc = scenario_of(name)
    build = controller_of(name)
    with closed_loop(build, sc) as loop:
        assert loop.meta["plant_interface"] == open_plant_fmu(sc).interface
        res = loop.run()
    ref = sc.simulate()
    assert res.success and len(res.table) == len(ref.table) == 5001
    for c in ref.columns:
        if c != "w":
            np.testing.assert_allclose(res.table[c], ref.table[c], rtol=0, atol=1e-6, err_msg=c)
    assert np.all(res.table["w"] == 0.0)
    n = sc.plant.n_states
    x = np.array([res.table[f"x{i + 1}"] for i in range(n)])
    assert np.abs(x[:, -1]).max() < 0.02 * np.abs(x[:, 0]).max()


def test_cvode_in_the_master_gives_the_rk4_loop(scenario_of, controller_of, tmp_path, plant_fmu):
    path = write_scenario(tmp_path, "arm", plant_fmu("arm"), stop_time=2.0,
                          fmu_extra='solver = "cvode"\ntolerance = 1e-10')
    sc = load_scenario(path)
    assert sc.plant_fmu.solver == "cvode"
    with closed_loop(controller_of("arm").controller_fmu, sc) as loop:
        res = loop.run()
    ref = sc.simulate()
    for c in ("x1", "x2", "x3", "u", "sigma"):
        np.testing.assert_allclose(res.table[c], ref.table[c], rtol=0, atol=1e-5, err_msg=c)


def test_tpsmcs_own_plant_fmu_as_a_plant_fmu_through_both_interfaces(native_fmus, tmp_path):
    """The native plant FMU named in [plant_fmu] (states x[1], x[2], input u, x(0) by its
    parameters x0[1], x0[2]) through Model Exchange and Co-Simulation: the library loop
    (the disturbance off), bit for bit."""
    built = native_fmus("duffing")
    base = load_scenario("duffing")
    data = base.to_dict()
    data["plant"].update(w_offset=0.0, w_amplitude=0.0)
    data["stop_time"] = 2.0
    ref = None
    for interface in ("me", "cs"):
        data["plant_fmu"] = {"path": str(built.plant_fmu), "states": ["x[1]", "x[2]"],
                             "input": "u", "interface": interface, "x0": ["x0[1]", "x0[2]"],
                             "start": {"w_offset": 0.0, "w_amplitude": 0.0}}
        sc = type(base).from_dict(data)
        with closed_loop(built.controller_fmu, sc) as loop:
            res = loop.run()
        ref = sc.simulate() if ref is None else ref
        for c in ("x1", "x2", "u", "sigma", "k"):
            np.testing.assert_array_equal(res.table[c], ref.table[c], err_msg=f"{interface} {c}")


# ---------------------------------------------------------------------------
# engines, commands, studies


def test_only_the_master_and_ssp_engines_take_plant_fmus(scenario_of):
    from tpsmc.cosim.engines import plant_fmu_problem
    me, cs = scenario_of("pendulum"), scenario_of("cart")
    assert plant_fmu_problem("master", me) is None and plant_fmu_problem("ssp", cs) is None
    assert "FMI 3.0 Model Exchange); the ssp engine runs FMPy's SSP simulator, which runs " \
           "FMI 2.0 Co-Simulation FMUs only" in plant_fmu_problem("ssp", me)
    assert "the library engine would simulate the plant file instead" in \
        plant_fmu_problem("library", me)
    assert "the container engine wires tpsmc's own plant FMU" in \
        plant_fmu_problem("container", cs)


def test_the_ssp_of_a_cosimulation_plant_fmu_runs_in_fmpy(scenario_of, controller_of, tmp_path):
    """FMPy's SSP simulator over the SSP wired by the FMU's names: the master's Jacobi loop
    that starts every connector at 0 (FMPy's loop), to round-off."""
    from tpsmc.cosim.closed_loop import closed_loop_start_values, loop_wiring
    from tpsmc.cosim.ssp import export_closed_loop_ssp, simulate_closed_loop_ssp
    sc = scenario_of("cart").with_overrides({"stop_time": 0.5})
    build = controller_of("cart")
    ssp = export_closed_loop_ssp(build, sc, tmp_path / "cart.ssp")
    got = simulate_closed_loop_ssp(ssp, sc)
    wiring = loop_wiring(sc)
    with CoSimulation({"plant": sc.plant_fmu.path, "controller": build.controller_fmu},
                      wiring.connections, step=sc.step, stop_time=sc.stop_time,
                      algorithm="jacobi", initial_inputs="zero",
                      parameters=closed_loop_start_values(sc), record=wiring.record,
                      states={"plant": list(sc.plant_fmu.states)}) as cs:
        ref = cs.run()
    for c in ("x1", "x2", "u"):
        np.testing.assert_allclose(got.table[c], ref.table[c][1:], rtol=0, atol=1e-12)


def _tpsmc(*args, cwd):
    return subprocess.run([sys.executable, "-m", "tpsmc", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True)


@pytest.mark.slow
def test_the_commands_take_a_scenario_with_a_plant_fmu(plant_fmu, tmp_path):
    path = write_scenario(tmp_path, "cart", plant_fmu("cart"), stop_time=1.0)
    run = _tpsmc("simulate", "--scenario", path, "--out", tmp_path / "out", "--no-plot",
                 "--set", "plant_fmu.start.drag.c=0.5", cwd=tmp_path)
    assert run.returncode == 2 and "disagree: d(cart.velocity)/dt" in run.stderr
    run = _tpsmc("simulate", "--scenario", path, "--out", tmp_path / "out", "--no-plot",
                 "--set", "plant_fmu.start.drag.c=0.5", "--set", "plant.c=0.5", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert "built the native controller FMU" in run.stdout
    table = np.genfromtxt(tmp_path / "out" / "cart_fmu.csv", delimiter=",", names=True)
    assert len(table) == 1001
    build = _tpsmc("build", "--config", path, "--out", tmp_path / "b", cwd=tmp_path)
    assert build.returncode == 0, build.stderr
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == \
        ["TPSMC_Controller.fmu", "cart_fmu.ssp", "design.json"]
    assert "plant file and FMU agree at 64 points" in build.stdout
    info = _tpsmc("info", path, "--no-design", cwd=tmp_path)
    assert info.returncode == 0, info.stderr
    assert "x[1] <- cart.position" in info.stdout and "u -> drive.force" in info.stdout
    assert "derived form dx/dt = f0(x) + g(x) u: affine in u" in info.stdout
    bad = _tpsmc("simulate", "--scenario", path, "--engine", "container", "--out",
                 tmp_path / "out2", cwd=tmp_path)
    assert bad.returncode == 2 and "the container engine wires tpsmc's own plant FMU" in \
        bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out2" / "fmus").exists()


def test_a_study_varies_controller_and_plant_fmu_parameters(plant_fmu, tmp_path):
    from tpsmc.sweep import run_study
    from tpsmc.sweep.study import Study, StudyError
    path = write_scenario(tmp_path, "pendulum", plant_fmu("pendulum"), stop_time=1.0)
    text = f"""
[study]
name = "pendulum_fmu"
scenario = {_toml(str(path))}
stop_time = 1.0
step = 1e-3
[parameters]
"controller.kbar" = [0.5, 1.0]
"plant.pend.k3" = [0.5, 0.9]
"plant.pend.angle" = [0.2, 0.3]
"""
    study_path = tmp_path / "study.toml"
    study_path.write_text(text)
    result = run_study(Study.from_toml(study_path), tmp_path / "out", workers=0,
                       progress=False, plots=False, log=lambda m: None)
    rows = list(result.rows)
    assert [r["status"] for r in rows] == ["ok"] * 8
    # each run is the library loop of the plant file with the same values
    sc = load_scenario(path)
    for r in rows[:3]:
        k3, angle = float(r["plant.pend.k3"]), float(r["plant.pend.angle"])
        ref = sc.with_overrides({"plant.k3": k3, "plant.x0[1]": angle,
                                 "controller.kbar": float(r["controller.kbar"])}).simulate()
        t = ref.table
        ise = float(np.trapezoid(t["x1"] ** 2 + t["x2"] ** 2, t["time"]))
        assert float(r["ise_x"]) == pytest.approx(ise, rel=1e-9)
    for edit, message in ((('step = 1e-3\n', 'step = 1e-3\nrunner = "compiled"\n'),
                           r"the compiled driver runs tpsmc's own controller and plant FMUs"),
                          (('step = 1e-3\n', 'step = 1e-3\nengine = "library"\n'),
                           r"study.engine = 'library' would simulate the plant file")):
        study_path.write_text(text.replace(*edit))
        with pytest.raises(StudyError, match=message):
            run_study(Study.from_toml(study_path), tmp_path / "out2", workers=0,
                      progress=False, plots=False, log=lambda m: None)


def test_the_probe_of_model_exchange_needs_interface_me(scenario_of):
    with pytest.raises(PlantFmuError, match="the Model Exchange probe needs interface 'me'"):
        ModelExchangeProbe(open_plant_fmu(scenario_of("cart")))
