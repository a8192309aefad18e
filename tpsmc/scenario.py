"""Named closed-loop scenarios: the paper's three controllers as data.

A scenario is one small TOML file (``tpsmc/scenarios/<name>.toml``) holding
everything a run needs: the plant and its parameters (uncertainty,
disturbance, ``x(0)``), the sliding-mode constants (:class:`SMCParams`), the
TP transformation settings, the PDC design settings, the reference and the
horizon.  The bundled scenarios are the paper's figures:

========  ==========================================  =========================
name      controller                                  figures
========  ==========================================  =========================
fig12     TPASMC: conventional surface, (13)          Figs 1-2
fig34     TPAISMC: integral surface (11), (13)        Figs 3-4
fig56     TPAISMC with the sigma-adaptation (22)      Figs 5-6
========  ==========================================  =========================

File layout (every section but ``[reference]`` required)::

    name = "fig34"
    title = "..."
    description = "..."
    plant_model = "paper27"        # a bundled plant, a plant file (relative to this file)
                                   # or "package.module:NAME" (plant_models.get_plant)
    stop_time = 10.0               # s
    step = 1e-3                    # communication step h (s)

    [plant]        # fields of the plant's params_type (e.g. Paper27Params)
    [controller]   # fields of SMCParams; with m > 1 inputs C is m rows of n numbers and
                   #   k0, kbar, psi, eps, mu a number or m numbers (one per channel);
                   #   without C the surface is C = B(p_c)^+ (tpsmc.design.surface)
    [tp]           # grid, hull, sv_tol, keep  (tpsmc.design.tp.tp_transform; hull = "best":
                   #   chosen by the decay rate it allows, see Scenario.design)
    [pdc]          # alpha, gamma, phi, damping, solver (tpsmc.design.pdc.design_pdc)
    [reference]    # optional: type = "harmonic", sin, cos, omega, offset
    [plant_fmu]    # optional: co-simulate a plant FMU tpsmc did not build (see below)

Omitted plant/controller fields take their dataclass defaults; unknown keys
are errors.  The design (TP model + PDC gains) depends only on
``plant_model``, ``[tp]`` and ``[pdc]`` (:meth:`Scenario.design_key`); it is
computed on first use and cached on the scenario object, and carried over by
:meth:`Scenario.with_overrides` when those inputs do not change.

A plant FMU from another tool (``[plant_fmu]``, :class:`PlantFmuSpec`, docs/plant_fmus.md)::

    [plant_fmu]
    path = "Crane.fmu"                 # relative to the scenario file
    states = ["trolley.s", "trolley.v", "rope.angle", "rope.rate"]   # x[1..n], FMU names
    input = "motor.force"              # the FMU input that receives u
    # x0 = ["s0", "v0", "a0", "r0"]    # optional: FMU parameters that take x(0) (else the
                                       #   states take it as start values)
    interface = "auto"                 # "me", "cs" or "auto" (ME where the FMU has it)
    solver = "rk4"                     # ME: "rk4" (substeps of [plant] internal_step) or
    tolerance = 1e-8                   #   "cvode" (relative tolerance)
    region = { "trolley.s" = [-1.0, 1.0], "rope.angle" = [-0.6, 0.6] }
    [plant_fmu.start]                  # start values by the FMU's own names; those of
    "rope.length" = 1.2                #   states are x(0) (they become [plant] x0)

The controller is designed from ``plant_model`` (the plant file the FMU is checked
against, :mod:`tpsmc.cosim.plant_fmu`), or, without ``plant_model``, from the FMU alone
(:mod:`tpsmc.cosim.fmu_design`: ``region`` then gives every state an interval holding 0;
:data:`FMU_SCENARIO_LOADER` loads such a scenario, :func:`load_scenario` refuses it
naming that function); the FMU engines co-simulate the controller FMU with the plant
FMU.  The table's form is checked here (the file exists, the keys, the
kinds of the values, region keys among the states, x(0) given once); the names and
values against the FMU's model description when the FMU is opened
(:func:`tpsmc.cosim.plant_fmu.open_plant_fmu`, which every command calls right after
loading the scenario).  The plant FMU has no disturbance input, so ``[plant]
w_offset`` and ``w_amplitude`` must be 0.

Flat override names (also the FMU variable names): ``"plant.<field>"``,
``"controller.<field>"``, ``"tp.<key>"``, ``"pdc.<key>"``,
``"reference.<key>"``, ``"step"``, ``"stop_time"``; array elements in FMI
notation, 1-based: ``"plant.x0[3]"``, ``"controller.C[1]"``, with m > 1 inputs
``"controller.kbar[2]"``, ``"controller.C[2,3]"``; with a plant FMU,
``"plant_fmu.start.<FMU name>"`` (a state's name sets its entry of ``plant.x0``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Callable

import numpy as np

from plant_models import PlantError, bundled_plants, get_plant
from plant_models.base import PlantModel
from plant_models.expressions import shown
from plant_models.plant_file import MAX_FILE_BYTES

from .files import TextFileError, check_table, parse_toml, read_text_file
from .result import MAX_STEPS, SimulationResult, step_count
from .runtime.checks import is_int, is_real
from .runtime.control import AdaptiveSMC, SMCParams
from .runtime.errors import TPSMCError
from .runtime.reference import HarmonicReference
from .runtime.tp_model import HULLS
from .runtime.variables import xml_text_problem
from .simulate import simulate

__all__ = [
    "Scenario", "Design", "ScenarioError", "load_scenario", "scenario_names",
    "scenario_path", "PAPER_SCENARIOS", "TP_HULLS", "SCENARIO_NAME", "safe_name", "SETTINGS",
    "PlantFmuSpec", "FMU_SCENARIO_LOADER", "PLANT_FMU_INTERFACES", "PLANT_FMU_SOLVERS",
    "PLANT_FMU_START",
]

#: Allowed ``[tp] hull`` values: a hull type of :func:`tpsmc.design.tp.tp_transform`, or
#: ``"best"``: the candidate (hull type and, within ``keep``, number of weighting
#: functions) with the largest feasible decay rate under the scenario's ``[pdc]``
#: constraints (:func:`tpsmc.design.hull_choice.best_hull`), chosen in :meth:`Scenario.design`.
TP_HULLS = HULLS + ("best",)

_TOP_KEYS = ("name", "title", "description", "plant_model", "stop_time", "step", "max_steps")
_SECTIONS = ("plant", "controller", "tp", "pdc", "reference", "plant_fmu")
_TP_KEYS = ("grid", "hull", "sv_tol", "keep", "max_grid_points")
#: What a scenario name may be: it names files (``<out>/<name>.csv``, the build folder
#: ``build/fmus/<name>``), so a single plain file name: letters, digits, ``_``, ``-``,
#: ``+`` and ``.``, not starting with ``.`` or ``-``, at most 100 characters.
SCENARIO_NAME = re.compile(r"[A-Za-z0-9_+][A-Za-z0-9_.+-]{0,99}")
_PDC_KEYS = ("alpha", "gamma", "phi", "damping", "solver")
_REF_KEYS = ("type", "sin", "cos", "omega", "offset")
_INDEXED = re.compile(r"(?P<base>[A-Za-z_][A-Za-z0-9_.]*)\[(?P<index>[0-9]+(?:,[0-9]+)?)\]")


class ScenarioError(TPSMCError, ValueError):
    """A scenario file, dict or override is invalid."""


# ---------------------------------------------------------------------------
# bundled files


def _bundled_dir():
    return resources.files("tpsmc") / "scenarios"


#: The paper's scenarios (Figures 1-6): what ``tpsmc figures`` and the reproduction report
#: run; the other bundled scenarios are plant-file examples.
PAPER_SCENARIOS = ("fig12", "fig34", "fig56")


def scenario_names() -> list[str]:
    """Names of the bundled scenarios (sorted)."""
    return sorted(p.name[:-5] for p in _bundled_dir().iterdir() if p.name.endswith(".toml"))


def scenario_path(name: str):
    """Path (a ``Traversable``) of the bundled scenario ``name``."""
    names = scenario_names()
    if name not in names:
        raise ScenarioError(f"unknown scenario {name!r}; bundled scenarios: {names}")
    return _bundled_dir() / f"{name}.toml"


def load_scenario(name_or_path, *, settings: dict | None = None,
                  plant_from_fmu: Callable | None = None) -> "Scenario":
    """Load a bundled scenario by name (``"fig12"``, ...) or a TOML file by path.

    Parameters
    ----------
    name_or_path : str or os.PathLike
        A bundled name (see :func:`scenario_names`) or the path of a TOML file.
    settings : dict, optional
        ``{"stop_time": T, "step": H, "max_steps": N, "max_grid_points": M}`` (None
        entries ignored): the horizon, the step and the limits on work, over the
        file's (``max_steps``, ``[tp] max_grid_points``), applied before the
        scenario is checked, so that a file is judged with them (the command line's
        ``--stop-time``, ``--step``, ``--max-steps``, ``--max-grid-points``).
    plant_from_fmu : callable, optional
        ``plant_from_fmu(spec, where, name) -> PlantModel``: the plant of a scenario with
        ``[plant_fmu]`` and no ``plant_model``, designed from the FMU (what
        :data:`FMU_SCENARIO_LOADER` passes); without it such a scenario is a
        ScenarioError that names the loader.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        Unknown name, missing file, invalid TOML or invalid content.
    """
    if isinstance(name_or_path, str) and name_or_path in scenario_names():
        text = scenario_path(name_or_path).read_text(encoding="utf-8")
        return Scenario.from_toml(text, default_name=name_or_path, settings=settings,
                                  plant_from_fmu=plant_from_fmu)
    path = Path(name_or_path)
    if not path.exists():  # a folder or a FIFO is refused as such when it is read
        raise ScenarioError(
            f"scenario {shown(str(name_or_path))} is neither a bundled name {scenario_names()} "
            f"nor an existing TOML file")
    try:
        text = read_text_file(path, MAX_FILE_BYTES, "plant_models.plant_file.MAX_FILE_BYTES")
    except TextFileError as exc:
        raise ScenarioError(f"scenario file {shown(str(path))} is {exc}") from None
    return Scenario.from_toml(text, default_name=path.stem, source=str(path),
                              settings=settings, plant_from_fmu=plant_from_fmu)


def safe_name(text: str) -> str:
    """``text`` made a scenario name (:data:`SCENARIO_NAME`): every other character
    becomes ``_`` (the default name of a scenario file is its stem, made safe)."""
    out = re.sub(r"[^A-Za-z0-9_.+-]", "_", str(text))[:100]
    return out if SCENARIO_NAME.fullmatch(out) else ("_" + out)[:100]


# ---------------------------------------------------------------------------
# value checks


def _plain(v):
    """``v`` as plain TOML/JSON data (tuples and arrays to lists, numpy scalars to Python)."""
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_plain(e) for e in v]
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, dict):
        return {k: _plain(e) for k, e in v.items()}
    return v


def _coerce_like(where: str, value, default):
    """Check ``value`` has the kind of the field default ``default`` (see module doc)."""
    if isinstance(value, bool) and not isinstance(default, bool):
        raise ScenarioError(f"{where} must be a number or string, not a boolean ({value!r})")
    if default is dataclasses.MISSING:
        return value
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ScenarioError(f"{where} must be true or false, got {value!r}")
        return value
    if is_int(default) and not hasattr(default, "name"):  # int, not an IntEnum
        if not (is_int(value) or (is_real(value) and float(value).is_integer())):
            raise ScenarioError(f"{where} must be an integer, got {value!r}")
        return int(value)
    if isinstance(default, float):
        if not is_real(value):
            raise ScenarioError(f"{where} must be a real number, got {value!r}")
        return float(value)
    if isinstance(default, (tuple, list)):
        if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
            raise ScenarioError(
                f"{where} must be a sequence of {len(default)} numbers, got {value!r}")
        value = list(value)
        if len(value) != len(default):
            raise ScenarioError(
                f"{where} must have {len(default)} entries, got {len(value)}: {value!r}")
        if not all(is_real(v) for v in value):
            raise ScenarioError(f"{where} must contain real numbers only, got {value!r}")
        return tuple(float(v) for v in value)
    return value


def _fields(cls) -> dict:
    out = {}
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:  # pragma: no cover - none today
            out[f.name] = f.default_factory()
        else:
            out[f.name] = dataclasses.MISSING
    return out


def _build(where: str, cls, data: dict, checked: dict | None = None):
    """``cls(**data, **checked)`` with unknown keys, wrong kinds and constructor errors
    reported (``checked``: values the caller checked itself)."""
    fields = _fields(cls)
    checked = checked or {}
    _check_keys(where, {**data, **checked}, sorted(fields),
                sorted(k for k, d in fields.items() if d is dataclasses.MISSING))
    kw = {k: _coerce_like(f"{where} {k}", v, fields[k]) for k, v in data.items()}
    kw.update(checked)
    try:
        return cls(**kw)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"{where}: {exc}") from exc


def _check_keys(where: str, data, allowed, required=()):
    check_table(where, data, allowed, required, error=ScenarioError)


def _positive(where: str, v, *, allow_zero=False) -> float:
    if not is_real(v) or not math.isfinite(v) or v < 0.0 or (v == 0.0 and not allow_zero):
        rel = ">= 0" if allow_zero else "> 0"
        raise ScenarioError(f"{where} must be a finite real number {rel}, got {v!r}")
    return float(v)


def _check_tp(where: str, tp: dict, n_params: int) -> dict:
    from .design.tp import MAX_GRID_POINTS, check_grid_points
    from .runtime.errors import DomainError
    _check_keys(where, tp, _TP_KEYS, required=("grid",))
    grid = tp["grid"]
    grid = [grid] * n_params if is_int(grid) else grid
    if (not isinstance(grid, (list, tuple)) or len(grid) != n_params
            or not all(is_int(g) and g >= 2 for g in grid)):
        raise ScenarioError(
            f"{where} grid must be an integer >= 2 or a list of {n_params} such integers "
            f"(one per scheduling parameter), got {tp['grid']!r}")
    out = {"grid": [int(g) for g in grid], "hull": tp.get("hull", "cno")}
    limit = tp.get("max_grid_points", MAX_GRID_POINTS)
    if not is_int(limit) or limit < 1:
        raise ScenarioError(f"{where} max_grid_points must be an integer >= 1, got {limit!r}")
    try:  # before anything is sampled (the C B(p) check below samples the grid)
        check_grid_points(out["grid"], n_params, int(limit))
    except DomainError as exc:
        raise ScenarioError(f"{where}: {exc}") from None
    if "max_grid_points" in tp:
        out["max_grid_points"] = int(limit)
    if not isinstance(out["hull"], str) or out["hull"] not in TP_HULLS:
        raise ScenarioError(f"{where} hull = {out['hull']!r} is unknown; allowed: "
                            f"{', '.join(TP_HULLS)}")
    if "sv_tol" in tp:
        out["sv_tol"] = _positive(f"{where} sv_tol", tp["sv_tol"], allow_zero=True)
    if "keep" in tp:
        keep = tp["keep"]
        keep = [keep] * n_params if is_int(keep) else keep
        if (not isinstance(keep, (list, tuple)) or len(keep) != n_params
                or not all(is_int(k) and k >= 1 for k in keep)):
            raise ScenarioError(
                f"{where} keep must be an integer >= 1 or a list of {n_params} such integers, "
                f"got {tp['keep']!r}")
        out["keep"] = [int(k) for k in keep]
    return out


def _check_pdc(where: str, pdc: dict) -> dict:
    _check_keys(where, pdc, _PDC_KEYS, required=("alpha",))
    out = {"alpha": _positive(f"{where} alpha", pdc["alpha"], allow_zero=True)}
    if ("gamma" in pdc) != ("phi" in pdc):
        raise ScenarioError(f"{where}: the input constraint needs both gamma and phi, or neither")
    if "phi" in pdc:
        out["phi"] = _positive(f"{where} phi", pdc["phi"])
    if "gamma" in pdc:
        g = pdc["gamma"]
        if isinstance(g, list):  # a bound per input channel
            if not g:
                raise ScenarioError(f"{where} gamma must be a number or a list of one number "
                                    f"per input, got []")
            out["gamma"] = [_positive(f"{where} gamma[{j + 1}]", v) for j, v in enumerate(g)]
        else:
            out["gamma"] = _positive(f"{where} gamma", g)
    if "damping" in pdc:
        v = pdc["damping"]
        if not is_real(v) or not math.isfinite(v) or not 0.0 < v < 1.0:
            raise ScenarioError(
                f"{where} damping must be a real number in the open interval (0, 1) "
                f"(a damping-ratio floor), got {v!r}")
        out["damping"] = float(v)
    if "solver" in pdc:
        if not isinstance(pdc["solver"], str):
            raise ScenarioError(f"{where} solver must be a cvxpy solver name, got {pdc['solver']!r}")
        out["solver"] = pdc["solver"]
    return out


def _check_reference(where: str, ref, n: int):
    if ref is None:
        return None
    _check_keys(where, ref, _REF_KEYS, required=("type",))
    if ref["type"] == "zero":
        extra = sorted(set(ref) - {"type"})
        if extra:
            raise ScenarioError(f"{where}: type 'zero' takes no other keys, got {extra}")
        return None
    if ref["type"] != "harmonic":
        raise ScenarioError(f"{where} type must be 'harmonic' or 'zero', got {ref['type']!r}")
    kw = {k: v for k, v in ref.items() if k != "type"}
    for key in ("sin", "cos", "offset"):
        if key in kw:
            v = kw[key]
            if (isinstance(v, (str, bytes)) or not hasattr(v, "__len__") or len(v) != n
                    or not all(is_real(e) for e in v)):
                raise ScenarioError(f"{where} {key} must be a list of {n} real numbers, got {v!r}")
    if "omega" in kw and not is_real(kw["omega"]):
        raise ScenarioError(f"{where} omega must be a real number, got {kw['omega']!r}")
    kw.setdefault("sin", [0.0] * n)
    kw.setdefault("cos", [0.0] * n)
    try:
        return HarmonicReference(**kw)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"{where}: {exc}") from exc


# ---------------------------------------------------------------------------
# [plant_fmu]: a plant FMU tpsmc did not build

#: What loads a scenario whose plant is designed from its plant FMU (``[plant_fmu]``
#: without ``plant_model``): above this module, since it opens the FMU.
FMU_SCENARIO_LOADER = "tpsmc.cosim.fmu_design.load_any_scenario"
#: ``[plant_fmu] interface``: the FMU's Model Exchange or Co-Simulation interface, or
#: "auto" (Model Exchange where the FMU has it and the master can integrate it).
PLANT_FMU_INTERFACES = ("auto", "me", "cs")
#: ``[plant_fmu] solver``: how the master integrates a Model Exchange plant
#: (:class:`tpsmc.cosim.model_exchange.Integrator`).
PLANT_FMU_SOLVERS = ("rk4", "cvode")
#: The prefix of the override names of the plant FMU's start values.
PLANT_FMU_START = "plant_fmu.start."
_PLANT_FMU_KEYS = ("path", "states", "input", "x0", "interface", "solver", "tolerance",
                   "region", "start")
#: Longest FMU variable name a scenario may give (characters).
_MAX_FMU_NAME = 1000


@dataclass(frozen=True)
class PlantFmuSpec:
    """The ``[plant_fmu]`` table of a scenario, its form checked (not yet against the FMU:
    :func:`tpsmc.cosim.plant_fmu.open_plant_fmu`).

    Attributes
    ----------
    path : str
        The FMU file, absolute (the table's ``path`` relative to the scenario file).
    states : tuple of str
        The FMU variables of ``x[1..n]``.
    input : str
        The FMU input that receives ``u``.
    x0 : tuple of str
        FMU variables (parameters) that take ``x(0)``, one per state; ``()``: the states
        take it as start values.
    interface : {"auto", "me", "cs"}
    solver : {"rk4", "cvode"}
    tolerance : float
        CVODE's relative tolerance.
    region : dict
        State name -> ``(low, high)``: where the plant is probed (any subset of the states).
    start : dict
        FMU variable name -> start value (the states' start values are the scenario's
        ``[plant] x0`` and are not kept here).
    """

    path: str
    states: tuple
    input: str
    x0: tuple = ()
    interface: str = "auto"
    solver: str = "rk4"
    tolerance: float = 1e-8
    region: dict = dataclasses.field(default_factory=dict)
    start: dict = dataclasses.field(default_factory=dict)

    def to_dict(self) -> dict:
        """The table (plain data; ``path`` absolute)."""
        return {"path": self.path, "states": list(self.states), "input": self.input,
                "x0": list(self.x0), "interface": self.interface, "solver": self.solver,
                "tolerance": self.tolerance,
                "region": {k: list(v) for k, v in self.region.items()},
                "start": dict(self.start)}


def _fmu_name(where: str, value) -> str:
    if not isinstance(value, str) or not value or len(value) > _MAX_FMU_NAME:
        raise ScenarioError(f"{where} must be the name of an FMU variable (a non-empty string "
                            f"of at most {_MAX_FMU_NAME} characters), got {shown(value)}")
    problem = xml_text_problem(value)
    if problem is not None:
        raise ScenarioError(f"{where} = {shown(value)} is not allowed: {problem}")
    return value


def _check_plant_fmu(where: str, table, source, plant: PlantModel | None,
                     plant_data: dict) -> tuple[PlantFmuSpec, dict]:
    """The :class:`PlantFmuSpec` of ``table`` and the ``[plant]`` data with the states'
    start values as ``x0``.

    ``plant`` None: the scenario has no ``plant_model`` and its plant is designed from the
    FMU; then ``n`` is the number of ``states``, every state needs a ``region`` that holds
    0 (the FTC form is taken about the origin), and the ``[plant]`` data are returned as
    given (the x(0) defaults are the FMU's, known once it is opened)."""
    if not isinstance(table, dict):
        raise ScenarioError(f"{where} must be a table, got {shown(table)}")
    _check_keys(where, table, _PLANT_FMU_KEYS, required=("path", "states", "input"))
    path = table["path"]
    if not isinstance(path, str) or not path:
        raise ScenarioError(f"{where} path must be the FMU's file name, got {shown(path)}")
    full = Path(path) if Path(path).is_absolute() or not source else \
        Path(source).parent / path
    if not full.is_file():
        raise ScenarioError(f"{where} path = {shown(path, 120)}: no such file "
                            f"({shown(str(full), 120)}"
                            + (", relative to the scenario file)" if source else ")"))
    states = table["states"]
    if plant is None:
        if not isinstance(states, list) or not states:
            raise ScenarioError(f"{where} states must list the FMU variables of x[1..n] (at "
                                f"least one), got {shown(states)}")
        n = len(states)
    else:
        n = plant.n_states
    if not isinstance(states, list) or len(states) != n:
        raise ScenarioError(f"{where} states must list the {n} FMU variables of x[1..{n}] "
                            f"(plant {plant.name!r} has {n} states), got {shown(states)}")
    states = tuple(_fmu_name(f"{where} states[{j + 1}]", v) for j, v in enumerate(states))
    twice = sorted({v for v in states if states.count(v) > 1})
    if twice:
        raise ScenarioError(f"{where} states name {shown(twice)} more than once")
    inp = _fmu_name(f"{where} input", table["input"])
    if inp in states:
        raise ScenarioError(f"{where} input = {shown(inp)} is also one of the states")
    x0_names = table.get("x0", [])
    if not isinstance(x0_names, list) or len(x0_names) not in (0, n):
        raise ScenarioError(f"{where} x0 must list the {n} FMU variables that take x(0), or "
                            f"be left out (the states take it), got {shown(x0_names)}")
    x0_names = tuple(_fmu_name(f"{where} x0[{j + 1}]", v) for j, v in enumerate(x0_names))
    clash = sorted({v for v in x0_names if x0_names.count(v) > 1 or v in states or v == inp})
    if clash:
        raise ScenarioError(f"{where} x0 names {shown(clash)} twice, or a state or the input")
    interface = table.get("interface", "auto")
    if interface not in PLANT_FMU_INTERFACES:
        raise ScenarioError(f"{where} interface = {shown(interface)} is not allowed; allowed: "
                            f"{', '.join(PLANT_FMU_INTERFACES)}")
    solver = table.get("solver", "rk4")
    if solver not in PLANT_FMU_SOLVERS:
        raise ScenarioError(f"{where} solver = {shown(solver)} is not allowed; allowed: "
                            f"{', '.join(PLANT_FMU_SOLVERS)}")
    tol = table.get("tolerance", 1e-8)
    if not is_real(tol) or not 0.0 < tol < 1.0:
        raise ScenarioError(f"{where} tolerance must be a real number > 0 and < 1, got "
                            f"{shown(tol)}")
    region = table.get("region", {})
    if not isinstance(region, dict):
        raise ScenarioError(f"{where} region must be a table of state name -> [low, high], "
                            f"got {shown(region)}")
    out_region = {}
    for key, bounds in region.items():
        if key not in states:
            raise ScenarioError(f"{where} region: {shown(key)} is not one of the states "
                                f"{list(states)}")
        if (not isinstance(bounds, (list, tuple)) or len(bounds) != 2
                or not all(is_real(b) and math.isfinite(b) for b in bounds)
                or not bounds[0] < bounds[1]):
            raise ScenarioError(f"{where} region {shown(key)} must be [low, high] with finite "
                                f"low < high, got {shown(bounds)}")
        out_region[key] = (float(bounds[0]), float(bounds[1]))
    if plant is None:  # designed from the FMU: the region is the form's domain
        missing = [s for s in states if s not in out_region]
        if missing:
            raise ScenarioError(
                f"{where} region has no bounds for {shown(missing)}: without plant_model the "
                f"controller is designed from the FMU on the region, so region gives every "
                f"state [low, high] (holding 0)")
        for key, (lo, hi) in out_region.items():
            if not lo <= 0.0 <= hi:
                raise ScenarioError(
                    f"{where} region {shown(key)} = [{lo!r}, {hi!r}] does not hold 0: the "
                    f"design from the FMU embeds f0(x) = A(x) x about the origin (the "
                    f"equilibrium), so each interval must hold 0")
    start = table.get("start", {})
    if not isinstance(start, dict):
        raise ScenarioError(f"{where} start must be a table of FMU variable name -> value, "
                            f"got {shown(start)}")
    values, x0_given = {}, {}
    for key, value in start.items():
        name = _fmu_name(f"{where} start key", key)
        if isinstance(value, (list, dict)) or not (isinstance(value, (bool, str)) or is_real(value)):
            raise ScenarioError(f"{where} start {shown(name)} must be a number, a boolean or a "
                                f"string, got {shown(value)}")
        if name == inp:
            raise ScenarioError(f"{where} start {shown(name)}: the input receives the "
                                f"controller's u, it takes no start value")
        if name in x0_names:
            raise ScenarioError(f"{where} start {shown(name)} is x0[{x0_names.index(name) + 1}]: "
                                f"give x(0) as a state's start value or in [plant] x0")
        if name in states:
            if isinstance(value, bool) or not is_real(value) or not math.isfinite(value):
                raise ScenarioError(f"{where} start {shown(name)} (state x[{states.index(name) + 1}]) "
                                    f"must be a finite real number, got {shown(value)}")
            x0_given[states.index(name)] = float(value)
        else:
            values[name] = value
    plant_data = dict(plant_data)
    given = plant_data.get("x0")
    if plant is None:
        return PlantFmuSpec(str(full.resolve()), states, inp, x0_names, interface, solver,
                            float(tol), out_region, values), plant_data
    if x0_given and (given is None or (isinstance(given, list) and len(given) == n)):
        # (another [plant] x0 is refused by the parameter class, with its message)
        if given is not None:
            for j, v in x0_given.items():
                if not (is_real(given[j]) and float(given[j]) == v):
                    raise ScenarioError(
                        f"{where} start {shown(states[j])} = {v!r} and [plant] x0[{j + 1}] = "
                        f"{shown(given[j])} both give x{j + 1}(0); give it once")
        x0 = list(plant.default_params().x0 if given is None else given)
        for j, v in x0_given.items():
            x0[j] = v
        plant_data["x0"] = x0
    spec = PlantFmuSpec(str(full.resolve()), states, inp, x0_names, interface, solver,
                        float(tol), out_region, values)
    return spec, plant_data


def _check_no_disturbance(where: str, params) -> None:
    """A plant FMU has no disturbance input: the plant file's must be off."""
    for key in ("w_offset", "w_amplitude"):
        v = getattr(params, key, 0.0)
        if v != 0.0:
            raise ScenarioError(
                f"{where} [plant] {key} = {v!r} is not allowed with [plant_fmu]: the plant FMU "
                f"has no disturbance input, so the co-simulation could not apply it; set "
                f"w_offset = 0 and w_amplitude = 0")


#: The settings a command line gives a scenario when it is loaded (:func:`load_scenario`).
SETTINGS = ("stop_time", "step", "max_steps", "max_grid_points")


def _with_settings(data, settings):
    """``data`` with the settings of :func:`load_scenario` applied (None entries kept)."""
    if not settings:
        return data
    _check_keys("settings", settings, SETTINGS)
    if not isinstance(data, dict):
        return data
    data = dict(data)
    for key in ("stop_time", "step", "max_steps"):
        if settings.get(key) is not None:
            data[key] = settings[key]
    if settings.get("max_grid_points") is not None and isinstance(data.get("tp"), dict):
        data["tp"] = {**data["tp"], "max_grid_points": settings["max_grid_points"]}
    return data


# ---------------------------------------------------------------------------
# TOML writer (stdlib tomllib only reads); the data are flat tables of scalars and lists


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if is_int(v):
        return str(int(v))
    if is_real(v):
        v = float(v)
        if not math.isfinite(v):
            return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a valid TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(e) for e in v) + "]"
    if isinstance(v, dict):  # an inline table (TOML 1.0: one line)
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_value(e)}"
                               for k, e in v.items() if e is not None) + "}"
    raise ScenarioError(f"cannot write {v!r} ({type(v).__name__}) to TOML")


