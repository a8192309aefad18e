"""Execution of a study: in-process, on a local pool of worker processes or on a Dask cluster.

:func:`run_study` is the entry point.  The runs are grouped into batches of run
indices (one task each, to keep the per-run overhead low when runs are short); a
worker computes the samples of its batch from the study (nothing per run travels but
the index), builds its runner once (:func:`tpsmc.sweep.runners.get_runner`) and
reuses it for every batch it gets.  Finished batches are appended to ``runs.jsonl``
at once, so an interrupted study loses at most the batches in flight, and
``resume=True`` completes it.  The client keeps one byte and one file offset per run,
never the rows.

Where the runs go:

* no ``client``/``scheduler``: a local pool of ``workers`` processes
  (:class:`concurrent.futures.ProcessPoolExecutor`, forked: the workers start in a few
  milliseconds with the client's imports), all cores by default; ``workers=0`` runs in
  this process;
* ``client`` or ``scheduler``: a Dask cluster (Dask is imported only then).

How a run goes (engine "fmu"): native FMUs with the metric outputs take the compiled
driver (:mod:`tpsmc.sweep.fast`); other FMUs the master (:mod:`tpsmc.cosim`).  The
design step and the FMU build of a scenario are cached on disk by content hash
(:func:`prepare_engine`), so a second study of the same scenario starts at once.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import socket
import sys
import time
from collections import deque
from pathlib import Path

import numpy as np

from ..cache import CacheError
from ..runtime.errors import clipped, shown
from ..runtime.metrics import MetricSettings, nan_metrics, run_metrics
from ..output import OutputError
from .progress import ProgressBar
from .results import ResultStore, StudyResult, write_record
from .runners import FMUSpec, LibrarySpec, content_hash, get_runner, read_fmu_variables
from .study import Limits, Study, StudyError, param_hash

__all__ = ["run_study", "prepare_engine", "run_batch", "run_one", "default_out_dir",
           "make_batches", "iter_batches", "code_digest", "max_workers"]


def max_workers() -> int:
    """The largest local pool: 4 worker processes per core (more only slow the runs down
    and multiply the memory)."""
    return 4 * (os.cpu_count() or 1)


def default_out_dir(study: Study) -> Path:
    """``./sweeps/<study name>`` (the name is a safe folder name, :class:`Study` checks it)."""
    return Path.cwd() / "sweeps" / study.name


def _batch_size(remaining: int, n_workers: int, max_size: int, min_size: int = 1) -> int:
    return max(1, min_size, min(max_size, math.ceil(remaining / (4 * max(1, n_workers)))))


def make_batches(items: list, n_workers: int, batch_size: int | None = None,
                 max_size: int = 25, min_size: int = 1) -> list:
    """Split the pending runs into tasks.

    With ``batch_size``, chunks of that size.  Otherwise guided
    self-scheduling: each task takes ``ceil(remaining / (4 * n_workers))``
    runs (at most ``max_size``, at least ``min_size``), so the first tasks are large
    (little per-task overhead) and the last ones small (the workers finish together).
    """
    return list(iter_batches(iter(items), len(items), n_workers, batch_size, max_size,
                             min_size))


def iter_batches(items, total: int, n_workers: int, batch_size: int | None = None,
                 max_size: int = 25, min_size: int = 1):
    """:func:`make_batches` as a generator over an iterator of ``total`` items."""
    remaining = total
    while remaining > 0:
        size = batch_size or _batch_size(remaining, n_workers, max_size, min_size)
        batch = []
        for item in items:
            batch.append(item)
            if len(batch) == size:
                break
        if not batch:
            return
        remaining -= len(batch)
        yield batch


# ---------------------------------------------------------------------------
# engine: what the runs need, cached by content


_CODE_PACKAGES = ("tpsmc", "plant_models", "fmu_src")
_VERSIONED = ("numpy", "scipy", "cvxpy", "clarabel", "scs", "highspy", "fmpy", "pythonfmu")


def code_digest() -> str:
    """SHA-256 of what a design and an FMU build are made by: the sources of ``tpsmc``,
    ``plant_models`` and ``fmu_src`` (Python, C, TOML), the versions of the numerical
    and FMI packages, and the C compiler."""
    import importlib.util

    from ..export.native import compiler

    h = hashlib.sha256()
    for pkg in _CODE_PACKAGES:
        spec = importlib.util.find_spec(pkg)
        if spec is None or not spec.submodule_search_locations:
            continue
        root = Path(list(spec.submodule_search_locations)[0])
        for p in sorted(root.rglob("*")):
            if p.suffix in (".py", ".c", ".h", ".toml") and "__pycache__" not in p.parts:
                h.update(str(p.relative_to(root)).encode() + b"\0" + p.read_bytes() + b"\0")
    versions = _installed_versions(_VERSIONED)
    for name in _VERSIONED:
        h.update(f"{name}={versions.get(name, '-')}\n".encode())
    h.update(f"cc={compiler()}\n".encode())
    return h.hexdigest()


def _installed_versions(names) -> dict:
    """``{name: version}`` of the installed distributions ``names``, read from the names of
    their ``NAME-VERSION.dist-info`` folders on ``sys.path`` (the first found, as
    :mod:`importlib.metadata` finds them; without importing it: a study starts sooner)."""
    wanted = {n.lower().replace("-", "_"): n for n in names}
    out = {}
    for entry in sys.path:
        try:
            files = os.listdir(entry or ".")
        except OSError:
            continue
        for f in files:
            if f.endswith(".dist-info"):
                dist, _, version = f[:-len(".dist-info")].partition("-")
                name = wanted.get(dist.lower().replace("-", "_").replace(".", "_"))
                if name is not None and name not in out:
                    out[name] = version
    return out


def _run_max_steps(study: Study) -> int:
    """The step bound of each run: the library's, or the study's steps where the study
    was allowed more (its own check, against :class:`Limits`, came first)."""
    from ..result import MAX_STEPS

    return max(MAX_STEPS, round(study.stop_time / study.step))


def _scenario_data(scenario) -> str:
    """The scenario as canonical JSON, its plant file embedded (it stands alone), with the
    content hash of its plant FMU (``[plant_fmu]``), whose bytes the runs use."""
    data = scenario.to_dict(embed_plant=True)
    if scenario.plant_fmu is not None:
        data["plant_fmu"]["sha256"] = content_hash(Path(scenario.plant_fmu.path).read_bytes())
    return json.dumps(data, sort_keys=True)


def _build_key(scenario, fmu_kind: str) -> str:
    return hashlib.sha256(f"{_scenario_data(scenario)}\n{fmu_kind}\n{code_digest()}".encode()
                          ).hexdigest()[:40]


def _read_build(key: str, log, what: str):
    """``(payload, start_values)`` of the cache entry ``builds/<key>``, or None when it is
    missing or does not match its hashes."""
    from .. import cache
    from ..export.common import CONTROLLER_FILE, PLANT_FILE

    folder = cache.cache_dir("builds", key)
    try:
        meta = cache.read_record(folder / "build.json")
        start = _start_values_of(meta["start_values"])
        payload = {}
        for role, name in (("controller", CONTROLLER_FILE), ("plant", PLANT_FILE)):
            data = cache.read_verified(folder / name, meta["sha256"][role])
            if data is None:
                raise ValueError(f"{name} does not match its hash")
            payload[role] = data
    except (ValueError, KeyError, TypeError):
        return None
    if log:
        log(f"FMUs of scenario {what} from the cache ({folder})")
    return payload, start


def _source_key(study: Study) -> str | None:
    """The key of a study's scenario build by what it is made from, read without the
    scenario being parsed (no plant expressions, no design layer): the bytes of the
    scenario file (or of the bundled scenario), of the plant file it names (a bundled
    plant, an inline plant or the default one is part of :func:`code_digest`), the FMU
    kind and :func:`code_digest`.  None when the scenario names its plant some other way
    (a Python reference), or a file cannot be read: the scenario is then parsed."""
    import tomllib

    from plant_models import bundled_plants

    from ..scenario import scenario_names, scenario_path

    ref = study.scenario
    try:
        if ref in scenario_names():
            text, base, tag = scenario_path(ref).read_bytes(), None, f"bundled {ref}"
        else:
            path = Path(ref)
            if not path.is_file() or path.stat().st_size > 2**20:
                return None
            text, base, tag = path.read_bytes(), path.parent, "file"
        plant = tomllib.loads(text.decode("utf-8")).get("plant_model")
        if plant is None or isinstance(plant, dict) or plant in bundled_plants():
            plant_bytes = b""
        elif isinstance(plant, str) and (plant.endswith(".toml") or "/" in plant
                                         or "\\" in plant):
            p = Path(plant)
            if not p.is_absolute() and base is not None:
                p = base / p
            if not p.is_file() or p.stat().st_size > 2**20:
                return None
            plant_bytes = p.read_bytes()
        else:
            return None
    except (OSError, ValueError, TypeError):
        return None
    h = hashlib.sha256()
    for part in (tag.encode(), text, repr(plant).encode(), plant_bytes,
                 study.fmu_kind.encode(), code_digest().encode()):
        h.update(len(part).to_bytes(8, "little") + part)
    return h.hexdigest()[:40]


def _cached_build_by_source(study: Study, log):
    """:func:`_cached_build` of the study's scenario found by :func:`_source_key` (a record
    ``builds-by-source/<key>.json`` naming the build): None on a miss."""
    from .. import cache

    key = _source_key(study)
    if key is None:
        return None
    try:
        build = cache.read_record(cache.cache_dir("builds-by-source") / f"{key}.json")["build"]
        if not (isinstance(build, str) and len(build) == 40):
            return None
    except (ValueError, KeyError, TypeError):
        return None
    return _read_build(build, log, shown(study.scenario))


def _cached_build(scenario, fmu_kind: str, log, source_key: str | None = None):
    """``(payload, start_values)`` of the scenario's FMUs, from the per-user cache
    (:mod:`tpsmc.cache`, ``builds/<key>``) or built and stored there.  The key hashes the
    scenario (plant embedded), the kind and :func:`code_digest`; the index ``build.json``
    (the start values, the hashes of the FMU bytes) carries its own digest
    (:func:`tpsmc.cache.read_record`) and the FMU bytes are checked against their hashes:
    an entry that does not match is built again, never used.  With ``source_key``
    (:func:`_source_key`) the entry is also recorded under it, for the next study to find
    without parsing the scenario."""
    from .. import cache
    from ..export import CONTROLLER_FILE, PLANT_FILE, build_fmus
    from ..cosim.closed_loop import closed_loop_start_values

    key = _build_key(scenario, fmu_kind)
    found = _read_build(key, log, repr(scenario.name))
    if found is None:
        if log:
            log(f"building the FMUs of scenario {scenario.name!r} (design step and build; "
                f"cached for the next study)")
        tmp = cache.private_tempdir("build-")
        try:
            design = scenario.design()
            with cache.writing(tmp):
                built = build_fmus(scenario, tmp, kind=fmu_kind, design=design)
            if log:
                kind = "native" if built.kind == "native" else "PythonFMU"
                log(f"built {kind} FMUs")
            payload = {"controller": Path(built.controller_fmu).read_bytes(),
                       "plant": Path(built.plant_fmu).read_bytes()}
            start = closed_loop_start_values(scenario, design)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        folder = cache.cache_dir("builds", key)
        for role, name in (("controller", CONTROLLER_FILE), ("plant", PLANT_FILE)):
            cache.write_atomic(folder / name, payload[role])
        cache.write_record(folder / "build.json", {
            "scenario": scenario.name, "kind": fmu_kind,
            "sha256": {r: content_hash(b) for r, b in payload.items()},
            "start_values": _start_values_record(start)})
        found = payload, start
    if source_key is not None:
        cache.write_record(cache.cache_dir("builds-by-source") / f"{source_key}.json",
                           {"build": key})
    return found


def _start_values_record(start: dict) -> list:
    """Start values ``{"plant.d1": 0.3, ...}`` as a cache record: ``[[name, value], ...]``."""
    return [[k, v] for k, v in sorted(start.items())]


def _start_values_of(record) -> dict:
    """The start values of :func:`_start_values_record` (ValueError unless it is one)."""
    if not isinstance(record, list):
        raise ValueError("start values: not a list")
    out = {}
    for item in record:
        if not (isinstance(item, list) and len(item) == 2 and isinstance(item[0], str)
                and isinstance(item[1], (int, float, bool, str))):
            raise ValueError(f"start values: {shown(item)} is not a [name, value] pair")
        out[item[0]] = item[1]
    return out


def _cached_start_values(scenario, log) -> dict:
    """:func:`tpsmc.cosim.closed_loop.closed_loop_start_values` of ``scenario`` (design step),
    cached by the scenario's content and :func:`code_digest` in a record that carries its
    own digest (:func:`tpsmc.cache.read_record`): a record that does not match is computed
    again, never used."""
    from .. import cache
    from ..cosim.closed_loop import closed_loop_start_values

    key = hashlib.sha256(f"{_scenario_data(scenario)}\n{code_digest()}".encode()).hexdigest()[:40]
    path = cache.cache_dir("designs") / f"{key}.json"
    try:
        return _start_values_of(cache.read_record(path))
    except ValueError:
        pass
    if log:
        log(f"design step of scenario {scenario.name!r} (cached for the next study)")
    start = closed_loop_start_values(scenario)
    cache.write_record(path, _start_values_record(start))
    return start


def prepare_engine(study: Study, build_dir: Path | None = None, *, reuse: bool = False,
                   log=None):
    """The runner spec and payload of ``study``.

    For engine ``"fmu"`` the FMU files are read (``[fmus]``, with ``reuse`` the FMUs in
    ``build_dir`` (a resumed study's), or the scenario's FMUs from the per-user cache,
    built with :func:`tpsmc.export.build_fmus` on the first use: ``study.fmu_kind``) and
    their bytes become the payload; the start values (the scenario's design, cached
    too) and the metric settings travel in the spec.  The runner is the compiled
    driver (:class:`tpsmc.sweep.fast.FastSpec`) for FMUs that can take it and
    ``study.runner`` "auto" or "compiled", else the master (:class:`FMUSpec`).  For
    ``"library"`` the scenario travels in the spec (plant file embedded).

    Returns
    -------
    spec : LibrarySpec, FMUSpec or FastSpec
    payload : dict of bytes or None
    """
    cached = None
    if study.engine == "fmu" and not study.fmus and study.scenario is not None:
        # the scenario is not even parsed (a resumed study takes the start values from
        # there, its FMUs from its folder); builds of scenarios with a plant FMU are not
        # recorded by source (the plant FMU's bytes are not in the key)
        cached = _cached_build_by_source(study, log)
    scenario = None if study.scenario is None or cached is not None else _load_scenario(study)
    plant_fmu = () if scenario is None else _plant_fmu_of(study, scenario)
    if study.engine == "library":
        return LibrarySpec(_scenario_data(scenario), study.stop_time, study.step,
                           _run_max_steps(study)), None
    from ..export import CONTROLLER_FILE, PLANT_FILE

    start = None
    payload = {}
    if study.fmus or reuse:
        paths = dict(study.fmus) if study.fmus else {
            "controller": str(Path(build_dir) / CONTROLLER_FILE),
            "plant": str(Path(build_dir) / PLANT_FILE)}
        from ..cosim.archive import ArchiveError, read_model_description

        for role, p in paths.items():
            try:
                read_model_description(p)  # a file, a zip archive, an FMI model description
                payload[role] = Path(p).read_bytes()
            except ArchiveError as exc:
                raise StudyError(f"fmus.{role}: {exc}") from None
            except OSError as exc:
                raise StudyError(f"fmus.{role}: cannot read {shown(p, 120)}: "
                                 f"{exc.strerror}") from None
        if cached is not None:
            start = cached[1]
    elif cached is not None:
        payload, start = cached
    else:
        try:
            payload, start = _cached_build(scenario, study.fmu_kind, log,
                                           None if plant_fmu else _source_key(study))
        except Exception as exc:
            from ..cache import CacheError

            if isinstance(exc, CacheError):
                raise StudyError(str(exc)) from None
            raise
    start_values = ()
    built = {role: read_fmu_variables(data) for role, data in payload.items()}
    if scenario is not None or cached is not None:
        if start is None:
            start = _cached_start_values(scenario, log)
        # only the values the FMUs do not already start with (fewer FMI calls per run)
        start_values = tuple(sorted((name, value) for name, value in start.items()
                                    if not _same_start(built, name, value)))
    metrics = _metric_start_values(study.metrics, built.get("controller", {}))
    start_values = tuple(sorted(dict(start_values, **metrics).items()))
    hashes = tuple(sorted((role, content_hash(b)) for role, b in payload.items()))
    spec = FMUSpec(hashes, study.stop_time, study.step, start_values, _run_max_steps(study),
                   plant_fmu)
    if plant_fmu:  # the compiled driver wires tpsmc's own pair only
        if study.runner == "compiled":
            raise StudyError("study.runner = 'compiled': the compiled driver runs tpsmc's own "
                             "controller and plant FMUs; the scenario's plant FMU "
                             "([plant_fmu]) runs in the master: use runner 'auto' or 'master'")
    elif study.runner != "master":
        from .fast import FastSpec, fast_path_problem

        problem = fast_path_problem(payload)
        if problem is None:
            spec = FastSpec(hashes, study.stop_time, study.step, start_values)
        elif study.runner == "compiled":
            raise StudyError(f"study.runner = 'compiled': {problem}; use runner 'auto' or "
                             f"'master'")
    return spec, payload


def _plant_fmu_of(study: Study, scenario) -> tuple:
    """:attr:`FMUSpec.plant_fmu` of a scenario with a plant FMU (``()`` without), the FMU
    checked against the scenario and the plant file (a StudyError naming study.scenario
    otherwise); a plant FMU runs with engine "fmu" only."""
    if scenario.plant_fmu is None:
        return ()
    from ..cosim.plant_fmu import check_agreement, open_plant_fmu
    if study.engine == "library" and scenario.designed_from_fmu:
        raise StudyError(f"study.engine = 'library': scenario {scenario.name!r} has no plant "
                         f"file to simulate (its plant is designed from the plant FMU "
                         f"{scenario.plant_fmu.path}): use engine 'fmu'")
    if study.engine == "library":
        raise StudyError(f"study.engine = 'library' would simulate the plant file of scenario "
                         f"{scenario.name!r}, which co-simulates the plant FMU "
                         f"{scenario.plant_fmu.path}: use engine 'fmu'")
    if study.fmus:
        raise StudyError(f"[fmus]: scenario {scenario.name!r} names its plant FMU "
                         f"([plant_fmu]); a study of it builds the controller FMU for it")
    try:
        fmu = open_plant_fmu(scenario)
        if not scenario.designed_from_fmu:  # else there is no plant file to agree with
            check_agreement(scenario, fmu)
    except ValueError as exc:  # PlantFmuError, ArchiveError
        raise StudyError(f"study.scenario: {exc}") from None
    integrator = fmu.integrator(scenario.plant_params.internal_step)
    return (tuple(fmu.states), fmu.input, fmu.interface,
            (integrator.method, integrator.internal_step, integrator.tolerance))


def _load_scenario(study: Study):
    """The study's scenario (a StudyError naming study.scenario when it cannot be read)."""
    from ..cosim.fmu_design import load_any_scenario
    from ..scenario import ScenarioError

    try:
        return load_any_scenario(study.scenario)
    except (ScenarioError, ValueError) as exc:  # PlantFmuError, ArchiveError
        raise StudyError(f"study.scenario: {exc}") from None


def _metric_start_values(settings: MetricSettings, controller_vars: dict) -> dict:
    """The study's metric settings as start values of the controller's metric parameters
    (when it has them: FMUs built by an older tpsmc have none)."""
    from ..runtime.variables import controller_variables  # noqa: F401 - the table names them

    names = {"start_time": "metrics_start_time", "sigma_band": "sigma_band",
             "settle_band": "settle_band", "divergence_bound": "divergence_bound"}
    out = {}
    for key, var in names.items():
        if var in controller_vars:
            out[f"controller.{var}"] = getattr(settings, key)
    return out


def _same_start(built: dict, name: str, value) -> bool:
    inst, _, var = name.partition(".")
    start = built.get(inst, {}).get(var, (None, None))[1]
    try:
        return start is not None and float(start) == float(value)
    except (TypeError, ValueError):
        return False


def _check_names(study: Study, spec, payload) -> None:
    names = list(study.parameter_names) + list(study.fixed)
    try:
        if isinstance(spec, FMUSpec):
            spec.check_names(names, payload)
        else:
            spec.check_names(names)
    except ValueError as exc:
        raise StudyError(str(exc)) from None


def _spec_values(p) -> list:
    """The values a parameter specification can give, at its ends (ranges are monotone)."""
    if p.values is not None:
        return list(p.values)
    if p.num is not None:
        return [p.start, p.stop]
    return [p.low, p.high]


def _check_values(study: Study, payload) -> None:
    """Every value the study sets (``[fixed]``, the ends of every ``[parameters]``
    specification) checked against its FMU variable's FMI type before any run: a value
    the type cannot hold (an Integer beyond 32 bits, a non-finite Real, a string) is
    refused up front with the message of :func:`tpsmc.runtime.variables.check_value`, the
    master's and ``tpsmc simulate --set``'s; it would be refused in every run.  A value
    outside the range the variable declares (``psi = -1``) is a run of its own that the
    master refuses (status "failed", the study goes on), as the library engine does."""
    from ..cosim import SystemVariables
    from .runners import model_description

    models = {}
    for role, data in payload.items():
        models[role] = {v.name: v for v in model_description(data).modelVariables}
    system = SystemVariables(models)
    _check_types(study, lambda name: system.variable(name)[1].type)


def _check_library_values(study: Study) -> None:
    """:func:`_check_values` for engine "library": the values of the plant's FMU variables
    (``plant.w_seed``, an FMI Integer) checked against the types of the plant FMU's
    variable table, with the same message; the library would refuse them in every run.
    Other names are the scenario's, which checks them in the run."""
    from ..export.common import plant_config
    from ..runtime.variables import plant_variables

    scenario = _load_scenario(study)
    try:
        table = plant_variables(scenario.plant, plant_config(scenario))
    except ValueError:  # a plant that has no plant FMU: the scenario checks every value
        table = ()
    types = {f"plant.{v.name}": v.type for v in table}
    _check_types(study, types.get)


def _check_types(study: Study, fmi_type) -> None:
    """Every value of ``[fixed]`` and the ends of every ``[parameters]`` specification
    checked with :func:`tpsmc.runtime.variables.check_value` against ``fmi_type(name)`` (an
    FMI type, or None: no FMU variable)."""
    from ..cosim import ConfigurationError
    from ..runtime.variables import check_value

    def check(where, name, value):
        try:
            t = fmi_type(name)
            if t is not None:
                check_value(name, t, value)
        except (ConfigurationError, ValueError) as exc:
            raise StudyError(f"{where} {name} = {shown(value)}: {exc}") from None

    for name, value in study.fixed.items():
        check("[fixed]", name, value)
    for p in study.parameters:
        for value in _spec_values(p):
            check("[parameters]", p.name, value)


def _check_record(study: Study, payload) -> None:
    if not study.record:
        return
    from ..runtime.variables import input_count, state_count
    from .fast import record_columns

    if payload:
        names = read_fmu_variables(payload["plant"])
        n, m = state_count(names), input_count(names)
    else:
        plant = _load_scenario(study).plant
        n, m = plant.n_states, plant.n_inputs
    allowed = record_columns(n, m)
    bad = [c for c in study.record if c not in allowed]
    if bad:
        raise StudyError(f"record.columns {shown(bad, 120)} are not columns of the closed loop; "
                         f"allowed: {allowed}")


# ---------------------------------------------------------------------------
# one run, one batch (these run on the workers)


_NAME_CACHE = {}


def _worker_name() -> str:
    """``host:pid`` of this process (computed once per process)."""
    pid = os.getpid()
    name = _NAME_CACHE.get(pid)
    if name is None:
        name = _NAME_CACHE[pid] = f"{socket.gethostname()}:{pid}"
    return name


def _decimate(table, every: int, complete: bool):
    """Rows ``k % every == 0`` of a full table, and its last row when the run completed
    (the rows the compiled driver records)."""
    n = len(table)
    keep = list(range(0, n, every))
    if complete and n and keep[-1] != n - 1:
        keep.append(n - 1)
    return table[keep]


def _outcome(out, settings: MetricSettings) -> tuple:
    """``(status, cause, message, metrics, sim_time, t_end)`` of a run's
    :class:`~tpsmc.sweep.runners.RunOutput`: the metrics the runner computed (or those of its
    table), a state beyond the divergence bound as status "diverged", cause "bound"."""
    metrics = nan_metrics()
    status, message, sim_time, cause = out.status, out.message, out.sim_time, out.cause
    table = out.table
    t_end = math.nan
    if out.t_end is not None:
        t_end = out.t_end
    elif table is not None and len(table):
        t_end = float(table["time"][-1])
    if status == "ok":
        metrics = dict(out.metrics) if out.metrics is not None else run_metrics(table, settings)
        if metrics["diverged"]:
            status, cause, message = "diverged", "bound", _bound_message(settings)
    else:
        metrics["diverged"] = 1.0 if status == "diverged" else 0.0
        if not cause:
            cause = "diverged" if status == "diverged" else "error"
    return status, cause, message, metrics, sim_time, t_end


def _bound_message(settings: MetricSettings) -> str:
    return (f"state left max_i |x_i| <= divergence_bound = {settings.divergence_bound:g} "
            f"or became non-finite")


def run_one(runner, index: int, sample: dict, fixed: dict, settings: MetricSettings,
            record: tuple = (), every: int = 0):
    """Run one parameter set and compute its row (never raises).

    Returns the row, or ``(row, recorded table)`` when ``record`` names columns."""
    started = time.perf_counter()
    metrics = nan_metrics()
    sim_time = math.nan
    t_end = math.nan
    cause = ""
    table = None
    try:
        out = runner.run({**fixed, **sample}, record_every=every) if record else \
            runner.run({**fixed, **sample})
        table = out.table
        status, cause, message, metrics, sim_time, t_end = _outcome(out, settings)
    except Exception as exc:  # noqa: BLE001 - a run never stops the study
        status, message, cause = "failed", f"{type(exc).__name__}: {exc}", "error"
    row = {"index": index, "param_hash": param_hash(sample), "status": status,
           "cause": cause, "message": message, **sample, **{k: metrics[k] for k in
                                                            nan_metrics()},
           "elapsed": time.perf_counter() - started, "sim_time": sim_time, "t_end": t_end,
           "worker": _worker_name()}
    if not record:
        return row
    rec = None
    if table is not None and len(table):
        if getattr(runner, "records_decimated", False):
            rec = table
        else:
            n_steps = round(runner.spec.stop_time / runner.spec.step)
            rec = _decimate(table, every, len(table) == n_steps + 1)
        rec = {c: rec[c].copy() for c in ("time", *record)}
    return row, rec


def failed_row(index: int, sample: dict, message: str, cause: str = "worker") -> dict:
    """Row of a run that could not be executed at all."""
    return {"index": index, "param_hash": param_hash(sample), "status": "failed",
            "cause": cause, "message": message, **sample, **nan_metrics(),
            "elapsed": math.nan, "sim_time": math.nan, "t_end": math.nan,
            "worker": _worker_name()}


def _failed_block(study: Study, row: dict):
    from .blocks import Block

    return Block.from_rows(study, [row])


def _items(study: Study, batch: list) -> list:
    """``(index, sample)`` of a batch of run indices (or of pairs already)."""
    if batch and not isinstance(batch[0], (int,)):
        return list(batch)
    out = []
    start = 0
    while start < len(batch):  # consecutive indices: one chunk of samples
        stop = start + 1
        while stop < len(batch) and batch[stop] == batch[stop - 1] + 1:
            stop += 1
        for i, s in zip(batch[start:stop], study.samples_range(batch[start], batch[stop - 1] + 1)):
            out.append((i, s))
        start = stop
    return out


def _indices(batch) -> np.ndarray:
    """The run indices of a batch (indices, or ``(index, sample)`` pairs)."""
    if len(batch) and not isinstance(batch[0], (int, np.integer)):
        return np.array([i for i, _ in batch], dtype=np.int64)
    return np.asarray(batch, dtype=np.int64)


_FORMATS: dict = {}


def _block_format(study, kinds):
    """The :class:`~tpsmc.sweep.blocks.BlockFormat` of ``study`` on this worker (cached)."""
    from .blocks import BlockFormat

    key = (study.digest(), kinds, _worker_name())
    fmt = _FORMATS.get(key)
    if fmt is None:
        if len(_FORMATS) > 8:
            _FORMATS.clear()
        fmt = _FORMATS[key] = BlockFormat(study, kinds, _worker_name())
    return fmt


def _compiled_block(runner, study, index: np.ndarray):
    """The :class:`~tpsmc.sweep.blocks.Block` of the runs ``index`` in one call of the
    compiled driver (:meth:`tpsmc.sweep.fast.FastRunner.run_block`), its rows formatted by
    the compiled formatter: the rows :func:`run_one` gives, but for the timings.  None when
    the block must go run by run (a value the master's check refuses, values the formatter
    does not write as Python does)."""
    from .blocks import STATUS_CODES, exact_column, format_block, numeric_columns

    columns = [exact_column(c) for c in study.sample_columns(index)]
    if any(c is None for c in columns):
        return None
    names = study.parameter_names
    out = runner.run_block(study.fixed, names, columns)
    if out is None:
        return None
    ok, final, wall, sim, t_end, failures = out
    n = len(index)
    metric_names = list(nan_metrics())
    final_names = runner.final_names
    src = [final_names.index("k" if m == "k_final" else m) for m in metric_names]
    values = np.empty((n, 1 + len(numeric_columns(study))))
    values[:, 0] = index
    p = len(names)
    for j, (col, _) in enumerate(columns):
        values[:, 1 + j] = col
    metrics = values[:, 1 + p:1 + p + len(metric_names)]
    metrics[:] = final[:, src]
    values[:, -3], values[:, -2], values[:, -1] = wall, sim, t_end
    status = np.zeros(n, dtype=np.int8)
    strings = {}
    div = metric_names.index("diverged")
    bound = ok & (metrics[:, div] != 0)  # nan counts: the state became non-finite
    if bound.any():
        status[bound] = STATUS_CODES["diverged"]
        message = _bound_message(study.metrics)
        for r in np.flatnonzero(bound).tolist():
            strings[r] = ("diverged", "bound", message)
    for r, run in failures.items():
        st, cause, message, m, sim_time, t = _outcome(run, study.metrics)
        status[r] = STATUS_CODES[st]
        strings[r] = (st, cause, message)
        metrics[r] = [m[k] for k in metric_names]
        values[r, -2], values[r, -1] = sim_time, t
    kinds = tuple(kind for _, kind in columns)
    from .fast import load_driver

    return format_block(load_driver(), _block_format(study, kinds), index, values, status,
                        strings)


def run_batch(spec, payload, study, batch: list):
    """Run ``batch`` (run indices, or ``(index, sample)`` pairs) with this process's cached
    runner: a :class:`~tpsmc.sweep.blocks.Block` of their rows (and recorded
    trajectories).  Runs of the compiled driver go as one block
    (:func:`_compiled_block`), the others one by one (:func:`run_one`).

    Raises
    ------
    tpsmc.cache.CacheError
        The runner cannot be set up because the cache cannot be written (no space left):
        that is no result of the runs, so none is recorded."""
    from .blocks import Block

    record, every = tuple(study.record), study.record_every
    try:
        runner = get_runner(spec, payload)
    except CacheError:  # no run's result: the study stops with it (resume runs them)
        raise
    except Exception as exc:  # noqa: BLE001
        msg = f"runner setup failed on {_worker_name()}: {type(exc).__name__}: {exc}"
        return Block.from_rows(study, [failed_row(i, s, msg, "setup")
                                       for i, s in _items(study, batch)])
    if not record and hasattr(runner, "run_block") and len(batch):
        index = _indices(batch)
        try:
            block = _compiled_block(runner, study, index)
        except Exception as exc:  # noqa: BLE001 - the runs go one by one, never lost
            import warnings

            warnings.warn(f"the compiled block of runs {index[0]}..{index[-1]} failed "
                          f"({type(exc).__name__}: {exc}); they run one by one",
                          RuntimeWarning, stacklevel=2)
            block = None
        if block is not None:
            return block
    rows = [run_one(runner, i, s, study.fixed, study.metrics, record, every)
            for i, s in _items(study, batch)]
    if record:
        return Block.from_rows(study, [r for r, _ in rows], {r["index"]: t for r, t in rows})
    return Block.from_rows(study, rows)


# ---------------------------------------------------------------------------
# executors: each gets an iterator of batches and calls on_rows for each finished one


def _execute_serial(spec, payload, study, batches, on_rows):
    for batch in batches:
        on_rows(run_batch(spec, payload, study, batch))


_WORKER_ARGS = None
_PARENT = None
_SHARED = None


def _pool_init(spec, payload, study, parent: int, shared=None):
    """Set up a worker of the local pool: it dies with the study process ``parent``
    (:func:`_die_with_parent`), leaves Ctrl-C to it, takes a slot of the shared block
    buffers ``shared`` (:class:`tpsmc.sweep.handover.SharedBlocks`), and closes its
    runners (their temporary folders in the cache) when it ends normally (the pool's
    workers end through ``os._exit``, which skips ``atexit``)."""
    global _WORKER_ARGS, _PARENT, _SHARED
    _WORKER_ARGS = (spec, payload, study)
    _PARENT = parent
    _SHARED = shared
    if shared is not None:
        shared.claim()
    import signal
    from multiprocessing import util

    from .runners import clear_runner_cache

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the client handles Ctrl-C
    util.Finalize(None, clear_runner_cache, exitpriority=10)
    _die_with_parent(parent)


def _die_with_parent(parent: int, poll: float = 1.0) -> None:
    """End this process when ``parent`` ends (a ``kill -9`` of the study leaves no worker
    running): on Linux the kernel sends SIGKILL (``prctl(PR_SET_PDEATHSIG)``); elsewhere a
    daemon thread checks every ``poll`` s that the parent is still there.  Either way a
    parent that is already gone ends the worker at once."""
    import threading

    armed = False
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            import signal

            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(1, int(signal.SIGKILL), 0, 0, 0) == 0  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            armed = False
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)
    if not armed:
        def watch():
            while os.getppid() == parent:
                time.sleep(poll)
            os._exit(1)

        threading.Thread(target=watch, name="tpsmc-parent-watch", daemon=True).start()


