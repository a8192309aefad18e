"""What the controller and plant FMUs do, independent of any FMI binding.

:class:`ControllerUnit` and :class:`PlantUnit` hold the values of the
variables of :mod:`tpsmc.runtime.variables` (indexed by value reference) and
implement the co-simulation semantics of docs/method.md, section 6 on top of the library
(:class:`tpsmc.runtime.control.AdaptiveSMC`, :func:`tpsmc.runtime.integrate.step_plant`).  The
PythonFMU class (``fmu_src/fmu_glue.py``) only forwards FMI calls to them and
reports their messages (an error fails the call); the native build implements
the same behaviour in C (its glue refuses the same things, with fmi2Error where
PythonFMU can only give fmi2Fatal).
Nothing here imports an FMI package.

Semantics
---------
* Time.  ``setup_experiment`` sets the start time ``t0`` and, optionally, a
  stop time.  A ``do_step(t, h)`` must continue the previous step:
  ``|t - t_expected| <= 1e-9 max(1, |t_expected|)``, and must not end past the
  stop time (by more than the same tolerance), else it is refused; the step is
  computed at the master's ``t``.  After it, the unit's time is ``t0 + n h``
  while every step had the same ``h`` (no drift, the same numbers as
  :func:`tpsmc.simulate.simulate`), else ``t + h``.
* Controller.  At a sample instant (every communication point with
  ``sample_period = 0``) the outputs are a function of the current inputs (direct
  feedthrough), computed when first read after a change and cached:
  ``AdaptiveSMC.output(state, x, xd_used(t))`` with
  ``xd_used(t) = xd + HarmonicReference(ref_*)(t)`` at the unit's time; between
  sample instants they are the held ones.  ``do_step(t, h)`` advances the
  :class:`~tpsmc.runtime.control.ControllerState` with ``AdaptiveSMC.step`` using the
  inputs set for the communication point ``t``; when that step makes the controller
  sample at every communication point (``h > sample_period``), a warning says so once.
* Plant.  ``do_step(t, h)`` calls :func:`tpsmc.runtime.integrate.step_plant` with the
  plant's ``rhs`` and the held input ``u``; the outputs ``x`` are the state at
  the communication point (no direct feedthrough).  ``w`` is the disturbance
  sampled at ``t + dt/2``, the midpoint of the first internal substep after
  ``t`` (``dt = h / ceil(h / internal_step)``, with ``h`` the last step size,
  or the default experiment's step size before the first step): the value that
  :func:`tpsmc.simulate.simulate` records in its ``w`` column.
* Errors never raise.  An invalid parameter value is stored (``get`` returns
  what was set) and reported as an ``error`` message when the configuration
  is next used; while it stays invalid, ``do_step`` returns False and the
  outputs that depend on it read NaN.  A step that cannot be computed (bad
  step size or communication point, non-finite input, scheduling parameter
  outside the TP domain, diverging plant) returns False with a message and
  leaves the unit unchanged.  A fixed parameter set after initialization is
  refused (error message; the value is kept).
* State.  :meth:`get_state` returns the complete internal state as plain JSON
  data (variable values, time, step count, the controller memory or the plant
  state); :meth:`set_state` restores it exactly and refuses anything else (a
  state of the other unit, a damaged one) with a message.  :func:`state_to_bytes`
  and :func:`state_from_bytes` serialize it; the latter says what is wrong with
  bytes that are not a state of the unit.  The outputs are recomputed
  from the restored state and inputs (they are a pure function of them); the
  disturbance is counter-based (a pure function of seed and time), so it has
  no state of its own.
"""

from __future__ import annotations

import json
import math
from typing import NamedTuple

import numpy as np

from .control import (CB_RTOL, CHANNEL_FIELDS, TIME_RTOL, AdaptiveSMC, ControllerState,
                      ControlOutput, Evaluation, SMCParams, lu_factor)
from .errors import TPSMCError, is_divergence
from .integrate import n_substeps, step_plant
from .metrics import MetricAccumulator, MetricSettings
from .reference import HarmonicReference
from .tp_model import TPModel
from .variables import controller_variables, plant_variables

__all__ = ["Message", "ControllerUnit", "PlantUnit", "surface_gain_range",
           "surface_grid_problem", "TIME_RTOL",
           "STATE_VERSION", "state_format", "state_to_bytes", "state_from_bytes"]

#: TIME_RTOL (tpsmc.runtime.control): the relative tolerance of the "communication point
#: continues the last step" check, of the stop-time check and of the sample instants (the
#: native FMUs use the same value).
#: Version of the :meth:`get_state` format.
STATE_VERSION = 1

