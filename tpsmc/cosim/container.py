"""The closed loop as one FMU: FMPy's container FMU around the controller and plant FMUs.

:func:`build_container` writes ``closed_loop.fmu``, an FMI 2.0 co-simulation
FMU made with ``fmpy.container_fmu`` (FMPy's native container binary, no
Python in the container itself; the two PythonFMU components run in the
host's interpreter as usual).  ``fmpy simulate closed_loop.fmu`` then runs the
scenario it was built for::

    fmpy simulate closed_loop.fmu --output-interval 0.001 --output-file out.csv

Container variables (value references in this order):

* ``time`` (independent; FMPy's container binary reserves value reference 0
  for it);
* outputs ``plant.x[1..n]``, ``plant.w``, ``controller.u``, ``controller.u_eq``,
  ``controller.u_as``, ``controller.sigma``, ``controller.k``;
* parameters: every start value of :func:`tpsmc.cosim.closed_loop.closed_loop_start_values`
  (``plant.d1``, ``controller.kbar``, ``controller.K[1,2]``, ``controller.ref_sin[1]``
  ...), each mapped to the component variable of that name, with the
  scenario's value as its start value.  The container sets these start
  values on the components before their initialization, so the paper's
  scenario is baked in, and ``--start-values controller.kbar 2`` changes it.

Stepping.  The container steps every component over its fixed internal step
(the scenario's communication step ``h``; a coarser ``--output-interval`` is
split into steps of ``h``) and after the steps copies the connections in
their listed order: ``plant.x[i] -> controller.x[i]`` first, then
``controller.u -> plant.u``.  The controller's outputs are computed from its
current inputs when read (direct feedthrough), so ``u`` is read after the new
``x`` is set: the exchange is the Gauss-Seidel exchange of
:class:`tpsmc.cosim.master.CoSimulation` and the container reproduces the master to
round-off.  The initial exchange happens in initialization mode, where the
components already hold their start values.

FMPy 0.3.32 quirks worked around here:

* the configuration writer copies a component variable's type ("Real") into
  ``container.json`` for connections, which the container binary refuses
  ("unknown variant `Real`"); connections are therefore built from copies of
  the variables typed "Float64";
* its model description gives every variable
  ``canHandleMultipleSetPerTimeInstant``, an attribute FMI 2.0 allows only in
  Model Exchange (this container is Co-Simulation only), and its archive holds
  a truncated copy of itself (``Container.zip``, zipped inside the folder being
  zipped).  :func:`build_container` rewrites the archive: the attribute
  removed, the stray file and the directory entries left out, the container
  binaries only for platforms every component has a binary for, reproducibly
  (sorted entries, fixed time stamps: :func:`tpsmc.export.model_description.write_fmu`).

The archive (:func:`container_entries`)::

    modelDescription.xml
    binaries/<platform>/container_fmu.{so,dll,dylib}   the platforms of all components
    resources/container.json                           FMPy's configuration
    resources/<component file stem>/...                every file of the component FMU
"""

from __future__ import annotations

import copy
import hashlib
import json
import tempfile
import uuid
import xml.etree.ElementTree as ET
from pathlib import Path

from ..runtime.variables import closed_loop_wiring
from .archive import read_model_description
from .closed_loop import check_closed_loop_fmus, closed_loop_start_values
from .fmi import ConfigurationError
from .system import SystemVariables

__all__ = ["build_container", "container_variables", "container_entries", "CONTAINER_FILE",
           "MODEL_EXCHANGE_ONLY"]

#: Default file name of the container FMU.
CONTAINER_FILE = "closed_loop.fmu"

#: ScalarVariable attributes FMI 2.0 defines for Model Exchange only.
MODEL_EXCHANGE_ONLY = ("canHandleMultipleSetPerTimeInstant",)

# FMI 2.0 platform folder -> file of FMPy's container binary
_CONTAINER_BINARIES = {"darwin64": "container_fmu.dylib", "linux64": "container_fmu.so",
                       "win64": "container_fmu.dll"}


def container_variables(scenario) -> tuple[list[str], dict]:
    """``(outputs, parameters)`` of the container for ``scenario``: FMU variable names."""
    wiring = closed_loop_wiring(scenario.plant.n_states, scenario.plant.n_inputs)
    return wiring.outputs, closed_loop_start_values(scenario)


