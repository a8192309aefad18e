"""A user's plant FMU: its mapping to the controller, and its right-hand side probed.

A scenario's ``[plant_fmu]`` table (:class:`tpsmc.scenario.PlantFmuSpec`) names a plant
FMU that another tool exported (CasADi, OpenModelica, Dymola, Simulink, a PythonFMU
unit) and how its variables map to the controller's: ``x[1..n]`` from ``states``, ``u``
to ``input``.  :func:`open_plant_fmu` checks that mapping against the FMU's model
description (:class:`PlantFmu`):

* FMI 2.0 or 3.0, with the interface asked for (``"me"``, ``"cs"``; ``"auto"``: Model
  Exchange where the FMU has it and the master can integrate it, else Co-Simulation);
* every state a Real (Float64) continuous variable of causality output or local; through
  Model Exchange the states are exactly the FMU's continuous states (in any order);
  through Co-Simulation a state output must not be declared to depend directly on the
  input (an FMU that declares no dependencies is taken at the mapping's word) and every
  state must take the scenario's ``x(0)`` as a start value (initial exact or approx, or
  a declared start equal to it) unless ``[plant_fmu] x0`` names the FMU parameters that
  take it;
* the input a Real (Float64) continuous input;
* every start value of ``[plant_fmu.start]`` names a variable that takes one and is
  checked against its type and range (:func:`tpsmc.runtime.variables.check_value`).

A problem is a :class:`PlantFmuError` (a ``ValueError``: exit status 2 on the command
line) that names the scenario, the key, the FMU variable and what is allowed.

The probes evaluate the plant's right-hand side ``f(t, x, u)`` at many points:
:class:`ModelExchangeProbe` through the Model Exchange interface (set time, states and
input; get the derivatives), with the Jacobians from the FMU's directional derivatives
where it provides them, else central differences scaled by the nominal values;
:class:`CoSimulationProbe` through Co-Simulation steps (two short steps from each point,
Richardson-extrapolated).  :func:`affine_form` separates ``f(x, u) = f0(x) + g(x) u``
and checks that ``f`` is affine in ``u``; :func:`check_agreement` checks that a plant
file and the FMU have the same right-hand side at points of the region.  Every probe
speaks in the controller's state order ``x[1..n]``, whatever the FMU's own order.
"""

from __future__ import annotations

import hashlib
import math
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..runtime.errors import TPSMCError, shown
from .fmi import ConfigurationError, Fmi2Api, Fmi3Api, FMUInstance, TypedIO
from .model_exchange import (Integrator, MEInstance, continuous_states,
                             model_exchange_problem)
from .system import SystemVariables

__all__ = [
    "PlantFmuError", "PlantFmu", "open_plant_fmu", "plant_fmu_of", "ModelExchangeProbe",
    "CoSimulationProbe",
    "open_probe", "affine_form", "AffineForm", "region_points", "check_agreement",
    "Agreement", "AFFINE_RTOL", "AGREEMENT_POINTS", "AGREEMENT_RTOL", "CS_AGREEMENT_RTOL",
    "CS_PROBE_STEP", "FD_STEP", "INSTANCE",
]

#: The instance name of the plant FMU in the closed loop and in the probes.
INSTANCE = "plant"
#: Relative tolerance of the affinity check of :func:`affine_form`.
AFFINE_RTOL = 1e-6
#: Points of the region at which :func:`check_agreement` compares plant file and FMU.
AGREEMENT_POINTS = 64
#: Relative tolerance of that comparison through Model Exchange (of the larger of the two
#: values and of the state derivative's magnitude over the points).
AGREEMENT_RTOL = 1e-6
#: The same through Co-Simulation, where the derivatives come from short steps.
CS_AGREEMENT_RTOL = 1e-4
#: The short step (s) of :class:`CoSimulationProbe` (and twice it).
CS_PROBE_STEP = 1e-5
#: Relative step of the central differences: ``eps ** (1/3)`` times the larger of
#: ``|x|`` and the variable's nominal value.
FD_STEP = float(np.finfo(float).eps) ** (1.0 / 3.0)


class PlantFmuError(TPSMCError, ValueError):
    """A plant FMU does not fit its scenario: the mapping, the interface, a start value,
    a right-hand side that is not affine in the input or that differs from the plant
    file's."""


_REALS = ("Real", "Float64")


