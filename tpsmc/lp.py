"""Linear programs of the hull manipulation (:mod:`tpsmc.tp`).

The CNO, CLOSE and IRNO hulls of :func:`tpsmc.tp.hull_transform` solve small
linear programs over the weight matrices ``W = Z Theta`` (``Z = [1, Y]``, the
weight points in affine coordinates): :class:`_LP` builds them with lazily
generated constraint rows.  The sum-of-peaks LPs go to a dense simplex method
written in numpy (:func:`_vertex_lp`), accepted only when it certifies a unique
optimum; the other LPs, and any the simplex declines, go to HiGHS through
``scipy.optimize.linprog`` (imported on use).

This module does not import :mod:`tpsmc.tp`.
"""

from __future__ import annotations

import math

import numpy as np


def _repair_nn(W: np.ndarray) -> np.ndarray:
    """Shrink towards the uniform weights just enough to remove LP round-off
    negatives (a linear map that keeps SN)."""
    m = float(W.min())
    if m < 0.0:
        r = W.shape[1]
        a = 1.0 / (1.0 - r * m)
        W = a * W + (1.0 - a) / r
    return W


# smallest simplex multiplier (relative to the largest) that certifies a unique optimum:
# far above HiGHS's dual feasibility tolerance (1e-10), so HiGHS, run on the same LP,
# cannot stop at another vertex
_VLP_UNIQUE = 1e-7
# largest constraint violation (relative to the rows' scale) of an accepted vertex
_VLP_FEAS = 1e-12


def _ratio_test(slack: np.ndarray, Ad: np.ndarray, tol: np.ndarray, inb: np.ndarray,
                ratio: np.ndarray):
    """The first row a move along a direction hits: ``(row, step length >= 0)``.

    ``Ad`` is the rate at which each row's ``A_i x`` grows along the direction;
    rows with ``Ad <= tol`` (parallel or receding) and the rows in the basis
    (``inb``) cannot block.  Ties go to the first row.  None: nothing blocks
    (unbounded along the direction).  ``ratio`` is scratch space of length m.
    """
    ok = Ad > tol
    ok[inb] = False
    ratio.fill(np.inf)
    np.divide(slack, Ad, out=ratio, where=ok)
    i = int(np.argmin(ratio))
    if not ok[i]:
        return None
    return i, max(float(ratio[i]), 0.0)


