"""Studies at compiled speed and the studies' side of hostile input:
the compiled driver against the master, records, kill and resume, limits, the folder
lock, output names, the cache folders, typed failure causes.

The references: the master path (tpsmc.cosim over the same FMUs, metrics from the
recorded table by tpsmc.runtime.metrics) for the rows of the compiled driver; the master's own
value check (tpsmc.cosim.SystemVariables) for the messages of refused values.
"""

import csv
import json
import math
import os
import signal
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import fmu_cases
from study_process import fmu_study_file, kill_study_after_rows, read_jsonl
from waiting import wait_for
from tpsmc.export.native import native_available
from tpsmc.runtime.metrics import METRICS
from tpsmc.result import MAX_STEPS
from tpsmc.sweep import Study, StudyError, run_study
from tpsmc.sweep.results import row_columns

PY = sys.executable
pytestmark = pytest.mark.skipif(not native_available(), reason=fmu_cases.NO_NATIVE)


def _write(path: Path, text: str) -> Path:
    path.write_text(textwrap.dedent(text))
    return path


def _study(tmp_path, fmus, scenario, body, *, runner="auto", name="fast", stop_time=0.5,
           file="study.toml"):
    return fmu_study_file(tmp_path / file, fmus, body, scenario=scenario, stop_time=stop_time,
                          runner=runner, name=name)


# the runs of every scenario: ok ones, an invalid value (failed), a huge disturbance (the
# state leaves the TP domain: diverged), a start outside the domain (diverged at t = 0)
RUNS = """
[sampling]
method = "list"
[parameters]
controller.psi = [0.005, -1.0, 0.005, 0.01, 0.005]
plant.w_offset = [0.05, 0.05, 300.0, 0.0, 0.0]
"plant.x0[1]" = [0.3, 0.3, 0.3, -0.2, 50.0]
[metrics]
start_time = 0.2
sigma_band = 0.01
settle_band = 0.2
"""
STATUS = ["ok", "failed", "diverged", "ok", "diverged"]
CAUSE = ["", "setup", "diverged", "", "diverged"]
_TIMING = {"elapsed", "sim_time", "worker"}


def _same(a, b, rel=1e-9):
    if isinstance(b, float) and math.isnan(b):
        return isinstance(a, float) and math.isnan(a)
    if isinstance(b, float):
        return abs(a - b) <= rel * max(1.0, abs(b))
    return a == b


@pytest.mark.parametrize("name", ["fig12", "fig34", "fig56", "duffing"])
def test_compiled_driver_rows_equal_the_master_rows(tmp_path, native_fmus, name):
    fmus = native_fmus(name)
    rows = {}
    for runner in ("master", "compiled"):
        path = _study(tmp_path, fmus, name, RUNS + "[record]\ncolumns = ['x1', 'u', 'sigma', "
                      "'xd1']\nevery = 25\n", runner=runner, file=f"{runner}.toml")
        out = tmp_path / runner
        res = run_study(path, out, workers=0, progress=False, plots=False, log=lambda m: None)
        rows[runner] = list(res.rows)
    master, fast = rows["master"], rows["compiled"]
    assert [r["status"] for r in fast] == STATUS, [r["message"] for r in fast]
    assert [r["cause"] for r in fast] == CAUSE
    for a, b in zip(fast, master):
        for col in row_columns(Study.from_toml(tmp_path / "master.toml")):
            if col not in _TIMING:
                assert _same(a[col], b[col]), (name, a["index"], col, a[col], b[col])
    # refused where the value enters the FMU (the master's check: the FMU declares min = 0)
    assert "controller.psi = -1.0 is outside the range [0.0, inf] the variable declares" \
        in fast[1]["message"]
    assert "outside the domain" in fast[2]["message"] and 0.0 < fast[2]["t_end"] < 0.5
    assert math.isnan(fast[4]["t_end"])  # refused at the first exchange, t = 0
    for r in (fast[0], fast[3]):
        assert r["t_end"] == pytest.approx(0.5) and r["tv_u"] > 0.0 and r["ise_x"] > 0.0
    # the recorded trajectories: the same rows from both paths
    for i in (0, 2, 3):
        a = (tmp_path / "compiled" / "records" / f"run_{i:07d}.csv").read_text()
        b = (tmp_path / "master" / "records" / f"run_{i:07d}.csv").read_text()
        ra, rb = list(csv.reader(a.splitlines())), list(csv.reader(b.splitlines()))
        assert ra[0] == ["time", "x1", "u", "sigma", "xd1"] and len(ra) == len(rb)
        for x, y in zip(ra[1:], rb[1:]):
            assert all(_same(float(p), float(q)) for p, q in zip(x, y))
    assert len(ra) - 1 == 21  # 0, 25, ..., 500 of a complete run


