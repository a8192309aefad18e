"""``tpsmc embed``: the quasi-LPV form of a plant derived from its equations and its
``[region]``, chosen by the design it allows, written as an ordinary plant file."""

from __future__ import annotations

import sys
from pathlib import Path

from .options import CLIError, int_option, positive_float

__all__ = ["add_embed_options", "cmd_embed", "DEFAULT_GRID"]

#: Grid points per scheduling variable the candidates are judged on, unless a scenario
#: or ``--grid`` says otherwise.
DEFAULT_GRID = 21


def add_embed_options(p) -> None:
    """The arguments of ``tpsmc embed``."""
    from ..scenario import TP_HULLS
    p.add_argument("plant", metavar="PLANT.toml", nargs="?",
                   help="a plant file with [region] (and no [lpv], or one to compare with)")
    p.add_argument("--scenario", metavar="FILE.toml",
                   help="judge with this scenario's [tp], [pdc] and C instead (its plant_model "
                        "is the plant derived; no PLANT.toml then)")
    p.add_argument("--out", metavar="FILE.toml",
                   help="write the derived plant file here (default: print it)")
    p.add_argument("--grid", type=int_option("--grid", 2, 10_000), default=None, metavar="N",
                   help=f"grid points per scheduling variable (default {DEFAULT_GRID})")
    p.add_argument("--hull", choices=TP_HULLS, default="cno",
                   help="hull of the TP models judged (default cno)")
    p.add_argument("--gamma", type=lambda s: positive_float(s, "--gamma"), metavar="G",
                   help="input bound ||u|| <= gamma of Theorem 3 (with --phi)")
    p.add_argument("--phi", type=lambda s: positive_float(s, "--phi"), metavar="P",
                   help="for ||x(0)|| <= phi (with --gamma)")
    p.add_argument("--damping", type=lambda s: positive_float(s, "--damping"), metavar="Z",
                   help="damping-ratio floor in (0, 1) of the pole region")
    p.add_argument("--solver", metavar="NAME", help="cvxpy solver of the LMIs")
    p.add_argument("--max-grid-points", type=int_option("--max-grid-points", 1, 10 ** 9),
                   metavar="N", help="most grid points of a candidate (default "
                                     "tpsmc.design.tp.MAX_GRID_POINTS); larger ones are skipped")


def _settings(args) -> dict:
    if (args.gamma is None) != (args.phi is None):
        raise CLIError("--gamma and --phi go together (the input constraint of Theorem 3)")
    if args.damping is not None and not args.damping < 1.0:
        raise CLIError(f"--damping must be in the open interval (0, 1), got {args.damping!r}")
    return {"hull": args.hull, "gamma": args.gamma, "phi": args.phi, "damping": args.damping,
            "solver": args.solver, "max_grid_points": args.max_grid_points}


def _rate(r) -> str:
    return "infeasible at alpha = 0" if r is None else f"{r:.4g}"


def _report(origin: str, selection: dict, settings: dict, grid: int, hand=None) -> list:
    """The lines that describe the choice (the derived file's header, the summary)."""
    constraints = ", ".join(f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}"
                            for k, v in settings.items()
                            if v is not None and k not in ("hull", "max_grid_points"))
    lines = [f"Derived by tpsmc embed from {origin}: the quasi-LPV form of [equations] on "
             f"[region] (plant_models.embedding).",
             f"Candidates judged by the largest feasible decay rate of their PDC design "
             f"(tpsmc.design.embedding.best_embedding): grid {grid} per scheduling variable, "
             f"hull {settings['hull']}" + (f", {constraints}" if constraints else "") + ":"]
    for k, rec in enumerate(selection["candidates"]):
        mark = "  <- chosen" if k == selection["index"] else ""
        nv = rec["n_vertices"]
        head = f"  {rec['label']}: {len(rec['scheduling'])} scheduling variable(s) " + \
            ", ".join(s["expr"] for s in rec["scheduling"])
        if rec["skipped"]:
            lines.append(f"{head}; skipped: {rec['skipped']}")
        else:
            lines.append(f"{head}; {nv} vertices, decay rate {_rate(rec['rate'])}{mark}")
    if hand is not None:
        lines.append(f"  the hand-written [lpv] of the file: {hand[1]} vertices, decay rate "
                     f"{_rate(hand[0])}")
    lines += [f"  note: {n}" for n in selection.get("notes", ())]
    return lines