_ERRORS = (TPSMCError, ValueError, ArithmeticError, TypeError)
_PHASES = ("instantiated", "initialization", "step")


def state_format(kind: str) -> str:
    """The ``format`` tag of the states of a unit of ``kind`` ("controller", "plant")."""
    return f"tpsmc-{kind}-state"


def state_to_bytes(state: dict) -> bytes:
    """The serialized form of a :meth:`_Unit.get_state` state: UTF-8 JSON."""
    return json.dumps(state).encode("utf-8")


def state_from_bytes(kind: str, data) -> dict:
    """The state serialized by :func:`state_to_bytes` for a unit of ``kind``.

    Raises
    ------
    ValueError
        The bytes are not a state of such a unit; the message says why (not
        UTF-8 text, not JSON, not an object, a state of another unit or of
        another format version).  The content is checked by ``set_state``.
    """
    head = f"the {len(data)} bytes are not a state of the {kind} FMU"
    try:
        text = bytes(data).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{head}: not UTF-8 text (byte 0x{data[exc.start]:02x} at position "
                         f"{exc.start})") from None
    try:
        state = json.loads(text)
    except ValueError as exc:
        raise ValueError(f"{head}: not JSON ({exc})") from None
    err = _state_mismatch(kind, state)
    if err is not None:
        raise ValueError(f"{head}: {err}")
    return state


def _state_mismatch(kind: str, state) -> str | None:
    """Why ``state`` is not a state of a unit of ``kind`` (format and version), or None."""
    want = state_format(kind)
    if not isinstance(state, dict):
        return f"a {type(state).__name__}, not a {want} object"
    fmt = state.get("format")
    if fmt != want:
        other = {state_format(k): k for k in ("controller", "plant")}.get(fmt)
        if other is not None:
            return f"it is a state of the {other} FMU ({fmt}), not a {want}"
        return f"format {fmt!r}, not {want!r}"
    if state.get("version") != STATE_VERSION:
        return f"state version {state.get('version')!r}, expected {STATE_VERSION}"
    return None


class Message(NamedTuple):
    """A message for the FMI logger: ``status`` is "error", "warning" or "info"."""

    status: str
    text: str


def surface_gain_range(model: TPModel, C) -> tuple[float, float]:
    """``(min, max)`` of ``C B(p)`` over the whole domain of a single-input TP model.

    ``C B(p) = sum_i w_i(p) C B_i`` with weights interpolated linearly between
    the grid points of each parameter, so it is multilinear on every grid cell
    and its extremes lie on grid points: evaluating it on the grid is exact.
    """
    A, B = model.vertex_matrices()
    C = np.asarray(C, dtype=float).reshape(-1)
    if B.shape[2] != 1 or C.size != B.shape[1]:
        raise ValueError(f"C must have n = {B.shape[1]} entries for a single-input model")
    T = (B[:, :, 0] @ C).reshape([u.shape[1] for u in model.U])
    for U in model.U:
        T = np.tensordot(T, U, axes=([0], [1]))
    return float(T.min()), float(T.max())


def _grid_weights(model: TPModel) -> tuple[np.ndarray, list]:
    """The vertex weights at every grid point of the TP model, ``(G, r)``, the grid points
    in C order (the last parameter fastest), each weight the product of the weighting
    functions from the last parameter to the first (model_controller.c ``grid_weight``),
    and the grid points' values ``lo + g ((hi - lo) / (grid - 1))``."""
    tables = model.weight_tables()
    sizes = [t.U.shape[1] for t in tables]
    grids = [t.gm1 + 1 for t in tables]
    G = np.stack(np.meshgrid(*[np.arange(g) for g in grids], indexing="ij"), -1).reshape(-1, len(grids))
    V = np.stack(np.meshgrid(*[np.arange(s_) for s_ in sizes], indexing="ij"), -1).reshape(-1, len(sizes))
    W = np.ones((len(G), len(V)))
    for k in reversed(range(len(tables))):
        W = W * np.asarray(tables[k].U, dtype=float)[G[:, k]][:, V[:, k]]
    points = [[t.lo + int(g[k]) * ((t.hi - t.lo) / t.gm1) for k, t in enumerate(tables)]
              for g in G]
    return W, points


def _grid_blend(W: np.ndarray, V: np.ndarray) -> np.ndarray:
    """``sum_i W[:, i] V_i`` vertex by vertex (sequential sums, model_controller.c)."""
    terms = W[:, :, None] * V.reshape(V.shape[0], -1)[None, :, :]
    return np.add.accumulate(terms, axis=1)[:, -1, :]


