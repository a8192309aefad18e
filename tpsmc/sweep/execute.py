"""Execution of a study: in-process, on a local Dask cluster or on an existing one.

:func:`run_study` is the entry point.  The runs are grouped into batches
(one Dask task each, to keep the per-run overhead low when runs are short);
a worker process builds its runner once (:func:`tpsmc.sweep.runners.get_runner`)
and reuses it for every batch it gets.  Finished batches are appended to
``runs.jsonl`` at once, so an interrupted study loses at most the batches in
flight, and ``resume=True`` completes it.

Dask is imported only when a cluster is used (``workers != 0``).
"""

from __future__ import annotations

import logging
import math
import os
import shutil
import socket
import sys
import tempfile
import time
from pathlib import Path

from ..metrics import MetricSettings, nan_metrics, run_metrics
from .progress import ProgressBar
from .results import ResultStore, StudyResult
from .runners import FMUSpec, LibrarySpec, content_hash, get_runner, read_fmu_variables
from .study import Study, StudyError, param_hash

__all__ = ["run_study", "prepare_engine", "run_batch", "run_one", "default_out_dir",
           "make_batches"]


def default_out_dir(study: Study) -> Path:
    """``./sweeps/<study name>``."""
    return Path.cwd() / "sweeps" / study.name


def make_batches(items: list, n_workers: int, batch_size: int | None = None,
                 max_size: int = 25) -> list:
    """Split the pending runs into tasks.

    With ``batch_size``, chunks of that size.  Otherwise guided
    self-scheduling: each task takes ``ceil(remaining / (4 * n_workers))``
    runs (at most ``max_size``, at least 1), so the first tasks are large
    (little per-task overhead) and the last ones single runs (the workers
    finish together).
    """
    if batch_size:
        return [items[i:i + batch_size] for i in range(0, len(items), batch_size)]
    out, i, n = [], 0, len(items)
    while i < n:
        size = max(1, min(max_size, math.ceil((n - i) / (4 * max(1, n_workers)))))
        out.append(items[i:i + size])
        i += size
    return out


# ---------------------------------------------------------------------------
# engine


def prepare_engine(study: Study, build_dir: Path | None = None, *, reuse: bool = False,
                   log=None):
    """The runner spec and payload of ``study``.

    For engine ``"fmu"`` the FMU files are read (``[fmus]``, or built from
    the scenario into ``build_dir`` with :func:`tpsmc.build.build_fmus`
    (``study.fmu_kind``: native by default when a C compiler is available), or
    with ``reuse`` the FMUs already in ``build_dir``) and their bytes become
    the payload; for ``"library"`` the scenario is loaded and its TOML text
    travels in the spec.

    Returns
    -------
    spec : LibrarySpec or FMUSpec
    payload : dict of bytes or None
    """
    if study.engine == "library":
        from ..scenario import ScenarioError

        try:
            return LibrarySpec.from_scenario(study.scenario, study.stop_time, study.step), None
        except ScenarioError as exc:
            raise StudyError(f"study.scenario: {exc}") from None
    paths = dict(study.fmus)
    if not paths:
        from ..build import CONTROLLER_FILE, PLANT_FILE, build_fmus

        target = Path(build_dir) if build_dir is not None else default_out_dir(study) / "fmus"
        if reuse:
            paths = {"controller": str(target / CONTROLLER_FILE), "plant": str(target / PLANT_FILE)}
        else:
            if log:
                log(f"building the FMUs of scenario {study.scenario!r}")
            built = build_fmus(study.scenario, target, kind=study.fmu_kind)
            if log:
                kind = "native" if built.kind == "native" else "PythonFMU"
                log(f"built {kind} FMUs into {target}")
            paths = {"controller": str(built.controller_fmu), "plant": str(built.plant_fmu)}
    payload = {}
    for role, p in paths.items():
        try:
            payload[role] = Path(p).read_bytes()
        except OSError as exc:
            raise StudyError(f"fmus.{role}: cannot read {p!r}: {exc.strerror}") from None
    start_values = ()
    if study.scenario is not None:
        from ..closed_loop import closed_loop_start_values
        from ..scenario import ScenarioError, load_scenario

        try:
            scenario = load_scenario(study.scenario)
        except ScenarioError as exc:
            raise StudyError(f"study.scenario: {exc}") from None
        # only the values the FMUs do not already start with (fewer FMI calls per run)
        built = {role: read_fmu_variables(data) for role, data in payload.items()}
        start_values = tuple(sorted(
            (name, value) for name, value in closed_loop_start_values(scenario).items()
            if not _same_start(built, name, value)))
    hashes = tuple(sorted((role, content_hash(b)) for role, b in payload.items()))
    return FMUSpec(hashes, study.stop_time, study.step, start_values), payload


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


# ---------------------------------------------------------------------------
# one run, one batch (these run on the workers)


