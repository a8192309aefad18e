"""The controller designed from a plant FMU alone (``[plant_fmu]`` without ``plant_model``).

The FMUs are CasADi's FMI 3.0 Model Exchange units of tests/casadi_plants.py (a 2-state
pendulum with ``sin`` and a cubic term, a 3-state arm with ``sin``, ``sqrt`` and a cubic
term), built once per session.  The reference of each design is the plant file of the
same plant (tests/plants/, written independently of the FMU) with a ``[region]`` and no
``[lpv]``, its derived form scheduled on the states (the FTC form, which the derivation
keeps as the term-wise one where the two have equal samples), designed by the
ordinary pipeline; and the analytic FTC form where it has one.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from plant_models.embedding import derive_candidates
from plant_models.plant_file import parse_plant
from tpsmc.cosim.closed_loop import closed_loop
from tpsmc.cosim.fmu_design import fmu_form_of, load_any_scenario
from tpsmc.cosim.plant_fmu import PlantFmuError, check_agreement
from tpsmc.design.tp import sample_lpv
from tpsmc.export import build_fmus
from tpsmc.scenario import FMU_SCENARIO_LOADER, Scenario, ScenarioError, load_scenario

PLANTS = Path(__file__).parent / "plants"

#: The plants: FMU fixture key, states, input, x(0), C, region (by the FMU's names), the
#: plant file's state names, [pdc] alpha.
CASES = {
    "pendulum": dict(states=["pend.angle", "pend.rate"], input="motor.torque", x0=[0.3, 0.0],
                     C=[1.0, 1.0], region=[[-0.8, 0.8], [-2.0, 2.0]],
                     file_states=["angle", "rate"], alpha=1.0),
    "arm": dict(states=["arm.angle", "arm.rate", "motor.torque"], input="drive.voltage",
                x0=[0.4, 0.0, 0.0], C=[1.0, 1.0, 0.2],
                region=[[-0.7, 0.7], [-2.0, 2.0], [-5.0, 5.0]],
                file_states=["angle", "rate", "torque"], alpha=0.5),
}
STOP_TIME = 3.0


def scenario_data(name: str, fmu: Path, **changes) -> dict:
    """The scenario of plant ``name`` designed from its FMU (plain data)."""
    case = {**CASES[name], **changes}
    return {
        "name": f"{name}_from_fmu", "stop_time": STOP_TIME, "step": 1e-3,
        "plant": {"x0": case["x0"]},
        "plant_fmu": {"path": str(fmu), "states": case["states"], "input": case["input"],
                      "region": dict(zip(case["states"], case["region"]))},
        "controller": {"C": case["C"], "k0": 0.05, "kbar": 1.0, "psi": 0.01},
        "tp": {"grid": 11}, "pdc": {"alpha": case["alpha"]},
    }


def _toml_value(v) -> str:
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{json.dumps(k)} = {_toml_value(e)}" for k, e in v.items()) + " }"
    return json.dumps(v)


def write_scenario(folder: Path, data: dict) -> Path:
    """``data`` as a scenario file in ``folder`` (the FMU copied beside it)."""
    folder.mkdir(parents=True, exist_ok=True)
    data = json.loads(json.dumps(data))
    fmu = Path(data["plant_fmu"]["path"])
    shutil.copy(fmu, folder / fmu.name)
    data["plant_fmu"]["path"] = fmu.name
    lines = [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for sec, table in data.items():
        if isinstance(table, dict):
            lines.append(f"[{sec}]")
            lines += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in table.items()]
    path = folder / f"{data['name']}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def file_form(name: str):
    """The plant file's derived form scheduled on the states, as a plant."""
    case = CASES[name]
    data = tomllib.loads((PLANTS / f"{name}.toml").read_text())
    data.pop("scheduling")
    data.pop("lpv")
    data["region"] = dict(zip(case["file_states"], case["region"]))
    pf = parse_plant(data, f"{name}.toml with [region]")
    [cand] = [c for c in derive_candidates(pf).candidates if c.scheduling_mode == "state"]
    return cand.plant_file.plant_model(reference=str(PLANTS / f"{name}.toml"))


