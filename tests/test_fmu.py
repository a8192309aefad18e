"""The controller and plant FMUs (issue 4), driven through fmpy's FMU2Slave.

References: the pure-Python closed loop :func:`tpsmc.simulate.simulate` (same
sampled-data semantics, so the FMUs must reproduce it to round-off), the
library objects for changed parameters, and the FMI 2.0 rules checked by
``fmpy validate``.  The FMUs are built once per session (``built_fmus``).
"""

import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, defaultCallbacks, fmi2CallbackFunctions,
                       fmi2CallbackLoggerTYPE)
from fmpy.validation import validate_fmu

from tpsmc import build as tbuild
from tpsmc.fmi_md import content_guid, read_fmu
from tpsmc.fmu_runtime import ControllerUnit, surface_gain_range
from tpsmc.fmu_variables import controller_variables, plant_variables
from tpsmc.scenario import load_scenario
from tpsmc.simulate import simulate

COLS = ["time", "x1", "x2", "x3", "u", "u_eq", "u_as", "sigma", "k", "w"]
DISCARD, ERROR, FATAL = 2, 3, 4


# ---------------------------------------------------------------------------
# helpers


class Instance:
    """An FMU2Slave with a message-capturing logger and name-based access."""

    def __init__(self, unpacked, name):
        udir, md = unpacked
        self.md = md
        self.vars = {v.name: v for v in md.modelVariables}
        self.log = []
        self._cb = fmi2CallbackFunctions()
        self._cb.logger = fmi2CallbackLoggerTYPE(self._logger)
        self._cb.allocateMemory = defaultCallbacks.allocateMemory
        self._cb.freeMemory = defaultCallbacks.freeMemory
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=udir,
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate(callbacks=self._cb, loggingOn=True)

    def _logger(self, env, instance, status, category, message):
        self.log.append((status, (category or b"").decode(), message.decode()))

    def errors(self):
        return [m for s, c, m in self.log if s == ERROR and c == "logStatusError"]

    def init(self, start=None, t0=0.0):
        self.fmu.setupExperiment(startTime=t0)
        self.fmu.enterInitializationMode()
        self.set(start or {})
        self.fmu.exitInitializationMode()
        return self

    def set(self, values):
        for name, value in values.items():
            v = self.vars[name]
            if v.type == "Integer":
                self.fmu.setInteger([v.valueReference], [int(value)])
            else:
                self.fmu.setReal([v.valueReference], [float(value)])

    def get(self, names):
        out = []
        for name in names:
            v = self.vars[name]
            if v.type == "Integer":
                out.append(self.fmu.getInteger([v.valueReference])[0])
            else:
                out.append(self.fmu.getReal([v.valueReference])[0])
        return out

    def step(self, t, h):
        """doStep; the FMI status (0 = OK)."""
        try:
            self.fmu.doStep(t, h)
        except FMICallException as exc:
            return exc.status
        return 0

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


X = ["x[1]", "x[2]", "x[3]"]
OUT = ["u", "u_eq", "u_as", "sigma", "k"]


def run_loop(ctrl, plant, h, k_start, k_end):
    """Gauss-Seidel loop: plant outputs -> controller inputs -> u -> plant, then both
    doStep.  Rows (k_start..k_end) in the columns of COLS."""
    rows = []
    for k in range(k_start, k_end + 1):
        t = k * h
        xw = plant.get(X + ["w"])
        ctrl.set(dict(zip(X, xw[:3])))
        out = ctrl.get(OUT)
        plant.set({"u": out[0]})
        rows.append([t] + xw[:3] + out + [xw[3]])
        if k < k_end:
            assert ctrl.step(t, h) == 0, ctrl.log
            assert plant.step(t, h) == 0, plant.log
    return np.array(rows)


def table(result):
    assert result.success, result.message
    return np.column_stack([result.table[c] for c in COLS])


def open_pair(extracted_fmus, name, cstart=None, pstart=None, tag=""):
    fm = extracted_fmus(name)
    c = Instance(fm["controller"], f"ctrl{tag}").init(cstart)
    p = Instance(fm["plant"], f"plant{tag}").init(pstart)
    return c, p