class PlantFmu:
    """A plant FMU and its mapping, checked (:func:`open_plant_fmu`).

    Attributes
    ----------
    spec : tpsmc.scenario.PlantFmuSpec
    path : Path
    md : fmpy ModelDescription
    fmi_version : {"2.0", "3.0"}
    interface : {"me", "cs"}
        The interface the co-simulation and the probes use.
    states : tuple of str
        The FMU variables of ``x[1..n]``.
    input : str
        The FMU input of ``u``.
    variables : dict
        FMU variable name -> variable (FMPy's ``ModelVariable``, FMI 3.0 elements).
    start : dict
        ``[plant_fmu.start]`` checked: FMU name -> value of its type.
    nominal_x : ndarray (n,)
        The states' nominal values (1 where the FMU declares none).
    nominal_u : float
        The input's nominal value.
    region : ndarray (n, 2)
        Where the plant is probed: ``[plant_fmu] region``, a state without one on
        ``[-nominal, nominal]``.
    provides_directional_derivatives : bool
    where : str
        How messages name it.
    """

    def __init__(self, spec, md, where: str, *, x0=None):
        self.spec = spec
        self.path = Path(spec.path)
        self.md = md
        self.where = where
        version = md.fmiVersion
        if not (version == "2.0" or version.startswith("3.")):
            raise PlantFmuError(f"{where}: FMI version {version!r} is not allowed; allowed: "
                                f"2.0 and 3.0")
        self.fmi_version = "3.0" if version.startswith("3.") else "2.0"
        api = Fmi3Api if self.fmi_version == "3.0" else Fmi2Api
        try:
            self.variables = api.variables(md, where)
        except ConfigurationError as exc:
            raise PlantFmuError(str(exc)) from None
        self.interface = self._interface(spec.interface)
        self.states = tuple(spec.states)
        self.input = spec.input
        self._check_states(x0)
        self._check_x0()
        self._check_input()
        self.start = self._check_start(spec.start)
        self.nominal_x = np.array([self._nominal(s) for s in self.states])
        self.nominal_u = self._nominal(self.input)
        region = np.empty((len(self.states), 2))
        for j, s in enumerate(self.states):
            region[j] = spec.region.get(s, (-self.nominal_x[j], self.nominal_x[j]))
        self.region = region
        self.provides_directional_derivatives = _declares_directional(self.path,
                                                                      self.interface)

    # -- checks ----------------------------------------------------------------
    def _interface(self, asked: str) -> str:
        md, where = self.md, self.where
        me_problem = model_exchange_problem(md)
        if asked == "me":
            if me_problem is not None:
                raise PlantFmuError(f"{where}: interface = 'me' is not possible: {me_problem}"
                                    + ("; use interface = 'cs'" if md.coSimulation else ""))
            return "me"
        if asked == "cs":
            if md.coSimulation is None:
                raise PlantFmuError(f"{where}: interface = 'cs' is not possible: it has no "
                                    f"Co-Simulation interface"
                                    + ("; use interface = 'me'" if me_problem is None else ""))
            return "cs"
        if me_problem is None:
            return "me"
        if md.coSimulation is not None:
            return "cs"
        raise PlantFmuError(f"{where}: neither interface can be used: it has no Co-Simulation "
                            f"interface and Model Exchange is not possible: {me_problem}")

    def _variable(self, key: str, name: str):
        v = self.variables.get(name)
        if v is None:
            import difflib
            close = difflib.get_close_matches(name, list(self.variables), n=5, cutoff=0.5)
            raise PlantFmuError(f"{self.where}: {key} = {shown(name)} is no variable of the FMU"
                                + (f"; close matches: {close}" if close else
                                   f"; its variables: {shown(sorted(self.variables)[:20])}"))
        return v

    def _check_states(self, x0) -> None:
        where = self.where
        for j, name in enumerate(self.states):
            key = f"states[{j + 1}]"
            v = self._variable(key, name)
            if v.causality not in ("output", "local"):
                raise PlantFmuError(f"{where}: {key} = {shown(name)} has causality "
                                    f"{v.causality!r}; a state is an output or a local variable")
            if v.type not in _REALS or v.variability != "continuous":
                raise PlantFmuError(f"{where}: {key} = {shown(name)} is a {v.variability} "
                                    f"{v.type}; a state must be a continuous Real (Float64)")
        if self.interface == "me":
            try:
                fmu_states = [s.name for s, _ in continuous_states(self.md, where)]
            except ConfigurationError as exc:
                raise PlantFmuError(str(exc)) from None
            missing = [s for s in self.states if s not in fmu_states]
            extra = [s for s in fmu_states if s not in self.states]
            if missing or extra:
                raise PlantFmuError(
                    f"{where}: through Model Exchange the states must be the FMU's "
                    f"{len(fmu_states)} continuous states {shown(fmu_states)}"
                    + (f"; {shown(missing)} {'is' if len(missing) == 1 else 'are'} not among "
                       f"them" if missing else "")
                    + (f"; {shown(extra)} {'is' if len(extra) == 1 else 'are'} not mapped "
                       f"(the plant has {len(self.states)} states)" if extra else ""))
            return
        deps = {u.variable.name: u.dependencies for u in self.md.outputs}
        for j, name in enumerate(self.states):
            v = self.variables[name]
            base = getattr(v, "variable", v).name
            d = deps.get(base) or ()  # no dependencies declared: the mapping says it is a state
            if any(getattr(x, "name", None) == self.spec.input for x in d):
                raise PlantFmuError(
                    f"{where}: states[{j + 1}] = {shown(name)} depends directly on the input "
                    f"{shown(self.spec.input)} (its ModelStructure says so); a state of the "
                    f"plant has no direct feedthrough")
            if v.initial not in ("exact", "approx") and not self.spec.x0:
                start = None if v.start is None else float(v.start)
                if x0 is None or start != float(x0[j]):
                    raise PlantFmuError(
                        f"{where}: states[{j + 1}] = {shown(name)} cannot take the scenario's "
                        f"x{j + 1}(0) = {None if x0 is None else float(x0[j])!r} (through "
                        f"Co-Simulation x(0) is set as start values, and its initial is "
                        f"{v.initial!r}); name the FMU parameters that take it ([plant_fmu] "
                        f"x0), or use the Model Exchange interface")

    def _check_x0(self) -> None:
        for j, name in enumerate(self.spec.x0):
            v = self._variable(f"x0[{j + 1}]", name)
            if v.type not in _REALS or not (v.causality in ("parameter", "input")
                                            or v.initial in ("exact", "approx")):
                raise PlantFmuError(f"{self.where}: x0[{j + 1}] = {shown(name)} is a {v.type} "
                                    f"of causality {v.causality!r} (initial {v.initial!r}); it "
                                    f"must be a Real (Float64) that takes a start value")

    def _check_input(self) -> None:
        v = self._variable("input", self.input)
        if v.causality != "input" or v.type not in _REALS or v.variability != "continuous":
            raise PlantFmuError(f"{self.where}: input = {shown(self.input)} is a "
                                f"{v.variability} {v.type} of causality {v.causality!r}; it "
                                f"must be a continuous Real (Float64) input")

    def _system(self) -> SystemVariables:
        return SystemVariables({INSTANCE: self.variables},
                               settable_states={INSTANCE: set(self.states)}
                               if self.interface == "me" else None)

    def _check_start(self, start: dict) -> dict:
        out = {}
        for name, value in start.items():
            self._variable("start key", name)
            try:
                resolved = self._system().resolve_values({f"{INSTANCE}.{name}": value})
            except ConfigurationError as exc:
                raise PlantFmuError(f"{self.where}: start {shown(name)}: {exc}") from None
            [(_, out[name])] = resolved[INSTANCE]
        return out

    def _nominal(self, name: str) -> float:
        v = self.variables[name]
        nominal = getattr(getattr(v, "variable", v), "nominal", None)
        try:
            value = abs(float(nominal)) if nominal is not None else 1.0
        except (TypeError, ValueError):
            value = 1.0
        return value if math.isfinite(value) and value > 0.0 else 1.0

    # -- what the co-simulation needs ------------------------------------------
    def start_values(self, x0) -> dict:
        """FMU start values ``{name: value}``: ``[plant_fmu.start]`` and ``x0`` (as the
        start values of the states, or of ``[plant_fmu] x0``)."""
        out = dict(self.start)
        for name, v in zip(self.spec.x0 or self.states, x0):
            out[name] = float(v)
        return out

    def integrator(self, internal_step: float) -> Integrator:
        """How the master integrates the plant through Model Exchange: ``[plant_fmu]
        solver`` and ``tolerance``, substeps of at most ``internal_step``."""
        return Integrator(self.spec.solver, internal_step, self.spec.tolerance)

    def digest(self) -> str:
        """SHA-256 of the FMU file."""
        return hashlib.sha256(self.path.read_bytes()).hexdigest()

    def describe(self) -> list[str]:
        """The mapping, as lines of text."""
        lines = [f"plant FMU {self.path} (FMI {self.fmi_version}, "
                 + ("Model Exchange" if self.interface == "me" else "Co-Simulation")
                 + f", generated by {self.md.generationTool or 'an unnamed tool'})"]
        for j, s in enumerate(self.states):
            lo, hi = self.region[j]
            lines.append(f"  x[{j + 1}] <- {s}  (nominal {float(self.nominal_x[j])!r}, region "
                         f"[{float(lo)!r}, {float(hi)!r}])")
        lines.append(f"  u -> {self.input}  (nominal {self.nominal_u!r})")
        if self.start:
            lines.append("  start values: " + ", ".join(f"{k} = {v!r}"
                                                        for k, v in self.start.items()))
        return lines