def _to_toml(data: dict) -> str:
    lines = [f"{k} = {_toml_value(data[k])}" for k in _TOP_KEYS if data.get(k) is not None]
    for sec in _SECTIONS:
        table = data.get(sec)
        if table is None:
            continue
        lines += ["", f"[{sec}]"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in table.items() if v is not None]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------
# the scenario


@dataclass(frozen=True)
class Design:
    """The design step of a scenario: TP model and PDC gains.

    Attributes
    ----------
    model : tpsmc.design.tp.TPModel
    pdc : tpsmc.design.pdc.PDCDesign
    selection : dict or None
        With ``[tp] hull = "best"``: how the hull was chosen
        (:meth:`tpsmc.design.hull_choice.HullSelection.to_dict`: the rule, the chosen hull and
        ``keep``, its decay-rate figure and every candidate's); None otherwise.
    embedding : dict or None
        For a plant whose LPV form is derived: how the form was chosen
        (:meth:`tpsmc.design.embedding.EmbeddingSelection.to_dict`: the rule, the chosen
        candidate, its figure and every candidate's); None otherwise.
    """

    model: Any
    pdc: Any
    selection: dict | None = None
    embedding: dict | None = None

    def to_dict(self) -> dict:
        """JSON-able form (``{"model": ..., "pdc": ...}``, ``"selection"`` when the
        hull was chosen by the design, ``"embedding"`` when the LPV form was)."""
        d = {"model": self.model.to_dict(), "pdc": self.pdc.to_dict()}
        if self.selection is not None:
            d["selection"] = self.selection
        if self.embedding is not None:
            d["embedding"] = self.embedding
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Design":
        """Inverse of :meth:`to_dict`."""
        from .design.pdc import PDCDesign
        from .runtime.tp_model import TPModel
        return cls(TPModel.from_dict(d["model"]), PDCDesign.from_dict(d["pdc"]),
                   d.get("selection"), d.get("embedding"))


