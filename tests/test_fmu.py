"""The controller and plant FMUs, driven through fmpy's FMU2Slave.

References: the pure-Python closed loop :func:`tpsmc.simulate.simulate` (same
sampled-data semantics, so the FMUs must reproduce it to round-off), the
library objects for changed parameters, and the FMI 2.0 rules checked by
``fmpy validate``.  The FMUs are built once per session (``built_fmus``).

The tests that take ``fmu_build`` hold both builds -- these PythonFMU units and
the native C units (``tests/test_native.py``) -- to the same
behaviour: they run once per build kind ("pythonfmu", "native"; the native kind
is skipped where no C compiler is available), with the statuses a build returns
for a refused call from ``fmu_cases.BUILD_KINDS``.  The helpers and case lists
are in ``tests/fmu_cases.py``.
"""

import json
import math
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from fmu_cases import (CASES, COLS, CONTROLLER_ERRORS, ERROR, X, Instance,
                       library, open_pair, run_interleaved, run_loop, status_of,
                       table)
from tpsmc.cli.build import main as build_main
from tpsmc.export.pythonfmu import NOTICE as PYTHONFMU_NOTICE
from tpsmc.export.model_description import content_guid, read_fmu
from tpsmc.runtime.units import ControllerUnit, surface_gain_range
from tpsmc.runtime.variables import controller_variables, plant_variables
from tpsmc.scenario import load_scenario
from tpsmc.simulate import simulate


# ---------------------------------------------------------------------------
# build and model description


@pytest.mark.parametrize("name", ["fig34", "fig12"])
def test_both_fmus_pass_fmpy_validate(fmu_build, name):
    """Every kind of unit: PythonFMU, native FMI 2.0 and native FMI 3.0."""
    res = fmu_build.fmus(name)
    for path in (res.controller_fmu, res.plant_fmu):
        assert validate_fmu(str(path)) == [], path


def test_model_description_follows_the_variable_tables(built_fmus, extracted_fmus):
    res = built_fmus("fig34")
    sc = load_scenario("fig34")
    fm = extracted_fmus("fig34")
    cfg = json.loads(read_fmu(res.controller_fmu)["resources/tpsmc_controller.json"])
    pcfg = json.loads(read_fmu(res.plant_fmu)["resources/tpsmc_plant.json"])
    for (udir, md), table_ in ((fm["controller"], controller_variables(cfg)),
                               (fm["plant"], plant_variables(sc.plant, pcfg))):
        got = [(v.name, v.valueReference, v.causality, v.variability, v.type, v.unit,
                v.description) for v in md.modelVariables]
        want = [(v.name, v.vr, v.causality, v.variability, v.type, v.unit or None,
                 v.description) for v in table_]
        assert got == want
        for v, t in zip(md.modelVariables, table_):
            if t.start is not None:  # exact start values (repr of the float)
                assert type(t.start)(v.start) == t.start, v.name
        de = md.defaultExperiment
        assert (float(de.startTime), float(de.stopTime), float(de.stepSize)) == (
            0.0, sc.stop_time, sc.step)
        assert all(v.unit or v.type != "Real" for v in md.modelVariables)
    cmd, pmd = fm["controller"][1], fm["plant"][1]
    # baked design: gains and constants of the scenario's design step
    design = sc.design()
    vmap = {v.name: v for v in cmd.modelVariables}
    for i in range(design.model.n_vertices):
        for j in range(3):
            assert float(vmap[f"K[{i + 1},{j + 1}]"].start) == design.pdc.K[i, 0, j]
    assert [float(vmap[f"C[{j}]"].start) for j in (1, 2, 3)] == list(sc.smc.C)
    assert int(vmap["surface"].start) == 1 and int(vmap["adaptation"].start) == 1
    # output dependencies: plant x has no direct feedthrough, controller u depends on x, xd
    deps = {o.variable.name: sorted(d.name for d in o.dependencies) for o in pmd.outputs}
    assert deps == {"x[1]": [], "x[2]": [], "x[3]": [], "w": []}
    deps = {o.variable.name: sorted(d.name for d in o.dependencies) for o in cmd.outputs}
    assert deps["u"] == sorted(X + ["xd[1]", "xd[2]", "xd[3]"])
    assert deps["u_eq"] == X and deps["k"] == []
    assert cmd.coSimulation.canGetAndSetFMUstate and cmd.coSimulation.canSerializeFMUstate


