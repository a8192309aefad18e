"""The native (C) controller and plant FMUs.

References: the pure-Python closed loop :func:`tpsmc.simulate.simulate` and the
PythonFMU units in the same master (the native FMUs must reproduce
both to round-off), the library objects (:class:`tpsmc.runtime.control.AdaptiveSMC`,
:class:`tpsmc.design.tp.TPModel`) for single outputs, the variable tables of
:mod:`tpsmc.runtime.variables`, the FMI 2.0 rules checked by ``fmpy validate``,
and a C test host of our own (``tests/native_host/host.c``) that runs the FMUs
in a process without Python.

The behaviour both builds share -- start values, reproducible builds and the
content GUID, state save/restore, reset, every invalid-input case -- is tested
once for both in ``tests/test_fmu.py`` (the tests that take ``fmu_build``; the
native FMUs report a refused call with fmi2Error where the PythonFMU units, whose
binary passes no fmi2Error on from Python, return fmi2Fatal).  This file holds what only the native build
has.  Helpers and fixtures: ``tests/fmu_cases.py``, ``tests/conftest.py``.
"""

import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import hosts
import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from fmu_cases import (COLS, ERROR, NO_NATIVE, OUT, X, Instance, library, open_pair,
                       run_interleaved, run_loop, status_of, table)
from tpsmc.runtime import variables as fv
from tpsmc.export import native as nb
from tpsmc.export.common import controller_config, plant_config
from tpsmc.cosim.closed_loop import closed_loop
from tpsmc.export.model_description import read_fmu, write_fmu
from tpsmc.scenario import load_scenario

pytestmark = pytest.mark.skipif(not nb.native_available(), reason=NO_NATIVE)

SCENARIOS = ["fig12", "fig34", "fig56"]


# ---------------------------------------------------------------------------
# helpers (the builds: the session fixtures native_fmus / native_extracted of conftest.py)


def open_native_pair(native_extracted, name, cstart=None, pstart=None, tag=""):
    return open_pair(native_extracted, name, cstart, pstart, tag=tag, prefix="n")


# ---------------------------------------------------------------------------
# the closed loop: native vs the PythonFMU units vs the library


@pytest.mark.parametrize("name", SCENARIOS)
def test_closed_loop_native_matches_pythonfmu_and_library(native_fmus, built_fmus, scenario_run,
                                                          name):
    """Both builds in the same master (tpsmc.cosim.master, Gauss-Seidel) at the scenario's step."""
    T = 1.0
    sc = load_scenario(name)
    with closed_loop(native_fmus(name), sc) as cs:
        nat = table(cs.run(stop_time=T))
    with closed_loop(built_fmus(name), sc) as cs:
        py = table(cs.run(stop_time=T))
    ref = table(scenario_run(name, stop_time=T))
    assert nat.shape == ref.shape == (round(T / sc.step) + 1, len(COLS))
    np.testing.assert_allclose(nat, py, rtol=0, atol=1e-9)
    np.testing.assert_allclose(nat, ref, rtol=0, atol=1e-9)
    if name == "fig12":  # independent: sigma(0) = C (x(0) - xd(0)) = -7.35 (reaching phase)
        assert nat[0, COLS.index("sigma")] == pytest.approx(-7.35, abs=1e-12)
    else:               # integral surface: sigma(0) = 0
        assert nat[0, COLS.index("sigma")] == 0.0


PLANTS = Path(__file__).parent / "plants"


@pytest.mark.parametrize("name", ["fig12", "fig34", "fig56", "tora", "duffing",
                                  str(PLANTS / "scalar_scenario.toml"),
                                  str(PLANTS / "chain8_scenario.toml")])
