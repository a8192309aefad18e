"""Design + build time of a plant file with 4 states and 2 scheduling variables, against (27).

    python benchmarks/bench_plant.py [--repeat 3]

For TORA (bundled plant file ``tora``: 4 states, p = (x3, x4), grid 25 x 25, 10 vertex
systems) and the paper's (27) (``fig34``: 3 states, p = x1, grid 101, 2 vertices) it
prints, best of ``--repeat`` runs each, the seconds of

* loading and checking the plant file (parse, LPV check, generated module; the cache
  cleared first),
* the design step (TP transformation + PDC LMIs),
* the native build (C generated and compiled, both FMUs) and the PythonFMU build,

and the ratio TORA / (27) of each.  The machine is shared: the figures are wall time.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import plant_models
from tpsmc.export.native import build_native, native_available
from tpsmc.export.pythonfmu import build_pythonfmu
from tpsmc.scenario import load_scenario
from timing import best_time


def measure(name: str, overrides: dict, repeat: int) -> dict:
    sc = load_scenario(name).with_overrides(overrides)

    def load():
        plant_models._CACHE.clear()
        load_scenario(name)

    def design():
        s = load_scenario(name).with_overrides(overrides)
        s.design()

    out = {"load": best_time(load, repeat), "design": best_time(design, repeat)}
    d = sc.design()
    with tempfile.TemporaryDirectory() as tmp:
        if native_available():
            out["native build"] = best_time(lambda: build_native(sc, Path(tmp) / "n", design=d), repeat)
        out["PythonFMU build"] = best_time(lambda: build_pythonfmu(sc, Path(tmp) / "p", design=d),
                                       repeat)
    out["vertices"] = d.model.n_vertices
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    import cvxpy  # noqa: F401  - imported once, outside the timings
    load_scenario("fig34").design()  # warm the solvers
    tora = measure("tora", {"tp.grid": [25, 25]}, args.repeat)
    paper = measure("fig34", {}, args.repeat)
    print(f"best of {args.repeat}; TORA: 4 states, grid 25 x 25, {tora['vertices']} vertices; "
          f"(27): 3 states, grid 101, {paper['vertices']} vertices")
    print(f"{'step':18s} {'TORA (s)':>10s} {'(27) (s)':>10s} {'ratio':>7s}")
    for key in ("load", "design", "native build", "PythonFMU build"):
        if key in tora:
            print(f"{key:18s} {tora[key]:10.3f} {paper[key]:10.3f} {tora[key] / paper[key]:7.2f}")
    total_t = tora["design"] + tora.get("native build", 0.0)
    total_p = paper["design"] + paper.get("native build", 0.0)
    print(f"{'design + native':18s} {total_t:10.3f} {total_p:10.3f} {total_t / total_p:7.2f}")


if __name__ == "__main__":
    main()
