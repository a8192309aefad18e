"""FMI 2.0 and 3.0 model descriptions and reproducible FMU archives for the TPSMC FMUs.

PythonFMU's own ``modelDescription.xml`` does not pass ``fmpy validate``
(no InitialUnknowns, no units, no output dependencies) and is not reproducible
(a time-based GUID and a time stamp).  The build therefore replaces it with one
written here from the variable table (:mod:`tpsmc.runtime.variables`):

* ModelVariables in table order (value reference = position), with units,
  descriptions, min/max and exact start values (``repr`` of the float);
* UnitDefinitions of the units used; LogCategories; DefaultExperiment;
* ModelStructure: Outputs with their direct dependencies on inputs (``""``
  when none, e.g. the plant's ``x``), Derivatives (the rows that declare the state
  they are the derivative of: the native plant's ``der(x[i])``, with the states and
  inputs they depend on), InitialUnknowns (every output and derivative) with
  the inputs and parameters their initial values depend on;
* with ``model_exchange`` capabilities, a ``<ModelExchange>`` element beside
  ``<CoSimulation>`` (one FMU with both interfaces, its derivatives declared);
* a GUID derived from the content: SHA-256 over the model description written
  with an empty GUID and every other file of the archive (names and bytes),
  formatted as a UUID in braces.

FMI 3.0 (:func:`model_description` with ``fmi_version=3``) has two layouts
(:func:`fmi3_variables`, the one place that decides them; the native build
generates its C lookups from it):

* scalars (the default): every row is one FMI 3.0 scalar variable with the
  name and value reference of the FMI 2.0 unit (``x[1]``, ``K[2,3]``), so the
  two versions have the same interface and every FMI 3.0 host can read it,
  also those that get and set one value per value reference;
* arrays (``fmi3_arrays=True``): the rows of one base name (``x[1]``,
  ``x[2]``, ...; ``K[1,1]`` ... ``K[r,n]``) become one array variable with
  ``<Dimension start=.../>``; its value reference is that of its first row.

In both, ``time`` is the independent variable (value reference: the table's
length); Real/Integer/Boolean are Float64/Int32/Boolean; ModelStructure lists
``Output`` and ``InitialUnknown`` elements by value reference.

:func:`write_fmu` writes the archive deterministically (entries sorted by
name, fixed time stamps and permissions, fixed compression level), so the same
inputs give a byte-identical FMU.
"""

from __future__ import annotations

import hashlib
import io
import re
import uuid
import zipfile
from dataclasses import dataclass
from xml.etree import ElementTree as ET
from xml.sax.saxutils import quoteattr

from ..runtime.errors import shown
from ..runtime.variables import TIME, UNITS, check_table, xml_text_problem

__all__ = [
    "model_description", "fmi3_variables", "Fmi3Variable", "FMI3_TYPES", "FMI_VERSIONS",
    "content_guid", "write_fmu", "read_fmu", "check_against",
    "finalize_fmu", "ZIP_DATE",
]

#: Time stamp of every archive entry (the earliest a zip file can hold).
ZIP_DATE = (1980, 1, 1, 0, 0, 0)

#: FMI 2.0 ModelExchange attributes, in the order of the standard.
_ME_ORDER = ("modelIdentifier", "needsExecutionTool", "completedIntegratorStepNotNeeded",
             "canBeInstantiatedOnlyOncePerProcess", "canNotUseMemoryManagementFunctions",
             "canGetAndSetFMUstate", "canSerializeFMUstate", "providesDirectionalDerivative")
#: FMI 3.0 ModelExchange attributes.
_ME3_ORDER = ("modelIdentifier", "needsExecutionTool", "canBeInstantiatedOnlyOncePerProcess",
              "canGetAndSetFMUState", "canSerializeFMUState", "providesDirectionalDerivatives",
              "providesAdjointDerivatives", "providesPerElementDependencies",
              "needsCompletedIntegratorStep", "providesEvaluateDiscreteStates")

_CS_ORDER = ("modelIdentifier", "needsExecutionTool", "canHandleVariableCommunicationStepSize",
             "canInterpolateInputs", "maxOutputDerivativeOrder", "canRunAsynchronuously",
             "canBeInstantiatedOnlyOncePerProcess", "canNotUseMemoryManagementFunctions",
             "canGetAndSetFMUstate", "canSerializeFMUstate", "providesDirectionalDerivative")


