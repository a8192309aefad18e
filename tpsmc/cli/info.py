"""``tpsmc info``: what a scenario, a plant, an FMU or an SSP archive contains."""

from __future__ import annotations

from pathlib import Path

__all__ = ["cmd_info", "add_info_options"]


def add_info_options(p) -> None:
    """The arguments of ``tpsmc info``."""
    p.add_argument("target", metavar="NAME|FILE", nargs="?",
                   help="bundled scenario or plant name, scenario or plant .toml, .fmu or .ssp "
                        "file (none: list the bundled scenarios and plants)")
    p.add_argument("--no-design", action="store_true",
                   help="scenarios: skip the design step (TP model, PDC gains)")
    p.add_argument("--toml", action="store_true",
                   help="scenarios: print the scenario as a TOML file (every value explicit)")
    p.add_argument("--plant", action="store_true",
                   help="NAME|FILE names a plant (needed where a plant and a scenario share a "
                        "name, e.g. tora)")


def _info_bundled(log=print) -> int:
    from plant_models import bundled_plants, get_plant

    from plant_models.plant_file import parse_toml

    from ..scenario import scenario_names, scenario_path
    log("bundled scenarios:")
    for name in scenario_names():  # the titles only: a derived plant is not derived here
        log(f"  {name}: {parse_toml(scenario_path(name).read_text(encoding='utf-8')).get('title', '')}")
    log("bundled plants:")
    for name in bundled_plants():
        log(f"  {name}: {get_plant(name).description}")
    return 0


def _info_scenario(target, *, design: bool, log=print) -> int:
    import numpy as np
    from plant_models.expressions import to_text

    from ..cosim.closed_loop import closed_loop_start_values
    from ..cosim.fmu_design import load_any_scenario
    from .run import checked_plant_fmu
    sc = checked_plant_fmu(load_any_scenario(target))
    log(f"scenario {sc.name}: {sc.title}")
    if sc.description:
        log(f"  {sc.description}")
    m = sc.plant.n_inputs
    log(f"  plant {sc.plant.name} ({sc.plant.n_states} states, {m} input{'s' if m > 1 else ''}"
        + ("" if m == 1 else f" {', '.join(sc.plant.input_names)}") + f"): "
        f"{sc.plant.description}")
    if sc.embedding is not None:
        log("  scheduling (derived): " + ", ".join(
            f"{s.name} = {to_text(s.expr)} on {list(s.domain)}" for s in sc.plant.source.scheduling))
    log(f"  horizon {sc.stop_time:g} s, communication step {sc.step:g} s")
    log("  plant parameters:")
    for f, v in sc.plant_params.__dict__.items():
        log(f"    {f} = {v!r}")
    log("  controller: " + ", ".join(f"{k} = {v!r}" for k, v in sc.smc.to_dict().items()))
    log(f"  reference: {'none (regulation to 0)' if sc.reference is None else sc.reference.to_dict()}")
    log(f"  TP transformation: {sc.tp}; PDC design: {sc.pdc}")
    if sc.plant_fmu is not None:
        _info_plant_fmu(sc, log)
    if design:
        d = sc.design()
        A, B = d.model.vertex_matrices()
        log(f"  design: {d.model.n_vertices} vertex systems; PDC solver {d.pdc.solver} "
            f"({d.pdc.status}), margins {d.pdc.margins}")
        log(f"  design figure ({d.model.hull} hull): {sc.design_figure(d).describe()}")
        if d.embedding is not None:
            _log_embedding(d.embedding, log)
        if m > 1 or sc.smc.n_inputs > 1:
            from ..design.surface import surface_report
            rep = surface_report(d.model, sc.plant, sc.smc.C, sc.tp["grid"])
            log(f"  sliding surface C = {np.round(np.asarray(sc.smc.C), 6).tolist()}: "
                + rep.text(sc.plant.scheduling_names))
        shape = (lambda a: a.ravel()) if m == 1 else (lambda a: a)
        for i in range(A.shape[0]):
            log(f"    vertex {i + 1}: A = {np.round(A[i], 6).tolist()}, B = "
                f"{np.round(shape(B[i]), 6).tolist()}, K = "
                f"{np.round(shape(d.pdc.K[i]), 6).tolist()}")
        vals = closed_loop_start_values(sc, d)
        log(f"  FMU start values ({len(vals)}): "
            + ", ".join(f"{k}={v!r}" for k, v in vals.items()))
    log("  --set names: " + ", ".join(sc.override_names()))
    return 0


def _log_embedding(sel: dict, log) -> None:
    """The choice of a derived LPV form: every candidate and its figure."""
    log(f"  LPV form derived from [equations] on [region]: {sel['label']} chosen among "
        f"{len(sel['candidates'])} candidates ({sel['rule']}):")
    for k, rec in enumerate(sel["candidates"]):
        sched = ", ".join(f"{s['name']} = {s['expr']}" for s in rec["scheduling"])
        if rec["skipped"]:
            what = f"skipped: {rec['skipped']}"
        else:
            rate = "infeasible at alpha = 0" if rec["rate"] is None else f"{rec['rate']:.6g}"
            what = f"{rec['n_vertices']} vertices, largest feasible decay rate {rate}"
        log(f"    {'*' if k == sel['index'] else ' '} {rec['label']} ({sched}): {what}")
    for note in sel.get("notes", ()):
        log(f"      note: {note}")


