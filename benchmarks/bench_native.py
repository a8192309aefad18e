"""Benchmark of the native (C) FMUs: cost per communication step and a study.

Figures, all measured in this invocation (ratios, so the machine's load cancels):

1. Same master (:func:`tpsmc.cosim.closed_loop.closed_loop`, Gauss-Seidel, fig34, the
   scenario's step): seconds per communication step with the PythonFMU units
   vs the native FMUs.  Target: native >= 50x fewer seconds per step.
2. The native closed-loop container FMU (:func:`tpsmc.cosim.container.build_container`)
   under ``fmpy simulate`` (the same call, :func:`fmpy.simulate_fmu`, on the
   extracted FMU, so unzipping is not timed) vs a plain compiled loop of the
   same equations: a small C program that links the two models' code
   (``model_controller.c``, ``model_plant.c`` and their generated data) and
   calls the model functions directly, no FMI.  Target: container within 3x.
   Also printed: the C test host (``tests/native_host/host.c``) driving the two
   native FMUs through FMI calls, no Python.
3. A study of N runs (default 1000 runs of 0.05 s = 50 steps, fig56, random
   kbar, psi, d1, seed) with :func:`tpsmc.sweep.run_study` in this process
   (``workers=0``): wall time with the native FMUs (the compiled driver) vs the
   PythonFMU units (the master), and the native per-run cost against the C host.

Run: ``python benchmarks/bench_native.py [--runs 1000] [--run-time 0.05]
[--loop-time 1] [--container-time 60]``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from timing import best_time
from bench_sweep import load_average, study_text  # the same study as the sweep benchmark

HERE = Path(__file__).resolve().parent

__all__ = ["main"]

# A driver per model, compiled against that model's generated config: it makes
# an instance from the start values and calls the model functions directly.
_DRIVER = r"""
#include <stdlib.h>
#include <string.h>
#include "tpsmc_native.h"
#define CAT_(a, b) a##b
#define CAT(a, b) CAT_(a, b)
#define F(name) CAT(PFX, name)
__attribute__((visibility("default"))) void *F(new)(void)
{
    ModelInstance *c = (ModelInstance *)calloc(1, sizeof *c);
    char err[256];
    memcpy(c->s.r, REAL_START, sizeof c->s.r);
    memcpy(c->s.i, INTEGER_START, sizeof c->s.i);
    memcpy(c->s.b, BOOLEAN_START, sizeof c->s.b);
    c->s.phase = PHASE_STEP_COMPLETE;
    c->s.memory_valid = 1;
    c->s.params_valid = model_check_parameters(c, err, sizeof err) == 0;
    model_initialize_memory(c);
    return c;
}
__attribute__((visibility("default"))) double *F(reals)(void *c)
{
    return ((ModelInstance *)c)->s.r;
}
__attribute__((visibility("default"))) int F(outputs)(void *c)
{
    return model_calculate_outputs((ModelInstance *)c) > fmi2Warning;
}
__attribute__((visibility("default"))) int F(step)(void *p, double t, double h)
{
    ModelInstance *c = (ModelInstance *)p;
    if (model_do_step(c, t, h) > fmi2Warning) {
        return 1;
    }
    c->s.n_steps++;
    c->s.h_last = h;
    c->s.time = t + h;
    return 0;
}
"""

_MAIN = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
void *ctrl_new(void); double *ctrl_reals(void *); int ctrl_outputs(void *);
int ctrl_step(void *, double, double);
void *plant_new(void); double *plant_reals(void *); int plant_outputs(void *);
int plant_step(void *, double, double);
static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}
/* usage: loop N H REPEAT CX1 CX2 CX3 CU PX1 PX2 PX3 PU (indices among the Reals) */
int main(int argc, char **argv)
{
    long n = atol(argv[1]), k;
    double h = atof(argv[2]), best = 1e300, x[3] = {0, 0, 0};
    int rep, repeat = atoi(argv[3]), j, cx[3], px[3], cu, pu;
    (void)argc;
    for (j = 0; j < 3; j++) {
        cx[j] = atoi(argv[4 + j]);
        px[j] = atoi(argv[8 + j]);
    }
    cu = atoi(argv[7]);
    pu = atoi(argv[11]);
    for (rep = 0; rep < repeat; rep++) {
        void *c = ctrl_new(), *p = plant_new();
        double *cr = ctrl_reals(c), *pr = plant_reals(p), t0 = now(), dt;
        for (k = 0; k < n; k++) {
            double t = (double)k * h;
            if (plant_outputs(p)) return 1;
            for (j = 0; j < 3; j++) cr[cx[j]] = pr[px[j]];
            if (ctrl_outputs(c)) return 1;
            pr[pu] = cr[cu];
            if (ctrl_step(c, t, h) || plant_step(p, t, h)) return 1;
        }
        dt = now() - t0;
        if (dt < best) best = dt;
        plant_outputs(p);
        for (j = 0; j < 3; j++) x[j] = pr[px[j]];
        free(c);
        free(p);
    }
    printf("%.17g %.17g %.17g %.17g\n", best / (double)n, x[0], x[1], x[2]);
    return 0;
}
"""