#: The FMI versions the writers support.
FMI_VERSIONS = (2, 3)
#: FMI 3.0 type of each table type.  Integer is Int32: the tables keep the FMI 2.0
#: range (the plant's ``w_seed`` is checked against it) and the C models read
#: the values as FMI 2.0 Integers, so both versions accept the same values.
FMI3_TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}

_CS3_ORDER = ("modelIdentifier", "needsExecutionTool", "canBeInstantiatedOnlyOncePerProcess",
              "canGetAndSetFMUState", "canSerializeFMUState", "providesDirectionalDerivatives",
              "providesAdjointDerivatives", "providesPerElementDependencies",
              "canHandleVariableCommunicationStepSize", "fixedInternalStepSize",
              "maxOutputDerivativeOrder", "recommendedIntermediateInputSmoothness",
              "providesIntermediateUpdate", "mightReturnEarlyFromDoStep",
              "canReturnEarlyAfterIntermediateUpdate", "hasEventMode",
              "providesEvaluateDiscreteStates")


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)  # shortest exact round trip
    return str(v)


def _attrs(pairs) -> str:
    out = []
    for k, v in pairs:
        if v is None:
            continue
        text = _value(v)
        problem = xml_text_problem(text)
        if problem is not None:
            raise ValueError(f"cannot write the attribute {k} = {shown(text)}: {problem}")
        out.append(f" {k}={quoteattr(text)}")
    return "".join(out)


def _interface_xml(tag: str, capabilities, model_identifier: str, order) -> str:
    """``<CoSimulation .../>`` or ``<ModelExchange .../>`` with the attributes in the
    standard's order."""
    attrs = dict(capabilities or {})
    attrs["modelIdentifier"] = model_identifier
    unknown = sorted(set(attrs) - set(order))
    if unknown:
        raise ValueError(f"unknown {tag} attribute(s) {unknown}; allowed: {list(order)}")
    return f"  <{tag}" + _attrs([(k, attrs[k]) for k in order if k in attrs]) + "/>"


def _units_xml(variables) -> list:
    used = sorted({v.unit for v in variables if v.unit})
    if not used:
        return []
    out = ["  <UnitDefinitions>"]
    for name in used:
        base = UNITS.get(name)  # other units: declared without base units
        if base:
            out.append(f"    <Unit name={quoteattr(name)}>")
            out.append("      <BaseUnit" + _attrs(sorted(base.items())) + "/>")
            out.append("    </Unit>")
        else:
            out.append(f"    <Unit name={quoteattr(name)}/>")
    out.append("  </UnitDefinitions>")
    return out


def _log_categories_xml(log_categories) -> list:
    if not log_categories:
        return []
    out = ["  <LogCategories>"]
    for name, desc in log_categories.items():
        out.append("    <Category" + _attrs([("name", name), ("description", desc)]) + "/>")
    out.append("  </LogCategories>")
    return out


def _default_experiment_xml(default_experiment) -> list:
    if not default_experiment:
        return []
    order = ("startTime", "stopTime", "tolerance", "stepSize")
    bad = sorted(set(default_experiment) - set(order))
    if bad:
        raise ValueError(f"unknown DefaultExperiment attribute(s) {bad}; allowed: {list(order)}")
    return ["  <DefaultExperiment" + _attrs(
        [(k, float(default_experiment[k])) for k in order if k in default_experiment]) + "/>"]


