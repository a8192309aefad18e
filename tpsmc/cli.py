"""The ``tpsmc`` command line (also ``python -m tpsmc``).

Commands (``tpsmc COMMAND --help`` for each)::

    tpsmc build     [--scenario NAME | --config FILE.toml] [--out DIR]
                    [--native | --pythonfmu] [--fmi-version {2,3}] [--platforms LIST]
    tpsmc simulate  --scenario NAME [--set name=value ...] [--stop-time T] [--step H]
                    [--out DIR] [--engine {master,ssp,container,library}] [--fmus DIR]
                    [--native | --pythonfmu]
    tpsmc figures   [--out DIR] [--scenarios NAME ...] [--stop-time T] [--engine ...]
    tpsmc sweep     STUDY.toml [--workers N | --scheduler ADDRESS] [--out DIR]
                    [--resume | --overwrite]
    tpsmc info      [--plant] NAME | FILE.toml | FILE.fmu | FILE.ssp

``build``, ``simulate`` and ``figures`` also take ``--max-steps N`` and
``--max-grid-points N`` (bounds on the work, checked before anything is
allocated).  ``figures`` runs the paper's scenarios (fig12, fig34, fig56) unless
``--scenarios`` names others (bundled ``duffing``, ``tora``, or TOML files).

``simulate`` and ``figures`` build the controller and plant FMUs of each
scenario (``<out>/fmus/<scenario>/``, or use ``--fmus DIR``), co-simulate them
(default engine ``master``: :func:`tpsmc.closed_loop.closed_loop`, Gauss-Seidel)
and write, per scenario, ``<out>/<scenario>.csv`` (FMI cross-check format:
quoted header, one row per communication point, the columns of
:func:`tpsmc.simulate.simulate`) and ``<out>/<scenario>.png`` (the paper's
figure layout), then print a summary table (``<out>/summary.csv``).

Engines: ``master`` (tpsmc.cosim, Gauss-Seidel), ``ssp`` (the SSP archive
``<out>/<scenario>.ssp`` run by FMPy's SSP simulator: Jacobi, every connector
starting at 0, no row at t = 0), ``container`` (``<out>/<scenario>_closed_loop.fmu``
run by ``fmpy.simulate_fmu``), ``library`` (:func:`tpsmc.simulate.simulate`,
no FMU).

``--set name=value`` takes the scenario's override names
(``controller.kbar``, ``plant.d1``, ``plant.x0[3]``, ``pdc.alpha``, ...; see
``tpsmc info NAME``); values are JSON literals (``2``, ``0.1``, ``[1, 2, 3]``,
``true``) or plain strings (``controller.surface=integral``).  FMU variables
that are no scenario field (``controller.K[1,2]``, ``controller.ref_sin[1]``)
are passed to the FMUs as start values (FMU engines only).

Failures.  Bad input: a message on stderr and exit status 2, nothing
written.  A run that fails part-way (an FMU error, a diverging plant): the
message (FMU instance, time, FMI call, status, the FMU's log) on stderr,
exit status 1, no ``<scenario>.csv`` or ``.png``; the rows computed before
the failure go to ``<scenario>.partial.csv`` and the message says so.
"""

from __future__ import annotations

import argparse
import csv
import difflib
import json
import math
import re
import sys
import time
from pathlib import Path

from .engines import ENGINES, RunFailed, engine
from .errors import clipped, shown

__all__ = ["main", "build_parser", "parse_assignment", "summary_row", "Parser",
           "error_message", "int_option"]

_PROG = "tpsmc"


class CLIError(Exception):
    """Bad command-line input (exit status 2)."""


#: A quoted echo (``repr`` of a string) of more than 200 characters in a message: a
#: message that echoes an input whole (tpsmc's own messages cut theirs to 60, paths to 120).
_LONG_QUOTED = re.compile(r"(?<![\w'])'(?:[^'\\\n]|\\.){201,}'(?!\w)")


def _cut_echoes(line: str) -> str:
    return _LONG_QUOTED.sub(lambda m: clipped(m.group(0), 120), line)


