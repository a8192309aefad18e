"""End-to-end tests of the ``tpsmc`` command line (:mod:`tpsmc.cli`).

The reference for every CSV is the pure-Python closed loop
:func:`tpsmc.simulate.simulate` of the same scenario at the same step
(``Scenario.simulate``): the FMU co-simulation computes the same operations,
so the columns agree to round-off.
"""

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tpsmc.cli import main
from tpsmc.scenario import load_scenario
from tpsmc.result import read_csv

COLUMNS = ["time", "x1", "x2", "x3", "xd1", "xd2", "xd3", "u", "u_eq", "u_as", "sigma", "k", "w"]


@pytest.fixture(scope="module")
def fmu_dir(tmp_path_factory):
    """``tpsmc build`` once for the module (the FMUs serve every scenario via start values)."""
    out = tmp_path_factory.mktemp("cli_fmus")
    assert main(["build", "--scenario", "fig34", "--out", str(out)]) == 0
    return out


def assert_csv_matches_library(path, scenario, atol=1e-12, rows=None):
    tab = read_csv(path)
    ref = scenario.simulate()
    assert list(tab.dtype.names) == COLUMNS
    n = len(ref.table) if rows is None else rows
    assert len(tab) == n
    for c in COLUMNS:
        scale = max(1.0, float(np.abs(ref[c]).max()))
        np.testing.assert_allclose(tab[c], ref[c][:n], rtol=0, atol=atol * scale, err_msg=c)
    return tab, ref


def test_help_on_every_command(capsys):
    for argv in (["--help"], ["simulate", "--help"], ["figures", "--help"], ["info", "--help"]):
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 0
        out = capsys.readouterr().out
        assert out.startswith("usage: tpsmc")
    with pytest.raises(SystemExit) as info:
        main(["build", "--help"])
    assert info.value.code == 0 and "usage: tpsmc build" in capsys.readouterr().out
    text = subprocess.run([sys.executable, "-m", "tpsmc", "simulate", "--help"],
                          capture_output=True, text=True)
    assert text.returncode == 0 and "--engine {master,ssp,container,library}" in text.stdout


def test_simulate_end_to_end_builds_and_matches_the_library(tmp_path, capsys):
    out = tmp_path / "res"
    rc = main(["simulate", "--scenario", "fig34", "--stop-time", "1", "--out", str(out),
               "--set", "controller.kbar=3", "--set", "plant.d1=0.1"])
    assert rc == 0
    text = capsys.readouterr().out
    sc = load_scenario("fig34").with_overrides(
        {"stop_time": 1.0, "controller.kbar": 3, "plant.d1": 0.1})
    tab, ref = assert_csv_matches_library(out / "fig34.csv", sc)
    assert (out / "fig34.png").stat().st_size > 10_000
    assert (out / "fmus" / "fig34" / "TPSMC_Controller.fmu").is_file()
    # the CSV is in the FMI cross-check format: a header of quoted names
    assert (out / "fig34.csv").read_text().splitlines()[0] == ",".join(f'"{c}"' for c in COLUMNS)
    # the summary table: sigma(0), max|sigma|, u range, k end, final |x|
    line = next(ln for ln in text.splitlines() if ln.startswith("fig34 "))
    fields = line.split()
    assert fields[1] == "master"
    assert float(fields[2]) == 0.0
    assert float(fields[3]) == pytest.approx(np.abs(ref["sigma"]).max(), rel=1e-4)
    assert float(fields[4]) == pytest.approx(ref["u"].min(), rel=1e-4)
    assert float(fields[5]) == pytest.approx(ref["u"].max(), rel=1e-4)
    assert float(fields[6]) == pytest.approx(ref["k"][-1], rel=1e-4)
    x_end = np.linalg.norm([ref[c][-1] for c in ("x1", "x2", "x3")])
    assert float(fields[7]) == pytest.approx(x_end, rel=1e-4)


@pytest.mark.parametrize("engine", ["library", "container"])
def test_simulate_engines_write_the_same_csv(fmu_dir, tmp_path, engine):
    sc = load_scenario("fig12").with_overrides({"stop_time": 0.5})
    rc = main(["simulate", "--scenario", "fig12", "--stop-time", "0.5", "--out", str(tmp_path),
               "--engine", engine, "--fmus", str(fmu_dir), "--no-plot"])
    assert rc == 0
    assert_csv_matches_library(tmp_path / "fig12.csv", sc)
    assert not (tmp_path / "fig12.png").exists()
    if engine == "container":
        assert (tmp_path / "fig12_closed_loop.fmu").is_file()