def _run(cmd, **kw):
    proc = subprocess.run(cmd, capture_output=True, text=True, **kw)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, cmd))} failed:\n{proc.stderr[-3000:]}")
    return proc


def _real_index(table, name):
    """Index of variable ``name`` among the Real variables of ``table``."""
    reals = [v.name for v in table if v.type == "Real"]
    return reals.index(name)


def _compiled_loop(build, tmp: Path):
    """Build the direct C loop of the two native models; returns a callable
    ``(n_steps, h, repeat) -> (seconds per step, final x)``."""
    from tpsmc.export import native as nb
    from tpsmc.export.model_description import read_fmu

    cc = nb.compiler()
    objs = []
    for kind, pfx, fmu in (("controller", "ctrl_", build.controller_fmu),
                           ("plant", "plant_", build.plant_fmu)):
        src = tmp / f"src_{kind}"
        src.mkdir()
        for name, data in read_fmu(fmu).items():
            if name.startswith("sources/"):
                (src / name[len("sources/"):]).write_bytes(data)
        (src / "driver.c").write_text(_DRIVER)
        parts = []
        for f in nb.compiled_sources(kind) + ["driver.c"]:
            o = src / (f[:-2] + ".o")
            _run([cc, *nb.CFLAGS, f"-DPFX={pfx}", "-I", str(src), "-c", str(src / f), "-o",
                  str(o)])
            parts.append(str(o))
        combined = tmp / f"{kind}.o"
        _run(["ld", "-r", "-o", str(combined), *parts])
        # keep only the driver's entry points global: the two models' symbols do not clash
        keep = [f"--keep-global-symbol={pfx}{n}" for n in ("new", "reals", "outputs", "step")]
        _run(["objcopy", *keep, str(combined)])
        objs.append(str(combined))
    (tmp / "loop.c").write_text(_MAIN)
    exe = tmp / "loop"
    _run([cc, "-O2", "-std=c99", "-Wall", "-Wextra", "-Werror", str(tmp / "loop.c"), *objs,
          "-o", str(exe), "-lm"])
    ct, pt = build.controller_table, build.plant_table
    idx = [_real_index(ct, f"x[{j}]") for j in (1, 2, 3)] + [_real_index(ct, "u")] + \
          [_real_index(pt, f"x[{j}]") for j in (1, 2, 3)] + [_real_index(pt, "u")]

    def run(n_steps, h, repeat):
        out = _run([str(exe), str(n_steps), repr(h), str(repeat), *map(str, idx)]).stdout.split()
        return float(out[0]), np.array([float(v) for v in out[1:4]])

    return run


