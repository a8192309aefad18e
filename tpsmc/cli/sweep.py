"""``tpsmc sweep STUDY.toml``: a parameter-variation study (:mod:`tpsmc.sweep`)."""

from __future__ import annotations

import argparse
import sys

from ..files import TOML_INTEGERS
from ..sweep.study import Limits
from .options import Parser, error_message, int_option

__all__ = ["main", "build_parser"]

_EPILOG = """\
examples:
  tpsmc sweep studies/gain_sweep.toml                  # local pool, all cores
  tpsmc sweep studies/gain_sweep.toml --workers 2 --out runs/gains
  tpsmc sweep studies/gain_sweep.toml --out runs/gains --resume
  dask scheduler --scheduler-file sched.json &         # an existing cluster:
  dask worker --scheduler-file sched.json --nthreads 1 &
  tpsmc sweep studies/monte_carlo_sigma.toml --scheduler tcp://HOST:8786

Results go to OUT (default ./sweeps/NAME): runs.jsonl (appended as runs
finish), results.csv (and results.parquet with pyarrow), summary.txt/json,
plots/ and records/ (with [record]).  Without --scheduler the runs go to a
local pool of worker processes; native FMUs run in the compiled driver.  The
study file format is documented in docs/studies.md.  Exit status: 0 done
(failed or diverged runs included); 2 invalid study or options, or a folder
that cannot be used (a symbolic link inside OUT, no space left in OUT or in
the cache: complete the study with --resume once it is fixed); 130
interrupted (complete it with --resume).
"""


def build_parser(prog: str = "tpsmc sweep") -> argparse.ArgumentParser:
    from ..sweep.execute import max_workers

    defaults = Limits()
    ap = Parser(
        prog=prog, formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Run a parameter-variation study (grid, list, random or Latin\n"
                    "hypercube) of the closed loop on all local cores or on a Dask cluster.",
        epilog=_EPILOG)
    ap.add_argument("study", metavar="STUDY.toml", help="the study file")
    where = ap.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="address of a running Dask scheduler (e.g. tcp://10.0.0.5:8786); "
                            "default: a local pool of worker processes (--workers)")
    where.add_argument("--workers", metavar="N", type=int_option("--workers", 0, max_workers()),
                       help="worker processes of the local pool (default: all cores; "
                            "0: run in this process)")
    again = ap.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="complete the interrupted study in --out (refused if the study "
                            "changed)")
    again.add_argument("--overwrite", action="store_true",
                       help="discard earlier results in --out")
    ap.add_argument("--out", metavar="DIR", help="output folder (default ./sweeps/NAME)")
    ap.add_argument("--batch-size", metavar="N", type=int_option("--batch-size", 1, TOML_INTEGERS[1]),
                    help="runs per task (default: automatic)")
    ap.add_argument("--max-runs", metavar="N", type=int_option("--max-runs", TOML_INTEGERS[0], TOML_INTEGERS[1]),
                    default=None,
                    help=f"refuse a study of more than N runs (default {defaults.max_runs})")
    ap.add_argument("--max-steps", metavar="N", type=int_option("--max-steps", TOML_INTEGERS[0], TOML_INTEGERS[1]),
                    default=None,
                    help=f"refuse runs of more than N communication steps (default "
                         f"{defaults.max_steps})")
    ap.add_argument("--no-plots", action="store_true", help="do not write plots")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    return ap


def main(argv=None, *, prog: str = "tpsmc sweep") -> int:
    """Run the study named in ``argv``; return the exit status."""
    from ..runtime.errors import TPSMCError
    from ..sweep.execute import run_study
    from ..sweep.study import Study

    args = build_parser(prog).parse_args(argv)
    try:
        defaults = Limits()
        limits = Limits(max_runs=defaults.max_runs if args.max_runs is None else args.max_runs,
                        max_steps=defaults.max_steps if args.max_steps is None
                        else args.max_steps)
        study = Study.from_toml(args.study, limits=limits)
        result = run_study(study, args.out, scheduler=args.scheduler, workers=args.workers,
                           resume=args.resume, overwrite=args.overwrite,
                           batch_size=args.batch_size, progress=not args.no_progress,
                           plots=not args.no_plots)
    except TPSMCError as exc:  # the study, the cache, the output folder
        print(error_message(f"{prog}: error: ", exc), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    print(result.summary_text())
    print(f"results: {result.files['csv']}")
    for p in result.files.get("plots", []):
        print(f"plot: {p}")
    return 0
