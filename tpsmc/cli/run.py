"""``tpsmc simulate`` and ``tpsmc figures``: scenarios through an engine, their tables,
figures and summary (the options and the output files: :mod:`tpsmc.cli`)."""

from __future__ import annotations

import csv
import difflib
import math
import sys
import time
from pathlib import Path

from ..cosim.engines import ENGINES, RunFailed, engine
from ..runtime.errors import shown
from .options import (PROG, CLIError, add_fmu_kind_options, add_limit_options,
                      parse_assignment, positive_float, settings_of)

__all__ = ["add_run_options", "run_scenario", "summary_row", "print_summary", "write_summary",
           "cmd_simulate", "cmd_figures", "checked_plant_fmu"]


def _split_sets(scenario, assignments):
    """``(scenario overrides, FMU-only start values)``; unknown names are a CLIError."""
    allowed = set(scenario.override_names())
    overrides, fmu_values = {}, {}
    fmu_names = _fmu_only_names(scenario)
    from ..scenario import PLANT_FMU_START
    for text in assignments or ():
        name, value = parse_assignment(text)
        if name in allowed or (scenario.plant_fmu is not None
                               and name.startswith(PLANT_FMU_START)):
            overrides[name] = value  # a plant FMU's names are checked when it is opened
        elif name in fmu_names:
            fmu_values[name] = value
        else:
            close = difflib.get_close_matches(name, sorted(allowed | fmu_names), n=5,
                                              cutoff=0.5) if len(name) <= 200 else []
            raise CLIError(
                f"--set {shown(name)}: unknown name for scenario {scenario.name!r}"
                + (f"; close matches: {close}" if close else "")
                + f" (see `{PROG} info {scenario.name}` for every name)")
    return overrides, fmu_values


def _fmu_only_names(scenario) -> set[str]:
    """FMU start-value names of the closed loop that are no scenario override name."""
    from ..cosim.closed_loop import closed_loop_start_values
    n = scenario.plant.n_states
    names = {f"controller.ref_{k}[{j}]" for k in ("offset", "sin", "cos") for j in range(1, n + 1)}
    names.add("controller.ref_omega")
    try:
        names |= {k for k in closed_loop_start_values(scenario) if k.startswith("controller.K[")}
    except Exception:  # the design may be infeasible; K names are then unknown
        pass
    return names - set(scenario.override_names())


def add_run_options(p, *, single: bool):
    """The options of ``simulate`` (``single``) and ``figures``."""
    from ..scenario import PAPER_SCENARIOS, scenario_names
    if single:
        p.add_argument("--scenario", required=True, metavar="NAME",
                       help=f"bundled scenario ({', '.join(scenario_names())}) or a TOML file")
        p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                       help="override a scenario value (repeatable), e.g. --set controller.kbar=2 "
                            "--set plant.x0[3]=-0.2")
    else:
        p.add_argument("--scenarios", nargs="+", metavar="NAME",
                       help=f"scenarios to run (default: the paper's, {', '.join(PAPER_SCENARIOS)}; "
                            f"bundled: {', '.join(scenario_names())}; or TOML files)")
    p.add_argument("--stop-time", type=lambda s: positive_float(s, "--stop-time"), metavar="T",
                   help="horizon in s (default: the scenario's, 10 s for the paper's figures)")
    p.add_argument("--step", type=lambda s: positive_float(s, "--step"), metavar="H",
                   help="communication step in s (default: the scenario's, 1e-3 s)")
    p.add_argument("--out", default="results" if not single else "results", metavar="DIR",
                   help="output folder (default: ./results)")
    p.add_argument("--engine", choices=list(ENGINES), default="master",
                   help="; ".join(f"{e.name}: {e.description}" for e in ENGINES.values()))
    p.add_argument("--fmus", metavar="DIR",
                   help="use the controller and plant FMUs in DIR (from `tpsmc build`) instead of "
                        "building them into <out>/fmus/<scenario> (a scenario with "
                        "[plant_fmu]: the controller FMU in DIR, the plant its own FMU)")
    p.add_argument("--no-plot", action="store_true", help="do not write the PNG figures")
    add_fmu_kind_options(p)
    add_limit_options(p)


def _scenario(name_or_path, overrides, args):
    """The scenario with the command's --stop-time, --step and limits (applied when it is
    loaded, so that the file is judged with them) and the --set overrides; a plant FMU
    (``[plant_fmu]``) checked against the FMU (:func:`tpsmc.cosim.plant_fmu.open_plant_fmu`)."""
    from ..cosim.fmu_design import load_any_scenario
    sc = load_any_scenario(name_or_path, settings=settings_of(args))
    sc = sc.with_overrides(dict(overrides)) if overrides else sc
    return checked_plant_fmu(sc)


