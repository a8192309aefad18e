"""Model Exchange: the native plant FMU's Model Exchange interface beside its
Co-Simulation one, and the master's integration of Model Exchange FMUs.

References: the Co-Simulation interface of the same FMU (the native plant, whose CS
trajectories equal the library's), fmpy's and fmusim's integrators, the FMU Compliance
Checker, and exact identities (the master's RK4 repeats the plant's own operations).
"""

from __future__ import annotations

import csv
import zipfile
from ctypes import POINTER, byref, c_double, c_int, c_size_t, c_void_p

import hosts
import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from tpsmc.cosim import CoSimulation, ConfigurationError
from tpsmc.cosim.closed_loop import closed_loop_start_values
from tpsmc.cosim.model_exchange import EventNotSupported, Integrator
from tpsmc.export.binaries import check_binary
from tpsmc.export.native import native_available
from tpsmc.export.toolchain import HOST_PLATFORM
from tpsmc.runtime.variables import closed_loop_wiring
from tpsmc.scenario import load_scenario

pytestmark = pytest.mark.skipif(not native_available(), reason="no C compiler: no native FMUs")


@pytest.fixture(scope="module", params=[2, 3, "3a"])
def duffing(request, native_fmus, native3_fmus, native3a_fmus):
    """The native FMUs of the bundled scenario duffing (random disturbance, held 10 ms),
    FMI 2.0, FMI 3.0 (scalar variables) and FMI 3.0 with arrays."""
    return {2: native_fmus, 3: native3_fmus, "3a": native3a_fmus}[request.param]("duffing")


def _raw(dll, name, *argtypes):
    """The FMI function ``name`` of ``dll`` with its prototype (returns the status)."""
    fn = getattr(dll, name)
    fn.argtypes, fn.restype = list(argtypes), c_int
    return fn


def _without(binary: bytes, name: bytes) -> bytes:
    """``binary`` with the exported symbol ``name`` renamed (the same length), so that it
    no longer exports it."""
    assert binary.count(name + b"\0") >= 1
    return binary.replace(name + b"\0", name[:-1] + b"X\0")


def _x_columns(table, n=2):
    names = table.dtype.names
    if "x[1]" in names:
        return np.stack([table[f"x[{j}]"] for j in range(1, n + 1)], axis=1)
    return np.asarray(table["x"])


# ---------------------------------------------------------------------------
# the native plant FMU: one FMU, both interfaces


def test_the_plant_fmu_has_both_interfaces(duffing):
    md = read_model_description(duffing.plant_fmu)
    assert md.modelExchange is not None and md.coSimulation is not None
    assert md.modelExchange.modelIdentifier == md.coSimulation.modelIdentifier
    assert md.numberOfEventIndicators == 0 and md.numberOfContinuousStates == 2
    states = [(d.variable.name, d.variable.derivative.name) for d in md.derivatives]
    assert states in ([("der(x[1])", "x[1]"), ("der(x[2])", "x[2]")], [("der(x)", "x")])
    assert validate_fmu(str(duffing.plant_fmu)) == []
    with zipfile.ZipFile(duffing.plant_fmu) as zf:
        binary = next(n for n in zf.namelist() if n.startswith("binaries/"))
        data = zf.read(binary)
    assert check_binary(data, HOST_PLATFORM, duffing.fmi_version, model_exchange=True) == []
    # the Model Exchange functions are what the check asks of such a binary
    assert any("not exported" in p for p in check_binary(
        _without(data, b"fmi2GetDerivatives" if duffing.fmi_version == 2 else
                 b"fmi3GetContinuousStateDerivatives"), HOST_PLATFORM, duffing.fmi_version,
        model_exchange=True))
    ctrl = read_model_description(duffing.controller_fmu)
    assert ctrl.modelExchange is None  # a sampled controller has no Model Exchange


def test_model_exchange_under_cvode_is_the_cosimulation_trajectory(duffing):
    """fmpy's CVODE over the Model Exchange interface (the disturbance's hold boundaries
    are time events) and the Co-Simulation interface (RK4 on substeps, the disturbance
    sampled at their midpoints): the same trajectory to 1e-6."""
    names = {v.name for v in read_model_description(duffing.plant_fmu).modelVariables}
    outputs = ["x[1]", "x[2]", "w"] if "x[1]" in names else ["x", "w"]  # scalars or arrays
    common = dict(stop_time=2.0, output_interval=1e-3, start_values={"u": 0.3},
                  output=outputs)
    cs = simulate_fmu(str(duffing.plant_fmu), fmi_type="CoSimulation", **common)
    me = simulate_fmu(str(duffing.plant_fmu), fmi_type="ModelExchange", solver="CVode",
                      relative_tolerance=1e-10, record_events=False, **common)
    assert len(cs) == len(me) == 2001
    np.testing.assert_array_equal(cs["time"], me["time"])
    np.testing.assert_allclose(_x_columns(me), _x_columns(cs), rtol=0, atol=1e-6)
    assert np.ptp(_x_columns(cs)[:, 0]) > 0.1 and np.unique(cs["w"]).size > 100


