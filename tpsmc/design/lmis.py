"""Parallel distributed compensation (PDC) design: the LMIs and their check.

Theorems 2 and 3 of Zhao, Sun, Li (2013), after Tanaka and Wang and TPtool's
``lmi_asym_decay`` / ``lmi_input``.  For a polytopic model
``x' = sum_i w_i(p) (A_i x + B_i u)`` find ``X = X^T > 0`` and ``M_i`` (one per
vertex) such that, with ``L_i(X, M) = X A_i^T + A_i X - M^T B_i^T - B_i M``,

* decay rate ``alpha``, every vertex (strict)::

      L_i(X, M_i) + 2 alpha X < 0

* decay rate ``alpha``, every pair ``i < s`` whose weights overlap (non-strict)::

      L_i(X, M_s) + L_s(X, M_i) + 4 alpha X <= 0

* input constraint (Theorem 3), when ``gamma`` and ``phi`` are given::

      phi^2 I <= X,    [[X, M_i^T], [M_i, gamma^2 I]] >= 0

  (``||u_eq|| <= gamma``), or with a bound per input channel ``gamma_j`` (``|u_eq,j| <=
  gamma_j``, the j-th row ``M_i[j]`` of ``M_i``)::

      phi^2 I <= X,    [[X, M_i[j]^T], [M_i[j], gamma_j^2]] >= 0   (every vertex, channel)

* damping floor ``zeta`` (optional pole region, Chilali and Gahinet 1996): the
  conic sector of half-angle ``theta = arccos(zeta)`` around the negative real
  axis, with ``E = A_i X - B_i M_i`` on every vertex (strict) and
  ``E = (A_i X - B_i M_s + A_s X - B_s M_i) / 2`` on every overlapping pair
  (non-strict)::

      [[sin(theta) (E + E^T),  cos(theta) (E - E^T)],
       [cos(theta) (E^T - E),  sin(theta) (E + E^T)]] < 0

The gains are ``K_i = M_i X^-1`` and the equivalent control is
``u_eq = -(sum_i w_i K_i) x``, so ``V = x^T X^-1 x`` decays at least as
``exp(-2 alpha t)`` and, for ``||x(0)|| <= phi``, ``||u_eq(t)|| <= gamma``.

What the damping floor guarantees
---------------------------------
The sector LMI with ``E = G X`` holds for some ``X > 0`` if and only if every
eigenvalue ``lambda`` of ``G`` lies in the open sector
``Re lambda < 0, |Im lambda| < tan(theta) |Re lambda|``, i.e. has damping
ratio ``> zeta`` (Chilali and Gahinet 1996, LMI regions).  With one common
``X`` for all vertices and pairs it is a *sufficient* condition, more
conservative than the sector alone.  It guarantees:

* every vertex closed-loop matrix ``A_i - B_i K_i`` has its eigenvalues in
  the sector;
* the LMI is affine in ``E``, and the frozen-parameter closed loop
  ``G(p) = sum_i sum_j w_i w_j (A_i - B_i K_j)`` has ``G(p) X`` equal to the
  convex combination ``sum_i w_i^2 E_ii + sum_{i<s} 2 w_i w_s E_is`` of the
  vertex and pair matrices above (non-overlapping pairs have ``w_i w_s = 0``),
  so for every *frozen* ``p`` the eigenvalues of ``G(p)`` lie in the sector
  (the open one: the vertex LMIs are strict and ``sum_i w_i^2 > 0``).  For
  the time-varying LPV system this is a frozen-parameter statement, not a
  bound on the transient: stability and the decay rate come
  from the decay LMIs (the common Lyapunov function), the damping floor only
  shapes the frozen-parameter poles.

The sector LMI is imposed at the slightly smaller half-angle
``theta_d = (1 - DAMPING_MARGIN_REL) theta``.  Because the vertex decay LMI
makes ``E + E^T <= -2 rate X``, the sector LMI at ``theta`` then holds with
margin ``2 rate lambda_min(X) sin(theta - theta_d) / cos(theta_d) > 0``
whatever the solver's accuracy (the same device as the decay margin).

Precision: the sector blocks are real 2n x 2n forms of complex Hermitian
n x n matrices, so every eigenvalue is doubled, and at the optimum the active
ones are doubled zeros.  Clarabel then usually stops at a relative gap of about
1e-7 instead of 1e-8 (status ``optimal_inaccurate``; no solver setting we tried
changes that).  The solution is verified like any other, but the damped gains
are reproducible only to about 1e-5 - 1e-4 (absolute, gains of order 1) under round-off
changes of the vertex matrices, against 1e-6 or better without ``damping``.

The design procedure (objective, margins, solvers, diagnosis) is :mod:`tpsmc.design.pdc`;
this module states the LMIs as one SDP (:func:`lmi_problem`), solves it
(:func:`solve_sdp`) and evaluates every LMI at a solution with numpy
(:func:`verify_pdc`).

Verification
------------
After solving, ``K_i = M_i X^-1`` is recomputed, ``M_i`` is rebuilt as
``K_i X`` and every LMI is evaluated with numpy.  The *margin* of an LMI is
how far it is from being violated, in the LMI's own units (those of ``X``):

* ``X_posdef``: ``lambda_min(X)``; strict, needs ``> tol``;
* ``decay_vertex``: ``-lambda_max(L_i(X, M_i) + 2 alpha X)``; strict, ``> tol``;
* ``decay_pair``: ``-lambda_max(L_i(X, M_s) + L_s(X, M_i) + 4 alpha X)``;
  ``>= -tol``;
* ``damping_vertex``: ``-lambda_max(S_theta(A_i X - B_i M_i))`` (the sector
  block above); strict, ``> tol``;
* ``damping_pair``: ``-lambda_max(S_theta((A_i X - B_i M_s + A_s X - B_s M_i) / 2))``;
  ``>= -tol``;
* ``input_X``: ``lambda_min(X - phi^2 I)``; ``>= -tol``;
* ``input_M``: ``lambda_min([[X, M_i^T], [M_i, gamma^2 I]])`` (per channel:
  ``lambda_min([[X, M_i[j]^T], [M_i[j], gamma_j^2]])``); ``>= -tol``;

so a margin ``>= 0`` always means "satisfied".  ``tol`` is ``VERIFY_RTOL``
times a norm bound of the LMI's terms.  A design that fails verification with
every solver tried raises :class:`~tpsmc.runtime.errors.InfeasibleDesignError`.

References
----------
G. Zhao, K. Sun, H. Li, The Scientific World Journal 2013, 726963, Theorems 2-3.
K. Tanaka, H. O. Wang, *Fuzzy Control Systems Design and Analysis*, Wiley 2001,
chapter 3 (decay rate and input constraint LMIs).
M. Chilali, P. Gahinet, H-infinity design with pole placement constraints: an
LMI approach, IEEE Trans. Automatic Control 41(3), 358-367, 1996 (LMI regions,
the conic sector).
"""

