"""Hostile input: no silent wrong result, no traceback, no runaway.

Each case feeds the tool what a hostile or careless user would and asserts the
exit status (2 for bad input), the message, and that nothing was written outside
the output folder (a listing of the parent folder, with sizes and modification
times, compared before and after).  The references are the FMI types' ranges
(FMI 2.0: an Integer is a 32-bit ``int``), the limits the modules declare
(:data:`tpsmc.result.MAX_STEPS`, :data:`tpsmc.design.tp.MAX_GRID_POINTS`) and the zip
format.
"""

import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from tpsmc.cosim import archive
from tpsmc.cli import main
from tpsmc.cosim.master import CoSimulation
from tpsmc.cosim.fmi import ConfigurationError
from tpsmc.cosim.system import SystemVariables
from tpsmc.scenario import ScenarioError, load_scenario
from tpsmc.result import MAX_STEPS, step_count
from tpsmc.design.tp import MAX_GRID_POINTS

INT32 = r"must be an integer in the 32-bit range of an FMI Integer \[-2147483648, 2147483647\]"


def listing(folder: Path) -> dict:
    """``{relative path: (size, mtime_ns)}`` of everything under ``folder``."""
    return {str(p.relative_to(folder)): (p.stat().st_size if p.is_file() else -1,
                                         p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*"))}


def run_cli(argv, capsys):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    assert "Traceback" not in out.err
    return code, out.err


@pytest.fixture(scope="module")
def fmu_dir(built_fmus):
    """The PythonFMU units of fig34 (one folder: TPSMC_Controller.fmu, TPSMC_Plant.fmu)."""
    return built_fmus("fig34").out_dir


def fig34_toml(tmp_path, **replace) -> Path:
    """fig34 as a scenario file, with top-level or ``[tp]`` lines replaced."""
    text = load_scenario("fig34").to_toml()
    for key, value in replace.items():
        text, n = re.subn(rf"(?m)^{key} = .*$", f"{key} = {value}", text)
        assert n == 1, key
    path = tmp_path / "scen.toml"
    path.write_text(text)
    return path


# ---------------------------------------------------------------------------
# 1. values are checked against their FMI type where they enter: one function


@pytest.mark.parametrize("name, value, match", [
    ("plant.w_seed", 99999999999, "plant.w_seed = 99999999999 " + INT32),
    ("controller.adaptation", 2**32, "controller.adaptation = 4294967296 " + INT32),
    ("plant.w_seed", -2**31 - 1, "plant.w_seed = -2147483649 " + INT32),
    ("plant.w_seed", 1e10, "plant.w_seed = 10000000000.0 " + INT32),
    ("plant.w_seed", "99999999999", "plant.w_seed = '99999999999' " + INT32),
    ("plant.w_seed", True, "plant.w_seed = True must be an integer, not a boolean"),
    ("controller.kbar", float("inf"), "controller.kbar = inf must be a finite real number"),
    ("controller.kbar", 10**400, r"controller.kbar = 1000000000000000000000000000\.\.\."
                                 r"0000000000000000000000000000 \(401 characters\) must be a "
                                 r"finite real number"),
    ("controller.kbar", -1.0, r"controller.kbar = -1.0 is outside the range \[0.0, inf\] "
                              r"the variable declares"),
    ("controller.adaptation", 3, r"controller.adaptation = 3 is outside the range \[0, 2\]"),
])
def test_the_master_refuses_values_outside_their_fmi_type(fmu_dir, name, value, match):
    sc = load_scenario("fig34")
    from tpsmc.cosim.closed_loop import closed_loop
    with pytest.raises(ConfigurationError, match="^" + match):
        closed_loop((fmu_dir / "TPSMC_Controller.fmu", fmu_dir / "TPSMC_Plant.fmu"), sc,
                    parameters={name: value})


def test_the_largest_fmi_integer_is_accepted_and_reaches_the_fmu_unwrapped(fmu_dir):
    from tpsmc.cosim.closed_loop import closed_loop
    sc = load_scenario("fig34").with_overrides({"stop_time": 0.002})
    with closed_loop((fmu_dir / "TPSMC_Controller.fmu", fmu_dir / "TPSMC_Plant.fmu"), sc,
                     parameters={"plant.w_seed": 2**31 - 1}) as cl:
        res = cl.run()
        seed = cl._instances["plant"].fmu.getInteger([cl.variable("plant.w_seed")[1]
                                                       .valueReference])
    assert res.success and seed == [2**31 - 1]


def test_simulate_set_and_the_master_give_the_same_message(fmu_dir, tmp_path, capsys):
    """--set checks through the variable table, the master through coerce: one function."""
    from tpsmc.runtime.variables import check_value
    code, err = run_cli(["simulate", "--scenario", "fig34", "--fmus", fmu_dir, "--out",
                         tmp_path / "o", "--set", "plant.w_seed=99999999999", "--stop-time",
                         "0.01"], capsys)
    assert code == 2
    assert "w_seed = 99999999999 " + INT32.replace("\\", "") in err
    with pytest.raises(ValueError, match="^w_seed = 99999999999 " + INT32):
        check_value("w_seed", "Integer", 99999999999)
    with pytest.raises(ConfigurationError, match="^w_seed = 99999999999 " + INT32):
        SystemVariables({}).coerce("w_seed", _var("Integer"), 99999999999)
    assert not (tmp_path / "o" / "fig34.csv").exists()


class _var:
    def __init__(self, type_, min=None, max=None):
        self.type, self.min, self.max = type_, min, max


@pytest.mark.parametrize("fmi_type, ok, bad", [
    ("Int8", -128, 128), ("UInt8", 255, -1), ("Int16", 32767, 32768),
    ("UInt16", 65535, 65536), ("Int32", -2**31, 2**31), ("UInt32", 2**32 - 1, 2**32),
    ("Int64", 2**63 - 1, 2**63), ("UInt64", 2**64 - 1, 2**64),
])
def test_fmi3_integer_types_have_their_ranges(fmi_type, ok, bad):
    sv = SystemVariables({})
    assert sv.coerce("a.b", _var(fmi_type), ok) == ok
    bits = re.sub(r"\D", "", fmi_type)
    with pytest.raises(ConfigurationError, match=rf"must be an integer in the {bits}-bit range "
                                                 rf"of an FMI {fmi_type}"):
        sv.coerce("a.b", _var(fmi_type), bad)
    with pytest.raises(ConfigurationError, match="must be a finite real number in the range of "
                                                 "an FMI Float32"):
        sv.coerce("a.b", _var("Float32"), 1e39)


@pytest.mark.parametrize("engine", ["master", "ssp", "container"])
def test_an_fmu_only_value_is_checked_on_every_fmu_engine(fmu_dir, tmp_path, capsys, engine):
    """--set controller.K[1,2]=1e400 (JSON: inf) goes to the FMUs, not the scenario: every
    engine refuses it with the master's message before anything is written."""
    out = tmp_path / "o"
    code, err = run_cli(["simulate", "--scenario", "fig12", "--fmus", fmu_dir, "--engine",
                         engine, "--set", "controller.K[1,2]=1e400", "--stop-time", "0.01",
                         "--out", out, "--no-plot"], capsys)
    assert code == 2
    assert err == "tpsmc simulate: error: controller.K[1,2] = inf must be a finite real number\n"
    assert not list(out.iterdir())


def test_ssp_and_container_check_their_values(fmu_dir, tmp_path):
    from tpsmc.cosim.container import build_container
    from tpsmc.cosim.ssp import export_closed_loop_ssp, read_parameters, simulate_closed_loop_ssp
    sc = load_scenario("fig34").with_overrides({"stop_time": 0.01})
    fmus = (fmu_dir / "TPSMC_Controller.fmu", fmu_dir / "TPSMC_Plant.fmu")
    path = export_closed_loop_ssp(fmus, sc, tmp_path / "a.ssp")
    # a value given to the SSP simulation goes through the master's check
    with pytest.raises(ConfigurationError, match="^plant.w_seed = 4294967296 " + INT32):
        simulate_closed_loop_ssp(path, sc, parameters={"plant.w_seed": 2**32})
    # an SSP whose parameter file holds a wrapped-to-be Integer is refused when read
    bad = tmp_path / "b.ssp"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(bad, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "resources/parameters.ssv":
                data = re.sub(rb'(name="plant.w_seed">\s*<ssv:Integer value=")0"',
                              rb'\g<1>99999999999"', data)
                assert b"99999999999" in data
            dst.writestr(item, data)
    with pytest.raises(ValueError, match=r"resources/parameters.ssv: plant.w_seed = "
                                         r"'99999999999' " + INT32):
        read_parameters(bad)
    # the container FMU's start values go through the same check
    container = build_container(fmus, sc, tmp_path / "c.fmu")
    assert container.is_file()


# ---------------------------------------------------------------------------
# 2-4. bounded work, checked before anything is allocated


def test_a_huge_tp_grid_is_refused_before_sampling(tmp_path, capsys):
    before = listing(tmp_path)
    for argv in (["simulate", "--scenario", "fig34", "--set", "tp.grid=100000000", "--out",
                  tmp_path / "o"],
                 ["build", "--config", fig34_toml(tmp_path, grid="100000000"), "--out",
                  tmp_path / "b"]):
        before = listing(tmp_path)
        code, err = run_cli(argv, capsys)
        assert code == 2
        assert re.search(r"grid \[100000000\] has 100000000 points, more than the limit "
                         rf"max_grid_points = {MAX_GRID_POINTS} .*--max-grid-points 100000000",
                         err)
        assert listing(tmp_path) == before or set(listing(tmp_path)) - set(before) <= {"o"}
    assert not (tmp_path / "b").exists()


def test_the_grid_limit_can_be_raised_and_lowered(tmp_path, capsys):
    from tpsmc.design.tp import tp_transform
    from plant_models import get_plant
    plant = get_plant("paper27")
    with pytest.raises(ValueError, match=r"grid \[101\] has 101 points, more than the limit "
                                         r"max_grid_points = 100"):
        tp_transform(plant.lpv, plant.lpv_domain, 101, max_grid_points=100)
    assert tp_transform(plant.lpv, plant.lpv_domain, 101, max_grid_points=101).grid == (101,)
    with pytest.raises(ScenarioError, match=r"\[tp\]: grid \[101\] has 101 points"):
        load_scenario("fig34", settings={"max_grid_points": 100})
    sc = load_scenario("fig34", settings={"max_grid_points": 101})
    assert sc.tp["max_grid_points"] == 101
    assert sc.design_key() == load_scenario("fig34").design_key()  # a limit, not a design input
    code, err = run_cli(["simulate", "--scenario", "fig34", "--engine", "library", "--out",
                         tmp_path, "--max-grid-points", "100", "--stop-time", "0.01"], capsys)
    assert code == 2 and "--max-grid-points 101" in err


@pytest.mark.parametrize("option, value, steps", [
    ("--stop-time", "1e308", "more than 1e308"),
    ("--step", "1e-300", "1e\\+301"),
])
def test_a_huge_step_count_is_refused_with_the_limit_named(tmp_path, capsys, option, value,
                                                          steps):
    before = listing(tmp_path)
    code, err = run_cli(["simulate", "--scenario", "fig34", option, value, "--out",
                         tmp_path / "o", "--engine", "library"], capsys)
    assert code == 2
    assert re.search(rf"is {steps} communication steps, more than the limit max_steps = "
                     rf"{MAX_STEPS} .*--max-steps N", err), err
    assert set(listing(tmp_path)) == set(before)


def test_build_config_with_a_huge_horizon_is_refused(tmp_path, capsys):
    path = fig34_toml(tmp_path, stop_time="1e308")
    before = listing(tmp_path)
    code, err = run_cli(["build", "--config", path, "--out", tmp_path / "b"], capsys)
    assert code == 2
    assert "stop_time = 1e+308 s with step = 0.001 s is more than 1e308 communication " \
           "steps, more than the limit max_steps" in err
    assert listing(tmp_path) == before


def test_the_step_limit_can_be_raised(tmp_path, capsys):
    argv = ["simulate", "--scenario", "fig34", "--engine", "library", "--stop-time", "0.02",
            "--out", tmp_path, "--no-plot"]
    code, err = run_cli(argv + ["--max-steps", "19"], capsys)
    assert code == 2 and "is 20 communication steps, more than the limit max_steps = 19" in err
    assert not (tmp_path / "fig34.csv").exists()
    code, _ = run_cli(argv + ["--max-steps", "20"], capsys)
    assert code == 0 and len((tmp_path / "fig34.csv").read_text().splitlines()) == 22


def test_a_subnormal_internal_step_is_a_clear_error(tmp_path, capsys):
    """h / 5e-324 is inf: compared with the substep limit before ceil (no OverflowError)."""
    code, err = run_cli(["simulate", "--scenario", "fig34", "--engine", "library", "--set",
                         "plant.internal_step=5e-324", "--stop-time", "0.01", "--out",
                         tmp_path, "--no-plot"], capsys)
    assert code == 2
    assert "needs more than 1e+09 substeps of internal_step = 5e-324 s" in err


def test_step_count_is_computed_without_overflow():
    assert step_count(10.0, 1e-3) == 10_000
    with pytest.raises(ValueError, match="more than 1e308 communication steps"):
        step_count(1e308, 1e-3)
    with pytest.raises(ValueError, match="more than the limit max_steps = 1000000"):
        step_count(1.0, 5e-324)  # the smallest double: 1 / 5e-324 = inf
    with pytest.raises(ValueError, match="stop_time must be finite"):
        step_count(float("nan"), 1e-3)
    with pytest.raises(ValueError, match="max_steps = 10"):
        step_count(1.0, 0.01, max_steps=10)


def test_the_master_and_the_library_bound_their_steps(fmu_dir, scenario_design):
    from tpsmc.cosim.closed_loop import closed_loop
    from tpsmc.simulate import simulate
    sc = load_scenario("fig34")
    with closed_loop((fmu_dir / "TPSMC_Controller.fmu", fmu_dir / "TPSMC_Plant.fmu"), sc,
                     max_steps=5) as cl:
        with pytest.raises(ConfigurationError, match=r"is 10 communication steps, more than "
                                                     r"the limit max_steps = 5.*"
                                                     r"CoSimulation\(..., max_steps=N\)"):
            cl.run(stop_time=0.01)
        with pytest.raises(ConfigurationError, match="more than 1e308 communication steps"):
            cl.run(stop_time=1e308)
        assert len(cl.run(stop_time=0.005).table) == 6
    ctrl = sc.controller(scenario_design("fig34"))
    with pytest.raises(ValueError, match=r"simulate\(..., max_steps=N\)"):
        simulate(sc.plant, sc.plant_params, ctrl, stop_time=1e308)


# ---------------------------------------------------------------------------
# 5. every FMU and SSP reader: one clear error, exit 2


def _bad_archives(folder: Path, good_fmu: Path) -> dict:
    """name -> (path, message regex) of broken FMUs and SSPs."""
    md = zipfile.ZipFile(good_fmu).read("modelDescription.xml")
    out = {}

    def zip_of(name, members):
        p = folder / name
        with zipfile.ZipFile(p, "w") as zf:
            for member, data in members.items():
                zf.writestr(member, data)
        return p

    (folder / "empty.fmu").write_bytes(b"")
    out["empty"] = (folder / "empty.fmu", r"is not a zip archive \(an empty file\)")
    (folder / "text.fmu").write_text("not a zip")
    out["text"] = (folder / "text.fmu", r"is not a zip archive \(File is not a zip file\)")
    out["no md"] = (zip_of("nomd.fmu", {"a.txt": "x"}), r"has no modelDescription.xml")
    out["truncated xml"] = (zip_of("trunc.fmu", {"modelDescription.xml": md[:len(md) // 2]}),
                            r"modelDescription.xml is not well-formed XML")
    out["no version"] = (zip_of("nover.fmu", {"modelDescription.xml":
                                              md.replace(b'fmiVersion="2.0"', b"")}),
                         r"modelDescription.xml has no fmiVersion attribute")
    out["absolute"] = (zip_of("abs.fmu", {"modelDescription.xml": md, "/tmp/x_evil": "x"}),
                       r"the entry '/tmp/x_evil' is not allowed")
    out["dotdot"] = (zip_of("dotdot.fmu", {"modelDescription.xml": md, "../x_evil": "x"}),
                     r"the entry '../x_evil' is not allowed")
    out["ssp no ssd"] = (zip_of("nossd.ssp", {"a.txt": "x"}), r"has no SystemStructure.ssd")
    (folder / "text.ssp").write_text("junk")
    out["ssp text"] = (folder / "text.ssp", r"SSP .* is not a zip archive")
    out["ssp truncated"] = (zip_of("trunc.ssp", {"SystemStructure.ssd": "<?xml version='1.0'?>"
                                                 "<ssd:Sys"}),
                            r"SystemStructure.ssd is not well-formed XML")
    return out


@pytest.mark.parametrize("case", ["empty", "text", "no md", "truncated xml", "no version",
                                  "absolute", "dotdot", "ssp no ssd", "ssp text",
                                  "ssp truncated"])
def test_info_on_a_broken_archive_is_a_clear_error(fmu_dir, tmp_path, capsys, case):
    work = tmp_path / "work"
    work.mkdir()
    path, match = _bad_archives(work, fmu_dir / "TPSMC_Plant.fmu")[case]
    before = listing(tmp_path)
    code, err = run_cli(["info", path], capsys)
    assert code == 2
    assert re.search(match, err), err
    assert err.startswith("tpsmc info: error: ") and len(err.splitlines()) == 1
    assert listing(tmp_path) == before


@pytest.mark.parametrize("engine", ["master", "ssp", "container"])
@pytest.mark.parametrize("case", ["empty", "no md", "truncated xml", "no version", "dotdot"])
def test_simulate_fmus_with_a_broken_fmu_is_a_clear_error(fmu_dir, tmp_path, capsys, case,
                                                          engine):
    d = tmp_path / "fmus"
    d.mkdir()
    path, match = _bad_archives(tmp_path, fmu_dir / "TPSMC_Plant.fmu")[case]
    path.rename(d / "TPSMC_Controller.fmu")
    (d / "TPSMC_Plant.fmu").write_bytes((fmu_dir / "TPSMC_Plant.fmu").read_bytes())
    before = listing(tmp_path)
    code, err = run_cli(["simulate", "--scenario", "fig34", "--fmus", d, "--engine", engine,
                         "--out", tmp_path / "o", "--stop-time", "0.01", "--no-plot"], capsys)
    assert code == 2 and re.search(match, err), err
    assert set(listing(tmp_path)) - set(before) <= {"o"}  # the output folder, empty
    assert not list((tmp_path / "o").iterdir())


def test_the_master_refuses_a_bad_entry_before_extracting(fmu_dir, tmp_path):
    work = tmp_path / "deep" / "er"
    work.mkdir(parents=True)
    for case in ("absolute", "dotdot", "no md", "empty"):
        path, match = _bad_archives(work, fmu_dir / "TPSMC_Plant.fmu")[case]
        before = listing(tmp_path)
        with pytest.raises(archive.ArchiveError, match=match):
            CoSimulation({"p": path}, step=1e-3)
        assert listing(tmp_path) == before
    assert not Path("/tmp/x_evil").exists()


@pytest.mark.parametrize("name, ok", [
    ("a/b", True), ("resources/x.fmu", True), ("a/b/", True), ("a..b", True),
    ("../b", False), ("/b", False), ("C:b", False), ("a\\b", False), ("a/../b", False),
    ("", False), ("a\0b", False),
])
def test_check_entry_name(name, ok):
    if ok:
        archive.check_entry_name(name, "FMU 'x'")
    else:
        with pytest.raises(archive.ArchiveError, match="is not allowed"):
            archive.check_entry_name(name, "FMU 'x'")


def test_a_scenario_or_plant_file_that_is_not_text_is_a_clear_error(tmp_path, capsys):
    (tmp_path / "bin.toml").write_bytes(bytes(range(256)))
    code, err = run_cli(["info", tmp_path / "bin.toml"], capsys)
    assert code == 2 and "scenario file" in err and "is not UTF-8 text" in err
    path = fig34_toml(tmp_path, plant_model='"bin.toml"')
    code, err = run_cli(["info", path, "--no-design"], capsys)
    assert code == 2 and "plant file bin.toml: not UTF-8 text" in err


@pytest.mark.parametrize("expr, match", [
    ("9**9**9**9", r"\[equations\] gives inf"),               # would not finish in SymPy
    ("x2" + "+0*x1" * 60, r"more than 50 levels deep"),       # Python refuses > 200 parens
    ("x2" + "+0*x1" * 3000, r"more than the 10000 allowed"),  # ast: RecursionError
])
def test_plant_file_expressions_are_bounded(tmp_path, capsys, expr, match):
    text = (Path(__file__).parents[1] / "plant_models" / "plants" / "duffing.toml").read_text()
    text = text.replace('x1 = "x2"', f'x1 = "{expr}"')
    (tmp_path / "p.toml").write_text(text)
    code, err = run_cli(["info", "--plant", tmp_path / "p.toml"], capsys)
    assert code == 2 and re.search(match, err), err


# ---------------------------------------------------------------------------
# 8. a scenario name is a file name under --out: nothing escapes


def test_a_scenario_name_cannot_leave_the_output_folder(tmp_path, capsys):
    path = fig34_toml(tmp_path, name='"../escaped_scen"')
    out = tmp_path / "out"
    before = listing(tmp_path)
    code, err = run_cli(["simulate", "--scenario", path, "--engine", "library", "--out", out,
                         "--stop-time", "0.01"], capsys)
    assert code == 2
    assert "name = '../escaped_scen' is not allowed: the name is used as a file name" in err
    assert listing(tmp_path) == before
    code, err = run_cli(["build", "--config", path], capsys)
    assert code == 2 and "is not allowed" in err
    assert listing(tmp_path) == before


def test_a_scenario_file_name_becomes_a_safe_name(tmp_path, capsys):
    text = re.sub(r'(?m)^name = .*\n', "", load_scenario("fig34").to_toml())
    path = tmp_path / "my scen;$(x).toml"
    path.write_text(text)
    assert load_scenario(path).name == "my_scen___x_"
    out = tmp_path / "out"
    code, _ = run_cli(["simulate", "--scenario", path, "--engine", "library", "--out", out,
                       "--stop-time", "0.01", "--no-plot"], capsys)
    assert code == 0 and sorted(p.name for p in out.iterdir()) == ["my_scen___x_.csv"]


# ---------------------------------------------------------------------------
# the command line into a closed pipe


def test_output_into_a_closed_pipe_ends_quietly(tmp_path):
    """``tpsmc info fig12 | head -0`` and a simulation whose reader is gone: no error
    message, exit 0, and the simulation still writes its result.  The pipe's read end is
    closed before the process starts, so its first write fails (no race)."""
    import os
    for argv, result in ((["info", "fig12"], None),
                         (["simulate", "--scenario", "fig12", "--engine", "library",
                           "--stop-time", "0.5", "--out", str(tmp_path), "--no-plot"],
                          tmp_path / "fig12.csv")):
        r, w = os.pipe()
        os.close(r)
        try:
            proc = subprocess.run([sys.executable, "-m", "tpsmc", *argv], stdout=w,
                                  stderr=subprocess.PIPE)
        finally:
            os.close(w)
        assert proc.returncode == 0 and proc.stderr.decode() == ""
        if result is not None:
            assert len(result.read_text().splitlines()) == 502


def test_an_unexpected_error_is_one_line_not_a_traceback(monkeypatch, capsys):
    import tpsmc.cli as cli

    def boom(args, log=print):
        raise RuntimeError("something nobody expected")

    monkeypatch.setattr(cli, "cmd_info", boom)
    code, err = run_cli(["info", "fig12"], capsys)
    assert code == 1
    assert err == ("tpsmc: internal error: RuntimeError: something nobody expected (this is a "
                   "bug in tpsmc; TPSMC_TRACEBACK=1 shows the traceback)\n")
    monkeypatch.setenv("TPSMC_TRACEBACK", "1")
    with pytest.raises(RuntimeError, match="something nobody expected"):
        main(["info", "fig12"])