def test_native_closed_loop_equals_the_library_bit_for_bit(tmp_path, name):
    """Every bundled scenario (and the 1- and 8-state test plants) over its whole horizon:
    the native FMUs in the master give the library's numbers exactly.  The library sums
    the control law term by term in index order, as model_controller.c does (numpy's @
    would go through BLAS, whose order and fused multiply-adds differ, docs/native.md)."""
    sc = load_scenario(name)
    design = sc.design()
    ref = sc.simulate(design=design)
    with closed_loop(nb.build_native(sc, tmp_path, design=design), sc, design=design) as cl:
        got = cl.run()
    assert ref.success and got.success and len(got.table) == sc.n_steps + 1
    for c in ref.table.dtype.names:
        np.testing.assert_array_equal(got.table[c], ref.table[c], err_msg=c)
    assert np.ptp(ref.table["u"]) > 0


@pytest.mark.parametrize("h", [5e-4, 2.5e-3])
def test_other_communication_steps_match_the_library(native_extracted, scenario_design, h):
    """h below and above the internal step (1 and 3 RK4 substeps: ceil(2.5))."""
    name, T = "fig56", 0.5
    sc = load_scenario(name)
    c, p = open_native_pair(native_extracted, name)
    got = run_loop(c, p, h, 0, round(T / h))
    ref = table(sc.simulate(h=h, stop_time=T, design=scenario_design(name)))
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
    c.close()
    p.close()


def test_outputs_and_tp_weights_match_the_library(native_extracted, scenario_design):
    """u, u_eq, u_as, sigma at single samples across the TP domain, its ends included
    (u_eq = -(sum_i w_i(p) K_i) x checks the C weight interpolation)."""
    name = "fig12"
    sc = load_scenario(name)
    ctrl = sc.controller(scenario_design(name))
    state = ctrl.initial_state()
    c = Instance(native_extracted(name)["controller"], "weights").init()
    lo, hi = sc.plant.lpv_domain[0]
    rng = np.random.default_rng(7)
    x1s = list(rng.uniform(lo, hi, 40)) + [lo, hi, 0.0, np.nextafter(hi, 10.0),
                                          np.nextafter(lo, -10.0)]
    xd = sc.reference(0.0)  # the FMU's internal reference at t = 0
    for x1 in x1s:
        x = np.array([x1, rng.normal(), rng.normal()])
        c.set(dict(zip(X, x)))
        got = c.get(OUT)
        want = ctrl.output(state, x, xd)
        assert got == pytest.approx(list(want), rel=0, abs=1e-14)
    # beyond the tolerance of the domain ends: an error, as TPModel.vertex_weights
    c.set({"x[1]": hi + 1e-9})
    assert status_of(c.get, ["u"]) == ERROR
    assert ("scheduling variable p1 = 3.000000001 is outside the domain [-3.0, 3.0] at x = "
            in c.errors()[-1])
    c.close()


# ---------------------------------------------------------------------------
# the FMUs as files: validation, interface, binary, reproducibility, sources


def test_same_interface_as_the_pythonfmu_units(native_fmus, built_fmus):
    """Names, value references, causality, variability, types, start values, units,
    model structure and default experiment: identical to the PythonFMU build, but for
    the native plant's Model Exchange interface: its state derivatives, appended."""
    nat, py = native_fmus("fig34"), built_fmus("fig34")
    for kind in ("controller", "plant"):
        a = read_model_description(getattr(nat, f"{kind}_fmu"))
        b = read_model_description(getattr(py, f"{kind}_fmu"))

        def rows(md):
            return [(v.name, v.valueReference, v.causality, v.variability, v.type, v.start,
                     v.unit, v.description) for v in md.modelVariables]

        extra = rows(a)[len(rows(b)):]
        assert rows(a)[:len(rows(b))] == rows(b)
        n = 3 if kind == "plant" else 0
        assert [r[:3] for r in extra] == [(f"der(x[{j}])", len(rows(b)) + j - 1, "local")
                                         for j in range(1, n + 1)]
        assert (a.modelExchange is not None) == (kind == "plant") and b.modelExchange is None
        for attr in ("outputs", "initialUnknowns"):
            assert [(u.variable.name, [d.name for d in u.dependencies or []])
                    for u in getattr(a, attr) if not u.variable.name.startswith("der(")] == \
                   [(u.variable.name, [d.name for d in u.dependencies or []])
                    for u in getattr(b, attr)]
        de_a, de_b = a.defaultExperiment, b.defaultExperiment
        assert (de_a.startTime, de_a.stopTime, de_a.stepSize) == \
               (de_b.startTime, de_b.stopTime, de_b.stepSize)
        assert a.coSimulation.modelIdentifier != b.coSimulation.modelIdentifier
        assert a.coSimulation.needsExecutionTool is False
        # the C sources are declared and shipped
        files = read_fmu(getattr(nat, f"{kind}_fmu"))
        srcs = a.buildConfigurations[0].sourceFileSets[0].sourceFiles
        assert srcs == nb.compiled_sources(kind)
        assert all(f"sources/{s}" in files for s in srcs)


