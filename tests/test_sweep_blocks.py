"""Blocks of runs in the compiled driver: the rows are exactly those of the run-by-run path.

The reference of every block is the unbatched path of the same runner
(:func:`tpsmc.sweep.execute.run_one`, ``json.dumps``, :mod:`csv`): the block's
``runs.jsonl`` lines are the bytes ``json.dumps`` writes for that row (timings taken
from the block), its CSV lines those of :mod:`csv`; the float text is Python's ``repr``,
checked on millions of doubles.
"""

from __future__ import annotations

import csv
import ctypes
import io
import json
import math
import os
import random
import sys

import numpy as np
import pytest

from study_process import fmu_study_file, kill_study_after_rows, read_jsonl
from tpsmc.export.native import native_unavailable_reason
from tpsmc.sweep import Study, run_study
from tpsmc.sweep.blocks import Block, csv_field
from tpsmc.sweep.execute import prepare_engine, run_batch, run_one
from tpsmc.sweep.results import row_columns
from tpsmc.sweep.runners import get_runner
from tpsmc.sweep.study import param_hash

pytestmark = pytest.mark.skipif(native_unavailable_reason() is not None,
                                reason="the compiled driver needs a C compiler")

_TIMING = ("elapsed", "sim_time")


def _driver():
    from tpsmc.sweep.fast import load_driver

    return load_driver()


def _format(values, json_form=False):
    a = np.ascontiguousarray(values, dtype=np.float64)
    out = ctypes.create_string_buffer(32 * len(a))
    lens = np.zeros(len(a), dtype=np.int32)
    _driver().tpsmc_format_doubles(len(a), a.ctypes.data, int(json_form), out, lens.ctypes.data)
    raw = out.raw
    return [raw[32 * i:32 * i + n].decode() for i, n in enumerate(lens)]


def test_floats_are_written_as_python_repr_writes_them():
    """Random bit patterns (every exponent, subnormals), random reals over many decades,
    every power of two and its neighbours, decimal literals, integers about 2^53 and the
    layout edges of repr (1e-5 / 1e-4, 1e16 / 1e15): the text of repr, and of json.dumps
    for the non-finite ones."""
    rng = np.random.default_rng(7)
    bits = rng.integers(0, 2**64, size=400_000, dtype=np.uint64).view(np.float64)
    p2 = np.array([2.0 ** k for k in range(-1074, 1024)])
    decimals = [float(f"{m}e{e}") for m in (1, 2, 5, 9, 12345, 999999999999999, 7205759403792794)
                for e in range(-330, 310, 7)]
    cases = np.concatenate([
        bits[np.isfinite(bits)], rng.random(100_000), np.exp(rng.uniform(-700, 700, 100_000)),
        p2, -p2, np.nextafter(p2, 0), np.nextafter(p2, np.inf),
        np.array([d for d in decimals if math.isfinite(d)]),
        np.arange(-1000, 1000.0), 2.0**53 + np.arange(-6, 12, 2),
        [0.0, -0.0, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, 1e-5, 1e-4,
         9.999999999999999e-05, 1e15, 1e16, 9999999999999998.0, 0.1, 0.3, 1 / 3]])
    got = _format(cases)
    bad = [(x, g) for x, g in zip(cases.tolist(), got) if g != repr(x)]
    assert not bad, bad[:5]
    specials = [math.nan, math.inf, -math.inf]
    assert _format(specials) == ["nan", "inf", "-inf"]
    assert _format(specials, json_form=True) == [json.dumps(v) for v in specials]


_LIST = """
[sampling]
method = "list"
[parameters]
controller.psi = [0.005, 0.02, 0.005, 0.01, 0.005, 0.003, 0.004]
plant.w_offset = [0.05, 0.05, 300.0, 0.0, 0.0, 0.1, 0.0]
"plant.x0[1]" = [0.3, 0.3, 0.3, -0.2, 50.0, 0.1, 0.2]
"controller.surface" = [1, 1, 1, 0, 1, 0, 1]
[metrics]
start_time = 0.02
divergence_bound = 0.35
"""
_RANDOM = """
[sampling]
method = "{method}"
n = 300
seed = 5
[parameters]
controller.kbar = {{ low = 0.01, high = 1.0, scale = "log" }}
controller.psi = {{ low = 0.001, high = 0.05, scale = "log" }}
plant.d1 = {{ low = 0.0, high = 0.6 }}
plant.w_seed = {{ low = 0, high = 9999, integer = true }}
[fixed]
"plant.x0[1]" = 0.25
"""


