"""Benchmark of the TP model transformation (tpsmc.design.tp): hulls judged by the design they
allow, the LP solver behind them, the pipeline's steps, the run-time weights.

Sections (``--section``, default all):

``hulls``
    Per model and hull type: vertices, the weight maxima of the parameter with the most
    functions (mean, min), the largest decay rate ``design_pdc`` accepts
    (:func:`tpsmc.design.decay.max_decay_rate`: decay-rate LMIs, overlapping pairs, Clarabel,
    bisection to ``--tol``), what limits it, and the hull time (best of ``--repeat``;
    ``x snnn``: the ratio to the closed-form SNNN hull of the same run).  TPtool's
    figures beside where its reference hulls are at hand (``TPTOOL_TORA``: its five CNO
    hulls of TORA computed in GNU Octave, bisected the same way, with their hull times;
    not shipped, the rows say so when absent), and its published wing figures (no hull
    data, so no decay rate).  The wing's figures are
    taken in balanced state coordinates (``balance=True``): its entries (~2e3 next to
    1) make Clarabel fail in its own coordinates with every hull.  Models: the paper's
    (27) (two vertices: every normal hull is the same exact one), TORA 23 x 23, the wing
    31 x 31 (tests/test_tp.py).
``objectives``
    Why the default CNO's objective: TORA's and the wing's first parameter under the
    LP objectives the search can use, with the same peak rows (those of the
    sum-of-peaks search): the sum of the peaks (the search's start and fallback), the smallest
    peak (CLOSE's LP), the domain ends pinned to 1 with the smallest other peak, and
    the default (ends pinned, the vertices' distances from the sampled points
    balanced).  Per objective: the maxima, the largest vertex distance (in the
    model's units) and the decay rate.
``lp``
    The hull LPs (HiGHS through highspy, one persistent model per search): time per
    hull and the number of LPs.
``pipeline``
    The time of each pipeline step for growing grids and parameter counts (sample one
    point at a time / vectorized, HOSVD, hull, core; ratio/pt = (hosvd + hull + core) /
    sampling time, target <= 1 for 2-parameter grids up to 100 x 100).
``runtime``
    :meth:`TPModel.vertex_weights` at one point (the controller's per-step cost), and
    its ratio to one ``numpy.dot`` of two 5-vectors in the same run.

BLAS threads: unless OPENBLAS_NUM_THREADS / OMP_NUM_THREADS are set, the script runs
BLAS single-threaded (set before numpy is imported): on a shared 2-core machine
OpenBLAS's threads waiting for a busy core made single 100 x 200 SVDs 10 to 100 times
slower.  ``--blas-threads 0`` keeps the library default.

Run:  python benchmarks/bench_tp.py [--section NAME ...] [--repeat N] [--tol T] [--quick]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import timeit
from pathlib import Path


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

from timing import best_of  # noqa: E402
from tpsmc.design.tp import HULLS, core_tensor, hosvd_lpv, sample_lpv, tp_transform
from tpsmc.design.hulls import hull_transform

ROOT = Path(__file__).resolve().parents[1]
TPTOOL_TORA = ROOT.parent / "shared" / "reference" / "tptool_tora_cno"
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


# ---------------------------------------------------------------------------
# hulls judged by the design figure


def _design_models():
    """(name, lpv, domain, grid, max_decay_rate keywords) of the hull table."""
    sys.path.insert(0, str(ROOT / "tests"))
    from test_tp import WING_DOMAIN, paper27_lpv, tora_lpv, wing_lpv  # the tests' models
    return [("paper27", paper27_lpv, [(-3.0, 3.0)], 101, {}),
            ("tora", tora_lpv, [X3, X4], 23, {}),
            ("wing", wing_lpv, WING_DOMAIN, 31, {"balance": True})]


def _maxima(Us):
    """Mean and min of the weight maxima of the parameter with the most functions."""
    U = max(Us, key=lambda u: u.shape[1])
    mx = U.max(axis=0)
    return float(mx.mean()), float(mx.min())


def _rate(decay, model_or_vertices, tol, **kw):
    r = decay.max_decay_rate(model_or_vertices, tol=tol, start=0.5, **kw)
    return ("infeasible" if r.rate is None else f"{r.rate:.4f}"), r.limit


def _tptool_tora_rows(tol):
    import tpsmc.design.decay as decay
    from tpsmc.design.pdc import overlapping_pairs

    if not TPTOOL_TORA.is_dir():
        return [("TPtool cno", "-", "-", "-", "(reference hulls absent)", "", "79-121 s")]
    rows = []
    for seed in range(5):
        d = TPTOOL_TORA / f"seed{seed}"
        U = [np.loadtxt(d / f"U{k}.csv", delimiter=",") for k in (1, 2)]
        data = np.loadtxt(d / "core.csv", delimiter=",", comments="#")
        S = np.zeros((10, 4, 5))
        for r in data:
            S[(int(r[0]) - 1) * 2 + int(r[1]) - 1] = r[2:].reshape(4, 5)
        info = dict(line.split(" ", 1) for line in (d / "info.txt").read_text().splitlines()
                    if " " in line)
        mean, mn = _maxima(U)
        rate, limit = _rate(decay, (S[:, :, :4], S[:, :, 4:]), tol,
                            pairs=overlapping_pairs(U))
        rows.append((f"TPtool cno s{seed}", 10, f"{mean:.3f}", f"{mn:.3f}", rate, limit,
                     f"{float(info['t_hull']):.0f} s (Octave)"))
    return rows


def bench_hulls(args) -> None:
    import tpsmc.design.decay as decay

    print(f"Hulls judged by the design they allow: largest decay rate design_pdc accepts "
          f"(decay LMIs, overlapping pairs, Clarabel, tol {args.tol:g}); hull time best of "
          f"{args.repeat}")
    head = ("model", "hull", "vertices", "max mean", "max min", "decay rate", "limit",
            "hull time", "x snnn")
    fmt = "{:<8} {:<18} {:>8} {:>8} {:>8} {:>11} {:>9} {:>16} {:>7}"
    print(fmt.format(*head))
    for name, lpv, domain, grid, kw in _design_models():
        samples = sample_lpv(lpv, domain, grid)
        h = hosvd_lpv(samples)
        svs = [raw[:U.shape[1]] for U, raw in zip(h.U, h.raw_singular_values)]
        t_snnn = None
        rows = []
        for hull in ("snnn",) + tuple(x for x in HULLS if x != "snnn"):
            if args.quick and hull not in ("snnn", "cno", "close"):
                continue
            t, _ = best_of(lambda: [hull_transform(U, hull, singular_values=sv)
                                    for U, sv in zip(h.U, svs)], args.repeat)
            t_snnn = t if hull == "snnn" else t_snnn
            m = tp_transform(lpv, domain, grid, hull=hull)
            mean, mn = _maxima(m.U)
            rate, limit = _rate(decay, m, args.tol, **kw)
            print(fmt.format(name, hull, m.n_vertices, f"{mean:.3f}", f"{mn:.3f}", rate, limit,
                             f"{t * 1e3:.2f} ms", f"{t / t_snnn:.1f}"), flush=True)
            if rate != "infeasible":
                rows.append((float(rate), m.n_vertices, hull))
        if rows:    # best_hull's rule over the rows above (cno first on ties)
            top = max(r for r, _, _ in rows)
            order = ("cno",) + tuple(x for x in HULLS if x != "cno")
            near = [r for r in rows if r[0] >= top - args.tol * max(1.0, top)]
            rate, nv, hull = min(near, key=lambda r: (r[1], order.index(r[2])))
            print(fmt.format(name, f'"best" -> {hull}', nv, "", "", f"{rate:.4f}", "", "", ""))
        if name == "tora":
            for row in _tptool_tora_rows(args.tol):
                print(fmt.format(name, *row, "") if len(row) == 7 else row, flush=True)
        if name == "wing":
            print(fmt.format(name, "TPtool cno", 6, "0.855", "0.577", "-", "(no data)",
                             "5.2 s (MATLAB)", ""))


# ---------------------------------------------------------------------------
# the objectives behind the default


def bench_objectives(args) -> None:
    import tpsmc.design.hulls as hulls
    import tpsmc.design.lp as lp
    import tpsmc.design.decay as decay
    import tpsmc.design.tp as tp

    print(f"Objectives of one parameter's hull (the other parameter's two functions are "
          f"exact): maxima, largest vertex distance from the sampled points (model units), "
          f"decay rate (tol {args.tol:g})")
    fmt = "{:<6} {:<44} {:<34} {:>10} {:>11}"
    print(fmt.format("model", "objective", "maxima", "distance", "decay rate"))
    for name, lpv, domain, grid, kw in _design_models():
        if name == "paper27":
            continue
        samples = sample_lpv(lpv, domain, grid)
        h = hosvd_lpv(samples)
        U, sv = h.U[0], h.raw_singular_values[0][:h.U[0].shape[1]]
        Y = hulls._affine_coords(U)
        Z = np.column_stack([np.ones(len(Y)), Y])
        q = Z.shape[1]
        M = np.linalg.lstsq(Z, U, rcond=None)[0] * sv
        W_sum, _, _ = hulls._cno_search(Z, q, hulls._cno_starts(Z, q))
        rows = hulls._peaks(W_sum)
        ends = (0,) + rows[1:-1] + (len(Z) - 1,)
        pin = np.ones(q)
        pin[[0, -1]] = 0.0
        lp_ = lp.HullLP(Z, q)
        cases = [("sum of peaks", W_sum),
                 ("smallest peak (CLOSE's LP)", lp_.max_min_peaks(rows)),
                 ("ends pinned, smallest other peak", lp_.balanced_peaks(ends, pin)),
                 ("ends pinned, distances balanced (default)",
                  hulls.hull_transform(U, "cno", singular_values=sv)[0])]
        W2 = hulls.hull_transform(h.U[1], "cno")[0]
        for label, W in cases:
            W = np.where(W < 0.0, 0.0, W)
            W = W[:, hulls._column_order(W)]
            model = tp.TPModel(domain, grid, [W, W2], core_tensor(samples, [W, W2]),
                               h.singular_values, "cno")
            dist = hulls._vertex_distances(W, Z, M).max()
            rate, _ = _rate(decay, model, args.tol, **kw)
            print(fmt.format(name, label, " ".join(f"{v:.3f}" for v in W.max(axis=0)),
                             f"{dist:.4g}", rate), flush=True)


# ---------------------------------------------------------------------------
# the hull LPs


def bench_lp(args) -> None:
    import tpsmc.design.hulls as hulls
    import tpsmc.design.lp as lp

    print(f"Hull LPs: best of {args.repeat}; ms per hull of the parameter with the most "
          f"functions (LPs solved, each with its constraint-generation rounds, in brackets); "
          f"'peaks': the sum-of-peaks search alone (where the default CNO starts)")

    def peaks(U):
        Z = np.column_stack([np.ones(U.shape[0]), hulls._affine_coords(U)])
        return hulls._cno_search(Z, Z.shape[1], hulls._cno_starts(Z, Z.shape[1]))[0]

    models = [(name, lpv, domain, grid) for name, lpv, domain, grid, _ in _design_models()
              if name != "paper27"]
    models.append(("tora1", MODELS["tora1"][1], MODELS["tora1"][2], 400))
    for name, lpv, domain, grid in models:
        h = hosvd_lpv(sample_lpv(lpv, domain, grid))
        k = int(np.argmax([U.shape[1] for U in h.U]))
        U, sv = h.U[k], h.raw_singular_values[k][:h.U[k].shape[1]]
        cells = []
        for hull in ("peaks", "cno", "close", "irno"):
            def run():
                return peaks(U) if hull == "peaks" else hull_transform(U, hull, singular_values=sv)
            count = _count_lps(lp)
            run()
            n = count.stop()
            t, _ = best_of(run, args.repeat)
            cells.append(f"{hull} {t * 1e3:6.2f} ms ({n:>2} LPs)")
        print(f"{name:<6} {'x'.join(str(U.shape[0]) for U in h.U):>7}  " + "  ".join(cells),
              flush=True)


class _count_lps:
    """Counts _LP._solve calls that reach a solver (constraint-generation rounds)."""

    def __init__(self, lp):
        self.lp, self.n = lp, 0
        self.orig = lp.HullLP._solve

        def wrapped(obj, *a, **kw):
            self.n += 1
            return self.orig(obj, *a, **kw)
        lp.HullLP._solve = wrapped

    def stop(self) -> int:
        self.lp.HullLP._solve = self.orig
        return self.n


# ---------------------------------------------------------------------------
# the pipeline


def run_case(name: str, grid: tuple, hull: str, repeat: int) -> dict:
    point_lpv, vec_lpv, domain = MODELS[name]
    t_pt, X = best_of(lambda: sample_lpv(point_lpv, domain, grid), repeat)
    t_vec, Xv = best_of(lambda: sample_lpv(vec_lpv, domain, grid), repeat)
    assert np.allclose(X, Xv, rtol=1e-13, atol=1e-14)
    t_h, h = best_of(lambda: hosvd_lpv(X), repeat)
    svs = [raw[:U.shape[1]] for U, raw in zip(h.U, h.raw_singular_values)]
    t_hull, Ws = best_of(lambda: [hull_transform(U, hull, singular_values=sv)[0]
                                  for U, sv in zip(h.U, svs)], repeat)
    t_core, _ = best_of(lambda: core_tensor(X, Ws), repeat)
    work = t_h + t_hull + t_core
    return dict(name=name, grid="x".join(map(str, grid)), points=math.prod(grid),
                ranks="x".join(str(W.shape[1]) for W in Ws),
                t_pt=t_pt, t_vec=t_vec, t_h=t_h, t_hull=t_hull, t_core=t_core,
                ratio_pt=work / t_pt, ratio_vec=work / t_vec,
                tight=" ".join(f"{W.max(axis=0).mean():.3f}" for W in Ws))


def bench_pipeline(args) -> None:
    cols = ("model", "grid", "points", "I_k", "sample/pt", "sample/vec", "hosvd", "hull",
            "core", "ratio/pt", "ratio/vec", "mean maxima")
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


# ---------------------------------------------------------------------------
# run-time weights


def bench_runtime(args) -> None:
    sys.path.insert(0, str(ROOT / "tests"))
    from test_tp import paper27_lpv

    a, b = np.ones(5), np.ones(5)
    base = min(timeit.repeat(lambda: np.dot(a, b), number=20000, repeat=5)) / 20000
    print(f"Run-time weights, best of 5 x 2000 calls; baseline: one numpy.dot of two "
          f"5-vectors = {base * 1e6:.2f} us")
    for name, lpv, domain, grid in (("paper27", paper27_lpv, [(-3.0, 3.0)], 101),
                                    ("tora", MODELS["tora"][1], [X3, X4], 23)):
        m = tp_transform(lpv, domain, grid)
        p = np.array([0.3] * len(domain))
        t = min(timeit.repeat(lambda: m.vertex_weights(p), number=2000, repeat=5)) / 2000
        print(f"  {name:<8} vertex_weights ({m.n_vertices} vertices): {t * 1e6:6.2f} us "
              f"= {t / base:5.1f} x baseline")


SECTIONS = {"hulls": bench_hulls, "objectives": bench_objectives, "lp": bench_lp,
            "pipeline": bench_pipeline, "runtime": bench_runtime}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--section", action="append", choices=sorted(SECTIONS),
                    help="sections to run (repeatable; default all)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per timing (best is kept)")
    ap.add_argument("--tol", type=float, default=1e-3, help="decay-rate bisection tolerance")
    ap.add_argument("--hull", default="cno", help="hull of the pipeline section (default cno)")
    ap.add_argument("--quick", action="store_true", help="fewer cases and hulls")
    ap.add_argument("--blas-threads", default=None,
                    help="BLAS threads (default 1 unless set in the environment; 0 = "
                         "library default); read before numpy is imported")
    args = ap.parse_args(argv)

    tp_transform(MODELS["tora"][1], MODELS["tora"][2], 7, hull=args.hull)   # warm-up: imports
    for i, name in enumerate(args.section or list(SECTIONS)):
        if i:
            print()
        SECTIONS[name](args)


if __name__ == "__main__":
    main()
