"""The PythonFMU build of the controller and plant FMUs.

:func:`build_pythonfmu` runs the design step of a scenario
(``tpsmc.scenario.load_scenario(...).design()``: TP model + PDC gains), bakes it
into two FMI 2.0 co-simulation FMUs with PythonFMU, replaces their model
descriptions (:mod:`tpsmc.export.model_description`) and writes them reproducibly::

    <out>/                          default: build/fmus/<scenario>/ (relative to the cwd)
        TPSMC_Controller.fmu        TP-PDC + adaptive (integral) SMC
        TPSMC_Plant.fmu             the plant (27), disturbance included
        design.json                 scenario, design (TP model, PDC gains; without the
                                    solver timings), runtime package name, GUIDs

Inside each FMU (``<kind>`` is ``controller`` or ``plant``)::

    modelDescription.xml                       written by tpsmc.export.model_description
    binaries/linux64/<id>.so, win64/<id>.dll   PythonFMU's FMI wrapper
    resources/slavemodule.txt                  the script's module name
    resources/tpsmc_<kind>_<h8>.py             the script: fmu_src/fmu_script.py.tmpl
                                               rendered for the kind (the Fmi2Slave class)
    resources/pythonfmu/                       PythonFMU's Python part
    resources/_tpsmc_rt_<d8>/                  private copy of the runtime modules
    resources/tpsmc_<kind>.json                configuration: design and start values

Bundling.  The FMUs must run where only Python and numpy are installed, and
next to an installed ``tpsmc`` without shadowing it or being shadowed by it.
The run-time layer (every module of the folder ``tpsmc/runtime/``, see
:func:`runtime_modules`), the ``plant_models`` package nested inside,
``fmu_src/fmu_glue.py`` and ``fmu_src/exit_guard.py`` are copied into one package
whose name carries a digest of their content, ``_tpsmc_rt_<d8>``; they import
each other relatively.  Both FMU scripts are rendered from one template
(:func:`render_script`: the model identifier as class name, the unit's kind and
the runtime package's name) and the module name carries a digest of the
script, ``tpsmc_<kind>_<h8>``, so it names the runtime too.  PythonFMU's binary
puts ``resources`` first on ``sys.path`` and imports the script by the name in
``slavemodule.txt``; the script loads the runtime package from its
``resources`` folder by file location, under its private name, and defines its
class over ``fmu_glue.Slave``.  So an FMU always runs the code it was built
with, FMUs of different builds coexist in one process (different code,
different names), and FMUs of the same code share the module objects, which
hold no mutable state.

What the PythonFMU units cannot report, because of PythonFMU's binary, is
:data:`NOTICE` (``tpsmc build --pythonfmu`` prints it; docs/fmus.md).

Reproducible: the same scenario and the same sources give byte-identical
FMUs (content-derived GUID, fixed archive metadata).
"""

from __future__ import annotations

import hashlib
import string
import sys
import tempfile
from pathlib import Path

import plant_models

from .. import __version__
from ..runtime.variables import LOG_CATEGORIES, controller_variables, plant_variables
from .common import (CONTROLLER_FILE, DEFAULT_OUT, PLANT_FILE, BuildResult, as_scenario,
                     controller_config, json_bytes, model_texts, plant_config,
                     plant_fmu_path, write_design_json)
from .model_description import finalize_fmu

__all__ = ["build_pythonfmu", "runtime_package", "render_script", "runtime_modules",
           "CAPABILITIES", "NOTICE"]

_TPSMC = Path(__file__).resolve().parent.parent
#: The folder the FMUs bundle: the run-time layer (:mod:`tpsmc.runtime`).
RUNTIME_DIR = _TPSMC / "runtime"
_FMU_SRC = _TPSMC.parent / "fmu_src"

#: The template of both FMU scripts.
SCRIPT_TEMPLATE = _FMU_SRC / "fmu_script.py.tmpl"