def model_description(*, model_name: str, model_identifier: str, variables, guid: str,
                      description: str = "", default_experiment: dict | None = None,
                      capabilities: dict | None = None, log_categories: dict | None = None,
                      generation_tool: str = "tpsmc", version: str | None = None,
                      author: str | None = None, license: str | None = None,
                      fmi_version: int = 2, fmi3_arrays: bool = False,
                      model_exchange: dict | None = None) -> bytes:
    """The ``modelDescription.xml`` of a co-simulation FMU, as UTF-8 bytes.

    Parameters
    ----------
    model_name, model_identifier : str
    variables : sequence of tpsmc.runtime.variables.Variable
        In value-reference order.
    guid : str
    description : str
    default_experiment : dict, optional
        ``startTime``, ``stopTime``, ``stepSize``, ``tolerance`` (any subset).
    capabilities : dict, optional
        CoSimulation attributes (``canGetAndSetFMUstate`` ...), besides
        ``modelIdentifier``.
    log_categories : dict, optional
        ``{name: description}``.
    generation_tool, version, author, license : str
    fmi_version : {2, 3}
        FMI 3.0: the variables of :func:`fmi3_variables`, ``instantiationToken``,
        the FMI 3.0 CoSimulation attributes (``canGetAndSetFMUState`` ...).
    fmi3_arrays : bool
        FMI 3.0: the rows of one base name as one array variable (default: every
        row a scalar, the names of the FMI 2.0 unit).
    model_exchange : dict, optional
        ModelExchange attributes besides ``modelIdentifier`` (the same identifier as
        Co-Simulation: one binary serves both): the FMU also has a Model Exchange
        interface; the table's state derivatives are declared.
    """
    if fmi_version not in FMI_VERSIONS:
        raise ValueError(f"fmi_version = {fmi_version!r} is not allowed; allowed: "
                         f"{list(FMI_VERSIONS)}")
    if fmi_version == 3:
        return _model_description_3(
            model_name=model_name, model_identifier=model_identifier, variables=variables,
            guid=guid, description=description, default_experiment=default_experiment,
            capabilities=capabilities, log_categories=log_categories,
            generation_tool=generation_tool, version=version, author=author, license=license,
            arrays=fmi3_arrays, model_exchange=model_exchange)
    if fmi3_arrays:
        raise ValueError("fmi3_arrays applies to FMI 3.0 model descriptions (fmi_version=3)")
    variables = tuple(variables)
    check_table(variables)
    position = {v.name: i + 1 for i, v in enumerate(variables)}
    out = ['<?xml version="1.0" encoding="UTF-8"?>']
    out.append("<fmiModelDescription" + _attrs([
        ("fmiVersion", "2.0"), ("modelName", model_name), ("guid", guid),
        ("description", description or None), ("author", author), ("version", version),
        ("license", license), ("generationTool", generation_tool),
        ("variableNamingConvention", "structured"), ("numberOfEventIndicators", 0)]) + ">")
    if model_exchange is not None:
        out.append(_interface_xml("ModelExchange", model_exchange, model_identifier, _ME_ORDER))
    out.append(_interface_xml("CoSimulation", capabilities, model_identifier, _CS_ORDER))
    out += _units_xml(variables)
    out += _log_categories_xml(log_categories)
    out += _default_experiment_xml(default_experiment)
    out.append("  <ModelVariables>")
    for v in variables:  # no XML comments here: fmpy iterates every child node
        out.append("    <ScalarVariable" + _attrs([
            ("name", v.name), ("valueReference", v.vr), ("description", v.description or None),
            ("causality", v.causality), ("variability", v.variability),
            ("initial", v.initial)]) + ">")
        out.append(f"      <{v.type}" + _attrs([
            ("unit", v.unit or None), ("min", v.min), ("max", v.max),
            ("derivative", None if v.derivative is None else position[v.derivative]),
            ("start", v.start)]) + "/>")
        out.append("    </ScalarVariable>")
    out.append("  </ModelVariables>")
    out.append("  <ModelStructure>")
    outputs = [v for v in variables if v.causality == "output"]
    derivatives = [v for v in variables if v.derivative is not None]
    for tag, key, unknowns in (("Outputs", "dependencies", outputs),
                               ("Derivatives", "dependencies", derivatives),
                               ("InitialUnknowns", "initial_dependencies",
                                sorted(outputs + derivatives, key=lambda v: position[v.name]))):
        if unknowns:
            out.append(f"    <{tag}>")
            for v in unknowns:
                deps = " ".join(str(position[d]) for d in sorted(getattr(v, key), key=position.get))
                out.append("      <Unknown" + _attrs([("index", position[v.name]),
                                                       ("dependencies", deps)]) + "/>")
            out.append(f"    </{tag}>")
    out.append("  </ModelStructure>")
    out.append("</fmiModelDescription>")
    return ("\n".join(out) + "\n").encode("utf-8")


_ELEMENT = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)\[([0-9]+(?:,[0-9]+)*)\]")
_DERIVATIVE_ELEMENT = re.compile(r"der\(([A-Za-z_][A-Za-z0-9_]*)\[([0-9]+(?:,[0-9]+)*)\]\)")


