"""SSP 1.0 export of a system of FMUs, and a run through FMPy's SSP simulator.

:func:`export_ssp` writes an SSP archive (a zip) that
``fmpy.ssp.simulation.simulate_ssp`` can read and simulate::

    SystemStructure.ssd          SSP 1.0 system: one Component per FMU instance, its
                                 Connectors (connected inputs, connected and exported
                                 outputs), the Connections, and a ParameterBinding of
                                 the system to the parameter file below
    resources/<stem>.fmu         the FMUs
    resources/parameters.ssv     SSV 1.0 ParameterSet: "instance.variable" -> value

:func:`export_closed_loop_ssp` does this for the controller and plant FMUs and
a scenario (every plant parameter, the sliding-mode constants, the PDC gains
and the reference: :func:`tpsmc.cosim.closed_loop.closed_loop_start_values`).

What FMPy 0.3.32's SSP simulator does (``fmpy/ssp/simulation.py``), and what
:func:`simulate_ssp` does about it:

* It reads the SSD (validated against the SSP 1.0 schema) but does not apply
  its ParameterBindings itself; it applies a ``parameter_set`` argument
  (names ``"component.variable"``) before initialization.  :func:`simulate_ssp`
  passes the archive's own parameter file.
* It is a fixed-step Jacobi loop: every component steps with the values its
  input connectors received after the previous step; **every connector
  starts at 0.0**, so the first step of every component sees zero inputs (not
  the initial outputs of its sources).  :class:`tpsmc.cosim.master.CoSimulation`
  with ``algorithm="jacobi", initial_inputs="zero"`` reproduces this loop.
* It records every connector after each step but labels the row with the
  step's start time, and its time is a running sum (``time += step``).
  :func:`simulate_ssp` relabels row ``j`` with ``t0 + (j + 1) h`` (the time
  the values belong to) and stops after exactly ``N`` steps (it passes a stop
  time half a step before ``t0 + N h``, so the running sum cannot add a step).
  The doStep times keep FMPy's running sum (round-off from ``t0 + k h``).

For the closed loop the zero start matters: the controller's first sample is
``x = 0`` instead of ``x(0)``, and the plant's first input ``u = 0``.  With the
conventional surface (``fig12``) that is a one-step perturbation and the
Jacobi delay an O(h) deviation from the Gauss-Seidel master; with the integral
surface (11) the controller takes ``x(t0) = 0`` into the surface, so ``sigma``
starts at about ``C x(0)`` instead of 0: a reaching phase that the integral
surface exists to avoid (see ``docs/cosimulation.md`` and the tests).  Use the
master or the container FMU for the integral surface.
"""

from __future__ import annotations

import math
import time as _time
import zipfile
from pathlib import Path
from typing import Mapping
from xml.etree import ElementTree as ET

import numpy as np

from ..result import MAX_STEPS, SimulationResult, step_count
from .closed_loop import (check_closed_loop_fmus, closed_loop_layout, closed_loop_start_values,
                          closed_loop_wiring)
from .fmi import ConfigurationError
from .system import SystemVariables, parse_connections

__all__ = ["export_ssp", "export_closed_loop_ssp", "simulate_ssp", "simulate_closed_loop_ssp",
           "read_parameters", "PARAMETER_FILE", "NS"]

#: Namespaces of SSP 1.0.
NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
}
#: Path of the parameter file inside the archive.
PARAMETER_FILE = "resources/parameters.ssv"
#: Why FMI 3.0 components are refused (export and simulation).
_FMI3_REFUSAL = ("it is an FMI 3.0 FMU: the SSP export does not support FMI 3.0, because "
                 "FMPy's SSP simulation (fmpy.ssp) instantiates every FMU as FMI 1.0 or 2.0 "
                 "(FMU2Slave); use FMI 2.0 FMUs")

for _p, _u in NS.items():
    ET.register_namespace(_p, _u)


def _q(prefix: str, tag: str) -> str:
    return f"{{{NS[prefix]}}}{tag}"


def _literal(kind: str, value) -> str:
    if kind == "Real":
        v = float(value)
        if not math.isfinite(v):
            raise ConfigurationError(f"SSV cannot hold the non-finite value {value!r}")
        return repr(v)
    if kind == "Integer":
        return str(int(value))
    if kind == "Boolean":
        return "true" if value else "false"
    return str(value)


