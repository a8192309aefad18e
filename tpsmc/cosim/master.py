"""A fixed-step co-simulation master over FMPy's ``FMU2Slave`` and ``FMU3Slave``.

:class:`CoSimulation` connects any set of FMI 2.0 and FMI 3.0 co-simulation
FMUs, runs them with a fixed communication step and records chosen variables
into a result table.  Model Exchange FMUs take part too: the master integrates
them itself over each communication step (``model_exchange``,
:mod:`tpsmc.cosim.model_exchange`).  It is generic: nothing in it knows the controller and
plant of this project; :func:`tpsmc.cosim.closed_loop.closed_loop` is the thin layer
that wires those two.

FMI versions
------------
One master; what differs per version is a small adapter
(:class:`~tpsmc.cosim.fmi.Fmi2Api`, :class:`~tpsmc.cosim.fmi.Fmi3Api`: instantiation and
logger, the experiment setup, the raw get, set and doStep functions).  An FMI 3.0 array variable is seen element by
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
    initial outputs (what ``fmpy.ssp.simulation.simulate_ssp`` does);
    ``initial_inputs="propagate"`` first propagates the initial outputs along
    the connections at ``t0``, source before destination (the Gauss-Seidel
    exchange of ``t0``, as libcosim, Ecos and fmu-manipulation-toolbox's
    container do in initialization).
``algorithm="sequential"``
    Instance by instance in ``order``: set the instance's inputs from the
    latest values of their sources, ``doStep(t_k, h)``, read its outputs.  An
    instance after its source gets the source's value at ``t_{k+1}`` for its
    step from ``t_k`` (PathSim's co-simulation blocks, in block order); one
    before its source gets the value at ``t_k`` (computed from the source's
    inputs of ``t_{k-1}`` for a direct-feedthrough output).  Recorded as for
    Jacobi; ``initial_inputs`` as for Jacobi.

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

import math
import shutil
import tempfile
import time as _time
from pathlib import Path
from typing import Iterable, Mapping

import numpy as np

from ..result import MAX_STEPS, SimulationResult, step_count
from .fmi import (ConfigurationError, CoSimulationError, FMUCallError, FMUInstance, TypedIO,
                  UnknownVariableError)
from .system import (Connection, SystemVariables, is_instance_name, parse_connections,
                     split_name)

__all__ = ["CoSimulation", "simulate_fmus"]

_ALGORITHMS = ("gauss-seidel", "jacobi", "sequential")
_INITIAL_INPUTS = ("exchange", "zero", "propagate")
_ON_ERROR = ("raise", "return")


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
    algorithm : {"gauss-seidel", "jacobi", "sequential"}
        See the module documentation (docs/hosts.md: the order of each host).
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
    model_exchange : mapping of str -> tpsmc.cosim.model_exchange.Integrator, optional
        Instances run through their Model Exchange interface, integrated by the
        master with the given integrator over each communication step (RK4 on
        substeps, or CVODE); the FMU must have no events
        (:mod:`tpsmc.cosim.model_exchange`).  Their continuous states may be given
        start values whatever their causality (set in Continuous-Time Mode).
    states : mapping of str -> list of str, optional
        Variables of an instance that are its states: they never depend directly on
        its inputs, and they may be the source of a connection whatever their
        causality (a plant's local states).  The continuous states of a Model
        Exchange instance are states without being named here.
    initial_inputs : {"exchange", "zero", "propagate"}
        Jacobi and sequential: the inputs of the first step come from the initial
        outputs ("exchange"), are 0 ("zero", as ``fmpy``'s SSP simulator), or the
        initial outputs propagated along the connections at ``t0``, sources first
        ("propagate": an algebraic loop is then an error).
    logging_on : bool
        Instantiate with ``loggingOn`` so that the FMUs' messages reach the
        logger callback (needed for the error reports).
    meta : dict, optional
        Copied into every result's ``meta``.
    max_steps : int
        Most communication steps of a run (default :data:`tpsmc.result.MAX_STEPS`),
        checked before anything is allocated (:func:`tpsmc.result.step_count`).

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
                 meta: dict | None = None, max_steps: int = MAX_STEPS,
                 model_exchange: Mapping | None = None, states: Mapping | None = None):
        from .archive import extract, read_model_description
        from .model_exchange import MEInstance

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
        self._instances: dict[str, FMUInstance] = {}
        self._closed = False
        self._runs = 0
        model_exchange = dict(model_exchange or {})
        states = {k: list(v) for k, v in dict(states or {}).items()}
        try:
            unknown = sorted(set(model_exchange) - set(instances)) + \
                sorted(set(states) - set(instances))
            if unknown:
                raise ConfigurationError(f"model_exchange and states name instances that do "
                                         f"not exist: {unknown}; instances: {list(instances)}")
            extracted: dict[Path, tuple] = {}
            for name, path in instances.items():
                if not is_instance_name(name):
                    raise ConfigurationError(
                        f"instance name {name!r} is not allowed: use an identifier "
                        f"(letters, digits, '_'; no '.')")
                p = Path(path)
                if not p.exists():
                    raise ConfigurationError(f"FMU of instance {name!r} not found: {str(p)!r}")
                key = p.resolve()
                if key not in extracted:
                    md = read_model_description(p)
                    kind = "model exchange" if name in model_exchange else "co-simulation"
                    interface = md.modelExchange if name in model_exchange else md.coSimulation
                    if not (md.fmiVersion == "2.0" or md.fmiVersion.startswith("3.")) \
                            or interface is None:
                        raise ConfigurationError(
                            f"FMU of instance {name!r} ({p}) must be an FMI 2.0 or 3.0 "
                            f"{kind} FMU, got fmiVersion {md.fmiVersion!r}"
                            + ("" if interface is not None else
                               f" without {kind.title().replace(' ', '')}"))
                    if p.is_dir():
                        unzip = str(p)
                    else:
                        unzip = extract(p, Path(self._tmp) / f"{len(extracted)}_{p.stem}")
                    extracted[key] = (md, str(unzip))
                md, unzip = extracted[key]
                if name in model_exchange:
                    inst = MEInstance(name, p, md, unzip, logging_on, model_exchange[name])
                else:
                    inst = FMUInstance(name, p, md, unzip, logging_on)
                inst.state_variables = inst.state_variables | set(states.get(name, ()))
                self._instances[name] = inst
            self.system = SystemVariables(
                {n: i.variables for n, i in self._instances.items()},
                states={n: i.state_variables for n, i in self._instances.items()},
                settable_states={n: set(i.states) for n, i in self._instances.items()
                                 if isinstance(i, MEInstance)})
            self.connections = self.system.check_connections(parse_connections(connections))
            self.order = self._check_order(order)
            if algorithm != "gauss-seidel" and initial_inputs == "propagate":
                self._propagation_order = self._feedthrough_order()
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
            si, sv = split_name(c.source)
            di, _ = split_name(c.destination)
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
        return self._feedthrough_order()

    def _feedthrough_order(self) -> list[str]:
        """The topological order of the direct-feedthrough graph (ties: instances without
        direct feedthrough first, then declaration order); an algebraic loop is an error."""
        names = list(self._instances)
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
                io, index = TypedIO.of(inst, io_type, vs)
                inst.read_io[io_type] = io
                inst.read_index.update(index)
            inst.read_vars = reads[name]
            all_read = [v for vs in reads[name].values() for v in vs]
            feed = any(inst.depends_on_inputs(v.name) for v in all_read)
            backward = False
            for c in self.connections:
                si, _ = split_name(c.source)
                di, _ = split_name(c.destination)
                if si == name and pos[di] <= pos[si]:
                    backward = True
            if self.algorithm != "gauss-seidel":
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
                di, dv_name = split_name(c.destination)
                if di != name:
                    continue
                si, sv_name = split_name(c.source)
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
                if inst.api.version == "3.0":  # every element of the arrays concerned
                    vrs = {dv.valueReference for dv in targets}
                    covered = [e for e in inst.variables.values() if e.valueReference in vrs]
                else:
                    covered = targets
                io, index = TypedIO.of(inst, io_type, covered)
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
        lines = [f"algorithm: {self.algorithm}; order: {' -> '.join(self.order)}; "
                 f"initial inputs: {self.initial_inputs}"]
        for name in self.order:
            inst = self._instances[name]
            ins = [c.source + " -> " + c.destination for c in self.connections
                   if split_name(c.destination)[0] == name]
            what = ["set " + ", ".join(ins)] if ins else []
            if self.algorithm == "sequential":
                what.append("doStep")
                if inst.read_after_step:
                    what.append("read outputs")
                lines.append(f"  {name}: " + "; ".join(what))
                continue
            if inst.read_in_exchange:
                what.append("read outputs")
            lines.append(f"  exchange {name}: " + ("; ".join(what) or "-"))
        if self.algorithm != "sequential":
            for name in self.order:
                inst = self._instances[name]
                lines.append(f"  doStep {name}" + ("; read outputs" if inst.read_after_step
                                                   else ""))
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
    def _set_ops(inst: FMUInstance) -> list:
        return [(inst.input_map[t], inst, inst.functions(t)[1], io.args(inst.component), io.buf,
                 inst.functions(t)[3]) for t, io in inst.input_io.items()]

    @staticmethod
    def _read_ops(inst: FMUInstance) -> list:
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
    def _fill_inputs(inst: FMUInstance, values: dict) -> None:
        """The unconnected elements of an FMI 3.0 input array: this run's start value,
        else the model description's."""
        from ..runtime.variables import check_value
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
            gs = self.algorithm == "gauss-seidel"
            if self.algorithm != "gauss-seidel" and self.initial_inputs == "propagate":
                # the start values propagated along the connections at t0, source before
                # destination, as a host does in initialization mode
                execute([op for name in self._propagation_order
                         for op in self._set_ops(self._instances[name])
                         + self._read_ops(self._instances[name])], t0)
            # one communication step: stages of (inputs to set, instances to step,
            # outputs to read after them)
            if self.algorithm == "sequential":
                stages = [(self._set_ops(inst), [inst], self._read_ops(inst)) for inst in insts]
            else:
                sets = [] if gs else [op for inst in insts for op in self._set_ops(inst)]
                reads = [op for inst in insts if inst.read_after_step
                         for op in self._read_ops(inst)]
                stages = [(sets, insts, reads)]
            stages = [(sets, [(inst, inst.f_do_step, inst.component, inst.step_args)
                              for inst in group], reads) for sets, group, reads in stages]
            exchange = [op for inst in insts for op in
                        self._set_ops(inst) + (self._read_ops(inst) if inst.read_in_exchange
                                               else [])] if gs else []
            zero_first = not gs and self.initial_inputs == "zero"
            flat = data.reshape(-1)  # row k, column j at flat[k * ncol + j]
            rec_items = [(j, buf, idx) for j, (buf, idx) in enumerate(rec, 1)]
            for k in range(n_steps + 1):
                t = t0 + k * h
                if gs:
                    execute(exchange, t)
                base = k * ncol
                flat[base] = t
                for j, buf, idx in rec_items:
                    flat[base + j] = buf[idx]
                rows = k + 1
                if k == n_steps:
                    break
                for sets, steps, reads in stages:
                    if k == 0 and zero_first:
                        self._zero(sets, t)
                    else:
                        execute(sets, t)
                    for inst, do_step, comp, extra in steps:
                        s = do_step(comp, t, h, *extra) if extra else do_step(comp, t, h, 1)
                        if s > 1:
                            raise inst.fail(inst.do_step_name, s, t, f"step size {h!r} s")
                        if extra and inst.step_flags[1].value:
                            raise inst.fail(inst.do_step_name, s, t, "the FMU asked to "
                                            "terminate the simulation (terminateSimulation)")
                    execute(reads, t + h)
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