#: What the PythonFMU units cannot make visible to a host (PythonFMU 0.7.0's binary).
NOTICE = """\
PythonFMU units: what their binary (PythonFMU 0.7.0) lets them report (docs/fmus.md, Errors):
  * every failure makes the call return fmi2Fatal, the only failure status the binary
    passes on from Python (its fmi2Discard reads to a host as the end of the run);
  * the reason reaches the host's logger with logging off on linux64 with PythonFMU 0.7.0
    only; on win64 or with another PythonFMU version only with logging on;
  * the reason of a refused fmi2DeSerializeFMUstate reaches it with logging off only while
    one instance of that FMU lives in the process (else only with logging on)."""

#: CoSimulation capabilities of the PythonFMU units.
CAPABILITIES = {
    "needsExecutionTool": True,  # a Python interpreter with numpy
    "canHandleVariableCommunicationStepSize": True,
    "canInterpolateInputs": False,
    "maxOutputDerivativeOrder": 0,
    "canRunAsynchronuously": False,
    "canBeInstantiatedOnlyOncePerProcess": False,
    "canNotUseMemoryManagementFunctions": True,
    "canGetAndSetFMUstate": True,
    "canSerializeFMUstate": True,
    "providesDirectionalDerivative": False,
}


def _digest(files: dict) -> str:
    h = hashlib.sha256()
    for name in sorted(files):
        h.update(name.encode("utf-8") + b"\0" + len(files[name]).to_bytes(8, "little"))
        h.update(files[name])
    return h.hexdigest()


#: Modules of ``plant_models`` the FMUs need (the plant-file compiler is not bundled).
PLANT_RUNTIME_MODULES = ("base", "disturbance")

_PLANT_INIT = '''"""The run-time part of plant_models (bundled; generated by tpsmc.export.pythonfmu)."""

from .base import ParamInfo, PlantModel, make_params_type
from .disturbance import Disturbance

__all__ = ["PlantModel", "ParamInfo", "Disturbance", "make_params_type"]
'''

_LOAD_PLANT = '''

_PLANT = None


def load_plant():
    """The plant these FMUs were built for, from the bundled ``plant_model`` module: a
    module generated from a plant file, or the module of a Python plant (imported with
    ``plant_models`` standing for the bundled copy)."""
    global _PLANT
    if _PLANT is None:
        import importlib
        import sys
        if PLANT_ATTRIBUTE is None:
            module = importlib.import_module(__name__ + ".plant_model")
            _PLANT = plant_models.base.plant_from_module(module)
        else:
            names = ("plant_models", "plant_models.base", "plant_models.disturbance")
            saved = {k: sys.modules.get(k) for k in names}
            sys.modules.update({"plant_models": plant_models,
                                "plant_models.base": plant_models.base,
                                "plant_models.disturbance": plant_models.disturbance})
            try:
                module = importlib.import_module(__name__ + ".plant_model")
            finally:
                for k, v in saved.items():
                    if v is None:
                        sys.modules.pop(k, None)
                    else:
                        sys.modules[k] = v
            _PLANT = getattr(module, PLANT_ATTRIBUTE)
    return _PLANT
'''


def runtime_modules() -> tuple[str, ...]:
    """The modules of :data:`RUNTIME_DIR` the FMUs bundle: every ``*.py`` but
    ``__init__.py`` (the bundle generates its own), sorted."""
    return tuple(sorted(p.stem for p in RUNTIME_DIR.glob("*.py") if p.name != "__init__.py"))


