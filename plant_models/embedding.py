"""Quasi-LPV forms derived from a plant file's equations: the candidates.

A plant file with ``[region]`` and no ``[lpv]`` has its form derived here.  The
nominal equations are split as ``dx/dt = f0(x) + g(x) u``
(:func:`plant_models.nominal.nominal_split`, which checks that the input enters
affinely, that ``f0(0) = 0`` and that the nominal plant does not depend on the time),
``B(x) = g(x)``, and ``A(x)`` with ``A(x) x = f0(x)`` is built in several exact ways
(:func:`derive_candidates`):

* **ftc**: the fundamental-theorem-of-calculus embedding ``A(x) = integral over lambda
  in [0, 1] of df0/dx(lambda x)``: symbolic (SymPy's ``integrate``, each term of each
  entry, within :data:`INTEGRATE_TIME_LIMIT`) where the integral has a closed form
  that is finite all over the region (``sin`` gives ``sinc``), checked against the
  quadrature at points of the region, at its axes and near the origin; else an
  ``[lpv]`` entry ``{ integral = "..." }`` computed by Gauss-Legendre quadrature
  (:func:`plant_models.ftc.segment_mean`, to 1e-12 relative) at the sample points.
* **terms**: each equation expanded into terms (SymPy ``expand``), and each term that
  vanishes at the origin placed in a column of its own choice: a polynomial factor
  ``x_j`` pulled out (``x4**2*sin(x3) = (x4*sin(x3)) x4``), a factor ``sin(c x_j)``
  written ``c sinc(c x_j) x_j``, or the term's own FTC embedding; the terms that do not
  vanish at the origin (``cos(x1) - 1`` is two) keep their FTC embedding together.
  The combinations are enumerated best first (the options of each term ordered by the
  states they bring in), at most :data:`MAX_FORMS`, ranked by the scheduling
  variables they need, and the first :data:`MAX_TERM_FORMS` are built.

Each form is then scheduled two ways:

* **state**: the scheduling variables are the states on which ``A`` or ``B`` really
  depend (checked numerically, so a state that cancels stays out), their domains the
  region's bounds;
* **factor**: every entry written ``a + c phi(x)`` (``a``, ``c`` free of the states) and
  each distinct ``phi`` (up to a constant factor) a scheduling variable ``p = phi(x)``
  (``x1**2``, ``sinc(x1)``), its domain the range of ``phi`` over the region (sampled
  at corners, axes and random points and refined by a bounded local search); only for
  forms whose entries are all closed, and only where it differs from the state
  scheduling.

Every candidate is an ordinary plant file (:func:`derived_plant_data`, then
:func:`plant_models.plant_file.parse_plant`): checked like a hand-written one (the form
equals the equations at up to 1000 points), its scheduling ``p(x)`` printed into the
generated Python and C by the same printers as any other expression (SymPy's results
are turned into expression trees, :func:`plant_models.expressions.from_sympy`).  Which
one a design uses is chosen by the design it allows
(:func:`tpsmc.design.embedding.best_embedding`).

Without SymPy only the ftc form is built (its entries numeric where they are not
constant).  The work is bounded: expansions are estimated before they are made
(:func:`plant_models.expressions.expansion_size`), each integral and simplification
has a time limit, and no new form is started after :data:`DERIVE_TIME_LIMIT` seconds.
"""

from __future__ import annotations

import copy
import heapq
import math
import time
from dataclasses import dataclass, field

import numpy as np

from . import expressions as ex
from .ftc import segment_mean
from .nominal import region_points
from .plant_file import SYMPY_MAX_TERMS, Entry, PlantFile, PlantFileError, parse_plant
from .time_limit import OutOfTime, within

__all__ = ["Candidate", "Derivation", "derive_candidates", "derived_plant_data",
           "plant_file_text", "region_only",
           "MAX_FORMS", "MAX_TERM_FORMS", "MAX_CANDIDATES", "INTEGRATE_TIME_LIMIT",
           "SIMPLIFY_TIME_LIMIT", "DERIVE_TIME_LIMIT", "VERIFY_RTOL"]

#: Term-wise combinations enumerated, best first.
MAX_FORMS = 256
#: Term-wise forms built (the best-ranked of the enumerated ones).
MAX_TERM_FORMS = 12
#: Candidates (forms times schedulings) returned.
MAX_CANDIDATES = 24
#: Seconds SymPy's ``integrate`` may take on one entry (or one term of it).  A bound, not
#: a budget: what is attempted at all is decided by the integrand's shape (no
#: ``integrate`` on trigonometric denominators), and the integrals attempted take well
#: under a second, so the forms do not depend on the machine's load.
INTEGRATE_TIME_LIMIT = 5.0
#: Seconds one other SymPy step may take (an expansion, a cancellation).
SIMPLIFY_TIME_LIMIT = 5.0
#: Seconds after which no new form is started (a bound on a large plant's work).
DERIVE_TIME_LIMIT = 30.0
#: A closed-form integral must equal its quadrature to this, relative to the
#: integrand's magnitude, at every check point.
VERIFY_RTOL = 1e-10