@pytest.fixture(scope="module")
def designs(casadi_fmus, tmp_path_factory):
    """``designs(name) -> (FMU scenario, plant-file scenario)``, both with the FMU as plant
    FMU, each designed once."""
    cache = {}

    def get(name):
        if name not in cache:
            fmu = casadi_fmus[name]
            sc = Scenario(scenario_data(name, fmu), plant_from_fmu=_loader_plant())
            ref_data = scenario_data(name, fmu)
            ref_data["plant_model"] = str(PLANTS / f"{name}.toml")
            ref = Scenario(ref_data, plant=file_form(name))
            sc.design(), ref.design()
            cache[name] = sc, ref
        return cache[name]

    return get


def _loader_plant():
    from tpsmc.cosim.fmu_design import fmu_plant
    return fmu_plant


@pytest.fixture(scope="module")
def loops(designs, tmp_path_factory):
    """``loops(name) -> (FMU design's loop, plant file design's loop)``: the closed loops
    in the master against the FMU, each controller FMU built for its design."""
    cache = {}

    def get(name):
        if name not in cache:
            out = []
            for k, sc in enumerate(designs(name)):
                build = build_fmus(sc, tmp_path_factory.mktemp(f"fmu_design_{name}_{k}"),
                                   design=sc.design())
                with closed_loop(build, sc) as loop:
                    out.append(loop.run())
            cache[name] = tuple(out)
        return cache[name]

    return get


# ---------------------------------------------------------------------------
# the design from the FMU is the plant file's


@pytest.mark.parametrize("name", ["pendulum", "arm"])
def test_the_form_from_the_fmu_is_the_plant_files(designs, name):
    """The same scheduling (the states A and B depend on, the region's intervals), the
    same dependency mask, and the samples on the TP grid to 1e-6 relative."""
    sc, ref = designs(name)
    assert sc.designed_from_fmu and not ref.designed_from_fmu
    assert sc.plant.lpv_domain == ref.plant.lpv_domain
    expected = {"pendulum": ((-0.8, 0.8),), "arm": ((-0.7, 0.7), (-2.0, 2.0))}[name]
    assert sc.plant.lpv_domain == expected
    np.testing.assert_array_equal(sc.plant.lpv_dep, ref.plant.lpv_dep)
    grid = sc.tp["grid"]
    assert grid == ref.tp["grid"]
    S = sample_lpv(sc.plant.lpv, sc.plant.lpv_domain, grid, sc.plant.lpv_dep)
    R = sample_lpv(ref.plant.lpv, ref.plant.lpv_domain, grid, ref.plant.lpv_dep)
    assert S.shape == R.shape
    assert np.abs(S - R).max() <= 1e-6 * np.abs(R).max()


@pytest.mark.parametrize("name", ["pendulum", "arm"])
def test_the_design_from_the_fmu_is_the_plant_files(designs, name):
    """The TP models (vertex systems and weighting functions) and the PDC gains of the
    two designs to 1e-6 relative."""
    sc, ref = designs(name)
    d, r = sc.design(), ref.design()
    assert d.model.n_vertices == r.model.n_vertices
    for a, b in zip(d.model.vertex_matrices(), r.model.vertex_matrices()):
        assert np.abs(a - b).max() <= 1e-6 * np.abs(b).max()
    for a, b in zip(d.model.weight_tables(), r.model.weight_tables()):
        np.testing.assert_allclose(np.asarray(a.U), np.asarray(b.U), rtol=0, atol=1e-6)
    K, KR = np.asarray(d.pdc.K), np.asarray(r.pdc.K)
    assert np.abs(K - KR).max() <= 1e-6 * np.abs(KR).max()


