"""Tests of the co-simulation master :mod:`tpsmc.cosim.master`, the SSP export and the container FMU.

The generic master is checked against tiny PythonFMU units with closed-form
discrete results (``tests/fmus``): an integrator ``x' = u`` (exact for a held
input) in a loop with a gain ``y = -a x``.

* Gauss-Seidel (dependency-ordered exchange): ``u_k = -a x_k`` at every
  communication point, so ``x_k = x0 (1 - a h)^k``.
* Jacobi: ``u_k = -a x_{k-1}`` (one-step delay) and ``u_0 = -a * 0`` (the gain's
  input still at its start value 0 after initialization), so ``x_1 = x_0`` and
  ``x_{k+1} = x_k - a h x_{k-1}``, solved in closed form below.

The closed loop of the project's FMUs is checked against the pure-Python
simulation :func:`tpsmc.simulate.simulate` at the same step.
"""

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tpsmc.cosim.master import CoSimulation, simulate_fmus
from tpsmc.cosim.fmi import (ConfigurationError, CoSimulationError, FMUCallError,
                             UnknownVariableError)

sys.path.insert(0, str(Path(__file__).resolve().parent / "fmus"))
import testunits  # noqa: E402

A, H, X0 = 3.0, 0.01, 2.0
LOOP = [("integ.x", "gain.u"), ("gain.y", "integ.u")]


@pytest.fixture(scope="session")
def units(tmp_path_factory):
    d = tmp_path_factory.mktemp("units")
    return {"gain": testunits.build_gain(d), "integ": testunits.build_integrator(d)}


@pytest.fixture
def loop(units):
    with CoSimulation(units, LOOP, step=H, stop_time=1.0,
                      parameters={"gain.k": -A, "integ.x0": X0}) as cs:
        yield cs


def jacobi_closed_form(n_rows, a=A, h=H, x0=X0):
    """``x_0 = x_1 = x0``, ``x_{k+1} = x_k - a h x_{k-1}``: roots of r^2 - r + a h = 0."""
    d = math.sqrt(1.0 - 4.0 * a * h)
    r1, r2 = (1.0 + d) / 2.0, (1.0 - d) / 2.0
    # x_k = c1 r1^k + c2 r2^k with x_0 = x_1 = x0
    c1 = x0 * (1.0 - r2) / (r1 - r2)
    c2 = x0 - c1
    k = np.arange(n_rows)
    return c1 * r1 ** k + c2 * r2 ** k


# -- generic master, analytic results ----------------------------------------------------

def test_units_pass_fmpy_validate(units):
    from fmpy.validation import validate_fmu
    for path in units.values():
        assert validate_fmu(str(path)) == []


def test_gauss_seidel_loop_matches_closed_form(loop):
    assert loop.order == ["gain", "integ"]  # the gain feeds through: exchanged first
    assert loop.delayed_connections == []
    res = loop.run()
    assert res.success and res.columns == ["time", "gain.y", "integ.x"]  # declaration order
    k = np.arange(101)
    np.testing.assert_allclose(res["integ.x"], X0 * (1.0 - A * H) ** k, rtol=1e-13, atol=0)
    np.testing.assert_array_equal(res["gain.y"], -A * res["integ.x"])
    # time is t0 + k h, not an accumulated sum
    np.testing.assert_array_equal(res["time"], 0.0 + k * H)


def test_jacobi_loop_matches_closed_form(units):
    with CoSimulation(units, LOOP, step=H, stop_time=1.0, algorithm="jacobi",
                      parameters={"gain.k": -A, "integ.x0": X0}) as cs:
        res = cs.run()
        assert [str(c) for c in cs.delayed_connections] == ["gain.y -> integ.u"]
    np.testing.assert_allclose(res["integ.x"], jacobi_closed_form(101), rtol=1e-12, atol=1e-15)


