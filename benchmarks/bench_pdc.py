"""Benchmark of the PDC design (tpsmc.design.pdc.design_pdc) for growing vertex counts.

Vertex sets are random but reproducible (numpy Generator seeded per case): a
controllable pair (A0, B0) with A0 unstable, perturbed per vertex,
``A_i = A0 + 0.1 * N(0, 1)``, ``B_i = B0 + 0.02 * N(0, 1)``, which keeps a common
Lyapunov matrix feasible at the tested decay rate.  All pairs get a pair LMI
(as for plain vertices with ``pairs="overlap"``).  The paper's two-vertex
model (28) is measured first for reference.

For each case it prints the number of LMIs of Theorems 2-3 (X > 0 and
phi^2 I <= X included, as verified), the size of the SDP actually solved (PSD
cones, and the sum of their dimensions; the minimum-effort objective adds one
(n + m) block per vertex), the wall-clock time of design_pdc (cvxpy
compilation, solve, verification), the solve-only wall time (compilation
included), the solver's own time, the worst verified vertex margin and the
certified decay rate.

Run:  python benchmarks/bench_pdc.py [--repeat N] [--max-r R] [--solver NAME]
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from tpsmc.design.pdc import design_pdc


def random_vertices(r: int, n: int, m: int, seed: int):
    rng = np.random.default_rng(seed)
    while True:
        A0 = rng.normal(size=(n, n))
        B0 = rng.normal(size=(n, m))
        ctrb = np.hstack([np.linalg.matrix_power(A0, k) @ B0 for k in range(n)])
        if np.linalg.matrix_rank(ctrb) == n and np.linalg.svd(ctrb, compute_uv=False)[-1] > 0.1:
            break
    A = A0 + 0.1 * rng.normal(size=(r, n, n))
    B = B0 + 0.02 * rng.normal(size=(r, n, m))
    return A, B


def paper_vertices():
    A = np.stack([np.array([[0.0, 1, 0], [0, 0, 1], [a, -1.5, -1]]) for a in (3.0, -3.0)])
    B = np.stack([np.array([[0.0], [0], [3]])] * 2)
    return A, B


def run_case(label, A, B, kw, repeat, solver):
    r, n, _ = A.shape
    m = B.shape[2]
    best = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        d = design_pdc((A, B), solver=solver, **kw)
        total = time.perf_counter() - t0
        if best is None or total < best[0]:
            best = (total, d)
    total, d = best
    n_pair = len(d.pairs)
    # the SDP: X >= s I, r vertex and P pair decay LMIs (n x n), r effort blocks (n + m)
    cones = 1 + 2 * r + n_pair
    rows = n + r * n + n_pair * n + r * (n + m)
    print(f"{label:<12} r={r:>3} n={n} m={m}  LMIs={d.n_lmis:>4} (pairs {n_pair:>4})  "
          f"SDP {cones:>4} cones {rows:>5} rows  design {total * 1e3:7.1f} ms  "
          f"solve {d.solve_time * 1e3:7.1f} ms  "
          f"solver {d.solver_time * 1e3:7.1f} ms  [{d.solver}]  "
          f"decay margin {d.margins['decay_vertex']:.2e}  rate {d.certified_rate:.4f}")
    return total, d


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="best of N runs (default 3)")
    ap.add_argument("--max-r", type=int, default=32, help="largest vertex count (default 32)")
    ap.add_argument("--solver", default=None, help="cvxpy solver (default Clarabel, SCS)")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")

    design_pdc(paper_vertices(), alpha=0.1)          # import and warm-up (not timed)
    print("paper model (28):")
    A, B = paper_vertices()
    for kw in (dict(alpha=0.1, gamma=0.5, phi=0.1), dict(alpha=1.0, gamma=5.0, phi=0.5)):
        run_case(f"alpha={kw['alpha']}", A, B, kw, args.repeat, args.solver)

    print("random vertex sets (alpha = 0.5; decay only, then with gamma = 50, phi = 1):")
    r_values = [r for r in (2, 4, 8, 16, 32) if r <= args.max_r]
    for n, m in ((3, 1), (4, 1), (4, 2)):
        for r in r_values:
            A, B = random_vertices(r, n, m, seed=1000 * n + 10 * m + r)
            for kw in (dict(alpha=0.5), dict(alpha=0.5, gamma=50.0, phi=1.0)):
                label = "decay" if "gamma" not in kw else "decay+input"
                try:
                    run_case(label, A, B, kw, args.repeat, args.solver)
                except ValueError as exc:
                    print(f"{label:<12} r={r:>3} n={n} m={m}  infeasible: {str(exc)[:100]}")


if __name__ == "__main__":
    main()
