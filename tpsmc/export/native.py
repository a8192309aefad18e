"""The native (C) build of the controller and plant FMUs.

The native FMUs have the interface of the PythonFMU units (the same
:mod:`tpsmc.runtime.variables` tables: names, value references, causality,
variability, start values, units) and the numerics of the library
(:class:`tpsmc.runtime.control.AdaptiveSMC`, :class:`tpsmc.design.tp.TPModel` weights,
:mod:`plant_models.paper27`, :func:`tpsmc.runtime.integrate.step_plant`), compiled from
C with the system compiler.  They need no Python on the target.

What is written by hand and what is generated
---------------------------------------------
Hand-written, shipped as package data in ``tpsmc/native/``:

``fmi2_glue.c``, ``fmi3_glue.c``
    The FMI 2.0 and the FMI 3.0 Co-Simulation functions, once for every model
    (``fmi_version`` chooses which one an FMU is compiled with).
``fmi2_me.c``, ``fmi3_me.c``
    The Model Exchange functions, compiled into the FMUs whose model provides them
    (:data:`MODEL_EXCHANGE`: the plant, one FMU with both interfaces; its table has
    the state derivatives ``der(x[i])``).
``glue_common.c``
    What the two glues share (logging, checks, time bookkeeping, FMU states).
``tpsmc_native.h``
    The interface between the glue and a model.
``model_controller.[ch]``, ``model_plant.[ch]``
    The models: pure numerics on the instance's variables and memory.

Generated per FMU by :func:`generate_sources` from the variable table and the
design:

``model_config.h``
    Sizes, the instantiation token (GUID), the index of every variable the
    model uses (its *role*, e.g. ``CTRL_PSI``) and the model selection.
``model_data.c``
    Per FMI type: start values, kinds (causality/variability), names, the
    value-reference lookup; the model's vector roles; the baked design data
    (vertex systems, sampled weighting functions, scheduling matrix) as
    hexadecimal floating-point literals, so the C numbers are the Python
    numbers bit for bit.

Every variable of the table must have a role the model knows and every role
must be in the table: a change of the table that the C model does not follow
stops the build (:class:`NativeBuildError`) instead of giving a silently
different FMU.

FMU layout
----------
``modelDescription.xml`` (written by :mod:`tpsmc.export.model_description` from the same table;
FMI 2.0: with ``<SourceFiles>`` in ``<CoSimulation>``), one binary per platform
(``binaries/linux64/<id>.so`` by default; the folders and the cross compiler of
``platforms`` are in :mod:`tpsmc.export.toolchain`) and ``sources/`` with every
C file and the FMI headers (copied from fmpy's ``c-code`` directory at build
time; FMI 3.0: declared in ``sources/buildDescription.xml``), so ``fmpy
compile`` can rebuild the binary elsewhere.  Each binary is checked after the
build (:mod:`tpsmc.export.binaries`: format and architecture, every FMI function
of its version exported, only the platform's C runtime imported).
"""

from __future__ import annotations

import re
import subprocess
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from ..runtime import variables as fv
from ..runtime.errors import TPSMCError
from . import toolchain
from .common import (CONTROLLER_FILE, DEFAULT_OUT, PLANT_FILE, BuildResult, as_scenario,
                     controller_config, default_experiment, model_texts, plant_config,
                     plant_fmu_path, write_design_json)

__all__ = [
    "NativeBuildError", "NativeFMU", "CFLAGS", "LDFLAGS", "CONTROLLER_IDENTIFIER",
    "PLANT_IDENTIFIER", "CAPABILITIES", "CAPABILITIES3", "ME_CAPABILITIES", "ME_CAPABILITIES3",
    "MODEL_EXCHANGE", "FMI_VERSIONS", "compiled_sources", "plant_table",
    "native_available",
    "native_unavailable_reason", "fmi_headers_dir", "compiler", "controller_design_data",
    "shared_constants",
    "generate_sources", "compile_sources", "build_native_fmu", "build_native",
]

#: Compiler flags of the binaries (C99, warnings are errors, no FMA contraction
#: so that the operation order and rounding are the Python ones).
CFLAGS = toolchain.CFLAGS
#: Linker flags of the host binary: a shared object that resolves every symbol against
#: libc and libm.
LDFLAGS = ("-shared", "-Wl,-Bsymbolic", "-Wl,--no-undefined", "-Wl,--as-needed")
#: The FMI versions the native build writes (2.0 is the default).
FMI_VERSIONS = (2, 3)

#: Model identifiers (the binaries' names); the PythonFMU units are TPSMC_Controller and
#: TPSMC_Plant, so both builds can be loaded in one process.
CONTROLLER_IDENTIFIER = "TPSMC_Controller_native"
PLANT_IDENTIFIER = "TPSMC_Plant_native"

#: Per FMI version: the glue compiled into the FMU (with glue_common.c).
_GLUE = {2: "fmi2_glue.c", 3: "fmi3_glue.c"}
#: The models that provide Model Exchange beside Co-Simulation (TPSMC_MODEL_EXCHANGE).
MODEL_EXCHANGE = ("plant",)
#: Per FMI version: the Model Exchange functions of those models.
_ME_GLUE = {2: "fmi2_me.c", 3: "fmi3_me.c"}
_COMMON_FILES = ("tpsmc_native.h", "glue_common.c")
_MODEL_FILES = {"controller": ("model_controller.h", "model_controller.c"),
                "plant": ("model_plant.h", "model_plant.c")}
#: Per FMI version: the headers copied into sources/.  The model interface uses FMI 2.0's
#: status and number types (fmi2FunctionTypes.h holds types only), in both versions.
_FMI_HEADERS = {2: ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"),
                3: ("fmi2FunctionTypes.h", "fmi2TypesPlatform.h", "fmi3Functions.h",
                    "fmi3FunctionTypes.h", "fmi3PlatformTypes.h")}


class NativeBuildError(TPSMCError, RuntimeError):
    """A native FMU cannot be built (no compiler, a table the C model does not know, ...)."""


@dataclass(frozen=True)
class NativeFMU:
    """One native FMU written by :func:`build_native_fmu`.

    Attributes
    ----------
    path : Path
        The ``.fmu`` file.
    kind : {"controller", "plant"}
    model_identifier, guid : str
    table : tuple of tpsmc.runtime.variables.Variable
        The variable table it was generated from.
    fmi_version : {2, 3}
    """

    path: Path
    kind: str
    model_identifier: str
    guid: str
    table: tuple = field(repr=False)
    fmi_version: int = 2
    binaries: dict = field(default_factory=dict)
    """``{platform: archive path of its binary}``."""
    compile_seconds: dict = field(default_factory=dict, repr=False)
    """``{platform: seconds the compiler ran}`` (the build-time benchmark)."""