def test_auto_runner_takes_the_driver_for_native_fmus_only(tmp_path, native_fmus, built_fmus):
    from tpsmc.sweep.execute import prepare_engine
    from tpsmc.sweep.fast import FastSpec

    nat = Study.from_toml(_study(tmp_path, native_fmus("fig56"), "fig56", RUNS))
    spec, _ = prepare_engine(nat)
    assert isinstance(spec, FastSpec)
    py = Study.from_toml(_study(tmp_path, built_fmus("fig56"), "fig56", RUNS, file="py.toml"))
    spec, _ = prepare_engine(py)
    assert not isinstance(spec, FastSpec)
    forced = Study.from_toml(_study(tmp_path, built_fmus("fig56"), "fig56", RUNS,
                                    runner="compiled", file="py2.toml"))
    with pytest.raises(StudyError, match="study.runner = 'compiled': the controller FMU is a "
                                         "PythonFMU unit"):
        prepare_engine(forced)


def test_killed_study_on_the_fast_path_resumes_with_every_run_once(tmp_path, native_fmus):
    fmus = native_fmus("fig56")
    path = _study(tmp_path, fmus, "fig56", """
    [sampling]
    method = "random"
    n = 600
    seed = 5
    [parameters]
    controller.kbar = { low = 0.01, high = 1.0, scale = "log" }
    plant.d1 = { low = 0.0, high = 0.6 }
    """, stop_time=8.0)
    out = tmp_path / "out"
    runs = out / "runs.jsonl"
    before = kill_study_after_rows(path, out, workers=2, rows=20)
    assert 20 <= len(before) < 600
    assert not (out / "results.csv").exists()
    res = run_study(path, out, workers=2, resume=True, progress=False, plots=False,
                    log=lambda m: None)
    after = read_jsonl(runs)
    assert sorted(r["index"] for r in after) == list(range(600))  # every run exactly once
    assert after[:len(before)] == before
    assert res.n_new == 600 - len(before) and res.counts()["ok"] == 600
    with open(out / "results.csv") as f:
        assert [int(r["index"]) for r in csv.DictReader(f)] == list(range(600))


# ---------------------------------------------------------------------------
# hostile input, the studies' side: exit status, message, nothing written
# outside the output folder


def _snapshot(root: Path, skip=()) -> dict:
    out = {}
    for p in sorted(root.rglob("*")):
        if any(s in p.parents or p == s for s in skip):
            continue
        st = p.lstat()
        out[str(p)] = (stat.S_IFMT(st.st_mode), st.st_size, st.st_mtime_ns)
    return out


