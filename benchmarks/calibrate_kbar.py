"""Reproduce the choice of the adaptation rate kbar where the paper gives none.

The paper prints no kbar for Figs 1-4; docs/method.md, section 5 gives the visible k(t):
TPASMC (fig12) k rises from 5 to about 15 over 10 s, TPAISMC (fig34) from 2 to
about 2.016.  For each, this script solves k(10; kbar) = target by the secant
method on full closed-loop runs of the bundled scenario (everything else as in
the TOML file), prints the root and the 2-significant-digit value chosen for
the scenario file, and k(10) at the chosen value.

    python benchmarks/calibrate_kbar.py          # about 20 s
"""

from __future__ import annotations


from tpsmc.scenario import load_scenario

TARGETS = {"fig12": 15.0, "fig34": 2.016}


def k_end(sc, kbar: float) -> float:
    return float(sc.with_overrides({"controller.kbar": kbar}).simulate()["k"][-1])


def calibrate(name: str, target: float, kbar0: float = 1.0, kbar1: float = 2.0,
              rtol: float = 1e-3, max_iter: int = 8) -> float:
    sc = load_scenario(name)
    sc.design()  # carried over by with_overrides
    f0, f1 = k_end(sc, kbar0) - target, k_end(sc, kbar1) - target
    for _ in range(max_iter):
        kbar2 = kbar1 - f1 * (kbar1 - kbar0) / (f1 - f0)
        kbar0, f0 = kbar1, f1
        kbar1, f1 = kbar2, k_end(sc, kbar2) - target
        if abs(kbar1 - kbar0) <= rtol * abs(kbar1):
            break
    return kbar1


def main() -> None:
    for name, target in TARGETS.items():
        root = calibrate(name, target)
        chosen = float(f"{root:.2g}")
        sc = load_scenario(name)
        print(f"{name}: k(10) = {target} at kbar = {root:.5g}; chosen kbar = {chosen:g} "
              f"(k(10) = {k_end(sc, chosen):.6g}); scenario file has kbar = {sc.smc.kbar:g}")


if __name__ == "__main__":
    main()
