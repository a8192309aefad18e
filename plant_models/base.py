"""The plant descriptor shared by the TP transformation, the reference simulation and the
plant FMU (numpy only: the PythonFMU units bundle this module).

A :class:`PlantModel` is what every layer needs of a plant:

* ``rhs(t, x, u, w, params)``: the plant's right-hand side (the reference
  simulation and the plant FMU integrate it);
* ``lpv(P)``: the nominal quasi-LPV form ``S(p) = [A(p) B(p)]`` on its domain
  (the TP transformation samples it);
* ``scheduling(x)``: the scheduling variables ``p = p(x)`` (the controller
  evaluates them at every sample);
* ``params_type``: a frozen dataclass of the plant's parameters (x0, the plant
  file's parameters, the disturbance generator's settings, the integrator's
  step), made by :func:`make_params_type`.

Plants come from plant files (:mod:`plant_models.plant_file`, the usual way) or
are written in Python (``"package.module:PLANT"``).  A plant file is compiled
into a small Python module (:func:`plant_from_module` loads it) that the
PythonFMU units bundle, so they need numpy only.
"""

from __future__ import annotations

import dataclasses
import keyword
import math
import re
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from .disturbance import ChannelDisturbances, Disturbance

__all__ = ["PlantModel", "ParamInfo", "make_params_type", "plant_from_module", "RESERVED",
           "DISTURBANCE_PARAMETERS", "PARAMS_METHODS", "MAX_NAME_LENGTH", "name_problem",
           "parameter_name_problem"]

#: The parameters every plant has besides its own: the initial state, the disturbance
#: generator's settings (:class:`plant_models.disturbance.Disturbance`) and the largest
#: internal RK4 step.  Plant files may not declare parameters of these names.
DISTURBANCE_PARAMETERS = ("w_offset", "w_amplitude", "w_hold", "w_seed")
RESERVED = ("x0", *DISTURBANCE_PARAMETERS, "internal_step")
#: The methods of every parameter class (:func:`make_params_type`) that the library calls;
#: a parameter of such a name would hide the method.
PARAMS_METHODS = ("nominal", "disturbance")

#: Longest name (characters): C compilers need tell apart only the first 63 characters
#: of an identifier, and the generated C prefixes the names (``p_<name>``).
MAX_NAME_LENGTH = 60
_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def name_problem(name) -> str | None:
    """Why ``name`` cannot name a state, parameter or plant (None: it can).

    A name is an ASCII identifier ``[A-Za-z_][A-Za-z0-9_]*`` (the whole string: no
    trailing newline) of at most :data:`MAX_NAME_LENGTH` characters, not a Python
    keyword (``class``, ``None``) and not starting with ``__`` (Python's own names,
    ``__init__``): it becomes a field, an attribute and a variable of generated
    Python and C code.
    """
    if not isinstance(name, str) or not _IDENTIFIER.fullmatch(name):
        return "a name must match [A-Za-z_][A-Za-z0-9_]*"
    if len(name) > MAX_NAME_LENGTH:
        return (f"a name has at most {MAX_NAME_LENGTH} characters (C compilers need tell "
                f"apart only the first 63 of an identifier), this one {len(name)}")
    if keyword.iskeyword(name):
        return "it is a Python keyword"
    if name.startswith("__"):
        return "names starting with '__' are Python's own"
    return None


def parameter_name_problem(name) -> str | None:
    """Why ``name`` cannot name a plant's own parameter (None: it can): a
    :func:`name_problem`, a parameter every plant has (:data:`RESERVED`) or a method
    of the parameter class (:data:`PARAMS_METHODS`)."""
    problem = name_problem(name)
    if problem is not None:
        return problem
    if name in RESERVED:
        return (f"it is reserved (every plant has {', '.join(RESERVED)}; set them in [plant] "
                f"or the scenario)")
    if name in PARAMS_METHODS:
        return (f"it is the name of a method of every parameter object "
                f"({', '.join(PARAMS_METHODS)})")
    return None


@dataclass(frozen=True)
class ParamInfo:
    """Metadata of one plant parameter (the FMU variable tables and the checks use it).

    Attributes
    ----------
    name, unit, description : str
    min, max : float or None
        Allowed range (inclusive); checked when a parameter object is made and by
        the plant FMUs.
    tunable : bool
        May change between communication steps (FMI variability ``tunable``),
        else ``fixed``.
    nominal : float or None
        The value in the nominal model (the LPV form, the design); None for the
        parameters that have no nominal role.
    """

    name: str
    unit: str
    description: str
    min: float | None = None
    max: float | None = None
    tunable: bool = False
    nominal: float | None = None


