"""The FMUs in hosts other than fmpy, and what a host sees of a failure.

Hosts: the FMU Compliance Checker and fmusim (two independent C hosts, libpython
preloaded for the PythonFMU units, see ``tests/hosts.py`` for where they are looked
up; the tests skip where they are missing), our C test host
(``tests/native_host/host.c``) and a fresh Python process.  References: the library
(the plant's ``step_plant`` open loop, the controller's ``AdaptiveSMC``,
``tpsmc.simulate``) for the values, the FMI 2.0 rules for the statuses, and a probe
unit (``tests/fmus/tpsmc_test_probe.py``) for what PythonFMU 0.7.0's binary makes
of each Python result -- the table in docs/fmus.md that the units' error reporting
rests on.

The repeated runs (``RUNS`` per unit and host) are what shows PythonFMU's exit-time
double release guarded: unguarded, the controller aborted 5 of 5 fmuCheck runs with
"free(): corrupted unsorted chunks" (exit 134) here.
"""

import gc
import json
import subprocess
import sys
import textwrap
import weakref
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description

import hosts
from fmu_cases import DISCARD, ERROR, FATAL, NO_NATIVE, OK, Instance, status_of, table
from tpsmc.export import native as nb
from tpsmc.runtime.integrate import n_substeps, step_plant
from tpsmc.scenario import load_scenario

sys.path.insert(0, str(Path(__file__).resolve().parent / "fmus"))
import testunits  # noqa: E402

RUNS = 20        # runs of each PythonFMU unit in each C host
T, H = 0.1, 1e-3  # a short horizon: the runs are about starting and ending the process
N = round(T / H)
needs_native = pytest.mark.skipif(not nb.native_available(), reason=NO_NATIVE)


# ---------------------------------------------------------------------------
# references and fixtures


def plant_reference(name="fig34", n=N, h=H):
    """The plant alone (input u = 0) as fmusim records it: rows t, x[1..3], w."""
    sc = load_scenario(name)
    prm = sc.plant_params
    dist = prm.disturbance()
    dt = h / n_substeps(h, prm.internal_step)
    x = np.array(prm.x0, dtype=float)
    rows = []
    for k in range(n + 1):
        t = k * h
        rows.append([t, *x, float(dist(t + 0.5 * dt))])
        if k < n:
            x = step_plant(sc.plant.rhs, prm, dist, t, x, 0.0, h, prm.internal_step)
    return np.array(rows)


def controller_reference(design, name="fig34", n=N, h=H):
    """The controller alone (inputs x = xd = 0) as fmusim records it: t, u, u_eq, u_as,
    sigma, k."""
    smc = load_scenario(name).controller(design)
    state = smc.initial_state(0.0)
    zero = np.zeros(3)
    rows = []
    for k in range(n + 1):
        rows.append([k * h, *smc.output(state, zero, zero)])
        if k < n:
            state = smc.step(state, zero, zero, h)[1]
    return np.array(rows)


def read_csv(path):
    with open(path) as f:
        header = f.readline().strip().split(",")
    return [h.strip('"') for h in header], np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


@pytest.fixture(scope="module")
def container_fmu(built_fmus, scenario_design, tmp_path_factory):
    from tpsmc.cosim.container import build_container
    out = tmp_path_factory.mktemp("hosts_container") / "closed_loop.fmu"
    return build_container(built_fmus("fig34"), load_scenario("fig34"), out,
                           design=scenario_design("fig34"))


@pytest.fixture(scope="module")
def test_host(tmp_path_factory):
    if not nb.native_available():
        pytest.skip("no C compiler to build tests/native_host/host.c")
    return hosts.compile_c_host("host.c", tmp_path_factory.mktemp("hosts_host") / "host")


def assert_clean_fmucheck(proc, warnings, errors):
    text = proc.stdout + proc.stderr
    assert proc.returncode == 0 and errors == 0, text[-3000:]
    assert "Fatal error" not in text and "corrupted" not in text, text[-3000:]
    return warnings


# ---------------------------------------------------------------------------
# fmuCheck: every kind of unit, 0 errors and exit 0


@needs_native
@pytest.mark.parametrize("part", ["controller", "plant"])
def test_native_units_pass_fmucheck(native_fmus, tmp_path, part):
    fmu = getattr(native_fmus("fig34"), f"{part}_fmu")
    assert_clean_fmucheck(*hosts.fmucheck_run(fmu, tmp_path / "out.csv", preload=False))