# per build: the scenario rebuilt, and a start-value change that must change the
# controller's GUID (and not the plant's)
REBUILDS = {"pythonfmu": ("fig12", {"controller.kbar": 2.5}),
            "native": ("fig34", {"controller.psi": 0.01}),
            "native3": ("fig34", {"controller.psi": 0.01})}


def guid_hash_inputs(kind, files, guid):
    """``(model description, other files)`` that the GUID of an FMU is the hash of: both
    written with an empty GUID -- the PythonFMU build hashes all its other files, the
    native build its sources (its binary embeds the GUID, so it is made from them)."""
    md = files["modelDescription.xml"].decode()
    attr = "instantiationToken" if kind == "native3" else "guid"
    assert f'{attr}="{guid}"' in md
    blank = md.replace(f'{attr}="{guid}"', f'{attr}=""').encode()
    if kind == "pythonfmu":
        return blank, {k: v for k, v in files.items() if k != "modelDescription.xml"}
    assert blank == files["modelDescription.xml"].replace(guid.encode(), b"")
    return blank, {k: v.replace(guid.encode(), b"") for k, v in files.items()
                   if k.startswith("sources/")}


def test_build_is_reproducible_and_the_guid_follows_the_content(fmu_build, scenario_design,
                                                                tmp_path, capsys):
    name, change = REBUILDS[fmu_build.name]
    first = fmu_build.fmus(name)
    assert build_main(["--scenario", name, fmu_build.kind.cli_flag, *fmu_build.kind.cli_extra,
                        "--out", str(tmp_path / "again")]) == 0
    printed = capsys.readouterr().out
    # what the PythonFMU units cannot report is said at build time (docs/fmus.md)
    assert (PYTHONFMU_NOTICE in printed) == (fmu_build.name == "pythonfmu")
    for path in (first.controller_fmu, first.plant_fmu, first.design_json):
        again = tmp_path / "again" / path.name
        assert str(again) in printed
        assert again.read_bytes() == path.read_bytes(), path.name
    assert read_model_description(tmp_path / "again" / first.controller_fmu.name).guid == \
        first.controller_guid
    # the GUID is the hash of the content (model description without GUID + files)
    for fmu, guid in ((first.controller_fmu, first.controller_guid),
                      (first.plant_fmu, first.plant_guid)):
        files = read_fmu(fmu)
        assert content_guid(*guid_hash_inputs(fmu_build.name, files, guid)) == guid, fmu.name
        if fmu_build.kind.native:
            assert guid.encode() in files["sources/model_config.h"]
    # a different start value gives a different GUID
    sc = load_scenario(name).with_overrides(change)
    other = fmu_build.kind.builder(sc, tmp_path / "other", design=scenario_design(name))
    assert other.controller_guid != first.controller_guid
    if fmu_build.kind.native:
        assert other.runtime == first.runtime == "native"
    if other.runtime == first.runtime:  # (PythonFMU: unless a source file changed in between)
        assert other.plant_guid == first.plant_guid


def test_cli_errors_and_help(capsys):
    assert build_main(["--scenario", "nope"]) == 2
    err = capsys.readouterr().err
    assert "nope" in err and "fig34" in err
    with pytest.raises(SystemExit) as exc:
        build_main(["--help"])
    assert exc.value.code == 0
    assert "--scenario" in capsys.readouterr().out


# ---------------------------------------------------------------------------
# closed loop against the library