def _platforms(files: dict) -> set:
    """The FMI 2.0 platforms an FMU's archive has a binary for."""
    return {name.split("/")[1] for name in files
            if name.startswith("binaries/") and name.count("/") == 2}


def container_entries(components: dict, platforms=None) -> list[str]:
    """The files of the container archive, sorted.

    Parameters
    ----------
    components : dict
        ``{file stem: {entry name: bytes}}`` of the component FMUs.
    platforms : iterable of str, optional
        Default: the platforms of :data:`_CONTAINER_BINARIES` that every
        component has a binary for.
    """
    if platforms is None:
        platforms = set(_CONTAINER_BINARIES)
        for files in components.values():
            platforms &= _platforms(files)
    names = ["modelDescription.xml", "resources/container.json"]
    names += [f"binaries/{p}/{_CONTAINER_BINARIES[p]}" for p in platforms]
    for stem, files in components.items():
        names += [f"resources/{stem}/{name}" for name in files]
    return sorted(names)


def _co_simulation_description(xml: bytes) -> bytes:
    """FMPy's model description without the Model-Exchange-only attributes."""
    root = ET.fromstring(xml)
    for var in root.iter("ScalarVariable"):
        for attr in MODEL_EXCHANGE_ONLY:
            var.attrib.pop(attr, None)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def _rewrite_archive(raw: Path, dest: Path, components: dict) -> None:
    """Write FMPy's container archive ``raw`` again at ``dest``, cleaned (module docstring)."""
    from ..export.model_description import read_fmu, write_fmu

    files = read_fmu(raw)
    wanted = container_entries(components)
    missing = sorted(set(wanted) - set(files))
    if missing:
        raise RuntimeError(f"FMPy's container archive lacks {missing}")
    entries = {name: files[name] for name in wanted}
    entries["modelDescription.xml"] = _co_simulation_description(entries["modelDescription.xml"])
    write_fmu(dest, entries)


