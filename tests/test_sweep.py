"""Parameter studies: metrics, samplers, study files, execution on Dask, resume.

References are independent of the code under test: closed-form integrals and
counts for the metrics, the stratification property for the Latin hypercube,
and single runs (``Scenario.simulate`` and the metric functions, called
directly) for the studies.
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

from study_process import kill_study_after_rows, read_jsonl
from waiting import wait_for
from tpsmc.runtime import metrics as M
from tpsmc.scenario import load_scenario
from tpsmc.sweep import Study, StudyError, run_study
from tpsmc.sweep import samplers as S
from tpsmc.sweep.results import row_columns
from tpsmc.sweep.study import param_hash

PY = sys.executable


# ---------------------------------------------------------------------------
# metrics against analytic values


def test_ise_of_exponential():
    a, T = 2.0, 3.0
    t = np.linspace(0.0, T, 30001)
    expected = (1.0 - math.exp(-2 * a * T)) / (2 * a)
    assert M.ise(t, np.exp(-a * t)) == pytest.approx(expected, rel=1e-7)
    # vector signal: squared norm, [e, 2e] -> 5 times
    y = np.column_stack([np.exp(-a * t), 2 * np.exp(-a * t)])
    assert M.ise(t, y) == pytest.approx(5 * expected, rel=1e-7)
    # window t >= 1: int_1^T e^{-2at} dt
    win = (math.exp(-2 * a) - math.exp(-2 * a * T)) / (2 * a)
    assert M.ise(t, np.exp(-a * t), start_time=1.0) == pytest.approx(win, rel=1e-6)


def test_iae_and_max_abs():
    t = np.linspace(0.0, math.pi, 20001)
    assert M.iae(t, np.sin(t)) == pytest.approx(2.0, rel=1e-7)
    y = np.where(t < 1.0, 5.0, np.cos(t))  # 5 before t = 1, |cos| <= |cos 1|... after
    assert M.max_abs(t, y) == 5.0
    after = t >= 2.0
    assert M.max_abs(t, y, start_time=2.0) == pytest.approx(np.abs(np.cos(t[after])).max())
    assert M.max_abs(t, -y) == 5.0


def test_total_variation_of_known_sequences():
    assert M.total_variation([0.0, 1.0, -1.0, 2.0]) == 6.0
    assert M.total_variation([3.0]) == 0.0
    t = np.linspace(0.0, 2 * math.pi, 100001)
    assert M.total_variation(np.sin(t)) == pytest.approx(4.0, rel=1e-8)
    # a square wave of amplitude 1 switching 10 times: 10 * 2
    u = np.repeat([1.0, -1.0] * 5 + [1.0], 7)
    assert M.total_variation(u) == 20.0


def test_settling_time_of_known_signals():
    h = 1e-3
    t = np.arange(0, 5001) * h
    y = np.exp(-t)
    ts = M.settling_time(t, y, 0.05)
    # first sample with e^{-t} <= 0.05, i.e. t >= ln 20
    assert math.log(20.0) <= ts < math.log(20.0) + h
    assert y[round(ts / h)] <= 0.05 < y[round(ts / h) - 1]
    # leaves the band again: settles only after the last excursion
    z = np.array([1.0, 0.0, 0.0, 1.0, 0.0, 0.0])
    tz = np.arange(6) * 0.5
    assert M.settling_time(tz, z, 0.5) == 2.0
    # still outside at the end: not settled
    assert math.isnan(M.settling_time(tz, np.append(z[:-1], 1.0), 0.5))
    # always inside: the first time considered
    assert M.settling_time(tz, 0.1 * z, 0.5) == 0.0
    assert M.settling_time(tz, 0.1 * z, 0.5, start_time=1.0) == 1.0
    # a vector: the largest component counts
    v = np.column_stack([0.1 * z, z])
    assert M.settling_time(tz, v, 0.5) == 2.0


def test_fraction_within_of_a_sine():
    t = np.linspace(0.0, 2 * math.pi, 600001)
    # |sin t| <= 1/2 on 4 arcs of length pi/6 out of 2 pi
    assert M.fraction_within(t, np.sin(t), 0.5) == pytest.approx(1 / 3, abs=1e-5)
    # on [pi/2, 2pi]: 3 arcs of pi/6 out of 3pi/2
    assert M.fraction_within(t, np.sin(t), 0.5, start_time=math.pi / 2) == pytest.approx(
        1 / 3, abs=1e-5)


def test_metric_errors_name_the_argument():
    t = np.linspace(0, 1, 11)
    with pytest.raises(ValueError, match="band must be finite and > 0, got 0"):
        M.settling_time(t, t, 0.0)
    with pytest.raises(ValueError, match=r"start_time = 2\.0 s is after the last sample"):
        M.max_abs(t, t, start_time=2.0)
    with pytest.raises(ValueError, match="y must have shape"):
        M.ise(t, np.ones(5))
    with pytest.raises(ValueError, match="t must be non-decreasing"):
        M.ise(t[::-1], t)
    with pytest.raises(ValueError, match="metrics.sigma_band must be >= 0, got -1"):
        M.MetricSettings(sigma_band=-1.0)
    with pytest.raises(ValueError, match="metrics.settle_band must be a finite number"):
        M.MetricSettings(settle_band=float("nan"))


def _synthetic_table(t, x, xd, u, sigma, k):
    cols = {"time": t}
    for i in range(x.shape[1]):
        cols[f"x{i + 1}"] = x[:, i]
    for i in range(xd.shape[1]):
        cols[f"xd{i + 1}"] = xd[:, i]
    cols.update(u=u, sigma=sigma, k=k)
    tab = np.empty(t.size, dtype=[(c, float) for c in cols])
    for c, v in cols.items():
        tab[c] = v
    return tab


def test_run_metrics_on_a_synthetic_table():
    t = np.linspace(0.0, 2.0, 2001)
    x = np.column_stack([np.exp(-t), np.zeros_like(t)])
    xd = np.column_stack([np.zeros_like(t), 0.5 * np.exp(-t)])
    u = np.where(np.arange(t.size) % 2 == 0, 1.0, -1.0)  # chattering +-1
    sigma = 0.2 * np.exp(-3 * t)
    k = 1.0 + t
    s = M.MetricSettings(start_time=0.5, sigma_band=0.01, settle_band=0.2)
    m = M.run_metrics(_synthetic_table(t, x, xd, u, sigma, k), s)
    assert list(m) == list(M.METRICS)
    e2 = (1 - math.exp(-4.0)) / 2  # int_0^2 e^{-2t}
    assert m["ise_x"] == pytest.approx(e2, rel=1e-6)
    assert m["ise_e"] == pytest.approx(1.25 * e2, rel=1e-6)  # |e|^2 = e^{-2t} (1 + 1/4)
    assert m["max_abs_u"] == 1.0
    assert m["max_abs_sigma"] == pytest.approx(0.2 * math.exp(-1.5), rel=1e-12)
    assert m["k_final"] == 3.0
    assert m["tv_u"] == 2.0 * (t.size - 1)
    assert math.log(5.0) <= m["settling_time"] < math.log(5.0) + 1e-3  # max |e| = e^{-t}
    # |sigma| <= 0.01 from t = ln(20)/3 on; window [0.5, 2]
    t_in = math.log(20.0) / 3
    assert m["sliding_fraction"] == pytest.approx((2.0 - t_in) / 1.5, abs=2e-3)
    assert m["diverged"] == 0.0
    # a state beyond the bound: diverged
    big = _synthetic_table(t, 1e4 * x, xd, u, sigma, k)
    assert M.run_metrics(big, s)["diverged"] == 1.0
    # a non-finite entry: diverged, metrics nan
    bad = x.copy()
    bad[-1, 0] = np.nan
    mb = M.run_metrics(_synthetic_table(t, bad, xd, u, sigma, k), s)
    assert mb["diverged"] == 1.0 and math.isnan(mb["ise_x"])


# ---------------------------------------------------------------------------
# samplers


def test_latin_hypercube_is_stratified_and_seeded():
    n, d = 37, 4
    u = S.latin_hypercube_unit(n, d, seed=5)
    assert u.shape == (n, d)
    assert np.all((u >= 0) & (u < 1))
    for j in range(d):  # exactly one point per stratum [i/n, (i+1)/n) in every coordinate
        assert sorted(np.floor(u[:, j] * n).astype(int)) == list(range(n))
    assert np.array_equal(u, S.latin_hypercube_unit(n, d, seed=5))
    assert not np.allclose(u, S.latin_hypercube_unit(n, d, seed=6))


def test_uniform_sampler_is_seeded():
    a = S.uniform_unit(50, 3, seed=1)
    assert np.array_equal(a, S.uniform_unit(50, 3, seed=1))
    assert not np.allclose(a, S.uniform_unit(50, 3, seed=2))
    assert np.all((a >= 0) & (a < 1))
    with pytest.raises(ValueError, match="seed must be an integer >= 0, got -1"):
        S.uniform_unit(5, 1, seed=-1)
    with pytest.raises(ValueError, match=r"n \(number of samples\) must be an integer >= 1"):
        S.latin_hypercube_unit(0, 1, seed=1)


def test_scale_unit_keeps_strata():
    n = 12
    u = S.latin_hypercube_unit(n, 1, seed=3)[:, 0]
    # integers 0..11 from 12 strata: each exactly once
    assert sorted(S.scale_unit(u, low=0, high=n - 1, integer=True)) == list(range(n))
    # log scale: log10(v) stratified over [-3, 0]
    v = np.log10(S.scale_unit(u, low=1e-3, high=1.0, scale="log"))
    assert sorted(np.floor((v + 3) / 3 * n).astype(int)) == list(range(n))
    # choice from values: each value equally often
    w = S.scale_unit(u, values=[10, 20, 30])
    assert sorted(w) == [10] * 4 + [20] * 4 + [30] * 4
    with pytest.raises(ValueError, match="scale 'log' needs low > 0"):
        S.scale_unit(u, low=0.0, high=1.0, scale="log")


def test_grid_order_last_fastest():
    assert S.grid_points([[1, 2], [10, 20, 30]]) == [
        (1, 10), (1, 20), (1, 30), (2, 10), (2, 20), (2, 30)]
    with pytest.raises(ValueError, match="equal lengths"):
        S.zip_points([[1, 2], [3]])


# ---------------------------------------------------------------------------
# study files


def _write(tmp_path, text, name="study.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


LIB_HEAD = """
[study]
name = "t"
engine = "library"
scenario = "fig56"
stop_time = 0.5
step = 1e-3
"""


def test_study_file_grid_and_lhs(tmp_path):
    st = Study.from_toml(_write(tmp_path, LIB_HEAD + """
    [fixed]
    plant.w_seed = 4
    [parameters]
    controller.kbar = [0.05, 0.5]
    "controller.psi" = { start = 1e-3, stop = 1e-1, num = 3, scale = "log" }
    """))
    s = st.samples()
    assert len(st) == 6
    assert [r["controller.kbar"] for r in s] == [0.05] * 3 + [0.5] * 3
    assert [r["controller.psi"] for r in s[:3]] == pytest.approx([1e-3, 1e-2, 1e-1])
    assert st.run_parameters(s[0]) == {"plant.w_seed": 4, **s[0]}
    lhs = Study.from_toml(_write(tmp_path, LIB_HEAD + """
    [sampling]
    method = "lhs"
    n = 20
    seed = 7
    [parameters]
    plant.d1 = { low = 0.0, high = 0.6 }
    plant.w_seed = { low = 0, high = 19, integer = true }
    """, "lhs.toml"))
    runs = lhs.samples()
    assert runs == lhs.samples()  # seeded: reproducible
    assert sorted(r["plant.w_seed"] for r in runs) == list(range(20))
    assert all(isinstance(r["plant.w_seed"], int) for r in runs)
    assert sorted(np.floor(np.array([r["plant.d1"] for r in runs]) / 0.6 * 20).astype(int)) \
        == list(range(20))
    # the digest ignores comments and formatting, not values
    same = Study.from_toml(_write(tmp_path, "# a comment\n" + (tmp_path / "lhs.toml").read_text(),
                                  "lhs2.toml"))
    assert same.digest() == lhs.digest()
    other = Study.from_toml(_write(tmp_path, (tmp_path / "lhs.toml").read_text().replace(
        "seed = 7", "seed = 8"), "lhs3.toml"))
    assert other.digest() != lhs.digest()


@pytest.mark.parametrize("body, match", [
    ("[parameters]\ncontroller.kbar = [1]\n[bogus]\nx = 1\n", r"unknown key\(s\) \['bogus'\]"),
    ("[parameters]\nkbar = [1, 2]\n", "must have the form 'instance.variable'"),
    ("[parameters]\ncontroller.kbar = { low = 0, high = 1 }\n",
     "low/high defines a random range, but the sampling method is 'grid'"),
    ("[sampling]\nmethod = \"lhs\"\nn = 5\n[parameters]\ncontroller.kbar = { low = 0, high = 1 }\n",
     "sampling.seed must be an integer >= 0"),
    ("[sampling]\nmethod = \"list\"\n[parameters]\ncontroller.kbar = [1, 2]\n"
     "controller.psi = [1]\n", "equal lengths"),
    ("[sampling]\nmethod = \"sobol\"\n[parameters]\ncontroller.kbar = [1]\n",
     r"sampling.method = 'sobol' is not allowed; allowed: \['grid', 'list', 'random', 'lhs'\]"),
    ("[parameters]\ncontroller.kbar = 2.0\n", "put constant values in \\[fixed\\]"),
    ("[metrics]\nstart_time = 3.0\n[parameters]\ncontroller.kbar = [1]\n",
     "metrics.start_time = 3.0 s must be before study.stop_time = 0.5 s"),
    ("[summary]\nobjective = \"speed\"\n[parameters]\ncontroller.kbar = [1]\n",
     "summary.objective = 'speed' is not a metric"),
])
def test_study_file_errors(tmp_path, body, match):
    with pytest.raises(StudyError, match=match):
        Study.from_toml(_write(tmp_path, LIB_HEAD + body))


def test_study_header_errors(tmp_path):
    with pytest.raises(StudyError, match="is not a whole number of steps"):
        Study.from_toml(_write(tmp_path, LIB_HEAD.replace("stop_time = 0.5", "stop_time = 0.5005")
                               + "[parameters]\nplant.d1 = [0]\n"))
    with pytest.raises(StudyError, match="study.engine = 'matlab' is not allowed"):
        Study.from_toml(_write(tmp_path, LIB_HEAD.replace('"library"', '"matlab"')
                               + "[parameters]\nplant.d1 = [0]\n"))
    with pytest.raises(StudyError, match=r"study file .*missing.toml': unreadable"):
        Study.from_toml(tmp_path / "missing.toml")


def test_unknown_parameter_name_is_refused_before_running(tmp_path):
    p = _write(tmp_path, LIB_HEAD + "[parameters]\ncontroller.kbarr = [1, 2]\n")
    with pytest.raises(StudyError, match=r"unknown parameter name\(s\) \['controller.kbarr'\]"):
        run_study(p, tmp_path / "out", workers=0, progress=False, plots=False)
    assert not (tmp_path / "out" / "runs.jsonl").exists()


def test_runs_are_allowed_the_steps_the_study_was_allowed(tmp_path):
    """One bound on a run's steps: the study's (Limits, --max-steps), not the scenario's
    max_steps on top of it."""
    import tpsmc
    from tpsmc.result import MAX_STEPS
    from tpsmc.sweep import Limits

    assert Limits().max_steps == MAX_STEPS
    text = (Path(tpsmc.__file__).parent / "scenarios" / "fig56.toml").read_text()
    text = text.replace("stop_time = 10.0", "stop_time = 0.1\nmax_steps = 100")
    (tmp_path / "short.toml").write_text(text)
    p = _write(tmp_path, LIB_HEAD.replace('scenario = "fig56"', 'scenario = "short.toml"')
               .replace("stop_time = 0.5", "stop_time = 0.2")
               + "[parameters]\ncontroller.kbar = [1.0]\n")
    res = run_study(p, tmp_path / "out", workers=0, progress=False, plots=False)
    assert [r["status"] for r in res.rows] == ["ok"], res.rows
    with pytest.raises(StudyError, match="more than the limit of 150 steps per run"):
        Study.from_toml(p, limits=Limits(max_steps=150))


# ---------------------------------------------------------------------------
# execution: local cluster, remote cluster, failure isolation, resume


def _single_run_metrics(params: dict, stop_time: float, settings: M.MetricSettings,
                        scenario: str = "fig56", step: float = 1e-3) -> dict:
    """Independent reference: one run through the scenario API, metrics called directly."""
    res = load_scenario(scenario).with_overrides(params).simulate(h=step, stop_time=stop_time)
    assert res.success, res.message
    return M.run_metrics(res.table, settings)


@pytest.fixture(scope="module")
def local_client():
    """A local Dask cluster of 2 worker processes (1 thread each), shared by the tests here."""
    distributed = pytest.importorskip("distributed")
    import logging

    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR)
    client = distributed.Client(cluster)
    yield client
    client.close()
    cluster.close()


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    """The controller and plant FMUs of scenario fig56 (built once for this module)."""
    from tpsmc.export.pythonfmu import build_pythonfmu as build_fmus

    built = build_fmus("fig56", tmp_path_factory.mktemp("fmus"))
    return built.controller_fmu, built.plant_fmu


def _fmu_head(fmus) -> str:
    ctrl, plant = fmus
    return LIB_HEAD.replace('engine = "library"', 'engine = "fmu"') + textwrap.dedent(f"""
    [fmus]
    controller = "{ctrl}"
    plant = "{plant}"
    """)


GRID_BODY = """
[fixed]
plant.w_seed = 2
[parameters]
controller.kbar = [0.05, 2.0]
plant.d1 = [0.0, 0.6]
[metrics]
start_time = 0.2
sigma_band = 0.005
settle_band = 0.3
"""


def test_grid_study_on_local_cluster_matches_single_runs(tmp_path, local_client, fmus):
    """The FMU closed loop on 2 worker processes against single library runs."""
    study = Study.from_toml(_write(tmp_path, _fmu_head(fmus) + GRID_BODY))
    assert study.engine == "fmu"
    res = run_study(study, tmp_path / "out", client=local_client, batch_size=1,
                    progress=False)
    # the expected rows: the grid in C order, every run ok
    expected = [{"controller.kbar": a, "plant.d1": b} for a in (0.05, 2.0) for b in (0.0, 0.6)]
    assert [r["index"] for r in res.rows] == [0, 1, 2, 3]
    assert [{k: r[k] for k in expected[0]} for r in res.rows] == expected
    assert [r["status"] for r in res.rows] == ["ok"] * 4
    assert res.counts() == {"ok": 4, "failed": 0, "diverged": 0}
    for row, params in zip(res.rows, expected):
        # independent: the pure-Python loop of the scenario, metrics called directly
        ref = _single_run_metrics({"plant.w_seed": 2, **params}, 0.5, study.metrics)
        for name in M.METRICS:
            assert row[name] == pytest.approx(ref[name], rel=1e-9, abs=1e-12), name
        assert 0.0 < row["settling_time"] < 0.5
        assert row["t_end"] == pytest.approx(0.5)
        assert row["param_hash"] == param_hash(params)
        assert row["worker"].rsplit(":", 1)[1] != str(os.getpid())  # computed on a worker
    # the varied parameters matter (the study is not trivially constant)
    assert len({r["k_final"] for r in res.rows}) == 4
    # results.csv: the same rows, every column
    import csv

    with open(res.files["csv"]) as f:
        table = list(csv.DictReader(f))
    assert list(table[0]) == row_columns(study)
    assert [float(t["ise_e"]) for t in table] == [r["ise_e"] for r in res.rows]
    # runs.jsonl holds every run exactly once
    assert sorted(r["index"] for r in read_jsonl(tmp_path / "out" / "runs.jsonl")) == [0, 1, 2, 3]
    # a heat map for the 2-D grid
    assert [p.name for p in res.files["plots"]] == ["heatmap_ise_e.png",
                                                     "heatmap_sliding_fraction.png"]
    assert all(p.stat().st_size > 1000 for p in res.files["plots"])
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    best = min(res.rows, key=lambda r: r["ise_e"])
    assert summary["best"][0]["index"] == best["index"]
    assert summary["counts"] == {"ok": 4, "failed": 0, "diverged": 0}


FAIL_BODY = """
[sampling]
method = "list"
[parameters]
controller.psi = [0.005, -1.0, 0.005, 0.01]
plant.w_offset = [0.05, 0.05, 300.0, 0.0]
"""


@pytest.mark.parametrize("engine", ["fmu", "library"])
def test_failure_isolation_on_local_cluster(tmp_path, local_client, fmus, engine):
    """An invalid psi fails, a huge disturbance diverges, the other runs complete."""
    head = _fmu_head(fmus) if engine == "fmu" else LIB_HEAD
    study = Study.from_toml(_write(tmp_path, head + FAIL_BODY))
    res = run_study(study, tmp_path / "out", client=local_client, batch_size=4,
                    progress=False, plots=False)
    st = [r["status"] for r in res.rows]
    assert st == ["ok", "failed", "diverged", "ok"]
    # the FMU engine: refused by the master's value check (the FMUs declare min = 0) before
    # it reaches the FMU; the library: by SMCParams
    assert ("controller.psi = -1.0 is outside the range [0.0, inf] the variable declares"
            if engine == "fmu" else "psi must be finite and >= 0, got -1.0") \
        in res.rows[1]["message"]
    assert "outside the domain" in res.rows[2]["message"]
    assert res.rows[2]["diverged"] == 1.0 and 0.1 < res.rows[2]["t_end"] < 0.5
    assert all(math.isnan(res.rows[i]["ise_e"]) for i in (1, 2))
    for i in (0, 3):
        ref = _single_run_metrics(study.run_parameters(study.samples()[i]), 0.5, study.metrics)
        assert res.rows[i]["ise_e"] == pytest.approx(ref["ise_e"], rel=1e-9)
    assert "1 failed, 1 diverged" in res.summary_text()


def _stop(proc):
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


def test_study_on_a_separate_scheduler_and_worker(tmp_path, fmus):
    """A real cluster: scheduler and worker started as separate processes on loopback."""
    pytest.importorskip("distributed")
    sched_file = tmp_path / "scheduler.json"
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    logs = [open(tmp_path / "scheduler.log", "w"), open(tmp_path / "worker.log", "w")]
    sched = subprocess.Popen(
        [PY, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
         "--no-dashboard", "--dashboard-address", "127.0.0.1:0",
         "--scheduler-file", str(sched_file)],
        stdout=logs[0], stderr=subprocess.STDOUT, env=env, cwd=tmp_path)
    procs = [sched]
    try:
        wait_for(sched_file.exists, 60, "the scheduler file")
        wait_for(lambda: "address" in sched_file.read_text(), 10, "the scheduler address")
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        worker = subprocess.Popen(
            [PY, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
             "--nworkers", "1", "--no-dashboard", "--host", "127.0.0.1"],
            stdout=logs[1], stderr=subprocess.STDOUT, env=env, cwd=tmp_path)
        procs.append(worker)
        study = Study.from_toml(_write(tmp_path, _fmu_head(fmus) + GRID_BODY))
        res = run_study(study, tmp_path / "out", scheduler=address, progress=False,
                        plots=False)
        assert res.counts() == {"ok": 4, "failed": 0, "diverged": 0}
        assert res.n_workers == 1
        # the rows were computed in the worker process, not here
        assert str(os.getpid()) not in {r["worker"].rsplit(":", 1)[1] for r in res.rows}
        for i in (0, 3):
            ref = _single_run_metrics({"plant.w_seed": 2, **study.samples()[i]}, 0.5,
                                      study.metrics)
            assert res.rows[i]["ise_e"] == pytest.approx(ref["ise_e"], rel=1e-9)
    finally:
        for p in reversed(procs):
            _stop(p)
        for f in logs:
            f.close()


RESUME_STUDY = LIB_HEAD + """
[sampling]
method = "random"
n = 40
seed = 11
[parameters]
controller.kbar = { low = 0.01, high = 1.0, scale = "log" }
plant.d2 = { low = 0.0, high = 0.4 }
"""


def test_killed_study_resumes_with_every_run_once(tmp_path):
    path = _write(tmp_path, RESUME_STUDY)
    out = tmp_path / "out"
    runs = out / "runs.jsonl"
    before = kill_study_after_rows(path, out, workers=1, rows=3)
    assert 3 <= len(before) < 40
    assert not (out / "results.csv").exists()  # no result presented as complete
    with open(runs, "a") as f:  # a row cut short by the kill
        f.write('{"index": 39, "param_hash": "')
    # a changed study is refused
    changed = _write(tmp_path, RESUME_STUDY.replace("seed = 11", "seed = 12"), "changed.toml")
    with pytest.raises(StudyError, match=r"the study changed since it was started \(differs in: "
                                         r"study.seed\)"):
        run_study(changed, out, workers=0, resume=True, progress=False, plots=False)
    # without --resume the folder is not overwritten
    with pytest.raises(StudyError, match="already holds study results; use --resume"):
        run_study(path, out, workers=0, progress=False, plots=False)
    res = run_study(path, out, workers=0, resume=True, progress=False, plots=False)
    assert res.n_new == 40 - len(before)
    after = read_jsonl(runs)
    assert sorted(r["index"] for r in after) == list(range(40))  # every run exactly once
    assert after[:len(before)] == before  # the rows written before the kill are kept as they were
    samples = Study.from_toml(path).samples()
    assert all(r["param_hash"] == param_hash(samples[r["index"]]) for r in after)
    assert [r["index"] for r in res.rows] == list(range(40))
    assert res.counts()["ok"] == 40
    # a resumed row equals a fresh single run
    i = after[-1]["index"]
    ref = _single_run_metrics(samples[i], 0.5, Study.from_toml(path).metrics)
    assert after[-1]["ise_e"] == pytest.approx(ref["ise_e"], rel=1e-12)
    # resuming a complete study runs nothing
    again = run_study(path, out, workers=0, resume=True, progress=False, plots=False)
    assert again.n_new == 0 and len(read_jsonl(runs)) == 40


def _full_row(study, index, status="ok"):
    """A complete row of ``study`` (every column of row_columns)."""
    from tpsmc.sweep.execute import failed_row

    row = failed_row(index, study.sample(index), "", cause="")
    row["status"] = status
    return row


def test_resume_refuses_a_corrupt_row_in_the_middle(tmp_path):
    from tpsmc.sweep.results import ResultStore

    study = Study.from_toml(_write(tmp_path, LIB_HEAD + "[parameters]\nplant.d1 = [0, 0.1, 0.2]\n"))
    store = ResultStore(tmp_path / "o", study, {"engine": "test"})
    assert store.open() == 0
    samples = study.samples()
    store.append([_full_row(study, 0)])
    store.close()
    with open(store.runs_path, "a") as f:
        f.write("garbage\n")
        f.write(json.dumps(_full_row(study, 1)) + "\n")
    with pytest.raises(StudyError, match="line 2 is corrupt"):
        ResultStore(tmp_path / "o", study, {"engine": "test"}).open(resume=True)
    # a row of another study (wrong parameter hash) is refused too
    row = _full_row(study, 2)
    row["param_hash"] = param_hash(samples[0])
    store.runs_path.write_text(json.dumps(row) + "\n")
    with pytest.raises(StudyError, match="run 2 with parameter hash .* is not a run of this study"):
        ResultStore(tmp_path / "o", study, {"engine": "test"}).open(resume=True)
    # other engine content (e.g. rebuilt FMUs that differ) is a changed study
    with pytest.raises(StudyError, match=r"differs in: engine.engine"):
        ResultStore(tmp_path / "o", study, {"engine": "other"}).open(resume=True)


def test_resume_rejects_an_incomplete_row(tmp_path):
    """A row holding only index and param_hash is corrupt, not a run done."""
    from tpsmc.sweep.results import ResultStore

    study = Study.from_toml(_write(tmp_path, LIB_HEAD + "[parameters]\nplant.d1 = [0, 0.1, 0.2]\n"))
    store = ResultStore(tmp_path / "o", study, {"engine": "test"})
    store.open()
    store.append([_full_row(study, 0)])
    store.close()
    with open(store.runs_path, "a") as f:
        f.write(json.dumps({"index": 1, "param_hash": param_hash(study.sample(1))}) + "\n")
        f.write(json.dumps(_full_row(study, 2)) + "\n")
    with pytest.raises(StudyError, match=r"line 2 is corrupt \(an incomplete run row \(missing "
                                         r"\['status'"):
        ResultStore(tmp_path / "o", study, {"engine": "test"}).open(resume=True)
    # a bad status is corrupt too
    bad = _full_row(study, 1)
    bad["status"] = ""
    store.runs_path.write_text(json.dumps(bad) + "\n" + json.dumps(_full_row(study, 2)) + "\n")
    with pytest.raises(StudyError, match=r"line 1 is corrupt \(status '' is not one of"):
        ResultStore(tmp_path / "o", study, {"engine": "test"}).open(resume=True)
    # so is a metric that is an integer beyond the doubles (json reads any integer)
    big = json.dumps(_full_row(study, 1)).replace('"ise_e": NaN', '"ise_e": 1' + "0" * 400)
    assert "0" * 400 in big
    store.runs_path.write_text(big + "\n" + json.dumps(_full_row(study, 2)) + "\n")
    with pytest.raises(StudyError, match=r"line 1 is corrupt \(a number beyond the range of a "
                                         r"double\)"):
        ResultStore(tmp_path / "o", study, {"engine": "test"}).open(resume=True)
    # the same incomplete row as the last line is a write cut short: dropped, rerun
    store.runs_path.write_text(json.dumps(_full_row(study, 0)) + "\n" + json.dumps(
        {"index": 1, "param_hash": param_hash(study.sample(1))}) + "\n")
    again = ResultStore(tmp_path / "o", study, {"engine": "test"})
    assert again.open(resume=True) == 1
    assert list(again.pending()) == [1, 2]
    again.close()
    assert len(read_jsonl(store.runs_path)) == 1


def test_progress_bar_text_and_log_lines():
    import io

    from tpsmc.sweep.progress import ProgressBar, format_duration

    assert format_duration(3725) == "1:02:05" and format_duration(65) == "1:05"
    assert format_duration(float("nan")) == "--:--"
    stream = io.StringIO()  # not a terminal: one line per 10 %
    bar = ProgressBar(20, initial=5, stream=stream)
    bar.start()
    bar.update(["ok", "failed", "diverged"])
    bar.update(["ok"] * 12)
    lines = stream.getvalue().splitlines()
    assert lines[0].startswith("[" + "#" * 8 + "." * 22 + "] 5/20  25%")
    assert "20/20 100%" in lines[-1] and "ETA 0:00" in lines[-1]
    assert "(ok 13, failed 1, diverged 1)" in lines[-1]
    assert len(lines) == 3  # start, 40 % (8/20), 100 %


# ---------------------------------------------------------------------------
# command line and the example studies


def test_cli_help_and_errors(tmp_path, capsys):
    from tpsmc.cli.sweep import main

    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for opt in ("STUDY.toml", "--scheduler ADDRESS", "--workers N", "--resume", "--out DIR"):
        assert opt in out
    bad = _write(tmp_path, LIB_HEAD + "[parameters]\ncontroller.kbar = [1]\n[oops]\n")
    assert main([str(bad), "--workers", "0"]) == 2
    assert "[top level]: unknown key(s) ['oops']; allowed: fixed, fmus" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:  # argparse: one cluster option only
        main([str(bad), "--workers", "1", "--scheduler", "tcp://127.0.0.1:1"])
    assert exc.value.code == 2


def test_cli_runs_a_study_in_process(tmp_path, capsys):
    from tpsmc.cli.sweep import main

    p = _write(tmp_path, LIB_HEAD + """
    [sampling]
    method = "list"
    [parameters]
    controller.kbar = [0.05, 0.5, 5.0]
    """)
    out = tmp_path / "o"
    assert main([str(p), "--workers", "0", "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "3 runs: 3 ok, 0 failed, 0 diverged" in text
    rows = read_jsonl(out / "runs.jsonl")
    ref = _single_run_metrics({"controller.kbar": 5.0}, 0.5, M.MetricSettings())
    assert rows[2]["k_final"] == pytest.approx(ref["k_final"], rel=1e-12)
    assert [p.name for p in sorted((out / "plots").iterdir())] == [
        "scatter_ise_e.png", "scatter_sliding_fraction.png"]


@pytest.mark.parametrize("name, n_runs", [("gain_sweep", 36), ("monte_carlo_sigma", 48)])
def test_example_studies_are_valid(name, n_runs):
    root = Path(__file__).resolve().parent.parent / "studies"
    study = Study.from_toml(root / f"{name}.toml")
    assert study.engine == "fmu" and study.scenario == "fig56"
    assert len(study) == n_runs
    names = set(load_scenario("fig56").override_names())
    assert set(study.parameter_names) <= names


class _CrashSpec:
    """A runner spec whose run kills its worker process for ``crash = 1`` (test only)."""

    key = "crash-spec"

    def make_runner(self, payload=None):
        return _CrashRunner()


class _CrashRunner:
    def run(self, params):
        from tpsmc.sweep.runners import RunOutput

        if params["crash"] == 1:
            os._exit(3)  # the worker process dies in the middle of a task
        t = np.linspace(0.0, 1.0, 11)
        tab = _synthetic_table(t, np.column_stack([np.exp(-t)]), np.zeros((11, 1)),
                               np.zeros(11), np.zeros(11), np.full(11, params["crash"]))
        return RunOutput("ok", "", tab, 0.0, 0.0)

    def close(self):
        pass


def test_a_run_that_kills_its_worker_is_recorded_and_the_others_complete(tmp_path):
    """Dask reruns a task whose worker died; after KilledWorker the batch is split and
    only the guilty run is recorded as failed."""
    distributed = pytest.importorskip("distributed")
    import logging

    import cloudpickle
    import dask

    from tpsmc.sweep.execute import _execute_dask

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    study = Study.from_toml(_write(tmp_path, LIB_HEAD + "[parameters]\nplant.d1 = [0]\n"))
    batch = [(0, {"crash": 0}), (1, {"crash": 1}), (2, {"crash": 2})]
    rows = []
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                      dashboard_address="127.0.0.1:0",
                                      silence_logs=logging.CRITICAL) as cluster, \
                distributed.Client(cluster) as client:
            _execute_dask(client, _CrashSpec(), None, study, [batch],
                          lambda block: rows.extend(block.rows()))
    cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    by_index = {r["index"]: r for r in rows}
    assert sorted(by_index) == [0, 1, 2]
    assert by_index[1]["status"] == "failed"
    assert "KilledWorker" in by_index[1]["message"]
    assert by_index[0]["status"] == by_index[2]["status"] == "ok", rows
    assert by_index[2]["k_final"] == 2.0