def error_message(prefix: str, exc: BaseException) -> str:
    """``prefix`` and the message of ``exc`` as the command lines print it: an OSError's
    file names cut (:func:`tpsmc.errors.shown`: the system's messages echo them whole),
    and, as a last bound where a message echoes an input whole, every quoted echo longer
    than 200 characters cut and every line cut beyond 1000 characters."""
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror and \
            type(exc).__str__ is OSError.__str__:
        text = f"{exc.strerror}: {shown(exc.filename, 120)}"
    else:
        text = str(exc)
    lines = f"{prefix}{text}".splitlines() or [""]
    return "\n".join(clipped(_cut_echoes(line), 1000) for line in lines)


class Parser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose messages cut the inputs they echo (argparse
    quotes the value it refuses whole)."""

    def error(self, message):
        super().error(clipped(_cut_echoes(message), 300))


def int_option(name: str, lo: int, hi: int):
    """An argparse ``type``: an integer ``lo <= v <= hi`` (the message names ``name``)."""
    def parse(text: str) -> int:
        try:
            v = int(text.strip()) if len(text) <= 30 else None
        except ValueError:
            v = None
        if v is None or not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{name} must be an integer >= {lo} and <= {hi}, "
                                             f"got {shown(text)}")
        return v
    return parse


# ---------------------------------------------------------------------------
# parsing


def parse_assignment(text: str) -> tuple[str, object]:
    """``"name=value"`` -> ``(name, value)``; the value is a JSON literal or a plain string
    (a JSON value nested more than :data:`MAX_SET_DEPTH` deep is refused)."""
    if "=" not in text:
        raise CLIError(f"--set expects name=value, got {shown(text)}")
    name, raw = text.split("=", 1)
    name, raw = name.strip(), raw.strip()
    if not name:
        raise CLIError(f"--set expects name=value, got {shown(text)}")
    depth = _nesting(raw)
    if depth > MAX_SET_DEPTH:
        raise CLIError(f"--set {clipped(name)}: the value nests arrays or objects {depth} deep, "
                       f"more than the {MAX_SET_DEPTH} levels a value may have")
    try:
        value = json.loads(raw)
    except (ValueError, RecursionError):
        value = raw
    return name, value


#: Deepest nesting of a ``--set`` JSON value (a vector or matrix needs 2).
MAX_SET_DEPTH = 8


def _nesting(raw: str) -> int:
    """How deep the brackets of ``raw`` nest (outside strings; an upper bound of the
    JSON value's depth), counted without parsing."""
    depth = deepest = 0
    in_string = escaped = False
    for ch in raw:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


def _split_sets(scenario, assignments):
    """``(scenario overrides, FMU-only start values)``; unknown names are a CLIError."""
    allowed = set(scenario.override_names())
    overrides, fmu_values = {}, {}
    fmu_names = _fmu_only_names(scenario)
    for text in assignments or ():
        name, value = parse_assignment(text)
        if name in allowed:
            overrides[name] = value
        elif name in fmu_names:
            fmu_values[name] = value
        else:
            close = difflib.get_close_matches(name, sorted(allowed | fmu_names), n=5,
                                              cutoff=0.5) if len(name) <= 200 else []
            raise CLIError(
                f"--set {shown(name)}: unknown name for scenario {scenario.name!r}"
                + (f"; close matches: {close}" if close else "")
                + f" (see `{_PROG} info {scenario.name}` for every name)")
    return overrides, fmu_values


def _fmu_only_names(scenario) -> set[str]:
    """FMU start-value names of the closed loop that are no scenario override name."""
    from .closed_loop import closed_loop_start_values
    n = scenario.plant.n_states
    names = {f"controller.ref_{k}[{j}]" for k in ("offset", "sin", "cos") for j in range(1, n + 1)}
    names.add("controller.ref_omega")
    try:
        names |= {k for k in closed_loop_start_values(scenario) if k.startswith("controller.K[")}
    except Exception:  # the design may be infeasible; K names are then unknown
        pass
    return names - set(scenario.override_names())


def _float(text: str, name: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
    if not math.isfinite(v) or v <= 0.0:
        raise argparse.ArgumentTypeError(f"{name} must be a finite number > 0, got {text!r}")
    return v


def _add_run_options(p, *, single: bool):
    from .scenario import PAPER_SCENARIOS, scenario_names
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
    p.add_argument("--stop-time", type=lambda s: _float(s, "--stop-time"), metavar="T",
                   help="horizon in s (default: the scenario's, 10 s for the paper's figures)")
    p.add_argument("--step", type=lambda s: _float(s, "--step"), metavar="H",
                   help="communication step in s (default: the scenario's, 1e-3 s)")
    p.add_argument("--out", default="results" if not single else "results", metavar="DIR",
                   help="output folder (default: ./results)")
    p.add_argument("--engine", choices=list(ENGINES), default="master",
                   help="; ".join(f"{e.name}: {e.description}" for e in ENGINES.values()))
    p.add_argument("--fmus", metavar="DIR",
                   help="use the controller and plant FMUs in DIR (from `tpsmc build`) instead of "
                        "building them into <out>/fmus/<scenario>")
    p.add_argument("--no-plot", action="store_true", help="do not write the PNG figures")
    from .build import add_fmu_kind_options
    from .scenario import add_limit_options
    add_fmu_kind_options(p)
    add_limit_options(p)


def build_parser() -> argparse.ArgumentParser:
    ap = Parser(
        prog=_PROG,
        description="TP-model-based adaptive (integral) sliding-mode control (Zhao, Sun, Li 2013) "
                    "as FMI co-simulation units (FMI 2.0; native also FMI 3.0), for the paper's plant "
                    "or a plant file: build the FMUs, co-simulate the scenarios, reproduce the "
                    "figures, run parameter-variation studies.",
        epilog=f"Run `{_PROG} COMMAND --help` for the options of a command.")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    sub.add_parser("build", help="design step + controller and plant FMUs (tpsmc.build)",
                   add_help=False,
                   description="Delegates to tpsmc.build; see `tpsmc build --help`.")
    p = sub.add_parser("simulate", help="co-simulate one scenario, write CSV + PNG",
                       description="Co-simulate one scenario through the FMUs (or another engine) "
                                   "and write <out>/<scenario>.csv and .png.")
    _add_run_options(p, single=True)
    p = sub.add_parser("figures", help="all paper figures: build, co-simulate, CSV + PNG + summary",
                       description="Build the FMUs of every paper scenario, co-simulate each "
                                   "through them, and write <out>/<scenario>.csv, .png and "
                                   "<out>/summary.csv.")
    _add_run_options(p, single=False)
    sub.add_parser("sweep", help="parameter-variation study on all cores or a Dask cluster "
                                 "(tpsmc.sweep)", add_help=False,
                   description="Delegates to tpsmc.sweep; see `tpsmc sweep --help`.")
    p = sub.add_parser("info", help="what a scenario, plant, FMU or SSP contains",
                       description="Print what a scenario (name or TOML file), a plant (bundled "
                                   "name or plant file), an FMU or an SSP archive contains: "
                                   "variables, parameters, equations, design summary.")
    p.add_argument("target", metavar="NAME|FILE",
                   help="bundled scenario or plant name, scenario or plant .toml, .fmu or .ssp "
                        "file")
    p.add_argument("--no-design", action="store_true",
                   help="scenarios: skip the design step (TP model, PDC gains)")
    p.add_argument("--plant", action="store_true",
                   help="NAME|FILE names a plant (needed where a plant and a scenario share a "
                        "name, e.g. tora)")
    return ap


# ---------------------------------------------------------------------------
# running


def _scenario(name_or_path, overrides, args):
    """The scenario with the command's --stop-time, --step and limits (applied when it is
    loaded, so that the file is judged with them) and the --set overrides."""
    from .scenario import load_scenario, settings_of
    sc = load_scenario(name_or_path, settings=settings_of(args))
    return sc.with_overrides(dict(overrides)) if overrides else sc


def _fmus_for(scenario, args, out: Path, log):
    from .build import CONTROLLER_FILE, PLANT_FILE, build_fmus
    fmus_dir = getattr(args, "fmus", None)
    if fmus_dir:
        d = Path(fmus_dir)
        ctrl, plant = d / CONTROLLER_FILE, d / PLANT_FILE
        missing = [str(p) for p in (ctrl, plant) if not p.is_file()]
        if missing:
            raise CLIError(f"--fmus {shown(str(d), 120)}: missing {shown(missing, 120)} (build "
                           f"them with `{_PROG} build --out DIR`)")
        return ctrl, plant
    t = time.perf_counter()
    with out.folder("fmus") as fmus, fmus.folder(scenario.name) as folder:
        where = folder.path  # the build writes its files by the rules of tpsmc.output
    res = build_fmus(scenario, where, kind=getattr(args, "fmu_kind", "auto"),
                     design=scenario.design())
    kind = "native" if res.kind == "native" else "PythonFMU"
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
    from .output import OutputFolder

    eng = engine(engine_name)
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
    """The summary numbers of one run (:func:`tpsmc.metrics.figure_metrics`; ``nan`` where a
    quantity is not available, e.g. ``sigma(0)`` without a row at t0)."""
    from .metrics import figure_metrics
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
    from .output import atomic_file
    with atomic_file(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})


def _write_table(out, name: str, res) -> Path:
    """``res``'s table as ``out/name`` (FMI cross-check CSV), written atomically."""
    from .simulate import write_csv
    with out.atomic(name, "w", newline="") as f:
        write_csv(f, res.table)
    return out.path / name


def _write_outputs(scenario, res, out, *, plot: bool, log) -> dict:
    paths = {"csv": _write_table(out, f"{scenario.name}.csv", res)}
    if plot:
        from .plotting import scenario_png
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
        print(f"{_PROG}: error: scenario {scenario.name} ({engine}) failed:\n{exc}", file=err)
        part = exc.result
        if part is not None and len(part.table):
            p = _write_table(out, f"{scenario.name}.partial.csv", part)
            print(f"{_PROG}: the run is INCOMPLETE: the {len(part.table)} rows computed before "
                  f"the failure (t = {part.table['time'][0]:g} .. {part.table['time'][-1]:g} s "
                  f"of {scenario.stop_time:g} s) are in {p}; no {scenario.name}.csv or .png "
                  f"was written", file=err)
        else:
            print(f"{_PROG}: no result was written for {scenario.name}", file=err)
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
    sc = base.with_overrides(overrides) if overrides else base
    from .output import OutputFolder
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
    from .scenario import PAPER_SCENARIOS
    from .output import OutputFolder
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
        print(f"{_PROG}: {len(failed)} scenario(s) failed: {', '.join(failed)}", file=err)
        return 1
    return 0


# ---------------------------------------------------------------------------
# info


def _info_scenario(target, *, design: bool, log=print) -> int:
    import numpy as np
    from .closed_loop import closed_loop_start_values
    from .scenario import load_scenario
    sc = load_scenario(target)
    log(f"scenario {sc.name}: {sc.title}")
    if sc.description:
        log(f"  {sc.description}")
    log(f"  plant {sc.plant.name} ({sc.plant.n_states} states, {sc.plant.n_inputs} input): "
        f"{sc.plant.description}")
    log(f"  horizon {sc.stop_time:g} s, communication step {sc.step:g} s")
    log("  plant parameters:")
    for f, v in sc.plant_params.__dict__.items():
        log(f"    {f} = {v!r}")
    log("  controller: " + ", ".join(f"{k} = {v!r}" for k, v in sc.smc.to_dict().items()))
    log(f"  reference: {'none (regulation to 0)' if sc.reference is None else sc.reference.to_dict()}")
    log(f"  TP transformation: {sc.tp}; PDC design: {sc.pdc}")
    if design:
        d = sc.design()
        A, B = d.model.vertex_matrices()
        log(f"  design: {d.model.n_vertices} vertex systems; PDC solver {d.pdc.solver} "
            f"({d.pdc.status}), margins {d.pdc.margins}")
        log(f"  design figure ({d.model.hull} hull): {sc.design_figure(d).describe()}")
        for i in range(A.shape[0]):
            log(f"    vertex {i + 1}: A = {np.round(A[i], 6).tolist()}, B = "
                f"{np.round(B[i].ravel(), 6).tolist()}, K = {np.round(d.pdc.K[i].ravel(), 6).tolist()}")
        vals = closed_loop_start_values(sc, d)
        log(f"  FMU start values ({len(vals)}): "
            + ", ".join(f"{k}={v!r}" for k, v in vals.items()))
    log("  --set names: " + ", ".join(sc.override_names()))
    return 0


def _info_fmu(path: Path, log=print) -> int:
    from .archive import read_model_description
    md = read_model_description(path)
    log(f"FMU {path}: {md.modelName} (FMI {md.fmiVersion}"
        + (", co-simulation" if md.coSimulation else "")
        + (", model exchange" if md.modelExchange else "") + ")")
    for key in ("description", "generationTool", "guid"):
        v = getattr(md, key, None)
        if v:
            label = "instantiationToken" if key == "guid" and md.fmiVersion.startswith("3.") \
                else key
            log(f"  {label}: {v}")
    if md.defaultExperiment is not None:
        de = md.defaultExperiment
        log(f"  default experiment: start {de.startTime}, stop {de.stopTime}, step {de.stepSize}")
    order = ("input", "output", "parameter", "calculatedParameter", "local", "independent")
    groups = {}
    for v in md.modelVariables:
        groups.setdefault(v.causality, []).append(v)
    for causality in sorted(groups, key=lambda c: order.index(c) if c in order else 99):
        vs = groups[causality]
        log(f"  {causality} ({len(vs)}):")
        for v in vs:
            start = "" if v.start is None else f" = {v.start}"
            unit = f" [{v.unit}]" if v.unit else ""
            dims = getattr(v, "dimensions", None) or []
            shape = ("[" + "x".join(str(d.start) for d in dims) + "]") if dims else ""
            log(f"    {v.name}{shape}{start}{unit}  {v.type}, {v.variability}"
                + (f"  {v.description}" if v.description else ""))
    return 0


def _info_ssp(path: Path, log=print) -> int:
    from fmpy.ssp.ssd import find_components, get_connections

    from .archive import read_ssd
    from .ssp import read_parameters
    ssd = read_ssd(path)
    log(f"SSP {path}: system {ssd.system.name!r} (SSD {ssd.version})")
    for c in find_components(ssd.system):
        log(f"  component {c.name}: {c.source} ({len(c.connectors)} connectors)")
    log("  connections:")
    for a, b in get_connections(ssd.system):
        log(f"    {a.parent.name}.{a.name} -> {b.parent.name}.{b.name}")
    params = read_parameters(path)
    log(f"  parameters ({len(params)}): " + ", ".join(f"{k}={v!r}" for k, v in params.items()))
    return 0


def cmd_info(args, log=print) -> int:
    target = args.target
    p = Path(target)
    if p.suffix.lower() == ".fmu":
        return _info_fmu(p, log)
    if p.suffix.lower() == ".ssp":
        return _info_ssp(p, log)
    if getattr(args, "plant", False) or _is_plant(target):
        return _info_plant(target, log)
    return _info_scenario(target, design=not args.no_design, log=log)


def _is_plant(target: str) -> bool:
    """A bundled plant name (that is no scenario name) or a TOML file with [equations]."""
    from plant_models import bundled_plants
    from plant_models.plant_file import parse_toml, read_text_file
    from .scenario import scenario_names
    if target in bundled_plants() and target not in scenario_names():
        return True
    p = Path(target)
    if p.suffix.lower() != ".toml" or not p.is_file():
        return False
    try:  # a file that cannot be read or parsed is reported by the scenario loader
        return "equations" in parse_toml(read_text_file(p))
    except ValueError:
        return False


def _info_plant(target: str, log=print) -> int:
    from plant_models import get_plant
    plant = get_plant(target)
    pf = plant.source
    d = pf.definition
    log(f"plant {plant.name}: {plant.description}")
    log(f"  from {pf.origin}; digest {plant.digest[:16]}; [lpv] = [equations]: {pf.symbolic}")
    log(f"  states ({plant.n_states}, FMU x[1]..x[{plant.n_states}]): {', '.join(pf.states)}; "
        f"input {pf.input}, disturbance {pf.disturbance}, time {pf.time}")
    log("  parameters:")
    for prm in pf.parameters:
        rng = "" if prm["min"] is None and prm["max"] is None else \
            f", range [{prm['min']}, {prm['max']}]"
        log(f"    {prm['name']} = {prm['value']!r} (nominal {prm['nominal']!r}, unit {prm['unit']}"
            f"{rng}, {'tunable' if prm['tunable'] else 'fixed'}): {prm['description']}")
    defaults = plant.default_params()
    log("  every plant's parameters: " + ", ".join(
        f"{k} = {getattr(defaults, k)!r}" for k in ("x0", "w_offset", "w_amplitude", "w_hold",
                                                   "w_seed", "internal_step")))
    log("  equations:")
    for s_, text in d["equations"].items():
        log(f"    d{s_}/dt = {text}")
    log("  scheduling:")
    for sch in d["scheduling"]:
        log(f"    {sch['name']} = {sch['expr']} on {sch['domain']}")
    log("  LPV form (nominal parameters): A = " + str(d["lpv"]["A"]) + ", B = " + str(d["lpv"]["B"]))
    return 0


# ---------------------------------------------------------------------------


class _QuietStdout:
    """``sys.stdout`` that goes quiet when its reader goes away (``tpsmc ... | head``).

    A closed pipe is no error of the command: the first ``BrokenPipeError``
    points the stream's file descriptor at ``os.devnull`` (so that nothing fails
    when Python flushes it at exit) and every later write is dropped; the command
    runs to its end and writes its files as usual.
    """

    def __init__(self, stream):
        self._stream = stream
        self.broken = False

    def _silence(self):
        self.broken = True
        try:
            import os
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, self._stream.fileno())
            os.close(null)
        except (OSError, ValueError, AttributeError):  # no real file descriptor
            pass

    def write(self, text):
        if not self.broken:
            try:
                return self._stream.write(text)
            except BrokenPipeError:
                self._silence()
        return len(text)

    def flush(self):
        if not self.broken:
            try:
                self._stream.flush()
            except BrokenPipeError:
                self._silence()

    def __getattr__(self, name):
        return getattr(self._stream, name)


