"""Plant files: a plant with a quasi-LPV form, written as data (TOML).

::

    [plant]
    name = "duffing"                # identifier [A-Za-z_][A-Za-z0-9_]*
    description = "forced Duffing oscillator"
    states = ["x1", "x2"]           # n >= 1 state names: FMU variables x[1]..x[n]
    input = "u"                     # optional (default "u"): the single control input
                                    #   (or inputs = ["tau1", "tau2"]: m inputs)
    disturbance = "w"               # optional (default "w"): the scalar disturbance
                                    #   (m inputs: disturbances = [...], default w1..wm,
                                    #   one per input channel)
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
    B = ["0", "1"]                  # m inputs: n rows of m entries, [["0", "0"], ...]

With m > 1 inputs the disturbance generator's settings ``w_offset``, ``w_amplitude``,
``w_hold`` and ``w_seed`` are lists of m values, one per input channel (default 0, 0,
1e-3 and the seeds 0..m-1).

    [region]                        # optional: the box of the states (holding 0) where
    x1 = [-2.0, 2.0]                #   the design must hold; without [[scheduling]] and
    x2 = [-5.0, 5.0]                #   [lpv] the form is derived (plant_models.embedding)

A state may be a table ``{ name = "angle", unit = "rad", description = "..." }``; an
entry of ``A`` may be a table ``{ expr = "...", integral = "..." }``: ``expr(p)`` plus
the integral over lambda in [0, 1] of ``integral(lambda p)`` (:class:`Entry`, the FTC
embedding where it has no closed form; its integrand uses only scheduling variables
that are states).  A file with ``[region]`` and no ``[lpv]`` has its nominal plant
split as ``f0(x) + g(x) u`` and checked when it is loaded
(:func:`plant_models.nominal.nominal_split`); its form is derived on use.

:func:`load_plant_file` reads (at most :data:`MAX_FILE_BYTES`), checks and compiles
it (:class:`PlantFile`, then a :class:`plant_models.base.PlantModel`).  Everything
is checked when the file is loaded, each failure a :class:`PlantFileError` of one
line naming the file, the key and what is allowed (a long value is cut,
:func:`plant_models.expressions.shown`): unknown or duplicate names and keys;
names that are no identifiers (the whole string), Python keywords, start with
``__``, or, for parameters, are reserved, a method of the parameter objects
(``nominal``, ``disturbance``) or a variable of the plant FMU (``u``, ``x``,
``w``, ``time``); numbers that are no finite doubles; texts (descriptions) with
characters XML cannot hold; units that are not unit names
(:func:`tpsmc.runtime.variables.unit_problem`); expressions outside the allowed
grammar (:mod:`plant_models.expressions`); states missing from ``[equations]``;
``A``/``B`` that use anything but scheduling variables and parameters; an empty or
reversed domain; and an LPV form that does not equal the equations with nominal
parameters and zero disturbance (compared at up to :data:`CHECK_POINTS` points
spread over the whole scheduling domain, :func:`_state_points`, the worst
mismatch reported; and symbolically when SymPy is installed and ``expand`` proves
it within its bounds, :func:`_symbolic_proof`).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from dataclasses import dataclass, field

import numpy as np

from tpsmc.files import TextFileError, check_table, parse_toml, read_text_file
from tpsmc.runtime.errors import TPSMCError
from tpsmc.runtime.variables import PLANT_OWN_NAMES, check_value, unit_problem, xml_text_problem

from . import expressions as ex
from .base import name_problem, parameter_name_problem, plant_from_module
from .expressions import shown
from .nominal import SplitError, nominal_split
from .time_limit import OutOfTime, within

__all__ = ["PlantFileError", "PlantFile", "Scheduling", "load_plant_file", "parse_plant",
           "parse_plant_text", "read_plant_text", "FORMAT_VERSION",
           "MAX_FILE_BYTES", "CHECK_POINTS", "CHECK_STRATA", "CHECK_RTOL",
           "SYMPY_MAX_TERMS", "SYMPY_MAX_BITS", "SYMPY_TIME_LIMIT"]

#: Version of the plant-file semantics (part of every plant's digest).
FORMAT_VERSION = 1

#: Largest plant (or scenario) file, in bytes: a file is read with this bound
#: (:func:`read_text_file`), never whole whatever its size.
MAX_FILE_BYTES = 1 << 20
_PLANT_KEYS = ("name", "description", "states", "input", "disturbance", "time", "x0",
               "w_offset", "w_amplitude", "w_hold", "w_seed", "internal_step", "inputs",
               "disturbances")
_TOP_KEYS = ("plant", "parameters", "equations", "scheduling", "lpv", "region", "format",
             "version")
_STATE_KEYS = ("name", "unit", "description")
#: Keys of an [lpv] entry written as a table: ``expr(p) + integral over lambda in [0, 1]
#: of integral(lambda p)`` (the FTC embedding where it has no closed form).
_ENTRY_KEYS = ("expr", "integral")
_PARAM_KEYS = ("value", "unit", "description", "min", "max", "nominal", "tunable")
_SCHED_KEYS = ("name", "expr", "domain", "description")
#: Points of the state region where the LPV form is compared with the equations (at
#: most; fewer when the states can reach only part of the scheduling domain).
CHECK_POINTS = 1000
#: Strata of each scheduling variable's domain: the points cover every stratum the
#: states can put the variable into (:func:`_state_points`).
CHECK_STRATA = 16
#: Relative tolerance of that comparison (of the sum of the terms' magnitudes).
CHECK_RTOL = 1e-9
#: Largest expansion the SymPy proof attempts, estimated before anything is expanded
#: (:func:`plant_models.expressions.expansion_size`, per equation): terms, and bits of
#: the exact numbers on the way; beyond either the proof is skipped and says why.
SYMPY_MAX_TERMS = 2000
SYMPY_MAX_BITS = 100_000
#: Seconds the SymPy proof may run (all equations together) before it gives up.
SYMPY_TIME_LIMIT = 2.0


class PlantFileError(TPSMCError, ValueError):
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
class Entry:
    """An entry of ``[lpv]`` written as a table: ``expr(p) + integral over lambda in
    [0, 1] of integrand(lambda p)``, the FTC embedding where its integral has no closed
    form; the integrand uses only scheduling variables that are states, and the integral
    is computed by Gauss-Legendre quadrature (:func:`plant_models.ftc.segment_mean`)."""

    expr: object
    integrand: object


def _entry_names(entry) -> set:
    if isinstance(entry, Entry):
        return ex.names(entry.expr) | ex.names(entry.integrand)
    return ex.names(entry)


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
        The names of the (first) input, its disturbance and the time.
    parameters : tuple of dict
        ``name, value, nominal, unit, description, min, max, tunable`` per parameter.
    equations : dict
        State -> expression tree of its derivative.
    scheduling : tuple of Scheduling
        Empty for a plant whose LPV form is derived (``[region]``, no ``[lpv]``).
    A, B : nested tuples of expression trees
        The LPV form with the parameters at their nominal values (an entry of A may be
        an :class:`Entry`); empty for a plant whose form is derived.
    x0 : tuple of float
    disturbance_defaults : dict
        ``w_offset, w_amplitude, w_hold, w_seed, internal_step``.
    definition : dict
        The normalized content (what the digest hashes; a scenario can embed it).
    digest : str
    symbolic : str
        How the LPV form was checked: ``"proved equal (sympy)"``, or ``"numerically at
        N points"`` followed by why the SymPy proof was skipped or gave up (``"; the
        symbolic proof was skipped: equation x2 expands to about 8e+05 terms, more than
        the 2000 it attempts (plant_models.plant_file.SYMPY_MAX_TERMS)"``); empty for
        a plant whose form is derived.
    region : tuple of (low, high) or None
        ``[region]``: the box of the states where a derived form must hold.
    state_units, state_descriptions : tuple of str
        Per state (``"1"`` and ``""`` unless the file gives them).
    f0, g : tuple of trees or None
        With ``[region]``: the nominal plant split as ``dx/dt = f0(x) + g(x) u``
        (:func:`plant_models.nominal.nominal_split`; the parameters whose nominal value
        is their value stay names).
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
    region: tuple | None = None
    state_units: tuple = ()
    state_descriptions: tuple = ()
    f0: tuple | None = field(default=None, repr=False)
    g: tuple | None = field(default=None, repr=False)
    inputs: tuple = ()
    disturbances: tuple = ()

    @property
    def derived(self) -> bool:
        """True when the file has no ``[lpv]``: its form is derived from [equations] and
        [region] (:mod:`plant_models.embedding`), the plant itself has none yet."""
        return not self.scheduling

    @property
    def input_names(self) -> tuple:
        """The names of the m inputs (``inputs``, or the one ``input``)."""
        return self.inputs or (self.input,)

    @property
    def disturbance_names(self) -> tuple:
        """The names of the disturbances, one per input channel."""
        return self.disturbances or (self.disturbance,)

    @property
    def n_inputs(self) -> int:
        """m, the number of inputs."""
        return len(self.input_names)

    def B_row(self, i: int) -> tuple:
        """Row ``i`` of B: the m trees of the inputs (B is a column of trees for one input,
        n rows of m trees for m > 1)."""
        return tuple(self.B[i]) if self.inputs and len(self.inputs) > 1 else (self.B[i],)

    @property
    def parameter_names(self) -> tuple:
        return tuple(p["name"] for p in self.parameters)

    def parameter_dicts(self) -> list:
        return [dict(p) for p in self.parameters]

    def nominal_values(self) -> dict:
        return {p["name"]: p["nominal"] for p in self.parameters}

    # -- the LPV form -------------------------------------------------------
    def lpv_dep(self) -> np.ndarray:
        """(n, n+m, N) bool: entry (i, j) of [A B] depends on scheduling variable k."""
        n, N = len(self.states), len(self.scheduling)
        names = [s.name for s in self.scheduling]
        dep = np.zeros((n, n + self.n_inputs, N), dtype=bool)
        if self.derived:
            return dep
        for i in range(n):
            row = list(self.A[i]) + list(self.B_row(i))
            for j, tree in enumerate(row):
                used = _entry_names(tree)
                for k, nm in enumerate(names):
                    dep[i, j, k] = nm in used
        return dep

    def lpv_dep_lists(self) -> list:
        return self.lpv_dep().astype(int).tolist()

    def lpv(self, p) -> np.ndarray:
        """``S(p) = [A(p) B(p)]``: ``p`` (N,) -> (n, n+m); (K, N) -> (K, n, n+m)."""
        if self.derived:
            raise ValueError(f"plant {self.name} has no LPV form: it is derived from its "
                             f"[equations] and [region] (plant_models.embedding, tpsmc embed, "
                             f"or a scenario's design)")
        P = np.asarray(p, dtype=float)
        single = P.ndim <= 1
        N = len(self.scheduling)
        if (single and P.size != N) or (not single and (P.ndim != 2 or P.shape[1] != N)):
            raise ValueError(f"p must have N = {N} entries per point (scheduling variables "
                             f"{[s.name for s in self.scheduling]}), got shape {P.shape}")
        P = P.reshape(-1, N)
        env = {s.name: P[:, k] for k, s in enumerate(self.scheduling)}
        n = len(self.states)
        S = np.empty((P.shape[0], n, n + self.n_inputs))
        for i in range(n):
            for j, tree in enumerate(list(self.A[i]) + list(self.B_row(i))):
                if isinstance(tree, Entry):
                    S[:, i, j] = self._entry_value(tree, env, P, f"[lpv] A[{i + 1}][{j + 1}]")
                else:
                    S[:, i, j] = np.broadcast_to(ex.evaluate(tree, env), (P.shape[0],))
        return S[0] if single else S

    def _entry_value(self, entry: Entry, env: dict, P: np.ndarray, key: str) -> np.ndarray:
        from .ftc import segment_mean
        names = [s.name for s in self.scheduling]
        K = P.shape[0]

        def integrand(Y):
            vals = ex.evaluate(entry.integrand, {nm: Y[:, k] for k, nm in enumerate(names)})
            return np.broadcast_to(np.asarray(vals, dtype=float), (Y.shape[0],))

        closed = np.broadcast_to(np.asarray(ex.evaluate(entry.expr, env), dtype=float), (K,))
        return closed + segment_mean(integrand, P, what=f"{key} integral")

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
        return dataclasses.replace(plant, lpv=None if self.derived else self.lpv,
                                   region=self.region)


def _where(origin: str, key: str) -> str:
    return f"plant file {origin}: {key}"


def _origin_text(origin) -> str:
    """``origin`` (a path) as it appears in messages: as it is when it is printable and
    at most 1000 characters, else its :func:`~plant_models.expressions.shown` form (one
    line, cut; shown again, it stays the same)."""
    origin = str(origin)
    return origin if origin.isprintable() and len(origin) <= 1000 \
        else shown(origin, 2 * ex.SHOWN_LENGTH)


def _key_name(name) -> str:
    """A user's name as part of a key in messages (an identifier as it is, else shown)."""
    return name if isinstance(name, str) and name_problem(name) is None else shown(name)


