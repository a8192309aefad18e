"""A fixed-step co-simulation master over FMPy's ``FMU2Slave`` and ``FMU3Slave``.

:class:`CoSimulation` connects any set of FMI 2.0 and FMI 3.0 co-simulation
FMUs, runs them with a fixed communication step and records chosen variables
into a result table.  It is generic: nothing in it knows the controller and
plant of this project; :func:`tpsmc.closed_loop.closed_loop` is the thin layer
that wires those two.

FMI versions
------------
One master; what differs per version is a small adapter (:class:`_Fmi2`,
:class:`_Fmi3`: instantiation and logger, the experiment setup, the raw get,
set and doStep functions).  An FMI 3.0 array variable is seen element by
element under its FMI 2.0 structured names (``x[1]``, ``K[1,2]``, 1-based,
row-major), so connections, start values and records are named as for the FMI
2.0 units; the master reads and writes each array whole (FMI 3.0 has no element
access), and the elements of a partly connected input array keep their start
values.  FMI 3.0 units must not need Event Mode or intermediate updates.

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
from ctypes import (byref, c_bool, c_double, c_float, c_int, c_int8, c_int16, c_int32, c_int64,
                    c_uint, c_uint8, c_uint16, c_uint32, c_uint64)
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

#: Names of the FMI status codes (FMI 2.0; FMI 3.0 has the first five).
STATUS_NAMES = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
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


class _Element:
    """One scalar of an FMI 3.0 variable, as the master sees it: a scalar variable, or
    an element of an array variable named in FMI structured notation (``K[1,2]``, 1-based,
    row-major), so that the names are those of the FMI 2.0 units.

    It has the attributes of FMPy's ``ModelVariable`` that the master and
    :class:`SystemVariables` read (``name``, ``type``, ``causality``, ...) and
    ``offset``: its position in the array (0 for a scalar).  ``type`` is the FMI 3.0
    type (``Float64``, ``Int32``, ...; an Enumeration is read as its Int64).
    """

    __slots__ = ("name", "type", "causality", "variability", "initial", "valueReference",
                 "min", "max", "unit", "description", "declaredType", "start", "offset",
                 "size", "variable")

    def __init__(self, name, v, offset, size, start):
        self.name = name
        self.type = "Int64" if v.type == "Enumeration" else v.type
        self.causality = v.causality
        self.variability = v.variability
        self.initial = v.initial
        self.valueReference = v.valueReference
        self.min, self.max = v.min, v.max
        self.unit = getattr(v, "unit", None)
        self.description = v.description
        self.declaredType = v.declaredType
        self.start = start
        self.offset = offset
        self.size = size
        self.variable = v

    def __repr__(self):
        return f"<FMI 3.0 {self.type} {self.name} (value reference {self.valueReference})>"


def _fmi3_elements(md, where: str) -> dict:
    """``{name: _Element}`` of every scalar of an FMI 3.0 model description."""
    by_vr = {v.valueReference: v for v in md.modelVariables}
    out = {}
    for v in md.modelVariables:
        shape = []
        for d in v.dimensions or ():
            size = d.start
            if size is None and d.valueReference is not None:  # a structural parameter
                sp = by_vr.get(d.valueReference)
                size = None if sp is None else sp.start
            try:
                size = int(size)
            except (TypeError, ValueError):
                raise ConfigurationError(
                    f"{where}: the size of array {v.name!r} is not a fixed number ({size!r}); "
                    f"arrays sized in Configuration Mode are not supported") from None
            shape.append(size)
        starts = v.start.split() if isinstance(v.start, str) else \
            ([] if v.start is None else [str(s) for s in np.ravel(v.start)])
        if not shape:
            out[v.name] = _Element(v.name, v, 0, 1, starts[0] if starts else None)
            continue
        size = math.prod(shape)
        if starts and len(starts) != size:
            raise ConfigurationError(f"{where}: array {v.name!r} of {size} elements has "
                                     f"{len(starts)} start values")
        for k, index in enumerate(itertools.product(*(range(1, s + 1) for s in shape))):
            name = f"{v.name}[{','.join(map(str, index))}]"
            out[name] = _Element(name, v, k, size, starts[k] if starts else None)
    return out


_FMI3_CTYPES = {"Float64": c_double, "Float32": c_float, "Int8": c_int8, "UInt8": c_uint8,
                "Int16": c_int16, "UInt16": c_uint16, "Int32": c_int32, "UInt32": c_uint32,
                "Int64": c_int64, "UInt64": c_uint64, "Boolean": c_bool}


class _Fmi2:
    """FMI 2.0 through FMPy's ``FMU2Slave``: the per-version part of the master."""

    version = "2.0"
    ctypes = {"Real": c_double, "Integer": c_int, "Boolean": c_int}

    @staticmethod
    def variables(md, where):
        return {v.name: v for v in md.modelVariables}

    @staticmethod
    def io_type(v) -> str:
        """The FMI type whose get/set functions carry ``v`` (the buffer's type)."""
        return _KIND[v.type]

    @staticmethod
    def instantiate(inst):
        from fmpy import calloc, free
        from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE,
                               fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions)

        cb = fmi2CallbackFunctions()
        cb.logger = _dispatcher()
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        inst.env_id = _register(inst)
        cb.componentEnvironment = inst.env_id
        try:
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(byref(cb))
        except Exception:  # pragma: no cover - the proxy only formats variadic messages
            pass
        inst._callbacks = cb
        fmu = inst.load(FMU2Slave)
        inst.guard("fmi2Instantiate", fmu, lambda: fmu.instantiate(callbacks=cb,
                                                                    loggingOn=inst.logging_on))
        return fmu, ()

    @staticmethod
    def functions(dll, io_type):
        return (getattr(dll, f"fmi2Get{io_type}"), getattr(dll, f"fmi2Set{io_type}"),
                f"fmi2Get{io_type}", f"fmi2Set{io_type}")

    @staticmethod
    def do_step(dll):
        return dll.fmi2DoStep, "fmi2DoStep"

    @staticmethod
    def setup(inst, t0, stop):
        inst.call("fmi2SetupExperiment", t0, inst.fmu.setupExperiment, None, t0, stop)

    @staticmethod
    def enter_initialization(inst, t0, stop):
        inst.call("fmi2EnterInitializationMode", t0, inst.fmu.enterInitializationMode)

    @staticmethod
    def exit_initialization(inst, t0):
        inst.call("fmi2ExitInitializationMode", t0, inst.fmu.exitInitializationMode)

    @staticmethod
    def set_values(inst, pairs, t0):
        """Start values ``[(variable, value)]`` before initialization."""
        from fmpy.fmi1 import FMICallException
        for v, value in pairs:
            kind = "String" if v.type == "String" else _KIND[v.type]
            fn = {"Real": inst.fmu.setReal, "Integer": inst.fmu.setInteger,
                  "Boolean": inst.fmu.setBoolean, "String": inst.fmu.setString}[kind]
            try:
                fn([v.valueReference], [value])
            except FMICallException as exc:
                raise inst.fail(f"fmi2Set{kind}", exc.status, t0,
                                f"start value {v.name} = {value!r}") from None


