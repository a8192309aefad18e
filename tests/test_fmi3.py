"""The native FMUs as FMI 3.0, and the binaries of every platform.

References: the native FMI 2.0 units of the same scenario (the FMI 3.0 units must
give their trajectories to 1e-12; bit for bit observed), the variable tables
(the FMI 3.0 arrays are their rows grouped), ``fmpy validate``, binutils'
``readelf`` and ``file`` for the binary checks, and the C hosts
``tests/native_host/host.c`` / ``host3.c`` (the FMI 3.0 one also cross-compiled
for Windows and run under wine).

The tests here are of the array layout (``fmi3_arrays=True``, the "native3a"
fixtures); the default scalar layout has the FMI 2.0 interface, and every
invalid-input and state case of the FMI 2.0 units runs on it: the ``fmu_build``
tests of ``tests/test_fmu.py`` take the "native3" build (through
``fmu_cases.Fmi3Adapter``); tests/test_third_party_hosts.py runs it in the hosts.  Tests that need zig, wine or
readelf skip with the reason where those are missing
(``tests/native_host/run_wine_check.sh`` installs wine and zig and runs them).
"""

import re
import shutil
import subprocess
from pathlib import Path

import hosts
import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu

from fmu_cases import COLS, ERROR, NO_NATIVE, OUT, Instance, run_loop, status_of
from tpsmc.export import model_description as fmi_md
from tpsmc.runtime import variables as fv
from tpsmc.export import binaries, toolchain
from tpsmc.cli.build import main as build_main
from tpsmc.export import native as nb
from tpsmc.cosim.fmi import ConfigurationError
from tpsmc.scenario import PAPER_SCENARIOS, load_scenario

pytestmark = pytest.mark.skipif(not nb.native_available(), reason=NO_NATIVE)

#: Scenarios whose FMI 3.0 trajectories are compared with the FMI 2.0 ones; a plant
#: file's scenario can be appended here.
#: FMI 3.0 against FMI 2.0 through FMPy's FMU3Slave: the paper's scenarios and a plant file
TRAJECTORY_SCENARIOS = [*PAPER_SCENARIOS, "tora", "pendulum"]
NO_ZIG = "the cross compiler is not installed (pip install ziglang)"
NO_WINE = "wine is not installed (apt-get install wine64; see tests/native_host/run_wine_check.sh)"


def _wine():
    return shutil.which("wine64") or shutil.which("wine")


# ---------------------------------------------------------------------------
# an FMI 3.0 closed loop through FMPy's FMU3Slave, arrays as arrays