def test_container_passes_fmucheck(container_fmu, tmp_path):
    # the container loads the PythonFMU units in-process: libpython preloaded
    proc, warnings, errors = hosts.fmucheck_run(container_fmu, tmp_path / "out.csv")
    # the one warning: FMPy's container has a fixed internal step, so fmuCheck cannot
    # shorten a last step to reach the stop time
    assert assert_clean_fmucheck(proc, warnings, errors) == 1
    assert "FMU does not support variable communication stepsize" in proc.stdout + proc.stderr


@pytest.mark.slow
@pytest.mark.parametrize("part", ["controller", "plant"])
def test_pythonfmu_units_pass_fmucheck_every_time(built_fmus, tmp_path, part):
    fmu = getattr(built_fmus("fig34"), f"{part}_fmu")
    hosts.need("libpython")
    for run in range(RUNS):
        proc, warnings, errors = hosts.fmucheck_run(fmu, tmp_path / f"out{run}.csv")
        assert_clean_fmucheck(proc, warnings, errors)
        assert warnings == 0, (run, proc.stdout[-2000:])


def test_container_is_co_simulation_only_and_holds_only_what_it_needs(fmu_build2,
                                                                      scenario_design,
                                                                      tmp_path):
    from fmpy.validation import validate_fmu
    from tpsmc.cosim.container import build_container
    res = fmu_build2.fmus("fig34")
    fmu = build_container(res, load_scenario("fig34"), tmp_path / "closed_loop.fmu",
                          design=scenario_design("fig34"))
    with zipfile.ZipFile(fmu) as zf:
        names = zf.namelist()
        md = ET.fromstring(zf.read("modelDescription.xml"))
    # FMI 2.0: canHandleMultipleSetPerTimeInstant is for Model Exchange only
    assert md.find("ModelExchange") is None and md.find("CoSimulation") is not None
    variables = md.find("ModelVariables").findall("ScalarVariable")
    assert len(variables) > 40
    assert not [v.get("name") for v in variables if "canHandleMultipleSetPerTimeInstant" in
                v.attrib]
    # the files: the model description, FMPy's configuration, each component's files
    # unchanged, and the container binary for the platforms all components have
    expect = {"modelDescription.xml", "resources/container.json"}
    platforms = None
    for path in (res.controller_fmu, res.plant_fmu):
        with zipfile.ZipFile(path) as zf:
            files = [n for n in zf.namelist() if not n.endswith("/")]
        expect |= {f"resources/{Path(path).stem}/{n}" for n in files}
        mine = {n.split("/")[1] for n in files if n.startswith("binaries/") and n.count("/") == 2}
        platforms = mine if platforms is None else platforms & mine
    assert platforms == ({"linux64", "win64"} if fmu_build2.name == "pythonfmu" else {"linux64"})
    ext = {"linux64": "so", "win64": "dll"}
    expect |= {f"binaries/{p}/container_fmu.{ext[p]}" for p in platforms}
    assert sorted(names) == sorted(expect)  # no Container.zip, no directory entries
    assert validate_fmu(str(fmu)) == []


# ---------------------------------------------------------------------------
# fmusim: exit 0 with the library's numbers, every time; a failure stops it


@pytest.mark.slow
@pytest.mark.parametrize("part", ["controller", "plant"])
def test_pythonfmu_units_run_in_fmusim_every_time(built_fmus, scenario_design, tmp_path, part):
    fmu = getattr(built_fmus("fig34"), f"{part}_fmu")
    ref = plant_reference() if part == "plant" else controller_reference(
        scenario_design("fig34"))
    table = getattr(built_fmus("fig34"), f"{part}_table")
    want = ["time"] + [v.name for v in table if v.causality == "output"]  # fmusim's columns
    compared = 5 if part == "plant" else 6  # time and the plant's x, w / the ControlOutput
    hosts.need("libpython")
    for run in range(RUNS):
        out = tmp_path / f"out{run}.csv"
        proc = hosts.fmusim_run(fmu, out)
        assert proc.returncode == 0, (run, proc.stdout + proc.stderr)
        header, rows = read_csv(out)
        assert header == want
        np.testing.assert_allclose(np.asarray(rows)[:, :compared], ref, rtol=0, atol=1e-12)