def _info_plant_fmu(sc, log) -> None:
    """The plant FMU of a scenario: the mapping, and the form derived from the FMU (the
    affinity in u, f0 and g at x(0), the Jacobians), its agreement with the plant file, or
    the FTC form the design takes from the FMU (without plant file)."""
    import numpy as np
    from ..cosim.plant_fmu import affine_form, check_agreement, open_plant_fmu, open_probe, \
        region_points
    fmu = open_plant_fmu(sc)
    for line in fmu.describe():
        log(f"  {line}")
    if sc.designed_from_fmu:
        from ..cosim.fmu_design import fmu_form_of
        for line in fmu_form_of(sc.plant_fmu, f"scenario {sc.name!r} [plant_fmu]",
                                sc.plant.name).describe():
            log(f"  {line}")
    else:
        log(f"  {check_agreement(sc, fmu).describe()}")
    x0 = np.asarray(sc.plant_params.x0, dtype=float)
    with open_probe(fmu, stop_time=sc.stop_time) as probe:
        form = affine_form(probe, region_points(fmu, 32))
        at = affine_form(probe, x0[None, :])
        A, B = probe.jacobian(x0[None, :], 0.0)
        log(f"  derived form dx/dt = f0(x) + g(x) u: affine in u at {len(form.f0)} points of "
            f"the region (largest deviation {form.deviation:.2g}; u = 0, +-{form.amplitude!r}, "
            f"{2 * form.amplitude!r})")
        log(f"    at x(0) = {x0.tolist()}: f0 = {at.f0[0].tolist()}, g = {at.g[0].tolist()}")
        log(f"    Jacobians at x(0), u = 0 ({probe.method}): A = {np.round(A[0], 9).tolist()}, "
            f"B = {np.round(B[0], 9).tolist()}")


def _info_fmu(path: Path, log=print) -> int:
    from ..cosim.archive import read_model_description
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

    from ..cosim.archive import read_ssd
    from ..cosim.ssp import read_parameters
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
    if target is None:
        return _info_bundled(log)
    p = Path(target)
    if p.suffix.lower() == ".fmu":
        return _info_fmu(p, log)
    if p.suffix.lower() == ".ssp":
        return _info_ssp(p, log)
    if getattr(args, "plant", False) or _is_plant(target):
        return _info_plant(target, log)
    if getattr(args, "toml", False):
        from ..cosim.fmu_design import load_any_scenario
        log(load_any_scenario(target).to_toml().rstrip("\n"))
        return 0
    return _info_scenario(target, design=not args.no_design, log=log)


def _is_plant(target: str) -> bool:
    """A bundled plant name (that is no scenario name) or a TOML file with [equations]."""
    from plant_models import bundled_plants
    from plant_models.plant_file import MAX_FILE_BYTES

    from ..files import parse_toml, read_text_file
    from ..scenario import scenario_names
    if target in bundled_plants() and target not in scenario_names():
        return True
    p = Path(target)
    if p.suffix.lower() != ".toml" or not p.is_file():
        return False
    try:  # a file that cannot be read or parsed is reported by the scenario loader
        return "equations" in parse_toml(read_text_file(p, MAX_FILE_BYTES))
    except ValueError:
        return False


def _info_plant(target: str, log=print) -> int:
    from plant_models import get_plant
    plant = get_plant(target)
    pf = plant.source
    d = pf.definition
    log(f"plant {plant.name}: {plant.description}")
    if pf.derived:
        log(f"  from {pf.origin}; digest {plant.digest[:16]}; the LPV form is derived from "
            f"[equations] on [region] (tpsmc embed, or a scenario's design)")
    else:
        log(f"  from {pf.origin}; digest {plant.digest[:16]}; [lpv] = [equations]: {pf.symbolic}")
    m = plant.n_inputs
    inputs = f"input {pf.input}, disturbance {pf.disturbance}" if m == 1 else \
        (f"inputs (FMU u[1]..u[{m}]) {', '.join(pf.input_names)}, disturbances (FMU w[1].."
         f"w[{m}]) {', '.join(pf.disturbance_names)}")
    states = [s if u == "1" else f"{s} [{u}]" for s, u in zip(pf.states, pf.state_units)]
    log(f"  states ({plant.n_states}, FMU x[1]..x[{plant.n_states}]): {', '.join(states)}; "
        f"{inputs}, time {pf.time}")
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
    if pf.region is not None:
        from plant_models.expressions import to_text
        log("  region: " + ", ".join(f"{s} in {list(b)}" for s, b in zip(pf.states, pf.region)))
        log(f"  nominal split dx/dt = f0(x) + g(x) {pf.input}: f0 = "
            f"[{', '.join(to_text(t) for t in pf.f0)}], g = [{', '.join(to_text(t) for t in pf.g)}]")
    if not pf.derived:
        log("  scheduling:")
        for sch in d["scheduling"]:
            log(f"    {sch['name']} = {sch['expr']} on {sch['domain']}")
        log("  LPV form (nominal parameters): A = " + str(d["lpv"]["A"]) + ", B = "
            + str(d["lpv"]["B"]))
        return 0
    from plant_models.embedding import derive_candidates
    derivation = derive_candidates(pf)
    log(f"  candidate forms ({len(derivation.candidates)}, derived in "
        f"{derivation.seconds:.2f} s; a design chooses among them by the decay rate they "
        f"allow: tpsmc embed {pf.origin}):")
    for c in derivation.candidates:
        sch = ", ".join(f"{s.name} = {to_text(s.expr)} on {list(s.domain)}"
                        for s in c.plant_file.scheduling)
        log(f"    {c.label}: {sch}")
    for note in derivation.notes:
        log(f"    note: {note}")
    return 0
