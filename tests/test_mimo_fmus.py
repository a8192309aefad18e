"""The controller and plant FMUs of several inputs, both kinds (PythonFMU and native, FMI
2.0 and 3.0 with scalars or arrays), against the library: every engine, the hosts, studies
with per-channel parameters, the surface checks, state save and restore.

The reference is the library's closed loop (:meth:`tpsmc.scenario.Scenario.simulate`): the
FMUs compute its operations in its order, so the tables are equal bit for bit.  The FMUs are
built once per session (``mimo_fmus`` in tests/conftest.py) on a short horizon.
"""

import csv
import math

import numpy as np
import pytest
from fmpy import extract

import fmu_cases
import hosts
from conftest import MIMO_STOP_TIME
from tpsmc.cosim.closed_loop import closed_loop
from tpsmc.runtime.integrate import n_substeps, step_plant
from tpsmc.runtime.metrics import online_metrics
from tpsmc.runtime.variables import CHANNEL_METRIC_OUTPUTS, METRIC_OUTPUTS

KINDS = ("pythonfmu", "native", "native3", "native3a")
NAMES = ("three_inputs", "arm2", "wing2")
H = 1e-3


def library(mimo_scenario, name, **overrides):
    sc, design = mimo_scenario(name)
    if overrides:
        sc = sc.with_overrides(overrides)
    res = sc.simulate(design=design)
    assert res.success, res.message
    return sc, design, res


def assert_equal_tables(a, b, columns):
    for c in columns:
        np.testing.assert_array_equal(a[c], b[c], err_msg=c)


# -- the closed loop, every kind ---------------------------------------------------------

@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name", NAMES)
def test_closed_loop_of_the_fmus_is_the_library_bit_for_bit(mimo_fmus, mimo_scenario, name,
                                                            kind):
    sc, design, ref = library(mimo_scenario, name)
    with closed_loop(mimo_fmus(name, kind), sc, design=design) as cl:
        res = cl.run()
    assert res.success, res.message
    assert res.columns == ref.columns and len(res.table) == round(MIMO_STOP_TIME / H) + 1
    assert_equal_tables(res.table, ref.table, ref.columns)


@pytest.mark.parametrize("kind", ("pythonfmu", "native"))
@pytest.mark.parametrize("overrides", [
    {"controller.switching": "unit_vector"},
    {"controller.sample_period": 0.005, "controller.computation_delay": 1},
    {"controller.adaptation": "sigma", "controller.eps[2]": 0.002, "controller.mu": 0.05},
])
def test_the_laws_of_several_inputs_in_the_fmus_are_the_library(mimo_fmus, mimo_scenario,
                                                                 kind, overrides):
    sc, design, ref = library(mimo_scenario, "three_inputs", **overrides)
    with closed_loop(mimo_fmus("three_inputs", kind), sc, design=design) as cl:
        res = cl.run()
    assert_equal_tables(res.table, ref.table, ref.columns)


# -- the interface -----------------------------------------------------------------------

def test_the_tables_of_several_inputs_name_each_channel(mimo_fmus):
    b = mimo_fmus("three_inputs", "pythonfmu")
    ctrl = {v.name: v for v in b.controller_table}
    plant = {v.name: v for v in b.plant_table}
    for q in ("u", "u_eq", "u_as", "sigma", "k"):
        assert [f"{q}[{j}]" in ctrl for j in (1, 2, 3)] == [True] * 3 and q not in ctrl
        assert ctrl[f"{q}[2]"].causality == "output" and ctrl[f"{q}[2]"].index == (1,)
    for q in ("k0", "kbar", "psi", "eps", "mu"):
        assert [ctrl[f"{q}[{j}]"].causality for j in (1, 2, 3)] == ["parameter"] * 3
    assert ctrl["C[2,3]"].index == (1, 2) and ctrl["K[4,3,2]"].index == (3, 2, 1)
    assert ctrl["switching"].type == "Integer" and ctrl["switching"].start == 0
    for name in METRIC_OUTPUTS:
        assert ctrl[name].causality == "output"
    for name in CHANNEL_METRIC_OUTPUTS:
        assert [ctrl[f"{name}[{j}]"].causality for j in (1, 2, 3)] == ["output"] * 3
    assert [plant[f"u[{j}]"].causality for j in (1, 2, 3)] == ["input"] * 3
    assert [plant[f"w[{j}]"].causality for j in (1, 2, 3)] == ["output"] * 3
    assert [plant[f"w_seed[{j}]"].type for j in (1, 2, 3)] == ["Integer"] * 3
    assert [plant[f"w_seed[{j}]"].start for j in (1, 2, 3)] == [1, 2, 3]
    assert "u" not in plant and "w" not in plant


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name", NAMES)
def test_every_fmu_passes_fmpy_validate(mimo_fmus, name, kind):
    from fmpy.validation import validate_fmu
    b = mimo_fmus(name, kind)
    for path in (b.controller_fmu, b.plant_fmu):
        assert validate_fmu(str(path)) == [], path


