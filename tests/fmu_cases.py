"""Helpers, case lists and per-build expectations shared by the FMU tests.

Both builds of the controller and plant FMUs -- the PythonFMU units
(``tpsmc.export.pythonfmu``) and the native C units (``tpsmc.export.native``) --
have the same interface, so the tests of their common behaviour are written once
(in ``tests/test_fmu.py``) and run on both through the ``fmu_build`` fixture of
``tests/conftest.py``.  Where the builds differ, it is in :class:`BuildKind`:
the native FMUs refuse a call with fmi2Error; PythonFMU's binary passes no
fmi2Error on from Python, so the PythonFMU units fail it with fmi2Fatal (and
stay usable after it, although FMI 2.0 lets a host call nothing more).
``tests/test_native.py`` imports the helpers from here as well.
"""

import math
import re
from dataclasses import dataclass
from typing import Callable

import numpy as np
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, defaultCallbacks, fmi2CallbackFunctions,
                       fmi2CallbackLoggerTYPE)

from tpsmc.export.pythonfmu import build_pythonfmu as build_fmus
from tpsmc.export.native import build_native as build_native_fmus
from tpsmc.export.model_description import fmi3_variables
from tpsmc.runtime.variables import LOG_DIVERGED

#: The categories of the errors the units log: failures, and failures that mean the loop
#: diverged (the typed cause a study reads).
ERROR_CATEGORIES = ("logStatusError", LOG_DIVERGED)
from tpsmc.scenario import load_scenario
from tpsmc.simulate import simulate

NO_NATIVE = ("no native FMUs here: tpsmc.export.native.native_available() is False "
             "(they need a C compiler, on linux64, and fmpy's FMI headers)")

COLS = ["time", "x1", "x2", "x3", "u", "u_eq", "u_as", "sigma", "k", "w"]
OK, DISCARD, ERROR, FATAL = 0, 2, 3, 4
X = ["x[1]", "x[2]", "x[3]"]
OUT = ["u", "u_eq", "u_as", "sigma", "k"]


# ---------------------------------------------------------------------------
# driving an FMU through fmpy


class Instance:
    """An FMU2Slave with a message-capturing logger and name-based access."""

    def __init__(self, unpacked, name, logging_on=True):
        udir, md = unpacked
        self.md = md
        self.vars = {v.name: v for v in md.modelVariables}
        self.log = []
        self._cb = fmi2CallbackFunctions()
        self._cb.logger = fmi2CallbackLoggerTYPE(self._logger)
        self._cb.allocateMemory = defaultCallbacks.allocateMemory
        self._cb.freeMemory = defaultCallbacks.freeMemory
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=udir,
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate(callbacks=self._cb, loggingOn=logging_on)

    def _logger(self, env, instance, status, category, message):
        self.log.append((status, (category or b"").decode(), message.decode()))

    def errors(self):
        return [m for s, c, m in self.log if s == ERROR and c in ERROR_CATEGORIES]

    def diverged(self):
        """The errors logged in the category of a diverging loop (the typed cause)."""
        return [m for s, c, m in self.log if s == ERROR and c == LOG_DIVERGED]

    def init(self, start=None, t0=0.0):
        self.fmu.setupExperiment(startTime=t0)
        self.fmu.enterInitializationMode()
        self.set(start or {})
        self.fmu.exitInitializationMode()
        return self

    def set(self, values):
        for name, value in values.items():
            v = self.vars[name]
            if v.type == "Integer":
                self.fmu.setInteger([v.valueReference], [int(value)])
            else:
                self.fmu.setReal([v.valueReference], [float(value)])

    def get(self, names):
        out = []
        for name in names:
            v = self.vars[name]
            if v.type == "Integer":
                out.append(self.fmu.getInteger([v.valueReference])[0])
            else:
                out.append(self.fmu.getReal([v.valueReference])[0])
        return out

    def step(self, t, h):
        """doStep; the FMI status (0 = OK)."""
        return status_of(self.fmu.doStep, t, h)

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