def test_jacobi_zero_initial_inputs_delays_the_start(units):
    # the gain's first input is 0 instead of x0, so its output reaches the integrator one
    # step later: x_0 = x_1 = x_2 = x0, then the same recurrence shifted by one step
    with CoSimulation(units, LOOP, step=H, stop_time=1.0, algorithm="jacobi",
                      initial_inputs="zero", parameters={"gain.k": -A, "integ.x0": X0}) as cs:
        res = cs.run()
    expected = np.concatenate([[X0], jacobi_closed_form(100)])
    np.testing.assert_allclose(res["integ.x"], expected, rtol=1e-12, atol=1e-15)


def test_explicit_order_against_feedthrough_delays_that_connection(units):
    # integrator first: it receives the gain's output of the previous exchange
    with CoSimulation(units, LOOP, step=H, stop_time=1.0, order=["integ", "gain"],
                      parameters={"gain.k": -A, "integ.x0": X0}) as cs:
        assert [str(c) for c in cs.delayed_connections] == ["gain.y -> integ.u"]
        res = cs.run()
    np.testing.assert_allclose(res["integ.x"], jacobi_closed_form(101), rtol=1e-12, atol=1e-15)


def test_runs_reuse_the_instances_with_reset(loop):
    fmus = {n: loop._instances[n].fmu for n in loop.instance_names}
    r1 = loop.run()
    r2 = loop.run(start_values={"gain.k": -1.0}, stop_time=0.5)
    r3 = loop.run()
    assert all(loop._instances[n].fmu is fmus[n] for n in fmus)  # no re-instantiation
    np.testing.assert_allclose(r2["integ.x"], X0 * (1.0 - H) ** np.arange(51), rtol=1e-13)
    np.testing.assert_array_equal(r1.table, r3.table)


def test_step_and_horizon_per_run(loop):
    res = loop.run(step=0.05, stop_time=2.0, start_time=1.0)
    k = np.arange(21)
    np.testing.assert_array_equal(res["time"], 1.0 + k * 0.05)
    np.testing.assert_allclose(res["integ.x"], X0 * (1.0 - A * 0.05) ** k, rtol=1e-13)


def test_record_aliases_and_inputs(units):
    with CoSimulation(units, LOOP, step=H, stop_time=0.1, parameters={"gain.k": -A},
                      record={"x": "integ.x", "u": "integ.u", "k": "gain.k"}) as cs:
        res = cs.run()
    assert res.columns == ["time", "x", "u", "k"]
    np.testing.assert_array_equal(res["u"], -A * res["x"])
    np.testing.assert_array_equal(res["k"], -A)


def test_simulate_fmus_one_shot(units):
    res = simulate_fmus(units, LOOP, stop_time=0.2, step=H, parameters={"gain.k": -A},
                        record=["integ.x"])
    np.testing.assert_allclose(res["integ.x"], 1.0 * (1.0 - A * H) ** np.arange(21), rtol=1e-13)


def test_closed_object_frees_everything(units):
    cs = CoSimulation(units, LOOP, step=H, stop_time=0.1)
    tmp = Path(cs._tmp)
    assert tmp.is_dir()
    with cs:
        cs.run()
    assert not tmp.exists() and cs.instance_names == []
    with pytest.raises(CoSimulationError, match="closed"):
        cs.run()


# -- errors ---------------------------------------------------------------------------

def test_unknown_names_list_close_matches(units):
    with pytest.raises(UnknownVariableError, match=r"'gain\.kk'.*close matches: \['gain\.k'"):
        CoSimulation(units, LOOP, step=H, stop_time=0.1, parameters={"gain.kk": 1.0})
    with pytest.raises(UnknownVariableError, match=r"unknown instance 'gian'.*did you mean \['gain'\]"):
        CoSimulation(units, [("integ.x", "gian.u")], step=H)
    with CoSimulation(units, LOOP, step=H, stop_time=0.1) as cs:
        with pytest.raises(UnknownVariableError, match=r"'integ\.x00'.*'integ\.x0'"):
            cs.run(start_values={"integ.x00": 1.0})
    with pytest.raises(UnknownVariableError, match="integ.xx"):
        CoSimulation(units, LOOP, step=H, record=["integ.xx"])