def test_fmi3_arrays_hold_the_channels(mimo_fmus):
    from fmpy import read_model_description
    md = read_model_description(str(mimo_fmus("three_inputs", "native3a").controller_fmu))
    dims = {v.name: [int(d.start) for d in v.dimensions] for v in md.modelVariables}
    assert dims["u"] == [3] and dims["sigma"] == [3] and dims["C"] == [3, 3]
    assert dims["K"] == [4, 3, 3] and dims["kbar"] == [3]
    assert dims["max_abs_u_channel"] == [3] and dims["max_abs_u"] == []


# -- hosts -------------------------------------------------------------------------------

def plant_alone(sc, n_steps):
    """The plant with u = 0 as fmusim records it: t, x, w."""
    prm = sc.plant_params
    dist = prm.disturbance()
    dt = H / n_substeps(H, prm.internal_step)
    x = np.array(prm.x0)
    m = sc.plant.n_inputs
    rows = []
    for k in range(n_steps + 1):
        rows.append([k * H, *x, *dist(k * H + 0.5 * dt)])
        if k < n_steps:
            x = step_plant(sc.plant.rhs, prm, dist, k * H, x, [0.0] * m, H, prm.internal_step)
    return np.array(rows)


@pytest.mark.parametrize("kind", KINDS)
def test_fmusim_runs_both_fmus_and_the_plant_is_the_library(mimo_fmus, mimo_scenario, kind,
                                                           tmp_path):
    b = mimo_fmus("three_inputs", kind)
    sc, _ = mimo_scenario("three_inputs")
    preload = kind == "pythonfmu"
    for part in ("controller", "plant"):
        out = tmp_path / f"{part}.csv"
        proc = hosts.fmusim_run(getattr(b, f"{part}_fmu"), out, stop=0.05, step=H,
                                preload=preload)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        with open(out, newline="") as f:  # an array's cell holds its elements, space-separated
            rows = np.array([[float(e) for cell in row for e in cell.split()]
                             for row in list(csv.reader(f))[1:]])
        assert len(rows) == 51
        if part == "plant":
            ref = plant_alone(sc, 50)
            np.testing.assert_allclose(rows[:, :7], ref, rtol=0, atol=1e-12)


@pytest.mark.parametrize("kind", ("pythonfmu", "native"))
def test_fmucheck_finds_no_error(mimo_fmus, kind, tmp_path):
    b = mimo_fmus("three_inputs", kind)
    for part in ("controller", "plant"):
        proc, warnings, errors = hosts.fmucheck_run(getattr(b, f"{part}_fmu"),
                                                    tmp_path / f"{part}.csv",
                                                    preload=kind == "pythonfmu")
        text = proc.stdout + proc.stderr
        assert proc.returncode == 0 and errors == 0, text[-3000:]


# -- the other engines --------------------------------------------------------------------

@pytest.mark.parametrize("name", NAMES)
def test_ssp_run_equals_the_master_jacobi_with_zero_start(mimo_fmus, mimo_scenario, name,
                                                           tmp_path):
    from tpsmc.cosim.ssp import export_closed_loop_ssp, simulate_closed_loop_ssp
    sc, design = mimo_scenario(name)
    b = mimo_fmus(name, "native")
    path = export_closed_loop_ssp(b, sc, tmp_path / f"{name}.ssp", design=design)
    ssp = simulate_closed_loop_ssp(path, sc)
    with closed_loop(b, sc, design=design, algorithm="jacobi", initial_inputs="zero") as cl:
        jac = cl.run()
    assert len(ssp.table) == len(jac.table) - 1  # FMPy records no row at t = 0
    cols = [c for c in jac.columns if not c.startswith("xd")]
    for c in cols:
        np.testing.assert_allclose(ssp[c], jac[c][1:], rtol=1e-11, atol=1e-13, err_msg=c)


@pytest.mark.parametrize("name", NAMES)
def test_container_runs_the_loop_of_the_master(mimo_fmus, mimo_scenario, name, tmp_path):
    from tpsmc.cosim.engines import engine
    sc, design, ref = library(mimo_scenario, name)
    b = mimo_fmus(name, "native")
    res, _ = engine("container").run(sc, (b.controller_fmu, b.plant_fmu), tmp_path, {},
                                      lambda *a: None)
    for c in ref.columns:
        np.testing.assert_allclose(res[c], ref[c], rtol=1e-12, atol=1e-14, err_msg=c)