def _needed(path):
    out = subprocess.run(["readelf", "-d", str(path)], capture_output=True, text=True, check=True)
    return sorted(re.findall(r"\(NEEDED\)\s+Shared library: \[([^\]]+)\]", out.stdout))


def test_binaries_link_only_libc_and_libm(native_extracted):
    if shutil.which("readelf") is None:
        pytest.skip("readelf (binutils) is not installed")
    for kind in ("controller", "plant"):
        udir, md = native_extracted("fig34")[kind]
        so = Path(udir) / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
        assert _needed(so) == ["libc.so.6", "libm.so.6"]
        # only the FMI functions are exported
        syms = subprocess.run(["nm", "-D", "--defined-only", str(so)], capture_output=True,
                              text=True, check=True).stdout.split()
        exported = [s for s in syms if s.startswith("fmi2") or s.startswith("model_")]
        assert exported and all(s.startswith("fmi2") for s in exported)
        # no global state: the writable sections hold only the C runtime's two words
        # (__dso_handle in .data, crtstuff's 'completed' flag in .bss)
        sections = subprocess.run(["readelf", "-S", "-W", str(so)], capture_output=True,
                                  text=True, check=True).stdout
        sizes = {m[0]: int(m[1], 16) for m in
                 re.findall(r"\]\s+(\.data|\.bss)\s+\S+\s+\S+\s+\S+\s+([0-9a-f]+)", sections)}
        assert sizes and sum(sizes.values()) <= 16, sizes


def test_sources_are_self_contained(native_fmus, tmp_path):
    """The FMU's sources/ compile on their own (no fmpy headers, no tpsmc): the
    documented gcc command."""
    res = native_fmus("fig34")
    for kind, path in (("controller", res.controller_fmu), ("plant", res.plant_fmu)):
        src = tmp_path / kind
        src.mkdir()
        for name, data in read_fmu(path).items():
            if name.startswith("sources/"):
                (src / name[len("sources/"):]).write_bytes(data)
        so = nb.compile_sources(src, kind, tmp_path / f"{kind}.so")
        assert so.stat().st_size > 0


def test_build_errors_name_the_problem(scenario_design, tmp_path):
    sc = load_scenario("fig34")
    design = scenario_design("fig34")
    data = nb.controller_design_data(design.model, sc.plant)
    table = fv.controller_variables(controller_config(sc, design))
    kw = dict(model_identifier="m", guid="{g}", design_data=data)
    import dataclasses
    renamed = tuple(dataclasses.replace(v, field="SMCParams.new") if v.name == "kbar" else v
                    for v in table)
    with pytest.raises(nb.NativeBuildError, match=r"variable 'kbar' \(field 'SMCParams.new'\) "
                                                  r"has no role in the native controller"):
        nb.generate_sources("controller", renamed, **kw)
    twice = tuple(dataclasses.replace(v, field="SMCParams.kbar") if v.name == "ref_omega" else v
                  for v in table)
    with pytest.raises(nb.NativeBuildError, match=r"variable 'ref_omega' \(field 'SMCParams.kbar'\) "
                                                  r"has the role CTRL_KBAR of another variable"):
        nb.generate_sources("controller", twice, **kw)
    with pytest.raises(nb.NativeBuildError, match=r"kind = 'observer' is not allowed"):
        nb.generate_sources("observer", table, **kw)
    ptable = fv.plant_variables(sc.plant, plant_config(sc))
    python_plant = dataclasses.replace(sc.plant, source="mypkg.plants:PLANT",
                                       reference="mypkg.plants:PLANT")
    with pytest.raises(nb.NativeBuildError, match=r"plant 'mypkg.plants:PLANT' is given as "
                                                  r"Python: it gets PythonFMU units only"):
        nb.generate_sources("plant", ptable, model_identifier="m", guid="{g}",
                            plant=python_plant)
    broken = tmp_path / "src"
    broken.mkdir()
    for name in nb.compiled_sources("plant"):
        (broken / name).write_text("this is not C;\n")
    with pytest.raises(nb.NativeBuildError, match=r"compiling the native plant FMU failed"):
        nb.compile_sources(broken, "plant", tmp_path / "x.so")


