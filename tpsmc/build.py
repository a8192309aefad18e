"""Build the controller and plant FMUs of a scenario (``tpsmc build``, ``build_fmu.py``).

:func:`build_fmus` runs the design step of a scenario
(``tpsmc.scenario.load_scenario(...).design()``: TP model + PDC gains), bakes it
into two FMI 2.0 co-simulation FMUs with PythonFMU, replaces their model
descriptions (:mod:`tpsmc.fmi_md`) and writes them reproducibly::

    <out>/                          default: build/fmus/<scenario>/ (relative to the cwd)
        TPSMC_Controller.fmu        TP-PDC + adaptive (integral) SMC
        TPSMC_Plant.fmu             the plant (27), disturbance included
        design.json                 scenario, design (TP model, PDC gains; without the
                                    solver timings), runtime package name, GUIDs

Inside each FMU (``<kind>`` is ``controller`` or ``plant``)::

    modelDescription.xml                       written by tpsmc.fmi_md
    binaries/linux64/<id>.so, win64/<id>.dll   PythonFMU's FMI wrapper
    resources/slavemodule.txt                  the script's module name
    resources/tpsmc_<kind>_<h8>.py             fmu_src/tpsmc_<kind>.py (the Fmi2Slave class)
    resources/pythonfmu/                       PythonFMU's Python part
    resources/tpsmc_runtime.txt                the runtime package's name
    resources/_tpsmc_rt_<d8>/                  private copy of the runtime modules
    resources/tpsmc_<kind>.json                configuration: design and start values

Bundling.  The FMUs must run where only Python and numpy are installed, and
next to an installed ``tpsmc`` without shadowing it or being shadowed by it.
The runtime modules (:data:`RUNTIME_MODULES` of ``tpsmc``, the ``plant_models``
package nested inside, and ``fmu_src/fmu_glue.py``) are copied into one package
whose name carries a digest of their content, ``_tpsmc_rt_<d8>``; they import
each other relatively.  The FMU script's module name carries a digest of the
script, ``tpsmc_<kind>_<h8>``.  PythonFMU's binary puts ``resources`` first on
``sys.path`` and imports the script by the name in ``slavemodule.txt``; the
script loads the runtime package from its instance's ``resources`` folder by
file location, under its private name.  So an FMU always runs the code it was
built with, FMUs of different builds coexist in one process (different code,
different names), and FMUs of the same code share the module objects, which
hold no mutable state.

Reproducible: the same scenario and the same sources give byte-identical
FMUs (content-derived GUID, fixed archive metadata).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import plant_models

from . import __version__
from .fmi_md import finalize_fmu
from .fmu_variables import LOG_CATEGORIES, controller_variables, plant_variables

__all__ = [
    "BuildResult", "build_fmus", "controller_config", "plant_config", "runtime_package",
    "RUNTIME_MODULES", "DEFAULT_OUT", "DEFAULT_SCENARIO", "CONTROLLER_FILE", "PLANT_FILE",
    "main",
]

#: Modules of ``tpsmc`` copied into the FMUs (``__init__`` is generated).
RUNTIME_MODULES = ("errors", "control", "tp_model", "integrate", "reference", "fmu_variables",
                   "fmu_runtime")
#: Default output root: ``<DEFAULT_OUT>/<scenario>/``.
DEFAULT_OUT = Path("build") / "fmus"
#: Scenario built when neither ``--scenario`` nor ``--config`` is given.
DEFAULT_SCENARIO = "fig34"
CONTROLLER_FILE = "TPSMC_Controller.fmu"
PLANT_FILE = "TPSMC_Plant.fmu"

_HERE = Path(__file__).resolve().parent
_FMU_SRC = _HERE.parent / "fmu_src"

_CAPABILITIES = {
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


@dataclass(frozen=True)
class BuildResult:
    """What :func:`build_fmus` wrote.

    Attributes
    ----------
    scenario : str
    out_dir, controller_fmu, plant_fmu, design_json : Path
    controller_guid, plant_guid : str
    runtime : str
        Name of the bundled runtime package (``_tpsmc_rt_<d8>``).
    """

    scenario: str
    out_dir: Path
    controller_fmu: Path
    plant_fmu: Path
    design_json: Path
    controller_guid: str
    plant_guid: str
    runtime: str

    def paths(self) -> tuple[Path, Path, Path]:
        return self.controller_fmu, self.plant_fmu, self.design_json


def _digest(files: dict) -> str:
    h = hashlib.sha256()
    for name in sorted(files):
        h.update(name.encode("utf-8") + b"\0" + len(files[name]).to_bytes(8, "little"))
        h.update(files[name])
    return h.hexdigest()


def runtime_package() -> tuple[str, dict[str, bytes]]:
    """The private runtime package: ``(name, {relative path: bytes})``.

    The name is ``_tpsmc_rt_`` + the first 8 hex digits of the SHA-256 of the
    copied sources; ``__init__.py`` is generated (it imports every submodule
    eagerly, so nothing is looked up later from a folder that may be gone).
    """
    files = {}
    for mod in RUNTIME_MODULES:
        files[f"{mod}.py"] = (_HERE / f"{mod}.py").read_bytes()
    glue = _FMU_SRC / "fmu_glue.py"
    if not glue.is_file():
        raise FileNotFoundError(
            f"{glue} not found: the FMU build needs the fmu_src/ folder of the tpsmc source tree")
    files["fmu_glue.py"] = glue.read_bytes()
    pm = Path(plant_models.__file__).resolve().parent
    for src in sorted(pm.glob("*.py")):
        files[f"plant_models/{src.name}"] = src.read_bytes()
    digest = _digest(files)
    name = f"_tpsmc_rt_{digest[:8]}"
    subs = ", ".join(list(RUNTIME_MODULES) + ["fmu_glue", "plant_models"])
    files["__init__.py"] = (
        f'"""Private runtime copy of tpsmc {__version__} for the TPSMC FMUs.\n\n'
        f"Generated by tpsmc.build; do not edit.  The modules are copies of tpsmc's\n"
        f"{', '.join(RUNTIME_MODULES)}, of fmu_src/fmu_glue.py and of the plant_models\n"
        f'package; the name carries the digest of their content.\n"""\n\n'
        f'__version__ = "{__version__}"\n'
        f'DIGEST = "{digest}"\n\n'
        f"from . import {subs}  # noqa: E402,F401\n\n"
        f'__all__ = ["__version__", "DIGEST"]\n').encode("utf-8")
    return name, files