def surface_grid_problem(model: TPModel, C) -> str | None:
    """Why the m x n surface ``C`` of a TP model with m > 1 inputs is not allowed (None: it
    is): ``C B(p)`` singular at a grid point of the TP domain (a pivot of its LU
    factorization not above ``CB_RTOL sum|C| sum|B(p)|``, the run-time law's test,
    :func:`tpsmc.runtime.control.lu_factor`), or ``det C B(p)`` of both signs on the grid
    (``C B(p)`` is then singular between grid points, which are the points the weighting
    functions are sampled at).  A necessary condition: ``C B(p)`` is not multilinear in
    ``p`` for m > 1, so the grid proves nothing between its points; the design's vertex
    test (:func:`tpsmc.design.surface.surface_report`) covers the whole hull where it holds.
    The native controller checks the same, in the same operation order."""
    A, B = model.vertex_matrices()
    r, n, m = B.shape
    C = np.asarray(C, dtype=float).reshape(m, n)
    # C B_i of every vertex, each entry summed term by term (model_controller.c)
    CB_v = np.array([[[float(np.add.accumulate(C[i] * B[v][:, j])[-1]) for j in range(m)]
                      for i in range(m)] for v in range(r)])
    W, points = _grid_weights(model)
    CB = _grid_blend(W, CB_v)
    Bg = _grid_blend(W, B)
    sumC = float(np.add.accumulate(np.abs(C).reshape(-1))[-1])
    sumB = np.add.accumulate(np.abs(Bg), axis=1)[:, -1]
    first_sign, first_at = 0, None
    for g, p in enumerate(points):
        lu, col, pivot = lu_factor(CB[g].reshape(m, m).tolist(), CB_RTOL * sumC * float(sumB[g]))
        if lu is None:
            return (f"C = {C.tolist()} is not allowed: C B(p) is singular at p = {p} of the "
                    f"TP grid (its LU factorization meets the pivot {pivot!r} in column "
                    f"{col + 1}); C B(p) must be invertible over the whole domain "
                    f"(Assumption 2)")
        sign = _det_sign(lu, col)
        if first_at is None:
            first_sign, first_at = sign, p
        elif sign != first_sign:
            return (f"C = {C.tolist()} is not allowed: det C B(p) changes sign on the TP "
                    f"domain (between p = {first_at} and p = {p}), so C B(p) is singular "
                    f"between them; C B(p) must be invertible over the whole domain "
                    f"(Assumption 2)")
    return None


def _det_sign(lu, perm) -> float:
    """The sign of the determinant of a matrix from its LU factorization: the signs of the
    pivots and the parity of the row permutation."""
    sign = 1.0
    for k in range(len(lu)):
        if lu[k][k] < 0.0:
            sign = -sign
    seen = [False] * len(perm)
    for i in range(len(perm)):  # parity: each cycle of length c is c - 1 swaps
        j, c = i, 0
        while not seen[j]:
            seen[j] = True
            j = perm[j]
            c += 1
        if c and (c - 1) % 2:
            sign = -sign
    return sign


def _coerce(var, value):
    if var.type == "Real":
        return float(value)
    if var.type == "Integer":
        if isinstance(value, float) and not value.is_integer():
            raise ValueError(f"{var.name} is an Integer, got {value!r}")
        return int(value)
    return bool(value)


def _failed(unit, exc: BaseException, text: str) -> bool:
    """Report a failure of ``unit`` caused by ``exc``: status "diverged" for the errors that
    mean the loop diverged (:func:`tpsmc.runtime.errors.is_divergence`; the FMUs log them in the
    category :data:`tpsmc.runtime.variables.LOG_DIVERGED`), else "error".  Returns False."""
    status = "diverged" if is_divergence(exc) else "error"
    unit.messages.append(Message(status, f"{unit.kind}: {text}"))
    return False


def _metric_names(exc: ValueError) -> str:
    """A MetricSettings error in the names of the controller's parameters."""
    text = str(exc).replace("metrics.start_time", "metrics_start_time")
    return text.replace("metrics.", "")