def _resolve_plant(where: str, ref, source) -> PlantModel:
    """The plant of ``plant_model``: a name, a plant file (relative to the scenario file),
    ``"package.module:NAME"``, or an inline plant definition (a table)."""
    from plant_models.plant_file import PlantFileError, parse_plant
    try:
        if isinstance(ref, dict):
            return parse_plant(ref, f"{where} plant_model (inline)").plant_model(
                reference=str(ref.get("plant", {}).get("name", "inline")))
        if not isinstance(ref, str):
            raise PlantError(f"must be a plant name, a plant file or 'package.module:NAME', "
                             f"got {ref!r}")
        base = Path(source).parent if source else None
        return get_plant(ref, base_dir=base)
    except (PlantError, PlantFileError) as exc:
        raise ScenarioError(f"{where} plant_model: {exc}") from None


_GAIN_CHECKS: dict = {}


def _check_surface_gain(where: str, plant: PlantModel, C, grid) -> None:
    """Assumption 2 on the plant's LPV form: ``C B(p)`` invertible on the grid of the
    scheduling variables that the TP model samples
    (:func:`tpsmc.design.surface.check_surface`)."""
    key = (plant.digest or plant.reference, tuple(C), tuple(grid))
    if key in _GAIN_CHECKS:
        msg = _GAIN_CHECKS[key]
    else:
        from .design.surface import check_surface
        try:
            check_surface(where, plant, C, grid, error=ScenarioError)
            msg = None
        except ScenarioError as exc:
            msg = str(exc) + ("; the domain is the image of the plant file's [region]: choose "
                              "a region where C B(x) keeps its sign"
                              if getattr(plant, "region", None) is not None else "")
        _GAIN_CHECKS[key] = msg
    if msg is not None:
        raise ScenarioError(msg)