def _read_csv(path):
    with open(path) as f:
        rows = list(csv.reader(f))
    return rows[0], [[float(v) for v in " ".join(r).split()] for r in rows[1:]]


def test_fmusim_runs_the_model_exchange_interface(duffing, tmp_path):
    """fmusim --interface-type me: without the disturbance its CVODE gives the
    Co-Simulation trajectory to 1e-6; with it, the time events come where the hold
    intervals end: at each multiple of w_hold two rows, w before and after, the values
    of the Co-Simulation interface's w in the two intervals."""
    fmu, run = duffing.plant_fmu, hosts.run
    sim = hosts.need("fmusim")
    base = ["--stop-time", "0.5", "--output-interval", "1e-3", "--start-value", "u", "0.3"]
    out = {}
    for name, extra in (("me", ["--interface-type", "me", "--solver", "cvode",
                                "--tolerance", "1e-8"]),
                        ("cs", ["--interface-type", "cs"]),
                        ("euler", ["--interface-type", "me", "--solver", "euler"])):
        for w in ("0", "0.1"):
            path = tmp_path / f"{name}_{w}.csv"
            proc = run([sim, *extra, *base, "--start-value", "w_amplitude", w,
                        "--output-file", path, fmu], preload=False)
            assert proc.returncode == 0, proc.stderr
            out[name, w] = np.array(_read_csv(path)[1])
    me, cs = out["me", "0"], out["cs", "0"]
    assert me.shape == cs.shape == (501, 4)
    np.testing.assert_allclose(me[:, 1:3], cs[:, 1:3], rtol=0, atol=1e-6)
    for name in ("me", "euler"):
        rows = out[name, "0.1"]
        t = rows[:, 0]
        cs_w = out["cs", "0.1"]
        for k in range(1, 50):  # the events at k w_hold
            at = np.flatnonzero(np.abs(t - 0.01 * k) < 1e-12)
            assert len(at) == 2, (name, k)
            before, after = rows[at[0], 3], rows[at[1], 3]
            # the CS interface's w: the sample of the substep after t (interval k-1 at t
            # just before the boundary, interval k at the boundary)
            assert before == cs_w[10 * k - 1, 3] and after == cs_w[10 * k, 3]


def test_the_compliance_checker_finds_no_error_in_model_exchange(native_fmus, tmp_path):
    res = native_fmus("duffing")
    for kind in ("me", "cs"):
        proc = hosts.run([hosts.need("fmucheck"), "-k", kind, "-h", "1e-3", "-s", "2",
                          "-o", tmp_path / f"{kind}.csv", res.plant_fmu], preload=False)
        text = proc.stdout + proc.stderr
        assert "0 Warning(s)\n\t0 Error(s)" in text.replace("\r", ""), text
        assert "Simulation finished successfully" in text


def _plant_model(duffing, tmp_path):
    """An FMPy Model Exchange instance of the plant, initialized, in Continuous-Time Mode."""
    from fmpy import extract
    from fmpy.fmi2 import FMU2Model
    from fmpy.fmi3 import FMU3Model
    md = read_model_description(duffing.plant_fmu)
    cls = FMU2Model if duffing.fmi_version == 2 else FMU3Model
    fmu = cls(guid=md.guid, unzipDirectory=extract(duffing.plant_fmu, tmp_path / "unzip"),
              modelIdentifier=md.modelExchange.modelIdentifier, instanceName="plant")
    fmu.instantiate()
    if duffing.fmi_version == 2:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        update = fmu.newDiscreteStates()
    else:
        fmu.enterInitializationMode(startTime=0.0)
        fmu.exitInitializationMode()
        update = fmu.updateDiscreteStates()
    fmu.enterContinuousTimeMode()
    return fmu, md, update