class _Fmi3:
    """FMI 3.0 through FMPy's ``FMU3Slave``: the per-version part of the master.

    Arrays are exposed element by element (:class:`_Element`); an array is read
    and written as a whole (FMI 3.0 has no element access), the elements of a
    partly connected input array that no connection feeds keep their start values
    (or the run's start values).  ``fmi3EnterInitializationMode`` takes the start
    and stop time (FMI 2.0's ``fmi2SetupExperiment``); the log callback gets plain
    messages, so each instance has its own.
    """

    version = "3.0"
    ctypes = _FMI3_CTYPES

    @staticmethod
    def variables(md, where):
        return _fmi3_elements(md, where)

    @staticmethod
    def io_type(v) -> str:
        return v.type

    @staticmethod
    def instantiate(inst):
        from fmpy.fmi3 import FMU3Slave

        def log_message(env, status, category, message):
            try:
                inst.log(status, category.decode("utf-8", "replace") if category else "",
                         message.decode("utf-8", "replace") if message else "")
            except Exception:  # noqa: BLE001 - never let an exception cross the C boundary
                pass

        fmu = inst.load(FMU3Slave)
        inst.guard("fmi3InstantiateCoSimulation", fmu,
                   lambda: fmu.instantiate(loggingOn=inst.logging_on, logMessage=log_message))
        flags = (c_bool(), c_bool(), c_bool(), c_double())  # event, terminate, early, last time
        inst.step_flags = flags
        return fmu, (True,) + tuple(byref(f) for f in flags)

    @staticmethod
    def functions(dll, io_type):
        return (getattr(dll, f"fmi3Get{io_type}"), getattr(dll, f"fmi3Set{io_type}"),
                f"fmi3Get{io_type}", f"fmi3Set{io_type}")

    @staticmethod
    def do_step(dll):
        return dll.fmi3DoStep, "fmi3DoStep"

    @staticmethod
    def setup(inst, t0, stop):
        pass  # FMI 3.0 takes the experiment in fmi3EnterInitializationMode

    @staticmethod
    def enter_initialization(inst, t0, stop):
        inst.call("fmi3EnterInitializationMode", t0, inst.fmu.enterInitializationMode,
                  None, t0, stop)

    @staticmethod
    def exit_initialization(inst, t0):
        inst.call("fmi3ExitInitializationMode", t0, inst.fmu.exitInitializationMode)

    @staticmethod
    def set_values(inst, pairs, t0):
        """Start values ``[(element, value)]``: each array written once, whole, its other
        elements at their start values."""
        from fmpy.fmi1 import FMICallException
        arrays: dict[int, tuple] = {}
        for e, value in pairs:
            if e.valueReference not in arrays:
                arrays[e.valueReference] = (e, inst.start_array(e.valueReference))
            arrays[e.valueReference][1][e.offset] = value
        for vr, (e, values) in arrays.items():
            fn = getattr(inst.fmu, f"set{e.type}")
            try:
                fn([vr], values)
            except FMICallException as exc:
                raise inst.fail(f"fmi3Set{e.type}", exc.status, t0,
                                f"start value of {e.variable.name} = {values!r}") from None