def _hand_figure(pf, grid, settings):
    """The decay rate and vertex count of the hand-written form of ``pf`` under the same
    settings."""
    from ..design.decay import max_decay_rate
    from ..design.hull_choice import best_hull
    from ..design.tp import MAX_GRID_POINTS, tp_transform
    g = [grid] * len(pf.scheduling)
    limit = settings["max_grid_points"] or MAX_GRID_POINTS
    kw = {k: settings[k] for k in ("gamma", "phi", "damping", "solver")}
    domain = [s.domain for s in pf.scheduling]
    if settings["hull"] == "best":
        chosen = best_hull(pf.lpv, domain, g, dep=pf.lpv_dep(), max_grid_points=limit, **kw)
        return chosen.figure.rate, chosen.model.n_vertices
    model = tp_transform(pf.lpv, domain, g, hull=settings["hull"], dep=pf.lpv_dep(),
                         max_grid_points=limit)
    return max_decay_rate(model, **kw).rate, model.n_vertices


def cmd_embed(args, log=print) -> int:
    from plant_models.embedding import plant_file_text, region_only
    from plant_models.plant_file import load_plant_file

    from ..design.embedding import derived_plant

    if (args.plant is None) == (args.scenario is None):
        raise CLIError("give a plant file (tpsmc embed PLANT.toml) or --scenario FILE.toml, "
                       "one of them")

    def progress(msg):
        print(f"tpsmc embed: {msg}", file=sys.stderr)

    if args.out is not None:  # before the work: a folder or a missing folder is refused now
        from ..runtime.errors import shown
        out = Path(args.out)
        if out.is_dir():
            raise CLIError(f"--out {shown(args.out, 120)} is a folder: give the path of the "
                           f"plant file to write")
        if not out.parent.is_dir():
            raise CLIError(f"--out {shown(args.out, 120)}: the folder "
                           f"{shown(str(out.parent), 120)} does not exist")

    hand = None
    if args.scenario is not None:
        from ..scenario import load_scenario
        if any(getattr(args, k) is not None for k in ("grid", "gamma", "phi", "damping",
                                                       "solver", "max_grid_points")) \
                or args.hull != "cno":
            raise CLIError("--scenario judges with the scenario's [tp] and [pdc]: give no "
                           "--grid, --hull, --gamma, --phi, --damping, --solver or "
                           "--max-grid-points with it")
        sc = load_scenario(args.scenario)
        if sc.embedding is None:
            raise CLIError(f"scenario {sc.name}: its plant {sc.plant.name} has a hand-written "
                           f"[lpv] (or is no plant file with [region]): nothing is derived")
        selection, derived = sc.embedding, sc.plant.source
        grid = sc.tp["grid"][0]
        settings = {"hull": sc.tp.get("hull", "cno"), "gamma": sc.pdc.get("gamma"),
                    "phi": sc.pdc.get("phi"), "damping": sc.pdc.get("damping"),
                    "solver": sc.pdc.get("solver"),
                    "max_grid_points": sc.tp.get("max_grid_points")}
        origin = sc.region_plant.source.origin
    else:
        settings = _settings(args)
        grid = args.grid or DEFAULT_GRID
        pf = load_plant_file(args.plant)
        origin = pf.origin
        base = region_only(pf)
        plant = base.plant_model(reference=args.plant)
        chosen, selection = derived_plant(plant, grid, log=progress, **settings)
        derived = chosen.source
        if not pf.derived:
            hand = _hand_figure(pf, grid, settings)
    lines = _report(origin, selection, settings, grid, hand)
    text = plant_file_text(derived.definition, lines)
    if args.out is None:
        log(text.rstrip("\n"))
        for line in lines:
            progress(line.strip())
        return 0
    from ..output import write_file
    path = write_file(Path(args.out), text.encode("utf-8"))
    log(f"wrote {path}: plant {derived.name}, form {selection['label']} "
        f"({len(derived.scheduling)} scheduling variable(s): "
        f"{', '.join(f'{s.name} = {_scheduling_text(s)}' for s in derived.scheduling)})")
    for line in lines[2:]:
        log(line)
    return 0


def _scheduling_text(sched) -> str:
    from plant_models.expressions import to_text
    return f"{to_text(sched.expr)} on {list(sched.domain)}"