# ---------------------------------------------------------------------------
# toolchain


def compiler() -> str | None:
    """The C compiler of the host platform (``$CC``, else ``gcc``, else ``cc``), or None."""
    return toolchain.host_compiler()


def fmi_headers_dir() -> Path:
    """fmpy's directory of the FMI 2.0 and 3.0 headers (``fmpy/c-code``)."""
    try:
        import fmpy
    except ImportError as exc:  # pragma: no cover - fmpy is a dependency
        raise NativeBuildError("fmpy is needed for the FMI headers (fmpy/c-code)") from exc
    d = Path(fmpy.__file__).parent / "c-code"
    missing = sorted({h for hs in _FMI_HEADERS.values() for h in hs if not (d / h).is_file()})
    if missing:
        raise NativeBuildError(f"fmpy's c-code directory {d} lacks {missing}")
    return d


def native_unavailable_reason() -> str | None:
    """Why native FMUs cannot be built here (None when they can): they need linux64,
    a C compiler and fmpy's FMI headers."""
    import platform
    import sys
    if not toolchain.host_is_build_platform():
        return f"native FMUs are built on x86-64 Linux only, this is {sys.platform} {platform.machine()}"
    if compiler() is None:
        return "no C compiler found ($CC, gcc or cc)"
    try:
        fmi_headers_dir()
    except NativeBuildError as exc:
        return str(exc)
    return None


def native_available() -> bool:
    """True when native FMUs can be built here (see :func:`native_unavailable_reason`)."""
    return native_unavailable_reason() is None


def _source_text(name: str) -> str:
    return (resources.files("tpsmc") / "native" / name).read_text(encoding="utf-8")


def controller_design_data(model, plant) -> dict:
    """The TP model numbers and the plant code baked into the controller binary.

    Parameters
    ----------
    model : tpsmc.design.tp.TPModel
    plant : plant_models.PlantModel
        A plant from a plant file: its scheduling ``p = p(x)`` is compiled in
        (:meth:`plant_models.plant_file.PlantFile.c_scheduling`).

    Returns
    -------
    dict
        ``A`` (r, n*n), ``B`` (r, n*m, entry (l, j) at l m + j), per parameter ``lo, hi,
        tol, inv, gm1, U`` exactly as :meth:`tpsmc.design.tp.TPModel.vertex_weights` uses
        them, the names of the scheduling variables and the C code of ``tp_scheduling``.
    """
    A, B = model.vertex_matrices()
    r, n, _ = A.shape
    m = B.shape[2]
    if B.shape != (r, n, m) or not 1 <= m <= n:
        raise NativeBuildError(f"B has shape {B.shape}; the native controller needs (r, n, m) "
                               f"with 1 <= m <= n")
    _need_generated(plant)
    if plant.n_states != n or plant.n_scheduling != model.n_params:
        raise NativeBuildError(
            f"plant {plant.name!r} has {plant.n_states} states and {plant.n_scheduling} "
            f"scheduling variables, the TP model {n} and {model.n_params}")
    params = [{"lo": float(t.lo), "hi": float(t.hi), "tol": float(t.tol), "inv": float(t.inv),
               "gm1": int(t.gm1), "U": np.asarray(t.U, dtype=float)}
              for t in model.weight_tables()]
    return {"A": A.reshape(r, n * n), "B": B.reshape(r, n * m), "params": params,
            "names": list(plant.scheduling_names), "scheduling_c": plant.source.c_scheduling(),
            "n_states": n, "n_vertices": r, "n_inputs": m}


def _need_generated(plant) -> None:
    if plant is None or not plant.is_generated:
        ref = getattr(plant, "reference", plant)
        raise NativeBuildError(
            f"plant {ref!r} is given as Python: it gets PythonFMU units only (native FMUs "
            f"are compiled from a plant file's equations; write it as a plant file, "
            f"docs/plants.md, or build with --pythonfmu)")


# ---------------------------------------------------------------------------
# roles: which model quantity each table variable is

# field -> (role, C type); array roles take the variable's index
_CONTROLLER_ROLES = {
    "x": ("CTRL_X", "Real"), "xd": ("CTRL_XD", "Real"),
    "ControlOutput.u": ("CTRL_U", "Real"), "ControlOutput.u_eq": ("CTRL_U_EQ", "Real"),
    "ControlOutput.u_as": ("CTRL_U_AS", "Real"), "ControlOutput.sigma": ("CTRL_SIGMA", "Real"),
    "ControlOutput.k": ("CTRL_K_OUT", "Real"),
    "SMCParams.C": ("CTRL_C", "Real"), "SMCParams.k0": ("CTRL_K0", "Real"),
    "SMCParams.kbar": ("CTRL_KBAR", "Real"), "SMCParams.psi": ("CTRL_PSI", "Real"),
    "SMCParams.eps": ("CTRL_EPS", "Real"), "SMCParams.mu": ("CTRL_MU", "Real"),
    "SMCParams.surface": ("CTRL_SURFACE", "Integer"),
    "SMCParams.adaptation": ("CTRL_ADAPTATION", "Integer"),
    "SMCParams.internal_step": ("CTRL_INTERNAL_STEP", "Real"),
    "SMCParams.sample_period": ("CTRL_SAMPLE_PERIOD", "Real"),
    "SMCParams.computation_delay": ("CTRL_COMPUTATION_DELAY", "Integer"),
    "PDCDesign.K": ("CTRL_K", "Real"),
    "HarmonicReference.offset": ("CTRL_REF_OFFSET", "Real"),
    "HarmonicReference.sin": ("CTRL_REF_SIN", "Real"),
    "HarmonicReference.cos": ("CTRL_REF_COS", "Real"),
    "HarmonicReference.omega": ("CTRL_REF_OMEGA", "Real"),
    # the online study metrics (tpsmc.runtime.metrics.MetricAccumulator)
    **{f"MetricSettings.{k}": (f"CTRL_M_{k.upper()}", "Real")
       for k in ("start_time", "sigma_band", "settle_band", "divergence_bound")},
    **{f"RunMetrics.{k}": (f"CTRL_OUT_{k.upper()}", "Real") for k in fv.METRIC_OUTPUTS},
    # m > 1 inputs only: the switching law and the metrics of each channel
    "SMCParams.switching": ("CTRL_SWITCHING", "Integer"),
    **{f"RunMetrics.{k}": (f"CTRL_OUT_{k.upper()}", "Real") for k in fv.CHANNEL_METRIC_OUTPUTS},
}
#: The array roles of the controller and the size of each (in the C names of the sizes);
#: the quantities of the input channels are arrays of N_INPUTS (one input: one entry, the
#: scalar variable).
_CONTROLLER_ARRAYS = {
    "CTRL_X": "N_STATES", "CTRL_XD": "N_STATES", "CTRL_C": "N_INPUTS * N_STATES",
    "CTRL_K": "N_VERTICES * N_INPUTS * N_STATES", "CTRL_REF_OFFSET": "N_STATES",
    "CTRL_REF_SIN": "N_STATES", "CTRL_REF_COS": "N_STATES",
    **{role: "N_INPUTS" for role in ("CTRL_U", "CTRL_U_EQ", "CTRL_U_AS", "CTRL_SIGMA",
                                     "CTRL_K_OUT", "CTRL_K0", "CTRL_KBAR", "CTRL_PSI",
                                     "CTRL_EPS", "CTRL_MU")},
    **{f"CTRL_OUT_{k.upper()}": "N_INPUTS" for k in fv.CHANNEL_METRIC_OUTPUTS},
}
#: The roles a controller of one input does not have.
_MULTI_INPUT_ROLES = {"CTRL_SWITCHING"} | {f"CTRL_OUT_{k.upper()}"
                                           for k in fv.CHANNEL_METRIC_OUTPUTS}