_APIS = {"2.0": _Fmi2, "3.0": _Fmi3}


class _Instance:
    """One FMU instance: model description, FMPy slave (through the per-version
    :class:`_Fmi2` / :class:`_Fmi3`), logger, buffers."""

    def __init__(self, name: str, path: Path, md, unzip_dir: str, logging_on: bool):
        self.name = name
        self.path = path
        self.md = md
        self.api = _APIS["3.0" if md.fmiVersion.startswith("3.") else "2.0"]
        self.unzip_dir = unzip_dir
        self.logging_on = logging_on
        self.variables = self.api.variables(md, f"FMU of instance {name!r} ({path})")
        # PythonFMU units release their slave on fmi2Fatal (see free())
        self.pythonfmu = (Path(unzip_dir) / "resources" / "slavemodule.txt").is_file()
        self.inputs = [n for n, v in self.variables.items() if v.causality == "input"]
        self.messages: deque[str] = deque(maxlen=_MAX_MESSAGES)
        self.fmu = None
        self.component = None
        self.step_args = ()
        self.state = "none"      # none, instantiated, initialized, terminated, error, fatal
        self._deps = {}
        input_names = set(self.inputs)
        elements: dict[str, list[str]] = {}
        for n, v in self.variables.items():
            elements.setdefault(getattr(v, "variable", v).name, []).append(n)
        for unknown in md.outputs:
            deps = unknown.dependencies
            dep_names = set(input_names) if deps is None else \
                {e for d in deps for e in elements.get(d.name, ()) if e in input_names}
            for e in elements.get(unknown.variable.name, ()):
                self._deps[e] = dep_names

    def start_array(self, vr: int) -> list:
        """The start values of the (FMI 3.0) variable ``vr``, element by element, as the
        Python values of its type."""
        from .fmu_variables import check_value
        out = []
        for e in self.variables.values():
            if e.valueReference == vr:
                out.append(None if e.start is None else check_value(e.name, e.type, e.start))
        return out

    # -- model structure -------------------------------------------------------
    def depends_on_inputs(self, var_name: str) -> bool:
        """True if reading ``var_name`` may change when an input is set."""
        v = self.variables[var_name]
        if v.causality == "output":
            return bool(self._deps.get(var_name, set(self.inputs)))
        if v.causality in ("input", "local"):
            return bool(self.inputs) if v.causality == "local" else True
        return False

    def io_type(self, v) -> str:
        return self.api.io_type(v)

    # -- FMI -------------------------------------------------------------------
    def log(self, status: int, category: str, message: str) -> None:
        text = f"[{_status_text(status)}] {category + ': ' if category else ''}{message}"
        self.messages.append(text)
        if status >= 1:
            _log.debug("FMU %s: %s", self.name, text)

    def load(self, slave_class):
        """FMPy's slave object (loads the shared library)."""
        try:
            return slave_class(guid=self.md.guid, unzipDirectory=self.unzip_dir,
                               modelIdentifier=self.md.coSimulation.modelIdentifier,
                               instanceName=self.name)
        except Exception as exc:
            raise FMUCallError(self.name, math.nan, "load shared library", -1, self.messages,
                               str(exc)) from exc

    def guard(self, call: str, fmu, fn) -> None:
        """Instantiate through ``fn``; on failure unload the library and raise."""
        try:
            fn()
        except Exception as exc:
            try:
                fmu.freeLibrary()
            except Exception:
                pass
            raise FMUCallError(self.name, math.nan, call, -1, self.messages, str(exc)) from exc

    def instantiate(self) -> None:
        fmu, self.step_args = self.api.instantiate(self)
        self.fmu = fmu
        self.component = fmu.component
        self.dll = fmu.dll
        self.f_do_step, self.do_step_name = self.api.do_step(fmu.dll)
        self.state = "instantiated"

    def functions(self, io_type: str):
        """``(get, set, get name, set name)``: the raw FMI functions of ``io_type``."""
        return self.api.functions(self.dll, io_type)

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
        """fmi2Terminate / fmi3Terminate unless the instance is not running or failed
        fatally."""
        if self.state in ("initialized", "error"):
            try:
                self.fmu.terminate()
                self.state = "terminated"
            except Exception:
                self.state = "fatal"

    def free(self) -> None:
        """fmi2FreeInstance / fmi3FreeInstance and unload the library (terminating first if
        needed).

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
    """Value references and a value buffer for one FMI type of one instance.

    ``n`` value references; ``nvalues`` values (FMI 3.0 arrays: the sum of their
    sizes; FMI 2.0: ``n``, and the raw calls take no ``nValues``).
    """

    __slots__ = ("vr", "n", "nvalues", "buf", "fmi3")

    def __init__(self, vrs: list[int], ctype, sizes=None):
        self.n = len(vrs)
        self.fmi3 = sizes is not None
        self.nvalues = self.n if sizes is None else int(sum(sizes))
        self.vr = (c_uint * max(1, self.n))(*vrs)
        self.buf = (ctype * max(1, self.nvalues))()

    def args(self, component) -> tuple:
        """The raw get/set call's arguments."""
        return (component, self.vr, self.n, self.buf) + ((self.nvalues,) if self.fmi3 else ())

    @classmethod
    def of(cls, inst, io_type: str, variables) -> tuple["_TypedIO", dict]:
        """The buffer that carries ``variables`` (of one ``io_type``) of ``inst``, and
        ``{variable name: position in the buffer}``.  FMI 3.0: every array that holds one
        of them, whole."""
        ctype = inst.api.ctypes[io_type]
        if inst.api is _Fmi2:
            return cls([v.valueReference for v in variables], ctype), \
                {v.name: j for j, v in enumerate(variables)}
        base, vrs, sizes = {}, [], []
        for v in variables:
            if v.valueReference not in base:
                base[v.valueReference] = sum(sizes)
                vrs.append(v.valueReference)
                sizes.append(v.size)
        return cls(vrs, ctype, sizes), \
            {v.name: base[v.valueReference] + v.offset for v in variables}