def test_the_pendulums_form_is_the_analytic_ftc_form(designs):
    """``A21(angle) = -(g/l) sinc(angle) - k3 angle^2`` (the FTC integral of the
    Jacobian), ``A22 = -b``, ``B = (0, gain)``: the pendulum's parameters by the FMU's
    start values."""
    sc, _ = designs("pendulum")
    P = np.linspace(-0.8, 0.8, 9)[:, None]
    S = sc.plant.lpv(P)
    a = P[:, 0]
    np.testing.assert_allclose(S[:, 1, 0], -8.0 * np.sinc(a / np.pi) - 0.5 * a ** 2,
                               rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(S[:, 0, :], np.tile([0.0, 1.0, 0.0], (9, 1)), atol=1e-15)
    np.testing.assert_allclose(S[:, 1, 1:], np.tile([-0.1, 2.0], (9, 1)), rtol=1e-12)


@pytest.mark.parametrize("name", ["pendulum", "arm"])
def test_the_closed_loops_against_the_fmu_agree_and_regulate(loops, designs, name):
    """The controller FMU of each design against the plant FMU, in the master: the two
    closed loops to 1e-6, and the state falls to under a third of x(0) in 3 s."""
    got, ref = loops(name)
    assert got.success and ref.success and len(got.table) == len(ref.table) == 3001
    for c in ref.columns:
        np.testing.assert_allclose(got.table[c], ref.table[c], rtol=0, atol=1e-6, err_msg=c)
    n = len(CASES[name]["states"])
    x = np.array([got.table[f"x{i + 1}"] for i in range(n)])
    assert np.abs(x[:, -1]).max() < np.abs(x[:, 0]).max() / 3


def test_start_values_change_the_design(casadi_fmus):
    """``[plant_fmu.start]`` sets the FMU's parameters, and the form follows: with
    ``pend.k3 = 0.9``, ``A21 = -8 sinc(angle) - 0.9 angle^2``; an override does the same."""
    data = scenario_data("pendulum", casadi_fmus["pendulum"])
    data["plant_fmu"]["start"] = {"pend.k3": 0.9}
    from tpsmc.cosim.fmu_design import fmu_plant
    sc = Scenario(data, plant_from_fmu=fmu_plant)
    a = np.array([0.5])
    assert sc.plant.lpv(a)[1, 0] == pytest.approx(-8.0 * math.sin(0.5) / 0.5 - 0.9 * 0.25,
                                                  rel=1e-12)
    back = sc.with_overrides({"plant_fmu.start.pend.k3": 0.5})
    assert back.plant.digest != sc.plant.digest
    assert back.plant.lpv(a)[1, 0] == pytest.approx(-8.0 * math.sin(0.5) / 0.5 - 0.5 * 0.25,
                                                    rel=1e-12)


def test_the_samples_are_computed_once(casadi_fmus):
    """A point sampled again is not evaluated again (kept in this process)."""
    sc = Scenario(scenario_data("arm", casadi_fmus["arm"]), plant_from_fmu=_loader_plant())
    form = fmu_form_of(sc.plant_fmu, f"scenario {sc.name!r} [plant_fmu]", sc.plant.name)
    P = np.array([[0.1, 0.2], [0.3, -0.4]])
    first = sc.plant.lpv(P)
    count = form.evaluations
    np.testing.assert_array_equal(sc.plant.lpv(P), first)
    assert form.evaluations == count


# ---------------------------------------------------------------------------
# bad input


def test_tpsmc_scenario_names_the_loader(casadi_fmus, tmp_path):
    import importlib
    module, _, attr = FMU_SCENARIO_LOADER.rpartition(".")
    assert getattr(importlib.import_module(module), attr) is load_any_scenario
    path = write_scenario(tmp_path, scenario_data("pendulum", casadi_fmus["pendulum"]))
    with pytest.raises(ScenarioError, match=r"has \[plant_fmu\] and no plant_model: .* "
                       + FMU_SCENARIO_LOADER.replace(".", r"\.") + " loads"):
        load_scenario(path)
    assert load_any_scenario(path).designed_from_fmu
    with pytest.raises(PlantFmuError, match="no plant file to agree with"):
        check_agreement(load_any_scenario(path))


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["plant_fmu"]["region"].pop("pend.rate"),
     r"\[plant_fmu\] region has no bounds for \['pend.rate'\]: without plant_model"),
    (lambda d: d["plant_fmu"]["region"].update({"pend.angle": [0.1, 0.8]}),
     r"\[plant_fmu\] region 'pend.angle' = \[0.1, 0.8\] does not hold 0"),
    (lambda d: d["plant_fmu"].update({"states": []}),
     r"\[plant_fmu\] states must list the FMU variables of x\[1..n\] \(at least one\)"),
])
def test_a_region_that_cannot_carry_the_design_is_refused(casadi_fmus, edit, message):
    data = scenario_data("pendulum", casadi_fmus["pendulum"])
    edit(data)
    with pytest.raises(ScenarioError, match=message):
        load_any_scenario_data(data)