def _check_range(info: ParamInfo, v: float) -> None:
    if info.min is not None and not v >= info.min:
        raise ValueError(f"{info.name} must be >= {info.min!r}, got {v!r}")
    if info.max is not None and not v <= info.max:
        raise ValueError(f"{info.name} must be <= {info.max!r}, got {v!r}")


def _check_integer(name: str, value) -> int:
    """``value`` checked as the plant FMU carries it, an FMI Integer (32-bit), with the
    one check of a value against an FMI type (``tpsmc.runtime.variables.check_value``): the
    library refuses what the FMUs refuse, with their message, and never wraps it."""
    try:  # inside an FMU: the bundled runtime's copy, beside this package
        from ..variables import check_value
    except ImportError:  # the source tree: plant_models is a top-level package
        from tpsmc.runtime.variables import check_value
    return check_value(name, "Integer", value)


def _disturbance_real(name: str, v) -> float:
    """A disturbance setting (``w_offset``, ``w_amplitude``, ``w_hold``, or one channel's),
    checked: finite, ``w_hold > 0``, ``w_amplitude >= 0``."""
    if isinstance(v, bool) or not isinstance(v, (int, float, np.number)) \
            or not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v!r}")
    v = float(v)
    if name.startswith("w_hold") and v <= 0.0:
        raise ValueError(f"{name} must be > 0 s, got {v!r}")
    if name.startswith("w_amplitude") and v < 0.0:
        raise ValueError(f"{name} must be >= 0, got {v!r}")
    return v


def _disturbance_seed(name: str, seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, float, np.number)) or (
            isinstance(seed, (float, np.floating))
            and not (math.isfinite(seed) and float(seed).is_integer())):
        raise ValueError(f"{name} must be an integer, got {seed!r}")
    return int(_check_integer(name, seed))


def _channels(value, m: int, name: str, *, seed: bool = False) -> tuple:
    """The default of a per-channel disturbance setting: ``value`` (a sequence of m), or a
    number for every channel (a seed s: s, s + 1, ..., s + m - 1)."""
    if isinstance(value, (int, float, np.number)) and not isinstance(value, bool):
        return tuple(int(value) + j for j in range(m)) if seed else (float(value),) * m
    value = tuple(value)
    if len(value) != m:
        raise ValueError(f"{name} must have one entry per input channel, m = {m}, got "
                         f"{list(value)!r}")
    return tuple(int(v) for v in value) if seed else tuple(float(v) for v in value)