@dataclass(frozen=True)
class Fmi3Variable:
    """One FMI 3.0 variable: a scalar row of the table, or the rows of one base name
    as an array.

    Attributes
    ----------
    name : str
        The base name (``"K"``) or the scalar's name.
    vr : int
        The value reference: that of the first row.
    type : {"Float64", "Int32", "Boolean"}
    dims : tuple of int
        ``()`` for a scalar, else the extents (``(r, n)`` for ``K``).
    rows : tuple of tpsmc.runtime.variables.Variable
        The table rows in row-major (C, FMI 3.0 serialization) order.
    description : str
    dependencies, initial_dependencies : tuple of str or None
        Outputs: the FMI 3.0 variables (names) they depend on.
    """

    name: str
    vr: int
    type: str
    dims: tuple
    rows: tuple
    description: str
    dependencies: tuple | None
    initial_dependencies: tuple | None

    @property
    def first(self):
        return self.rows[0]

    @property
    def derivative(self) -> str | None:
        """A state derivative: the FMI 3.0 variable (name) of its state."""
        d = self.first.derivative
        if d is None:
            return None
        return _split_element(d)[0] if self.dims else d

    @property
    def size(self) -> int:
        n = 1
        for d in self.dims:
            n *= d
        return n


def _split_element(name: str):
    m = _DERIVATIVE_ELEMENT.fullmatch(name)
    if m is not None:  # der(x[2]) is element 2 of the array der(x)
        return f"der({m.group(1)})", tuple(int(i) for i in m.group(2).split(","))
    m = _ELEMENT.fullmatch(name)
    if m is None:
        return name, ()
    return m.group(1), tuple(int(i) for i in m.group(2).split(","))


def _array_description(base: str, rows, dims) -> str:
    """One description for the rows of an array.

    All equal: that one.  Equal once every number is replaced by a slot, with the
    slots that vary taking the row's index in order: the text with those slots as
    ``i, j, ...`` (a slot right after a letter as ``[i]``), plus the ranges.
    Otherwise every row's text, ``"; "``-joined.
    """
    texts = [v.description for v in rows]
    if len(set(texts)) == 1:
        return texts[0]
    num = re.compile(r"[0-9]+")
    patterns = {num.sub("#", s) for s in texts}
    if len(patterns) == 1:
        values = [num.findall(s) for s in texts]
        varying = [k for k in range(len(values[0])) if len({v[k] for v in values}) > 1]
        idx = [_split_element(v.name)[1] for v in rows]
        letters = "ijklmn"[:len(dims)]
        if len(varying) == len(dims) and all(
                [int(vals[k]) for k in varying] == list(ix) for vals, ix in zip(values, idx)):
            out, pos, slot, d = [], 0, 0, 0
            for m in num.finditer(texts[0]):
                out.append(texts[0][pos:m.start()])
                if slot in varying:
                    before = texts[0][m.start() - 1] if m.start() > 0 else " "
                    out.append(f"[{letters[d]}]" if before.isalpha() else letters[d])
                    d += 1
                else:
                    out.append(m.group(0))
                pos = m.end()
                slot += 1
            out.append(texts[0][pos:])
            ranges = ", ".join(f"{letters[k]} = 1..{dims[k]}" for k in range(len(dims)))
            return "".join(out) + f" ({ranges})"
    return "; ".join(f"{v.name}: {v.description}" for v in rows)