@pytest.mark.parametrize("name,T", [("fig34", 1.0), ("fig12", 1.0)])
def test_closed_loop_matches_simulate(extracted_fmus, scenario_run, name, T):
    c, p = open_pair(extracted_fmus, name)
    h = load_scenario(name).step
    got = run_loop(c, p, h, 0, round(T / h))
    ref = table(scenario_run(name, stop_time=T))
    assert got.shape == ref.shape
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
    if name == "fig12":  # independent check: sigma(0) = C (x(0) - xd(0)) = -7.35
        assert got[0, COLS.index("sigma")] == pytest.approx(-7.35, abs=1e-12)
    else:               # integral surface: sigma(0) = 0
        assert got[0, COLS.index("sigma")] == 0.0
    assert not c.errors() and not p.errors()
    c.close()
    p.close()


@pytest.mark.parametrize("label,cstart,pstart,change", CASES, ids=[c[0] for c in CASES])
def test_start_values_change_the_result_as_the_library_predicts(
        fmu_build, scenario_design, scenario_run, label, cstart, pstart, change):
    name, T = "fig34", 0.3
    design = scenario_design(name)
    if change == "K":
        K = design.pdc.K.copy()
        K[0, 0, 1] = 3.0
        change = {"K": K}
    c, p = fmu_build.open_pair(name, cstart, pstart)
    h = load_scenario(name).step
    got = run_loop(c, p, h, 0, round(T / h))
    ref = library(name, design, T, **change)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
    base = table(scenario_run(name, stop_time=T))
    assert np.abs(got - base).max() > 1e-6  # the parameter did change the run
    c.close()
    p.close()


def test_internal_reference_adds_to_the_xd_input(extracted_fmus, scenario_design):
    """fig34 (integral surface) as the conventional TPASMC tracking the paper's xd,
    given once through ref_* and once through the xd inputs."""
    name, T = "fig34", 0.2
    sc = load_scenario(name)
    h = sc.step
    conv = {"surface": 0, "ref_sin[1]": 1.0, "ref_cos[2]": 1.0, "ref_sin[3]": -1.0}
    c, p = open_pair(extracted_fmus, name, conv)
    got = run_loop(c, p, h, 0, round(T / h))
    from tpsmc.runtime.reference import HarmonicReference
    xd = HarmonicReference(sin=(1, 0, -1), cos=(0, 1, 0))
    ctrl = sc.controller(scenario_design(name)).with_params(sc.smc.replace(surface="conventional"))
    ref = table(simulate(sc.plant, sc.plant_params, ctrl, stop_time=T, h=h, reference=xd))
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
    # the same through the inputs (internal reference zero)
    c2, p2 = open_pair(extracted_fmus, name, {"surface": 0}, tag="b")
    rows = []
    for k in range(round(T / h) + 1):
        t = k * h
        c2.set(dict(zip(["xd[1]", "xd[2]", "xd[3]"], xd(t))))
        rows.append(run_loop(c2, p2, h, k, k)[0])
        if k < round(T / h):
            assert c2.step(t, h) == 0 and p2.step(t, h) == 0
    np.testing.assert_allclose(np.array(rows), ref, rtol=0, atol=1e-12)
    for inst in (c, p, c2, p2):
        inst.close()


# ---------------------------------------------------------------------------
# self-contained, coexisting