def test_the_derivatives_are_the_plant_files_right_hand_side(duffing, tmp_path):
    """Set time and states, get the derivatives: the plant file's rhs with the discrete w of
    the hold interval; the next time event is the end of the interval."""
    sc = load_scenario("duffing")
    fmu, md, update = _plant_model(duffing, tmp_path)
    assert update[4] and update[5] == pytest.approx(sc.plant_params.w_hold)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    w = sc.plant_params.disturbance()
    get_dx = fmu.getDerivatives if duffing.fmi_version == 2 else \
        fmu.getContinuousStateDerivatives
    x, dx = (c_double * 2)(), (c_double * 2)()
    for t, state, u in ((0.003, (1.2, -0.4), 0.5), (0.0071, (-0.3, 0.9), -1.0)):
        fmu.setTime(t)
        x[0], x[1] = state
        fmu.setContinuousStates(x, 2)
        if duffing.fmi_version == 2:
            fmu.setReal([vr["u"]], [u])
        else:
            fmu.setFloat64([vr["u"]], [u])
        get_dx(dx, 2)
        want = sc.plant.rhs(t, np.array(state), u, w(0.005), sc.plant_params)
        assert list(dx) == list(want)
    fmu.terminate()
    fmu.freeInstance()


def test_the_model_exchange_functions_refuse_what_the_standard_does_not_allow(duffing,
                                                                              tmp_path):
    fmu, md, _ = _plant_model(duffing, tmp_path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    x = (c_double * 3)()
    with pytest.raises(FMICallException):
        fmu.setContinuousStates(x, 3)  # this FMU has 2 continuous states
    set_real = fmu.setReal if duffing.fmi_version == 2 else fmu.setFloat64
    with pytest.raises(FMICallException):  # tunable, but not in Continuous-Time Mode
        set_real([vr["w_amplitude"]], [0.0])
    fmu.enterEventMode()
    set_real([vr["w_amplitude"]], [0.0])
    update = fmu.newDiscreteStates() if duffing.fmi_version == 2 else \
        fmu.updateDiscreteStates()
    assert not update[4]  # no disturbance: no time events
    if duffing.fmi_version == 2:
        with pytest.raises(FMICallException):
            fmu.setContinuousStates((c_double * 2)(), 2)  # Continuous-Time Mode only
        # a Co-Simulation function (FMPy's FMU2Model has no prototype of it)
        do_step = _raw(fmu.dll, "fmi2DoStep", c_void_p, c_double, c_double, c_int)
        assert do_step(fmu.component, 0.0, 1e-3, 1) == 3
    fmu.terminate()
    fmu.freeInstance()


def test_a_cosimulation_instance_refuses_the_model_exchange_functions(native_fmus, tmp_path):
    from fmpy import extract
    from fmpy.fmi2 import FMU2Slave
    res = native_fmus("duffing")
    md = read_model_description(res.plant_fmu)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(res.plant_fmu, tmp_path / "u"),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="cs")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    dx = (c_double * 2)()
    derivatives = _raw(fmu.dll, "fmi2GetDerivatives", c_void_p, POINTER(c_double), c_size_t)
    assert derivatives(fmu.component, dx, 2) == 3
    assert _raw(fmu.dll, "fmi2SetTime", c_void_p, c_double)(fmu.component, 0.1) == 3
    enter, term = c_int(), c_int()
    completed = _raw(fmu.dll, "fmi2CompletedIntegratorStep", c_void_p, c_int, POINTER(c_int),
                     POINTER(c_int))
    assert completed(fmu.component, 1, byref(enter), byref(term)) == 3
    fmu.doStep(0.0, 1e-3)
    fmu.terminate()
    fmu.freeInstance()


# ---------------------------------------------------------------------------
# the master integrates Model Exchange FMUs


def _loop(duffing, sc, **kw):
    wiring = closed_loop_wiring(2)
    return CoSimulation({"plant": duffing.plant_fmu, "controller": duffing.controller_fmu},
                        wiring.connections, step=sc.step, stop_time=sc.stop_time,
                        parameters=closed_loop_start_values(sc), record=wiring.record, **kw)


