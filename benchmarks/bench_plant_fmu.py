"""Plant FMUs from other tools: what Model Exchange costs in the master, and what probing
a plant FMU at the TP grid costs.

(a) Cost per communication step of the closed loop with the native plant FMU through
    Co-Simulation (the baseline), through Model Exchange integrated by the master's RK4
    (target: <= 3x the baseline) and by CVODE; the same FMU, the same controller FMU,
    the disturbance off (the master integrates Model Exchange plants without events).
(b) Probing a 3-state Model Exchange FMU exported by CasADi (tests/casadi_plants.py,
    the arm) at as many points as its scenario's TP grid has: the affine form
    f0(x), g(x) (4 evaluations per point) and the Jacobians from the FMU's directional
    derivatives, against the design from the equivalent plant file in the same run
    (the part of a design from the FMU that probes; target for the whole design from
    the FMU: < 5 s).
(c) The whole design from that FMU alone (``[plant_fmu]`` without ``plant_model``:
    tpsmc.cosim.fmu_design, the FTC form of its derivatives, then the TP model and the
    PDC gains), each in a fresh process with an empty cache (cold) and again with the
    samples cached (warm), against the design from the equivalent plant file in the same
    run: with ``[region]`` (its forms derived and judged, the usual way) and its
    state-scheduled form alone (the form the FMU design builds).  Target: < 5 s.

Usage::

    python benchmarks/bench_plant_fmu.py [--stop-time 2] [--repeat 3] [--grid 11]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))
sys.path.insert(0, str(HERE))

import numpy as np  # noqa: E402
from timing import best_of, best_time  # noqa: E402

from tpsmc.cosim import CoSimulation  # noqa: E402
from tpsmc.cosim.closed_loop import closed_loop_start_values  # noqa: E402
from tpsmc.cosim.model_exchange import Integrator  # noqa: E402
from tpsmc.export.native import build_native  # noqa: E402
from tpsmc.runtime.variables import closed_loop_wiring  # noqa: E402
from tpsmc.scenario import Scenario, load_scenario  # noqa: E402

__all__ = ["main"]


def _loop_costs(stop_time: float, repeat: int, folder: Path) -> dict:
    sc = load_scenario("duffing").with_overrides({"plant.w_amplitude": 0.0,
                                                  "stop_time": stop_time})
    built = build_native(sc, folder / "duffing", design=sc.design())
    wiring = closed_loop_wiring(sc.plant.n_states)
    params = closed_loop_start_values(sc)
    cases = {"cs": {}, "rk4": {"plant": Integrator("rk4", sc.plant_params.internal_step)},
             "cvode": {"plant": Integrator("cvode", 1e-2, 1e-8)}}
    loops = {k: CoSimulation({"plant": built.plant_fmu, "controller": built.controller_fmu},
                             wiring.connections, step=sc.step, stop_time=sc.stop_time,
                             parameters=params, record=wiring.record, model_exchange=me)
             for k, me in cases.items()}
    try:
        tables = {k: loop.run().table for k, loop in loops.items()}
        same = all(np.array_equal(tables["rk4"][c], tables["cs"][c]) for c in ("x1", "x2", "u"))
        best = {k: float("inf") for k in loops}
        for _ in range(repeat):  # interleaved: a change of load hits every case alike
            for k, loop in loops.items():
                best[k] = min(best[k], best_time(loop.run, 1))
    finally:
        for loop in loops.values():
            loop.close()
    return {"n_steps": round(stop_time / sc.step), "best": best, "bit_for_bit": same}


def _probe_costs(grid: int, repeat: int, folder: Path) -> dict:
    import casadi_plants
    from tpsmc.cosim.plant_fmu import affine_form, open_plant_fmu, open_probe, region_points

    problem = casadi_plants.casadi_problem()
    if problem:
        return {"skipped": problem}
    fmu_path = casadi_plants.build_arm(folder / "casadi")
    sc = Scenario.from_dict({
        "name": "arm_fmu", "plant_model": str(HERE.parent / "tests" / "plants" / "arm.toml"),
        "stop_time": 5.0, "step": 1e-3, "plant": {"w_offset": 0.0, "w_amplitude": 0.0},
        "plant_fmu": {"path": str(fmu_path), "states": ["arm.angle", "arm.rate", "motor.torque"],
                      "input": "drive.voltage",
                      "region": {"arm.angle": [-0.7, 0.7], "arm.rate": [-2.0, 2.0],
                                 "motor.torque": [-1.0, 1.0]}},
        "controller": {"C": [1.0, 1.0, 0.2], "k0": 0.05, "kbar": 1.0, "psi": 0.01},
        "tp": {"grid": grid}, "pdc": {"alpha": 1.0}})
    points = grid ** sc.plant.n_scheduling
    fmu = open_plant_fmu(sc)
    X = region_points(fmu, points)

    def probe():
        with open_probe(fmu) as p:
            form = affine_form(p, X)
            A, B = p.jacobian(X, 0.0)
            return form, A, B, p.method

    t_probe, (form, A, B, method) = best_of(probe, repeat)

    def design():
        return type(sc).from_dict(sc.to_dict()).design()  # no cached design

    t_design = best_time(design, repeat)
    return {"points": points, "probe": t_probe, "design": t_design, "method": method,
            "evaluations": 4 * points, "jacobian_columns": (sc.plant.n_states + 1) * points}


_COLD = r"""
import json, sys, time, tomllib
sys.path.insert(0, {tests!r})
kind, fmu, grid = sys.argv[1], sys.argv[2], int(sys.argv[3])
t0 = time.perf_counter()
import numpy as np
from tpsmc.scenario import Scenario
from tpsmc.cosim.fmu_design import fmu_plant
t_import = time.perf_counter() - t0
states = ["arm.angle", "arm.rate", "motor.torque"]
region = [[-0.7, 0.7], [-2.0, 2.0], [-5.0, 5.0]]
data = {{"name": "arm", "stop_time": 5.0, "step": 1e-3, "plant": {{"x0": [0.4, 0.0, 0.0]}},
        "controller": {{"C": [1.0, 1.0, 0.2], "k0": 0.05, "kbar": 1.0, "psi": 0.01}},
        "tp": {{"grid": grid}}, "pdc": {{"alpha": 0.5}}}}
