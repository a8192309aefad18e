"""Cost of the reference closed-loop simulation, against the plant rhs alone.

For each bundled scenario (design computed once, outside the timing):

* wall time of the full run (``Scenario.simulate``, 10 s at h = 1e-3) and the
  cost per closed-loop step;
* in the same process, the baselines for the same number of steps:
  ``rhs``   one evaluation of the plant right-hand side per step,
  ``plant`` the plant integration alone (``step_plant``: RK4, ``ceil(h /
            internal_step)`` substeps, 4 rhs calls each, the disturbance),
  ``ctrl``  the controller alone (``AdaptiveSMC.step`` on the recorded states);
* the ratios closed loop / rhs, plant / rhs and ctrl / rhs.

Best of ``--repeat`` runs (default 2).  Prints a table; a few seconds per scenario.

    python benchmarks/bench_simulate.py [--repeat N] [--stop-time T]
"""

from __future__ import annotations

import argparse
import time

from tpsmc.runtime.integrate import step_plant
from tpsmc.scenario import load_scenario, scenario_names
from timing import best_time


def bench(name: str, repeat: int, stop_time: float | None) -> dict:
    sc = load_scenario(name)
    t0 = time.perf_counter()
    design = sc.design()
    t_design = time.perf_counter() - t0
    T = sc.stop_time if stop_time is None else stop_time
    h = sc.step
    n = round(T / h)
    result = {}

    def run():
        result["r"] = sc.simulate(stop_time=T, design=design)

    t_loop = best_time(run, repeat)
    r = result["r"]
    assert r.success, r.message
    X = r.states()
    plant, params = sc.plant, sc.plant_params
    m = plant.n_inputs
    U = r["u"] if m == 1 else r.channel("u")   # one input: floats; m inputs: rows of m
    w = 0.05 if m == 1 else (0.05,) * m
    ts = r["time"]
    rhs = plant.rhs

    def rhs_only():
        for i in range(n):
            rhs(ts[i], X[i], U[i], w, params)

    def plant_only():
        dist = params.disturbance()
        for i in range(n):
            step_plant(rhs, params, dist, ts[i], X[i], U[i], h, params.internal_step)

    ctrl = sc.controller(design)
    ref = sc.reference

    def ctrl_only():
        state = ctrl.initial_state()
        for i in range(n):
            _, state = ctrl.step(state, X[i], None if ref is None else ref(ts[i]), h)

    t_rhs = best_time(rhs_only, repeat)
    t_plant = best_time(plant_only, repeat)
    t_ctrl = best_time(ctrl_only, repeat)
    return {"name": f"{name} (m={m})", "n": n, "design": t_design, "loop": t_loop, "rhs": t_rhs,
            "plant": t_plant, "ctrl": t_ctrl}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--stop-time", type=float, default=None)
    args = ap.parse_args(argv)
    rows = [bench(name, args.repeat, args.stop_time) for name in scenario_names()]
    print(f"{'scenario':14} {'steps':>6} {'design s':>9} {'wall s':>7} {'us/step':>8} "
          f"{'rhs us':>7} {'loop/rhs':>9} {'plant/rhs':>10} {'ctrl/rhs':>9}")
    for b in rows:
        n = b["n"]
        print(f"{b['name']:14} {n:6d} {b['design']:9.3f} {b['loop']:7.3f} "
              f"{1e6 * b['loop'] / n:8.1f} {1e6 * b['rhs'] / n:7.2f} "
              f"{b['loop'] / b['rhs']:9.1f} {b['plant'] / b['rhs']:10.1f} "
              f"{b['ctrl'] / b['rhs']:9.1f}")
    print("ratios: wall time over n plant-rhs evaluations in the same process; "
          "design = TP + PDC (first one includes importing cvxpy)")


if __name__ == "__main__":
    main()