def main(argv=None) -> int:
    """Entry point of the ``tpsmc`` console script; returns the exit status.

    No traceback reaches the user: bad input exits 2 with a message, a run that
    failed part-way 1; an unexpected exception is reported in one line (exit 1;
    ``TPSMC_TRACEBACK=1`` prints the traceback).  Output into a closed pipe is
    dropped quietly (:class:`_QuietStdout`).
    """
    stdout = sys.stdout
    if not isinstance(stdout, _QuietStdout):
        sys.stdout = _QuietStdout(stdout)
    try:
        return _main(argv)
    except KeyboardInterrupt:
        print(f"{_PROG}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - the last line of defence, see the docstring
        import os
        if os.environ.get("TPSMC_TRACEBACK"):
            raise
        print(clipped(f"{_PROG}: internal error: {type(exc).__name__}: {exc} (this is a bug "
                      f"in tpsmc; TPSMC_TRACEBACK=1 shows the traceback)", 1000),
              file=sys.stderr)
        return 1
    finally:
        try:
            sys.stdout.flush()
        except Exception:  # noqa: BLE001
            pass
        sys.stdout = stdout


def _main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "build":
        from .build import main as build_main
        return build_main(argv[1:], prog=f"{_PROG} build")
    if argv and argv[0] == "sweep":
        from .sweep import main as sweep_main
        return sweep_main(argv[1:], prog=f"{_PROG} sweep")
    ap = build_parser()
    args = ap.parse_args(argv)
    from .errors import TPSMCError
    try:
        if args.command == "simulate":
            return cmd_simulate(args)
        if args.command == "figures":
            return cmd_figures(args)
        if args.command == "info":
            return cmd_info(args)
    except (CLIError, TPSMCError, ValueError, OSError) as exc:
        print(error_message(f"{_PROG} {args.command}: error: ", exc), file=sys.stderr)
        return 2
    ap.error(f"unknown command {args.command!r}")  # pragma: no cover
    return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
