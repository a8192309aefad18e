"""Linear programs of the hull manipulation (:mod:`tpsmc.design.hulls`).

The CNO, CLOSE and IRNO hulls of :func:`tpsmc.design.hulls.hull_transform` solve small
linear programs over the weight matrices ``W = Z Theta`` (``Z = [1, Y]``, the
weight points in affine coordinates; SN and NN are linear constraints on
``Theta``).  :class:`HullLP` states them, one method per objective, and generates
the NN rows lazily; they are solved by HiGHS through its own Python API
(``highspy``), on one persistent model per search (:class:`_HighsModel`) whose
costs, bounds and peak rows change between solves, so each LP starts from the
previous basis (``benchmarks/bench_tp.py --section lp`` prints the time per hull).

HiGHS is run single-threaded, without presolve and with feasibility tolerances of
1e-10; the same LPs in the same order give the same solution bits.

This module imports neither :mod:`tpsmc.design.hulls` nor :mod:`tpsmc.design.tp`.
"""

from __future__ import annotations

import os
import sys

import numpy as np

__all__ = ["HullLP"]

_QUIET = False          # the first HiGHS instance of the process has been made


def _new_highs():
    """A silent ``highspy.Highs``.

    HiGHS prints its banner when the first instance of a process is constructed,
    before any option can be set; that one construction runs with file
    descriptor 1 pointed at the null device (where that is possible).
    """
    global _QUIET
    import highspy

    if _QUIET:
        h = highspy.Highs()
    else:
        try:
            sys.stdout.flush()
            saved, null = os.dup(1), os.open(os.devnull, os.O_WRONLY)
        except (OSError, ValueError, AttributeError):
            h = highspy.Highs()
        else:
            try:
                os.dup2(null, 1)
                h = highspy.Highs()
            finally:
                os.dup2(saved, 1)
                os.close(saved)
                os.close(null)
        _QUIET = True
    h.setOptionValue("output_flag", False)
    return h


def _repair_nn(W: np.ndarray) -> np.ndarray:
    """Shrink towards the uniform weights just enough to remove LP round-off
    negatives (a linear map that keeps SN)."""
    m = float(W.min())
    if m < 0.0:
        r = W.shape[1]
        a = 1.0 / (1.0 - r * m)
        W = a * W + (1.0 - a) / r
    return W



class _HighsModel:
    """One persistent HiGHS LP over ``x = [theta_1, ..., theta_q, tau]``.

    Rows: the SN equalities ``sum_j theta_j = e1`` (dd rows), one peak row per
    function ``lb_j <= Z[t_j] theta_j + a_j tau <= ub_j`` (q rows) and, per active
    grid row ``i``, the NN rows ``Z_i theta_j >= 0`` (and with ``upper`` also
    ``Z_i theta_j - tau <= 0``).  Between solves only costs, bounds, the peak rows'
    coefficients and new NN rows change, so HiGHS starts from the previous basis.
    ``tau`` is the objective's auxiliary variable (a smallest peak, a largest
    deficit, a common maximum), fixed at 0 when unused.
    """

    def __init__(self, Z: np.ndarray, q: int, upper: bool = False):
        import highspy

        self.hs = highspy
        self.Z, self.q, self.upper = Z, q, upper
        g, dd = Z.shape
        self.dd = dd
        self.nth = q * dd
        self.inf = highspy.kHighsInf
        h = _new_highs()
        for key, val in (("presolve", "off"), ("threads", 1),
                         ("primal_feasibility_tolerance", 1e-10),
                         ("dual_feasibility_tolerance", 1e-10)):
            h.setOptionValue(key, val)
        n = self.nth + 1
        h.addVars(n, np.full(n, -self.inf), np.full(n, self.inf))
        # SN rows
        idx = np.concatenate([np.arange(k, self.nth, dd) for k in range(dd)]).astype(np.int32)
        starts = np.arange(0, dd * q, q, dtype=np.int32)
        e1 = np.zeros(dd)
        e1[0] = 1.0
        h.addRows(dd, e1, e1, dd * q, starts, idx, np.ones(dd * q))
        # peak rows, coefficients filled by set_targets
        idx = np.concatenate([np.r_[np.arange(j * dd, (j + 1) * dd), self.nth]
                              for j in range(q)]).astype(np.int32)
        starts = np.arange(0, q * (dd + 1), dd + 1, dtype=np.int32)
        h.addRows(q, np.full(q, -self.inf), np.full(q, self.inf), q * (dd + 1), starts, idx,
                  np.zeros(q * (dd + 1)))
        self.h = h
        self.targets = None
        self.a = np.zeros(q)
        self.rows = np.zeros(0, dtype=np.intp)      # grid rows with NN rows, in order

    def add_rows(self, rows) -> None:
        """NN rows (and upper rows) for the grid rows not yet in the model."""
        have = set(self.rows.tolist())
        rows = np.asarray([i for i in rows if i not in have], dtype=np.intp)
        if rows.size == 0:
            return
        Z, q, dd = self.Z, self.q, self.dd
        k = rows.size * q
        idx = np.concatenate([np.arange(j * dd, (j + 1) * dd) for i in rows for j in range(q)])
        val = np.concatenate([Z[i] for i in rows for j in range(q)])
        starts = np.arange(0, k * dd, dd, dtype=np.int32)
        self.h.addRows(k, np.zeros(k), np.full(k, self.inf), k * dd, starts,
                       idx.astype(np.int32), val)
        if self.upper:
            idx2 = np.concatenate([np.r_[np.arange(j * dd, (j + 1) * dd), self.nth]
                                   for i in rows for j in range(q)])
            val2 = np.concatenate([np.r_[Z[i], -1.0] for i in rows for j in range(q)])
            starts2 = np.arange(0, k * (dd + 1), dd + 1, dtype=np.int32)
            self.h.addRows(k, np.full(k, -self.inf), np.zeros(k), k * (dd + 1), starts2,
                           idx2.astype(np.int32), val2)
        self.rows = np.concatenate([self.rows, rows])

    def set_peaks(self, targets, a, lb, ub) -> None:
        """Peak rows ``lb_j <= Z[t_j] theta_j + a_j tau <= ub_j``."""
        h, dd = self.h, self.dd
        for j, t in enumerate(targets):
            if self.targets is None or self.targets[j] != t:
                for k in range(dd):
                    h.changeCoeff(dd + j, j * dd + k, float(self.Z[t, k]))
            if self.a[j] != a[j]:
                h.changeCoeff(dd + j, self.nth, float(a[j]))
        self.targets = tuple(targets)
        self.a = np.array(a, dtype=float)
        rows = np.arange(dd, dd + self.q, dtype=np.int32)
        h.changeRowsBounds(self.q, rows, np.asarray(lb, dtype=float), np.asarray(ub, dtype=float))

    def solve(self, cost: np.ndarray, tau_bounds: tuple) -> np.ndarray | None:
        """Minimize ``cost @ x`` with ``tau`` in ``tau_bounds``: x, or None when
        HiGHS does not report an optimum."""
        h = self.h
        n = self.nth + 1
        h.changeColsCost(n, np.arange(n, dtype=np.int32), cost)
        h.changeColBounds(self.nth, float(tau_bounds[0]), float(tau_bounds[1]))
        h.run()
        if h.getModelStatus() != self.hs.HighsModelStatus.kOptimal:
            return None
        return np.array(h.getSolution().col_value)


