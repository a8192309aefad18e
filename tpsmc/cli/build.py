"""``tpsmc build`` (also ``build_fmu.py``): the design step of a scenario and its
controller and plant FMUs (:func:`tpsmc.export.build_fmus`)."""

from __future__ import annotations

import sys

from .options import (Parser, add_fmi_options, add_fmu_kind_options, add_limit_options,
                      error_message, settings_of)

__all__ = ["main"]


def main(argv=None, prog: str = "tpsmc build") -> int:
    """Command line: ``tpsmc build [--scenario NAME | --config FILE.toml] [--out DIR]``."""
    from ..export import DEFAULT_OUT, DEFAULT_SCENARIO, build_fmus
    from ..runtime.errors import TPSMCError
    from ..scenario import scenario_names

    ap = Parser(
        prog=prog,
        description="Run the design step of a scenario (TP model, PDC gains) and write the "
                    "controller and plant FMUs (FMI 2.0 or 3.0 co-simulation) and "
                    "design.json: native FMUs compiled from C when a C compiler is "
                    "available, else PythonFMU units (force either with --native / "
                    "--pythonfmu; FMI 3.0 and --platforms are native only).  A scenario "
                    "with a plant FMU from another tool ([plant_fmu]) gets the controller "
                    "FMU for it and <scenario>.ssp wiring the two by the FMU's names.")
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
            from ..cosim.fmu_design import load_any_scenario
            scenario = load_any_scenario(which, settings=settings_of(args))
            agreement = None
            if scenario.plant_fmu is not None:  # before anything is written
                from ..cosim.plant_fmu import check_agreement, open_plant_fmu
                fmu = open_plant_fmu(scenario)
                agreement = "designed from the plant FMU (no plant file)" \
                    if scenario.designed_from_fmu else check_agreement(scenario, fmu).describe()
            if args.out is not None:
                OutputFolder(args.out).close()  # the chosen folder: created, checked
            res = build_fmus(scenario, args.out, kind=args.fmu_kind,
                             fmi_version=args.fmi_version, platforms=args.platforms,
                             fmi3_arrays=args.fmi3_arrays)
            ssp = _plant_fmu_ssp(scenario, res) if agreement is not None else None
    except (TPSMCError, ValueError, OSError) as exc:
        print(error_message(f"{prog}: error: ", exc), file=sys.stderr)
        return 2
    label = "native (C)" if res.kind == "native" else "PythonFMU"
    layout = (" (arrays)" if res.fmi3_arrays else " (scalars)") if res.fmi_version == 3 else ""
    if agreement is not None:
        print(f"scenario {res.scenario}: wrote the {label} controller FMU, FMI "
              f"{res.fmi_version}.0{layout}, for the plant FMU {res.plant_fmu}")
        print(f"  {agreement}")
        _print_files(res, ssp)
        return 0
    print(f"scenario {res.scenario}: wrote {label} FMUs, FMI {res.fmi_version}.0{layout}")
    for note in res.notes:
        print(f"{prog}: note: {note}", file=sys.stderr)
    for plat in res.platforms:
        print(f"  binaries for {plat}: compiled in {res.compile_seconds[plat]:.2f} s")
    _print_files(res, None)
    return 0


def _plant_fmu_ssp(scenario, res):
    """The SSP of the controller FMU and the scenario's plant FMU, wired by the FMU's names
    (``<out>/<scenario>.ssp``), or the reason why there is none."""
    from ..cosim.plant_fmu import open_plant_fmu
    from ..cosim.ssp import export_closed_loop_ssp
    if open_plant_fmu(scenario).md.coSimulation is None:
        return ("no SSP: the plant FMU has no Co-Simulation interface, and an SSP's tools "
                "co-simulate Co-Simulation FMUs")
    return export_closed_loop_ssp((res.controller_fmu, res.plant_fmu), scenario,
                                  res.out_dir / f"{scenario.name}.ssp", fmi3=True)


def _print_files(res, ssp) -> None:
    rows = [(res.controller_fmu, res.controller_guid)]
    if res.plant_guid:
        rows.append((res.plant_fmu, res.plant_guid))
    rows.append((res.design_json, None))
    if ssp is not None and not isinstance(ssp, str):
        rows.append((ssp, None))
    for path, guid in rows:
        extra = f"  guid {guid}" if guid else ""
        print(f"  {path}  ({path.stat().st_size} bytes){extra}")
    if isinstance(ssp, str):
        print(f"  {ssp}")
    if res.kind == "pythonfmu":
        from ..export.pythonfmu import NOTICE
        print(NOTICE)