def fmi3_variables(variables, *, arrays: bool = True) -> tuple:
    """The FMI 3.0 variables of a table: its rows grouped by base name into arrays, or
    (``arrays=False``) every row a scalar of its own name.

    Parameters
    ----------
    variables : sequence of tpsmc.runtime.variables.Variable
        A checked table (value reference = position).
    arrays : bool
        Group the rows of one base name (default); False: the scalar layout, one
        variable per row (``x[1]``, ``K[2,3]``), the value references of the table.

    Returns
    -------
    tuple of Fmi3Variable
        In table order of the first rows.

    Raises
    ------
    ValueError
        The rows of one base name are not contiguous, do not enumerate a full
        row-major grid from 1, differ in type, causality, variability, unit,
        initial, min or max, or a scalar has the name of an array.
    """
    variables = tuple(variables)
    check_table(variables)
    if not arrays:
        return tuple(Fmi3Variable(v.name, v.vr, FMI3_TYPES[v.type], (), (v,), v.description,
                                  v.dependencies, v.initial_dependencies) for v in variables)
    groups: list = []
    seen: dict = {}
    for v in variables:
        base, index = _split_element(v.name)
        if groups and groups[-1][0] == base and groups[-1][1] and index:
            groups[-1][2].append((index, v))
            continue
        if base in seen:
            raise ValueError(f"variable {v.name!r}: the rows of {base!r} must be contiguous "
                             f"in the table to form one FMI 3.0 variable")
        seen[base] = True
        groups.append((base, bool(index), [(index, v)]))
    array_of = {}
    out = []
    for base, is_array, members in groups:
        rows = tuple(v for _, v in members)
        if not is_array:
            out.append((base, (), rows))
            continue
        ndim = {len(ix) for ix, _ in members}
        if len(ndim) != 1:
            raise ValueError(f"array {base!r}: its rows have different numbers of indices")
        dims = tuple(max(ix[k] for ix, _ in members) for k in range(ndim.pop()))
        grid = [()]
        for d in dims:
            grid = [g + (i,) for g in grid for i in range(1, d + 1)]
        if [ix for ix, _ in members] != grid:
            raise ValueError(f"array {base!r}: the rows {[v.name for v in rows]} are not the "
                             f"full grid {dims} in row-major order")
        for attr in ("type", "causality", "variability", "unit", "initial", "min", "max"):
            vals = {getattr(v, attr) for v in rows}
            if len(vals) != 1:
                raise ValueError(f"array {base!r}: its rows differ in {attr} ({sorted(map(str, vals))})")
        for v in rows:
            array_of[v.name] = base
        out.append((base, dims, rows))

    def group_names(names):
        if names is None:
            return None
        res = []
        for nm in sorted(names, key=lambda n: position[n]):
            g = array_of.get(nm, nm)
            if g not in res:
                res.append(g)
        return tuple(res)

    position = {v.name: i for i, v in enumerate(variables)}
    result = []
    for base, dims, rows in out:
        first = rows[0]
        if first.causality in ("output", "local"):
            deps = set()
            ideps = set()
            for v in rows:
                deps.update(v.dependencies or ())
                ideps.update(v.initial_dependencies or ())
            deps, ideps = group_names(deps), group_names(ideps)
        else:
            deps = ideps = None
        desc = _array_description(base, rows, dims) if dims else first.description
        result.append(Fmi3Variable(base, first.vr, FMI3_TYPES[first.type], dims, rows, desc,
                                   deps, ideps))
    return tuple(result)


def _model_description_3(*, model_name, model_identifier, variables, guid, description,
                         default_experiment, capabilities, log_categories, generation_tool,
                         version, author, license, arrays, model_exchange=None) -> bytes:
    """The FMI 3.0 ``modelDescription.xml`` (see :func:`model_description`)."""
    variables = tuple(variables)
    fvars = fmi3_variables(variables, arrays=arrays)
    vr_of = {fv.name: fv.vr for fv in fvars}
    time_vr = len(variables)
    out = ['<?xml version="1.0" encoding="UTF-8"?>']
    out.append("<fmiModelDescription" + _attrs([
        ("fmiVersion", "3.0"), ("modelName", model_name), ("instantiationToken", guid),
        ("description", description or None), ("author", author), ("version", version),
        ("license", license), ("generationTool", generation_tool),
        ("variableNamingConvention", "structured")]) + ">")
    if model_exchange is not None:
        out.append(_interface_xml("ModelExchange", model_exchange, model_identifier, _ME3_ORDER))
    out.append(_interface_xml("CoSimulation", capabilities, model_identifier, _CS3_ORDER))
    out += _units_xml(variables)
    out += _log_categories_xml(log_categories)
    out += _default_experiment_xml(default_experiment)
    out.append("  <ModelVariables>")
    out.append("    <Float64" + _attrs([
        ("name", TIME), ("valueReference", time_vr), ("causality", "independent"),
        ("variability", "continuous"), ("description", "simulation time")]) + "/>")
    for fv in fvars:
        v = fv.first
        if v.start is None:
            start = None
        elif fv.dims:
            start = " ".join(_value(r.start) for r in fv.rows)
        else:
            start = v.start
        attrs = _attrs([
            ("name", fv.name), ("valueReference", fv.vr), ("description", fv.description or None),
            ("causality", v.causality), ("variability", v.variability), ("initial", v.initial),
            ("unit", v.unit or None), ("min", v.min), ("max", v.max),
            ("derivative", None if fv.derivative is None else vr_of[fv.derivative]),
            ("start", start)])
        if fv.dims:
            out.append(f"    <{fv.type}{attrs}>")
            out += [f'      <Dimension start="{d}"/>' for d in fv.dims]
            out.append(f"    </{fv.type}>")
        else:
            out.append(f"    <{fv.type}{attrs}/>")
    out.append("  </ModelVariables>")
    out.append("  <ModelStructure>")
    outputs = [fv for fv in fvars if fv.first.causality == "output"]
    derivatives = [fv for fv in fvars if fv.derivative is not None]
    for tag, key, unknowns in (("Output", "dependencies", outputs),
                               ("ContinuousStateDerivative", "dependencies", derivatives),
                               ("InitialUnknown", "initial_dependencies",
                                sorted(outputs + derivatives, key=lambda fv: fv.vr))):
        for fv in unknowns:
            deps = " ".join(str(vr_of[d]) for d in getattr(fv, key))
            out.append(f"    <{tag}" + _attrs([("valueReference", fv.vr),
                                               ("dependencies", deps)]) + "/>")
    out.append("  </ModelStructure>")
    out.append("</fmiModelDescription>")
    return ("\n".join(out) + "\n").encode("utf-8")