def _reference_rows(spec, payload, study, index, block):
    """The rows of ``index`` run one by one, with the block's timings."""
    runner = get_runner(spec, payload)
    got = {r["index"]: r for r in block.rows()}
    rows = []
    for i in index:
        row = run_one(runner, i, study.sample(i), study.fixed, study.metrics)
        for c in _TIMING:
            row[c] = got[i][c]
        rows.append(row)
    return rows


@pytest.mark.parametrize("body", [_LIST, _RANDOM.format(method="random"),
                                  _RANDOM.format(method="lhs")], ids=["list", "random", "lhs"])
def test_a_block_holds_the_bytes_of_the_run_by_run_rows(tmp_path, native_fmus, body):
    """Ok runs, runs that diverge in the FMUs (a disturbance that leaves the TP domain,
    a start outside it: the block goes on after them), runs beyond the divergence bound,
    integer and real parameters, fixed values: each runs.jsonl line is json.dumps of the
    run-by-run row, each CSV line the csv module's, the hash that of param_hash."""
    path = fmu_study_file(tmp_path / "s.toml", native_fmus("fig56"), body, stop_time=0.1)
    study = Study.from_toml(path)
    spec, payload = prepare_engine(study)
    index = [i for i in range(len(study)) if i % 7 != 3]  # gaps, as a resumed study has
    block = run_batch(spec, payload, study, index)
    assert isinstance(block, Block) and list(block.index) == index
    assert block.rows()[0]["elapsed"] > 0 and block.rows()[0]["sim_time"] > 0
    ref = _reference_rows(spec, payload, study, index, block)
    lines = block.jsonl.decode().splitlines(keepends=True)
    assert lines == [json.dumps(r, allow_nan=True) + "\n" for r in ref]
    assert [r["param_hash"] for r in ref] == [param_hash(study.sample(i)) for i in index]
    buf = io.StringIO()
    w = csv.writer(buf)
    cols = row_columns(study)
    for r in ref:
        w.writerow([repr(v) if isinstance(v, float) else v for v in (r[c] for c in cols)])
    assert block.csv.decode() == buf.getvalue()
    assert np.diff(np.concatenate([[0], block.json_ends])).tolist() == [
        len(x.encode()) for x in lines]
    statuses = [r["status"] for r in ref]
    assert block.status.tolist() == [{"ok": 0, "failed": 1, "diverged": 2}[s] for s in statuses]
    if body is _LIST:  # both kinds of divergence are in the block, and ok runs after them
        causes = [r["cause"] for r in ref]
        assert "diverged" in causes and "bound" in causes and statuses[-1] == "ok", causes


def test_a_value_the_master_refuses_sends_the_block_run_by_run(tmp_path, native_fmus):
    """psi = -1 is outside the range the FMU declares: the block's rows are still those of
    the run-by-run path, with the master's message."""
    body = _LIST.replace("0.02, 0.005, 0.01", "-1.0, 0.005, 0.01")
    path = fmu_study_file(tmp_path / "s.toml", native_fmus("fig56"), body, stop_time=0.1)
    study = Study.from_toml(path)
    spec, payload = prepare_engine(study)
    index = list(range(len(study)))
    block = run_batch(spec, payload, study, index)
    ref = _reference_rows(spec, payload, study, index, block)
    assert block.rows() == json.loads(json.dumps(ref))  # nan == nan through the text
    assert "is outside the range [0.0, inf] the variable declares" in ref[1]["message"]