def export_ssp(path, instances: Mapping[str, object], connections=(), *,
               parameters: Mapping | None = None, outputs=None, name: str = "System",
               start_time: float = 0.0, stop_time: float | None = None,
               description: str | None = None) -> Path:
    """Write an SSP 1.0 archive of connected FMUs.

    Parameters
    ----------
    path : path
        The ``.ssp`` file to write (its folder is created).
    instances : mapping of str -> path
        Component name -> FMU file.
    connections : iterable or mapping
        As for :class:`tpsmc.cosim.master.CoSimulation` (``("a.y", "b.u")`` pairs ...).
    parameters : mapping, optional
        ``{"component.variable": value}``, written to ``resources/parameters.ssv``
        and bound to the system.
    outputs : list of str, optional
        Further output variables ``"component.variable"`` to expose as output
        connectors (FMPy's simulator records every connector).  Default: every
        output of every component.
    name : str
        System name.
    start_time, stop_time : float
        The SSD's DefaultExperiment.
    description : str, optional

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    tpsmc.cosim.master.ConfigurationError
        Unknown names (with close matches), bad connections or values.
    """
    path = Path(path)
    # validate everything with the master's checks (names, causalities, types, values)
    check = _Checker(instances, connections, parameters or {}, outputs)
    conns, params, outs, models = check.conns, check.params, check.outputs, check.models

    sources = {}
    for comp, fmu in instances.items():
        stem = Path(fmu).stem
        if stem in sources.values() and sources.get(comp) != stem:
            stem = f"{comp}_{stem}"
        sources[comp] = stem

    root = ET.Element(_q("ssd", "SystemStructureDescription"), {"version": "1.0", "name": name})
    system = ET.SubElement(root, _q("ssd", "System"), {"name": name})
    if description:
        system.set("description", description)
    if params:
        bindings = ET.SubElement(system, _q("ssd", "ParameterBindings"))
        ET.SubElement(bindings, _q("ssd", "ParameterBinding"), {"source": PARAMETER_FILE})
    elements = ET.SubElement(system, _q("ssd", "Elements"))
    for comp in instances:
        el = ET.SubElement(elements, _q("ssd", "Component"),
                           {"name": comp, "source": f"resources/{sources[comp]}.fmu",
                            "type": "application/x-fmu-sharedlibrary"})
        connectors = ET.SubElement(el, _q("ssd", "Connectors"))
        names = [c.destination.split(".", 1)[1] for c in conns if c.destination.split(".", 1)[0] == comp]
        kinds = [("input", n) for n in names]
        seen = set()
        for full in [c.source for c in conns] + outs:
            ci, var = full.split(".", 1)
            if ci == comp and var not in seen:
                seen.add(var)
                kinds.append(("output", var))
        for kind, var in kinds:
            v = models[comp][var]
            con = ET.SubElement(connectors, _q("ssd", "Connector"), {"name": var, "kind": kind})
            t = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer",
                 "Boolean": "Boolean"}[v.type]
            ET.SubElement(con, _q("ssc", t))
        if not len(connectors):
            el.remove(connectors)
    if conns:
        cons = ET.SubElement(system, _q("ssd", "Connections"))
        for c in conns:
            si, sv = c.source.split(".", 1)
            di, dv = c.destination.split(".", 1)
            ET.SubElement(cons, _q("ssd", "Connection"),
                          {"startElement": si, "startConnector": sv,
                           "endElement": di, "endConnector": dv})
    exp = {"startTime": repr(float(start_time))}
    if stop_time is not None:
        exp["stopTime"] = repr(float(stop_time))
    ET.SubElement(root, _q("ssd", "DefaultExperiment"), exp)

    ssd = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
    ssv = None
    if params:
        ps = ET.Element(_q("ssv", "ParameterSet"), {"version": "1.0", "name": f"{name} parameters"})
        plist = ET.SubElement(ps, _q("ssv", "Parameters"))
        for full, (kind, value) in params.items():
            p = ET.SubElement(plist, _q("ssv", "Parameter"), {"name": full})
            ET.SubElement(p, _q("ssv", kind), {"value": _literal(kind, value)})
        ssv = ET.tostring(ps, encoding="UTF-8", xml_declaration=True)

    from ..output import atomic_file

    with atomic_file(path) as f, zipfile.ZipFile(f, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("SystemStructure.ssd", ssd)
        if ssv is not None:
            zf.writestr(PARAMETER_FILE, ssv)
        written = set()
        for comp, fmu in instances.items():
            if sources[comp] not in written:
                zf.write(Path(fmu), f"resources/{sources[comp]}.fmu")
                written.add(sources[comp])
    return path


class _Checker:
    """Validate an SSP export against the FMUs' model descriptions (no instantiation)."""

    def __init__(self, instances, connections, parameters, outputs):
        from .archive import read_model_description
        from .fmi import CONNECTION_KIND
        from .system import is_instance_name

        if not isinstance(instances, Mapping) or not instances:
            raise ConfigurationError(
                f"instances must be a non-empty mapping of name -> FMU path, got {instances!r}")
        models = {}
        for comp, fmu in instances.items():
            if not is_instance_name(comp):
                raise ConfigurationError(f"component name {comp!r} is not allowed: use an identifier")
            p = Path(fmu)
            if not p.is_file():
                raise ConfigurationError(f"FMU of component {comp!r} not found: {str(p)!r}")
            md = read_model_description(p)
            if md.fmiVersion.startswith("3."):
                raise ConfigurationError(f"FMU of component {comp!r} ({p}): {_FMI3_REFUSAL}")
            models[comp] = {v.name: v for v in md.modelVariables}
        self.models = models
        system = SystemVariables(models)
        self.conns = system.check_connections(parse_connections(connections))
        self.params = {}
        for comp, items in system.resolve_values(parameters).items():
            for v, value in items:
                kind = "String" if v.type == "String" else CONNECTION_KIND[v.type]
                self.params[f"{comp}.{v.name}"] = (kind, value)
        if outputs is None:
            outputs = system.variable_names("output")
        self.outputs = []
        for full in outputs:
            comp, v = system.variable(full)
            if v.causality != "output":
                raise ConfigurationError(f"{full!r} is not an output (causality {v.causality!r})")
            self.outputs.append(full)


def export_closed_loop_ssp(build_result_or_paths, scenario, path, *, design=None) -> Path:
    """The controller and plant FMUs with the connections and start values of ``scenario``.

    Parameters
    ----------
    build_result_or_paths : tpsmc.export.BuildResult or (controller, plant)
    scenario : tpsmc.scenario.Scenario
    path : path
        The ``.ssp`` to write.
    design : tpsmc.scenario.Design, optional
        Default ``scenario.design()`` (its gains become ``controller.K[i,j]``).

    Returns
    -------
    Path
    """
    design = scenario.design() if design is None else design
    ctrl, plant = check_closed_loop_fmus(build_result_or_paths, scenario, design)
    wiring = closed_loop_wiring(scenario.plant.n_states, scenario.plant.n_inputs)
    return export_ssp(path, {"plant": plant, "controller": ctrl}, wiring.connections,
                      parameters=closed_loop_start_values(scenario, design),
                      outputs=wiring.outputs,
                      name=f"tpsmc_{scenario.name}", start_time=0.0, stop_time=scenario.stop_time,
                      description=f"tpsmc closed loop, scenario {scenario.name}: "
                                  f"{scenario.title} (communication step {scenario.step!r} s)")


def read_parameters(path) -> dict:
    """``{"component.variable": value}`` of the archive's parameter file.

    Each value is read with its SSV type (Real, Integer, Boolean, String,
    Enumeration) through :func:`tpsmc.runtime.variables.check_value`, the master's
    check: an Integer beyond 32 bits or a non-finite Real is an error here, not a
    wrapped value later.

    Raises
    ------
    tpsmc.cosim.archive.ArchiveError
        Not an SSP archive, a bad entry name, a parameter file that is not
        well-formed XML or holds a value that is not of its type.
    """
    from .archive import ArchiveError, open_archive, read_member
    from ..runtime.variables import check_value

    where = f"SSP {str(path)!r}"
    with open_archive(path, "SSP") as zf:
        data = read_member(zf, PARAMETER_FILE, where, required=False)
    if data is None:
        return {}
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise ArchiveError(f"{where}: {PARAMETER_FILE} is not well-formed XML ({exc})") from None
    out = {}
    for p in root.iter(_q("ssv", "Parameter")):
        name = p.get("name")
        if not name:
            raise ArchiveError(f"{where}: {PARAMETER_FILE} has a Parameter without a name")
        for child in p:
            kind = child.tag.split("}", 1)[-1]
            raw = child.get("value")
            if raw is None or kind not in ("Real", "Integer", "Boolean", "String", "Enumeration"):
                raise ArchiveError(f"{where}: {PARAMETER_FILE}: parameter {name!r} has no value "
                                   f"of a type Real, Integer, Boolean, String or Enumeration")
            try:
                out[name] = check_value(name, kind, raw)
            except ValueError as exc:
                raise ArchiveError(f"{where}: {PARAMETER_FILE}: {exc}") from None
    return out


def simulate_ssp(path, *, step: float, stop_time: float, start_time: float = 0.0,
                 parameters: Mapping | None = None,
                 max_steps: int = MAX_STEPS) -> SimulationResult:
    """Run an SSP with ``fmpy.ssp.simulation.simulate_ssp`` (fixed-step Jacobi).

    Parameters
    ----------
    path : path
        An SSP archive (e.g. from :func:`export_ssp`).
    step, stop_time, start_time : float
        ``stop_time - start_time`` must be a whole number ``N`` of steps.
    parameters : mapping, optional
        Values over the archive's parameter file (``"component.variable"``); every
        value is checked with :meth:`tpsmc.cosim.master.SystemVariables.coerce` against the
        components' variables.
    max_steps : int
        Most steps (default :data:`tpsmc.result.MAX_STEPS`).

    Returns
    -------
    SimulationResult
        FMPy's table (a column per connector, ``"component.connector"``) with
        ``time`` relabelled to ``t0 + (j + 1) h``: rows ``t_1 .. t_N`` (see the
        module documentation).  Errors of FMPy's loop propagate (it has no
        partial result).
    """
    from fmpy.ssp.simulation import simulate_ssp as _fmpy_simulate_ssp
    from fmpy.ssp.ssd import Parameter, ParameterSet

    n_steps = step_count(stop_time, step, start_time=start_time, max_steps=max_steps,
                         error=ConfigurationError, how_to_raise="simulate_ssp(..., max_steps=N)")
    h = float(step)
    from .archive import ssp_model_descriptions

    mds = ssp_model_descriptions(path)
    for comp, md in mds.items():
        if md.fmiVersion.startswith("3."):
            raise ConfigurationError(f"SSP {str(path)!r}, component {comp!r}: {_FMI3_REFUSAL}")
    system = SystemVariables({c: {v.name: v for v in md.modelVariables} for c, md in mds.items()})
    values = read_parameters(path)
    values.update(parameters or {})
    # every value through the master's check, against the components' variables
    checked = {f"{c}.{v.name}": value for c, items in system.resolve_values(values).items()
               for v, value in items}
    values = {name: checked[name] for name in values}
    pset = ParameterSet(name="tpsmc")
    for name, value in values.items():
        pset.parameters.append(Parameter(name=name, value=repr(value) if isinstance(value, float)
                                         else str(int(value)) if not isinstance(value, str) else value))
    started = _time.perf_counter()
    raw = _fmpy_simulate_ssp(str(path), start_time=float(start_time),
                             stop_time=float(start_time) + (n_steps - 0.5) * h, step_size=h,
                             parameter_set=pset)
    elapsed = _time.perf_counter() - started
    if len(raw) != n_steps:
        raise ConfigurationError(f"FMPy's SSP simulator made {len(raw)} steps, expected {n_steps}")
    table = np.empty(len(raw), dtype=[(c, float) for c in raw.dtype.names])
    for c in raw.dtype.names:
        table[c] = raw[c]
    table["time"] = float(start_time) + (np.arange(len(raw)) + 1) * h
    return SimulationResult(table, True, 0, "finished", None, elapsed,
                            {"engine": "ssp", "h": h, "stop_time": float(stop_time),
                             "t0": float(start_time), "n_steps": n_steps, "ssp": str(path)})


def simulate_closed_loop_ssp(path, scenario, *, step: float | None = None,
                             stop_time: float | None = None,
                             parameters: Mapping | None = None) -> SimulationResult:
    """:func:`simulate_ssp` of a closed-loop SSP, in the columns of :func:`tpsmc.simulate.simulate`.

    Rows ``t_1 .. t_N`` (FMPy's simulator records no row at ``t0``); ``parameters``
    (``"component.variable"``) override the archive's parameter file.
    """
    h = scenario.step if step is None else step
    stop = scenario.stop_time if stop_time is None else stop_time
    res = simulate_ssp(path, step=h, stop_time=stop, parameters=parameters,
                       max_steps=scenario.max_steps)
    res.table = closed_loop_layout(res.table, scenario)
    res.meta["scenario"] = scenario.name
    return res