def test_build_fmus_is_native_when_available(scenario_design, tmp_path):
    from tpsmc.export import build_fmus
    design = scenario_design("fig34")
    res = build_fmus("fig34", tmp_path / "auto", design=design)
    assert res.kind == res.runtime == "native"
    md = read_model_description(res.controller_fmu)
    assert md.coSimulation.modelIdentifier == nb.CONTROLLER_IDENTIFIER
    assert res.design_json.is_file() and res.controller_fmu.name == "TPSMC_Controller.fmu"
    py = build_fmus("fig34", tmp_path / "py", kind="pythonfmu", design=design)
    assert py.kind == "pythonfmu" and py.runtime.startswith("_tpsmc_rt_")
    assert read_model_description(py.controller_fmu).coSimulation.modelIdentifier == \
        "TPSMC_Controller"


# ---------------------------------------------------------------------------
# many instances


def test_instances_are_independent_and_coexist_with_pythonfmu(native_extracted, extracted_fmus,
                                                             scenario_design):
    """Two native pairs with different parameters and a PythonFMU pair, interleaved in
    one process: each gives its own library result."""
    name, T = "fig34", 0.2
    design = scenario_design(name)
    h = load_scenario(name).step
    n = round(T / h)
    a = open_native_pair(native_extracted, name, {"kbar": 40.0}, {"w_seed": 3}, tag="a")
    b = open_native_pair(native_extracted, name, {"psi": 0.02}, {"d2": -0.4}, tag="b")
    py = open_pair(extracted_fmus, name, {"psi": 0.02}, {"d2": -0.4}, tag="py")
    rows = run_interleaved({"a": a, "b": b, "py": py}, h, n)
    np.testing.assert_allclose(rows["a"], library(
        name, design, T, smc={"kbar": 40.0}, plant={"w_seed": 3}), rtol=0, atol=1e-9)
    ref_b = library(name, design, T, smc={"psi": 0.02}, plant={"d2": -0.4})
    np.testing.assert_allclose(rows["b"], ref_b, rtol=0, atol=1e-9)
    np.testing.assert_allclose(rows["py"], rows["b"], rtol=0, atol=1e-9)
    for c, p in (a, b, py):
        c.close()
        p.close()


# ---------------------------------------------------------------------------
# an instance for another GUID


def test_wrong_guid_is_refused_with_a_message(native_extracted):
    from fmpy.fmi2 import FMU2Slave
    udir, md = native_extracted("fig34")["plant"]
    fmu = FMU2Slave(guid="{00000000-0000-0000-0000-000000000000}", unzipDirectory=udir,
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="guid")
    msgs = []
    from fmpy.fmi2 import defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(lambda env, inst, st, cat, msg: msgs.append(msg.decode()))
    cb.allocateMemory = defaultCallbacks.allocateMemory
    cb.freeMemory = defaultCallbacks.freeMemory
    with pytest.raises(Exception, match="Failed to instantiate model"):
        fmu.instantiate(callbacks=cb)
    assert any("does not match this binary's" in m for m in msgs), msgs
    fmu.freeLibrary()


