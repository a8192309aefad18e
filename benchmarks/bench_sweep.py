"""Benchmark of parameter studies: the cost of a run beside its stepping, scaling, start-up,
a million runs.

Everything is measured in this invocation, on the FMUs of scenario fig56 (native, so
the study runs take the compiled driver in blocks, :mod:`tpsmc.sweep.fast`), in a fresh
private cache folder (``TPSMC_CACHE_DIR``):

1. the bound: the C test host (``tests/native_host/host.c``: dlopen, FMI calls, the
   Gauss-Seidel loop, no Python) driving the same closed loop: seconds per step;
2. N runs of 10 s (10,000 steps; default N = 300) on 1 and 2 local workers, the two
   alternated ``--repeat`` times (default 2) and the fastest study of each reported beside
   all (the host's speed drifts within seconds): runs per
   second, 2 workers / 1 worker (target >= 1.9x), the per-run cost against the host's
   (steps x its per-step cost); for comparison a few runs through the Python master;
3. M runs of 0.1 s (100 steps; default M = 100,000) on 1 and 2 workers, alternated as in
   2: the per-run
   overhead ``(wall - stepping) / stepping`` on one worker, stepping being the runs'
   own ``sim_time`` (start values, initialization, the steps; target < 10 %), and
   2 workers / 1 worker (target >= 1.9x);
4. ``tpsmc sweep`` as a user runs it (a subprocess, bytecode cached as Python does by
   default): the first study of the scenario
   (design step and FMU build fill the cache), then a cached one-run study: from the
   process start to its first row (the one run of 0.1 s, so about the start of the
   first block; target 0.3 s) and to its exit (target < 1 s);
5. the million: 1,000,000 runs of 0.1 s (random kbar, psi and disturbance seed) on 2
   workers in a subprocess: wall time (target < 25 s) beside the stepping alone (the
   runs' sim_time / 2), the study process's peak RSS (target < 500 MiB), every run
   exactly once in runs.jsonl and results.csv (checked); then the same study killed
   with SIGKILL at a random moment and resumed: the same rows (checked, all columns
   but the timings and the worker);
6. the same blocks on a Dask cluster of separate processes on this machine (``dask
   scheduler`` and ``dask worker --nworkers 2``, TCP on 127.0.0.1): runs per second
   beside the local pool's, and the rows equal to the local pool's (checked).

Run: ``python benchmarks/bench_sweep.py [--runs 300] [--short-runs 100000]
[--million 1000000] [--dask-runs 100000] [--repeat 2] [--skip ...]``.  On a shared machine the
figures vary from run to run; the load average is printed beside each.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

__all__ = ["main", "load_average", "study_text"]

HERE = Path(__file__).resolve().parent
_PARAMETERS = {
    "kbar": 'controller.kbar = { low = 0.01, high = 1.0, scale = "log" }',
    "psi": 'controller.psi = { low = 0.001, high = 0.05, scale = "log" }',
    "d1": "plant.d1 = { low = 0.0, high = 0.6 }",
    "seed": "plant.w_seed = { low = 0, high = 9999, integer = true }",
}


def load_average() -> str:
    """The machine's load averages, printed beside the figures."""
    if not hasattr(os, "getloadavg"):
        return "n/a"
    return ", ".join(f"{v:.2f}" for v in os.getloadavg())


def study_text(fmus, n: int, stop_time: float, *, name: str = "bench", method: str = "lhs",
               metrics_start: float | None = 0.05, runner: str = "auto",
               parameters=("kbar", "psi", "d1", "seed")) -> str:
    """The benchmark study over the fig56 FMUs ``fmus = (controller, plant)`` (None: built
    from the scenario): ``n`` runs of ``parameters`` (of kbar, psi, d1 and the disturbance
    seed), ``method`` sampling."""
    metrics = "" if metrics_start is None else f"\n[metrics]\nstart_time = {metrics_start!r}"
    fmu_table = "" if fmus is None else textwrap.dedent(f"""
    [fmus]
    controller = "{fmus[0]}"
    plant = "{fmus[1]}"
    """)
    return textwrap.dedent(f"""
    [study]
    name = "{name}"
    engine = "fmu"
    scenario = "fig56"
    stop_time = {stop_time!r}
    step = 1e-3
    runner = "{runner}"
    """) + fmu_table + textwrap.dedent(f"""
    [sampling]
    method = "{method}"
    n = {n}
    seed = 1
    [parameters]
    """) + "\n".join(_PARAMETERS[p] for p in parameters) + "\n" + metrics + "\n"