def _check_keys(origin, key, table, allowed, required=()):
    check_table(_where(origin, key), table, allowed, required, error=PlantFileError)


def _name_problem(value, check=name_problem) -> str | None:
    """``check(value)`` (:func:`plant_models.base.name_problem`), or that it names one of
    the expressions' functions."""
    problem = check(value)
    if problem is None and value in ex.FUNCTIONS:
        problem = f"it is the name of a function ({', '.join(ex.FUNCTIONS)})"
    return problem


def _ident(origin, key, value) -> str:
    problem = _name_problem(value)
    if problem is not None:
        raise PlantFileError(f"{_where(origin, key)} = {shown(value)} is not allowed: {problem}")
    return value


def _real(origin, key, value, *, positive=False, nonneg=False) -> float:
    v = math.nan
    if not isinstance(value, bool) and isinstance(value, (int, float)):
        try:
            v = float(value)
        except OverflowError:  # an integer of hundreds of digits
            v = math.inf
    if not math.isfinite(v):
        raise PlantFileError(f"{_where(origin, key)} = {shown(value)} is not allowed: it must "
                             f"be a finite number (a double: at most 1.7976931348623157e+308 "
                             f"in magnitude)")
    if positive and not v > 0.0:
        raise PlantFileError(f"{_where(origin, key)} = {shown(value)} is not allowed: it must "
                             f"be > 0")
    if nonneg and not v >= 0.0:
        raise PlantFileError(f"{_where(origin, key)} = {shown(value)} is not allowed: it must "
                             f"be >= 0")
    return v