class Fmi3Adapter:
    """FMPy's FMU3Slave behind the FMU2Slave methods the tests call, so that every test
    written for the FMI 2.0 units runs on the FMI 3.0 ones unchanged.

    Value references are the FMI 2.0 ones (the table rows); an array element is
    set by setting its whole array (read, change the element, write back: FMI 3.0
    has no element access), and read from its array.  ``setupExperiment`` keeps
    the start and stop time for ``enterInitializationMode``, as FMI 3.0 takes them
    there.
    """

    def __init__(self, slave, table, arrays=False):
        self.slave = slave
        self.vars = fmi3_variables(table, arrays=arrays)
        self.element = {}  # FMI 2.0 vr -> (Fmi3Variable, offset)
        for var in self.vars:
            for k, row in enumerate(var.rows):
                self.element[row.vr] = (var, k)
        self.start = {var.vr: [r.start for r in var.rows] for var in self.vars}
        self.experiment = (0.0, None)
        self.phase = "instantiated"

    def setupExperiment(self, startTime=0.0, stopTime=None, **_):
        self.experiment = (startTime, stopTime)

    def enterInitializationMode(self):
        t0, stop = self.experiment
        self.slave.enterInitializationMode(startTime=t0, stopTime=stop)
        self.phase = "initialization"

    def exitInitializationMode(self):
        self.slave.exitInitializationMode()
        self.phase = "step"

    def _current(self, var):
        if self.phase == "instantiated":  # no get in Instantiated (FMI 3.0)
            return list(self.start[var.vr])
        get = self.slave.getInt32 if var.type == "Int32" else self.slave.getFloat64
        return list(get([var.vr], nValues=var.size))

    def _set(self, vrs, values, setter, getter_type):
        for vr, value in zip(vrs, values):
            if vr not in self.element:  # an unknown reference goes to the FMU as it is
                setter([vr], [value])
                continue
            var, k = self.element[vr]
            vals = self._current(var) if var.dims else [value]
            vals[k] = value
            setter([var.vr], vals)

    def setReal(self, vrs, values):
        self._set(vrs, values, self.slave.setFloat64, "Float64")

    def setInteger(self, vrs, values):
        self._set(vrs, values, self.slave.setInt32, "Int32")

    def _get(self, vrs, getter):
        out = []
        for vr in vrs:
            var, k = self.element[vr]
            out.append(getter([var.vr], nValues=var.size)[k])
        return out

    def getReal(self, vrs):
        return self._get(vrs, self.slave.getFloat64)

    def getInteger(self, vrs):
        return self._get(vrs, self.slave.getInt32)

    def doStep(self, t, h):
        self.slave.doStep(t, h)

    def reset(self):
        self.slave.reset()
        self.phase = "instantiated"
        self.experiment = (0.0, None)

    def getFMUstate(self):
        return self.slave.getFMUState()

    def setFMUstate(self, state):
        self.slave.setFMUState(state)

    def freeFMUstate(self, state):
        self.slave.freeFMUState(state)

    def serializeFMUstate(self, state):
        return self.slave.serializeFMUState(state)

    def deSerializeFMUstate(self, blob):
        return self.slave.deserializeFMUState(blob)

    def terminate(self):
        self.slave.terminate()
        self.phase = "terminated"

    def freeInstance(self):
        self.slave.freeInstance()


