"""Shared fixtures.

Session-scoped caches of the expensive, deterministic steps, so that every test
module reuses them:

* ``scenario_design(name)`` -- the design (TP model + PDC gains) of a bundled
  scenario, computed once per design key (fig34 and fig56 share theirs);
* ``scenario_run(name, stop_time=None, h=None)`` -- a closed-loop run of a
  bundled scenario with its own design (default horizon and step from the file).

Treat the returned objects as read-only.
"""

from pathlib import Path

import fmu_cases
import pytest

from tpsmc.export.native import native_available
from tpsmc.scenario import load_scenario


@pytest.fixture(scope="session")
def scenario_design():
    """``scenario_design(name) -> Design`` of the bundled scenario ``name`` (cached)."""
    by_key = {}

    def get(name):
        sc = load_scenario(name)
        key = sc.design_key()
        if key not in by_key:
            by_key[key] = sc.design()
        return by_key[key]

    return get


@pytest.fixture(scope="session")
def scenario_run(scenario_design):
    """``scenario_run(name, stop_time=None, h=None) -> SimulationResult`` (cached)."""
    runs = {}

    def get(name, stop_time=None, h=None):
        key = (name, stop_time, h)
        if key not in runs:
            sc = load_scenario(name)
            runs[key] = sc.simulate(h=h, stop_time=stop_time, design=scenario_design(name))
        return runs[key]

    return get


# ---------------------------------------------------------------------------
# FMU builds, both kinds (issues 4 and 7; used by tests/test_fmu.py and
# tests/test_native.py; helpers and per-kind expectations in tests/fmu_cases.py)
#
# * ``built_fmus`` / ``extracted_fmus``: the PythonFMU build (tpsmc.export.pythonfmu);
# * ``native_fmus`` / ``native_extracted``: the native C build (tpsmc.export.native);
# * ``native3_fmus`` / ``native3_extracted``: the native build as FMI 3.0 (scalars, the
#   default layout);
# * ``native3a_fmus`` / ``native3a_extracted``: FMI 3.0 with arrays (``fmi3_arrays=True``);
# * ``fmu_build``: parametrized over the build kind ("pythonfmu", "native", "native3"), an
#   ``fmu_cases.FMUBuild`` for the tests of the behaviour both builds share.  The
#   native kind is skipped where no native FMU can be built (no C compiler).
#
# Every FMU is built and unzipped once per session.


def _builder(tmp_path_factory, scenario_design, build, prefix):
    """``get(name) -> BuildResult``: ``build`` of the bundled scenario ``name`` with its
    cached design, once per session into a temporary folder."""
    builds = {}

    def get(name):
        if name not in builds:
            out = tmp_path_factory.mktemp(f"{prefix}_{name}")
            builds[name] = build(load_scenario(name), out, design=scenario_design(name))
        return builds[name]

    return get


@pytest.fixture(scope="session")
def built_fmus(tmp_path_factory, scenario_design):
    """``built_fmus(name) -> tpsmc.export.BuildResult``: the controller and plant FMUs
    of the bundled scenario ``name``, built once per session into a temporary folder."""
    from tpsmc.export.pythonfmu import build_pythonfmu as build_fmus

    return _builder(tmp_path_factory, scenario_design, build_fmus, "fmus")


def _extractor(tmp_path_factory, builds, prefix):
    """``get(name) -> {"controller": (dir, md), "plant": (dir, md)}`` of ``builds(name)``,
    unzipped once, with the fmpy model descriptions."""
    from fmpy import extract, read_model_description

    cache = {}

    def get(name):
        if name not in cache:
            res = builds(name)
            cache[name] = {
                part: (extract(path, unzipdir=tmp_path_factory.mktemp(f"{prefix}_{name}_{part}")),
                       read_model_description(path))
                for part, path in (("controller", res.controller_fmu), ("plant", res.plant_fmu))}
        return cache[name]

    return get


@pytest.fixture(scope="session")
def extracted_fmus(tmp_path_factory, built_fmus):
    """``extracted_fmus(name) -> {"controller": (dir, md), "plant": (dir, md)}``: the
    FMUs of ``built_fmus(name)`` unzipped once, with their fmpy model descriptions."""
    return _extractor(tmp_path_factory, built_fmus, "unzip")