#: Plant roles by what a field is, for any plant (the plant's own parameters are the
#: vector PLANT_PARAM, in declaration order).
_PLANT_ROLES = {"u": ("PLANT_U", "Real"), "x": ("PLANT_X", "Real"), "w": ("PLANT_W", "Real"),
                "dx": ("PLANT_DX", "Real"),
                "x0": ("PLANT_X0", "Real"), "w_offset": ("PLANT_W_OFFSET", "Real"),
                "w_amplitude": ("PLANT_W_AMPLITUDE", "Real"),
                "w_hold": ("PLANT_W_HOLD", "Real"), "w_seed": ("PLANT_W_SEED", "Integer"),
                "internal_step": ("PLANT_INTERNAL_STEP", "Real")}
_PLANT_ARRAYS = {"PLANT_X": "PLANT_N_STATES", "PLANT_X0": "PLANT_N_STATES",
                 "PLANT_PARAM": "PLANT_N_PARAMS_ALLOC", "PLANT_DX": "PLANT_N_STATES",
                 **{role: "PLANT_N_INPUTS" for role in ("PLANT_U", "PLANT_W", "PLANT_W_OFFSET",
                                                        "PLANT_W_AMPLITUDE", "PLANT_W_HOLD",
                                                        "PLANT_W_SEED")}}


def _plant_roles(plant) -> dict:
    """field -> (role, C type) of the plant table of ``plant`` (fields ``<Params>.<name>``)."""
    prefix = plant.params_type.__name__ + "."
    roles = {k if k in ("u", "x", "w", "dx") else prefix + k: v for k, v in _PLANT_ROLES.items()}
    for k, name in enumerate(plant.source.parameter_names):
        roles[prefix + name] = ("PLANT_PARAM", "Real", k)
    return roles


_KIND = {("parameter", "fixed"): "KIND_PARAMETER_FIXED",
         ("parameter", "tunable"): "KIND_PARAMETER_TUNABLE",
         ("input", "continuous"): "KIND_INPUT", ("input", "discrete"): "KIND_INPUT",
         ("output", "continuous"): "KIND_OUTPUT", ("output", "discrete"): "KIND_OUTPUT",
         ("local", "continuous"): "KIND_OUTPUT"}  # a state derivative: computed, read only


def _hexf(v: float) -> str:
    v = float(v)
    if not np.isfinite(v):
        raise NativeBuildError(f"cannot bake a non-finite number ({v!r}) into the binary")
    return v.hex()


def _c_string(s: str) -> str:
    """``s`` as a C string literal that means exactly its UTF-8 bytes: printable ASCII as
    itself (but ``"``, ``\\`` and ``?``, which could start a trigraph), every other byte
    as a three-digit octal escape (so no following character extends it)."""
    out = []
    for b in s.encode("utf-8"):
        c = chr(b)
        if 0x20 <= b < 0x7f and c not in '"\\?':
            out.append(c)
        else:
            out.append(f"\\{b:03o}")
    return '"' + "".join(out) + '"'


def _type_indices(table) -> dict[str, dict[int, int]]:
    """Per FMI type: ``{vr: index among the variables of that type}``."""
    out = {"Real": {}, "Integer": {}, "Boolean": {}}
    for v in table:
        out[v.type][v.vr] = len(out[v.type])
    return out