@dataclass(frozen=True, eq=False)
class Candidate:
    """One derived quasi-LPV form of a plant: a checked plant file.

    Attributes
    ----------
    label : str
        ``"ftc/state"``, ``"terms(x2: x1, x4; x4: x1, x4)/factor"``: the form (ftc or
        the column of each term that has a choice: a state pulled out, ``sin x3`` for
        the sinc factor, ``ftc``) and the scheduling (``state`` or ``factor``).
    form, scheduling_mode : str
        ``"ftc"`` or ``"terms"``; ``"state"`` or ``"factor"``.
    choices : tuple of dict
        Per term that had a choice: ``equation``, ``term`` and ``column`` (what was
        chosen).
    plant_file : PlantFile
        The derived plant file (with ``[[scheduling]]`` and ``[lpv]``), checked.
    """

    label: str
    form: str
    scheduling_mode: str
    choices: tuple
    plant_file: PlantFile = field(repr=False)

    @property
    def lpv(self):
        return self.plant_file.lpv

    @property
    def domain(self) -> tuple:
        return tuple(s.domain for s in self.plant_file.scheduling)

    @property
    def dep(self) -> np.ndarray:
        return self.plant_file.lpv_dep()

    def to_dict(self) -> dict:
        """JSON-able: the label, the scheduling variables (name, expression, domain), the
        form as written in the derived file, the choices and how the form was checked."""
        d = self.plant_file.definition
        return {"label": self.label, "form": self.form, "scheduling_mode": self.scheduling_mode,
                "scheduling": [{"name": s["name"], "expr": s["expr"], "domain": s["domain"]}
                               for s in d["scheduling"]],
                "lpv": copy.deepcopy(d["lpv"]), "choices": [dict(c) for c in self.choices],
                "check": self.plant_file.symbolic}


@dataclass(frozen=True, eq=False)
class Derivation:
    """What :func:`derive_candidates` built: the candidates, in the order built (the ftc
    form first), notes on what was not built and why, and the seconds it took."""

    candidates: tuple
    notes: tuple
    seconds: float


# ---------------------------------------------------------------------------
# the context: names, values, points


class _Context:
    def __init__(self, pf: PlantFile, sympy):
        self.pf = pf
        self.sp = sympy
        self.states = tuple(pf.states)
        self.n = len(self.states)
        self.nominal = pf.nominal_values()
        self.region = np.asarray(pf.region, dtype=float)
        rng = np.random.default_rng(20130726)
        X = region_points(pf.region, rng, 200)
        # the removable singularities of a closed form: points with states at 0, and near 0
        zeroed = [np.where(np.arange(self.n) == j, 0.0, X[1:40]) for j in range(self.n)]
        scaled = [X[1:40] * s for s in (1e-2, 1e-4, 1e-6)]
        self.X = np.concatenate([X] + zeroed + scaled)
        self.env = {nm: self.X[:, j] for j, nm in enumerate(self.states)}
        self.env.update(self.nominal)
        if sympy is not None:
            self.sym = {nm: sympy.Symbol(nm, real=True)
                        for nm in (*self.states, *pf.parameter_names)}
            self.state_syms = tuple(self.sym[s] for s in self.states)
            self.lam = sympy.Dummy("lam", positive=True)
        self._integrals: dict = {}
        self.B = list(pf.g)
        if sympy is not None:  # g as SymPy writes it: -eps*cos(x3)/(...), not -(eps*...)
            try:
                self.B = [self.tree(self.sympy_of(b)) for b in pf.g]
            except ex.ExpressionError:
                pass

    def values(self, tree) -> np.ndarray:
        return np.broadcast_to(np.asarray(ex.evaluate(tree, self.env), dtype=float),
                               (len(self.X),)).copy()

    def mean_values(self, integrand) -> np.ndarray:
        """``integral of integrand(lambda x)`` at the points (the states scaled)."""
        states = self.states
        fixed = self.nominal

        def h(Y):
            env = {nm: Y[:, j] for j, nm in enumerate(states)}
            env.update(fixed)
            return np.broadcast_to(np.asarray(ex.evaluate(integrand, env), dtype=float),
                                   (Y.shape[0],))
        return segment_mean(h, self.X, what=ex.to_text(integrand)[:60])

    def entry_values(self, entry) -> np.ndarray:
        closed, integrand = entry
        v = self.values(closed)
        return v if integrand is None else v + self.mean_values(integrand)

    def tree(self, expr):
        return ex.from_sympy(expr, {s: s.name for s in self.sym.values()})

    def sympy_of(self, tree):
        return ex.to_sympy(tree, self.sym, sinc_function=True)


def _zero():
    return ex.Num(0.0)


# ---------------------------------------------------------------------------
# closed forms of the FTC integrals


def _closed_integral(ctx: _Context, D):
    """The closed form of ``integral over lambda in [0, 1] of D(lambda x)`` as a tree,
    checked against the quadrature at the context's points; None when SymPy finds none
    in time, or none that is finite and equal everywhere."""
    key = D
    if key in ctx._integrals:
        return ctx._integrals[key]
    sp = ctx.sp
    lam = ctx.lam
    scaled = D.subs({s: lam * s for s in ctx.state_syms}, simultaneous=True)
    result = None
    try:
        integrable = _integrable(sp, scaled, lam)
    except Exception:  # noqa: BLE001 - SymPy cannot tell: the quadrature stands
        integrable = False
    if integrable:
        try:
            r = within(INTEGRATE_TIME_LIMIT,
                       lambda: sp.integrate(scaled, (lam, 0, 1), conds="none"))
        except OutOfTime:
            sp.core.cache.clear_cache()
            r = None
        except Exception:  # noqa: BLE001 - no closed form: the quadrature stands
            r = None
        if r is not None and not r.has(sp.Integral) and not r.has(lam):
            result = _verified(ctx, D, r)
    ctx._integrals[key] = result
    return result