def _as_scenario(scenario_or_path):
    from .scenario import Scenario, load_scenario
    if isinstance(scenario_or_path, Scenario):
        return scenario_or_path
    return load_scenario(scenario_or_path)


def _default_experiment(scenario) -> dict:
    return {"startTime": 0.0, "stopTime": float(scenario.stop_time),
            "stepSize": float(scenario.step)}


def controller_config(scenario, design) -> dict:
    """The controller FMU's configuration (``resources/tpsmc_controller.json``).

    Everything the controller needs and the start values of its variables:
    the TP model (``TPModel.to_dict()``), the scheduling matrix, the PDC gains
    ``K`` (r, 1, n), the sliding-mode constants, the reference (the internal
    harmonic reference starts as the scenario's, zeros when it has none) and
    the default experiment.
    """
    model, pdc = design.model, design.pdc
    K = pdc.K
    n = scenario.plant.n_states
    if K.ndim != 3 or K.shape[1] != 1 or K.shape[2] != n:
        raise ValueError(f"the controller FMU needs single-input gains K of shape (r, 1, {n}), "
                         f"got {K.shape}")
    return {
        "format": "tpsmc-controller-fmu", "version": 1,
        "scenario": scenario.name, "title": scenario.title,
        "plant_model": scenario.plant.name,
        "n_states": n, "n_vertices": int(model.n_vertices),
        "tp_model": model.to_dict(),
        "scheduling": [[float(v) for v in row] for row in scenario.plant.scheduling],
        "K": K.tolist(),
        "smc": scenario.smc.to_dict(),
        "reference": None if scenario.reference is None else scenario.reference.to_dict(),
        "design_settings": {"tp": scenario.tp, "pdc": scenario.pdc},
        "default_experiment": _default_experiment(scenario),
    }