class HullLP:
    """Linear programs over weight matrices W = Z Theta, Z = [1, Y] (g, dd).

    ``Theta`` (dd, q) has columns summing to e1 (so W is SN) and ``Z Theta >= 0``
    (NN).  The per-row constraints are generated lazily: each LP is solved with the
    rows of an active set (an even subsample, the extreme rows of each coordinate
    and every row some earlier LP violated), then checked on all rows; violated
    rows (the 8 worst per column) join the set and the LP is solved again.  The
    relaxation's optimum that satisfies every row is the full LP's optimum.  The
    set is shared by all LPs of one search, so later LPs start with the rows that
    mattered before.  Results are cached per objective and targets.
    """

    _VIOLATION = 1e-11

    def __init__(self, Z: np.ndarray, q: int, seed_rows=()):
        self.Z = Z
        self.q = q
        g, dd = Z.shape
        self.g, self.dd = g, dd
        self.b_eq = np.zeros(dd)
        self.b_eq[0] = 1.0
        base = set(int(i) for i in seed_rows)
        base.update(int(i) for i in np.linspace(0, g - 1, min(g, 64)).round())
        base.update(int(i) for i in np.argmin(Z[:, 1:], axis=0))
        base.update(int(i) for i in np.argmax(Z[:, 1:], axis=0))
        self.active = np.array(sorted(base), dtype=np.intp)
        self.cache: dict = {}
        self.coef = np.ones(q)      # deficit weights of the "minimax" LPs
        self.models: dict = {}      # the HiGHS models: "main", "equal"

    def _solve(self, kind: str, targets: tuple, level: float = 0.0):
        """Solve one LP with constraint generation; returns (W, x) or None.

        ``x = [theta_1, ..., theta_q, tau]``.  Kinds: ``"sum"`` (maximize the sum of
        the peaks ``W[t_j, j]``), ``"maxmin1"`` (maximize the smallest peak tau),
        ``"maxmin2"`` (the sum with every peak >= level), ``"minimax"`` (minimize
        tau with ``W[t_j, j] + coef_j tau >= 1``), ``"minimax2"`` (the sum with
        those rows and tau <= level), ``"equal"`` (maximize tau with W <= tau
        everywhere and ``W[t_j, j] == tau``).
        """
        Z, q, dd = self.Z, self.q, self.dd
        nth = q * dd
        for _ in range(200):
            x = self._highspy(kind, targets, level)
            if x is None:
                return None
            Th = x[:nth].reshape(q, dd).T
            Th = Th - (Th.sum(axis=1) - self.b_eq)[:, None] / q    # SN to round-off
            x = np.concatenate([Th.T.reshape(-1), x[nth:]])
            W = Z @ Th
            viol = -W
            if kind == "equal":
                viol = np.maximum(viol, W - x[-1])
            worst = viol.max(axis=1)
            worst[self.active] = -np.inf
            if not np.any(worst > self._VIOLATION):
                return W, x
            add = set()
            for j in range(q):
                col = np.where(worst > self._VIOLATION, viol[:, j], -np.inf)
                top = np.argsort(-col, kind="stable")[:8]
                add.update(int(i) for i in top if col[i] > self._VIOLATION)
            self.active = np.union1d(self.active, np.array(sorted(add), dtype=np.intp))
        return None

    def _highspy(self, kind, targets, level):
        """One LP of :meth:`_solve` on the active rows, by the persistent HiGHS model."""
        name = "equal" if kind == "equal" else "main"
        mdl = self.models.get(name)
        if mdl is None:
            mdl = self.models[name] = _HighsModel(self.Z, self.q, upper=(name == "equal"))
        mdl.add_rows(self.active)
        q, nth, dd = self.q, self.q * self.dd, self.dd
        inf = mdl.inf
        peak_cost = np.zeros(nth + 1)
        for j, t in enumerate(targets):
            peak_cost[j * dd:(j + 1) * dd] = -self.Z[t]
        if kind == "sum":
            mdl.set_peaks(targets, np.zeros(q), np.full(q, -inf), np.full(q, inf))
            return mdl.solve(peak_cost, (0.0, 0.0))
        if kind == "maxmin2":
            mdl.set_peaks(targets, np.zeros(q), np.full(q, level), np.full(q, inf))
            return mdl.solve(peak_cost, (0.0, 0.0))
        cost = np.zeros(nth + 1)
        cost[-1] = -1.0
        if kind == "maxmin1":
            mdl.set_peaks(targets, -np.ones(q), np.zeros(q), np.full(q, inf))
            return mdl.solve(cost, (-inf, inf))
        if kind == "equal":
            mdl.set_peaks(targets, -np.ones(q), np.zeros(q), np.zeros(q))
            return mdl.solve(cost, (-inf, inf))
        if kind == "minimax":       # minimize rho: W[t_j, j] + c_j rho >= 1
            cost[-1] = 1.0
            mdl.set_peaks(targets, self.coef, np.ones(q), np.full(q, inf))
            return mdl.solve(cost, (0.0, inf))
        if kind == "minimax2":      # then the largest sum with rho <= level
            mdl.set_peaks(targets, self.coef, np.ones(q), np.full(q, inf))
            return mdl.solve(peak_cost, (0.0, level))
        raise ValueError(kind)

    def sum_of_peaks(self, targets: tuple) -> np.ndarray | None:
        """Maximize sum_j W[targets[j], j]."""
        key = ("sum", targets)
        if key not in self.cache:
            r = self._solve("sum", targets)
            self.cache[key] = None if r is None else _repair_nn(r[0])
        return self.cache[key]

    def max_min_peaks(self, targets: tuple) -> np.ndarray | None:
        """Maximize min_j W[targets[j], j], then (keeping it) sum_j W[targets[j], j]."""
        key = ("maxmin", targets)
        if key not in self.cache:
            W = None
            r = self._solve("maxmin1", targets)
            if r is not None:
                r2 = self._solve("maxmin2", targets, level=r[1][-1] - 1e-9)
                W = _repair_nn((r2 if r2 is not None else r)[0])
            self.cache[key] = W
        return self.cache[key]

    def floored_sum_of_peaks(self, targets: tuple, frac: float) -> np.ndarray | None:
        """Maximize sum_j W[targets[j], j] with every W[targets[j], j] >= frac *
        (the largest possible smallest one): keeps every function alive."""
        key = ("floor", targets, frac)
        if key not in self.cache:
            W = None
            r = self._solve("maxmin1", targets)
            if r is not None:
                r2 = self._solve("maxmin2", targets, level=frac * r[1][-1])
                if r2 is not None:
                    W = _repair_nn(r2[0])
            self.cache[key] = W
        return self.cache[key]

    def balanced_peaks(self, targets: tuple, coef) -> np.ndarray | None:
        """Minimize rho with ``W[targets[j], j] >= 1 - coef[j] rho`` (``coef[j] = 0``:
        function j is 1 at its target), then, keeping rho, maximize the sum of the
        peaks: the largest ``(1 - W[t_j, j]) / coef[j]`` as small as possible."""
        coef = tuple(float(c) for c in coef)
        key = ("balanced", targets, coef)
        if key not in self.cache:
            self.coef = np.array(coef)
            W = None
            r = self._solve("minimax", targets)
            if r is not None:
                rho = float(r[1][-1])
                r2 = self._solve("minimax2", targets, level=rho * (1.0 + 1e-9) + 1e-12)
                W = _repair_nn((r2 if r2 is not None else r)[0])
            self.cache[key] = W
        return self.cache[key]

    def equal_peaks(self, targets: tuple) -> np.ndarray | None:
        """Maximize mu with W[:, j] <= mu everywhere and W[targets[j], j] == mu."""
        key = ("equal", targets)
        if key not in self.cache:
            r = self._solve("equal", targets)
            self.cache[key] = None if r is None else _repair_nn(r[0])
        return self.cache[key]
