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
    "add_fmu_kind_options", "add_fmi_options", "PYTHONFMU_FMI3", "main",
]


#: Why ``fmi_version=3`` is native only (the PythonFMU units stay FMI 2.0).
PYTHONFMU_FMI3 = ("FMI 3.0 is native-only: the PythonFMU units are FMI 2.0 (PythonFMU 0.7 "
                  "writes FMI 2.0 only; the separate pythonfmu3 project would need a second "
                  "Python glue and has binaries for x86_64-linux and x86_64-windows only); "
                  "build FMI 3.0 FMUs with --native")


def build_fmus(scenario_or_path=DEFAULT_SCENARIO, out_dir=None, *, kind: str = "auto",
               design=None, fmi_version: int = 2, platforms=None) -> BuildResult:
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
        :func:`tpsmc.build.native.native_available` and the plant comes from a plant
        file (a Python plant gets PythonFMU units), else PythonFMU.
    design : tpsmc.scenario.Design, optional
        Default ``scenario.design()``.
    fmi_version : {2, 3}
        FMI 2.0 (default) or FMI 3.0 Co-Simulation; FMI 3.0 is native only
        (``kind="auto"`` then means native).
    platforms : None, "host", "all", str or sequence of str
        Native: the platforms of the binaries (:mod:`tpsmc.build.toolchain`);
        default the host's.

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
                        platforms=names)


def add_fmu_kind_options(ap: argparse.ArgumentParser) -> None:
    """``--native`` / ``--pythonfmu`` (dest ``fmu_kind``: "native", "pythonfmu" or "auto")."""
    kind = ap.add_mutually_exclusive_group()
    kind.add_argument("--native", dest="fmu_kind", action="store_const", const="native",
                      default="auto",
                      help="native FMUs compiled from C (error if no C compiler); default: "
                           "native when a C compiler is available, else PythonFMU")
    kind.add_argument("--pythonfmu", dest="fmu_kind", action="store_const", const="pythonfmu",
                      help="PythonFMU units (need Python and numpy in the host)")


def add_fmi_options(ap: argparse.ArgumentParser) -> None:
    """``--fmi-version {2,3}`` (dest ``fmi_version``) and ``--platforms`` (dest ``platforms``)."""
    from .toolchain import PLATFORMS
    ap.add_argument("--fmi-version", type=int, choices=(2, 3), default=2,
                    help="FMI version of the FMUs (default 2; 3 is native only)")
    ap.add_argument("--platforms", metavar="LIST", default=None,
                    help=f"native binaries for: host (default), all, or a comma-separated "
                         f"list of {', '.join(PLATFORMS)} (other than the host: needs "
                         f"pip install ziglang)")


def main(argv=None, prog: str = "tpsmc build") -> int:
    """Command line: ``tpsmc build [--scenario NAME | --config FILE.toml] [--out DIR]``."""
    from ..cli import Parser, error_message
    from ..errors import TPSMCError
    from ..scenario import add_limit_options, load_scenario, scenario_names, settings_of

    ap = Parser(
        prog=prog,
        description="Run the design step of a scenario (TP model, PDC gains) and write the "
                    "controller and plant FMUs (FMI 2.0 or 3.0 co-simulation) and "
                    "design.json: native FMUs compiled from C when a C compiler is "
                    "available, else PythonFMU units (force either with --native / "
                    "--pythonfmu; FMI 3.0 and --platforms are native only).")
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--scenario", metavar="NAME",
                     help=f"a bundled scenario: {', '.join(scenario_names())} "
                          f"(default {DEFAULT_SCENARIO})")
    src.add_argument("--config", metavar="FILE.toml", help="a scenario TOML file")
    ap.add_argument("--out", metavar="DIR",
                    help=f"output folder (default {DEFAULT_OUT}/<scenario name>)")
    add_fmu_kind_options(ap)
    add_fmi_options(ap)
    add_limit_options(ap)
    args = ap.parse_args(argv)
    which = args.config if args.config is not None else (args.scenario or DEFAULT_SCENARIO)
    try:
        import warnings

        from ..output import OutputFolder
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # printed below, from res.notes
            scenario = load_scenario(which, settings=settings_of(args))
            if args.out is not None:
                OutputFolder(args.out).close()  # the chosen folder: created, checked
            res = build_fmus(scenario, args.out, kind=args.fmu_kind,
                             fmi_version=args.fmi_version, platforms=args.platforms)
    except (TPSMCError, ValueError, OSError) as exc:
        print(error_message(f"{prog}: error: ", exc), file=sys.stderr)
        return 2
    label = "native (C)" if res.kind == "native" else "PythonFMU"
    print(f"scenario {res.scenario}: wrote {label} FMUs, FMI {res.fmi_version}.0")
    for note in res.notes:
        print(f"{prog}: note: {note}", file=sys.stderr)
    for plat in res.platforms:
        print(f"  binaries for {plat}: compiled in {res.compile_seconds[plat]:.2f} s")
    for path, guid in ((res.controller_fmu, res.controller_guid), (res.plant_fmu, res.plant_guid),
                       (res.design_json, None)):
        extra = f"  guid {guid}" if guid else ""
        print(f"  {path}  ({path.stat().st_size} bytes){extra}")
    if res.kind == "pythonfmu":
        from .pythonfmu import NOTICE
        print(NOTICE)
    return 0