def test_the_masters_rk4_gives_the_cosimulation_loop_bit_for_bit(duffing):
    """The closed loop with the plant through Model Exchange under the master's RK4 (the
    plant's own substeps and operation order): its Co-Simulation loop, bit for bit; CVODE
    to 1e-6 (the disturbance off: the master does not handle time events)."""
    sc = load_scenario("duffing").with_overrides({"plant.w_amplitude": 0.0, "stop_time": 2.0})
    runs = {}
    for kind, kw in (("cs", {}),
                     ("rk4", {"model_exchange": {"plant": Integrator(
                         "rk4", sc.plant_params.internal_step)}}),
                     ("cvode", {"model_exchange": {"plant": Integrator("cvode", 1e-2, 1e-10)}})):
        with _loop(duffing, sc, **kw) as loop:
            runs[kind] = loop.run().table
    for c in ("x1", "x2", "u", "sigma", "k", "w"):
        np.testing.assert_array_equal(runs["rk4"][c], runs["cs"][c], err_msg=c)
        np.testing.assert_allclose(runs["cvode"][c], runs["cs"][c], rtol=0, atol=1e-6,
                                   err_msg=c)
    assert np.abs(runs["cs"]["x1"]).max() > 0.5


def test_the_master_refuses_a_time_event(duffing):
    sc = load_scenario("duffing").with_overrides({"stop_time": 0.1})
    with _loop(duffing, sc, model_exchange={"plant": Integrator()}) as loop:
        with pytest.raises(EventNotSupported, match=r"FMU instance 'plant': the FMU announces "
                                                    r"a time event at t = 0.01 s; the master "
                                                    r"integrates Model Exchange FMUs without "
                                                    r"event handling") as err:
            loop.run()
    assert err.value.result is not None and len(err.value.result.table) == 0


def test_an_fmu_with_event_indicators_is_refused(native_fmus, tmp_path):
    """The plant FMU with an event indicator declared (a copy whose model description says
    so): the master refuses its Model Exchange interface when the instance is created."""
    res = native_fmus("duffing")
    copy = tmp_path / "Plant.fmu"
    with zipfile.ZipFile(res.plant_fmu) as zin, zipfile.ZipFile(copy, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "modelDescription.xml":
                data = data.replace(b'numberOfEventIndicators="0"',
                                    b'numberOfEventIndicators="1"')
            zout.writestr(item, data)
    sc = load_scenario("duffing")
    wiring = closed_loop_wiring(2)
    with pytest.raises(ConfigurationError, match=r"cannot run through Model Exchange: it has 1 "
                                                 r"event indicator \(state events\)"):
        CoSimulation({"plant": copy, "controller": res.controller_fmu}, wiring.connections,
                     step=sc.step, model_exchange={"plant": Integrator()})


def test_model_exchange_asked_of_a_cosimulation_only_fmu(native_fmus):
    res = native_fmus("duffing")
    with pytest.raises(ConfigurationError, match=r"must be an FMI 2.0 or 3.0 model exchange "
                                                 r"FMU, got fmiVersion '2.0' without "
                                                 r"ModelExchange"):
        CoSimulation({"controller": res.controller_fmu}, step=1e-3,
                     model_exchange={"controller": Integrator()})
    with pytest.raises(ConfigurationError, match=r"name instances that do not exist: \['x'\]"):
        CoSimulation({"controller": res.controller_fmu}, step=1e-3,
                     model_exchange={"x": Integrator()})


@pytest.mark.parametrize("kwargs, message", [
    ({"method": "euler"}, r"integrator method = 'euler' is not allowed; allowed: rk4, cvode"),
    ({"internal_step": 0.0}, r"integrator internal_step = 0.0 is not allowed"),
    ({"tolerance": 1.5}, r"integrator tolerance = 1.5 is not allowed: it must be a finite "
                         r"number > 0 and < 1"),
])
def test_the_integrator_settings_are_checked(kwargs, message):
    with pytest.raises(ConfigurationError, match=message):
        Integrator(**kwargs)


def test_a_diverging_model_exchange_plant_is_reported_as_diverged(duffing):
    """Non-finite derivatives stop the run with an error in the category logDiverged (the
    studies' typed cause)."""
    from tpsmc.runtime.variables import LOG_DIVERGED
    sc = load_scenario("duffing").with_overrides({"plant.w_amplitude": 0.0, "stop_time": 1.0})
    wiring = closed_loop_wiring(2)
    params = closed_loop_start_values(sc)
    params["plant.x0[1]"] = 1e200  # x1^3 overflows
    with CoSimulation({"plant": duffing.plant_fmu, "controller": duffing.controller_fmu},
                      wiring.connections, step=sc.step, stop_time=sc.stop_time,
                      parameters=params, record=wiring.record,
                      model_exchange={"plant": Integrator()}) as loop:
        res = loop.run(on_error="return")
        logged = "\n".join(loop.messages("plant") + loop.messages("controller"))
    assert not res.success
    assert f"] {LOG_DIVERGED}: " in logged, logged

