"""A fixed-step co-simulation master over FMPy's ``FMU2Slave``.

:class:`CoSimulation` connects any set of FMI 2.0 co-simulation FMUs, runs
them with a fixed communication step and records chosen variables into a
result table.  It is generic: nothing in it knows the controller and plant of
this project; :func:`tpsmc.closed_loop.closed_loop` is the thin layer that wires
those two.

Stepping (communication points ``t_k = t0 + k h``, ``k = 0..N``)
-----------------------------------------------------------------
``algorithm="gauss-seidel"`` (default)
    At each ``t_k`` the master first *exchanges* values: instance by instance
    in ``order`` it sets the instance's inputs from the current values of
    their sources, then reads the instance's outputs.  It then calls
    ``doStep(t_k, h)`` on every instance in ``order``.  The default order is a
    topological order of the direct-feedthrough graph (an instance whose
    output depends directly on its inputs comes before the instances it
    feeds; ties: instances without direct feedthrough first, then
    declaration order), so every input at ``t_k`` receives its source's value
    *at* ``t_k``, including outputs that depend on inputs set earlier in the
    same exchange.  Outputs without direct feedthrough are read right after
    ``doStep`` (they are final at ``t_{k+1}`` then).  For the closed loop of
    this project this is: read the plant's ``x(t_k)`` (no feedthrough) ->
    set the controller's ``x`` and read its ``u(t_k)`` -> set the plant's
    ``u`` -> both step over ``[t_k, t_k + h]``: exactly the sampled-data
    semantics of :func:`tpsmc.simulate.simulate`.  With an explicit ``order``
    that puts an instance before the source of one of its inputs, that input
    receives the source's value read after the source's last ``doStep``; for a
    direct-feedthrough source that value was computed with the source's
    inputs of ``t_{k-1}`` (a one-step delay on that connection, listed in
    :attr:`CoSimulation.delayed_connections`).  An algebraic loop (a cycle of
    direct-feedthrough connections) has no such order and is an error unless
    ``order`` is given.
``algorithm="jacobi"``
    At each ``t_k`` every instance gets its inputs from the values read after
    the previous step (after initialization for ``k = 0``), all instances
    step, then all outputs are read.  Every connection carries a one-step
    delay for outputs with direct feedthrough.  ``initial_inputs="zero"``
    sets every connected input to 0 before the first step instead of the
    initial outputs (what ``fmpy.ssp.simulation.simulate_ssp`` does).

Recorded values: row ``k`` holds the values at ``t_k`` as they were
exchanged (Gauss-Seidel: after the exchange at ``t_k``; Jacobi: as read
after the step that ended at ``t_k``).  The last row is ``t_N``.

Lifecycle
---------
The FMUs are extracted, loaded and instantiated once, in the constructor.
:meth:`CoSimulation.run` may be called any number of times: from the second
run on it calls ``fmi2Reset`` on every instance (FMPy's efficient-loops
pattern); an instance that reported ``fmi2Fatal`` is freed and instantiated
again.  Every run ends with ``fmi2Terminate``, on errors too;
:meth:`CoSimulation.close` (or leaving the ``with`` block) frees every
instance and removes the extracted files.

Errors
------
A failing FMI call raises :class:`FMUCallError` naming the instance, the
simulation time, the call and its status, with the messages the FMU logged
(collected by a logger callback; logging is switched on at instantiation).
The rows recorded before the failure travel with it as ``error.result``
(``success=False``), or are returned with ``on_error="return"``.
Unknown variable names raise :class:`UnknownVariableError` listing close
matches.
"""

from __future__ import annotations

import difflib
import itertools
import logging
import math
import re
import shutil
import tempfile
import time as _time
import weakref
from collections import deque
from ctypes import byref, c_double, c_int, c_uint
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Mapping

import numpy as np

from .errors import TPSMCError
from .simulate import MAX_STEPS, SimulationResult, step_count

__all__ = [
    "CoSimulation", "CoSimulationError", "ConfigurationError", "UnknownVariableError",
    "FMUCallError", "Connection", "SystemVariables", "parse_connections", "simulate_fmus",
    "STATUS_NAMES",
]

_log = logging.getLogger(__name__)

#: Names of the FMI 2.0 status codes.
STATUS_NAMES = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")

_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_ALGORITHMS = ("gauss-seidel", "jacobi")
_INITIAL_INPUTS = ("exchange", "zero")
_ON_ERROR = ("raise", "return")
_MAX_MESSAGES = 200


class CoSimulationError(TPSMCError, RuntimeError):
    """A co-simulation run failed."""


class ConfigurationError(TPSMCError, ValueError):
    """The instances, connections, names or values given to the master are invalid."""


class UnknownVariableError(ConfigurationError):
    """A variable name does not exist in the system; the message lists close matches."""