def _worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def run_one(runner, index: int, sample: dict, fixed: dict, settings: MetricSettings) -> dict:
    """Run one parameter set and compute its row (never raises)."""
    started = time.perf_counter()
    metrics = nan_metrics()
    sim_time = math.nan
    t_end = math.nan
    try:
        out = runner.run({**fixed, **sample})
        status, message, sim_time = out.status, out.message, out.sim_time
        table = out.table
        if table is not None and len(table):
            t_end = float(table["time"][-1])
        if status == "ok":
            metrics = run_metrics(table, settings)
            if metrics["diverged"]:
                status = "diverged"
                message = (f"state left max_i |x_i| <= divergence_bound = "
                           f"{settings.divergence_bound:g} or became non-finite")
        else:
            metrics["diverged"] = 1.0 if status == "diverged" else 0.0
    except Exception as exc:  # noqa: BLE001 - a run never stops the study
        status, message = "failed", f"{type(exc).__name__}: {exc}"
    return {"index": index, "param_hash": param_hash(sample), "status": status,
            "message": message, **sample, **metrics,
            "elapsed": time.perf_counter() - started, "sim_time": sim_time, "t_end": t_end,
            "worker": _worker_name()}


def failed_row(index: int, sample: dict, message: str) -> dict:
    """Row of a run that could not be executed at all."""
    return {"index": index, "param_hash": param_hash(sample), "status": "failed",
            "message": message, **sample, **nan_metrics(), "elapsed": math.nan,
            "sim_time": math.nan, "t_end": math.nan, "worker": _worker_name()}


def run_batch(spec, payload, fixed: dict, settings: MetricSettings, batch: list) -> list:
    """Run ``batch`` (a list of ``(index, sample)``) with this process's cached runner."""
    try:
        runner = get_runner(spec, payload)
    except Exception as exc:  # noqa: BLE001
        msg = f"runner setup failed on {_worker_name()}: {type(exc).__name__}: {exc}"
        return [failed_row(i, s, msg) for i, s in batch]
    return [run_one(runner, i, s, fixed, settings) for i, s in batch]


# ---------------------------------------------------------------------------
# executors


def _execute_serial(spec, payload, study, batches, on_rows):
    for batch in batches:
        on_rows(run_batch(spec, payload, study.fixed, study.metrics, batch))


def _execute_dask(client, spec, payload, study, batches, on_rows):
    """Run the batches on ``client``'s cluster; ``on_rows`` gets each finished batch.

    A task that fails as a whole (its worker died more often than Dask allows:
    ``KilledWorker``; or an error outside the runs) does not stop the study: its
    runs are put aside and, once every other task is done, run again one at a
    time, so that a run that kills its worker implicates only itself and is
    recorded as failed with the reason, and the innocent ones complete.
    """
    from distributed import as_completed

    payload_ref = client.scatter([payload], broadcast=True)[0] if payload else None
    args = (spec, payload_ref, study.fixed, study.metrics)
    futures = {}
    suspects = []
    try:
        for batch in batches:
            futures[client.submit(run_batch, *args, batch, pure=False)] = batch
        for fut in as_completed(list(futures)):
            batch = futures.pop(fut)
            try:
                rows = fut.result()
            except Exception:  # noqa: BLE001 - e.g. KilledWorker
                suspects.extend(batch)
                continue
            finally:
                fut.release()
            on_rows(rows)
        for item in suspects:  # one at a time
            fut = client.submit(run_batch, *args, [item], pure=False)
            futures[fut] = [item]
            try:
                rows = fut.result()
            except Exception as exc:  # noqa: BLE001
                i, s = item
                rows = [failed_row(i, s, f"task failed on the cluster: "
                                         f"{type(exc).__name__}: {exc}")]
            futures.pop(fut)
            fut.release()
            on_rows(rows)
    finally:
        if futures:
            client.cancel(list(futures))