def _roles(kind: str, table, plant, n: int, r: int | None, m: int = 1):
    if kind == "controller":
        roles, arrays = _CONTROLLER_ROLES, _CONTROLLER_ARRAYS
        n_params = 0
        optional = _MULTI_INPUT_ROLES if m == 1 else set()
    else:
        _need_generated(plant)
        roles, arrays = _plant_roles(plant), _PLANT_ARRAYS
        n_params = len(plant.source.parameter_names)
        optional = set()
    idx = _type_indices(table)
    scalars: dict[str, int] = {}
    vectors: dict[str, dict[int, int]] = {}
    for v in table:
        if v.field not in roles:
            raise NativeBuildError(
                f"variable {v.name!r} (field {v.field!r}) has no role in the native {kind} "
                f"model; update tpsmc/native/model_{kind}.c and tpsmc.native_build")
        role, ctype, *fixed = roles[v.field]
        if v.type != ctype:
            raise NativeBuildError(
                f"variable {v.name!r} is {v.type}, the native {kind} model expects {ctype}")
        i = idx[v.type][v.vr]
        if role in arrays:
            if role == "CTRL_K":
                if len(v.index) != 3 or not 0 <= v.index[1] < m:
                    raise NativeBuildError(f"gain {v.name!r} index {v.index} is not (i, a, j) "
                                           f"with a < m = {m}")
                pos = (v.index[0] * m + v.index[1]) * n + v.index[2]
            elif role == "CTRL_C" and m > 1:
                if len(v.index) != 2:
                    raise NativeBuildError(f"surface entry {v.name!r} index {v.index} is not "
                                           f"(i, j)")
                pos = v.index[0] * n + v.index[1]
            elif fixed:
                pos = fixed[0]
            elif not v.index and arrays[role] in ("N_INPUTS", "PLANT_N_INPUTS") and m == 1:
                pos = 0  # the scalar variable of one input
            else:
                if len(v.index) != 1:
                    raise NativeBuildError(f"variable {v.name!r} index {v.index} is not (j,)")
                pos = v.index[0]
            if pos in vectors.get(role, {}) and not v.index:
                raise NativeBuildError(
                    f"variable {v.name!r} (field {v.field!r}) has the role {role} of another "
                    f"variable: each model quantity must appear once in the table")
            if pos in vectors.get(role, {}):
                raise NativeBuildError(
                    f"variable {v.name!r} repeats entry {pos} of {role}: each model quantity "
                    f"must appear once in the table")
            vectors.setdefault(role, {})[pos] = i
        else:
            if v.index:
                raise NativeBuildError(f"variable {v.name!r} is an array entry of scalar {role}")
            if role in scalars:
                raise NativeBuildError(
                    f"variable {v.name!r} (field {v.field!r}) has the role {role} of another "
                    f"variable: each model quantity must appear once in the table")
            scalars[role] = i
    present = set(scalars) | set(vectors)
    extra = sorted(present & optional)
    if extra:
        raise NativeBuildError(f"the {kind} table of one input has variables for {extra}")
    missing = sorted(set(r_[0] for r_ in roles.values()) - present - optional)
    if missing:
        raise NativeBuildError(f"the {kind} table lacks variables for {missing}")
    sizes = {"N_STATES": n, "PLANT_N_STATES": n, "N_INPUTS": m, "PLANT_N_INPUTS": m,
             "N_INPUTS * N_STATES": m * n, "N_VERTICES * N_INPUTS * N_STATES": (r or 0) * m * n,
             "PLANT_N_PARAMS_ALLOC": n_params}
    for role, entries in vectors.items():
        size = sizes[arrays[role]]
        if sorted(entries) != list(range(size)):
            raise NativeBuildError(f"{role} needs entries 0..{size - 1}, got {sorted(entries)}")
    return scalars, {k: [e[j] for j in range(len(e))] for k, e in vectors.items()}


def _array(ctype: str, name: str, values, fmt=str, per_line: int = 4) -> str:
    vals = [fmt(v) for v in values] or ["0"]
    lines = []
    for i in range(0, len(vals), per_line):
        lines.append("    " + ", ".join(vals[i:i + per_line]) + ",")
    return f"const {ctype} {name} = {{\n" + "\n".join(lines) + "\n};\n"


def shared_constants() -> list[str]:
    """``#define`` lines of the constants and enumerations the C models share with the
    Python code, from their Python definitions (so nothing is kept in sync by hand)."""
    from ..runtime.control import CB_RTOL, Adaptation, Surface, Switching
    from ..runtime.units import TIME_RTOL
    from ..runtime.integrate import MAX_SUBSTEPS, SUBSTEP_SLACK
    lines = ["/* Shared with the Python code (tpsmc.runtime.integrate, tpsmc.runtime.control, tpsmc.runtime.units). */"]
    for name, value in (("TPSMC_SUBSTEP_SLACK", SUBSTEP_SLACK), ("TPSMC_MAX_SUBSTEPS", MAX_SUBSTEPS),
                        ("TPSMC_TIME_RTOL", TIME_RTOL), ("TPSMC_CB_RTOL", CB_RTOL)):
        lines.append(f"#define {name} {_hexf(value)} /* {value!r} */")
    for enum in (Surface, Adaptation, Switching):
        lines += [f"#define {enum.__name__.upper()}_{m.name} {int(m)}" for m in enum]
    lines.append(f"#define TPSMC_LOG_DIVERGED {_c_string(fv.LOG_DIVERGED)}")
    return lines