class FMUCallError(CoSimulationError):
    """An FMI call returned fmi2Discard, fmi2Error or fmi2Fatal (or the FMU could not be loaded).

    Attributes
    ----------
    instance : str
        Name of the FMU instance.
    time : float
        Simulation time of the call (the communication point of ``doStep``).
    call : str
        FMI function, e.g. ``"fmi2DoStep"``.
    status : int
        FMI status code (see :data:`STATUS_NAMES`); -1 when the call raised.
    messages : list of str
        What the FMU logged (``"[Error] category: text"``).
    result : SimulationResult or None
        The rows recorded before the failure (``success=False``).
    """

    def __init__(self, instance: str, time: float, call: str, status: int,
                 messages: Iterable[str] = (), detail: str = ""):
        self.instance = instance
        self.time = time
        self.call = call
        self.status = status
        self.messages = list(messages)
        self.result: SimulationResult | None = None
        label = STATUS_NAMES[status] if 0 <= status < len(STATUS_NAMES) else "no status"
        text = (f"FMU instance {instance!r}: {call} failed at t = {time!r} s "
                f"with status {status} ({label})")
        if detail:
            text += f": {detail}"
        if self.messages:
            text += "\nFMU log:\n" + "\n".join(f"  {m}" for m in self.messages)
        else:
            text += "\n(the FMU logged no message)"
        super().__init__(text)


@dataclass(frozen=True)
class Connection:
    """``source`` output -> ``destination`` input, both ``"instance.variable"``."""

    source: str
    destination: str

    def __str__(self):
        return f"{self.source} -> {self.destination}"


def _split(name: str) -> tuple[str, str]:
    if not isinstance(name, str) or "." not in name:
        raise ConfigurationError(
            f"variable name {name!r} must have the form 'instance.variable'")
    inst, var = name.split(".", 1)
    return inst, var


def _status_text(status: int) -> str:
    return STATUS_NAMES[status] if 0 <= status < len(STATUS_NAMES) else str(status)


def parse_connections(connections) -> list[Connection]:
    """:class:`Connection` objects of the ``connections`` argument of :class:`CoSimulation`
    (pairs, ``"a.y -> b.u"`` strings, Connections or a mapping source -> input(s))."""
    if connections is None:
        return []
    if isinstance(connections, Mapping):
        pairs = []
        for src, dst in connections.items():
            if isinstance(dst, (list, tuple)):
                pairs += [(src, d) for d in dst]
            else:
                pairs.append((src, dst))
    else:
        pairs = list(connections)
    out = []
    for item in pairs:
        if isinstance(item, Connection):
            out.append(item)
            continue
        if isinstance(item, str) and "->" in item:
            item = tuple(s.strip() for s in item.split("->"))
        if not (isinstance(item, (tuple, list)) and len(item) == 2
                and all(isinstance(s, str) for s in item)):
            raise ConfigurationError(
                f"a connection must be a pair ('a.y', 'b.u') or the string 'a.y -> b.u', "
                f"got {item!r}")
        out.append(Connection(item[0], item[1]))
    return out


# FMPy's native logger proxy (it formats the variadic message) keeps ONE Python
# target per process, so every instance shares one dispatcher; the instance is
# found from the componentEnvironment pointer, a per-instance id.  Messages of
# FMUs this module did not instantiate go to FMPy's default printer.
_LOG_TARGETS: dict[int, "weakref.ref"] = {}
_NEXT_ID = itertools.count(1)
_DISPATCH = None
_LEAKED: list = []  # PythonFMU instances dropped after fmi2Fatal (see _Instance.free)


def _dispatch(env, instance_name, status, category, message):
    try:
        ref = _LOG_TARGETS.get(env or 0)
        inst = ref() if ref is not None else None
        msg = message.decode("utf-8", "replace") if message else ""
        cat = category.decode("utf-8", "replace") if category else ""
        if inst is not None:
            inst.log(status, cat, msg)
        else:
            from fmpy.fmi1 import printLogMessage
            printLogMessage(env, instance_name or b"", status, category or b"", message or b"")
    except Exception:  # never let an exception cross the C boundary
        pass


def _dispatcher():
    global _DISPATCH
    if _DISPATCH is None:
        from fmpy.fmi2 import fmi2CallbackLoggerTYPE
        _DISPATCH = fmi2CallbackLoggerTYPE(_dispatch)
    return _DISPATCH


def _register(inst) -> int:
    env_id = next(_NEXT_ID)
    _LOG_TARGETS[env_id] = weakref.ref(inst)
    return env_id