_ISOLATED = textwrap.dedent("""
    import json, sys
    site, ctrl_path, plant_path, n, h = sys.argv[1:6]
    sys.path.insert(0, site)
    for name in ("tpsmc", "plant_models", "pythonfmu", "scipy"):
        try:
            __import__(name)
        except ImportError:
            pass
        else:
            raise SystemExit(f"{name} is importable in the isolated environment")
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    units = []
    for path, inst in ((ctrl_path, "c"), (plant_path, "p")):
        md = read_model_description(path)
        s = FMU2Slave(guid=md.guid, unzipDirectory=extract(path),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=inst)
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        units.append((s, {v.name: v.valueReference for v in md.modelVariables}))
    (c, cv), (p, pv) = units
    X = [pv[f"x[{j}]"] for j in (1, 2, 3)] + [pv["w"]]
    CX = [cv[f"x[{j}]"] for j in (1, 2, 3)]
    CO = [cv[k] for k in ("u", "u_eq", "u_as", "sigma", "k")]
    rows = []
    n, h = int(n), float(h)
    for k in range(n + 1):
        t = k * h
        xw = p.getReal(X)
        c.setReal(CX, xw[:3])
        out = c.getReal(CO)
        p.setReal([pv["u"]], [out[0]])
        rows.append([t] + xw[:3] + out + [xw[3]])
        if k < n:
            c.doStep(t, h)
            p.doStep(t, h)
    mods = sorted(m for m in sys.modules if m.startswith(("_tpsmc_rt_", "tpsmc")))
    print(json.dumps({"rows": rows, "modules": mods}))
""")


def test_fmus_run_where_tpsmc_cannot_be_imported(built_fmus, scenario_run, tmp_path):
    """A fresh interpreter (-I -S) that sees only numpy and fmpy (+ its dependencies)."""
    import attr
    import fmpy
    import lxml
    import numpy

    site = tmp_path / "site"
    site.mkdir()
    for mod in (numpy, fmpy, lxml, attr):
        src = Path(mod.__file__).parent
        os.symlink(src, site / src.name)
    for extra in ("numpy.libs", "attrs"):
        src = Path(numpy.__file__).parent.parent / extra
        if src.exists():
            os.symlink(src, site / extra)
    script = tmp_path / "isolated.py"
    script.write_text(_ISOLATED)
    res = built_fmus("fig34")
    n, h = 200, 1e-3
    proc = subprocess.run(
        [sys.executable, "-I", "-S", str(script), str(site), str(res.controller_fmu),
         str(res.plant_fmu), str(n), repr(h)],
        capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout)
    assert "tpsmc" not in out["modules"]
    assert out["modules"] and all(m.startswith(res.runtime) or m.startswith("tpsmc_")
                                  for m in out["modules"])
    ref = table(scenario_run("fig34", stop_time=n * h))
    np.testing.assert_allclose(np.array(out["rows"]), ref, rtol=0, atol=1e-9)


def test_fmus_import_their_own_bundled_runtime(built_fmus, extracted_fmus):
    """In a process where tpsmc is installed, the FMUs neither shadow it nor use it."""
    import tpsmc
    import tpsmc.runtime.control

    c, p = open_pair(extracted_fmus, "fig34")
    rt = sys.modules[built_fmus("fig34").runtime]
    assert rt.control is not tpsmc.runtime.control
    assert rt.control.AdaptiveSMC is not tpsmc.runtime.control.AdaptiveSMC
    here = Path(rt.__file__).resolve()
    assert here.name == "__init__.py" and here.parent.parent.name == "resources"
    assert Path(tpsmc.__file__).resolve().parent not in here.parents
    assert sys.modules["tpsmc"] is tpsmc and Path(tpsmc.__file__).resolve().parent.name == "tpsmc"
    # PythonFMU adds the resources folder to sys.path per instance; the FMUs keep one entry
    more = [Instance(extracted_fmus("fig34")["controller"], f"more{i}") for i in range(3)]
    res_dir = str(Path(extracted_fmus("fig34")["controller"][0]) / "resources")
    assert sys.path.count(res_dir) == 1
    # the exit guard against PythonFMU's double release at process exit is registered
    so = Path(extracted_fmus("fig34")["controller"][0]) / "binaries" / "linux64" / \
        "TPSMC_Controller.so"
    assert os.path.realpath(so) in rt.exit_guard._GUARDED
    for u in more + [c, p]:
        u.close()