def runtime_package(plant) -> tuple[str, dict[str, bytes]]:
    """The private runtime package of FMUs for ``plant``: ``(name, {relative path: bytes})``.

    It holds copies of the run-time layer (:func:`runtime_modules`), of ``fmu_src/fmu_glue.py``, of the
    run-time part of ``plant_models`` and, as ``plant_model.py``, the plant's module
    (generated from its plant file, or the module of a Python plant).  The name is
    ``_tpsmc_rt_`` + the first 8 hex digits of the SHA-256 of these sources;
    ``__init__.py`` is generated (it imports every submodule eagerly, so nothing is
    looked up later from a folder that may be gone, and defines ``load_plant()``).
    """
    if not plant.module_source:
        raise ValueError(f"plant {plant.name!r} has no module source to bundle into the FMUs "
                         f"(a Python plant must be defined in a module file)")
    files = {}
    modules = runtime_modules()
    for mod in modules:
        files[f"{mod}.py"] = (RUNTIME_DIR / f"{mod}.py").read_bytes()
    glue = _FMU_SRC / "fmu_glue.py"
    if not glue.is_file():
        raise FileNotFoundError(
            f"{glue} not found: the FMU build needs the fmu_src/ folder of the tpsmc source tree")
    files["fmu_glue.py"] = glue.read_bytes()
    files["exit_guard.py"] = (_FMU_SRC / "exit_guard.py").read_bytes()
    pm = Path(plant_models.__file__).resolve().parent
    for mod in PLANT_RUNTIME_MODULES:
        files[f"plant_models/{mod}.py"] = (pm / f"{mod}.py").read_bytes()
    files["plant_models/__init__.py"] = _PLANT_INIT.encode("utf-8")
    files["plant_model.py"] = plant.module_source.encode("utf-8")
    attr = None if plant.is_generated else str(plant.reference).rpartition(":")[2]
    digest = _digest(files)
    name = f"_tpsmc_rt_{digest[:8]}"
    subs = ", ".join(list(modules) + ["exit_guard", "fmu_glue", "plant_models"])
    files["__init__.py"] = (
        f'"""Private runtime copy of tpsmc {__version__} for the TPSMC FMUs.\n\n'
        f"Generated by tpsmc.export.pythonfmu; do not edit.  The modules are copies of tpsmc's\n"
        f"run-time layer ({', '.join(modules)}), of fmu_src/fmu_glue.py and exit_guard.py,\nof "
        f"plant_models' {', '.join(PLANT_RUNTIME_MODULES)}, and the plant's module\n"
        f'(plant_model.py); the name carries the digest of their content.\n"""\n\n'
        f'__version__ = "{__version__}"\n'
        f'DIGEST = "{digest}"\n'
        f"PLANT_ATTRIBUTE = {attr!r}\n\n"
        f"from . import {subs}  # noqa: E402,F401\n"
        f"{_LOAD_PLANT}\n"
        f'__all__ = ["__version__", "DIGEST", "load_plant"]\n').encode("utf-8")
    return name, files


def render_script(kind: str, class_name: str, runtime_name: str) -> bytes:
    """The FMU script of a unit of ``kind``: :data:`SCRIPT_TEMPLATE` with the class name
    (the model identifier), the kind and the runtime package's name filled in."""
    template = string.Template(SCRIPT_TEMPLATE.read_text(encoding="utf-8"))
    return template.substitute(kind=kind, class_name=class_name,
                               runtime=runtime_name).encode("utf-8")


def _build_one(kind: str, config: dict, variables, runtime: tuple[str, dict], dest: Path,
               description: dict) -> str:
    """Build one FMU with PythonFMU, then replace its model description; returns the GUID."""
    from pythonfmu.builder import FmuBuilder

    rt_name, rt_files = runtime
    script_bytes = render_script(kind, description["model_identifier"], rt_name)
    module = f"tpsmc_{kind}_{hashlib.sha256(script_bytes).hexdigest()[:8]}"
    json_name = f"tpsmc_{kind}.json"
    with tempfile.TemporaryDirectory(prefix=f"tpsmc_build_{kind}_") as tmp:
        stage = Path(tmp) / "stage"
        pkg = stage / rt_name
        (pkg / "plant_models").mkdir(parents=True)
        for rel, data in rt_files.items():
            (pkg / rel).write_bytes(data)
        script = stage / f"{module}.py"
        script.write_bytes(script_bytes)
        (stage / json_name).write_bytes(json_bytes(config))
        modules_before = set(sys.modules)
        path_before = list(sys.path)
        try:
            raw = FmuBuilder.build_FMU(
                script, dest=Path(tmp) / "raw",
                project_files=[stage / json_name, pkg])
        finally:
            # PythonFMU imports the script (and, through it, the runtime) from the
            # temporary folders and leaves them on sys.path; undo both, so that the
            # FMUs loaded later in this process import their own bundled copies
            for name in set(sys.modules) - modules_before:
                if name == module or name == rt_name or name.startswith(rt_name + "."):
                    del sys.modules[name]
            sys.path[:] = path_before
        guid = finalize_fmu(raw, dest, variables, **description)  # written atomically
    return guid