class _Instance:
    """One FMU instance: model description, FMU2Slave, logger, buffers."""

    def __init__(self, name: str, path: Path, md, unzip_dir: str, logging_on: bool):
        self.name = name
        self.path = path
        self.md = md
        self.unzip_dir = unzip_dir
        self.logging_on = logging_on
        self.variables = {v.name: v for v in md.modelVariables}
        # PythonFMU units release their slave on fmi2Fatal (see free())
        self.pythonfmu = (Path(unzip_dir) / "resources" / "slavemodule.txt").is_file()
        self.inputs = [v.name for v in md.modelVariables if v.causality == "input"]
        self.messages: deque[str] = deque(maxlen=_MAX_MESSAGES)
        self.fmu = None
        self.component = None
        self.state = "none"      # none, instantiated, initialized, terminated, error, fatal
        self._deps = {}
        input_names = set(self.inputs)
        for unknown in md.outputs:
            deps = unknown.dependencies
            if deps is None:
                self._deps[unknown.variable.name] = set(input_names)
            else:
                self._deps[unknown.variable.name] = {d.name for d in deps if d.name in input_names}

    # -- model structure -------------------------------------------------------
    def depends_on_inputs(self, var_name: str) -> bool:
        """True if reading ``var_name`` may change when an input is set."""
        v = self.variables[var_name]
        if v.causality == "output":
            return bool(self._deps.get(var_name, set(self.inputs)))
        if v.causality in ("input", "local"):
            return bool(self.inputs) if v.causality == "local" else True
        return False

    # -- FMI -------------------------------------------------------------------
    def log(self, status: int, category: str, message: str) -> None:
        text = f"[{_status_text(status)}] {category + ': ' if category else ''}{message}"
        self.messages.append(text)
        if status >= 1:
            _log.debug("FMU %s: %s", self.name, text)

    def instantiate(self) -> None:
        from fmpy import calloc, free
        from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE,
                               fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions)

        cb = fmi2CallbackFunctions()
        cb.logger = _dispatcher()
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.env_id = _register(self)
        cb.componentEnvironment = self.env_id
        try:
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(byref(cb))
        except Exception:  # pragma: no cover - the proxy only formats variadic messages
            pass
        self._callbacks = cb
        try:
            fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip_dir,
                            modelIdentifier=self.md.coSimulation.modelIdentifier,
                            instanceName=self.name)
        except Exception as exc:
            raise FMUCallError(self.name, math.nan, "load shared library", -1, self.messages,
                               str(exc)) from exc
        try:
            fmu.instantiate(callbacks=cb, loggingOn=self.logging_on)
        except Exception as exc:
            try:
                fmu.freeLibrary()
            except Exception:
                pass
            raise FMUCallError(self.name, math.nan, "fmi2Instantiate", -1, self.messages,
                               str(exc)) from exc
        self.fmu = fmu
        self.component = fmu.component
        dll = fmu.dll
        self.f_set_real = dll.fmi2SetReal
        self.f_get_real = dll.fmi2GetReal
        self.f_set_int = dll.fmi2SetInteger
        self.f_get_int = dll.fmi2GetInteger
        self.f_set_bool = dll.fmi2SetBoolean
        self.f_get_bool = dll.fmi2GetBoolean
        self.f_do_step = dll.fmi2DoStep
        self.state = "instantiated"

    def fail(self, call: str, status: int, t: float, detail: str = "") -> FMUCallError:
        if status >= 4:
            self.state = "fatal"
        elif status >= 2:
            self.state = "error"
        return FMUCallError(self.name, t, call, status, self.messages, detail)

    def call(self, call: str, t: float, fn, *args) -> None:
        """A non-hot FMI call through FMPy's Python layer, failures as FMUCallError."""
        from fmpy.fmi1 import FMICallException
        try:
            fn(*args)
        except FMICallException as exc:
            raise self.fail(call, exc.status, t) from None

    def reset(self) -> None:
        if self.state in ("fatal", "none"):
            self.free()
            self.instantiate()
            return
        from fmpy.fmi1 import FMICallException
        try:
            self.fmu.reset()
            self.state = "instantiated"
        except FMICallException:
            self.free()
            self.instantiate()

    def terminate(self) -> None:
        """fmi2Terminate unless the instance is not running or failed fatally."""
        if self.state in ("initialized", "error"):
            try:
                self.fmu.terminate()
                self.state = "terminated"
            except Exception:
                self.state = "fatal"

    def free(self) -> None:
        """fmi2FreeInstance and unload the library (terminating first if needed).

        After fmi2Fatal a PythonFMU 0.7 unit has already released its slave and
        a later fmi2FreeInstance crashed the host intermittently, so such an
        instance is dropped without any further call (it and its callbacks are
        kept referenced for the life of the process: a small leak per fatal
        failure, instead of a crash).
        """
        if self.fmu is None:
            return
        fmu, self.fmu = self.fmu, None
        if self.state == "fatal" and self.pythonfmu:
            _LEAKED.append((fmu, getattr(self, "_callbacks", None)))
        else:
            try:
                if self.state == "initialized":
                    try:
                        fmu.terminate()
                    except Exception:
                        pass
                fmu.freeInstance()
            except Exception as exc:  # pragma: no cover - nothing more can be done
                _log.warning("freeing FMU instance %s failed: %s", self.name, exc)
        self.state = "none"
        self.component = None
        _LOG_TARGETS.pop(getattr(self, "env_id", None), None)


class _TypedIO:
    """Value references and a buffer for one FMI type of one instance."""

    __slots__ = ("vr", "n", "buf")

    def __init__(self, vrs: list[int], ctype):
        self.n = len(vrs)
        self.vr = (c_uint * max(1, self.n))(*vrs)
        self.buf = (ctype * max(1, self.n))()


_CTYPES = {"Real": c_double, "Integer": c_int, "Enumeration": c_int, "Boolean": c_int}
_KIND = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer", "Boolean": "Boolean"}