@pytest.mark.slow
def test_pythonfmu_units_run_in_the_test_host_every_time(test_host, extracted_fmus,
                                                         scenario_run, tmp_path):
    """Both units in one C process (tests/native_host/host.c), the closed loop."""
    cfg = tmp_path / "loop.cfg"
    cfg.write_text(hosts.host_config(extracted_fmus, "fig34", N)[0])
    ref = table(scenario_run("fig34", stop_time=T))
    for run in range(RUNS):
        proc = hosts.run([test_host, cfg])
        assert proc.returncode == 0, (run, proc.stderr[-3000:])
        lines = proc.stdout.strip().splitlines()
        got = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)


# what stops fmusim, per build: (status -> exit code 4 after fmi2Fatal, 3 after fmi2Error)
EXIT = {"pythonfmu": 4, "native": 3}
FAILURES = [
    ("invalid parameter", "controller", ["--start-value", "psi", "-1"],
     "psi must be finite and >= 0, got -1.0"),
    ("diverging plant", "plant", ["--start-value", "u", "1e308"],
     "state is kept at [0.0, 0.0, -0.35]"),
]


@pytest.mark.parametrize("label,part,options,reason", FAILURES, ids=[f[0] for f in FAILURES])
def test_a_failure_stops_fmusim_with_the_reason(fmu_build2, tmp_path, label, part, options,
                                                reason):
    """Logging off: the reason is printed all the same, and the exit status is not 0."""
    fmu = getattr(fmu_build2.fmus("fig34"), f"{part}_fmu")
    proc = hosts.fmusim_run(fmu, tmp_path / "out.csv", *options,
                            preload=fmu_build2.name == "pythonfmu")
    text = proc.stdout + proc.stderr
    assert proc.returncode == EXIT[fmu_build2.name], text
    assert reason in text, text


STATE_FILES = [
    ("corrupt", lambda plant_state: b"\xff\x00 not a state \x01\x02",
     {"pythonfmu": "the 17 bytes are not a state of the controller FMU: not UTF-8 text "
                   "(byte 0xff at position 0)",
      "native": "a state of this FMU has"}),
    ("the plant's", lambda plant_state: plant_state,
     {"pythonfmu": "it is a state of the plant FMU (tpsmc-plant-state), not a "
                   "tpsmc-controller-state",
      "native": "a state of this FMU has"}),
]


@pytest.mark.parametrize("label,make,reasons", STATE_FILES, ids=[s[0] for s in STATE_FILES])
def test_fmusim_refuses_a_foreign_or_corrupt_state_file(fmu_build2, tmp_path, label, make,
                                                       reasons):
    res = fmu_build2.fmus("fig34")
    preload = fmu_build2.name == "pythonfmu"
    saved = tmp_path / "plant.state"
    proc = hosts.fmusim_run(res.plant_fmu, tmp_path / "p.csv", "--final-fmu-state-file", saved,
                            preload=preload)
    assert proc.returncode == 0 and saved.stat().st_size > 0, proc.stdout + proc.stderr
    bad = tmp_path / "bad.state"
    bad.write_bytes(make(saved.read_bytes()))
    proc = hosts.fmusim_run(res.controller_fmu, tmp_path / "c.csv", "--initial-fmu-state-file",
                            bad, preload=preload)
    text = proc.stdout + proc.stderr
    assert proc.returncode == EXIT[fmu_build2.name], text
    assert reasons[fmu_build2.name] in text, text


def test_a_failure_in_the_test_host_names_its_reason(test_host, extracted_fmus, tmp_path):
    """fig12 with x(0) far outside the TP domain: the controller refuses its outputs at
    t = 0 (the host instantiates with logging off)."""
    text, vrs = hosts.host_config(extracted_fmus, "fig12", 20)
    cfg = tmp_path / "loop.cfg"
    cfg.write_text(text + f"set plant real {vrs['plant']['x0[1]']} 7.0\n")
    proc = hosts.run([test_host, cfg])
    assert proc.returncode == 1
    assert ("scheduling variable p1 = 7.0 is outside the domain [-3.0, 3.0] at x = "
            "[7.0, 0.0, -0.35]") in proc.stderr
    assert "controller: fmi2GetReal failed with status 4 at t = 0" in proc.stderr


# ---------------------------------------------------------------------------
# a Python host: the guard keeps working


_PYTHON_HOST = textwrap.dedent("""
    import sys
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    for path in sys.argv[1:]:
        md = read_model_description(path)
        s = FMU2Slave(guid=md.guid, unzipDirectory=extract(path),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="i")
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        for k in range(100):
            s.doStep(k * 1e-3, 1e-3)
        s.terminate()
        s.freeInstance()
    guarded = [m.exit_guard._GUARDED for n, m in sys.modules.items()
               if n.startswith("_tpsmc_rt_") and "." not in n]
    print(sorted(p.rsplit("/", 1)[1] for g in guarded for p in g))
""")