def _make_client(scheduler: str | None, workers: int | None, log):
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise StudyError(f"cannot connect to the Dask scheduler at {scheduler!r}: "
                             f"{exc}") from None
        return client, None
    n = (os.cpu_count() or 1) if workers is None else workers
    if log:
        log(f"starting a local Dask cluster of {n} worker process(es)")
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                           dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR)
    return Client(cluster), cluster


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
              log=None) -> StudyResult:
    """Run (or complete) a parameter study and write its results.

    Parameters
    ----------
    study : Study or path
        A :class:`Study` or a study file.
    out_dir : path, optional
        Output folder (default ``./sweeps/<name>``); see
        :mod:`tpsmc.sweep.results` for its content.
    client : distributed.Client, optional
        Run on this client's cluster (it is not closed).
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:port``) to connect to.
    workers : int, optional
        Size of the local cluster started when neither ``client`` nor
        ``scheduler`` is given: default all cores; ``0`` runs in this process
        without Dask.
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

    Returns
    -------
    StudyResult

    Raises
    ------
    StudyError
        Invalid study, unknown parameter names, a folder that holds other
        results, a changed study on resume, an unreachable scheduler.
    KeyboardInterrupt
        Re-raised after the rows finished so far are safely written.
    """
    if log is None:
        log = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    if not isinstance(study, Study):
        study = Study.from_toml(study)
    if sum(x is not None for x in (client, scheduler)) > 1:
        raise StudyError("give either client or scheduler, not both")
    if (client is not None or scheduler is not None) and workers is not None:
        raise StudyError("workers sets the size of a local cluster; it cannot be combined "
                         "with an existing cluster (client or scheduler)")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 0):
        raise StudyError(f"workers must be an integer >= 0 (0: in this process), got {workers!r}")
    if batch_size is not None and (isinstance(batch_size, bool) or not isinstance(batch_size, int)
                                   or batch_size < 1):
        raise StudyError(f"batch_size must be an integer >= 1, got {batch_size!r}")
    out_dir = Path(out_dir) if out_dir is not None else default_out_dir(study)

    timings = {}
    t_prep = time.perf_counter()
    samples = study.samples()
    fmu_dir = out_dir / "fmus"
    build = study.engine == "fmu" and not study.fmus
    # resume with the FMUs the study was started with; a new study builds them aside and
    # moves them into OUT/fmus only once the folder is accepted
    reuse = False
    if build and resume:
        from ..build import CONTROLLER_FILE, PLANT_FILE

        reuse = all((fmu_dir / f).is_file() for f in (CONTROLLER_FILE, PLANT_FILE))
    with tempfile.TemporaryDirectory(prefix="tpsmc-sweep-build-") as tmp:
        spec, payload = prepare_engine(study, fmu_dir if reuse else Path(tmp), reuse=reuse,
                                       log=log)
        _check_names(study, spec, payload)
        store = ResultStore(out_dir, study, spec.info())
        done = store.open(resume=resume, overwrite=overwrite)
        if build and not reuse:
            fmu_dir.mkdir(parents=True, exist_ok=True)
            for f in Path(tmp).iterdir():
                shutil.copy2(f, fmu_dir / f.name)
    if resume:
        log(f"resuming {out_dir}: {len(done)} of {len(samples)} runs already recorded")
    pending = [(i, s) for i, s in enumerate(samples) if i not in done]
    rows = dict(done)
    bar = ProgressBar(len(samples), len(done), enabled=progress)

    def on_rows(new_rows):
        store.append(new_rows)
        for r in new_rows:
            rows[r["index"]] = r
        bar.update(r["status"] for r in new_rows)

    started = time.perf_counter()
    timings["prepare"] = started - t_prep
    own_client = cluster = None
    n_workers = 1
    t_exec = started
    try:
        if pending:
            if client is None and workers == 0:
                bar.start()
                _execute_serial(spec, payload, study,
                                make_batches(pending, 1, batch_size or study.batch_size or 1),
                                on_rows)
            else:
                if client is None:
                    own_client, cluster = _make_client(scheduler, workers, log)
                    active = own_client
                else:
                    active = client
                n_workers = _n_workers(active)
                batches = make_batches(pending, n_workers, batch_size or study.batch_size or None)
                t_exec = time.perf_counter()
                timings["cluster"] = t_exec - started
                bar.start()
                _execute_dask(active, spec, payload, study, batches, on_rows)
        timings["execute"] = time.perf_counter() - t_exec
        bar.close()
    except KeyboardInterrupt:
        bar.close()
        log(f"interrupted: {len(rows)} of {len(samples)} runs are recorded in "
            f"{store.runs_path}; complete the study with --resume")
        raise
    finally:
        store.close()
        if own_client is not None:
            own_client.close()
        if cluster is not None:
            cluster.close()
    t_fin = time.perf_counter()
    wall = t_fin - started
    missing = [i for i in range(len(samples)) if i not in rows]
    if missing:  # pragma: no cover - every submitted run returns a row
        raise RuntimeError(f"runs {missing[:10]} returned no row")
    result = StudyResult(study, [rows[i] for i in range(len(samples))], out_dir, wall,
                         n_workers if pending else 0, len(pending))
    result.files["csv"] = store.write_csv(result.rows)
    import json

    summary = result.summary()
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=True) + "\n",
                                          encoding="utf-8")
    (out_dir / "summary.txt").write_text(result.summary_text() + "\n", encoding="utf-8")
    result.files["summary"] = out_dir / "summary.txt"
    if plots:
        from .plots import plot_study

        result.files["plots"] = plot_study(result, out_dir / "plots")
    timings["finalize"] = time.perf_counter() - t_fin
    result.timings = timings
    return result
