"""Build the controller and plant FMUs of a scenario (``tpsmc build``, ``build_fmu.py``).

Two builds write the same interface into the same folder layout::

    <out>/                          default: build/fmus/<scenario>/ (relative to the cwd)
        TPSMC_Controller.fmu        TP-PDC + adaptive (integral) SMC
        TPSMC_Plant.fmu             the plant, disturbance included
        design.json                 scenario, design (TP model, PDC gains; without the
                                    solver timings), runtime, GUIDs

* :func:`tpsmc.build.native.build_native`: compiled from C, no Python where
  they run (docs/native.md);
* :func:`tpsmc.build.pythonfmu.build_pythonfmu`: PythonFMU units, which need
  Python and numpy in the host (docs/fmus.md).

:func:`build_fmus` picks one (``kind="auto"``: native where it can be built
here, else PythonFMU).  What both share (file names, configurations, the
result, design.json) is in :mod:`tpsmc.build.common`.
"""

from __future__ import annotations

import argparse
import sys

from .common import (CONTROLLER_FILE, DEFAULT_OUT, DEFAULT_SCENARIO, DESIGN_FILE, FMU_KINDS,
                     PLANT_FILE, BuildResult, as_scenario, controller_config, plant_config)

__all__ = [
    "build_fmus", "BuildResult", "CONTROLLER_FILE", "PLANT_FILE", "DESIGN_FILE", "DEFAULT_OUT",
    "DEFAULT_SCENARIO", "FMU_KINDS", "controller_config", "plant_config",
    "add_fmu_kind_options", "main",
]


def build_fmus(scenario_or_path=DEFAULT_SCENARIO, out_dir=None, *, kind: str = "auto",
               design=None) -> BuildResult:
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
        :func:`tpsmc.build.native.native_available` and the plant has a C model,
        else PythonFMU.
    design : tpsmc.scenario.Design, optional
        Default ``scenario.design()``.

    Returns
    -------
    BuildResult
        ``kind`` says which build was made.
    """
    from .native import NATIVE_PLANTS, build_native, native_available
    from .pythonfmu import build_pythonfmu

    if kind not in FMU_KINDS:
        raise ValueError(f"kind = {kind!r} is not allowed; allowed: {list(FMU_KINDS)}")
    scenario = as_scenario(scenario_or_path)
    if kind == "auto":
        kind = "native" if native_available() and scenario.plant.name in NATIVE_PLANTS \
            else "pythonfmu"
    build = build_native if kind == "native" else build_pythonfmu
    return build(scenario, out_dir, design=design)


def add_fmu_kind_options(ap: argparse.ArgumentParser) -> None:
    """``--native`` / ``--pythonfmu`` (dest ``fmu_kind``: "native", "pythonfmu" or "auto")."""
    kind = ap.add_mutually_exclusive_group()
    kind.add_argument("--native", dest="fmu_kind", action="store_const", const="native",
                      default="auto",
                      help="native FMUs compiled from C (error if no C compiler); default: "
                           "native when a C compiler is available, else PythonFMU")
    kind.add_argument("--pythonfmu", dest="fmu_kind", action="store_const", const="pythonfmu",
                      help="PythonFMU units (need Python and numpy in the host)")


def main(argv=None, prog: str = "tpsmc build") -> int:
    """Command line: ``tpsmc build [--scenario NAME | --config FILE.toml] [--out DIR]``."""
    from ..errors import TPSMCError
    from ..scenario import scenario_names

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
        res = build_fmus(which, args.out, kind=args.fmu_kind)
    except (TPSMCError, ValueError, OSError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    label = "native (C)" if res.kind == "native" else "PythonFMU"
    print(f"scenario {res.scenario}: wrote {label} FMUs")
    for path, guid in ((res.controller_fmu, res.controller_guid), (res.plant_fmu, res.plant_guid),
                       (res.design_json, None)):
        extra = f"  guid {guid}" if guid else ""
        print(f"  {path}  ({path.stat().st_size} bytes){extra}")
    if res.kind == "pythonfmu":
        from .pythonfmu import NOTICE
        print(NOTICE)
    return 0