def make_params_type(class_name: str, n_states: int, x0, parameters, *,
                     w_offset=0.0, w_amplitude=0.0, w_hold=1e-3, w_seed=0,
                     internal_step: float = 1e-3, n_inputs: int = 1):
    """A frozen dataclass of a plant's parameters, with its metadata.

    Parameters
    ----------
    class_name : str
        The class name (``"Paper27Params"``); the FMU tables name fields
        ``<class_name>.<field>``.
    n_states : int
    x0 : sequence of n_states floats
        Default initial state.
    parameters : sequence of (ParamInfo, default value)
        The plant's own parameters, in declaration order.
    w_offset, w_amplitude, w_hold, w_seed, internal_step :
        Defaults of the disturbance generator and the integrator step.  With
        ``n_inputs = m > 1`` the generator's settings are per input channel, each a
        sequence of m values (a number for w_offset, w_amplitude or w_hold applies to
        every channel; a single seed s gives the channels the seeds s, s + 1, ...).
    n_inputs : int
        The number m >= 1 of input channels: a plant with m > 1 inputs has one
        disturbance per channel, ``w = (w_1, ..., w_m)``
        (:class:`plant_models.disturbance.ChannelDisturbances`).

    Returns
    -------
    (type, tuple of ParamInfo)
        The class (fields ``x0``, the plant's parameters, ``w_offset``,
        ``w_amplitude``, ``w_hold``, ``w_seed``, ``internal_step``; methods
        ``nominal()`` and ``disturbance()``) and the metadata of every field in
        field order.

    Notes
    -----
    Constructing an object checks every value (finite, within ``min``/``max``,
    ``x0`` of ``n_states`` entries, ``w_hold > 0``, ``w_amplitude >= 0``, an
    integer seed in the 32-bit range of the plant FMU's FMI Integer ``w_seed``,
    ``internal_step > 0``; per channel, with m entries each, for m > 1 inputs) and
    raises ValueError naming it.  A name of
    ``parameters`` that :func:`parameter_name_problem` refuses is a ValueError here.
    """
    own = tuple(info for info, _ in parameters)
    names = [i.name for i in own]
    for nm in names:
        problem = parameter_name_problem(nm)
        if problem is not None:
            raise ValueError(f"parameter name {nm!r} is not allowed: {problem}")
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate parameter names in {names}")
    x0 = tuple(float(v) for v in x0)
    if len(x0) != n_states:
        raise ValueError(f"x0 must have {n_states} entries, got {len(x0)}")
    m = int(n_inputs)
    if isinstance(n_inputs, bool) or m != n_inputs or m < 1:
        raise ValueError(f"n_inputs must be an integer >= 1, got {n_inputs!r}")
    if m == 1:
        infos = (
            ParamInfo("x0", "1", "initial state x(0)"),
            *own,
            ParamInfo("w_offset", "1", "disturbance offset: w = w_offset + w_amplitude * eta_j",
                      tunable=True, nominal=0.0),
            ParamInfo("w_amplitude", "1", "disturbance amplitude (eta_j uniform on [-1, 1))",
                      min=0.0, tunable=True, nominal=0.0),
            ParamInfo("w_hold", "s", "hold time of each disturbance value", min=0.0),
            ParamInfo("w_seed", "", "seed of the counter-based disturbance generator "
                                    "(SplitMix64)"),
            ParamInfo("internal_step", "s", "largest internal RK4 step of the plant"),
        )
        dist = {"w_offset": float(w_offset), "w_amplitude": float(w_amplitude),
                "w_hold": float(w_hold), "w_seed": int(w_seed)}
    else:
        infos = (
            ParamInfo("x0", "1", "initial state x(0)"),
            *own,
            ParamInfo("w_offset", "1", "disturbance offset of input channel j: w_j = "
                                       "w_offset[j] + w_amplitude[j] * eta_j", tunable=True,
                      nominal=(0.0,) * m),
            ParamInfo("w_amplitude", "1", "disturbance amplitude of input channel j (eta_j "
                                          "uniform on [-1, 1))", min=0.0, tunable=True,
                      nominal=(0.0,) * m),
            ParamInfo("w_hold", "s", "hold time of each disturbance value of input channel j",
                      min=0.0),
            ParamInfo("w_seed", "", "seed of the counter-based disturbance generator "
                                    "(SplitMix64) of input channel j"),
            ParamInfo("internal_step", "s", "largest internal RK4 step of the plant"),
        )
        dist = {"w_offset": _channels(w_offset, m, "w_offset"),
                "w_amplitude": _channels(w_amplitude, m, "w_amplitude"),
                "w_hold": _channels(w_hold, m, "w_hold"),
                "w_seed": _channels(w_seed, m, "w_seed", seed=True)}
    defaults = {"x0": x0, **{i.name: float(v) for i, v in parameters}, **dist,
                "internal_step": float(internal_step)}

    def field_type(name):
        if name == "x0" or (m > 1 and name in DISTURBANCE_PARAMETERS):
            return tuple
        return int if name == "w_seed" else float

    fields = [(i.name, field_type(i.name), dataclasses.field(default=defaults[i.name]))
              for i in infos]
    by_name = {i.name: i for i in infos}
    nominal_changes = {i.name: i.nominal for i in infos if i.nominal is not None}

    def __post_init__(self):
        x = tuple(float(v) for v in np.asarray(self.x0, dtype=float).reshape(-1))
        if len(x) != n_states:
            raise ValueError(f"x0 must have {n_states} entries, got {len(x)}: {self.x0!r}")
        if not all(math.isfinite(v) for v in x):
            raise ValueError(f"x0 must be finite, got {x!r}")
        object.__setattr__(self, "x0", x)
        for info in own:
            v = getattr(self, info.name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.number)):
                raise ValueError(f"{info.name} must be a real number, got {v!r}")
            v = float(v)
            if not math.isfinite(v):
                raise ValueError(f"{info.name} must be finite, got {v!r}")
            _check_range(info, v)
            object.__setattr__(self, info.name, v)
        scalars = ("w_offset", "w_amplitude", "w_hold", "internal_step") if m == 1 else \
            ("internal_step",)
        for name in scalars:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.number)) \
                    or not math.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v!r}")
            object.__setattr__(self, name, float(v))
        if self.internal_step <= 0.0:
            raise ValueError(f"internal_step must be > 0 s, got {self.internal_step!r}")
        if m == 1:
            for name in ("w_hold", "w_amplitude"):
                _disturbance_real(name, getattr(self, name))
            object.__setattr__(self, "w_seed", _disturbance_seed("w_seed", self.w_seed))
            return
        for name in DISTURBANCE_PARAMETERS:
            v = getattr(self, name)
            if isinstance(v, (str, bytes)) or not hasattr(v, "__len__") or len(v) != m:
                raise ValueError(f"{name} must have one entry per input channel, m = {m}, "
                                 f"got {v!r}")
            check = _disturbance_seed if name == "w_seed" else _disturbance_real
            object.__setattr__(self, name, tuple(check(f"{name}[{j + 1}]", e)
                                                 for j, e in enumerate(v)))

    def nominal(self):
        """The nominal plant: every parameter at its nominal value, no disturbance."""
        return dataclasses.replace(self, **nominal_changes)

    def disturbance(self):
        """A fresh disturbance generator for these settings: a :class:`Disturbance`
        (one input), a :class:`ChannelDisturbances` (one per input channel)."""
        if m == 1:
            return Disturbance(self.w_offset, self.w_amplitude, self.w_hold, self.w_seed)
        return ChannelDisturbances(self.w_offset, self.w_amplitude, self.w_hold, self.w_seed)

    cls = dataclasses.make_dataclass(
        class_name, fields, frozen=True,
        namespace={"__post_init__": __post_init__, "nominal": nominal,
                   "disturbance": disturbance,
                   "__doc__": f"Parameters of a plant with {n_states} states: "
                              + ", ".join(by_name) + "."})
    return cls, infos


