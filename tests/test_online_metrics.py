"""The study metrics computed online: tpsmc.runtime.metrics.MetricAccumulator and the controller
FMUs' metric outputs (PythonFMU and native), against tpsmc.runtime.metrics.run_metrics on the
recorded trajectory (the independent reference: the offline functions on the table)."""

import json
import math

import numpy as np
import pytest

from tpsmc.runtime import metrics as M
from tpsmc.cosim.closed_loop import closed_loop_layout, closed_loop_start_values
from tpsmc.cosim.master import CoSimulation
from tpsmc.runtime.variables import METRIC_OUTPUTS, closed_loop_wiring
from tpsmc.export.native import native_available
from tpsmc.scenario import load_scenario

import fmu_cases

SETTINGS = M.MetricSettings(start_time=0.3, sigma_band=0.01, settle_band=0.05)
#: run_metrics' names of the FMU outputs (k_final is the k output at the end)
OFFLINE = [m for m in METRIC_OUTPUTS if m != "last_outside_time"]


def _close(a, b, rel=1e-12):
    if math.isnan(b):
        return math.isnan(a)
    return abs(a - b) <= rel * max(1.0, abs(b))


def _synthetic(t, x, xd, u, sigma, k):
    cols = ["time"] + [f"x{i + 1}" for i in range(x.shape[1])] + \
        [f"xd{i + 1}" for i in range(x.shape[1])] + ["u", "sigma", "k"]
    tab = np.empty(len(t), dtype=[(c, float) for c in cols])
    tab["time"] = t
    for i in range(x.shape[1]):
        tab[f"x{i + 1}"] = x[:, i]
        tab[f"xd{i + 1}"] = xd[:, i]
    tab["u"], tab["sigma"], tab["k"] = u, sigma, k
    return tab


@pytest.mark.parametrize("case", ["smooth", "settles_late", "never_settles", "nonfinite",
                                  "bound", "uneven_times"])
def test_accumulator_equals_run_metrics_on_synthetic_tables(case):
    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 2.0, 2001)
    if case == "uneven_times":
        t = np.sort(np.concatenate([[0.0, 2.0], rng.uniform(0, 2, 500)]))
    n = len(t)
    x = np.column_stack([np.exp(-3 * t) * np.cos(9 * t), 0.03 * np.exp(-t) * np.sin(t)])
    xd = np.zeros_like(x)
    u = np.sin(40 * t) * np.exp(-t)
    sigma = 0.05 * np.exp(-2 * t) * np.cos(30 * t)
    k = 0.5 + t
    if case == "settles_late":
        x[-300, 0] = 0.4
    if case == "never_settles":
        x[-1, 1] = 0.2
    if case == "nonfinite":
        u[700] = np.nan
    if case == "bound":
        x[500:520, 0] = 2e3
    tab = _synthetic(t, x, xd, u, sigma, k)
    ref = M.run_metrics(tab, SETTINGS)
    got = M.online_metrics(tab, SETTINGS)
    for m in OFFLINE:
        assert _close(got[m], ref[m]), (m, got[m], ref[m])
    if case == "bound":
        assert got["diverged"] == 1.0 and ref["diverged"] == 1.0
    if case == "nonfinite":
        assert all(math.isnan(got[m]) for m in OFFLINE if m != "diverged")
    if case == "settles_late":
        assert got["settling_time"] == t[n - 299] and got["last_outside_time"] == t[n - 300]
    if case == "never_settles":
        assert math.isnan(got["settling_time"]) and got["last_outside_time"] == t[-1]
    # state round trip
    acc = M.MetricAccumulator(SETTINGS)
    for i in range(5):
        acc = acc.advanced(t[i], x[i], x[i], u[i], sigma[i], k[i])
    back = M.MetricAccumulator.from_list(SETTINGS, json.loads(json.dumps(acc.to_list())))
    assert back == acc


# ---------------------------------------------------------------------------
# the FMUs' outputs against run_metrics on the trajectory they produced


KINDS = ["pythonfmu", pytest.param("native", marks=pytest.mark.skipif(
    not native_available(), reason=fmu_cases.NO_NATIVE))]


def _builds(request, kind):
    return request.getfixturevalue("built_fmus" if kind == "pythonfmu" else "native_fmus")