def _pool_batch(batch):
    """The block of ``batch`` on a worker of the local pool: a reference to it in the
    shared buffers, or (when it does not go there) the block itself."""
    if os.getppid() != _PARENT:  # the study process is gone: nobody takes the rows
        os._exit(1)
    block = run_batch(*_WORKER_ARGS, batch)
    if _SHARED is not None:
        ref = _SHARED.put(block)
        if ref is not None:
            return ref
    return block


def _execute_pool(workers: int, spec, payload, study, batches, on_rows, log=None):
    """The batches on a local pool of ``workers`` forked processes.

    At most ``4 * workers`` tasks are in flight.  A worker hands its finished blocks over
    through buffers shared with this process (:mod:`tpsmc.sweep.handover`; the pipe
    carries a reference), or through the pipe where a block does not fit.  A worker that
    dies breaks the pool: the tasks in flight then are put aside, a new pool runs the
    others, and the ones put aside run again one run per task at the end; a run that kills
    its worker again is recorded as failed with the reason, the others complete.
    """
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    from .handover import SharedBlockRef, SharedBlocks

    ctx = multiprocessing.get_context("fork")
    shared = SharedBlocks(workers, ctx.Lock())

    def new_pool(n):
        shared.reset()  # no worker of an earlier pool is alive: its buffers are free
        return ProcessPoolExecutor(max_workers=n, mp_context=ctx, initializer=_pool_init,
                                   initargs=(spec, payload, study, os.getpid(), shared))

    def take(result):
        """on_rows of a worker's result: a block, or a reference into the buffers."""
        if isinstance(result, SharedBlockRef):
            try:
                on_rows(shared.block(result))
            finally:
                shared.release(result)
        else:
            on_rows(result)

    batches = iter(batches)
    suspects: deque = deque()
    limit = 4 * workers
    pool = new_pool(workers)
    try:
        in_flight = {}
        exhausted = False
        while True:
            while not exhausted and len(in_flight) < limit:
                batch = next(batches, None)
                if batch is None:
                    exhausted = True
                    break
                in_flight[pool.submit(_pool_batch, batch)] = batch
            if not in_flight:
                break
            done, _ = wait(list(in_flight), return_when=FIRST_COMPLETED)
            broken = False
            for fut in done:
                batch = in_flight.pop(fut)
                try:
                    rows = fut.result()
                except BrokenProcessPool:
                    broken = True
                    suspects.append(batch)
                    continue
                take(rows)
            if broken:
                suspects.extend(in_flight.values())
                in_flight.clear()
                pool.shutdown(wait=True, cancel_futures=True)
                if log:
                    log("a worker process died; its runs are retried one at a time at the end")
                pool = new_pool(workers)
        # the runs that were in flight when a worker died: one run per task
        for batch in suspects:
            for item in batch:
                fut = pool.submit(_pool_batch, [item])
                try:
                    rows = fut.result()
                except BrokenProcessPool as exc:
                    i, s = _items(study, [item])[0]
                    row = failed_row(i, s, f"the worker process died in this run: "
                                           f"{type(exc).__name__}: {exc}")
                    rows = _failed_block(study, row)
                    pool.shutdown(wait=True, cancel_futures=True)
                    pool = new_pool(workers)
                take(rows)
    finally:
        pool.shutdown(wait=False, cancel_futures=True)
        shared.close()


