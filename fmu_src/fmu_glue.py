"""PythonFMU adapter of the TPSMC FMUs: the ``Fmi2Slave`` class of both scripts.

The build copies this file into the FMU's private runtime package
(``resources/_tpsmc_rt_<digest>/fmu_glue.py``), next to the bundled
``fmu_runtime`` and ``fmu_variables``; it is only importable from there (it
imports them relatively).  The FMU script, rendered by
``tpsmc.export.pythonfmu`` from ``fmu_src/fmu_script.py.tmpl``, loads that
package and subclasses :class:`Slave` with the model identifier as class name
and the unit's ``kind``.  :class:`Slave` registers the variables of the unit
(:class:`tpsmc.runtime.units.ControllerUnit` or ``PlantUnit``) in table order
(value reference = position), forwards the FMI calls to it and hands its
messages to the host.

What PythonFMU 0.7.0's binary makes of a call (docs/fmus.md, "Errors"): a
Python exception gives fmi2Fatal (every call), ``do_step`` returning False
gives fmi2Discard, anything else fmi2OK; its fmi2GetBooleanStatus then
reports the unit as terminated, so a host takes a Discard for the end of the
run.  Hence a call that fails here logs the reason and raises
:class:`FMUFailure`: fmi2Fatal, which no host mistakes for success.  Four
workarounds for that binary live here, each checked against the 0.7.0
sources and binary:

* :func:`guard_exit` (module ``exit_guard``): its exit-time double release of
  the interpreter state;
* :class:`HostLogger`: it forwards messages only when the host enabled
  logging; errors go to the host's logger directly, as the native units do;
* :func:`_before_failure`: after a Python exception it releases the
  instance's Python objects but keeps using the pointers, so a later call
  (fmi2FreeInstance, fmi2Reset, ...) would touch freed memory;
* :func:`hold_script_globals`: each fmi2Instantiate releases one reference to
  the script module's globals that it never took.
"""

import ctypes
import gc
import json
import os
import platform
import sys
import weakref
from functools import partial

import pythonfmu
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Initial, Fmi2Status

from . import units
from .exit_guard import guard_exit
from .variables import LOG_CATEGORIES, LOG_DIVERGED

__all__ = ["Slave", "FMUFailure", "HostLogger", "guard_exit", "hold_script_globals", "UNITS"]


class FMUFailure(Exception):
    """A call of the FMU failed; PythonFMU reports it to the host as fmi2Fatal."""


# ---------------------------------------------------------------------------
# the units


def _plant_model():
    """The plant these FMUs were built for (``load_plant`` of the runtime package, which
    bundles the plant's module)."""
    from . import load_plant
    return load_plant()


def _controller(config):
    return units.ControllerUnit(config, _plant_model())


def _plant(config):
    return units.PlantUnit(_plant_model(), config)


#: ``kind -> unit factory(config)``; the configuration is ``resources/tpsmc_<kind>.json``.
UNITS = {"controller": _controller, "plant": _plant}


# ---------------------------------------------------------------------------
# PythonFMU 0.7.0 workarounds

def hold_script_globals(namespace):
    """Take one reference to the script module's globals; the script calls it each time
    its code runs.

    PythonFMU 0.7.0's ``findClass`` runs the script's code again at every
    fmi2Instantiate (to list its classes) and then releases the module's
    ``__dict__``, a borrowed reference.  Without this the dictionary would be
    freed after a few instantiations in one process; with it the count only
    grows by one, at the import.
    """
    ctypes.pythonapi.Py_IncRef(ctypes.py_object(namespace))


def _before_failure(inst):
    """Make up for the references PythonFMU 0.7.0 drops when a call raises.

    Its exception handler releases its references to the instance, the
    instance's log queue and the class (``cleanPyObject``) but keeps the
    pointers and uses them again: later calls, and fmi2Reset / fmi2FreeInstance,
    which release them once more.  One reference to each per failure, taken
    just before raising, makes that later release the right one: the instance
    stays as it was and is freed when the host frees it.
    """
    for obj in (inst, inst.log_queue, type(inst)):
        ctypes.pythonapi.Py_IncRef(ctypes.py_object(obj))

_LOGGER = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int,
                           ctypes.c_char_p, ctypes.c_char_p)
_LAYOUT_KNOWN = (sys.platform.startswith("linux") and platform.machine() == "x86_64"
                 and ctypes.sizeof(ctypes.c_void_p) == 8
                 and getattr(pythonfmu, "__version__", "") == "0.7.0")


