"""FMI 2.0 model descriptions and reproducible FMU archives for the TPSMC FMUs.

PythonFMU's own ``modelDescription.xml`` does not pass ``fmpy validate``
(no InitialUnknowns, no units, no output dependencies) and is not reproducible
(a time-based GUID and a time stamp).  The build therefore replaces it with one
written here from the variable table (:mod:`tpsmc.fmu_variables`):

* ModelVariables in table order (value reference = position), with units,
  descriptions, min/max and exact start values (``repr`` of the float);
* UnitDefinitions of the units used; LogCategories; DefaultExperiment;
* ModelStructure: Outputs with their direct dependencies on inputs (``""``
  when none, e.g. the plant's ``x``), InitialUnknowns (every output) with
  the inputs and parameters their initial values depend on;
* a GUID derived from the content: SHA-256 over the model description written
  with an empty GUID and every other file of the archive (names and bytes),
  formatted as a UUID in braces.

:func:`write_fmu` writes the archive deterministically (entries sorted by
name, fixed time stamps and permissions, fixed compression level), so the same
inputs give a byte-identical FMU.
"""

from __future__ import annotations

import hashlib
import io
import uuid
import zipfile
from xml.etree import ElementTree as ET
from xml.sax.saxutils import quoteattr

from .fmu_variables import UNITS, check_table

__all__ = [
    "model_description", "content_guid", "write_fmu", "read_fmu", "check_against",
    "finalize_fmu", "ZIP_DATE",
]

#: Time stamp of every archive entry (the earliest a zip file can hold).
ZIP_DATE = (1980, 1, 1, 0, 0, 0)

_CS_ORDER = ("modelIdentifier", "needsExecutionTool", "canHandleVariableCommunicationStepSize",
             "canInterpolateInputs", "maxOutputDerivativeOrder", "canRunAsynchronuously",
             "canBeInstantiatedOnlyOncePerProcess", "canNotUseMemoryManagementFunctions",
             "canGetAndSetFMUstate", "canSerializeFMUstate", "providesDirectionalDerivative")


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)  # shortest exact round trip
    return str(v)


def _attrs(pairs) -> str:
    return "".join(f" {k}={quoteattr(_value(v))}" for k, v in pairs if v is not None)


def model_description(*, model_name: str, model_identifier: str, variables, guid: str,
                      description: str = "", default_experiment: dict | None = None,
                      capabilities: dict | None = None, log_categories: dict | None = None,
                      generation_tool: str = "tpsmc", version: str | None = None,
                      author: str | None = None, license: str | None = None) -> bytes:
    """The ``modelDescription.xml`` of a co-simulation FMU, as UTF-8 bytes.

    Parameters
    ----------
    model_name, model_identifier : str
    variables : sequence of tpsmc.fmu_variables.Variable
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
    """
    variables = tuple(variables)
    check_table(variables)
    position = {v.name: i + 1 for i, v in enumerate(variables)}
    out = ['<?xml version="1.0" encoding="UTF-8"?>']
    out.append("<fmiModelDescription" + _attrs([
        ("fmiVersion", "2.0"), ("modelName", model_name), ("guid", guid),
        ("description", description or None), ("author", author), ("version", version),
        ("license", license), ("generationTool", generation_tool),
        ("variableNamingConvention", "structured"), ("numberOfEventIndicators", 0)]) + ">")
    cs = dict(capabilities or {})
    cs["modelIdentifier"] = model_identifier
    unknown = sorted(set(cs) - set(_CS_ORDER))
    if unknown:
        raise ValueError(f"unknown CoSimulation attribute(s) {unknown}; allowed: {list(_CS_ORDER)}")
    out.append("  <CoSimulation" + _attrs([(k, cs[k]) for k in _CS_ORDER if k in cs]) + "/>")
    used = sorted({v.unit for v in variables if v.unit})
    if used:
        out.append("  <UnitDefinitions>")
        for name in used:
            base = UNITS[name]
            if base:
                out.append(f"    <Unit name={quoteattr(name)}>")
                out.append("      <BaseUnit" + _attrs(sorted(base.items())) + "/>")
                out.append("    </Unit>")
            else:
                out.append(f"    <Unit name={quoteattr(name)}/>")
        out.append("  </UnitDefinitions>")
    if log_categories:
        out.append("  <LogCategories>")
        for name, desc in log_categories.items():
            out.append("    <Category" + _attrs([("name", name), ("description", desc)]) + "/>")
        out.append("  </LogCategories>")
    if default_experiment:
        order = ("startTime", "stopTime", "tolerance", "stepSize")
        bad = sorted(set(default_experiment) - set(order))
        if bad:
            raise ValueError(
                f"unknown DefaultExperiment attribute(s) {bad}; allowed: {list(order)}")
        out.append("  <DefaultExperiment" + _attrs(
            [(k, float(default_experiment[k])) for k in order if k in default_experiment]) + "/>")
    out.append("  <ModelVariables>")
    for v in variables:  # no XML comments here: fmpy iterates every child node
        out.append("    <ScalarVariable" + _attrs([
            ("name", v.name), ("valueReference", v.vr), ("description", v.description or None),
            ("causality", v.causality), ("variability", v.variability),
            ("initial", v.initial)]) + ">")
        out.append(f"      <{v.type}" + _attrs([
            ("unit", v.unit or None), ("min", v.min), ("max", v.max), ("start", v.start)]) + "/>")
        out.append("    </ScalarVariable>")
    out.append("  </ModelVariables>")
    out.append("  <ModelStructure>")
    outputs = [v for v in variables if v.causality == "output"]
    for tag, key in (("Outputs", "dependencies"), ("InitialUnknowns", "initial_dependencies")):
        if outputs:
            out.append(f"    <{tag}>")
            for v in outputs:
                deps = " ".join(str(position[d]) for d in sorted(getattr(v, key), key=position.get))
                out.append(f"      <Unknown" + _attrs([("index", position[v.name]),
                                                       ("dependencies", deps)]) + "/>")
            out.append(f"    </{tag}>")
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
    with open(path, "wb") as f:
        f.write(buf.getvalue())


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