def generate_sources(kind: str, table, *, model_identifier: str, guid: str,
                     plant=None, design_data: dict | None = None,
                     default_step: float = 1e-3, fmi_version: int = 2,
                     fmi3_arrays: bool = False) -> dict:
    """The generated C files of one FMU.

    Parameters
    ----------
    kind : {"controller", "plant"}
    table : tuple of tpsmc.runtime.variables.Variable
    model_identifier, guid : str
    plant : plant_models.PlantModel
        A plant from a plant file, for ``kind="plant"``: its equations are compiled
        in (:meth:`plant_models.plant_file.PlantFile.c_rhs`).
    design_data : dict
        :func:`controller_design_data`, for ``kind="controller"``.
    default_step : float
        The default experiment's step size (the plant's ``w`` output before
        the first step uses it, as :class:`tpsmc.runtime.units.PlantUnit`).
    fmi_version : {2, 3}
        3 adds the FMI 3.0 variables (:func:`_fmi3_sources`).
    fmi3_arrays : bool
        FMI 3.0: the array layout (:func:`tpsmc.export.model_description.fmi3_variables`).

    Returns
    -------
    dict
        ``{"model_config.h": text, "model_data.c": text}``.
    """
    if kind not in _MODEL_FILES:
        raise NativeBuildError(f"kind = {kind!r} is not allowed; allowed: 'controller', 'plant'")
    fv.check_table(table)
    if kind == "controller":
        if design_data is None:
            raise NativeBuildError("the controller needs design_data (controller_design_data)")
        n, r = design_data["n_states"], design_data["n_vertices"]
        m = design_data.get("n_inputs", 1)
    else:
        n, r = sum(1 for v in table if v.field == "x"), None
        m = plant.n_inputs
    scalars, vectors = _roles(kind, table, plant, n, r, m)
    by_type = {t: [v for v in table if v.type == t] for t in ("Real", "Integer", "Boolean")}
    max_vr = max(v.vr for v in table)
    head = ("/* Generated by tpsmc.export.native from tpsmc.runtime.variables and the plant file: "
            "do not edit. */\n")
    cfg = [head, "#ifndef MODEL_CONFIG_H", "#define MODEL_CONFIG_H", "",
           f"#define MODEL_IDENTIFIER_STRING {_c_string(model_identifier)}",
           f"#define INSTANTIATION_TOKEN {_c_string(guid)}",
           f"#define TPSMC_MODEL_{kind.upper()} 1",
           f"#define MODEL_KIND {_c_string(kind)}",
           f"#define DEFAULT_STEP_SIZE {_hexf(default_step)}",
           f"#define N_REALS {len(by_type['Real'])}",
           f"#define N_INTEGERS {len(by_type['Integer'])}",
           f"#define N_BOOLEANS {len(by_type['Boolean'])}",
           f"#define MAX_VR {max_vr}", "", *shared_constants(), "",
           "/* Variables (value reference: name, type index):"]
    idx = _type_indices(table)
    for v in table:
        cfg.append(f" *   {v.vr:3d}: {v.name} ({v.type} {idx[v.type][v.vr]}, {v.causality}, "
                   f"{v.variability})")
    cfg += [" */", "", "/* Roles: index among the variables of their type. */"]
    cfg += [f"#define {role} {i}" for role, i in sorted(scalars.items())]
    cfg.append("")
    if kind == "controller":
        U_size = sum(p["U"].size for p in design_data["params"])
        cfg += [f"#define N_STATES {n}", f"#define N_INPUTS {m}", f"#define N_VERTICES {r}",
                f"#define N_PARAMS {len(design_data['params'])}",
                f"#define TP_U_SIZE {U_size}", "", '#include "model_controller.h"']
    else:
        cfg += [f"#define PLANT_N_STATES {n}", f"#define PLANT_N_INPUTS {m}",
                f"#define PLANT_N_PARAMS {len(plant.source.parameter_names)}",
                "#define PLANT_N_PARAMS_ALLOC (PLANT_N_PARAMS > 0 ? PLANT_N_PARAMS : 1)", ""]
        if kind in MODEL_EXCHANGE:
            cfg += ["/* Model Exchange beside Co-Simulation (fmi2_me.c / fmi3_me.c). */",
                    "#define TPSMC_MODEL_EXCHANGE 1", ""]
        cfg.append('#include "model_plant.h"')
    cfg += ["", "#endif", ""]

    data = [head, "#include <math.h>", "", '#include "tpsmc_native.h"', "",
            "/* No fused multiply-add: keep the rounding of the Python code (GCC: the build",
            " * passes -ffp-contract=off; it does not implement this pragma). */",
            "#if defined(__clang__)", "#pragma STDC FP_CONTRACT OFF", "#endif", ""]
    starts = {"Real": [], "Integer": [], "Boolean": []}
    for t, vs in by_type.items():
        for v in vs:
            s = v.start
            starts[t].append(0 if s is None else s)
    data.append(_array("fmi2Real", "REAL_START[N_REALS_ALLOC]", starts["Real"], _hexf))
    data.append(_array("fmi2Integer", "INTEGER_START[N_INTEGERS_ALLOC]", starts["Integer"],
                       lambda s: str(int(s))))
    data.append(_array("fmi2Boolean", "BOOLEAN_START[N_BOOLEANS_ALLOC]", starts["Boolean"],
                       lambda s: "fmi2True" if s else "fmi2False"))
    for t, label in (("Real", "REAL"), ("Integer", "INTEGER"), ("Boolean", "BOOLEAN")):
        kinds = []
        for v in by_type[t]:
            key = (v.causality, v.variability)
            if key not in _KIND:
                raise NativeBuildError(f"variable {v.name!r}: causality/variability {key} unsupported")
            kinds.append(_KIND[key])
        data.append(_array("unsigned char", f"{label}_KIND[N_{label}S_ALLOC]", kinds, per_line=2))
        data.append(_array("char *const", f"{label}_NAME[N_{label}S_ALLOC]",
                           [_c_string(v.name) for v in by_type[t]] or ['""'], per_line=6))
        lookup = [-1] * (max_vr + 1)
        for i, v in enumerate(by_type[t]):
            lookup[v.vr] = i
        data.append(_array("short", f"VR_TO_{label}[MAX_VR + 1]", lookup, per_line=12))
    arrays = _CONTROLLER_ARRAYS if kind == "controller" else _PLANT_ARRAYS
    for role, entries in sorted(vectors.items()):
        data.append(_array("short", f"{role}[{arrays[role]}]", entries, per_line=12))
    if kind == "controller":
        dd = design_data
        lines = ["const TPParameter TP_PARAMETERS[N_PARAMS] = {"]
        offset = 0
        for p in dd["params"]:
            lines.append(f"    {{{_hexf(p['lo'])}, {_hexf(p['hi'])}, {_hexf(p['tol'])}, "
                         f"{_hexf(p['inv'])}, {p['gm1']}, {p['U'].shape[1]}, {offset}}},")
            offset += p["U"].size
        lines.append("};\n")
        data.append("\n".join(lines))
        Uflat = np.concatenate([p["U"].reshape(-1) for p in dd["params"]])
        data.append(_array("double", "TP_U[TP_U_SIZE]", Uflat, _hexf, per_line=3))
        for name, M, inner in (("TP_A", dd["A"], "N_STATES * N_STATES"),
                               ("TP_B", dd["B"], "N_STATES * N_INPUTS")):
            rows = ["    {" + ", ".join(_hexf(x) for x in row) + "}," for row in np.asarray(M)]
            data.append(f"const double {name}[N_VERTICES][{inner}] = {{\n" + "\n".join(rows)
                        + "\n};\n")
        data.append(_array("char *const", "TP_PARAMETER_NAME[N_PARAMS]",
                           [_c_string(nm) for nm in dd["names"]], per_line=6))
        data.append(_with_helpers(dd["scheduling_c"]))
    else:
        pf = plant.source
        params = pf.parameters
        data.append(_array("char *const", "PLANT_PARAM_NAME[PLANT_N_PARAMS_ALLOC]",
                           [_c_string(p["name"]) for p in params] or ['""'], per_line=6))
        for bound in ("min", "max"):
            data.append(_array("double", f"PLANT_PARAM_{bound.upper()}[PLANT_N_PARAMS_ALLOC]",
                               [0.0 if p[bound] is None else p[bound] for p in params] or [0.0],
                               _hexf, per_line=4))
            data.append(_array("unsigned char", f"PLANT_PARAM_HAS_{bound.upper()}"
                               f"[PLANT_N_PARAMS_ALLOC]",
                               [int(p[bound] is not None) for p in params] or [0], per_line=12))
        data.append(_with_helpers(pf.c_rhs()))
    if fmi_version == 3:
        cfg3, data3 = _fmi3_sources(table, fmi3_arrays)
        cfg[-2:-2] = cfg3
        data += data3
    return {"model_config.h": "\n".join(cfg), "model_data.c": "\n".join(data)}


_FMI3_TYPE_CODE = {"Float64": "FMI3_TYPE_FLOAT64", "Int32": "FMI3_TYPE_INT32",
                   "Boolean": "FMI3_TYPE_BOOLEAN"}


