"""Cost per communication step of the closed loop through the controller and plant FMUs.

Printed beside, in the same run (ratios, so the machine's load cancels out):

(a) the same scenario simulated in-process by :func:`tpsmc.simulate.simulate`
    (the baseline; target: FMU closed loop <= 1.5x);
(b) two do-nothing PythonFMU units with the same variable counts as the
    controller and the plant, in the same master with the same connections
    and recorded columns: the cost of the master plus PythonFMU's FMI layer;
(c) the closed loop through the two FMUs with :func:`tpsmc.cosim.closed_loop.closed_loop`;
(d) the FMUs' own Python logic (``tpsmc.runtime.units`` units) driven directly
    with the master's call sequence, no FMI: what the FMUs compute per step.

Roughly (c) = (b) + (d).  Usage::

    python benchmarks/bench_cosim.py [--scenario fig34] [--stop-time 1] [--repeat 3]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests" / "fmus"))

import testunits  # noqa: E402

from tpsmc.export.pythonfmu import build_pythonfmu as build_fmus  # noqa: E402
from tpsmc.cosim.closed_loop import closed_loop  # noqa: E402
from tpsmc.cosim.master import CoSimulation  # noqa: E402
from tpsmc.scenario import load_scenario  # noqa: E402

__all__ = ["main"]


def _best(cases: dict, repeat: int) -> dict:
    """Best wall time of each case; the cases are interleaved so that a change of the
    machine's load during the run affects them alike."""
    best = {k: float("inf") for k in cases}
    for _ in range(repeat):
        for k, fn in cases.items():
            t = time.perf_counter()
            fn()
            best[k] = min(best[k], time.perf_counter() - t)
    return best


def _counts(fmu_path):
    from fmpy import read_model_description
    md = read_model_description(str(fmu_path))
    c = {"input": 0, "output": 0, "parameter": 0}
    for v in md.modelVariables:
        if v.causality in c:
            c[v.causality] += 1
    return c["input"], c["output"], c["parameter"]


def _direct_runtime(build, scenario, n_steps: int, h: float):
    """The FMU units' Python logic with the master's call sequence (no FMI)."""
    import json
    import zipfile

    from tpsmc.cosim.closed_loop import closed_loop_start_values
    from tpsmc.runtime.units import ControllerUnit, PlantUnit

    def config(fmu, name):
        with zipfile.ZipFile(fmu) as zf:
            return json.loads(zf.read(f"resources/{name}"))

    ccfg = config(build.controller_fmu, "tpsmc_controller.json")
    pcfg = config(build.plant_fmu, "tpsmc_plant.json")
    starts = closed_loop_start_values(scenario)

    def run():
        ctrl, plant = ControllerUnit(ccfg, scenario.plant), PlantUnit(scenario.plant, pcfg)
        for unit, prefix in ((ctrl, "controller."), (plant, "plant.")):
            unit.setup_experiment(0.0, n_steps * h)
            for name, value in starts.items():
                if name.startswith(prefix):
                    unit.set_value(name[len(prefix):], value)
            unit.enter_initialization_mode()
        for unit in (ctrl, plant):
            unit.exit_initialization_mode()
        n = scenario.plant.n_states
        vx = [plant.index[f"x[{i}]"] for i in range(1, n + 1)] + [plant.index["w"]]
        cx = [ctrl.index[f"x[{i}]"] for i in range(1, n + 1)]
        cout = [ctrl.index[nm] for nm in ("u", "u_eq", "u_as", "sigma", "k")]
        pu = plant.index["u"]
        xs = [plant.get(vr) for vr in vx]
        for k in range(n_steps):
            t = k * h
            for vr, v in zip(cx, xs):
                ctrl.set(vr, v)
            out = [ctrl.get(vr) for vr in cout]
            plant.set(pu, out[0])
            if not (ctrl.do_step(t, h) and plant.do_step(t, h)):
                raise RuntimeError(f"direct run failed at t = {t}: {ctrl.messages + plant.messages}")
            xs = [plant.get(vr) for vr in vx]

    return run


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="fig34")
    ap.add_argument("--stop-time", type=float, default=1.0)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)

    sc = load_scenario(args.scenario).with_overrides({"stop_time": args.stop_time})
    h = sc.step
    n_steps = round(args.stop_time / h)
    design = sc.design()
    with tempfile.TemporaryDirectory(prefix="tpsmc_bench_cosim_") as tmp:
        tmp = Path(tmp)
        build = build_fmus(sc, tmp / "fmus", design=design)
        ci, co, cp = _counts(build.controller_fmu)
        pi, po, pp = _counts(build.plant_fmu)
        idle_c = testunits.build_idle("TpsmcIdleController", ci, co, cp, tmp / "idle")
        idle_p = testunits.build_idle("TpsmcIdlePlant", pi, po, pp, tmp / "idle")
        n = sc.plant.n_states

        conns = [(f"plant.y{i}", f"controller.u{i}") for i in range(n)] + [("controller.y0", "plant.u0")]
        record = {f"x{i + 1}": f"plant.y{i}" for i in range(n)}
        record.update({f"c{j}": f"controller.y{j}" for j in range(co)})
        record["w"] = f"plant.y{po - 1}"
        with closed_loop(build, sc, design=design) as cl, \
                CoSimulation({"plant": idle_p, "controller": idle_c}, conns, step=h,
                             stop_time=args.stop_time, record=record) as idle:
            res = cl.run()
            ref = sc.simulate(design=design)
            dev = max(float(abs(res[c] - ref[c]).max()) for c in ref.columns)
            idle.run()
            best = _best({"lib": lambda: sc.simulate(design=design), "fmu": cl.run,
                          "idle": idle.run,
                          "direct": _direct_runtime(build, sc, n_steps, h)}, args.repeat)
        t_lib, t_fmu, t_idle, t_direct = (best[k] for k in ("lib", "fmu", "idle", "direct"))

    us = lambda t: 1e6 * t / n_steps  # noqa: E731
    print(f"scenario {sc.name}, h = {h:g} s, {n_steps} communication steps, best of {args.repeat}")
    print(f"controller FMU: {ci} inputs, {co} outputs, {cp} parameters; "
          f"plant FMU: {pi} inputs, {po} outputs, {pp} parameters")
    print(f"FMU closed loop vs tpsmc.simulate: max deviation {dev:.3g} over all columns")
    print()
    print(f"{'':52s} {'us/step':>9s} {'ratio':>7s}")
    rows = [("(a) tpsmc.simulate in-process (baseline)", t_lib),
            ("(c) closed loop through both FMUs (master)", t_fmu),
            ("(b) two do-nothing PythonFMU units, same master", t_idle),
            ("(d) FMU runtime logic driven directly, no FMI", t_direct)]
    for label, t in rows:
        print(f"{label:52s} {us(t):9.1f} {t / t_lib:7.2f}x")
    print()
    print(f"FMU closed loop / in-process: {t_fmu / t_lib:.2f}x (target <= 1.5x: "
          f"{'met' if t_fmu / t_lib <= 1.5 else 'NOT met'})")
    print(f"  master + PythonFMU FMI layer (b): {us(t_idle):.1f} us/step = "
          f"{t_idle / t_fmu:.0%} of the closed loop")
    print(f"  FMU logic without FMI (d) / in-process (a): {t_direct / t_lib:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