def load_any_scenario_data(data):
    from tpsmc.cosim.fmu_design import fmu_plant
    return Scenario(data, plant_from_fmu=fmu_plant)


def test_a_cosimulation_only_fmu_needs_a_plant_model(user_cart_fmu):
    data = scenario_data("pendulum", user_cart_fmu, states=["cart.position", "cart.velocity"],
                         input="drive.force")
    with pytest.raises(PlantFmuError, match=r"designed from the FMU through its Model Exchange "
                       r"interface, which cannot be used: .*a Co-Simulation-only plant FMU "
                       r"needs a plant_model"):
        load_any_scenario_data(data)


@pytest.fixture(scope="module")
def odd_fmu(tmp_path_factory):
    """A CasADi pendulum ``rate' = -8 sin(angle) + u + q u^2 + bias`` (parameters ``q``,
    ``bias``, start 0): affine with an equilibrium at 0 unless they are set."""
    import casadi_plants
    if casadi_plants.casadi_problem():
        pytest.skip(casadi_plants.casadi_problem())
    import casadi as ca

    def define(dae):
        q = dae.add("pend.q", "parameter", "tunable", {"start": 0.0})
        bias = dae.add("pend.bias", "parameter", "tunable", {"start": 0.0})
        a = dae.add("pend.angle", {"start": 0.0})
        r = dae.add("pend.rate", {"start": 0.0})
        u = dae.add("motor.torque", "input", {"start": 0.0})
        dae.eq(dae.der(a), r)
        dae.eq(dae.der(r), -8.0 * ca.sin(a) + u + q * u ** 2 + bias)

    return casadi_plants.build("Odd", define, tmp_path_factory.mktemp("odd"))


@pytest.mark.parametrize("start, message", [
    ({"pend.q": 0.5}, r"d\(pend.rate\)/dt is not affine in the input motor.torque: at x = "),
    ({"pend.bias": 0.1}, r"at x = 0, u = 0 the FMU's d\(pend.rate\)/dt = 0.1, not 0: the "
                         r"design from the FMU embeds f0\(x\) = A\(x\) x about the origin"),
])
def test_a_plant_the_design_cannot_take_is_refused(odd_fmu, start, message):
    data = scenario_data("pendulum", odd_fmu)
    assert load_any_scenario_data(data).plant.lpv(np.array([0.0]))[1, 2] == pytest.approx(1.0)
    data["plant_fmu"]["start"] = start
    with pytest.raises(PlantFmuError, match=message):
        load_any_scenario_data(data)


# ---------------------------------------------------------------------------
# the commands