@pytest.mark.parametrize("conns, match", [
    ([("integ.x", "gain.y")], "destination must be an input.*'gain.y' has causality 'output'"),
    ([("integ.u", "gain.u")], "source must be an output.*'integ.u' has causality 'input'"),
    ([("integ.x", "gain.u"), ("gain.y", "gain.u")], "'gain.u' has two sources"),
    ([("integ.x", "integ.fail_mode")], "destination must be an input"),
    (["integ.x => gain.u"], "a connection must be a pair"),
])
def test_bad_connections(units, conns, match):
    with pytest.raises(ConfigurationError, match=match):
        CoSimulation(units, conns, step=H)


def test_bad_configuration(units, tmp_path):
    with pytest.raises(ConfigurationError, match="algebraic loop.*gain.y -> integ.u"):
        # two gains in a loop: a cycle of direct feedthrough
        CoSimulation({"integ": units["gain"], "gain": units["gain"]},
                     [("integ.y", "gain.u"), ("gain.y", "integ.u")], step=H)
    with pytest.raises(ConfigurationError, match="instance name 'a.b' is not allowed"):
        CoSimulation({"a.b": units["gain"]}, step=H)
    with pytest.raises(ConfigurationError, match="FMU of instance 'p' not found"):
        CoSimulation({"p": tmp_path / "missing.fmu"}, step=H)
    with pytest.raises(ConfigurationError, match="algorithm = 'newton' is not allowed"):
        CoSimulation(units, LOOP, algorithm="newton")
    with pytest.raises(ConfigurationError, match="order must name every instance"):
        CoSimulation(units, LOOP, order=["gain"])
    with pytest.raises(ConfigurationError, match="cannot set 'integ.x'.*causality 'output'"):
        CoSimulation(units, LOOP, parameters={"integ.x": 1.0})
    with pytest.raises(ConfigurationError, match="integ.fail_mode = 0.5 must be an integer$"):
        CoSimulation(units, LOOP, parameters={"integ.fail_mode": 0.5})
    with pytest.raises(ConfigurationError, match="gain.k = 'abc' must be a finite real number$"):
        CoSimulation(units, LOOP, parameters={"gain.k": "abc"})


def test_bad_run_arguments(loop):
    with pytest.raises(ConfigurationError, match="not a whole number of steps"):
        loop.run(stop_time=0.105)
    with pytest.raises(ConfigurationError, match="step must be a finite number > 0 s, got -0.1"):
        loop.run(step=-0.1)
    with pytest.raises(ConfigurationError, match="stop_time must be finite and > start_time"):
        loop.run(stop_time=0.0)
    with pytest.raises(ConfigurationError, match="on_error = 'ignore' is not allowed"):
        loop.run(on_error="ignore")


def test_fmu_failure_is_reported_with_instance_time_call_status_and_log(loop):
    with pytest.raises(FMUCallError) as info:
        loop.run(start_values={"integ.fail_at": 0.5})
    err = info.value
    assert (err.instance, err.call, err.status) == ("integ", "fmi2DoStep", 2)
    assert err.time == pytest.approx(0.5, abs=1e-12)
    assert any("told to fail at t = 0.5" in m for m in err.messages)
    text = str(err)
    assert "'integ'" in text and "fmi2DoStep" in text and "Discard" in text and "t = 0.5" in text
    # the rows before the failure, correct, and marked as incomplete
    part = err.result
    assert not part.success and part.status == -1 and part.meta["failed_at"] == err.time
    assert len(part.table) == 51 and part["time"][-1] == pytest.approx(0.5)
    np.testing.assert_allclose(part["integ.x"], X0 * (1.0 - A * H) ** np.arange(51), rtol=1e-13)
    # the same with on_error="return"; the instances are reusable afterwards
    res = loop.run(start_values={"integ.fail_at": 0.2}, on_error="return")
    assert not res.success and len(res.table) == 21 and "told to fail" in res.message
    assert loop.run().success


def test_fatal_failure_reinstantiates_on_the_next_run(loop):
    res = loop.run(start_values={"integ.fail_at": 0.3, "integ.fail_mode": 1}, on_error="return")
    assert not res.success and res.error.status == 4
    assert "RuntimeError" in res.message and "told to fail" in res.message
    again = loop.run()
    np.testing.assert_allclose(again["integ.x"], X0 * (1.0 - A * H) ** np.arange(101), rtol=1e-13)


