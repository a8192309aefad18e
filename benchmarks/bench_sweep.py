"""Benchmark of parameter studies: throughput against the compiled bound, scaling, fixed costs.

Everything is measured in this invocation, on the FMUs of scenario fig56 (native, so
the study runs take the compiled driver, :mod:`tpsmc.sweep.fast`), in a fresh private
cache folder (``TPSMC_CACHE_DIR``):

1. the bound: the C test host (``tests/native_host/host.c``: dlopen, FMI calls, the
   Gauss-Seidel loop, no Python) driving the same closed loop: seconds per step;
2. a study of N runs of 10 s (10,000 steps; default N = 300) on 1 and 2 local
   workers: runs per second; the per-run cost on one worker divided by
   (steps x the host's per-step cost) (target: within 2x); 2 workers / 1 worker
   (target >= 1.8x); for comparison the same runs through the Python master
   (``runner = "master"``, a few runs);
3. 0.1 s runs (100 steps): the per-run overhead of the study machinery on one
   worker, ``(wall - sum of stepping times) / sum of stepping times`` (target <= 10 %),
   and the per-run cost against the host bound;
4. the time to the first run of ``tpsmc sweep`` (a subprocess, from its start to the
   first row in runs.jsonl, polled every 2 ms): the first study of a scenario (design
   step and FMU build, which fill the cache) and a second study of it (target < 1.5 s).

Run: ``python benchmarks/bench_sweep.py [--runs 300] [--short-runs 2000]``.  On a
shared machine the figures vary from run to run; the load average is printed with them.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

__all__ = ["main", "load_average", "study_text"]

HERE = Path(__file__).resolve().parent


def load_average() -> str:
    """The machine's load averages, printed beside the figures."""
    if not hasattr(os, "getloadavg"):
        return "n/a"
    return ", ".join(f"{v:.2f}" for v in os.getloadavg())