def _cli(tmp_path, args, cwd=None):
    """``tpsmc sweep ARGS`` in a subprocess (exit status, stderr)."""
    proc = subprocess.run([PY, "-m", "tpsmc", "sweep", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd or tmp_path, timeout=300)
    assert "Traceback" not in proc.stderr, proc.stderr
    return proc.returncode, proc.stderr


LIB = """
[study]
name = "{name}"
engine = "library"
scenario = "fig56"
stop_time = {stop_time}
step = {step}
[parameters]
controller.kbar = [0.1, 1.0]
"""


@pytest.mark.parametrize("stop_time, step, match", [
    ("1e308", "1e-3", r"study.stop_time / study.step = 1e\+308 s / 0.001 s = inf steps per run "
                      rf"is more than the limit of {MAX_STEPS} steps per run \(raise it with "
                      r"--max-steps N"),
    ("4.0", "1e-300", rf"= 4e\+300 steps per run is more than the limit of {MAX_STEPS} steps"),
])
def test_unbounded_horizons_are_refused_up_front(tmp_path, stop_time, step, match):
    """stop_time = 1e308 (an OverflowError once) and step = 1e-300 (every run failed once)."""
    path = _write(tmp_path / "s.toml", LIB.format(name="h", stop_time=stop_time, step=step))
    before = _snapshot(tmp_path)
    code, err = _cli(tmp_path, [path, "--out", tmp_path / "o", "--workers", "0"])
    assert code == 2 and __import__("re").search(match, err), err
    assert _snapshot(tmp_path) == before and not (tmp_path / "o").exists()


def test_study_size_is_bounded_before_anything_is_allocated(tmp_path):
    """num = 100000000 on one axis was killed for memory at 24 GiB."""
    path = _write(tmp_path / "s.toml", LIB.format(name="big", stop_time=0.5, step=1e-3)
                  + 'controller.psi = { start = 0.001, stop = 0.1, num = 100000000 }\n')
    before = _snapshot(tmp_path)
    code, err = _cli(tmp_path, [path, "--out", tmp_path / "o"])
    assert code == 2
    assert ("the study has 200000000 runs, more than the limit of 1000000 runs per study "
            "(raise it with --max-runs N") in err
    assert _snapshot(tmp_path) == before
    # the limit is an option; steps per run too
    code, err = _cli(tmp_path, [path, "--out", tmp_path / "o", "--max-runs", "10"])
    assert code == 2 and "more than the limit of 10 runs per study" in err
    code, err = _cli(tmp_path, [path, "--out", tmp_path / "o", "--max-runs", "0"])
    assert code == 2 and "max_runs must be an integer >= 1, got 0" in err
    with pytest.raises(StudyError, match="more than the limit of 100 steps per run"):
        from tpsmc.sweep import Limits

        Study.from_toml(path, limits=Limits(max_steps=100))


def test_a_study_name_cannot_leave_the_sweeps_folder(tmp_path):
    """A study named ../../x once created its folder outside ./sweeps; now refused."""
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    path = _write(work / "s.toml", LIB.format(name="../../x", stop_time=0.01, step=1e-3))
    before = _snapshot(tmp_path)
    code, err = _cli(tmp_path, [path, "--workers", "0", "--no-plots"], cwd=work)
    assert code == 2
    assert "study.name = '../../x' is not allowed: it names the default output folder" in err
    assert _snapshot(tmp_path) == before and not (tmp_path / "x").exists()
    # a file name that is not a safe folder name gives a safe default name
    odd = _write(work / "my study!.toml", LIB.replace('name = "{name}"\n', "").format(
        stop_time=0.01, step=1e-3))
    assert Study.from_toml(odd).name == "my_study_"


def test_values_are_checked_against_their_fmi_type_where_they_enter(tmp_path, native_fmus):
    """The study checks every value with the master's own check
    (SystemVariables.resolve_values) before any run, with its message."""
    from fmpy import read_model_description

    from tpsmc.cosim import ConfigurationError, SystemVariables

    fmus = native_fmus("fig56")
    system = SystemVariables({
        role: {v.name: v for v in read_model_description(str(path)).modelVariables}
        for role, path in (("plant", fmus.plant_fmu), ("controller", fmus.controller_fmu))})

    def expected(name, value):
        try:
            system.resolve_values({name: value})
        except ConfigurationError as exc:
            return str(exc)
        return None

    cases = [("plant.w_seed", 2.5), ("controller.adaptation", 1.5),
             ("plant.w_seed", 99999999999), ("controller.adaptation", 2**32)]
    for name, value in cases:
        msg = expected(name, value)
        assert msg is not None, (name, value)
        path = _study(tmp_path, fmus, "fig56", f"""
        [fixed]
        "{name}" = {value!r}
        [parameters]
        controller.kbar = [0.1, 1.0]
        """, file="v.toml")
        before = _snapshot(tmp_path, skip=[Path(os.environ["TPSMC_CACHE_DIR"])])
        code, err = _cli(tmp_path, [path, "--out", tmp_path / "o", "--workers", "0"])
        assert code == 2 and f"[fixed] {name} = {value!r}: {msg}" in err, err
        assert _snapshot(tmp_path, skip=[Path(os.environ["TPSMC_CACHE_DIR"])]) == before


def test_one_writer_per_study_folder(tmp_path):
    """A --resume started while the study still ran once re-ran runs; now the
    second process is refused with the holder's pid and start time."""
    path = _write(tmp_path / "s.toml", LIB.format(name="lock", stop_time=0.5, step=1e-3)
                  .replace("controller.kbar = [0.1, 1.0]",
                           "controller.kbar = { start = 0.01, stop = 1.0, num = 400 }"))
    out = tmp_path / "o"
    first = subprocess.Popen([PY, "-m", "tpsmc", "sweep", str(path), "--workers", "1",
                              "--batch-size", "1", "--out", str(out), "--no-plots",
                              "--no-progress"], stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        wait_for(lambda: first.poll() is not None or (
            (out / "runs.jsonl").exists() and (out / "runs.jsonl").read_text()), 120,
            "the first row of the study")
        assert first.poll() is None
        before = _snapshot(tmp_path, skip=[out])
        code, err = _cli(tmp_path, [path, "--out", out, "--resume", "--workers", "1"])
        assert code == 2, err
        assert f"is in use by process {first.pid} on " in err and "(started 20" in err
        assert "one process writes a study folder at a time" in err
        assert _snapshot(tmp_path, skip=[out]) == before
    finally:
        os.killpg(first.pid, signal.SIGKILL)
        first.wait(10)
    # the holder is gone: the lock went with it, the study resumes
    res = run_study(path, out, workers=2, resume=True, progress=False, plots=False,
                    log=lambda m: None)
    assert sorted(r["index"] for r in read_jsonl(out / "runs.jsonl")) == list(range(400))
    assert res.counts()["ok"] == 400


def test_resume_with_an_incomplete_row_is_refused(tmp_path):
    """A row holding only index and param_hash is corrupt (from the command line)."""
    path = _write(tmp_path / "s.toml", LIB.format(name="inc", stop_time=0.05, step=1e-3)
                  .replace("[0.1, 1.0]", "[0.1, 0.5, 1.0]"))
    out = tmp_path / "o"
    assert _cli(tmp_path, [path, "--out", out, "--workers", "0", "--no-plots"])[0] == 0
    rows = (out / "runs.jsonl").read_text().splitlines()
    (out / "results.csv").unlink()
    stub = json.dumps({"index": 1, "param_hash": json.loads(rows[1])["param_hash"]})
    (out / "runs.jsonl").write_text("\n".join([rows[0], stub, rows[2]]) + "\n")
    before = _snapshot(tmp_path, skip=[out / ".lock"])
    code, err = _cli(tmp_path, [path, "--out", out, "--resume", "--workers", "0"])
    assert code == 2 and "line 2 is corrupt (an incomplete run row (missing ['status'" in err
    # nothing changed, in the output folder either (its lock file aside): no results.csv
    assert _snapshot(tmp_path, skip=[out / ".lock"]) == before


def test_cache_folders_are_private_and_checked(tmp_path, monkeypatch):
    """One helper makes every cache folder (0700, owned by the user), and what
    is loaded is checked against its hash."""
    from tpsmc import cache

    root = tmp_path / "cache"
    monkeypatch.setenv(cache.ENV, str(root))
    d = cache.cache_dir("builds", "k")
    for p in (root, root / "builds", d):
        assert stat.S_IMODE(p.stat().st_mode) == 0o700 and p.stat().st_uid == os.getuid()
    f = cache.write_atomic(d / "x.bin", b"payload")
    assert cache.read_verified(f, cache.sha256(b"payload")) == b"payload"
    f.write_bytes(b"tampered")
    assert cache.read_verified(f, cache.sha256(b"payload")) is None and not f.exists()
    # a folder others may write, or owned by someone else, is refused
    (root / "builds").chmod(0o777)
    with pytest.raises(cache.CacheError, match=r"is writable by group or others \(mode 777\)"):
        cache.cache_dir("builds")
    (root / "builds").chmod(0o700)
    if os.getuid() == 0:
        os.chown(root / "builds", 12345, -1)
        with pytest.raises(cache.CacheError, match="is owned by uid 12345, not by you"):
            cache.cache_dir("builds")
        os.chown(root / "builds", 0, -1)
    with pytest.raises(cache.CacheError, match="name '..' is not allowed"):
        cache.cache_dir("..")
    # from the command line: exit 2 with the reason, nothing written
    bad = tmp_path / "shared"
    bad.mkdir()
    bad.chmod(0o777)
    path = _write(tmp_path / "s.toml", """
    [study]
    name = "c"
    scenario = "fig56"
    stop_time = 0.01
    [parameters]
    controller.kbar = [0.1]
    """)
    env = {**os.environ, cache.ENV: str(bad)}
    before = _snapshot(tmp_path)
    proc = subprocess.run([PY, "-m", "tpsmc", "sweep", str(path), "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert f"cache folder '{bad}' is writable by group or others" in proc.stderr
    assert _snapshot(tmp_path) == before


def test_library_engine_labels_a_start_outside_the_domain_diverged(tmp_path):
    """A start outside the domain is "diverged" in the library engine too (the FMU
    paths: the test above)."""
    path = _write(tmp_path / "s.toml", LIB.format(name="d", stop_time=0.05, step=1e-3)
                  .replace("controller.kbar = [0.1, 1.0]", '"plant.x0[1]" = [0.3, 50.0]'))
    res = run_study(path, tmp_path / "o", workers=0, progress=False, plots=False,
                    log=lambda m: None)
    rows = list(res.rows)
    assert [r["status"] for r in rows] == ["ok", "diverged"]
    assert rows[1]["cause"] == "diverged" and "outside the domain" in rows[1]["message"]
    assert set(METRICS) <= set(rows[1])


# ---------------------------------------------------------------------------
# scale: 100,000 short runs on 2 local workers


_SCALE = r"""
import json, resource, sys
from tpsmc.sweep import run_study
res = run_study(sys.argv[1], sys.argv[2], workers=2, progress=False, plots=False,
                resume=len(sys.argv) > 3, overwrite=len(sys.argv) <= 3, log=lambda m: None)
print(json.dumps({"maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "counts": res.counts(), "n_new": res.n_new,
                  "files": sorted(res.files)}))
"""


@pytest.mark.slow
def test_100000_short_runs_with_flat_client_memory(tmp_path):
    """100,000 runs of 0.01 s on 2 workers: the client's peak memory is that of a study of
    2,000 runs (no list of rows: they are streamed to disk), every run is in runs.jsonl
    and results.csv exactly once, a truncated study resumes."""
    script = tmp_path / "scale.py"
    script.write_text(_SCALE)

    def study(n):
        return _write(tmp_path / f"s{n}.toml", f"""
        [study]
        name = "scale"
        scenario = "fig56"
        stop_time = 0.01
        [sampling]
        method = "random"
        n = {n}
        seed = 1
        [parameters]
        controller.kbar = {{ low = 0.01, high = 1.0, scale = "log" }}
        plant.d1 = {{ low = 0.0, high = 0.6 }}
        plant.w_seed = {{ low = 0, high = 9999, integer = true }}
        """)

    def run(n, *extra):
        proc = subprocess.run([PY, str(script), str(study(n)), str(tmp_path / f"o{n}"), *extra],
                              capture_output=True, text=True, timeout=600, cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr[-3000:]
        return json.loads(proc.stdout.splitlines()[-1])

    run(2000)  # fills the cache (design step and build), so both measured runs start from it
    small = run(2000)
    big = run(100_000)
    assert big["counts"] == {"ok": 100_000, "failed": 0, "diverged": 0}
    assert big["maxrss_mb"] - small["maxrss_mb"] < 40, (small, big)
    out = tmp_path / "o100000"
    with open(out / "runs.jsonl", "rb") as f:
        indices = sorted(json.loads(line)["index"] for line in f)
    assert indices == list(range(100_000))
    try:
        import pandas
    except ImportError:
        pandas = None
    if pandas is not None:
        table = pandas.read_csv(out / "results.csv")
        assert list(table["index"]) == list(range(100_000))
    else:
        with open(out / "results.csv", newline="") as f:
            reader = csv.reader(f)
            header = next(reader)
            assert header == row_columns(Study.from_toml(study(100_000)))
            assert [int(r[0]) for r in reader] == list(range(100_000))
    # cut the study short (as a kill would) and resume: only the missing runs run again
    lines = (out / "runs.jsonl").read_bytes().splitlines(keepends=True)
    (out / "runs.jsonl").write_bytes(b"".join(lines[:60_000]) + lines[60_000][:40])
    (out / "results.csv").unlink()
    again = run(100_000, "--resume")
    assert again["n_new"] == 40_000 and again["counts"]["ok"] == 100_000
    with open(out / "runs.jsonl", "rb") as f:
        assert sorted(json.loads(line)["index"] for line in f) == list(range(100_000))


def test_a_dask_cluster_gives_the_rows_of_the_local_pool(tmp_path, native_fmus):
    """--scheduler works the same way: the compiled driver on Dask workers."""
    distributed = pytest.importorskip("distributed")
    import logging

    path = _study(tmp_path, native_fmus("fig56"), "fig56", RUNS)
    local = list(run_study(path, tmp_path / "local", workers=2, progress=False, plots=False,
                           log=lambda m: None).rows)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address="127.0.0.1:0",
                                  silence_logs=logging.ERROR) as cluster, \
            distributed.Client(cluster) as client:
        dask_rows = list(run_study(path, tmp_path / "dask", client=client, progress=False,
                                   plots=False, log=lambda m: None).rows)
    assert [r["status"] for r in dask_rows] == STATUS
    for a, b in zip(dask_rows, local):
        assert all(_same(a[c], b[c]) for c in a if c not in _TIMING), a["index"]
    assert {r["worker"] for r in dask_rows}.isdisjoint({r["worker"] for r in local})
