"""Plant files: a plant with a quasi-LPV form, written as data (TOML).

::

    [plant]
    name = "duffing"                # identifier [A-Za-z_][A-Za-z0-9_]*
    description = "forced Duffing oscillator"
    states = ["x1", "x2"]           # n >= 1 state names: FMU variables x[1]..x[n]
    input = "u"                     # optional (default "u"): the single control input
    disturbance = "w"               # optional (default "w"): the scalar disturbance
    time = "t"                      # optional (default "t")
    x0 = [1.0, 0.0]                 # optional defaults of the plant parameters every
    w_offset = 0.0                  #   plant has (x0, w_offset, w_amplitude, w_hold,
                                    #   w_seed, internal_step)
    [parameters]                    # name = value, or a table: value, unit, description,
    c = 0.3                         #   min, max, nominal (default: value), tunable
    k3 = { value = 1.0, unit = "N/m3", description = "cubic stiffness" }
    dk = { value = 0.2, nominal = 0.0 }

    [equations]                     # dx/dt, one expression per state
    x1 = "x2"
    x2 = "-(1 + dk*sin(t))*x1 - k3*x1**3 - c*x2 + u + w"

    [[scheduling]]                  # p = p(x), one table per scheduling variable
    name = "p1"
    expr = "x1**2"                  # an expression of the states (and parameters)
    domain = [0.0, 4.0]

    [lpv]                           # nominal quasi-LPV form dx/dt = A(p) x + B(p) u
    A = [["0", "1"], ["-1 - k3*p1", "-c"]]
    B = ["0", "1"]

:func:`load_plant_file` reads, checks and compiles it (:class:`PlantFile`, then a
:class:`plant_models.base.PlantModel`).  Everything is checked when the file is
loaded, each failure a :class:`PlantFileError` naming the file, the key and what
is allowed: unknown or duplicate names and keys, expressions outside the allowed
grammar (:mod:`plant_models.expressions`), states missing from ``[equations]``,
``A``/``B`` that use anything but scheduling variables and parameters, an empty or
reversed domain, and an LPV form that does not equal the equations with nominal
parameters and zero disturbance (compared at many points of the state region
where the scheduling variables lie in their domain, and symbolically when SymPy is
installed and ``expand`` proves it).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import expressions as ex
from .base import RESERVED, plant_from_module

__all__ = ["PlantFileError", "PlantFile", "Scheduling", "load_plant_file", "parse_plant",
           "parse_plant_text", "FORMAT_VERSION"]

#: Version of the plant-file semantics (part of every plant's digest).
FORMAT_VERSION = 1

_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_PLANT_KEYS = ("name", "description", "states", "input", "disturbance", "time", "x0",
               "w_offset", "w_amplitude", "w_hold", "w_seed", "internal_step")
_TOP_KEYS = ("plant", "parameters", "equations", "scheduling", "lpv", "format", "version")
_PARAM_KEYS = ("value", "unit", "description", "min", "max", "nominal", "tunable")
_SCHED_KEYS = ("name", "expr", "domain", "description")
#: Points of the state region where the LPV form is compared with the equations.
CHECK_POINTS = 400
#: Relative tolerance of that comparison (of the sum of the terms' magnitudes).
CHECK_RTOL = 1e-9


class PlantFileError(ValueError):
    """A plant file is invalid (the message names the file, the key and what is allowed)."""


@dataclass(frozen=True)
class Scheduling:
    """One scheduling variable: ``name = expr(x)`` on ``domain``."""

    name: str
    expr: object          # expression tree (parameters as names)
    domain: tuple
    description: str
    nominal_expr: object  # the tree with the parameters at their nominal values


@dataclass(frozen=True)
class PlantFile:
    """A checked plant file.

    Attributes
    ----------
    name, description : str
    origin : str
        Where it was read from (a path or ``"<bundled paper27>"``).
    states : tuple of str
    input, disturbance, time : str
    parameters : tuple of dict
        ``name, value, nominal, unit, description, min, max, tunable`` per parameter.
    equations : dict
        State -> expression tree of its derivative.
    scheduling : tuple of Scheduling
    A, B : nested tuples of expression trees
        The LPV form with the parameters at their nominal values.
    x0 : tuple of float
    disturbance_defaults : dict
        ``w_offset, w_amplitude, w_hold, w_seed, internal_step``.
    definition : dict
        The normalized content (what the digest hashes; a scenario can embed it).
    digest : str
    symbolic : str
        How the LPV form was checked: ``"proved equal (sympy)"`` or ``"numerically at
        N points"``.
    """

    name: str
    description: str
    origin: str
    states: tuple
    input: str
    disturbance: str
    time: str
    parameters: tuple
    equations: dict
    scheduling: tuple
    A: tuple
    B: tuple
    x0: tuple
    disturbance_defaults: dict
    definition: dict = field(repr=False)
    digest: str = ""
    symbolic: str = ""

    @property
    def parameter_names(self) -> tuple:
        return tuple(p["name"] for p in self.parameters)

    def parameter_dicts(self) -> list:
        return [dict(p) for p in self.parameters]

    def nominal_values(self) -> dict:
        return {p["name"]: p["nominal"] for p in self.parameters}

    # -- the LPV form -------------------------------------------------------
    def lpv_dep(self) -> np.ndarray:
        """(n, n+1, N) bool: entry (i, j) of [A B] depends on scheduling variable k."""
        n, N = len(self.states), len(self.scheduling)
        names = [s.name for s in self.scheduling]
        dep = np.zeros((n, n + 1, N), dtype=bool)
        for i in range(n):
            row = list(self.A[i]) + [self.B[i]]
            for j, tree in enumerate(row):
                used = ex.names(tree)
                for k, nm in enumerate(names):
                    dep[i, j, k] = nm in used
        return dep

    def lpv_dep_lists(self) -> list:
        return self.lpv_dep().astype(int).tolist()

    def lpv(self, p) -> np.ndarray:
        """``S(p) = [A(p) B(p)]``: ``p`` (N,) -> (n, n+1); (K, N) -> (K, n, n+1)."""
        P = np.asarray(p, dtype=float)
        single = P.ndim <= 1
        N = len(self.scheduling)
        if (single and P.size != N) or (not single and (P.ndim != 2 or P.shape[1] != N)):
            raise ValueError(f"p must have N = {N} entries per point (scheduling variables "
                             f"{[s.name for s in self.scheduling]}), got shape {P.shape}")
        P = P.reshape(-1, N)
        env = {s.name: P[:, k] for k, s in enumerate(self.scheduling)}
        n = len(self.states)
        S = np.empty((P.shape[0], n, n + 1))
        for i in range(n):
            for j, tree in enumerate(list(self.A[i]) + [self.B[i]]):
                S[:, i, j] = np.broadcast_to(ex.evaluate(tree, env), (P.shape[0],))
        return S[0] if single else S

    # -- generated code ------------------------------------------------------
    def python_module(self) -> str:
        from .codegen import python_module
        return python_module(self)

    def c_rhs(self) -> str:
        from .codegen import c_rhs
        return c_rhs(self)

    def c_scheduling(self) -> str:
        from .codegen import c_scheduling
        return c_scheduling(self)

    def plant_model(self, reference: str = ""):
        """The :class:`plant_models.base.PlantModel` (generated code exec'd in a fresh module)."""
        import types
        src = self.python_module()
        module = types.ModuleType(f"tpsmc_plant_{self.name}")
        exec(compile(src, f"<generated plant module {self.name}>", "exec"), module.__dict__)
        plant = plant_from_module(module, source=self, reference=reference or self.origin,
                                  module_source=src)
        import dataclasses
        return dataclasses.replace(plant, lpv=self.lpv)


def _where(origin: str, key: str) -> str:
    return f"plant file {origin}: {key}"


def _check_keys(origin, key, table, allowed, required=()):
    if not isinstance(table, dict):
        raise PlantFileError(f"{_where(origin, key)} must be a table, got {type(table).__name__}")
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise PlantFileError(f"{_where(origin, key)}: unknown key(s) {unknown}; allowed: "
                             f"{', '.join(allowed)}")
    missing = [k for k in required if k not in table]
    if missing:
        raise PlantFileError(f"{_where(origin, key)}: missing required key(s) {missing}")


def _ident(origin, key, value) -> str:
    if not isinstance(value, str) or not _IDENT.match(value):
        raise PlantFileError(f"{_where(origin, key)} = {value!r} is not allowed: a name must "
                             f"match [A-Za-z_][A-Za-z0-9_]*")
    if value in ex.FUNCTIONS:
        raise PlantFileError(f"{_where(origin, key)} = {value!r} is not allowed: it is the name "
                             f"of a function ({', '.join(ex.FUNCTIONS)})")
    return value


def _real(origin, key, value, *, positive=False, nonneg=False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise PlantFileError(f"{_where(origin, key)} = {value!r} is not allowed: it must be a "
                             f"finite number")
    v = float(value)
    if positive and not v > 0.0:
        raise PlantFileError(f"{_where(origin, key)} = {value!r} is not allowed: it must be > 0")
    if nonneg and not v >= 0.0:
        raise PlantFileError(f"{_where(origin, key)} = {value!r} is not allowed: it must be >= 0")
    return v


def parse_plant(data: dict, origin: str) -> PlantFile:
    """Check the content of a plant file (a dict, as read from TOML) and build a
    :class:`PlantFile`; ``origin`` names it in messages.

    Raises
    ------
    PlantFileError
    """
    try:
        return _parse_plant(data, origin)
    except ex.ExpressionError as exc:
        raise PlantFileError(str(exc)) from None


def _parse_plant(data: dict, origin: str) -> PlantFile:
    _check_keys(origin, "the file", data, _TOP_KEYS, required=("plant", "equations",
                                                               "scheduling", "lpv"))
    if data.get("format", "tpsmc-plant") != "tpsmc-plant" or \
            data.get("version", FORMAT_VERSION) != FORMAT_VERSION:
        raise PlantFileError(f"{_where(origin, 'format/version')}: {data.get('format')!r} "
                             f"version {data.get('version')!r} is not a tpsmc plant (format "
                             f"'tpsmc-plant', version {FORMAT_VERSION})")
    plant = data["plant"]
    _check_keys(origin, "[plant]", plant, _PLANT_KEYS, required=("name", "states"))
    name = _ident(origin, "[plant] name", plant["name"])
    description = plant.get("description", "")
    if not isinstance(description, str):
        raise PlantFileError(f"{_where(origin, '[plant] description')} must be a string")
    states = plant["states"]
    if not isinstance(states, list) or not states:
        raise PlantFileError(f"{_where(origin, '[plant] states')} must be a non-empty list of "
                             f"names, got {states!r}")
    states = tuple(_ident(origin, f"[plant] states[{j + 1}]", s) for j, s in enumerate(states))
    special = {}
    for key, default in (("input", "u"), ("disturbance", "w"), ("time", "t")):
        special[key] = _ident(origin, f"[plant] {key}", plant.get(key, default))
    n = len(states)
    x0 = plant.get("x0", [0.0] * n)
    if not isinstance(x0, list) or len(x0) != n:
        raise PlantFileError(f"{_where(origin, '[plant] x0')} must be a list of n = {n} numbers, "
                             f"got {x0!r}")
    x0 = tuple(_real(origin, f"[plant] x0[{j + 1}]", v) for j, v in enumerate(x0))
    dist = {"w_offset": _real(origin, "[plant] w_offset", plant.get("w_offset", 0.0)),
            "w_amplitude": _real(origin, "[plant] w_amplitude", plant.get("w_amplitude", 0.0),
                                 nonneg=True),
            "w_hold": _real(origin, "[plant] w_hold", plant.get("w_hold", 1e-3), positive=True),
            "internal_step": _real(origin, "[plant] internal_step",
                                   plant.get("internal_step", 1e-3), positive=True)}
    seed = plant.get("w_seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise PlantFileError(f"{_where(origin, '[plant] w_seed')} = {seed!r} must be an integer")
    dist["w_seed"] = seed
    # parameters
    raw = data.get("parameters", {})
    _check_keys(origin, "[parameters]", raw, list(raw))
    params = []
    for pname, spec in raw.items():
        key = f"[parameters] {pname}"
        _ident(origin, key, pname)
        if pname in RESERVED:
            raise PlantFileError(f"{_where(origin, key)}: {pname!r} is reserved (every plant has "
                                 f"{', '.join(RESERVED)}; set them in [plant] or the scenario)")
        if not isinstance(spec, dict):
            spec = {"value": spec}
        _check_keys(origin, key, spec, _PARAM_KEYS, required=("value",))
        value = _real(origin, f"{key} value", spec["value"])
        lo = None if "min" not in spec else _real(origin, f"{key} min", spec["min"])
        hi = None if "max" not in spec else _real(origin, f"{key} max", spec["max"])
        if lo is not None and hi is not None and lo > hi:
            raise PlantFileError(f"{_where(origin, key)}: min = {lo!r} > max = {hi!r}")
        nominal = _real(origin, f"{key} nominal", spec.get("nominal", value))
        for label, v in (("value", value), ("nominal", nominal)):
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                raise PlantFileError(f"{_where(origin, key)}: {label} = {v!r} is outside "
                                     f"[min, max] = [{lo!r}, {hi!r}]")
        for label in ("unit", "description"):
            if not isinstance(spec.get(label, ""), str):
                raise PlantFileError(f"{_where(origin, key)} {label} must be a string")
        tunable = spec.get("tunable", True)
        if not isinstance(tunable, bool):
            raise PlantFileError(f"{_where(origin, key)} tunable must be true or false")
        params.append({"name": pname, "value": value, "nominal": nominal,
                       "unit": spec.get("unit", "1") or "1",
                       "description": spec.get("description", "") or pname,
                       "min": lo, "max": hi, "tunable": tunable})
    pnames = tuple(p["name"] for p in params)
    # scheduling
    sched_raw = data["scheduling"]
    if isinstance(sched_raw, dict):
        sched_raw = [sched_raw]
    if not isinstance(sched_raw, list) or not sched_raw:
        raise PlantFileError(f"{_where(origin, '[[scheduling]]')}: at least one scheduling "
                             f"variable is needed ([[scheduling]] tables with name, expr, domain)")
    snames = []
    for k, s in enumerate(sched_raw):
        key = f"[[scheduling]] #{k + 1}"
        _check_keys(origin, key, s, _SCHED_KEYS, required=("name", "expr", "domain"))
        snames.append(_ident(origin, f"{key} name", s["name"]))
    # every name once
    seen = {}
    for kind, group in (("state", states), ("input", [special["input"]]),
                        ("disturbance", [special["disturbance"]]), ("time", [special["time"]]),
                        ("parameter", pnames), ("scheduling variable", snames)):
        for nm in group:
            if nm in seen:
                raise PlantFileError(f"plant file {origin}: the name {nm!r} is used twice (as "
                                     f"{seen[nm]} and as {kind}); every name must be unique")
            seen[nm] = kind
    nominal = {p["name"]: p["nominal"] for p in params}
    scheds = []
    for k, (s, sname) in enumerate(zip(sched_raw, snames)):
        key = f"[[scheduling]] {sname}"
        tree = ex.parse(s["expr"], _where(origin, f"{key} expr"), set(states) | set(pnames))
        if not ex.names(tree) & set(states):
            raise PlantFileError(f"{_where(origin, f'{key} expr')} = {s['expr']!r} does not "
                                 f"depend on the states; a scheduling variable is p = p(x)")
        dom = s["domain"]
        if not isinstance(dom, list) or len(dom) != 2:
            raise PlantFileError(f"{_where(origin, f'{key} domain')} must be [low, high], got {dom!r}")
        lo = _real(origin, f"{key} domain[1]", dom[0])
        hi = _real(origin, f"{key} domain[2]", dom[1])
        if not lo < hi:
            raise PlantFileError(f"{_where(origin, f'{key} domain')} = {dom!r} is empty or "
                                 f"reversed: it must be [low, high] with low < high")
        if not isinstance(s.get("description", ""), str):
            raise PlantFileError(f"{_where(origin, key)} description must be a string")
        scheds.append(Scheduling(sname, tree, (lo, hi), s.get("description", ""),
                                 ex.substitute(tree, nominal)))
    # equations
    eqs_raw = data["equations"]
    _check_keys(origin, "[equations]", eqs_raw, states)
    missing = [s for s in states if s not in eqs_raw]
    if missing:
        raise PlantFileError(f"{_where(origin, '[equations]')}: state(s) {missing} missing; "
                             f"[equations] needs one expression dx/dt per state "
                             f"({', '.join(states)})")
    eq_names = set(states) | set(pnames) | {special["input"], special["disturbance"],
                                            special["time"]}
    equations = {}
    for s in states:
        where = _where(origin, f"[equations] {s}")
        try:
            equations[s] = ex.parse(eqs_raw[s], where, eq_names)
        except ex.ExpressionError as exc:
            bad = [nm for nm in snames if re.search(rf"\b{re.escape(nm)}\b", str(eqs_raw[s]))]
            hint = (f" ({bad[0]!r} is a scheduling variable: [equations] may use the states, "
                    f"the input, the disturbance, the time and the parameters)") if bad else ""
            raise PlantFileError(f"{exc}{hint}") from None
    # LPV form
    lpv = data["lpv"]
    _check_keys(origin, "[lpv]", lpv, ("A", "B"), required=("A", "B"))
    A_raw, B_raw = lpv["A"], lpv["B"]
    if not isinstance(A_raw, list) or len(A_raw) != len(states) or \
            not all(isinstance(r, list) and len(r) == len(states) for r in A_raw):
        raise PlantFileError(f"{_where(origin, '[lpv] A')} must be n x n = {len(states)} x "
                             f"{len(states)} expressions (a list of rows)")
    if isinstance(B_raw, list) and all(isinstance(b, list) and len(b) == 1 for b in B_raw):
        B_raw = [b[0] for b in B_raw]  # a column written as [[b1], [b2], ...]
    if not isinstance(B_raw, list) or len(B_raw) != len(states):
        raise PlantFileError(f"{_where(origin, '[lpv] B')} must be n = {len(states)} expressions "
                             f"(single input)")
    lpv_names = set(snames) | set(pnames)

    def lpv_tree(text, key):
        where = _where(origin, key)
        try:
            tree = ex.parse(text, where, set(seen))
        except ex.ExpressionError:
            tree = None
        if tree is not None:
            bad = sorted(ex.names(tree) - lpv_names)
            if bad:
                raise PlantFileError(
                    f"{where} = {text!r} uses {', '.join(bad)}: A and B may depend only on the "
                    f"scheduling variables ({', '.join(snames)}) and the parameters"
                    + (f" ({', '.join(pnames)})" if pnames else ""))
        return ex.substitute(ex.parse(text, where, lpv_names), nominal)

    A = tuple(tuple(lpv_tree(A_raw[i][j], f"[lpv] A[{i + 1}][{j + 1}]")
                    for j in range(len(states))) for i in range(len(states)))
    B = tuple(lpv_tree(B_raw[i], f"[lpv] B[{i + 1}]") for i in range(len(states)))
    definition = {
        "format": "tpsmc-plant", "version": FORMAT_VERSION,
        "plant": {"name": name, "description": description, "states": list(states),
                  **special, "x0": list(x0), **dist},
        "parameters": {p["name"]: {k: v for k, v in p.items() if k != "name" and v is not None}
                       for p in params},
        "equations": {s: _canonical(eqs_raw[s]) for s in states},
        "scheduling": [{"name": s.name, "expr": _canonical(r["expr"]), "domain": list(s.domain),
                        **({"description": s.description} if s.description else {})}
                       for s, r in zip(scheds, sched_raw)],
        "lpv": {"A": [[_canonical(a) for a in row] for row in A_raw],
                "B": [_canonical(b) for b in B_raw]},
    }
    digest = hashlib.sha256(json.dumps(definition, sort_keys=True).encode()).hexdigest()
    pf = PlantFile(name, description, origin, states, special["input"], special["disturbance"],
                   special["time"], tuple(params), equations, tuple(scheds), A, B, x0, dist,
                   definition, digest)
    how = _check_lpv(pf)
    object.__setattr__(pf, "symbolic", how)
    return pf


def _canonical(text):
    return text.strip() if isinstance(text, str) else repr(float(text))


def _state_points(pf: PlantFile, rng) -> np.ndarray:
    """States where every scheduling variable lies in its domain (CHECK_POINTS of them)."""
    n = len(pf.states)
    reach = max([1.0] + [abs(v) for s in pf.scheduling for v in s.domain])
    nominal = pf.nominal_values()
    found = []
    for radius in (0.1, 1.0, reach, 3.0 * reach):
        X = rng.uniform(-radius, radius, size=(20 * CHECK_POINTS, n))
        env = {s: X[:, j] for j, s in enumerate(pf.states)}
        env.update(nominal)
        ok = np.ones(len(X), dtype=bool)
        for s in pf.scheduling:
            p = np.broadcast_to(ex.evaluate(s.expr, env), (len(X),))
            ok &= np.isfinite(p) & (p >= s.domain[0]) & (p <= s.domain[1])
        found.append(X[ok])
        if sum(len(f) for f in found) >= CHECK_POINTS:
            break
    X = np.concatenate(found)[:CHECK_POINTS]
    if len(X) < 10:
        raise PlantFileError(
            f"plant file {pf.origin}: found no states where the scheduling variables lie in "
            f"their domains ({', '.join(f'{s.name} in {list(s.domain)}' for s in pf.scheduling)}); "
            f"check the [[scheduling]] expressions and domains")
    return X


def _check_lpv(pf: PlantFile) -> str:
    """Compare the LPV form with the equations (nominal parameters, zero disturbance)."""
    rng = np.random.default_rng(20130726)
    X = _state_points(pf, rng)
    K, n = X.shape
    nominal = pf.nominal_values()
    t = rng.uniform(0.0, 10.0, size=K)
    u = rng.uniform(-1.0, 1.0, size=K) * (1.0 + np.abs(X).max(axis=1))
    env = {s: X[:, j] for j, s in enumerate(pf.states)}
    env.update(nominal)
    env.update({pf.time: t, pf.input: u, pf.disturbance: 0.0})
    P = np.column_stack([np.broadcast_to(ex.evaluate(s.expr, env), (K,)) for s in pf.scheduling])
    S = pf.lpv(P)
    for i, s in enumerate(pf.states):
        f = np.broadcast_to(ex.evaluate(pf.equations[s], env), (K,))
        terms = S[:, i, :n] * X
        g = terms.sum(axis=1) + S[:, i, n] * u
        scale = np.abs(terms).sum(axis=1) + np.abs(S[:, i, n] * u) + np.abs(f)
        # an infinite value on one side only (9**9**9 = inf) is a mismatch, not "inf <= inf"
        bad = ~(np.isfinite(f) & np.isfinite(g) & (np.abs(f - g) <= CHECK_RTOL * scale + 1e-12))
        if bad.any():
            q = int(np.argmax(bad))
            fmt = lambda a: "[" + ", ".join(f"{v:.6g}" for v in np.atleast_1d(a)) + "]"  # noqa: E731
            raise PlantFileError(
                f"plant file {pf.origin}: [lpv] does not equal [equations] with nominal "
                f"parameters and zero disturbance: equation {s} at x = {fmt(X[q])}, "
                f"{pf.input} = {u[q]:.6g}, {pf.time} = {t[q]:.6g} "
                f"({', '.join(sc.name for sc in pf.scheduling)} = {fmt(P[q])}): [equations] "
                f"gives {f[q]:.10g}, A(p) x + B(p) u gives {g[q]:.10g} (difference "
                f"{f[q] - g[q]:.3g})")
    return _symbolic_check(pf) or f"numerically at {K} points"


def _symbolic_check(pf: PlantFile) -> str | None:
    """"proved equal (sympy)" when SymPy's expand shows [lpv] equals [equations], else None."""
    try:
        import sympy as sp
    except ImportError:
        return None
    try:
        sym = {nm: sp.Symbol(nm, real=True) for nm in
               (*pf.states, pf.input, pf.disturbance, pf.time, *pf.parameter_names)}
        nominal = {nm: v for nm, v in pf.nominal_values().items()}
        pvals = {s.name: ex.to_sympy(ex.substitute(s.expr, nominal), sym) for s in pf.scheduling}
        sym_p = dict(sym)
        sym_p.update(pvals)
        for i, s in enumerate(pf.states):
            f = ex.to_sympy(ex.substitute(ex.substitute(pf.equations[s], nominal),
                                          {pf.disturbance: 0.0}), sym)
            g = sum(ex.to_sympy(pf.A[i][j], sym_p) * sym[pf.states[j]] for j in range(len(pf.states)))
            g = g + ex.to_sympy(pf.B[i], sym_p) * sym[pf.input]
            if sp.expand(f - g) != 0:
                return None
    except Exception:  # noqa: BLE001 - the numeric check stands; SymPy only adds a proof
        return None
    return "proved equal (sympy)"


def load_plant_file(path, *, origin: str | None = None) -> PlantFile:
    """Read and check the plant file at ``path``.

    Raises
    ------
    PlantFileError
        The file is missing, not TOML, or invalid (see the module documentation).
    """
    path = Path(path)
    origin = origin or str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise PlantFileError(f"plant file {origin}: cannot read it ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise PlantFileError(f"plant file {origin}: not UTF-8 text") from None
    return parse_plant_text(text, origin)


def parse_plant_text(text: str, origin: str) -> PlantFile:
    """Check the TOML text of a plant file (see :func:`load_plant_file`)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise PlantFileError(f"plant file {origin}: invalid TOML: {exc}") from None
    return parse_plant(data, origin)