def test_two_instances_with_different_parameters_are_independent(extracted_fmus, scenario_design):
    name, T = "fig34", 0.2
    design = scenario_design(name)
    h = load_scenario(name).step
    n = round(T / h)
    a = open_pair(extracted_fmus, name, {"kbar": 40.0}, {"w_seed": 3}, tag="a")
    b = open_pair(extracted_fmus, name, {"psi": 0.02}, {"d2": -0.4}, tag="b")
    rows = run_interleaved({"a": a, "b": b}, h, n)  # one step of each in turn
    np.testing.assert_allclose(rows["a"], library(
        name, design, T, smc={"kbar": 40.0}, plant={"w_seed": 3}), rtol=0, atol=1e-9)
    np.testing.assert_allclose(rows["b"], library(
        name, design, T, smc={"psi": 0.02}, plant={"d2": -0.4}), rtol=0, atol=1e-9)
    for c, p in (a, b):
        c.close()
        p.close()


# ---------------------------------------------------------------------------
# state, reset


def test_state_save_restore_and_serialize(fmu_build):
    name = "fig34"
    h = load_scenario(name).step
    ks, ke = 500, 750  # save at t = 0.5 s, run on to 0.75 s
    c, p = fmu_build.open_pair(name)
    run_loop(c, p, h, 0, ks - 1)
    assert c.step((ks - 1) * h, h) == 0 and p.step((ks - 1) * h, h) == 0
    states = [u.fmu.getFMUstate() for u in (c, p)]
    blobs = [u.fmu.serializeFMUstate(s) for u, s in zip((c, p), states)]
    first = run_loop(c, p, h, ks, ke)
    for u, s in zip((c, p), states):
        u.fmu.setFMUstate(s)
    again = run_loop(c, p, h, ks, ke)
    np.testing.assert_array_equal(again, first)
    # the serialized states, restored into fresh instances, continue identically
    c2, p2 = fmu_build.open_pair(name, tag="fresh")
    for u, blob in zip((c2, p2), blobs):
        u.fmu.setFMUstate(u.fmu.deSerializeFMUstate(blob))
    np.testing.assert_array_equal(run_loop(c2, p2, h, ks, ke), first)
    if fmu_build.name == "pythonfmu":  # the PythonFMU state is JSON
        saved = json.loads(blobs[0])
        assert saved["controller_state"]["n_steps"] == ks and saved["controller_state"]["k"] > 2.0
        assert json.loads(blobs[1])["x"] == first[0, 1:4].tolist()
    else:  # a native state of another FMU, or other bytes, is refused with a message
        assert status_of(c2.fmu.deSerializeFMUstate, blobs[1]) == ERROR
        # the plant's state has another size than the controller's: refused on the size
        assert (f"DeSerializeFMUstate: {len(blobs[1])} bytes given, a state of this FMU "
                f"has {len(blobs[0])}").lower() in c2.errors()[-1].lower()
        garbage = bytes(len(blobs[0]))
        assert status_of(c2.fmu.deSerializeFMUstate, garbage) == ERROR
        assert "the bytes are not a state of this FMU" in c2.errors()[-1]
    for u, s in zip((c, p), states):
        u.fmu.freeFMUstate(s)
    for u in (c, p, c2, p2):
        u.close()


def test_reset_returns_to_the_initial_state(fmu_build, scenario_run):
    name, T = "fig34", 0.1
    h = load_scenario(name).step
    n = round(T / h)
    c, p = fmu_build.open_pair(name)
    c.set({"kbar": 80.0, "psi": 0.5})
    p.set({"d1": 0.01})
    run_loop(c, p, h, 0, n)
    for u in (c, p):
        u.fmu.reset()
        u.init()
    sc = load_scenario(name)
    # start values again
    assert c.get(["kbar", "psi"]) == [sc.smc.kbar, sc.smc.psi] == [sc.smc.kbar, 0.005]
    assert p.get(["d1"]) == [sc.plant_params.d1] == [0.3]
    np.testing.assert_allclose(run_loop(c, p, h, 0, n), table(scenario_run(name, stop_time=T)),
                               rtol=0, atol=1e-9)
    c.close()
    p.close()