def test_metric_outputs_per_channel_are_the_online_metrics_of_the_table(mimo_fmus,
                                                                        mimo_scenario):
    from tpsmc.cosim.master import CoSimulation
    from tpsmc.cosim.closed_loop import closed_loop_start_values
    from tpsmc.runtime.variables import closed_loop_wiring
    sc, design, ref = library(mimo_scenario, "three_inputs")
    want = online_metrics(ref.table)
    for kind in ("pythonfmu", "native"):
        b = mimo_fmus("three_inputs", kind)
        wiring = closed_loop_wiring(3, 3)
        names = list(METRIC_OUTPUTS) + [f"{q}[{j}]" for q in CHANNEL_METRIC_OUTPUTS
                                        for j in (1, 2, 3)]
        record = {nm: f"controller.{nm}" for nm in names}
        with CoSimulation({"plant": b.plant_fmu, "controller": b.controller_fmu},
                          wiring.connections, step=H, stop_time=MIMO_STOP_TIME,
                          parameters=closed_loop_start_values(sc, design),
                          record=record) as co:
            res = co.run()
        last = res.table[-1]
        for nm in names:
            a, e = float(last[nm]), float(want[nm])
            assert (math.isnan(a) and math.isnan(e)) or a == pytest.approx(e, rel=1e-12), \
                (kind, nm)


# -- studies: per-channel parameters by index ----------------------------------------------

STUDY = """
[sampling]
method = "list"
[parameters]
"controller.kbar[2]" = [0.5, 4.0, 2.0]
"plant.w_seed[3]" = [5, 6, 7]
"controller.psi[1]" = [0.01, 0.02, -1.0]
"""


def test_a_study_varies_channels_by_index_the_same_in_every_engine(mimo_fmus, tmp_path):
    from study_process import fmu_study_file
    from tpsmc.sweep import run_study
    from conftest import MIMO_SCENARIOS
    b = mimo_fmus("three_inputs", "native")
    rows = {}
    for runner in ("master", "compiled"):
        path = fmu_study_file(tmp_path / f"{runner}.toml", b, STUDY,
                              scenario=MIMO_SCENARIOS["three_inputs"], stop_time=MIMO_STOP_TIME,
                              runner=runner)
        rows[runner] = list(run_study(path, tmp_path / runner, workers=0, progress=False,
                                      plots=False, log=lambda m: None).rows)
    lib = tmp_path / "library.toml"
    lib.write_text(f"""
[study]
name = "lib"
engine = "library"
scenario = "{MIMO_SCENARIOS['three_inputs']}"
stop_time = {MIMO_STOP_TIME!r}
step = 1e-3
""" + STUDY)
    rows["library"] = list(run_study(lib, tmp_path / "library", workers=0, progress=False,
                                     plots=False, log=lambda m: None).rows)
    for runner, rs in rows.items():
        assert [r["status"] for r in rs] == ["ok", "ok", "failed"], (runner, rs)
        assert "psi[1]" in rs[2]["message"]
    for r in rows["compiled"] + rows["library"]:
        m = rows["master"][r["index"]]
        for col in ("ise_x", "max_abs_u", "max_abs_sigma", "tv_u", "k_final",
                    "sliding_fraction"):
            if r["status"] == "ok":
                assert r[col] == pytest.approx(m[col], rel=1e-9), (col, r, m)
    assert rows["master"][1]["k_final"] > rows["master"][0]["k_final"]  # kbar[2] 4.0 vs 0.5


# -- the surface in the FMUs ------------------------------------------------------------

@pytest.mark.parametrize("start, pattern", [
    ({"C[2,1]": 0.0, "C[2,2]": 0.0, "C[2,3]": 0.0},
     r"invalid parameters: row 2 of C is 0: C B\(p\) is singular; every row of the surface "
     r"must be nonzero"),
    ({"C[3,1]": 1.0 / 3.0, "C[3,2]": 0.0, "C[3,3]": 0.0},
     r"C = \[\[.*\]\] is not allowed: C B\(p\) is singular at p = \[-1.5\] of the TP grid "
     r"\(its LU factorization meets the pivot .* in column 3\)"),
    ({"kbar[3]": -1.0}, r"invalid parameters: kbar\[3\] must be finite and >= 0, got -1.0"),
    ({"switching": 2}, r"invalid parameters: switching = 2 is not allowed; allowed: 0 "
                       r"\(componentwise\), 1 \(unit_vector\)"),
])
def test_both_kinds_refuse_a_bad_surface_with_the_same_message(mimo_fmus, tmp_path, start,
                                                                pattern):
    messages = []
    for kind in ("pythonfmu", "native"):
        b = mimo_fmus("three_inputs", kind)
        from fmpy import read_model_description
        inst = fmu_cases.Instance((extract(b.controller_fmu, unzipdir=tmp_path / kind),
                                   read_model_description(str(b.controller_fmu))), "c")
        inst.fmu.setupExperiment(startTime=0.0)
        inst.fmu.enterInitializationMode()
        inst.set(start)
        assert fmu_cases.status_of(inst.fmu.exitInitializationMode) != 0
        errors = inst.errors()
        assert errors, inst.log
        messages.append(errors[-1])
    import re
    assert re.search(pattern, messages[0]) and messages[0] == messages[1], messages


