"""Model Exchange FMUs in the master: the master integrates them itself.

FMPy's master cannot connect Model Exchange FMUs, and many plant FMUs come as
Model Exchange only (CasADi, OpenModelica, Dymola).  An instance that
:class:`tpsmc.cosim.master.CoSimulation` is told to run through its Model
Exchange interface (``model_exchange={"plant": Integrator(...)}``) is an
:class:`MEInstance`: to the master it looks like a co-simulation instance
(the same get and set of inputs and outputs at the communication points), and
its ``doStep(t, h)`` is an integration of the FMU's continuous states over
``[t, t + h]`` with the inputs held, by :class:`Integrator`:

``method="rk4"`` (default)
    the classical 4th-order Runge-Kutta method on
    ``n = ceil(h / internal_step)`` equal substeps
    (:func:`tpsmc.runtime.integrate.n_substeps`), in the floating-point operation
    order of :func:`tpsmc.runtime.integrate.rk4_step` and of the native plant's
    ``doStep``: the Model Exchange interface of this project's plant FMU under
    this integrator gives its Co-Simulation trajectory bit for bit;
``method="cvode"``
    SUNDIALS' CVODE (BDF, dense Newton) through FMPy's bindings
    (``fmpy.sundials``), restarted at every communication point (the inputs jump
    there), relative tolerance ``tolerance``, absolute tolerance ``tolerance``
    times the states' nominal values, steps of at most ``internal_step``.

The lifecycle is FMI's: instantiate as Model Exchange, start values,
initialization, the event iteration after it (``fmi2NewDiscreteStates`` /
``fmi3UpdateDiscreteStates``), Continuous-Time Mode.  Start values of
continuous states (any causality and initial, e.g. CasADi's calculated
locals) are set with ``fmi*SetContinuousStates`` once in Continuous-Time Mode.

What the master does not do is handle events, so an FMU that needs it is
refused with the reason: event indicators (state events) when the instance is
created; a time event before the stop time (announced by the event iteration)
at initialization; a step event (``fmi*CompletedIntegratorStep`` asking for
Event Mode) or ``terminateSimulation`` during the run.  An FMI 3.0 array state is
seen element by element (``x[1]``, ``x[2]``), as the master sees every array.  A state that becomes non-finite stops the run with an
error in the log category :data:`tpsmc.runtime.variables.LOG_DIVERGED`.
"""

from __future__ import annotations

import math
from ctypes import byref, c_bool, c_double, c_int
from dataclasses import dataclass

from ..runtime.integrate import n_substeps
from ..runtime.variables import LOG_DIVERGED
from .fmi import (ConfigurationError, CoSimulationError, Fmi2Api, Fmi3Api, FMUCallError,
                  FMUInstance, fmi3_elements)

__all__ = ["Integrator", "INTEGRATORS", "MEInstance", "ModelExchangeRefused", "EventNotSupported",
           "continuous_states", "model_exchange_problem", "MAX_EVENT_ITERATIONS"]

#: The integration methods of :class:`Integrator`.
INTEGRATORS = ("rk4", "cvode")
#: Most rounds of the event iteration after initialization (a bound on the work).
MAX_EVENT_ITERATIONS = 100