def checked_plant_fmu(scenario):
    """``scenario``, its plant FMU (if any) checked against the FMU's model description."""
    if scenario.plant_fmu is not None:
        from ..cosim.plant_fmu import open_plant_fmu
        open_plant_fmu(scenario)
    return scenario


def _fmus_for(scenario, args, out: Path, log):
    from ..export import CONTROLLER_FILE, PLANT_FILE, build_fmus
    fmus_dir = getattr(args, "fmus", None)
    if fmus_dir:
        d = Path(fmus_dir)
        ctrl, plant = d / CONTROLLER_FILE, d / PLANT_FILE
        if scenario.plant_fmu is not None:  # the plant is the scenario's own FMU
            plant = Path(scenario.plant_fmu.path)
        missing = [str(p) for p in (ctrl, plant) if not p.is_file()]
        if missing:
            raise CLIError(f"--fmus {shown(str(d), 120)}: missing {shown(missing, 120)} (build "
                           f"them with `{PROG} build --out DIR`)")
        return ctrl, plant
    t = time.perf_counter()
    with out.folder("fmus") as fmus, fmus.folder(scenario.name) as folder:
        where = folder.path  # the build writes its files by the rules of tpsmc.output
    res = build_fmus(scenario, where, kind=getattr(args, "fmu_kind", "auto"),
                     design=scenario.design())
    kind = "native" if res.kind == "native" else "PythonFMU"
    if scenario.plant_fmu is not None:
        log(f"  built the {kind} controller FMU {res.controller_fmu} for the plant FMU "
            f"{res.plant_fmu} ({time.perf_counter() - t:.1f} s)")
    else:
        log(f"  built {kind} FMUs {res.controller_fmu} and {res.plant_fmu} "
            f"({time.perf_counter() - t:.1f} s)")
    return res.controller_fmu, res.plant_fmu


def run_scenario(scenario, engine_name: str, out: Path, *, fmu_values=None, args=None, log=print):
    """One scenario through the engine ``engine_name``; returns ``(SimulationResult,
    {kind: path})``.

    Raises
    ------
    RunFailed
        The run stopped part-way (``.result`` holds the rows before the failure).
    """
    from ..output import OutputFolder

    from ..cosim.engines import plant_fmu_problem
    eng = engine(engine_name)
    problem = plant_fmu_problem(engine_name, scenario)
    if problem is not None:  # before anything is built
        raise CLIError(problem)
    fmu_values = dict(fmu_values or {})
    if fmu_values and not eng.uses_fmus:
        raise CLIError(f"--set {shown(sorted(fmu_values))}: FMU variables need an FMU engine "
                       f"(--engine {' or '.join(e.name for e in ENGINES.values() if e.uses_fmus)})")
    if not isinstance(out, OutputFolder):
        with OutputFolder(out) as folder:
            return run_scenario(scenario, engine_name, folder, fmu_values=fmu_values,
                                args=args, log=log)
    fmus = _fmus_for(scenario, args, out, log) if eng.uses_fmus else None
    return eng.run(scenario, fmus, out.path, fmu_values, log)


def summary_row(name: str, engine_name: str, res) -> dict:
    """The summary numbers of one run (:func:`tpsmc.runtime.metrics.figure_metrics`; ``nan`` where a
    quantity is not available, e.g. ``sigma(0)`` without a row at t0)."""
    from ..runtime.metrics import figure_metrics
    m = figure_metrics(res.table, t0=res.meta.get("t0", 0.0))
    return {"scenario": name, "engine": engine_name,
            **{k: m[k] for k in ("rows", "t_end", "sigma0", "max_abs_sigma", "u_min", "u_max",
                                 "k_end", "final_abs_x")},
            "final_abs_error": m["final_error"]}


_SUMMARY_HEAD = ("scenario", "engine", "sigma(0)", "max|sigma|", "u min", "u max", "k end",
                 "|x| end", "|x-xd| end")


def _fmt(v) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, float) and math.isnan(v):
        return "n/a"
    return f"{v:.5g}"


def print_summary(rows, file=None) -> None:
    file = sys.stdout if file is None else file
    keys = ("scenario", "engine", "sigma0", "max_abs_sigma", "u_min", "u_max", "k_end",
            "final_abs_x", "final_abs_error")
    table = [list(_SUMMARY_HEAD)] + [[_fmt(r[k]) for k in keys] for r in rows]
    widths = [max(len(row[i]) for row in table) for i in range(len(keys))]
    for j, row in enumerate(table):
        print("  ".join(c.rjust(w) if i > 1 else c.ljust(w) for i, (c, w) in
                        enumerate(zip(row, widths))), file=file)
        if j == 0:
            print("  ".join("-" * w for w in widths), file=file)