def test_a_column_repeating_its_value_is_written_as_each_value_alone():
    """The formatter reuses a column's text while the next rows hold the same bits there:
    runs of equal values, a value one ulp apart, 0.0 after -0.0, NaN and infinities
    between equal values, a value back after others, integer columns: each line is json.dumps of its row and each
    CSV line the csv module's."""
    from tpsmc.sweep.blocks import BlockFormat, format_block, numeric_columns

    study = Study.from_dict({"study": {"name": "s", "scenario": "fig56", "stop_time": 0.1},
                             "sampling": {"method": "list"},
                             "parameters": {"controller.kbar": [0.5] * 9,
                                            "plant.w_seed": [3, 3, 4, 3, 3, 3, 5, 5, 3]}})
    names = numeric_columns(study)
    pattern = [0.25, 0.25, float(np.nextafter(0.25, 1)), -0.0, 0.0, math.nan, 0.0, math.inf,
               0.25]
    rng = np.random.default_rng(2)
    n = len(pattern)
    values = np.empty((n, 1 + len(names)))
    values[:, 0] = np.arange(n)
    for j, name in enumerate(names):
        if name == "controller.kbar":
            values[:, 1 + j] = 0.5
        elif name == "plant.w_seed":
            values[:, 1 + j] = [3, 3, 4, 3, 3, 3, 5, 5, 3]
        elif j % 2:
            values[:, 1 + j] = pattern
        else:
            values[:, 1 + j] = rng.choice([1e-7, 0.1, 2.5e16, -3.0], size=n)
    fmt = BlockFormat(study, ("float", "int"), "w:1")
    block = format_block(_driver(), fmt, np.arange(n), values, np.zeros(n, dtype=np.int8), {})
    cols = row_columns(study)
    buf = io.StringIO()
    w = csv.writer(buf)
    want = []
    for r in range(n):
        row = {"index": r, "param_hash": param_hash(study.sample(r)), "status": "ok",
               "cause": "", "message": ""}
        for j, name in enumerate(names):
            v = float(values[r, 1 + j])
            row[name] = int(v) if name == "plant.w_seed" else v
        row["worker"] = "w:1"
        got = list(json.loads(block.jsonl.splitlines()[r]))
        assert sorted(got) == sorted(row)
        row = {c: row[c] for c in got}  # in the line's key order (run_one's)
        want.append(json.dumps(row, allow_nan=True) + "\n")
        w.writerow([repr(v) if isinstance(v, float) else v for v in (row[c] for c in cols)])
    assert block.jsonl.decode().splitlines(keepends=True) == want
    assert block.csv.decode() == buf.getvalue()


def test_one_block_format_formats_blocks_on_several_threads_at_once():
    """A Dask worker may run tasks on several threads, each formatting its block with the
    worker's one BlockFormat (the formatter runs without the GIL): every block's lines are
    those it has when formatted alone."""
    import threading

    from tpsmc.sweep.blocks import BlockFormat, numeric_columns

    study = _sampling_study("lhs", {"controller.kbar": {"low": 0.01, "high": 1.0},
                                    "plant.w_seed": {"low": 0, "high": 9, "integer": True}})
    fmt = BlockFormat(study, ("float", "int"), "w:1")
    rng = np.random.default_rng(4)
    n = 4000
    inputs = []
    for k in range(2):
        values = rng.standard_normal((n, 1 + len(numeric_columns(study))))
        values[:, 0] = np.arange(n)
        values[:, 2] = rng.integers(0, 10, size=n)
        inputs.append(values)
    alone = [fmt.format(_driver(), np.arange(n), v) for v in inputs]
    bad = []

    def work(k):
        for _ in range(40):
            got = fmt.format(_driver(), np.arange(n), inputs[k])
            if got[0] != alone[k][0] or got[2] != alone[k][2]:
                bad.append(k)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not bad


def test_csv_fields_are_quoted_as_the_csv_module_quotes_them():
    for text in ["", "plain", "a,b", 'say "x"', "two\nlines", "cr\r", " lead"]:
        buf = io.StringIO()
        csv.writer(buf).writerow(["x", text])
        assert "x," + csv_field(text) + "\r\n" == buf.getvalue()


def _study_rows(tmp_path, fmus, body, name, **kw):
    path = fmu_study_file(tmp_path / f"{name}.toml", fmus, body, stop_time=0.05, name=name)
    res = run_study(path, tmp_path / name, progress=False, plots=False, log=lambda m: None,
                    **kw)
    return path, res


def _without_timing(rows):
    return [{k: v for k, v in r.items() if k not in (*_TIMING, "worker")} for r in rows]


def test_a_study_of_blocks_writes_every_run_once_and_the_csv_of_its_rows(tmp_path,
                                                                        native_fmus):
    """2 workers, blocks of 64: every index once in runs.jsonl, results.csv equal to the
    csv module's text of those rows in index order, the summary's arrays equal to the
    rows, and the rows equal to those of a study run in this process one run per task."""
    fmus = native_fmus("fig56")
    body = _RANDOM.format(method="random").replace("n = 300", "n = 1500")
    path, res = _study_rows(tmp_path, fmus, body, "pool", workers=2, batch_size=64)
    rows = read_jsonl(tmp_path / "pool" / "runs.jsonl")
    assert sorted(r["index"] for r in rows) == list(range(1500))
    assert len({r["worker"] for r in rows}) == 2
    study = Study.from_toml(path)
    cols = row_columns(study)
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(cols)
    for r in sorted(rows, key=lambda r: r["index"]):
        w.writerow([repr(v) if isinstance(v, float) else v for v in (r[c] for c in cols)])
    assert (tmp_path / "pool" / "results.csv").read_bytes().decode() == buf.getvalue()
    by_index = sorted(rows, key=lambda r: r["index"])
    assert res.array("ise_e").tolist() == [r["ise_e"] for r in by_index]
    assert res.array("status").tolist() == [r["status"] for r in by_index]
    _, one = _study_rows(tmp_path, fmus, body, "serial", workers=0, batch_size=1)
    assert _without_timing(one.rows) == _without_timing(by_index)
    assert not (tmp_path / "pool" / ".results.csv.part").exists()