def test_native_fmus_drop_into_the_ssp_export(native_fmus, built_fmus, scenario_design,
                                               tmp_path):
    """The same SSP export and FMPy's SSP simulator, with either build inside."""
    from tpsmc.cosim.ssp import export_closed_loop_ssp, simulate_closed_loop_ssp

    name, T = "fig12", 0.5
    sc = load_scenario(name)
    runs = {}
    for label, build in (("native", native_fmus(name)), ("pythonfmu", built_fmus(name))):
        path = export_closed_loop_ssp(build, sc, tmp_path / f"{label}.ssp",
                                      design=scenario_design(name))
        runs[label] = table(simulate_closed_loop_ssp(path, sc, stop_time=T))
    # FMPy's SSP loop records after each step: rows t_1 .. t_N
    assert runs["native"].shape == (round(T / sc.step), len(COLS))
    assert runs["native"][-1, 0] == pytest.approx(T, abs=1e-12)
    np.testing.assert_allclose(runs["native"], runs["pythonfmu"], rtol=0, atol=1e-9)


def test_a_study_runs_on_the_native_fmus(native_fmus, built_fmus, tmp_path):
    """tpsmc.sweep with [fmus] pointing at either build: the same rows."""
    from tpsmc.sweep import Study, run_study

    rows = {}
    for label, build in (("native", native_fmus("fig56")), ("pythonfmu", built_fmus("fig56"))):
        path = tmp_path / f"{label}.toml"
        path.write_text(f"""
[study]
name = "{label}"
scenario = "fig56"
stop_time = 0.05
step = 1e-3
[fmus]
controller = "{build.controller_fmu}"
plant = "{build.plant_fmu}"
[sampling]
method = "list"
[parameters]
"controller.kbar" = [0.01, 0.5, 2.0]
"plant.w_seed" = [1, 2, 3]
""")
        res = run_study(Study.from_toml(path), tmp_path / label, workers=0, progress=False,
                        plots=False, log=lambda m: None)
        assert res.counts()["ok"] == 3
        rows[label] = res.rows
    skip = {"elapsed", "sim_time", "worker", "message", "param_hash"}
    compared = 0
    for a, b in zip(rows["native"], rows["pythonfmu"]):
        for key, va in a.items():
            if key in skip or not isinstance(va, float):
                continue
            assert va == pytest.approx(b[key], rel=0, abs=1e-9, nan_ok=True), key
            compared += math.isfinite(va)
    assert compared >= 3 * 5  # metrics with values, not only NaNs