class HostLogger:
    """The host's FMI logger callback, called past PythonFMU's ``loggingOn`` filter.

    PythonFMU 0.7.0 passes its C++ logger object to the slave (``logger``
    keyword, an address) and forwards messages only when the host switched
    logging on.  Its linux64 layout (g++, libstdc++; read from the binary's
    ``Fmi2Logger::debugLog``): the logging flag at +0x08, the instance name
    (``std::string``: data at +0x10, length at +0x18, inline buffer at +0x20)
    and the host's ``fmi2CallbackFunctions*`` at +0x48.  The layout is used
    only for PythonFMU 0.7.0 on x86_64 Linux and only if the instance name
    found there is this instance's; else :attr:`available` is False.  The
    message is passed as the format string, as PythonFMU does, with '%'
    doubled.
    """

    def __init__(self, address, instance_name):
        self._address = None
        self._name = str(instance_name).encode("utf-8")
        if not (_LAYOUT_KNOWN and isinstance(address, int) and address > 0):
            return
        size = ctypes.c_size_t.from_address(address + 0x18).value
        data = ctypes.c_void_p.from_address(address + 0x10).value
        if size != len(self._name) or not data:
            return
        if size < 16 and data != address + 0x20:  # short names live in the object
            return
        if ctypes.string_at(data, size) != self._name:
            return
        if ctypes.c_ubyte.from_address(address + 0x08).value not in (0, 1):
            return
        callbacks = ctypes.c_void_p.from_address(address + 0x48).value
        if not callbacks or not ctypes.c_void_p.from_address(callbacks).value:
            return
        self._address = address

    @property
    def available(self) -> bool:
        return self._address is not None

    def log(self, status, category, text):
        """Call the host's logger with this instance's name and environment."""
        callbacks = ctypes.c_void_p.from_address(self._address + 0x48).value
        function = ctypes.c_void_p.from_address(callbacks).value
        environment = ctypes.c_void_p.from_address(callbacks + 0x20).value
        _LOGGER(function)(environment, self._name, int(status), category.encode("utf-8"),
                          text.replace("%", "%%").encode("utf-8", "replace"))


# ---------------------------------------------------------------------------
# the slave

_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean}
_CONVERT = {"Real": float, "Integer": int, "Boolean": bool}
#: Message statuses that fail the call (fmi2Fatal): errors, and errors that mean the closed
#: loop diverged (logged in their own category, the cause a study reads).
_FAILURES = ("error", "diverged")
_STATUS = {"error": (Fmi2Status.error, "logStatusError"),
           "diverged": (Fmi2Status.error, LOG_DIVERGED),
           "warning": (Fmi2Status.warning, "logStatusWarning"),
           "info": (Fmi2Status.ok, "logAll")}


def _one_path_entry(resources):
    # PythonFMU puts `resources` first on sys.path for every new instance: keep one entry
    while resources and sys.path.count(resources) > 1:
        sys.path.remove(resources)


