"""Convergence of the closed loop in the communication step h (table of docs/reproduction.md).

For each paper scenario, runs h = 2e-3, 1e-3 and 5e-4 against h = 2.5e-4 over the
scenario's horizon and prints the largest differences at the common sample times
(states, sigma, k) and the RMS difference of u, as a markdown table.  About 40 s.

    python benchmarks/convergence.py
"""

from __future__ import annotations

import math

import numpy as np

from tpsmc.scenario import PAPER_SCENARIOS, load_scenario

H_REF = 2.5e-4


def differences(fine, coarse) -> tuple[float, float, float, float]:
    m = round(coarse.meta["h"] / fine.meta["h"])
    f, c = fine.table[::m], coarse.table
    assert np.allclose(f["time"], c["time"], rtol=0, atol=1e-12)
    dx = float(np.abs(fine.states()[::m] - coarse.states()).max())
    ds = float(np.abs(f["sigma"] - c["sigma"]).max())
    dk = float(np.abs(f["k"] - c["k"]).max())
    du = math.sqrt(float(np.mean((f["u"] - c["u"]) ** 2)))
    return dx, ds, dk, du


def main() -> None:
    print("| scenario | h | max abs dx | max abs dsigma | max abs dk | rms du |")
    print("|---|---|---|---|---|---|")
    for name in PAPER_SCENARIOS:
        sc = load_scenario(name)
        sc.design()
        ref = sc.simulate(h=H_REF)
        for h in (2e-3, 1e-3, 5e-4):
            d = differences(ref, sc.simulate(h=h))
            print(f"| {name} | {h:g} | " + " | ".join(f"{v:.2g}" for v in d) + " |")


if __name__ == "__main__":
    main()
