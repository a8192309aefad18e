"""The bundled plant-file examples (and the test plants) through the whole pipeline: the
library engine, the master over native FMUs and over PythonFMU units agree; every FMU
passes fmpy validate; the closed loop regulates; a study varies a plant-file parameter;
a plant written in Python gets PythonFMU units.  ``pendulum`` has a derived LPV form: its
controller FMUs carry the derived scheduling p(x)."""

from pathlib import Path

import numpy as np
import pytest
from fmpy.validation import validate_fmu

from fmu_cases import NO_NATIVE
from tpsmc.export import build_fmus
from tpsmc.export.native import NativeBuildError, native_available
from tpsmc.cosim.closed_loop import closed_loop
from tpsmc.scenario import load_scenario

PLANTS = Path(__file__).parent / "plants"
#: scenario -> the share of |x(0)| left at the end (the closed loop regulates)
EXAMPLES = {"duffing": 0.05, "tora": 0.1, str(PLANTS / "chain8_scenario.toml"): 0.5,
            "pendulum": 0.01}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Per scenario: the library run and the master runs over both FMU kinds (once)."""
    cache = {}

    def get(name):
        if name not in cache:
            sc = load_scenario(name)
            design = sc.design()
            out = {"library": sc.simulate(design=design), "builds": {}}
            kinds = ["pythonfmu"] + (["native"] if native_available() else [])
            for kind in kinds:
                build = build_fmus(sc, tmp_path_factory.mktemp(f"{sc.name}_{kind}"), kind=kind,
                                   design=design)
                assert build.kind == kind
                with closed_loop(build, sc, design=design) as cl:
                    out[kind] = cl.run()
                out["builds"][kind] = build
            cache[name] = out
        return cache[name]

    return get


def _table(res):
    return np.array(res.table.tolist())


@pytest.mark.parametrize("name", list(EXAMPLES))
def test_engines_agree_and_the_loop_regulates(runs, name):
    r = runs(name)
    lib = r["library"]
    assert lib.success, lib.message
    for kind in ("pythonfmu", "native"):
        if kind not in r:
            continue
        diff = np.abs(_table(r[kind]) - _table(lib)).max()
        assert diff <= 1e-9, (kind, diff)
    x = lib.states()
    x0, xT = np.linalg.norm(x[0]), np.linalg.norm(x[-1])
    print(f"{lib.meta['scenario']}: |x(0)| = {x0:.3g}, |x(T)| = {xT:.3g} at T = "
          f"{lib.table['time'][-1]:g} s, max |u| = {np.abs(lib['u']).max():.3g}")
    assert xT <= EXAMPLES[name] * x0


@pytest.mark.parametrize("name", list(EXAMPLES))
def test_every_fmu_of_a_plant_file_validates(runs, name):
    for kind, build in runs(name)["builds"].items():
        for fmu in (build.controller_fmu, build.plant_fmu):
            assert validate_fmu(str(fmu)) == [], (kind, fmu.name)


@pytest.mark.skipif(not native_available(), reason=NO_NATIVE)
def test_the_native_plant_is_compiled_from_the_plant_file(runs):
    from fmpy import read_model_description
    from tpsmc.export.model_description import read_fmu
    build = runs("tora")["builds"]["native"]
    src = read_fmu(build.plant_fmu)["sources/model_data.c"].decode()
    assert ("void plant_rhs(double t, const double *x, const double *u, const double *w, "
            "const double *prm") in src
    assert "sin(x_x3)" in src and "p_eps" in src
    ctrl = read_fmu(build.controller_fmu)["sources/model_data.c"].decode()
    assert "void tp_scheduling(const double *x, double *p)" in ctrl
    names = [v.name for v in read_model_description(str(build.plant_fmu)).modelVariables]
    assert names[:6] == ["u", "x[1]", "x[2]", "x[3]", "x[4]", "w"]
    assert "eps" in names and "friction" in names


def test_a_study_varies_a_plant_file_parameter(tmp_path):
    from tpsmc.sweep import Study, run_study
    study = Study.from_dict({
        "study": {"name": "duffing_k3", "scenario": "duffing", "stop_time": 0.5,
                  "step": 1e-3},
        "parameters": {"plant.k3": [0.5, 1.0, 2.0]},
    }, base_dir=tmp_path)
    res = run_study(study, tmp_path / "out", workers=0, progress=False, plots=False)
    rows = sorted(res.rows, key=lambda r: r["index"])
    assert [r["status"] for r in rows] == ["ok", "ok", "ok"]
    assert [r["plant.k3"] for r in rows] == [0.5, 1.0, 2.0]
    lines = (tmp_path / "out" / "results.csv").read_text().splitlines()
    assert len(lines) == 4 and "plant.k3" in lines[0]
    # each row is the library run of that k3 (the FMU engine agrees with the library)
    sc = load_scenario("duffing")
    for r in rows:
        lib = sc.with_overrides({"plant.k3": r["plant.k3"], "stop_time": 0.5}).simulate()
        from tpsmc.runtime.metrics import run_metrics
        want = run_metrics(lib.table)
        assert r["ise_x"] == pytest.approx(want["ise_x"], rel=1e-9)


def test_a_python_plant_gets_pythonfmu_units(tmp_path):
    sc = load_scenario(PLANTS / "pyplant_scenario.toml")
    assert sc.plant.reference == "plants.pyplant:PLANT" and not sc.plant.is_generated
    lib = sc.simulate(stop_time=0.5)
    build = build_fmus(sc, tmp_path / "auto")
    assert build.kind == "pythonfmu"
    assert validate_fmu(str(build.controller_fmu)) == [] and validate_fmu(str(build.plant_fmu)) == []
    with closed_loop(build, sc) as cl:
        fmu = cl.run(stop_time=0.5)
    np.testing.assert_array_equal(_table(fmu), _table(lib))
    with pytest.raises(NativeBuildError, match=r"plant 'plants.pyplant:PLANT' is given as Python: "
                                                r"it gets PythonFMU units only"):
        build_fmus(sc, tmp_path / "native", kind="native")
