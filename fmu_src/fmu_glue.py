"""PythonFMU adapter shared by the TPSMC FMU scripts.

The build copies this file into the FMU's private runtime package
(``resources/_tpsmc_rt_<digest>/fmu_glue.py``), next to the bundled
``fmu_runtime`` and ``fmu_variables``; it is only importable from there (it
imports ``fmu_variables`` relatively).  :class:`Glue` registers the variables
of a unit (:class:`tpsmc.fmu_runtime.ControllerUnit` or ``PlantUnit``) with a
``pythonfmu.Fmi2Slave`` in table order (value reference = position), forwards
the FMI calls to the unit and hands the unit's messages to the FMI logger.

No exception leaves these methods: PythonFMU 0.7.0 turns a Python exception
into fmi2Fatal.  What an FMI function can report instead is limited by
PythonFMU's binary: ``fmi2DoStep`` returns fmi2Discard when ``do_step``
returns False, every other function returns fmi2OK; the reason is logged with
status fmi2Error (category ``logStatusError``), visible when the host enables
logging (``loggingOn``).
"""

import atexit
import ctypes
import math
import os
import sys
from functools import partial

from pythonfmu import Boolean, Fmi2Causality, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Initial, Fmi2Status

from .fmu_variables import LOG_CATEGORIES, LOG_DIVERGED

__all__ = ["Glue", "guard_exit"]

_GUARDED = set()  # binaries whose exit guard is registered (process-level bookkeeping)


def guard_exit(resources, model_identifier):
    """Work around PythonFMU 0.7.0's exit-time double release (Linux, Python hosts).

    PythonFMU's binary keeps a global ``std::shared_ptr<PyState>``.  At process
    exit the C runtime first runs that object's destructor (an exit handler) and
    then the library's ``__attribute__((destructor))``, which assigns
    ``nullptr`` to the already destroyed pointer: the control block is released
    twice and the heap may be corrupted ("free(): corrupted unsorted chunks",
    seen at the exit of a test process).  Calling the binary's exported
    ``finalizePythonInterpreter()`` from a Python ``atexit`` handler (Python
    finalizes before the C exit handlers) empties the pointer while it is
    valid, so both later steps see ``nullptr``.  Only where the process was
    started by the ``python`` executable (``sys.orig_argv`` set): when
    PythonFMU itself started the interpreter (a non-Python host), Python
    finalizes from inside that destructor and the guard must not run.
    """
    if not sys.platform.startswith("linux") or not getattr(sys, "orig_argv", None):
        return
    path = os.path.realpath(os.path.join(resources, os.pardir, "binaries", "linux64",
                                         f"{model_identifier}.so"))
    if path in _GUARDED or not os.path.isfile(path):
        return
    try:
        release = ctypes.CDLL(path).finalizePythonInterpreter
    except (OSError, AttributeError):
        return
    release.restype = None
    release.argtypes = []
    _GUARDED.add(path)
    atexit.register(release)

_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean}
_BAD = {"Real": math.nan, "Integer": 0, "Boolean": False}
_CONVERT = {"Real": float, "Integer": int, "Boolean": bool}
_STATUS = {"error": (Fmi2Status.error, "logStatusError"),
           "diverged": (Fmi2Status.error, LOG_DIVERGED),
           "warning": (Fmi2Status.warning, "logStatusWarning"),
           "info": (Fmi2Status.ok, "logAll")}


class Glue:
    """Connect a unit to a ``pythonfmu.Fmi2Slave`` instance.

    Parameters
    ----------
    slave : pythonfmu.Fmi2Slave
    unit : ControllerUnit or PlantUnit
    """

    def __init__(self, slave, unit):
        self.slave = slave
        self.unit = unit
        slave.log_categories = dict(LOG_CATEGORIES)
        if slave.resources:
            guard_exit(slave.resources, type(slave).__name__)
        for v in unit.variables:
            kw = {"causality": Fmi2Causality[v.causality],
                  "variability": Fmi2Variability[v.variability],
                  "description": v.description,
                  "getter": partial(self._get_one, v.vr),
                  "setter": partial(self._set_one, v.vr)}
            if v.initial is not None:
                kw["initial"] = Fmi2Initial[v.initial]
            var = _TYPES[v.type](v.name, start=v.start, **kw)
            slave.register_variable(var, nested=False)
            if var.value_reference != v.vr:  # the table order is the interface
                raise RuntimeError(f"{v.name}: value reference {var.value_reference} != {v.vr}")

    # -- logging ---------------------------------------------------------------
    def flush(self):
        """Pass the unit's pending messages to the FMI logger."""
        for m in self.unit.drain_messages():
            status, category = _STATUS.get(m.status, _STATUS["error"])
            self._log(m.text, status, category)

    def _log(self, text, status, category):
        # the FMI 2.0 logger takes a printf format string: escape '%' for C hosts
        self.slave.log(text.replace("%", "%%"), status, category)

    def _fail(self, text):
        self._log(f"{self.unit.kind}: {text}", Fmi2Status.error, "logStatusError")

    # -- variables -------------------------------------------------------------
    def _get_one(self, vr):
        return self.unit.get(vr)

    def _set_one(self, vr, value):
        return self.unit.set(vr, value)

    def get(self, vrs, type_):
        """Values of ``vrs`` (all of FMI type ``type_``); bad references read NaN/0/False."""
        out = []
        for vr in vrs:
            try:
                v = self.unit.variables[vr]
                if v.type != type_:
                    raise TypeError(f"variable {v.name} (value reference {vr}) is of type "
                                    f"{v.type}, not {type_}")
                out.append(_CONVERT[type_](self.unit.get(vr)))
            except Exception as exc:  # never let an exception reach PythonFMU
                self._fail(f"get{type_}(value reference {vr!r}): {exc}")
                out.append(_BAD[type_])
        self.flush()
        return out

    def set(self, vrs, values, type_):
        """Set ``vrs`` to ``values``; refused values are logged."""
        for vr, value in zip(vrs, values):
            try:
                v = self.unit.variables[vr]
                if v.type != type_:
                    raise TypeError(f"variable {v.name} (value reference {vr}) is of type "
                                    f"{v.type}, not {type_}")
                self.unit.set(vr, value)
            except Exception as exc:
                self._fail(f"set{type_}(value reference {vr!r}, {value!r}): {exc}")
        self.flush()

    def no_strings(self, vrs):
        self._fail(f"the FMU has no String variables (value references {list(vrs)!r})")
        return ["" for _ in vrs]

    # -- call sequence ---------------------------------------------------------
    def call(self, name, *args):
        """``unit.<name>(*args)`` -> bool, exceptions logged as errors (False)."""
        try:
            ok = bool(getattr(self.unit, name)(*args))
        except Exception as exc:
            self._fail(f"{name}{args!r}: internal error {exc!r}")
            ok = False
        self.flush()
        return ok

    def get_state(self):
        try:
            state = self.unit.get_state()
        except Exception as exc:
            self._fail(f"get FMU state: internal error {exc!r}")
            state = {}
        self.flush()
        return state

    def set_state(self, state):
        self.call("set_state", state)