def test_messages_reach_the_right_master(units):
    # FMPy's logger proxy is process-global: messages are dispatched per instance
    with CoSimulation(units, LOOP, step=H, stop_time=0.1) as one, \
            CoSimulation(units, LOOP, step=H, stop_time=0.1) as two:
        res = one.run(start_values={"integ.fail_at": 0.05}, on_error="return")
        assert two.run().success
        assert not res.success
        assert any("told to fail" in m for m in one.messages("integ"))
        assert two.messages("integ") == [] and one.messages("gain") == []


# -- the project's closed loop through the controller and plant FMUs ---------------------

T_SHORT = 1.0


@pytest.fixture(scope="session")
def loop_fmus(tmp_path_factory, scenario_design):
    """The controller and plant FMUs, built once (the TP model is the same for every
    bundled scenario; the gains and all other parameters are start values)."""
    from tpsmc.export.pythonfmu import build_pythonfmu as build_fmus
    from tpsmc.scenario import load_scenario
    out = tmp_path_factory.mktemp("loop_fmus")
    return build_fmus(load_scenario("fig34"), out, design=scenario_design("fig34"))


def short(name, **overrides):
    from tpsmc.scenario import load_scenario
    return load_scenario(name).with_overrides({"stop_time": T_SHORT, **overrides})


def assert_tables_close(a, b, columns, atol):
    for c in columns:
        scale = max(1.0, float(np.abs(b[c]).max()))
        np.testing.assert_allclose(a[c], b[c], rtol=0, atol=atol * scale, err_msg=c)


@pytest.mark.parametrize("name", ["fig12", "fig34", "fig56"])
def test_closed_loop_matches_library_simulation(loop_fmus, scenario_design, name):
    from tpsmc.cosim.closed_loop import closed_loop
    sc = short(name)
    design = scenario_design(name)
    ref = sc.simulate(design=design)
    with closed_loop(loop_fmus, sc, design=design) as cl:
        assert cl.order == ["controller", "plant"] and cl.delayed_connections == []
        res = cl.run()
    assert res.success and res.columns == ref.columns and len(res.table) == len(ref.table)
    np.testing.assert_array_equal(res["time"], ref["time"])
    assert_tables_close(res.table, ref.table, ref.columns, 1e-12)
    if name == "fig12":
        assert res["sigma"][0] == pytest.approx(-7.35, abs=1e-12)


def test_closed_loop_reuse_matches_library_for_each_parameter(loop_fmus, scenario_design):
    # one instantiation, several runs with different start values (the sweep pattern)
    from tpsmc.cosim.closed_loop import closed_loop
    design = scenario_design("fig56")
    sc = short("fig56")
    with closed_loop(loop_fmus, sc, design=design) as cl:
        for kbar, d1 in ((0.05, 0.3), (2.0, 0.0)):
            res = cl.run(start_values={"controller.kbar": kbar, "plant.d1": d1}, stop_time=0.5)
            ref = sc.with_overrides({"controller.kbar": kbar, "plant.d1": d1,
                                     "stop_time": 0.5}).simulate(design=design)
            assert_tables_close(res.table, ref.table, ref.columns, 1e-12)


def test_closed_loop_failure_mid_run_keeps_the_rows_before(loop_fmus, scenario_design):
    # x3(0) = -30 drives x1 out of the TP domain [-3, 3] at t = 0.885 s
    from tpsmc.cosim.closed_loop import closed_loop
    sc = short("fig34", **{"plant.x0[3]": -30.0})
    ref = sc.simulate(design=scenario_design("fig34"))
    assert not ref.success
    with closed_loop(loop_fmus, sc, design=scenario_design("fig34")) as cl:
        with pytest.raises(FMUCallError) as info:
            cl.run()
    err = info.value
    # fmi2Fatal: a PythonFMU unit's only failure status a host cannot take for the end
    assert err.instance == "controller" and err.call == "fmi2DoStep" and err.status == 4
    assert err.time == pytest.approx(0.885, abs=1e-12)
    assert any("outside the domain" in m for m in err.messages)
    part = err.result
    assert not part.success and part["time"][-1] == pytest.approx(0.885, abs=1e-12)
    n = len(ref.table)  # the library keeps the rows before the failing step
    assert_tables_close(part.table[:n], ref.table, ref.columns, 1e-12)


