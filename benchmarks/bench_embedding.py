"""Cost and outcome of the derived quasi-LPV forms: derivation, judging, every candidate.

    python benchmarks/bench_embedding.py [--repeat 3] [--plants NAME ...]

For each plant file without ``[lpv]`` (the bundled ``paper27_derived``,
``duffing_derived``, ``tora_derived``, ``pendulum`` and ``tests/plants/vanderpol.toml``,
``softspring.toml``), judged with the settings of a scenario (the bundled one of the
hand-written plant, else a scenario of the tests), it prints

* ``load``: loading and checking the plant file (the baseline),
* ``derive``: building every candidate form (``plant_models.embedding.derive_candidates``,
  best of ``--repeat``, SymPy's cache cleared before each run as in a fresh process;
  SymPy's import is timed once, apart),
* ``judge``: the choice among them (``tpsmc.design.embedding.best_embedding``: a TP model
  and a bisection of the decay rate per candidate, once),
* the ratios derive / load and judge / derive,

then every candidate: its scheduling variables, vertex systems and largest feasible decay
rate (or why it was skipped), and, for the three bundled plants, the figure of the
hand-written form under the same settings and the chosen one's ratio to it.  The machine
is shared: the figures are wall time.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import plant_models
from timing import best_of, best_time

REPO = Path(__file__).resolve().parent.parent
BUNDLED = Path(plant_models.__file__).parent / "plants"

#: plant file -> (scenario whose [tp], [pdc] judge it, hand-written plant or None)
CASES = {
    "paper27_derived": (BUNDLED / "paper27_derived.toml", "fig34", "paper27"),
    "duffing_derived": (BUNDLED / "duffing_derived.toml", "duffing", "duffing"),
    "tora_derived": (BUNDLED / "tora_derived.toml", "tora", "tora"),
    "pendulum": (BUNDLED / "pendulum.toml", "pendulum", None),
    "vanderpol": (REPO / "tests" / "plants" / "vanderpol.toml",
                  {"grid": 21, "hull": "cno", "gamma": 10.0, "phi": 1.6}, None),
    "softspring": (REPO / "tests" / "plants" / "softspring.toml",
                   {"grid": 21, "hull": "cno", "gamma": 10.0, "phi": 1.2}, None),
}


def settings_of(which) -> dict:
    if isinstance(which, dict):
        return dict(which)
    from tpsmc.scenario import load_scenario
    sc = load_scenario(which)
    grid = sc.tp["grid"][0]
    return {"grid": grid, "hull": sc.tp.get("hull", "cno"),
            **{k: sc.pdc[k] for k in ("gamma", "phi", "damping") if k in sc.pdc}}


def hand_figure(name: str, settings: dict):
    from tpsmc.design.decay import max_decay_rate
    from tpsmc.design.tp import tp_transform
    plant = plant_models.get_plant(name)
    model = tp_transform(plant.lpv, plant.lpv_domain, [settings["grid"]] * plant.n_scheduling,
                         hull=settings["hull"], dep=plant.lpv_dep)
    kw = {k: settings.get(k) for k in ("gamma", "phi", "damping")}
    return max_decay_rate(model, **kw).rate, model.n_vertices


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--plants", nargs="*", default=list(CASES))
    args = ap.parse_args(argv)
    from plant_models.embedding import derive_candidates
    from plant_models.plant_file import load_plant_file
    from tpsmc.design.embedding import best_embedding

    t = time.perf_counter()
    import sympy
    print(f"import sympy: {time.perf_counter() - t:.2f} s (once, not in the figures below)")
    rows = []
    for name in args.plants:
        path, which, hand = CASES[name]
        settings = settings_of(which)
        load = best_time(lambda: load_plant_file(path), args.repeat)
        pf = load_plant_file(path)

        def derive():
            sympy.core.cache.clear_cache()
            return derive_candidates(pf)

        derive_s, derivation = best_of(derive, args.repeat)
        grid = settings.pop("grid")
        t = time.perf_counter()
        sel = best_embedding(derivation.candidates, grid, notes=derivation.notes, **settings)
        judge_s = time.perf_counter() - t
        rows.append((name, load, derive_s, judge_s, len(pf.states)))
        print(f"\n{name} ({len(pf.states)} states; grid {grid}, "
              + ", ".join(f"{k} {v}" for k, v in settings.items() if v is not None) + ")")
        print(f"  load {load * 1e3:.1f} ms, derive {derive_s:.2f} s "
              f"({derive_s / load:.0f} x load), judge {judge_s:.1f} s "
              f"({judge_s / derive_s:.1f} x derive), {len(derivation.candidates)} candidates")
        for k, rec in enumerate(sel.to_dict()["candidates"]):
            sched = ", ".join(s["expr"] for s in rec["scheduling"])
            if rec["skipped"]:
                what = f"skipped: {rec['skipped'][:90]}"
            else:
                rate = "infeasible" if rec["rate"] is None else f"{rec['rate']:.4g}"
                what = f"{rec['n_vertices']:3d} vertices, rate {rate}"
            mark = "*" if k == sel.index else " "
            print(f"  {mark} {rec['label']:44s} [{sched}] {what}")
        if hand is not None:
            rate, nv = hand_figure(hand, {"grid": grid, **settings})
            print(f"    hand-written {hand}: {nv} vertices, rate {rate:.4g}; chosen / hand "
                  f"= {sel.figure.rate / rate:.3f}")
    print("\nsummary (s):")
    print(f"{'plant':16s} {'states':>6s} {'load':>7s} {'derive':>7s} {'judge':>7s}")
    for name, load, derive_s, judge_s, n in rows:
        print(f"{name:16s} {n:6d} {load:7.3f} {derive_s:7.2f} {judge_s:7.1f}")


if __name__ == "__main__":
    main()