def _vertex_lp(c: np.ndarray, A: np.ndarray, b: np.ndarray, x0: np.ndarray,
               basis=None, max_pivots: int | None = None):
    """Maximize ``c @ x`` subject to ``A @ x <= b`` (a bounded polytope): a dense
    simplex method on the constraint rows, in numpy, for LPs too small for
    linprog's fixed cost (about 1.4 ms a call).

    ``basis`` (n row indices) is a warm start: when its vertex is feasible the
    primal simplex starts there; when it is not but its multipliers are
    non-negative (the previous optimum, after rows were added or with the same
    objective), the dual simplex restores feasibility first.  Else the start is
    the strictly feasible point ``x0``, moved to a vertex one active row at a time
    along the objective projected on the active rows' null space (the objective
    never decreases).  Pivot rules: most negative multiplier / most violated row,
    first on ties; ratio tests by the smallest ratio, first on ties: the path is
    deterministic.

    Returns ``(x, basis)`` only when the optimum is certified unique: every
    multiplier of the final basis is positive (at least ``_VLP_UNIQUE`` of the
    largest), so no other feasible point reaches the optimum and any exact LP
    solver returns the same x up to round-off; x is recomputed from the basis rows
    by one solve.  Otherwise (an optimum that is not unique, cycling, round-off
    trouble) it returns None and the caller solves the LP another way.
    """
    m, n = A.shape
    if m < n:
        return None
    thr = 1e-9 * np.sqrt(np.einsum("ij,ij->i", A, A))    # |A_i d| below: parallel
    scale = max(1.0, float(np.abs(b).max()))
    feas = _VLP_FEAS * scale
    pivots = max_pivots if max_pivots is not None else 10 * n + 50
    Binv = x = None
    if basis is not None and len(basis) == n:
        basis = [int(i) for i in basis]
        try:
            Binv = np.linalg.inv(A[basis])
        except np.linalg.LinAlgError:
            Binv = None
        if Binv is not None:
            x = Binv @ b[basis]
            lam = c @ Binv
            if float(lam.min()) < -1e-12 * max(1.0, float(np.abs(lam).max())):
                if float((A @ x - b).max()) > feas:
                    Binv = None              # neither primal nor dual feasible: cold
            else:                            # dual simplex to a feasible vertex
                rk = np.empty(n)
                for _ in range(pivots):
                    viol = A @ x
                    viol -= b
                    i = int(np.argmax(viol))
                    if viol[i] <= feas:
                        break
                    alpha = A[i] @ Binv          # A_i in the basis rows
                    ok = alpha > 1e-9 * float(alpha.max())
                    rk.fill(np.inf)
                    np.divide(lam, alpha, out=rk, where=ok)
                    k = int(np.argmin(rk))
                    if not ok[k]:
                        return None
                    x -= (viol[i] / alpha[k]) * Binv[:, k]
                    z = alpha / alpha[k]
                    z[k] -= 1.0 / alpha[k]       # (alpha - e_k) / alpha_k
                    lam -= lam[k] * z
                    Binv -= np.outer(Binv[:, k], z)
                    basis[k] = i
                else:
                    return None
    inb = np.zeros(m, dtype=bool)
    ratio = np.empty(m)
    if Binv is None:                         # cold start: crash from x0 to a vertex
        x = np.array(x0, dtype=float)
        slack = b - A @ x
        basis = []
        Q = np.zeros((n, n))
        d = np.array(c, dtype=float)         # c projected on the active rows' null space
        cn = math.sqrt(float(c @ c))
        for s in range(n):
            dn = math.sqrt(float(d @ d))
            if dn <= 1e-9 * cn or cn == 0.0:     # c is (nearly) spanned: any free direction
                Qs = Q[:, :s]
                R = np.eye(n) - Qs @ Qs.T
                d = R[:, int(np.argmax(np.einsum("ij,ij->j", R, R)))]
                dn = math.sqrt(float(d @ d))
            Ad = A @ d
            step = _ratio_test(slack, Ad, thr * dn, inb, ratio)
            if step is None:
                return None
            i, t = step
            x += t * d
            slack -= t * Ad
            Qs = Q[:, :s]
            a = A[i]
            v = a - Qs @ (Qs.T @ a)
            v -= Qs @ (Qs.T @ v)
            v /= math.sqrt(float(v @ v))
            Q[:, s] = v
            d -= (v @ d) * v
            basis.append(i)
            inb[i] = True
        try:
            Binv = np.linalg.inv(A[basis])
        except np.linalg.LinAlgError:
            return None
    else:
        slack = b - A @ x
        inb[basis] = True
    for _ in range(pivots):                  # primal simplex
        lam = c @ Binv
        k = int(np.argmin(lam))
        if lam[k] >= -1e-12 * max(1.0, float(np.abs(lam).max())):
            break
        u = Binv[:, k].copy()                # the step is -t u: off row k, inwards
        Ad = A @ u
        Ad *= -1.0
        step = _ratio_test(slack, Ad, thr * math.sqrt(float(u @ u)), inb, ratio)
        if step is None:
            return None
        i, t = step
        x -= t * u
        slack -= t * Ad
        z = A[i] @ Binv
        z[k] -= 1.0
        Binv -= np.outer(u, z / (-Ad[i]))
        inb[basis[k]] = False
        inb[i] = True
        basis[k] = i
    else:
        return None
    B = A[basis]
    try:
        x = np.linalg.solve(B, b[basis])
        lam = np.linalg.solve(B.T, c)
    except np.linalg.LinAlgError:
        return None
    if not float(lam.min()) > _VLP_UNIQUE * float(np.abs(lam).max()):
        return None
    if float((A @ x - b).max()) > feas:
        return None
    return x, basis


_BACKEND = "simplex"      # "simplex" (own dense simplex + linprog) or "highspy" (one HiGHS model)