@pytest.fixture(scope="session")
def native_fmus(tmp_path_factory, scenario_design):
    """``native_fmus(name) -> tpsmc.export.BuildResult``: the native (C)
    FMUs of the bundled scenario ``name``, built once per session."""
    from tpsmc.export.native import build_native as build_native_fmus

    return _builder(tmp_path_factory, scenario_design, build_native_fmus, "native")


@pytest.fixture(scope="session")
def native_extracted(tmp_path_factory, native_fmus):
    """``native_extracted(name)``: as ``extracted_fmus``, of ``native_fmus(name)``."""
    return _extractor(tmp_path_factory, native_fmus, "nunzip")


@pytest.fixture(scope="session")
def native3_fmus(tmp_path_factory, scenario_design):
    """``native3_fmus(name) -> tpsmc.export.BuildResult``: the native FMI 3.0 FMUs of the
    bundled scenario ``name`` (host platform), built once per session."""
    from tpsmc.export.native import build_native

    def build(scenario, out, design=None):
        return build_native(scenario, out, design=design, fmi_version=3)

    return _builder(tmp_path_factory, scenario_design, build, "native3")


@pytest.fixture(scope="session")
def native3_extracted(tmp_path_factory, native3_fmus):
    """``native3_extracted(name)``: as ``extracted_fmus``, of ``native3_fmus(name)``."""
    return _extractor(tmp_path_factory, native3_fmus, "n3unzip")


@pytest.fixture(scope="session")
def native3a_fmus(tmp_path_factory, scenario_design):
    """``native3a_fmus(name) -> tpsmc.export.BuildResult``: the native FMI 3.0 FMUs with
    array variables (``fmi3_arrays=True``) of the bundled scenario ``name``."""
    from tpsmc.export.native import build_native

    def build(scenario, out, design=None):
        return build_native(scenario, out, design=design, fmi_version=3, fmi3_arrays=True)

    return _builder(tmp_path_factory, scenario_design, build, "native3a")


@pytest.fixture(scope="session")
def native3a_extracted(tmp_path_factory, native3a_fmus):
    """``native3a_extracted(name)``: as ``extracted_fmus``, of ``native3a_fmus(name)``."""
    return _extractor(tmp_path_factory, native3a_fmus, "n3aunzip")


@pytest.fixture(scope="session", params=[
    "pythonfmu",
    pytest.param("native", marks=pytest.mark.skipif(not native_available(),
                                                    reason=fmu_cases.NO_NATIVE)),
    pytest.param("native3", marks=pytest.mark.skipif(not native_available(),
                                                     reason=fmu_cases.NO_NATIVE)),
])
def fmu_build(request):
    """``fmu_cases.FMUBuild`` of the build kind ("pythonfmu", "native" FMI 2.0,
    "native3" FMI 3.0): the session's builds and unpacked FMUs of that kind, and what
    its refusals return."""
    return _fmu_build(request)


def _fmu_build(request):
    fixtures = {"pythonfmu": ("built_fmus", "extracted_fmus"),
                "native": ("native_fmus", "native_extracted"),
                "native3": ("native3_fmus", "native3_extracted"),
                "native3a": ("native3a_fmus", "native3a_extracted")}[request.param]
    return fmu_cases.FMUBuild(fmu_cases.BUILD_KINDS[request.param],
                              *map(request.getfixturevalue, fixtures))


@pytest.fixture(scope="session", params=[
    "pythonfmu",
    pytest.param("native", marks=pytest.mark.skipif(not native_available(),
                                                    reason=fmu_cases.NO_NATIVE)),
])
def fmu_build2(request):
    """As ``fmu_build``, the FMI 2.0 kinds only (for FMI 2.0 hosts: fmuCheck, the
    container, the FMI 2.0 C test host)."""
    return _fmu_build(request)


def pytest_sessionfinish(session, exitstatus):
    """Guard every PythonFMU binary this process loaded against PythonFMU 0.7.0's double
    release at exit (``fmu_src/exit_guard.py``): the TPSMC units guard themselves, the
    test units of ``tests/fmus`` do not, and the crash would come after all tests passed."""
    from fmu_src.exit_guard import guard_loaded_binaries

    guard_loaded_binaries()


# ---------------------------------------------------------------------------
# the per-user cache (tpsmc.cache): a private folder for the test session, so the tests
# neither read nor fill the user's ~/.cache/tpsmc