def _tpsmc(*args, cwd):
    return subprocess.run([sys.executable, "-m", "tpsmc", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True)


def test_the_commands_take_a_scenario_designed_from_its_fmu(casadi_fmus, loops, tmp_path):
    """info prints the mapping and the form; simulate runs the master against the FMU (the
    loop of the test above); build writes the controller FMU; a bad region is exit 2 and
    one line."""
    data = scenario_data("pendulum", casadi_fmus["pendulum"])
    path = write_scenario(tmp_path, data)
    info = _tpsmc("info", path, "--no-design", cwd=tmp_path)
    assert info.returncode == 0, info.stderr
    assert "x[1] <- pend.angle" in info.stdout
    assert "designed from the FMU: the FTC form of its derivatives (Jacobians by directional " \
           "derivatives" in info.stdout
    assert "p1 = pend.angle  on [-0.8, 0.8]" in info.stdout
    assert "A and B do not depend on pend.rate (held at 0 when sampled)" in info.stdout
    run = _tpsmc("simulate", "--scenario", path, "--out", tmp_path / "out", "--no-plot",
                 cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    table = np.genfromtxt(tmp_path / "out" / "pendulum_from_fmu.csv", delimiter=",",
                          names=True)
    got, _ = loops("pendulum")
    np.testing.assert_allclose(table["x1"], got.table["x1"], rtol=0, atol=1e-9)
    build = _tpsmc("build", "--config", path, "--out", tmp_path / "b", cwd=tmp_path)
    assert build.returncode == 0, build.stderr
    assert "designed from the plant FMU (no plant file)" in build.stdout
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == \
        ["TPSMC_Controller.fmu", "design.json"]
    data["plant_fmu"]["region"].pop("pend.rate")
    bad = write_scenario(tmp_path / "bad", data)
    run = _tpsmc("simulate", "--scenario", bad, "--out", tmp_path / "out2", cwd=tmp_path)
    assert run.returncode == 2 and len(run.stderr.strip().splitlines()) == 1
    assert "region has no bounds for ['pend.rate']" in run.stderr
    assert not (tmp_path / "out2").exists()


def test_a_study_of_a_scenario_designed_from_its_fmu(casadi_fmus, loops, tmp_path):
    """A study runs the master against the FMU: the run with the scenario's values is the
    closed loop above (its ISE)."""
    from tpsmc.sweep import run_study
    from tpsmc.sweep.study import Study
    path = write_scenario(tmp_path, scenario_data("pendulum", casadi_fmus["pendulum"]))
    study = tmp_path / "study.toml"
    study.write_text(f"""
[study]
name = "pendulum_from_fmu"
scenario = {json.dumps(str(path))}
stop_time = {STOP_TIME}
step = 1e-3
[parameters]
"controller.kbar" = [1.0, 2.0]
""")
    result = run_study(Study.from_toml(study), tmp_path / "out", workers=0, progress=False,
                       plots=False, log=lambda m: None)
    rows = list(result.rows)
    assert [r["status"] for r in rows] == ["ok", "ok"]
    got, _ = loops("pendulum")
    t = got.table
    ise = float(np.trapezoid(t["x1"] ** 2 + t["x2"] ** 2, t["time"]))
    assert float(rows[0]["ise_x"]) == pytest.approx(ise, rel=1e-9)


def test_central_differences_where_the_fmu_has_no_directional_derivatives(native_fmus):
    """tpsmc's own native plant FMU of scenario duffing (Model Exchange, no directional
    derivatives): the Jacobians by central differences, the form the analytic FTC form
    ``A21 = -1 - k3 x1^2`` to 1e-7, and the design that of the plant file
    duffing_derived's state-scheduled form to 1e-6."""
    from plant_models import get_plant
    from tpsmc.cosim.fmu_design import fmu_plant
    built = native_fmus("duffing")
    data = {"name": "duffing_from_fmu", "stop_time": 1.0, "step": 1e-3,
            "plant": {"x0": [1.5, 0.0]},
            "plant_fmu": {"path": str(built.plant_fmu), "states": ["x[1]", "x[2]"],
                          "input": "u", "region": {"x[1]": [-2.0, 2.0], "x[2]": [-5.0, 5.0]},
                          "start": {"w_offset": 0.0, "w_amplitude": 0.0, "dk": 0.0}},
            "controller": {"C": [1.0, 1.0], "k0": 0.05, "kbar": 1.0, "psi": 0.01},
            "tp": {"grid": 11}, "pdc": {"alpha": 0.5}}
    sc = Scenario(data, plant_from_fmu=fmu_plant)
    form = fmu_form_of(sc.plant_fmu, f"scenario {sc.name!r} [plant_fmu]", sc.plant.name)
    assert form.method == "central differences"
    assert sc.plant.lpv_domain == ((-2.0, 2.0),)
    P = np.linspace(-2.0, 2.0, 9)[:, None]
    S = sc.plant.lpv(P)
    np.testing.assert_allclose(S[:, 1, 0], -1.0 - P[:, 0] ** 2, rtol=1e-7)
    np.testing.assert_allclose(S[:, :, 1:], np.tile([[1.0, 0.0], [-0.3, 1.0]], (9, 1, 1)),
                               rtol=1e-7, atol=1e-9)
    pf = get_plant("duffing_derived").source
    [cand] = [c for c in derive_candidates(pf).candidates if c.scheduling_mode == "state"]
    ref = Scenario({**{k: v for k, v in data.items() if k != "plant_fmu"},
                    "plant_model": "duffing_derived"}, plant=cand.plant_file.plant_model())
    d, r = sc.design(), ref.design()
    for a, b in zip(d.model.vertex_matrices(), r.model.vertex_matrices()):
        assert np.abs(a - b).max() <= 1e-6 * np.abs(b).max()
    K, KR = np.asarray(d.pdc.K), np.asarray(r.pdc.K)
    assert np.abs(K - KR).max() <= 1e-6 * np.abs(KR).max()


def test_the_library_engine_has_no_plant_file_to_simulate(designs):
    from tpsmc.cosim.engines import plant_fmu_problem
    sc, ref = designs("pendulum")
    assert "the library engine has no plant file to simulate (its plant is designed from " \
           "the FMU)" in plant_fmu_problem("library", sc)
    assert "the library engine would simulate the plant file instead" in \
        plant_fmu_problem("library", ref)
    assert plant_fmu_problem("master", sc) is None
    with pytest.raises(ValueError, match="its right-hand side is the FMU's"):
        sc.plant.rhs(0.0, np.zeros(2), 0.0, 0.0, sc.plant_params)
    with pytest.raises(ScenarioError, match="has no plant file to simulate: its plant is the "
                       "FMU .*; co-simulate it"):
        sc.simulate()


def test_the_names_in_the_generated_code_are_identifiers(casadi_fmus):
    """The FMU's and the scenario's names become identifiers before they reach the
    generated scheduling code: ``pend.angle`` -> ``pend_angle``, clashes numbered, a
    keyword or an empty name replaced; the plant of scenario ``pend.v2-x`` is
    ``pend_v2_x``."""
    from plant_models.sampled import identifier, state_identifiers
    assert state_identifiers(["pend.angle", "pend angle", "3x", "class", "", "é"]) == \
        ("pend_angle", "pend_angle_2", "x_3x", "x4", "x5", "x6")
    assert identifier("a-b+c.d", "z") == "a_b_c_d"
    data = scenario_data("pendulum", casadi_fmus["pendulum"])
    data["name"] = "pend.v2-x"
    sc = load_any_scenario_data(data)
    assert sc.plant.name == "pend_v2_x"
    assert sc.plant.state_names == ("pend_angle", "pend_rate")
    code = sc.plant.source.c_scheduling()
    assert "p[0] = x[0];" in code and "x[1]" not in code
    assert sc.plant.scheduling(np.array([0.25, -1.0])) == (0.25,)


def test_the_samples_are_kept_in_the_cache_between_processes(casadi_fmus):
    """A new form of the same FMU, mapping and settings (the next process) finds the
    samples in the per-user cache: the same values, no evaluation of the FMU for them."""
    from tpsmc.cosim.fmu_design import FmuForm
    sc = Scenario(scenario_data("arm", casadi_fmus["arm"]), plant_from_fmu=_loader_plant())
    where = f"scenario {sc.name!r} [plant_fmu]"
    form = fmu_form_of(sc.plant_fmu, where, sc.plant.name)
    P = np.array([[0.15, 0.25], [-0.35, 0.45]])
    first = form.lpv(P)
    again = FmuForm(form.fmu, where, sc.plant.name)
    assert again.digest == form.digest
    count = again.evaluations
    np.testing.assert_array_equal(again.lpv(P), first)
    assert again.evaluations == count