class Slave(Fmi2Slave):
    """One instance of a TPSMC FMU: a unit of :data:`UNITS` behind PythonFMU.

    The FMU script subclasses it with the model identifier as class name and
    sets :attr:`kind`.  Every method that PythonFMU calls either succeeds or
    logs the reason and raises :class:`FMUFailure` (fmi2Fatal).  After such a
    failure the instance is left as it was and stays usable (see
    :func:`_before_failure`), although FMI 2.0 lets a host call nothing after
    fmi2Fatal.
    """

    kind = None
    """The unit's kind, "controller" or "plant" (set by the script's subclass)."""

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        cls._live = weakref.WeakSet()  # the instances of this FMU in the process

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.log_categories = dict(LOG_CATEGORIES)
        self._host = HostLogger(kwargs.get("logger"), self.instance_name)
        try:
            _one_path_entry(self.resources)
            path = os.path.join(self.resources, f"tpsmc_{self.kind}.json")
            with open(path, encoding="utf-8") as f:
                config = json.load(f)
            self.unit = UNITS[self.kind](config)
            self._register()
            # value references per FMI type, for the type check of every get and set
            self._vrs = {t: frozenset(v.vr for v in self.unit.variables if v.type == t)
                         for t in _TYPES}
        except Exception as exc:
            self._emit("error", f"{self.kind}: fmi2Instantiate: cannot create the unit: {exc!r}")
            raise
        if self.resources:
            guard_exit(os.path.join(self.resources, os.pardir, "binaries", "linux64",
                                    f"{type(self).__name__}.so"))
        type(self)._live.add(self)

    def _register(self):
        for v in self.unit.variables:
            kw = {"causality": Fmi2Causality[v.causality],
                  "variability": Fmi2Variability[v.variability],
                  "description": v.description,
                  "getter": partial(self.unit.get, v.vr),
                  "setter": partial(self.unit.set, v.vr)}
            if v.initial is not None:
                kw["initial"] = Fmi2Initial[v.initial]
            var = _TYPES[v.type](v.name, start=v.start, **kw)
            self.register_variable(var, nested=False)
            if var.value_reference != v.vr:  # the table order is the interface
                raise RuntimeError(f"{v.name}: value reference {var.value_reference} != {v.vr}")

    # -- messages and failures -------------------------------------------------
    def _emit(self, status, text):
        """One message to the host: warnings and errors always (directly, where the
        host's logger can be reached), the others only when logging is on."""
        fmi_status, category = _STATUS.get(status, _STATUS["error"])
        if fmi_status != Fmi2Status.ok and self._host.available:
            self._host.log(fmi_status, category, text)
        else:  # PythonFMU's queue: shown when logging is on ('%' escaped for C hosts)
            self.log(text.replace("%", "%%"), fmi_status, category)

    def _finish(self, failure=None):
        """Pass the unit's messages on; fail the call if one of them is an error."""
        if failure is None and not self.unit.messages:  # the common case: nothing to say
            return
        for m in self.unit.drain_messages():
            self._emit(m.status, m.text)
            if m.status in _FAILURES:
                failure = m.text
        if failure is not None:
            _before_failure(self)
            raise FMUFailure(failure)

    def _problem(self, text):
        text = f"{self.kind}: {text}"
        self._emit("error", text)
        return text

    def _call(self, name, *args):
        try:
            ok = getattr(self.unit, name)(*args)
        except Exception as exc:  # a defect: report it as a failure of the call
            return self._finish(self._problem(f"{name}{args!r}: internal error {exc!r}"))
        self._finish(None if ok else f"{self.kind}: {name} failed")

    # -- call sequence -----------------------------------------------------------
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._call("setup_experiment", start_time, stop_time, tolerance)

    def enter_initialization_mode(self):
        self._call("enter_initialization_mode")

    def exit_initialization_mode(self):
        self._call("exit_initialization_mode")

    def do_step(self, current_time, step_size):
        self._call("do_step", current_time, step_size)
        return True

    # -- variables -------------------------------------------------------------
    def _type_error(self, vr, type_):
        """Why ``vr`` is not a variable of FMI type ``type_``."""
        variables = self.unit.variables
        if not (isinstance(vr, int) and 0 <= vr < len(variables)):
            return f"unknown value reference {vr!r}"
        v = variables[vr]
        return f"variable {v.name} (value reference {vr}) is of type {v.type}, not {type_}"

    def _get(self, vrs, type_):
        out, failure = [], None
        of_type, get, convert = self._vrs[type_], self.unit.get, _CONVERT[type_]
        for vr in vrs:
            try:
                if vr not in of_type:
                    raise TypeError(self._type_error(vr, type_))
                out.append(convert(get(vr)))
            except Exception as exc:
                failure = self._problem(f"get{type_}(value reference {vr!r}): {exc}")
        self._finish(failure)
        return out

    def _set(self, vrs, values, type_):
        failure = None
        of_type, set_ = self._vrs[type_], self.unit.set
        for vr, value in zip(vrs, values):
            try:
                if vr not in of_type:
                    raise TypeError(self._type_error(vr, type_))
                set_(vr, value)
            except Exception as exc:
                failure = self._problem(f"set{type_}(value reference {vr!r}, {value!r}): {exc}")
        self._finish(failure)

    def _no_strings(self, vrs):
        self._finish(self._problem(f"the FMU has no String variables (value references "
                                   f"{list(vrs)!r})"))

    def get_real(self, vrs):
        return self._get(vrs, "Real")

    def get_integer(self, vrs):
        return self._get(vrs, "Integer")

    def get_boolean(self, vrs):
        return self._get(vrs, "Boolean")

    def get_string(self, vrs):
        self._no_strings(vrs)

    def set_real(self, vrs, values):
        self._set(vrs, values, "Real")

    def set_integer(self, vrs, values):
        self._set(vrs, values, "Integer")

    def set_boolean(self, vrs, values):
        self._set(vrs, values, "Boolean")

    def set_string(self, vrs, values):
        self._no_strings(vrs)

    # -- FMU state -------------------------------------------------------------
    def _get_fmu_state(self):
        try:
            state = self.unit.get_state()
        except Exception as exc:
            return self._finish(self._problem(f"fmi2GetFMUstate: internal error {exc!r}"))
        self._finish()
        return state

    def _set_fmu_state(self, state):
        self._call("set_state", state)

    @staticmethod
    def _fmu_state_to_bytes(state):
        return units.state_to_bytes(state)

    @classmethod
    def _fmu_state_from_bytes(cls, data):
        """The state in ``data``, or fmi2Fatal with the reason.

        PythonFMU calls this on the class, not on the instance the host called
        fmi2DeSerializeFMUstate on, so the reason goes to the host's logger
        (directly) when exactly one instance of this FMU lives in the process,
        which then is that one.  With more, it travels only in the exception,
        which PythonFMU logs when logging is on.
        """
        try:
            return units.state_from_bytes(cls.kind, data)
        except Exception as exc:
            text = f"{cls.kind}: fmi2DeSerializeFMUstate: {exc}"
        gc.collect()  # instances the host has freed
        live = list(cls._live)
        for inst in live:  # the calling instance is one of them (the others leak a little)
            _before_failure(inst)
        if len(live) == 1:
            live[0]._emit("error", text)
        raise FMUFailure(text)