def _integrable(sp, e, lam) -> bool:
    """Whether SymPy's ``integrate`` is worth trying on ``e`` (in ``lam``): every function
    of ``lam`` has an argument linear in it, and ``lam`` enters a denominator at most as
    a polynomial (rational functions in trigonometric denominators are left to the
    quadrature: SymPy takes long on them, if it finds anything)."""
    for f in e.atoms(sp.Function):
        if f.has(lam) and not all(sp.Poly(a, lam).degree() <= 1 for a in f.args
                                  if a.has(lam) and a.is_polynomial(lam)):
            return False
        if f.has(lam) and any(a.has(lam) and not a.is_polynomial(lam) for a in f.args):
            return False
    for term in sp.Add.make_args(sp.expand(e) if e.count_ops() < 200 else e):
        den = sp.denom(term)
        if den.has(lam) and not den.is_polynomial(lam):
            return False
    return True


def _verified(ctx: _Context, D, r):
    """The tree of ``r`` (or of ``r`` with ``sin(a)/a`` written ``sinc(a)``) when it equals
    the quadrature of ``D`` at the context's points (to :data:`VERIFY_RTOL` of the
    integrand's magnitude); else None."""
    sp = ctx.sp
    try:
        integrand = ctx.tree(D)
    except ex.ExpressionError:
        return None
    try:
        reference = ctx.mean_values(integrand)
    except Exception:  # noqa: BLE001 - the quadrature does not converge: no check possible
        return None
    lam_grid = np.linspace(0.0, 1.0, 17)
    scale = np.zeros(len(ctx.X))
    for lv in lam_grid:
        env = {nm: lv * ctx.X[:, j] for j, nm in enumerate(ctx.states)}
        env.update(ctx.nominal)
        with np.errstate(all="ignore"):
            scale = np.fmax(scale, np.abs(np.broadcast_to(
                np.asarray(ex.evaluate(integrand, env), dtype=float), (len(ctx.X),))))
    tries = [r]
    if r.has(sp.sin):
        try:
            tries.append(within(SIMPLIFY_TIME_LIMIT, lambda: sp.cancel(r.rewrite(sp.sinc))))
        except OutOfTime:
            sp.core.cache.clear_cache()
        except Exception:  # noqa: BLE001
            pass
    for cand in tries:
        try:
            tree = ctx.tree(cand)
        except ex.ExpressionError:
            continue
        with np.errstate(all="ignore"):
            v = ctx.values(tree)
            ok = np.abs(v - reference) <= VERIFY_RTOL * (scale + np.abs(reference)) + 1e-300
        if ok.all():
            return tree
    return None


# ---------------------------------------------------------------------------
# the forms


@dataclass
class _Form:
    """``A`` as entries ``(closed tree, integrand tree or None)`` in the states, ``B`` as
    trees; ``sym``: the entries as SymPy expressions when all are closed."""

    form: str
    label: str
    choices: tuple
    A: list
    B: list
    sym_A: list | None = None
    sym_B: list | None = None


def _ftc_entry_numeric(ctx: _Context, f0_tree, state):
    D = ex.derivative(f0_tree, state)
    if not (ex.names(D) & set(ctx.states)):
        return (D, None)
    return (_zero(), D)


def _ftc_form(ctx: _Context, deadline: float, notes: list) -> _Form:
    pf = ctx.pf
    n = ctx.n
    A = [[None] * n for _ in range(n)]
    sym_A = [[None] * n for _ in range(n)] if ctx.sp is not None else None
    for i in range(n):
        for j, s in enumerate(ctx.states):
            if ctx.sp is None or time.monotonic() > deadline:
                A[i][j] = _ftc_entry_numeric(ctx, pf.f0[i], s)
                sym_A = None
                continue
            D = ctx.sp.diff(ctx.sympy_of(pf.f0[i]), ctx.sym[s])
            A[i][j], sym = _ftc_entry(ctx, D)
            if sym_A is not None:
                if sym is None:
                    sym_A = None
                else:
                    sym_A[i][j] = sym
    B = list(ctx.B)
    sym_B = [ctx.sympy_of(b) for b in B] if sym_A is not None else None
    return _Form("ftc", "ftc", (), A, B, sym_A, sym_B)


