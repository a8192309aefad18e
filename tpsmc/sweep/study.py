"""Definition of a parameter study: the ``STUDY.toml`` format and :class:`Study`.

The format is documented in ``docs/studies.md``.  In short::

    [study]
    name = "gain_sweep"
    engine = "fmu"            # "fmu" (default): the FMU closed loop; "library": tpsmc.simulate
    fmu_kind = "auto"         # FMUs built from the scenario: "auto" (native when a C compiler
                              # is available, else PythonFMU), "native" or "pythonfmu"
    scenario = "fig56"        # scenario name or scenario file
    stop_time = 2.0
    step = 1e-3

    [fmus]                    # optional, engine "fmu": prebuilt FMUs instead of building them
    controller = "build/controller.fmu"
    plant = "build/plant.fmu"

    [fixed]                   # applied to every run
    "plant.w_seed" = 3

    [sampling]
    method = "grid"           # grid | list | random | lhs
    n = 100                   # random, lhs
    seed = 1                  # random, lhs

    [parameters]
    "controller.kbar" = [0.01, 0.05, 0.2]
    "controller.psi" = { start = 1e-3, stop = 5e-2, num = 4, scale = "log" }

    [metrics]
    start_time = 0.5

    [summary]
    objective = "ise_e"
    sense = "min"

Parameters are named ``"instance.variable"`` (``controller.kbar``,
``plant.d1``, ``controller.C[1]``); unquoted dotted TOML keys
(``controller.kbar = [...]``) work as well.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..export.common import FMU_KINDS
from ..files import TOML_INTEGERS, TextFileError, check_table, parse_toml, read_text_file
from ..runtime.checks import is_real
from ..runtime.errors import TPSMCError, clipped, shown
from ..runtime.metrics import METRICS, MetricSettings
from ..result import MAX_STEPS
from . import samplers

__all__ = ["StudyError", "ParameterSpec", "Study", "Limits", "ENGINES", "METHODS", "RUNNERS",
           "param_hash", "safe_name"]

ENGINES = ("fmu", "library")
METHODS = ("grid", "list", "random", "lhs")
#: How engine "fmu" steps the loop: "auto" (the compiled driver for native FMUs, else the
#: master), "compiled" (the driver; refused when the FMUs cannot take it), "master".
RUNNERS = ("auto", "compiled", "master")

_STUDY_KEYS = {"name", "description", "engine", "scenario", "stop_time", "step", "batch_size",
               "fmu_kind", "runner"}
_TOP_KEYS = {"study", "fmus", "fixed", "sampling", "parameters", "metrics", "summary",
             "record"}
_RECORD_KEYS = {"columns", "every"}
_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,99}")
#: Largest study file read (bytes): a 'list' study of a million short runs fits.
MAX_FILE_BYTES = 64 * 2**20


@dataclass(frozen=True)
class Limits:
    """Bounds on the work of a study, checked when it is defined, before anything is
    allocated or run (``--max-runs``, ``--max-steps`` raise them).  ``max_steps`` is the
    bound of one run, by default the library's (:data:`tpsmc.simulate.MAX_STEPS`); the
    runs of a study that passed it are allowed its steps."""

    max_runs: int = 1_000_000
    max_steps: int = MAX_STEPS

    def __post_init__(self):
        for name in ("max_runs", "max_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise StudyError(f"{name} must be an integer >= 1, got {shown(v)}")
            if v > TOML_INTEGERS[1]:  # the runs and steps are counted in 64-bit integers
                raise StudyError(f"{name} must be at most {TOML_INTEGERS[1]}, got {shown(v)}")


def safe_name(name: str) -> str:
    """``name`` as a single safe folder name (the default output folder of a study):
    characters other than letters, digits, ``_ . -`` become ``_``; no leading dot or dash,
    no ``..``, at most 100 characters."""
    out = re.sub(r"[^A-Za-z0-9_.-]", "_", name).replace("..", "_").lstrip(".-")[:100]
    return out or "study"


_SAMPLING_KEYS = {"method", "n", "seed"}
_SUMMARY_KEYS = {"objective", "sense"}
_SPEC_KEYS = {"values", "start", "stop", "num", "scale", "low", "high", "integer"}
_FMU_ROLES = ("controller", "plant")


class StudyError(TPSMCError, ValueError):
    """A study file or study definition is invalid (the message says where and why)."""


def param_hash(params: dict) -> str:
    """Short content hash (16 hex digits) of a run's parameter values."""
    text = json.dumps(params, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _number(where: str, v, *, positive=False, nonneg=False) -> float:
    if not is_real(v) or not math.isfinite(v):
        raise StudyError(f"{where} must be a finite number, got {shown(v)}")
    if positive and v <= 0:
        raise StudyError(f"{where} must be > 0, got {shown(v)}")
    if nonneg and v < 0:
        raise StudyError(f"{where} must be >= 0, got {shown(v)}")
    return v


def _check_keys(where: str, d: dict, allowed: set):
    check_table(f"[{clipped(where)}]", d, sorted(allowed), error=StudyError)


def _integer(where: str, v, lo: int, hi: int, what: str = "") -> int:
    """``v`` if it is an integer ``lo <= v <= hi``; else a StudyError naming ``where``."""
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise StudyError(f"{clipped(where)} must be an integer >= {lo} and <= {hi}"
                         f"{what}, got {shown(v)}")
    return v




def _check_name(where: str, name: str) -> str:
    inst, dot, var = name.partition(".")
    if not dot or not inst or not var:
        raise StudyError(f"{where} name {shown(name)} must have the form 'instance.variable', "
                         f"e.g. 'controller.kbar' or 'plant.d1'")
    return name


_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _toml_key(parts) -> str:
    """The TOML spelling of the key path ``parts``: bare keys joined by dots, other keys
    quoted (``"controller.kbar"`` is one key, ``controller.kbar`` two)."""
    return ".".join(p if _BARE_KEY.match(p) else json.dumps(p) for p in parts)


def _flatten(where: str, d: dict, *, specs: bool) -> dict:
    """Flatten nested TOML tables ``{controller: {kbar: v}}`` to ``{"controller.kbar": v}``
    (in the file's order, iteratively).  A name spelled twice (the quoted key
    ``"controller.kbar"`` and the dotted key ``controller.kbar`` or the table
    ``[where.controller]``) is refused naming both spellings: one would silently win."""
    out, spelled = {}, {}
    stack = [((), iter(d.items()))]
    while stack:
        path, items = stack[-1]
        item = next(items, None)
        if item is None:
            stack.pop()
            continue
        key, value = item
        parts = path + (key,)
        if isinstance(value, dict) and not (specs and set(value) & _SPEC_KEYS):
            stack.append((parts, iter(value.items())))
            continue
        name = ".".join(parts)
        if name in out:
            raise StudyError(
                f"[{where}] gives {shown(name)} twice: as {clipped(_toml_key(spelled[name]))} "
                f"and as {clipped(_toml_key(parts))} (a quoted key with dots is one name, "
                f"dotted keys and [{where}.instance] tables spell the same name); keep one")
        out[name] = value
        spelled[name] = parts
    return out


@dataclass(frozen=True)
class ParameterSpec:
    """How one parameter varies.

    Exactly one form:

    * ``values``: an explicit list (a grid axis, a ``list`` column, or the
      choices of a random/LHS draw);
    * ``start``, ``stop``, ``num`` (grid only): ``num`` points from ``start``
      to ``stop`` inclusive, ``scale`` "linear" or "log" (geometric);
    * ``low``, ``high`` (random/LHS only): a uniform range, ``scale``
      "linear" or "log", or ``integer = true`` for the integers
      ``low..high`` inclusive.
    """

    name: str
    values: tuple | None = None
    start: float | None = None
    stop: float | None = None
    num: int | None = None
    low: float | None = None
    high: float | None = None
    scale: str = "linear"
    integer: bool = False

    @classmethod
    def parse(cls, name: str, raw, method: str) -> "ParameterSpec":
        where = f"parameter {shown(name)}"
        if isinstance(raw, list):
            raw = {"values": raw}
        elif is_real(raw):
            raise StudyError(f"{where} has the single value {shown(raw)}: put constant values in "
                             f"[fixed], or give a list of values")
        if not isinstance(raw, dict):
            raise StudyError(f"{where} must be a list of values or a table, got {shown(raw)}")
        _check_keys(f"parameters.{name}", raw, _SPEC_KEYS)
        scale = raw.get("scale", "linear")
        if scale not in ("linear", "log"):
            raise StudyError(f"{where}: scale = {shown(scale)} is not allowed; allowed: "
                             f"'linear', 'log'")
        integer = raw.get("integer", False)
        if not isinstance(integer, bool):
            raise StudyError(f"{where}: integer must be true or false, got {shown(integer)}")
        keys = set(raw) - {"scale", "integer"}
        if keys == {"values"}:
            values = raw["values"]
            if not isinstance(values, list) or not values:
                raise StudyError(f"{where}: values must be a non-empty list, got {shown(values)}")
            for v in values:
                if not is_real(v) or not math.isfinite(v):
                    raise StudyError(f"{where}: values must be finite numbers, got {shown(v)}")
            if "scale" in raw or "integer" in raw:
                raise StudyError(f"{where}: scale and integer apply to ranges, not to values")
            return cls(name, values=tuple(values))
        if keys == {"start", "stop", "num"}:
            if method != "grid":
                raise StudyError(f"{where}: start/stop/num defines a grid axis, but the sampling "
                                 f"method is {shown(method)}; use low/high for random or lhs")
            start = _number(f"{where}: start", raw["start"])
            stop = _number(f"{where}: stop", raw["stop"])
            num = raw["num"]
            if isinstance(num, bool) or not isinstance(num, int) or num < 1:
                raise StudyError(f"{where}: num must be an integer >= 1, got {shown(num)}")
            if scale == "log" and (start <= 0 or stop <= 0):
                raise StudyError(f"{where}: scale 'log' needs start > 0 and stop > 0, got "
                                 f"start = {shown(start)}, stop = {shown(stop)}")
            if integer:
                raise StudyError(f"{where}: integer applies to low/high ranges")
            return cls(name, start=float(start), stop=float(stop), num=num, scale=scale)
        if keys == {"low", "high"}:
            if method not in ("random", "lhs"):
                raise StudyError(f"{where}: low/high defines a random range, but the sampling "
                                 f"method is {shown(method)}; use values or start/stop/num for "
                                 f"a grid")
            low = _number(f"{where}: low", raw["low"])
            high = _number(f"{where}: high", raw["high"])
            if integer:
                if int(low) != low or int(high) != high or high < low:
                    raise StudyError(f"{where}: an integer range needs integers low <= high, "
                                     f"got low = {shown(low)}, high = {shown(high)}")
                if scale != "linear":
                    raise StudyError(f"{where}: an integer range must have scale 'linear'")
                return cls(name, low=int(low), high=int(high), integer=True)
            if not high > low:
                raise StudyError(f"{where}: needs low < high, got low = {low!r}, high = {high!r}")
            if scale == "log" and low <= 0:
                raise StudyError(f"{where}: scale 'log' needs low > 0, got low = {shown(low)}")
            return cls(name, low=float(low), high=float(high), scale=scale)
        raise StudyError(f"{where}: give exactly one of 'values', 'start/stop/num' (grid) or "
                         f"'low/high' (random, lhs); got the keys {shown(sorted(raw))}")

    def axis(self) -> list:
        """Values of a grid axis or a list column."""
        if self.values is not None:
            return list(self.values)
        if self.num is not None:
            if self.scale == "log":
                return [float(v) for v in np.geomspace(self.start, self.stop, self.num)]
            return [float(v) for v in np.linspace(self.start, self.stop, self.num)]
        raise StudyError(f"parameter {shown(self.name)} is a random range, not a grid axis")

    def from_unit(self, u) -> list:
        """Values for unit coordinates ``u`` (random and LHS sampling)."""
        return self.from_unit_array(u).tolist()

    def from_unit_array(self, u) -> np.ndarray:
        """:meth:`from_unit` as an array (:func:`tpsmc.sweep.samplers.scale_unit_array`)."""
        if self.values is not None:
            return samplers.scale_unit_array(u, values=self.values)
        return samplers.scale_unit_array(u, low=self.low, high=self.high, scale=self.scale,
                                         integer=self.integer)

    def to_dict(self) -> dict:
        d = {}
        for key in ("values", "start", "stop", "num", "low", "high"):
            v = getattr(self, key)
            if v is not None:
                d[key] = list(v) if key == "values" else v
        if self.values is None:
            d["scale"] = self.scale
            if self.integer:
                d["integer"] = True
        return d


@dataclass(frozen=True)
class Study:
    """A parameter study (see the module docstring and ``docs/studies.md``).

    Build it with :meth:`from_toml` or :meth:`from_dict`; :meth:`samples`
    gives the runs, :meth:`digest` a hash of the definition used by resume.

    Attributes
    ----------
    name, description : str
    engine : {"fmu", "library"}
    fmu_kind : {"auto", "native", "pythonfmu"}
        Which FMUs engine "fmu" builds from the scenario (unused with ``[fmus]``).
    scenario : str or None
        Scenario name or (resolved) path to a scenario file.
    fmus : dict
        ``{"controller": path, "plant": path}`` (resolved), or empty.
    stop_time, step : float
        Horizon and communication step (s) of every run.
    fixed : dict
        ``{"instance.variable": value}`` applied to every run.
    method : {"grid", "list", "random", "lhs"}
    n, seed : int or None
        Number of samples and seed of random/LHS sampling.
    parameters : tuple of ParameterSpec
    metrics : MetricSettings
    objective, sense : str
        Metric and direction ("min"/"max") ranking the best and worst runs.
    batch_size : int
        Runs per Dask task; 0 chooses automatically.
    source : Path or None
        The study file.
    runner : {"auto", "compiled", "master"}
        How engine "fmu" steps the loop (:data:`RUNNERS`); not part of the digest (both
        give the same rows).
    record, record_every : tuple of str, int
        ``[record]``: the trajectory columns written per run (``OUT/records/``) and every
        how many communication points; empty / 0: none.
    """

    name: str
    engine: str
    stop_time: float
    step: float
    method: str
    parameters: tuple
    scenario: str | None = None
    fmus: dict = field(default_factory=dict)
    fixed: dict = field(default_factory=dict)
    n: int | None = None
    seed: int | None = None
    metrics: MetricSettings = field(default_factory=MetricSettings)
    objective: str = "ise_e"
    sense: str = "min"
    batch_size: int = 0
    fmu_kind: str = "auto"
    description: str = ""
    source: Path | None = None
    runner: str = "auto"
    record: tuple = ()
    record_every: int = 0

    # -- construction --------------------------------------------------------
    @classmethod
    def from_toml(cls, path, *, limits: Limits | None = None) -> "Study":
        """Read a study file; relative paths in it are relative to its folder.

        The file must be a regular file of at most :data:`MAX_FILE_BYTES` bytes of UTF-8
        TOML; its integers must be TOML's (64-bit)."""
        path = Path(path)
        where = shown(str(path), 120)
        try:
            data = parse_toml(read_text_file(path, MAX_FILE_BYTES,
                                             "tpsmc.sweep.study.MAX_FILE_BYTES"))
        except TextFileError as exc:
            raise StudyError(f"study file {where}: {exc}") from None
        except ValueError as exc:
            raise StudyError(f"study file {where}: {exc}") from None
        return cls.from_dict(data, base_dir=path.resolve().parent, source=path.resolve(),
                             default_name=safe_name(path.stem), limits=limits)

    @classmethod
    def from_dict(cls, data: dict, *, base_dir=None, source=None,
                  default_name: str = "study", limits: Limits | None = None) -> "Study":
        """Build from the parsed TOML structure (the same tables and keys).

        ``limits`` (default :class:`Limits`) bound the runs of the study and the steps of
        a run; both are checked here, before anything is allocated."""
        limits = Limits() if limits is None else limits
        try:
            return cls._from_dict(data, base_dir, source, default_name, limits)
        except RecursionError:
            raise StudyError("the study definition nests arrays or tables too deeply") from None

    @classmethod
    def _from_dict(cls, data, base_dir, source, default_name, limits) -> "Study":
        base = Path.cwd() if base_dir is None else Path(base_dir)
        _check_keys("top level", data, _TOP_KEYS)
        st = data.get("study", {})
        _check_keys("study", st, _STUDY_KEYS)
        name = st.get("name", default_name)
        if not isinstance(name, str) or not name:
            raise StudyError(f"study.name must be a non-empty string, got {shown(name)}")
        if not _NAME.fullmatch(name) or ".." in name:
            raise StudyError(f"study.name = {shown(name)} is not allowed: it names the default "
                             f"output folder ./sweeps/NAME, so it may hold only letters, "
                             f"digits, '_', '.' and '-' (not starting with '.' or '-', no "
                             f"'..', at most 100 characters); or give the output folder with "
                             f"--out")
        description = st.get("description", "")
        engine = st.get("engine", "fmu")
        if engine not in ENGINES:
            raise StudyError(f"study.engine = {shown(engine)} is not allowed; allowed: "
                             f"{list(ENGINES)}")
        if "stop_time" not in st:
            raise StudyError("study.stop_time is required (the horizon of every run, in s)")
        stop_time = float(_number("study.stop_time", st["stop_time"], positive=True))
        step = float(_number("study.step", st.get("step", 1e-3), positive=True))
        ratio = stop_time / step  # inf when it overflows: refused, never rounded
        if not (ratio <= limits.max_steps + 0.5):
            raise StudyError(
                f"study.stop_time / study.step = {stop_time!r} s / {step!r} s = {ratio:.6g} "
                f"steps per run is more than the limit of {limits.max_steps} steps per run "
                f"(raise it with --max-steps N, or run_study(..., limits=Limits(max_steps=N)))")
        n_steps = round(ratio)
        if n_steps < 1 or abs(n_steps * step - stop_time) > 1e-9 * max(1.0, stop_time):
            raise StudyError(f"study.stop_time = {shown(stop_time)} s is not a whole number of "
                             f"steps study.step = {shown(step)} s")
        batch_size = _integer("study.batch_size", st.get("batch_size", 0), 0, limits.max_runs,
                              " (0: automatic; at most the limit of runs per study)")
        scenario = st.get("scenario")
        if scenario is not None:
            if not isinstance(scenario, str) or not scenario:
                raise StudyError(f"study.scenario must be a scenario name or file, "
                                 f"got {shown(scenario)}")
            if scenario.endswith(".toml") or "/" in scenario:
                scenario = str((base / scenario).resolve())
        fmus_raw = data.get("fmus", {})
        _check_keys("fmus", fmus_raw, set(_FMU_ROLES))
        fmus = {}
        if fmus_raw:
            missing = [r for r in _FMU_ROLES if r not in fmus_raw]
            if missing:
                raise StudyError(f"[fmus] needs both 'controller' and 'plant'; missing {missing}")
            if engine != "fmu":
                raise StudyError("[fmus] is only used with study.engine = 'fmu'")
            for role in _FMU_ROLES:
                p = fmus_raw[role]
                if not isinstance(p, str):
                    raise StudyError(f"fmus.{role} must be a path, got {shown(p)}")
                fmus[role] = str((base / p).resolve())
        runner = st.get("runner", "auto")
        if runner not in RUNNERS:
            raise StudyError(f"study.runner = {shown(runner)} is not allowed; allowed: "
                             f"{list(RUNNERS)}")
        if runner != "auto" and engine != "fmu":
            raise StudyError("study.runner applies to study.engine = 'fmu'")
        fmu_kind = st.get("fmu_kind", "auto")
        if fmu_kind not in FMU_KINDS:
            raise StudyError(f"study.fmu_kind = {shown(fmu_kind)} is not allowed; "
                             f"allowed: {list(FMU_KINDS)}")
        if engine == "library" and scenario is None:
            raise StudyError("study.engine = 'library' needs study.scenario")
        if engine == "fmu" and scenario is None and not fmus:
            raise StudyError("study.engine = 'fmu' needs [fmus] (controller and plant) or "
                             "study.scenario to build them from")

        fixed_raw = data.get("fixed", {})
        _check_keys("fixed", fixed_raw, set(fixed_raw) if isinstance(fixed_raw, dict) else set())
        fixed = _flatten("fixed", fixed_raw, specs=False)
        for k, v in fixed.items():
            _check_name("fixed", k)
            if not is_real(v) or not math.isfinite(v):
                raise StudyError(f"fixed value {shown(k)} = {shown(v)} must be a finite number")

        sm = data.get("sampling", {})
        _check_keys("sampling", sm, _SAMPLING_KEYS)
        method = sm.get("method", "grid")
        if method not in METHODS:
            raise StudyError(f"sampling.method = {shown(method)} is not allowed; "
                             f"allowed: {list(METHODS)}")
        n = sm.get("n")
        seed = sm.get("seed")
        if method in ("random", "lhs"):
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise StudyError(f"sampling.n must be an integer >= 1 for method {shown(method)}, "
                                 f"got {shown(n)}")
            _integer("sampling.seed", seed, 0, TOML_INTEGERS[1],
                     f" for method {shown(method)} (studies are reproducible)")
        elif n is not None or seed is not None:
            raise StudyError(f"sampling.n and sampling.seed apply to 'random' and 'lhs', "
                             f"not to {shown(method)}")

        raw_params = data.get("parameters", {})
        if not isinstance(raw_params, dict) or not raw_params:
            raise StudyError("[parameters] must name at least one parameter to vary")
        raw_params = _flatten("parameters", raw_params, specs=True)
        specs = []
        for pname, raw in raw_params.items():
            _check_name("parameter", pname)
            if pname in fixed:
                raise StudyError(f"parameter {shown(pname)} is both varied and in [fixed]")
            specs.append(ParameterSpec.parse(pname, raw, method))

        mt = data.get("metrics", {})
        _check_keys("metrics", mt, set(MetricSettings.__dataclass_fields__))
        try:
            metrics = MetricSettings(**mt)
        except ValueError as exc:
            raise StudyError(str(exc)) from None
        if metrics.start_time >= stop_time:
            raise StudyError(f"metrics.start_time = {shown(metrics.start_time)} s must be before "
                             f"study.stop_time = {shown(stop_time)} s")
        su = data.get("summary", {})
        _check_keys("summary", su, _SUMMARY_KEYS)
        objective = su.get("objective", "ise_e")
        allowed = [m for m in METRICS if m != "diverged"] + ["elapsed"]
        if objective not in allowed:
            raise StudyError(f"summary.objective = {shown(objective)} is not a metric; "
                             f"allowed: {allowed}")
        sense = su.get("sense", "max" if objective == "sliding_fraction" else "min")
        if sense not in ("min", "max"):
            raise StudyError(f"summary.sense = {shown(sense)} is not allowed; allowed: "
                             f"'min', 'max'")
        rec = data.get("record", {})
        _check_keys("record", rec, _RECORD_KEYS)
        columns = rec.get("columns", [])
        if not isinstance(columns, list) or not all(isinstance(c, str) and c for c in columns):
            raise StudyError(f"record.columns must be a list of column names, got {shown(columns)}")
        if len(set(columns)) != len(columns):
            raise StudyError(f"record.columns names a column twice: {shown(columns)}")
        every = _integer("record.every", rec.get("every", 1), 1, n_steps,
                         " (record every that many communication points; at most the "
                         "steps of a run)")
        if rec and not columns:
            raise StudyError("[record] needs columns = [...] (e.g. ['x1', 'u', 'sigma'])")
        study = cls(name=name, engine=engine, stop_time=stop_time, step=step, method=method,
                    parameters=tuple(specs), scenario=scenario, fmus=fmus, fixed=fixed,
                    n=n, seed=seed, metrics=metrics, objective=objective, sense=sense,
                    batch_size=batch_size, fmu_kind=fmu_kind, description=str(description),
                    source=None if source is None else Path(source), runner=runner,
                    record=tuple(columns), record_every=every if columns else 0)
        runs = study._count()
        if runs > limits.max_runs:
            raise StudyError(f"the study has {runs} runs, more than the limit of "
                             f"{limits.max_runs} runs per study (raise it with --max-runs N, "
                             f"or run_study(..., limits=Limits(max_runs=N)))")
        return study

    # -- the runs ------------------------------------------------------------
    @property
    def parameter_names(self) -> list[str]:
        return [p.name for p in self.parameters]

    def _count(self) -> int:
        """The number of runs, from the specifications alone (exact integers, nothing
        allocated)."""
        if self.method in ("random", "lhs"):
            return int(self.n)
        lengths = [len(p.values) if p.values is not None else int(p.num)
                   for p in self.parameters]
        if self.method == "list":
            if len(set(lengths)) != 1:
                raise StudyError(f"[parameters] of a 'list' study: the value lists of a 'list' "
                                 f"study must have equal lengths, got lengths {lengths}")
            return lengths[0]
        return math.prod(lengths)

    @functools.cached_property
    def _axes(self) -> list:
        return [p.axis() for p in self.parameters]

    @functools.cached_property
    def _lhs_unit(self):
        return samplers.latin_hypercube_unit(self.n, len(self.parameters), self.seed)

    def sample(self, index: int) -> dict:
        """The varied values of run ``index`` (computed from the index alone)."""
        return self.samples_range(index, index + 1)[0]

    def samples_range(self, start: int, stop: int) -> list[dict]:
        """The varied values of the runs ``start..stop-1``, computed for those runs only
        (grid: mixed-radix decoding of the index; random: the generator advanced to the
        first draw of ``start``; LHS: rows of the seeded hypercube, computed once); the
        same values as :meth:`samples`."""
        n = len(self)
        start, stop = max(0, int(start)), min(n, int(stop))
        if start >= stop:
            return []
        names = self.parameter_names
        if self.method == "grid":
            axes = self._axes
            out = []
            for i in range(start, stop):
                point, rest = [], i
                for a in reversed(axes):
                    rest, r = divmod(rest, len(a))
                    point.append(a[r])
                out.append(dict(zip(names, reversed(point))))
            return out
        if self.method == "list":
            axes = self._axes
            return [dict(zip(names, (a[i] for a in axes))) for i in range(start, stop)]
        if self.method == "random":
            unit = samplers.uniform_unit_rows(start, stop, len(names), self.seed)
        else:
            unit = self._lhs_unit[start:stop]
        columns = [p.from_unit(unit[:, j]) for j, p in enumerate(self.parameters)]
        return [dict(zip(names, pt)) for pt in zip(*columns)]

    @functools.cached_property
    def _typed_axes(self) -> list:
        return [samplers.typed_values(a) for a in self._axes]

    def sample_columns(self, index) -> list[np.ndarray]:
        """The varied values of the runs ``index`` (ascending run indices) as one column per
        parameter (:func:`tpsmc.sweep.samplers.typed_values`: int64, float64 or object):
        the values of :meth:`samples_range`, computed for those runs only."""
        idx = np.asarray(index, dtype=np.int64).reshape(-1)
        if self.method == "grid":
            rest, cols = idx.copy(), []
            for a in reversed(self._typed_axes):
                cols.append(a[rest % len(a)])
                rest //= len(a)
            return cols[::-1]
        if self.method == "list":
            return [a[idx] for a in self._typed_axes]
        d = len(self.parameters)
        if self.method == "random":
            cuts = np.flatnonzero(np.diff(idx) != 1) + 1  # consecutive runs: one draw each
            parts = [samplers.uniform_unit_rows(int(c[0]), int(c[-1]) + 1, d, self.seed)
                     for c in np.split(idx, cuts) if len(c)]
            unit = np.concatenate(parts) if parts else np.empty((0, d))
        else:
            unit = self._lhs_unit[idx]
        return [p.from_unit_array(unit[:, j]) for j, p in enumerate(self.parameters)]

    def iter_samples(self, start: int = 0, chunk: int = 4096):
        """``(index, sample)`` of every run from ``start`` on, computed chunk by chunk."""
        n = len(self)
        for a in range(start, n, chunk):
            for j, s in enumerate(self.samples_range(a, a + chunk)):
                yield a + j, s

    def samples(self) -> list[dict]:
        """The varied parameter values of every run, in run-index order (a list: for large
        studies use :meth:`iter_samples` or :meth:`sample`)."""
        return self.samples_range(0, len(self))

    def run_parameters(self, sample: dict) -> dict:
        """All values set in a run: the fixed ones and the sample."""
        return {**self.fixed, **sample}

    def __len__(self) -> int:
        return self._count()

    # -- identity ------------------------------------------------------------
    def to_dict(self) -> dict:
        """Canonical, JSON-able form of the definition (what :meth:`digest` hashes)."""
        return {
            "name": self.name, "engine": self.engine, "scenario": self.scenario,
            "fmus": dict(self.fmus), "fmu_kind": self.fmu_kind, "stop_time": self.stop_time, "step": self.step,
            "fixed": dict(sorted(self.fixed.items())), "method": self.method, "n": self.n,
            "seed": self.seed,
            "parameters": {p.name: p.to_dict() for p in self.parameters},
            "metrics": self.metrics.to_dict(), "objective": self.objective, "sense": self.sense,
            "record": list(self.record), "record_every": self.record_every,
        }

    def digest(self) -> str:
        """Hash of :meth:`to_dict` (comments, formatting, batch size, runner and description
        do not count)."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    def is_2d_grid(self) -> bool:
        return self.method == "grid" and len(self.parameters) == 2