def plant_config(scenario) -> dict:
    """The plant FMU's configuration (``resources/tpsmc_plant.json``): the plant model
    name, its parameters (start values) and the default experiment."""
    prm = scenario.plant_params
    params = {}
    for f in dataclasses.fields(prm):
        v = getattr(prm, f.name)
        params[f.name] = list(v) if isinstance(v, tuple) else v
    return {"format": "tpsmc-plant-fmu", "version": 1,
            "scenario": scenario.name, "title": scenario.title,
            "plant_model": scenario.plant.name, "params": params,
            "default_experiment": _default_experiment(scenario)}


def _json_bytes(data, allow_nan: bool = False) -> bytes:
    return (json.dumps(data, indent=1, sort_keys=True, allow_nan=allow_nan) + "\n").encode("utf-8")


#: Keys of ``PDCDesign.to_dict()`` left out of design.json (wall-clock timings), so that
#: the file is reproducible.
_VOLATILE = ("solve_time", "solver_time")


def _build_one(kind: str, config: dict, variables, runtime: tuple[str, dict], dest: Path,
               description: dict) -> str:
    """Build one FMU with PythonFMU, then replace its model description; returns the GUID."""
    from pythonfmu.builder import FmuBuilder

    rt_name, rt_files = runtime
    script_src = _FMU_SRC / f"tpsmc_{kind}.py"
    script_bytes = script_src.read_bytes()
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
        (stage / "tpsmc_runtime.txt").write_text(rt_name + "\n", encoding="utf-8")
        (stage / json_name).write_bytes(_json_bytes(config))
        modules_before = set(sys.modules)
        path_before = list(sys.path)
        try:
            raw = FmuBuilder.build_FMU(
                script, dest=Path(tmp) / "raw",
                project_files=[stage / "tpsmc_runtime.txt", stage / json_name, pkg])
        finally:
            # PythonFMU imports the script (and, through it, the runtime) from the
            # temporary folders and leaves them on sys.path; undo both, so that the
            # FMUs loaded later in this process import their own bundled copies
            for name in set(sys.modules) - modules_before:
                if name == module or name == rt_name or name.startswith(rt_name + "."):
                    del sys.modules[name]
            sys.path[:] = path_before
        part = dest.with_name(dest.name + ".part")
        guid = finalize_fmu(raw, part, variables, **description)
        os.replace(part, dest)
    return guid


