"""The FMI side of the master: FMU instances through FMPy, per FMI version.

:class:`FMUInstance` is one instance of a co-simulation FMU: its model description
and variables, FMPy's slave object, the logger that collects its messages, the raw
get, set and doStep functions and the instance's lifecycle (instantiate, reset,
terminate, free).  What differs between FMI 2.0 and FMI 3.0 is a small adapter,
:class:`Fmi2Api` or :class:`Fmi3Api` (instantiation and logger, the experiment
setup, the raw functions, start values).  An FMI 3.0 array variable is seen element
by element (:class:`Fmi3Element`) under its FMI 2.0 structured names (``x[1]``,
``K[1,2]``, 1-based, row-major); :class:`TypedIO` holds the value references and the
buffer of one FMI type of one instance, whole arrays for FMI 3.0.  The errors of
the co-simulation layer are defined here (the master re-exports them).

The master (:mod:`tpsmc.cosim.master`) is written over these names only.
"""

from __future__ import annotations

import itertools
import logging
import math
import weakref
from collections import deque
from ctypes import (byref, c_bool, c_double, c_float, c_int, c_int8, c_int16, c_int32, c_int64,
                    c_uint, c_uint8, c_uint16, c_uint32, c_uint64)
from pathlib import Path
from typing import TYPE_CHECKING, Iterable

import numpy as np

from ..runtime.errors import TPSMCError

if TYPE_CHECKING:
    from ..result import SimulationResult

__all__ = [
    "CoSimulationError", "ConfigurationError", "UnknownVariableError", "FMUCallError",
    "STATUS_NAMES", "status_text", "CONNECTION_KIND", "Fmi3Element", "fmi3_elements",
    "Fmi2Api", "Fmi3Api", "FMUInstance", "TypedIO",
]

_log = logging.getLogger(__name__)

#: Names of the FMI status codes (FMI 2.0; FMI 3.0 has the first five).
STATUS_NAMES = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
#: Messages an instance keeps (the last ones).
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


def status_text(status: int) -> str:
    return STATUS_NAMES[status] if 0 <= status < len(STATUS_NAMES) else str(status)


#: FMI types -> the kind a connection matches on (both ends of a kind).
CONNECTION_KIND = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer", "Boolean": "Boolean",
         "Float64": "Real", "Float32": "Real", "Int8": "Integer", "UInt8": "Integer",
         "Int16": "Integer", "UInt16": "Integer", "Int32": "Integer", "UInt32": "Integer",
         "Int64": "Integer", "UInt64": "Integer"}


# FMPy's native logger proxy (it formats the variadic message) keeps ONE Python
# target per process, so every instance shares one dispatcher; the instance is
# found from the componentEnvironment pointer, a per-instance id.  Messages of
# FMUs this module did not instantiate go to FMPy's default printer.
_LOG_TARGETS: dict[int, "weakref.ref"] = {}
_NEXT_ID = itertools.count(1)
_DISPATCH = None
_LEAKED: list = []  # PythonFMU instances dropped after fmi2Fatal (see FMUInstance.free)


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


class Fmi3Element:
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


def fmi3_elements(md, where: str) -> dict:
    """``{name: Fmi3Element}`` of every scalar of an FMI 3.0 model description."""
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
            out[v.name] = Fmi3Element(v.name, v, 0, 1, starts[0] if starts else None)
            continue
        size = math.prod(shape)
        if starts and len(starts) != size:
            raise ConfigurationError(f"{where}: array {v.name!r} of {size} elements has "
                                     f"{len(starts)} start values")
        for k, index in enumerate(itertools.product(*(range(1, s + 1) for s in shape))):
            name = f"{v.name}[{','.join(map(str, index))}]"
            out[name] = Fmi3Element(name, v, k, size, starts[k] if starts else None)
    return out


_FMI3_CTYPES = {"Float64": c_double, "Float32": c_float, "Int8": c_int8, "UInt8": c_uint8,
                "Int16": c_int16, "UInt16": c_uint16, "Int32": c_int32, "UInt32": c_uint32,
                "Int64": c_int64, "UInt64": c_uint64, "Boolean": c_bool}


def _stop_time(stop):
    """The stop time an FMU is given: None (not defined) for an open end (``inf``: a probe
    that evaluates the right-hand side at points, no run)."""
    return stop if stop is not None and math.isfinite(stop) else None


class Fmi2Api:
    """FMI 2.0 through FMPy's ``FMU2Slave``: the per-version part of the master."""

    version = "2.0"
    ctypes = {"Real": c_double, "Integer": c_int, "Boolean": c_int}

    @staticmethod
    def variables(md, where):
        return {v.name: v for v in md.modelVariables}

    @staticmethod
    def io_type(v) -> str:
        """The FMI type whose get/set functions carry ``v`` (the buffer's type)."""
        return CONNECTION_KIND[v.type]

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
        inst.call("fmi2SetupExperiment", t0, inst.fmu.setupExperiment, None, t0,
                  _stop_time(stop))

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
            kind = "String" if v.type == "String" else CONNECTION_KIND[v.type]
            fn = {"Real": inst.fmu.setReal, "Integer": inst.fmu.setInteger,
                  "Boolean": inst.fmu.setBoolean, "String": inst.fmu.setString}[kind]
            try:
                fn([v.valueReference], [value])
            except FMICallException as exc:
                raise inst.fail(f"fmi2Set{kind}", exc.status, t0,
                                f"start value {v.name} = {value!r}") from None


class Fmi3Api:
    """FMI 3.0 through FMPy's ``FMU3Slave``: the per-version part of the master.

    Arrays are exposed element by element (:class:`Fmi3Element`); an array is read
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
        return fmi3_elements(md, where)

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
                  None, t0, _stop_time(stop))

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


_APIS = {"2.0": Fmi2Api, "3.0": Fmi3Api}


class FMUInstance:
    """One FMU instance: model description, FMPy slave (through the per-version
    :class:`Fmi2Api` / :class:`Fmi3Api`), logger, buffers."""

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
        #: The variables that are states (never directly dependent on an input; see the
        #: master's ``states``).
        self.state_variables: set[str] = set()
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
        from ..runtime.variables import check_value
        out = []
        for e in self.variables.values():
            if e.valueReference == vr:
                out.append(None if e.start is None else check_value(e.name, e.type, e.start))
        return out

    # -- model structure -------------------------------------------------------
    def depends_on_inputs(self, var_name: str) -> bool:
        """True if reading ``var_name`` may change when an input is set (never for one of
        :attr:`state_variables`)."""
        if var_name in self.state_variables:
            return False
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
        text = f"[{status_text(status)}] {category + ': ' if category else ''}{message}"
        self.messages.append(text)
        if status >= 1:
            _log.debug("FMU %s: %s", self.name, text)

    #: The interface of the model description the instance runs (its modelIdentifier).
    interface = "coSimulation"

    def load(self, slave_class):
        """FMPy's slave object (loads the shared library)."""
        try:
            return slave_class(guid=self.md.guid, unzipDirectory=self.unzip_dir,
                               modelIdentifier=getattr(self.md, self.interface).modelIdentifier,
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


class TypedIO:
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
    def of(cls, inst, io_type: str, variables) -> tuple["TypedIO", dict]:
        """The buffer that carries ``variables`` (of one ``io_type``) of ``inst``, and
        ``{variable name: position in the buffer}``.  FMI 3.0: every array that holds one
        of them, whole."""
        ctype = inst.api.ctypes[io_type]
        if inst.api.version == "2.0":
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
