"""The variable tables of the controller and plant FMUs: the single source of truth.

Each FMU declares its variables here, once, as data: a tuple of
:class:`Variable` records (name, value reference, causality, variability,
type, start, unit, description, initial, the library field it maps to, and
the model-structure dependencies).  Everything else reads these tables:

* the PythonFMU glue (``fmu_src/``) registers the variables in table order,
  so the value reference of a variable is its position in the table
  (PythonFMU numbers variables in registration order);
* :mod:`tpsmc.export.model_description` writes ``modelDescription.xml`` from them;
* :mod:`tpsmc.runtime.units` maps values to the library's objects through
  :attr:`Variable.field` and :attr:`Variable.index`;
* the native (C) build generates its tables from them (:mod:`tpsmc.export.native`);
* :func:`closed_loop_wiring` derives the closed loop's connections from them.

**The order of a table is part of the FMU interface** (value references);
append, never insert or reorder, when the interface grows.

Controller (TP-PDC + adaptive SMC, ``n`` states, ``r`` vertices, single input),
value references in this order::

    x[1..n]            input      continuous  plant state sample
    xd[1..n]           input      continuous  reference (added to the internal one)
    u, u_eq, u_as,     output     continuous  ControlOutput fields
    sigma, k
    C[1..n]            parameter  fixed       SMCParams.C
    k0                 parameter  fixed       SMCParams.k0
    kbar, psi, eps, mu parameter  tunable     SMCParams
    surface            parameter  fixed       Integer: 0 conventional, 1 integral (11)
    adaptation         parameter  fixed       Integer: 0 fixed, 1 linear (13), 2 sigma (22)
    internal_step      parameter  fixed       SMCParams.internal_step
    K[i,j]             parameter  tunable     PDC gain of vertex i, state j (i slowest)
    ref_offset[1..n],  parameter  tunable     internal harmonic reference
    ref_sin[1..n],
    ref_cos[1..n],
    ref_omega
    metrics_start_time, parameter  fixed   MetricSettings (the online study metrics)
    sigma_band, settle_band,
    divergence_bound
    ise_x, ise_e, ...  output     discrete    RunMetrics (tpsmc.runtime.metrics)
    sample_period      parameter  fixed       SMCParams.sample_period (s; 0 = every
                                              communication point)
    computation_delay  parameter  fixed       Integer: 0 none, 1 one sample

The reference used by the controller at time ``t`` is
``xd_used(t) = xd + ref_offset + ref_sin sin(ref_omega t) + ref_cos cos(ref_omega t)``
(:class:`tpsmc.runtime.reference.HarmonicReference`); it enters the conventional
surface only.

Plant (``plant_models`` plant with ``n`` states), value references in this order::

    u                  input      continuous  control input
    x[1..n]            output     continuous  plant state (no direct feedthrough)
    w                  output     continuous  disturbance sample (see fmu_runtime)
    <params fields>    parameter  fixed/tunable   the fields of plant.params_type,
                                               in dataclass order, arrays 1-based
    der(x[1..n])       local      continuous  dx/dt (the native plant FMU only, which has
                                              Model Exchange beside Co-Simulation:
                                              ``plant_variables(..., state_derivatives=True)``)

All names follow the library field names; arrays in FMI structured notation
(``x[1]``, ``K[2,3]``), 1-based.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from typing import Any

from .control import Adaptation, ControlOutput, Surface, Switching
from .errors import shown
from .metrics import ONLINE_METRICS, MetricSettings

__all__ = [
    "Variable", "LOG_CATEGORIES", "LOG_DIVERGED", "SURFACE_CODES", "ADAPTATION_CODES", "UNITS",
    "SWITCHING_CODES", "CONTROL_OUTPUTS", "STATE", "CONTROL", "DISTURBANCE", "Wiring",
    "closed_loop_wiring", "element", "state_count", "input_count", "channel",
    "controller_variables", "plant_variables", "CHANNEL_METRIC_OUTPUTS",
    "check_table", "check_value", "INTEGER_RANGES", "REAL_RANGES", "METRIC_OUTPUTS",
    "TIME", "PLANT_OWN_NAMES", "unit_problem", "MAX_UNIT_LENGTH", "xml_text_problem",
]

#: Integer codes of the ``surface`` parameter (the values of :class:`tpsmc.runtime.control.Surface`).
SURFACE_CODES = {int(m): m.name.lower() for m in Surface}
#: Integer codes of the ``adaptation`` parameter (the values of
#: :class:`tpsmc.runtime.control.Adaptation`).
ADAPTATION_CODES = {int(m): m.name.lower() for m in Adaptation}
#: Integer codes of the ``switching`` parameter of a controller with m > 1 inputs (the values
#: of :class:`tpsmc.runtime.control.Switching`).
SWITCHING_CODES = {int(m): m.name.lower() for m in Switching}
#: The controller's outputs, in table order: the fields of :class:`tpsmc.runtime.control.ControlOutput`.
CONTROL_OUTPUTS = ControlOutput._fields

#: The log category of the errors that mean the closed loop diverged (a scheduling variable
#: left the TP domain, the plant state or the controller memory became non-finite): the
#: FMUs' typed failure cause (status fmi2Error), read by hosts such as the studies.
LOG_DIVERGED = "logDiverged"

#: The log categories of both FMUs (name -> description), in the model description.
LOG_CATEGORIES = {
    "logStatusWarning": "Log messages with fmi2Warning status.",
    "logStatusError": "Log messages with fmi2Error status: invalid parameter values, refused "
                      "or failed steps, invalid calls.",
    LOG_DIVERGED: "Log messages with fmi2Error status that mean the closed loop diverged: a "
                  "scheduling variable outside the TP domain, a non-finite plant state or "
                  "controller memory.",
    "logAll": "Log all messages.",
}

#: Units with known SI base-unit exponents (FMI 2.0 BaseUnit): name -> exponents.  Any
#: other well-formed unit name (:func:`unit_problem`: a plant file's ``"N/m3"``,
#: ``"rad"``) is declared in the model description's UnitDefinitions without base units,
#: which FMI allows.
UNITS = {
    "1": {},
    "s": {"s": 1},
    "1/s": {"s": -1},
    "rad/s": {"s": -1, "rad": 1},
}
#: Longest unit name (characters).
MAX_UNIT_LENGTH = 64
_UNIT_SYMBOLS = "./*^-+()%°_"


#: Characters XML 1.0 cannot hold, not even as character references (its ``Char``
#: production): the C0 controls but tab, newline and carriage return, the surrogates,
#: U+FFFE and U+FFFF.
_NOT_XML = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\ud800-\udfff\ufffe\uffff]")


def xml_text_problem(text: str) -> str | None:
    """Why ``text`` cannot be written into an XML 1.0 document (None: it can): the first
    character XML does not allow, named by its code point (tab, newline and carriage
    return are written as character references)."""
    m = _NOT_XML.search(text)
    if m is None:
        return None
    return (f"character U+{ord(m.group()):04X} at position {m.start() + 1} is not allowed "
            f"in XML 1.0 (a model description cannot hold it)")


def unit_problem(unit) -> str | None:
    """Why ``unit`` cannot be a unit name (None: it can).

    A unit name is 1 to :data:`MAX_UNIT_LENGTH` characters, each a letter or digit (of
    any script: ``"µm"``, ``"m²"``) or one of ``. / * ^ - + ( ) % ° _``:
    ``"N/m3"``, ``"kg.m2"``, ``"m/s^2"``, ``"rad"``, ``"1"``.  No spaces, quotes or
    control characters.
    """
    if not isinstance(unit, str) or not unit:
        return "a unit is a non-empty string"
    if len(unit) > MAX_UNIT_LENGTH:
        return f"a unit has at most {MAX_UNIT_LENGTH} characters, this one {len(unit)}"
    bad = next((c for c in unit if not (c.isalnum() or c in _UNIT_SYMBOLS)), None)
    if bad is not None:
        return (f"the character {bad!r} is not allowed in a unit (letters, digits and "
                f"{' '.join(_UNIT_SYMBOLS)})")
    return None

_CAUSALITIES = ("parameter", "input", "output", "local")
_VARIABILITIES = ("fixed", "tunable", "discrete", "continuous")
_TYPES = ("Real", "Integer", "Boolean")

# ---------------------------------------------------------------------------
# FMI types: the one check of a value given to a variable

#: Range of each FMI integer type, ``(lowest, highest)``: FMI 2.0's Integer and
#: Enumeration are 32-bit ``int``; FMI 3.0 names the width (an FMI 3.0 Enumeration is
#: an Int64).
INTEGER_RANGES = {
    "Integer": (-2**31, 2**31 - 1), "Enumeration": (-2**31, 2**31 - 1),
    "Int8": (-2**7, 2**7 - 1), "UInt8": (0, 2**8 - 1),
    "Int16": (-2**15, 2**15 - 1), "UInt16": (0, 2**16 - 1),
    "Int32": (-2**31, 2**31 - 1), "UInt32": (0, 2**32 - 1),
    "Int64": (-2**63, 2**63 - 1), "UInt64": (0, 2**64 - 1),
}
#: Largest magnitude of each FMI real type (values must be finite).
REAL_RANGES = {"Real": 1.7976931348623157e308, "Float64": 1.7976931348623157e308,
               "Float32": 3.4028234663852886e38}
_BITS = {"Integer": 32, "Enumeration": 32}


def _bound(text, convert):
    if text is None or text == "":
        return None
    try:
        return convert(text)
    except (TypeError, ValueError, OverflowError):
        return None


def check_value(name: str, fmi_type: str, value, *, min=None, max=None):
    """``value`` as the Python value of FMI type ``fmi_type``, or a ValueError.

    The one check of a value that goes to an FMU variable: the master
    (:meth:`tpsmc.cosim.SystemVariables.coerce`, which the SSP export, the
    container FMU and the studies call) and the variable tables' start values
    all use it, so a value out of its type's range is refused with the same
    message everywhere, never wrapped or clamped.

    Parameters
    ----------
    name : str
        The variable's name in the message (``"plant.w_seed"``, ``"w_seed"``).
    fmi_type : str
        ``"Real"``, ``"Integer"``, ``"Enumeration"``, ``"Boolean"``, ``"String"``
        (FMI 2.0) or an FMI 3.0 type (``"Float64"``, ``"Float32"``, ``"Int8"`` ..
        ``"UInt64"``).
    value : number, bool or str
        Numbers may come as strings (``"2"``, ``"0.5"``); an integer type takes an
        integral float (``2.0``).
    min, max : number, str or None
        The variable's declared bounds (model-description attributes, strings).

    Returns
    -------
    float, int, bool or str

    Raises
    ------
    ValueError
        ``"w_seed = 4294967296 must be an integer in the 32-bit range of an FMI
        Integer [-2147483648, 2147483647]"``, ``"... must be a finite real
        number"``, ``"... is outside the range [0.0, 0.9] the variable
        declares"``, ...
    """
    if fmi_type in REAL_RANGES:
        if isinstance(value, bool) or type(value).__name__ == "bool_":
            raise ValueError(f"{name} = {shown(value)} must be a real number, not a boolean")
        try:
            v = float(value.strip() if isinstance(value, str) else value)
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f"{name} = {shown(value)} must be a finite real number") from None
        if not math.isfinite(v) or abs(v) > REAL_RANGES[fmi_type]:
            what = "" if fmi_type in ("Real", "Float64") else \
                f" in the range of an FMI {fmi_type} (|v| <= {REAL_RANGES[fmi_type]!r})"
            raise ValueError(f"{name} = {shown(value)} must be a finite real number{what}")
        lo, hi = _bound(min, float), _bound(max, float)
    elif fmi_type in INTEGER_RANGES:
        v = value
        if isinstance(v, str):
            try:
                v = float(v.strip()) if not v.strip().lstrip("+-").isdigit() else int(v.strip())
            except ValueError:
                raise ValueError(f"{name} = {shown(value)} must be an integer") from None
        if isinstance(v, bool) or type(v).__name__ == "bool_":
            raise ValueError(f"{name} = {shown(value)} must be an integer, not a boolean")
        if hasattr(v, "dtype") and hasattr(v, "item"):  # numpy scalars
            v = v.item()
        if isinstance(v, float):
            if not v.is_integer():
                raise ValueError(f"{name} = {shown(value)} must be an integer")
            v = int(v)
        if not isinstance(v, int):
            raise ValueError(f"{name} = {shown(value)} must be an integer")
        lo_t, hi_t = INTEGER_RANGES[fmi_type]
        if not lo_t <= v <= hi_t:
            bits = _BITS.get(fmi_type) or int(fmi_type.lstrip("UInt"))
            raise ValueError(f"{name} = {shown(value)} must be an integer in the {bits}-bit range "
                             f"of an FMI {fmi_type} [{lo_t}, {hi_t}]")
        lo, hi = _bound(min, int), _bound(max, int)
    elif fmi_type == "Boolean":
        if isinstance(value, str) and value.strip().lower() in ("true", "false", "1", "0"):
            return value.strip().lower() in ("true", "1")
        if isinstance(value, bool) or type(value).__name__ == "bool_" or (
                not isinstance(value, str) and value in (0, 1)):
            return bool(value)
        raise ValueError(f"{name} = {shown(value)} must be a boolean (true/false, 1/0)")
    elif fmi_type == "String":
        if not isinstance(value, str):
            raise ValueError(f"{name} = {shown(value)} must be a string")
        return value
    else:
        raise ValueError(f"{name}: variables of type {fmi_type} cannot be set")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ValueError(f"{name} = {shown(value)} is outside the range "
                         f"[{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}] "
                         f"the variable declares")
    return v


@dataclass(frozen=True)
class Variable:
    """One FMU variable.

    Attributes
    ----------
    name : str
        FMI name, structured notation (``"x[1]"``, ``"K[2,3]"``).
    vr : int
        Value reference = position in the table.
    causality : {"parameter", "input", "output", "local"}
    variability : {"fixed", "tunable", "discrete", "continuous"}
    type : {"Real", "Integer", "Boolean"}
    start : float, int, bool or None
        Start value (None for calculated outputs).
    unit : str
        Unit name (:func:`unit_problem`; base units known for those of :data:`UNITS`),
        ``""`` for none (Integer, Boolean).
    description : str
    initial : {"exact", "calculated"} or None
        Written to the model description only when not None (FMI default otherwise).
    field : str
        The library quantity: ``"x"``/``"xd"`` (the samples given to
        ``AdaptiveSMC.step``), ``"ControlOutput.<f>"``, ``"SMCParams.<f>"``,
        ``"PDCDesign.K"``, ``"HarmonicReference.<f>"`` (controller);
        ``"u"``, ``"x"`` (the plant state), ``"w"``,
        ``"<ParamsClass>.<f>"`` (plant).
    index : tuple of int
        0-based index into the field (``()`` for scalars); for
        ``PDCDesign.K`` it is ``(i, 0, j)`` into the ``(r, m, n)`` gain array.
    min, max : number or None
        Declared bounds (documentation for hosts; the FMU checks values itself).
    dependencies : tuple of str or None
        Outputs only: the inputs this output depends on directly
        (ModelStructure/Outputs); ``()`` means none.
    initial_dependencies : tuple of str or None
        Outputs only: inputs and parameters the initial value depends on
        (ModelStructure/InitialUnknowns).
    derivative : str or None
        A state derivative (Model Exchange): the name of the state it is the derivative
        of (``der(x[1])``: ``"x[1]"``); its ``dependencies`` are then the states and
        inputs it depends on (ModelStructure/Derivatives).
    """

    name: str
    vr: int
    causality: str
    variability: str
    type: str
    start: Any
    unit: str
    description: str
    initial: str | None
    field: str
    index: tuple = ()
    min: Any = None
    max: Any = None
    dependencies: tuple | None = None
    initial_dependencies: tuple | None = None
    derivative: str | None = None

    def to_dict(self) -> dict:
        """Plain data (lists for tuples), for JSON and code generators."""
        d = dataclasses.asdict(self)
        for key in ("index", "dependencies", "initial_dependencies"):
            if d[key] is not None:
                d[key] = list(d[key])
        return d


class _Table:
    """Append-only builder that numbers the variables."""

    def __init__(self):
        self.rows: list[Variable] = []

    def add(self, name, causality, variability, type_, start, unit, description, field,
            index=(), *, initial=None, min=None, max=None, dependencies=None,
            initial_dependencies=None):
        if type_ == "Real" and start is not None:
            start = float(start)
        elif type_ == "Integer" and start is not None:
            start = int(start)
        elif type_ == "Boolean" and start is not None:
            start = bool(start)
        self.rows.append(Variable(
            name, len(self.rows), causality, variability, type_, start, unit, description,
            initial, field, tuple(index), min, max,
            None if dependencies is None else tuple(dependencies),
            None if initial_dependencies is None else tuple(initial_dependencies)))


def _vec(d: dict, key: str, n: int, default=0.0) -> list[float]:
    v = d.get(key)
    if v is None:
        return [default] * n
    v = [float(e) for e in v]
    if len(v) != n:
        raise ValueError(f"{key} must have n = {n} entries, got {len(v)}")
    return v


def _code(value, codes: dict, name: str) -> int:
    if isinstance(value, str):
        for code, label in codes.items():
            if label == value.lower():
                return code
    elif int(value) == value and int(value) in codes:
        return int(value)
    allowed = ", ".join(f"{c} ({label})" for c, label in codes.items())
    raise ValueError(f"{name} = {value!r} is not allowed; allowed: {allowed}")


def element(base: str, *index: int) -> str:
    """FMI structured name of an array element, 1-based: ``element("K", 2, 3) == "K[2,3]"``."""
    return f"{base}[{','.join(str(i) for i in index)}]"


#: Names the closed loop connects: the plant state (plant output, controller input),
#: the control input (controller output, plant input), the plant's disturbance output.
STATE, CONTROL, DISTURBANCE = "x", "u", "w"
#: The FMI 3.0 independent variable of every FMU (:mod:`tpsmc.export.model_description`).
TIME = "time"
#: The plant FMU's own variables (base names): a plant's parameter may not be named so.
PLANT_OWN_NAMES = (CONTROL, STATE, DISTURBANCE, TIME)


def channel(name: str, j: int, m: int) -> str:
    """The FMU variable of input channel ``j`` (1-based) of a quantity of m channels: the
    scalar ``name`` of one input (``u``), ``name[j]`` of m > 1 (``u[2]``)."""
    return name if m == 1 else element(name, j)


@dataclass(frozen=True)
class Wiring:
    """How the controller and plant FMUs of an ``n``-state, ``m``-input loop are connected
    and recorded.

    Attributes
    ----------
    connections : tuple of (str, str)
        ``("plant.x[i]", "controller.x[i]")`` for i = 1..n, then
        ``("controller.u", "plant.u")`` (m > 1: ``controller.u[j] -> plant.u[j]``):
        source output -> destination input.
    record : dict
        Result column -> ``"instance.variable"``, in the columns of
        :func:`tpsmc.result.result_columns` (``x1..xn``, ``u``, ``u_eq``, ``u_as``,
        ``sigma``, ``k``, ``w``, m > 1: ``u1..um``, ...; ``xd1..xdn`` are not FMU
        outputs).
    m : int
        The number of inputs.
    """

    n: int
    connections: tuple
    record: dict
    m: int = 1

    @property
    def outputs(self) -> list[str]:
        """Every recorded ``"instance.variable"``, in column order."""
        return list(self.record.values())


def closed_loop_wiring(n: int, m: int = 1) -> Wiring:
    """The closed loop of the controller and plant tables with ``n`` states and ``m``
    inputs.

    Derived from the names the tables declare (:func:`controller_variables`,
    :func:`plant_variables`): the plant's state outputs feed the controller's
    state inputs, the controller's control outputs feed the plant's inputs.
    """
    if int(n) != n or n < 1:
        raise ValueError(f"n = {n!r} states is not allowed: it must be an integer >= 1")
    if isinstance(m, bool) or int(m) != m or not 1 <= m <= n:
        raise ValueError(f"m = {m!r} inputs is not allowed: it must be an integer, "
                         f"1 <= m <= n = {n}")
    n, m = int(n), int(m)
    xs = [element(STATE, j) for j in range(1, n + 1)]
    us = [channel(CONTROL, j, m) for j in range(1, m + 1)]
    conns = tuple((f"plant.{x}", f"controller.{x}") for x in xs) + \
        tuple((f"controller.{u}", f"plant.{u}") for u in us)
    record = {f"x{j}": f"plant.{x}" for j, x in enumerate(xs, 1)}
    for name in CONTROL_OUTPUTS:
        record.update({name if m == 1 else f"{name}{j}": f"controller.{channel(name, j, m)}"
                       for j in range(1, m + 1)})
    record.update({DISTURBANCE if m == 1 else f"{DISTURBANCE}{j}":
                   f"plant.{channel(DISTURBANCE, j, m)}" for j in range(1, m + 1)})
    return Wiring(n, conns, record, m)


def state_count(names) -> int:
    """The number of states ``n`` of a plant table from its variable names: the ``x[j]``
    present for j = 1..n."""
    names = set(names)
    n = 0
    while element(STATE, n + 1) in names:
        n += 1
    if n == 0:
        raise ValueError(f"no state variables {element(STATE, 1)}, ... among {sorted(names)[:10]}")
    return n


def input_count(names) -> int:
    """The number of inputs ``m`` of a plant table from its variable names: 1 for the scalar
    ``u``, else the ``u[j]`` present for j = 1..m."""
    names = set(names)
    if CONTROL in names:
        return 1
    m = 0
    while element(CONTROL, m + 1) in names:
        m += 1
    if m == 0:
        raise ValueError(f"no input variable {CONTROL} or {element(CONTROL, 1)}, ... among "
                         f"{sorted(names)[:10]}")
    return m


def controller_variables(config: dict) -> tuple[Variable, ...]:
    """The controller FMU's variable table for a design.

    Parameters
    ----------
    config : dict
        The controller configuration (``tpsmc.export.controller_config``): keys
        ``n_states``, ``n_vertices``, ``n_inputs`` (default 1), ``smc``
        (``SMCParams.to_dict()``), ``K`` (nested list, shape ``(r, m, n)``) and
        ``reference`` (a ``HarmonicReference.to_dict()`` or None); these give the start
        values.

    Returns
    -------
    tuple of Variable
        In value-reference order (see the module docstring).
    """
    n = int(config["n_states"])
    r = int(config["n_vertices"])
    m = int(config.get("n_inputs", 1))
    smc = config["smc"]
    K = config["K"]
    if len(K) != r or any(len(Ki) != m or any(len(row) != n for row in Ki) for Ki in K):
        raise ValueError(f"K must have shape (r, m, n) = ({r}, {m}, {n})")
    ref = config.get("reference") or {}
    if ref and ref.get("type", "harmonic") != "harmonic":
        raise ValueError(f"the controller FMU supports a harmonic reference only, got {ref!r}")
    if m == 1:
        C = [_vec(smc, "C", n)]
    else:
        C = smc.get("C")
        if not isinstance(C, (list, tuple)) or len(C) != m or any(
                not isinstance(row, (list, tuple)) or len(row) != n for row in C):
            raise ValueError(f"C must be an m x n = {m} x {n} matrix (a list of m rows)")
        C = [[float(e) for e in row] for row in C]

    def ch(name, j):  # the variable of channel j: the scalar name of one input
        return name if m == 1 else element(name, j + 1)

    def per_channel(key, default=0.0):
        v = smc.get(key, default)
        if m == 1:
            return [v]
        v = list(v) if isinstance(v, (list, tuple)) else [v] * m
        if len(v) != m:
            raise ValueError(f"{key} must have m = {m} entries, got {len(v)}")
        return v

    t = _Table()
    for j in range(n):
        t.add(element(STATE, j + 1), "input", "continuous", "Real", 0.0, "1",
              f"plant state x{j + 1}, sampled at the controller's sample instants", "x", (j,))
    for j in range(n):
        t.add(f"xd[{j + 1}]", "input", "continuous", "Real", 0.0, "1",
              f"reference xd{j + 1}, added to the internal harmonic reference "
              f"(conventional surface only)", "xd", (j,))
    xs = [element(STATE, j + 1) for j in range(n)]
    xds = [f"xd[{j + 1}]" for j in range(n)]
    refs = ([f"ref_offset[{j + 1}]" for j in range(n)] + [f"ref_sin[{j + 1}]" for j in range(n)]
            + [f"ref_cos[{j + 1}]" for j in range(n)] + ["ref_omega"])
    if m == 1:
        Cs = [f"C[{j + 1}]" for j in range(n)]
        Ks = [f"K[{i + 1},{j + 1}]" for i in range(r) for j in range(n)]
    else:
        Cs = [element("C", i + 1, j + 1) for i in range(m) for j in range(n)]
        Ks = [element("K", v + 1, i + 1, j + 1) for v in range(r) for i in range(m)
              for j in range(n)]
    sig_init = xs + xds + Cs + ["surface"] + refs
    uas_init = sig_init + [ch("k0", j) for j in range(m)] + [ch("psi", j) for j in range(m)] \
        + ([] if m == 1 else ["switching"])
    outputs = [
        ("u", "control u = u_eq + u_as, held until the next sample instant (12), (21)",
         xs + xds, uas_init + Ks + ["computation_delay"]),
        ("u_eq", "TP-PDC equivalent control u_eq = -(sum_i w_i(p) K_i) x (10)",
         xs, xs + Ks + ["computation_delay"]),
        ("u_as", "adaptive switching control u_as = -k (C B(p))^-1 sat(sigma / psi) (29)"
         if m == 1 else "adaptive switching control u_as = -(C B(p))^-1 [k_j sat(sigma_j / "
         "psi_j)]_j (29), or the unit-vector law",
         xs + xds, uas_init + ["computation_delay"]),
        ("sigma", "sliding variable: C (x - xd) (conventional) or the integral surface (11)",
         xs + xds, sig_init),
        ("k", "adaptive switching gain k at the last sample instant", (),
         tuple(ch("k0", j) for j in range(m))),
    ]
    for name, desc, deps, init_deps in outputs:
        for j in range(m):
            text = desc if m == 1 else f"{desc}, input channel {j + 1}"
            t.add(ch(name, j), "output", "continuous", "Real", None, "1", text,
                  f"ControlOutput.{name}", () if m == 1 else (j,),
                  dependencies=deps, initial_dependencies=init_deps)
    if m == 1:
        for j in range(n):
            t.add(f"C[{j + 1}]", "parameter", "fixed", "Real", C[0][j], "1",
                  f"sliding-surface row vector C, entry {j + 1}", "SMCParams.C", (j,))
    else:
        for i in range(m):
            for j in range(n):
                t.add(element("C", i + 1, j + 1), "parameter", "fixed", "Real", C[i][j], "1",
                      f"sliding-surface matrix C, row {i + 1} (input channel), column {j + 1} "
                      f"(state)", "SMCParams.C", (i, j))
    channel_params = (
        ("k0", "fixed", "1", "initial switching gain k(t0) >= 0", 0.0),
        ("kbar", "tunable", "1/s", "adaptation rate kbar >= 0 of (13) and (22)", 0.0),
        ("psi", "tunable", "1", "boundary-layer width psi >= 0 of sat(sigma / psi) (29); 0 "
                                "means sign(sigma)", 0.0),
        ("eps", "tunable", "1", "threshold eps >= 0 of the sigma-adaptation (22)", 0.0),
        ("mu", "tunable", "1/s", "lower gain bound and recovery rate mu >= 0 of the "
                                 "sigma-adaptation (22)", 0.0),
    )
    for key, var, unit, desc, default in channel_params:
        vals = per_channel(key, smc[key] if key == "k0" else default)
        for j in range(m):
            t.add(ch(key, j), "parameter", var, "Real", vals[j], unit,
                  desc if m == 1 else f"{desc}, input channel {j + 1}", f"SMCParams.{key}",
                  () if m == 1 else (j,), min=0.0)
    t.add("surface", "parameter", "fixed", "Integer",
          _code(smc.get("surface", "integral"), SURFACE_CODES, "surface"), "",
          "sliding surface: 0 = conventional C (x - xd) (TPASMC), 1 = integral (11) (TPAISMC)",
          "SMCParams.surface", min=0, max=1)
    t.add("adaptation", "parameter", "fixed", "Integer",
          _code(smc.get("adaptation", "linear"), ADAPTATION_CODES, "adaptation"), "",
          "adaptation law of k: 0 = fixed (k' = 0), 1 = linear k' = kbar |sigma| (13), "
          "2 = sigma-adaptation (22)", "SMCParams.adaptation", min=0, max=2)
    t.add("internal_step", "parameter", "fixed", "Real", smc.get("internal_step", 1e-3), "s",
          "largest RK4 substep (> 0) of the nominal prediction of the integral term",
          "SMCParams.internal_step")
    for i in range(r):
        for a in range(m):
            for j in range(n):
                if m == 1:
                    t.add(f"K[{i + 1},{j + 1}]", "parameter", "tunable", "Real", K[i][0][j], "1",
                          f"PDC gain of vertex {i + 1}, state {j + 1} (u_eq = -(sum_i w_i K_i) x)",
                          "PDCDesign.K", (i, 0, j))
                else:
                    t.add(element("K", i + 1, a + 1, j + 1), "parameter", "tunable", "Real",
                          K[i][a][j], "1", f"PDC gain of vertex {i + 1}, input channel {a + 1}, "
                          f"state {j + 1} (u_eq = -(sum_i w_i K_i) x)", "PDCDesign.K", (i, a, j))
    for key, label in (("offset", "offset"), ("sin", "sine amplitude"),
                       ("cos", "cosine amplitude")):
        vals = _vec(ref, key, n)
        for j in range(n):
            t.add(f"ref_{key}[{j + 1}]", "parameter", "tunable", "Real", vals[j], "1",
                  f"internal reference xd{j + 1}: {label} "
                  f"(xd_used = xd + ref_offset + ref_sin sin(ref_omega t) "
                  f"+ ref_cos cos(ref_omega t))",
                  f"HarmonicReference.{key}", (j,))
    t.add("ref_omega", "parameter", "tunable", "Real", ref.get("omega", 1.0), "rad/s",
          "internal reference angular frequency", "HarmonicReference.omega")
    # appended (the table order is the interface): the online study metrics
    ms = {**MetricSettings().to_dict(), **(config.get("metrics") or {})}
    for name, key, unit, desc in _METRIC_PARAMETERS:
        t.add(name, "parameter", "fixed", "Real", ms[key], unit, desc, f"MetricSettings.{key}",
              min=None if key == "start_time" else 0.0)
    metric_init = xs + xds + uas_init + Ks + [m_[0] for m_ in _METRIC_PARAMETERS]
    for name, unit, desc in _METRIC_OUTPUTS:
        if m > 1 and name in _CHANNEL_COMBINED:
            desc = f"{desc}, {_CHANNEL_COMBINED[name]}"
        t.add(name, "output", "discrete", "Real", None, unit, desc, f"RunMetrics.{name}",
              dependencies=xs + xds, initial_dependencies=metric_init)
    # appended: the controller's own sample period and computation delay
    t.add("sample_period", "parameter", "fixed", "Real", smc.get("sample_period", 0.0), "s",
          "sample period Ts >= 0 of the controller: the law, the adaptation and the integral "
          "surface run at t_s + k Ts, the outputs are held in between; 0 = every "
          "communication point", "SMCParams.sample_period", min=0.0)
    t.add("computation_delay", "parameter", "fixed", "Integer",
          int(smc.get("computation_delay", 0)), "",
          "0 = the control computed at a sample instant is applied at once, 1 = from the next "
          "sample instant on (one-sample computation delay)", "SMCParams.computation_delay",
          min=0, max=1)
    if m > 1:  # several inputs: the switching law and the metrics of each input channel
        t.add("switching", "parameter", "fixed", "Integer",
              _code(smc.get("switching", "componentwise"), SWITCHING_CODES, "switching"), "",
              "switching law of the m inputs: 0 = componentwise -(C B)^-1 [k_j sat(sigma_j / "
              "psi_j)]_j (29), 1 = unit vector -(C B)^-1 [k_j sigma_j / (||sigma|| + psi_j)]_j",
              "SMCParams.switching", min=0, max=1)
        for name, unit, desc in _CHANNEL_METRIC_OUTPUTS:
            for j in range(m):
                t.add(element(name, j + 1), "output", "discrete", "Real", None, unit,
                      f"{desc}, input channel {j + 1}", f"RunMetrics.{name}", (j,),
                      dependencies=xs + xds, initial_dependencies=metric_init)
    rows = tuple(t.rows)
    check_table(rows)
    return rows


#: The controller's metric parameters: (FMI name, MetricSettings field, unit, description).
_METRIC_PARAMETERS = (
    ("metrics_start_time", "start_time", "s",
     "start of the windows of max_abs_sigma and sliding_fraction (samples t >= it)"),
    ("sigma_band", "sigma_band", "1",
     "band >= 0 of sliding_fraction: the sliding mode counts as kept while |sigma| <= it"),
    ("settle_band", "settle_band", "1",
     "band > 0 of settling_time and last_outside_time on max_i |x_i - xd_i|"),
    ("divergence_bound", "divergence_bound", "1",
     "bound > 0 of diverged: the run diverged once max_i |x_i| > it or x is not finite"),
)

#: The controller's metric outputs (tpsmc.runtime.metrics.ONLINE_METRICS): the metrics of the samples
#: t_0..t_now (the communication points so far and the current one), trapezoid rule.
_METRIC_OUTPUTS = (
    ("ise_x", "s", "int ||x||^2 dt over the samples so far (trapezoid rule)"),
    ("ise_e", "s", "int ||x - xd_used||^2 dt over the samples so far (trapezoid rule)"),
    ("max_abs_u", "1", "max |u| over the samples so far"),
    ("max_abs_sigma", "1", "max |sigma| over the samples with t >= metrics_start_time "
                           "(nan before the first)"),
    ("tv_u", "1", "total variation sum |u[k+1] - u[k]| over the samples so far (chattering)"),
    ("settling_time", "s", "first sample time after which max_i |x_i - xd_used_i| <= "
                           "settle_band up to now (nan while the current sample is outside)"),
    ("sliding_fraction", "1", "share of the samples with t >= metrics_start_time where "
                              "|sigma| <= sigma_band (nan before the first)"),
    ("diverged", "1", "1 once max_i |x_i| > divergence_bound or x was not finite, else 0"),
    ("last_outside_time", "s", "last sample time with max_i |x_i - xd_used_i| > settle_band "
                               "(nan if none)"),
)


#: With m > 1 inputs: how the combined metric outputs take the channels.
_CHANNEL_COMBINED = {
    "max_abs_u": "over every input channel",
    "max_abs_sigma": "over every input channel",
    "tv_u": "summed over the input channels",
    "sliding_fraction": "the sliding mode counting as kept while max_j |sigma_j| <= sigma_band",
}

#: With m > 1 inputs: the metric outputs of each input channel j (``max_abs_u_channel[j]``,
#: ...), appended to the table (tpsmc.runtime.metrics.CHANNEL_METRICS).
_CHANNEL_METRIC_OUTPUTS = (
    ("max_abs_u_channel", "1", "max |u_j| over the samples so far"),
    ("max_abs_sigma_channel", "1", "max |sigma_j| over the samples with t >= "
                                   "metrics_start_time (nan before the first)"),
    ("tv_u_channel", "1", "total variation sum |u_j[k+1] - u_j[k]| over the samples so far"),
    ("sliding_fraction_channel", "1", "share of the samples with t >= metrics_start_time "
                                      "where |sigma_j| <= sigma_band (nan before the first)"),
)


def plant_variables(plant, config: dict, *,
                    state_derivatives: bool = False) -> tuple[Variable, ...]:
    """The plant FMU's variable table.

    Parameters
    ----------
    plant : plant_models.PlantModel
        Gives the states, the parameter fields (``params_type``, in dataclass
        order) and their units, descriptions, ranges and variability
        (``param_info``: a plant file's parameters are tunable unless it says
        ``tunable = false``; the disturbance offset and amplitude are tunable; x0,
        w_hold, w_seed and internal_step are fixed).
    config : dict
        ``{"params": {field: value}}``: the start values (missing fields take
        the dataclass defaults).
    state_derivatives : bool
        Append the state derivatives ``der(x[1..n])`` (local, depending on ``u`` and
        the states): the rows the Model Exchange interface of the native plant FMU
        needs (its value references follow the others, so the rest of the table is
        the same).

    Returns
    -------
    tuple of Variable
        In value-reference order (see the module docstring).
    """
    n = plant.n_states
    m = plant.n_inputs
    clash = [f.name for f in dataclasses.fields(plant.params_type) if f.name in PLANT_OWN_NAMES]
    if clash:
        raise ValueError(f"plant {plant.name!r}: parameter {clash[0]!r} has the name of a "
                         f"variable of the plant FMU ({', '.join(PLANT_OWN_NAMES)}); rename it")
    info = {p.name: p for p in plant.param_info}
    params = config.get("params", {})
    cls = plant.params_type
    defaults = plant.default_params()
    t = _Table()
    if m == 1:
        t.add(CONTROL, "input", "continuous", "Real", 0.0, "1",
              "control input u, held over the communication step", "u")
    else:
        for j, uname in enumerate(plant.input_names):
            t.add(element(CONTROL, j + 1), "input", "continuous", "Real", 0.0, "1",
                  f"control input {uname} (input channel {j + 1}), held over the "
                  f"communication step", "u", (j,))
    # the outputs precede the parameters; their initial dependencies are filled
    # in below, once the parameter names are known
    for j, sname in enumerate(plant.state_names):
        t.add(element(STATE, j + 1), "output", "continuous", "Real", None, "1",
              f"plant state {sname} (no direct feedthrough from u)", "x", (j,),
              dependencies=())
    for j in range(m):
        t.add(channel(DISTURBANCE, j + 1, m), "output", "continuous", "Real", None, "1",
              "disturbance applied in the first internal substep after the communication "
              "point (midpoint sample)" + ("" if m == 1 else f", input channel {j + 1}"),
              "w", () if m == 1 else (j,), dependencies=())
    for f in dataclasses.fields(cls):
        value = params.get(f.name, getattr(defaults, f.name))
        pi = info.get(f.name)
        desc = pi.description if pi is not None else f.name
        unit = pi.unit if pi is not None else ""
        var = "tunable" if pi is not None and pi.tunable else "fixed"
        field = f"{cls.__name__}.{f.name}"
        default = getattr(defaults, f.name)
        if isinstance(default, (tuple, list)) and all(
                isinstance(v, int) and not isinstance(v, bool) for v in default):
            value = list(value)  # the seeds of m > 1 input channels: FMI Integers
            if len(value) != len(default):
                raise ValueError(f"{f.name} must have {len(default)} entries, got {len(value)}")
            for j, v in enumerate(value):
                t.add(f"{f.name}[{j + 1}]", "parameter", var, "Integer",
                      check_value(f"{f.name}[{j + 1}]", "Integer", v), "",
                      desc.replace("channel j", f"channel {j + 1}"), field, (j,))
        elif isinstance(default, (tuple, list)):
            value = [float(v) for v in value]
            if len(value) != len(default):
                raise ValueError(f"{f.name} must have {len(default)} entries, got {len(value)}")
            if f.name == "x0":
                unit = unit or "1"  # the unit of the states
            per_channel = f.name != "x0" and "channel j" in desc
            for j, v in enumerate(value):
                text = desc.replace("channel j", f"channel {j + 1}") if per_channel else \
                    f"{desc}, entry {j + 1}"
                lo = None if pi is None or not per_channel else pi.min
                t.add(f"{f.name}[{j + 1}]", "parameter", var, "Real", v, unit or "1", text,
                      field, (j,), min=lo)
        elif isinstance(default, bool):
            t.add(f.name, "parameter", var, "Boolean", bool(value), "", desc, field)
        elif isinstance(default, int):
            t.add(f.name, "parameter", var, "Integer", check_value(f.name, "Integer", value),
                  "", desc, field)
        else:
            lo = None if pi is None else pi.min
            hi = None if pi is None else pi.max
            t.add(f.name, "parameter", var, "Real", float(value), unit or "1", desc, field,
                  min=lo, max=hi)
    names = [v.name for v in t.rows]
    x0 = [f"x0[{j + 1}]" for j in range(n)]
    if not all(nm in names for nm in x0):
        raise ValueError(f"plant {plant.name!r}: params_type needs a field x0 with {n} entries")
    init_deps = {element(STATE, j + 1): (x0[j],) for j in range(n)}
    for j in range(1, m + 1):
        init_deps[channel(DISTURBANCE, j, m)] = tuple(
            nm for nm in (*(channel(w, j, m) for w in ("w_offset", "w_amplitude", "w_hold",
                                                      "w_seed")), "internal_step")
            if nm in names)
    params = [v.name for v in t.rows if v.causality == "parameter"]
    if state_derivatives:
        xs = [element(STATE, j + 1) for j in range(n)]
        us = [channel(CONTROL, j, m) for j in range(1, m + 1)]
        for j, sname in enumerate(plant.state_names):
            t.add(f"der({xs[j]})", "local", "continuous", "Real", None, "1/s",
                  f"derivative of the plant state {sname} (Model Exchange)", "dx", (j,),
                  dependencies=us + xs, initial_dependencies=us + params)
            t.rows[-1] = dataclasses.replace(t.rows[-1], derivative=xs[j])
    rows = tuple(dataclasses.replace(v, initial_dependencies=init_deps[v.name])
                 if v.name in init_deps else v for v in t.rows)
    check_table(rows)
    return rows


#: The names of the controller's metric outputs, in table order.
METRIC_OUTPUTS = tuple(m[0] for m in _METRIC_OUTPUTS)
#: The base names of the metric outputs of each input channel of m > 1 inputs.
CHANNEL_METRIC_OUTPUTS = tuple(m[0] for m in _CHANNEL_METRIC_OUTPUTS)
if METRIC_OUTPUTS != ONLINE_METRICS:  # pragma: no cover - a table edit that forgot the library
    raise RuntimeError(f"the controller's metric outputs {METRIC_OUTPUTS} are not "
                       f"tpsmc.runtime.metrics.ONLINE_METRICS {ONLINE_METRICS}")


_STRUCTURED_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\[[0-9]+(,[0-9]+)*\])?")
#: A state derivative's name: ``der(<structured name>)``.
_DERIVATIVE_NAME = re.compile(r"der\((?P<state>[^()]+)\)")


def check_table(table) -> None:
    """Raise ValueError if ``table`` is inconsistent (order, kinds, units, dependencies)."""
    names = set()
    for i, v in enumerate(table):
        where = f"variable {shown(v.name)}"
        m = _DERIVATIVE_NAME.fullmatch(v.name) if isinstance(v.name, str) else None
        plain = m.group("state") if m else v.name
        if not isinstance(plain, str) or not _STRUCTURED_NAME.fullmatch(plain):
            raise ValueError(f"{where}: not an FMI structured name (an identifier, optionally "
                             f"with 1-based indices: x[1], K[2,3]; der(x[1]) for a "
                             f"derivative)")
        if (m is None) != (v.derivative is None) or (m and m.group("state") != v.derivative):
            raise ValueError(f"{where}: a state derivative is named der(<state>) and declares "
                             f"that state, and only it (derivative = {v.derivative!r})")
        if v.vr != i:
            raise ValueError(f"{where}: value reference {v.vr} is not its position {i}")
        if v.name in names:
            raise ValueError(f"{where}: duplicate name")
        names.add(v.name)
        if v.causality not in _CAUSALITIES or v.variability not in _VARIABILITIES:
            raise ValueError(f"{where}: causality {v.causality!r} / variability {v.variability!r}")
        if v.type not in _TYPES:
            raise ValueError(f"{where}: type {v.type!r} not in {_TYPES}")
        if v.type != "Real" and v.variability == "continuous":
            raise ValueError(f"{where}: a {v.type} cannot be continuous")
        if v.type != "Real" and v.unit:
            raise ValueError(f"{where}: only Real variables carry a unit")
        problem = xml_text_problem(v.description) if isinstance(v.description, str) else \
            "a description is a string"
        if problem is not None:
            raise ValueError(f"{where}: description {shown(v.description)}: {problem}")
        if v.unit and unit_problem(v.unit):
            raise ValueError(f"{where}: unit {shown(v.unit)} is not allowed: "
                             f"{unit_problem(v.unit)}")
        if v.causality == "parameter" and v.variability not in ("fixed", "tunable"):
            raise ValueError(f"{where}: a parameter must be fixed or tunable")
        if v.causality in ("parameter", "input"):
            if v.start is None:
                raise ValueError(f"{where}: needs a start value")
            if v.type == "Real" and not math.isfinite(v.start):
                raise ValueError(f"{where}: start value {v.start!r} is not finite")
        if v.causality == "local" and (v.derivative is None or v.type != "Real"
                                       or v.variability != "continuous"):
            raise ValueError(f"{where}: a local variable of a table is a state derivative, a "
                             f"continuous Real")
        if v.causality in ("output", "local"):
            if v.start is not None:
                raise ValueError(f"{where}: a calculated {v.causality} has no start value")
            if v.dependencies is None or v.initial_dependencies is None:
                raise ValueError(f"{where}: an {v.causality} needs dependencies and "
                                 f"initial_dependencies")
    kinds = {v.name: v.causality for v in table}
    states = {v.derivative for v in table if v.derivative is not None}
    for v in table:
        if v.derivative is not None and kinds.get(v.derivative) not in ("output", "local"):
            raise ValueError(f"variable {v.name!r}: its state {v.derivative!r} is not an "
                             f"output or local variable of the table")
        for dep in v.dependencies or ():
            if kinds.get(dep) != "input" and not (v.derivative is not None and dep in states):
                raise ValueError(f"variable {v.name!r}: dependency {dep!r} is not an input"
                                 + (" or a state" if v.derivative is not None else ""))
        for dep in v.initial_dependencies or ():
            if kinds.get(dep) not in ("input", "parameter"):
                raise ValueError(
                    f"variable {v.name!r}: initial dependency {dep!r} is not an input or parameter")