from __future__ import annotations

import math
import time
import warnings

import numpy as np

from ..runtime.errors import DimensionError, DomainError

__all__ = ["verify_pdc", "lmi_problem", "solve_sdp", "certified_rate", "input_gain_bound",
           "check_matrix", "stacked", "INPUT_MARGIN_REL", "VERIFY_RTOL", "SCS_SETTINGS"]

#: Relative tightening of ``phi^2 I <= X`` and ``eta_i <= gamma^2``.
INPUT_MARGIN_REL = 1e-6
#: Verification tolerance, relative to a norm bound of each LMI's terms.  The
#: LMIs are evaluated from the recomputed K and X, so the only error left is
#: floating-point rounding (about ``n * 1e-16`` relative): 1e-10 is generous.
VERIFY_RTOL = 1e-10
#: SCS settings: its default accuracy (1e-4) can return slightly infeasible points.
SCS_SETTINGS = {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 50_000}


_FAMILIES = ("X_posdef", "decay_vertex", "decay_pair", "damping_vertex", "damping_pair",
             "input_X", "input_M")
_STRICT = frozenset({"X_posdef", "decay_vertex", "damping_vertex"})


def check_matrix(name: str, a, shape: tuple | None = None) -> np.ndarray:
    try:
        arr = np.asarray(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise DimensionError(f"{name} must be a numeric array; got {a!r} ({exc})") from None
    if shape is not None and arr.shape != shape:
        raise DimensionError(f"{name} has shape {arr.shape}; expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise DomainError(f"{name} must have finite entries only; got {arr.tolist()}")
    return arr


def stacked(A, B) -> tuple[np.ndarray, np.ndarray]:
    A = check_matrix("A", A)
    if A.ndim != 3 or A.shape[1] != A.shape[2] or A.shape[0] < 1 or A.shape[1] < 1:
        raise DimensionError(
            f"stacked vertex matrices A must have shape (r, n, n) with r, n >= 1; got {A.shape}")
    r, n, _ = A.shape
    B = check_matrix("B", B)
    if B.shape == (r, n):
        B = B[:, :, None]
    if B.ndim != 3 or B.shape[:2] != (r, n) or B.shape[2] < 1:
        raise DimensionError(
            f"stacked vertex matrices B must have shape ({r}, {n}, m) to match A {A.shape}; "
            f"got {B.shape}")
    return A, B


def _sym_basis(n: int) -> np.ndarray:
    """Basis of the symmetric n x n matrices: e_a e_b^T + e_b e_a^T (a < b), e_a e_a^T."""
    idx = [(a, b) for a in range(n) for b in range(a, n)]
    E = np.zeros((len(idx), n, n))
    for k, (a, b) in enumerate(idx):
        E[k, a, b] = E[k, b, a] = 1.0
    return E


def _sector(E: np.ndarray, sin_t: float, cos_t: float) -> np.ndarray:
    """Conic-sector block of Chilali and Gahinet for ``E`` of shape (..., n, n)::

        [[sin_t (E + E^T), cos_t (E - E^T)], [cos_t (E^T - E), sin_t (E + E^T)]]
    """
    Et = np.swapaxes(E, -1, -2)
    sym, skew = sin_t * (E + Et), cos_t * (E - Et)
    return np.concatenate([np.concatenate([sym, skew], axis=-1),
                           np.concatenate([-skew, sym], axis=-1)], axis=-2)


def lmi_problem(A, B, rate: float, pairs, ratio2: float | None, objective: str, sector=None):
    """The normalized SDP (X >= I); ratio2 = (gamma / phi)^2 (the norm form of the input
    constraint), an array of m ``(gamma_j / phi)^2`` (a bound per input channel), or None;
    sector = ``(sin theta_d, cos theta_d)`` of the damping sector, or None.

    The LMIs are affine in ``z = [x, vec M_0, ..., vec M_{r-1}, eta]`` (``x``: the
    coordinates of X in :func:`_sym_basis`).  Their coefficient matrices are
    assembled here with numpy into one sparse matrix, so that cvxpy compiles one
    sparse product per LMI instead of a tree of small matrix products (faster to
    compile, and compilation dominates the solve time).
    Every block is written as ``S_k(z) >= 0`` (the negative-semidefinite decay
    LMIs with their sign flipped).  Returns the problem and ``values()`` ->
    ``(X, M)`` as numpy arrays (None without a solution).
    """
    import cvxpy as cp
    import scipy.sparse as sp

    r, n, _ = A.shape
    m = B.shape[2]
    channels = ratio2 is not None and np.ndim(ratio2) == 1   # a bound per input channel
    n_eta = r * m if channels else r
    EX = _sym_basis(n)                               # (nx, n, n)
    EM = np.eye(m * n).reshape(m * n, m, n)          # (m n, m, n), C order
    nx, nm = len(EX), m * n
    n_var = nx + r * nm + n_eta + (1 if objective == "max" else 0)
    col_x = np.arange(nx)

    def col_m(i):
        return nx + i * nm + np.arange(nm)

    col_eta = nx + r * nm + np.arange(n_eta)

    def vecs(mats):                                  # (k, d, d) -> (d*d, k)
        return mats.reshape(len(mats), -1).T

    # images of the basis: X -> A_i X + X A_i^T, X -> X, M -> B_i M + M^T B_i^T
    GX = [vecs(A[i] @ EX + EX @ A[i].T) for i in range(r)]
    GI = vecs(EX)
    GM = [vecs(B[i] @ EM + np.transpose(B[i] @ EM, (0, 2, 1))) for i in range(r)]

    rows, cols, vals, const, sizes = [], [], [], [], []
    offset = 0

    def add_block(d, parts, g):
        nonlocal offset
        for coef, cidx in parts:
            rr, cc = np.nonzero(coef)
            rows.append(offset + rr)
            cols.append(cidx[cc])
            vals.append(coef[rr, cc])
        const.append(g.reshape(-1))
        sizes.append(d)
        offset += d * d

    lower = 1.0 + INPUT_MARGIN_REL if ratio2 is not None else 1.0
    add_block(n, [(GI, col_x)], -lower * np.eye(n))                     # X - lower I >= 0
    zero_n = np.zeros((n, n))
    for i in range(r):                                                    # -(L_i + 2 rate X)
        add_block(n, [(-(GX[i] + 2.0 * rate * GI), col_x), (GM[i], col_m(i))], zero_n)
    for i, s in pairs:                                                    # -(pair + 4 rate X)
        add_block(n, [(-(GX[i] + GX[s] + 4.0 * rate * GI), col_x),
                      (GM[i], col_m(s)), (GM[s], col_m(i))], zero_n)
    if sector is not None:                                                # -S(A X - B M) >= 0
        SX = [vecs(_sector(A[i] @ EX, *sector)) for i in range(r)]
        SM = [vecs(_sector(B[i] @ EM, *sector)) for i in range(r)]
        zero_2n = np.zeros((2 * n, 2 * n))
        for i in range(r):
            add_block(2 * n, [(-SX[i], col_x), (SM[i], col_m(i))], zero_2n)
        for i, s in pairs:                                                # E = (E_is + E_si) / 2
            add_block(2 * n, [(-0.5 * (SX[i] + SX[s]), col_x),
                              (0.5 * SM[i], col_m(s)), (0.5 * SM[s], col_m(i))], zero_2n)
    if channels:                                  # [[X, M_i[j]^T], [M_i[j], eta_ij]] per channel
        d = n + 1
        big = np.zeros((nx, d, d))
        big[:, :n, :n] = EX
        BX = vecs(big)
        big = np.zeros((1, d, d))
        big[0, n, n] = 1.0
        BE = vecs(big)
        for i in range(r):
            for j in range(m):
                big = np.zeros((nm, d, d))
                big[:, n, :n] = EM[:, j, :]
                big[:, :n, n] = EM[:, j, :]
                add_block(d, [(BX, col_x), (vecs(big), col_m(i)),
                              (BE, col_eta[i * m + j:i * m + j + 1])], np.zeros((d, d)))
    else:
        d = n + m
        big = np.zeros((nx, d, d))
        big[:, :n, :n] = EX
        BX = vecs(big)
        big = np.zeros((nm, d, d))
        big[:, n:, :n] = EM
        big[:, :n, n:] = np.transpose(EM, (0, 2, 1))
        BM = vecs(big)
        big = np.zeros((1, d, d))
        big[0, n:, n:] = np.eye(m)
        BE = vecs(big)
        for i in range(r):                                                # [[X, M^T], [M, eta I]]
            add_block(d, [(BX, col_x), (BM, col_m(i)), (BE, col_eta[i:i + 1])],
                      np.zeros((d, d)))

    F = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(offset, n_var))
    g = np.concatenate(const)
    z = cp.Variable(n_var, name="z")
    cons, o = [], 0
    for d in sizes:
        expr = F[o:o + d * d] @ z + g[o:o + d * d]
        cons.append(cp.reshape(expr, (d, d), order="C") >> 0)
        o += d * d
    eta = z[col_eta[0]:col_eta[-1] + 1]
    if objective == "sum":
        if ratio2 is not None:
            bound = np.tile(np.asarray(ratio2, dtype=float), r) if channels else ratio2
            cons.append(eta <= bound * (1.0 - INPUT_MARGIN_REL))
        obj = cp.Minimize(cp.sum(eta))
    elif channels:  # "max" per channel: the smallest bound in the ratios' proportions
        weight = np.tile(np.asarray(ratio2, dtype=float) / np.max(ratio2), r)  # j fastest
        cons.append(eta <= weight * z[n_var - 1])
        obj = cp.Minimize(z[n_var - 1])
    else:  # "max": the smallest common effort bound, for diagnosis
        cons.append(eta <= z[n_var - 1])
        obj = cp.Minimize(z[n_var - 1])

    def values():
        if z.value is None:
            return None
        zv = np.asarray(z.value, dtype=float)
        X = np.tensordot(zv[:nx], EX, axes=1)
        M = np.stack([zv[col_m(i)].reshape(m, n) for i in range(r)])
        return X, M

    return cp.Problem(obj, cons), values


def solve_sdp(problem, name: str) -> tuple[str, float, str]:
    """Solve; returns (status, seconds, error message or '').

    cvxpy's "Solution may be inaccurate" warning is silenced: the status is
    returned ("optimal_inaccurate") and every solution is verified afterwards,
    which is what decides.  (Clarabel stops just short of its 1e-8 gap
    tolerance on some damping-sector problems, whose 2n x 2n blocks have
    doubled eigenvalues.)
    """
    import cvxpy as cp

    opts = dict(SCS_SETTINGS) if name == "SCS" else {}
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Solution may be inaccurate",
                                    category=UserWarning)
            problem.solve(solver=name, **opts)
    except cp.error.SolverError as exc:
        return "solver_error", time.perf_counter() - t0, str(exc)
    return str(problem.status), time.perf_counter() - t0, ""