out = {{}}
for rep in ("cold", "warm"):
    t = time.perf_counter()
    if kind == "fmu":
        data["plant_fmu"] = {{"path": fmu, "states": states, "input": "drive.voltage",
                             "region": dict(zip(states, region))}}
        sc = Scenario(data, plant_from_fmu=fmu_plant)
    else:
        from plant_models.plant_file import parse_plant
        pf = tomllib.loads(open({arm!r}).read())
        pf.pop("scheduling"); pf.pop("lpv")
        pf["region"] = dict(zip(["angle", "rate", "torque"], region))
        if kind == "state":
            from plant_models.embedding import derive_candidates
            [c] = [c for c in derive_candidates(parse_plant(pf, "arm")).candidates
                   if c.scheduling_mode == "state"]
            plant = c.plant_file.plant_model()
            t = time.perf_counter()  # the design of the form alone
            sc = Scenario({{**data, "plant_model": "arm"}}, plant=plant)
        else:
            sc = Scenario({{**data, "plant_model": pf}})
    d = sc.design()
    out[rep] = time.perf_counter() - t
    if kind == "fmu":  # the next one finds the samples in the cache, not in this process
        import tpsmc.cosim.fmu_design as fd, tpsmc.cosim.plant_fmu as pfm
        fd._FORMS.clear(); pfm._OPENED.clear()
        out["K"] = np.asarray(d.pdc.K).tolist()
    out["vertices"] = int(d.model.n_vertices)