def build_pythonfmu(scenario_or_path, out_dir=None, *, design=None) -> BuildResult:
    """Run the design step of a scenario and write both PythonFMU units and design.json.

    Parameters
    ----------
    scenario_or_path : str, os.PathLike or tpsmc.scenario.Scenario
        A bundled scenario name (``"fig12"``, ``"fig34"``, ``"fig56"``), the
        path of a scenario TOML file, or a Scenario object.
    out_dir : str or os.PathLike, optional
        Output folder (created); default ``build/fmus/<scenario name>``.
    design : tpsmc.scenario.Design, optional
        A design computed before (default: ``scenario.design()``).

    Returns
    -------
    BuildResult
        ``kind = "pythonfmu"``, ``runtime`` the bundled runtime package's name.  A
        scenario with a plant FMU (``[plant_fmu]``) gets the controller unit alone:
        ``plant_fmu`` is then its plant FMU.

    Raises
    ------
    tpsmc.scenario.ScenarioError
        Unknown scenario or invalid file.
    tpsmc.runtime.errors.InfeasibleDesignError
        The PDC design has no verified solution.
    ValueError
        The scenario does not fit the FMUs (not single-input, a seed outside
        the 32-bit range of an FMI Integer).
    """
    import pythonfmu

    scenario = as_scenario(scenario_or_path)
    design = scenario.design() if design is None else design
    out = Path(out_dir) if out_dir is not None else DEFAULT_OUT / scenario.name
    out.mkdir(parents=True, exist_ok=True)
    runtime = runtime_package(scenario.plant)
    ccfg = controller_config(scenario, design)
    pcfg = plant_config(scenario)
    ctable = controller_variables(ccfg)
    ptable = plant_variables(scenario.plant, pcfg)
    tool = f"tpsmc {__version__} with PythonFMU {pythonfmu.__version__}"
    common = {"default_experiment": ccfg["default_experiment"], "capabilities": CAPABILITIES,
              "log_categories": LOG_CATEGORIES, "generation_tool": tool,
              "version": __version__}
    texts = model_texts(scenario, "")
    ctrl_path = out / CONTROLLER_FILE
    plant_path = out / PLANT_FILE
    cguid = _build_one("controller", ccfg, ctable, runtime, ctrl_path,
                       {"model_name": "TPSMC_Controller", "model_identifier": "TPSMC_Controller",
                        "description": texts["controller"], **common})
    if scenario.plant_fmu is None:
        pguid = _build_one("plant", pcfg, ptable, runtime, plant_path,
                           {"model_name": "TPSMC_Plant", "model_identifier": "TPSMC_Plant",
                            "description": texts["plant"], **common})
        guids = {CONTROLLER_FILE: cguid, PLANT_FILE: pguid}
    else:  # the plant is the scenario's own plant FMU
        plant_path, pguid, ptable = plant_fmu_path(scenario), "", ()
        guids = {CONTROLLER_FILE: cguid}
    design_path = write_design_json(out, scenario, design, runtime=runtime[0], guids=guids)
    return BuildResult(scenario.name, "pythonfmu", out, ctrl_path, plant_path, design_path,
                       cguid, pguid, runtime[0], ctable, ptable)