def study_text(fmus, n: int, stop_time: float, *, name: str = "bench", method: str = "lhs",
               metrics_start: float | None = 0.05, runner: str = "auto") -> str:
    """The benchmark study over the fig56 FMUs ``fmus = (controller, plant)`` (None: built
    from the scenario): ``n`` runs of kbar, psi, d1 and the disturbance seed, ``method``
    sampling."""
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
    controller.kbar = {{ low = 0.01, high = 1.0, scale = "log" }}
    controller.psi = {{ low = 0.001, high = 0.05, scale = "log" }}
    plant.d1 = {{ low = 0.0, high = 0.6 }}
    plant.w_seed = {{ low = 0, high = 9999, integer = true }}
    """) + metrics + "\n"


def _study(tmp: Path, text: str, name: str, workers: int):
    from tpsmc.sweep import run_study

    path = tmp / f"{name}.toml"
    path.write_text(text)
    res = run_study(path, tmp / name, workers=workers, progress=False, plots=False,
                    log=lambda m: None)
    counts = res.counts()
    if counts["ok"] != len(res.rows):
        raise RuntimeError(f"study {name}: {counts}")
    stepping = sum(r["sim_time"] for r in res.rows)
    return res, res.timings["execute"], stepping


def _first_run(tmp: Path, text: str, name: str) -> float:
    """Seconds from starting ``tpsmc sweep`` to its first row in runs.jsonl."""
    path = tmp / f"{name}.toml"
    path.write_text(text)
    out = tmp / name
    runs = out / "runs.jsonl"
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "tpsmc", "sweep", str(path), "--out",
                             str(out), "--no-plots", "--no-progress", "--workers", "2"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    first = None
    while proc.poll() is None:
        if first is None and runs.exists() and runs.stat().st_size > 0:
            first = time.perf_counter() - t0
        time.sleep(0.002)
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr.read().decode()[-2000:])
    return first if first is not None else time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=300, help="runs of 10 s (default 300)")
    ap.add_argument("--short-runs", type=int, default=2000, help="runs of 0.1 s (default 2000)")
    ap.add_argument("--master-runs", type=int, default=10,
                    help="runs of 10 s through the Python master (default 10)")
    args = ap.parse_args(argv)

    sys.path.insert(0, str(HERE))
    from bench_native import _host_loop

    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
        tmp = Path(tmp)
        cache = tmp / "cache"
        cache.mkdir(mode=0o700)
        os.environ["TPSMC_CACHE_DIR"] = str(cache)
        print(f"machine: {os.cpu_count()} cores, load average {load_average()} (shared)")

        # 4a first: the first study of the scenario fills the cache (design step, build)
        t_cold = _first_run(tmp, study_text(None, 20, 1.0, name="cold"), "cold")
        t_warm = _first_run(tmp, study_text(None, 20, 1.0, name="warm"), "warm")

        from tpsmc.export import CONTROLLER_FILE, PLANT_FILE
        from tpsmc.scenario import load_scenario

        built = tmp / "warm" / "fmus"  # the study's copy of the cached FMUs (native)
        fmus = (built / CONTROLLER_FILE, built / PLANT_FILE)

        class _Build:
            controller_fmu, plant_fmu = fmus

        sc = load_scenario("fig56")
        hosts = [_host_loop(_Build, tmp, sc, 60_000)]

        steps = 10_000
        rates, loads = {}, {}
        for workers in (1, 2):
            loads[workers] = load_average()
            res, wall, stepping = _study(tmp, study_text(fmus, args.runs, 10.0,
                                                         name=f"long{workers}"),
                                         f"long{workers}", workers)
            rates[workers] = len(res.rows) / wall
            hosts.append(_host_loop(_Build, tmp, sc, 60_000))
        # the host measured before, between and after the studies: its least disturbed figure
        t_host = min(hosts)
        print(f"\n1. C host (FMI calls through dlopen, no Python), fig56 closed loop: "
              f"{t_host * 1e6:.3f} us/step (min of {', '.join(f'{h * 1e6:.3f}' for h in hosts)})")
        per_run = 1.0 / rates[1]
        bound = steps * t_host
        _, mwall, _ = _study(tmp, study_text(fmus, args.master_runs, 10.0, name="master",
                                             runner="master"), "master", 1)
        master_per_run = mwall / args.master_runs
        print(f"\n2. {args.runs} runs of 10 s ({steps} steps), compiled driver:")
        print(f"   1 worker : {rates[1]:8.2f} runs/s = {per_run * 1e3:7.2f} ms per run "
              f"(load average before: {loads[1]})")
        print(f"   2 workers: {rates[2]:8.2f} runs/s; 2 workers / 1 worker = "
              f"{rates[2] / rates[1]:.2f}x (target >= 1.8x; load average before: {loads[2]})")
        print(f"   per-run cost / (steps x C host per step) = {per_run / bound:.2f}x "
              f"(target <= 2x; the bound {bound * 1e3:.2f} ms)")
        print(f"   Python master, 1 worker: {master_per_run * 1e3:7.1f} ms per run = "
              f"{master_per_run / bound:.1f}x the bound ({args.master_runs} runs)")

        res, wall, stepping = _study(tmp, study_text(fmus, args.short_runs, 0.1,
                                                     name="short"), "short", 1)
        n = len(res.rows)
        print(f"\n3. {n} runs of 0.1 s (100 steps), 1 worker: {n / wall:.0f} runs/s; "
              f"per run {wall / n * 1e6:.1f} us, of it reset + initialization + stepping "
              f"{stepping / n * 1e6:.1f} us")
        print(f"   per-run overhead (wall - stepping) / stepping = "
              f"{100 * (wall - stepping) / stepping:.0f} % (target <= 10 %); per-run cost / "
              f"(100 x C host per step) = {wall / n / (100 * t_host):.1f}x")

        print("\n4. time to the first run of 'tpsmc sweep' (process start to the first row):")
        print(f"   first study of the scenario (design step + FMU build, filling the cache): "
              f"{t_cold:.2f} s")
        print(f"   second study of it (cached): {t_warm:.2f} s (target < 1.5 s)")
    print(f"\nload average after: {load_average()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