class _Unit:
    """Variable values, time and the FMI call sequence shared by both units."""

    kind = "unit"

    def __init__(self, variables, default_step: float):
        self.variables = tuple(variables)
        self.index = {v.name: v.vr for v in self.variables}
        self._values = [v.start for v in self.variables]
        self.messages: list[Message] = []
        self.phase = "instantiated"
        self.default_step = float(default_step)
        self._t_start = 0.0
        self._t_stop = None       # the stop time of setup_experiment, if one was given
        self._time = 0.0
        self._n_steps = 0
        self._h_fixed = None      # the common step size, False once it varied
        self._dirty = True        # parameters changed since the last configuration
        self._config_error = None
        self._cache = None
        self._cache_inputs = None  # (t, inputs) the cached outputs were computed from

    # -- messages --------------------------------------------------------------
    def _error(self, text: str) -> bool:
        self.messages.append(Message("error", f"{self.kind}: {text}"))
        return False

    def drain_messages(self) -> list[Message]:
        """The pending messages (and forget them)."""
        out, self.messages = self.messages, []
        return out

    # -- values ----------------------------------------------------------------
    @property
    def time(self) -> float:
        """The unit's time: the next communication point expected."""
        return self._time

    def value(self, name: str):
        """Current value of the variable ``name`` (outputs computed as by :meth:`get`)."""
        return self.get(self.index[name])

    def values(self, names) -> list:
        return [self.value(nm) for nm in names]

    def get(self, vr: int):
        """Value of variable ``vr``; outputs are computed, NaN when they cannot be."""
        var = self.variables[vr]
        if var.causality == "output":
            return self._output(var)
        return self._values[vr]

    def set(self, vr: int, value) -> bool:
        """Set variable ``vr``; False (with a message) if the call is not allowed."""
        var = self.variables[vr]
        if var.causality == "output":
            return self._error(f"{var.name} is an output and cannot be set")
        try:
            value = _coerce(var, value)
        except (TypeError, ValueError) as exc:
            return self._error(f"cannot set {var.name} = {value!r}: {exc}")
        if var.variability == "fixed" and self.phase == "step":
            return self._error(
                f"{var.name} is a fixed parameter: it cannot change after initialization "
                f"(value {value!r} refused, {var.name} stays {self._values[vr]!r})")
        self._values[vr] = value
        if var.causality == "parameter":
            self._dirty = True
        self._cache = None
        return True

    def set_value(self, name: str, value) -> bool:
        return self.set(self.index[name], value)

    def _nonfinite_parameter(self) -> str | None:
        for v in self.variables:
            if v.causality == "parameter" and v.type == "Real" and not math.isfinite(
                    self._values[v.vr]):
                return (f"parameter {v.name} = {self._values[v.vr]!r} is not allowed: "
                        f"it must be finite")
        return None

    def _configure(self) -> str | None:
        """Rebuild the library objects after a parameter change; the error or None."""
        if self._dirty:
            self._dirty = False
            err = self._nonfinite_parameter()
            if err is None:
                try:
                    err = self._build()
                except _ERRORS as exc:
                    err = f"invalid parameters: {exc}"
            self._config_error = err
            if err is not None:
                self._error(err)
        return self._config_error

    def _build(self) -> str | None:  # pragma: no cover - abstract
        raise NotImplementedError

    # -- FMI call sequence -----------------------------------------------------
    def setup_experiment(self, start_time: float = 0.0, stop_time=None, tolerance=None) -> bool:
        if self.phase != "instantiated" or self._n_steps:
            return self._error("setup_experiment is only allowed before initialization")
        t0 = float(start_time)
        if not math.isfinite(t0):
            return self._error(f"start time {start_time!r} s is not finite")
        t1 = None if stop_time is None else float(stop_time)
        if t1 is not None and not (math.isfinite(t1) and t1 >= t0):
            return self._error(f"stop time {stop_time!r} s is not allowed: it must be finite "
                               f"and >= the start time {t0!r} s")
        self._t_start = self._time = t0
        self._t_stop = t1
        self._cache = None
        return True

    def enter_initialization_mode(self) -> bool:
        self.phase = "initialization"
        return True

    def exit_initialization_mode(self) -> bool:
        self.phase = "step"
        return self._configure() is None

    def _check_step(self, t: float, h: float) -> str | None:
        """Why ``do_step(t, h)`` cannot run now (call sequence, step, time, parameters), or None."""
        err = self._check_call(t, h)
        if err is None:
            cfg = self._configure()
            if cfg is not None:
                err = f"cannot step while the parameters are invalid ({cfg})"
        return err

    def _check_call(self, t: float, h: float) -> str | None:
        if self.phase != "step":
            return "do_step before exit_initialization_mode"
        if not (isinstance(h, (int, float)) and math.isfinite(h) and h > 0.0):
            return f"communication step size h = {h!r} s is not allowed: it must be finite and > 0"
        expected = self._time
        if not (isinstance(t, (int, float)) and math.isfinite(t)
                and abs(t - expected) <= TIME_RTOL * max(1.0, abs(expected))):
            where = "the start time" if self._n_steps == 0 else "the end of the last step"
            return (f"communication point t = {t!r} s does not continue the last step: "
                    f"expected t = {expected!r} s ({where})")
        stop = self._t_stop
        if stop is not None and t + h > stop + TIME_RTOL * max(1.0, abs(stop)):
            return f"the step ends past the stop time {stop!r} s of fmi2SetupExperiment"
        return None

    def _advance_time(self, t: float, h: float) -> None:
        self._n_steps += 1
        if self._h_fixed is None:
            self._h_fixed = h
        elif self._h_fixed is not False and h != self._h_fixed:
            self._h_fixed = False
        if self._h_fixed is False:
            self._time = t + h
        else:
            self._time = self._t_start + self._n_steps * self._h_fixed
        self._cache = None

    # -- state -----------------------------------------------------------------
    def get_state(self) -> dict:
        """The complete internal state as JSON-able plain data."""
        d = {"format": state_format(self.kind), "version": STATE_VERSION,
             "values": list(self._values), "phase": self.phase, "t_start": self._t_start,
             "t_stop": self._t_stop, "time": self._time, "n_steps": self._n_steps,
             "h_fixed": self._h_fixed}
        d.update(self._extra_state())
        return d

    def set_state(self, state) -> bool:
        """Restore a state of :meth:`get_state`; False (with a message) if it is not one."""
        err = _state_mismatch(self.kind, state)
        if err is not None:
            return self._error(f"set_state: not a state of the {self.kind} FMU: {err}")
        try:
            values = state["values"]
            if len(values) != len(self.variables):
                raise ValueError(f"{len(values)} values for {len(self.variables)} variables")
            values = [None if v.causality == "output" else _coerce(v, x)
                      for v, x in zip(self.variables, values)]
            h_fixed = state["h_fixed"]
            if h_fixed is not None and h_fixed is not False:
                h_fixed = float(h_fixed)
            extra = self._parse_extra_state(state)
            t_stop = state.get("t_stop")
            scalars = (str(state["phase"]), float(state["t_start"]),
                       None if t_stop is None else float(t_stop), float(state["time"]),
                       int(state["n_steps"]))
            if scalars[0] not in _PHASES:
                raise ValueError(f"phase {scalars[0]!r}, allowed: {list(_PHASES)}")
        except (KeyError, TypeError, ValueError) as exc:
            return self._error(f"set_state: invalid state: {exc!r}")
        self._values = values
        self.phase, self._t_start, self._t_stop, self._time, self._n_steps = scalars
        self._h_fixed = h_fixed
        self._apply_extra_state(extra)
        self._dirty = True
        self._cache = None
        return True

    def _extra_state(self) -> dict:  # pragma: no cover - abstract
        raise NotImplementedError

    def _parse_extra_state(self, state: dict):  # pragma: no cover - abstract
        raise NotImplementedError

    def _apply_extra_state(self, extra) -> None:  # pragma: no cover - abstract
        raise NotImplementedError