def test_closed_loop_rejects_fmus_of_another_tp_model(loop_fmus):
    from tpsmc.cosim.closed_loop import closed_loop
    with pytest.raises(ConfigurationError, match="built with another TP model.*grid.*11"):
        closed_loop(loop_fmus, short("fig34", **{"tp.grid": 11}))


# -- SSP export: FMPy's SSP simulator ------------------------------------------------------

@pytest.fixture(scope="session")
def ssp_files(loop_fmus, scenario_design, tmp_path_factory):
    from tpsmc.cosim.ssp import export_closed_loop_ssp
    out = tmp_path_factory.mktemp("ssp")
    return {name: export_closed_loop_ssp(loop_fmus, short(name), out / f"{name}.ssp",
                                         design=scenario_design(name))
            for name in ("fig12", "fig34")}


def test_ssp_archive_content(ssp_files, scenario_design):
    from fmpy.ssp.ssd import find_components, get_connections, read_ssd
    from tpsmc.cosim.closed_loop import closed_loop_start_values
    from tpsmc.cosim.ssp import read_parameters
    path = ssp_files["fig12"]
    ssd = read_ssd(str(path))  # validated against the SSP 1.0 schema
    assert [c.name for c in find_components(ssd.system)] == ["plant", "controller"]
    pairs = {(f"{a.parent.name}.{a.name}", f"{b.parent.name}.{b.name}")
             for a, b in get_connections(ssd.system)}
    assert pairs == {("plant.x[1]", "controller.x[1]"), ("plant.x[2]", "controller.x[2]"),
                     ("plant.x[3]", "controller.x[3]"), ("controller.u", "plant.u")}
    expected = closed_loop_start_values(short("fig12"), scenario_design("fig12"))
    assert read_parameters(path) == expected


@pytest.mark.parametrize("name", ["fig12", "fig34"])
def test_ssp_run_equals_master_jacobi_with_zero_start(ssp_files, loop_fmus, scenario_design, name):
    from tpsmc.cosim.closed_loop import closed_loop
    from tpsmc.cosim.ssp import simulate_closed_loop_ssp
    sc = short(name)
    ssp = simulate_closed_loop_ssp(ssp_files[name], sc)
    with closed_loop(loop_fmus, sc, design=scenario_design(name), algorithm="jacobi",
                     initial_inputs="zero") as cl:
        jac = cl.run()
    assert len(ssp.table) == len(jac.table) - 1  # FMPy records no row at t = 0
    np.testing.assert_allclose(ssp["time"], jac["time"][1:], rtol=0, atol=1e-12)
    # FMPy's doStep times are a running sum: round-off only
    assert_tables_close(ssp.table, jac.table[1:], ["x1", "x2", "x3", "u", "sigma", "k", "w"], 1e-11)


def test_ssp_versus_gauss_seidel_is_a_first_order_delay_effect(loop_fmus, scenario_design):
    # conventional surface (fig12): Jacobi delays u by one step; the deviation from the
    # Gauss-Seidel master is O(h): it halves with the step and stays below 60 h in x
    from tpsmc.cosim.closed_loop import closed_loop
    from tpsmc.cosim.ssp import export_closed_loop_ssp, simulate_closed_loop_ssp
    design = scenario_design("fig12")
    devs = []
    for h in (1e-3, 5e-4):
        sc = short("fig12", step=h)
        with closed_loop(loop_fmus, sc, design=design) as cl:
            gs = cl.run()
        path = export_closed_loop_ssp(loop_fmus, sc, Path(loop_fmus.out_dir) / f"fig12_{h}.ssp",
                                      design=design)
        ssp = simulate_closed_loop_ssp(path, sc)
        x = np.column_stack([ssp[f"x{i}"] - gs[f"x{i}"][1:] for i in (1, 2, 3)])
        devs.append(float(np.abs(x).max()))
        assert devs[-1] <= 60 * h
    assert 1.6 <= devs[0] / devs[1] <= 2.5