def library(name, design, T, *, smc=None, K=None, plant=None):
    """``simulate`` of scenario ``name`` with changed SMC constants, gains or plant params."""
    sc = load_scenario(name)
    ctrl = sc.controller(design)
    if smc:
        ctrl = ctrl.with_params(sc.smc.replace(**smc))
    if K is not None:
        ctrl = ctrl.with_gains(K)
    params = sc.plant.with_params(sc.plant_params, **(plant or {}))
    return table(simulate(sc.plant, params, ctrl, stop_time=T, h=sc.step, reference=sc.reference))


# ---------------------------------------------------------------------------
# build and model description


@pytest.mark.parametrize("name", ["fig34", "fig12"])
def test_both_fmus_pass_fmpy_validate(built_fmus, name):
    res = built_fmus(name)
    assert validate_fmu(str(res.controller_fmu)) == []
    assert validate_fmu(str(res.plant_fmu)) == []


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


def test_build_is_reproducible_and_the_guid_follows_the_content(built_fmus, scenario_design,
                                                                tmp_path, capsys):
    first = built_fmus("fig12")
    assert tbuild.main(["--scenario", "fig12", "--pythonfmu", "--out", str(tmp_path / "again")]) == 0
    printed = capsys.readouterr().out
    for path in first.paths():
        again = tmp_path / "again" / path.name
        assert str(again) in printed
        assert again.read_bytes() == path.read_bytes(), path.name
    # the GUID is the hash of the content (model description without GUID + files)
    entries = read_fmu(first.controller_fmu)
    md = entries.pop("modelDescription.xml").decode()
    assert f'guid="{first.controller_guid}"' in md
    blank = md.replace(f'guid="{first.controller_guid}"', 'guid=""').encode()
    assert content_guid(blank, entries) == first.controller_guid
    # a different start value gives a different GUID
    sc = load_scenario("fig12").with_overrides({"controller.kbar": 2.5})
    other = tbuild.build_fmus(sc, tmp_path / "kbar", design=scenario_design("fig12"))
    assert other.controller_guid != first.controller_guid
    if other.runtime == first.runtime:  # (unless a source file changed in between)
        assert other.plant_guid == first.plant_guid


def test_cli_errors_and_help(capsys):
    assert tbuild.main(["--scenario", "nope"]) == 2
    err = capsys.readouterr().err
    assert "nope" in err and "fig34" in err
    with pytest.raises(SystemExit) as exc:
        tbuild.main(["--help"])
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


CASES = [
    ("kbar", {"kbar": 40.0}, {}, dict(smc={"kbar": 40.0})),
    ("psi", {"psi": 0.05}, {}, dict(smc={"psi": 0.05})),
    ("sigma-adaptation", {"adaptation": 2, "eps": 0.002, "mu": 0.6, "k0": 0.5}, {},
     dict(smc={"adaptation": "sigma", "eps": 0.002, "mu": 0.6, "k0": 0.5})),
    ("gain", {"K[1,2]": 3.0}, {}, "K"),
    ("d1", {}, {"d1": -0.5}, dict(plant={"d1": -0.5})),
    ("w_seed", {}, {"w_seed": 12345}, dict(plant={"w_seed": 12345})),
]


@pytest.mark.parametrize("label,cstart,pstart,change", CASES, ids=[c[0] for c in CASES])
def test_start_values_change_the_result_as_the_library_predicts(
        extracted_fmus, scenario_design, scenario_run, label, cstart, pstart, change):
    name, T = "fig34", 0.3
    design = scenario_design(name)
    if change == "K":
        K = design.pdc.K.copy()
        K[0, 0, 1] = 3.0
        change = {"K": K}
    c, p = open_pair(extracted_fmus, name, cstart, pstart)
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
    from tpsmc.reference import HarmonicReference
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
    import tpsmc.control

    c, p = open_pair(extracted_fmus, "fig34")
    rt = sys.modules[built_fmus("fig34").runtime]
    assert rt.control is not tpsmc.control
    assert rt.control.AdaptiveSMC is not tpsmc.control.AdaptiveSMC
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
    assert os.path.realpath(so) in rt.fmu_glue._GUARDED
    for u in more + [c, p]:
        u.close()