@dataclass(frozen=True, eq=False)
class PlantModel:
    """A plant ``x' = rhs(t, x, u, w, params)`` and its nominal quasi-LPV form.

    Attributes
    ----------
    name : str
        Identifier (``[A-Za-z_][A-Za-z0-9_]*``).
    n_states, n_inputs : int
        ``n >= 1`` states, ``1 <= m <= n`` inputs.
    state_names : tuple of str
    rhs : callable
        ``rhs(t, x, u, w, params) -> dx`` (1-D array of length ``n_states``);
        with one input ``u`` a float and ``w`` the scalar disturbance, with m > 1
        inputs ``u`` and ``w`` sequences of m floats (the disturbance of each input
        channel).  A domain error inside (``log`` of a negative number, a division by
        0) gives NaN entries.
    params_type : type
        Frozen dataclass of the plant parameters (:func:`make_params_type`).
    lpv : callable
        ``lpv(p) -> S(p) = [A(p) B(p)]`` of the *nominal* plant, shape
        ``(n, n+m)``; vectorized: ``p`` of shape ``(K, N)`` gives ``(K, n, n+m)``.
    lpv_domain : tuple of (low, high)
        Domain of the scheduling variables.
    scheduling : callable
        ``scheduling(x) -> tuple of N floats``: ``p = p(x)``.
    param_info : tuple of ParamInfo
        Metadata of the fields of ``params_type``, in field order.
    description : str
    scheduling_names : tuple of str
        Names of the N scheduling variables.
    lpv_dep : bool array (n, n+m, N) or None
        Which entries of ``S`` depend on which scheduling variable (speeds up
        the TP transformation; None: unknown).
    digest : str
        Content hash of the plant's definition: equal digests, equal plants.
    source : object
        Where the plant came from: a :class:`plant_models.plant_file.PlantFile`
        (its expressions also give the C code of the native FMUs), or the
        ``"package.module:NAME"`` reference of a Python plant.
    module_source : str or None
        Python source of a module that :func:`plant_from_module` turns back into
        this plant (bundled into the PythonFMU units); for a Python plant, the
        text of its module.
    reference : str
        How a scenario names it: a bundled name, a file path or a Python reference.
    state_units : tuple of str
        The unit of each state (``"1"`` where none is given).
    region : tuple of (low, high) or None
        The box of the states where a derived LPV form holds (a plant file's
        ``[region]``).  A plant with a region and ``lpv = None`` has no LPV form yet:
        it is derived (:mod:`plant_models.embedding`, chosen by
        :func:`tpsmc.design.embedding.best_embedding`).
    input_names : tuple of str
        The names of the m inputs (default ``("u",)`` for one input, ``u1..um``).
    """

    name: str
    n_states: int
    n_inputs: int
    state_names: tuple[str, ...]
    rhs: Callable[..., np.ndarray]
    params_type: type
    lpv: Callable[[Any], np.ndarray]
    lpv_domain: tuple[tuple[float, float], ...]
    scheduling: Callable
    param_info: tuple[ParamInfo, ...]
    description: str = ""
    scheduling_names: tuple[str, ...] = ()
    lpv_dep: Any = None
    digest: str = ""
    source: Any = None
    module_source: str | None = None
    reference: str = ""
    state_units: tuple[str, ...] = ()
    region: tuple | None = None
    input_names: tuple[str, ...] = ()

    def __post_init__(self):
        if not self.state_units:
            object.__setattr__(self, "state_units", ("1",) * self.n_states)
        if not self.scheduling_names:
            object.__setattr__(self, "scheduling_names",
                               tuple(f"p{k + 1}" for k in range(len(self.lpv_domain))))
        m = self.n_inputs
        if isinstance(m, bool) or not isinstance(m, int) or not 1 <= m <= self.n_states:
            raise ValueError(f"plant {self.name!r}: n_inputs = {m!r} is not allowed: a plant "
                             f"has 1 <= m <= n = {self.n_states} inputs (m > n inputs cannot "
                             f"make the m x m matrix C B(p) of the sliding surface invertible)")
        if not self.input_names:
            object.__setattr__(self, "input_names", ("u",) if m == 1 else
                               tuple(f"u{j + 1}" for j in range(m)))
        elif len(self.input_names) != m:
            raise ValueError(f"plant {self.name!r}: {len(self.input_names)} input names for "
                             f"n_inputs = {m}")

    @property
    def n_scheduling(self) -> int:
        """N, the number of scheduling variables."""
        return len(self.lpv_domain)

    @property
    def is_generated(self) -> bool:
        """True for a plant compiled from a plant file (C code available)."""
        return hasattr(self.source, "c_rhs")

    def default_params(self, **changes):
        """Parameter object with the defaults, ``changes`` applied."""
        return self.params_type(**changes)

    def nominal_params(self, params=None):
        """``params`` with every parameter at its nominal value and no disturbance."""
        params = self.params_type() if params is None else params
        return params.nominal()

    def with_params(self, params, **changes):
        """Validated copy of ``params`` with ``changes``; unknown names raise TypeError."""
        names = {f.name for f in dataclasses.fields(self.params_type)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise TypeError(
                f"unknown parameter(s) {unknown} for plant {self.name!r}; allowed: {sorted(names)}")
        return dataclasses.replace(params, **changes)

    def __repr__(self) -> str:
        return (f"PlantModel(name={self.name!r}, n_states={self.n_states}, "
                f"scheduling={self.scheduling_names}, reference={self.reference!r})")


def plant_from_module(module, *, source=None, reference: str = "", module_source=None):
    """The :class:`PlantModel` of a generated plant module (:mod:`plant_models.codegen`).

    The module defines ``NAME``, ``DESCRIPTION``, ``STATES``, ``SCHEDULING``
    (names), ``DOMAIN``, ``X0``, ``PARAMETERS`` (dicts: name, value, unit,
    description, min, max, tunable, nominal), ``DISTURBANCE_DEFAULTS``,
    ``DIGEST``, ``rhs(t, x, u, w, p)`` and ``scheduling(x)`` (and ``lpv(P)`` where the
    design step needs it; the FMUs do not), may define ``STATE_UNITS``, and for a plant
    with several inputs ``INPUTS`` (their names).
    """
    params = [(ParamInfo(d["name"], d.get("unit", ""), d.get("description", ""),
                         d.get("min"), d.get("max"), bool(d.get("tunable", True)),
                         d.get("nominal")), d["value"]) for d in module.PARAMETERS]
    cls_name = "".join(part.capitalize() for part in module.NAME.split("_")) + "Params"
    inputs = tuple(getattr(module, "INPUTS", ("u",)))
    cls, infos = make_params_type(cls_name, len(module.STATES), module.X0, params,
                                  **module.DISTURBANCE_DEFAULTS, n_inputs=len(inputs))
    dep = getattr(module, "LPV_DEP", None)
    return PlantModel(
        name=module.NAME, n_states=len(module.STATES), n_inputs=len(inputs),
        input_names=inputs if len(inputs) > 1 else (),
        state_names=tuple(module.STATES), rhs=module.rhs, params_type=cls,
        lpv=getattr(module, "lpv", None),
        lpv_domain=tuple((float(a), float(b)) for a, b in module.DOMAIN),
        scheduling=module.scheduling, param_info=infos, description=module.DESCRIPTION,
        scheduling_names=tuple(module.SCHEDULING),
        lpv_dep=None if dep is None else np.array(dep, dtype=bool),
        digest=module.DIGEST, source=source, module_source=module_source,
        reference=reference or module.NAME,
        state_units=tuple(getattr(module, "STATE_UNITS", ())))