class ControllerUnit(_Unit):
    """The controller FMU: TP-PDC equivalent control + adaptive (integral) SMC.

    Parameters
    ----------
    config : dict
        The controller configuration written by the build
        (``tpsmc.export.controller_config``): ``tp_model`` (``TPModel.to_dict()``),
        ``K``, ``smc``, ``reference``, ``n_states``, ``n_vertices``,
        ``default_experiment``.
    plant : plant_models.PlantModel
        The plant the controller was designed for: its ``scheduling`` gives
        ``p = p(x)`` (the PythonFMU unit bundles the plant's generated module).
    """

    kind = "controller"

    def __init__(self, config: dict, plant):
        self.config = config
        self.plant = plant
        self.model = TPModel.from_dict(config["tp_model"])
        A, B = self.model.vertex_matrices()
        r, n = A.shape[0], A.shape[1]
        if (r, n) != (int(config["n_vertices"]), int(config["n_states"])):
            raise ValueError(f"the TP model has {r} vertices and {n} states, the configuration "
                             f"says {config['n_vertices']} and {config['n_states']}")
        self.n_states, self.n_vertices = n, r
        self.n_inputs = m = B.shape[2]
        if m != int(config.get("n_inputs", 1)):
            raise ValueError(f"the TP model has {m} inputs, the configuration says "
                             f"{config.get('n_inputs', 1)}")
        self._A, self._B = A, B
        if plant.n_states != n or plant.n_scheduling != self.model.n_params:
            raise ValueError(f"the plant {plant.name!r} ({plant.n_states} states, "
                             f"{plant.n_scheduling} scheduling variables) does not fit the TP "
                             f"model ({n} states, {self.model.n_params} parameters)")
        model = self.model
        self._weights = lambda p: model.vertex_weights(p, outside="error")
        self._bounds = [(t.lo, t.hi, t.tol) for t in model.weight_tables()]
        super().__init__(controller_variables(config),
                         config["default_experiment"]["stepSize"])
        vs = self.variables
        pick = lambda field: [v.vr for v in sorted((v for v in vs if v.field == field),
                                                   key=lambda v: v.index)]
        self._vr_x, self._vr_xd = pick("x"), pick("xd")
        # output vr -> (position in ControlOutput, input channel or None) (field
        # "ControlOutput.<name>", index () for one input, (j,) for m > 1)
        self._out_index = {v.vr: (ControlOutput._fields.index(v.field.split(".", 1)[1]),
                                  v.index[0] if v.index else None)
                           for v in vs if v.field.startswith("ControlOutput.")}
        self._vr_C = pick("SMCParams.C")
        self._vr_K = pick("PDCDesign.K")
        self._vr_ref = {k: pick(f"HarmonicReference.{k}")
                        for k in ("offset", "sin", "cos", "omega")}
        # SMCParams field -> its vrs (one, or m per-channel entries)
        self._vr_smc = {}
        for v in sorted(vs, key=lambda v: v.index):
            if v.field.startswith("SMCParams.") and v.field != "SMCParams.C":
                self._vr_smc.setdefault(v.field.split(".", 1)[1], []).append(v.vr)
        self._vr_msettings = {v.field.split(".", 1)[1]: v.vr for v in vs
                              if v.field.startswith("MetricSettings.")}
        # metric output vr -> its name (field "RunMetrics.<name>"; a channel's: name[j])
        self._metric_index = {v.vr: v.name for v in vs if v.field.startswith("RunMetrics.")}
        self._out_index = {vr: i for vr, i in self._out_index.items()
                           if vr not in self._metric_index}
        self._state: ControllerState | None = None
        self._smc: AdaptiveSMC | None = None
        self._ref: HarmonicReference | None = None
        self._acc: MetricAccumulator | None = None   # the completed steps' samples
        self._restored_acc: list | None = None       # from set_state, applied by _build
        self._metric_cache = None                     # (evaluation, metric values)

    # -- configuration ---------------------------------------------------------
    def _build(self) -> str | None:
        val = self._values
        m, n = self.n_inputs, self.n_states
        kw = {name: (val[vrs[0]] if m == 1 or name not in CHANNEL_FIELDS
                     else tuple(val[vr] for vr in vrs))
              for name, vrs in self._vr_smc.items()}
        C = [val[vr] for vr in self._vr_C]
        C = tuple(C) if m == 1 else tuple(tuple(C[i * n:(i + 1) * n]) for i in range(m))
        prm = SMCParams(C=C, **kw)
        K = np.array([val[vr] for vr in self._vr_K]).reshape(self.n_vertices, m, n)
        smc = AdaptiveSMC(self._A, self._B, K, self._weights, self.plant.scheduling, prm,
                          bounds=self._bounds, names=self.plant.scheduling_names)
        if m > 1:
            problem = surface_grid_problem(self.model, prm.C)
            if problem is not None:
                return problem
        else:
            lo, hi = surface_gain_range(self.model, prm.C)
            scale = float(np.abs(prm.C).sum() * np.abs(self._B).sum(axis=1).max())
            if not (lo * hi > 0.0 and min(abs(lo), abs(hi)) > CB_RTOL * scale):
                return (f"C = {list(prm.C)} is not allowed: C B(p) ranges over [{lo!r}, "
                        f"{hi!r}] on the TP domain and must stay away from 0 (C B(p) "
                        f"invertible, Assumption 2)")
        ref = HarmonicReference(sin=[val[vr] for vr in self._vr_ref["sin"]],
                                cos=[val[vr] for vr in self._vr_ref["cos"]],
                                omega=val[self._vr_ref["omega"][0]],
                                offset=[val[vr] for vr in self._vr_ref["offset"]])
        try:
            msettings = MetricSettings(**{key: val[vr] for key, vr in self._vr_msettings.items()})
        except ValueError as exc:
            return f"invalid parameters: {_metric_names(exc)}"
        self._smc, self._ref = smc, ref
        restored, self._restored_acc = self._restored_acc, None
        if restored is not None:
            self._acc = MetricAccumulator.from_list(msettings, restored, m)
        elif self._acc is None or self._acc.settings != msettings:
            # the settings are fixed parameters: they change only before the first step
            self._acc = MetricAccumulator(msettings, n_inputs=m)
        return None

    def controller(self) -> AdaptiveSMC | None:
        """The library controller for the current parameters (None if they are invalid)."""
        return None if self._configure() else self._smc

    def _current_state(self) -> ControllerState:
        if self._state is not None:
            return self._state
        return self._smc.initial_state(self._t_start)

    def _inputs(self, t: float):
        """``(x, xd_used(t))`` or an error message (``xd_used`` enters the conventional
        surface and the tracking-error metrics)."""
        val = self._values
        for vr in self._vr_x + self._vr_xd:
            if not math.isfinite(val[vr]):
                return f"input {self.variables[vr].name} = {val[vr]!r} is not finite"
        x = np.array([val[vr] for vr in self._vr_x])
        xd = np.array([val[vr] for vr in self._vr_xd]) + self._ref(t)
        return x, xd

    def _output(self, var):
        if self._cache is None:
            if self._configure() is not None:
                self._cache = "configuration"
            else:
                inp = self._inputs(self._time)
                if isinstance(inp, str):
                    self._cache = inp
                    self._error(f"outputs at t = {self._time!r} s: {inp}")
                else:
                    try:
                        self._cache = self._smc.evaluate(self._current_state(), *inp)
                        self._cache_inputs = (self._time, inp)
                    except _ERRORS as exc:
                        self._cache = str(exc)
                        _failed(self, exc, f"outputs at t = {self._time!r} s: {exc}")
        if isinstance(self._cache, str):
            return math.nan
        name = self._metric_index.get(var.vr)
        if name is not None:
            if self._metric_cache is None or self._metric_cache[0] is not self._cache:
                values = self._sample(self._acc, self._time, self._cache_inputs[1],
                                      self._cache.output).values()
                self._metric_cache = (self._cache, values)
            return float(self._metric_cache[1][name])
        pos, j = self._out_index[var.vr]
        value = self._cache.output[pos]
        return float(value if j is None else value[j])

    @staticmethod
    def _sample(acc: MetricAccumulator, t: float, inp, out: ControlOutput) -> MetricAccumulator:
        """``acc`` with the sample at ``t``: inputs ``(x, xd_used)``, outputs ``out``."""
        x, xd = inp
        # Python floats: the accumulator's scalar loop costs half as much as over numpy items
        return acc.advanced(t, x.tolist(), (x - xd).tolist(), out.u, out.sigma, out.k)

    # -- stepping --------------------------------------------------------------
    def do_step(self, t: float, h: float) -> bool:
        """Advance the controller memory over ``[t, t + h)``; False (with a message) on error."""
        err = self._check_step(t, h)
        evaluated = None
        if err is None:
            cached = self._cache_inputs
            if isinstance(self._cache, Evaluation) and cached is not None and cached[0] == t:
                # the outputs were read at t from these inputs and this state: step from them
                inp, evaluated = cached[1], self._cache
            else:
                inp = self._inputs(t)
                if isinstance(inp, str):
                    err = inp
        if err is not None:
            return self._error(f"do_step(t = {t!r} s, h = {h!r} s) refused: {err}")
        try:
            out, state = self._smc.step(self._current_state(), inp[0], inp[1], float(h),
                                        evaluated=evaluated)
        except _ERRORS as exc:
            return _failed(self, exc, f"do_step(t = {t!r} s, h = {h!r} s) failed: {exc}")
        if state.every_point and not self._current_state().every_point:
            self.messages.append(Message("warning", f"{self.kind}: "
                                         + self._smc.rate_message(float(t), float(h))))
        self._acc = self._sample(self._acc, float(t), inp, out)
        self._state = state
        self._advance_time(float(t), float(h))
        return True

    # -- state -----------------------------------------------------------------
    def _extra_state(self) -> dict:
        return {"controller_state": None if self._state is None else self._state.to_dict(),
                "metrics": self._restored_acc if self._acc is None else self._acc.to_list()}

    def _parse_extra_state(self, state: dict):
        cs = state["controller_state"]
        acc = state["metrics"]
        return (None if cs is None else ControllerState.from_dict(cs),
                None if acc is None else list(acc))

    def _apply_extra_state(self, extra) -> None:
        self._state, acc = extra
        # the settings are rebuilt from the restored values when the unit is next configured
        self._restored_acc = acc
        self._acc = None