def _derived_plant(where: str, plant: PlantModel, tp, pdc: dict, C):
    """The best derived form of ``plant`` (a plant file with [region] and no [lpv]) for
    the scenario's [tp] and [pdc] constraints, among the forms where ``C B(p)`` keeps
    its sign (:func:`tpsmc.design.embedding.derived_plant`); and the choice's record."""
    from plant_models.plant_file import PlantFileError

    from .cache import CacheError
    from .design.embedding import derived_plant
    from .design.surface import check_surface
    from .design.tp import MAX_GRID_POINTS
    from .runtime.errors import DomainError
    key = f"{where} [tp]"
    _check_keys(key, tp, _TP_KEYS, required=("grid",))
    why = (f"plant {plant.name} derives its LPV form ([region], no [lpv]), whose number of "
           f"scheduling variables comes with the form chosen")
    if not is_int(tp["grid"]) or tp["grid"] < 2:
        raise ScenarioError(f"{key} grid = {tp['grid']!r} is not allowed: {why}, so grid must "
                            f"be one integer >= 2 (the points per scheduling variable)")
    keep = tp.get("keep")
    if keep is not None and (not is_int(keep) or keep < 1):
        raise ScenarioError(f"{key} keep = {keep!r} is not allowed: {why}, so keep must be one "
                            f"integer >= 1")
    checked = _check_tp(key, tp, 1)  # the other keys, as for any plant
    n = plant.n_states

    def admissible(candidate):
        d = candidate.plant_file
        grid = [tp["grid"]] * len(d.scheduling)
        try:
            from .design.tp import check_grid_points
            check_grid_points(grid, len(grid), checked.get("max_grid_points", MAX_GRID_POINTS))
        except DomainError:
            return None  # skipped as too large by the judge, with its reason
        form = SimpleNamespace(name=d.name, lpv=d.lpv, lpv_domain=candidate.domain,
                               n_states=n, n_inputs=1,
                               scheduling_names=[s.name for s in d.scheduling])
        try:
            check_surface("C", form, C, grid, error=ScenarioError)
        except ScenarioError as exc:
            return str(exc)
        return None

    hull = checked["hull"]
    try:
        return derived_plant(plant, int(tp["grid"]), hull=hull,
                             sv_tol=checked.get("sv_tol", 1e-10), keep=keep,
                             gamma=pdc.get("gamma"), phi=pdc.get("phi"),
                             damping=pdc.get("damping"), solver=pdc.get("solver"),
                             max_grid_points=checked.get("max_grid_points"),
                             admissible=admissible,
                             admissible_key=json.dumps([float(c) for c in C]))
    except (DomainError, PlantFileError, CacheError) as exc:
        raise ScenarioError(f"{where} plant_model: {exc}") from None