def test_a_resumed_study_merges_old_rows_and_new_blocks_into_one_csv(tmp_path, native_fmus):
    """runs.jsonl cut to every third row (and a line cut short), one kept row a failed
    run with a message of quotes, a comma, a newline and non-ASCII text: the resumed study
    runs only the others, and its results.csv is the csv module's text of the rows of
    runs.jsonl in index order (and that of the study run at once)."""
    fmus = native_fmus("fig56")
    body = _RANDOM.format(method="lhs")
    path, full = _study_rows(tmp_path, fmus, body, "full", workers=1, batch_size=40)
    runs = tmp_path / "full" / "runs.jsonl"
    lines = runs.read_bytes().splitlines(keepends=True)
    kept = [line for line in lines if json.loads(line)["index"] % 3 == 0]
    odd = json.loads(kept[5])
    odd.update(status="failed", cause="fmu", message='say "x", then\nstop é中')
    kept[5] = (json.dumps(odd, allow_nan=True) + "\n").encode()
    runs.write_bytes(b"".join(kept) + lines[1][:30])
    again = run_study(path, tmp_path / "full", workers=2, resume=True, batch_size=25,
                      progress=False, plots=False, log=lambda m: None)
    assert again.n_new == 300 - len(kept)
    rows = read_jsonl(runs)
    assert sorted(r["index"] for r in rows) == list(range(300))
    with open(tmp_path / "full" / "results.csv", newline="") as f:
        table = list(csv.DictReader(f))
    ref = sorted(rows, key=lambda r: r["index"])
    buf = io.StringIO()
    w = csv.writer(buf)
    cols = row_columns(Study.from_toml(path))
    w.writerow(cols)
    for r in ref:
        w.writerow([repr(v) if isinstance(v, float) else v for v in (r[c] for c in cols)])
    assert (tmp_path / "full" / "results.csv").read_bytes() == buf.getvalue().encode()
    assert again.counts()["failed"] == 1
    assert [int(t["index"]) for t in table] == list(range(300))
    for t, r in zip(table, ref):
        assert t["param_hash"] == r["param_hash"] and t["worker"] == r["worker"]
        assert t["ise_e"] == repr(r["ise_e"]) and t["elapsed"] == repr(r["elapsed"])


def test_a_study_killed_at_a_random_row_resumes_to_the_same_rows(tmp_path, native_fmus):
    """tpsmc sweep (blocks of 50 runs) killed with SIGKILL once runs.jsonl holds a random
    number of rows, then resumed: every run exactly once, and the rows those of the study
    run without a kill."""
    fmus = native_fmus("fig56")
    body = _RANDOM.format(method="random").replace("n = 300", "n = 3000")
    path, ref = _study_rows(tmp_path, fmus, body, "ref", workers=2, batch_size=50)
    study = fmu_study_file(tmp_path / "k.toml", fmus, body, stop_time=0.05, name="ref")
    rows_at_kill = random.Random().randrange(50, 2500)
    out = tmp_path / "killed"
    written = kill_study_after_rows(study, out, workers=2, rows=rows_at_kill, batch_size=50)
    assert len(written) >= rows_at_kill
    again = run_study(study, out, workers=2, resume=True, progress=False, plots=False,
                      log=lambda m: None)
    assert again.n_new < 3000
    rows = read_jsonl(out / "runs.jsonl")
    assert sorted(r["index"] for r in rows) == list(range(3000)), rows_at_kill
    assert _without_timing(again.rows) == _without_timing(ref.rows)


_HEAVY = ("cvxpy", "scipy", "matplotlib", "sympy", "tpsmc.design", "distributed")
_MODULES = """
import sys
from tpsmc.cli import main
code = main(sys.argv[1:])
heavy = sorted(m for m in sys.modules if m.split(".")[0] in {heavy!r} or m.startswith("tpsmc.design"))
print("HEAVY", heavy)
sys.exit(code)
"""