# ---------------------------------------------------------------------------
# invalid input: a refused call (fmi2Fatal from the PythonFMU units, fmi2Error from the
# native FMUs), a logged message, the unit unchanged (a host may carry on; after fmi2Fatal
# FMI 2.0 lets it call nothing more, but the PythonFMU units stay usable)


@pytest.mark.parametrize("label,bad,pattern", CONTROLLER_ERRORS,
                         ids=[c[0] for c in CONTROLLER_ERRORS])
def test_invalid_controller_parameters_are_reported_and_refused(fmu_build, label, bad,
                                                                pattern):
    kind = fmu_build.kind
    c = fmu_build.uninitialized("fig34", "controller", "bad")
    c.fmu.setupExperiment(startTime=0.0)
    c.fmu.enterInitializationMode()
    c.set(bad)
    assert status_of(c.fmu.exitInitializationMode) == kind.invalid_at_init
    assert any(re.search(pattern, m) for m in c.errors()), c.log
    fmu_build.assert_outputs_refused(c, ["u", "sigma"])  # outputs: NaN or an error
    assert re.search(pattern, c.errors()[-1])              # with the message
    assert c.step(0.0, 1e-3) == kind.refused_step
    if kind.leaves_init_when_invalid:  # initialized: the step is refused for the parameters
        assert any("refused" in m and re.search(pattern, m) for m in c.errors())
    else:                              # still in initialization mode
        assert "refused: do_step before exit_initialization_mode" in c.errors()[-1]
    fmu_build.assert_fatal_only_for_refusals(c, pattern)
    # the host carries on: after a reset the start values work again
    c.fmu.reset()
    c.init()
    assert c.step(0.0, 1e-3) == 0 and math.isfinite(c.get(["u"])[0])
    c.close()


def test_invalid_tunable_values_mid_run_and_recovery(fmu_build):
    kind = fmu_build.kind
    c, p = fmu_build.open_pair("fig34")
    h = 1e-3
    run_loop(c, p, h, 0, 10)
    c.set({"K[1,2]": math.nan})
    assert c.step(10 * h, h) == kind.refused_step
    assert any("K[1,2] = nan" in m for m in c.errors())
    assert "refused: cannot step while the parameters are invalid" in c.errors()[-1]
    fmu_build.assert_outputs_refused(c, ["u"])
    c.set({"K[1,2]": 1.5})
    assert c.step(10 * h, h) == 0  # same communication point: nothing was advanced
    c.set({"psi": -0.5})
    assert c.step(11 * h, h) == kind.refused_step
    assert "psi must be finite and >= 0, got -0.5" in c.errors()[-1]
    c.set({"psi": 0.005})
    assert c.step(11 * h, h) == 0
    p.set({"w_amplitude": -1.0})
    assert p.step(10 * h, h) == kind.refused_step
    assert any("w_amplitude must be >= 0, got -1.0" in m for m in p.errors())
    p.set({"w_amplitude": 0.05})
    assert p.step(10 * h, h) == 0
    # a fixed parameter cannot change after initialization; an output cannot be set
    vr = c.vars["C[1]"].valueReference
    assert status_of(c.fmu.setReal, [vr], [9.0]) == kind.refused_setter
    assert c.get(["C[1]"]) == [5.0]
    # (the FMI 3.0 array layout sets the array C as a whole: there the refusal names C,
    # tests/test_fmi3.py)
    assert "C[1] is a fixed parameter" in c.errors()[-1]
    assert status_of(c.fmu.setReal, [c.vars["u"].valueReference], [1.0]) == kind.refused_setter
    assert "u is an output and cannot be set" in c.errors()[-1]
    if kind.native:
        assert status_of(c.fmu.setReal, [999], [1.0]) == ERROR
        label = "Float64" if kind.fmi_version == 3 else "Real"
        assert f"unknown {label} value reference 999" in c.errors()[-1]
    c.close()
    p.close()


