"""Build time of the native FMUs per platform.

For fig34 (design computed once, not timed), FMI 2.0 and FMI 3.0: the seconds the
compiler ran per platform for the controller and the plant together
(``BuildResult.compile_seconds``: gcc for x86_64-linux, zig cc for the others), and
the wall time of the whole build.  Each build runs ``--repeat`` times (default 2; the
first zig run of a target also fills zig's cache) and the minimum is printed.

    python benchmarks/bench_build.py [--repeat N]
"""

import argparse
import tempfile
import time

from tpsmc.export import toolchain
from tpsmc.export.native import build_native
from tpsmc.scenario import load_scenario


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    if not toolchain.cross_available():
        print(f"only {toolchain.HOST_PLATFORM}: {toolchain.CROSS_INSTALL_HINT}")
    sc = load_scenario("fig34")
    design = sc.design()
    print(f"{'FMI':>4} {'platform':<16} {'compile s (both FMUs)':>22}")
    for version in (2, 3):
        best, wall = {}, float("inf")
        for _ in range(args.repeat):
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                res = build_native(sc, tmp, design=design, fmi_version=version,
                                   platforms="all" if toolchain.cross_available() else None)
                wall = min(wall, time.perf_counter() - t0)
            for plat, s in res.compile_seconds.items():
                best[plat] = min(best.get(plat, float("inf")), s)
        for plat, s in best.items():
            print(f"{version:>4} {plat:<16} {s:>22.2f}")
        extra = sum(s for p, s in best.items() if p != toolchain.HOST_PLATFORM)
        print(f"{version:>4} {'(whole build)':<16} {wall:>22.2f}   extra platforms: "
              f"{extra:.2f} s for {len(best) - 1}")


if __name__ == "__main__":
    main()