def test_two_instances_with_different_parameters_are_independent(extracted_fmus, scenario_design):
    name, T = "fig34", 0.2
    design = scenario_design(name)
    h = load_scenario(name).step
    n = round(T / h)
    a = open_pair(extracted_fmus, name, {"kbar": 40.0}, {"w_seed": 3}, tag="a")
    b = open_pair(extracted_fmus, name, {"psi": 0.02}, {"d2": -0.4}, tag="b")
    rows = {"a": [], "b": []}
    for k in range(n + 1):  # interleaved, one step of each in turn
        for tag, (c, p) in (("a", a), ("b", b)):
            rows[tag].append(run_loop(c, p, h, k, k)[0])
            if k < n:
                assert c.step(k * h, h) == 0 and p.step(k * h, h) == 0
    np.testing.assert_allclose(np.array(rows["a"]), library(
        name, design, T, smc={"kbar": 40.0}, plant={"w_seed": 3}), rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.array(rows["b"]), library(
        name, design, T, smc={"psi": 0.02}, plant={"d2": -0.4}), rtol=0, atol=1e-9)
    for c, p in (a, b):
        c.close()
        p.close()


# ---------------------------------------------------------------------------
# state, reset


def test_state_save_restore_and_serialize(extracted_fmus):
    name = "fig34"
    h = load_scenario(name).step
    ks, ke = 500, 750  # save at t = 0.5 s, run on to 0.75 s
    c, p = open_pair(extracted_fmus, name)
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
    c2, p2 = open_pair(extracted_fmus, name, tag="fresh")
    for u, blob in zip((c2, p2), blobs):
        u.fmu.setFMUstate(u.fmu.deSerializeFMUstate(blob))
    np.testing.assert_array_equal(run_loop(c2, p2, h, ks, ke), first)
    saved = json.loads(blobs[0])
    assert saved["controller_state"]["n_steps"] == ks and saved["controller_state"]["k"] > 2.0
    assert json.loads(blobs[1])["x"] == first[0, 1:4].tolist()
    for u, s in zip((c, p), states):
        u.fmu.freeFMUstate(s)
    for u in (c, p, c2, p2):
        u.close()


def test_reset_returns_to_the_initial_state(extracted_fmus, scenario_run):
    name, T = "fig34", 0.1
    h = load_scenario(name).step
    n = round(T / h)
    c, p = open_pair(extracted_fmus, name)
    c.set({"kbar": 80.0, "psi": 0.5})
    p.set({"d1": 0.01})
    run_loop(c, p, h, 0, n)
    for u in (c, p):
        u.fmu.reset()
        u.init()
    sc = load_scenario(name)
    assert c.get(["kbar", "psi"]) == [sc.smc.kbar, sc.smc.psi]  # start values again
    assert p.get(["d1"]) == [sc.plant_params.d1]
    np.testing.assert_allclose(run_loop(c, p, h, 0, n), table(scenario_run(name, stop_time=T)),
                               rtol=0, atol=1e-9)
    c.close()
    p.close()


# ---------------------------------------------------------------------------
# invalid input: error status, logged message, the host carries on


CONTROLLER_ERRORS = [
    ("psi<0", {"psi": -1.0}, r"psi must be finite and >= 0, got -1\.0"),
    ("CB=0", {"C[2]": 0.0, "C[3]": 0.0}, r"C B\(p\) ranges over \[0\.0, 0\.0\]"),
    ("gain nan", {"K[1,2]": math.nan}, r"parameter K\[1,2\] = nan is not allowed"),
    ("gain inf", {"K[2,3]": math.inf}, r"parameter K\[2,3\] = inf is not allowed"),
    ("adaptation", {"adaptation": 3},
     r"adaptation = 3 is not allowed; allowed: 0 \(fixed\), 1 \(linear\), 2 \(sigma\)"),
    ("surface", {"surface": -1}, r"surface = -1 is not allowed; allowed: 0 \(conventional\)"),
]


@pytest.mark.parametrize("label,bad,pattern", CONTROLLER_ERRORS,
                         ids=[c[0] for c in CONTROLLER_ERRORS])
def test_invalid_controller_parameters_are_reported_and_refused(extracted_fmus, label, bad,
                                                                pattern):
    import re

    fm = extracted_fmus("fig34")
    c = Instance(fm["controller"], "bad").init(bad)
    assert any(re.search(pattern, m) for m in c.errors()), c.log
    assert all(math.isnan(v) for v in c.get(["u", "sigma"]))  # outputs: NaN, with the message
    assert c.step(0.0, 1e-3) == DISCARD
    assert any("refused" in m and re.search(pattern, m) for m in c.errors())
    assert not any(s == FATAL for s, _, _ in c.log)
    # the host carries on: a fresh instance works, and so does this one after a reset
    c.fmu.reset()
    c.init()
    assert c.step(0.0, 1e-3) == 0 and math.isfinite(c.get(["u"])[0])
    c.close()