@pytest.mark.slow
def test_pythonfmu_units_in_a_python_host_exit_cleanly(built_fmus, tmp_path):
    script = tmp_path / "host.py"
    script.write_text(_PYTHON_HOST)
    res = built_fmus("fig34")
    for run in range(RUNS):
        proc = subprocess.run([sys.executable, str(script), str(res.controller_fmu),
                               str(res.plant_fmu)], capture_output=True, text=True,
                              env=hosts.c_host_env(preload=False), timeout=300)
        assert proc.returncode == 0, (run, proc.stderr[-3000:])
        assert proc.stdout.strip() == "['TPSMC_Controller.so', 'TPSMC_Plant.so']"


# ---------------------------------------------------------------------------
# through fmpy: what a host sees, with logging off too


def test_errors_reach_the_logger_with_logging_off(fmu_build2):
    kind = fmu_build2.kind
    c = Instance(fmu_build2.extracted("fig34")["controller"], kind.instance_prefix + "quiet",
                 logging_on=False)
    c.fmu.setupExperiment(startTime=0.0)
    c.fmu.enterInitializationMode()
    c.set({"psi": -1.0})
    assert status_of(c.fmu.exitInitializationMode) == kind.invalid_at_init
    # exactly the error: no info messages, and PythonFMU's own Fatal line only comes
    # with logging on
    assert [(s, cat) for s, cat, _ in c.log] == [(ERROR, "logStatusError")]
    assert "psi must be finite and >= 0, got -1.0" in c.log[0][2]
    c.fmu.freeInstance()


STATES = [  # (label, bytes or "plant" for the plant's serialized state, message)
    ("not UTF-8", b"\xff\xfe", "the 2 bytes are not a state of the controller FMU: not UTF-8 "
                               "text (byte 0xff at position 0)"),
    ("not JSON", b"{state", "the 6 bytes are not a state of the controller FMU: not JSON "
                            "(Expecting property name enclosed in double quotes"),
    ("not an object", b"[1, 2]", "the 6 bytes are not a state of the controller FMU: a list, "
                                 "not a tpsmc-controller-state object"),
    ("other version", b'{"format": "tpsmc-controller-state", "version": 99}',
     "not a state of the controller FMU: state version 99, expected 1"),
    ("the plant's", "plant", "not a state of the controller FMU: it is a state of the plant "
                             "FMU (tpsmc-plant-state), not a tpsmc-controller-state"),
]


@pytest.mark.parametrize("label,data,message", STATES, ids=[s[0] for s in STATES])
def test_pythonfmu_controller_refuses_bytes_that_are_not_its_state(extracted_fmus, label,
                                                                   data, message):
    fm = extracted_fmus("fig34")
    c = Instance(fm["controller"], "cstate").init()
    if data == "plant":
        p = Instance(fm["plant"], "pstate").init()
        data = p.fmu.serializeFMUstate(p.fmu.getFMUstate())
        p.close()
    assert status_of(c.fmu.deSerializeFMUstate, data) == FATAL
    # the reason: PythonFMU calls the deserializer on the class, so it reaches this
    # instance's logger directly only while it is the only controller in the process;
    # it always travels in PythonFMU's Fatal message (logging is on here)
    assert any(message in m for _, _, m in c.log), c.log
    assert c.step(0.0, H) == OK  # the unit is unchanged
    c.close()


def test_pythonfmu_controller_refuses_the_plants_state(extracted_fmus):
    fm = extracted_fmus("fig34")
    c = Instance(fm["controller"], "cforeign").init()
    p = Instance(fm["plant"], "pforeign").init()
    assert c.step(0.0, H) == OK and p.step(0.0, H) == OK
    state = p.fmu.getFMUstate()
    assert status_of(c.fmu.setFMUstate, state) == FATAL
    assert c.errors()[-1] == (
        "controller: set_state: not a state of the controller FMU: it is a state of the "
        "plant FMU (tpsmc-plant-state), not a tpsmc-controller-state")
    assert c.step(H, H) == OK  # nothing was restored: the unit goes on from t = h
    p.fmu.freeFMUstate(state)
    for u in (c, p):
        u.close()


def _slave(unpacked):
    """The live Python slave objects of an unpacked PythonFMU unit (in this process)."""
    udir, md = unpacked
    mod = sys.modules[(Path(udir) / "resources" / "slavemodule.txt").read_text().strip()]
    return getattr(mod, md.coSimulation.modelIdentifier)


