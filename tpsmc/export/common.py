"""What both FMU builds share: file names, configurations, the result, design.json.

The PythonFMU build (:mod:`tpsmc.export.pythonfmu`) and the native build
(:mod:`tpsmc.export.native`) write the same files into the same folder layout
from the same inputs; everything they have in common is declared here once:

* the file names (:data:`CONTROLLER_FILE`, :data:`PLANT_FILE`,
  :data:`DESIGN_FILE`) and the default output folder;
* the configurations that give the variable tables their start values
  (:func:`controller_config`, :func:`plant_config`);
* the model descriptions' texts (:func:`model_texts`);
* :class:`BuildResult` and the writer of ``design.json``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

__all__ = [
    "BuildResult", "CONTROLLER_FILE", "PLANT_FILE", "DESIGN_FILE", "DEFAULT_OUT",
    "DEFAULT_SCENARIO", "FMU_KINDS", "as_scenario", "default_experiment", "controller_config",
    "plant_config", "model_texts", "json_bytes", "write_design_json", "write_atomic",
    "plant_fmu_path",
]

#: File names in a build folder (the same for both builds).
CONTROLLER_FILE = "TPSMC_Controller.fmu"
PLANT_FILE = "TPSMC_Plant.fmu"
DESIGN_FILE = "design.json"
#: Default output root: ``<DEFAULT_OUT>/<scenario>/``.
DEFAULT_OUT = Path("build") / "fmus"
#: Scenario built when neither ``--scenario`` nor ``--config`` is given.
DEFAULT_SCENARIO = "fig34"
#: What ``kind`` of build :func:`tpsmc.export.build_fmus` makes: ``"auto"`` is native
#: where it can be built here, else PythonFMU.
FMU_KINDS = ("auto", "native", "pythonfmu")

#: Keys of ``PDCDesign.to_dict()`` left out of design.json (wall-clock timings), so
#: that the file is reproducible.
_VOLATILE = ("solve_time", "solver_time")


@dataclass(frozen=True)
class BuildResult:
    """What a build wrote.

    Attributes
    ----------
    scenario : str
    kind : {"pythonfmu", "native"}
    out_dir, controller_fmu, plant_fmu, design_json : Path
        With a plant FMU from another tool (the scenario's ``[plant_fmu]``) the build
        writes the controller FMU alone and ``plant_fmu`` is that FMU
        (:func:`plant_fmu_path`), ``plant_guid`` empty and ``plant_table`` ``()``.
    controller_guid, plant_guid : str
    runtime : str
        PythonFMU: the name of the bundled runtime package (``_tpsmc_rt_<d8>``);
        native: ``"native"``.
    controller_table, plant_table : tuple of tpsmc.runtime.variables.Variable
        The variable tables the FMUs were written from.
    fmi_version : {2, 3}
    platforms : tuple of str
        Native: the platforms of the binaries (``tpsmc.export.toolchain``).
    notes : tuple of str
        What the build could not do and why (e.g. no cross compiler).
    compile_seconds : dict
        Native: ``{platform: seconds the compiler ran for both FMUs}``.
    fmi3_arrays : bool
        FMI 3.0: the array layout (else every variable a scalar with its FMI 2.0 name).
    """

    scenario: str
    kind: str
    out_dir: Path
    controller_fmu: Path
    plant_fmu: Path
    design_json: Path
    controller_guid: str
    plant_guid: str
    runtime: str
    controller_table: tuple = field(default=(), repr=False)
    plant_table: tuple = field(default=(), repr=False)
    fmi_version: int = 2
    platforms: tuple = ()
    notes: tuple = ()
    compile_seconds: dict = field(default_factory=dict, repr=False)
    fmi3_arrays: bool = False


def as_scenario(scenario_or_path):
    """A :class:`tpsmc.scenario.Scenario` from itself, a bundled name or a TOML path."""
    from ..scenario import Scenario, load_scenario
    if isinstance(scenario_or_path, Scenario):
        return scenario_or_path
    return load_scenario(scenario_or_path)


def plant_fmu_path(scenario) -> Path:
    """The plant FMU of a scenario with ``[plant_fmu]`` (another tool's: tpsmc builds the
    controller FMU for it, not a plant FMU)."""
    return Path(scenario.plant_fmu.path)


def default_experiment(scenario) -> dict:
    """The DefaultExperiment of both FMUs: the scenario's horizon, and as the step the
    controller's sample period when it has one (``sample_period > 0``), else the
    scenario's step."""
    ts = float(scenario.smc.sample_period)
    return {"startTime": 0.0, "stopTime": float(scenario.stop_time),
            "stepSize": ts if ts > 0.0 else float(scenario.step)}


def controller_config(scenario, design) -> dict:
    """The controller configuration: the input of
    :func:`tpsmc.runtime.variables.controller_variables` (and, in the PythonFMU build,
    ``resources/tpsmc_controller.json``).

    Everything the controller needs and the start values of its variables:
    the TP model (``TPModel.to_dict()``), the plant it was designed for (its
    name, content digest and scheduling variables; the code of ``p = p(x)`` is
    the plant's, bundled or compiled beside), the PDC gains ``K`` (r, m, n), the
    sliding-mode constants, the reference (the internal harmonic reference
    starts as the scenario's, zeros when it has none) and the default
    experiment; with m > 1 inputs ``n_inputs``.
    """
    model, pdc = design.model, design.pdc
    K = pdc.K
    n, m = scenario.plant.n_states, scenario.plant.n_inputs
    if K.ndim != 3 or K.shape[1] != m or K.shape[2] != n:
        raise ValueError(f"the controller FMU needs the gains K of shape (r, m, n) = (r, {m}, "
                         f"{n}) of the plant's {m} input(s), got {K.shape}")
    extra = {} if m == 1 else {"n_inputs": m}
    return {**extra,
        "format": "tpsmc-controller-fmu", "version": 1,
        "scenario": scenario.name, "title": scenario.title,
        "plant_model": scenario.plant.name, "plant_digest": scenario.plant.digest,
        "scheduling_names": list(scenario.plant.scheduling_names),
        "n_states": n, "n_vertices": int(model.n_vertices),
        "tp_model": model.to_dict(),
        "K": K.tolist(),
        "smc": scenario.smc.to_dict(),
        "reference": None if scenario.reference is None else scenario.reference.to_dict(),
        "design_settings": {"tp": scenario.tp, "pdc": scenario.pdc},
        "default_experiment": default_experiment(scenario),
    }


def plant_config(scenario) -> dict:
    """The plant configuration (start values of the plant table): the plant model
    name, its parameters and the default experiment."""
    import dataclasses
    prm = scenario.plant_params
    params = {}
    for f in dataclasses.fields(prm):
        v = getattr(prm, f.name)
        params[f.name] = list(v) if isinstance(v, tuple) else v
    return {"format": "tpsmc-plant-fmu", "version": 1,
            "scenario": scenario.name, "title": scenario.title,
            "plant_model": scenario.plant.name, "plant_digest": scenario.plant.digest,
            "params": params,
            "default_experiment": default_experiment(scenario)}


def model_texts(scenario, how: str) -> dict:
    """``{"controller": description, "plant": description}`` of the model descriptions;
    ``how`` names the build (e.g. ``"compiled from C"``) or is empty."""
    title = f"scenario {scenario.name}" + (f": {scenario.title}" if scenario.title else "")
    tail = f"{how}, {title}" if how else title
    return {
        "controller": "TP-PDC equivalent control + adaptive (integral) sliding-mode control "
                      f"(Zhao, Sun, Li 2013), {tail}",
        "plant": f"{scenario.plant.description or scenario.plant.name}, {tail}",
    }


def json_bytes(data, allow_nan: bool = False) -> bytes:
    """Canonical JSON (sorted keys, one space indent, trailing newline) as UTF-8."""
    return (json.dumps(data, indent=1, sort_keys=True, allow_nan=allow_nan) + "\n").encode("utf-8")


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` by the rules of :mod:`tpsmc.output` (a temporary file in
    its folder and a rename; a link at ``path`` is refused, none is followed)."""
    from ..output import write_file

    write_file(path, data)


def write_design_json(out_dir: Path, scenario, design, *, runtime: str, guids: dict) -> Path:
    """Write ``design.json``: the scenario, its design (without solver timings), the
    runtime and the GUIDs ``{file name: GUID}``; returns the path."""
    ddict = design.to_dict()
    ddict["pdc"] = {k: v for k, v in ddict["pdc"].items() if k not in _VOLATILE}
    doc = {"format": "tpsmc-design", "version": 1, "scenario": scenario.to_dict(),
           "design": ddict, "runtime": runtime, "fmus": dict(guids)}
    path = Path(out_dir) / DESIGN_FILE
    write_atomic(path, json_bytes(doc, allow_nan=True))
    return path