def _execute_dask(client, spec, payload, study, batches, on_rows):
    """Run the batches on ``client``'s cluster; ``on_rows`` gets each finished batch.

    A task that fails as a whole (its worker died more often than Dask allows:
    ``KilledWorker``; or an error outside the runs) does not stop the study: its
    runs are put aside and, once every other task is done, run again one at a
    time, so that a run that kills its worker implicates only itself and is
    recorded as failed with the reason, and the innocent ones complete.  A worker whose
    cache cannot be written (:class:`tpsmc.cache.CacheError`) stops the study.
    """
    from distributed import as_completed

    import dataclasses

    payload_ref = client.scatter([payload], broadcast=True)[0] if payload else None
    # the definition only (a copy without the cached axes or hypercube): small per task
    args = (spec, payload_ref, dataclasses.replace(study))
    futures = {}
    suspects = []
    n = max(1, sum(client.nthreads().values()))
    batches = iter(batches)
    try:
        for batch in batches:
            futures[client.submit(run_batch, *args, batch, pure=False)] = batch
            if len(futures) >= 4 * n:
                break
        ac = as_completed(list(futures))
        for fut in ac:
            batch = futures.pop(fut)
            try:
                rows = fut.result()
            except CacheError:  # a worker's cache cannot be written: stop the study
                raise
            except Exception:  # noqa: BLE001 - e.g. KilledWorker
                suspects.extend(batch)
                rows = None
            finally:
                fut.release()
            if rows is not None:
                on_rows(rows)
            nxt = next(batches, None)
            if nxt is not None:
                f = client.submit(run_batch, *args, nxt, pure=False)
                futures[f] = nxt
                ac.add(f)
        for item in suspects:  # one at a time
            fut = client.submit(run_batch, *args, [item], pure=False)
            futures[fut] = [item]
            try:
                rows = fut.result()
            except CacheError:
                raise
            except Exception as exc:  # noqa: BLE001
                i, s = _items(study, [item])[0]
                row = failed_row(i, s, f"task failed on the cluster: "
                                       f"{type(exc).__name__}: {exc}")
                rows = _failed_block(study, row)
            futures.pop(fut)
            fut.release()
            on_rows(rows)
    finally:
        if futures:
            client.cancel(list(futures))