def _loop_run(build, scenario, design, stop_time, extra=None):
    """A master run recording the closed-loop columns and every metric output."""
    n = scenario.plant.n_states
    w = closed_loop_wiring(n)
    params = closed_loop_start_values(scenario, design)
    params.update({"controller.metrics_start_time": SETTINGS.start_time,
                   "controller.sigma_band": SETTINGS.sigma_band,
                   "controller.settle_band": SETTINGS.settle_band,
                   "controller.divergence_bound": SETTINGS.divergence_bound})
    params.update(extra or {})
    record = {**w.record, **{f"m_{m}": f"controller.{m}" for m in METRIC_OUTPUTS}}
    with CoSimulation({"plant": build.plant_fmu, "controller": build.controller_fmu},
                      w.connections, step=scenario.step, stop_time=stop_time,
                      parameters=params, record=record) as cs:
        res = cs.run(on_error="return")
    return res, closed_loop_layout(res.table, scenario)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name", ["fig12", "fig34", "fig56", "duffing"])
def test_fmu_metric_outputs_equal_run_metrics(request, kind, name, scenario_design):
    scenario = load_scenario(name)
    build = _builds(request, kind)(name)
    res, tab = _loop_run(build, scenario, scenario_design(name), 1.0)
    assert res.success, res.message
    # at the end and at intermediate points: the metrics of the samples so far
    n = len(tab)
    for k in (n // 2, 2 * n // 3, n - 1):
        ref = M.run_metrics(tab[:k + 1], SETTINGS)
        got = {m: float(res.table[f"m_{m}"][k]) for m in METRIC_OUTPUTS}
        for m in OFFLINE:
            assert _close(got[m], ref[m]), (name, kind, k, m, got[m], ref[m])
        e = np.abs(np.column_stack([tab[f"x{i}"] - tab[f"xd{i}"]
                                    for i in range(1, scenario.plant.n_states + 1)]))[:k + 1]
        outside = np.flatnonzero(e.max(axis=1) > SETTINGS.settle_band)
        expect = tab["time"][outside[-1]] if outside.size else math.nan
        assert _close(got["last_outside_time"], expect)
    # the run is not trivial: the windowed metrics and the settling time are defined
    assert 0.0 < res.table["m_sliding_fraction"][-1] <= 1.0
    assert res.table["m_tv_u"][-1] > 0.0


@pytest.mark.parametrize("kind", KINDS)
def test_divergence_flag_on_a_diverging_run(request, kind, scenario_design):
    """fig56 with a disturbance of 300: the state grows, leaves |x| <= 1 (the flag rises
    exactly where run_metrics says), then the TP domain (the run diverges)."""
    scenario = load_scenario("fig56")
    build = _builds(request, kind)("fig56")
    res, tab = _loop_run(build, scenario, scenario_design("fig56"), 0.5,
                         {"plant.w_offset": 300.0, "controller.divergence_bound": 1.0})
    assert not res.success and 5 < len(tab) < 500
    flags = res.table["m_diverged"]
    rows = len(tab) if kind == "native" else len(tab) - 1  # PythonFMU: NaN outputs at the end
    bound = M.MetricSettings(divergence_bound=1.0)
    for k in range(rows):
        x = np.column_stack([tab[f"x{i}"] for i in (1, 2, 3)])[:k + 1]
        assert flags[k] == (1.0 if M.exceeds_bound(x, bound.divergence_bound) else 0.0), k
    assert flags[0] == 0.0 and flags[rows - 1] == 1.0


@pytest.mark.parametrize("kind", KINDS)
def test_metric_state_is_part_of_the_fmu_state(request, kind):
    """Save the FMU state mid-run, run on, restore, run on again: the same metrics."""
    unpacked = request.getfixturevalue(
        "extracted_fmus" if kind == "pythonfmu" else "native_extracted")("fig56")
    inst = fmu_cases.Instance(unpacked["controller"], "c")
    inst.init()
    h = 1e-3
    names = list(METRIC_OUTPUTS)

    def steps(k0, k1):
        for k in range(k0, k1):
            inst.set({"x[1]": 0.3 * math.cos(k * h), "x[2]": 0.1, "x[3]": -0.2})
            assert inst.step(k * h, h) == 0
        inst.set({"x[1]": 0.3 * math.cos(k1 * h), "x[2]": 0.1, "x[3]": -0.2})
        return inst.get(names)

    mid = steps(0, 50)
    state = inst.fmu.getFMUstate()
    a = steps(50, 120)
    inst.fmu.setFMUstate(state)
    assert inst.get(names)[names.index("ise_x")] == mid[names.index("ise_x")]
    b = steps(50, 120)
    np.testing.assert_array_equal(a, b)
    assert a[names.index("ise_x")] > mid[names.index("ise_x")] > 0.0
    inst.close()