def test_bad_communication_points_and_step_sizes(fmu_build):
    kind = fmu_build.kind
    c, p = fmu_build.open_pair("fig34")
    h = 1e-3
    run_loop(c, p, h, 0, 3)
    for u in (c, p):
        for t, hh, pattern in ((3 * h, 0.0, "h = 0.0 s is not allowed"),
                               (3 * h, -h, "h = -0.001 s is not allowed"),
                               (3 * h, math.nan, "h = nan s is not allowed"),
                               (5 * h, h, "does not continue the last step: expected t = 0.003")):
            assert u.step(t, hh) == kind.refused_step
            assert pattern in u.errors()[-1], u.errors()
    # the loop carries on where it was
    rows = run_loop(c, p, h, 3, 6)
    assert np.all(np.isfinite(rows))
    for u in (c, p):
        fmu_build.assert_fatal_only_for_refusals(u, "not allowed|does not continue")
    c.close()
    p.close()
    # a step before initialization ends, and past a stop time given to setupExperiment
    q = fmu_build.uninitialized("fig34", "plant", "early")
    assert q.step(0.0, h) == kind.refused_step
    assert "do_step before exit_initialization_mode" in q.errors()[-1]
    q.fmu.setupExperiment(startTime=0.0, stopTime=2 * h)
    q.fmu.enterInitializationMode()
    q.fmu.exitInitializationMode()
    assert q.step(0.0, h) == 0 and q.step(h, h) == 0
    assert q.step(2 * h, h) == kind.refused_step
    call = "fmi3EnterInitializationMode" if kind.fmi_version == 3 else "fmi2SetupExperiment"
    assert q.errors()[-1] == ("plant: do_step(t = 0.002 s, h = 0.001 s) refused: the step "
                              f"ends past the stop time 0.002 s of {call}")
    q.close()


# what a step that makes the plant state non-finite reports, besides the kept state
DIVERGED = {"pythonfmu": ["failed, the plant diverged"],
            "native3": ["plant state became non-finite",
                        "the plant state is kept at [0.0, 0.0, -0.35]"],
            "native": ["plant state became non-finite",
                       "the plant state is kept at [0.0, 0.0, -0.35]"]}


def test_plant_divergence_and_bad_inputs_are_reported(fmu_build):
    kind = fmu_build.kind
    p = fmu_build.instance("fig34", "plant", "div")
    h = 1e-3
    p.set({"u": math.nan})
    assert p.step(0.0, h) == kind.refused_step and "input u = nan is not finite" in p.errors()[-1]
    p.set({"u": 1e308})  # (3 + cos x1) u overflows: the state becomes non-finite
    assert p.step(0.0, h) == kind.refused_step
    assert "state is kept at [0.0, 0.0, -0.35]" in p.errors()[-1]
    for text in DIVERGED[fmu_build.name]:
        assert text in p.errors()[-1]
    # the typed cause: logged in the category of a diverging loop, the bad input was not
    assert p.diverged() == [p.errors()[-1]]
    assert p.get(X) == [0.0, 0.0, -0.35]  # the state is kept, never NaN
    p.set({"u": 0.0})
    assert p.step(0.0, h) == 0
    p.close()
    # invalid plant parameters
    for bad, text in (({"w_hold": 0.0}, "w_hold must be > 0 s"),
                      ({"internal_step": -1e-3}, "internal_step must be > 0 s"),
                      ({"x0[2]": math.inf}, "parameter x0[2] = inf is not allowed")):
        q = fmu_build.uninitialized("fig34", "plant", "badp")
        q.fmu.setupExperiment(startTime=0.0)
        q.fmu.enterInitializationMode()
        q.set(bad)
        assert status_of(q.fmu.exitInitializationMode) == kind.invalid_at_init
        assert q.step(0.0, h) == kind.refused_step
        assert any(text in m for m in q.errors()), q.log
        if kind.leaves_init_when_invalid:
            q.close()
        else:
            q.fmu.freeInstance()