def _host_loop(build, tmp: Path, scenario, n_steps: int):
    """Seconds per step of the C test host (FMI calls through dlopen, no Python)."""
    from fmpy import extract, read_model_description

    sys.path.insert(0, str(HERE.parent / "tests"))
    from hosts import compile_c_host

    exe = compile_c_host("host.c", tmp / "host")
    lines, vrs = [], {}
    for kind, fmu in (("plant", build.plant_fmu), ("controller", build.controller_fmu)):
        udir = extract(str(fmu), unzipdir=tmp / f"host_{kind}")
        md = read_model_description(str(fmu))
        so = Path(udir) / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
        lines.append(f"fmu {kind} {so} {md.guid} file:///")
        vrs[kind] = {v.name: v.valueReference for v in md.modelVariables}
    for j in (1, 2, 3):
        lines.append(f"connect plant {vrs['plant'][f'x[{j}]']} controller "
                     f"{vrs['controller'][f'x[{j}]']}")
    lines += [f"connect controller {vrs['controller']['u']} plant {vrs['plant']['u']}",
              "order controller plant", f"record plant {vrs['plant']['x[1]']} x1",
              f"run 0 {scenario.step!r} {n_steps}", "quiet"]
    cfg = tmp / "host.cfg"
    cfg.write_text("\n".join(lines) + "\n")
    t = best_time(lambda: _run([str(exe), str(cfg)], env={}), 3)
    return t / n_steps


