"""Benchmark of parameter studies: runs per second on 1 and 2 Dask workers,
and the per-run overhead of the study machinery.

The study: the FMU closed loop of scenario fig56 (engine "fmu", the default),
a Latin hypercube of N runs (default 200) over kbar, psi, d1 and the
disturbance seed, each run a short horizon (default 0.1 s = 100 steps).

Figures (all measured in this invocation):

* ``in-process run``: a tight loop over the runner of one process
  (``FMURunner.run``: reset, start values, initialization, stepping), no
  Dask, no metrics, no writing: the cost of a run itself;
* ``stepping``: the part of that spent in initialization and ``doStep``
  (the master's own timing, without the reset);
* for 1 and 2 workers (a LocalCluster started before the clock starts; its
  start-up and the study's one-time preparation -- scenario design step,
  reading and hashing the FMUs -- are printed separately): wall time of
  ``run_study`` from the first submission to the last row written, runs per
  second, and the overhead share
  ``(workers * wall - sum of stepping times) / sum of stepping times``: every
  cost beyond the simulation proper (FMU transfer, runner set-up on the
  worker, reset, start values, metrics, task scheduling, result transfer,
  writing rows, load imbalance at the end);
* targets: 2 workers >= 1.8x the runs per second of 1 worker; overhead
  <= 10 % of a run.

Run: ``python benchmarks/bench_sweep.py [--runs 200] [--stop-time 0.1]``.
On a shared machine the figures vary from run to run; the load average is
printed with them.
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import tempfile
import textwrap
import time
from pathlib import Path

__all__ = ["main"]


def load_average() -> str:
    """The machine's load averages, printed beside the figures."""
    if not hasattr(os, "getloadavg"):
        return "n/a"
    return ", ".join(f"{v:.2f}" for v in os.getloadavg())


def study_text(fmus, n: int, stop_time: float, *, name: str = "bench", method: str = "lhs",
               metrics_start: float | None = 0.05) -> str:
    """The benchmark study over the fig56 FMUs ``fmus = (controller, plant)``:
    ``n`` runs of kbar, psi, d1 and the disturbance seed, ``method`` sampling."""
    ctrl, plant = fmus
    metrics = "" if metrics_start is None else f"\n[metrics]\nstart_time = {metrics_start!r}"
    return textwrap.dedent(f"""
    [study]
    name = "{name}"
    engine = "fmu"
    scenario = "fig56"
    stop_time = {stop_time!r}
    step = 1e-3
    [fmus]
    controller = "{ctrl}"
    plant = "{plant}"
    [sampling]
    method = "{method}"
    n = {n}
    seed = 1
    [parameters]
    controller.kbar = {{ low = 0.01, high = 1.0, scale = "log" }}
    controller.psi = {{ low = 0.001, high = 0.05, scale = "log" }}
    plant.d1 = {{ low = 0.0, high = 0.6 }}
    plant.w_seed = {{ low = 0, high = 9999, integer = true }}
    """) + metrics + "\n"


def _in_process(study, n_runs: int):
    from tpsmc.sweep.execute import prepare_engine
    from tpsmc.sweep.runners import get_runner

    spec, payload = prepare_engine(study)
    t0 = time.perf_counter()
    runner = get_runner(spec, payload)
    setup = time.perf_counter() - t0
    samples = study.samples()[:n_runs]
    runner.run(study.run_parameters(samples[0]))  # warm-up
    total, stepping = [], []
    for s in samples:
        t = time.perf_counter()
        out = runner.run(study.run_parameters(s))
        total.append(time.perf_counter() - t)
        stepping.append(out.sim_time)
        assert out.status == "ok", out.message
    return setup, statistics.mean(total), statistics.mean(stepping)


def _on_cluster(study, workers: int, out_dir: Path):
    from distributed import Client, LocalCluster

    from tpsmc.sweep import run_study

    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR)
    client = Client(cluster)
    client.wait_for_workers(workers)
    startup = time.perf_counter() - t0
    try:
        res = run_study(study, out_dir, client=client, progress=False, plots=False,
                        log=lambda m: None)
        wall = res.timings["execute"]
    finally:
        client.close()
        cluster.close()
    counts = res.counts()
    assert counts["ok"] == len(res.rows), counts
    stepping = sum(r["sim_time"] for r in res.rows)
    on_worker = sum(r["elapsed"] for r in res.rows)
    return startup, res.timings["prepare"], wall, stepping, on_worker, len(res.rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=200, help="runs of the study (default 200)")
    ap.add_argument("--stop-time", type=float, default=0.1,
                    help="horizon of each run in s (default 0.1 = 100 steps)")
    ap.add_argument("--baseline-runs", type=int, default=40,
                    help="runs of the in-process baseline (default 40)")
    args = ap.parse_args(argv)

    from tpsmc.build.pythonfmu import build_pythonfmu as build_fmus
    from tpsmc.sweep import Study

    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
        tmp = Path(tmp)
        built = build_fmus("fig56", tmp / "fmus")
        path = tmp / "bench.toml"
        path.write_text(study_text((built.controller_fmu, built.plant_fmu), args.runs,
                                    args.stop_time))
        study = Study.from_toml(path)
        print(f"study: {len(study)} runs of {args.stop_time:g} s "
              f"({round(args.stop_time / study.step)} steps), FMU closed loop of fig56; "
              f"machine: {os.cpu_count()} cores, load average "
              f"{load_average()} (shared machine)")
        setup, run_s, step_s = _in_process(study, min(args.baseline_runs, len(study)))
        print(f"in-process (no Dask): runner set-up {setup * 1e3:.0f} ms once; a run "
              f"{run_s * 1e3:.1f} ms, of which stepping {step_s * 1e3:.1f} ms "
              f"(reset + start values {100 * (run_s - step_s) / step_s:.1f} % of stepping); "
              f"{1 / run_s:.1f} runs/s")
        rates = {}
        for workers in (1, 2):
            startup, prep, wall, stepping, on_worker, n = _on_cluster(study, workers,
                                                                     tmp / f"out{workers}")
            rates[workers] = n / wall
            overhead = (workers * wall - stepping) / stepping
            print(f"{workers} worker(s): cluster start-up {startup:.1f} s and study preparation "
                  f"{prep:.1f} s (design step, FMU hashes; once per study; not counted); "
                  f"{n} runs in {wall:.2f} s = {rates[workers]:.1f} runs/s; overhead "
                  f"{100 * overhead:.1f} % of the stepping time (on the workers "
                  f"{100 * (on_worker - stepping) / stepping:.1f} %: reset, start values, "
                  f"metrics; the rest: transfer, scheduling, writing, idle at the end)")
        speedup = rates[2] / rates[1]
        print(f"speed-up 2 workers / 1 worker: {speedup:.2f}x (target >= 1.8x)")
        print(f"load average after: {load_average()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