class _HighsModel:
    """One persistent HiGHS LP over ``x = [theta_1, ..., theta_q, tau]``.

    Rows: the SN equalities ``sum_j theta_j = e1`` (dd rows), one peak row per
    function ``Z[t_j] theta_j + a_j tau >= lb_j`` (q rows) and, per active grid row
    ``i``, the NN rows ``Z_i theta_j >= 0`` (and with ``upper`` also
    ``Z_i theta_j - tau <= 0``).  Between solves only costs, bounds, the peak rows'
    coefficients and new NN rows change, so HiGHS starts from the previous basis.
    """

    def __init__(self, Z: np.ndarray, q: int, upper: bool = False):
        import highspy

        self.hs = highspy
        self.Z, self.q, self.upper = Z, q, upper
        g, dd = Z.shape
        self.dd = dd
        self.nth = q * dd
        self.inf = highspy.kHighsInf
        h = highspy.Highs()
        for key, val in (("output_flag", False), ("presolve", "off"), ("threads", 1),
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
        rows = np.asarray([i for i in rows if i not in set(self.rows.tolist())], dtype=np.intp)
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
        h = self.h
        n = self.nth + 1
        h.changeColsCost(n, np.arange(n, dtype=np.int32), cost)
        h.changeColBounds(self.nth, float(tau_bounds[0]), float(tau_bounds[1]))
        h.run()
        if h.getModelStatus() != self.hs.HighsModelStatus.kOptimal:
            return None
        return np.array(h.getSolution().col_value)


class _LP:
    """Linear programs over weight matrices W = Z Theta, Z = [1, Y] (g, dd).

    ``Theta`` (dd, q) has columns summing to e1 (so W is SN) and ``Z Theta >= 0``
    (NN).  The per-row constraints are generated lazily: each LP is solved with the
    rows of an active set (an even subsample, the extreme rows of each coordinate
    and every row some earlier LP violated), then checked on all rows; violated
    rows (the 8 worst per column) join the set and the LP is solved again.  The
    relaxation's optimum that satisfies every row is the full LP's optimum.  The
    set is shared by all LPs of one search, so later LPs start with the rows that
    mattered before.  Sum-of-peaks LPs go to :func:`_vertex_lp` first (warm started
    from the previous optimum's rows), HiGHS when it cannot certify the optimum.
    """

    _VIOLATION = 1e-11

    def __init__(self, Z: np.ndarray, q: int, seed_rows=()):
        self.Z = Z
        self.q = q
        g, dd = Z.shape
        self.g, self.dd = g, dd
        self.A_eq = np.kron(np.ones((1, q)), np.eye(dd))
        self.b_eq = np.zeros(dd)
        self.b_eq[0] = 1.0
        base = set(int(i) for i in seed_rows)
        base.update(int(i) for i in np.linspace(0, g - 1, min(g, 64)).round())
        base.update(int(i) for i in np.argmin(Z[:, 1:], axis=0))
        base.update(int(i) for i in np.argmax(Z[:, 1:], axis=0))
        self.active = np.array(sorted(base), dtype=np.intp)
        self.cache: dict = {}
        self.basis = None           # the last own-solver optimum: ((j, grid row), ...)
        self.rows = None            # (active rows, A, b) of the own solver's LP
        self.models: dict = {}      # highspy models: "main", "equal"

    @staticmethod
    def _linprog(c, A_ub, b_ub, A_eq, b_eq):
        from scipy.optimize import linprog

        res = linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=(None, None),
                      method="highs",
                      options={"primal_feasibility_tolerance": 1e-10,
                               "dual_feasibility_tolerance": 1e-10})
        return res.x if res.status == 0 else None

    def _sum_vertex(self, targets: tuple) -> np.ndarray | None:
        """The sum-of-peaks LP on the active rows by :func:`_vertex_lp`: x laid out as
        for HiGHS, or None when that solver cannot certify a unique optimum.

        Variables theta_1..theta_{q-1} (theta_q = e1 - their sum, so SN holds
        exactly); rows -Z_i theta_j <= 0 (j < q) and sum_j Z_i theta_j <= Z_i e1 (NN of
        function q).  Started from the previous optimum's rows when they are all
        active (every sum LP of a search shares the polytope; after rows were added
        the dual simplex repairs it), else from the rows W[t_k, j] = 0 (k != j) of
        the target points (dual feasible: the dual simplex), else from uniform
        weights.  A unique optimum is the one HiGHS finds, to round-off; a 25-row,
        5-function LP drops from ~2.5 ms (mostly linprog's fixed cost) to ~0.3-1 ms.
        """
        q, dd = self.q, self.dd
        na = self.active.size
        if self.rows is None or self.rows[0] != na:     # the active set only grows
            Za = self.Z[self.active]
            A = np.zeros((na * q, dd * (q - 1)))
            for j in range(q - 1):
                A[j * na:(j + 1) * na, j * dd:(j + 1) * dd] = -Za
            A[(q - 1) * na:] = np.tile(Za, (1, q - 1))
            b = np.zeros(na * q)
            b[(q - 1) * na:] = Za[:, 0]
            self.rows = (na, A, b)
        _, A, b = self.rows
        zt = self.Z[list(targets)]
        c = (zt[:-1] - zt[-1]).reshape(-1)
        e1 = np.zeros(dd)
        e1[0] = 1.0
        x0 = np.tile(e1 / q, q - 1)
        start = None
        if self.basis is not None:
            pos = np.searchsorted(self.active, [gi for _, gi in self.basis])
            pos = np.minimum(pos, na - 1)
            if all(self.active[p] == gi for p, (_, gi) in zip(pos, self.basis)):
                start = [j * na + int(p) for p, (j, _) in zip(pos, self.basis)]
        if start is None and dd == q:
            # W[t_k, j] = 0 for k != j (the simplex of the target points): the
            # objective is q minus the sum of these entries, so every multiplier is 1
            # and the dual simplex can start there
            pos = np.minimum(np.searchsorted(self.active, targets), na - 1)
            if np.array_equal(self.active[pos], targets):
                start = [j * na + int(pos[k]) for j in range(q) for k in range(q) if k != j]
        r = _vertex_lp(c, A, b, x0, basis=start)
        if r is None:
            return None
        x, basis = r
        self.basis = tuple((i // na, int(self.active[i % na])) for i in basis)
        th = x.reshape(q - 1, dd)
        return np.concatenate([th.reshape(-1), e1 - th.sum(axis=0)])

    def _solve(self, kind: str, targets: tuple, level: float = 0.0):
        """Solve one LP with constraint generation; returns (W, x) or None."""
        Z, q, dd = self.Z, self.q, self.dd
        nth = q * dd
        extra = 0 if kind in ("sum", "maxmin2") else 1      # t or mu
        peaks = np.zeros((q, nth + extra))
        for j, t in enumerate(targets):
            peaks[j, j * dd:(j + 1) * dd] = Z[t]
        c = np.zeros(nth + extra)
        if kind == "minimax":
            c[-1] = 1.0
        elif extra:
            c[-1] = -1.0
        else:
            c[:nth] = -peaks.sum(axis=0)[:nth]
        A_eq = np.hstack([self.A_eq, np.zeros((dd, extra))])
        b_eq = self.b_eq
        for _ in range(200):
            if _BACKEND == "highspy":
                x = self._highspy(kind, targets, level)
                if x is not None and not extra:
                    x = x[:nth]
            else:
                x = self._sum_vertex(targets) if kind == "sum" else None
                if x is None:
                    x = self._highs(kind, targets, level, peaks, c, A_eq, b_eq)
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
        """One LP of :meth:`_solve` on the active rows by the persistent HiGHS model."""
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

    def _highs(self, kind, targets, level, peaks, c, A_eq, b_eq):
        """One LP of :meth:`_solve` on the active rows by HiGHS: x or None."""
        from scipy import sparse

        Z, q = self.Z, self.q
        extra = 0 if kind in ("sum", "maxmin2") else 1
        if kind == "minimax2":
            c = np.concatenate([-peaks.sum(axis=0)[:-1], [0.0]])
        Za = Z[self.active]
        na = Za.shape[0]
        nn = sparse.block_diag([-Za] * q, format="csr")
        if extra:
            nn = sparse.hstack([nn, sparse.csr_matrix((na * q, 1))], format="csr")
        blocks, rhs = [nn], [np.zeros(na * q)]
        if kind == "maxmin1":        # t - W[t_j, j] <= 0
            rows = -peaks.copy()
            rows[:, -1] = 1.0
            blocks.append(sparse.csr_matrix(rows))
            rhs.append(np.zeros(q))
        elif kind == "maxmin2":      # W[t_j, j] >= level
            blocks.append(sparse.csr_matrix(-peaks))
            rhs.append(np.full(q, -level))
        elif kind in ("minimax", "minimax2"):     # W[t_j, j] + c_j rho >= 1, rho >= 0
            rows = -peaks.copy()
            rows[:, -1] = -self.coef
            bound = np.zeros((1, peaks.shape[1]))
            bound[0, -1] = -1.0
            blocks += [sparse.csr_matrix(rows), sparse.csr_matrix(bound)]
            rhs += [-np.ones(q), np.zeros(1)]
            if kind == "minimax2":
                cap = np.zeros((1, peaks.shape[1]))
                cap[0, -1] = 1.0
                blocks.append(sparse.csr_matrix(cap))
                rhs.append(np.full(1, level))
        elif kind == "equal":        # W <= mu on the active rows, W[t_j, j] == mu
            up = sparse.hstack([sparse.block_diag([Za] * q),
                                sparse.csr_matrix(-np.ones((na * q, 1)))], format="csr")
            blocks.append(up)
            rhs.append(np.zeros(na * q))
        A_ub = sparse.vstack(blocks, format="csr")
        b_ub = np.concatenate(rhs)
        Ae, be = A_eq, b_eq
        if kind == "equal":
            rows = peaks.copy()
            rows[:, -1] = -1.0
            Ae, be = np.vstack([A_eq, rows]), np.concatenate([b_eq, np.zeros(q)])
        return self._linprog(c, A_ub, b_ub, Ae, be)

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