def content_guid(description_without_guid: bytes, entries: dict) -> str:
    """GUID from the content: SHA-256 over the model description (empty GUID) and the
    other archive entries (sorted names, each with its length and bytes)."""
    h = hashlib.sha256(b"tpsmc-fmu-guid/1\0")
    h.update(len(description_without_guid).to_bytes(8, "little"))
    h.update(description_without_guid)
    for name in sorted(entries):
        data = entries[name]
        h.update(name.encode("utf-8") + b"\0" + len(data).to_bytes(8, "little"))
        h.update(data)
    return "{" + str(uuid.UUID(bytes=h.digest()[:16])) + "}"


def read_fmu(path) -> dict[str, bytes]:
    """``{name: bytes}`` of every file in an archive (directories skipped)."""
    with zipfile.ZipFile(path) as zf:
        return {i.filename: zf.read(i) for i in zf.infolist() if not i.is_dir()}


def write_fmu(path, entries: dict) -> None:
    """Write ``entries`` ``{name: bytes}`` as a reproducible zip archive at ``path``."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name in sorted(entries):
            if "\\" in name or name.startswith("/"):
                raise ValueError(f"archive entry name {name!r} must be a relative POSIX path")
            info = zipfile.ZipInfo(name, date_time=ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.create_system = 3  # unix, so that external_attr holds POSIX permissions
            mode = 0o755 if name.startswith("binaries/") else 0o644
            info.external_attr = (0o100000 | mode) << 16
            zf.writestr(info, entries[name], compress_type=zipfile.ZIP_DEFLATED, compresslevel=9)
    from ..output import write_file  # atomically, no link followed

    write_file(path, buf.getvalue())


def check_against(xml_bytes: bytes, variables) -> None:
    """Check that a model description (PythonFMU's) lists ``variables`` with the same
    names, value references, causalities, variabilities and types, in order.

    Raises
    ------
    ValueError
        On the first difference: the table and the registration diverged.
    """
    root = ET.fromstring(xml_bytes)
    svs = root.find("ModelVariables").findall("ScalarVariable")
    variables = tuple(variables)
    if len(svs) != len(variables):
        raise ValueError(f"the FMU registers {len(svs)} variables, the table has {len(variables)}")
    for sv, v in zip(svs, variables):
        got = (sv.get("name"), int(sv.get("valueReference")), sv.get("causality"),
               sv.get("variability") or "continuous", sv[0].tag)
        want = (v.name, v.vr, v.causality, v.variability, v.type)
        if got != want:
            raise ValueError(f"registered variable {got} differs from the table's {want}")


def finalize_fmu(source, dest, variables, **description) -> str:
    """Replace the model description of the FMU ``source`` and write it to ``dest``.

    ``description`` holds the keyword arguments of :func:`model_description`
    except ``variables`` and ``guid``.  The archive's registered variables are
    checked against ``variables`` first (:func:`check_against`).

    Returns
    -------
    str
        The content-derived GUID.
    """
    entries = read_fmu(source)
    original = entries.pop("modelDescription.xml")
    check_against(original, variables)
    blank = model_description(variables=variables, guid="", **description)
    guid = content_guid(blank, entries)
    entries["modelDescription.xml"] = model_description(variables=variables, guid=guid,
                                                        **description)
    write_fmu(dest, entries)
    return guid