def test_ssp_integral_surface_takes_x0_as_zero(ssp_files, loop_fmus, scenario_design):
    # FMPy starts every connector at 0: the controller's first sample is x = 0, so the
    # integral surface (11) takes x(t0) = 0: from the second sample on sigma carries the
    # offset C x(0) (the Jacobi output of the first step still saw x = 0), i.e. a
    # reaching phase that the integral surface exists to avoid
    from tpsmc.cosim.closed_loop import closed_loop
    from tpsmc.cosim.ssp import simulate_closed_loop_ssp
    sc = short("fig34")
    ssp = simulate_closed_loop_ssp(ssp_files["fig34"], sc)
    with closed_loop(loop_fmus, sc, design=scenario_design("fig34")) as cl:
        gs = cl.run()
    offset = float(np.dot(sc.smc.C, sc.plant_params.x0))
    assert offset == pytest.approx(-1.05)
    assert ssp["sigma"][0] == pytest.approx(gs["sigma"][1], abs=0.01)   # t1: x = 0 seen
    assert ssp["sigma"][1] - gs["sigma"][2] == pytest.approx(offset, abs=0.01)  # t2


# -- the closed-loop container FMU ---------------------------------------------------------

@pytest.fixture(scope="session")
def container(loop_fmus, scenario_design, tmp_path_factory):
    from tpsmc.cosim.container import build_container
    from tpsmc.scenario import load_scenario
    out = tmp_path_factory.mktemp("container")
    return build_container(loop_fmus, load_scenario("fig12"), out / "closed_loop.fmu",
                           design=scenario_design("fig12"))


def test_container_passes_fmpy_validate(container):
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(container)) == []
    out = subprocess.run([sys.executable, "-m", "fmpy.cli", "validate", str(container)],
                         capture_output=True, text=True)
    assert out.returncode == 0 and "No problems found" in out.stdout


def _fmpy_simulate(container, tmp_path, *extra):
    from tpsmc.result import read_csv
    csv = tmp_path / "out.csv"
    cmd = [sys.executable, "-m", "fmpy.cli", "simulate", str(container), "--stop-time",
           str(T_SHORT), "--output-file", str(csv), *extra]
    run = subprocess.run(cmd, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    return read_csv(csv)


def test_container_run_by_fmpy_simulate_equals_master(container, loop_fmus, scenario_design,
                                                      tmp_path):
    # after each step the container copies x to the controller, then the controller's u
    # (computed from the new x when read) to the plant: the Gauss-Seidel exchange
    from tpsmc.cosim.closed_loop import closed_loop, closed_loop_layout
    sc = short("fig12")
    raw = _fmpy_simulate(container, tmp_path, "--output-interval", str(sc.step))
    tab = closed_loop_layout(raw, sc)
    with closed_loop(loop_fmus, sc, design=scenario_design("fig12")) as cl:
        gs = cl.run()
    assert len(tab) == len(gs.table)
    assert_tables_close(tab, gs.table, gs.columns, 1e-12)


def test_container_start_values_and_coarse_output_interval(container, loop_fmus,
                                                           scenario_design, tmp_path):
    # --start-values reach the components; a 10 h output interval is 10 internal steps
    from tpsmc.cosim.closed_loop import closed_loop, closed_loop_layout
    sc = short("fig12")
    raw = _fmpy_simulate(container, tmp_path, "--output-interval", str(10 * sc.step),
                         "--start-values", "controller.kbar", "1.5", "plant.d2", "0.0")
    tab = closed_loop_layout(raw, sc)
    with closed_loop(loop_fmus, sc, design=scenario_design("fig12")) as cl:
        gs = cl.run(start_values={"controller.kbar": 1.5, "plant.d2": 0.0})
    assert len(tab) == 101
    assert_tables_close(tab, gs.table[::10], gs.columns, 1e-12)