class Instance3(Instance):
    """An FMI 3.0 instance (FMU3Slave) with the interface of :class:`Instance`: the
    names and value references of the FMI 2.0 table rows (``x[1]``, ``K[1,2]``)."""

    def __init__(self, unpacked, name, table, arrays=False):
        from fmpy.fmi3 import FMU3Slave
        udir, md = unpacked
        self.md = md
        self.vars = {v.name: _Row(v.vr, v.type) for v in table}
        self.log = []
        slave = FMU3Slave(guid=md.guid, unzipDirectory=udir,
                          modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        slave.instantiate(loggingOn=True, logMessage=self._logger3)
        self.fmu = Fmi3Adapter(slave, table, arrays)

    def _logger3(self, env, status, category, message):
        self.log.append((status, (category or b"").decode(), message.decode()))


@dataclass(frozen=True)
class _Row:
    """What the tests read off a model variable: its (FMI 2.0) value reference, type."""

    valueReference: int
    type: str


def status_of(fn, *args):
    """The FMI status of a call through fmpy (0 when it did not raise)."""
    try:
        fn(*args)
    except FMICallException as exc:
        return exc.status
    return 0


def make_instance(build, extracted, part, label):
    """An uninitialized :class:`Instance` (FMI 2.0) or :class:`Instance3` (FMI 3.0) of the
    ``part`` of a build (``BuildResult``) and its unpacked FMUs."""
    if build.fmi_version == 3:
        table = build.controller_table if part == "controller" else build.plant_table
        return Instance3(extracted[part], label, table, build.fmi3_arrays)
    return Instance(extracted[part], label)


def open_pair(extracted, name, cstart=None, pstart=None, tag="", prefix=""):
    """A controller and a plant instance of ``extracted(name)``, initialized."""
    fm = extracted(name)
    c = Instance(fm["controller"], f"{prefix}ctrl{tag}").init(cstart)
    p = Instance(fm["plant"], f"{prefix}plant{tag}").init(pstart)
    return c, p


def state_names(plant) -> list:
    """The plant instance's state outputs ``x[1]..x[n]``."""
    from tpsmc.runtime.variables import element, state_count
    return [element("x", j) for j in range(1, state_count(plant.vars) + 1)]


def run_loop(ctrl, plant, h, k_start, k_end):
    """Gauss-Seidel loop: plant outputs -> controller inputs -> u -> plant, then both
    doStep.  Rows (k_start..k_end) in the columns of COLS."""
    rows = []
    xs = state_names(plant)
    n = len(xs)
    for k in range(k_start, k_end + 1):
        t = k * h
        xw = plant.get(xs + ["w"])
        ctrl.set(dict(zip(xs, xw[:n])))
        out = ctrl.get(OUT)
        plant.set({"u": out[0]})
        rows.append([t] + xw[:n] + out + [xw[n]])
        if k < k_end:
            assert ctrl.step(t, h) == 0, ctrl.log
            assert plant.step(t, h) == 0, plant.log
    return np.array(rows)


def run_interleaved(pairs, h, n):
    """Closed loops of the ``pairs`` ``{tag: (controller, plant)}`` from k = 0 to n,
    interleaved one step of each in turn; ``{tag: rows}`` as of :func:`run_loop`."""
    rows = {tag: [] for tag in pairs}
    for k in range(n + 1):
        for tag, (c, p) in pairs.items():
            rows[tag].append(run_loop(c, p, h, k, k)[0])
            if k < n:
                assert c.step(k * h, h) == 0 and p.step(k * h, h) == 0
    return {tag: np.array(r) for tag, r in rows.items()}


def table(result):
    """The columns COLS of a successful run (``simulate`` or a co-simulation)."""
    assert result.success, result.message
    return np.column_stack([result.table[c] for c in COLS])


def library(name, design, T, *, smc=None, K=None, plant=None):
    """``simulate`` of scenario ``name`` with changed SMC constants, gains or plant params."""
    sc = load_scenario(name)
    ctrl = sc.controller(design)
    if smc:
        ctrl = ctrl.with_params(sc.smc.replace(**smc))
    if K is not None:
        ctrl = ctrl.with_gains(K)
    params = sc.plant.with_params(sc.plant_params, **(plant or {}))
    return table(simulate(sc.plant, params, ctrl, stop_time=T, h=sc.step, reference=sc.reference))


# ---------------------------------------------------------------------------
# case lists (both builds are held to the same ones)


CASES = [
    ("kbar", {"kbar": 40.0}, {}, dict(smc={"kbar": 40.0})),
    ("psi", {"psi": 0.05}, {}, dict(smc={"psi": 0.05})),
    ("sigma-adaptation", {"adaptation": 2, "eps": 0.002, "mu": 0.6, "k0": 0.5}, {},
     dict(smc={"adaptation": "sigma", "eps": 0.002, "mu": 0.6, "k0": 0.5})),
    ("gain", {"K[1,2]": 3.0}, {}, "K"),
    ("d1", {}, {"d1": -0.5}, dict(plant={"d1": -0.5})),
    ("w_seed", {}, {"w_seed": 12345}, dict(plant={"w_seed": 12345})),
]

CONTROLLER_ERRORS = [
    ("psi<0", {"psi": -1.0}, r"psi must be finite and >= 0, got -1\.0"),
    ("CB=0", {"C[2]": 0.0, "C[3]": 0.0}, r"C B\(p\) ranges over \[0\.0, 0\.0\]"),
    ("gain nan", {"K[1,2]": math.nan}, r"parameter K\[1,2\] = nan is not allowed"),
    ("gain inf", {"K[2,3]": math.inf}, r"parameter K\[2,3\] = inf is not allowed"),
    ("adaptation", {"adaptation": 3},
     r"adaptation = 3 is not allowed; allowed: 0 \(fixed\), 1 \(linear\), 2 \(sigma\)"),
    ("surface", {"surface": -1}, r"surface = -1 is not allowed; allowed: 0 \(conventional\)"),
]


# ---------------------------------------------------------------------------
# the two builds


@dataclass(frozen=True)
class BuildKind:
    """What a build returns where the FMI standard leaves a choice (or its binary has none)."""

    name: str
    refused_step: int
    """Status of a refused fmi2DoStep (PythonFMU's units: fmi2Fatal, their binary turns a
    refusal reported with fmi2Discard into "terminated")."""
    refused_setter: int
    """Status of a refused fmi2Set* -- a fixed parameter, an output."""
    invalid_at_init: int
    """Status of fmi2ExitInitializationMode with invalid parameters."""
    outputs_when_invalid: str
    """Reading an output after the invalid parameters were reported: ``"nan"``: NaN with
    fmi2OK (nothing new to report); ``"error"``: fmi2Get* fails with fmi2Error."""
    instance_prefix: str
    builder: Callable
    """``builder(scenario, out_dir, design=None) -> BuildResult``."""
    cli_flag: str
    """The option of ``tpsmc build`` that selects this build."""
    fmi_version: int = 2
    cli_extra: tuple = ()
    """More options of ``tpsmc build`` for this build."""

    @property
    def native(self) -> bool:
        return self.name.startswith("native")
    refused_read: int = ERROR
    """Status of an fmi2Get* that finds an output cannot be computed."""
    leaves_init_when_invalid: bool = False
    """fmi2ExitInitializationMode with invalid parameters leaves initialization mode."""


BUILD_KINDS = {
    "pythonfmu": BuildKind("pythonfmu", refused_step=FATAL, refused_setter=FATAL,
                           invalid_at_init=FATAL, outputs_when_invalid="nan", instance_prefix="",
                           builder=build_fmus, cli_flag="--pythonfmu", refused_read=FATAL,
                           leaves_init_when_invalid=True),
    "native": BuildKind("native", refused_step=ERROR, refused_setter=ERROR,
                        invalid_at_init=ERROR, outputs_when_invalid="error",
                        instance_prefix="n", builder=build_native_fmus, cli_flag="--native"),
    "native3": BuildKind("native3", refused_step=ERROR, refused_setter=ERROR,
                         invalid_at_init=ERROR, outputs_when_invalid="error",
                         instance_prefix="n3", builder=lambda sc, out, design=None:
                         build_native_fmus(sc, out, design=design, fmi_version=3),
                         cli_flag="--native", fmi_version=3, cli_extra=("--fmi-version", "3")),
    "native3a": BuildKind("native3a", refused_step=ERROR, refused_setter=ERROR,
                          invalid_at_init=ERROR, outputs_when_invalid="error",
                          instance_prefix="n3a", builder=lambda sc, out, design=None:
                          build_native_fmus(sc, out, design=design, fmi_version=3,
                                            fmi3_arrays=True),
                          cli_flag="--native", fmi_version=3,
                          cli_extra=("--fmi-version", "3", "--fmi3-arrays")),
}


@dataclass(frozen=True)
class FMUBuild:
    """One build kind with its session-cached builds (``fmus(name) -> BuildResult``)
    and unpacked FMUs (``extracted(name) -> {"controller": (dir, md), "plant": ...}``)."""

    kind: BuildKind
    fmus: Callable
    extracted: Callable

    @property
    def name(self):
        return self.kind.name

    def instance(self, scenario, part, label, start=None):
        """An initialized instance of the ``part`` ("controller"/"plant") of ``scenario``."""
        return self.uninitialized(scenario, part, label).init(start)

    def uninitialized(self, scenario, part, label):
        return make_instance(self.fmus(scenario), self.extracted(scenario), part,
                             self.kind.instance_prefix + label)

    def open_pair(self, scenario, cstart=None, pstart=None, tag=""):
        c = self.uninitialized(scenario, "controller", f"ctrl{tag}").init(cstart)
        p = self.uninitialized(scenario, "plant", f"plant{tag}").init(pstart)
        return c, p

    def assert_fatal_only_for_refusals(self, inst, pattern):
        """fmi2Fatal only where a unit of this kind refuses with it: then each Fatal message
        (PythonFMU's, logged with logging on) carries the refusal matching ``pattern``."""
        fatal = [m for s, _, m in inst.log if s == FATAL]
        if self.kind.refused_step != FATAL:
            assert fatal == [], fatal
        else:
            assert fatal and all("FMUFailure(" in m and re.search(pattern, m)
                                 for m in fatal), fatal

    def assert_outputs_refused(self, inst, names):
        """The outputs ``names`` cannot be had once the invalid parameters were reported:
        NaN (PythonFMU) or fmi2Error (native)."""
        if self.kind.outputs_when_invalid == "nan":
            assert all(math.isnan(v) for v in inst.get(names))
        else:
            for name in names:
                assert status_of(inst.get, [name]) == ERROR, name