def _fmi3_sources(table, arrays: bool) -> tuple[list, list]:
    """The FMI 3.0 additions to model_config.h and model_data.c: the variables of
    :func:`tpsmc.export.model_description.fmi3_variables` (the one place that decides the
    layout: scalars, or the rows of one base name as arrays) as ``FMI3_VARIABLES`` (value
    reference, type, first index among the variables of its type, element count, name)
    and the lookup ``FMI3_VR_TO_VARIABLE``."""
    from .model_description import fmi3_variables
    fvars = fmi3_variables(table, arrays=arrays)
    idx = _type_indices(table)
    time_vr = len(table)
    layout = "arrays of the rows of one base name" if arrays else "scalars"
    cfg = [f"/* FMI 3.0: {len(fvars)} variables ({layout}), and time */", f"#define FMI3_N_VARIABLES {len(fvars)}", f"#define FMI3_TIME_VR {time_vr}",
           ""]
    rows, lookup = [], [-1] * (time_vr + 1)
    for k, f in enumerate(fvars):
        first = idx[f.first.type][f.first.vr]
        if [idx[f.first.type][v.vr] for v in f.rows] != list(range(first, first + f.size)):
            raise NativeBuildError(f"FMI 3.0 array {f.name!r}: its elements are not consecutive "
                                   f"variables of type {f.first.type}")
        rows.append(f"    {{{f.vr}, {_FMI3_TYPE_CODE[f.type]}, {first}, {f.size}, "
                    f"{_c_string(f.name)}}},")
        lookup[f.vr] = k
    data = ["const Fmi3Variable FMI3_VARIABLES[FMI3_N_VARIABLES] = {", *rows, "};\n",
            _array("short", "FMI3_VR_TO_VARIABLE[FMI3_TIME_VR + 1]", lookup, per_line=12)]
    return cfg, data


def _check_fmi_version(fmi_version) -> int:
    if fmi_version not in FMI_VERSIONS:
        raise NativeBuildError(f"fmi_version = {fmi_version!r} is not allowed; allowed: "
                               f"{', '.join(map(str, FMI_VERSIONS))}")
    return int(fmi_version)


def _build_description(kind: str, model_identifier: str) -> bytes:
    """FMI 3.0 ``sources/buildDescription.xml``: the compiled files of the FMU."""
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', '<fmiBuildDescription fmiVersion="3.0">',
             f'  <BuildConfiguration modelIdentifier="{model_identifier}">',
             '    <SourceFileSet language="C99" compilerOptions="-ffp-contract=off">']
    lines += [f'      <SourceFile name="{f}"/>' for f in compiled_sources(kind, 3)]
    lines += ["    </SourceFileSet>", '    <Library name="m"/>', "  </BuildConfiguration>",
              "</fmiBuildDescription>", ""]
    return "\n".join(lines).encode("utf-8")


def _with_helpers(code: str) -> str:
    """Generated code preceded by the helpers it calls (plant_models.expressions)."""
    from plant_models.expressions import c_helpers
    helpers = c_helpers(code)
    return (helpers + "\n" if helpers else "") + code


def _all_sources(kind: str, generated: dict, fmi_version: int = 2) -> dict:
    """Every file of ``sources/`` (name -> text), FMI headers included."""
    names = (_GLUE[fmi_version],) + _COMMON_FILES + _MODEL_FILES[kind] + \
        ((_ME_GLUE[fmi_version],) if kind in MODEL_EXCHANGE else ())
    files = {name: _source_text(name) for name in names}
    hdr = fmi_headers_dir()
    for h in _FMI_HEADERS[fmi_version]:
        files[h] = (hdr / h).read_text(encoding="utf-8")
    files.update(generated)
    return files


#: The translation unit compile_sources compiles: it includes the compiled sources (written
#: beside them for the compilation only; the FMU lists them, its importers compile those).
_UNIT = "tpsmc_unit.c"


def compiled_sources(kind: str, fmi_version: int = 2) -> list[str]:
    """The C files compiled into a ``kind`` FMU (the ``<SourceFiles>`` or
    ``buildDescription.xml`` list)."""
    me = [_ME_GLUE[fmi_version]] if kind in MODEL_EXCHANGE else []
    return [_GLUE[fmi_version], *me, "glue_common.c", _MODEL_FILES[kind][1], "model_data.c"]


def compile_sources(src_dir, kind: str, out_path, *, extra_flags=(), fmi_version: int = 2,
                    platform: str = toolchain.HOST_PLATFORM) -> Path:
    """Compile the ``sources/`` of a ``kind`` FMU in ``src_dir`` into ``out_path`` (the
    shared library of ``platform``, :mod:`tpsmc.export.toolchain`).

    Raises
    ------
    NativeBuildError
        No compiler for the platform, or the compiler failed (its output in the message).
    """
    src_dir = Path(src_dir)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path = out_path.resolve()
    name = f"out{toolchain.PLATFORMS[platform].suffix}"
    try:
        cmd = toolchain.compile_command(platform, [_UNIT], name, extra_flags=extra_flags)
    except toolchain.ToolchainError as exc:
        raise NativeBuildError(str(exc)) from None
    # the sources as one translation unit, so that the compiler inlines across them (the
    # glue's calls of the model, the model's of its generated functions); relative paths
    # in the sources folder: no temporary path enters the binary
    unit = src_dir / _UNIT
    unit.write_text("".join(f'#include "{f}"\n' for f in compiled_sources(kind, fmi_version)),
                    encoding="utf-8")
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=src_dir)
    finally:
        unit.unlink()
    built = src_dir / name
    if proc.returncode != 0 or not built.is_file():
        raise NativeBuildError(
            f"compiling the native {kind} FMU failed ({platform}, exit {proc.returncode}):\n"
            f"{' '.join(cmd)}\n{proc.stderr.strip()}")
    for extra in src_dir.glob("out.*"):  # import libraries, debug files: not shipped
        if extra != built:
            extra.unlink()
    built.replace(out_path)
    return out_path


#: CoSimulation capabilities of the native FMUs.
CAPABILITIES = {
    "needsExecutionTool": False, "canHandleVariableCommunicationStepSize": True,
    "canInterpolateInputs": False, "maxOutputDerivativeOrder": 0,
    "canRunAsynchronuously": False, "canBeInstantiatedOnlyOncePerProcess": False,
    "canNotUseMemoryManagementFunctions": False, "canGetAndSetFMUstate": True,
    "canSerializeFMUstate": True, "providesDirectionalDerivative": False,
}