def _ftc_entry(ctx: _Context, D):
    """The FTC entry of the derivative ``D`` (SymPy): ``(closed, integrand)`` trees, and
    the SymPy expression when it is all closed (else None)."""
    sp = ctx.sp
    if not D.free_symbols & set(ctx.state_syms):
        return (ctx.tree(D), None), D
    whole = _closed_integral(ctx, D)  # terms may have closed integrals only together
    if whole is not None:
        return (whole, None), ctx.sympy_of(whole)
    closed, rest = [], []
    for term in _terms(ctx, D):
        c = _closed_integral(ctx, term)
        if c is None:
            rest.append(term)
        else:
            closed.append(c)
    closed_tree = _sum(closed)
    if not rest:
        return (closed_tree, None), sp.Add(*[ctx.sympy_of(c) for c in closed])
    try:
        integrand = ctx.tree(sp.Add(*rest))
    except ex.ExpressionError:  # the rest as SymPy writes it cannot be printed: all of D
        return (_zero(), ctx.tree(D)), None
    return (closed_tree, integrand), None


def _sum(trees):
    out = None
    for t in trees:
        out = t if out is None else ex.Bin("+", out, t)
    return _zero() if out is None else ex.simplified(out)


def _terms(ctx: _Context, e):
    """The terms of ``e`` expanded (SymPy), when the expansion is small enough; else
    ``e`` as one term."""
    sp = ctx.sp
    try:
        size = ex.expansion_size(ctx.tree(e))[0]
    except ex.ExpressionError:
        size = SYMPY_MAX_TERMS + 1
    if size > SYMPY_MAX_TERMS:
        return [e]
    try:
        return list(sp.Add.make_args(within(SIMPLIFY_TIME_LIMIT, lambda: sp.expand(e))))
    except OutOfTime:
        sp.core.cache.clear_cache()
        return [e]


@dataclass(frozen=True)
class _Option:
    kind: str      # "pull", "sinc", "ftc"
    column: str    # what it is called in labels: "x4", "sin x3", "ftc"
    parts: tuple   # ((column index, closed sympy, integrand sympy or None), ...)
    deps: frozenset

    def key(self):
        return (len(self.deps), {"pull": 0, "sinc": 1, "ftc": 2}[self.kind], self.column)


def _term_options(ctx: _Context, T, deadline) -> list:
    """The ways to place the term ``T`` (vanishing at the origin) into columns of A."""
    sp = ctx.sp
    syms = ctx.state_syms
    out = []
    factors = sp.Mul.make_args(T)
    for j, x in enumerate(syms):
        power = sum(int(f.as_base_exp()[1]) for f in factors
                    if f.as_base_exp()[0] == x and f.as_base_exp()[1].is_Integer
                    and f.as_base_exp()[1] > 0)
        if power >= 1:
            q = T / x
            out.append(_Option("pull", ctx.states[j], ((j, q, None),), _deps(ctx, q)))
    for f in factors:
        base = f.as_base_exp()[0]
        if isinstance(base, (sp.sin, sp.tan)):
            a = base.args[0]
            c, rest = a.as_independent(*syms, as_Mul=True)
            if rest in syms and c != 0:
                j = syms.index(rest)
                repl = c * rest * sp.sinc(a) * (1 / sp.cos(a) if isinstance(base, sp.tan) else 1)
                q = T.subs(base, repl) / rest
                out.append(_Option("sinc", f"{base.func.__name__} {ctx.states[j]}",
                                   ((j, q, None),), _deps(ctx, q)))
    if time.monotonic() <= deadline:
        out.append(_ftc_option(ctx, T))
    out.sort(key=_Option.key)
    unique = []  # a term linear in one state: pulling it out is its FTC embedding
    for opt in out:
        if not any(_same_parts(sp, opt, other) for other in unique):
            unique.append(opt)
    return unique


def _same_parts(sp, a: _Option, b: _Option) -> bool:
    if [j for j, _, _ in a.parts] != [j for j, _, _ in b.parts]:
        return False
    for (_, ca, da), (_, cb, db) in zip(a.parts, b.parts):
        if (da is None) != (db is None) or sp.expand(ca - cb) != 0:
            return False
        if da is not None and sp.expand(da - db) != 0:
            return False
    return True


def _ftc_option(ctx: _Context, T) -> _Option:
    sp = ctx.sp
    parts, deps = [], set()
    for j, x in enumerate(ctx.state_syms):
        if not T.has(x):
            continue
        D = sp.diff(T, x)
        if D == 0:
            continue
        if not D.free_symbols & set(ctx.state_syms):
            parts.append((j, D, None))
            continue
        (closed, integrand), _ = _ftc_entry(ctx, D)
        q = ctx.sympy_of(closed)
        if integrand is None:
            parts.append((j, q, None))
            deps |= _deps(ctx, q)
        else:
            d = ctx.sympy_of(integrand)
            parts.append((j, q, d))
            deps |= _deps(ctx, q) | _deps(ctx, d)
    return _Option("ftc", "ftc", tuple(parts), frozenset(deps))


def _deps(ctx: _Context, e) -> frozenset:
    return frozenset(j for j, x in enumerate(ctx.state_syms) if e.has(x))


def _vanishes(ctx: _Context, T) -> bool:
    try:
        v = T.subs({x: 0 for x in ctx.state_syms})
        return bool(v == 0)
    except Exception:  # noqa: BLE001
        return False


def _best_combinations(lengths, limit):
    """Index tuples into option lists of these lengths, by increasing sum of indices
    (best first), at most ``limit``."""
    if not lengths:
        return [()]
    start = (0,) * len(lengths)
    heap, seen, out = [(0, start)], {start}, []
    while heap and len(out) < limit:
        cost, combo = heapq.heappop(heap)
        out.append(combo)
        for k in range(len(combo)):
            if combo[k] + 1 < lengths[k]:
                nxt = combo[:k] + (combo[k] + 1,) + combo[k + 1:]
                if nxt not in seen:
                    seen.add(nxt)
                    heapq.heappush(heap, (cost + 1, nxt))
    return out