def test_controller_outside_the_tp_domain_and_bad_inputs_are_reported(fmu_build):
    kind = fmu_build.kind
    c = fmu_build.instance("fig34", "controller", "dom")
    c.set({"x[1]": 5.0})
    assert status_of(c.get, ["u"]) == kind.refused_read
    assert "outside the domain" in c.errors()[-1]
    assert c.step(0.0, 1e-3) == kind.refused_step
    c.set({"x[1]": 0.5, "xd[2]": math.inf})
    assert c.step(0.0, 1e-3) == kind.refused_step
    assert "input xd[2] = inf is not finite" in c.errors()[-1]
    c.set({"xd[2]": 0.0})
    assert c.step(0.0, 1e-3) == 0
    c.close()


# ---------------------------------------------------------------------------
# library-level pieces


def test_surface_gain_range_is_exact_on_the_grid(scenario_design):
    model = scenario_design("fig34").model
    # B_i = [0, 0, 3] on both vertices: C B(p) = 3 C[3] everywhere
    assert surface_gain_range(model, [5.0, 8.0, 3.0]) == pytest.approx((9.0, 9.0), abs=1e-12)
    assert surface_gain_range(model, [1.0, 1.0, -2.0]) == pytest.approx((-6.0, -6.0), abs=1e-12)
    assert surface_gain_range(model, [1.0, 0.0, 0.0]) == (0.0, 0.0)
    with pytest.raises(ValueError, match="C must have n = 3 entries"):
        surface_gain_range(model, [1.0, 2.0])


def test_unit_reports_instead_of_raising(built_fmus):
    entries = read_fmu(built_fmus("fig34").controller_fmu)
    cfg = json.loads(entries["resources/tpsmc_controller.json"])
    unit = ControllerUnit(cfg, load_scenario("fig34").plant)
    unit.setup_experiment(0.0)
    unit.enter_initialization_mode()
    assert unit.set_value("psi", -2.0)
    assert not unit.exit_initialization_mode()
    msgs = unit.drain_messages()
    assert [m.status for m in msgs] == ["error"]
    assert "psi must be finite and >= 0, got -2.0" in msgs[0].text
    assert not unit.do_step(0.0, 1e-3)
    assert not unit.set_value("u", 1.0)
    assert "u is an output and cannot be set" in unit.drain_messages()[-1].text
    assert not unit.set_state({"format": "something else"})
    assert unit.drain_messages()[-1].text == (
        "controller: set_state: not a state of the controller FMU: format 'something else', "
        "not 'tpsmc-controller-state'")


def test_plant_table_rejects_a_seed_outside_the_fmi_integer_range():
    sc = load_scenario("fig34")
    with pytest.raises(ValueError, match=r"w_seed = 4294967296 must be an integer in the 32-bit"):
        plant_variables(sc.plant, {"params": {"w_seed": 2**32}})


def test_closed_loop_wiring_follows_the_tables(built_fmus):
    """The connections and records of the closed loop join variables the tables declare:
    plant state outputs to controller state inputs (same field, same index), the control
    output to the plant input, and every recorded name is an output."""
    from tpsmc.runtime.variables import closed_loop_wiring
    res = built_fmus("fig12")
    tables = {"controller": {v.name: v for v in res.controller_table},
              "plant": {v.name: v for v in res.plant_table}}

    def var(full):
        inst, name = full.split(".", 1)
        return tables[inst][name]

    wiring = closed_loop_wiring(3)
    assert len(wiring.connections) == 4
    for src, dst in wiring.connections:
        s, d = var(src), var(dst)
        assert (s.causality, d.causality) == ("output", "input"), (src, dst)
        if d.field == "x":
            assert (s.field, s.index) == ("x", d.index)
        else:
            assert (s.field, d.field) == ("ControlOutput.u", "u")
    assert list(wiring.record)[:3] == ["x1", "x2", "x3"]
    assert all(var(full).causality == "output" for full in wiring.outputs)