def _study(tmp: Path, text: str, name: str, workers: int):
    from tpsmc.sweep import run_study

    path = tmp / f"{name}.toml"
    path.write_text(text)
    res = run_study(path, tmp / name, workers=workers, progress=False, plots=False,
                    log=lambda m: None)
    counts = res.counts()
    if counts["ok"] != len(res.rows):
        raise RuntimeError(f"study {name}: {counts}")
    return res, res.timings["execute"], float(res.array("sim_time").sum())


def _cli(tmp: Path, text: str, name: str, *extra, workers: int = 2):
    """``tpsmc sweep`` of ``text`` in a subprocess: seconds from its start to its first row
    in runs.jsonl (polled every millisecond) and to its exit."""
    path = tmp / f"{name}.toml"
    path.write_text(text)
    out = tmp / name
    runs = out / "runs.jsonl"
    t0 = time.perf_counter()
    # as on a user's machine, the modules' bytecode is cached (written by the first run)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    proc = subprocess.Popen([sys.executable, "-m", "tpsmc", "sweep", str(path), "--out",
                             str(out), "--no-progress", "--workers", str(workers), *extra],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    first = None
    while proc.poll() is None:
        if first is None and runs.exists() and runs.stat().st_size > 0:
            first = time.perf_counter() - t0
        time.sleep(0.001)
    total = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr.read().decode()[-2000:])
    return (first if first is not None else total), total


