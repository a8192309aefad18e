"""Helpers, case lists and per-build expectations shared by the FMU tests.

Both builds of the controller and plant FMUs -- the PythonFMU units of issue 4
(``tpsmc.build.pythonfmu``) and the native C units (``tpsmc.build.native``) --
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

from tpsmc.build.pythonfmu import build_pythonfmu as build_fmus
from tpsmc.build.native import build_native as build_native_fmus
from tpsmc.scenario import load_scenario
from tpsmc.simulate import simulate

NO_NATIVE = ("no native FMUs here: tpsmc.build.native.native_available() is False "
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
        return [m for s, c, m in self.log if s == ERROR and c == "logStatusError"]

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


def status_of(fn, *args):
    """The FMI status of a call through fmpy (0 when it did not raise)."""
    try:
        fn(*args)
    except FMICallException as exc:
        return exc.status
    return 0


def open_pair(extracted, name, cstart=None, pstart=None, tag="", prefix=""):
    """A controller and a plant instance of ``extracted(name)``, initialized."""
    fm = extracted(name)
    c = Instance(fm["controller"], f"{prefix}ctrl{tag}").init(cstart)
    p = Instance(fm["plant"], f"{prefix}plant{tag}").init(pstart)
    return c, p


def run_loop(ctrl, plant, h, k_start, k_end):
    """Gauss-Seidel loop: plant outputs -> controller inputs -> u -> plant, then both
    doStep.  Rows (k_start..k_end) in the columns of COLS."""
    rows = []
    for k in range(k_start, k_end + 1):
        t = k * h
        xw = plant.get(X + ["w"])
        ctrl.set(dict(zip(X, xw[:3])))
        out = ctrl.get(OUT)
        plant.set({"u": out[0]})
        rows.append([t] + xw[:3] + out + [xw[3]])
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
    """The option of ``python -m tpsmc.build`` that selects this build."""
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
        return Instance(self.extracted(scenario)[part], self.kind.instance_prefix + label)

    def open_pair(self, scenario, cstart=None, pstart=None, tag=""):
        return open_pair(self.extracted, scenario, cstart, pstart, tag=tag,
                         prefix=self.kind.instance_prefix)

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