class SystemVariables:
    """The variables of a system of FMU instances, and the checks of names and values.

    The master (:class:`CoSimulation`) and the SSP export (:mod:`tpsmc.ssp`)
    validate connections, start values and recorded variables with it, so
    both give the same messages.

    Parameters
    ----------
    models : mapping of str -> mapping of str -> fmpy ModelVariable
        Instance name -> {variable name: variable} (from the model descriptions).
    """

    def __init__(self, models: Mapping[str, Mapping]):
        self.models = {name: dict(vs) for name, vs in models.items()}

    def variable_names(self, causality: str | None = None) -> list[str]:
        """Every ``"instance.variable"`` name (optionally of one causality)."""
        return [f"{i}.{n}" for i, vs in self.models.items() for n, v in vs.items()
                if causality is None or v.causality == causality]

    def variable(self, name: str):
        """``(instance name, fmpy ModelVariable)`` of ``"instance.variable"``.

        Raises
        ------
        UnknownVariableError
            With the closest existing names.
        """
        inst_name, var_name = _split(name)
        variables = self.models.get(inst_name)
        if variables is None:
            close = difflib.get_close_matches(inst_name, list(self.models), n=3)
            raise UnknownVariableError(
                f"unknown instance {inst_name!r} in {name!r}; instances: {list(self.models)}"
                + (f"; did you mean {close}?" if close else ""))
        v = variables.get(var_name)
        if v is None:
            close = difflib.get_close_matches(name, self.variable_names(), n=5, cutoff=0.6)
            if not close:
                close = difflib.get_close_matches(var_name, list(variables), n=5, cutoff=0.4)
                close = [f"{inst_name}.{c}" for c in close]
            raise UnknownVariableError(
                f"unknown variable {name!r}: instance {inst_name!r} has no variable {var_name!r}"
                + (f"; close matches: {close}" if close else
                   f"; its variables: {sorted(variables)[:20]}"))
        return inst_name, v

    def check_connections(self, conns: list[Connection]) -> list[Connection]:
        """``conns`` checked: known names, output -> input, matching types, one source per input."""
        seen: dict[str, Connection] = {}
        for c in conns:
            si, sv = self.variable(c.source)
            di, dv = self.variable(c.destination)
            if sv.causality != "output":
                raise ConfigurationError(
                    f"connection {c}: the source must be an output, {c.source!r} has "
                    f"causality {sv.causality!r}")
            if dv.causality != "input":
                raise ConfigurationError(
                    f"connection {c}: the destination must be an input, {c.destination!r} has "
                    f"causality {dv.causality!r}")
            if sv.type not in _KIND or dv.type not in _KIND or _KIND[sv.type] != _KIND[dv.type]:
                raise ConfigurationError(
                    f"connection {c}: types {sv.type} -> {dv.type} are not allowed; both ends must "
                    f"be Real, Integer/Enumeration or Boolean")
            if c.destination in seen:
                raise ConfigurationError(
                    f"input {c.destination!r} has two sources: {seen[c.destination]} and {c}")
            seen[c.destination] = c
        return conns

    def check_record(self, record):
        """``(columns, [(column, instance, variable), ...])`` of a ``record`` argument
        (see :class:`CoSimulation`)."""
        if record is None:
            pairs = [(n, n) for n in self.variable_names("output")]
        elif isinstance(record, Mapping):
            pairs = list(record.items())
        elif isinstance(record, str):
            raise ConfigurationError(
                f"record must be a list of names or a mapping, got the string {record!r}")
        else:
            pairs = [(n, n) for n in record]
        columns, seen = ["time"], {"time"}
        resolved = []
        for col, name in pairs:
            if not isinstance(col, str) or not col:
                raise ConfigurationError(f"record column names must be non-empty strings, got {col!r}")
            if col in seen:
                raise ConfigurationError(f"record column {col!r} appears twice (or is the reserved 'time')")
            inst, v = self.variable(name)
            if v.type not in _KIND:
                raise ConfigurationError(
                    f"cannot record {name!r} of type {v.type}; allowed: Real, Integer, Enumeration, Boolean")
            seen.add(col)
            columns.append(col)
            resolved.append((col, inst, v))
        return columns, resolved

    def coerce(self, name: str, v, value):
        """``value`` as the Python value of the FMI type of variable ``v`` (named ``name``).

        The entry point of every value that goes to an FMU: the master's start
        values, the SSP export and simulation, the container FMU's parameters and
        the studies call it.  The check itself is
        :func:`tpsmc.fmu_variables.check_value` (the one the variable tables use,
        so ``tpsmc simulate --set`` gives the same message): the value must have
        the variable's type, lie in that type's range (an FMI 2.0 Integer is 32
        bits; nothing is wrapped) and in the ``min``/``max`` the variable
        declares; reals must be finite.

        Raises
        ------
        ConfigurationError
            E.g. ``"plant.w_seed = 99999999999 must be an integer in the 32-bit range
            of an FMI Integer [-2147483648, 2147483647]"``.
        """
        from .fmu_variables import check_value
        try:
            return check_value(name, v.type, value, min=getattr(v, "min", None),
                               max=getattr(v, "max", None))
        except ValueError as exc:
            raise ConfigurationError(str(exc)) from None

    def resolve_values(self, values: Mapping) -> dict[str, list]:
        """``{instance: [(ModelVariable, value), ...]}``, validated."""
        if not isinstance(values, Mapping):
            raise ConfigurationError(f"start values must be a mapping name -> value, got {values!r}")
        out: dict[str, list] = {}
        for name, value in values.items():
            inst, v = self.variable(name)
            if v.variability == "constant":
                raise ConfigurationError(f"cannot set {name!r}: it is a constant")
            if not (v.causality in ("parameter", "input") or v.initial in ("exact", "approx")):
                raise ConfigurationError(
                    f"cannot set {name!r} (causality {v.causality!r}, initial {v.initial!r}); "
                    f"allowed: parameters, inputs and variables with initial 'exact' or 'approx'")
            out.setdefault(inst, []).append((v, self.coerce(name, v, value)))
        return out