@dataclass(frozen=True)
class Integrator:
    """How the master integrates a Model Exchange instance over a communication step.

    Attributes
    ----------
    method : {"rk4", "cvode"}
        See the module documentation.
    internal_step : float
        ``rk4``: the largest substep (s); ``cvode``: the largest step (s).
    tolerance : float
        ``cvode``: the relative tolerance (> 0, < 1).
    """

    method: str = "rk4"
    internal_step: float = 1e-3
    tolerance: float = 1e-8

    def __post_init__(self):
        if self.method not in INTEGRATORS:
            raise ConfigurationError(f"integrator method = {self.method!r} is not allowed; "
                                     f"allowed: {', '.join(INTEGRATORS)}")
        for name, lo, hi in (("internal_step", 0.0, math.inf), ("tolerance", 0.0, 1.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or not lo < v < hi:
                raise ConfigurationError(
                    f"integrator {name} = {v!r} is not allowed: it must be a finite number "
                    f"> {lo:g}" + ("" if hi == math.inf else f" and < {hi:g}"))
            object.__setattr__(self, name, float(v))

    def describe(self) -> str:
        if self.method == "rk4":
            return f"RK4 on substeps of at most {self.internal_step!r} s"
        return f"CVODE, relative tolerance {self.tolerance!r}, steps of at most " \
               f"{self.internal_step!r} s"


class ModelExchangeRefused(FMUCallError):
    """The master cannot go on integrating a Model Exchange FMU: it needs event handling
    (:class:`EventNotSupported`), asked to terminate, or its event iteration did not
    converge.  An :class:`tpsmc.cosim.fmi.FMUCallError` (status -1: no failed status) with
    a message of its own."""

    def __init__(self, instance: str, time: float, call: str, reason: str, messages=()):
        CoSimulationError.__init__(self, f"FMU instance {instance!r}: {reason} (at t = "
                                         f"{time!r} s, {call})")
        self.instance, self.time, self.call, self.status = instance, time, call, -1
        self.messages = list(messages)
        self.result = None


class EventNotSupported(ModelExchangeRefused):
    """A Model Exchange FMU needs event handling, which the master does not do."""

    def __init__(self, instance: str, time: float, call: str, what: str, messages=()):
        super().__init__(instance, time, call,
                         f"{what}; the master integrates Model Exchange FMUs without event "
                         f"handling (no state, time or step events): use an FMU without "
                         f"events or its Co-Simulation interface", messages)


def continuous_states(md, where: str) -> list:
    """``[(state, derivative)]`` of a model description, in the order of the FMU's
    continuous-state vector (its ``Derivatives`` / ``ContinuousStateDerivative`` list):
    FMPy's variables, an FMI 3.0 array state element by element (``x[1]``, ``x[2]``:
    :class:`tpsmc.cosim.fmi.Fmi3Element`, row-major)."""
    out = []
    elements = None
    for unknown in md.derivatives:
        der = unknown.variable
        state = der.derivative
        if state is None:  # pragma: no cover - FMPy resolves it or refuses the file
            raise ConfigurationError(f"{where}: derivative {der.name!r} names no state")
        if not getattr(state, "dimensions", None):
            out.append((state, der))
            continue
        if elements is None:
            elements = list(fmi3_elements(md, where).values())
        xs = [e for e in elements if e.variable is state]
        ds = [e for e in elements if e.variable is der]
        if len(xs) != len(ds):
            raise ConfigurationError(f"{where}: the array state {state.name!r} has "
                                     f"{len(xs)} elements, its derivative {len(ds)}")
        out += list(zip(xs, ds))
    return out


def model_exchange_problem(md) -> str | None:
    """Why the master cannot integrate the FMU of ``md`` through Model Exchange (None: it
    can): no Model Exchange interface, or event indicators (state events)."""
    if md.modelExchange is None:
        return "it has no Model Exchange interface"
    nz = int(md.numberOfEventIndicators or 0)
    if nz:
        return (f"it has {nz} event indicator{'s' if nz > 1 else ''} (state events); the "
                f"master integrates Model Exchange FMUs without event handling")
    return None


#: The raw Model Exchange functions, per FMI version.
_FUNCTIONS = {
    "2.0": {"set_time": "fmi2SetTime", "set_states": "fmi2SetContinuousStates",
            "derivatives": "fmi2GetDerivatives", "get_states": "fmi2GetContinuousStates",
            "nominals": "fmi2GetNominalsOfContinuousStates",
            "completed": "fmi2CompletedIntegratorStep",
            "directional": "fmi2GetDirectionalDerivative"},
    "3.0": {"set_time": "fmi3SetTime", "set_states": "fmi3SetContinuousStates",
            "derivatives": "fmi3GetContinuousStateDerivatives",
            "get_states": "fmi3GetContinuousStates",
            "nominals": "fmi3GetNominalsOfContinuousStates",
            "completed": "fmi3CompletedIntegratorStep",
            "directional": "fmi3GetDirectionalDerivative"},
}


class _ModelExchangeApi:
    """What Model Exchange changes in the per-version adapter: the start values of the
    continuous states wait for Continuous-Time Mode, and initialization ends with the
    event iteration and Continuous-Time Mode."""

    @classmethod
    def set_values(cls, inst, pairs, t0):
        rest = []
        for v, value in pairs:
            if v.name in inst.state_index:
                inst.pending_states[inst.state_index[v.name]] = float(value)
            else:
                rest.append((v, value))
        cls.base.set_values(inst, rest, t0)

    @classmethod
    def setup(cls, inst, t0, stop):
        inst.stop_time = float(stop)
        cls.base.setup(inst, t0, stop)

    @classmethod
    def enter_initialization(cls, inst, t0, stop):
        inst.stop_time = float(stop)
        cls.base.enter_initialization(inst, t0, stop)

    @classmethod
    def exit_initialization(cls, inst, t0):
        cls.base.exit_initialization(inst, t0)
        inst.event_iteration(t0, cls.update_discrete, cls.update_name)
        inst.call(f"{cls.prefix}EnterContinuousTimeMode", t0, inst.fmu.enterContinuousTimeMode)
        inst.start_continuous(t0)


class Fmi2MEApi(_ModelExchangeApi, Fmi2Api):
    """FMI 2.0 through FMPy's ``FMU2Model``."""

    base = Fmi2Api
    prefix = "fmi2"
    update_name = "fmi2NewDiscreteStates"

    @staticmethod
    def update_discrete(fmu):
        return fmu.newDiscreteStates()


class Fmi3MEApi(_ModelExchangeApi, Fmi3Api):
    """FMI 3.0 through FMPy's ``FMU3Model``."""

    base = Fmi3Api
    prefix = "fmi3"
    update_name = "fmi3UpdateDiscreteStates"

    @staticmethod
    def update_discrete(fmu):
        return fmu.updateDiscreteStates()


class MEInstance(FMUInstance):
    """An FMU instance run through its Model Exchange interface, integrated by
    :class:`Integrator` (see the module documentation).

    Attributes
    ----------
    states : list of str
        The names of the continuous states, in the FMU's order.
    state_index : dict
        Name -> position in the continuous-state vector.
    """

    def __init__(self, name, path, md, unzip_dir, logging_on, integrator: Integrator):
        where = f"FMU of instance {name!r} ({path})"
        problem = model_exchange_problem(md)
        if problem is not None:
            raise ConfigurationError(f"{where} cannot run through Model Exchange: {problem}")
        if not isinstance(integrator, Integrator):
            raise ConfigurationError(f"the integrator of instance {name!r} must be a "
                                     f"tpsmc.cosim.model_exchange.Integrator, got {integrator!r}")
        self.integrator = integrator
        pairs = continuous_states(md, where)
        super().__init__(name, path, md, unzip_dir, logging_on)
        self.api = Fmi3MEApi if self.api is Fmi3Api else Fmi2MEApi
        self.states = [s.name for s, _ in pairs]
        self.state_index = {s: k for k, s in enumerate(self.states)}
        self.derivative_vrs = [d.valueReference for _, d in pairs]
        self.state_vrs = [s.valueReference for s, _ in pairs]
        self.state_variables = set(self.states)
        self.nx = len(pairs)
        self.pending_states: dict[int, float] = {}
        self.stop_time = math.inf
        self.x = [0.0] * self.nx
        self._now = self._at = None  # the time and states set in the FMU (None: unknown)
        self._solver = None
        self._substeps = {}
        self.needs_completed = bool(md.modelExchange.needsCompletedIntegratorStep)

    # -- model structure -------------------------------------------------------
    def depends_on_inputs(self, var_name: str) -> bool:
        """A continuous state never depends directly on an input."""
        if var_name in self.state_index:
            return False
        return super().depends_on_inputs(var_name)

    # -- FMI -------------------------------------------------------------------
    interface = "modelExchange"

    def load(self, slave_class):
        """FMPy's ``FMU2Model`` / ``FMU3Model`` (the adapter asks for the slave)."""
        from fmpy.fmi2 import FMU2Model
        from fmpy.fmi3 import FMU3Model
        return super().load(FMU3Model if self.api is Fmi3MEApi else FMU2Model)

    def instantiate(self) -> None:
        super().instantiate()
        names = _FUNCTIONS[self.api.version]
        self._names = names
        dll = self.dll
        self.f_set_time = getattr(dll, names["set_time"])
        self.f_set_states = getattr(dll, names["set_states"])
        self.f_derivatives = getattr(dll, names["derivatives"])
        self.f_get_states = getattr(dll, names["get_states"])
        self.f_nominals = getattr(dll, names["nominals"])
        self.f_completed = getattr(dll, names["completed"])
        n = max(1, self.nx)
        self.xbuf = (c_double * n)()
        self.dxbuf = (c_double * n)()
        self._enter = (c_bool if self.api is Fmi3MEApi else c_int)()
        self._terminate = (c_bool if self.api is Fmi3MEApi else c_int)()
        self.step_args = ()
        self.f_do_step = self._rk4_step if self.integrator.method == "rk4" else self._cvode_step
        self.do_step_name = f"integration by the master ({self.integrator.describe()})"

    def reset(self) -> None:
        self._solver = None
        self._now = self._at = None
        self.pending_states.clear()
        super().reset()

    def event_iteration(self, t: float, update, call: str) -> None:
        """The event iteration after initialization; a time event before the stop time or
        ``terminateSimulation`` is refused."""
        from fmpy.fmi1 import FMICallException
        for _ in range(MAX_EVENT_ITERATIONS):
            try:
                need, terminate, _, _, defined, next_time = update(self.fmu)
            except FMICallException as exc:
                raise self.fail(call, exc.status, t) from None
            if terminate:
                raise ModelExchangeRefused(self.name, t, call, "the FMU asked to terminate the "
                                           "simulation (terminateSimulation) in its initial "
                                           "event update", self.messages)
            if defined and next_time <= self.stop_time * (1.0 + 1e-12):
                raise EventNotSupported(self.name, t, call,
                                        f"the FMU announces a time event at t = {next_time!r} s",
                                        self.messages)
            if not need:
                return
        raise ModelExchangeRefused(self.name, t, call, f"the event iteration after "
                                   f"initialization did not converge in {MAX_EVENT_ITERATIONS} "
                                   f"rounds", self.messages)

    def _check(self, status: int, which: str, t: float) -> None:
        if status > 1:
            raise self.fail(self._names[which], status, t)

    def start_continuous(self, t0: float) -> None:
        """In Continuous-Time Mode after initialization: the states given as start values
        set, the state vector read."""
        if self.nx == 0:
            return
        self._check(self.f_get_states(self.component, self.xbuf, self.nx), "get_states", t0)
        if self.pending_states:
            for k, v in self.pending_states.items():
                self.xbuf[k] = v
            self._check(self.f_set_states(self.component, self.xbuf, self.nx), "set_states", t0)
        self.x = list(self.xbuf[:self.nx])
        self._now, self._at = t0, self.x  # what the FMU holds

    # -- integration -----------------------------------------------------------
    def _end_step(self, t: float, t_end: float, x: list) -> int:
        """The state at ``t_end`` set in the FMU (non-finite: diverged), the step
        completed."""
        if not all(math.isfinite(v) for v in x):
            self.log(3, LOG_DIVERGED, f"the continuous states became non-finite in the step "
                                      f"from t = {t!r} s to {t_end!r} s: "
                                      + ", ".join(f"{n} = {v!r}" for n, v in zip(self.states, x)))
            raise self.fail(self.do_step_name, 3, t, "the continuous states became non-finite")
        comp = self.component
        if t_end != self._now:
            self._check(self.f_set_time(comp, t_end), "set_time", t_end)
            self._now = t_end
        if x is not self._at:
            self.xbuf[:] = x
            self._check(self.f_set_states(comp, self.xbuf, self.nx), "set_states", t_end)
            self._at = x
        self.x = x
        if self.needs_completed:
            s = self.f_completed(comp, True, byref(self._enter), byref(self._terminate))
            self._check(s, "completed", t_end)
            if self._terminate.value:
                raise ModelExchangeRefused(self.name, t_end, self._names["completed"],
                                           "the FMU asked to terminate the simulation "
                                           "(terminateSimulation)", self.messages)
            if self._enter.value:
                raise EventNotSupported(self.name, t_end, self._names["completed"],
                                        "the FMU asks for Event Mode after an integrator step "
                                        "(a step event)", self.messages)
        return 0

    def _rk4_step(self, comp, t: float, h: float, *_) -> int:
        """RK4 over ``[t, t + h]``: the operation order of
        :func:`tpsmc.runtime.integrate.rk4_step` on the substeps of
        :func:`tpsmc.runtime.integrate.n_substeps`.  Each stage sets the time and the
        states and gets the derivatives; a time or state the FMU holds already is not set
        again (the second stage's time is the third's, the first stage of a step is the
        end of the last)."""
        if self.nx == 0:
            return self._end_step(t, t + h, [])
        n = self._substeps.get(h)
        if n is None:
            try:
                n = n_substeps(h, self.integrator.internal_step)
            except ValueError as exc:
                raise self.fail(self.do_step_name, 3, t, str(exc)) from None
            self._substeps = {h: n}
        dt = h / n
        half = 0.5 * dt
        sixth = dt / 6.0
        set_time, set_states, derivatives = self.f_set_time, self.f_set_states, \
            self.f_derivatives
        xb, db, nx = self.xbuf, self.dxbuf, self.nx
        x, now, at = self.x, self._now, self._at
        for i in range(n):
            ti = t + i * dt
            tm = ti + half
            te = ti + dt
            if ti != now and (s := set_time(comp, ti)) > 1:
                self._failed("set_time", ti, s)
            if x is not at:
                xb[:] = x
                if (s := set_states(comp, xb, nx)) > 1:
                    self._failed("set_states", ti, s)
            if (s := derivatives(comp, db, nx)) > 1:
                self._failed("derivatives", ti, s)
            k1 = db[:]
            if (s := set_time(comp, tm)) > 1:
                self._failed("set_time", tm, s)
            xb[:] = [a + half * b for a, b in zip(x, k1)]
            if (s := set_states(comp, xb, nx)) > 1 or (s := derivatives(comp, db, nx)) > 1:
                self._failed("derivatives", tm, s)
            k2 = db[:]
            xb[:] = [a + half * b for a, b in zip(x, k2)]
            if (s := set_states(comp, xb, nx)) > 1 or (s := derivatives(comp, db, nx)) > 1:
                self._failed("derivatives", tm, s)
            k3 = db[:]
            if (s := set_time(comp, te)) > 1:
                self._failed("set_time", te, s)
            xb[:] = [a + dt * b for a, b in zip(x, k3)]
            if (s := set_states(comp, xb, nx)) > 1 or (s := derivatives(comp, db, nx)) > 1:
                self._failed("derivatives", te, s)
            k4 = db[:]
            x = [a + sixth * (b1 + 2.0 * (b2 + b3) + b4)
                 for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]
            now, at = te, None  # the FMU holds the last stage's states
        self._now, self._at = now, at
        return self._end_step(t, t + h, x)

    def _failed(self, which: str, t: float, status: int):
        """Raise the failure of the raw call ``which`` at ``t`` (its status and the FMU's
        log; set_states and derivatives are reported together, as one evaluation)."""
        names = self._names
        call = names[which] if which != "derivatives" else \
            f"{names['set_states']}/{names['derivatives']}"
        raise self.fail(call, status, t, "in the master's RK4 integration")

    def _cvode(self, t: float):
        """FMPy's CVODE solver over this instance (created on the first step of a run)."""
        from fmpy.sundials import CVodeSolver

        comp, nx = self.component, self.nx

        def get_x(px, n):
            self._check(self.f_get_states(comp, px, n), "get_states", t)

        def set_x(px, n):
            self._check(self.f_set_states(comp, px, n), "set_states", t)

        def get_dx(px, n):
            self._check(self.f_derivatives(comp, px, n), "derivatives", t)

        def get_nominals(px, n):
            self._check(self.f_nominals(comp, px, n), "nominals", t)

        def set_time(tt):
            self._check(self.f_set_time(comp, tt), "set_time", tt)

        class _NoInput:
            @staticmethod
            def apply(*_):
                pass

        return CVodeSolver(nx=nx, nz=0, get_x=get_x, set_x=set_x, get_dx=get_dx,
                           get_z=lambda *_: None, get_nominals=get_nominals,
                           set_time=set_time, input=_NoInput(), startTime=t,
                           maxStep=self.integrator.internal_step,
                           relativeTolerance=self.integrator.tolerance)

    def _cvode_step(self, comp, t: float, h: float, *_) -> int:
        """CVODE over ``[t, t + h]``, restarted at ``t`` (the inputs changed)."""
        if self.nx == 0:
            return self._end_step(t, t + h, [])
        self.xbuf[:] = self.x
        self._check(self.f_set_states(comp, self.xbuf, self.nx), "set_states", t)
        self._now = self._at = None
        try:
            if self._solver is None:
                self._solver = self._cvode(t)
            else:
                self._solver.reset(t)
            self._solver.step(t, t + h)
        except FMUCallError:
            raise
        except Exception as exc:  # noqa: BLE001 - FMPy's solver raises plain exceptions
            raise self.fail("CVode", 3, t, f"{type(exc).__name__}: {exc}") from None
        self._check(self.f_get_states(comp, self.xbuf, self.nx), "get_states", t + h)
        self._now = self._at = None  # the solver set both
        return self._end_step(t, t + h, list(self.xbuf[:self.nx]))