def _declares_directional(path: Path, interface: str) -> bool:
    """Whether the FMU's interface element declares directional derivatives
    (``providesDirectionalDerivative`` in FMI 2.0, ``providesDirectionalDerivatives`` in
    FMI 3.0; FMPy keeps only the FMI 2.0 name)."""
    from xml.etree import ElementTree as ET

    from .archive import MODEL_DESCRIPTION, open_archive, read_member
    with open_archive(path) as zf:
        root = ET.fromstring(read_member(zf, MODEL_DESCRIPTION, str(path)))
    element = root.find("ModelExchange" if interface == "me" else "CoSimulation")
    if element is None:  # pragma: no cover - the interface was checked
        return False
    return any(element.get(a) in ("true", "1") for a in
               ("providesDirectionalDerivative", "providesDirectionalDerivatives"))


_OPENED: dict = {}


def open_plant_fmu(scenario) -> PlantFmu:
    """The :class:`PlantFmu` of a scenario's ``[plant_fmu]``, checked against the FMU.

    Raises
    ------
    PlantFmuError
        The scenario has no ``[plant_fmu]``, or the mapping does not fit the FMU.
    tpsmc.cosim.archive.ArchiveError
        The file is no FMU.
    """
    spec = scenario.plant_fmu
    if spec is None:
        raise PlantFmuError(f"scenario {scenario.name!r} has no [plant_fmu]")
    x0 = tuple(float(v) for v in scenario.plant_params.x0)
    return plant_fmu_of(spec, f"scenario {scenario.name!r} [plant_fmu]", x0=x0)