class CoSimulation:
    """Fixed-step co-simulation of connected FMI 2.0 co-simulation FMUs.

    Parameters
    ----------
    instances : mapping of str -> path
        Instance name (an identifier without dots) -> FMU file (``.fmu``) or
        extracted FMU folder.  Several instances may share one FMU.
    connections : iterable or mapping
        Output -> input connections between instances: pairs
        ``("plant.x[1]", "controller.x[1]")``, strings ``"a.y -> b.u"``,
        :class:`Connection` objects or a mapping ``{"a.y": "b.u"}`` (value may be
        a list of inputs).  Each input has at most one source; both ends must
        have the same type (Real, Integer/Enumeration or Boolean).
    step : float, optional
        Default communication step ``h`` (s) of :meth:`run`.
    stop_time : float, optional
        Default stop time (s) of :meth:`run`.
    start_time : float
        Default start time ``t0`` (s).
    algorithm : {"gauss-seidel", "jacobi"}
        See the module documentation.
    order : list of str, optional
        Instance order of the exchange and of ``doStep`` (default: see the
        module documentation).
    parameters : mapping, optional
        Start values ``{"instance.variable": value}`` applied in every run
        (before ``fmi2EnterInitializationMode``); :meth:`run`'s
        ``start_values`` override them.
    record : list of str or mapping, optional
        Variables to record: names ``"instance.variable"`` (the column names),
        or a mapping ``{column: "instance.variable"}`` of short aliases.
        Default: every output of every instance.
    initial_inputs : {"exchange", "zero"}
        Jacobi only: the inputs of the first step come from the initial
        outputs ("exchange") or are 0 ("zero", as ``fmpy``'s SSP simulator).
    logging_on : bool
        Instantiate with ``loggingOn`` so that the FMUs' messages reach the
        logger callback (needed for the error reports).
    meta : dict, optional
        Copied into every result's ``meta``.
    max_steps : int
        Most communication steps of a run (default :data:`tpsmc.simulate.MAX_STEPS`),
        checked before anything is allocated (:func:`tpsmc.simulate.step_count`).

    Examples
    --------
    >>> with CoSimulation({"plant": "Plant.fmu", "ctrl": "Ctrl.fmu"},
    ...                   [("plant.x", "ctrl.x"), ("ctrl.u", "plant.u")],
    ...                   step=1e-3, record={"x": "plant.x", "u": "ctrl.u"}) as cs:
    ...     for kbar in (1.0, 2.0):
    ...         res = cs.run(stop_time=2.0, start_values={"ctrl.kbar": kbar})
    ...         print(res["x"][-1])                                   # doctest: +SKIP
    """

    def __init__(self, instances: Mapping[str, object], connections=(), *,
                 step: float | None = None, stop_time: float | None = None,
                 start_time: float = 0.0, algorithm: str = "gauss-seidel",
                 order: Iterable[str] | None = None, parameters: Mapping | None = None,
                 record=None, initial_inputs: str = "exchange", logging_on: bool = True,
                 meta: dict | None = None, max_steps: int = MAX_STEPS):
        from .archive import extract, read_model_description

        if algorithm not in _ALGORITHMS:
            raise ConfigurationError(f"algorithm = {algorithm!r} is not allowed; allowed: {list(_ALGORITHMS)}")
        if initial_inputs not in _INITIAL_INPUTS:
            raise ConfigurationError(
                f"initial_inputs = {initial_inputs!r} is not allowed; allowed: {list(_INITIAL_INPUTS)}")
        if not isinstance(instances, Mapping) or not instances:
            raise ConfigurationError(
                f"instances must be a non-empty mapping of name -> FMU path, got {instances!r}")
        self.algorithm = algorithm
        self.initial_inputs = initial_inputs
        self.default_step = None if step is None else self._check_step(step)
        self.default_stop_time = stop_time
        self.default_start_time = float(start_time)
        if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) \
                or max_steps < 1:
            raise ConfigurationError(f"max_steps must be an integer >= 1, got {max_steps!r}")
        self.max_steps = int(max_steps)
        self.meta = dict(meta or {})
        self._tmp = tempfile.mkdtemp(prefix="tpsmc_cosim_")
        self._instances: dict[str, _Instance] = {}
        self._closed = False
        self._runs = 0
        try:
            extracted: dict[Path, tuple] = {}
            for name, path in instances.items():
                if not isinstance(name, str) or not _NAME.match(name):
                    raise ConfigurationError(
                        f"instance name {name!r} is not allowed: use an identifier "
                        f"(letters, digits, '_'; no '.')")
                p = Path(path)
                if not p.exists():
                    raise ConfigurationError(f"FMU of instance {name!r} not found: {str(p)!r}")
                key = p.resolve()
                if key not in extracted:
                    md = read_model_description(p)
                    if md.fmiVersion.startswith("3."):
                        raise ConfigurationError(
                            f"FMU of instance {name!r} ({p}) is an FMI 3.0 FMU: FMI 3.0 is not "
                            f"supported by this master, which drives FMI 2.0 co-simulation FMUs "
                            f"through FMPy's FMU2Slave; build FMI 2.0 FMUs (the default) for "
                            f"it, or run the FMI 3.0 units in an FMI 3.0 host (FMPy's "
                            f"FMU3Slave, fmusim)")
                    if md.fmiVersion != "2.0" or md.coSimulation is None:
                        raise ConfigurationError(
                            f"FMU of instance {name!r} ({p}) must be an FMI 2.0 co-simulation FMU, "
                            f"got fmiVersion {md.fmiVersion!r}"
                            + ("" if md.coSimulation is not None else " without CoSimulation"))
                    if p.is_dir():
                        unzip = str(p)
                    else:
                        unzip = extract(p, Path(self._tmp) / f"{len(extracted)}_{p.stem}")
                    extracted[key] = (md, str(unzip))
                md, unzip = extracted[key]
                self._instances[name] = _Instance(name, p, md, unzip, logging_on)
            self.system = SystemVariables({n: i.variables for n, i in self._instances.items()})
            self.connections = self.system.check_connections(parse_connections(connections))
            self.order = self._check_order(order)
            self.parameters = dict(parameters or {})
            self.system.resolve_values(self.parameters)  # validate names and values now
            self.columns, self._record = self.system.check_record(record)
            self._build_schedule()
            for inst in self._instances.values():
                inst.instantiate()
        except BaseException:
            self.close()
            raise

    # -- validation --------------------------------------------------------------
    @staticmethod
    def _check_step(step) -> float:
        if isinstance(step, bool) or not isinstance(step, (int, float, np.floating)) \
                or not math.isfinite(step) or step <= 0.0:
            raise ConfigurationError(f"step must be a finite number > 0 s, got {step!r}")
        return float(step)

    def variable_names(self, causality: str | None = None) -> list[str]:
        """Every ``"instance.variable"`` name (optionally of one causality)."""
        return self.system.variable_names(causality)

    def variable(self, name: str):
        """``(instance name, fmpy ModelVariable)`` of ``"instance.variable"``
        (:meth:`SystemVariables.variable`)."""
        return self.system.variable(name)

    def _feedthrough_edges(self) -> list[tuple[str, str, Connection]]:
        edges = []
        for c in self.connections:
            si, sv = _split(c.source)
            di, _ = _split(c.destination)
            if self._instances[si].depends_on_inputs(sv):
                edges.append((si, di, c))
        return edges

    def _check_order(self, order) -> list[str]:
        names = list(self._instances)
        if order is not None:
            order = list(order)
            if sorted(order) != sorted(names):
                raise ConfigurationError(
                    f"order must name every instance exactly once; instances: {names}, got {order}")
            return order
        if self.algorithm == "jacobi":
            return names
        edges = self._feedthrough_edges()
        preds = {n: set() for n in names}
        for a, b, _ in edges:
            if a != b:
                preds[b].add(a)
        self_loops = [c for a, b, c in edges if a == b]
        has_ft = {n: any(self._instances[n].depends_on_inputs(o)
                         for o in self._instances[n].variables
                         if self._instances[n].variables[o].causality == "output") for n in names}
        out, remaining = [], list(names)
        while remaining:
            ready = [n for n in remaining if not (preds[n] - set(out))]
            if not ready or self_loops:
                loop = self_loops or [c for a, b, c in edges if a in remaining and b in remaining]
                raise ConfigurationError(
                    "algebraic loop through direct feedthrough: "
                    + "; ".join(str(c) for c in loop)
                    + ". Give `order` explicitly (a connection against the order is then delayed "
                      "by one step) or use algorithm='jacobi'")
            ready.sort(key=lambda n: (has_ft[n], names.index(n)))
            out.append(ready[0])
            remaining.remove(ready[0])
        return out

    # -- schedule ----------------------------------------------------------------
    def _build_schedule(self) -> None:
        pos = {n: i for i, n in enumerate(self.order)}
        # what every instance must read: connected sources and recorded variables
        reads: dict[str, dict[str, list]] = {n: {"Real": [], "Integer": [], "Boolean": []}
                                            for n in self._instances}
        for c in self.connections:
            si, sv = self.system.variable(c.source)
            lst = reads[si][_KIND[sv.type]]
            if sv not in lst:
                lst.append(sv)
        for _, inst, v in self._record:
            lst = reads[inst][_KIND[v.type]]
            if v not in lst:
                lst.append(v)
        self._plan = {}
        self.delayed_connections: list[Connection] = []
        for name in self.order:
            inst = self._instances[name]
            io = {k: _TypedIO([v.valueReference for v in vs], _CTYPES[k]) for k, vs in reads[name].items()}
            index = {(k, v.name): j for k, vs in reads[name].items() for j, v in enumerate(vs)}
            inst.read_vars = reads[name]
            inst.read_io = io
            inst.read_index = index
            all_read = [v for vs in reads[name].values() for v in vs]
            feed = any(inst.depends_on_inputs(v.name) for v in all_read)
            backward = False
            for c in self.connections:
                si, _ = _split(c.source)
                di, _ = _split(c.destination)
                if si == name and pos[di] <= pos[si]:
                    backward = True
            if self.algorithm == "jacobi":
                inst.read_in_exchange, inst.read_after_step = False, bool(all_read)
            else:
                inst.read_in_exchange = bool(all_read) and feed
                inst.read_after_step = bool(all_read) and (not feed or backward)
        # inputs: per instance and kind, destination vrs and (source buffer, index)
        for name in self.order:
            inst = self._instances[name]
            by_kind: dict[str, list] = {"Real": [], "Integer": [], "Boolean": []}
            for c in self.connections:
                di, dv_name = _split(c.destination)
                if di != name:
                    continue
                si, sv_name = _split(c.source)
                dv = inst.variables[dv_name]
                kind = _KIND[dv.type]
                src = self._instances[si]
                by_kind[kind].append((dv.valueReference, src.read_io[kind].buf,
                                      src.read_index[(kind, sv_name)]))
                if (self.algorithm == "jacobi" or pos[si] >= pos[name]) and \
                        src.depends_on_inputs(sv_name):
                    self.delayed_connections.append(c)
            inst.input_io = {}
            inst.input_map = {}
            for kind, items in by_kind.items():
                if items:
                    inst.input_io[kind] = _TypedIO([vr for vr, _, _ in items], _CTYPES[kind])
                    inst.input_map[kind] = [(j, buf, idx) for j, (_, buf, idx) in enumerate(items)]
        # recording: column -> (buffer, index)
        self._rec_map = []
        for col, inst_name, v in self._record:
            inst = self._instances[inst_name]
            kind = _KIND[v.type]
            self._rec_map.append((inst.read_io[kind].buf, inst.read_index[(kind, v.name)]))

    def schedule(self) -> list[str]:
        """Human-readable description of one communication step."""
        lines = [f"algorithm: {self.algorithm}; order: {' -> '.join(self.order)}"]
        for name in self.order:
            inst = self._instances[name]
            ins = [c.source + " -> " + c.destination for c in self.connections
                   if _split(c.destination)[0] == name]
            what = []
            if ins:
                what.append("set " + ", ".join(ins))
            if inst.read_in_exchange:
                what.append("read outputs")
            lines.append(f"  exchange {name}: " + ("; ".join(what) or "-"))
        for name in self.order:
            inst = self._instances[name]
            lines.append(f"  doStep {name}" + ("; read outputs" if inst.read_after_step else ""))
        if self.delayed_connections:
            lines.append("  delayed by one step: " + ", ".join(map(str, self.delayed_connections)))
        return lines

    # -- hot path ----------------------------------------------------------------
    # Every FMI call of the stepping loop is one precomputed tuple
    # (pairs, inst, fn, component, vr array, n, value buffer, call name): pairs is
    # None for a read (fmi2Get*) and the (j, source buffer, index) list that fills
    # the buffer for a write (fmi2Set*).  The raw ctypes functions of FMPy are
    # called directly; no Python object is allocated per step but the floats.
    @staticmethod
    def _set_ops(inst: _Instance) -> list:
        fns = {"Real": inst.f_set_real, "Integer": inst.f_set_int, "Boolean": inst.f_set_bool}
        return [(inst.input_map[kind], inst, fns[kind], inst.component, io.vr, io.n, io.buf,
                 f"fmi2Set{kind}") for kind, io in inst.input_io.items()]

    @staticmethod
    def _read_ops(inst: _Instance) -> list:
        fns = {"Real": inst.f_get_real, "Integer": inst.f_get_int, "Boolean": inst.f_get_bool}
        return [(None, inst, fns[kind], inst.component, io.vr, io.n, io.buf, f"fmi2Get{kind}")
                for kind, io in inst.read_io.items() if io.n]

    @staticmethod
    def _execute(ops, t: float) -> None:
        for pairs, inst, fn, comp, vr, n, buf, call in ops:
            if pairs is not None:
                for j, src, idx in pairs:
                    buf[j] = src[idx]
            s = fn(comp, vr, n, buf)
            if s > 1:
                raise inst.fail(call, s, t)

    @staticmethod
    def _zero(ops, t: float) -> None:
        for pairs, inst, fn, comp, vr, n, buf, call in ops:
            for j in range(n):
                buf[j] = 0
            s = fn(comp, vr, n, buf)
            if s > 1:
                raise inst.fail(call, s, t)

    # -- runs --------------------------------------------------------------------
    def run(self, *, stop_time: float | None = None, step: float | None = None,
            start_time: float | None = None, start_values: Mapping | None = None,
            on_error: str = "raise") -> SimulationResult:
        """Simulate from ``start_time`` to ``stop_time`` with communication step ``step``.

        Parameters
        ----------
        stop_time, step, start_time : float, optional
            Default: the constructor's values.  ``stop_time - start_time`` must
            be a whole number of steps; ``t_k = start_time + k * step``.
        start_values : mapping, optional
            ``{"instance.variable": value}`` for this run (over the
            constructor's ``parameters``).
        on_error : {"raise", "return"}
            On an FMI failure raise :class:`FMUCallError` (the partial result
            is ``error.result``) or return the partial result.

        Returns
        -------
        SimulationResult
            ``table`` with the columns :attr:`columns` (``time`` first), one
            row per communication point; ``success`` False and ``message`` the
            error when the run stopped early (the table then holds only the
            rows before the failure).
        """
        if self._closed:
            raise CoSimulationError("this CoSimulation is closed")
        if on_error not in _ON_ERROR:
            raise ConfigurationError(f"on_error = {on_error!r} is not allowed; allowed: {list(_ON_ERROR)}")
        h = self.default_step if step is None else self._check_step(step)
        if h is None:
            raise ConfigurationError("step is required (no default step was given)")
        t0 = self.default_start_time if start_time is None else start_time
        stop = self.default_stop_time if stop_time is None else stop_time
        if stop is None:
            raise ConfigurationError("stop_time is required (no default stop time was given)")
        n_steps = step_count(stop, h, start_time=t0, max_steps=self.max_steps,
                             error=ConfigurationError,
                             how_to_raise="CoSimulation(..., max_steps=N) (closed_loop passes "
                                          "the scenario's max_steps)")
        t0 = float(t0)
        values = dict(self.parameters)
        values.update(start_values or {})
        resolved = self.system.resolve_values(values)

        if self._runs:
            for inst in self._instances.values():
                inst.reset()
        for inst in self._instances.values():
            inst.messages.clear()
        self._runs += 1
        insts = [self._instances[n] for n in self.order]
        ncol = len(self.columns)
        data = np.full((n_steps + 1, ncol), np.nan)
        rec = self._rec_map
        rows = 0
        t = t0
        error: FMUCallError | None = None
        started = _time.perf_counter()
        try:
            for inst in insts:
                inst.call("fmi2SetupExperiment", t0, inst.fmu.setupExperiment, None, t0, float(stop))
                for v, value in resolved.get(inst.name, []):
                    self._set_start(inst, v, value, t0)
                inst.call("fmi2EnterInitializationMode", t0, inst.fmu.enterInitializationMode)
                inst.state = "initialized"
            for inst in insts:
                inst.call("fmi2ExitInitializationMode", t0, inst.fmu.exitInitializationMode)
            execute = self._execute
            execute([op for inst in insts for op in self._read_ops(inst)], t0)
            steps = [(inst, inst.f_do_step, inst.component) for inst in insts]
            gs = self.algorithm == "gauss-seidel"
            if gs:
                before = [op for inst in insts for op in
                          self._set_ops(inst) + (self._read_ops(inst) if inst.read_in_exchange else [])]
                after = [op for inst in insts if inst.read_after_step for op in self._read_ops(inst)]
            else:
                before = [op for inst in insts for op in self._set_ops(inst)]
                after = [op for inst in insts for op in self._read_ops(inst)]
            flat = data.reshape(-1)  # row k, column j at flat[k * ncol + j]
            rec_items = [(j, buf, idx) for j, (buf, idx) in enumerate(rec, 1)]
            for k in range(n_steps + 1):
                t = t0 + k * h
                if gs:
                    execute(before, t)
                base = k * ncol
                flat[base] = t
                for j, buf, idx in rec_items:
                    flat[base + j] = buf[idx]
                rows = k + 1
                if k == n_steps:
                    break
                if not gs:
                    if k == 0 and self.initial_inputs == "zero":
                        self._zero(before, t)
                    else:
                        execute(before, t)
                for inst, do_step, comp in steps:
                    s = do_step(comp, t, h, 1)
                    if s > 1:
                        raise inst.fail("fmi2DoStep", s, t, f"step size {h!r} s")
                execute(after, t + h)
        except FMUCallError as exc:
            error = exc
        finally:
            for inst in insts:
                inst.terminate()
        elapsed = _time.perf_counter() - started
        table = np.empty(rows, dtype=[(c, float) for c in self.columns])
        for j, c in enumerate(self.columns):
            table[c] = data[:rows, j]
        meta = dict(self.meta)
        meta.update({"h": h, "stop_time": float(stop), "t0": t0, "n_steps": n_steps,
                     "algorithm": self.algorithm, "order": list(self.order),
                     "engine": "master", "run": self._runs})
        if error is None:
            return SimulationResult(table, True, 0, "finished", None, elapsed, meta)
        meta["failed_at"] = error.time
        res = SimulationResult(table, False, -1, str(error), error, elapsed, meta)
        error.result = res
        if on_error == "raise":
            raise error
        return res

    def _set_start(self, inst: _Instance, v, value, t0: float) -> None:
        from fmpy.fmi1 import FMICallException
        vr = [v.valueReference]
        kind = "String" if v.type == "String" else _KIND[v.type]
        fn = {"Real": inst.fmu.setReal, "Integer": inst.fmu.setInteger,
              "Boolean": inst.fmu.setBoolean, "String": inst.fmu.setString}[kind]
        try:
            fn(vr, [value])
        except FMICallException as exc:
            raise inst.fail(f"fmi2Set{kind}", exc.status, t0, f"start value {v.name} = {value!r}") from None

    # -- lifecycle ---------------------------------------------------------------
    @property
    def instance_names(self) -> list[str]:
        return list(self._instances)

    def messages(self, instance: str) -> list[str]:
        """The messages ``instance`` logged in the last run."""
        if instance not in self._instances:
            raise UnknownVariableError(f"unknown instance {instance!r}; instances: {list(self._instances)}")
        return list(self._instances[instance].messages)

    def close(self) -> None:
        """Terminate and free every instance and remove the extracted FMUs (idempotent)."""
        if getattr(self, "_closed", True) and not getattr(self, "_instances", None):
            return
        for inst in getattr(self, "_instances", {}).values():
            inst.free()
        self._instances = {}
        self._closed = True
        tmp = getattr(self, "_tmp", None)
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)

    def __enter__(self) -> "CoSimulation":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):  # pragma: no cover - best effort for forgotten objects
        try:
            self.close()
        except Exception:
            pass


def simulate_fmus(instances, connections=(), *, stop_time: float, step: float, **kwargs) -> SimulationResult:
    """One run of :class:`CoSimulation` (instantiate, run, free): ``run()``'s result."""
    on_error = kwargs.pop("on_error", "raise")
    start_values = kwargs.pop("start_values", None)
    with CoSimulation(instances, connections, step=step, stop_time=stop_time, **kwargs) as cs:
        return cs.run(start_values=start_values, on_error=on_error)
