"""Build the controller and plant FMUs of a scenario (the library of ``tpsmc build``).

Two builds write the same interface into the same folder layout::

    <out>/                          default: build/fmus/<scenario>/ (relative to the cwd)
        TPSMC_Controller.fmu        TP-PDC + adaptive (integral) SMC
        TPSMC_Plant.fmu             the plant, disturbance included
        design.json                 scenario, design (TP model, PDC gains; without the
                                    solver timings), runtime, GUIDs

* :func:`tpsmc.export.native.build_native`: compiled from C, no Python where
  they run (docs/native.md);
* :func:`tpsmc.export.pythonfmu.build_pythonfmu`: PythonFMU units, which need
  Python and numpy in the host (docs/fmus.md).

A scenario with a plant FMU from another tool (``[plant_fmu]``, docs/plant_fmus.md) gets
the controller FMU alone (its plant is that FMU).

:func:`build_fmus` picks one (``kind="auto"``: native where it can be built
here, else PythonFMU).  What both share (file names, configurations, the
result, design.json) is in :mod:`tpsmc.export.common`.
"""

from __future__ import annotations

from .common import (CONTROLLER_FILE, DEFAULT_OUT, DEFAULT_SCENARIO, DESIGN_FILE, FMU_KINDS,
                     PLANT_FILE, BuildResult, as_scenario, controller_config, plant_config)

__all__ = [
    "build_fmus", "BuildResult", "CONTROLLER_FILE", "PLANT_FILE", "DESIGN_FILE", "DEFAULT_OUT",
    "DEFAULT_SCENARIO", "FMU_KINDS", "controller_config", "plant_config",
    "PYTHONFMU_FMI3",
]


#: Why ``fmi_version=3`` is native only (the PythonFMU units stay FMI 2.0).
PYTHONFMU_FMI3 = ("FMI 3.0 is native-only: the PythonFMU units are FMI 2.0 (PythonFMU 0.7 "
                  "writes FMI 2.0 only; the separate pythonfmu3 project would need a second "
                  "Python glue and has binaries for x86_64-linux and x86_64-windows only); "
                  "build FMI 3.0 FMUs with --native")


def build_fmus(scenario_or_path=DEFAULT_SCENARIO, out_dir=None, *, kind: str = "auto",
               design=None, fmi_version: int = 2, platforms=None,
               fmi3_arrays: bool = False) -> BuildResult:
    """Run the design step of a scenario and write its controller and plant FMUs.

    Parameters
    ----------
    scenario_or_path : str, os.PathLike or tpsmc.scenario.Scenario
        A bundled scenario name, a scenario TOML file or a Scenario.
    out_dir : path-like, optional
        Output folder (created); default ``build/fmus/<scenario name>``.
    kind : {"auto", "native", "pythonfmu"}
        ``"native"``: compiled from C (an error where that cannot be built);
        ``"pythonfmu"``: PythonFMU units; ``"auto"`` (default): native when
        :func:`tpsmc.export.native.native_available` and the plant comes from a plant
        file (a Python plant gets PythonFMU units), else PythonFMU.
    design : tpsmc.scenario.Design, optional
        Default ``scenario.design()``.
    fmi_version : {2, 3}
        FMI 2.0 (default) or FMI 3.0 Co-Simulation; FMI 3.0 is native only
        (``kind="auto"`` then means native).
    platforms : None, "host", "all", str or sequence of str
        Native: the platforms of the binaries (:mod:`tpsmc.export.toolchain`);
        default the host's.
    fmi3_arrays : bool
        FMI 3.0: the rows of one base name as one array variable (``x``, ``K``);
        default every variable a scalar with the FMI 2.0 name (``x[1]``), which every
        FMI 3.0 host reads (docs/hosts.md).

    Returns
    -------
    BuildResult
        ``kind`` says which build was made.

    Raises
    ------
    ValueError
        A kind, FMI version or platform list that is not allowed, or FMI 3.0 /
        other platforms with PythonFMU units.
    """
    from .native import FMI_VERSIONS, build_native, native_available
    from .pythonfmu import build_pythonfmu
    from .toolchain import HOST_PLATFORM, parse_platforms

    if kind not in FMU_KINDS:
        raise ValueError(f"kind = {kind!r} is not allowed; allowed: {list(FMU_KINDS)}")
    if fmi_version not in FMI_VERSIONS:
        raise ValueError(f"fmi_version = {fmi_version!r} is not allowed; allowed: "
                         f"{', '.join(map(str, FMI_VERSIONS))}")
    if fmi3_arrays and fmi_version != 3:
        raise ValueError("fmi3_arrays applies to FMI 3.0 FMUs (fmi_version=3)")
    names = parse_platforms(platforms)
    scenario = as_scenario(scenario_or_path)
    if kind == "auto":
        kind = "native" if (fmi_version == 3 or names != (HOST_PLATFORM,)) or (
            native_available() and scenario.plant.is_generated) else "pythonfmu"
    if kind == "pythonfmu":
        if fmi_version == 3:
            raise ValueError(PYTHONFMU_FMI3)
        if names != (HOST_PLATFORM,):
            raise ValueError(f"--platforms {','.join(names)} applies to native FMUs; the "
                             f"PythonFMU units carry PythonFMU's own binaries (linux64, win64)")
        return build_pythonfmu(scenario, out_dir, design=design)
    return build_native(scenario, out_dir, design=design, fmi_version=fmi_version,
                        platforms=names, fmi3_arrays=fmi3_arrays)
