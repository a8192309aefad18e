"""What the study tests share: a study file of engine "fmu" over given FMUs, reading
runs.jsonl, and a `tpsmc sweep` process killed part-way (the study process and its worker
processes, as a user's kill -9 would)."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

from waiting import wait_for

__all__ = ["fmu_study_file", "read_jsonl", "kill_study_after_rows", "child_pids",
           "dask_cluster"]


def fmu_study_file(path: Path, fmus, body: str, *, scenario: str = "fig56",
                   stop_time: float = 0.5, runner: str = "auto", name: str = "fast") -> Path:
    """Write a study file of engine "fmu" over ``fmus`` (a ``BuildResult``: its controller
    and plant FMUs) with ``body`` (the tables after ``[fmus]``, dedented) at ``path``."""
    path.write_text(textwrap.dedent(f"""
    [study]
    name = "{name}"
    engine = "fmu"
    scenario = "{scenario}"
    stop_time = {stop_time!r}
    step = 1e-3
    runner = "{runner}"
    [fmus]
    controller = "{fmus.controller_fmu}"
    plant = "{fmus.plant_fmu}"
    """) + textwrap.dedent(body))
    return path


def read_jsonl(path) -> list[dict]:
    """Every row of a runs.jsonl (each line must be complete JSON)."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def child_pids(pid: int) -> list[int]:
    """The child processes of ``pid`` (Linux: ``/proc``)."""
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def kill_study_after_rows(study: Path, out: Path, *, workers: int, rows: int,
                          timeout: float = 120.0, group: bool = True, env=None,
                          killed: list | None = None, batch_size: int = 1) -> list[dict]:
    """Start ``tpsmc sweep study --out out`` (``batch_size`` runs per task), SIGKILL its process group
    once ``out/runs.jsonl`` holds ``rows`` lines, and return the complete rows written by
    then (a line the kill cut short is left in the file, not returned).

    ``group=False`` kills the study process alone, as ``kill -9 PID`` of a user does, and
    appends the pids of its worker processes to ``killed`` (they must die with it);
    ``env`` is the environment of the study process."""
    runs = out / "runs.jsonl"
    with open(out.parent / f"{out.name}.log", "w") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "tpsmc", "sweep", str(study), "--workers", str(workers),
             "--batch-size", str(batch_size), "--out", str(out), "--no-plots", "--no-progress"],
            stdout=subprocess.DEVNULL, stderr=log, start_new_session=True, env=env)
        try:
            wait_for(lambda: proc.poll() is not None or (
                runs.exists() and len(runs.read_text().splitlines()) >= rows), timeout,
                f"{rows} rows of the study", interval=0.01)
            assert proc.poll() is None, (
                f"the study ended before it could be killed: "
                f"{(out.parent / f'{out.name}.log').read_text()[-2000:]}")
            if group:
                os.killpg(proc.pid, signal.SIGKILL)
            else:
                if killed is not None:
                    killed += child_pids(proc.pid)
                os.kill(proc.pid, signal.SIGKILL)
            proc.wait(10)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
    lines = runs.read_text().splitlines(keepends=True)
    return [json.loads(line) for line in lines if line.endswith("\n") and line.strip()]


@contextlib.contextmanager
def dask_cluster(folder: Path, *, workers: int = 2, timeout: float = 120.0, env=None):
    """A Dask cluster of separate processes on this machine: ``dask scheduler --host
    127.0.0.1 --port 0`` and ``dask worker --nthreads 1 --nworkers WORKERS`` (TCP on the
    loopback), their logs in ``folder``; yields the scheduler's address once every worker
    has joined.  The processes (their process groups) are killed on leaving, also on an
    error."""
    dask = Path(sys.executable).parent / "dask"
    command = [str(dask)] if dask.exists() else [sys.executable, "-m", "dask"]
    folder.mkdir(parents=True, exist_ok=True)
    sched_file = folder / "scheduler.json"
    procs = []
    try:
        for args, name in ((["scheduler", "--host", "127.0.0.1", "--port", "0",
                             "--dashboard-address", "127.0.0.1:0",
                             "--scheduler-file", str(sched_file)], "scheduler"),
                           (["worker", "--scheduler-file", str(sched_file), "--nthreads", "1",
                             "--nworkers", str(workers), "--host", "127.0.0.1",
                             "--no-dashboard"],
                            "worker")):
            with open(folder / f"{name}.log", "w") as log:
                procs.append(subprocess.Popen(command + args, stdout=log, stderr=log,
                                              start_new_session=True, env=env))
            if name == "scheduler":
                wait_for(lambda: procs[0].poll() is not None or (
                    sched_file.exists() and sched_file.stat().st_size), timeout,
                    "the Dask scheduler's file")
                assert procs[0].poll() is None, (folder / "scheduler.log").read_text()[-2000:]
        address = json.loads(sched_file.read_text())["address"]
        from distributed import Client

        with Client(address, timeout="60s") as client:
            client.wait_for_workers(workers, timeout=timeout)
        yield address
    finally:
        for proc in reversed(procs):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