# the study process of the million: run_study, then its figures as one JSON line
_MILLION = """
import json, resource, sys
from tpsmc.sweep import run_study
res = run_study(sys.argv[1], sys.argv[2], workers=2, progress=False, plots=False,
                log=lambda m: None, resume="--resume" in sys.argv)
print(json.dumps({"timings": res.timings, "wall": res.wall_time, "n_new": res.n_new,
                  "counts": res.counts(), "stepping": float(res.array("sim_time").sum()),
                  "maxrss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def _million_process(script: Path, study: Path, out: Path, *extra):
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, str(script), str(study), str(out), *extra],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-3000:])
    figures = json.loads(proc.stdout.splitlines()[-1])
    figures["process"] = time.perf_counter() - t0
    return figures


def _check_every_run_once(out: Path, n: int) -> None:
    with open(out / "runs.jsonl", "rb") as f:
        index = sorted(json.loads(line)["index"] for line in f)
    if index != list(range(n)):
        raise RuntimeError(f"{out}/runs.jsonl does not hold every run exactly once")
    with open(out / "results.csv", newline="") as f:
        reader = csv.reader(f)
        next(reader)
        if [int(r[0]) for r in reader] != list(range(n)):
            raise RuntimeError(f"{out}/results.csv does not hold every run once, in order")


def _rows_without_timing(out: Path):
    """results.csv without the columns elapsed, sim_time and worker."""
    with open(out / "results.csv", newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        drop = {header.index(c) for c in ("elapsed", "sim_time", "worker")}
        for row in reader:
            yield [v for k, v in enumerate(row) if k not in drop]


def _kill_at_random(study: Path, out: Path, n: int) -> float:
    """Start ``tpsmc sweep`` of ``study`` and SIGKILL its process group at a random moment
    (after a random number of rows, up to 3/4 of ``n``): the fraction of runs recorded."""
    target = random.Random().randrange(1, 3 * n // 4)
    runs = out / "runs.jsonl"
    proc = subprocess.Popen([sys.executable, "-m", "tpsmc", "sweep", str(study), "--out",
                             str(out), "--no-progress", "--no-plots", "--workers", "2"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        while proc.poll() is None:
            if runs.exists() and runs.stat().st_size >= target * 450:  # about 450 B a row
                break
            time.sleep(0.005)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    with open(runs, "rb") as f:
        return sum(1 for _ in f) / n


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=300, help="runs of 10 s (default 300)")
    ap.add_argument("--short-runs", type=int, default=100_000,
                    help="runs of 0.1 s (default 100000)")
    ap.add_argument("--master-runs", type=int, default=10,
                    help="runs of 10 s through the Python master (default 10)")
    ap.add_argument("--million", type=int, default=1_000_000,
                    help="runs of 0.1 s of section 5 (default 1000000)")
    ap.add_argument("--dask-runs", type=int, default=100_000,
                    help="runs of 0.1 s on the Dask cluster (default 100000)")
    ap.add_argument("--repeat", type=int, default=2,
                    help="studies of sections 2 and 3 per worker count, alternated; the "
                         "fastest of each is reported (default 2)")
    ap.add_argument("--skip", nargs="*", default=(), choices=("long", "short", "start",
                                                              "million", "dask"),
                    help="sections not to run")
    args = ap.parse_args(argv)

    sys.path.insert(0, str(HERE))
    sys.path.insert(0, str(HERE.parent / "tests"))
    from bench_native import _host_loop

    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
        tmp = Path(tmp)
        cache = tmp / "cache"
        cache.mkdir(mode=0o700)
        os.environ["TPSMC_CACHE_DIR"] = str(cache)
        print(f"machine: {os.cpu_count()} cores, load average {load_average()} (shared)")

        # the first study of the scenario fills the cache (design step, build)
        _, t_cold = _cli(tmp, study_text(None, 20, 0.1, name="cold"), "cold", "--no-plots")
        from tpsmc.export import CONTROLLER_FILE, PLANT_FILE
        from tpsmc.scenario import load_scenario

        built = tmp / "cold" / "fmus"  # the study's copy of the cached FMUs (native)
        fmus = (built / CONTROLLER_FILE, built / PLANT_FILE)

        class _Build:
            controller_fmu, plant_fmu = fmus

        sc = load_scenario("fig56")
        hosts = [_host_loop(_Build, tmp, sc, 60_000)]

        def scaling(n, stop_time, name):
            """1 and 2 workers, alternated ``args.repeat`` times: of each, the fastest study
            (the least disturbed, as the C host's figure) and every rate."""
            out, rates = {}, {1: [], 2: []}
            for k in range(args.repeat):
                for workers in (1, 2):
                    load = load_average()
                    tag = f"{name}{workers}_{k}"
                    res, wall, stepping = _study(tmp, study_text(fmus, n, stop_time, name=tag),
                                                 tag, workers)
                    rates[workers].append((len(res.rows) / wall, (wall - stepping) / stepping))
                    if workers not in out or rates[workers][-1][0] > out[workers][0]:
                        out[workers] = (rates[workers][-1][0], wall, stepping, load)
                    hosts.append(_host_loop(_Build, tmp, sc, 60_000))
            for workers in (1, 2):
                out[workers] += (rates[workers],)
            return out

        long = scaling(args.runs, 10.0, "long") if "long" not in args.skip else None
        short = scaling(args.short_runs, 0.1, "short") if "short" not in args.skip else None
        t_host = min(hosts)  # before, between and after the studies: the least disturbed
        print(f"\n1. C host (FMI calls through dlopen, no Python), fig56 closed loop: "
              f"{t_host * 1e6:.3f} us/step (min of {', '.join(f'{h * 1e6:.3f}' for h in hosts)})")
        if long:
            steps = 10_000
            bound = steps * t_host
            per_run = 1.0 / long[1][0]
            _, mwall, _ = _study(tmp, study_text(fmus, args.master_runs, 10.0, name="master",
                                                 runner="master"), "master", 1)
            master_per_run = mwall / args.master_runs
            print(f"\n2. {args.runs} runs of 10 s ({steps} steps), compiled driver:")
            for w in (1, 2):
                print(f"   {w} worker{'s' if w > 1 else ' '}: {long[w][0]:8.2f} runs/s "
                      f"(load average before: {long[w][3]}; of "
                      f"{', '.join(f'{r:.2f}' for r, _ in long[w][4])})")
            print(f"   2 workers / 1 worker = {long[2][0] / long[1][0]:.2f}x (target >= 1.9x)")
            print(f"   per-run cost on 1 worker / (steps x C host per step) = "
                  f"{per_run / bound:.2f}x (the bound {bound * 1e3:.2f} ms)")
            print(f"   Python master, 1 worker: {master_per_run * 1e3:7.1f} ms per run = "
                  f"{master_per_run / bound:.1f}x the bound ({args.master_runs} runs)")
        if short:
            rate, wall, stepping, load, _ = short[1]
            each = ", ".join(f"{r:.0f}" for r, _ in short[1][4])
            n = args.short_runs
            print(f"\n3. {n} runs of 0.1 s (100 steps), blocks in the compiled driver:")
            print(f"   1 worker : {rate:8.0f} runs/s (of {each}); per run "
                  f"{wall / n * 1e6:.1f} us, of it stepping (start values, initialization, "
                  f"100 steps) {stepping / n * 1e6:.1f} us (load average before: {load})")
            print(f"   per-run overhead (wall - stepping) / stepping = "
                  f"{100 * (wall - stepping) / stepping:.1f} % (target < 10 %; of each study: "
                  f"{', '.join(f'{100 * o:.1f} %' for _, o in short[1][4])}); per-run cost / "
                  f"(100 x C host per step) = {wall / n / (100 * t_host):.2f}x")
            print(f"   2 workers: {short[2][0]:8.0f} runs/s (of "
                  f"{', '.join(f'{r:.0f}' for r, _ in short[2][4])}); 2 workers / 1 worker = "
                  f"{short[2][0] / rate:.2f}x (target >= 1.9x; load average before: "
                  f"{short[2][3]})")

        if "start" not in args.skip:
            one = study_text(None, 1, 0.1, name="one", method="random")
            _cli(tmp, one, "one0", workers=1)  # the same code as the measured ones
            times = [_cli(tmp, one, f"one{k}", workers=1) for k in range(1, 6)]
            first, total = min(t[0] for t in times), min(t[1] for t in times)
            print(f"\n4. 'tpsmc sweep' (a subprocess; load average {load_average()}):")
            print(f"   first study of the scenario (design step + FMU build, filling the "
                  f"cache): {t_cold:.2f} s")
            print(f"   a cached one-run study (best of 5): first row {first:.2f} s after the "
                  f"process start (target 0.3 s), done in {total:.2f} s (target < 1 s)")

        if "million" not in args.skip:
            n = args.million
            script = tmp / "million.py"
            script.write_text(_MILLION)
            study = tmp / "million.toml"
            study.write_text(study_text(None, n, 0.1, name="million", method="random",
                                        parameters=("kbar", "psi", "seed")))
            load = load_average()
            fig = _million_process(script, study, tmp / "million")
            _check_every_run_once(tmp / "million", n)
            killed_at = _kill_at_random(study, tmp / "killed", n)
            again = _million_process(script, study, tmp / "killed", "--resume")
            _check_every_run_once(tmp / "killed", n)
            same = all(a == b for a, b in zip(_rows_without_timing(tmp / "million"),
                                              _rows_without_timing(tmp / "killed")))
            if not same:
                raise RuntimeError("the killed and resumed study has other rows")
            t = fig["timings"]
            print(f"\n5. {n} runs of 0.1 s (fig56, random kbar, psi, disturbance seed), 2 "
                  f"workers (load average before: {load}):")
            print(f"   wall {fig['process']:.1f} s from the process start to its exit "
                  f"(target < 25 s): prepare {t['prepare']:.2f} s, runs {t['execute']:.1f} s, "
                  f"results files and summary {t['finalize']:.1f} s")
            print(f"   the stepping alone: {fig['stepping'] / 2:.1f} s on each of 2 workers "
                  f"({fig['stepping'] / n * 1e6:.1f} us per run); runs {fig['counts']}")
            print(f"   study process peak RSS {fig['maxrss_mib']:.0f} MiB (target < 500 MiB); "
                  f"every run exactly once in runs.jsonl and results.csv: checked")
            print(f"   killed (SIGKILL) with {100 * killed_at:.0f} % of the runs recorded, "
                  f"resumed: {again['n_new']} runs rerun in {again['process']:.1f} s, the "
                  f"rows equal to the uninterrupted study's: checked")

        if "dask" not in args.skip:
            from study_process import dask_cluster

            from tpsmc.sweep import run_study

            n = args.dask_runs
            path = tmp / "dask.toml"
            path.write_text(study_text(fmus, n, 0.1, name="dask", method="random"))
            load = load_average()
            local = run_study(path, tmp / "dask_local", workers=2, progress=False,
                              plots=False, log=lambda m: None)
            with dask_cluster(tmp / "cluster", workers=2) as address:
                res = run_study(path, tmp / "dask", scheduler=address, progress=False,
                                plots=False, log=lambda m: None)
            _check_every_run_once(tmp / "dask", n)
            if not all(a == b for a, b in zip(_rows_without_timing(tmp / "dask"),
                                              _rows_without_timing(tmp / "dask_local"))):
                raise RuntimeError("the Dask cluster's rows differ from the local pool's")
            print(f"\n6. {n} runs of 0.1 s on a Dask cluster of processes on this machine "
                  f"(dask scheduler + dask worker --nworkers 2, TCP on 127.0.0.1; load "
                  f"average before: {load}):")
            print(f"   {n / res.timings['execute']:.0f} runs/s against "
                  f"{n / local.timings['execute']:.0f} runs/s on the local pool of 2 "
                  f"workers; the rows equal to the local pool's: checked")
    print(f"\nload average after: {load_average()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