def _literal(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    return repr(float(v))


def build_container(build_result_or_paths, scenario, path=None, *, design=None) -> Path:
    """Write the closed-loop container FMU of ``scenario``.

    Parameters
    ----------
    build_result_or_paths : tpsmc.export.BuildResult or (controller, plant)
        The two FMUs (their TP model must be the scenario's; the PDC gains and
        all other parameters are set from the scenario).
    scenario : tpsmc.scenario.Scenario
    path : path, optional
        Output file, default ``closed_loop.fmu`` next to the controller FMU.
    design : tpsmc.scenario.Design, optional
        Default ``scenario.design()``.

    Returns
    -------
    Path
        The container FMU.  It passes ``fmpy validate``.
    """
    from fmpy.container_fmu.cli import create_container_fmu
    from fmpy.container_fmu.config import Component, Configuration, Connection
    from fmpy.model_description import (CoSimulation, DefaultExperiment, ModelDescription,
                                        ModelVariable, Unknown)

    design = scenario.design() if design is None else design
    ctrl_path, plant_path = (p.resolve() for p in
                             check_closed_loop_fmus(build_result_or_paths, scenario, design))
    path = Path(path) if path is not None else ctrl_path.parent / CONTAINER_FILE
    wiring = closed_loop_wiring(scenario.plant.n_states, scenario.plant.n_inputs)
    h = float(scenario.step)
    outputs = wiring.outputs
    params = closed_loop_start_values(scenario, design)

    mds = {"controller": read_model_description(ctrl_path),
           "plant": read_model_description(plant_path)}
    for part, md in mds.items():
        if md.fmiVersion.startswith("3."):
            raise ConfigurationError(
                f"the {part} FMU {ctrl_path if part == 'controller' else plant_path} is an FMI "
                f"3.0 FMU: the container export does not support FMI 3.0 components; it writes "
                f"an FMI 2.0 container over FMPy's container FMU, whose FMI 2.0 container "
                f"loads FMI 2.0 components (and whose FMI 3.0 variant is not tested here); use "
                f"FMI 2.0 FMUs")
    comps = {"controller": Component(name="controller", filename=ctrl_path,
                                     modelDescription=mds["controller"]),
             "plant": Component(name="plant", filename=plant_path, modelDescription=mds["plant"])}
    if Path(ctrl_path).stem == Path(plant_path).stem:
        raise ConfigurationError("the controller and plant FMU files must have different names "
                                 "(the container extracts each into resources/<file stem>/)")
    cvars = {k: {v.name: v for v in md.modelVariables} for k, md in mds.items()}
    # every start value through the master's check (FMI type and range, declared bounds)
    coerced = {f"{inst}.{v.name}": value for inst, items in
               SystemVariables(cvars).resolve_values(params).items() for v, value in items}
    params = {name: coerced[name] for name in params}

    def comp_var(full):
        inst, name = full.split(".", 1)
        v = cvars[inst].get(name)
        if v is None:
            import difflib
            close = difflib.get_close_matches(name, list(cvars[inst]), n=3)
            raise ConfigurationError(f"the {inst} FMU has no variable {name!r}"
                                     + (f"; close matches: {close}" if close else ""))
        return comps[inst], v

    def f64(v):
        c = copy.copy(v)
        c.type = "Float64"
        return c

    variables = [ModelVariable(type="Real", variability="continuous", causality="independent",
                               name="time", description="simulation time")]
    mappings = {}
    unknowns = []
    for full in outputs:
        comp, v = comp_var(full)
        cv = ModelVariable(type=v.type, variability="continuous", causality="output",
                           initial="calculated", name=full, description=v.description,
                           unit=v.unit)
        variables.append(cv)
        mappings[cv] = [(comp, v)]
        unknowns.append(cv)
    for full, value in params.items():
        comp, v = comp_var(full)
        if v.causality != "parameter":
            raise ConfigurationError(f"{full} is not a parameter of the {comp.name} FMU")
        cv = ModelVariable(type=v.type, variability=v.variability, causality="parameter",
                           initial="exact", name=full, description=v.description, unit=v.unit,
                           start=_literal(value))
        variables.append(cv)
        mappings[cv] = [(comp, v)]

    connections = []
    for src, dst in wiring.connections:
        sc, sv = comp_var(src)
        dc, dv = comp_var(dst)
        connections.append(Connection(sc, [f64(sv)], dc, [f64(dv)]))

    units = {}
    for md in mds.values():
        for u in md.unitDefinitions:
            units.setdefault(u.name, u)
    used = {v.unit for v in variables if v.unit}
    digest = hashlib.sha256(json.dumps(
        {"controller": mds["controller"].guid, "plant": mds["plant"].guid,
         "params": {k: _literal(v) for k, v in params.items()}, "h": h,
         "stop": scenario.stop_time}, sort_keys=True).encode()).hexdigest()
    token = "{" + str(uuid.UUID(digest[:32])) + "}"
    md = ModelDescription(
        fmiVersion="2.0", modelName=f"TPSMC_ClosedLoop_{scenario.name}",
        instantiationToken=token,
        description=f"tpsmc closed loop (controller + plant FMUs in FMPy's container), scenario "
                    f"{scenario.name}: {scenario.title}",
        generationTool="tpsmc.cosim.container (fmpy.container_fmu)",
        variableNamingConvention="structured",
        unitDefinitions=[units[u] for u in sorted(used) if u in units],
        defaultExperiment=DefaultExperiment(startTime="0.0", stopTime=repr(float(scenario.stop_time)),
                                            stepSize=repr(h)),
        coSimulation=CoSimulation(modelIdentifier="container_fmu", fixedInternalStepSize=h),
        modelVariables=variables)
    md.outputs = [Unknown(variable=v, dependencies=[]) for v in unknowns]
    md.initialUnknowns = [Unknown(variable=v) for v in unknowns]
    config = Configuration(parallelDoStep=False, modelDescription=md,
                           components=[comps["plant"], comps["controller"]],
                           connections=connections, variableMappings=mappings)
    path.parent.mkdir(parents=True, exist_ok=True)
    from .archive import read_entries
    components = {Path(p).stem: read_entries(p) for p in (plant_path, ctrl_path)}
    with tempfile.TemporaryDirectory(prefix="tpsmc_container_") as tmp:
        (Path(tmp) / "unzip").mkdir()
        raw = Path(tmp) / "raw.fmu"
        create_container_fmu(config, Path(tmp) / "unzip", raw)
        _rewrite_archive(raw, path, components)  # written atomically (fmi_md.write_fmu)
    return path
