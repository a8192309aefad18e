"""Shared fixtures.

Session-scoped caches of the expensive, deterministic steps, so that every test
module reuses them:

* ``scenario_design(name)`` -- the design (TP model + PDC gains) of a bundled
  scenario, computed once per design key (fig34 and fig56 share theirs);
* ``scenario_run(name, stop_time=None, h=None)`` -- a closed-loop run of a
  bundled scenario with its own design (default horizon and step from the file).

Treat the returned objects as read-only.
"""

import pytest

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
# FMU builds (issue 4, owner: the FMU engineer; used by tests/test_fmu.py)


@pytest.fixture(scope="session")
def built_fmus(tmp_path_factory, scenario_design):
    """``built_fmus(name) -> tpsmc.build.BuildResult``: the controller and plant FMUs
    of the bundled scenario ``name``, built once per session into a temporary folder."""
    from tpsmc.build import build_fmus

    builds = {}

    def get(name):
        if name not in builds:
            out = tmp_path_factory.mktemp(f"fmus_{name}")
            builds[name] = build_fmus(load_scenario(name), out, design=scenario_design(name))
        return builds[name]

    return get


@pytest.fixture(scope="session")
def extracted_fmus(tmp_path_factory, built_fmus):
    """``extracted_fmus(name) -> {"controller": (dir, md), "plant": (dir, md)}``: the
    FMUs of ``built_fmus(name)`` unzipped once, with their fmpy model descriptions."""
    from fmpy import extract, read_model_description

    cache = {}

    def get(name):
        if name not in cache:
            res = built_fmus(name)
            cache[name] = {
                kind: (extract(path, unzipdir=tmp_path_factory.mktemp(f"unzip_{name}_{kind}")),
                       read_model_description(path))
                for kind, path in (("controller", res.controller_fmu), ("plant", res.plant_fmu))}
        return cache[name]

    return get