def _study(fmus, n: int, stop_time: float, out: Path):
    from tpsmc.sweep import Study, run_study

    path = out.with_suffix(".toml")
    path.write_text(study_text(fmus, n, stop_time, name="bench_native", method="random",
                               metrics_start=None))
    res = run_study(Study.from_toml(path), out, workers=0, progress=False, plots=False,
                    log=lambda m: None)
    counts = res.counts()
    if counts["ok"] != n:
        raise RuntimeError(f"study runs failed: {counts}")
    return res.timings["execute"], res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="fig34", help="scenario of parts 1 and 2")
    ap.add_argument("--loop-time", type=float, default=1.0,
                    help="horizon (s) of the master runs of part 1 (default 1)")
    ap.add_argument("--container-time", type=float, default=60.0,
                    help="horizon (s) of the container and compiled-loop runs (default 60)")
    ap.add_argument("--runs", type=int, default=1000, help="runs of the study (default 1000)")
    ap.add_argument("--run-time", type=float, default=0.05,
                    help="horizon (s) of each study run (default 0.05)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)

    from fmpy import extract, simulate_fmu

    from tpsmc.export.pythonfmu import build_pythonfmu as build_fmus
    from tpsmc.cosim.container import build_container
    from tpsmc.cosim.closed_loop import closed_loop
    from tpsmc.export.native import build_native as build_native_fmus
    from tpsmc.scenario import load_scenario

    sc = load_scenario(args.scenario)
    h = sc.step
    design = sc.design()
    print(f"machine: {os.cpu_count()} cores, load average "
          f"{load_average()} (shared machine)")
    with tempfile.TemporaryDirectory(prefix="bench_native_") as tmp:
        tmp = Path(tmp)
        t = time.perf_counter()
        nat = build_native_fmus(sc, tmp / "native", design=design)
        t_nat_build = time.perf_counter() - t
        t = time.perf_counter()
        py = build_fmus(sc, tmp / "pythonfmu", design=design)
        t_py_build = time.perf_counter() - t
        print(f"builds ({args.scenario}): native {t_nat_build:.2f} s, PythonFMU "
              f"{t_py_build:.2f} s (design step done before)")

        # 1. the same master -------------------------------------------------
        n1 = round(args.loop_time / h)
        per = {}
        tables = {}
        for label, build in (("PythonFMU", py), ("native", nat)):
            with closed_loop(build, sc) as cl:
                tables[label] = cl.run(stop_time=args.loop_time)
                per[label] = best_time(lambda: cl.run(stop_time=args.loop_time), args.repeat) / n1
        dev = max(float(np.abs(tables["native"][c] - tables["PythonFMU"][c]).max())
                  for c in tables["native"].columns)
        ratio1 = per["PythonFMU"] / per["native"]
        print(f"\n1. same master (tpsmc.cosim.master, Gauss-Seidel), {n1} steps of {h:g} s:")
        print(f"   PythonFMU units  {per['PythonFMU'] * 1e6:9.2f} us/step")
        print(f"   native FMUs      {per['native'] * 1e6:9.2f} us/step   "
              f"(max |native - PythonFMU| = {dev:.1e})")
        print(f"   ratio PythonFMU / native = {ratio1:.1f}x (target >= 50x)")

        # 2. container under fmpy simulate vs a compiled loop ------------------
        n2 = round(args.container_time / h)
        (tmp / "loop").mkdir()
        loop = _compiled_loop(nat, tmp / "loop")
        t_loop, x_loop = loop(n2, h, args.repeat)
        ref = sc.simulate(stop_time=min(args.container_time, 10.0), design=design)
        _, x_short = loop(round(min(args.container_time, 10.0) / h), h, 1)
        dev_loop = float(np.abs(x_short - ref.states()[-1]).max())
        cfmu = build_container(nat, sc, tmp / "closed_loop.fmu")
        cdir = extract(str(cfmu), unzipdir=tmp / "container")
        rows = {}
        per_c = {}
        for label, interval in (("every step recorded", h), ("recorded every 1 s", 1.0)):
            def go():
                rows[label] = simulate_fmu(cdir, stop_time=args.container_time,
                                           output_interval=interval,
                                           output=["plant.x[1]", "plant.x[2]", "plant.x[3]"])
            per_c[label] = best_time(go, args.repeat) / n2
        res_c = rows["recorded every 1 s"]
        dev_c = max(abs(float(res_c[f"plant.x[{j + 1}]"][-1]) - x_loop[j]) for j in range(3))
        t_host = _host_loop(nat, tmp, sc, n2)
        print(f"\n2. {n2} steps of {h:g} s ({args.container_time:g} s), native components:")
        print(f"   compiled loop (model functions, no FMI)     {t_loop * 1e6:8.3f} us/step  "
              f"(vs tpsmc.simulate at 10 s: max |x| diff {dev_loop:.1e})")
        print(f"   C host, FMI calls through dlopen (no Python) {t_host * 1e6:8.3f} us/step  "
              f"{t_host / t_loop:6.2f}x the loop")
        for label, v in per_c.items():
            print(f"   container, fmpy.simulate_fmu, {label:20s} {v * 1e6:8.3f} us/step  "
                  f"{v / t_loop:6.2f}x the loop")
        print(f"   (container vs loop at t = {args.container_time:g} s: max |x| diff {dev_c:.1e}; "
              f"target: container within 3x of the loop)")
        # what part 1 means: the master's own cost vs the FMUs' (derived, same invocation)
        master = per["native"] - t_host
        print(f"\n   derived for part 1: the Python master costs about {master * 1e6:.1f} us/step "
              f"on its own (native in the master minus the C host); without it the units "
              f"cost PythonFMU {(per['PythonFMU'] - master) * 1e6:.1f} us vs native "
              f"{t_host * 1e6:.2f} us per step = {(per['PythonFMU'] - master) / t_host:.0f}x")

        # 3. a study --------------------------------------------------------------
        n_steps = round(args.run_time / 1e-3)
        print(f"\n3. study of {args.runs} runs x {args.run_time:g} s ({n_steps} steps), fig56, "
              f"in this process (tpsmc.sweep.run_study, workers=0):")
        sc56 = load_scenario("fig56")
        d56 = sc56.design()
        walls, stepping = {}, {}
        for label, builder in (("native", build_native_fmus), ("PythonFMU", build_fmus)):
            b = builder(sc56, tmp / f"fmus56_{label}", design=d56)
            walls[label], res = _study((b.controller_fmu, b.plant_fmu), args.runs,
                                       args.run_time, tmp / f"study_{label}")
            stepping[label] = sum(r["sim_time"] for r in res.rows)
            print(f"   {label:10s} {walls[label]:8.2f} s wall = {args.runs / walls[label]:8.1f} "
                  f"runs/s; of it initialization + stepping {stepping[label]:.2f} s")
        print(f"   ratio PythonFMU / native = {walls['PythonFMU'] / walls['native']:.1f}x wall, "
              f"{stepping['PythonFMU'] / stepping['native']:.1f}x initialization + stepping "
              f"(the rest: per-run reset, start values, metrics, rows)")
        per_run = walls["native"] / args.runs
        print(f"   native runs take the compiled driver (tpsmc.sweep.fast): per run "
              f"{per_run * 1e6:.0f} us = {per_run / (n_steps * t_host):.1f}x (steps x the C "
              f"host's per-step cost of part 2); the study figures on 10 s runs, 1 and 2 "
              f"workers and the time to the first run: benchmarks/bench_sweep.py")
    print(f"\nload average after: {load_average()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