@pytest.fixture(scope="session", autouse=True)
def private_cache(tmp_path_factory):
    """``TPSMC_CACHE_DIR`` set to a fresh folder for the whole session (subprocesses
    inherit it)."""
    import os

    path = tmp_path_factory.mktemp("tpsmc-cache")
    path.chmod(0o700)
    old = os.environ.get("TPSMC_CACHE_DIR")
    os.environ["TPSMC_CACHE_DIR"] = str(path)
    yield path
    if old is None:
        os.environ.pop("TPSMC_CACHE_DIR", None)
    else:
        os.environ["TPSMC_CACHE_DIR"] = old


# ---------------------------------------------------------------------------
# plant FMUs that tpsmc did not build (tests/test_plant_fmus.py, tests/test_model_exchange.py):
# CasADi's FMI 3.0 Model Exchange units and a PythonFMU Co-Simulation unit written as a
# user writes one, each built once per session


@pytest.fixture(scope="session")
def casadi_fmus(tmp_path_factory):
    """``{"pendulum": path, "arm": path}``: the CasADi FMUs of ``tests/casadi_plants.py``;
    skipped where CasADi (or a C compiler) is missing, saying which."""
    import casadi_plants

    problem = casadi_plants.casadi_problem()
    if problem:
        pytest.skip(f"CasADi plant FMUs cannot be built here: {problem}")
    out = tmp_path_factory.mktemp("casadi")
    return {"pendulum": casadi_plants.build_pendulum(out), "arm": casadi_plants.build_arm(out)}


@pytest.fixture(scope="session")
def user_cart_fmu(tmp_path_factory):
    """``UserCart.fmu``: the PythonFMU plant of ``tests/fmus/UserCart.py`` (Co-Simulation,
    FMI 2.0), built as its user builds it (PythonFMU's builder, nothing changed)."""
    from pythonfmu.builder import FmuBuilder

    out = tmp_path_factory.mktemp("user_cart")
    return Path(FmuBuilder.build_FMU(Path(__file__).parent / "fmus" / "UserCart.py", dest=out))


# several inputs (tests/test_mimo_fmus.py): the scenarios of m > 1 inputs on a short
# horizon, their designs and every build kind of their FMUs, once per session

#: The scenarios of several inputs: the bundled examples and the 3-input test plant.
MIMO_SCENARIOS = {"three_inputs": str(Path(__file__).resolve().parent / "plants"
                                      / "three_inputs_scenario.toml"),
                  "arm2": "arm2", "wing2": "wing2"}
#: Their horizon in the FMU tests (s).
MIMO_STOP_TIME = 0.2


@pytest.fixture(scope="session")
def mimo_scenario():
    """``mimo_scenario(name) -> (Scenario, Design)``: a scenario of :data:`MIMO_SCENARIOS`
    with the horizon :data:`MIMO_STOP_TIME` and its design (computed once)."""
    cache = {}

    def get(name):
        if name not in cache:
            sc = load_scenario(MIMO_SCENARIOS[name]).with_overrides(
                {"stop_time": MIMO_STOP_TIME})
            cache[name] = (sc, sc.design())
        return cache[name]

    return get


@pytest.fixture(scope="session")
def mimo_fmus(tmp_path_factory, mimo_scenario):
    """``mimo_fmus(name, kind) -> BuildResult``: the FMUs of ``mimo_scenario(name)`` of the
    build kind ``kind`` ("pythonfmu", "native" FMI 2.0, "native3" FMI 3.0 scalars,
    "native3a" FMI 3.0 arrays), built once per session."""
    from tpsmc.export.native import build_native
    from tpsmc.export.pythonfmu import build_pythonfmu

    kinds = {"pythonfmu": lambda sc, out, d: build_pythonfmu(sc, out, design=d),
             "native": lambda sc, out, d: build_native(sc, out, design=d),
             "native3": lambda sc, out, d: build_native(sc, out, design=d, fmi_version=3),
             "native3a": lambda sc, out, d: build_native(sc, out, design=d, fmi_version=3,
                                                         fmi3_arrays=True)}
    builds = {}

    def get(name, kind):
        if kind != "pythonfmu" and not native_available():
            pytest.skip(fmu_cases.NO_NATIVE)
        if (name, kind) not in builds:
            sc, design = mimo_scenario(name)
            builds[name, kind] = kinds[kind](sc, tmp_path_factory.mktemp(f"mimo_{kind}_{name}"),
                                             design)
        return builds[name, kind]

    return get