def _term_forms(ctx: _Context, deadline: float, notes: list) -> list:
    sp = ctx.sp
    n = ctx.n
    pf = ctx.pf
    slots = []      # (equation index, term text, options)
    fixed = []      # (equation index, option) that has no choice (the group of the others)
    g_deps = set()
    for i in range(n):
        g_deps |= set(_deps(ctx, ctx.sympy_of(pf.g[i])))
    for i, s in enumerate(ctx.states):
        F = ctx.sympy_of(pf.f0[i])
        if F == 0:
            continue
        terms = _terms(ctx, F)
        if len(terms) == 1 and terms[0] == F and sp.expand(F) != F and \
                ex.expansion_size(pf.f0[i])[0] > SYMPY_MAX_TERMS:
            notes.append(f"equation {s}: not expanded into terms (more than "
                         f"{SYMPY_MAX_TERMS} terms, plant_models.plant_file.SYMPY_MAX_TERMS)")
        group = []
        for T in terms:
            if not T.free_symbols & set(ctx.state_syms) or not _vanishes(ctx, T):
                group.append(T)
                continue
            if time.monotonic() > deadline:
                group.append(T)
                continue
            opts = _term_options(ctx, T, deadline)
            if len(opts) == 1:
                fixed.append((i, opts[0]))
            else:
                slots.append((i, str(T), opts))
        if group:
            G = sp.Add(*group)
            if G != 0:
                fixed.append((i, _ftc_option(ctx, G)))
    if not slots:
        return []
    combos = _best_combinations([len(o) for _, _, o in slots], MAX_FORMS)
    if len(combos) == MAX_FORMS:
        notes.append(f"term-wise forms: the {MAX_FORMS} best of "
                     f"{math.prod(len(o) for _, _, o in slots)} combinations enumerated "
                     f"(plant_models.embedding.MAX_FORMS)")
    ranked = []
    for combo in combos:
        deps = set(g_deps)
        for (i, _, opts), k in zip(slots, combo):
            deps |= opts[k].deps
        for _, opt in fixed:
            deps |= opt.deps
        ranked.append((len(deps), sum(combo), combo))
    ranked.sort()
    forms = []
    for _, _, combo in ranked[:MAX_TERM_FORMS]:
        if time.monotonic() > deadline:
            notes.append(f"term-wise forms: stopped after {DERIVE_TIME_LIMIT:g} s "
                         f"(plant_models.embedding.DERIVE_TIME_LIMIT), {len(forms)} built")
            break
        chosen = [(i, opts[k]) for (i, _, opts), k in zip(slots, combo)] + fixed
        closed = [[[] for _ in range(n)] for _ in range(n)]
        integrand = [[[] for _ in range(n)] for _ in range(n)]
        for i, opt in chosen:
            for j, c, d in opt.parts:
                closed[i][j].append(c)
                if d is not None:
                    integrand[i][j].append(d)
        try:
            A, sym_A = [], []
            for i in range(n):
                row, srow = [], []
                for j in range(n):
                    c = sp.Add(*closed[i][j])
                    d = sp.Add(*integrand[i][j]) if integrand[i][j] else None
                    row.append((ctx.tree(c), None if d is None else ctx.tree(d)))
                    srow.append(c if d is None else None)
                A.append(row)
                sym_A.append(srow)
        except ex.ExpressionError as exc:
            notes.append(f"a term-wise form is not written: {exc}")
            continue
        all_closed = all(e is not None for row in sym_A for e in row)
        labels = {}
        for (i, _, opts), k in zip(slots, combo):
            labels.setdefault(ctx.states[i], []).append(opts[k].column)
        label = "terms(" + "; ".join(f"{s}: {', '.join(c)}" for s, c in labels.items()) + ")"
        choices = tuple({"equation": ctx.states[i], "term": text, "column": opts[k].column}
                        for (i, text, opts), k in zip(slots, combo))
        forms.append(_Form("terms", label, choices, A, list(ctx.B),
                           sym_A if all_closed else None,
                           [ctx.sympy_of(b) for b in ctx.B] if all_closed else None))
    return forms


# ---------------------------------------------------------------------------
# scheduling the forms


def _really(ctx: _Context, entries) -> list:
    """For each entry ``(closed, integrand)``, the states it really depends on: those of
    its names whose change moves its value (at the context's points)."""
    rng = np.random.default_rng(7)
    out = []
    base_env = ctx.env
    for closed, integrand in entries:
        used = (ex.names(closed) | (ex.names(integrand) if integrand is not None else set())) \
            & set(ctx.states)
        if not used:
            out.append(set())
            continue
        v0 = ctx.entry_values((closed, integrand))
        keep = set()
        for j, s in enumerate(ctx.states):
            if s not in used:
                continue
            X = ctx.X.copy()
            X[:, j] = rng.uniform(ctx.region[j, 0], ctx.region[j, 1], size=len(X))
            saved = ctx.X, ctx.env
            ctx.X = X
            ctx.env = {**{nm: X[:, k] for k, nm in enumerate(ctx.states)}, **ctx.nominal}
            try:
                v1 = ctx.entry_values((closed, integrand))
            finally:
                ctx.X, ctx.env = saved
            scale = np.nanmax(np.abs(np.concatenate([v0, v1]))) + 1e-300
            with np.errstate(invalid="ignore"):
                if not np.all(np.abs(v1 - v0) <= 1e-12 * scale):
                    keep.add(s)
        out.append(keep)
    ctx.env = base_env
    return out