def plant_fmu_of(spec, where: str, *, x0=None) -> PlantFmu:
    """The :class:`PlantFmu` of a ``[plant_fmu]`` table (:class:`tpsmc.scenario.PlantFmuSpec`),
    checked against the FMU; ``where`` names the table in messages, ``x0`` the scenario's
    x(0) (None: not known yet; it is checked for Co-Simulation states).  The last one
    opened is kept (a study opens the same one over and over)."""
    from .archive import read_model_description

    path = Path(spec.path)
    st = path.stat()
    key = (repr(spec), st.st_mtime_ns, st.st_size, x0, where)
    if key not in _OPENED:
        md = read_model_description(path)
        _OPENED.clear()
        _OPENED[key] = PlantFmu(spec, md, f"{where}, FMU {shown(str(path), 120)}", x0=x0)
    return _OPENED[key]


# ---------------------------------------------------------------------------
# probes


def _points(X, U, t, n: int):
    X = np.atleast_2d(np.asarray(X, dtype=float))
    if X.ndim != 2 or X.shape[1] != n:
        raise ValueError(f"x must have n = {n} entries per point, got shape {X.shape}")
    K = X.shape[0]
    U = np.broadcast_to(np.asarray(U, dtype=float), (K,))
    T = np.broadcast_to(np.asarray(t, dtype=float), (K,))
    return X, U, T