def build_fmus(scenario_or_path=DEFAULT_SCENARIO, out_dir=None, *, design=None) -> BuildResult:
    """Run the design step of a scenario and write both FMUs and the design JSON.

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

    Raises
    ------
    tpsmc.scenario.ScenarioError
        Unknown scenario or invalid file.
    tpsmc.errors.InfeasibleDesignError
        The PDC design has no verified solution.
    ValueError
        The scenario does not fit the FMUs (not single-input, a seed outside
        the 32-bit range of an FMI Integer).
    """
    import pythonfmu

    scenario = _as_scenario(scenario_or_path)
    design = scenario.design() if design is None else design
    out = Path(out_dir) if out_dir is not None else DEFAULT_OUT / scenario.name
    out.mkdir(parents=True, exist_ok=True)
    runtime = runtime_package()
    ccfg = controller_config(scenario, design)
    pcfg = plant_config(scenario)
    tool = f"tpsmc {__version__} with PythonFMU {pythonfmu.__version__}"
    common = {"default_experiment": ccfg["default_experiment"], "capabilities": _CAPABILITIES,
              "log_categories": LOG_CATEGORIES, "generation_tool": tool,
              "version": __version__}
    title = f"scenario {scenario.name}" + (f": {scenario.title}" if scenario.title else "")
    ctrl_path = out / CONTROLLER_FILE
    plant_path = out / PLANT_FILE
    cguid = _build_one(
        "controller", ccfg, controller_variables(ccfg), runtime, ctrl_path,
        {"model_name": "TPSMC_Controller", "model_identifier": "TPSMC_Controller",
         "description": "TP-PDC equivalent control + adaptive (integral) sliding-mode control "
                        f"(Zhao, Sun, Li 2013), {title}", **common})
    pguid = _build_one(
        "plant", pcfg, plant_variables(scenario.plant, pcfg), runtime, plant_path,
        {"model_name": "TPSMC_Plant", "model_identifier": "TPSMC_Plant",
         "description": f"{scenario.plant.description or scenario.plant.name}, {title}", **common})
    design_path = out / "design.json"
    ddict = design.to_dict()
    ddict["pdc"] = {k: v for k, v in ddict["pdc"].items() if k not in _VOLATILE}
    doc = {"format": "tpsmc-design", "version": 1, "scenario": scenario.to_dict(),
           "design": ddict, "runtime": runtime[0],
           "fmus": {CONTROLLER_FILE: cguid, PLANT_FILE: pguid}}
    part = design_path.with_name(design_path.name + ".part")
    part.write_bytes(_json_bytes(doc, allow_nan=True))
    os.replace(part, design_path)
    return BuildResult(scenario.name, out, ctrl_path, plant_path, design_path, cguid, pguid,
                       runtime[0])


def add_fmu_kind_options(ap: argparse.ArgumentParser) -> None:
    """``--native`` / ``--pythonfmu`` (dest ``native``: True, False, or None for auto)."""
    kind = ap.add_mutually_exclusive_group()
    kind.add_argument("--native", dest="native", action="store_const", const=True, default=None,
                      help="native FMUs compiled from C (error if no C compiler); default: "
                           "native when a C compiler is available, else PythonFMU")
    kind.add_argument("--pythonfmu", dest="native", action="store_const", const=False,
                      help="PythonFMU units (need Python and numpy in the host)")


def main(argv=None, prog: str = "tpsmc build") -> int:
    """Command line: ``tpsmc build [--scenario NAME | --config FILE.toml] [--out DIR]``."""
    from .errors import TPSMCError
    from .scenario import scenario_names

    ap = argparse.ArgumentParser(
        prog=prog,
        description="Run the design step of a scenario (TP model, PDC gains) and write the "
                    "controller and plant FMUs (FMI 2.0 co-simulation) and design.json: "
                    "native FMUs compiled from C when a C compiler is available, else "
                    "PythonFMU units (force either with --native / --pythonfmu).")
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--scenario", metavar="NAME",
                     help=f"a bundled scenario: {', '.join(scenario_names())} "
                          f"(default {DEFAULT_SCENARIO})")
    src.add_argument("--config", metavar="FILE.toml", help="a scenario TOML file")
    ap.add_argument("--out", metavar="DIR",
                    help=f"output folder (default {DEFAULT_OUT}/<scenario name>)")
    add_fmu_kind_options(ap)
    args = ap.parse_args(argv)
    which = args.config if args.config is not None else (args.scenario or DEFAULT_SCENARIO)
    try:
        from .native_build import build_preferred
        res = build_preferred(which, args.out if args.out is not None else None,
                              native=args.native)
    except (TPSMCError, ValueError, OSError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    kind = "native (C)" if res.runtime == "native" else "PythonFMU"
    print(f"scenario {res.scenario}: wrote {kind} FMUs")
    for path, guid in ((res.controller_fmu, res.controller_guid), (res.plant_fmu, res.plant_guid),
                       (res.design_json, None)):
        extra = f"  guid {guid}" if guid else ""
        print(f"  {path}  ({path.stat().st_size} bytes){extra}")
    return 0