def _text(origin, key, value, default: str = "") -> str:
    """A text of the file (a description) that the FMUs' model descriptions carry."""
    if value is None:
        return default
    if not isinstance(value, str):
        raise PlantFileError(f"{_where(origin, key)} must be a string, got {shown(value)}")
    problem = xml_text_problem(value)
    if problem is not None:
        raise PlantFileError(f"{_where(origin, key)} = {shown(value)} is not allowed: {problem}")
    return value


def _unit(origin, key, value) -> str:
    if value is None or value == "":
        return "1"
    problem = unit_problem(value)
    if problem is not None:
        raise PlantFileError(f"{_where(origin, key)} = {shown(value)} is not allowed: {problem}")
    return value


def parse_plant(data: dict, origin: str) -> PlantFile:
    """Check the content of a plant file (a dict, as read from TOML) and build a
    :class:`PlantFile`; ``origin`` names it in messages.

    Raises
    ------
    PlantFileError
    """
    origin = _origin_text(origin)
    try:
        return _parse_plant(data, origin)
    except ex.ExpressionError as exc:
        raise PlantFileError(str(exc)) from None


def _parse_plant(data: dict, origin: str) -> PlantFile:
    _check_keys(origin, "the file", data, _TOP_KEYS, required=("plant", "equations"))
    given = [k for k in ("scheduling", "lpv") if k in data]
    if len(given) == 1:
        missing = "[lpv]" if given == ["scheduling"] else "[[scheduling]]"
        raise PlantFileError(f"{_where(origin, 'the file')}: {missing} is missing; a hand-written "
                             f"LPV form needs both [[scheduling]] and [lpv] (or neither, and "
                             f"[region]: the form is then derived from [equations])")
    if not given and "region" not in data:
        raise PlantFileError(f"{_where(origin, 'the file')}: missing [[scheduling]] and [lpv], "
                             f"or [region]: write the quasi-LPV form by hand, or give the region "
                             f"of the states ([region] x1 = [low, high], ...) and tpsmc derives "
                             f"it from [equations]")
    if data.get("format", "tpsmc-plant") != "tpsmc-plant" or \
            data.get("version", FORMAT_VERSION) != FORMAT_VERSION:
        raise PlantFileError(f"{_where(origin, 'format/version')}: {shown(data.get('format'))} "
                             f"version {shown(data.get('version'))} is not a tpsmc plant (format "
                             f"'tpsmc-plant', version {FORMAT_VERSION})")
    plant = data["plant"]
    _check_keys(origin, "[plant]", plant, _PLANT_KEYS, required=("name", "states"))
    name = _ident(origin, "[plant] name", plant["name"])
    description = _text(origin, "[plant] description", plant.get("description"))
    states_raw = plant["states"]
    if not isinstance(states_raw, list) or not states_raw:
        raise PlantFileError(f"{_where(origin, '[plant] states')} must be a non-empty list of "
                             f"names, got {shown(states_raw)}")
    states, state_units, state_descriptions = [], [], []
    for j, st in enumerate(states_raw):
        key = f"[plant] states[{j + 1}]"
        if isinstance(st, dict):
            _check_keys(origin, key, st, _STATE_KEYS, required=("name",))
            states.append(_ident(origin, f"{key} name", st["name"]))
            state_units.append(_unit(origin, f"{key} unit", st.get("unit")))
            state_descriptions.append(_text(origin, f"{key} description", st.get("description")))
        else:
            states.append(_ident(origin, key, st))
            state_units.append("1")
            state_descriptions.append("")
    states = tuple(states)
    inputs, disturbances = _input_names(origin, plant, len(states))
    m = len(inputs)
    special = {"input": inputs[0], "disturbance": disturbances[0],
               "time": _ident(origin, "[plant] time", plant.get("time", "t"))}
    n = len(states)
    x0 = plant.get("x0", [0.0] * n)
    if not isinstance(x0, list) or len(x0) != n:
        raise PlantFileError(f"{_where(origin, '[plant] x0')} must be a list of n = {n} numbers, "
                             f"got {shown(x0)}")
    x0 = tuple(_real(origin, f"[plant] x0[{j + 1}]", v) for j, v in enumerate(x0))
    if m == 1:
        dist = {"w_offset": _real(origin, "[plant] w_offset", plant.get("w_offset", 0.0)),
                "w_amplitude": _real(origin, "[plant] w_amplitude",
                                     plant.get("w_amplitude", 0.0), nonneg=True),
                "w_hold": _real(origin, "[plant] w_hold", plant.get("w_hold", 1e-3),
                                positive=True),
                "internal_step": _real(origin, "[plant] internal_step",
                                       plant.get("internal_step", 1e-3), positive=True)}
        dist["w_seed"] = _seed(origin, "[plant] w_seed", plant.get("w_seed", 0))
    else:
        dist = _channel_settings(origin, plant, m)
    # parameters
    raw = data.get("parameters", {})
    _check_keys(origin, "[parameters]", raw, list(raw))
    params = []
    for pname, spec in raw.items():
        key = f"[parameters] {_key_name(pname)}"
        problem = _name_problem(pname, parameter_name_problem)
        if problem is None and pname in PLANT_OWN_NAMES:
            problem = (f"it is the name of a variable of the plant FMU "
                       f"({', '.join(PLANT_OWN_NAMES)})")
        if problem is not None:
            raise PlantFileError(f"{_where(origin, key)}: the name {shown(pname)} is not "
                                 f"allowed: {problem}")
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
        unit = _unit(origin, f"{key} unit", spec.get("unit"))
        desc = _text(origin, f"{key} description", spec.get("description")) or pname
        tunable = spec.get("tunable", True)
        if not isinstance(tunable, bool):
            raise PlantFileError(f"{_where(origin, key)} tunable must be true or false")
        params.append({"name": pname, "value": value, "nominal": nominal, "unit": unit,
                       "description": desc, "min": lo, "max": hi, "tunable": tunable})
    pnames = tuple(p["name"] for p in params)
    # scheduling
    sched_raw = data.get("scheduling", [])
    if isinstance(sched_raw, dict):
        sched_raw = [sched_raw]
    if not isinstance(sched_raw, list) or (not sched_raw and "scheduling" in data):
        raise PlantFileError(f"{_where(origin, '[[scheduling]]')}: at least one scheduling "
                             f"variable is needed ([[scheduling]] tables with name, expr, domain)")
    snames = []
    for k, s in enumerate(sched_raw):
        key = f"[[scheduling]] #{k + 1}"
        _check_keys(origin, key, s, _SCHED_KEYS, required=("name", "expr", "domain"))
        snames.append(_ident(origin, f"{key} name", s["name"]))
    # every name once
    seen = {}
    for kind, group in (("state", states), ("input", inputs),
                        ("disturbance", disturbances), ("time", [special["time"]]),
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
            raise PlantFileError(f"{_where(origin, f'{key} expr')} = {shown(s['expr'])} does not "
                                 f"depend on the states; a scheduling variable is p = p(x)")
        dom = s["domain"]
        if not isinstance(dom, list) or len(dom) != 2:
            raise PlantFileError(f"{_where(origin, f'{key} domain')} must be [low, high], got "
                                 f"{shown(dom)}")
        lo = _real(origin, f"{key} domain[1]", dom[0])
        hi = _real(origin, f"{key} domain[2]", dom[1])
        if not lo < hi:
            raise PlantFileError(f"{_where(origin, f'{key} domain')} = {shown(dom)} is empty or "
                                 f"reversed: it must be [low, high] with low < high")
        sdesc = _text(origin, f"{key} description", s.get("description"))
        scheds.append(Scheduling(sname, tree, (lo, hi), sdesc, ex.substitute(tree, nominal)))
    # equations
    eqs_raw = data["equations"]
    _check_keys(origin, "[equations]", eqs_raw, states)
    missing = [s for s in states if s not in eqs_raw]
    if missing:
        raise PlantFileError(f"{_where(origin, '[equations]')}: state(s) {missing} missing; "
                             f"[equations] needs one expression dx/dt per state "
                             f"({', '.join(states)})")
    eq_names = set(states) | set(pnames) | set(inputs) | set(disturbances) | {special["time"]}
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
    region = None if "region" not in data else _parse_region(origin, data["region"], states)
    if region is not None and m > 1:
        raise PlantFileError(f"{_where(origin, '[region]')}: the LPV form is derived for plants "
                             f"of one input; plant {name} has m = {m} inputs "
                             f"({', '.join(inputs)}): write its form by hand ([[scheduling]] "
                             f"and [lpv], B of n rows of m entries)")
    if "lpv" in data:
        A, B, A_raw, B_raw = _parse_lpv(origin, data["lpv"], states, inputs, scheds, pnames,
                                        set(seen), nominal)
    else:
        A, B, A_raw, B_raw = (), (), None, None
    split = None
    if region is not None:
        try:
            split = nominal_split(equations, states, special["input"], special["disturbance"],
                                  special["time"], params, region,
                                  {st: eqs_raw[st] for st in states})
        except SplitError as exc:
            raise PlantFileError(f"plant file {origin}: {exc}") from None
    if any(u != "1" for u in state_units) or any(state_descriptions):
        states_def = [{"name": st, "unit": un, **({"description": de} if de else {})}
                      for st, un, de in zip(states, state_units, state_descriptions)]
    else:
        states_def = list(states)
    definition = {
        "format": "tpsmc-plant", "version": FORMAT_VERSION,
        "plant": {"name": name, "description": description, "states": states_def,
                  **(special if m == 1 else {"inputs": list(inputs),
                                              "disturbances": list(disturbances),
                                              "time": special["time"]}),
                  "x0": list(x0), **dist},
        "parameters": {p["name"]: {k: v for k, v in p.items() if k != "name" and v is not None}
                       for p in params},
        "equations": {s: _canonical(eqs_raw[s]) for s in states},
        "scheduling": [{"name": s.name, "expr": _canonical(r["expr"]), "domain": list(s.domain),
                        **({"description": s.description} if s.description else {})}
                       for s, r in zip(scheds, sched_raw)],
    }
    if A_raw is not None:
        definition["lpv"] = {"A": [[_canonical(a) for a in row] for row in A_raw],
                             "B": [_canonical(b) if m == 1 else [_canonical(e) for e in b]
                                   for b in B_raw]}
    else:
        del definition["scheduling"]
    if region is not None:
        definition["region"] = {st: list(b) for st, b in zip(states, region)}
    digest = hashlib.sha256(json.dumps(definition, sort_keys=True).encode()).hexdigest()
    pf = PlantFile(name, description, origin, states, special["input"], special["disturbance"],
                   special["time"], tuple(params), equations, tuple(scheds), A, B, x0, dist,
                   definition, digest, region=region, state_units=tuple(state_units),
                   state_descriptions=tuple(state_descriptions),
                   f0=None if split is None else split[0], g=None if split is None else split[1],
                   inputs=inputs if m > 1 else (), disturbances=disturbances if m > 1 else ())
    if A_raw is not None:
        object.__setattr__(pf, "symbolic", _check_lpv(pf))
    return pf


def _canonical(text):
    if isinstance(text, dict):
        return {k: _canonical(v) for k, v in text.items()}
    return text.strip() if isinstance(text, str) else repr(float(text))


def _parse_region(origin, raw, states) -> tuple:
    """The ``[region]`` table: ``state = [low, high]`` for every state, low <= 0 <= high."""
    _check_keys(origin, "[region]", raw, states)
    missing = [st for st in states if st not in raw]
    if missing:
        raise PlantFileError(f"{_where(origin, '[region]')}: state(s) {missing} missing; [region] "
                             f"bounds every state: {', '.join(f'{st} = [low, high]' for st in states)}")
    out = []
    for st in states:
        key = f"[region] {st}"
        b = raw[st]
        if not isinstance(b, list) or len(b) != 2:
            raise PlantFileError(f"{_where(origin, key)} must be [low, high], got {shown(b)}")
        lo, hi = _real(origin, f"{key}[1]", b[0]), _real(origin, f"{key}[2]", b[1])
        if not lo < hi:
            raise PlantFileError(f"{_where(origin, key)} = {shown(b)} is empty or reversed: it must "
                                 f"be [low, high] with low < high")
        if not lo <= 0.0 <= hi:
            raise PlantFileError(f"{_where(origin, key)} = {shown(b)} does not hold 0: the region "
                                 f"must hold the origin, the nominal equilibrium (the derived "
                                 f"form integrates along the segment from 0 to x)")
        out.append((lo, hi))
    return tuple(out)


def _parse_lpv(origin, lpv, states, inputs, scheds, pnames, seen, nominal):
    """``[lpv]``: the trees of A and B (nominal parameters; an entry written as a table
    is an :class:`Entry`) and the raw values."""
    _check_keys(origin, "[lpv]", lpv, ("A", "B"), required=("A", "B"))
    m = len(inputs)
    A_raw, B_raw = lpv["A"], lpv["B"]
    if not isinstance(A_raw, list) or len(A_raw) != len(states) or \
            not all(isinstance(r, list) and len(r) == len(states) for r in A_raw):
        raise PlantFileError(f"{_where(origin, '[lpv] A')} must be n x n = {len(states)} x "
                             f"{len(states)} expressions (a list of rows)")
    if m == 1 and isinstance(B_raw, list) and all(isinstance(b, list) and len(b) == 1
                                                  for b in B_raw):
        B_raw = [b[0] for b in B_raw]  # a column written as [[b1], [b2], ...]
    if m == 1 and (not isinstance(B_raw, list) or len(B_raw) != len(states)
                   or any(isinstance(b, list) for b in B_raw)):
        raise PlantFileError(f"{_where(origin, '[lpv] B')} must be n = {len(states)} expressions "
                             f"(single input: one per state, or n rows of one, [[b1], [b2], ...])")
    if m > 1 and (not isinstance(B_raw, list) or len(B_raw) != len(states) or
                  not all(isinstance(r, list) and len(r) == m for r in B_raw)):
        raise PlantFileError(f"{_where(origin, '[lpv] B')} must be n x m = {len(states)} x {m} "
                             f"expressions (a list of n rows of m entries, one column per input "
                             f"{', '.join(inputs)}), got {shown(B_raw)}")
    snames = [sc.name for sc in scheds]
    lpv_names = set(snames) | set(pnames)
    state_scheds = {sc.name for sc in scheds if isinstance(sc.expr, ex.Name)
                    and sc.expr.id in states}

    def lpv_tree(text, key):
        where = _where(origin, key)
        try:
            tree = ex.parse(text, where, seen)
        except ex.ExpressionError:
            tree = None
        if tree is not None:
            bad = sorted(ex.names(tree) - lpv_names)
            if bad:
                raise PlantFileError(
                    f"{where} = {shown(text)} uses {', '.join(bad)}: A and B may depend only on "
                    f"the scheduling variables ({', '.join(snames)}) and the parameters"
                    + (f" ({', '.join(pnames)})" if pnames else ""))
        return ex.substitute(ex.parse(text, where, lpv_names), nominal)

    def entry(value, key):
        if not isinstance(value, dict):
            return lpv_tree(value, key)
        _check_keys(origin, key, value, _ENTRY_KEYS, required=("integral",))
        integrand = lpv_tree(value["integral"], f"{key} integral")
        scaled = sorted(ex.names(integrand) & (set(snames) - state_scheds))
        if scaled:
            raise PlantFileError(
                f"{_where(origin, f'{key} integral')} = {shown(value['integral'])} uses "
                f"{', '.join(scaled)}, which is no state: the integral runs along the segment "
                f"from 0 to x (lambda x for lambda in [0, 1]), so it may use only the "
                f"scheduling variables that are states (p = x_j)")
        return Entry(lpv_tree(value.get("expr", 0.0), f"{key} expr"), integrand)

    A = tuple(tuple(entry(A_raw[i][j], f"[lpv] A[{i + 1}][{j + 1}]")
                    for j in range(len(states))) for i in range(len(states)))
    if m == 1:
        B = tuple(lpv_tree(B_raw[i], f"[lpv] B[{i + 1}]") for i in range(len(states)))
    else:
        B = tuple(tuple(lpv_tree(B_raw[i][j], f"[lpv] B[{i + 1}][{j + 1}]") for j in range(m))
                  for i in range(len(states)))
    return A, B, A_raw, B_raw


def _input_names(origin, plant: dict, n: int) -> tuple:
    """``(inputs, disturbances)``: the names of the m inputs (``input = "u"``, or
    ``inputs = [...]``) and of their disturbances (one: ``disturbance``, default ``w``; m > 1:
    ``disturbances``, default ``w1..wm``)."""
    for one, many in (("input", "inputs"), ("disturbance", "disturbances")):
        if one in plant and many in plant:
            raise PlantFileError(f"{_where(origin, f'[plant] {one}')} and {many} are both given: "
                                 f"name one input with {one} = \"...\", or m inputs with "
                                 f"{many} = [...]")
    if "inputs" not in plant:
        inputs = (_ident(origin, "[plant] input", plant.get("input", "u")),)
    else:
        raw = plant["inputs"]
        if not isinstance(raw, list) or not raw:
            raise PlantFileError(f"{_where(origin, '[plant] inputs')} must be a non-empty list of "
                                 f"names, got {shown(raw)}")
        inputs = tuple(_ident(origin, f"[plant] inputs[{j + 1}]", u) for j, u in enumerate(raw))
    m = len(inputs)
    if m > n:
        raise PlantFileError(f"{_where(origin, '[plant] inputs')}: m = {m} inputs for n = {n} "
                             f"states is not allowed: the m x m matrix C B(p) of the sliding "
                             f"surface (C m x n, B(p) n x m) has rank <= n < m and is never "
                             f"invertible; a plant has at most as many inputs as states")
    if m == 1:
        if "disturbances" in plant:
            raw = plant["disturbances"]
            if not isinstance(raw, list) or len(raw) != 1:
                raise PlantFileError(f"{_where(origin, '[plant] disturbances')} must be a list of "
                                     f"m = 1 name (one per input), got {shown(raw)}")
            return inputs, (_ident(origin, "[plant] disturbances[1]", raw[0]),)
        return inputs, (_ident(origin, "[plant] disturbance", plant.get("disturbance", "w")),)
    if "disturbance" in plant:
        raise PlantFileError(f"{_where(origin, '[plant] disturbance')}: a plant with m = {m} "
                             f"inputs has one disturbance per input channel: name them with "
                             f"disturbances = [...] (m names; default "
                             f"{', '.join(f'w{j + 1}' for j in range(m))})")
    raw = plant.get("disturbances", [f"w{j + 1}" for j in range(m)])
    if not isinstance(raw, list) or len(raw) != m:
        raise PlantFileError(f"{_where(origin, '[plant] disturbances')} must be a list of m = {m} "
                             f"names (one per input channel), got {shown(raw)}")
    return inputs, tuple(_ident(origin, f"[plant] disturbances[{j + 1}]", w)
                         for j, w in enumerate(raw))


def _seed(origin, key: str, seed) -> int:
    """A disturbance seed: an integer in the range of the plant FMU's FMI Integer."""
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise PlantFileError(f"{_where(origin, key)} = {shown(seed)} must be an integer")
    try:  # the plant FMUs' w_seed is an FMI Integer
        return check_value(_where(origin, key), "Integer", seed)
    except ValueError as exc:
        raise PlantFileError(str(exc)) from None


def _channel_settings(origin, plant: dict, m: int) -> dict:
    """The disturbance settings of m > 1 input channels (lists of m values) and
    ``internal_step``."""
    out = {}
    for key, default, kw in (("w_offset", 0.0, {}), ("w_amplitude", 0.0, {"nonneg": True}),
                             ("w_hold", 1e-3, {"positive": True})):
        raw = plant.get(key, [default] * m)
        if not isinstance(raw, list) or len(raw) != m:
            raise PlantFileError(f"{_where(origin, f'[plant] {key}')} must be a list of m = {m} "
                                 f"numbers (one per input channel), got {shown(raw)}")
        out[key] = [_real(origin, f"[plant] {key}[{j + 1}]", v, **kw) for j, v in enumerate(raw)]
    out["internal_step"] = _real(origin, "[plant] internal_step",
                                 plant.get("internal_step", 1e-3), positive=True)
    raw = plant.get("w_seed", list(range(m)))
    if not isinstance(raw, list) or len(raw) != m:
        raise PlantFileError(f"{_where(origin, '[plant] w_seed')} must be a list of m = {m} "
                             f"integers (one seed per input channel), got {shown(raw)}")
    out["w_seed"] = [_seed(origin, f"[plant] w_seed[{j + 1}]", v) for j, v in enumerate(raw)]
    return {k: out[k] for k in ("w_offset", "w_amplitude", "w_hold", "internal_step", "w_seed")}


#: Candidate states drawn per scale of the search (at most _SCALES scales), and in the
#: box the found ones span.
_SCALES = 12
_SEARCH = 1000
_DENSE = 6000
#: Largest number of corner directions of the scheduling domain the points include.
_CORNERS = 256


def _state_points(pf: PlantFile, rng) -> tuple:
    """States where every scheduling variable lies in its domain, spread over it.

    The states that enter a scheduling variable are searched in boxes of every scale
    around the origin (half-widths ``10**-3`` to ``10**2`` times the largest bound of
    the domains, at least 1: ``p1 = 100*x1`` on [-1, 1] needs |x1| <= 0.01,
    ``p1 = x1/100`` reaches |x1| = 100),
    then drawn densely in the box the found ones span; ``p(x)`` may be nonlinear
    (``p1 = x1**2`` on [0, 4]: x1 in [-2, 2]), and only the values it takes count.
    Among these candidates the points are chosen so that they hold

    * the candidates farthest towards each face and each corner of the domain box
      (the least and the largest value of every variable, and of their combinations;
      at most :data:`_CORNERS` corners),
    * candidates in each of :data:`CHECK_STRATA` equal strata of every variable's
      domain that the states reach (half of the points),
    * then candidates drawn uniformly in the box the found states span, at random,
      :data:`CHECK_POINTS` in all.

    States that enter no scheduling variable (the LPV form must hold for any value of
    them) take values of every magnitude, ``10**-2`` to ``10**2`` times that bound (at
    most ``10**6``), of either sign.

    Returns
    -------
    (X, P) : arrays (K, n) and (K, N)
        The states and their scheduling variables.
    """
    n, N = len(pf.states), len(pf.scheduling)
    used = set().union(*(ex.names(s.nominal_expr) for s in pf.scheduling))
    sched = [j for j, nm in enumerate(pf.states) if nm in used]
    free = [j for j in range(n) if j not in sched]
    lo = np.array([s.domain[0] for s in pf.scheduling])
    hi = np.array([s.domain[1] for s in pf.scheduling])
    reach = float(max(1.0, np.abs(lo).max(), np.abs(hi).max()))

    def scheduling(Xs):
        env = {pf.states[j]: Xs[:, c] for c, j in enumerate(sched)}
        P = np.column_stack([np.broadcast_to(np.asarray(ex.evaluate(s.nominal_expr, env),
                                                        dtype=float), (len(Xs),))
                             for s in pf.scheduling])
        with np.errstate(invalid="ignore"):
            ok = np.all(np.isfinite(P) & (P >= lo) & (P <= hi), axis=1)
        return Xs[ok], P[ok]

    top = math.log10(reach) + 2.0  # scales 10**-3 .. 100 * reach, at most _SCALES of them
    found = [scheduling(rng.uniform(-r, r, size=(_SEARCH, len(sched))))
             for r in 10.0 ** np.linspace(-3.0, top, min(_SCALES, int(top) + 4))]
    Xs = np.concatenate([f[0] for f in found])
    if len(Xs) < 10:
        raise PlantFileError(
            f"plant file {pf.origin}: found no states where the scheduling variables lie in "
            f"their domains ({', '.join(f'{s.name} in {list(s.domain)}' for s in pf.scheduling)}); "
            f"check the [[scheduling]] expressions and domains")
    a, b = Xs.min(axis=0), Xs.max(axis=0)
    pad = 0.05 * (b - a) + 1e-12 * reach
    dense = scheduling(rng.uniform(a - pad, b + pad, size=(_DENSE, len(sched))))
    Xs = np.concatenate([Xs, dense[0]])
    P = np.concatenate([f[1] for f in found] + [dense[1]])
    U = (P - lo) / (hi - lo)  # in [0, 1]
    key = rng.random(len(Xs))  # a random order of the candidates
    chosen = np.zeros(len(Xs), dtype=bool)
    # faces and corners: the candidates farthest towards each (centred coordinates)
    faces = np.concatenate([np.eye(N), -np.eye(N)])
    if 2 ** N <= _CORNERS:
        corners = ((np.arange(2 ** N)[:, None] >> np.arange(N)) & 1) * 2.0 - 1.0
    else:
        corners = rng.choice([-1.0, 1.0], size=(_CORNERS, N))
    chosen[np.argmax((U - 0.5) @ np.concatenate([faces, corners]).T, axis=0)] = True
    # strata of every variable's domain (half of the points): the first ones in random order
    per = max(1, CHECK_POINTS // (2 * N * CHECK_STRATA))
    for k in range(N):
        strata = np.minimum((U[:, k] * CHECK_STRATA).astype(int), CHECK_STRATA - 1)
        order = np.lexsort((key, strata))
        ranked = strata[order]
        rank = np.arange(len(order)) - np.searchsorted(ranked, ranked, side="left")
        chosen[order[rank < per]] = True
    # the rest at random among the dense candidates (uniform over the box of the states
    # found; the search's small scales would crowd the origin)
    rest = np.flatnonzero(~chosen[len(Xs) - len(dense[0]):]) + len(Xs) - len(dense[0])
    if rest.size < CHECK_POINTS:
        rest = np.flatnonzero(~chosen)
    more = max(0, CHECK_POINTS - int(chosen.sum()))
    chosen[rest[np.argsort(key[rest])[:more]]] = True
    picks = np.flatnonzero(chosen)
    K = len(picks)
    X = np.zeros((K, n))
    X[:, sched] = Xs[picks]
    if free:
        X[:, free] = rng.choice([-1.0, 1.0], size=(K, len(free))) * min(reach, 1e6) * \
            10.0 ** rng.uniform(-2.0, 2.0, size=(K, len(free)))
    return X, P[picks]


def _fmt(a) -> str:
    return "[" + ", ".join(f"{v:.6g}" for v in np.atleast_1d(a)) + "]"


def _check_lpv(pf: PlantFile) -> str:
    """Compare the LPV form with the equations (nominal parameters, zero disturbance) at
    the points of :func:`_state_points`, with inputs of every magnitude and times up to
    1000; a mismatch reports the worst point (the largest difference relative to the
    tolerance).  Returns how the form was checked (:attr:`PlantFile.symbolic`)."""
    rng = np.random.default_rng(20130726)
    X, P = _state_points(pf, rng)
    K, n = X.shape
    t = np.where(rng.uniform(size=K) < 0.1, 0.0, 10.0 ** rng.uniform(-2.0, 3.0, size=K))
    m = pf.n_inputs
    U = rng.choice([-1.0, 1.0], size=(K, m)) * 10.0 ** rng.uniform(-2.0, 1.0, size=(K, m)) * \
        (1.0 + np.abs(X).max(axis=1))[:, None]
    u = U[:, 0]
    env = {s: X[:, j] for j, s in enumerate(pf.states)}
    env.update(pf.nominal_values())
    env.update({pf.time: t, **{nm: U[:, j] for j, nm in enumerate(pf.input_names)},
                **{nm: 0.0 for nm in pf.disturbance_names}})
    S = pf.lpv(P)
    F, G = np.empty((n, K)), np.empty((n, K))
    excess = np.zeros((n, K))  # |f - g| / tolerance where they differ; inf: one is not finite
    with np.errstate(all="ignore"):
        for i, s in enumerate(pf.states):
            f = np.broadcast_to(ex.evaluate(pf.equations[s], env), (K,))
            terms = S[:, i, :n] * X
            inputs = S[:, i, n:] * U
            g = terms.sum(axis=1) + inputs.sum(axis=1)
            tol = CHECK_RTOL * (np.abs(terms).sum(axis=1) + np.abs(inputs).sum(axis=1)
                                + np.abs(f)) + 1e-12
            finite = np.isfinite(f) & np.isfinite(g)
            # an infinite value on one side only (9**9**9 = inf) is a mismatch, and so is NaN
            bad = ~((f == g) | (finite & (np.abs(f - g) <= tol)))
            excess[i] = np.where(bad, np.where(finite, np.abs(f - g) / tol, np.inf), 0.0)
            F[i], G[i] = f, g
    if excess.any():
        i, q = np.unravel_index(int(np.argmax(excess)), excess.shape)
        s = pf.states[i]
        n_bad = int(np.count_nonzero(excess.any(axis=0)))
        raise PlantFileError(
            f"plant file {pf.origin}: [lpv] does not equal [equations] with nominal "
            f"parameters and zero disturbance: equation {s} at x = {_fmt(X[q])}, "
            + (f"{pf.input} = {u[q]:.6g}" if m == 1 else
               f"({', '.join(pf.input_names)}) = {_fmt(U[q])}")
            + f", {pf.time} = {t[q]:.6g} "
            f"({', '.join(sc.name for sc in pf.scheduling)} = {_fmt(P[q])}): [equations] "
            f"gives {F[i, q]:.10g}, A(p) x + B(p) u gives {G[i, q]:.10g} (difference "
            f"{F[i, q] - G[i, q]:.3g}; the largest relative difference, at one of the {n_bad} "
            f"of {K} points checked where they differ)")
    proved, why = _symbolic_proof(pf)
    return "proved equal (sympy)" if proved else f"numerically at {K} points; {why}"


def _symbolic_proof(pf: PlantFile) -> tuple[bool, str]:
    """``(True, "")`` when SymPy's ``expand`` shows that [lpv] equals [equations] (nominal
    parameters, zero disturbance), else ``(False, why not)``.

    Bounded: each equation's :func:`~plant_models.expressions.expansion_size` is
    estimated before SymPy sees it (at most :data:`SYMPY_MAX_BITS` bits before the
    difference is built, at most :data:`SYMPY_MAX_TERMS` terms before it is expanded;
    a difference that cancels as it is built needs no expansion), and the proof runs
    at most :data:`SYMPY_TIME_LIMIT` seconds."""
    try:
        import sympy as sp
    except ImportError:
        return False, 'no symbolic proof: SymPy is not installed (pip install "tpsmc[symbolic]")'
    for i, row in enumerate(pf.A):
        for j, entry in enumerate(row):
            if isinstance(entry, Entry):
                return False, (f"no symbolic proof: [lpv] A[{i + 1}][{j + 1}] is an integral "
                               f"(computed by Gauss-Legendre quadrature)")
    pvals = {s.name: s.nominal_expr for s in pf.scheduling}
    nominal = pf.nominal_values()
    differences = []
    for i, s in enumerate(pf.states):
        f = ex.substitute(ex.substitute(pf.equations[s], nominal),
                          {nm: 0.0 for nm in pf.disturbance_names})
        g = None
        for b, nm in reversed(list(zip(pf.B_row(i), pf.input_names))):
            term = ex.Bin("*", ex.substitute(b, pvals), ex.Name(nm))
            g = term if g is None else ex.Bin("+", term, g)
        for j in reversed(range(len(pf.states))):
            g = ex.Bin("+", ex.Bin("*", ex.substitute(pf.A[i][j], pvals),
                                   ex.Name(pf.states[j])), g)
        diff = ex.Bin("-", f, g)
        terms, bits = ex.expansion_size(diff)
        if bits > SYMPY_MAX_BITS:
            return False, (f"the symbolic proof was skipped: equation {s} computes numbers of "
                           f"about {bits:.2g} bits, more than the {SYMPY_MAX_BITS} it "
                           f"attempts (plant_models.plant_file.SYMPY_MAX_BITS)")
        differences.append((s, diff, terms))
    symbols = {nm: sp.Symbol(nm, real=True) for nm in
               (*pf.states, *pf.input_names, *pf.disturbance_names, pf.time,
                *pf.parameter_names)}

    def prove():  # -> None (equal) or (equation, why not)
        for s, diff, terms in differences:
            d = ex.to_sympy(diff, symbols)  # equal terms cancel as SymPy builds it
            if d == 0:
                continue
            if terms > SYMPY_MAX_TERMS:
                return s, (f"the symbolic proof was skipped: equation {s} expands to about "
                           f"{terms:.2g} terms, more than the {SYMPY_MAX_TERMS} it attempts "
                           f"(plant_models.plant_file.SYMPY_MAX_TERMS)")
            if sp.expand(d) != 0:
                return s, (f"no symbolic proof: SymPy's expand does not reduce equation {s} "
                           f"minus its LPV form to 0")
        return None

    try:
        unequal = within(SYMPY_TIME_LIMIT, prove)
    except OutOfTime:
        sp.core.cache.clear_cache()  # nothing half-computed stays for later proofs
        return False, (f"the symbolic proof gave up after {SYMPY_TIME_LIMIT:g} s "
                       f"(plant_models.plant_file.SYMPY_TIME_LIMIT)")
    except Exception as exc:  # noqa: BLE001 - the numeric check stands; SymPy only adds a proof
        return False, f"no symbolic proof: SymPy failed ({type(exc).__name__})"
    if unequal is not None:
        return False, unequal[1]
    return True, ""


def load_plant_file(path, *, origin: str | None = None) -> PlantFile:
    """Read and check the plant file at ``path`` (at most :data:`MAX_FILE_BYTES`).

    Raises
    ------
    PlantFileError
        The file is missing, too large, not TOML, or invalid (see the module
        documentation).
    """
    return parse_plant_text(read_plant_text(path, origin=origin), origin or str(path))


def read_plant_text(path, *, origin: str | None = None) -> str:
    """The text of the plant file at ``path`` (:func:`read_text_file`), or a
    PlantFileError naming it (``origin``, default the path)."""
    try:
        return read_text_file(path, MAX_FILE_BYTES, "plant_models.plant_file.MAX_FILE_BYTES")
    except TextFileError as exc:
        raise PlantFileError(f"plant file {_origin_text(origin or str(path))}: {exc}") from None


def parse_plant_text(text: str, origin: str) -> PlantFile:
    """Check the TOML text of a plant file (see :func:`load_plant_file`)."""
    origin = _origin_text(origin)
    try:
        data = parse_toml(text)
    except ValueError as exc:
        raise PlantFileError(f"plant file {origin}: {exc}") from None
    return parse_plant(data, origin)