# -- state -------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ("pythonfmu", "native"))
def test_a_saved_state_continues_the_loop_exactly(mimo_fmus, mimo_scenario, kind, tmp_path):
    from fmpy import read_model_description
    from tpsmc.cosim.closed_loop import closed_loop_start_values
    sc, design, ref = library(mimo_scenario, "three_inputs")
    b = mimo_fmus("three_inputs", kind)
    start = closed_loop_start_values(sc, design)
    inst = {}
    for part in ("controller", "plant"):
        path = getattr(b, f"{part}_fmu")
        inst[part] = fmu_cases.Instance((extract(path, unzipdir=tmp_path / part),
                                         read_model_description(str(path))), part).init(
            {k.split(".", 1)[1]: v for k, v in start.items() if k.startswith(part)})
    c, p = inst["controller"], inst["plant"]
    xs, us, ws = ([f"{q}[{j}]" for j in (1, 2, 3)] for q in ("x", "u", "w"))

    def run(k0, k1):
        rows = []
        for k in range(k0, k1):
            x = p.get(xs)
            c.set(dict(zip(xs, x)))
            u = c.get(us)
            p.set(dict(zip(us, u)))
            rows.append(x + u)
            assert c.step(k * H, H) == 0 and p.step(k * H, H) == 0
        return np.array(rows)

    first = run(0, 50)
    saved = {part: i.fmu.serializeFMUstate(i.fmu.getFMUstate()) for part, i in inst.items()}
    ahead = run(50, 100)
    for part, i in inst.items():
        i.fmu.setFMUstate(i.fmu.deSerializeFMUstate(saved[part]))
    again = run(50, 100)
    np.testing.assert_array_equal(again, ahead)
    cols = xs + us
    lib = np.column_stack([ref.table[c_] for c_ in
                           [f"x{j}" for j in (1, 2, 3)] + [f"u{j}" for j in (1, 2, 3)]])
    np.testing.assert_array_equal(np.vstack([first, ahead]), lib[:100])
    assert len(cols) == 6
    for i in inst.values():
        i.close()


@pytest.mark.slow
@pytest.mark.parametrize("kind", ("native", "pythonfmu"))
@pytest.mark.parametrize("name, horizon", [("arm2", 5.0), ("wing2", 3.0)])
def test_the_examples_regulate_through_the_fmus_over_their_horizon(mimo_fmus, mimo_scenario,
                                                                   name, horizon, kind):
    sc, design, ref = library(mimo_scenario, name, stop_time=horizon)
    with closed_loop(mimo_fmus(name, kind), sc, design=design) as cl:
        res = cl.run()
    assert_equal_tables(res.table, ref.table, ref.columns)
    x = res.states()
    assert np.abs(x[-1]).max() < 0.03 * np.abs(x[0]).max()


# -- the native plant's Model Exchange interface, per input channel -----------------------

@pytest.mark.parametrize("kind", ["native", "native3"])
def test_model_exchange_of_several_inputs_is_the_cosimulation_trajectory(mimo_fmus, kind):
    """arm2's plant FMU through Model Exchange under fmpy's CVODE (each channel's hold
    boundaries are time events; the channels hold for 50 and 30 ms, so their events
    interleave) and through Co-Simulation: the same states to 1e-6 and the same w."""
    from fmpy import read_model_description, simulate_fmu

    build = mimo_fmus("arm2", kind)
    md = read_model_description(str(build.plant_fmu))
    assert md.modelExchange is not None and md.numberOfContinuousStates == 4
    xs, ws = [f"x[{j}]" for j in range(1, 5)], ["w[1]", "w[2]"]
    common = dict(stop_time=0.2, output_interval=1e-3, output=xs + ws,
                  start_values={"u[1]": 0.3, "u[2]": -0.2, "w_hold[2]": 0.03})
    cs = simulate_fmu(str(build.plant_fmu), fmi_type="CoSimulation", **common)
    me = simulate_fmu(str(build.plant_fmu), fmi_type="ModelExchange", solver="CVode",
                      relative_tolerance=1e-10, record_events=False, **common)
    assert len(cs) == len(me) == 201
    for x in xs:
        np.testing.assert_allclose(me[x], cs[x], rtol=0, atol=1e-6, err_msg=x)
    for w in ws:
        np.testing.assert_array_equal(me[w], cs[w], err_msg=w)
    # each channel changes at its own hold boundaries: 5 and 7 values over 0.2 s
    assert [np.unique(cs[w]).size for w in ws] == [5, 7]
    assert np.ptp(cs["x[1]"]) > 1e-3