class PlantUnit(_Unit):
    """The plant FMU: ``x' = rhs(t, x, u, w, params)`` integrated by RK4 substeps.

    Parameters
    ----------
    plant : plant_models.PlantModel
    config : dict
        ``{"params": {...}, "default_experiment": {"stepSize": ...}}``
        (``tpsmc.export.plant_config``).
    """

    kind = "plant"

    def __init__(self, plant, config: dict):
        self.plant = plant
        self.config = config
        super().__init__(plant_variables(plant, config), config["default_experiment"]["stepSize"])
        vs = self.variables
        self.n_inputs = plant.n_inputs
        self._vr_u = [v.vr for v in sorted((v for v in vs if v.field == "u"),
                                           key=lambda v: v.index)]
        self._vr_x = [v.vr for v in sorted((v for v in vs if v.field == "x"),
                                           key=lambda v: v.index)]
        self._vr_w = [v.vr for v in sorted((v for v in vs if v.field == "w"),
                                           key=lambda v: v.index)]
        prefix = plant.params_type.__name__ + "."
        self._fields = {}
        for v in vs:
            if v.field.startswith(prefix):
                self._fields.setdefault(v.field[len(prefix):], []).append(v)
        self._vr_x0 = [v.vr for v in self._fields["x0"]]
        self._x: np.ndarray | None = None
        self._h_last: float | None = None
        self._params = None
        self._dist = None

    def _build(self) -> str | None:
        kw = {}
        for name, vs in self._fields.items():
            if vs[0].index:
                kw[name] = tuple(self._values[v.vr] for v in sorted(vs, key=lambda v: v.index))
            else:
                kw[name] = self._values[vs[0].vr]
        params = self.plant.params_type(**kw)
        self._params, self._dist = params, params.disturbance()
        return None

    def _state_now(self) -> np.ndarray:
        if self._x is not None:
            return self._x
        return np.array([self._values[vr] for vr in self._vr_x0])

    def _output(self, var):
        if self._cache is None:  # x and w at the current time (until a set or a step)
            self._cache = self._state_now().tolist() + self._disturbance_now()
        if var.field == "x":
            return self._cache[var.index[0]]
        return self._cache[self.plant.n_states + (var.index[0] if var.index else 0)]

    def _disturbance_now(self) -> list:
        """w: the disturbance of the first substep after the current time (m values)."""
        m = self.n_inputs
        if self._configure() is not None:
            return [math.nan] * m
        h = self.default_step if self._h_last is None else self._h_last
        try:
            dt = h / n_substeps(h, self._params.internal_step)
            w = self._dist(self._time + 0.5 * dt)
            return [float(w)] if m == 1 else [float(v) for v in w]
        except _ERRORS as exc:
            self._error(f"w at t = {self._time!r} s: {exc}")
            return [math.nan] * m

    def do_step(self, t: float, h: float) -> bool:
        """Integrate the plant over ``[t, t + h]``; False (with a message) on error."""
        err = self._check_step(t, h)
        us = [self._values[vr] for vr in self._vr_u]
        u = us[0] if self.n_inputs == 1 else us
        if err is None:
            bad = next((j for j, v in enumerate(us) if not math.isfinite(v)), None)
            if bad is not None:
                err = f"input {self.variables[self._vr_u[bad]].name} = {us[bad]!r} is not finite"
        if err is not None:
            return self._error(f"do_step(t = {t!r} s, h = {h!r} s) refused: {err}")
        prm = self._params
        try:  # step_plant silences overflow warnings and reports divergence itself
            x = step_plant(self.plant.rhs, prm, self._dist, float(t), self._state_now(), u,
                           float(h), prm.internal_step)
        except _ERRORS as exc:
            return _failed(
                self, exc, f"do_step(t = {t!r} s, h = {h!r} s) failed, the plant diverged "
                           f"({exc}); the state is kept at {self._state_now().tolist()}")
        self._x = x
        self._h_last = float(h)
        self._advance_time(float(t), float(h))
        return True

    def _extra_state(self) -> dict:
        return {"x": None if self._x is None else self._x.tolist(), "h_last": self._h_last}

    def _parse_extra_state(self, state: dict):
        x, h_last = state["x"], state["h_last"]
        if x is not None:
            x = np.array(x, dtype=float)
            if x.shape != (self.plant.n_states,):
                raise ValueError(f"x must have {self.plant.n_states} entries, got {x.shape}")
        return x, (None if h_last is None else float(h_last))

    def _apply_extra_state(self, extra) -> None:
        self._x, self._h_last = extra