def _connect(scheduler: str):
    from distributed import Client

    try:
        return Client(scheduler, timeout="20s")
    except (OSError, TimeoutError, ValueError, TypeError) as exc:  # ValueError: an address
        raise StudyError(f"cannot connect to the Dask scheduler at {shown(scheduler)}: "
                         f"{clipped(str(exc), 120)}") from None


def _n_workers(client, timeout: float = 60.0) -> int:
    try:
        client.wait_for_workers(1, timeout=timeout)
    except TimeoutError:
        raise StudyError(f"the Dask cluster at {client.scheduler.address} has no worker "
                         f"(waited {timeout:g} s); start one with 'dask worker ADDRESS'") from None
    return sum(client.nthreads().values())


# ---------------------------------------------------------------------------
# the study


def run_study(study, out_dir=None, *, client=None, scheduler: str | None = None,
              workers: int | None = None, resume: bool = False, overwrite: bool = False,
              batch_size: int | None = None, progress: bool = True, plots: bool = True,
              log=None, limits: Limits | None = None) -> StudyResult:
    """Run (or complete) a parameter study and write its results.

    Parameters
    ----------
    study : Study or path
        A :class:`Study` or a study file (read with ``limits``).
    out_dir : path, optional
        Output folder (default ``./sweeps/<name>``); see
        :mod:`tpsmc.sweep.results` for its content.  Nothing is written outside it
        but the per-user cache (:mod:`tpsmc.cache`).
    client : distributed.Client, optional
        Run on this client's cluster (it is not closed).
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:port``) to connect to.
    workers : int, optional
        Size of the local pool of worker processes used when neither ``client`` nor
        ``scheduler`` is given: default all cores; ``0`` runs in this process.
    resume : bool
        Complete the study in ``out_dir``: runs already recorded are kept and
        not repeated; refused if the study changed.
    overwrite : bool
        Discard earlier results in ``out_dir``.
    batch_size : int, optional
        Runs per task (default: the study's ``batch_size``, or automatic).
    progress : bool
        Progress bar on stderr.
    plots : bool
        Write the plots of :func:`tpsmc.sweep.plots.plot_study` at the end.
    log : callable, optional
        ``log(message)`` for status messages (default: print to stderr).
    limits : Limits, optional
        Bounds on the work of a study given as a path.

    Returns
    -------
    StudyResult

    Raises
    ------
    StudyError
        Invalid study, unknown parameter names or values, a folder that holds other
        results or is in use by another process, a changed study on resume, an
        unreachable scheduler.
    KeyboardInterrupt
        Re-raised after the rows finished so far are safely written.
    """
    t_start = time.perf_counter()
    if log is None:
        log = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    if not isinstance(study, Study):
        study = Study.from_toml(study, limits=limits)
    if sum(x is not None for x in (client, scheduler)) > 1:
        raise StudyError("give either client or scheduler, not both")
    if (client is not None or scheduler is not None) and workers is not None:
        raise StudyError("workers sets the size of the local pool; it cannot be combined "
                         "with a cluster (client or scheduler)")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or not 0 <= workers <= max_workers()):
        raise StudyError(f"workers must be an integer >= 0 (0: in this process) and <= "
                         f"{max_workers()} (4 per core), got {shown(workers)}")
    if batch_size is not None and (isinstance(batch_size, bool) or not isinstance(batch_size, int)
                                   or batch_size < 1):
        raise StudyError(f"batch_size must be an integer >= 1, got {shown(batch_size)}")
    if out_dir is not None and os.fspath(out_dir) == "":
        raise StudyError("the output folder is an empty path; name a folder (--out DIR)")
    out_dir = Path(out_dir) if out_dir is not None else default_out_dir(study)

    from .. import cache

    cache.remove_stale_tempdirs()  # of studies killed before they could remove them
    n_runs = len(study)
    study.samples_range(0, 1)  # the axes or the hypercube, once here (forked workers inherit)
    fmu_dir = out_dir / "fmus"
    build = study.engine == "fmu" and not study.fmus
    # resume with the FMUs the study was started with
    reuse = build and resume and _has_fmus(out_dir)
    if not study.fmus:  # the scenario decides it: before the design step and the FMU build
        _check_record(study, None)
    spec, payload = prepare_engine(study, fmu_dir if reuse else None, reuse=reuse, log=log)
    _check_names(study, spec, payload)
    if payload:
        _check_values(study, payload)
    else:
        _check_library_values(study)
    if study.fmus:
        _check_record(study, payload)
    own_client = _connect(scheduler) if scheduler is not None else None  # before any write
    try:
        store = ResultStore(out_dir, study, spec.info())
        done = store.open(resume=resume, overwrite=overwrite)
        try:
            return _run_and_finish(study, store, spec, payload, build and not reuse, done,
                                   t_start, client=client or own_client, workers=workers,
                                   resume=resume, batch_size=batch_size, progress=progress,
                                   plots=plots, log=log)
        except (CacheError, OutputError) as exc:
            raise type(exc)(f"{exc}; {store.n_done} of {n_runs} runs are recorded in "
                            f"{shown(str(store.runs_path), 120)}: complete the study with "
                            f"--resume once this is fixed") from None
        finally:
            store.close()
    finally:
        if own_client is not None:
            own_client.close()