def _neutral_value(ctx: _Context, entries, state: str):
    """A number for ``state`` (on which no entry depends) that leaves every entry's value
    as it is at the context's points: 0, or another point of its range."""
    j = ctx.states.index(state)
    lo, hi = ctx.region[j]
    for v in (0.0, 0.5 * hi, 0.5 * lo, hi, lo):
        ok = True
        for closed, integrand in entries:
            if state not in ex.names(closed) | (ex.names(integrand) if integrand else set()):
                continue
            fixed = (ex.simplified(ex.substitute(closed, {state: v})),
                     None if integrand is None else
                     ex.simplified(ex.substitute(integrand, {state: v})))
            a, b = ctx.entry_values((closed, integrand)), ctx.entry_values(fixed)
            with np.errstate(invalid="ignore"):
                if not np.all(np.abs(a - b) <= 1e-12 * (np.abs(a) + 1.0)):
                    ok = False
                    break
        if ok:
            return ex.Num(v) if v >= 0 else ex.Neg(ex.Num(-v))
    raise _Skip(f"the entries name {state} but do not depend on it, and no value of it "
                f"leaves them finite")


def _fresh_names(ctx: _Context, count: int) -> list:
    taken = set(ctx.states) | set(ctx.pf.parameter_names) | {
        ctx.pf.input, ctx.pf.disturbance, ctx.pf.time} | set(ex.FUNCTIONS)
    names, k = [], 1
    while len(names) < count:
        nm = f"p{k}"
        while nm in taken:
            nm += "_"
        names.append(nm)
        taken.add(nm)
        k += 1
    return names


def _entry_data(closed, integrand):
    if integrand is None:
        return ex.to_text(closed)
    d = {"integral": ex.to_text(integrand)}
    if not (isinstance(closed, ex.Num) and closed.value == 0.0):
        d = {"expr": ex.to_text(closed), **d}
    return d


def _state_candidate(ctx: _Context, form: _Form):
    n = ctx.n
    entries = [form.A[i][j] for i in range(n) for j in range(n)] + [(b, None) for b in form.B]
    deps = set().union(*_really(ctx, entries))
    scheduled = [s for s in ctx.states if s in deps]
    note = None
    if not scheduled:
        scheduled = [ctx.states[0]]
        note = (f"A and B are constant: scheduled on {ctx.states[0]} only for the form's sake "
                f"(one vertex system)")
    names = _fresh_names(ctx, len(scheduled))
    ren = dict(zip(scheduled, (ex.Name(nm) for nm in names)))
    # a state that is named but does not move the value (cos(x2)**2 + sin(x2)**2) is given
    # a value where the entries stay what they are
    named = set().union(*(ex.names(c) | (ex.names(d) if d is not None else set())
                          for c, d in entries)) & set(ctx.states)
    for s in sorted(named - set(scheduled)):
        ren[s] = _neutral_value(ctx, entries, s)
    sched = [{"name": nm, "expr": s, "domain": list(ctx.pf.region[ctx.states.index(s)]),
              "description": f"the state {s}"} for nm, s in zip(names, scheduled)]

    def rn(t):
        return None if t is None else ex.simplified(ex.substitute(t, ren))

    A = [[_entry_data(rn(form.A[i][j][0]), rn(form.A[i][j][1])) for j in range(n)]
         for i in range(n)]
    B = [ex.to_text(rn(b)) for b in form.B]
    return sched, A, B, note


def _factor_candidate(ctx: _Context, form: _Form):
    """The factor scheduling of a closed form, or None where it is the state scheduling
    (every factor a state)."""
    sp = ctx.sp
    n = ctx.n
    syms = set(ctx.state_syms)
    entries = [form.sym_A[i][j] for i in range(n) for j in range(n)] + list(form.sym_B)
    factors = []      # SymPy phi
    written = []      # per entry: (a, [(c, k)]) -> a + c p_k
    for e in entries:
        e = sp.sympify(e)
        if not e.free_symbols & syms:
            written.append((e, None, None))
            continue
        a, r = e.as_independent(*ctx.state_syms, as_Add=True)
        c, phi = sp.factor_terms(r).as_independent(*ctx.state_syms, as_Mul=True)
        if c == 0:  # a sum without a common factor free of the states
            c, phi = sp.Integer(1), r
        k = None
        for idx, other in enumerate(factors):
            try:
                ratio = within(SIMPLIFY_TIME_LIMIT, lambda: sp.cancel(phi / other))
            except OutOfTime:
                sp.core.cache.clear_cache()
                continue
            if not ratio.free_symbols & syms:
                k, c = idx, c * ratio
                break
        if k is None:
            factors.append(phi)
            k = len(factors) - 1
        written.append((a, c, k))
    if all(f in syms for f in factors):
        return None
    trees = [ctx.tree(f) for f in factors]
    domains = []
    for f, tr in zip(factors, trees):
        lo, hi = _range(ctx, tr)
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise _Skip(f"factor scheduling: {ex.to_text(tr)} is not finite all over the region")
        if not hi > lo:
            raise _Skip(f"factor scheduling: {ex.to_text(tr)} is constant over the region")
        domains.append([lo, hi])
    names = _fresh_names(ctx, len(factors))
    psyms = [sp.Symbol(nm, real=True) for nm in names]
    pmap = {p: p.name for p in psyms}
    pmap.update({s: s.name for s in ctx.sym.values()})
    texts = []
    for a, c, k in written:
        e = a if c is None else a + c * psyms[k]
        texts.append(ex.to_text(ex.from_sympy(e, pmap)))
    A = [texts[i * n:(i + 1) * n] for i in range(n)]
    B = texts[n * n:]
    sched = [{"name": nm, "expr": ex.to_text(tr), "domain": dom,
              "description": f"the factor {ex.to_text(tr)}"}
             for nm, tr, dom in zip(names, trees, domains)]
    return sched, A, B