def test_a_cached_study_imports_no_design_solver_or_plotting_module(tmp_path):
    """The second study of a scenario (design and FMUs in the cache) runs without cvxpy,
    scipy, matplotlib, sympy or the design layer: its cache key is computed from the bytes
    of the scenario, not from the parsed scenario; a one-run study writes no plot.  Nor
    does resuming it: the FMUs come from its folder, the start values from the cache."""
    import subprocess

    study = tmp_path / "one.toml"
    study.write_text("[study]\nname = \"one\"\nscenario = \"fig12\"\nstop_time = 0.05\n"
                     "[sampling]\nmethod = \"random\"\nn = 1\nseed = 1\n[parameters]\n"
                     "controller.kbar = { low = 0.01, high = 1.0 }\n")
    script = tmp_path / "modules.py"
    script.write_text(_MODULES.format(heavy=tuple(m for m in _HEAVY if "." not in m)))
    cache = tmp_path / "cache"
    cache.mkdir(mode=0o700)
    env = dict(os.environ, TPSMC_CACHE_DIR=str(cache))
    outs = []
    for k, extra in ((0, ()), (1, ()), (1, ("--resume",))):
        proc = subprocess.run([sys.executable, str(script), "sweep", str(study), "--out",
                               str(tmp_path / f"o{k}"), "--workers", "1", *extra],
                              capture_output=True, text=True, timeout=600, cwd=tmp_path,
                              env=env)
        assert proc.returncode == 0, proc.stderr[-2000:]
        outs.append(proc.stdout)
    assert "HEAVY [" in outs[0] and "'cvxpy'" in outs[0]  # the first study designs and builds
    assert "HEAVY []" in outs[1], outs[1]
    assert "HEAVY []" in outs[2], outs[2]
    assert not (tmp_path / "o1" / "plots").exists()
    rows = read_jsonl(tmp_path / "o1" / "runs.jsonl")
    assert [r["status"] for r in rows] == ["ok"]


#: Samplings of every method, with int, float, log and mixed parameters.
_SAMPLINGS = [
    ("grid", {"controller.kbar": [0.01, 0.1, 1], "controller.psi":
              {"start": 1e-3, "stop": 5e-2, "num": 4, "scale": "log"}, "plant.w_seed": [3, 9]}),
    ("list", {"controller.kbar": [0.5, 1, 2.5], "plant.w_seed": [1, 2, 3]}),
    ("random", {"controller.kbar": {"low": 0.01, "high": 1.0, "scale": "log"},
                "plant.w_seed": {"low": -5, "high": 2**60, "integer": True},
                "plant.d1": {"values": [0.1, 2, 0.3]}}),
    ("lhs", {"controller.kbar": {"low": 0.01, "high": 1.0},
             "plant.w_seed": {"low": 0, "high": 9, "integer": True}}),
]


def _sampling_study(method, parameters) -> Study:
    sampling = {"method": method} | ({"n": 40, "seed": 3} if method in ("random", "lhs")
                                     else {})
    return Study.from_dict({"study": {"name": "s", "scenario": "fig56", "stop_time": 0.1},
                            "sampling": sampling, "parameters": parameters})


@pytest.mark.parametrize("method, parameters", _SAMPLINGS)
def test_the_hashes_resume_checks_rows_by_are_param_hash_of_the_samples(method, parameters):
    """The parameter hashes resume compares with each row's (computed by the compiled
    formatter where it writes the values as Python does, else in Python; ints beyond 2^53
    and mixed columns take Python) are param_hash of the samples, by run index and in
    chunks that end before the last run."""
    from tpsmc.sweep.results import _SampleHashes

    study = _sampling_study(method, parameters)
    want = [param_hash(study.sample(i)) for i in range(len(study))]
    compiled = _SampleHashes(study, chunk=7)
    python = _SampleHashes(study, chunk=7)
    python._compiled = False
    order = sorted(range(len(study)), key=lambda i: (i * 11) % len(study))
    assert [compiled.hash_of(i) for i in order] == [want[i] for i in order]
    assert [python.hash_of(i) for i in order] == [want[i] for i in order]
    assert compiled._compiled  # the driver took the exact columns


@pytest.mark.parametrize("method, parameters", _SAMPLINGS)
def test_sample_columns_are_the_samples_with_their_types(method, parameters):
    """The columns of a block's samples: the values of samples_range, ints as ints (int64
    or, beyond 2^53 or mixed with floats, Python objects), in any order of indices."""
    study = _sampling_study(method, parameters)
    index = [i for i in range(len(study)) if i % 5 != 1]
    columns = study.sample_columns(index)
    for k, i in enumerate(index):
        got = {p: c[k] for p, c in zip(study.parameter_names, columns)}
        want = study.sample(i)
        assert {p: type(v) for p, v in want.items()} == {
            p: type(v.item() if hasattr(v, "item") else v) for p, v in got.items()}
        assert {p: (v.item() if hasattr(v, "item") else v) for p, v in got.items()} == want