def test_a_failed_pythonfmu_unit_stays_usable_and_is_freed_once(extracted_fmus):
    """PythonFMU drops its references after a Python exception and keeps using the
    pointers; the units make up for it: after three failures the instance has the
    references it had, works on, and is freed when the host resets or frees it."""
    un = extracted_fmus("fig34")["controller"]
    cls = _slave(un)
    c = Instance(un, "usable")
    slave = [s for s in cls._live if s.instance_name == "usable"][0]
    counts = (sys.getrefcount(slave), sys.getrefcount(slave.log_queue))
    c.fmu.setupExperiment(startTime=0.0)
    c.fmu.enterInitializationMode()
    c.set({"psi": -1.0})
    for _ in range(3):
        assert status_of(c.fmu.exitInitializationMode) == FATAL
    assert c.step(0.0, H) == FATAL
    gc.collect()
    assert (sys.getrefcount(slave), sys.getrefcount(slave.log_queue)) == counts
    old = weakref.ref(slave)
    del slave
    c.fmu.reset()  # a fresh slave; the old one is freed
    gc.collect()
    assert old() is None
    c.init()
    assert c.step(0.0, H) == OK
    new = weakref.ref([s for s in cls._live if s.instance_name == "usable"][0])
    c.close()
    gc.collect()
    assert new() is None


def test_the_script_module_survives_many_instantiations(extracted_fmus):
    """PythonFMU 0.7.0 releases a reference to the script's globals at every
    fmi2Instantiate that it never took (fmu_glue.hold_script_globals makes up for it)."""
    un = extracted_fmus("fig34")["plant"]
    Instance(un, "warm").close()
    namespace = vars(sys.modules[(Path(un[0]) / "resources" / "slavemodule.txt")
                                 .read_text().strip()])
    before = sys.getrefcount(namespace)
    for i in range(25):
        Instance(un, f"again{i}").close()
    gc.collect()
    assert sys.getrefcount(namespace) == before


# ---------------------------------------------------------------------------
# PythonFMU 0.7.0's status mapping, measured (docs/fmus.md, "Errors")


@pytest.fixture(scope="module")
def probe(tmp_path_factory):
    fmu = testunits.build_probe(tmp_path_factory.mktemp("probe"))
    md = read_model_description(fmu)
    return extract(fmu, unzipdir=tmp_path_factory.mktemp("probe_unzip")), md


@pytest.fixture(scope="module")
def probe_statuses(probe):
    """What PythonFMU 0.7.0 returns per call, measured in a child process
    (tests/fmus/probe_statuses.py): the probe fails on purpose, and PythonFMU's handling of
    a failure corrupts its process now and then, so it must not run in this one."""
    udir, _ = probe
    proc = subprocess.run([sys.executable, str(Path(testunits.__file__).parent /
                                               "probe_statuses.py"), str(udir)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_pythonfmu_turns_every_python_exception_into_fatal(probe_statuses):
    statuses = probe_statuses["statuses"]
    assert sorted(statuses) == sorted(
        ["fmi2SetupExperiment", "fmi2EnterInitializationMode", "fmi2ExitInitializationMode",
         "fmi2DoStep", "fmi2GetReal", "fmi2SetReal", "fmi2GetFMUstate", "fmi2SetFMUstate",
         "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate", "fmi2Terminate", "fmi2Reset"])
    assert statuses == {call: FATAL for call in statuses}
    # the constructor: fmi2Instantiate returns NULL
    assert "Failed to instantiate" in probe_statuses["instantiate"]


def test_pythonfmu_reports_a_false_do_step_as_discard_and_then_terminated(probe_statuses):
    t = probe_statuses["terminated"]
    assert (t["ok"]["status"], t["discard"]["status"]) == (OK, DISCARD)
    # a host that asks after a Discard is told the unit wants to end the run
    assert (t["ok"]["terminated"], t["discard"]["terminated"]) == (0, 1)


def test_the_units_never_return_discard(fmu_build2):
    """A refused step is fmi2Fatal (PythonFMU units) or fmi2Error (native), never the
    fmi2Discard a host takes for a unit that ended the run (see above)."""
    c = fmu_build2.instance("fig34", "controller", "nodiscard")
    c.set({"K[1,2]": float("nan")})
    assert c.step(0.0, H) == fmu_build2.kind.refused_step != DISCARD
    c.close()