#: CoSimulation capabilities of the FMI 3.0 native FMUs: the FMI 2.0 ones under their
#: FMI 3.0 names; no Event Mode, no early return, no intermediate update.
CAPABILITIES3 = {
    "needsExecutionTool": False, "canBeInstantiatedOnlyOncePerProcess": False,
    "canGetAndSetFMUState": True, "canSerializeFMUState": True,
    "providesDirectionalDerivatives": False, "providesAdjointDerivatives": False,
    "providesPerElementDependencies": False, "canHandleVariableCommunicationStepSize": True,
    "maxOutputDerivativeOrder": 0, "providesIntermediateUpdate": False,
    "mightReturnEarlyFromDoStep": False, "canReturnEarlyAfterIntermediateUpdate": False,
    "hasEventMode": False,
}


#: ModelExchange capabilities of the native FMUs that provide it (FMI 2.0): no event
#: indicators, completedIntegratorStep not needed, the FMU states as for Co-Simulation.
ME_CAPABILITIES = {
    "needsExecutionTool": False, "completedIntegratorStepNotNeeded": True,
    "canBeInstantiatedOnlyOncePerProcess": False, "canNotUseMemoryManagementFunctions": False,
    "canGetAndSetFMUstate": True, "canSerializeFMUstate": True,
    "providesDirectionalDerivative": False,
}
#: The same, FMI 3.0.
ME_CAPABILITIES3 = {
    "needsExecutionTool": False, "canBeInstantiatedOnlyOncePerProcess": False,
    "canGetAndSetFMUState": True, "canSerializeFMUState": True,
    "providesDirectionalDerivatives": False, "providesAdjointDerivatives": False,
    "providesPerElementDependencies": False, "needsCompletedIntegratorStep": False,
    "providesEvaluateDiscreteStates": False,
}


def plant_table(scenario) -> tuple:
    """The native plant FMU's variable table: :func:`tpsmc.runtime.variables.plant_variables`
    with the state derivatives of its Model Exchange interface."""
    return fv.plant_variables(scenario.plant, plant_config(scenario), state_derivatives=True)


def _with_source_files(md: bytes, files) -> bytes:
    """Declare the C sources in ``<CoSimulation>`` and, where there is one,
    ``<ModelExchange>`` (FMI 2.0 ``SourceFiles``)."""
    text = md.decode("utf-8")
    for tag in ("ModelExchange", "CoSimulation"):
        m = re.search(rf"^([ \t]*)<{tag}([^>]*?)/>[ \t]*$", text, flags=re.M)
        if m is None:
            if tag == "CoSimulation":
                raise NativeBuildError("the model description has no <CoSimulation .../> "
                                       "element")
            continue
        ind = m.group(1)
        block = [f"{ind}<{tag}{m.group(2)}>", f"{ind}  <SourceFiles>"]
        block += [f'{ind}    <File name="{f}"/>' for f in files]
        block += [f"{ind}  </SourceFiles>", f"{ind}</{tag}>"]
        text = text[:m.start()] + "\n".join(block) + text[m.end():]
    return text.encode("utf-8")


def _model_description(kind: str, table, guid: str, fmi_version: int = 2,
                       fmi3_arrays: bool = False, **kw) -> bytes:
    from . import model_description as fmi_md
    me = kind in MODEL_EXCHANGE
    if fmi_version == 3:
        cats = {k: v.replace("fmi2", "fmi3") for k, v in fv.LOG_CATEGORIES.items()}
        return fmi_md.model_description(variables=table, guid=guid, capabilities=CAPABILITIES3,
                                        log_categories=cats, fmi_version=3,
                                        fmi3_arrays=fmi3_arrays,
                                        model_exchange=ME_CAPABILITIES3 if me else None, **kw)
    md = fmi_md.model_description(variables=table, guid=guid, capabilities=CAPABILITIES,
                                  log_categories=dict(fv.LOG_CATEGORIES),
                                  model_exchange=ME_CAPABILITIES if me else None, **kw)
    return _with_source_files(md, compiled_sources(kind))


def build_native_fmu(kind: str, table, out_path, *, model_identifier: str, model_name: str,
                     description: str = "", plant=None,
                     design_data: dict | None = None,
                     default_experiment: dict | None = None, fmi_version: int = 2,
                     platforms=None, fmi3_arrays: bool = False) -> NativeFMU:
    """Generate, compile, check and package one native FMU.

    Parameters
    ----------
    kind : {"controller", "plant"}
    table : tuple of tpsmc.runtime.variables.Variable
    out_path : path-like
        The ``.fmu`` to write.
    model_identifier, model_name, description : str
    plant : plant_models.PlantModel
        For ``kind="plant"``: a plant from a plant file.
    design_data : dict
        For ``kind="controller"`` (:func:`controller_design_data`).
    default_experiment : dict, optional
        ``startTime``, ``stopTime``, ``stepSize`` of the model description
        (``stepSize`` also sets the plant's ``w`` output before the first step).
    fmi_version : {2, 3}
    platforms : sequence of str, optional
        Platform names (:data:`tpsmc.export.toolchain.PLATFORMS`) to compile
        for; default the host platform.  Every name must be buildable here.
    fmi3_arrays : bool
        FMI 3.0: the array layout (default: scalars, the FMI 2.0 names).

    Returns
    -------
    NativeFMU

    Notes
    -----
    The GUID is :func:`tpsmc.export.model_description.content_guid` of the model description and
    the sources written with an empty GUID; the binaries (which embed the GUID)
    are compiled from the sources, so the same inputs and compilers give the
    same FMU byte for byte (every compiler runs in the sources folder on
    relative paths, so no temporary path enters a binary).  Each binary must
    pass :func:`tpsmc.export.binaries.check_binary`.
    """
    from . import model_description as fmi_md
    from .binaries import check_binary
    fmi_version = _check_fmi_version(fmi_version)
    names = toolchain.parse_platforms(platforms)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    de = dict(default_experiment or {})
    step = float(de.get("stepSize", 1e-3))
    if fmi3_arrays and fmi_version != 3:
        raise NativeBuildError("fmi3_arrays applies to FMI 3.0 FMUs (fmi_version=3)")
    md_kw = dict(model_name=model_name, model_identifier=model_identifier,
                 description=description, default_experiment=de or None,
                 fmi_version=fmi_version, fmi3_arrays=bool(fmi3_arrays))

    def sources(guid):
        gen = generate_sources(kind, table, model_identifier=model_identifier, guid=guid,
                               plant=plant, design_data=design_data,
                               default_step=step, fmi_version=fmi_version,
                               fmi3_arrays=bool(fmi3_arrays))
        files = {f"sources/{k}": v.encode("utf-8")
                 for k, v in _all_sources(kind, gen, fmi_version).items()}
        if fmi_version == 3:
            files["sources/buildDescription.xml"] = _build_description(kind, model_identifier)
        return files

    guid = fmi_md.content_guid(_model_description(kind, table, "", **md_kw), sources(""))
    entries = sources(guid)
    binaries, seconds = {}, {}
    with tempfile.TemporaryDirectory(prefix="tpsmc_native_") as tmp:
        src = Path(tmp) / "sources"
        src.mkdir()
        for name, data in entries.items():
            (src / name[len("sources/"):]).write_bytes(data)
        for plat in names:
            suffix = toolchain.PLATFORMS[plat].suffix
            t0 = time.perf_counter()
            lib = compile_sources(src, kind, Path(tmp) / plat / f"{model_identifier}{suffix}",
                                  fmi_version=fmi_version, platform=plat)
            seconds[plat] = time.perf_counter() - t0
            data = lib.read_bytes()
            problems = check_binary(data, plat, fmi_version,
                                    model_exchange=kind in MODEL_EXCHANGE)
            if problems:
                raise NativeBuildError(f"the {kind} binary fails its checks: "
                                       + "; ".join(problems))
            arc = f"binaries/{toolchain.binary_folder(plat, fmi_version)}/{model_identifier}{suffix}"
            entries[arc] = data
            binaries[plat] = arc
    entries["modelDescription.xml"] = _model_description(kind, table, guid, **md_kw)
    fmi_md.write_fmu(out_path, entries)
    return NativeFMU(out_path, kind, model_identifier, guid, tuple(table), fmi_version,
                     binaries, seconds)