out["import"] = t_import
print(json.dumps(out))
"""


def _design_costs(grid: int, folder: Path) -> dict:
    """Design times of (c), each in a fresh process with an empty cache."""
    import json
    import os
    import subprocess

    import casadi_plants
    problem = casadi_plants.casadi_problem()
    if problem:
        return {"skipped": problem}
    fmu_path = casadi_plants.build_arm(folder / "casadi_c")
    code = _COLD.format(tests=str(HERE.parent / "tests"),
                        arm=str(HERE.parent / "tests" / "plants" / "arm.toml"))
    out = {}
    for kind in ("fmu", "region", "state"):
        cache = folder / f"cache_{kind}"
        cache.mkdir(mode=0o700)
        env = dict(os.environ, TPSMC_CACHE_DIR=str(cache))
        run = subprocess.run([sys.executable, "-c", code, kind, str(fmu_path), str(grid)],
                             capture_output=True, text=True, env=env, check=True)
        out[kind] = json.loads(run.stdout.strip().splitlines()[-1])
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--stop-time", type=float, default=2.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--grid", type=int, default=11, help="TP grid per scheduling variable")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="tpsmc_bench_plant_fmu_") as tmp:
        loops = _loop_costs(args.stop_time, args.repeat, Path(tmp))
        probes = _probe_costs(args.grid, args.repeat, Path(tmp))
        designs = _design_costs(args.grid, Path(tmp))

    n = loops["n_steps"]
    best = loops["best"]
    print(f"(a) closed loop of scenario duffing (disturbance off), {n} communication steps, "
          f"best of {args.repeat}")
    print(f"{'':52s} {'us/step':>9s} {'ratio':>7s}")
    for key, label in (("cs", "plant through Co-Simulation (baseline)"),
                       ("rk4", "plant through Model Exchange, master's RK4"),
                       ("cvode", "plant through Model Exchange, CVODE (rtol 1e-8)")):
        t = best[key]
        print(f"    {label:48s} {1e6 * t / n:9.1f} {t / best['cs']:7.2f}x")
    ratio = best["rk4"] / best["cs"]
    print(f"    Model Exchange (RK4) / Co-Simulation: {ratio:.2f}x (target < 3x: "
          f"{'met' if ratio < 3 else 'NOT met'}); trajectories bit for bit: "
          f"{loops['bit_for_bit']}")
    print()
    if "skipped" in probes:
        print(f"(b) skipped: {probes['skipped']}")
        return 0
    print(f"(b) probing the CasADi arm (3 states, Model Exchange) at {probes['points']} points "
          f"(its TP grid {args.grid}^3), best of {args.repeat}")
    print(f"    affine form ({probes['evaluations']} evaluations) and Jacobians "
          f"({probes['method']}): {probes['probe']:.3f} s "
          f"({1e6 * probes['probe'] / probes['points']:.1f} us per point)")
    print(f"    design from the plant file (TP model + PDC) in the same run: "
          f"{probes['design']:.3f} s")
    print(f"    probing / plant-file design: {probes['probe'] / probes['design']:.2f}x; "
          f"probing + plant-file design: {probes['probe'] + probes['design']:.2f} s "
          f"(the target of the whole design from the FMU: < 5 s)")
    print()
    if "skipped" in designs:
        print(f"(c) skipped: {designs['skipped']}")
        return 0
    f, r, st = designs["fmu"], designs["region"], designs["state"]
    print(f"(c) the design of the CasADi arm (load + TP model + PDC, grid {args.grid} per "
          f"scheduling variable), each in a fresh process, empty cache then warm")
    print(f"    from the FMU alone:                        cold {f['cold']:.3f} s, warm "
          f"{f['warm']:.3f} s ({f['vertices']} vertices; target < 5 s: "
          f"{'met' if f['cold'] < 5 else 'NOT met'})")
    print(f"    from the plant file with [region] (derived): cold {r['cold']:.3f} s, warm "
          f"{r['warm']:.3f} s ({r['vertices']} vertices)")
    print(f"    from its state-scheduled form (design only): cold {st['cold']:.3f} s, warm "
          f"{st['warm']:.3f} s")
    print(f"    FMU / plant file with [region] (cold): {f['cold'] / r['cold']:.2f}x; "
          f"FMU / state-scheduled form (cold): {f['cold'] / st['cold']:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