#: FMI types -> the kind a connection matches on (both ends of a kind).
_KIND = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer", "Boolean": "Boolean",
         "Float64": "Real", "Float32": "Real", "Int8": "Integer", "UInt8": "Integer",
         "Int16": "Integer", "UInt16": "Integer", "Int32": "Integer", "UInt32": "Integer",
         "Int64": "Integer", "UInt64": "Integer"}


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
    """Fixed-step co-simulation of connected FMI 2.0 and FMI 3.0 co-simulation FMUs.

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
                if not isinstance(name, str) or not _NAME.fullmatch(name):
                    raise ConfigurationError(
                        f"instance name {name!r} is not allowed: use an identifier "
                        f"(letters, digits, '_'; no '.')")
                p = Path(path)
                if not p.exists():
                    raise ConfigurationError(f"FMU of instance {name!r} not found: {str(p)!r}")
                key = p.resolve()
                if key not in extracted:
                    md = read_model_description(p)
                    if not (md.fmiVersion == "2.0" or md.fmiVersion.startswith("3.")) \
                            or md.coSimulation is None:
                        raise ConfigurationError(
                            f"FMU of instance {name!r} ({p}) must be an FMI 2.0 or 3.0 "
                            f"co-simulation FMU, got fmiVersion {md.fmiVersion!r}"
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
        # what every instance must read: connected sources and recorded variables, by the
        # FMI type of their get function (FMI 2.0: Real, Integer, Boolean; FMI 3.0: Float64 ...)
        reads: dict[str, dict[str, list]] = {n: {} for n in self._instances}
        for c in self.connections:
            si, sv = self.system.variable(c.source)
            lst = reads[si].setdefault(self._instances[si].io_type(sv), [])
            if sv not in lst:
                lst.append(sv)
        for _, inst, v in self._record:
            lst = reads[inst].setdefault(self._instances[inst].io_type(v), [])
            if v not in lst:
                lst.append(v)
        self._plan = {}
        self.delayed_connections: list[Connection] = []
        for name in self.order:
            inst = self._instances[name]
            inst.read_io, inst.read_index = {}, {}
            for io_type, vs in reads[name].items():
                io, index = _TypedIO.of(inst, io_type, vs)
                inst.read_io[io_type] = io
                inst.read_index.update(index)
            inst.read_vars = reads[name]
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
        # inputs: per instance and FMI type, the destinations and (source buffer, index);
        # an FMI 3.0 input array is written whole: its elements without a connection are
        # "fill" positions, set once per run (start values)
        for name in self.order:
            inst = self._instances[name]
            by_type: dict[str, list] = {}
            for c in self.connections:
                di, dv_name = _split(c.destination)
                if di != name:
                    continue
                si, sv_name = _split(c.source)
                dv = inst.variables[dv_name]
                src = self._instances[si]
                sv = src.variables[sv_name]
                by_type.setdefault(inst.io_type(dv), []).append(
                    (dv, src.read_io[src.io_type(sv)].buf, src.read_index[sv_name]))
                if (self.algorithm == "jacobi" or pos[si] >= pos[name]) and \
                        src.depends_on_inputs(sv_name):
                    self.delayed_connections.append(c)
            inst.input_io, inst.input_map, inst.input_fill = {}, {}, {}
            for io_type, items in by_type.items():
                targets = [dv for dv, _, _ in items]
                if inst.api is _Fmi3:  # every element of the arrays concerned
                    vrs = {dv.valueReference for dv in targets}
                    covered = [e for e in inst.variables.values() if e.valueReference in vrs]
                else:
                    covered = targets
                io, index = _TypedIO.of(inst, io_type, covered)
                inst.input_io[io_type] = io
                inst.input_map[io_type] = [(index[dv.name], buf, idx) for dv, buf, idx in items]
                fed = {dv.name for dv in targets}
                inst.input_fill[io_type] = [(index[e.name], e) for e in covered
                                            if e.name not in fed]
        # recording: column -> (buffer, index)
        self._rec_map = []
        for col, inst_name, v in self._record:
            inst = self._instances[inst_name]
            self._rec_map.append((inst.read_io[inst.io_type(v)].buf, inst.read_index[v.name]))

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
    # (pairs, inst, fn, args, value buffer, call name): pairs is None for a read
    # (fmi2Get* / fmi3Get*) and the (j, source buffer, index) list that fills the
    # buffer for a write (fmi2Set* / fmi3Set*); args are the raw call's arguments.
    # The raw ctypes functions of FMPy are called directly; no Python object is
    # allocated per step but the floats.
    @staticmethod
    def _set_ops(inst: _Instance) -> list:
        return [(inst.input_map[t], inst, inst.functions(t)[1], io.args(inst.component), io.buf,
                 inst.functions(t)[3]) for t, io in inst.input_io.items()]

    @staticmethod
    def _read_ops(inst: _Instance) -> list:
        return [(None, inst, inst.functions(t)[0], io.args(inst.component), io.buf,
                 inst.functions(t)[2]) for t, io in inst.read_io.items() if io.n]

    @staticmethod
    def _execute(ops, t: float) -> None:
        for pairs, inst, fn, args, buf, call in ops:
            if pairs is not None:
                for j, src, idx in pairs:
                    buf[j] = src[idx]
            s = fn(*args)
            if s > 1:
                raise inst.fail(call, s, t)

    @staticmethod
    def _zero(ops, t: float) -> None:
        for pairs, inst, fn, args, buf, call in ops:
            for j, _, _ in pairs:
                buf[j] = 0
            s = fn(*args)
            if s > 1:
                raise inst.fail(call, s, t)

    @staticmethod
    def _fill_inputs(inst: _Instance, values: dict) -> None:
        """The unconnected elements of an FMI 3.0 input array: this run's start value,
        else the model description's."""
        from .fmu_variables import check_value
        for io_type, fill in inst.input_fill.items():
            buf = inst.input_io[io_type].buf
            for j, e in fill:
                if e.name in values:
                    buf[j] = values[e.name]
                elif e.start is not None:
                    buf[j] = check_value(e.name, e.type, e.start)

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
                inst.api.setup(inst, t0, float(stop))
                inst.api.set_values(inst, resolved.get(inst.name, []), t0)
                self._fill_inputs(inst, {v.name: value for v, value in
                                         resolved.get(inst.name, [])})
                inst.api.enter_initialization(inst, t0, float(stop))
                inst.state = "initialized"
            for inst in insts:
                inst.api.exit_initialization(inst, t0)
            execute = self._execute
            execute([op for inst in insts for op in self._read_ops(inst)], t0)
            steps = [(inst, inst.f_do_step, inst.component, inst.step_args) for inst in insts]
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
                for inst, do_step, comp, extra in steps:
                    s = do_step(comp, t, h, *extra) if extra else do_step(comp, t, h, 1)
                    if s > 1:
                        raise inst.fail(inst.do_step_name, s, t, f"step size {h!r} s")
                    if extra and inst.step_flags[1].value:
                        raise inst.fail(inst.do_step_name, s, t, "the FMU asked to terminate "
                                        "the simulation (terminateSimulation)")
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
