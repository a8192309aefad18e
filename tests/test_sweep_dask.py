"""A study on a real Dask cluster: ``dask scheduler`` and ``dask worker`` processes on this
machine (TCP on 127.0.0.1), the same blocks as the local pool, the same rows."""

from __future__ import annotations

import pytest

from study_process import dask_cluster, fmu_study_file, read_jsonl
from tpsmc.export.native import native_unavailable_reason
from tpsmc.sweep import run_study

pytest.importorskip("distributed")
pytestmark = pytest.mark.skipif(native_unavailable_reason() is not None,
                                reason="the compiled driver needs a C compiler")

_BODY = """
[sampling]
method = "random"
n = 1200
seed = 11
[parameters]
controller.kbar = { low = 0.01, high = 1.0, scale = "log" }
controller.psi = { low = 0.001, high = 0.05, scale = "log" }
plant.w_seed = { low = 0, high = 9999, integer = true }
"plant.x0[1]" = { low = 0.1, high = 0.5 }
[metrics]
divergence_bound = 0.45
"""
_TIMING = ("elapsed", "sim_time", "worker")


def test_blocks_on_dask_worker_processes_give_the_rows_of_the_local_pool(tmp_path,
                                                                         native_fmus):
    path = fmu_study_file(tmp_path / "s.toml", native_fmus("fig56"), _BODY, stop_time=0.05)
    local = run_study(path, tmp_path / "local", workers=2, batch_size=100, progress=False,
                      plots=False, log=lambda m: None)
    with dask_cluster(tmp_path / "cluster", workers=2) as address:
        assert address.startswith("tcp://127.0.0.1:")
        res = run_study(path, tmp_path / "dask", scheduler=address, batch_size=100,
                        progress=False, plots=False, log=lambda m: None)
    assert res.n_workers == 2
    rows = read_jsonl(tmp_path / "dask" / "runs.jsonl")
    assert sorted(r["index"] for r in rows) == list(range(1200))  # every run exactly once
    workers = {r["worker"] for r in rows}
    assert len(workers) == 2 and workers.isdisjoint({r["worker"] for r in local.rows})
    strip = lambda rs: [{k: v for k, v in r.items() if k not in _TIMING} for r in rs]  # noqa: E731
    assert strip(res.rows) == strip(local.rows)
    assert {r["status"] for r in local.rows} == {"ok", "diverged"}  # both kinds in blocks
    text = lambda p: [line.split(",")[:15] for line in p.read_text().splitlines()]  # noqa: E731
    assert text(tmp_path / "dask" / "results.csv") == text(tmp_path / "local" / "results.csv")
