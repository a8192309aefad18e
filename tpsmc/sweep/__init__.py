"""Parameter-variation studies of the closed loop, on all cores or on a Dask cluster.

A study (a TOML file, see ``docs/studies.md``) names the FMUs or a scenario,
the parameters to vary (grid, list, random or Latin hypercube, seeded), the
horizon and step, and the metric settings.  From Python::

    from tpsmc.sweep import Study, run_study
    study = Study.from_toml("studies/gain_sweep.toml")
    result = run_study(study, "runs/gains", workers=2)
    print(result.summary_text())

From the command line: ``tpsmc sweep STUDY.toml [--scheduler ADDRESS]
[--workers N] [--resume] [--out DIR]`` (:mod:`tpsmc.cli.sweep`).

Modules: :mod:`~tpsmc.sweep.study` (definition), :mod:`~tpsmc.sweep.samplers`,
:mod:`~tpsmc.sweep.runners` (FMU and library engines, per-worker cache),
:mod:`~tpsmc.sweep.fast` (the compiled driver of native FMUs),
:mod:`~tpsmc.sweep.execute` (local pool, Dask, the caches), :mod:`~tpsmc.sweep.results`
(rows streamed to disk, resume, the folder lock, summary), :mod:`~tpsmc.sweep.progress`, :mod:`~tpsmc.sweep.plots`.  The metrics
are pure functions in :mod:`tpsmc.runtime.metrics`.
"""

from .execute import run_study
from .results import StudyResult
from .study import Limits, ParameterSpec, Study, StudyError

__all__ = ["Study", "ParameterSpec", "StudyError", "StudyResult", "Limits", "run_study"]
