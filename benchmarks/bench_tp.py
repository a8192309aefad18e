"""Benchmark of the TP model transformation (tpsmc.tp) for growing grids and parameter counts.

For each case it prints the time of each pipeline step, best of ``--repeat`` runs:

* ``sample/pt``  -- :func:`sample_lpv` with an LPV function written the plain way,
  one point at a time (``math`` functions; a vectorized call is tried and fails);
* ``sample/vec`` -- the same model written with numpy, sampled in one vectorized call;
* ``hosvd``, ``hull``, ``core`` -- :func:`hosvd_lpv`, :func:`hull_transform` on every
  parameter and :func:`core_tensor`;
* ``ratio/pt``, ``ratio/vec`` -- (hosvd + hull + core) / sampling time.  The target is
  ratio/pt <= 1 for 2-parameter grids up to 100 x 100 with up to 5 weighting
  functions per parameter;
* the hull's tightness (mean of each parameter's weight maxima).

Models: ``tora1`` (TORA with x4 = 0.3 fixed: one parameter, 5 weighting functions),
``tora`` (p = (x3, x4), ranks 5 x 2), ``tora3`` (TORA with the input gain scaled by
(1 + 0.5 p3): ranks 5 x 2 x 2).  The first LP solve of a process pays scipy's import
(about half a second); a warm-up run keeps it out of the figures.

BLAS threads: unless OPENBLAS_NUM_THREADS / OMP_NUM_THREADS are set, the script runs
BLAS single-threaded (set before numpy is imported).  Every matrix here is small;
on a shared 2-core machine OpenBLAS's threads waiting for a busy core made single
100 x 200 SVDs 10 to 100 times slower, and the figures measured the neighbours
instead of the algorithm.  Pass ``--blas-threads 0`` to keep the library default.

Run:  python benchmarks/bench_tp.py [--repeat N] [--hull NAME] [--quick] [--blas-threads K]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time


def _blas_threads_from_argv(argv) -> str | None:
    for i, a in enumerate(argv):
        if a == "--blas-threads" and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith("--blas-threads="):
            return a.split("=", 1)[1]
    return None


_THREADS = _blas_threads_from_argv(sys.argv[1:])
if _THREADS is None and not ("OPENBLAS_NUM_THREADS" in os.environ or "OMP_NUM_THREADS" in os.environ):
    _THREADS = "1"
if _THREADS not in (None, "0"):
    os.environ["OPENBLAS_NUM_THREADS"] = _THREADS
    os.environ["OMP_NUM_THREADS"] = _THREADS

import numpy as np  # noqa: E402  (after the thread setting)

from tpsmc.tp import core_tensor, hosvd_lpv, hull_transform, sample_lpv, tp_transform  # noqa: E402

EPS = 0.2
X3 = (-math.pi / 4, math.pi / 4)
X4 = (-0.5, 0.5)
P3 = (-1.0, 1.0)


def _tora_point(x3: float, x4: float, g: float = 1.0) -> np.ndarray:
    c, s = math.cos(x3), math.sin(x3)
    d = 1.0 - EPS * EPS * c * c
    return np.array([
        [0.0, 1.0, 0.0, 0.0, 0.0],
        [-1.0 / d, 0.0, 0.0, EPS * x4 * s / d, -g * EPS * c / d],
        [0.0, 0.0, 0.0, 1.0, 0.0],
        [EPS * c / d, 0.0, 0.0, -EPS * EPS * x4 * c * s / d, g / d],
    ])


def _tora_vec(x3, x4, g=1.0):
    c, s = np.cos(x3), np.sin(x3)
    d = 1.0 - EPS ** 2 * c ** 2
    S = np.zeros((x3.shape[0], 4, 5))
    S[:, 0, 1] = 1.0
    S[:, 2, 3] = 1.0
    S[:, 1, 0] = -1.0 / d
    S[:, 1, 3] = EPS * x4 * s / d
    S[:, 1, 4] = -g * EPS * c / d
    S[:, 3, 0] = EPS * c / d
    S[:, 3, 3] = -EPS ** 2 * x4 * c * s / d
    S[:, 3, 4] = g / d
    return S


def _vectorized(f, N):
    """lpv(p) for p (N,) -> (n, n+m) and p (K, N) -> (K, n, n+m)."""
    def lpv(p):
        p = np.asarray(p, dtype=float)
        S = f(p.reshape(-1, N))
        return S[0] if p.ndim == 1 else S
    return lpv


MODELS = {
    # name: (per-point lpv, vectorized lpv, domain)
    "tora1": (lambda p: _tora_point(p[0], 0.3),
              _vectorized(lambda P: _tora_vec(P[:, 0], np.full(P.shape[0], 0.3)), 1), [X3]),
    "tora": (lambda p: _tora_point(p[0], p[1]),
             _vectorized(lambda P: _tora_vec(P[:, 0], P[:, 1]), 2), [X3, X4]),
    "tora3": (lambda p: _tora_point(p[0], p[1], 1.0 + 0.5 * p[2]),
              _vectorized(lambda P: _tora_vec(P[:, 0], P[:, 1], 1.0 + 0.5 * P[:, 2]), 3),
              [X3, X4, P3]),
}

CASES = [("tora1", (100,)), ("tora1", (1000,)), ("tora1", (10000,)),
         ("tora", (25, 25)), ("tora", (50, 50)), ("tora", (100, 100)),
         ("tora3", (10, 10, 10)), ("tora3", (20, 20, 20)), ("tora3", (30, 30, 30))]
QUICK = [("tora1", (100,)), ("tora", (25, 25)), ("tora", (100, 100)), ("tora3", (10, 10, 10))]


def best_of(fn, repeat: int):
    best, out = math.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def run_case(name: str, grid: tuple, hull: str, repeat: int) -> dict:
    point_lpv, vec_lpv, domain = MODELS[name]
    t_pt, X = best_of(lambda: sample_lpv(point_lpv, domain, grid), repeat)
    t_vec, Xv = best_of(lambda: sample_lpv(vec_lpv, domain, grid), repeat)
    assert np.allclose(X, Xv, rtol=1e-13, atol=1e-14)
    t_h, h = best_of(lambda: hosvd_lpv(X), repeat)
    t_hull, Ws = best_of(lambda: [hull_transform(U, hull)[0] for U in h.U], repeat)
    t_core, _ = best_of(lambda: core_tensor(X, Ws), repeat)
    work = t_h + t_hull + t_core
    return dict(name=name, grid="x".join(map(str, grid)), points=math.prod(grid),
                ranks="x".join(str(W.shape[1]) for W in Ws),
                t_pt=t_pt, t_vec=t_vec, t_h=t_h, t_hull=t_hull, t_core=t_core,
                ratio_pt=work / t_pt, ratio_vec=work / t_vec,
                tight=" ".join(f"{W.max(axis=0).mean():.3f}" for W in Ws))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=3, help="runs per step (best is kept)")
    ap.add_argument("--hull", default="cno", help="hull type (default cno)")
    ap.add_argument("--quick", action="store_true", help="a few cases only")
    ap.add_argument("--blas-threads", default=None,
                    help="BLAS threads (default 1 unless set in the environment; 0 = "
                         "library default); read before numpy is imported")
    args = ap.parse_args(argv)

    tp_transform(MODELS["tora"][1], MODELS["tora"][2], 7, hull=args.hull)   # warm-up: imports
    cols = ("model", "grid", "points", "I_k", "sample/pt", "sample/vec", "hosvd", "hull",
            "core", "ratio/pt", "ratio/vec", "tightness")
    threads = os.environ.get("OPENBLAS_NUM_THREADS", "library default")
    print(f"TP transformation, hull = {args.hull!r}, best of {args.repeat}, BLAS threads: "
          f"{threads}; times in ms")
    print("{:<6} {:>8} {:>7} {:>6} {:>10} {:>10} {:>8} {:>8} {:>7} {:>8} {:>9}  {}".format(*cols))
    for name, grid in (QUICK if args.quick else CASES):
        r = run_case(name, grid, args.hull, args.repeat)
        print(f"{r['name']:<6} {r['grid']:>8} {r['points']:>7} {r['ranks']:>6} "
              f"{1e3 * r['t_pt']:>10.1f} {1e3 * r['t_vec']:>10.2f} {1e3 * r['t_h']:>8.2f} "
              f"{1e3 * r['t_hull']:>8.2f} {1e3 * r['t_core']:>7.2f} {r['ratio_pt']:>8.3f} "
              f"{r['ratio_vec']:>9.2f}  {r['tight']}", flush=True)


if __name__ == "__main__":
    main()