@pytest.mark.parametrize("name", ["fig12", "fig56"])
def test_container_fmu_of_native_components_runs_under_fmpy_simulate(native_fmus, scenario_run,
                                                                     tmp_path, name):
    """tpsmc.cosim.container around the native FMUs; the fmpy command line runs it."""
    from tpsmc.cosim.container import build_container
    from tpsmc.result import read_csv

    sc = load_scenario(name)
    fmu = build_container(native_fmus(name), sc, tmp_path / "closed_loop.fmu")
    assert validate_fmu(str(fmu)) == []
    T = 1.0
    out = tmp_path / "out.csv"
    proc = subprocess.run([sys.executable, "-m", "fmpy", "simulate", str(fmu), "--stop-time",
                           repr(T), "--output-interval", repr(sc.step), "--output-file",
                           str(out)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = read_csv(out)
    ref = scenario_run(name, stop_time=T).table
    assert len(got) == len(ref)
    names = {"x1": "plant.x[1]", "x2": "plant.x[2]", "x3": "plant.x[3]", "w": "plant.w",
             **{k: f"controller.{k}" for k in ("u", "u_eq", "u_as", "sigma", "k")}}
    np.testing.assert_allclose(got["time"], ref["time"], rtol=0, atol=1e-12)
    for col, cname in names.items():
        np.testing.assert_allclose(got[cname], ref[col], rtol=0, atol=1e-9, err_msg=col)


# ---------------------------------------------------------------------------
# a host process without Python: tests/native_host/host.c


@pytest.fixture(scope="module")
def host(tmp_path_factory):
    return hosts.compile_c_host("host.c", tmp_path_factory.mktemp("host") / "host")


def host_config(native_extracted, name, n_steps, *, extra=(), record_all=True):
    """The host's configuration text for the closed loop of scenario ``name``."""
    return hosts.host_config(native_extracted, name, n_steps, extra=extra,
                             record_all=record_all)[0]


def run_host(host, config_text, tmp_path, *, prefix=()):
    cfg = tmp_path / "loop.cfg"
    cfg.write_text(config_text)
    # an empty environment: nothing of Python's
    proc = subprocess.run([*prefix, str(host), str(cfg)], capture_output=True, text=True,
                          env={}, timeout=600)
    return proc


def test_host_without_python_runs_the_closed_loop(host, native_extracted, scenario_run,
                                                  tmp_path):
    n = 1000
    proc = run_host(host, host_config(native_extracted, "fig34", n,
                                      extra=["checkpoint 400", "reset"]), tmp_path)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert lines[0].split(",") == [f'"{c}"' for c in COLS]
    got = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
    ref = table(scenario_run("fig34", stop_time=n * 1e-3))
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
    assert "checkpoint replay: rows 400..1000 identical" in proc.stderr
    assert "reset replay: rows 0..1000 identical" in proc.stderr
    # the process had no Python: no libpython among the loaded objects
    loaded = [ln for ln in proc.stderr.splitlines() if ln.startswith("loaded: ")]
    assert any("TPSMC_Controller_native.so" in ln for ln in loaded)
    assert not any("python" in ln.lower() for ln in loaded), loaded
    assert not any("python" in lib.lower() for lib in _needed(host))


def test_host_reports_an_fmu_error_and_keeps_the_rows(host, native_extracted, tmp_path):
    """fig12 with x(0) far outside the TP domain: the controller refuses at t = 0."""
    vr = {v.name: v.valueReference for v in native_extracted("fig12")["plant"][1].modelVariables}
    cfg = host_config(native_extracted, "fig12", 20, extra=[f"set plant real {vr['x0[1]']} 7.0"])
    proc = run_host(host, cfg, tmp_path)
    assert proc.returncode == 1
    assert "scheduling variable p1 = 7.0 is outside the domain [-3.0, 3.0]" in proc.stderr
    assert "controller: fmi2GetReal failed with status 3 at t = 0" in proc.stderr


@pytest.mark.slow
def test_host_under_valgrind(host, native_extracted, tmp_path):
    if shutil.which("valgrind") is None:
        pytest.skip("valgrind is not installed")
    proc = run_host(host, host_config(native_extracted, "fig56", 200,
                                      extra=["checkpoint 100", "reset"]), tmp_path,
                    prefix=("valgrind", "--error-exitcode=99", "--leak-check=full",
                            "--errors-for-leak-kinds=definite,indirect", "-q"))
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert "rows 100..200 identical" in proc.stderr


# ---------------------------------------------------------------------------
# other platforms: rebuild from the shipped sources with fmpy compile


@pytest.mark.slow
def test_fmpy_compile_rebuilds_the_binary_from_the_sources(native_fmus, scenario_run, tmp_path):
    if shutil.which("cmake") is None:
        pytest.skip("cmake is not installed (fmpy compile needs it)")
    res = native_fmus("fig34")
    paths = {}
    for kind, path in (("controller", res.controller_fmu), ("plant", res.plant_fmu)):
        files = {k: v for k, v in read_fmu(path).items() if not k.startswith("binaries/")}
        dest = tmp_path / Path(path).name
        write_fmu(dest, files)  # the FMU without any binary
        proc = subprocess.run([sys.executable, "-m", "fmpy", "compile", str(dest)],
                              capture_output=True, text=True, timeout=600, cwd=tmp_path)
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
        ident = read_model_description(dest).coSimulation.modelIdentifier
        assert f"binaries/linux64/{ident}.so" in read_fmu(dest)
        paths[kind] = dest
    with closed_loop(paths, load_scenario("fig34")) as cs:
        got = table(cs.run(stop_time=0.5))
    np.testing.assert_allclose(got, table(scenario_run("fig34", stop_time=0.5)), rtol=0,
                               atol=1e-9)