class _Skip(Exception):
    """A candidate that cannot be built (the message says why)."""


def _range(ctx: _Context, tree) -> tuple:
    """The least and largest value of ``tree`` (of the states) over the region: sampled
    (corners, axes, 4000 random points), then refined from the best three samples each
    way by a shrinking random search in the box (vectorized; to 1e-10 of the box)."""
    used = [j for j, s in enumerate(ctx.states) if s in ex.names(tree)]
    rng = np.random.default_rng(11)
    box = ctx.region[used]
    lo_b, hi_b = box[:, 0], box[:, 1]
    width = hi_b - lo_b
    Xs = region_points([tuple(b) for b in box], rng, 4000)

    def f(Y):
        env = {ctx.states[j]: Y[:, c] for c, j in enumerate(used)}
        env.update(ctx.nominal)
        return np.broadcast_to(np.asarray(ex.evaluate(tree, env), dtype=float), (Y.shape[0],))

    V = f(Xs)
    if not np.all(np.isfinite(V)):
        return math.nan, math.nan
    ends = []
    for sign in (1.0, -1.0):
        best = float((sign * V).min())
        for q in np.argsort(sign * V)[:3]:
            x, v, r = Xs[q], float(sign * V[q]), 0.1
            while r > 1e-10:
                Y = np.clip(x + r * width * rng.uniform(-1.0, 1.0, size=(64, len(used))),
                            lo_b, hi_b)
                W = sign * f(Y)
                k = int(np.argmin(np.where(np.isfinite(W), W, np.inf)))
                if W[k] < v:
                    x, v = Y[k], float(W[k])
                else:
                    r *= 0.5
            best = min(best, v)
        ends.append(sign * best)
    return ends[0], ends[1]


def derived_plant_data(pf: PlantFile, scheduling, A, B) -> dict:
    """The content of the plant file ``pf`` with the form ``scheduling`` (list of
    ``{name, expr, domain, description}``), ``A`` (n x n texts or ``{expr, integral}``
    tables) and ``B`` (n texts): an ordinary plant file (TOML data) that
    :func:`plant_models.plant_file.parse_plant` checks."""
    data = copy.deepcopy(pf.definition)
    data["scheduling"] = copy.deepcopy(list(scheduling))
    data["lpv"] = {"A": copy.deepcopy(A), "B": list(B)}
    return data