def buildable_platforms(platforms) -> tuple[tuple, str | None]:
    """The platforms of ``platforms`` that can be built here, and a note on the others.

    Without the cross compiler only the host platform is built; the note says what to
    install.  Raises :class:`tpsmc.export.toolchain.ToolchainError` for unknown names.
    """
    names = toolchain.parse_platforms(platforms)
    cross = [n for n in names if n != toolchain.HOST_PLATFORM]
    if cross and not toolchain.cross_available():
        note = (f"not built for {', '.join(cross)}: no cross compiler ({toolchain.CROSS_INSTALL_HINT});"
                f" built for {toolchain.HOST_PLATFORM} only")
        return (toolchain.HOST_PLATFORM,), note
    return names, None


def build_native(scenario_or_path, out_dir=None, *, design=None, fmi_version: int = 2,
                 platforms=None, fmi3_arrays: bool = False) -> BuildResult:
    """Build the native controller and plant FMUs of a scenario.

    Parameters
    ----------
    scenario_or_path : tpsmc.scenario.Scenario, str or os.PathLike
        A scenario, the name of a bundled one or a scenario file.
    out_dir : path-like, optional
        Where ``TPSMC_Controller.fmu``, ``TPSMC_Plant.fmu`` and ``design.json``
        are written (created); default ``build/fmus/<scenario name>``.
    design : tpsmc.scenario.Design, optional
        Default: ``scenario.design()``.
    fmi_version : {2, 3}
        FMI 2.0 (default) or FMI 3.0 Co-Simulation.
    platforms : None, "host", "all", str or sequence of str
        The platforms of the binaries (:func:`tpsmc.export.toolchain.parse_platforms`);
        default the host's.  Without the cross compiler the host platform is built
        alone, with a :class:`UserWarning` (and ``notes``) saying what to install.
    fmi3_arrays : bool
        FMI 3.0: the array layout (:func:`tpsmc.export.model_description.fmi3_variables`);
        default every variable a scalar with its FMI 2.0 name.

    Returns
    -------
    BuildResult
        ``kind = runtime = "native"``; ``platforms`` built, ``notes``.  A scenario with a
        plant FMU (``[plant_fmu]``) gets the controller FMU alone: ``plant_fmu`` is then
        its plant FMU (:func:`tpsmc.export.common.plant_fmu_path`).

    Raises
    ------
    NativeBuildError
        No C compiler, a plant without a C model, a variable table the C
        models do not know, an unknown platform or FMI version, or a binary
        that fails its checks.
    """
    fmi_version = _check_fmi_version(fmi_version)
    if fmi3_arrays and fmi_version != 3:
        raise NativeBuildError("fmi3_arrays applies to FMI 3.0 FMUs (fmi_version=3)")
    try:
        names, note = buildable_platforms(platforms)
    except toolchain.ToolchainError as exc:
        raise NativeBuildError(str(exc)) from None
    if note:
        warnings.warn(note, UserWarning, stacklevel=2)
    scenario = as_scenario(scenario_or_path)
    _need_generated(scenario.plant)
    out = Path(out_dir) if out_dir is not None else DEFAULT_OUT / scenario.name
    out.mkdir(parents=True, exist_ok=True)
    design = scenario.design() if design is None else design
    ctable = fv.controller_variables(controller_config(scenario, design))
    ptable = plant_table(scenario)
    data = controller_design_data(design.model, scenario.plant)
    de = default_experiment(scenario)
    texts = model_texts(scenario, "compiled from C")
    common = dict(default_experiment=de, fmi_version=fmi_version, platforms=names,
                  fmi3_arrays=bool(fmi3_arrays))
    ctrl = build_native_fmu(
        "controller", ctable, out / CONTROLLER_FILE, model_identifier=CONTROLLER_IDENTIFIER,
        model_name="TPSMC_Controller", design_data=data, description=texts["controller"],
        **common)
    if scenario.plant_fmu is None:
        plant = build_native_fmu(
            "plant", ptable, out / PLANT_FILE, model_identifier=PLANT_IDENTIFIER,
            model_name="TPSMC_Plant", plant=scenario.plant, description=texts["plant"],
            **common)
        plant_path, plant_guid, plant_seconds = plant.path, plant.guid, plant.compile_seconds
        guids = {CONTROLLER_FILE: ctrl.guid, PLANT_FILE: plant.guid}
    else:  # the plant is the scenario's own plant FMU
        plant_path, plant_guid, plant_seconds, ptable = plant_fmu_path(scenario), "", {}, ()
        guids = {CONTROLLER_FILE: ctrl.guid}
    design_path = write_design_json(out, scenario, design, runtime="native", guids=guids)
    seconds = {p: ctrl.compile_seconds[p] + plant_seconds.get(p, 0.0) for p in names}
    return BuildResult(scenario.name, "native", out, ctrl.path, plant_path, design_path,
                       ctrl.guid, plant_guid, "native", ctable, ptable,
                       fmi_version=fmi_version, platforms=names,
                       notes=(note,) if note else (), compile_seconds=seconds,
                       fmi3_arrays=bool(fmi3_arrays))