def _check_controller(where: str, plant: PlantModel, data) -> SMCParams:
    """The ``[controller]`` table as :class:`SMCParams` for the plant's m inputs: ``C`` a row
    of n numbers (one input) or m rows (omitted: ``B(p_c)^+``,
    :func:`tpsmc.design.surface.default_surface`); with m > 1 inputs ``k0, kbar, psi, eps,
    mu`` each a number (every channel) or m numbers."""
    from .runtime.control import CHANNEL_FIELDS
    if not isinstance(data, dict):
        raise ScenarioError(f"{where} must be a table, got {shown(data)}")
    n, m = plant.n_states, plant.n_inputs
    data = dict(data)
    if "C" not in data and plant.lpv is None:
        raise ScenarioError(f"{where}: missing required key(s) ['C']: plant {plant.name!r} "
                            f"derives its LPV form, and the candidate forms are judged with "
                            f"the sliding surface, so C is given (the default B(p_c)^+ needs "
                            f"the form first)")
    if "C" not in data:
        from .design.surface import default_surface
        from .runtime.errors import SlidingSurfaceError
        try:
            data["C"] = default_surface(plant).tolist()
        except SlidingSurfaceError as exc:
            raise ScenarioError(f"{where}: {exc}") from None
    if m == 1:
        if "switching" in data:
            raise ScenarioError(f"{where} switching is for plants with m > 1 inputs (the "
                                f"unit-vector law); with one input the law is (29)")
        smc = _build(where, SMCParams, data)
        if smc.n_inputs != 1 or len(smc.C) != n:
            got = len(smc.C) if smc.n_inputs == 1 else f"{smc.n_inputs} rows"
            raise ScenarioError(f"{where} C must have n = {n} entries for plant "
                                f"{plant.name!r}, got {got}")
        return smc
    C = data["C"]
    if isinstance(C, (str, bytes)) or not isinstance(C, (list, tuple)) or len(C) != m or any(
            isinstance(r, (str, bytes)) or not isinstance(r, (list, tuple)) or len(r) != n
            or not all(is_real(v) for v in r) for r in C):
        raise ScenarioError(f"{where} C must be m x n = {m} x {n} numbers (a list of m rows of "
                            f"n, one row per input) for plant {plant.name!r}, got {shown(C)}")
    channels = {}
    for name in CHANNEL_FIELDS:
        if name not in data:
            continue
        v = data.pop(name)
        many = isinstance(v, (list, tuple))
        if (many and len(v) != m) or not all(is_real(e) for e in (v if many else [v])):
            raise ScenarioError(f"{where} {name} must be a real number or a list of m = {m} "
                                f"real numbers (one per input channel), got {shown(v)}")
        channels[name] = tuple(float(e) for e in v) if many else float(v)
    if "k0" not in channels:
        raise ScenarioError(f"{where}: missing required key(s) ['k0']")
    data["C"] = [list(r) for r in C]
    return _build(where, SMCParams, data, channels)