class _Probe:
    """What both probes share: the instance's lifecycle, the Jacobians by central
    differences."""

    method = "central differences"

    def __init__(self, fmu: PlantFmu, instance_class, *args, start_time: float = 0.0,
                 stop_time: float = math.inf):
        from .archive import extract
        self.fmu = fmu
        self.n = len(fmu.states)
        self.t0, self.stop = float(start_time), float(stop_time)
        self._tmp = tempfile.mkdtemp(prefix="tpsmc_probe_")
        self.inst = None
        try:
            unzip = extract(fmu.path, Path(self._tmp) / "fmu")
            self.inst = instance_class(INSTANCE, fmu.path, fmu.md, str(unzip), True, *args)
            self.inst.instantiate()
            v = self.inst.variables[fmu.input]
            t = self.inst.io_type(v)
            self._u_io, index = TypedIO.of(self.inst, t, [v])
            self._u_at = index[v.name]
            self._u_set = self.inst.functions(t)[1]
        except BaseException:
            self.close()
            raise

    def _initialize(self, t0: float, values: dict, stop: float | None = None) -> None:
        """Setup, start values, initialization (the lifecycle of the master's run)."""
        inst = self.inst
        stop = self.stop if stop is None else stop
        resolved = self.fmu._system().resolve_values(
            {f"{INSTANCE}.{k}": v for k, v in values.items()})
        inst.api.setup(inst, t0, stop)
        inst.api.set_values(inst, resolved.get(INSTANCE, []), t0)
        inst.api.enter_initialization(inst, t0, stop)
        inst.state = "initialized"
        inst.api.exit_initialization(inst, t0)

    def _set_u(self, u: float, t: float) -> None:
        self._u_io.buf[self._u_at] = u
        s = self._u_set(*self._u_io.args(self.inst.component))
        if s > 1:
            raise self.inst.fail(f"set the input {self.fmu.input}", s, t)

    def resolution(self, X) -> np.ndarray:
        """The absolute resolution (K, n) of :meth:`f` at the points: 0 (the FMU's own
        values)."""
        return np.zeros_like(np.atleast_2d(np.asarray(X, dtype=float)))

    def jacobian(self, X, U, t=0.0):
        """``(A, B)``: ``df/dx`` (K, n, n) and ``df/du`` (K, n) at the points, by central
        differences with the steps :data:`FD_STEP` times ``max(|x|, nominal)``."""
        X, U, T = _points(X, U, t, self.n)
        K, n = X.shape
        cols = []
        for c in range(n + 1):
            if c < n:
                d = FD_STEP * np.maximum(np.abs(X[:, c]), self.fmu.nominal_x[c])
                Xp, Xm = X.copy(), X.copy()
                Xp[:, c] += d
                Xm[:, c] -= d
                step = Xp[:, c] - Xm[:, c]
                cols.append((self.f(Xp, U, T) - self.f(Xm, U, T)) / step[:, None])
            else:
                d = FD_STEP * np.maximum(np.abs(U), self.fmu.nominal_u)
                step = (U + d) - (U - d)
                cols.append((self.f(X, U + d, T) - self.f(X, U - d, T)) / step[:, None])
        return np.stack(cols[:n], axis=2), cols[n]

    def close(self) -> None:
        if self.inst is not None:
            self.inst.terminate()
            self.inst.free()
            self.inst = None
        if self._tmp:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class ModelExchangeProbe(_Probe):
    """``f(t, x, u)`` of a plant FMU through its Model Exchange interface.

    The FMU is instantiated once, initialized with ``[plant_fmu.start]`` and put in
    Continuous-Time Mode; each point is then time, states and input set, derivatives
    got (about three FMI calls).  :meth:`jacobian` uses the FMU's directional
    derivatives where it provides them.

    Parameters
    ----------
    fmu : PlantFmu
        With ``interface == "me"``.
    start_time, stop_time : float
        The experiment of the initialization (a time event before ``stop_time`` is
        refused, as in the co-simulation).
    """

    def __init__(self, fmu: PlantFmu, *, start_time: float = 0.0, stop_time: float = math.inf):
        if fmu.interface != "me":
            raise PlantFmuError(f"{fmu.where}: the Model Exchange probe needs interface 'me'")
        super().__init__(fmu, MEInstance, Integrator(), start_time=start_time,
                         stop_time=stop_time)
        try:
            inst = self.inst
            self._initialize(self.t0, fmu.start)
            self._perm = [inst.state_index[s] for s in fmu.states]
            scalar = all(getattr(inst.variables[s], "size", 1) == 1 for s in fmu.states)
            self.method = "directional derivatives" if \
                fmu.provides_directional_derivatives and scalar else "central differences"
        except BaseException:
            self.close()
            raise

    def f(self, X, U, t=0.0) -> np.ndarray:
        """``dx/dt`` (K, n) at the points ``X`` (K, n), inputs ``U`` (K,) or scalar, times
        ``t`` (K,) or scalar, in the order ``x[1..n]``."""
        X, U, T = _points(X, U, t, self.n)
        inst, perm = self.inst, self._perm
        comp, xb, db, nx = inst.component, inst.xbuf, inst.dxbuf, inst.nx
        out = np.empty_like(X)
        for k in range(X.shape[0]):
            tk = float(T[k])
            s = inst.f_set_time(comp, tk)
            if s > 1:
                raise inst.fail(inst._names["set_time"], s, tk)
            for j, p in enumerate(perm):
                xb[p] = X[k, j]
            s = inst.f_set_states(comp, xb, nx)
            if s > 1:
                raise inst.fail(inst._names["set_states"], s, tk, self._at(X[k], U[k]))
            self._set_u(float(U[k]), tk)
            s = inst.f_derivatives(comp, db, nx)
            if s > 1:
                raise inst.fail(inst._names["derivatives"], s, tk, self._at(X[k], U[k]))
            for j, p in enumerate(perm):
                out[k, j] = db[p]
        return out

    def _at(self, x, u) -> str:
        return "at " + ", ".join(f"{s} = {float(v)!r}" for s, v in zip(self.fmu.states, x)) \
            + f", {self.fmu.input} = {float(u)!r}"

    def jacobian(self, X, U, t=0.0):
        """``(A, B)``: ``df/dx`` (K, n, n) and ``df/du`` (K, n), from the FMU's directional
        derivatives where it provides them (``fmi2GetDirectionalDerivative`` /
        ``fmi3GetDirectionalDerivative``: the derivatives as unknowns, states and input
        as knowns; scalar states), else by central differences."""
        inst = self.inst
        if not self.fmu.provides_directional_derivatives or any(
                getattr(inst.variables[s], "size", 1) > 1 for s in self.fmu.states):
            return super().jacobian(X, U, t)
        from ctypes import c_double, c_uint
        X, U, T = _points(X, U, t, self.n)
        K, n = X.shape
        ders = [inst.derivative_vrs[p] for p in self._perm]
        knowns = [inst.state_vrs[p] for p in self._perm] + \
            [inst.variables[self.fmu.input].valueReference]
        unk = (c_uint * n)(*ders)
        kn = (c_uint * (n + 1))(*knowns)
        seed = (c_double * (n + 1))()
        sens = (c_double * n)()
        fn = getattr(inst.dll, "fmi3GetDirectionalDerivative" if inst.api.version == "3.0"
                     else "fmi2GetDirectionalDerivative")
        fmi3 = inst.api.version == "3.0"
        J = np.empty((K, n, n + 1))
        comp, xb = inst.component, inst.xbuf
        for k in range(K):
            tk = float(T[k])
            inst.f_set_time(comp, tk)
            for j, p in enumerate(self._perm):
                xb[p] = X[k, j]
            s = inst.f_set_states(comp, xb, inst.nx)
            if s > 1:
                raise inst.fail(inst._names["set_states"], s, tk)
            self._set_u(float(U[k]), tk)
            for c in range(n + 1):
                for i in range(n + 1):
                    seed[i] = 1.0 if i == c else 0.0
                s = fn(comp, unk, n, kn, n + 1, seed, n + 1, sens, n) if fmi3 else \
                    fn(comp, unk, n, kn, n + 1, seed, sens)
                if s > 1:
                    raise inst.fail(fn.__name__, s, tk, self._at(X[k], U[k]))
                J[k, :, c] = sens[:n]
        return J[:, :, :n], J[:, :, n]


