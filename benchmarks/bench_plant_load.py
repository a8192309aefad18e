"""Load time of the plant files: parsing, the numeric check of the LPV form, the SymPy proof.

    python benchmarks/bench_plant_load.py [--repeat 5]

For each bundled plant file and ``tests/plants/*.toml`` it prints, best of ``--repeat``
runs each (SymPy's cache cleared before every run, as in a fresh process), the
milliseconds of

* ``parse``: the text read and checked without the LPV check (the baseline),
* ``numeric``: with the numeric comparison of [lpv] and [equations]
  (``plant_models.plant_file._check_lpv`` without the proof),
* ``full``: with the SymPy proof as well (what every load does),

the ratios numeric / parse and full / parse, and how the form was checked.  The
machine is shared: the figures are wall time.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import plant_models
from plant_models import plant_file
from timing import best_time

REPO = Path(__file__).resolve().parent.parent


def plant_files() -> list[Path]:
    bundled = [Path(plant_models.__file__).parent / "plants" / f"{n}.toml"
               for n in plant_models.bundled_plants()]
    tests = [p for p in sorted((REPO / "tests" / "plants").glob("*.toml"))
             if not p.stem.endswith("_scenario")]
    return bundled + tests


def measure(text: str, repeat: int) -> dict:
    import sympy

    check, proof = plant_file._check_lpv, plant_file._symbolic_proof

    def load():
        sympy.core.cache.clear_cache()
        return plant_file.parse_plant_text(text, "bench")

    out = {}
    try:
        plant_file._check_lpv = lambda pf: ""
        out["parse"] = best_time(load, repeat)
        plant_file._check_lpv = check
        plant_file._symbolic_proof = lambda pf: (False, "")
        out["numeric"] = best_time(load, repeat)
    finally:
        plant_file._check_lpv, plant_file._symbolic_proof = check, proof
    out["full"] = best_time(load, repeat)
    out["how"] = load().symbolic
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    plant_file.parse_plant_text(plant_files()[0].read_text(), "warm")  # imports, SymPy
    print(f"best of {args.repeat}, ms; CHECK_POINTS = {plant_file.CHECK_POINTS}")
    print(f"{'plant':10s} {'parse':>7s} {'numeric':>8s} {'full':>7s} {'num/parse':>10s} "
          f"{'full/parse':>11s}  checked")
    for path in plant_files():
        m = measure(path.read_text(encoding="utf-8"), args.repeat)
        print(f"{path.stem:10s} {m['parse'] * 1e3:7.1f} {m['numeric'] * 1e3:8.1f} "
              f"{m['full'] * 1e3:7.1f} {m['numeric'] / m['parse']:10.1f} "
              f"{m['full'] / m['parse']:11.1f}  {m['how']}")


if __name__ == "__main__":
    main()