def derive_candidates(pf: PlantFile, *, max_candidates: int = MAX_CANDIDATES,
                      time_limit: float = DERIVE_TIME_LIMIT) -> Derivation:
    """The candidate quasi-LPV forms of the plant file ``pf`` (which has ``[region]``).

    Returns
    -------
    Derivation
        At least one candidate (the ftc form with state scheduling), each a checked
        plant file; in the order built: the ftc form first, then the term-wise ones
        best-ranked first, each with state then factor scheduling.

    Raises
    ------
    PlantFileError
        ``pf`` has no ``[region]``, or not even the ftc form can be written (its
        entries nest too deeply to be written).
    """
    t0 = time.monotonic()
    if pf.region is None or pf.f0 is None:
        raise PlantFileError(f"plant file {pf.origin}: no [region]: the LPV form is derived "
                             f"for a region of the states ([region] x1 = [low, high], ...)")
    try:
        import sympy
    except ImportError:
        sympy = None
    notes = []
    if sympy is None:
        notes.append('SymPy is not installed (pip install "tpsmc[symbolic]"): only the ftc '
                     'form, its entries by quadrature where they are not constant')
    ctx = _Context(pf, sympy)
    deadline = t0 + time_limit
    try:
        forms = [_ftc_form(ctx, deadline, notes)]
        if sympy is not None:
            forms += _term_forms(ctx, deadline, notes)
    except Exception as exc:  # noqa: BLE001 - SymPy failed on the way: the quadrature stands
        notes.append(f"SymPy failed ({type(exc).__name__}): only the ftc form, its entries by "
                     f"quadrature where they are not constant")
        ctx.sp = None
        ctx.B = list(pf.g)
        forms = [_ftc_form(ctx, deadline, notes)]
    candidates, seen = [], []
    for form in forms:
        for mode in ("state", "factor"):
            if len(candidates) >= max_candidates:
                notes.append(f"stopped at {max_candidates} candidates "
                             f"(plant_models.embedding.MAX_CANDIDATES)")
                break
            try:
                if mode == "state":
                    sched, A, B, note = _state_candidate(ctx, form)
                    if note:
                        notes.append(note)
                else:
                    if form.sym_A is None:
                        continue
                    built = _factor_candidate(ctx, form)
                    if built is None:
                        continue
                    sched, A, B = built
            except (_Skip, ex.ExpressionError) as exc:
                notes.append(f"{form.label}/{mode}: not built: {exc}")
                continue
            key = (tuple((s["expr"], tuple(s["domain"])) for s in sched),
                   repr(A), repr(B))
            if key in seen:
                continue
            label = f"{form.label}/{mode}"
            try:
                derived = parse_plant(derived_plant_data(pf, sched, A, B),
                                      f"{pf.origin} [derived {label}]")
            except PlantFileError as exc:
                notes.append(f"{label}: not built: {exc}")
                continue
            new = Candidate(label, form.form, mode, form.choices, derived)
            same = _same_as_earlier(derived, candidates)
            if same is not None:  # keep the one with fewer quadratures
                if _integrals(derived) < _integrals(candidates[same].plant_file):
                    candidates[same] = new
                continue
            seen.append(key)
            candidates.append(new)
        else:
            continue
        break
    if not candidates:
        raise PlantFileError(f"plant file {pf.origin}: no LPV form could be derived: "
                             + "; ".join(notes))
    return Derivation(tuple(candidates), tuple(notes), time.monotonic() - t0)


def _integrals(pf: PlantFile) -> int:
    return sum(isinstance(e, Entry) for row in pf.A for e in row)


def _same_as_earlier(derived: PlantFile, candidates) -> int | None:
    """The index of an earlier candidate whose scheduling and samples equal this one's
    (the ftc form and a term-wise one often coincide), or None."""
    for k, c in enumerate(candidates):
        other = c.plant_file
        if [(s.expr, s.domain) for s in other.scheduling] != \
                [(s.expr, s.domain) for s in derived.scheduling]:
            continue
        rng = np.random.default_rng(3)
        lo = np.array([s.domain[0] for s in derived.scheduling])
        hi = np.array([s.domain[1] for s in derived.scheduling])
        P = rng.uniform(lo, hi, size=(64, len(lo)))
        a, b = derived.lpv(P), other.lpv(P)
        if np.allclose(a, b, rtol=1e-10, atol=1e-10 * max(1.0, float(np.abs(b).max()))):
            return k
    return None


def region_only(pf: PlantFile) -> PlantFile:
    """``pf`` (a plant file with ``[region]``) without its hand-written ``[[scheduling]]``
    and ``[lpv]``: the plant whose form is derived (what ``tpsmc embed`` compares the
    hand-written form with)."""
    if pf.region is None:
        raise PlantFileError(f"plant file {pf.origin}: no [region]: the LPV form is derived "
                             f"for a region of the states ([region] x1 = [low, high], ...)")
    if pf.derived:
        return pf
    data = copy.deepcopy(pf.definition)
    data.pop("scheduling", None)
    data.pop("lpv", None)
    return parse_plant(data, pf.origin)


def _toml_string(text: str) -> str:
    """A TOML basic string of ``text`` (JSON's escapes, which TOML shares, and DEL)."""
    import json
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(e) for e in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(e)}" for k, e in v.items()) + " }"
    raise ValueError(f"cannot write a {type(v).__name__} to a plant file")


def _toml_key(k: str) -> str:
    return k if k.replace("_", "a").isalnum() and k.isascii() else _toml_string(k)


def _printable(text: str) -> str:
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(text))


def plant_file_text(data: dict, header=()) -> str:
    """The plant-file content ``data`` (:attr:`PlantFile.definition`, or
    :func:`derived_plant_data`) as TOML text that :func:`plant_models.plant_file.parse_plant_text`
    reads back to the same content; ``header``: comment lines put on top (each cut to one
    line)."""
    from tpsmc.runtime.errors import clipped

    lines = [f"# {clipped(_printable(h), 200)}".rstrip() for h in header]
    if lines:
        lines.append("")
    for key in ("format", "version"):
        if key in data:
            lines.append(f"{key} = {_toml_value(data[key])}")
    lines += ["", "[plant]"]
    lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in data["plant"].items()]
    if data.get("parameters"):
        lines += ["", "[parameters]"]
        lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in data["parameters"].items()]
    lines += ["", "[equations]"]
    lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in data["equations"].items()]
    if "region" in data:
        lines += ["", "[region]"]
        lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in data["region"].items()]
    for sched in data.get("scheduling", ()):
        lines += ["", "[[scheduling]]"]
        lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in sched.items()]
    if "lpv" in data:
        A, B = data["lpv"]["A"], data["lpv"]["B"]
        rows = [_toml_value(row) for row in A]
        lines += ["", "[lpv]", "A = [" + (",\n     ".join(rows)) + "]", f"B = {_toml_value(B)}"]
    return "\n".join(lines) + "\n"