# ---------------------------------------------------------------------------
# verification


def _lmax(S) -> float:
    return float(np.linalg.eigvalsh(0.5 * (S + S.T))[-1])


def _lmin(S) -> float:
    return float(np.linalg.eigvalsh(0.5 * (S + S.T))[0])


def verify_pdc(A, B, K, X, *, alpha: float, gamma=None, phi=None, pairs=(),
               damping=None) -> tuple:
    """Evaluate every LMI of docs/method.md, section 3 at ``(X, M_i = K_i X)``.

    Parameters
    ----------
    A : 3D array, shape (r, n, n)
    B : 3D array, shape (r, n, m)
    K : 3D array, shape (r, m, n)
    X : 2D array, shape (n, n)
    alpha, phi : float
    gamma : float or sequence of m floats
        The norm form ``||u_eq|| <= gamma``, or a bound per input channel
        ``|u_eq,j| <= gamma_j`` (``input_M`` then has one LMI per vertex and channel).
    pairs : sequence of (int, int)
    damping : float, optional
        Damping floor zeta in (0, 1): also evaluate the sector LMIs of
        half-angle ``arccos(zeta)`` (families ``damping_vertex``, ``damping_pair``).

    Returns
    -------
    margins : dict
        Worst margin per family (``>= 0`` satisfied; see the module docstring).
    details : list of dict
        ``{"family", "index", "margin", "tol"}`` per LMI.
    failed : list of str
        Families with an LMI outside its tolerance (strict ones need
        ``margin > tol``, the others ``margin >= -tol``).
    """
    A, B = stacked(A, B)
    r, n, _ = A.shape
    m = B.shape[2]
    K = check_matrix("K", K, (r, m, n))
    X = check_matrix("X", X, (n, n))
    if (gamma is None) != (phi is None):
        raise DomainError(f"give both gamma and phi or neither; got gamma={gamma!r}, phi={phi!r}")
    X = 0.5 * (X + X.T)
    M = K @ X
    nX = np.linalg.norm(X, 2)
    nA = [np.linalg.norm(a, 2) for a in A]
    nBM = [[np.linalg.norm(B[i], 2) * np.linalg.norm(M[j], 2) for j in range(len(A))]
           for i in range(len(A))]
    details = []

    def add(family, index, margin, scale):
        details.append({"family": family, "index": tuple(index), "margin": float(margin),
                        "tol": float(VERIFY_RTOL * scale)})

    def L(i, j):
        E = A[i] @ X - B[i] @ M[j]
        return E + E.T

    def E(i, j):
        return A[i] @ X - B[i] @ M[j]

    add("X_posdef", (), _lmin(X), nX)
    for i in range(len(A)):
        add("decay_vertex", (i,), -_lmax(L(i, i) + 2 * alpha * X),
            2 * nX * (nA[i] + alpha) + 2 * nBM[i][i])
    for i, s in pairs:
        add("decay_pair", (i, s), -_lmax(L(i, s) + L(s, i) + 4 * alpha * X),
            2 * nX * (nA[i] + nA[s] + 2 * alpha) + 2 * (nBM[i][s] + nBM[s][i]))
    if damping is not None:
        theta = math.acos(damping)
        st, ct = math.sin(theta), math.cos(theta)
        for i in range(len(A)):
            add("damping_vertex", (i,), -_lmax(_sector(E(i, i), st, ct)),
                2 * (st + ct) * (nX * nA[i] + nBM[i][i]))
        for i, s in pairs:
            add("damping_pair", (i, s), -_lmax(_sector(0.5 * (E(i, s) + E(s, i)), st, ct)),
                (st + ct) * (nX * (nA[i] + nA[s]) + nBM[i][s] + nBM[s][i]))
    if gamma is not None:
        add("input_X", (), _lmin(X - phi ** 2 * np.eye(n)), max(nX, phi ** 2))
        if np.ndim(gamma) == 0:
            for i in range(len(A)):
                blk = np.block([[X, M[i].T], [M[i], gamma ** 2 * np.eye(m)]])
                add("input_M", (i,), _lmin(blk), max(nX, gamma ** 2) + np.linalg.norm(M[i], 2))
        else:
            for i in range(len(A)):
                for j, g in enumerate(gamma):
                    row = M[i][j:j + 1]
                    blk = np.block([[X, row.T], [row, np.array([[g ** 2]])]])
                    add("input_M", (i, j), _lmin(blk), max(nX, g ** 2) + np.linalg.norm(row))
    margins, failed = {}, []
    for fam in _FAMILIES:
        recs = [d for d in details if d["family"] == fam]
        if not recs:
            continue
        margins[fam] = min(d["margin"] for d in recs)
        if fam in _STRICT:
            bad = any(d["margin"] <= d["tol"] for d in recs)
        else:
            bad = any(d["margin"] < -d["tol"] for d in recs)
        if bad:
            failed.append(fam)
    return margins, details, failed


def certified_rate(A, B, K, X, pairs) -> float:
    """Largest alpha with every decay LMI satisfied at (X, K)."""
    Xh = np.linalg.cholesky(0.5 * (X + X.T))
    Xhi = np.linalg.inv(Xh)
    M = K @ X

    def L(i, j):
        E = A[i] @ X - B[i] @ M[j]
        return E + E.T

    def rate(S, c):  # S + c alpha X <= 0  <=>  alpha <= -lmax(Xh^-1 S Xh^-T) / c
        return -_lmax(Xhi @ S @ Xhi.T) / c

    rates = [rate(L(i, i), 2.0) for i in range(len(A))]
    rates += [rate(L(i, s) + L(s, i), 4.0) for i, s in pairs]
    return float(min(rates))


def input_gain_bound(K, X) -> float:
    lmin = _lmin(X)
    return float(max(math.sqrt(max(_lmax(k @ X @ k.T), 0.0) / lmin) for k in K))