def test_simulate_ssp_engine(fmu_dir, tmp_path, capsys):
    rc = main(["simulate", "--scenario", "fig12", "--stop-time", "0.5", "--out", str(tmp_path),
               "--engine", "ssp", "--fmus", str(fmu_dir), "--no-plot"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "Jacobi" in out and "fig12.ssp" in out
    tab = read_csv(tmp_path / "fig12.csv")
    np.testing.assert_allclose(tab["time"], np.arange(1, 501) * 1e-3, atol=1e-12)  # no t = 0 row
    line = next(ln for ln in out.splitlines() if ln.startswith("fig12 "))
    assert line.split()[2] == "n/a"  # sigma(0) is not recorded by FMPy's SSP simulator


def test_fmu_error_mid_run_fails_cleanly(fmu_dir, tmp_path, capsys):
    # x3(0) = -30: x1 leaves the TP domain at t = 0.885 s (Python engine: the same) and the controller FMU refuses
    # the step; a stale complete result of an earlier run must not survive
    (tmp_path / "fig34.csv").write_text("stale\n")
    (tmp_path / "fig34.png").write_bytes(b"stale")
    rc = main(["simulate", "--scenario", "fig34", "--stop-time", "1", "--out", str(tmp_path),
               "--set", "plant.x0[3]=-30", "--fmus", str(fmu_dir)])
    assert rc == 1
    err = capsys.readouterr().err
    assert "FMU instance 'controller'" in err and "fmi2DoStep" in err and "t = 0.885" in err
    assert "outside the domain" in err  # the FMU's own log message
    assert "INCOMPLETE" in err and "fig34.partial.csv" in err
    assert not (tmp_path / "fig34.csv").exists() and not (tmp_path / "fig34.png").exists()
    sc = load_scenario("fig34").with_overrides({"stop_time": 1.0, "plant.x0[3]": -30.0})
    part = read_csv(tmp_path / "fig34.partial.csv")
    assert part["time"][-1] == pytest.approx(0.885)
    ref = sc.simulate()
    assert not ref.success and len(part) == len(ref.table) + 1  # + the row at the failing step
    for c in COLUMNS:
        scale = max(1.0, float(np.abs(ref[c]).max()))
        np.testing.assert_allclose(part[c][:-1], ref[c], rtol=0, atol=1e-12 * scale, err_msg=c)


@pytest.mark.parametrize("argv, match", [
    (["--set", "controller.kbr=1"], "unknown name.*close matches: \\['controller.kbar'"),
    (["--set", "controller.psi=-1"], "psi must be finite and >= 0, got -1"),
    (["--set", "kbar"], "--set expects name=value"),
    (["--scenario", "fig99"], r"scenario 'fig99' is neither a bundled name \['arm2', 'duffing', "
                              r"'fig12', 'fig34', 'fig56', 'pendulum', 'tora', 'wing2'\] nor an "
                              r"existing TOML file"),
])
def test_bad_input_is_a_clear_error_and_writes_nothing(tmp_path, capsys, argv, match):
    import re
    base = ["simulate", "--out", str(tmp_path / "o"), "--stop-time", "0.1"]
    if "--scenario" not in argv:
        base += ["--scenario", "fig34"]
    assert main(base + argv) == 2
    assert re.search(match, capsys.readouterr().err)
    assert not list((tmp_path / "o").glob("*.csv")) if (tmp_path / "o").exists() else True


def test_bad_numbers_are_rejected_by_the_parser(capsys):
    with pytest.raises(SystemExit) as info:
        main(["simulate", "--scenario", "fig34", "--stop-time", "-1"])
    assert info.value.code == 2
    assert "--stop-time must be a finite number > 0, got '-1'" in capsys.readouterr().err


def test_figures_short_horizon(tmp_path, capsys):
    rc = main(["figures", "--out", str(tmp_path), "--stop-time", "0.5"])
    assert rc == 0
    out = capsys.readouterr().out
    for name in ("fig12", "fig34", "fig56"):
        assert_csv_matches_library(tmp_path / f"{name}.csv",
                                   load_scenario(name).with_overrides({"stop_time": 0.5}))
        assert (tmp_path / f"{name}.png").is_file()
    with open(tmp_path / "summary.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["scenario"] for r in rows] == ["fig12", "fig34", "fig56"]
    assert float(rows[0]["sigma0"]) == pytest.approx(-7.35, abs=1e-12)
    assert float(rows[1]["sigma0"]) == 0.0
    assert "results in" in out and "summary.csv" in out


@pytest.mark.slow
def test_figures_full_horizon_reproduce_the_paper_ranges(tmp_path):
    # the README's main job: every paper scenario over 10 s through the FMUs
    from tpsmc.runtime.metrics import figure_metrics
    assert main(["figures", "--out", str(tmp_path)]) == 0
    for name in ("fig12", "fig34", "fig56"):
        sc = load_scenario(name)
        tab, ref = assert_csv_matches_library(tmp_path / f"{name}.csv", sc, atol=1e-10)
        m = figure_metrics(ref)
        if name == "fig12":
            assert m["sigma0"] == pytest.approx(-7.35) and 13.0 <= m["k_end"] <= 17.0
        else:
            assert m["sigma0"] == 0.0 and m["max_abs_sigma"] < 0.2
        assert (tmp_path / f"{name}.png").is_file()


def test_info_scenario_fmu_and_ssp(fmu_dir, tmp_path, capsys):
    assert main(["info", "fig12"]) == 0
    out = capsys.readouterr().out
    assert "scenario fig12" in out and "vertex 2" in out and "controller.K[1,1]=" in out
    assert "controller.kbar" in out  # the --set names
    assert "design figure (cno hull): largest feasible decay rate" in out
    assert main(["info", str(fmu_dir / "TPSMC_Plant.fmu")]) == 0
    out = capsys.readouterr().out
    assert "input (1):" in out and "output (4):" in out and "w_seed" in out
    from tpsmc.cosim.ssp import export_closed_loop_ssp
    path = export_closed_loop_ssp((fmu_dir / "TPSMC_Controller.fmu", fmu_dir / "TPSMC_Plant.fmu"),
                                  load_scenario("fig34"), tmp_path / "x.ssp")
    assert main(["info", str(path)]) == 0
    assert "controller.u -> plant.u" in capsys.readouterr().out
    assert main(["info", str(tmp_path / "missing.fmu")]) == 2


# -- FMU kind: native by default where a C compiler is available ---------------------


def test_build_defaults_to_native_and_pythonfmu_can_be_forced(tmp_path, capsys):
    from fmpy import read_model_description

    from tpsmc.cli.build import main as build_main
    from tpsmc.export.native import native_available

    assert build_main(["--scenario", "fig34", "--out", str(tmp_path / "auto")]) == 0
    assert build_main(["--scenario", "fig34", "--pythonfmu", "--out", str(tmp_path / "py")]) == 0
    printed = capsys.readouterr().out
    auto = read_model_description(str(tmp_path / "auto" / "TPSMC_Controller.fmu"))
    py = read_model_description(str(tmp_path / "py" / "TPSMC_Controller.fmu"))
    expected = "TPSMC_Controller_native" if native_available() else "TPSMC_Controller"
    assert auto.coSimulation.modelIdentifier == expected
    assert py.coSimulation.modelIdentifier == "TPSMC_Controller"
    assert "wrote PythonFMU FMUs" in printed
    # the same interface either way
    assert ([(v.name, v.valueReference, v.causality) for v in auto.modelVariables]
            == [(v.name, v.valueReference, v.causality) for v in py.modelVariables])
    with pytest.raises(SystemExit) as exc:
        build_main(["--native", "--pythonfmu"])
    assert exc.value.code == 2
    assert "not allowed with argument" in capsys.readouterr().err


def test_study_fmu_kind_is_validated():
    from tpsmc.sweep import StudyError
    from tpsmc.sweep.study import Study

    base = {"study": {"scenario": "fig56", "stop_time": 0.1},
            "parameters": {"controller.kbar": [0.05]}}
    assert Study.from_dict(base).fmu_kind == "auto"
    base["study"]["fmu_kind"] = "pythonfmu"
    assert Study.from_dict(base).fmu_kind == "pythonfmu"
    base["study"]["fmu_kind"] = "rust"
    with pytest.raises(StudyError, match=r"study.fmu_kind = 'rust' is not allowed; allowed: "
                                         r"\['auto', 'native', 'pythonfmu'\]"):
        Study.from_dict(base)


def test_a_plant_file_scenario_through_the_fmu_engines(tmp_path, capsys):
    """A user's plant file: simulate through the master and the container agrees with the
    library run (the summary rows are the same numbers)."""
    import csv
    scen = Path(__file__).parent / "plants" / "scalar_scenario.toml"
    rows = {}
    for engine in ("library", "master", "container"):
        out = tmp_path / engine
        assert main(["simulate", "--scenario", str(scen), "--engine", engine, "--stop-time",
                     "0.2", "--out", str(out), "--no-plot"]) == 0
        with open(out / "scalar.csv") as f:
            rows[engine] = [[float(v) for v in r] for r in list(csv.reader(f))[1:]]
    capsys.readouterr()
    for engine in ("master", "container"):
        np.testing.assert_allclose(rows[engine], rows["library"], rtol=0, atol=1e-12)


def test_info_shows_a_plant(capsys):
    assert main(["info", "--plant", "tora"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("plant tora: translational oscillator with a rotating actuator")
    assert "[lpv] = [equations]: proved equal (sympy)" in out
    assert "    eps = 0.2 (nominal 0.2, unit 1, range [0.0, 0.9], tunable)" in out
    assert "    p1 = x3 on [-0.785398163397448, 0.785398163397448]" in out
    scalar = Path(__file__).parent / "plants" / "scalar.toml"
    assert main(["info", str(scalar)]) == 0
    assert "dx/dt = -a*x + sin(x) + (1 + b*x**2)*u + w" in capsys.readouterr().out