class Unit3:
    def __init__(self, unpacked, name, loggingOn=True):
        udir, md = unpacked
        self.md = md
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.size = {v.name: int(np.prod([int(d.start) for d in v.dimensions]))
                     if v.dimensions else 1 for v in md.modelVariables}
        self.log = []
        self.cb = lambda env, status, cat, msg: self.log.append((status, cat.decode(),
                                                                msg.decode()))
        self.s = FMU3Slave(guid=md.guid, unzipDirectory=udir,
                           modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self.s.instantiate(loggingOn=loggingOn, logMessage=self.cb)

    def init(self, t0=0.0):
        self.s.enterInitializationMode(startTime=t0)
        self.s.exitInitializationMode()
        return self

    def errors(self):
        return [m for s, c, m in self.log if s == ERROR]


def loop3(ctrl, plant, h, n):
    """The Gauss-Seidel loop of fmu_cases.run_loop, rows in COLS."""
    rows = []
    xw_vr = [plant.vr["x"], plant.vr["w"]]
    out_vr = [ctrl.vr[name] for name in OUT]
    m = plant.size["x"]
    for k in range(n + 1):
        t = k * h
        xw = plant.s.getFloat64(xw_vr, nValues=m + 1)
        ctrl.s.setFloat64([ctrl.vr["x"]], xw[:m])
        out = ctrl.s.getFloat64(out_vr)
        plant.s.setFloat64([plant.vr["u"]], [out[0]])
        rows.append([t] + xw[:m] + out + [xw[m]])
        if k < n:
            for u in (ctrl, plant):
                flags = u.s.doStep(t, h)
                assert flags[:3] == (False, False, False)
                assert flags[3] == pytest.approx(t + h, abs=1e-15)
    return np.array(rows)


@pytest.mark.parametrize("name", TRAJECTORY_SCENARIOS)
def test_fmi3_units_give_the_fmi2_trajectories(native3a_extracted, native_extracted, name):
    h = load_scenario(name).step
    n = 1000
    c3, p3 = (Unit3(native3a_extracted(name)[k], f"{k}3", loggingOn=False).init()
              for k in ("controller", "plant"))
    got = loop3(c3, p3, h, n)
    c2 = Instance(native_extracted(name)["controller"], "c2").init()
    p2 = Instance(native_extracted(name)["plant"], "p2").init()
    ref = run_loop(c2, p2, h, 0, n)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
    assert np.array_equal(got, ref)  # observed: bit for bit
    assert np.all(np.isfinite(got)) and np.ptp(got[:, 1]) > 0


@pytest.mark.parametrize("name", ["fig12", "fig34", "pendulum"])
def test_fmi3_array_fmus_pass_fmpy_validate(native3a_fmus, name):
    """The array layout (--fmi3-arrays); the scalar one is in test_fmu.py with every kind."""
    res = native3a_fmus(name)
    for path in (res.controller_fmu, res.plant_fmu):
        assert validate_fmu(str(path)) == [], path


def test_fmi3_model_description_groups_the_table_rows(native3a_fmus, native_fmus):
    res3, res2 = native3a_fmus("fig34"), native_fmus("fig34")
    for part in ("controller", "plant"):
        md3 = read_model_description(getattr(res3, f"{part}_fmu"))
        md2 = read_model_description(getattr(res2, f"{part}_fmu"))
        assert md3.fmiVersion == "3.0" and md3.coSimulation.canGetAndSetFMUstate
        table = res3.controller_table if part == "controller" else res3.plant_table
        by_name = {v.name: v for v in md3.modelVariables}
        assert by_name["time"].causality == "independent"
        assert by_name["time"].valueReference == len(table)
        rows2 = {v.name: v for v in md2.modelVariables}
        for var in fmi_md.fmi3_variables(table):
            v3 = by_name[var.name]
            assert [d.start for d in v3.dimensions] == list(var.dims)
            assert v3.valueReference == rows2[var.rows[0].name].valueReference
            assert v3.causality == var.rows[0].causality
            assert v3.unit == (var.rows[0].unit or None)
            if var.rows[0].start is not None:
                starts = str(v3.start).split() if var.dims else [v3.start]
                assert [float(s) for s in starts] == [float(r.start) for r in var.rows]
        assert sorted(u.variable.name for u in md3.outputs) == sorted(
            {fi.name for fi in fmi_md.fmi3_variables(table) if fi.rows[0].causality == "output"})
    ctrl = {v.name: v for v in read_model_description(res3.controller_fmu).modelVariables}
    r = sum(1 for v in res3.controller_table if re.fullmatch(r"K\[\d+,1\]", v.name))
    assert [d.start for d in ctrl["K"].dimensions] == [r, 3]
    assert ctrl["surface"].type == "Int32" and ctrl["x"].type == "Float64"
    files = fmi_md.read_fmu(res3.controller_fmu)
    assert b'<SourceFile name="fmi3_glue.c"/>' in files["sources/buildDescription.xml"]
    assert "sources/fmi2_glue.c" not in files and "sources/fmi3Functions.h" in files


def test_fmi3_grouping_refuses_rows_that_are_not_one_array():
    base = dict(causality="parameter", variability="tunable", type="Real", start=1.0, unit="1",
                description="d", field="f", initial=None)
    mk = lambda rows: tuple(fv.Variable(name=n, vr=i, **base) for i, n in enumerate(rows))
    assert [v.dims for v in fmi_md.fmi3_variables(mk(["a[1]", "a[2]", "b"]))] == [(2,), ()]
    assert fmi_md.fmi3_variables(mk(["K[1,1]", "K[1,2]", "K[2,1]", "K[2,2]"]))[0].dims == (2, 2)
    with pytest.raises(ValueError, match="must be contiguous"):
        fmi_md.fmi3_variables(mk(["a[1]", "b", "a[2]"]))
    with pytest.raises(ValueError, match="not the full grid"):
        fmi_md.fmi3_variables(mk(["a[1]", "a[3]"]))


# ---------------------------------------------------------------------------
# FMI 3.0 rules the FMI 2.0 tests do not cover


def test_fmi3_calls_follow_the_fmi3_state_machine(native3a_extracted):
    fm = native3a_extracted("fig34")
    c = Unit3(fm["controller"], "sm")
    # no get in Instantiated; no Terminate before Step Mode
    assert status_of(c.s.getFloat64, [c.vr["u"]]) == ERROR
    assert "fmi3GetFloat64 is not allowed in state Instantiated" in c.errors()[-1]
    assert status_of(c.s.terminate) == ERROR
    # no structural parameters, no Event Mode
    assert status_of(c.s.enterConfigurationMode) == ERROR
    assert "no structural parameters" in c.errors()[-1]
    assert status_of(c.s.enterEventMode) == ERROR
    assert "hasEventMode = false" in c.errors()[-1]
    c.init()
    # nValues must be the arrays' sizes
    assert status_of(c.s.getFloat64, [c.vr["x"]], 1) == ERROR
    assert "nValues = 1 does not match the 3 values" in c.errors()[-1]
    assert c.s.getFloat64([c.vr["x"], c.vr["time"]], nValues=4) == [0.0, 0.0, 0.0, 0.0]
    assert status_of(c.s.setFloat64, [c.vr["time"]], [1.0]) == ERROR
    assert status_of(c.s.getInt32, [c.vr["x"]]) == ERROR  # a Float64 is not an Int32
    assert "unknown Int32 value reference 0" in c.errors()[-1]
    assert status_of(c.s.enterStepMode) == ERROR
    assert status_of(c.s.getFloat32, [c.vr["u"]]) == ERROR
    assert "no Float32 variables" in c.errors()[-1]
    c.s.terminate()
    assert c.s.getFloat64([c.vr["k"]]) == [load_scenario("fig34").smc.k0]  # get in Terminated
    c.s.freeInstance()


def test_fmi3_instantiation_refuses_what_the_fmu_does_not_provide(native3a_extracted):
    udir, md = native3a_extracted("fig34")["plant"]
    log = []
    cb = lambda env, status, cat, msg: log.append(msg.decode())
    for kw, text in (({"eventModeUsed": True}, "eventModeUsed = true is not allowed"),
                     ({"requiredIntermediateVariables": [1]}, "provides no intermediate update")):
        s = FMU3Slave(guid=md.guid, unzipDirectory=udir,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="no")
        with pytest.raises(Exception, match="Failed to instantiate"):
            s.instantiate(logMessage=cb, **kw)
        assert text in log[-1]
    s = FMU3Slave(guid="{wrong}", unzipDirectory=udir,
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="no")
    with pytest.raises(Exception, match="Failed to instantiate"):
        s.instantiate(logMessage=cb)
    assert "instantiation token '{wrong}' does not match" in log[-1]


# ---------------------------------------------------------------------------
# binaries: the checks, against binutils and file(1)


def _readelf(path, *args):
    return subprocess.run(["readelf", *args, str(path)], capture_output=True, text=True,
                          check=True).stdout


@pytest.mark.parametrize("version", [2, 3])
def test_binary_reader_agrees_with_readelf(native_extracted, native3a_extracted, version):
    if shutil.which("readelf") is None:
        pytest.skip("readelf (binutils) is not installed")
    ext = native_extracted if version == 2 else native3a_extracted
    udir, md = ext("fig34")["controller"]
    folder = toolchain.binary_folder(toolchain.HOST_PLATFORM, version)
    so = Path(udir) / "binaries" / folder / f"{md.coSimulation.modelIdentifier}.so"
    info = binaries.inspect_binary(so)
    needed = re.findall(r"\(NEEDED\)\s+Shared library: \[([^\]]+)\]", _readelf(so, "-d"))
    assert list(info.imports) == needed
    dyn = _readelf(so, "--dyn-syms", "-W")
    defined = {m[1] for m in re.findall(r"(GLOBAL|WEAK)\s+DEFAULT\s+\d+\s+(\S+)", dyn)}
    assert info.exports == defined
    assert (info.format, info.arch, info.shared) == ("elf", "x86_64", True)
    assert binaries.check_binary(so.read_bytes(), toolchain.HOST_PLATFORM, version) == []
    other = 3 if version == 2 else 2
    problems = binaries.check_binary(so.read_bytes(), toolchain.HOST_PLATFORM, other)
    assert any(f"FMI {other}.0 functions not exported" in p for p in problems)
    assert any("beyond the FMI" in p for p in problems)
    assert binaries.check_binary(b"\x7fELF" + bytes(8), "x86_64-linux", 2)[0].startswith(
        "x86_64-linux: ")
    assert "not an ELF, PE or 64-bit Mach-O" in binaries.check_binary(b"hello", "x86_64-linux",
                                                                      2)[0]


@pytest.fixture(scope="session")
def all_platforms(tmp_path_factory, scenario_design):
    """fig34 built for every platform, FMI 3.0 (array layout, for the array host
    configuration of ``host3_config``) and 2.0 (needs zig)."""
    if not toolchain.cross_available():
        pytest.skip(NO_ZIG)
    out = {}
    for version in (3, 2):
        d = tmp_path_factory.mktemp(f"all{version}")
        out[version] = nb.build_native(load_scenario("fig34"), d, design=scenario_design("fig34"),
                                       fmi_version=version, platforms="all",
                                       fmi3_arrays=version == 3)
    return out


_FILE_SAYS = {"x86_64-linux": "ELF 64-bit LSB shared object, x86-64",
              "aarch64-linux": "ELF 64-bit LSB shared object, ARM aarch64",
              "x86_64-windows": "PE32+ executable (DLL)", "x86_64-darwin": "Mach-O 64-bit x86_64",
              "aarch64-darwin": "Mach-O 64-bit arm64"}


@pytest.mark.parametrize("version", [3, 2])
def test_every_platform_binary_passes_its_checks(all_platforms, version, tmp_path):
    res = all_platforms[version]
    assert res.platforms == tuple(toolchain.PLATFORMS)
    for fmu in (res.controller_fmu, res.plant_fmu):
        files = fmi_md.read_fmu(fmu)
        assert validate_fmu(str(fmu)) == []
        ident = read_model_description(fmu).coSimulation.modelIdentifier
        for name, plat in toolchain.PLATFORMS.items():
            arc = f"binaries/{toolchain.binary_folder(name, version)}/{ident}{plat.suffix}"
            data = files[arc]
            assert binaries.check_binary(data, name, version) == [], arc
            info = binaries.inspect_binary(data)
            assert (info.format, info.arch) == (plat.format, plat.arch)
            assert not any("python" in lib.lower() for lib in info.imports)
            if shutil.which("file"):
                p = tmp_path / Path(arc).name
                p.write_bytes(data)
                assert _FILE_SAYS[name] in subprocess.run(["file", "-b", str(p)],
                                                          capture_output=True, text=True).stdout
        # the sources stay declared for users who compile themselves
        srcs = nb.compiled_sources("controller" if "Controller" in ident else "plant", version)
        assert all(f"sources/{s}" in files for s in srcs)
    # FMI 2.0 folders: linux64, win64, darwin64, and the 3.0 tuples for arm64
    if version == 2:
        names = {n.split("/")[1] for n in fmi_md.read_fmu(res.plant_fmu) if
                 n.startswith("binaries/")}
        assert names == {"linux64", "win64", "darwin64", "aarch64-linux", "aarch64-darwin"}


def test_cross_builds_are_reproducible(all_platforms, scenario_design, tmp_path):
    again = nb.build_native(load_scenario("fig34"), tmp_path, design=scenario_design("fig34"),
                            fmi_version=3, platforms="all", fmi3_arrays=True)
    for a, b in ((again.controller_fmu, all_platforms[3].controller_fmu),
                 (again.plant_fmu, all_platforms[3].plant_fmu)):
        assert a.read_bytes() == b.read_bytes(), a.name


def test_without_the_cross_compiler_the_host_is_built_with_a_note(monkeypatch, scenario_design,
                                                                  tmp_path, capsys):
    monkeypatch.setattr(toolchain, "zig_command", lambda: None)
    with pytest.warns(UserWarning, match="pip install ziglang"):
        res = nb.build_native(load_scenario("fig34"), tmp_path / "a",
                              design=scenario_design("fig34"), fmi_version=3,
                              platforms="x86_64-windows,x86_64-linux")
    assert res.platforms == ("x86_64-linux",) and "x86_64-windows" in res.notes[0]
    with pytest.raises(nb.NativeBuildError, match="no cross compiler for x86_64-darwin"):
        nb.compile_sources(tmp_path, "plant", tmp_path / "x.dylib", platform="x86_64-darwin")


def test_platform_and_version_options_are_validated(capsys, tmp_path):
    assert toolchain.parse_platforms("all") == tuple(toolchain.PLATFORMS)
    assert toolchain.parse_platforms("x86_64-windows,host") == ("x86_64-linux", "x86_64-windows")
    with pytest.raises(toolchain.ToolchainError, match=r"unknown platform 'win64'; allowed: all, "
                                                       r"host or a comma-separated list of "
                                                       r"x86_64-linux, aarch64-linux"):
        toolchain.parse_platforms("win64")
    with pytest.raises(nb.NativeBuildError, match=r"fmi_version = 4 is not allowed; allowed: 2, 3"):
        nb.build_native("fig34", tmp_path, fmi_version=4)
    for argv, text in ((["--fmi-version", "3", "--pythonfmu"], "FMI 3.0 is native-only"),
                       (["--platforms", "riscv64-linux"], "--platforms = 'riscv64-linux': "
                                                          "unknown platform"),
                       (["--pythonfmu", "--platforms", "all"], "applies to native FMUs")):
        assert build_main([*argv, "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err
        assert text in err and "Traceback" not in err
    with pytest.raises(SystemExit) as exc:
        build_main(["--fmi-version", "4"])
    assert exc.value.code == 2


def test_ssp_and_container_refuse_fmi3_units_plainly(native3a_fmus, scenario_design,
                                                     tmp_path):
    """FMPy's SSP simulator is FMI 2.0 only; FMPy's container maps a container variable to a
    whole component variable, so the container's element-wise interface (plant.x[1],
    controller.K[1,2]) cannot be built over FMI 3.0 arrays (docs/cosimulation.md)."""
    from tpsmc.cosim.container import build_container
    from tpsmc.cosim.ssp import export_ssp
    res = native3a_fmus("fig34")
    sc = load_scenario("fig34")
    with pytest.raises(ConfigurationError, match="container export does not support FMI 3.0"):
        build_container(res, sc, tmp_path / "c.fmu", design=scenario_design("fig34"))
    with pytest.raises(ConfigurationError, match="SSP export does not support FMI 3.0"):
        export_ssp(tmp_path / "loop.ssp", {"controller": res.controller_fmu,
                                           "plant": res.plant_fmu},
                   connections=fv.closed_loop_wiring(3).connections)


# ---------------------------------------------------------------------------
# the master over FMI 3.0 units (its per-version adapter): the FMI 2.0 closed loop


def _table(res):
    return np.column_stack([res.table[c] for c in res.table.dtype.names])


@pytest.mark.parametrize("name", TRAJECTORY_SCENARIOS)
def test_the_master_runs_the_fmi3_closed_loop_as_the_fmi2_one(native3a_fmus, native_fmus,
                                                              scenario_design, name):
    """closed_loop over the FMI 3.0 units equals closed_loop over the FMI 2.0 units bit for
    bit, with array elements set as start values (controller.K[1,2], plant.x0[2]: FMI 3.0
    writes the whole array, the other elements at their start values), and again after
    fmi3Reset."""
    from tpsmc.cosim.closed_loop import closed_loop
    sc = load_scenario(name).with_overrides({"stop_time": 2.0})
    extra = {"controller.K[1,2]": 0.9, "plant.x0[2]": 0.05}
    runs = {}
    for kind, fmus in (("fmi2", native_fmus), ("fmi3", native3a_fmus)):
        with closed_loop(fmus(name), sc, design=scenario_design(name),
                         parameters=extra) as cl:
            first, second = cl.run(), cl.run()
        assert first.success and np.array_equal(_table(first), _table(second))
        runs[kind] = first
    assert runs["fmi3"].table.dtype == runs["fmi2"].table.dtype
    assert np.array_equal(_table(runs["fmi3"]), _table(runs["fmi2"]))
    assert np.ptp(runs["fmi3"]["x1"]) > 0 and len(runs["fmi3"].table) == 2001
    # the start values arrived: a different K[1,2] gives a different trajectory
    with closed_loop(native3a_fmus(name), sc, design=scenario_design(name)) as cl:
        assert not np.array_equal(_table(cl.run()), _table(runs["fmi3"]))


def test_a_partly_connected_fmi3_input_array_keeps_its_other_elements(native3a_fmus,
                                                                      native_fmus):
    """Only x[1] and x[2] of the controller are connected; x[3] is a start value of the
    run (0.2).  FMI 3.0 writes x whole each step: x[3] must stay 0.2 as in FMI 2.0."""
    from tpsmc.cosim.master import CoSimulation
    conns = [("plant.x[1]", "controller.x[1]"), ("plant.x[2]", "controller.x[2]"),
             ("controller.u", "plant.u")]
    out = {}
    for kind, fmus in (("fmi2", native_fmus), ("fmi3", native3a_fmus)):
        res = fmus("fig34")
        with CoSimulation({"plant": res.plant_fmu, "controller": res.controller_fmu}, conns,
                          step=1e-3, stop_time=0.5,
                          record={"x3": "plant.x[3]", "u": "controller.u",
                                  "sigma": "controller.sigma"}) as cs:
            out[kind] = cs.run(start_values={"controller.x[3]": 0.2})
    assert np.array_equal(_table(out["fmi3"]), _table(out["fmi2"]))
    full = {}
    res = native3a_fmus("fig34")
    with CoSimulation({"plant": res.plant_fmu, "controller": res.controller_fmu},
                      conns + [("plant.x[3]", "controller.x[3]")], step=1e-3, stop_time=0.5,
                      record={"u": "controller.u"}) as cs:
        full = cs.run()
    assert not np.array_equal(full["u"], out["fmi3"]["u"])  # x[3] = 0.2 mattered


def test_an_fmi3_unit_failing_mid_run_reports_like_fmi2(native3a_fmus, scenario_design):
    from tpsmc.cosim.closed_loop import closed_loop
    from tpsmc.cosim.fmi import FMUCallError
    sc = load_scenario("fig34").with_overrides({"stop_time": 1.0, "plant.x0[3]": -30.0})
    with closed_loop(native3a_fmus("fig34"), sc, design=scenario_design("fig34")) as cl:
        with pytest.raises(FMUCallError) as info:
            cl.run()
        err = info.value
        assert (err.instance, err.call, err.status) == ("controller", "fmi3DoStep", 3)
        assert err.time == pytest.approx(0.885)
        assert any("is outside the domain [-3.0, 3.0]" in m for m in err.messages)
        assert len(err.result.table) == 886
        assert cl.run(start_values={"plant.x0[3]": -0.35}).success  # instantiated anew


def test_simulate_fmus_runs_fmi3_units(native3a_fmus, native_fmus, tmp_path, capsys):
    from tpsmc.cli import main
    from tpsmc.result import read_csv
    for kind, fmus in (("fmi2", native_fmus), ("fmi3", native3a_fmus)):
        assert main(["simulate", "--scenario", "fig12", "--fmus", str(fmus("fig12").out_dir),
                     "--stop-time", "0.5", "--out", str(tmp_path / kind), "--no-plot",
                     "--set", "controller.ref_sin[1]=0.5"]) == 0
    capsys.readouterr()
    a, b = (read_csv(tmp_path / k / "fig12.csv") for k in ("fmi2", "fmi3"))
    assert len(a) == 501 and all(np.array_equal(a[c], b[c]) for c in a.dtype.names)


# ---------------------------------------------------------------------------
# the C host (FMI 3.0), natively and cross-compiled for Windows under wine


def host3_config(extracted, name, n, platform="x86_64-linux", lib_dir=None):
    sc = load_scenario(name)
    fm = extracted(name)
    lines, vr = [], {}
    for part in ("plant", "controller"):
        udir, md = fm[part]
        plat = toolchain.PLATFORMS[platform]
        lib = Path(udir) / "binaries" / platform / f"{md.coSimulation.modelIdentifier}{plat.suffix}"
        if lib_dir is not None:
            lib = lib_dir(lib)
        lines.append(f"fmu {part} {lib} {md.guid}")
        vr[part] = {v.name: v.valueReference for v in md.modelVariables}
        lines.append(f"array {part} {vr[part]['x']} 3")
    for j in range(3):
        lines.append(f"connect plant {vr['plant']['x']}:{j} controller {vr['controller']['x']}:{j}")
    lines.append(f"connect controller {vr['controller']['u']} plant {vr['plant']['u']}")
    lines.append("order controller plant")
    for col in COLS[1:]:
        if col in ("x1", "x2", "x3"):
            lines.append(f"record plant {vr['plant']['x']}:{int(col[1]) - 1} {col}")
        else:
            part = "plant" if col == "w" else "controller"
            lines.append(f"record {part} {vr[part][col]} {col}")
    lines.append(f"run 0 {sc.step!r} {n}")
    return "\n".join(lines) + "\n"


def _compile_host3(out, target=None):
    return hosts.compile_c_host("host3.c", out, target=target)


def _rows(stdout):
    lines = stdout.strip().splitlines()
    assert lines[0].split(",") == [f'"{c}"' for c in COLS]
    return np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])


@pytest.mark.parametrize("name", PAPER_SCENARIOS)
def test_host3_without_python_runs_the_fmi3_loop_as_fmi2(native3a_extracted, native_extracted,
                                                         name, tmp_path):
    host = _compile_host3(tmp_path / "host3")
    n = round(load_scenario(name).stop_time / load_scenario(name).step)  # the whole horizon
    cfg = tmp_path / "loop.cfg"
    cfg.write_text(host3_config(native3a_extracted, name, n) + "checkpoint 400\nreset\n")
    proc = subprocess.run([str(host), str(cfg)], capture_output=True, text=True, env={},
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = _rows(proc.stdout)
    c2 = Instance(native_extracted(name)["controller"], "hc2").init()
    p2 = Instance(native_extracted(name)["plant"], "hp2").init()
    ref = run_loop(c2, p2, load_scenario(name).step, 0, min(n, 2000))
    np.testing.assert_allclose(got[:len(ref)], ref, rtol=0, atol=1e-12)
    assert "checkpoint replay: rows 400.." in proc.stderr and "reset replay: rows 0.." in proc.stderr
    loaded = [ln for ln in proc.stderr.splitlines() if ln.startswith("loaded: ")]
    assert any("TPSMC_Controller_native.so" in ln for ln in loaded)
    assert not any("python" in ln.lower() for ln in loaded), loaded


def test_windows_binary_runs_under_wine_as_on_linux(all_platforms, tmp_path_factory, tmp_path):
    if _wine() is None:
        pytest.skip(NO_WINE)
    from fmpy import extract
    res = all_platforms[3]
    unpacked = {part: (extract(str(p), unzipdir=tmp_path / part), read_model_description(p))
                for part, p in (("controller", res.controller_fmu), ("plant", res.plant_fmu))}
    n = 2000
    linux = _compile_host3(tmp_path / "host3")
    cfg = tmp_path / "linux.cfg"
    cfg.write_text(host3_config(lambda _: unpacked, "fig34", n))
    ref = subprocess.run([str(linux), str(cfg)], capture_output=True, text=True, check=True)
    exe = _compile_host3(tmp_path / "host3.exe", target="x86_64-windows-gnu")
    wcfg = tmp_path / "win.cfg"
    wcfg.write_text(host3_config(lambda _: unpacked, "fig34", n, platform="x86_64-windows",
                                 lib_dir=lambda p: "Z:" + str(p).replace("/", "\\")))
    env = {"WINEPREFIX": str(tmp_path_factory.mktemp("wineprefix")), "WINEDEBUG": "-all",
           "HOME": str(tmp_path), "PATH": "/usr/bin:/bin"}
    proc = subprocess.run([_wine(), str(exe), str(wcfg)], capture_output=True, text=True,
                          env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    got, want = _rows(proc.stdout), _rows(ref.stdout)
    assert got.shape == want.shape == (n + 1, len(COLS))
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    print(f"wine: {n} steps, max |windows - linux| = {np.abs(got - want).max():.3g}")


FMUSIM = Path("/work/fmusim-bin/fmusim")


def test_fmusim_runs_the_fmi3_plant_as_the_fmi2_one(native3a_fmus, native_fmus, tmp_path):
    """fmusim (an independent, strict FMI 2.0/3.0 host): the same plant rows from both."""
    exe = shutil.which("fmusim") or (str(FMUSIM) if FMUSIM.is_file() else None)
    if exe is None:
        pytest.skip("fmusim is not installed (shared/tools/fmusim/build.sh)")
    rows = {}
    for version, res in ((2, native_fmus("fig34")), (3, native3a_fmus("fig34"))):
        out = tmp_path / f"plant{version}.csv"
        proc = subprocess.run([exe, "--interface-type", "cs", "--stop-time", "1",
                               "--output-interval", "1e-3", "--start-value", "u", "0.5",
                               "--output-file", str(out), "--log-level", "warning",
                               str(res.plant_fmu)], capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        lines = out.read_text().strip().splitlines()[1:]
        rows[version] = np.array([[float(x) for x in re.split(r"[, ]", ln)] for ln in lines])
    assert rows[3].shape == rows[2].shape == (1001, 5)
    np.testing.assert_allclose(rows[3], rows[2], rtol=0, atol=1e-12)