class CoSimulationProbe(_Probe):
    """``f(t, x, u)`` of a plant FMU through Co-Simulation: from each point, one step of
    :data:`CS_PROBE_STEP` and one of twice it (the FMU reset and initialized at the
    point each time), Richardson-extrapolated:
    ``f = (4 (x(d) - x) - (x(2 d) - x)) / (2 d)``, exact for an integrator of order 1
    and to ``O(d^2)`` otherwise.  The states take the point as start values, which a
    Co-Simulation plant's states must allow (:func:`open_plant_fmu` checks it)."""

    def __init__(self, fmu: PlantFmu, *, start_time: float = 0.0, stop_time: float = math.inf):
        if fmu.interface != "cs":
            raise PlantFmuError(f"{fmu.where}: the Co-Simulation probe needs interface 'cs'")
        super().__init__(fmu, FMUInstance, start_time=start_time, stop_time=stop_time)
        inst = self.inst
        vs = [inst.variables[s] for s in fmu.states]
        self._x_io, index = TypedIO.of(inst, inst.io_type(vs[0]), vs)
        self._x_at = [index[v.name] for v in vs]
        self._x_get = inst.functions(inst.io_type(vs[0]))[0]
        self._used = False

    def _step_from(self, t: float, x, u: float, h: float) -> np.ndarray:
        inst = self.inst
        if self._used:
            inst.reset()
        self._used = True
        self._initialize(t, self.fmu.start_values(x), t + 4.0 * CS_PROBE_STEP)
        self._set_u(u, t)
        s = inst.f_do_step(inst.component, t, h, *inst.step_args) if inst.step_args else \
            inst.f_do_step(inst.component, t, h, 1)
        if s > 1:
            raise inst.fail(inst.do_step_name, s, t, f"a probe step of {h!r} s")
        s = self._x_get(*self._x_io.args(inst.component))
        if s > 1:
            raise inst.fail("get the states", s, t + h)
        inst.terminate()
        return np.array([self._x_io.buf[i] for i in self._x_at])

    def resolution(self, X) -> np.ndarray:
        """The absolute resolution (K, n) of :meth:`f`: the round-off of the states over
        the short step, ``16 eps max(|x|, nominal) / CS_PROBE_STEP``."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        eps = float(np.finfo(float).eps)
        return 16.0 * eps * np.maximum(np.abs(X), self.fmu.nominal_x) / CS_PROBE_STEP

    def f(self, X, U, t=0.0) -> np.ndarray:
        """``dx/dt`` (K, n) at the points (see the class documentation)."""
        X, U, T = _points(X, U, t, self.n)
        d = CS_PROBE_STEP
        out = np.empty_like(X)
        for k in range(X.shape[0]):
            x1 = self._step_from(float(T[k]), X[k], float(U[k]), d)
            x2 = self._step_from(float(T[k]), X[k], float(U[k]), 2.0 * d)
            out[k] = (4.0 * (x1 - X[k]) - (x2 - X[k])) / (2.0 * d)
        return out


def open_probe(fmu: PlantFmu, **kwargs):
    """The probe of the FMU's interface (:class:`ModelExchangeProbe` or
    :class:`CoSimulationProbe`); a context manager."""
    cls = ModelExchangeProbe if fmu.interface == "me" else CoSimulationProbe
    return cls(fmu, **kwargs)


def _point_text(fmu: PlantFmu, x, t=None, u=None) -> str:
    text = "x = (" + ", ".join(f"{s} = {float(v)!r}" for s, v in zip(fmu.states, x)) + ")"
    if u is not None:
        text += f", u = {fmu.input} = {float(u)!r}"
    if t is not None:
        text += f", t = {float(t)!r} s"
    return text


@dataclass(frozen=True)
class AffineForm:
    """``f(x, u) = f0(x) + g(x) u`` at points (:func:`affine_form`).

    Attributes
    ----------
    f0, g : ndarray (K, n)
    deviation : float
        The largest deviation from affinity found, relative (:data:`AFFINE_RTOL` bounds it).
    amplitude : float
        The input values of the check: 0, +-amplitude and 2 amplitude.
    """

    f0: np.ndarray
    g: np.ndarray
    deviation: float
    amplitude: float


def affine_form(probe, X, t=0.0, *, amplitude: float | None = None,
                rtol: float = AFFINE_RTOL) -> AffineForm:
    """``f0(x)`` and ``g(x)`` of ``f(x, u) = f0(x) + g(x) u`` at the points ``X`` (K, n),
    the affinity in ``u`` checked.

    ``f`` is evaluated at ``u = 0, a, -a, 2 a`` (``a``: ``amplitude``, default the input's
    nominal value): ``f0 = f(x, 0)``, ``g = (f(x, a) - f(x, -a)) / (2 a)``, and both
    ``f(x, a)`` and ``f(x, 2 a)`` must equal ``f0 + g u`` to ``rtol`` times the larger of
    the terms' magnitudes and the state derivative's magnitude over the points, plus the
    probe's resolution (:meth:`CoSimulationProbe.resolution`).

    Raises
    ------
    PlantFmuError
        Not affine: the message names the state, the point and both values.
    """
    fmu = probe.fmu
    X = np.atleast_2d(np.asarray(X, dtype=float))
    K, n = X.shape
    a = fmu.nominal_u if amplitude is None else float(amplitude)
    T = np.broadcast_to(np.asarray(t, dtype=float), (K,))
    us = (0.0, a, -a, 2.0 * a)
    F = probe.f(np.tile(X, (4, 1)), np.repeat(us, K), np.tile(T, 4)).reshape(4, K, n)
    f0, fp, fm, f2 = F
    g = (fp - fm) / (2.0 * a)
    noise = 4.0 * probe.resolution(X)
    worst = 0.0
    for u, fu in ((a, fp), (2.0 * a, f2)):
        pred = f0 + g * u
        scale = np.maximum(np.abs(f0).max(axis=0) + np.abs(g * u).max(axis=0), 1e-300)
        dev = np.maximum(np.abs(fu - pred) - noise, 0.0) / \
            np.maximum(np.maximum(np.abs(fu), np.abs(pred)), scale)
        k, j = np.unravel_index(int(np.argmax(dev)), dev.shape)
        worst = max(worst, float(dev[k, j]))
        if not dev[k, j] <= rtol:  # NaN fails too
            raise PlantFmuError(
                f"{fmu.where}: d({fmu.states[j]})/dt is not affine in the input {fmu.input}: "
                f"at {_point_text(fmu, X[k], T[k])}, it is {float(fu[k, j])!r} for u = {u!r}, "
                f"but f0(x) + g(x) u = {float(pred[k, j])!r} (f0 from u = 0, g from u = "
                f"+-{a!r}); tpsmc's controllers need dx/dt = f0(x) + g(x) u")
    return AffineForm(f0, g, worst, a)


def region_points(fmu: PlantFmu, k: int, *, seed: int = 0) -> np.ndarray:
    """``k`` points (k, n) of the region: its corners first (at most ``k // 2``), then
    uniformly random points (a fixed seed: the same points every time)."""
    n = len(fmu.states)
    lo, hi = fmu.region[:, 0], fmu.region[:, 1]
    corners = []
    for c in range(min(2 ** n, k // 2)):
        corners.append([hi[j] if (c >> j) & 1 else lo[j] for j in range(n)])
    rng = np.random.default_rng(seed)
    rest = lo + (hi - lo) * rng.random((k - len(corners), n))
    return np.vstack([np.array(corners, dtype=float).reshape(-1, n), rest])


@dataclass(frozen=True)
class Agreement:
    """The result of :func:`check_agreement`.

    Attributes
    ----------
    points : int
    deviation : float
        The largest relative deviation between plant file and FMU.
    tolerance : float
    method : str
        How the FMU's derivatives were obtained.
    """

    points: int
    deviation: float
    tolerance: float
    method: str

    def describe(self) -> str:
        return (f"plant file and FMU agree at {self.points} points of the region (largest "
                f"relative deviation {self.deviation:.2g}, tolerance {self.tolerance:g}; "
                f"the FMU's derivatives by {self.method})")


_AGREED: dict = {}


def check_agreement(scenario, fmu: PlantFmu | None = None, *,
                    points: int = AGREEMENT_POINTS) -> Agreement:
    """Check that the scenario's plant file and its plant FMU have the same right-hand side.

    At ``points`` points of the region (:func:`region_points`), inputs cycling through
    ``0, +nominal, -nominal`` and times spread over ``[0, stop_time]``, the plant file's
    ``rhs(t, x, u, 0, [plant])`` and the FMU's derivatives (``[plant_fmu.start]``) must
    agree to :data:`AGREEMENT_RTOL` (Model Exchange) or :data:`CS_AGREEMENT_RTOL`
    (Co-Simulation, derivatives from short steps) of the larger value and of the state
    derivative's magnitude over the points.  Cached per FMU content, mapping and plant.

    Raises
    ------
    PlantFmuError
        They disagree: the message names the state, the point and both values; or the
        scenario has no plant file (its plant is designed from the FMU).
    """
    if getattr(scenario, "designed_from_fmu", False):
        raise PlantFmuError(f"scenario {scenario.name!r} has no plant_model: its plant is "
                            f"designed from the plant FMU, there is no plant file to agree with")
    fmu = open_plant_fmu(scenario) if fmu is None else fmu
    key = (fmu.digest(), repr(fmu.spec), scenario.plant.digest, repr(scenario.plant_params),
           float(scenario.stop_time), int(points))
    if key in _AGREED:
        return _AGREED[key]
    X = region_points(fmu, points)
    K = len(X)
    U = np.resize([0.0, fmu.nominal_u, -fmu.nominal_u], K)
    T = np.linspace(0.0, float(scenario.stop_time), K)
    plant, params = scenario.plant, scenario.plant_params
    with np.errstate(all="ignore"):
        F_file = np.array([np.asarray(plant.rhs(float(T[k]), X[k].copy(), float(U[k]), 0.0,
                                                params), dtype=float) for k in range(K)])
    with open_probe(fmu, stop_time=float(scenario.stop_time)) as probe:
        F_fmu = probe.f(X, U, T)
        noise = probe.resolution(X)
        method = ("Model Exchange (fmi*GetDerivatives)" if fmu.interface == "me" else
                  f"Co-Simulation steps of {CS_PROBE_STEP!r} s, extrapolated")
    rtol = AGREEMENT_RTOL if fmu.interface == "me" else CS_AGREEMENT_RTOL
    scale = np.maximum(np.nanmax(np.abs(F_file), axis=0), 1e-300)
    dev = np.maximum(np.abs(F_fmu - F_file) - noise, 0.0) / \
        np.maximum(np.maximum(np.abs(F_file), np.abs(F_fmu)), scale)
    dev = np.where(np.isnan(dev), np.inf, dev)
    k, j = np.unravel_index(int(np.argmax(dev)), dev.shape)
    if not dev[k, j] <= rtol:
        origin = getattr(plant.source, "origin", plant.reference)
        raise PlantFmuError(
            f"{fmu.where}: the plant FMU and the plant file {origin} disagree: "
            f"d({fmu.states[j]})/dt (x{j + 1}' of the plant file, "
            f"{plant.state_names[j]}) at {_point_text(fmu, X[k], T[k], U[k])}: "
            f"{float(F_fmu[k, j])!r} from the FMU and {float(F_file[k, j])!r} from the plant "
            f"file (relative deviation {float(dev[k, j]):.3g}, tolerance {rtol:g}); check "
            f"[plant_fmu] states, input and start against the plant file and [plant]")
    out = Agreement(K, float(dev[k, j]), rtol, method)
    _AGREED.clear()
    _AGREED[key] = out
    return out