def write_summary(rows, path: Path) -> None:
    from ..output import atomic_file
    with atomic_file(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})


def _write_table(out, name: str, res) -> Path:
    """``res``'s table as ``out/name`` (FMI cross-check CSV), written atomically."""
    from ..result import write_csv
    with out.atomic(name, "w", newline="") as f:
        write_csv(f, res.table)
    return out.path / name


def _write_outputs(scenario, res, out, *, plot: bool, log) -> dict:
    paths = {"csv": _write_table(out, f"{scenario.name}.csv", res)}
    if plot:
        from ..plotting import scenario_png
        paths["png"] = out.write_bytes(f"{scenario.name}.png", scenario_png(scenario, res))
    return paths


def _clear_outputs(name: str, out) -> list[Path]:
    """Remove the outputs of an earlier run of ``name``; a link among them is refused."""
    names = [f"{name}{suffix}" for suffix in (".csv", ".png", ".partial.csv")]
    for n in names:
        out.refuse_link(n)
    return [out.path / n for n in names if out.unlink(n)]


def _simulate_one(scenario, engine, out, args, fmu_values, log, err):
    """Run, write the outputs; returns (summary row or None, exit code)."""
    _clear_outputs(scenario.name, out)
    t = time.perf_counter()
    try:
        res, extra = run_scenario(scenario, engine, out, fmu_values=fmu_values, args=args, log=log)
    except RunFailed as exc:
        print(f"{PROG}: error: scenario {scenario.name} ({engine}) failed:\n{exc}", file=err)
        part = exc.result
        if part is not None and len(part.table):
            p = _write_table(out, f"{scenario.name}.partial.csv", part)
            print(f"{PROG}: the run is INCOMPLETE: the {len(part.table)} rows computed before "
                  f"the failure (t = {part.table['time'][0]:g} .. {part.table['time'][-1]:g} s "
                  f"of {scenario.stop_time:g} s) are in {p}; no {scenario.name}.csv or .png "
                  f"was written", file=err)
        else:
            print(f"{PROG}: no result was written for {scenario.name}", file=err)
        return None, 1
    paths = _write_outputs(scenario, res, out, plot=not args.no_plot, log=log)
    log(f"  {scenario.name}: {len(res.table)} rows, t = {res.table['time'][0]:g} .. "
        f"{res.table['time'][-1]:g} s ({time.perf_counter() - t:.1f} s)")
    for kind, p in {**paths, **extra}.items():
        log(f"    {kind:9s} {p}")
    return summary_row(scenario.name, engine, res), 0


def cmd_simulate(args, log=print, err=None) -> int:
    err = sys.stderr if err is None else err
    base = _scenario(args.scenario, {}, args)
    overrides, fmu_values = _split_sets(base, args.set)
    sc = checked_plant_fmu(base.with_overrides(overrides)) if overrides else base
    from ..output import OutputFolder
    with OutputFolder(args.out) as out:
        log(f"scenario {sc.name}: {sc.title}")
        log(f"  engine {args.engine}, h = {sc.step:g} s, stop time {sc.stop_time:g} s"
            + (f", set {dict(**overrides, **fmu_values)}" if overrides or fmu_values else ""))
        row, code = _simulate_one(sc, args.engine, out, args, fmu_values, log, err)
    if row is not None:
        log("")
        print_summary([row])
    return code


def cmd_figures(args, log=print, err=None) -> int:
    err = sys.stderr if err is None else err
    from ..scenario import PAPER_SCENARIOS
    from ..output import OutputFolder
    names = args.scenarios or list(PAPER_SCENARIOS)
    with OutputFolder(args.out) as out:
        return _figures(args, names, out, log, err)


def _figures(args, names, out, log, err) -> int:
    log(f"tpsmc figures: {len(names)} scenarios through engine {args.engine} into "
        f"{out.path.resolve()}")
    rows, failed = [], []
    for name in names:
        sc = _scenario(name, {}, args)
        log(f"scenario {sc.name}: {sc.title}")
        row, code = _simulate_one(sc, args.engine, out, args, {}, log, err)
        if row is None:
            failed.append(name)
        else:
            rows.append(row)
    log("")
    if rows:
        print_summary(rows)
        write_summary(rows, out.path / "summary.csv")
        log("")
        log(f"results in {out.path.resolve()}: " + ", ".join(f"{r['scenario']}.csv" for r in rows)
            + ("" if args.no_plot else ", " + ", ".join(f"{r['scenario']}.png" for r in rows))
            + ", summary.csv")
    if failed:
        print(f"{PROG}: {len(failed)} scenario(s) failed: {', '.join(failed)}", file=err)
        return 1
    return 0