def _has_fmus(out_dir: Path) -> bool:
    """Whether the study folder holds the FMUs of a study started before (``fmus/``, no
    link followed)."""
    from ..export import CONTROLLER_FILE, PLANT_FILE
    from ..output import OutputFolder

    if not out_dir.is_dir():
        return False
    with OutputFolder(out_dir, create=False) as folder:
        if not folder.exists("fmus"):
            return False
        with folder.folder("fmus") as fmus:
            return all(fmus.is_file(f) for f in (CONTROLLER_FILE, PLANT_FILE))


def _run_and_finish(study, store, spec, payload, write_fmus: bool, done: int, t_start,
                    *, client, workers, resume, batch_size, progress, plots, log):
    """The runs not done, then the results files, the summary and the plots."""
    out_dir = store.out_dir
    n_runs = len(study)
    timings = {}
    if write_fmus:
        from ..export import CONTROLLER_FILE, PLANT_FILE

        with store.folder.folder("fmus") as fmus:
            for role, name in (("controller", CONTROLLER_FILE), ("plant", PLANT_FILE)):
                fmus.write_bytes(name, payload[role])
    if resume:
        log(f"resuming {out_dir}: {done} of {n_runs} runs already recorded")
    n_pending = n_runs - done
    bar = ProgressBar(n_runs, done, enabled=progress)
    first = []
    records = []

    def on_rows(block):
        if block.records:
            if not records:
                records.append(store.folder.folder("records"))
            for index, rec in block.records:
                write_record(records[0], index, rec, study.record)
        store.append_block(block)
        if not first:
            first.append(time.perf_counter())
        bar.update_counts(block.status)

    started = time.perf_counter()
    timings["prepare"] = started - t_start
    n_workers = 1
    t_exec = started
    try:
        if n_pending:
            size = batch_size or study.batch_size or None
            # a task (a block of the compiled driver) of at most about 5e5 steps, 1..5000
            # runs: short runs in large blocks (the per-block work is spread over many
            # runs), the rows of the blocks in flight a few MB each
            steps = max(1, round(study.stop_time / study.step))
            cap = max(1, min(5000, 500_000 // steps))
            # and of at least about 2e4 steps: the last tasks of short runs are not single
            # runs, each paying a task's fixed cost
            floor = max(1, min(cap, 20_000 // steps))
            if client is None:
                n_workers = (os.cpu_count() or 1) if workers is None else workers
                n_workers = max(1, min(n_workers, n_pending)) if workers != 0 else 0
                # in this process too: rows written (and fsync'ed) per task, not per run
                batches = iter_batches(store.pending(), n_pending, max(1, n_workers),
                                       size, cap, floor)
                t_exec = time.perf_counter()
                timings["cluster"] = t_exec - started
                bar.start()
                if n_workers == 0:
                    _execute_serial(spec, payload, study, batches, on_rows)
                    n_workers = 1
                else:
                    _execute_pool(n_workers, spec, payload, study, batches, on_rows, log)
            else:
                n_workers = _n_workers(client)
                batches = iter_batches(store.pending(), n_pending, n_workers, size, cap,
                                       floor)
                t_exec = time.perf_counter()
                timings["cluster"] = t_exec - started
                bar.start()
                _execute_dask(client, spec, payload, study, batches, on_rows)
        timings["execute"] = time.perf_counter() - t_exec
        if first:
            timings["first_row"] = first[0] - t_start
        bar.close()
    except KeyboardInterrupt:
        bar.close()
        log(f"interrupted: {store.n_done} of {n_runs} runs are recorded in "
            f"{store.runs_path}; complete the study with --resume")
        raise
    finally:
        for folder in records:
            folder.close()
    t_fin = time.perf_counter()
    wall = t_fin - started
    if store.n_done != n_runs:  # pragma: no cover - every submitted run returns a row
        raise RuntimeError(f"{n_runs - store.n_done} runs returned no row")
    result = StudyResult(study, store.rows(), out_dir, wall,
                         n_workers if n_pending else 0, n_pending)
    result._counts = store.counts()
    result._source = store.column
    result.files["csv"] = store.write_csv()
    parquet = store.write_parquet()
    if parquet is not None:
        result.files["parquet"] = parquet
    summary = result.summary()
    store.folder.write_text("summary.json", json.dumps(summary, indent=2, allow_nan=True)
                            + "\n")
    result.files["summary"] = store.folder.write_text("summary.txt",
                                                      result.summary_text() + "\n")
    if plots and store.n_done > 1:  # one run has no plot (matplotlib is not imported)
        from .plots import plot_study

        with store.folder.folder("plots") as folder:
            result.files["plots"] = plot_study(result, folder)
    timings["finalize"] = time.perf_counter() - t_fin
    result.timings = timings
    return result