def test_invalid_tunable_values_mid_run_and_recovery(extracted_fmus):
    c, p = open_pair(extracted_fmus, "fig34")
    h = 1e-3
    run_loop(c, p, h, 0, 10)
    c.set({"K[1,2]": math.nan})
    assert c.step(10 * h, h) == DISCARD
    assert any("K[1,2] = nan" in m for m in c.errors())
    c.set({"K[1,2]": 1.5})
    assert c.step(10 * h, h) == 0  # same communication point: nothing was advanced
    p.set({"w_amplitude": -1.0})
    assert p.step(10 * h, h) == DISCARD
    assert any("w_amplitude must be >= 0, got -1.0" in m for m in p.errors())
    p.set({"w_amplitude": 0.05})
    assert p.step(10 * h, h) == 0
    # a fixed parameter cannot change after initialization
    c.set({"C[1]": 9.0})
    assert c.get(["C[1]"]) == [5.0]
    assert any("C[1] is a fixed parameter" in m for m in c.errors())
    c.close()
    p.close()


def test_bad_communication_points_and_step_sizes(extracted_fmus):
    c, p = open_pair(extracted_fmus, "fig34")
    h = 1e-3
    run_loop(c, p, h, 0, 3)
    for u in (c, p):
        for t, hh, pattern in ((3 * h, 0.0, "h = 0.0 s is not allowed"),
                               (3 * h, -h, "h = -0.001 s is not allowed"),
                               (3 * h, math.nan, "h = nan s is not allowed"),
                               (5 * h, h, "does not continue the last step: expected t = 0.003")):
            assert u.step(t, hh) == DISCARD
            assert pattern in u.errors()[-1], u.errors()
    # the loop carries on where it was
    rows = run_loop(c, p, h, 3, 6)
    assert np.all(np.isfinite(rows))
    assert not any(s == FATAL for u in (c, p) for s, _, _ in u.log)
    c.close()
    p.close()


def test_plant_divergence_and_bad_inputs_are_reported(extracted_fmus):
    fm = extracted_fmus("fig34")
    p = Instance(fm["plant"], "div").init()
    h = 1e-3
    p.set({"u": math.nan})
    assert p.step(0.0, h) == DISCARD and "input u = nan is not finite" in p.errors()[-1]
    p.set({"u": 1e308})  # (3 + cos x1) u overflows: the state becomes non-finite
    assert p.step(0.0, h) == DISCARD
    assert "failed, the plant diverged" in p.errors()[-1]
    assert p.get(X) == [0.0, 0.0, -0.35]  # the state is kept, never NaN
    p.set({"u": 0.0})
    assert p.step(0.0, h) == 0
    p.close()
    # invalid plant parameters
    for bad, text in (({"w_hold": 0.0}, "w_hold must be > 0 s"),
                      ({"internal_step": -1e-3}, "internal_step must be > 0 s"),
                      ({"x0[2]": math.inf}, "parameter x0[2] = inf is not allowed")):
        q = Instance(fm["plant"], "badp").init(bad)
        assert q.step(0.0, h) == DISCARD
        assert any(text in m for m in q.errors()), q.log
        q.close()


def test_controller_outside_the_tp_domain_is_reported(extracted_fmus):
    fm = extracted_fmus("fig34")
    c = Instance(fm["controller"], "dom").init()
    c.set({"x[1]": 5.0})
    assert math.isnan(c.get(["u"])[0])
    assert "outside the domain" in c.errors()[-1]
    assert c.step(0.0, 1e-3) == DISCARD
    c.set({"x[1]": 0.5})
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
    unit = ControllerUnit(cfg)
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
    assert "not a tpsmc-controller-state" in unit.drain_messages()[-1].text


def test_plant_table_rejects_a_seed_outside_the_fmi_integer_range():
    sc = load_scenario("fig34")
    with pytest.raises(ValueError, match=r"w_seed = 4294967296 must be an integer in the 32-bit"):
        plant_variables(sc.plant, {"params": {"w_seed": 2**32}})