class Scenario:
    """A named closed-loop experiment (plant, controller, design, reference, horizon).

    Build it with :func:`load_scenario`, :meth:`from_dict` or :meth:`from_toml`;
    all inputs are validated there.  Treat the attributes as read-only: use
    :meth:`with_overrides` for variants.

    Attributes
    ----------
    name, title, description : str
    plant : plant_models.PlantModel
    plant_params : plant parameter object (``plant.params_type``)
    smc : SMCParams
    tp : dict
        ``grid`` (list of int, one per scheduling parameter), ``hull`` and
        optional ``sv_tol``, ``keep``: arguments of ``tpsmc.design.tp.tp_transform``
        (``hull`` one of :data:`TP_HULLS`; with ``"best"``, ``keep`` bounds the
        numbers of weighting functions tried, :func:`tpsmc.design.hull_choice.best_hull`).
    pdc : dict
        ``alpha`` and optional ``gamma``, ``phi``, ``solver``: arguments of
        ``tpsmc.design.pdc.design_pdc``.
    reference : HarmonicReference or None
        ``xd(t)``; None means regulation to 0.
    stop_time, step : float
        Horizon and communication step (s).
    """

    def __init__(self, data: dict, *, default_name: str = "scenario", source: str | None = None,
                 plant: PlantModel | None = None, plant_from_fmu: Callable | None = None):
        where = f"scenario {shown(data.get('name', default_name))}" if isinstance(data, dict) \
            else "scenario"
        if not isinstance(data, dict):
            raise ScenarioError(f"{where} must be a dict, got {type(data).__name__}")
        from_fmu = "plant_model" not in data and "plant_fmu" in data
        if from_fmu and plant is None and plant_from_fmu is None:
            raise ScenarioError(
                f"{where} has [plant_fmu] and no plant_model: its controller is designed from "
                f"the plant FMU, which {FMU_SCENARIO_LOADER} loads (as the tpsmc commands "
                f"do); tpsmc.scenario opens no FMU")
        _check_keys(where, data, _TOP_KEYS + _SECTIONS,
                    required=("controller", "tp", "pdc") if from_fmu else
                    ("plant_model", "controller", "tp", "pdc"))
        for key in ("name", "title", "description"):
            if key in data and not isinstance(data[key], str):
                raise ScenarioError(f"{where} {key} must be a string, got {shown(data[key])}")
            problem = xml_text_problem(data[key]) if key in data else None
            if problem is not None:  # the FMUs' model descriptions carry title and name
                raise ScenarioError(f"{where} {key} = {shown(data[key])} is not allowed: "
                                    f"{problem}")
        name = data["name"] if "name" in data else safe_name(default_name)
        if not SCENARIO_NAME.fullmatch(name):
            raise ScenarioError(
                f"{where} name = {name!r} is not allowed: the name is used as a file name "
                f"(<out>/<name>.csv, build/fmus/<name>/), so it must be one plain file name "
                f"of letters, digits, '_', '-', '+' and '.', not starting with '.' or '-', "
                f"at most 100 characters")
        self.plant_ref = data.get("plant_model")
        self._plant_from_fmu = plant_from_fmu if from_fmu else None
        if plant is None and from_fmu:
            spec, _ = _check_plant_fmu(f"{where} [plant_fmu]", data["plant_fmu"], source, None,
                                       {})
            plant = plant_from_fmu(spec, f"{where} [plant_fmu]", safe_name(
                data["name"] if isinstance(data.get("name"), str) else default_name))
        elif plant is None:
            plant = _resolve_plant(where, self.plant_ref, source)
        self.name: str = name
        self.title: str = data.get("title", "")
        self.description: str = data.get("description", "")
        self.source = source
        self.plant = plant
        plant_data = data.get("plant", {})
        self.plant_fmu: PlantFmuSpec | None = None
        if "plant_fmu" in data:
            self.plant_fmu, merged = _check_plant_fmu(
                f"{where} [plant_fmu]", data["plant_fmu"], source, plant,
                plant_data if isinstance(plant_data, dict) else {})
            if isinstance(plant_data, dict):  # else refused below, as without [plant_fmu]
                plant_data = merged
        self.plant_params = _build(f"{where} [plant]", plant.params_type, plant_data)
        if self.plant_fmu is not None:
            _check_no_disturbance(where, self.plant_params)
        self.smc: SMCParams = _check_controller(f"{where} [controller]", plant,
                                                data["controller"])
        self.pdc: dict = _check_pdc(f"{where} [pdc]", data["pdc"])
        gamma = self.pdc.get("gamma")
        if isinstance(gamma, list) and len(gamma) != plant.n_inputs:
            raise ScenarioError(f"{where} [pdc] gamma: {len(gamma)} bounds for a plant with "
                                f"{plant.n_inputs} input(s); give one per input, or one number "
                                f"(the norm form ||u_eq|| <= gamma)")
        self.region_plant: PlantModel | None = None
        self.embedding: dict | None = None
        if plant.lpv is None and plant.region is not None:
            self.region_plant = plant
            plant, self.embedding = _derived_plant(where, plant, data["tp"], self.pdc,
                                                   self.smc.C)
            self.plant = plant
        self.tp: dict = _check_tp(f"{where} [tp]", data["tp"], len(plant.lpv_domain))
        _check_surface_gain(f"{where} [controller] C", plant, self.smc.C, self.tp["grid"])
        self.reference = _check_reference(f"{where} [reference]", data.get("reference"),
                                          plant.n_states)
        self.stop_time = _positive(f"{where} stop_time", data.get("stop_time", 10.0))
        self.step = _positive(f"{where} step", data.get("step", 1e-3))
        max_steps = data.get("max_steps", MAX_STEPS)
        if not is_int(max_steps) or max_steps < 1:
            raise ScenarioError(f"{where} max_steps must be an integer >= 1, got {max_steps!r}")
        self.max_steps = int(max_steps)
        try:
            self.n_steps = step_count(
                self.stop_time, self.step, max_steps=self.max_steps,
                how_to_raise="max_steps = N in the scenario file, or the option --max-steps N "
                             "of tpsmc simulate, figures and build")
        except ValueError as exc:
            raise ScenarioError(f"{where}: {exc}") from None
        self._design: Design | None = None
        self._design_key: str | None = None

    # -- construction --------------------------------------------------------
    @classmethod
    def from_dict(cls, data: dict, *, default_name: str = "scenario") -> "Scenario":
        """Scenario from plain data (the form of :meth:`to_dict` or of a TOML file)."""
        return cls(data, default_name=default_name)

    @classmethod
    def from_toml(cls, text: str, *, default_name: str = "scenario",
                  source: str | None = None, settings: dict | None = None,
                  plant_from_fmu: Callable | None = None) -> "Scenario":
        """Scenario from TOML text (``settings``, ``plant_from_fmu``: see
        :func:`load_scenario`)."""
        try:
            data = parse_toml(text)
        except ValueError as exc:
            raise ScenarioError(f"scenario {shown(source or default_name)}: {exc}") from None
        return cls(_with_settings(data, settings), default_name=default_name, source=source,
                   plant_from_fmu=plant_from_fmu)

    def to_dict(self, *, embed_plant: bool = False) -> dict:
        """Plain data (lists, floats, strings); ``from_dict(to_dict())`` equals ``self``.

        ``plant_model`` is the reference the scenario was given (a bundled name, a
        plant file path, ``"package.module:NAME"``); with ``embed_plant`` a plant from
        a plant file is written inline instead (its checked content; for a plant whose
        form is derived, the chosen form as a plant file), so that the data stand alone
        (a study's workers have no plant file, and derive nothing).
        """
        params = {f.name: _plain(getattr(self.plant_params, f.name))
                  for f in dataclasses.fields(self.plant_params)}
        ref = None
        if self.reference is not None:
            ref = _plain(self.reference.to_dict())
        d = {"name": self.name, "title": self.title, "description": self.description,
             "plant_model": self._plant_data(embed_plant), "stop_time": self.stop_time,
             "step": self.step,
             "plant": params, "controller": _plain(self.smc.to_dict()),
             "tp": _plain(dict(self.tp)), "pdc": dict(self.pdc)}
        if self.region_plant is not None and not embed_plant:
            # the form is chosen on load: one number of points per scheduling variable
            d["tp"]["grid"] = self.tp["grid"][0]
            if "keep" in d["tp"]:
                d["tp"]["keep"] = self.tp["keep"][0]
        if self.max_steps != MAX_STEPS:
            d["max_steps"] = self.max_steps
        if ref is not None:
            d["reference"] = ref
        if self.plant_fmu is not None:
            d["plant_fmu"] = self.plant_fmu.to_dict()
        if self.designed_from_fmu:  # the plant is the FMU's
            del d["plant_model"]
        return d

    @property
    def designed_from_fmu(self) -> bool:
        """Whether the plant is designed from the plant FMU (``[plant_fmu]`` without
        ``plant_model``, loaded by :data:`FMU_SCENARIO_LOADER`)."""
        return self.plant_ref is None and self.plant_fmu is not None

    def _plant_data(self, embed: bool):
        ref = self.plant_ref
        if embed and self.region_plant is not None:  # the chosen form, an ordinary plant file
            return self.plant.source.definition
        if embed and isinstance(ref, str) and self.plant.is_generated \
                and ref not in bundled_plants():
            return self.plant.source.definition
        return ref

    def to_toml(self) -> str:
        """TOML text; ``Scenario.from_toml(to_toml())`` equals ``self``."""
        return _to_toml(self.to_dict())

    def __eq__(self, other):
        if not isinstance(other, Scenario):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    __hash__ = None

    def __repr__(self):
        return f"Scenario(name={self.name!r}, title={self.title!r})"

    # -- overrides -----------------------------------------------------------
    def override_names(self) -> list[str]:
        """Every name :meth:`with_overrides` accepts (array elements 1-based)."""
        d = self.to_dict()
        names = ["step", "stop_time"]
        for sec, keys in (("plant", list(d["plant"])), ("controller", list(d["controller"])),
                          ("tp", list(_TP_KEYS)), ("pdc", list(_PDC_KEYS)),
                          ("reference", [k for k in _REF_KEYS if k != "type"]
                           if self.reference is not None else [])):
            for key in keys:
                names.append(f"{sec}.{key}")
                cur = d[sec].get(key) if sec in d else None
                if isinstance(cur, list) and cur and isinstance(cur[0], list):
                    names += [f"{sec}.{key}[{i + 1},{j + 1}]" for i in range(len(cur))
                              for j in range(len(cur[i]))]
                elif isinstance(cur, list):
                    names += [f"{sec}.{key}[{i + 1}]" for i in range(len(cur))]
        names.append("max_steps")
        if self.plant_fmu is not None:
            names += [PLANT_FMU_START + k for k in self.plant_fmu.start]
        return names

    def with_overrides(self, overrides: dict) -> "Scenario":
        """A new scenario with flat-named values replaced.

        Parameters
        ----------
        overrides : dict
            ``{"plant.d1": 0.1, "controller.kbar": 2.0, "pdc.alpha": 0.5,
            "tp.grid": 51, "step": 5e-4, "stop_time": 5, "plant.x0[3]": -0.2}``;
            see :meth:`override_names`.

        Returns
        -------
        Scenario
            Validated; the cached design is carried over when ``plant_model``,
            ``[tp]`` and ``[pdc]`` are unchanged.

        Raises
        ------
        ScenarioError
            Unknown name (the message lists the allowed ones), bad index or value.
        """
        if not isinstance(overrides, dict):
            raise ScenarioError(f"overrides must be a dict of name -> value, got {overrides!r}")
        d = self.to_dict()
        allowed = self.override_names()
        for name, value in overrides.items():
            value = _plain(value)
            if not isinstance(name, str):
                raise ScenarioError(f"override name must be a string, got {name!r}")
            if self.plant_fmu is not None and name.startswith(PLANT_FMU_START):
                key = name[len(PLANT_FMU_START):]  # any FMU name: the FMU checks it
                if key in self.plant_fmu.states:   # a state's start value is x(0)
                    d["plant"]["x0"][self.plant_fmu.states.index(key)] = value
                else:
                    d["plant_fmu"]["start"][key] = value
                continue
            m = _INDEXED.fullmatch(name)
            base, index = (m["base"], [int(i) for i in m["index"].split(",")]) if m else \
                (name, None)
            if base not in allowed:
                raise ScenarioError(
                    f"unknown override {name!r} for scenario {self.name!r}; allowed: "
                    f"{', '.join(allowed)}")
            if "." not in base:
                target, key = d, base
            else:
                sec, key = base.split(".", 1)
                target = d.setdefault(sec, {})
            if index is None:
                target[key] = value
                continue
            cur = target.get(key)
            if not isinstance(cur, list):
                raise ScenarioError(f"override {name!r}: {base} is not an array")
            for depth, i in enumerate(index):
                last = depth == len(index) - 1
                nested = bool(cur) and isinstance(cur[0], list)
                if last == nested:
                    dims = "two indices [i,j]" if nested else "one index [i]"
                    raise ScenarioError(f"override {name!r}: {base} takes {dims}")
                if not 1 <= i <= len(cur):
                    raise ScenarioError(
                        f"override {name!r}: index {i} out of range; {base} has elements "
                        f"1..{len(cur)} (FMI notation, 1-based)")
                if last:
                    cur[i - 1] = value
                else:
                    cur = cur[i - 1]
        if self.designed_from_fmu:  # the start values may change the FMU's plant
            new = Scenario(d, default_name=self.name, source=self.source,
                           plant_from_fmu=self._plant_from_fmu)
        else:
            new = Scenario(d, default_name=self.name, source=self.source,
                           plant=self.region_plant or self.plant)
        if self._design is not None and new.design_key() == self._design_key:
            new._design, new._design_key = self._design, self._design_key
        return new

    # -- design and runs -----------------------------------------------------
    def design_key(self) -> str:
        """Canonical text of the design inputs (the plant's content digest, ``[tp]``,
        ``[pdc]``)."""
        tp = {k: v for k, v in self.tp.items() if k != "max_grid_points"}  # a limit only
        return json.dumps({"plant": self.plant.digest, "tp": tp, "pdc": self.pdc},
                          sort_keys=True)

    def design(self) -> Design:
        """TP model of the plant's LPV form and the PDC gains (cached, deterministic).

        With ``[tp] hull = "best"`` the hull is chosen first: every hull type (and
        every count of weighting functions ``keep`` allows) is judged by its
        largest feasible decay rate under ``[pdc]``'s gamma, phi, damping and
        solver (:func:`tpsmc.design.hull_choice.best_hull`); the winner is designed at ``[pdc]
        alpha``, and :attr:`Design.selection` records the choice and every
        candidate's figure.

        Raises
        ------
        tpsmc.runtime.errors.InfeasibleDesignError
            The PDC LMIs have no verified solution for ``[pdc]``.
        """
        key = self.design_key()
        if self._design is not None and self._design_key == key:
            return self._design
        from .design.hull_choice import best_hull
        from .design.pdc import design_pdc  # cvxpy: imported on use
        from .design.tp import MAX_GRID_POINTS, tp_transform
        tp_kw = {k: v for k, v in self.tp.items() if k not in ("grid", "max_grid_points")}
        tp_kw["max_grid_points"] = self.tp.get("max_grid_points", MAX_GRID_POINTS)
        if "keep" in tp_kw:
            tp_kw["keep"] = tuple(tp_kw["keep"])
        grid = tuple(self.tp["grid"])
        selection = None
        if tp_kw.get("hull") == "best":
            tp_kw.pop("hull")
            constraints = {k: v for k, v in self.pdc.items() if k != "alpha"}
            chosen = best_hull(self.plant.lpv, self.plant.lpv_domain, grid,
                               dep=self.plant.lpv_dep, **tp_kw, **constraints)
            model, selection = chosen.model, chosen.to_dict()
        else:
            model = tp_transform(self.plant.lpv, self.plant.lpv_domain, grid,
                                 dep=self.plant.lpv_dep, **tp_kw)
        pdc = design_pdc(model, **self.pdc)
        self._design, self._design_key = Design(model, pdc, selection, self.embedding), key
        return self._design

    def design_figure(self, design: Design | None = None, *, tol: float = 1e-3):
        """The largest decay rate for which the PDC design of this scenario's TP model
        is feasible under its ``[pdc]`` constraints (gamma, phi, damping, solver).

        Parameters
        ----------
        design : Design, optional
            Default: :meth:`design`.  A design whose hull was chosen (``[tp] hull =
            "best"``) carries its figure; it is returned without a new bisection.
        tol : float
            Bisection tolerance of :func:`tpsmc.design.decay.max_decay_rate`.

        Returns
        -------
        tpsmc.design.decay.DecayRateResult
        """
        from .design.decay import DecayRateResult, max_decay_rate
        design = self.design() if design is None else design
        if design.selection is not None:
            return DecayRateResult.from_dict(design.selection["figure"])
        if design.embedding is not None:  # judged with the same [tp] and [pdc] constraints
            return DecayRateResult.from_dict(design.embedding["figure"])
        kw = {k: v for k, v in self.pdc.items() if k in ("gamma", "phi", "damping", "solver")}
        return max_decay_rate(design.model, tol=tol, **kw)

    def controller(self, design: Design | None = None) -> AdaptiveSMC:
        """The controller of this scenario (its own design unless ``design`` is given)."""
        design = self.design() if design is None else design
        return AdaptiveSMC.from_design(design.model, design.pdc, self.plant.scheduling, self.smc,
                                       names=self.plant.scheduling_names)

    def simulate(self, *, h: float | None = None, stop_time: float | None = None,
                 design: Design | None = None, max_steps: int | None = None) -> SimulationResult:
        """Closed-loop run with :func:`tpsmc.simulate.simulate` (defaults: ``step``,
        ``stop_time``, ``max_steps``); a scenario designed from its plant FMU has no plant
        to simulate here (a ScenarioError: co-simulate it)."""
        if self.designed_from_fmu:
            raise ScenarioError(
                f"scenario {self.name!r} has no plant file to simulate: its plant is the FMU "
                f"{self.plant_fmu.path}; co-simulate it (tpsmc.cosim.closed_loop.closed_loop, "
                f"tpsmc simulate --engine master)")
        res = simulate(self.plant, self.plant_params, self.controller(design),
                       stop_time=self.stop_time if stop_time is None else stop_time,
                       h=self.step if h is None else h, reference=self.reference,
                       max_steps=self.max_steps if max_steps is None else max_steps)
        res.meta["scenario"] = self.name
        return res
