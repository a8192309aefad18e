"""Build the tiny PythonFMU test units of the co-simulation tests and benchmark.

The units (sources in this folder) are test helpers, not part of the package:

* ``tpsmc_test_gain.py``        ``y = k u`` (direct feedthrough)
* ``tpsmc_test_integrator.py``  ``x' = u`` with a held input (no feedthrough),
  can be told to fail from a given time on
* ``tpsmc_test_probe.py``       fails on demand in any call (PythonFMU's status mapping)
* :func:`idle_source`           a do-nothing unit with given variable counts
  (the benchmark's baseline for the master's own per-step cost)

:func:`build_unit` runs PythonFMU's builder and then completes the model
structure that PythonFMU leaves out (``InitialUnknowns`` and the output
dependencies), so that every unit passes ``fmpy validate``.
"""

from __future__ import annotations

import re
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

__all__ = ["HERE", "build_unit", "build_gain", "build_integrator", "build_probe", "build_idle",
           "idle_source", "fix_model_structure"]

HERE = Path(__file__).resolve().parent


def fix_model_structure(fmu: Path, dependencies: dict[str, list[str]]) -> None:
    """Rewrite the model structure of ``fmu`` in place.

    Parameters
    ----------
    fmu : Path
        A PythonFMU-built FMU.
    dependencies : dict
        Output name -> names of the inputs it depends on directly (``[]``: no
        direct feedthrough).  Outputs not listed depend on every input.
    """
    with zipfile.ZipFile(fmu) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    root = ET.fromstring(members["modelDescription.xml"])
    variables = root.find("ModelVariables").findall("ScalarVariable")
    index = {v.get("name"): i + 1 for i, v in enumerate(variables)}
    inputs = [v.get("name") for v in variables if v.get("causality") == "input"]
    outputs = [v.get("name") for v in variables if v.get("causality") == "output"]
    unknown = sorted(set(dependencies) - set(outputs))
    if unknown:
        raise ValueError(f"dependencies name non-outputs {unknown}; outputs: {outputs}")
    structure = root.find("ModelStructure")
    for child in list(structure):
        structure.remove(child)
    if outputs:
        out_node = ET.SubElement(structure, "Outputs")
        init_node = ET.SubElement(structure, "InitialUnknowns")
        for name in outputs:
            deps = dependencies.get(name, inputs)
            ET.SubElement(out_node, "Unknown", index=str(index[name]),
                          dependencies=" ".join(str(index[d]) for d in deps))
            ET.SubElement(init_node, "Unknown", index=str(index[name]))
    members["modelDescription.xml"] = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
    tmp = fmu.with_suffix(".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    tmp.replace(fmu)


def build_unit(script: Path, dest: Path, dependencies: dict[str, list[str]]) -> Path:
    """Build ``script`` with PythonFMU into ``dest`` and fix its model structure."""
    from pythonfmu.builder import FmuBuilder

    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    fmu = Path(FmuBuilder.build_FMU(Path(script), dest=dest))
    fix_model_structure(fmu, dependencies)
    return fmu


def build_gain(dest: Path) -> Path:
    """``TpsmcTestGain.fmu``: ``y = k u``."""
    return build_unit(HERE / "tpsmc_test_gain.py", dest, {"y": ["u"]})


def build_integrator(dest: Path) -> Path:
    """``TpsmcTestIntegrator.fmu``: ``x' = u``."""
    return build_unit(HERE / "tpsmc_test_integrator.py", dest, {"x": []})


def build_probe(dest: Path) -> Path:
    """``TpsmcTestProbe.fmu``: fails on demand (``tpsmc_test_probe.FAIL``)."""
    return build_unit(HERE / "tpsmc_test_probe.py", dest, {"x": []})


_IDLE = '''\
"""Do-nothing test unit {cls}: {n_in} inputs, {n_out} outputs, {n_par} parameters."""

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class {cls}(Fmi2Slave):
    description = "do-nothing unit ({n_in} inputs, {n_out} outputs, {n_par} parameters)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for i in range({n_par}):
            setattr(self, f"p{{i}}", 0.0)
            self.register_variable(Real(f"p{{i}}", causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.tunable))
        for i in range({n_in}):
            setattr(self, f"u{{i}}", 0.0)
            self.register_variable(Real(f"u{{i}}", causality=Fmi2Causality.input,
                                        variability=Fmi2Variability.continuous))
        for i in range({n_out}):
            setattr(self, f"y{{i}}", 0.0)
            self.register_variable(Real(f"y{{i}}", causality=Fmi2Causality.output,
                                        variability=Fmi2Variability.continuous))

    def do_step(self, current_time, step_size):
        return True
'''


def idle_source(cls: str, n_inputs: int, n_outputs: int, n_parameters: int) -> str:
    """Source of a do-nothing unit named ``cls`` with the given variable counts.

    Its inputs are ``u0..``, outputs ``y0..`` (no direct feedthrough),
    parameters ``p0..``.
    """
    if not re.fullmatch(r"[A-Z][A-Za-z0-9]*", cls):
        raise ValueError(f"cls must be a CamelCase identifier, got {cls!r}")
    return _IDLE.format(cls=cls, n_in=int(n_inputs), n_out=int(n_outputs), n_par=int(n_parameters))


def build_idle(cls: str, n_inputs: int, n_outputs: int, n_parameters: int, dest: Path) -> Path:
    """Build a do-nothing unit (see :func:`idle_source`) into ``dest``.

    The script's module name is the lower-cased class name, so units of
    different names can share one process.
    """
    with tempfile.TemporaryDirectory(prefix="tpsmc_idle_") as tmp:
        script = Path(tmp) / f"{cls.lower()}.py"
        script.write_text(idle_source(cls, n_inputs, n_outputs, n_parameters))
        deps = {f"y{i}": [] for i in range(n_outputs)}
        return build_unit(script, dest, deps)
